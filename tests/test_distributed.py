"""The distributed runtime end to end: real agents (agents/agent.py) in real processes over real
Zenoh sessions, against the in-process host; the master in process and external mode; kill_agent.

Every test here starts processes and sessions (``multiprocess``); each checks that no agent process
outlives it.
"""

from __future__ import annotations

import dataclasses
import math
import os
import shutil
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from agents.messages import Measurement, StepReply, StepRequest
from orchestrator.hosting.host import AgentFailure, InProcessHost
from orchestrator.hosting.session import free_tcp_port
from orchestrator.hosting.zenoh_hosts import ExternalHost, ProcessHost
from tests.test_transport import agent_children, live_pids, same_bits

pytestmark = pytest.mark.multiprocess

ROOT = Path(__file__).resolve().parent.parent
CASE2 = ROOT / "scenarios" / "paper" / "case2_event.toml"


def case2(stop_time: float):
    """The paper's case 2 (4 vehicles, event-triggered), cut to ``stop_time`` [s]."""
    from orchestrator.runtime.scenario import load_scenario

    sc = load_scenario(CASE2)
    return dataclasses.replace(sc, simulation=dataclasses.replace(sc.simulation, stop_time=stop_time))


def with_event(sc, time_s: float, kind: str, policy: str, **data):
    from orchestrator.runtime.scenario import Event

    step = math.ceil(time_s / sc.simulation.step - 1e-9)
    ev = Event(time=time_s, step=step, kind=kind, data=data, index=len(sc.events))
    return dataclasses.replace(sc, events=(*sc.events, ev), failure_policy=policy)


def requests_for(sc, k: int, last: dict[str, StepReply]) -> dict[str, StepRequest]:
    """Step k: each vehicle moving at 1 m/s from its initial state; inbox = all outboxes of step k-1."""
    h = sc.simulation.step
    sent = sorted((m for r in last.values() for m in r.outbox), key=lambda m: (m.source, m.step))
    out = {}
    for v in sc.vehicles:
        s = {
            n: float(v.initial_state.get(n, 0.0))
            for n in ("x", "y", "z", "theta", "psi", "u", "v", "w", "q", "r")
        }
        s["x"] += k * h * math.cos(s["psi"])
        s["y"] += k * h * math.sin(s["psi"])
        s["u"] = 1.0
        s["psi"] += 0.001 * k
        out[v.name] = StepRequest(
            k, k * h, Measurement(*s.values()), tuple(m for m in sent if m.source != v.name)
        )
    return out


@pytest.mark.timeout(180)
def test_process_host_replies_are_bit_identical_to_in_process_with_real_agents():
    sc = case2(2.0)
    configs = sc.agent_configs()
    steps = 150
    with InProcessHost() as ref:
        ref.start(configs)
        expected_names = ref.diagnostic_names()
        requests, expected = [], []
        last: dict[str, StepReply] = {}
        for k in range(steps):
            req = requests_for(sc, k, last)
            last = ref.exchange(req)
            requests.append(req)
            expected.append(last)
    assert sum(len(r.outbox) for rs in expected for r in rs.values()) > 0  # messages did flow
    with ProcessHost(step_timeout_s=20.0) as host:
        host.start(configs)
        pids = [p.pid for p in host.procs.values()]
        assert host.diagnostic_names() == expected_names
        for k in range(steps):
            got = host.exchange(requests[k])
            assert same_bits(got, expected[k]), f"step {k}: process replies differ from in-process"
    assert live_pids(pids) == []
    assert agent_children() == []


def _run(sc, agents: str, out: Path, **kw):
    from orchestrator.runtime.master import run_scenario

    return run_scenario(sc, agents=agents, out_dir=out, **kw)


@pytest.fixture(scope="module")
def case2_in_process(tmp_path_factory) -> Path:
    """The in-process run of case 2 cut to 3 s: the reference every placement must give byte for byte."""
    out = tmp_path_factory.mktemp("case2-inprocess")
    res = _run(case2(3.0), "inprocess", out)
    assert res.completed, res.stopped_reason
    assert res.summary["network"]["sent"] > 0
    return out


PLACEMENTS = {
    "one-per-vehicle": None,
    "pairs": [["L", "F1"], ["F2", "F3"]],
    "all-in-one": [["L", "F1", "F2", "F3"]],
    "uneven": [["F1"], ["L", "F3", "F2"]],
}


def same_results(a: Path, b: Path) -> bool:
    return all((a / f).read_bytes() == (b / f).read_bytes() for f in ("timeseries.csv", "messages.csv"))


@pytest.mark.timeout(600)
@pytest.mark.parametrize("placement", list(PLACEMENTS))
def test_master_formation_in_processes_matches_in_process_bit_for_bit(tmp_path, case2_in_process, placement):
    sc = case2(3.0)
    groups = PLACEMENTS[placement]
    options = {"groups": groups} if groups is not None else {}
    b = _run(sc, "processes", tmp_path / "processes", host_options=options)
    assert b.completed, b.stopped_reason
    assert b.step == sc.simulation.steps
    assert same_results(case2_in_process, tmp_path / "processes")
    logs = sorted(p.name for p in (tmp_path / "processes" / "agents").iterdir())
    assert logs == sorted(f"agent-{'+'.join(g)}.log" for g in (groups or [[n] for n in sc.names]))
    assert agent_children() == []


@pytest.mark.timeout(600)
def test_scheduled_kill_agent_is_detected_and_the_policy_applied(tmp_path):
    sc = with_event(case2(1.0), 0.5, "kill_agent", "continue", vehicle="F2")
    kill_step = sc.events[-1].step
    res = _run(sc, "processes", tmp_path / "continue", host_options={"step_timeout_s": 5.0})
    assert res.completed, res.stopped_reason  # policy "continue": the run goes on without F2
    failures = res.summary.get("failures") or []
    assert any(f["vehicle"] == "F2" and f["step"] == kill_step for f in failures), res.summary
    # F2 thrust held at zero from the kill on
    import csv

    with open(tmp_path / "continue" / "timeseries.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert all(float(r["F2.tau_u"]) == 0.0 for r in rows[kill_step:])
    assert any(float(r["F2.tau_u"]) != 0.0 for r in rows[:kill_step])

    # kill_agent takes down F2 alone wherever it runs: with F2 and F3 in one process, the same bytes
    grouped = {"step_timeout_s": 5.0, "groups": [["L", "F1"], ["F2", "F3"]]}
    res = _run(sc, "processes", tmp_path / "grouped", host_options=grouped)
    assert res.completed, res.stopped_reason
    assert [f["vehicle"] for f in res.summary["failures"]] == ["F2"]
    assert same_results(tmp_path / "continue", tmp_path / "grouped")

    stop = with_event(case2(1.0), 0.5, "kill_agent", "stop", vehicle="F2")
    res = _run(stop, "processes", tmp_path / "stop", host_options={"step_timeout_s": 5.0})
    assert not res.completed
    assert "F2" in res.stopped_reason and f"step {kill_step}" in res.stopped_reason
    assert res.step == kill_step
    assert agent_children() == []


def _start_cli_agent(names: str | list[str], endpoint: str, log_path: Path) -> subprocess.Popen:
    """As a user would: `auv-cosim agent --vehicle NAME [--vehicle NAME2 ...] --connect ENDPOINT`."""
    exe = shutil.which("auv-cosim", path=str(Path(sys.executable).parent)) or "auv-cosim"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    vehicles = [x for n in ([names] if isinstance(names, str) else names) for x in ("--vehicle", n)]
    logf = open(log_path, "wb")  # handed to the child, closed below
    try:
        return subprocess.Popen(
            [exe, "agent", *vehicles, "--connect", endpoint, "--wait", "120", "--insecure"],
            stdin=subprocess.DEVNULL,
            stdout=logf,
            stderr=logf,
            env=env,
            cwd=ROOT,
        )
    finally:
        logf.close()


@pytest.mark.timeout(600)
@pytest.mark.parametrize("groups", [None, [["F3", "L"], ["F1", "F2"]]], ids=["one-per-vehicle", "groups"])
def test_external_mode_with_agents_started_by_hand(tmp_path, groups):
    sc = case2(1.0)
    port = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    ref = _run(sc, "inprocess", tmp_path / "inprocess")
    groups = groups or [[n] for n in sc.names]
    procs = {  # before the router
        "+".join(g): _start_cli_agent(g, endpoint, tmp_path / f"{'+'.join(g)}.log") for g in groups
    }
    try:
        result: dict = {}
        runner = threading.Thread(
            target=lambda: result.update(
                r=_run(
                    sc,
                    "external",
                    tmp_path / "external",
                    endpoint=endpoint,
                    host_options={"startup_timeout_s": 120.0, "insecure": True},
                )
            )
        )
        runner.start()
        runner.join(timeout=400)
        assert not runner.is_alive()
        res = result["r"]
        assert res.completed, res.stopped_reason
        for name, proc in procs.items():  # every agent got STOP and exited by itself
            assert proc.wait(timeout=30) == 0, (tmp_path / f"{name}.log").read_text()
        assert same_results(tmp_path / "external", tmp_path / "inprocess")
        assert ref.completed
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait()


@pytest.mark.timeout(120)
def test_external_host_reports_missing_vehicles_with_the_command_to_start_them():
    host = ExternalHost(endpoint=f"tcp/127.0.0.1:{free_tcp_port()}", insecure=True, startup_timeout_s=1.0)
    with pytest.raises(TimeoutError) as info:
        host.start({"L": {}, "F1": {}})
    msg = str(info.value)
    assert "vehicles still missing: L, F1" in msg
    assert "auv-cosim agent --vehicle F1 --connect tcp/127.0.0.1:" in msg
    host.close()


@pytest.mark.timeout(120)
def test_external_host_kill_and_unknown_vehicle(tmp_path):
    sc = case2(1.0)
    configs = sc.agent_configs()
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    stray = _start_cli_agent("X9", endpoint, tmp_path / "X9.log")  # not in the run: refused
    procs = {n: _start_cli_agent(n, endpoint, tmp_path / f"{n}.log") for n in configs}
    try:
        with ExternalHost(
            endpoint=endpoint, insecure=True, startup_timeout_s=120.0, step_timeout_s=5.0
        ) as host:
            host.start(configs)
            assert stray.wait(timeout=60) == 1
            assert "vehicle 'X9' is not in this run" in (tmp_path / "X9.log").read_text()
            last: dict[str, StepReply] = {}
            for k in range(3):
                last = host.exchange(requests_for(sc, k, last))
            victim = sc.followers[0]
            host.kill(victim)  # the agent SIGKILLs itself
            with pytest.raises(AgentFailure) as info:
                host.exchange(requests_for(sc, 3, last))
            assert (info.value.vehicle, info.value.k) == (victim, 3)
            assert procs[victim].wait(timeout=30) == -9
        for name, proc in procs.items():
            if name != victim:
                assert proc.wait(timeout=30) == 0
    finally:
        for proc in [stray, *procs.values()]:
            if proc.poll() is None:
                proc.kill()
                proc.wait()


@pytest.mark.timeout(600)
def test_a_killed_group_process_reports_every_vehicle_it_hosted(tmp_path):
    sc = dataclasses.replace(case2(1.0), failure_policy="continue")
    host = ProcessHost(groups=[["L", "F1"], ["F2", "F3"]], log_dir=tmp_path / "agents")
    killed: list[int] = []

    def progress(done, total, t, sent, **_):  # after step 49: the process of F2 and F3 dies
        if not killed:
            victim = host.process_of("F2")
            victim.kill()
            victim.wait()
            killed.append(done)

    res = _run(sc, "processes", tmp_path / "run", host=host, progress=progress)
    assert res.completed, res.stopped_reason  # policy "continue": L and F1 go on
    failures = res.summary["failures"]
    assert {f["vehicle"] for f in failures} == {"F2", "F3"}, failures
    assert {f["step"] for f in failures} == {killed[0]}
    assert "hosting F2, F3" in failures[0]["reason"]
    import csv

    with open(tmp_path / "run" / "timeseries.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    for n in ("F2", "F3"):
        assert all(float(r[f"{n}.tau_u"]) == 0.0 for r in rows[killed[0] :])
    assert any(float(r["F1.tau_u"]) != 0.0 for r in rows[killed[0] :])
    assert agent_children() == []


CTRL_C_CHILD = """
import dataclasses, sys
from orchestrator.runtime.master import run_scenario
from orchestrator.runtime.scenario import load_scenario
from orchestrator.hosting.zenoh_hosts import ProcessHost

sc = load_scenario(sys.argv[1])
host = ProcessHost()
announced = []

def progress(done, total, t, sent, **_):
    if not announced:
        announced.append(1)
        print("PIDS", *[p.pid for p in host.procs.values()], flush=True)

res = run_scenario(sc, agents="processes", out_dir=sys.argv[2], host=host, progress=progress)
host.close()
print("DONE", res.completed, res.stopped_reason, flush=True)
"""


@pytest.mark.timeout(300)
def test_ctrl_c_stops_cleanly_with_partial_results_and_no_orphans(tmp_path):
    import json
    import signal

    out = tmp_path / "run"
    child = subprocess.Popen(
        [sys.executable, "-c", CTRL_C_CHILD, str(CASE2), str(out)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        text=True,
        env=dict(os.environ, PYTHONPATH=str(ROOT)),
    )
    try:
        line = child.stdout.readline()  # the agents are up and 50 steps are done
        assert line.startswith("PIDS"), line
        pids = [int(p) for p in line.split()[1:]]
        assert len(live_pids(pids)) == 4
        child.send_signal(signal.SIGINT)
        rest, _ = child.communicate(timeout=120)
        assert "DONE False interrupted (Ctrl-C)" in rest, rest
        assert live_pids(pids) == []
        summary = json.loads((out / "summary.json").read_text())
        assert summary["completed"] is False and "interrupted" in summary["stopped_reason"]
        assert summary["step"] >= 50
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
