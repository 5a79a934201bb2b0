"""What stops a run whose numbers left physics, and how close the vehicles came to each other.

The divergence guard (``DivergenceGuard``, called by the master once per step after the step is
recorded) stops a run with ``StopRun`` (exit 1, the results up to that step kept) as soon as, for
any vehicle:

- its speed sqrt(u^2 + v^2 + w^2) exceeds ``simulation.max_speed_m_s``;
- the speed of the reference it tracks, sqrt(ref_vx^2 + ref_vy^2 + ref_vz^2), exceeds
  ``simulation.max_reference_speed_m_s``, or the reference is not finite;
- the distance between its position and that reference exceeds ``simulation.max_tracking_error_m``;
- one of its observer's disturbance estimates (dhat_u, dhat_q, dhat_r) is larger in magnitude than
  ``simulation.max_disturbance_estimate``, or not finite: the observer diverged (a step too coarse
  for its gains, say), which the commands' saturation would hide until they turn NaN.

The reason names the vehicle, the quantity, its value, the bound and the time. The bounds are keys
of ``[simulation]`` (``check_guard_keys``), far above what a vehicle of metres and metres per second
can do, so that a run that works never meets them; ``0`` is not allowed, a bound is always on.

``simulation.safety_distance_m`` is not a stop: ``min_separation`` (computed from the recorded
positions after the run) gives every vehicle's closest approach, and the run's closing lines warn
when it is under the safety distance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from orchestrator.runtime.checker import Checker

GUARD_DEFAULTS: dict[str, float] = {
    "max_speed_m_s": 20.0,
    "max_reference_speed_m_s": 500.0,
    "max_tracking_error_m": 500.0,
    "max_disturbance_estimate": 1e6,
    "safety_distance_m": 1.0,
}
"""[simulation] keys of this module and their defaults (m/s, m/s, m, the estimates' own units:
m/s^2 and rad/s^2, m)."""
DHAT_NAMES = ("dhat_u", "dhat_q", "dhat_r")
"""The observers' disturbance estimates among an agent's diagnostics."""
GUARD_LIMIT = 1e6
"""Every bound is in (0, 1e6]: above it a bound could never stop anything."""


@dataclass(frozen=True)
class GuardBounds:
    max_speed_m_s: float = GUARD_DEFAULTS["max_speed_m_s"]
    max_reference_speed_m_s: float = GUARD_DEFAULTS["max_reference_speed_m_s"]
    max_tracking_error_m: float = GUARD_DEFAULTS["max_tracking_error_m"]
    max_disturbance_estimate: float = GUARD_DEFAULTS["max_disturbance_estimate"]
    safety_distance_m: float = GUARD_DEFAULTS["safety_distance_m"]

    def as_dict(self) -> dict[str, float]:
        return {k: getattr(self, k) for k in GUARD_DEFAULTS}


def check_guard_keys(chk: Checker, sim_t: Any) -> GuardBounds:
    """The guard's keys of [simulation] (the caller has checked the key names)."""
    if not isinstance(sim_t, dict):
        return GuardBounds()
    values = {}
    for key, default in GUARD_DEFAULTS.items():
        v = chk.number(sim_t, key, "simulation", default=default, lo=0.0, lo_open=True)
        if v is not None and v > GUARD_LIMIT:
            chk.error(f"simulation.{key}", v, f"must be at most {GUARD_LIMIT:g}")
            v = None
        values[key] = default if v is None else float(v)
    return GuardBounds(**values)


class DivergenceGuard:
    """The per-step check of the module docstring. ``diagnostics``: each vehicle's diagnostic
    names (a vehicle whose agent reports no ``ref_x``..``ref_vz`` is checked on its speed only)."""

    def __init__(
        self, bounds: GuardBounds, diagnostics: dict[str, tuple[str, ...]], step_s: float | None = None
    ) -> None:
        self.bounds = bounds
        self._v2 = bounds.max_speed_m_s**2
        self._r2 = bounds.max_reference_speed_m_s**2
        self._e2 = bounds.max_tracking_error_m**2
        self._dmax = bounds.max_disturbance_estimate
        self._refs: dict[str, tuple[int, int] | None] = {}
        self._dhat: dict[str, tuple[tuple[int, str], ...]] = {}  # vehicle -> (index, name) of each estimate
        self.step_s = step_s  # the run's step [s], named when an observer diverges
        for n, names in diagnostics.items():
            names = tuple(names)
            ok = all(c in names for c in ("ref_x", "ref_y", "ref_z", "ref_vx", "ref_vy", "ref_vz"))
            self._refs[n] = (names.index("ref_x"), names.index("ref_vx")) if ok else None
            self._dhat[n] = tuple((names.index(c), c) for c in DHAT_NAMES if c in names)

    def check(self, k: int, t: float, y: dict, diagnostics: dict) -> str | None:
        """None, or why the run must stop at step k (t [s]): y the measurements, diagnostics the
        agents' diagnostics of that step (an empty tuple for a vehicle without a reply)."""
        v2max, r2max, e2max = self._v2, self._r2, self._e2
        for n, refs in self._refs.items():
            s = y[n]
            v2 = s[5] * s[5] + s[6] * s[6] + s[7] * s[7]
            if v2 > v2max:
                return self._reason(n, "speed", math.sqrt(v2), "max_speed_m_s", k, t)
            d = diagnostics.get(n)
            if not d:
                continue
            for j, name in self._dhat.get(n, ()):
                if not -self._dmax <= d[j] <= self._dmax:  # NaN too
                    return self._observer_diverged(n, name, d[j], k, t)
            if refs is None:
                continue
            i, j = refs
            rv2 = d[j] * d[j] + d[j + 1] * d[j + 1] + d[j + 2] * d[j + 2]
            ex, ey, ez = s[0] - d[i], s[1] - d[i + 1], s[2] - d[i + 2]
            e2 = ex * ex + ey * ey + ez * ez
            if rv2 <= r2max and e2 <= e2max:  # the usual case: one test (NaN fails both)
                continue
            if not math.isfinite(rv2 + e2):
                bad = [
                    f"{c} = {d[i + m]!r}"
                    for m, c in enumerate(("ref_x", "ref_y", "ref_z"))
                    if not math.isfinite(d[i + m])
                ]
                bad += [
                    f"{c} = {d[j + m]!r}"
                    for m, c in enumerate(("ref_vx", "ref_vy", "ref_vz"))
                    if not math.isfinite(d[j + m])
                ]
                at = f"at t = {t:.6g} s (step {k})"
                if bad:
                    return f"divergence: the reference of {n} is not finite ({', '.join(bad)}) {at}"
                # a finite reference: its speed or its distance to the vehicle overflowed when squared
            if rv2 > r2max:
                return self._reason(n, "reference speed", math.sqrt(rv2), "max_reference_speed_m_s", k, t)
            return self._reason(
                n, "tracking error (distance to its reference)", math.sqrt(e2), "max_tracking_error_m", k, t
            )
        return None

    def _observer_diverged(self, n: str, name: str, value: float, k: int, t: float) -> str:
        step = f"; the step h = {self.step_s:g} s may be too coarse for its gains" if self.step_s else ""
        return (
            f"divergence: {n}'s observer diverged: its disturbance estimate {name} = {value:.6g} is beyond "
            f"simulation.max_disturbance_estimate = {self._dmax:g} at t = {t:.6g} s (step {k}){step}"
        )

    def _reason(self, n: str, what: str, value: float, key: str, k: int, t: float) -> str:
        unit = "m" if key.endswith("_m") else "m/s"
        return (
            f"divergence: {n} {what} = {value:.6g} {unit} > simulation.{key} = "
            f"{getattr(self.bounds, key):g} {unit} at t = {t:.6g} s (step {k})"
        )


def min_separation(time: np.ndarray, positions: dict[str, np.ndarray]) -> dict[str, dict | None]:
    """Per vehicle, its closest approach to any other vehicle over the recorded rows:
    {"min_separation_m", "min_separation_with", "min_separation_time_s"} (None with fewer than two
    vehicles or no finite row). positions: vehicle -> (rows, 3) [m]."""
    names = list(positions)
    out: dict[str, dict | None] = {n: None for n in names}
    if len(names) < 2 or len(time) == 0:
        return out
    P = np.stack([positions[n] for n in names], axis=1)  # rows x vehicles x 3
    best = {n: (math.inf, None, None) for n in names}
    for a in range(len(names)):
        d = np.linalg.norm(P[:, a + 1 :, :] - P[:, a : a + 1, :], axis=2)  # rows x (vehicles after a)
        if d.size == 0:
            continue
        d = np.where(np.isfinite(d), d, np.inf)
        for m in range(d.shape[1]):
            b = a + 1 + m
            r = int(np.argmin(d[:, m]))
            v = float(d[r, m])
            if not math.isfinite(v):
                continue
            for x, other in ((names[a], names[b]), (names[b], names[a])):
                if v < best[x][0]:
                    best[x] = (v, other, float(time[r]))
    for n, (v, other, when) in best.items():
        if other is not None:
            out[n] = {"min_separation_m": v, "min_separation_with": other, "min_separation_time_s": when}
    return out


def separation_over_time(positions: dict[str, np.ndarray]) -> np.ndarray:
    """The smallest distance between any two vehicles at each row [m] (inf with one vehicle)."""
    names = list(positions)
    if len(names) < 2:
        return np.full(len(next(iter(positions.values()), np.zeros((0, 3)))), np.inf)
    P = np.stack([positions[n] for n in names], axis=1)
    out = np.full(P.shape[0], np.inf)
    for a in range(len(names) - 1):
        d = np.linalg.norm(P[:, a + 1 :, :] - P[:, a : a + 1, :], axis=2)
        out = np.fmin(out, np.nanmin(np.where(np.isfinite(d), d, np.inf), axis=1))
    return out
