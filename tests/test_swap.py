"""Swapping plants never touches the controllers: they see only the canonical interface.

scenarios/swap/case2_remus.toml (every vehicle on the REMUS-100 pythonfmu plant) and
scenarios/swap/case2_mixed.toml (the leader on REMUS, the followers on the reference C plant) are the
paper's case 2 with event-triggered communication (scenarios/paper/case2_event.toml) with only the
vehicles' `plant` changed. The quick test checks that; the slow ones run them and check the formation.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
CASE2 = ROOT / "scenarios" / "paper" / "case2_event.toml"
SWAPS = {
    "case2_remus": (
        ROOT / "scenarios" / "swap" / "case2_remus.toml",
        dict.fromkeys(("L", "F1", "F2", "F3"), "remus100"),
    ),
    "case2_mixed": (
        ROOT / "scenarios" / "swap" / "case2_mixed.toml",
        {"L": "remus100", "F1": "auv5dof-fmi2", "F2": "auv5dof-fmi2", "F3": "auv5dof-fmi2"},
    ),
    "case2_ssp": (
        ROOT / "scenarios" / "swap" / "case2_ssp.toml",
        {"L": "auv5dof-fmi2", "F1": "auv-system", "F2": "auv-system", "F3": "auv-system"},
    ),
}
TOLERANCE = 0.5  # formation error bound after the transients [m]
# Windows after the transients [s]: 30 s after the start, then from 10 s after the last disruption
# of phase 2 (formation change at 100 s, links cut 120-150 s) to the end.
STEADY_WINDOWS = ((30.0, 100.0), (160.0, 200.0))


def _toml(path: Path) -> dict:
    return tomllib.loads(path.read_text(encoding="utf-8"))


@pytest.mark.parametrize("name", sorted(SWAPS))
def test_only_the_plants_differ_from_case2_event(name):
    from orchestrator.runtime.scenario import load_scenario

    path, plants = SWAPS[name]
    base, swap = _toml(CASE2), _toml(path)
    assert swap["agent"] == base["agent"]  # the controller section, identical
    others = [{k: v for k, v in doc.items() if k != "vehicles"} for doc in (swap, base)]
    assert others[0] == others[1]  # simulation, formation, topology, network, disturbances, events
    assert [v["plant"] for v in swap["vehicles"]] == [plants[v["name"]] for v in swap["vehicles"]]
    strip = [{k: v for k, v in veh.items() if k != "plant"} for veh in swap["vehicles"]]
    assert strip == [{k: v for k, v in veh.items() if k != "plant"} for veh in base["vehicles"]]
    # the resolved agent configurations the control stack receives are the same, vehicle by vehicle
    sb, ss = load_scenario(CASE2), load_scenario(path)
    assert [v.agent for v in ss.vehicles] == [v.agent for v in sb.vehicles]
    assert [v.plant for v in ss.vehicles] == [plants[v.name] for v in ss.vehicles]


def formation_errors(run_dir: Path, scenario) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Per-follower || p_i - (p_0 + R(psi_0) d_i(t)) || [m] from timeseries.csv, with p_0 the leader's
    reference, psi_0 its path heading atan2(ydot_0, xdot_0) and d_i(t) the offsets in force."""
    from orchestrator.runtime import metrics

    path = run_dir / "timeseries.csv"
    header = path.read_text(encoding="utf-8").split("\n", 1)[0].split(",")
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    col = {n: data[:, i] for i, n in enumerate(header)}
    t = col["time"]
    p0, psi0, from_reference = metrics.leader_path(col.get, scenario.leader)
    assert from_reference, "the leader's reference diagnostics (ref_x.., ref_vx, ref_vy) are recorded"
    errors = {}
    for n in scenario.followers:
        changes = [(0, scenario.offsets[n])] + [
            (metrics.first_row_at(t, e.step * scenario.simulation.step), e.data["offsets"][n])
            for e in scenario.events
            if e.kind == "formation" and n in e.data["offsets"]
        ]
        d = metrics.offset_series(len(t), changes)
        pos = np.column_stack([col[f"{n}.{c}"] for c in "xyz"])
        errors[n] = metrics.formation_errors(pos, p0, psi0, d)
    return t, errors


@pytest.fixture(scope="module")
def swap_runs(tmp_path_factory) -> dict:
    """Each swap scenario run once, in-process: name -> (result, times, per-follower errors)."""
    from orchestrator.runtime.master import run_scenario
    from orchestrator.runtime.scenario import load_scenario

    cache: dict = {}

    def get(name: str):
        if name not in cache:
            scenario = load_scenario(SWAPS[name][0])
            out = tmp_path_factory.mktemp(name)
            result = run_scenario(scenario, agents="inprocess", out_dir=out)
            t, errors = formation_errors(out, scenario) if result.step > 0 else (np.zeros(0), {})
            cache[name] = (scenario, result, t, errors)
        return cache[name]

    return get


def steady(t: np.ndarray, err: np.ndarray) -> list[np.ndarray]:
    return [err[(t >= a) & (t < b)] for a, b in STEADY_WINDOWS]


@pytest.mark.slow
@pytest.mark.parametrize("name", ["case2_remus", "case2_mixed", "case2_ssp"])
def test_swapped_formation_converges(name, swap_runs):
    """The run completes, and every follower converges to the formation after each transient: within
    TOLERANCE at least 95% of the time in the steady windows, and at the end."""
    scenario, result, t, errors = swap_runs(name)
    assert result.completed, result.stopped_reason
    assert math.isclose(t[-1] + scenario.simulation.step, scenario.simulation.stop_time)
    for n, err in errors.items():
        assert np.all(np.isfinite(err)), n
        assert err[0] > 1.0  # it starts out of formation: there is something to converge
        for (a, b), window in zip(STEADY_WINDOWS, steady(t, err), strict=True):
            inside = float(np.mean(window < TOLERANCE))
            print(
                f"{name} {n} [{a:g}, {b:g}) s: max {window.max():.3f} m, rms "
                f"{np.sqrt(np.mean(window**2)):.3f} m, {inside:.1%} of the time within {TOLERANCE} m"
            )
            assert inside >= 0.95, f"{name}: {n} within {TOLERANCE} m only {inside:.1%} of [{a:g}, {b:g}) s"
        assert err[-1] < TOLERANCE, f"{name}: {n} final formation error {err[-1]:.3f} m"


@pytest.mark.slow
@pytest.mark.parametrize("name", ["case2_remus", "case2_mixed", "case2_ssp"])
def test_swapped_formation_stays_within_bound(name, swap_runs):
    """The issue's criterion: after the transients the formation error never exceeds TOLERANCE."""
    _, result, t, errors = swap_runs(name)
    assert result.completed, result.stopped_reason
    for n, err in errors.items():
        for (a, b), window in zip(STEADY_WINDOWS, steady(t, err), strict=True):
            worst = window.max()
            assert worst < TOLERANCE, f"{name}: {n} formation error {worst:.3f} m in [{a:g}, {b:g}) s"
