"""The same-host step link (``--agent-link pipe``): the STEP frames of a spawned agent process and
its replies over a ``socket.socketpair()`` instead of Zenoh.

The orchestrator (orchestrator/hosting/pipe_host.py) makes one socket pair per agent process it
spawns and hands the child its end alone (``pass_fds``; the fd number on the command line,
``--step-fd N``). Each frame is the same bytes as over Zenoh (orchestrator/hosting/wire.py), preceded
by its length (4 bytes, little-endian). The control plane stays on Zenoh (registration, config query,
liveliness, the startup barrier); STOP and KILL go over the pipe, in order with the steps.

This module holds the framing both ends use and the agent's serving loop: the agent's main thread
reads the socket itself (a blocking read, no thread hand-off) and runs each frame through its group
server, whose replies go back over the same socket.
"""

from __future__ import annotations

import select
import socket
import struct
from collections.abc import Callable
from functools import partial

from orchestrator.hosting.busywait import spin
from orchestrator.hosting.wire import MAX_FRAME_BYTES, FrameError

AGENT_LINKS = ("zenoh", "pipe")
"""How the step frames of spawned agent processes travel: over Zenoh (default) or a socket pair."""
LENGTH = struct.Struct("<I")
_LENGTH_PACK, _LENGTH_UNPACK = LENGTH.pack, LENGTH.unpack


def check_agent_link(link: str) -> str:
    """``link`` if it is a valid agent link, else ValueError naming the valid ones."""
    if link not in AGENT_LINKS:
        raise ValueError(f"agent link {link!r} is invalid; valid: {', '.join(AGENT_LINKS)}")
    return link


def step_socket_pair(timeout_s: float) -> tuple[socket.socket, socket.socket]:
    """(the orchestrator's end, the child's end) of a step pipe. The orchestrator's end times out
    after ``timeout_s`` (the step timeout): a child that stalls inside a frame (half written, or
    not reading the orchestrator's) fails its group then (TimeoutError, an OSError) instead of
    blocking the orchestrator's read or write forever. The child's end stays blocking."""
    mine, theirs = socket.socketpair()
    mine.settimeout(timeout_s)
    return mine, theirs


def send_frame(sock: socket.socket, frame: bytes) -> None:
    """Write one frame, length first (OSError if the other end is gone)."""
    sock.sendall(_LENGTH_PACK(len(frame)) + frame)


def _recv_exact(sock: socket.socket, n: int) -> bytes | None:
    data = sock.recv(n)
    if len(data) == n or not data:
        return data or None
    parts = [data]
    got = len(data)
    while got < n:
        more = sock.recv(n - got)
        if not more:
            return None
        parts.append(more)
        got += len(more)
    return b"".join(parts)


def recv_frame(sock: socket.socket) -> bytes | None:
    """Read one frame (blocking); None when the other end closed the pipe (also in mid-frame).
    FrameError for a length prefix beyond wire.MAX_FRAME_BYTES (a corrupt stream)."""
    head = _recv_exact(sock, LENGTH.size)
    if head is None:
        return None
    (n,) = _LENGTH_UNPACK(head)
    if n > MAX_FRAME_BYTES:
        raise FrameError(f"a frame of {n} bytes announced on the step pipe (at most {MAX_FRAME_BYTES})")
    if n == 0:
        return b""
    return _recv_exact(sock, n)


class PipePublisher:
    """A Zenoh publisher's ``put`` over a pipe: the group server's replies and the orchestrator's
    requests use it unchanged. A write to a closed pipe is only noted (``broken``): the reading
    side sees the pipe closed and reports the failure."""

    __slots__ = ("broken", "sock")

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self.broken = ""

    def put(self, frame: bytes, source_info=None) -> None:
        try:
            send_frame(self.sock, frame)
        except OSError as exc:
            self.broken = f"{type(exc).__name__}: {exc}"


def serve_pipe(
    sock: socket.socket, on_frame: Callable[[bytes], None], pending, on_event, busy_wait_s: float = 0.0
) -> int | None:
    """The agent's main thread over the pipe: each frame from the orchestrator to ``on_frame`` (its
    replies go back through a PipePublisher on ``sock``), then any queued event (``pending``: the
    link's queue) to ``on_event``, which returns the exit code once the process is done. Returns that
    code, or None when the orchestrator closed the pipe (it is gone). busy_wait_s: how long the wait
    for the next frame spins before the blocking read (orchestrator/hosting/busywait.py)."""
    empty, get = pending.empty, pending.get_nowait
    poller = select.poll()
    poller.register(sock.fileno(), select.POLLIN | select.POLLHUP | select.POLLERR)
    poll_now = partial(poller.poll, 0)
    while True:
        if busy_wait_s:
            spin(poll_now, busy_wait_s)
        data = recv_frame(sock)
        if data is None:
            return None
        on_frame(data)
        while not empty():
            code = on_event(get())
            if code is not None:
                return code
