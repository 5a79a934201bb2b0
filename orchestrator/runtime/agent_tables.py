"""The shared agent tables checked where they are written (docs/scenarios.md, "Every agent key").

``[agent]``, ``[agent.leader]`` and ``[agent.follower]`` are merged into every vehicle's agent
table, so an unknown key in one of them would be found once per vehicle; ``check_agent_tables``
reports it once, at the table where it was written, with its close matches, and drops the
per-vehicle repeats of the same key. It also bounds every number of an agent table
(``limits.check_agent_numbers``).
"""

from __future__ import annotations

import copy
import re
from collections.abc import Mapping

from agents.agent import CONSENSUS_DEFAULTS
from agents.tracking import TRACKING_KEYS
from agents.trajectory import TRAJECTORY_TYPES, validate_trajectory_config
from agents.triggers import TRIGGER_TYPES, validate_trigger_config
from orchestrator.common import did_you_mean
from orchestrator.runtime.checker import Checker
from orchestrator.runtime.limits import check_agent_numbers

_UNKNOWN = re.compile(r"unknown key\(s\) \[([^\]]*)\]")


def _valid_keys(section: str, table: dict, shared: dict) -> tuple[str, ...] | None:
    """The keys a ``section`` table may hold (None when its type is not known here)."""
    if section == "consensus":
        return tuple(CONSENSUS_DEFAULTS)
    if section == "tracking":
        return TRACKING_KEYS
    kind = table.get("type", shared.get("type"))
    if section == "trigger":
        kind = kind if kind is not None else "periodic"
        return tuple(validate_trigger_config({"type": kind})) if kind in TRIGGER_TYPES else None
    if section == "trajectory" and kind in TRAJECTORY_TYPES:
        return tuple(validate_trajectory_config({"type": kind}))
    return None


def check_agent_tables(chk: Checker, doc: dict) -> None:
    """The module docstring; call it after the vehicles' agent tables were checked."""
    agent = doc.get("agent")
    reported: set[str] = set()
    if isinstance(agent, dict):
        levels = [("agent", agent, {})]
        levels += [(f"agent.{r}", agent.get(r), agent) for r in ("leader", "follower")]
        for prefix, table, parent in levels:
            if not isinstance(table, dict):
                continue
            for section in ("trigger", "trajectory", "consensus", "tracking"):
                sub = table.get(section)
                if not isinstance(sub, dict):
                    continue
                above = parent.get(section) if isinstance(parent.get(section), dict) else {}
                valid = _valid_keys(section, sub, above)
                for key in sub if valid is not None else ():
                    if key not in valid:
                        hint = did_you_mean(str(key), valid)
                        chk.error(
                            f"{prefix}.{section}.{key}",
                            sub[key],
                            f"unknown key; {hint}valid keys: {', '.join(valid)} (shared by every vehicle "
                            "of this table)",
                        )
                        reported.add(str(key))
    if reported:  # the same key found again in each vehicle's merged table: said once above
        chk.problems[:] = [p for p in chk.problems if not _repeat(p, reported)]
    check_agent_numbers(chk, doc)


def _repeat(problem: str, reported: set[str]) -> bool:
    m = _UNKNOWN.search(problem)
    if m is None or ").agent" not in problem:
        return False
    keys = {k.split(".", 1)[-1] for k in re.findall(r"'([^']*)'", m.group(1))}
    return bool(keys) and keys <= reported


DEFAULT_TYPES = {"trigger": "periodic"}
"""The ``type`` an agent table has when it names none (agents/triggers.py); a trajectory names its own."""


def table_type(name: str, table: Mapping) -> object:
    """The type of the agent table ``name`` (``type`` as written, else its default; None if none)."""
    return table.get("type", DEFAULT_TYPES.get(name))


def merge_agent_tables(base: Mapping, over: Mapping) -> dict:
    """``over`` merged into ``base`` key by key, tables recursively; a table whose type (as
    written, else its default) is not the one of the table it is merged into replaces it: a
    vehicle's periodic trigger does not inherit the thresholds of the shared dynamic trigger, one
    that names the default type explicitly still merges with a shared table that names none, and
    one that names no type takes the shared table's."""
    out = copy.deepcopy(dict(base))
    for k, v in over.items():
        below = out.get(k)
        kind = (
            table_type(k, below) if isinstance(below, Mapping) else None
        )  # a table naming no type: its default
        if isinstance(v, Mapping) and isinstance(below, Mapping) and v.get("type", kind) == kind:
            out[k] = merge_agent_tables(below, v)
        else:
            out[k] = copy.deepcopy(v)
    return out
