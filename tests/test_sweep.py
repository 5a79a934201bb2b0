"""`auv-cosim experiment sweep`: grid parsing, settings, and a real (short) grid of runs."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import pytest

from orchestrator import cli
from orchestrator.analysis import study, sweep
from orchestrator.runtime.master import run_scenario
from orchestrator.runtime.scenario import ScenarioError, load_scenario

ROOT = Path(__file__).resolve().parent.parent
QUICK = ROOT / "scenarios" / "examples" / "quick_formation.toml"


@pytest.mark.parametrize(
    "text, key, values",
    [
        (
            "agent.tracking.overrides.kinematics.o_z=1,2.5,3",
            "agent.tracking.overrides.kinematics.o_z",
            (1, 2.5, 3),
        ),
        ("agent.tracking.method=smo-smc,fosmo-fotsmc", "agent.tracking.method", ("smo-smc", "fosmo-fotsmc")),
        ('agent.tracking.fractional_method="gl","soe"', "agent.tracking.fractional_method", ("gl", "soe")),
        ("vehicles.F1.initial_state.z=[1.0]", "vehicles.F1.initial_state.z", ([1.0],)),
        ("network.loss = 0.0, 0.1", "network.loss", (0.0, 0.1)),
        ("agent.tracking.compensation=true,false", "agent.tracking.compensation", (True, False)),
    ],
)
def test_parse_set(text, key, values):
    axis = sweep.parse_set(text)
    assert axis.key == key and axis.values == values


@pytest.mark.parametrize(
    "text, fragment",
    [
        ("o_z", "expected KEY=V1,V2"),
        ("=1,2", "expected KEY=V1,V2"),
        ("a.b=", "expected KEY=V1,V2"),
        ("a..b=1", "is not a dotted key"),
        ("a b=1", "is not a dotted key"),
    ],
)
def test_parse_set_errors(text, fragment, capsys):
    with pytest.raises(ValueError, match=fragment):
        sweep.parse_set(text)
    with pytest.raises(SystemExit):  # the command line shows the same message, not argparse's own
        cli.main(["experiment", "sweep", str(QUICK), "--set", text])
    assert fragment in capsys.readouterr().err


def test_apply_setting_targets():
    doc = load_scenario(QUICK).to_dict()
    sweep.apply_setting(doc, "agent.tracking.overrides.kinematics.o_z", 2.0)
    assert all(v["agent"]["tracking"]["overrides"]["kinematics"]["o_z"] == 2.0 for v in doc["vehicles"])
    sweep.apply_setting(doc, "vehicles.F1.initial_state.z", 4.0)
    by_name = {v["name"]: v for v in doc["vehicles"]}
    assert by_name["F1"]["initial_state"]["z"] == 4.0 and by_name["F2"]["initial_state"].get("z", 0.0) != 4.0
    sweep.apply_setting(doc, "agent.follower.trigger.chi_min", 0.3)
    assert [v["agent"].get("trigger", {}).get("chi_min") for v in doc["vehicles"]] == [None, 0.3, 0.3]
    sweep.apply_setting(doc, "simulation.seed", 7)
    assert doc["simulation"]["seed"] == 7
    with pytest.raises(ValueError, match=r"vehicles\.<name>\.<key> with a name in L, F1, F2"):
        sweep.apply_setting(doc, "vehicles.F9.initial_state.z", 1.0)
    with pytest.raises(ValueError, match=r"'stop_time' holds 20\.0, not a table"):
        sweep.apply_setting(doc, "simulation.stop_time.x", 1.0)


def test_variant_name_is_a_safe_directory_name():
    name = sweep.variant_name([("a.b.o_z", 3.0), ("agent.tracking.method", "smo-smc")])
    assert name == "o_z=3.0,method=smo-smc"
    assert sweep.variant_name([("x.offsets", [0.0, -6.0, 5.0])]) == "offsets=_0.0,_-6.0,_5.0_"
    assert sweep.variant_name([]) == "base"


def test_transient_starts_are_t0_and_the_formation_moving_events():
    case2 = load_scenario(ROOT / "scenarios" / "paper" / "case2_event.toml")
    assert sweep.transient_starts(case2) == [0.0, 100.0, 120.0, 150.0]
    quick = load_scenario(QUICK)
    assert sweep.transient_starts(quick) == [0.0, 8.0, 12.0]


def test_grid_points_that_would_share_a_directory_are_refused(tmp_path):
    axes = [sweep.parse_set('agent.tracking.method="a b","a_b"')]
    with pytest.raises(ValueError, match="both name the run directory 'method=a_b'"):
        sweep.run_sweep([QUICK], axes, tmp_path / "out", jobs=1)


def test_a_bad_value_fails_in_the_loader_before_any_run(tmp_path):
    axes = [sweep.parse_set("agent.tracking.overrides.kinematics.o_z=1,-2")]
    with pytest.raises(ScenarioError, match=r"o_z' = -2\.0 must be >= 0"):
        sweep.run_sweep([QUICK], axes, tmp_path / "out", jobs=1)
    assert not list((tmp_path / "out").rglob("summary.json"))  # nothing ran


def test_sweep_runs_the_grid_and_a_variant_equals_the_direct_run(tmp_path):
    """Two short variants of the quick scenario; the one that sets the scenario's own value gives the
    very bytes of running the scenario directly."""
    axes = [
        sweep.parse_set("simulation.stop_time=13.0"),
        sweep.parse_set("agent.tracking.method=fosmo-fotsmc,smo-smc"),
    ]
    out = tmp_path / "sweep"
    rows = sweep.run_sweep([QUICK], axes, out, jobs=1, window_s=2.0).rows  # steady: 2-8 s, 10-12 s
    assert [(r["variant"], r["vehicle"]) for r in rows] == [
        (v, n)
        for v in ("stop_time=13.0,method=fosmo-fotsmc", "stop_time=13.0,method=smo-smc")
        for n in ("L", "F1", "F2")
    ]
    assert all(r["completed"] for r in rows)
    with (out / "results.csv").open(newline="") as fh:
        table = list(csv.DictReader(fh))
    assert len(table) == len(rows) and tuple(table[0]) == sweep.CSV_COLUMNS
    assert float(table[1]["position_rmse_m"]) == rows[1]["position_rmse_m"]  # repr: read back bit for bit
    followers = [r for r in rows if r["role"] == "follower"]
    assert all(math.isfinite(r["steady_formation_error_max_m"]) for r in followers)
    assert next(r for r in rows if r["role"] == "leader")["steady_formation_error_max_m"] is None
    info = json.loads((out / "experiment.json").read_text())
    assert info["axes"]["agent.tracking.method"] == ["fosmo-fotsmc", "smo-smc"]
    assert "| quick_formation | stop_time=13.0,method=smo-smc | F1 |" in (out / "results.md").read_text()
    # the fosmo-fotsmc variant is the scenario itself but for the stop time: run that directly
    text = QUICK.read_text(encoding="utf-8")
    assert "stop_time = 20.0" in text
    source = tmp_path / "quick_13s.toml"
    source.write_text(text.replace("stop_time = 20.0", "stop_time = 13.0"), encoding="utf-8")
    direct_out = tmp_path / "direct"
    run_scenario(load_scenario(source), out_dir=direct_out)
    variant_out = out / "runs" / "quick_formation" / "stop_time=13.0,method=fosmo-fotsmc"
    for name in ("timeseries.csv", "messages.csv"):
        assert (direct_out / name).read_bytes() == (variant_out / name).read_bytes(), name


def test_cli_sweep_reports_errors_with_exit_2(tmp_path, capsys):
    code = cli.main(["experiment", "sweep", str(tmp_path / "missing.toml"), "--out", str(tmp_path / "o")])
    assert code == 2
    assert "missing.toml: no such scenario file" in capsys.readouterr().err


def _short_quick(tmp_path: Path, stop_time: float = 3.0) -> Path:
    """The quick scenario cut to ``stop_time`` [s], without its events (they lie later)."""
    text = QUICK.read_text(encoding="utf-8").split("[[events]]")[0] + '[failure]\npolicy = "stop"\n'
    path = tmp_path / "quick_formation.toml"
    path.write_text(text.replace("stop_time = 20.0", f"stop_time = {stop_time}"), encoding="utf-8")
    return path


def test_a_rerun_skips_the_completed_variants_and_writes_the_same_results(tmp_path, capsys):
    source = _short_quick(tmp_path)
    axes = [sweep.parse_set("agent.follower.trigger.chi_min=0.2,0.3")]
    out = tmp_path / "out"
    first = sweep.run_sweep([source], axes, out, jobs=1, window_s=1.0)
    assert first.skipped == 0 and first.failures == {}
    csv_bytes = (out / "results.csv").read_bytes()
    run_dir = out / "runs" / "quick_formation" / "chi_min=0.2"
    stamp = (run_dir / "timeseries.csv").stat().st_mtime_ns
    capsys.readouterr()
    again = sweep.run_sweep([source], axes, out, jobs=1, window_s=1.0)
    assert again.skipped == 2 and again.rows == first.rows
    assert "resuming: 2 of 2 variants skipped" in capsys.readouterr().err
    assert (out / "results.csv").read_bytes() == csv_bytes
    assert (run_dir / "timeseries.csv").stat().st_mtime_ns == stamp  # not run again
    # a run directory whose scenario.toml differs from the variant's resolved TOML runs again
    written = run_dir / "scenario.toml"
    written.write_text(written.read_text(encoding="utf-8").replace("chi_min = 0.2", "chi_min = 0.21"))
    third = sweep.run_sweep([source], axes, out, jobs=1, window_s=1.0)
    assert third.skipped == 1 and (out / "results.csv").read_bytes() == csv_bytes
    # so does one that did not complete
    summary = json.loads((run_dir / "summary.json").read_text())
    (run_dir / "summary.json").write_text(json.dumps({**summary, "completed": False}))
    assert sweep.run_sweep([source], axes, out, jobs=1, window_s=1.0).skipped == 1
    # a different grid point is a different variant: it runs
    more = [sweep.parse_set("agent.follower.trigger.chi_min=0.2,0.3,0.4")]
    assert sweep.run_sweep([source], more, out, jobs=1, window_s=1.0).skipped == 2


def test_a_failing_variant_is_reported_and_the_others_still_run(tmp_path, capsys, monkeypatch):
    source = _short_quick(tmp_path)
    real = study.run_timed

    def failing(scenario, out_dir, series=True):
        if "chi_min=0.3" in str(out_dir):
            raise RuntimeError("the plant diverged")
        return real(scenario, out_dir, series=series)

    monkeypatch.setattr(study, "run_timed", failing)  # where a study's variant runs (run_or_load)
    out = tmp_path / "out"
    args = ["experiment", "sweep", str(source), "--set", "agent.follower.trigger.chi_min=0.2,0.3,0.4"]
    code = cli.main([*args, "--jobs", "1", "--window", "1", "--out", str(out), "--no-progress"])
    assert code == 1
    printed = capsys.readouterr()
    assert "failed: quick_formation/chi_min=0.3: RuntimeError: the plant diverged" in printed.err
    assert "| quick_formation | chi_min=0.4 | F2 |" in printed.out
    with (out / "results.csv").open(newline="") as fh:
        variants = [r["variant"] for r in csv.DictReader(fh)]
    assert variants == ["chi_min=0.2"] * 3 + ["chi_min=0.4"] * 3
    info = json.loads((out / "experiment.json").read_text())
    assert info["failed"] == {"quick_formation/chi_min=0.3": "RuntimeError: the plant diverged"}
    assert (
        "- quick_formation/chi_min=0.3: RuntimeError: the plant diverged" in (out / "results.md").read_text()
    )


@pytest.mark.multiprocess
@pytest.mark.timeout(300)
def test_a_local_cluster_sweep_writes_the_bytes_of_the_inline_sweep(tmp_path):
    source = _short_quick(tmp_path)
    axes = [sweep.parse_set("agent.tracking.method=fosmo-fotsmc,smo-smc,eso-fotsmc")]
    sweep.run_sweep([source], axes, tmp_path / "inline", jobs=1, window_s=1.0)
    sweep.run_sweep([source], axes, tmp_path / "cluster", jobs=2, window_s=1.0)
    inline = (tmp_path / "inline" / "results.csv").read_bytes()
    assert inline == (tmp_path / "cluster" / "results.csv").read_bytes()
    assert inline.count(b"\r\n") == 1 + 3 * 3


def test_a_follower_without_steady_samples_is_not_judged_against_the_bound():
    """'none' in the above-bound column means no steady sample was above the bound; a follower with
    no steady sample at all (windows over the whole run) is 'not judged', not 'none'."""
    row = {
        "role": "follower", "scenario": "s", "variant": "v", "vehicle": "F1", "completed": True,
        "stopped_reason": "completed", "position_rmse_m": 1.1, "formation_error_rmse_m": 1.5,
        "steady_formation_error_max_m": None, "steady_max_time_s": None, "above_bound_from_s": None,
        "above_bound_to_s": None, "broadcasts": 235,
    }  # fmt: skip
    judged = {**row, "steady_formation_error_max_m": 0.2, "steady_max_time_s": 15.0}
    table = sweep.markdown_table([row, judged])
    lines = [line for line in table.splitlines() if line.startswith("| s |")]
    assert lines[0].endswith("| - | not judged | 235 |") and lines[1].endswith(
        "| 0.200 (15.00) | none | 235 |"
    )


def test_variant_names_tell_keys_apart_and_stay_short():
    assert sweep.variant_name([("agent.tracking.o_z", 3), ("agent.tracking.method", "smo-smc")]) == (
        "o_z=3,method=smo-smc"
    )
    same_tail = [("agent.leader.consensus.k_ij", 1), ("agent.follower.consensus.k_ij", 2)]
    assert sweep.variant_name(same_tail) == "leader.consensus.k_ij=1,follower.consensus.k_ij=2"
    long = sweep.variant_name([("agent.follower.consensus.k_ij", 10**400)])
    assert len(long) == sweep.MAX_VARIANT_NAME and long != sweep.variant_name(
        [("agent.follower.consensus.k_ij", 10**400 + 1)]
    )


def test_a_setting_that_does_not_load_names_the_variant_and_leaves_no_file(tmp_path, capsys):
    out = tmp_path / "sw"
    argv = [
        "experiment",
        "sweep",
        str(QUICK),
        "--set",
        "agent.follower.trigger.chi_mn=0.1,0.2",
        "--out",
        str(out),
    ]
    assert cli.main([*argv, "--jobs", "1"]) == 2
    err = capsys.readouterr().err
    assert (
        "variant 'chi_mn=0.1' (" in err and "sweep: agent.follower.trigger.chi_mn = 0.1; not kept)" in err
    ), err
    assert not list(out.rglob("*.toml"))


def test_setting_a_trigger_type_starts_that_table_afresh_and_types_go_first(tmp_path):
    """--set agent.follower.trigger.type=static,dynamic: the dynamic trigger's chi_min / chi_max are
    not carried into a static one (which refused them); a key of the new type set beside it stays,
    whatever the order of the --set options."""
    for i, settings in enumerate(
        (
            [("agent.follower.trigger.type", "static")],
            [("agent.follower.trigger.chi", 0.4), ("agent.follower.trigger.type", "static")],
            [("agent.follower.trigger.type", "dynamic")],
        )
    ):
        doc = load_scenario(QUICK).to_dict()
        sweep.apply_settings(doc, settings)
        sc = study.write_variant(tmp_path / f"v{i}.toml", doc, "")
        trigger = sc.agent_configs()["F1"]["trigger"]
        assert (
            trigger
            == [
                {"type": "static"},
                {"type": "static", "chi": 0.4},
                {"type": "dynamic", "chi_min": 0.2, "chi_max": 0.5},  # the same type: its keys kept
            ][i]
        )
    # a trigger naming no type is periodic: set to dynamic, its 'every' goes
    doc = load_scenario(QUICK).to_dict()
    for v in doc["vehicles"]:
        if v["role"] == "follower":
            v["agent"]["trigger"] = {"every": 5}
    sweep.apply_settings(doc, [("agent.follower.trigger.type", "dynamic")])
    sc = study.write_variant(tmp_path / "v_untyped.toml", doc, "")
    assert sc.agent_configs()["F1"]["trigger"] == {"type": "dynamic"}
