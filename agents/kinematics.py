"""Kinematic controller of the paper (Section 3.1): Eq. 13 (reference attitudes), Eq. 14 (body-frame
error model) and Eq. 18 (desired velocities U_d = (u_d, q_d, r_d)).

Reconstructed (docs/paper-notes.md, section "Tracking layer"):

- tracking error (x_e, y_e, z_e) = R(theta, psi)^T (p - p_r) with R = Rz(psi) Ry(theta) the
  body-to-earth rotation (roll neglected); theta_e = theta - theta_r, psi_e = psi - psi_r (wrapped);
- theta_r = atan2(-zdot_r, sqrt(xdot_r^2 + ydot_r^2)) (z down: a diving path has theta_r < 0),
  psi_r = atan2(ydot_r, xdot_r), their rates analytic from the reference acceleration;
- Eq. 18, with the signs fixed by the Lyapunov function V1 of Eq. 19 (the cross terms cancel):

      u_d = -k_x x_e + v_p (cos theta_r cos theta cos psi_e + sin theta_r sin theta)
            - k_y |y_e| x_e / (o + |x_e|)
      q_d = thetadot_r - k_theta sin theta_e + v_p z_e cos psi_e
            - k_z |z_e| sin theta_e / (o_z + |sin theta_e|)
      r_d = cos theta (psidot_r - k_psi sin psi_e - v_p y_e cos theta_r)

  The paper's k_y / k_z terms are printed as k_y |y_e| sign(x_e) / (o + |x_e|); that is discontinuous
  at x_e = 0 (a jump of 2 k_y |y_e| / o), so we use the continuous x_e / (o + |x_e|), which keeps the
  term's sign in dV1/dt non-positive and bounds it by k_y |y_e|.
- o = 1.0 by default (not in the paper; docs/paper-notes.md explains why not "small"); the k_z term
  has its own constant o_z (``o_z``, 0 = the same o; the shipped methods use o_z = 3: the term is the
  pitch stiffening k_z |z_e| sin theta_e / o_z for small errors, and with o_z = o = 1 it slowed the
  depth change of case 2's delta formation past the paper's quick recovery; docs/paper-notes.md,
  "Tracking layer", "o_z");
- U_d is saturated (u_d in [u_d_min, u_d_max] m/s, |q_d|, |r_d| <= rate_max rad/s, defaults
  [-1, 6] m/s and 0.5 rad/s: what 150 N / 150 N m can deliver and hold against the Munk moment);
- sideslip compensation (not in the paper, ``sideslip_compensation``, off by default, on in the
  shipped methods): theta_e and psi_e are taken for the direction of the vehicle's velocity,
  theta_e = theta - alpha - theta_r and psi_e = wrap(psi + beta - psi_r), alpha = atan(w / u'),
  beta = atan(v / u'), u' = max(u, sideslip_u_min) (for u <= 0 the plain heading and pitch are used).
  Why: Eq. 14 has ydot_e = ... + v + v_p sin psi_e cos theta_r; Eq. 18 leaves the unactuated sway v
  uncompensated, so in a steady turn the law settles at y_e = k_psi v / v_p^2 (0.5 m on the case-2
  followers' inner slots at v_p = 1.7 m/s); with the course error, v + v_p sin psi_e ~ v_p sin(psi_e +
  beta) and the steady error vanishes (the same holds for w and z_e with the flight-path angle);
- command filter (not in the paper, ``command_filter`` = tau_f [s], 0 = off, the shipped methods use
  0.1 s): U_d is passed through a first-order filter U_d <- U_d + h / (tau_f + h) (U_d,law - U_d)
  before it is differentiated. Why: an event-triggered virtual reference (Eq. 39) has a velocity that
  jumps at every broadcast; the backward difference turned each 0.1 m/s jump of u_d into a
  m1 * 10 m/s^2 = 346 N feed-forward spike that saturated the surge command in the wrong direction;
- U_d dot is the backward difference of the (filtered) U_d over the step h (zero at the first step).

Plain Python floats throughout (the step runs 100 times per simulated second per vehicle).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from agents.messages import Measurement, Reference

_TWO_PI = 2.0 * math.pi
_PI = math.pi
_cos, _sin, _atan = math.cos, math.sin, math.atan


def wrap_angle(a: float) -> float:
    """Wrap an angle [rad] to [-pi, pi)."""
    return (a + math.pi) % _TWO_PI - math.pi


def reference_attitude(
    velocity: tuple[float, float, float], acceleration: tuple[float, float, float]
) -> tuple[float, float, float, float, float]:
    """Eq. 13: (theta_r, psi_r, thetadot_r, psidot_r, v_p) from the reference velocity [m/s] and
    acceleration [m/s^2]; angles in rad, rates in rad/s, v_p = |pdot_r| in m/s (z down)."""
    xd, yd, zd = velocity
    xdd, ydd, zdd = acceleration
    hs2 = xd * xd + yd * yd
    hs = math.sqrt(hs2)
    vp2 = hs2 + zd * zd
    vp = math.sqrt(vp2)
    theta_r = math.atan2(-zd, hs)
    psi_r = math.atan2(yd, xd)
    if hs > 1e-9:
        hs_dot = (xd * xdd + yd * ydd) / hs
        psidot_r = (xd * ydd - yd * xdd) / hs2
    else:  # vertical or resting reference: heading undefined, hold it
        hs_dot = 0.0
        psidot_r = 0.0
    thetadot_r = (-zdd * hs + zd * hs_dot) / vp2 if vp2 > 1e-18 else 0.0
    return theta_r, psi_r, thetadot_r, psidot_r, vp


@dataclass
class KinematicGains:
    """Eq. 18 gains (Section 5.1: k_x = 1.5, k_y = 2, k_z = 12, k_theta = 10, k_r = k_psi = 10)."""

    k_x: float = 1.5  # [1/s]
    k_y: float = 2.0  # [1/s]
    k_z: float = 12.0  # [rad/(m s)]
    k_theta: float = 10.0  # [rad/s]
    k_psi: float = 10.0  # [rad/s] (the paper's k_r)
    o: float = 1.0  # smoothing constant of the x_e/(o+|x_e|) term [m] (and of the k_z term if o_z = 0)
    o_z: float = 0.0  # smoothing constant of the k_z term's sin theta_e/(o_z+|sin theta_e|) [-] (0: o)
    u_d_min: float = -1.0  # desired surge limits [m/s]
    u_d_max: float = 6.0
    rate_max: float = 0.5  # |q_d|, |r_d| limit [rad/s]
    command_filter: float = 0.0  # time constant of the U_d command filter [s] (0: none)
    sideslip_compensation: bool = False  # psi_e, theta_e of the velocity direction (course, flight path)
    sideslip_u_min: float = 1.0  # surge speed below which beta, alpha use this value [m/s]


class KinematicController:
    """Eq. 18 as a stepwise object: ``update`` returns U_d and stores U_d dot and the errors."""

    def __init__(self, gains: KinematicGains, h: float) -> None:
        if not h > 0.0:
            raise ValueError(f"kinematics: step h = {h!r} must be > 0 [s]")
        self.g = gains
        self.h = float(h)
        self.o_z = gains.o_z if gains.o_z > 0.0 else gains.o  # the k_z term's constant in use
        self.reset()

    def reset(self) -> None:
        self._first = True
        self.u_d = self.q_d = self.r_d = 0.0
        self.ud_dot = self.qd_dot = self.rd_dot = 0.0  # [m/s^2], [rad/s^2]
        self.x_e = self.y_e = self.z_e = 0.0  # [m]
        self.theta_e = self.psi_e = 0.0  # [rad]

    def update(self, m: Measurement, ref: Reference) -> tuple[float, float, float]:
        """Desired (u_d [m/s], q_d [rad/s], r_d [rad/s]) for measurement m and reference ref."""
        # written out with local names below (this runs 100 times per simulated second per vehicle)
        g = self.g
        cos, sin = _cos, _sin
        theta_r, psi_r, thetadot_r, psidot_r, vp = reference_attitude(ref.velocity, ref.acceleration)
        th, ps = m.theta, m.psi
        cth, sth = cos(th), sin(th)
        cps, sps = cos(ps), sin(ps)
        px, py, pz = ref.position
        dx, dy, dz = m.x - px, m.y - py, m.z - pz
        a1 = cps * dx + sps * dy
        x_e = cth * a1 - sth * dz
        y_e = -sps * dx + cps * dy
        z_e = sth * a1 + cth * dz
        mu = m.u
        if g.sideslip_compensation and mu > 0.0:
            # course and flight-path angle instead of heading and pitch: the velocity direction of the
            # vehicle, psi + beta and theta - alpha, is what moves it across / below the path
            ueff = mu if mu > g.sideslip_u_min else g.sideslip_u_min
            theta_e = th - _atan(m.w / ueff) - theta_r
            psi_e = (ps + _atan(m.v / ueff) - psi_r + _PI) % _TWO_PI - _PI  # wrap_angle
        else:
            theta_e = th - theta_r
            psi_e = (ps - psi_r + _PI) % _TWO_PI - _PI  # wrap_angle
        cthr, sthr = cos(theta_r), sin(theta_r)
        cpe, spe = cos(psi_e), sin(psi_e)
        ste = sin(theta_e)
        o = g.o
        u_d = -g.k_x * x_e + vp * (cthr * cth * cpe + sthr * sth) - g.k_y * abs(y_e) * x_e / (o + abs(x_e))
        q_d = thetadot_r - g.k_theta * ste + vp * z_e * cpe - g.k_z * abs(z_e) * ste / (self.o_z + abs(ste))
        r_d = cth * (psidot_r - g.k_psi * spe - vp * y_e * cthr)
        # min(max(x, lo), hi) written out: builtin max(x, lo) is lo only if lo > x, min(x, hi) is hi
        # only if hi < x (the same comparisons, the same objects returned, NaN passes through)
        lo = g.u_d_min
        if lo > u_d:
            u_d = lo
        hi = g.u_d_max
        if hi < u_d:
            u_d = hi
        rm = g.rate_max
        lo = -rm
        if lo > q_d:
            q_d = lo
        if rm < q_d:
            q_d = rm
        if lo > r_d:
            r_d = lo
        if rm < r_d:
            r_d = rm
        tau_f = g.command_filter
        if self._first:
            self._first = False
            self.ud_dot = self.qd_dot = self.rd_dot = 0.0
        else:
            h = self.h
            ud0, qd0, rd0 = self.u_d, self.q_d, self.r_d
            if tau_f > 0.0:  # first-order command filter (backward Euler): U_d lags the law by tau_f
                a = h / (tau_f + h)
                u_d = ud0 + a * (u_d - ud0)
                q_d = qd0 + a * (q_d - qd0)
                r_d = rd0 + a * (r_d - rd0)
            inv_h = 1.0 / h
            self.ud_dot = (u_d - ud0) * inv_h
            self.qd_dot = (q_d - qd0) * inv_h
            self.rd_dot = (r_d - rd0) * inv_h
        self.u_d, self.q_d, self.r_d = u_d, q_d, r_d
        self.x_e, self.y_e, self.z_e = x_e, y_e, z_e
        self.theta_e, self.psi_e = theta_e, psi_e
        return u_d, q_d, r_d
