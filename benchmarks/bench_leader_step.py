"""Benchmark: one leader agent step, fused (agents/agent.py ``FusedLeader``) against unfused.

Run from the project root:

    .venv/bin/python benchmarks/bench_leader_step.py              # 20,000 steps, 3 repeats
    .venv/bin/python benchmarks/bench_leader_step.py --steps 5000 --repeat 5

What it does: the case-2 leader (the case-1 figure-eight, periodic trigger every step, method
fosmo-fotsmc, compiled tracker) runs ``--steps`` steps on the numpy reference plant
(tests/auv_reference.py, one plant step per 10 agent steps: the agent's cost is what is timed); each
``LeaderAgent.step`` is timed with perf_counter_ns, median and mean in microseconds. Each repeat runs
the fused step, then the same agent with ``FusedLeader.make`` returning None (the path in Python,
the tracker one compiled call), back to back; the load average at the start is printed. Both give the
same bits (tests/test_kernels.py).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np

from agents import agent as agent_module
from agents.agent import make_agent
from agents.messages import Measurement
from tests.auv_reference import rk4_step
from tests.test_tracking import CASE1_INITIAL, CASE1_TRAJECTORY

CONFIG = {
    "name": "L",
    "role": "leader",
    "step": 0.01,
    "trajectory": CASE1_TRAJECTORY,
    "trigger": {"type": "periodic"},
}


def bench(steps: int, fused: bool) -> dict:
    """The leader's step timed over ``steps`` steps, fused or not."""
    make = agent_module.FusedLeader.make
    if not fused:
        agent_module.FusedLeader.make = classmethod(lambda cls, *args: None)
    try:
        agent = make_agent(dict(CONFIG))
    finally:
        agent_module.FusedLeader.make = make
    assert agent.fused is fused
    s = np.array(CASE1_INITIAL, dtype=float)
    clock = time.perf_counter_ns
    ns = []
    for k in range(steps):
        m = Measurement.from_sequence(s)
        t0 = clock()
        command, _ = agent.step(k, k * 0.01, m, [])
        ns.append(clock() - t0)
        if k % 10 == 0:
            s = rk4_step(s, command.as_tuple(), (0.0,) * 5, 0.01)
    us = sorted(v / 1e3 for v in ns)
    return {"fused": fused, "median_us": us[len(us) // 2], "mean_us": statistics.fmean(us)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f}")
    for _ in range(args.repeat):
        for fused in (True, False):
            r = bench(args.steps, fused)
            name = "fused  " if fused else "unfused"
            print(f"{name} median {r['median_us']:.2f} us, mean {r['mean_us']:.2f} us")


if __name__ == "__main__":
    main()
