"""Tracking layer (agents/tracking.py) in closed loop with the numpy reference plant.

The case-1 scenario of the paper (Section 5.1): figure-eight helix, initial state
(3, 2, 0, 0, 0.1) / (0.5, 0.1, 0.1, 0, 0), disturbances switching at t = 100 s, the same as
scenarios/paper/case1_*.toml (docs/paper-notes.md "Case 1 scenario").
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.messages import Measurement
from agents.tracking import load_method, make_tracker, method_names, validate_tracking_config
from agents.trajectory import make_trajectory
from tests.auv_reference import AUVParams, rk4_step

METHODS = ("smo-smc", "fosmo-tsmc", "eso-fotsmc", "fosmo-fotsmc")
CASE1_INITIAL = (3.0, 2.0, 0.0, 0.0, 0.1, 0.5, 0.1, 0.1, 0.0, 0.0)
CASE1_TRAJECTORY = {"type": "figure8_helix", "amplitude": 60.0, "omega": 0.05, "dive_rate": 0.5}


def case1_disturbance(t: float) -> tuple[float, float, float, float, float]:
    """tau_d1..tau_d5 [N, N m] of case 1 as scenarios/paper/case1_*.toml reconstruct them (lost minus
    signs restored as phase shifts; docs/paper-notes.md "Case 1 scenario")."""
    if t < 100.0:
        d1 = 6.0 * math.cos(0.5 * t) - 2.0 * math.sin(0.3 * t - 1.5)
        d4 = 7.0 * math.sin(0.7 * t - 2.0) - 5.0 * math.sin(0.2 * t - 1.3)
        d5 = 5.0 * math.cos(0.6 * t - 3.0) + 5.0 * math.cos(0.3 * t - 1.3)
    else:
        d1 = 8.0 * math.sin(0.7 * t - 3.0) + 4.0 * math.cos(0.6 * t)
        d4 = 7.0 * math.cos(0.5 * t - 2.0) - 3.0 * math.sin(0.3 * t)
        d5 = 9.0 * math.cos(0.8 * t) - 3.0 * math.cos(0.5 * t - 1.2)
    return (d1, 0.0, 0.0, d4, d5)


def simulate(
    config: dict,
    T: float,
    h: float = 0.01,
    plant: AUVParams | None = None,
    disturbance=case1_disturbance,
    trajectory: dict = CASE1_TRAJECTORY,
    initial=CASE1_INITIAL,
) -> dict[str, np.ndarray]:
    """Closed loop of one tracker and the reference plant (ZOH commands); returns time series."""
    plant = plant or AUVParams()
    traj = make_trajectory(trajectory)
    tracker = make_tracker(config, h)
    n = round(T / h)
    s = np.array(initial, dtype=float)
    out = {
        "t": np.arange(n) * h,
        "err": np.zeros(n),
        "state": np.zeros((n, 10)),
        "tau": np.zeros((n, 3)),
        "tau_d": np.zeros((n, 5)),
        "diag": np.zeros((n, len(tracker.diagnostic_names))),
    }
    for k in range(n):
        t = k * h
        ref = traj.reference(t)
        cmd = tracker.step(t, ref, Measurement.from_sequence(s))
        tau_d = disturbance(t)
        out["err"][k] = math.dist(s[:3], ref.position)
        out["state"][k] = s
        out["tau"][k] = cmd.as_tuple()
        out["tau_d"][k] = tau_d
        out["diag"][k] = tracker.diagnostics()
        s = rk4_step(s, cmd.as_tuple(), tau_d, h, plant)
        assert np.all(np.isfinite(s)), f"plant state not finite at t = {t:.2f} s"
    return out


def rmse(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def test_shipped_methods_are_the_four_of_the_paper():
    assert set(METHODS) <= set(method_names())


_RUNS: dict[str, dict] = {}


def case1_run(method: str) -> dict:
    """The 120 s case-1 run of ``method``, computed once per test session."""
    if method not in _RUNS:
        _RUNS[method] = simulate({"method": method}, T=120.0)
    return _RUNS[method]


@pytest.mark.parametrize("method", METHODS)
def test_case1_converges_quick(method):
    """120 s (past the disturbance switch at 100 s): the position error settles below 0.6 m."""
    r = case1_run(method)
    after = r["t"] >= 40.0
    assert r["err"][after].max() < 0.6
    assert rmse(r["err"][after]) < 0.3
    from agents.controllers import DEFAULT_LIMITS

    limits = tuple(DEFAULT_LIMITS[k] for k in ("tau_u", "tau_q", "tau_r"))
    assert np.all(np.abs(r["tau"]) <= np.array(limits) + 1e-12)


def test_fosmo_estimates_lumped_disturbance():
    """Nominal model = plant: the true lumped disturbance is tau_d / m (u, q, r channels)."""
    r = case1_run("fosmo-fotsmc")
    m = AUVParams().masses
    true = r["tau_d"][:, [0, 3, 4]] / np.array([m[0], m[3], m[4]])
    names = make_tracker({"method": "fosmo-fotsmc"}, 0.01).diagnostic_names
    est = r["diag"][:, [names.index(n) for n in ("dhat_u", "dhat_q", "dhat_r")]]
    after = (r["t"] >= 20.0) & ((r["t"] < 100.0) | (r["t"] >= 102.0))
    for i in range(3):
        err = rmse(est[after, i] - true[after, i])
        assert err < 0.05, f"channel {i}: RMSE {err:.4f}"
        assert err < 0.2 * rmse(true[after, i])  # well below the disturbance itself
    # right after the abrupt switch at 100 s the estimate catches up within 2 s
    window = (r["t"] >= 101.0) & (r["t"] < 102.0)
    assert np.max(np.abs(est[window] - true[window])) < 0.25


def test_swapped_plant_still_tracks():
    """A plant whose damping and added mass differ from the nominal model: the observer absorbs it.

    (Surge drag stays within the 150 N limit at the path's 4.27 m/s peaks: 125 N here.)"""
    plant = AUVParams(X_u=-10.0, X_uu=-4.5, M_q=-55.0, N_r=-40.0, Y_vdot=-30.0, M_qdot=-4.0)
    r = simulate({"method": "fosmo-fotsmc"}, T=80.0, plant=plant)
    assert r["err"][r["t"] >= 40.0].max() < 0.6


def test_yaw_and_pitch_authority_cover_the_munk_moment():
    """The default limits keep the plant controllable over the whole kinematic envelope: at the top
    speed the surge limit allows and the largest desired rate (rate_max), the steady sway (heave)
    velocity makes a destabilising Munk moment (m1 - m2) u v ((m3 - m1) u w in pitch) that the yaw
    (pitch) torque must overpower, with the largest case-2 disturbance moment (13 N m) on top."""
    from agents.controllers import DEFAULT_LIMITS
    from agents.kinematics import KinematicGains

    p = AUVParams()
    m1, m2, m3 = p.masses[:3]
    tau_u, tau_q, tau_r = (DEFAULT_LIMITS[k] for k in ("tau_u", "tau_q", "tau_r"))
    u = (p.X_u + math.sqrt(p.X_u**2 - 4.0 * p.X_uu * tau_u)) / (-2.0 * p.X_uu)  # d1(u) u = tau_u
    assert (-p.X_u - p.X_uu * u) * u == pytest.approx(tau_u)
    rate = KinematicGains().rate_max
    disturbance = 13.0  # [N m] max |tau_d4|, |tau_d5| of case 2 (case 1: 12)
    # steady turn: 0 = -m1 u r - d2(v) v  and  0 = (m1 - m2) u v - d5(r) r + tau_r
    F = m1 * u * rate
    v = (p.Y_v + math.sqrt(p.Y_v**2 - 4.0 * p.Y_vv * F)) / (-2.0 * p.Y_vv)
    yaw_hold = (m2 - m1) * u * v - (-p.N_r - p.N_rr * rate) * rate
    w = (p.Z_w + math.sqrt(p.Z_w**2 - 4.0 * p.Z_ww * F)) / (-2.0 * p.Z_ww)
    pitch_hold = (m3 - m1) * u * w - (-p.M_q - p.M_qq * rate) * rate
    assert yaw_hold > 50.0  # the former 50 N m limit could not even hold the turn at top speed
    assert yaw_hold + disturbance < tau_r
    assert pitch_hold + disturbance < tau_q


@pytest.mark.parametrize("speed", [3.0, 4.27])
def test_catches_a_reference_behind_and_beside(speed):
    """The vehicle (1.5 m/s, heading +x) is 8 m ahead of its reference and 2 m beside it; the reference
    moves along +x at 3 m/s or at the case-1 path's peak speed. The vehicle slows down, lets the
    reference come up and falls in: it does not run away or circle."""
    traj = {"type": "line", "velocity": [speed, 0.0, 0.0], "origin": [-8.0, 2.0, 0.0]}
    r = simulate(
        {"method": "fosmo-fotsmc"},
        T=25.0,
        disturbance=lambda t: (0.0,) * 5,
        trajectory=traj,
        initial=(0.0, 0.0, 0.0, 0.0, 0.0, 1.5, 0.0, 0.0, 0.0, 0.0),
    )
    assert r["err"].max() < 12.0
    assert r["err"][r["t"] >= 15.0].max() < 0.2


def test_deterministic_and_reset():
    cfg = {"method": "fosmo-fotsmc"}
    a = simulate(cfg, T=5.0)
    b = simulate(cfg, T=5.0)
    assert np.array_equal(a["tau"], b["tau"])
    traj = make_trajectory(CASE1_TRAJECTORY)
    tracker = make_tracker(cfg, 0.01)
    meas = Measurement.from_sequence(CASE1_INITIAL)
    first = [tracker.step(k * 0.01, traj.reference(k * 0.01), meas).as_tuple() for k in range(50)]
    tracker.reset()
    again = [tracker.step(k * 0.01, traj.reference(k * 0.01), meas).as_tuple() for k in range(50)]
    assert first == again


def test_diagnostics_match_names():
    tracker = make_tracker({"method": "eso-fotsmc", "fractional_method": "gl"}, 0.01)
    traj = make_trajectory(CASE1_TRAJECTORY)
    tracker.step(0.0, traj.reference(0.0), Measurement.from_sequence(CASE1_INITIAL))
    assert len(tracker.diagnostics()) == len(tracker.diagnostic_names)
    assert tracker.diagnostic_names[:3] == ("ud", "qd", "rd")


def test_overrides_and_limits_apply():
    cfg = validate_tracking_config(
        {"method": "fosmo-fotsmc", "limits": {"tau_u": 80}, "overrides": {"controller": {"K1": [1, 2, 3]}}},
        "scenario.toml [vehicle]",
    )
    assert cfg["limits"]["tau_u"] == 80.0 and cfg["controller"]["K1"] == [1, 2, 3]
    assert cfg["controller"]["K2"] == [2.5, 4.5, 4.5]  # untouched keys keep the method's value
    r = simulate({"method": "fosmo-fotsmc", "limits": {"tau_u": 80}}, T=3.0)
    assert np.abs(r["tau"][:, 0]).max() <= 80.0


def test_a_config_checked_again_gives_a_fresh_copy_and_a_near_twin_is_still_checked():
    """validate_tracking_config keeps the resolved form of a config that passed (by its content):
    asked again, a copy of it that the caller may change; a config that differs in one value (a bool
    against its int, an int against its float) is checked on its own."""
    config = {"method": "fosmo-fotsmc", "limits": {"tau_u": 80}}
    first = validate_tracking_config(config)
    first["limits"]["tau_u"] = -1.0  # the caller's copy
    config["limits"]["tau_u"] = 80  # (the same content as before)
    second = validate_tracking_config(config)
    assert second["limits"]["tau_u"] == 80.0 and second is not first
    assert second["observer"] is not first["observer"]
    with pytest.raises(ValueError, match="'compensation' = 1 is not valid"):
        validate_tracking_config({"method": "fosmo-fotsmc", "compensation": 1})
    assert validate_tracking_config({"method": "fosmo-fotsmc", "compensation": True})["compensation"] is True
    with pytest.raises(ValueError, match="'compensation' = 1 is not valid"):
        validate_tracking_config({"method": "fosmo-fotsmc", "compensation": 1})  # after true passed


@pytest.mark.parametrize(
    "config, fragment",
    [
        ({"method": "nope"}, "'method' = 'nope'"),
        ({}, "'method' is required"),
        ({"method": "smo-smc", "bogus": 1}, "unknown key(s) ['bogus']"),
        ({"method": "smo-smc", "fractional_method": "fft"}, "'fractional_method' = 'fft'"),
        ({"method": "smo-smc", "limits": {"tau_x": 1}}, "limits.tau_x"),
        ({"method": "smo-smc", "limits": {"tau_u": -5}}, "limits.tau_u' = -5"),
        ({"method": "smo-smc", "overrides": {"plant": {}}}, "overrides.plant"),
        ({"method": "smo-smc", "overrides": {"observer": {"k9": 1}}}, "unknown key(s) ['k9']"),
        ({"method": "fosmo-fotsmc", "overrides": {"observer": {"m": [0.5, -0.5, -0.5]}}}, "'m[0]' = 0.5"),
        ({"method": "fosmo-fotsmc", "overrides": {"controller": {"omega": 1.2}}}, "'omega[0]' = 1.2"),
        ({"method": "fosmo-fotsmc", "overrides": {"kinematics": {"k_x": -1}}}, "'k_x' = -1.0"),
        ({"method": "fosmo-fotsmc", "overrides": {"kinematics": {"o_z": -0.5}}}, "'o_z' = -0.5 must be >= 0"),
        ({"method": "fosmo-fotsmc", "nominal_model": {"mass": 30}}, "unknown key 'mass'"),
    ],
)
def test_validate_tracking_config_errors(config, fragment):
    with pytest.raises(ValueError) as exc:
        validate_tracking_config(config, "scenario.toml [vehicles.auv1]")
    assert "scenario.toml [vehicles.auv1]" in str(exc.value)
    assert fragment in str(exc.value)


@pytest.mark.slow
def test_case1_full_200s_all_methods():
    """The paper's 200 s case 1: every method converges; the errors are reported on failure."""
    results = {}
    for method in METHODS:
        r = simulate({"method": method}, T=200.0)
        after = r["t"] >= 40.0
        results[method] = (
            rmse(r["err"]),
            float(np.mean(np.abs(r["err"]))),
            float(r["err"][after].max()),
            rmse(r["err"][after]),
        )
    for method, (e_rmse, e_mae, e_max, _) in results.items():
        assert e_max < 0.6, f"{method}: {results}"
        assert e_rmse < 2.0 and e_mae < 1.0, f"{method}: {results}"
    # the ranking of the methods is not asserted here: it depends on the conditions
    # (`auv-cosim experiment methods`, docs/results.md "Case 1")


def case1_table(T: float = 200.0) -> list[tuple[str, float, float, float, float, float]]:
    """Per method: position RMSE, MAE [m] over [0, T], RMSE after 40 s [m], median and mean cost of
    one Tracker.step [us] (soe fractional operators)."""
    import time

    rows = []
    for method in METHODS:
        traj = make_trajectory(CASE1_TRAJECTORY)
        tracker = make_tracker({"method": method, "fractional_method": "soe"}, 0.01)
        plant = AUVParams()
        s = np.array(CASE1_INITIAL, dtype=float)
        n = round(T / 0.01)
        err = np.zeros(n)
        cost = np.zeros(n)
        for k in range(n):
            t = k * 0.01
            ref = traj.reference(t)
            meas = Measurement.from_sequence(s)
            t0 = time.perf_counter()
            cmd = tracker.step(t, ref, meas)
            cost[k] = time.perf_counter() - t0
            err[k] = math.dist(s[:3], ref.position)
            s = rk4_step(s, cmd.as_tuple(), case1_disturbance(t), 0.01, plant)
        after = np.arange(n) * 0.01 >= 40.0
        rows.append(
            (
                method,
                rmse(err),
                float(np.mean(np.abs(err))),
                rmse(err[after]),
                float(np.median(cost) * 1e6),
                float(np.mean(cost) * 1e6),
            )
        )
    return rows


def test_sideslip_compensation_removes_the_steady_turn_error():
    """A steady turn (R = 20 m circle at 3 m/s): the sway velocity of the turn leaves Eq. 18 as printed
    a cross-track error of about k_psi v / v_p^2; with the course / flight-path errors it vanishes."""
    traj = {"type": "helix", "radius": 20.0, "omega": 0.15}
    on_path = (0.0, 0.0, 0.0, 0.0, 0.0, 3.0, 0.0, 0.0, 0.0, 0.0)
    errors = {}
    for flag in (False, True):
        cfg = {"method": "fosmo-fotsmc", "overrides": {"kinematics": {"sideslip_compensation": flag}}}
        r = simulate(cfg, T=40.0, disturbance=lambda t: (0.0,) * 5, trajectory=traj, initial=on_path)
        errors[flag] = float(r["err"][r["t"] >= 20.0].max())
    assert errors[False] > 0.1
    assert errors[True] < 0.02, errors


def _settle_time(err: np.ndarray, t: np.ndarray, bound: float) -> float:
    """First time after which err stays below bound [s]."""
    above = np.nonzero(err >= bound)[0]
    return float(t[above[-1] + 1]) if above.size else 0.0


DEPTH_STEP_LINE = {"type": "line", "velocity": [1.5, 0.0, 0.0], "origin": [0.0, 0.0, 5.0]}


def depth_step(o_z: float, T: float = 40.0) -> tuple[float, float]:
    """The 5 m depth step of docs/paper-notes.md ("Tracking layer", "o_z"): fosmo-fotsmc with the
    k_z term's smoothing o_z, a vehicle at (0, 0, 0) with u = 1.5 m/s on the line (1.5 t, 0, 5) m, no
    disturbance. Returns (time after which |p - p_r| stays below 0.5 m [s], |p - p_r| at T [m])."""
    cfg = {"method": "fosmo-fotsmc", "overrides": {"kinematics": {"o_z": o_z}}}
    r = simulate(
        cfg,
        T=T,
        disturbance=lambda t: (0.0,) * 5,
        trajectory=DEPTH_STEP_LINE,
        initial=(0.0, 0.0, 0.0, 0.0, 0.0, 1.5, 0.0, 0.0, 0.0, 0.0),
    )
    return _settle_time(r["err"], r["t"], 0.5), float(r["err"][-1])


def test_depth_step_settles_faster_with_the_wider_kz_smoothing():
    """The k_z term is pitch stiffness growing with |z_e|, so with o_z = o = 1 it holds the vehicle
    off the path longer than with the shipped o_z = 3; both converge."""
    settle = {}
    for o_z in (1.0, 3.0):
        settle[o_z], final = depth_step(o_z)
        assert final < 0.25, (o_z, final)
    assert settle[3.0] < 0.7 * settle[1.0], settle


ADAPTIVE_TIMES_S = (20.0, 40.0, 60.0, 80.0, 100.0)


def adaptive_gains(method: str, T: float = 200.0, clipped: bool = True) -> dict:
    """Case 1 with ``method``: per channel (u, q, r) the share of steps at which the observer's L_hat
    sits at its clip L_max and the controller's L_hat3 at L3_max (``clipped``), or, with the clips
    lifted to 1e300 (the printed laws), the largest L_hat at ADAPTIVE_TIMES_S and the time [s] at
    which the loop stopped being finite (None: it stayed finite)."""
    method_tables = load_method(method)
    overrides: dict = {}
    if not clipped:
        if "L3_max" in method_tables["controller"]:
            overrides["controller"] = {"L3_max": 1e300}
        if "L_max" in method_tables["observer"]:
            overrides["observer"] = {"L_max": 1e300}
    # the reference kernel: this reads the observer's and the controller's own states every step
    tracker = make_tracker({"method": method, "overrides": overrides}, 0.01, kernel="reference")
    obs, ctl = tracker.observer, tracker.controller
    traj = make_trajectory(CASE1_TRAJECTORY)
    s = np.array(CASE1_INITIAL, dtype=float)
    n = round(T / 0.01)
    L = np.full((n, 3), np.nan)
    L3 = np.full((n, 3), np.nan)
    stopped = None
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(n):
            t = k * 0.01
            try:
                cmd = tracker.step(t, traj.reference(t), Measurement.from_sequence(s))
                s = rk4_step(s, cmd.as_tuple(), case1_disturbance(t), 0.01, AUVParams())
            except (OverflowError, ValueError):
                stopped = t
                break
            L[k] = getattr(obs, "L_hat", (np.nan,) * 3)
            L3[k] = getattr(ctl, "L_hat3", (np.nan,) * 3)
            if not np.all(np.isfinite(s)):
                stopped = t
                break
    out: dict = {"method": method, "stopped_s": stopped}
    if clipped:
        L_max = method_tables["observer"].get("L_max")
        out["at_L_max"] = None if L_max is None else np.mean(L >= np.array(L_max), axis=0).tolist()
        L3_max = method_tables["controller"].get("L3_max")
        out["at_L3_max"] = None if L3_max is None else np.mean(L3 >= np.array(L3_max), axis=0).tolist()
    else:
        rows = [min(round(ts / 0.01), n - 1) for ts in ADAPTIVE_TIMES_S]
        out["L_hat_at"] = [L[i].tolist() for i in rows]
        out["L_hat3_at"] = [L3[i].tolist() for i in rows]
    return out


def print_adaptive_gains() -> None:
    """The adaptive laws on case 1, clipped (shipped) and as printed (clips lifted)."""
    print("adaptive gains, case 1, 200 s: share of steps at the clip, channels u q r")
    for method in METHODS:
        r = adaptive_gains(method)
        at_L = "-" if r["at_L_max"] is None else " ".join(f"{x:.3f}" for x in r["at_L_max"])
        at_L3 = "-" if r["at_L3_max"] is None else " ".join(f"{x:.3f}" for x in r["at_L3_max"])
        print(f"  {method:14s} L_hat at L_max: {at_L:20s} L_hat3 at L3_max: {at_L3}")
    times = " ".join(f"{t:g}" for t in ADAPTIVE_TIMES_S)
    print(f"without the clips (the printed laws): L_hat (u q r) at t = {times} s; L_hat3 at the same times")
    for method in METHODS:
        r = adaptive_gains(method, clipped=False)
        stop = "stays finite" if r["stopped_s"] is None else f"not finite at t = {r['stopped_s']:.2f} s"
        print(f"  {method}: {stop}")
        for t, Lk, L3k in zip(ADAPTIVE_TIMES_S, r["L_hat_at"], r["L_hat3_at"], strict=True):
            row = " ".join(f"{x:9.4g}" for x in Lk), " ".join(f"{x:9.4g}" for x in L3k)
            print(f"    t = {t:5.1f}  L_hat {row[0]}  L_hat3 {row[1]}")


def anti_windup_table(T: float = 200.0) -> list[tuple[str, str, float, float, float]]:
    """Case 1 per method and anti-windup rule (agents.controllers.ANTI_WINDUP_RULES; FOTSMC methods
    also with the rule applied to the fractional memory, ``freeze_memory = true``): position RMSE,
    MAE [m] over [0, T] and RMSE after 10 s [m]."""
    from agents.controllers import ANTI_WINDUP_RULES

    rows = []
    for method in METHODS:
        variants = [(rule, {"anti_windup": rule}) for rule in ANTI_WINDUP_RULES]
        if load_method(method)["controller"]["type"] == "fotsmc":
            variants.append(("continuous + memory", {"freeze_memory": True}))
        for label, controller in variants:
            r = simulate({"method": method, "overrides": {"controller": controller}}, T=T)
            e = r["err"]
            rows.append((method, label, rmse(e), float(np.mean(np.abs(e))), rmse(e[r["t"] >= 10.0])))
    return rows


if __name__ == "__main__":  # .venv/bin/python -m tests.test_tracking [adaptive | anti-windup]
    import sys

    if sys.argv[1:] == ["adaptive"]:
        print_adaptive_gains()
        sys.exit(0)
    if sys.argv[1:] == ["anti-windup"]:
        print(f"{'method':14s} {'anti_windup':20s} {'RMSE [m]':>9s} {'MAE [m]':>8s} {'RMSE>10s':>9s}")
        for row in anti_windup_table():
            print(f"{row[0]:14s} {row[1]:20s} {row[2]:9.4f} {row[3]:8.4f} {row[4]:9.4f}")
        sys.exit(0)
    print(
        f"{'method':14s} {'RMSE [m]':>9s} {'MAE [m]':>8s} {'RMSE>40s':>9s} {'step median [us]':>17s} "
        f"{'mean [us]':>10s}"
    )
    for row in case1_table():
        print(f"{row[0]:14s} {row[1]:9.4f} {row[2]:8.4f} {row[3]:9.4f} {row[4]:17.1f} {row[5]:10.1f}")
    print("5 m depth step (fosmo-fotsmc): o_z, time within 0.5 m for good [s], error at 40 s [m]")
    for o_z in (1.0, 2.0, 3.0):
        settle_s, final_m = depth_step(o_z)
        print(f"  {o_z:4.1f} {settle_s:6.2f} {final_m:6.3f}")
