"""A study's fresh run read from the recorder's memory (study.run_or_load) is the Run that
load_run reads back from the run directory, bit for bit: completed runs, runs stopped early, NaN
diagnostics; and the studies' results files are the same as when every run is parsed back."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from orchestrator.analysis import study, sweep
from orchestrator.analysis.rundir import load_run
from orchestrator.runtime.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
QUICK = ROOT / "scenarios" / "examples" / "quick_formation.toml"


def _quick(tmp_path: Path, stop_time: float, extra: str = "") -> Path:
    text = QUICK.read_text(encoding="utf-8").split("[[events]]")[0] + '[failure]\npolicy = "stop"\n' + extra
    path = tmp_path / "quick.toml"
    path.write_text(text.replace("stop_time = 20.0", f"stop_time = {stop_time}"), encoding="utf-8")
    return path


def _bits(a: np.ndarray) -> np.ndarray:
    """The doubles' bit patterns, every NaN as one pattern (repr writes every NaN as 'nan')."""
    a = np.where(np.isnan(a), np.nan, a)
    return np.ascontiguousarray(a, dtype="<f8").view("<u8")


def _assert_same_run(memory, disk) -> None:
    assert list(memory.columns) == list(disk.columns)
    for name in disk.columns:
        m, d = memory.columns[name], disk.columns[name]
        assert m.shape == d.shape, name
        assert np.array_equal(_bits(m), _bits(d)), f"column {name} differs"
    assert memory.summary == disk.summary
    assert memory.scenario == disk.scenario
    assert memory.label == disk.label and memory.path == disk.path
    assert memory.vehicles == disk.vehicles


def test_a_completed_run_from_memory_equals_the_run_read_back(tmp_path):
    scenario = load_scenario(_quick(tmp_path, 2.0))
    out = tmp_path / "run"
    memory = study.run_or_load(scenario, out)
    assert memory.summary["completed"] is True
    assert memory.time.shape == (round(2.0 / scenario.simulation.step),)
    _assert_same_run(memory, load_run(out))
    # and reuse reads the directory (no run): the same Run again
    _assert_same_run(study.run_or_load(scenario, out, reuse=True), load_run(out))


def test_a_run_stopped_early_from_memory_equals_the_run_read_back(tmp_path):
    # agent F2 killed at 0.5 s under the "stop" policy: the run ends there, rows up to the stop only
    extra = '\n[[events]]\ntime = 0.5\nkind = "kill_agent"\nvehicle = "F2"\n'
    scenario = load_scenario(_quick(tmp_path, 2.0, extra))
    out = tmp_path / "run"
    memory = study.run_or_load(scenario, out)
    assert memory.summary["completed"] is False
    assert "F2" in memory.summary["stopped_reason"]
    assert 0 < memory.time.size < round(2.0 / scenario.simulation.step)
    _assert_same_run(memory, load_run(out))


def test_a_sweep_writes_the_same_results_from_memory_as_from_the_files(tmp_path, monkeypatch):
    source = _quick(tmp_path, 1.5)
    axes = [sweep.parse_set("agent.follower.trigger.chi_min=0.2,0.3")]
    first = sweep.run_sweep([source], axes, tmp_path / "a", jobs=1, window_s=0.5)
    assert first.failures == {} and first.skipped == 0

    # the same sweep with every run parsed back from its directory (the way before run_or_load)
    def from_disk(scenario, out_dir, reuse=False, series=True):
        if not reuse:
            study.run_timed(scenario, out_dir, series=series)
        return load_run(out_dir)

    monkeypatch.setattr(sweep, "run_or_load", from_disk)
    second = sweep.run_sweep([source], axes, tmp_path / "b", jobs=1, window_s=0.5)
    assert second.failures == {}
    strip = [{k: v for k, v in r.items() if k not in ("run_dir", "wall_time_s")} for r in first.rows]
    assert strip == [{k: v for k, v in r.items() if k not in ("run_dir", "wall_time_s")} for r in second.rows]
    assert any(r["steady_formation_error_max_m"] is not None for r in first.rows)
