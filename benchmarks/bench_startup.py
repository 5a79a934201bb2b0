"""Start-up and shutdown of a run: a run of two steps, as a whole command and in phases.

Run from the project root:

    .venv/bin/python benchmarks/bench_startup.py                 # every placement, 3 rounds
    .venv/bin/python benchmarks/bench_startup.py --repeat 5 --only inprocess
    .venv/bin/python benchmarks/bench_startup.py --only inprocess --stop 0   # the whole case 2
    .venv/bin/python benchmarks/bench_startup.py --json startup.json

The scenario is a copy of scenarios/paper/case2_event.toml (``--scenario`` for another) cut to two
steps (its events dropped; ``--stop T`` for another stop time, ``--stop 0`` for the whole run), so
what a command costs is its start-up and its shutdown. Each round runs, as a subprocess each and
interleaved:

- ``command``: ``auv-cosim run SHORT --agents inprocess|processes [--agents-per-process 4]
  --no-progress`` (bench_bars.timed: wall time, and CPU time of the command and of every process it
  waited for: the recorder's writer, the agent processes);
- ``phases``: the same command in a fresh interpreter (``orchestrator.cli.main`` on the same
  arguments, a step observer added to its ``run_scenario`` call), timed on the system-wide monotonic
  clock: from the spawn of the interpreter to the end of the ``run`` verb's imports (``imports``),
  to the agents up (``to_agents_up``: the scenario loaded, the FMUs opened, the agents built; for a
  process placement every agent process started and past its barrier: that is the start-up of
  ``auv-cosim agent``, which these processes run), to the first step's observation
  (``to_first_step``); from the last step's observation to the run directory written (``results``:
  the recorder's writer process finishing, summary.json) and to the interpreter's exit (``exit``:
  the summary printed, the agent processes stopped, the interpreter's finalization).

The 1-minute load average is printed beside every round; on a shared machine compare commands of the
same round. CPU time is what the neighbours' load changes least.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_bars import CASE2, run_cmd, timed  # the whole-command timer of the speed bars
from bench_scale import scenario_copy  # a scenario cut to a stop time, its events inside it kept

PLACEMENTS = {
    "inprocess": ["--agents", "inprocess"],
    "group": ["--agents", "processes", "--agents-per-process", "4"],
    "per-agent": ["--agents", "processes"],
}

# The phases child: argv = the `auv-cosim run` arguments; runs the command's own main (the program's
# command line) with a step observer added to its run_scenario call; prints one JSON line of
# time.monotonic() marks at exit (CLOCK_MONOTONIC: the same clock in the parent on Linux).
_PHASES_SOURCE = """
import atexit, json, os, sys, time
marks = {}
atexit.register(lambda: os.write(1, (json.dumps(marks) + "\\n").encode()))
import orchestrator.cli
import orchestrator.runtime.cli as run_cli  # the modules of the run verb, as `auv-cosim run` imports them
marks["imports"] = time.monotonic()

class Marks:
    def start(self, *args, **kwargs):
        marks["agents_up"] = time.monotonic()
    def __call__(self, k, *args):
        marks.setdefault("first_step", time.monotonic())
        marks["last_step"] = time.monotonic()
    def finish(self, summary):
        marks["results"] = time.monotonic()

run_scenario = run_cli.run_scenario
run_cli.run_scenario = lambda *a, observers=(), **k: run_scenario(*a, observers=[*observers, Marks()], **k)
sys.argv = ["auv-cosim", *sys.argv[1:]]
sys.exit(orchestrator.cli.main())
"""


def phases(scenario: Path, out: Path, placement: str) -> dict[str, float]:
    """One run in a fresh interpreter: the phases' durations [s] (module docstring)."""
    t0 = time.monotonic()
    proc = subprocess.run(
        [sys.executable, "-c", _PHASES_SOURCE, *run_cmd(scenario, out, *PLACEMENTS[placement])[1:]],
        capture_output=True,
        text=True,
    )
    t_exit = time.monotonic()
    if proc.returncode != 0:
        raise RuntimeError(f"phases {placement}: exited {proc.returncode}: {proc.stderr[-2000:]}")
    m = json.loads(proc.stdout.strip().splitlines()[-1])
    return {
        "imports": m["imports"] - t0,
        "to_agents_up": m["agents_up"] - t0,
        "to_first_step": m["first_step"] - t0,
        "results": m["results"] - m["last_step"],
        "exit": t_exit - m["last_step"],
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", type=Path, default=CASE2)
    parser.add_argument(
        "--stop", type=float, default=None, help="stop time [s] (default: two steps; the scenario's own: 0)"
    )
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--only", choices=tuple(PLACEMENTS), action="append", default=None)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    only = args.only or list(PLACEMENTS)
    print(f"PYTHONDONTWRITEBYTECODE={os.environ.get('PYTHONDONTWRITEBYTECODE', '')!r}", flush=True)
    results: dict[str, dict[str, list[float]]] = {p: {} for p in only}
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        step = float(tomllib.loads(args.scenario.read_text())["simulation"]["step"])
        stop = 2 * step if args.stop is None else (args.stop or None)
        short, _, steps = scenario_copy(args.scenario, stop, tmp)
        for rnd in range(args.repeat):
            for placement in only:
                out = tmp / f"{placement}-{rnd}"
                wall, cpu = timed(run_cmd(short, out, *PLACEMENTS[placement]), placement)
                ph = phases(short, tmp / f"{placement}-{rnd}-phases", placement)
                load = os.getloadavg()[0]
                row = {"command_wall_s": wall, "command_cpu_s": cpu, **ph, "load": load}
                for key, value in row.items():
                    results[placement].setdefault(key, []).append(value)
                text = ", ".join(f"{k} {v:.3f}" for k, v in row.items() if k != "load")
                print(f"round {rnd} {placement:<10} ({steps} steps): {text}; load {load:.2f}", flush=True)
    print("median over the rounds:")
    for placement, row in results.items():
        text = ", ".join(f"{k} {statistics.median(v):.3f}" for k, v in row.items())
        print(f"  {placement:<10} {text}")
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
