"""The reference AUV FMU against the independent Python statement of the plant (tests/auv_reference.py).

The scenario: forward thrust and all five disturbances vary in time; a pitch and a yaw PD act on the
sampled state (open loop, the Munk moment pitches the vehicle up to 90 degrees). Every
input is held over the communication step, in the FMU (co-simulation) and in the reference alike.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from tests.auv_reference import AUVParams, auv_rhs
from tests.conftest import INPUT_NAMES, STATE_NAMES

T_END = 60.0  # [s]
X0 = {"z0": 1.0, "u0": 0.5, "psi0": 0.2, "q0": 0.01}  # initial state [m, m/s, rad, rad/s]


def x0_vector() -> np.ndarray:
    return np.array([X0.get(f"{n}0", 0.0) for n in STATE_NAMES])


def commands(t: float, s: np.ndarray) -> tuple[list[float], list[float]]:
    """(tau_u, tau_q, tau_r) [N, N m, N m] and tau_d1..5 at time t [s] for the sampled state s."""
    theta_ref, psi_ref = 0.1 * math.sin(0.2 * t), 0.5 * math.sin(0.1 * t)  # [rad]
    tau = [
        20.0 + 5.0 * math.sin(0.3 * t),
        40.0 * (theta_ref - s[3]) - 10.0 * s[8],  # pitch PD [N m]
        20.0 * (psi_ref - s[4]) - 10.0 * s[9],
    ]  # yaw PD [N m]
    tau_d = [
        2.0 * math.sin(0.5 * t),
        3.0 * math.cos(0.4 * t),
        1.5 * math.sin(0.7 * t),
        0.5 * math.sin(0.6 * t),
        0.4 * math.cos(0.5 * t),
    ]
    return tau, tau_d


def run_cs(driver, path, h: float, n_substeps: int, t_end: float = T_END) -> np.ndarray:
    """Co-simulate the FMU with the sampled PD; rows: t_k, columns: the 10 states."""
    n = round(t_end / h)
    out = np.empty((n + 1, 10))
    with driver(path, "cs", {**X0, "n_substeps": n_substeps}) as fmu:
        out[0] = fmu.outputs()
        for k in range(n):
            t = k * h
            fmu.set_inputs(*commands(t, out[k]))
            fmu.do_step(t, h)
            out[k + 1] = fmu.outputs()
    return out


def run_zoh(rhs, h: float, t_end: float = T_END) -> np.ndarray:
    """The same closed loop with ``rhs(t, s, tau, tau_d)`` integrated by scipy piecewise, inputs held."""
    from scipy.integrate import solve_ivp

    n = round(t_end / h)
    out = np.empty((n + 1, 10))
    out[0] = x0_vector()
    for k in range(n):
        t = k * h
        tau, tau_d = commands(t, out[k])
        sol = solve_ivp(rhs, (t, t + h), out[k], method="DOP853", args=(tau, tau_d), rtol=1e-10, atol=1e-12)
        assert sol.success, sol.message
        out[k + 1] = sol.y[:, -1]
    return out


def test_cs_matches_scipy_reference(auv_driver, auv_fmu) -> None:
    h = 0.05  # [s]
    fmu = run_cs(auv_driver, auv_fmu, h, n_substeps=20)
    ref = run_zoh(lambda t, s, tau, tau_d: auv_rhs(s, tau, tau_d), h)
    err = np.abs(fmu - ref).max(axis=0)
    print("max |FMU CS - scipy| per state:", dict(zip(STATE_NAMES, err, strict=True)))
    # the run goes somewhere: ~60 m forward, pitch and yaw follow their references
    assert fmu[-1, 0] > 30.0 and np.abs(fmu[:, 3]).max() < 0.3
    assert err.max() < 1e-6


def test_fmi2_and_fmi3_agree(auv_driver, auv_fmu2, auv_fmu3) -> None:
    a = run_cs(auv_driver, auv_fmu2, 0.01, n_substeps=4)
    b = run_cs(auv_driver, auv_fmu3, 0.01, n_substeps=4)
    assert np.abs(a - b).max() < 1e-12  # the same C equations and RK4: identical to round-off


def test_me_matches_cs(auv_driver, auv_fmu) -> None:
    """ME derivatives integrated by scipy (inputs held) against the CS interface's RK4."""
    h = 0.05
    cs = run_cs(auv_driver, auv_fmu, h, n_substeps=20)
    with auv_driver(auv_fmu, "me", X0) as me:
        assert np.allclose(me.outputs(), x0_vector())
        ref = run_zoh(me.derivatives, h)
    err = np.abs(cs - ref).max()
    print("max |CS - ME| =", err)
    assert err < 1e-6


def test_me_through_fmpy_cvode_matches_cs(auv_fmu) -> None:
    """fmpy.simulate_fmu (ME, CVode at tight tolerance) against CS, constant inputs, planar turn."""
    import fmpy

    start = {"u0": 0.8, "tau_u": 20.0, "tau_r": 2.0, "tau_d2": 1.0}
    names = list(STATE_NAMES)
    kw = dict(start_time=0.0, stop_time=20.0, output_interval=0.1, start_values=start, output=names)
    me = fmpy.simulate_fmu(
        str(auv_fmu), fmi_type="ModelExchange", solver="CVode", relative_tolerance=1e-10, **kw
    )
    cs = fmpy.simulate_fmu(str(auv_fmu), fmi_type="CoSimulation", **kw)
    assert np.allclose(me["time"], cs["time"])
    err = max(np.abs(me[n] - cs[n]).max() for n in names)
    print("max |fmpy ME (CVode) - CS| =", err)
    assert abs(cs["psi"][-1]) > 0.5  # it really turns
    assert err < 1e-6


def test_derivatives_match_reference_pointwise(auv_driver, auv_fmu) -> None:
    """At random states and inputs, with a metacentric height: fmi*GetDerivatives == auv_rhs."""
    rng = np.random.default_rng(1)
    BG_z, W = 0.02, 330.4  # [m], [N]
    with auv_driver(auv_fmu, "me", {"BG_z": BG_z, "W": W}) as me:
        for _ in range(50):
            s = rng.uniform(-1.0, 1.0, 10)
            tau, tau_d = rng.uniform(-20, 20, 3), rng.uniform(-5, 5, 5)
            p = dataclasses.replace(AUVParams(), g4=BG_z * W * math.sin(s[3]))
            np.testing.assert_allclose(
                me.derivatives(0.0, s, tau, tau_d), auv_rhs(s, tau, tau_d, p), rtol=1e-12, atol=1e-12
            )


def test_start_values_are_appendix_a(auv_fmu) -> None:
    from fmpy import read_model_description

    md = read_model_description(str(auv_fmu))
    starts = {v.name: v.start for v in md.modelVariables}
    for f in dataclasses.fields(AUVParams):
        if f.name != "g4":
            assert float(starts[f.name]) == getattr(AUVParams(), f.name), f.name
    assert float(starts["BG_z"]) == 0.0  # g4 = 0: the paper's Assumption 1
    assert all(float(starts[n]) == 0.0 for n in INPUT_NAMES)


def test_every_variable_reads_back_its_start_value(auv_driver, auv_fmu) -> None:
    """The value references of the modelDescription and of config.h agree."""
    with auv_driver(auv_fmu, "cs") as fmu:
        for v in fmu.md.modelVariables:
            if v.start is None:
                continue
            if v.type in ("Integer", "Int32"):
                got = (fmu.fmu.getInt32 if fmu.fmi3 else fmu.fmu.getInteger)([v.valueReference])[0]
            else:
                got = fmu.get([v.name])[0]
            assert float(got) == float(v.start), v.name


def test_initial_state_parameters_set_the_states(auv_driver, auv_fmu) -> None:
    start = {f"{n}0": 0.1 * (i + 1) for i, n in enumerate(STATE_NAMES)}
    with auv_driver(auv_fmu, "cs", start) as fmu:
        np.testing.assert_array_equal(fmu.outputs(), [0.1 * (i + 1) for i in range(10)])


def test_non_finite_state_fails_the_step(auv_driver, auv_fmu) -> None:
    """theta = pi/2 makes psidot = r / cos(theta) overflow: doStep returns an error status."""
    from fmpy.fmi1 import FMICallException

    with auv_driver(auv_fmu, "cs", {"theta0": math.pi / 2, "r0": 1e300}) as fmu:
        with pytest.raises(FMICallException):
            fmu.do_step(0.0, 0.01)
