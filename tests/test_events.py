"""The event schedule: landing step, topology events with time-varying weights, formation changes."""

import math

import numpy as np
import pytest

from orchestrator.runtime.events import EventSchedule, topology_event
from orchestrator.runtime.network import Network
from orchestrator.runtime.scenario import Event, Link

NAMES = ("L", "F1", "F2", "F3")
LINKS = (
    Link("L", "F1", 1.0),
    Link("L", "F2", 1.0),
    Link("L", "F3", 2.0),
    Link("F1", "F2", 0.5),
    Link("F2", "F3", 1.0),
)
OFFSETS = {"F1": (-3.0, 6.0, 0.0), "F2": (-3.0, 0.0, 0.0), "F3": (-3.0, -6.0, 0.0)}


def make():
    net = Network(
        vehicles=NAMES, links=[(lk.a, lk.b) for lk in LINKS], rng=np.random.default_rng(0), leader="L"
    )
    return net


def test_topology_event_lists_up_neighbours_and_leader_weight():
    net = make()
    ev = topology_event("F3", net, LINKS, "L")
    assert ev.kind == "topology"
    assert ev.data == {"neighbours": {"F2": 1.0}, "leader_weight": 2.0}
    net.set_link("L", "F3", False)
    assert topology_event("F3", net, LINKS, "L").data == {"neighbours": {"F2": 1.0}, "leader_weight": 0.0}


def test_link_events_change_network_and_notify_both_followers():
    net = make()
    events = [
        Event(120.0, 12000, "link_down", {"between": ["F1", "F2"]}, 0),
        Event(120.0, 12000, "link_down", {"between": ["L", "F3"]}, 1),
        Event(150.0, 15000, "link_up", {"between": ["F1", "F2"]}, 2),
    ]
    sched = EventSchedule(events, LINKS, "L", ("F1", "F2", "F3"), OFFSETS)
    assert sched.apply(11999, 119.99, network=net, host=None, plants={}) == {}
    out = sched.apply(12000, 120.0, network=net, host=None, plants={})
    assert not net.is_up("F1", "F2") and not net.is_up("L", "F3") and net.is_up("F2", "F3")
    assert set(out) == {"F1", "F2", "F3"}
    assert out["F1"][0].data == {"neighbours": {}, "leader_weight": 1.0}
    assert out["F2"][0].data == {"neighbours": {"F3": 1.0}, "leader_weight": 1.0}
    assert out["F3"][0].data == {"neighbours": {"F2": 1.0}, "leader_weight": 0.0}
    out = sched.apply(15000, 150.0, network=net, host=None, plants={})
    assert net.is_up("F1", "F2")
    assert out["F2"][0].data["neighbours"] == {"F1": 0.5, "F3": 1.0}
    assert [a.kind for a in sched.applied] == ["link_down", "link_down", "link_up"]


def test_link_up_keeps_failed_vehicles_links_down():
    net = make()
    net.set_link("F1", "F2", False)
    sched = EventSchedule(
        [Event(1.0, 100, "link_up", {"between": ["F1", "F2"]}, 0)], LINKS, "L", ("F1", "F2", "F3"), OFFSETS
    )
    sched.apply(100, 1.0, network=net, host=None, plants={}, inactive={"F1"})
    assert not net.is_up("F1", "F2")


def test_formation_event_goes_to_every_follower_and_updates_history():
    net = make()
    delta = {"F1": [0.0, 6.0, 5.0], "F2": [0.0, 0.0, -5.0], "F3": [0.0, -6.0, 5.0]}
    sched = EventSchedule(
        [Event(100.0, 10000, "formation", {"offsets": delta}, 0)], LINKS, "L", ("F1", "F2", "F3"), OFFSETS
    )
    out = sched.apply(10000, 100.0, network=net, host=None, plants={})
    for n in ("F1", "F2", "F3"):
        assert out[n][0].kind == "formation"
        assert out[n][0].data["offsets"] == delta
    assert sched.offset_history["F2"] == [(0, (-3.0, 0.0, 0.0)), (10000, (0.0, 0.0, -5.0))]
    assert "L" not in out


def test_set_parameter_on_agent_becomes_an_agent_event():
    sched = EventSchedule(
        [
            Event(
                2.0,
                200,
                "set_parameter",
                {"vehicle": "F2", "target": "agent", "name": "trigger.sigma", "value": 0.3},
                0,
            )
        ],
        LINKS,
        "L",
        ("F1", "F2", "F3"),
        OFFSETS,
    )
    out = sched.apply(200, 2.0, network=make(), host=None, plants={})
    assert out["F2"][0].kind == "set_parameter"
    assert out["F2"][0].data == {"key": "trigger.sigma", "value": 0.3}


@pytest.mark.parametrize(
    "time,h,step",
    [(120.0, 0.01, 12000), (0.3, 0.1, 3), (0.005, 0.01, 1), (0.0, 0.01, 0), (1.0000001, 0.01, 101)],
)
def test_event_lands_on_first_step_at_or_after_its_time(tmp_path, time, h, step):
    from orchestrator.runtime.scenario import load_scenario

    f = tmp_path / "s.toml"
    f.write_text(f"""
[simulation]
stop_time = 200.0
step = {h}
[[vehicles]]
name = "L"
role = "leader"
plant = "auv5dof-fmi2"
[[vehicles]]
name = "F1"
role = "follower"
plant = "auv5dof-fmi2"
[formation]
offsets = {{ F1 = [-3, 0, 0] }}
[topology]
links = [{{ between = ["L", "F1"] }}]
[[events]]
time = {time!r}
kind = "link_down"
between = ["L", "F1"]
""")
    sc = load_scenario(f, check_agents=False)
    assert sc.events[0].step == step
    assert step * h >= time - 1e-9 and (step == 0 or (step - 1) * h < time)
    assert math.isclose(sc.simulation.steps * h, 200.0)
