"""orchestrator.analysis.pool.map_in_order: results in task order, on_done once per task, errors propagate."""

from __future__ import annotations

import pytest

from orchestrator.analysis.pool import map_in_order


def _square(x: int) -> int:
    if x < 0:
        raise ValueError(f"negative: {x}")
    return x * x


@pytest.mark.parametrize("jobs", [1, 2])
def test_results_in_task_order_and_on_done_for_every_task(jobs):
    seen = []
    out = map_in_order(_square, [(i,) for i in range(6)], jobs, on_done=lambda i, r: seen.append((i, r)))
    assert out == [0, 1, 4, 9, 16, 25]
    assert sorted(seen) == [(i, i * i) for i in range(6)]


@pytest.mark.parametrize("jobs", [1, 2])
def test_a_failing_task_propagates(jobs):
    with pytest.raises(ValueError, match="negative: -1"):
        map_in_order(_square, [(1,), (-1,), (2,)], jobs)
