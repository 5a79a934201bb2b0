"""Attacks on the distributed runtime by a stranger on the same host (tests/attacker.py: a separate
process with the project's code and what ``ps`` shows, but no secret), as peer and as client,
against real runs with real agent processes over real Zenoh sessions.

Bars: every run completes with the bytes of the undisturbed in-process run; no code from the wire
runs; a stranger on an authenticated run reads nothing; what was dropped is counted in summary.json.
The strangers join at an explicit barrier: the orchestrator's session is open and each stranger has
printed READY (or REFUSED) before the agents are started.
"""

from __future__ import annotations

import dataclasses
import json
import os
import queue
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from orchestrator.common import SCENARIOS_DIR
from orchestrator.hosting.credentials import NO_AUTH
from orchestrator.hosting.pipe_host import PipeProcessHost
from orchestrator.hosting.session import free_tcp_port
from orchestrator.hosting.zenoh_hosts import ExternalHost, ProcessHost
from orchestrator.runtime.master import run_scenario
from orchestrator.runtime.scenario import load_scenario
from tests.attacker import MARKER_FACTORY
from tests.test_transport import agent_children

pytestmark = pytest.mark.multiprocess

ROOT = Path(__file__).resolve().parent.parent
CLI = str(Path(sys.executable).with_name("auv-cosim"))
QUICK = SCENARIOS_DIR / "examples" / "quick_formation.toml"
ENV = dict(os.environ, PYTHONPATH=str(ROOT))


def scenario():
    """The quick formation (a leader, two followers, a link cut at 8 s), cut to 9 s."""
    sc = load_scenario(QUICK)
    return dataclasses.replace(sc, simulation=dataclasses.replace(sc.simulation, stop_time=9.0))


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("inprocess")
    assert run_scenario(scenario(), agents="inprocess", out_dir=out).completed
    return out


def same_results(a: Path, b: Path) -> bool:
    return all((a / f).read_bytes() == (b / f).read_bytes() for f in ("timeseries.csv", "messages.csv"))


class Stranger:
    """``python -m tests.attacker ROLE ...`` with its output lines in a queue."""

    def __init__(self, *args: str) -> None:
        self.args = args
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "tests.attacker", *args],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=ENV,
            cwd=ROOT,
        )
        self.lines: queue.Queue = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.put(line.strip())
        self.lines.put("EOF")

    def ready(self, timeout: float = 60.0) -> str:
        """Its first line other than COUNT: READY or REFUSED (the barrier)."""
        while True:
            line = self.lines.get(timeout=timeout)
            if not line.startswith("COUNT"):
                assert line.startswith(("READY", "REFUSED")), (line, self.proc.stderr.read())
                return line

    def finish(self) -> int | None:
        """Close its stdin; the count of frames it received (None if it was refused)."""
        if self.proc.poll() is None:
            self.proc.stdin.close()
        try:
            self.proc.wait(timeout=15)
        except subprocess.TimeoutExpired:  # its session's close hung: its last count is the answer
            self.kill()
        last = None
        while True:
            line = self.lines.get(timeout=10)
            if line == "EOF":
                return last
            if line.startswith(("DONE", "COUNT")):
                last = int(line.split()[1])

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


def start_agent(vehicles, endpoint: str, log: Path, *extra: str) -> subprocess.Popen:
    argv = [CLI, "agent", *(x for n in vehicles for x in ("--vehicle", n)), "--connect", endpoint]
    argv += ["--wait", "60", *extra]
    with open(log, "wb") as f:
        return subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=f, stderr=f, env=ENV, cwd=ROOT)


def start_agents_with(host, tmp_path: Path, agents: list) -> None:
    """Once the external host has started (and its strangers), start the agents L, F1, F2 by hand
    (--insecure), appended to ``agents``; their logs in tmp_path/agent-<name>.log."""
    launch = host._launch

    def launch_agents() -> None:
        launch()
        for n in ("L", "F1", "F2"):
            agents.append(start_agent([n], host.endpoint, tmp_path / f"agent-{n}.log", "--insecure"))

    host._launch = launch_agents


def with_strangers(host, make: list) -> list[Stranger]:
    """Start the strangers ``make(host)`` gives once the host's session is open, before its agents
    (the barrier: each has printed READY or REFUSED)."""
    strangers: list[Stranger] = []
    launch = host._launch

    def launch_after_strangers() -> None:
        for args in make(host):
            s = Stranger(*args)
            strangers.append(s)
            s.ready()
        launch()

    host._launch = launch_after_strangers
    return strangers


@pytest.mark.timeout(300)
@pytest.mark.parametrize("link", ["zenoh", "pipe"])
def test_a_stranger_reads_nothing_and_changes_nothing_in_a_processes_run(tmp_path, reference, link):
    host = (ProcessHost if link == "zenoh" else PipeProcessHost)(log_dir=tmp_path / "agents")
    strangers = with_strangers(
        host,
        lambda h: [
            ("eavesdrop", h.endpoint, h.keys.prefix, "peer"),
            ("eavesdrop", h.endpoint, h.keys.prefix, "client"),
            ("passive", h.endpoint, h.keys.prefix, "client"),
            ("forge", h.endpoint, h.keys.prefix, "peer"),
            ("malformed", h.endpoint, h.keys.prefix, "peer", "all"),
        ],
    )
    cmdlines: list[bytes] = []
    launch = host._launch

    def launch_and_look() -> None:
        launch()
        for proc in host.procs.values():  # what `ps` shows of the agents
            cmdlines.append(Path(f"/proc/{proc.pid}/cmdline").read_bytes())

    host._launch = launch_and_look
    try:
        res = run_scenario(scenario(), agents="processes", out_dir=tmp_path / "run", host=host)
    finally:
        counts = [s.finish() for s in strangers]
        for s in strangers:
            s.kill()
    assert res.completed, res.stopped_reason
    assert same_results(reference, tmp_path / "run")
    assert counts == [0, None, None, 0, 0]  # the peers heard nothing, the clients were refused
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["integrity"] == {
        "authenticated": True,
        "authentication": "usrpwd",
        "step_link": link,
        "foreign_frames_dropped": 0,  # nothing of theirs even reached the orchestrator
        "malformed_frames_dropped": 0,
        "conflicting_replies": 0,
        "stale_replies_dropped": 0,
    }
    secret = host._secret.agent[1]
    assert cmdlines and not any(secret.encode() in c for c in cmdlines)
    assert agent_children() == []


@pytest.mark.timeout(300)
def test_forged_and_malformed_frames_on_an_insecure_external_run_are_not_heard(tmp_path, reference):
    """On --insecure a stranger can join: its forged replies, forged leader broadcasts, STOP, KILL
    and step-jump frames toward the agents and its malformed frames are all dropped, counted."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    host = ExternalHost(endpoint=endpoint, insecure=True, startup_timeout_s=120.0)
    marker = tmp_path / "rival-ran"
    agents: list[subprocess.Popen] = []
    strangers = with_strangers(
        host,
        lambda h: [
            ("forge", endpoint, h.keys.prefix, "client"),
            ("malformed", endpoint, h.keys.prefix, "client", "all"),
            ("passive", endpoint, h.keys.prefix, "client"),
            ("rival-config", endpoint, h.keys.prefix, "client", MARKER_FACTORY, str(marker)),
        ],
    )
    start_agents_with(host, tmp_path, agents)
    try:
        res = run_scenario(scenario(), agents="external", out_dir=tmp_path / "run", host=host)
        codes = [a.wait(timeout=30) for a in agents]
    finally:
        counts = [s.finish() for s in strangers]
        for p in agents:
            if p.poll() is None:
                p.kill()
                p.wait()
        for s in strangers:
            s.kill()
    logs = {n: (tmp_path / f"agent-{n}.log").read_text() for n in ("L", "F1", "F2")}
    assert res.completed, (res.stopped_reason, logs)
    assert codes == [0, 0, 0], logs
    assert same_results(reference, tmp_path / "run")
    assert not marker.exists()  # the rival's factory never ran
    assert counts[0] > 0 and counts[1] > 0  # insecure: they did see the requests
    integrity = json.loads((tmp_path / "run" / "summary.json").read_text())["integrity"]
    assert integrity["authenticated"] is False
    assert integrity["foreign_frames_dropped"] > 0, integrity
    assert integrity["malformed_frames_dropped"] > 0, integrity
    assert integrity["conflicting_replies"] == 0
    for n, text in logs.items():  # the agents dropped the forged control frames and the rival's config
        assert "dropped a foreign frame" in text, (n, text[-2000:])
        assert "Traceback" not in text


@pytest.mark.timeout(300)
def test_replayed_old_replies_are_counted_not_queued_and_logged_once(tmp_path, reference, caplog):
    """On --insecure a stranger replays genuine reply frames of earlier steps under their senders'
    copied ids: the results are the reference's, every replayed frame is counted as stale (none as
    conflicting), and the orchestrator logs one line per group for them, not one per frame."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    host = ExternalHost(endpoint=endpoint, insecure=True, startup_timeout_s=120.0)
    agents: list[subprocess.Popen] = []
    strangers = with_strangers(host, lambda h: [("replay", endpoint, h.keys.prefix, "client")])
    start_agents_with(host, tmp_path, agents)
    try:
        with caplog.at_level("DEBUG", logger="orchestrator"):
            res = run_scenario(scenario(), agents="external", out_dir=tmp_path / "run", host=host)
        codes = [a.wait(timeout=30) for a in agents]
    finally:
        replayed = strangers[0].finish()
        for p in agents:
            if p.poll() is None:
                p.kill()
                p.wait()
        strangers[0].kill()
    assert res.completed, res.stopped_reason
    assert codes == [0, 0, 0]
    assert same_results(reference, tmp_path / "run")
    integrity = json.loads((tmp_path / "run" / "summary.json").read_text())["integrity"]
    assert replayed > 100 and integrity["stale_replies_dropped"] > 100, (replayed, integrity)
    assert integrity["conflicting_replies"] == 0 and integrity["malformed_frames_dropped"] == 0
    stale = [r for r in caplog.records if "dropped a stale frame" in r.getMessage()]
    assert 1 <= sum(r.levelname == "WARNING" for r in stale) <= 3  # one warning per group, the rest debug


@pytest.mark.timeout(300)
def test_a_second_agent_for_a_served_vehicle_is_named_and_refused(tmp_path, reference, caplog):
    """A second `auv-cosim agent --vehicle L` while L's agent serves the run: the orchestrator says
    so once, naming that process, drops its frames, and the results are the reference's."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    host = ExternalHost(endpoint=endpoint, insecure=True, startup_timeout_s=120.0)
    agents: list[subprocess.Popen] = []
    start_agents_with(host, tmp_path, agents)

    class SecondAgent:  # a step observer: at step 1, when L is served, start another agent for L
        def start(self, *args, **kwargs) -> None:
            pass

        def finish(self, summary) -> None:
            pass

        def __call__(self, k, *step) -> None:
            if k == 1:
                agents.append(start_agent(["L"], endpoint, tmp_path / "agent-L2.log", "--insecure"))
                deadline = time.monotonic() + 60
                while not host.integrity()["foreign_frames_dropped"]:  # the barrier: its READY heard
                    assert time.monotonic() < deadline, (tmp_path / "agent-L2.log").read_text()
                    time.sleep(0.01)

    second_agent = SecondAgent()

    try:
        with caplog.at_level("WARNING", logger="orchestrator"):
            res = run_scenario(
                scenario(), agents="external", out_dir=tmp_path / "run", host=host, observers=[second_agent]
            )
    finally:
        for p in agents:
            if p.poll() is None:
                p.kill()
            p.wait()
    assert res.completed, res.stopped_reason
    assert same_results(reference, tmp_path / "run")
    (said,) = [r.getMessage() for r in caplog.records if "a second agent process" in r.getMessage()]
    assert f"pid {agents[-1].pid}" in said and "announced L" in said and "refused" in said


@pytest.mark.timeout(120)
@pytest.mark.parametrize("factory", [MARKER_FACTORY, "os:system"])
def test_a_fake_orchestrator_cannot_run_code_on_an_agent(tmp_path, factory):
    """A router squatting the endpoint before the real orchestrator, answering with a code-running
    factory: the agent refuses it, naming it, and nothing runs."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    marker = tmp_path / "ran"
    fake = Stranger("fake-orchestrator", endpoint, "auv-cosim", factory, str(marker))
    try:
        assert fake.ready().startswith("READY")
        agent = start_agent(["L"], endpoint, tmp_path / "agent.log", "--insecure")
        code = agent.wait(timeout=60)
        asked = fake.finish()
    finally:
        fake.kill()
    text = (tmp_path / "agent.log").read_text()
    assert code == 1, text
    assert f"agent factory {factory!r} is not known to this agent process, refused" in text, text
    assert "Traceback" not in text
    assert asked and asked >= 1
    assert not marker.exists()


@pytest.mark.timeout(300)
def test_a_passive_subscriber_that_never_reads_does_not_stall_the_run(tmp_path, reference):
    """A client subscribed to every group's replies whose queue is never read (the router's link to
    it is closed after a tenth of a lease blocked): the run goes on, bytes unchanged."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    host = ExternalHost(endpoint=endpoint, insecure=True, startup_timeout_s=120.0)
    agents: list[subprocess.Popen] = []
    strangers = with_strangers(host, lambda h: [("passive", endpoint, h.keys.prefix, "client")])
    launch = host._launch

    def launch_agents() -> None:
        launch()
        agents.append(start_agent(["L", "F1", "F2"], endpoint, tmp_path / "agents.log", "--insecure"))

    host._launch = launch_agents
    try:
        res = run_scenario(scenario(), agents="external", out_dir=tmp_path / "run", host=host)
        code = agents[0].wait(timeout=30)
    finally:
        for s in strangers:
            s.finish()
            s.kill()
        for p in agents:
            if p.poll() is None:
                p.kill()
                p.wait()
    assert res.completed, res.stopped_reason
    assert code == 0
    assert same_results(reference, tmp_path / "run")


@pytest.mark.timeout(300)
def test_a_passive_subscriber_on_an_unauthenticated_peer_orchestrator_does_not_stall_it(tmp_path, reference):
    """The stall as first found: a processes run (the orchestrator a Zenoh peer), here with its
    authentication taken off so that the stranger can join, and a client subscribed to the replies
    that never reads. The orchestrator's Zenoh runtime blocked on the BLOCK frames toward it for
    Zenoh's 5 s, sent no keep-alives meanwhile, and the agents left after one lease (exit code 3);
    a link blocked for a tenth of a lease is now closed instead."""
    wrapper = tmp_path / "python-insecure"
    wrapper.write_text(f'#!/bin/sh\nexec {sys.executable} "$@" --insecure\n')
    wrapper.chmod(0o700)
    host = ProcessHost(python=str(wrapper))
    prepare = host._prepare

    def prepare_without_auth() -> None:
        prepare()
        host._auth = NO_AUTH
        host._secret.cleanup()
        host._secret = None

    host._prepare = prepare_without_auth
    strangers = with_strangers(host, lambda h: [("passive", h.endpoint, h.keys.prefix, "client")])
    try:
        res = run_scenario(scenario(), agents="processes", out_dir=tmp_path / "run", host=host)
    finally:
        for s in strangers:
            s.finish()
            s.kill()
    assert res.completed, res.stopped_reason
    assert same_results(reference, tmp_path / "run")
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["integrity"]["authenticated"] is False


@pytest.mark.timeout(120)
def test_a_non_finite_command_from_the_runs_own_agent_fails_that_agent_named():
    from orchestrator.hosting.host import AgentFailure
    from tests.test_transport import probe_configs, probe_requests

    configs = probe_configs(2)
    configs["F1"] = {**configs["F1"], "nan_at": 3}
    with ProcessHost(factory="tests.attacker:make_nan_agent", step_timeout_s=10.0) as host:
        host.start(configs)
        last: dict = {}
        for k in range(3):
            last = host.exchange(probe_requests(list(configs), k, last))
        with pytest.raises(AgentFailure) as info:
            host.exchange(probe_requests(list(configs), 3, last))
    assert (info.value.vehicle, info.value.k) == ("F1", 3)
    assert "non-finite command (nan," in info.value.reason
    assert list(info.value.replies) == ["L"]  # the other agent's reply is kept
    assert agent_children() == []


@pytest.mark.timeout(300)
def test_a_mutual_tls_run_refuses_strangers_without_a_certificate(tmp_path, reference):
    made = subprocess.run([CLI, "credentials", "new", str(tmp_path / "creds")], capture_output=True, env=ENV)
    assert made.returncode == 0, made.stderr
    port = free_tcp_port()
    endpoint = f"tls/127.0.0.1:{port}"
    host = ExternalHost(endpoint=endpoint, credentials=tmp_path / "creds", startup_timeout_s=120.0)
    agents: list[subprocess.Popen] = []
    strangers = with_strangers(
        host,
        lambda h: [
            ("eavesdrop", endpoint, h.keys.prefix, "client"),  # TLS without a certificate
            ("eavesdrop", f"tcp/127.0.0.1:{port}", h.keys.prefix, "client"),  # plain TCP to the TLS port
        ],
    )
    launch = host._launch

    def launch_agents() -> None:
        launch()
        creds = ["--credentials", str(tmp_path / "creds")]
        agents.append(start_agent(["L", "F1", "F2"], endpoint, tmp_path / "agents.log", *creds))

    host._launch = launch_agents
    try:
        res = run_scenario(scenario(), agents="external", out_dir=tmp_path / "run", host=host)
        code = agents[0].wait(timeout=30)
    finally:
        counts = [s.finish() for s in strangers]
        for p in agents:
            if p.poll() is None:
                p.kill()
                p.wait()
    assert res.completed, res.stopped_reason
    assert code == 0, (tmp_path / "agents.log").read_text()
    assert counts == [None, None]  # both refused at the transport
    assert same_results(reference, tmp_path / "run")
    integrity = json.loads((tmp_path / "run" / "summary.json").read_text())["integrity"]
    assert integrity["authenticated"] is True and integrity["authentication"] == "mtls"
