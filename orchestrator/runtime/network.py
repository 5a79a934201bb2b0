"""The network model: it relays every agent-to-agent message, ideal or acoustic.

Agents never talk to each other directly; each broadcast goes through this model, which decides who
receives it and when:

- Channels are directed. A follower-follower link is two channels (both ways); a leader link is one
  channel, leader -> follower (the leader listens to nobody).
- A message sent at step k is judged by the link state at step k: a down link drops it
  (``dropped_link_down``); on an up link it is lost with the channel's packet-loss probability
  (``lost``), otherwise it is delivered at step k + delay (``delivered``), delay >= 1 step. A message
  already in flight when its link goes down is still delivered (it left while the link was up), so
  the last delivery on a link cut at step k is of the message sent at k - 1.
- Randomness: one draw ``rng.random()`` per (message, destination) on an up channel whose loss
  probability is > 0, in this order: messages in the order ``send`` is called (the master sends the
  outboxes in the scenario's vehicle order, each outbox in order), destinations in the scenario's
  vehicle order. Channels with zero loss take no draw. The generator belongs to the orchestrator.
- Inboxes are ordered by (source, send step) - source in the scenario's vehicle order.

Counts per source agent and per channel: sent (copies offered to a channel), delivered,
dropped_link_down, lost, bytes (``len(ReferenceMessage.to_wire())`` of each copy offered). Every
send, delivery and drop is logged as a :class:`MessageRecord` for messages.csv.

Acoustic model (opt-in, ``acoustic=AcousticParams(...)``; without it everything above holds bit for
bit). Each vehicle has one half-duplex modem; a broadcast is one packet heard by every out-channel:

- packet duration T_p = 8 (B + H) / R [s]: B = ``len(to_wire())`` [bytes], H = ``header_bytes``,
  R = ``bit_rate_bps``; the modem is busy for ceil(T_p / h) steps (>= 1) from the step it starts;
- a broadcast offered while the modem is busy waits in a one-slot queue; a newer one replaces it
  (policy "keep_newest": the superseded copies count as ``dropped_busy``), or, with policy "drop",
  the new one is dropped (``dropped_busy``) and nothing waits. A waiting packet starts at the first
  step k at which the modem is free (in ``deliver(k)``, or ``send(k)`` if that comes first);
- at the step k0 the packet starts, per destination: a down link drops it (``dropped_link_down``);
  range r = ||p_src(k0) - p_dst(k0)|| (the positions passed to ``deliver``); r > ``max_range_m``:
  lost without a draw; otherwise lost with p = 1 - (1 - loss)(1 - PER(r)),
  PER(r) = 1 / (1 + exp(-(r - range_50_m) / range_width_m)) (logistic packet-error curve), one draw
  ``rng.random()`` per copy when p > 0; otherwise delivered at k0 + max(1, ceil((r / c + T_p) / h)),
  c = ``sound_speed_m_s``;
- draw order: at each step, first the waiting packets that start (sources in vehicle order), then
  the broadcasts as ``send`` is called; destinations in vehicle order.

Extra counts (acoustic only, so ideal summaries keep their keys): ``dropped_busy`` (copies) and
``packets`` (packets put on the air, per source; per channel, copies that went on the air).

Shared acoustic model (opt-in, ``shared=SharedAcousticParams(...)``): one medium for the fleet,
runtime/shared_acoustic.py. ``send`` hands it each broadcast with its wire size, ``deliver`` its
inboxes; it keeps the counts and the log (``per_source``, ``per_channel``, ``take_log``, ``totals``
answer from it), and draws from this network's generator.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from operator import itemgetter
from typing import Any

import numpy as np

from agents.messages import ReferenceMessage
from orchestrator.runtime.acoustic_physics import SharedAcousticParams
from orchestrator.runtime.checker import Checker
from orchestrator.runtime.netlog import Counts, MessageRecord
from orchestrator.runtime.shared_acoustic import SharedChannel

log = logging.getLogger(__name__)

NETWORK_MODELS: tuple[str, ...] = ("ideal", "acoustic", "shared_acoustic")
BUSY_POLICIES: tuple[str, ...] = ("keep_newest", "drop")


@dataclass(frozen=True, slots=True)
class ChannelParams:
    """Delivery delay [steps] (>= 1) and packet-loss probability in [0, 1) of one channel."""

    delay_steps: int = 1
    loss: float = 0.0


@dataclass(frozen=True, slots=True)
class AcousticParams:
    """The acoustic channel (module docstring). Defaults: the WHOI Micro-Modem's FSK rate 0, 80 bit/s
    (the one rate every Micro-Modem decodes without its PSK co-processor; PSK reaches 5400 bit/s),
    sound speed 1500 m/s, an 8-byte link header (addresses, type, length, CRC), the newest packet
    waiting while the modem is busy, PER 50 % at 2000 m (width 250 m), nothing heard beyond 4000 m."""

    sound_speed_m_s: float = 1500.0
    bit_rate_bps: float = 80.0
    header_bytes: int = 8
    busy_policy: str = "keep_newest"
    range_50_m: float = 2000.0
    range_width_m: float = 250.0
    max_range_m: float = 4000.0

    def check(self) -> None:
        """ValueError naming the key, the bad value and the valid range."""
        for key in ("sound_speed_m_s", "bit_rate_bps", "range_50_m", "range_width_m", "max_range_m"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"network.acoustic.{key} = {v!r}: must be a number in (0, inf)")
        h = self.header_bytes
        if isinstance(h, bool) or not isinstance(h, int) or h < 0:
            raise ValueError(f"network.acoustic.header_bytes = {h!r}: must be an integer in [0, inf)")
        if self.busy_policy not in BUSY_POLICIES:
            raise ValueError(
                f"network.acoustic.busy_policy = {self.busy_policy!r}: valid: {', '.join(BUSY_POLICIES)}"
            )

    def packet_duration_s(self, size_bytes: int) -> float:
        """T_p = 8 (B + H) / R [s] for a message of B bytes."""
        return 8.0 * (size_bytes + self.header_bytes) / self.bit_rate_bps

    def packet_error(self, range_m: float) -> float:
        """PER(r) = 1 / (1 + exp(-(r - range_50_m) / range_width_m)); 1 beyond max_range_m."""
        if range_m > self.max_range_m:
            return 1.0
        z = -(range_m - self.range_50_m) / self.range_width_m
        return 0.0 if z > 700.0 else 1.0 / (1.0 + math.exp(z))

    def delay_steps(self, range_m: float, size_bytes: int, step_s: float) -> int:
        """max(1, ceil((r / c + T_p) / h)) [steps]."""
        d = (range_m / self.sound_speed_m_s + self.packet_duration_s(size_bytes)) / step_s
        return max(1, math.ceil(d - 1e-9))

    def busy_steps(self, size_bytes: int, step_s: float) -> int:
        """max(1, ceil(T_p / h)) [steps] the modem stays busy."""
        return max(1, math.ceil(self.packet_duration_s(size_bytes) / step_s - 1e-9))


@dataclass(slots=True)
class AcousticCounts(Counts):
    dropped_busy: int = 0
    packets: int = 0

    def as_dict(self) -> dict[str, int]:
        d = Counts.as_dict(self)
        d["dropped_busy"] = self.dropped_busy
        d["packets"] = self.packets
        return d


# A copy in flight: (source rank, send step, message, destination, size [bytes], the channel's
# counts), a plain tuple (the hot path builds one per delivered copy); inboxes are sorted on its
# first two items.
_FLIGHT_ORDER = itemgetter(0, 1)
_NEW = tuple.__new__  # _NEW(MessageRecord, fields): the record without its Python-level __new__


@dataclass
class Network:
    """Links, their state, delay and loss; relays messages and counts the load.

    vehicles: names in the scenario's order (it fixes draw and inbox order).
    links: undirected pairs (a, b); a pair with the leader is a leader link (leader -> follower).
    leader: the leader's name, or None.
    """

    vehicles: Sequence[str]
    links: Iterable[tuple[str, str]]
    rng: np.random.Generator
    leader: str | None = None
    default: ChannelParams = field(default_factory=ChannelParams)
    overrides: dict[frozenset, ChannelParams] = field(default_factory=dict)
    step_s: float = 1.0
    acoustic: AcousticParams | None = None
    shared: SharedAcousticParams | None = None  # the shared medium (runtime/shared_acoustic.py)

    def __post_init__(self) -> None:
        self.vehicles = tuple(self.vehicles)
        self._rank = {n: i for i, n in enumerate(self.vehicles)}
        self._up: dict[frozenset, bool] = {}
        self._out: dict[str, list[str]] = {n: [] for n in self.vehicles}  # source -> destinations
        for a, b in self.links:
            for n in (a, b):
                if n not in self._rank:
                    raise ValueError(
                        f"network link {a}-{b}: unknown vehicle {n!r}; valid: {list(self.vehicles)}"
                    )
            if a == b:
                raise ValueError(f"network link {a}-{b}: a vehicle cannot link to itself")
            key = frozenset((a, b))
            self._up[key] = True
            for src, dst in ((a, b), (b, a)):
                if dst != self.leader and dst not in self._out[src]:
                    self._out[src].append(dst)
        for dsts in self._out.values():
            dsts.sort(key=self._rank.__getitem__)
        for key, p in [(None, self.default), *self.overrides.items()]:
            if not (isinstance(p.delay_steps, int) and p.delay_steps >= 1):
                raise ValueError(
                    f"network delay_steps must be an integer >= 1, got {p.delay_steps!r} ({key})"
                )
            if not 0.0 <= p.loss < 1.0:
                raise ValueError(f"network loss must be in [0, 1), got {p.loss!r} ({key})")
        self._params: dict[tuple[str, str], ChannelParams] = {}
        if self.acoustic is not None:
            self.acoustic.check()
        counts = Counts if self.acoustic is None else AcousticCounts
        self.per_source: dict[str, Counts] = {n: counts() for n in self.vehicles}
        self.per_channel: dict[tuple[str, str], Counts] = {}
        for src, dsts in self._out.items():
            for dst in dsts:
                self._params[(src, dst)] = self.overrides.get(frozenset((src, dst)), self.default)
                self.per_channel[(src, dst)] = counts()
        self.broadcasts: dict[str, list[int]] = {n: [] for n in self.vehicles}  # send steps
        self.broadcast_bytes: dict[str, int] = {n: 0 for n in self.vehicles}
        self._in_flight: dict[int, list[tuple]] = {}
        self.log: list[MessageRecord] = []
        # per source, its channels in destination order: (dst, channel counts, link key, delay, loss)
        self._routes: dict[str, list[tuple[str, Counts, frozenset, int, float]]] = {}
        for src, dsts in self._out.items():
            routes = self._routes[src] = []
            for dst in dsts:
                p, key = self._params[(src, dst)], frozenset((src, dst))
                routes.append((dst, self.per_channel[(src, dst)], key, p.delay_steps, p.loss))
        self._sizes: dict[tuple[str, str, int], int] = {}  # (role, source, version) -> wire size [bytes]
        # acoustic: per source, first step its modem is free, and the packet waiting (k, t, msg, size)
        self._free_at: dict[str, int] = {n: 0 for n in self.vehicles}
        self._waiting: dict[str, tuple[int, float, ReferenceMessage, int]] = {}
        self._positions: dict[str, tuple[float, float, float]] | None = None
        self.channel: SharedChannel | None = None
        if self.shared is not None:  # the shared medium keeps its own counts and log
            loss = {c: p.loss for c, p in self._params.items()}
            self.channel = SharedChannel(
                self.shared, self.vehicles, self._out, self.is_up, loss, self.rng, self.step_s
            )
            self.per_source, self.per_channel = self.channel.per_source, self.channel.per_channel

    # link state -----------------------------------------------------------------------------
    def is_up(self, a: str, b: str) -> bool:
        return self._up.get(frozenset((a, b)), False)

    def set_link(self, a: str, b: str, up: bool) -> None:
        key = frozenset((a, b))
        if key not in self._up:
            raise ValueError(f"no link {a}-{b} in the topology; links: {self.link_names()}")
        self._up[key] = up
        log.debug("link %s-%s %s", a, b, "up" if up else "down")

    def link_names(self) -> list[str]:
        return ["-".join(sorted(k, key=self._rank.__getitem__)) for k in self._up]

    def links_of(self, name: str) -> list[tuple[str, str]]:
        """Every configured link touching ``name`` (as (name, other) pairs, other in vehicle order)."""
        others = [next(iter(k - {name})) for k in self._up if name in k]
        return [(name, o) for o in sorted(others, key=self._rank.__getitem__)]

    # traffic --------------------------------------------------------------------------------
    def send(self, k: int, t: float, message: ReferenceMessage) -> None:
        """Offer one broadcast, sent at step k (time t [s]), to every channel out of its source."""
        src = message.source
        if src not in self._rank:
            raise ValueError(f"message from unknown vehicle {src!r}; valid: {list(self.vehicles)}")
        size = self._wire_size(message)
        self.broadcasts[src].append(k)
        self.broadcast_bytes[src] += size
        if self.channel is not None:
            self.channel.offer(k, t, message, size)
            return
        if self.acoustic is not None:
            self._send_acoustic(k, t, message, size)
            return
        per_src = self.per_source[src]
        up = self._up
        append = self.log.append
        rank = self._rank[src]
        routes = self._routes[src]
        in_flight, step = self._in_flight, message.step
        per_src.sent += len(routes)
        per_src.bytes += size * len(routes)
        for dst, ch, key, delay, loss in routes:
            ch.sent += 1
            ch.bytes += size
            append(_NEW(MessageRecord, (k, t, src, dst, size, "sent", k)))
            if not up[key]:
                outcome = "dropped_link_down"
                ch.dropped_link_down += 1
                per_src.dropped_link_down += 1
            elif loss > 0.0 and self.rng.random() < loss:
                outcome = "lost"
                ch.lost += 1
                per_src.lost += 1
            else:
                when = k + delay
                flights = in_flight.get(when)
                if flights is None:
                    in_flight[when] = [(rank, step, message, dst, size, ch)]
                else:
                    flights.append((rank, step, message, dst, size, ch))
                continue
            append(_NEW(MessageRecord, (k, t, src, dst, size, outcome, k)))

    # acoustic ---------------------------------------------------------------------------------
    def set_positions(self, positions: dict[str, Sequence[float]]) -> None:
        """The vehicles' positions at the current step: name -> (x, y, z, ...) [m] (extra items ignored)."""
        if self.channel is not None:
            self.channel.set_positions(positions)
            return
        self._positions = {n: (float(p[0]), float(p[1]), float(p[2])) for n, p in positions.items()}

    def _range(self, a: str, b: str, k: int) -> float:
        pos = self._positions
        if pos is None or a not in pos or b not in pos:
            raise ValueError(
                f"acoustic network at step {k}: no position for {a if pos is None or a not in pos else b!r}; "
                "pass positions to deliver(k, t, positions) every step"
            )
        (xa, ya, za), (xb, yb, zb) = pos[a], pos[b]
        return math.sqrt((xa - xb) ** 2 + (ya - yb) ** 2 + (za - zb) ** 2)

    def _send_acoustic(self, k: int, t: float, message: ReferenceMessage, size: int) -> None:
        src = message.source
        per_src = self.per_source[src]
        append = self.log.append
        for dst, ch, _key, _delay, _loss in self._routes[src]:  # offered: counted as by the ideal model
            ch.sent += 1
            ch.bytes += size
            per_src.sent += 1
            per_src.bytes += size
            append(MessageRecord(k, t, src, dst, size, "sent", k))
        self._start_waiting(k, t)
        if self._free_at[src] <= k:
            self._transmit(k, t, k, message, size)
            return
        if self.acoustic.busy_policy == "drop":
            self._drop_busy(k, t, src, k, size)
            return
        old = self._waiting.get(src)
        if old is not None:
            self._drop_busy(k, t, src, old[0], old[3])
        self._waiting[src] = (k, t, message, size)

    def _drop_busy(self, k: int, t: float, src: str, send_step: int, size: int) -> None:
        per_src = self.per_source[src]
        for dst, ch, _key, _delay, _loss in self._routes[src]:
            ch.dropped_busy += 1
            per_src.dropped_busy += 1
            self.log.append(MessageRecord(k, t, src, dst, size, "dropped_busy", send_step))

    def _start_waiting(self, k: int, t: float) -> None:
        """Put on the air, in vehicle order, the waiting packets whose modem is free at step k."""
        if not self._waiting:
            return
        for src in self.vehicles:
            w = self._waiting.get(src)
            if w is not None and self._free_at[src] <= k:
                del self._waiting[src]
                self._transmit(k, t, w[0], w[2], w[3])

    def _transmit(self, k: int, t: float, send_step: int, message: ReferenceMessage, size: int) -> None:
        """Start one packet at step k (offered at send_step): judge each copy now (module docstring)."""
        ac = self.acoustic
        src = message.source
        h = self.step_s
        self._free_at[src] = k + ac.busy_steps(size, h)
        per_src = self.per_source[src]
        per_src.packets += 1
        up = self._up
        append = self.log.append
        rank = self._rank[src]
        for dst, ch, key, _delay, loss in self._routes[src]:
            ch.packets += 1
            if not up[key]:
                ch.dropped_link_down += 1
                per_src.dropped_link_down += 1
                append(MessageRecord(k, t, src, dst, size, "dropped_link_down", send_step))
                continue
            r = self._range(src, dst, k)
            if r > ac.max_range_m:
                p = 1.0
            else:
                p = 1.0 - (1.0 - loss) * (1.0 - ac.packet_error(r))
                if p > 0.0:
                    p = 1.0 if self.rng.random() < p else 0.0
            if p >= 1.0:
                ch.lost += 1
                per_src.lost += 1
                append(MessageRecord(k, t, src, dst, size, "lost", send_step))
                continue
            when = k + ac.delay_steps(r, size, h)
            self._in_flight.setdefault(when, []).append((rank, message.step, message, dst, size, ch))

    def _wire_size(self, message: ReferenceMessage) -> int:
        """len(message.to_wire()) [bytes]: a fixed head plus role and source, cached per (role, source)."""
        if len(message.position) != 3 or len(message.velocity) != 3:
            return len(message.to_wire())  # raises, naming the bad field
        key = (message.role, message.source, message.version)
        size = self._sizes.get(key)
        if size is None:
            size = self._sizes[key] = len(message.to_wire())
        return size

    def deliver(
        self, k: int, t: float, positions: dict[str, Sequence[float]] | None = None
    ) -> dict[str, tuple[ReferenceMessage, ...]]:
        """The inboxes delivered at step k (time t [s]): destination -> messages by (source, send step).

        positions: name -> (x, y, z, ...) [m] at step k, needed by the acoustic model (ignored by
        the ideal one); the acoustic model also starts here the waiting packets whose modem is free."""
        if self.channel is not None:
            return self.channel.deliver(k, t, positions)
        if self.acoustic is not None:
            if positions is not None:
                self.set_positions(positions)
            self._start_waiting(k, t)
        arriving = self._in_flight.pop(k, None)
        if not arriving:
            return {}
        arriving.sort(key=_FLIGHT_ORDER)
        inboxes: dict[str, list[ReferenceMessage]] = {}
        per_source = self.per_source
        append = self.log.append
        for _rank, send_step, msg, dst, size, ch in arriving:
            src = msg.source
            ch.delivered += 1
            per_source[src].delivered += 1
            box = inboxes.get(dst)
            if box is None:
                inboxes[dst] = [msg]
            else:
                box.append(msg)
            append(_NEW(MessageRecord, (k, t, src, dst, size, "delivered", send_step)))
        return {d: tuple(m) for d, m in inboxes.items()}

    def take_log(self) -> list[MessageRecord]:
        """The records logged since the last call (and forget them)."""
        if self.channel is not None:
            return self.channel.take_log()
        out, self.log = self.log, []
        return out

    def totals(self) -> dict[str, int]:
        if self.channel is not None:
            return self.channel.totals()
        if self.acoustic is not None:
            atot = AcousticCounts()
            for c in self.per_channel.values():
                for f in ("sent", "delivered", "dropped_link_down", "lost", "bytes", "dropped_busy"):
                    setattr(atot, f, getattr(atot, f) + getattr(c, f))
            atot.packets = sum(c.packets for c in self.per_source.values())
            return atot.as_dict()
        tot = Counts()
        for c in self.per_channel.values():
            tot.sent += c.sent
            tot.delivered += c.delivered
            tot.dropped_link_down += c.dropped_link_down
            tot.lost += c.lost
            tot.bytes += c.bytes
        return tot.as_dict()


def check_acoustic(chk: Checker, ac_t: Mapping) -> AcousticParams:
    """[network.acoustic]: the acoustic channel's parameters (defaults: AcousticParams)."""
    d0 = AcousticParams()
    kw: dict[str, Any] = {}
    for key in ("sound_speed_m_s", "bit_rate_bps", "range_50_m", "range_width_m", "max_range_m"):
        kw[key] = chk.number(ac_t, key, "network.acoustic", default=getattr(d0, key), lo=0.0, lo_open=True)
    kw["header_bytes"] = chk.number(
        ac_t, "header_bytes", "network.acoustic", default=d0.header_bytes, lo=0, integer=True
    )
    kw["busy_policy"] = chk.choice(
        ac_t, "busy_policy", "network.acoustic", BUSY_POLICIES, default=d0.busy_policy
    )
    return AcousticParams(**kw)


def outcome_text(totals: dict, sent: bool = True) -> str:
    """A network's totals in words: sent (``sent``), delivered, dropped (link down), dropped (modem
    busy) where the acoustic model counts it, lost (summary.json ``network``; the closing lines and
    the report)."""
    busy = f", {totals['dropped_busy']} dropped (modem busy)" if "dropped_busy" in totals else ""
    return (
        (f"{totals.get('sent')} sent, " if sent else "")
        + f"{totals.get('delivered')} delivered, "
        + f"{totals.get('dropped_link_down')} dropped (link down){busy}, {totals.get('lost')} lost"
    )
