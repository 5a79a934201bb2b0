"""Study executor benchmark: a 16-variant `experiment sweep` inline against a LocalCluster of 2 workers.

Run from the project root:

    .venv/bin/python benchmarks/bench_study.py              # 3 back-to-back pairs + the task overhead
    .venv/bin/python benchmarks/bench_study.py --repeat 5 --json out.json

What is timed:

1. The whole command, as a user runs it: ``auv-cosim experiment sweep
   scenarios/examples/quick_formation.toml`` with ``--set agent.follower.trigger.chi_min=0.15,0.2,
   0.25,0.3 --set agent.follower.trigger.chi_max=0.5,0.6,0.7,0.8`` (16 variants of 20 s simulated,
   three vehicles), once with ``--jobs 1`` (inline) and once with ``--jobs 2`` (a LocalCluster of
   two worker processes, started and closed by the command), back to back, each into a fresh
   output directory (nothing resumed), ``--repeat`` times. Each pair's wall times and their ratio
   (inline / cluster) are reported; results.csv must be byte-identical across every run.
2. The executor's per-task overhead, two ways: (a) 16 trivial tasks (a function returning its
   argument) on a LocalCluster of 2 workers that is already up, wall time / 16; (b) from the sweep
   pairs: (cluster wall - inline wall / 2) / 16, the time the cluster command spends per task beyond
   a perfect 2-way split of the inline command (this includes starting and closing the cluster and
   the workers' first imports, so it is the pessimistic figure). The CPU time of both commands (user
   + sys, the worker processes included) is printed too: (cluster CPU - inline CPU) / 16 is the
   executor's cost per task that the neighbours' load does not change.

The 1-minute load average is printed before and after each pair: the machine is shared (2 cores),
and a neighbour's job takes a core from the cluster and not from the inline run.

Targets: the cluster command >= 1.7x faster than inline on 2 cores; executor overhead < 50 ms per task.

``--montecarlo N`` measures instead the whole `auv-cosim experiment montecarlo
scenarios/studies/case2_lossy_montecarlo.toml --runs N` command (a LocalCluster of one worker per
core) with ``--run-files all`` (every run directory as `auv-cosim run` writes it) and with
``--run-files summary`` (the default: scenario.toml, summary.json and the rows; no timeseries.csv,
messages.csv or writer process), back to back into fresh output directories, ``--repeat`` times:
wall and CPU time (user + sys of the command, its workers and their children), the load average
before and after, and results.csv checked byte-identical.

``--read-back [SCENARIO]`` (default scenarios/paper/case2_event.toml) measures instead what a study's
worker saves per run by taking a fresh run's time series from the recorder's memory
(``orchestrator.analysis.study.run_or_load``) instead of parsing its timeseries.csv back
(``load_run``): the CPU time (``time.process_time``, load-independent but for cache effects) of the
run in this process, of the recorder's writer subprocess, and of ``load_run`` on the run directory,
``--repeat`` times; the Run from memory is checked equal to the one read back, column by column.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from orchestrator.analysis.executor import Executor, Task  # noqa: E402 (after the path set-up)

QUICK = ROOT / "scenarios" / "examples" / "quick_formation.toml"
MONTECARLO = ROOT / "scenarios" / "studies" / "case2_lossy_montecarlo.toml"
AXES = ("agent.follower.trigger.chi_min=0.15,0.2,0.25,0.3", "agent.follower.trigger.chi_max=0.5,0.6,0.7,0.8")
VARIANTS = 16


def identity(x: int) -> int:
    return x


def sweep_wall(out: Path, jobs: int) -> tuple[float, float]:
    """Wall time and CPU time (user + sys of the command and its worker processes) [s] of the whole
    sweep command (a fresh process, as a user runs it)."""
    cmd = [sys.executable, "-m", "orchestrator.cli", "experiment", "sweep", str(QUICK), "--no-progress"]
    for axis in AXES:
        cmd += ["--set", axis]
    return command_time([*cmd, "--jobs", str(jobs), "--out", str(out)])


def montecarlo_pairs(runs: int, repeat: int) -> list[dict]:
    """The Monte-Carlo command with --run-files all, then summary, back to back, ``repeat`` times."""
    cmd = [sys.executable, "-m", "orchestrator.cli", "experiment", "montecarlo", str(MONTECARLO)]
    cmd += ["--runs", str(runs), "--no-progress"]
    pairs, reference = [], None
    with tempfile.TemporaryDirectory(prefix="bench-montecarlo-") as tmp:
        for i in range(repeat):
            pair: dict = {"runs": runs, "load_before": os.getloadavg()[0]}
            for files in ("all", "summary"):
                out = Path(tmp) / f"{files}{i}"
                pair[f"{files}_wall_s"], pair[f"{files}_cpu_s"] = command_time(
                    [*cmd, "--run-files", files, "--out", str(out)]
                )
                data = (out / "results.csv").read_bytes()
                reference = reference or data
                assert data == reference, f"{out}: results.csv differs"
            pair["load_after"] = os.getloadavg()[0]
            pairs.append(pair)
            print(
                f"pair {i + 1}, {runs} runs: --run-files all {pair['all_wall_s']:.1f} s wall, "
                f"{pair['all_cpu_s']:.1f} s CPU; summary {pair['summary_wall_s']:.1f} s wall, "
                f"{pair['summary_cpu_s']:.1f} s CPU ({pair['all_cpu_s'] / pair['summary_cpu_s']:.2f}x less "
                f"CPU); per run {pair['summary_cpu_s'] / runs:.2f} s CPU; load {pair['load_before']:.1f} -> "
                f"{pair['load_after']:.1f}; results.csv byte-identical",
                flush=True,
            )
    return pairs


def command_time(cmd: list[str]) -> tuple[float, float]:
    """Wall time and CPU time (user + sys of the command and every child it waited for) [s]."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=ROOT)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def trivial_overhead(n: int = VARIANTS) -> dict:
    """Per-task wall time [s] of n trivial tasks, inline and on a 2-worker LocalCluster already up."""
    tasks = [Task(f"t{i}", identity, (i,)) for i in range(n)]
    out = {}
    for label, jobs in (("inline", 1), ("cluster", 2)):
        with Executor(jobs=jobs) as ex:
            ex.wait_ready()
            if ex.client is not None:
                ex.client.wait_for_workers(2, timeout=120)
                ex.run(tasks)  # warm: the first round trip to each worker
            t0 = time.perf_counter()
            outcomes = ex.run(tasks)
            out[label] = (time.perf_counter() - t0) / n
            assert [o.value for o in outcomes] == list(range(n))
    return out


def read_back(scenario_path: Path, repeat: int) -> list[dict]:
    """CPU [s] of one in-process run, of its writer subprocess, and of load_run on its directory."""
    import numpy as np

    from orchestrator.analysis.rundir import load_run
    from orchestrator.analysis.study import run_or_load
    from orchestrator.runtime.scenario import load_scenario

    scenario = load_scenario(scenario_path)
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-readback-") as tmp:
        for i in range(repeat):
            out = Path(tmp) / f"run{i}"
            load0 = os.getloadavg()[0]
            child0 = resource.getrusage(resource.RUSAGE_CHILDREN)
            c0 = time.process_time()
            memory = run_or_load(scenario, out)
            run_cpu = time.process_time() - c0
            child1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            c0, w0 = time.process_time(), time.perf_counter()
            disk = load_run(out)
            read_cpu, read_wall = time.process_time() - c0, time.perf_counter() - w0
            for name, col in disk.columns.items():
                assert np.array_equal(memory.columns[name], col, equal_nan=True), name
            writer = (child1.ru_utime - child0.ru_utime) + (child1.ru_stime - child0.ru_stime)
            row = {
                "run_cpu_s": run_cpu,
                "writer_cpu_s": writer,
                "load_run_cpu_s": read_cpu,
                "load_run_wall_s": read_wall,
                "timeseries_mb": (out / "timeseries.csv").stat().st_size / 1e6,
                "load_average_1min": load0,
            }
            rows.append(row)
            print(
                f"run {i + 1}: run CPU {run_cpu:.2f} s + writer subprocess {writer:.2f} s; load_run of "
                f"its {row['timeseries_mb']:.0f} MB timeseries.csv: CPU {read_cpu:.2f} s (wall "
                f"{read_wall:.2f} s), {100 * read_cpu / (run_cpu + writer):.0f} % of the run's CPU; "
                f"load {load0:.1f}",
                flush=True,
            )
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3, metavar="N", help="back-to-back pairs (default 3)")
    parser.add_argument("--json", type=Path, default=None, metavar="FILE", help="write every number here")
    parser.add_argument(
        "--read-back",
        nargs="?",
        type=Path,
        const=ROOT / "scenarios" / "paper" / "case2_event.toml",
        default=None,
        metavar="SCENARIO",
        help="the CPU a study saves per run by not parsing timeseries.csv back (see above)",
    )
    parser.add_argument(
        "--montecarlo",
        type=int,
        default=None,
        metavar="N",
        help="the case-2 Monte-Carlo command over N runs, --run-files all against summary (see above)",
    )
    args = parser.parse_args()
    if args.montecarlo is not None:
        pairs = montecarlo_pairs(args.montecarlo, args.repeat)
        if args.json:
            args.json.write_text(json.dumps(pairs, indent=2))
        return 0
    if args.read_back is not None:
        rows = read_back(args.read_back, args.repeat)
        if args.json:
            args.json.write_text(json.dumps(rows, indent=2))
        return 0
    pairs = []
    reference = None
    with tempfile.TemporaryDirectory(prefix="bench-study-") as tmp:
        for i in range(args.repeat):
            load0 = os.getloadavg()[0]
            inline, inline_cpu = sweep_wall(Path(tmp) / f"inline{i}", 1)
            cluster, cluster_cpu = sweep_wall(Path(tmp) / f"cluster{i}", 2)
            load1 = os.getloadavg()[0]
            for where in (f"inline{i}", f"cluster{i}"):
                data = (Path(tmp) / where / "results.csv").read_bytes()
                reference = reference or data
                assert data == reference, f"{where}: results.csv differs"
            pair = {
                "inline_s": inline,
                "cluster_s": cluster,
                "ratio": inline / cluster,
                "overhead_per_task_s": (cluster - inline / 2) / VARIANTS,
                "inline_cpu_s": inline_cpu,
                "cluster_cpu_s": cluster_cpu,
                "cpu_overhead_per_task_s": (cluster_cpu - inline_cpu) / VARIANTS,
                "load_before": load0,
                "load_after": load1,
            }
            pairs.append(pair)
            print(
                f"pair {i + 1}: inline {inline:6.2f} s, cluster (2 workers) {cluster:6.2f} s, ratio "
                f"{pair['ratio']:.2f}x; (cluster - inline/2) / {VARIANTS} = "
                f"{1000 * pair['overhead_per_task_s']:.0f} ms/task; CPU {inline_cpu:.1f} s / "
                f"{cluster_cpu:.1f} s ({1000 * pair['cpu_overhead_per_task_s']:.0f} ms/task more); "
                f"load {load0:.1f} -> {load1:.1f}",
                flush=True,
            )
    trivial = trivial_overhead()
    print(
        f"{VARIANTS} trivial tasks: inline {1e6 * trivial['inline']:.0f} us/task, LocalCluster of 2 "
        f"(already up) {1000 * trivial['cluster']:.2f} ms/task"
    )
    print("results.csv byte-identical across every run: yes")
    if args.json:
        args.json.write_text(json.dumps({"pairs": pairs, "trivial_per_task_s": trivial}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
