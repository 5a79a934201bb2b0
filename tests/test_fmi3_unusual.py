"""FMUs that are valid but unusual, through the plant adapter and `fmu simulate` / `fmu inspect`:
an FMU that ends the simulation itself (FMI 2.0 and 3.0, CS and ME), FMI 3.0 arrays, variables of
types auv-cosim does not use (String, and Int8 / Boolean / Float32 inputs), clocks and Scheduled
Execution. The FMI 3.0 FMUs are ours (tests/fixtures/fmi3: Stair, StateSpace, Feedthrough, Clocks);
FMPy's simulate_fmu is the independent reference."""

from __future__ import annotations

import csv
from pathlib import Path
from xml.etree import ElementTree

import numpy as np
import pytest

from orchestrator.cli import main
from orchestrator.fmi.interface_map import InterfaceMapError, check_against_model, parse_interface_map
from orchestrator.fmi.loader import open_fmu
from orchestrator.fmi.plant import PlantError, PlantTerminated
from tests.fixtures import plant_fixtures as _fx
from tests.fixtures.fmi3.build import MODELS, build_fmi3_fmu

auv_fmus = _fx.auv_fmus  # pytest fixture
model_fmus = _fx.model_fmus  # pytest fixture


@pytest.fixture(scope="module")
def fmi3(tmp_path_factory) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("fmi3")
    return {m: build_fmi3_fmu(m, out) for m in MODELS}


def read_rows(path: Path) -> tuple[list[str], np.ndarray]:
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    return rows[0], np.array(rows[1:], dtype=float)


# ------------------------------------------------------------------ the FMU ends the simulation


@pytest.mark.parametrize(
    ("which", "interface", "h"),
    [("fmi2", "cs", 0.5), ("fmi2", "me", 0.3), ("fmi3", "cs", 0.2), ("fmi3", "cs", 0.7)],
)
def test_simulate_ends_where_the_fmu_ends_the_simulation(
    model_fmus, fmi3, tmp_path, capsys, which, interface, h
):
    """Stair counts the seconds and ends the simulation at t = 9 s: output up to 9 s, exit 0, a note."""
    from fmpy import simulate_fmu

    fmu = model_fmus["Stair"] if which == "fmi2" else fmi3["Stair"]
    out = tmp_path / "stair.csv"
    argv = [
        "fmu",
        "simulate",
        str(fmu),
        "--interface",
        interface,
        "--stop",
        "20",
        "--step",
        str(h),
        "--output",
        str(out),
    ]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert (
        "note: plant" in printed
        and "ended the simulation at t = 9 s" in printed
        and "results end there" in printed
    )
    names, rows = read_rows(out)
    assert names == ["time", "counter"]
    assert rows[-1, 0] == pytest.approx(9.0) and rows[-1, 1] == 10.0
    assert np.all(np.diff(rows[:, 0]) > 0)
    fmi_type = "CoSimulation" if interface == "cs" else "ModelExchange"
    ref = simulate_fmu(fmu, fmi_type=fmi_type, stop_time=20, output_interval=h)
    assert 9.0 - 1e-9 <= ref["time"][-1] <= 9.0 + h  # FMPy ends there too (at t + h of that step)
    from fmpy.util import validate_result

    res = np.array([tuple(r) for r in rows], dtype=[("time", float), ("counter", float)])
    assert validate_result(res, ref) == 0.0  # the cross-check rule: no sample outside the band


@pytest.mark.parametrize("which", ["fmi2", "fmi3"])
def test_plant_terminated_carries_vehicle_and_time(model_fmus, fmi3, which):
    fmu = model_fmus["Stair"] if which == "fmi2" else fmi3["Stair"]
    with open_fmu(fmu, name="auv2", step=0.4, interface="cs") as p:
        with pytest.raises(PlantTerminated) as e:
            for k in range(100):
                p.advance(k * 0.4, 0.4, [])
        assert isinstance(e.value, PlantError)  # a PlantError subclass: callers that stop on any still do
        assert (e.value.vehicle, e.value.time) == ("auv2", pytest.approx(9.0))
        assert "plant 'auv2'" in str(e.value) and "ended the simulation at t = 9 s" in str(e.value)
        assert p.time == pytest.approx(9.0) and p.measure() == (10.0,)
        with pytest.raises(PlantError, match=r"ended the simulation at t = 9 s; valid after that: close\(\)"):
            p.advance(p.time, 0.4, [])


@pytest.mark.multiprocess
def test_plant_terminated_crosses_the_worker_process(fmi3):
    from orchestrator.fmi.isolated import IsolatedPlant

    with open_fmu(fmi3["Stair"], name="iso", step=0.5, isolate=True) as p:
        assert isinstance(p, IsolatedPlant)
        with pytest.raises(PlantTerminated) as e:
            for k in range(40):
                p.advance(k * 0.5, 0.5, [])
        assert (e.value.vehicle, e.value.time, p.time, p.measure()) == ("iso", 9.0, 9.0, (10.0,))


# ------------------------------------------------------------------ FMI 3.0 arrays


def state_space_reference(t: np.ndarray, u: np.ndarray) -> np.ndarray:
    """x(t) of x' = A x + B u, x(0) = x0, u constant: e^{At} x0 + A^-1 (e^{At} - I) B u."""
    from scipy.linalg import expm

    A = np.array([[0, 1, 0], [-2, -0.5, 0], [0, 0, -1.0]])
    B = np.array([[0, 0], [1, 0], [0, 1.0]])
    x0 = np.array([1, 0, 0.5])
    return np.array([expm(A * s) @ x0 + np.linalg.solve(A, (expm(A * s) - np.eye(3)) @ B @ u) for s in t])


def test_arrays_one_column_per_element(fmi3, tmp_path):
    inp = tmp_path / "u.csv"
    inp.write_text("time,u[1],u[2]\n0,0.5,-1\n5,0.5,-1\n")
    out = tmp_path / "ss.csv"
    assert (
        main(
            [
                "fmu",
                "simulate",
                str(fmi3["StateSpace"]),
                "--stop",
                "5",
                "--input",
                str(inp),
                "--output",
                str(out),
            ]
        )
        == 0
    )
    names, rows = read_rows(out)
    assert names == ["time", "y[1]", "y[2]", "x[1]", "x[2]", "x[3]"]
    x = state_space_reference(rows[:, 0], np.array([0.5, -1.0]))
    np.testing.assert_allclose(rows[:, 3:], x, atol=1e-9)
    np.testing.assert_allclose(rows[:, 1:3], x[:, [0, 2]], atol=1e-9)  # y = C x: x[1], x[3]


def test_arrays_match_fmpy_and_elements_can_be_picked(fmi3):
    from fmpy import simulate_fmu

    ref = simulate_fmu(fmi3["StateSpace"], stop_time=2.0, output_interval=0.01)
    with open_fmu(fmi3["StateSpace"], step=0.01, outputs=["x[3]", "y", "x[1]"]) as p:
        assert p.output_names == ("x[3]", "y[1]", "y[2]", "x[1]") and p.input_names == ("u[1]", "u[2]")
        for k in range(200):
            p.advance(k * 0.01, 0.01, [0.0, 0.0])
        np.testing.assert_allclose(p.measure(), [ref["x"][-1][2], *ref["y"][-1], ref["x"][-1][0]], rtol=1e-12)


def test_array_errors_name_the_variable(fmi3):
    fmu = fmi3["StateSpace"]
    with pytest.raises(
        PlantError, match=r"input 'u\[2\]' is an element of the input array 'u', which is set whole"
    ):
        open_fmu(fmu, step=0.01, inputs=["u[2]"])
    with pytest.raises(PlantError, match=r"output variable 'x\[4\]' does not exist"):
        open_fmu(fmu, step=0.01, outputs=["x[4]"])
    with pytest.raises(PlantError, match=r"'A' is an array Float64\[3,3\]; setting arrays is not supported"):
        open_fmu(fmu, step=0.01, parameters={"A": 1.0})


def test_map_binds_array_elements_and_lists_every_problem(fmi3):
    from orchestrator.fmi.inspection import inspect_fmu

    md = inspect_fmu(fmi3["StateSpace"]).model_description
    measurement = dict.fromkeys(("x", "y", "z", "theta", "psi", "u", "v", "w", "q", "r"), "x[1]")
    data = {
        "measurement": {**measurement, "y": "y[2]", "z": "x[3]"},
        "command": {"tau_u": "u[1]", "tau_q": "u", "tau_r": "nope"},
        "disturbance": {"missing": ["tau_d1", "tau_d2", "tau_d3", "tau_d4", "tau_d5"]},
    }
    imap = parse_interface_map(data, source="ss.map.toml")
    with pytest.raises(InterfaceMapError) as e:
        check_against_model(imap, md, fmu_name="StateSpace-fmi3.fmu")
    text = str(e.value)
    assert "3 problems" in text and "[measurement]" not in text  # the elements x[1], y[2], x[3] are fine
    assert "[command] tau_u: variable 'u[1]' does not exist" in text
    assert "[command] tau_q: variable 'u' has type Float64[2]; valid: a scalar number" in text
    assert "[command] tau_r: variable 'nope' does not exist" in text
    data["measurement"]["x"] = "x"
    with pytest.raises(
        InterfaceMapError,
        match=r"\[measurement\] x: variable 'x' is an array Float64\[3\]; valid: one of its elements, "
        r"e.g. 'x\[1\]'",
    ):
        check_against_model(parse_interface_map(data, source="ss.map.toml"), md)


# ------------------------------------------------------------------ types auv-cosim does not use


def test_unused_types_are_listed_and_left_alone(fmi3, caplog):
    from fmpy import simulate_fmu

    fmu = fmi3["Feedthrough"]
    start = {
        "Float64_continuous_input": 2.5,
        "Float32_continuous_input": 1.5,
        "Int8_input": -3,
        "Boolean_input": 1,
    }
    with caplog.at_level("INFO", logger="orchestrator.fmi.loader"):
        with open_fmu(fmu, step=0.1, parameters=start) as p:
            assert p.output_names == (
                "Float64_continuous_output",
                "Float32_continuous_output",
                "Int8_output",
                "Boolean_output",
            )
            assert p.input_names == ("Float64_continuous_input",)
            p.advance(0.0, 0.1, [4.0])
            assert p.measure() == (4.0, 1.5, -3.0, 1.0)
    logged = caplog.text
    assert "String_parameter (String parameter)" in logged and "left alone" in logged
    assert "Int8_input (Int8)" in logged and "keep their start values" in logged
    ref = simulate_fmu(fmu, stop_time=0.1, output_interval=0.1, start_values={**start, "Boolean_input": True})
    assert (ref["Int8_output"][-1], ref["Float32_continuous_output"][-1]) == (-3, 1.5)
    with pytest.raises(
        PlantError, match=r"output variable 'String_parameter' has type String, which auv-cosim does not read"
    ):
        open_fmu(fmu, step=0.1, outputs=["String_parameter"])
    # named, an Int8 input is set (checked against its range)
    with open_fmu(fmu, step=0.1, inputs=["Int8_input"], outputs=["Int8_output"]) as p:
        p.advance(0.0, 0.1, [-5])
        assert p.measure() == (-5.0,)
        refused = r"input 'Int8_input'.*300.*valid: a whole number in \[-128, 127\]"
        with pytest.raises(PlantError, match=refused):
            p.advance(0.1, 0.1, [300])


# ------------------------------------------------------------------ inspect: everything it can parse


def test_inspect_describes_clocks_scheduled_execution_arrays(fmi3, capsys):
    assert main(["fmu", "inspect", str(fmi3["Clocks"])]) == 0
    out = capsys.readouterr().out
    assert "interfaces        Scheduled Execution (Clocks)" in out
    assert "auv-cosim runs    nothing of this FMU" in out
    assert "auv-cosim cannot  Scheduled Execution (auv-cosim runs Co-Simulation and Model Exchange)" in out
    assert (
        "clock             inClock1 (input, constant" in out
        and "clock             inClock2 (input, triggered)" in out
    )
    assert "flags (SE)" in out and "totalInClockTicks" in out
    assert main(["fmu", "simulate", str(fmi3["Clocks"])]) == 2
    assert "provides only Scheduled Execution, which auv-cosim does not run" in capsys.readouterr().err
    assert main(["fmu", "inspect", str(fmi3["StateSpace"])]) == 0
    out = capsys.readouterr().out
    assert "arrays            A Float64[3,3], B Float64[3,2]" in out
    row = next(line for line in out.splitlines() if line.split()[:1] == ["u"])
    assert row.split()[:4] == ["u", "input", "continuous", "Float64[2]"]
    assert main(["fmu", "inspect", str(fmi3["Feedthrough"])]) == 0
    out = capsys.readouterr().out
    assert "left alone        String_parameter (String)" in out


def test_model_exchange_with_clocks_is_refused(auv_fmus, tmp_path):
    """A clocked FMU: Co-Simulation runs (the FMU ticks its own clocks without event mode); Model
    Exchange would need the importer to activate them, which auv-cosim does not: refused by name."""

    def edit(root: ElementTree.Element) -> None:
        variables = root.find("ModelVariables")
        clock = ElementTree.SubElement(
            variables, "Clock", name="sample", valueReference="9001", causality="output"
        )
        clock.set("intervalVariability", "constant")
        clock.set("intervalDecimal", "0.1")

    fmu = _fx.rewrite_fmu(auv_fmus["auv5dof-fmi3"], tmp_path / "clocked.fmu", edit_xml=edit)
    with pytest.raises(
        PlantError, match=r"Model Exchange with clocks \(sample\): auv-cosim does not activate clocks"
    ):
        open_fmu(fmu, step=0.01, interface="me", inputs=[])
    with open_fmu(fmu, step=0.01, interface="cs", inputs=[]) as p:
        p.advance(0.0, 0.01, [])
