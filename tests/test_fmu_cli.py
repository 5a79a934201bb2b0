"""`auv-cosim fmu inspect` and `auv-cosim fmu simulate` on real FMUs, cross-checked against FMPy."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest

from orchestrator.cli import main
from orchestrator.fmi.cli import InputTable
from tests.fixtures import plant_fixtures as _fx

auv_fmus = _fx.auv_fmus  # pytest fixture
auv_map = _fx.auv_map  # pytest fixture
mworks_fmu = _fx.mworks_fmu  # pytest fixture
model_fmus = _fx.model_fmus  # pytest fixture


def read_csv(path: Path) -> np.ndarray:
    from fmpy.util import read_csv as fmpy_read_csv

    return fmpy_read_csv(str(path))


def test_inspect_prints_version_interfaces_flags_variables(model_fmus, capsys):
    assert main(["fmu", "inspect", str(model_fmus["BouncingBall"])]) == 0
    out = capsys.readouterr().out
    assert "FMI version       2.0" in out
    assert "Co-Simulation (BouncingBall), Model Exchange (BouncingBall)" in out
    assert "linux64 + sources" in out
    # FMI 2.0 flags only, in FMI 2.0 spelling (not FMI 3.0's needsCompletedIntegratorStep, hasEventMode)
    assert "completedIntegratorStepNotNeeded" in out and "canGetAndSetFMUstate" in out
    assert "needsCompletedIntegratorStep" not in out and "hasEventMode" not in out
    assert "canGetAndSetFMUState" not in out and "providesAdjointDerivatives" not in out
    row = next(line for line in out.splitlines() if line.split()[:1] == ["g"])
    assert row.split()[:6] == ["g", "parameter", "fixed", "Real", "m/s2", "9.81"]


def test_inspect_mworks_flags(mworks_fmu, capsys):
    assert main(["fmu", "inspect", str(mworks_fmu[0])]) == 0
    out = capsys.readouterr().out
    assert "MWORKS.Sysplorer" in out and "auv.body.theta" in out
    assert "fixedInternalStepSize                    0.002" in out
    assert "canBeInstantiatedOnlyOncePerProcess      True" in out


def test_inspect_error_is_clear(tmp_path, capsys):
    bad = tmp_path / "x.fmu"
    bad.write_bytes(b"nope")
    assert main(["fmu", "inspect", str(bad)]) == 2
    assert "not a zip archive" in capsys.readouterr().err


def test_simulate_bouncing_ball_matches_fmpy(model_fmus, tmp_path, capsys):
    from fmpy import simulate_fmu
    from fmpy.util import validate_result

    out, png = tmp_path / "bb.csv", tmp_path / "bb.png"
    bb = model_fmus["BouncingBall"]
    args = f"fmu simulate {bb} --interface me --stop 3 --step 0.01 --output {out} --plot {png}"
    assert main(args.split()) == 0
    res = read_csv(out)
    assert res.dtype.names == ("time", "h", "v")
    ref = simulate_fmu(
        model_fmus["BouncingBall"], fmi_type="ModelExchange", stop_time=3, output_interval=0.01
    )
    assert validate_result(res, ref) == 0.0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000


def write_inputs(path: Path, names: list[str], rows: list[list[float]]) -> Path:
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["time", *names])
        w.writerows(rows)
    return path


def test_input_table_steps_and_ramps(tmp_path):
    t = InputTable(write_inputs(tmp_path / "in.csv", ["a"], [[0, 0], [1, 0], [1, 5], [3, 9]]))
    assert t.values(0.5) == [0.0]
    assert t.values(1.0) == [5.0]  # after the jump
    assert t.values(2.0) == [7.0]  # linear between rows
    assert t.values(10.0) == [9.0]  # held after the last row


@pytest.mark.parametrize("interface", ["cs", "me"])
def test_simulate_auv_with_inputs_matches_fmpy(auv_fmus, tmp_path, interface):
    """FMU variable names, no map: the cross-check format, judged against FMPy's simulate_fmu."""
    from fmpy import simulate_fmu
    from fmpy.util import validate_result

    fmu = auv_fmus["auv5dof-fmi2"]
    rows = [[0, 10, 0, 0.2], [2, 10, 0, 0.2], [2, 20, 0, -0.2], [5, 20, 0, -0.2]]
    inp = write_inputs(tmp_path / "in.csv", ["tau_u", "tau_q", "tau_r"], rows)
    out = tmp_path / "out.csv"
    args = f"fmu simulate {fmu} --interface {interface} --stop 5 --step 0.01 --input {inp} --output {out}"
    assert main(args.split()) == 0
    res = read_csv(out)
    assert {"time", "x", "psi", "u", "r"} <= set(res.dtype.names)
    signals = np.array(
        [tuple(r) for r in rows],
        dtype=[("time", float), ("tau_u", float), ("tau_q", float), ("tau_r", float)],
    )
    fmi_type = "CoSimulation" if interface == "cs" else "ModelExchange"
    ref = simulate_fmu(fmu, fmi_type=fmi_type, stop_time=5, output_interval=0.01, input=signals)
    assert validate_result(res, ref) == 0.0
    # CS: the same FMU stepping -> the same numbers; ME: CVode at rtol 1e-8 (ours) vs 1e-5 (FMPy's)
    assert res["u"][-1] == pytest.approx(ref["u"][-1], rel=1e-9 if interface == "cs" else 1e-4)


@pytest.mark.parametrize("model", ["InputIntegrator", "InputIntegrator-fmi3"])
@pytest.mark.parametrize("interface", ["cs", "me"])
def test_simulate_modelica_export_with_inputs_matches_fmpy(model_fmus, tmp_path, model, interface):
    """A rumoca-exported FMU with two Real inputs (a step and a ramp), judged against FMPy."""
    from fmpy import simulate_fmu
    from fmpy.util import validate_result

    fmu = model_fmus[model]
    rows = [
        [0, 0.0, 1.0],
        [1, 0.0, 1.0],
        [1, 2.0, 1.0],
        [2, 2.0, 1.0],
        [2, 2.0, -1.0],
        [3, 2.0, -1.0],
        [4, -1.0, -1.0],
    ]
    inp = write_inputs(tmp_path / "in.csv", ["u", "w"], rows)
    out = tmp_path / "out.csv"
    args = f"fmu simulate {fmu} --interface {interface} --stop 4 --step 0.01 --input {inp} --output {out}"
    # FMPy holds a continuous input over a Model Exchange step (an FMU without event indicators):
    # --input-interpolation hold is its semantics (the default, linear, is checked below)
    assert main([*args.split(), "--input-interpolation", "hold"]) == 0
    res = read_csv(out)
    assert res.dtype.names == ("time", "x", "y")
    signals = np.array([tuple(r) for r in rows], dtype=[("time", float), ("u", float), ("w", float)])
    fmi_type = "CoSimulation" if interface == "cs" else "ModelExchange"
    ref = simulate_fmu(fmu, fmi_type=fmi_type, stop_time=4, output_interval=0.01, input=signals)
    assert validate_result(res, ref) == 0.0
    # x = k * integral of u (k = 2): u = 0 on [0, 1), 2 on [1, 3), then 2 -> -1 linearly on [3, 4]
    # (integral 0.5), the ramp held over each 0.01 s step at its start value (+ 0.01 / 2 * 3)
    assert res["x"][-1] == pytest.approx(2 * (2 * 2 + 0.5 + 0.01 / 2 * 3), abs=1e-6)
    # y' = (w - y) / T, T = 0.5 s: w = 1 until t = 2 s, then -1
    y2 = 1 - math.exp(-2 / 0.5)
    assert res["y"][-1] == pytest.approx(-1 + (y2 + 1) * math.exp(-2 / 0.5), abs=1e-5)
    # the default: ME interpolates the ramp linearly over each step, so x is the exact integral
    # (CVode at the FMU's DefaultExperiment tolerance); CS takes the value at each communication point
    assert main([*args.split(), "--rtol", "1e-10"]) == 0
    lin = read_csv(out)
    exact = 2 * (2 * 2 + 0.5) if interface == "me" else res["x"][-1]
    assert lin["x"][-1] == pytest.approx(exact, abs=1e-5)


def test_simulate_with_map_uses_canonical_names(mworks_fmu, tmp_path):
    fmu, mp = mworks_fmu
    inp = write_inputs(tmp_path / "in.csv", ["tau_u", "tau_r"], [[0, 15, 0.3], [1, 15, 0.3]])
    out = tmp_path / "out.csv"
    args = f"fmu simulate {fmu} --map {mp} --interface cs --stop 1 --step 0.01 --input {inp} --output {out}"
    assert main(args.split()) == 0
    res = read_csv(out)
    assert res.dtype.names == ("time", "x", "y", "z", "theta", "psi", "u", "v", "w", "q", "r")
    assert res["u"][-1] > 0.1 and res["r"][-1] > 0.0


def test_simulate_errors_are_clear(mworks_fmu, model_fmus, tmp_path, capsys):
    fmu, mp = mworks_fmu
    argv = [
        "fmu",
        "simulate",
        str(fmu),
        "--map",
        str(mp),
        "--interface",
        "cs",
        "--step",
        "0.003",
        "--stop",
        "0.03",
    ]
    assert main(argv) == 0  # FMI leaves the step to the importer: it runs (with a warning)
    assert main([*argv, "--strict"]) == 2
    assert "not a multiple of the FMU's fixedInternalStepSize" in capsys.readouterr().err
    inp = write_inputs(tmp_path / "in.csv", ["speed"], [[0, 1]])
    assert main(["fmu", "simulate", str(model_fmus["Dahlquist"]), "--input", str(inp)]) == 2
    assert "column(s) ['speed'] are not inputs of Dahlquist-rumoca-fmi2.fmu" in capsys.readouterr().err


def test_simulate_options_are_checked_before_the_run(model_fmus, tmp_path, capsys):
    """--rtol outside (0, 1), an --output or --plot in a directory that is not there (or a directory
    itself) are refused by argparse (exit 2) before any step; --rtol / --solver on a Co-Simulation run
    do nothing and say so."""
    fmu = str(model_fmus["Dahlquist"])
    for bad in ("-1", "0", "1", "nan", "inf", "abc"):
        with pytest.raises(SystemExit) as exc:
            main(["fmu", "simulate", fmu, "--interface", "me", "--rtol", bad])
        assert exc.value.code == 2
        assert (
            f"argument --rtol: {bad!r} is invalid; valid: a number between 0 and 1" in capsys.readouterr().err
        )
    for option, path, why in (
        ("--output", tmp_path / "absent" / "x.csv", "does not exist"),
        ("--plot", tmp_path, "is a directory"),
    ):
        with pytest.raises(SystemExit) as exc:
            main(["fmu", "simulate", fmu, option, str(path)])
        assert exc.value.code == 2
        assert f"argument {option}: {path}: " in (err := capsys.readouterr().err) and why in err
    assert main(["fmu", "simulate", fmu, "--interface", "cs", "--rtol", "1e-6", "--solver", "rk4"]) == 0
    assert (
        "note: --rtol 1e-06 and --solver rk4: for Model Exchange; this run is Co-Simulation"
        in capsys.readouterr().out
    )
    assert main(["fmu", "simulate", fmu, "--interface", "me", "--rtol", "1e-6"]) == 0
    assert "note:" not in capsys.readouterr().out


def test_a_stop_time_off_the_step_grid_ends_as_fmpy_ends(tmp_path):
    """--stop 1.5 --step 0.2: rows at t0 + k h, then a last, shorter step to 1.5 where the FMU takes
    a variable step (FMPy's rule and time labels, bit for bit); never past the stop time."""
    import fmpy

    from orchestrator.fmi.cli import _step_count, simulate
    from tests.fixtures.reference_fmus.build import build_reference_fmu

    fmu = build_reference_fmu("Feedthrough", 2, tmp_path)
    for interface, fmi_type in (("cs", "CoSimulation"), ("me", "ModelExchange")):
        rows = simulate(fmu, interface=interface, stop=1.5, step=0.2)[1]
        ref = fmpy.simulate_fmu(str(fmu), stop_time=1.5, output_interval=0.2, fmi_type=fmi_type)
        assert [r[0] for r in rows] == [float(t) for t in ref["time"]], interface
        assert rows[-1][0] == 1.5
    assert _step_count(0.0, 1.5, 0.2, variable=True) == (7, pytest.approx(0.1))
    assert _step_count(0.0, 1.5, 0.2, variable=False) == (7, 0.0)  # stops at 1.4, never at 1.6
    assert _step_count(0.0, 1.0, 0.1, variable=False) == (10, 0.0)
    assert _step_count(0.0, 0.01, 1.0, variable=True) == (0, 0.01)
    assert _step_count(0.0, 0.3, 1.0, variable=False) == (0, 0.0)  # the step is longer: the start row alone
