"""Scenario files: TOML schema, complete validation, resolution into dataclasses (schema: docs/scenarios.md).

:func:`load_scenario` reads a TOML scenario and checks ALL of it before anything starts: unknown keys
(with close matches), types, ranges, vehicle names in links and events, disturbance expressions
(parsed safely and evaluated over the whole time grid), every vehicle's agent configuration
(through ``agents.agent.validate_agent_config``) and the limits of docs/scenarios.md ("Limits":
the run's steps and memory, checked before anything is allocated). Every problem is collected and
reported at once; each line names the file, the dotted key, the bad value and what would be valid.

Here: the resolved dataclasses and one checker per table, in file order; the problem collector is
runtime/checker.py, the [disturbances] tables runtime/disturbances.py (their expressions
runtime/expressions.py), the builtin-or-path FMU check runtime/fmu_ref.py, the limits
runtime/limits.py, the set_parameter events runtime/parameter_events.py.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from agents.agent import validate_agent_config
from agents.messages import DISTURBANCE_NAMES, MEASUREMENT_NAMES
from fmus.build import builtin_map
from orchestrator.common import InputFileError, cut_message, read_text_file
from orchestrator.fmi.interface_map import InterfaceMapError, load_interface_map
from orchestrator.hosting.placement import check_groups
from orchestrator.runtime import limits
from orchestrator.runtime.acoustic_physics import SharedAcousticParams, check_shared_acoustic
from orchestrator.runtime.agent_tables import check_agent_tables, merge_agent_tables
from orchestrator.runtime.checker import Checker, merge_vehicle_problems
from orchestrator.runtime.disturbances import ALL_VEHICLES, DisturbanceFMU, check_disturbances
from orchestrator.runtime.expressions import evaluate_disturbance, grid_chunks
from orchestrator.runtime.fmu_ref import (
    INTERFACES,
    check_fmu_ref,
    check_plant_parameter,
    fmu_file,
    resolve_file,
)
from orchestrator.runtime.guards import GUARD_DEFAULTS, GuardBounds, check_guard_keys
from orchestrator.runtime.network import NETWORK_MODELS, AcousticParams, check_acoustic
from orchestrator.runtime.parameter_events import EventTarget, check_parameter_events
from orchestrator.runtime.randomize import check_randomize
from orchestrator.runtime.system_keys import SYSTEM_KEYS, check_system_keys
from orchestrator.runtime.vehicle_io import check_vehicle_io, io_to_dict
from orchestrator.runtime.vehicle_names import name_problem

ROLES = ("leader", "follower")
POLICIES = ("stop", "continue")
EVENT_KINDS = ("link_down", "link_up", "formation", "kill_agent", "set_parameter")
PARAMETER_TARGETS = ("plant", "agent")

TOP_KEYS = (
    "simulation",
    "agent",
    "vehicles",
    "formation",
    "topology",
    "network",
    "disturbances",
    "events",
    "failure",
    "randomize",
    "hosting",
    "measurement_noise",
    "actuators",
)
SIMULATION_KEYS = ("stop_time", "step", "seed", "strict_fmi", *GUARD_DEFAULTS)
VEHICLE_KEYS = ("name", "role", "plant", "map", "interface", "initial_state", "parameters", "agent")
VEHICLE_KEYS += SYSTEM_KEYS  # an SSP plant's master and parameter set (system_keys.py)
EVENT_KEYS = {
    "link_down": ("time", "kind", "between"),
    "link_up": ("time", "kind", "between"),
    "formation": ("time", "kind", "offsets"),
    "kill_agent": ("time", "kind", "vehicle"),
    "set_parameter": ("time", "kind", "vehicle", "target", "name", "value"),
}
# keys of each agent config that the orchestrator fills in (a scenario may not set them)
ORCHESTRATOR_AGENT_KEYS = ("name", "role", "step", "neighbours", "leader_weight", "offsets")


ACOUSTIC_KEYS: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(AcousticParams))
"""Keys of [network.acoustic] (orchestrator/runtime/network.py, AcousticParams: units in the names)."""


class ScenarioError(ValueError):
    """A scenario that cannot run. ``problems`` lists every problem found, one line each."""

    def __init__(self, problems: list[str]):
        self.problems = lines = merge_vehicle_problems(problems)  # a shared table's value: one line
        head = f"{len(lines)} problem(s) in the scenario:" if len(lines) > 1 else "bad scenario:"
        super().__init__(head + "\n  " + "\n  ".join(lines))


# --------------------------------------------------------------------------------------------
# resolved dataclasses


@dataclass(frozen=True)
class Simulation:
    stop_time: float  # [s]
    step: float  # communication step h [s]
    seed: int
    strict_fmi: bool = False  # refuse what FMI leaves to the importer (docs/plants.md, capability flags)
    guards: GuardBounds = field(default_factory=GuardBounds)  # runtime/guards.py

    @property
    def steps(self) -> int:
        """Number of communication steps N = stop_time / h."""
        return round(self.stop_time / self.step)


@dataclass(frozen=True)
class Vehicle:
    name: str
    role: str  # "leader" | "follower"
    plant: str  # builtin name (e.g. "auv5dof-fmi2") or the FMU path as written
    fmu: Path | None  # resolved FMU path (None for a builtin: built on demand)
    map: Path | None  # interface map path (None: the builtin's own map)
    interface: str  # "auto" | "cs" | "me"
    initial_state: dict[str, float]
    parameters: dict[str, float]
    agent_user: dict  # the scenario's agent table for this vehicle ([agent] merged with vehicles.agent)
    agent: dict  # the config handed to make_agent (orchestrator keys + agent_user), validated at load
    system: dict = field(default_factory=dict)  # an SSP plant's master, parameter_set (system_keys.py)

    @property
    def builtin(self) -> bool:
        return self.fmu is None

    def plant_files(self) -> tuple[Path, Path | None]:
        """The plant's FMU file and interface map: a builtin is built on demand and brings its own
        map unless the scenario names one."""
        fmu = fmu_file(self.plant, self.fmu)
        if self.builtin and self.map is None:
            return fmu, builtin_map(self.plant)
        return fmu, self.map


@dataclass(frozen=True)
class Link:
    a: str
    b: str
    weight: float = 1.0  # a_ij (follower-follower) or b_i (leader link)


@dataclass(frozen=True)
class ChannelOverride:
    a: str
    b: str
    delay_steps: int
    loss: float


@dataclass(frozen=True)
class Event:
    time: float  # [s] as written
    step: int  # first step k with t_k >= time
    kind: str
    data: dict  # the event's own keys (between / offsets / vehicle / target, name, value)
    index: int  # position in the scenario's [[events]] list


@dataclass(frozen=True)
class Scenario:
    path: Path
    simulation: Simulation
    vehicles: tuple[Vehicle, ...]
    offsets: dict[str, tuple[float, float, float]]  # initial d_i0 per follower [m]
    links: tuple[Link, ...]
    delay_steps: int
    loss: float
    channel_overrides: tuple[ChannelOverride, ...]
    disturbances: dict[str, dict[str, Any]]  # vehicle or "all" -> channel -> spec as written
    events: tuple[Event, ...]
    failure_policy: str
    acoustic: AcousticParams | None = None  # [network] model = "acoustic" (None: "ideal")
    shared_acoustic: SharedAcousticParams | None = None  # [network] model = "shared_acoustic"
    disturbance_fmus: dict[str, DisturbanceFMU] = field(default_factory=dict)  # "all"/vehicle -> source
    # [hosting] groups: the vehicles of each agent process with --agents processes (None: one each)
    hosting_groups: tuple[tuple[str, ...], ...] | None = None
    measurement_noise: dict[str, float] = field(default_factory=dict)  # channel -> std (vehicle_io.py)
    actuator_lag: dict[str, float] = field(default_factory=dict)  # command channel -> T [s]

    # -- lookups ------------------------------------------------------------------------------
    @property
    def names(self) -> tuple[str, ...]:
        return tuple(v.name for v in self.vehicles)

    @property
    def leader(self) -> str:
        return next(v.name for v in self.vehicles if v.role == "leader")

    @property
    def followers(self) -> tuple[str, ...]:
        return tuple(v.name for v in self.vehicles if v.role == "follower")

    def vehicle(self, name: str) -> Vehicle:
        for v in self.vehicles:
            if v.name == name:
                return v
        raise KeyError(f"no vehicle {name!r}; vehicles: {list(self.names)}")

    def agent_configs(self) -> dict[str, dict]:
        """name -> the config handed to ``make_agent`` (JSON-able), in vehicle order."""
        return {v.name: copy.deepcopy(v.agent) for v in self.vehicles}

    def with_seed(self, seed: int) -> Scenario:
        return replace(self, simulation=replace(self.simulation, seed=int(seed)))

    def disturbance_table(self, name: str) -> np.ndarray:
        """Disturbances of one vehicle on the time grid t_k = k h, k = 0..N-1: array (N, 5) [N, N m]."""
        steps, h = self.simulation.steps, self.simulation.step
        table = np.zeros((steps, len(DISTURBANCE_NAMES)))
        specs = {**self.disturbances.get(ALL_VEHICLES, {}), **self.disturbances.get(name, {})}
        fmu_channels = self.disturbance_fmu_channels(name)
        channels = [
            (j, specs[channel])
            for j, channel in enumerate(DISTURBANCE_NAMES)
            if channel in specs and channel not in fmu_channels  # an FMU channel stays 0 here
        ]
        if channels:
            for k0, t in grid_chunks(steps, h):  # piece by piece: element-wise, the same values
                for j, spec in channels:
                    table[k0 : k0 + t.size, j] = evaluate_disturbance(spec, t)
        return table

    def disturbance_fmu_channels(self, name: str) -> dict[str, tuple[str, str, float]]:
        """The channels of vehicle ``name`` that come from a disturbance FMU:
        channel -> (source: "all" or the vehicle, FMU output variable, scale). A vehicle's own
        expression overrides [disturbances.all]'s FMU; its own FMU overrides [disturbances.all]."""
        out: dict[str, tuple[str, str, float]] = {}
        shared = self.disturbance_fmus.get(ALL_VEHICLES)
        own_exprs = self.disturbances.get(name, {})
        if shared is not None:
            for ch, var in shared.outputs.items():
                if ch not in own_exprs:
                    out[ch] = (ALL_VEHICLES, var, shared.scale.get(ch, 1.0))
        own = self.disturbance_fmus.get(name)
        if own is not None:
            for ch, var in own.outputs.items():
                out[ch] = (name, var, own.scale.get(ch, 1.0))
        return out

    # -- resolved TOML ------------------------------------------------------------------------
    def to_dict(self) -> dict:
        """The resolved scenario in the file schema (defaults filled in, the seed used, paths absolute)."""
        vehicles = []
        for v in self.vehicles:
            d: dict[str, Any] = {
                "name": v.name,
                "role": v.role,
                "plant": v.plant if v.fmu is None else str(v.fmu),
                "interface": v.interface,
            }
            if v.map is not None:
                d["map"] = str(v.map)
            d["initial_state"] = dict(v.initial_state)
            d["parameters"] = dict(v.parameters)
            d["agent"] = copy.deepcopy(v.agent_user)
            d.update(v.system)
            vehicles.append(d)
        network: dict[str, Any] = {"delay_steps": self.delay_steps, "loss": self.loss}
        if self.acoustic is not None:  # only then: an ideal scenario resolves without a model key
            network["model"] = "acoustic"
            network["acoustic"] = {
                f.name: getattr(self.acoustic, f.name) for f in dataclasses.fields(self.acoustic)
            }
        elif self.shared_acoustic is not None:
            network.update(model="shared_acoustic", shared_acoustic=self.shared_acoustic.to_dict())
        if self.channel_overrides:
            network["links"] = [
                {"between": [c.a, c.b], "delay_steps": c.delay_steps, "loss": c.loss}
                for c in self.channel_overrides
            ]
        out: dict[str, Any] = {
            "simulation": {
                "stop_time": self.simulation.stop_time,
                "step": self.simulation.step,
                "seed": self.simulation.seed,
                **({"strict_fmi": True} if self.simulation.strict_fmi else {}),
                **self.simulation.guards.as_dict(),
            },
            "vehicles": vehicles,
            "topology": {"links": [{"between": [lk.a, lk.b], "weight": lk.weight} for lk in self.links]},
            "network": network,
            "failure": {"policy": self.failure_policy},
        }
        if self.offsets:
            out["formation"] = {"offsets": {n: list(o) for n, o in self.offsets.items()}}
        if self.disturbances:
            out["disturbances"] = copy.deepcopy(self.disturbances)
        for where, src in self.disturbance_fmus.items():
            out.setdefault("disturbances", {}).setdefault(where, {}).update(src.to_dict())
        if self.events:
            out["events"] = [{"time": e.time, "kind": e.kind, **copy.deepcopy(e.data)} for e in self.events]
        if self.hosting_groups is not None:
            out["hosting"] = {"groups": [list(g) for g in self.hosting_groups]}
        return out | io_to_dict(self.measurement_noise, self.actuator_lag)

    def resolved_toml(self) -> str:
        return (
            f"# resolved from {self.path.name}: the scenario's defaults filled in, the seed actually used,\n"
            "# paths absolute, each vehicle's agent table merged ([agent], [agent.<role>], its own)\n"
            + tomli_w.dumps(self.to_dict())
        )


def follower_topology(
    name: str, links: Sequence[Link], leader: str | None, is_up: Callable[[str, str], bool] | None = None
) -> tuple[dict[str, float], float]:
    """A follower's topology from the link list: (neighbour -> a_ij, b_i), over the links that are
    up (``is_up(a, b)``; every link when None). b_i is the weight of its link to the leader, 0.0
    without one."""
    neighbours: dict[str, float] = {}
    leader_weight = 0.0
    for lk in links:
        if name not in (lk.a, lk.b) or (is_up is not None and not is_up(lk.a, lk.b)):
            continue
        other = lk.b if lk.a == name else lk.a
        if other == leader:
            leader_weight = lk.weight
        else:
            neighbours[other] = lk.weight
    return neighbours, leader_weight


# --------------------------------------------------------------------------------------------
# loading: one checker per table, in the order of load_scenario


@dataclass(frozen=True)
class _VehicleDraft:
    """A checked [[vehicles]] entry, before its agent config is completed from the other tables."""

    index: int  # position in [[vehicles]]
    name: str
    role: str | None  # None when the role is invalid (reported)
    plant: str
    fmu: Path | None
    map: Path | None
    interface: str | None
    initial: dict[str, float]
    params: dict[str, float]
    user: dict  # the merged agent table ([agent], [agent.<role>], the vehicle's own)
    system: dict = field(default_factory=dict)  # an SSP plant's keys (system_keys.py)


def _read(path: Path) -> dict:
    """The TOML document of the scenario file (a regular UTF-8 file of at most 16 MiB)."""
    try:
        return tomllib.loads(read_text_file(path, "scenario file"))
    except InputFileError as exc:
        raise ScenarioError([str(exc)]) from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError([f"{path}: not valid TOML: {exc}"]) from None
    except RecursionError:
        raise ScenarioError([f"{path}: not valid TOML: nested too deeply"]) from None
    except ValueError as exc:  # e.g. an integer of more digits than Python converts
        raise ScenarioError([f"{path}: not valid TOML: {cut_message(str(exc))}"]) from None


def _check_simulation(chk: Checker, sim_t: Any) -> tuple[float | None, float | None, int]:
    """[simulation]: (stop_time [s], step [s], seed); None for a time that is invalid."""
    stop_time = step = None
    seed = 0
    if chk.keys(sim_t, "simulation", SIMULATION_KEYS, required=("stop_time", "step")):
        stop_time = chk.number(sim_t, "stop_time", "simulation", lo=0.0, lo_open=True)
        step = chk.number(sim_t, "step", "simulation", lo=0.0, lo_open=True)
        seed = chk.number(sim_t, "seed", "simulation", default=0, lo=0, integer=True)
        if stop_time is not None and step is not None:
            ratio = stop_time / step
            if not ratio <= limits.MAX_STEPS + 0.5:
                chk.error(
                    "simulation.stop_time",
                    sim_t["stop_time"],
                    f"with simulation.step = {step:g} s the run would have {ratio:.3g} steps; at most "
                    f"{limits.MAX_STEPS:.0e} (stop_time / step): shorten the run or use a larger step",
                )
                return None, None, seed
            n = round(ratio)
            if n < 1 or abs(n * step - stop_time) > 1e-9 * max(1.0, stop_time):
                chk.error(
                    "simulation.stop_time",
                    sim_t["stop_time"],
                    f"must be a whole number of steps of {step} s (e.g. {max(2, n) * step:g})",
                )
            elif n == 1:
                chk.error(
                    "simulation.step",
                    sim_t["step"],
                    f"must be smaller than simulation.stop_time = {stop_time:g} s: a run of one step "
                    "delivers no message (at least 2 steps)",
                )
                return stop_time, None, seed
    return stop_time, step, seed


def _check_hosting(chk: Checker, hosting: Any, names: Sequence[str]) -> tuple[tuple[str, ...], ...] | None:
    """[hosting] groups = [["L", "F1"], ["F2", "F3"]]: the vehicles of each agent process (with
    --agents processes), every vehicle exactly once; None when the table is absent."""
    if hosting is None:
        return None
    if not chk.keys(hosting, "hosting", ("groups",), required=("groups",)) or "groups" not in hosting:
        return None
    try:
        groups = check_groups(hosting["groups"], names)
    except ValueError as exc:
        chk.error("hosting.groups", hosting["groups"], str(exc))
        return None
    return tuple(tuple(g) for g in groups)


def _check_strict_fmi(chk: Checker, sim_t: Any) -> bool:
    """[simulation] strict_fmi: a boolean, false by default."""
    value = sim_t.get("strict_fmi", False) if isinstance(sim_t, Mapping) else False
    if not isinstance(value, bool):
        chk.error("simulation.strict_fmi", value, "must be true or false")
        return False
    return value


def _check_agent_defaults(chk: Checker, agent_defaults: Any) -> Mapping:
    """[agent]: the agent config shared by every vehicle, with [agent.leader] / [agent.follower]."""
    if not isinstance(agent_defaults, Mapping):
        chk.error("agent", agent_defaults, "must be a table (the agent config shared by every vehicle)")
        agent_defaults = {}
    for r in ROLES:
        if r in agent_defaults and not isinstance(agent_defaults[r], Mapping):
            chk.error(f"agent.{r}", agent_defaults[r], f"must be a table (agent config shared by every {r})")
            agent_defaults = {k: v for k, v in agent_defaults.items() if k != r}
    return agent_defaults


def _check_plant(chk: Checker, v: Mapping, key: str, base: Path) -> tuple[str, Path | None, Path | None]:
    """A vehicle's plant and map: (plant as written, its FMU path or None for a builtin, map path)."""
    plant = v.get("plant")
    map_path: Path | None = None
    if "map" in v:
        if not isinstance(v["map"], str):
            chk.error(key + ".map", v["map"], "must be a path (string) relative to the scenario file")
        else:
            map_path, why = resolve_file(base, v["map"])
            if why is not None:
                chk.error(key + ".map", v["map"], f"no such interface map file ({why})")
            else:
                try:  # the map on its own (its fit to the FMU is checked when the plant is opened)
                    load_interface_map(map_path)
                except InterfaceMapError as exc:
                    chk.error(key + ".map", v["map"], f"invalid interface map: {exc}")
    _, fmu = check_fmu_ref(chk, plant, key + ".plant", base, noun="plant", path_noun="an FMU path")
    if fmu is not None and map_path is None and "map" not in v:
        chk.missing(key + ".map", "an FMU given by path needs its interface map (a TOML file)")
    return str(plant), fmu, map_path


def _check_vehicle(
    chk: Checker, i: int, v: Any, base: Path, taken: Sequence[str], agent_defaults: Mapping
) -> _VehicleDraft | None:
    """One [[vehicles]] entry (``taken``: the names before it); None when it has no usable name."""
    key = f"vehicles[{i}]"
    if not chk.keys(v, key, VEHICLE_KEYS, required=("name", "role", "plant")):
        return None
    name = v.get("name")
    problem = name_problem(name)
    if problem is not None:
        chk.error(key + ".name", name, problem)
        return None
    if name in taken:
        chk.error(key + ".name", name, "duplicate vehicle name; names must be unique")
        return None
    key = f"vehicles[{i}] ({name})"
    role = chk.choice(v, "role", key, ROLES, required=True)
    interface = chk.choice(v, "interface", key, INTERFACES, default="auto")
    plant, fmu, map_path = _check_plant(chk, v, key, base)
    system = check_system_keys(chk, v, key, base, v.get("plant"), fmu)
    initial: dict[str, float] = {}
    init_t = v.get("initial_state", {})
    if chk.keys(init_t, key + ".initial_state", MEASUREMENT_NAMES):
        for s in init_t:
            if s in MEASUREMENT_NAMES:
                bound = limits.INITIAL_STATE_BOUNDS[s]
                val = chk.number(init_t, s, key + ".initial_state", lo=-bound, hi=bound)
                if val is not None:
                    initial[s] = val
    raw_params = v.get("parameters", {})
    params, _ = chk.number_table(raw_params, key + ".parameters", "plant parameter name")
    builtin = plant if fmu is None else None
    for pname in list(params):
        if not check_plant_parameter(chk, builtin, pname, raw_params[pname], f"{key}.parameters.{pname}"):
            params.pop(pname)
    user_agent = v.get("agent", {})
    if not isinstance(user_agent, Mapping):
        chk.error(key + ".agent", user_agent, "must be a table (this vehicle's agent config)")
        user_agent = {}
    shared = {k: val for k, val in agent_defaults.items() if k not in ROLES}
    merged = merge_agent_tables(merge_agent_tables(shared, agent_defaults.get(role, {})), user_agent)
    for k in ORCHESTRATOR_AGENT_KEYS:
        if k in merged:
            chk.error(
                f"{key}.agent.{k}",
                merged[k],
                "is set by the orchestrator from the scenario "
                "(vehicles, topology, formation, simulation); remove it",
            )
            merged.pop(k)
    return _VehicleDraft(i, name, role, plant, fmu, map_path, interface, initial, params, merged, system)


def _check_vehicles(chk: Checker, doc: Mapping, base: Path, agent_defaults: Mapping) -> list[_VehicleDraft]:
    """[[vehicles]], and that exactly one of them is the leader."""
    raw_vehicles = doc.get("vehicles", [])
    if not isinstance(raw_vehicles, list) or not raw_vehicles:
        if "vehicles" in doc:
            chk.error("vehicles", raw_vehicles, "must be a non-empty array of tables [[vehicles]]")
        raw_vehicles = []
    if not limits.vehicle_count_fits(chk, raw_vehicles):
        raise ScenarioError(chk.problems)  # nothing else is checked over a fleet this large
    drafts: list[_VehicleDraft] = []
    for i, v in enumerate(raw_vehicles):
        if (draft := _check_vehicle(chk, i, v, base, [d.name for d in drafts], agent_defaults)) is not None:
            drafts.append(draft)
    leaders = [d.name for d in drafts if d.role == "leader"]
    if drafts and len(leaders) != 1:
        chk.error(
            "vehicles[*].role",
            [d.role for d in drafts],
            f"exactly one vehicle must be the leader (found {len(leaders)}: {leaders})",
        )
    return drafts


def _check_formation(
    chk: Checker, form_t: Any, followers: tuple[str, ...]
) -> dict[str, tuple[float, float, float]]:
    """[formation]: every follower's initial offset d_i0 [m]."""
    offsets: dict[str, tuple[float, float, float]] = {}
    if chk.keys(form_t, "formation", ("offsets",), required=("offsets",) if followers else ()):
        off_t = form_t.get("offsets", {})
        if chk.keys(off_t, "formation.offsets", followers):
            for n in followers:
                if n in off_t:
                    vec = chk.vector3(off_t[n], f"formation.offsets.{n}", limits.POSITION_BOUND)
                    if vec is not None:
                        offsets[n] = vec
                else:
                    chk.missing(
                        f"formation.offsets.{n}", "every follower needs its offset d_i0 [m], e.g. [-3, 0, 0]"
                    )
    return offsets


def _check_topology(chk: Checker, topo_t: Any, names: tuple[str, ...]) -> list[Link]:
    """[topology]: the undirected links with their weights."""
    links: list[Link] = []
    if not chk.keys(topo_t, "topology", ("links",)):
        return links
    raw_links = topo_t.get("links", [])
    if not isinstance(raw_links, list):
        chk.error("topology.links", raw_links, "must be an array of tables [[topology.links]]")
        raw_links = []
    seen: set[frozenset] = set()
    for i, lk in enumerate(raw_links):
        key = f"topology.links[{i}]"
        if not chk.keys(lk, key, ("between", "weight"), required=("between",)):
            continue
        pair = chk.pair(lk.get("between"), key + ".between", names) if "between" in lk else None
        weight = chk.number(lk, "weight", key, default=1.0, lo=0.0, lo_open=True)
        if pair is None:
            continue
        if frozenset(pair) in seen:
            chk.error(key + ".between", lk["between"], "duplicate link (links are undirected)")
            continue
        seen.add(frozenset(pair))
        links.append(Link(pair[0], pair[1], weight))
    return links


def _check_reachable(chk: Checker, drafts: list[_VehicleDraft], links: list[Link]) -> None:
    """Every follower hears the leader, directly or through other followers, over the links of
    [topology]: a follower that no link path reaches would never hear anyone."""
    leaders = [d.name for d in drafts if d.role == "leader"]
    if len(leaders) != 1:
        return
    reached, frontier = {leaders[0]}, [leaders[0]]
    while frontier:
        here = frontier.pop()
        for lk in links:
            if here in (lk.a, lk.b):
                other = lk.b if lk.a == here else lk.a
                if other not in reached:
                    reached.add(other)
                    frontier.append(other)
    for d in drafts:
        if d.role == "follower" and d.name not in reached:
            chk.missing(
                f"topology.links (a path from {leaders[0]} to {d.name})",
                f"follower {d.name} is reached by no link from the leader {leaders[0]}, directly or "
                f"through other followers, so it would never hear anyone; add e.g. "
                f'[[topology.links]] between = ["{leaders[0]}", "{d.name}"]',
            )


def _check_delay(chk: Checker, table: Mapping, where: str, delay: int, steps: int) -> None:
    """A delivery delay of ``delay`` steps (written in ``table``) is shorter than the run (``steps``)."""
    if steps and delay >= steps and "delay_steps" in table:
        chk.error(
            f"{where}.delay_steps",
            table["delay_steps"],
            f"a message sent at step 0 would arrive at step {delay}, after the run's last step "
            f"{steps - 1}; at most {steps - 1}",
        )


def _is_topology_link(
    chk: Checker, pair: tuple[str, str], value: Any, dotted: str, links: list[Link]
) -> bool:
    """Whether ``pair`` is a link of [topology] (reported when it is not)."""
    if frozenset(pair) in {frozenset((lk.a, lk.b)) for lk in links}:
        return True
    valid = ", ".join(f"{lk.a}-{lk.b}" for lk in links)
    chk.error(dotted, value, f"not a link of [topology]; links: {valid}")
    return False


def _check_network(
    chk: Checker, net_t: Any, names: tuple[str, ...], links: list[Link], steps: int
) -> tuple[int, float, list[ChannelOverride], AcousticParams | SharedAcousticParams | None]:
    """[network]: (delay_steps, loss, the per-link overrides, the (shared) acoustic model or None)."""
    delay_steps, loss = 1, 0.0
    overrides: list[ChannelOverride] = []
    acoustic: AcousticParams | SharedAcousticParams | None = None
    keys = ("delay_steps", "loss", "links", "model", "acoustic", "shared_acoustic")
    if not chk.keys(net_t, "network", keys):
        return delay_steps, loss, overrides, acoustic
    model = chk.choice(net_t, "model", "network", NETWORK_MODELS, default="ideal")
    for sub in ("acoustic", "shared_acoustic"):  # each table only with its model
        if sub in net_t and model != sub and net_t.get("model", "ideal") == model:
            chk.error(f"network.{sub}", net_t[sub], f'only valid with network.model = "{sub}"')
    if model == "acoustic" and chk.keys(net_t.get("acoustic", {}), "network.acoustic", ACOUSTIC_KEYS):
        acoustic = check_acoustic(chk, net_t.get("acoustic", {}))
    elif model == "shared_acoustic":
        acoustic = check_shared_acoustic(chk, net_t.get("shared_acoustic", {}))
    delay_steps = chk.number(net_t, "delay_steps", "network", default=1, lo=1, integer=True)
    if model == "ideal":
        _check_delay(chk, net_t, "network", delay_steps, steps)
    loss = chk.number(net_t, "loss", "network", default=0.0, lo=0.0, hi=1.0, hi_open=True)
    raw = net_t.get("links", [])
    if not isinstance(raw, list):
        chk.error("network.links", raw, "must be an array of tables [[network.links]]")
        raw = []
    seen: dict[frozenset, int] = {}  # link -> the index of its table
    for i, o in enumerate(raw):
        key = f"network.links[{i}]"
        if not chk.keys(o, key, ("between", "delay_steps", "loss"), required=("between",)):
            continue
        pair = chk.pair(o.get("between"), key + ".between", names) if "between" in o else None
        d = chk.number(o, "delay_steps", key, default=delay_steps, lo=1, integer=True)
        if model == "ideal" and "delay_steps" in o:
            _check_delay(chk, o, key, d, steps)
        p = chk.number(o, "loss", key, default=loss, lo=0.0, hi=1.0, hi_open=True)
        if pair is not None and _is_topology_link(chk, pair, o["between"], key + ".between", links):
            first = seen.setdefault(frozenset(pair), i)
            if first != i:  # a second table for a link would silently win over the first
                why = f"this link has a table already, network.links[{first}] (links are undirected)"
                chk.error(key + ".between", o["between"], why)
                continue
            overrides.append(ChannelOverride(pair[0], pair[1], d, p))
    return delay_steps, loss, overrides, acoustic


def _check_event_data(
    chk: Checker,
    kind: str,
    ev: Mapping,
    key: str,
    names: tuple[str, ...],
    followers: tuple[str, ...],
    links: list[Link],
) -> dict[str, Any]:
    """The keys of one event of ``kind`` (its own keys, checked): empty when they are invalid."""
    data: dict[str, Any] = {}
    if kind in ("link_down", "link_up"):
        pair = chk.pair(ev["between"], key + ".between", names)
        if pair is not None and _is_topology_link(chk, pair, ev["between"], key + ".between", links):
            data["between"] = list(pair)
    elif kind == "formation":
        offs = ev["offsets"]
        if chk.keys(offs, key + ".offsets", followers):
            data["offsets"] = {}
            for n, vec in offs.items():
                if n in followers:
                    val = chk.vector3(vec, f"{key}.offsets.{n}", limits.POSITION_BOUND)
                    if val is not None:
                        data["offsets"][n] = list(val)
    elif kind == "kill_agent":
        n = chk.vehicle_name(ev["vehicle"], key + ".vehicle", names)
        if n is not None:
            data["vehicle"] = n
    elif kind == "set_parameter":
        n = chk.vehicle_name(ev["vehicle"], key + ".vehicle", names)
        target = chk.choice(ev, "target", key, PARAMETER_TARGETS)
        pname = ev["name"]
        if not isinstance(pname, str) or not pname:
            chk.error(key + ".name", pname, "must be a parameter name (plant) or a dotted agent key")
        value = chk.number(ev, "value", key)
        if n is not None and target is not None and value is not None and isinstance(pname, str):
            data.update(vehicle=n, target=target, name=pname, value=value)
    return data


def _check_events(
    chk: Checker,
    raw_events: Any,
    names: tuple[str, ...],
    followers: tuple[str, ...],
    links: list[Link],
    stop_time: float | None,
    step: float | None,
    steps: int,
) -> list[Event]:
    """[[events]], each landing on the first step k with t_k >= its time, sorted by (step, index)."""
    events: list[Event] = []
    if not isinstance(raw_events, list):
        chk.error("events", raw_events, "must be an array of tables [[events]]")
        raw_events = []
    for i, ev in enumerate(raw_events):
        key = f"events[{i}]"
        if not isinstance(ev, Mapping):
            chk.error(key, ev, "must be a table")
            continue
        kind = chk.choice(ev, "kind", key, EVENT_KINDS, required=True)
        if kind is None:
            continue
        key = f"events[{i}] ({kind})"
        if not chk.keys(ev, key, EVENT_KEYS[kind], required=EVENT_KEYS[kind]):
            continue
        if any(k not in ev for k in EVENT_KEYS[kind]):  # reported as missing
            continue
        time = chk.number(ev, "time", key, lo=0.0)
        data = _check_event_data(chk, kind, ev, key, names, followers, links)
        if time is None or not data:
            continue
        k = math.ceil(time / step - 1e-9) if step else 0
        if steps and k >= steps:
            if time < stop_time:  # before the end, but the steps are too coarse to reach it
                chk.error(
                    "simulation.step",
                    step,
                    f"is too coarse for {key}.time = {time:g} s: the event would land on step {k} "
                    f"(t = {k * step:g} s), after the run's last step {steps - 1} "
                    f"(t = {(steps - 1) * step:g} s)",
                )
            else:
                chk.error(key + ".time", ev["time"], f"must be before simulation.stop_time ({stop_time} s)")
            continue
        events.append(Event(time=time, step=k, kind=kind, data=data, index=i))
    events.sort(key=lambda e: (e.step, e.index))
    return events


def _check_failure(chk: Checker, fail_t: Any) -> str:
    """[failure]: the policy when an agent fails."""
    policy = "stop"
    if chk.keys(fail_t, "failure", ("policy",)):
        policy = chk.choice(fail_t, "policy", "failure", POLICIES, default="stop")
    return policy


def _complete_vehicles(
    chk: Checker,
    path: Path,
    drafts: list[_VehicleDraft],
    links: list[Link],
    offsets: dict,
    step: float | None,
    check_agents: bool,
) -> list[Vehicle]:
    """Each vehicle with its agent config (the orchestrator's keys + the scenario's agent table),
    validated by ``agents.agent.validate_agent_config`` when ``check_agents``."""
    leaders = [d.name for d in drafts if d.role == "leader"]
    leader = leaders[0] if len(leaders) == 1 else None
    # a follower's offset that is missing or invalid is reported with [formation]
    offsets_complete = all(d.name in offsets for d in drafts if d.role == "follower")
    vehicles: list[Vehicle] = []
    for d in drafts:
        config = {"name": d.name, "role": d.role, "step": step, **copy.deepcopy(d.user)}
        if d.role == "follower":
            config["neighbours"], config["leader_weight"] = follower_topology(d.name, links, leader)
            config["offsets"] = {n: list(o) for n, o in offsets.items()}
        if (
            check_agents
            and d.role is not None
            and step is not None
            and (offsets_complete or d.role == "leader")
        ):
            where = f"{path}: vehicles[{d.index}] ({d.name}).agent"
            try:  # make_agent gets the config as written (it validates again); this checks it now
                validate_agent_config(copy.deepcopy(config), where=where)
            except ValueError as exc:
                chk.problems.append(cut_message(str(exc)))
            except Exception as exc:  # a validator's own fault: still a problem line, not a traceback
                chk.problems.append(cut_message(f"{where}: cannot be checked ({type(exc).__name__}: {exc})"))
        vehicles.append(
            Vehicle(
                name=d.name,
                role=d.role,
                plant=d.plant,
                fmu=d.fmu,
                map=d.map,
                interface=d.interface,
                initial_state=d.initial,
                parameters=d.params,
                agent_user=d.user,
                agent=config,
                system=d.system,
            )
        )
    return vehicles


def load_scenario(path: str | Path, *, check_agents: bool = True) -> Scenario:
    """Load and completely validate a scenario file; raises ScenarioError listing every problem.

    check_agents=False skips ``validate_agent_config`` (for tools that only read a scenario)."""
    path = Path(path)
    chk = Checker(path)
    doc = _read(path)
    base = path.resolve().parent
    chk.keys(doc, "", TOP_KEYS, required=("simulation", "vehicles"))
    stop_time, step, seed = _check_simulation(chk, doc.get("simulation", {}))
    strict_fmi = _check_strict_fmi(chk, doc.get("simulation", {}))
    guards = check_guard_keys(chk, doc.get("simulation", {}))
    steps = round(stop_time / step) if stop_time and step else 0
    agent_defaults = _check_agent_defaults(chk, doc.get("agent", {}))
    drafts = _check_vehicles(chk, doc, base, agent_defaults)
    if steps and not limits.check_run_cost(chk, stop_time, step, steps, len(drafts)):
        steps = 0  # too large to evaluate anything over its grid
    names = tuple(d.name for d in drafts)
    followers = tuple(d.name for d in drafts if d.role == "follower")
    offsets = _check_formation(chk, doc.get("formation", {}), followers)
    links = _check_topology(chk, doc.get("topology", {}), names)
    _check_reachable(chk, drafts, links)
    delay_steps, loss, overrides, acoustic = _check_network(chk, doc.get("network", {}), names, links, steps)
    disturbances, disturbance_fmus = check_disturbances(
        chk, doc.get("disturbances", {}), names, steps, step, base
    )
    events = _check_events(chk, doc.get("events", []), names, followers, links, stop_time, step, steps)
    policy = _check_failure(chk, doc.get("failure", {}))
    check_randomize(chk, doc.get("randomize", {}), names)  # used by `experiment montecarlo` only
    hosting_groups = _check_hosting(chk, doc.get("hosting"), names)
    noise, lag = check_vehicle_io(chk, doc)
    vehicles = _complete_vehicles(chk, path, drafts, links, offsets, step, check_agents)
    check_agent_tables(chk, doc)
    targets = {
        v.name: EventTarget(v.plant if v.builtin else None, v.agent if check_agents and v.role else None)
        for v in vehicles
    }
    ordered = [(f"events[{e.index}] ({e.kind})", e.step, e.time, e.data) for e in events]
    check_parameter_events(chk, targets, ordered)
    if chk.problems:
        raise ScenarioError(chk.problems)
    return Scenario(
        path=path,
        simulation=Simulation(stop_time, step, seed, strict_fmi, guards),
        vehicles=tuple(vehicles),
        offsets=offsets,
        links=tuple(links),
        delay_steps=delay_steps,
        loss=loss,
        channel_overrides=tuple(overrides),
        disturbances=disturbances,
        events=tuple(events),
        failure_policy=policy,
        acoustic=acoustic if isinstance(acoustic, AcousticParams) else None,
        shared_acoustic=acoustic if isinstance(acoustic, SharedAcousticParams) else None,
        disturbance_fmus=disturbance_fmus,
        hosting_groups=hosting_groups,
        measurement_noise=noise,
        actuator_lag=lag,
    )
