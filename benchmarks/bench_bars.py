"""The speed bars as ratios, every whole command timed back to back in one run of this script.

Run from the project root:

    .venv/bin/python benchmarks/bench_bars.py                  # every bar, one round (~3-4 minutes)
    .venv/bin/python benchmarks/bench_bars.py --repeat 3       # three interleaved rounds
    .venv/bin/python benchmarks/bench_bars.py --only inprocess # case 2, the FMPy peer, 32 vehicles
    .venv/bin/python benchmarks/bench_bars.py --only zenoh     # without the --agent-link pipe rows
    .venv/bin/python benchmarks/bench_bars.py --json bars.json

Each round times, as a user runs them (a subprocess each, start-up included):

- ``peer``: FMPy's ``fmpy.ssp.simulate_ssp`` on an SSP of four bare AUV FMUs (the built-in
  auv5dof-fmi2 plant, no controllers, no connections: its loop sets the 8 inputs and reads the 10
  outputs of every FMU at every step) over the same 200 s at the same step as case 2;
- ``case2``: ``auv-cosim run scenarios/paper/case2_event.toml --agents inprocess``;
- ``case2-group``: the same with ``--agents processes --agents-per-process 4`` (one agent group
  process), and ``case2-per-agent`` (one process per agent); the bare Zenoh lock-step floor of one
  echo process (and of four) for the same number of steps (benchmarks/bench_runtime.py);
- ``fleet32`` / ``fleet32-groups-8``: scenarios/scale/fleet32.toml (32 vehicles, 60 s) in-process
  and in groups of 8 (four processes);
- ``case2-group-pipe``, ``case2-per-agent-pipe``, ``fleet32-groups-8-pipe`` (not with ``--only
  zenoh``): each process command again with ``--agent-link pipe``, right before or after its Zenoh
  twin (turn about from round to round); their bars are extra rows (``pipe: ...``);
- ``case2-group-no-busy-wait`` (and its pipe twin): the group again with ``--busy-wait-us 0``, the
  waits of the lock-step blocking at once (orchestrator/hosting/busywait.py), the control of what
  the default busy-wait gains: a ``control`` row, not a bar.

The bars (each a ratio of two commands of the same round):

| bar | ratio |
| --- | --- |
| case 2 in-process >= 60x real time | 200 s / case2 wall |
| case 2 <= half of FMPy's simulate_ssp | case2 wall / peer wall <= 0.5 |
| one agent group within 1.3x of (floor of one echo process + in-process) | case2-group / (floor1 + case2) |
| one process per agent within 1.0x of (1.5 floor + in-process) | case2-per-agent / (1.5 floor4 + case2) |
| 32 vehicles in-process >= 8x real time | 60 s / fleet32 wall |
| 32 vehicles in groups of 8 within 1.3x of in-process | fleet32-groups-8 / fleet32 |

The CPU time of every command (its own and that of the processes it waited for) is printed too,
and the in-process bars on CPU time: informative, not the bars (those are wall time), but what the
neighbours' load changes least. The 1-minute load average is printed beside every command: on a
shared machine a ratio of two commands run seconds apart is the number to read, an absolute time
is not. ``timeseries.csv`` of
the process placements is compared with the in-process one (they must be byte-identical). Before
the first round the project's bytecode is compiled (``compile_bytecode``).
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
import zipfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

ROOT = Path(__file__).resolve().parent.parent
CLI = str(Path(sys.executable).with_name("auv-cosim"))
CASE2 = ROOT / "scenarios" / "paper" / "case2_event.toml"
FLEET32 = ROOT / "scenarios" / "scale" / "fleet32.toml"
PLANT = "auv5dof-fmi2"
PEER_VEHICLES = ("L", "F1", "F2", "F3")

SSD_NS = (
    'xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription" '
    'xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon"'
)


def write_ssp(fmu: Path, path: Path, names=PEER_VEHICLES) -> Path:
    """An SSP archive of ``names`` instances of ``fmu`` (one shared resource), every input and
    output of the FMU a connector; every input fed by an input of the system (0.0: simulate_ssp
    wants every component input connected), no other connection: the bare plants."""
    from fmpy import read_model_description  # the peer's own library

    md = read_model_description(str(fmu))
    ports = [
        (v.name, v.causality)
        for v in md.modelVariables
        if v.causality in ("input", "output") and v.type == "Real"
    ]
    inputs = [n for n, kind in ports if kind == "input"]

    def connector(name: str, kind: str) -> str:
        return f'<ssd:Connector name="{name}" kind="{kind}"><ssc:Real/></ssd:Connector>'

    component_connectors = "".join(connector(n, kind) for n, kind in ports)
    components = "".join(
        f'<ssd:Component name="{name}" source="resources/{fmu.name}" '
        f'type="application/x-fmu-sharedlibrary"><ssd:Connectors>{component_connectors}'
        f"</ssd:Connectors></ssd:Component>"
        for name in names
    )
    system_connectors = "".join(connector(f"{name}_{n}", "input") for name in names for n in inputs)
    connections = "".join(
        f'<ssd:Connection startConnector="{name}_{n}" endElement="{name}" endConnector="{n}"/>'
        for name in names
        for n in inputs
    )
    ssd = (
        f'<?xml version="1.0" encoding="UTF-8"?>\n<ssd:SystemStructureDescription {SSD_NS} '
        f'version="1.0" name="bare_auvs"><ssd:System name="bare_auvs">'
        f"<ssd:Connectors>{system_connectors}</ssd:Connectors><ssd:Elements>{components}</ssd:Elements>"
        f"<ssd:Connections>{connections}</ssd:Connections></ssd:System>"
        f"</ssd:SystemStructureDescription>\n"
    )
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("SystemStructure.ssd", ssd)
        zf.write(fmu, f"resources/{fmu.name}")
    return path


def peer_main(ssp: str, stop: float, step: float) -> int:
    """The peer command: simulate_ssp over [0, stop] at ``step``; prints its steps."""
    from fmpy.ssp.simulation import simulate_ssp

    result = simulate_ssp(ssp, stop_time=stop, step_size=step)
    print(f"simulate_ssp: {len(result)} rows")
    return 0


def timed(cmd: list[str], what: str) -> tuple[float, float]:
    """Wall time and CPU time (user + sys of the command and of every process it waited for: the
    recorder's writer, agent processes) [s] of one whole command."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise RuntimeError(f"{what}: exited {proc.returncode}: {proc.stderr[-2000:]}")
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def run_cmd(scenario: Path, out: Path, *placement: str) -> list[str]:
    return [CLI, "run", str(scenario), *placement, "--out", str(out), "--no-progress"]


def same_timeseries(a: Path, b: Path) -> bool:
    return (a / "timeseries.csv").read_bytes() == (b / "timeseries.csv").read_bytes()


def one_round(tmp: Path, rnd: int, only: str, ssp: Path, stop: float, step: float) -> dict:
    from bench_runtime import bench_floor  # zenoh: loaded only for the process bars

    r: dict = {"round": rnd}

    def measure(key: str, cmd: list[str]) -> float:
        load = os.getloadavg()[0]
        wall, cpu = timed(cmd, key)
        r[key] = {"wall_s": wall, "cpu_s": cpu, "load_average_1min": load}
        print(f"  {key}: {wall:.2f} s wall, {cpu:.2f} s CPU (load {load:.1f})", flush=True)
        return wall

    peer = measure("peer", [sys.executable, __file__, "--peer", str(ssp), str(stop), str(step)])
    case2 = measure("case2", run_cmd(CASE2, tmp / f"case2-{rnd}", "--agents", "inprocess"))
    r["bars"] = {
        "case2 x real time (>= 60)": stop / case2,
        "case2 / peer (<= 0.5)": case2 / peer,
    }
    # the same two on CPU time (informative: what a loaded machine does not change as much)
    r["cpu"] = {
        "case2 x real time on CPU": stop / r["case2"]["cpu_s"],
        "case2 / peer on CPU": r["case2"]["cpu_s"] / r["peer"]["cpu_s"],
    }
    pipe = only == "all"

    def both(key: str, scenario: Path, out: str, *placement: str) -> tuple[float, float | None]:
        """The command over Zenoh and (``pipe``) the same with --agent-link pipe right before or
        after it (turn about from round to round): (Zenoh wall, pipe wall or None)."""
        runs = [(key, out, placement)]
        if pipe:
            runs.append((f"{key}-pipe", f"{out}-pipe", (*placement, "--agent-link", "pipe")))
        walls = {}
        for name, folder, args in runs if rnd % 2 == 0 else runs[::-1]:
            walls[name] = measure(name, run_cmd(scenario, tmp / f"{folder}-{rnd}", *args))
        return walls[key], walls.get(f"{key}-pipe")

    if only != "inprocess":
        steps = round(stop / step)
        group, group_pipe = both(
            "case2-group", CASE2, "group", "--agents", "processes", "--agents-per-process", "4"
        )
        # the control: the same group with the waits blocking at once (--busy-wait-us 0)
        still, still_pipe = both(
            "case2-group-no-busy-wait",
            CASE2,
            "group-still",
            *("--agents", "processes", "--agents-per-process", "4", "--busy-wait-us", "0"),
        )
        per, per_pipe = both("case2-per-agent", CASE2, "per", "--agents", "processes")
        floor1 = bench_floor(1, steps)["wall_s"]
        floor4 = bench_floor(4, steps)["wall_s"]
        r["floor_1_s"], r["floor_4_s"] = floor1, floor4
        print(f"  floor: 1 echo process {floor1:.2f} s, 4 echo processes {floor4:.2f} s", flush=True)
        r["bars"]["case2-group / (floor1 + case2) (<= 1.3)"] = group / (floor1 + case2)
        r["bars"]["case2-per-agent / (1.5 floor4 + case2) (<= 1.0)"] = per / (1.5 * floor4 + case2)
        r["controls"] = {"no busy wait: case2-group / (floor1 + case2)": still / (floor1 + case2)}
        if pipe:
            r["controls"]["no busy wait, pipe: case2-group / (floor1 + case2)"] = still_pipe / (
                floor1 + case2
            )
        r["identical"] = {
            "group": same_timeseries(tmp / f"case2-{rnd}", tmp / f"group-{rnd}"),
            "group-no-busy-wait": same_timeseries(tmp / f"case2-{rnd}", tmp / f"group-still-{rnd}"),
            "per-agent": same_timeseries(tmp / f"case2-{rnd}", tmp / f"per-{rnd}"),
        }
        if pipe:
            r["bars"]["pipe: case2-group / (floor1 + case2) (<= 1.3)"] = group_pipe / (floor1 + case2)
            r["bars"]["pipe: case2-per-agent / (1.5 floor4 + case2) (<= 1.0)"] = per_pipe / (
                1.5 * floor4 + case2
            )
            r["identical"]["group-pipe"] = same_timeseries(tmp / f"case2-{rnd}", tmp / f"group-pipe-{rnd}")
            r["identical"]["per-agent-pipe"] = same_timeseries(tmp / f"case2-{rnd}", tmp / f"per-pipe-{rnd}")
    fleet = measure("fleet32", run_cmd(FLEET32, tmp / f"fleet32-{rnd}", "--agents", "inprocess"))
    r["bars"]["fleet32 x real time (>= 8)"] = 60.0 / fleet
    r["cpu"]["fleet32 x real time on CPU"] = 60.0 / r["fleet32"]["cpu_s"]
    if only != "inprocess":
        g8, g8_pipe = both(
            "fleet32-groups-8", FLEET32, "g8", "--agents", "processes", "--agents-per-process", "8"
        )
        r["bars"]["fleet32-groups-8 / fleet32 (<= 1.3)"] = g8 / fleet
        r["identical"]["fleet32-groups-8"] = same_timeseries(tmp / f"fleet32-{rnd}", tmp / f"g8-{rnd}")
        if pipe:
            r["bars"]["pipe: fleet32-groups-8 / fleet32 (<= 1.3)"] = g8_pipe / fleet
            r["identical"]["fleet32-groups-8-pipe"] = same_timeseries(
                tmp / f"fleet32-{rnd}", tmp / f"g8-pipe-{rnd}"
            )
    return r


BARS = {  # bar -> (limit, "min" if the ratio must be at least the limit else "max")
    "case2 x real time (>= 60)": (60.0, "min"),
    "case2 / peer (<= 0.5)": (0.5, "max"),
    "case2-group / (floor1 + case2) (<= 1.3)": (1.3, "max"),
    "case2-per-agent / (1.5 floor4 + case2) (<= 1.0)": (1.0, "max"),
    "fleet32 x real time (>= 8)": (8.0, "min"),
    "fleet32-groups-8 / fleet32 (<= 1.3)": (1.3, "max"),
    # the same process bars with --agent-link pipe (extra rows)
    "pipe: case2-group / (floor1 + case2) (<= 1.3)": (1.3, "max"),
    "pipe: case2-per-agent / (1.5 floor4 + case2) (<= 1.0)": (1.0, "max"),
    "pipe: fleet32-groups-8 / fleet32 (<= 1.3)": (1.3, "max"),
}


def met(bar: str, value: float) -> bool:
    limit, kind = BARS[bar]
    return value >= limit if kind == "min" else value <= limit


def compile_bytecode() -> None:
    """The project's modules compiled to bytecode (``__pycache__``) before anything is timed, as
    Python writes it on a command's first import, and as pip's install of a wheel does: where
    $PYTHONDONTWRITEBYTECODE is set nothing writes it, and each command would compile the sources
    of an editable install again at its start (the peer's FMPy, installed by pip, has its bytecode)."""
    import compileall

    dirs = [ROOT / d for d in ("orchestrator", "agents", "fmus")]
    ok = all(compileall.compile_dir(d, quiet=1) for d in dirs)
    print(f"bytecode of {', '.join(d.name for d in dirs)} compiled ({'ok' if ok else 'with errors'})")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=1, help="rounds (interleaved), default 1")
    parser.add_argument(
        "--only",
        choices=("all", "inprocess", "zenoh"),
        default="all",
        help="inprocess: case 2, the FMPy peer and 32 vehicles in-process only (no agent processes); "
        "zenoh: without the --agent-link pipe rows",
    )
    parser.add_argument("--json", type=Path, help="also write the results to this JSON file")
    parser.add_argument("--peer", nargs=3, metavar=("SSP", "STOP", "STEP"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.peer:
        return peer_main(args.peer[0], float(args.peer[1]), float(args.peer[2]))

    import tomllib

    from fmus.build import ensure_built

    sim = tomllib.loads(CASE2.read_text())["simulation"]
    stop, step = float(sim["stop_time"]), float(sim["step"])
    rounds = []
    start = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())
    print(f"{start}, {os.cpu_count()} cpus, load average {os.getloadavg()[0]:.2f}")
    compile_bytecode()
    with tempfile.TemporaryDirectory(prefix="bench-bars-") as tmp:
        tmp = Path(tmp)
        ssp = write_ssp(Path(ensure_built(PLANT)), tmp / "bare_auvs.ssp")
        for rnd in range(args.repeat):
            print(f"round {rnd + 1} of {args.repeat}:", flush=True)
            rounds.append(one_round(tmp, rnd, args.only, ssp, stop, step))
    print("\n| bar | " + " | ".join(f"round {i + 1}" for i in range(len(rounds))) + " | met |")
    print("|---|" + "---|" * len(rounds) + "---|")
    for bar in BARS:
        values = [r["bars"][bar] for r in rounds if bar in r["bars"]]
        if not values:
            continue
        verdict = (
            "yes"
            if all(met(bar, v) for v in values)
            else "no"
            if not any(met(bar, v) for v in values)
            else "some rounds"
        )
        print(f"| {bar} | " + " | ".join(f"{v:.2f}" for v in values) + f" | {verdict} |")
    for name in rounds[0].get("controls", {}):
        print(f"control, {name}: " + " | ".join(f"{r['controls'][name]:.2f}" for r in rounds))
    for name in rounds[0]["cpu"]:
        print(f"{name}: " + " | ".join(f"{r['cpu'][name]:.2f}" for r in rounds))
    for r in rounds:
        if "identical" in r:
            print(f"round {r['round'] + 1}: timeseries.csv byte-identical to in-process: {r['identical']}")
    if args.json:
        args.json.write_text(json.dumps({"start": start, "rounds": rounds}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
