"""FMU inputs of every FMI type: their values checked and converted, and input files (:class:`InputTable`).

The semantics are the FMI standard's and FMPy's (docs/plants.md, "Inputs"):

- a *discrete* input (variability ``discrete`` or ``tunable``, and every variable that is not
  Real / Float32 / Float64) is piecewise constant: between two rows of an input file it keeps the
  value of the earlier row; a Model Exchange FMU gets it only in Initialization and Event Mode, with
  an event at each change;
- a *continuous* input (a Real / Float32 / Float64 of variability ``continuous``) is interpolated
  linearly between rows; two rows with the same time are a jump (the later row holds from then on);
- before the first row the first row's value holds, after the last row the last one.

Values a variable cannot take are refused by :func:`fmu_value` (type range, whole numbers,
enumeration items, the variable's min / max): the error names where the value came from.
"""

from __future__ import annotations

import bisect
import csv
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from orchestrator.fmi.variables import FLOAT64_TYPES, element_names, resolve, shape, size

FLOAT_TYPES = (*FLOAT64_TYPES, "Float32")
# the whole-number types and their ranges (FMI 2.0 Integer and Enumeration are 32-bit; FMI 3.0's
# Enumeration is an Int64)
INTEGER_RANGES = {
    "Int8": (-(2**7), 2**7 - 1),
    "UInt8": (0, 2**8 - 1),
    "Int16": (-(2**15), 2**15 - 1),
    "UInt16": (0, 2**16 - 1),
    "Int32": (-(2**31), 2**31 - 1),
    "UInt32": (0, 2**32 - 1),
    "Int64": (-(2**63), 2**63 - 1),
    "UInt64": (0, 2**64 - 1),
    "Integer": (-(2**31), 2**31 - 1),
}
SETTABLE_TYPES = (*FLOAT_TYPES, *INTEGER_RANGES, "Boolean", "Enumeration", "String")
INTERPOLATIONS = ("linear", "hold")  # continuous inputs in a Model Exchange step (docs/plants.md)

Value = float | int | bool | str


def is_discrete(var: Any) -> bool:
    """Whether an input is piecewise constant (set at events only in Model Exchange)."""
    return var.type not in FLOAT_TYPES or var.variability in ("discrete", "tunable", "fixed")


def _enumeration_values(var: Any) -> list[int]:
    declared = getattr(var, "declaredType", None)
    return [int(item.value) for item in getattr(declared, "items", None) or []]


def _enumeration_item(var: Any, name: str) -> int | None:
    """The value of the enumeration item called ``name`` (None when no item is)."""
    declared = getattr(var, "declaredType", None)
    for item in getattr(declared, "items", None) or []:
        if item.name == name.strip():
            return int(item.value)
    return None


def _limit(var: Any, attr: str) -> float | None:
    v = getattr(var, attr, None)
    if v is None and getattr(var, "declaredType", None) is not None:
        v = getattr(var.declaredType, attr, None)
    try:
        return None if v is None else float(v)
    except (TypeError, ValueError):
        return None


def valid_values(var: Any, fmi_version: str) -> str:
    """What a variable takes, for error messages."""
    t = var.type
    if t == "Boolean":
        return "a Boolean: true / false / 1 / 0"
    if t == "String":
        return "any text"
    if t == "Enumeration":
        items = getattr(getattr(var, "declaredType", None), "items", None) or []
        listed = ", ".join(f"{i.value} ({i.name})" for i in items)
        return (
            f"the value of an item of {var.declaredType.name if var.declaredType else 'its type'}: {listed}"
        )
    lo, hi = _limit(var, "min"), _limit(var, "max")
    bounds = f" within [{lo:g}, {hi:g}]" if lo is not None and hi is not None else ""
    bounds = bounds or (f" >= {lo:g}" if lo is not None else f" <= {hi:g}" if hi is not None else "")
    if t in INTEGER_RANGES:
        a, b = INTEGER_RANGES[t]
        return f"a whole number in [{a}, {b}] ({t}){bounds}"
    return f"a finite number ({t}){bounds}"


def fmu_value(var: Any, value: Value, where: str, fmi_version: str = "3") -> Value:
    """``value`` (a number, a bool or text) as variable ``var`` takes it; ValueError naming ``where``,
    the value and what is valid otherwise."""
    t = var.type

    def bad() -> ValueError:
        return ValueError(f"{where}: {value!r} for {var.name!r}; valid: {valid_values(var, fmi_version)}")

    if t == "String":
        return str(value)
    if isinstance(value, str):
        named = _enumeration_item(var, value) if t == "Enumeration" else None
        if named is not None:  # an item by its name (as an SSP parameter value gives it)
            return named
        value = parse_number(value, bad)
    if t == "Boolean":
        if isinstance(value, bool):
            return value
        if value in (0, 1):
            return bool(value)
        raise bad()
    if isinstance(value, bool):
        value = int(value)
    if not (isinstance(value, int) or math.isfinite(value)):
        raise bad()
    if t in FLOAT_TYPES:
        v = float(value)
        if t == "Float32" and abs(v) > 3.4028234663852886e38:
            raise bad()
        lo, hi = _limit(var, "min"), _limit(var, "max")
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            raise bad()
        return v
    if isinstance(value, float):
        if not value.is_integer():
            raise bad()
        value = int(value)
    if t == "Enumeration":
        items = _enumeration_values(var)
        if (items and value not in items) or not -(2**63) <= value < 2**63:
            raise bad()
        return value
    if t not in INTEGER_RANGES:
        raise ValueError(f"{where}: {var.name!r} has type {t}, which auv-cosim does not set")
    a, b = INTEGER_RANGES[t]
    lo, hi = _limit(var, "min"), _limit(var, "max")
    if not a <= value <= b or (lo is not None and value < lo) or (hi is not None and value > hi):
        raise bad()
    return value


def parse_number(text: str, bad: Any) -> Value:
    """A cell as a number: a whole number stays an exact int (Int64 / UInt64 need every digit),
    true / false are booleans; ``bad()`` is the error otherwise."""
    s = text.strip()
    low = s.lower()
    if low in ("true", "false"):
        return low == "true"
    try:
        return int(s)
    except ValueError:
        pass
    try:
        return float(s)
    except ValueError:
        raise bad() from None


class InputTable:
    """Inputs from a cross-check CSV: a header row (first column time, then variable names), one row per
    instant; rows with equal times are a jump. Cells are kept as text until :meth:`bind` gives each
    column its variable (an FMI 3.0 array column holds its values in one cell, space-separated).

    Without :meth:`bind` every column is a continuous number (interface-map canonical inputs)."""

    def __init__(self, path: Path) -> None:
        path = Path(path)
        if not path.is_file():
            raise ValueError(f"{path}: input CSV not found")
        with path.open(newline="", encoding="utf-8") as f:
            rows = [r for r in csv.reader(f) if r and not r[0].lstrip().startswith("#")]
        if len(rows) < 2:
            raise ValueError(f"{path}: expected a header row and at least one data row")
        header = [h.strip().strip('"') for h in rows[0]]
        if len(header) < 2:
            raise ValueError(f"{path}: header {header} has no input columns (first column is time)")
        dupes = sorted({h for h in header[1:] if header[1:].count(h) > 1})
        if dupes:
            raise ValueError(f"{path}: column(s) {dupes} appear more than once; valid: each input once")
        self.path = path
        self.header = header[1:]
        self.time: list[float] = []
        self.cells: list[list[str]] = [[] for _ in self.header]
        for n, row in enumerate(rows[1:], start=2):
            if len(row) != len(header):
                raise ValueError(f"{path}: line {n} has {len(row)} fields, the header has {len(header)}")
            try:
                t = float(row[0])
            except ValueError:
                raise ValueError(f"{path}: line {n}: time {row[0]!r} is not a number") from None
            if not math.isfinite(t):
                raise ValueError(f"{path}: line {n}: time {row[0]!r}; valid: a finite number")
            if self.time and t < self.time[-1]:
                raise ValueError(f"{path}: line {n}: time {t} decreases (previous {self.time[-1]})")
            self.time.append(t)
            for c, v in zip(self.cells, row[1:], strict=True):
                c.append(v.strip())
        self.names = list(self.header)
        self.discrete = [False] * len(self.names)
        self.columns: list[list[Value]] = []
        self._numeric_error: ValueError | None = None
        try:
            for j, name in enumerate(self.header):
                column: list[Value] = []
                for n, cell in enumerate(self.cells[j], start=2):
                    v = parse_number(cell, lambda n=n, c=cell, m=name: self._bad(n, m, c, "a number"))
                    if isinstance(v, bool) or not math.isfinite(v):
                        raise self._bad(n, name, cell, "a finite number")
                    column.append(float(v))
                self.columns.append(column)
        except ValueError as e:  # text cells: fine once bound to String / Boolean inputs
            self._numeric_error, self.columns = e, []

    def drop(self, columns: Sequence[str]) -> None:
        """Leave out the named columns (before :meth:`bind`): FMPy ignores columns that are not inputs."""
        gone = set(columns)
        keep = [j for j, name in enumerate(self.header) if name not in gone]
        self.header = [self.header[j] for j in keep]
        self.cells = [self.cells[j] for j in keep]
        if self.columns:
            self.columns = [self.columns[j] for j in keep]
        self.names = list(self.header)
        self.discrete = [False] * len(self.names)

    def check_numbers(self) -> None:
        """ValueError naming the line and column unless every cell is a finite number (an unbound
        table: interface-map canonical inputs)."""
        if self._numeric_error is not None:
            raise self._numeric_error

    def _bad(self, line: int, column: str, cell: str, valid: str) -> ValueError:
        return ValueError(f"{self.path}: line {line}, column {column!r}: {cell!r}; valid: {valid}")

    def bind(self, by_name: dict[str, Any], fmi_version: str) -> None:
        """Give each column its FMU input (``by_name``: the model's variables by name): a scalar, an
        element ``a[i]``, or a whole array ``a`` (one cell of space-separated values, row-major). The
        values are converted to the variable's type and checked (:func:`fmu_value`); ``names``
        becomes the scalars set (array columns expanded to their elements)."""
        names: list[str] = []
        columns: list[list[Value]] = []
        discrete: list[bool] = []
        for j, name in enumerate(self.header):
            var = by_name.get(name)
            if var is not None and shape(var):
                parts = element_names(var)
            else:
                e = resolve(name, by_name)
                var = e.variable if e is not None else var
                parts = [name]
            if var is None:
                raise ValueError(f"{self.path}: column {name!r} is not a variable of the FMU")
            cols: list[list[Value]] = [[] for _ in parts]
            for n, cell in enumerate(self.cells[j], start=2):
                values = cell.split() if len(parts) > 1 and var.type != "String" else [cell]
                if len(values) != len(parts):
                    raise self._bad(
                        n, name, cell, f"{size(var)} space-separated values (the array {name}, row-major)"
                    )
                where = f"{self.path}: line {n}, column {name!r}"
                for c, v in zip(cols, values, strict=True):
                    c.append(fmu_value(var, v, where, fmi_version))
            names += parts
            columns += cols
            discrete += [is_discrete(var)] * len(parts)
        self.names, self.columns, self.discrete = names, columns, discrete
        self._numeric_error = None

    def _row(self, t: float) -> int:
        """The last row at or before t (-1 before the first row)."""
        return bisect.bisect_right(self.time, t + 1e-12 * max(1.0, abs(t))) - 1

    def values(self, t: float) -> list[Value]:
        """Every column at t: continuous ones interpolated, discrete ones held; after a jump at t."""
        ts = self.time
        i = self._row(t)
        if i < 0:
            return [c[0] for c in self.columns]
        if i >= len(ts) - 1 or ts[i + 1] == ts[i]:
            return [c[i] for c in self.columns]
        w = (t - ts[i]) / (ts[i + 1] - ts[i])
        return [
            c[i] if d else c[i] + w * (c[i + 1] - c[i])  # type: ignore[operator]
            for c, d in zip(self.columns, self.discrete, strict=True)
        ]

    def before(self, t: float) -> list[Value]:
        """Every column just before t: continuous ones the left limit of a jump at t, discrete ones the
        value held up to t (the value a step ending at t was taken with)."""
        ts = self.time
        j = bisect.bisect_left(ts, t - 1e-12 * max(1.0, abs(t)))  # the first row at (or after) t
        if j == 0:
            return [c[0] for c in self.columns]
        if j >= len(ts):
            return [c[-1] for c in self.columns]
        i = j - 1
        w = min(1.0, (t - ts[i]) / (ts[j] - ts[i])) if ts[j] > ts[i] else 1.0
        return [
            c[i] if d else c[i] + w * (c[j] - c[i])  # type: ignore[operator]
            for c, d in zip(self.columns, self.discrete, strict=True)
        ]

    def events(self, t0: float, t1: float) -> list[float]:
        """The input events strictly inside (t0, t1): jumps (repeated times) and discrete changes."""
        out = []
        eps = 1e-12 * max(1.0, abs(t1))
        for k in range(1, len(self.time)):
            t = self.time[k]
            if not t0 + eps < t < t1 - eps:
                continue
            jump = self.time[k - 1] == t
            changed = any(d and c[k] != c[k - 1] for c, d in zip(self.columns, self.discrete, strict=True))
            if (jump or changed) and (not out or out[-1] != t):
                out.append(t)
        return out
