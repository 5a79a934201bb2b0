"""The verbs `auv-cosim scenario new` and `auv-cosim scenario check`.

``scenario new OUT.toml --vehicles N --formation v|wedge|column|line|grid [--leader-path
helix|line|figure8]`` writes a commented scenario that runs as written: the leader on the path,
N - 1 followers starting on their formation slots, each linked to its nearest slot nearer the
leader and to the leader itself, the leader broadcasting every step and the followers on the
paper's dynamic trigger.

``scenario check FILE`` loads a scenario as ``run`` does (exit 2 with every problem when it is
refused), prints the load warnings, then the resolved scenario with every default filled in
(the agent tables included), and exits 0.
"""

from __future__ import annotations

import argparse
import copy
import math
import sys
import tomllib
from pathlib import Path

import tomli_w

from agents.agent import validate_agent_config
from agents.trajectory import make_trajectory
from orchestrator.common import read_text_file
from orchestrator.runtime.checker import Checker
from orchestrator.runtime.load_warnings import load_and_warn
from orchestrator.runtime.randomize import check_randomize, plant_nominal
from orchestrator.runtime.scenario import Scenario

FORMATIONS: tuple[str, ...] = ("v", "wedge", "column", "line", "grid")
LEADER_PATHS: dict[str, dict] = {
    "helix": {"type": "helix", "radius": 50.0, "omega": 0.02, "dive_rate": 0.05},
    "line": {"type": "line", "velocity": [1.0, 0.0, 0.02]},
    "figure8": {"type": "figure8_helix", "amplitude": 120.0, "omega": 0.01, "dive_rate": 0.05},
}
"""The leader paths of ``--leader-path``: about 1 m/s, the reference AUV's cruising speed."""
PATH_NOTES = {
    "helix": "x = 50 sin(0.02 t), y = 50 (1 - cos(0.02 t)), z = 0.05 t: a 50 m circle at 1 m/s, diving",
    "line": "a straight line at 1 m/s, diving 0.02 m/s",
    "figure8": "x = 120 sin(0.01 t), y = 60 sin(0.02 t), z = 0.05 t: a figure-eight helix at 0.8-1.7 m/s",
}
INTERNAL_KEYS = ("name", "role", "step", "neighbours", "leader_weight", "offsets")
"""What the orchestrator fills into an agent config (not scenario keys)."""


def formation_offsets(formation: str, followers: int, spacing: float) -> list[list[float]]:
    """d_i0 [m] (leader frame: x forward, y starboard) of ``followers`` slots of a formation."""
    s = float(spacing)
    out: list[list[float]] = []
    if formation == "v":
        for i in range(followers):
            rank, side = i // 2 + 1, (-1.0 if i % 2 == 0 else 1.0)
            out.append([-s * rank, side * s * rank, 0.0])
    elif formation == "wedge":  # rows behind the leader, row r holding r + 1 slots
        r = 1
        while len(out) < followers:
            for j in range(r + 1):
                if len(out) < followers:
                    out.append([-s * r, (j - r / 2.0) * s, 0.0])
            r += 1
    elif formation == "column":
        out = [[-s * (i + 1), 0.0, 0.0] for i in range(followers)]
    elif formation == "line":  # line abreast: beside the leader, alternately port and starboard
        out = [[0.0, (-1.0 if i % 2 == 0 else 1.0) * s * (i // 2 + 1), 0.0] for i in range(followers)]
    elif formation == "grid":
        m = max(1, math.ceil(math.sqrt(followers)))
        out = [[-s * (i // m + 1), (i % m - (m - 1) / 2.0) * s, 0.0] for i in range(followers)]
    else:
        raise ValueError(f"formation = {formation!r} is not valid; valid: {', '.join(FORMATIONS)}")
    return out


def tree_links(slots: dict[str, list[float]]) -> list[tuple[str, str]]:
    """Each follower (after the leader, the first entry) linked to the nearest slot that is closer
    to the leader than its own (ties: the earlier one): a spanning tree rooted at the leader."""
    names = list(slots)
    leader = names[0]
    links = []
    for n in names[1:]:
        own = math.dist(slots[n], slots[leader])
        nearer = [m for m in names if m != n and math.dist(slots[m], slots[leader]) < own - 1e-9]
        best = min(nearer, key=lambda m: (math.dist(slots[m], slots[n]), names.index(m)))
        links.append((best, n))
    return links


def new_scenario(
    vehicles: int, formation: str, leader_path: str, spacing: float, stop_time: float, file: str = "FILE.toml"
) -> str:
    """The text of a new scenario (module docstring)."""
    if not isinstance(vehicles, int) or not 2 <= vehicles <= 64:
        raise ValueError(f"--vehicles = {vehicles!r} must be an integer in [2, 64]")
    if leader_path not in LEADER_PATHS:
        raise ValueError(f"--leader-path = {leader_path!r} is not valid; valid: {', '.join(LEADER_PATHS)}")
    if not (math.isfinite(spacing) and 2.0 <= spacing <= 100.0):
        raise ValueError(f"--spacing = {spacing!r} must be in [2, 100] m")
    if not (math.isfinite(stop_time) and 20.0 <= stop_time <= 100000.0):
        raise ValueError(f"--stop-time = {stop_time!r} must be in [20, 100000] s")
    offsets = formation_offsets(formation, vehicles - 1, spacing)
    names = ["L", *(f"F{i + 1}" for i in range(vehicles - 1))]
    slots = {"L": [0.0, 0.0, 0.0], **dict(zip(names[1:], offsets, strict=True))}
    path_cfg = LEADER_PATHS[leader_path]
    path = make_trajectory(copy.deepcopy(path_cfg))
    p0, v0, _ = path.derivatives(0.0)
    psi0 = math.atan2(v0[1], v0[0])
    speed = math.hypot(v0[0], v0[1])
    c, s = math.cos(psi0), math.sin(psi0)
    lines = [
        f"# {vehicles} vehicles in a {formation} formation ({spacing:g} m spacing), the leader on a "
        f"{leader_path} path.",
        "# Written by `auv-cosim scenario new`; every key is explained in docs/scenarios.md.",
        f"#   auv-cosim scenario check {file}    auv-cosim run {file}",
        "",
        "[simulation]",
        f"stop_time = {stop_time:g}   # s",
        "step = 0.01       # s, the communication step h",
        "seed = 1",
        "",
        "[agent.tracking]",
        'method = "fosmo-fotsmc"   # observer + controller: agents/methods/',
        "",
        "[agent.leader.trajectory]   # " + PATH_NOTES[leader_path],
        tomli_w.dumps(path_cfg).strip(),
        "",
        "[agent.leader.trigger]   # the leader broadcasts every step: its followers never lose it",
        'type = "periodic"',
        "every = 1   # steps",
        "",
        "[agent.follower.trigger]   # the paper's dynamic event trigger (Eq. 36-37)",
        'type = "dynamic"',
        "chi_min = 0.2   # m",
        "chi_max = 0.5   # m",
        "",
        "[agent.follower.consensus]",
        "k_ij = 1.0                   # 1/s, coupling to the neighbours",
        "k_i0 = 1.0                   # 1/s, coupling to the leader",
        "max_correction_speed = 2.0   # m/s: a formation change asks for no more than this",
        "",
    ]
    for n in names:
        dx, dy, dz = slots[n]
        x, y, z = p0[0] + c * dx - s * dy, p0[1] + s * dx + c * dy, p0[2] + dz
        lines += [
            "[[vehicles]]",
            f'name = "{n}"',
            f'role = "{"leader" if n == "L" else "follower"}"',
            'plant = "auv5dof-fmi2"   # the reference 5-DOF AUV (docs/plants.md)',
            f"initial_state = {{ x = {x:.6g}, y = {y:.6g}, z = {z:.6g}, psi = {psi0:.6g}, u = {speed:.6g} }}",
            "",
        ]
    lines.append("[formation]   # d_i0 [m] in the leader's path frame: x forward, y starboard, z down")
    lines.append("offsets = { " + ", ".join(f"{n} = {_vec(slots[n])}" for n in names[1:]) + " }")
    tree = tree_links(slots)
    direct = [("L", n) for n in names[1:] if ("L", n) not in tree]
    lines += [
        "",
        "[topology]   # each follower hears the nearest slot nearer the leader than its own (the",
        "# consensus between neighbours) and the leader itself; cut a leader link to make it multi-hop",
        "links = [",
    ]
    lines += [f'    {{ between = ["{a}", "{b}"] }},' for a, b in tree + direct]
    lines += [
        "]",
        "",
        "[network]",
        "delay_steps = 1   # a message sent at step k arrives at k + 1",
        "loss = 0.0",
        "",
    ]
    return "\n".join(lines)


def _vec(v) -> str:
    return "[" + ", ".join(f"{x:.6g}" if x != int(x) else f"{x:.1f}" for x in v) + "]"


def resolved_with_defaults(scenario) -> dict:
    """The resolved scenario (as the run directory's scenario.toml) with each vehicle's agent table
    completed with every default (``validate_agent_config``), the orchestrator's keys left out."""
    doc = scenario.to_dict()
    for entry, v in zip(doc["vehicles"], scenario.vehicles, strict=True):
        full = validate_agent_config(v.agent, f"{scenario.path}: vehicles ({v.name}).agent")
        entry["agent"] = _drop_none({k: val for k, val in full.items() if k not in INTERNAL_KEYS})
    return doc


def _drop_none(value):
    """TOML has no null: a key whose value is none (its default: not set) is left out."""
    if isinstance(value, dict):
        return {k: _drop_none(v) for k, v in value.items() if v is not None}
    if isinstance(value, list | tuple):
        return [_drop_none(v) for v in value]
    return value


def add_arguments_new(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", type=Path, metavar="OUT.toml", help="the scenario file to write")
    parser.add_argument("--vehicles", type=int, required=True, help="vehicles, the leader included (2-64)")
    parser.add_argument("--formation", choices=FORMATIONS, required=True, help="the formation's shape")
    parser.add_argument(
        "--leader-path",
        choices=tuple(LEADER_PATHS),
        default="helix",
        help="the leader's path (default helix)",
    )
    parser.add_argument("--spacing", type=float, default=6.0, help="distance between slots [m] (default 6)")
    parser.add_argument("--stop-time", type=float, default=120.0, help="simulated time [s] (default 120)")
    parser.add_argument("--force", action="store_true", help="overwrite OUT.toml if it exists")


def add_arguments_check(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", type=Path, metavar="FILE", help="the scenario file to check")


def main_check(args: argparse.Namespace) -> int:
    scenario = load_and_warn(args.file)
    if scenario is None:
        return 2
    problems = randomized_parameter_problems(scenario)
    if problems:  # what `experiment montecarlo` would refuse: said here, not after its first draw
        print("\n".join(["bad scenario:", *(f"  {p}" for p in problems)]), file=sys.stderr)
        return 2
    print(f"# {scenario.path}: valid; resolved with every default filled in")
    print(tomli_w.dumps(resolved_with_defaults(scenario)), end="")
    return 0


def randomized_parameter_problems(scenario: Scenario) -> list[str]:
    """The [randomize] parameters (for `experiment montecarlo`) that a vehicle's plant FMU has no
    variable with a start value for, and that the scenario sets none of: one line each (the FMU of a
    builtin plant is built when it is not yet)."""
    table = tomllib.loads(read_text_file(scenario.path, "scenario file")).get("randomize")
    if not table:
        return []
    spec = check_randomize(Checker(scenario.path), table, scenario.names)  # valid: the loader said so
    problems = []
    for vehicle in scenario.vehicles:
        names = [p for p in spec.vehicles[vehicle.name].parameters if p not in vehicle.parameters]
        if names:
            try:
                plant_nominal(
                    vehicle.plant_files()[0],
                    names,
                    f"{scenario.path}: randomize.parameters of vehicle {vehicle.name}",
                )
            except ValueError as exc:
                problems.append(str(exc))
    return problems


def main_new(args: argparse.Namespace) -> int:
    if args.file.is_dir():
        print(f"{args.file}: is a directory; valid: the path of the scenario file to write", file=sys.stderr)
        return 2
    if args.file.exists() and not args.force:
        print(f"{args.file}: exists; choose another name or pass --force", file=sys.stderr)
        return 2
    parent = args.file.parent
    if not parent.is_dir():
        why = "is not a directory" if parent.exists() else "does not exist"
        message = f"{args.file}: its directory {parent} {why}; valid: a file in an existing directory"
        print(message, file=sys.stderr)
        return 2
    try:
        text = new_scenario(
            args.vehicles, args.formation, args.leader_path, args.spacing, args.stop_time, str(args.file)
        )
    except ValueError as exc:
        print(exc, file=sys.stderr)
        return 2
    args.file.write_text(text, encoding="utf-8")
    print(f"wrote {args.file}: {args.vehicles} vehicles, {args.formation}, leader on {args.leader_path}")
    return 0
