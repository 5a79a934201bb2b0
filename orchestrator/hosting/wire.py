"""The wire contract between the orchestrator and its agent processes: key expressions and frames.

Key expressions, all under a key prefix (default ``auv-cosim``)::

    <prefix>/orchestrator/alive        liveliness token of the orchestrator
    <prefix>/agent/<name>/alive        liveliness token of one agent
    <prefix>/config/<name>             queryable (orchestrator): the agent's config as JSON
    <prefix>/agent/<name>/request      orchestrator -> agent: STEP / STOP / KILL frames
    <prefix>/agent/<name>/reply        agent -> orchestrator: REPLY / READY / ERROR / BYE frames
                                       (the orchestrator has one subscriber on <prefix>/agent/*/reply)

Wire format (one Zenoh sample per frame, the first byte is the frame kind). Floats are packed as
little-endian IEEE doubles so they cross bit for bit; the only JSON on the step path is the events
list, present only on steps where the schedule hands the agent an event.

Frames are plain bytes: this module needs no Zenoh session (and does not import zenoh).
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass
from typing import Any

from agents.messages import (
    MESSAGE_VERSION,
    AgentEvent,
    Command,
    Measurement,
    ReferenceMessage,
    StepReply,
    StepRequest,
)

DEFAULT_KEY_PREFIX = "auv-cosim"

WIRE_VERSION = 1

# Frame kinds (first byte of every sample on the request / reply keys).
STEP, STOP, KILL = 0x01, 0x02, 0x03
REPLY, READY, ERROR, BYE = 0x11, 0x12, 0x13, 0x14

_REQ_HEAD = struct.Struct("<BBqd10dHI")  # kind, version, k, t [s], measurement, n_inbox, events bytes
_REP_HEAD = struct.Struct("<BBq3dHH")  # kind, version, k, command, n_diagnostics, n_outbox
_LEN = struct.Struct("<H")
FRAME_K = struct.Struct("<q")
"""The step k of a STEP or REPLY frame, at byte offset 2: ``FRAME_K.unpack_from(frame, 2)[0]``."""
_MSG_HEAD = struct.Struct(ReferenceMessage.HEAD_FORMAT)  # the numeric head of a ReferenceMessage's wire form


# ---------------------------------------------------------------------------------------------
# Key expressions


@dataclass(frozen=True)
class Keys:
    """The key expressions of one run, under ``prefix``."""

    prefix: str = DEFAULT_KEY_PREFIX

    @property
    def orchestrator_alive(self) -> str:
        return f"{self.prefix}/orchestrator/alive"

    @property
    def agents_alive(self) -> str:
        return f"{self.prefix}/agent/*/alive"

    @property
    def replies(self) -> str:
        return f"{self.prefix}/agent/*/reply"

    @property
    def configs(self) -> str:
        return f"{self.prefix}/config/*"

    def agent_alive(self, name: str) -> str:
        return f"{self.prefix}/agent/{name}/alive"

    def config(self, name: str) -> str:
        return f"{self.prefix}/config/{name}"

    def request(self, name: str) -> str:
        return f"{self.prefix}/agent/{name}/request"

    def reply(self, name: str) -> str:
        return f"{self.prefix}/agent/{name}/reply"

    def name_from(self, key: str) -> str:
        """The vehicle name in ``<prefix>/agent/<name>/...`` or ``<prefix>/config/<name>``."""
        rest = key[len(self.prefix) + 1 :]
        return rest.split("/")[1]


def check_vehicle_name(name: str) -> str:
    """A vehicle name must be one Zenoh key chunk: no '/', '*', '$', '?', '#', not empty."""
    if not name or any(c in name for c in "/*$?#") or name != name.strip():
        raise ValueError(
            f"vehicle name {name!r} cannot be used in a Zenoh key expression "
            "(valid: a non-empty name without '/', '*', '$', '?', '#' or surrounding spaces)"
        )
    return name


# ---------------------------------------------------------------------------------------------
# Wire codec


def _check_version(version: int, what: str) -> None:
    if version != WIRE_VERSION:
        raise ValueError(f"{what} wire version {version} is not supported (expected {WIRE_VERSION})")


def _message_from(data: bytes, pos: int, n: int) -> ReferenceMessage:
    """``ReferenceMessage.from_wire(data[pos:pos + n])`` without the copy and the format parse."""
    version, step, t, px, py, pz, vx, vy, vz, heading = _MSG_HEAD.unpack_from(data, pos)
    if version != MESSAGE_VERSION:
        return ReferenceMessage.from_wire(bytes(data[pos : pos + n]))  # raises, naming the version
    role, source = str(data[pos + _MSG_HEAD.size : pos + n], "utf-8").split("\x00", 1)
    return ReferenceMessage(source, step, t, (px, py, pz), (vx, vy, vz), heading, role, version)


def _message_wire(msg: ReferenceMessage, cache: dict[int, bytes] | None) -> bytes:
    if cache is None:
        return msg.to_wire()
    wire = cache.get(id(msg))
    if wire is None:
        wire = cache[id(msg)] = msg.to_wire()
    return wire


def encode_step_request(req: StepRequest, wire_cache: dict[int, bytes] | None = None) -> bytes:
    """One STEP frame: k, t, the 10 measurement doubles, the inbox messages, the events (JSON).

    wire_cache: {id(message): its wire bytes}, shared by the requests of one step (a message
    delivered to several agents is serialised once); the caller keeps the messages alive meanwhile.
    """
    events = b""
    if req.events:
        events = json.dumps(
            [{"kind": e.kind, "data": e.data} for e in req.events], separators=(",", ":")
        ).encode()
    parts = [
        _REQ_HEAD.pack(
            STEP, WIRE_VERSION, req.k, req.t, *req.measurement.as_tuple(), len(req.inbox), len(events)
        )
    ]
    for msg in req.inbox:
        wire = _message_wire(msg, wire_cache)
        parts.append(_LEN.pack(len(wire)))
        parts.append(wire)
    parts.append(events)
    return b"".join(parts)


def decode_step_request(data: bytes) -> StepRequest:
    """The inverse of :func:`encode_step_request` (bit for bit)."""
    head = _REQ_HEAD.unpack_from(data, 0)
    kind, version, k, t = head[:4]
    if kind != STEP:
        raise ValueError(f"frame kind {kind:#x} is not a STEP request ({STEP:#x})")
    _check_version(version, "StepRequest")
    measurement = Measurement(*head[4:14])
    n_inbox, n_events = head[14], head[15]
    pos = _REQ_HEAD.size
    inbox = []
    for _ in range(n_inbox):
        (n,) = _LEN.unpack_from(data, pos)
        pos += 2
        inbox.append(_message_from(data, pos, n))
        pos += n
    events: tuple[AgentEvent, ...] = ()
    if n_events:
        events = tuple(
            AgentEvent(kind=e["kind"], data=e["data"]) for e in json.loads(bytes(data[pos : pos + n_events]))
        )
        pos += n_events
    if pos != len(data):
        raise ValueError(f"StepRequest frame has {len(data) - pos} trailing bytes (corrupt frame)")
    return StepRequest(k=k, t=t, measurement=measurement, inbox=tuple(inbox), events=events)


def encode_step_reply(rep: StepReply) -> bytes:
    """One REPLY frame: k, the command, the diagnostics (doubles), the outbox messages."""
    parts = [
        _REP_HEAD.pack(
            REPLY, WIRE_VERSION, rep.k, *rep.command.as_tuple(), len(rep.diagnostics), len(rep.outbox)
        )
    ]
    if rep.diagnostics:
        parts.append(struct.pack(f"<{len(rep.diagnostics)}d", *rep.diagnostics))
    for msg in rep.outbox:
        wire = msg.to_wire()
        parts.append(_LEN.pack(len(wire)))
        parts.append(wire)
    return b"".join(parts)


def decode_step_reply(data: bytes) -> StepReply:
    """The inverse of :func:`encode_step_reply` (bit for bit)."""
    kind, version, k, tau_u, tau_q, tau_r, n_diag, n_out = _REP_HEAD.unpack_from(data, 0)
    if kind != REPLY:
        raise ValueError(f"frame kind {kind:#x} is not a STEP reply ({REPLY:#x})")
    _check_version(version, "StepReply")
    pos = _REP_HEAD.size
    diagnostics: tuple[float, ...] = ()
    if n_diag:
        diagnostics = struct.unpack_from(f"<{n_diag}d", data, pos)
        pos += 8 * n_diag
    outbox = []
    for _ in range(n_out):
        (n,) = _LEN.unpack_from(data, pos)
        pos += 2
        outbox.append(_message_from(data, pos, n))
        pos += n
    if pos != len(data):
        raise ValueError(f"StepReply frame has {len(data) - pos} trailing bytes (corrupt frame)")
    return StepReply(
        k=k, command=Command(tau_u, tau_q, tau_r), outbox=tuple(outbox), diagnostics=tuple(diagnostics)
    )


def encode_control(kind: int, payload: dict | str | None = None) -> bytes:
    """A non-step frame: STOP / KILL (no payload), READY (JSON object), ERROR (text)."""
    if payload is None:
        return bytes((kind,))
    if isinstance(payload, str):
        return bytes((kind,)) + payload.encode()
    return bytes((kind,)) + json.dumps(payload).encode()


def decode_control(data: bytes) -> tuple[int, Any]:
    """(kind, payload) of a non-step frame; payload is a dict (READY), str (ERROR) or None."""
    kind = data[0]
    body = bytes(data[1:])
    if kind == READY:
        return kind, json.loads(body)
    if kind == ERROR:
        return kind, body.decode(errors="replace")
    return kind, None
