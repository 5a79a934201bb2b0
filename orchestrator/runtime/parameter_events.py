"""The ``set_parameter`` events of a scenario, checked at load: an agent's change is applied to its
configuration and checked as the agent checks it when the event fires (``agents.agent
.apply_set_parameter``), one event after the other in the order they apply; a plant's value obeys
the rules of a plant parameter (runtime/fmu_ref.py: 32-bit integers, a builtin's mass and inertia
> 0). The plant's variable itself (that it exists and is tunable) is checked when the plants are
opened, before the first step.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from agents.agent import apply_set_parameter, settable_keys, validate_agent_config
from orchestrator.common import cut_message
from orchestrator.runtime.checker import Checker
from orchestrator.runtime.fmu_ref import check_plant_parameter
from orchestrator.runtime.limits import agent_number_problem


@dataclass(frozen=True)
class EventTarget:
    """What a set_parameter event needs to know of its vehicle."""

    builtin: str | None  # the builtin plant's name (None: an FMU given by path)
    agent: dict | None  # its agent config as handed to make_agent (None: not checked)


def check_parameter_events(
    chk: Checker, targets: Mapping[str, EventTarget], events: Sequence[tuple[str, int, float, dict]]
) -> None:
    """``events``: (dotted key of the event, e.g. "events[3] (set_parameter)", step, time [s], its
    data) in the order they apply; the set_parameter ones are checked against ``targets``."""
    resolved: dict[str, dict | None] = {}
    for key, _step, time, data in events:
        name = data.get("vehicle")
        target = targets.get(name) if isinstance(name, str) else None
        if target is None or "target" not in data:
            continue
        pname, value = data["name"], data["value"]
        if data["target"] == "plant":
            check_plant_parameter(chk, target.builtin, pname, value, key + ".value")
            continue
        if target.agent is None:
            continue
        if name not in resolved:
            try:
                resolved[name] = validate_agent_config(copy.deepcopy(target.agent), "agent")
            except Exception:  # reported with the vehicle
                resolved[name] = None
        if resolved[name] is None:
            continue
        valid = settable_keys(resolved[name])
        if pname not in valid:
            chk.error(key + ".name", pname, f"{name}'s agent cannot change it; valid: {', '.join(valid)}")
            continue
        why = agent_number_problem(pname, value)  # the bound of the agent tables at load
        if why:
            chk.error(key + ".value", value, why)
            continue
        try:
            resolved[name] = apply_set_parameter(resolved[name], pname, value)
        except ValueError as exc:
            chk.error(
                key + ".value", value, f"applied to {name}'s agent at t = {time:g} s: {cut_message(str(exc))}"
            )
