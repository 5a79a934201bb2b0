"""`auv-cosim experiment mismatch`: the controllers' nominal model against plants that differ from it.

The controllers keep their nominal model (Appendix A of He et al. 2025, ``agents/observers.py``);
the plant FMU gets true coefficients scaled by ``1 + s``:

- mass terms (``MASS_TERMS``): M, I_yy, I_zz and the added masses X_udot .. N_rdot, scale s_m;
- damping terms (``DAMPING_TERMS``): X_u, X_uu, .., N_rr, scale s_d.

(W, the weight, is left alone: with BG_z = 0 it enters nothing.) Every (s_m, s_d) case runs with the
observer's compensation on (Delta_hat in the control law) and off (tracking config
``compensation = false``: the observer still runs, the law gets Delta_hat = 0), for each method.
The variants are built from a base scenario (default ``scenarios/paper/case1_fosmo-fotsmc.toml``,
the paper's case 1) by editing its resolved form: the plant parameters, ``agent.tracking.method``
and ``agent.tracking.compensation``, the stop time, and with ``--start on-path`` the leader's
initial state (on its reference at t = 0, which separates the initial-offset transient from the
mismatch). Each case is written as ``OUT/cases/<case>.toml`` and runs in-process into
``OUT/cases/<case>/``, on the study executor (orchestrator/analysis/executor.py: ``--jobs``,
``--scheduler``); a case whose directory holds its completed run is read back, not run again.
Written to OUT: ``results.csv`` (one row per case), ``results.md`` (the tables), ``mismatch.png``
(bar chart of the position RMSE) and ``experiment.json`` (settings, wall times).

Metrics per case: the vehicle's position RMSE and MAE against its reference eta_0 over the whole
run (summary.json), the same after the initial-offset transient (t >= ``settle_s``), and the RMSE of
the velocity tracking errors u - u_d, q - q_d, r - r_d after it (the tracker's diagnostics).
"""

from __future__ import annotations

import argparse
import itertools
import math
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agents.tracking import method_names
from agents.trajectory import make_trajectory
from orchestrator.analysis.executor import (
    Executor,
    ExecutorError,
    Task,
    add_executor_arguments,
    check_options,
)
from orchestrator.analysis.figures import pyplot
from orchestrator.analysis.study import (
    RESULTS_CSV,
    RESULTS_MD,
    StudyResult,
    completed_run,
    exit_code,
    failures_markdown,
    open_executor,
    print_failures,
    run_or_load,
    run_tasks,
    write_results,
    write_variant,
)
from orchestrator.common import SCENARIOS_DIR, format_number, output_dir
from orchestrator.runtime import metrics
from orchestrator.runtime.randomize import plant_nominal
from orchestrator.runtime.scenario import Scenario, ScenarioError, load_scenario

BASE_SCENARIO = SCENARIOS_DIR / "paper" / "case1_fosmo-fotsmc.toml"
MASS_TERMS: tuple[str, ...] = ("M", "I_yy", "I_zz", "X_udot", "Y_vdot", "Z_wdot", "M_qdot", "N_rdot")
DAMPING_TERMS: tuple[str, ...] = ("X_u", "X_uu", "Y_v", "Y_vv", "Z_w", "Z_ww", "M_q", "M_qq", "N_r", "N_rr")
DEFAULT_SCALES: tuple[float, ...] = (-0.3, 0.0, 0.3)
DEFAULT_METHODS: tuple[str, ...] = ("fosmo-fotsmc", "smo-smc")
STARTS: tuple[str, ...] = ("scenario", "on-path")
SETTLE_S = 20.0  # [s]: the initial-offset transient of case 1 is over by then
CSV_COLUMNS: tuple[str, ...] = (
    "case", "method", "compensation", "mass_scale", "damping_scale", "completed", "stopped_reason",
    "position_rmse_m", "position_mae_m", "settled_rmse_m", "settled_mae_m", "settled_u_rmse_mps",
    "settled_q_rmse_radps", "settled_r_rmse_radps", "settle_s", "start", "stop_time_s", "run_dir",
)  # fmt: skip


@dataclass(frozen=True)
class Case:
    method: str
    compensation: bool
    mass_scale: float  # s_m: true = (1 + s_m) * nominal
    damping_scale: float  # s_d

    @property
    def name(self) -> str:
        def pct(s: float) -> str:
            return f"{round(100 * s):+d}".replace("+0", "0")

        comp = "on" if self.compensation else "off"
        return f"{self.method}_m{pct(self.mass_scale)}_d{pct(self.damping_scale)}_comp-{comp}"


def make_cases(
    methods: Sequence[str] = DEFAULT_METHODS,
    mass_scales: Sequence[float] = DEFAULT_SCALES,
    damping_scales: Sequence[float] = DEFAULT_SCALES,
    compensation: Sequence[bool] = (True, False),
) -> list[Case]:
    """The grid methods x mass scales x damping scales x compensation, in that order."""
    for label, scales in (("mass", mass_scales), ("damping", damping_scales)):
        for s in scales:
            if not (isinstance(s, int | float) and math.isfinite(s) and s > -1.0):
                raise ValueError(
                    f"--{label} scale {s!r} is invalid; valid: a number > -1 (true = (1 + s) x "
                    f"nominal, e.g. -0.3, 0, 0.3)"
                )
    return [
        Case(m, c, float(ms), float(ds))
        for m, ms, ds, c in itertools.product(methods, mass_scales, damping_scales, compensation)
    ]


def on_path_state(trajectory_config: dict) -> dict[str, float]:
    """The canonical state on the leader's reference at t = 0: position p_r(0), heading along
    pdot_r(0) (psi = atan2(ydot, xdot), theta = -atan2(zdot, |(xdot, ydot)|), z down), surge speed
    |pdot_r(0)| [m/s], no sway, heave or rates."""
    p, v, _ = make_trajectory(trajectory_config).derivatives(0.0)
    return {
        "x": p[0], "y": p[1], "z": p[2],
        "theta": -math.atan2(v[2], math.hypot(v[0], v[1])), "psi": math.atan2(v[1], v[0]),
        "u": math.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2), "v": 0.0, "w": 0.0, "q": 0.0, "r": 0.0,
    }  # fmt: skip


def variant_document(base: Path, case: Case, stop_time: float | None, start: str = "scenario") -> dict:
    """The resolved TOML document of ``base`` with the case applied (loads with load_scenario).

    start: "scenario" keeps the initial states; "on-path" puts the leader on its reference at t = 0.
    """
    if start not in STARTS:
        raise ValueError(f"start = {start!r} is invalid; valid: {', '.join(STARTS)}")
    scenario = load_scenario(base)
    doc = scenario.to_dict()
    if stop_time is not None:
        doc["simulation"]["stop_time"] = float(stop_time)
    for entry, vehicle in zip(doc["vehicles"], scenario.vehicles, strict=True):
        if start == "on-path" and vehicle.role == "leader":
            entry["initial_state"] = on_path_state(vehicle.agent["trajectory"])
        fmu, _ = vehicle.plant_files()
        nominal = plant_nominal(
            fmu,
            MASS_TERMS + DAMPING_TERMS,
            f"{vehicle.name}: the mismatch experiment (the reference AUV's coefficients)",
        )
        params = dict(entry.get("parameters", {}))
        for names, s in ((MASS_TERMS, case.mass_scale), (DAMPING_TERMS, case.damping_scale)):
            for n in names:
                params[n] = (1.0 + s) * float(params.get(n, nominal[n]))
        entry["parameters"] = params
        tracking = entry.setdefault("agent", {}).setdefault("tracking", {})
        tracking["method"] = case.method
        tracking["compensation"] = case.compensation
    return doc


def write_case(base: Path, case: Case, case_dir: Path, stop_time: float | None, start: str) -> Scenario:
    """Build and write one case's scenario file (``<case_dir>.toml``), validated by the loader."""
    header = (
        f"# mismatch case {case.name}: {base.name} with the plant's mass terms x "
        f"{1 + case.mass_scale:g}, damping x {1 + case.damping_scale:g}, compensation "
        f"{'on' if case.compensation else 'off'}, start {start} (orchestrator/analysis/experiments.py)\n"
    )
    return write_variant(
        case_dir.with_suffix(".toml"), variant_document(base, case, stop_time, start), header
    )


def run_case(
    source: str, case: Case, case_dir: str, settle_s: float, start: str, reuse: bool = False
) -> dict:
    """Run one written case (in this process; ``reuse``: its directory already holds the completed
    run, read it back); return its results.csv row (a fresh run's series from memory, study.run_or_load)."""
    out = Path(case_dir)
    scenario = load_scenario(source)
    run = run_or_load(scenario, out, reuse)
    summary = run.summary
    name = scenario.leader
    vehicle = summary["vehicles"][name]
    table = run.columns
    settle = min(settle_s, 0.5 * scenario.simulation.stop_time)
    settled = run.time >= settle - 1e-9
    err = metrics.position_errors(run.position(name), run.reference(name))[settled]

    def velocity_rmse(channel: str) -> float:  # U - U_d of the tracking layer after the transient
        measured, desired = f"{name}.{channel}", f"{name}.{channel}d"
        if desired not in table or not settled.any():
            return math.nan
        return metrics.rmse(table[measured][settled] - table[desired][settled])

    return {
        "case": case.name,
        "method": case.method,
        "compensation": "on" if case.compensation else "off",
        "mass_scale": case.mass_scale,
        "damping_scale": case.damping_scale,
        "completed": summary["completed"],
        "stopped_reason": summary["stopped_reason"],
        "position_rmse_m": vehicle["position_rmse_m"],
        "position_mae_m": vehicle["position_mae_m"],
        "settled_rmse_m": metrics.rmse(err) if err.size else math.nan,
        "settled_mae_m": metrics.mae(err) if err.size else math.nan,
        "settled_u_rmse_mps": velocity_rmse("u"),
        "settled_q_rmse_radps": velocity_rmse("q"),
        "settled_r_rmse_radps": velocity_rmse("r"),
        "settle_s": settle,
        "start": start,
        "stop_time_s": summary["stop_time"],
        "wall_time_s": summary["wall_time_s"],
        "run_dir": str(out),
    }


def run_mismatch(
    out_dir: str | Path,
    *,
    base: str | Path = BASE_SCENARIO,
    cases: Sequence[Case] | None = None,
    stop_time: float | None = None,
    jobs: int | None = None,
    scheduler: str | None = None,
    executor: Executor | None = None,
    settle_s: float = SETTLE_S,
    start: str = "scenario",
) -> StudyResult:
    """Write every case, run them (on ``executor``, else Executor(jobs, scheduler); jobs = 1: in
    this process) and write results.csv, results.md, mismatch.png and experiment.json into
    ``out_dir``. Returns the rows in case order, the failed cases and how many were resumed.

    start: "scenario" (the base scenario's initial state) or "on-path" (the leader starts on its
    reference, see :func:`on_path_state`).
    """
    out = Path(out_dir)
    base = Path(base)
    if not base.is_file():
        raise FileNotFoundError(f"{base}: no such base scenario")
    if start not in STARTS:
        raise ValueError(f"start = {start!r} is invalid; valid: {', '.join(STARTS)}")
    check_options(jobs, scheduler)
    cases = list(cases if cases is not None else make_cases())
    if not cases:
        raise ValueError(
            "the case grid is empty; give at least one method, mass scale, damping scale and "
            "compensation setting"
        )
    out.mkdir(parents=True, exist_ok=True)
    with open_executor(executor, jobs, scheduler, len(cases)) as ex:
        tasks, skipped = [], 0
        for c in cases:
            case_dir = (out / "cases" / c.name).resolve()
            scenario = write_case(base, c, case_dir, stop_time, start)
            reuse = completed_run(case_dir, scenario)
            skipped += reuse
            args = (str(case_dir.with_suffix(".toml")), c, str(case_dir), settle_s, start, reuse)
            tasks.append(Task(c.name, run_case, args))
        outcomes = run_tasks(ex, tasks, skipped=skipped, what="cases")
    rows = [o.value for o in outcomes if o.ok]
    failures = {o.name: o.error for o in outcomes if not o.ok}
    for row in rows:
        row["run_dir"] = os.path.relpath(row["run_dir"], out.resolve())
    info = {
        "base": str(base),
        "start": start,
        "stop_time_s": stop_time,
        "settle_s": settle_s,
        "mass_terms": MASS_TERMS,
        "damping_terms": DAMPING_TERMS,
        "wall_time_s": {r["case"]: r["wall_time_s"] for r in rows},  # not in results.csv: not reproducible
        "resumed": skipped,
        "failed": failures,
    }
    markdown = markdown_table(rows, base=base.name) + failures_markdown(failures)
    write_results(out, CSV_COLUMNS, rows, markdown, info)
    if rows:
        write_chart(out / "mismatch.png", rows)
    return StudyResult(rows, failures, skipped)


def _pct(s: float) -> str:
    return f"{100 * s:+.0f} %" if s else "0"


def markdown_table(rows: Sequence[dict], base: str = BASE_SCENARIO.name) -> str:
    """Two tables, one line per (method, mass, damping), compensation on / off side by side: the
    position error against eta_0 [m], and the velocity tracking error U - U_d after the transient."""
    if not rows:
        return "(no cases)\n"
    settle = rows[0]["settle_s"]
    by_key: dict[tuple, dict[str, dict]] = {}
    for r in rows:
        by_key.setdefault((r["method"], r["mass_scale"], r["damping_scale"]), {})[r["compensation"]] = r

    def cell(r: dict, key: str, fmt: str = ".3f") -> str:
        text = format_number(r.get(key), fmt)
        return text if not r or r.get("completed") else f"{text} (stopped)"

    start = "the leader on its reference at t = 0" if rows[0]["start"] == "on-path" else "its initial state"
    lines = [
        f"{base} ({start}), {rows[0]['stop_time_s']:g} s; plant coefficients x (1 + s), the controllers' "
        "nominal model unchanged; on / off = the observer's compensation in the control law.",
        "",
        "Position error |p - eta_0| [m]:",
        "",
        "| method | mass | damping | RMSE on | RMSE off | MAE on | MAE off "
        f"| RMSE on, t >= {settle:g} s | RMSE off, t >= {settle:g} s |",
        "|" + "---|" * 9,
    ]
    for (method, ms, ds), pair in by_key.items():
        on, off = pair.get("on", {}), pair.get("off", {})
        lines.append(
            f"| {method} | {_pct(ms)} | {_pct(ds)} | {cell(on, 'position_rmse_m')} | "
            f"{cell(off, 'position_rmse_m')} | {cell(on, 'position_mae_m')} | {cell(off, 'position_mae_m')} "
            f"| {cell(on, 'settled_rmse_m')} | {cell(off, 'settled_rmse_m')} |"
        )
    lines += [
        "",
        f"Velocity tracking error RMSE, t >= {settle:g} s: u - u_d [m/s], q - q_d and r - r_d [rad/s]:",
        "",
        "| method | mass | damping | u on | u off | q on | q off | r on | r off |",
        "|" + "---|" * 9,
    ]
    for (method, ms, ds), pair in by_key.items():
        on, off = pair.get("on", {}), pair.get("off", {})
        cells = [
            cell(r, k, ".4f")
            for k in ("settled_u_rmse_mps", "settled_q_rmse_radps", "settled_r_rmse_radps")
            for r in (on, off)
        ]
        lines.append(f"| {method} | {_pct(ms)} | {_pct(ds)} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_chart(path: Path, rows: Sequence[dict]) -> None:
    """Grouped bars: position RMSE per (mass, damping) case, one bar per method x compensation."""
    plt = pyplot()
    grid = list(dict.fromkeys((r["mass_scale"], r["damping_scale"]) for r in rows))
    series = list(dict.fromkeys((r["method"], r["compensation"]) for r in rows))
    value = {(r["mass_scale"], r["damping_scale"], r["method"], r["compensation"]): r for r in rows}
    fig, axes = plt.subplots(2, 1, figsize=(max(6.0, 1.1 * len(grid) + 2), 6.5), sharex=True)
    width = 0.8 / max(1, len(series))
    x = np.arange(len(grid))
    for ax, key, title in (
        (axes[0], "position_rmse_m", "position RMSE, whole run"),
        (axes[1], "settled_rmse_m", f"position RMSE, t >= {rows[0]['settle_s']:g} s"),
    ):
        for j, (method, comp) in enumerate(series):
            ys = [value.get((ms, ds, method, comp), {}).get(key, math.nan) for ms, ds in grid]
            ys = [math.nan if y is None else y for y in ys]
            ax.bar(
                x + (j - (len(series) - 1) / 2) * width,
                ys,
                width,
                label=f"{method}, compensation {comp}",
                hatch="" if comp == "on" else "//",
            )
        ax.set_yscale("log")  # errors range from centimetres (tracking) to tens of metres (lost)
        ax.set_ylabel("[m]")
        ax.set_title(title, fontsize=10)
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[1].set_xticks(x, [f"mass {_pct(ms)}\ndamping {_pct(ds)}" for ms, ds in grid], fontsize=8)
    fig.suptitle("Model mismatch: plant coefficients x (1 + s) against the nominal model", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


# --------------------------------------------------------------------------- CLI


def _scales(text: str) -> list[float]:
    try:
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r}: expected comma-separated numbers, e.g. -0.3,0,0.3"
        ) from None


def _compensation(text: str) -> list[bool]:
    values = {"on": True, "off": False}
    out = []
    for x in text.split(","):
        if x.strip() not in values:
            raise argparse.ArgumentTypeError(f"{x!r} is invalid; valid: on, off (comma-separated)")
        out.append(values[x.strip()])
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    scales = ",".join(f"{s:g}" for s in DEFAULT_SCALES)
    parser.add_argument(
        "--out",
        type=output_dir,
        default="runs/mismatch",
        metavar="DIR",
        help="output directory: results.csv, results.md, mismatch.png, cases/ (default: ./runs/mismatch)",
    )
    parser.add_argument(
        "--stop",
        type=float,
        default=None,
        metavar="T",
        help="simulated time T [s] of every case (default: the base scenario's, 200 s)",
    )
    add_executor_arguments(parser, "cases")
    parser.add_argument(
        "--base",
        type=Path,
        default=BASE_SCENARIO,
        metavar="SCENARIO",
        help="base scenario (default: scenarios/paper/case1_fosmo-fotsmc.toml)",
    )
    parser.add_argument(
        "--methods",
        default=",".join(DEFAULT_METHODS),
        metavar="M1,M2",
        help=f"tracking methods (agents/methods; default: {','.join(DEFAULT_METHODS)})",
    )
    parser.add_argument(
        "--mass",
        type=_scales,
        default=list(DEFAULT_SCALES),
        metavar="S1,S2",
        help=f"scales s of the plant's mass terms, true = (1 + s) nominal (default: {scales}; "
        "write --mass=-0.3,0.3 when the first is negative)",
    )
    parser.add_argument(
        "--damping",
        type=_scales,
        default=list(DEFAULT_SCALES),
        metavar="S1,S2",
        help=f"scales s of the plant's damping terms (default: {scales})",
    )
    parser.add_argument(
        "--start",
        choices=STARTS,
        default="scenario",
        help="initial state: the base scenario's (default), or on-path: the leader on its reference at t = 0",
    )
    parser.add_argument(
        "--compensation",
        type=_compensation,
        default=[True, False],
        metavar="on,off",
        help="the observer's compensation in the control law (default: on,off)",
    )


def main(args: argparse.Namespace) -> int:
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    unknown = [m for m in methods if m not in method_names()]
    if unknown:
        print(f"error: --methods {unknown} not shipped; valid: {', '.join(method_names())}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    try:
        cases = make_cases(methods, args.mass, args.damping, args.compensation)
        result = run_mismatch(
            args.out,
            base=args.base,
            cases=cases,
            stop_time=args.stop,
            jobs=args.jobs,
            scheduler=args.scheduler,
            start=args.start,
        )
    except (FileNotFoundError, ValueError, ScenarioError, ExecutorError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out)
    print(f"model mismatch, {len(result.rows)} cases:")
    print((out / RESULTS_MD).read_text(encoding="utf-8"), end="")
    stopped = [r["case"] for r in result.rows if not r["completed"]]
    if stopped:
        print(f"stopped early (partial results): {', '.join(stopped)}")
    print_failures(result.failures)
    print(f"wall time: {time.perf_counter() - t0:.1f} s")
    print(f"written: {out / RESULTS_CSV}, {out / RESULTS_MD}, {out / 'mismatch.png'}")
    return exit_code(result.failures, stopped)
