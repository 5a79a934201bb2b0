"""The times of a simulation of one FMU or system alone (``auv-cosim fmu simulate``): start, stop and
step from the options, else the model's DefaultExperiment, else 0, start + 1 and (stop - start) /
500; checked before anything is opened (finite, stop after start, a positive step, at most
MAX_STEPS steps), each value named by where it came from."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

MAX_STEPS = 10**7
"""The most communication steps one simulation takes (every step is a row of the results)."""
_OPTIONS = {"startTime": "--start", "stopTime": "--stop", "stepSize": "--step"}


def resolve_times(
    start: float | None, stop: float | None, step: float | None, declared: Mapping[str, Any], where: str
) -> tuple[float, float, float]:
    """(start, stop, step) [s]. ``declared``: the DefaultExperiment's startTime, stopTime, stepSize
    (absent or None: not declared), ``where``: the file that declares them (for messages).
    ValueError naming the option, or the DefaultExperiment attribute, its value and what is valid."""
    origin: dict[str, str] = {}

    def value(given: float | None, attr: str, default: float) -> float:
        if given is not None:
            origin[attr] = f"{_OPTIONS[attr]} {given!r}"
            return float(given)
        raw = declared.get(attr)
        if raw is None or raw == "":
            origin[attr] = f"{_OPTIONS[attr]} (default {default:g})"
            return default
        origin[attr] = f"{where}: DefaultExperiment {attr}={raw!r} ({_OPTIONS[attr]} not given)"
        try:
            return float(raw)
        except (TypeError, ValueError):
            raise ValueError(f"{origin[attr]}: not a number; valid: a number of seconds") from None

    t0 = value(start, "startTime", 0.0)
    t1 = value(stop, "stopTime", t0 + 1.0)
    for attr, t in (("startTime", t0), ("stopTime", t1)):
        if not math.isfinite(t):
            raise ValueError(f"{origin[attr]}: valid: a finite time [s]")
    if not t1 > t0:
        raise ValueError(f"{origin['startTime']} / {origin['stopTime']}: valid: a stop after the start")
    h = value(step, "stepSize", (t1 - t0) / 500)
    if not (math.isfinite(h) and h > 0.0):
        raise ValueError(f"{origin['stepSize']}: valid: a positive, finite number of seconds")
    steps = (t1 - t0) / h
    if steps > MAX_STEPS:
        raise ValueError(
            f"{origin['stepSize']}: {steps:.3g} steps from {t0:g} to {t1:g} s, more than {MAX_STEPS:,} "
            "(one row of results each); valid: a larger step or a shorter span"
        )
    return t0, t1, h
