"""The agent API: a leader and three followers in closed loop with the numpy reference plant; events;
diagnostics; configuration errors that name the key and the bad value."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from agents.agent import AGENT_DIAGNOSTICS, FollowerAgent, LeaderAgent, make_agent, validate_agent_config
from agents.messages import AgentEvent, Command, Measurement, ReferenceMessage
from tests.auv_reference import rk4_step

H = 0.01
OFFSETS = {"F1": [-3.0, 6.0, 0.0], "F2": [-3.0, 0.0, 0.0], "F3": [-3.0, -6.0, 0.0]}
CHAIN = {"F1": {"F2": 1.0}, "F2": {"F1": 1.0, "F3": 1.0}, "F3": {"F2": 1.0}}
HELIX = {"type": "helix", "radius": 40.0, "omega": 0.04, "dive_rate": 0.1}


def leader_config(**extra) -> dict:
    return {"name": "L", "role": "leader", "step": H, "trajectory": dict(HELIX), **extra}


def follower_config(name: str, **extra) -> dict:
    return {
        "name": name,
        "role": "follower",
        "step": H,
        "neighbours": dict(CHAIN[name]),
        "leader_weight": 1.0,
        "offsets": copy.deepcopy(OFFSETS),
        **extra,
    }


def run_formation(trigger: dict, seconds: float):
    """Leader + F1..F3 on the numpy plant; broadcasts delivered at k + 1 to linked vehicles."""
    agents = {"L": make_agent(leader_config())}
    for n in OFFSETS:
        agents[n] = make_agent(follower_config(n, trigger=trigger))
    state = {
        "L": [0, 0, 0, 0, 0, 1.0, 0, 0, 0, 0],
        "F1": [-2, 5, 0, 0, 0, 1.0, 0, 0, 0, 0],
        "F2": [-4, 1, 0, 0, 0, 1.0, 0, 0, 0, 0],
        "F3": [-3, -9, 0, 0, 0, 1.0, 0, 0, 0, 0],
    }
    state = {n: np.array(s, dtype=float) for n, s in state.items()}
    links = {frozenset(("L", n)) for n in OFFSETS} | {frozenset(("F1", "F2")), frozenset(("F2", "F3"))}
    pending: list[ReferenceMessage] = []
    errors = []
    leader_traj = agents["L"].trajectory
    for k in range(round(seconds / H)):
        t = k * H
        inbox = sorted(pending, key=lambda m: (m.source, m.step))
        pending = []
        commands = {}
        for n, agent in agents.items():
            mine = [m for m in inbox if frozenset((m.source, n)) in links]
            commands[n], outbox = agent.step(k, t, Measurement.from_sequence(state[n]), mine)
            assert isinstance(commands[n], Command)
            pending += outbox
        for n in agents:
            state[n] = rk4_step(state[n], commands[n].as_tuple(), (0.0,) * 5, H)
        # formation error of each vehicle at t_{k+1}: eta_i - (eta_0 + R(psi_0) d_i0)
        p, v, _ = leader_traj.derivatives(t + H)
        psi = math.atan2(v[1], v[0])
        c, s = math.cos(psi), math.sin(psi)
        row = {"L": float(np.linalg.norm(state["L"][:3] - p))}
        for n, (dx, dy, dz) in OFFSETS.items():
            want = (p[0] + c * dx - s * dy, p[1] + s * dx + c * dy, p[2] + dz)
            row[n] = float(np.linalg.norm(state[n][:3] - want))
        errors.append(row)
    return agents, errors


def test_leader_and_followers_converge_to_the_formation_in_closed_loop():
    agents, errors = run_formation({"type": "dynamic"}, 20.0)
    assert errors[0]["F3"] > 2.5
    final = {n: max(e[n] for e in errors[-200:]) for n in errors[0]}  # worst over the last 2 s
    assert all(v < 0.4 for v in final.values()), final  # ~0.13-0.2 m
    for n in OFFSETS:
        fired = agents[n].records
        assert fired[0].reason == "initial"
        assert 20 < len(fired) < 0.2 * 2000  # a few hundred broadcasts, against 2000 periodic
    assert len(agents["L"].records) == 2000  # the leader broadcasts every step


def test_diagnostics_follow_the_names():
    agent = make_agent(follower_config("F2", trigger={"type": "static", "chi": 0.2}))
    assert agent.diagnostic_names[: len(AGENT_DIAGNOSTICS)] == AGENT_DIAGNOSTICS
    assert {"ud", "qd", "rd"} <= set(agent.diagnostic_names)
    m = Measurement(1.0, 2.0, 3.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0)
    for k in range(3):  # the leader's broadcast of step k - 1 arrives at step k
        lead = ReferenceMessage(
            "L", k - 1, (k - 1) * H, (4.0 + (k - 1) * H, 2.0, 3.0), (1.0, 0.0, 0.0), 0.0, "leader"
        )
        agent.step(k, k * H, m, [lead] if k else [])
    d = dict(zip(agent.diagnostic_names, agent.diagnostics(), strict=True))
    assert len(agent.diagnostics()) == len(agent.diagnostic_names)
    ref = (d["ref_x"], d["ref_y"], d["ref_z"])
    assert ref[0] > 1.0 and ref[1:] == (2.0, 3.0)  # pulled towards eta_0 + d_20 = (1.02, 2, 3)
    # Eq. 39: eta0_dot - k_i0 (H_i - eta_0 - d_20), H_i = the value broadcast at k = 0 (x = 1)
    assert (d["ref_vx"], d["ref_vy"], d["ref_vz"]) == pytest.approx((1.0 - (1.0 - 1.02), 0.0, 0.0))
    assert d["consensus_error"] == pytest.approx(math.dist(ref, (4.02 - 3.0, 2.0, 3.0)))
    assert d["trigger_threshold"] == 0.2 and d["triggered"] == 0.0


def test_events_change_topology_formation_and_parameters():
    agent = make_agent(follower_config("F1", trigger={"type": "dynamic"}))
    assert isinstance(agent, FollowerAgent)
    agent.apply_event(AgentEvent("topology", {"neighbours": {}, "leader_weight": 0.5}))
    assert agent.consensus.neighbours == {} and agent.consensus.leader_weight == 0.5
    agent.apply_event(AgentEvent("formation", {"offsets": {"F1": [0, 6, 5]}}))
    assert agent.consensus.offsets["F1"] == (0.0, 6.0, 5.0)
    assert agent.consensus.offsets["F2"] == (-3.0, 0.0, 0.0)  # the others are kept
    agent.apply_event(AgentEvent("set_parameter", {"key": "trigger.chi_min", "value": 0.1}))
    assert agent.trigger.chi_min == 0.1
    agent.apply_event(AgentEvent("set_parameter", {"key": "consensus.k_i0", "value": 2.0}))
    assert agent.consensus.k_i0 == 2.0
    with pytest.raises(ValueError, match=r"'trigger.chi_min' = -1.*>= 0|'chi_min' = -1"):
        agent.apply_event(AgentEvent("set_parameter", {"key": "trigger.chi_min", "value": -1}))
    with pytest.raises(ValueError, match=r"'tracking.k_x' is not valid; valid: consensus.k_ij"):
        agent.apply_event(AgentEvent("set_parameter", {"key": "tracking.k_x", "value": 1}))
    with pytest.raises(ValueError, match="'F9' has no formation offset"):
        agent.apply_event(AgentEvent("topology", {"neighbours": {"F9": 1.0}}))
    with pytest.raises(ValueError, match="event kind 'explode' is not valid"):
        agent.apply_event(AgentEvent("explode", {}))
    leader = make_agent(leader_config())
    assert isinstance(leader, LeaderAgent)
    leader.apply_event(AgentEvent("topology", {"neighbours": {"F1": 1.0}}))  # the leader listens to nobody


def test_reset_replays_bit_for_bit():
    agent = make_agent(follower_config("F2", trigger={"type": "dynamic"}))
    m = Measurement(-3.0, 0.5, 0.0, 0.0, 0.1, 1.0, 0.0, 0.0, 0.0, 0.0)

    def go():
        out = []
        for k in range(200):
            t = k * H
            lead = ReferenceMessage("L", k - 1, t - H, (t, 0.0, 0.0), (1.0, 0.0, 0.0), 0.0, "leader")
            cmd, box = agent.step(k, t, m, [lead] if k else [])
            out.append((cmd, tuple(box), agent.diagnostics()))
        return out

    first = go()
    agent.reset()
    assert repr(go()) == repr(first)  # repr: nan compares unequal to itself


@pytest.mark.parametrize(
    ("mutate", "words"),
    [
        (lambda c: c.update(role="wingman"), ["'role'", "'wingman'", "leader, follower"]),
        (lambda c: c.pop("step"), ["'step'", "required"]),
        (lambda c: c.update(step=-0.01), ["'step'", "-0.01", "> 0"]),
        (lambda c: c.update(trajectory={"type": "line"}), ["unknown key(s) ['trajectory']", "leader role"]),
        (lambda c: c.update(trigger={"type": "often"}), ["trigger", "'often'", "periodic, static, dynamic"]),
        (lambda c: c["offsets"].pop("F3"), ["'offsets.F3' is missing", "F1, F2"]),
        (lambda c: c.update(leader_weight="high"), ["'leader_weight'", "'high'"]),
        (lambda c: c["neighbours"].update(F1=-1.0), ["'neighbours.F1'", "-1.0", ">= 0"]),
        (lambda c: c.update(consensus={"k_ij": 1.0, "gain": 2}), ["consensus.gain", "consensus.k_ij"]),
        (lambda c: c.update(consensus={"hold": "linear"}), ["'consensus.hold'", "'linear'", "zero_order"]),
        (
            lambda c: c.update(consensus={"initial_reference": "leader"}),
            ["initial_reference", "'leader'", "own_position"],
        ),
        (lambda c: c.update(tracking={"method": "pid"}), ["tracking", "'pid'", "fosmo-fotsmc"]),
    ],
)
def test_follower_config_errors_name_key_and_value(mutate, words):
    config = follower_config("F2")
    mutate(config)
    with pytest.raises(ValueError) as info:
        validate_agent_config(config, where="case2.toml: vehicles[2] (F2).agent")
    message = str(info.value)
    assert message.startswith("case2.toml: vehicles[2] (F2).agent"), message
    for word in words:
        assert word in message, message


def test_leader_config_errors_name_key_and_value():
    config = leader_config()
    del config["trajectory"]
    with pytest.raises(ValueError, match="'trajectory' is required for the leader"):
        validate_agent_config(config, where="x")
    with pytest.raises(ValueError, match=r"unknown key\(s\) \['offsets'\].*follower role"):
        validate_agent_config({**leader_config(), "offsets": {}}, where="x")
    with pytest.raises(ValueError, match=r"trajectory.*'spiral'"):
        validate_agent_config(leader_config(trajectory={"type": "spiral"}), where="x")
