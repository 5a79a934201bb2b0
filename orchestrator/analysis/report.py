"""`auv-cosim report RUN_DIR... [--out DIR]`: the paper's figures and tables from run directories.

Loads the run directories (orchestrator.analysis.rundir), draws the figures
(orchestrator.analysis.figures) and writes one ``index.html`` that links them, with the runs, the
case-1 method table (position RMSE and MAE per method), Table 1 (event-triggered against periodic
broadcasts per follower; orchestrator.analysis.measures) and the formation runs' errors.
"""

from __future__ import annotations

import argparse
import html
import logging
import math
import re
import sys
from collections.abc import Sequence
from pathlib import Path

from orchestrator.analysis.executor import Executor, Task
from orchestrator.analysis.figures import SINGLE, Figure, figures_case1, figures_formation
from orchestrator.analysis.measures import (
    CASE1_TRANSIENT_S,
    PAPER_CASE1_ORDER,
    PAPER_TABLE1,
    TRANSIENT_WINDOW_S,
    case1_table,
    formation_pairs,
    is_paper_case1,
    is_paper_case2,
    number_or_inf,
    run_windows,
    steady_formation_error,
    table1,
)
from orchestrator.analysis.rundir import Run, RunDirError, load_run
from orchestrator.common import output_dir
from orchestrator.runtime.network import outcome_text

log = logging.getLogger(__name__)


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
    """The run's status as plain text (HTML-escaped where it is put on the page)."""
    s = run.summary
    failed = sorted({str(f.get("vehicle")) for f in s.get("failures") or () if isinstance(f, dict)})
    notes = (f", agents failed: {', '.join(failed)}" if failed else "") + (
        f", {len(s['warnings'])} warning(s)" if s.get("warnings") else ""
    )
    if run.completed:
        return "completed" + notes
    return (
        f"PARTIAL: stopped at t = {_fmt(s.get('stop_time'))} s (step {_fmt(s.get('step'))} of "
        f"{_fmt(s.get('steps'))}): {s.get('stopped_reason')}"
        + notes.replace(", ", "; ", 1)  # escaped once, where shown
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
            ("case 1 (" if is_paper_case1(run) else "single vehicle (") + run.method(run.vehicles[0]) + ")"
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
        for warning in run.summary.get("warnings") or ():
            parts.append(f"<p class='partial'>Run {html.escape(run.label)}: {html.escape(str(warning))}</p>")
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


def _case1_section(rows: list[dict], paper: bool) -> str:
    """The single-vehicle table and its ranking; ``paper``: every run is of the paper's case 1, so
    the paper's ranking is set beside it."""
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
    by_mae = sorted(rows, key=lambda r: number_or_inf(r["position_mae_m"]))

    def order(rs: Sequence[dict]) -> str:
        return " &lt; ".join(html.escape(r["method"]) for r in rs)

    ranks = f"Ranking by position RMSE (best first): {order(rows)}. By MAE: {order(by_mae)}."
    if paper:
        ranks += f" The paper ranks {' &lt; '.join(PAPER_CASE1_ORDER)} (fosmo-fotsmc best, smo-smc worst)."
    return f"{table}<p>{ranks}</p>"


def _table1_section(pairs: list[tuple[Run | None, Run]]) -> str:
    parts = []
    for periodic, event in pairs:
        rows = table1(periodic, event)
        against = (
            f"periodic run {periodic.label}" if periodic else "the periodic baseline T/T_s (no periodic run)"
        )
        parts.append(f"<h3>{html.escape(event.label)} against {html.escape(against)}</h3>")
        paper = list(PAPER_TABLE1.values()) if is_paper_case2(event) else []  # the paper's runs only
        headers = [
            "follower",
            "event-triggered",
            "periodic",
            "reduction",
            "min inter-event [s]",
            "mean inter-event [s]",
            "most allowed by chi_min (L_i/chi_min + 1)",
        ]
        table_rows = [
            [
                r["follower"],
                r["event_triggered"],
                r["periodic"],
                _pct(r["reduction"]),
                r["min_inter_event_s"],
                r["mean_inter_event_s"],
                None if r["bound_chi_min"] is None else int(r["bound_chi_min"]),
            ]
            for r in rows
        ]
        if paper:
            headers.append("paper: event / periodic / reduction")
            for i, row in enumerate(table_rows):
                p = paper[i] if i < len(paper) else None
                row.append(f"{p[0]:,} / {p[1]:,} / {100 * p[2]:.1f} %" if p else None)
        parts.append(_table(headers, table_rows))
    return "".join(parts)


def _formation_section(runs: Sequence[Run]) -> str:
    rows = []
    for run in runs:
        for f in run.followers:
            s = run.summary.get("vehicles", {}).get(f, {})
            steady, _when = steady_formation_error(run, f)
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
                outcome_text(net, sent=False),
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
    notes = "".join(
        f"<p>{html.escape(run.label)}: steady = outside {TRANSIENT_WINDOW_S:g} s windows after t = "
        f"{', '.join(f'{t0:g}' for t0, _t1 in run_windows(run))} s (t = 0 and the run's own formation, "
        "link and kill events).</p>"
        for run in runs
    )
    return _table(headers, rows) + notes


def write_report(
    run_dirs: Sequence[str | Path],
    out_dir: str | Path,
    *,
    executor: Executor | None = None,
    equal_aspect: bool = False,
) -> Path:
    """Load the run directories, write the figures and ``index.html`` into out_dir; return its path
    (equal_aspect: the 3-D tracks at true scale)."""
    if not run_dirs:
        raise RunDirError("no run directory given")
    runs = [load_run(p) for p in run_dirs]
    return write_report_runs(runs, out_dir, executor=executor, equal_aspect=equal_aspect)


def _unique_labels(runs: Sequence[Run]) -> None:
    seen: dict[str, int] = {}
    for run in runs:
        base = re.sub(r"[^A-Za-z0-9_.-]+", "_", run.path.resolve().name) or "run"
        n = seen.get(base, 0)
        seen[base] = n + 1
        run.label = base if n == 0 else f"{base}-{n + 1}"


def draw_figure_group(
    kind: str, runs: Sequence[Run | tuple[str, str]], out: str | Path, equal_aspect: bool = False
) -> list[Figure]:
    """One figure group: the case-1 runs together, or one formation run. A run is a loaded Run, or
    (run directory, label) to load here (a worker loads the runs itself rather than receive them)."""
    loaded = []
    for r in runs:
        if not isinstance(r, Run):
            path, label = r
            r = load_run(path)
            r.label = label
        loaded.append(r)
    out = Path(out)
    return figures_case1(loaded, out) if kind == "case1" else figures_formation(loaded[0], out, equal_aspect)


def write_report_runs(
    runs: Sequence[Run], out_dir: str | Path, *, executor: Executor | None = None, equal_aspect: bool = False
) -> Path:
    """As write_report, for runs already loaded (labels are made unique in place).

    executor: draws the figure groups (case 1; each formation run) as its tasks, the runs loaded by
    the workers from their directories; None draws them here.
    """
    _unique_labels(runs)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figures: list[Figure] = []
    sections: dict[str, str] = {}
    case1 = [r for r in runs if r.kind == "case1"]
    formation = [r for r in runs if r.kind == "formation"]
    groups = ([("case1", case1)] if case1 else []) + [("formation", [run]) for run in formation]
    executor = executor or Executor(jobs=1)
    tasks = []
    for kind, group in groups:
        shipped = group if executor.inline else [(str(r.path.resolve()), r.label) for r in group]
        tasks.append(
            Task(
                f"figures {kind} {group[0].label}",
                draw_figure_group,
                (kind, shipped, str(out.resolve()), equal_aspect),
            )
        )
    drawn = executor.run(tasks)
    failed = [f"{o.name}: {o.error}" for o in drawn if not o.ok]
    if failed:
        raise RuntimeError("the report's figures failed: " + "; ".join(failed))
    for outcome in drawn:
        figures += outcome.value
    if case1:
        paper = all(is_paper_case1(r) for r in case1)
        title = ("Case 1: " if paper else SINGLE) + "methods (position RMSE and MAE)"
        sections[title] = _case1_section(case1_table(case1), paper)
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
        type=output_dir,
        default="report",
        metavar="DIR",
        help="output directory for the figures and index.html (default: ./report)",
    )
    parser.add_argument(
        "--equal-aspect", action="store_true", help="draw the 3-D tracks at true scale (depth not stretched)"
    )


def main(args: argparse.Namespace) -> int:
    try:
        index = write_report(args.run_dirs, args.out, equal_aspect=args.equal_aspect)
    except RunDirError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"report: {index}")
    return 0
