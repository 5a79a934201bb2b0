"""`auv-cosim run --live [PORT]`: the run streamed to Foxglove / Lichtblick while it runs.

A :class:`LiveView` is an observer of the master loop (``run_scenario(observers=[...])``): the loop
calls it once per step with what it already has (y_k, the commands, the disturbances, the
diagnostics, the message records of the step). That call only appends to a bounded queue; a worker
thread takes the steps off the queue and logs them through
:class:`~orchestrator.runtime.foxglove_stream.FoxgloveStream` (the channels of an MCAP export) on a
``foxglove.Context`` served by the Foxglove SDK's WebSocket server, which also sends clients the
simulated time (the server's ``time`` capability).

Never stalling the run:

- while no client subscribes to a channel (the SDK tells whether a channel has a subscriber; the
  worker asks every 50 ms) the loop's call queues only the step's message records as plain tuples
  and, every ``path_stride`` steps, the leader's block: objects the garbage collector stops
  tracking, so holding them adds no collections. The worker wakes every 50 ms and takes that batch
  into the stream's state without encoding anything (the totals by outcome, the links in flight,
  the broadcast counts, the leader's path; the events and failures it reads from the run's own
  lists), so that a client that subscribes later gets all of it;
- the worker skips the messages of a step (a dropped frame, counted) when it is more than
  ``max_behind`` steps behind the loop, and the queue holds at most ``max_queue`` steps: a step that
  finds it full is dropped (counted, and its message records are then missing from the live link
  colours and totals);
- the SDK's server keeps a bounded backlog per client (``message_backlog_size``) and drops that
  client's oldest messages when it does not read, so a slow or vanished client costs a bounded
  amount of memory and never blocks the worker. The SDK does not say how many it dropped; it logs
  ``outbox for client ADDRESS full`` (at most once per 30 s in a process), which the live view
  counts (``outbox_full``) with the clients it names (``clients_behind``);
- every error in the worker is logged and ends the live view, never the run.

The run's files do not depend on the live view (it reads, never writes, what the loop hands it).
"""

from __future__ import annotations

import logging
import math
import re
import threading
import time
from collections import deque
from collections.abc import Mapping, Sequence
from itertools import chain
from typing import Any

from orchestrator.runtime.foxglove_stream import FoxgloveStream, layout_of, nanoseconds

log = logging.getLogger(__name__)

DEFAULT_PORT = 8765
DEFAULT_HOST = "127.0.0.1"
IDLE_WAIT_S = 0.02  # the worker's poll interval when the queue is empty
SUBSCRIPTION_CHECK_S = 0.05  # how often the worker asks the SDK whether a client subscribes
CHECK_EVERY = 16  # steps between two looks at the clock for that
# the Foxglove SDK's notice (INFO, at most once per 30 s in a process) that it dropped the oldest
# queued messages of a client that does not read; how many it dropped it does not tell
SDK_OUTBOX_LOGGER = "foxglove.websocket.connected_client.send_lossy"
SDK_OUTBOX_FULL = re.compile(r"outbox for client (\S+) full")


class LiveError(ValueError):
    """The live view could not start (the address is taken, a bad port); the message says why."""


class _OutboxNotices(logging.Handler):
    """Counts the SDK's outbox-full notices, and the clients they name."""

    def __init__(self) -> None:
        super().__init__(logging.INFO)
        self.notices = 0
        self.clients: set[str] = set()

    def emit(self, record: logging.LogRecord) -> None:
        found = SDK_OUTBOX_FULL.search(record.getMessage())
        if found:
            self.notices += 1
            self.clients.add(found.group(1))


class LiveView:
    """The Foxglove WebSocket server and the worker that feeds it; an observer of one run.

    Started by the constructor (so a taken port is refused before the run starts); ``start`` is
    called by the master once the agents are up (with ``wait_s`` > 0 it then waits up to that long
    for a client to subscribe to a channel, so that a viewer sees the run from its first step), the
    instance is called once per step, ``finish`` after the run's files are written; ``close``
    stops the server (idempotent)."""

    def __init__(
        self,
        port: int = DEFAULT_PORT,
        host: str = DEFAULT_HOST,
        *,
        max_queue: int = 4096,
        max_behind: int = 64,
        backlog: int = 1024,
        wait_s: float = 0.0,
    ):
        import foxglove  # the Foxglove SDK (a native library): only for a live view

        if not 0 <= port <= 65535:
            raise LiveError(f"--live {port}: valid: a TCP port 0-65535 (0: any free port)")
        self.context = foxglove.Context()
        self.outbox = _OutboxNotices()
        sdk_log = logging.getLogger(SDK_OUTBOX_LOGGER)
        sdk_log.addHandler(self.outbox)
        if not sdk_log.isEnabledFor(logging.INFO):  # the SDK asks before it logs
            sdk_log.setLevel(logging.INFO)
        try:
            self.server = foxglove.start_server(
                name="auv-cosim",
                host=host,
                port=port,
                context=self.context,
                capabilities=[foxglove.Capability.Time],
                message_backlog_size=backlog,
            )
        except Exception as exc:  # the SDK raises its own error for a taken or bad address
            sdk_log.removeHandler(self.outbox)
            raise LiveError(f"--live {port} (host {host}): the Foxglove server did not start: {exc}") from exc
        self.host = host
        self.port = int(self.server.port)
        self.wait_s = wait_s
        self.max_queue = max_queue
        self.max_behind = max_behind
        self.queue: deque = deque()
        self.published = 0  # steps sent to the subscribed clients
        self.idle = 0  # steps with no client subscribed (nothing to send)
        self.skipped = 0  # dropped frames: steps not sent because the worker was behind
        self.dropped = 0  # dropped frames: steps the loop could not queue (queue full)
        self.stream: FoxgloveStream | None = None
        self.worker: threading.Thread | None = None
        self.done = threading.Event()
        self.failed: str | None = None
        self.events: Sequence[Any] = ()
        self.failures: Sequence[Mapping[str, Any]] = ()
        self.summary: Mapping[str, Any] | None = None
        self.widths: dict[str, int] = {}
        self.nans: dict[str, tuple[float, ...]] = {}
        self.subscribed = False
        self.next_check = 0.0
        self.events_seen = 0
        self.leader = ""
        self.path_stride = 1
        self.calls = CHECK_EVERY  # the first call asks the SDK
        self.closed = False

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    # ------------------------------------------------------------------ the master's calls

    def start(
        self, scenario, diagnostics: Mapping[str, Sequence[str]], events: Sequence[Any], failures: Sequence
    ) -> None:
        """The run's vehicles and diagnostic names; ``events`` the schedule's applied-events list
        and ``failures`` the run's failure list (both read as they grow, never written)."""
        try:
            layout = layout_of(scenario, diagnostics)
            self.widths = {n: len(layout.diagnostics[n]) for n in layout.vehicles}
            self.nans = {n: (math.nan,) * w for n, w in self.widths.items()}
            self.events = events
            self.failures = failures
            self.stream = FoxgloveStream(self.context, layout)
            self.leader = self.stream.leader
            self.path_stride = self.stream.path_stride
            if self.wait_s > 0:
                self._wait_for_client()
            self.worker = threading.Thread(target=self._work, name="auv-cosim-live", daemon=True)
            self.worker.start()
        except Exception as exc:  # the live view ends; the run goes on
            self._stop_on(exc)

    def __call__(self, k: int, t: float, y, commands, disturbances, diagnostics, records) -> None:
        """One step of the loop, queued for the worker (or dropped, counted, when the queue is full).

        While a client subscribes: the step's references. While none does: only what a later
        client needs, in objects the garbage collector stops tracking (tuples of numbers and
        strings), so that holding them until the worker's next batch adds no collections: the
        message records as plain tuples and, every ``path_stride`` steps, the leader's block (for
        the path). The events and failures the worker reads from the run's own lists."""
        if len(self.queue) >= self.max_queue:
            self.dropped += 1
        elif self.subscribed:
            self.queue.append((k, t, y, commands, disturbances, diagnostics, records))
        else:
            leader = self.leader
            block = (
                self._block(leader, y, commands, disturbances, diagnostics)
                if k % self.path_stride == 0
                else None
            )
            self.queue.append((k, t, tuple(map(tuple, records)), block))

    def finish(self, summary: Mapping[str, Any] | None) -> None:
        """After the run: let the worker send what is queued and the run's end, then stop it."""
        self.summary = summary
        self.done.set()
        if self.worker is not None:
            self.worker.join(timeout=30)
            if self.worker.is_alive():
                log.warning("live view: the worker did not finish within 30 s")

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        self.done.set()
        try:
            self.server.stop()
        except Exception:
            log.warning("live view: error while stopping the server", exc_info=True)
        logging.getLogger(SDK_OUTBOX_LOGGER).removeHandler(self.outbox)

    def stats(self) -> dict[str, Any]:
        """Steps sent, idle (no client), skipped (behind) and dropped (queue full); the clients the
        SDK's server dropped messages of (its outbox-full notices: ``outbox_full``, the notices;
        ``clients_behind``, the client addresses they named), and why the view stopped early (if
        it did)."""
        out: dict[str, Any] = {
            "published": self.published,
            "idle": self.idle,
            "skipped": self.skipped,
            "dropped": self.dropped,
            "outbox_full": self.outbox.notices,
            "clients_behind": sorted(self.outbox.clients),
        }
        if self.failed:
            out["failed"] = self.failed
        return out

    def report(self) -> str:
        """The line the run prints at its end."""
        s = self.stats()
        text = f"live: steps {s['published']} published, {s['idle']} idle, {s['skipped']} skipped, "
        text += f"{s['dropped']} dropped (idle: no client subscribed)"
        if s["clients_behind"]:
            text += (
                f"; the server dropped queued messages of {len(s['clients_behind'])} client(s) that did not "
                f"read ({', '.join(s['clients_behind'])}; the SDK does not count them)"
            )
        if self.failed:
            text += f"; the live view stopped: {self.failed}"
        return text

    def _wait_for_client(self) -> None:
        end = time.monotonic() + self.wait_s
        log.info("live view: waiting up to %g s for a client to subscribe at %s", self.wait_s, self.url)
        while not self._ask():
            if time.monotonic() >= end:
                log.warning("live view: no client subscribed within %g s; the run starts", self.wait_s)
                return
            self.done.wait(IDLE_WAIT_S)

    # ------------------------------------------------------------------ the worker

    def _subscribed(self) -> bool:
        """Whether a client subscribes to a channel: asked of the SDK at most every 50 ms, and the
        clock read every ``CHECK_EVERY`` calls only (reading it costs microseconds on some hosts)."""
        self.calls += 1
        if self.calls >= CHECK_EVERY:
            self.calls = 0
            now = time.monotonic()
            if now >= self.next_check:
                self.next_check = now + SUBSCRIPTION_CHECK_S
                self._ask()
        return self.subscribed

    def _ask(self) -> bool:
        self.subscribed = any(c.has_sinks() for c in self.stream.channels())
        return self.subscribed

    def _work(self) -> None:
        """Take the queued steps off in order. While a client subscribes, step by step as they come
        (every 20 ms when the queue is empty); while none does, every 50 ms the batch the loop
        queued meanwhile, then sleep (each wake-up takes the GIL from the loop's thread)."""
        try:
            queue = self.queue
            while True:
                if queue and self.subscribed:
                    self._process(queue.popleft())
                    continue
                n = len(queue)  # no client: what is queued now, not what the loop adds meanwhile
                while n > 0:
                    if len(queue[0]) == 4:  # queued while no client subscribed
                        n -= self._take(queue, n)
                    else:
                        self._process(queue.popleft())
                        n -= 1
                if self.done.is_set() and not queue:
                    break
                self.done.wait(IDLE_WAIT_S if self.subscribed else SUBSCRIPTION_CHECK_S)
                self._ask()
            self.stream.finish(self.summary)
        except Exception as exc:  # the live view ends; the run goes on
            self._stop_on(exc)

    def _take(self, queue: deque, n: int) -> int:
        """The run of steps (at most n) at the head of the queue that were queued while no client
        subscribed, kept at once; returns how many."""
        batch = []
        while queue and len(batch) < n and len(queue[0]) == 4:
            batch.append(queue.popleft())
        self._keep(batch)
        return len(batch)

    def _keep(self, batch: list[tuple]) -> None:
        """Steps queued while no client subscribed into the stream's state: their records and the
        leader's path at once (:meth:`FoxgloveStream.keep`), the events and failures up to the last
        of them at their own steps (they change only which links are up)."""
        stream = self.stream
        k = batch[-1][0]
        stream.keep(batch)
        self.idle += len(batch)
        failures = self.failures
        if len(self.events) == self.events_seen and len(failures) == stream.failures_seen:
            return
        events = self._new_events(k)
        marks = {e["step"] for e in events}
        marks |= {f["step"] for f in failures[stream.failures_seen :] if 0 <= (f.get("step") or 0) <= k}
        for s in sorted(marks):
            stream.note(s, [e for e in events if e["step"] == s], failures)
        if len(failures) > stream.failures_seen:  # those of the startup (no step)
            stream.note(k, (), failures)

    def _new_events(self, k: int) -> list[dict[str, Any]]:
        """The schedule's events applied up to step k not yet handed to the stream."""
        events = []
        applied = self.events
        while len(applied) > self.events_seen and applied[self.events_seen].step <= k:
            ev = applied[self.events_seen]
            events.append({"step": ev.step, "time": ev.t, "kind": ev.kind, **ev.data})
            self.events_seen += 1
        return events

    def _block(self, n: str, y, commands, dist, diagnostics) -> tuple[float, ...]:
        diag = diagnostics.get(n)
        if diag is None or len(diag) != self.widths[n]:
            diag = self.nans[n]
        return tuple(map(float, chain(y[n], commands[n], dist[n], diag)))

    def _process(self, item: tuple) -> None:
        """One step into the stream: published when a client subscribes and the worker is not too
        far behind, else kept as state only; a step queued while no client subscribed (four
        values: k, t, its records, the leader's block or None) as :meth:`_keep` takes it."""
        if len(item) == 4:  # queued while no client subscribed
            self._keep([item])
            return
        stream = self.stream
        subscribed = self._subscribed()
        k, t, y, commands, dist, diagnostics, records = item
        events = self._new_events(k)
        publish = subscribed and len(self.queue) <= self.max_behind
        blocks = {
            n: self._block(n, y, commands, dist, diagnostics)
            for n in (self.widths if publish else (self.leader,) if stream.wants_path(k) else ())
        }
        stream.step(k, t, blocks, records, events, self.failures, publish=publish)
        if publish:
            self.server.broadcast_time(nanoseconds(t))
            self.published += 1
        elif subscribed:
            self.skipped += 1
        else:
            self.idle += 1

    def _stop_on(self, exc: Exception) -> None:
        self.failed = f"{type(exc).__name__}: {exc}"
        log.error("live view stopped: %s", self.failed, exc_info=True)
        self.max_queue = 0  # the loop's calls drop from now on
        self.queue.clear()
