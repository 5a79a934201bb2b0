"""summary.json ``warnings``: a run that completes without a fault but does not hold its formation
(a disturbance stronger than the thrusters, a leader faster than the vehicles) says so, with the
saturated commands; a formation that is held, even with bang-bang commands, gets no warning."""

from __future__ import annotations

import numpy as np
import pytest

from orchestrator.runtime import health
from tests.test_closing_lines import run_new_scenario

T = np.arange(0.0, 40.0, 0.01)
LIMITS = {"tau_u": 150.0, "tau_q": 150.0, "tau_r": 150.0}


def _commands(tau_u: np.ndarray) -> dict[str, np.ndarray]:
    return {"tau_u": tau_u, "tau_q": np.zeros_like(T), "tau_r": np.zeros_like(T)}


def _warn(errors, tau_u=None, windows=((0.0, 10.0),), scale=3.0):
    late = health.late_steady(T, windows)
    tau = np.zeros_like(T) if tau_u is None else tau_u
    return health.vehicle_warnings(
        "F1", "formation error", "not held", errors, _commands(tau), LIMITS, late, scale
    )


def test_growing_error_with_saturated_thrust_is_named_with_its_cause():
    (w,) = _warn(2.0 * T, tau_u=np.full_like(T, 150.0))
    assert w.startswith("F1: formation error ") and "up from" in w and "slots 3 m apart" in w
    assert w.endswith(
        "it is asked for more than it has (a disturbance stronger than its thrusters, a path "
        "faster than it can go?)"
    )
    assert "tau_u at 150" in w and "in 100% of those samples" in w and "80 m at the end: not held" in w


def test_held_formation_gets_no_warning_even_at_its_limits():
    settled = 0.2 + 0.05 * np.sin(T)
    assert _warn(settled) == []
    assert _warn(settled, tau_u=150.0 * np.sign(np.sin(50 * T))) == []  # bang-bang, on its slot


def test_an_offset_that_stays_is_not_held_and_one_that_recovers_is_not_warned():
    (w,) = _warn(np.full_like(T, 10.0))
    assert "up from" not in w and "10 m on average" in w and "commands" not in w
    recovering = np.where(T < 39.0, 5.0, 1.0)  # large late on, back on its slot at the end
    assert _warn(recovering) == []


def test_a_run_with_no_steady_sample_is_judged_at_its_end_and_says_so():
    """A run that ends inside its transient windows (short, or events late in it) is not let off:
    its last tenth of samples is judged, and the text says why; a run that converges by its end,
    or one of fewer than MIN_SAMPLES samples, gets nothing."""
    (w,) = _warn(2.0 * T, windows=((0.0, 40.0),))
    assert f"over the run's last {len(T) // health.END_SHARE} samples" in w
    assert "(judged at the run's end: it has no steady sample" in w and "80 m at the end" in w
    converging = 20.0 * np.exp(-T)  # far off early, on its slot at the end
    assert _warn(converging, windows=((0.0, 40.0),)) == []
    few = np.zeros(len(T), dtype=bool)
    assert health.vehicle_warnings("F1", "e", "c", 2.0 * T[:9], {}, LIMITS, few[:9], 3.0) == []


def test_length_scale_is_the_smallest_slot_distance():
    assert health.length_scale({"F1": (-3.0, 6.0, 0.0), "F2": (-3.0, 0.0, 0.0)}) == pytest.approx(3.0)
    assert health.length_scale({"F1": (-0.1, 0.0, 0.0)}) == health.MIN_SCALE_M
    assert health.command_limits({"tracking": {"limits": {"tau_u": 90.0}}})["tau_u"] == 90.0


def _run(tmp_path, extra: str, name: str) -> tuple[dict, str]:
    return run_new_scenario(tmp_path, name, lambda text: text + extra)


def test_a_disturbance_stronger_than_the_thrusters_is_warned_and_the_control_is_not(tmp_path):
    summary, out = _run(tmp_path, '\n[disturbances.F2]\ntau_d1 = "-400"\n', "strong")
    assert summary["completed"] and len(summary["warnings"]) == 1
    (w,) = summary["warnings"]
    assert w.startswith("F2: formation error ") and "tau_u at 150" in w and f"warning: {w}" in out
    control, out = _run(tmp_path, '\n[disturbances.F2]\ntau_d1 = "-40"\n', "weak")  # within the limits
    assert control["completed"] and control["warnings"] == [] and "warning: F" not in out


def test_the_saturated_commands_named_are_those_at_a_limit_most_often():
    """Three commands each at their limit in a different fifth of the late samples: together most
    of them; each is named (none is left out for being below some share of its own)."""
    late = health.late_steady(T, ((0.0, 10.0),))
    idx = np.flatnonzero(late)
    thirds = np.array_split(idx, 5)[:3]
    commands = {}
    for c, part in zip(("tau_u", "tau_q", "tau_r"), thirds, strict=True):
        col = np.zeros_like(T)
        col[part] = 150.0
        commands[c] = col
    (w,) = health.vehicle_warnings("F1", "formation error", "not held", 2.0 * T, commands, LIMITS, late, 3.0)
    assert "in 60% of those samples (" in w and all(f"{c} at 150" in w for c in commands), w
