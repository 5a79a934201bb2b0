"""Performance and communication-load metrics (the paper's Section 5 and Table 1, docs/paper-notes.md).

Pure functions over numpy arrays; nothing here reads files or knows about the run loop.

- position error of a vehicle against its own reference (the leader against its path eta_0, a
  follower against its virtual reference eta_ri): RMSE and MAE of the Euclidean distance [m];
- formation error of follower i: || p_i - (p_0 + R(psi_0) d_i0) || [m], with p_0, psi_0 the
  leader's reference position and heading and d_i0 the offset in the leader's path frame
  (R rotates about the earth z axis, z positive down, so d's z component is unrotated);
  ``leader_path`` takes p_0, psi_0 from the recorded columns and ``offset_series`` lays out d_i0
  as formation events change it (the one rule the master's summary, the report and the tests use);
- trigger statistics: broadcasts N_etc, the periodic baseline N_per = T_total / T_s, the reduction
  ratio 1 - N_etc / N_per, and the minimum and mean inter-event time (the Zeno check).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np


def _distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    if a.shape != b.shape or a.ndim != 2:
        raise ValueError(
            f"positions must be two arrays of the same shape (n, d); got {a.shape} and {b.shape}"
        )
    return np.sqrt(np.sum((a - b) ** 2, axis=1))


def position_errors(position: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Euclidean position error per sample [m]; both arrays are (n, 3) in metres."""
    return _distance(position, reference)


def rmse(errors: np.ndarray) -> float:
    """Root mean square of a 1-D error array (NaN samples ignored); NaN when there is no sample."""
    e = np.asarray(errors, dtype=float)
    e = e[np.isfinite(e)]
    return float(np.sqrt(np.mean(e * e))) if e.size else math.nan


def mae(errors: np.ndarray) -> float:
    """Mean absolute value of a 1-D error array (NaN samples ignored); NaN when there is no sample."""
    e = np.asarray(errors, dtype=float)
    e = e[np.isfinite(e)]
    return float(np.mean(np.abs(e))) if e.size else math.nan


def ideal_formation_position(
    leader_position: np.ndarray, leader_heading: np.ndarray, offset: np.ndarray
) -> np.ndarray:
    """p_0 + R(psi_0) d_i0 per sample [m].

    leader_position (n, 3) [m], leader_heading (n,) [rad], offset (n, 3) or (3,) [m] in the
    leader's path frame (x forward, y starboard, z down).
    """
    p0 = np.asarray(leader_position, dtype=float)
    psi = np.asarray(leader_heading, dtype=float)
    d = np.broadcast_to(np.asarray(offset, dtype=float), p0.shape)
    c, s = np.cos(psi), np.sin(psi)
    out = np.empty_like(p0)
    out[:, 0] = p0[:, 0] + c * d[:, 0] - s * d[:, 1]
    out[:, 1] = p0[:, 1] + s * d[:, 0] + c * d[:, 1]
    out[:, 2] = p0[:, 2] + d[:, 2]
    return out


def leader_path(
    column: Callable[[str], np.ndarray | None], leader: str
) -> tuple[np.ndarray, np.ndarray, bool]:
    """(eta_0 (n, 3) [m], psi_0 (n,) [rad], from_reference) of the leader per recorded row.

    ``column(name)`` returns the recorded column ``name`` (e.g. ``"L.ref_x"``) or None when it was
    not recorded. With the leader's reference diagnostics (ref_x, ref_y, ref_z, ref_vx, ref_vy):
    its reference position and the path heading psi_0 = atan2(ref_vy, ref_vx), as the leader
    broadcasts them (from_reference True); without them, its measured x, y, z and psi (False).
    """
    ref = [column(f"{leader}.ref_{c}") for c in ("x", "y", "z", "vx", "vy")]
    if all(c is not None for c in ref):
        return np.column_stack(ref[:3]), np.arctan2(ref[4], ref[3]), True
    pos = [column(f"{leader}.{c}") for c in ("x", "y", "z", "psi")]
    missing = [c for c, v in zip(("x", "y", "z", "psi"), pos, strict=True) if v is None]
    if missing:
        raise KeyError(
            f"leader {leader!r} has neither its reference (ref_x, ref_y, ref_z, ref_vx, "
            f"ref_vy) nor its measured pose recorded: missing {leader}.{missing[0]}"
        )
    return np.column_stack(pos[:3]), np.asarray(pos[3]), False


def offset_series(rows: int, changes: Sequence[tuple[int, Sequence[float]]]) -> np.ndarray:
    """d_i0 [m] per row (rows, 3): piecewise constant, ``changes`` the (first row, offset) pairs in
    the order they apply (a later pair on the same row wins); rows before the first change are 0."""
    d = np.zeros((rows, 3))
    for i, (k, vec) in enumerate(changes):
        end = changes[i + 1][0] if i + 1 < len(changes) else rows
        d[k:end] = vec
    return d


def first_row_at(time_s: np.ndarray, t_s: float) -> int:
    """The first row of the ascending times ``time_s`` [s] at or after ``t_s`` [s] (1e-9 s slack
    for the rounding of recorded times): the row an event at ``t_s`` first shows in."""
    return int(np.searchsorted(np.asarray(time_s, dtype=float), t_s - 1e-9, side="left"))


def formation_errors(
    position: np.ndarray, leader_position: np.ndarray, leader_heading: np.ndarray, offset: np.ndarray
) -> np.ndarray:
    """|| p_i - (p_0 + R(psi_0) d_i0) || per sample [m]."""
    return _distance(position, ideal_formation_position(leader_position, leader_heading, offset))


def periodic_baseline(total_time_s: float, period_s: float) -> int:
    """N_per = T_total / T_s, the broadcasts of a periodic scheme (rounded to the nearest integer)."""
    if period_s <= 0:
        raise ValueError(f"periodic period must be > 0 s, got {period_s!r}")
    return round(total_time_s / period_s)


def reduction_ratio(broadcasts: int, baseline: int) -> float:
    """1 - N_etc / N_per; NaN when the baseline is zero."""
    return 1.0 - broadcasts / baseline if baseline > 0 else math.nan


def inter_event_times(trigger_times_s: Sequence[float]) -> np.ndarray:
    """Intervals between consecutive trigger instants [s]."""
    t = np.asarray(trigger_times_s, dtype=float)
    return np.diff(t) if t.size > 1 else np.zeros(0)


def inter_event_stats(trigger_times_s: Sequence[float]) -> tuple[float, float]:
    """(minimum, mean) inter-event time [s]; (NaN, NaN) with fewer than two trigger instants."""
    dt = inter_event_times(trigger_times_s)
    if dt.size == 0:
        return math.nan, math.nan
    return float(dt.min()), float(dt.mean())


# -- the steady part of a run: one rule for summary.json, the report and the sweep ----------------
TRANSIENT_EVENTS: tuple[str, ...] = ("formation", "link_down", "link_up", "kill_agent")
"""The event kinds that move the formation: a transient window follows each of them."""
STEADY_WINDOW_S = 10.0
"""The default length of a transient window [s]."""


def transient_windows(
    events: Sequence[tuple[str, float]], window_s: float = STEADY_WINDOW_S
) -> list[tuple[float, float]]:
    """The transient windows [start, start + window_s) [s] after t = 0 and after every event of a
    TRANSIENT_EVENTS kind; ``events``: (kind, time [s]) of the run's own events. Sorted, one per
    distinct start."""
    starts = sorted({0.0, *(float(t) for kind, t in events if kind in TRANSIENT_EVENTS)})
    return [(t0, t0 + float(window_s)) for t0 in starts]


def steady_mask(time_s: np.ndarray, windows: Sequence[tuple[float, float]]) -> np.ndarray:
    """True where t lies outside every window [start, end)."""
    time_s = np.asarray(time_s, dtype=float)
    mask = np.ones(time_s.shape, dtype=bool)
    for t0, t1 in windows:
        mask &= ~((time_s >= t0) & (time_s < t1))
    return mask


def steady_max(
    time_s: np.ndarray, errors: np.ndarray, windows: Sequence[tuple[float, float]]
) -> tuple[float | None, float | None]:
    """(the largest finite error outside the windows, its time [s]); (None, None) when there is
    no such sample (a run shorter than its windows, or NaN errors only)."""
    errors = np.asarray(errors, dtype=float)
    mask = steady_mask(time_s, windows) & np.isfinite(errors)
    if not mask.any():
        return None, None
    i = int(np.argmax(np.where(mask, errors, -np.inf)))
    return float(errors[i]), float(np.asarray(time_s)[i])
