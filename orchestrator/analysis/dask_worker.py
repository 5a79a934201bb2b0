"""Dask's preload for the worker processes of the LocalCluster a study starts (``Executor``): the
terminal's Ctrl-C goes to every process of the foreground group, and a worker that took it would die
with a traceback of its own while the study stops them in order. The workers ignore SIGINT; the
study's own process takes it, cancels what is left and closes the cluster, which ends them.

A worker whose heartbeat is in flight when the scheduler closes logs the failed heartbeat with a
traceback ("Failed to communicate with scheduler during heartbeat."). The scheduler of a study's
LocalCluster is on the same host, in the study's process: it goes away only when the study closes
it (or the study itself fails, which says so), so that record says nothing and is dropped."""

from __future__ import annotations

import logging
import signal

HEARTBEAT_FAILED = "Failed to communicate with scheduler during heartbeat."


class _ClosedSchedulerHeartbeat(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return record.msg != HEARTBEAT_FAILED


def dask_setup(worker) -> None:  # called by distributed in the worker process's main thread
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    logging.getLogger("distributed.worker").addFilter(_ClosedSchedulerHeartbeat())
