"""`auv-cosim scenario new|check`, and a gallery of user-like scenarios: each completes with
bounded errors or is stopped with a reason; none completes with diverged states."""

from __future__ import annotations

import fcntl
import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
import tomli_w

from orchestrator.analysis.rundir import load_run
from orchestrator.runtime.master import run_scenario
from orchestrator.runtime.scenario import load_scenario
from orchestrator.runtime.scenario_cli import FORMATIONS, formation_offsets, new_scenario, tree_links

ROOT = Path(__file__).resolve().parents[1]


def _cli(*args, cwd=ROOT):
    return subprocess.run(
        [sys.executable, "-m", "orchestrator.cli", *map(str, args)],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=600,
    )


def _run(path: Path, out: Path) -> dict:
    run_scenario(load_scenario(path), out_dir=out, agents="inprocess")
    return json.loads((out / "summary.json").read_text())


@pytest.mark.parametrize("formation", FORMATIONS)
def test_new_scenario_runs_and_holds_its_formation(tmp_path, formation):
    out = tmp_path / f"{formation}.toml"
    p = _cli("scenario", "new", out, "--vehicles", 6, "--formation", formation, "--stop-time", 30)
    assert p.returncode == 0, p.stderr
    text = out.read_text()
    assert text.count("#") > 10  # commented
    s = _run(out, tmp_path / "run")
    assert s["completed"], s["stopped_reason"]
    for name, v in s["vehicles"].items():
        if v["role"] == "follower":
            assert v["formation_error_final_m"] < 0.5, (formation, name, v["formation_error_final_m"])


WIDE_TURN = pytest.mark.xfail(
    strict=True,
    reason="11 followers line abreast span +-36 m: in the figure-eight's turns the outer slots ask for "
    "more speed than the plant has; the run ends about 2.6 m off (docs/scenarios.md, scenario new)",
)
COMBINATIONS = [
    pytest.param(f, p, marks=WIDE_TURN) if (f, p) == ("line", "figure8") else (f, p)
    for p in ("helix", "line", "figure8")
    for f in FORMATIONS
]


@pytest.mark.slow
@pytest.mark.parametrize("formation, path", COMBINATIONS)
def test_new_scenario_12_vehicles_120_s(tmp_path, formation, path):
    out = tmp_path / "s.toml"
    out.write_text(new_scenario(12, formation, path, 6.0, 120.0))
    s = _run(out, tmp_path / "run")
    assert s["completed"], s["stopped_reason"]
    worst = max(v["formation_error_final_m"] for v in s["vehicles"].values() if v["role"] == "follower")
    assert worst < 0.5, (formation, path, worst)


def test_formation_shapes_and_tree():
    assert formation_offsets("column", 3, 5.0) == [[-5.0, 0.0, 0.0], [-10.0, 0.0, 0.0], [-15.0, 0.0, 0.0]]
    v = formation_offsets("v", 4, 2.0)
    assert v == [[-2.0, -2.0, 0.0], [-2.0, 2.0, 0.0], [-4.0, -4.0, 0.0], [-4.0, 4.0, 0.0]]
    assert all(d[0] == 0.0 for d in formation_offsets("line", 5, 3.0))
    for shape in FORMATIONS:  # distinct slots, none on the leader
        slots = [tuple(d) for d in formation_offsets(shape, 11, 4.0)]
        assert len(set(slots)) == 11 and (0.0, 0.0, 0.0) not in slots
    slots = {"L": [0, 0, 0], **{f"F{i + 1}": d for i, d in enumerate(formation_offsets("column", 3, 5.0))}}
    assert tree_links(slots) == [("L", "F1"), ("F1", "F2"), ("F2", "F3")]
    with pytest.raises(ValueError, match="--vehicles"):
        new_scenario(1, "v", "helix", 6.0, 60.0)
    with pytest.raises(ValueError, match="formation"):
        formation_offsets("diamond", 3, 5.0)


def test_new_refuses_to_overwrite_and_bad_values(tmp_path):
    out = tmp_path / "a.toml"
    out.write_text("keep")
    p = _cli("scenario", "new", out, "--vehicles", 4, "--formation", "v")
    assert p.returncode == 2 and "exists" in p.stderr and out.read_text() == "keep"
    p = _cli("scenario", "new", tmp_path / "b.toml", "--vehicles", 4, "--formation", "v", "--spacing", "nan")
    assert p.returncode == 2 and "--spacing" in p.stderr


def test_check_prints_the_resolved_scenario_and_the_warnings(tmp_path):
    doc = tomllib.loads(new_scenario(4, "v", "helix", 6.0, 60.0))
    doc["agent"]["leader"]["trigger"] = {"type": "static", "chi": 0.5}
    src = tmp_path / "s.toml"
    src.write_text(tomli_w.dumps(doc))
    p = _cli("scenario", "check", src)
    assert p.returncode == 0, p.stderr
    assert "warning:" in p.stderr and "leader_timeout" in p.stderr
    resolved = tomllib.loads(p.stdout)
    f1 = resolved["vehicles"][1]["agent"]
    assert f1["consensus"]["leader_timeout"] == 1.0 and f1["consensus"]["hold"] == "zero_order"
    assert f1["trigger"]["alpha"] == 0.3  # a trigger default filled in
    assert resolved["simulation"]["max_tracking_error_m"] == 500.0
    assert load_scenario(src)  # and the file itself is untouched and valid
    doc["agent"]["follower"]["consensus"]["k_ij"] = 1e300
    src.write_text(tomli_w.dumps(doc))
    p = _cli("scenario", "check", src)
    assert p.returncode == 2 and "consensus.k_ij" in p.stderr and "1e+300" in p.stderr


def _gallery(n, formation, path, leader_trigger, hops, tmp_path, stop=30.0):
    doc = tomllib.loads(new_scenario(n, formation, path, 6.0, stop))
    doc["agent"]["leader"]["trigger"] = leader_trigger
    if hops:  # keep only the tree: followers far from the leader hear it over several hops
        links = doc["topology"]["links"]
        tree = [lk for lk in links if "L" not in lk["between"]]
        first = [lk for lk in links if "L" in lk["between"]][:2]
        doc["topology"]["links"] = first + tree
    names = [v["name"] for v in doc["vehicles"]]
    doc["events"] = [
        {"time": stop / 3, "kind": "link_down", "between": list(doc["topology"]["links"][-1]["between"])},
        {"time": stop / 2, "kind": "link_up", "between": list(doc["topology"]["links"][-1]["between"])},
        {"time": 2 * stop / 3, "kind": "formation", "offsets": {names[1]: [-3.0, -8.0, 0.0]}},
    ]
    src = tmp_path / "g.toml"
    src.write_text(tomli_w.dumps(doc))
    return src


GALLERY = [
    (3, "line", "line", {"type": "periodic", "every": 1}, False),
    (6, "v", "helix", {"type": "static", "chi": 0.5}, True),  # the static leader of a V over 3 hops
    (8, "wedge", "figure8", {"type": "dynamic", "chi_min": 0.2, "chi_max": 0.5}, True),
    (9, "column", "helix", {"type": "periodic", "every": 50}, True),
    (12, "grid", "line", {"type": "planned", "chi": 0.5}, True),
]


@pytest.mark.parametrize("n, formation, path, trigger, hops", GALLERY)
def test_gallery_completes_bounded_or_stops_with_a_reason(tmp_path, n, formation, path, trigger, hops):
    src = _gallery(n, formation, path, trigger, hops, tmp_path)
    out = tmp_path / "run"
    s = _run(src, out)
    if not s["completed"]:
        assert s["stopped_reason"].startswith("divergence:"), s["stopped_reason"]
        return
    run = load_run(out)
    for name in run.vehicles:
        ref = run.reference(name)
        if ref is None:
            continue
        speed = np.linalg.norm(np.diff(ref, axis=0), axis=1) / np.diff(run.time)
        assert np.all(np.isfinite(ref)) and float(speed.max()) < 50.0, (name, float(speed.max()))
        v = s["vehicles"][name]
        if v["role"] == "follower":
            assert v["formation_error_rmse_m"] < 25.0, (name, v["formation_error_rmse_m"])
            assert v["min_separation_m"] is not None


def test_report_of_a_user_scenario_names_only_its_own_events(tmp_path):
    from orchestrator.analysis.measures import steady_formation_error
    from orchestrator.analysis.report import write_report
    from orchestrator.analysis.sweep import run_variant

    src = _gallery(6, "v", "helix", {"type": "periodic", "every": 1}, True, tmp_path, stop=45.0)
    out = tmp_path / "run"
    s = _run(src, out)
    rows = {r["vehicle"]: r for r in run_variant(str(src), str(out), 10.0, 1.0, reuse=True)}
    run = load_run(out)
    for name, v in s["vehicles"].items():
        if v["role"] == "follower":
            assert v["steady_formation_error_max_m"] is not None
            assert rows[name]["steady_formation_error_max_m"] == v["steady_formation_error_max_m"]
            assert steady_formation_error(run, name)[0] == v["steady_formation_error_max_m"]
    index = write_report([out], tmp_path / "report")
    text = index.read_text()
    for t in ("100", "120", "150"):  # the paper's event times, which this scenario lacks
        assert f"{t} s" not in text and f"t = {t}" not in text
    assert "15, 22.5, 30" in text  # its own events


def test_a_closed_pipe_ends_quietly(tmp_path):
    """`auv-cosim scenario check FILE | head -1`: the reader leaves after one line. The pipe holds
    one page and the output is some 48 kB, so the command still has text to write when the reader
    has gone, whatever the timing (in a pipe of the default 64 kB it could have written it all)."""
    src = tmp_path / "s.toml"
    src.write_text(new_scenario(60, "grid", "helix", 6.0, 60.0))
    read_end, write_end = os.pipe()
    fcntl.fcntl(write_end, fcntl.F_SETPIPE_SZ, 4096)
    p = subprocess.Popen(
        [sys.executable, "-m", "orchestrator.cli", "scenario", "check", str(src)],
        stdout=write_end,
        stderr=subprocess.PIPE,
        cwd=ROOT,
    )
    os.close(write_end)
    with os.fdopen(read_end, "rb") as out:
        out.readline()
    err = p.stderr.read().decode()
    p.stderr.close()
    assert p.wait(timeout=120) == 141
    assert "Traceback" not in err and "BrokenPipe" not in err


def test_a_typo_in_a_shared_table_is_reported_once_where_written(tmp_path):
    from orchestrator.runtime.scenario import ScenarioError

    doc = tomllib.loads(new_scenario(6, "v", "helix", 6.0, 60.0))
    doc["agent"]["follower"]["trigger"]["chi_mn"] = 0.1
    doc["agent"]["follower"]["consensus"]["k_ij"] = 1e300
    doc["agent"]["tracking"]["limits"] = {"tau_u": 1e12}  # "no limits" stays allowed
    doc["vehicles"][2]["agent"] = {"consensus": {"leader_timout": 3.0}}  # its own typo: its own line
    src = tmp_path / "s.toml"
    src.write_text(tomli_w.dumps(doc))
    with pytest.raises(ScenarioError) as err:
        load_scenario(src)
    lines = err.value.problems
    typo = [x for x in lines if "chi_mn" in x]
    assert len(typo) == 1 and "agent.follower.trigger.chi_mn" in typo[0] and "did you mean chi_min" in typo[0]
    assert [x for x in lines if "k_ij" in x] == [
        f"{src}: agent.follower.consensus.k_ij = 1e+300: must be within +-1e+06 (a gain or threshold of "
        "that size is not a setting of a vehicle)"
    ]
    assert not [x for x in lines if "tau_u" in x]


def test_check_refuses_a_randomized_parameter_the_plant_does_not_have(tmp_path, capsys):
    """[randomize] parameters { Mss = 0.1 }: `experiment montecarlo` would refuse it after loading;
    `scenario check` says so first, naming the file, the vehicle, the name and the valid ones; a
    parameter the plant has (M) passes."""
    from orchestrator.cli import main

    quick = (ROOT / "scenarios" / "examples" / "quick_formation.toml").read_text()
    for table, code in (("parameters = { Mss = 0.1 }", 2), ("parameters = { M = 0.1 }", 0)):
        src = tmp_path / "rz.toml"
        src.write_text(quick + f"\n[randomize]\n{table}\n")
        assert main(["scenario", "check", str(src)]) == code
        err = capsys.readouterr().err
        if code:
            assert f"{src}: randomize.parameters of vehicle F1 names ['Mss']" in err and "valid: " in err, err


def test_check_says_how_to_randomize_a_parameter_of_an_ssp_plant(tmp_path, capsys):
    """An SSP plant's component parameter (hull.M) has no start value looked up for [randomize]:
    refused naming the way to do it (set it in the vehicle's parameters), not a traceback."""
    from orchestrator.cli import main

    src = tmp_path / "ssp.toml"
    src.write_text(
        (ROOT / "scenarios" / "swap" / "case2_ssp.toml").read_text()
        + '\n[randomize]\nparameters = { "hull.M" = 0.1 }\n'
    )
    assert main(["scenario", "check", str(src)]) == 2
    err = capsys.readouterr().err
    assert (
        "whose start values in the SSP system auv-system.ssp are not looked up" in err
        and "Traceback" not in err
    )
