"""The scenario keys of a vehicle whose plant is an SSP system (beside ``plant``):

    master = "gauss-seidel"                # or "jacobi": how the system's components step (docs/plants.md)
    parameter_set = "resources/heavy.ssv"  # an .ssv in the .ssp archive, or a file relative to the scenario

:func:`check_system_keys` checks them and returns what ``open_plant`` takes for the system; both
keys are refused for a plant that is one FMU.
"""

from __future__ import annotations

import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from fmus.build import BUILTIN_PLANTS
from orchestrator.fmi.loader import is_system
from orchestrator.fmi.system_plant import DEFAULT_MASTER, MASTERS
from orchestrator.runtime.checker import Checker
from orchestrator.runtime.fmu_ref import resolve_file

SYSTEM_KEYS = ("master", "parameter_set")


def plant_is_system(plant: Any, fmu: Path | None) -> bool:
    """Whether the vehicle's plant (a builtin name, or the resolved path) is an SSP system."""
    if fmu is not None:
        return is_system(fmu)
    entry = BUILTIN_PLANTS.get(plant) if isinstance(plant, str) else None
    return entry is not None and is_system(entry.filename)


def check_system_keys(chk: Checker, v: Mapping, key: str, base: Path, plant: Any, fmu: Path | None) -> dict:
    """``master`` and ``parameter_set`` of the vehicle table ``v`` (``key``: its dotted name)."""
    given = [k for k in SYSTEM_KEYS if k in v]
    if not plant_is_system(plant, fmu):
        for k in given:
            chk.error(f"{key}.{k}", v[k], "applies only to a plant that is an SSP system (an .ssp file)")
        return {}
    out: dict[str, Any] = {"master": chk.choice(v, "master", key, MASTERS, default=DEFAULT_MASTER)}
    if "parameter_set" in v:
        value = v["parameter_set"]
        if not isinstance(value, str) or not value.lower().endswith(".ssv"):
            chk.error(f"{key}.parameter_set", value, "must be an .ssv file: a member of the .ssp or a path")
            return out
        members = _members(fmu)
        path, why = resolve_file(base, value)
        if why is None:
            out["parameter_set"] = str(path)
        elif members is None or value in members:
            out["parameter_set"] = value  # a member of the archive (a builtin's is checked on opening)
        else:
            listed = [m for m in members if m.lower().endswith(".ssv")]
            chk.error(
                f"{key}.parameter_set",
                value,
                f"is neither a file relative to the scenario nor a member of {fmu.name}; valid: "
                f"{listed or 'none'}",
            )
    return out


def _members(fmu: Path | None) -> list[str] | None:
    if fmu is None:
        return None
    try:
        with zipfile.ZipFile(fmu) as zf:
            return zf.namelist()
    except (OSError, zipfile.BadZipFile):
        return []
