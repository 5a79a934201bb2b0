"""Scenario files: TOML schema, complete validation, resolution into dataclasses (schema: docs/scenarios.md).

:func:`load_scenario` reads a TOML scenario and checks ALL of it before anything starts: unknown keys
(with close matches), types, ranges, vehicle names in links and events, disturbance expressions
(parsed safely and evaluated over the whole time grid), and every vehicle's agent configuration
(through ``agents.agent.validate_agent_config``). Every problem is collected and reported at once;
each line names the file, the dotted key, the bad value and what would be valid.
"""

from __future__ import annotations

import ast
import copy
import dataclasses
import math
import operator
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from agents.messages import DISTURBANCE_NAMES, MEASUREMENT_NAMES
from orchestrator.common import close_matches, did_you_mean
from orchestrator.runtime.network import BUSY_POLICIES, NETWORK_MODELS, AcousticParams

ROLES = ("leader", "follower")
INTERFACES = ("auto", "cs", "me")
POLICIES = ("stop", "continue")
EVENT_KINDS = ("link_down", "link_up", "formation", "kill_agent", "set_parameter")
PARAMETER_TARGETS = ("plant", "agent")
ALL_VEHICLES = "all"  # [disturbances.all] applies to every vehicle (a vehicle may not be named so)
DISTURBANCE_FMU_KEYS = ("fmu", "outputs", "scale", "parameters", "interface")  # an FMU source's keys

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
)
SIMULATION_KEYS = ("stop_time", "step", "seed")
VEHICLE_KEYS = ("name", "role", "plant", "map", "interface", "initial_state", "parameters", "agent")
EVENT_KEYS = {
    "link_down": ("time", "kind", "between"),
    "link_up": ("time", "kind", "between"),
    "formation": ("time", "kind", "offsets"),
    "kill_agent": ("time", "kind", "vehicle"),
    "set_parameter": ("time", "kind", "vehicle", "target", "name", "value"),
}
# keys of each agent config that the orchestrator fills in (a scenario may not set them)
ORCHESTRATOR_AGENT_KEYS = ("name", "role", "step", "neighbours", "leader_weight", "offsets")

# Disturbance expressions: functions and names allowed (vectorised over the time grid).
EXPR_FUNCTIONS: dict[str, Any] = {
    "sin": np.sin,
    "cos": np.cos,
    "exp": np.exp,
    "sqrt": np.sqrt,
    "abs": np.abs,
    "where": np.where,
}
EXPR_NAMES = ("t", "pi")
_EXPR_BINOPS = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/", ast.Pow: "**"}
_EXPR_CMPOPS = {ast.Lt: "<", ast.LtE: "<=", ast.Gt: ">", ast.GtE: ">="}
_EXPR_OPERATORS = {
    ast.Add: operator.add,
    ast.Sub: operator.sub,
    ast.Mult: operator.mul,
    ast.Div: operator.truediv,
    ast.Pow: operator.pow,
    ast.USub: operator.neg,
    ast.UAdd: operator.pos,
    ast.Lt: operator.lt,
    ast.LtE: operator.le,
    ast.Gt: operator.gt,
    ast.GtE: operator.ge,
}


ACOUSTIC_KEYS: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(AcousticParams))
"""Keys of [network.acoustic] (orchestrator/runtime/network.py, AcousticParams: units in the names)."""


class ScenarioError(ValueError):
    """A scenario that cannot run. ``problems`` lists every problem found, one line each."""

    def __init__(self, problems: list[str]):
        self.problems = list(problems)
        head = f"{len(problems)} problem(s) in the scenario:" if len(problems) > 1 else "bad scenario:"
        super().__init__(head + "\n  " + "\n  ".join(problems))


# --------------------------------------------------------------------------------------------
# resolved dataclasses


@dataclass(frozen=True)
class Simulation:
    stop_time: float  # [s]
    step: float  # communication step h [s]
    seed: int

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

    @property
    def builtin(self) -> bool:
        return self.fmu is None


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
class DisturbanceFMU:
    """A disturbance FMU source: ``[disturbances.<where>]`` with ``fmu`` and ``outputs``.

    One instance per table: ``[disturbances.all]`` is one FMU shared by every vehicle (the same
    ocean), ``[disturbances.<vehicle>]`` that vehicle's own. It is stepped in the master's lock-step;
    the value applied over [t_k, t_k + h) is ``scale * output`` read at t_k (zero-order hold).
    """

    where: str  # "all" or a vehicle name
    fmu: str  # builtin name or the path as written
    path: Path | None  # resolved FMU path (None for a builtin: built on demand)
    outputs: dict[str, str]  # canonical disturbance channel -> FMU output variable
    scale: dict[str, float]  # channel -> factor (1.0 when not given)
    parameters: dict[str, float]  # FMU variable -> start value
    interface: str = "auto"  # "auto" | "cs" | "me"

    @property
    def builtin(self) -> bool:
        return self.path is None

    def to_dict(self) -> dict:
        d: dict[str, Any] = {
            "fmu": self.fmu if self.path is None else str(self.path),
            "outputs": dict(self.outputs),
            "scale": dict(self.scale),
            "interface": self.interface,
        }
        if self.parameters:
            d["parameters"] = dict(self.parameters)
        return d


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
    agent_defaults: dict = field(default_factory=dict)
    acoustic: AcousticParams | None = None  # [network] model = "acoustic" (None: "ideal")
    disturbance_fmus: dict[str, DisturbanceFMU] = field(default_factory=dict)  # "all"/vehicle -> source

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
        t = np.arange(self.simulation.steps, dtype=float) * self.simulation.step
        table = np.zeros((t.size, len(DISTURBANCE_NAMES)))
        specs = {**self.disturbances.get(ALL_VEHICLES, {}), **self.disturbances.get(name, {})}
        fmu_channels = self.disturbance_fmu_channels(name)
        for j, channel in enumerate(DISTURBANCE_NAMES):
            if channel in specs and channel not in fmu_channels:  # an FMU channel stays 0 here
                table[:, j] = evaluate_disturbance(specs[channel], t)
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
            vehicles.append(d)
        network: dict[str, Any] = {"delay_steps": self.delay_steps, "loss": self.loss}
        if self.acoustic is not None:  # only then, so an ideal scenario resolves as before
            network["model"] = "acoustic"
            network["acoustic"] = {
                f.name: getattr(self.acoustic, f.name) for f in dataclasses.fields(self.acoustic)
            }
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
        return out

    def resolved_toml(self) -> str:
        import tomli_w

        return (
            f"# resolved from {self.path.name}: the scenario's defaults filled in, the seed actually used,\n"
            "# paths absolute, each vehicle's agent table merged ([agent], [agent.<role>], its own)\n"
            + tomli_w.dumps(self.to_dict())
        )


# --------------------------------------------------------------------------------------------
# disturbance expressions


def _show(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def check_expression(expr: str) -> list[str]:
    """Problems of one disturbance expression (empty when it is allowed).

    Allowed: numbers, ``t`` [s], ``pi``, + - * / ** (unary + -), sin cos exp sqrt abs, one comparison
    < <= > >= (for ``where(cond, a, b)``), parentheses.
    """
    try:
        tree = ast.parse(expr.strip(), mode="eval")
    except SyntaxError as exc:
        return [f"is not an expression ({exc.msg})"]
    problems: list[str] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Expression | ast.Load):
            continue
        if isinstance(node, ast.Constant):
            if isinstance(node.value, bool) or not isinstance(node.value, int | float):
                problems.append(f"constant {node.value!r} is not a number")
        elif isinstance(node, ast.Name):
            if node.id not in EXPR_NAMES and node.id not in EXPR_FUNCTIONS:
                close = close_matches(node.id, [*EXPR_NAMES, *EXPR_FUNCTIONS], n=3)
                hint = f" (did you mean {', '.join(close)}?)" if close else ""
                problems.append(f"unknown name {node.id!r}{hint}")
        elif isinstance(node, ast.BinOp):
            if type(node.op) not in _EXPR_BINOPS:
                problems.append(f"operator {type(node.op).__name__} is not allowed")
        elif isinstance(node, ast.UnaryOp):
            if not isinstance(node.op, ast.USub | ast.UAdd):
                problems.append(f"operator {type(node.op).__name__} is not allowed")
        elif isinstance(node, ast.Compare):
            if len(node.ops) != 1 or type(node.ops[0]) not in _EXPR_CMPOPS:
                problems.append("only one comparison < <= > >= at a time is allowed")
        elif isinstance(node, ast.Call):
            if not isinstance(node.func, ast.Name) or node.func.id not in EXPR_FUNCTIONS:
                problems.append(f"call of {ast.unparse(node.func)!r} is not allowed")
            elif node.keywords:
                problems.append(f"{node.func.id}() takes no keyword arguments")
            else:
                want = 3 if node.func.id == "where" else 1
                if len(node.args) != want:
                    problems.append(f"{node.func.id}() takes {want} argument(s), got {len(node.args)}")
        elif isinstance(node, ast.operator | ast.unaryop | ast.cmpop):
            continue
        else:
            problems.append(f"{type(node).__name__} is not allowed")
    for node in ast.walk(tree):
        if isinstance(node, ast.Name) and node.id in EXPR_FUNCTIONS:
            parent_ok = any(isinstance(p, ast.Call) and p.func is node for p in ast.walk(tree))
            if not parent_ok:
                problems.append(f"function {node.id!r} used as a value")
    return problems


def _evaluate_expression(expr: str, t: np.ndarray) -> np.ndarray:
    from simpleeval import SimpleEval

    evaluator = SimpleEval(operators=_EXPR_OPERATORS, functions=EXPR_FUNCTIONS, names={"t": t, "pi": math.pi})
    with np.errstate(all="ignore"):
        value = evaluator.eval(expr.strip())
    return np.broadcast_to(np.asarray(value, dtype=float), t.shape).astype(float)


def evaluate_disturbance(spec: Any, t: np.ndarray) -> np.ndarray:
    """Evaluate one channel's spec (number, expression, or list of {until, expr} segments) at times t [s]."""
    if isinstance(spec, int | float):
        return np.full(t.shape, float(spec))
    if isinstance(spec, str):
        return _evaluate_expression(spec, t)
    out = np.empty(t.shape)
    lower = -math.inf
    for seg in spec:
        upper = float(seg.get("until", math.inf))
        mask = (t >= lower) & (t < upper)
        out[mask] = evaluate_disturbance(seg["expr"], t[mask])
        lower = upper
    return out


# --------------------------------------------------------------------------------------------
# the checker


class _Checker:
    def __init__(self, path: Path):
        self.file = str(path)
        self.problems: list[str] = []

    def error(self, key: str, value: Any, what: str) -> None:
        self.problems.append(f"{self.file}: {key} = {_show(value)}: {what}")

    def missing(self, key: str, what: str) -> None:
        self.problems.append(f"{self.file}: {key} is missing: {what}")

    def keys(self, table: Any, where: str, allowed: tuple[str, ...], required: tuple[str, ...] = ()) -> bool:
        """Unknown keys (with close matches) and missing required keys; False when not a table."""
        if not isinstance(table, Mapping):
            self.error(where, table, "must be a table")
            return False
        for key in table:
            if key not in allowed:
                hint = did_you_mean(str(key), allowed, n=3)
                self.error(
                    f"{where}.{key}" if where else key,
                    table[key],
                    f"unknown key; {hint}valid keys: {', '.join(allowed)}",
                )
        for key in required:
            if key not in table:
                self.missing(f"{where}.{key}" if where else key, f"required in {where or 'the file'}")
        return True

    def number(
        self,
        table: Mapping,
        key: str,
        where: str,
        *,
        default: Any = None,
        required: bool = False,
        lo: float | None = None,
        lo_open: bool = False,
        hi: float | None = None,
        hi_open: bool = False,
        integer: bool = False,
    ) -> Any:
        dotted = f"{where}.{key}" if where else key
        if key not in table:
            if required:
                self.missing(dotted, "a number is required")
            return default
        value = table[key]
        kind = "an integer" if integer else "a number"
        if (
            isinstance(value, bool)
            or not isinstance(value, int | float)
            or (integer and not isinstance(value, int))
        ):
            self.error(dotted, value, f"must be {kind}")
            return default
        if not math.isfinite(value):
            self.error(dotted, value, f"must be a finite {kind}")
            return default
        left = f"{'(' if lo_open else '['}{'-inf' if lo is None else lo}"
        right = f"{'inf' if hi is None else hi}{')' if hi_open or hi is None else ']'}"
        rng = f"{left}, {right}"
        if lo is not None and (value < lo or (lo_open and value == lo)):
            self.error(dotted, value, f"must be in {rng}")
            return default
        if hi is not None and (value > hi or (hi_open and value == hi)):
            self.error(dotted, value, f"must be in {rng}")
            return default
        return int(value) if integer else float(value)

    def choice(
        self,
        table: Mapping,
        key: str,
        where: str,
        valid: tuple[str, ...],
        default: str | None = None,
        required: bool = False,
    ) -> str | None:
        dotted = f"{where}.{key}" if where else key
        if key not in table:
            if required:
                self.missing(dotted, f"one of {', '.join(valid)}")
            return default
        value = table[key]
        if value not in valid:
            hint = did_you_mean(str(value), valid, n=2)
            self.error(dotted, value, f"{hint}valid: {', '.join(valid)}")
            return default
        return value

    def vector3(self, value: Any, dotted: str) -> tuple[float, float, float] | None:
        if (
            not isinstance(value, list)
            or len(value) != 3
            or any(isinstance(x, bool) or not isinstance(x, int | float) for x in value)
        ):
            self.error(dotted, value, "must be a list of 3 numbers [m] (x forward, y starboard, z down)")
            return None
        return (float(value[0]), float(value[1]), float(value[2]))

    def vehicle_name(
        self,
        value: Any,
        dotted: str,
        names: tuple[str, ...],
        roles: dict[str, str] | None = None,
        role: str | None = None,
    ) -> str | None:
        valid = names if role is None else tuple(n for n in names if roles and roles.get(n) == role)
        if value not in valid:
            hint = did_you_mean(str(value), valid, n=2)
            what = "vehicle" if role is None else role
            self.error(dotted, value, f"unknown {what}; {hint}valid: {', '.join(valid) or '(none)'}")
            return None
        return value

    def pair(self, value: Any, dotted: str, names: tuple[str, ...]) -> tuple[str, str] | None:
        if not isinstance(value, list) or len(value) != 2 or not all(isinstance(x, str) for x in value):
            self.error(dotted, value, f"must be a pair of vehicle names, e.g. {list(names[:2])}")
            return None
        a = self.vehicle_name(value[0], dotted + "[0]", names)
        b = self.vehicle_name(value[1], dotted + "[1]", names)
        if a is None or b is None:
            return None
        if a == b:
            self.error(dotted, value, "a link joins two different vehicles")
            return None
        return a, b


def _deep_merge(base: Mapping, over: Mapping) -> dict:
    out = copy.deepcopy(dict(base))
    for k, v in over.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = _deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def _check_disturbance_spec(chk: _Checker, spec: Any, dotted: str, t: np.ndarray) -> None:
    def one(expr: Any, key: str, tt: np.ndarray) -> None:
        if isinstance(expr, bool) or not isinstance(expr, int | float | str):
            chk.error(key, expr, "must be a number or an expression of t (a string)")
            return
        if isinstance(expr, str):
            problems = check_expression(expr)
            if problems:
                chk.error(
                    key,
                    expr,
                    "; ".join(problems) + f"; allowed: numbers, t, pi, + - * / **, "
                    f"{', '.join(EXPR_FUNCTIONS)}(cond, a, b) with one of < <= > >=",
                )
                return
            try:
                values = _evaluate_expression(expr, np.asarray([0.0]))
                if tt.size:
                    values = _evaluate_expression(expr, tt)
            except Exception as exc:
                chk.error(key, expr, f"cannot be evaluated: {exc}")
                return
            bad = ~np.isfinite(values)
            if bad.any():
                chk.error(key, expr, f"is not finite at t = {float(tt[bad][0]) if tt.size else 0.0} s")

    if isinstance(spec, list):
        if not spec:
            chk.error(dotted, spec, "a list of segments needs at least one {until = .., expr = ..}")
            return
        lower = -math.inf
        for i, seg in enumerate(spec):
            key = f"{dotted}[{i}]"
            if not chk.keys(seg, key, ("until", "expr"), required=("expr",)):
                continue
            last = i == len(spec) - 1
            if "until" in seg:
                until = chk.number(seg, "until", key)
                if until is not None and until <= lower:
                    chk.error(
                        key + ".until", seg["until"], f"must be > the previous segment's until ({lower} s)"
                    )
                upper = until if until is not None else math.inf
            elif not last:
                chk.missing(key + ".until", "every segment but the last needs until [s]")
                upper = math.inf
            else:
                upper = math.inf
            if "expr" in seg:
                one(seg["expr"], key + ".expr", t[(t >= lower) & (t < upper)])
            lower = upper
    else:
        one(spec, dotted, t)


def _check_disturbance_fmu(
    chk: _Checker, table: Mapping, key: str, where: str, base: Path
) -> DisturbanceFMU | None:
    """An FMU disturbance source of [disturbances.<where>], checked as far as possible without
    opening the FMU (that is done, with its variables, by orchestrator.runtime.master at open)."""
    ok = True
    fmu = table.get("fmu")
    path: Path | None = None
    if "fmu" not in table:
        chk.missing(key + ".fmu", "an FMU source needs fmu = builtin name or FMU path (with outputs)")
        ok = False
    elif not isinstance(fmu, str) or not fmu:
        chk.error(key + ".fmu", fmu, "must be a builtin FMU name or an FMU path relative to the scenario")
        ok = False
    elif fmu.endswith(".fmu") or "/" in fmu or "\\" in fmu:
        path = (base / fmu).resolve()
        if not path.is_file():
            chk.error(key + ".fmu", fmu, f"no such FMU file ({path})")
            ok = False
    else:
        from fmus import build

        builtins = tuple(build.BUILTIN_PLANTS)
        if fmu not in builtins:
            hint = did_you_mean(fmu, builtins, n=2)
            chk.error(
                key + ".fmu",
                fmu,
                f"unknown builtin FMU; {hint}valid: {', '.join(builtins)} or a path ending in .fmu",
            )
            ok = False
    outputs: dict[str, str] = {}
    out_t = table.get("outputs")
    if "outputs" not in table:
        chk.missing(key + ".outputs", 'a table channel = FMU output variable, e.g. { tau_d1 = "F_x" }')
        ok = False
    elif not isinstance(out_t, Mapping) or not out_t:
        chk.error(key + ".outputs", out_t, "must be a non-empty table channel = FMU output variable name")
        ok = False
    elif chk.keys(out_t, key + ".outputs", DISTURBANCE_NAMES):
        for ch, var in out_t.items():
            if ch not in DISTURBANCE_NAMES:
                ok = False
            elif not isinstance(var, str) or not var:
                chk.error(f"{key}.outputs.{ch}", var, "must be the name of an output variable of the FMU")
                ok = False
            elif ch in table:
                chk.error(
                    f"{key}.outputs.{ch}",
                    var,
                    f"{key}.{ch} is also given as an expression; give one of the two",
                )
                ok = False
            else:
                outputs[ch] = var
    scale: dict[str, float] = {ch: 1.0 for ch in outputs}
    sc = table.get("scale", 1.0)
    if isinstance(sc, Mapping):
        if chk.keys(sc, key + ".scale", tuple(outputs) or DISTURBANCE_NAMES):
            for ch in sc:
                val = chk.number(sc, ch, key + ".scale")
                if val is None:
                    ok = False
                elif ch in scale:
                    scale[ch] = val
        else:
            ok = False
    else:
        val = chk.number(table, "scale", key, default=None) if "scale" in table else 1.0
        if val is None:
            chk.problems[-1] += " (or a table channel = number)"
            ok = False
        else:
            scale = {ch: val for ch in outputs}
    params: dict[str, float] = {}
    par_t = table.get("parameters", {})
    if not isinstance(par_t, Mapping):
        chk.error(key + ".parameters", par_t, "must be a table of FMU variable name = number")
        ok = False
    else:
        for p in par_t:
            val = chk.number(par_t, p, key + ".parameters")
            if val is None:
                ok = False
            else:
                params[p] = val
    interface = chk.choice(table, "interface", key, INTERFACES, default="auto")
    if not ok or interface is None:
        return None
    return DisturbanceFMU(
        where=where,
        fmu=fmu,
        path=path,
        outputs=outputs,
        scale=scale,
        parameters=params,
        interface=interface,
    )


# --------------------------------------------------------------------------------------------
# loading


def _resolve_plant(chk: _Checker, v: Mapping, key: str, base: Path) -> tuple[str, Path | None, Path | None]:
    plant = v.get("plant")
    map_path: Path | None = None
    if "map" in v:
        if not isinstance(v["map"], str):
            chk.error(key + ".map", v["map"], "must be a path (string) relative to the scenario file")
        else:
            map_path = (base / v["map"]).resolve()
            if not map_path.is_file():
                chk.error(key + ".map", v["map"], f"no such interface map file ({map_path})")
    if not isinstance(plant, str) or not plant:
        chk.error(
            key + ".plant", plant, "must be a builtin plant name or an FMU path relative to the scenario"
        )
        return str(plant), None, map_path
    if plant.endswith(".fmu") or "/" in plant or "\\" in plant:
        fmu = (base / plant).resolve()
        if not fmu.is_file():
            chk.error(key + ".plant", plant, f"no such FMU file ({fmu})")
        if map_path is None and "map" not in v:
            chk.missing(key + ".map", "an FMU given by path needs its interface map (a TOML file)")
        return plant, fmu, map_path
    from fmus import build

    builtins = tuple(build.BUILTIN_PLANTS)
    if plant not in builtins:
        hint = did_you_mean(plant, builtins, n=2)
        chk.error(
            key + ".plant",
            plant,
            f"unknown builtin plant; {hint}valid: {', '.join(builtins)} or an FMU path ending in .fmu",
        )
    return plant, None, map_path


def load_scenario(path: str | Path, *, check_agents: bool = True) -> Scenario:
    """Load and completely validate a scenario file; raises ScenarioError listing every problem.

    check_agents=False skips ``validate_agent_config`` (for tools that only read a scenario).
    """
    path = Path(path)
    chk = _Checker(path)
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ScenarioError([f"{path}: no such scenario file"]) from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError([f"{path}: not valid TOML: {exc}"]) from None
    base = path.resolve().parent
    chk.keys(doc, "", TOP_KEYS, required=("simulation", "vehicles"))

    # [simulation]
    sim_t = doc.get("simulation", {})
    stop_time = step = None
    seed = 0
    if chk.keys(sim_t, "simulation", SIMULATION_KEYS, required=("stop_time", "step")):
        stop_time = chk.number(sim_t, "stop_time", "simulation", lo=0.0, lo_open=True)
        step = chk.number(sim_t, "step", "simulation", lo=0.0, lo_open=True)
        seed = chk.number(sim_t, "seed", "simulation", default=0, lo=0, integer=True)
        if stop_time is not None and step is not None:
            n = round(stop_time / step)
            if n < 1 or abs(n * step - stop_time) > 1e-9 * max(1.0, stop_time):
                chk.error(
                    "simulation.stop_time",
                    sim_t["stop_time"],
                    f"must be a whole number of steps of {step} s (e.g. {max(1, n) * step:g})",
                )
    steps = round(stop_time / step) if stop_time and step else 0
    t_grid = np.arange(steps, dtype=float) * step if steps else np.zeros(0)

    # [agent] shared defaults
    agent_defaults = doc.get("agent", {})
    if not isinstance(agent_defaults, Mapping):
        chk.error("agent", agent_defaults, "must be a table (the agent config shared by every vehicle)")
        agent_defaults = {}
    for r in ROLES:
        if r in agent_defaults and not isinstance(agent_defaults[r], Mapping):
            chk.error(f"agent.{r}", agent_defaults[r], f"must be a table (agent config shared by every {r})")
            agent_defaults = {k: v for k, v in agent_defaults.items() if k != r}
    shared = {k: v for k, v in agent_defaults.items() if k not in ROLES}

    # [[vehicles]]
    raw_vehicles = doc.get("vehicles", [])
    if not isinstance(raw_vehicles, list) or not raw_vehicles:
        if "vehicles" in doc:
            chk.error("vehicles", raw_vehicles, "must be a non-empty array of tables [[vehicles]]")
        raw_vehicles = []
    names: list[str] = []
    roles: dict[str, str] = {}
    partial: list[dict] = []
    for i, v in enumerate(raw_vehicles):
        key = f"vehicles[{i}]"
        if not chk.keys(v, key, VEHICLE_KEYS, required=("name", "role", "plant")):
            continue
        name = v.get("name")
        if not isinstance(name, str) or not name.isidentifier():
            chk.error(key + ".name", name, 'must be an identifier (letters, digits, _), e.g. "F1"')
            continue
        if name == ALL_VEHICLES:
            chk.error(key + ".name", name, f"{ALL_VEHICLES!r} is reserved ([disturbances.{ALL_VEHICLES}])")
            continue
        if name in names:
            chk.error(key + ".name", name, "duplicate vehicle name; names must be unique")
            continue
        key = f"vehicles[{i}] ({name})"
        role = chk.choice(v, "role", key, ROLES, required=True)
        interface = chk.choice(v, "interface", key, INTERFACES, default="auto")
        plant, fmu, map_path = _resolve_plant(chk, v, key, base)
        initial: dict[str, float] = {}
        init_t = v.get("initial_state", {})
        if chk.keys(init_t, key + ".initial_state", MEASUREMENT_NAMES):
            for s in init_t:
                if s in MEASUREMENT_NAMES:
                    val = chk.number(init_t, s, key + ".initial_state")
                    if val is not None:
                        initial[s] = val
        params: dict[str, float] = {}
        par_t = v.get("parameters", {})
        if not isinstance(par_t, Mapping):
            chk.error(key + ".parameters", par_t, "must be a table of plant parameter name = number")
        else:
            for p in par_t:
                val = chk.number(par_t, p, key + ".parameters")
                if val is not None:
                    params[p] = val
        user_agent = v.get("agent", {})
        if not isinstance(user_agent, Mapping):
            chk.error(key + ".agent", user_agent, "must be a table (this vehicle's agent config)")
            user_agent = {}
        merged = _deep_merge(_deep_merge(shared, agent_defaults.get(role, {})), user_agent)
        for k in ORCHESTRATOR_AGENT_KEYS:
            if k in merged:
                chk.error(
                    f"{key}.agent.{k}",
                    merged[k],
                    "is set by the orchestrator from the scenario "
                    "(vehicles, topology, formation, simulation); remove it",
                )
                merged.pop(k)
        names.append(name)
        if role is not None:
            roles[name] = role
        partial.append(
            dict(
                index=i,
                name=name,
                role=role,
                plant=plant,
                fmu=fmu,
                map=map_path,
                interface=interface,
                initial=initial,
                params=params,
                user=merged,
            )
        )
    leaders = [n for n in names if roles.get(n) == "leader"]
    if names and len(leaders) != 1:
        chk.error(
            "vehicles[*].role",
            [roles.get(n) for n in names],
            f"exactly one vehicle must be the leader (found {len(leaders)}: {leaders})",
        )
    followers = tuple(n for n in names if roles.get(n) == "follower")
    leader = leaders[0] if len(leaders) == 1 else None
    tnames = tuple(names)

    # [formation]
    offsets: dict[str, tuple[float, float, float]] = {}
    form_t = doc.get("formation", {})
    if chk.keys(form_t, "formation", ("offsets",), required=("offsets",) if followers else ()):
        off_t = form_t.get("offsets", {})
        if chk.keys(off_t, "formation.offsets", followers):
            for n in followers:
                if n in off_t:
                    vec = chk.vector3(off_t[n], f"formation.offsets.{n}")
                    if vec is not None:
                        offsets[n] = vec
                else:
                    chk.missing(
                        f"formation.offsets.{n}", "every follower needs its offset d_i0 [m], e.g. [-3, 0, 0]"
                    )

    # [topology]
    links: list[Link] = []
    topo_t = doc.get("topology", {})
    if chk.keys(topo_t, "topology", ("links",)):
        raw_links = topo_t.get("links", [])
        if not isinstance(raw_links, list):
            chk.error("topology.links", raw_links, "must be an array of tables [[topology.links]]")
            raw_links = []
        seen: set[frozenset] = set()
        for i, lk in enumerate(raw_links):
            key = f"topology.links[{i}]"
            if not chk.keys(lk, key, ("between", "weight"), required=("between",)):
                continue
            pair = chk.pair(lk.get("between"), key + ".between", tnames) if "between" in lk else None
            weight = chk.number(lk, "weight", key, default=1.0, lo=0.0, lo_open=True)
            if pair is None:
                continue
            if frozenset(pair) in seen:
                chk.error(key + ".between", lk["between"], "duplicate link (links are undirected)")
                continue
            seen.add(frozenset(pair))
            links.append(Link(pair[0], pair[1], weight))
    link_set = {frozenset((lk.a, lk.b)) for lk in links}
    link_valid = [f"{lk.a}-{lk.b}" for lk in links]

    # [network]
    net_t = doc.get("network", {})
    delay_steps, loss = 1, 0.0
    overrides: list[ChannelOverride] = []
    acoustic: AcousticParams | None = None
    if chk.keys(net_t, "network", ("delay_steps", "loss", "links", "model", "acoustic")):
        model = chk.choice(net_t, "model", "network", NETWORK_MODELS, default="ideal")
        ac_t = net_t.get("acoustic", {})
        if "acoustic" in net_t and model != "acoustic" and net_t.get("model", "ideal") == model:
            chk.error("network.acoustic", ac_t, 'only valid with network.model = "acoustic"')
        elif model == "acoustic" and chk.keys(ac_t, "network.acoustic", ACOUSTIC_KEYS):
            d0 = AcousticParams()
            kw: dict[str, Any] = {}
            for key in ("sound_speed_m_s", "bit_rate_bps", "range_50_m", "range_width_m", "max_range_m"):
                kw[key] = chk.number(
                    ac_t, key, "network.acoustic", default=getattr(d0, key), lo=0.0, lo_open=True
                )
            kw["header_bytes"] = chk.number(
                ac_t, "header_bytes", "network.acoustic", default=d0.header_bytes, lo=0, integer=True
            )
            kw["busy_policy"] = chk.choice(
                ac_t, "busy_policy", "network.acoustic", BUSY_POLICIES, default=d0.busy_policy
            )
            acoustic = AcousticParams(**kw)
        delay_steps = chk.number(net_t, "delay_steps", "network", default=1, lo=1, integer=True)
        loss = chk.number(net_t, "loss", "network", default=0.0, lo=0.0, hi=1.0, hi_open=True)
        raw = net_t.get("links", [])
        if not isinstance(raw, list):
            chk.error("network.links", raw, "must be an array of tables [[network.links]]")
            raw = []
        for i, o in enumerate(raw):
            key = f"network.links[{i}]"
            if not chk.keys(o, key, ("between", "delay_steps", "loss"), required=("between",)):
                continue
            pair = chk.pair(o.get("between"), key + ".between", tnames) if "between" in o else None
            d = chk.number(o, "delay_steps", key, default=delay_steps, lo=1, integer=True)
            p = chk.number(o, "loss", key, default=loss, lo=0.0, hi=1.0, hi_open=True)
            if pair is None:
                continue
            if frozenset(pair) not in link_set:
                chk.error(
                    key + ".between",
                    o["between"],
                    f"not a link of [topology]; links: {', '.join(link_valid)}",
                )
                continue
            overrides.append(ChannelOverride(pair[0], pair[1], d, p))

    # [disturbances]
    dist_t = doc.get("disturbances", {})
    disturbances: dict[str, dict[str, Any]] = {}
    disturbance_fmus: dict[str, DisturbanceFMU] = {}
    if chk.keys(dist_t, "disturbances", (ALL_VEHICLES, *tnames)):
        for vname, chans in dist_t.items():
            if vname != ALL_VEHICLES and vname not in tnames:
                continue
            key = f"disturbances.{vname}"
            if not chk.keys(chans, key, (*DISTURBANCE_NAMES, *DISTURBANCE_FMU_KEYS)):
                continue
            disturbances[vname] = {}
            for ch, spec in chans.items():
                if ch in DISTURBANCE_NAMES:
                    _check_disturbance_spec(chk, spec, f"{key}.{ch}", t_grid)
                    disturbances[vname][ch] = copy.deepcopy(spec)
            if any(k in chans for k in DISTURBANCE_FMU_KEYS):
                src = _check_disturbance_fmu(chk, chans, key, vname, base)
                if src is not None:
                    disturbance_fmus[vname] = src

    # [[events]]
    events: list[Event] = []
    raw_events = doc.get("events", [])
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
        time = chk.number(ev, "time", key, lo=0.0)
        data: dict[str, Any] = {}
        if kind in ("link_down", "link_up"):
            pair = chk.pair(ev["between"], key + ".between", tnames)
            if pair is not None and frozenset(pair) not in link_set:
                chk.error(
                    key + ".between",
                    ev["between"],
                    f"not a link of [topology]; links: {', '.join(link_valid)}",
                )
            elif pair is not None:
                data["between"] = list(pair)
        elif kind == "formation":
            offs = ev["offsets"]
            if chk.keys(offs, key + ".offsets", followers):
                data["offsets"] = {}
                for n, vec in offs.items():
                    if n in followers:
                        val = chk.vector3(vec, f"{key}.offsets.{n}")
                        if val is not None:
                            data["offsets"][n] = list(val)
        elif kind == "kill_agent":
            n = chk.vehicle_name(ev["vehicle"], key + ".vehicle", tnames)
            if n is not None:
                data["vehicle"] = n
        elif kind == "set_parameter":
            n = chk.vehicle_name(ev["vehicle"], key + ".vehicle", tnames)
            target = chk.choice(ev, "target", key, PARAMETER_TARGETS)
            pname = ev["name"]
            if not isinstance(pname, str) or not pname:
                chk.error(key + ".name", pname, "must be a parameter name (plant) or a dotted agent key")
            value = chk.number(ev, "value", key)
            if n is not None and target is not None and value is not None and isinstance(pname, str):
                data.update(vehicle=n, target=target, name=pname, value=value)
        if time is None or not data:
            continue
        k = math.ceil(time / step - 1e-9) if step else 0
        if steps and k >= steps:
            chk.error(key + ".time", ev["time"], f"must be before simulation.stop_time ({stop_time} s)")
            continue
        events.append(Event(time=time, step=k, kind=kind, data=data, index=i))
    events.sort(key=lambda e: (e.step, e.index))

    # [failure]
    fail_t = doc.get("failure", {})
    policy = "stop"
    if chk.keys(fail_t, "failure", ("policy",)):
        policy = chk.choice(fail_t, "policy", "failure", POLICIES, default="stop")

    # agent configs (orchestrator keys + the scenario's agent table), validated by the agents package
    vehicles: list[Vehicle] = []
    for p in partial:
        name, role = p["name"], p["role"]
        config = {"name": name, "role": role, "step": step, **copy.deepcopy(p["user"])}
        if role == "follower":
            config["neighbours"] = {
                (lk.b if lk.a == name else lk.a): lk.weight
                for lk in links
                if name in (lk.a, lk.b) and leader not in (lk.a, lk.b)
            }
            config["leader_weight"] = next((lk.weight for lk in links if {lk.a, lk.b} == {name, leader}), 0.0)
            config["offsets"] = {n: list(o) for n, o in offsets.items()}
        if check_agents and role is not None and step is not None:
            from agents.agent import validate_agent_config

            try:  # make_agent gets the config as written (it validates again); this checks it now
                validate_agent_config(
                    copy.deepcopy(config), where=f"{path}: vehicles[{p['index']}] ({name}).agent"
                )
            except ValueError as exc:
                chk.problems.append(str(exc))
        vehicles.append(
            Vehicle(
                name=name,
                role=role,
                plant=p["plant"],
                fmu=p["fmu"],
                map=p["map"],
                interface=p["interface"],
                initial_state=p["initial"],
                parameters=p["params"],
                agent_user=p["user"],
                agent=config,
            )
        )

    if chk.problems:
        raise ScenarioError(chk.problems)
    return Scenario(
        path=path,
        simulation=Simulation(stop_time, step, seed),
        vehicles=tuple(vehicles),
        offsets=offsets,
        links=tuple(links),
        delay_steps=delay_steps,
        loss=loss,
        channel_overrides=tuple(overrides),
        disturbances=disturbances,
        events=tuple(events),
        failure_policy=policy,
        agent_defaults=copy.deepcopy(dict(agent_defaults)),
        acoustic=acoustic,
        disturbance_fmus=disturbance_fmus,
    )
