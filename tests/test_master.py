"""The master in-process on the quick scenario with real FMUs and real agents: determinism, link cuts,
agent failure policies, early stops (FMU error, Ctrl-C) with partial results."""

import csv
import json
from pathlib import Path

import pytest

from orchestrator.runtime.master import run_scenario
from orchestrator.runtime.scenario import load_scenario

REPO = Path(__file__).resolve().parents[1]
QUICK = REPO / "scenarios" / "examples" / "quick_formation.toml"
FILES = ("timeseries.csv", "messages.csv", "scenario.toml", "summary.json")


def short(tmp_path: Path, stop_time: float = 2.0, extra: str = "", replace: dict | None = None):
    """The quick scenario cut to ``stop_time`` s, with its events dropped and ``extra`` TOML appended."""
    text = QUICK.read_text().replace("stop_time = 20.0", f"stop_time = {stop_time}")
    text = text[: text.index("[[events]]")] + extra + '\n[failure]\npolicy = "stop"\n'
    for a, b in (replace or {}).items():
        assert a in text
        text = text.replace(a, b)
    text = text.replace('[failure]\npolicy = "stop"\n', "", 1) if "[failure]" in extra else text
    f = tmp_path / "scenario.in.toml"
    f.write_text(text)
    return load_scenario(f)


def messages(out: Path) -> list[dict]:
    with open(out / "messages.csv") as fh:
        return list(csv.DictReader(fh))


def summary(out: Path) -> dict:
    return json.loads((out / "summary.json").read_text())


def test_quick_scenario_completes_and_is_bit_identical(tmp_path):
    sc = load_scenario(QUICK)
    a = run_scenario(sc, out_dir=tmp_path / "a")
    run_scenario(sc, out_dir=tmp_path / "b")
    assert a.completed and a.step == 2000 and a.stop_time == pytest.approx(20.0)
    for f in FILES:
        assert (tmp_path / "a" / f).is_file()
    for f in ("timeseries.csv", "messages.csv", "scenario.toml"):
        assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes(), f
    s = summary(tmp_path / "a")
    assert s["completed"] is True and s["stopped_reason"] == "completed" and s["steps"] == 2000
    # the speed is the steps' (and the files'): start-up (agents waited for) is apart
    assert 0 < s["setup_time_s"] < s["wall_time_s"]
    assert s["realtime_factor"] == pytest.approx(20.0 / (s["wall_time_s"] - s["setup_time_s"]))
    f1 = s["vehicles"]["F1"]
    assert f1["periodic_baseline"] == 2000
    assert 0 < f1["broadcasts"] < 2000 and f1["reduction_ratio"] == pytest.approx(1 - f1["broadcasts"] / 2000)
    assert f1["min_inter_event_s"] >= 0.01
    assert s["vehicles"]["L"]["broadcasts"] == 2000  # periodic leader
    net = s["network"]
    assert net["sent"] == net["delivered"] + net["dropped_link_down"] + net["lost"] + (
        # the last step's messages are still in flight at the end
        sum(1 for r in messages(tmp_path / "a") if r["outcome"] == "sent" and r["step"] == "1999")
    )
    # the link cut 8-12 s: every F1<->F2 copy sent in [800, 1200) is dropped, and only those
    drops = [r for r in messages(tmp_path / "a") if r["outcome"] == "dropped_link_down"]
    assert drops and all({r["source"], r["destination"]} == {"F1", "F2"} for r in drops)
    assert all(800 <= int(r["step"]) < 1200 for r in drops)
    delivered = [
        int(r["send_step"])
        for r in messages(tmp_path / "a")
        if r["outcome"] == "delivered" and {r["source"], r["destination"]} == {"F1", "F2"}
    ]
    assert any(k < 800 for k in delivered) and any(k >= 1200 for k in delivered)
    assert not any(800 <= k < 1200 for k in delivered)


def test_seed_goes_to_the_resolved_scenario(tmp_path):
    sc = short(tmp_path, 0.5, replace={"loss = 0.0": "loss = 0.3"})
    a = run_scenario(sc, out_dir=tmp_path / "a", seed=5)
    run_scenario(sc, out_dir=tmp_path / "b", seed=5)
    run_scenario(sc, out_dir=tmp_path / "c", seed=6)
    assert "seed = 5" in (tmp_path / "a" / "scenario.toml").read_text()
    assert a.summary["network"]["lost"] > 0
    assert (tmp_path / "a" / "messages.csv").read_bytes() == (tmp_path / "b" / "messages.csv").read_bytes()
    assert (tmp_path / "a" / "messages.csv").read_bytes() != (tmp_path / "c" / "messages.csv").read_bytes()
    again = load_scenario(tmp_path / "a" / "scenario.toml")
    assert again.simulation.seed == 5


KILL = """
[[events]]
time = 0.5
kind = "kill_agent"
vehicle = "F1"
"""


def test_kill_agent_with_stop_policy_keeps_partial_results(tmp_path):
    res = run_scenario(short(tmp_path, 1.0, KILL), out_dir=tmp_path / "run")
    assert not res.completed
    assert res.step == 50 and res.stop_time == pytest.approx(0.5)
    assert "agent F1 failed at t = 0.5 s (step 50)" in res.stopped_reason
    s = summary(tmp_path / "run")
    assert s["completed"] is False and s["step"] == 50 and s["failures"][0]["vehicle"] == "F1"
    for f in FILES:
        assert (tmp_path / "run" / f).is_file()
    with open(tmp_path / "run" / "timeseries.csv") as fh:
        assert sum(1 for _ in fh) == 1 + 50


def test_kill_agent_with_continue_policy_zero_thrust_links_down(tmp_path):
    sc = short(tmp_path, 1.0, KILL + '\n[failure]\npolicy = "continue"\n')
    res = run_scenario(sc, out_dir=tmp_path / "run")
    assert res.completed and res.step == 100
    assert res.summary["vehicles"]["F1"]["failed"]["step"] == 50
    f1, f2 = res.summary["vehicles"]["F1"], res.summary["vehicles"]["F2"]
    # F1's baseline is its 50 steps alive, not the run's 100: its reduction is against those
    assert f1["periodic_baseline"] == 50 and f2["periodic_baseline"] == 100
    assert f1["reduction_ratio"] == pytest.approx(1 - f1["broadcasts"] / 50)
    with open(tmp_path / "run" / "timeseries.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert all(float(r["F1.tau_u"]) == 0.0 and float(r["F1.tau_r"]) == 0.0 for r in rows[50:])
    assert float(rows[49]["F1.tau_u"]) != 0.0
    msgs = messages(tmp_path / "run")
    # from step 51 on (links cut after the failed step) nothing reaches F1 and F1 sends nothing
    assert not [
        r
        for r in msgs
        if int(r["step"]) > 50 and r["outcome"] == "delivered" and "F1" in (r["source"], r["destination"])
    ]
    assert any(r["destination"] == "F1" and r["outcome"] == "dropped_link_down" for r in msgs)
    assert not [r for r in msgs if r["source"] == "F1" and int(r["step"]) >= 50]


def test_fmu_error_stops_with_partial_results_naming_vehicle_and_time(tmp_path):
    # an absurd disturbance on F2 from t = 0.3 s: the plant FMU rejects the non-finite state
    extra = '\n[disturbances.F2]\ntau_d1 = "where(t < 0.3, 0, 1e308)"\n'
    res = run_scenario(short(tmp_path, 1.0, extra), out_dir=tmp_path / "run")
    assert not res.completed
    assert res.step == 30  # step 30 (t = 0.3 s) failed in the FMU: 30 steps completed
    assert "F2" in res.stopped_reason and "t = 0.3" in res.stopped_reason
    s = summary(tmp_path / "run")
    assert s["completed"] is False and s["stop_time"] == pytest.approx(res.step * 0.01)
    for f in FILES:
        assert (tmp_path / "run" / f).is_file()
    with open(tmp_path / "run" / "timeseries.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == res.step + 1  # the failed step's row (its y_k and command) is kept
    assert float(rows[-1]["F2.tau_d1"]) == 1e308 and float(rows[-2]["F2.tau_d1"]) == 0.0


def test_ctrl_c_stops_cleanly(tmp_path):
    def progress(done, steps, t, sent, **_):
        if done >= 100:
            raise KeyboardInterrupt

    res = run_scenario(short(tmp_path, 2.0), out_dir=tmp_path / "run", progress=progress)
    assert not res.completed and res.step == 100
    assert res.stopped_reason.startswith("interrupted (Ctrl-C)")
    assert summary(tmp_path / "run")["stopped_reason"].startswith("interrupted")


def test_run_cli_prints_summary_and_rejects_bad_scenarios(tmp_path, capsys):
    import argparse

    from orchestrator.runtime import cli as run_cli

    parser = argparse.ArgumentParser()
    run_cli.add_arguments(parser)
    short(tmp_path, 0.3)
    args = parser.parse_args(
        [
            str(tmp_path / "scenario.in.toml"),
            "--agents",
            "inprocess",
            "--out",
            str(tmp_path / "run"),
            "--no-progress",
        ]
    )
    assert run_cli.main(args) == 0
    out = capsys.readouterr().out
    assert "completed  t = 0.3 s, 30/30 steps" in out and "F2" in out
    bad = tmp_path / "bad.toml"
    bad.write_text((tmp_path / "scenario.in.toml").read_text().replace('role = "leader"', 'role = "lead"'))
    assert run_cli.main(parser.parse_args([str(bad), "--agents", "inprocess"])) == 2
    err = capsys.readouterr().err
    assert f"{bad}: vehicles[0] (L).role = 'lead': did you mean leader?" in err


def test_set_parameter_event_changes_the_agent_from_its_step_on(tmp_path):
    base = run_scenario(short(tmp_path, 0.5), out_dir=tmp_path / "base")
    extra = '\n[[events]]\ntime = 0.2\nkind = "set_parameter"\nvehicle = "F1"\ntarget = "agent"\n'
    extra += 'name = "consensus.k_i0"\nvalue = 5.0\n'
    changed = run_scenario(short(tmp_path, 0.5, extra), out_dir=tmp_path / "changed")
    assert base.completed and changed.completed
    a = (tmp_path / "base" / "timeseries.csv").read_text().splitlines()
    b = (tmp_path / "changed" / "timeseries.csv").read_text().splitlines()
    cols = a[0].split(",")
    ref = cols.index("F1.ref_vx")
    assert a[1:21] == b[1:21]  # rows of steps 0..19 identical
    assert a[21].split(",")[ref] != b[21].split(",")[ref]  # step 20 (t = 0.2 s) sees the new gain
    assert changed.summary["events"][0] == {
        "step": 20,
        "time": 0.2,
        "kind": "set_parameter",
        "vehicle": "F1",
        "target": "agent",
        "name": "consensus.k_i0",
        "value": 5.0,
    }


def test_the_progress_callback_names_the_slowest_vehicle(tmp_path, monkeypatch):
    """Every progress call gets each vehicle's mean step time since the previous call; a vehicle
    whose agent is slow (here F2's step sleeps 3 ms, the others take well under 1 ms) comes first."""
    import time

    from agents.agent import FollowerAgent
    from orchestrator.runtime.cli import slowest_text

    step = FollowerAgent.step

    def slow_f2(self, k, t, measurement, inbox):
        if self.name == "F2":
            time.sleep(0.003)
        return step(self, k, t, measurement, inbox)

    monkeypatch.setattr(FollowerAgent, "step", slow_f2)
    seen: list[dict[str, float]] = []
    res = run_scenario(
        short(tmp_path, 1.0),
        out_dir=tmp_path / "run",
        progress=lambda *a, step_times: seen.append(step_times),
    )
    assert res.completed
    assert len(seen) == 2  # 100 steps: every 50
    for times in seen:
        assert sorted(times) == ["F1", "F2", "L"]
        assert max(times, key=times.get) == "F2" and times["F2"] >= 0.003
    assert slowest_text(seen[-1]).startswith("slowest F2 ")


def test_slowest_text_ranks_and_breaks_ties_by_name():
    from orchestrator.runtime.cli import slowest_text

    assert slowest_text({"F1+F2": 0.0021, "L": 0.0004}) == "slowest F1+F2 2.10 ms (others <= 0.40)"
    assert slowest_text({"B": 0.001, "A": 0.001}) == "slowest A 1.00 ms (others <= 1.00)"
    assert slowest_text({"L": 0.0005}) == "slowest L 0.50 ms"


def test_a_stop_on_a_group_failure_records_every_agent_that_failed_at_that_step():
    """Under the 'stop' policy the run ends at the first failure: the other agents of the same
    failure (a process that hosted several) are in summary.json's failures too, with their reasons;
    under 'continue' they are recorded as the master asks them again."""
    from orchestrator.hosting.host import AgentFailure
    from orchestrator.runtime.master import StopRun, _agent_failed

    exc = AgentFailure("L", 300, "exited (hosting L, F1)", others={"F1": "exited (hosting L, F1)"})
    state: dict = {"failures": []}
    with pytest.raises(StopRun, match="agent L failed at t = 3 s"):
        _agent_failed(exc, "stop", set(), state, 0.01)
    assert [(f["vehicle"], f["step"], f["reason"]) for f in state["failures"]] == [
        ("L", 300, "exited (hosting L, F1)"),
        ("F1", 300, "exited (hosting L, F1)"),
    ]
    state, failed = {"failures": []}, set()
    _agent_failed(exc, "continue", failed, state, 0.01)
    assert failed == {"L"} and [f["vehicle"] for f in state["failures"]] == ["L"]
