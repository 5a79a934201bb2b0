"""Live view benchmark: the paper's case 2 with ``--live`` and no client against the same run without.

Run from the project root:

    .venv/bin/python benchmarks/bench_live.py                        # in process, 3 pairs
    .venv/bin/python benchmarks/bench_live.py --agents processes --pairs 3
    .venv/bin/python benchmarks/bench_live.py --export               # also time the MCAP export
    .venv/bin/python benchmarks/bench_live.py --json out.json

Each pair is one run without and one with a live view (a Foxglove WebSocket server on a free
loopback port, no client), back to back, the order alternating from pair to pair so that a drift
of the machine's speed does not favour either; each run in a fresh process (``auv-cosim run``, as a
user runs it). Prints every wall time of the whole command (from the process's start to its exit:
the imports, the SDK's server started and stopped, the run, its files), the run's own wall time
(``wall_time_s`` in summary.json: setup, the loop and the files) and CPU time (the run's process
and those it waited for: the recorder's writer, the agent processes), the ratios of each pair and
their medians, the load average, and checks that the two runs of a pair wrote the same
timeseries.csv and messages.csv. Target: median wall ratio of the whole commands <= 1.05. On a
machine shared with other jobs the CPU ratio is the steadier figure.

``--export``: then the time of ``auv-cosim export RUN_DIR --format mcap`` on the last run and the
size of the recording.

``--parts``: instead, the live view's own parts inside one process (the agents in process): after a
warm-up run, ``--pairs`` pairs of ``run_scenario`` without and with a live view (no client; the
order alternating), each run's wall and process CPU time, and per live run the wall and CPU of
creating the live view (the SDK's import in the first, its server), of its ``start`` and
``finish``, the worker's turns, and the CPU of the process's other threads (the worker, the SDK's
server threads); then the loop's call with no client timed alone.
"""

from __future__ import annotations

import argparse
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
DEFAULT_SCENARIO = ROOT / "scenarios" / "paper" / "case2_event.toml"


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def run(scenario: Path, out: Path, agents: str, live: bool) -> tuple[float, float, float]:
    """The whole command's wall time, the run's wall time (summary.json) and the CPU time of its
    process and the processes it waited for (the recorder's writer, agent processes) [s]."""
    cmd = [sys.executable, "-m", "orchestrator.cli", "run", str(scenario), "--agents", agents]
    cmd += ["--out", str(out), "--no-progress", *(["--live", "0"] if live else [])]
    cpu0 = _children_cpu()
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    return wall, json.loads((out / "summary.json").read_text())["wall_time_s"], _children_cpu() - cpu0


def same(a: Path, b: Path) -> bool:
    return all((a / n).read_bytes() == (b / n).read_bytes() for n in ("timeseries.csv", "messages.csv"))


def _threads_cpu() -> dict[str, float]:
    """CPU time [s] of each thread of this process but the main one, by name (Linux /proc)."""
    out: dict[str, float] = {}
    tick = os.sysconf("SC_CLK_TCK")
    for tid in os.listdir("/proc/self/task"):
        if int(tid) == os.getpid():
            continue
        fields = Path(f"/proc/self/task/{tid}/stat").read_text().rsplit(")", 1)[1].split()
        name = Path(f"/proc/self/task/{tid}/comm").read_text().strip()
        out[name] = out.get(name, 0.0) + (int(fields[11]) + int(fields[12])) / tick
    return out


def parts(scenario_path: Path, pairs: int) -> dict:
    """``--parts`` (module docstring)."""
    import timeit

    from orchestrator.runtime.live import LiveView
    from orchestrator.runtime.master import run_scenario
    from orchestrator.runtime.scenario import load_scenario

    def clocks() -> tuple[float, float]:
        return time.perf_counter(), time.process_time()

    def since(mark: tuple[float, float]) -> tuple[float, float]:
        now = clocks()
        return now[0] - mark[0], now[1] - mark[1]

    class Timed(LiveView):
        """The live view with its start and finish timed."""

        def start(self, *args, **kwargs) -> None:
            mark = clocks()
            super().start(*args, **kwargs)
            self.start_time = since(mark)

        def finish(self, summary) -> None:
            mark = clocks()
            super().finish(summary)
            self.finish_time = since(mark)

    scenario = load_scenario(scenario_path)
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        run_scenario(scenario, agents="inprocess", out_dir=Path(tmp) / "warm-up")
        for i in range(pairs):
            for live in (False, True) if i % 2 == 0 else (True, False):
                mark = clocks()
                view = Timed(port=0) if live else None
                create = since(mark)
                threads0 = _threads_cpu()
                try:
                    out = Path(tmp) / f"{i}-{int(live)}"
                    run_scenario(scenario, agents="inprocess", out_dir=out, observers=[view] if view else [])
                finally:
                    if view is not None:
                        view.close()
                wall, cpu = since(mark)
                row: dict = {"live": live, "wall": wall, "cpu": cpu}
                text = f"pair {i + 1} {'--live' if live else 'without'}: wall {wall:.2f} s, CPU {cpu:.2f} s"
                if view is not None:
                    after = _threads_cpu()
                    row |= {"create": create, "start": view.start_time, "finish": view.finish_time}
                    row |= {
                        "wakes": view.wakes,
                        "threads": {n: c - threads0.get(n, 0.0) for n, c in after.items()},
                    }
                    times = ", ".join(
                        f"{k} {1e3 * row[k][0]:.1f}/{1e3 * row[k][1]:.1f} ms"
                        for k in ("create", "start", "finish")
                    )
                    threads = ", ".join(f"{n} {c:.2f} s" for n, c in sorted(row["threads"].items()))
                    text += f"; wall/CPU: {times}; worker turns {view.wakes}; other threads' CPU: {threads}"
                runs.append(row)
                print(text, flush=True)
        view = LiveView(port=0)
        try:
            view.start(scenario, {n: () for n in scenario.names}, [], [])
            step = (1, 0.01, {}, {}, {}, {}, [])
            n = 200_000
            call = timeit.timeit(lambda: view(*step), number=n) / n
            empty = timeit.timeit(lambda: None, number=n) / n
            view.finish({"step": 0})
        finally:
            view.close()
    print(f"the loop's call with no client: {call * 1e9:.0f} ns (an empty call {empty * 1e9:.0f} ns)")
    return {"runs": runs, "call_ns": call * 1e9, "empty_call_ns": empty * 1e9, "load": os.getloadavg()}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", type=Path, default=DEFAULT_SCENARIO)
    p.add_argument("--agents", choices=("inprocess", "processes"), default="inprocess")
    p.add_argument("--pairs", type=int, default=3)
    p.add_argument("--export", action="store_true", help="also time the MCAP export of the last run")
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--parts", action="store_true", help="the live view's own parts, in one process")
    args = p.parse_args()
    if args.parts:
        result = parts(args.scenario, args.pairs)
        print(f"load average {' '.join(f'{x:.2f}' for x in result['load'])}")
        if args.json:
            args.json.write_text(json.dumps(result, indent=2) + "\n")
        return 0
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.pairs):
            order = (False, True) if i % 2 == 0 else (True, False)
            walls, runs, cpus = {}, {}, {}
            for live in order:
                walls[live], runs[live], cpus[live] = run(
                    args.scenario, Path(tmp) / f"{i}-{int(live)}", args.agents, live
                )
            identical = same(Path(tmp) / f"{i}-0", Path(tmp) / f"{i}-1")
            rows.append(
                {
                    "without": walls[False],
                    "live": walls[True],
                    "ratio": walls[True] / walls[False],
                    "run_without": runs[False],
                    "run_live": runs[True],
                    "run_ratio": runs[True] / runs[False],
                    "cpu_without": cpus[False],
                    "cpu_live": cpus[True],
                    "cpu_ratio": cpus[True] / cpus[False],
                    "load": os.getloadavg()[0],
                }
            )
            print(
                f"pair {i + 1}: command without {walls[False]:.2f} s, --live {walls[True]:.2f} s, "
                f"ratio {rows[-1]['ratio']:.3f}; run (summary.json) {runs[False]:.2f} s, "
                f"{runs[True]:.2f} s, ratio {rows[-1]['run_ratio']:.3f}; "
                f"CPU {cpus[False]:.2f} s, {cpus[True]:.2f} s, "
                f"ratio {rows[-1]['cpu_ratio']:.3f}; load {rows[-1]['load']:.1f}; same files: {identical}",
                flush=True,
            )
            if not identical:
                print("the files differ", file=sys.stderr)
                return 1
        result = {
            "scenario": str(args.scenario.relative_to(ROOT)),
            "agents": args.agents,
            "pairs": rows,
            "median_ratio": statistics.median(r["ratio"] for r in rows),
            "median_run_ratio": statistics.median(r["run_ratio"] for r in rows),
            "median_cpu_ratio": statistics.median(r["cpu_ratio"] for r in rows),
            "load": os.getloadavg(),
        }
        print(
            f"median ratio --live / without: command wall {result['median_ratio']:.3f} (target <= 1.05), "
            f"run wall {result['median_run_ratio']:.3f}, CPU {result['median_cpu_ratio']:.3f}; "
            f"load average {' '.join(f'{x:.2f}' for x in result['load'])}"
        )
        if args.export:
            last = Path(tmp) / f"{args.pairs - 1}-0"
            t0 = time.perf_counter()
            subprocess.run(
                [sys.executable, "-m", "orchestrator.cli", "export", str(last), "--format", "mcap"],
                check=True,
                cwd=ROOT,
                stdout=subprocess.DEVNULL,
            )
            result["export_s"] = time.perf_counter() - t0
            result["mcap_bytes"] = (last / "run.mcap").stat().st_size
            print(f"export --format mcap: {result['export_s']:.1f} s, {result['mcap_bytes'] / 1e6:.1f} MB")
    if args.json:
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
