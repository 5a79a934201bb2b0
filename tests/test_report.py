"""`auv-cosim report` on small real runs (the master, in-process agents, a few seconds of the paper's
scenarios), and its errors for directories that are not run directories."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import re
import shutil
from pathlib import Path

import pytest

from orchestrator.analysis import measures, report, rundir

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "scenarios" / "paper"
SHORT_STOP_S = 1.0


def _shortened(path: Path, stop_time: float):
    """A paper scenario cut to ``stop_time`` [s] (its later events never fire)."""
    from orchestrator.runtime.scenario import load_scenario

    scenario = load_scenario(path)
    simulation = dataclasses.replace(scenario.simulation, stop_time=stop_time)
    return dataclasses.replace(scenario, simulation=simulation)


@pytest.fixture(scope="module")
def run_dirs(tmp_path_factory) -> dict[str, Path]:
    from orchestrator.runtime.master import run_scenario

    tmp = tmp_path_factory.mktemp("runs")
    out = {}
    for stem in ("case1_fosmo-fotsmc", "case1_smo-smc", "case2_periodic", "case2_event"):
        run_scenario(_shortened(PAPER / f"{stem}.toml", SHORT_STOP_S), agents="inprocess", out_dir=tmp / stem)
        out[stem] = tmp / stem
    return out


@pytest.fixture(scope="module")
def written(run_dirs, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("report")
    return report.write_report(list(run_dirs.values()), out)


def test_kinds_are_read_from_the_run_not_the_name(run_dirs, tmp_path):
    # a formation run under a misleading name is still a formation run, an event-triggered one
    renamed = tmp_path / "case1_not_really"
    shutil.copytree(run_dirs["case2_event"], renamed)
    run = rundir.load_run(renamed)
    assert run.kind == "formation"
    assert run.communication == "event"
    assert len(run.followers) == 3 and run.leader is not None
    periodic = rundir.load_run(run_dirs["case2_periodic"])
    assert periodic.communication == "periodic"
    single = rundir.load_run(run_dirs["case1_smo-smc"])
    assert single.kind == "case1" and single.method(single.vehicles[0]) == "smo-smc"


def test_report_writes_the_figures_and_a_page_that_links_them(written):
    out = written.parent
    pngs = {p.name for p in out.glob("*.png")}
    for name in (
        "case1_track3d.png",
        "case1_position_error.png",
        "case1_rmse_mae.png",
        "case1_velocity_error.png",
        "case1_disturbance.png",
    ):
        assert name in pngs
    for label in ("case2_periodic", "case2_event"):
        for kind in ("track3d", "track_xy", "formation_error", "position_error", "velocity_error"):
            assert f"{label}_{kind}.png" in pngs
    for kind in ("threshold", "trigger_instants", "inter_event"):
        assert f"case2_event_{kind}.png" in pngs
        assert f"case2_periodic_{kind}.png" not in pngs  # event-triggered figures only
    page = written.read_text()
    linked = set(re.findall(r"<img src='([^']+)'", page))
    assert linked == pngs
    for png in pngs:
        assert (out / png).stat().st_size > 5000


def test_table1_numbers_equal_the_summary_counts(run_dirs, written):
    event = json.loads((run_dirs["case2_event"] / "summary.json").read_text())
    periodic = json.loads((run_dirs["case2_periodic"] / "summary.json").read_text())
    runs = {k: rundir.load_run(run_dirs[k]) for k in ("case2_periodic", "case2_event")}
    rows = measures.table1(runs["case2_periodic"], runs["case2_event"])
    followers = [n for n, v in event["vehicles"].items() if v["role"] == "follower"]
    assert [r["follower"] for r in rows] == followers
    page = written.read_text()
    for row in rows:
        n_etc = event["vehicles"][row["follower"]]["broadcasts"]
        n_per = periodic["vehicles"][row["follower"]]["broadcasts"]
        assert row["event_triggered"] == n_etc
        assert row["periodic"] == n_per
        assert row["reduction"] == pytest.approx(1.0 - n_etc / n_per)
        assert f"<td>{n_etc:,}</td>" in page and f"<td>{n_per:,}</td>" in page
    # a periodic run broadcasts every step: its count is the baseline N_per = T / h
    steps = periodic["steps"]
    assert all(periodic["vehicles"][f]["broadcasts"] == steps for f in followers)


def test_case1_table_holds_the_summary_metrics(run_dirs):
    runs = [rundir.load_run(run_dirs[s]) for s in ("case1_smo-smc", "case1_fosmo-fotsmc")]
    rows = measures.case1_table(runs)
    assert {r["method"] for r in rows} == {"smo-smc", "fosmo-fotsmc"}
    for row in rows:
        summary = json.loads((run_dirs[f"case1_{row['method']}"] / "summary.json").read_text())
        (vehicle,) = summary["vehicles"].values()
        assert row["position_rmse_m"] == vehicle["position_rmse_m"]
        assert row["position_mae_m"] == vehicle["position_mae_m"]
    assert rows[0]["position_rmse_m"] <= rows[1]["position_rmse_m"]


def test_formation_error_agrees_with_the_summary(run_dirs):
    import numpy as np

    for name in ("case2_periodic", "case2_event"):
        run = rundir.load_run(run_dirs[name])
        for f in run.followers:
            e = measures.formation_error(run, f)
            assert e.shape == run.time.shape
            expected = run.summary["vehicles"][f]
            assert np.sqrt(np.mean(e**2)) == pytest.approx(expected["formation_error_rmse_m"], rel=1e-9)
            assert float(e[-1]) == pytest.approx(expected["formation_error_final_m"], rel=1e-9)


def test_partial_run_is_reported_as_partial(run_dirs, tmp_path):
    partial = tmp_path / "partial"
    shutil.copytree(run_dirs["case2_event"], partial)
    summary = json.loads((partial / "summary.json").read_text())
    reason = "agent F2 killed at t = 0.50 s; policy 'stop' <x>"
    summary.update(completed=False, stopped_reason=reason, step=50)
    (partial / "summary.json").write_text(json.dumps(summary))
    lines = (partial / "timeseries.csv").read_text().splitlines()
    # a crash can leave a last line cut in the middle: it is dropped, the rows before it are kept
    (partial / "timeseries.csv").write_text("\n".join(lines[:51]) + "\n" + lines[51][:40])
    empty = tmp_path / "stopped_at_step_0"
    shutil.copytree(run_dirs["case1_smo-smc"], empty)
    header = (empty / "timeseries.csv").read_text().splitlines()[0]
    (empty / "timeseries.csv").write_text(header + "\n")
    stopped = json.loads((empty / "summary.json").read_text())
    stopped.update(completed=False, stopped_reason="stopped before its first step", step=0)
    (empty / "summary.json").write_text(json.dumps(stopped))
    assert len(rundir.load_run(partial).time) == 50
    assert len(rundir.load_run(empty).time) == 0
    index = report.write_report([partial, empty], tmp_path / "out")
    page = index.read_text()
    assert "PARTIAL" in page and "agent F2 killed at t = 0.50 s" in page
    assert "policy &#x27;stop&#x27; &lt;x&gt;" in page and "&amp;" not in page  # escaped once, not twice
    assert (tmp_path / "out" / "partial_track_xy.png").is_file()


def test_not_a_run_dir_names_the_missing_file(tmp_path, run_dirs, capsys):
    bad = tmp_path / "not_a_run"
    bad.mkdir()
    shutil.copy(run_dirs["case1_smo-smc"] / "summary.json", bad / "summary.json")
    with pytest.raises(
        rundir.RunDirError,
        match=r"not_a_run: not a run directory: missing scenario.toml, "
        r"timeseries.csv, messages.csv",
    ):
        rundir.load_run(bad)
    parser = argparse.ArgumentParser()
    report.add_arguments(parser)
    assert (
        report.main(
            parser.parse_args([str(run_dirs["case1_smo-smc"]), str(bad), "--out", str(tmp_path / "out")])
        )
        == 2
    )
    assert "missing scenario.toml" in capsys.readouterr().err
    with pytest.raises(rundir.RunDirError, match="not a directory"):
        rundir.load_run(tmp_path / "nowhere")


def test_a_summary_that_is_not_a_run_s_is_named_not_a_traceback(tmp_path, run_dirs, capsys):
    """summary.json valid JSON but not an object, or without the keys every run writes, or with one
    of the wrong type: RunDirError naming the file and what is wrong, and `report` exits 2."""
    good = json.loads((run_dirs["case1_smo-smc"] / "summary.json").read_text())
    cases = {
        "[1, 2]": "is a JSON list, not an object",
        "{}": "lacks completed, step, steps, vehicles",
        json.dumps({**good, "steps": "many"}): "steps = 'many' is not a JSON int",
        json.dumps({**good, "completed": 1}): "completed = 1 is not a JSON bool",
        json.dumps({**good, "vehicles": {"L": 3}}): "vehicles.L is not an object",
    }
    for i, (text, why) in enumerate(cases.items()):
        bad = tmp_path / f"bad{i}"
        shutil.copytree(run_dirs["case1_smo-smc"], bad)
        (bad / "summary.json").write_text(text)
        with pytest.raises(rundir.RunDirError, match=re.escape(f"{bad / 'summary.json'}: {why}")):
            rundir.load_run(bad)
    parser = argparse.ArgumentParser()
    report.add_arguments(parser)
    assert report.main(parser.parse_args([str(bad), "--out", str(tmp_path / "out")])) == 2
    assert "vehicles.L is not an object" in capsys.readouterr().err


def test_steady_mask_excludes_the_transient_windows():
    import numpy as np

    from orchestrator.runtime import metrics

    t = np.arange(0.0, 200.0, 0.5)
    events = [("formation", 100.0), ("link_down", 120.0), ("link_up", 150.0), ("set_parameter", 40.0)]
    mask = measures.steady_mask(t, metrics.transient_windows(events))
    windows = (t < 10) | ((t >= 100) & (t < 110)) | ((t >= 120) & (t < 130)) | ((t >= 150) & (t < 160))
    assert not mask[windows].any()
    assert mask[(t >= 10) & (t < 100)].all() and mask[t >= 160].all()


def test_reproduce_runs_the_scenarios_and_prints_the_tables(tmp_path, capsys):
    import tomllib

    import tomli_w

    from orchestrator.analysis import reproduce

    names = ("case1_smo-smc.toml", "case2_event.toml")
    for name in names:  # the paper's files cut to 0.5 s (their later events dropped)
        doc = tomllib.loads((PAPER / name).read_text())
        doc["simulation"]["stop_time"] = 0.5
        doc.pop("events", None)
        (tmp_path / name).write_text(tomli_w.dumps(doc))
    results, index, failures = reproduce.reproduce(
        tmp_path / "out", jobs=1, scenario_dir=tmp_path, scenarios=names
    )
    assert failures == {}
    assert [Path(r["scenario"]).name for r in results] == list(names)
    assert all(r["run"].completed and r["run"].summary["steps"] == 50 for r in results)
    assert index == tmp_path / "out" / "report" / "index.html" and index.is_file()
    reproduce.print_results(results, index, 1.0)
    printed = capsys.readouterr().out
    assert "smo-smc" in printed and "Table 1" in printed and f"report: {index}" in printed
    with pytest.raises(FileNotFoundError, match="missing paper scenario"):
        reproduce.reproduce(tmp_path / "out2", scenario_dir=tmp_path, scenarios=("case1_nope.toml",))


def test_reproduce_refuses_agent_processes_on_a_cluster(tmp_path, capsys):
    from orchestrator import cli

    code = cli.main(["reproduce", "--agents", "processes", "--jobs", "2", "--out", str(tmp_path / "o")])
    assert code == 2
    err = capsys.readouterr().err
    assert "--agents processes: the study's runs go to Dask worker processes, which are daemonic" in err
    assert "--jobs 1" in err and not (tmp_path / "o").exists()


@pytest.mark.multiprocess
@pytest.mark.timeout(300)
def test_reproduce_on_a_local_cluster_equals_inline_runs_and_report(tmp_path):
    import tomllib

    import tomli_w

    from orchestrator.analysis import reproduce

    names = ("case1_smo-smc.toml", "case2_event.toml")
    for name in names:
        doc = tomllib.loads((PAPER / name).read_text())
        doc["simulation"]["stop_time"] = 0.5
        doc.pop("events", None)
        (tmp_path / name).write_text(tomli_w.dumps(doc))
    for where, jobs in (("inline", 1), ("cluster", 2)):
        _, index, failures = reproduce.reproduce(
            tmp_path / where, jobs=jobs, scenario_dir=tmp_path, scenarios=names
        )
        assert failures == {} and index.is_file()
    for stem in ("case1_smo-smc", "case2_event"):
        for name in ("timeseries.csv", "messages.csv"):
            a = (tmp_path / "inline" / "runs" / stem / name).read_bytes()
            assert a == (tmp_path / "cluster" / "runs" / stem / name).read_bytes()
    inline_pngs = sorted(p.name for p in (tmp_path / "inline" / "report").glob("*.png"))
    assert inline_pngs == sorted(p.name for p in (tmp_path / "cluster" / "report").glob("*.png"))
    assert len(inline_pngs) > 5


def test_the_paper_s_numbers_go_only_beside_the_paper_s_own_case2(tmp_path):
    """A copy of case2_event.toml edited in anything but its seed is a scenario of its own, whatever
    its path: the report sets no paper numbers beside it."""
    import tomllib

    from orchestrator.analysis.measures import is_paper_case2
    from orchestrator.analysis.rundir import Run
    from orchestrator.runtime.scenario import load_scenario

    shipped = ROOT / "scenarios" / "paper" / "case2_event.toml"
    doc = tomllib.loads(load_scenario(shipped).resolved_toml())

    def run(scenario: dict, path: str) -> Run:
        return Run(path=tmp_path, summary={"scenario": path}, scenario=scenario, columns={}, label="r")

    assert is_paper_case2(run(doc, str(shipped)))
    reseeded = {**doc, "simulation": {**doc["simulation"], "seed": 12345}}
    assert is_paper_case2(run(reseeded, "/elsewhere/paper/case2_event.toml"))
    shorter = {**doc, "simulation": {**doc["simulation"], "stop_time": 20.0}}
    assert not is_paper_case2(run(shorter, "/home/me/paper/case2_event.toml"))
    no_events = {k: v for k, v in doc.items() if k != "events"}
    assert not is_paper_case2(run(no_events, str(shipped)))
    assert not is_paper_case2(run(doc, "/home/me/my_case.toml"))


def test_a_timeseries_cut_short_of_its_summary_is_refused(run_dirs, tmp_path):
    """A run's summary.json says how many steps it recorded; a timeseries.csv with fewer rows (a copy
    made while the run wrote it) is not reported as that run."""
    cut = tmp_path / "cut"
    shutil.copytree(run_dirs["case2_event"], cut)
    lines = (cut / "timeseries.csv").read_text().splitlines(keepends=True)
    (cut / "timeseries.csv").write_text("".join(lines[:30]))
    with pytest.raises(
        rundir.RunDirError, match=r"holds 29 whole rows, but summary\.json says the run recorded"
    ):
        rundir.load_run(cut)


def test_a_periodic_run_that_stopped_early_is_no_baseline_for_table_1(run_dirs, tmp_path):
    """A periodic run cut short counts fewer broadcasts than the case's baseline: it is not paired
    (the event run is compared with its own T / h), nor is a partial event run."""
    cut = tmp_path / "periodic_cut"
    shutil.copytree(run_dirs["case2_periodic"], cut)
    summary = json.loads((cut / "summary.json").read_text())
    summary.update(completed=False, stopped_reason="agent L failed", step=summary["step"])
    (cut / "summary.json").write_text(json.dumps(summary))
    event = rundir.load_run(run_dirs["case2_event"])
    whole = rundir.load_run(run_dirs["case2_periodic"])
    ((match, ev),) = measures.formation_pairs([rundir.load_run(cut), event])
    assert match is None and ev is event
    ((match, _),) = measures.formation_pairs([whole, event])
    assert match is whole
    partial_event = dataclasses.replace(event, summary={**event.summary, "completed": False})
    ((match, _),) = measures.formation_pairs([whole, partial_event])
    assert match is None


def test_the_trigger_bound_counts_the_heartbeats_of_max_silence(run_dirs, tmp_path):
    """L_i / chi_min + 1, plus floor(T / max_silence) when the trigger has heartbeats."""
    run = rundir.load_run(run_dirs["case2_event"])
    follower = run.followers[0]
    plain = measures.trigger_bound(run, follower)
    beating = tmp_path / "beats"
    shutil.copytree(run_dirs["case2_event"], beating)
    text = (beating / "scenario.toml").read_text()
    assert text.count('type = "dynamic"') == 3
    (beating / "scenario.toml").write_text(
        text.replace('type = "dynamic"', 'type = "dynamic"\nmax_silence = 0.5')
    )
    beat = rundir.load_run(beating)
    span = float(beat.time[-1] - beat.time[0])
    assert measures.trigger_bound(beat, follower) == pytest.approx(plain + math.floor(span / 0.5))


def test_a_user_s_single_vehicle_runs_get_neither_the_paper_s_figure_numbers_nor_its_ranking(
    run_dirs, tmp_path
):
    """The shortened case-1 runs are scenarios of their own (their stop time differs from the
    paper's): 'Single vehicle' captions without '(paper Fig. N)', no 'The paper ranks'; a run whose
    resolved scenario is the shipped one is the paper's."""
    from orchestrator.runtime.scenario import load_scenario

    runs = [run_dirs["case1_smo-smc"], run_dirs["case1_fosmo-fotsmc"]]
    page = report.write_report(runs, tmp_path / "out").read_text()
    assert "paper Fig" not in page and "The paper ranks" not in page
    assert "Single vehicle: 3D track" in page and "single vehicle (smo-smc)" in page
    assert not measures.is_paper_case1(rundir.load_run(runs[0]))
    shipped = tmp_path / "shipped"
    shutil.copytree(runs[0], shipped)
    (shipped / "scenario.toml").write_text(load_scenario(PAPER / "case1_smo-smc.toml").resolved_toml())
    assert measures.is_paper_case1(rundir.load_run(shipped))
