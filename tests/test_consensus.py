"""Consensus trajectory generation (Eq. 34/39): convergence to the formation on a chain, and failure
without a path to the leader; time-varying topology and formation; the first-order hold."""

from __future__ import annotations

import math

import pytest

from agents.consensus import ConsensusGenerator
from agents.messages import ReferenceMessage
from agents.trajectory import make_trajectory
from agents.triggers import make_trigger

H = 0.01
OFFSETS = {"F1": (-3.0, 6.0, 0.0), "F2": (-3.0, 0.0, 0.0), "F3": (-3.0, -6.0, 0.0)}
CHAIN = {"F1": {"F2": 1.0}, "F2": {"F1": 1.0, "F3": 1.0}, "F3": {"F2": 1.0}}
START = {"F1": (3.0, 0.0, 0.0), "F2": (5.0, 2.0, 0.0), "F3": (3.0, 1.0, 0.0)}


def desired(traj, t: float, d) -> tuple[float, float, float]:
    p, v, _ = traj.derivatives(t)
    psi = math.atan2(v[1], v[0])
    c, s = math.cos(psi), math.sin(psi)
    return (p[0] + c * d[0] - s * d[1], p[1] + s * d[0] + c * d[1], p[2] + d[2])


class Swarm:
    """Followers' consensus generators and a leader on ``traj``, over links with a one-step delay."""

    def __init__(
        self,
        traj,
        *,
        neighbours=CHAIN,
        leader_links=("F1", "F2", "F3"),
        trigger=None,
        hold="zero_order",
        own="held",
        k_ij=1.0,
        k_i0=1.0,
        max_correction_speed=None,
    ):
        self.traj = traj
        self.gens = {
            n: ConsensusGenerator(
                n,
                H,
                neighbours=neighbours[n],
                leader_weight=1.0 if n in leader_links else 0.0,
                offsets=OFFSETS,
                hold=hold,
                own=own,
                k_ij=k_ij,
                k_i0=k_i0,
                max_correction_speed=max_correction_speed,
            )
            for n in OFFSETS
        }
        self.speed = {n: 0.0 for n in OFFSETS}  # |eta_ri_dot| at the last step [m/s]
        self.triggers = {n: make_trigger(trigger or {"type": "periodic"}) for n in OFFSETS}
        self.links = {frozenset((a, b)) for a, nb in neighbours.items() for b in nb}
        self.links |= {frozenset(("L", n)) for n in leader_links}
        self.pending: list[ReferenceMessage] = []
        self.sent = {n: [] for n in OFFSETS}  # steps at which each follower broadcast

    def cut(self, a: str, b: str) -> None:
        self.links.discard(frozenset((a, b)))
        for x, y in ((a, b), (b, a)):
            if x in self.gens:
                g = self.gens[x]
                g.set_topology(
                    {n: w for n, w in g.neighbours.items() if n != y}, 0.0 if y == "L" else g.leader_weight
                )

    def restore(self, a: str, b: str) -> None:
        self.links.add(frozenset((a, b)))
        for x, y in ((a, b), (b, a)):
            if x in self.gens:
                g = self.gens[x]
                if y == "L":
                    g.set_topology(g.neighbours, 1.0)
                else:
                    g.set_topology({**g.neighbours, y: 1.0}, g.leader_weight)

    def step(self, k: int) -> dict[str, float]:
        t = k * H
        inbox = sorted(self.pending, key=lambda m: (m.source, m.step))
        self.pending = []
        p, v, _ = self.traj.derivatives(t)
        self.pending.append(ReferenceMessage("L", k, t, p, v, math.atan2(v[1], v[0]), "leader"))
        dev = {}
        for n, g in self.gens.items():
            mine = [m for m in inbox if frozenset((m.source, n)) in self.links]
            out = g.step(k, t, mine, self.triggers[n], START[n])
            if out.message is not None:
                self.pending.append(out.message)
                self.sent[n].append(k)
            ref = out.reference.position
            self.speed[n] = math.hypot(*out.reference.velocity)
            dev[n] = math.dist(ref, desired(self.traj, t, g.offsets[n]))
        return dev

    def run(self, k0: int, k1: int) -> list[dict[str, float]]:
        return [self.step(k) for k in range(k0, k1)]


@pytest.fixture(scope="module")
def figure8():
    return make_trajectory({"type": "figure8_helix"})


def test_chain_converges_to_the_formation(figure8):
    swarm = Swarm(figure8)
    devs = swarm.run(0, 6000)
    initial = max(devs[1].values())
    final = max(max(d.values()) for d in devs[-1000:])  # worst over the last 10 s
    assert initial > 5.0
    assert final < 0.06, final  # ~0.03 m: the one-step-old neighbour values on a 4 m/s path
    # relative formation between followers: eta_r1 - eta_r2 = R (d_10 - d_20)
    g1, g2 = swarm.gens["F1"], swarm.gens["F2"]
    t = 5999 * H
    d1, d2 = desired(figure8, t, OFFSETS["F1"]), desired(figure8, t, OFFSETS["F2"])
    rel = [a - b for a, b in zip(g1.eta, g2.eta, strict=True)]
    assert math.dist(rel, [a - b for a, b in zip(d1, d2, strict=True)]) < 0.05


def test_follower_with_no_path_to_the_leader_does_not_converge(figure8):
    neighbours = {"F1": {"F2": 1.0}, "F2": {"F1": 1.0}, "F3": {}}
    swarm = Swarm(figure8, neighbours=neighbours, leader_links=("F1",))
    devs = swarm.run(0, 3000)
    # F2 through F1, with F1's estimate of the leader's velocity relayed: about 0.06 and 0.07 m
    assert devs[-1]["F1"] < 0.1 and devs[-1]["F2"] < 0.2
    assert devs[-1]["F3"] > 5.0  # isolated: its reference never reaches the formation


def test_single_follower_converges_at_the_rate_k_i0():
    # sign and gain check: on a straight line the deviation decays as exp(-k_i0 t) (Eq. 40)
    line = make_trajectory({"type": "line", "velocity": [1.0, 0.0, 0.0]})
    k_i0 = 0.8
    gen = ConsensusGenerator(
        "F2", H, neighbours={}, leader_weight=1.0, offsets=OFFSETS, k_i0=k_i0, own="current"
    )
    trig = make_trigger({"type": "periodic"})
    pending: list[ReferenceMessage] = []
    devs = []
    for k in range(501):
        t = k * H
        p, v, _ = line.derivatives(t)
        out = gen.step(k, t, pending, trig, (4.0, 3.0, 1.0))
        pending = [ReferenceMessage("L", k, t, p, v, 0.0, "leader")]
        devs.append(out.deviation)
    assert math.isnan(devs[0])  # no leader information yet at k = 0
    ratio = devs[500] / devs[100]
    assert ratio == pytest.approx(math.exp(-k_i0 * 4.0), rel=0.01)


def test_cut_links_are_bridged_through_the_neighbours(figure8):
    # case 2's topology change: F1-F2 and L-F3 cut from 30 to 60 s; F3 gets eta0_dot and psi_0
    # relayed by F2 and stays near the formation; everything converges again after the restore
    swarm = Swarm(figure8)
    swarm.run(0, 3000)
    swarm.cut("F1", "F2")
    swarm.cut("L", "F3")
    during = swarm.run(3000, 6000)
    swarm.restore("F1", "F2")
    swarm.restore("L", "F3")
    after = swarm.run(6000, 9000)
    assert max(d["F3"] for d in during) < 1.0
    assert max(max(d.values()) for d in after[-500:]) < 0.06


def test_formation_change_is_followed(figure8):
    swarm = Swarm(figure8)
    swarm.run(0, 3000)
    delta = {"F1": (0.0, 6.0, 5.0), "F2": (0.0, 0.0, 5.0), "F3": (0.0, -6.0, 5.0)}
    for g in swarm.gens.values():
        g.set_offsets(delta)
    devs = swarm.run(3000, 7000)
    assert max(devs[0].values()) > 4.0  # the new formation is ~5.8 m away
    assert max(devs[-1].values()) < 0.06


@pytest.mark.parametrize("limit", [None, 1.5])
def test_formation_change_with_a_correction_speed_limit(figure8, limit):
    swarm = Swarm(figure8, max_correction_speed=limit)
    swarm.run(0, 3000)
    delta = {"F1": (0.0, 6.0, 5.0), "F2": (0.0, 0.0, -5.0), "F3": (0.0, -6.0, 5.0)}
    for g in swarm.gens.values():
        g.set_offsets(delta)
    peak = 0.0
    devs = []
    for k in range(3000, 6000):
        devs.append(swarm.step(k))
        peak = max(peak, *swarm.speed.values())
    path_speed = max(math.hypot(*figure8.derivatives(k * H)[1]) for k in range(3000, 6000))
    if limit is None:
        assert peak > path_speed + 8.0  # the unsaturated consensus asks for ~20 m/s on top of the path
    else:
        assert peak < path_speed + 0.1 * 8.0 + limit  # path + offset rotation (psi0_dot |d|) + limit
    assert max(devs[-1].values()) < 0.06


def test_first_order_hold_needs_far_fewer_broadcasts(figure8):
    zoh = Swarm(figure8, trigger={"type": "static", "chi": 0.2})
    foh = Swarm(figure8, trigger={"type": "static", "chi": 0.2}, hold="first_order")
    dz = zoh.run(0, 6000)
    df = foh.run(0, 6000)
    n_zoh = sum(len(s) for s in zoh.sent.values())
    n_foh = sum(len(s) for s in foh.sent.values())
    assert n_foh < 0.3 * n_zoh, (n_foh, n_zoh)
    assert max(max(d.values()) for d in df[-1000:]) < 0.3
    assert max(max(d.values()) for d in dz[-1000:]) < 0.3


def test_reset_replays_bit_for_bit(figure8):
    swarm = Swarm(figure8, trigger={"type": "dynamic"})
    first = swarm.run(0, 500)
    for g in swarm.gens.values():
        g.reset()
    for t in swarm.triggers.values():
        t.reset()
    swarm.pending = []
    assert swarm.run(0, 500) == first


def test_bad_modes_name_the_value():
    with pytest.raises(ValueError, match="own = 'mine'"):
        ConsensusGenerator("F1", H, neighbours={}, leader_weight=1.0, offsets=OFFSETS, own="mine")
    with pytest.raises(ValueError, match=r"hold = 'cubic'.*zero_order"):
        ConsensusGenerator("F1", H, neighbours={}, leader_weight=1.0, offsets=OFFSETS, hold="cubic")
