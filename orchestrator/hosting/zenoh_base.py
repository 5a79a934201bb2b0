"""The Zenoh agent hosts' common part: the orchestrator's side of a run whose agents are processes.

Two hosts (orchestrator/hosting/zenoh_hosts.py) build on :class:`ZenohHost` to implement the
``AgentHost`` protocol of ``orchestrator/hosting/host.py`` over Eclipse Zenoh
(keys and frames: ``orchestrator/hosting/wire.py``; session configs: ``orchestrator/hosting/session.py``):

- :class:`ProcessHost` (``--agents processes``): spawns the agent processes
  (``python -m orchestrator.hosting.agent_process``) on loopback, one per vehicle or one per group of
  vehicles (``groups``). Every session is a Zenoh *peer* with multicast and gossip scouting off; the
  orchestrator listens on a Unix socket in a private directory (``unixsock-stream/...``; a free
  loopback TCP port where there are no Unix sockets) and the agents connect to it.
- :class:`ExternalHost` (``--agents external``): the orchestrator's session is a Zenoh *router*
  listening on a configurable endpoint; agent processes started by hand (``auv-cosim agent
  --vehicle NAME [--vehicle NAME2 ...] --connect tls/HOST:PORT --credentials DIR``), possibly on other
  hosts, connect to it as *clients*. The placement is learned from their READY frames.

An agent process hosts a group of one or more vehicles (``orchestrator/hosting/placement.py``): one
request frame and one reply frame per group and step, one liveliness token per hosted vehicle.

Startup barrier: ``start`` returns when every vehicle is in a group that has sent READY, its
liveliness token is present and the orchestrator's request publisher to its group reports a
matching subscriber (Zenoh drops a sample put before the publisher has a matching subscriber). No
sleeps: every wait is on a queue fed by callbacks. The matching listeners are undeclared once the
barrier is reached: with one left on a publisher whose link is lost, closing the session blocked
until Zenoh's own close timeout (10 s).

Failure detection: a killed agent process's liveliness tokens disappear within milliseconds; a
frozen one's, or those of agents behind a pulled cable, after the lease (``transport/link/tx/lease``
= 1 s here); either wakes ``exchange`` at once and it raises ``AgentFailure(vehicle, k, reason)``
for the first vehicle of the process (the others are failed too and raise when asked again). A
reply missing after ``step_timeout_s`` raises too. After a failure the orchestrator waits for the
goodbyes of the other agents for at most one lease, and closing its session is bounded too.

Who is heard (docs/security.md): the sessions authenticate (``orchestrator/hosting/credentials.py``);
every frame carries its sender's Zenoh source id, and from a group's READY on, its reply key is heard
only from the session that sent that READY (``_zids``); other frames are dropped and counted, frames
that do not decode too (from the group's own session they fail its vehicles), and two different
replies of a group for one step are an integrity failure (``collector.py``). ``integrity()`` gives
the counts for summary.json.

An agent runs its step right in its Zenoh worker thread (``step_in_receiver``, the default): one
thread wake-up per step in an agent process. The price: the agent's link is not served during a
step, so a step longer than the lease counts as a lost agent; ``step_in_receiver=False`` hands each
step to a Python thread instead.
"""

from __future__ import annotations

import json
import logging
import queue
import time
from math import isfinite
from typing import Any

from agents.messages import StepReply, StepRequest
from orchestrator.hosting.agent_factories import DEFAULT_FACTORY, check_factory_spec
from orchestrator.hosting.busywait import MAX_BUDGET_US, spin
from orchestrator.hosting.collector import OTHER, ReplyCollector
from orchestrator.hosting.credentials import NO_AUTH, Auth
from orchestrator.hosting.host import AgentFailure, StepTimes, non_finite_command
from orchestrator.hosting.integrity import FrameLedger, sender_zid, source_info
from orchestrator.hosting.placement import AgentGroup, group_label
from orchestrator.hosting.session import (
    LEASE_MS,
    ORCHESTRATOR_RUNTIME,
    close_session,
    session_config,
    undeclare_all,
    use_zenoh_runtime,
)
from orchestrator.hosting.wire import (
    BYE,
    DEFAULT_KEY_PREFIX,
    FRAME_K,
    GROUP_ENTRY,
    GROUP_HEAD,
    GROUP_REPLY,
    GROUP_STEP,
    READY,
    START_ERROR,
    STOP,
    WIRE_VERSION,
    FrameError,
    Keys,
    check_vehicle_name,
    decode_control,
    decode_reply_group,
    encode_control,
    encode_step_request,
    frame_problem,
)

log = logging.getLogger(__name__)

_GROUP_HEAD_PACK, _GROUP_ENTRY_PACK = GROUP_HEAD.pack, GROUP_ENTRY.pack  # the step path's
DEFAULT_EXTERNAL_PORT = 7447
DEFAULT_EXTERNAL_ENDPOINT = f"tcp/127.0.0.1:{DEFAULT_EXTERNAL_PORT}"
"""Loopback unless an address is given: an agent on another host needs ``endpoint=tls/ADDRESS:PORT``."""
TOKEN_GONE, LINK_DOWN = "liveliness token gone", "its Zenoh link went down"


REPLY_KIND = bytes((GROUP_REPLY,))  # the first byte of a GROUP_REPLY frame
READY_KIND = bytes((READY,))
MAX_QUEUED_FRAMES = 10_000
"""Frames of the agents' sessions (other than the awaited replies) queued for the orchestrator's
loop at most; beyond, a frame is dropped and counted (``stale_replies_dropped``)."""


class ZenohHost:
    """What ProcessHost and ExternalHost share: the orchestrator's session, barrier and exchange."""

    _mode = "peer"
    STEP_LINK = "zenoh"  # how the step frames travel (summary.json integrity.step_link)
    # agents started by hand (ExternalHost): before the run starts, a vehicle claimed a second time
    # is refused and the first process keeps it, and a process that leaves is waited for again
    # (spawned agents: either ends the run's start, named)
    REFUSE_LATECOMERS = False

    def __init__(
        self,
        *,
        key_prefix: str = DEFAULT_KEY_PREFIX,
        step_timeout_s: float = 5.0,
        startup_timeout_s: float = 60.0,
        factory: str = DEFAULT_FACTORY,
        lease_ms: int = LEASE_MS,
        step_in_receiver: bool = True,
        busy_wait_s: float | None = None,
    ) -> None:
        """step_in_receiver: the agents run their steps right in Zenoh's receiving thread (one thread
        wake-up per step less); an agent step longer than the lease (``lease_ms``) then stops that
        agent's link, and it is reported lost. False: each step is handed to a Python thread first,
        and a step may take up to ``step_timeout_s``. busy_wait_s: how long the wait for a step's
        replies spins before it blocks (orchestrator/hosting/busywait.py); None: ProcessHost decides
        from the processes and the CPUs, no spinning for agents started by hand."""
        if busy_wait_s is not None and not 0 <= busy_wait_s <= MAX_BUDGET_US / 1e6:
            raise ValueError(
                f"busy_wait_s = {busy_wait_s!r} is not valid (valid: None, or 0 to {MAX_BUDGET_US / 1e6:g} s)"
            )
        self.busy_wait_request = busy_wait_s
        self.busy_wait_s = float(busy_wait_s or 0.0)
        if step_timeout_s <= 0:
            raise ValueError(f"step_timeout_s = {step_timeout_s} is not valid (valid: > 0 s)")
        if startup_timeout_s <= 0:
            raise ValueError(f"startup_timeout_s = {startup_timeout_s} is not valid (valid: > 0 s)")
        self.keys = Keys(key_prefix)
        self.step_timeout_s = float(step_timeout_s)
        self.startup_timeout_s = float(startup_timeout_s)
        self.factory = check_factory_spec(factory)
        self.lease_ms = int(lease_ms)
        self.step_in_receiver = bool(step_in_receiver)
        self._session: Any = None
        self._zenoh: Any = None
        self._entities: list[Any] = []
        self._listeners: list[Any] = []  # matching listeners, until the barrier
        self._pubs: dict[str, Any] = {}  # gid -> the request publisher of that group
        self._groups: dict[str, AgentGroup] = {}  # gid -> the group, from its READY
        self._gid_of: dict[str, str] = {}  # vehicle -> gid
        self._index: dict[str, int] = {}  # vehicle -> its index in its group
        self._zids: dict[str, str] = {}  # gid -> the Zenoh id of that process's session
        self._plans: dict[tuple[str, ...], tuple[dict, list]] = {}  # see _plan
        self._configs: dict[str, dict] = {}
        self._diag_names: dict[str, tuple[str, ...]] = {}
        self._alive: set[str] = set()
        self._lost: set[str] = set()
        self._failed: dict[str, str] = {}
        self._killed: set[str] = set()
        self._events: queue.SimpleQueue = queue.SimpleQueue()
        self._collector = ReplyCollector(self._events)
        self._times = StepTimes()
        self._closed = False
        self._auth: Auth = NO_AUTH
        self._ledger = FrameLedger(log, "orchestrator")
        self._sources: dict[str, Any] = {}  # gid -> the SourceInfo of our request publisher to it

    # -- context manager
    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- hooks for subclasses
    def _listen_endpoints(self) -> list[str]:
        raise NotImplementedError

    def _prepare(self) -> None:
        """Check the configs against the host's own settings, before anything is opened."""

    def _launch(self) -> None:
        """Start the agents (ProcessHost) or tell the user how to (ExternalHost)."""

    def _dead_groups(self) -> list[tuple[str, str]]:
        """(gid, reason) of agent processes known to be dead by other means than liveliness."""
        return []

    def _missing_message(self, missing: list[str]) -> str:
        return f"vehicles still missing: {', '.join(missing)}"

    def _on_group_failure(self, gid: str) -> None:
        """Called when a vehicle of group ``gid`` has been declared failed."""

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
        self._prepare()
        try:
            self._open(zenoh)
            self._launch()
            self._barrier()
        except BaseException:
            self.close()
            raise

    def placement(self) -> list[AgentGroup]:
        """The agent processes of the run and the vehicles each hosts (after start)."""
        return list(self._groups.values())

    def _open(self, zenoh) -> None:
        self._zenoh = zenoh
        self._session = self._open_session(zenoh)
        s = self._session
        ev = self._events
        keys = self.keys
        collector = self._collector
        self._entities.append(s.declare_queryable(keys.configs, self._answer_config))

        def on_liveliness(sample) -> None:
            name = keys.name_from(str(sample.key_expr))
            if sample.kind == zenoh.SampleKind.PUT:
                self._alive.add(name)
                ev.put((name, "alive", None))
            else:
                self._alive.discard(name)
                self._lost.add(name)
                self._plans.clear()
                ev.put((name, "lost", None))

        zids, ledger, configs = self._zids, self._ledger, self._configs

        rivals: set[str | None] = set()  # the sessions told of as a second agent of a group

        def drop_stranger(key: str, data: bytes, zid: str | None, want: str | None) -> None:
            why = frame_problem(data)
            if why:
                ledger.malformed_frame(key, zid, why)
                return
            ledger.foreign_frame(key, zid, want)
            if want is not None and data[:1] == READY_KIND and zid not in rivals:
                rivals.add(zid)  # a second agent process for a group that has one: said once, plainly
                body = decode_control(data)[1]
                log.warning(
                    "a second agent process (pid %s on %s, session %s) announced %s, which the agent "
                    "process of session %s already serves; refused (its frames are dropped): stop it",
                    body.get("pid"),
                    body.get("host"),
                    zid,
                    keys.name_from(key),
                    want,
                )

        def on_reply(sample) -> None:
            try:
                key = str(sample.key_expr)
                gid = keys.name_from(key)
                zid = sender_zid(sample)
                want = zids.get(gid)
                if (want is not None and zid != want) or (want is None and gid not in configs):
                    # only the session that sent the group's READY; no group of no vehicle of the run
                    drop_stranger(key, sample.payload.to_bytes(), zid, want)
                    return
                data = sample.payload.to_bytes()
                if want is None or collector.offer(gid, data) is OTHER:
                    if want is not None and data[:1] == REPLY_KIND and len(data) >= GROUP_HEAD.size:
                        got = FRAME_K.unpack_from(data, 2)[0]  # another step's reply: counted here,
                        ledger.stale_reply(key, zid, f"a reply for step {got}, not the one awaited")
                        return  # not queued, so a replay cannot grow the queue or the log
                    if ev.qsize() >= MAX_QUEUED_FRAMES:  # a flood of other frames: dropped, counted
                        ledger.stale_reply(key, zid, f"more than {MAX_QUEUED_FRAMES} frames waiting")
                        return
                    ev.put((gid, "msg", (data, zid)))
            except Exception as exc:  # never a traceback out of Zenoh's callback
                log.error("a reply frame could not be handled: %s: %s", type(exc).__name__, exc)

        # One subscriber for every group's replies: zenoh-python runs each subscriber's Python
        # callback in a thread of its own, so one thread wakes per step instead of one per group.
        self._entities.append(s.declare_subscriber(keys.replies, on_reply))
        self._entities.append(
            s.liveliness().declare_subscriber(keys.agents_alive, on_liveliness, history=True)
        )

        # A link that goes down is a lost agent process even when its liveliness tokens are not
        # reported gone: over a pulled cable, with several links expiring at once, Zenoh reported
        # every link's removal but sometimes not the tokens of one of them (run after run).
        def on_link(event) -> None:
            if event.kind == zenoh.SampleKind.DELETE:
                ev.put((str(event.link.zid), "link_down", None))

        self._entities.append(s.info.declare_link_events_listener(on_link))
        # last: the token tells agents that everything they need is declared
        self._entities.append(s.liveliness().declare_token(keys.orchestrator_alive))

    def _open_session(self, zenoh):
        use_zenoh_runtime(ORCHESTRATOR_RUNTIME)
        endpoints = self._listen_endpoints()
        conf = session_config(mode=self._mode, listen=endpoints, lease_ms=self.lease_ms, auth=self._auth)
        try:
            return zenoh.open(conf)
        except zenoh.ZError as exc:
            raise OSError(
                f"cannot open a Zenoh {self._mode} listening on {', '.join(endpoints)}: {exc} "
                "(is the port in use by another run? choose another endpoint; a tls/ endpoint needs "
                "readable certificates: --credentials DIR)"
            ) from exc

    def _answer_config(self, query) -> None:
        name = self.keys.name_from(str(query.key_expr))
        cfg = self._configs.get(name)
        if cfg is None:
            log.warning("an agent process asked for the config of %r, which is not in this run", name)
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

    # -- startup
    def _ready(self, name: str) -> bool:
        gid = self._gid_of.get(name)
        return gid is not None and name in self._alive and self._pubs[gid].matching_status.matching

    def _barrier(self) -> None:
        deadline = time.monotonic() + self.startup_timeout_s
        next_note = time.monotonic() + 10.0
        while True:
            missing = [n for n in self._configs if not self._ready(n)]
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
                dead = self._dead_groups()
                if dead:
                    gid, reason = dead[0]
                    raise AgentFailure(gid, -1, reason + " during startup") from None
                continue
            if what == "msg":
                self._on_startup_frame(name, *payload)
            elif what == "lost" and name in self._gid_of and not self._token_present(name):
                group = self._groups[self._gid_of[name]]
                if not self.REFUSE_LATECOMERS:
                    raise AgentFailure(name, -1, f"{group.lost(TOKEN_GONE)} during startup")
                log.warning("%s before the run started; waiting for it again", group.lost(TOKEN_GONE))
                self._forget(self._gid_of[name])
            elif what == "link_down":
                for gid in self._link_down(name):
                    if not self.REFUSE_LATECOMERS:
                        raise AgentFailure(gid, -1, f"{self._groups[gid].lost(LINK_DOWN)} during startup")
                    log.warning(
                        "%s before the run started; waiting for it again", self._groups[gid].lost(LINK_DOWN)
                    )
                    self._forget(gid)
        undeclare_all(self._listeners, log)  # see the module docstring
        self._listeners.clear()
        log.info(
            "startup barrier reached: %d agents ready in %d processes", len(self._configs), len(self._groups)
        )

    def _token_present(self, name: str) -> bool:
        """Whether vehicle ``name``'s liveliness token is there, asked of Zenoh (a liveliness query).

        During startup, now and then (about one run in 25 with agents started by hand, the same
        before agent groups), a router reported a client's token gone a millisecond after it came,
        the client alive and connected. Such a report is checked before the vehicle is failed."""
        try:
            replies = self._session.liveliness().get(self.keys.agent_alive(name), timeout=1.0)
            present = any(reply.ok is not None for reply in replies)
        except Exception as exc:  # the session may be closing
            log.debug("liveliness query for %s failed: %s", name, exc)
            return False
        if present:
            log.warning("agent %s: its liveliness token was reported gone, but it is there; going on", name)
            self._lost.discard(name)
            self._alive.add(name)
        return present

    def _control(self, gid: str, data: bytes, zid: str | None) -> tuple[int | None, Any]:
        """(kind, payload) of a non-step frame from ``gid``'s reply key, or (None, None) for one that
        does not decode (dropped, counted, logged); a frame without a sender is foreign."""
        key = self.keys.reply(gid)
        if zid is None:
            self._ledger.foreign_frame(key, zid)
            return None, None
        try:
            return decode_control(data)
        except FrameError as exc:
            self._ledger.malformed_frame(key, zid, str(exc))
            return None, None

    def _on_startup_frame(self, gid: str, data: bytes, zid: str | None) -> None:
        if zid is not None and gid in self._zids and zid != self._zids[gid]:
            self._ledger.foreign_frame(self.keys.reply(gid), zid, self._zids[gid])
            return
        kind, body = self._control(gid, data, zid)
        if kind == READY:
            self._register(gid, body, zid)
        elif kind == START_ERROR:
            group = AgentGroup(tuple(body.get("group") or (gid,)), body.get("pid"), str(body.get("host")))
            raise AgentFailure(
                str(body.get("vehicle", gid)),
                -1,
                f"agent could not start: {body.get('error')} ({group.where()})",
            )

    def _register(self, gid: str, body: dict, zid: str) -> None:
        """A group's READY (from session ``zid``): check that its vehicles are this run's and claimed
        by no other process, then declare the request publisher to it; from here on only ``zid`` is
        heard on that group's reply key."""
        vehicles = body.get("group")
        if not isinstance(vehicles, list) or not all(isinstance(v, str) for v in vehicles):
            vehicles = []
        pid = body.get("pid") if isinstance(body.get("pid"), int) else None
        group = AgentGroup(tuple(vehicles), pid, str(body.get("host")))
        if not group.vehicles or group.gid != gid or not isinstance(body.get("vehicles", {}), dict):
            self._ledger.malformed_frame(self.keys.reply(gid), zid, f"a READY that names no group {gid!r}")
            return
        for n in group.vehicles:
            if n not in self._configs:
                raise AgentFailure(
                    n,
                    -1,
                    f"vehicle {n!r} is not in this run (valid: {', '.join(self._configs)}); {group.where()}",
                )
            other = self._groups.get(self._gid_of.get(n, ""))
            if other is not None and other != group:
                why = (
                    f"vehicle {n!r} is claimed by two agent processes: pid {other.pid} on {other.host} "
                    f"({group_label(other.vehicles)}) and pid {group.pid} on {group.host} "
                    f"({group_label(group.vehicles)})"
                )
                if self.REFUSE_LATECOMERS:  # agents started by hand: the first keeps it, the run goes on
                    log.warning("%s; the second is refused (its frames are dropped): stop it", why)
                    return
                raise AgentFailure(n, -1, why + "; stop one")
        if gid in self._groups:
            return  # the same READY again
        self._groups[gid] = group
        self._zids[gid] = zid
        for i, n in enumerate(group.vehicles):
            self._lost.discard(n)  # a token gone before this READY was another process's
            self._gid_of[n] = gid
            self._index[n] = i
            entry = body.get("vehicles", {}).get(n, {})
            names = entry.get("diagnostic_names", ()) if isinstance(entry, dict) else ()
            self._diag_names[n] = tuple(str(x) for x in names) if isinstance(names, list) else ()
        zenoh, ev = self._zenoh, self._events
        pub = self._session.declare_publisher(
            self.keys.request(gid),
            congestion_control=zenoh.CongestionControl.BLOCK,  # bounded: see agent_process.py
            reliability=zenoh.Reliability.RELIABLE,
            express=True,
        )
        self._pubs[gid] = pub
        self._sources[gid] = source_info(zenoh, pub)
        self._listeners.append(pub.declare_matching_listener(lambda status: ev.put((gid, "match", None))))
        log.debug("agent process %s ready (%s)", group_label(group.vehicles), group.where())

    def _forget(self, gid: str) -> None:
        """Undo ``_register`` of a group whose process left before the run started (agents started
        by hand): its vehicles are missing again, and a new READY for them is heard."""
        group = self._groups.pop(gid)
        self._zids.pop(gid, None)
        self._sources.pop(gid, None)
        pub = self._pubs.pop(gid, None)
        if pub is not None:
            undeclare_all([pub], log)
        for n in group.vehicles:
            self._gid_of.pop(n, None)
            self._index.pop(n, None)
            self._diag_names.pop(n, None)
            self._alive.discard(n)
            self._lost.discard(n)  # a new process's token is its own

    def diagnostic_names(self) -> dict[str, tuple[str, ...]]:
        return {n: self._diag_names[n] for n in self._configs if n in self._diag_names}

    def step_times(self) -> dict[str, float]:
        return self._times.take()

    # -- steps
    def exchange(self, requests: dict[str, StepRequest]) -> dict[str, StepReply]:
        """Send each group its requests in one frame; return every StepReply (same order as ``requests``)."""
        if self._session is None or self._closed:
            raise RuntimeError("exchange() called on a host that is not started or already closed")
        key = tuple(requests)
        plan = self._plans.get(key)
        if plan is None:
            plan, failures = self._plan(requests)
            if not failures:
                self._plans[key] = plan
        else:
            failures = {}
        by_gid, sends = plan
        k = next(iter(requests.values())).k if requests else -1
        collector = self._collector
        collector.arm(k, by_gid)
        wires: dict[int, bytes] = {}  # the requests hold the messages until the loop is done
        sent = time.perf_counter()
        for pub, members, source in sends:
            parts = [_GROUP_HEAD_PACK(GROUP_STEP, WIRE_VERSION, k, len(members))]  # encode_group, inlined
            for name, i in members:
                sub = encode_step_request(requests[name], wires)
                parts.append(_GROUP_ENTRY_PACK(i, len(sub)))
                parts.append(sub)
            pub.put(b"".join(parts), source_info=source)
        self._await_replies(k, by_gid, failures)
        replies: dict[str, StepReply] = {}
        groups = self._groups
        arrivals, add_time = collector.arrivals, self._times.add
        for gid, data in collector.take().items():
            vehicles = groups[gid].vehicles
            add_time(group_label(vehicles), arrivals[gid] - sent)
            self._decode_reply(gid, data, replies, failures)
        if collector.conflicts:
            self._conflicts(failures)
        if failures or len(replies) != len(requests):
            self._check_entries(by_gid, replies, failures)
            self._raise(k, requests, failures, replies)
        return {name: replies[name] for name in requests}

    def _decode_reply(self, gid: str, data: bytes, replies: dict, failures: dict[str, str]) -> None:
        """The entries of group ``gid``'s reply frame into ``replies`` (or ``failures``: an ERROR
        entry, a non-finite command; every vehicle of the group for a frame that does not decode)."""
        vehicles = self._groups[gid].vehicles
        try:
            for i, reply in decode_reply_group(data, len(vehicles))[1]:
                name = vehicles[i]
                if reply.__class__ is not StepReply:
                    if isinstance(reply, FrameError):
                        raise reply  # an entry that does not decode: the frame is malformed
                    failures[name] = f"agent raised: {reply[1]}"  # its ERROR entry's (kind, text)
                    continue
                command = reply.command
                if not isfinite(command[0] + command[1] + command[2]) and not all(map(isfinite, command)):
                    failures[name] = non_finite_command(command, reply.k)
                else:
                    replies[name] = reply
        except FrameError as exc:
            self._ledger.malformed_frame(self.keys.reply(gid), self._zids.get(gid), str(exc))
            for name in vehicles:
                replies.pop(name, None)
                failures.setdefault(name, f"malformed reply frame from its agent process: {exc}")

    def _conflicts(self, failures: dict[str, str]) -> None:
        """Two different reply frames of the same group and step: an integrity failure of that group."""
        for gid, k in self._collector.conflicts:
            self._ledger.conflicting_reply(self.keys.reply(gid), self._zids.get(gid), f"step {k}")
            for name in self._groups[gid].vehicles:
                failures[name] = (
                    f"integrity failure: two different replies of its agent process for step {k} "
                    f"(session {self._zids.get(gid)}): the run cannot tell which one is genuine"
                )
        self._collector.conflicts.clear()

    def integrity(self) -> dict | None:
        """summary.json ``integrity``: whether the sessions were authenticated (and how), the link
        the step frames took (``zenoh`` or ``pipe``), the frames dropped as foreign or malformed,
        and the conflicting replies seen; None for a host never started (the run stopped before its
        agents, e.g. on a plant that did not open: there were no sessions to speak of)."""
        if not self._configs:
            return None
        return {
            "authenticated": self._auth.authenticated,
            "authentication": self._auth.kind or "none",
            "step_link": self.STEP_LINK,
            **self._ledger.counts(),
        }

    def _plan(self, requests: dict[str, StepRequest]) -> tuple[tuple[dict, list], dict[str, str]]:
        """Where the requests of a step go: ({gid: its requested vehicles}, [(publisher, ((vehicle,
        index in the group), ...)) per group, in the group's vehicle order]), and the vehicles that
        are known to have failed already (not sent). Kept per set of requested vehicles until a
        vehicle fails, is killed or lost (``_plans`` is cleared then)."""
        gid_of, failed, index = self._gid_of, self._failed, self._index
        failures: dict[str, str] = {}
        by_gid: dict[str, list[str]] = {}
        for name in requests:
            gid = gid_of.get(name)
            if gid is None:
                raise KeyError(f"vehicle {name!r} is not hosted here (valid: {', '.join(self._configs)})")
            if name in failed:
                failures[name] = f"agent already failed: {failed[name]}"
            elif name in self._killed:
                failures[name] = "killed (kill_agent event)"
            elif name in self._lost:
                failures[name] = self._groups[gid].lost(TOKEN_GONE)
            else:
                by_gid.setdefault(gid, []).append(name)
        sends = []
        for gid, names in by_gid.items():
            names.sort(key=index.__getitem__)  # the group's vehicle order
            sends.append((self._pubs[gid], tuple((n, index[n]) for n in names), self._sources[gid]))
        return (by_gid, sends), failures

    def _await_replies(self, k: int, by_gid: dict[str, list[str]], failures: dict[str, str]) -> None:
        """Wait until every group has replied to step k, or is known to have failed (``failures``)."""
        collector, events = self._collector, self._events
        if self.busy_wait_s and events.empty():  # news queued (a late frame, a loss): taken below
            if spin(self._replied_or_news, self.busy_wait_s) and events.empty():
                return  # every reply in, nothing else to look at
        deadline = time.monotonic() + self.step_timeout_s
        get = events.get
        while collector.block():
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                for gid in collector.missing():
                    for n in by_gid[gid]:
                        failures[n] = f"no reply within {self.step_timeout_s:g} s (step timeout)"
                return
            try:
                name, what, payload = get(timeout=min(remaining, 0.5))
            except queue.Empty:
                for gid, reason in self._dead_groups():
                    if collector.drop(gid):
                        failures.update(dict.fromkeys(by_gid[gid], reason))
                continue
            for gid, reason in self._losses(k, by_gid, name, what, payload):
                if collector.drop(gid):
                    failures.update(dict.fromkeys(by_gid[gid], reason))

    def _replied_or_news(self) -> bool:
        """What ends a spinning wait: every reply in, or an event queued."""
        return self._collector.done() or not self._events.empty()

    def _losses(self, k: int, by_gid: dict[str, list[str]], name: str, what: str, payload) -> list:
        """[(group, why its vehicles fail)] that one event of the queue during step k means for the
        groups owed a reply (``by_gid``): a vehicle's liveliness token gone, its process's link
        down, or a frame on its reply key that fails it (``_late_frame``)."""
        if what == "lost":
            gid = self._gid_of.get(name)
            if gid in by_gid and name in by_gid[gid]:
                return [(gid, self._groups[gid].lost(TOKEN_GONE))]
        elif what == "link_down":
            gids = self._link_down(name)  # (marks them lost, whether owed a reply or not)
            return [(gid, self._groups[gid].lost(LINK_DOWN)) for gid in gids if gid in by_gid]
        elif what == "msg":
            reason = self._late_frame(name, k, *payload)
            if reason and name in by_gid:
                return [(name, reason)]
        return []

    def _link_down(self, zid: str) -> list[str]:
        """The groups whose session had the link that went down (``zid``): their vehicles are lost."""
        gids = [gid for gid, z in self._zids.items() if z == zid]
        self._plans.clear()
        for gid in gids:
            vehicles = self._groups[gid].vehicles
            self._lost.update(vehicles)
            self._alive.difference_update(vehicles)
            log.debug("the Zenoh link of agent process %s went down", group_label(vehicles))
        return gids

    def _late_frame(self, gid: str, k: int, data: bytes, zid: str | None) -> str:
        """A frame on ``gid``'s reply key during step k that the collector did not take: a reply of
        another step (logged), a READY of another process (logged), or one that does not decode
        (counted; from the group's own session, the reason its vehicles fail, returned)."""
        if data[:1] == REPLY_KIND and len(data) >= GROUP_HEAD.size:
            if self._collector.offer(gid, data) is OTHER:
                got = FRAME_K.unpack_from(data, 2)[0]
                self._ledger.stale_reply(self.keys.reply(gid), zid, f"a reply for step {got} during step {k}")
            return ""
        kind, body = self._control(gid, data, zid)
        if kind is None:
            own = zid is not None and zid == self._zids.get(gid)
            return (
                f"malformed frame from its agent process ({len(data)} bytes) during step {k}" if own else ""
            )
        if kind == READY and zid != self._zids.get(gid):
            log.warning(
                "another agent process (pid %s on %s, session %s) announced %s during the run; "
                "ignored: stop it",
                body.get("pid"),
                body.get("host"),
                zid,
                gid,
            )
        return ""

    @staticmethod
    def _check_entries(by_gid: dict[str, list[str]], replies: dict, failures: dict[str, str]) -> None:
        """A vehicle sent to that got neither a REPLY nor an ERROR entry back fails too."""
        for gid, names in by_gid.items():
            for name in names:
                if name not in replies and name not in failures:
                    failures[name] = (
                        f"no entry for it in the reply of its agent process ({gid}): corrupt frame"
                    )

    def _raise(
        self,
        k: int,
        requests: dict[str, StepRequest],
        failures: dict[str, str],
        replies: dict[str, StepReply],
    ) -> None:
        """Record the failures of step k and raise AgentFailure for the first, naming the others."""
        new = [n for n in requests if n in failures and n not in self._failed]
        for name in new:
            self._failed[name] = failures[name]
        self._plans.clear()
        for gid in dict.fromkeys(self._gid_of[n] for n in new):
            self._on_group_failure(gid)
        first = next(n for n in requests if n in failures)
        reason = failures[first]
        others = [n for n in new if n != first]
        if others:
            reason += f"; also failed at step {k}: {', '.join(others)}"
        raise AgentFailure(first, k, reason, replies, {n: failures[n] for n in others})

    def kill(self, name: str) -> None:
        raise NotImplementedError

    def _check_hosted(self, name: str) -> str:
        gid = self._gid_of.get(name)
        if gid is None:
            raise KeyError(f"vehicle {name!r} is not hosted here (valid: {', '.join(self._configs)})")
        return gid

    # -- shutdown
    def _send(self, gid: str, frame: bytes) -> None:
        pub = self._pubs.get(gid)
        if pub is not None:
            try:
                pub.put(frame, source_info=self._sources[gid])
            except Exception as exc:  # the session may already be half-closed on an error path
                log.debug("could not send to %s: %s", gid, exc)

    def _shutdown_agents(self, timeout_s: float = 5.0) -> None:
        """STOP every agent process and wait for the BYE (or the tokens going) of each one that hosts a
        vehicle neither lost nor failed: up to ``timeout_s``, or one lease once a vehicle has failed
        (a live link answers within milliseconds, a lost one's tokens go within the lease).

        Waiting matters: the liveliness token of this session could otherwise overtake the STOP
        sample (declarations travel at a higher priority), and the agent would think we crashed.
        """
        for gid in self._pubs:
            self._send(gid, encode_control(STOP))
        if self._failed or self._lost:
            timeout_s = min(timeout_s, self.lease_ms / 1000)
        alive, failed = self._alive, self._failed
        groups = self._groups
        waiting = {
            gid
            for gid, g in groups.items()
            if any(n in alive for n in g.vehicles) and not all(n in failed for n in g.vehicles)
        }
        deadline = time.monotonic() + timeout_s
        while waiting:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                log.warning(
                    "no goodbye from the agent processes of %s within %g s",
                    ", ".join(group_label(groups[g].vehicles) for g in sorted(waiting)),
                    timeout_s,
                )
                return
            try:
                name, what, payload = self._events.get(timeout=remaining)
            except queue.Empty:
                continue
            if what == "msg" and payload[0][:1] == bytes((BYE,)) and payload[1] == self._zids.get(name):
                log.debug("goodbye from the agent process of %s", group_label(groups[name].vehicles))
                waiting.discard(name)
            elif what == "link_down":
                waiting.difference_update(self._link_down(name))
            elif what == "lost" and name in self._gid_of:
                gid = self._gid_of[name]
                if not any(n in alive for n in groups[gid].vehicles):
                    waiting.discard(gid)

    def close(self) -> None:
        """Stop every agent, reap spawned processes, close the session (bounded). Idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            if self._session is not None:
                self._shutdown_agents()
            self._reap()
        finally:
            if self._session is not None:
                undeclare_all(self._listeners, log)
                undeclare_all(reversed(self._entities), log)
                undeclare_all(self._pubs.values(), log)
                # bounded: over a lost link Zenoh's close may block for its own 10 s timeout
                close_s = 0.5 if self._failed or self._lost else max(1.0, self.lease_ms / 1000)
                close_session(self._session, close_s, log)
                self._session = None

    def _reap(self) -> None:
        """Wait for spawned processes (ProcessHost)."""
