"""Consensus trajectory generation of one follower (paper Section 4.2-4.4, Eq. 34 and 39).

Each follower i integrates a virtual reference eta_ri (earth-fixed position [m], z down):

    eta_ri_dot = - sum_j k_ij a_ij(t) [(H_i - H_j) - d_ij] - k_i0 a_i0(t) [H_i - (eta_0 + R_i0 d_i0)]
                 + eta0_dot (+ d/dt(R_i0 d_i0), see offset_feedforward)

with d_ij = R_i0 d_i0 - R_j0 d_j0. In the event-triggered form (Eq. 39) H_j is neighbour j's value as
last broadcast and H_i the follower's own last broadcast value (``own = "held"``, the paper's Eq. 39;
``own = "current"`` uses eta_ri itself, Eq. 34). With a trigger that fires every step the held values
are the values of one step before (the network delivers at k + delay), i.e. Eq. 34 sampled.

Reconstructions and choices (docs/paper-notes.md, "Consensus trajectory generation"):

- Signs: from the Lyapunov derivation (Eq. 40-44): delta_i = eta_ri - (eta_0 + R_i0 d_i0) obeys
  delta_i_dot = -sum_j k_ij a_ij (delta_i - delta_j) - k_i0 a_i0 delta_i, so every coupling term enters
  with a minus sign and eta0_dot with a plus sign.
- R_i0 is the rotation by the leader's path heading psi_0 only (yaw; offsets [dx, dy, dz] are in the
  leader's path frame: x forward, y starboard, z down). Pitch is left out so that a depth offset stays
  a depth offset on a diving path (case 2, phase 2).
- ``offset_feedforward`` (default true) adds d/dt(R_i0 d_i0) = psi0_dot S R_i0 d_i0: the derivation's
  delta_i_dot requires it as soon as the formation turns with the path; without it a follower lags by
  about psi0_dot |d_i0| / k_i0.
- Leader information: the leader's messages carry eta_0, eta0_dot and psi_0 at their send time; the
  follower extrapolates the latest one to t_k with the velocity and the acceleration / heading rate
  estimated from the last two messages. It is "fresh" while its age is <= ``leader_timeout`` [s].
  A follower that hears no fresh leader message (not linked, or the link is cut) sets the leader
  term to zero and takes eta0_dot, psi_0 and psi0_dot relayed by its neighbours, as a_ij-weighted
  means (circular for the heading) of what each neighbour last sent: with zero-order hold a
  follower message carries in ``velocity`` the sender's leader velocity estimate eta0_dot (not its
  reference velocity) and in ``heading`` the psi_0 it uses; the receiver estimates psi0_dot from a
  sender's last two headings. With first-order hold or a predictor the message must carry the
  reference velocity (the receivers extrapolate with it): the receiver then removes the sender's
  offset feedforward psi0_dot S R d_j0 from it. With no neighbour values either it holds the last
  leader velocity and heading it had (zero before any).
  Why the relay is built so (a follower without its leader must keep a bounded reference): relaying
  the senders' reference velocities, which contain their coupling corrections, closes a loop that
  integrates those corrections when no follower of a group hears the leader (the relay's averaging
  matrix has the eigenvalue 1, and -1 on a tree); extrapolating each relayed heading with a rate
  estimated from it does the same to the heading rates around a ring; and a sender that switches
  from its relayed heading to a fresh leader sample makes its heading jump, which differentiated is
  a large spurious rate. So the relay averages estimates (a convex combination of what the leader
  sent, bounded by it), relayed headings are not extrapolated, and a heading rate estimate above
  ``max_heading_rate`` [rad/s] (default 0.3) is taken as such a switch and the neighbour's previous
  rate kept.
- ``hold``: "zero_order" (the paper: a neighbour's value is held constant until its next broadcast)
  or "first_order" (beyond the paper: held values are extrapolated with the broadcast velocity; the
  trigger error is then the deviation from that extrapolation, which a vehicle moving along the path
  does not accumulate, so it broadcasts far less). Every vehicle of a run should use the same hold.
- Integration over one communication step h: Heun (explicit trapezoid), the held values constant and
  the leader extrapolated over the step. The reference handed to the tracking layer at t_k is
  (eta_ri(t_k), eta_ri_dot(t_k), a) with a = (f(t_k + h) - f(t_k)) / h from the two Heun stages: the
  derivative of the consensus dynamics without the jumps of the held values (which are events, not
  accelerations the vehicle should follow).
- Initial virtual reference: ``"own_position"`` (default: the vehicle's measured position at its
  first step, so that the tracking error starts at zero and the consensus brings the reference to
  the formation) or an explicit [x, y, z] [m].
- A neighbour in the topology that has not broadcast yet contributes nothing until it does.
- ``predictor`` (beyond the paper; set by a follower's ``predictive`` trigger, agents/triggers.py):
  "constant_velocity" or "constant_acceleration". Broadcasts are compact messages (agents/messages.py,
  fields on a fixed-point grid) carrying eta_ri, eta_ri_dot and the acceleration a above; every held
  value (the neighbours' and, with ``own = "held"``, the follower's own) is the prediction
  ``predict_position`` of its last message evaluated at the current time, and the trigger error is
  the distance between eta_ri and the prediction of its own last message: the same numbers its
  receivers compute. At the step it broadcasts, the follower's own held value is its quantised
  position for the first Heun stage and that position moved with eta_ri_dot for the second (the
  message's acceleration comes from those stages); from the next step on, the message.
- Plans (a leader with the ``planned`` trigger): a "plan" message replaces the leader estimate by the
  plan evaluated at t (agents/trajectory.py ``planned_estimate``), always fresh, corrected by the
  leader's latest sample sent after the plan; a heartbeat that repeats the plan keeps the correction,
  a changed plan drops it. A follower that has not received a plan (its first copy lost) uses the
  leader samples and its neighbours' relay as without plans until a heartbeat brings one.
- ``max_correction_speed`` [m/s] (beyond the paper, default none): the norm of the coupling terms
  (everything but the feedforward) is saturated to it, so that a formation change or a restored link
  does not ask an underactuated vehicle for a reference faster than it can go (a 6 m change of
  offsets with k_ij = k_i0 = 1 asks for about 20 m/s on top of the path speed otherwise).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from agents import kernels as kn
from agents.kernels import resolve_kernel
from agents.messages import Reference, ReferenceMessage, compact_sample, reference_message
from agents.trajectory import Trajectory, plan_trajectory, planned_estimate
from agents.triggers import PREDICTORS, Trigger, TriggerRecord, predict_position

OWN_MODES: tuple[str, ...] = ("held", "current")
HOLD_MODES: tuple[str, ...] = ("zero_order", "first_order")
_TWO_PI = 2.0 * math.pi
_cos, _sin, _sqrt = math.cos, math.sin, math.sqrt
_NO_RATES = ((0.0, 0.0, 0.0), 0.0)  # leader (acceleration [m/s^2], heading rate [rad/s]) unknown

Vec3 = tuple[float, float, float]


def _wrap(a: float) -> float:
    return (a + math.pi) % _TWO_PI - math.pi


@dataclass(slots=True)
class _Held:
    """A broadcast value as the receiver holds it."""

    position: Vec3
    velocity: Vec3
    t: float  # [s] when it was taken
    heading: float  # psi_0 the sender used [rad]
    step: int
    rate: float = 0.0  # psi0_dot estimated from the sender's last two headings [rad/s]
    acceleration: Vec3 = (0.0, 0.0, 0.0)  # [m/s^2] (compact messages)
    deviation: Vec3 | None = None  # predictor "formation": offset from the formation point [m]


def _predicted(held: _Held, tt: float, tau: float, p0, v0, a0, c: float, s: float, d: Vec3, ca: bool) -> Vec3:
    """The receivers' prediction of a held value at tt = t + tau [s] (module docstring, ``predictor``):
    with a deviation, the formation point of offset d on the leader estimate (p0, v0, a0 at t,
    extrapolated by tau; heading cos c, sin s at tt) plus the deviation; else ``predict_position``."""
    dev = held.deviation
    if dev is None:
        return predict_position(held.position, held.velocity, held.acceleration, tt - held.t, ca)
    hh = 0.5 * tau * tau
    return (
        p0[0] + v0[0] * tau + a0[0] * hh + (c * d[0] - s * d[1]) + dev[0],
        p0[1] + v0[1] * tau + a0[1] * hh + (s * d[0] + c * d[1]) + dev[1],
        p0[2] + v0[2] * tau + a0[2] * hh + d[2] + dev[2],
    )


class ConsensusStep(NamedTuple):
    """What one consensus step produced at t_k."""

    reference: Reference  # eta_ri(t_k), eta_ri_dot(t_k), acceleration
    message: ReferenceMessage | None  # the broadcast, when the trigger fired
    record: TriggerRecord  # the trigger's decision
    deviation: float  # ||eta_ri - (eta_0 + R_i0 d_i0)|| with the leader estimate [m] (nan: none)


class ConsensusGenerator:
    """Virtual reference eta_ri of follower ``name`` (module docstring); stepwise, ``reset`` to restart.

    neighbours: {follower: a_ij}; leader_weight: a_i0; offsets: {follower: d_i0 [m], leader frame}
    (the follower's own and its neighbours'); k_ij, k_i0: consensus gains [1/s]; kernel: one of
    agents.kernels.KERNELS (None: $AUV_COSIM_AGENT_KERNEL, else "compiled"), the same results.
    """

    def __init__(
        self,
        name: str,
        h: float,
        *,
        neighbours: Mapping[str, float],
        leader_weight: float,
        offsets: Mapping[str, Iterable[float]],
        k_ij: float = 1.0,
        k_i0: float = 1.0,
        own: str = "held",
        hold: str = "zero_order",
        offset_feedforward: bool = True,
        leader_timeout: float = 1.0,
        initial_reference: str | Iterable[float] = "own_position",
        max_correction_speed: float | None = None,
        predictor: str | None = None,
        max_heading_rate: float = 0.3,
        kernel: str | None = None,
    ) -> None:
        if predictor is not None and predictor not in PREDICTORS:
            raise ValueError(
                f"consensus: predictor = {predictor!r} is not valid; valid: {', '.join(PREDICTORS)} or none"
            )
        self.predictor = predictor
        self.constant_acceleration = predictor == "constant_acceleration"
        if own not in OWN_MODES:
            raise ValueError(f"consensus: own = {own!r} is not valid; valid: {', '.join(OWN_MODES)}")
        if hold not in HOLD_MODES:
            raise ValueError(f"consensus: hold = {hold!r} is not valid; valid: {', '.join(HOLD_MODES)}")
        self.name = name
        self.h = float(h)
        self.k_ij = float(k_ij)
        self.k_i0 = float(k_i0)
        self.own = own
        self.first_order = hold == "first_order"
        # messages carry the reference velocity (first-order hold, predictors extrapolate it) or,
        # zero-order hold, the leader velocity estimate (module docstring, "Leader information")
        self.relays_reference = self.first_order or predictor is not None
        self.offset_feedforward = bool(offset_feedforward)
        self.leader_timeout = float(leader_timeout)
        self.max_heading_rate = float(max_heading_rate)
        self.max_correction_speed = None if max_correction_speed is None else float(max_correction_speed)
        self.initial_reference = (
            initial_reference
            if isinstance(initial_reference, str)
            else tuple(float(v) for v in initial_reference)
        )
        self._initial_topology = (dict(neighbours), float(leader_weight))
        self._initial_offsets = {n: tuple(float(v) for v in d) for n, d in offsets.items()}
        # the Heun step compiled (agents/kernels.py) where there is no predictor; the predictors'
        # held values and messages stay on the reference. ``self.kernel`` says which one steps it.
        kernel = resolve_kernel(kernel, f"consensus ({name})")
        compiled = kernel == "compiled" and predictor is None
        self._kernel = ConsensusKernel(len(self._initial_offsets)) if compiled else None
        self.kernel = "compiled" if self._kernel is not None else "reference"
        self.reset()

    # -- configuration at run time ---------------------------------------------------------------
    def reset(self) -> None:
        self.set_topology(*self._initial_topology)
        self.offsets: dict[str, Vec3] = dict(self._initial_offsets)
        self.eta: list[float] | None = None  # eta_ri(t_k) [m]
        self.velocity: Vec3 = (0.0, 0.0, 0.0)
        self._own: _Held | None = None  # own last broadcast
        self._nbr: dict[str, _Held] = {}
        self._leader: _Held | None = None
        self._plan: tuple[ReferenceMessage, Trajectory] | None = None  # the leader's plan, its path
        self._leader_rates = ((0.0, 0.0, 0.0), 0.0)  # (acceleration [m/s^2], heading rate [rad/s])
        self.psi0 = 0.0  # the leader heading in use [rad]
        self._rows_changed = True  # the compiled step's neighbour rows are to be written again

    def set_topology(self, neighbours: Mapping[str, float], leader_weight: float) -> None:
        """a_ij(t) and a_i0(t) from a "topology" event."""
        self.neighbours = {str(n): float(a) for n, a in neighbours.items() if n != self.name}
        self.leader_weight = float(leader_weight)
        self._rows_changed = True

    def set_offsets(self, offsets: Mapping[str, Iterable[float]]) -> None:
        """Formation offsets d_i0 [m] (leader frame) from a "formation" event; others are kept."""
        for n, d in offsets.items():
            self.offsets[n] = tuple(float(v) for v in d)
        self._rows_changed = True
        if self.predictor == "formation":
            self._refresh_deviations()

    # -- messages ------------------------------------------------------------------------------------
    def receive(self, inbox: Iterable[ReferenceMessage]) -> None:
        """Take the delivered messages (ordered by source and send step)."""
        name = self.name
        nbr = self._nbr
        refresh = False  # predictor "formation": a plan, leader sample or neighbour value changed
        for msg in inbox:
            held = _Held(msg.position, msg.velocity, msg.t, msg.heading, msg.step, 0.0, msg.acceleration)
            if msg.role == "plan":
                refresh |= self._take_plan(msg)
            elif msg.role == "leader":
                prev = self._leader
                if prev is not None and msg.step <= prev.step:
                    continue
                self._leader = held
                refresh = True
                if prev is None:
                    self._leader_rates = _NO_RATES
                    continue
                dt = held.t - prev.t
                if 0.0 < dt <= self.leader_timeout:
                    v, u = held.velocity, prev.velocity
                    acc = ((v[0] - u[0]) / dt, (v[1] - u[1]) / dt, (v[2] - u[2]) / dt)
                    self._leader_rates = (acc, _wrap(held.heading - prev.heading) / dt)
                else:
                    self._leader_rates = _NO_RATES
            elif msg.source != name:
                old = nbr.get(msg.source)
                if old is None or msg.step > old.step:
                    refresh = True
                    if old is not None and held.t > old.t:
                        rate = _wrap(held.heading - old.heading) / (held.t - old.t)
                        # a change faster than max_heading_rate is the sender switching its
                        # estimate (relayed -> a fresh leader sample), not a turn: keep the rate
                        held.rate = rate if abs(rate) <= self.max_heading_rate else old.rate
                    nbr[msg.source] = held
                    self._rows_changed = True
        if refresh and self.predictor == "formation":
            self._refresh_deviations()

    def _refresh_deviations(self) -> None:
        """Predictor "formation": every held value's deviation from the formation point, from the
        plan, leader sample and offsets held now (so the sender and the receivers holding the same
        ones compute the same deviation, whatever they held when the message left or arrived)."""
        offsets = self.offsets
        if self._own is not None:
            self._own.deviation = self._deviation(self._own, offsets.get(self.name))
        for n, held in self._nbr.items():
            held.deviation = self._deviation(held, offsets.get(n))

    def _deviation(self, msg: ReferenceMessage | _Held, d) -> Vec3 | None:
        """Predictor "formation": msg.position minus the formation point of offset d at msg.t on the
        plan (None without a plan or an offset: the receivers fall back on constant velocity)."""
        if self._plan is None or d is None:
            return None
        plan, path = self._plan
        L = self._leader
        e = planned_estimate(path, plan.t, msg.t, L if L is not None and L.step > plan.step else None)
        c, s = _cos(e.heading), _sin(e.heading)
        P, p = msg.position, e.position
        return (
            P[0] - (p[0] + (c * d[0] - s * d[1])),
            P[1] - (p[1] + (s * d[0] + c * d[1])),
            P[2] - (p[2] + d[2]),
        )

    def predicted(self, source: str, t: float) -> Vec3 | None:
        """What this follower predicts at t [s] for the last message of ``source`` it holds (its own
        last broadcast for its own name), with a ``predictor``; None without one or without a message.
        Sender and receivers compute it from the same message contents: the same bits."""
        held = self._own if source == self.name else self._nbr.get(source)
        if self.predictor is None or held is None or source not in self.offsets:
            return None
        p0, v0, a0, psi0, _omega, _fresh = self.leader_estimate(t)
        c, s = _cos(psi0), _sin(psi0)
        return _predicted(held, t, 0.0, p0, v0, a0, c, s, self.offsets[source], self.constant_acceleration)

    def _take_plan(self, msg: ReferenceMessage) -> bool:
        """A plan message: a new or changed plan replaces the one held (a repeat changes nothing);
        True when it did."""
        cur = self._plan
        if cur is not None and (msg.step <= cur[0].step or (msg.plan == cur[0].plan and msg.t == cur[0].t)):
            return False
        self._plan = (msg, plan_trajectory(msg))
        return True

    def leader_estimate(self, t: float) -> tuple[Vec3, Vec3, Vec3, float, float, bool]:
        """(eta_0, eta0_dot, eta0_ddot, psi_0, psi0_dot, fresh) at t [s] (module docstring)."""
        L = self._leader
        if self._plan is not None:
            plan, path = self._plan
            e = planned_estimate(path, plan.t, t, L if L is not None and L.step > plan.step else None)
            return e.position, e.velocity, e.acceleration, e.heading, e.heading_rate, True
        if L is not None and t - L.t <= self.leader_timeout + 1e-12:
            dt = t - L.t
            acc, omega = self._leader_rates
            P, V = L.position, L.velocity
            hh = 0.5 * dt * dt
            p = (
                P[0] + V[0] * dt + acc[0] * hh,
                P[1] + V[1] * dt + acc[1] * hh,
                P[2] + V[2] * dt + acc[2] * hh,
            )
            v = (V[0] + acc[0] * dt, V[1] + acc[1] * dt, V[2] + acc[2] * dt)
            return p, v, acc, L.heading + omega * dt, omega, True
        # relayed by the neighbours: eta0_dot ~ v_j - psi0_dot S R(psi_0) d_j0 (their own offset
        # feedforward taken out), psi_0 ~ psi_j + psi0_dot (t - t_j), a_ij-weighted means
        wsum = 0.0
        vx = vy = vz = cs = ss = om = 0.0
        for n, a in self.neighbours.items():
            held = self._nbr.get(n)
            if a <= 0.0 or held is None:
                continue
            psi = held.heading  # not extrapolated: a ring of leaderless followers would integrate
            # their own rate estimates (module docstring)
            V = held.velocity
            wsum += a
            vx += a * V[0]
            vy += a * V[1]
            vz += a * V[2]
            if self.relays_reference and self.offset_feedforward and held.rate != 0.0 and n in self.offsets:
                c, s = math.cos(held.heading), math.sin(held.heading)
                dx, dy, _ = self.offsets[n]
                vx += a * held.rate * (s * dx + c * dy)
                vy -= a * held.rate * (c * dx - s * dy)
            cs += a * math.cos(psi)
            ss += a * math.sin(psi)
            om += a * held.rate
        zero = (0.0, 0.0, 0.0)
        if wsum > 0.0:
            return zero, (vx / wsum, vy / wsum, vz / wsum), zero, math.atan2(ss, cs), om / wsum, False
        if L is not None:
            return zero, L.velocity, zero, L.heading, 0.0, False
        return zero, zero, zero, self.psi0, 0.0, False

    # -- the step --------------------------------------------------------------------------------------
    def step(
        self,
        k: int,
        t: float,
        inbox: Iterable[ReferenceMessage],
        trigger: Trigger,
        own_position: Vec3 | None = None,
    ) -> ConsensusStep:
        """One communication step at t_k = t [s]: receive, trigger, reference at t_k, integrate to t_k + h.

        trigger: an agents.triggers.Trigger; own_position: the measured position [m] (needed at the
        first step for ``initial_reference = "own_position"``).
        """
        self.receive(inbox)
        if self.eta is None:
            if isinstance(self.initial_reference, str):
                if own_position is None:
                    raise ValueError(
                        "consensus: initial_reference = 'own_position' needs the measured "
                        "position at the first step"
                    )
                self.eta = [float(v) for v in own_position]
            else:
                self.eta = list(self.initial_reference)
        p0, v0, a0, psi0, omega, fresh = self.leader_estimate(t)
        self.psi0 = psi0
        eta = self.eta
        o = self._own
        # ||e_i(t)|| = ||eta_ri(t_k^i) - eta_ri(t)|| [m] (Eq. 35; with first-order hold, the held value
        # extrapolated to t)
        predictive = self.predictor is not None
        if o is None:
            err = 0.0
        elif predictive:
            c0, s0 = _cos(psi0), _sin(psi0)
            q = _predicted(o, t, 0.0, p0, v0, a0, c0, s0, self.offsets[self.name], self.constant_acceleration)
            ex, ey, ez = q[0] - eta[0], q[1] - eta[1], q[2] - eta[2]
            err = _sqrt(ex * ex + ey * ey + ez * ez)
        else:
            dt = t - o.t if self.first_order else 0.0
            P, V = o.position, o.velocity
            ex = P[0] + V[0] * dt - eta[0]
            ey = P[1] + V[1] * dt - eta[1]
            ez = P[2] + V[2] * dt - eta[2]
            err = _sqrt(ex * ex + ey * ey + ez * ez)
        record = trigger.check(k, t, err)
        if record.fired:
            if predictive:  # the first stage holds the quantised position (module docstring)
                q0 = compact_sample(self.name, k, t, eta, (0.0, 0.0, 0.0))
                self._own = _Held(q0.position, (0.0, 0.0, 0.0), q0.t, psi0, k)
            else:
                self._own = _Held(tuple(eta), (0.0, 0.0, 0.0), t, psi0, k)
        w0 = self.k_i0 * self.leader_weight if fresh else 0.0
        h = self.h
        offsets = self.offsets
        d_own = offsets[self.name]
        kernel = self._kernel if self._own is not None else None
        if kernel is not None:  # no predictor: the Heun step compiled (agents/kernels.py)
            q = self._compiled_heun(kernel, eta, t, p0, v0, a0, psi0, omega, w0, d_own)
            f0, f1 = (q[0], q[1], q[2]), (q[3], q[4], q[5])
        else:
            held_nbrs = self._held_neighbours()
            f0 = self._rhs(eta, t, 0.0, p0, v0, a0, psi0, omega, w0, d_own, held_nbrs)
            pred = (eta[0] + h * f0[0], eta[1] + h * f0[1], eta[2] + h * f0[2])
            if record.fired and predictive:
                self._own.velocity = f0
            f1 = self._rhs(pred, t, h, p0, v0, a0, psi0, omega, w0, d_own, held_nbrs)
        message = None
        if record.fired and predictive:
            inv = 1.0 / h
            acc = ((f1[0] - f0[0]) * inv, (f1[1] - f0[1]) * inv, (f1[2] - f0[2]) * inv)
            message = compact_sample(self.name, k, t, eta, f0, acc, psi0, "follower")
            self._own = _Held(
                message.position, message.velocity, message.t, message.heading, k, 0.0, message.acceleration
            )
            if self.predictor == "formation":
                self._own.deviation = self._deviation(message, d_own)
        elif record.fired:
            self._own.velocity = f0
            message = ReferenceMessage(
                source=self.name,
                step=k,
                t=t,
                position=tuple(eta),
                velocity=f0 if self.relays_reference else v0,
                heading=psi0,
                role="follower",
            )
        deviation = math.nan
        if fresh:
            c, s = _cos(psi0), _sin(psi0)
            dx, dy, dz = d_own
            deviation = math.sqrt(
                (eta[0] - p0[0] - (c * dx - s * dy)) ** 2
                + (eta[1] - p0[1] - (s * dx + c * dy)) ** 2
                + (eta[2] - p0[2] - dz) ** 2
            )
        self.velocity = f0
        if kernel is not None:
            reference = Reference((eta[0], eta[1], eta[2]), f0, (q[6], q[7], q[8]))
            self.eta = q[9:12]
            return ConsensusStep(reference, message, record, deviation)
        inv_h = 1.0 / h
        reference = Reference(
            (eta[0], eta[1], eta[2]),
            f0,
            ((f1[0] - f0[0]) * inv_h, (f1[1] - f0[1]) * inv_h, (f1[2] - f0[2]) * inv_h),
        )
        hh = 0.5 * h
        self.eta = [
            eta[0] + hh * (f0[0] + f1[0]),
            eta[1] + hh * (f0[1] + f1[1]),
            eta[2] + hh * (f0[2] + f1[2]),
        ]
        return ConsensusStep(reference, message, record, deviation)

    def _compiled_heun(self, kernel, eta, t, p0, v0, a0, psi0, omega, w0, d_own) -> list[float]:
        """f0, f1, the reference's acceleration and eta(t_k + h) from the compiled kernel (12 floats)."""
        if self._rows_changed:  # the neighbours' rows stay in the kernel's array until then
            self.write_rows()
        o = self._own
        vmax = self.max_correction_speed
        return kernel.step(
            (
                *eta, *o.position, *o.velocity, o.t, t, *p0, *v0, *a0, psi0, omega, w0, *d_own,
                self.h, self.k_ij, self.first_order, self.own == "current",
                math.nan if vmax is None else vmax, self.offset_feedforward,
            )
        )  # fmt: skip

    def write_rows(self) -> None:
        """The compiled kernel's neighbour rows (agents.kernels ``Q_ROW``) from the held values."""
        rows = self._held_neighbours()
        self._kernel.set_neighbours(
            [(a, *n.position, *n.velocity, n.t, *d, n.heading, n.rate) for a, n, d in rows]
        )
        self._rows_changed = False

    def _held_neighbours(self) -> list:
        """(a_ij, held value, d_j0) of the neighbours with a_ij > 0 heard from, in order (the rows
        of the coupling sum; they change with a neighbour's message, a topology or formation event:
        change ``neighbours`` and ``offsets`` through set_topology and set_offsets)."""
        nbr, offsets = self._nbr, self.offsets
        out = []
        for n, a in self.neighbours.items():
            held = nbr.get(n)
            if a <= 0.0 or held is None:
                continue
            out.append((a, held, offsets[n]))
        return out

    def _rhs(
        self,
        eta,
        t: float,
        tau: float,
        p0,
        v0,
        a0,
        psi0: float,
        omega: float,
        w0: float,
        d_own: Vec3,
        held_nbrs: list,
    ) -> Vec3:
        """f(eta, t + tau) of the module docstring, the leader extrapolated over the step by tau [s].

        d_own: this follower's offset d_i0 [m]; held_nbrs: (a_ij, held value, d_j0) of the neighbours
        with a_ij > 0 heard from (built once per step by ``step``).
        """
        psi = psi0 + omega * tau
        c, s = _cos(psi), _sin(psi)
        dx, dy, dz = d_own
        Dx, Dy, Dz = c * dx - s * dy, s * dx + c * dy, dz  # R_i0 d_i0
        tt = t + tau
        first_order = self.first_order
        predictive = self.predictor is not None
        ca = self.constant_acceleration
        if self.own == "current":
            Hx, Hy, Hz = eta
        elif predictive:
            Hx, Hy, Hz = _predicted(self._own, tt, tau, p0, v0, a0, c, s, d_own, ca)
        else:
            o = self._own
            dt = tt - o.t if first_order else 0.0
            P, V = o.position, o.velocity
            Hx = P[0] + V[0] * dt
            Hy = P[1] + V[1] * dt
            Hz = P[2] + V[2] * dt
        fx = fy = fz = 0.0  # the coupling terms; the feedforward is added at the end
        if w0 > 0.0:
            hh = 0.5 * tau * tau
            fx -= w0 * (Hx - (p0[0] + v0[0] * tau + a0[0] * hh) - Dx)
            fy -= w0 * (Hy - (p0[1] + v0[1] * tau + a0[1] * hh) - Dy)
            fz -= w0 * (Hz - (p0[2] + v0[2] * tau + a0[2] * hh) - Dz)
        kij = self.k_ij
        for a, held, (ex, ey, ez) in held_nbrs:
            Ejx, Ejy = c * ex - s * ey, s * ex + c * ey  # R_j0 d_j0 (same leader heading)
            w = kij * a
            if predictive:
                px, py, pz = _predicted(held, tt, tau, p0, v0, a0, c, s, (ex, ey, ez), ca)
                fx -= w * (Hx - px - (Dx - Ejx))
                fy -= w * (Hy - py - (Dy - Ejy))
                fz -= w * (Hz - pz - (Dz - ez))
                continue
            px, py, pz = held.position
            if first_order:
                dt = tt - held.t
                vx, vy, vz = held.velocity
                fx -= w * (Hx - px - vx * dt - (Dx - Ejx))
                fy -= w * (Hy - py - vy * dt - (Dy - Ejy))
                fz -= w * (Hz - pz - vz * dt - (Dz - ez))
            else:  # zero-order hold: V * 0.0 kept, so that a non-finite V still gives NaN
                vx, vy, vz = held.velocity
                fx -= w * (Hx - px - vx * 0.0 - (Dx - Ejx))
                fy -= w * (Hy - py - vy * 0.0 - (Dy - Ejy))
                fz -= w * (Hz - pz - vz * 0.0 - (Dz - ez))
        vmax = self.max_correction_speed
        if vmax is not None:
            norm = _sqrt(fx * fx + fy * fy + fz * fz)
            if norm > vmax:
                scale = vmax / norm
                fx, fy, fz = fx * scale, fy * scale, fz * scale
        fx += v0[0] + a0[0] * tau
        fy += v0[1] + a0[1] * tau
        fz += v0[2] + a0[2] * tau
        if self.offset_feedforward and omega != 0.0:
            fx -= omega * Dy  # psi0_dot S R d: S = [[0, -1, 0], [1, 0, 0], [0, 0, 0]]
            fy += omega * Dx
        return (fx, fy, fz)


class ConsensusKernel:
    """The Heun step of a consensus generator without a predictor, compiled (agents.kernels):
    the neighbours' rows stay in one preallocated array (``set_neighbours`` when they change);
    ``step`` packs the step's other numbers into it and makes one compiled call."""

    def __init__(self, neighbours: int) -> None:
        self._allocate(neighbours)
        self._O = np.zeros(kn.O_SIZE)
        self._step = kn.compiled("_consensus_step")
        scratch = np.zeros(kn.Q_NBR)
        scratch[kn.Q_H] = 1.0
        self._step(scratch, np.zeros(kn.O_SIZE))  # compiled (or loaded) here: see TrackerKernel

    def _allocate(self, neighbours: int) -> None:
        self._capacity = max(neighbours, 1)
        old = getattr(self, "_Q", None)
        self._Q = np.zeros(kn.Q_NBR + kn.Q_ROW * self._capacity)
        if old is not None:  # the header stays (a fused step keeps its state there)
            self._Q[: kn.Q_NBR] = old[: kn.Q_NBR]
        self._buf = memoryview(self._Q).cast("B")

    def arrays(self) -> tuple:
        """(Q, O): the inputs (header and neighbour rows) and the outputs of the compiled step; Q
        is a new array after ``set_neighbours`` with more rows than it had room for."""
        return self._Q, self._O

    def set_neighbours(self, rows: list) -> None:
        """The neighbours' rows (a_ij, position, velocity, t, d_j0, heading, heading rate), in the
        order of the sum."""
        if len(rows) > self._capacity:
            self._allocate(len(rows))
        buf = self._buf
        off = 8 * kn.Q_NBR
        for row in rows:
            _pack_neighbour(buf, off, *row)
            off += 8 * kn.Q_ROW
        self._Q[kn.Q_N] = len(rows)

    def step(self, header: tuple) -> list[float]:
        """f0, f1, acceleration, eta(t_k + h) (12 floats) for the Q_N header values (agents.kernels)."""
        _pack_header(self._buf, 0, *header)
        self._step(self._Q, self._O)
        return self._O.tolist()


_pack_header = struct.Struct(f"{kn.Q_N}d").pack_into
_pack_neighbour = struct.Struct(f"{kn.Q_ROW}d").pack_into
pack_measurement = struct.Struct("10d").pack_into  # a Measurement into a kernel's input array
_pack_leader = struct.Struct(f"{kn.LI_ROW}d").pack_into


def load_trigger(F, trig) -> None:
    """The parameters of a periodic, static or dynamic trigger into F's trigger slots (agents.kernels
    F_TKIND ... F_ORIGIN; its state F_HASLAST ... F_CHIPREV untouched): at the start and after an
    event (the fused follower's and the fused leader's)."""
    F[kn.F_TKIND] = kn.TRIGGER_CODES[trig.type]
    F[kn.F_EVERY] = getattr(trig, "every", 0)
    F[kn.F_CHI] = getattr(trig, "chi", 0.0) if trig.type == "static" else 0.0
    if trig.type == "dynamic":
        F[kn.F_KCHI : kn.F_KCHI + 4] = (trig.k_chi0, trig.k_chi1, trig.k_chi2, trig.k_chi3)
        F[kn.F_CHIMIN], F[kn.F_CHIMAX], F[kn.F_ALPHA] = trig.chi_min, trig.chi_max, trig.alpha
        F[kn.F_FORM] = trig.form != "product"
    F[kn.F_SILENCE] = math.nan if trig.max_silence is None else trig.max_silence
    F[kn.F_ORIGIN] = trig.t_origin


def diagnostics_reader(D: np.ndarray):
    """``tuple(D.tolist())`` of a fused step's diagnostics array as one call: the doubles unpacked
    from the array's bytes (the same floats), without the list (the fused follower's and leader's)."""
    unpack, view = struct.Struct(f"={D.size}d").unpack_from, memoryview(D).cast("B")
    return lambda: unpack(view)


_NEW = tuple.__new__  # a NamedTuple from a tuple of its fields, without its Python __new__ (a hot path)


def fired_record(k: int, t: float, reason: int, d: Sequence[float]) -> TriggerRecord:
    """The TriggerRecord of a fused step that fired at step k: its reason code (agents.kernels
    REASONS), the error and threshold from the diagnostics ``d`` (the fused follower's and the
    fused leader's)."""
    return _NEW(TriggerRecord, (k, t, True, kn.REASONS[reason], d[7], d[8]))


def trigger_back(F, trig) -> None:
    """The trigger's state in F (last_k, last_t, count, chi) written back into the trigger."""
    if F[kn.F_HASLAST]:
        trig.last_k, trig.last_t = int(F[kn.F_LASTK]), float(F[kn.F_LASTT])
    trig.count = int(F[kn.F_COUNT])
    if trig.type == "dynamic" and F[kn.F_HASCHI]:
        trig.chi = float(F[kn.F_CHIPREV])


class FusedFollower:
    """A follower's step (the leader's messages taken, leader estimate, trigger, Heun step,
    tracker, diagnostics) as one compiled call (agents.kernels ``_follower_step``), the same
    operations as ``ConsensusGenerator.step`` + ``Tracker.step``, for a generator on the compiled
    kernel (no predictor), a periodic, static or dynamic trigger and a compiled tracker (``make``
    says None otherwise). The leader's messages are packed into an array that the step takes; the
    neighbours' go through ``ConsensusGenerator.receive`` (held as objects, their rows written into
    the kernel's array when they change, as the parameters after an event: ``load``). The
    generator's eta, velocity, psi0, own held value and leader message and the trigger's last_k,
    last_t, count and chi live in the arrays (the trigger's written back at each broadcast);
    ``hand_back`` writes all of them back, for the generator's own step (an inbox with a plan: a
    planned leader's estimate stays on the reference)."""

    def __init__(self, gen: ConsensusGenerator, trigger: Trigger, tracker) -> None:
        self.gen, self.trigger, self._tracker = gen, trigger, tracker
        self._T, self._C = tracker.arrays()
        self._inputs = memoryview(self._T[kn.T_I : kn.T_Z]).cast("B")
        self._step = kn.compiled("_follower_step")
        self._allocate(4)  # leader messages in one inbox (more: the array grows)
        self._n_leader = 0
        self._rows()
        # compiled (or loaded from the cache) here, on scratch copies: see agents.tracker_kernel.TrackerKernel
        scratch = self._Q.copy()
        scratch[kn.Q_H] = 1.0
        self._step(scratch, self._B.copy(), self._T.copy(), self._C, 0, 0, 0.0)
        self.reset()

    def _allocate(self, leader_rows: int) -> None:
        """B (agents.kernels ``B_*``) with room for ``leader_rows`` leader messages, its values kept."""
        old = getattr(self, "_B", None)
        self._leader_capacity = leader_rows
        self._B = B = np.zeros(kn.B_LI + kn.LI_ROW * leader_rows)
        if old is not None:
            B[: old.size] = old  # the leader messages packed so far too
        self._F, self.D = B[: kn.F_SIZE], B[kn.B_D : kn.B_O]  # D: the agent's diagnostics
        self.diagnostics = diagnostics_reader(self.D)
        self._leader_buf = memoryview(B[kn.B_LI :]).cast("B")

    @classmethod
    def make(cls, gen: ConsensusGenerator, trigger: Trigger, tracker) -> FusedFollower | None:
        """The fused step of these parts (tracker: its agents.tracker_kernel.TrackerKernel or None), or
        None where it does not cover them (class docstring)."""
        if gen._kernel is None or tracker is None or trigger.type not in kn.TRIGGER_CODES:
            return None
        return cls(gen, trigger, tracker)

    def reset(self) -> None:
        """After the generator's, the trigger's and the tracker's reset."""
        F = self._F
        F[:] = 0.0
        F[kn.F_TWO] = 2.0
        self._n_leader = 0
        self.started = False
        self.load()

    def load(self) -> None:
        """The parameters of the generator and of the trigger into the arrays (after an event)."""
        gen, trig, F = self.gen, self.trigger, self._F
        self._rows()
        Q = self._Q
        Q[kn.Q_D : kn.Q_D + 3] = gen.offsets[gen.name]
        vmax = gen.max_correction_speed
        Q[kn.Q_H : kn.Q_FF + 1] = (
            gen.h, gen.k_ij, gen.first_order, gen.own == "current",
            math.nan if vmax is None else vmax, gen.offset_feedforward,
        )  # fmt: skip
        F[kn.F_TIMEOUT], F[kn.F_KI0], F[kn.F_AI0] = gen.leader_timeout, gen.k_i0, gen.leader_weight
        F[kn.F_RELAY] = gen.relays_reference
        load_trigger(F, trig)

    def _rows(self) -> None:
        gen = self.gen
        if gen._rows_changed:
            gen.write_rows()
        self._Q = gen._kernel.arrays()[0]

    def receive(self, inbox) -> bool:
        """Take the inbox: the leader's messages into the kernel's array (the step takes them), the
        others by ``ConsensusGenerator.receive``; False, and nothing taken, when it holds a plan
        (then ``hand_back``: the generator's own step takes over)."""
        others = []
        n = 0
        for msg in inbox:
            role = msg.role
            if role == "leader":
                if n == self._leader_capacity:
                    self._allocate(2 * n)
                _pack_leader(
                    self._leader_buf, 8 * kn.LI_ROW * n, msg.step, msg.t, *msg.position,
                    *msg.velocity, msg.heading, *msg.acceleration,
                )  # fmt: skip
                n += 1
            elif role == "plan":
                return False
            else:
                others.append(msg)
        self._n_leader = n
        if others:
            gen = self.gen
            gen.receive(others)
            if gen._rows_changed:
                self._rows()
        return True

    def step(self, k: int, t: float, measurement) -> tuple[float, float, float, int]:
        """(tau_u, tau_q, tau_r, the trigger's reason code: agents.kernels.REASONS) at step k;
        the diagnostics in ``D``."""
        if not self.started:
            gen = self.gen
            if isinstance(gen.initial_reference, str):
                self._Q[kn.Q_ETA : kn.Q_ETA + 3] = measurement[:3]
            else:
                self._Q[kn.Q_ETA : kn.Q_ETA + 3] = gen.initial_reference
            self.started = True
        pack_measurement(self._inputs, 0, *measurement)
        out = self._step(self._Q, self._B, self._T, self._C, self._n_leader, k, t)
        self._n_leader = 0
        self._tracker.count_step()
        return out

    def broadcast(self, k: int, t: float, reason: int) -> tuple[ReferenceMessage, TriggerRecord]:
        """The message and the trigger record of a step that fired; the trigger's state written back."""
        gen, F, d = self.gen, self._F, self.diagnostics()
        psi0 = float(F[kn.F_PSI0])
        velocity = (d[3], d[4], d[5]) if gen.relays_reference else tuple(F[kn.F_V0 : kn.F_V0 + 3].tolist())
        message = reference_message(gen.name, k, t, (d[0], d[1], d[2]), velocity, psi0, "follower")
        self._trigger_back()
        return message, fired_record(k, t, reason, d)

    def _trigger_back(self) -> None:
        trigger_back(self._F, self.trigger)

    def eta(self) -> list[float] | None:
        """eta_ri(t_k + h) after the last step (None before the first)."""
        return self._Q[kn.Q_ETA : kn.Q_ETA + 3].tolist() if self.started else None

    def hand_back(self) -> None:
        """Every state the arrays hold written back into the generator and the trigger."""
        gen, F, Q = self.gen, self._F, self._Q
        self._trigger_back()
        if not self.started:
            return
        gen.eta = self.eta()
        gen.velocity = tuple(self.D[3:6].tolist())
        gen.psi0 = float(F[kn.F_PSI0])
        if F[kn.F_LHAS]:
            f = F.tolist()
            lp, la = kn.F_LP, kn.F_LA
            gen._leader = _Held(
                tuple(f[lp : lp + 3]), tuple(f[lp + 3 : lp + 6]), f[kn.F_LT], f[kn.F_LHEAD],
                int(f[kn.F_LSTEP]), 0.0, tuple(f[la : la + 3]),
            )  # fmt: skip
            gen._leader_rates = (tuple(f[kn.F_LACC : kn.F_LACC + 3]), f[kn.F_LOMEGA])
        if F[kn.F_HASOWN]:
            own = Q[kn.Q_OWN_P : kn.Q_OWN_T + 1].tolist()
            gen._own = _Held(
                tuple(own[:3]), tuple(own[3:6]), own[6], float(F[kn.F_OWNHEAD]), int(F[kn.F_OWNK])
            )
