"""An FMU named by a scenario: a builtin (``fmus.build.BUILTIN_PLANTS``, built on demand) or the path
of an .fmu file relative to the scenario. The check at load time and the file at run time."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from fmus.build import BUILTIN_PLANTS, ensure_built
from orchestrator.common import did_you_mean
from orchestrator.runtime.checker import Checker

INTERFACES = ("auto", "cs", "me")  # which FMI interface drives the FMU: the one it has, CS or ME


def is_fmu_path(text: str) -> bool:
    """Whether ``text`` names an FMU by path (ends in .fmu or has a directory part), not a builtin."""
    return text.endswith(".fmu") or "/" in text or "\\" in text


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
        path = (base / value).resolve()
        if not path.is_file():
            chk.error(dotted, value, f"no such FMU file ({path})")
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
