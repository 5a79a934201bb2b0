"""The tracker step compiled as one kernel (numba): kinematics (Eq. 18) + observer (FOSMO / SMO / ESO)
+ velocity controller (FOTSMC / SMC / TSMC) + the far-history states of the "soe" fractional operators,
on plain float arrays.

The numpy / plain-float implementation (agents/kinematics.py, observers.py, controllers.py,
fractional.py) is the reference; this module is the same arithmetic, operation by operation and in
the same order (no fast-math, so no fused multiply-add and no reassociation; the same libm calls for
pow, sin, cos, atan, atan2; the fractional operators' dot products through the same BLAS ddot over
the same contiguous rows), so its commands and states are bit-identical to the reference's
(tests/test_kernels.py compares every command and diagnostic over closed-loop runs of the four
shipped methods). One difference on diverging runs only: where Python raises OverflowError (a float
power out of range) or ValueError (cos of an infinity), the kernel gives inf / nan, which the
runtime's divergence guard then stops.

``agents.tracker_kernel.TrackerKernel(kinematics, observer, controller, bank, compensation)`` takes
the parameters of the reference parts once (their gains, the operators' weight rows and nodes) and
holds the whole state in preallocated arrays; ``step`` writes the inputs into one array and makes one
compiled call. ``_follower_step`` is a follower's whole step (agents/consensus.py ``FusedFollower``:
the leader's messages, leader estimate, trigger, the consensus Heun step, the tracker, diagnostics)
over four arrays (the fewer, the cheaper numba's call); ``_leader_step`` the leader's
(agents/agent.py ``FusedLeader``: its path, trigger, broadcast values, tracker, diagnostics).
``agents.tracker_kernel.supported(observer, controller, fractional_method)`` says which
configurations the tracker kernel covers (every shipped method with the "soe" operators; the Caputo
``initial_value`` readings and the full-memory
"gl" / "l1" operators stay on the reference).

Compilation: the entry points called from Python (``AOT_EXPORTS``) come ahead of time from a plain
extension module that loads without numba (agents/aot.py: built once by ``numba.pycc`` into the
cache below, on first use; ``compiled(name)`` returns its functions), the same bits as the JIT
kernels. Where that module cannot be built (no C compiler: a warning says so) or loaded, or with
``AUV_COSIM_COMPILED=jit``, they are numba's JIT dispatchers: ``@njit(cache=True)``, compiled once
per machine and Python / numba version into an on-disk cache (the package's ``__pycache__``, or
numba's user-wide cache directory when the package directory is read-only, or
``NUMBA_CACHE_DIR``); concurrent processes share it. Where no cache
location is writable at all the kernel is compiled in memory in every process (a slower start).
numba keys the cache on this file only: a change to the functions compiled from agents.controllers,
.kinematics, .observers or .trajectory alone is not seen by it, so ``DEPENDENCY_DIGEST`` here holds
their sources' digest (tests/test_kernels.py checks it): a change there comes with a change here.
The first call (compilation or the cache load) is made when a TrackerKernel is built, in the thread
that builds it: an agent process serves its steps in a Zenoh callback thread, and with that first
call made there every agent process died at step 0 without a traceback (the same compilation in a
Python thread with a 2 MiB stack works; the cause inside Zenoh's thread was not isolated).
"""

from __future__ import annotations

import functools
import hashlib
import logging
import math
import os
import sys
from pathlib import Path

import numpy as np

from agents import aot
from agents.controllers import limit_side, may_integrate
from agents.jit import load_numba
from agents.kinematics import reference_attitude
from agents.observers import sgn, spow
from agents.trajectory import figure8_derivatives, helix_derivatives, line_derivatives

# ---------------------------------------------------------------------------------------- layout
# C (int64): configuration and the bank's row lengths
C_OBS, C_CTL, C_AW, C_FREEZE, C_SIDESLIP, C_COMP, C_NOPS = 0, 1, 2, 3, 4, 5, 6
C_OBS_OP, C_CTL_OP, C_LEN = 7, 10, 13  # member index per channel (-1: none); row lengths
C_ROWS, C_WIDTH = 19, 20  # the shape of Z and X (W: rows, N0, width)
C_SIZE = 13 + 6 + 2
OBS_FOSMO, OBS_SMO, OBS_ESO = 0, 1, 2
CTL_FOTSMC, CTL_SMC, CTL_TSMC = 0, 1, 2
AW_CODES = {"continuous": 0, "saturated": 1, "none": 2}
# P (float64): parameters
P_H, P_KIN, P_MODEL, P_OBS, P_CTL = 0, 1, 13, 24, 51
P_SIZE = 51 + 27
# S (float64): state
# S[1:12] are the diagnostics in Tracker.diagnostic_names order: u_d q_d r_d, Delta_hat, x_e..psi_e
S_KFIRST, S_UD, S_DHAT, S_ERR = 0, 1, 4, 7
S_OFIRST, S_VHAT, S_E, S_W, S_LH, S_DH, S_HPREV = 12, 13, 16, 19, 22, 25, 28
S_L3, S_SIDE, S_CSIDE, S_DNPREV, S_TAU, S_UDDOT, S_BANKN = 31, 34, 37, 40, 43, 46, 49
S_DIAG = slice(1, 12)
S_SIZE = 50
N0 = 8  # agents.fractional: the ring of exact Grunwald-Letnikov weights
# T (float64): one tracker's P, S, I, Z, X, W in one array (each a view of it), for a fused step
T_S, T_I = P_SIZE, P_SIZE + S_SIZE
T_Z = T_I + 19

log = logging.getLogger(__name__)


KERNELS: tuple[str, ...] = ("compiled", "reference")
"""How a tracker (agents/tracking.py) or a consensus generator (agents/consensus.py) steps:
"compiled" (this module: numba kernels, bit-identical, for every configuration they cover; the others
run on the reference) or "reference" (the plain-float / numpy code). The default is "compiled", or
the environment variable AUV_COSIM_AGENT_KERNEL. Where the compiled code comes from (the
ahead-of-time module or numba's JIT) is $AUV_COSIM_COMPILED ("aot", the default, or "jit":
agents/aot.py)."""
KERNEL_ENV = "AUV_COSIM_AGENT_KERNEL"


def resolve_kernel(kernel: str | None, where: str) -> str:
    """The kernel asked for (None: $AUV_COSIM_AGENT_KERNEL, else "compiled"), checked against KERNELS."""
    if kernel is None:
        kernel = os.environ.get(KERNEL_ENV, "compiled")
    if kernel not in KERNELS:
        valid = ", ".join(KERNELS)
        raise ValueError(f"{where}: kernel = {kernel!r} is not valid (${KERNEL_ENV}); valid: {valid}")
    return kernel


@functools.cache
def _compiled() -> dict:
    """numba imported and every kernel decorated on the first call (with the on-disk cache, or in
    memory where numba finds no writable cache location): the module's globals, dispatchers in."""
    load_numba()
    from numba import njit  # heavy (0.3 s of import): only once a compiled kernel is built

    g = globals()
    try:
        jitted = {name: njit(cache=True)(g[name]) for name in KERNEL_FUNCTIONS}
    except RuntimeError as exc:  # numba: "cannot cache function ...: no locator available"
        log.warning("agents.kernels: no writable numba cache (%s); compiling in memory", exc)
        jitted = {name: njit(g[name]) for name in KERNEL_FUNCTIONS}
    g.update(jitted)  # each kernel finds the dispatchers of the ones it calls when it compiles
    return g


def compiled(name: str):
    """The compiled kernel ``name`` (one of KERNEL_FUNCTIONS), e.g. "_consensus_step" for
    agents.consensus.ConsensusKernel, "_follower_step" for agents.consensus.FusedFollower: the
    ahead-of-time function for the AOT_EXPORTS where $AUV_COSIM_COMPILED allows it and the module
    builds and loads (agents/aot.py), else numba's JIT dispatcher."""
    module = aot.ahead_of_time(AOT_MODULE) if name in AOT_EXPORTS else None
    return getattr(module, name) if module is not None else _compiled()[name]


def prepare() -> None:
    """The compiled kernels' code ready: the ahead-of-time module loaded (built on first use), or
    numba started for the JIT kernels (agents/jit.py); for a process that builds its agents later."""
    if aot.ahead_of_time(AOT_MODULE) is None:
        load_numba()


# ---------------------------------------------------------------------------------------- kernels
def _nine(P, b):
    """The 9 per-channel parameters of an observer or controller channel starting at P[b]."""
    return P[b], P[b + 1], P[b + 2], P[b + 3], P[b + 4], P[b + 5], P[b + 6], P[b + 7], P[b + 8]


def _bank_update(Z, W, C, r, i, value):
    """Banked "soe" operator r at ring phase i: push the sample, return h^-a (w . history)."""
    m = C[C_LEN + r]
    Z[r, i] = value
    return np.dot(W[r, i, :m], Z[r, :m])


def _bank_advance(Z, X, C, n):
    """SoeBank.advance at step n: V <- x V + f_{n-n0} for every member (the ring untouched)."""
    i = n % N0
    for r in range(C[C_NOPS]):
        f = Z[r, i]
        for j in range(N0, C[C_LEN + r]):
            Z[r, j] = Z[r, j] * X[r, j] + f


def _kinematics(P, S, C, I):
    """KinematicController.update: U_d, its rates and the errors into S."""
    theta_r, psi_r, thetadot_r, psidot_r, vp = reference_attitude(
        (I[13], I[14], I[15]), (I[16], I[17], I[18])
    )
    k = P_KIN
    th, ps = I[3], I[4]
    cth, sth = math.cos(th), math.sin(th)
    cps, sps = math.cos(ps), math.sin(ps)
    dx, dy, dz = I[0] - I[10], I[1] - I[11], I[2] - I[12]
    a1 = cps * dx + sps * dy
    x_e = cth * a1 - sth * dz
    y_e = -sps * dx + cps * dy
    z_e = sth * a1 + cth * dz
    mu = I[5]
    two_pi = 2.0 * math.pi
    if C[C_SIDESLIP] != 0 and mu > 0.0:
        ueff = mu if mu > P[k + 11] else P[k + 11]
        theta_e = th - math.atan(I[7] / ueff) - theta_r
        psi_e = (ps + math.atan(I[6] / ueff) - psi_r + math.pi) % two_pi - math.pi
    else:
        theta_e = th - theta_r
        psi_e = (ps - psi_r + math.pi) % two_pi - math.pi
    cthr, sthr = math.cos(theta_r), math.sin(theta_r)
    cpe, spe = math.cos(psi_e), math.sin(psi_e)
    ste = math.sin(theta_e)
    o = P[k + 5]
    u_d = -P[k] * x_e + vp * (cthr * cth * cpe + sthr * sth) - P[k + 1] * abs(y_e) * x_e / (o + abs(x_e))
    q_d = thetadot_r - P[k + 3] * ste + vp * z_e * cpe - P[k + 2] * abs(z_e) * ste / (P[k + 6] + abs(ste))
    r_d = cth * (psidot_r - P[k + 4] * spe - vp * y_e * cthr)
    lo = P[k + 7]
    if lo > u_d:
        u_d = lo
    hi = P[k + 8]
    if hi < u_d:
        u_d = hi
    rm = P[k + 9]
    lo = -rm
    if lo > q_d:
        q_d = lo
    if rm < q_d:
        q_d = rm
    if lo > r_d:
        r_d = lo
    if rm < r_d:
        r_d = rm
    tau_f = P[k + 10]
    if S[S_KFIRST] != 0.0:
        S[S_KFIRST] = 0.0
        S[S_UDDOT] = S[S_UDDOT + 1] = S[S_UDDOT + 2] = 0.0
    else:
        h = P[P_H]
        ud0, qd0, rd0 = S[S_UD], S[S_UD + 1], S[S_UD + 2]
        if tau_f > 0.0:
            a = h / (tau_f + h)
            u_d = ud0 + a * (u_d - ud0)
            q_d = qd0 + a * (q_d - qd0)
            r_d = rd0 + a * (r_d - rd0)
        inv_h = 1.0 / h
        S[S_UDDOT] = (u_d - ud0) * inv_h
        S[S_UDDOT + 1] = (q_d - qd0) * inv_h
        S[S_UDDOT + 2] = (r_d - rd0) * inv_h
    S[S_UD], S[S_UD + 1], S[S_UD + 2] = u_d, q_d, r_d
    S[S_ERR], S[S_ERR + 1], S[S_ERR + 2], S[S_ERR + 3], S[S_ERR + 4] = x_e, y_e, z_e, theta_e, psi_e


def _sliding_observer(P, S, C, Z, W, meas, H, phase):
    """SlidingModeObserver.update after its first call (FOSMO with its banked operators, or SMO)."""
    h = P[P_H]
    inv_h = 1.0 / h
    for i in range(3):
        b = P_OBS + 9 * i
        kv, k1, k2, k3, hk4, a1, a2, Lmax, inv_m = _nine(P, b)
        vh = S[S_VHAT + i] + h * (S[S_TAU + i] * inv_m + 0.5 * (S[S_HPREV + i] + H[i]) + S[S_DH + i])
        e = meas[i] - vh
        edot = (e - S[S_E + i]) * inv_h
        r = C[C_OBS_OP + i]
        frac = _bank_update(Z, W, C, r, phase, edot) if r >= 0 else 0.0
        s = kv * e + frac + edot
        Lh = S[S_LH + i]
        if s > 0.0:
            sw = Lh + k1 * s**a1 + k2 * s**a2 + k3 * s
            L = Lh + hk4 * s
        elif s < 0.0:
            aS = -s
            sw = -(Lh + k1 * aS**a1 + k2 * aS**a2) + k3 * s
            L = Lh + hk4 * aS
        else:
            sw = 0.0
            L = Lh
        Wi = S[S_W + i] + h * sw
        S[S_W + i] = Wi
        S[S_LH + i] = L if L < Lmax else Lmax
        S[S_VHAT + i] = vh
        S[S_E + i] = e
        S[S_DH + i] = kv * e + frac + Wi


def _eso(P, S, meas, H):
    """ExtendedStateObserver.update after its first call: z1 in S_VHAT, z2 in S_W, e in S_E."""
    h = P[P_H]
    for i in range(3):
        b = P_OBS + 9 * i
        e = S[S_E + i]
        z2 = S[S_W + i]
        z1 = S[S_VHAT + i] + h * (0.5 * (S[S_HPREV + i] + H[i]) + z2 + S[S_TAU + i] * P[b + 2] - P[b] * e)
        z2n = z2 - h * P[b + 1] * e
        S[S_W + i] = z2n
        S[S_DH + i] = z2n
        S[S_VHAT + i] = z1
        S[S_E + i] = z1 - meas[i]


def _observer(P, S, C, Z, W, meas, H, phase):
    """Observer.update: Delta_hat into S_DH (zeros at the first call)."""
    kind = C[C_OBS]
    if S[S_OFIRST] != 0.0:
        S[S_OFIRST] = 0.0
        for i in range(3):
            S[S_VHAT + i] = meas[i]
            S[S_HPREV + i] = H[i]
            r = C[C_OBS_OP + i]
            if kind == OBS_FOSMO and r >= 0:
                Z[r, phase] = 0.0  # vtilde_dot(0) = 0 enters the operators' history
            S[S_DH + i] = 0.0  # what the reference's first call returns (its W, L_hat stay 0)
        return
    if kind == OBS_ESO:
        _eso(P, S, meas, H)
    else:
        _sliding_observer(P, S, C, Z, W, meas, H, phase)
    for i in range(3):
        S[S_HPREV + i] = H[i]


def _may_step(C, S, i, effect):
    """VelocityController.may_step: channel i's integral may take its step."""
    aw = C[C_AW]
    if aw == 0:
        return may_integrate(S[S_CSIDE + i], effect)
    return aw == 2 or S[S_SIDE + i] == 0.0


def _saturate(S, i, tau, lim):
    if tau > lim:
        S[S_SIDE + i] = 1.0
        return lim
    if tau < -lim:
        S[S_SIDE + i] = -1.0
        return -lim
    S[S_SIDE + i] = 0.0
    return tau


def _fotsmc(P, S, C, Z, W, Ue, H, dh, Uddot, phase, i):
    """FOTSMC.update on channel i ("rl" initial value): the saturated command."""
    b = P_CTL + 9 * i
    kU, om, be, K1, K2, hK3, L3max, mass, lim = _nine(P, b)
    if Ue > 0.0:
        g = Ue**om
    elif Ue < 0.0:
        g = -((-Ue) ** om)
    else:
        g = -0.0  # the reference's -shift with shift = 0.0
    if C[C_FREEZE] != 0 and not _may_step(C, S, i, -g):
        g = 0.0
    Dn = _bank_update(Z, W, C, C[C_CTL_OP + i], phase, g)
    Dn1 = (Dn - S[S_DNPREV + i]) * (1.0 / P[P_H])
    S[S_DNPREV + i] = Dn
    s = Ue + kU * Dn
    L = S[S_L3 + i]
    if s > 0.0:
        reach = L + K1 * s**be + K2 * s
        switch = L
    elif s < 0.0:
        reach = -(L + K1 * (-s) ** be) + K2 * s
        switch = -L
    else:
        reach = switch = 0.0
    tau = mass * (-kU * Dn1 - reach - H - dh + Uddot)
    S[S_CSIDE + i] = limit_side(tau + mass * switch, lim)
    out = _saturate(S, i, tau, lim)
    if _may_step(C, S, i, -s):
        L += hK3 * (s if s > 0.0 else -s)
        S[S_L3 + i] = L if L < L3max else L3max
    return out


def _smc(P, S, C, Ue, H, dh, Uddot, i):
    """SMC.update on channel i: the saturated command (its integral in S_L3)."""
    b = P_CTL + 9 * i
    kU, K1, K2, mass, lim = P[b], P[b + 1], P[b + 2], P[b + 3], P[b + 4]
    s = Ue + kU * S[S_L3 + i]
    switch = mass * K1 * sgn(s)
    tau = mass * (-kU * Ue - K1 * sgn(s) - K2 * s - H - dh + Uddot)
    out = _saturate(S, i, tau, lim)
    S[S_CSIDE + i] = limit_side(tau + switch, lim)
    if _may_step(C, S, i, -Ue):
        S[S_L3 + i] += P[P_H] * Ue
    return out


def _tsmc(P, S, C, Ue, H, dh, Uddot, i):
    """TSMC.update on channel i: the saturated command."""
    b = P_CTL + 9 * i
    kU, om, be, K1, K2, hK3, L3max, mass, lim = _nine(P, b)
    aUe = abs(Ue)
    s = Ue + kU * spow(Ue, om)
    sg = sgn(s)
    L = S[S_L3 + i]
    reach = (L + K1 * abs(s) ** be) * sg + K2 * s
    a = aUe ** (1.0 - om)
    factor = a / (a + kU * om)
    tau = mass * (-reach * factor - H - dh + Uddot)
    out = _saturate(S, i, tau, lim)
    S[S_CSIDE + i] = limit_side(tau + mass * L * sg * factor, lim)
    if _may_step(C, S, i, -sg):
        L += hK3 * abs(s)
        S[S_L3 + i] = L if L < L3max else L3max
    return out


def _tracker_step(P, S, C, Z, X, W, I):
    """Tracker.step: the command (tau_u, tau_q, tau_r) for the inputs I (measurement x..r, reference
    position, velocity, acceleration); every state in S and Z."""
    u, v, w, q, r = I[5], I[6], I[7], I[8], I[9]
    m = P_MODEL
    H = (
        P[m] * v * r - P[m + 1] * w * q - (P[m + 2] + P[m + 3] * abs(u)) * u,
        P[m + 4] * u * w - (P[m + 5] + P[m + 6] * abs(q)) * q - P[m + 7],
        P[m + 8] * u * v - (P[m + 9] + P[m + 10] * abs(r)) * r,
    )
    n = int(S[S_BANKN])
    if C[C_NOPS] > 0:
        _bank_advance(Z, X, C, n)
        S[S_BANKN] = n + 1
    phase = n % N0
    meas = (u, q, r)
    _observer(P, S, C, Z, W, meas, H, phase)
    _kinematics(P, S, C, I)
    comp = C[C_COMP] != 0
    kind = C[C_CTL]
    for i in range(3):
        dh = S[S_DH + i] if comp else 0.0
        Ue = meas[i] - S[S_UD + i]
        Uddot = S[S_UDDOT + i]
        if kind == CTL_FOTSMC:
            tau = _fotsmc(P, S, C, Z, W, Ue, H[i], dh, Uddot, phase, i)
        elif kind == CTL_SMC:
            tau = _smc(P, S, C, Ue, H[i], dh, Uddot, i)
        else:
            tau = _tsmc(P, S, C, Ue, H[i], dh, Uddot, i)
        S[S_TAU + i] = tau
        S[S_DHAT + i] = S[S_DH + i]
    return (S[S_TAU], S[S_TAU + 1], S[S_TAU + 2])


# ---------------------------------------------------------------------------------------- consensus
# the consensus step's inputs (float64, one array): agents.consensus.ConsensusGenerator.step
Q_ETA, Q_OWN_P, Q_OWN_V, Q_OWN_T, Q_T = 0, 3, 6, 9, 10
Q_P0, Q_V0, Q_A0, Q_PSI0, Q_OMEGA, Q_W0, Q_D = 11, 14, 17, 20, 21, 22, 23
Q_H, Q_KIJ, Q_FIRST, Q_CURRENT, Q_VMAX, Q_FF, Q_N = 26, 27, 28, 29, 30, 31, 32  # Q_N: rows
Q_NBR, Q_ROW = 33, 13  # per neighbour: a_ij, position, velocity, t, d_j0, heading, heading rate
O_SIZE = 12  # f0, f1, acceleration, eta(t_k + h)


def _consensus_rhs(Q, e0, e1, e2, tau):
    """ConsensusGenerator._rhs without a predictor: f(eta, t + tau), eta = (e0, e1, e2)."""
    psi = Q[Q_PSI0] + Q[Q_OMEGA] * tau
    c, s = math.cos(psi), math.sin(psi)
    dx, dy, dz = Q[Q_D], Q[Q_D + 1], Q[Q_D + 2]
    Dx, Dy, Dz = c * dx - s * dy, s * dx + c * dy, dz
    tt = Q[Q_T] + tau
    first_order = Q[Q_FIRST] != 0.0
    if Q[Q_CURRENT] != 0.0:
        Hx, Hy, Hz = e0, e1, e2
    else:
        dt = tt - Q[Q_OWN_T] if first_order else 0.0
        Hx = Q[Q_OWN_P] + Q[Q_OWN_V] * dt
        Hy = Q[Q_OWN_P + 1] + Q[Q_OWN_V + 1] * dt
        Hz = Q[Q_OWN_P + 2] + Q[Q_OWN_V + 2] * dt
    fx = fy = fz = 0.0
    w0 = Q[Q_W0]
    p, v, a = Q_P0, Q_V0, Q_A0
    if w0 > 0.0:
        hh = 0.5 * tau * tau
        fx -= w0 * (Hx - (Q[p] + Q[v] * tau + Q[a] * hh) - Dx)
        fy -= w0 * (Hy - (Q[p + 1] + Q[v + 1] * tau + Q[a + 1] * hh) - Dy)
        fz -= w0 * (Hz - (Q[p + 2] + Q[v + 2] * tau + Q[a + 2] * hh) - Dz)
    kij = Q[Q_KIJ]
    for j in range(int(Q[Q_N])):
        b = Q_NBR + Q_ROW * j
        ex, ey, ez = Q[b + 8], Q[b + 9], Q[b + 10]
        Ejx, Ejy = c * ex - s * ey, s * ex + c * ey
        w = kij * Q[b]
        px, py, pz = Q[b + 1], Q[b + 2], Q[b + 3]
        vx, vy, vz = Q[b + 4], Q[b + 5], Q[b + 6]
        if first_order:
            dt = tt - Q[b + 7]
            fx -= w * (Hx - px - vx * dt - (Dx - Ejx))
            fy -= w * (Hy - py - vy * dt - (Dy - Ejy))
            fz -= w * (Hz - pz - vz * dt - (Dz - ez))
        else:
            fx -= w * (Hx - px - vx * 0.0 - (Dx - Ejx))
            fy -= w * (Hy - py - vy * 0.0 - (Dy - Ejy))
            fz -= w * (Hz - pz - vz * 0.0 - (Dz - ez))
    vmax = Q[Q_VMAX]  # nan: no saturation (norm > nan is false)
    norm = math.sqrt(fx * fx + fy * fy + fz * fz)
    if norm > vmax:
        scale = vmax / norm
        fx, fy, fz = fx * scale, fy * scale, fz * scale
    fx += Q[v] + Q[a] * tau
    fy += Q[v + 1] + Q[a + 1] * tau
    fz += Q[v + 2] + Q[a + 2] * tau
    omega = Q[Q_OMEGA]
    if Q[Q_FF] != 0.0 and omega != 0.0:
        fx -= omega * Dy
        fy += omega * Dx
    return fx, fy, fz


def _consensus_step(Q, O):
    """The Heun step of ConsensusGenerator.step without a predictor: f0, f1, the reference's
    acceleration (f1 - f0) / h and eta(t_k + h) into O."""
    h = Q[Q_H]
    e0, e1, e2 = Q[Q_ETA], Q[Q_ETA + 1], Q[Q_ETA + 2]
    f0 = _consensus_rhs(Q, e0, e1, e2, 0.0)
    f1 = _consensus_rhs(Q, e0 + h * f0[0], e1 + h * f0[1], e2 + h * f0[2], h)
    inv_h = 1.0 / h
    hh = 0.5 * h
    for i in range(3):
        O[i] = f0[i]
        O[3 + i] = f1[i]
        O[6 + i] = (f1[i] - f0[i]) * inv_h
        O[9 + i] = Q[Q_ETA + i] + hh * (f0[i] + f1[i])


# ---------------------------------------------------------------------------------------- follower
# the fused follower step's leader, trigger and own-broadcast values (float64, one array F):
# agents.consensus.FusedFollower; its outputs (the agent's first diagnostics) in D
F_LHAS, F_LP, F_LV, F_LT, F_LHEAD, F_LACC, F_LOMEGA = 0, 1, 4, 7, 8, 9, 12
F_TIMEOUT, F_KI0, F_AI0, F_RELAY, F_PSI0, F_V0 = 13, 14, 15, 16, 17, 18
F_TKIND, F_EVERY, F_CHI, F_KCHI, F_CHIMIN, F_CHIMAX = 21, 22, 23, 24, 28, 29
F_ALPHA, F_FORM, F_SILENCE = 30, 31, 32
F_HASLAST, F_LASTK, F_LASTT, F_COUNT, F_ORIGIN, F_HASCHI, F_CHIPREV = 33, 34, 35, 36, 37, 38, 39
F_HASOWN, F_OWNHEAD, F_OWNK, F_TWO, F_LSTEP, F_LA = 40, 41, 42, 43, 44, 45
F_SIZE = 48
LI_ROW = 12  # a leader message taken by the fused step: step, t, position, velocity, heading, acceleration
D_AGENT = 10  # D[:10]: agents.agent.AGENT_DIAGNOSTICS; D[10:]: the tracker's
B_D = F_SIZE  # B: F, then D (the diagnostics), O (the consensus step's outputs), LI (leader messages)
B_O = B_D + D_AGENT + 11
B_LI = B_O + O_SIZE
TRIGGER_CODES = {"periodic": 0, "static": 1, "dynamic": 2}
REASONS = ("", "initial", "periodic", "threshold", "max_silence")


def _take_leader(F, LI, b):
    """ConsensusGenerator.receive of the leader message in LI[b:b + LI_ROW] (F: the one held)."""
    if F[F_LHAS] != 0.0 and LI[b] <= F[F_LSTEP]:
        return
    if F[F_LHAS] == 0.0:
        for i in range(4):
            F[F_LACC + i] = 0.0
    else:
        dt = LI[b + 1] - F[F_LT]
        if 0.0 < dt <= F[F_TIMEOUT]:
            for i in range(3):
                F[F_LACC + i] = (LI[b + 5 + i] - F[F_LV + i]) / dt
            F[F_LOMEGA] = ((LI[b + 8] - F[F_LHEAD] + math.pi) % (2.0 * math.pi) - math.pi) / dt
        else:
            for i in range(4):
                F[F_LACC + i] = 0.0
    F[F_LHAS] = 1.0
    F[F_LSTEP] = LI[b]
    for i in range(6):
        F[F_LP + i] = LI[b + 2 + i]  # position, velocity
    F[F_LT], F[F_LHEAD] = LI[b + 1], LI[b + 8]
    for i in range(3):
        F[F_LA + i] = LI[b + 9 + i]


def _leader_estimate(Q, F, t):
    """ConsensusGenerator.leader_estimate without a plan into Q (p0, v0, a0, psi0, omega) and F_V0;
    whether it is fresh."""
    p, v, a = Q_P0, Q_V0, Q_A0
    if F[F_LHAS] != 0.0 and t - F[F_LT] <= F[F_TIMEOUT] + 1e-12:
        dt = t - F[F_LT]
        hh = 0.5 * dt * dt
        for i in range(3):
            acc = F[F_LACC + i]
            Q[p + i] = F[F_LP + i] + F[F_LV + i] * dt + acc * hh
            Q[v + i] = F[F_LV + i] + acc * dt
            Q[a + i] = acc
        omega = F[F_LOMEGA]
        Q[Q_PSI0] = F[F_LHEAD] + omega * dt
        Q[Q_OMEGA] = omega
        return True
    wsum = 0.0
    vx = vy = vz = cs = ss = om = 0.0
    relay = F[F_RELAY] != 0.0 and Q[Q_FF] != 0.0
    for j in range(int(Q[Q_N])):
        b = Q_NBR + Q_ROW * j
        w, psi, rate = Q[b], Q[b + 11], Q[b + 12]
        wsum += w
        vx += w * Q[b + 4]
        vy += w * Q[b + 5]
        vz += w * Q[b + 6]
        if relay and rate != 0.0:
            c, s = math.cos(psi), math.sin(psi)
            dx, dy = Q[b + 8], Q[b + 9]
            vx += w * rate * (s * dx + c * dy)
            vy -= w * rate * (c * dx - s * dy)
        cs += w * math.cos(psi)
        ss += w * math.sin(psi)
        om += w * rate
    for i in range(3):
        Q[p + i] = 0.0
        Q[a + i] = 0.0
    if wsum > 0.0:
        Q[v], Q[v + 1], Q[v + 2] = vx / wsum, vy / wsum, vz / wsum
        Q[Q_PSI0] = math.atan2(ss, cs)
        Q[Q_OMEGA] = om / wsum
    elif F[F_LHAS] != 0.0:
        Q[v], Q[v + 1], Q[v + 2] = F[F_LV], F[F_LV + 1], F[F_LV + 2]
        Q[Q_PSI0] = F[F_LHEAD]
        Q[Q_OMEGA] = 0.0
    else:
        Q[v] = Q[v + 1] = Q[v + 2] = 0.0
        Q[Q_PSI0] = F[F_PSI0]
        Q[Q_OMEGA] = 0.0
    return False


def _trigger_check(F, k, t, err):
    """Trigger.check of a periodic, static or dynamic trigger: the reason code (REASONS, 0: did not
    fire) and the threshold; the trigger's state in F."""
    kind = F[F_TKIND]
    if kind == 0.0:
        fired = F[F_HASLAST] != 0.0 and k - F[F_LASTK] >= F[F_EVERY]
        threshold = 0.0
    elif kind == 1.0:
        threshold = F[F_CHI]
        fired = err >= threshold
    else:
        decay = math.exp(-F[F_KCHI + 2] * (t - F[F_ORIGIN]))
        if F[F_FORM] == 0.0:
            raw = F[F_KCHI] * (1.0 + F[F_KCHI + 1] * err) * decay + F[F_KCHI + 3]
        else:
            raw = F[F_KCHI] / (1.0 + F[F_KCHI + 1] * err) * decay + F[F_KCHI + 3]
        lo = F[F_CHIMIN]
        sat = raw if raw > lo else lo  # min(chi_max, max(chi_min, raw)) as Python evaluates it
        hi = F[F_CHIMAX]
        if not sat < hi:
            sat = hi
        alpha = F[F_ALPHA]
        threshold = sat if F[F_HASCHI] == 0.0 else alpha * F[F_CHIPREV] + (1.0 - alpha) * sat
        F[F_HASCHI] = 1.0
        F[F_CHIPREV] = threshold
        fired = err >= threshold
    reason = 3 if fired else 0
    if F[F_HASLAST] == 0.0:
        reason = 1
    elif fired and kind == 0.0:
        reason = 2
    elif not fired and t - F[F_LASTT] >= F[F_SILENCE] - 1e-12:  # nan (no max_silence): false
        reason = 4
    if reason != 0:
        F[F_HASLAST] = 1.0
        F[F_LASTK] = k
        F[F_LASTT] = t
        F[F_COUNT] += 1.0
    return reason, threshold


def _tracker_views(T, C):
    """P, S, I, Z, X, W: the views of a tracker's one float array T (TrackerKernel.arrays)."""
    size = C[C_ROWS] * C[C_WIDTH]
    P, S, I = T[:P_SIZE], T[T_S:T_I], T[T_I:T_Z]
    Z = T[T_Z : T_Z + size].reshape((C[C_ROWS], C[C_WIDTH]))
    X = T[T_Z + size : T_Z + 2 * size].reshape((C[C_ROWS], C[C_WIDTH]))
    W = T[T_Z + 2 * size :].reshape((C[C_ROWS], N0, C[C_WIDTH]))
    return P, S, I, Z, X, W


def _tracker_step_t(T, C):
    """_tracker_step on the views of T (two arguments: a cheaper call)."""
    P, S, I, Z, X, W = _tracker_views(T, C)
    return _tracker_step(P, S, C, Z, X, W, I)


def _follower_step(Q, B, T, C, n_leader, k, t):
    """FollowerAgent.step without a predictor or a plan, after the neighbours' messages are taken:
    the n_leader leader messages in LI, the leader estimate, the trigger, the Heun step, the tracker
    (measurement in I[:10]); the command and the trigger's reason code (REASONS); the diagnostics
    in D. B: F, D, O and LI in one array (``B_*``); T, C: the tracker's (TrackerKernel.arrays)."""
    F, D, O, LI = B[:F_SIZE], B[B_D:B_O], B[B_O:B_LI], B[B_LI:]
    P, S, I, Z, X, W = _tracker_views(T, C)
    for j in range(n_leader):
        _take_leader(F, LI, LI_ROW * j)
    fresh = _leader_estimate(Q, F, t)
    psi0 = Q[Q_PSI0]
    F[F_PSI0] = psi0
    for i in range(3):
        F[F_V0 + i] = Q[Q_V0 + i]
    e0, e1, e2 = Q[Q_ETA], Q[Q_ETA + 1], Q[Q_ETA + 2]
    err = 0.0
    if F[F_HASOWN] != 0.0:
        dt = t - Q[Q_OWN_T] if Q[Q_FIRST] != 0.0 else 0.0
        ex = Q[Q_OWN_P] + Q[Q_OWN_V] * dt - e0
        ey = Q[Q_OWN_P + 1] + Q[Q_OWN_V + 1] * dt - e1
        ez = Q[Q_OWN_P + 2] + Q[Q_OWN_V + 2] * dt - e2
        err = math.sqrt(ex * ex + ey * ey + ez * ez)
    reason, threshold = _trigger_check(F, k, t, err)
    if reason != 0:
        F[F_HASOWN], F[F_OWNHEAD], F[F_OWNK] = 1.0, psi0, k
        Q[Q_OWN_P], Q[Q_OWN_P + 1], Q[Q_OWN_P + 2] = e0, e1, e2
        Q[Q_OWN_V] = Q[Q_OWN_V + 1] = Q[Q_OWN_V + 2] = 0.0
        Q[Q_OWN_T] = t
    Q[Q_T] = t
    Q[Q_W0] = F[F_KI0] * F[F_AI0] if fresh else 0.0
    _consensus_step(Q, O)
    if reason != 0:
        Q[Q_OWN_V], Q[Q_OWN_V + 1], Q[Q_OWN_V + 2] = O[0], O[1], O[2]
    deviation = math.nan
    if fresh:
        c, s = math.cos(psi0), math.sin(psi0)
        dx, dy, dz = Q[Q_D], Q[Q_D + 1], Q[Q_D + 2]
        two = F[F_TWO]  # 2.0 read at run time: x ** two calls libm pow as Python's x ** 2 does
        deviation = math.sqrt(
            (e0 - Q[Q_P0] - (c * dx - s * dy)) ** two
            + (e1 - Q[Q_P0 + 1] - (s * dx + c * dy)) ** two
            + (e2 - Q[Q_P0 + 2] - dz) ** two
        )  # (a constant 2 would be compiled as x * x, which glibc's pow(x, 2) differs from rarely)
    D[0], D[1], D[2] = e0, e1, e2
    for i in range(3):
        D[3 + i] = O[i]
        I[10 + i] = D[i]
        I[13 + i] = O[i]
        I[16 + i] = O[6 + i]
        Q[Q_ETA + i] = O[9 + i]
    D[6], D[7], D[8] = deviation, err, threshold
    D[9] = 1.0 if reason != 0 else 0.0
    tau = _tracker_step(P, S, C, Z, X, W, I)
    for i in range(11):
        D[D_AGENT + i] = S[1 + i]
    return tau[0], tau[1], tau[2], reason


# L (float64): the leader's fused step: its path, its last broadcast, the trigger (F_* slots of F)
L_PATH, L_PARAMS, L_HASMSG, L_MT, L_MP, L_MV, L_MHEAD = 0, 1, 7, 8, 9, 12, 15
# L_PATH: the index of the path type in agents.trajectory.TRAJECTORY_TYPES; L_PARAMS: its six numbers


def _path(L, t):
    """The leader's path (p, pdot, pddot) at t: the plain-float functions of agents.trajectory."""
    b = L_PARAMS
    if L[L_PATH] == 0.0:
        return figure8_derivatives(L[b], L[b + 1], L[b + 2], L[b + 3], L[b + 4], L[b + 5], t)
    if L[L_PATH] == 1.0:
        return line_derivatives(L[b], L[b + 1], L[b + 2], L[b + 3], L[b + 4], L[b + 5], t)
    return helix_derivatives(L[b], L[b + 1], L[b + 2], L[b + 3], L[b + 4], L[b + 5], t)


def _leader_step(B, T, C, k, t):
    """LeaderAgent.step with a periodic, static or dynamic trigger: the path at t, the trigger error
    (the last broadcast extrapolated, Eq. 35), the trigger, the broadcast values (L_M*), the tracker
    (measurement in I[:10]); the command and the trigger's reason code (REASONS); the diagnostics
    in D. B: L (the F_* trigger slots included) then D; T, C: the tracker's."""
    L, D = B[:F_SIZE], B[B_D:B_O]
    P, S, I, Z, X, W = _tracker_views(T, C)
    p, v, a = _path(L, t)
    err = 0.0
    if L[L_HASMSG] != 0.0:
        dt = t - L[L_MT]
        two = L[F_TWO]  # x ** two calls libm pow as Python's x ** 2 does (_follower_step)
        err = math.sqrt(
            (L[L_MP] + L[L_MV] * dt - p[0]) ** two
            + (L[L_MP + 1] + L[L_MV + 1] * dt - p[1]) ** two
            + (L[L_MP + 2] + L[L_MV + 2] * dt - p[2]) ** two
        )
    reason, threshold = _trigger_check(L, k, t, err)
    if reason != 0:
        L[L_HASMSG], L[L_MT], L[L_MHEAD] = 1.0, t, math.atan2(v[1], v[0])
        for i in range(3):
            L[L_MP + i] = p[i]
            L[L_MV + i] = v[i]
    for i in range(3):
        D[i] = p[i]
        D[3 + i] = v[i]
        I[10 + i] = p[i]
        I[13 + i] = v[i]
        I[16 + i] = a[i]
    D[6], D[7], D[8] = 0.0, err, threshold
    D[9] = 1.0 if reason != 0 else 0.0
    tau = _tracker_step(P, S, C, Z, X, W, I)
    for i in range(11):
        D[D_AGENT + i] = S[1 + i]
    return tau[0], tau[1], tau[2], reason


KERNEL_FUNCTIONS: tuple[str, ...] = (
    "_bank_update",
    "_bank_advance",
    "_kinematics",
    "_sliding_observer",
    "_eso",
    "_observer",
    "_may_step",
    "_saturate",
    "_nine",
    "limit_side",
    "may_integrate",
    "sgn",
    "spow",
    "reference_attitude",
    "_fotsmc",
    "_smc",
    "_tsmc",
    "_tracker_step",
    "_consensus_rhs",
    "_consensus_step",
    "_tracker_views",
    "_tracker_step_t",
    "_take_leader",
    "_leader_estimate",
    "_trigger_check",
    "_follower_step",
    "figure8_derivatives",
    "line_derivatives",
    "helix_derivatives",
    "_path",
    "_leader_step",
)
"""The functions compiled (those of agents.controllers, .kinematics, .observers, .trajectory: their
plain-float reference code itself)."""

DEPENDENCY_DIGEST = "64310bef8c486e57"
"""``dependency_digest()`` of the sources above: numba keys every cached kernel on this file only,
so tests/test_kernels.py holds this constant to those sources, and a change there changes this
file too (and numba rebuilds the cache) instead of leaving a stale kernel."""


_F1, _I1 = "f8[::1]", "i8[::1]"  # the callers' arrays: float64 / int64, 1-D, C-contiguous
AOT_EXPORTS: dict[str, str] = {
    "_follower_step": f"Tuple((f8, f8, f8, i8))({_F1}, {_F1}, {_F1}, {_I1}, i8, i8, f8)",
    "_leader_step": f"Tuple((f8, f8, f8, i8))({_F1}, {_F1}, {_I1}, i8, f8)",
    "_consensus_step": f"void({_F1}, {_F1})",
    "_tracker_step_t": f"UniTuple(f8, 3)({_F1}, {_I1})",
}
"""The kernels called from Python and their numba signatures: the entry points of the
ahead-of-time module (agents/aot.py; its functions check no argument type, so the callers pass
exactly these: the arrays they preallocate, Python ints and floats)."""


def _aot_exports() -> dict:
    g = _compiled()  # the callees njit dispatchers in the module's globals
    return {name: (g[name].py_func, signature) for name, signature in AOT_EXPORTS.items()}


def dependency_digest() -> str:
    """sha256 (16 hex digits) of the other modules whose functions KERNEL_FUNCTIONS compiles, by
    module name, in name order."""
    modules = sorted({globals()[name].__module__ for name in KERNEL_FUNCTIONS} - {__name__})
    h = hashlib.sha256()
    for module in modules:
        with open(sys.modules[module].__file__, "rb") as f:
            h.update(module.encode() + b"\0" + f.read())
    return h.hexdigest()[:16]


AOT_MODULE = aot.AotModule(
    "auv_cosim_agent_kernels",
    sources=(Path(__file__), Path(aot.__file__)),
    key=dependency_digest,
    exports=_aot_exports,
    blas=True,
)
