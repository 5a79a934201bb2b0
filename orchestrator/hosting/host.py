"""Where the agents run: the AgentHost protocol and the in-process host.

The master talks to every host the same way (docs/architecture.md, "The hosts"). The in-process
host holds the very same agent objects (``agents.agent.make_agent(config)``) that an agent process
holds, and calls them in the same order as the agent runtime does for each request:

1. ``agent.apply_event(event)`` for each event of the request, in order;
2. ``command, outbox = agent.step(k, t, measurement, inbox)``;
3. ``diagnostics = agent.diagnostics()``;

so a run gives bit-identical results in-process and in processes. Configurations are passed through
a JSON round trip first, exactly what crosses Zenoh, so the agents see the same types (lists, not
tuples) in both modes.
"""

from __future__ import annotations

import json
import logging
import struct
import time
from collections.abc import Sequence
from math import isfinite
from typing import Any, Protocol

from agents.agent import make_agent
from agents.messages import Command, Measurement, StepReply, StepRequest

log = logging.getLogger(__name__)


class AgentFailure(Exception):  # noqa: N818 - the contract's name
    """An agent died, hung or raised at step k.

    ``replies`` holds the replies of the other agents that did answer step k (the master uses them
    under the "continue" policy and asks only the agents missing from it again).
    """

    def __init__(
        self,
        vehicle: str,
        k: int,
        reason: str,
        replies: dict[str, StepReply] | None = None,
        others: dict[str, str] | None = None,
    ):
        super().__init__(f"agent {vehicle!r} failed at step {k}: {reason}")
        self.vehicle = vehicle
        self.k = k
        self.reason = reason
        self.replies: dict[str, StepReply] = dict(replies or {})
        # the other agents that failed at the same step (e.g. of the same process), with their reasons
        self.others: dict[str, str] = dict(others or {})


class AgentHost(Protocol):
    """A place where the agents of a run live (in-process, spawned processes, external processes)."""

    def start(self, configs: dict[str, dict]) -> None:
        """Create every agent from its config; returns after the startup barrier."""

    def exchange(self, requests: dict[str, StepRequest]) -> dict[str, StepReply]:
        """Hand each named agent its request for step k; return every reply (raises AgentFailure)."""

    def diagnostic_names(self) -> dict[str, tuple[str, ...]]:
        """Each agent's diagnostic names (fixed for its life), after start."""

    def step_times(self) -> dict[str, float]:
        """Mean wall time per step [s] of each vehicle (in-process) or agent process (labelled by
        its vehicles, ``F1+F2``: request sent to reply in) since the last call."""

    def kill(self, name: str) -> None:
        """Kill one agent (the kill_agent event); the next exchange with it raises AgentFailure."""

    def close(self) -> None:
        """Release everything; safe to call twice."""

    def __enter__(self) -> AgentHost: ...

    def __exit__(self, *exc) -> None: ...


def non_finite_command(command, k: int) -> str:
    """The failure reason of an agent whose command at step k is not finite (every host says it so)."""
    return f"its agent sent a non-finite command {tuple(command)} (step {k})"


def wire_config(config: dict) -> dict:
    """The config as an agent process receives it (a JSON round trip: floats exact, tuples -> lists)."""
    return json.loads(json.dumps(config))


def _replies(k: int, commands: dict, diagnostics: dict, sent: list) -> dict[str, StepReply]:
    """The StepReply of each agent stepped (``InProcessHost._step``'s results: exchange's replies,
    or an AgentFailure's, those stepped so far), in stepping order."""
    outboxes, new = dict(sent), tuple.__new__
    return {n: new(StepReply, (k, c, outboxes.get(n, ()), diagnostics[n])) for n, c in commands.items()}


def _float_converter(n: int):
    """``tuple(map(float, values))`` for the n diagnostics of an agent, by a struct round trip of n
    doubles: the same values (both take each value's ``__float__``; a double round-trips bit for
    bit, as over the wire) in two C calls instead of n; anything else (another count, a value that
    only ``float()`` parses) falls back to ``map(float, ...)``."""
    codec = struct.Struct(f"={n}d")
    pack, unpack = codec.pack, codec.unpack

    def to_floats(values) -> tuple[float, ...]:
        try:
            return unpack(pack(*values))
        except struct.error:
            return tuple(map(float, values))

    return to_floats


class StepTimes:
    """Wall time per step of each vehicle or agent process, summed until ``take`` (the progress bar's
    slow-vehicle display); timing only: nothing of it reaches the agents or the results."""

    def __init__(self) -> None:
        self._sums: dict[str, list[float]] = {}  # label -> [seconds, steps] since the last take

    def entry(self, label: str) -> list[float]:
        """The label's [seconds, steps] since the last ``take``, to add to in place (a hot loop's
        way to ``add`` without a call); the same list for the label's whole life."""
        entry = self._sums.get(label)
        if entry is None:
            entry = self._sums[label] = [0.0, 0.0]
        return entry

    def add(self, label: str, seconds: float) -> None:
        entry = self.entry(label)
        entry[0] += seconds
        entry[1] += 1.0

    def take(self) -> dict[str, float]:
        """Mean seconds per step of each label since the last call (then forgotten)."""
        means = {label: total / count for label, (total, count) in self._sums.items() if count}
        for entry in self._sums.values():
            entry[0] = entry[1] = 0.0
        return means


class InProcessHost:
    """Hosts the agent objects in the orchestrator's process (``--agents inprocess``)."""

    def __init__(self) -> None:
        self._agents: dict[str, object] = {}
        self._floats: dict[str, object] = {}  # per agent: diagnostics -> tuple of floats
        self._slots: dict[str, tuple] = {}  # per agent: (agent, its float converter, its step time)
        self._killed: set[str] = set()
        self._times = StepTimes()

    def __enter__(self) -> InProcessHost:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def start(self, configs: dict[str, dict]) -> None:
        for name, config in configs.items():
            self.add_agent(name, make_agent(wire_config(config)))
        log.debug("in-process host started %d agents", len(self._agents))

    def add_agent(self, name: str, agent: Any) -> None:
        """Host an agent built elsewhere (``start`` builds them from their configs)."""
        self._agents[name] = agent
        self._floats[name] = _float_converter(len(agent.diagnostic_names))
        self._slots[name] = (agent, self._floats[name], self._times.entry(name))

    def diagnostic_names(self) -> dict[str, tuple[str, ...]]:
        return {name: tuple(agent.diagnostic_names) for name, agent in self._agents.items()}

    def step_times(self) -> dict[str, float]:
        return self._times.take()

    def kill(self, name: str) -> None:
        if name not in self._agents:
            raise KeyError(f"kill: no agent {name!r}; agents: {list(self._agents)}")
        self._killed.add(name)

    def exchange(self, requests: dict[str, StepRequest]) -> dict[str, StepReply]:
        if self._killed or not requests.keys() <= self._slots.keys():  # one C-level test when all is well
            self._check_requests(requests)
        names = list(requests)
        measurements = {n: r.measurement for n, r in requests.items()}
        inboxes = {n: r.inbox for n, r in requests.items()}
        events = {n: r.events for n, r in requests.items() if r.events}
        k = requests[names[0]].k if names else 0
        t = requests[names[0]].t if names else 0.0
        return _replies(k, *self._step(k, t, measurements, inboxes, events, names))

    def step_all(
        self,
        k: int,
        t: float,
        measurements: dict[str, Any],
        inboxes: dict[str, tuple],
        events: dict[str, tuple],
        names: Sequence[str],
    ) -> tuple[dict, dict, list] | None:
        """The step of the agents ``names`` (in that order) without a StepRequest or StepReply:
        ``measurements`` (each vehicle's 10 values), ``inboxes`` and ``events`` by vehicle (absent:
        none); returns (commands, diagnostics, [(vehicle, its outbox)] of the agents that sent), or
        None, nothing stepped, where an agent is killed or unknown (``exchange`` reports that). An
        agent that raises or commands a non-finite value is an AgentFailure, as in ``exchange``
        (its replies: the agents stepped before it). The master's in-process loop."""
        if self._killed or not self._slots.keys() >= set(names):
            return None
        return self._step(k, t, measurements, inboxes, events, names)

    def _step(self, k: int, t: float, measurements, inboxes, events, names) -> tuple[dict, dict, list]:
        """The per-agent calls of the module docstring, for both ``exchange`` and ``step_all``."""
        slots, clock, new = self._slots, time.perf_counter, tuple.__new__
        commands: dict[str, Any] = {}
        diagnostics: dict[str, tuple[float, ...]] = {}
        sent: list[tuple[str, tuple]] = []
        t0 = clock()
        for name in names:
            agent, to_floats, spent = slots[name]
            try:
                if events and name in events:
                    for event in events[name]:
                        agent.apply_event(event)
                measurement = new(Measurement, measurements[name])
                command, outbox = agent.step(k, t, measurement, inboxes.get(name, ()))
                diag = agent.diagnostics()
                if not getattr(agent, "fused", False):  # a fused agent's are floats (an array's tolist)
                    diag = to_floats(diag)
            except Exception as exc:  # an agent process would crash here: the same failure
                log.debug("agent %s raised at step %d", name, k, exc_info=True)
                self._killed.add(name)
                replies = _replies(k, commands, diagnostics, sent)
                raise AgentFailure(name, k, f"{type(exc).__name__}: {exc}", replies) from exc
            if command.__class__ is not Command and not isinstance(command, Command):
                command = Command(*command)
            if not isfinite(command[0] + command[1] + command[2]) and not all(map(isfinite, command)):
                self._killed.add(name)  # as over the wire: the agent's failure, not the plant's
                replies = _replies(k, commands, diagnostics, sent)
                raise AgentFailure(name, k, non_finite_command(command, k), replies)
            commands[name] = command
            diagnostics[name] = diag
            if outbox:
                sent.append((name, tuple(outbox)))
            t1 = clock()
            spent[0] += t1 - t0
            spent[1] += 1.0
            t0 = t1
        return commands, diagnostics, sent

    def _check_requests(self, requests: dict[str, StepRequest]) -> None:
        """AgentFailure for the first request to a killed or unknown agent."""
        for name, req in requests.items():
            if name in self._killed:
                raise AgentFailure(name, req.k, "killed (kill_agent event)")
            if name not in self._slots:
                raise AgentFailure(name, req.k, f"no such agent; agents: {list(self._agents)}")

    def close(self) -> None:
        self._agents.clear()
        self._slots.clear()
