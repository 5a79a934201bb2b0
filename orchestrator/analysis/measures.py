"""Numbers over loaded runs (orchestrator.analysis.rundir): position and formation errors, the
applied disturbance, the steady part of a run, the case-1 method table, Table 1 (event-triggered
against periodic broadcasts per follower) and the broadcast bound L_i / chi_min + 1.

Tables and constants follow the paper (He et al. 2025, Section 5): case 1 is one AUV per control
method, case 2 the formation, periodic and event-triggered.
"""

from __future__ import annotations

import functools
import math
import tomllib
from collections.abc import Sequence

import numpy as np

from agents.triggers import validate_trigger_config
from orchestrator.analysis.rundir import Run
from orchestrator.common import SCENARIOS_DIR
from orchestrator.runtime import metrics
from orchestrator.runtime.disturbances import ALL_VEHICLES
from orchestrator.runtime.expressions import evaluate_disturbance
from orchestrator.runtime.recorder import SCENARIO
from orchestrator.runtime.scenario import load_scenario

TRANSIENT_WINDOW_S = metrics.STEADY_WINDOW_S  # [s] the default transient window
# Case 1 starts 3.6 m off its reference: the method table also gives the errors after this [s].
CASE1_TRANSIENT_S = 10.0

# The paper's reported numbers, for the report's side-by-side tables and its method order.
PAPER_TABLE1: dict[str, tuple[int, int, float]] = {
    "Follower 1": (6955, 20000, 0.652),
    "Follower 2": (2495, 20000, 0.875),
    "Follower 3": (6837, 20000, 0.658),
}
PAPER_CASE1_ORDER: tuple[str, ...] = ("fosmo-fotsmc", "fosmo-tsmc", "eso-fotsmc", "smo-smc")
PAPER_CASE2_FILES: tuple[str, ...] = ("case2_event.toml", "case2_periodic.toml")
"""The paper's case-2 scenario files (scenarios/paper/): only their runs are shown beside the paper's
numbers and figure numbers."""


PAPER_CASE1_FILES: tuple[str, ...] = tuple(f"case1_{m}.toml" for m in PAPER_CASE1_ORDER)
"""The paper's case-1 scenario files (scenarios/paper/): only their runs get the paper's figure
numbers and its ranking beside them."""


def is_paper_case2(run: Run) -> bool:
    """Whether the run is of one of the paper's case-2 scenarios: its scenario.toml is the shipped
    scenarios/paper/<case2 file> of the same name as resolved (the seed aside), so that the
    paper's numbers are set beside it. A copy edited in anything else is a scenario of its own."""
    return _is_shipped(run, PAPER_CASE2_FILES)


def is_paper_case1(run: Run) -> bool:
    """As :func:`is_paper_case2`, for the paper's case-1 scenarios (one vehicle, one method each)."""
    return _is_shipped(run, PAPER_CASE1_FILES)


def _is_shipped(run: Run, files: tuple[str, ...]) -> bool:
    name = str(run.summary.get("scenario", "")).replace("\\", "/").rsplit("/", 1)[-1]
    if name not in files:
        return False
    return _without_seed(run.scenario) == _without_seed(_shipped_resolved(name))


@functools.cache
def _shipped_resolved(name: str) -> dict:
    return tomllib.loads(load_scenario(SCENARIOS_DIR / "paper" / name).resolved_toml())


def _without_seed(doc: dict) -> dict:
    out = {k: v for k, v in doc.items() if k != "simulation"}
    out["simulation"] = {k: v for k, v in doc.get("simulation", {}).items() if k != "seed"}
    return out


def number_or_inf(value) -> float:
    """value as a float when it is a number, else +inf (a missing value sorts last)."""
    return float(value) if isinstance(value, int | float) and value is not None else math.inf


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
    p0, psi0, _ = metrics.leader_path(run.columns.get, leader)  # the master's summary's rule
    return metrics.formation_errors(run.position(follower), p0, psi0, offsets)


def formation_offsets(run: Run, follower: str) -> np.ndarray | None:
    """d_i0 [m] of a follower per sample (N x 3): the scenario's offsets and its formation events."""
    initial = run.scenario.get("formation", {}).get("offsets", {}).get(follower)
    if initial is None:
        return None
    events = sorted(
        (e for e in run.events if e.get("kind") == "formation" and follower in e.get("offsets", {})),
        key=lambda e: float(e["time"]),
    )
    changes = [(0, initial)] + [
        (metrics.first_row_at(run.time, float(e["time"])), e["offsets"][follower]) for e in events
    ]
    return metrics.offset_series(len(run.time), changes)


def true_disturbance(run: Run, vehicle: str, channel: str) -> np.ndarray | None:
    """The applied disturbance tau_dj [N or N m] of a vehicle: the recorded column, else the
    scenario's expression evaluated at the recorded times (orchestrator.runtime.scenario)."""
    column = run.series(vehicle, channel)
    if column is not None:
        return column
    tables = run.scenario.get("disturbances", {})
    spec = tables.get(vehicle, {}).get(channel, tables.get(ALL_VEHICLES, {}).get(channel))
    if spec is None:
        return None
    return evaluate_disturbance(spec, run.time)


def run_windows(run: Run, window_s: float = TRANSIENT_WINDOW_S) -> list[tuple[float, float]]:
    """The transient windows of a run from its own events (``Run.events``: those that took place):
    after t = 0 and after each of its formation, link and kill events
    (``orchestrator.runtime.metrics.transient_windows``, the rule summary.json uses)."""
    events = [(str(e.get("kind")), float(e["time"])) for e in run.events if "time" in e]
    return metrics.transient_windows(events, window_s)


def steady_mask(time: np.ndarray, windows: Sequence[tuple[float, float]]) -> np.ndarray:
    """True where t lies outside every window [start, end) (``metrics.steady_mask``)."""
    return metrics.steady_mask(time, windows)


def steady_formation_error(
    run: Run, follower: str, window_s: float = TRANSIENT_WINDOW_S
) -> tuple[float | None, float | None]:
    """(max formation error outside the run's transient windows [m], its time [s]); (None, None)
    without a formation error or a steady sample. With the default window it is summary.json's
    ``steady_formation_error_max_m`` of the same run."""
    e = formation_error(run, follower)
    if e is None:
        return None, None
    return metrics.steady_max(run.time, e, run_windows(run, window_s))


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
            for i, axis in enumerate("xyz"):
                row[f"rmse_{axis}_m"] = metrics.rmse(err[:, i])
                row[f"mae_{axis}_m"] = metrics.mae(err[:, i])
            distance = np.linalg.norm(err, axis=1)
            after = run.time >= CASE1_TRANSIENT_S
            row["rmse_after_transient_m"] = metrics.rmse(distance[after])
            row["mae_after_transient_m"] = metrics.mae(distance[after])
        rows.append(row)
    rows.sort(key=lambda r: number_or_inf(r["position_rmse_m"]))
    return rows


def formation_pairs(runs: Sequence[Run]) -> list[tuple[Run | None, Run]]:
    """(periodic run or None, event run) pairs of the same case: same vehicles and stop time, both
    completed (a periodic run that stopped early counts fewer broadcasts than the case's baseline)."""
    formation = [r for r in runs if r.kind == "formation"]
    periodic = [r for r in formation if r.communication == "periodic" and r.completed]  # a whole baseline
    pairs = []
    for event in (r for r in formation if r.communication == "event"):
        key = (tuple(event.vehicles), event.scenario_stop_time)
        match = next((p for p in periodic if (tuple(p.vehicles), p.scenario_stop_time) == key), None)
        match = match if event.completed else None  # a partial run: against its own baseline
        pairs.append((match, event))
    return pairs


def chi_min(run: Run, vehicle: str) -> float | None:
    """The least threshold [m] of the vehicle's trigger: chi_min (dynamic), chi (static), else None."""
    where = f"{run.path / SCENARIO}: {vehicle}.agent.trigger"
    config = validate_trigger_config(run.trigger_config(vehicle), where=where)
    value = config.get("chi_min", config.get("chi"))
    return float(value) if isinstance(value, int | float) else None


def trigger_bound(run: Run, follower: str, chi_min_m: float | None = None) -> float | None:
    """The most broadcasts a threshold of at least chi_min allows: L_i / chi_min + 1, plus
    floor(T / max_silence) heartbeats when the trigger has a ``max_silence``.

    A trigger fires when |eta_ri(t_k) - eta_ri(t)| >= chi_i(t) >= chi_min, so between two triggers
    the broadcast virtual reference eta_ri travels at least chi_min; L_i is the length [m] of its
    recorded path (the follower's ref_x, ref_y, ref_z). A heartbeat follows max_silence [s] without
    a broadcast, so a run of T seconds has at most T / max_silence of them.
    """
    chi = chi_min_m if chi_min_m is not None else chi_min(run, follower)
    ref = run.reference(follower)
    if chi is None or chi <= 0 or ref is None or len(ref) < 2:
        return None
    steps = np.linalg.norm(np.diff(ref, axis=0), axis=1)
    where = f"{run.path / SCENARIO}: {follower}.agent.trigger"
    silence = validate_trigger_config(run.trigger_config(follower), where=where).get("max_silence")
    time = run.time
    # a heartbeat (max_silence) fires after that long with no broadcast: at most T / max_silence of them
    beats = math.floor((time[-1] - time[0]) / silence) if silence and len(time) > 1 else 0
    return float(np.sum(steps[np.isfinite(steps)]) / chi + 1.0 + beats)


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
        else:
            n_per = es.get("periodic_baseline")
        reduction = (1.0 - n_etc / n_per) if n_etc is not None and n_per else None
        rows.append(
            {
                "follower": f,
                "event_triggered": n_etc,
                "periodic": n_per,
                "reduction": reduction,
                "min_inter_event_s": es.get("min_inter_event_s"),
                "mean_inter_event_s": es.get("mean_inter_event_s"),
                "bound_chi_min": trigger_bound(event, f),
            }
        )
    return rows
