"""Scenario loading: complete validation, each error naming file, key, value and the valid set."""

import time
from pathlib import Path

import numpy as np
import pytest

from orchestrator.runtime import expressions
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
    for reserved in ("all", "world", "ned"):  # [disturbances.all]; the recordings' fixed frames
        found = problems(tmp_path, BASE.replace('name = "F2"', f'name = "{reserved}"'))
        assert any(f"vehicles[2].name = '{reserved}'" in p and "is reserved" in p for p in found), found
    for odd in ("Lé", "車両", "2F", "F-2"):  # not an ASCII identifier: no topic of the layout's grammar
        found = problems(tmp_path, BASE.replace('name = "F2"', f'name = "{odd}"'))
        assert any(
            f"vehicles[2].name = '{odd}'" in p and "must be an ASCII identifier" in p for p in found
        ), found
    found = problems(
        tmp_path, BASE.replace('plant = "auv5dof-fmi2"\ninitial', 'plant = "nothere.fmu"\ninitial')
    )
    assert any("no such FMU file" in p for p in found) and any(
        "vehicles[0] (L).map is missing" in p for p in found
    )
    (tmp_path / "text.fmu").write_text("not an archive")  # read at load, named by its vehicle
    found = problems(
        tmp_path, BASE.replace('plant = "auv5dof-fmi2"\ninitial', 'plant = "text.fmu"\ninitial', 1)
    )
    assert any(
        "vehicles[0] (L).plant = 'text.fmu': not a zip archive; an FMU is a zip file holding" in p
        for p in found
    ), found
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
    # a last segment with an until ends there: 0 after it (never what was in memory)
    t = np.arange(40, dtype=float) * 5.0
    ended = evaluate_disturbance([{"until": 10.0, "expr": "1"}, {"until": 100.0, "expr": "t"}], t)
    assert ended.tolist() == [1.0, 1.0] + [float(x) for x in t[2:20]] + [0.0] * 20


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
    (line,) = info.value.problems  # the shared table's value, said once for the three vehicles
    assert line.startswith(f"{f}: 3 vehicles (L, F1, F2): agent: tracking: key 'method' = 'fosmo-fotsm'")
    assert "valid: eso-fotsmc, fosmo-fotsmc" in line
    # orchestrator-owned keys may not be set by a scenario
    f.write_text(
        text.replace(
            'method = "fosmo-fotsm"', 'method = "fosmo-fotsmc"\n[agent.follower]\nleader_weight = 3.0'
        )
    )
    with pytest.raises(
        ScenarioError, match=r"2 vehicles \(F1, F2\): agent\.leader_weight = 3\.0: is set by the"
    ):
        load_scenario(f)
    f.write_text(text.replace('method = "fosmo-fotsm"', 'method = "fosmo-fotsmc"'))
    sc = load_scenario(f)
    assert sc.vehicle("L").agent["trajectory"] == {"type": "figure8_helix"}
    assert "trajectory" not in sc.vehicle("F1").agent
    assert sc.vehicle("F2").agent["tracking"] == {"method": "fosmo-fotsmc"}


# limits and hardening: the rest of the corpus is tests/test_fuzz_inputs.py -----------------------
def test_disturbance_table_in_pieces_is_bit_identical(tmp_path, monkeypatch):
    """The table evaluated piece by piece (a piece of 7 steps here) holds exactly the values of one
    evaluation over the whole grid, segments and where() included."""
    text = BASE.replace("stop_time = 2.0", "stop_time = 10.01").replace(
        'tau_d1 = "13*sin(0.3*t) + cos(0.5*t)"',
        'tau_d1 = "13*sin(0.3*t) + cos(0.5*t)"\ntau_d2 = "exp(-t/3)*sqrt(t) - 2**(t/7) + t**3"\n'
        'tau_d4 = "15*cos(0.7*t) - cos(0.2*t)"',
    )
    sc = load(tmp_path, text)
    t = np.arange(sc.simulation.steps, dtype=float) * sc.simulation.step
    whole = {ch: evaluate_disturbance(spec, t) for ch, spec in sc.disturbances["all"].items()}
    whole_f1 = evaluate_disturbance(sc.disturbances["F1"]["tau_d5"], t)
    monkeypatch.setattr(expressions, "GRID_CHUNK", 7)
    table = sc.disturbance_table("F1")
    assert table.shape == (1001, 5)
    assert table[:, 0].tobytes() == whole["tau_d1"].tobytes()
    assert table[:, 1].tobytes() == whole["tau_d2"].tobytes()
    assert table[:, 3].tobytes() == whole["tau_d4"].tobytes()
    assert table[:, 4].tobytes() == whole_f1.tobytes()
    chunks = list(expressions.grid_chunks(1001, 0.01, 64))
    assert np.concatenate([c for _, c in chunks]).tobytes() == (np.arange(1001, dtype=float) * 0.01).tobytes()


@pytest.mark.parametrize(
    ("expr", "problem"),
    [
        ("t.__class__", "Attribute is not allowed"),
        ("__builtins__", "unknown name '__builtins__'"),
        ("t[0]", "Subscript is not allowed"),
        ("'ab' * 10**9", "is not a number"),
        ("x" * 10_001, "is too long (10001 characters; at most 10000)"),
        ("-" * 300 + "t", "is nested too deeply (303 levels; at most 200)"),
        ("-" * 9_000 + "t", "is nested too deeply"),
        ("sin(" * 250 + "t" + ")" * 250, "too many nested parentheses"),
        ("1" * 5000, "is not an expression"),
    ],
)
def test_expression_sandbox_refuses_in_bounded_time(expr, problem):
    t0 = time.perf_counter()
    problems = check_expression(expr)
    assert time.perf_counter() - t0 < 2.0
    assert any(problem in p for p in problems), problems


def test_huge_integer_powers_are_infinite_at_once():
    t = np.array([0.0, 1.0])
    t0 = time.perf_counter()
    for expr in ("9**9**9", "10**10**8", "where(t < 1, 10**10**8, 1)", "2**4000"):
        assert check_expression(expr) == []
        assert np.isinf(evaluate_disturbance(expr, t)[0])
    assert evaluate_disturbance("(-3)**3**7", t)[0] == -np.inf
    assert time.perf_counter() - t0 < 2.0
    assert evaluate_disturbance("2**10 + 3**-1 + t**2", t).tolist() == [1024 + 1 / 3, 1024 + 1 / 3 + 1]
    assert expressions.bounded_power(2, 1000) == 2**1000  # exact while it fits


@pytest.mark.parametrize(
    ("old", "new", "key", "what"),
    [
        ("stop_time = 2.0", "stop_time = 1e5", "simulation.stop_time = 100000.0", "GiB for its results"),
        ("stop_time = 2.0", "stop_time = 1e300", "simulation.stop_time = 1e+300", "at most 1e+07"),
        ("step = 0.01", "step = 2.0", "simulation.step = 2.0", "must be smaller than simulation.stop_time"),
        ("delay_steps = 1", "delay_steps = 200", "network.delay_steps = 200", "at most 199"),
        ("psi = 0.1", "psi = 1e308", "vehicles[0] (L).initial_state.psi = 1e+308", "must be in [-6283.18"),
        ("F1 = [-3, 6, 0]", "F1 = [-3, 1e300, 0]", "formation.offsets.F1", "in [-1e+06, 1e+06] m"),
        ('role = "leader"\n', 'role = "leader"\nparameters = { M = 0.0 }\n', "parameters.M = 0.0", "> 0"),
        ("seed = 3", "seed = 2", "", ""),  # valid
    ],
)
def test_limits_refused_with_the_key(tmp_path, old, new, key, what):
    assert old in BASE
    text = BASE.replace(old, new, 1)
    if not key:
        load(tmp_path, text)
        return
    lines = problems(tmp_path, text)
    assert any(key in line and what in line for line in lines), lines


def test_event_landing_after_the_end_is_a_step_problem(tmp_path):
    text = BASE.replace("step = 0.01", "step = 1.0").replace("time = 0.5", "time = 1.5")
    lines = problems(tmp_path, text)
    assert any(
        "simulation.step = 1.0: is too coarse for events[1] (formation).time = 1.5 s" in x for x in lines
    )
    lines = problems(tmp_path, BASE.replace("time = 0.5", "time = 2.0"))
    assert any("events[1] (formation).time = 2.0: must be before simulation.stop_time" in x for x in lines)


def test_followers_must_be_reachable_from_the_leader(tmp_path):
    text = BASE.replace('{ between = ["L", "F2"], weight = 2.0 }, ', "").replace(
        'kind = "link_down"\nbetween = ["F1", "F2"]', 'kind = "link_down"\nbetween = ["L", "F1"]'
    )
    load(tmp_path, text)  # F2 hears the leader through F1
    lines = problems(
        tmp_path, text.replace('{ between = ["L", "F1"] }, ', "").replace('["L", "F1"]', '["F1", "F2"]')
    )
    assert len(lines) == 2 and "follower F1 is reached by no link from the leader L" in lines[0]


def test_set_parameter_events_checked_against_the_agent_config(tmp_path):
    pytest.importorskip("agents.agent")
    event = (
        '[[events]]\ntime = {time}\nkind = "set_parameter"\nvehicle = "F1"\ntarget = "agent"\n'
        'name = "{name}"\nvalue = {value}\n\n'
    )
    head = (
        '[agent.leader.trajectory]\ntype = "figure8_helix"\n[agent.follower.trigger]\ntype = "dynamic"\n'
        "chi_min = 0.2\nchi_max = 0.5\n\n"
    )
    ok = event.format(time=0.2, name="trigger.chi_max", value=1.0) + event.format(
        time=0.3, name="trigger.chi_min", value=0.9
    )  # valid in the order they apply
    f = tmp_path / "s.toml"
    f.write_text(head + BASE.replace("[failure]", ok + "[failure]"))
    load_scenario(f)
    bad = event.format(time=0.3, name="trigger.chi_min", value=0.9)
    f.write_text(head + BASE.replace("[failure]", bad + "[failure]"))
    with pytest.raises(
        ScenarioError, match=r"events\[2\] \(set_parameter\)\.value = 0\.9: applied to F1's agent"
    ):
        load_scenario(f)
    f.write_text(
        head
        + BASE.replace("[failure]", event.format(time=0.3, name="consensus.k_ij2", value=1) + "[failure]")
    )
    with pytest.raises(
        ScenarioError, match=r"\.name = 'consensus\.k_ij2': F1's agent cannot change it; valid: consensus"
    ):
        load_scenario(f)
    # the bound of the agent tables at load holds for a value set by an event too
    f.write_text(
        head
        + BASE.replace("[failure]", event.format(time=0.3, name="consensus.k_i0", value=1e300) + "[failure]")
    )
    with pytest.raises(ScenarioError, match=r"\.value = 1e\+300: must be within \+-1e\+06"):
        load_scenario(f)


def test_a_link_set_twice_in_network_links_is_refused(tmp_path):
    text = BASE.replace(
        "loss = 0.0\n",
        'loss = 0.0\n[[network.links]]\nbetween = ["L", "F1"]\nloss = 0.5\n'
        '[[network.links]]\nbetween = ["F2", "L"]\nloss = 0.2\n'
        '[[network.links]]\nbetween = ["F1", "L"]\nloss = 0.1\n',
        1,
    )
    assert [p.split(": ", 1)[1] for p in problems(tmp_path, text)] == [
        "network.links[2].between = ['F1', 'L']: this link has a table already, network.links[0] "
        "(links are undirected)"
    ]
    ok = load(
        tmp_path, text.replace('between = ["F1", "L"]\nloss = 0.1\n', 'between = ["F1", "F2"]\nloss = 0.1\n')
    )
    assert sorted((*sorted((c.a, c.b)), c.loss) for c in ok.channel_overrides) == [
        ("F1", "F2", 0.1),
        ("F1", "L", 0.5),
        ("F2", "L", 0.2),
    ]


def test_an_expression_with_a_complex_value_is_refused(tmp_path):
    text = BASE.replace('tau_d1 = "13*sin(0.3*t) + cos(0.5*t)"', 'tau_d1 = "(-8)**(1/3)*t"', 1)
    assert any("disturbances.all.tau_d1" in p and "complex number" in p for p in problems(tmp_path, text))


def test_a_fleet_over_the_vehicle_limit_is_refused_before_anything_else(tmp_path):
    """257 vehicles: one problem naming the count and the limit, and nothing else (the agents' checks,
    which grow with the square of the fleet, are not reached); 256 load."""
    from orchestrator.runtime.limits import MAX_VEHICLES

    def fleet(n: int) -> str:
        head = '[simulation]\nstop_time = 0.02\nstep = 0.01\n[[vehicles]]\nname = "L"\nrole = "leader"\n'
        head += 'plant = "auv5dof-fmi2"\n'
        body = "".join(
            f'[[vehicles]]\nname = "F{i}"\nrole = "follower"\nplant = "auv5dof-fmi2"\n'
            f"initial_state = {{ x = {-3.0 * i} }}\n"
            for i in range(1, n)
        )
        offsets = ", ".join(f"F{i} = [{-3.0 * i}, 0.0, 0.0]" for i in range(1, n))
        links = "".join(f'  {{ between = ["L", "F{i}"] }},\n' for i in range(1, n))
        return head + body + f"[formation]\noffsets = {{ {offsets} }}\n[topology]\nlinks = [\n{links}]\n"

    (line,) = problems(tmp_path, fleet(MAX_VEHICLES + 1))  # one line: nothing else was checked
    assert line.endswith(
        f"s.toml: vehicles = '<{MAX_VEHICLES + 1} vehicles>': at most {MAX_VEHICLES} vehicles"
    )
    assert len(load(tmp_path, fleet(MAX_VEHICLES)).vehicles) == MAX_VEHICLES


def test_a_shared_agent_table_s_bad_value_is_one_line_naming_the_vehicles(tmp_path):
    """chi_min > chi_max in [agent.follower.trigger]: every follower's validator refuses it, and the
    problems say it once, naming the followers; a vehicle's own bad value stays its own line."""
    quick = Path(__file__).resolve().parents[1] / "scenarios" / "examples" / "quick_formation.toml"

    def agent_problems(text: str) -> list[str]:
        (tmp_path / "a.toml").write_text(text)
        with pytest.raises(ScenarioError) as info:
            load_scenario(tmp_path / "a.toml")  # with the agents' validators
        return info.value.problems

    (line,) = agent_problems(quick.read_text().replace("chi_min = 0.2   # m", "chi_min = 0.9   # m", 1))
    assert line.endswith(
        "2 vehicles (F1, F2): agent: trigger: key 'chi_min' = 0.9 must be <= chi_max = 0.5 [m]"
    )
    own = 'name = "F2"\nagent = { trigger = { type = "dynamic", chi_min = 0.9, chi_max = 0.5 } }\n'
    (line,) = agent_problems(quick.read_text().replace('name = "F2"\n', own, 1))
    assert "vehicles[2] (F2).agent: trigger: key 'chi_min' = 0.9" in line, line


def test_a_vehicle_may_have_a_trigger_of_another_type_than_the_shared_one(tmp_path):
    """[agent.follower.trigger] is dynamic (chi_min, chi_max); F1's own periodic or static trigger
    replaces it instead of inheriting thresholds its type does not have; the same type merges."""
    quick = REPO / "scenarios" / "examples" / "quick_formation.toml"
    for own, want in (
        ('{ type = "periodic" }', {"type": "periodic"}),
        ('{ type = "static", chi = 0.3 }', {"type": "static", "chi": 0.3}),
        ("{ chi_min = 0.1 }", {"type": "dynamic", "chi_min": 0.1, "chi_max": 0.5}),
    ):
        text = quick.read_text().replace('name = "F1"\n', f'name = "F1"\nagent = {{ trigger = {own} }}\n', 1)
        (tmp_path / "own.toml").write_text(text)
        sc = load_scenario(tmp_path / "own.toml")
        trigger = sc.agent_configs()["F1"]["trigger"]
        assert {k: trigger[k] for k in want} == want, trigger
        if want["type"] != "dynamic":
            assert "chi_min" not in trigger and "chi_max" not in trigger, trigger
        assert sc.agent_configs()["F2"]["trigger"]["type"] == "dynamic"
    # a shared trigger naming no type is periodic: a vehicle's explicit periodic one merges with it
    text = quick.read_text().replace(
        'type = "dynamic"\nchi_min = 0.2   # m\nchi_max = 0.5   # m', "every = 5"
    )
    assert "every = 5" in text
    own = text.replace('name = "F1"\n', 'name = "F1"\nagent = { trigger = { type = "periodic" } }\n', 1)
    (tmp_path / "every.toml").write_text(own)
    configs = load_scenario(tmp_path / "every.toml").agent_configs()
    assert configs["F1"]["trigger"] == {"type": "periodic", "every": 5} and configs["F2"]["trigger"] == {
        "every": 5
    }
