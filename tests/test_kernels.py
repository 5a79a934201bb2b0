"""The compiled tracker (agents/kernels.py) against the reference parts (agents/kinematics.py,
observers.py, controllers.py, fractional.py): bit-identical commands and diagnostics over closed-loop
runs of case 1 with the reference plant, for the four shipped methods and the switches the kernel
covers; the configurations it does not cover run on the reference."""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from agents.agent import make_agent
from agents.consensus import ConsensusGenerator
from agents.kernels import KERNEL_ENV
from agents.messages import AgentEvent, Measurement, ReferenceMessage
from agents.tracking import make_tracker
from agents.trajectory import make_trajectory, plan_message
from agents.triggers import make_trigger
from tests.auv_reference import AUVParams, rk4_step
from tests.test_tracking import CASE1_INITIAL, CASE1_TRAJECTORY, METHODS, case1_disturbance

ROOT = Path(__file__).resolve().parents[1]


def run_both(config: dict, steps: int) -> tuple[int, list, list]:
    """Both kernels on the same closed loop (the reference's command drives the plant): the number of
    steps compared and, per kernel, every step's (command, diagnostics)."""
    trackers = [make_tracker(config, 0.01, kernel=k) for k in ("reference", "compiled")]
    assert [t.kernel for t in trackers] == ["reference", "compiled"]
    traj = make_trajectory(CASE1_TRAJECTORY)
    s = np.array(CASE1_INITIAL, dtype=float)
    out: list[list] = [[], []]
    for k in range(steps):
        t = k * 0.01
        ref, m = traj.reference(t), Measurement.from_sequence(s)
        for tracker, rows in zip(trackers, out, strict=True):
            cmd = tracker.step(t, ref, m)
            rows.append((tuple(cmd), tracker.diagnostics()))
        s = rk4_step(s, out[0][-1][0], case1_disturbance(t), 0.01, AUVParams())
    return steps, out[0], out[1]


def first_difference(ref: list, comp: list):
    for k, (a, b) in enumerate(zip(ref, comp, strict=True)):
        if a != b:
            return k, a, b
    return None


@pytest.mark.parametrize("method", METHODS)
def test_the_compiled_tracker_is_bit_identical_on_every_shipped_method(method):
    _, ref, comp = run_both({"method": method}, 3_000)
    assert first_difference(ref, comp) is None
    assert all(type(x) is float for x in (*comp[-1][0], *comp[-1][1]))


@pytest.mark.slow
@pytest.mark.parametrize("method", METHODS)
def test_the_compiled_tracker_is_bit_identical_over_the_whole_case_1(method):
    # 200 s of case 1: past the disturbance switch at 100 s, the operators' memory 20,000 samples long
    _, ref, comp = run_both({"method": method}, 20_000)
    assert first_difference(ref, comp) is None
    assert all(type(x) is float for x in (*comp[-1][0], *comp[-1][1]))
    assert np.all(np.isfinite(np.array([r[0] for r in comp])))


VARIANTS = {
    "compensation off": {"method": "fosmo-fotsmc", "compensation": False},
    "freeze memory, saturated rule": {
        "method": "fosmo-fotsmc",
        "overrides": {"controller": {"freeze_memory": True, "anti_windup": "saturated"}},
        "limits": {"tau_u": 20.0, "tau_q": 5.0, "tau_r": 5.0},
    },
    "freeze memory, continuous rule, tight limits": {
        "method": "eso-fotsmc",
        "overrides": {"controller": {"freeze_memory": True}},
        "limits": {"tau_u": 20.0, "tau_q": 5.0, "tau_r": 5.0},
    },
    "no anti-windup, smc": {
        "method": "smo-smc",
        "overrides": {"controller": {"anti_windup": "none"}},
        "limits": {"tau_u": 30.0, "tau_q": 8.0, "tau_r": 8.0},
    },
    "tsmc saturated": {
        "method": "fosmo-tsmc",
        "overrides": {"controller": {"anti_windup": "saturated"}},
        "limits": {"tau_u": 30.0, "tau_q": 8.0, "tau_r": 8.0},
    },
    "no sideslip, no filter, o_z = o": {
        "method": "fosmo-fotsmc",
        "overrides": {"kinematics": {"sideslip_compensation": False, "command_filter": 0.0, "o_z": 0.0}},
    },
    "another nominal model": {"method": "fosmo-fotsmc", "nominal_model": {"M": 40.0, "g4": 0.5}},
}


@pytest.mark.parametrize("name", VARIANTS)
def test_the_compiled_tracker_is_bit_identical_on_every_switch(name):
    _, ref, comp = run_both(VARIANTS[name], 3_000)
    assert first_difference(ref, comp) is None


def test_reset_restarts_the_compiled_tracker_bit_identically():
    tracker = make_tracker({"method": "fosmo-fotsmc"}, 0.01, kernel="compiled")
    traj = make_trajectory(CASE1_TRAJECTORY)
    m = Measurement.from_sequence(CASE1_INITIAL)
    first = [tracker.step(k * 0.01, traj.reference(k * 0.01), m) for k in range(50)]
    tracker.reset()
    again = [tracker.step(k * 0.01, traj.reference(k * 0.01), m) for k in range(50)]
    assert first == again


@pytest.mark.parametrize(
    "config",
    [
        {"method": "fosmo-fotsmc", "fractional_method": "gl"},
        {"method": "fosmo-fotsmc", "overrides": {"controller": {"initial_value": "caputo"}}},
    ],
    ids=["gl operators", "caputo initial value"],
)
def test_configurations_the_kernel_does_not_cover_run_on_the_reference(config):
    assert make_tracker(config, 0.01, kernel="compiled").kernel == "reference"


def test_the_environment_selects_the_kernel_and_a_bad_name_is_named(monkeypatch):
    monkeypatch.setenv(KERNEL_ENV, "reference")
    assert make_tracker({"method": "smo-smc"}, 0.01).kernel == "reference"
    monkeypatch.setenv(KERNEL_ENV, "fast")
    with pytest.raises(
        ValueError, match=r"kernel = 'fast' is not valid .*AUV_COSIM_AGENT_KERNEL.*compiled, reference"
    ):
        make_tracker({"method": "smo-smc"}, 0.01)


@pytest.mark.slow
def test_no_writable_cache_location_only_slows_the_start(tmp_path):
    """The package copied where its __pycache__ cannot be created and every other numba cache
    location under a regular file (so that even root cannot write there): the kernels are compiled
    in memory with one warning, and the commands are those of the reference."""
    pkg = tmp_path / "pkg"
    shutil.copytree(ROOT / "agents", pkg / "agents", ignore=shutil.ignore_patterns("__pycache__"))
    (pkg / "agents" / "__pycache__").write_text("")  # a file: no cache directory in the package
    blocker = tmp_path / "blocker"
    blocker.write_text("")
    code = (
        "from agents.tracking import make_tracker\n"
        "from agents.trajectory import make_trajectory\n"
        "from agents.messages import Measurement\n"
        f"traj = make_trajectory({CASE1_TRAJECTORY!r})\n"
        f"m = Measurement.from_sequence({CASE1_INITIAL!r})\n"
        "out = []\n"
        "for kernel in ('reference', 'compiled'):\n"
        "    tr = make_tracker({'method': 'fosmo-fotsmc'}, 0.01, kernel=kernel)\n"
        "    out.append([tuple(tr.step(k * 0.01, traj.reference(k * 0.01), m)) for k in range(200)])\n"
        "    assert tr.kernel == kernel\n"
        "print(out[0] == out[1])\n"
    )
    env = {
        **os.environ,
        "PYTHONPATH": str(pkg),
        "NUMBA_CACHE_DIR": str(blocker / "numba"),
        "HOME": str(blocker),
        "XDG_CACHE_HOME": str(blocker / "cache"),
    }
    res = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600
    )
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "True"
    assert res.stderr.count("no writable numba cache") == 1, res.stderr
    assert "compiling in memory" in res.stderr


# ---------------------------------------------------------------------------------------- consensus
CHAIN_OFFSETS = {"F1": [-3.0, 6.0, 0.0], "F2": [-3.0, 0.0, 0.0], "F3": [-3.0, -6.0, 0.0]}
CONSENSUS_VARIANTS = {  # consensus, trigger, the trigger's set_parameter event (the shipped kinds)
    "case 2 (dynamic trigger, zero-order hold)": ({}, {"type": "dynamic"}, ("chi_min", 0.1)),
    "first-order hold, saturated corrections": (
        {"hold": "first_order", "max_correction_speed": 1.0, "leader_timeout": 5.0},
        {"type": "dynamic", "chi_min": 0.5, "chi_max": 1.5, "max_silence": 10.0},
        ("chi_max", 1.0),
    ),
    "quotient form, restarted at the formation change, a heartbeat": (
        {"restart_trigger_on_formation": True},
        {"type": "dynamic", "form": "quotient", "k_chi0": 1.0, "k_chi2": 0.5, "max_silence": 2.0},
        ("alpha", 0.6),
    ),
    "own current, no feedforward, static trigger": (
        {"own": "current", "offset_feedforward": False, "k_ij": 0.1},
        {"type": "static", "chi": 0.3},
        ("chi", 0.1),
    ),
    "periodic, an explicit initial reference": (
        {"initial_reference": [1.0, -2.0, 0.5], "max_correction_speed": 1.5},
        {"type": "periodic", "every": 1},
        ("every", 3),
    ),
    "periodic every 5 steps, a heartbeat, first-order hold": (
        {"hold": "first_order"},
        {"type": "periodic", "every": 5, "max_silence": 0.02},
        ("max_silence", 1.0),
    ),
}
EVENTS = {  # step: the events applied before it (a link cut, a formation change, new gains)
    800: [AgentEvent("topology", {"neighbours": {"F1": 1.0}, "leader_weight": 0.0})],
    1400: [
        AgentEvent("formation", {"offsets": {"F2": [-6.0, 0.0, 1.0], "F3": [-6.0, -6.0, 0.0]}}),
        AgentEvent("topology", {"neighbours": {"F1": 1.0, "F3": 0.5}, "leader_weight": 1.0}),
    ],
    2000: [AgentEvent("set_parameter", {"key": "consensus.k_ij", "value": 2.0})],
    2100: [
        AgentEvent("set_parameter", {"key": "consensus.k_i0", "value": 0.5}),
        AgentEvent("set_parameter", {"key": "consensus.leader_timeout", "value": 0.005}),
    ],
    2200: [
        AgentEvent("set_parameter", {"key": "consensus.leader_timeout", "value": 1.0}),
        AgentEvent("set_parameter", {"key": "consensus.max_correction_speed", "value": 0.5}),
    ],
}
TRIGGER_EVENT_STEP = 1800
BURST_STEP = 1200  # six leader messages in one inbox (delayed copies arriving together)
PLAN_STEP = 2300  # a plan from the leader: the follower's step goes back to the generator's own


def follower_steps(
    consensus: dict, trigger: dict, kernel: str, steps: int, monkeypatch, trigger_event=None
) -> list[str]:
    """Follower F2 of the case-2 chain with both layers on ``kernel``, in closed loop on the reference
    plant behind the case-1 figure-eight leader (its messages lost for 3 s from step 500: the relay;
    a burst of six at BURST_STEP; a plan at PLAN_STEP), F1 and F3 broadcasting their formation points
    every 7 and 11 steps, the EVENTS and the trigger's event (key, value) at TRIGGER_EVENT_STEP
    applied; per step the repr of (command, outbox, diagnostics, eta): every bit of every output."""
    monkeypatch.setenv(KERNEL_ENV, kernel)
    events = dict(EVENTS)
    if trigger_event is not None:
        key, value = trigger_event
        events[TRIGGER_EVENT_STEP] = [AgentEvent("set_parameter", {"key": f"trigger.{key}", "value": value})]
    agent = make_agent(
        {
            "name": "F2",
            "role": "follower",
            "step": 0.01,
            "neighbours": {"F1": 1.0, "F3": 1.0},
            "leader_weight": 1.0,
            "offsets": CHAIN_OFFSETS,
            "consensus": consensus,
            "trigger": trigger,
            "tracking": {"method": "fosmo-fotsmc"},
        }
    )
    assert (agent.consensus.kernel, agent.tracker.kernel, agent.fused) == (
        kernel,
        kernel,
        kernel == "compiled",
    )
    traj = make_trajectory(CASE1_TRAJECTORY)
    s = np.array([-4.0, 1.0, 0.0, 0.0, 0.5, 1.0, 0.0, 0.0, 0.0, 0.0])
    rows = []
    for k in range(steps):
        t, tp = k * 0.01, (k - 1) * 0.01
        p, v, _ = traj.derivatives(tp)
        psi = math.atan2(v[1], v[0])
        inbox = [ReferenceMessage("L", k - 1, tp, p, v, psi, "leader")] if k and not 500 <= k < 800 else []
        if k == BURST_STEP:
            inbox = []
            for j in range(6, 0, -1):
                pj, vj, _ = traj.derivatives((k - j) * 0.01)
                inbox.append(
                    ReferenceMessage("L", k - j, (k - j) * 0.01, pj, vj, math.atan2(vj[1], vj[0]), "leader")
                )
        if k == PLAN_STEP:
            inbox.append(plan_message("L", k - 1, CASE1_TRAJECTORY))
        for name, every in (("F1", 7), ("F3", 11)):
            if k and (k - 1) % every == 0:
                d = CHAIN_OFFSETS[name]
                c, sn = math.cos(psi), math.sin(psi)
                q = (p[0] + c * d[0] - sn * d[1], p[1] + sn * d[0] + c * d[1], p[2] + d[2])
                inbox.append(ReferenceMessage(name, k - 1, tp, q, v, psi, "follower"))
        inbox.sort(key=lambda m: (m.source, m.step))
        for event in events.get(k, ()):
            agent.apply_event(event)
        command, outbox = agent.step(k, t, Measurement.from_sequence(s), inbox)
        if k == PLAN_STEP:
            assert not agent.fused
        rows.append(repr((command, outbox, agent.diagnostics(), agent.virtual_reference())))
        s = rk4_step(s, command.as_tuple(), case1_disturbance(t), 0.01, AUVParams())
    return rows


@pytest.mark.parametrize("name", CONSENSUS_VARIANTS)
def test_the_compiled_consensus_step_is_bit_identical(name, monkeypatch):
    consensus, trigger, event = CONSENSUS_VARIANTS[name]
    ref, comp = (
        follower_steps(consensus, trigger, k, 2_500, monkeypatch, event) for k in ("reference", "compiled")
    )
    assert first_difference(ref, comp) is None
    assert "nan" not in comp[-1] and "ReferenceMessage" in "".join(comp[PLAN_STEP:])
    assert "ReferenceMessage" in "".join(comp[TRIGGER_EVENT_STEP : TRIGGER_EVENT_STEP + 100])


def test_a_predictor_keeps_the_consensus_on_the_reference():
    gen = ConsensusGenerator(
        "F2", 0.01, neighbours={"F1": 1.0}, leader_weight=1.0, offsets=CHAIN_OFFSETS,
        predictor="constant_acceleration", kernel="compiled",
    )  # fmt: skip
    assert gen.kernel == "reference"
    with pytest.raises(ValueError, match=r"consensus \(F2\): kernel = 'fast' is not valid"):
        ConsensusGenerator("F2", 0.01, neighbours={}, leader_weight=1.0, offsets=CHAIN_OFFSETS, kernel="fast")


def generator_steps(kernel: str) -> list[str]:
    """A generator with one neighbour to start with, then (events between steps) three more vehicles
    in the formation and the topology, past its rows' first allocation, then reset and run again:
    the repr of every ConsensusStep and eta."""
    gen = ConsensusGenerator(
        "F2", 0.01, neighbours={"F1": 1.0}, leader_weight=1.0, offsets={"F1": (0, 6, 0), "F2": (0, 0, 0)},
        hold="first_order", kernel=kernel,
    )  # fmt: skip
    trigger = make_trigger({"type": "static", "chi": 0.1})
    traj = make_trajectory(CASE1_TRAJECTORY)
    rows = []
    for run in range(2):
        gen.reset()
        trigger.reset()
        for k in range(600):
            if k == 200:
                gen.set_offsets({"F3": (0, -6, 0), "F4": (-3, 3, 0), "F5": (-3, -3, 0)})
                gen.set_topology({"F1": 1.0, "F3": 0.5, "F4": 0.5, "F5": 2.0}, 1.0)
            t, tp = k * 0.01, (k - 1) * 0.01
            p, v, _ = traj.derivatives(tp)
            inbox = [ReferenceMessage("L", k - 1, tp, p, v, 0.1 * tp, "leader")] if k else []
            for j, name in enumerate(("F1", "F3", "F4", "F5")):
                if k and (k + j) % (3 + j) == 0:
                    q = (p[0] + j, p[1] - 2.0 * j, p[2] + 0.1 * j)
                    inbox.append(ReferenceMessage(name, k - 1, tp, q, v, 0.1 * tp + 0.01 * j, "follower"))
            inbox.sort(key=lambda m: (m.source, m.step))
            rows.append(repr((gen.step(k, t, inbox, trigger, (1.0, 2.0, 0.5)), gen.eta, run)))
    return rows


def test_the_compiled_consensus_step_follows_new_neighbours_and_reset():
    ref, comp = generator_steps("reference"), generator_steps("compiled")
    assert first_difference(ref, comp) is None
    assert comp[:600] == [r.replace(", 1)", ", 0)") for r in comp[600:]]  # reset: the same run again


# ---------------------------------------------------------------------------------------- whole run
def test_a_run_with_every_event_kind_gives_the_same_bytes_with_either_kernel(tmp_path, monkeypatch):
    """Case 2 in-process cut to 3 s with a formation change, a link cut and its repair, new gains
    and trigger bounds (set_parameter) and an agent killed (policy "continue"): the fused followers
    (compiled) and the reference give the same timeseries.csv and messages.csv, byte for byte."""
    from orchestrator.runtime.master import run_scenario
    from tests.test_distributed import case2, with_event

    sc = case2(3.0)
    events = (
        (
            0.5,
            "formation",
            {"offsets": {"F1": [0.0, 6.0, 2.0], "F2": [-2.0, 0.0, 0.0], "F3": [0.0, -6.0, 2.0]}},
        ),
        (1.0, "link_down", {"between": ["L", "F1"]}),
        (1.2, "set_parameter", {"vehicle": "F2", "target": "agent", "name": "trigger.chi_min", "value": 0.1}),
        (1.4, "set_parameter", {"vehicle": "F3", "target": "agent", "name": "consensus.k_ij", "value": 2.0}),
        (1.8, "link_up", {"between": ["L", "F1"]}),
        (2.0, "kill_agent", {"vehicle": "F2"}),
    )
    for time_s, kind, data in events:
        sc = with_event(sc, time_s, kind, "continue", **data)
    out = {}
    for kernel in ("reference", "compiled"):
        monkeypatch.setenv(KERNEL_ENV, kernel)
        res = run_scenario(sc, agents="inprocess", out_dir=tmp_path / kernel)
        assert res.completed, res.stopped_reason
        assert [f["vehicle"] for f in res.summary["failures"]] == ["F2"]
        out[kernel] = [(tmp_path / kernel / f).read_bytes() for f in ("timeseries.csv", "messages.csv")]
    assert out["reference"] == out["compiled"]


# ---------------------------------------------------------------------------------------- leader
LEADER_VARIANTS = {  # trajectory, trigger, set_parameter events {step: [(key, value)]}: every path kind
    "case 2: the case-1 figure-eight, periodic every step": (
        CASE1_TRAJECTORY,
        {"type": "periodic"},
        {
            700: [("trajectory.omega", 0.06), ("trajectory.dive_rate", 0.3)],
            1300: [("trigger.every", 4)],
        },
    ),
    "figure-eight, dynamic trigger, quotient form, a heartbeat": (
        {"type": "figure8_helix", "amplitude": 40.0, "dive_rate": -0.2},
        {"type": "dynamic", "form": "quotient", "k_chi0": 1.0, "chi_min": 0.001, "max_silence": 1.0},
        {900: [("trigger.chi_min", 0.0005), ("trajectory.amplitude", 50.0)]},
    ),
    "helix, static trigger": (
        {"type": "helix", "radius": 15.0, "omega": -0.08, "dive_rate": 0.1, "origin": [2.0, 1.0, 0.0]},
        {"type": "static", "chi": 0.0005},
        {1100: [("trigger.chi", 0.001), ("trajectory.radius", 18.0)]},
    ),
    "line, dynamic trigger": (
        {"type": "line", "velocity": [1.0, 0.5, 0.1], "origin": [0.0, -1.0, 0.0]},
        {"type": "dynamic", "chi_min": 0.001, "chi_max": 0.01},
        {600: [("trigger.max_silence", 0.5)], 1200: [("trigger.alpha", 0.6)]},
    ),
}
LEADER_RESET_STEP = 1500  # the agent reset (a second run from its initial state)


def leader_steps(trajectory: dict, trigger: dict, events: dict, kernel: str, steps: int, monkeypatch) -> list:
    """The leader with ``kernel`` (both layers) in closed loop on the reference plant, the events
    (set_parameter on its path and its trigger) applied before their steps, reset at
    LEADER_RESET_STEP; per step the repr of (command, outbox, diagnostics), then the records and the
    trigger's state: every bit of every output."""
    monkeypatch.setenv(KERNEL_ENV, kernel)
    agent = make_agent(
        {"name": "L", "role": "leader", "step": 0.01, "trajectory": trajectory, "trigger": trigger}
    )
    assert agent.fused is (kernel == "compiled" and trigger["type"] != "planned")
    s = np.array(CASE1_INITIAL, dtype=float)
    rows = []
    for k in range(steps):
        t = k * 0.01
        if k == LEADER_RESET_STEP:
            agent.reset()
            s = np.array(CASE1_INITIAL, dtype=float)
        for key, value in events.get(k, ()):
            agent.apply_event(AgentEvent("set_parameter", {"key": key, "value": value}))
        command, outbox = agent.step(k, t, Measurement.from_sequence(s), [])
        rows.append(repr((command, outbox, agent.diagnostics())))
        s = rk4_step(s, command.as_tuple(), case1_disturbance(t), 0.01, AUVParams())
    trig = agent.trigger
    rows.append(repr((agent.records, trig.last_k, trig.last_t, trig.count, getattr(trig, "chi", None))))
    return rows


@pytest.mark.parametrize("name", LEADER_VARIANTS)
def test_the_fused_leader_step_is_bit_identical(name, monkeypatch):
    trajectory, trigger, events = LEADER_VARIANTS[name]
    ref, comp = (
        leader_steps(trajectory, trigger, events, k, 2_000, monkeypatch) for k in ("reference", "compiled")
    )
    assert first_difference(ref, comp) is None
    sent = [row.count("ReferenceMessage") for row in comp[:-1]]
    assert 0 < sum(sent[1:LEADER_RESET_STEP]) < LEADER_RESET_STEP - 1 or trigger["type"] == "periodic"
    assert sent[LEADER_RESET_STEP] == 1  # the first step after the reset broadcasts ("initial")
    assert "nan" not in comp[-2]


def test_a_planned_leader_stays_on_the_reference_step(monkeypatch):
    trigger = {"type": "planned", "chi": 0.05}
    events = {800: [("trajectory.omega", 0.06)]}
    ref, comp = (
        leader_steps(CASE1_TRAJECTORY, trigger, events, k, 1_000, monkeypatch)
        for k in ("reference", "compiled")
    )
    assert first_difference(ref, comp) is None


def test_the_kernels_file_changes_with_every_source_it_compiles():
    """numba rebuilds a cached kernel only when agents/kernels.py changes: the digest of the other
    sources it compiles is held in that file, so a change to them cannot leave a stale kernel."""
    from agents import kernels

    assert kernels.dependency_digest() == kernels.DEPENDENCY_DIGEST, (
        "a source compiled into the agent kernels changed: set DEPENDENCY_DIGEST in agents/kernels.py "
        f"to {kernels.dependency_digest()!r} (changing that file makes numba rebuild its cached kernels)"
    )
