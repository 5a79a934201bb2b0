"""An FMU named by a scenario: a builtin (``fmus.build.BUILTIN_PLANTS``, built on demand) or the path
of an .fmu file relative to the scenario. The check at load time and the file at run time."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from fmus.build import BUILTIN_PLANTS, ensure_built
from orchestrator.common import SHOW_CHARS, cut_message, did_you_mean, show_key
from orchestrator.fmi.inspection import check_fmu_file, inspect_fmu
from orchestrator.fmi.plant import PlantError
from orchestrator.runtime.checker import Checker

INTERFACES = ("auto", "cs", "me")  # which FMI interface drives the FMU: the one it has, CS or ME


def is_fmu_path(text: str) -> bool:
    """Whether ``text`` names an FMU (or an .ssp system) by path (ends in .fmu / .ssp or has a directory
    part), not a builtin."""
    return text.endswith((".fmu", ".ssp")) or "/" in text or "\\" in text


def resolve_file(base: Path, value: str) -> tuple[Path, str | None]:
    """The file ``value`` (relative to ``base``) resolved, and None when it is a file, else why not
    (a name the system refuses, e.g. too long or with a NUL byte, is no file either)."""
    path = base / value
    shown = str(path) if len(str(path)) <= 4 * SHOW_CHARS else show_key(path)
    try:
        path = path.resolve()
        if path.is_file():
            return path, None
        return path, str(path) if len(str(path)) <= 4 * SHOW_CHARS else show_key(path)
    except (OSError, ValueError) as exc:
        return path, f"{shown}: {type(exc).__name__}: {show_key(exc)}"


def check_fmu_ref(
    chk: Checker, value: Any, dotted: str, base: Path, *, noun: str, path_noun: str
) -> tuple[bool, Path | None]:
    """Check the FMU ``value`` of key ``dotted`` (``noun``: "plant" or "FMU", ``path_noun``: how the
    valid list names a path): (valid, the resolved path; None for a builtin or a value that is not
    a name). A path is resolved against ``base``, the scenario's directory."""
    if not isinstance(value, str) or not value:
        chk.error(dotted, value, f"must be a builtin {noun} name or an FMU path relative to the scenario")
        return False, None
    if is_fmu_path(value):
        path, why = resolve_file(base, value)
        if why is not None:
            try:  # something is there, but not a regular file (a directory, a device, a FIFO)
                exists = path.exists()
            except (OSError, ValueError):
                exists = False
            if exists:
                try:
                    check_fmu_file(path)
                except PlantError as exc:
                    chk.error(dotted, value, show_key(str(exc).removeprefix(f"{path}: ")))
                    return False, path
            chk.error(dotted, value, f"no such FMU file ({why})")
            return False, path
        try:
            check_fmu_file(path)  # a regular file, but too large
        except PlantError as exc:
            chk.error(dotted, value, show_key(str(exc).removeprefix(f"{path}: ")))
            return False, path
        try:
            if path.suffix.lower() != ".ssp":  # an FMU's archive and modelDescription.xml, read now
                inspect_fmu(path)  # (an .ssp's SystemStructure.ssd when the plant opens)
        except PlantError as exc:
            chk.error(dotted, value, cut_message(str(exc).replace(f"{path}: ", "")))
            return False, path
        return True, path
    builtins = tuple(BUILTIN_PLANTS)
    if value not in builtins:
        hint = did_you_mean(value, builtins, n=2)
        chk.error(
            dotted,
            value,
            f"unknown builtin {noun}; {hint}valid: {', '.join(builtins)} or {path_noun} ending in .fmu",
        )
        return False, None
    return True, None


def fmu_file(name: str, path: Path | None) -> Path:
    """The FMU file to open: ``path``, or for a builtin (``path`` None) the builtin ``name``, built
    on demand."""
    return Path(ensure_built(name)) if path is None else Path(path)


INT32_RANGE = (-(2**31), 2**31 - 1)
"""An integer plant parameter must fit an FMU Integer (32 bits)."""
BUILTIN_POSITIVE_PARAMETERS: dict[str, tuple[str, ...]] = {
    "auv5dof-fmi2": ("M", "mass", "I_yy", "I_zz"),
    "auv5dof-fmi3": ("M", "mass", "I_yy", "I_zz"),
    "remus100": ("mass", "I_yy", "I_zz", "auv.body.m", "auv.body.I_yy", "auv.body.I_zz"),
    "auv-system": ("mass", "hull.M", "hull.I_yy", "hull.I_zz"),
}
"""The builtin plants' mass and moments of inertia (map aliases and FMU names): each must be > 0."""
BUILTIN_SUBSTEP_PARAMETERS: dict[str, str] = {"auv5dof-fmi2": "n_substeps", "auv5dof-fmi3": "n_substeps"}
MAX_SUBSTEPS = 1000
"""The reference AUV's RK4 substeps per communication step: an integer in [1, MAX_SUBSTEPS]."""


def check_plant_parameter(
    chk: Checker, plant: str | None, name: str, value: int | float, dotted: str
) -> bool:
    """Whether the finite number ``value`` of the parameter ``name`` of ``plant`` (a builtin name,
    or None for an FMU given by path) may be set (reported when it may not): an integer fits 32
    bits, a builtin's mass and moments of inertia are > 0, its substeps in [1, MAX_SUBSTEPS]."""
    lo, hi = INT32_RANGE
    if isinstance(value, int) and not lo <= value <= hi:
        chk.error(
            dotted,
            value,
            f"an integer must be in [{lo}, {hi}] (an FMU Integer has 32 bits); "
            "for a Real parameter write the value as a float (e.g. 1e10)",
        )
        return False
    if plant is None:
        return True
    if name in BUILTIN_POSITIVE_PARAMETERS.get(plant, ()) and value <= 0:
        chk.error(dotted, value, f"must be > 0 (a mass or a moment of inertia of the builtin plant {plant})")
        return False
    if name == BUILTIN_SUBSTEP_PARAMETERS.get(plant) and not (
        float(value).is_integer() and 1 <= value <= MAX_SUBSTEPS
    ):
        chk.error(dotted, value, f"must be an integer in [1, {MAX_SUBSTEPS}] (RK4 substeps per step)")
        return False
    return True
