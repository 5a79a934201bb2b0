"""Every key the loader accepts is documented in docs/scenarios.md: the keys are taken from the
loader's own schema (the validators' resolved defaults), not from a list written here."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from agents.agent import AGENT_DIAGNOSTICS, CONSENSUS_DEFAULTS, FOLLOWER_KEYS, LEADER_KEYS
from agents.messages import COMMAND_NAMES, DISTURBANCE_NAMES, MEASUREMENT_NAMES
from agents.tracking import TRACKING_KEYS, Tracker
from agents.trajectory import TRAJECTORY_TYPES, validate_trajectory_config
from agents.triggers import TRIGGER_TYPES, validate_trigger_config
from orchestrator.runtime.scenario import SIMULATION_KEYS

DOC = (Path(__file__).resolve().parents[1] / "docs" / "scenarios.md").read_text()
CODE = {span for line in DOC.splitlines() for span in re.findall(r"`([^`]+)`", line)}
WORDS = set()
for span in CODE:
    WORDS.update(re.findall(r"[A-Za-z_][A-Za-z0-9_]*", span))

INTERNAL = {"name", "role", "step", "neighbours", "leader_weight", "offsets"}  # set by the orchestrator


def _keys():
    yield from ((f"simulation.{k}", k) for k in SIMULATION_KEYS)
    yield from ((f"agent.{k}", k) for k in (*LEADER_KEYS, *FOLLOWER_KEYS) if k not in INTERNAL)
    yield from ((f"consensus.{k}", k) for k in CONSENSUS_DEFAULTS)
    yield from ((f"tracking.{k}", k) for k in TRACKING_KEYS)
    for t in TRIGGER_TYPES:
        yield f"trigger type {t}", t
        yield from ((f"trigger.{t}.{k}", k) for k in validate_trigger_config({"type": t}))
    for t in TRAJECTORY_TYPES:
        yield f"trajectory type {t}", t
        yield from ((f"trajectory.{t}.{k}", k) for k in validate_trajectory_config({"type": t}))
    for c in (
        *MEASUREMENT_NAMES,
        *COMMAND_NAMES,
        *DISTURBANCE_NAMES,
        *AGENT_DIAGNOSTICS,
        *Tracker.diagnostic_names,
    ):
        yield f"timeseries column {c}", c


@pytest.mark.parametrize("where, key", list(_keys()), ids=lambda x: x)
def test_every_accepted_key_is_documented(where, key):
    assert key in CODE or key in WORDS, (
        f"{where}: `{key}` is accepted by the loader but not in docs/scenarios.md"
    )


def test_the_check_can_fail():
    assert "no_such_key_xyz" not in CODE and "no_such_key_xyz" not in WORDS
