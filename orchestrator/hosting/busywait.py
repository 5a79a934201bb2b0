"""Busy-waiting for the other side of the lock-step, a bounded time, before a blocking wait.

Each step the orchestrator waits for its agent processes' replies, and each agent process waits for
the next request: a blocking wait lets the CPU go idle, and on a virtual machine that halts idle
vCPUs (this project's 2-core machine does) the wake-up and the cold caches that follow cost more than
the agents' own step. ``spin(ready, budget_s)`` instead asks ``ready()`` again and again for up to
``budget_s``, giving the CPU away between two asks (``os.sched_yield``: any other runnable thread or
process goes first; the GIL is released), and the caller blocks as before only if the budget ran out.
The results are the same bits either way: only how the wait is spent changes.

Spinning pays only while every process of the lock-step has a CPU of its own; with more processes
than CPUs the spinning ones take CPU time from the ones computing (measured, benchmarks/README.md
"Speed bars": case 2 with one process per agent over the pipe, on 2 cores, 9.9-11.3 s without and
14.0-14.4 s with it). So the default, ``auto``
(``budget(processes, None)``), spins for ``DEFAULT_BUDGET_S`` when the orchestrator and the agent
processes it spawned fit the CPUs this process may run on, and not at all otherwise. The same logic
as MPI implementations that poll for messages unless the node is oversubscribed.

Where it applies: the orchestrator's wait for the replies of spawned agent processes (over Zenoh or
the pipe) and, over the pipe, the agent process's wait for the next request (it reads the socket in
its main thread; over Zenoh the agent's step runs in Zenoh's receiving thread, which waits inside
Zenoh's runtime). ``--busy-wait-us`` of ``auv-cosim run`` overrides the default.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable

DEFAULT_BUDGET_S = 0.002
"""How long a wait spins before it blocks, where it spins by default [s]: longer than the other
side's step work of the shipped scenarios (0.1-0.3 ms), so that the usual step never blocks."""
MAX_BUDGET_US = 1_000_000
"""The largest budget ``--busy-wait-us`` takes [us]."""
AUTO = "auto"


def usable_cpus() -> int:
    """The CPUs this process may run on (its affinity mask where the OS has one)."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return max(1, os.cpu_count() or 1)


def budget(processes: int, requested_s: float | None) -> float:
    """The busy-wait budget of a lock-step of the orchestrator and ``processes`` agent processes on
    this host [s]: ``requested_s`` where given (0: never spin), else (auto) DEFAULT_BUDGET_S when the
    orchestrator and those processes fit ``usable_cpus()``, else 0."""
    if requested_s is not None:
        return float(requested_s)
    return DEFAULT_BUDGET_S if processes + 1 <= usable_cpus() else 0.0


def parse_budget(text: str) -> float | None:
    """``--busy-wait-us``: "auto" (None: ``budget`` decides) or microseconds, 0 to MAX_BUDGET_US, as
    seconds; ValueError naming the value and what is valid."""
    if text.strip().lower() == AUTO:
        return None
    try:
        us = int(text)
    except ValueError:
        us = -1
    if not 0 <= us <= MAX_BUDGET_US:
        raise ValueError(
            f"--busy-wait-us {text!r} is not valid (valid: {AUTO}, or whole microseconds from 0, never "
            f"spin, to {MAX_BUDGET_US})"
        )
    return us / 1e6


_give_way = getattr(os, "sched_yield", lambda: time.sleep(0))  # no sched_yield: a zero sleep


def spin(ready: Callable[[], object], budget_s: float) -> object:
    """Ask ``ready()`` until it gives a true value or ``budget_s`` has passed, yielding the CPU
    between asks: that value, or None when the budget ran out (the caller then blocks as it would
    have). ``budget_s`` <= 0: None at once, ``ready`` not asked."""
    if budget_s <= 0:
        return None
    now, give_way = time.perf_counter, _give_way
    end = now() + budget_s
    while True:
        got = ready()
        if got:
            return got
        if now() >= end:
            return None
        give_way()
