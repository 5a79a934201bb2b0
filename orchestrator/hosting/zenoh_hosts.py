"""Zenoh transport: session configs, key expressions, the step wire codec and the Zenoh agent hosts.

Two hosts implement the ``AgentHost`` protocol of ``orchestrator/hosting/host.py`` over Eclipse Zenoh:

- :class:`ProcessHost` (``--agents processes``): spawns one agent process per vehicle
  (``python -m orchestrator.hosting.agent_process``) on loopback. Every session is a Zenoh *peer* with
  multicast and gossip scouting off; the orchestrator listens on ``tcp/127.0.0.1:<free port>`` and
  the agents connect to it.
- :class:`ExternalHost` (``--agents external``): the orchestrator's session is a Zenoh *router*
  listening on a configurable endpoint; agents started by hand (``auv-cosim agent --vehicle NAME
  --connect tcp/HOST:PORT``), possibly on other hosts, connect to it as *clients*.

Key expressions, all under a key prefix (default ``auv-cosim``)::

    <prefix>/orchestrator/alive        liveliness token of the orchestrator
    <prefix>/agent/<name>/alive        liveliness token of one agent
    <prefix>/config/<name>             queryable (orchestrator): the agent's config as JSON
    <prefix>/agent/<name>/request      orchestrator -> agent: STEP / STOP / KILL frames
    <prefix>/agent/<name>/reply        agent -> orchestrator: REPLY / READY / ERROR / BYE frames
                                       (the orchestrator has one subscriber on <prefix>/agent/*/reply)

Wire format (one Zenoh sample per frame, the first byte is the frame kind). Floats are packed as
little-endian IEEE doubles so they cross bit for bit; the only JSON on the step path is the events
list, present only on steps where the schedule hands the agent an event.

Startup barrier: ``start`` returns when every agent has sent READY, its liveliness token is
present and the orchestrator's request publisher to it reports a matching subscriber (design §7:
anything published before that is lost). No sleeps: every wait is on a queue fed by callbacks.

Failure detection: a killed agent's liveliness token disappears within milliseconds; a frozen one's
after the lease (``transport/link/tx/lease`` = 1 s here); either wakes ``exchange`` at once and it
raises ``AgentFailure(vehicle, k, reason)``. A reply missing after ``step_timeout_s`` raises too.

Threads (measured in docs/multi-host.md, "Where the time goes"): unless the user has set
``ZENOH_RUNTIME``, the orchestrator runs Zenoh's runtimes on 2 worker threads and each agent process
on 1 (:data:`ORCHESTRATOR_RUNTIME`, :data:`AGENT_RUNTIME`), and an agent runs its step right in that
worker (``step_in_receiver``, the default): one thread wake-up per step in an agent process. The
price: the agent's link is not served during a step, so a step longer than the lease counts as a
lost agent; ``step_in_receiver=False`` hands each step to a Python thread instead.
"""

from __future__ import annotations

import json
import logging
import os
import queue
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from agents.messages import (
    MESSAGE_VERSION,
    AgentEvent,
    Command,
    Measurement,
    ReferenceMessage,
    StepReply,
    StepRequest,
)
from orchestrator.hosting.host import AgentFailure

log = logging.getLogger(__name__)

DEFAULT_KEY_PREFIX = "auv-cosim"
DEFAULT_EXTERNAL_ENDPOINT = "tcp/0.0.0.0:7447"
DEFAULT_FACTORY = "agents.agent:make_agent"
LEASE_MS = 1000
"""transport/link/tx/lease [ms]: a frozen peer is declared gone after about this long."""

WIRE_VERSION = 1

# Frame kinds (first byte of every sample on the request / reply keys).
STEP, STOP, KILL = 0x01, 0x02, 0x03
REPLY, READY, ERROR, BYE = 0x11, 0x12, 0x13, 0x14

_REQ_HEAD = struct.Struct("<BBqd10dHI")  # kind, version, k, t [s], measurement, n_inbox, events bytes
_REP_HEAD = struct.Struct("<BBq3dHH")  # kind, version, k, command, n_diagnostics, n_outbox
_LEN = struct.Struct("<H")
_K = struct.Struct("<q")  # k, at offset 2 of STEP and REPLY frames
_MSG_HEAD = struct.Struct(ReferenceMessage.HEAD_FORMAT)  # the numeric head of a ReferenceMessage's wire form


# ---------------------------------------------------------------------------------------------
# Key expressions


@dataclass(frozen=True)
class Keys:
    """The key expressions of one run, under ``prefix``."""

    prefix: str = DEFAULT_KEY_PREFIX

    @property
    def orchestrator_alive(self) -> str:
        return f"{self.prefix}/orchestrator/alive"

    @property
    def agents_alive(self) -> str:
        return f"{self.prefix}/agent/*/alive"

    @property
    def replies(self) -> str:
        return f"{self.prefix}/agent/*/reply"

    @property
    def configs(self) -> str:
        return f"{self.prefix}/config/*"

    def agent_alive(self, name: str) -> str:
        return f"{self.prefix}/agent/{name}/alive"

    def config(self, name: str) -> str:
        return f"{self.prefix}/config/{name}"

    def request(self, name: str) -> str:
        return f"{self.prefix}/agent/{name}/request"

    def reply(self, name: str) -> str:
        return f"{self.prefix}/agent/{name}/reply"

    def name_from(self, key: str) -> str:
        """The vehicle name in ``<prefix>/agent/<name>/...`` or ``<prefix>/config/<name>``."""
        rest = key[len(self.prefix) + 1 :]
        return rest.split("/")[1]


def check_vehicle_name(name: str) -> str:
    """A vehicle name must be one Zenoh key chunk: no '/', '*', '$', '?', '#', not empty."""
    if not name or any(c in name for c in "/*$?#") or name != name.strip():
        raise ValueError(
            f"vehicle name {name!r} cannot be used in a Zenoh key expression "
            "(valid: a non-empty name without '/', '*', '$', '?', '#' or surrounding spaces)"
        )
    return name


# ---------------------------------------------------------------------------------------------
# Session configs


def session_config(
    *,
    mode: str,
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    lease_ms: int = LEASE_MS,
    connect_timeout_ms: int | None = None,
) -> Any:
    """A ``zenoh.Config`` with explicit endpoints and no scouting (design §7).

    mode: "peer" | "client" | "router". ``listen``/``connect``: Zenoh endpoints such as
    ``tcp/127.0.0.1:7447``. ``lease_ms`` [ms]: how long a silent link lives (``transport/link/tx/lease``).
    """
    import zenoh

    if mode not in ("peer", "client", "router"):
        raise ValueError(f"Zenoh mode {mode!r} is not valid (valid: peer, client, router)")
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    conf.insert_json5("transport/link/tx/lease", str(int(lease_ms)))
    if connect_timeout_ms is not None:
        conf.insert_json5("connect/timeout_ms", str(int(connect_timeout_ms)))
    return conf


ZENOH_RUNTIME_ENV = "ZENOH_RUNTIME"
_ONE_RUNTIME = "rx: (handover: app), tx: (handover: app), acc: (handover: app), net: (handover: app)"
ORCHESTRATOR_RUNTIME = f"(app: (worker_threads: 2), {_ONE_RUNTIME})"
"""Zenoh's tokio runtimes (``ZENOH_RUNTIME``, RON syntax) in the orchestrator: the five (app, acc,
tx, rx, net) handed over to one runtime of two worker threads.

Zenoh's defaults give a session 6 worker threads (app, acc, tx, 2 rx, net), and on loopback one
step woke several of them in every process. One worker in the orchestrator had the fewest context
switches but long tails (it serves 4 links and the main thread's sends; p90 of the step round trip
3 ms against 1 ms), two have neither (docs/multi-host.md, "Where the time goes"). The orchestrator
runs no Python on them: its callbacks are zenoh-python's ``indirect`` ones, in Python threads."""
AGENT_RUNTIME = f"(app: (worker_threads: 1), {_ONE_RUNTIME})"
"""The same for an agent process, on one worker thread: it serves one link, and with the step run
right on it (``step_in_receiver``) an agent process wakes once per step (4 times with the defaults)."""


def use_zenoh_runtime(value: str) -> str:
    """Set ``ZENOH_RUNTIME`` for this process unless the user has set it; returns the value in force.

    Zenoh reads the variable once, when the process's first session starts its runtimes; a later
    call changes nothing for this process.
    """
    current = os.environ.setdefault(ZENOH_RUNTIME_ENV, value)
    if current != value:
        log.debug("%s=%s set by the user is kept", ZENOH_RUNTIME_ENV, current)
    return current


def agent_environ(environ: dict[str, str]) -> dict[str, str]:
    """``environ`` with the ``ZENOH_RUNTIME`` of an agent process: AGENT_RUNTIME, unless the user has
    chosen a value of their own (then the agents get it too)."""
    env = dict(environ)
    if env.get(ZENOH_RUNTIME_ENV) in (None, ORCHESTRATOR_RUNTIME):
        env[ZENOH_RUNTIME_ENV] = AGENT_RUNTIME
    return env


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A TCP port that is free on ``host`` right now (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


# ---------------------------------------------------------------------------------------------
# Wire codec


def _check_version(version: int, what: str) -> None:
    if version != WIRE_VERSION:
        raise ValueError(f"{what} wire version {version} is not supported (expected {WIRE_VERSION})")


def _message_from(data: bytes, pos: int, n: int) -> ReferenceMessage:
    """``ReferenceMessage.from_wire(data[pos:pos + n])`` without the copy and the format parse."""
    version, step, t, px, py, pz, vx, vy, vz, heading = _MSG_HEAD.unpack_from(data, pos)
    if version != MESSAGE_VERSION:
        return ReferenceMessage.from_wire(bytes(data[pos : pos + n]))  # raises, naming the version
    role, source = str(data[pos + _MSG_HEAD.size : pos + n], "utf-8").split("\x00", 1)
    return ReferenceMessage(source, step, t, (px, py, pz), (vx, vy, vz), heading, role, version)


def _message_wire(msg: ReferenceMessage, cache: dict[int, bytes] | None) -> bytes:
    if cache is None:
        return msg.to_wire()
    wire = cache.get(id(msg))
    if wire is None:
        wire = cache[id(msg)] = msg.to_wire()
    return wire


def encode_step_request(req: StepRequest, wire_cache: dict[int, bytes] | None = None) -> bytes:
    """One STEP frame: k, t, the 10 measurement doubles, the inbox messages, the events (JSON).

    wire_cache: {id(message): its wire bytes}, shared by the requests of one step (a message
    delivered to several agents is serialised once); the caller keeps the messages alive meanwhile.
    """
    events = b""
    if req.events:
        events = json.dumps(
            [{"kind": e.kind, "data": e.data} for e in req.events], separators=(",", ":")
        ).encode()
    parts = [
        _REQ_HEAD.pack(
            STEP, WIRE_VERSION, req.k, req.t, *req.measurement.as_tuple(), len(req.inbox), len(events)
        )
    ]
    for msg in req.inbox:
        wire = _message_wire(msg, wire_cache)
        parts.append(_LEN.pack(len(wire)))
        parts.append(wire)
    parts.append(events)
    return b"".join(parts)


def decode_step_request(data: bytes) -> StepRequest:
    """The inverse of :func:`encode_step_request` (bit for bit)."""
    head = _REQ_HEAD.unpack_from(data, 0)
    kind, version, k, t = head[:4]
    if kind != STEP:
        raise ValueError(f"frame kind {kind:#x} is not a STEP request ({STEP:#x})")
    _check_version(version, "StepRequest")
    measurement = Measurement(*head[4:14])
    n_inbox, n_events = head[14], head[15]
    pos = _REQ_HEAD.size
    inbox = []
    for _ in range(n_inbox):
        (n,) = _LEN.unpack_from(data, pos)
        pos += 2
        inbox.append(_message_from(data, pos, n))
        pos += n
    events: tuple[AgentEvent, ...] = ()
    if n_events:
        events = tuple(
            AgentEvent(kind=e["kind"], data=e["data"]) for e in json.loads(bytes(data[pos : pos + n_events]))
        )
        pos += n_events
    if pos != len(data):
        raise ValueError(f"StepRequest frame has {len(data) - pos} trailing bytes (corrupt frame)")
    return StepRequest(k=k, t=t, measurement=measurement, inbox=tuple(inbox), events=events)


def encode_step_reply(rep: StepReply) -> bytes:
    """One REPLY frame: k, the command, the diagnostics (doubles), the outbox messages."""
    parts = [
        _REP_HEAD.pack(
            REPLY, WIRE_VERSION, rep.k, *rep.command.as_tuple(), len(rep.diagnostics), len(rep.outbox)
        )
    ]
    if rep.diagnostics:
        parts.append(struct.pack(f"<{len(rep.diagnostics)}d", *rep.diagnostics))
    for msg in rep.outbox:
        wire = msg.to_wire()
        parts.append(_LEN.pack(len(wire)))
        parts.append(wire)
    return b"".join(parts)


def decode_step_reply(data: bytes) -> StepReply:
    """The inverse of :func:`encode_step_reply` (bit for bit)."""
    kind, version, k, tau_u, tau_q, tau_r, n_diag, n_out = _REP_HEAD.unpack_from(data, 0)
    if kind != REPLY:
        raise ValueError(f"frame kind {kind:#x} is not a STEP reply ({REPLY:#x})")
    _check_version(version, "StepReply")
    pos = _REP_HEAD.size
    diagnostics: tuple[float, ...] = ()
    if n_diag:
        diagnostics = struct.unpack_from(f"<{n_diag}d", data, pos)
        pos += 8 * n_diag
    outbox = []
    for _ in range(n_out):
        (n,) = _LEN.unpack_from(data, pos)
        pos += 2
        outbox.append(_message_from(data, pos, n))
        pos += n
    if pos != len(data):
        raise ValueError(f"StepReply frame has {len(data) - pos} trailing bytes (corrupt frame)")
    return StepReply(
        k=k, command=Command(tau_u, tau_q, tau_r), outbox=tuple(outbox), diagnostics=tuple(diagnostics)
    )


def encode_control(kind: int, payload: dict | str | None = None) -> bytes:
    """A non-step frame: STOP / KILL (no payload), READY (JSON object), ERROR (text)."""
    if payload is None:
        return bytes((kind,))
    if isinstance(payload, str):
        return bytes((kind,)) + payload.encode()
    return bytes((kind,)) + json.dumps(payload).encode()


def decode_control(data: bytes) -> tuple[int, Any]:
    """(kind, payload) of a non-step frame; payload is a dict (READY), str (ERROR) or None."""
    kind = data[0]
    body = bytes(data[1:])
    if kind == READY:
        return kind, json.loads(body)
    if kind == ERROR:
        return kind, body.decode(errors="replace")
    return kind, None


# ---------------------------------------------------------------------------------------------
# The hosts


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
            if name not in self._expect or _K.unpack_from(data, 2)[0] != self._k:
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
        import zenoh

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
                        _K.unpack_from(payload, 2)[0],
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
                for entity in reversed(self._entities):
                    try:
                        entity.undeclare()
                    except Exception as exc:
                        log.debug("undeclare failed: %s", exc)
                for pub in self._pubs.values():
                    try:
                        pub.undeclare()
                    except Exception as exc:
                        log.debug("undeclare failed: %s", exc)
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
