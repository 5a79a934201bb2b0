"""The Zenoh agent hosts: the orchestrator's side of a run whose agents are processes.

Two hosts implement the ``AgentHost`` protocol of ``orchestrator/hosting/host.py`` over Eclipse Zenoh
(keys and frames: ``orchestrator/hosting/wire.py``; session configs: ``orchestrator/hosting/session.py``):

- :class:`ProcessHost` (``--agents processes``): spawns the agent processes
  (``python -m orchestrator.hosting.agent_process``) on loopback, one per vehicle or one per group of
  vehicles (``groups``). Every session is a Zenoh *peer* with multicast and gossip scouting off; the
  orchestrator listens on ``tcp/127.0.0.1:<free port>`` and the agents connect to it.
- :class:`ExternalHost` (``--agents external``): the orchestrator's session is a Zenoh *router*
  listening on a configurable endpoint; agent processes started by hand (``auv-cosim agent --vehicle
  NAME [--vehicle NAME2 ...] --connect tcp/HOST:PORT``), possibly on other hosts, connect to it as
  *clients*. The placement is learned from their READY frames.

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
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from agents.messages import StepReply, StepRequest
from orchestrator.hosting.agent_factories import DEFAULT_FACTORY, check_factory_spec
from orchestrator.hosting.collector import ReplyCollector
from orchestrator.hosting.host import AgentFailure, StepTimes
from orchestrator.hosting.placement import AgentGroup, check_groups, group_label, normalize_groups
from orchestrator.hosting.session import (
    LEASE_MS,
    ORCHESTRATOR_RUNTIME,
    agent_environ,
    close_session,
    free_tcp_port,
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
    KILL,
    READY,
    REPLY,
    START_ERROR,
    STOP,
    WIRE_VERSION,
    Keys,
    check_vehicle_name,
    decode_control,
    decode_group,
    decode_step_reply,
    encode_control,
    encode_step_request,
)

log = logging.getLogger(__name__)

_GROUP_HEAD_PACK, _GROUP_ENTRY_PACK = GROUP_HEAD.pack, GROUP_ENTRY.pack  # the step path's
DEFAULT_EXTERNAL_ENDPOINT = "tcp/0.0.0.0:7447"
TOKEN_GONE, LINK_DOWN = "liveliness token gone", "its Zenoh link went down"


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

        def on_reply(sample) -> None:
            gid = keys.name_from(str(sample.key_expr))
            data = sample.payload.to_bytes()
            if not collector.offer(gid, data):
                ev.put((gid, "msg", data))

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
                self._on_startup_frame(name, payload)
            elif what == "lost" and name in self._gid_of and not self._token_present(name):
                group = self._groups[self._gid_of[name]]
                raise AgentFailure(name, -1, f"{group.lost(TOKEN_GONE)} during startup")
            elif what == "link_down":
                for gid in self._link_down(name):
                    raise AgentFailure(gid, -1, f"{self._groups[gid].lost(LINK_DOWN)} during startup")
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

    def _on_startup_frame(self, gid: str, payload: bytes) -> None:
        kind, body = decode_control(payload)
        if kind == READY:
            self._register(gid, body)
        elif kind == START_ERROR:
            group = AgentGroup(tuple(body.get("group") or (gid,)), body.get("pid"), str(body.get("host")))
            raise AgentFailure(
                str(body.get("vehicle", gid)),
                -1,
                f"agent could not start: {body.get('error')} ({group.where()})",
            )

    def _register(self, gid: str, body: dict) -> None:
        """A group's READY: check that its vehicles are this run's and claimed by no other process,
        then declare the request publisher to it."""
        group = AgentGroup(tuple(body.get("group") or ()), body.get("pid"), str(body.get("host")))
        if not group.vehicles or group.gid != gid:
            raise AgentFailure(gid, -1, f"malformed READY frame from the agent process of {gid!r}: {body}")
        for n in group.vehicles:
            if n not in self._configs:
                raise AgentFailure(
                    n,
                    -1,
                    f"vehicle {n!r} is not in this run (valid: {', '.join(self._configs)}); {group.where()}",
                )
            other = self._groups.get(self._gid_of.get(n, ""))
            if other is not None and other != group:
                raise AgentFailure(
                    n,
                    -1,
                    f"vehicle {n!r} is claimed by two agent processes: pid {other.pid} on {other.host} "
                    f"({group_label(other.vehicles)}) and pid {group.pid} on {group.host} "
                    f"({group_label(group.vehicles)}); stop one",
                )
        if gid in self._groups:
            return  # the same READY again
        self._groups[gid] = group
        self._zids[gid] = str(body.get("zid"))
        for i, n in enumerate(group.vehicles):
            self._gid_of[n] = gid
            self._index[n] = i
            self._diag_names[n] = tuple(body.get("vehicles", {}).get(n, {}).get("diagnostic_names", ()))
        zenoh, ev = self._zenoh, self._events
        pub = self._session.declare_publisher(
            self.keys.request(gid),
            congestion_control=zenoh.CongestionControl.BLOCK,
            reliability=zenoh.Reliability.RELIABLE,
            express=True,
        )
        self._pubs[gid] = pub
        self._listeners.append(pub.declare_matching_listener(lambda status: ev.put((gid, "match", None))))
        log.debug("agent process %s ready (%s)", group_label(group.vehicles), group.where())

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
        self._collector.arm(k, by_gid)
        wires: dict[int, bytes] = {}  # the requests hold the messages until the loop is done
        sent = time.perf_counter()
        for pub, members in sends:
            parts = [_GROUP_HEAD_PACK(GROUP_STEP, WIRE_VERSION, k, len(members))]  # encode_group, inlined
            for name, i in members:
                sub = encode_step_request(requests[name], wires)
                parts.append(_GROUP_ENTRY_PACK(i, len(sub)))
                parts.append(sub)
            pub.put(b"".join(parts))
        self._await_replies(k, by_gid, failures)
        replies: dict[str, StepReply] = {}
        groups = self._groups
        arrivals, add_time = self._collector.arrivals, self._times.add
        for gid, data in self._collector.take().items():
            vehicles = groups[gid].vehicles
            add_time(group_label(vehicles), arrivals[gid] - sent)
            for i, start, end in decode_group(data, GROUP_REPLY)[1]:
                if data[start] == REPLY:
                    replies[vehicles[i]] = decode_step_reply(data, start, end)
                else:
                    failures[vehicles[i]] = f"agent raised: {decode_control(data, start, end)[1]}"
        if failures or len(replies) != len(requests):
            self._check_entries(by_gid, replies, failures)
            self._raise(k, requests, failures, replies)
        return {name: replies[name] for name in requests}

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
            sends.append((self._pubs[gid], tuple((n, index[n]) for n in names)))
        return (by_gid, sends), failures

    def _await_replies(self, k: int, by_gid: dict[str, list[str]], failures: dict[str, str]) -> None:
        """Wait until every group has replied to step k, or is known to have failed (``failures``)."""
        collector = self._collector
        deadline = time.monotonic() + self.step_timeout_s
        get = self._events.get
        while not collector.done():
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
            if what == "lost":
                gid = self._gid_of.get(name)
                if gid in by_gid and name in by_gid[gid] and collector.drop(gid):
                    failures.update(dict.fromkeys(by_gid[gid], self._groups[gid].lost(TOKEN_GONE)))
            elif what == "link_down":
                for gid in self._link_down(name):
                    if gid in by_gid and collector.drop(gid):
                        failures.update(dict.fromkeys(by_gid[gid], self._groups[gid].lost(LINK_DOWN)))
            elif what == "msg" and payload[0] == GROUP_REPLY and not collector.offer(name, payload):
                log.warning(
                    "agent process %s replied for step %d during step %d; ignored",
                    name,
                    FRAME_K.unpack_from(payload, 2)[0],
                    k,
                )
            elif what == "msg" and payload[0] == READY and self._stranger(name, payload):
                body = decode_control(payload)[1]
                log.warning(
                    "another agent process (pid %s on %s) announced %s during the run; ignored: stop it",
                    body.get("pid"),
                    body.get("host"),
                    ", ".join(body.get("group") or ()),
                )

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

    def _stranger(self, gid: str, ready: bytes) -> bool:
        """Whether a READY frame comes from another process than the one registered for ``gid``."""
        body = decode_control(ready)[1]
        group = self._groups.get(gid)
        return group is None or (group.pid, group.host) != (body.get("pid"), str(body.get("host")))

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
        raise AgentFailure(first, k, reason, replies)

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
                pub.put(frame)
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
            if what == "msg" and payload[0] == BYE:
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


class ProcessHost(_ZenohHost):
    """The agent processes spawned on loopback, Zenoh peers (``--agents processes``): one per vehicle
    by default, or one per group of vehicles."""

    _mode = "peer"

    def __init__(
        self,
        *,
        groups: Sequence[Sequence[str]] | None = None,
        log_dir: str | Path | None = None,
        shutdown_timeout_s: float = 5.0,
        python: str | None = None,
        **kwargs: Any,
    ) -> None:
        """groups: the vehicles of each agent process, in stepping order (every vehicle exactly once,
        checked at start); None: one process per vehicle. log_dir: where each process's stderr goes
        (``agent-<name>.log``, ``agent-<A>+<B>.log`` for a group); a temporary dir if None."""
        kwargs.setdefault("startup_timeout_s", 60.0)
        kwargs.setdefault("key_prefix", f"{DEFAULT_KEY_PREFIX}/run-{os.getpid()}-{time.monotonic_ns()}")
        super().__init__(**kwargs)
        self.groups = normalize_groups(groups) if groups is not None else None
        self.shutdown_timeout_s = float(shutdown_timeout_s)
        self.python = python or sys.executable
        self._tmpdir: tempfile.TemporaryDirectory | None = None
        self.log_dir = Path(log_dir) if log_dir is not None else None
        self.endpoint = ""
        self.procs: dict[str, subprocess.Popen] = {}  # gid -> its process
        self._spawned: dict[str, list[str]] = {}  # gid -> the vehicles of that process
        self._logs: dict[str, Any] = {}

    def _prepare(self) -> None:
        names = list(self._configs)
        groups = check_groups(self.groups, names) if self.groups is not None else [[n] for n in names]
        self._spawned = {g[0]: g for g in groups}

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

    def _log_path(self, gid: str) -> Path:
        return Path(self.log_dir or ".") / f"agent-{group_label(self._spawned[gid])}.log"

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
        for gid, vehicles in self._spawned.items():
            cmd = [self.python, "-m", "orchestrator.hosting.agent_process"]
            for name in vehicles:
                cmd += ["--vehicle", name]
            cmd += ["--connect", self.endpoint, "--mode", "peer", "--key-prefix", self.keys.prefix]
            cmd += ["--lease-ms", str(self.lease_ms)]
            if self.factory != DEFAULT_FACTORY:  # the agents build only through factories they know
                cmd += ["--factory", self.factory]
            logf = open(self._log_path(gid), "wb")  # closed in _reap
            self._logs[gid] = logf
            # Own session: Ctrl-C goes to the orchestrator alone, which then stops the agents.
            self.procs[gid] = subprocess.Popen(
                cmd, stdin=subprocess.DEVNULL, stdout=logf, stderr=logf, env=env, start_new_session=True
            )
            log.debug("spawned the agent process of %s: pid %d", group_label(vehicles), self.procs[gid].pid)

    def process_of(self, name: str) -> subprocess.Popen:
        """The process that hosts vehicle ``name``."""
        for gid, vehicles in self._spawned.items():
            if name in vehicles and gid in self.procs:
                return self.procs[gid]
        raise KeyError(f"vehicle {name!r} has no agent process (valid: {', '.join(self._configs)})")

    def _tail(self, gid: str, lines: int = 8) -> str:
        if self.log_dir is None:
            return ""
        try:
            text = self._log_path(gid).read_text(errors="replace").strip().splitlines()
        except OSError:
            return ""
        return (" | last log lines: " + " / ".join(text[-lines:])) if text else ""

    def _exit_reason(self, gid: str, code: int) -> str:
        vehicles = self._spawned[gid]
        what = f"the agent process of {', '.join(vehicles)}" if len(vehicles) > 1 else "agent process"
        return f"{what} (pid {self.procs[gid].pid}) exited with code {code}{self._tail(gid)}"

    def _dead_groups(self) -> list[tuple[str, str]]:
        return [
            (gid, self._exit_reason(gid, proc.returncode))
            for gid, proc in self.procs.items()
            if proc.poll() is not None and not all(n in self._failed for n in self._spawned[gid])
        ]

    def _missing_message(self, missing: list[str]) -> str:
        parts = []
        for gid, vehicles in self._spawned.items():
            absent = [n for n in vehicles if n in missing]
            if not absent:
                continue
            proc = self.procs.get(gid)
            rc = proc.poll() if proc is not None else None
            state = self._exit_reason(gid, rc) if rc is not None else "not ready"
            parts.append(f"{', '.join(absent)} ({state})")
        return "vehicles still missing: " + ", ".join(parts)

    def _on_group_failure(self, gid: str) -> None:
        proc = self.procs.get(gid)
        vehicles = self._spawned.get(gid, ())
        if proc is not None and proc.poll() is None and all(n in self._failed for n in vehicles):
            proc.kill()  # hung or failed, every vehicle of it: make sure it does not linger
            proc.wait()

    def kill(self, name: str) -> None:
        """Scheduled kill_agent: SIGKILL that vehicle's process if it hosts no other live vehicle;
        otherwise the process drops that agent (and its liveliness token) and serves the others."""
        proc = self.process_of(name)
        gid = next(g for g, p in self.procs.items() if p is proc)
        self._killed.add(name)
        self._plans.clear()
        others = [
            n for n in self._spawned[gid] if n != name and n not in self._killed and n not in self._failed
        ]
        if others:
            self._send(gid, encode_control(KILL, name))
            log.info(
                "killed agent %s (its process, pid %d, goes on with %s)", name, proc.pid, ", ".join(others)
            )
            return
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait()
        log.info("killed agent %s (pid %d)", name, proc.pid)

    def _reap(self) -> None:
        deadline = time.monotonic() + self.shutdown_timeout_s
        for gid, proc in self.procs.items():
            try:
                proc.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning(
                    "the agent process of %s (pid %d) did not stop within %g s; killing it",
                    group_label(self._spawned[gid]),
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
    """Agent processes started by hand, possibly on other hosts, each hosting one or more vehicles;
    the orchestrator is a Zenoh router and learns the placement from their READY frames."""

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

    def agent_command(self, *names: str) -> str:
        """The command that starts one agent process hosting ``names``."""
        cmd = "auv-cosim agent " + " ".join(f"--vehicle {n}" for n in names)
        cmd += f" --connect {self.connect_endpoint()}"
        if self.keys.prefix != DEFAULT_KEY_PREFIX:
            cmd += f" --key-prefix {self.keys.prefix}"
        return cmd

    def _launch(self) -> None:
        log.info(
            "router listening on %s; waiting for %d agents. Start each with (or several in one "
            "process: --vehicle A --vehicle B ...):",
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
        """Scheduled kill_agent: the agent process drops that vehicle's agent, and SIGKILLs itself
        when it hosts no other (it may be on another host)."""
        gid = self._check_hosted(name)
        self._killed.add(name)
        self._plans.clear()
        self._send(gid, encode_control(KILL, name))
        log.info("sent kill to agent %s (agent process %s)", name, group_label(self._groups[gid].vehicles))
