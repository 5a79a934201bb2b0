"""A plant that is an SSP system of three FMUs against the single FMU: the whole `fmu simulate` command.

Run from the project root:

    .venv/bin/python benchmarks/bench_ssp.py            # 20,000 steps, 3 rounds
    .venv/bin/python benchmarks/bench_ssp.py --steps 5000 --rounds 5 --json out.json

Each round runs, back to back and in alternating order, the command

    auv-cosim fmu simulate PLANT --input in.csv --output out.csv --step 0.01 --stop T

for PLANT = the reference 5-DOF AUV FMU (auv5dof-fmi2, one FMU) and the reference AUV system
(auv-system.ssp: thrusters -> hull -> sensors) with each master, as separate processes (the whole
command: start-up, extraction, the loop, the CSV), the same input CSV (tau_u, tau_q, tau_r). A short
run (10 steps) of each is timed too, so the per-step cost is (T_long - T_short) / (steps - 10).

Target: the system costs at most 3x the single FMU per step (the ratio of the per-step costs, and
of the whole commands, each from the same round).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from fmus.build import ensure_built  # noqa: E402

H = 0.01
SHORT = 10
TARGET = 3.0


def _inputs(path: Path, steps: int) -> None:
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["time", "tau_u", "tau_q", "tau_r"])
        w.writerow([0.0, 40.0, 1.0, -1.0])
        w.writerow([steps * H, 60.0, -1.0, 1.0])


def _timed(plant: Path, extra: list[str], steps: int, tmp: Path) -> tuple[float, float]:
    """(wall, CPU) seconds of the whole command (CPU: user + sys of the child process)."""
    inp = tmp / f"in-{steps}.csv"
    if not inp.exists():
        _inputs(inp, steps)
    cmd = [sys.executable, "-m", "orchestrator.cli", "fmu", "simulate", str(plant), "--input", str(inp)]
    cmd += ["--output", str(tmp / "out.csv"), "--step", str(H), "--stop", repr(steps * H), *extra]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True, cwd=ROOT)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    single = ensure_built("auv5dof-fmi2")
    system = ensure_built("auv-system")
    cases = {
        "single FMU": (single, ["--interface", "cs"]),
        "system, gauss-seidel": (system, ["--master", "gauss-seidel"]),
        "system, jacobi": (system, ["--master", "jacobi"]),
    }
    rounds: list[dict[str, dict[str, float]]] = []
    with tempfile.TemporaryDirectory(prefix="bench-ssp-") as d:
        tmp = Path(d)
        for r in range(args.rounds):
            names = list(cases) if r % 2 == 0 else list(reversed(cases))
            res: dict[str, dict[str, float]] = {}
            for name in names:
                plant, extra = cases[name]
                (long, long_cpu), (short, short_cpu) = (
                    _timed(plant, extra, n, tmp) for n in (args.steps, SHORT)
                )
                res[name] = {
                    "whole_s": long,
                    "whole_cpu_s": long_cpu,
                    "per_step_us": (long - short) / (args.steps - SHORT) * 1e6,
                    "per_step_cpu_us": (long_cpu - short_cpu) / (args.steps - SHORT) * 1e6,
                }
            rounds.append(res)
            print(f"round {r + 1} (load {os.getloadavg()[0]:.2f}):")
            for name in cases:
                x, one = res[name], res["single FMU"]
                wall = x["per_step_us"] / one["per_step_us"]
                cpu = x["per_step_cpu_us"] / one["per_step_cpu_us"]
                print(
                    f"    {name:<22} whole {x['whole_s']:6.2f} s (CPU {x['whole_cpu_s']:5.2f} s)   per step "
                    f"{x['per_step_us']:6.1f} us (CPU {x['per_step_cpu_us']:6.1f} us)   x single per step: "
                    f"wall {wall:4.2f}, CPU {cpu:4.2f}"
                )
    summary = {}
    for name in cases:
        summary[name] = {
            f"{key}_ratio_median": statistics.median(r[name][key] / r["single FMU"][key] for r in rounds)
            for key in ("per_step_us", "per_step_cpu_us", "whole_s", "whole_cpu_s")
        }
    print(
        f"medians over {args.rounds} rounds of {args.steps} steps, x the single FMU (target <= {TARGET:g}):"
    )
    for name, x in summary.items():
        print(
            f"    {name:<22} per step: wall {x['per_step_us_ratio_median']:4.2f}, CPU "
            f"{x['per_step_cpu_us_ratio_median']:4.2f}   whole command: wall "
            f"{x['whole_s_ratio_median']:4.2f}, CPU {x['whole_cpu_s_ratio_median']:4.2f}"
        )
    if args.json:
        args.json.write_text(
            json.dumps({"rounds": rounds, "summary": summary, "steps": args.steps}, indent=2)
        )
    worst = max(x["per_step_cpu_us_ratio_median"] for n, x in summary.items() if n != "single FMU")
    return 0 if worst <= TARGET else 1


if __name__ == "__main__":
    sys.exit(main())
