"""The compiled tracker's state and parameters (agents/kernels.py ``_tracker_step``) in preallocated
arrays: ``TrackerKernel`` (agents/tracking.py builds one for every configuration ``supported`` says
the kernel covers) takes the reference parts' parameters once and makes one compiled call per step."""

from __future__ import annotations

import logging
import math
import struct

import numpy as np

from agents.kernels import (
    AW_CODES,
    C_AW,
    C_COMP,
    C_CTL,
    C_CTL_OP,
    C_FREEZE,
    C_LEN,
    C_NOPS,
    C_OBS,
    C_OBS_OP,
    C_ROWS,
    C_SIDESLIP,
    C_SIZE,
    C_WIDTH,
    CTL_FOTSMC,
    CTL_SMC,
    CTL_TSMC,
    N0,
    OBS_ESO,
    OBS_FOSMO,
    OBS_SMO,
    P_CTL,
    P_H,
    P_KIN,
    P_MODEL,
    P_OBS,
    P_SIZE,
    S_DIAG,
    S_KFIRST,
    S_OFIRST,
    T_I,
    T_S,
    T_Z,
    compiled,
)

log = logging.getLogger(__name__)
_pack_inputs = struct.Struct("19d").pack_into


def supported(observer, controller, fractional_method: str) -> bool:
    """Whether TrackerKernel covers these reference parts (agents.observers / agents.controllers)."""
    obs = type(observer).__name__
    ctl = type(controller).__name__
    if obs not in ("SlidingModeObserver", "ExtendedStateObserver") or ctl not in ("FOTSMC", "SMC", "TSMC"):
        return False
    if ctl == "FOTSMC" and controller.initial_value != "rl":
        return False
    fractional = ctl == "FOTSMC" or (obs == "SlidingModeObserver" and observer.fractional)
    return fractional_method == "soe" or not fractional


class TrackerKernel:
    """The state and parameters of one tracker in arrays, stepped by the compiled kernel.

    kinematics, observer, controller: the reference parts (agents.tracking builds them); bank: their
    agents.fractional.SoeBank (finalized) or None; compensation: Delta_hat enters the control law.
    """

    def __init__(self, kinematics, observer, controller, bank, compensation: bool) -> None:
        members = bank.members if bank is not None else ()
        if len(members) > 6:
            raise ValueError(f"agents.kernels: {len(members)} soe operators in one tracker; at most 6")
        C = np.zeros(C_SIZE, dtype=np.int64)
        P = np.zeros(P_SIZE)
        obs_name = type(observer).__name__
        C[C_OBS] = (
            OBS_ESO
            if obs_name == "ExtendedStateObserver"
            else (OBS_FOSMO if observer.fractional else OBS_SMO)
        )
        ctl_name = type(controller).__name__
        C[C_CTL] = {"FOTSMC": CTL_FOTSMC, "SMC": CTL_SMC, "TSMC": CTL_TSMC}[ctl_name]
        C[C_AW] = AW_CODES[controller.anti_windup]
        C[C_FREEZE] = int(getattr(controller, "freeze_memory", False))
        g = kinematics.g
        C[C_SIDESLIP] = int(bool(g.sideslip_compensation))
        C[C_COMP] = int(bool(compensation))
        C[C_NOPS] = len(members)
        C[C_OBS_OP : C_OBS_OP + 3] = -1
        C[C_CTL_OP : C_CTL_OP + 3] = -1
        index = {id(op): r for r, op in enumerate(members)}
        for base, part in ((C_OBS_OP, observer), (C_CTL_OP, controller)):
            for i, op in enumerate(getattr(part, "operators", ())):
                if id(op) not in index:
                    raise ValueError("agents.kernels: a fractional operator is not in the tracker's soe bank")
                C[base + i] = index[id(op)]
        P[P_H] = kinematics.h
        P[P_KIN : P_KIN + 12] = (
            g.k_x, g.k_y, g.k_z, g.k_theta, g.k_psi, g.o, kinematics.o_z,
            g.u_d_min, g.u_d_max, g.rate_max, g.command_filter, g.sideslip_u_min,
        )  # fmt: skip
        P[P_MODEL : P_MODEL + 11] = observer.model.H_constants
        P[P_OBS : P_OBS + 27] = _observer_parameters(observer)
        P[P_CTL : P_CTL + 27] = _controller_parameters(controller)
        width = max((N0 + op.soe_terms for op in members), default=N0)
        n_ops = max(len(members), 1)
        C[C_ROWS], C[C_WIDTH] = n_ops, width
        size = n_ops * width
        self._T = T = np.zeros(T_Z + (2 + N0) * size)  # every array below is a view of it
        T[:P_SIZE] = P
        P = T[:P_SIZE]
        self._Z = T[T_Z : T_Z + size].reshape(n_ops, width)
        self._X = T[T_Z + size : T_Z + 2 * size].reshape(n_ops, width)
        self._W = T[T_Z + 2 * size :].reshape(n_ops, N0, width)
        for r, op in enumerate(members):
            rows, x = op.soe_tables()
            if rows.shape[0] != N0:
                raise ValueError(f"agents.kernels: a soe operator with a ring of {rows.shape[0]}, not {N0}")
            m = rows.shape[1]
            C[C_LEN + r] = m
            self._W[r, :, :m] = rows
            self._X[r, N0:m] = x
        # the reference bank warns at the step n > J, its n + 1-th advance
        self._warn_after = min((op.horizon_steps + 1 for op in members), default=math.inf)
        self._P, self._C = P, C
        self._S = T[T_S:T_I]
        self._I = T[T_I:T_Z]
        self._inputs = memoryview(self._I).cast("B")
        self._warned = False
        self._step_t = compiled("_tracker_step_t")
        # compile (or load from the cache) here, in the thread that builds the tracker, not in the
        # Zenoh callback thread an agent process steps in (module docstring); on scratch copies, so
        # the state stays that of reset()
        self._step_t(T.copy(), C)
        self.reset()

    def reset(self) -> None:
        self._S[:] = 0.0
        self._S[S_KFIRST] = 1.0
        self._S[S_OFIRST] = 1.0
        self._Z[:] = 0.0
        self._n = 0
        self._warned = False

    def step(self, m, ref) -> tuple[float, float, float]:
        """(tau_u [N], tau_q, tau_r [N m]) for the Measurement m and the Reference ref."""
        _pack_inputs(self._inputs, 0, *m, *ref.position, *ref.velocity, *ref.acceleration)
        tau = self._step_t(self._T, self._C)
        self.count_step()
        return tau

    def arrays(self) -> tuple:
        """(T, C): every float array of the compiled step in one (agents.kernels ``T_*``: P, S,
        I, Z, X, W) and the int64 one, for a step fused with it (which writes the measurement
        into I[:10] and the reference into I[10:], then ``count_step``): fewer arguments, a
        cheaper call."""
        return self._T, self._C

    def count_step(self) -> None:
        """One step made: the horizon warning of the reference bank, at the same step."""
        self._n += 1
        if self._n > self._warn_after and not self._warned:
            self._warned = True
            log.warning(
                "fractional operators (soe, compiled tracker) ran past their horizon: far-history "
                "weights now lose accuracy; raise horizon"
            )

    def diagnostics(self) -> tuple[float, ...]:
        """u_d, q_d, r_d, Delta_hat (u, q, r), x_e, y_e, z_e, theta_e, psi_e (Tracker.diagnostic_names)."""
        return tuple(self._S[S_DIAG].tolist())


def _observer_parameters(observer) -> list[float]:
    out = []
    for i in range(3):
        if type(observer).__name__ == "ExtendedStateObserver":
            row = [observer.lambda1[i], observer.lambda2[i], observer.inv_m[i], 0, 0, 0, 0, 0, 0]
        else:
            o = observer
            row = [
                o.k_v[i],
                o.k1[i],
                o.k2[i],
                o.k3[i],
                o.h * o.k4[i],
                o.alpha1[i],
                o.alpha2[i],
                o.L_max[i],
                o.inv_m[i],
            ]
        out.extend(float(x) for x in row)
    return out


def _controller_parameters(controller) -> list[float]:
    c = controller
    out = []
    for i in range(3):
        if type(c).__name__ == "SMC":
            row = [c.k_U[i], c.K1[i], c.K2[i], c.mass[i], c.limits[i], 0, 0, 0, 0]
        else:
            row = [
                c.k_U[i],
                c.omega[i],
                c.beta[i],
                c.K1[i],
                c.K2[i],
                c.h * c.K3[i],
                c.L3_max[i],
                c.mass[i],
                c.limits[i],
            ]
        out.extend(float(x) for x in row)
    return out
