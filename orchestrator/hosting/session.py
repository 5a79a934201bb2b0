"""The Zenoh sessions of a run: their config, the link lease, Zenoh's runtime threads, a free port.

Every session has explicit endpoints and no scouting (multicast and gossip off), so a run reaches
only the endpoints it is given. zenoh is imported only where a config is built: a run with its
agents in-process never loads it.

Threads (measured in docs/multi-host.md, "Where the time goes"): unless the user has set
``ZENOH_RUNTIME``, the orchestrator runs Zenoh's runtimes on 2 worker threads and each agent process
on 1 (:data:`ORCHESTRATOR_RUNTIME`, :data:`AGENT_RUNTIME`).
"""

from __future__ import annotations

import json
import logging
import os
import socket
import threading
from collections.abc import Iterable, Sequence
from typing import Any

log = logging.getLogger(__name__)

LEASE_MS = 1000
"""transport/link/tx/lease [ms]: a frozen peer is declared gone after about this long."""


def session_config(
    *,
    mode: str,
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    lease_ms: int = LEASE_MS,
    connect_timeout_ms: int | None = None,
    auth: Any = None,
) -> Any:
    """A ``zenoh.Config`` with explicit endpoints and no scouting (multicast and gossip off).

    mode: "peer" | "client" | "router". ``listen``/``connect``: Zenoh endpoints such as
    ``tcp/127.0.0.1:7447``. ``lease_ms`` [ms]: how long a silent link lives (``transport/link/tx/lease``).
    auth: an ``orchestrator.hosting.credentials.Auth`` (its Zenoh config file, if any, is the base;
    its settings go over everything else), or None.
    """
    import zenoh  # heavy and needed only with agent processes: in-process runs never load it

    if mode not in ("peer", "client", "router"):
        raise ValueError(f"Zenoh mode {mode!r} is not valid (valid: peer, client, router)")
    base = getattr(auth, "config_file", None)
    conf = zenoh.Config.from_file(base) if base else zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    conf.insert_json5("transport/link/tx/lease", str(int(lease_ms)))
    # A link whose queue stays full (a peer that does not read) is closed after a tenth of a lease
    # instead of Zenoh's 5 s: blocked that long, a session's runtime sent no keep-alives to its other
    # links. Half a lease leaves too little margin on a loaded machine (the agents' leases expired in
    # one of several runs of tests/test_attacks.py's passive subscriber). A
    # lock-step peer of the run never fills its queue: one frame per step is outstanding at most.
    conf.insert_json5(
        "transport/link/tx/queue/congestion_control/block/wait_before_close", str(int(lease_ms) * 100)
    )
    if connect_timeout_ms is not None:
        conf.insert_json5("connect/timeout_ms", str(int(connect_timeout_ms)))
    if auth is not None:
        auth.apply(conf)
    return conf


ENDPOINT_PROTOCOLS = ("tcp", "udp", "quic", "tls", "ws", "unixsock-stream")
"""The Zenoh link protocols a run's endpoints may use."""


def endpoint_problem(endpoint: str) -> str | None:
    """Why ``endpoint`` is not a Zenoh endpoint a run can use, or None: a protocol other than
    ENDPOINT_PROTOCOLS, or a form Zenoh refuses (``<protocol>/<address>``)."""
    import zenoh  # heavy and needed only with agent processes

    valid = (
        f"valid: <protocol>/<address>, the protocol one of {', '.join(ENDPOINT_PROTOCOLS)}, "
        "e.g. tcp/192.168.1.10:7447"
    )
    try:
        if endpoint.partition("/")[0] in ENDPOINT_PROTOCOLS:
            zenoh.Config().insert_json5("connect/endpoints", json.dumps([endpoint]))  # Zenoh's parser
            return None
    except zenoh.ZError:
        pass
    return f"endpoint {endpoint!r} is not a Zenoh endpoint ({valid})"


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


def undeclare_all(entities: Iterable[Any], logger: logging.Logger) -> None:
    """Undeclare each Zenoh entity (subscriber, publisher, queryable, token) in the given order; one
    that fails is logged at debug level on ``logger`` and the others are still undeclared."""
    for entity in entities:
        try:
            entity.undeclare()
        except Exception as exc:
            logger.debug("undeclare failed: %s", exc)


def close_session(session: Any, timeout_s: float, logger: logging.Logger) -> bool:
    """Close a Zenoh session, waiting for it at most ``timeout_s``; True if it closed cleanly.

    A close normally takes milliseconds; over a lost link Zenoh's own close may take up to 10 s and
    then fail ("close operation timed out"). Past ``timeout_s`` the close goes on in a daemon thread
    and the caller moves on (one log line, no traceback).
    """
    done = threading.Event()
    failed: list[BaseException] = []

    def run() -> None:
        try:
            session.close()
        except Exception as exc:
            failed.append(exc)
        finally:
            done.set()

    threading.Thread(target=run, name="zenoh-session-close", daemon=True).start()
    if not done.wait(timeout_s):
        logger.warning("the Zenoh session did not close within %g s (a lost link?); not waiting", timeout_s)
        return False
    if failed:
        logger.warning("closing the Zenoh session failed: %s", failed[0])
        return False
    return True
