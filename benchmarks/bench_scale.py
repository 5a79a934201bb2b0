"""Scaling benchmark: whole `auv-cosim run` wall time against the number of vehicles and the placement
of the agents, with the bare Zenoh lock-step floor and each agent process's peak memory.

Run from the project root (about 10-20 minutes on 2 cores; --stop shortens every scenario):

    .venv/bin/python benchmarks/bench_scale.py
    .venv/bin/python benchmarks/bench_scale.py --fleets 4 32 --stop 20 --repeat 2

For each fleet (4: scenarios/paper/case2_event.toml, 9: scenarios/beyond/fleet9_chain.toml,
16: scenarios/scale/fleet16.toml, 32: scenarios/scale/fleet32.toml) the same scenario is run back to
back in every mode, as a user runs it (a fresh `auv-cosim run` process, the whole command timed):

- ``inprocess``: ``--agents inprocess``;
- ``per-agent``: ``--agents processes`` (one process per vehicle);
- ``groups-4``, ``groups-8``: ``--agents processes --agents-per-process 4`` / ``8``;

and, in the same run, the bare lock-step floor (benchmarks/bench_runtime.py ``bench_floor``: one
orchestrator and as many echo processes as the mode has agent processes, Zenoh only, no work) for
the same number of steps. Reported per run: wall time [s], x real time, the ratio to the in-process
run, and for process modes the ratio to (floor + in-process wall time) and the largest peak resident
memory of an agent process (VmHWM, which every agent process logs when it stops).
"""

from __future__ import annotations

import argparse
import json
import math
import re
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import tomli_w

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_runtime import bench_floor

ROOT = Path(__file__).resolve().parent.parent
CLI = str(Path(sys.executable).with_name("auv-cosim"))
FLEETS = {
    4: ROOT / "scenarios" / "paper" / "case2_event.toml",
    9: ROOT / "scenarios" / "beyond" / "fleet9_chain.toml",
    16: ROOT / "scenarios" / "scale" / "fleet16.toml",
    32: ROOT / "scenarios" / "scale" / "fleet32.toml",
}
MODES = {
    "inprocess": ["--agents", "inprocess"],
    "per-agent": ["--agents", "processes"],
    "groups-4": ["--agents", "processes", "--agents-per-process", "4"],
    "groups-8": ["--agents", "processes", "--agents-per-process", "8"],
}
PEAK = re.compile(r"peak resident memory (\d+) kB")


def scenario_copy(path: Path, stop: float | None, out: Path) -> tuple[Path, float, int]:
    """The scenario (a copy with stop_time = stop when given); its stop time and step count."""
    doc = tomllib.loads(path.read_text())
    if stop is not None:
        doc["simulation"]["stop_time"] = float(stop)
        doc["events"] = [e for e in doc.get("events", []) if e["time"] < stop]  # those inside the run
    target = out / path.name
    target.write_text(tomli_w.dumps(doc))
    sim = doc["simulation"]
    return target, float(sim["stop_time"]), round(sim["stop_time"] / sim["step"])


def processes_of(mode: str, vehicles: int) -> int:
    if mode == "per-agent":
        return vehicles
    if mode.startswith("groups-"):
        return math.ceil(vehicles / int(mode.split("-")[1]))
    return 0


def run_once(scenario: Path, mode: str, out: Path) -> dict:
    t0 = time.perf_counter()
    proc = subprocess.run(
        [CLI, "run", str(scenario), *MODES[mode], "--out", str(out), "--no-progress"],
        capture_output=True,
        text=True,
    )
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"{mode} on {scenario.name} exited {proc.returncode}: {proc.stderr[-2000:]}")
    peaks = [int(m) for f in (out / "agents").glob("*.log") for m in PEAK.findall(f.read_text())]
    return {"wall_s": wall, "peak_agent_kib": max(peaks) if peaks else None}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fleets", type=int, nargs="+", default=list(FLEETS), choices=list(FLEETS))
    parser.add_argument("--modes", nargs="+", default=list(MODES), choices=list(MODES))
    parser.add_argument("--stop", type=float, default=None, help="simulated time of every run [s]")
    parser.add_argument("--repeat", type=int, default=1, help="rounds over all modes (interleaved)")
    parser.add_argument("--json", type=Path, help="also write the results to this JSON file")
    args = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-scale-") as tmp:
        tmp = Path(tmp)
        for n in args.fleets:
            scenario, stop_time, steps = scenario_copy(FLEETS[n], args.stop, tmp)
            floors: dict[int, float] = {}
            for rnd in range(args.repeat):
                inproc_wall = None
                for mode in args.modes:
                    r = run_once(scenario, mode, tmp / f"{n}-{mode}-{rnd}")
                    r.update(vehicles=n, mode=mode, round=rnd, stop_time_s=stop_time, steps=steps)
                    r["x_real_time"] = stop_time / r["wall_s"]
                    if mode == "inprocess":
                        inproc_wall = r["wall_s"]
                    k = processes_of(mode, n)
                    if k:
                        if k not in floors:
                            floors[k] = bench_floor(k, steps)["wall_s"]
                        r["floor_wall_s"] = floors[k]
                        if inproc_wall is not None:
                            r["ratio_to_floor_plus_inprocess"] = r["wall_s"] / (floors[k] + inproc_wall)
                    if inproc_wall is not None:
                        r["ratio_to_inprocess"] = r["wall_s"] / inproc_wall
                    rows.append(r)
                    print(_line(r), flush=True)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))
    return 0


def _line(r: dict) -> str:
    def f(key: str, spec: str) -> str:
        v = r.get(key)
        return "-" if v is None else format(v, spec)

    return (
        f"| {r['vehicles']} | {r['mode']} | {r['stop_time_s']:g} | {r['wall_s']:.2f} | "
        f"{r['x_real_time']:.1f} | "
        f"{f('ratio_to_inprocess', '.2f')} | {f('floor_wall_s', '.2f')} | "
        f"{f('ratio_to_floor_plus_inprocess', '.2f')} | {f('peak_agent_kib', 'd')} |"
    )


if __name__ == "__main__":
    print(
        "| vehicles | mode | sim s | wall s | x real time | / inprocess | floor s "
        "| / (floor + inprocess) | peak agent KiB |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    sys.exit(main())
