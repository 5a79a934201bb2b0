"""The run plan: a scenario resolved once, at the start of a run, into the plain data the master reads.

``make_plan(scenario)`` computes everything of the scenario that does not depend on the step: the
vehicle order and roles, the step size and count, the seed, the failure policy, the plants to open,
the agents' configs, the network's links and channels, the event steps, the disturbance of every
vehicle at every step (the expression tables over the time grid), sensor noise and actuator lag,
the guard bounds and what the summary needs (the transient windows of the events). The master's
loop and its summary read only this plan (and the objects built from it: network, event schedule,
plants); the Scenario object itself serves only the setup (scenario.toml, disturbance FMUs, the
observers' start).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from orchestrator.runtime.guards import GuardBounds
from orchestrator.runtime.network import ChannelParams, Network
from orchestrator.runtime.scenario import Event, Link, Scenario, Vehicle


@dataclass(frozen=True)
class RunPlan:
    """One run's scenario as plain data (module docstring); built by :func:`make_plan`."""

    scenario: Scenario  # the setup only: scenario.toml, disturbance FMUs, observers' start
    path: Path
    names: tuple[str, ...]  # the vehicles in scenario order (draw, inbox, record and step order)
    roles: dict[str, str]  # vehicle -> "leader" | "follower"
    leader: str
    followers: tuple[str, ...]
    h: float  # communication step [s]
    steps: int
    seed: int
    strict_fmi: bool
    failure_policy: str
    guards: GuardBounds
    plants: tuple[Vehicle, ...]  # what opens each plant (its FMU built on demand when it opens)
    agent_configs: dict[str, dict]
    links: tuple[Link, ...]
    offsets: dict[str, tuple[float, float, float]]
    events: tuple[Event, ...]
    disturbances: np.ndarray  # (steps, vehicles, 5) [N, N m]: step k, vehicle in ``names`` order
    measurement_noise: dict[str, float]
    actuator_lag: dict[str, float]

    def make_network(self) -> Network:
        """The scenario's network model; its random generator seeded with the run's seed."""
        sc = self.scenario
        return Network(
            vehicles=self.names,
            links=[(lk.a, lk.b) for lk in self.links],
            rng=np.random.default_rng(self.seed),
            leader=self.leader,
            default=ChannelParams(sc.delay_steps, sc.loss),
            overrides={
                frozenset((c.a, c.b)): ChannelParams(c.delay_steps, c.loss) for c in sc.channel_overrides
            },
            step_s=self.h,
            acoustic=sc.acoustic,
            shared=sc.shared_acoustic,
        )


def make_plan(scenario: Scenario) -> RunPlan:
    """The run plan of a loaded scenario (with the seed the run uses)."""
    sim = scenario.simulation
    names = scenario.names
    return RunPlan(
        scenario=scenario,
        path=scenario.path,
        names=names,
        roles={v.name: v.role for v in scenario.vehicles},
        leader=scenario.leader,
        followers=scenario.followers,
        h=sim.step,
        steps=sim.steps,
        seed=sim.seed,
        strict_fmi=sim.strict_fmi,
        failure_policy=scenario.failure_policy,
        guards=sim.guards,
        plants=scenario.vehicles,
        agent_configs=scenario.agent_configs(),
        links=scenario.links,
        offsets=scenario.offsets,
        events=scenario.events,
        disturbances=np.stack([scenario.disturbance_table(n) for n in names], axis=1),
        measurement_noise=dict(scenario.measurement_noise),
        actuator_lag=dict(scenario.actuator_lag),
    )
