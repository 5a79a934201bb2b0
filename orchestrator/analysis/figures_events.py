"""What every formation figure takes from the run's own events, and the figures any scenario needs
beyond the paper's: commands against their limits, the minimum separation over time, broadcasts
per second.

- ``run_events(run)``: the run's formation / kill / set_parameter events (markers) and link-down
  intervals (a killed vehicle's links down from its kill to the end; from
  each ``link_down`` to its ``link_up``, or to the end), from the events of its scenario.toml that
  took place (``Run.events``: a run stopped early shows none after its end);
- ``mark_events(ax, run)``: dashed lines at the markers and shaded link-down intervals on a time
  axis; ``zoom_window(run, kind)``: the window a zoom panel enlarges, from those events (None for
  a run without them: no zoom panel);
- ``formation_order(offsets)``: the order in which a formation's slots (the leader at 0 included)
  are joined so that a V stays a V: around the slots' centroid by angle, or along the line when
  they are collinear.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from agents.messages import COMMAND_NAMES
from agents.tracking import validate_tracking_config
from orchestrator.analysis.rundir import Run
from orchestrator.runtime.guards import GUARD_DEFAULTS, separation_over_time

DENSE_BROADCASTS = 300
"""More broadcasts than this per vehicle: the instants are drawn as broadcasts per second."""


def run_events(run: Run) -> tuple[list[tuple[float, str]], list[tuple[float, float, str]]]:
    """(markers [(t, label)], link-down intervals [(t0, t1, "A-B")]) of the run (module docstring)."""
    end = float(run.time[-1]) if len(run.time) else 0.0
    markers: list[tuple[float, str]] = []
    down: dict[frozenset, float] = {}
    intervals: list[tuple[float, float, str]] = []
    events = sorted(run.events, key=lambda e: float(e.get("time", 0.0)))
    links = [tuple(x.get("between", ())) for x in (run.scenario.get("topology") or {}).get("links", ())]
    killed: set[str] = set()
    for e in events:
        kind, t = e.get("kind"), float(e.get("time", 0.0))
        if kind in ("formation", "kill_agent"):
            markers.append((t, "formation change" if kind == "formation" else f"{e.get('vehicle')} killed"))
        if kind == "kill_agent":  # its links are down from then on (a later link_up leaves them down)
            killed.add(str(e.get("vehicle")))
            for pair in (frozenset(p) for p in links if len(p) == 2 and e.get("vehicle") in p):
                down.setdefault(pair, t)
        elif kind == "set_parameter":
            markers.append((t, f"{e.get('vehicle')} {e.get('name')} = {e.get('value')}"))
        elif kind in ("link_down", "link_up") and len(e.get("between", ())) == 2:
            pair = frozenset(e["between"])
            if kind == "link_down":
                down.setdefault(pair, t)
            elif pair in down and not (pair & killed):
                intervals.append((down.pop(pair), t, "-".join(e["between"])))
    intervals += [(t0, end, "-".join(sorted(p))) for p, t0 in down.items()]
    return markers, sorted(intervals)


def mark_events(ax, run: Run, labels: bool = False) -> None:
    """Dashed lines at the run's formation, kill and set_parameter events, shaded link-down intervals."""
    markers, intervals = run_events(run)
    lo, hi = ax.get_xlim()  # call after the data is drawn: the marks keep its range
    markers = [(t, x) for t, x in markers if lo <= t <= hi]
    intervals = [(max(t0, lo), min(t1, hi), p) for t0, t1, p in intervals if t1 >= lo and t0 <= hi]
    for t, text in markers:
        ax.axvline(t, color="0.3", ls="--", lw=0.8)
        if labels:
            ax.annotate(text, (t, 1.0), xycoords=("data", "axes fraction"), fontsize=7, rotation=90, va="top")
    for t0, t1, pair in intervals:
        ax.axvspan(t0, t1, color="C3", alpha=0.08, lw=0)
        if labels:
            ax.annotate(
                f"{pair} down",
                (t0, 0.98),
                xycoords=("data", "axes fraction"),
                fontsize=7,
                va="top",
                color="C3",
            )


def event_note(run: Run) -> str:
    """The run's events in words, for captions ("" without any)."""
    markers, intervals = run_events(run)
    parts = [f"{text} at {t:g} s" for t, text in markers]
    parts += [f"link {pair} down {t0:g}-{t1:g} s" for t0, t1, pair in intervals]
    return ("; dashed: " + ", ".join(parts) + " (shaded: links down)") if parts else ""


def zoom_window(run: Run, kind: str) -> tuple[float, float, str] | None:
    """(t0, t1, title) the zoom panel enlarges: ``kind`` "cut" the first link-down interval (5 s
    either side), "restore" 5 s either side of the last link-up or formation event; None without."""
    markers, intervals = run_events(run)
    end = float(run.time[-1]) if len(run.time) else 0.0
    if kind == "cut" and intervals:
        t0, t1, pair = intervals[0]
        return (
            max(0.0, t0 - 5.0),
            min(end, t1 + 5.0),
            f"enlarged {max(0.0, t0 - 5):g}-{min(end, t1 + 5):g} s (link {pair} down {t0:g}-{t1:g} s)",
        )
    ups = [(t1, f"link {pair} restored at {t1:g} s") for _t0, t1, pair in intervals if t1 < end]
    ups += [(t, f"{text} at {t:g} s") for t, text in markers]
    if kind == "restore" and ups:
        t, text = max(ups)
        return (
            max(0.0, t - 5.0),
            min(end, t + 5.0),
            f"enlarged {max(0.0, t - 5):g}-{min(end, t + 5):g} s ({text})",
        )
    return None


def formation_order(offsets: Mapping[str, Sequence[float]]) -> list[str]:
    """The slots' names in drawing order (module docstring); offsets: name -> [dx, dy, dz]."""
    names = list(offsets)
    if len(names) < 3:
        return names
    P = np.array([[float(offsets[n][0]), float(offsets[n][1])] for n in names])
    c = P.mean(axis=0)
    _u, s, vt = np.linalg.svd(P - c)
    if s[1] < 1e-6 * max(s[0], 1e-12):  # collinear: along the line
        key = (P - c) @ vt[0]
        return [names[i] for i in np.argsort(key, kind="stable")]
    ang = np.arctan2(P[:, 1] - c[1], P[:, 0] - c[0])
    return [names[i] for i in np.argsort(ang, kind="stable")]


def closed(order: Sequence[str], offsets: Mapping[str, Sequence[float]]) -> bool:
    """Whether the shape is closed (a polygon) rather than a line."""
    return len(order) >= 3 and formation_order(offsets) == list(order) and not _collinear(offsets)


def _collinear(offsets: Mapping[str, Sequence[float]]) -> bool:
    P = np.array([[float(d[0]), float(d[1])] for d in offsets.values()])
    if len(P) < 3:
        return True
    s = np.linalg.svd(P - P.mean(axis=0), compute_uv=False)
    return bool(s[1] < 1e-6 * max(s[0], 1e-12))


def offsets_at(run: Run, t: float) -> dict[str, list[float]]:
    """Every vehicle's slot at time t [s]: the leader at 0, the followers' offsets after the
    formation events up to t."""
    current = {f: list(d) for f, d in run.scenario.get("formation", {}).get("offsets", {}).items()}
    for e in sorted(run.events, key=lambda e: float(e.get("time", 0.0))):
        if e.get("kind") == "formation" and float(e["time"]) <= t + 1e-9:
            current.update({n: list(d) for n, d in e.get("offsets", {}).items()})
    slots = {run.leader: [0.0, 0.0, 0.0]} if run.leader else {}
    slots.update({f: current[f] for f in run.followers if f in current})
    return slots


def command_limits(run: Run, vehicle: str) -> dict[str, float]:
    """The vehicle's command limits [N, N m] from its resolved tracking table."""
    tracking = dict(run.agent_config(vehicle).get("tracking", {"method": "fosmo-fotsmc"}))
    try:
        return dict(validate_tracking_config(tracking, f"{vehicle}.tracking")["limits"])
    except ValueError:
        return {}


def saturated_share(values: np.ndarray, limit: float) -> float:
    """The share of the finite samples at the limit (within 1e-9 relative)."""
    v = values[np.isfinite(values)]
    return float(np.mean(np.abs(v) >= limit * (1.0 - 1e-9))) if v.size else math.nan


def figure_commands(page, pyplot, save) -> None:
    """Commands against their limits, per channel, every vehicle, with the saturated share."""
    run = page.full
    fig, axes = pyplot().subplots(len(COMMAND_NAMES), 1, figsize=(9, 7), sharex=True)
    for ax, ch in zip(axes, COMMAND_NAMES, strict=True):
        top = 0.0
        for v in page.vehicles:
            y = run.series(v, ch)
            if y is None:
                continue
            lim = command_limits(run, v).get(ch)
            share = saturated_share(y, lim) if lim else math.nan
            label = f"{v} ({100 * share:.1f} % at the limit)" if math.isfinite(share) else v
            ax.plot(page.run.time, page.run.series(v, ch), color=page.colors[v], lw=0.6, label=label)
            if lim:
                top = max(top, lim)
        if top:
            ax.axhline(top, color="k", ls=":", lw=0.9)
            ax.axhline(-top, color="k", ls=":", lw=0.9)
        mark_events(ax, run)
        ax.set_ylabel(f"{ch} [{'N' if ch == 'tau_u' else 'N m'}]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6, ncol=3, loc="upper right")
    axes[-1].set_xlabel("t [s]")
    save(
        fig,
        "commands",
        "commands against their limits (dotted), the share of steps at the limit in the legend"
        + event_note(run),
    )


def figure_separation(page, pyplot, save) -> None:
    """The smallest distance between any two vehicles over time, against the safety distance."""
    run = page.full
    if len(page.vehicles) < 2:
        return
    d = separation_over_time({v: run.position(v) for v in page.vehicles})
    safety = float(
        run.scenario.get("simulation", {}).get("safety_distance_m", GUARD_DEFAULTS["safety_distance_m"])
    )
    fig, ax = pyplot().subplots(figsize=(8, 3.4))
    ax.plot(run.time, d, color="C0", lw=0.9, label="closest pair")
    ax.axhline(safety, color="C3", ls="--", lw=0.9, label=f"safety distance {safety:g} m")
    if len(d) and np.isfinite(d).any():
        i = int(np.nanargmin(d))
        ax.plot(run.time[i], d[i], "v", color="C3")
        ax.annotate(
            f"{d[i]:.2f} m at {run.time[i]:.1f} s",
            (run.time[i], d[i]),
            fontsize=8,
            xytext=(4, 4),
            textcoords="offset points",
        )
    mark_events(ax, run)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("min separation [m]")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    save(fig, "separation", "the smallest distance between any two vehicles" + event_note(run))


def figure_broadcast_rate(page, pyplot, save, instants: Mapping[str, np.ndarray]) -> None:
    """Broadcasts per second per vehicle (1 s bins), the leader included."""
    run = page.full
    end = float(run.time[-1]) if len(run.time) else 1.0
    bins = np.arange(0.0, math.ceil(end) + 1.0, 1.0)
    fig, ax = pyplot().subplots(figsize=(8, 3.6))
    for v, t in instants.items():
        counts, edges = np.histogram(t, bins=bins)
        ax.step(edges[:-1], counts, where="post", color=page.colors[v], lw=0.8, label=f"{v} ({len(t)})")
    mark_events(ax, run)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("broadcasts per second")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=4)
    save(
        fig,
        "broadcast_rate",
        "broadcasts per second per vehicle, leader included (total in the legend)" + event_note(run),
    )


def dense(instants: Mapping[str, np.ndarray]) -> bool:
    return any(len(t) > DENSE_BROADCASTS for t in instants.values())
