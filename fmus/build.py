"""The built-in plants (:data:`BUILTIN_PLANTS`), built on demand, and the ``build-fmus`` verb.

``ensure_built(name)`` returns the path of a built-in plant's .fmu, rebuilding it when it is missing
or its stamp (a hash of its sources and of the builder) differs; the FMUs go to the per-user cache
of fmus/builder.py (``$AUV_COSIM_FMU_DIR``, else ``$XDG_CACHE_HOME/auv-cosim/fmus``, else
``~/.cache/auv-cosim/fmus``). ``auv-cosim build-fmus [NAME ...]`` builds them now.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from fmus.auv_system import build as auv_system
from fmus.builder import (
    COMMON_DIR,
    ENV_FMU_DIR,
    FMUS_DIR,
    BuildError,
    BuiltinPlant,
    c_plant,
    ensure_plant,
    rebuild,
)
from fmus.disturbances.build import DISTURBANCES_DIR, OCEAN_FILENAME, OCEAN_MO, build_ocean_disturbance
from fmus.remus100 import build as remus100
from orchestrator.fmi.compile import CompilerNotFoundError

AUV5DOF_DIR = FMUS_DIR / "auv5dof"

# name -> plant. To add one: BUILTIN_PLANTS["name"] = BuiltinPlant(filename, build_function, sources, map)
BUILTIN_PLANTS: dict[str, BuiltinPlant] = {
    "auv5dof-fmi2": c_plant(
        AUV5DOF_DIR, 2, AUV5DOF_DIR / "auv5dof.map.toml", description="reference 5-DOF AUV, FMI 2.0 ME + CS"
    ),
    "auv5dof-fmi3": c_plant(
        AUV5DOF_DIR, 3, AUV5DOF_DIR / "auv5dof.map.toml", description="reference 5-DOF AUV, FMI 3.0 ME + CS"
    ),
    "remus100": BuiltinPlant(  # Python model packaged with pythonfmu (fmus/remus100/README.md)
        filename=remus100.FMU_NAME,
        build=lambda out_dir: remus100.build_remus100(out_dir, force=True),
        sources=(remus100.SOURCE, Path(remus100.__file__).resolve()),
        map_path=remus100.MAP,
        description="REMUS-100-class AUV, FMI 2.0 CS (pythonfmu), angles in degrees",
    ),
    "auv-system": BuiltinPlant(  # an SSP system: hull + thrusters + sensors (fmus/auv_system/)
        filename=auv_system.SSP_NAME,
        build=auv_system.build_auv_system,
        sources=auv_system.SOURCES,
        map_path=auv_system.MAP,
        description="reference AUV system (.ssp): hull, thrusters and sensors FMUs, FMI 2.0",
    ),
    "ocean-disturbance": BuiltinPlant(  # a disturbance source, not a plant (fmus/disturbances/)
        filename=OCEAN_FILENAME,
        build=build_ocean_disturbance,
        sources=(DISTURBANCES_DIR, FMUS_DIR / "modelica_export.py", COMMON_DIR),
        map_path=OCEAN_MO,  # no interface map: raw outputs
        description="disturbance FMU (tau_d1, tau_d4, tau_d5 as F_x, M_y, M_z), FMI 2.0 ME + CS (rumoca)",
    ),
}


def _plant(name: str) -> BuiltinPlant:
    try:
        return BUILTIN_PLANTS[name]
    except KeyError:
        valid = ", ".join(sorted(BUILTIN_PLANTS))
        raise KeyError(f"unknown built-in plant {name!r} (valid: {valid})") from None


def builtin_map(name: str) -> Path:
    """The default interface map of the built-in plant ``name``."""
    return _plant(name).map_path


def build_plant(name: str, out_dir: Path | None = None) -> Path:
    """Build the built-in plant ``name`` now (whether or not it is stale); returns the .fmu path."""
    return rebuild(_plant(name), out_dir)


def ensure_built(name: str, out_dir: Path | None = None) -> Path:
    """The path of the built-in plant ``name``, built first if it is missing or stale."""
    return ensure_plant(_plant(name), out_dir)


# --------------------------------------------------------------------------------------------
# CLI: auv-cosim build-fmus


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="DIR",
        help=f"output directory (default: ${ENV_FMU_DIR} or ~/.cache/auv-cosim/fmus)",
    )
    parser.add_argument(
        "names",
        nargs="*",
        metavar="NAME",
        help=f"plants to build (default: all of {', '.join(BUILTIN_PLANTS)})",
    )


def main(args: argparse.Namespace) -> int:
    names = args.names or list(BUILTIN_PLANTS)
    unknown = [n for n in names if n not in BUILTIN_PLANTS]
    if unknown:
        print(
            f"build-fmus: unknown plant(s) {', '.join(unknown)} (valid: {', '.join(BUILTIN_PLANTS)})",
            file=sys.stderr,
        )
        return 2
    for name in names:
        try:
            path = build_plant(name, args.out)
        except (BuildError, CompilerNotFoundError) as e:
            print(f"build-fmus: {name}: {e}", file=sys.stderr)
            return 1
        print(path)
    return 0
