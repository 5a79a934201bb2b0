"""The canonical vehicle interface and the messages agents exchange.

Plain, versioned data. Everything here is transport-agnostic: the runtime serialises these to
bytes (``to_wire``/``from_wire``: little-endian IEEE doubles, so a float round-trips bit for bit).

The per-step messages (Measurement, Command, Reference, AgentEvent, StepRequest, StepReply) are
immutable ``NamedTuple`` classes: attribute access by field name as with a frozen dataclass, but a
tuple is several times cheaper to build than a frozen dataclass, whose ``__init__`` goes through
``object.__setattr__`` per field (a run of the paper's case 2 builds about 80,000 of each). Being
tuples, they also compare equal to a plain tuple of the same values: compare messages with messages.
ReferenceMessage, built only when a trigger fires, stays a frozen dataclass.
"""

from __future__ import annotations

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
    role: str = "follower"  # "leader" | "follower"
    version: int = MESSAGE_VERSION

    HEAD_FORMAT: ClassVar[str] = "<Bqd3d3dd"
    """The ``struct`` format of the numeric head of the wire form (little-endian): version, step, t,
    position, velocity, heading; the UTF-8 text of role, a NUL byte and source follows it."""

    def to_wire(self) -> bytes:
        head = struct.pack(
            self.HEAD_FORMAT, self.version, self.step, self.t, *self.position, *self.velocity, self.heading
        )
        tail = f"{self.role}\x00{self.source}".encode()
        return head + tail

    @classmethod
    def from_wire(cls, data: bytes) -> ReferenceMessage:
        n = struct.calcsize(cls.HEAD_FORMAT)
        version, step, t, px, py, pz, vx, vy, vz, heading = struct.unpack(cls.HEAD_FORMAT, data[:n])
        if version != MESSAGE_VERSION:
            raise ValueError(
                f"ReferenceMessage version {version} is not supported (expected {MESSAGE_VERSION})"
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
