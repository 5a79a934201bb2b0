"""The report's PNG figures: the equivalents of the paper's Figs. 4-19 (He et al. 2025, Section 5).

:func:`figures_case1` draws Figs. 4-8 for the single-vehicle runs (one line per method),
:func:`figures_formation` Figs. 9-19 for one formation run (periodic: 9-13; event-triggered:
14-19). Each writes its PNGs into a directory and returns them as :class:`Figure` (file, caption).
Lines are drawn from a thinned view of a run (:meth:`Run.thinned`); the numbers use the full run.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agents.observers import make_nominal_model
from orchestrator.analysis.figures_events import (
    closed,
    dense,
    event_note,
    figure_broadcast_rate,
    figure_commands,
    figure_separation,
    formation_order,
    mark_events,
    offsets_at,
    zoom_window,
)
from orchestrator.analysis.measures import (
    PAPER_CASE1_ORDER,
    case1_table,
    formation_error,
    is_paper_case1,
    is_paper_case2,
    number_or_inf,
    position_error,
    true_disturbance,
)
from orchestrator.analysis.rundir import Run

# Nominal model masses (paper Appendix A) used to express the true disturbance tau_d in the
# observer's units (tau_d / m_i) when the method configuration does not name its own.
NOMINAL_MASS: dict[str, float] = {"m1": 34.61, "m4": 8.42, "m5": 8.42}
# observer channel -> (its estimate's diagnostic, the applied disturbance, the mass dividing it)
DISTURBANCE_CHANNELS: tuple[tuple[str, str, str, str], ...] = (
    ("u", "dhat_u", "tau_d1", "m1"),
    ("q", "dhat_q", "tau_d4", "m4"),
    ("r", "dhat_r", "tau_d5", "m5"),
)
# (measured, desired) velocity diagnostics of the tracking layer, and the axis label of their error
VELOCITY_CHANNELS: tuple[tuple[str, str], ...] = (("u", "ud"), ("q", "qd"), ("r", "rd"))
VELOCITY_LABELS: tuple[str, ...] = ("u - u_d [m/s]", "q - q_d [rad/s]", "r - r_d [rad/s]")


def pyplot():
    """matplotlib.pyplot with the Agg backend (files only, no display)."""
    import matplotlib  # heavy: loaded when the first figure is drawn, the backend set before pyplot

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # heavy: see above

    return plt


@dataclass
class Figure:
    """One written PNG: its file name (in the report directory) and its caption."""

    file: str
    caption: str


def _save(fig, out: Path, name: str, caption: str, figures: list[Figure]) -> None:
    plt = pyplot()
    fig.tight_layout()
    fig.savefig(out / name, dpi=110)
    plt.close(fig)
    figures.append(Figure(name, caption))


def _velocity_error(run: Run, vehicle: str, state: str, desired: str) -> np.ndarray | None:
    """U - U_d of the tracking layer (e.g. u - ud), or None when either is not recorded."""
    if not run.has(vehicle, state, desired):
        return None
    return run.series(vehicle, state) - run.series(vehicle, desired)


# ----------------------------------------------------------------------------------------------
# Case 1: one vehicle per method
# ----------------------------------------------------------------------------------------------


PAPER_FIGURE = r" \(paper Figs?\. [0-9/, ]+\)"
"""A caption's paper figure number, left out for a run not of the paper's scenarios."""
SINGLE = "Single vehicle: "
"""How a figure of single-vehicle runs not all the paper's own (case 1) is captioned."""


def _case1_label(run: Run) -> str:
    return run.method(run.vehicles[0])


def figures_case1(runs: Sequence[Run], out: Path) -> list[Figure]:
    """Figs. 4-8 of the paper for the single-vehicle runs (one line per method)."""
    figures: list[Figure] = []
    runs = [r.thinned() for r in runs]
    runs = sorted(
        runs,
        key=lambda r: (
            PAPER_CASE1_ORDER.index(_case1_label(r)) if _case1_label(r) in PAPER_CASE1_ORDER else 99,
            r.label,
        ),
    )
    names = [_case1_label(r) for r in runs]
    if len(set(names)) < len(names):
        names = [f"{n} ({r.label})" for n, r in zip(names, runs, strict=True)]
    _case1_track3d(runs, names, out, figures)
    _case1_error_rows(
        runs,
        names,
        _case1_position_errors,
        [f"{axis} - {axis}_d [m]" for axis in "xyz"],
        out,
        "case1_position_error.png",
        "Case 1: position errors per method (paper Fig. 5)",
        figures,
    )
    _case1_rmse_mae(runs, names, out, figures)
    _case1_error_rows(
        runs,
        names,
        lambda run: [_velocity_error(run, run.vehicles[0], s, d) for s, d in VELOCITY_CHANNELS],
        VELOCITY_LABELS,
        out,
        "case1_velocity_error.png",
        "Case 1: velocity errors per method (paper Fig. 7)",
        figures,
    )
    _case1_disturbance(runs, names, out, figures)
    if not all(is_paper_case1(r) for r in runs):  # a scenario of the user's: not the paper's figures
        figures = [
            Figure(f.file, re.sub(PAPER_FIGURE, "", f.caption.replace("Case 1: ", SINGLE, 1)))
            for f in figures
        ]
    return figures


def _case1_track3d(runs: Sequence[Run], names: Sequence[str], out: Path, figures: list[Figure]) -> None:
    """Fig. 4: 3D track against the reference."""
    fig = pyplot().figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    ref_drawn = False
    for run, name in zip(runs, names, strict=True):
        v = run.vehicles[0]
        ref = run.reference(v)
        if ref is not None and not ref_drawn:
            ax.plot(ref[:, 0], ref[:, 1], ref[:, 2], "k--", lw=1.2, label="reference")
            ref_drawn = True
        p = run.position(v)
        ax.plot(p[:, 0], p[:, 1], p[:, 2], lw=0.9, label=name)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m] (down)")
    ax.invert_zaxis()
    ax.legend(fontsize=8)
    _save(
        fig,
        out,
        "case1_track3d.png",
        "Case 1: 3D track against the reference per method (paper Fig. 4)",
        figures,
    )


def _case1_position_errors(run: Run) -> list[np.ndarray | None]:
    """x - x_d, y - y_d, z - z_d of the run's vehicle (three Nones when the reference is missing)."""
    err = position_error(run, run.vehicles[0])
    return [None] * 3 if err is None else [err[:, i] for i in range(3)]


def _case1_error_rows(
    runs: Sequence[Run],
    names: Sequence[str],
    errors: Callable[[Run], Sequence[np.ndarray | None]],
    ylabels: Sequence[str],
    out: Path,
    file: str,
    caption: str,
    figures: list[Figure],
) -> None:
    """Figs. 5 and 7: three error rows over time, one line per method (errors(run): one per row)."""
    fig, axes = pyplot().subplots(3, 1, figsize=(8, 7), sharex=True)
    for run, name in zip(runs, names, strict=True):
        for ax, err in zip(axes, errors(run), strict=True):
            if err is not None:
                ax.plot(run.time, err, lw=0.8, label=name)
    for ax, label in zip(axes, ylabels, strict=True):
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("t [s]")
    axes[0].legend(fontsize=8, ncol=2)
    _save(fig, out, file, caption, figures)


def _case1_rmse_mae(runs: Sequence[Run], names: Sequence[str], out: Path, figures: list[Figure]) -> None:
    """Fig. 6: RMSE and MAE bars per axis and of the 3D distance."""
    table = {r["run"]: r for r in case1_table(runs)}
    fig, axes = pyplot().subplots(1, 2, figsize=(10, 4))
    width = 0.8 / max(len(runs), 1)
    groups = ["x", "y", "z", "3D"]
    for metric, ax in zip(("rmse", "mae"), axes, strict=True):
        for j, (run, name) in enumerate(zip(runs, names, strict=True)):
            row = table[run.label]
            vals = [row.get(f"{metric}_{a}_m", math.nan) for a in "xyz"]
            vals.append(number_or_inf(row.get(f"position_{metric}_m")))
            vals = [v if math.isfinite(v) else 0.0 for v in vals]
            ax.bar(np.arange(len(groups)) + (j - (len(runs) - 1) / 2) * width, vals, width, label=name)
        ax.set_xticks(np.arange(len(groups)), groups)
        ax.set_ylabel(f"{metric.upper()} [m]")
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(fontsize=8)
    _save(
        fig,
        out,
        "case1_rmse_mae.png",
        "Case 1: position RMSE and MAE per axis and of the 3D distance, per method (paper Fig. 6)",
        figures,
    )


def _case1_disturbance(runs: Sequence[Run], names: Sequence[str], out: Path, figures: list[Figure]) -> None:
    """Fig. 8: disturbance estimates against the true lumped disturbance, one row per observer."""
    observers: dict[str, tuple[Run, str]] = {}
    for run, name in zip(runs, names, strict=True):
        observers.setdefault(name.split("-")[0], (run, name))
    if not observers:
        return
    fig, axes = pyplot().subplots(len(observers), 3, figsize=(12, 2.6 * len(observers)), squeeze=False)
    for row, (observer, (run, name)) in enumerate(observers.items()):
        v = run.vehicles[0]
        masses = _nominal_masses(run, v)
        for col, (channel, dhat, tau, mass) in enumerate(DISTURBANCE_CHANNELS):
            ax = axes[row][col]
            true = true_disturbance(run, v, tau)
            if true is not None:
                ax.plot(run.time, true / masses[mass], "k", lw=1.2, label=f"{tau}/{mass} (true)")
            else:
                ax.text(0.5, 0.9, f"{tau} not recorded", transform=ax.transAxes, ha="center")
            est = run.series(v, dhat)
            if est is not None:
                ax.plot(run.time, est, "r--", lw=0.9, label=f"{dhat} ({observer.upper()})")
            ax.set_title(f"{observer.upper()} ({name}): channel {channel}", fontsize=9)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
        axes[row][0].set_ylabel("lumped disturbance")
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    _save(
        fig,
        out,
        "case1_disturbance.png",
        "Case 1: disturbance estimates against the true disturbance tau_d/m_i per observer (paper Fig. 8)",
        figures,
    )


def _nominal_masses(run: Run, vehicle: str) -> dict[str, float]:
    """m1, m4, m5 [kg, kg m^2] of the controller's nominal model (its ``nominal_model`` table through
    ``agents.observers.make_nominal_model``), else the paper's Appendix A values."""
    config = run.agent_config(vehicle).get("tracking", {}).get("nominal_model")
    if isinstance(config, dict):
        return dict(zip(("m1", "m4", "m5"), make_nominal_model(config).masses, strict=True))
    return dict(NOMINAL_MASS)


# ----------------------------------------------------------------------------------------------
# Formation runs
# ----------------------------------------------------------------------------------------------


def _snapshot_indices(time: np.ndarray, n: int = 8) -> list[int]:
    if len(time) == 0:
        return []
    targets = np.linspace(time[0], time[-1], n)
    return sorted({int(np.searchsorted(time, t, side="left").clip(0, len(time) - 1)) for t in targets})


class _Formation:
    """What the figures of one formation run share: the run (full resolution, and thinned for long
    lines), where they go, and the names, colours and paper figure numbers they use."""

    def __init__(self, run: Run, out: Path, equal_aspect: bool = False) -> None:
        self.full = run
        self.paper = is_paper_case2(run)
        self.equal_aspect = equal_aspect
        self.run = run.thinned()
        self.out = out
        self.figures: list[Figure] = []
        self.event = self.run.communication == "event"
        self.fig_no = {
            "3d": 14 if self.event else 9,
            "xy": 15 if self.event else 10,
            "pos": 16 if self.event else 12,
        }
        self.tag = f"{self.run.label} ({'event-triggered' if self.event else 'periodic'})"
        self.prefix = self.run.label
        self.vehicles = self.run.vehicles
        self.colors = {v: f"C{i}" for i, v in enumerate(self.vehicles)}
        self.snaps = _snapshot_indices(self.run.time)
        self.followers = self.run.followers

    def save(self, fig, suffix: str, caption: str) -> None:
        """Write fig as <run label>_<suffix>.png with the caption prefixed by the run's tag (the
        paper's figure number only for a run of the paper's scenarios)."""
        if not self.paper:
            caption = re.sub(PAPER_FIGURE, "", caption)
        _save(fig, self.out, f"{self.prefix}_{suffix}.png", f"{self.tag}: {caption}", self.figures)

    def snapshot_shape(self, i: int) -> tuple[list[str], bool]:
        """The vehicles of snapshot row i in formation order, and whether the shape is closed."""
        slots = offsets_at(self.full, float(self.run.time[i]))
        order = formation_order(slots)
        return order, closed(order, slots)

    def marker(self, vehicle: str) -> str:
        return "s" if self.run.role(vehicle) == "leader" else "o"


def figures_formation(run: Run, out: Path, equal_aspect: bool = False) -> list[Figure]:
    """Figs. 9-19 of the paper for one formation run (periodic: 9-13; event-triggered: 14-19), and
    for any run the commands against their limits, the minimum separation and, when broadcasts are
    dense, broadcasts per second. equal_aspect: the 3-D tracks at true scale."""
    page = _Formation(run, out, equal_aspect)
    _formation_track3d(page)
    _formation_track_xy(page)
    _formation_error(page)
    _formation_position_error(page)
    _formation_velocity_error(page)
    if page.event:
        _formation_threshold(page)
        instants = {v: page.full.trigger_times(v) for v in page.vehicles}
        if page.paper:  # the paper's Figs. 18-19 show the followers
            followers = {f: instants[f] for f in page.followers}
            _formation_trigger_instants(page, followers)
            _formation_inter_event(page, followers)
        else:
            _formation_inter_event(page, instants)
        if dense(instants):
            figure_broadcast_rate(page, pyplot, page.save, instants)
        elif not page.paper:
            _formation_trigger_instants(page, instants)
    figure_commands(page, pyplot, page.save)
    figure_separation(page, pyplot, page.save)
    return page.figures


def _formation_track3d(page: _Formation) -> None:
    """Figs. 9/14: 3D tracks with snapshots and the followers' covered area."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection  # heavy: matplotlib, for this figure only

    run, colors, snaps = page.run, page.colors, page.snaps
    fig = pyplot().figure(figsize=(8, 6.5))
    ax = fig.add_subplot(projection="3d")
    for v in page.vehicles:
        p = run.position(v)
        ax.plot(p[:, 0], p[:, 1], p[:, 2], color=colors[v], lw=0.9, label=v)
        ax.scatter(p[snaps, 0], p[snaps, 1], p[snaps, 2], color=colors[v], marker=page.marker(v), s=22)
    for i in snaps:
        order, is_closed = page.snapshot_shape(i)
        pts = np.array([run.position(v)[i] for v in order])
        if is_closed:
            ax.add_collection3d(Poly3DCollection([pts], facecolor="0.6", alpha=0.35, edgecolor="0.4"))
        elif len(pts) >= 2:
            ax.plot(pts[:, 0], pts[:, 1], pts[:, 2], color="0.45", lw=0.8)
        if run.leader:
            p = run.position(run.leader)[i]
            ax.text(p[0], p[1], p[2], f" {run.time[i]:.0f} s", fontsize=7)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m] (down)")
    if page.equal_aspect:
        ranges = [np.ptp(np.concatenate([run.position(v)[:, k] for v in page.vehicles])) for k in range(3)]
        ax.set_box_aspect([max(r, 1e-6) for r in ranges])
    ax.invert_zaxis()
    ax.legend(fontsize=8)
    scale = "true scale" if page.equal_aspect else "axes scaled to fill the box"
    page.save(
        fig,
        "track3d",
        f"3D tracks ({scale}), snapshots with their times (squares leader, circles followers) and the "
        f"formation's shape, leader included (paper Fig. {page.fig_no['3d']})",
    )


def _formation_track_xy(page: _Formation) -> None:
    """Figs. 10/15: x-y tracks with formation snapshots and the followers' covered area."""
    from matplotlib.patches import Polygon  # heavy: matplotlib, for this figure only

    run, colors, snaps = page.run, page.colors, page.snaps
    fig, ax = pyplot().subplots(figsize=(8, 6))
    for v in page.vehicles:
        p = run.position(v)
        ax.plot(p[:, 0], p[:, 1], color=colors[v], lw=0.9, label=v)
        ax.scatter(p[snaps, 0], p[snaps, 1], color=colors[v], marker=page.marker(v), s=26, zorder=3)
    for i in snaps:
        order, is_closed = page.snapshot_shape(i)
        pts = np.array([run.position(v)[i, :2] for v in order])
        if is_closed:
            ax.add_patch(Polygon(pts, closed=True, facecolor="0.6", alpha=0.35, edgecolor="0.4"))
        elif len(pts) >= 2:
            ax.plot(pts[:, 0], pts[:, 1], color="0.45", lw=0.8)
        if run.leader:
            p = run.position(run.leader)[i]
            ax.annotate(
                f"{run.time[i]:.0f} s", (p[0], p[1]), fontsize=7, xytext=(3, 3), textcoords="offset points"
            )
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    page.save(
        fig,
        "track_xy",
        "x-y tracks with formation snapshots (their times beside the leader) and the formation's shape, "
        f"leader included (paper Fig. {page.fig_no['xy']})",
    )


def _formation_error(page: _Formation) -> None:
    """Fig. 11: formation error per follower (when any is known)."""
    run = page.run
    errors = {f: formation_error(run, f) for f in page.followers}
    if not any(e is not None for e in errors.values()):
        return
    fig, ax = pyplot().subplots(figsize=(8, 4))
    for f, e in errors.items():
        if e is not None:
            ax.plot(run.time, e, color=page.colors[f], lw=0.9, label=f)
    mark_events(ax, page.full, labels=True)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("|e_f| [m]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    page.save(fig, "formation_error", "formation error per follower (paper Fig. 11)" + event_note(page.full))


def _formation_position_error(page: _Formation) -> None:
    """Figs. 12/16: position tracking errors, the first link-down interval enlarged (when any)."""
    run, colors = page.run, page.colors
    window = zoom_window(page.full, "cut")
    fig, axes = pyplot().subplots(2 if window else 1, 1, figsize=(8, 6 if window else 3.6), squeeze=False)
    axes = axes[:, 0]
    for v in page.vehicles:
        err = position_error(run, v)
        if err is None:
            continue
        norm = np.linalg.norm(err, axis=1)
        axes[0].plot(run.time, norm, color=colors[v], lw=0.9, label=v)
        if window:
            zoom = (run.time >= window[0]) & (run.time <= window[1])
            axes[1].plot(run.time[zoom], norm[zoom], color=colors[v], lw=0.9)
    axes[0].set_ylabel("|eta_i - eta_ri| [m]")
    if window:
        axes[1].set_title(window[2], fontsize=9)
        axes[1].set_ylabel("[m]")
    for ax in axes:
        mark_events(ax, page.full)
        ax.set_xlabel("t [s]")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, ncol=len(page.vehicles))
    page.save(
        fig,
        "position_error",
        f"position tracking errors (paper Fig. {page.fig_no['pos']})" + event_note(page.full),
    )


def _formation_velocity_error(page: _Formation) -> None:
    """Fig. 13: velocity errors, the last link restore or formation change enlarged (full
    resolution; no zoom without such an event)."""
    run, full, colors = page.run, page.full, page.colors
    window = zoom_window(full, "restore")
    if window:
        fig, axes = pyplot().subplots(3, 2, figsize=(11, 7), gridspec_kw={"width_ratios": [2.2, 1]})
        zoom = (full.time >= window[0]) & (full.time <= window[1])
    else:
        fig, axes = pyplot().subplots(3, 1, figsize=(8, 7), squeeze=False)
    for v in page.vehicles:
        for row, (state, desired) in enumerate(VELOCITY_CHANNELS):
            err = _velocity_error(run, v, state, desired)
            if err is not None:
                axes[row, 0].plot(run.time, err, color=colors[v], lw=0.8, label=v)
                if window:
                    zoomed = full.series(v, state)[zoom] - full.series(v, desired)[zoom]
                    axes[row, 1].plot(full.time[zoom], zoomed, color=colors[v], lw=0.8)
    for row, label in enumerate(VELOCITY_LABELS):
        axes[row, 0].set_ylabel(label)
        for ax in axes[row]:
            mark_events(ax, full)
            ax.grid(alpha=0.3)
    if window:
        axes[0, 1].set_title(window[2], fontsize=9)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    axes[0, 0].legend(fontsize=8, ncol=len(page.vehicles))
    page.save(fig, "velocity_error", "velocity errors (paper Fig. 13)" + event_note(full))


def _formation_threshold(page: _Formation) -> None:
    """Fig. 17: the state error against the dynamic threshold from t = 1 s to the end (full
    resolution)."""
    run = page.full
    with_threshold = [f for f in page.followers if run.has(f, "trigger_error", "trigger_threshold")]
    if not with_threshold:
        return
    fig, axes = pyplot().subplots(
        len(with_threshold), 1, figsize=(8, 2.4 * len(with_threshold)), sharex=True, squeeze=False
    )
    zoom = run.time >= 1.0
    end = float(run.time[-1]) if len(run.time) else 1.0
    for ax, f in zip(axes[:, 0], with_threshold, strict=True):
        ax.plot(
            run.time[zoom],
            run.series(f, "trigger_error")[zoom],
            color=page.colors[f],
            lw=0.8,
            label=f"{f} |e_i|",
        )
        ax.plot(run.time[zoom], run.series(f, "trigger_threshold")[zoom], "k--", lw=0.9, label="chi_i")
        mark_events(ax, run)
        ax.set_ylabel("[m]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper right")
    axes[-1, 0].set_xlabel("t [s]")
    page.save(
        fig,
        "threshold",
        f"state error |e_i| against the threshold chi_i, 1-{end:g} s (paper Fig. 17)" + event_note(run),
    )


def _formation_trigger_instants(page: _Formation, instants: dict[str, np.ndarray]) -> None:
    """Fig. 18: the trigger instants per vehicle, the leader included."""
    run, followers = page.full, list(instants)
    fig, ax = pyplot().subplots(figsize=(8, 3.2))
    for i, f in enumerate(followers):
        ax.eventplot([instants[f]], lineoffsets=i + 1, linelengths=0.7, colors=page.colors[f], linewidths=0.5)
    ax.set_yticks(range(1, len(followers) + 1), followers)
    ax.set_xlabel("t [s]")
    ax.set_xlim(run.time[0] if len(run.time) else 0, run.time[-1] if len(run.time) else 1)
    mark_events(ax, run)
    page.save(fig, "trigger_instants", "trigger instants (paper Fig. 18)")


def _formation_inter_event(page: _Formation, instants: dict[str, np.ndarray]) -> None:
    """Fig. 19: the inter-event intervals per follower."""
    fig, ax = pyplot().subplots(figsize=(8, 3.6))
    for f in instants:
        t = instants[f]
        if len(t) > 1:
            ax.plot(t[1:], np.diff(t), ".", color=page.colors[f], ms=2.5, label=f)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("inter-event interval [s]")
    ax.set_yscale("log")
    mark_events(ax, page.full)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    page.save(fig, "inter_event", "inter-event intervals (paper Fig. 19)")
