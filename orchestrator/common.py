"""What every role of the orchestrator shares, importing nothing of the project: where the shipped
scenarios are, close-match hints for error messages, and how a number is printed in a table."""

from __future__ import annotations

import difflib
import math
from collections.abc import Sequence
from pathlib import Path

SCENARIOS_DIR = Path(__file__).resolve().parents[1] / "scenarios"
"""The shipped scenarios (`scenarios/` at the top of the repository)."""


def close_matches(name: str, candidates: Sequence[str], n: int = 5) -> list[str]:
    """Up to n names among candidates close to name, for an error message: difflib's close matches
    first, then case-insensitive, dotted-suffix and substring matches."""
    candidates = list(candidates)
    found = difflib.get_close_matches(name, candidates, n=n, cutoff=0.5)
    low = name.lower()
    for c in candidates:
        if len(found) >= n:
            break
        if c not in found and (c.lower() == low or c.lower().endswith("." + low) or low in c.lower()):
            found.append(c)
    return found


def did_you_mean(value: str, valid: Sequence[str], n: int = 3) -> str:
    """The hint 'did you mean a, b? ' naming up to n close matches of value among valid; the empty
    string when none is close."""
    close = close_matches(value, valid, n=n)
    return f"did you mean {', '.join(close)}? " if close else ""


def format_number(value: float | int | None, spec: str = ".3f") -> str:
    """A number for a text table: '-' for a missing value (None or NaN), 'inf' / '-inf' for an
    infinite one, else format(value, spec)."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if isinstance(value, float) and math.isinf(value):
        return "inf" if value > 0 else "-inf"
    return format(value, spec)
