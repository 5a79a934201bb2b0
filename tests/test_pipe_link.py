"""`--agent-link pipe`: the step frames of spawned agent processes over a socket pair per process
(orchestrator/hosting/pipe_link.py, pipe_host.py). The framing and the refused options without
processes; with real agent processes (``multiprocess``): results byte-identical to in-process, and
a crash, a hang, an agent error and kill_agent reported as over Zenoh."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from agents.messages import StepReply
from orchestrator.common import SCENARIOS_DIR
from orchestrator.hosting.factory import make_host
from orchestrator.hosting.host import AgentFailure
from orchestrator.hosting.pipe_host import PipeProcessHost
from orchestrator.hosting.pipe_link import (
    PipePublisher,
    check_agent_link,
    recv_frame,
    send_frame,
    step_socket_pair,
)
from orchestrator.hosting.wire import MAX_FRAME_BYTES, FrameError
from orchestrator.hosting.zenoh_hosts import ExternalHost, ProcessHost
from orchestrator.runtime.cli import integrity_text
from orchestrator.runtime.master import run_scenario
from tests.test_distributed import case2, case2_in_process, with_event  # noqa: F401 (a fixture, used below)
from tests.test_transport import (
    HOSTS,
    PROBE,
    agent_children,
    in_process_replies,
    live_pids,
    probe_configs,
    probe_requests,
    same_bits,
)

CLI = str(Path(sys.executable).with_name("auv-cosim"))
QUICK = SCENARIOS_DIR / "examples" / "quick_formation.toml"
SPINNING = 0.002  # the lock-step's waits spin first, whatever the machine


def test_frames_cross_the_pipe_unchanged_and_a_cut_stream_reads_as_closed():
    frames = [b"", b"\x04", bytes(range(256)) * 3, os.urandom(300_000)]  # the last beyond a socket buffer
    a, b = socket.socketpair()
    with a, b:
        writer = threading.Thread(target=lambda: [send_frame(a, f) for f in frames])
        writer.start()
        got = [recv_frame(b) for _ in frames]
        writer.join(timeout=30)
        assert got == frames
        a.sendall((1000).to_bytes(4, "little") + b"only part")  # cut in mid-frame: the writer died
        a.close()
        assert recv_frame(b) is None
        assert recv_frame(b) is None  # and closed from then on
    a, b = socket.socketpair()
    with a, b:
        a.sendall((MAX_FRAME_BYTES + 1).to_bytes(4, "little"))
        with pytest.raises(FrameError, match="on the step pipe"):
            recv_frame(b)
        b.close()
        pipe = PipePublisher(a)
        pipe.put(b"x" * 100)  # to a closed pipe: noted, not raised (the reader reports the failure)
        assert pipe.broken


def test_a_child_stalled_inside_a_frame_times_out_the_orchestrators_end():
    mine, theirs = step_socket_pair(0.2)
    with mine, theirs:
        assert theirs.gettimeout() is None  # the child's end blocks: its main thread waits for steps
        theirs.sendall((100).to_bytes(4, "little") + b"ten bytes.")  # half a frame, then nothing
        with pytest.raises(TimeoutError):
            recv_frame(mine)
        pipe = PipePublisher(mine)
        pipe.put(os.urandom(8 << 20))  # more than the buffers hold while the child does not read
        assert "TimeoutError" in pipe.broken


def test_the_agent_link_is_checked_and_only_for_spawned_processes():
    assert check_agent_link("pipe") == "pipe"
    with pytest.raises(ValueError, match="'udp' is invalid; valid: zenoh, pipe"):
        check_agent_link("udp")
    for agents in ("inprocess", "external"):
        with pytest.raises(ValueError, match=f"only for agents='processes'.*not '{agents}'"):
            make_host(agents, agent_link="pipe")
    assert type(make_host("processes", agent_link="pipe")) is PipeProcessHost
    assert type(make_host("processes")) is ProcessHost  # Zenoh stays the default


def test_the_closing_integrity_line_names_the_step_link():
    counts = {"foreign_frames_dropped": 0, "malformed_frames_dropped": 2, "conflicting_replies": 0}
    piped = integrity_text({"authenticated": True, "authentication": "usrpwd", "step_link": "pipe", **counts})
    assert piped.startswith("integrity: authenticated (usrpwd), the steps over the step pipes; 0 foreign")
    zenoh = integrity_text({"authenticated": False, "step_link": "zenoh", **counts})
    assert "NOT authenticated (--insecure), the steps over Zenoh; 0 foreign and 2 malformed" in zenoh
    assert PipeProcessHost.STEP_LINK == "pipe" and ProcessHost.STEP_LINK == ExternalHost.STEP_LINK == "zenoh"


def _cli(*args: str, tmp_path: Path) -> subprocess.CompletedProcess:
    cmd = [CLI, "run", str(QUICK), "--no-progress", "--out", str(tmp_path / "out"), *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120)


def test_cli_refuses_a_bad_agent_link_and_one_without_spawned_processes(tmp_path):
    out = _cli("--agent-link", "shm", tmp_path=tmp_path)
    assert out.returncode == 2
    assert "--agent-link" in out.stderr and "'shm'" in out.stderr and "'zenoh', 'pipe'" in out.stderr
    for agents in ("inprocess", "external"):
        out = _cli("--agents", agents, "--agent-link", "pipe", tmp_path=tmp_path)
        assert out.returncode == 2, out.stderr
        assert "--agent-link pipe: only for --agents processes" in out.stderr, out.stderr
        assert f"not --agents {agents}" in out.stderr
    out = _cli("--agents", "inprocess", "--agent-link", "zenoh", tmp_path=tmp_path)  # nothing to link
    assert out.returncode == 2, out.stderr
    assert "--agent-link zenoh: only for --agents processes or external, not --agents inprocess" in out.stderr
    assert not (tmp_path / "out" / "timeseries.csv").exists()


# -- with agent processes


@pytest.mark.multiprocess
@pytest.mark.timeout(600)
@pytest.mark.parametrize("per_process", [4, 1], ids=["group-of-4", "per-agent"])
def test_pipe_runs_are_byte_identical_to_in_process(tmp_path, case2_in_process, per_process):  # noqa: F811
    sc = case2(3.0)
    res = run_scenario(
        sc,
        agents="processes",
        out_dir=tmp_path,
        agents_per_process=per_process,
        host_options={"agent_link": "pipe"},
    )
    assert res.completed, res.stopped_reason
    assert res.step == sc.simulation.steps
    for f in ("timeseries.csv", "messages.csv"):
        assert (tmp_path / f).read_bytes() == (case2_in_process / f).read_bytes(), f
    logs = list((tmp_path / "agents").iterdir())
    assert len(logs) == 4 // per_process
    for log in logs:  # every process served every step over its pipe and was stopped
        assert f"stop received after step {sc.simulation.steps - 1}" in log.read_text()
    assert agent_children() == []


@pytest.mark.multiprocess
@pytest.mark.timeout(120)
@pytest.mark.parametrize(
    ("link", "busy_wait_s"),
    [("pipe", None), ("pipe", SPINNING), ("zenoh", SPINNING)],
    ids=["pipe", "pipe-spinning", "zenoh-spinning"],
)
def test_an_agent_error_and_a_step_past_the_timeout_in_a_group(link, busy_wait_s):
    """Also with the waits spinning first (orchestrator/hosting/busywait.py; the budget on the
    command line of a pipe's agent: over Zenoh the agent's step runs in Zenoh's thread, and the slow
    step goes to a Python thread, so that it passes the step timeout rather than the lease).
    (Crash, hang, kill_agent over the pipe: tests/test_transport.py and test_groups.py, HOSTS.)"""
    configs = probe_configs(3, F1={"fail_at": 2}, F2={"slow_at": (3, 4.0)})
    expected = in_process_replies(probe_configs(3), 2)
    options = {"factory": PROBE, "step_timeout_s": 2.0, "groups": [["L", "F1", "F2"]]}
    options["busy_wait_s"] = busy_wait_s
    if link == "zenoh":
        options["step_in_receiver"] = False
    with HOSTS[link](**options) as host:
        host.start(configs)
        if busy_wait_s is not None:
            assert host.busy_wait_s == busy_wait_s
            (proc,) = host.procs.values()
            args = proc.args
            given = args[args.index("--busy-wait-us") + 1] if "--busy-wait-us" in args else None
            assert given == ("2000" if link == "pipe" else None)
        last: dict[str, StepReply] = {}
        for k in range(2):
            last = host.exchange(probe_requests(list(configs), k, last))
        assert same_bits(last, expected[1])
        with pytest.raises(AgentFailure) as info:
            host.exchange(probe_requests(list(configs), 2, last))
        assert (info.value.vehicle, info.value.k) == ("F1", 2)
        assert "probe failure requested at step 2" in info.value.reason
        assert set(info.value.replies) == {"L", "F2"}
        last = {**last, **info.value.replies}
        # F2 sleeps 4 s in step 3 (its Zenoh session stays alive): the step timeout (2 s) fails the group
        with pytest.raises(AgentFailure) as info:
            host.exchange({n: r for n, r in probe_requests(list(configs), 3, last).items() if n != "F1"})
        assert (info.value.vehicle, info.value.k) == ("L", 3)
        assert "no reply within 2 s (step timeout)" in info.value.reason
        pids = [p.pid for p in host.procs.values()]
    assert live_pids(pids) == []
    assert agent_children() == []


@pytest.mark.multiprocess
@pytest.mark.timeout(600)
def test_a_scheduled_kill_agent_gives_the_same_run_over_the_pipe_as_over_zenoh(tmp_path):
    sc = with_event(case2(1.0), 0.5, "kill_agent", "continue", vehicle="F2")
    runs = {}
    for link in ("zenoh", "pipe"):
        options = {"agent_link": link, "step_timeout_s": 5.0, "groups": [["L", "F1"], ["F2", "F3"]]}
        res = run_scenario(sc, agents="processes", out_dir=tmp_path / link, host_options=options)
        assert res.completed, res.stopped_reason  # policy "continue": the run goes on without F2
        runs[link] = [(f["vehicle"], f["step"], f["reason"]) for f in res.summary["failures"]]
    assert runs["pipe"] == runs["zenoh"] == [("F2", sc.events[-1].step, "killed (kill_agent event)")]
    for f in ("timeseries.csv", "messages.csv"):
        assert (tmp_path / "pipe" / f).read_bytes() == (tmp_path / "zenoh" / f).read_bytes(), f
    assert agent_children() == []


def test_stale_socket_directories_of_gone_orchestrators_are_removed(tmp_path):
    """A SIGKILLed run leaves its socket directory behind: the next run removes this user's
    directories whose socket no longer listens (or that hold none and are old), never a live one."""
    import os
    import socket as socket_module

    from orchestrator.hosting.zenoh_hosts import SOCKET_DIR_PREFIX, remove_stale_socket_dirs

    def socket_dir(name: str, listen: bool) -> tuple[Path, socket_module.socket]:
        d = tmp_path / f"{SOCKET_DIR_PREFIX}{name}"
        d.mkdir(mode=0o700)
        s = socket_module.socket(socket_module.AF_UNIX, socket_module.SOCK_STREAM)
        s.bind(str(d / "orchestrator.sock"))
        if listen:
            s.listen()
        return d, s

    gone, gone_sock = socket_dir("gone", listen=False)
    gone_sock.close()  # the file stays; nothing accepts on it
    live, live_sock = socket_dir("live", listen=True)
    empty_old = tmp_path / f"{SOCKET_DIR_PREFIX}empty"
    empty_old.mkdir()
    os.utime(empty_old, (0, 0))
    empty_new = tmp_path / f"{SOCKET_DIR_PREFIX}new"
    empty_new.mkdir()  # being set up by a run that has not bound its socket yet
    other = tmp_path / "somebody-else"
    other.mkdir()
    try:
        assert sorted(remove_stale_socket_dirs(tmp_path)) == sorted([gone, empty_old])
        assert live.is_dir() and empty_new.is_dir() and other.is_dir()
    finally:
        live_sock.close()
