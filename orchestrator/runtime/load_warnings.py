"""Warnings at load: settings that are each valid but cannot work together (docs/scenarios.md,
"Warnings at load"). ``scenario_warnings(scenario)`` returns one line per problem, each naming the
file, the keys and the numbers; ``auv-cosim run`` prints them before the run and ``auv-cosim
scenario check`` with the resolved scenario. They never refuse a scenario.
"""

from __future__ import annotations

import math
import sys
from itertools import combinations
from pathlib import Path

from agents.agent import validate_agent_config
from agents.messages import compact_sample, reference_message
from agents.trajectory import make_trajectory
from orchestrator.runtime.scenario import Scenario, ScenarioError, follower_topology, load_scenario


def leader_silence_s(scenario: Scenario) -> tuple[float, str]:
    """(the longest the leader can stay silent [s] (inf: no bound), why) from its trigger, its path
    and the network model (a packet's airtime bounds how often a modem can send)."""
    leader = resolved_agent(scenario, scenario.leader)
    trig, h = leader["trigger"], scenario.simulation.step
    kind = trig["type"]
    heartbeat = trig.get("max_silence")
    if kind == "periodic":
        silence, why = trig["every"] * h, f"trigger 'periodic' every = {trig['every']} steps"
    elif kind == "planned":  # the followers evaluate its plan: always fresh once they hold it
        return 0.0, "trigger 'planned'"
    else:
        chi = trig.get("chi", trig.get("chi_max", 0.5))
        accel = _max_acceleration(leader["trajectory"], scenario.simulation.stop_time)
        # a held value extrapolated with the broadcast velocity drifts by a t^2 / 2 on this path
        silence = math.sqrt(2.0 * chi / accel) if accel > 0.0 else math.inf
        why = f"trigger {kind!r} sends when its reference is {chi:g} m off the last broadcast"
        if heartbeat is not None and heartbeat < silence:
            silence, why = heartbeat, f"trigger {kind!r} max_silence = {heartbeat:g} s"
    airtime = _airtime_s(scenario)
    if airtime > silence:
        silence, why = airtime, f"the network needs {airtime:.3g} s between two packets of a modem"
    return silence, why


def resolved_agent(scenario: Scenario, name: str) -> dict:
    """The agent config of vehicle ``name`` with every default filled in."""
    v = scenario.vehicle(name)
    return validate_agent_config(v.agent, f"{scenario.path}: vehicles ({name}).agent")


def _max_acceleration(trajectory: dict, stop_time: float) -> float:
    """The largest |acceleration| of the leader's path over the run [m/s^2] (on 2001 samples)."""
    path = make_trajectory(dict(trajectory))
    best = 0.0
    for i in range(2001):
        a = path.derivatives(stop_time * i / 2000.0)[2]
        best = max(best, math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2]))
    return best


def _airtime_s(scenario: Scenario) -> float:
    """The shortest time between two packets of one modem [s] (0 for the ideal network): the
    acoustic model's packet time of a leader message (81 bytes plus the name beyond one character)."""
    if scenario.acoustic is not None:
        p = scenario.acoustic
        size = 80 + len(scenario.leader.encode()) + p.header_bytes
        return 8.0 * size / p.bit_rate_bps
    if scenario.shared_acoustic is not None:
        p = scenario.shared_acoustic
        slot = (
            p.preamble_s
            + 8.0 * p.slot_frames * p.frame_bytes / p.bit_rate_bps
            + p.max_range_m / p.sound_speed_m_s
        )
        return slot * len(scenario.vehicles) if p.mac == "tdma" else slot  # TDMA: a slot per vehicle
    return 0.0


def scenario_warnings(scenario: Scenario) -> list[str]:
    """The warning lines of the module docstring (empty: nothing found)."""
    where = str(scenario.path)
    out: list[str] = []
    followers = [(n, resolved_agent(scenario, n)) for n in scenario.followers]
    if not followers:
        return out
    silence, why = leader_silence_s(scenario)
    delay = scenario.delay_steps * scenario.simulation.step
    short: dict[float, list[str]] = {}
    for name, agent in followers:
        _nbrs, b = follower_topology(name, scenario.links, scenario.leader)
        timeout = agent["consensus"]["leader_timeout"]
        if b > 0.0 and (silence > timeout or delay > timeout):
            short.setdefault(timeout, []).append(name)
    for timeout, names in short.items():
        gap = max(silence, delay)
        reason = why if silence >= delay else f"network.delay_steps = {scenario.delay_steps} ({delay:g} s)"
        bound = f"{timeout:g} s"
        if math.isinf(gap):  # a trigger that may never fire again: no timeout waits long enough
            span, fix = "without end", f"set the leader's trigger.max_silence below {bound}"
        else:
            span = f"up to {gap:.3g} s"
            fix = (
                f"set the leader's trigger.max_silence below {bound}, or " if "trigger" in reason else ""
            ) + (f"set consensus.leader_timeout above {gap:.3g} s")
        out.append(
            f"{where}: consensus.leader_timeout = {bound} of {', '.join(names)} is shorter than the "
            f"leader's silence ({span}: {reason}); between its messages they drop the leader "
            f"and follow their neighbours' relay only: {fix}"
        )
    holds = {agent["consensus"]["hold"] for _n, agent in followers}
    if len(holds) > 1:
        mixed = ", ".join(f"{n} {agent['consensus']['hold']}" for n, agent in followers)
        out.append(f"{where}: consensus.hold differs between followers ({mixed}): use one hold for all")
    leader_kind = resolved_agent(scenario, scenario.leader)["trigger"]["type"]
    for name, agent in followers:
        trig = agent["trigger"]
        if trig.get("predictor") == "formation" and leader_kind != "planned":
            out.append(
                f"{where}: {name} trigger.predictor = 'formation' needs the leader's trigger 'planned' "
                f"(it is {leader_kind!r}): its receivers predict it with constant velocity"
            )
    out += _slot_warnings(scenario, where)
    out += _packet_warnings(scenario, where)
    return out


def _packet_warnings(scenario: Scenario, where: str) -> list[str]:
    """Under the shared acoustic channel, vehicles whose messages do not fit the modem's largest
    packet (its frames, under TDMA its slot): every one of them would be dropped (too_large). A
    predictive or planned trigger sends the compact form, any other the full form (agents/messages.py);
    a plan's size varies with its path, so the compact sample stands for it."""
    p = scenario.shared_acoustic
    if p is None:
        return []
    most = p.slot_frames if p.mac == "tdma" else p.max_frames
    out = []
    for v in scenario.vehicles:
        kind = resolved_agent(scenario, v.name)["trigger"]["type"]
        if kind in ("predictive", "planned"):
            msg = compact_sample(v.name, 0, 0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), role=v.role)
        else:
            msg = reference_message(v.name, 0, 0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, v.role)
        size = len(msg.to_wire())
        if not p.fits(size):
            out.append(
                f"{where}: every message of {v.name} ({size} bytes, {p.header_bytes} of header: "
                f"{p.frames(size)} frame(s) of {p.frame_bytes} bytes) is larger than the modem's largest "
                f"packet ({most} frame(s){' per TDMA slot' if p.mac == 'tdma' else ''}): all of them "
                "would be dropped (too_large); give it a shorter name, a predictive trigger (the compact "
                "form), or more or larger frames"
            )
    return out


def _slot_warnings(scenario: Scenario, where: str) -> list[str]:
    """Formation slots (the leader at 0, each follower at its offset, initial and after every
    formation event) closer than simulation.safety_distance_m."""
    safety = scenario.simulation.guards.safety_distance_m
    out = []
    shapes = [("[formation].offsets", dict(scenario.offsets))]
    current = dict(scenario.offsets)
    for ev in scenario.events:
        if ev.kind == "formation":
            current = {**current, **{n: tuple(d) for n, d in ev.data["offsets"].items()}}
            shapes.append((f"events[{ev.index}] (formation, t = {ev.time:g} s)", dict(current)))
    for label, offsets in shapes:
        slots = {scenario.leader: (0.0, 0.0, 0.0), **offsets}
        for (a, p), (b, q) in combinations(slots.items(), 2):
            d = math.dist(p, q)
            if d < safety:
                out.append(
                    f"{where}: {label}: the slots of {a} and {b} are {d:.3g} m apart, under "
                    f"simulation.safety_distance_m = {safety:g} m"
                )
    return out


def load_and_warn(path: Path) -> Scenario | None:
    """The scenario of ``path`` with its load warnings printed to stderr (one ``warning:`` line
    each); None, with every problem printed, when it is refused (the verbs then exit 2)."""
    try:
        scenario = load_scenario(path)
    except ScenarioError as exc:
        print(exc, file=sys.stderr)
        return None
    for line in scenario_warnings(scenario):
        print(f"warning: {line}", file=sys.stderr)
    return scenario
