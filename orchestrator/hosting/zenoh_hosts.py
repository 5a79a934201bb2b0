"""The Zenoh agent hosts: the orchestrator's side of a run whose agents are processes.

Two hosts implement the ``AgentHost`` protocol of ``orchestrator/hosting/host.py`` over Eclipse Zenoh
(keys and frames: ``orchestrator/hosting/wire.py``; session configs: ``orchestrator/hosting/session.py``):

- :class:`ProcessHost` (``--agents processes``): spawns one agent process per vehicle
  (``python -m orchestrator.hosting.agent_process``) on loopback. Every session is a Zenoh *peer* with
  multicast and gossip scouting off; the orchestrator listens on ``tcp/127.0.0.1:<free port>`` and
  the agents connect to it.
- :class:`ExternalHost` (``--agents external``): the orchestrator's session is a Zenoh *router*
  listening on a configurable endpoint; agents started by hand (``auv-cosim agent --vehicle NAME
  --connect tcp/HOST:PORT``), possibly on other hosts, connect to it as *clients*.

Startup barrier: ``start`` returns when every agent has sent READY, its liveliness token is
present and the orchestrator's request publisher to it reports a matching subscriber (Zenoh drops
a sample put before the publisher has a matching subscriber). No sleeps: every wait is on a queue
fed by callbacks.

Failure detection: a killed agent's liveliness token disappears within milliseconds; a frozen one's
after the lease (``transport/link/tx/lease`` = 1 s here); either wakes ``exchange`` at once and it
raises ``AgentFailure(vehicle, k, reason)``. A reply missing after ``step_timeout_s`` raises too.

An agent runs its step right in its Zenoh worker thread (``step_in_receiver``, the default): one
thread wake-up per step in an agent process. The price: the agent's link is not served during a
step, so a step longer than the lease counts as a lost agent; ``step_in_receiver=False`` hands each
step to a Python thread instead.
"""

from __future__ import annotations

import json
import logging
import os
import queue
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from agents.messages import StepReply, StepRequest
from orchestrator.hosting.host import AgentFailure
from orchestrator.hosting.session import (
    LEASE_MS,
    ORCHESTRATOR_RUNTIME,
    agent_environ,
    free_tcp_port,
    session_config,
    undeclare_all,
    use_zenoh_runtime,
)
from orchestrator.hosting.wire import (
    BYE,
    DEFAULT_KEY_PREFIX,
    ERROR,
    FRAME_K,
    KILL,
    READY,
    REPLY,
    STOP,
    Keys,
    check_vehicle_name,
    decode_control,
    decode_step_reply,
    encode_control,
    encode_step_request,
)

log = logging.getLogger(__name__)

DEFAULT_EXTERNAL_ENDPOINT = "tcp/0.0.0.0:7447"
DEFAULT_FACTORY = "agents.agent:make_agent"


class _ReplyCollector:
    """Gathers the REPLY frames of one step in Zenoh's callback threads and wakes the waiting
    orchestrator once, when the last one is in (one thread hand-off per step, not one per agent)."""

    def __init__(self, events: queue.SimpleQueue) -> None:
        self._lock = threading.Lock()
        self._events = events
        self._k = -1
        self._expect: set[str] = set()
        self._frames: dict[str, bytes] = {}

    def arm(self, k: int, names: Sequence[str]) -> None:
        with self._lock:
            self._k, self._expect, self._frames = k, set(names), {}

    def offer(self, name: str, data: bytes) -> bool:
        """Take a frame if it is an expected REPLY of the current step (callback thread)."""
        if data[0] != REPLY:
            return False
        with self._lock:
            if name not in self._expect or FRAME_K.unpack_from(data, 2)[0] != self._k:
                return False
            self._expect.discard(name)
            self._frames[name] = data
            last = not self._expect
        if last:
            self._events.put(("", "all", None))
        return True

    def drop(self, name: str) -> bool:
        """Stop waiting for ``name``; True if it was still awaited (it has failed this step)."""
        with self._lock:
            if name in self._expect:
                self._expect.discard(name)
                return True
            return False

    def done(self) -> bool:
        with self._lock:
            return not self._expect

    def missing(self) -> list[str]:
        with self._lock:
            names, self._expect = sorted(self._expect), set()
            return names

    def take(self) -> dict[str, bytes]:
        with self._lock:
            frames, self._frames, self._expect = self._frames, {}, set()
            return frames


class _ZenohHost:
    """What ProcessHost and ExternalHost share: the orchestrator's session, barrier and exchange."""

    _mode = "peer"

    def __init__(
        self,
        *,
        key_prefix: str = DEFAULT_KEY_PREFIX,
        step_timeout_s: float = 5.0,
        startup_timeout_s: float = 60.0,
        factory: str = DEFAULT_FACTORY,
        lease_ms: int = LEASE_MS,
        step_in_receiver: bool = True,
    ) -> None:
        """step_in_receiver: the agents run their steps right in Zenoh's receiving thread (one thread
        wake-up per step less); an agent step longer than the lease (``lease_ms``) then stops that
        agent's link, and it is reported lost. False: each step is handed to a Python thread first,
        and a step may take up to ``step_timeout_s``."""
        if step_timeout_s <= 0:
            raise ValueError(f"step_timeout_s = {step_timeout_s} is not valid (valid: > 0 s)")
        if startup_timeout_s <= 0:
            raise ValueError(f"startup_timeout_s = {startup_timeout_s} is not valid (valid: > 0 s)")
        self.keys = Keys(key_prefix)
        self.step_timeout_s = float(step_timeout_s)
        self.startup_timeout_s = float(startup_timeout_s)
        self.factory = factory
        self.lease_ms = int(lease_ms)
        self.step_in_receiver = bool(step_in_receiver)
        self._session: Any = None
        self._entities: list[Any] = []
        self._pubs: dict[str, Any] = {}
        self._configs: dict[str, dict] = {}
        self._diag_names: dict[str, tuple[str, ...]] = {}
        self._ready: dict[str, dict] = {}
        self._alive: set[str] = set()
        self._lost: set[str] = set()
        self._failed: dict[str, str] = {}
        self._events: queue.SimpleQueue = queue.SimpleQueue()
        self._collector = _ReplyCollector(self._events)
        self._closed = False

    # -- context manager
    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- hooks for subclasses
    def _listen_endpoints(self) -> list[str]:
        raise NotImplementedError

    def _launch(self) -> None:
        """Start the agents (ProcessHost) or tell the user how to (ExternalHost)."""

    def _dead_agents(self) -> list[tuple[str, str]]:
        """(vehicle, reason) of agents known to be dead by other means than liveliness."""
        return []

    def _missing_message(self, missing: list[str]) -> str:
        return f"vehicles still missing: {', '.join(missing)}"

    def _on_failure(self, name: str) -> None:
        """Called once an agent has been declared failed."""

    # -- protocol
    def start(self, configs: dict[str, dict]) -> None:
        """Open the session, hand each agent its config, return after the startup barrier."""
        import zenoh  # heavy and needed only with agent processes: in-process runs never load it

        if self._session is not None:
            raise RuntimeError("this host was already started; use a new host for a new run")
        if not configs:
            raise ValueError("no agent configs given: a run needs at least one vehicle")
        for name in configs:
            check_vehicle_name(name)
        self._configs = {name: dict(cfg) for name, cfg in configs.items()}
        try:
            self._open(zenoh)
            self._launch()
            self._barrier()
        except BaseException:
            self.close()
            raise

    def _open(self, zenoh) -> None:
        self._session = self._open_session(zenoh)
        s = self._session
        ev = self._events
        keys = self.keys
        collector = self._collector
        block, reliable = zenoh.CongestionControl.BLOCK, zenoh.Reliability.RELIABLE
        self._entities.append(s.declare_queryable(keys.configs, self._answer_config))

        def on_liveliness(sample) -> None:
            name = keys.name_from(str(sample.key_expr))
            if sample.kind == zenoh.SampleKind.PUT:
                self._alive.add(name)
                ev.put((name, "alive", None))
            else:
                self._alive.discard(name)
                self._lost.add(name)
                ev.put((name, "lost", None))

        configs = self._configs

        def on_reply(sample) -> None:
            name = keys.name_from(str(sample.key_expr))
            if name in configs:
                data = sample.payload.to_bytes()
                if not collector.offer(name, data):
                    ev.put((name, "msg", data))

        # One subscriber for every agent's replies: zenoh-python runs each subscriber's Python
        # callback in a thread of its own, so one thread wakes per step instead of one per agent
        # (6.5-6.9 s against 7.1-7.6 s for 4,000 steps of case 2 in A/B runs; docs/multi-host.md).
        self._entities.append(s.declare_subscriber(keys.replies, on_reply))
        for name in self._configs:
            pub = s.declare_publisher(
                keys.request(name), congestion_control=block, reliability=reliable, express=True
            )
            self._pubs[name] = pub

            def on_match(status, name=name) -> None:
                ev.put((name, "match", status.matching))

            self._entities.append(pub.declare_matching_listener(on_match))
        self._entities.append(
            s.liveliness().declare_subscriber(keys.agents_alive, on_liveliness, history=True)
        )
        # last: the token tells agents that everything they need is declared
        self._entities.append(s.liveliness().declare_token(keys.orchestrator_alive))

    def _open_session(self, zenoh):
        use_zenoh_runtime(ORCHESTRATOR_RUNTIME)
        endpoints = self._listen_endpoints()
        conf = session_config(mode=self._mode, listen=endpoints, lease_ms=self.lease_ms)
        try:
            return zenoh.open(conf)
        except zenoh.ZError as exc:
            raise OSError(
                f"cannot open a Zenoh {self._mode} listening on {', '.join(endpoints)}: {exc} "
                "(is the port in use by another run? choose another endpoint)"
            ) from exc

    def _answer_config(self, query) -> None:
        name = self.keys.name_from(str(query.key_expr))
        cfg = self._configs.get(name)
        if cfg is None:
            query.reply_err(f"vehicle {name!r} is not in this run (valid: {', '.join(self._configs)})")
            return
        body = {
            "vehicle": name,
            "config": cfg,
            "factory": self.factory,
            "step_timeout_s": self.step_timeout_s,
            "step_in_receiver": self.step_in_receiver,
        }
        query.reply(query.key_expr, json.dumps(body))

    def _barrier(self) -> None:
        deadline = time.monotonic() + self.startup_timeout_s
        next_note = time.monotonic() + 10.0
        while True:
            missing = [
                n
                for n in self._configs
                if n not in self._ready or n not in self._alive or not self._pubs[n].matching_status.matching
            ]
            if not missing:
                break
            now = time.monotonic()
            if now >= deadline:
                raise TimeoutError(
                    f"startup barrier not reached within {self.startup_timeout_s:g} s; "
                    + self._missing_message(missing)
                )
            if now >= next_note:
                log.info("waiting for agents: %s", self._missing_message(missing))
                next_note = now + 10.0
            try:
                name, what, payload = self._events.get(timeout=min(0.5, deadline - now, next_note - now))
            except queue.Empty:
                dead = self._dead_agents()
                if dead:
                    raise AgentFailure(dead[0][0], -1, dead[0][1] + " during startup") from None
                continue
            if what == "msg":
                kind, body = decode_control(payload)
                if kind == READY:
                    first = self._ready.get(name)
                    if first is not None and (first.get("pid"), first.get("host")) != (
                        body.get("pid"),
                        body.get("host"),
                    ):
                        raise AgentFailure(
                            name,
                            -1,
                            f"two agents were started for {name!r} (pid "
                            f"{first.get('pid')} on {first.get('host')} and pid "
                            f"{body.get('pid')} on {body.get('host')}); stop one",
                        )
                    self._ready[name] = body
                    self._diag_names[name] = tuple(body.get("diagnostic_names", ()))
                    log.debug("agent %s ready (pid %s on %s)", name, body.get("pid"), body.get("host"))
                elif kind == ERROR:
                    raise AgentFailure(name, -1, f"agent could not start: {body}")
            elif what == "lost" and name in self._ready:
                raise AgentFailure(
                    name, -1, "agent process exited/lost during startup (liveliness token gone)"
                )
        log.info("startup barrier reached: %d agents ready", len(self._configs))

    def diagnostic_names(self) -> dict[str, tuple[str, ...]]:
        return dict(self._diag_names)

    def exchange(self, requests: dict[str, StepRequest]) -> dict[str, StepReply]:
        """Send each agent its StepRequest and return its StepReply (same order as ``requests``)."""
        if self._session is None or self._closed:
            raise RuntimeError("exchange() called on a host that is not started or already closed")
        failures: dict[str, str] = {}
        for name in requests:
            if name not in self._pubs:
                raise KeyError(f"vehicle {name!r} is not hosted here (valid: {', '.join(self._pubs)})")
            if name in self._failed:
                failures[name] = f"agent already failed: {self._failed[name]}"
            elif name in self._lost:
                failures[name] = "agent process exited/lost (liveliness token gone)"
        sent = [name for name in requests if name not in failures]
        collector = self._collector
        k = next(iter(requests.values())).k if requests else -1
        collector.arm(k, sent)
        wires: dict[int, bytes] = {}  # the requests hold the messages until the loop is done
        for name in sent:
            self._pubs[name].put(encode_step_request(requests[name], wires))
        deadline = time.monotonic() + self.step_timeout_s
        get = self._events.get
        while not collector.done():
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                for late in collector.missing():
                    failures[late] = f"no reply within {self.step_timeout_s:g} s (step timeout)"
                break
            try:
                name, what, payload = get(timeout=min(remaining, 0.5))
            except queue.Empty:
                for dead, reason in self._dead_agents():
                    if collector.drop(dead):
                        failures[dead] = reason
                continue
            if what == "msg":
                if name in requests and payload[0] == ERROR and collector.drop(name):
                    failures[name] = f"agent raised: {decode_control(payload)[1]}"
                elif payload[0] == REPLY and not collector.offer(name, payload):  # a late reply
                    log.warning(
                        "agent %s replied for step %d during step %d; ignored",
                        name,
                        FRAME_K.unpack_from(payload, 2)[0],
                        k,
                    )
            elif what == "lost" and collector.drop(name):
                failures[name] = "agent process exited/lost (liveliness token gone)"
        frames = collector.take()
        replies = {name: decode_step_reply(frames[name]) for name in requests if name in frames}
        if failures:
            for name, reason in failures.items():
                self._failed.setdefault(name, reason)
                self._on_failure(name)
            first = next(n for n in requests if n in failures)
            raise AgentFailure(first, requests[first].k, failures[first], replies)
        return {name: replies[name] for name in requests}

    def kill(self, name: str) -> None:
        raise NotImplementedError

    def _send(self, name: str, frame: bytes) -> None:
        pub = self._pubs.get(name)
        if pub is not None:
            try:
                pub.put(frame)
            except Exception as exc:  # the session may already be half-closed on an error path
                log.debug("could not send to %s: %s", name, exc)

    def _shutdown_agents(self, timeout_s: float = 5.0) -> None:
        """STOP every agent and wait (up to ``timeout_s``) for each live one's BYE or its token to go.

        Waiting matters: the liveliness token of this session could otherwise overtake the STOP
        sample (declarations travel at a higher priority), and the agent would think we crashed.
        """
        for name in self._pubs:
            self._send(name, encode_control(STOP))
        waiting = {n for n in self._pubs if n in self._alive and n not in self._lost}
        deadline = time.monotonic() + timeout_s
        while waiting:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                log.warning("no goodbye from agents %s within %g s", ", ".join(sorted(waiting)), timeout_s)
                return
            try:
                name, what, payload = self._events.get(timeout=remaining)
            except queue.Empty:
                continue
            if what == "lost" or (what == "msg" and payload[0] == BYE):
                waiting.discard(name)

    def close(self) -> None:
        """Stop every agent, reap spawned processes, close the session. Idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            if self._session is not None:
                self._shutdown_agents()
            self._reap()
        finally:
            if self._session is not None:
                undeclare_all(reversed(self._entities), log)
                undeclare_all(self._pubs.values(), log)
                self._session.close()
                self._session = None

    def _reap(self) -> None:
        """Wait for spawned processes (ProcessHost)."""


class ProcessHost(_ZenohHost):
    """One agent process per vehicle, spawned on loopback, Zenoh peers (``--agents processes``)."""

    _mode = "peer"

    def __init__(
        self,
        *,
        log_dir: str | Path | None = None,
        shutdown_timeout_s: float = 5.0,
        python: str | None = None,
        **kwargs: Any,
    ) -> None:
        """log_dir: where each agent's stderr goes (``agent-<name>.log``); a temporary dir if None."""
        kwargs.setdefault("startup_timeout_s", 60.0)
        kwargs.setdefault("key_prefix", f"{DEFAULT_KEY_PREFIX}/run-{os.getpid()}-{time.monotonic_ns()}")
        super().__init__(**kwargs)
        self.shutdown_timeout_s = float(shutdown_timeout_s)
        self.python = python or sys.executable
        self._tmpdir: tempfile.TemporaryDirectory | None = None
        self.log_dir = Path(log_dir) if log_dir is not None else None
        self.endpoint = ""
        self.procs: dict[str, subprocess.Popen] = {}
        self._logs: dict[str, Any] = {}

    def _listen_endpoints(self) -> list[str]:
        self.endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
        return [self.endpoint]

    def _open_session(self, zenoh):
        for attempt in range(5):  # the free port may be taken between the probe and the bind
            try:
                return super()._open_session(zenoh)
            except OSError as exc:
                if attempt == 4:
                    raise
                log.debug("%s; trying another port", exc)
        raise AssertionError("unreachable")

    def _launch(self) -> None:
        if self.log_dir is None:
            self._tmpdir = tempfile.TemporaryDirectory(prefix="auv-cosim-agents-")
            self.log_dir = Path(self._tmpdir.name)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        env = agent_environ(os.environ)
        root = str(Path(__file__).resolve().parents[2])  # the repository: agents/ and orchestrator/
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        # One BLAS/OpenMP thread per agent: an agent's arrays are small, and idle pools of worker
        # threads in four processes only add to the contention for the cores.
        for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            env.setdefault(var, "1")
        for name in self._configs:
            cmd = [
                self.python,
                "-m",
                "orchestrator.hosting.agent_process",
                "--vehicle",
                name,
                "--connect",
                self.endpoint,
                "--mode",
                "peer",
                "--key-prefix",
                self.keys.prefix,
                "--lease-ms",
                str(self.lease_ms),
            ]
            logf = open(self.log_dir / f"agent-{name}.log", "wb")  # closed in _reap
            self._logs[name] = logf
            # Own session: Ctrl-C goes to the orchestrator alone, which then stops the agents.
            self.procs[name] = subprocess.Popen(
                cmd, stdin=subprocess.DEVNULL, stdout=logf, stderr=logf, env=env, start_new_session=True
            )
            log.debug("spawned agent %s: pid %d", name, self.procs[name].pid)

    def _tail(self, name: str, lines: int = 8) -> str:
        if self.log_dir is None:
            return ""
        try:
            text = (self.log_dir / f"agent-{name}.log").read_text(errors="replace").strip().splitlines()
        except OSError:
            return ""
        return (" | last log lines: " + " / ".join(text[-lines:])) if text else ""

    def _dead_agents(self) -> list[tuple[str, str]]:
        return [
            (name, f"agent process exited with code {proc.returncode}{self._tail(name)}")
            for name, proc in self.procs.items()
            if name not in self._failed and proc.poll() is not None
        ]

    def _missing_message(self, missing: list[str]) -> str:
        parts = []
        for name in missing:
            proc = self.procs.get(name)
            rc = proc.poll() if proc is not None else None
            state = f"exited with code {rc}{self._tail(name)}" if rc is not None else "not ready"
            parts.append(f"{name} ({state})")
        return "vehicles still missing: " + ", ".join(parts)

    def _on_failure(self, name: str) -> None:
        proc = self.procs.get(name)
        if proc is not None and proc.poll() is None:  # hung or failed: make sure it does not linger
            proc.kill()
            proc.wait()

    def kill(self, name: str) -> None:
        """Scheduled kill_agent: SIGKILL that vehicle's process (detection follows via liveliness)."""
        proc = self.procs.get(name)
        if proc is None:
            raise KeyError(f"vehicle {name!r} has no agent process (valid: {', '.join(self.procs)})")
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait()
        log.info("killed agent %s (pid %d)", name, proc.pid)

    def _reap(self) -> None:
        deadline = time.monotonic() + self.shutdown_timeout_s
        for name, proc in self.procs.items():
            try:
                proc.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning(
                    "agent %s (pid %d) did not stop within %g s; killing it",
                    name,
                    proc.pid,
                    self.shutdown_timeout_s,
                )
                proc.kill()
                proc.wait()
            except BaseException:  # Ctrl-C while waiting: still leave no process behind
                proc.kill()
                proc.wait()
                raise
        for f in self._logs.values():
            f.close()
        if self._tmpdir is not None:
            self._tmpdir.cleanup()
            self._tmpdir = None


class ExternalHost(_ZenohHost):
    """Agents started by hand, possibly on other hosts; the orchestrator is a Zenoh router."""

    _mode = "router"

    def __init__(self, *, endpoint: str = DEFAULT_EXTERNAL_ENDPOINT, **kwargs: Any) -> None:
        """endpoint: where the router listens, e.g. ``tcp/0.0.0.0:7447`` (open that TCP port)."""
        kwargs.setdefault("startup_timeout_s", 300.0)
        super().__init__(**kwargs)
        if not endpoint.startswith(("tcp/", "udp/", "quic/", "tls/", "ws/")):
            raise ValueError(f"endpoint {endpoint!r} is not a Zenoh endpoint (valid: e.g. tcp/0.0.0.0:7447)")
        self.endpoint = endpoint

    def _listen_endpoints(self) -> list[str]:
        return [self.endpoint]

    def connect_endpoint(self) -> str:
        """The endpoint an agent on another host should connect to."""
        proto, _, addr = self.endpoint.partition("/")
        host, _, port = addr.rpartition(":")
        if host in ("0.0.0.0", "[::]", ""):
            host = socket.gethostname()
        return f"{proto}/{host}:{port}"

    def agent_command(self, name: str) -> str:
        cmd = f"auv-cosim agent --vehicle {name} --connect {self.connect_endpoint()}"
        if self.keys.prefix != DEFAULT_KEY_PREFIX:
            cmd += f" --key-prefix {self.keys.prefix}"
        return cmd

    def _launch(self) -> None:
        log.info(
            "router listening on %s; waiting for %d agents. Start each with:",
            self.endpoint,
            len(self._configs),
        )
        for name in self._configs:
            log.info("  %s", self.agent_command(name))

    def _missing_message(self, missing: list[str]) -> str:
        return (
            "vehicles still missing: "
            + ", ".join(missing)
            + "; start each with: "
            + "; ".join(self.agent_command(n) for n in missing)
        )

    def kill(self, name: str) -> None:
        """Scheduled kill_agent: the agent SIGKILLs itself on request (it may be on another host)."""
        if name not in self._pubs:
            raise KeyError(f"vehicle {name!r} is not hosted here (valid: {', '.join(self._pubs)})")
        self._send(name, encode_control(KILL))
        log.info("sent kill to agent %s", name)
