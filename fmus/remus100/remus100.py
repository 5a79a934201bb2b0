"""A REMUS-100-class AUV in the 5-DOF structure of the paper's Eq. 11, as a pythonfmu slave.

This is the second plant of auv-cosim, packaged by a different route from the C reference FMU:
pythonfmu wraps this Python class as an FMI 2.0 Co-Simulation FMU. The variable names are
Modelica-style hierarchical names and the angles are in DEGREES (like many tool-exported FMUs);
the interface map ``remus100.map.toml`` converts them to the canonical radians.

Coefficients: Prestero (2001) as tabulated in public REMUS models; every default and its source is
listed in ``README.md`` next to this file. Every coefficient is an FMU parameter.

Equations (state s = x, y, z [m], theta, psi [rad], u, v, w [m/s], q, r [rad/s]; internally SI and
radians, converted to degrees only at the FMU boundary):

    xdot     = u cos(psi) cos(theta) - v sin(psi) + w cos(psi) sin(theta)
    ydot     = u sin(psi) cos(theta) + v cos(psi) + w sin(psi) sin(theta)
    zdot     = -u sin(theta) + w cos(theta)
    thetadot = q
    psidot   = r / cos(theta)
    m1 udot  =  m2 v r - m3 w q - d1 u + tau_u + tau_d1
    m2 vdot  = -m1 u r - d2 v + tau_d2
    m3 wdot  =  m1 u q - d3 w + tau_d3
    m4 qdot  = (m3 - m1) u w - d4 q - g4 + tau_q + tau_d4
    m5 rdot  = (m1 - m2) u v - d5 r + tau_r + tau_d5

with m1 = M - X_udot, m2 = M - Y_vdot, m3 = M - Z_wdot, m4 = I_yy - M_qdot, m5 = I_zz - N_rdot,
d1 = -X_u - X_uu|u|, d2 = -Y_v - Y_vv|v|, d3 = -Z_w - Z_ww|w|, d4 = -M_q - M_qq|q|,
d5 = -N_r - N_rr|r|, and the pitch restoring moment g4 = M g z_G sin(theta) (centre of gravity
z_G below the centre of buoyancy, weight and buoyancy balanced: the paper's Assumption 1).

Integration: fixed-step classical RK4 inside every ``do_step``, with n = ceil(h / max_step)
equal substeps (parameter ``auv.solver.max_step``, default 0.002 s); inputs held over the step.

This file must stay importable without numpy: the FMU runs it in the importing interpreter.
"""

from __future__ import annotations

import math

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Status

DEG = 180.0 / math.pi  # degrees per radian

# --- Coefficient defaults (sources in README.md) -------------------------------------------------
RHO = 1030.0  # sea water density [kg/m^3]
G = 9.81  # gravity [m/s^2]
U0 = 1.5  # nominal surge speed at which the lift-based linear terms are evaluated [m/s]
_CD_U, _A_F = 0.2, 0.0285  # axial drag coefficient [-], frontal area [m^2]
_D, _CYDB = 0.191, 1.2  # hull diameter [m], body-lift coefficient [-]
_CL_ALPHA, _S_FIN, _X_FIN = 3.12, 0.00665, -0.6827  # fin lift slope [1/rad], fin area [m^2], fin x [m]
_T_SURGE = 20.0  # low-speed surge time constant [s] (Fossen's REMUS 100 model)

DEFAULTS: dict[str, float] = {
    "M": 30.48,  # mass [kg]
    "I_yy": 3.45,  # [kg m^2]
    "I_zz": 3.45,  # [kg m^2]
    "X_udot": -0.93,  # [kg]
    "Y_vdot": -35.5,  # [kg]
    "Z_wdot": -35.5,  # [kg]
    "M_qdot": -4.88,  # [kg m^2/rad]
    "N_rdot": -4.88,  # [kg m^2/rad]
    "X_u": -(30.48 + 0.93) / _T_SURGE,  # -m1 / T_surge [kg/s]
    "X_uu": -0.5 * RHO * _CD_U * _A_F,  # axial drag [kg/m]
    # cross-flow linear damping: added-mass + body-lift + fin-lift terms evaluated at U0 [kg/s]
    "Y_v": -15.7 - 0.5 * RHO * _D**2 * _CYDB * U0 - 0.5 * RHO * _CL_ALPHA * _S_FIN * U0,
    "Y_vv": -1310.0,  # [kg/m]
    "Z_w": -15.7 - 0.5 * RHO * _D**2 * _CYDB * U0 - 0.5 * RHO * _CL_ALPHA * _S_FIN * U0,
    "Z_ww": -1310.0,  # [kg/m]
    # rotational linear damping: added-mass + coupling + fin terms evaluated at U0 [kg m^2/(rad s)]
    "M_q": -2.16 + 1.93 * U0 - 0.5 * RHO * _CL_ALPHA * _S_FIN * _X_FIN**2 * U0,
    "M_qq": -188.0,  # [kg m^2/rad^2]
    "N_r": -2.16 + 1.93 * U0 - 0.5 * RHO * _CL_ALPHA * _S_FIN * _X_FIN**2 * U0,
    "N_rr": -94.0,  # [kg m^2/rad^2]
    "z_G": 0.0196,  # centre of gravity below centre of buoyancy [m]
    "g": G,  # [m/s^2]
}

# FMU variable name of each coefficient (Modelica-style hierarchy)
PARAMETER_VARIABLES: dict[str, str] = {
    "M": "auv.body.m",
    "I_yy": "auv.body.I_yy",
    "I_zz": "auv.body.I_zz",
    "z_G": "auv.body.z_G",
    "g": "auv.environment.g",
    **{k: f"auv.hydro.{k}" for k in DEFAULTS if k[0] in "XYZMN" and k != "M"},
}

# unit of each coefficient (FMI unit names; written into the modelDescription by build.py)
PARAMETER_UNITS: dict[str, str] = {
    "M": "kg",
    "I_yy": "kg.m2",
    "I_zz": "kg.m2",
    "z_G": "m",
    "g": "m/s2",
    "X_udot": "kg",
    "Y_vdot": "kg",
    "Z_wdot": "kg",
    "M_qdot": "kg.m2",
    "N_rdot": "kg.m2",
    "X_u": "kg/s",
    "Y_v": "kg/s",
    "Z_w": "kg/s",
    "M_q": "kg.m2/s",
    "N_r": "kg.m2/s",
    "X_uu": "kg/m",
    "Y_vv": "kg/m",
    "Z_ww": "kg/m",
    "M_qq": "kg.m2",
    "N_rr": "kg.m2",
}

STATE_NAMES = ("x", "y", "z", "theta", "psi", "u", "v", "w", "q", "r")
ANGULAR = frozenset({"theta", "psi", "q", "r"})  # exposed in deg and deg/s


def remus_rhs(
    s: list[float], tau: tuple[float, float, float], tau_d: tuple[float, ...], p: dict[str, float]
) -> list[float]:
    """d/dt of s = (x, y, z, theta, psi, u, v, w, q, r) (SI, radians); tau = (tau_u, tau_q, tau_r)."""
    _x, _y, _z, th, ps, u, v, w, q, r = s
    m1 = p["M"] - p["X_udot"]
    m2 = p["M"] - p["Y_vdot"]
    m3 = p["M"] - p["Z_wdot"]
    m4 = p["I_yy"] - p["M_qdot"]
    m5 = p["I_zz"] - p["N_rdot"]
    d1 = -p["X_u"] - p["X_uu"] * abs(u)
    d2 = -p["Y_v"] - p["Y_vv"] * abs(v)
    d3 = -p["Z_w"] - p["Z_ww"] * abs(w)
    d4 = -p["M_q"] - p["M_qq"] * abs(q)
    d5 = -p["N_r"] - p["N_rr"] * abs(r)
    sth, cth, sps, cps = math.sin(th), math.cos(th), math.sin(ps), math.cos(ps)
    g4 = p["M"] * p["g"] * p["z_G"] * sth
    return [
        u * cps * cth - v * sps + w * cps * sth,
        u * sps * cth + v * cps + w * sps * sth,
        -u * sth + w * cth,
        q,
        r / cth,
        (m2 * v * r - m3 * w * q - d1 * u + tau[0] + tau_d[0]) / m1,
        (-m1 * u * r - d2 * v + tau_d[1]) / m2,
        (m1 * u * q - d3 * w + tau_d[2]) / m3,
        ((m3 - m1) * u * w - d4 * q - g4 + tau[1] + tau_d[3]) / m4,
        ((m1 - m2) * u * v - d5 * r + tau[2] + tau_d[4]) / m5,
    ]


def rk4(
    s: list[float],
    tau: tuple[float, float, float],
    tau_d: tuple[float, ...],
    p: dict[str, float],
    h: float,
    n: int,
) -> list[float]:
    """n classical RK4 substeps of length h/n with the inputs held (zero-order hold)."""
    dt = h / n
    for _ in range(n):
        k1 = remus_rhs(s, tau, tau_d, p)
        k2 = remus_rhs([a + 0.5 * dt * b for a, b in zip(s, k1, strict=True)], tau, tau_d, p)
        k3 = remus_rhs([a + 0.5 * dt * b for a, b in zip(s, k2, strict=True)], tau, tau_d, p)
        k4 = remus_rhs([a + dt * b for a, b in zip(s, k3, strict=True)], tau, tau_d, p)
        s = [
            a + dt / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
            for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4, strict=True)
        ]
    return s


class Remus100(Fmi2Slave):
    """REMUS-100-class AUV, 5-DOF (roll neglected, sway unactuated), FMI 2.0 Co-Simulation."""

    author = "auv-cosim"
    description = (
        "REMUS-100-class AUV, 5-DOF (He et al. 2025 Eq. 11 structure, Prestero 2001 "
        "coefficients); angles in degrees; pythonfmu, RK4 inside"
    )

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.default_experiment = DefaultExperiment(start_time=0.0, stop_time=10.0, step_size=0.01)
        self._p: dict[str, float] = dict(DEFAULTS)
        self._init = dict.fromkeys(STATE_NAMES, 0.0)  # exposed units (deg, deg/s for angular)
        self._s = [0.0] * 10  # SI, radians
        self._tau = [0.0, 0.0, 0.0]
        self._tau_d = [0.0] * 5
        self._max_step = 0.002

        def reg(name: str, causality, getter, setter=None, variability=None, description=None):
            self.register_variable(
                Real(
                    name,
                    causality=causality,
                    variability=variability,
                    description=description,
                    getter=getter,
                    setter=setter,
                )
            )

        par, fixed = Fmi2Causality.parameter, Fmi2Variability.fixed
        for key, var in PARAMETER_VARIABLES.items():
            reg(
                var,
                par,
                (lambda k=key: self._p[k]),
                (lambda v, k=key: self._p.__setitem__(k, float(v))),
                fixed,
                f"{key} [{PARAMETER_UNITS[key]}]",
            )
        reg(
            "auv.solver.max_step",
            par,
            lambda: self._max_step,
            lambda v: setattr(self, "_max_step", float(v)),
            fixed,
            "largest RK4 substep [s]",
        )
        for i, key in enumerate(STATE_NAMES):
            unit = (
                ("deg/s" if key in ("q", "r") else "deg")
                if key in ANGULAR
                else ("m/s" if key in ("u", "v", "w") else "m")
            )
            reg(
                f"auv.initial.{key}0",
                par,
                (lambda k=key: self._init[k]),
                (lambda v, k=key: self._init.__setitem__(k, float(v))),
                fixed,
                f"initial {key} [{unit}]",
            )
            scale = DEG if key in ANGULAR else 1.0
            reg(
                f"auv.body.{key}",
                Fmi2Causality.output,
                (lambda j=i, c=scale: self._s[j] * c),
                description=f"{key} [{unit}]",
            )
        names = (
            ("auv.thruster.tau_u", "surge thrust [N]"),
            ("auv.sternplanes.tau_q", "pitch moment [N.m]"),
            ("auv.rudder.tau_r", "yaw moment [N.m]"),
        )
        for i, (name, desc) in enumerate(names):
            reg(
                name,
                Fmi2Causality.input,
                (lambda j=i: self._tau[j]),
                (lambda v, j=i: self._tau.__setitem__(j, float(v))),
                description=desc,
            )
        for i in range(5):
            unit = "N" if i < 3 else "N.m"
            reg(
                f"auv.disturbance.tau_d{i + 1}",
                Fmi2Causality.input,
                (lambda j=i: self._tau_d[j]),
                (lambda v, j=i: self._tau_d.__setitem__(j, float(v))),
                description=f"disturbance tau_d{i + 1} [{unit}]",
            )

    def exit_initialization_mode(self):
        self._s = [self._init[k] / DEG if k in ANGULAR else self._init[k] for k in STATE_NAMES]

    def do_step(self, current_time: float, step_size: float) -> bool:
        if not self._max_step > 0.0:
            self.log(f"auv.solver.max_step = {self._max_step} must be > 0", status=Fmi2Status.error)
            return False
        n = max(1, math.ceil(step_size / self._max_step - 1e-9))
        s = rk4(self._s, tuple(self._tau), tuple(self._tau_d), self._p, step_size, n)
        if not all(math.isfinite(a) for a in s) or abs(math.cos(s[3])) < 1e-6:
            self.log(
                f"state not finite or pitch at +-90 deg at t = {current_time + step_size}: "
                f"{dict(zip(STATE_NAMES, s, strict=True))}",
                status=Fmi2Status.error,
            )
            return False
        self._s = s
        return True
