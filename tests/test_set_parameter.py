"""Plant.set_parameter: tunable FMU parameters changed during a run (CS and ME, FMI 2 and 3), the
errors for fixed or unknown ones, and a scheduled mass step through a real run of the master."""

import json
from pathlib import Path

import numpy as np
import pytest

from agents.messages import Command
from fmus.build import builtin_map
from orchestrator.analysis.rundir import load_run
from orchestrator.fmi.loader import open_plant
from orchestrator.fmi.plant import PlantError
from orchestrator.runtime.master import run_scenario
from orchestrator.runtime.scenario import ScenarioError, load_scenario

REPO = Path(__file__).resolve().parents[1]
CASE1 = REPO / "scenarios" / "paper" / "case1_fosmo-fotsmc.toml"
M_NOMINAL = 33.68  # kg, Appendix A (the reference FMU's start value)
H = 0.01  # s


def surge(fmu: Path, interface: str, change: dict | None, steps: int = 100) -> np.ndarray:
    """u [m/s] under a constant 20 N surge force from u = 0.5 m/s; ``change`` applied at step 50."""
    with open_plant(
        fmu, builtin_map("auv5dof-fmi2"), name="auv", step=H, interface=interface, initial_state={"u": 0.5}
    ) as plant:
        out = []
        for k in range(steps):
            if k == 50 and change:
                for name, value in change.items():
                    plant.set_parameter(name, value)
            plant.step(k * H, H, Command(20.0, 0.0, 0.0), [0.0] * 5)
            out.append(plant.measure()[5])
    return np.array(out)


@pytest.mark.parametrize("interface", ["cs", "me"])
def test_mass_step_changes_the_response_from_that_step_on(auv_fmu, interface):
    base = surge(auv_fmu, interface, None)
    heavy = surge(auv_fmu, interface, {"M": 1.5 * M_NOMINAL})
    alias = surge(auv_fmu, interface, {"mass": 1.5 * M_NOMINAL})  # the map's alias of M
    assert np.array_equal(base[:50], heavy[:50])
    # m1 = M - X_udot grows by half: the surge acceleration drops, u lags behind
    du_base = base[-1] - base[49]
    du_heavy = heavy[-1] - heavy[49]
    assert 0.0 < du_heavy < 0.8 * du_base
    np.testing.assert_allclose(alias, heavy, rtol=0, atol=1e-12)


def test_fixed_and_unknown_parameters_are_refused_naming_vehicle_variable_variability(auv_fmu2):
    with open_plant(auv_fmu2, builtin_map("auv5dof-fmi2"), name="AUV7", step=H) as plant:
        with pytest.raises(PlantError) as e:
            plant.set_parameter("x0", 1.0)
        text = str(e.value)
        assert "'AUV7'" in text and "'x0'" in text and "'fixed'" in text and "tunable" in text
        with pytest.raises(PlantError, match=r"n_substeps.*'fixed'"):
            plant.check_parameter("n_substeps", 4)
        with pytest.raises(PlantError, match=r"'Mas'.*close matches: .*'M'"):
            plant.set_parameter("Mas", 1.0)
        with pytest.raises(PlantError, match="finite number"):
            plant.set_parameter("M", float("nan"))
        with pytest.raises(PlantError, match=r"'u'.*causality 'output'"):
            plant.set_parameter("u", 1.0)


def case1_text(stop_time: float, events: str) -> str:
    text = CASE1.read_text().replace("stop_time = 200.0", f"stop_time = {stop_time}")
    assert f"stop_time = {stop_time}" in text
    return text.replace("[failure]", events + "\n[failure]")


MASS_STEP = '[[events]]\ntime = 5.0\nkind = "set_parameter"\nvehicle = "auv"\ntarget = "plant"\n'


def test_scheduled_mass_step_in_a_run(tmp_path):
    """Case 1 for 10 s; at t = 5 s the plant's mass jumps by +50 % (the controllers keep Appendix A)."""
    runs = {}
    for label, events in (("nominal", ""), ("step", MASS_STEP + f'name = "M"\nvalue = {1.5 * M_NOMINAL}\n')):
        src = tmp_path / f"{label}.toml"
        src.write_text(case1_text(10.0, events))
        result = run_scenario(load_scenario(src), out_dir=tmp_path / label)
        assert result.completed, result.stopped_reason
        runs[label] = load_run(tmp_path / label)
    t = runs["nominal"].columns["time"]
    u0, u1 = runs["nominal"].columns["auv.u"], runs["step"].columns["auv.u"]
    before, after = t < 5.0 - 1e-9, t > 5.0 + 1e-9
    assert np.array_equal(u0[before], u1[before])  # bit-identical up to the event
    assert np.max(np.abs(u1[after] - u0[after])) > 1e-3  # m/s: the heavier vehicle responds differently
    tau0, tau1 = runs["nominal"].columns["auv.tau_u"], runs["step"].columns["auv.tau_u"]
    assert np.max(np.abs(tau1[after] - tau0[after])) > 0.1  # N: the controllers react to it
    summary = json.loads((tmp_path / "step" / "summary.json").read_text())
    assert summary["events"] == [
        {
            "step": 500,
            "time": 5.0,
            "kind": "set_parameter",
            "vehicle": "auv",
            "target": "plant",
            "name": "M",
            "value": 1.5 * M_NOMINAL,
        }
    ]


def test_a_fixed_parameter_event_is_refused_before_the_first_step(tmp_path):
    src = tmp_path / "fixed.toml"
    src.write_text(case1_text(1.0, MASS_STEP.replace("5.0", "0.5") + 'name = "x0"\nvalue = 1.0\n'))
    with pytest.raises(ScenarioError) as refused:  # refused input (exit 2), before the first step
        run_scenario(load_scenario(src), out_dir=tmp_path / "out")
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert not summary["completed"] and summary["step"] == 0
    for reason in (str(refused.value), summary["stopped_reason"]):  # said, and kept in the run directory
        assert "events[0] set_parameter on the plant of auv" in reason
        assert "'x0'" in reason and "'fixed'" in reason


def test_a_plant_parameter_the_fmu_does_not_have_is_refused_input_before_the_first_step(tmp_path):
    src = tmp_path / "typo.toml"
    text = case1_text(1.0, "")
    assert 'plant = "auv5dof-fmi2"\n' in text
    src.write_text(
        text.replace('plant = "auv5dof-fmi2"\n', 'plant = "auv5dof-fmi2"\nparameters = { masss = 20.0 }\n', 1)
    )
    with pytest.raises(ScenarioError, match=r"vehicle auv: .*'masss'.*close matches: \['mass'"):
        run_scenario(load_scenario(src), out_dir=tmp_path / "out")
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["step"] == 0 and "'masss'" in summary["stopped_reason"]


@pytest.mark.multiprocess
def test_isolated_plant_forwards_set_parameter(auv_fmu2):
    """A plant in its own worker process (canBeInstantiatedOnlyOncePerProcess) takes the same change."""
    kwargs = dict(name="auv", step=H, interface="cs", initial_state={"u": 0.5})
    with (
        open_plant(auv_fmu2, builtin_map("auv5dof-fmi2"), isolate=True, **kwargs) as isolated,
        open_plant(auv_fmu2, builtin_map("auv5dof-fmi2"), isolate=False, **kwargs) as local,
    ):
        for plant in (isolated, local):
            plant.set_parameter("M", 1.5 * M_NOMINAL)
            for k in range(20):
                plant.step(k * H, H, Command(20.0, 0.0, 0.0), [0.0] * 5)
        assert isolated.measure() == local.measure()
        with pytest.raises(PlantError, match=r"'x0'.*'fixed'"):
            isolated.check_parameter("x0", 1.0)


def test_a_parameter_and_an_initial_state_that_set_one_variable_are_refused(tmp_path):
    """initial_state x and parameters x0 both set the FMU's x0 (the map's [initial]): one would win
    silently, so the run is refused naming both, before the first step."""
    src = tmp_path / "both.toml"
    text = case1_text(1.0, "")
    src.write_text(
        text.replace('plant = "auv5dof-fmi2"\n', 'plant = "auv5dof-fmi2"\nparameters = { x0 = 50.0 }\n', 1)
    )
    with pytest.raises(ScenarioError, match=r"initial_state 'x' sets 'x0', which the parameters set too"):
        run_scenario(load_scenario(src), out_dir=tmp_path / "out")
