"""Build the built-in disturbance FMU ``ocean-disturbance`` from OceanDisturbance.mo (rumoca export).

The export is fmus.modelica_export's (rumoca C code, the generated model directory, the builder of
fmus.builder) under the built-in's own file name, so it is cached and stamped like the built-in
plants (``auv-cosim build-fmus ocean-disturbance``).
"""

from __future__ import annotations

from pathlib import Path

from fmus.modelica_export import build_modelica_fmu

DISTURBANCES_DIR = Path(__file__).resolve().parent
OCEAN_MO = DISTURBANCES_DIR / "OceanDisturbance.mo"
OCEAN_MODEL = "OceanDisturbance"
OCEAN_FILENAME = "ocean-disturbance.fmu"
OCEAN_FMI_VERSION = 2


def build_ocean_disturbance(out_dir: Path) -> Path:
    """Export OceanDisturbance.mo to ``<out_dir>/ocean-disturbance.fmu`` (FMI 2.0 ME + CS), always."""
    return build_modelica_fmu(OCEAN_MO, OCEAN_MODEL, OCEAN_FMI_VERSION, out_dir, OCEAN_FILENAME)
