"""`auv-cosim agent`: one agent process bound to Zenoh, hosting one or more vehicles' agents (see
orchestrator/hosting/zenoh_hosts.py).

The process opens a Zenoh session (client mode by default, to reach an orchestrator running as a
router on another host; ``--mode peer`` when spawned by ``--agents processes``), waits for the
orchestrator's liveliness token, fetches each vehicle's config from the orchestrator's queryable (so
an agent on another host needs no scenario file), builds the agents with ``make_agent(config)``,
announces itself (one READY frame for the group, then one liveliness token per vehicle) and serves
steps in order until the orchestrator sends STOP or its liveliness token disappears. Repeat
``--vehicle`` to host several vehicles in this one process (a group, stepped in the order given).
It logs to stderr.
"""

from __future__ import annotations

import argparse
import gc
import logging
import os
import queue
import resource
import select
import signal
import socket
import sys
import threading
import time
import traceback
from collections.abc import Sequence
from typing import Any

from agents.kernels import KERNEL_ENV, prepare
from orchestrator.common import collector_paused
from orchestrator.hosting.agent_factories import FactoryRegistry, check_factory_spec, parse_config_answer
from orchestrator.hosting.busywait import parse_budget
from orchestrator.hosting.credentials import Auth, agent_auth
from orchestrator.hosting.integrity import FrameLedger, sender_zid, source_info
from orchestrator.hosting.pipe_link import PipePublisher, serve_pipe
from orchestrator.hosting.placement import group_label
from orchestrator.hosting.session import (
    AGENT_RUNTIME,
    LEASE_MS,
    close_session,
    endpoint_problem,
    session_config,
    undeclare_all,
    use_zenoh_runtime,
)
from orchestrator.hosting.wire import (
    BYE,
    DEFAULT_KEY_PREFIX,
    ERROR,
    GROUP_REPLY,
    GROUP_STEP,
    KILL,
    READY,
    START_ERROR,
    STOP,
    FrameError,
    Keys,
    check_vehicle_name,
    decode_control,
    decode_step_group,
    encode_control,
    encode_group,
    encode_reply,
    encode_reply_group,
)

log = logging.getLogger("orchestrator.hosting.agent_process")

EXIT_OK, EXIT_ERROR, EXIT_REFUSED, EXIT_ORCHESTRATOR_LOST = 0, 1, 2, 3
_perf_counter, _thread_time = time.perf_counter, time.thread_time
_no_clock = float  # float() == 0.0: the passes of a step that is not sampled are not timed
CPU_SAMPLE_STEPS = 17
"""The passes of one step in this many are timed on the serving thread's CPU clock (a system call,
not served by the vDSO: four per timed step); a prime, so that no periodic trigger is in phase
with it."""


MIN_LEASE_MS, MAX_LEASE_MS = 100, 600_000


def lease_ms(text: str) -> int:
    """argparse type of ``--lease-ms``: whole milliseconds from MIN_LEASE_MS to MAX_LEASE_MS."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not MIN_LEASE_MS <= value <= MAX_LEASE_MS:
        raise argparse.ArgumentTypeError(
            f"{text!r} is invalid; valid: whole milliseconds from {MIN_LEASE_MS} to {MAX_LEASE_MS}"
        )
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--vehicle",
        required=True,
        action="append",
        metavar="NAME",
        help="vehicle name, as in the scenario's [[vehicles]]; repeat it to host several vehicles' "
        "agents in this one process (stepped in the order given)",
    )
    parser.add_argument(
        "--connect",
        required=True,
        metavar="ENDPOINT",
        help="the orchestrator's Zenoh endpoint, e.g. tcp/192.168.1.10:7447",
    )
    parser.add_argument(
        "--mode",
        choices=("client", "peer"),
        default="client",
        help="Zenoh session mode (default client: the orchestrator is a router)",
    )
    parser.add_argument(
        "--key-prefix",
        default=DEFAULT_KEY_PREFIX,
        help=f"key expression prefix of the run (default {DEFAULT_KEY_PREFIX})",
    )
    parser.add_argument(
        "--wait",
        type=float,
        default=300.0,
        metavar="SECONDS",
        help="how long to wait for the orchestrator before giving up (default 300 s)",
    )
    parser.add_argument(
        "--lease-ms",
        type=lease_ms,
        default=LEASE_MS,
        help=f"Zenoh link lease [ms], {MIN_LEASE_MS} to {MAX_LEASE_MS} (default {LEASE_MS})",
    )
    parser.add_argument(
        "--factory",
        action="append",
        default=[],
        metavar="MODULE:FUNCTION",
        type=_factory_arg,
        help="an agent factory this process may use besides the project's own (agents.agent:make_agent) "
        "and those installed as 'auv_cosim.agent_factories' entry points; repeat for several. The "
        "orchestrator's config answer only names a factory: one not known here is refused",
    )
    parser.add_argument(
        "--credentials",
        metavar="DIR",
        default=None,
        help="authenticate with mutual TLS using the agent certificate in DIR (made by `auv-cosim "
        "credentials new DIR`); the endpoint is then tls/HOST:PORT",
    )
    parser.add_argument(
        "--zenoh-config",
        metavar="FILE",
        default=None,
        help="a Zenoh config file (JSON5) for anything else Zenoh offers (user/password, access "
        "control); its endpoints and mode are replaced by this command's",
    )
    parser.add_argument(
        "--insecure",
        action="store_true",
        help="connect without authentication (a trusted network only: anyone who reaches the "
        "endpoint can then read and send frames); without it the agent needs --credentials or "
        "--zenoh-config",
    )
    parser.add_argument(
        "--step-fd",
        type=int,
        default=None,
        metavar="FD",
        help=argparse.SUPPRESS,  # set by a spawning orchestrator (--agent-link pipe): its socket's fd
    )
    parser.add_argument(
        "--parent-pid",
        type=int,
        default=None,
        metavar="PID",
        help=argparse.SUPPRESS,  # set by a spawning orchestrator: the agent stops when it is gone
    )
    parser.add_argument(
        "--busy-wait-us",
        type=_busy_wait_arg,
        default=0.0,
        metavar="US",
        help=argparse.SUPPRESS,  # with --step-fd: how long the wait for a request spins (busywait.py)
    )


def watch_parent(pid: int) -> None:
    """End this agent process (exit code 3, its log flushed) once the orchestrator process ``pid``
    that spawned it is gone: one that died or was interrupted before this agent reached it would
    otherwise leave it retrying its connection for ``--wait``. Waits on a pidfd where Linux has one
    (no wake-ups), else asks every 0.5 s whether the process still exists."""

    def gone() -> None:
        log.warning("the orchestrator process (pid %d) that spawned this agent is gone; stopping", pid)
        for handler in logging.getLogger().handlers:
            handler.flush()
        sys.stderr.flush()
        os._exit(EXIT_ORCHESTRATOR_LOST)  # nothing to hand over: no one is left to read it

    def exists() -> bool:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        except PermissionError:  # it exists (another user's: not ours, but not gone either)
            return True
        return True

    try:
        fd = os.pidfd_open(pid)
    except ProcessLookupError:
        gone()
        return
    except (AttributeError, OSError):  # no pidfd (not Linux, or older than 5.3): poll
        fd = None

    def run() -> None:
        if fd is not None:
            select.select([fd], [], [])  # readable once the process has exited
        else:
            while exists():
                time.sleep(0.5)
        gone()

    threading.Thread(target=run, name="parent-watch", daemon=True).start()


def _busy_wait_arg(text: str) -> float:
    try:
        value = parse_budget(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return 0.0 if value is None else value  # auto: an agent cannot tell what else runs: no spinning


def _factory_arg(text: str) -> str:
    try:
        return check_factory_spec(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _open_session(zenoh, conf_args: dict, wait_s: float):
    """zenoh.open, retried until ``wait_s`` (a client cannot open before its router is up)."""
    deadline = time.monotonic() + wait_s
    while True:
        try:
            return zenoh.open(session_config(**conf_args, connect_timeout_ms=2000))
        except zenoh.ZError as exc:
            if time.monotonic() >= deadline:
                auth = conf_args.get("auth")
                hint = (
                    "; the orchestrator refused this session or did not answer: do both sides use "
                    "credentials from the same `auv-cosim credentials new` directory (tls/ endpoints), "
                    "or both --insecure (tcp/)?"
                    if auth is None or auth.kind != "usrpwd"
                    else ""
                )
                raise ConnectionError(
                    f"could not reach the orchestrator at {conf_args['connect'][0]} "
                    f"within {wait_s:g} s: {exc}{hint}"
                ) from exc
            log.info("orchestrator at %s not reachable yet (%s); retrying", conf_args["connect"][0], exc)


class _StopServing(Exception):  # noqa: N818 - control flow, not an error
    def __init__(self, code: int) -> None:
        super().__init__(code)
        self.code = code


class _AgentLink:
    """One agent process's Zenoh session: what it has declared on it and the queue its callbacks feed
    ("orch": the orchestrator's token came or went; "match": the reply subscriber; "msg": a frame
    before the agents are built; "kill": drop one vehicle; "exit": the process is done)."""

    def __init__(
        self, zenoh, session, keys: Keys, vehicles: list[str], connect: str, wait_s: float, lease_s: float
    ) -> None:
        self.zenoh, self.session, self.keys = zenoh, session, keys
        self.vehicles, self.connect, self.wait_s, self.lease_s = vehicles, connect, wait_s, lease_s
        self.gid = vehicles[0]
        self.label = f"agent {group_label(vehicles)}"
        self.events: queue.SimpleQueue = queue.SimpleQueue()
        self.entities: list[Any] = []
        self.closing = False  # set by close(): a frame served after it fails quietly (debug)
        self.tokens: dict[str, Any] = {}
        self.deadline = time.monotonic() + wait_s  # of every wait before the agents are built
        self.orchestrator_zids: set[str] = set()
        self.ledger = FrameLedger(log, self.label)

    def wait_for(self, what: str, ok) -> None:
        """Take events until ``ok(event)``; ConnectionError at the deadline, _StopServing if the
        orchestrator's token goes."""
        events = self.events
        while True:
            remaining = self.deadline - time.monotonic()
            if remaining <= 0:
                raise ConnectionError(
                    f"{self.label}: {what} not seen within {self.wait_s:g} s "
                    f"(endpoint {self.connect}, key prefix {self.keys.prefix})"
                )
            try:
                item = events.get(timeout=remaining)
            except queue.Empty:
                continue
            if item[0] == "orch" and not item[1]:
                raise _StopServing(EXIT_ORCHESTRATOR_LOST)
            if ok(item):
                return

    def find_orchestrator(self) -> None:
        """Follow the orchestrator's liveliness token; return once it is there."""
        events, zenoh = self.events, self.zenoh

        def on_orchestrator(sample) -> None:
            events.put(("orch", sample.kind == zenoh.SampleKind.PUT))

        self.entities.append(
            self.session.liveliness().declare_subscriber(
                self.keys.orchestrator_alive, on_orchestrator, history=True
            )
        )
        self.wait_for("the orchestrator's liveliness token", lambda item: item == ("orch", True))
        info = self.session.info
        # the session this one is linked to: the orchestrator (a peer, or the router of a client)
        self.orchestrator_zids = {str(z) for z in (*info.peers_zid(), *info.routers_zid())}
        log.info(
            "%s: orchestrator found at %s (session %s)",
            self.label,
            self.connect,
            ", ".join(sorted(self.orchestrator_zids)),
        )

    def fetch_config(self, vehicle: str) -> dict:
        """The orchestrator's answer to the config query of one vehicle: factory, config,
        step_in_receiver, ... (a vehicle that is not in the run is refused here)."""
        key = self.keys.config(vehicle)
        body = None
        zenoh = self.zenoh
        for _attempt in range(10):  # the queryable may reach us a moment after the token
            replies = self.session.get(
                key,
                target=zenoh.QueryTarget.ALL,  # every answer, so that a rival's cannot hide the real one
                consolidation=zenoh.ConsolidationMode.NONE,
                timeout=2.0,
            )
            for reply in replies:
                replier = reply.replier_id
                zid = str(replier.zid) if replier is not None else None
                if zid not in self.orchestrator_zids:
                    self.ledger.foreign_frame(key, zid, ", ".join(sorted(self.orchestrator_zids)))
                    continue
                if reply.ok is not None:
                    body = parse_config_answer(reply.ok.payload.to_bytes(), vehicle)
                else:
                    raise ValueError(
                        f"agent {vehicle}: the orchestrator refused the config query: "
                        f"{reply.err.payload.to_string()}"
                    )
            if body is not None:
                return body
            log.info("agent %s: no answer to the config query yet; asking again", vehicle)
        raise ConnectionError(f"agent {vehicle}: no reply to the config query {key}")

    def open_step_channels(self, step_in_receiver: bool) -> tuple[Any, list]:
        """Subscribe to the group's requests and declare its reply publisher; return once the
        orchestrator's reply subscriber matches it. Returns (publisher, dispatch): ``dispatch[0]`` is
        called with each request frame; until it is replaced, frames go to the queue as ("msg", frame)."""
        zenoh, session, keys, events = self.zenoh, self.session, self.keys, self.events
        # Until the agents are built, frames go to the queue; then (see _GroupServer) they are
        # served right in the callback. By default (step_in_receiver) that is Zenoh's receiving
        # worker thread itself (indirect=False): no hand-off to a Python thread of zenoh-python's,
        # one thread wake-up per step less, but the link is not served while a step runs.
        dispatch = [lambda data: events.put(("msg", data))]
        ledger, orchestrator, key = self.ledger, self.orchestrator_zids, keys.request(self.gid)

        def on_request(sample) -> None:
            try:
                zid = sender_zid(sample)
                if zid not in orchestrator:  # only the orchestrator's requests and control frames
                    ledger.foreign_frame(key, zid, ", ".join(sorted(orchestrator)))
                    return
                dispatch[0](sample.payload.to_bytes())
            except Exception as exc:  # never a traceback out of Zenoh's callback
                # a frame still arriving while this process closes its session is no error of the run
                log.log(
                    logging.DEBUG if self.closing else logging.ERROR,
                    "%s: a request frame could not be served: %s: %s",
                    self.label,
                    type(exc).__name__,
                    exc,
                )

        indirect = not step_in_receiver
        self.entities.append(
            session.declare_subscriber(
                keys.request(self.gid), zenoh.handlers.Callback(on_request, indirect=indirect)
            )
        )
        # BLOCK: a step frame is never dropped. Routed on to a peer that does not read (a stranger's
        # subscriber whose queue is full), it blocked the router's runtime and the run with it; a
        # link blocked for a tenth of a lease is now closed (session_config: wait_before_close).
        pub = session.declare_publisher(
            keys.reply(self.gid),
            congestion_control=zenoh.CongestionControl.BLOCK,
            reliability=zenoh.Reliability.RELIABLE,
            express=True,
        )
        self.entities.append(pub)
        self.source = source_info(zenoh, pub)
        listener = pub.declare_matching_listener(lambda status: events.put(("match", status.matching)))
        if not pub.matching_status.matching:
            self.wait_for("the orchestrator's reply subscriber", lambda item: item == ("match", True))
        # Not needed any more; left declared, it made closing the session over a lost link block
        # for Zenoh's whole close timeout (10 s).
        listener.undeclare()
        return pub, dispatch

    def announce(self) -> None:
        """Declare one liveliness token per hosted vehicle: the orchestrator's barrier waits for them."""
        for vehicle in self.vehicles:
            self.tokens[vehicle] = self.session.liveliness().declare_token(self.keys.agent_alive(vehicle))

    def drop_token(self, vehicle: str) -> None:
        token = self.tokens.pop(vehicle, None)
        if token is not None:
            undeclare_all([token], log)

    def close(self) -> None:
        self.closing = True
        undeclare_all(self.tokens.values(), log)
        undeclare_all(reversed(self.entities), log)
        close_session(self.session, max(1.0, self.lease_s), log)


def _check_factories(
    bodies: list[dict], vehicles: list[str], link: _AgentLink, registry: FactoryRegistry
) -> None:
    """Refuse a factory this process does not know before anything is built or imported for it: a
    START_ERROR to the orchestrator (if its reply subscriber shows up within 5 s: a fake one may
    never subscribe), then ValueError naming it."""
    for vehicle, body in zip(vehicles, bodies, strict=True):
        if body["factory"] in registry.specs:
            continue
        try:
            registry.resolve(body["factory"])
        except ValueError as exc:
            link.deadline = min(link.deadline, time.monotonic() + 5.0)
            failure = {"vehicle": vehicle, "error": str(exc), "group": vehicles, "pid": os.getpid()}
            failure["host"] = socket.gethostname()
            try:
                pub, _ = link.open_step_channels(True)
                pub.put(encode_control(START_ERROR, failure), source_info=link.source)
            except ConnectionError as lost:
                log.debug("the START_ERROR could not be sent: %s", lost)
            raise ValueError(f"agent {vehicle}: {exc}") from None


def _start_group(
    bodies: list[dict], vehicles: list[str], link: _AgentLink, pub, factories: FactoryRegistry
) -> _GroupServer:
    """Build every agent of the group from its config answer, through a factory this process knows
    (``factories``), and send READY (with ``zid``, this session's Zenoh id) or START_ERROR naming the
    vehicle, then raise."""
    pid, host = os.getpid(), socket.gethostname()
    zid, si = str(link.session.info.zid()), link.source
    members = []
    for vehicle, body in zip(vehicles, bodies, strict=True):
        try:
            agent = factories.resolve(body["factory"])(body["config"])
            names = tuple(agent.diagnostic_names)
        except Exception as exc:
            error = f"{type(exc).__name__}: {exc}"
            failure = {"vehicle": vehicle, "error": error, "group": vehicles, "pid": pid, "host": host}
            pub.put(encode_control(START_ERROR, failure), source_info=si)
            raise
        members.append(_Member(vehicle, agent, names))
    ready = {
        "group": vehicles,
        "vehicles": {
            m.name: {"diagnostic_names": list(m.diagnostic_names), "role": getattr(m.agent, "role", "")}
            for m in members
        },
        "pid": pid,
        "host": host,
        "zid": zid,
    }
    pub.put(encode_control(READY, ready), source_info=si)
    return _GroupServer(members, pub, link.events, si, link.ledger)


def _serve_steps(server: _GroupServer, link: _AgentLink) -> int:
    """The main thread once the agents are built: frames queued before (or handed over by a callback
    thread), the orchestrator's token, a vehicle to drop, the exit code; returns that code."""
    events = link.events
    while True:
        code = _on_event(events.get(), server, link)
        if code is not None:
            return code


def _on_event(item: tuple, server: _GroupServer, link: _AgentLink) -> int | None:
    """One item of the link's queue, in the main thread; the exit code once the process is done."""
    if item[0] == "orch":
        if server.stop_code is not None:
            return server.stop_code
        if not item[1]:
            raise _StopServing(EXIT_ORCHESTRATOR_LOST if not server.failed() else EXIT_ERROR)
    elif item[0] == "msg":
        server.on_frame(item[1])
    elif item[0] == "kill":
        link.drop_token(item[1])
        if all(m.killed for m in server.members):
            log.warning("%s: kill requested for every hosted vehicle; SIGKILL self", link.label)
            os.kill(os.getpid(), signal.SIGKILL)
    elif item[0] == "exit":
        return item[1]
    return None


def _serve_over_pipe(server: _GroupServer, link: _AgentLink, step_fd: int, busy_wait_s: float) -> int:
    """``--step-fd``: the steps (and STOP, KILL) over the socket the orchestrator handed this
    process, read in this thread (orchestrator/hosting/pipe_link.py), each wait spinning up to
    ``busy_wait_s`` first; the rest stays on Zenoh."""
    try:
        sock = socket.socket(fileno=step_fd)
    except OSError as exc:
        raise ConnectionError(f"--step-fd {step_fd}: not a socket of this process ({exc})") from None
    with sock:
        server.pub = PipePublisher(sock)
        code = serve_pipe(
            sock, server.on_frame, link.events, lambda item: _on_event(item, server, link), busy_wait_s
        )
    if code is None:
        log.warning("%s: the orchestrator closed the step pipe; exiting", link.label)
        return EXIT_ORCHESTRATOR_LOST if not server.failed() else EXIT_ERROR
    return code


def _load_kernels_meanwhile() -> threading.Thread | None:
    """The agents' compiled kernels (agents/kernels.py ``prepare``: the ahead-of-time module, or
    numba for the JIT kernels) loaded in a thread while the main thread
    opens the session, waits for the orchestrator and fetches the configs (waits that release the
    GIL), so READY comes that much sooner; None where the agents step on the reference code
    ($AUV_COSIM_AGENT_KERNEL=reference). A failure there is raised again where the agents are built."""
    if os.environ.get(KERNEL_ENV, "compiled") != "compiled":
        return None
    thread = threading.Thread(target=prepare, name="kernels-start", daemon=True)
    thread.start()
    return thread


def serve(
    vehicles: str | Sequence[str],
    connect: str,
    *,
    mode: str = "client",
    key_prefix: str | None = None,
    wait_s: float = 300.0,
    lease_ms: int | None = None,
    factories: Sequence[str] = (),
    auth: Auth | None = None,
    step_fd: int | None = None,
    busy_wait_s: float = 0.0,
) -> int:
    """Run the agents of one or more vehicles until the orchestrator stops them; returns the exit code.

    factories: the ``module:function`` agent factories this process may use besides the project's
    own and the installed entry points (the config answer names one; see agent_factories.py).
    auth: how the session authenticates (orchestrator/hosting/credentials.py); None: none.
    step_fd: the step pipe's end handed over by a spawning orchestrator (``--agent-link pipe``);
    busy_wait_s: how long the wait for its next request spins before it blocks (busywait.py)."""
    import zenoh  # heavy; loaded by an agent process alone, when it opens its session

    vehicles = [vehicles] if isinstance(vehicles, str) else list(vehicles)
    for vehicle in vehicles:
        check_vehicle_name(vehicle)
    twice = sorted({v for v in vehicles if vehicles.count(v) > 1})
    if twice:
        raise ValueError(f"--vehicle {', '.join(twice)} given more than once (each vehicle once)")
    registry = FactoryRegistry(factories)
    keys = Keys(key_prefix or DEFAULT_KEY_PREFIX)
    lease_ms = lease_ms or LEASE_MS
    conf_args = {"mode": mode, "connect": [connect], "lease_ms": lease_ms, "auth": auth}
    kernels_start = _load_kernels_meanwhile()
    session = _open_session(zenoh, conf_args, wait_s)
    link = _AgentLink(zenoh, session, keys, vehicles, connect, wait_s, lease_ms / 1000)
    try:
        with collector_paused():  # the agents' start: long-lived objects (numba's, the agents')
            link.find_orchestrator()
            bodies = [link.fetch_config(vehicle) for vehicle in vehicles]
            _check_factories(bodies, vehicles, link, registry)
            pub, dispatch = link.open_step_channels(bodies[0].get("step_in_receiver", True))
            if kernels_start is not None:
                kernels_start.join()
            server = _start_group(bodies, vehicles, link, pub, registry)
        if step_fd is None:  # over the pipe, any frame over Zenoh is queued for the main thread
            dispatch[0] = server.on_frame
        link.announce()
        log.info("%s ready (pid %d): serving steps", link.label, os.getpid())
        if step_fd is not None:
            return _serve_over_pipe(server, link, step_fd, busy_wait_s)
        return _serve_steps(server, link)
    except _StopServing as stop:
        if stop.code == EXIT_ORCHESTRATOR_LOST:
            log.warning("%s: the orchestrator's liveliness token disappeared; exiting", link.label)
        return stop.code
    finally:
        if kernels_start is not None:
            kernels_start.join()  # never an interpreter's exit in the middle of numba's import
        counts = link.ledger.counts()
        if any(counts.values()):
            log.warning(
                "%s: frames dropped: %s", link.label, ", ".join(f"{v} {k}" for k, v in counts.items())
            )
        link.close()


class _Member:
    """One hosted vehicle's agent and its state in the group."""

    __slots__ = ("agent", "diagnostic_names", "failure", "killed", "name")

    def __init__(self, name: str, agent, diagnostic_names: tuple[str, ...]) -> None:
        self.name, self.agent, self.diagnostic_names = name, agent, diagnostic_names
        self.failure = ""  # once set, every step of it is answered with it (until STOP)
        self.killed = False


class _GroupServer:
    """The hot path: decode the group frame, step each requested agent in the group's order (apply
    events, step, diagnostics), reply with one group frame; one publish per step.

    ``on_frame`` runs in Zenoh's receiving thread, in zenoh-python's callback thread
    (``step_in_receiver`` false) or in the main thread; anything that ends the process, or needs the
    session (dropping a vehicle's token), is handed to the main thread through the queue.
    """

    def __init__(
        self, members: list[_Member], pub, events: queue.SimpleQueue, source, ledger: FrameLedger
    ) -> None:
        self.members, self.pub, self.events = members, pub, events
        self.source, self.ledger = source, ledger
        self.by_name = {m.name: m for m in members}
        self.label = f"agent {group_label(m.name for m in members)}"
        self.last_k: int | None = None
        self.stop_code: int | None = None
        self.failure = ""  # the group's own (a step out of sequence): every entry is answered with it
        self.served = 0
        self.sampled = 0  # the steps whose passes were timed on the thread's CPU clock
        self.busy_s = 0.0  # wall time spent serving steps [s]
        # CPU time of the serving thread, on the sampled steps: decoding the group frames [s]
        self.decode_cpu_s = 0.0
        self.step_cpu_s = 0.0  # in the agents (apply_event, step, diagnostics) [s]
        self.encode_cpu_s = 0.0  # encoding and publishing the reply frames [s]
        self.cpu0 = time.process_time()  # the process's CPU (Zenoh's threads too) from here [s]

    def failed(self) -> bool:
        return bool(self.failure) or any(m.failure for m in self.members)

    def on_frame(self, data: bytes) -> None:
        try:
            self._on_frame(data)
        except FrameError as exc:  # the orchestrator's own frame (foreign ones are dropped before)
            self.ledger.malformed_frame("the request key", "the orchestrator", str(exc))

    def _on_frame(self, data: bytes) -> None:
        kind = data[0] if data else None
        if kind == GROUP_STEP:
            self._step(data)
        elif kind == STOP:
            self._stop()
        elif kind == KILL:
            name = decode_control(data)[1]
            member = self.by_name.get(name)
            if member is None:
                log.warning("%s: kill requested for %r, which is not hosted here; ignored", self.label, name)
                return
            log.warning("%s: kill requested for %s: its agent is dropped", self.label, name)
            member.killed = True
            self.events.put(("kill", name))
        else:
            raise FrameError(f"unknown frame kind {kind!r}")

    def _step(self, data: bytes) -> None:
        """One GROUP_STEP frame, in three passes (timed on the serving thread's CPU clock on one step
        in CPU_SAMPLE_STEPS): decode every entry in one pass over the frame (a message delivered to
        several hosted vehicles decoded once), step the agents in the group's order (apply events,
        step, diagnostics), encode the reply frame in one ``struct`` call and publish it."""
        t0 = _perf_counter()
        clock = _thread_time if self.served % CPU_SAMPLE_STEPS == 0 else _no_clock
        c0 = clock()
        k, entries = decode_step_group(data, len(self.members), {})
        if not self.failure and self.last_k is not None and k != self.last_k + 1:
            self.failure = f"step k={k} received after k={self.last_k} (expected k={self.last_k + 1})"
            log.error("%s: %s", self.label, self.failure)
        if self.failure:
            error = encode_control(ERROR, self.failure)
            self.pub.put(
                encode_group(GROUP_REPLY, k, [(i, error) for i, _ in entries]), source_info=self.source
            )
            return
        self.last_k = k
        members = self.members
        c1 = clock()
        done = []
        for i, req in entries:
            member = members[i]
            if req.__class__ is FrameError or member.failure or member.killed:
                done.append((i, _refusal(member, req)))
            else:
                done.append((i, _run(member, req)))
        c2 = clock()
        try:
            frame = encode_reply_group(k, done)
        except Exception:  # an entry that does not encode: find it, fail its agent alone
            frame = encode_group(GROUP_REPLY, k, [(i, _reply_of(members[i], result)) for i, result in done])
        self.pub.put(frame, source_info=self.source)
        c3 = clock()
        self.busy_s += _perf_counter() - t0
        if clock is _thread_time:
            self.decode_cpu_s += c1 - c0
            self.step_cpu_s += c2 - c1
            self.encode_cpu_s += c3 - c2
            self.sampled += 1
        self.served += 1

    def _stop(self) -> None:
        if self.served:
            self._log_costs()
        else:  # stopped before its first step: no per-step costs to speak of
            log.info("%s: stop received before any step; 0 steps served", self.label)
        self.stop_code = EXIT_ERROR if self.failed() else EXIT_OK  # before BYE: the orchestrator
        self.events.put(("exit", self.stop_code))  # may vanish as soon as it has the BYE
        self.pub.put(encode_control(BYE), source_info=self.source)

    def _log_costs(self) -> None:
        n, m = max(self.served, 1), max(self.sampled, 1)
        cpu_s = self.decode_cpu_s + self.step_cpu_s + self.encode_cpu_s
        log.info(
            "%s: stop received after step %s; %d steps served, %.1f us each (decode, step, encode, "
            "publish; wall time; the thread's CPU on every %dth step), %.1f us of the thread's CPU, of "
            "which %.1f us in the agents' steps "
            "(decode %.1f us, encode and publish %.1f us); the process's CPU %.1f us per step; "
            "peak resident memory %d kB",
            self.label,
            self.last_k,
            self.served,
            1e6 * self.busy_s / n,
            CPU_SAMPLE_STEPS,
            1e6 * cpu_s / m,
            1e6 * self.step_cpu_s / m,
            1e6 * self.decode_cpu_s / m,
            1e6 * self.encode_cpu_s / m,
            1e6 * (time.process_time() - self.cpu0) / n,
            resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,  # kB on Linux
        )


def _refusal(member: _Member, req) -> bytes:
    """The ERROR entry that answers a vehicle's request that is not stepped: a failed or killed
    agent, or a malformed entry (``req`` its FrameError: it fails that agent)."""
    if not member.failure and not member.killed:
        member.failure = f"malformed request from the orchestrator: {req}"
        log.error("agent %s: %s", member.name, member.failure)
    return encode_control(ERROR, member.failure or "killed (kill_agent event)")


def _run(member: _Member, req):
    """Step one agent (its events, step, diagnostics): (k, command, diagnostics, outbox), or the
    ERROR entry's bytes if it raised (the agent is failed from then on)."""
    agent = member.agent
    k, t, measurement, inbox, events = req
    try:
        if events:
            for event in events:
                agent.apply_event(event)
        command, outbox = agent.step(k, t, measurement, inbox)
        diag = agent.diagnostics()
        if diag.__class__ is not tuple:  # a copy: the encoding comes after the group's other steps
            diag = tuple(diag)
        return k, command, diag, outbox
    except Exception as exc:
        return _agent_failed(member, k, exc)


def _reply_of(member: _Member, result) -> bytes:
    """A vehicle's entry of the reply frame: its REPLY, or its ERROR (also if the reply does not
    encode: a command or diagnostic that is not a float)."""
    if result.__class__ is bytes:
        return result
    try:
        return encode_reply(*result)
    except Exception as exc:
        return _agent_failed(member, result[0], exc)


def _agent_failed(member: _Member, k: int, exc: Exception) -> bytes:
    log.error("agent %s failed at step %d:\n%s", member.name, k, traceback.format_exc())
    member.failure = f"{type(exc).__name__}: {exc} (step {k})"
    return encode_control(ERROR, member.failure)


def main(args: argparse.Namespace) -> int:
    """The `auv-cosim agent` verb."""

    def on_term(signum, frame) -> None:  # SIGTERM: leave through the finally blocks
        raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, on_term)
    if args.parent_pid is not None:
        watch_parent(args.parent_pid)
    use_zenoh_runtime(AGENT_RUNTIME)  # before the first session (Zenoh reads it once per process)
    import zenoh  # heavy; loaded by an agent process alone (after ZENOH_RUNTIME is set)

    zenoh.init_log_from_env_or("error")  # RUST_LOG=debug shows Zenoh's own log
    why = endpoint_problem(args.connect)
    if why:  # a typo, not a host that is not up yet: refused at once, not retried
        log.error("--connect: %s", why)
        return EXIT_REFUSED
    try:
        auth = agent_auth(args.credentials, args.zenoh_config, args.insecure, args.connect, log)
    except ValueError as exc:  # refused input: nothing was started
        log.error("%s", exc)
        return EXIT_REFUSED
    try:
        return serve(
            args.vehicle,
            args.connect,
            mode=args.mode,
            key_prefix=args.key_prefix,
            wait_s=args.wait,
            lease_ms=args.lease_ms,
            factories=args.factory,
            auth=auth,
            step_fd=args.step_fd,
            busy_wait_s=args.busy_wait_us,
        )
    except (ConnectionError, ValueError) as exc:
        log.error("%s", exc)
        return EXIT_ERROR


if __name__ == "__main__":
    _parser = argparse.ArgumentParser(
        prog="python -m orchestrator.hosting.agent_process", description=__doc__
    )
    add_arguments(_parser)
    logging.basicConfig(
        level=logging.INFO, format=f"%(asctime)s %(levelname)s agent[{os.getpid()}]: %(message)s"
    )
    try:
        sys.exit(main(_parser.parse_args()))
    except KeyboardInterrupt:
        sys.exit(130)
    finally:
        gc.freeze()  # no last collections at exit (as orchestrator.cli.main: about 0.3 s of CPU)
