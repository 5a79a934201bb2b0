"""A study's runs in one long-lived process (a worker that has run other variants before: modules
and compiled code loaded once, the FMU extracted and instantiated per run) give the bytes of the
same run alone in a fresh process; ``--run-files summary`` (montecarlo's default) keeps only what
the study needs and gives the same results as ``all``; its rows resume from ``study_rows.json``."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from orchestrator.analysis import montecarlo, sweep
from orchestrator.analysis.study import ROWS_JSON, read_rows
from tests.test_montecarlo import short_quick

ROOT = Path(__file__).resolve().parent.parent
TIMING_KEYS = ("wall_time_s", "setup_time_s", "realtime_factor")  # summary.json's timed numbers


def untimed(run_dir: Path) -> dict:
    summary = json.loads((run_dir / "summary.json").read_text(encoding="utf-8"))
    return {k: v for k, v in summary.items() if k not in TIMING_KEYS}


def assert_same_run(study_run: Path, alone: Path) -> None:
    """Run the study's run file alone in a fresh process (`auv-cosim run`) into ``alone``; its
    timeseries.csv, messages.csv and scenario.toml are the study run's bytes, its summary.json too
    but for the wall time."""
    cmd = [sys.executable, "-m", "orchestrator.cli", "run", str(study_run.with_suffix(".toml"))]
    cmd += ["--agents", "inprocess", "--out", str(alone), "--no-progress"]
    subprocess.run(cmd, check=True, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    for name in ("timeseries.csv", "messages.csv", "scenario.toml"):
        assert (alone / name).read_bytes() == (study_run / name).read_bytes(), name
    assert untimed(alone) == untimed(study_run)


def test_the_third_run_of_one_process_is_the_run_alone_and_summary_files_give_the_same_results(tmp_path):
    path = short_quick(tmp_path)
    kept = montecarlo.run_montecarlo(path, 3, tmp_path / "all", seed=5, jobs=1, window_s=1.0, run_files="all")
    assert kept.failures == {} and kept.skipped == 0
    # runs 0 and 1 ran in this process before run 2 (as in a study's worker)
    assert_same_run(tmp_path / "all" / "runs" / "run-0002", tmp_path / "alone")
    lean = montecarlo.run_montecarlo(path, 3, tmp_path / "lean", seed=5, jobs=1, window_s=1.0)
    assert [{**r, "wall_time_s": 0} for r in lean.rows] == [{**r, "wall_time_s": 0} for r in kept.rows]
    for name in ("results.csv", "results.md"):
        assert (tmp_path / "lean" / name).read_bytes() == (tmp_path / "all" / name).read_bytes()
    for i in range(3):
        run = tmp_path / "lean" / "runs" / f"run-000{i}"
        assert sorted(p.name for p in run.iterdir()) == ["scenario.toml", ROWS_JSON, "summary.json"]
        same = untimed(tmp_path / "all" / "runs" / f"run-000{i}")
        assert untimed(run) == {**same, "scenario": same["scenario"].replace("/all/", "/lean/")}


def test_summary_runs_resume_from_their_rows_and_run_again_when_the_rows_do_not_apply(tmp_path, capsys):
    path = short_quick(tmp_path)
    out = tmp_path / "mc"
    first = montecarlo.run_montecarlo(path, 2, out, seed=5, jobs=1, window_s=1.0)
    csv_bytes = (out / "results.csv").read_bytes()
    assert read_rows(out / "runs" / "run-0001", sweep.rows_key(1.0, 0.5)) is not None
    again = montecarlo.run_montecarlo(path, 2, out, seed=5, jobs=1, window_s=1.0)
    assert again.skipped == 2 and again.rows == first.rows
    assert (out / "results.csv").read_bytes() == csv_bytes
    # another window: the kept rows do not apply and there is no time series to recompute them
    other = montecarlo.run_montecarlo(path, 2, out, seed=5, jobs=1, window_s=2.0)
    assert other.skipped == 0 and other.failures == {}
    # asking for every file runs again those that lack their time series
    full = montecarlo.run_montecarlo(path, 2, out, seed=5, jobs=1, window_s=1.0, run_files="all")
    assert full.skipped == 0 and (out / "runs" / "run-0000" / "timeseries.csv").is_file()
    assert (out / "results.csv").read_bytes() == csv_bytes
    # and those that have it resume whatever their rows file says
    (out / "runs" / "run-0000" / ROWS_JSON).unlink()
    assert montecarlo.run_montecarlo(path, 2, out, seed=5, jobs=1, window_s=1.0).skipped == 2
    assert (out / "results.csv").read_bytes() == csv_bytes


def test_a_bad_run_files_value_is_refused(tmp_path, capsys):
    from orchestrator import cli

    path = short_quick(tmp_path)
    args = [
        "experiment",
        "montecarlo",
        str(path),
        "--runs",
        "1",
        "--run-files",
        "some",
        "--out",
        str(tmp_path),
    ]
    try:
        cli.main(args)
    except SystemExit as exc:
        assert exc.code == 2
    assert "--run-files" in capsys.readouterr().err
    try:
        montecarlo.run_montecarlo(path, 1, tmp_path, run_files="some", jobs=1)
    except ValueError as exc:
        assert "--run-files 'some' is invalid; valid: summary, all" in str(exc)
    else:
        raise AssertionError("run_files='some' was accepted")


@pytest.mark.multiprocess
@pytest.mark.timeout(300)
def test_a_run_in_a_local_cluster_worker_after_others_is_the_run_alone(tmp_path):
    path = short_quick(tmp_path)
    result = montecarlo.run_montecarlo(
        path, 4, tmp_path / "mc", seed=3, jobs=2, window_s=1.0, run_files="all"
    )
    assert result.failures == {}
    # 4 runs on 2 workers started once: the last runs in a worker that ran others before it
    assert_same_run(tmp_path / "mc" / "runs" / "run-0003", tmp_path / "alone")
