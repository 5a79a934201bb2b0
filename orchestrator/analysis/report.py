"""`auv-cosim report RUN_DIR... [--out DIR]`: the paper's figures and tables from run directories.

Reads what the recorder writes (``timeseries.csv``, ``messages.csv``, ``scenario.toml``,
``summary.json``), tells a run's kind from its content (one vehicle: case 1, grouped by method;
several vehicles: a formation run, periodic or event-triggered), and writes PNG figures plus one
``index.html`` that links them, with Table 1 (event-triggered against periodic broadcasts per
follower) and the case-1 method table (position RMSE and MAE per method).

Figures are the equivalents of the paper's Figs. 4-19 (He et al. 2025, Section 5). matplotlib is
imported inside functions (Agg backend) so ``auv-cosim --help`` stays fast.
"""

from __future__ import annotations

import argparse
import csv
import html
import json
import logging
import math
import re
import sys
import tomllib
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

REQUIRED_FILES: tuple[str, ...] = ("summary.json", "scenario.toml", "timeseries.csv", "messages.csv")

# Nominal model masses (paper Appendix A) used to express the true disturbance tau_d in the
# observer's units (tau_d / m_i) when the method configuration does not name its own.
NOMINAL_MASS: dict[str, float] = {"m1": 34.61, "m4": 8.42, "m5": 8.42}
# observer channel -> (its estimate's diagnostic, the applied disturbance, the mass dividing it)
DISTURBANCE_CHANNELS: tuple[tuple[str, str, str, str], ...] = (
    ("u", "dhat_u", "tau_d1", "m1"),
    ("q", "dhat_q", "tau_d4", "m4"),
    ("r", "dhat_r", "tau_d5", "m5"),
)
# The paper's case-2 event times [s] (formation switch 100 s, link cut 120-150 s): the steady
# formation error is judged outside 10 s windows after them and after t = 0.
TRANSIENT_STARTS_S: tuple[float, ...] = (0.0, 100.0, 120.0, 150.0)
TRANSIENT_WINDOW_S = 10.0
# Case 1 starts 3.6 m off its reference: the method table also gives the errors after this [s].
CASE1_TRANSIENT_S = 10.0

# The paper's reported numbers, for the page's side-by-side tables.
PAPER_TABLE1: dict[str, tuple[int, int, float]] = {
    "Follower 1": (6955, 20000, 0.652),
    "Follower 2": (2495, 20000, 0.875),
    "Follower 3": (6837, 20000, 0.658),
}
PAPER_CASE1_ORDER: tuple[str, ...] = ("fosmo-fotsmc", "fosmo-tsmc", "eso-fotsmc", "smo-smc")


class RunDirError(ValueError):
    """A directory given to the report is not a readable run directory."""


# ----------------------------------------------------------------------------------------------
# Loading a run directory
# ----------------------------------------------------------------------------------------------


@dataclass
class Run:
    """One run directory, loaded: summary, resolved scenario and the time series by column."""

    path: Path
    summary: dict
    scenario: dict
    columns: dict[str, np.ndarray]
    label: str = ""
    _messages: list[dict] | None = field(default=None, repr=False)

    # -- identity ------------------------------------------------------------------------------
    @property
    def vehicles(self) -> list[str]:
        """Vehicle names in the recorder's order (summary.json), leader first when marked."""
        names = list(self.summary.get("vehicles", {}))
        if not names:
            names = sorted({c.split(".", 1)[0] for c in self.columns if "." in c})
        leaders = [v for v in names if self.role(v) == "leader"]
        return leaders + [v for v in names if v not in leaders]

    def role(self, vehicle: str) -> str:
        role = self.summary.get("vehicles", {}).get(vehicle, {}).get("role")
        if role is None:
            role = str(_vehicle_table(self.scenario, vehicle).get("role", ""))
        return str(role)

    @property
    def leader(self) -> str | None:
        return next((v for v in self.vehicles if self.role(v) == "leader"), None)

    @property
    def followers(self) -> list[str]:
        return [v for v in self.vehicles if self.role(v) == "follower"]

    @property
    def kind(self) -> str:
        """ "case1" for a single-vehicle run, "formation" for a run with several vehicles."""
        return "case1" if len(self.vehicles) == 1 else "formation"

    def agent_config(self, vehicle: str) -> dict:
        """The vehicle's agent table of the resolved scenario (``[[vehicles]] agent``)."""
        agent = _vehicle_table(self.scenario, vehicle).get("agent", {})
        return agent if isinstance(agent, dict) else {}

    def method(self, vehicle: str) -> str:
        """The vehicle's control method (``agent.tracking.method``; the agents' default when unset)."""
        from agents.agent import DEFAULT_TRACKING

        tracking = self.agent_config(vehicle).get("tracking", DEFAULT_TRACKING)
        return str(tracking.get("method", DEFAULT_TRACKING["method"]))

    def trigger_config(self, vehicle: str) -> dict:
        """The vehicle's trigger table (``agent.trigger``; the agents' default when unset)."""
        from agents.agent import DEFAULT_TRIGGER

        return dict(self.agent_config(vehicle).get("trigger", DEFAULT_TRIGGER))

    def trigger(self, vehicle: str) -> str:
        """The vehicle's trigger type ("periodic", "static", "dynamic")."""
        return str(self.trigger_config(vehicle).get("type"))

    @property
    def communication(self) -> str:
        """ "periodic" when every follower broadcasts periodically, else "event"."""
        followers = self.followers
        if followers and all(self.trigger(f) == "periodic" for f in followers):
            return "periodic"
        return "event" if followers else "none"

    @property
    def scenario_stop_time(self) -> float | None:
        """The scenario's stop time [s] (not where a partial run stopped)."""
        sim = self.scenario.get("simulation", {})
        value = sim.get("stop_time", self.scenario.get("stop_time"))
        return float(value) if isinstance(value, int | float) else None

    @property
    def completed(self) -> bool:
        return bool(self.summary.get("completed", False))

    def thinned(self, max_points: int = 4000) -> Run:
        """A view with every n-th row (for drawing long lines; numbers use the full run)."""
        n = len(self.columns["time"])
        stride = max(1, math.ceil(n / max_points))
        if stride == 1:
            return self
        columns = {k: v[::stride] for k, v in self.columns.items()}
        return Run(
            path=self.path,
            summary=self.summary,
            scenario=self.scenario,
            columns=columns,
            label=self.label,
            _messages=self._messages,
        )

    # -- data ----------------------------------------------------------------------------------
    @property
    def time(self) -> np.ndarray:
        return self.columns["time"]

    def series(self, vehicle: str, name: str) -> np.ndarray | None:
        return self.columns.get(f"{vehicle}.{name}")

    def has(self, vehicle: str, *names: str) -> bool:
        return all(f"{vehicle}.{n}" in self.columns for n in names)

    def position(self, vehicle: str) -> np.ndarray:
        return np.column_stack([self.columns[f"{vehicle}.{a}"] for a in ("x", "y", "z")])

    def reference(self, vehicle: str) -> np.ndarray | None:
        if not self.has(vehicle, "ref_x", "ref_y", "ref_z"):
            return None
        return np.column_stack([self.columns[f"{vehicle}.ref_{a}"] for a in ("x", "y", "z")])

    def messages(self) -> list[dict]:
        if self._messages is None:
            with open(self.path / "messages.csv", newline="") as f:
                self._messages = list(csv.DictReader(f))
        return self._messages

    def trigger_times(self, vehicle: str) -> np.ndarray:
        """Broadcast instants [s] of a vehicle: its ``triggered`` diagnostic, else messages.csv."""
        flag = self.series(vehicle, "triggered")
        if flag is not None:
            return self.time[np.nan_to_num(flag) > 0.5]
        steps = sorted(
            {
                (int(m["step"]), float(m["time"]))
                for m in self.messages()
                if m.get("source") == vehicle and m.get("outcome") == "sent"
            }
        )
        return np.array([t for _, t in steps], dtype=float)


def _vehicle_table(scenario: dict, vehicle: str) -> dict:
    """The vehicle's ``[[vehicles]]`` table in the resolved scenario (empty when absent)."""
    vehicles = scenario.get("vehicles", {})
    table: dict = {}
    if isinstance(vehicles, dict):
        table = vehicles.get(vehicle, {})
    elif isinstance(vehicles, list):
        table = next((v for v in vehicles if isinstance(v, dict) and v.get("name") == vehicle), {})
    return table if isinstance(table, dict) else {}


def load_run(path: str | Path) -> Run:
    """Load a run directory; raise RunDirError naming the directory and the missing/bad file."""
    path = Path(path)
    if not path.is_dir():
        raise RunDirError(f"{path}: not a directory (a run directory holds {', '.join(REQUIRED_FILES)})")
    missing = [name for name in REQUIRED_FILES if not (path / name).is_file()]
    if missing:
        raise RunDirError(
            f"{path}: not a run directory: missing {', '.join(missing)} "
            f"(a run directory holds {', '.join(REQUIRED_FILES)})"
        )
    try:
        summary = json.loads((path / "summary.json").read_text())
    except json.JSONDecodeError as exc:
        raise RunDirError(f"{path / 'summary.json'}: not valid JSON: {exc}") from exc
    try:
        scenario = tomllib.loads((path / "scenario.toml").read_text())
    except tomllib.TOMLDecodeError as exc:
        raise RunDirError(f"{path / 'scenario.toml'}: not valid TOML: {exc}") from exc
    columns = _read_timeseries(path / "timeseries.csv")
    return Run(path=path, summary=summary, scenario=scenario, columns=columns, label=path.name)


def _read_timeseries(path: Path) -> dict[str, np.ndarray]:
    with open(path, newline="") as f:
        header = next(csv.reader(f), None)
        if header is None:
            raise RunDirError(f"{path}: is empty (expected a header line starting with 'time')")
        if not header or header[0] != "time":
            raise RunDirError(f"{path}: the first column must be 'time' (header: {header!r})")
        try:
            with warnings.catch_warnings():  # a run stopped at step 0 has a header and no rows
                warnings.filterwarnings("ignore", message="loadtxt: input contained no data")
                data = np.loadtxt(f, delimiter=",", ndmin=2)
        except ValueError:  # e.g. a truncated last line of a crashed run: read row by row
            data = None
    width = len(header)
    if data is not None and data.shape[1] in (0, width):
        data = data.reshape(len(data), width)
        return {name: data[:, i] for i, name in enumerate(header)}
    with open(path, newline="") as f:
        rows = [r for r in csv.reader(f) if r][1:]
    if rows and len(rows[-1]) != width:  # a partial run may end with a truncated line
        rows = rows[:-1]
    try:
        data = np.array(rows, dtype=float).reshape(len(rows), width)
    except ValueError as exc:
        raise RunDirError(f"{path}: rows must hold {width} numbers each: {exc}") from exc
    return {name: data[:, i] for i, name in enumerate(header)}


def _unique_labels(runs: Sequence[Run]) -> None:
    seen: dict[str, int] = {}
    for run in runs:
        base = re.sub(r"[^A-Za-z0-9_.-]+", "_", run.path.resolve().name) or "run"
        n = seen.get(base, 0)
        seen[base] = n + 1
        run.label = base if n == 0 else f"{base}-{n + 1}"


# ----------------------------------------------------------------------------------------------
# Numbers: errors, formation error, Table 1, method table
# ----------------------------------------------------------------------------------------------


def position_error(run: Run, vehicle: str) -> np.ndarray | None:
    """eta_i - eta_ri [m] per axis (N x 3), or None when the reference is not recorded."""
    ref = run.reference(vehicle)
    return None if ref is None else run.position(vehicle) - ref


def formation_error(run: Run, follower: str) -> np.ndarray | None:
    """Formation error norm |e_f,i| [m] of a follower over time (N,).

    Prefers the recorder's own ``<follower>.formation_error`` column; otherwise
    || p_i - (p_0 + R(psi_0) d_i0) || (``orchestrator.runtime.metrics.formation_errors``) with p_0 the
    leader's recorded reference eta_0, psi_0 its heading and d_i0 the scheduled offsets.
    """
    column = run.series(follower, "formation_error")
    if column is not None:
        return column
    leader = run.leader
    offsets = formation_offsets(run, follower)
    if leader is None or offsets is None:
        return None
    from orchestrator.runtime import metrics

    p0, psi0, _ = metrics.leader_path(run.columns.get, leader)  # the master's summary's rule
    return metrics.formation_errors(run.position(follower), p0, psi0, offsets)


def formation_offsets(run: Run, follower: str) -> np.ndarray | None:
    """d_i0 [m] of a follower per sample (N x 3): the scenario's offsets and its formation events."""
    initial = run.scenario.get("formation", {}).get("offsets", {}).get(follower)
    if initial is None:
        return None
    from orchestrator.runtime import metrics

    events = sorted(
        (
            e
            for e in run.scenario.get("events", [])
            if e.get("kind") == "formation" and follower in e.get("offsets", {})
        ),
        key=lambda e: float(e["time"]),
    )
    changes = [(0, initial)] + [
        (metrics.first_row_at(run.time, float(e["time"])), e["offsets"][follower]) for e in events
    ]
    return metrics.offset_series(len(run.time), changes)


def true_disturbance(run: Run, vehicle: str, channel: str) -> np.ndarray | None:
    """The applied disturbance tau_dj [N or N m] of a vehicle: the recorded column, else the
    scenario's expression evaluated at the recorded times (orchestrator.runtime.expressions)."""
    column = run.series(vehicle, channel)
    if column is not None:
        return column
    tables = run.scenario.get("disturbances", {})
    spec = tables.get(vehicle, {}).get(channel, tables.get("all", {}).get(channel))
    if spec is None:
        return None
    from orchestrator.runtime.expressions import evaluate_disturbance

    return evaluate_disturbance(spec, run.time)


def steady_mask(
    time: np.ndarray, starts: Sequence[float] = TRANSIENT_STARTS_S, window_s: float = TRANSIENT_WINDOW_S
) -> np.ndarray:
    """True where t lies outside every window [start, start + window_s)."""
    mask = np.ones_like(time, dtype=bool)
    for t0 in starts:
        mask &= ~((time >= t0) & (time < t0 + window_s))
    return mask


def case1_table(runs: Sequence[Run]) -> list[dict]:
    """Case-1 method table: one row per single-vehicle run, ordered by position RMSE (best first)."""
    rows = []
    for run in runs:
        if run.kind != "case1":
            continue
        v = run.vehicles[0]
        s = run.summary.get("vehicles", {}).get(v, {})
        row = {
            "run": run.label,
            "method": run.method(v),
            "completed": run.completed,
            "position_rmse_m": s.get("position_rmse_m"),
            "position_mae_m": s.get("position_mae_m"),
        }
        err = position_error(run, v)
        if err is not None and len(err):
            from orchestrator.runtime import metrics

            for i, axis in enumerate("xyz"):
                row[f"rmse_{axis}_m"] = metrics.rmse(err[:, i])
                row[f"mae_{axis}_m"] = metrics.mae(err[:, i])
            distance = np.linalg.norm(err, axis=1)
            after = run.time >= CASE1_TRANSIENT_S
            row["rmse_after_transient_m"] = metrics.rmse(distance[after])
            row["mae_after_transient_m"] = metrics.mae(distance[after])
        rows.append(row)
    rows.sort(key=lambda r: _num(r["position_rmse_m"]))
    return rows


def _num(value) -> float:
    return float(value) if isinstance(value, int | float) and value is not None else math.inf


def formation_pairs(runs: Sequence[Run]) -> list[tuple[Run | None, Run]]:
    """(periodic run or None, event run) pairs of the same case: same vehicles and stop time."""
    formation = [r for r in runs if r.kind == "formation"]
    periodic = [r for r in formation if r.communication == "periodic"]
    pairs = []
    for event in (r for r in formation if r.communication == "event"):
        key = (tuple(event.vehicles), event.scenario_stop_time)
        match = next((p for p in periodic if (tuple(p.vehicles), p.scenario_stop_time) == key), None)
        pairs.append((match, event))
    return pairs


def chi_min(run: Run, vehicle: str) -> float | None:
    """The least threshold [m] of the vehicle's trigger: chi_min (dynamic), chi (static), else None."""
    from agents.triggers import validate_trigger_config

    where = f"{run.path / 'scenario.toml'}: {vehicle}.agent.trigger"
    config = validate_trigger_config(run.trigger_config(vehicle), where=where)
    value = config.get("chi_min", config.get("chi"))
    return float(value) if isinstance(value, int | float) else None


def trigger_bound(run: Run, follower: str, chi_min_m: float | None = None) -> float | None:
    """The most broadcasts a threshold of at least chi_min allows: L_i / chi_min + 1.

    A trigger fires when |eta_ri(t_k) - eta_ri(t)| >= chi_i(t) >= chi_min, so between two triggers
    the broadcast virtual reference eta_ri travels at least chi_min; L_i is the length [m] of its
    recorded path (the follower's ref_x, ref_y, ref_z).
    """
    chi = chi_min_m if chi_min_m is not None else chi_min(run, follower)
    ref = run.reference(follower)
    if chi is None or chi <= 0 or ref is None or len(ref) < 2:
        return None
    steps = np.linalg.norm(np.diff(ref, axis=0), axis=1)
    return float(np.sum(steps[np.isfinite(steps)]) / chi + 1.0)


def table1(periodic: Run | None, event: Run) -> list[dict]:
    """Table 1 rows: per follower, event-triggered and periodic broadcasts and the reduction.

    The periodic count is the periodic run's measured broadcasts when one is given, else the event
    run's periodic baseline N_per = T_total / T_s (summary.json).
    """
    rows = []
    for f in event.followers:
        es = event.summary.get("vehicles", {}).get(f, {})
        n_etc = es.get("broadcasts")
        if periodic is not None:
            n_per = periodic.summary.get("vehicles", {}).get(f, {}).get("broadcasts")
            source = f"run {periodic.label}"
        else:
            n_per = es.get("periodic_baseline")
            source = "baseline T/T_s"
        reduction = (1.0 - n_etc / n_per) if n_etc is not None and n_per else None
        rows.append(
            {
                "follower": f,
                "event_triggered": n_etc,
                "periodic": n_per,
                "periodic_source": source,
                "reduction": reduction,
                "summary_reduction_ratio": es.get("reduction_ratio"),
                "min_inter_event_s": es.get("min_inter_event_s"),
                "mean_inter_event_s": es.get("mean_inter_event_s"),
                "bound_chi_min": trigger_bound(event, f),
            }
        )
    return rows


# ----------------------------------------------------------------------------------------------
# Figures
# ----------------------------------------------------------------------------------------------


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


@dataclass
class Figure:
    file: str
    caption: str


def _save(fig, out: Path, name: str, caption: str, figures: list[Figure]) -> None:
    plt = _pyplot()
    fig.tight_layout()
    fig.savefig(out / name, dpi=110)
    plt.close(fig)
    figures.append(Figure(name, caption))


def _case1_label(run: Run) -> str:
    return run.method(run.vehicles[0])


def figures_case1(runs: Sequence[Run], out: Path) -> list[Figure]:
    """Figs. 4-8 of the paper for the single-vehicle runs (one line per method)."""
    plt = _pyplot()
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

    # Fig. 4: 3D track vs reference
    fig = plt.figure(figsize=(7, 6))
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

    # Fig. 5: position errors
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for run, name in zip(runs, names, strict=True):
        err = position_error(run, run.vehicles[0])
        if err is None:
            continue
        for i, ax in enumerate(axes):
            ax.plot(run.time, err[:, i], lw=0.8, label=name)
    for i, axis in enumerate("xyz"):
        axes[i].set_ylabel(f"{axis} - {axis}_d [m]")
        axes[i].grid(alpha=0.3)
    axes[-1].set_xlabel("t [s]")
    axes[0].legend(fontsize=8, ncol=2)
    _save(fig, out, "case1_position_error.png", "Case 1: position errors per method (paper Fig. 5)", figures)

    # Fig. 6: RMSE/MAE bars
    table = {r["run"]: r for r in case1_table(runs)}
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    width = 0.8 / max(len(runs), 1)
    groups = ["x", "y", "z", "3D"]
    for metric, ax in zip(("rmse", "mae"), axes, strict=True):
        for j, (run, name) in enumerate(zip(runs, names, strict=True)):
            row = table[run.label]
            vals = [row.get(f"{metric}_{a}_m", math.nan) for a in "xyz"]
            vals.append(_num(row.get(f"position_{metric}_m")))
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

    # Fig. 7: velocity errors
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for run, name in zip(runs, names, strict=True):
        v = run.vehicles[0]
        for ax, (state, desired) in zip(axes, (("u", "ud"), ("q", "qd"), ("r", "rd")), strict=True):
            if run.has(v, state, desired):
                ax.plot(run.time, run.series(v, state) - run.series(v, desired), lw=0.8, label=name)
    for ax, label in zip(axes, ("u - u_d [m/s]", "q - q_d [rad/s]", "r - r_d [rad/s]"), strict=True):
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("t [s]")
    axes[0].legend(fontsize=8, ncol=2)
    _save(fig, out, "case1_velocity_error.png", "Case 1: velocity errors per method (paper Fig. 7)", figures)

    # Fig. 8: disturbance estimates vs the true lumped disturbance, per observer
    observers: dict[str, tuple[Run, str]] = {}
    for run, name in zip(runs, names, strict=True):
        observers.setdefault(name.split("-")[0], (run, name))
    if observers:
        fig, axes = plt.subplots(len(observers), 3, figsize=(12, 2.6 * len(observers)), squeeze=False)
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
            "Case 1: disturbance estimates against the true disturbance tau_d/m_i per observer "
            "(paper Fig. 8)",
            figures,
        )
    return figures


def _nominal_masses(run: Run, vehicle: str) -> dict[str, float]:
    """m1, m4, m5 [kg, kg m^2] of the controller's nominal model (its ``nominal_model`` table through
    ``agents.observers.make_nominal_model``), else the paper's Appendix A values."""
    config = run.agent_config(vehicle).get("tracking", {}).get("nominal_model")
    if isinstance(config, dict):
        from agents.observers import make_nominal_model

        return dict(zip(("m1", "m4", "m5"), make_nominal_model(config).masses, strict=True))
    return dict(NOMINAL_MASS)


def _snapshot_indices(time: np.ndarray, n: int = 8) -> list[int]:
    if len(time) == 0:
        return []
    targets = np.linspace(time[0], time[-1], n)
    return sorted({int(np.searchsorted(time, t, side="left").clip(0, len(time) - 1)) for t in targets})


def figures_formation(run: Run, out: Path) -> list[Figure]:
    """Figs. 9-19 of the paper for one formation run (periodic: 9-13; event-triggered: 14-19)."""
    plt = _pyplot()
    from matplotlib.patches import Polygon
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    figures: list[Figure] = []
    full, run = run, run.thinned()
    event = run.communication == "event"
    fig_no = {"3d": 14 if event else 9, "xy": 15 if event else 10, "pos": 16 if event else 12}
    tag = f"{run.label} ({'event-triggered' if event else 'periodic'})"
    prefix = run.label
    vehicles = run.vehicles
    colors = {v: f"C{i}" for i, v in enumerate(vehicles)}
    snaps = _snapshot_indices(run.time)
    followers = run.followers

    # Figs. 9/14 and 10/15: 3D and x-y tracks with snapshots and the followers' covered area
    fig = plt.figure(figsize=(8, 6.5))
    ax = fig.add_subplot(projection="3d")
    for v in vehicles:
        p = run.position(v)
        ax.plot(p[:, 0], p[:, 1], p[:, 2], color=colors[v], lw=0.9, label=v)
        marker = "s" if run.role(v) == "leader" else "o"
        ax.scatter(p[snaps, 0], p[snaps, 1], p[snaps, 2], color=colors[v], marker=marker, s=22)
    if len(followers) >= 3:
        for i in snaps:
            pts = [run.position(f)[i] for f in followers]
            ax.add_collection3d(Poly3DCollection([pts], facecolor="0.6", alpha=0.35, edgecolor="0.4"))
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m] (down)")
    ax.invert_zaxis()
    ax.legend(fontsize=8)
    _save(
        fig,
        out,
        f"{prefix}_track3d.png",
        f"{tag}: 3D tracks, snapshots (squares leader, circles followers) and the followers' area "
        f"(paper Fig. {fig_no['3d']})",
        figures,
    )

    fig, ax = plt.subplots(figsize=(8, 6))
    for v in vehicles:
        p = run.position(v)
        ax.plot(p[:, 0], p[:, 1], color=colors[v], lw=0.9, label=v)
        marker = "s" if run.role(v) == "leader" else "o"
        ax.scatter(p[snaps, 0], p[snaps, 1], color=colors[v], marker=marker, s=26, zorder=3)
    if len(followers) >= 3:
        for i in snaps:
            pts = np.array([run.position(f)[i, :2] for f in followers])
            ax.add_patch(Polygon(pts, closed=True, facecolor="0.6", alpha=0.35, edgecolor="0.4"))
    if len(followers) >= 2:
        for i in snaps:
            pts = np.array([run.position(f)[i, :2] for f in followers])
            ax.plot(pts[:, 0], pts[:, 1], color="0.45", lw=0.8)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    _save(
        fig,
        out,
        f"{prefix}_track_xy.png",
        f"{tag}: x-y tracks with formation snapshots and the followers' area (paper Fig. {fig_no['xy']})",
        figures,
    )

    # Fig. 11: formation error per follower
    errors = {f: formation_error(run, f) for f in followers}
    if any(e is not None for e in errors.values()):
        fig, ax = plt.subplots(figsize=(8, 4))
        for f, e in errors.items():
            if e is not None:
                ax.plot(run.time, e, color=colors[f], lw=0.9, label=f)
        ax.set_xlabel("t [s]")
        ax.set_ylabel("|e_f| [m]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        _save(
            fig,
            out,
            f"{prefix}_formation_error.png",
            f"{tag}: formation error per follower (paper Fig. 11)",
            figures,
        )

    # Figs. 12/16: position tracking errors, with the 120-150 s link-cut interval enlarged
    fig, axes = plt.subplots(2, 1, figsize=(8, 6))
    for v in vehicles:
        err = position_error(run, v)
        if err is None:
            continue
        norm = np.linalg.norm(err, axis=1)
        axes[0].plot(run.time, norm, color=colors[v], lw=0.9, label=v)
        zoom = (run.time >= 115.0) & (run.time <= 155.0)
        if zoom.any():
            axes[1].plot(run.time[zoom], norm[zoom], color=colors[v], lw=0.9)
    axes[0].set_ylabel("|eta_i - eta_ri| [m]")
    axes[1].set_ylabel("enlarged 115-155 s [m]")
    for ax in axes:
        ax.set_xlabel("t [s]")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, ncol=len(vehicles))
    _save(
        fig,
        out,
        f"{prefix}_position_error.png",
        f"{tag}: position tracking errors (paper Fig. {fig_no['pos']})",
        figures,
    )

    # Fig. 13: velocity errors, with the link restore at 150 s enlarged (full resolution)
    fig, axes = plt.subplots(3, 2, figsize=(11, 7), gridspec_kw={"width_ratios": [2.2, 1]})
    zoom = (full.time >= 145.0) & (full.time <= 155.0)
    for v in vehicles:
        for row, (state, desired) in enumerate((("u", "ud"), ("q", "qd"), ("r", "rd"))):
            if run.has(v, state, desired):
                axes[row, 0].plot(
                    run.time, run.series(v, state) - run.series(v, desired), color=colors[v], lw=0.8, label=v
                )
                if zoom.any():
                    err = full.series(v, state)[zoom] - full.series(v, desired)[zoom]
                    axes[row, 1].plot(full.time[zoom], err, color=colors[v], lw=0.8)
    for row, label in enumerate(("u - u_d [m/s]", "q - q_d [rad/s]", "r - r_d [rad/s]")):
        axes[row, 0].set_ylabel(label)
        for ax in axes[row]:
            ax.grid(alpha=0.3)
    axes[0, 1].set_title("enlarged 145-155 s (link restore at 150 s)", fontsize=9)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    axes[0, 0].legend(fontsize=8, ncol=len(vehicles))
    _save(fig, out, f"{prefix}_velocity_error.png", f"{tag}: velocity errors (paper Fig. 13)", figures)

    if not event:
        return figures

    # Fig. 17: state error against the dynamic threshold, 1-70 s
    run = full
    with_threshold = [f for f in followers if run.has(f, "trigger_error", "trigger_threshold")]
    if with_threshold:
        fig, axes = plt.subplots(
            len(with_threshold), 1, figsize=(8, 2.4 * len(with_threshold)), sharex=True, squeeze=False
        )
        zoom = (run.time >= 1.0) & (run.time <= 70.0)
        for ax, f in zip(axes[:, 0], with_threshold, strict=True):
            ax.plot(
                run.time[zoom],
                run.series(f, "trigger_error")[zoom],
                color=colors[f],
                lw=0.8,
                label=f"{f} |e_i|",
            )
            ax.plot(run.time[zoom], run.series(f, "trigger_threshold")[zoom], "k--", lw=0.9, label="chi_i")
            ax.set_ylabel("[m]")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8, loc="upper right")
        axes[-1, 0].set_xlabel("t [s]")
        _save(
            fig,
            out,
            f"{prefix}_threshold.png",
            f"{tag}: state error |e_i| against the dynamic threshold chi_i, 1-70 s (paper Fig. 17)",
            figures,
        )

    # Fig. 18: trigger instants; Fig. 19: inter-event intervals
    instants = {f: run.trigger_times(f) for f in followers}
    fig, ax = plt.subplots(figsize=(8, 3.2))
    for i, f in enumerate(followers):
        ax.eventplot([instants[f]], lineoffsets=i + 1, linelengths=0.7, colors=colors[f], linewidths=0.5)
    ax.set_yticks(range(1, len(followers) + 1), followers)
    ax.set_xlabel("t [s]")
    ax.set_xlim(run.time[0] if len(run.time) else 0, run.time[-1] if len(run.time) else 1)
    _save(
        fig,
        out,
        f"{prefix}_trigger_instants.png",
        f"{tag}: trigger instants per follower (paper Fig. 18)",
        figures,
    )

    fig, ax = plt.subplots(figsize=(8, 3.6))
    for f in followers:
        t = instants[f]
        if len(t) > 1:
            ax.plot(t[1:], np.diff(t), ".", color=colors[f], ms=2.5, label=f)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("inter-event interval [s]")
    ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    _save(fig, out, f"{prefix}_inter_event.png", f"{tag}: inter-event intervals (paper Fig. 19)", figures)
    return figures


# ----------------------------------------------------------------------------------------------
# HTML page
# ----------------------------------------------------------------------------------------------


def _fmt(value, digits: int = 4) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return f"{value:,}"
    if isinstance(value, float):
        return "-" if not math.isfinite(value) else f"{value:.{digits}g}"
    return html.escape(str(value))


def _table(headers: Sequence[str], rows: Sequence[Sequence]) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in headers)
    body = "".join("<tr>" + "".join(f"<td>{_fmt(c)}</td>" for c in row) + "</tr>" for row in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def _pct(x) -> str | None:
    return None if x is None else f"{100.0 * x:.1f} %"


def _run_status(run: Run) -> str:
    s = run.summary
    if run.completed:
        return "completed"
    return (
        f"PARTIAL: stopped at t = {_fmt(s.get('stop_time'))} s (step {_fmt(s.get('step'))} of "
        f"{_fmt(s.get('steps'))}): {_fmt(s.get('stopped_reason'))}"
    )


def render_html(runs: Sequence[Run], figures: Sequence[Figure], sections: dict[str, str]) -> str:
    css = (
        "body{font-family:sans-serif;max-width:1100px;margin:auto;padding:1em}"
        "table{border-collapse:collapse;margin:0.6em 0}td,th{border:1px solid #999;padding:3px 8px;"
        "text-align:right}th{background:#eee}.partial{color:#b00;font-weight:bold}"
        "figure{margin:1em 0}img{max-width:100%}figcaption{font-size:90%;color:#333}"
    )
    parts = [
        f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>auv-cosim report</title>"
        f"<style>{css}</style></head><body><h1>auv-cosim report</h1>"
    ]
    rows = []
    for run in runs:
        kind = (
            "case 1 (" + run.method(run.vehicles[0]) + ")"
            if run.kind == "case1"
            else f"formation, {run.communication}"
        )
        rows.append(
            [
                run.label,
                kind,
                len(run.vehicles),
                run.summary.get("stop_time"),
                run.summary.get("wall_time_s"),
                _run_status(run),
            ]
        )
    headers = ["run", "kind", "vehicles", "t end [s]", "wall [s]", "status"]
    parts.append("<h2>Runs</h2>" + _table(headers, rows))
    for run in runs:
        if not run.completed:
            parts.append(
                f"<p class='partial'>Run {html.escape(run.label)} is partial: "
                f"{html.escape(_run_status(run))}. Its figures and numbers cover only the recorded "
                f"part.</p>"
            )
    for title, body in sections.items():
        parts.append(f"<h2>{html.escape(title)}</h2>{body}")
    parts.append("<h2>Figures</h2>")
    for fig in figures:
        parts.append(
            f"<figure><img src='{html.escape(fig.file)}' alt='{html.escape(fig.caption)}'>"
            f"<figcaption>{html.escape(fig.caption)}</figcaption></figure>"
        )
    parts.append("</body></html>")
    return "\n".join(parts)


def _case1_section(rows: list[dict]) -> str:
    after = f"t >= {CASE1_TRANSIENT_S:g} s"
    table = _table(
        [
            "rank",
            "method",
            "run",
            "position RMSE [m]",
            "position MAE [m]",
            "RMSE x/y/z [m]",
            f"RMSE {after} [m]",
            f"MAE {after} [m]",
            "completed",
        ],
        [
            [
                i + 1,
                r["method"],
                r["run"],
                r["position_rmse_m"],
                r["position_mae_m"],
                " / ".join(_fmt(r.get(f"rmse_{a}_m"), 3) for a in "xyz"),
                r.get("rmse_after_transient_m"),
                r.get("mae_after_transient_m"),
                r["completed"],
            ]
            for i, r in enumerate(rows)
        ],
    )
    by_mae = sorted(rows, key=lambda r: _num(r["position_mae_m"]))

    def order(rs: Sequence[dict]) -> str:
        return " &lt; ".join(html.escape(r["method"]) for r in rs)

    return (
        f"{table}<p>Ranking by position RMSE (best first): {order(rows)}. By MAE: {order(by_mae)}. "
        f"The paper ranks {' &lt; '.join(PAPER_CASE1_ORDER)} (fosmo-fotsmc best, smo-smc worst).</p>"
    )


def _table1_section(pairs: list[tuple[Run | None, Run]]) -> str:
    parts = []
    for periodic, event in pairs:
        rows = table1(periodic, event)
        against = (
            f"periodic run {periodic.label}" if periodic else "the periodic baseline T/T_s (no periodic run)"
        )
        parts.append(f"<h3>{html.escape(event.label)} against {html.escape(against)}</h3>")
        paper = list(PAPER_TABLE1.values())
        parts.append(
            _table(
                [
                    "follower",
                    "event-triggered",
                    "periodic",
                    "reduction",
                    "min inter-event [s]",
                    "mean inter-event [s]",
                    "most allowed by chi_min (L_i/chi_min + 1)",
                    "paper: event / periodic / reduction",
                ],
                [
                    [
                        r["follower"],
                        r["event_triggered"],
                        r["periodic"],
                        _pct(r["reduction"]),
                        r["min_inter_event_s"],
                        r["mean_inter_event_s"],
                        None if r["bound_chi_min"] is None else int(r["bound_chi_min"]),
                        (
                            f"{paper[i][0]:,} / {paper[i][1]:,} / {100 * paper[i][2]:.1f} %"
                            if i < len(paper)
                            else None
                        ),
                    ]
                    for i, r in enumerate(rows)
                ],
            )
        )
    return "".join(parts)


def _formation_section(runs: Sequence[Run]) -> str:
    rows = []
    for run in runs:
        for f in run.followers:
            s = run.summary.get("vehicles", {}).get(f, {})
            e = formation_error(run, f)
            steady = None
            if e is not None and len(e):
                m = steady_mask(run.time) & np.isfinite(e)
                steady = float(np.max(e[m])) if m.any() else None
            rows.append(
                [
                    run.label,
                    run.communication,
                    f,
                    s.get("position_rmse_m"),
                    s.get("formation_error_rmse_m"),
                    s.get("formation_error_final_m"),
                    steady,
                    s.get("broadcasts"),
                    s.get("bytes_sent"),
                ]
            )
        net = run.summary.get("network", {})
        rows.append(
            [
                run.label,
                "network",
                "all",
                None,
                None,
                None,
                None,
                net.get("sent"),
                f"delivered {net.get('delivered')}, dropped (link down) {net.get('dropped_link_down')}, "
                f"lost {net.get('lost')}",
            ]
        )
    headers = [
        "run",
        "communication",
        "follower",
        "position RMSE [m]",
        "formation RMSE [m]",
        "formation final [m]",
        "max steady formation error [m]",
        "broadcasts",
        "bytes sent",
    ]
    return (
        _table(headers, rows) + f"<p>Steady: outside {TRANSIENT_WINDOW_S:g} s windows after t = "
        f"{', '.join(f'{t:g}' for t in TRANSIENT_STARTS_S)} s.</p>"
    )


def write_report(run_dirs: Sequence[str | Path], out_dir: str | Path, *, jobs: int = 1) -> Path:
    """Load the run directories, write the figures and ``index.html`` into out_dir; return its path."""
    if not run_dirs:
        raise RunDirError("no run directory given")
    return write_report_runs([load_run(p) for p in run_dirs], out_dir, jobs=jobs)


def _figures_task(kind: str, runs: Sequence[Run], out: Path) -> list[Figure]:
    return figures_case1(runs, out) if kind == "case1" else figures_formation(runs[0], out)


def write_report_runs(runs: Sequence[Run], out_dir: str | Path, *, jobs: int = 1) -> Path:
    """As write_report, for runs already loaded (labels are made unique in place).

    jobs > 1 draws the figure groups (case 1; each formation run) in that many worker processes.
    """
    _unique_labels(runs)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figures: list[Figure] = []
    sections: dict[str, str] = {}
    case1 = [r for r in runs if r.kind == "case1"]
    formation = [r for r in runs if r.kind == "formation"]
    tasks = ([("case1", case1)] if case1 else []) + [("formation", [run]) for run in formation]
    from orchestrator.analysis.pool import map_in_order

    drawn = map_in_order(_figures_task, [(kind, group, out) for kind, group in tasks], jobs)
    for group_figures in drawn:
        figures += group_figures
    if case1:
        sections["Case 1: methods (position RMSE and MAE)"] = _case1_section(case1_table(case1))
    pairs = formation_pairs(formation)
    if pairs:
        sections["Table 1: event-triggered against periodic broadcasts"] = _table1_section(pairs)
    if formation:
        sections["Formation runs"] = _formation_section(formation)
    index = out / "index.html"
    index.write_text(render_html(runs, figures, sections))
    log.info("report: %d runs, %d figures -> %s", len(runs), len(figures), index)
    return index


# ----------------------------------------------------------------------------------------------
# CLI
# ----------------------------------------------------------------------------------------------


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_dirs", nargs="+", metavar="RUN_DIR", help="run directories written by `run`")
    parser.add_argument(
        "--out",
        default="report",
        metavar="DIR",
        help="output directory for the figures and index.html (default: ./report)",
    )


def main(args: argparse.Namespace) -> int:
    try:
        index = write_report(args.run_dirs, args.out)
    except RunDirError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"report: {index}")
    return 0
