"""Acceptance: the paper's six scenarios, run in full by `auv-cosim reproduce` (slow).

- case 1: the paper's method ranking (fosmo-fotsmc best, smo-smc worst) does not hold on our
  reconstruction; the test asserts what docs/results.md explains (the whole-run error is the start
  transient; after it smo-smc is worst);
- case 2: the event-triggered run broadcasts at least 65 % fewer messages than the periodic one for
  every follower, its minimum inter-event time is strictly positive, the steady formation error
  (outside 10 s windows after t = 0, 100, 120 and 150 s) stays within 0.5 m in both runs, and the
  formation holds through the 120-150 s link cuts (no divergence).
"""

from __future__ import annotations

import csv

import numpy as np
import pytest

from orchestrator.analysis import measures, rundir
from orchestrator.analysis.reproduce import reproduce

pytestmark = pytest.mark.slow

STEADY_FORMATION_ERROR_M = 0.5
REDUCTION_AT_LEAST = 0.65
CUT_START_S, CUT_END_S = 120.0, 150.0


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, rundir.Run]:
    out = tmp_path_factory.mktemp("paper")
    results, index, failures = reproduce(out, jobs=2)
    assert failures == {}
    assert index.is_file()
    loaded = {}
    for r in results:
        run = r["run"]
        assert run.completed, f"{r['scenario']}: {run.summary.get('stopped_reason')}"
        loaded[run.path.name] = run
    return loaded


def test_case1_ranking_rmse_and_mae(runs):
    """The paper's ranking (fosmo-fotsmc best, smo-smc worst) does not hold on our reconstruction;
    this asserts what docs/results.md ("Case 1") explains instead.

    Over the whole run the position error is the start transient (the AUV starts 3.6 m off its
    path): more than 95 % of every method's squared error falls in the first 10 s, and the four
    whole-run RMSEs lie within 10 % of each other. After that transient, smo-smc (the integer-order
    baseline) has the largest RMSE and MAE, as the paper says.
    """
    rows = measures.case1_table([runs[k] for k in runs if k.startswith("case1_")])
    assert {r["method"] for r in rows} == {"smo-smc", "fosmo-tsmc", "eso-fotsmc", "fosmo-fotsmc"}
    for name in (k for k in runs if k.startswith("case1_")):
        run = runs[name]
        e = np.linalg.norm(measures.position_error(run, run.vehicles[0]), axis=1)
        start = run.time < measures.CASE1_TRANSIENT_S
        assert np.sum(e[start] ** 2) > 0.95 * np.sum(e**2), name
    rmse = [r["position_rmse_m"] for r in rows]
    assert max(rmse) < 1.10 * min(rmse), rmse
    worst_after_rmse = max(rows, key=lambda r: r["rmse_after_transient_m"])["method"]
    worst_after_mae = max(rows, key=lambda r: r["mae_after_transient_m"])["method"]
    assert worst_after_rmse == "smo-smc" and worst_after_mae == "smo-smc"


def test_case2_event_triggered_broadcasts_at_least_65_percent_fewer(runs):
    rows = measures.table1(runs["case2_periodic"], runs["case2_event"])
    assert len(rows) == 3
    for row in rows:
        assert row["periodic"] == runs["case2_periodic"].summary["steps"]
        assert row["reduction"] >= REDUCTION_AT_LEAST, row
        # never more than the threshold's lower bound allows (L_i / chi_min + 1)
        assert row["event_triggered"] <= row["bound_chi_min"], row


def test_case2_minimum_inter_event_time_is_positive(runs):
    event = runs["case2_event"]
    for f in event.followers:
        assert event.summary["vehicles"][f]["min_inter_event_s"] > 0.0
        instants = event.trigger_times(f)
        assert len(instants) == event.summary["vehicles"][f]["broadcasts"]
        assert np.min(np.diff(instants)) > 0.0


def _steady_max(run, mask) -> dict[str, float]:
    out = {}
    for f in run.followers:
        e = measures.formation_error(run, f)
        assert np.isfinite(e).all()
        out[f] = float(np.max(e[mask]))
    return out


@pytest.mark.parametrize("name", ["case2_periodic", "case2_event"])
def test_case2_steady_formation_error_within_half_a_metre(runs, name):
    """The issue's criterion exactly: outside 10 s windows after t = 0, 100, 120 and 150 s."""
    run = runs[name]
    worst = _steady_max(run, measures.steady_mask(run.time))
    assert max(worst.values()) <= STEADY_FORMATION_ERROR_M, worst


@pytest.mark.parametrize("name", ["case2_periodic", "case2_event"])
def test_case2_formation_holds_through_the_link_cuts(runs, name):
    run = runs[name]
    # the cuts really happened: drops only on the cut links, only while they are down
    with open(run.path / "messages.csv", newline="") as f:
        drops = [m for m in csv.DictReader(f) if m["outcome"] == "dropped_link_down"]
    assert drops
    times = np.array([float(m["time"]) for m in drops])
    assert times.min() >= CUT_START_S - 1e-9 and times.max() < CUT_END_S
    cut = (run.time >= CUT_START_S) & (run.time < CUT_END_S + 10.0)
    after = run.time >= CUT_END_S + 10.0
    for f in run.followers:
        e = measures.formation_error(run, f)
        # no divergence: bounded through the cut, and back within the steady bound afterwards
        assert np.max(e[cut]) <= 2.0 * STEADY_FORMATION_ERROR_M, (f, float(np.max(e[cut])))
        assert np.max(e[after]) <= STEADY_FORMATION_ERROR_M
