"""Acceptance: the paper's six scenarios, run in full by `auv-cosim reproduce` (slow).

- case 1: the whole-run error is the start transient, and after it every method holds the path to
  centimetres (docs/results.md, "Case 1"); under measurement noise (`experiment methods`, condition
  `noise`, 3 seeds) the directions that hold in every seed: the ESO's estimate is the most accurate
  and the integer-order baseline has the largest whole-run error;
- case 2 per method: the control method does not change the communication load (the trigger acts on
  the consensus state, not on the tracking);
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
from orchestrator.analysis.methods import run_methods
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


def test_case1_whole_run_error_is_the_start_transient(runs):
    """The AUV starts 3.6 m off its path: more than 95 % of every method's squared error falls in the
    first 10 s, and after them every method holds the path to a few centimetres."""
    rows = measures.case1_table([runs[k] for k in runs if k.startswith("case1_")])
    assert {r["method"] for r in rows} == {"smo-smc", "fosmo-tsmc", "eso-fotsmc", "fosmo-fotsmc"}
    for name in (k for k in runs if k.startswith("case1_")):
        run = runs[name]
        e = np.linalg.norm(measures.position_error(run, run.vehicles[0]), axis=1)
        start = run.time < measures.CASE1_TRANSIENT_S
        assert np.sum(e[start] ** 2) > 0.95 * np.sum(e**2), name
        assert np.sqrt(np.mean(e[~start] ** 2)) < 0.05, name


@pytest.fixture(scope="module")
def methods_rows(tmp_path_factory) -> tuple[list[dict], list[dict]]:
    """`experiment methods`: the noise condition with 3 seeds, and case 2 with smo-smc."""
    out = tmp_path_factory.mktemp("methods")
    result = run_methods(
        out,
        seeds=3,
        jobs=2,
        select=lambda v: v.condition == "noise" or (v.condition == "case2" and v.method == "smo-smc"),
    )
    assert result.failures == {}
    case1 = [r for r in result.rows if "condition" in r]
    return case1, [r for r in result.rows if "condition" not in r]


def test_noise_directions_that_hold_in_every_seed(methods_rows):
    case1, _ = methods_rows
    seeds = sorted({r["seed"] for r in case1})
    assert len(seeds) == 3
    for seed in seeds:
        by_method = {r["method"]: r for r in case1 if r["seed"] == seed}
        assert all(r["completed"] for r in by_method.values())
        dhat = {m: r["dhat_rmse"] for m, r in by_method.items()}
        assert min(dhat, key=dhat.get) == "eso-fotsmc", (seed, dhat)  # the linear ESO filters the noise
        whole = {m: r["rmse_m"] for m, r in by_method.items()}
        assert max(whole, key=whole.get) == "smo-smc", (seed, whole)


def test_control_method_does_not_change_the_broadcasts(runs, methods_rows):
    """case2_event runs fosmo-fotsmc; the same scenario with smo-smc sends the same messages."""
    _, case2 = methods_rows
    smc = {r["vehicle"]: r["broadcasts"] for r in case2}
    event = runs["case2_event"].summary["vehicles"]
    for follower in runs["case2_event"].followers:
        assert smc[follower] == event[follower]["broadcasts"], follower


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
    worst = _steady_max(run, measures.steady_mask(run.time, measures.run_windows(run)))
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
