"""Dask's preload for the worker processes of the LocalCluster a study starts (``Executor``): the
terminal's Ctrl-C goes to every process of the foreground group, and a worker that took it would die
with a traceback of its own while the study stops them in order. The workers ignore SIGINT; the
study's own process takes it, cancels what is left and closes the cluster, which ends them."""

from __future__ import annotations

import signal


def dask_setup(worker) -> None:  # called by distributed in the worker process's main thread
    signal.signal(signal.SIGINT, signal.SIG_IGN)
