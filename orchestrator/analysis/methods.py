"""`auv-cosim experiment methods`: the paper's four methods under conditions where they can differ.

    auv-cosim experiment methods [--out DIR] [--seeds N] [--jobs N | --scheduler ADDRESS] [--no-progress]

Case 1 (one AUV on the figure-eight helix, ``scenarios/paper/case1_<method>.toml``, 200 s) runs for
each method (``METHODS``) under each condition of ``CONDITIONS``:

- ``paper``: the scenario as printed;
- ``dist_x3``, ``dist_x10``: every disturbance expression multiplied by 3 or 10;
- ``plant_+30``, ``plant_-30``: the plant's mass and damping coefficients (the mismatch
  experiment's ``MASS_TERMS`` and ``DAMPING_TERMS``) x 1.3 or x 0.7, the controllers' nominal model
  unchanged;
- ``noise``: measurement noise (``NOISE_STD``: position 0.05 m, angles 0.5 deg, velocities 0.02 m/s
  and 0.5 deg/s; scenario table ``[measurement_noise]``), one run per seed 1..N (``--seeds``);
- ``no_limits``: actuator limits removed (every limit ``NO_LIMIT``);
- ``slow_actuator``: a first-order lag of ``LAG_S`` = 0.2 s on every thrust channel
  (``[actuators] time_constant``).

Only ``noise`` draws random numbers; every other condition is deterministic and runs once (seed
1, the scenario's). Case 2 (``scenarios/paper/case2_event.toml``: a leader and three followers, the
paper's event trigger, link cuts) runs once per method, every vehicle on that method.

Each variant is written as ``OUT/runs/<name>.toml`` and runs in-process into ``OUT/runs/<name>/`` on
the study executor (orchestrator/analysis/executor.py); a directory that holds the completed run of
the same resolved scenario is read back, not run again. The numbers of a case-1 run
(:func:`case1_row`): the position error |p - eta_0| over the whole run and after ``TRANSIENT_S``
(RMSE, MAE), the share of steps with any command at its limit, and the observer's error against the
true lumped disturbance (:func:`lumped_disturbance`). Written to OUT by
orchestrator/analysis/methods_report.py: ``results.csv``, ``formation.csv``, ``results.md``,
``heatmap.png``, ``fig6_<condition>.png``, ``fig8_<condition>.png`` and ``experiment.json``.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agents.messages import COMMAND_NAMES, MEASUREMENT_NAMES
from agents.observers import make_nominal_model
from agents.tracking import validate_tracking_config
from orchestrator.analysis.executor import ExecutorError, Task, add_executor_arguments, check_options
from orchestrator.analysis.experiments import Case, variant_document
from orchestrator.analysis.methods_report import write_report
from orchestrator.analysis.rundir import Run, load_run
from orchestrator.analysis.study import (
    RESULTS_CSV,
    RESULTS_MD,
    StudyResult,
    completed_run,
    exit_code,
    open_executor,
    prebuild,
    print_failures,
    run_or_load,
    run_tasks,
    write_variant,
)
from orchestrator.analysis.sweep import BOUND_M, WINDOW_S, run_variant
from orchestrator.common import SCENARIOS_DIR, output_dir
from orchestrator.runtime import metrics
from orchestrator.runtime.scenario import Scenario, ScenarioError, load_scenario

METHODS: tuple[str, ...] = ("smo-smc", "fosmo-tsmc", "eso-fotsmc", "fosmo-fotsmc")
"""The paper's four methods, in its order (method 4 is the proposed one)."""
CASE1 = SCENARIOS_DIR / "paper" / "case1_{method}.toml"
CASE2 = SCENARIOS_DIR / "paper" / "case2_event.toml"
TRANSIENT_S = 10.0  # [s]: the start transient (3.6 m, 0.5 m/s against the 4.27 m/s path) is over by then
DEFAULT_SEEDS = 5
DEG = math.pi / 180.0
NOISE_STD: dict[str, float] = {
    "x": 0.05, "y": 0.05, "z": 0.05, "theta": 0.5 * DEG, "psi": 0.5 * DEG,
    "u": 0.02, "v": 0.02, "w": 0.02, "q": 0.5 * DEG, "r": 0.5 * DEG,
}  # fmt: skip
LAG_S = 0.2  # [s]
NO_LIMIT = 1e12  # [N, N m]: "no actuator limits"
DECIMATE = 10  # every 10th step of the observer error goes into the Fig. 8 series
CHANNELS = ("u", "q", "r")


@dataclass(frozen=True)
class Condition:
    name: str
    description: str
    seeded: bool = False  # one run per seed (else one run)
    mass_damping: float = 0.0  # plant mass and damping coefficients x (1 + s)


CONDITIONS: tuple[Condition, ...] = (
    Condition("paper", "case 1 as printed"),
    Condition("dist_x3", "disturbances x 3"),
    Condition("dist_x10", "disturbances x 10"),
    Condition("plant_+30", "plant mass and damping x 1.3 (nominal model unchanged)", mass_damping=0.3),
    Condition("plant_-30", "plant mass and damping x 0.7 (nominal model unchanged)", mass_damping=-0.3),
    Condition("noise", "measurement noise 0.05 m, 0.5 deg, 0.02 m/s, 0.5 deg/s", seeded=True),
    Condition("no_limits", "actuator limits removed"),
    Condition("slow_actuator", f"first-order actuator lag {LAG_S:g} s on every thrust channel"),
)
CONDITION_NAMES = tuple(c.name for c in CONDITIONS)


def scale_disturbances(disturbances: dict, factor: float) -> dict:
    """Every expression of a [disturbances] table (as written: a string, or a list of pieces with
    ``expr``) multiplied by ``factor``."""

    def scaled(spec):
        if isinstance(spec, str):
            return f"{factor:g}*({spec})"
        return [{**piece, "expr": f"{factor:g}*({piece['expr']})"} for piece in spec]

    return {where: {ch: scaled(spec) for ch, spec in table.items()} for where, table in disturbances.items()}


def condition_document(method: str, condition: Condition, seed: int) -> dict:
    """The resolved document of case 1 with ``method`` under ``condition`` and ``seed``."""
    base = Path(str(CASE1).format(method=method))
    if condition.mass_damping:
        doc = variant_document(base, Case(method, True, condition.mass_damping, condition.mass_damping), None)
    else:
        doc = load_scenario(base).to_dict()
    doc["simulation"]["seed"] = int(seed)
    factor = {"dist_x3": 3.0, "dist_x10": 10.0}.get(condition.name)
    if factor is not None:
        doc["disturbances"] = scale_disturbances(doc["disturbances"], factor)
    if condition.name == "noise":
        doc["measurement_noise"] = dict(NOISE_STD)
    if condition.name == "slow_actuator":
        doc["actuators"] = {"time_constant": LAG_S}
    if condition.name == "no_limits":
        for entry in doc["vehicles"]:
            entry["agent"]["tracking"]["limits"] = dict.fromkeys(COMMAND_NAMES, NO_LIMIT)
    return doc


def case2_document(method: str) -> dict:
    """The resolved document of case 2 with every vehicle on ``method``."""
    doc = load_scenario(CASE2).to_dict()
    for entry in doc["vehicles"]:
        entry.setdefault("agent", {}).setdefault("tracking", {})["method"] = method
    return doc


def lumped_disturbance(model, h: float, vel: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """The true lumped disturbance of Eq. 23 against the nominal model, from the plant's true
    velocities ``vel`` (N x 5: u v w q r) and the commands ``tau`` (N x 3) the agent sent:
    Delta_k = (U_k - U_{k-1}) / h - tau_{k-1} / m - (H(v_{k-1}) + H(v_k)) / 2 for k = 1..N-1 (row 0:
    NaN), what the observer's Delta_hat_k estimates from the same step. It holds everything that is
    not tau / m + H of the nominal model: the external disturbance, the model error, and with an
    actuator lag the difference between the thrust and the command."""
    H = np.array([model.H(*row) for row in vel.tolist()])
    U = vel[:, [0, 3, 4]]
    out = np.full_like(U, np.nan)
    out[1:] = np.diff(U, axis=0) / h - tau[:-1] / np.array(model.masses) - 0.5 * (H[:-1] + H[1:])
    return out


def case1_row(run_dir: str | Path, scenario: Scenario, run: Run | None = None) -> dict:
    """The numbers of one case-1 run (module docstring), and its observer error every DECIMATE
    steps (key ``fig8``: t and one list per channel); run: the Run of run_dir when at hand (else
    it is loaded)."""
    name = scenario.leader
    run = run if run is not None else load_run(run_dir)
    summary = run.summary
    t = run.time
    err = metrics.position_errors(run.position(name), run.reference(name))
    after = t >= TRANSIENT_S - 1e-9
    tracking = validate_tracking_config(scenario.vehicle(name).agent["tracking"])
    limits = np.array([tracking["limits"][c] for c in COMMAND_NAMES])
    tau = np.column_stack([run.series(name, c) for c in COMMAND_NAMES])
    vel = np.column_stack([run.series(name, c) for c in MEASUREMENT_NAMES[5:]])
    model = make_nominal_model(tracking["nominal_model"])
    dhat = np.column_stack([run.series(name, f"dhat_{c}") for c in CHANNELS])
    dhat_err = dhat - lumped_disturbance(model, scenario.simulation.step, vel, tau)
    ok = after & np.all(np.isfinite(dhat_err), axis=1)
    per_channel = [metrics.rmse(dhat_err[ok, i]) if ok.any() else math.nan for i in range(3)]
    row = {
        "completed": summary["completed"],
        "stopped_reason": summary["stopped_reason"],
        "rmse_after_transient_m": metrics.rmse(err[after]) if after.any() else math.nan,
        "mae_after_transient_m": metrics.mae(err[after]) if after.any() else math.nan,
        "rmse_m": summary["vehicles"][name]["position_rmse_m"],
        "mae_m": summary["vehicles"][name]["position_mae_m"],
        "saturation_share": float(np.mean(np.any(np.abs(tau) >= limits, axis=1))),
        "dhat_rmse": math.sqrt(sum(e * e for e in per_channel) / 3.0),
        **{f"dhat_rmse_{c}": e for c, e in zip(CHANNELS, per_channel, strict=True)},
        "stop_time_s": summary["stop_time"],
        "wall_time_s": summary["wall_time_s"],
    }
    keep = slice(0, None, DECIMATE)
    row["fig8"] = {"t": t[keep].tolist(), **{c: dhat_err[keep, i].tolist() for i, c in enumerate(CHANNELS)}}
    return row


def run_case1(source: str, run_dir: str, reuse: bool = False) -> dict:
    """Run one written case-1 variant in this process (``reuse``: read its completed run back)."""
    scenario = load_scenario(source)
    return case1_row(run_dir, scenario, run_or_load(scenario, run_dir, reuse))


@dataclass(frozen=True)
class Variant:
    name: str
    method: str
    condition: str  # a CONDITIONS name, or "case2"
    seed: int
    source: Path
    loaded: Scenario | None  # None only while select judges it


def write_variants(
    out: Path, seeds: int, stop_time: float | None = None, select: Callable[[Variant], bool] | None = None
) -> list[Variant]:
    """Every case-1 (method, condition, seed) and case-2 (method) variant, written and validated
    (``stop_time`` [s]: every run cut to it; ``select``: only the variants it accepts, judged on
    name, method, condition and seed; both for tests)."""
    wanted = select or (lambda v: True)

    def cut(doc: dict) -> dict:
        if stop_time is not None:
            doc["simulation"]["stop_time"] = float(stop_time)
            doc["events"] = [e for e in doc.get("events", []) if e["time"] < stop_time]
            if not doc["events"]:
                del doc["events"]
        return doc

    header = "# `auv-cosim experiment methods` (orchestrator/analysis/methods.py): {what}\n"
    variants = []
    for condition in CONDITIONS:
        for method in METHODS:
            for seed in range(1, seeds + 1) if condition.seeded else (1,):
                name = f"case1_{method}_{condition.name}" + (f"_seed{seed}" if condition.seeded else "")
                source = out / "runs" / f"{name}.toml"
                if not wanted(Variant(name, method, condition.name, seed, source, None)):
                    continue
                what = f"case 1, {method}, {condition.description}, seed {seed}"
                loaded = write_variant(
                    source, condition_document(method, condition, seed), header.format(what=what)
                )
                variants.append(Variant(name, method, condition.name, seed, source, loaded))
    for method in METHODS:
        source = out / "runs" / f"case2_{method}.toml"
        if not wanted(Variant(f"case2_{method}", method, "case2", 1, source, None)):
            continue
        what = f"case 2 (case2_event.toml), every vehicle on {method}"
        loaded = write_variant(source, cut(case2_document(method)), header.format(what=what))
        variants.append(Variant(f"case2_{method}", method, "case2", 1, source, loaded))
    return variants


def run_methods(
    out_dir: str | Path,
    *,
    seeds: int = DEFAULT_SEEDS,
    jobs: int | None = None,
    scheduler: str | None = None,
    executor=None,
    progress: bool = False,
    select: Callable[[Variant], bool] | None = None,
    stop_time: float | None = None,
) -> StudyResult:
    """Write, run and report every variant (``select``: only those it accepts, and ``stop_time``:
    every run cut to it [s], both for tests). Returns
    the case-1 rows then the case-2 rows (one per vehicle), the failed variants and how many were
    resumed."""
    if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1:
        raise ValueError(f"--seeds {seeds!r} is invalid; valid: an integer >= 1")
    check_options(jobs, scheduler)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with open_executor(executor, jobs, scheduler, len(METHODS) * (len(CONDITIONS) + seeds)) as ex:
        variants = write_variants(out, seeds, stop_time, select)
        prebuild(
            [v.loaded for v in variants[:1]] + [v.loaded for v in variants if v.condition == "case2"][:1]
        )
        tasks, skipped = [], 0
        for v in variants:
            run_dir = v.source.with_suffix("").resolve()
            reuse = completed_run(run_dir, v.loaded)
            skipped += reuse
            if v.condition == "case2":
                tasks.append(
                    Task(
                        v.name, run_variant, (str(v.source.resolve()), str(run_dir), WINDOW_S, BOUND_M, reuse)
                    )
                )
            else:
                tasks.append(Task(v.name, run_case1, (str(v.source.resolve()), str(run_dir), reuse)))
        outcomes = run_tasks(ex, tasks, progress="methods" if progress else None, skipped=skipped)
    case1, case2, failures = [], [], {}
    for v, outcome in zip(variants, outcomes, strict=True):
        if not outcome.ok:
            failures[v.name] = outcome.error
            continue
        rel = os.path.relpath(v.source.with_suffix("").resolve(), out.resolve())
        if v.condition == "case2":
            case2 += [{**r, "method": v.method, "run_dir": rel} for r in outcome.value]
        else:
            case1.append(
                {
                    "method": v.method,
                    "condition": v.condition,
                    "seed": v.seed,
                    **outcome.value,
                    "run_dir": rel,
                }
            )
    info = {
        "methods": METHODS,
        "conditions": {c.name: c.description for c in CONDITIONS},
        "seeds": seeds,
        "transient_s": TRANSIENT_S,
        "noise_std": NOISE_STD,
        "actuator_lag_s": LAG_S,
        "case2_window_s": WINDOW_S,
        "case2_bound_m": BOUND_M,
        "wall_time_s": {r["run_dir"]: r["wall_time_s"] for r in case1 + case2},
        "resumed": skipped,
        "failed": failures,
    }
    write_report(out, case1, case2, info, failures)
    return StudyResult(case1 + case2, failures, skipped)


# --------------------------------------------------------------------------- CLI


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--out",
        type=output_dir,
        default="runs/methods",
        metavar="DIR",
        help="output directory: results.csv, formation.csv, results.md, the PNGs, runs/ "
        "(default: ./runs/methods)",
    )
    parser.add_argument(
        "--seeds",
        type=int,
        default=DEFAULT_SEEDS,
        metavar="N",
        help=f"runs of the measurement-noise condition per method, seeds 1..N (default {DEFAULT_SEEDS})",
    )
    add_executor_arguments(parser, "runs")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def main(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    if not getattr(args, "verbose", False):  # the runs' event logs would bury the table (-v shows them)
        logging.getLogger().setLevel(logging.WARNING)
    try:
        result = run_methods(
            args.out,
            seeds=args.seeds,
            jobs=args.jobs,
            scheduler=args.scheduler,
            progress=not args.no_progress and sys.stderr.isatty(),
        )
    except (FileNotFoundError, ValueError, ScenarioError, ExecutorError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out)
    print((out / RESULTS_MD).read_text(encoding="utf-8"), end="")
    print_failures(result.failures)
    print(
        f"wall time: {time.perf_counter() - t0:.1f} s; written: {out / RESULTS_CSV}, {out / RESULTS_MD} "
        "and the PNGs"
    )
    return exit_code(result.failures)
