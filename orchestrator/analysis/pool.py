"""Running independent tasks, here or in a pool of worker processes, results in task order.

Used by the experiment grid (orchestrator.analysis.experiments), the paper reproduction
(orchestrator.analysis.reproduce) and the report's figure groups (orchestrator.analysis.report).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any


def map_in_order(
    fn: Callable[..., Any],
    tasks: Sequence[tuple],
    jobs: int,
    on_done: Callable[[int, Any], None] | None = None,
) -> list[Any]:
    """[fn(*task) for task in tasks], in task order: in this process when jobs <= 1 or there is at
    most one task, else in a ProcessPoolExecutor of min(jobs, len(tasks)) workers (fn and the task
    arguments must then pickle). An exception of a task propagates. ``on_done(index, result)`` is
    called in this process as each task finishes (in completion order), e.g. for a progress bar."""
    if jobs <= 1 or len(tasks) <= 1:
        results = []
        for i, task in enumerate(tasks):
            results.append(fn(*task))
            if on_done is not None:
                on_done(i, results[-1])
        return results
    with ProcessPoolExecutor(max_workers=min(jobs, len(tasks))) as pool:
        futures = {pool.submit(fn, *task): i for i, task in enumerate(tasks)}
        if on_done is not None:
            for f in as_completed(futures):
                on_done(futures[f], f.result())
        return [f.result() for f in futures]
