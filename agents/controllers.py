"""Dynamic (velocity-level) controllers of the actuated channels (u, q, r): FOTSMC (paper Eq. 29-32,
Section 3.3), the conventional SMC (Appendix B.1) and the TSMC (Appendix B.2).

Each channel obeys  Udot = tau / m + H(v) + Delta  (Eq. 23); U_e = U - U_d (Eq. 28). Reconstructed
(docs/paper-notes.md, "Tracking layer"):

- FOTSMC: sigma = U_e + k_U D^n(|U_e|^omega sign U_e) (Eq. 29, -1 < n < 0) and
      tau = m (-k_U D^(n+1)(|U_e|^omega sign U_e) - L_hat3 sign sigma - K1 |sigma|^beta sign sigma
               - K2 sigma - H(v) - Delta_hat + U_d dot),      L_hat3 dot = K3 |sigma|      (Eq. 32).
  D^(n+1) g is the backward difference of D^n g (RL: D^(n+1) g = d/dt D^n g; for Grunwald-Letnikov
  weights this is exactly the GL operator of order n + 1), so one operator per channel suffices. The
  fractional terms act on samples of g = |U_e|^omega sign U_e, which is bounded and continuous
  (omega > 0): nothing is singular at U_e = 0. ``initial_value`` ("rl" default, "caputo",
  "caputo-derivative", ``INITIAL_VALUE_READINGS``) selects how g(0) != 0 is treated; only "rl" is the
  paper's (measured comparison in docs/paper-notes.md, "Initial value of the fractional terms").
- SMC: sigma = U_e + k_U int U_e, tau = m (-k_U U_e - K1 sign sigma - K2 sigma - H - Delta_hat + U_d dot).
- TSMC: sigma = U_e + k_U |U_e|^omega sign U_e; sigma dot = (1 + k_U omega |U_e|^(omega-1)) U_e dot, so
      tau = m (R / (1 + k_U omega |U_e|^(omega-1)) - H - Delta_hat + U_d dot),
      R = -L_hat3 sign sigma - K1 |sigma|^beta sign sigma - K2 sigma,
  the factor evaluated as |U_e|^(1-omega) / (|U_e|^(1-omega) + k_U omega), finite at U_e = 0. (The
  printed law divides the whole bracket, feed-forward included, which would switch the feed-forward
  off at U_e = 0.)
- every command is saturated to the configured limits; L_hat3 is clipped to [0, L3_max].
- anti-windup, one rule for every integral of a control law (the SMC's int U_e, L_hat3 of FOTSMC and
  TSMC, and FOTSMC's fractional memory when ``freeze_memory`` is set): conditional integration
  (:func:`may_integrate`). The command is split into its discontinuous switching term (SMC: -m K1
  sign sigma; FOTSMC, TSMC: -m L_hat3 sign sigma) and the rest, the continuous part that the
  integrals shape. While that continuous part is beyond a limit, an integration step is taken only
  if it moves the command back from that limit; otherwise the integral holds its value. The sign
  term's chatter, which alone swings the command by +-m K1 (+-277 N on the SMC's surge), therefore
  does not stop an integral: judged on the saturated command, the SMC's integral would never move
  from 0 (at int U_e = 0, sigma = U_e and the sign term always saturates against the integrand).
  Key ``anti_windup`` (``ANTI_WINDUP_RULES``) selects this rule ("continuous", the default) or, for
  comparison, "saturated" (hold while the command is at a limit) or "none"; docs/paper-notes.md,
  "Anti-windup of the integrals", has the measured effect.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from agents.observers import (
    NominalModel,
    OperatorFactory,
    channel_triple,
    construct,
    fractional_operators,
    sgn,
    spow,
)

INITIAL_VALUE_READINGS: tuple[str, ...] = ("rl", "caputo", "caputo-derivative")
"""FOTSMC ``initial_value``: how the fractional terms treat g(0) = |U_e(0)|^omega sign U_e(0) != 0
(docs/paper-notes.md "Velocity controllers"). "rl": Riemann-Liouville on g as printed (D^(n+1) g then
holds g(0) t^-(n+1) / Gamma(-n)); "caputo": both terms act on g - g(0) (D^(n+1) is then the Caputo
derivative); "caputo-derivative": sigma keeps D^n g, only the D^(n+1) term drops g(0)'s singular part."""

_ZERO3 = (0.0, 0.0, 0.0)

DEFAULT_LIMITS: dict[str, float] = {"tau_u": 150.0, "tau_q": 150.0, "tau_r": 150.0}
"""Symmetric actuator limits: tau_u [N], tau_q, tau_r [N m] (docs/paper-notes.md "Actuator limits"):
pitch and yaw must overpower the plant's destabilising Munk moments (m1 - m2) u v, (m3 - m1) u w, 68 N m
in a 0.5 rad/s turn at the 5.3 m/s the surge limit allows (50 N m could not stop such a turn)."""


ANTI_WINDUP_RULES: tuple[str, ...] = ("continuous", "saturated", "none")
"""``anti_windup`` of a controller: "continuous" (default) conditional integration judged on the
command's continuous part (module docstring); "saturated": an integral holds while the command is at
a limit (whatever the integrand); "none": every integral integrates on every step."""


def limit_side(x: float, lim: float) -> float:
    """+1 above the limit, -1 below -limit, 0 within."""
    return 1.0 if x > lim else (-1.0 if x < -lim else 0.0)


def may_integrate(side: float, effect: float) -> bool:
    """Conditional integration: whether an integral may take its step. ``side``: +1 / -1 when the
    channel's command is at its upper / lower limit, 0 when it is not; ``effect``: the sign of the
    change of the command that the step would make. True when unsaturated or when the step moves the
    command back from the limit (``side * effect < 0``)."""
    return side == 0.0 or side * effect < 0.0


class VelocityController:
    """Common shape: ``reset()``; ``update(U, U_d, U_d_dot, H, Delta_hat)`` -> (tau_u, tau_q, tau_r)."""

    names: tuple[str, ...] = ("sigma_u", "sigma_q", "sigma_r")

    def __init__(
        self,
        model: NominalModel,
        h: float,
        limits: Sequence[float],
        anti_windup: str = "continuous",
        where: str = "",
    ) -> None:
        if anti_windup not in ANTI_WINDUP_RULES:
            raise ValueError(
                f"{where}: key 'anti_windup' = {anti_windup!r} is not valid; valid: "
                f"{', '.join(ANTI_WINDUP_RULES)}"
            )
        self.anti_windup = anti_windup
        self.model = model
        self.h = float(h)
        self.mass = model.masses
        self.limits = tuple(float(x) for x in limits)
        self.sigma = [0.0, 0.0, 0.0]
        self.side = [0.0, 0.0, 0.0]
        self.cont_side = [0.0, 0.0, 0.0]  # limit_side of the continuous part (anti-windup)

    @property
    def saturated(self) -> list[bool]:
        """Per channel: whether the last command was at a limit."""
        return [s != 0.0 for s in self.side]

    def reset(self) -> None:
        raise NotImplementedError

    def may_step(self, i: int, effect: float) -> bool:
        """Whether channel i's integral may take its step (``effect``: the sign of the command change
        it would make), by the controller's ``anti_windup`` rule and the last limit sides."""
        if self.anti_windup == "continuous":
            return may_integrate(self.cont_side[i], effect)
        return self.anti_windup == "none" or self.side[i] == 0.0

    def _saturate(self, i: int, tau: float) -> float:
        lim = self.limits[i]
        if tau > lim:
            self.side[i] = 1.0
            return lim
        if tau < -lim:
            self.side[i] = -1.0
            return -lim
        self.side[i] = 0.0
        return tau

    def update(
        self,
        U: Sequence[float],
        U_d: Sequence[float],
        U_d_dot: Sequence[float],
        H: Sequence[float],
        dhat: Sequence[float],
    ) -> tuple[float, float, float]:
        """U = (u, q, r) measured; U_d, U_d_dot from the kinematic layer; H = nominal drift;
        dhat = observer estimate. Returns the saturated command (tau_u [N], tau_q, tau_r [N m])."""
        raise NotImplementedError


class FOTSMC(VelocityController):
    """Fractional-order terminal sliding mode controller (Eq. 29-32) with adaptive L_hat3."""

    def __init__(
        self,
        model: NominalModel,
        h: float,
        limits: Sequence[float],
        *,
        k_U,
        omega,
        n,
        K1,
        K2,
        K3,
        beta,
        L3_max=0.5,
        freeze_memory=True,
        initial_value="rl",
        operator_factory: OperatorFactory | None = None,
        anti_windup="continuous",
        where: str = "controller",
    ) -> None:
        super().__init__(model, h, limits, anti_windup, where)
        self.freeze_memory = bool(freeze_memory)
        if initial_value not in INITIAL_VALUE_READINGS:
            raise ValueError(
                f"{where}: key 'initial_value' = {initial_value!r} is not valid; valid: "
                f"{', '.join(INITIAL_VALUE_READINGS)}"
            )
        self.initial_value = initial_value
        self.k_U, self.omega, self.beta, self.K1, self.K2, self.K3, self.L3_max = _terminal_gains(
            where, k_U, omega, beta, K1, K2, K3, L3_max
        )
        self.n, self._ops = fractional_operators(where, "n", n, "Eq. 29", self.h, operator_factory)
        self.reset()

    def reset(self) -> None:
        self.L_hat3 = [0.0, 0.0, 0.0]
        self.sigma = [0.0, 0.0, 0.0]
        self.side = [0.0, 0.0, 0.0]
        self.cont_side = [0.0, 0.0, 0.0]
        self._Dn_prev = [0.0, 0.0, 0.0]
        self._g0: tuple[float, float, float] | None = None  # g at switch-on, set by the first update
        self._k = 0  # number of updates since reset
        self._gamma_minus_n = tuple(math.gamma(-ni) for ni in self.n)
        for op in self._ops:
            op.reset()
        # per-channel constants and the operators' bound update methods, looked up once per reset
        self._chan = tuple(
            (
                self.k_U[i],
                self.omega[i],
                self.beta[i],
                self.K1[i],
                self.K2[i],
                self.h * self.K3[i],
                self.L3_max[i],
                self.mass[i],
                self.limits[i],
                self._ops[i].update,
            )
            for i in range(3)
        )

    @property
    def operators(self) -> tuple:
        """The fractional operators D^n of the channels u, q, r."""
        return self._ops

    def update(self, U, U_d, U_d_dot, H, dhat):
        h = self.h
        inv_h = 1.0 / h
        Dprev, Lh, sig, side, cside = self._Dn_prev, self.L_hat3, self.sigma, self.side, self.cont_side
        freeze = self.freeze_memory
        # may_step inlined (the hot path): the "continuous" rule reads cont_side, the others side
        continuous = self.anti_windup == "continuous"
        never_hold = self.anti_windup == "none"
        shift = sing = _ZERO3  # "rl": the samples of g as they are
        if self.initial_value != "rl":
            if self._g0 is None:  # g at switch-on (the first update after reset)
                self._g0 = tuple(spow(U[i] - U_d[i], self.omega[i]) for i in range(3))
            if self.initial_value == "caputo":
                shift = self._g0
            else:  # "caputo-derivative": g(0) t^-(n+1) / Gamma(-n), taken at t = h for the first sample
                tk = (self._k if self._k else 1) * h
                sing = tuple(
                    self._g0[i] * tk ** (-(self.n[i] + 1.0)) / self._gamma_minus_n[i] for i in range(3)
                )
            self._k += 1
        out = [0.0, 0.0, 0.0]
        for i, (kU, om, be, K1, K2, hK3, L3max, mass, lim, op) in enumerate(self._chan):
            Ue = U[i] - U_d[i]
            if Ue > 0.0:
                g = Ue**om - shift[i]
            elif Ue < 0.0:
                g = -((-Ue) ** om) - shift[i]
            else:
                g = -shift[i]
            # anti-windup (freeze_memory): while the last command's continuous part was beyond a
            # limit, the memory gets 0 instead of g unless g moves the command back (a sample g
            # changes tau by -m k_U w0 g (1/h + K2 + ..), w0 > 0: its sign is -g); "caputo": the
            # memory holds g - g(0)
            if freeze:
                c = cside[i]
                if not ((c == 0.0 or c * -g < 0.0) if continuous else (never_hold or side[i] == 0.0)):
                    g = 0.0
            Dn = op(g)
            Dn1 = (Dn - Dprev[i]) * inv_h - sing[i]
            Dprev[i] = Dn
            s = Ue + kU * Dn
            L = Lh[i]
            if s > 0.0:
                reach = L + K1 * s**be + K2 * s
                switch = L
            elif s < 0.0:
                reach = -(L + K1 * (-s) ** be) + K2 * s
                switch = -L
            else:
                reach = switch = 0.0
            tau = mass * (-kU * Dn1 - reach - H[i] - dhat[i] + U_d_dot[i])
            cside[i] = limit_side(tau + mass * switch, lim)  # without -m L_hat3 sign s
            if tau > lim:
                tau = lim
                side[i] = 1.0
            elif tau < -lim:
                tau = -lim
                side[i] = -1.0
            else:
                side[i] = 0.0
            # L_hat3 grows by h K3 |s| >= 0, which changes tau by -m dL sign(s): conditional integration
            c = cside[i]
            if (c == 0.0 or c * -s < 0.0) if continuous else (never_hold or side[i] == 0.0):
                L += hK3 * (s if s > 0.0 else -s)
                Lh[i] = L if L < L3max else L3max
            sig[i] = s
            out[i] = tau
        return out[0], out[1], out[2]


class SMC(VelocityController):
    """Conventional sliding mode controller with an integral surface (Appendix B.1)."""

    def __init__(
        self,
        model: NominalModel,
        h: float,
        limits: Sequence[float],
        *,
        k_U,
        K1,
        K2,
        anti_windup="continuous",
        where: str = "controller",
    ) -> None:
        super().__init__(model, h, limits, anti_windup, where)
        self.k_U = channel_triple(where, "k_U", k_U)
        self.K1 = channel_triple(where, "K1", K1)
        self.K2 = channel_triple(where, "K2", K2)
        self.reset()

    def reset(self) -> None:
        self.integral = [0.0, 0.0, 0.0]
        self.sigma = [0.0, 0.0, 0.0]
        self.side = [0.0, 0.0, 0.0]
        self.cont_side = [0.0, 0.0, 0.0]

    def update(self, U, U_d, U_d_dot, H, dhat):
        out = [0.0, 0.0, 0.0]
        for i in range(3):
            Ue = U[i] - U_d[i]
            kU = self.k_U[i]
            s = Ue + kU * self.integral[i]
            switch = self.mass[i] * self.K1[i] * sgn(s)  # the discontinuous term is -switch
            tau = self.mass[i] * (
                -kU * Ue - self.K1[i] * sgn(s) - self.K2[i] * s - H[i] - dhat[i] + U_d_dot[i]
            )
            out[i] = self._saturate(i, tau)
            self.cont_side[i] = limit_side(tau + switch, self.limits[i])
            # the step h U_e of the integral changes tau by -m k_U K2 h U_e: its sign is -U_e
            if self.may_step(i, -Ue):
                self.integral[i] += self.h * Ue
            self.sigma[i] = s
        return out[0], out[1], out[2]


class TSMC(VelocityController):
    """Terminal sliding mode controller (Appendix B.2) with adaptive L_hat3."""

    def __init__(
        self,
        model: NominalModel,
        h: float,
        limits: Sequence[float],
        *,
        k_U,
        omega,
        K1,
        K2,
        K3,
        beta,
        L3_max=5.0,
        anti_windup="continuous",
        where: str = "controller",
    ) -> None:
        super().__init__(model, h, limits, anti_windup, where)
        self.k_U, self.omega, self.beta, self.K1, self.K2, self.K3, self.L3_max = _terminal_gains(
            where, k_U, omega, beta, K1, K2, K3, L3_max
        )
        self.reset()

    def reset(self) -> None:
        self.L_hat3 = [0.0, 0.0, 0.0]
        self.sigma = [0.0, 0.0, 0.0]
        self.side = [0.0, 0.0, 0.0]
        self.cont_side = [0.0, 0.0, 0.0]

    def update(self, U, U_d, U_d_dot, H, dhat):
        out = [0.0, 0.0, 0.0]
        for i in range(3):
            Ue = U[i] - U_d[i]
            kU, om = self.k_U[i], self.omega[i]
            aUe = abs(Ue)
            s = Ue + kU * spow(Ue, om)
            sg = sgn(s)
            L = self.L_hat3[i]
            reach = (L + self.K1[i] * abs(s) ** self.beta[i]) * sg + self.K2[i] * s
            a = aUe ** (1.0 - om)
            factor = a / (a + kU * om)  # = 1 / (1 + k_U omega |U_e|^(omega - 1)), 0 at U_e = 0
            tau = self.mass[i] * (-reach * factor - H[i] - dhat[i] + U_d_dot[i])
            out[i] = self._saturate(i, tau)
            self.cont_side[i] = limit_side(tau + self.mass[i] * L * sg * factor, self.limits[i])
            # L_hat3 grows by h K3 |s| >= 0, which changes tau by -m dL sign(s) factor (factor >= 0)
            if self.may_step(i, -sg):
                L += self.h * self.K3[i] * abs(s)
                self.L_hat3[i] = L if L < self.L3_max[i] else self.L3_max[i]
            self.sigma[i] = s
        return out[0], out[1], out[2]


def _unit_interval(where: str, key: str, value) -> tuple[float, float, float]:
    out = channel_triple(where, key, value)
    for i, x in enumerate(out):
        if not 0.0 < x < 1.0:
            raise ValueError(f"{where}: key '{key}[{i}]' = {x!r} must be in (0, 1)")
    return out


def _terminal_gains(
    where: str, k_U, omega, beta, K1, K2, K3, L3_max
) -> tuple[tuple[float, float, float], ...]:
    """The per-channel gains of a terminal sliding mode controller (FOTSMC, TSMC), checked in this
    order: k_U, omega in (0, 1), beta in (0, 1), K1, K2, K3, L3_max (all > 0)."""
    return (
        channel_triple(where, "k_U", k_U),
        _unit_interval(where, "omega", omega),
        _unit_interval(where, "beta", beta),
        channel_triple(where, "K1", K1),
        channel_triple(where, "K2", K2),
        channel_triple(where, "K3", K3),
        channel_triple(where, "L3_max", L3_max),
    )


CONTROLLER_TYPES: tuple[str, ...] = ("fotsmc", "smc", "tsmc")
_CLASSES = {"fotsmc": FOTSMC, "smc": SMC, "tsmc": TSMC}


def make_controller(
    kind: str,
    params: dict,
    model: NominalModel,
    h: float,
    limits: Sequence[float],
    *,
    operator_factory: OperatorFactory | None = None,
    where: str = "controller",
) -> VelocityController:
    """Build a controller of type ``kind`` ("fotsmc", "smc", "tsmc") from its parameter dict."""
    if kind not in _CLASSES:
        raise ValueError(
            f"{where}: key 'type' = {kind!r} is not valid; valid types: {', '.join(CONTROLLER_TYPES)}"
        )
    extra = {"operator_factory": operator_factory} if kind == "fotsmc" else {}
    return construct(_CLASSES[kind], where, (model, h, limits), dict(params), extra)
