"""The orchestrator's collector of one step's GROUP_REPLY frames (see orchestrator/hosting/zenoh_hosts.py)."""

from __future__ import annotations

import queue
import threading
import time

from orchestrator.hosting.wire import FRAME_K, GROUP_HEAD, GROUP_REPLY

_MIN = GROUP_HEAD.size

TAKEN, DUPLICATE, CONFLICT, OTHER = "taken", "duplicate", "conflict", ""
"""What :meth:`ReplyCollector.offer` did with a frame: took it, saw it again (the same bytes),
found a second, different reply of the same group and step (an integrity failure), or left it to
the caller (another kind of frame, a frame too short to be a group reply, another step's reply)."""


class ReplyCollector:
    """Gathers the GROUP_REPLY frames of one step in Zenoh's callback threads and wakes the waiting
    orchestrator once, when the last one is in (one thread hand-off per step, not one per group),
    if it waits blocked (``block``); an orchestrator that busy-waits sees ``done`` instead.

    It keeps the last reply frame of each group: a second reply of that group for the same step is a
    duplicate when its bytes are the same, else a conflict (never "first wins")."""

    def __init__(self, events: queue.SimpleQueue) -> None:
        self._lock = threading.Lock()
        self._events = events
        self._k = -1
        self._expect: set[str] = set()
        self._frames: dict[str, bytes] = {}
        self._last: dict[str, tuple[int, bytes]] = {}  # gid -> (k, frame) of its last reply taken
        self.conflicts: list[tuple[str, int]] = []  # (gid, k) of each conflicting reply seen
        self.arrivals: dict[str, float] = {}  # gid -> time.perf_counter() when its frame came in
        self._blocked = False  # the orchestrator waits on the events queue: the last reply wakes it

    def arm(self, k: int, gids) -> None:
        with self._lock:
            self._k, self._expect, self._frames, self.arrivals = k, set(gids), {}, {}
            self._blocked = False

    def block(self) -> bool:
        """Whether a reply is still owed; if so, the last one to come puts the wake-up on the events
        queue (the caller then waits there): asked under the lock that ``offer`` takes, so no last
        reply falls between the test and the wait."""
        with self._lock:
            self._blocked = bool(self._expect)
            return self._blocked

    def offer(self, gid: str, data: bytes) -> str:
        """Take a frame if it is an expected GROUP_REPLY of the current step (callback thread)."""
        if len(data) < _MIN or data[0] != GROUP_REPLY:
            return OTHER
        now = time.perf_counter()
        k = FRAME_K.unpack_from(data, 2)[0]
        with self._lock:
            last = self._last.get(gid)
            if last is not None and last[0] == k:
                if last[1] == data:
                    return DUPLICATE
                conflict = True
            else:
                conflict = False
                if gid not in self._expect or k != self._k:
                    return OTHER
                self._expect.discard(gid)
                self._frames[gid] = data
                self._last[gid] = (k, data)
                self.arrivals[gid] = now
                last_one = self._blocked and not self._expect
        if conflict:
            self.conflicts.append((gid, k))  # read by the orchestrator after each step
            return CONFLICT
        if last_one:
            self._events.put(("", "all", None))
        return TAKEN

    def drop(self, gid: str) -> bool:
        """Stop waiting for ``gid``; True if it was still awaited (it has failed this step)."""
        with self._lock:
            if gid in self._expect:
                self._expect.discard(gid)
                return True
            return False

    def done(self) -> bool:
        with self._lock:
            return not self._expect

    def missing(self) -> list[str]:
        with self._lock:
            gids, self._expect = sorted(self._expect), set()
            return gids

    def take(self) -> dict[str, bytes]:
        with self._lock:
            frames, self._frames, self._expect = self._frames, {}, set()
            return frames
