"""`auv-cosim reproduce [--out DIR]`: run the paper's six scenarios, then the report.

The four case-1 scenarios (one AUV per method) and the two case-2 scenarios (periodic and
event-triggered formation) from ``scenarios/paper/`` run on the study executor
(orchestrator/analysis/executor.py: a local cluster of one worker process per core by default,
``--jobs N``, or ``--scheduler ADDRESS``), each into ``OUT/runs/<scenario>``; a run directory that
holds the completed run of the same resolved scenario is kept, not run again. The report goes to
``OUT/report/index.html`` (its figure groups drawn on the same executor). The command prints the
case-1 table, Table 1 and where the report is.

``--agents processes`` starts every run's agents as processes of their own, which the executor's
daemonic worker processes cannot do: it is refused unless the runs are inline (``--jobs 1``).
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

from orchestrator.analysis.executor import (
    Executor,
    ExecutorError,
    Task,
    add_executor_arguments,
    check_options,
)
from orchestrator.analysis.measures import (
    case1_table,
    formation_error,
    formation_pairs,
    run_windows,
    steady_mask,
    table1,
)
from orchestrator.analysis.report import write_report_runs
from orchestrator.analysis.rundir import load_run
from orchestrator.analysis.study import (
    completed_run,
    exit_code,
    print_failures,
    read_summary,
    run_tasks,
    run_timed,
)
from orchestrator.common import SCENARIOS_DIR, format_number, output_dir
from orchestrator.runtime.scenario import load_scenario

PAPER_SCENARIO_DIR = SCENARIOS_DIR / "paper"
# Longest first, so two workers finish together.
PAPER_SCENARIOS: tuple[str, ...] = (
    "case2_event.toml",
    "case2_periodic.toml",
    "case1_fosmo-fotsmc.toml",
    "case1_fosmo-tsmc.toml",
    "case1_eso-fotsmc.toml",
    "case1_smo-smc.toml",
)


def run_one(scenario_path: str, out_dir: str, agents: str = "inprocess", reuse: bool = False) -> dict:
    """Run one scenario into out_dir (``reuse``: it holds the completed run already); return
    {"scenario", "out_dir", "wall_time_s"} (the run's own wall time, from its summary)."""
    if not reuse:
        run_timed(load_scenario(scenario_path), out_dir, agents)
    return {
        "scenario": scenario_path,
        "out_dir": out_dir,
        "wall_time_s": read_summary(out_dir)["wall_time_s"],
    }


def check_agents(agents: str, inline: bool) -> None:
    """Refuse agent processes unless the runs are inline: Dask's worker processes are daemonic, and
    a daemonic process may not start the agents' processes."""
    if agents != "inprocess" and not inline:
        raise ExecutorError(
            f"--agents {agents}: the study's runs go to Dask worker processes, which are daemonic and "
            f"cannot start agent processes; valid: --agents inprocess, or --jobs 1 (inline, in this "
            f"process) to run each scenario's agents as processes"
        )


def reproduce(
    out_dir: str | Path,
    *,
    agents: str = "inprocess",
    jobs: int | None = None,
    scheduler: str | None = None,
    executor: Executor | None = None,
    scenario_dir: str | Path = PAPER_SCENARIO_DIR,
    scenarios: tuple[str, ...] = PAPER_SCENARIOS,
) -> tuple[list[dict], Path, dict[str, str]]:
    """Run the paper's scenarios and the report, on ``executor`` (else Executor(jobs, scheduler);
    jobs = 1: in this process).

    Returns the per-run results (in ``scenarios`` order; each with its loaded ``run``; a failed
    run is left out), the path of the report's index.html and the failed runs (name -> error).
    """
    out = Path(out_dir)
    scenario_dir = Path(scenario_dir)
    missing = [s for s in scenarios if not (scenario_dir / s).is_file()]
    if missing:
        raise FileNotFoundError(f"{scenario_dir}: missing paper scenario(s) {', '.join(missing)}")
    check_options(jobs, scheduler)
    check_agents(agents, executor.inline if executor is not None else jobs == 1 and scheduler is None)
    if executor is None:
        with Executor(jobs, scheduler, tasks=len(scenarios)) as ex:
            return reproduce(out, agents=agents, executor=ex, scenario_dir=scenario_dir, scenarios=scenarios)
    tasks, skipped = [], 0
    for s in scenarios:
        run_dir = (out / "runs" / Path(s).stem).resolve()
        reuse = completed_run(run_dir, load_scenario(scenario_dir / s))
        skipped += reuse
        tasks.append(
            Task(Path(s).stem, run_one, (str((scenario_dir / s).resolve()), str(run_dir), agents, reuse))
        )
    outcomes = run_tasks(executor, tasks, skipped=skipped, what="scenarios")
    results = [o.value for o in outcomes if o.ok]
    for r in results:
        r["run"] = load_run(r["out_dir"])
    index = write_report_runs([r["run"] for r in results], out / "report", executor=executor)
    return results, index, {o.name: o.error for o in outcomes if not o.ok}


def print_results(results: list[dict], index: Path, wall_s: float) -> None:
    """The one-screen summary: runs, the case-1 table, Table 1 and the report's place."""
    runs = [r["run"] for r in results]
    print("runs:")
    for r, run in zip(results, runs, strict=True):
        state = "completed" if run.completed else f"PARTIAL ({run.summary.get('stopped_reason')})"
        print(f"  {Path(r['scenario']).name:28s} {r['wall_time_s']:7.1f} s  {state}  -> {r['out_dir']}")
    rows = case1_table(runs)
    if rows:
        print("case 1 (best first by position RMSE; then the same after the 10 s start transient):")
        print(f"  {'method':14s} {'RMSE [m]':>10s} {'MAE [m]':>10s} {'RMSE t>=10s':>12s} {'MAE t>=10s':>11s}")
        for row in rows:
            print(
                f"  {row['method']:14s} {format_number(row['position_rmse_m'], '.4f'):>10s} "
                f"{format_number(row['position_mae_m'], '.4f'):>10s} "
                f"{format_number(row.get('rmse_after_transient_m'), '.4f'):>12s} "
                f"{format_number(row.get('mae_after_transient_m'), '.4f'):>11s}"
            )
    for periodic, event in formation_pairs(runs):
        print(f"Table 1 ({event.label} against {periodic.label if periodic else 'T/T_s'}):")
        print(
            f"  {'follower':10s} {'event':>7s} {'periodic':>9s} {'reduction':>10s} {'min dt [s]':>11s} "
            f"{'bound L/chi_min':>16s}"
        )
        for row in table1(periodic, event):
            bound = row["bound_chi_min"]
            print(
                f"  {row['follower']:10s} {row['event_triggered']!s:>7s} {row['periodic']!s:>9s} "
                f"{format_number(None if row['reduction'] is None else 100 * row['reduction'], '.1f'):>9s}% "
                f"{format_number(row['min_inter_event_s'], '.3f'):>11s} "
                f"{'-' if bound is None else int(bound):>16}"
            )
    formation = [run for run in runs if run.kind == "formation"]
    if formation:
        print(
            "formation error per follower [m] (steady: outside 10 s after t = 0 and each formation or link "
            "event):"
        )
        print(
            f"  {'run':16s} {'follower':9s} {'RMSE':>8s} {'max steady':>11s} {'max 120-160 s':>14s} "
            f"{'final':>8s}"
        )
        for run in formation:
            steady = steady_mask(run.time, run_windows(run))
            cut = (run.time >= 120.0) & (run.time < 160.0)
            for f in run.followers:
                e = formation_error(run, f)
                s = run.summary["vehicles"][f]
                print(
                    f"  {run.label:16s} {f:9s} {format_number(s.get('formation_error_rmse_m'), '.3f'):>8s} "
                    f"{format_number(float(e[steady].max()) if steady.any() else None, '.3f'):>11s} "
                    f"{format_number(float(e[cut].max()) if cut.any() else None, '.3f'):>14s} "
                    f"{format_number(s.get('formation_error_final_m'), '.3f'):>8s}"
                )
    print(f"wall time: {wall_s:.1f} s")
    print(f"report: {index}")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--out",
        type=output_dir,
        default="paper-results",
        metavar="DIR",
        help="output directory: runs/ and report/ (default: ./paper-results)",
    )
    parser.add_argument(
        "--agents",
        default="inprocess",
        choices=("inprocess", "processes"),
        help="where the agents run (default: inprocess)",
    )
    add_executor_arguments(parser, "scenarios")


def main(args: argparse.Namespace) -> int:
    start = time.perf_counter()
    if not getattr(args, "verbose", False):  # six runs' event logs would bury the tables (-v shows them)
        logging.getLogger().setLevel(logging.WARNING)
    try:
        results, index, failures = reproduce(
            args.out, agents=args.agents, jobs=args.jobs, scheduler=args.scheduler
        )
    except (FileNotFoundError, ValueError, ExecutorError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print_results(results, index, time.perf_counter() - start)
    print_failures(failures)
    return exit_code(failures)
