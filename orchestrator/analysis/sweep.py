"""`auv-cosim experiment sweep`: run scenarios over a grid of settings and tabulate the results.

    auv-cosim experiment sweep scenarios/paper/case2_periodic.toml scenarios/paper/case2_event.toml \\
        --set agent.tracking.overrides.kinematics.o_z=1,2,3 --out runs/sweep

Each ``--set KEY=V1,V2,...`` is one axis of the grid (the runs are the cartesian product of the
axes, for every scenario). KEY is a dotted key of the scenario file:

- ``agent.<key>`` is set in every vehicle's agent table (as the shared ``[agent]`` table would),
  ``agent.leader.<key>`` / ``agent.follower.<key>`` in those of that role's vehicles;
- ``vehicles.<name>.<key>`` in that vehicle's entry (e.g. ``vehicles.F1.initial_state.z``);
- any other key at the top of the document (``simulation.seed``, ``network.loss``, ...).

Values are TOML values (``1.5``, ``true``, ``"soe"``, ``[0.0, 6.0, 5.0]``); a bare word is a string.
Each variant is the scenario's resolved form with the settings applied, written as
``OUT/runs/<scenario>/<variant>.toml`` and validated by the scenario loader (a bad key or value
fails there with the loader's message) before any run starts; it then runs in-process into
``OUT/runs/<scenario>/<variant>/`` on the study executor (orchestrator/analysis/executor.py:
``--jobs``, ``--scheduler``); a variant whose directory holds its completed run is read back, not
run again.

Written to OUT: ``results.csv`` (one row per run and vehicle; floats in repr, they read back bit for
bit), ``results.md`` (the table) and ``experiment.json`` (the grid, wall times). Per vehicle: the
summary's position and formation errors and broadcasts, and the *steady* formation error: its
maximum outside windows of ``--window`` seconds (default 10) after t = 0 and after every formation
change, link event and agent kill of the scenario, with the first and last time it exceeds
``--bound`` (default 0.5 m; the acceptance bound of the paper's case 2).
"""

from __future__ import annotations

import argparse
import hashlib
import itertools
import json
import math
import os
import re
import sys
import time
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from orchestrator.analysis.executor import (
    Executor,
    ExecutorError,
    Task,
    add_executor_arguments,
    check_options,
)
from orchestrator.analysis.measures import formation_error, run_windows, steady_mask
from orchestrator.analysis.rundir import Run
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
    read_rows,
    resumable,
    run_or_load,
    run_tasks,
    write_results,
    write_rows,
    write_variant,
)
from orchestrator.common import format_number, output_dir
from orchestrator.runtime import metrics
from orchestrator.runtime.agent_tables import table_type
from orchestrator.runtime.scenario import ROLES, Scenario, ScenarioError, load_scenario

WINDOW_S = 10.0  # [s] after t = 0 and every event that moves the formation
BOUND_M = 0.5  # [m]
TRANSIENT_EVENTS: tuple[str, ...] = metrics.TRANSIENT_EVENTS
CSV_COLUMNS: tuple[str, ...] = (
    "scenario", "variant", "vehicle", "role", "completed", "stopped_reason", "position_rmse_m",
    "position_mae_m", "formation_error_rmse_m", "steady_formation_error_max_m", "steady_max_time_s",
    "above_bound_from_s", "above_bound_to_s", "broadcasts", "reduction_ratio", "run_dir",
)  # fmt: skip
CSV_LINE_END = "\r\n"  # results.csv ends its lines with CR LF (the csv module's default)


@dataclass(frozen=True)
class Axis:
    """One ``--set`` option: a dotted key and the values it takes."""

    key: str
    values: tuple[Any, ...]


class SetError(argparse.ArgumentTypeError, ValueError):
    """A ``--set`` that does not parse: argparse shows its message as it is (a ValueError for the
    callers that parse a setting themselves)."""


def parse_set(text: str) -> Axis:
    """``KEY=V1,V2,...`` -> Axis; values are TOML values, a bare word is a string."""
    key, sep, values = text.partition("=")
    key = key.strip()
    if not sep or not key or not values.strip():
        raise SetError(
            f"--set {text!r}: expected KEY=V1,V2,... (e.g. agent.tracking.method=smo-smc,fosmo-fotsmc)"
        )
    if not re.fullmatch(r"[A-Za-z0-9_\-]+(\.[A-Za-z0-9_\-]+)*", key):
        raise SetError(f"--set {text!r}: key {key!r} is not a dotted key (letters, digits, _ and -)")
    try:
        parsed = tuple(tomllib.loads(f"v = [{values}]")["v"])
    except tomllib.TOMLDecodeError:
        parsed = tuple(_value(v.strip()) for v in values.split(","))
    if not parsed:
        raise SetError(f"--set {text!r}: no values")
    return Axis(key, parsed)


def _value(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _put(table: dict, path: Sequence[str], value: Any, where: str) -> None:
    for part in path[:-1]:
        nxt = table.setdefault(part, {})
        if not isinstance(nxt, dict):
            raise ValueError(f"--set {where}: '{part}' holds {nxt!r}, not a table")
        table = nxt
    kind = table_type(path[-2], table) if len(path) > 1 else None
    if path[-1] == "type" and kind is not None and kind != value:  # another kind: its own keys, afresh
        table.clear()
    table[path[-1]] = value


def apply_setting(doc: dict, key: str, value: Any) -> None:
    """Set the dotted ``key`` to ``value`` in the resolved scenario document ``doc`` (in place)."""
    path = key.split(".")
    if path[0] == "agent" and len(path) > 2 and path[1] in ROLES:  # agent.follower.trigger.chi_min
        for entry in doc["vehicles"]:
            if entry["role"] == path[1]:
                _put(entry.setdefault("agent", {}), path[2:], value, key)
    elif path[0] == "agent" and len(path) > 1:
        for entry in doc["vehicles"]:
            _put(entry.setdefault("agent", {}), path[1:], value, key)
    elif path[0] == "vehicles":
        names = [v["name"] for v in doc["vehicles"]]
        if len(path) < 3 or path[1] not in names:
            raise ValueError(f"--set {key}: expected vehicles.<name>.<key> with a name in {', '.join(names)}")
        _put(doc["vehicles"][names.index(path[1])], path[2:], value, key)
    else:
        _put(doc, path, value, key)


def apply_settings(doc: dict, settings: Sequence[tuple[str, Any]]) -> None:
    """:func:`apply_setting` for each of ``settings``, a table's ``type`` first (setting another type
    starts its table afresh, so a key of the new type set beside it is kept whatever the order)."""
    for key, value in sorted(settings, key=lambda kv: not kv[0].endswith(".type")):
        apply_setting(doc, key, value)


MAX_VARIANT_NAME = 120
"""A grid point's directory name is at most this long (a longer one ends in a digest of it)."""


def variant_name(settings: Sequence[tuple[str, Any]]) -> str:
    """A directory name for one grid point: 'o_z=3,method=smo-smc' (the keys' last parts, or as many
    parts as tell two keys apart: 'leader.k_ij=1,follower.k_ij=2'); at most MAX_VARIANT_NAME
    characters."""
    keys = [key.split(".") for key, _ in settings]
    parts = []
    for (_key, value), split in zip(settings, keys, strict=True):
        n = 1
        while n < len(split) and any(o[-n:] == split[-n:] for o in keys if o is not split):
            n += 1
        shown = json.dumps(value) if not isinstance(value, str) else value
        parts.append(f"{'.'.join(split[-n:])}={shown}")
    name = re.sub(r"[^A-Za-z0-9_.,=+\-]", "_", ",".join(parts)) or "base"
    if len(name) > MAX_VARIANT_NAME:
        name = name[: MAX_VARIANT_NAME - 17] + "~" + hashlib.sha256(name.encode()).hexdigest()[:16]
    return name


def transient_starts(scenario) -> list[float]:
    """t = 0 and the times of the scenario's events that move the formation (TRANSIENT_EVENTS)."""
    return [t0 for t0, _t1 in metrics.transient_windows([(e.kind, e.time) for e in scenario.events])]


def rows_key(window_s: float, bound_m: float) -> dict:
    """What a run's rows depend on beyond the run (study.write_rows)."""
    return {"window_s": window_s, "bound_m": bound_m}


def run_variant(
    source: str, out_dir: str, window_s: float, bound_m: float, reuse: bool = False, series: bool = True
) -> list[dict]:
    """Run one written variant in this process (``reuse``: its run directory already holds the
    completed run (study.resumable); take its rows, or read it back); one row per vehicle (a fresh
    run's series come from memory, study.run_or_load; ``series=False``: it writes no
    timeseries.csv and messages.csv). The rows are written to the run directory (study.write_rows)."""
    key = rows_key(window_s, bound_m)
    if reuse and (kept := read_rows(out_dir, key)) is not None:
        return [{**row, "run_dir": out_dir} for row in kept]
    scenario = load_scenario(source)
    rows = variant_rows(run_or_load(scenario, out_dir, reuse, series=series), window_s, bound_m)
    write_rows(out_dir, key, [{k: v for k, v in row.items() if k != "run_dir"} for row in rows])
    return [{**row, "run_dir": out_dir} for row in rows]


def variant_rows(run: Run, window_s: float, bound_m: float) -> list[dict]:
    """One row per vehicle of a run: its summary's numbers and the steady formation error."""
    out_dir = str(run.path)
    summary = run.summary
    windows = run_windows(run, window_s)  # the run's own scenario.toml: the rule of summary.json
    mask = steady_mask(run.time, windows)
    rows = []
    for name, vehicle in summary["vehicles"].items():
        row = {
            "vehicle": name,
            "role": vehicle["role"],
            "completed": summary["completed"],
            "stopped_reason": summary["stopped_reason"],
            "position_rmse_m": vehicle["position_rmse_m"],
            "position_mae_m": vehicle["position_mae_m"],
            "formation_error_rmse_m": vehicle.get("formation_error_rmse_m"),
            "steady_formation_error_max_m": None,
            "steady_max_time_s": None,
            "above_bound_from_s": None,
            "above_bound_to_s": None,
            "broadcasts": vehicle["broadcasts"],
            "reduction_ratio": vehicle["reduction_ratio"],
            "run_dir": out_dir,
            "wall_time_s": summary["wall_time_s"],
        }
        e = formation_error(run, name) if vehicle["role"] == "follower" else None
        if e is not None and mask.any():
            row["steady_formation_error_max_m"], row["steady_max_time_s"] = metrics.steady_max(
                run.time, e, windows
            )
            above = run.time[mask & (e > bound_m)]
            if above.size:
                row["above_bound_from_s"], row["above_bound_to_s"] = float(above[0]), float(above[-1])
        rows.append(row)
    return rows


@dataclass(frozen=True)
class Variant:
    """One written variant: its scenario's stem, its name, its file and its loaded scenario."""

    scenario: str
    name: str
    source: Path
    loaded: Scenario

    @property
    def run_dir(self) -> Path:
        return self.source.with_suffix("")


def write_variants(scenarios: Sequence[Path], axes: Sequence[Axis], out: Path) -> list[Variant]:
    """Write every (scenario, grid point) variant and validate it, in scenario then grid order."""
    grid = [
        list(zip((a.key for a in axes), point, strict=True))
        for point in itertools.product(*(a.values for a in axes))
    ]
    named: dict[str, list] = {}
    for settings in grid:
        name = variant_name(settings)
        if name in named:  # e.g. "a b" and "a_b": one directory would overwrite the other
            raise ValueError(
                f"--set: the grid points {named[name]} and {settings} both name the "
                f"run directory {name!r}; give values that differ in letters or digits"
            )
        named[name] = settings
    written = []
    for path in scenarios:
        base = load_scenario(path)
        for name, settings in named.items():
            doc = base.to_dict()
            apply_settings(doc, settings)
            source = out / "runs" / path.stem / f"{name}.toml"
            header = "".join(f"# sweep: {k} = {json.dumps(v)}\n" for k, v in settings)
            loaded = write_variant(
                source, doc, f"# {path.name} with (orchestrator/analysis/sweep.py):\n{header}"
            )
            written.append(Variant(path.stem, name, source, loaded))
    return written


def variant_tasks(
    variants: Sequence[Variant], window_s: float, bound_m: float, series: bool = True
) -> tuple[list[Task], int]:
    """One task per variant (run_variant; reuse when its run directory holds the completed run of
    the same resolved scenario, study.resumable), and how many reuse. Paths are absolute: a worker's
    working directory is its own. series: the runs write timeseries.csv and messages.csv."""
    tasks, skipped = [], 0
    for v in variants:
        reuse = resumable(v.run_dir, v.loaded, rows_key(window_s, bound_m), series)
        skipped += reuse
        args = (str(v.source.resolve()), str(v.run_dir.resolve()), window_s, bound_m, reuse, series)
        tasks.append(Task(f"{v.scenario}/{v.name}", run_variant, args))
    return tasks, skipped


def run_sweep(
    scenarios: Sequence[str | Path],
    axes: Sequence[Axis],
    out_dir: str | Path,
    *,
    jobs: int | None = None,
    scheduler: str | None = None,
    executor: Executor | None = None,
    window_s: float = WINDOW_S,
    bound_m: float = BOUND_M,
    progress: bool = False,
    run_files: str = "all",
) -> StudyResult:
    """Run the grid; write results.csv, results.md, experiment.json into out_dir; return the rows
    (scenario then grid order), the failed variants and how many were resumed. The runs go to
    ``executor``, else to Executor(jobs, scheduler). progress: a progress bar on stderr. run_files:
    what each run directory keeps (study.RUN_FILES)."""
    out = Path(out_dir)
    paths = [Path(s) for s in scenarios]
    for p in paths:
        if not p.is_file():
            raise FileNotFoundError(f"{p}: no such scenario file")
    if len({p.stem for p in paths}) != len(paths):
        raise ValueError(f"scenario file names must differ (their stems name the run directories): {paths}")
    keys = [a.key for a in axes]
    if len(set(keys)) != len(keys):
        raise ValueError(f"--set: a key is given twice: {keys}")
    if not window_s >= 0.0 or not bound_m > 0.0:
        raise ValueError(f"--window = {window_s!r} must be >= 0 and --bound = {bound_m!r} > 0")
    check_options(jobs, scheduler)
    check_run_files(run_files)
    out.mkdir(parents=True, exist_ok=True)
    with open_executor(executor, jobs, scheduler, len(paths) * math.prod(len(a.values) for a in axes)) as ex:
        variants = write_variants(paths, axes, out)
        prebuild([v.loaded for v in variants])
        tasks, skipped = variant_tasks(variants, window_s, bound_m, series=run_files == "all")
        progress_label = "sweep" if progress else None
        outcomes = run_tasks(ex, tasks, progress=progress_label, skipped=skipped, what="variants")
    rows = []
    for v, outcome in zip(variants, outcomes, strict=True):
        for r in outcome.value if outcome.ok else ():
            rows.append(
                {
                    "scenario": v.scenario,
                    "variant": v.name,
                    **r,
                    "run_dir": os.path.relpath(r["run_dir"], out),
                }
            )
    failures = {o.name: o.error for o in outcomes if not o.ok}
    info = {
        "scenarios": [str(p) for p in paths],
        "axes": {a.key: list(a.values) for a in axes},
        "window_s": window_s,
        "bound_m": bound_m,
        "wall_time_s": {f"{r['scenario']}/{r['variant']}": r["wall_time_s"] for r in rows},
        "resumed": skipped,
        "failed": failures,
    }
    markdown = markdown_table(rows, bound_m, window_s) + failures_markdown(failures)
    write_results(out, CSV_COLUMNS, rows, markdown, info, line_end=CSV_LINE_END)
    return StudyResult(rows, failures, skipped)


def markdown_table(rows: Sequence[dict], bound_m: float = BOUND_M, window_s: float = WINDOW_S) -> str:
    head = (
        f"| scenario | variant | vehicle | position RMSE m | formation RMSE m | steady max m (at s) | "
        f"above {bound_m:g} m, s | broadcasts |\n| --- | --- | --- | --- | --- | --- | --- | --- |\n"
    )
    lines = []
    for r in rows:
        if r["role"] != "follower":
            continue
        steady = (
            f"{format_number(r['steady_formation_error_max_m'])} "
            f"({format_number(r['steady_max_time_s'], '.2f')})"
            if r["steady_formation_error_max_m"] is not None
            else "-"
        )
        if r["above_bound_from_s"] is not None:
            above = f"{r['above_bound_from_s']:.2f}-{r['above_bound_to_s']:.2f}"
        else:  # "none" only where there was a steady sample to judge
            above = "none" if r["steady_formation_error_max_m"] is not None else "not judged"
        status = "" if r["completed"] else f" (stopped: {r['stopped_reason']})"
        lines.append(
            f"| {r['scenario']} | {r['variant']}{status} | {r['vehicle']} | "
            f"{format_number(r['position_rmse_m'])} | {format_number(r['formation_error_rmse_m'])} | "
            f"{steady} | {above} | "
            f"{r['broadcasts']} |"
        )
    note = (
        f"\nSteady: outside {window_s:g} s after t = 0 and after every formation change, link event "
        f'and agent kill. Followers only (the leader has no formation error). "not judged": no steady '
        f"sample (the run is shorter than its windows, or stopped inside them).\n"
    )
    return head + "\n".join(lines) + "\n" + note


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenarios", nargs="+", metavar="SCENARIO", help="scenario files (TOML)")
    parser.add_argument(
        "--set",
        dest="axes",
        action="append",
        type=parse_set,
        default=[],
        metavar="KEY=V1,V2",
        help="one axis of the grid: a dotted scenario key and its values (repeatable); "
        "agent.<key> sets every vehicle's agent table, agent.follower.<key> the "
        "followers', vehicles.<name>.<key> one vehicle",
    )
    parser.add_argument(
        "--out",
        type=output_dir,
        default="runs/sweep",
        metavar="DIR",
        help="output directory: results.csv, results.md, runs/ (default: ./runs/sweep)",
    )
    add_executor_arguments(parser, "variants")
    parser.add_argument(
        "--window",
        type=float,
        default=WINDOW_S,
        metavar="S",
        help=f"transient window after t = 0 and each formation/link event [s] (default {WINDOW_S:g})",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument(
        "--bound",
        type=float,
        default=BOUND_M,
        metavar="M",
        help=f"steady formation error bound [m] reported against (default {BOUND_M:g})",
    )
    add_run_files_argument(parser, "all")


def main(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    try:
        result = run_sweep(
            args.scenarios,
            args.axes,
            args.out,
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
    stopped = sorted({f"{r['scenario']}/{r['variant']}" for r in result.rows if not r["completed"]})
    if stopped:
        print(f"stopped early (partial results): {', '.join(stopped)}")
    print_failures(result.failures)
    print(f"wall time: {time.perf_counter() - t0:.1f} s; written: {out / RESULTS_CSV}, {out / RESULTS_MD}")
    return exit_code(result.failures, stopped)
