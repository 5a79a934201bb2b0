"""Leader reference paths with analytic first and second derivatives (paper Section 5.1).

A trajectory is a plain-dict configuration turned into a small immutable object:

    make_trajectory({"type": "figure8_helix", "amplitude": 60, "omega": 0.05, "dive_rate": 0.5,
                     "origin": [0, 0, 0]})

Plans (a planned leader, agents/triggers.py ``planned``): ``plan_message(source, step, config)`` is
the path as one compact message (type code and parameters on their wire grids, agents/messages.py
``PLAN_LAYOUTS``; time base 0: every path here is a function of the run's time t);
``plan_trajectory(message)`` rebuilds the Trajectory a receiver evaluates, and
``planned_estimate(plan, t, sample)`` is the leader reference that sender and receivers both
compute from it: the plan at t, corrected by the leader's last deviation sample if there is one
(the sample's offset from the plan at its time, position plus velocity times the age).

Earth-fixed frame, z positive down. Positions in m, velocities in m/s, accelerations in
m/s^2, time in s, angles in rad.

Case-1 path (reconstruction, docs/paper-notes.md "Case-1 trajectory"): the text reads
"x0 = 60 sin(0.05t), y0 = 60 sin(0.05t), z0 = 0.5t cos(0.05t)" with a product and terms lost; we use
the figure-eight helix x = A sin(w t), y = A sin(w t) cos(w t) = (A/2) sin(2 w t), z = c t.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from typing import Any, NamedTuple

from agents.messages import PLAN_LAYOUTS, Reference, ReferenceMessage, compact_plan

TRAJECTORY_TYPES: tuple[str, ...] = ("figure8_helix", "line", "helix")


class Trajectory:
    """A reference path p_r(t) with its analytic derivatives."""

    def derivatives(
        self, t: float
    ) -> tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]:
        """(p_r, pdot_r, pddot_r) at time t [s]."""
        raise NotImplementedError

    def parameters(self) -> tuple[float, ...]:
        """The six numbers its plain-float derivatives function (``figure8_derivatives``...) takes."""
        raise NotImplementedError

    def reference(self, t: float) -> Reference:
        """The reference point at time t [s]: position [m], velocity [m/s], acceleration [m/s^2]."""
        p, v, a = self.derivatives(t)
        return Reference(position=p, velocity=v, acceleration=a)

    def heading(self, t: float) -> float:
        """psi_r = atan2(ydot_r, xdot_r) [rad] (Eq. 13)."""
        _, v, _ = self.derivatives(t)
        return math.atan2(v[1], v[0])


# The paths as plain-float functions of six parameters and t: the classes below evaluate them, and
# agents/kernels.py compiles the same code for the leader's fused step (bit-identical).
def figure8_derivatives(A, w, c, x0, y0, z0, t):
    """(p, pdot, pddot) of Figure8Helix with amplitude A, omega w, dive rate c, origin (x0, y0, z0)."""
    s1, c1 = math.sin(w * t), math.cos(w * t)
    s2, c2 = math.sin(2.0 * w * t), math.cos(2.0 * w * t)
    p = (x0 + A * s1, y0 + 0.5 * A * s2, z0 + c * t)
    v = (A * w * c1, A * w * c2, c)
    a = (-A * w * w * s1, -2.0 * A * w * w * s2, 0.0)
    return p, v, a


def line_derivatives(vx, vy, vz, x0, y0, z0, t):
    """(p, pdot, pddot) of Line with velocity (vx, vy, vz), origin (x0, y0, z0)."""
    return (x0 + vx * t, y0 + vy * t, z0 + vz * t), (vx, vy, vz), (0.0, 0.0, 0.0)


def helix_derivatives(R, w, c, x0, y0, z0, t):
    """(p, pdot, pddot) of Helix with radius R, omega w, dive rate c, origin (x0, y0, z0)."""
    s, co = math.sin(w * t), math.cos(w * t)
    p = (x0 + R * s, y0 + R * (1.0 - co), z0 + c * t)
    v = (R * w * co, R * w * s, c)
    a = (-R * w * w * s, R * w * w * co, 0.0)
    return p, v, a


@dataclass(frozen=True)
class Figure8Helix(Trajectory):
    """x = x0 + A sin(w t), y = y0 + (A/2) sin(2 w t), z = z0 + c t (case 1, reconstructed)."""

    amplitude: float = 60.0  # A [m]
    omega: float = 0.05  # w [rad/s]
    dive_rate: float = 0.5  # c [m/s], positive = diving (z down)
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)  # [m]

    def parameters(self) -> tuple[float, ...]:
        """The six numbers of ``figure8_derivatives``."""
        return (self.amplitude, self.omega, self.dive_rate, *self.origin)

    def derivatives(self, t: float):
        return figure8_derivatives(*self.parameters(), t)


@dataclass(frozen=True)
class Line(Trajectory):
    """p = origin + velocity * t (constant velocity, for tests)."""

    velocity: tuple[float, float, float] = (1.0, 0.0, 0.0)  # [m/s]
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)  # [m]

    def parameters(self) -> tuple[float, ...]:
        """The six numbers of ``line_derivatives``."""
        return (*self.velocity, *self.origin)

    def derivatives(self, t: float):
        return line_derivatives(*self.parameters(), t)


@dataclass(frozen=True)
class Helix(Trajectory):
    """x = x0 + R sin(w t), y = y0 + R (1 - cos(w t)), z = z0 + c t: a circle (c = 0) or helix.

    Starts at the origin heading along +x; positive omega turns towards +y (starboard, z down).
    """

    radius: float = 20.0  # R [m]
    omega: float = 0.05  # w [rad/s]
    dive_rate: float = 0.0  # c [m/s]
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)  # [m]

    def parameters(self) -> tuple[float, ...]:
        """The six numbers of ``helix_derivatives``."""
        return (self.radius, self.omega, self.dive_rate, *self.origin)

    def derivatives(self, t: float):
        return helix_derivatives(*self.parameters(), t)


_SCHEMA: dict[str, dict[str, Any]] = {
    "figure8_helix": {"amplitude": 60.0, "omega": 0.05, "dive_rate": 0.5, "origin": (0.0, 0.0, 0.0)},
    "line": {"velocity": (1.0, 0.0, 0.0), "origin": (0.0, 0.0, 0.0)},
    "helix": {"radius": 20.0, "omega": 0.05, "dive_rate": 0.0, "origin": (0.0, 0.0, 0.0)},
}
_POSITIVE = {"amplitude", "radius"}
_CLASSES = {"figure8_helix": Figure8Helix, "line": Line, "helix": Helix}


def _number(where: str, key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not abs(value) <= sys.float_info.max:
        raise ValueError(f"{where}: key '{key}' = {value!r} is not a finite number")
    return float(value)


def validate_trajectory_config(config: dict, where: str = "trajectory") -> dict:
    """Check a trajectory config and return it with defaults filled in; ValueError names the key."""
    if not isinstance(config, dict):
        raise ValueError(f"{where}: expected a table (dict), got {type(config).__name__}")
    kind = config.get("type")
    if kind not in _SCHEMA:
        raise ValueError(
            f"{where}: key 'type' = {kind!r} is not valid; valid types: {', '.join(TRAJECTORY_TYPES)}"
        )
    schema = _SCHEMA[kind]
    unknown = sorted(set(config) - set(schema) - {"type"})
    if unknown:
        raise ValueError(
            f"{where}: unknown key(s) {unknown} for type '{kind}'; valid keys: {', '.join(['type', *schema])}"
        )
    out: dict[str, Any] = {"type": kind}
    for key, default in schema.items():
        value = config.get(key, default)
        if isinstance(default, tuple):
            if not isinstance(value, list | tuple) or len(value) != 3:
                raise ValueError(f"{where}: key '{key}' = {value!r} must be a list of 3 numbers [x, y, z]")
            out[key] = tuple(_number(where, f"{key}[{i}]", v) for i, v in enumerate(value))
        else:
            out[key] = _number(where, key, value)
            if key in _POSITIVE and out[key] <= 0.0:
                raise ValueError(f"{where}: key '{key}' = {value!r} must be > 0")
    if kind == "line" and not any(out["velocity"]):
        raise ValueError(
            f"{where}: key 'velocity' = {list(out['velocity'])} must be non-zero "
            "(the reference heading is undefined at rest)"
        )
    if kind in ("figure8_helix", "helix") and out["omega"] == 0.0:
        raise ValueError(f"{where}: key 'omega' = 0 is not valid; it must be non-zero [rad/s]")
    return out


def make_trajectory(config: dict, where: str = "trajectory") -> Trajectory:
    """Build a Trajectory from a plain dict (see validate_trajectory_config for the keys)."""
    cfg = validate_trajectory_config(config, where)
    kind = cfg.pop("type")
    return _CLASSES[kind](**cfg)


PLAN_CODES: dict[str, int] = {kind: code for code, (kind, _layout) in PLAN_LAYOUTS.items()}
_AXES = {"x": 0, "y": 1, "z": 2}


def _plan_key(name: str) -> tuple[str, int | None]:
    """A PLAN_LAYOUTS parameter name -> (config key, vector index or None): "origin_x" -> ("origin", 0)."""
    base, _, axis = name.rpartition("_")
    return (base, _AXES[axis]) if axis in _AXES and base else (name, None)


def plan_message(source: str, step: int, config: dict, where: str = "trajectory") -> ReferenceMessage:
    """The path of ``config`` (validated here) as a compact plan message sent at ``step``."""
    cfg = validate_trajectory_config(config, where)
    code = PLAN_CODES[cfg["type"]]
    params = []
    for name, _res, _nbytes in PLAN_LAYOUTS[code][1]:
        key, index = _plan_key(name)
        params.append(cfg[key] if index is None else cfg[key][index])
    return compact_plan(source, step, 0.0, code, params)


def plan_trajectory(message: ReferenceMessage) -> Trajectory:
    """The Trajectory a plan message describes (its quantised parameters)."""
    kind, layout = PLAN_LAYOUTS[int(message.plan[0])]
    cfg: dict[str, Any] = {"type": kind}
    for (name, _res, _nbytes), value in zip(layout, message.plan[1:], strict=True):
        key, index = _plan_key(name)
        if index is None:
            cfg[key] = value
        else:
            cfg.setdefault(key, [0.0, 0.0, 0.0])[index] = value
    return make_trajectory(cfg, where=f"plan from {message.source!r}")


class PlannedEstimate(NamedTuple):
    """The leader reference evaluated from a plan: eta_0 [m], eta0_dot [m/s], eta0_ddot [m/s^2],
    psi_0 [rad], psi0_dot [rad/s]."""

    position: tuple[float, float, float]
    velocity: tuple[float, float, float]
    acceleration: tuple[float, float, float]
    heading: float
    heading_rate: float


def planned_estimate(
    plan: Trajectory, time_base: float, t: float, sample: ReferenceMessage | None = None
) -> PlannedEstimate:
    """The plan at t - time_base [s], plus the deviation sample's correction (module docstring)."""
    p, v, a = plan.derivatives(t - time_base)
    if sample is not None:
        ps, vs, _ = plan.derivatives(sample.t - time_base)
        dt = t - sample.t
        dv = (sample.velocity[0] - vs[0], sample.velocity[1] - vs[1], sample.velocity[2] - vs[2])
        p = (
            p[0] + sample.position[0] - ps[0] + dv[0] * dt,
            p[1] + sample.position[1] - ps[1] + dv[1] * dt,
            p[2] + sample.position[2] - ps[2] + dv[2] * dt,
        )
        v = (v[0] + dv[0], v[1] + dv[1], v[2] + dv[2])
    speed2 = v[0] * v[0] + v[1] * v[1]
    rate = (v[0] * a[1] - v[1] * a[0]) / speed2 if speed2 > 0.0 else 0.0
    return PlannedEstimate(p, v, a, math.atan2(v[1], v[0]), rate)
