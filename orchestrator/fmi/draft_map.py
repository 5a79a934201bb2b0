"""A draft interface map from an FMU's variables: `auv-cosim fmu check FMU --draft-map OUT.toml`.

Each canonical name (agents/messages.py) is looked for among the FMU's variables of the right kind
(measurements: Real outputs, else locals; commands and disturbances: Real inputs; initial states:
parameters) under its own name and the names Modelica AUV models commonly use (``eta[1]``,
``nu[4]``, ``v[1]``, ``omega[3]``, ``tau[2]``, ...): first the exact name, or the last part of a
hierarchical one (``auv.body.x``), then a close match (:func:`orchestrator.common.close_matches`),
which the draft marks for checking. An angle or rate in degrees gets the scale to radians. Every
binding says in a comment why it was chosen; what matched nothing is a commented TODO (the draft does
not load until it is filled in), except a disturbance, which is declared missing.
"""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass
from typing import Any

from agents.messages import COMMAND_NAMES, DISTURBANCE_NAMES, MEASUREMENT_NAMES
from orchestrator.common import close_matches
from orchestrator.fmi.inspection import REAL_TYPES
from orchestrator.fmi.variables import FLOAT64_TYPES, element_names, shape

DEG = math.pi / 180.0
# canonical name -> (what it is, unit, other names Modelica models use for it)
CANONICAL: dict[str, tuple[str, str, tuple[str, ...]]] = {
    "x": ("x position", "m", ("eta[1]", "r_0[1]", "position[1]", "pos[1]", "p[1]", "north")),
    "y": ("y position", "m", ("eta[2]", "r_0[2]", "position[2]", "pos[2]", "p[2]", "east")),
    "z": ("z position (down)", "m", ("eta[3]", "r_0[3]", "position[3]", "pos[3]", "p[3]", "depth")),
    "theta": ("pitch angle", "rad", ("eta[4]", "pitch", "phi[2]", "angles[2]", "euler[2]")),
    "psi": ("yaw angle", "rad", ("eta[5]", "yaw", "heading", "phi[3]", "angles[3]", "euler[3]")),
    "u": ("surge velocity", "m/s", ("nu[1]", "v[1]", "v_b[1]", "vel[1]", "surge")),
    "v": ("sway velocity", "m/s", ("nu[2]", "v[2]", "v_b[2]", "vel[2]", "sway")),
    "w": ("heave velocity", "m/s", ("nu[3]", "v[3]", "v_b[3]", "vel[3]", "heave")),
    "q": ("pitch rate", "rad/s", ("nu[4]", "omega[2]", "w[2]", "w_b[2]", "pitch_rate")),
    "r": ("yaw rate", "rad/s", ("nu[5]", "omega[3]", "w[3]", "w_b[3]", "yaw_rate")),
    "tau_u": ("surge thrust", "N", ("tau[1]", "F_x", "X", "thrust", "surge_force")),
    "tau_q": ("pitch moment", "N.m", ("tau[2]", "M_y", "M", "pitch_moment")),
    "tau_r": ("yaw moment", "N.m", ("tau[3]", "M_z", "N", "yaw_moment")),
    **{
        f"tau_d{i}": (
            f"disturbance {i}",
            "N" if i <= 3 else "N.m",
            (f"tau_d[{i}]", f"d[{i}]", f"tau_dist[{i}]"),
        )
        for i in range(1, 6)
    },
}
ANGULAR = {"theta", "psi", "q", "r"}
DEGREE_UNITS = {"deg", "deg/s", "degree", "degrees"}


@dataclass
class Choice:
    canonical: str
    variable: str | None
    how: str  # why it was chosen (a comment in the draft)
    scale: float = 1.0


def _unit(var: Any) -> str:
    return var.unit or (var.declaredType.unit if var.declaredType is not None else None) or ""


def _candidates(md: Any, role: str) -> dict[str, Any]:
    """Scalar name (variable or array element) -> its variable, for a role."""
    out: dict[str, Any] = {}
    for v in md.modelVariables:
        if role == "measurement":
            ok = v.type in REAL_TYPES and v.causality in ("output", "local")
        elif role == "input":
            ok = v.type in FLOAT64_TYPES and v.causality == "input" and not shape(v)
        else:
            ok = v.type in FLOAT64_TYPES and v.causality == "parameter" and not shape(v)
        if ok:
            for n in element_names(v) if role == "measurement" else [v.name]:
                out[n] = v
    return out


def _find(names: tuple[str, ...], candidates: dict[str, Any], taken: set[str]) -> tuple[str, str] | None:
    """(variable, how) for the first of ``names`` found exactly or as the last part of a hierarchical
    name; outputs before locals, then the shortest name."""
    free = [c for c in candidates if c not in taken]
    for alias in names:
        hits = [c for c in free if c == alias or c.endswith("." + alias)]
        if hits:
            hits.sort(key=lambda c: (candidates[c].causality != "output", len(c), c))
            return hits[0], ("exact name" if hits[0] == alias else f"name ends in .{alias}")
    return None


def _close(names: tuple[str, ...], candidates: dict[str, Any], taken: set[str]) -> tuple[str, str] | None:
    """A close match (difflib's, of a name of 3 or more characters) of the last part of a name."""
    free = [c for c in candidates if c not in taken]
    tails = {c.rsplit(".", 1)[-1]: c for c in sorted(free, key=len, reverse=True)}
    for alias in names:
        if len(alias) < 3:
            continue
        near = [
            n
            for n in close_matches(alias, list(tails))
            if difflib.SequenceMatcher(None, alias, n).ratio() >= 0.8
        ]
        if near:
            return tails[near[0]], f"close match of {alias!r}: check it"
    return None


def draft(md: Any) -> list[tuple[str, list[Choice]]]:
    """The draft's sections: (section, choices) for measurement, command, disturbance, initial."""
    taken: set[str] = set()
    sections = []
    for section, names, role in (
        ("measurement", MEASUREMENT_NAMES, "measurement"),
        ("command", COMMAND_NAMES, "input"),
        ("disturbance", DISTURBANCE_NAMES, "input"),
        ("initial", MEASUREMENT_NAMES, "parameter"),
    ):
        candidates = _candidates(md, role)
        choices = []
        for n in names:
            aliases = (n, *CANONICAL[n][2])
            if section == "initial":
                aliases = tuple(
                    f"{a[:-3]}0[{a[-2]}]" if a.endswith("]") else f"{a}{suffix}"
                    for a in aliases
                    for suffix in ("0", "_0", "_start")
                )
            found = _find(aliases, candidates, taken) or (
                _close(aliases, candidates, taken) if section != "initial" else None
            )
            if found is None:
                choices.append(Choice(n, None, ""))
                continue
            name, how = found
            taken.add(name)
            var = candidates[name]
            scale = 1.0
            if n in ANGULAR and _unit(var) in DEGREE_UNITS:
                scale, how = DEG, f"{how}; unit {_unit(var)} -> {CANONICAL[n][1]}"
            choices.append(Choice(n, name, how, scale))
        sections.append((section, choices))
    return sections


def draft_map_text(md: Any, fmu_name: str, out_name: str) -> tuple[str, list[str]]:
    """The draft map's TOML text and the canonical names left to fill in (measurement, command)."""
    lines = [
        f"# Draft interface map for {fmu_name}, written by `auv-cosim fmu check {fmu_name} --draft-map "
        f"{out_name}`.",
        "# Every binding is a guess from the variable names: check each against `auv-cosim fmu inspect "
        f"{fmu_name}`",
        f"# (docs/interface-maps.md), fill in the TODOs, then run `auv-cosim fmu check {fmu_name} --map "
        f"{out_name}`.",
        "",
        "[fmu]",
        f'description = "draft map for {fmu_name}"',
    ]
    todo: list[str] = []
    for section, choices in draft(md):
        found = [c for c in choices if c.variable is not None]
        if section == "initial" and not found:
            continue
        lines += ["", f"[{section}]"]
        width = max(len(c.canonical) for c in choices)
        for c in choices:
            what, unit, _ = CANONICAL[c.canonical]
            if c.variable is None:
                if section in ("measurement", "command"):
                    todo.append(c.canonical)
                    lines.append(
                        f'# {c.canonical} = {{ variable = "?" }}  # TODO: {what} [{unit}]: nothing matched'
                    )
                continue
            scale = f", scale = {c.scale!r}" if c.scale != 1.0 else ""
            lines.append(
                f'{c.canonical:<{width}} = {{ variable = "{c.variable}"{scale} }}  # {what}: {c.how}'
            )
        if section == "disturbance":
            missing = [c.canonical for c in choices if c.variable is None]
            note = "  # no input matched: declared missing (their value must stay 0)" if missing else ""
            lines.append(f"missing = {missing!r}{note}".replace("'", '"'))
    return "\n".join(lines) + "\n", todo
