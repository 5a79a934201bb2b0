"""Acceptance: scenarios/beyond/case2_shared_acoustic.toml (the paper's case 2 with its formation change
and link cuts, on the shared acoustic channel at 490 bit/s, TDMA, 5 % extra loss, the planned leader
and the predictive followers) holds every follower's steady formation error within 0.5 m (the measure
of tests/test_paper.py: outside 10 s after t = 0, 100, 120 and 150 s) while the fleet sends at least
99.5 % fewer messages than the paper's periodic scheme (4 x 20000)."""

from __future__ import annotations

import numpy as np
import pytest

from orchestrator.analysis import measures, rundir
from orchestrator.common import SCENARIOS_DIR
from orchestrator.runtime.master import run_scenario
from orchestrator.runtime.scenario import load_scenario

pytestmark = pytest.mark.slow

STEADY_FORMATION_ERROR_M = 0.5
PERIODIC_FLEET = 4 * 20000
REDUCTION_AT_LEAST = 0.995


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> rundir.Run:
    out = tmp_path_factory.mktemp("shared") / "case2_shared_acoustic"
    run_scenario(load_scenario(SCENARIOS_DIR / "beyond" / "case2_shared_acoustic.toml"), out_dir=out)
    loaded = rundir.load_run(out)
    assert loaded.completed, loaded.summary.get("stopped_reason")
    return loaded


def test_every_followers_steady_formation_error_is_within_half_a_metre(run):
    mask = measures.steady_mask(run.time, measures.run_windows(run))
    worst = {}
    for f in run.followers:
        e = measures.formation_error(run, f)
        assert np.isfinite(e).all()
        worst[f] = float(np.max(e[mask]))
    assert len(worst) == 3
    assert max(worst.values()) <= STEADY_FORMATION_ERROR_M, worst


def test_the_fleet_sends_at_least_99_5_percent_fewer_messages_than_the_periodic_scheme(run):
    total = sum(v["broadcasts"] for v in run.summary["vehicles"].values())
    assert 0 < total <= (1.0 - REDUCTION_AT_LEAST) * PERIODIC_FLEET, total
    # the channel was the shared one, and the link cuts happened
    assert run.scenario["network"]["model"] == "shared_acoustic"
    assert run.summary["network"]["dropped_link_down"] > 0
