"""The acoustic channel model (orchestrator/runtime/network.py, model = "acoustic"): range- and size-dependent
delay, the half-duplex modem, range-dependent loss reproducible with the seed, "ideal" unchanged, and
[network] validation."""

import math
from pathlib import Path

import numpy as np
import pytest

from agents.messages import ReferenceMessage
from orchestrator.runtime.master import run_scenario
from orchestrator.runtime.network import AcousticParams, ChannelParams, Network
from orchestrator.runtime.scenario import ScenarioError, load_scenario

REPO = Path(__file__).resolve().parents[1]
QUICK = REPO / "scenarios" / "examples" / "quick_formation.toml"
NAMES = ("L", "F1", "F2", "F3")
LINKS = [("L", "F1"), ("L", "F2"), ("L", "F3"), ("F1", "F2"), ("F2", "F3")]
H = 0.01  # step [s]


def msg(src: str, k: int) -> ReferenceMessage:
    return ReferenceMessage(
        source=src,
        step=k,
        t=k * H,
        position=(k, 0.0, 0.0),
        velocity=(1.0, 0.0, 0.0),
        role="leader" if src == "L" else "follower",
    )


def make(acoustic: AcousticParams, seed: int = 0, loss: float = 0.0) -> Network:
    return Network(
        vehicles=NAMES,
        links=LINKS,
        rng=np.random.default_rng(seed),
        leader="L",
        default=ChannelParams(1, loss),
        step_s=H,
        acoustic=acoustic,
    )


def run_steps(net: Network, steps: int, positions: dict, sends: dict[int, list[str]]) -> dict:
    """Step the network: deliver, then send; returns {(dst, src, send step): arrival step}."""
    arrivals = {}
    for k in range(steps):
        for dst, box in net.deliver(k, k * H, positions).items():
            for m in box:
                arrivals[(dst, m.source, m.step)] = k
        for src in sends.get(k, ()):
            net.send(k, k * H, msg(src, k))
    return arrivals


def test_delay_grows_with_range_as_computed():
    ac = AcousticParams(bit_rate_bps=8000.0, range_50_m=1e5)  # short packets, no range loss to speak of
    net = make(ac)
    pos = {"L": (0.0, 0.0, 0.0), "F1": (150.0, 0.0, 0.0), "F2": (0.0, 300.0, 0.0), "F3": (0.0, 0.0, 1500.0)}
    arrivals = run_steps(net, 200, pos, {0: ["L"]})
    size = len(msg("L", 0).to_wire())
    assert size == 81
    t_p = 8 * (size + 8) / 8000.0  # s
    for dst, r in (("F1", 150.0), ("F2", 300.0), ("F3", 1500.0)):
        expected = math.ceil(round((r / 1500.0 + t_p) / H, 9))
        assert arrivals[(dst, "L", 0)] == expected, dst
    assert [arrivals[(d, "L", 0)] for d in ("F1", "F2", "F3")] == [19, 29, 109]
    # the same packet size at zero range still takes at least its own duration, and >= 1 step
    assert ac.delay_steps(0.0, size, H) == math.ceil(round(t_p / H, 9)) == 9
    assert AcousticParams(bit_rate_bps=1e9).delay_steps(0.0, size, H) == 1


def test_busy_modem_keeps_only_the_newest_waiting_packet():
    ac = AcousticParams()  # 80 bit/s: a follower's 84 + 8 bytes take 9.2 s = 920 steps
    net = make(ac)
    pos = {n: (10.0 * i, 0.0, 0.0) for i, n in enumerate(NAMES)}
    assert ac.busy_steps(84, H) == 920
    arrivals = run_steps(net, 2000, pos, {0: ["F2"], 1: ["F2"], 2: ["F2"]})
    f2 = net.per_source["F2"]
    assert f2.sent == 6 and f2.packets == 2  # 3 broadcasts x 2 channels offered, 2 packets on the air
    assert f2.dropped_busy == 2  # the step-1 broadcast, superseded by step 2's, on both channels
    # step 0 leaves at once; step 2's waits for the modem (free at 920) and leaves then
    d0 = ac.delay_steps(10.0, 84, H)
    assert arrivals[("F1", "F2", 0)] == d0 == 921
    assert arrivals[("F1", "F2", 2)] == 920 + d0
    assert ("F1", "F2", 1) not in arrivals
    log = net.take_log()
    outcomes = [(r.step, r.destination, r.outcome, r.send_step) for r in log if r.outcome != "sent"]
    assert (2, "F1", "dropped_busy", 1) in outcomes and (2, "F3", "dropped_busy", 1) in outcomes
    tot = net.totals()
    assert tot["dropped_busy"] == 2 and tot["packets"] == 2
    assert tot["sent"] == tot["delivered"] + tot["dropped_busy"] + tot["lost"] + tot["dropped_link_down"]


def test_busy_modem_drop_policy_drops_the_new_broadcast():
    net = make(AcousticParams(busy_policy="drop"))
    pos = {n: (10.0 * i, 0.0, 0.0) for i, n in enumerate(NAMES)}
    arrivals = run_steps(net, 1900, pos, {0: ["F2"], 1: ["F2"], 919: ["F2"], 920: ["F2"]})
    f2 = net.per_source["F2"]
    assert f2.packets == 2 and f2.dropped_busy == 4  # steps 1 and 919 dropped, 2 copies each
    assert {s for (_d, _src, s) in arrivals} == {0, 920}


def test_link_down_is_judged_when_the_packet_starts():
    net = make(AcousticParams())
    pos = {n: (10.0 * i, 0.0, 0.0) for i, n in enumerate(NAMES)}
    net.set_positions(pos)
    net.send(0, 0.0, msg("F2", 0))
    net.send(1, H, msg("F2", 1))  # waits
    net.set_link("F1", "F2", False)  # down before the waiting packet starts at 920
    arrivals = run_steps(net, 2000, pos, {})
    assert ("F1", "F2", 0) in arrivals and ("F1", "F2", 1) not in arrivals and ("F3", "F2", 1) in arrivals
    assert net.per_channel[("F2", "F1")].dropped_link_down == 1


def lossy_run(seed: int) -> tuple[list, Network]:
    ac = AcousticParams(bit_rate_bps=1e6)  # packets shorter than a step: the modem is free every step
    net = make(ac, seed=seed, loss=0.1)
    pos = {"L": (0.0, 0.0, 0.0), "F1": (2000.0, 0.0, 0.0), "F2": (0.0, 1500.0, 0.0), "F3": (0.0, 0.0, 4500.0)}
    run_steps(net, 3000, pos, {k: ["L"] for k in range(3000)})
    return [(r.step, r.destination, r.outcome) for r in net.take_log()], net


def test_range_loss_reproducible_with_seed_and_near_the_curve():
    a, net = lossy_run(7)
    b, _ = lossy_run(7)
    c, _ = lossy_run(8)
    assert a == b and a != c
    ac = net.acoustic
    for dst, r in (("F1", 2000.0), ("F2", 1500.0)):
        p = 1 - 0.9 * (1 - ac.packet_error(r))
        lost = net.per_channel[("L", dst)].lost / 3000
        assert abs(lost - p) < 4 * math.sqrt(p * (1 - p) / 3000), (dst, lost, p)
    assert ac.packet_error(2000.0) == 0.5 and ac.packet_error(4500.0) == 1.0
    assert net.per_channel[("L", "F3")].lost == 3000  # beyond max_range_m: all lost


def test_beyond_max_range_takes_no_draw():
    net = make(AcousticParams(bit_rate_bps=1e6), seed=3)
    far = {"L": (0.0, 0.0, 0.0), "F1": (5000.0, 0.0, 0.0), "F2": (6000.0, 0.0, 0.0), "F3": (7000.0, 0.0, 0.0)}
    run_steps(net, 10, far, {k: ["L"] for k in range(10)})
    assert net.per_source["L"].lost == 30
    assert net.rng.random() == np.random.default_rng(3).random()  # the generator was not touched


def test_missing_positions_named():
    net = make(AcousticParams())
    with pytest.raises(ValueError, match="no position for 'L'"):
        net.send(0, 0.0, msg("L", 0))


@pytest.mark.parametrize(
    ("kw", "text"),
    [
        ({"bit_rate_bps": 0.0}, r"network.acoustic.bit_rate_bps = 0.0: must be a number in \(0, inf\)"),
        ({"header_bytes": -1}, r"network.acoustic.header_bytes = -1: must be an integer in \[0, inf\)"),
        ({"busy_policy": "queue"}, "network.acoustic.busy_policy = 'queue': valid: keep_newest, drop"),
    ],
)
def test_bad_acoustic_params_rejected_by_the_network(kw, text):
    with pytest.raises(ValueError, match=text):
        make(AcousticParams(**kw))


# scenarios --------------------------------------------------------------------------------------
def quick(tmp_path: Path, network: str, stop_time: float = 1.0, name: str = "s.toml") -> Path:
    """The quick scenario cut to stop_time s, without its events, its [network] replaced."""
    text = QUICK.read_text().replace("stop_time = 20.0", f"stop_time = {stop_time}")
    text = text[: text.index("[[events]]")] + '\n[failure]\npolicy = "stop"\n'
    old = "[network]\ndelay_steps = 1\nloss = 0.0\n"
    assert old in text
    f = tmp_path / name
    f.write_text(text.replace(old, network))
    return f


@pytest.mark.parametrize(
    ("network", "key", "valid"),
    [
        ('[network]\nmodel = "radio"\n', "network.model", "valid: ideal, acoustic"),
        (
            '[network]\nmodel = "acoustic"\n[network.acoustic]\nbit_rate_bps = -80\n',
            "network.acoustic.bit_rate_bps",
            "must be in (0.0, inf)",
        ),
        (
            '[network]\nmodel = "acoustic"\n[network.acoustic]\nsound_speed_m_s = 0\n',
            "network.acoustic.sound_speed_m_s",
            "must be in (0.0, inf)",
        ),
        (
            '[network]\nmodel = "acoustic"\n[network.acoustic]\nheader_bytes = 2.5\n',
            "network.acoustic.header_bytes",
            "must be an integer",
        ),
        (
            '[network]\nmodel = "acoustic"\n[network.acoustic]\nbusy_policy = "fifo"\n',
            "network.acoustic.busy_policy",
            "valid: keep_newest, drop",
        ),
        (
            '[network]\nmodel = "acoustic"\n[network.acoustic]\nbitrate = 80\n',
            "network.acoustic.bitrate",
            "valid keys: sound_speed_m_s, bit_rate_bps",
        ),
        (
            "[network]\n[network.acoustic]\nbit_rate_bps = 80\n",
            "network.acoustic",
            'only valid with network.model = "acoustic"',
        ),
    ],
)
def test_bad_network_values_name_the_key_and_the_valid_range(tmp_path, network, key, valid):
    with pytest.raises(ScenarioError) as info:
        load_scenario(quick(tmp_path, network), check_agents=False)
    assert any(f"{key} = " in p and valid in p for p in info.value.problems), info.value.problems


def test_ideal_model_is_bit_identical_to_no_model(tmp_path):
    base = load_scenario(quick(tmp_path, "[network]\ndelay_steps = 1\nloss = 0.0\n", name="a.toml"))
    ideal = load_scenario(
        quick(tmp_path, '[network]\nmodel = "ideal"\ndelay_steps = 1\nloss = 0.0\n', name="b.toml")
    )
    assert base.acoustic is None and ideal.acoustic is None
    run_scenario(base, out_dir=tmp_path / "a")
    run_scenario(ideal, out_dir=tmp_path / "b")
    for f in ("timeseries.csv", "messages.csv"):
        assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes(), f
    a_toml = (tmp_path / "a" / "scenario.toml").read_text().replace("a.toml", "X")
    b_toml = (tmp_path / "b" / "scenario.toml").read_text().replace("b.toml", "X")
    assert a_toml == b_toml and "model" not in a_toml
    import json

    net = json.loads((tmp_path / "b" / "summary.json").read_text())["network"]
    assert "dropped_busy" not in net and net["sent"] > 0


def test_acoustic_run_passes_positions_and_counts_busy_drops(tmp_path):
    f = quick(tmp_path, '[network]\nmodel = "acoustic"\n[network.acoustic]\nbit_rate_bps = 5400.0\n')
    sc = load_scenario(f)
    res = run_scenario(sc, out_dir=tmp_path / "run")
    assert res.completed
    net = res.summary["network"]
    lead = res.summary["vehicles"]["L"]
    # the leader offers a broadcast every step; an 89-byte packet at 5400 bit/s keeps the modem 14 steps
    assert sc.acoustic.busy_steps(81, 0.01) == 14
    assert lead["broadcasts"] == 100 and lead["network"]["packets"] == math.ceil(100 / 14)
    assert net["dropped_busy"] > 0 and "links" in net
    again = run_scenario(sc, out_dir=tmp_path / "run2")
    assert again.summary["network"] == net
    csvs = [(tmp_path / d / "messages.csv").read_bytes() for d in ("run", "run2")]
    assert csvs[0] == csvs[1]
    assert 'model = "acoustic"' in (tmp_path / "run" / "scenario.toml").read_text()
