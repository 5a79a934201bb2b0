"""Disturbances from a disturbance FMU (the built-in "ocean-disturbance", rumoca-exported from
fmus/disturbances/OceanDisturbance.mo): its outputs reach the plants' disturbance inputs exactly,
coexist with expressions, are validated at load and at open, and runs are bit-identical."""

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from orchestrator.runtime.disturbance_fmus import open_disturbance_fmus
from orchestrator.runtime.master import run_scenario
from orchestrator.runtime.scenario import ScenarioError, load_scenario

REPO = Path(__file__).resolve().parents[1]
QUICK = REPO / "scenarios" / "examples" / "quick_formation.toml"
OCEAN_CASE2 = REPO / "scenarios" / "beyond" / "case2_ocean_fmu.toml"
QUICK_DIST = """[disturbances.all]
tau_d1 = "13*sin(0.3*t) - cos(0.5*t)"   # N
tau_d5 = "12*sin(0.5*t) - cos(0.3*t)"   # N m
"""
STOP = 2.0  # s
H = 0.01  # s

FMU_DIST = """[disturbances.all]
fmu = "ocean-disturbance"
outputs = { tau_d1 = "F_x", tau_d5 = "M_z" }
tau_d2 = "2*sin(0.1*t)"

[disturbances.F2]
fmu = "ocean-disturbance"
outputs = { tau_d1 = "F_x" }
scale = { tau_d1 = 0.5 }
parameters = { ax1 = 20.0 }
tau_d4 = "1.5"
"""


def scenario_file(tmp_path: Path, disturbances: str, name: str = "s.toml") -> Path:
    """The quick scenario cut to STOP s, its events dropped, its [disturbances] replaced."""
    text = QUICK.read_text().replace("stop_time = 20.0", f"stop_time = {STOP}")
    assert QUICK_DIST in text
    text = text.replace(QUICK_DIST, disturbances)
    text = text[: text.index("[[events]]")] + '[failure]\npolicy = "stop"\n'
    f = tmp_path / name
    f.write_text(text)
    return f


def columns(out: Path) -> dict[str, np.ndarray]:
    with open(out / "timeseries.csv") as fh:
        rows = list(csv.reader(fh))
    return {name: np.array([float(r[i]) for r in rows[1:]]) for i, name in enumerate(rows[0])}


def fmu_alone(outputs: list[str], start_values: dict | None = None) -> dict[str, np.ndarray]:
    """The disturbance FMU simulated alone with FMPy's FMI 2.0 Co-Simulation API, outside the master:
    outputs read at t_k = k H, then doStep(t_k, H) (fmpy.simulate_fmu steps by (k+1) H - k H, which
    differs from H in the last bit, so it is driven by hand with the master's exact step)."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    from fmus.build import ensure_built

    fmu = str(ensure_built("ocean-disturbance"))
    md = read_model_description(fmu)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    unzip = extract(fmu)
    slave = FMU2Slave(
        guid=md.guid,
        unzipDirectory=unzip,
        modelIdentifier=md.coSimulation.modelIdentifier,
        instanceName="alone",
    )
    slave.instantiate()
    try:
        slave.setupExperiment(startTime=0.0)
        for name, value in (start_values or {}).items():
            slave.setReal([vr[name]], [value])
        slave.enterInitializationMode()
        slave.exitInitializationMode()
        n = round(STOP / H)
        out = {name: np.empty(n) for name in outputs}
        out["time"] = np.arange(n) * H
        for k in range(n):
            values = slave.getReal([vr[name] for name in outputs])
            for name, v in zip(outputs, values, strict=True):
                out[name][k] = v
            slave.doStep(currentCommunicationPoint=k * H, communicationStepSize=H)
        slave.terminate()
    finally:
        slave.freeInstance()
    return out


@pytest.fixture(scope="module")
def fmu_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("dist_fmu")
    scenario = load_scenario(scenario_file(tmp, FMU_DIST))
    result = run_scenario(scenario, agents="inprocess", out_dir=tmp / "run")
    assert result.completed, result.stopped_reason
    return tmp, result


def test_fmu_outputs_reach_the_plant_inputs_exactly(fmu_run):
    _, result = fmu_run
    cols = columns(result.out_dir)
    n = round(STOP / H)
    assert cols["time"].size == n
    shared = fmu_alone(["F_x", "M_z"])
    own = fmu_alone(["F_x"], {"ax1": 20.0})
    assert np.array_equal(shared["time"], cols["time"])
    for v in ("L", "F1"):  # [disturbances.all]: one FMU for both, bit for bit
        assert np.array_equal(cols[f"{v}.tau_d1"], shared["F_x"][:n])
        assert np.array_equal(cols[f"{v}.tau_d5"], shared["M_z"][:n])
    # F2: its own instance (other parameters, scaled) for tau_d1, the shared one for tau_d5
    assert np.array_equal(cols["F2.tau_d1"], 0.5 * own["F_x"][:n])
    assert np.array_equal(cols["F2.tau_d5"], shared["M_z"][:n])
    assert not np.array_equal(cols["F2.tau_d1"], cols["L.tau_d1"])
    # expressions beside the FMU channels
    t = cols["time"]
    for v in ("L", "F1", "F2"):
        assert np.array_equal(cols[f"{v}.tau_d2"], 2 * np.sin(0.1 * t))
        assert np.all(cols[f"{v}.tau_d3"] == 0.0)
    assert np.all(cols["F2.tau_d4"] == 1.5) and np.all(cols["L.tau_d4"] == 0.0)
    # the FMU reproduces the quick scenario's expressions (RK4 harmonic oscillators) ...
    assert np.max(np.abs(cols["L.tau_d1"] - (13 * np.sin(0.3 * t) - np.cos(0.5 * t)))) < 1e-10


def test_fmu_disturbance_drives_the_plant_like_the_expression(fmu_run, tmp_path):
    """... so a run with the expressions instead ends in the same states (the plants got them)."""
    _, result = fmu_run
    expr = FMU_DIST.replace(
        'fmu = "ocean-disturbance"\noutputs = { tau_d1 = "F_x", tau_d5 = "M_z" }\n',
        'tau_d1 = "13*sin(0.3*t) - cos(0.5*t)"\ntau_d5 = "12*sin(0.5*t) - cos(0.3*t)"\n',
        1,
    ).replace(
        'fmu = "ocean-disturbance"\noutputs = { tau_d1 = "F_x" }\nscale = { tau_d1 = 0.5 }\n'
        "parameters = { ax1 = 20.0 }\n",
        'tau_d1 = "0.5*(20*sin(0.3*t) - cos(0.5*t))"\n',
    )
    assert "fmu" not in expr
    other = run_scenario(
        load_scenario(scenario_file(tmp_path, expr)), agents="inprocess", out_dir=tmp_path / "e"
    )
    a, b = columns(result.out_dir), columns(other.out_dir)
    for v in ("L", "F1", "F2"):
        for s in ("x", "y", "psi", "u"):
            assert np.allclose(a[f"{v}.{s}"], b[f"{v}.{s}"], rtol=1e-7, atol=1e-8), (v, s)
    zero = run_scenario(
        load_scenario(scenario_file(tmp_path, "", "zero.toml")), agents="inprocess", out_dir=tmp_path / "z"
    )
    c = columns(zero.out_dir)
    assert np.max(np.abs(a["L.u"] - c["L.u"])) > 1e-3  # the disturbance does move the plant


def test_runs_are_bit_identical(fmu_run, tmp_path):
    tmp, result = fmu_run
    again = run_scenario(load_scenario(tmp / "s.toml"), agents="inprocess", out_dir=tmp_path / "again")
    for f in ("timeseries.csv", "messages.csv"):
        assert (result.out_dir / f).read_bytes() == (again.out_dir / f).read_bytes()
    # the resolved scenario.toml keeps the FMU source and loads again
    resolved = load_scenario(result.out_dir / "scenario.toml")
    assert resolved.disturbance_fmus == load_scenario(tmp / "s.toml").disturbance_fmus


def test_load_errors_name_key_value_and_valid(tmp_path):
    bad = """[disturbances.all]
fmu = "ocean-disturbanc"
output = { tau_d1 = "F_x" }

[disturbances.F1]
fmu = "nowhere/ocean.fmu"
outputs = { tau_d9 = "F_x", tau_d1 = 3 }
scale = "big"

[disturbances.F2]
fmu = "ocean-disturbance"
outputs = { tau_d1 = "F_x" }
tau_d1 = "sin(t)"
parameters = { ax1 = "x" }
interface = "co-sim"
"""
    with pytest.raises(ScenarioError) as info:
        load_scenario(scenario_file(tmp_path, bad))
    problems = info.value.problems
    text = "\n".join(problems)
    f = str(tmp_path / "s.toml")
    assert all(p.startswith(f + ":") for p in problems)
    expected = [
        "disturbances.all.output = ",  # unknown key, with its close match
        "did you mean outputs?",
        "disturbances.all.fmu = 'ocean-disturbanc': unknown builtin FMU; did you mean ocean-disturbance?",
        "disturbances.all.outputs is missing",
        "disturbances.F1.fmu = 'nowhere/ocean.fmu': no such FMU file",
        "disturbances.F1.outputs.tau_d9 = 'F_x': unknown key; did you mean tau_d5",
        "disturbances.F1.outputs.tau_d1 = 3: must be the name of an output variable",
        "disturbances.F1.scale = 'big': must be a number",
        "disturbances.F2.outputs.tau_d1 = 'F_x': disturbances.F2.tau_d1 is also given as an expression",
        "disturbances.F2.parameters.ax1 = 'x': must be a number",
        "disturbances.F2.interface = 'co-sim'",
    ]
    for e in expected:
        assert e in text, (e, text)


def test_open_errors_name_the_output_and_the_valid_ones(tmp_path):
    bad = """[disturbances.all]
fmu = "ocean-disturbance"
outputs = { tau_d1 = "F_xx", tau_d4 = "ax1", tau_d5 = "M_z" }
"""
    scenario = load_scenario(scenario_file(tmp_path, bad))  # names cannot be checked before opening
    with pytest.raises(ScenarioError) as info:
        open_disturbance_fmus(scenario)
    text = str(info.value)
    assert (
        "disturbances.all.outputs.tau_d1 = 'F_xx': no such variable in ocean-disturbance.fmu; "
        "did you mean F_x" in text
    )
    assert (
        "disturbances.all.outputs.tau_d4 = 'ax1': is not an output of ocean-disturbance.fmu "
        "(causality parameter)" in text
    )
    assert "valid outputs: F_x, M_y, M_z" in text
    assert "tau_d5" not in text
    with pytest.raises(ScenarioError, match="F_xx"):  # refused input, raised to the caller (exit 2)
        run_scenario(scenario, agents="inprocess", out_dir=tmp_path / "run")
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())  # the run directory says why
    assert not summary["completed"] and "F_xx" in summary["stopped_reason"]


def test_shipped_scenario_loads_and_opens():
    scenario = load_scenario(OCEAN_CASE2)
    assert scenario.disturbances == {"all": {}}  # no expressions: every channel from the FMU
    assert {ch for ch, _ in scenario.disturbance_fmu_channels("F3").items()} == {"tau_d1", "tau_d4", "tau_d5"}
    sources = open_disturbance_fmus(scenario)
    try:
        values = sources.apply({n: [0.0] * 5 for n in scenario.names})
        assert values["L"] == [-1.0, 0.0, 0.0, 14.0, -1.0]  # the paper's case 2 at t = 0
    finally:
        sources.close()
