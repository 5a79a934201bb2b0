"""Stopping a run on a signal: SIGINT (Ctrl-C), SIGTERM and SIGHUP end it at a step boundary.

While a run is set up, the first such signal raises :class:`SignalStop` at once (there is no step
to finish). Once the step loop runs, the handler only records the signal in
:attr:`StopSignals.requested`, a list that the loop tests once per step: the run stops before its
next step, agents are told to exit and every file is completed. A second signal of the same kind
while the run is stopping raises :class:`SignalStop` at once.

The handlers are installed only in the main thread (``signal.signal`` works there alone; a run in a
worker thread keeps the process's handlers) and the previous ones are restored on exit. A signal
that is ignored when the run starts (``nohup``, a background job) stays ignored, and one whose
handler was not installed from Python is left alone (it could not be restored).
"""

from __future__ import annotations

import signal
import threading
from typing import Any

STOP_SIGNALS: tuple[int, ...] = tuple(
    getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, name)
)


def signal_name(signum: int) -> str:
    """``SIGTERM`` for 15, ``signal 64`` for a number without a name."""
    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"


class SignalStop(KeyboardInterrupt):
    """A run stopped by a signal (a KeyboardInterrupt, so code that cleans up on Ctrl-C does here)."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal_name(signum))
        self.signum = signum


class StopSignals:
    """A context manager: while it is active, SIGINT, SIGTERM and SIGHUP stop the run.

    ``immediate`` (true on entry): the first signal raises :class:`SignalStop`; set it to False when
    the step loop starts, and a first signal is only appended to ``requested``.
    """

    def __init__(self) -> None:
        self.requested: list[int] = []  # the signals received, in order; the loop tests the list
        self.immediate = True
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is not threading.main_thread():
            return self
        for signum in STOP_SIGNALS:
            previous = signal.getsignal(signum)
            if previous is None or previous == signal.SIG_IGN:  # not ours to change
                continue
            self._previous[signum] = previous
            signal.signal(signum, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for signum, previous in self._previous.items():
            signal.signal(signum, previous)
        self._previous.clear()

    def _handle(self, signum: int, frame: object) -> None:
        if self.immediate or signum in self.requested:
            raise SignalStop(signum)
        self.requested.append(signum)
