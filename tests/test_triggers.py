"""Triggers: periodic, static threshold, the paper's dynamic trigger (Eq. 36-37, Remark 8)."""

from __future__ import annotations

import math

import pytest

from agents.trajectory import make_trajectory
from agents.triggers import DynamicTrigger, make_trigger, validate_trigger_config
from tests.test_consensus import Swarm


def test_periodic_fires_every_n_steps_and_says_why():
    trig = make_trigger({"type": "periodic", "every": 5})
    recs = [trig.check(k, k * 0.01, 0.0) for k in range(23)]
    fired = [r.k for r in recs if r.fired]
    assert fired == [0, 5, 10, 15, 20]
    assert recs[0].reason == "initial" and recs[5].reason == "periodic" and recs[6].reason == ""
    assert trig.count == 5


def test_static_fires_when_the_error_reaches_chi():
    trig = make_trigger({"type": "static", "chi": 0.3})
    errors = [0.0, 0.1, 0.29, 0.3, 0.05, 0.31]
    recs = [trig.check(k, k * 0.01, e) for k, e in enumerate(errors)]
    assert [r.fired for r in recs] == [True, False, False, True, False, True]
    assert [r.reason for r in recs if r.fired] == ["initial", "threshold", "threshold"]
    assert all(r.threshold == 0.3 for r in recs)
    assert recs[3].error_norm == 0.3


def test_dynamic_threshold_is_wide_for_large_errors_and_tightens_in_time():
    trig = DynamicTrigger(k_chi0=0.3, k_chi1=1.0, k_chi2=0.05, k_chi3=0.05, chi_min=0.2, chi_max=0.5)
    # product reading: grows with ||e|| (wide while the error is large), saturated at chi_max
    assert trig.threshold(0.0, 0.0) == pytest.approx(0.35)
    assert trig.threshold(0.0, 0.2) == pytest.approx(0.3 * 1.2 + 0.05)
    assert trig.threshold(0.0, 2.0) == 0.5
    # exponential decay towards chi_min, never below it
    assert trig.threshold(10.0, 0.0) == pytest.approx(0.3 * math.exp(-0.5) + 0.05)
    assert trig.threshold(100.0, 0.1) == 0.2
    quotient = DynamicTrigger(
        k_chi0=0.3, k_chi1=1.0, k_chi2=0.05, k_chi3=0.05, chi_min=0.0 + 1e-3, chi_max=0.5, form="quotient"
    )
    assert quotient.threshold(0.0, 1.0) < quotient.threshold(0.0, 0.0)  # narrows when the error is large


def test_dynamic_threshold_is_smoothed_with_alpha():
    trig = DynamicTrigger(
        k_chi0=0.3, k_chi1=0.0, k_chi2=1.0, k_chi3=0.0, chi_min=0.01, chi_max=0.5, alpha=0.3
    )
    r0 = trig.check(0, 0.0, 0.0)
    assert r0.threshold == pytest.approx(0.3)  # chi at the first step: the saturated value itself
    r1 = trig.check(1, 1.0, 0.0)
    assert r1.threshold == pytest.approx(0.3 * 0.3 + 0.7 * 0.3 * math.exp(-1.0))
    trig.restart(1.0)  # restart the exponential clock (formation change)
    r2 = trig.check(2, 1.0, 0.0)
    assert r2.threshold == pytest.approx(0.3 * r1.threshold + 0.7 * 0.3)


def test_max_silence_sends_a_heartbeat():
    trig = make_trigger({"type": "static", "chi": 1.0, "max_silence": 0.05})
    recs = [trig.check(k, k * 0.01, 0.0) for k in range(12)]
    assert [r.k for r in recs if r.fired] == [0, 5, 10]
    assert recs[5].reason == "max_silence"


def test_dynamic_trigger_fires_far_less_than_periodic_without_zeno():
    traj = make_trajectory({"type": "figure8_helix"})
    periodic = Swarm(traj)
    dynamic = Swarm(traj, trigger={"type": "dynamic", "chi_min": 0.2, "chi_max": 0.5})
    steps = 6000  # 60 s
    periodic.run(0, steps)
    devs = dynamic.run(0, steps)
    for n in dynamic.sent:
        n_per, n_dyn = len(periodic.sent[n]), len(dynamic.sent[n])
        assert n_per == steps
        assert n_dyn < 0.25 * n_per, (n, n_dyn)  # ~14 %: 840 broadcasts in 60 s
        gaps = [b - a for a, b in zip(dynamic.sent[n], dynamic.sent[n][1:], strict=False)]
        assert min(gaps) >= 3, (n, min(gaps))  # minimum inter-event time >= 0.03 s (Theorem 5)
    # and the formation is still reached within the threshold band
    assert max(max(d.values()) for d in devs[-500:]) < 0.5


@pytest.mark.parametrize(
    ("config", "words"),
    [
        ({"type": "sometimes"}, ["'type'", "'sometimes'", "periodic, static, dynamic"]),
        ({"type": "periodic", "every": 0}, ["'every'", "0", "> 0"]),
        ({"type": "periodic", "every": 2.5}, ["'every'", "2.5", "whole number"]),
        ({"type": "static", "chi": -1}, ["'chi'", "-1"]),
        ({"type": "dynamic", "chi_min": 0.6, "chi_max": 0.5}, ["chi_min", "0.6", "chi_max"]),
        ({"type": "dynamic", "alpha": 1.0}, ["'alpha'", "1.0", "[0, 1)"]),
        ({"type": "dynamic", "form": "ratio"}, ["'form'", "'ratio'", "product, quotient"]),
        ({"type": "static", "k_chi0": 1.0}, ["unknown", "k_chi0", "chi"]),
    ],
)
def test_bad_trigger_configs_name_key_and_value(config, words):
    with pytest.raises(ValueError) as info:
        validate_trigger_config(config, where="vehicles[1].agent.trigger")
    message = str(info.value)
    assert message.startswith("vehicles[1].agent.trigger")
    for word in words:
        assert word in message, message
