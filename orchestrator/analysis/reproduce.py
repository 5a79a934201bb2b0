"""`auv-cosim reproduce [--out DIR]`: run the paper's six scenarios, then the report.

The four case-1 scenarios (one AUV per method) and the two case-2 scenarios (periodic and
event-triggered formation) from ``scenarios/paper/`` run in worker processes (``--jobs``, default
2: the runs are independent and CPU-bound), each into ``OUT/runs/<scenario>``; the report goes to
``OUT/report/index.html``. The command prints the case-1 table, Table 1 and where the report is.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from pathlib import Path

from orchestrator.analysis.pool import map_in_order
from orchestrator.common import SCENARIOS_DIR, format_number

log = logging.getLogger(__name__)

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


def run_one(scenario_path: str, out_dir: str, agents: str = "inprocess") -> dict:
    """Run one scenario into out_dir; return {"scenario", "out_dir", "wall_time_s", "summary"}."""
    from orchestrator.runtime.master import run_scenario
    from orchestrator.runtime.scenario import load_scenario

    start = time.perf_counter()
    scenario = load_scenario(scenario_path)
    run_scenario(scenario, agents=agents, out_dir=out_dir)
    wall = time.perf_counter() - start
    summary = json.loads((Path(out_dir) / "summary.json").read_text())
    return {"scenario": scenario_path, "out_dir": out_dir, "wall_time_s": wall, "summary": summary}


def reproduce(
    out_dir: str | Path,
    *,
    agents: str = "inprocess",
    jobs: int = 2,
    scenario_dir: str | Path = PAPER_SCENARIO_DIR,
    scenarios: tuple[str, ...] = PAPER_SCENARIOS,
) -> tuple[list[dict], Path]:
    """Run the paper's scenarios (``jobs`` worker processes; 1 = in this process) and the report.

    Returns the per-run results (in ``scenarios`` order; each with its loaded ``run``) and the path
    of the report's index.html.
    """
    from orchestrator.analysis.report import load_run, write_report_runs

    out = Path(out_dir)
    scenario_dir = Path(scenario_dir)
    missing = [s for s in scenarios if not (scenario_dir / s).is_file()]
    if missing:
        raise FileNotFoundError(f"{scenario_dir}: missing paper scenario(s) {', '.join(missing)}")
    tasks = [(str(scenario_dir / s), str(out / "runs" / Path(s).stem), agents) for s in scenarios]
    results = map_in_order(run_one, tasks, jobs)
    for r in results:
        r["run"] = load_run(r["out_dir"])
    index = write_report_runs([r["run"] for r in results], out / "report", jobs=jobs)
    return results, index


def print_results(results: list[dict], index: Path, wall_s: float) -> None:
    """The one-screen summary: runs, the case-1 table, Table 1 and the report's place."""
    from orchestrator.analysis.report import (
        case1_table,
        formation_error,
        formation_pairs,
        steady_mask,
        table1,
        trigger_bound,
    )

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
            bound = trigger_bound(event, row["follower"])
            print(
                f"  {row['follower']:10s} {row['event_triggered']!s:>7s} {row['periodic']!s:>9s} "
                f"{format_number(None if row['reduction'] is None else 100 * row['reduction'], '.1f'):>9s}% "
                f"{format_number(row['min_inter_event_s'], '.3f'):>11s} "
                f"{'-' if bound is None else int(bound):>16}"
            )
    formation = [run for run in runs if run.kind == "formation"]
    if formation:
        print("formation error per follower [m] (steady: outside 10 s after t = 0, 100, 120, 150 s):")
        print(
            f"  {'run':16s} {'follower':9s} {'RMSE':>8s} {'max steady':>11s} {'max 120-160 s':>14s} "
            f"{'final':>8s}"
        )
        for run in formation:
            steady = steady_mask(run.time)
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
    parser.add_argument(
        "--jobs",
        type=int,
        default=min(2, os.cpu_count() or 1),
        metavar="N",
        help="worker processes running scenarios in parallel (default: 2; 1 = serial)",
    )


def main(args: argparse.Namespace) -> int:
    start = time.perf_counter()
    if not getattr(args, "verbose", False):  # six runs' event logs would bury the tables (-v shows them)
        logging.getLogger().setLevel(logging.WARNING)
    try:
        results, index = reproduce(args.out, agents=args.agents, jobs=args.jobs)
    except (FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print_results(results, index, time.perf_counter() - start)
    return 0
