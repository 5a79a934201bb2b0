"""The scenario checker: typed checks of TOML values that collect every problem of a file at once."""

from __future__ import annotations

import math
import re
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from orchestrator.common import did_you_mean, show_key, show_value

INT64_MAX = 2**63 - 1


_VEHICLE_AGENT = re.compile(
    r"^(?P<head>.*?: )vehicles\[\d+\] \((?P<name>[^)]*)\)\.agent(?P<rest>[.:].*)$", re.S
)
MERGED_NAMES_SHOWN = 6


def merge_vehicle_problems(problems: list[str]) -> list[str]:
    """The problem lines with those that say the same of several vehicles' agents (a value of a
    shared [agent] table, reported by each vehicle's validator) merged into one line naming the
    vehicles, at the place of the first."""
    groups: dict[tuple[str, str], list[str]] = {}
    for line in problems:
        m = _VEHICLE_AGENT.match(line)
        if m:
            groups.setdefault((m["head"], m["rest"]), []).append(m["name"])
    out, done = [], set()
    for line in problems:
        m = _VEHICLE_AGENT.match(line)
        if m is None or len(groups[(m["head"], m["rest"])]) == 1:
            out.append(line)
            continue
        key = (m["head"], m["rest"])
        if key not in done:
            done.add(key)
            names = groups[key]
            shown = ", ".join(names[:MERGED_NAMES_SHOWN]) + (
                ", ..." if len(names) > MERGED_NAMES_SHOWN else ""
            )
            out.append(f"{key[0]}{len(names)} vehicles ({shown}): agent{key[1]}")
    return out


def is_finite(value: int | float) -> bool:
    """Whether a number of the file is finite as a float (a TOML integer may be too large for one)."""
    return math.isfinite(value) if isinstance(value, float) else abs(value) <= sys.float_info.max


class Checker:
    """Collects the problems of one scenario file, one line each: the file, the dotted key, the bad
    value and what would be valid. Each check reports what is wrong and returns the checked value
    (or a default), so that one pass over the file finds every problem."""

    def __init__(self, path: Path):
        self.file = str(path)
        self.problems: list[str] = []

    def error(self, key: str, value: Any, what: str) -> None:
        self.problems.append(f"{self.file}: {show_key(key)} = {show_value(value)}: {what}")

    def missing(self, key: str, what: str) -> None:
        self.problems.append(f"{self.file}: {show_key(key)} is missing: {what}")

    def keys(self, table: Any, where: str, allowed: tuple[str, ...], required: tuple[str, ...] = ()) -> bool:
        """Unknown keys (with close matches) and missing required keys; False when not a table."""
        if not isinstance(table, Mapping):
            self.error(where, table, "must be a table")
            return False
        for key in table:
            if key not in allowed:
                hint = did_you_mean(show_key(key), allowed, n=3)
                self.error(
                    f"{where}.{key}" if where else key,
                    table[key],
                    f"unknown key; {hint}valid keys: {', '.join(allowed)}",
                )
        for key in required:
            if key not in table:
                self.missing(f"{where}.{key}" if where else key, f"required in {where or 'the file'}")
        return True

    def number(
        self,
        table: Mapping,
        key: str,
        where: str,
        *,
        default: Any = None,
        lo: float | None = None,
        lo_open: bool = False,
        hi: float | None = None,
        hi_open: bool = False,
        integer: bool = False,
    ) -> Any:
        dotted = f"{where}.{key}" if where else key
        if key not in table:
            return default
        value = table[key]
        kind = "integer" if integer else "number"
        if (
            isinstance(value, bool)
            or not isinstance(value, int | float)
            or (integer and not isinstance(value, int))
        ):
            self.error(dotted, value, f"must be {'an' if integer else 'a'} {kind}")
            return default
        if integer and abs(value) > INT64_MAX:
            self.error(dotted, value, f"must be an integer of at most 64 bits (|value| <= {INT64_MAX})")
            return default
        if not is_finite(value):
            self.error(dotted, value, f"must be a finite {kind}")
            return default
        left = f"{'(' if lo_open else '['}{'-inf' if lo is None else lo}"
        right = f"{'inf' if hi is None else hi}{')' if hi_open or hi is None else ']'}"
        rng = f"{left}, {right}"
        if lo is not None and (value < lo or (lo_open and value == lo)):
            self.error(dotted, value, f"must be in {rng}")
            return default
        if hi is not None and (value > hi or (hi_open and value == hi)):
            self.error(dotted, value, f"must be in {rng}")
            return default
        return int(value) if integer else float(value)

    def choice(
        self,
        table: Mapping,
        key: str,
        where: str,
        valid: tuple[str, ...],
        default: str | None = None,
        required: bool = False,
    ) -> str | None:
        dotted = f"{where}.{key}" if where else key
        if key not in table:
            if required:
                self.missing(dotted, f"one of {', '.join(valid)}")
            return default
        value = table[key]
        if value not in valid:
            hint = did_you_mean(show_key(value), valid, n=2)
            self.error(dotted, value, f"{hint}valid: {', '.join(valid)}")
            return default
        return value

    def number_table(self, table: Any, dotted: str, what: str) -> tuple[dict[str, float], bool]:
        """A table ``name = number`` (``what``: what the names are, for the message): its valid
        entries, and whether all of it was valid."""
        if not isinstance(table, Mapping):
            self.error(dotted, table, f"must be a table of {what} = number")
            return {}, False
        values: dict[str, float] = {}
        ok = True
        for name in table:
            value = self.number(table, name, dotted)
            if value is None:
                ok = False
            else:
                values[name] = value
        return values, ok

    def vector3(self, value: Any, dotted: str, bound: float) -> tuple[float, float, float] | None:
        """A list of 3 finite numbers [m], each within [-bound, bound]."""
        if (
            not isinstance(value, list)
            or len(value) != 3
            or any(isinstance(x, bool) or not isinstance(x, int | float) for x in value)
        ):
            self.error(dotted, value, "must be a list of 3 numbers [m] (x forward, y starboard, z down)")
            return None
        if not all(is_finite(x) and abs(x) <= bound for x in value):
            self.error(dotted, value, f"each of the 3 numbers must be in [-{bound:g}, {bound:g}] m")
            return None
        return (float(value[0]), float(value[1]), float(value[2]))

    def vehicle_name(self, value: Any, dotted: str, names: tuple[str, ...]) -> str | None:
        if not isinstance(value, str) or value not in names:
            hint = did_you_mean(show_key(value), names, n=2)
            self.error(dotted, value, f"unknown vehicle; {hint}valid: {', '.join(names) or '(none)'}")
            return None
        return value

    def pair(self, value: Any, dotted: str, names: tuple[str, ...]) -> tuple[str, str] | None:
        if not isinstance(value, list) or len(value) != 2 or not all(isinstance(x, str) for x in value):
            self.error(dotted, value, f"must be a pair of vehicle names, e.g. {list(names[:2])}")
            return None
        a = self.vehicle_name(value[0], dotted + "[0]", names)
        b = self.vehicle_name(value[1], dotted + "[1]", names)
        if a is None or b is None:
            return None
        if a == b:
            self.error(dotted, value, "a link joins two different vehicles")
            return None
        return a, b
