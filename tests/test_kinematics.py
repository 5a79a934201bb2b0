"""Kinematic controller (Eq. 13, 14, 18) and reference trajectories."""

from __future__ import annotations

import math

import pytest

from agents.kinematics import KinematicController, KinematicGains, reference_attitude, wrap_angle
from agents.messages import Measurement, Reference
from agents.trajectory import make_trajectory

H = 0.01


def on_reference(ref: Reference, **changes) -> Measurement:
    """A vehicle exactly on the reference point with the reference attitude (plus changes)."""
    theta_r, psi_r, _, _, vp = reference_attitude(ref.velocity, ref.acceleration)
    values = dict(
        x=ref.position[0],
        y=ref.position[1],
        z=ref.position[2],
        theta=theta_r,
        psi=psi_r,
        u=vp,
        v=0.0,
        w=0.0,
        q=0.0,
        r=0.0,
    )
    values.update(changes)
    return Measurement(**values)


def test_reference_attitude_signs_z_down():
    # diving (zdot > 0 with z down) means nose down: theta_r < 0; heading along +y is +pi/2
    theta_r, psi_r, _, _, vp = reference_attitude((0.0, 1.0, 1.0), (0.0, 0.0, 0.0))
    assert theta_r == pytest.approx(-math.pi / 4)
    assert psi_r == pytest.approx(math.pi / 2)
    assert vp == pytest.approx(math.sqrt(2.0))


@pytest.mark.parametrize(
    "config",
    [
        {"type": "figure8_helix"},
        {"type": "helix", "radius": 15.0, "omega": -0.08, "dive_rate": 0.3},
    ],
)
def test_reference_rates_match_finite_differences(config):
    traj = make_trajectory(config)
    for t in (3.0, 17.0, 41.0, 95.0):
        ref = traj.reference(t)
        _, _, thetadot, psidot, _ = reference_attitude(ref.velocity, ref.acceleration)
        d = 1e-5
        refs = [traj.reference(s) for s in (t - d, t + d)]
        a = [reference_attitude(r.velocity, r.acceleration) for r in refs]
        assert thetadot == pytest.approx((a[1][0] - a[0][0]) / (2 * d), abs=1e-7)
        assert psidot == pytest.approx(wrap_angle(a[1][1] - a[0][1]) / (2 * d), abs=1e-7)


def test_zero_error_gives_feedforward_only():
    traj = make_trajectory({"type": "figure8_helix"})
    kin = KinematicController(KinematicGains(), H)
    for t in (0.0, 20.0, 70.0):
        ref = traj.reference(t)
        theta_r, _, thetadot, psidot, vp = reference_attitude(ref.velocity, ref.acceleration)
        u_d, q_d, r_d = kin.update(on_reference(ref), ref)
        assert (kin.x_e, kin.y_e, kin.z_e) == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
        assert u_d == pytest.approx(vp)
        assert q_d == pytest.approx(thetadot)
        assert r_d == pytest.approx(psidot * math.cos(theta_r))


def test_error_is_expressed_in_the_body_frame():
    ref = Reference(position=(0.0, 0.0, 0.0), velocity=(0.0, 1.0, 0.0))  # heading +y (psi = pi/2)
    kin = KinematicController(KinematicGains(), H)
    kin.update(on_reference(ref, x=1.0, y=2.0, z=0.5), ref)
    # body x is earth +y, body y (starboard) is earth -x, body z is down
    assert (kin.x_e, kin.y_e, kin.z_e) == pytest.approx((2.0, -1.0, 0.5))


def test_along_track_lag_increases_surge_demand():
    ref = Reference(position=(10.0, 0.0, 0.0), velocity=(1.5, 0.0, 0.0))
    kin = KinematicController(KinematicGains(), H)
    u_lag, _, _ = kin.update(on_reference(ref, x=8.0), ref)  # 2 m behind
    kin.reset()
    u_ahead, _, _ = kin.update(on_reference(ref, x=12.0), ref)  # 2 m ahead
    assert u_lag > 1.5 > u_ahead
    assert u_lag == pytest.approx(1.5 + 1.5 * 2.0)  # -k_x x_e with k_x = 1.5


def test_cross_track_and_depth_errors_steer_back():
    ref = Reference(position=(0.0, 0.0, 5.0), velocity=(2.0, 0.0, 0.0))
    kin = KinematicController(KinematicGains(), H)
    _, _, r_d = kin.update(on_reference(ref, y=0.1), ref)  # 0.1 m to starboard
    assert r_d < 0.0  # turn to port
    kin.reset()
    _, q_d, _ = kin.update(on_reference(ref, z=5.1), ref)  # 0.1 m too deep
    assert q_d > 0.0  # nose up


def test_desired_rates_are_saturated_and_differentiated():
    gains = KinematicGains(rate_max=0.3, u_d_max=2.0)
    kin = KinematicController(gains, H)
    ref = Reference(position=(0.0, 0.0, 0.0), velocity=(1.0, 0.0, 0.0))
    u_d, _, r_d = kin.update(on_reference(ref, x=-5.0, y=5.0), ref)
    assert u_d == 2.0 and r_d == -0.3
    assert kin.ud_dot == 0.0  # first step: no difference yet
    ref2 = Reference(position=(0.01, 0.0, 0.0), velocity=(1.0, 0.0, 0.0))
    u_d2, _, _ = kin.update(on_reference(ref2, x=0.01, u=1.0), ref2)
    assert kin.ud_dot == pytest.approx((u_d2 - u_d) / H)


@pytest.mark.parametrize(
    "config",
    [
        {"type": "figure8_helix", "amplitude": 30, "omega": 0.1, "dive_rate": 0.2, "origin": [1, 2, 3]},
        {"type": "line", "velocity": [1.0, 0.5, 0.1]},
        {"type": "helix", "radius": 10.0, "omega": 0.2},
    ],
)
def test_trajectory_derivatives_are_consistent(config):
    traj = make_trajectory(config)
    d = 1e-5
    for t in (0.5, 12.0, 77.0):
        _, v, a = traj.derivatives(t)
        pm, vm, _ = traj.derivatives(t - d)
        pp, vp, _ = traj.derivatives(t + d)
        for i in range(3):
            assert v[i] == pytest.approx((pp[i] - pm[i]) / (2 * d), abs=1e-6)
            assert a[i] == pytest.approx((vp[i] - vm[i]) / (2 * d), abs=1e-6)
        assert traj.heading(t) == pytest.approx(math.atan2(v[1], v[0]))


def test_case1_path_is_a_figure_eight_helix():
    traj = make_trajectory({"type": "figure8_helix"})
    p0 = traj.reference(0.0)
    assert p0.position == (0.0, 0.0, 0.0)
    assert p0.velocity == pytest.approx((3.0, 3.0, 0.5))  # peak speed 4.27 m/s
    assert traj.reference(200.0).position[2] == pytest.approx(100.0)  # 0.5 m/s dive, 100 m in 200 s


@pytest.mark.parametrize(
    "config, fragment",
    [
        ({"type": "spiral"}, "'type' = 'spiral'"),
        ({"type": "line", "velocity": [0, 0, 0]}, "'velocity'"),
        ({"type": "line", "speed": 2}, "unknown key(s) ['speed']"),
        ({"type": "figure8_helix", "amplitude": -1}, "'amplitude' = -1"),
        ({"type": "figure8_helix", "origin": [0, 0]}, "'origin'"),
        ({"type": "helix", "omega": "fast"}, "'omega' = 'fast'"),
    ],
)
def test_trajectory_config_errors(config, fragment):
    with pytest.raises(ValueError) as exc:
        make_trajectory(config, where="leader.trajectory")
    assert "leader.trajectory" in str(exc.value) and fragment in str(exc.value)


def test_command_filter_smooths_a_jump_of_the_desired_speed():
    """A 0.2 m/s jump of the reference speed (an event-triggered broadcast) moves u_d by h / (tau_f + h)
    of the jump per step, so U_d dot stays about jump / tau_f instead of jump / h."""
    tau_f = 0.1
    kin = KinematicController(KinematicGains(command_filter=tau_f), H)
    raw = KinematicController(KinematicGains(), H)
    ref = Reference(position=(0.0, 0.0, 0.0), velocity=(3.0, 0.0, 0.0))
    for k in (kin, raw):
        k.update(on_reference(ref), ref)
    jump = Reference(position=(0.0, 0.0, 0.0), velocity=(3.2, 0.0, 0.0))
    u_d, _, _ = kin.update(on_reference(ref), jump)
    u_raw, _, _ = raw.update(on_reference(ref), jump)
    assert u_raw == pytest.approx(3.2) and raw.ud_dot == pytest.approx(0.2 / H)
    assert u_d == pytest.approx(3.0 + 0.2 * H / (tau_f + H))
    assert kin.ud_dot == pytest.approx(0.2 / (tau_f + H))
    for _ in range(100):  # 1 s = 10 tau_f: converged to the law's value
        u_d, _, _ = kin.update(on_reference(ref), jump)
    assert u_d == pytest.approx(3.2, abs=1e-4)


def test_sideslip_compensation_uses_the_velocity_direction():
    ref = Reference(position=(0.0, 0.0, 0.0), velocity=(2.0, 0.0, 0.0))
    gains = KinematicGains(sideslip_compensation=True)
    kin = KinematicController(gains, H)
    kin.update(on_reference(ref, u=2.0, v=0.2, w=-0.1), ref)
    assert kin.psi_e == pytest.approx(math.atan(0.2 / 2.0))  # course = heading + beta
    assert kin.theta_e == pytest.approx(math.atan(0.1 / 2.0))  # flight path = pitch - alpha
    kin.reset()
    kin.update(on_reference(ref, u=0.2, v=0.2), ref)  # slow: beta with u' = sideslip_u_min
    assert kin.psi_e == pytest.approx(math.atan(0.2 / gains.sideslip_u_min))
    kin.reset()
    kin.update(on_reference(ref, u=-0.5, v=0.2), ref)  # backing: the heading itself
    assert kin.psi_e == 0.0
    plain = KinematicController(KinematicGains(), H)
    plain.update(on_reference(ref, u=2.0, v=0.2), ref)
    assert plain.psi_e == 0.0  # default: Eq. 18 as printed


@pytest.mark.parametrize("dz", [-2.0, -0.3, 0.3, 2.0])
@pytest.mark.parametrize("theta_e", [-0.2, -0.02, 0.02, 0.2])
def test_kz_term_is_non_positive_in_dV1_for_either_depth_error(dz, theta_e):
    """The reading of Eq. 18's k_z term chosen by its proof (docs/paper-notes.md, "The k_z and k_y
    terms re-read against the proof"): it enters dV1/dt as (q_d part) * sin(theta_e), and the printed
    bound -|z_e| (k_z - |w| - 2 v_p) needs that part non-positive for z_e of either sign, i.e. the
    factor |z_e| (not z_e) and the minus sign. Level path, so theta_e = theta and R leaves z alone."""
    ref = Reference(position=(0.0, 0.0, 5.0), velocity=(2.0, 0.0, 0.0))
    meas = on_reference(ref, z=5.0 + dz, theta=theta_e)
    q = {}
    for k_z in (12.0, 1e-12):
        kin = KinematicController(KinematicGains(k_z=k_z, rate_max=100.0), H)
        q[k_z] = kin.update(meas, ref)[1]
        z_e = kin.z_e
    term = q[12.0] - q[1e-12]
    assert abs(z_e) > 0.0 and term != 0.0
    assert term * math.sin(theta_e) < 0.0


def kz_and_ky_terms(o: float, o_z: float) -> tuple[float, float]:
    """The k_z term's part of q_d and the k_y term's part of r_d for one off-path pose (each: the
    command with the gain minus the command with the gain ~0)."""
    ref = Reference(position=(0.0, 0.0, 5.0), velocity=(2.0, 0.0, 0.0))
    meas = on_reference(ref, x=0.7, y=0.4, z=7.0, theta=0.1)
    out = {}
    for k_z, k_y in ((12.0, 2.0), (1e-12, 2.0), (12.0, 1e-12)):
        gains = KinematicGains(k_z=k_z, k_y=k_y, o=o, o_z=o_z, rate_max=100.0, u_d_max=100.0)
        out[k_z, k_y] = KinematicController(gains, H).update(meas, ref)
    return out[12.0, 2.0][1] - out[1e-12, 2.0][1], out[12.0, 2.0][0] - out[12.0, 1e-12][0]


def test_o_z_softens_only_the_kz_term_and_zero_means_o():
    """o_z is the k_z term's own smoothing width (docs/paper-notes.md, "o_z"): a wider o_z makes the
    k_z term weaker for the same error, o_z = 0 behaves as o_z = o, and the k_y term does not
    depend on o_z."""
    kz = {o_z: kz_and_ky_terms(1.0, o_z)[0] for o_z in (0.25, 1.0, 3.0)}
    assert abs(kz[0.25]) > abs(kz[1.0]) > abs(kz[3.0]) > 0.0
    assert kz_and_ky_terms(1.0, 0.0) == kz_and_ky_terms(1.0, 1.0)
    assert kz_and_ky_terms(0.5, 0.0) == kz_and_ky_terms(0.5, 0.5)
    assert len({kz_and_ky_terms(1.0, o_z)[1] for o_z in (0.0, 0.25, 3.0)}) == 1
