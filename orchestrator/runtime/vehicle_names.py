"""What a scenario's ``[[vehicles]] name`` may be: an identifier, short, and none of the names that
already mean something else in the same namespace (``[disturbances.all]``; the fixed frames of MCAP
recordings and of the live view, where every vehicle's frame is named after it)."""

from __future__ import annotations

from typing import Any

from orchestrator.runtime.disturbances import ALL_VEHICLES

MAX_NAME_CHARS = 64
RESERVED_NAMES: dict[str, str] = {
    ALL_VEHICLES: f"[disturbances.{ALL_VEHICLES}], every vehicle",
    "world": "the root frame of MCAP recordings and of the live view (z up)",
    "ned": "the north-east-down frame of MCAP recordings and of the live view",
}


def name_problem(name: Any) -> str | None:
    """Why ``name`` cannot name a vehicle (the checker's message), or None."""
    if not isinstance(name, str) or not name.isidentifier() or len(name) > MAX_NAME_CHARS:
        return f'must be an identifier (letters, digits, _) of at most {MAX_NAME_CHARS} characters, e.g. "F1"'
    if name in RESERVED_NAMES:
        return f"{name!r} is reserved: {RESERVED_NAMES[name]} (reserved: {list(RESERVED_NAMES)})"
    return None
