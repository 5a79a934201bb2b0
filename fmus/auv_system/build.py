"""The reference AUV system: hull, thrusters and sensors as three FMUs in one .ssp (docs/plants.md).

The hull is the reference 5-DOF AUV (fmus/auv5dof, FMI 2.0); the thrusters (saturation and a
first-order lag per channel) and the sensors (bias and quantisation per channel) are C models in
the same layout (``thrusters/``, ``sensors/``). :func:`build_auv_system` compiles the three FMUs
and zips them with ``SystemStructure.ssd`` and the parameter sets ``resources/*.ssv``.
"""

from __future__ import annotations

import tempfile
import zipfile
from pathlib import Path

from fmus.builder import COMMON_DIR, FMUS_DIR, build_fmu

SYSTEM_DIR = Path(__file__).resolve().parent
AUV5DOF_DIR = FMUS_DIR / "auv5dof"
SSP_NAME = "auv-system.ssp"
MAP = SYSTEM_DIR / "auv_system.map.toml"
COMPONENTS = {"hull": AUV5DOF_DIR, "thrusters": SYSTEM_DIR / "thrusters", "sensors": SYSTEM_DIR / "sensors"}
SOURCES = (SYSTEM_DIR, AUV5DOF_DIR, COMMON_DIR)


def build_auv_system(out_dir: Path) -> Path:
    """Build ``out_dir/auv-system.ssp`` now; returns its path."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    target = out_dir / SSP_NAME
    with tempfile.TemporaryDirectory(prefix="auv-system-") as tmp:
        fmus = {
            name: build_fmu(model, 2, Path(tmp), filename=f"{name}.fmu") for name, model in COMPONENTS.items()
        }
        partial = target.with_suffix(".ssp.part")
        with zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as zf:
            zf.write(SYSTEM_DIR / "SystemStructure.ssd", "SystemStructure.ssd")
            for ssv in sorted((SYSTEM_DIR / "resources").glob("*.ssv")):
                zf.write(ssv, f"resources/{ssv.name}")
            for name, fmu in fmus.items():
                zf.write(fmu, f"resources/{name}.fmu")
        partial.replace(target)
    return target
