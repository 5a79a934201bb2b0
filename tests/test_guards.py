"""No silent divergence: the leaderless relay stays bounded, the divergence guard stops a run that
leaves physics, load warnings name what cannot work, summary.json's steady error and separation."""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
import tomli_w

from agents.consensus import ConsensusGenerator
from agents.messages import ReferenceMessage
from agents.triggers import make_trigger
from orchestrator.runtime import metrics
from orchestrator.runtime.guards import DivergenceGuard, GuardBounds, min_separation, separation_over_time
from orchestrator.runtime.load_warnings import scenario_warnings
from orchestrator.runtime.scenario import ScenarioError, load_scenario

ROOT = Path(__file__).resolve().parents[1]
QUICK = ROOT / "scenarios" / "examples" / "quick_formation.toml"


def _relay_fleet(names, links, leader_links, offsets, *, every_s=8.0, steps=6000, h=0.01):
    """Followers of a leader on a 40 m circle at 0.8 m/s that broadcasts only every ``every_s``
    (a static trigger's silence) while the followers' leader_timeout is 1 s: most of the time every
    follower is leaderless and lives on its neighbours' relay. Returns the largest reference speed
    [m/s] seen."""
    from agents.trajectory import make_trajectory

    path = make_trajectory({"type": "helix", "radius": 40.0, "omega": 0.02})
    gens = {}
    for n in names:
        nbrs = {b if a == n else a: 1.0 for a, b in links if n in (a, b)}
        lw = 1.0 if n in leader_links else 0.0
        gens[n] = ConsensusGenerator(n, h, neighbours=nbrs, leader_weight=lw, offsets=offsets)
    trig = {n: make_trigger({"type": "dynamic", "chi_min": 0.2, "chi_max": 0.5}) for n in names}
    inbox = {n: [] for n in names}
    every = round(every_s / h)
    worst = 0.0
    for k in range(steps):
        t = k * h
        out = {}
        for n, g in gens.items():
            res = g.step(k, t, inbox[n], trig[n], own_position=tuple(offsets[n]))
            out[n] = res.message
            worst = max(worst, math.hypot(*res.reference.velocity))
        inbox = {n: [] for n in names}
        if k % every == 0:
            p, v, _a = path.derivatives(t)
            msg = ReferenceMessage("L", k, t, p, v, math.atan2(v[1], v[0]), role="leader")
            for n in leader_links:
                inbox[n].append(msg)
        for a, b in links:
            if out[a] is not None:
                inbox[b].append(out[a])
            if out[b] is not None:
                inbox[a].append(out[b])
    return worst


@pytest.mark.parametrize(
    "links, leader_links",
    [
        ([("F1", "F2"), ("F1", "F3"), ("F2", "F4"), ("F3", "F5")], ("F1", "F2")),  # a tree over 3 hops
        ([("F1", "F2"), ("F2", "F3"), ("F3", "F4"), ("F4", "F5"), ("F5", "F1")], ("F1",)),  # a ring
    ],
)
def test_the_leaderless_relay_stays_bounded(links, leader_links):
    names = ["F1", "F2", "F3", "F4", "F5"]
    offsets = {
        "F1": [-5, -5, 0],
        "F2": [-5, 5, 0],
        "F3": [-10, -10, 0],
        "F4": [-10, 10, 0],
        "F5": [-15, -15, 0],
    }
    worst = _relay_fleet(names, links, leader_links, offsets)
    # the leader moves at 0.8 m/s; the consensus corrections after each fresh leader message add a
    # few m/s at most (the relay averages leader estimates, it does not integrate the corrections)
    assert worst < 10.0, worst


def test_guard_names_vehicle_quantity_and_time():
    guard = DivergenceGuard(
        GuardBounds(max_reference_speed_m_s=10.0),
        {"F1": ("ref_x", "ref_y", "ref_z", "ref_vx", "ref_vy", "ref_vz")},
    )
    y = {"F1": (0.0,) * 10}
    assert guard.check(3, 0.03, y, {"F1": (0.0, 0.0, 0.0, 1.0, 0.0, 0.0)}) is None
    why = guard.check(4, 0.04, y, {"F1": (0.0, 0.0, 0.0, 30.0, 40.0, 0.0)})
    assert "F1" in why and "reference speed = 50 m/s" in why and "max_reference_speed_m_s = 10" in why
    assert "t = 0.04 s (step 4)" in why
    why = guard.check(5, 0.05, y, {"F1": (math.nan, 0.0, 0.0, 0.0, 0.0, 0.0)})
    assert "not finite" in why and "ref_x = nan" in why
    why = guard.check(6, 0.06, y, {"F1": (900.0, 0.0, 0.0, 0.0, 0.0, 0.0)})
    assert "tracking error" in why and "900 m" in why
    # finite values whose squares overflow: the quantity is named, not an empty "not finite ()"
    why = guard.check(8, 0.08, y, {"F1": (1e200, 0.0, 0.0, 0.0, 0.0, 0.0)})
    assert "tracking error" in why and "= inf m" in why and "not finite" not in why
    why = guard.check(9, 0.09, y, {"F1": (0.0, 0.0, 0.0, 1e200, 0.0, 0.0)})
    assert "reference speed = inf m/s" in why
    # an observer's estimate beyond its bound, or NaN: the observer named, with the step
    observed = DivergenceGuard(
        GuardBounds(max_disturbance_estimate=100.0), {"F1": ("dhat_u", "dhat_q", "dhat_r")}, 0.04
    )
    assert observed.check(1, 0.04, y, {"F1": (1.0, -99.0, 0.0)}) is None
    why = observed.check(2, 0.08, y, {"F1": (1.0, -250.0, 0.0)})
    assert "F1's observer diverged: its disturbance estimate dhat_q = -250" in why
    assert "simulation.max_disturbance_estimate = 100" in why and "the step h = 0.04 s" in why
    assert "dhat_r = nan" in observed.check(3, 0.12, y, {"F1": (1.0, 2.0, math.nan)})
    fast = {"F1": (0.0,) * 5 + (25.0, 0.0, 0.0, 0.0, 0.0)}
    assert "F1 speed = 25 m/s > simulation.max_speed_m_s = 20" in guard.check(7, 0.07, fast, {"F1": ()})


def _write(tmp_path: Path, doc: dict, name="s.toml") -> Path:
    p = tmp_path / name
    p.write_text(tomli_w.dumps(doc))
    return p


def _quick(**simulation) -> dict:
    doc = tomllib.loads(QUICK.read_text())
    doc["simulation"].update(simulation)
    doc["events"] = [e for e in doc["events"] if e["time"] < doc["simulation"]["stop_time"]]
    return doc


def test_a_diverging_run_stops_with_exit_1_and_keeps_its_results(tmp_path):
    src = _write(tmp_path, _quick(stop_time=4.0, max_reference_speed_m_s=0.3))
    out = tmp_path / "run"
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "orchestrator.cli",
            "run",
            str(src),
            "--agents",
            "inprocess",
            "--no-progress",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
    )
    assert p.returncode == 1, p.stderr
    s = json.loads((out / "summary.json").read_text())
    assert not s["completed"]
    assert "divergence:" in s["stopped_reason"] and "reference speed" in s["stopped_reason"]
    assert "max_reference_speed_m_s = 0.3" in s["stopped_reason"]
    rows = (out / "timeseries.csv").read_text().splitlines()
    assert 1 <= len(rows) - 1 < 400  # stopped early, the rows up to the stop kept


@pytest.mark.parametrize(
    "key, value",
    [
        ("max_speed_m_s", 0.0),
        ("max_tracking_error_m", -1.0),
        ("safety_distance_m", 1e300),
        ("max_reference_speed_m_s", "fast"),
    ],
)
def test_guard_bounds_are_checked_at_load(tmp_path, key, value):
    src = _write(tmp_path, _quick(**{key: value}))
    with pytest.raises(ScenarioError, match=f"simulation.{key}"):
        load_scenario(src)


def test_resolved_scenario_holds_the_bounds(tmp_path):
    sc = load_scenario(QUICK)
    sim = tomllib.loads(sc.resolved_toml())["simulation"]
    assert sim["max_speed_m_s"] == 20.0 and sim["safety_distance_m"] == 1.0


def test_leader_silence_longer_than_the_timeout_is_warned(tmp_path):
    doc = _quick()
    doc["agent"]["leader"]["trigger"] = {"type": "static", "chi": 0.5}
    lines = scenario_warnings(load_scenario(_write(tmp_path, doc)))
    assert any("consensus.leader_timeout = 1 s of F1, F2" in line and "static" in line for line in lines), (
        lines
    )
    doc["agent"]["leader"]["trigger"]["max_silence"] = 0.5
    assert not [x for x in scenario_warnings(load_scenario(_write(tmp_path, doc))) if "leader_timeout" in x]
    assert scenario_warnings(load_scenario(QUICK)) == []
    # a static trigger on a straight line never fires again: the one fix is a max_silence, and no
    # timeout "above inf s" is suggested
    doc["agent"]["leader"]["trigger"] = {"type": "static", "chi": 0.5}
    doc["agent"]["leader"]["trajectory"] = {"type": "line", "velocity": [1.0, 0.0, 0.0]}
    (line,) = [x for x in scenario_warnings(load_scenario(_write(tmp_path, doc))) if "leader_timeout" in x]
    assert line.endswith("set the leader's trigger.max_silence below 1 s") and "inf s" not in line, line


def test_slots_under_the_safety_distance_are_warned(tmp_path):
    doc = _quick(safety_distance_m=4.0)
    doc["events"].append(
        {"time": 15.0, "kind": "formation", "offsets": {"F1": [-3.0, 1.0, 0.0], "F2": [-3.0, -1.0, 0.0]}}
    )
    lines = scenario_warnings(load_scenario(_write(tmp_path, doc)))
    assert any("formation, t = 15 s" in x and "F1 and F2 are 2 m apart" in x for x in lines), lines


def test_min_separation_pairs_and_times():
    t = np.array([0.0, 1.0, 2.0])
    pos = {
        "A": np.array([[0, 0, 0], [0, 0, 0], [0, 0, 0]], float),
        "B": np.array([[10, 0, 0], [3, 0, 0], [10, 0, 0]], float),
        "C": np.array([[0, 50, 0], [0, 40, 0], [0, 8, 0]], float),
    }
    m = min_separation(t, pos)
    assert m["A"] == {"min_separation_m": 3.0, "min_separation_with": "B", "min_separation_time_s": 1.0}
    assert m["C"]["min_separation_with"] == "A" and m["C"]["min_separation_m"] == 8.0
    assert separation_over_time(pos).tolist() == [10.0, 3.0, 8.0]
    assert min_separation(t, {"A": pos["A"]}) == {"A": None}


def test_summary_steady_error_uses_the_runs_own_events(tmp_path):
    from orchestrator.analysis.measures import steady_formation_error
    from orchestrator.analysis.rundir import load_run
    from orchestrator.runtime.master import run_scenario

    out = tmp_path / "run"
    run_scenario(load_scenario(QUICK), out_dir=out, agents="inprocess")
    s = json.loads((out / "summary.json").read_text())
    assert s["steady_windows_s"] == [[0.0, 10.0], [8.0, 18.0], [12.0, 22.0]]
    run = load_run(out)
    for n, v in s["vehicles"].items():
        assert v["min_separation_m"] > 0 and v["min_separation_with"] in s["vehicles"]
        if v["role"] == "leader":
            assert v["steady_formation_error_max_m"] is None
        else:  # quick_formation has no steady sample: 0-10, 8-18, 12-22 cover its 20 s
            assert v["steady_formation_error_max_m"] is None
            assert steady_formation_error(run, n) == (None, None)
    windows = metrics.transient_windows([("link_down", 8.0), ("set_parameter", 3.0), ("formation", 8.0)], 2.0)
    assert windows == [(0.0, 2.0), (8.0, 10.0)]


def test_plain_progress_writes_a_line_every_few_seconds(capsys):
    from orchestrator.runtime.cli import plain_progress

    now = [0.0]
    progress = plain_progress("x", 20.0, every_s=5.0, clock=lambda: now[0])
    for k in range(1, 11):
        now[0] = k * 1.0  # one wall second per call
        progress(k * 100, 1000, k * 2.0, k)
    err = capsys.readouterr().err
    assert "\r" not in err
    lines = err.splitlines()
    assert lines == [
        "x: t = 2.0/20 s, 100/1000 steps, 1 msgs",  # the first update: the run has started
        "x: t = 12.0/20 s, 600/1000 steps, 6 msgs",  # 5 s of wall time later
        "x: t = 20.0/20 s, 1000/1000 steps, 10 msgs",  # the end
    ]


def test_a_run_stopped_early_reports_only_the_events_that_took_place(tmp_path):
    """summary.json's steady windows, the report's windows and the figures' event captions come
    from the events applied before the stop, not from the scenario's later ones."""
    from orchestrator.analysis.figures_events import event_note
    from orchestrator.analysis.measures import run_windows
    from orchestrator.analysis.rundir import load_run
    from orchestrator.runtime.master import run_scenario

    doc = _quick()
    doc["events"] = [
        {"time": 2.0, "kind": "link_down", "between": ["F1", "F2"]},
        {"time": 3.0, "kind": "formation", "offsets": {"F1": [-60000.0, -30.0, 0.0]}},  # diverges here
        {"time": 12.0, "kind": "link_up", "between": ["F1", "F2"]},
        {"time": 15.0, "kind": "formation", "offsets": {"F1": [-3.0, 6.0, 0.0]}},
    ]
    summary = run_scenario(load_scenario(_write(tmp_path, doc)), out_dir=tmp_path / "run").summary
    assert not summary["completed"] and "reference speed" in summary["stopped_reason"]
    assert [e["time"] for e in summary["events"]] == [2.0, 3.0]
    assert summary["steady_windows_s"] == [[0.0, 10.0], [2.0, 12.0], [3.0, 13.0]]
    run = load_run(tmp_path / "run")
    assert [e["kind"] for e in run.events] == ["link_down", "formation"]
    assert run_windows(run) == [(0.0, 10.0), (2.0, 12.0), (3.0, 13.0)]
    end = float(run.time[-1])
    assert end < 3.1
    assert event_note(run) == (
        f"; dashed: formation change at 3 s, link F1-F2 down 2-{end:g} s (shaded: links down)"
    )
    # the same scenario run to its end: every event, the link back up at 12 s
    doc["events"][1]["offsets"] = {"F1": [-3.0, 5.0, 0.0]}
    whole = load_scenario(_write(tmp_path, doc, "whole.toml"))
    complete = run_scenario(whole, out_dir=tmp_path / "whole").summary
    assert complete["completed"]
    assert [w[0] for w in complete["steady_windows_s"]] == [0.0, 2.0, 3.0, 12.0, 15.0]
    assert "link F1-F2 down 2-12 s" in event_note(load_run(tmp_path / "whole"))


def test_a_step_too_coarse_for_the_observer_stops_naming_it_with_either_kernel(tmp_path):
    """At h = 0.07 s the observers' estimates run away while the saturated commands hide it; the run
    stops on the estimate, the same step and reason with the compiled and the reference kernel."""
    import os

    doc = _quick(step=0.07, stop_time=7.0)
    doc["events"] = []
    src = _write(tmp_path, doc)
    reasons = []
    for kernel in ("compiled", "reference"):
        out = tmp_path / f"run-{kernel}"
        env = dict(os.environ)
        env.pop("AUV_COSIM_AGENT_KERNEL", None)
        if kernel == "reference":
            env["AUV_COSIM_AGENT_KERNEL"] = "reference"
        argv = ["run", str(src), "--agents", "inprocess", "--no-progress", "--out", str(out)]
        p = subprocess.run(
            [sys.executable, "-m", "orchestrator.cli", *argv],
            capture_output=True,
            text=True,
            timeout=300,
            cwd=ROOT,
            env=env,
        )
        assert p.returncode == 1, p.stderr
        reasons.append(json.loads((out / "summary.json").read_text())["stopped_reason"])
    assert reasons[0] == reasons[1]
    assert "observer diverged" in reasons[0] and "the step h = 0.07 s may be too coarse" in reasons[0]


def test_the_figures_mark_set_parameter_events_and_a_killed_vehicle_s_links():
    """The event markers of the figures: a set_parameter event is a marker naming the change; a
    kill_agent takes the killed vehicle's links down to the end (a later link_up of one of them
    leaves it down, as the run does)."""
    import numpy as np

    from orchestrator.analysis.figures_events import event_note, run_events
    from orchestrator.analysis.rundir import Run

    scenario = {
        "topology": {
            "links": [{"between": ["L", "F1"]}, {"between": ["F1", "F2"]}, {"between": ["L", "F2"]}]
        },
        "events": [
            {"time": 5.0, "kind": "link_down", "between": ["L", "F1"]},
            {"time": 9.0, "kind": "link_up", "between": ["L", "F1"]},
            {"time": 17.0, "kind": "kill_agent", "vehicle": "F2"},
            {
                "time": 21.0,
                "kind": "set_parameter",
                "vehicle": "F1",
                "target": "plant",
                "name": "M",
                "value": 60.0,
            },
            {"time": 24.0, "kind": "link_up", "between": ["F1", "F2"]},
        ],
    }
    run = Run(path=None, summary={}, scenario=scenario, columns={"time": np.arange(0.0, 30.0, 0.5)})
    markers, intervals = run_events(run)
    assert markers == [(17.0, "F2 killed"), (21.0, "F1 M = 60.0")]
    assert intervals == [(5.0, 9.0, "L-F1"), (17.0, 29.5, "F1-F2"), (17.0, 29.5, "F2-L")]
    assert "F1 M = 60.0 at 21 s" in event_note(run)


def test_a_vehicle_whose_messages_never_fit_the_shared_channel_s_packet_is_warned(tmp_path):
    """whoi_fsk80 holds one 32-byte frame per TDMA slot: F1's compact sample (30 bytes + its name)
    fits, AUV1's does not, and every one of its messages would be dropped too_large. Said at load
    naming the vehicle and its size; the shipped scenario gets no such warning."""
    shipped = ROOT / "scenarios" / "beyond" / "case2_shared_acoustic_fsk80.toml"
    assert not [x for x in scenario_warnings(load_scenario(shipped)) if "too_large" in x]
    text = (
        shipped.read_text()
        .replace('"F1"', '"AUV1"')
        .replace("F1 =", "AUV1 =")
        .replace("[disturbances.F1]", "[disturbances.AUV1]")
    )
    (tmp_path / "long.toml").write_text(text)
    sc = load_scenario(tmp_path / "long.toml")
    (line,) = [x for x in scenario_warnings(sc) if "too_large" in x]
    assert "every message of AUV1 (34 bytes" in line and "largest packet (1 frame(s) per TDMA slot)" in line
    # the run agrees: each of AUV1's messages is dropped too_large, F2's are not
    from orchestrator.runtime.master import run_scenario

    short = dataclasses.replace(sc, simulation=dataclasses.replace(sc.simulation, stop_time=20.0), events=())
    summary = run_scenario(short, out_dir=tmp_path / "run").summary
    auv1 = summary["vehicles"]["AUV1"]["network"]
    assert auv1["too_large"] == auv1["sent"] > 0 and summary["vehicles"]["F2"]["network"]["too_large"] == 0
