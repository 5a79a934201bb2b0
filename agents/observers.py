"""Lumped-disturbance observers of the actuated channels (u, q, r): FOSMO (paper Eq. 24-26, Section
3.2), the integer-order SMO (Appendix B.1) and the linear ESO (Appendix B.3).

The dynamics of an actuated channel (Eq. 23) are  vdot_i = tau_i / m_i + H_i(v) + Delta_i  with the
nominal model H of ``NominalModel``; Delta_i [m/s^2 or rad/s^2] lumps the model error and the external
disturbance (tau_d_i / m_i when the nominal model equals the plant). Every observer takes the
measured velocities at t_k and the command applied over [t_{k-1}, t_k] (zero-order hold) and
returns Delta_hat at t_k.

Discrete-time reconstruction (docs/paper-notes.md, "Tracking layer"):

- the model copy  vhat_k = vhat_{k-1} + h (tau_{k-1}/m + (H(v_{k-1}) + H(v_k))/2 + Delta_hat_{k-1}),
  H evaluated at the measured velocities (the paper's H(vhat) differs by H(vtilde), which its
  Assumption 5 only bounds);
- vtilde = v - vhat, vtilde dot by backward difference;
- FOSMO: S = k_v vtilde + D^m vtilde_dot + vtilde_dot  (Eq. 25, -1 < m < 0) and Eq. 24 integrated
  once in time (RL: the integral of D^(m+1) f is D^m f):
      Delta_hat = k_v vtilde + D^m vtilde_dot + W,
      Wdot = L_hat sign S + k1 |S|^alpha1 sign S + k2 |S|^alpha2 sign S + k3 S,  L_hat dot = k4 |S|;
- SMO: the same without the fractional term;
- L_hat is clipped to [0, L_max] (the paper's law only grows; Remark 3 argues it stays bounded).
"""

from __future__ import annotations

import inspect
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from agents.fractional import make_operator

OperatorFactory = Callable[[float, float], object]
"""(order, h) -> object with ``update(value: float) -> float`` and ``reset()`` (agents.fractional)."""


def default_operator_factory(method: str = "soe") -> OperatorFactory:
    """Riemann-Liouville operators from agents.fractional with the given method ("gl", "l1", "soe")."""

    def factory(order: float, h: float):
        return make_operator(order, h, method=method)

    return factory


def spow(x: float, a: float) -> float:
    """|x|^a sign(x), zero at x = 0 (finite for every a > 0)."""
    if x > 0.0:
        return x**a
    if x < 0.0:
        return -((-x) ** a)
    return 0.0


def sgn(x: float) -> float:
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


@dataclass(frozen=True)
class NominalModel:
    """The controller's nominal model: Appendix A coefficients (defaults) and H(v) of Eq. 23."""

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
    M_q: float = -42.637  # [kg m^2/(rad s)]
    M_qq: float = -188.0  # [kg m^2/rad^2]
    N_r: float = -48.776  # [kg m^2/(rad s)]
    N_rr: float = -94.0  # [kg m^2/rad^2]
    g4: float = 0.0  # pitch restoring moment [N m]

    @property
    def H_constants(self) -> tuple[float, ...]:
        """The 11 constants of ``H`` in the order it uses them (agents.kernels)."""
        return self._c

    @property
    def m1(self) -> float:
        return self.M - self.X_udot

    @property
    def m2(self) -> float:
        return self.M - self.Y_vdot

    @property
    def m3(self) -> float:
        return self.M - self.Z_wdot

    @property
    def m4(self) -> float:
        return self.I_yy - self.M_qdot

    @property
    def m5(self) -> float:
        return self.I_zz - self.N_rdot

    @property
    def masses(self) -> tuple[float, float, float]:
        """(m1 [kg], m4 [kg m^2], m5 [kg m^2]) of the actuated channels u, q, r."""
        return (self.m1, self.m4, self.m5)

    def __post_init__(self) -> None:
        # constants of H(v), computed once (H runs every step)
        m1, m2, m3, m4, m5 = self.m1, self.m2, self.m3, self.m4, self.m5
        object.__setattr__(
            self,
            "_c",
            (
                m2 / m1,
                m3 / m1,
                -self.X_u / m1,
                -self.X_uu / m1,
                (m3 - m1) / m4,
                -self.M_q / m4,
                -self.M_qq / m4,
                self.g4 / m4,
                (m1 - m2) / m5,
                -self.N_r / m5,
                -self.N_rr / m5,
            ),
        )

    def H(self, u: float, v: float, w: float, q: float, r: float) -> tuple[float, float, float]:
        """Eq. 23 nominal drift of (udot [m/s^2], qdot [rad/s^2], rdot [rad/s^2]) without tau:
        ((m2 v r - m3 w q - d1 u)/m1, ((m3 - m1) u w - d4 q - g4)/m4, ((m1 - m2) u v - d5 r)/m5)."""
        a2, a3, a1, a1u, b, b4, b4q, bg, c, c5, c5r = self._c
        return (
            a2 * v * r - a3 * w * q - (a1 + a1u * abs(u)) * u,
            b * u * w - (b4 + b4q * abs(q)) * q - bg,
            c * u * v - (c5 + c5r * abs(r)) * r,
        )


def make_nominal_model(config: dict | None, where: str = "nominal_model") -> NominalModel:
    """NominalModel from a dict of Appendix A coefficients (unknown keys raise ValueError)."""
    config = dict(config or {})
    valid = NominalModel.__dataclass_fields__
    for key, value in config.items():
        if key not in valid:
            raise ValueError(f"{where}: unknown key '{key}' = {value!r}; valid keys: {', '.join(valid)}")
        if (
            isinstance(value, bool)
            or not isinstance(value, int | float)
            or not abs(value) <= sys.float_info.max
        ):
            raise ValueError(f"{where}: key '{key}' = {value!r} is not a finite number")
    model = NominalModel(**{k: float(v) for k, v in config.items()})
    for name, m in zip(("m1", "m4", "m5", "m2", "m3"), (*model.masses, model.m2, model.m3), strict=True):
        if m <= 0.0:
            raise ValueError(f"{where}: the resulting {name} = {m!r} must be > 0 (mass minus added mass)")
    return model


class Observer:
    """Common shape: ``reset()``; ``update(vel, tau, H)`` -> Delta_hat (u, q, r)."""

    names: tuple[str, ...] = ("dhat_u", "dhat_q", "dhat_r")

    def __init__(self, model: NominalModel, h: float) -> None:
        self.model = model
        self.h = float(h)
        self.inv_m = tuple(1.0 / m for m in model.masses)

    def reset(self) -> None:
        raise NotImplementedError

    def update(
        self, vel: Sequence[float], tau: Sequence[float], H: Sequence[float] | None = None
    ) -> tuple[float, float, float]:
        """vel = (u, v, w, q, r) measured at t_k; tau = (tau_u, tau_q, tau_r) applied over the last
        step; H = model.H(vel) if already computed. Returns Delta_hat at t_k per channel."""
        raise NotImplementedError


def channel_triple(where: str, key: str, value, positive: bool = True) -> tuple[float, float, float]:
    """The value of config key ``key`` as one float per actuated channel (u, q, r): a number is used
    for all three, else a list of 3 numbers; each finite and, if ``positive``, > 0 (ValueError naming
    ``where`` and the key otherwise)."""
    if isinstance(value, int | float) and not isinstance(value, bool):
        value = [value] * 3
    if not isinstance(value, list | tuple) or len(value) != 3:
        raise ValueError(
            f"{where}: key '{key}' = {value!r} must be a number or a list of 3 numbers (channels u, q, r)"
        )
    out = []
    for i, x in enumerate(value):
        if isinstance(x, bool) or not isinstance(x, int | float) or not abs(x) <= sys.float_info.max:
            raise ValueError(f"{where}: key '{key}[{i}]' = {x!r} is not a finite number")
        if positive and x <= 0.0:
            raise ValueError(f"{where}: key '{key}[{i}]' = {x!r} must be > 0")
        out.append(float(x))
    return tuple(out)


def fractional_operators(
    where: str, key: str, value, equation: str, h: float, operator_factory: OperatorFactory | None
) -> tuple[tuple[float, float, float], tuple]:
    """The fractional orders of key (a triple, each in (-1, 0), as ``equation`` of the paper needs)
    and one Riemann-Liouville operator per order at step h [s] (operator_factory, else the default)."""
    orders = channel_triple(where, key, value, positive=False)
    for i, a in enumerate(orders):
        if not -1.0 < a < 0.0:
            raise ValueError(f"{where}: key '{key}[{i}]' = {a!r} must be in (-1, 0) ({equation})")
    factory = operator_factory or default_operator_factory()
    return orders, tuple(factory(a, h) for a in orders)


class SlidingModeObserver(Observer):
    """FOSMO (Eq. 24-26) when ``m`` is given (orders in (-1, 0)), integer-order SMO (B.1) when not.

    Per channel: gains k_v, k1, k2, k3, k4, powers alpha1 in (0, 1), alpha2 > 1, L_max [m/s^2].
    """

    def __init__(
        self,
        model: NominalModel,
        h: float,
        *,
        k_v,
        k1,
        k2,
        k3,
        k4,
        alpha1,
        alpha2,
        m=None,
        L_max=2.0,
        operator_factory: OperatorFactory | None = None,
        where: str = "observer",
    ) -> None:
        super().__init__(model, h)
        self.k_v = channel_triple(where, "k_v", k_v)
        self.k1 = channel_triple(where, "k1", k1)
        self.k2 = channel_triple(where, "k2", k2)
        self.k3 = channel_triple(where, "k3", k3)
        self.k4 = channel_triple(where, "k4", k4)
        self.alpha1 = channel_triple(where, "alpha1", alpha1)
        self.alpha2 = channel_triple(where, "alpha2", alpha2)
        self.L_max = channel_triple(where, "L_max", L_max)
        for i in range(3):
            if not 0.0 < self.alpha1[i] < 1.0:
                raise ValueError(f"{where}: key 'alpha1[{i}]' = {self.alpha1[i]!r} must be in (0, 1)")
            if not self.alpha2[i] > 1.0:
                raise ValueError(f"{where}: key 'alpha2[{i}]' = {self.alpha2[i]!r} must be > 1")
        self.fractional = m is not None
        if self.fractional:
            self.m, self._ops = fractional_operators(where, "m", m, "Eq. 24", self.h, operator_factory)
        self.reset()

    def reset(self) -> None:
        self._first = True
        self.vhat = [0.0, 0.0, 0.0]
        self.e = [0.0, 0.0, 0.0]  # vtilde
        self.W = [0.0, 0.0, 0.0]
        self.L_hat = [0.0, 0.0, 0.0]
        self.S = [0.0, 0.0, 0.0]
        self.dhat = [0.0, 0.0, 0.0]
        self._H_prev = (0.0, 0.0, 0.0)
        if self.fractional:
            for op in self._ops:
                op.reset()
        # per-channel constants and the operators' bound update methods, looked up once per reset
        updates = tuple(op.update for op in self._ops) if self.fractional else (None, None, None)
        self._chan = tuple(
            (
                self.k_v[i],
                self.k1[i],
                self.k2[i],
                self.k3[i],
                self.h * self.k4[i],
                self.alpha1[i],
                self.alpha2[i],
                self.L_max[i],
                self.inv_m[i],
                updates[i],
            )
            for i in range(3)
        )

    @property
    def operators(self) -> tuple:
        """The fractional operators of the channels u, q, r (FOSMO), () for the SMO."""
        return self._ops if self.fractional else ()

    def update(self, vel, tau, H=None):
        u, v, w, q, r = vel
        if H is None:
            H = self.model.H(u, v, w, q, r)
        meas = (u, q, r)
        if self._first:
            self._first = False
            self.vhat = list(meas)
            self._H_prev = H
            if self.fractional:  # vtilde_dot(0) = 0 enters the operators' history
                for op in self._ops:
                    op.update(0.0)
            return (0.0, 0.0, 0.0)
        h = self.h
        inv_h = 1.0 / h
        Hp = self._H_prev
        vhat, E, W, Lh, Sv, dhat = self.vhat, self.e, self.W, self.L_hat, self.S, self.dhat
        for i, (kv, k1, k2, k3, hk4, a1, a2, Lmax, inv_m, op) in enumerate(self._chan):
            vh = vhat[i] + h * (tau[i] * inv_m + 0.5 * (Hp[i] + H[i]) + dhat[i])
            e = meas[i] - vh
            edot = (e - E[i]) * inv_h
            frac = op(edot) if op is not None else 0.0
            S = kv * e + frac + edot
            if S > 0.0:
                sw = Lh[i] + k1 * S**a1 + k2 * S**a2 + k3 * S
                L = Lh[i] + hk4 * S
            elif S < 0.0:
                aS = -S
                sw = -(Lh[i] + k1 * aS**a1 + k2 * aS**a2) + k3 * S
                L = Lh[i] + hk4 * aS
            else:
                sw = 0.0
                L = Lh[i]
            Wi = W[i] + h * sw
            W[i] = Wi
            Lh[i] = L if L < Lmax else Lmax
            vhat[i] = vh
            E[i] = e
            Sv[i] = S
            dhat[i] = kv * e + frac + Wi
        self._H_prev = H
        return dhat[0], dhat[1], dhat[2]


class ExtendedStateObserver(Observer):
    """Linear ESO of Appendix B.3 on each actuated channel:

        e = z1 - v,  z1 dot = H(v) + z2 + tau/m - lambda1 e,  z2 dot = -lambda2 e,  Delta_hat = z2.

    The paper gives 5-entry gain vectors for (u, v, w, q, r); the unactuated v, w channels feed no
    controller, so a 5-entry vector is accepted and its u, q, r entries (0, 3, 4) are used.
    """

    def __init__(self, model: NominalModel, h: float, *, lambda1, lambda2, where: str = "observer") -> None:
        super().__init__(model, h)
        self.lambda1 = channel_triple(where, "lambda1", _actuated(where, "lambda1", lambda1))
        self.lambda2 = channel_triple(where, "lambda2", _actuated(where, "lambda2", lambda2))
        self.reset()

    def reset(self) -> None:
        self._first = True
        self.z1 = [0.0, 0.0, 0.0]
        self.z2 = [0.0, 0.0, 0.0]
        self.e = [0.0, 0.0, 0.0]
        self._H_prev = (0.0, 0.0, 0.0)

    def update(self, vel, tau, H=None):
        u, v, w, q, r = vel
        if H is None:
            H = self.model.H(u, v, w, q, r)
        meas = (u, q, r)
        if self._first:
            self._first = False
            self.z1 = list(meas)
            self._H_prev = H
            return (0.0, 0.0, 0.0)
        h = self.h
        Hp = self._H_prev
        for i in range(3):
            e = self.e[i]
            z2 = self.z2[i]
            z1 = self.z1[i] + h * (0.5 * (Hp[i] + H[i]) + z2 + tau[i] * self.inv_m[i] - self.lambda1[i] * e)
            self.z2[i] = z2 - h * self.lambda2[i] * e
            self.z1[i] = z1
            self.e[i] = z1 - meas[i]
        self._H_prev = H
        return self.z2[0], self.z2[1], self.z2[2]


def _actuated(where: str, key: str, value):
    if isinstance(value, list | tuple) and len(value) == 5:
        return [value[0], value[3], value[4]]
    return value


OBSERVER_TYPES: tuple[str, ...] = ("fosmo", "smo", "eso")


def make_observer(
    kind: str,
    params: dict,
    model: NominalModel,
    h: float,
    *,
    operator_factory: OperatorFactory | None = None,
    where: str = "observer",
) -> Observer:
    """Build an observer of type ``kind`` ("fosmo", "smo", "eso") from its parameter dict."""
    params = dict(params)
    if kind == "fosmo":
        if "m" not in params:
            raise ValueError(f"{where}: key 'm' (fractional order in (-1, 0)) is required for 'fosmo'")
        return construct(
            SlidingModeObserver, where, (model, h), params, {"operator_factory": operator_factory}
        )
    if kind == "smo":
        if "m" in params:
            raise ValueError(
                f"{where}: key 'm' = {params['m']!r} is not valid for 'smo' (integer order); use type 'fosmo'"
            )
        return construct(SlidingModeObserver, where, (model, h), params)
    if kind == "eso":
        return construct(ExtendedStateObserver, where, (model, h), params)
    raise ValueError(f"{where}: key 'type' = {kind!r} is not valid; valid types: {', '.join(OBSERVER_TYPES)}")


def construct(cls, where: str, args: tuple, params: dict, extra: dict | None = None):
    """Instantiate cls(*args, **params, **extra, where=where), checking params against its keyword-only
    arguments first so that an unknown or missing key names ``where`` and the valid keys."""
    sig = inspect.signature(cls.__init__)
    valid = [
        p
        for p, spec in sig.parameters.items()
        if spec.kind == spec.KEYWORD_ONLY and p not in ("operator_factory", "where")
    ]
    required = [p for p in valid if sig.parameters[p].default is inspect.Parameter.empty]
    unknown = sorted(set(params) - set(valid))
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {unknown}; valid keys: {', '.join(valid)}")
    missing = [p for p in required if p not in params]
    if missing:
        raise ValueError(f"{where}: missing key(s) {missing}; required: {', '.join(required)}")
    return cls(*args, **params, **(extra or {}), where=where)
