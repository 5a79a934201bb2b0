"""The executor of every study (`experiment sweep`, `experiment mismatch`, `experiment montecarlo`,
`reproduce`): independent tasks, each a run of one scenario variant, on a Dask ``distributed``
cluster, results in task order.

Three ways, chosen by two options (:func:`add_executor_arguments`):

- default: a ``LocalCluster`` of worker processes on this machine, one per core (one thread each),
  started and closed by the command;
- ``--jobs N``: N = 1 runs every task inline, in the calling process (debugging; the reference the
  tests compare against); N > 1 a ``LocalCluster`` of N worker processes;
- ``--scheduler ADDRESS``: a running cluster (``dask scheduler`` + ``dask worker``, or dask-jobqueue),
  ADDRESS its ``tcp://HOST:PORT`` or the JSON file written by ``dask scheduler --scheduler-file``.

A task that raises is reported with its name and error (:class:`Outcome`) and does not stop the
others. Ctrl-C (KeyboardInterrupt) cancels the futures not yet finished and closes the client and
any cluster the executor started (its workers ignore SIGINT, ``dask_worker``); ``Executor.finished``
keeps the outcomes of the tasks that had finished. Dask's worker processes are daemonic: a task
cannot start child processes through ``multiprocessing`` (the studies run their agents in-process).
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

CONNECT_TIMEOUT_S = 30.0  # [s] to reach a running scheduler
QUIET_LOGGERS = ("distributed", "tornado", "bokeh")  # their INFO lines would bury the study's output


class ExecutorError(ValueError):
    """Bad --jobs / --scheduler, or a scheduler that cannot be reached."""


@dataclass(frozen=True)
class Task:
    """One unit of a study: ``fn(*args)``, shown as ``name`` (a variant's name) in progress and errors.
    On a cluster, fn and args must pickle (fn a module-level function)."""

    name: str
    fn: Callable[..., Any]
    args: tuple = ()


@dataclass(frozen=True)
class Outcome:
    """What a task gave: its value, or ``error`` ("ExceptionType: message") when it raised."""

    name: str
    value: Any = None
    error: str | None = None

    @property
    def ok(self) -> bool:
        return self.error is None


def _error_text(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"


def default_workers() -> int:
    """The local cluster's size without --jobs: one worker process per core."""
    return os.cpu_count() or 1


def check_options(jobs: int | None, scheduler: str | None) -> None:
    """Raise ExecutorError naming the option, the bad value and what is valid."""
    if jobs is not None and scheduler is not None:
        raise ExecutorError(f"--jobs {jobs} and --scheduler {scheduler!r}: give one of them, not both")
    if jobs is not None and (isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1):
        raise ExecutorError(
            f"--jobs {jobs!r} is invalid; valid: an integer >= 1 (1 = inline in this process, "
            f"N > 1 = a local cluster of N worker processes)"
        )
    if scheduler is not None and not (Path(scheduler).is_file() or ":" in scheduler):
        raise ExecutorError(
            f"--scheduler {scheduler!r} is invalid; valid: a scheduler address tcp://HOST:PORT, or the "
            f"file written by `dask scheduler --scheduler-file FILE`"
        )


class Executor:
    """Runs tasks inline, on a LocalCluster it starts, or on a running scheduler; a context manager.

    jobs: 1 = inline; N > 1 = a LocalCluster of N workers; None (with no scheduler) = a LocalCluster
    of one worker per core. scheduler: the address or scheduler file of a running cluster.
    """

    def __init__(
        self, jobs: int | None = None, scheduler: str | None = None, *, tasks: int | None = None
    ) -> None:
        check_options(jobs, scheduler)
        self.jobs = jobs
        self.scheduler = scheduler
        self.workers = max(1, min(jobs or default_workers(), tasks or default_workers()))  # a LocalCluster's
        self.client = None
        self.cluster = None
        # the outcomes of the last ``run`` so far, in task order (None: not finished): what a
        # KeyboardInterrupt out of ``run`` leaves (a study writes its table of the finished ones)
        self.finished: list[Outcome | None] = []
        self._starting: threading.Thread | None = None
        self._start_error: BaseException | None = None

    @property
    def inline(self) -> bool:
        return self.jobs == 1 and self.scheduler is None

    @property
    def description(self) -> str:
        if self.inline:
            return "inline, in this process"
        if self.scheduler is not None:
            n = len(self.client.scheduler_info().get("workers", {})) if self.client is not None else 0
            return f"on the cluster at {self.scheduler} ({n} worker(s) connected)"
        return f"on a local cluster of {self.workers} worker processes"

    def __enter__(self) -> Executor:
        """Connect to the scheduler, or start the LocalCluster in the background (the study writes
        its variants meanwhile; :meth:`run` waits for it)."""
        if self.inline:
            return self
        if self.scheduler is None:
            self._starting = threading.Thread(
                target=self._start_local, name="start-local-cluster", daemon=True
            )
            self._starting.start()
            return self
        from distributed import Client  # heavy: loaded only when a cluster is used

        quiet()
        try:
            if Path(self.scheduler).is_file():
                self.client = Client(scheduler_file=self.scheduler, timeout=CONNECT_TIMEOUT_S)
            else:
                self.client = Client(self.scheduler, timeout=CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError, ValueError) as exc:
            raise ExecutorError(
                f"--scheduler {self.scheduler!r}: cannot connect within {CONNECT_TIMEOUT_S:g} s "
                f"({_error_text(exc)}); start one with `dask scheduler` and workers with "
                f"`dask worker ADDRESS`"
            ) from None
        return self

    def _start_local(self) -> None:
        try:
            from distributed import Client, LocalCluster  # heavy: loaded only when a cluster is used

            quiet()
            self.cluster = LocalCluster(
                n_workers=self.workers,
                threads_per_worker=1,
                processes=True,
                dashboard_address=":0",  # any free port: two studies at once never collide
                silence_logs=logging.ERROR,
                preload=["orchestrator.analysis.dask_worker"],  # Ctrl-C: for the study, not each worker
            )
            self.client = Client(self.cluster)
        except BaseException as exc:  # handed to the thread that waits for the cluster
            self._start_error = exc

    def wait_ready(self) -> None:
        """Wait until the LocalCluster started in the background is up (re-raising its error)."""
        if self._starting is not None:
            self._starting.join()
            self._starting = None
        if self._start_error is not None:
            exc, self._start_error = self._start_error, None
            raise RuntimeError(f"the local cluster did not start: {_error_text(exc)}") from exc

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Close the client, and the cluster when this executor started it (idempotent; waits for
        a cluster still starting, to close it too)."""
        if self._starting is not None:
            self._starting.join()
            self._starting = None
        client, cluster = self.client, self.cluster
        self.client = self.cluster = None
        for closer in (client, cluster):
            if closer is None:
                continue
            try:
                closer.close()
            except Exception:  # closing after Ctrl-C may find the connections already gone
                log.debug("error while closing the executor", exc_info=True)

    def run(
        self,
        tasks: Sequence[Task],
        *,
        progress: str | None = None,
        on_done: Callable[[int, Outcome], None] | None = None,
    ) -> list[Outcome]:
        """Every task's Outcome, in task order. progress: a progress bar on stderr with that label;
        on_done(index, outcome) is called here as each task finishes (in completion order)."""
        bar = _progress_bar(progress, len(tasks)) if progress else None

        def done(i: int, outcome: Outcome) -> None:
            if bar is not None:
                bar.set_postfix_str(outcome.name if outcome.ok else f"{outcome.name} FAILED", refresh=False)
                bar.update(1)
            if on_done is not None:
                on_done(i, outcome)

        try:
            if self.inline or not tasks:
                return self._run_inline(tasks, done)
            self.wait_ready()
            if self.client is None:
                raise RuntimeError("Executor.run outside its `with` block: no client")
            return self._run_distributed(tasks, done)
        finally:
            if bar is not None:
                bar.close()

    def _run_inline(self, tasks: Sequence[Task], done: Callable[[int, Outcome], None]) -> list[Outcome]:
        outcomes = self.finished = []
        for i, task in enumerate(tasks):
            try:
                outcome = Outcome(task.name, task.fn(*task.args))
            except Exception as exc:
                outcome = Outcome(task.name, error=_error_text(exc))
            outcomes.append(outcome)
            done(i, outcome)
        return outcomes

    def _run_distributed(self, tasks: Sequence[Task], done: Callable[[int, Outcome], None]) -> list[Outcome]:
        from distributed import as_completed  # heavy: loaded only when a cluster is used

        futures = [self.client.submit(t.fn, *t.args, pure=False) for t in tasks]
        index = {f.key: i for i, f in enumerate(futures)}
        outcomes: list[Outcome | None] = [None] * len(tasks)
        self.finished = outcomes
        try:
            for future in as_completed(futures):
                i = index[future.key]
                if future.status == "finished":
                    outcomes[i] = Outcome(tasks[i].name, future.result())
                elif future.status == "error":
                    outcomes[i] = Outcome(tasks[i].name, error=_error_text(future.exception()))
                else:  # e.g. cancelled by the scheduler (lost): no exception to fetch
                    outcomes[i] = Outcome(tasks[i].name, error=f"the task was {future.status}")
                future.release()
                done(i, outcomes[i])
        except BaseException:  # Ctrl-C: nothing left running behind the command
            self.client.cancel([f for f in futures if not f.done()])
            raise
        return [o for o in outcomes if o is not None]


def quiet() -> None:
    """Dask's own INFO lines off (after importing distributed, which sets its loggers' levels)."""
    for name in QUIET_LOGGERS:
        logging.getLogger(name).setLevel(logging.ERROR)


def _progress_bar(label: str, total: int):
    from tqdm import tqdm  # loaded only for the progress bar (an interactive stderr)

    return tqdm(total=total, unit="run", desc=label, dynamic_ncols=True, file=sys.stderr)


def add_executor_arguments(parser: argparse.ArgumentParser, what: str) -> None:
    """``--jobs N`` | ``--scheduler ADDRESS``: where the study's ``what`` (e.g. "variants") run."""
    group = parser.add_mutually_exclusive_group()
    group.add_argument(
        "--jobs",
        type=int,
        default=None,
        metavar="N",
        help=f"the {what} on a local cluster of N worker processes (default: one per core, "
        f"{default_workers()} here); 1 = inline, one after the other in this process",
    )
    group.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help=f"the {what} on a running Dask cluster: its scheduler's tcp://HOST:PORT or scheduler "
        "file (the workers must see --out: a shared filesystem)",
    )
