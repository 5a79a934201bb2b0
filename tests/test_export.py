"""`auv-cosim export`: a run's timeseries.csv as a Modelica/Dymola trajectory result (MAT v4), read
back by readers the project did not write (DyMat, and scipy.io.loadmat with the layout decoded here)
and compared with the CSV; and the CSV copy and the errors."""

from __future__ import annotations

import csv
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from orchestrator.cli import main

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    """One second of the paper's event-triggered formation (four vehicles with their diagnostics)."""
    from orchestrator.runtime.master import run_scenario
    from orchestrator.runtime.scenario import load_scenario

    scenario = load_scenario(ROOT / "scenarios" / "paper" / "case2_event.toml")
    scenario = dataclasses.replace(
        scenario, simulation=dataclasses.replace(scenario.simulation, stop_time=1.0)
    )
    out = tmp_path_factory.mktemp("run") / "case2"
    run_scenario(scenario, agents="inprocess", out_dir=out)
    return out


def read_csv_columns(path: Path) -> dict[str, np.ndarray]:
    with path.open(newline="", encoding="utf-8") as f:
        rows = list(csv.reader(f))
    return {
        name: np.array([float(r[i]) if r[i] else math.nan for r in rows[1:]])
        for i, name in enumerate(rows[0])
    }


def decode_trajectory(path: Path) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """The variables and descriptions of a Dymola trajectory file, decoded from the format itself:
    Aclass row 4 says the matrices are transposed (binTrans); column i of ``name`` is variable i;
    dataInfo[0, i] is its data matrix (0: the time axis), |dataInfo[1, i]| its row there, the sign a
    negated alias."""
    from scipy.io import loadmat

    m = loadmat(path, chars_as_strings=False)
    aclass = ["".join(row).rstrip() for row in m["Aclass"]]
    assert aclass == ["Atrajectory", "1.1", "", "binTrans"]
    names = ["".join(col).rstrip() for col in m["name"].T]
    descriptions = ["".join(col).rstrip() for col in m["description"].T]
    info = m["dataInfo"]
    assert info.shape == (4, len(names)) and info.dtype == np.int32
    variables = {}
    for i, name in enumerate(names):
        block, col = int(info[0, i]), int(info[1, i])
        data = m[f"data_{block or 2}"]  # the abscissa is the first row of every data matrix
        variables[name] = math.copysign(1.0, col) * data[abs(col) - 1]
    assert np.array_equal(m["data_1"][:, 0], variables["time"][[0, -1]])
    return variables, dict(zip(names, descriptions, strict=True))


def test_mat_round_trips_through_dymat_and_scipy(run_dir, tmp_path):
    out = tmp_path / "run.mat"
    assert main(["export", str(run_dir), "--format", "mat", "--out", str(out)]) == 0
    expected = read_csv_columns(run_dir / "timeseries.csv")
    assert len(expected) > 100 and len(expected["time"]) >= 100
    variables, descriptions = decode_trajectory(out)
    assert list(variables) == list(expected)  # every column, under its CSV name, in order
    for name, values in expected.items():
        np.testing.assert_allclose(variables[name], values, rtol=0, atol=1e-12, equal_nan=True, err_msg=name)
    assert descriptions["time"] == "simulation time [s]"
    assert descriptions["L.x"].endswith("[m]") and descriptions["F1.theta"].endswith("[rad]")
    assert descriptions["F2.u"].endswith("[m/s]") and descriptions["F3.r"].endswith("[rad/s]")
    assert descriptions["L.tau_u"].endswith("[N]") and descriptions["L.tau_q"].endswith("[N.m]")
    assert descriptions["L.tau_d3"].endswith("[N]") and descriptions["L.tau_d5"].endswith("[N.m]")
    assert "[" not in descriptions["F1.trigger_error"]  # diagnostics have no unit

    DyMat = pytest.importorskip("DyMat")  # DyMat (PyPI): a Dymola / OpenModelica result reader
    d = DyMat.DyMatFile(str(out))
    assert set(d.names()) == set(expected) - {"time"}
    t, name, _ = d.abscissa(2)
    assert name == "time"
    np.testing.assert_allclose(t, expected["time"], rtol=0, atol=1e-12)
    for n in d.names():
        np.testing.assert_allclose(d.data(n), expected[n], rtol=0, atol=1e-12, equal_nan=True, err_msg=n)
    assert d.description("L.tau_r") == descriptions["L.tau_r"]


def test_write_mat_default_out_and_csv_copy(run_dir, tmp_path, capsys):
    from orchestrator.runtime.export import write_mat

    copy = tmp_path / "run"
    copy.mkdir()
    (copy / "timeseries.csv").write_bytes((run_dir / "timeseries.csv").read_bytes())
    assert write_mat(copy, tmp_path / "x.mat") == tmp_path / "x.mat"
    assert main(["export", str(copy)]) == 0 and (copy / "timeseries.mat").is_file()
    out = tmp_path / "ts.csv"
    assert main(["export", str(copy), "--format", "csv", "--out", str(out)]) == 0
    assert out.read_bytes() == (run_dir / "timeseries.csv").read_bytes()


def test_partial_last_line_is_left_out(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "timeseries.csv").write_text("time,A.x,A.ud\n0.0,1.5,\n0.1,2.5,nan\n0.2,3", encoding="utf-8")
    assert main(["export", str(run), "--out", str(tmp_path / "p.mat")]) == 0
    variables, _ = decode_trajectory(tmp_path / "p.mat")
    assert list(variables["time"]) == [0.0, 0.1] and list(variables["A.x"]) == [1.5, 2.5]
    assert all(math.isnan(v) for v in variables["A.ud"])


@pytest.mark.parametrize(
    ("content", "argv_tail", "message"),
    [
        (None, [], "not a directory"),
        ("", [], "timeseries.csv: empty"),
        ("time,A.x\n0.0,abc\n0.1,1\n", [], "line 2: could not convert string to float: 'abc'"),
        ("x,time\n0,0\n", [], "expected 'time' first"),
        ("time,A.x\n0,1\n", ["--format", "csv"], "--format csv needs --out FILE"),
        ("time,A.x\n0,1\n", ["--format", "csv", "--out", "{run}/timeseries.csv"], "is the run's own"),
        ("time,A.x\n0,1\n", ["--out", "{run}"], "is a directory"),
        ("time,A.x\n0,1\n", ["--out", "{run}/no/such/x.mat"], "does not exist"),
    ],
)
def test_bad_input_is_a_clear_error(tmp_path, capsys, content, argv_tail, message):
    run = tmp_path / "run"
    if content is not None:
        run.mkdir()
        (run / "timeseries.csv").write_text(content, encoding="utf-8")
    argv = ["export", str(run), *(a.replace("{run}", str(run)) for a in argv_tail)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err, err


def test_not_a_run_dir_names_the_file(tmp_path, capsys):
    assert main(["export", str(tmp_path)]) == 2
    assert f"{tmp_path / 'timeseries.csv'}: not found" in capsys.readouterr().err


def test_run_results_mat_writes_the_trajectory_of_the_run(tmp_path, capsys):
    out = tmp_path / "run"
    code = main(
        [
            "run",
            str(ROOT / "scenarios" / "examples" / "quick_formation.toml"),
            "--agents",
            "inprocess",
            "--out",
            str(out),
            "--no-progress",
            "--results",
            "mat",
        ]
    )
    assert code == 0
    assert f"results: {out / 'timeseries.mat'}" in capsys.readouterr().out
    variables, _ = decode_trajectory(out / "timeseries.mat")
    columns = read_csv_columns(out / "timeseries.csv")
    assert list(variables) == list(columns)
    for name, values in columns.items():
        assert np.array_equal(variables[name], values, equal_nan=True), name


@pytest.mark.parametrize("fmt", ["mat", "mcap", "csv"])
def test_an_output_that_cannot_be_written_is_named_with_why(tmp_path, capsys, fmt):
    """/proc takes no new file (root neither), a file is no directory: exit 2 naming --out and why,
    for every format (the .mat said 'Reader needs file name', the recording a bare os error)."""
    from orchestrator.runtime.master import run_scenario
    from orchestrator.runtime.scenario import load_scenario

    sc = load_scenario(
        Path(__file__).resolve().parents[1] / "scenarios" / "examples" / "quick_formation.toml"
    )
    short = dataclasses.replace(sc, simulation=dataclasses.replace(sc.simulation, stop_time=0.5), events=())
    run_dir = run_scenario(short, out_dir=tmp_path / "run").out_dir
    afile = tmp_path / "afile"
    afile.write_text("")
    for out, why in (
        (f"/proc/auv-cosim.{fmt}", "cannot be written ("),
        (afile / f"x.{fmt}", "is not a directory"),
    ):
        assert main(["export", str(run_dir), "--format", fmt, "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert f"--out {out}: " in err and why in err and "valid:" in err, err
    ok = tmp_path / f"ok.{fmt}"  # the check leaves nothing behind but the file written
    assert main(["export", str(run_dir), "--format", fmt, "--out", str(ok)]) == 0
    assert ok.stat().st_size > 0 and not list(tmp_path.glob(".*probe"))
