"""The agent of one vehicle: the stepwise API the hosts drive (docs/architecture.md, "The agent").

``make_agent(config)`` builds a ``LeaderAgent`` or a ``FollowerAgent`` from a plain, JSON-able dict
(it crosses Zenoh). ``step(k, t, measurement, inbox) -> (command, outbox)``: pure and transport-free.

Config schema (every key is checked by ``validate_agent_config``; units in brackets):

    {"name": "F1",                    # vehicle name, the source of its messages
     "role": "leader" | "follower",
     "step": 0.01,                    # communication step h [s]
     "tracking": {"method": "fosmo-fotsmc", ...},   # agents/tracking.py (default: fosmo-fotsmc)
     "trigger": {"type": "periodic" | "static" | "dynamic", ...},   # agents/triggers.py
                                      # (default: periodic, every step); "planned" for the
                                      # leader only, "predictive" for followers only
     # leader only
     "trajectory": {"type": "figure8_helix", ...},  # agents/trajectory.py (required)
     # follower only; the orchestrator fills neighbours/leader_weight/offsets from the scenario
     "neighbours": {"F2": 1.0},       # a_ij over the links that are up
     "leader_weight": 1.0,            # a_i0 (0: not linked to the leader)
     "offsets": {"F1": [-3, 6, 0], "F2": [-3, 0, 0], ...},   # d_i0 [m] (leader path frame)
     "consensus": {"k_ij": 1.0,       # [1/s]
                   "k_i0": 1.0,       # [1/s]
                   "own": "held" | "current",               # Eq. 39 (default) | Eq. 34
                   "hold": "zero_order" | "first_order",   # how broadcast values are held
                   "offset_feedforward": true,              # + d/dt(R_i0 d_i0)
                   "leader_timeout": 1.0,                   # [s] age of a usable leader message
                   "initial_reference": "own_position" | [x, y, z],
                   "restart_trigger_on_formation": false,  # restart exp(-k_chi2 t) at a formation event
                   "max_correction_speed": null}}          # [m/s] saturate the coupling terms (none)

The leader tracks its trajectory eta_0(t) and broadcasts (position eta_0, velocity eta0_dot, path
heading psi_0, role "leader") whenever its trigger fires (periodic by default; with another trigger
its error is the distance between the linear extrapolation of its last broadcast and eta_0(t)).
With the ``planned`` trigger it broadcasts its path as a compact plan message (agents/trajectory.py
``plan_message``) at its first step, with every heartbeat and at the step after a path change (a
``set_parameter`` event on ``trajectory.<key>``: reason "plan_change"), and otherwise a compact
sample of eta_0 (position, velocity, acceleration, heading) only when eta_0(t) is ``chi`` or more off
what the receivers evaluate (``planned_estimate`` of the plan and its last sample); its trigger
error is that distance. A formation change does not change the plan (the offsets reach the
followers in the orchestrator's formation event).
A follower runs the consensus generator (agents/consensus.py) on its inbox, broadcasts its virtual
reference when its trigger fires, and tracks the virtual reference.

Events (``apply_event``, before the step they belong to): "topology" {"neighbours", "leader_weight"}
(followers; the leader listens to nobody), "formation" {"offsets"} (followers), "set_parameter"
{"key", "value"} with key "consensus.k_ij", "consensus.k_i0", "consensus.leader_timeout",
"consensus.max_correction_speed" (followers), "trajectory.<numeric key of the path type>" (the
leader: a path change) or "trigger.<numeric key of the trigger type>".

Diagnostics (``diagnostic_names``, the same for both roles): ref_x, ref_y, ref_z [m], ref_vx, ref_vy,
ref_vz [m/s] (the reference the tracker follows: eta_0 for the leader, eta_ri for a follower),
consensus_error [m] (||eta_ri - (eta_0 + R_i0 d_i0)|| with the follower's leader estimate; 0 for the
leader, nan without a fresh leader estimate), trigger_error [m], trigger_threshold [m] (0 for
periodic), triggered (0/1), then the tracker's diagnostics (agents/tracking.py).
"""

from __future__ import annotations

import copy
import logging
import math
import sys
from collections.abc import Sequence

import numpy as np

from agents import kernels as kn
from agents.consensus import (
    HOLD_MODES,
    OWN_MODES,
    ConsensusGenerator,
    FusedFollower,
    diagnostics_reader,
    fired_record,
    load_trigger,
    pack_measurement,
)
from agents.messages import (
    AgentEvent,
    Command,
    Measurement,
    ReferenceMessage,
    compact_sample,
    reference_message,
)
from agents.tracking import make_tracker, validate_tracking_config
from agents.trajectory import (
    TRAJECTORY_TYPES,
    make_trajectory,
    plan_message,
    plan_trajectory,
    planned_estimate,
    validate_trajectory_config,
)
from agents.triggers import (
    FOLLOWER_ONLY,
    LEADER_ONLY,
    TEXT_KEYS,
    TriggerRecord,
    make_trigger,
    validate_trigger_config,
)

log = logging.getLogger(__name__)

ROLES: tuple[str, ...] = ("leader", "follower")
COMMON_KEYS: tuple[str, ...] = ("name", "role", "step", "tracking", "trigger")
LEADER_KEYS: tuple[str, ...] = (*COMMON_KEYS, "trajectory")
FOLLOWER_KEYS: tuple[str, ...] = (*COMMON_KEYS, "neighbours", "leader_weight", "offsets", "consensus")
CONSENSUS_DEFAULTS: dict = {
    "k_ij": 1.0,
    "k_i0": 1.0,
    "own": "held",
    "hold": "zero_order",
    "offset_feedforward": True,
    "leader_timeout": 1.0,
    "initial_reference": "own_position",
    "restart_trigger_on_formation": False,
    "max_correction_speed": None,
    "max_heading_rate": 0.3,
}
"""k_ij, k_i0 [1/s], leader_timeout [s]: not given by the paper (docs/paper-notes.md)."""
DEFAULT_TRACKING: dict = {"method": "fosmo-fotsmc"}
DEFAULT_TRIGGER: dict = {"type": "periodic", "every": 1}
AGENT_DIAGNOSTICS: tuple[str, ...] = (
    "ref_x",
    "ref_y",
    "ref_z",
    "ref_vx",
    "ref_vy",
    "ref_vz",
    "consensus_error",
    "trigger_error",
    "trigger_threshold",
    "triggered",
)
SETTABLE_CONSENSUS: tuple[str, ...] = ("k_ij", "k_i0", "leader_timeout", "max_correction_speed")


# ------------------------------------------------------------------------------------------ validation
def _number(where: str, key: str, value, *, lo: float | None = None, lo_open: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not abs(value) <= sys.float_info.max:
        raise ValueError(f"{where}: key '{key}' = {value!r} is not a finite number")
    if lo is not None and (value < lo or (lo_open and value == lo)):
        raise ValueError(f"{where}: key '{key}' = {value!r} must be {'>' if lo_open else '>='} {lo}")
    return float(value)


def _vector3(where: str, key: str, value) -> list[float]:
    if not isinstance(value, list | tuple) or len(value) != 3:
        raise ValueError(f"{where}: key '{key}' = {value!r} must be a list of 3 numbers [x, y, z] [m]")
    return [_number(where, f"{key}[{i}]", v) for i, v in enumerate(value)]


def _validate_consensus(config, where: str) -> dict:
    if not isinstance(config, dict):
        raise ValueError(f"{where}: key 'consensus' = {config!r} must be a table")
    unknown = sorted(set(config) - set(CONSENSUS_DEFAULTS))
    if unknown:
        raise ValueError(
            f"{where}: unknown key(s) {['consensus.' + u for u in unknown]}; valid keys: "
            f"{', '.join('consensus.' + k for k in CONSENSUS_DEFAULTS)}"
        )
    out = {**CONSENSUS_DEFAULTS, **config}
    for key in ("k_ij", "k_i0"):
        out[key] = _number(where, f"consensus.{key}", out[key], lo=0.0)
    out["leader_timeout"] = _number(
        where, "consensus.leader_timeout", out["leader_timeout"], lo=0.0, lo_open=True
    )
    out["max_heading_rate"] = _number(
        where, "consensus.max_heading_rate", out["max_heading_rate"], lo=0.0, lo_open=True
    )
    if out["max_correction_speed"] is not None:
        out["max_correction_speed"] = _number(
            where, "consensus.max_correction_speed", out["max_correction_speed"], lo=0.0, lo_open=True
        )
    if out["own"] not in OWN_MODES:
        raise ValueError(
            f"{where}: key 'consensus.own' = {out['own']!r} is not valid; valid: {', '.join(OWN_MODES)}"
        )
    if out["hold"] not in HOLD_MODES:
        raise ValueError(
            f"{where}: key 'consensus.hold' = {out['hold']!r} is not valid; valid: {', '.join(HOLD_MODES)}"
        )
    for key in ("offset_feedforward", "restart_trigger_on_formation"):
        if not isinstance(out[key], bool):
            raise ValueError(f"{where}: key 'consensus.{key}' = {out[key]!r} must be true or false")
    init = out["initial_reference"]
    if isinstance(init, str):
        if init != "own_position":
            raise ValueError(
                f"{where}: key 'consensus.initial_reference' = {init!r} is not valid; "
                "valid: 'own_position' or [x, y, z] [m]"
            )
    else:
        out["initial_reference"] = _vector3(where, "consensus.initial_reference", init)
    return out


def validate_agent_config(config: dict, where: str = "agent") -> dict:
    """Check an agent config (module docstring); return it resolved (defaults filled in).

    Raises ValueError whose message starts with ``where`` and names the key, the bad value and what
    is valid.
    """
    if not isinstance(config, dict):
        raise ValueError(f"{where}: expected a table (dict), got {config!r}")
    role = config.get("role")
    if role not in ROLES:
        raise ValueError(f"{where}: key 'role' = {role!r} is not valid; valid: {', '.join(ROLES)}")
    valid = LEADER_KEYS if role == "leader" else FOLLOWER_KEYS
    unknown = sorted(set(config) - set(valid))
    if unknown:
        other = FOLLOWER_KEYS if role == "leader" else LEADER_KEYS
        hint = [u for u in unknown if u in other]
        other_role = "follower" if role == "leader" else "leader"
        extra = f" ({', '.join(hint)} only for the {other_role} role)" if hint else ""
        raise ValueError(
            f"{where}: unknown key(s) {unknown} for role '{role}'{extra}; valid keys: {', '.join(valid)}"
        )
    name = config.get("name")
    if not isinstance(name, str) or not name:
        raise ValueError(f"{where}: key 'name' = {name!r} must be a non-empty string (the vehicle name)")
    if "step" not in config:
        raise ValueError(f"{where}: key 'step' (communication step h [s]) is required")
    h = _number(where, "step", config["step"], lo=0.0, lo_open=True)
    out: dict = {"name": name, "role": role, "step": h}
    out["tracking"] = copy.deepcopy(config.get("tracking", DEFAULT_TRACKING))
    validate_tracking_config(out["tracking"], f"{where}: tracking")
    out["trigger"] = validate_trigger_config(
        copy.deepcopy(config.get("trigger", DEFAULT_TRIGGER)), f"{where}: trigger"
    )
    kind = out["trigger"]["type"]
    if (kind in LEADER_ONLY and role != "leader") or (kind in FOLLOWER_ONLY and role != "follower"):
        only = "leader" if kind in LEADER_ONLY else "follower"
        raise ValueError(
            f"{where}: trigger: key 'type' = {kind!r} is only for the {only} role (this agent is a {role})"
        )
    if role == "leader":
        if "trajectory" not in config:
            raise ValueError(
                f"{where}: key 'trajectory' is required for the leader (e.g. {{'type': 'figure8_helix'}})"
            )
        out["trajectory"] = validate_trajectory_config(
            copy.deepcopy(config["trajectory"]), f"{where}: trajectory"
        )
        return out
    neighbours = config.get("neighbours", {})
    if not isinstance(neighbours, dict):
        raise ValueError(f"{where}: key 'neighbours' = {neighbours!r} must be a table {{follower: a_ij}}")
    out["neighbours"] = {}
    for n, a in neighbours.items():
        if n == name:
            raise ValueError(f"{where}: key 'neighbours.{n}' names the vehicle itself")
        out["neighbours"][n] = _number(where, f"neighbours.{n}", a, lo=0.0)
    out["leader_weight"] = _number(where, "leader_weight", config.get("leader_weight", 0.0), lo=0.0)
    offsets = config.get("offsets")
    if not isinstance(offsets, dict):
        raise ValueError(
            f"{where}: key 'offsets' = {offsets!r} must be a table {{follower: [dx, dy, dz]}} [m]"
        )
    out["offsets"] = {n: _vector3(where, f"offsets.{n}", d) for n, d in offsets.items()}
    for n in (name, *out["neighbours"]):
        if n not in out["offsets"]:
            raise ValueError(
                f"{where}: key 'offsets.{n}' is missing: the follower needs d_i0 of itself and "
                f"of each neighbour; offsets given for: {', '.join(out['offsets']) or 'none'}"
            )
    out["consensus"] = _validate_consensus(copy.deepcopy(config.get("consensus", {})), where)
    return out


def settable_keys(resolved: dict) -> tuple[str, ...]:
    """The keys a ``set_parameter`` event may change on an agent of the resolved config ``resolved``
    (as ``Agent.apply_event`` takes them): a follower's ``consensus.<key>`` of SETTABLE_CONSENSUS,
    the leader's ``trajectory.<key>`` for the numeric keys of its path type, and ``trigger.<key>``
    for the numeric keys of its trigger type."""
    if resolved["role"] == "follower":
        keys = [f"consensus.{k}" for k in SETTABLE_CONSENSUS]
    else:
        keys = [f"trajectory.{k}" for k, v in resolved["trajectory"].items() if isinstance(v, float)]
    return (*keys, *(f"trigger.{k}" for k in resolved["trigger"] if k not in TEXT_KEYS))


def apply_set_parameter(resolved: dict, key: object, value: object, where: str = "set_parameter") -> dict:
    """The resolved config after a ``set_parameter`` event {key, value}, checked by
    ``validate_agent_config`` as the agent checks it when the event fires: so a scenario's events
    can be checked before the run. Raises ValueError naming ``where``, the key and what is valid."""
    valid = settable_keys(resolved)
    if key not in valid:
        raise ValueError(f"{where}: set_parameter key {key!r} is not valid; valid: {', '.join(valid)}")
    section, sub = str(key).split(".", 1)
    changed = copy.deepcopy(resolved)
    changed[section][sub] = value
    return validate_agent_config(changed, where)


# ----------------------------------------------------------------------------------------------- agents
_NEW = tuple.__new__  # _NEW(Command, (u, q, r)): a Command without its Python __new__ (a hot path)


class Agent:
    """Common part of both roles: tracker, trigger, diagnostics, events."""

    role: str = ""

    def __init__(self, config: dict) -> None:
        self.config = config
        self.name: str = config["name"]
        self.h: float = config["step"]
        self.tracker = make_tracker(config["tracking"], self.h, where=f"{self.name}: tracking")
        self.trigger = make_trigger(config["trigger"], where=f"{self.name}: trigger")
        self.diagnostic_names: tuple[str, ...] = (*AGENT_DIAGNOSTICS, *self.tracker.diagnostic_names)
        self._diag: tuple[float, ...] = (0.0,) * len(AGENT_DIAGNOSTICS)
        self.records: list[TriggerRecord] = []  # every broadcast decision that fired

    def reset(self) -> None:
        self.tracker.reset()
        self.trigger.reset()
        self._diag = (0.0,) * len(AGENT_DIAGNOSTICS)
        self.records = []

    def apply_event(self, event: AgentEvent) -> None:
        if event.kind == "set_parameter":
            self._set_parameter(event.data)
        elif event.kind in ("topology", "formation"):
            self._apply_network_event(event)
        else:
            raise ValueError(
                f"{self.name}: event kind {event.kind!r} is not valid; "
                "valid: topology, formation, set_parameter"
            )

    def _apply_network_event(self, event: AgentEvent) -> None:
        log.debug("%s (%s) ignores a %s event", self.name, self.role, event.kind)

    def _set_parameter(self, data: dict) -> None:
        key, value = data.get("key"), data.get("value")
        if isinstance(key, str) and key.startswith("trigger."):
            sub = key.split(".", 1)[1]
            cfg = {k: v for k, v in self.config["trigger"].items()}
            if sub in TEXT_KEYS or sub not in cfg:
                raise ValueError(
                    f"{self.name}: set_parameter key {key!r} is not valid; valid: "
                    + ", ".join(f"trigger.{k}" for k in cfg if k not in TEXT_KEYS)
                )
            cfg[sub] = value
            cfg = validate_trigger_config(cfg, f"{self.name}: set_parameter")
            self.config["trigger"] = cfg
            setattr(self.trigger, sub, cfg[sub])
            return
        self._set_other_parameter(key, value)

    def _set_other_parameter(self, key, value) -> None:
        valid = ", ".join(f"trigger.{k}" for k in self.config["trigger"] if k not in TEXT_KEYS)
        raise ValueError(f"{self.name}: set_parameter key {key!r} is not valid; valid: {valid}")

    def diagnostics(self) -> tuple[float, ...]:
        """Values in the order of ``diagnostic_names`` (after ``step``)."""
        return self._diag + self.tracker.diagnostics()

    def _record(self, rec: TriggerRecord, ref, deviation: float) -> None:
        if rec.fired:
            self.records.append(rec)
        p, v = ref.position, ref.velocity
        self._diag = (
            p[0],
            p[1],
            p[2],
            v[0],
            v[1],
            v[2],
            deviation,
            rec.error_norm,
            rec.threshold,
            1.0 if rec.fired else 0.0,
        )


class FusedLeader:
    """A leader's step (its path at t, the trigger error and decision, the broadcast values, the
    tracker, the diagnostics) as one compiled call (agents.kernels ``_leader_step``): the same
    operations as ``LeaderAgent.step``, for a periodic, static or dynamic trigger and a compiled
    tracker (``make`` says None otherwise: the planned trigger stays on the reference). The path is
    evaluated by the plain-float functions of agents/trajectory.py, compiled. The trigger's last_k,
    last_t and count live in the array and are updated on the trigger at each broadcast, its chi
    at each step;
    ``load`` takes the path's and the trigger's parameters again (after an event)."""

    def __init__(self, name: str, tracker) -> None:
        self.name, self._tracker = name, tracker
        self._T, self._C = tracker.arrays()
        self._inputs = memoryview(self._T[kn.T_I : kn.T_Z]).cast("B")
        self._step = kn.compiled("_leader_step")
        self._B = np.zeros(kn.B_O)  # L (with the trigger's F_* slots), then D
        self._L, self.D = self._B[: kn.F_SIZE], self._B[kn.B_D : kn.B_O]
        self.diagnostics = diagnostics_reader(self.D)  # the diagnostics after a step, a tuple
        # compiled (or loaded from the cache) here, in the thread that builds the agent
        # (agents.kernels module docstring), on scratch copies
        self._step(self._B.copy(), self._T.copy(), self._C, 0, 0.0)

    @classmethod
    def make(cls, name: str, trigger, tracker) -> FusedLeader | None:
        """The fused step of these parts (tracker: its agents.tracker_kernel.TrackerKernel or None), or None
        where it does not cover them (class docstring)."""
        if tracker is None or trigger.type not in kn.TRIGGER_CODES:
            return None
        return cls(name, tracker)

    def reset(self, kind: str, trajectory, trigger) -> None:
        """After the trigger's and the tracker's reset: no broadcast yet; the parameters loaded."""
        L = self._L
        L[:] = 0.0
        L[kn.F_TWO] = 2.0
        self.load(kind, trajectory, trigger)

    def load(self, kind: str, trajectory, trigger) -> None:
        """The path's (type ``kind`` of TRAJECTORY_TYPES) and the trigger's parameters into L."""
        L = self._L
        L[kn.L_PATH] = TRAJECTORY_TYPES.index(kind)
        L[kn.L_PARAMS : kn.L_PARAMS + 6] = trajectory.parameters()
        load_trigger(L, trigger)
        self.trigger, self._dynamic = trigger, trigger.type == "dynamic"

    def step(self, k: int, t: float, measurement) -> tuple[float, float, float, int]:
        """(tau_u, tau_q, tau_r, the trigger's reason code: agents.kernels.REASONS) at step k;
        the diagnostics in ``D``."""
        pack_measurement(self._inputs, 0, *measurement)
        out = self._step(self._B, self._T, self._C, k, t)
        self._tracker.count_step()
        if self._dynamic:  # chi_k moves at every check: the trigger's kept current
            self.trigger.chi = float(self._L[kn.F_CHIPREV])
        return out

    def broadcast(self, k: int, t: float, reason: int) -> tuple[ReferenceMessage, TriggerRecord]:
        """The message and the trigger record of a step that fired; the trigger's state updated as
        ``Trigger.check`` updates it when it fires (the kernel did the same in the array)."""
        d = self.diagnostics()
        heading = float(self._L[kn.L_MHEAD])
        message = reference_message(
            self.name, k, t, (d[0], d[1], d[2]), (d[3], d[4], d[5]), heading, "leader"
        )
        trig = self.trigger
        trig.last_k, trig.last_t = k, t
        trig.count += 1
        return message, fired_record(k, t, reason, d)


class LeaderAgent(Agent):
    """Tracks the reference path eta_0(t) and broadcasts it (position, velocity, path heading)."""

    role = "leader"

    def __init__(self, config: dict) -> None:
        super().__init__(config)
        self.trajectory = make_trajectory(config["trajectory"], where=f"{self.name}: trajectory")
        # the whole step in one compiled call where the kernels cover it (FusedLeader)
        self._fused = FusedLeader.make(self.name, self.trigger, self.tracker.compiled)
        self.reset()

    @property
    def fused(self) -> bool:
        """Whether the step runs as one compiled call (``FusedLeader``)."""
        return self._fused is not None

    def reset(self) -> None:
        super().reset()
        if self._fused is not None:
            self._fused.reset(self.config["trajectory"]["type"], self.trajectory, self.trigger)
        self._last: ReferenceMessage | None = None
        self._plan = None  # planned trigger: (the plan message in force, its trajectory)
        self._sample: ReferenceMessage | None = None  # the last deviation sample after that plan
        self._replan = False  # the path changed: broadcast the plan at the next step

    def _set_other_parameter(self, key, value) -> None:
        sub = key.split(".", 1)[1] if isinstance(key, str) and key.startswith("trajectory.") else None
        if sub is None or f"trajectory.{sub}" not in settable_keys(self.config):
            valid = ", ".join(settable_keys(self.config))
            raise ValueError(f"{self.name}: set_parameter key {key!r} is not valid; valid: {valid}")
        cfg = validate_trajectory_config(
            {**self.config["trajectory"], sub: value}, f"{self.name}: set_parameter"
        )
        self.config["trajectory"] = cfg
        self.trajectory = make_trajectory(cfg, where=f"{self.name}: trajectory")
        self._replan = True

    def apply_event(self, event: AgentEvent) -> None:
        super().apply_event(event)
        if self._fused is not None:
            self._fused.load(self.config["trajectory"]["type"], self.trajectory, self.trigger)

    def diagnostics(self) -> tuple[float, ...]:
        if self._fused is not None:
            return self._fused.diagnostics()
        return super().diagnostics()

    def _step_planned(self, k: int, t: float, ref) -> tuple[TriggerRecord, list[ReferenceMessage]]:
        """The planned trigger's decision at step k and what it sends (module docstring)."""
        plan = self._plan
        err = 0.0
        if plan is not None:
            p = planned_estimate(plan[1], plan[0].t, t, self._sample).position
            R = ref.position
            err = math.sqrt((p[0] - R[0]) ** 2 + (p[1] - R[1]) ** 2 + (p[2] - R[2]) ** 2)
        if self._replan and plan is not None:
            rec = self.trigger.force(k, t, "plan_change", err)
        else:
            rec = self.trigger.check(k, t, err)
        self._replan = False
        if not rec.fired:
            return rec, []
        if rec.reason == "threshold":
            v = ref.velocity
            msg = compact_sample(
                self.name, k, t, ref.position, v, ref.acceleration, math.atan2(v[1], v[0]), "leader"
            )
            self._sample = msg
            return rec, [msg]
        msg = plan_message(self.name, k, self.config["trajectory"], where=f"{self.name}: trajectory")
        if plan is None or msg.plan != plan[0].plan:  # a new plan; a heartbeat repeats the one in force
            self._plan = (msg, plan_trajectory(msg))
            self._sample = None
        return rec, [msg]

    def step(
        self, k: int, t: float, measurement: Measurement, inbox: Sequence[ReferenceMessage]
    ) -> tuple[Command, list[ReferenceMessage]]:
        fused = self._fused
        if fused is not None:
            u, q, r, reason = fused.step(k, t, measurement)
            if not reason:
                return _NEW(Command, (u, q, r)), []
            message, record = fused.broadcast(k, t, reason)
            self._last = message
            self.records.append(record)
            return _NEW(Command, (u, q, r)), [message]
        ref = self.trajectory.reference(t)
        if self.trigger.type == "planned":
            rec, outbox = self._step_planned(k, t, ref)
            self._record(rec, ref, 0.0)
            return self.tracker.step(t, ref, measurement), outbox
        last = self._last
        if last is None:
            err = 0.0
        else:
            dt = t - last.t
            P, V, R = last.position, last.velocity, ref.position
            # sum() over i of the squares, written out: the same operations in the same order
            err = math.sqrt(
                (P[0] + V[0] * dt - R[0]) ** 2
                + (P[1] + V[1] * dt - R[1]) ** 2
                + (P[2] + V[2] * dt - R[2]) ** 2
            )
        rec = self.trigger.check(k, t, err)
        outbox: list[ReferenceMessage] = []
        if rec.fired:
            v = ref.velocity
            msg = ReferenceMessage(
                source=self.name,
                step=k,
                t=t,
                position=ref.position,
                velocity=v,
                heading=math.atan2(v[1], v[0]),
                role="leader",
            )
            self._last = msg
            outbox.append(msg)
        self._record(rec, ref, 0.0)
        return self.tracker.step(t, ref, measurement), outbox


class FollowerAgent(Agent):
    """Consensus virtual reference (Eq. 34/39) + event-triggered broadcast + tracking of eta_ri."""

    role = "follower"

    def __init__(self, config: dict) -> None:
        super().__init__(config)
        c = config["consensus"]
        self.consensus = ConsensusGenerator(
            self.name,
            self.h,
            neighbours=config["neighbours"],
            leader_weight=config["leader_weight"],
            offsets=config["offsets"],
            k_ij=c["k_ij"],
            k_i0=c["k_i0"],
            own=c["own"],
            hold=c["hold"],
            offset_feedforward=c["offset_feedforward"],
            leader_timeout=c["leader_timeout"],
            initial_reference=c["initial_reference"],
            max_correction_speed=c["max_correction_speed"],
            max_heading_rate=c["max_heading_rate"],
            predictor=config["trigger"].get("predictor")
            if config["trigger"]["type"] == "predictive"
            else None,
        )
        # the whole step in one compiled call where the kernels cover it (agents/consensus.py)
        self._fused = FusedFollower.make(self.consensus, self.trigger, self.tracker.compiled)
        self.reset()

    def reset(self) -> None:
        super().reset()
        self.consensus.reset()
        self._restart_pending = False
        if self._fused is not None:
            self._fused.reset()

    def apply_event(self, event: AgentEvent) -> None:
        super().apply_event(event)
        if self._fused is not None:
            self._fused.load()

    def diagnostics(self) -> tuple[float, ...]:
        if self._fused is not None:
            return self._fused.diagnostics()
        return super().diagnostics()

    @property
    def fused(self) -> bool:
        """Whether the step runs as one compiled call (agents/consensus.py ``FusedFollower``)."""
        return self._fused is not None

    def virtual_reference(self) -> list[float] | None:
        """eta_ri(t_k + h) [m] after a step (None before the first)."""
        return self._fused.eta() if self._fused is not None else self.consensus.eta

    def _apply_network_event(self, event: AgentEvent) -> None:
        data = event.data
        if event.kind == "topology":
            neighbours = data.get("neighbours", self.consensus.neighbours)
            weight = data.get("leader_weight", self.consensus.leader_weight)
            where = f"{self.name}: topology event"
            checked = {n: _number(where, f"neighbours.{n}", a, lo=0.0) for n, a in neighbours.items()}
            for n in checked:
                if n not in self.consensus.offsets and n != self.name:
                    raise ValueError(
                        f"{where}: neighbour {n!r} has no formation offset; known: "
                        f"{', '.join(self.consensus.offsets)}"
                    )
            self.consensus.set_topology(checked, _number(where, "leader_weight", weight, lo=0.0))
        else:
            where = f"{self.name}: formation event"
            offsets = data.get("offsets")
            if not isinstance(offsets, dict):
                raise ValueError(
                    f"{where}: key 'offsets' = {offsets!r} must be a table {{follower: [dx, dy, dz]}} [m]"
                )
            self.consensus.set_offsets({n: _vector3(where, f"offsets.{n}", d) for n, d in offsets.items()})
            if self.config["consensus"]["restart_trigger_on_formation"]:
                self._restart_pending = True

    def _set_other_parameter(self, key, value) -> None:
        sub = key.split(".", 1)[1] if isinstance(key, str) and key.startswith("consensus.") else None
        if sub in SETTABLE_CONSENSUS:
            value = _number(
                f"{self.name}: set_parameter",
                key,
                value,
                lo=0.0,
                lo_open=sub in ("leader_timeout", "max_correction_speed"),
            )
            setattr(self.consensus, sub, value)
            return
        valid = [f"consensus.{k}" for k in SETTABLE_CONSENSUS]
        valid += [f"trigger.{k}" for k in self.config["trigger"] if k not in TEXT_KEYS]
        raise ValueError(f"{self.name}: set_parameter key {key!r} is not valid; valid: {', '.join(valid)}")

    def step(
        self, k: int, t: float, measurement: Measurement, inbox: Sequence[ReferenceMessage]
    ) -> tuple[Command, list[ReferenceMessage]]:
        fused = self._fused
        if self._restart_pending:
            self.trigger.restart(t)
            self._restart_pending = False
            if fused is not None:
                fused.load()
        if fused is not None:
            if not inbox or fused.receive(inbox):
                u, q, r, reason = fused.step(k, t, measurement)
                if not reason:
                    return _NEW(Command, (u, q, r)), []
                message, record = fused.broadcast(k, t, reason)
                self.records.append(record)
                return _NEW(Command, (u, q, r)), [message]
            fused.hand_back()  # a plan (nothing of the inbox taken): the generator's own step from here on
            self._fused = None
        m = measurement
        out = self.consensus.step(k, t, inbox, self.trigger, (m.x, m.y, m.z))
        self._record(out.record, out.reference, out.deviation)
        command = self.tracker.step(t, out.reference, m)
        return command, ([out.message] if out.message is not None else [])


def make_agent(config: dict) -> Agent:
    """Validate ``config`` (module docstring) and build the agent of its role."""
    resolved = validate_agent_config(
        config, where=f"agent {config.get('name', '?')!r}" if isinstance(config, dict) else "agent"
    )
    return LeaderAgent(resolved) if resolved["role"] == "leader" else FollowerAgent(resolved)
