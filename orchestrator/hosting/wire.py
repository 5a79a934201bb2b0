"""The wire contract between the orchestrator and its agent processes: key expressions and frames.

An agent process hosts a *group* of one or more vehicles' agents; the group's id (gid) is the name of
its first vehicle. Key expressions, all under a key prefix (default ``auv-cosim``)::

    <prefix>/orchestrator/alive        liveliness token of the orchestrator
    <prefix>/agent/<name>/alive        liveliness token of one hosted vehicle (one per vehicle)
    <prefix>/config/<name>             queryable (orchestrator): a vehicle's config as JSON
    <prefix>/group/<gid>/request       orchestrator -> group: GROUP_STEP / STOP / KILL frames
    <prefix>/group/<gid>/reply         group -> orchestrator: GROUP_REPLY / READY / START_ERROR / BYE
                                       (the orchestrator has one subscriber on <prefix>/group/*/reply)

Wire format (one Zenoh sample per frame, the first byte is the frame kind). Per step, one
GROUP_STEP frame goes to each group and one GROUP_REPLY frame comes back: a head (kind, version, k,
the number of entries) and one entry per vehicle (its index in the group, the length, and that
vehicle's STEP sub-frame, resp. its REPLY or ERROR sub-frame). Floats are packed as little-endian
IEEE doubles so they cross bit for bit; the only JSON on the step path is the events list, present
only on steps where the schedule hands an agent an event.

Every decoder here is total: whatever the bytes (short, truncated, an entry out of range, an
unknown version or kind, bad JSON, too big), it returns a frame or raises :class:`FrameError` naming
what is wrong; never another exception. The receivers drop such a frame, count it and log it once.

Frames are plain bytes: this module needs no Zenoh session (and does not import zenoh).
"""

from __future__ import annotations

import json
import struct
from collections.abc import Sequence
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
    reference_message,
)

DEFAULT_KEY_PREFIX = "auv-cosim"

WIRE_VERSION = 2
MAX_FRAME_BYTES = 16 * 1024 * 1024
"""The largest frame a receiver decodes [bytes]; a bigger one is refused unread."""
MAX_CONTROL_JSON = 1024 * 1024
"""The largest JSON body of a READY / START_ERROR frame [bytes]."""


class FrameError(ValueError):
    """A received frame that does not decode: the message names why."""


# Frame kinds (first byte of every sample on the request / reply keys, and of every sub-frame).
STEP, STOP, KILL, GROUP_STEP = 0x01, 0x02, 0x03, 0x04
REPLY, READY, ERROR, BYE, GROUP_REPLY, START_ERROR = 0x11, 0x12, 0x13, 0x14, 0x15, 0x16

_REQ_HEAD = struct.Struct("<BBqd10dHI")  # kind, version, k, t [s], measurement, n_inbox, events bytes
_REP_HEAD = struct.Struct("<BBq3dHH")  # kind, version, k, command, n_diagnostics, n_outbox
_LEN = struct.Struct("<H")
_REQ_HEAD_FROM, _REQ_HEAD_SIZE, _REQ_HEAD_PACK = _REQ_HEAD.unpack_from, _REQ_HEAD.size, _REQ_HEAD.pack
_REP_HEAD_FROM, _REP_HEAD_SIZE = _REP_HEAD.unpack_from, _REP_HEAD.size
_LEN_FROM, _LEN_PACK = _LEN.unpack_from, _LEN.pack
_tuple_new = tuple.__new__  # a NamedTuple built from a slice of an unpacked head, without *args
FRAME_K = struct.Struct("<q")
"""The step k of a (GROUP_)STEP or (GROUP_)REPLY frame, at byte offset 2:
``FRAME_K.unpack_from(frame, 2)[0]``."""
GROUP_HEAD = struct.Struct("<BBqH")  # kind, version, k, number of entries
GROUP_ENTRY = struct.Struct("<HI")  # the vehicle's index in its group, the sub-frame's length
_GROUP_HEAD_FROM, _GROUP_HEAD_SIZE = GROUP_HEAD.unpack_from, GROUP_HEAD.size
_GROUP_ENTRY_FROM, _GROUP_ENTRY_SIZE = GROUP_ENTRY.unpack_from, GROUP_ENTRY.size
_GROUP_HEAD_PACK, _GROUP_ENTRY_PACK = GROUP_HEAD.pack, GROUP_ENTRY.pack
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
        return f"{self.prefix}/group/*/reply"

    @property
    def configs(self) -> str:
        return f"{self.prefix}/config/*"

    def agent_alive(self, name: str) -> str:
        return f"{self.prefix}/agent/{name}/alive"

    def config(self, name: str) -> str:
        return f"{self.prefix}/config/{name}"

    def request(self, gid: str) -> str:
        return f"{self.prefix}/group/{gid}/request"

    def reply(self, gid: str) -> str:
        return f"{self.prefix}/group/{gid}/reply"

    def name_from(self, key: str) -> str:
        """The name in ``<prefix>/agent/<name>/...``, ``<prefix>/group/<gid>/...`` or
        ``<prefix>/config/<name>``."""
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


def check_key_prefix(prefix: str) -> str:
    """A key prefix: one or more '/'-separated chunks, none empty or holding '*', '$', '?', '#'."""
    chunks = prefix.split("/")
    if not prefix or any(not c or any(x in c for x in "*$?#") or c != c.strip() for c in chunks):
        raise ValueError(
            f"key prefix {prefix!r} is not valid (valid: chunks separated by '/', none empty, without "
            "'*', '$', '?', '#' or surrounding spaces, e.g. auv-cosim/lab-run-3)"
        )
    return prefix


# ---------------------------------------------------------------------------------------------
# Wire codec


_DOUBLES: dict[int, struct.Struct] = {}


def _doubles(n: int) -> struct.Struct:
    """The Struct of n little-endian doubles (a vehicle's diagnostics), built once per n."""
    codec = _DOUBLES.get(n)
    if codec is None:
        codec = _DOUBLES[n] = struct.Struct(f"<{n}d")
    return codec


def _check_version(version: int, what: str) -> None:
    if version != WIRE_VERSION:
        raise ValueError(f"{what} wire version {version} is not supported (expected {WIRE_VERSION})")


def _message_from(data: bytes, pos: int, n: int) -> ReferenceMessage:
    """``ReferenceMessage.from_wire(data[pos:pos + n])`` without the copy and the format parse (the
    full form; a compact message, whose first byte is not MESSAGE_VERSION, goes through from_wire)."""
    if data[pos] != MESSAGE_VERSION:
        return ReferenceMessage.from_wire(bytes(data[pos : pos + n]))  # compact, or raises naming the version
    version, step, t, px, py, pz, vx, vy, vz, heading = _MSG_HEAD.unpack_from(data, pos)
    role, source = str(data[pos + _MSG_HEAD.size : pos + n], "utf-8").split("\x00", 1)
    return reference_message(source, step, t, (px, py, pz), (vx, vy, vz), heading, role, version)


def encode_step_request(req: StepRequest, wire_cache: dict[int, bytes] | None = None) -> bytes:
    """One STEP frame: k, t, the 10 measurement doubles, the inbox messages, the events (JSON).

    wire_cache: {id(message): its wire bytes}, shared by the requests of one step (a message
    delivered to several agents is serialised once); the caller keeps the messages alive meanwhile.
    """
    k, t, measurement, inbox, events = req
    body = b""
    if events:
        body = json.dumps([{"kind": e.kind, "data": e.data} for e in events], separators=(",", ":")).encode()
    head = _REQ_HEAD_PACK(STEP, WIRE_VERSION, k, t, *measurement, len(inbox), len(body))
    if not inbox:
        return head + body if body else head
    parts = [head]
    for msg in inbox:
        if wire_cache is None:
            wire = msg.to_wire()
        else:
            wire = wire_cache.get(id(msg))
            if wire is None:
                wire = wire_cache[id(msg)] = msg.to_wire()
        parts.append(_LEN_PACK(len(wire)))
        parts.append(wire)
    parts.append(body)
    return b"".join(parts)


def decode_step_request(
    data: bytes, start: int = 0, end: int | None = None, messages: dict[bytes, ReferenceMessage] | None = None
) -> StepRequest:
    """The inverse of :func:`encode_step_request` (bit for bit), of the frame ``data[start:end]``;
    FrameError if it does not decode.

    messages: {wire bytes: decoded message}, shared by the sub-frames of one group frame, so that a
    message delivered to several vehicles of the group (the leader's, every step) is decoded once
    and its vehicles get the same immutable object, as in-process."""
    try:
        return _decode_step_request(data, start, len(data) if end is None else end, messages)
    except FrameError:
        raise
    except _DECODE_ERRORS as exc:
        raise _request_error(exc) from None


_DECODE_ERRORS = (struct.error, IndexError, ValueError, TypeError, KeyError, AttributeError, RecursionError)
"""What a sub-frame's decoder may raise on bad bytes (turned into a FrameError naming it; RecursionError:
JSON nested deeper than the parser's stack)."""


def _request_error(exc: Exception) -> FrameError:
    if isinstance(exc, FrameError):
        return exc
    return FrameError(f"StepRequest frame does not decode: {type(exc).__name__}: {exc}")


def _decode_step_request(
    data: bytes, start: int, end: int, messages: dict[bytes, ReferenceMessage] | None
) -> StepRequest:
    if end - start < _REQ_HEAD_SIZE:
        raise FrameError(
            f"StepRequest frame of {end - start} bytes is shorter than its head ({_REQ_HEAD_SIZE})"
        )
    head = _REQ_HEAD_FROM(data, start)
    if head[0] != STEP:
        raise ValueError(f"frame kind {head[0]:#x} is not a STEP request ({STEP:#x})")
    if head[1] != WIRE_VERSION:
        _check_version(head[1], "StepRequest")
    n_inbox, n_events = head[14], head[15]
    pos = start + _REQ_HEAD_SIZE
    inbox = []
    for _ in range(n_inbox):
        (n,) = _LEN_FROM(data, pos)
        pos += 2
        if pos + n > end:
            raise FrameError("StepRequest frame: an inbox message runs past the end of the frame")
        if messages is None:
            inbox.append(_message_from(data, pos, n))
        else:
            wire = data[pos : pos + n]
            msg = messages.get(wire)
            if msg is None:
                msg = messages[wire] = _message_from(data, pos, n)
            inbox.append(msg)
        pos += n
    events: tuple[AgentEvent, ...] = ()
    if n_events:
        if pos + n_events > end:
            raise FrameError("StepRequest frame: the events run past the end of the frame")
        events = tuple(
            AgentEvent(kind=str(e["kind"]), data=e["data"])
            for e in json.loads(bytes(data[pos : pos + n_events]))
        )
        pos += n_events
    if pos != end:
        raise ValueError(f"StepRequest frame has {end - pos} trailing bytes (corrupt frame)")
    return _tuple_new(
        StepRequest, (head[2], head[3], _tuple_new(Measurement, head[4:14]), tuple(inbox), events)
    )


def encode_step_reply(rep: StepReply) -> bytes:
    """One REPLY frame: k, the command, the diagnostics (doubles), the outbox messages."""
    return encode_reply(rep.k, rep.command, rep.diagnostics, rep.outbox)


_REPLY_CODECS: dict[int, Any] = {}


def _reply_pack(n: int):
    """The pack of a REPLY head and its n diagnostics in one Struct (the same bytes as the head's
    pack followed by the doubles': little-endian, no padding), built once per n."""
    pack = _REPLY_CODECS.get(n)
    if pack is None:
        pack = _REPLY_CODECS[n] = struct.Struct(_REP_HEAD.format + f"{n}d").pack
    return pack


def encode_reply(k: int, command: Sequence[float], diagnostics: Sequence[float], outbox=()) -> bytes:
    """:func:`encode_step_reply` of the parts of a StepReply (an agent's own return values: the
    command as any 3 floats, the diagnostics as any sequence of floats), without building one."""
    n = len(diagnostics)
    tau_u, tau_q, tau_r = command
    head = _reply_pack(n)(REPLY, WIRE_VERSION, k, tau_u, tau_q, tau_r, n, len(outbox), *diagnostics)
    if not outbox:
        return head
    parts = [head]
    for msg in outbox:
        wire = msg.to_wire()
        parts.append(_LEN_PACK(len(wire)))
        parts.append(wire)
    return b"".join(parts)


_REPLY_GROUPS: dict[tuple[int, ...], Any] = {}
_REPLY_GROUP_CODECS = 256  # shapes kept (more: the cache starts over)


def encode_reply_group(k: int, entries: Sequence[tuple[int, Any]]) -> bytes:
    """A GROUP_REPLY frame for step k from (index in the group, entry) pairs, an entry being an
    agent's ``(k, command, diagnostics, outbox)`` (as :func:`encode_reply` takes them) or the
    bytes of a sub-frame (an ERROR): the same bytes as :func:`encode_group` of the encoded
    entries, packed in one ``struct`` call (a Struct per shape of frame, built once). Raises what
    encode_reply raises for any entry (a command or diagnostic that is not a float)."""
    args: list[Any] = [GROUP_REPLY, WIRE_VERSION, k, len(entries)]
    shape: list[int] = []
    for index, entry in entries:
        if entry.__class__ is bytes:
            shape += (-1, len(entry))
            args += (index, len(entry), entry)
            continue
        k_i, command, diagnostics, outbox = entry
        n = len(diagnostics)
        tau_u, tau_q, tau_r = command
        m = len(outbox)
        shape += (n, m)
        head = len(args) + 1  # where the entry's size goes, once the outbox is counted
        args += (index, _REP_HEAD_SIZE + 8 * n, REPLY, WIRE_VERSION, k_i, tau_u, tau_q, tau_r, n, m)
        args.extend(diagnostics)  # (+= would be numpy's add for an array)
        for msg in outbox:
            wire = msg.to_wire()
            length = len(wire)
            shape.append(length)
            args += (length, wire)
            args[head] += 2 + length
    key = tuple(shape)
    pack = _REPLY_GROUPS.get(key)
    if pack is None:
        if len(_REPLY_GROUPS) >= _REPLY_GROUP_CODECS:
            _REPLY_GROUPS.clear()
        pack = _REPLY_GROUPS[key] = struct.Struct(_reply_group_format(key)).pack
    return pack(*args)


def _reply_group_format(shape: tuple[int, ...]) -> str:
    """The struct format of a GROUP_REPLY frame of this shape (encode_reply_group)."""
    parts, i = [GROUP_HEAD.format], 0
    while i < len(shape):
        if shape[i] < 0:  # a sub-frame's bytes
            parts.append(f"{GROUP_ENTRY.format[1:]}{shape[i + 1]}s")
            i += 2
            continue
        n, m = shape[i], shape[i + 1]
        parts.append(f"{GROUP_ENTRY.format[1:]}{_REP_HEAD.format[1:]}{n}d")
        parts.extend(f"H{length}s" for length in shape[i + 2 : i + 2 + m])
        i += 2 + m
    return "".join(parts)


def decode_step_reply(data: bytes, start: int = 0, end: int | None = None) -> StepReply:
    """The inverse of :func:`encode_step_reply` (bit for bit), of the frame ``data[start:end]``;
    FrameError if it does not decode."""
    try:
        return _decode_step_reply(data, start, len(data) if end is None else end)
    except FrameError:
        raise
    except _DECODE_ERRORS as exc:
        raise _reply_error(exc) from None


def _decode_step_reply(data: bytes, start: int, end: int) -> StepReply:
    if end - start < _REP_HEAD_SIZE:
        raise FrameError(
            f"StepReply frame of {end - start} bytes is shorter than its head ({_REP_HEAD_SIZE})"
        )
    kind, version, k, tau_u, tau_q, tau_r, n_diag, n_out = _REP_HEAD_FROM(data, start)
    if kind != REPLY:
        raise ValueError(f"frame kind {kind:#x} is not a STEP reply ({REPLY:#x})")
    if version != WIRE_VERSION:
        _check_version(version, "StepReply")
    pos = start + _REP_HEAD_SIZE
    diagnostics: tuple[float, ...] = ()
    if n_diag:
        if pos + 8 * n_diag > end:
            raise FrameError(f"StepReply frame: {n_diag} diagnostics run past the end of the frame")
        diagnostics = _doubles(n_diag).unpack_from(data, pos)
        pos += 8 * n_diag
    outbox = []
    for _ in range(n_out):
        (n,) = _LEN_FROM(data, pos)
        pos += 2
        if pos + n > end:
            raise FrameError("StepReply frame: an outbox message runs past the end of the frame")
        outbox.append(_message_from(data, pos, n))
        pos += n
    if pos != end:
        raise ValueError(f"StepReply frame has {end - pos} trailing bytes (corrupt frame)")
    return _tuple_new(StepReply, (k, _tuple_new(Command, (tau_u, tau_q, tau_r)), tuple(outbox), diagnostics))


def encode_group(kind: int, k: int, subs: Sequence[tuple[int, bytes]]) -> bytes:
    """A GROUP_STEP or GROUP_REPLY frame for step k from (index in the group, sub-frame) pairs."""
    parts = [_GROUP_HEAD_PACK(kind, WIRE_VERSION, k, len(subs))]
    for index, sub in subs:
        parts.append(_GROUP_ENTRY_PACK(index, len(sub)))
        parts.append(sub)
    return b"".join(parts)


def decode_group(data: bytes, kind: int, size: int | None = None) -> tuple[int, list[tuple[int, int, int]]]:
    """(k, [(index in the group, start, end) of each sub-frame]) of a group frame of ``kind``; the
    sub-frames are decoded in place (``decode_step_request(data, start, end)``, ...).

    size: the number of vehicles in the group; an index out of ``range(size)`` or given twice is a
    FrameError (as is a frame that is short, truncated, too big or of another kind or version)."""
    return _walk_group(data, kind, size, None, None)


def decode_step_group(
    data: bytes, size: int, messages: dict[bytes, ReferenceMessage] | None = None
) -> tuple[int, list[tuple[int, StepRequest | FrameError]]]:
    """(k, [(index in the group, its StepRequest)]) of a GROUP_STEP frame, in one pass: what
    :func:`decode_group` then :func:`decode_step_request` of each entry give. An entry that does
    not decode comes as the FrameError naming why (it fails that vehicle alone); a frame whose
    structure does not (:func:`decode_group`) raises it. messages: as for decode_step_request."""
    return _walk_group(data, GROUP_STEP, size, _decode_step_request, messages)


def decode_reply_group(
    data: bytes, size: int
) -> tuple[int, list[tuple[int, StepReply | tuple[int, Any] | FrameError]]]:
    """(k, [(index in the group, its StepReply)]) of a GROUP_REPLY frame, in one pass: what
    :func:`decode_group` then :func:`decode_step_reply` of each entry give. An entry that is not a
    REPLY comes as its :func:`decode_control` (kind, payload), e.g. (ERROR, the agent's error); one
    that does not decode as the FrameError naming why."""
    return _walk_group(data, GROUP_REPLY, size, _reply_entry, None)


def _reply_entry(data: bytes, start: int, end: int, _unused) -> StepReply | tuple[int, Any]:
    if data[start] == REPLY:
        return _decode_step_reply(data, start, end)
    return decode_control(data, start, end)


def _walk_group(data: bytes, kind: int, size: int | None, decode, extra) -> tuple[int, list]:
    """The entries of a group frame (decode_group), each as (index, start, end), or with ``decode``
    as (index, decode(data, start, end[, extra]) or the FrameError it raised)."""
    total = len(data)
    if total < _GROUP_HEAD_SIZE or total > MAX_FRAME_BYTES:
        raise FrameError(f"group frame of {total} bytes (valid: {_GROUP_HEAD_SIZE} to {MAX_FRAME_BYTES})")
    got, version, k, n = _GROUP_HEAD_FROM(data, 0)
    if got != kind:
        raise FrameError(f"frame kind {got:#x} is not a group frame of kind {kind:#x}")
    if version != WIRE_VERSION:
        raise FrameError(f"group frame wire version {version} is not supported (expected {WIRE_VERSION})")
    if size is not None and n > size:
        raise FrameError(f"group frame has {n} entries for a group of {size} vehicles")
    pos, entries, seen = _GROUP_HEAD_SIZE, [], 0  # seen: a bit per index
    for _ in range(n):
        if pos + _GROUP_ENTRY_SIZE > total:
            raise FrameError("group frame truncated in an entry's head")
        index, length = _GROUP_ENTRY_FROM(data, pos)
        pos += _GROUP_ENTRY_SIZE
        end = pos + length
        if end > total or length == 0:
            raise FrameError(f"group frame entry {index} of {length} bytes is empty or runs past the end")
        seen |= 1 << index
        if decode is None:
            entries.append((index, pos, end))
        else:
            try:
                entries.append((index, decode(data, pos, end, extra)))
            except _DECODE_ERRORS as exc:  # FrameError is a ValueError
                entries.append((index, _entry_error(decode, exc)))
        pos = end
    if pos != total:
        raise FrameError(f"group frame has {total - pos} trailing bytes (corrupt frame)")
    if size is not None and (seen.bit_count() != n or seen >> size):
        raise FrameError(
            f"group frame entry indices {sorted(e[0] for e in entries)} (valid: each of 0..{size - 1} once)"
        )
    return k, entries


def _entry_error(decode, exc: Exception) -> FrameError:
    if decode is _decode_step_request:
        return _request_error(exc)
    if isinstance(exc, FrameError):
        return exc
    return _reply_error(exc)


def _reply_error(exc: Exception) -> FrameError:
    return FrameError(f"StepReply frame does not decode: {type(exc).__name__}: {exc}")


def encode_control(kind: int, payload: dict | str | None = None) -> bytes:
    """A non-step frame: STOP (no payload), KILL (the vehicle's name), READY and START_ERROR (JSON
    objects), ERROR (text: a vehicle's entry in a GROUP_REPLY frame)."""
    if payload is None:
        return bytes((kind,))
    if isinstance(payload, str):
        return bytes((kind,)) + payload.encode()
    return bytes((kind,)) + json.dumps(payload).encode()


def decode_control(data: bytes, start: int = 0, end: int | None = None) -> tuple[int, Any]:
    """(kind, payload) of the non-step frame ``data[start:end]``; payload is a dict (READY,
    START_ERROR), str (ERROR, KILL) or None. FrameError for an empty frame, an unknown kind, a READY
    or START_ERROR that is not a JSON object (or too big)."""
    end = len(data) if end is None else end
    if end <= start:
        raise FrameError("empty frame")
    kind = data[start]
    body = bytes(data[start + 1 : end])
    if kind in (READY, START_ERROR):
        if len(body) > MAX_CONTROL_JSON:
            raise FrameError(
                f"frame kind {kind:#x}: a JSON body of {len(body)} bytes (at most {MAX_CONTROL_JSON})"
            )
        try:
            payload = json.loads(body)
        except (ValueError, UnicodeDecodeError, RecursionError) as exc:  # deep nesting: RecursionError
            raise FrameError(f"frame kind {kind:#x}: the body is not JSON ({exc})") from None
        if not isinstance(payload, dict):
            raise FrameError(
                f"frame kind {kind:#x}: the body is JSON {type(payload).__name__}, not an object"
            )
        return kind, payload
    if kind in (ERROR, KILL):
        return kind, body.decode(errors="replace")
    if kind in (STOP, BYE):
        return kind, None
    raise FrameError(f"unknown control frame kind {kind:#x}")


def frame_problem(data: bytes) -> str:
    """Why ``data`` is not a frame of the reply or request keys (empty if it decodes as one: a group
    frame with all its entries, or a control frame)."""
    try:
        kind = data[0] if data else None
        if kind in (GROUP_STEP, GROUP_REPLY):
            _k, entries = decode_group(data, kind)
            for _i, start, end in entries:
                if kind == GROUP_STEP:
                    decode_step_request(data, start, end)
                elif data[start] == REPLY:
                    decode_step_reply(data, start, end)
                else:
                    decode_control(data, start, end)
        else:
            decode_control(data)
    except FrameError as exc:
        return str(exc)
    return ""
