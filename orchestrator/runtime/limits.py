"""The limits of a scenario (docs/scenarios.md, "Limits"): how many steps a run may have, how much
memory its results may need, and the ranges of initial states and offsets, checked at load before
anything is allocated.

The memory estimate is the run's own arrays: the recorder's time series (one row of 8-byte values
per step: ``time``, then per vehicle its states, commands, disturbances and agent diagnostics) and
each vehicle's table of disturbances (an array, and the rows of Python floats the master steps
through).
"""

from __future__ import annotations

import math

from agents.agent import AGENT_DIAGNOSTICS
from agents.messages import COMMAND_NAMES, DISTURBANCE_NAMES, MEASUREMENT_NAMES
from agents.tracking import Tracker
from orchestrator.runtime.checker import Checker

MAX_STEPS = 10**7
"""A run has at most this many communication steps (stop_time / step)."""
MAX_VEHICLES = 256
"""A scenario has at most this many vehicles: the agents' configs are checked against the whole
formation (each follower's offsets table), so loading grows with the square of the fleet; a larger
fleet is refused before that work starts."""
MAX_RUN_MEMORY = 4 * 1024**3
"""The estimated memory of a run's results is at most this many bytes (4 GiB)."""
COLUMNS_PER_VEHICLE = (
    len(MEASUREMENT_NAMES)
    + len(COMMAND_NAMES)
    + len(DISTURBANCE_NAMES)
    + len(AGENT_DIAGNOSTICS)
    + len(Tracker.diagnostic_names)
)
"""Columns of timeseries.csv per vehicle (after the one ``time`` column)."""
DISTURBANCE_BYTES_PER_STEP = 8 * len(DISTURBANCE_NAMES) + 56 + 8 + 32 * len(DISTURBANCE_NAMES)
"""Bytes per vehicle and step of its disturbance table: the array row, and the row as a list of floats."""

POSITION_BOUND = 1e6
"""|x|, |y|, |z| of an initial state and each component of a formation offset [m]."""
INITIAL_STATE_BOUNDS: dict[str, float] = {
    "x": POSITION_BOUND,
    "y": POSITION_BOUND,
    "z": POSITION_BOUND,
    "theta": 2 * math.pi * 1000,
    "psi": 2 * math.pi * 1000,
    "u": 1e3,
    "v": 1e3,
    "w": 1e3,
    "q": 1e3,
    "r": 1e3,
}
"""The largest magnitude of each initial state [m, rad, m/s, rad/s]."""

_GIB = 1024**3


def run_memory(steps: int, vehicles: int) -> tuple[int, int, int]:
    """(bytes in all, bytes of the time series, columns of the time series) of a run."""
    columns = 1 + vehicles * COLUMNS_PER_VEHICLE
    series = steps * columns * 8
    return series + steps * vehicles * DISTURBANCE_BYTES_PER_STEP, series, columns


def check_run_cost(chk: Checker, stop_time: float, step: float, steps: int, vehicles: int) -> bool:
    """Whether a run of ``steps`` steps with ``vehicles`` vehicles fits MAX_RUN_MEMORY (reported,
    with the numbers, when it does not)."""
    total, series, columns = run_memory(steps, max(vehicles, 1))
    if total <= MAX_RUN_MEMORY:
        return True
    chk.error(
        "simulation.stop_time",
        stop_time,
        f"a run of {steps} steps of {step} s with {vehicles} vehicle(s) needs about {total / _GIB:.1f} GiB "
        f"for its results ({steps} steps x {columns} columns x 8 bytes = {series / _GIB:.1f} GiB of time "
        f"series, and the disturbance tables); at most {MAX_RUN_MEMORY / _GIB:.0f} GiB: shorten the run "
        f"or use a larger step",
    )
    return False


AGENT_NUMBER_BOUND = 1e6
"""Every number of an agent table (gains, limits, thresholds, path parameters, times) is at most
this in magnitude: a gain of 1e300 is refused at load, not found when the run blows up."""
UNBOUNDED_PREFIX = "tracking.limits."
"""The command limits may be larger (1e12: no saturation, as ``experiment methods`` sets them)."""


def check_agent_numbers(chk: Checker, doc: dict) -> None:
    """Refuse, once where it is written (``agent.<...>`` for the shared tables, ``vehicles[i]
    (name).agent.<...>`` for a vehicle's own), any number of an agent table beyond
    AGENT_NUMBER_BOUND (``tracking.limits`` excepted)."""
    tables = [("agent", doc.get("agent"))]
    for i, v in enumerate(doc.get("vehicles", []) if isinstance(doc.get("vehicles"), list) else []):
        if isinstance(v, dict):
            tables.append((f"vehicles[{i}] ({v.get('name')}).agent", v.get("agent")))
    for where, table in tables:
        for dotted, value in _numbers(table, where):
            key = dotted.split(".agent.", 1)[-1] if ".agent." in dotted else dotted.split("agent.", 1)[-1]
            key = key.split(".", 1)[1] if key.startswith(("leader.", "follower.")) else key
            why = agent_number_problem(key, value)
            if why:
                chk.error(dotted, value, why)


def agent_number_problem(key: str, value: object) -> str | None:
    """Why the number ``value`` of the agent key ``key`` (e.g. ``consensus.k_i0``: at load, or set
    by a set_parameter event) is refused, or None: beyond AGENT_NUMBER_BOUND, ``tracking.limits``
    excepted."""
    if isinstance(value, bool) or not isinstance(value, int | float) or key.startswith(UNBOUNDED_PREFIX):
        return None
    if (isinstance(value, int) or math.isfinite(value)) and abs(value) > AGENT_NUMBER_BOUND:  # ints: any size
        return (
            f"must be within +-{AGENT_NUMBER_BOUND:g} (a gain or threshold of that size is not a setting "
            "of a vehicle)"
        )
    return None


def _numbers(value, dotted: str):
    if isinstance(value, dict):
        for k, v in value.items():
            yield from _numbers(v, f"{dotted}.{k}")
    elif isinstance(value, list | tuple):
        for j, v in enumerate(value):
            yield from _numbers(v, f"{dotted}[{j}]")
    elif isinstance(value, int) and not isinstance(value, bool):
        yield dotted, value
    elif isinstance(value, float) and math.isfinite(value):  # nan and inf are the agent's to refuse
        yield dotted, value


def vehicle_count_fits(chk: Checker, raw_vehicles: object) -> bool:
    """Whether [[vehicles]] has at most MAX_VEHICLES entries (reported, with the count, when not)."""
    if not isinstance(raw_vehicles, list) or len(raw_vehicles) <= MAX_VEHICLES:
        return True
    chk.error("vehicles", f"<{len(raw_vehicles)} vehicles>", f"at most {MAX_VEHICLES} vehicles")
    return False
