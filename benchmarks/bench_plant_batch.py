"""The plants' step of one communication step: each plain plant's own step against one PlantBatch
call (orchestrator/fmi/batch.py), the same FMUs and inputs, interleaved rounds, CPU time per step.

    .venv/bin/python benchmarks/bench_plant_batch.py [--vehicles 4] [--steps 4000] [--rounds 5]
    .venv/bin/python benchmarks/bench_plant_batch.py --run SCENARIO [--own]

With --run: one in-process run of SCENARIO, the wall time of the loop's plant phase
(`master.step_plants`) summed over the run, with the plants batched or, with --own, each on its own
step (the same bits); run it alternating in fresh processes.

Two fleets of the built-in auv5dof-fmi2 FMU at case 2's step (0.01 s) get the same inputs (new
commands on every step, as the agents give them); the measured work is what the master's loop does
to step its plants: for the plants alone, `plant.step` per plant; for the batch, the inputs packed
and one kernel call. The fleets' measurements are compared bit for bit at the end.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

from agents.messages import Command
from fmus.build import builtin_map, ensure_built
from orchestrator.fmi.batch import PlantBatch
from orchestrator.fmi.loader import open_plant

H = 0.01


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--vehicles", type=int, default=4)
    parser.add_argument("--steps", type=int, default=4000)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--run", metavar="SCENARIO", help="time the plant phase of one in-process run")
    parser.add_argument("--own", action="store_true", help="with --run: each plant on its own step")
    args = parser.parse_args()
    if args.run:
        run_phase(args.run, own=args.own)
        return
    fmu, imap = ensure_built("auv5dof-fmi2"), builtin_map("auv5dof-fmi2")
    n = args.vehicles

    def fleet() -> list:
        return [open_plant(fmu, imap, name=f"V{i}", step=H, initial_state={"y": 3.0 * i}) for i in range(n)]

    alone, together = fleet(), fleet()
    batch = PlantBatch(together)
    rng = np.random.default_rng(1)
    k = 0
    per_plant, per_batch = [], []
    for _ in range(args.rounds):
        cmds = [[Command(*(rng.normal(size=3) * 10.0)) for _ in range(n)] for _ in range(args.steps)]
        dist = [0.0] * 5
        t0 = time.process_time()
        for j in range(args.steps):
            t = (k + j) * H
            for p, c in zip(alone, cmds[j], strict=True):
                p.step(t, H, c, dist)
        per_plant.append((time.process_time() - t0) / args.steps)
        t0 = time.process_time()
        for j in range(args.steps):
            values: list[float] = []
            for c in cmds[j]:
                values += c
                values += dist
            batch.step((k + j) * H, H, values)
        per_batch.append((time.process_time() - t0) / args.steps)
        k += args.steps
    same = (
        np.array([p.measure() for p in alone]).tobytes()
        == np.array([p.measure() for p in together]).tobytes()
    )
    for p in alone + together:
        p.close()
    print(f"{n} plants, {args.rounds} rounds of {args.steps} steps, CPU per step:")
    print(f"  each plant's own step: median {statistics.median(per_plant) * 1e6:.1f} us ({_us(per_plant)})")
    print(f"  one PlantBatch call:   median {statistics.median(per_batch) * 1e6:.1f} us ({_us(per_batch)})")
    print(f"  ratio batch / own: {statistics.median(per_batch) / statistics.median(per_plant):.2f}")
    print(f"  same bits: {same}")


def run_phase(path: str, own: bool) -> None:
    from orchestrator.runtime import master
    from orchestrator.runtime.scenario import load_scenario

    if own:
        master.plant_steppers = lambda plants, h: [(None, [p]) for p in plants]
    inner, spent = master.step_plants, [0.0]

    def timed(*args) -> None:
        t0 = time.perf_counter()
        inner(*args)
        spent[0] += time.perf_counter() - t0

    master.step_plants = timed
    result = master.run_scenario(load_scenario(path), out_dir=Path("bench-plant-phase") / Path(path).stem)
    how = "own steps" if own else "batched"
    print(f"{path} ({how}): plant phase {spent[0]:.3f} s of a {result.wall_time_s:.2f} s run")


def _us(values: list[float]) -> str:
    return ", ".join(f"{v * 1e6:.1f}" for v in values)


if __name__ == "__main__":
    main()
