"""Agent groups (orchestrator/hosting/placement.py, the group frames of wire.py, the group process of
agent_process.py): several vehicles' agents in one process, with the probe agent of
tests/test_transport.py in real processes over real Zenoh sessions.

Every multi-process test here checks that no agent process outlives it.
"""

from __future__ import annotations

import contextlib
import os
import select
import signal
import struct
import subprocess
import sys
import threading
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest

from agents.messages import Command, Measurement, ReferenceMessage, StepReply, StepRequest
from orchestrator.hosting.factory import make_host
from orchestrator.hosting.host import AgentFailure
from orchestrator.hosting.placement import check_groups, pack_groups
from orchestrator.hosting.session import LEASE_MS, free_tcp_port
from orchestrator.hosting.wire import (
    ERROR,
    GROUP_REPLY,
    GROUP_STEP,
    REPLY,
    FrameError,
    decode_control,
    decode_group,
    decode_reply_group,
    decode_step_group,
    decode_step_reply,
    decode_step_request,
    encode_control,
    encode_group,
    encode_reply,
    encode_reply_group,
    encode_step_reply,
    encode_step_request,
)
from orchestrator.hosting.zenoh_hosts import ExternalHost, ProcessHost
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

ROOT = Path(__file__).resolve().parent.parent


# ---------------------------------------------------------------------------------------------
# Placement and frames (no processes)


def test_pack_groups_chunks_in_scenario_order():
    names = ["L", "F1", "F2", "F3"]
    assert pack_groups(names, 1) == [["L"], ["F1"], ["F2"], ["F3"]]
    assert pack_groups(names, 2) == [["L", "F1"], ["F2", "F3"]]
    assert pack_groups(names, 3) == [["L", "F1", "F2"], ["F3"]]
    assert pack_groups(names, 9) == [names]
    for bad in (0, -1, 1.5, True, "2"):
        with pytest.raises(
            ValueError, match=r"agents per process = .* is not valid \(valid: an integer >= 1\)"
        ):
            pack_groups(names, bad)


def test_check_groups_names_the_vehicles_at_fault_and_the_valid_ones():
    names = ["L", "F1", "F2"]
    assert check_groups([["F2", "L"], ["F1"]], names) == [["F2", "L"], ["F1"]]
    with pytest.raises(ValueError, match=r"'X9' not in the run.*valid vehicles: L, F1, F2"):
        check_groups([["L", "X9"], ["F1", "F2"]], names)
    with pytest.raises(ValueError, match=r"'F1' in groups 0 and 1.*valid vehicles: L, F1, F2"):
        check_groups([["L", "F1"], ["F1", "F2"]], names)
    with pytest.raises(ValueError, match=r"'F2' in no group"):
        check_groups([["L", "F1"]], names)
    with pytest.raises(ValueError, match="non-empty list of vehicle names"):
        check_groups([["L", "F1", "F2"], []], names)
    with pytest.raises(ValueError, match="a list of lists of vehicle names"):
        check_groups("L,F1", names)


def test_group_frames_carry_each_vehicles_sub_frame_bit_for_bit():
    configs = probe_configs(3)
    requests = probe_requests(list(configs), 7, {})  # k = 7 carries an event
    replies = in_process_replies(configs, 1)[0]
    subs = [(i, encode_step_request(requests[n])) for i, n in enumerate(configs)]
    frame = encode_group(GROUP_STEP, 7, subs)
    k, entries = decode_group(frame, GROUP_STEP)
    assert k == 7 and [i for i, _, _ in entries] == [0, 1, 2]
    for (i, start, end), name in zip(entries, configs, strict=True):
        assert same_bits(decode_step_request(frame, start, end), requests[name]), i
    error = encode_control(ERROR, "RuntimeError: boom (step 7)")
    back = encode_group(GROUP_REPLY, 7, [(0, encode_step_reply(replies["L"])), (2, error)])
    _, entries = decode_group(back, GROUP_REPLY)
    (i0, s0, e0), (i2, s2, e2) = entries
    assert (i0, i2, back[s0], back[s2]) == (0, 2, REPLY, ERROR)
    assert same_bits(decode_step_reply(back, s0, e0), replies["L"])
    assert decode_control(back, s2, e2) == (ERROR, "RuntimeError: boom (step 7)")
    with pytest.raises(ValueError, match="trailing bytes"):
        decode_group(frame + b"x", GROUP_STEP)
    with pytest.raises(ValueError, match="not a group frame"):
        decode_group(frame, GROUP_REPLY)
    with pytest.raises(ValueError, match="runs past the end of the frame"):
        decode_step_reply(back, s0, e0 - 1)


def test_process_host_refuses_groups_that_do_not_place_every_vehicle_once():
    with pytest.raises(ValueError, match="non-empty list"):
        ProcessHost(groups=[[]])
    host = ProcessHost(factory=PROBE, groups=[["L", "F1"], ["F1", "X9"]])
    with pytest.raises(
        ValueError, match=r"'X9' not in the run; 'F1' in groups 0 and 1.*valid vehicles: L, F1"
    ):
        host.start(probe_configs(2))
    host.close()
    assert host.procs == {}  # refused before anything was started
    assert isinstance(make_host("processes", groups=[["L", "F1"]]), ProcessHost)
    assert make_host("processes", groups=[["L", "F1"]]).groups == [["L", "F1"]]
    assert make_host("processes", groups=None).groups is None
    assert isinstance(make_host("external", groups=None, insecure=True), ExternalHost)
    with pytest.raises(
        ValueError, match=r"run one `auv-cosim agent --vehicle A --vehicle B \.\.\.` per group"
    ):
        make_host("external", groups=[["L", "F1"]])


# ---------------------------------------------------------------------------------------------
# Groups in real processes


def steps(host, configs, expected, first: int, last: int, last_replies=None) -> dict[str, StepReply]:
    """Run steps first .. last - 1 and check every reply against the in-process reference."""
    replies = last_replies or {}
    for k in range(first, last):
        replies = host.exchange(probe_requests(list(configs), k, replies))
        assert list(replies) == list(configs)
        assert same_bits(replies, expected[k]), f"step {k} differs"
    return replies


@pytest.mark.multiprocess
@pytest.mark.timeout(180)
@pytest.mark.parametrize(
    "groups",
    [None, [["L", "F1"], ["F2", "F3"]], [["L", "F1", "F2", "F3"]], [["F3", "F1"], ["L"], ["F2"]]],
    ids=["one-per-vehicle", "pairs", "all-in-one", "uneven-reordered"],
)
def test_groups_are_bit_identical_to_in_process(tmp_path, groups):
    configs = probe_configs(4)
    expected = in_process_replies(configs, 200)
    with ProcessHost(factory=PROBE, step_timeout_s=10.0, groups=groups, log_dir=tmp_path) as host:
        host.start(configs)
        placed = groups or [[n] for n in configs]
        assert sorted(g.vehicles for g in host.placement()) == sorted(tuple(g) for g in placed)
        assert len(host.procs) == len(placed)
        assert host.diagnostic_names() == {n: ("acc", "n_inbox", "bias") for n in configs}
        pids = [p.pid for p in host.procs.values()]
        assert {host.process_of(n).pid for n in configs} == set(pids)
        steps(host, configs, expected, 0, 200)
        times = host.step_times()  # per process, request to reply: the progress bar's slow display
        assert sorted(times) == sorted("+".join(g) for g in placed)
        assert all(0 < s < 10.0 for s in times.values()), times
        assert host.step_times() == {}  # taken: the next call covers the steps since
    assert live_pids(pids) == []
    assert agent_children() == []
    logs = sorted(p.name for p in tmp_path.iterdir())
    assert logs == sorted(f"agent-{'+'.join(g)}.log" for g in placed)


@pytest.mark.multiprocess
@pytest.mark.timeout(120)
def test_a_vehicle_that_raises_gets_an_error_entry_and_its_group_goes_on():
    configs = probe_configs(3, F1={"fail_at": 3})
    expected = in_process_replies(probe_configs(3), 6)
    with ProcessHost(factory=PROBE, step_timeout_s=5.0, groups=[["L", "F1", "F2"]]) as host:
        host.start(configs)
        last = steps(host, configs, expected, 0, 3)
        with pytest.raises(AgentFailure) as info:
            host.exchange(probe_requests(list(configs), 3, last))
        assert (info.value.vehicle, info.value.k) == ("F1", 3)
        assert "probe failure requested at step 3" in info.value.reason
        assert same_bits(info.value.replies, {n: expected[3][n] for n in ("L", "F2")})
        # the others of the group are stepped on, in the same process; F1 stays failed
        survivors = {n: r for n, r in probe_requests(list(configs), 4, expected[3]).items() if n != "F1"}
        got = host.exchange(survivors)
        assert list(got) == ["L", "F2"]
        assert host.procs["L"].poll() is None
        with pytest.raises(AgentFailure, match="already failed"):
            host.exchange(probe_requests(list(configs), 5, got))
    assert agent_children() == []


@pytest.mark.multiprocess
@pytest.mark.timeout(120)
@pytest.mark.parametrize("link", list(HOSTS))
def test_a_killed_group_process_fails_every_vehicle_it_hosted(link):
    configs = probe_configs(4)
    with HOSTS[link](factory=PROBE, step_timeout_s=5.0, groups=[["L", "F3"], ["F1", "F2"]]) as host:
        host.start(configs)
        last: dict[str, StepReply] = {}
        for k in range(4):
            last = host.exchange(probe_requests(list(configs), k, last))
        victim = host.process_of("F1")
        os.kill(victim.pid, signal.SIGKILL)  # as a crash would, behind the host's back
        with pytest.raises(AgentFailure) as info:
            host.exchange(probe_requests(list(configs), 4, last))
        failure = info.value
        assert (failure.vehicle, failure.k) == ("F1", 4)
        assert "exited/lost" in failure.reason and "hosting F1, F2" in failure.reason
        assert "also failed at step 4: F2" in failure.reason
        assert list(failure.others) == ["F2"] and "hosting F1, F2" in failure.others["F2"]
        assert set(failure.replies) == {"L", "F3"}
        # the master's "continue" policy asks F2 again: it fails at once, at the same step
        with pytest.raises(AgentFailure) as info:
            host.exchange({"F2": probe_requests(list(configs), 4, last)["F2"]})
        assert (info.value.vehicle, info.value.k) == ("F2", 4)
        assert "already failed" in info.value.reason
        survivors = {
            n: r for n, r in probe_requests(list(configs), 5, failure.replies).items() if n in ("L", "F3")
        }
        assert list(host.exchange(survivors)) == ["L", "F3"]
        pids = [p.pid for p in host.procs.values()]
    assert live_pids(pids) == []
    assert agent_children() == []


@pytest.mark.multiprocess
@pytest.mark.timeout(120)
@pytest.mark.parametrize("link", list(HOSTS))
def test_kill_agent_drops_one_vehicle_of_a_group_and_keeps_the_others(link):
    configs = probe_configs(3)
    expected = in_process_replies(configs, 6)
    with HOSTS[link](factory=PROBE, step_timeout_s=5.0, groups=[["L", "F1", "F2"]]) as host:
        host.start(configs)
        last = steps(host, configs, expected, 0, 3)
        host.kill("F1")  # the scheduled kill_agent event: F1 alone, whatever the placement
        with pytest.raises(AgentFailure) as info:
            host.exchange(probe_requests(list(configs), 3, last))
        assert (info.value.vehicle, info.value.k, info.value.reason) == ("F1", 3, "killed (kill_agent event)")
        assert same_bits(info.value.replies, {n: expected[3][n] for n in ("L", "F2")})
        assert host.procs["L"].poll() is None
        survivors = {n: r for n, r in probe_requests(list(configs), 4, expected[3]).items() if n != "F1"}
        assert same_bits(host.exchange(survivors), {n: expected[4][n] for n in ("L", "F2")})
        host.kill("L")
        host.kill("F2")  # the last one: the process is SIGKILLed
        assert host.procs["L"].wait(timeout=30) == -signal.SIGKILL
    assert agent_children() == []


@pytest.mark.multiprocess
@pytest.mark.timeout(120)
def test_a_bad_config_in_a_group_names_the_vehicle_and_its_process(tmp_path):
    configs = {"L": {"name": "L", "gain": 1.0}, "F1": {"name": "F1"}, "F2": {"name": "F2", "gain": 1.0}}
    host = ProcessHost(factory=PROBE, groups=[["L", "F1"], ["F2"]], log_dir=tmp_path)
    with pytest.raises(AgentFailure) as info:
        host.start(configs)
    assert info.value.vehicle == "F1" and info.value.k == -1
    assert "key 'gain' is missing" in info.value.reason and "hosting L, F1" in info.value.reason
    host.close()
    assert agent_children() == []
    assert "key 'gain' is missing" in (tmp_path / "agent-L+F1.log").read_text()


def start_group(vehicles, endpoint: str, *extra: str) -> subprocess.Popen:
    """``auv-cosim agent --vehicle A --vehicle B ... --connect ENDPOINT``, as a user would."""
    argv = [sys.executable, "-m", "orchestrator.hosting.agent_process"]
    for name in vehicles:
        argv += ["--vehicle", name]
    argv += ["--connect", endpoint, "--wait", "60", "--factory", PROBE, "--insecure", *extra]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen(argv, env=env, stdin=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def reap(procs) -> None:
    for proc in procs:
        if proc.poll() is None:
            proc.kill()
        proc.communicate()


@pytest.mark.multiprocess
@pytest.mark.timeout(120)
def test_external_host_learns_the_groups_started_by_hand():
    configs = probe_configs(4)
    expected = in_process_replies(configs, 100)
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    procs = [start_group(["F2", "L"], endpoint), start_group(["F1", "F3"], endpoint)]
    try:
        with ExternalHost(endpoint=endpoint, insecure=True, factory=PROBE, startup_timeout_s=60.0) as host:
            host.start(configs)
            assert sorted(g.vehicles for g in host.placement()) == [("F1", "F3"), ("F2", "L")]
            assert {g.pid for g in host.placement()} == {p.pid for p in procs}
            last = steps(host, configs, expected, 0, 60)
            host.kill("F3")  # its process goes on with F1
            with pytest.raises(AgentFailure) as info:
                host.exchange(probe_requests(list(configs), 60, last))
            assert (info.value.vehicle, info.value.k) == ("F3", 60)
            last = {**info.value.replies}
            for k in range(61, 64):
                requests = {n: r for n, r in probe_requests(list(configs), k, last).items() if n != "F3"}
                last = host.exchange(requests)
                assert list(last) == ["L", "F1", "F2"]
        for proc in procs:  # STOP at close: each exits by itself, code 0
            _, err = proc.communicate(timeout=30)
            assert proc.returncode == 0, err
    finally:
        reap(procs)


@contextlib.contextmanager
def starting_by_hand(endpoint: str, configs, caplog):
    """An insecure ExternalHost of the probe agents on ``endpoint`` and its start in the background,
    the orchestrator's warnings captured: the barrier of the tests of agents started by hand."""
    with caplog.at_level("WARNING", logger="orchestrator"):
        with ExternalHost(endpoint=endpoint, insecure=True, factory=PROBE, startup_timeout_s=120.0) as host:
            yield host, StartInBackground(host, configs)


class StartInBackground:
    """``host.start(configs)`` in a thread, so that a test can act between the READYs; ``until``
    waits for a condition of the host's own state (the barrier), failing on a start-up error."""

    def __init__(self, host, configs: dict) -> None:
        self.errors: list[BaseException] = []
        self.thread = threading.Thread(target=self._start, args=(host, configs))
        self.thread.start()

    def _start(self, host, configs: dict) -> None:
        try:
            host.start(configs)
        except BaseException as exc:
            self.errors.append(exc)

    def until(self, condition, what: str, timeout_s: float = 60.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not condition():
            assert time.monotonic() < deadline and not self.errors, (what, self.errors)
            time.sleep(0.01)

    def join(self, timeout_s: float = 90.0) -> None:
        self.thread.join(timeout_s)
        assert not self.errors and not self.thread.is_alive(), self.errors


@pytest.mark.multiprocess
@pytest.mark.timeout(180)
def test_external_host_refuses_the_second_claim_of_a_vehicle_and_goes_on(caplog):
    """Agents started by hand: L+F1 serves, then F1+F2 claims F1 too: the second is refused, naming
    both processes, the first keeps its vehicles, and a lone F2 process then fills the run."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    configs = probe_configs(3)
    procs = [start_group(["L", "F1"], endpoint)]

    try:
        with starting_by_hand(endpoint, configs, caplog) as (host, starting):
            starting.until(lambda: "F1" in host._gid_of, "L+F1 registered")
            procs.append(start_group(["F1", "F2"], endpoint))
            starting.until(lambda: any("claimed by two" in r.getMessage() for r in caplog.records), "refused")
            procs.append(start_group(["F2"], endpoint))
            starting.join()
            assert sorted(g.vehicles for g in host.placement()) == [("F2",), ("L", "F1")]
            assert list(host.exchange(probe_requests(list(configs), 0, {}))) == ["L", "F1", "F2"]
        (said,) = [
            r.getMessage() for r in caplog.records if "claimed by two agent processes" in r.getMessage()
        ]
        assert f"pid {procs[0].pid} on" in said and f"pid {procs[1].pid} on" in said, said
        assert "(L+F1)" in said and "(F1+F2)" in said and "the second is refused" in said
    finally:
        reap(procs)


@pytest.mark.multiprocess
@pytest.mark.timeout(180)
def test_external_host_waits_again_for_an_agent_that_left_before_the_run(caplog):
    """Agents started by hand: L's process is stopped before the others come; the orchestrator
    says so and waits for L again, and the run starts once a new L process and the others are up."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    configs = probe_configs(3)
    procs = [start_group(["L"], endpoint)]

    try:
        with starting_by_hand(endpoint, configs, caplog) as (host, starting):
            starting.until(lambda: "L" in host._gid_of, "L registered")
            procs[0].send_signal(signal.SIGTERM)
            procs[0].wait(30)
            starting.until(lambda: "L" not in host._gid_of, "L forgotten")
            procs += [start_group([n], endpoint) for n in ("L", "F1", "F2")]
            starting.join()
            assert {g.pid for g in host.placement()} == {p.pid for p in procs[1:]}
            assert list(host.exchange(probe_requests(list(configs), 0, {}))) == ["L", "F1", "F2"]
        assert any("before the run started; waiting for it again" in r.getMessage() for r in caplog.records)
    finally:
        reap(procs)


@pytest.mark.multiprocess
@pytest.mark.timeout(120)
def test_external_host_refuses_a_group_with_a_vehicle_not_in_the_run():
    configs = probe_configs(2)
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    host = ExternalHost(endpoint=endpoint, insecure=True, factory=PROBE, startup_timeout_s=60.0)
    started: list[BaseException | None] = []

    def start() -> None:
        try:
            host.start(configs)
            started.append(None)
        except BaseException as exc:
            started.append(exc)

    runner = threading.Thread(target=start)
    runner.start()
    stray = start_group(["L", "X9"], endpoint)
    good = None
    try:
        _, err = stray.communicate(timeout=60)  # refused: the orchestrator does not know X9
        assert stray.returncode == 1, err
        assert "vehicle 'X9' is not in this run (valid: L, F1)" in err
        good = start_group(["L", "F1"], endpoint)
        runner.join(timeout=60)
        assert started == [None]
        assert [g.vehicles for g in host.placement()] == [("L", "F1")]
        expected = in_process_replies(configs, 3)
        steps(host, configs, expected, 0, 3)
        host.close()
        _, err = good.communicate(timeout=30)
        assert good.returncode == 0, err
    finally:
        host.close()
        runner.join(timeout=60)
        reap([stray] + ([good] if good else []))


def wait_gone(pids: list[int], timeout_s: float) -> float:
    """Wait (on pidfds, no polling) until every pid has exited; the time it took [s]."""
    t0 = time.monotonic()
    fds = []
    for pid in pids:
        try:
            fds.append(os.pidfd_open(pid))
        except ProcessLookupError:
            continue
    try:
        while fds:
            remaining = timeout_s - (time.monotonic() - t0)
            ready, _, _ = select.select(fds, [], [], max(0.0, remaining))
            if not ready:
                raise TimeoutError(f"agent processes {live_pids(pids)} still alive after {timeout_s:g} s")
            for fd in ready:
                os.close(fd)
                fds.remove(fd)
    finally:
        for fd in fds:
            os.close(fd)
    return time.monotonic() - t0


ORCHESTRATOR_CHILD = """
import sys
from orchestrator.hosting.zenoh_hosts import ProcessHost
from tests.test_transport import PROBE, probe_configs, probe_requests

host = ProcessHost(factory=PROBE, groups=[["L", "F1"], ["F2"]])
host.start(probe_configs(3))
last = {}
for k in range(5):
    last = host.exchange(probe_requests(["L", "F1", "F2"], k, last))
print("PIDS", *[p.pid for p in host.procs.values()], flush=True)
sys.stdin.readline()  # SIGKILLed while waiting here
"""


@pytest.mark.multiprocess
@pytest.mark.timeout(120)
def test_no_group_process_outlives_a_killed_orchestrator():
    child = subprocess.Popen(
        [sys.executable, "-c", ORCHESTRATOR_CHILD],
        cwd=ROOT,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        env=dict(os.environ, PYTHONPATH=str(ROOT)),
    )
    pids: list[int] = []
    try:
        line = child.stdout.readline()
        assert line.startswith("PIDS"), line
        pids = [int(p) for p in line.split()[1:]]
        assert len(live_pids(pids)) == 2
        child.kill()  # no STOP, no close: the agents must notice the orchestrator's token going
        child.wait()
        took = wait_gone(pids, 30.0)
        print(f"agent processes gone {took:.2f} s after the orchestrator was killed (lease {LEASE_MS} ms)")
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
        for pid in live_pids(pids):
            os.kill(pid, signal.SIGKILL)


def test_a_message_delivered_to_several_vehicles_of_a_group_is_decoded_once_bit_for_bit():
    lead = ReferenceMessage("L", 6, 0.06, (1.0, 2.0, -0.1), (0.3, 0.0, 1e-300), 0.7, "leader")
    other = ReferenceMessage("F2", 5, 0.05, (4.0, 5.0, 6.0), (0.1, 0.2, 0.3))
    m = Measurement(*(0.1 * i for i in range(10)))
    inboxes = [(), (lead,), (lead, other), (lead,)]
    wires: dict[int, bytes] = {}
    frame = encode_group(
        GROUP_STEP,
        7,
        [(i, encode_step_request(StepRequest(7, 0.07, m, box), wires)) for i, box in enumerate(inboxes)],
    )
    messages: dict = {}
    got = [decode_step_request(frame, s, e, messages) for _, s, e in decode_group(frame, GROUP_STEP, 4)[1]]
    for req, box in zip(got, inboxes, strict=True):
        assert same_bits(req, StepRequest(7, 0.07, m, box))
    assert got[1].inbox[0] is got[2].inbox[0] is got[3].inbox[0]  # one object for the whole group
    assert len(messages) == 2


def test_encode_reply_is_the_step_reply_frame_for_any_sequence_of_floats():
    out = (ReferenceMessage("F1", 3, 0.03, (1.0, 2.0, 3.0), (0.0, -0.0, 5e-324)),)
    diag = (0.1, -0.0, float("inf"), 1e300)
    rep = StepReply(3, Command(1.5, -2.5, 3.5), out, diag)
    assert encode_reply(3, (1.5, -2.5, 3.5), np.array(diag), out) == encode_step_reply(rep)
    assert encode_reply(3, Command(1.5, -2.5, 3.5), diag, ()) == encode_step_reply(rep._replace(outbox=()))
    assert same_bits(decode_step_reply(encode_reply(3, Command(1.5, -2.5, 3.5), diag, out)), rep)
    with pytest.raises(ValueError):
        encode_reply(3, (1.0, 2.0), diag)  # not 3 command values


def test_the_one_pass_group_codecs_are_decode_group_and_its_sub_frames_bit_for_bit():
    lead = ReferenceMessage("L", 6, 0.06, (1.0, 2.0, -0.1), (0.3, 0.0, 1e-300), 0.7, "leader")
    other = ReferenceMessage("F2", 5, 0.05, (4.0, 5.0, 6.0), (0.1, 0.2, 0.3))
    m = Measurement(*(0.1 * i for i in range(10)))
    inboxes = [(lead,), (lead, other), ()]
    subs = [(i, encode_step_request(StepRequest(7, 0.07, m, box))) for i, box in enumerate(inboxes)]
    bad = subs[2][1][:-1]  # one vehicle's entry cut short: that vehicle's error alone
    frame = encode_group(GROUP_STEP, 7, [subs[1], subs[0], (2, bad)])
    k, got = decode_step_group(frame, 3, {})
    assert k == 7 and [i for i, _ in got] == [1, 0, 2]
    assert same_bits(got[0][1], StepRequest(7, 0.07, m, inboxes[1]))
    assert same_bits(got[1][1], StepRequest(7, 0.07, m, inboxes[0]))
    assert got[0][1].inbox[0] is got[1][1].inbox[0]
    assert asdict(got[0][1].inbox[1]) == asdict(ReferenceMessage.from_wire(other.to_wire())) == asdict(other)
    assert isinstance(got[2][1], FrameError) and "shorter than its head" in str(got[2][1])
    with pytest.raises(FrameError, match=r"entry indices \[1, 1\]"):
        decode_step_group(encode_group(GROUP_STEP, 7, [subs[1], subs[1]]), 3)
    with pytest.raises(FrameError, match="3 entries for a group of 2"):
        decode_step_group(frame, 2)

    diag = np.array([0.1, -0.0, float("inf"), 1e300])
    error = encode_control(ERROR, "RuntimeError: boom (step 7)")
    entries = [
        (2, (7, Command(1.5, -2.5, 3.5), diag, (lead, other))),
        (0, error),
        (1, (7, (0.0, 1.0, 2.0), (), ())),
    ]
    reply = encode_reply_group(7, entries)
    assert reply == encode_group(
        GROUP_REPLY, 7, [(2, encode_reply(*entries[0][1])), (0, error), (1, encode_reply(*entries[2][1]))]
    )
    assert encode_reply_group(7, entries) == reply  # its Struct, built once, again
    k, back = decode_reply_group(reply, 3)
    assert k == 7 and back[1] == (0, (ERROR, "RuntimeError: boom (step 7)"))
    assert same_bits(back[0][1], StepReply(7, Command(1.5, -2.5, 3.5), (lead, other), tuple(diag)))
    assert same_bits(back[2][1], StepReply(7, Command(0.0, 1.0, 2.0)))
    cut = encode_group(GROUP_REPLY, 7, [(0, encode_reply(*entries[2][1])[:-1])])
    assert isinstance(decode_reply_group(cut, 1)[1][0][1], FrameError)
    with pytest.raises(ValueError):
        encode_reply_group(7, [(0, (7, (1.0, 2.0), diag, ()))])  # not 3 command values
    with pytest.raises(struct.error, match="not a float"):
        encode_reply_group(7, [(0, (7, (1.0, 2.0, "x"), diag, ()))])
