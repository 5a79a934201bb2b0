"""The network model: delay, loss reproducible with a seed, link cuts on exactly one link."""

import numpy as np
import pytest

from agents.messages import ReferenceMessage
from orchestrator.runtime.network import ChannelParams, Network

NAMES = ("L", "F1", "F2", "F3")
LINKS = [("L", "F1"), ("L", "F2"), ("L", "F3"), ("F1", "F2"), ("F2", "F3")]


def msg(src: str, k: int) -> ReferenceMessage:
    return ReferenceMessage(
        source=src,
        step=k,
        t=k * 0.01,
        position=(k, 0.0, 0.0),
        velocity=(1.0, 0.0, 0.0),
        role="leader" if src == "L" else "follower",
    )


def make(seed: int = 0, **kw) -> Network:
    return Network(vehicles=NAMES, links=LINKS, rng=np.random.default_rng(seed), leader="L", **kw)


def test_leader_listens_to_nobody_and_followers_both_ways():
    net = make()
    net.send(0, 0.0, msg("F2", 0))
    assert set(net.deliver(1, 0.01)) == {"F1", "F3"}
    net.send(1, 0.01, msg("L", 1))
    assert set(net.deliver(2, 0.02)) == {"F1", "F2", "F3"}
    assert ("F1", "L") not in net.per_channel


def test_delay_in_steps_and_inbox_order():
    net = make(default=ChannelParams(delay_steps=3))
    net.send(5, 0.05, msg("F2", 5))
    net.send(5, 0.05, msg("L", 5))
    for k in (6, 7):
        assert net.deliver(k, k * 0.01) == {}
    inbox = net.deliver(8, 0.08)
    # ordered by (source in vehicle order, send step)
    assert [m.source for m in inbox["F1"]] == ["L", "F2"]
    assert net.deliver(8, 0.08) == {}


def test_inbox_ordered_by_send_step_with_per_link_delays():
    net = make(
        default=ChannelParams(delay_steps=2),
        overrides={frozenset(("F1", "F2")): ChannelParams(delay_steps=1)},
    )
    net.send(0, 0.0, msg("F2", 0))  # to F1 at 1 (override), to F3 at 2
    net.send(1, 0.01, msg("F2", 1))  # to F1 at 2, to F3 at 3
    net.send(1, 0.01, msg("F1", 1))  # to F2 at 2
    assert [m.step for m in net.deliver(1, 0.01)["F1"]] == [0]
    got = net.deliver(2, 0.02)
    assert [m.step for m in got["F1"]] == [1]
    assert [(m.source, m.step) for m in got["F3"]] == [("F2", 0)]


def test_link_cut_stops_exactly_that_link_from_that_step_and_resumes():
    net = make()
    delivered = {}  # (src, dst) -> steps at which messages sent were delivered
    for k in range(30):
        if k == 10:
            net.set_link("F1", "F2", False)
        if k == 20:
            net.set_link("F1", "F2", True)
        for src, inbox in net.deliver(k, k * 0.01).items():
            for m in inbox:
                delivered.setdefault((m.source, src), []).append(m.step)
        for s in NAMES:
            net.send(k, k * 0.01, msg(s, k))
    f1f2 = delivered[("F1", "F2")]
    assert f1f2 == [*range(0, 10), *range(20, 29)]
    assert delivered[("F2", "F1")] == f1f2
    assert delivered[("F2", "F3")] == list(range(29))  # untouched link
    assert delivered[("L", "F1")] == list(range(29))
    c = net.per_channel[("F1", "F2")]
    assert (c.sent, c.dropped_link_down, c.delivered) == (30, 10, 19)


def test_in_flight_message_survives_a_cut():
    net = make(default=ChannelParams(delay_steps=5))
    net.send(0, 0.0, msg("F1", 0))
    net.set_link("F1", "F2", False)
    assert [m.step for m in net.deliver(5, 0.05)["F2"]] == [0]


def _losses(seed: int) -> list[tuple]:
    net = make(seed, default=ChannelParams(loss=0.3))
    for k in range(200):
        for s in NAMES:
            net.send(k, k * 0.01, msg(s, k))
    return [(r.step, r.source, r.destination) for r in net.log if r.outcome == "lost"]


def test_loss_reproducible_with_seed_and_near_probability():
    a, b, c = _losses(7), _losses(7), _losses(8)
    assert a == b
    assert a != c
    offered = 200 * 7  # channels per step: L -> 3 followers, F1 -> F2, F2 -> F1 and F3, F3 -> F2
    assert 0.25 < len(a) / offered < 0.35


def test_counts_bytes_and_log():
    net = make()
    m = msg("L", 0)
    net.send(0, 0.0, m)
    size = len(m.to_wire())
    assert net.broadcasts["L"] == [0]
    assert net.broadcast_bytes["L"] == size
    assert net.per_source["L"].bytes == 3 * size
    net.deliver(1, 0.01)
    outcomes = [r.outcome for r in net.take_log()]
    assert outcomes.count("sent") == 3 and outcomes.count("delivered") == 3
    assert net.totals()["delivered"] == 3
    assert net.take_log() == []


def test_bad_links_and_parameters_rejected():
    with pytest.raises(ValueError, match="unknown vehicle 'F9'"):
        Network(vehicles=NAMES, links=[("F1", "F9")], rng=np.random.default_rng(0))
    with pytest.raises(ValueError, match="delay_steps"):
        make(default=ChannelParams(delay_steps=0))
    with pytest.raises(ValueError, match="no link F1-F3"):
        make().set_link("F1", "F3", False)
