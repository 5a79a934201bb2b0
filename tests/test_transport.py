"""orchestrator/hosting: the wire codec (wire.py, bit for bit), the session configs (session.py), and the
process host (zenoh_hosts.py, agent_process.py) with real agent processes and real Zenoh sessions.

The agent processes here run a small deterministic agent defined in this module (``make_probe_agent``),
so these tests exercise the transport alone; tests/test_distributed.py runs the real agents.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import struct
import threading
import time

import pytest

from agents.messages import (
    AgentEvent,
    Command,
    Measurement,
    ReferenceMessage,
    StepReply,
    StepRequest,
)
from orchestrator.hosting.host import AgentFailure
from orchestrator.hosting.pipe_host import PipeProcessHost
from orchestrator.hosting.session import (
    AGENT_RUNTIME,
    LEASE_MS,
    ORCHESTRATOR_RUNTIME,
    ZENOH_RUNTIME_ENV,
    agent_environ,
    endpoint_problem,
    free_tcp_port,
    session_config,
)
from orchestrator.hosting.wire import (
    READY,
    Keys,
    check_vehicle_name,
    decode_control,
    decode_step_reply,
    decode_step_request,
    encode_control,
    encode_step_reply,
    encode_step_request,
)
from orchestrator.hosting.zenoh_hosts import ExternalHost, ProcessHost

PROBE = "tests.test_transport:make_probe_agent"
HOSTS = {"zenoh": ProcessHost, "pipe": PipeProcessHost}
"""The spawning hosts by agent link (``--agent-link``): the fault cases hold over either."""


def bits(x: float) -> bytes:
    return struct.pack("<d", x)


def same_bits(a, b) -> bool:
    """Deep equality where floats compare by their IEEE bit pattern (NaN == NaN, -0.0 != 0.0)."""
    if isinstance(a, float) or isinstance(b, float):
        return isinstance(a, float) and isinstance(b, float) and bits(a) == bits(b)
    if isinstance(a, (tuple, list)):
        pairs = zip(a, b, strict=True) if len(a) == len(b) else ()
        return type(a) is type(b) and len(a) == len(b) and all(same_bits(x, y) for x, y in pairs)
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(same_bits(a[k], b[k]) for k in a)
    if hasattr(a, "__slots__") and hasattr(a, "__dataclass_fields__"):
        fields = a.__dataclass_fields__
        return type(a) is type(b) and all(same_bits(getattr(a, f), getattr(b, f)) for f in fields)
    return a == b


NASTY = (0.1, -0.0, 5e-324, 1.7976931348623157e308, math.inf, -math.inf, math.nan, 1 / 3, -2.5e-310, 1e-17)


def _message(source: str, step: int, seed: float) -> ReferenceMessage:
    return ReferenceMessage(
        source=source,
        step=step,
        t=step * 0.01,
        position=(seed, -seed / 7, math.pi * seed),
        velocity=(1 / 3, -0.0, 5e-324),
        heading=math.e * seed,
        role="leader" if source == "L" else "follower",
    )


def test_step_request_round_trips_bit_for_bit():
    req = StepRequest(
        k=123456789,
        t=1234567.89,
        measurement=Measurement(*NASTY),
        inbox=(_message("L", 3, 0.7), _message("F-2_é", 4, -1e300)),
        events=(
            AgentEvent("formation", {"offsets": {"F1": [0.1, -2.0, 1e-300]}}),
            AgentEvent("set_parameter", {"key": "controller.k_v", "value": 0.30000000000000004}),
        ),
    )
    back = decode_step_request(encode_step_request(req))
    assert same_bits(back, req)
    empty = StepRequest(k=0, t=0.0, measurement=Measurement(*range(10)))
    assert same_bits(
        decode_step_request(encode_step_request(empty)),
        StepRequest(k=0, t=0.0, measurement=Measurement(*(float(i) for i in range(10)))),
    )


def test_step_request_without_events_carries_no_json():
    req = StepRequest(k=7, t=0.07, measurement=Measurement(*NASTY), inbox=(_message("L", 6, 1.0),))
    frame = encode_step_request(req)
    # header (kind, version, k, t, 10 doubles, counts) + one length-prefixed reference message
    assert len(frame) == struct.calcsize("<BBqd10dHI") + 2 + len(req.inbox[0].to_wire())
    assert b"{" not in frame[struct.calcsize("<BBqd10dHI") :]


def test_step_reply_round_trips_bit_for_bit():
    rep = StepReply(
        k=42, command=Command(math.nan, -0.0, 1e-320), outbox=(_message("F1", 42, 2.0),), diagnostics=NASTY
    )
    assert same_bits(decode_step_reply(encode_step_reply(rep)), rep)
    bare = StepReply(k=1, command=Command())
    assert same_bits(decode_step_reply(encode_step_reply(bare)), bare)


def test_codec_rejects_corrupt_frames():
    frame = encode_step_reply(StepReply(k=1, command=Command(1.0, 2.0, 3.0), diagnostics=(1.0,)))
    with pytest.raises(ValueError, match="trailing bytes"):
        decode_step_reply(frame + b"x")
    with pytest.raises(ValueError, match="not a STEP request"):
        decode_step_request(frame + bytes(200))
    wrong = bytearray(frame)
    wrong[1] = 99
    with pytest.raises(ValueError, match="wire version 99"):
        decode_step_reply(bytes(wrong))
    kind, body = decode_control(encode_control(READY, {"diagnostic_names": ["a"]}))
    assert (kind, body) == (READY, {"diagnostic_names": ["a"]})


def test_session_config_and_names():
    conf = session_config(mode="router", listen=["tcp/127.0.0.1:7999"])
    assert conf.get_json("mode") == '"router"'
    assert conf.get_json("scouting/multicast/enabled") == "false"
    assert conf.get_json("transport/link/tx/lease") == str(LEASE_MS)
    with pytest.raises(ValueError, match=r"Zenoh mode 'server'.*valid: peer, client, router"):
        session_config(mode="server")
    with pytest.raises(ValueError, match="'a/b' cannot be used"):
        check_vehicle_name("a/b")
    keys = Keys("auv-cosim/run-1")
    assert keys.name_from(keys.reply("F2")) == "F2"
    assert keys.name_from(keys.config("L")) == "L"
    with pytest.raises(ValueError, match="step_timeout_s = 0"):
        ProcessHost(step_timeout_s=0)


# ---------------------------------------------------------------------------------------------
# A small deterministic agent for the transport tests (runs in the agent processes).


class ProbeAgent:
    """Deterministic, float-heavy, stateful: any lost or reordered bit changes its output."""

    def __init__(self, config: dict) -> None:
        self.name = config["name"]
        self.role = config.get("role", "follower")
        self.gain = config["gain"]
        self.fail_at = config.get("fail_at")
        self.hang_at = config.get("hang_at")
        self.slow_at = config.get("slow_at")  # (step, seconds): that step takes that long
        self.diagnostic_names = ("acc", "n_inbox", "bias")
        self.reset()

    def reset(self) -> None:
        self.acc = 0.0
        self.bias = 0.0
        self.n_inbox = 0

    def apply_event(self, event: AgentEvent) -> None:
        if event.kind == "set_parameter" and event.data["key"] == "bias":
            self.bias = event.data["value"]

    def step(self, k, t, measurement, inbox):
        if self.fail_at is not None and k == self.fail_at:
            raise RuntimeError(f"probe failure requested at step {k}")
        if self.hang_at is not None and k == self.hang_at:
            os.kill(os.getpid(), signal.SIGSTOP)  # frozen: no keep-alives, no reply
            threading.Event().wait()  # (the stop takes effect a moment later: never reply)
        if self.slow_at is not None and k == self.slow_at[0]:
            time.sleep(self.slow_at[1])  # a slow step (the test waits on the reply, not on this)
        m = measurement.as_tuple()
        for msg in inbox:
            self.acc += math.sin(msg.position[0] * self.gain) / (1 + msg.step)
        self.acc = math.fmod(self.acc * 1.0000001 + sum(math.atan(v) for v in m) * self.gain + t / 3, 1e6)
        self.n_inbox = len(inbox)
        out = []
        if k % 3 == 0:
            out.append(
                ReferenceMessage(
                    source=self.name,
                    step=k,
                    t=t,
                    position=(self.acc, m[0], m[1] / 7),
                    velocity=(math.exp(-t), self.bias, 1 / 3),
                    heading=math.sqrt(t + 1e-9),
                )
            )
        return Command(self.acc, -self.acc / 3 + self.bias, math.cos(self.acc)), out

    def diagnostics(self):
        return (self.acc, float(self.n_inbox), self.bias)


def make_probe_agent(config: dict) -> ProbeAgent:
    if "gain" not in config:
        raise ValueError(f"probe agent {config.get('name')!r}: key 'gain' is missing (valid: a number)")
    return ProbeAgent(config)


def probe_requests(names, k: int, last_replies: dict[str, StepReply]) -> dict[str, StepRequest]:
    """Requests for step k: a deterministic measurement, and every outbox of step k-1 as inbox."""
    sent = (m for r in last_replies.values() for m in r.outbox)
    inbox = tuple(sorted(sent, key=lambda m: (m.source, m.step)))
    events = (AgentEvent("set_parameter", {"key": "bias", "value": 0.1 * k}),) if k % 50 == 7 else ()
    return {
        n: StepRequest(
            k=k,
            t=k * 0.01,
            measurement=Measurement(*(math.sin(k * 0.1 + i + j) * 10 for j in range(10))),
            inbox=tuple(m for m in inbox if m.source != n),
            events=events,
        )
        for i, n in enumerate(names)
    }


def in_process_replies(configs: dict[str, dict], steps: int) -> list[dict[str, StepReply]]:
    """The reference: the same agents called in the order of orchestrator/hosting/host.py, in this process."""
    from orchestrator.hosting.host import wire_config

    agents = {n: make_probe_agent(wire_config(c)) for n, c in configs.items()}
    out, last = [], {}
    for k in range(steps):
        replies = {}
        for n, req in probe_requests(list(configs), k, last).items():
            a = agents[n]
            for e in req.events:
                a.apply_event(e)
            cmd, outbox = a.step(req.k, req.t, req.measurement, req.inbox)
            replies[n] = StepReply(req.k, cmd, tuple(outbox), tuple(float(v) for v in a.diagnostics()))
        out.append(replies)
        last = replies
    return out


def probe_configs(n: int = 4, **extra) -> dict[str, dict]:
    names = ["L"] + [f"F{i}" for i in range(1, n)]
    return {
        name: {
            "name": name,
            "gain": 0.5 + i / 7,
            "role": "leader" if i == 0 else "follower",
            **extra.get(name, {}),
        }
        for i, name in enumerate(names)
    }


def live_pids(pids) -> list[int]:
    """The pids that still exist as processes (zombies count as gone only once reaped)."""
    alive = []
    for pid in pids:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            continue
        alive.append(pid)
    return alive


def agent_children() -> list[int]:
    """Any process whose command line is an agent runtime and whose parent is this test process."""
    found = []
    me = str(os.getpid())
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as f:
                ppid = f.read().rsplit(")", 1)[1].split()[1]
            with open(f"/proc/{entry}/cmdline", "rb") as f:
                cmd = f.read()
        except OSError:
            continue
        if ppid == me and b"orchestrator.hosting.agent_process" in cmd:
            found.append(int(entry))
    return found


@pytest.mark.multiprocess
@pytest.mark.timeout(120)
@pytest.mark.parametrize(("link", "step_in_receiver"), [("zenoh", True), ("zenoh", False), ("pipe", True)])
def test_process_host_is_bit_identical_to_in_process(link, step_in_receiver):
    configs = probe_configs(4)
    steps = 300
    expected = in_process_replies(configs, steps)
    with HOSTS[link](factory=PROBE, step_timeout_s=10.0, step_in_receiver=step_in_receiver) as host:
        host.start(configs)
        assert host.diagnostic_names() == {n: ("acc", "n_inbox", "bias") for n in configs}
        pids = [p.pid for p in host.procs.values()]
        assert len(live_pids(pids)) == 4
        last: dict[str, StepReply] = {}
        for k in range(steps):
            replies = host.exchange(probe_requests(list(configs), k, last))
            assert list(replies) == list(configs)
            assert same_bits(replies, expected[k]), f"step {k} differs"
            last = replies
    assert live_pids(pids) == []
    assert agent_children() == []


@pytest.mark.multiprocess
@pytest.mark.timeout(120)
@pytest.mark.parametrize("link", list(HOSTS))
def test_killed_agent_is_detected_within_one_step_timeout(link):
    configs = probe_configs(3)
    timeout = 3.0
    with HOSTS[link](factory=PROBE, step_timeout_s=timeout) as host:
        host.start(configs)
        pids = [p.pid for p in host.procs.values()]
        last: dict[str, StepReply] = {}
        for k in range(5):
            last = host.exchange(probe_requests(list(configs), k, last))
        os.kill(host.procs["F1"].pid, signal.SIGKILL)  # as a crash would, behind the host's back
        t0 = time.monotonic()
        with pytest.raises(AgentFailure) as info:
            host.exchange(probe_requests(list(configs), 5, last))
        elapsed = time.monotonic() - t0
        assert info.value.vehicle == "F1" and info.value.k == 5
        assert "exited" in info.value.reason or "lost" in info.value.reason
        assert elapsed < timeout
        assert set(info.value.replies) == {"L", "F2"}  # the survivors answered step 5
        # the run may continue without F1 (policy "continue"); F1 keeps failing at once
        survivors = {n: r for n, r in probe_requests(list(configs), 6, last).items() if n != "F1"}
        assert set(host.exchange(survivors)) == {"L", "F2"}
        with pytest.raises(AgentFailure, match="already failed"):
            host.exchange(probe_requests(list(configs), 7, last))
    assert live_pids(pids) == []


@pytest.mark.multiprocess
@pytest.mark.timeout(120)
@pytest.mark.parametrize("link", list(HOSTS))
def test_scheduled_kill_and_hung_agent_are_detected(link):
    configs = probe_configs(3, F2={"hang_at": 4})
    timeout = 4.0
    with HOSTS[link](factory=PROBE, step_timeout_s=timeout) as host:
        host.start(configs)
        pids = [p.pid for p in host.procs.values()]
        last: dict[str, StepReply] = {}
        for k in range(3):
            last = host.exchange(probe_requests(list(configs), k, last))
        host.kill("L")  # the kill_agent event: SIGKILL for real
        assert live_pids([host.procs["L"].pid]) == []
        with pytest.raises(AgentFailure) as info:
            host.exchange(probe_requests(list(configs), 3, last))
        assert (info.value.vehicle, info.value.k) == ("L", 3)
        last = info.value.replies
        # F2 stops itself (SIGSTOP) in step 4: found by the lease (about 1 s) before the step timeout
        t0 = time.monotonic()
        with pytest.raises(AgentFailure) as info:
            host.exchange({n: r for n, r in probe_requests(list(configs), 4, last).items() if n != "L"})
        assert (info.value.vehicle, info.value.k) == ("F2", 4), info.value.reason
        assert time.monotonic() - t0 < timeout
        assert set(info.value.replies) == {"F1"}
    assert live_pids(pids) == []
    assert agent_children() == []


def failure_at(host, configs: dict[str, dict], k_fail: int) -> tuple[AgentFailure, dict[str, StepReply]]:
    """Start ``host``, run steps 0 .. k_fail - 1, and return the AgentFailure that step k_fail raises
    (with the replies of step k_fail - 1)."""
    host.start(configs)
    last: dict[str, StepReply] = {}
    for k in range(k_fail):
        last = host.exchange(probe_requests(list(configs), k, last))
    with pytest.raises(AgentFailure) as info:
        host.exchange(probe_requests(list(configs), k_fail, last))
    return info.value, last


@pytest.mark.multiprocess
@pytest.mark.timeout(120)
def test_a_step_longer_than_the_lease_needs_step_in_receiver_off():
    """In the receiving thread (the default) a step blocks the agent's link: one longer than the
    lease is taken for a lost agent. Handed to a Python thread, it may take up to the step timeout."""
    lease_ms = 300
    configs = probe_configs(2, F1={"slow_at": (2, 3 * lease_ms / 1000)})
    expected = in_process_replies(configs, 4)
    with ProcessHost(factory=PROBE, step_timeout_s=10.0, lease_ms=lease_ms, step_in_receiver=False) as host:
        host.start(configs)
        last: dict[str, StepReply] = {}
        for k in range(4):
            last = host.exchange(probe_requests(list(configs), k, last))
            assert same_bits(last, expected[k]), f"step {k} differs"
    with ProcessHost(factory=PROBE, step_timeout_s=10.0, lease_ms=lease_ms) as host:
        failure, _ = failure_at(host, configs, 2)
        assert (failure.vehicle, failure.k) == ("F1", 2)
        assert "agent process exited/lost" in failure.reason
    assert agent_children() == []


def test_zenoh_runtime_of_the_agents_unless_the_user_chose_one():
    key = ZENOH_RUNTIME_ENV
    assert agent_environ({"OTHER": "x"}) == {"OTHER": "x", key: AGENT_RUNTIME}
    assert agent_environ({key: ORCHESTRATOR_RUNTIME})[key] == AGENT_RUNTIME  # ours: replaced
    assert agent_environ({key: "()"})[key] == "()"  # the user's: kept


@pytest.mark.multiprocess
@pytest.mark.timeout(120)
@pytest.mark.parametrize("link", list(HOSTS))
def test_agent_errors_are_reported_with_vehicle_and_step(link):
    configs = probe_configs(2, F1={"fail_at": 2})
    with HOSTS[link](factory=PROBE, step_timeout_s=5.0) as host:
        failure, _ = failure_at(host, configs, 2)
        assert (failure.vehicle, failure.k) == ("F1", 2)
        assert "probe failure requested at step 2" in failure.reason
        # a step number out of sequence is refused by the agent
        with pytest.raises(AgentFailure, match=r"step k=9 received after k=2 \(expected k=3\)"):
            host.exchange({"L": probe_requests(["L"], 9, {})["L"]})
    assert agent_children() == []


@pytest.mark.multiprocess
@pytest.mark.timeout(120)
def test_bad_config_fails_the_startup_with_the_agents_message():
    configs = {"L": {"name": "L", "gain": 1.0}, "F1": {"name": "F1"}}
    host = ProcessHost(factory=PROBE, startup_timeout_s=60.0)
    with pytest.raises(AgentFailure) as info:
        host.start(configs)
    assert info.value.vehicle == "F1"
    assert "key 'gain' is missing" in info.value.reason
    host.close()
    assert agent_children() == []


@pytest.mark.multiprocess
@pytest.mark.timeout(120)
def test_agents_exit_when_the_orchestrator_disappears():
    import subprocess
    import sys

    import zenoh

    # an orchestrator session that declares its token and config queryable, then vanishes
    host = ProcessHost(factory=PROBE)
    host._configs = probe_configs(1)
    host._prepare()  # this run's credentials
    host._open(zenoh)
    agent = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "orchestrator.hosting.agent_process",
            "--vehicle",
            "L",
            "--connect",
            host.endpoint,
            "--mode",
            "peer",
            "--key-prefix",
            host.keys.prefix,
            "--factory",
            PROBE,
        ],
        stderr=subprocess.PIPE,
        env=dict(os.environ, **host._secret.agent_environment()),
    )
    try:
        host._barrier()
        host._session.close()  # no STOP: the agent must notice the token going
        host._secret.cleanup()
        _, err = agent.communicate(timeout=30)
        assert agent.returncode == 3, err.decode()
        assert b"orchestrator's liveliness token disappeared" in err
    finally:
        if agent.poll() is None:
            agent.kill()
            agent.wait()


@pytest.mark.multiprocess
@pytest.mark.timeout(120)
def test_external_host_router_with_client_agents_started_first():
    import subprocess
    import sys
    from pathlib import Path

    configs = probe_configs(3)
    steps = 100
    expected = in_process_replies(configs, steps)
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parent.parent))
    # clients started before the router exists: they retry until it is up
    procs = [
        subprocess.Popen(
            [
                sys.executable,
                "-m",
                "orchestrator.hosting.agent_process",
                "--vehicle",
                n,
                "--connect",
                endpoint,
                "--wait",
                "60",
                "--factory",
                PROBE,
                "--insecure",
            ],
            env=env,
            stderr=subprocess.PIPE,
        )
        for n in configs
    ]
    try:
        with ExternalHost(endpoint=endpoint, insecure=True, factory=PROBE, startup_timeout_s=60.0) as host:
            host.start(configs)
            last: dict[str, StepReply] = {}
            for k in range(steps):
                last = host.exchange(probe_requests(list(configs), k, last))
                assert same_bits(last, expected[k]), f"step {k} differs"
        for proc in procs:  # STOP at close: each exits by itself, code 0
            _, err = proc.communicate(timeout=30)
            assert proc.returncode == 0, err.decode()
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait()


@pytest.mark.multiprocess
@pytest.mark.timeout(60)
def test_external_host_names_the_endpoint_it_cannot_listen_on():
    import socket

    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        endpoint = f"tcp/127.0.0.1:{busy.getsockname()[1]}"
        host = ExternalHost(endpoint=endpoint, insecure=True, startup_timeout_s=1.0)
        with pytest.raises(OSError, match=f"cannot open a Zenoh router listening on {endpoint}.*in use"):
            host.start({"L": {}})
        host.close()
    with pytest.raises(ValueError, match=r"'127\.0\.0\.1:7447' is not a Zenoh endpoint"):
        ExternalHost(endpoint="127.0.0.1:7447")


@pytest.mark.parametrize("endpoint", ["garbage", "tcp/", "tcpp/127.0.0.1:7447"])
@pytest.mark.timeout(120)
def test_an_agent_given_a_malformed_endpoint_is_refused_at_once_not_retried(endpoint):
    WAIT = ("--insecure", "--wait", "600")
    """A typo in --connect is not a host that is not up yet: exit 2 naming it, no retry loop
    (the agent's --wait is 10 minutes here, so a retry loop would outlast the timeout)."""
    import subprocess
    import sys

    p = subprocess.run(
        [sys.executable, "-m", "orchestrator.cli", "agent", "--vehicle", "F1", "--connect", endpoint, *WAIT],
        capture_output=True,
        text=True,
        timeout=90,
    )
    assert p.returncode == 2, p.stderr
    assert f"--connect: endpoint {endpoint!r} is not a Zenoh endpoint" in p.stderr
    assert "retrying" not in p.stderr
    for ok in ("tcp/127.0.0.1:7447", "tls/host.example:7447", "unixsock-stream//tmp/x.sock"):
        assert endpoint_problem(ok) is None
    from orchestrator.hosting.agent_process import lease_ms  # --lease-ms: refused, not the default

    for bad in ("0", "-5", "99", "600001", "1.5", "x"):
        with pytest.raises(argparse.ArgumentTypeError, match="valid: whole milliseconds from 100 to 600000"):
            lease_ms(bad)
    assert lease_ms("2500") == 2500


@pytest.mark.multiprocess
@pytest.mark.timeout(120)
def test_a_spawned_agent_stops_when_its_orchestrator_process_is_gone(tmp_path):
    """An agent spawned with --parent-pid (as ProcessHost spawns them) that is still looking for its
    orchestrator stops once that process is gone (killed before the agent reached it), instead of
    retrying for --wait: no orphan."""
    import subprocess
    import sys

    port = free_tcp_port()  # nobody listens there
    log = tmp_path / "agent.log"
    parent = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import subprocess, sys, os, time\n"
            "cmd = [sys.executable, '-m', 'orchestrator.cli', 'agent', '--vehicle', 'F1', '--connect',\n"
            f"       'tcp/127.0.0.1:{port}', '--insecure', '--wait', '600',\n"
            "       '--parent-pid', str(os.getpid())]\n"
            f"p = subprocess.Popen(cmd, stderr=open({str(log)!r}, 'wb'), start_new_session=True)\n"
            "print(p.pid, flush=True)\n"
            "time.sleep(600)\n",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    agent = int(parent.stdout.readline())
    try:
        deadline = time.monotonic() + 90
        while b"not reachable yet" not in (log.read_bytes() if log.exists() else b""):  # in its retry loop
            assert time.monotonic() < deadline, log.read_text()
            time.sleep(0.05)
        parent.kill()
        parent.wait()
        deadline = time.monotonic() + 30
        while (
            os.path.exists(f"/proc/{agent}")
            and open(f"/proc/{agent}/stat").read().rsplit(")", 1)[1].split()[0] != "Z"
        ):
            assert time.monotonic() < deadline, "the agent outlived its orchestrator process"
            time.sleep(0.05)
        assert "that spawned this agent is gone" in log.read_text()
    finally:
        parent.kill()
        try:
            os.kill(agent, signal.SIGKILL)
        except ProcessLookupError:
            pass


def test_agent_log_names_stay_within_what_a_file_system_takes(tmp_path):
    from orchestrator.hosting.zenoh_hosts import LOG_NAME_MAX, log_file_name

    assert log_file_name(["L", "F1"]) == "agent-L+F1.log"
    long = [c * 64 for c in "ABCD"]  # four 64-character names in one group: 270 bytes joined
    wide = ["é" * 64]  # one name of 64 two-byte characters... and of four-byte ones
    for vehicles in (long, wide, ["\U0001d4d0" * 64], long[:2]):
        name = log_file_name(vehicles)
        assert len(name.encode()) <= LOG_NAME_MAX and name.startswith("agent-") and name.endswith(".log")
        (tmp_path / name).write_text("x")  # the file system takes it
    assert log_file_name(long) != log_file_name([*long[:3], "E" * 64])  # the digest keeps them apart


@pytest.mark.multiprocess
@pytest.mark.timeout(120)
def test_agents_stopped_before_any_step_say_goodbye_and_exit_0(tmp_path, caplog):
    """A run that ends before its first step (the agents are up, nothing is stepped): each agent
    process still sends its BYE after its exit code is set, and the orchestrator's wait for it ends
    on that BYE or on its token's going (which may overtake it), never on the timeout; each exits 0,
    logging that it served no step."""
    with caplog.at_level("DEBUG", logger="orchestrator"):
        with ProcessHost(factory=PROBE, log_dir=tmp_path / "agents") as host:
            host.start(probe_configs(2))
            procs = list(host.procs.values())
    assert [p.returncode for p in procs] == [0, 0]
    said = [r.getMessage() for r in caplog.records]
    byes = {m for m in said if m.startswith("goodbye from")}
    # each one's BYE ends the wait for it, or its token's going does when that overtakes the BYE
    # (declarations travel at a higher priority): never the timeout
    assert byes <= {"goodbye from the agent process of L", "goodbye from the agent process of F1"}, byes
    assert not [m for m in said if m.startswith("no goodbye from")], said
    for log in (tmp_path / "agents").glob("*.log"):
        assert "stop received before any step; 0 steps served" in log.read_text(), log.read_text()[-2000:]
