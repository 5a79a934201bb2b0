"""`auv-cosim experiment montecarlo`: N runs of one scenario with random seeds and [randomize] draws.

    auv-cosim experiment montecarlo scenarios/studies/case2_lossy_montecarlo.toml --runs 100 --out runs/mc

Seeds: the children ``numpy.random.SeedSequence(S).spawn(N)`` (S: ``--seed``, default the scenario's
``simulation.seed``); run i draws everything from ``numpy.random.default_rng(child i)``: first its
scenario seed (an integer in [0, 2**32), which seeds the network's own draws), then what the
scenario's [randomize] table varies (orchestrator/runtime/randomize.py gives the order). Each run
is written as ``OUT/runs/run-<i>.toml`` (an ordinary scenario file, the draws in its header: any
run can be re-run alone with `auv-cosim run`, to the same bytes) and runs in-process into
``OUT/runs/run-<i>/`` on the study executor (orchestrator/analysis/executor.py), which keeps by
default only scenario.toml, summary.json and the run's rows (``--run-files all``: also
timeseries.csv and messages.csv; study.py); a run directory that holds the completed run of the
same resolved scenario is read back, not run again.

Written to OUT: ``results.csv`` (one row per run and vehicle: the draws that apply to it and the
sweep's numbers, among them the *steady* formation error: its maximum outside ``--window`` seconds
after t = 0 and after every formation change, link event and agent kill), ``results.md`` (p5, p50
and p95 over the runs of each follower's steady error, formation RMSE and broadcasts, and the share
of runs that keep every follower within ``--bound``), ``montecarlo_boxplots.png``,
``montecarlo_cdf.png`` (the empirical CDF of the worst follower's steady error) and
``experiment.json``.
"""

from __future__ import annotations

import argparse
import copy
import logging
import math
import os
import sys
import time
import tomllib
from collections.abc import Sequence
from pathlib import Path

import numpy as np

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
    add_run_files_argument,
    check_run_files,
    exit_code,
    failures_markdown,
    open_executor,
    prebuild,
    print_failures,
    resumable,
    run_tasks,
    write_results,
    write_variant,
)
from orchestrator.analysis.sweep import (
    BOUND_M,
    WINDOW_S,
    Axis,
    apply_settings,
    parse_set,
    rows_key,
    run_variant,
)
from orchestrator.common import format_number, output_dir
from orchestrator.runtime.checker import Checker
from orchestrator.runtime.randomize import Randomize, RunDraws, apply, check_randomize, draw, plant_nominal
from orchestrator.runtime.scenario import Scenario, ScenarioError, load_scenario

log = logging.getLogger(__name__)

PERCENTILES: tuple[float, ...] = (5.0, 50.0, 95.0)
CSV_COLUMNS: tuple[str, ...] = (
    "run", "seed", "loss", "vehicle", "role", "disturbance_scale", "disturbance_phase_s", "completed",
    "stopped_reason", "position_rmse_m", "formation_error_rmse_m", "steady_formation_error_max_m",
    "steady_max_time_s", "above_bound_from_s", "above_bound_to_s", "broadcasts", "run_dir",
)  # fmt: skip
CSV_LINE_END = "\r\n"  # as the sweep's results.csv
BOXPLOTS_PNG = "montecarlo_boxplots.png"
CDF_PNG = "montecarlo_cdf.png"


def parse_setting(text: str) -> Axis:
    """``KEY=VALUE`` (one value: the study's fixed setting), as the sweep's ``--set``; an
    ArgumentTypeError (shown by the parser) for anything else."""
    try:
        axis = parse_set(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    if len(axis.values) != 1:
        raise argparse.ArgumentTypeError(
            f"--set {text!r}: montecarlo takes one value per key (got {len(axis.values)}); a grid of "
            f"values is `experiment sweep`"
        )
    return axis


def randomize_spec(path: Path, settings: Sequence[Axis], names: Sequence[str]) -> Randomize:
    """The scenario file's [randomize] table with the ``--set randomize.<key>`` settings, checked
    (ScenarioError listing every problem)."""
    with path.open("rb") as fh:
        doc = {"randomize": tomllib.load(fh).get("randomize", {})}
    apply_settings(doc, [(a.key, a.values[0]) for a in settings if a.key.split(".")[0] == "randomize"])
    chk = Checker(path)
    spec = check_randomize(chk, doc["randomize"], names)
    if chk.problems:
        raise ScenarioError(chk.problems)
    return spec


def nominal_parameters(base: Scenario, doc: dict, spec: Randomize) -> dict[str, dict[str, float]]:
    """Per vehicle, the plant FMU's start values of the randomized parameters the scenario sets none of."""
    out: dict[str, dict[str, float]] = {}
    for vehicle, entry in zip(base.vehicles, doc["vehicles"], strict=True):
        names = [p for p in spec.vehicles[vehicle.name].parameters if p not in entry.get("parameters", {})]
        if names:
            fmu, _ = vehicle.plant_files()
            what = f"{base.path}: randomize.parameters of vehicle {vehicle.name}"
            out[vehicle.name] = plant_nominal(fmu, names, what)
    return out


def draws_header(path: Path, i: int, n: int, root: int, draws: RunDraws) -> str:
    """The comment lines of run i's scenario file: where it comes from and its draws."""
    lines = [
        f"# {path.name}, Monte-Carlo run {i} of {n} (orchestrator/analysis/montecarlo.py): draws from",
        f"# numpy.random.default_rng(numpy.random.SeedSequence({root}).spawn({n})[{i}]):",
        f"# seed = {draws.seed}" + (f", network.loss = {draws.loss!r}" if draws.loss is not None else ""),
    ]
    for name, v in draws.vehicles.items():
        parts = [f"{k} {dx:+.6g}" for k, dx in v.initial_state.items()]
        parts += [f"{k} x {f:.6g}" for k, f in v.parameters.items()]
        if v.disturbance_scale is not None:
            parts.append(f"disturbances x {v.disturbance_scale:.6g}")
        if v.disturbance_phase_s is not None:
            parts.append(f"t -> t {v.disturbance_phase_s:+.6g} s")
        if parts:
            lines.append(f"# {name}: {', '.join(parts)}")
    return "\n".join(lines) + "\n"


def write_runs(
    path: Path, runs: int, root: int, settings: Sequence[Axis], out: Path
) -> tuple[list[tuple[str, Path, Scenario, RunDraws]], Randomize]:
    """Draw and write every run's scenario file (validated); -> [(name, file, scenario, draws)]."""
    base = load_scenario(path)
    spec = randomize_spec(path, settings, base.names)
    if not spec.varies():
        log.warning(
            "%s has no [randomize] table (nor --set randomize.*): the %d runs differ only by their seeds "
            "(which draw the packet losses and the measurement noise, where the scenario has any); "
            "docs/experiments.md says what [randomize] can vary",
            path,
            runs,
        )
    doc = base.to_dict()
    apply_settings(
        doc, [(a.key, a.values[0]) for a in settings if a.key.split(".")[0] != "randomize"]
    )  # types first
    nominal = nominal_parameters(base, doc, spec)
    width = max(4, len(str(runs - 1)))
    written = []
    for i, child in enumerate(np.random.SeedSequence(root).spawn(runs)):
        draws = draw(spec, np.random.default_rng(child))
        name = f"run-{i:0{width}d}"
        source = out / "runs" / f"{name}.toml"
        variant = apply(copy.deepcopy(doc), draws, nominal)
        written.append(
            (name, source, write_variant(source, variant, draws_header(path, i, runs, root, draws)), draws)
        )
    return written, spec


def run_montecarlo(
    scenario: str | Path,
    runs: int,
    out_dir: str | Path,
    *,
    seed: int | None = None,
    settings: Sequence[Axis] = (),
    jobs: int | None = None,
    scheduler: str | None = None,
    executor: Executor | None = None,
    window_s: float = WINDOW_S,
    bound_m: float = BOUND_M,
    progress: bool = False,
    run_files: str = "summary",
) -> StudyResult:
    """Draw, write and run the N runs; write results.csv, results.md, the two PNGs and
    experiment.json into out_dir. Returns the rows (run then vehicle order), the failed runs and
    how many were resumed. run_files: what each run directory keeps (study.RUN_FILES; "summary":
    no timeseries.csv and messages.csv)."""
    path, out = Path(scenario), Path(out_dir)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such scenario file")
    if isinstance(runs, bool) or not isinstance(runs, int) or runs < 1:
        raise ValueError(f"--runs {runs!r} is invalid; valid: an integer >= 1")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or seed < 0):
        raise ValueError(f"--seed {seed!r} is invalid; valid: an integer >= 0")
    if not window_s >= 0.0 or not bound_m > 0.0:
        raise ValueError(f"--window = {window_s!r} must be >= 0 and --bound = {bound_m!r} > 0")
    check_options(jobs, scheduler)
    check_run_files(run_files)
    keys = [a.key for a in settings]
    if len(set(keys)) != len(keys):
        raise ValueError(f"--set: a key is given twice: {keys}")
    root = seed
    if root is None:
        fixed = next((a.values[0] for a in settings if a.key == "simulation.seed"), None)
        root = int(fixed) if fixed is not None else load_scenario(path).simulation.seed
    out.mkdir(parents=True, exist_ok=True)
    with open_executor(executor, jobs, scheduler, runs) as ex:
        written, spec = write_runs(path, runs, root, settings, out)
        prebuild([w[2] for w in written[:1]])
        tasks, skipped = [], 0
        for name, source, loaded, _ in written:
            run_dir = source.with_suffix("")
            series = run_files == "all"
            reuse = resumable(run_dir, loaded, rows_key(window_s, bound_m), series)
            skipped += reuse
            args = (str(source.resolve()), str(run_dir.resolve()), window_s, bound_m, reuse, series)
            tasks.append(Task(name, run_variant, args))
        outcomes = run_tasks(ex, tasks, progress="montecarlo" if progress else None, skipped=skipped)
    rows = []
    for (name, _, _, draws), outcome in zip(written, outcomes, strict=True):
        for r in outcome.value if outcome.ok else ():
            v = draws.vehicles[r["vehicle"]]
            rows.append(
                {
                    **r,
                    "run": name,
                    "seed": draws.seed,
                    "loss": draws.loss,
                    "disturbance_scale": v.disturbance_scale,
                    "disturbance_phase_s": v.disturbance_phase_s,
                    "run_dir": os.path.relpath(r["run_dir"], out.resolve()),
                }
            )
    failures = {o.name: o.error for o in outcomes if not o.ok}
    stats = summarize(rows, bound_m)
    info = {
        "scenario": str(path),
        "runs": runs,
        "root_seed": root,
        "seeds": f"numpy.random.SeedSequence({root}).spawn({runs})",
        "settings": {a.key: a.values[0] for a in settings},
        "randomize": spec.to_dict(),
        "window_s": window_s,
        "bound_m": bound_m,
        "within_bound": stats["within_bound"],
        "percentiles": stats["followers"],
        "wall_time_s": {r["run"]: r["wall_time_s"] for r in rows if r["role"] == "leader"},
        "resumed": skipped,
        "failed": failures,
    }
    markdown = markdown_report(path.name, runs, root, stats, bound_m, window_s) + failures_markdown(failures)
    write_results(out, CSV_COLUMNS, rows, markdown, info, line_end=CSV_LINE_END)
    if rows:
        write_figures(out, stats, bound_m)
    return StudyResult(rows, failures, skipped)


def _percentiles(values: Sequence[float]) -> list[float] | None:
    finite = [float(v) for v in values if v is not None and math.isfinite(v)]
    return [float(p) for p in np.percentile(finite, PERCENTILES)] if finite else None


def summarize(rows: Sequence[dict], bound_m: float) -> dict:
    """Per follower, the values over the runs and their percentiles; the worst follower's steady
    error per run; the runs within the bound (completed, every follower's steady error <= bound) of
    the runs judged (a completed run with a follower without a steady sample is not: ``unjudged``)."""
    by_run: dict[str, list[dict]] = {}
    for r in rows:
        by_run.setdefault(r["run"], []).append(r)
    followers = list(dict.fromkeys(r["vehicle"] for r in rows if r["role"] == "follower"))
    values: dict[str, dict[str, list]] = {f: {"steady": [], "rmse": [], "broadcasts": []} for f in followers}
    worst: list[float | None] = []
    within, unjudged = [], []  # unjudged: completed, a follower without a steady sample
    for run, vehicle_rows in by_run.items():
        errors = []
        for r in vehicle_rows:
            if r["role"] != "follower":
                continue
            values[r["vehicle"]]["steady"].append(r["steady_formation_error_max_m"])
            values[r["vehicle"]]["rmse"].append(r["formation_error_rmse_m"])
            values[r["vehicle"]]["broadcasts"].append(r["broadcasts"])
            errors.append(r["steady_formation_error_max_m"])
        known = [e for e in errors if e is not None]
        worst.append(max(known) if known and len(known) == len(errors) else None)
        if vehicle_rows[0]["completed"] and len(known) < len(errors):
            unjudged.append(run)  # neither within nor outside the bound: nothing to judge
        elif vehicle_rows[0]["completed"] and known and max(known) <= bound_m:
            within.append(run)
    return {
        "followers": {
            f: {k: _percentiles(v) for k, v in series.items()} | {"values": series}
            for f, series in values.items()
        },
        "worst": worst,
        "worst_percentiles": _percentiles(worst),
        "within_bound": {
            "runs": len(within),
            "of": len(by_run) - len(unjudged),
            "share": len(within) / (len(by_run) - len(unjudged)) if len(by_run) > len(unjudged) else None,
            "no_steady_samples": len(unjudged),
        },
        "unjudged": unjudged,
        "stopped": [run for run, vr in by_run.items() if not vr[0]["completed"]],
    }


def markdown_report(name: str, runs: int, root: int, stats: dict, bound_m: float, window_s: float) -> str:
    """The percentile table, the share within the bound and the note on the steady error."""

    def cells(p: list[float] | None, fmt: str) -> str:
        return " | ".join(format_number(x, fmt) for x in p) if p else " | ".join("-" * len(PERCENTILES))

    head = " | ".join(f"p{p:g}" for p in PERCENTILES)
    lines = [
        f"{name}: {runs} runs, seeds numpy.random.SeedSequence({root}).spawn({runs}).",
        "",
        f"| follower | steady max m: {head} | formation RMSE m: {head} | broadcasts: {head} |",
        "| --- | " + " | ".join(["---"] * 3 * len(PERCENTILES)) + " |",
    ]
    for f, s in stats["followers"].items():
        row = [cells(s["steady"], ".3f"), cells(s["rmse"], ".3f"), cells(s["broadcasts"], ".0f")]
        lines.append(f"| {f} | " + " | ".join(row) + " |")
    blank = " | ".join(["-"] * len(PERCENTILES))
    lines.append(f"| worst follower | {cells(stats['worst_percentiles'], '.3f')} | {blank} | {blank} |")
    w = stats["within_bound"]
    share = f"{100 * w['share']:.1f} %" if w["share"] is not None else "-"
    lines += [
        "",
        f"Within bound: {w['runs']} of {w['of']} runs ({share}) keep every follower's steady formation "
        f"error <= {bound_m:g} m.",
    ]
    if stats["stopped"]:
        lines.append(f"Stopped early (counted outside the bound): {', '.join(stats['stopped'])}.")
    if stats["unjudged"]:
        lines.append(
            f"Not judged, a follower without a steady sample (the {window_s:g} s windows after t = 0 "
            f"and the events cover the run): {', '.join(stats['unjudged'])}; a longer run or a "
            "shorter --window gives them one."
        )
    lines += [
        "",
        f"Steady: outside {window_s:g} s after t = 0 and after every formation change, link event and agent "
        f"kill. Percentiles over the runs (numpy.percentile, linear).",
    ]
    return "\n".join(lines) + "\n"


def write_figures(out: Path, stats: dict, bound_m: float) -> None:
    """Box plots of each follower's steady error, formation RMSE and broadcasts over the runs, and
    the empirical CDF of the worst follower's steady error."""
    plt = pyplot()
    followers = list(stats["followers"])

    def finite(series: Sequence) -> list[float]:
        return [float(x) for x in series if x is not None and math.isfinite(x)]

    fig, axes = plt.subplots(1, 3, figsize=(12, 4))
    for ax, key, title in (
        (axes[0], "steady", "steady formation error max [m]"),
        (axes[1], "rmse", "formation error RMSE [m]"),
        (axes[2], "broadcasts", "broadcasts"),
    ):
        data = [finite(stats["followers"][f]["values"][key]) for f in followers]
        labels = list(followers)
        if key == "steady":
            data.append(finite(stats["worst"]))
            labels.append("worst")
            ax.axhline(bound_m, color="tab:red", lw=1, ls="--", label=f"bound {bound_m:g} m")
            ax.legend(fontsize=8)
        ax.boxplot(data, tick_labels=labels, whis=(5, 95))
        ax.set_title(title, fontsize=10)
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle(f"Monte Carlo over {stats['within_bound']['of']} runs (whiskers p5-p95)", fontsize=11)
    fig.tight_layout()
    fig.savefig(out / BOXPLOTS_PNG, dpi=110)
    plt.close(fig)
    worst = np.sort(finite(stats["worst"]))
    fig, ax = plt.subplots(figsize=(6, 4))
    if worst.size:
        ax.step(worst, np.arange(1, worst.size + 1) / worst.size, where="post", label="worst follower")
    ax.axvline(bound_m, color="tab:red", lw=1, ls="--", label=f"bound {bound_m:g} m")
    ax.set_xlabel("worst follower's steady formation error max [m]")
    ax.set_ylabel("share of runs <= x")
    ax.set_ylim(0.0, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / CDF_PNG, dpi=110)
    plt.close(fig)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "scenario", metavar="SCENARIO", help="scenario file (TOML), with an optional [randomize]"
    )
    parser.add_argument("--runs", type=int, required=True, metavar="N", help="number of runs")
    parser.add_argument(
        "--seed",
        type=int,
        default=None,
        metavar="S",
        help="root seed: the runs' seeds come from numpy.random.SeedSequence(S).spawn(N) "
        "(default: the scenario's simulation.seed)",
    )
    parser.add_argument(
        "--set",
        dest="settings",
        action="append",
        type=parse_setting,
        default=[],
        metavar="KEY=V",
        help="a fixed setting of every run, as the sweep's keys (repeatable; randomize.<key> edits "
        "the [randomize] table)",
    )
    parser.add_argument(
        "--out",
        type=output_dir,
        default="runs/montecarlo",
        metavar="DIR",
        help="output directory (default: ./runs/montecarlo)",
    )
    add_executor_arguments(parser, "runs")
    parser.add_argument(
        "--bound",
        type=float,
        default=BOUND_M,
        metavar="M",
        help=f"steady formation error bound [m]: the share of runs within it (default {BOUND_M:g})",
    )
    parser.add_argument(
        "--window",
        type=float,
        default=WINDOW_S,
        metavar="S",
        help=f"transient window after t = 0 and each formation/link event [s] (default {WINDOW_S:g})",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_run_files_argument(parser, "summary")


def main(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    if not getattr(args, "verbose", False):  # N runs' event logs would bury the table (-v shows them)
        logging.getLogger().setLevel(logging.WARNING)
    try:
        result = run_montecarlo(
            args.scenario,
            args.runs,
            args.out,
            seed=args.seed,
            settings=args.settings,
            jobs=args.jobs,
            scheduler=args.scheduler,
            window_s=args.window,
            bound_m=args.bound,
            progress=not args.no_progress and sys.stderr.isatty(),
            run_files=args.run_files,
        )
    except (FileNotFoundError, ValueError, ScenarioError, ExecutorError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out)
    print((out / RESULTS_MD).read_text(encoding="utf-8"), end="")
    print_failures(result.failures)
    print(
        f"wall time: {time.perf_counter() - t0:.1f} s; written: {out / RESULTS_CSV}, {out / RESULTS_MD}, "
        f"{out / BOXPLOTS_PNG}, {out / CDF_PNG}"
    )
    return exit_code(result.failures)
