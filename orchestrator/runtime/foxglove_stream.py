"""A run as Foxglove channels: the one place that turns a run's steps into Foxglove messages.

Both the MCAP export (orchestrator/runtime/mcap_export.py: from a run directory) and the live view
(orchestrator/runtime/live.py: while a run runs) feed a :class:`FoxgloveStream` the same per-step
data, so a recording and a live view hold the same channels with the same messages. The channels are
created on a ``foxglove.Context``; whatever sink is attached to it (an MCAP writer, the SDK's
WebSocket server) gets them. Every log time is simulated time from the run's start, in nanoseconds
(``round(t * 1e9)``).

Frames: ``world`` (z up, as Foxglove's 3-D panel draws it) is the root; ``ned`` is the scenario's
earth-fixed frame (x, y, z as timeseries.csv has them, z down), ``world -> ned`` a half turn about x;
each vehicle's body frame ``<vehicle>`` sits in ``ned`` at (x, y, z) with the rotation of yaw psi then
pitch theta (roll 0: the 5-DOF plant has none); ``<leader>/level`` sits in ``world`` at the leader's
position with world's axes, for a 3-D view that follows the leader with z up.

Topics (the well-known Foxglove schemas are protobuf-encoded by the SDK; the project's own are JSON
with a JSON schema named ``auv_cosim.*``):

=============================== ========================== =========================================
topic                           schema                     one message per
=============================== ========================== =========================================
``/tf``                         foxglove.FrameTransforms   step: world -> ned, ned -> each vehicle
``/scene``                      foxglove.SceneUpdate       step: vehicle markers (frame-locked to
                                                           their frames), formation slots (each
                                                           follower's reference ref_x, ref_y, ref_z),
                                                           one entity per link ``link/<a>-<b>``
                                                           coloured by its state: green up, amber a
                                                           message in flight, red down
``/scene/leader_path``          foxglove.SceneUpdate       second of simulated time (every
                                                           ``round(1 / h)`` steps, from step 0) and
                                                           the last step: the leader's path so far
``/vehicles/<v>/state``         auv_cosim.VehicleState     step: every timeseries.csv column of the
                                                           vehicle by its name (x .. r, tau_u ..,
                                                           tau_d1 .., the agent's diagnostics), t, k
``/vehicles/<v>/plots``         auv_cosim.VehiclePlots     step: position error to its reference,
                                                           each command with its limit and whether
                                                           it is at it, trigger error and threshold,
                                                           broadcast (0/1), broadcasts in the last
                                                           second of simulated time
``/vehicles/<v>/broadcasts``    auv_cosim.Broadcast        broadcast (a trigger event): copies,
                                                           bytes, trigger error and threshold
``/network/messages``           auv_cosim.NetworkMessage   line of messages.csv: sent, delivered or
                                                           dropped (outcome: the reason)
``/network/load``               auv_cosim.NetworkLoad      step: copies by outcome so far, in flight
``/events``                     foxglove.Log               scenario event, agent failure, and the
                                                           run's end (completed or why it stopped)
=============================== ========================== =========================================

A JSON number that is not finite is written as null (NaN) or the string "inf" / "-inf".
"""

from __future__ import annotations

import json
import math
from collections import Counter, deque
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from agents.controllers import DEFAULT_LIMITS
from agents.messages import COMMAND_NAMES, DISTURBANCE_NAMES, MEASUREMENT_NAMES
from orchestrator.runtime.netlog import MessageRecord
from orchestrator.runtime.shared_acoustic import DROP_REASONS

TF = "/tf"
SCENE = "/scene"
LEADER_PATH = "/scene/leader_path"
EVENTS = "/events"
NETWORK_MESSAGES = "/network/messages"
NETWORK_LOAD = "/network/load"
ROOT_FRAME = "world"
NED_FRAME = "ned"
PATH_POINTS = 2000  # the leader's path keeps at most about this many points (every m-th step)
LINK_STATES = ("up", "in_flight", "down")
COLOURS = {
    "up": (0.2, 0.75, 0.3, 1.0),
    "in_flight": (1.0, 0.7, 0.0, 1.0),
    "down": (0.9, 0.1, 0.1, 1.0),
    "leader": (1.0, 0.45, 0.0, 1.0),
    "follower": (0.15, 0.45, 0.95, 1.0),
    "failed": (0.5, 0.5, 0.5, 1.0),
    "slot": (0.15, 0.45, 0.95, 0.35),
    "path": (1.0, 0.45, 0.0, 0.8),
}
BLOCK_NAMES = (*MEASUREMENT_NAMES, *COMMAND_NAMES, *DISTURBANCE_NAMES)  # before the diagnostics
TRIGGER_FIELDS = ("trigger_error", "trigger_threshold", "triggered")  # of the diagnostics, on plots
IDEAL_OUTCOMES = ("sent", "delivered", "dropped_link_down", "lost")
ACOUSTIC_OUTCOMES = (*IDEAL_OUTCOMES, "dropped_busy")  # a busy modem's drops too
SHARED_OUTCOMES = ("sent", "delivered", "dropped_link_down", *DROP_REASONS)  # each reason of a loss
"""The outcomes each network model writes to messages.csv (ideal, acoustic, shared medium), each
also a field of its per-channel counts."""
LOAD_OUTCOMES = tuple(dict.fromkeys((*ACOUSTIC_OUTCOMES, *SHARED_OUTCOMES)))
"""The outcomes /network/load counts: those of every network model."""


def follow_frame(leader: str) -> str:
    """``<leader>/level``: the frame at the leader's position with the axes of ``world`` (z up),
    the frame the 3-D panel follows (a vehicle's own frame has z down; a vehicle name has no "/")."""
    return f"{leader}/level"


def vehicle_topic(vehicle: str, kind: str) -> str:
    """``/vehicles/<vehicle>/<kind>`` (kind: state, plots, broadcasts)."""
    return f"/vehicles/{vehicle}/{kind}"


def json_number(x: float) -> float | str | None:
    """A float as JSON can hold it: NaN -> None, +-inf -> "inf" / "-inf", else itself."""
    if x != x:
        return None
    if x in (math.inf, -math.inf):
        return "inf" if x > 0 else "-inf"
    return x


def from_json_number(x: float | str | None) -> float:
    """The inverse of :func:`json_number`."""
    return math.nan if x is None else float(x)


def nanoseconds(t: float) -> int:
    """Simulated time t [s] as the log time of a message [ns]."""
    return round(t * 1e9)


def yaw_pitch_quaternion(theta: float, psi: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of the rotation yaw psi about z, then pitch theta about the new y (roll 0)."""
    ca, sa = math.cos(0.5 * psi), math.sin(0.5 * psi)
    cb, sb = math.cos(0.5 * theta), math.sin(0.5 * theta)
    return (-sa * sb, ca * sb, sa * cb, ca * cb)


def event_text(kind: str, data: Mapping[str, Any]) -> str:
    """The Log line of a scenario event: ``link_down {"between": ["F1", "F2"]}``."""
    return f"{kind} {json.dumps(dict(data), sort_keys=True)}"


def _number_schema(title: str, names: Iterable[str], extra: Mapping[str, Any] | None = None) -> dict:
    """A JSON schema of number fields (and ``extra``). Each field's ``type`` is the one string
    "number": Foxglove's and Lichtblick's JSON-schema reader takes one type name per field and
    refuses a channel whose schema gives a list. A value that is not finite still arrives as null
    or "inf" / "-inf" (:func:`json_number`), as the description says."""
    props: dict[str, Any] = {n: {"type": "number"} for n in names}
    props.update(extra or {})
    note = 'a number that is not finite is null (NaN) or the string "inf" / "-inf"'
    return {"title": title, "type": "object", "description": note, "properties": props}


@dataclass
class StreamLayout:
    """What the stream needs to know of the run: vehicles in scenario order, their roles and
    diagnostic names, the links, the step and the planned steps, each vehicle's command limits."""

    vehicles: tuple[str, ...]
    roles: dict[str, str]
    diagnostics: dict[str, tuple[str, ...]]
    links: tuple[tuple[str, str], ...]
    step: float
    steps: int
    limits: dict[str, dict[str, float]] = field(default_factory=dict)
    outcomes: tuple[str, ...] = IDEAL_OUTCOMES  # the network model's: /network/load's fields from step 0

    @property
    def leader(self) -> str:
        return next(n for n in self.vehicles if self.roles[n] == "leader")

    def names(self, vehicle: str) -> tuple[str, ...]:
        """The names of a vehicle's timeseries.csv block, in order."""
        return (*BLOCK_NAMES, *self.diagnostics[vehicle])

    def columns(self) -> list[str]:
        """timeseries.csv's header."""
        return ["time", *(f"{n}.{c}" for n in self.vehicles for c in self.names(n))]

    def path_every(self) -> int:
        return max(1, round(1.0 / self.step))


def layout_of(scenario, diagnostics: Mapping[str, Sequence[str]]) -> StreamLayout:
    """The stream layout of a loaded scenario with the agents' diagnostic names."""
    configs = scenario.agent_configs()
    limits = {}
    for n in scenario.names:
        own = (configs[n].get("tracking") or {}).get("limits") or {}
        limits[n] = {c: float(own.get(c, DEFAULT_LIMITS[c])) for c in COMMAND_NAMES}
    return StreamLayout(
        vehicles=tuple(scenario.names),
        roles={v.name: v.role for v in scenario.vehicles},
        diagnostics={n: tuple(diagnostics.get(n, ())) for n in scenario.names},
        links=tuple((lk.a, lk.b) for lk in scenario.links),
        step=scenario.simulation.step,
        steps=scenario.simulation.steps,
        limits=limits,
        outcomes=(
            SHARED_OUTCOMES
            if scenario.shared_acoustic is not None
            else ACOUSTIC_OUTCOMES
            if scenario.acoustic is not None
            else IDEAL_OUTCOMES
        ),
    )


class FoxgloveStream:
    """Turns steps into messages on the channels of the module docstring, created on ``context``.

    Per step, in order: :meth:`step` (k, t, each vehicle's block of values, the message records of
    the step, the events applied at it, the agent failures so far); at the end :meth:`finish`.
    ``publish=False`` to a step keeps the state (links in flight, the path, broadcast counts) but
    logs nothing but the events and failures: the live view's way to skip a frame. :meth:`resume`
    sets the state at once from what the run keeps (the live view, when a client joins).
    """

    def __init__(self, context, layout: StreamLayout):
        import foxglove  # the Foxglove SDK (a native library): only when a recording or live view is made
        from foxglove import channels as fc  # same reason
        from foxglove import messages as fm  # same reason

        self.fg = foxglove
        self.m = fm
        self.context = context
        self.layout = layout
        self.names = {n: layout.names(n) for n in layout.vehicles}
        self.leader = layout.leader
        self.follow = follow_frame(self.leader)
        self.tf = fc.FrameTransformsChannel(TF, context=context)
        self.scene = fc.SceneUpdateChannel(SCENE, context=context)
        self.path_channel = fc.SceneUpdateChannel(LEADER_PATH, context=context)
        self.log_channel = fc.LogChannel(EVENTS, context=context)
        self.state: dict[str, Any] = {}
        self.plots: dict[str, Any] = {}
        self.casts: dict[str, Any] = {}
        self.ref_index = {}
        for n in layout.vehicles:
            idx = {c: i for i, c in enumerate(self.names[n])}
            refs = tuple(idx.get(c) for c in ("ref_x", "ref_y", "ref_z"))
            self.ref_index[n] = refs if None not in refs else None
        for n in layout.vehicles:
            self.state[n] = self._json(
                vehicle_topic(n, "state"),
                _number_schema("auv_cosim.VehicleState", ("t", "k", *self.names[n])),
            )
            self.plots[n] = self._json(
                vehicle_topic(n, "plots"), _number_schema("auv_cosim.VehiclePlots", self.plot_fields(n))
            )
            trigger = [c for c in ("trigger_error", "trigger_threshold") if c in self.names[n]]
            self.casts[n] = self._json(
                vehicle_topic(n, "broadcasts"),
                _number_schema("auv_cosim.Broadcast", ("t", "k", "copies", "bytes", *trigger)),
            )
        self.messages = self._json(
            NETWORK_MESSAGES,
            _number_schema(
                "auv_cosim.NetworkMessage",
                ("step", "time", "bytes", "send_step"),
                {c: {"type": "string"} for c in ("source", "destination", "outcome")},
            ),
        )
        self.load = self._json(
            NETWORK_LOAD, _number_schema("auv_cosim.NetworkLoad", ("t", "in_flight", *LOAD_OUTCOMES))
        )
        self.up = {frozenset(lk): True for lk in layout.links}
        self.in_flight = {frozenset(lk): 0 for lk in layout.links}
        self.pairs = {}  # (source, destination) -> its link's key
        for a, b in layout.links:
            self.pairs[(a, b)] = self.pairs[(b, a)] = frozenset((a, b))
        self.failed: set[str] = set()
        self.failures_seen = 0
        self.last_log_ns = 0  # the time of the latest /events entry
        self.outcomes: Counter[str] = Counter(dict.fromkeys(layout.outcomes, 0))  # every field, 0 or not
        self.window = max(1, round(1.0 / layout.step))
        self.recent = {n: deque() for n in layout.vehicles}  # broadcast steps in the last window
        self.path: list[tuple[float, float, float]] = []
        self.path_stride = max(1, layout.steps // PATH_POINTS)
        self.last: tuple[int, float] | None = None
        self._prims()

    def plot_fields(self, vehicle: str) -> tuple[str, ...]:
        """The fields of a vehicle's ``/vehicles/<v>/plots`` messages, in the order written."""
        out = ["t"]
        if self.ref_index[vehicle] is not None:
            out.append("position_error_m")
        for c in COMMAND_NAMES:
            out += [c, f"{c}_limit", f"{c}_at_limit"]
        out += [c for c in TRIGGER_FIELDS if c in self.names[vehicle]]
        return (*out, "broadcast", "broadcasts_per_s")

    def channels(self) -> list:
        """Every channel of the stream."""
        return [
            self.tf,
            self.scene,
            self.path_channel,
            self.log_channel,
            self.messages,
            self.load,
            *self.state.values(),
            *self.plots.values(),
            *self.casts.values(),
        ]

    def _json(self, topic: str, schema: dict):
        data = json.dumps(schema, sort_keys=True).encode()
        fg_schema = self.fg.Schema(name=schema["title"], encoding="jsonschema", data=data)
        return self.fg.Channel(topic, schema=fg_schema, message_encoding="json", context=self.context)

    def _prims(self) -> None:
        m = self.m
        self.colour = {k: m.Color(r=c[0], g=c[1], b=c[2], a=c[3]) for k, c in COLOURS.items()}
        self.identity = m.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)

    # ------------------------------------------------------------------------------ per step

    def step(
        self,
        k: int,
        t: float,
        blocks: Mapping[str, Sequence[float]],
        records: Sequence[MessageRecord],
        events: Sequence[Mapping[str, Any]] = (),
        failures: Sequence[Mapping[str, Any]] = (),
        publish: bool = True,
    ) -> None:
        """One step: ``blocks[v]`` the values of the vehicle's timeseries.csv block (floats, in
        :meth:`StreamLayout.names` order), ``records`` the messages.csv lines of the step, ``events``
        the scenario events applied at it (``kind``, ``time``, ``step`` and the event's keys). With
        ``publish=False`` only the leader's block is read, and only where :meth:`wants_path`."""
        ns = nanoseconds(t)
        self._events(events, ns)  # before the failures: a kill_agent event comes before its failure
        self._failures(k, failures, ns)
        casts = self._records(k, records, ns, publish)
        for n in self.layout.vehicles:
            q = self.recent[n]
            while q and q[0] <= k - self.window:
                q.popleft()
        if k % self.path_stride == 0:
            self._remember_path(blocks[self.leader])
        self.last = (k, t)
        if not publish:
            return
        self._log_tf(t, ns, blocks)
        self._log_scene(t, ns, blocks)
        self._log_vehicles(k, t, ns, blocks, casts)
        self.load.log(
            json.dumps({"t": t, "in_flight": sum(self.in_flight.values()), **self.outcomes}), log_time=ns
        )
        if k % self.layout.path_every() == 0:
            self._log_path(t, ns)

    def resume(
        self,
        k: int,
        t: float,
        outcomes: Mapping[str, int],
        in_flight: Mapping[frozenset, int],
        recent: Mapping[str, Sequence[int]],
        path: Sequence[tuple[float, float, float]],
    ) -> None:
        """The state after step k set at once, as :meth:`step` would hold it had it taken every
        step up to k (the live view's reading of the run's memory when a client joins): the copies
        by outcome so far, the copies in flight per link, each source's broadcast steps in the last
        second, the leader's path. The events and failures go through :meth:`note`."""
        self.outcomes = Counter({**dict.fromkeys(self.layout.outcomes, 0), **outcomes})
        for key in self.in_flight:
            self.in_flight[key] = in_flight.get(key, 0)
        for n, q in self.recent.items():
            q.clear()
            q.extend(s for s in recent.get(n, ()) if s > k - self.window)
        self.path = list(path)
        self.last = (k, t)

    def note(
        self, k: int, events: Sequence[Mapping[str, Any]], failures: Sequence[Mapping[str, Any]]
    ) -> None:
        """The events applied at step k and the failures up to it, of steps taken by :meth:`resume`
        (logged at step k's time, as :meth:`step` logs them)."""
        ns = nanoseconds(k * self.layout.step)
        self._events(events, ns)
        self._failures(k, failures, ns)

    def records(self, records: Sequence[MessageRecord]) -> None:
        """Message records logged after the last step (a run that stopped inside a step)."""
        if records:
            self._records(records[0].step, records, nanoseconds(records[0].t), True)

    def finish(self, summary: Mapping[str, Any] | None = None) -> None:
        """The last path (if the last step did not log one) and the run's end as a Log entry (at
        t = 0 for a run that stopped before its first step)."""
        k, t = self.last if self.last is not None else (0, 0.0)
        ns = nanoseconds(t)
        if self.last is not None and k % self.layout.path_every() != 0:
            self._log_path(t, ns)
        ns = max(ns, self.last_log_ns)  # after the events of a step the run stopped in (no row)
        if summary is not None:
            completed = bool(summary.get("completed"))
            text = "completed" if completed else f"stopped: {summary.get('stopped_reason')}"
            level = self.m.LogLevel.Info if completed else self.m.LogLevel.Error
            self._log(ns, level, "run", text)

    # ------------------------------------------------------------------------------ state

    def _failures(self, k: int, failures: Sequence[Mapping[str, Any]], ns: int) -> None:
        """An agent failure at step s takes the vehicle's links down at that step (the master cuts
        them once the step's replies are in, before it routes the step's messages)."""
        while self.failures_seen < len(failures):
            f = failures[self.failures_seen]
            step = f.get("step")
            if step is not None and step > k:
                break
            self.failures_seen += 1
            if step is None or step < 0:  # during startup: the run has no steps
                continue
            name = f["vehicle"]
            self.failed.add(name)
            for link in self.up:
                if name in link:
                    self.up[link] = False
            reason = f"agent {name} failed at step {f['step']}: {f.get('reason', '')}"
            self._log(ns, self.m.LogLevel.Error, "failure", reason)  # events are never skipped

    def _events(self, events: Sequence[Mapping[str, Any]], ns: int) -> None:
        for ev in events:
            kind = ev["kind"]
            data = {key: v for key, v in ev.items() if key not in ("kind", "time", "step")}
            text = event_text(kind, data)
            if kind in ("link_down", "link_up"):
                a, b = data["between"]
                if kind == "link_down" or not ({a, b} & self.failed):
                    self.up[frozenset((a, b))] = kind == "link_up"
                else:  # a failed agent's links stay down
                    text += f" (it stays down: {', '.join(sorted({a, b} & self.failed))} failed)"
            level = self.m.LogLevel.Warning if kind in ("link_down", "kill_agent") else self.m.LogLevel.Info
            self._log(ns, level, "scenario", text)  # events are never skipped

    def _records(self, k: int, records: Sequence[MessageRecord], ns: int, publish: bool) -> dict:
        """Count the records; log each (unless skipped); the broadcasts of step k by source."""
        casts: dict[str, list[int]] = {}
        in_flight = self.in_flight
        outcomes = self.outcomes
        pairs = self.pairs
        for r in records:
            step, t, source, destination, size, outcome, send_step = r
            key = pairs.get((source, destination))
            outcomes[outcome] += 1
            if outcome == "sent":
                if key in in_flight:
                    in_flight[key] += 1
                if send_step == k:
                    c = casts.setdefault(source, [0, 0])
                    c[0] += 1
                    c[1] += size
            elif key in in_flight and in_flight[key] > 0:
                in_flight[key] -= 1
            if publish:
                self.messages.log(
                    json.dumps(
                        {
                            "step": step,
                            "time": t,
                            "source": source,
                            "destination": destination,
                            "bytes": size,
                            "outcome": outcome,
                            "send_step": send_step,
                        }
                    ),
                    log_time=nanoseconds(t),
                )
        for n in casts:
            if n in self.recent:
                self.recent[n].append(k)
        return casts

    def wants_path(self, k: int) -> bool:
        """Whether :meth:`step` reads the leader's block at step k when it does not publish (the
        path keeps one point every ``path_stride`` steps): the live view builds it only then."""
        return k % self.path_stride == 0

    def _remember_path(self, block: Sequence[float]) -> None:
        ref = self.ref_index[self.leader]
        p = (block[ref[0]], block[ref[1]], block[ref[2]]) if ref else (block[0], block[1], block[2])
        if all(map(math.isfinite, p)):
            self.path.append(p)

    def link_state(self, link: frozenset) -> str:
        """up, in_flight or down: the state a link is drawn in now."""
        if not self.up[link]:
            return "down"
        return "in_flight" if self.in_flight[link] > 0 else "up"

    # ------------------------------------------------------------------------------ messages

    def _log(self, ns: int, level, name: str, text: str) -> None:
        self.last_log_ns = max(self.last_log_ns, ns)
        ts = self._timestamp(ns)
        self.log_channel.log(self.m.Log(timestamp=ts, level=level, message=text, name=name), log_time=ns)

    def _timestamp(self, ns: int):
        return self.m.Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)

    def _log_tf(self, t: float, ns: int, blocks) -> None:
        m = self.m
        ts = self._timestamp(ns)
        transforms = [
            m.FrameTransform(
                timestamp=ts,
                parent_frame_id=ROOT_FRAME,
                child_frame_id=NED_FRAME,
                translation=m.Vector3(x=0.0, y=0.0, z=0.0),
                rotation=m.Quaternion(x=1.0, y=0.0, z=0.0, w=0.0),
            )
        ]
        x, y, z = blocks[self.leader][:3]
        transforms.append(  # the leader's position with the world's axes: the 3-D view follows it
            m.FrameTransform(
                timestamp=ts,
                parent_frame_id=ROOT_FRAME,
                child_frame_id=self.follow,
                translation=m.Vector3(x=x, y=-y, z=-z),
                rotation=self.identity,
            )
        )
        for n in self.layout.vehicles:
            b = blocks[n]
            qx, qy, qz, qw = yaw_pitch_quaternion(b[3], b[4])
            transforms.append(
                m.FrameTransform(
                    timestamp=ts,
                    parent_frame_id=NED_FRAME,
                    child_frame_id=n,
                    translation=m.Vector3(x=b[0], y=b[1], z=b[2]),
                    rotation=m.Quaternion(x=qx, y=qy, z=qz, w=qw),
                )
            )
        self.tf.log(m.FrameTransforms(transforms=transforms), log_time=ns)

    def _log_scene(self, t: float, ns: int, blocks) -> None:
        m = self.m
        ts = self._timestamp(ns)
        entities = []
        for n in self.layout.vehicles:
            colour = self.colour["failed" if n in self.failed else self.layout.roles[n]]
            entities.append(
                m.SceneEntity(
                    timestamp=ts,
                    frame_id=n,
                    id=f"vehicle/{n}",
                    frame_locked=True,
                    arrows=[
                        m.ArrowPrimitive(
                            pose=m.Pose(position=m.Vector3(x=-0.8, y=0.0, z=0.0), orientation=self.identity),
                            shaft_length=1.2,
                            shaft_diameter=0.3,
                            head_length=0.4,
                            head_diameter=0.5,
                            color=colour,
                        )
                    ],
                    texts=[
                        m.TextPrimitive(
                            pose=m.Pose(position=m.Vector3(x=0.0, y=0.0, z=-0.8), orientation=self.identity),
                            billboard=True,
                            font_size=14.0,
                            scale_invariant=True,
                            color=colour,
                            text=n,
                        )
                    ],
                )
            )
            ref = self.ref_index[n]
            if self.layout.roles[n] == "follower" and ref is not None:
                b = blocks[n]
                p = (b[ref[0]], b[ref[1]], b[ref[2]])
                if all(map(math.isfinite, p)):
                    entities.append(
                        m.SceneEntity(
                            timestamp=ts,
                            frame_id=NED_FRAME,
                            id=f"slot/{n}",
                            spheres=[
                                m.SpherePrimitive(
                                    pose=m.Pose(
                                        position=m.Vector3(x=p[0], y=p[1], z=p[2]), orientation=self.identity
                                    ),
                                    size=m.Vector3(x=0.6, y=0.6, z=0.6),
                                    color=self.colour["slot"],
                                )
                            ],
                        )
                    )
        for a, b in self.layout.links:
            state = self.link_state(frozenset((a, b)))
            pa, pb = blocks[a], blocks[b]
            entities.append(
                m.SceneEntity(
                    timestamp=ts,
                    frame_id=NED_FRAME,
                    id=f"link/{a}-{b}",
                    metadata=[m.KeyValuePair(key="state", value=state)],
                    lines=[
                        m.LinePrimitive(
                            type=m.LinePrimitiveLineType.LineList,
                            thickness=0.1 if state != "down" else 0.05,
                            points=[m.Point3(x=pa[0], y=pa[1], z=pa[2]), m.Point3(x=pb[0], y=pb[1], z=pb[2])],
                            color=self.colour[state],
                        )
                    ],
                )
            )
        self.scene.log(m.SceneUpdate(entities=entities), log_time=ns)

    def _log_path(self, t: float, ns: int) -> None:
        m = self.m
        entity = m.SceneEntity(
            timestamp=self._timestamp(ns),
            frame_id=NED_FRAME,
            id="leader_path",
            lines=[
                m.LinePrimitive(
                    type=m.LinePrimitiveLineType.LineStrip,
                    thickness=0.08,
                    points=[m.Point3(x=x, y=y, z=z) for x, y, z in self.path],
                    color=self.colour["path"],
                )
            ],
        )
        self.path_channel.log(m.SceneUpdate(entities=[entity]), log_time=ns)

    def _log_vehicles(self, k: int, t: float, ns: int, blocks, casts: dict) -> None:
        for n in self.layout.vehicles:
            b = blocks[n]
            names = self.names[n]
            state = {"t": t, "k": k}
            for c, v in zip(names, b, strict=True):
                state[c] = v if math.isfinite(v) else json_number(v)
            self.state[n].log(json.dumps(state), log_time=ns)
            plots: dict[str, Any] = {"t": t}
            ref = self.ref_index[n]
            if ref is not None:
                err = math.dist((b[0], b[1], b[2]), (b[ref[0]], b[ref[1]], b[ref[2]]))
                plots["position_error_m"] = json_number(err)
            for i, c in enumerate(COMMAND_NAMES):
                v, lim = b[10 + i], self.layout.limits.get(n, DEFAULT_LIMITS)[c]
                plots[c] = json_number(v)
                plots[f"{c}_limit"] = lim
                plots[f"{c}_at_limit"] = int(abs(v) >= lim) if math.isfinite(v) else None
            for c in TRIGGER_FIELDS:
                if c in state:
                    plots[c] = state[c]
            cast = casts.get(n)
            plots["broadcast"] = 1 if cast else 0
            plots["broadcasts_per_s"] = len(self.recent[n]) / (self.window * self.layout.step)
            self.plots[n].log(json.dumps(plots), log_time=ns)
            if cast:
                msg = {"t": t, "k": k, "copies": cast[0], "bytes": cast[1]}
                for c in ("trigger_error", "trigger_threshold"):
                    if c in state:
                        msg[c] = state[c]
                self.casts[n].log(json.dumps(msg), log_time=ns)
