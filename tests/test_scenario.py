"""Scenario loading: complete validation, each error naming file, key, value and the valid set."""

from pathlib import Path

import numpy as np
import pytest

from orchestrator.runtime.expressions import check_expression, evaluate_disturbance
from orchestrator.runtime.scenario import ScenarioError, load_scenario

REPO = Path(__file__).resolve().parents[1]

BASE = """
[simulation]
stop_time = 2.0
step = 0.01
seed = 3

[[vehicles]]
name = "L"
role = "leader"
plant = "auv5dof-fmi2"
initial_state = { x = 3.0, y = 2.0, psi = 0.1, u = 0.5 }

[[vehicles]]
name = "F1"
role = "follower"
plant = "auv5dof-fmi2"

[[vehicles]]
name = "F2"
role = "follower"
plant = "auv5dof-fmi2"

[formation]
offsets = { F1 = [-3, 6, 0], F2 = [-3, -6, 0] }

[topology]
links = [{ between = ["L", "F1"] }, { between = ["L", "F2"], weight = 2.0 }, { between = ["F1", "F2"] }]

[network]
delay_steps = 1
loss = 0.0

[disturbances.all]
tau_d1 = "13*sin(0.3*t) + cos(0.5*t)"
[disturbances.F1]
tau_d5 = [{ until = 1.0, expr = "2" }, { expr = "where(t < 1.5, -1, 1)" }]

[[events]]
time = 1.0
kind = "link_down"
between = ["F1", "F2"]

[[events]]
time = 0.5
kind = "formation"
offsets = { F1 = [0, 6, 5] }

[failure]
policy = "continue"
"""


def load(tmp_path: Path, text: str, name: str = "s.toml"):
    f = tmp_path / name
    f.write_text(text)
    return load_scenario(f, check_agents=False)


def problems(tmp_path: Path, text: str) -> list[str]:
    with pytest.raises(ScenarioError) as info:
        load(tmp_path, text)
    return info.value.problems


def test_base_scenario_resolves(tmp_path):
    sc = load(tmp_path, BASE)
    assert sc.simulation.steps == 200 and sc.simulation.seed == 3
    assert sc.leader == "L" and sc.followers == ("F1", "F2")
    assert sc.offsets["F2"] == (-3.0, -6.0, 0.0)
    assert [e.kind for e in sc.events] == ["formation", "link_down"]  # sorted by step
    assert sc.events[1].step == 100
    assert sc.failure_policy == "continue"
    f1 = sc.vehicle("F1").agent
    assert f1["neighbours"] == {"F2": 1.0} and f1["leader_weight"] == 1.0 and f1["step"] == 0.01
    assert sc.vehicle("F2").agent["leader_weight"] == 2.0
    assert "neighbours" not in sc.vehicle("L").agent


def test_disturbance_table(tmp_path):
    sc = load(tmp_path, BASE)
    t = np.arange(200) * 0.01
    table = sc.disturbance_table("F1")
    assert table.shape == (200, 5)
    assert np.array_equal(table[:, 0], 13 * np.sin(0.3 * t) + np.cos(0.5 * t))
    assert table[99, 4] == 2.0 and table[100, 4] == -1.0 and table[150, 4] == 1.0
    assert not sc.disturbance_table("L")[:, 4].any()


def test_resolved_toml_round_trips_with_seed(tmp_path):
    sc = load(tmp_path, BASE).with_seed(42)
    text = sc.resolved_toml()
    again = load(tmp_path, text, "resolved.toml")
    assert again.simulation.seed == 42
    assert again.agent_configs() == sc.agent_configs()
    assert [(e.step, e.kind, e.data) for e in again.events] == [(e.step, e.kind, e.data) for e in sc.events]
    assert np.array_equal(again.disturbance_table("F1"), sc.disturbance_table("F1"))


@pytest.mark.parametrize(
    "old,new,key,value,valid",
    [
        ("stop_time = 2.0", "stop_time = -2.0", "simulation.stop_time", "-2.0", "(0.0, inf)"),
        ("stop_time = 2.0", "stop_time = 2.005", "simulation.stop_time", "2.005", "whole number of steps"),
        ("seed = 3", "seeed = 3", "simulation.seeed", "3", "did you mean seed"),
        ('role = "leader"', 'role = "boss"', "vehicles[0] (L).role", "'boss'", "valid: leader, follower"),
        (
            'plant = "auv5dof-fmi2"\ninitial',
            'plant = "auv5dof-fmi9"\ninitial',
            "vehicles[0] (L).plant",
            "'auv5dof-fmi9'",
            "valid: auv5dof-fmi2, auv5dof-fmi3",
        ),
        ("x = 3.0, y", "xx = 3.0, y", "vehicles[0] (L).initial_state.xx", "3.0", "valid keys: x, y, z"),
        ("F2 = [-3, -6, 0] }", "F2 = [-3, -6] }", "formation.offsets.F2", "[-3, -6]", "list of 3 numbers"),
        (
            'between = ["F1", "F2"] }]',
            'between = ["F1", "F9"] }]',
            "topology.links[2].between[1]",
            "'F9'",
            "valid: L, F1, F2",
        ),
        ("delay_steps = 1", "delay_steps = 0", "network.delay_steps", "0", "[1, inf)"),
        ("loss = 0.0", "loss = 1.0", "network.loss", "1.0", "[0.0, 1.0)"),
        (
            '"13*sin(0.3*t) + cos(0.5*t)"',
            '"13*sinn(0.3*t)"',
            "disturbances.all.tau_d1",
            "'13*sinn(0.3*t)'",
            "did you mean sin",
        ),
        (
            '"13*sin(0.3*t) + cos(0.5*t)"',
            '"__import__(1)"',
            "disturbances.all.tau_d1",
            "'__import__(1)'",
            "call of '__import__' is not allowed",
        ),
        (
            '"13*sin(0.3*t) + cos(0.5*t)"',
            '"t.real"',
            "disturbances.all.tau_d1",
            "'t.real'",
            "Attribute is not allowed",
        ),
        (
            '"13*sin(0.3*t) + cos(0.5*t)"',
            '"sqrt(t - 1)"',
            "disturbances.all.tau_d1",
            "'sqrt(t - 1)'",
            "not finite at t = 0.0",
        ),
        ("tau_d5 = [", "tau_d9 = [", "disturbances.F1.tau_d9", "[", "valid keys: tau_d1, tau_d2"),
        (
            'kind = "link_down"',
            'kind = "link_cut"',
            "events[0].kind",
            "'link_cut'",
            "valid: link_down, link_up",
        ),
        (
            'between = ["F1", "F2"]\n',
            'between = ["L", "L"]\n',
            "events[0] (link_down).between",
            "['L', 'L']",
            "two different vehicles",
        ),
        ("time = 1.0", "time = 3.0", "events[0] (link_down).time", "3.0", "before simulation.stop_time"),
        ('policy = "continue"', 'policy = "ignore"', "failure.policy", "'ignore'", "valid: stop, continue"),
    ],
)
def test_error_names_file_key_value_and_valid(tmp_path, old, new, key, value, valid):
    assert old in BASE
    found = problems(tmp_path, BASE.replace(old, new, 1))
    text = "\n".join(found)
    assert str(tmp_path / "s.toml") in text
    line = next((p for p in found if f": {key} = {value}" in p or f": {key} is missing" in p), None)
    assert line is not None, text
    assert valid in line, line


def test_every_problem_is_reported_at_once(tmp_path):
    bad = BASE.replace("stop_time = 2.0", "stop_time = 0").replace('policy = "continue"', 'policy = "x"')
    bad = bad.replace("loss = 0.0", "loss = -1")
    found = problems(tmp_path, bad)
    assert len(found) >= 3
    assert any("simulation.stop_time" in p for p in found)
    assert any("network.loss" in p for p in found)
    assert any("failure.policy" in p for p in found)


def test_structural_errors(tmp_path):
    found = problems(tmp_path, BASE.replace('role = "follower"', 'role = "leader"', 1))
    assert any("exactly one vehicle must be the leader" in p for p in found)
    found = problems(
        tmp_path, BASE.replace("F2 = [-3, -6, 0] }", "}").replace("F1 = [-3, 6, 0], ", "F1 = [-3, 6, 0] ")
    )
    assert any("formation.offsets.F2 is missing" in p for p in found)
    found = problems(tmp_path, BASE.replace('name = "F2"', 'name = "F1"'))
    assert any("duplicate vehicle name" in p for p in found)
    found = problems(
        tmp_path, BASE.replace('plant = "auv5dof-fmi2"\ninitial', 'plant = "nothere.fmu"\ninitial')
    )
    assert any("no such FMU file" in p for p in found) and any(
        "vehicles[0] (L).map is missing" in p for p in found
    )
    assert any(
        p.endswith("not valid TOML: Expected '=' after a key in a key/value pair (at line 1, column 5)")
        for p in problems(tmp_path, "bad toml")
    )
    with pytest.raises(ScenarioError, match="no such scenario file"):
        load_scenario(tmp_path / "absent.toml")


def test_expression_checker():
    assert check_expression("13*sin(0.3*t) - 2**cos(pi*t) / (1 + abs(-t))") == []
    assert check_expression("where(t < 100, 1, 2)") == []
    assert check_expression("1 if t else 2")  # IfExp
    assert check_expression("'a' * 3")
    assert check_expression("0 < t < 1")  # chained comparison
    assert check_expression("t % 2")
    assert check_expression("sin")
    assert check_expression("(lambda: 1)()")
    assert check_expression("[t]")
    t = np.array([0.0, 50.0, 150.0])
    assert evaluate_disturbance("where(t < 100, 1, 2)", t).tolist() == [1.0, 1.0, 2.0]
    assert evaluate_disturbance(4, t).tolist() == [4.0, 4.0, 4.0]
    segs = [{"until": 100, "expr": "t"}, {"expr": "-t"}]
    assert evaluate_disturbance(segs, t).tolist() == [0.0, 50.0, -150.0]


@pytest.mark.parametrize("path", sorted((REPO / "scenarios").rglob("*.toml")), ids=lambda p: p.name)
def test_shipped_scenarios_load(path):
    pytest.importorskip("agents.agent")
    sc = load_scenario(path)
    assert sc.simulation.steps > 0


def test_agent_config_errors_name_file_vehicle_and_key(tmp_path):
    pytest.importorskip("agents.agent")
    text = BASE.replace(
        "[failure]",
        '[agent.tracking]\nmethod = "fosmo-fotsm"\n\n[agent.leader.trajectory]\n'
        'type = "figure8_helix"\n\n[failure]',
    )
    f = tmp_path / "s.toml"
    f.write_text(text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(f)
    lines = info.value.problems
    assert len(lines) == 3  # one per vehicle
    assert lines[1].startswith(f"{f}: vehicles[1] (F1).agent: tracking: key 'method' = 'fosmo-fotsm'")
    assert "valid: eso-fotsmc, fosmo-fotsmc" in lines[1]
    # orchestrator-owned keys may not be set by a scenario
    f.write_text(
        text.replace(
            'method = "fosmo-fotsm"', 'method = "fosmo-fotsmc"\n[agent.follower]\nleader_weight = 3.0'
        )
    )
    with pytest.raises(
        ScenarioError, match=r"vehicles\[1\] \(F1\)\.agent\.leader_weight = 3\.0: is set by the"
    ):
        load_scenario(f)
    f.write_text(text.replace('method = "fosmo-fotsm"', 'method = "fosmo-fotsmc"'))
    sc = load_scenario(f)
    assert sc.vehicle("L").agent["trajectory"] == {"type": "figure8_helix"}
    assert "trajectory" not in sc.vehicle("F1").agent
    assert sc.vehicle("F2").agent["tracking"] == {"method": "fosmo-fotsmc"}
