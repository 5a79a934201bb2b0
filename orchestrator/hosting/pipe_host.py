"""``--agents processes --agent-link pipe``: spawned agent processes whose STEP frames and replies
travel over a socket pair per process (framing and the agent's side: orchestrator/hosting/pipe_link.py).

Everything else is :class:`ProcessHost`'s over Zenoh: the authenticated sessions, the config query,
the startup barrier (READY, liveliness tokens, matching), liveliness as fault detection. What the
pipe changes, per step: the orchestrator writes every group's frame to its socket (the same bytes
as the Zenoh path puts, from the same plan), then waits with ``poll`` over the sockets of the groups
still owed a reply, for at most the step timeout. A group fails, with the same policies as over
Zenoh, when its pipe closes (the process died: ``agent process exited/lost (its step pipe closed;
...)`` with the tail of its log), when its liveliness tokens go (a frozen process, after the lease:
checked whenever no reply came for a poll interval) or when the step timeout passes. STOP and KILL
go over the pipe too, in order with the steps; BYE comes back on it.

Why the pipe needs no credentials (docs/security.md): it has no name and no listener; each end is
held by the orchestrator and by the one child it was handed to (``pass_fds``; the sockets are not
inheritable otherwise), so a frame on it can only come from that process.
"""

from __future__ import annotations

import logging
import queue
import select
import socket
import subprocess
import time
from functools import partial
from typing import Any

from orchestrator.common import wait_exit
from orchestrator.hosting.busywait import spin
from orchestrator.hosting.collector import CONFLICT, DUPLICATE, TAKEN
from orchestrator.hosting.pipe_link import PipePublisher, recv_frame, step_socket_pair
from orchestrator.hosting.wire import BYE, STOP, FrameError, encode_control
from orchestrator.hosting.zenoh_hosts import ProcessHost

log = logging.getLogger(__name__)

PIPE_CLOSED = "its step pipe closed"
_POLL_S = 0.25  # how often, while a reply is owed, the liveliness events and the processes are looked at
_POLLIN = select.POLLIN | select.POLLHUP | select.POLLERR


class PipeProcessHost(ProcessHost):
    """ProcessHost with the step frames over one socket pair per agent process."""

    STEP_LINK = "pipe"

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._socks: dict[str, socket.socket] = {}  # gid -> the orchestrator's end
        self._child_ends: dict[str, socket.socket] = {}  # gid -> the child's end, until it is spawned
        self._pipes: dict[str, PipePublisher] = {}

    # -- spawning
    def _launch(self) -> None:
        for gid in self._spawned:
            mine, theirs = step_socket_pair(self.step_timeout_s)
            self._socks[gid], self._child_ends[gid] = mine, theirs
            self._pipes[gid] = PipePublisher(mine)
        try:
            super()._launch()
        finally:
            for end in self._child_ends.values():  # the children hold theirs now
                end.close()
            self._child_ends.clear()

    def _step_link(self, gid: str) -> tuple[list[str], tuple[int, ...]]:
        fd = self._child_ends[gid].fileno()
        busy_us = str(round(self.busy_wait_s * 1e6))  # the agent's wait for a request spins as long
        return ["--step-fd", str(fd), "--busy-wait-us", busy_us], (fd,)

    # -- steps
    def _plan(self, requests):
        (by_gid, sends), failures = super()._plan(requests)
        pipes = self._pipes
        sends = [(pipes[gid], members, None) for gid, (_, members, _) in zip(by_gid, sends, strict=True)]
        return (by_gid, sends), failures

    def _await_replies(self, k: int, by_gid: dict[str, list[str]], failures: dict[str, str]) -> None:
        """Read each group's reply from its pipe (poll over the pipes still owed one), until every
        group has replied or failed, or the step timeout."""
        collector, socks = self._collector, self._socks
        owed = {socks[gid].fileno(): gid for gid in by_gid}
        poller = select.poll()
        for fd in owed:
            poller.register(fd, _POLLIN)
        deadline = time.monotonic() + self.step_timeout_s
        busy, poll_now = self.busy_wait_s, partial(poller.poll, 0)
        while owed:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                for gid in owed.values():
                    collector.drop(gid)
                    for n in by_gid[gid]:
                        failures[n] = f"no reply within {self.step_timeout_s:g} s (step timeout)"
                break
            ready = (busy and spin(poll_now, busy)) or poller.poll(1000 * min(remaining, _POLL_S))
            if not ready:
                self._look_around(k, by_gid, owed, poller, failures)
                continue
            for fd, _ in ready:
                gid = owed[fd]
                reason = self._read_reply(gid, k)
                if reason is None:
                    continue  # not this step's reply: keep waiting
                del owed[fd]
                poller.unregister(fd)
                if reason:
                    collector.drop(gid)
                    failures.update(dict.fromkeys(by_gid[gid], reason))
        self._look_around(k, by_gid, owed, poller, failures)

    def _read_reply(self, gid: str, k: int) -> str | None:
        """One frame from ``gid``'s pipe: "" when it is this step's reply, None for another frame
        (logged), else why the group fails (the pipe closed, a malformed frame)."""
        try:
            data = recv_frame(self._socks[gid])
        except (OSError, FrameError) as exc:
            data, why = None, f"{type(exc).__name__}: {exc}"
        else:
            why = ""
        if data is None:
            return self._closed_reason(gid, why)
        got = self._collector.offer(gid, data)
        if got is TAKEN or got is CONFLICT:  # a conflict: exchange reports it as an integrity failure
            return ""
        if got is DUPLICATE:
            return None
        return self._late_frame(gid, k, data, self._zids.get(gid)) or None

    def _closed_reason(self, gid: str, why: str = "") -> str:
        proc = self.procs.get(gid)
        code = None
        if proc is not None:
            try:
                code = wait_exit(proc, 0.5)  # a dead child closes its end a moment before it is reaped
            except subprocess.TimeoutExpired:  # still running: it closed the pipe itself
                code = None
        how = PIPE_CLOSED + (f", {why}" if why else "") + (f", exit code {code}" if code is not None else "")
        return self._groups[gid].lost(how) + (self._tail(gid) if code is not None else "")

    def _look_around(self, k: int, by_gid, owed: dict[int, str], poller, failures: dict[str, str]) -> None:
        """The Zenoh side's news while replies are owed (liveliness tokens gone, links down: a frozen
        process, after the lease) and processes known dead; drains the events queue (a frame on a
        reply key over Zenoh is only logged or counted: the steps are on the pipes)."""
        events = self._events
        lost: dict[str, str] = {}
        while True:
            try:
                name, what, payload = events.get_nowait()
            except queue.Empty:
                break
            if what == "msg":  # logged or counted only: this step's replies come on the pipes
                self._late_frame(name, k, *payload)
                continue
            for gid, reason in self._losses(k, by_gid, name, what, payload):
                lost.setdefault(gid, reason)
        if owed:
            for gid, reason in self._dead_groups():
                lost.setdefault(gid, reason)
        for fd, gid in list(owed.items()):
            if gid in lost and self._collector.drop(gid):
                failures.update(dict.fromkeys(by_gid[gid], lost[gid]))
                del owed[fd]
                poller.unregister(fd)

    # -- shutdown
    def _send(self, gid: str, frame: bytes) -> None:
        pipe = self._pipes.get(gid)
        if pipe is not None:
            pipe.put(frame)

    def _shutdown_agents(self, timeout_s: float = 5.0) -> None:
        """STOP over every pipe, then wait for each process's BYE (or its pipe closing), up to
        ``timeout_s`` (one lease once a vehicle has failed)."""
        for gid in self._socks:
            self._send(gid, encode_control(STOP))
        if self._failed or self._lost:
            timeout_s = min(timeout_s, self.lease_ms / 1000)
        waiting = {
            s.fileno(): gid
            for gid, s in self._socks.items()
            if gid in self._groups and not all(n in self._failed for n in self._groups[gid].vehicles)
        }
        poller = select.poll()
        for fd in waiting:
            poller.register(fd, _POLLIN)
        deadline = time.monotonic() + timeout_s
        while waiting:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                log.warning(
                    "no goodbye over the step pipes of %s within %g s", ", ".join(waiting.values()), timeout_s
                )
                break
            for fd, _ in poller.poll(1000 * remaining):
                try:
                    data = recv_frame(self._socks[waiting[fd]])
                except (OSError, FrameError):
                    data = None
                if data is None or data[:1] == bytes((BYE,)):
                    del waiting[fd]
                    poller.unregister(fd)

    def _reap(self) -> None:
        try:
            super()._reap()
        finally:
            for s in self._socks.values():
                s.close()
            self._socks.clear()
            self._pipes.clear()
