"""What a scenario's ``[[vehicles]] name`` may be: an ASCII identifier, short, and none of the names that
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
    # ASCII: a name is part of Zenoh keys, MCAP topics and the message paths of the Foxglove /
    # Lichtblick layout, whose grammar takes only [A-Za-z0-9_-] in a topic
    if (
        not isinstance(name, str)
        or not (name.isascii() and name.isidentifier())
        or len(name) > MAX_NAME_CHARS
    ):
        return (
            f"must be an ASCII identifier (letters A-Z a-z, digits, _; not starting with a digit) of at most "
            f'{MAX_NAME_CHARS} characters, e.g. "F1"'
        )
    if name in RESERVED_NAMES:
        return f"{name!r} is reserved: {RESERVED_NAMES[name]} (reserved: {list(RESERVED_NAMES)})"
    return None
