"""An independent Python statement of the reference 5-DOF AUV (docs/plants.md), kept in the tests.

Used to check the C FMU and the Modelica model against, and as the numpy plant of the control-stack
tests. Written from the equations, not from the C sources.
"""

from __future__ import annotations

from dataclasses import dataclass
from math import cos, sin

import numpy as np


@dataclass(frozen=True)
class AUVParams:
    """Appendix A of the paper (He et al. 2025), SI units."""

    M: float = 33.68  # mass [kg]
    I_yy: float = 3.54  # [kg m^2]
    I_zz: float = 3.54  # [kg m^2]
    X_udot: float = -0.93  # [kg]
    Y_vdot: float = -35.5  # [kg]
    Z_wdot: float = -35.5  # [kg]
    M_qdot: float = -4.88  # [kg m^2/rad]
    N_rdot: float = -4.88  # [kg m^2/rad]
    X_u: float = -8.105  # [kg/s]
    X_uu: float = -3.9  # [kg/m]
    Y_v: float = -62.025  # [kg/s]
    Y_vv: float = -131.0  # [kg/m]
    Z_w: float = -61.701  # [kg/s]
    Z_ww: float = -131.0  # [kg/m]
    M_q: float = -42.637  # [kg m^2/(rad s)]
    M_qq: float = -188.0  # [kg m^2/rad^2]
    N_r: float = -48.776  # [kg m^2/(rad s)]
    N_rr: float = -94.0  # [kg m^2/rad^2]
    g4: float = 0.0  # pitch restoring moment [N m] (zero when weight and buoyancy balance)

    @property
    def masses(self) -> tuple[float, float, float, float, float]:
        return (
            self.M - self.X_udot,
            self.M - self.Y_vdot,
            self.M - self.Z_wdot,
            self.I_yy - self.M_qdot,
            self.I_zz - self.N_rdot,
        )


def auv_rhs(state, tau, tau_d, p: AUVParams = AUVParams()) -> np.ndarray:
    """d/dt of (x, y, z, theta, psi, u, v, w, q, r) for tau = (tau_u, tau_q, tau_r), tau_d[5]."""
    _x, _y, _z, th, ps, u, v, w, q, r = state
    tau_u, tau_q, tau_r = tau
    m1, m2, m3, m4, m5 = p.masses
    d1 = -p.X_u - p.X_uu * abs(u)
    d2 = -p.Y_v - p.Y_vv * abs(v)
    d3 = -p.Z_w - p.Z_ww * abs(w)
    d4 = -p.M_q - p.M_qq * abs(q)
    d5 = -p.N_r - p.N_rr * abs(r)
    return np.array(
        [
            u * cos(ps) * cos(th) - v * sin(ps) + w * cos(ps) * sin(th),
            u * sin(ps) * cos(th) + v * cos(ps) + w * sin(ps) * sin(th),
            -u * sin(th) + w * cos(th),
            q,
            r / cos(th),
            (m2 * v * r - m3 * w * q - d1 * u + tau_u + tau_d[0]) / m1,
            (-m1 * u * r - d2 * v + tau_d[1]) / m2,
            (m1 * u * q - d3 * w + tau_d[2]) / m3,
            ((m3 - m1) * u * w - d4 * q - p.g4 + tau_q + tau_d[3]) / m4,
            ((m1 - m2) * u * v - d5 * r + tau_r + tau_d[4]) / m5,
        ]
    )


def rk4_step(state, tau, tau_d, h: float, p: AUVParams = AUVParams(), substeps: int = 1) -> np.ndarray:
    """Advance one step of length h with inputs held (zero-order hold), fixed-step RK4."""
    s = np.asarray(state, dtype=float)
    dt = h / substeps
    for _ in range(substeps):
        k1 = auv_rhs(s, tau, tau_d, p)
        k2 = auv_rhs(s + 0.5 * dt * k1, tau, tau_d, p)
        k3 = auv_rhs(s + 0.5 * dt * k2, tau, tau_d, p)
        k4 = auv_rhs(s + dt * k3, tau, tau_d, p)
        s = s + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return s
