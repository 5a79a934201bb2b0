"""What the studies over many runs share (`experiment sweep`, `experiment mismatch`,
`experiment montecarlo`, `reproduce`): writing a scenario variant and validating it, running a
scenario in this process with its wall time, telling a run directory that already holds the
variant's completed run (resuming a study), the plant's nominal coefficients, and the results files
(``results.csv``, ``results.md``, ``experiment.json``).

What a study writes per run (``--run-files``, :data:`RUN_FILES`): ``all`` is the run directory of
`auv-cosim run` (timeseries.csv, messages.csv, scenario.toml, summary.json); ``summary`` leaves out
the two CSV files (no writer process, no message log formatted: the time series stay in memory, where
the study reads them), so each run costs less CPU. Either way the run also writes its rows
(``study_rows.json``), from which a resumed study reads them back."""

from __future__ import annotations

import argparse
import contextlib
import csv
import hashlib
import json
import sys
import time
import tomllib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import tomli_w

from orchestrator.analysis.executor import Executor, Outcome, Task
from orchestrator.analysis.rundir import Run, load_run
from orchestrator.runtime.master import RunResult, run_scenario
from orchestrator.runtime.recorder import SCENARIO, SUMMARY, TIMESERIES
from orchestrator.runtime.scenario import Scenario, ScenarioError, load_scenario

RESULTS_CSV = "results.csv"
RESULTS_MD = "results.md"
EXPERIMENT_JSON = "experiment.json"
ROWS_JSON = "study_rows.json"  # a run's rows, as the study computed them
RUN_FILES: tuple[str, ...] = ("summary", "all")  # --run-files: what each run directory keeps
INTERRUPTED = "interrupted (Ctrl-C)"  # the start of a run's stopped_reason after Ctrl-C (master.py)


def write_variant(path: Path, doc: dict, header: str) -> Scenario:
    """Write the resolved scenario document ``doc`` as TOML to ``path``, after the comment lines
    ``header``, and load it back: the loader's complete validation (ScenarioError on a bad key or
    value) before anything runs."""
    made = [d for d in (path.parent, path.parent.parent) if not d.exists()]  # made here: removable
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(header + tomli_w.dumps(doc), encoding="utf-8")
    try:
        return load_scenario(path)
    except ScenarioError as exc:  # the study's settings made a scenario that does not load
        path.unlink(missing_ok=True)  # nothing refused is left behind
        for parent in made:
            with contextlib.suppress(OSError):
                parent.rmdir()  # only where it is empty
        what = f"variant {path.stem!r} ({header_text(header)}; not kept)"
        raise ScenarioError([line.replace(str(path), what, 1) for line in exc.problems]) from None


def header_text(header: str, limit: int = 300) -> str:
    """A variant's header comment (what it is made of: the scenario, the study's settings) in one
    line, cut to ``limit`` characters."""
    text = "; ".join(line.lstrip("#").strip().rstrip(":") for line in header.splitlines() if line.strip("# "))
    return text if len(text) <= limit else text[: limit - 3] + "..."


def run_timed(
    scenario: Scenario, out_dir: str | Path, agents: str = "inprocess", *, series: bool = True
) -> tuple[RunResult, float]:
    """Run the scenario into out_dir (``agents="inprocess"``: in this process; ``series=False``: no
    timeseries.csv and messages.csv); return its result and the wall time [s] of the run. A run
    stopped by Ctrl-C raises KeyboardInterrupt here (the master records it and returns), so that an
    inline study stops too."""
    t0 = time.perf_counter()
    result = run_scenario(scenario, agents=agents, out_dir=out_dir, series_files=series)
    if not result.completed and result.stopped_reason.startswith(INTERRUPTED):
        raise KeyboardInterrupt(result.stopped_reason)
    return result, time.perf_counter() - t0


def run_or_load(scenario: Scenario, out_dir: str | Path, reuse: bool = False, *, series: bool = True) -> Run:
    """The Run of ``scenario`` in ``out_dir``: run here in this process (``reuse``: the directory
    already holds the completed run: read it back with load_run; ``series=False``: the fresh run
    writes no timeseries.csv and messages.csv). A fresh run's time series come from the recorder's
    memory, not from parsing timeseries.csv back (about as long as the run itself): the same values
    bit for bit (the file holds their repr), the same Run as load_run's."""
    if reuse:
        return load_run(out_dir)
    result, _ = run_timed(scenario, out_dir, series=series)
    path = Path(out_dir)
    return Run(
        path=path,
        summary=read_summary(path),
        scenario=tomllib.loads((path / SCENARIO).read_text()),
        columns=result.timeseries,
        label=path.name,
    )


def digest(text: str) -> str:
    """SHA-256 (hex) of a text's UTF-8 bytes."""
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def completed_run(run_dir: str | Path, scenario: Scenario) -> bool:
    """Whether ``run_dir`` holds a completed run of ``scenario``: a summary.json that says
    ``completed = true``, and a scenario.toml whose hash is that of the scenario's resolved TOML
    (what the run wrote; a changed variant, seed or default makes it differ)."""
    run_dir = Path(run_dir)
    try:
        summary = json.loads((run_dir / SUMMARY).read_text(encoding="utf-8"))
        written = (run_dir / SCENARIO).read_text(encoding="utf-8")
    except (OSError, ValueError):
        return False
    return summary.get("completed") is True and digest(written) == digest(scenario.resolved_toml())


def write_rows(run_dir: str | Path, key: dict, rows: Sequence[dict]) -> None:
    """The run's study rows into ``run_dir/study_rows.json`` under ``key`` (what they depend on
    beyond the run, e.g. the window and bound); floats in repr, so they read back bit for bit."""
    path = Path(run_dir) / ROWS_JSON
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps({"key": key, "rows": list(rows)}, indent=1) + "\n", encoding="utf-8")
    tmp.replace(path)


def read_rows(run_dir: str | Path, key: dict) -> list[dict] | None:
    """The rows :func:`write_rows` wrote under the same ``key``; None when there are none (no file,
    another key, an unreadable file)."""
    try:
        doc = json.loads((Path(run_dir) / ROWS_JSON).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(doc, dict) or doc.get("key") != key or not isinstance(doc.get("rows"), list):
        return None
    return doc["rows"]


def resumable(run_dir: str | Path, scenario: Scenario, key: dict, series: bool) -> bool:
    """Whether a study can take ``run_dir``'s run instead of running ``scenario`` again: a completed
    run of it (:func:`completed_run`) with its rows under ``key`` or its timeseries.csv to compute
    them from, and the timeseries.csv when the study keeps every file (``series``)."""
    if not completed_run(run_dir, scenario):
        return False
    has_series = (Path(run_dir) / TIMESERIES).is_file()
    return (has_series or not series) and (has_series or read_rows(run_dir, key) is not None)


def read_summary(run_dir: str | Path) -> dict:
    """A run directory's summary.json (the numbers every study reads back, fresh run or resumed)."""
    return json.loads((Path(run_dir) / SUMMARY).read_text(encoding="utf-8"))


@dataclass
class StudyResult:
    """A study's rows (in the fixed order of its variants), the variants that failed (name ->
    error; their rows are missing) and how many variants were skipped as already done."""

    rows: list[dict]
    failures: dict[str, str] = field(default_factory=dict)
    skipped: int = 0


def prebuild(scenarios: Sequence[Scenario]) -> None:
    """Build the builtin FMUs the scenarios use (plants and disturbance sources) here, once, before
    any worker needs them."""
    for scenario in scenarios:
        for vehicle in scenario.vehicles:
            vehicle.plant_files()
        for source in scenario.disturbance_fmus.values():
            source.fmu_file()


def announce(executor: Executor, n_tasks: int, skipped: int = 0, what: str = "runs") -> None:
    """One line on stderr: how many runs go where, and how many were skipped (resumed)."""
    if skipped:
        print(
            f"resuming: {skipped} of {n_tasks} {what} skipped (their run directories hold completed "
            f"runs of the same resolved scenario; their results are read back)",
            file=sys.stderr,
        )
    print(f"running {n_tasks - skipped} {what} {executor.description}", file=sys.stderr, flush=True)


@contextlib.contextmanager
def open_executor(
    executor: Executor | None, jobs: int | None, scheduler: str | None, tasks: int
) -> Iterator[Executor]:
    """``executor`` when given (left open), else an Executor(jobs, scheduler) for ``tasks`` tasks,
    opened here (a LocalCluster starts in the background while the study writes its variants) and
    closed on the way out."""
    if executor is not None:
        yield executor
        return
    with Executor(jobs, scheduler, tasks=tasks) as ex:
        yield ex


def run_tasks(
    executor: Executor,
    tasks: Sequence[Task],
    *,
    progress: str | None = None,
    skipped: int = 0,
    what: str = "runs",
) -> list[Outcome]:
    """Every task's Outcome in task order, once the executor is ready (announced on stderr). Ctrl-C
    while they run: the tasks that had finished keep their outcomes, the others get NOT_RUN as their
    error (the study writes its table of the finished ones; ``exit_code`` then says 130)."""
    executor.wait_ready()
    announce(executor, len(tasks), skipped, what)
    try:
        return executor.run(tasks, progress=progress)
    except KeyboardInterrupt:
        finished = list(executor.finished) + [None] * (len(tasks) - len(executor.finished))
        return [
            o if o is not None else Outcome(t.name, error=NOT_RUN)
            for t, o in zip(tasks, finished, strict=True)
        ]


NOT_RUN = "not run: the study was interrupted (Ctrl-C)"
"""The error of a task that had not finished when the study was interrupted."""


def _split(failures: dict[str, str]) -> tuple[dict[str, str], list[str]]:
    """(the failures proper, the names of the tasks not run)."""
    return {n: e for n, e in failures.items() if e != NOT_RUN}, [
        n for n, e in failures.items() if e == NOT_RUN
    ]


def interrupted_text(failures: dict[str, str]) -> str | None:
    """One line for the tasks an interrupted study did not run, or None."""
    _, not_run = _split(failures)
    if not not_run:
        return None
    shown = ", ".join(not_run[:3]) + (", ..." if len(not_run) > 3 else "")
    return (
        f"interrupted (Ctrl-C): {len(not_run)} not run ({shown}); "
        "the table holds the ones that finished; rerun the same command to resume (finished runs are reused)"
    )


def print_failures(failures: dict[str, str]) -> None:
    """Print every failed variant (name: error) on stderr, and one line for those not run."""
    proper, _ = _split(failures)
    for name, error in proper.items():
        print(f"failed: {name}: {error}", file=sys.stderr)
    if interrupted_text(failures):
        print(interrupted_text(failures), file=sys.stderr)


def exit_code(failures: dict[str, str], stopped: bool = False) -> int:
    """A study verb's exit code: 130 when interrupted, 1 when a variant failed or stopped, else 0."""
    if interrupted_text(failures):
        return 130
    return 1 if stopped or failures else 0


def failures_markdown(failures: dict[str, str]) -> str:
    """The failed variants under a table (nothing when none failed); those not run in one line."""
    proper, _ = _split(failures)
    text = "".join(f"- {name}: {error}\n" for name, error in proper.items())
    note = interrupted_text(failures)
    return ("\nFailed (no rows):\n\n" + text if text else "") + (f"\n**Partial:** {note}\n" if note else "")


def write_csv(path: Path, columns: Sequence[str], rows: Sequence[dict], *, line_end: str = "\n") -> None:
    """A CSV file: the header ``columns``, then one line per row (floats in repr, so they read back
    bit for bit; a missing value or None empty; lines ended by ``line_end``)."""
    with path.open("w", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh, lineterminator=line_end)
        writer.writerow(columns)
        for row in rows:
            values = (row.get(c) for c in columns)
            writer.writerow(["" if v is None else repr(v) if isinstance(v, float) else v for v in values])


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
    write_csv(out / RESULTS_CSV, columns, rows, line_end=line_end)
    (out / RESULTS_MD).write_text(markdown, encoding="utf-8")
    (out / EXPERIMENT_JSON).write_text(json.dumps(info, indent=2), encoding="utf-8")


def check_run_files(run_files: str) -> None:
    """ValueError naming the bad --run-files value and the valid ones."""
    if run_files not in RUN_FILES:
        raise ValueError(f"--run-files {run_files!r} is invalid; valid: {', '.join(RUN_FILES)}")


def add_run_files_argument(parser: argparse.ArgumentParser, default: str) -> None:
    """``--run-files summary|all``: what each run directory of the study keeps."""
    parser.add_argument(
        "--run-files",
        choices=RUN_FILES,
        default=default,
        help="what each run directory keeps: 'summary' = scenario.toml, summary.json and the run's "
        "rows (study_rows.json), the time series only in memory (less CPU per run; re-run a run "
        "file alone with `auv-cosim run` for its time series); 'all' = also timeseries.csv and "
        f"messages.csv (default: {default})",
    )
