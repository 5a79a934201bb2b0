"""Benchmark: one follower agent step (consensus + trigger + kinematics + FOSMO + FOTSMC).

Run from the project root:

    .venv/bin/python benchmarks/bench_agent_step.py                    # soe operators (the default)
    .venv/bin/python benchmarks/bench_agent_step.py --fractional gl    # full-memory Grunwald-Letnikov
    .venv/bin/python benchmarks/bench_agent_step.py --json             # machine-readable
    .venv/bin/python benchmarks/bench_agent_step.py --kernel compiled  # one kernel (default: both)

What it does: follower F2 of the case-2 chain (neighbours F1, F3, linked to the leader, dynamic
trigger, method fosmo-fotsmc) runs in closed loop on the numpy reference plant (tests/auv_reference.py)
behind a leader that follows the case-1 figure-eight; F1 and F3 broadcast their formation points
every 7 and 11 steps. After ``--history`` steps (20,000 by default: every fractional operator then
holds 20,000 samples), ``--steps`` further steps are timed one by one with perf_counter_ns, the agent
step alone (not the plant), and reported as median / p90 / mean in microseconds, with the split into
the consensus + trigger part and the tracking part where the step is made of them (the reference;
the compiled kernels fuse the whole step into one call: agents/consensus.py ``FusedFollower``,
so no split there). The whole run is repeated ``--repeat`` times
(3 by default) and the repeat with the lowest median is reported (the machine is shared: the other
repeats measure the neighbours' load; the load average at the start is printed), for each
kernel (agents/kernels.py KERNELS, the tracker's and the consensus step's: the compiled kernels and
the reference, interleaved). Target:
median under 50 us on the 2-core development machine.

It also measures, on the same machine, the implementation choices behind that number:
a 3-channel control law in plain floats vs numpy arrays of length 3; three scalar
sum-of-exponentials operators vs one 3-channel numpy bank (a matrix product: another summation
order); an agent's six operators standalone vs in one ``agents.fractional.SoeBank`` (far-history
states advanced together, bit-identical: what the tracker uses).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np

from agents.agent import make_agent
from agents.fractional import FractionalOperator, SoeBank
from agents.kernels import KERNEL_ENV
from agents.messages import Measurement, ReferenceMessage
from agents.trajectory import make_trajectory
from tests.auv_reference import rk4_step

H = 0.01
OFFSETS = {"F1": [-3.0, 6.0, 0.0], "F2": [-3.0, 0.0, 0.0], "F3": [-3.0, -6.0, 0.0]}


def _percentiles(ns: list[int]) -> dict[str, float]:
    us = sorted(v / 1e3 for v in ns)
    return {
        "median_us": us[len(us) // 2],
        "p90_us": us[int(0.9 * len(us))],
        "mean_us": statistics.fmean(us),
        "min_us": us[0],
    }


def formation_point(traj, t: float, d) -> tuple[float, float, float]:
    p, v, _ = traj.derivatives(t)
    psi = math.atan2(v[1], v[0])
    c, s = math.cos(psi), math.sin(psi)
    return (p[0] + c * d[0] - s * d[1], p[1] + s * d[0] + c * d[1], p[2] + d[2])


def bench_agent(fractional: str, history: int, steps: int, kernel: str = "compiled") -> dict:
    os.environ[KERNEL_ENV] = kernel  # the tracker's and the consensus' kernel (make_agent has no argument)
    config = {
        "name": "F2",
        "role": "follower",
        "step": H,
        "neighbours": {"F1": 1.0, "F3": 1.0},
        "leader_weight": 1.0,
        "offsets": OFFSETS,
        "trigger": {"type": "dynamic"},
        "tracking": {"method": "fosmo-fotsmc", "fractional_method": fractional},
    }
    agent = make_agent(config)
    traj = make_trajectory({"type": "figure8_helix"})
    p0 = formation_point(traj, 0.0, OFFSETS["F2"])
    state = np.array([p0[0] + 1.0, p0[1] - 1.0, p0[2], 0.0, math.pi / 4, 1.0, 0.0, 0.0, 0.0, 0.0])
    consensus, trigger, tracker = agent.consensus, agent.trigger, agent.tracker
    total, upper, lower = [], [], []
    clock = time.perf_counter_ns
    for k in range(history + steps):
        t = k * H
        tp = t - H
        p, v, _ = traj.derivatives(tp)
        inbox = [ReferenceMessage("L", k - 1, tp, p, v, math.atan2(v[1], v[0]), "leader")] if k else []
        for name, every in (("F1", 7), ("F3", 11)):
            if k and (k - 1) % every == 0:
                inbox.append(
                    ReferenceMessage(
                        name,
                        k - 1,
                        tp,
                        formation_point(traj, tp, OFFSETS[name]),
                        v,
                        math.atan2(v[1], v[0]),
                        "follower",
                    )
                )
        inbox.sort(key=lambda m: (m.source, m.step))
        m = Measurement.from_sequence(state)
        if k < history:
            command, _ = agent.step(k, t, m, inbox)
        elif agent.fused:  # one compiled call: no split
            t0 = clock()
            command, _ = agent.step(k, t, m, inbox)
            total.append(clock() - t0)
        else:
            # the body of FollowerAgent.step, with a clock between its two layers
            t0 = clock()
            out = consensus.step(k, t, inbox, trigger, (m.x, m.y, m.z))
            agent._record(out.record, out.reference, out.deviation)
            t1 = clock()
            command = tracker.step(t, out.reference, m)
            t2 = clock()
            upper.append(t1 - t0)
            lower.append(t2 - t1)
            total.append(t2 - t0)
        state = rk4_step(state, command.as_tuple(), (0.0,) * 5, H)
    ops = [op for part in (tracker.observer, tracker.controller) for op in _operators(part)]
    return {
        "kernel": tracker.kernel,
        "consensus_kernel": consensus.kernel,
        "fractional": fractional,
        "history": history,
        "timed_steps": steps,
        "fractional_operators": len(ops),
        "operator_history": history + steps if ops else 0,  # one sample per step (either kernel)
        "fused": agent.fused,
        "step": _percentiles(total),
        "consensus_trigger": _percentiles(upper) if upper else None,
        "tracking": _percentiles(lower) if lower else None,
        "broadcasts": trigger.count,
    }


def _operators(part) -> list[FractionalOperator]:
    found = []
    for value in vars(part).values():
        items = value if isinstance(value, list | tuple) else [value]
        found += [v for v in items if isinstance(v, FractionalOperator)]
    return found


def _time(fn, n: int = 20000) -> float:
    ns = []
    clock = time.perf_counter_ns
    for k in range(n):
        t0 = clock()
        fn(k)
        ns.append(clock() - t0)
    ns.sort()
    return ns[n // 2] / 1e3


def bench_scalar_channels() -> dict:
    """Median us: a 3-channel law in floats vs numpy; 3 scalar soe operators vs a 3-channel bank."""
    e = (0.3, -0.2, 0.5)
    b = (1.0, 2.0, 3.0)
    en, bn, kn = np.array(e), np.array(b), np.array([15.0, 15.0, 15.0])
    a = 5.0 / 7.0

    def floats(_k):
        e0, e1, e2 = e
        return (
            15.0 * e0 + 10.0 * abs(e0) ** a * math.copysign(1.0, e0) - b[0],
            15.0 * e1 + 10.0 * abs(e1) ** a * math.copysign(1.0, e1) - b[1],
            15.0 * e2 + 10.0 * abs(e2) ** a * math.copysign(1.0, e2) - b[2],
        )

    def arrays(_k):
        return kn * en + 10.0 * np.abs(en) ** a * np.sign(en) - bn

    ops = [FractionalOperator(-0.5, H, method="soe") for _ in range(3)]
    ref = ops[0]
    n0 = ref._n0
    z = np.zeros((3, ref._z.size))
    rows = np.stack(ref._rows)
    x = ref._x

    def bank(k):
        i = k % n0
        old = z[:, i].copy()
        z[:, i] = (0.1 * k, 0.2 * k, 0.3 * k)
        V = z[:, n0:]
        V *= x
        V += old[:, None]
        return z @ rows[i]

    # an agent's six operators (FOSMO m = -0.5 x 3, FOTSMC n = -0.5 x 3): standalone, and in one
    # agents.fractional.SoeBank (what agents/tracking.py uses; bit-identical results)
    six = [FractionalOperator(-0.5, H, method="soe") for _ in range(6)]
    soe_bank = SoeBank()
    banked = [soe_bank.operator(-0.5, H, method="soe") for _ in range(6)]
    soe_bank.finalize()

    def six_standalone(k):
        for op in six:
            op.update(0.1 * k)

    def six_banked(k):
        soe_bank.advance()
        for op in banked:
            op.update(0.1 * k)

    return {
        "law_3ch_floats_us": _time(floats),
        "law_3ch_numpy_us": _time(arrays),
        "soe_3_scalar_operators_us": _time(lambda k: [op.update(0.1 * k) for op in ops]),
        "soe_3ch_numpy_bank_us": _time(bank),
        "soe_terms": ref.soe_terms,
        "soe_6_standalone_us": _time(six_standalone),
        "soe_6_soebank_us": _time(six_banked),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--fractional", choices=("soe", "gl", "l1"), default="soe")
    parser.add_argument("--history", type=int, default=20000, help="steps run before timing")
    parser.add_argument("--steps", type=int, default=5000, help="steps timed")
    parser.add_argument("--repeat", type=int, default=3, help="runs; the one with the lowest median is kept")
    parser.add_argument(
        "--kernel",
        choices=("both", "compiled", "reference"),
        default="both",
        help="the tracker's and the consensus' kernel (agents.kernels.KERNELS); both: interleaved",
    )
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    load = os.getloadavg()[0]
    kernels = ("reference", "compiled") if args.kernel == "both" else (args.kernel,)
    runs: dict[str, list[dict]] = {k: [] for k in kernels}
    for _ in range(max(1, args.repeat)):  # the kernels interleaved, repeat by repeat
        for kernel in kernels:
            runs[kernel].append(bench_agent(args.fractional, args.history, args.steps, kernel))
    agents = []
    for kernel in kernels:
        best = min(runs[kernel], key=lambda r: r["step"]["median_us"])
        best["medians_of_all_repeats_us"] = [round(r["step"]["median_us"], 1) for r in runs[kernel]]
        best["load_average_1min"] = load
        agents.append(best)
    result = {"agent": agents, "channels": bench_scalar_channels()}
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    for r in result["agent"]:
        print(
            f"follower agent step, kernel={r['kernel']} (consensus {r['consensus_kernel']}"
            f"{', fused: one compiled call' if r['fused'] else ''}), "
            f"fractional={r['fractional']}, "
            f"{r['fractional_operators']} operators holding {r['operator_history']} samples, "
            f"{r['timed_steps']} steps timed; best of {args.repeat} "
            f"(medians {r['medians_of_all_repeats_us']} us), load average {r['load_average_1min']:.1f}"
        )
        for part in ("step", "consensus_trigger", "tracking"):
            s = r[part]
            if s is None:
                continue
            print(
                f"  {part:18s} median {s['median_us']:6.1f} us  p90 {s['p90_us']:6.1f} us  "
                f"mean {s['mean_us']:6.1f} us"
            )
    c = result["channels"]
    print(
        f"3-channel law: floats {c['law_3ch_floats_us']:.2f} us, numpy arrays {c['law_3ch_numpy_us']:.2f} us"
    )
    print(
        f"soe ({c['soe_terms']} terms): 3 scalar operators {c['soe_3_scalar_operators_us']:.2f} us, "
        f"one 3-channel numpy bank {c['soe_3ch_numpy_bank_us']:.2f} us"
    )
    print(
        f"soe, an agent's 6 operators: standalone {c['soe_6_standalone_us']:.2f} us, "
        f"in one SoeBank (advance + 6 updates) {c['soe_6_soebank_us']:.2f} us"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
