"""The event schedule: scheduled manipulations of the network, the agents and the plants.

Timing: an event written at time T lands on the first communication step k with t_k = k h >= T
(computed as ``ceil(T / h - 1e-9)`` so that 120.0 s at h = 0.01 s is step 12000 despite rounding).
At step k the master reads the plants' outputs y_k, then applies every event of step k in the order
of the scenario's [[events]] list, then builds the agents' requests; so an event at step k is seen by
the agents in their step-k request, and a link cut at step k drops every message sent from step k on.

What each kind does:

- ``link_down`` / ``link_up``: sets the link's state in the network model and hands each follower at
  either end an ``AgentEvent("topology", {"neighbours": {name: a_ij}, "leader_weight": b_i})`` with
  its neighbours over links that are up now (so the adjacency a_ij(t) is time-varying). The leader
  listens to nobody and gets no topology event.
- ``formation``: ``AgentEvent("formation", {"offsets": {follower: [dx, dy, dz]}})`` to every
  follower (the offsets of every follower, the changed ones updated), and the formation error
  metric follows the new offsets from that step.
- ``kill_agent``: ``host.kill(name)``; the host then reports an AgentFailure at the next exchange and
  the scenario's failure policy applies.
- ``set_parameter``: target "plant" -> ``plant.set_parameter(name, value)``; target "agent" ->
  ``AgentEvent("set_parameter", {"key": name, "value": value})`` to that vehicle's agent.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

from agents.messages import AgentEvent
from orchestrator.runtime.network import Network
from orchestrator.runtime.scenario import Event, Link, follower_topology

log = logging.getLogger(__name__)


def topology_event(name: str, network: Network, links: Sequence[Link], leader: str) -> AgentEvent:
    """The topology a follower sees now: neighbours over up links with their weights, and b_i."""
    neighbours, leader_weight = follower_topology(name, links, leader, network.is_up)
    return AgentEvent("topology", {"neighbours": neighbours, "leader_weight": leader_weight})


@dataclass
class AppliedEvent:
    step: int
    t: float  # [s]
    kind: str
    data: dict


@dataclass
class EventSchedule:
    """The scenario's events by step, applied by the master at the start of each step."""

    events: Sequence[Event]
    links: Sequence[Link]
    leader: str
    followers: Sequence[str]
    offsets: Mapping[str, tuple[float, float, float]]
    applied: list[AppliedEvent] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._by_step: dict[int, list[Event]] = {}
        for ev in sorted(self.events, key=lambda e: (e.step, e.index)):
            self._by_step.setdefault(ev.step, []).append(ev)
        self.current_offsets: dict[str, tuple[float, float, float]] = dict(self.offsets)
        # follower -> [(first step, offset)], for the formation-error metric
        self.offset_history: dict[str, list[tuple[int, tuple[float, float, float]]]] = {
            n: [(0, tuple(o))] for n, o in self.offsets.items()
        }

    def due(self, k: int) -> list[Event]:
        return self._by_step.get(k, [])

    def steps(self) -> frozenset[int]:
        """The steps that have events (``apply`` does nothing at any other step)."""
        return frozenset(self._by_step)

    def switch_link(
        self, network: Network, a: str, b: str, up: bool, inactive: set[str]
    ) -> list[tuple[str, AgentEvent]]:
        """Set link a-b up or down; the topology event of each follower at either end (not inactive)."""
        network.set_link(a, b, up)
        return [
            (n, topology_event(n, network, self.links, self.leader))
            for n in (a, b)
            if n != self.leader and n not in inactive
        ]

    def cut_links(self, name: str, network: Network, inactive: set[str]) -> list[tuple[str, AgentEvent]]:
        """Take every link of vehicle ``name`` (a failed one, in ``inactive``) down; the topology
        events of its follower neighbours, in vehicle order."""
        out: list[tuple[str, AgentEvent]] = []
        for a, b in network.links_of(name):
            out += self.switch_link(network, a, b, False, inactive)
        return out

    def apply(
        self, k: int, t: float, *, network: Network, host, plants: Mapping, inactive: set[str] = frozenset()
    ) -> dict[str, list[AgentEvent]]:
        """Apply the events of step k; return the AgentEvents per vehicle for the step-k requests.

        ``inactive``: vehicles whose agents failed (they get no agent events).
        """
        out: dict[str, list[AgentEvent]] = {}
        for ev in self.due(k):
            log.info("t=%.6g s (step %d): %s %s", t, k, ev.kind, ev.data)
            self.applied.append(AppliedEvent(k, t, ev.kind, dict(ev.data)))
            if ev.kind in ("link_down", "link_up"):
                a, b = ev.data["between"]
                if ev.kind == "link_up" and (a in inactive or b in inactive):
                    log.info("link %s-%s stays down: a failed vehicle's links stay down", a, b)
                    continue
                for n, topology in self.switch_link(network, a, b, ev.kind == "link_up", inactive):
                    # the latest topology replaces any earlier one of this step
                    out[n] = [*(e for e in out.get(n, []) if e.kind != "topology"), topology]
            elif ev.kind == "formation":
                for n, vec in ev.data["offsets"].items():
                    self.current_offsets[n] = tuple(float(x) for x in vec)
                    self.offset_history[n].append((k, self.current_offsets[n]))
                data = {"offsets": {n: list(o) for n, o in self.current_offsets.items()}}
                for n in self.followers:
                    if n not in inactive:
                        out.setdefault(n, []).append(AgentEvent("formation", data))
            elif ev.kind == "kill_agent":
                name = ev.data["vehicle"]
                if name not in inactive:
                    host.kill(name)
            elif ev.kind == "set_parameter":
                name = ev.data["vehicle"]
                if ev.data["target"] == "plant":
                    plants[name].set_parameter(ev.data["name"], ev.data["value"])
                elif name not in inactive:
                    out.setdefault(name, []).append(
                        AgentEvent("set_parameter", {"key": ev.data["name"], "value": ev.data["value"]})
                    )
            else:  # the scenario loader admits only the kinds above
                raise ValueError(f"unknown event kind {ev.kind!r}")
        return out
