"""An FMU's variables as a plant reads and sets them: scalars, the elements of FMI 3.0 arrays, and the
types auv-cosim uses (numbers) or leaves alone (String, Binary, Clock).

An FMI 3.0 array variable ``x`` with dimensions (3,) has the elements ``x[1]`` .. ``x[3]``; a matrix
``A`` (2, 3) has ``A[1,1]`` .. ``A[2,3]`` in the standard's row-major order. An element is read
through its array (one get call for the whole array). A name that is itself a variable (FMI 1.0 /
2.0 exports scalarise arrays as ``v[1]``) is that variable.
"""

from __future__ import annotations

import itertools
import math
import re
from dataclasses import dataclass
from typing import Any

FLOAT64_TYPES = ("Real", "Float64")  # read and set as doubles (fmi2GetReal / fmi3GetFloat64)
NUMERIC_TYPES = (
    *FLOAT64_TYPES,
    "Float32",
    "Integer",
    "Int8",
    "UInt8",
    "Int16",
    "UInt16",
    "Int32",
    "UInt32",
    "Int64",
    "UInt64",
    "Boolean",
    "Enumeration",
)
_ELEMENT = re.compile(r"^(?P<array>.+)\[(?P<index>\s*\d+\s*(?:,\s*\d+\s*)*)\]$")


@dataclass(frozen=True)
class Element:
    """One scalar a plant reads or sets: a scalar variable (``index`` None) or an array element
    (``index``: its position in the array's row-major values, 0-based)."""

    name: str
    variable: Any  # fmpy.model_description.ModelVariable
    index: int | None = None


def shape(var: Any) -> tuple[int, ...]:
    """The dimensions of a variable (() for a scalar)."""
    return tuple(getattr(var, "shape", None) or ())


def size(var: Any) -> int:
    """The number of values of a variable (1 for a scalar)."""
    return math.prod(shape(var))


def element_names(var: Any) -> list[str]:
    """``var.name`` for a scalar; ``name[i]`` / ``name[i,j]`` (1-based, row-major) for an array."""
    dims = shape(var)
    if not dims:
        return [var.name]
    return [
        f"{var.name}[{','.join(str(i + 1) for i in index)}]"
        for index in itertools.product(*(range(d) for d in dims))
    ]


def elements(var: Any) -> list[Element]:
    """The scalars of a variable: itself, or each element of an array."""
    if not shape(var):
        return [Element(var.name, var)]
    return [Element(n, var, i) for i, n in enumerate(element_names(var))]


def resolve(name: str, by_name: dict[str, Any]) -> Element | None:
    """The scalar ``name`` denotes: a scalar variable, or an element ``a[i]`` / ``a[i,j]`` of an array
    variable ``a`` within its dimensions; None when there is none."""
    var = by_name.get(name)
    if var is not None:
        return Element(name, var) if not shape(var) else None
    m = _ELEMENT.match(name)
    if m is None:
        return None
    var = by_name.get(m["array"])
    dims = shape(var) if var is not None else ()
    index = [int(i) - 1 for i in m["index"].split(",")]
    if not dims or len(index) != len(dims) or not all(0 <= i < d for i, d in zip(index, dims, strict=True)):
        return None
    flat = 0
    for i, d in zip(index, dims, strict=True):
        flat = flat * d + i
    return Element(element_names(var)[flat], var, flat)


def type_label(var: Any) -> str:
    """The type with the dimensions of an array: ``Float64``, ``Float64[3,3]``."""
    dims = shape(var)
    return f"{var.type}[{','.join(map(str, dims))}]" if dims else str(var.type)


def is_numeric(var: Any) -> bool:
    return var.type in NUMERIC_TYPES


def unused_variables(md: Any) -> list[Any]:
    """The inputs, outputs and parameters of types auv-cosim does not read or set (String, Binary,
    Clock): listed by ``fmu inspect`` and left alone by the plant (they keep their start values)."""
    return [
        v
        for v in md.modelVariables
        if not is_numeric(v) and v.causality in ("input", "output", "parameter", "structuralParameter")
    ]


def clocks(md: Any) -> list[Any]:
    """The Clock variables (FMI 3.0)."""
    return [v for v in md.modelVariables if v.type == "Clock"]
