"""`auv-cosim run --live [PORT]`: the run streamed to Foxglove / Lichtblick while it runs.

A :class:`LiveView` is an observer of the master loop (``run_scenario(observers=[...])``): the loop
calls it once per step with what it already has (y_k, the commands, the disturbances, the
diagnostics, the message records of the step). While a client subscribes that call appends the
step to a bounded queue; a worker thread takes the steps off the queue and logs them through
:class:`~orchestrator.runtime.foxglove_stream.FoxgloveStream` (the channels of an MCAP export) on a
``foxglove.Context`` served by the Foxglove SDK's WebSocket server, which also sends clients the
simulated time (the server's ``time`` capability).

No client, no cost: while no client subscribes to a channel the loop's call tests two attributes
(``want``: a client subscribes; ``feeding``: the loop was queueing) and returns, and the worker
sleeps on a condition without a timeout (it never wakes, so it never takes the GIL from the loop).
The SDK's server calls the view's listener when a client subscribes or unsubscribes (after it has
added or removed the client's sink); that wakes the worker, which asks the channels whether they
have a subscriber and sets ``want``. The loop's next call then takes, once, the state a client is
shown from out of what the run keeps anyway (:meth:`LiveView._memory`): the network's counts per
channel (the totals by outcome; the copies sent and not yet resolved, which are the links' messages
in flight) and its broadcast steps per source (the broadcasts of the last second), read on the
loop's thread between two steps; the leader's path the worker reads from the recorder's rows
(written once, never moved); the events and failures from the run's own lists. From the next step on
the loop queues its steps. At the run's end the same reading brings the state up to the last step
whether a client watched or not, so the last path and the totals are exact for any run length and
any moment a client joins.

Never stalling the run:

- the worker skips the messages of a step (a dropped frame, counted) when it is more than
  ``max_behind`` steps behind the loop, and the queue holds at most ``max_queue`` steps: a step that
  finds it full is dropped (counted), and the first step that finds room again takes the state from
  the run's memory, as a joining client does, so no record is missing from the totals and links;
- the SDK's server keeps a bounded backlog per client (``message_backlog_size``, ``--live-backlog``)
  and drops that client's oldest messages when it does not read, so a slow or vanished client costs
  a bounded amount of memory and never blocks the worker. The SDK does not say how many it dropped;
  it logs ``outbox for client ADDRESS full`` (at most once per 30 s in a process), which the live
  view counts (``outbox_full``) with the clients it names (``clients_behind``). The simulated time
  (one message per published step, which a viewer stamps what it receives with) goes on the SDK's
  control queue of the same size, which is never dropped from: a client more than the backlog's
  steps behind is disconnected by the SDK (with a status message saying so), not slowed down;
- every error in the worker is logged and ends the live view, never the run.

The run's files do not depend on the live view (it reads, never writes, what the loop hands it and
what the network and recorder keep).
"""

from __future__ import annotations

import logging
import math
import re
import threading
import time
from bisect import bisect_right
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from itertools import chain
from typing import Any

from orchestrator.runtime.foxglove_stream import (
    FoxgloveStream,
    layout_of,
    nanoseconds,
)
from orchestrator.runtime.netlog import MessageRecord

log = logging.getLogger(__name__)

DEFAULT_PORT = 8765
DEFAULT_HOST = "127.0.0.1"
IDLE_WAIT_S = 0.02  # the worker's poll interval when a client subscribes and the queue is empty
# how long close keeps the server up while a client still subscribes: the SDK drops what it has not
# yet sent a client when the server stops (it has no flush), so the run's end needs a moment
LINGER_S = 1.0
STOP_WAIT_S = 2.0  # the longest wait for the SDK server to stop once the linger is over [s]
# the messages the SDK's server queues per client, on each of its two queues: the data queue drops
# its oldest message when full; the control queue (the simulated time, one per published step) is
# never dropped from, and the server disconnects a client whose control queue is full
DEFAULT_BACKLOG = 1024
# the Foxglove SDK's notice (INFO, at most once per 30 s in a process) that it dropped the oldest
# queued messages of a client that does not read; how many it dropped it does not tell
SDK_OUTBOX_LOGGER = "foxglove.websocket.connected_client.send_lossy"
SDK_SERVER_LOGGER = "foxglove.websocket.server"  # logs "... handshake failed" for a refused client
SUBPROTOCOL_HINT = (
    "live view: a client's WebSocket handshake was refused. This server speaks the subprotocol "
    "foxglove.sdk.v1 (the Foxglove SDK's server, as foxglove_bridge 3.x): the Foxglove app, and "
    "Lichtblick from its releases that accept foxglove.sdk.v1 (after 1.21), connect; a client that "
    "offers only the older name foxglove.websocket.v1 (the same messages) is refused with HTTP 400"
)


class _HandshakeHint(logging.Handler):
    """Says once, on the first client the SDK's server refuses at the handshake, which subprotocol
    it speaks and which clients connect (the SDK's own line names neither)."""

    def __init__(self) -> None:
        super().__init__(logging.ERROR)
        self.said = False

    def emit(self, record: logging.LogRecord) -> None:
        if not self.said and "handshake failed" in record.getMessage():
            self.said = True
            log.warning(SUBPROTOCOL_HINT)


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


class _Listener:
    """The SDK server's listener: a subscription or an unsubscription wakes the live view's worker
    (the SDK calls it once the client's sink is added or removed)."""

    def __init__(self, view: LiveView):
        self.view = view

    def on_subscribe(self, client, channel) -> None:
        self.view._notify()

    def on_unsubscribe(self, client, channel) -> None:
        self.view._notify()


@dataclass(slots=True)
class _Resume:
    """The state after step k read from the run's memory: per channel (source, destination) its
    counts of each outcome (``StreamLayout.outcomes`` order), per source with a channel its distinct
    broadcast steps of the last second."""

    k: int
    t: float
    counts: dict[tuple[str, str], tuple[int, ...]]
    recent: dict[str, list[int]]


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
        backlog: int = DEFAULT_BACKLOG,
        wait_s: float = 0.0,
        linger_s: float = LINGER_S,
    ):
        import foxglove  # the Foxglove SDK (a native library): only for a live view

        if not 0 <= port <= 65535:
            raise LiveError(f"--live {port}: valid: a TCP port 0-65535 (0: any free port)")
        self.context = foxglove.Context()
        self.outbox = _OutboxNotices()
        self.changed = threading.Condition()  # notified by the listener, finish and close
        self.notices = 0  # under ``changed``: how many times it was notified
        self.want = False  # a client subscribes: set by the worker (and wait_for_client) only
        self.feeding = False  # the loop queues its steps: set by the loop's thread only
        self.stream: FoxgloveStream | None = None
        sdk_log = logging.getLogger(SDK_OUTBOX_LOGGER)
        sdk_log.addHandler(self.outbox)
        self.hint = _HandshakeHint()
        logging.getLogger(SDK_SERVER_LOGGER).addHandler(self.hint)
        if not sdk_log.isEnabledFor(logging.INFO):  # the SDK asks before it logs
            sdk_log.setLevel(logging.INFO)
        try:
            self.server = foxglove.start_server(
                name="auv-cosim",
                host=host,
                port=port,
                context=self.context,
                capabilities=[foxglove.Capability.Time],
                server_listener=_Listener(self),
                message_backlog_size=backlog,
            )
        except Exception as exc:  # the SDK raises its own error for a taken or bad address
            sdk_log.removeHandler(self.outbox)
            logging.getLogger(SDK_SERVER_LOGGER).removeHandler(self.hint)
            raise LiveError(f"--live {port} (host {host}): the Foxglove server did not start: {exc}") from exc
        self.host = host
        self.port = int(self.server.port)
        self.wait_s = wait_s
        self.linger_s = linger_s
        self.max_queue = max_queue
        self.max_behind = max_behind
        self.queue: deque = deque()
        self.published = 0  # steps sent to the subscribed clients
        self.skipped = 0  # dropped frames: steps not sent because the worker was behind
        self.dropped = 0  # dropped frames: steps the loop could not queue (queue full)
        self.steps_done = 0  # the run's steps (at its end)
        self.wakes = 0  # the worker's turns (a turn each time it is notified or, with a client, every 20 ms)
        self.worker: threading.Thread | None = None
        self.done = threading.Event()
        self.failed: str | None = None
        self.events: Sequence[Any] = ()
        self.failures: Sequence[Mapping[str, Any]] = ()
        self.network = None
        self.recorder = None
        self.outcome_names: tuple[str, ...] = ()
        self.summary: Mapping[str, Any] | None = None
        self.tail_records: list[MessageRecord] = []  # the messages of the step a stopped run ended in
        self.widths: dict[str, int] = {}
        self.nans: dict[str, tuple[float, ...]] = {}
        self.events_seen = 0
        self.leader = ""
        self.closed = False

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host  # an IPv6 address, bracketed (RFC 3986)
        return f"ws://{host}:{self.port}"

    # ------------------------------------------------------------------ the master's calls

    def start(
        self,
        scenario,
        diagnostics: Mapping[str, Sequence[str]],
        events: Sequence[Any],
        failures: Sequence,
        *,
        network=None,
        recorder=None,
    ) -> None:
        """The run's vehicles and diagnostic names; ``events`` the schedule's applied-events list
        and ``failures`` the run's failure list (both read as they grow, never written); the run's
        network and recorder, read when a client joins and at the end (without them a client that
        joins late gets the totals, links and path only from its joining on)."""
        try:
            layout = layout_of(scenario, diagnostics)
            self.widths = {n: len(layout.diagnostics[n]) for n in layout.vehicles}
            self.nans = {n: (math.nan,) * w for n, w in self.widths.items()}
            self.events = events
            self.failures = failures
            self.network = network
            self.recorder = recorder
            self.outcome_names = layout.outcomes  # the network model's, as its per-channel counts have them
            self.stream = FoxgloveStream(self.context, layout)
            self.leader = self.stream.leader
            if self.wait_s > 0:
                self.wait_for_client(self.wait_s)
            self.feeding = self.want  # a client from before the first step: the state is the initial one
            self.worker = threading.Thread(target=self._work, name="auv-cosim-live", daemon=True)
            self.worker.start()
        except Exception as exc:  # the live view ends; the run goes on
            self._stop_on(exc)

    def __call__(self, k: int, t: float, y, commands, disturbances, diagnostics, records) -> None:
        """One step of the loop: with no client subscribed, two attribute tests (``feeding`` is
        cleared on the first step after the last client left); else the step queued for the worker
        (module docstring)."""
        if self.want:
            self._feed(k, t, y, commands, disturbances, diagnostics, records)
        elif self.feeding:
            self.feeding = False

    def _feed(self, k: int, t: float, y, commands, disturbances, diagnostics, records) -> None:
        queue = self.queue
        if len(queue) >= self.max_queue:
            self.dropped += 1
            self.feeding = False  # the first step that finds room takes the state from the run's memory
        elif self.feeding:
            queue.append((k, t, y, commands, disturbances, diagnostics, records))
        else:
            queue.append(self._memory(k, t))
            self.feeding = True
            self._notify()

    def records_after_last_step(self, records: Sequence[MessageRecord]) -> None:
        """The messages of the step a stopped run ended in (no row): sent with its events at the end."""
        self.tail_records = list(records)

    def finish(self, summary: Mapping[str, Any] | None) -> None:
        """After the run: the state brought up to the run's last step from its memory, the worker
        lets it send what is queued and the run's end, then stops."""
        self.summary = summary
        self.steps_done = int((summary or {}).get("step") or 0)
        if self.stream is not None and self.failed is None and self.steps_done > 0:
            k = self.steps_done - 1
            self.queue.append(self._memory(k, k * self.stream.layout.step))
        self.done.set()
        self._notify()
        if self.worker is not None:
            self.worker.join(timeout=30)
            if self.worker.is_alive():
                log.warning("live view: the worker did not finish within 30 s")

    def close(self) -> None:
        """Stop the server; while a client still subscribes, after up to ``linger_s`` (or until it
        leaves) so that the SDK sends it the run's end. Idempotent."""
        if self.closed:
            return
        self.closed = True
        self.done.set()
        self._notify()
        if self.want:
            self.wait_until(lambda: not self._ask(), self.linger_s)
        # the SDK's stop waits for every client's socket to drain: a viewer that stopped reading
        # (frozen, suspended) would hold the run's exit without end, so it is waited for a bounded time
        stopper = threading.Thread(target=self._stop_server, name="live-stop", daemon=True)
        stopper.start()
        stopper.join(STOP_WAIT_S)
        if stopper.is_alive():
            log.warning(
                "live view: the server did not stop within %g s (a client that stopped reading); "
                "the run ends without waiting for it",
                STOP_WAIT_S,
            )
        logging.getLogger(SDK_OUTBOX_LOGGER).removeHandler(self.outbox)
        logging.getLogger(SDK_SERVER_LOGGER).removeHandler(self.hint)

    def _stop_server(self) -> None:
        try:
            self.server.stop()
        except Exception:
            log.warning("live view: error while stopping the server", exc_info=True)

    def stats(self) -> dict[str, Any]:
        """Steps sent, idle (no client: not sent), skipped (behind) and dropped (queue full); the
        clients the SDK's server dropped messages of (its outbox-full notices: ``outbox_full``, the
        notices; ``clients_behind``, the client addresses they named), and why the view stopped
        early (if it did)."""
        out: dict[str, Any] = {
            "published": self.published,
            "idle": max(0, self.steps_done - self.published - self.skipped - self.dropped),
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

    def wait_for_client(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` for a client to subscribe to a channel (woken by the SDK's
        listener, no polling); whether one did."""
        log.info("live view: waiting up to %g s for a client to subscribe at %s", timeout_s, self.url)
        found = self.wait_until(self._ask, timeout_s)
        if found:
            self.want = True
        else:
            log.warning("live view: no client subscribed within %g s; the run goes on", timeout_s)
        return found

    def wait_until(self, predicate, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` until ``predicate()`` holds, asking it again at each notice (a
        client subscribed or unsubscribed, the worker saw a client come or go, the run ended);
        whether it held. The predicate is asked without the lock (it may ask the SDK, whose thread
        takes the lock to notify)."""
        end = time.monotonic() + timeout_s
        while True:
            with self.changed:
                seen = self.notices
            if predicate():
                return True
            left = end - time.monotonic()
            if left <= 0:
                return False
            with self.changed:
                if self.notices == seen:
                    self.changed.wait(left)

    # ------------------------------------------------------------------ the run's memory

    def _memory(self, k: int, t: float) -> _Resume:
        """The counts and broadcast steps the network keeps, as they stand after step k (on the
        loop's thread, between two steps; a few dozen integers and one slice per source)."""
        net = self.network
        if net is None:
            return _Resume(k, t, {}, {})
        names = self.outcome_names
        counts = {ch: tuple(getattr(c, f) for f in names) for ch, c in net.per_channel.items()}
        window = self.stream.window
        recent = {}
        for src in {s for s, _ in counts}:
            steps = net.broadcasts[src]
            recent[src] = sorted(set(steps[bisect_right(steps, k - window) :]))
        return _Resume(k, t, counts, recent)

    def _resume(self, item: _Resume) -> None:
        """The stream's state after step ``item.k`` (on the worker): the events and failures up to
        it at their own steps, the totals, links in flight and broadcasts from ``item``, the
        leader's path from the recorder's rows up to it."""
        stream = self.stream
        k = item.k
        self._note_up_to(k)
        if self.network is None:
            return
        names = self.outcome_names
        totals = dict.fromkeys(names, 0)
        in_flight: dict[frozenset, int] = {}
        for (src, dst), c in item.counts.items():
            for f, v in zip(names, c, strict=True):
                totals[f] += v
            key = stream.pairs.get((src, dst))
            if key is not None:
                in_flight[key] = in_flight.get(key, 0) + c[0] - sum(c[1:])
        outcomes = {f: v for f, v in totals.items() if v or f in ("sent", "delivered")}
        stream.resume(k, item.t, outcomes, in_flight, item.recent, self._path(k))

    def _path(self, k: int) -> list[tuple[float, float, float]]:
        """The leader's path after step k from the recorder's rows 0..k (every ``path_stride``-th,
        the finite points), as the stream keeps it step by step."""
        rec, stream = self.recorder, self.stream
        if rec is None:
            return list(stream.path)
        names = stream.names[self.leader]
        ref = stream.ref_index[self.leader] or (0, 1, 2)
        cols = [rec.index[f"{self.leader}.{names[i]}"] for i in ref]
        rows = rec.data[: min(k + 1, rec.rows, rec.data.shape[0]) : stream.path_stride][:, cols]
        return [p for p in map(tuple, rows.tolist()) if all(map(math.isfinite, p))]

    def _note_up_to(self, k: int) -> None:
        """The events and failures up to step k not yet handed to the stream, each at its step."""
        stream = self.stream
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

    # ------------------------------------------------------------------ the worker

    def _notify(self) -> None:
        with self.changed:
            self.notices += 1
            self.changed.notify_all()

    def _ask(self) -> bool:
        """Whether a client subscribes to one of the stream's channels (the SDK's answer)."""
        return self.stream is not None and any(c.has_sinks() for c in self.stream.channels())

    def _work(self) -> None:
        """Take the queued items off in order. While no client subscribes (and the queue is empty)
        sleep until notified: a subscription, the run's end; while one does, look at the queue
        every 20 ms when it is empty."""
        try:
            queue = self.queue
            seen = -1
            while True:
                with self.changed:
                    if self.notices == seen:
                        self.changed.wait(IDLE_WAIT_S if self.want else None)
                    seen = self.notices
                self.wakes += 1
                want = self.failed is None and self._ask()
                if want != self.want:
                    with self.changed:  # for wait_until; not a notice to itself unless one came meanwhile
                        unseen = self.notices != seen
                        self.want = want
                        self.notices += 1
                        seen = self.notices - 1 if unseen else self.notices
                        self.changed.notify_all()
                while queue:
                    self._process(queue.popleft())
                if self.done.is_set() and not queue:
                    break
            if self.summary is not None and not self.summary.get("completed"):  # stopped inside a step:
                self._note_up_to(int(self.summary.get("step") or 0))  # its events, failures and messages
                self.stream.records(self.tail_records)
            self.stream.finish(self.summary)
        except Exception as exc:  # the live view ends; the run goes on
            self._stop_on(exc)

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

    def _process(self, item) -> None:
        """One queued item into the stream: the state from the run's memory (a client joined, or the
        run's end), or one step, published while a client subscribes and the worker is not too far
        behind, else kept as state only."""
        if isinstance(item, _Resume):
            self._resume(item)
            return
        stream = self.stream
        k, t, y, commands, dist, diagnostics, records = item
        events = self._new_events(k)
        publish = self.want and len(self.queue) <= self.max_behind
        blocks = {
            n: self._block(n, y, commands, dist, diagnostics)
            for n in (self.widths if publish else (self.leader,) if stream.wants_path(k) else ())
        }
        if publish:  # the clock first: a viewer stamps what it receives with the server's last time
            # (the SDK sends the time on its control queue, messages on the data queue: sent first,
            # the step's time usually leads its messages; the order is not guaranteed)
            self.server.broadcast_time(nanoseconds(t))
        stream.step(k, t, blocks, records, events, self.failures, publish=publish)
        if publish:
            self.published += 1
        elif self.want:
            self.skipped += 1

    def _stop_on(self, exc: Exception) -> None:
        self.failed = f"{type(exc).__name__}: {exc}"
        log.error("live view stopped: %s", self.failed, exc_info=True)
        self.max_queue = 0  # the loop's calls drop from now on
        self.want = False
        self.queue.clear()
