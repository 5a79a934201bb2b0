"""In-process benchmark: the paper's case 2 (4 vehicles, 200 s, h = 0.01 s) with ``--agents inprocess``.

Run from the project root:

    .venv/bin/python benchmarks/bench_inprocess.py               # timed run(s) + one profiled run
    .venv/bin/python benchmarks/bench_inprocess.py --no-profile  # timed run(s) only
    .venv/bin/python benchmarks/bench_inprocess.py --json out.json
    .venv/bin/python benchmarks/bench_inprocess.py --no-profile --steps 2010   # the first 2,010 steps

``--steps`` is for load-independent instruction counts: run it under valgrind --tool=callgrind with
2,010 and with 10 steps and subtract (benchmarks/README.md, "In-process performance").

Prints steps/s and the speed against real time, from the wall clock and from the process's CPU time
(``time.process_time``: user + sys of this process and its threads; the recorder's writer
subprocess is not included, its CPU is reported apart from ``resource.getrusage(RUSAGE_CHILDREN)``),
and the CPU of the master's step loop alone (``LoopClock``, a step observer: from the first step's
end to the last's, without the set-up and the teardown).
On a shared machine the CPU figure is the stable one; the wall figure is what the target is about.

The profile (pyinstrument, a sampling profiler, when installed; otherwise cProfile) attributes every
sample to a component by the innermost project frame of its stack: agents (agents/*.py), plants
(orchestrator/fmi/, FMPy and the FMU), network, recorder, host (orchestrator/hosting/host.py),
events, master (orchestrator/runtime/master.py), other.

Target: >= 40x real time, i.e. the 20,000 steps in under 5 s.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy: no spinning BLAS threads

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from orchestrator.runtime.master import run_scenario
from orchestrator.runtime.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_SCENARIO = ROOT / "scenarios" / "paper" / "case2_event.toml"

COMPONENTS = (  # (component, path fragment), first match from the innermost frame outwards
    ("plants", "orchestrator/fmi/"),
    ("plants", "orchestrator/runtime/disturbance_fmus.py"),
    ("plants", "fmpy"),
    ("network", "orchestrator/runtime/network.py"),
    ("recorder", "orchestrator/runtime/recorder.py"),
    ("events", "orchestrator/runtime/events.py"),
    ("host", "orchestrator/hosting/host.py"),
    ("agents", "/agents/"),
    ("master", "orchestrator/runtime/master.py"),
)


def component_of(path: str) -> str | None:
    """The component of a source file (agents are split per module: agents/consensus.py, ...)."""
    p = path.replace("\\", "/")
    for name, frag in COMPONENTS:
        if frag in p:
            if name == "agents":
                return "agents/" + p.rsplit("/", 1)[-1]
            return name
    return None


def _load(scenario_path: Path, steps: int | None):
    """The scenario, cut to its first ``steps`` steps when given (for instruction counts)."""
    scenario = load_scenario(scenario_path)
    if steps is not None:
        sim = dataclasses.replace(scenario.simulation, stop_time=steps * scenario.simulation.step)
        scenario = dataclasses.replace(scenario, simulation=sim)
    return scenario


class LoopClock:
    """A step observer of the master's loop: the process's CPU time at its first and at its last
    call, so the loop's CPU apart from the set-up and teardown (one call of ``observe`` per step
    more than the run makes without it: the same for every tree it compares)."""

    def __init__(self) -> None:
        self.first: float | None = None
        self.last = 0.0
        self.calls = 0

    def start(self, *args, **kwargs) -> None:
        pass

    def finish(self, summary: dict) -> None:
        pass

    def __call__(self, k, *args) -> None:
        self.last = time.process_time()
        if self.first is None:
            self.first = self.last
        self.calls += 1

    def loop_cpu_s(self) -> float:
        """CPU [s] from the end of the first step to the end of the last (calls - 1 steps)."""
        return self.last - self.first if self.first is not None else 0.0


def timed_run(scenario_path: Path, out: Path, steps: int | None = None) -> dict:
    scenario = _load(scenario_path, steps)
    clock = LoopClock()
    c0 = time.process_time()
    ch0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    w0 = time.perf_counter()
    result = run_scenario(scenario, agents="inprocess", out_dir=out, observers=[clock])
    wall = time.perf_counter() - w0
    cpu = time.process_time() - c0
    ch1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if not result.completed:
        raise SystemExit(f"case 2 did not complete: {result.stopped_reason}")
    sim_time = result.stop_time
    return {
        "steps": result.step,
        "sim_time_s": sim_time,
        "wall_s": wall,
        "cpu_s": cpu,
        "loop_cpu_s": clock.loop_cpu_s(),
        "loop_cpu_us_per_step": 1e6 * clock.loop_cpu_s() / max(clock.calls - 1, 1),
        "children_cpu_s": (ch1.ru_utime + ch1.ru_stime) - (ch0.ru_utime + ch0.ru_stime),
        "steps_per_s_wall": result.step / wall,
        "steps_per_s_cpu": result.step / cpu,
        "realtime_wall": sim_time / wall,
        "realtime_cpu": sim_time / cpu,
    }


def _walk_pyinstrument(frame, current: str, acc: dict[str, float]) -> None:
    comp = component_of(frame.file_path or "") or current
    child_time = 0.0
    for child in frame.children:
        _walk_pyinstrument(child, comp, acc)
        child_time += child.time
    acc[comp] = acc.get(comp, 0.0) + max(frame.time - child_time, 0.0)


def profiled_run(scenario_path: Path, out: Path, steps: int | None = None) -> dict:
    scenario = _load(scenario_path, steps)
    acc: dict[str, float] = {}
    try:
        from pyinstrument import Profiler
    except ImportError:
        Profiler = None
    if Profiler is not None:
        prof = Profiler(interval=0.0005)
        prof.start()
        run_scenario(scenario, agents="inprocess", out_dir=out)
        session = prof.stop()
        root = session.root_frame()
        _walk_pyinstrument(root, "other", acc)
        tool = "pyinstrument"
    else:  # cProfile: self time of each function, by its file
        import cProfile
        import pstats

        pr = cProfile.Profile()
        pr.enable()
        run_scenario(scenario, agents="inprocess", out_dir=out)
        pr.disable()
        st = pstats.Stats(pr)
        for (path, _line, _fn), (_cc, _nc, tt, _ct, _callers) in st.stats.items():
            comp = component_of(path) or "other"
            acc[comp] = acc.get(comp, 0.0) + tt
        tool = "cProfile (self time by file; the C calls count as other)"
    total = sum(acc.values()) or 1.0
    acc["agents (all)"] = sum(v for k, v in acc.items() if k.startswith("agents/"))
    return {
        "tool": tool,
        "components_s": dict(sorted(acc.items(), key=lambda kv: -kv[1])),
        "components_pct": {k: 100.0 * v / total for k, v in sorted(acc.items(), key=lambda kv: -kv[1])},
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", type=Path, default=DEFAULT_SCENARIO)
    ap.add_argument("--repeat", type=int, default=1, help="timed runs; the fastest (by CPU) is reported")
    ap.add_argument("--no-profile", action="store_true", help="skip the profiled run")
    ap.add_argument("--out", type=Path, default=None, help="run directory (default: a temporary one)")
    ap.add_argument("--json", type=Path, default=None, help="write all numbers here")
    ap.add_argument(
        "--steps",
        type=int,
        default=None,
        help="run only the first N steps (instruction counts under callgrind: see README)",
    )
    args = ap.parse_args()

    tmp = tempfile.TemporaryDirectory(prefix="bench_inprocess_")
    base = args.out or Path(tmp.name)
    print(f"load average at start: {os.getloadavg()[0]:.2f}")
    runs = [timed_run(args.scenario, base / f"run{i}", args.steps) for i in range(args.repeat)]
    best = min(runs, key=lambda r: r["cpu_s"])
    print(f"scenario: {args.scenario}")
    print(f"steps: {best['steps']}, simulated {best['sim_time_s']:g} s")
    for i, r in enumerate(runs):
        print(
            f"run {i}: wall {r['wall_s']:.2f} s ({r['steps_per_s_wall']:,.0f} steps/s, "
            f"{r['realtime_wall']:.1f}x real time), CPU {r['cpu_s']:.2f} s ({r['steps_per_s_cpu']:,.0f} "
            f"steps/s, {r['realtime_cpu']:.1f}x real time), of which the loop {r['loop_cpu_s']:.2f} s "
            f"({r['loop_cpu_us_per_step']:.1f} us per step), recorder writer subprocess CPU "
            f"{r['children_cpu_s']:.2f} s"
        )
    print(
        f"target: >= 40x real time (wall); best run (lowest CPU): {best['realtime_wall']:.1f}x wall, "
        f"{best['realtime_cpu']:.1f}x CPU"
    )
    result: dict = {"runs": runs, "best": best, "load_average_start": os.getloadavg()[0]}
    if not args.no_profile:
        prof = profiled_run(args.scenario, base / "profiled", args.steps)
        result["profile"] = prof
        print(f"profile ({prof['tool']}), share of the profiled run's samples:")
        pct, secs = prof["components_pct"], prof["components_s"]
        for comp in pct:
            if comp.startswith("agents/"):
                continue
            print(f"  {comp:22s} {pct[comp]:5.1f} %  ({secs[comp]:.2f} s)")
            if comp == "agents (all)":
                for sub in (c for c in pct if c.startswith("agents/")):
                    print(f"    {sub:20s} {pct[sub]:5.1f} %  ({secs[sub]:.2f} s)")
    print(f"load average at end: {os.getloadavg()[0]:.2f}")
    result["load_average_end"] = os.getloadavg()[0]
    if args.json:
        args.json.write_text(json.dumps(result, indent=2), encoding="utf-8")
    tmp.cleanup()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
