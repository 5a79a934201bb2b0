"""Metrics: closed-form cases that a wrong formula would miss."""

import math

import numpy as np
import pytest

from orchestrator.runtime import metrics


def test_rmse_mae_of_known_errors():
    pos = np.array([[3.0, 4.0, 0.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    ref = np.zeros((3, 3))
    e = metrics.position_errors(pos, ref)
    assert e.tolist() == [5.0, 0.0, 1.0]
    assert metrics.rmse(e) == pytest.approx(math.sqrt(26.0 / 3.0))
    assert metrics.mae(e) == pytest.approx(2.0)


def test_rmse_ignores_nan_and_is_nan_when_empty():
    assert metrics.rmse(np.array([np.nan, 2.0])) == 2.0
    assert math.isnan(metrics.rmse(np.array([np.nan])))
    assert math.isnan(metrics.mae(np.zeros(0)))


def test_position_errors_rejects_shape_mismatch():
    with pytest.raises(ValueError, match="same shape"):
        metrics.position_errors(np.zeros((3, 3)), np.zeros((2, 3)))


def test_ideal_formation_rotates_offset_with_leader_heading():
    p0 = np.array([[10.0, 20.0, 5.0], [10.0, 20.0, 5.0]])
    psi = np.array([0.0, math.pi / 2])
    d = np.array([-3.0, 6.0, 1.0])
    ideal = metrics.ideal_formation_position(p0, psi, d)
    assert ideal[0] == pytest.approx([7.0, 26.0, 6.0])
    # heading east (psi = 90 deg): behind = -y direction... x_body -> +y_earth, y_body -> -x_earth
    assert ideal[1] == pytest.approx([10.0 - 6.0, 20.0 - 3.0, 6.0])


def test_formation_errors_zero_on_ideal_position():
    rng = np.random.default_rng(1)
    p0 = rng.normal(size=(50, 3))
    psi = rng.uniform(-3, 3, size=50)
    d = np.array([-3.0, -6.0, 0.0])
    ideal = metrics.ideal_formation_position(p0, psi, d)
    assert np.max(metrics.formation_errors(ideal, p0, psi, d)) < 1e-12
    shifted = ideal + np.array([0.0, 0.0, 0.5])
    assert metrics.formation_errors(shifted, p0, psi, d) == pytest.approx(np.full(50, 0.5))


def test_trigger_statistics():
    assert metrics.periodic_baseline(200.0, 0.01) == 20000
    assert metrics.reduction_ratio(6955, 20000) == pytest.approx(0.65225)
    assert math.isnan(metrics.reduction_ratio(3, 0))
    mn, mean = metrics.inter_event_stats([0.0, 0.01, 0.05, 0.35])
    assert mn == pytest.approx(0.01)
    assert mean == pytest.approx(0.35 / 3)
    assert all(math.isnan(x) for x in metrics.inter_event_stats([1.0]))
    with pytest.raises(ValueError, match="period"):
        metrics.periodic_baseline(10.0, 0.0)
