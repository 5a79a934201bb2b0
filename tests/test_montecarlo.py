"""`auv-cosim experiment montecarlo` and the [randomize] table: validation, the documented seeds and
draw order, the variant files (each run re-runnable alone), the percentiles and the share within the
bound, resuming; inline here, and on a LocalCluster in the multiprocess test."""

from __future__ import annotations

import csv
import json
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest

from orchestrator import cli
from orchestrator.analysis import montecarlo
from orchestrator.runtime import randomize
from orchestrator.runtime.checker import Checker
from orchestrator.runtime.expressions import evaluate_expression
from orchestrator.runtime.master import run_scenario
from orchestrator.runtime.scenario import ScenarioError, load_scenario

ROOT = Path(__file__).resolve().parent.parent
QUICK = ROOT / "scenarios" / "examples" / "quick_formation.toml"
STUDY = ROOT / "scenarios" / "studies" / "case2_lossy_montecarlo.toml"
RANDOMIZE = """
[randomize]
loss = [0.0, 0.2]
initial_state = { x = 1.0, y = 1.0, psi = 0.1 }
disturbance_scale = [0.7, 1.3]
disturbance_phase = [0.0, 5.0]
parameters = { M = 0.1 }

[randomize.vehicles.F2]
initial_state = { x = 2.0, z = 0.5 }
disturbance_scale = [1.0, 1.0]
"""


def short_quick(tmp_path: Path, extra: str = RANDOMIZE, stop_time: float = 3.0) -> Path:
    """The quick scenario cut to ``stop_time`` [s], without its events, with ``extra`` appended."""
    text = QUICK.read_text(encoding="utf-8").split("[[events]]")[0] + '[failure]\npolicy = "stop"\n'
    path = tmp_path / "quick_formation.toml"
    path.write_text(text.replace("stop_time = 20.0", f"stop_time = {stop_time}") + extra, encoding="utf-8")
    return path


def test_the_shipped_study_loads_and_is_case2_with_loss_perturbations_and_scaled_disturbances():
    study, paper = load_scenario(STUDY), load_scenario(ROOT / "scenarios" / "paper" / "case2_event.toml")
    assert study.loss == 0.1 and paper.loss == 0.0
    assert study.to_dict() | {"network": None} == paper.to_dict() | {"network": None}
    spec = montecarlo.randomize_spec(STUDY, (), study.names)
    assert spec.loss is None
    for v in spec.vehicles.values():
        assert v.initial_state == {"x": 1.0, "y": 1.0, "psi": 0.1}
        assert v.disturbance_scale == (0.7, 1.3) and v.disturbance_phase is None and v.parameters == {}


@pytest.mark.parametrize(
    "table, fragment",
    [
        (
            "disturbance_scal = [0.7, 1.3]",
            "randomize.disturbance_scal = [0.7, 1.3]: unknown key; did you mean",
        ),
        ("loss = [0.2, 0.1]", r"randomize.loss = \[0.2, 0.1\]: low must be <= high"),
        ("loss = [0.0, 1.0]", r"randomize.loss = \[0.0, 1.0\]: must lie in \[0, 1\)"),
        ("loss = 0.1", "must be a range [low, high] of two finite numbers"),
        ("disturbance_scale = [-0.1, 1.0]", r"must lie in \[0, inf\)"),
        ("initial_state = { x = -1.0 }", r"randomize.initial_state.x = -1.0: must be in \[0.0, inf\)"),
        ("initial_state = { xx = 1.0 }", "randomize.initial_state.xx = 1.0: unknown key; did you mean"),
        ("parameters = { M = 1.0 }", r"randomize.parameters.M = 1.0: must be in \[0.0, 1.0\)"),
        ("vehicles = { F9 = { initial_state = { x = 1.0 } } }", "randomize.vehicles.F9 = "),
        ("vehicles = { F1 = { loss = [0.0, 0.1] } }", "randomize.vehicles.F1.loss = [0.0, 0.1]: unknown key"),
    ],
)
def test_a_bad_randomize_table_is_refused_by_the_loader(tmp_path, table, fragment):
    path = short_quick(tmp_path, f"\n[randomize]\n{table}\n")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert any(fragment in p or re.search(fragment, p) for p in info.value.problems), info.value


def test_draws_follow_the_documented_order_from_the_spawned_children(tmp_path):
    path = short_quick(tmp_path)
    names = ("L", "F1", "F2")
    spec = montecarlo.randomize_spec(path, (), names)
    assert spec.vehicles["F2"].initial_state == {"x": 2.0, "y": 1.0, "psi": 0.1, "z": 0.5}
    assert spec.vehicles["F2"].disturbance_scale == (1.0, 1.0) and spec.vehicles["F1"].disturbance_scale == (
        0.7,
        1.3,
    )
    child = np.random.SeedSequence(7).spawn(3)[2]
    draws = randomize.draw(spec, np.random.default_rng(child))
    rng = np.random.default_rng(child)  # the same child: the documented order by hand
    assert draws.seed == int(rng.integers(0, 2**32))
    assert draws.loss == rng.uniform(0.0, 0.2)
    for name in names:
        v, sigmas = draws.vehicles[name], spec.vehicles[name].initial_state
        states = [s for s in ("x", "y", "z", "theta", "psi", "u", "v", "w", "q", "r") if s in sigmas]
        assert list(v.initial_state) == states
        assert list(v.initial_state.values()) == [rng.normal(0.0, sigmas[s]) for s in states]
        assert v.parameters == {"M": rng.uniform(0.9, 1.1)}
        assert v.disturbance_scale == rng.uniform(*spec.vehicles[name].disturbance_scale)
        assert v.disturbance_phase_s == rng.uniform(0.0, 5.0)


def test_apply_scales_and_shifts_the_disturbances_and_perturbs_states_and_parameters(tmp_path):
    path = short_quick(tmp_path)
    base = load_scenario(path)
    spec = montecarlo.randomize_spec(path, (), base.names)
    draws = randomize.draw(spec, np.random.default_rng(np.random.SeedSequence(1).spawn(1)[0]))
    doc = randomize.apply(base.to_dict(), draws, {n: {"M": 33.68} for n in base.names})
    assert doc["simulation"]["seed"] == draws.seed and doc["network"]["loss"] == draws.loss
    t = np.linspace(0.0, 3.0, 31)
    for entry, vehicle in zip(doc["vehicles"], base.vehicles, strict=True):
        v = draws.vehicles[vehicle.name]
        assert entry["initial_state"]["x"] == vehicle.initial_state.get("x", 0.0) + v.initial_state["x"]
        assert entry["parameters"]["M"] == 33.68 * v.parameters["M"]
        for channel, expr in base.disturbances["all"].items():
            got = evaluate_expression(doc["disturbances"][vehicle.name][channel], t)
            want = v.disturbance_scale * evaluate_expression(expr, t + v.disturbance_phase_s)
            assert np.allclose(got, want, rtol=1e-12, atol=1e-12)
    assert "all" not in doc["disturbances"]


def test_a_disturbance_fmu_cannot_be_scaled():
    draws = randomize.RunDraws(1, None, {"L": randomize.VehicleDraws({}, {}, 1.1, None)})
    doc = {
        "simulation": {},
        "vehicles": [{"name": "L"}],
        "disturbances": {"all": {"fmu": "ocean-disturbance"}},
    }
    with pytest.raises(ValueError, match=r"\[disturbances.all\] is a disturbance FMU"):
        randomize.apply(doc, draws, {})


def test_montecarlo_writes_rerunnable_runs_percentiles_and_the_share_within_bound(tmp_path, capsys):
    path = short_quick(tmp_path)
    out = tmp_path / "mc"
    args = ["experiment", "montecarlo", str(path), "--runs", "3", "--seed", "11", "--jobs", "1"]
    args += ["--window", "1", "--bound", "5", "--out", str(out), "--no-progress"]
    assert cli.main(args) == 0
    printed = capsys.readouterr()
    assert "running 3 runs inline" in printed.err
    with (out / "results.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert tuple(rows[0]) == montecarlo.CSV_COLUMNS
    assert [(r["run"], r["vehicle"]) for r in rows] == [
        (f"run-000{i}", n) for i in range(3) for n in ("L", "F1", "F2")
    ]
    children = np.random.SeedSequence(11).spawn(3)
    for i, child in enumerate(children):  # run i's seed: the first draw of child i
        assert int(rows[3 * i]["seed"]) == int(np.random.default_rng(child).integers(0, 2**32))
        doc = tomllib.loads((out / "runs" / f"run-000{i}.toml").read_text())
        assert doc["simulation"]["seed"] == int(rows[3 * i]["seed"]) and "randomize" not in doc
    md = (out / "results.md").read_text()
    assert md in printed.out and "| F1 | " in md and "| worst follower | " in md
    steady = [float(r["steady_formation_error_max_m"]) for r in rows if r["role"] == "follower"]
    within = sum(
        max(steady[2 * i : 2 * i + 2]) <= 5.0 for i in range(3)
    )  # two followers per run, all runs completed
    assert f"Within bound: {within} of 3 runs" in md
    f1 = [
        s
        for s, r in zip(steady, [r for r in rows if r["role"] == "follower"], strict=True)
        if r["vehicle"] == "F1"
    ]
    assert f"{np.percentile(f1, 50):.3f}" in md.split("| F1 | ")[1].split("\n")[0]
    for png in (montecarlo.BOXPLOTS_PNG, montecarlo.CDF_PNG):
        assert (out / png).stat().st_size > 5000
    info = json.loads((out / "experiment.json").read_text())
    assert info["seeds"] == "numpy.random.SeedSequence(11).spawn(3)" and info["within_bound"]["of"] == 3
    # by default a run directory keeps its summary and rows, not the time series (--run-files all:
    # tests/test_study_reuse.py); any run re-runs alone from its file, to the same summary
    kept = sorted(p.name for p in (out / "runs" / "run-0001").iterdir())
    assert kept == ["scenario.toml", "study_rows.json", "summary.json"]
    run_scenario(load_scenario(out / "runs" / "run-0001.toml"), out_dir=tmp_path / "alone")
    timed = {"wall_time_s": 0, "setup_time_s": 0, "realtime_factor": 0}
    alone, study = (
        json.loads((d / "summary.json").read_text()) for d in (tmp_path / "alone", out / "runs" / "run-0001")
    )
    assert {**alone, **timed} == {**study, **timed}
    # resumed: nothing runs again (the rows read back from study_rows.json), the same results
    csv_bytes = (out / "results.csv").read_bytes()
    assert cli.main(args) == 0
    assert "resuming: 3 of 3 runs skipped" in capsys.readouterr().err
    assert (out / "results.csv").read_bytes() == csv_bytes
    # child i is the same whatever N: a bigger study repeats the smaller one's runs, and resumes them
    bigger = montecarlo.run_montecarlo(path, 4, out, seed=11, jobs=1, window_s=1.0, bound_m=5.0)
    assert bigger.skipped == 3 and (out / "results.csv").read_bytes().startswith(csv_bytes)


def test_set_edits_the_runs_and_the_randomize_table(tmp_path):
    path = short_quick(tmp_path, "")
    settings = [
        montecarlo.parse_setting("randomize.loss=[0.1, 0.1]"),
        montecarlo.parse_setting("network.delay_steps=2"),
    ]
    result = montecarlo.run_montecarlo(path, 1, tmp_path / "mc", settings=settings, jobs=1, window_s=1.0)
    assert {r["loss"] for r in result.rows} == {0.1}
    doc = tomllib.loads((tmp_path / "mc" / "runs" / "run-0000.toml").read_text())
    assert doc["network"] == {"delay_steps": 2, "loss": 0.1}


@pytest.mark.parametrize(
    "extra, fragment",
    [
        (["--runs", "0"], "--runs 0 is invalid; valid: an integer >= 1"),
        (["--runs", "2", "--seed", "-1"], "--seed -1 is invalid"),
        (
            ["--runs", "2", "--set", "randomize.loss=[0.3,0.1]"],
            "randomize.loss = [0.3, 0.1]: low must be <= high",
        ),
    ],
)
def test_bad_montecarlo_options_exit_2(tmp_path, capsys, extra, fragment):
    code = cli.main(
        ["experiment", "montecarlo", str(short_quick(tmp_path)), "--out", str(tmp_path / "o"), *extra]
    )
    assert code == 2
    assert fragment in capsys.readouterr().err


def test_a_set_with_several_values_is_refused_by_the_parser(tmp_path, capsys):
    args = ["experiment", "montecarlo", str(QUICK), "--runs", "2", "--set", "network.loss=0.1,0.2"]
    with pytest.raises(SystemExit) as info:
        cli.main(args)
    assert info.value.code == 2
    assert (
        "--set 'network.loss=0.1,0.2': montecarlo takes one value per key (got 2)" in capsys.readouterr().err
    )


def test_checker_of_randomize_without_a_table_varies_nothing():
    spec = randomize.check_randomize(Checker(Path("x.toml")), {}, ("L", "F1"))
    assert spec.loss is None and all(v == randomize.VehicleRandomize() for v in spec.vehicles.values())


@pytest.mark.multiprocess
@pytest.mark.timeout(300)
def test_a_local_cluster_montecarlo_writes_the_bytes_of_the_inline_one(tmp_path):
    path = short_quick(tmp_path)
    for where, jobs in (("inline", 1), ("cluster", 2)):
        montecarlo.run_montecarlo(path, 4, tmp_path / where, seed=3, jobs=jobs, window_s=1.0)
    inline = (tmp_path / "inline" / "results.csv").read_bytes()
    assert inline == (tmp_path / "cluster" / "results.csv").read_bytes()
    assert (tmp_path / "inline" / "results.md").read_bytes() == (
        tmp_path / "cluster" / "results.md"
    ).read_bytes()


def test_runs_without_a_steady_sample_are_not_counted_as_outside_the_bound():
    def rows(run: str, steady: list, completed: bool = True) -> list[dict]:
        out = [{"run": run, "vehicle": "L", "role": "leader", "completed": completed}]
        for i, e in enumerate(steady):
            out.append(
                {
                    "run": run,
                    "vehicle": f"F{i + 1}",
                    "role": "follower",
                    "completed": completed,
                    "steady_formation_error_max_m": e,
                    "formation_error_rmse_m": 0.1,
                    "broadcasts": 10,
                }
            )
        return out

    table = rows("a", [0.2, 0.3]) + rows("b", [None, None]) + rows("c", [0.9, 0.1]) + rows("d", [0.1, None])
    table += rows("e", [0.1, 0.1], completed=False)
    stats = montecarlo.summarize(table, 0.5)
    assert stats["within_bound"] == {"runs": 1, "of": 3, "share": 1 / 3, "no_steady_samples": 2}
    assert stats["unjudged"] == ["b", "d"] and stats["stopped"] == ["e"]
    md = montecarlo.markdown_report("x.toml", 5, 1, stats, 0.5, 10.0)
    assert "Within bound: 1 of 3 runs (33.3 %)" in md
    assert "Not judged, a follower without a steady sample" in md and "b, d" in md
    every = montecarlo.summarize(rows("b", [None, None]), 0.5)["within_bound"]
    assert every == {"runs": 0, "of": 0, "share": None, "no_steady_samples": 1}
    assert "Within bound: 0 of 0 runs (-)" in montecarlo.markdown_report(
        "x.toml", 1, 1, {**stats, "within_bound": every}, 0.5, 10.0
    )


@pytest.mark.multiprocess
@pytest.mark.timeout(300)
def test_ctrl_c_on_a_cluster_study_writes_the_finished_runs_quietly_and_resumes(tmp_path):
    """Ctrl-C (SIGINT to the terminal's process group: the study and its Dask workers) once runs have
    finished: no worker traceback, exit 130, results.csv / results.md of the finished runs marked
    partial, one line saying how many were not run; the same command then reuses them and completes."""
    import os
    import signal
    import subprocess
    import sys
    import time

    path = short_quick(tmp_path)
    out = tmp_path / "mc"
    cmd = [sys.executable, "-m", "orchestrator.cli", "experiment", "montecarlo", str(path), "--runs", "40"]
    cmd += ["--seed", "5", "--jobs", "2", "--window", "1", "--out", str(out), "--no-progress"]
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True
    )
    try:
        deadline = time.monotonic() + 120
        while len(list(out.glob("runs/*/summary.json"))) < 2:  # the barrier: two runs written
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
            time.sleep(0.05)
        os.killpg(proc.pid, signal.SIGINT)
        stderr = proc.communicate(timeout=120)[1]
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr and "KeyboardInterrupt" not in stderr, stderr
    not_run = int(re.search(r"interrupted \(Ctrl-C\): (\d+) not run", stderr).group(1))
    with (out / "results.csv").open(newline="") as fh:
        finished = {r["run"] for r in csv.DictReader(fh)}
    assert 1 <= len(finished) and len(finished) + not_run == 40
    assert "**Partial:** interrupted (Ctrl-C)" in (out / "results.md").read_text()
    again = subprocess.run([*cmd[:-1]], capture_output=True, text=True, timeout=240)
    assert again.returncode == 0, again.stderr
    skipped = int(re.search(r"resuming: (\d+) of 40 runs skipped", again.stderr).group(1))
    assert len(finished) <= skipped < 40, again.stderr  # every run that had finished (and any written)
    with (out / "results.csv").open(newline="") as fh:
        assert len({r["run"] for r in csv.DictReader(fh)}) == 40


def test_a_scenario_without_randomize_is_warned_that_its_runs_differ_only_by_seed(tmp_path, caplog):
    path = short_quick(tmp_path, extra="", stop_time=1.0)
    with caplog.at_level("WARNING", logger="orchestrator"):
        montecarlo.run_montecarlo(path, 2, tmp_path / "mc", seed=1, jobs=1, window_s=0.5)
    assert any("has no [randomize] table" in r.getMessage() for r in caplog.records)
    caplog.clear()
    with caplog.at_level("WARNING", logger="orchestrator"):
        montecarlo.run_montecarlo(
            short_quick(tmp_path, stop_time=1.0), 2, tmp_path / "mc2", seed=1, jobs=1, window_s=0.5
        )
    assert not any("has no [randomize] table" in r.getMessage() for r in caplog.records)


def test_set_a_trigger_type_and_a_key_of_it_in_either_order(tmp_path):
    """--set agent.follower.trigger.chi=0.3 --set agent.follower.trigger.type=static: the type goes
    first (its table afresh), so chi is kept whatever the order, as in the sweep."""
    from orchestrator.analysis.sweep import parse_set

    path = short_quick(tmp_path)
    for i, order in enumerate((["chi=0.3", "type=static"], ["type=static", "chi=0.3"])):
        settings = [parse_set(f"agent.follower.trigger.{s}") for s in order]
        written, _spec = montecarlo.write_runs(path, 1, 3, settings, tmp_path / f"mc{i}")
        (_name, _file, scenario, _draws) = written[0]
        assert scenario.agent_configs()["F1"]["trigger"] == {"type": "static", "chi": 0.3}, order
