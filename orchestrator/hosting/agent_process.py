"""`auv-cosim agent`: one vehicle's agent process bound to Zenoh (see orchestrator/hosting/zenoh_hosts.py).

The process opens a Zenoh session (client mode by default, to reach an orchestrator running as a
router on another host; ``--mode peer`` when spawned by ``--agents processes``), waits for the
orchestrator's liveliness token, fetches its config from the orchestrator's queryable (so an agent
on another host needs no scenario file), builds the agent with ``make_agent(config)``, announces
itself (READY frame, then its liveliness token) and serves steps in order until the orchestrator
sends STOP or its liveliness token disappears. It logs to stderr.
"""

from __future__ import annotations

import argparse
import importlib
import json
import logging
import os
import queue
import signal
import socket
import sys
import time
import traceback
from typing import Any

from agents.messages import Command, StepReply
from orchestrator.hosting.session import (
    AGENT_RUNTIME,
    LEASE_MS,
    session_config,
    undeclare_all,
    use_zenoh_runtime,
)
from orchestrator.hosting.wire import (
    BYE,
    DEFAULT_KEY_PREFIX,
    ERROR,
    KILL,
    READY,
    STEP,
    STOP,
    Keys,
    check_vehicle_name,
    decode_step_request,
    encode_control,
    encode_step_reply,
)

log = logging.getLogger("orchestrator.hosting.agent_process")

EXIT_OK, EXIT_ERROR, EXIT_ORCHESTRATOR_LOST = 0, 1, 3


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--vehicle", required=True, help="vehicle name, as in the scenario's [[vehicles]]")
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
        "--lease-ms", type=int, default=LEASE_MS, help=f"Zenoh link lease [ms] (default {LEASE_MS})"
    )


def _load_factory(spec: str):
    module_name, _, attr = spec.partition(":")
    if not module_name or not attr:
        raise ValueError(f"agent factory {spec!r} is not valid (valid: 'module:function')")
    return getattr(importlib.import_module(module_name), attr)


def _open_session(zenoh, conf_args: dict, wait_s: float):
    """zenoh.open, retried until ``wait_s`` (a client cannot open before its router is up)."""
    deadline = time.monotonic() + wait_s
    while True:
        try:
            return zenoh.open(session_config(**conf_args, connect_timeout_ms=2000))
        except zenoh.ZError as exc:
            if time.monotonic() >= deadline:
                raise ConnectionError(
                    f"could not reach the orchestrator at {conf_args['connect'][0]} "
                    f"within {wait_s:g} s: {exc}"
                ) from exc
            log.info("orchestrator at %s not reachable yet (%s); retrying", conf_args["connect"][0], exc)


class _StopServing(Exception):  # noqa: N818 - control flow, not an error
    def __init__(self, code: int) -> None:
        super().__init__(code)
        self.code = code


class _AgentLink:
    """One agent process's Zenoh session: what it has declared on it and the queue its callbacks feed
    ("orch": the orchestrator's token came or went; "match": the reply subscriber; "msg": a frame
    before the agent is built; "exit": the process is done)."""

    def __init__(self, zenoh, session, keys: Keys, vehicle: str, connect: str, wait_s: float) -> None:
        self.zenoh, self.session, self.keys = zenoh, session, keys
        self.vehicle, self.connect, self.wait_s = vehicle, connect, wait_s
        self.events: queue.SimpleQueue = queue.SimpleQueue()
        self.entities: list[Any] = []
        self.deadline = time.monotonic() + wait_s  # of every wait before the agent is built

    def wait_for(self, what: str, ok) -> None:
        """Take events until ``ok(event)``; ConnectionError at the deadline, _StopServing if the
        orchestrator's token goes."""
        events = self.events
        while True:
            remaining = self.deadline - time.monotonic()
            if remaining <= 0:
                raise ConnectionError(
                    f"agent {self.vehicle}: {what} not seen within {self.wait_s:g} s "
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
        log.info("agent %s: orchestrator found at %s", self.vehicle, self.connect)

    def fetch_config(self) -> dict:
        """The orchestrator's answer to the config query: factory, config, step_in_receiver, ...
        (a vehicle that is not in the run is refused here)."""
        vehicle, key = self.vehicle, self.keys.config(self.vehicle)
        body = None
        for _attempt in range(10):  # the queryable may reach us a moment after the token
            for reply in self.session.get(key, timeout=2.0):
                if reply.ok is not None:
                    body = json.loads(reply.ok.payload.to_bytes())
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
        """Subscribe to the requests and declare the reply publisher; return once the orchestrator's
        reply subscriber matches it. Returns (publisher, dispatch): ``dispatch[0]`` is called with
        each request frame; until it is replaced, frames go to the queue as ("msg", frame)."""
        zenoh, session, keys, vehicle, events = self.zenoh, self.session, self.keys, self.vehicle, self.events
        # Until the agent is built, frames go to the queue; then (see _StepServer) they are served
        # right in the callback. By default (step_in_receiver) that is Zenoh's receiving worker
        # thread itself (indirect=False): no hand-off to a Python thread of zenoh-python's, one
        # thread wake-up per step less, but the link is not served while a step runs.
        dispatch = [lambda data: events.put(("msg", data))]

        def on_request(sample) -> None:
            dispatch[0](sample.payload.to_bytes())

        indirect = not step_in_receiver
        self.entities.append(
            session.declare_subscriber(
                keys.request(vehicle), zenoh.handlers.Callback(on_request, indirect=indirect)
            )
        )
        pub = session.declare_publisher(
            keys.reply(vehicle),
            congestion_control=zenoh.CongestionControl.BLOCK,
            reliability=zenoh.Reliability.RELIABLE,
            express=True,
        )
        self.entities.append(pub)
        self.entities.append(
            pub.declare_matching_listener(lambda status: events.put(("match", status.matching)))
        )
        if not pub.matching_status.matching:
            self.wait_for("the orchestrator's reply subscriber", lambda item: item == ("match", True))
        return pub, dispatch

    def announce(self) -> None:
        """Declare this agent's liveliness token: the orchestrator's barrier waits for it."""
        self.entities.append(self.session.liveliness().declare_token(self.keys.agent_alive(self.vehicle)))

    def close(self) -> None:
        undeclare_all(reversed(self.entities), log)
        self.session.close()


def _start_agent(body: dict, vehicle: str, pub, events: queue.SimpleQueue) -> _StepServer:
    """Build the agent from the config answer and send READY (or ERROR, then raise)."""
    try:
        agent = _load_factory(body["factory"])(body["config"])
        names = tuple(agent.diagnostic_names)
    except Exception as exc:
        pub.put(encode_control(ERROR, f"{type(exc).__name__}: {exc}"))
        raise
    pub.put(
        encode_control(
            READY,
            {
                "vehicle": vehicle,
                "diagnostic_names": list(names),
                "role": getattr(agent, "role", ""),
                "pid": os.getpid(),
                "host": socket.gethostname(),
            },
        )
    )
    return _StepServer(agent, vehicle, pub, events)


def _serve_steps(server: _StepServer, events: queue.SimpleQueue) -> int:
    """The main thread once the agent is built: frames queued before (or handed over by a callback
    thread), the orchestrator's token, the exit code; returns that code."""
    while True:
        item = events.get()
        if item[0] == "orch":
            if server.stop_code is not None:
                return server.stop_code
            if not item[1]:
                raise _StopServing(EXIT_ORCHESTRATOR_LOST if not server.failure else EXIT_ERROR)
        elif item[0] == "msg":
            server.on_frame(item[1])
        elif item[0] == "exit":
            return item[1]


def serve(
    vehicle: str,
    connect: str,
    *,
    mode: str = "client",
    key_prefix: str | None = None,
    wait_s: float = 300.0,
    lease_ms: int | None = None,
) -> int:
    """Run one agent until the orchestrator stops it; returns the process exit code."""
    import zenoh  # heavy; loaded by an agent process alone, when it opens its session

    check_vehicle_name(vehicle)
    keys = Keys(key_prefix or DEFAULT_KEY_PREFIX)
    conf_args = {"mode": mode, "connect": [connect], "lease_ms": lease_ms or LEASE_MS}
    link = _AgentLink(zenoh, _open_session(zenoh, conf_args, wait_s), keys, vehicle, connect, wait_s)
    try:
        link.find_orchestrator()
        body = link.fetch_config()
        pub, dispatch = link.open_step_channels(body.get("step_in_receiver", True))
        server = _start_agent(body, vehicle, pub, link.events)
        dispatch[0] = server.on_frame
        link.announce()
        log.info("agent %s ready (pid %d): serving steps", vehicle, os.getpid())
        return _serve_steps(server, link.events)
    except _StopServing as stop:
        if stop.code == EXIT_ORCHESTRATOR_LOST:
            log.warning("agent %s: the orchestrator's liveliness token disappeared; exiting", vehicle)
        return stop.code
    finally:
        link.close()


class _StepServer:
    """The hot path: decode, apply events, step, reply; one publish per step.

    ``on_frame`` runs in Zenoh's receiving thread, in zenoh-python's callback thread
    (``step_in_receiver`` false) or in the main thread; anything that ends the process is handed to
    the main thread through the queue as ("exit", code).
    """

    def __init__(self, agent, vehicle: str, pub, events: queue.SimpleQueue) -> None:
        self.agent, self.vehicle, self.pub, self.events = agent, vehicle, pub, events
        self.last_k: int | None = None
        self.stop_code: int | None = None
        self.served = 0
        self.busy_s = 0.0  # wall time spent serving steps [s]
        self.busy_cpu_s = 0.0  # CPU time of the serving thread spent serving steps [s]
        self.step_cpu_s = 0.0  # of which in the agent (apply_event, step, diagnostics) [s]
        self.cpu0 = time.process_time()  # the process's CPU (Zenoh's threads too) from here [s]
        self.failure = ""  # once set, every step is answered with it (the process stays up so the
        # ERROR frame reaches the orchestrator before the liveliness token goes) until STOP

    def on_frame(self, data: bytes) -> None:
        kind = data[0]
        if kind == STEP:
            t0 = time.perf_counter()
            c0 = time.thread_time()
            req = decode_step_request(data)
            if not self.failure and self.last_k is not None and req.k != self.last_k + 1:
                self.failure = f"step k={req.k} received after k={self.last_k} (expected k={self.last_k + 1})"
                log.error("agent %s: %s", self.vehicle, self.failure)
            if self.failure:
                self.pub.put(encode_control(ERROR, self.failure))
                return
            self.last_k = req.k
            agent = self.agent
            try:
                c1 = time.thread_time()
                for event in req.events:
                    agent.apply_event(event)
                command, outbox = agent.step(req.k, req.t, req.measurement, req.inbox)
                diag = tuple(map(float, agent.diagnostics()))
                self.step_cpu_s += time.thread_time() - c1
                if not isinstance(command, Command):
                    command = Command(*command)
                reply = StepReply(k=req.k, command=command, outbox=tuple(outbox), diagnostics=diag)
            except Exception as exc:
                log.error("agent %s failed at step %d:\n%s", self.vehicle, req.k, traceback.format_exc())
                self.failure = f"{type(exc).__name__}: {exc} (step {req.k})"
                self.pub.put(encode_control(ERROR, self.failure))
                return
            self.pub.put(encode_step_reply(reply))
            self.busy_s += time.perf_counter() - t0
            self.busy_cpu_s += time.thread_time() - c0
            self.served += 1
        elif kind == STOP:
            n = max(self.served, 1)
            log.info(
                "agent %s: stop received after step %s; %d steps served, %.1f us each (decode, "
                "step, encode, publish; wall time), %.1f us of the thread's CPU, of which %.1f us "
                "in the agent's step; the process's CPU %.1f us per step",
                self.vehicle,
                self.last_k,
                self.served,
                1e6 * self.busy_s / n,
                1e6 * self.busy_cpu_s / n,
                1e6 * self.step_cpu_s / n,
                1e6 * (time.process_time() - self.cpu0) / n,
            )
            self.stop_code = EXIT_ERROR if self.failure else EXIT_OK  # before BYE: the orchestrator
            self.events.put(("exit", self.stop_code))  # may vanish as soon as it has the BYE
            self.pub.put(encode_control(BYE))
        elif kind == KILL:
            log.warning("agent %s: kill requested; SIGKILL self", self.vehicle)
            os.kill(os.getpid(), signal.SIGKILL)
        else:
            log.warning("agent %s: unknown frame kind %#x ignored", self.vehicle, kind)


def main(args: argparse.Namespace) -> int:
    """The `auv-cosim agent` verb."""

    def on_term(signum, frame) -> None:  # SIGTERM: leave through the finally blocks
        raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, on_term)
    use_zenoh_runtime(AGENT_RUNTIME)  # before the first session (Zenoh reads it once per process)
    import zenoh  # heavy; loaded by an agent process alone (after ZENOH_RUNTIME is set)

    zenoh.init_log_from_env_or("error")  # RUST_LOG=debug shows Zenoh's own log
    try:
        return serve(
            args.vehicle,
            args.connect,
            mode=args.mode,
            key_prefix=args.key_prefix,
            wait_s=args.wait,
            lease_ms=args.lease_ms,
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
