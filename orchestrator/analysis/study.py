"""What the studies over many runs share (`experiment sweep`, `experiment mismatch`, `reproduce`):
writing a scenario variant and validating it, running a scenario in this process with its wall
time, the ``--jobs`` option, and the results files (``results.csv``, ``results.md``,
``experiment.json``)."""

from __future__ import annotations

import argparse
import csv
import json
import os
import time
from collections.abc import Sequence
from pathlib import Path

import tomli_w

from orchestrator.runtime.master import RunResult, run_scenario
from orchestrator.runtime.scenario import Scenario, load_scenario

RESULTS_CSV = "results.csv"
RESULTS_MD = "results.md"
EXPERIMENT_JSON = "experiment.json"


def write_variant(path: Path, doc: dict, header: str) -> Scenario:
    """Write the resolved scenario document ``doc`` as TOML to ``path``, after the comment lines
    ``header``, and load it back: the loader's complete validation (ScenarioError on a bad key or
    value) before anything runs."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(header + tomli_w.dumps(doc), encoding="utf-8")
    return load_scenario(path)


def run_timed(scenario: Scenario, out_dir: str | Path, agents: str = "inprocess") -> tuple[RunResult, float]:
    """Run the scenario into out_dir (``agents="inprocess"``: in this process); return its result
    and the wall time [s] of the run."""
    t0 = time.perf_counter()
    result = run_scenario(scenario, agents=agents, out_dir=out_dir)
    return result, time.perf_counter() - t0


def add_jobs_argument(parser: argparse.ArgumentParser, what: str) -> None:
    """``--jobs N``: how many worker processes run the study's ``what`` (e.g. "cases") in parallel."""
    parser.add_argument(
        "--jobs",
        type=int,
        default=min(2, os.cpu_count() or 1),
        metavar="N",
        help=f"worker processes running {what} in parallel (default: 2; 1 = serial)",
    )


def write_results(
    out: Path,
    columns: Sequence[str],
    rows: Sequence[dict],
    markdown: str,
    info: dict,
    *,
    line_end: str = "\n",
) -> None:
    """Write into ``out``: ``results.csv`` (the header ``columns``, then one line per row: floats in
    repr, so they read back bit for bit, a missing value or None empty, lines ended by
    ``line_end``), ``results.md`` (``markdown``) and ``experiment.json`` (``info``, indented)."""
    with (out / RESULTS_CSV).open("w", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh, lineterminator=line_end)
        writer.writerow(columns)
        for row in rows:
            values = (row.get(c) for c in columns)
            writer.writerow(["" if v is None else repr(v) if isinstance(v, float) else v for v in values])
    (out / RESULTS_MD).write_text(markdown, encoding="utf-8")
    (out / EXPERIMENT_JSON).write_text(json.dumps(info, indent=2), encoding="utf-8")
