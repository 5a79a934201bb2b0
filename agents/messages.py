"""The canonical vehicle interface and the messages agents exchange.

Plain, versioned data. Everything here is transport-agnostic: the runtime serialises these to
bytes (``to_wire``/``from_wire``: little-endian IEEE doubles, so a float round-trips bit for bit).

The per-step messages (Measurement, Command, Reference, AgentEvent, StepRequest, StepReply) are
immutable ``NamedTuple`` classes: attribute access by field name as with a frozen dataclass, but a
tuple is several times cheaper to build than a frozen dataclass, whose ``__init__`` goes through
``object.__setattr__`` per field (a run of the paper's case 2 builds about 80,000 of each). Being
tuples, they also compare equal to a plain tuple of the same values: compare messages with messages.
ReferenceMessage, built only when a trigger fires, stays a frozen dataclass.

Two wire forms of a ReferenceMessage (``version``): the full form (``MESSAGE_VERSION``, doubles: 81
bytes for the leader "L", 84 for a follower "F1") and the compact form (``COMPACT_VERSION``, fixed
point, sized for one acoustic modem frame). Compact messages are built by ``compact_sample`` and
``compact_plan``, which quantise every field on the grid of its wire resolution, so that
``from_wire(to_wire(m)) == m`` bit for bit: the sender keeps exactly what its receivers decode, and
an in-process run (no serialisation) and a run with agent processes (every message crosses Zenoh in
its wire form) see the same numbers.

Compact sample (a vehicle's reference; ``role`` "leader" or "follower"), little-endian:

    kind        u8     0x21 leader sample, 0x22 follower sample, 0x23 plan
    source      u8 length + UTF-8 name
    step        u32    communication step k of the send
    t           u32    time the value was taken, in units of TIME_RESOLUTION_S (1 ms)
    position    3 x i24  POSITION_RESOLUTION_M (1 cm): +-83.8 km
    velocity    3 x i16  VELOCITY_RESOLUTION_M_S (1 mm/s): +-32.8 m/s
    acceleration 3 x i8  ACCELERATION_RESOLUTION_M_S2 (5 mm/s^2): +-0.635 m/s^2
    heading     i16    HEADING_RESOLUTION_RAD (1 mrad), wrapped to [-pi, pi)

30 bytes plus the name: 32 bytes (one Micro-Modem PSK frame) for a name of up to 2 characters.
Values beyond a field's range are saturated to it (a saturated acceleration is what sender and
receivers both use, so it costs prediction accuracy, never agreement).

Compact plan (``role`` "plan"; the leader's path, agents/trajectory.py ``plan_message``): kind,
source, step as above, ``t`` the plan's time base (u32, 1 ms: the path is evaluated at t - t_base),
then ``plan``: a type code (u8) and the path parameters of that type (``PLAN_LAYOUTS``). A
figure-eight helix plan from "L" takes 30 bytes.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import ClassVar, NamedTuple

# Canonical names, in this order everywhere (measurement vector, interface maps, CSV columns).
MEASUREMENT_NAMES: tuple[str, ...] = ("x", "y", "z", "theta", "psi", "u", "v", "w", "q", "r")
"""x, y, z [m] earth-fixed (z positive down); theta, psi [rad]; u, v, w [m/s]; q, r [rad/s]."""
COMMAND_NAMES: tuple[str, ...] = ("tau_u", "tau_q", "tau_r")
"""tau_u [N], tau_q [N m], tau_r [N m]."""
DISTURBANCE_NAMES: tuple[str, ...] = ("tau_d1", "tau_d2", "tau_d3", "tau_d4", "tau_d5")
"""tau_d1..tau_d3 [N] (surge, sway, heave), tau_d4, tau_d5 [N m] (pitch, yaw)."""

MESSAGE_VERSION = 1
COMPACT_VERSION = 2
"""``ReferenceMessage.version`` of the compact form (module docstring)."""

POSITION_RESOLUTION_M = 0.01
VELOCITY_RESOLUTION_M_S = 0.001
ACCELERATION_RESOLUTION_M_S2 = 0.005
HEADING_RESOLUTION_RAD = 0.001
TIME_RESOLUTION_S = 0.001
OMEGA_RESOLUTION_RAD_S = 1e-9

_KIND_OF_ROLE = {"leader": 0x21, "follower": 0x22, "plan": 0x23}
_ROLE_OF_KIND = {v: k for k, v in _KIND_OF_ROLE.items()}

PLAN_LAYOUTS: dict[int, tuple[str, tuple[tuple[str, float, int], ...]]] = {
    1: (
        "figure8_helix",
        (
            ("amplitude", POSITION_RESOLUTION_M, 3),
            ("omega", OMEGA_RESOLUTION_RAD_S, 4),
            ("dive_rate", VELOCITY_RESOLUTION_M_S, 2),
            ("origin_x", POSITION_RESOLUTION_M, 3),
            ("origin_y", POSITION_RESOLUTION_M, 3),
            ("origin_z", POSITION_RESOLUTION_M, 3),
        ),
    ),
    2: (
        "line",
        (
            ("velocity_x", VELOCITY_RESOLUTION_M_S, 2),
            ("velocity_y", VELOCITY_RESOLUTION_M_S, 2),
            ("velocity_z", VELOCITY_RESOLUTION_M_S, 2),
            ("origin_x", POSITION_RESOLUTION_M, 3),
            ("origin_y", POSITION_RESOLUTION_M, 3),
            ("origin_z", POSITION_RESOLUTION_M, 3),
        ),
    ),
    3: (
        "helix",
        (
            ("radius", POSITION_RESOLUTION_M, 3),
            ("omega", OMEGA_RESOLUTION_RAD_S, 4),
            ("dive_rate", VELOCITY_RESOLUTION_M_S, 2),
            ("origin_x", POSITION_RESOLUTION_M, 3),
            ("origin_y", POSITION_RESOLUTION_M, 3),
            ("origin_z", POSITION_RESOLUTION_M, 3),
        ),
    ),
}
"""Plan type code -> (trajectory type, ((parameter, resolution, bytes of its signed integer), ...))."""


def fixed_point(value: float, resolution: float, nbytes: int, what: str = "value") -> int:
    """round(value / resolution), saturated to a signed integer of ``nbytes`` bytes; ValueError for
    a non-finite value (naming ``what``)."""
    if not math.isfinite(value):
        raise ValueError(f"compact message: {what} = {value!r} is not finite")
    top = (1 << (8 * nbytes - 1)) - 1
    return max(-top, min(top, round(value / resolution)))


def quantise(value: float, resolution: float, nbytes: int, what: str = "value") -> float:
    """The value as the compact wire carries it: ``fixed_point(...) * resolution``."""
    return fixed_point(value, resolution, nbytes, what) * resolution


def _wrap_angle(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _time_ticks(t: float) -> int:
    ticks = round(t / TIME_RESOLUTION_S)
    if not 0 <= ticks < 1 << 32:
        raise ValueError(f"compact message: t = {t!r} s is outside [0, {(1 << 32) * TIME_RESOLUTION_S:g}) s")
    return ticks


class Measurement(NamedTuple):
    """What a controller sees of its vehicle at one communication step (canonical units)."""

    x: float
    y: float
    z: float
    theta: float
    psi: float
    u: float
    v: float
    w: float
    q: float
    r: float

    @classmethod
    def from_sequence(cls, values) -> Measurement:
        return cls(*(float(v) for v in values))

    def as_tuple(self) -> tuple[float, ...]:
        return tuple(self)


class Command(NamedTuple):
    """Actuator command, held constant over one communication step (zero-order hold)."""

    tau_u: float = 0.0
    tau_q: float = 0.0
    tau_r: float = 0.0

    def as_tuple(self) -> tuple[float, float, float]:
        return (self.tau_u, self.tau_q, self.tau_r)


ZERO_COMMAND = Command()


@dataclass(frozen=True, slots=True)
class ReferenceMessage:
    """What a vehicle broadcasts to its neighbours when its trigger fires.

    For the leader: its desired reference eta_0 (position, velocity, heading of the reference path).
    For a follower: its virtual reference eta_ri taken at ``t`` (the value neighbours hold until the
    next broadcast, Eq. 36-39).
    """

    source: str
    step: int  # communication step k at which it was taken and sent
    t: float  # time it was taken [s]
    position: tuple[float, float, float]  # [m]
    velocity: tuple[float, float, float]  # [m/s]
    heading: float = 0.0  # psi of the reference path [rad], for the leader's R_i0
    role: str = "follower"  # "leader" | "follower" | "plan" (compact form only)
    version: int = MESSAGE_VERSION
    acceleration: tuple[float, float, float] = (0.0, 0.0, 0.0)  # [m/s^2], compact form only
    plan: tuple[float, ...] = ()  # (type code, parameters...) of a plan message (module docstring)

    HEAD_FORMAT: ClassVar[str] = "<Bqd3d3dd"
    """The ``struct`` format of the numeric head of the wire form (little-endian): version, step, t,
    position, velocity, heading; the UTF-8 text of role, a NUL byte and source follows it."""

    def to_wire(self) -> bytes:
        if self.version == COMPACT_VERSION:
            return _compact_wire(self)
        head = struct.pack(
            self.HEAD_FORMAT, self.version, self.step, self.t, *self.position, *self.velocity, self.heading
        )
        tail = f"{self.role}\x00{self.source}".encode()
        return head + tail

    @classmethod
    def from_wire(cls, data: bytes) -> ReferenceMessage:
        if data and data[0] in _ROLE_OF_KIND:
            return _compact_from(bytes(data))
        n = struct.calcsize(cls.HEAD_FORMAT)
        version, step, t, px, py, pz, vx, vy, vz, heading = struct.unpack(cls.HEAD_FORMAT, data[:n])
        if version != MESSAGE_VERSION:
            raise ValueError(
                f"ReferenceMessage version {version} is not supported (expected {MESSAGE_VERSION} "
                f"or a compact kind {', '.join(hex(k) for k in _ROLE_OF_KIND)})"
            )
        role, source = data[n:].decode().split("\x00", 1)
        return cls(
            source=source,
            step=step,
            t=t,
            position=(px, py, pz),
            velocity=(vx, vy, vz),
            heading=heading,
            role=role,
            version=version,
        )


# ReferenceMessage(...) of the full form without its frozen dataclass's __init__ (which sets each
# field through object.__setattr__: twice the time), for the frames' decoders: its slots set directly
_object_new = object.__new__
_set_source, _set_step, _set_t = (
    ReferenceMessage.source.__set__,
    ReferenceMessage.step.__set__,
    ReferenceMessage.t.__set__,
)
_set_position, _set_velocity = ReferenceMessage.position.__set__, ReferenceMessage.velocity.__set__
_set_heading, _set_role = ReferenceMessage.heading.__set__, ReferenceMessage.role.__set__
_set_version, _set_plan = ReferenceMessage.version.__set__, ReferenceMessage.plan.__set__
_set_acceleration = ReferenceMessage.acceleration.__set__
_NO_ACCELERATION = (0.0, 0.0, 0.0)


def reference_message(
    source: str,
    step: int,
    t: float,
    position: tuple[float, float, float],
    velocity: tuple[float, float, float],
    heading: float,
    role: str,
    version: int = MESSAGE_VERSION,
) -> ReferenceMessage:
    """``ReferenceMessage(source, step, t, position, velocity, heading, role, version)`` (the
    acceleration and plan at their defaults), equal to it field for field, built faster."""
    msg = _object_new(ReferenceMessage)
    _set_source(msg, source)
    _set_step(msg, step)
    _set_t(msg, t)
    _set_position(msg, position)
    _set_velocity(msg, velocity)
    _set_heading(msg, heading)
    _set_role(msg, role)
    _set_version(msg, version)
    _set_acceleration(msg, _NO_ACCELERATION)
    _set_plan(msg, ())
    return msg


_SAMPLE = struct.Struct("<II")  # step, t ticks
_VEL = struct.Struct("<3h")
_ACC = struct.Struct("<3b")
_HEADING = struct.Struct("<h")


def _int_bytes(q: int, nbytes: int) -> bytes:
    return q.to_bytes(nbytes, "little", signed=True)


def compact_sample(
    source: str,
    step: int,
    t: float,
    position,
    velocity,
    acceleration=(0.0, 0.0, 0.0),
    heading: float = 0.0,
    role: str = "follower",
) -> ReferenceMessage:
    """A compact sample message (module docstring), every field on its wire grid."""
    if role not in ("leader", "follower"):
        raise ValueError(f"compact_sample: role = {role!r} is not valid; valid: leader, follower")
    if not 0 <= step < 1 << 32:
        raise ValueError(f"compact message: step = {step!r} is outside [0, 2^32)")
    return ReferenceMessage(
        source=source,
        step=step,
        t=_time_ticks(t) * TIME_RESOLUTION_S,
        position=tuple(quantise(v, POSITION_RESOLUTION_M, 3, "position") for v in position),
        velocity=tuple(quantise(v, VELOCITY_RESOLUTION_M_S, 2, "velocity") for v in velocity),
        heading=quantise(_wrap_angle(heading), HEADING_RESOLUTION_RAD, 2, "heading"),
        role=role,
        version=COMPACT_VERSION,
        acceleration=tuple(
            quantise(v, ACCELERATION_RESOLUTION_M_S2, 1, "acceleration") for v in acceleration
        ),
    )


def compact_plan(source: str, step: int, time_base: float, code: int, params) -> ReferenceMessage:
    """A compact plan message: trajectory type ``code`` of PLAN_LAYOUTS with its parameters in the
    layout's order, on their wire grids; ``time_base`` [s] travels in ``t``."""
    if code not in PLAN_LAYOUTS:
        raise ValueError(f"compact_plan: type code {code!r} is not valid; valid: {sorted(PLAN_LAYOUTS)}")
    layout = PLAN_LAYOUTS[code][1]
    params = tuple(params)
    if len(params) != len(layout):
        raise ValueError(
            f"compact_plan: {len(params)} parameters for a {PLAN_LAYOUTS[code][0]} plan; need {len(layout)}"
        )
    if not 0 <= step < 1 << 32:
        raise ValueError(f"compact message: step = {step!r} is outside [0, 2^32)")
    q = tuple(quantise(v, res, nb, name) for v, (name, res, nb) in zip(params, layout, strict=True))
    return ReferenceMessage(
        source=source,
        step=step,
        t=_time_ticks(time_base) * TIME_RESOLUTION_S,
        position=(0.0, 0.0, 0.0),
        velocity=(0.0, 0.0, 0.0),
        role="plan",
        version=COMPACT_VERSION,
        plan=(float(code), *q),
    )


def _compact_wire(m: ReferenceMessage) -> bytes:
    name = m.source.encode()
    kind = _KIND_OF_ROLE.get(m.role)
    if kind is None or len(name) > 255:
        raise ValueError(f"compact message: role {m.role!r} / source {m.source!r} cannot be encoded")
    parts = [bytes((kind, len(name))), name, _SAMPLE.pack(m.step, _time_ticks(m.t))]
    if m.role == "plan":
        code = int(m.plan[0])
        parts.append(bytes((code,)))
        for v, (name_, res, nb) in zip(m.plan[1:], PLAN_LAYOUTS[code][1], strict=True):
            parts.append(_int_bytes(fixed_point(v, res, nb, name_), nb))
        return b"".join(parts)
    for v in m.position:
        parts.append(_int_bytes(fixed_point(v, POSITION_RESOLUTION_M, 3, "position"), 3))
    parts.append(_VEL.pack(*(fixed_point(v, VELOCITY_RESOLUTION_M_S, 2, "velocity") for v in m.velocity)))
    parts.append(
        _ACC.pack(*(fixed_point(v, ACCELERATION_RESOLUTION_M_S2, 1, "acceleration") for v in m.acceleration))
    )
    parts.append(_HEADING.pack(fixed_point(m.heading, HEADING_RESOLUTION_RAD, 2, "heading")))
    return b"".join(parts)


def _compact_from(data: bytes) -> ReferenceMessage:
    role = _ROLE_OF_KIND[data[0]]
    n = data[1]
    source = data[2 : 2 + n].decode()
    pos = 2 + n
    step, ticks = _SAMPLE.unpack_from(data, pos)
    pos += _SAMPLE.size
    t = ticks * TIME_RESOLUTION_S
    if role == "plan":
        code = data[pos]
        pos += 1
        params = []
        for _name, res, nb in PLAN_LAYOUTS[code][1]:
            params.append(int.from_bytes(data[pos : pos + nb], "little", signed=True) * res)
            pos += nb
        end = pos
        msg = ReferenceMessage(
            source,
            step,
            t,
            (0.0, 0.0, 0.0),
            (0.0, 0.0, 0.0),
            0.0,
            role,
            COMPACT_VERSION,
            plan=(float(code), *params),
        )
    else:
        p = tuple(
            int.from_bytes(data[pos + 3 * i : pos + 3 * i + 3], "little", signed=True) * POSITION_RESOLUTION_M
            for i in range(3)
        )
        pos += 9
        v = tuple(q * VELOCITY_RESOLUTION_M_S for q in _VEL.unpack_from(data, pos))
        a = tuple(q * ACCELERATION_RESOLUTION_M_S2 for q in _ACC.unpack_from(data, pos + _VEL.size))
        (hq,) = _HEADING.unpack_from(data, pos + _VEL.size + _ACC.size)
        end = pos + _VEL.size + _ACC.size + _HEADING.size
        msg = ReferenceMessage(source, step, t, p, v, hq * HEADING_RESOLUTION_RAD, role, COMPACT_VERSION, a)
    if end != len(data):
        raise ValueError(f"compact message from {source!r}: {len(data) - end} trailing bytes (corrupt)")
    return msg


class Reference(NamedTuple):
    """A reference point for the tracking layer: earth-frame position and its derivatives."""

    position: tuple[float, float, float]  # [m]
    velocity: tuple[float, float, float]  # [m/s]
    acceleration: tuple[float, float, float] = (0.0, 0.0, 0.0)  # [m/s^2]


class AgentEvent(NamedTuple):
    """A scheduled event, handed to an agent with its step request and applied before that step.

    kind: "formation" (data: {"offsets": {vehicle: [dx, dy, dz]}}), "topology"
    (data: {"neighbours": {vehicle: weight}, "leader_weight": w}), "set_parameter"
    (data: {"key": dotted.key, "value": number}).
    """

    kind: str
    data: dict


class StepRequest(NamedTuple):
    """Orchestrator -> agent at step k: the measurement, the delivered inbox, the events."""

    k: int
    t: float
    measurement: Measurement
    inbox: tuple[ReferenceMessage, ...] = ()
    events: tuple[AgentEvent, ...] = ()


class StepReply(NamedTuple):
    """Agent -> orchestrator at step k: the command, the outbox, and named diagnostics."""

    k: int
    command: Command
    outbox: tuple[ReferenceMessage, ...] = ()
    diagnostics: tuple[float, ...] = ()  # values in the order of Agent.diagnostic_names
