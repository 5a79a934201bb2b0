"""The [randomize] table of a scenario: what a Monte-Carlo study (`auv-cosim experiment montecarlo`)
varies from run to run besides the network's own draws, checked like every table, drawn and applied.

    [randomize]
    loss = [0.0, 0.2]                                  # network.loss ~ U(0.0, 0.2) per run
    initial_state = { x = 1.0, y = 1.0, psi = 0.1 }    # every vehicle: + N(0, sigma) per state
    disturbance_scale = [0.7, 1.3]                     # every disturbance x U(0.7, 1.3) per vehicle
    disturbance_phase = [0.0, 20.0]                    # tau(t) -> tau(t + U(0, 20) s) per vehicle
    parameters = { M = 0.1 }                           # plant parameter M x U(0.9, 1.1) per vehicle

    [randomize.vehicles.F1]                            # one vehicle's own (over the shared ones)
    initial_state = { x = 2.0 }

A vehicle's own tables are merged over the shared ones, key by key. Sigmas are in the state's unit
(m, rad, m/s, rad/s), >= 0; ranges are [low, high] with low <= high (loss in [0, 1), scale >= 0,
phase in s); parameter fractions f in [0, 1) mean value x U(1 - f, 1 + f), the value being the
scenario's ``parameters`` entry or else the plant FMU's start value.

The draws of one run come from one ``numpy.random.Generator`` (:func:`draw`), in this order: the
run's scenario seed (an integer in [0, 2**32)); the loss (when ranged); then per vehicle, in
[[vehicles]] order: the initial-state offsets (x, y, z, theta, psi, u, v, w, q, r order, those with
a sigma), the parameter factors (names sorted), the disturbance scale, the disturbance phase (each
when given). :func:`apply` writes them into the resolved scenario document, which is then an
ordinary scenario file: the run can be re-run alone.
"""

from __future__ import annotations

import copy
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from fmpy import read_model_description

from agents.messages import MEASUREMENT_NAMES
from orchestrator.runtime.checker import Checker
from orchestrator.runtime.disturbances import ALL_VEHICLES

VEHICLE_KEYS: tuple[str, ...] = ("initial_state", "parameters", "disturbance_scale", "disturbance_phase")
RANDOMIZE_KEYS: tuple[str, ...] = ("loss", *VEHICLE_KEYS, "vehicles")
SEED_BOUND = 2**32  # a run's scenario seed is drawn from [0, SEED_BOUND)
_T = re.compile(r"\bt\b")  # the time variable of a disturbance expression (the other names are longer)


@dataclass(frozen=True)
class VehicleRandomize:
    """What varies for one vehicle (the shared tables with its own merged over them)."""

    initial_state: dict[str, float] = field(default_factory=dict)  # state -> sigma
    parameters: dict[str, float] = field(default_factory=dict)  # name -> fraction f
    disturbance_scale: tuple[float, float] | None = None
    disturbance_phase: tuple[float, float] | None = None  # [s]


@dataclass(frozen=True)
class Randomize:
    """The checked [randomize] table: the loss range and every vehicle's part (vehicle order)."""

    loss: tuple[float, float] | None = None
    vehicles: dict[str, VehicleRandomize] = field(default_factory=dict)

    def varies(self) -> bool:
        """Whether anything is drawn (a loss range, or a vehicle's state, parameter or disturbance)."""
        return self.loss is not None or any(
            v.initial_state or v.parameters or v.disturbance_scale or v.disturbance_phase
            for v in self.vehicles.values()
        )

    def to_dict(self) -> dict:
        """A JSON-able form (for experiment.json)."""
        return {
            "loss": None if self.loss is None else list(self.loss),
            "vehicles": {
                name: {
                    "initial_state": dict(v.initial_state),
                    "parameters": dict(v.parameters),
                    "disturbance_scale": None if v.disturbance_scale is None else list(v.disturbance_scale),
                    "disturbance_phase": None if v.disturbance_phase is None else list(v.disturbance_phase),
                }
                for name, v in self.vehicles.items()
            },
        }


@dataclass(frozen=True)
class VehicleDraws:
    initial_state: dict[str, float]  # state -> offset added
    parameters: dict[str, float]  # name -> factor
    disturbance_scale: float | None
    disturbance_phase_s: float | None


@dataclass(frozen=True)
class RunDraws:
    """One run's draws, in the order they were taken."""

    seed: int
    loss: float | None
    vehicles: dict[str, VehicleDraws]


def _range(
    chk: Checker,
    table: Mapping,
    key: str,
    where: str,
    *,
    lo: float | None = None,
    hi: float | None = None,
    example: str,
) -> tuple[float, float] | None:
    """A range [low, high] of two finite numbers, low <= high, inside [lo, hi) when given."""
    if key not in table:
        return None
    value, dotted = table[key], f"{where}.{key}"
    if not (
        isinstance(value, list)
        and len(value) == 2
        and all(isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) for x in value)
    ):
        chk.error(dotted, value, f"must be a range [low, high] of two finite numbers, e.g. {example}")
        return None
    low, high = float(value[0]), float(value[1])
    if low > high:
        chk.error(dotted, value, f"low must be <= high, e.g. {example}")
        return None
    if (lo is not None and low < lo) or (hi is not None and high >= hi):
        bounds = f"[{'-inf' if lo is None else f'{lo:g}'}, {'inf' if hi is None else f'{hi:g}'})"
        chk.error(dotted, value, f"must lie in {bounds}, e.g. {example}")
        return None
    return low, high


def _vehicle_part(chk: Checker, table: Any, where: str) -> dict[str, Any]:
    """The vehicle keys of one table ([randomize] itself or [randomize.vehicles.<name>]), checked."""
    part: dict[str, Any] = {}
    sigmas = table.get("initial_state", {})
    if chk.keys(sigmas, f"{where}.initial_state", MEASUREMENT_NAMES):
        part["initial_state"] = {}
        for s in MEASUREMENT_NAMES:
            sigma = chk.number(sigmas, s, f"{where}.initial_state", lo=0.0)
            if sigma is not None:
                part["initial_state"][s] = sigma
    fractions = table.get("parameters", {})
    if not isinstance(fractions, Mapping):
        chk.error(f"{where}.parameters", fractions, "must be a table of plant parameter name = fraction")
    else:
        part["parameters"] = {}
        for name in fractions:
            f = chk.number(fractions, name, f"{where}.parameters", lo=0.0, hi=1.0, hi_open=True)
            if f is not None:
                part["parameters"][name] = f
    scale = _range(chk, table, "disturbance_scale", where, lo=0.0, example="[0.7, 1.3]")
    if scale is not None:
        part["disturbance_scale"] = scale
    phase = _range(chk, table, "disturbance_phase", where, example="[0.0, 20.0] (s)")
    if phase is not None:
        part["disturbance_phase"] = phase
    return part


def check_randomize(chk: Checker, table: Any, names: Sequence[str]) -> Randomize:
    """[randomize]: report every problem into ``chk``; return what is valid of it."""
    if not chk.keys(table, "randomize", RANDOMIZE_KEYS):
        return Randomize()
    loss = _range(chk, table, "loss", "randomize", lo=0.0, hi=1.0, example="[0.0, 0.2]")
    shared = _vehicle_part(chk, table, "randomize")
    own: dict[str, dict] = {}
    per_vehicle = table.get("vehicles", {})
    if chk.keys(per_vehicle, "randomize.vehicles", tuple(names)):
        for name in names:
            where = f"randomize.vehicles.{name}"
            if name in per_vehicle and chk.keys(per_vehicle[name], where, VEHICLE_KEYS):
                own[name] = _vehicle_part(chk, per_vehicle[name], where)
    vehicles = {}
    for name in names:
        mine = own.get(name, {})
        vehicles[name] = VehicleRandomize(
            initial_state={**shared.get("initial_state", {}), **mine.get("initial_state", {})},
            parameters={**shared.get("parameters", {}), **mine.get("parameters", {})},
            disturbance_scale=mine.get("disturbance_scale", shared.get("disturbance_scale")),
            disturbance_phase=mine.get("disturbance_phase", shared.get("disturbance_phase")),
        )
    return Randomize(loss=loss, vehicles=vehicles)


def draw(spec: Randomize, rng: np.random.Generator) -> RunDraws:
    """One run's draws from ``rng``, in the documented order (module docstring)."""
    seed = int(rng.integers(0, SEED_BOUND))
    loss = float(rng.uniform(*spec.loss)) if spec.loss is not None else None
    vehicles = {}
    for name, v in spec.vehicles.items():
        offsets = {
            s: float(rng.normal(0.0, v.initial_state[s])) for s in MEASUREMENT_NAMES if s in v.initial_state
        }
        factors = {
            p: float(rng.uniform(1.0 - v.parameters[p], 1.0 + v.parameters[p])) for p in sorted(v.parameters)
        }
        scale = float(rng.uniform(*v.disturbance_scale)) if v.disturbance_scale is not None else None
        phase = float(rng.uniform(*v.disturbance_phase)) if v.disturbance_phase is not None else None
        vehicles[name] = VehicleDraws(offsets, factors, scale, phase)
    return RunDraws(seed, loss, vehicles)


def _shifted(expr: Any, scale: float | None, phase_s: float | None) -> Any:
    """One disturbance value (a number, an expression of t, or a list of segments) x scale, with
    t -> t + phase_s in its expressions (the segments' ``until`` times stay)."""
    if isinstance(expr, list):
        return [{**seg, "expr": _shifted(seg["expr"], scale, phase_s)} for seg in expr]
    if isinstance(expr, str):
        if phase_s is not None:
            shift = f"(t + {phase_s!r})" if phase_s >= 0 else f"(t - {-phase_s!r})"
            expr = _T.sub(shift, expr)
        return expr if scale is None else f"{scale!r} * ({expr})"
    return expr if scale is None else scale * float(expr)


def _apply_disturbances(doc: dict, draws: RunDraws) -> None:
    """Every vehicle's disturbance table of its own ([disturbances.all] merged under it), scaled and
    shifted by its draws. ValueError when a disturbance comes from an FMU (it has no expression)."""
    tables = doc.get("disturbances", {})
    fmu = next((where for where, t in tables.items() if "fmu" in t), None)
    if fmu is not None:
        raise ValueError(
            f"randomize.disturbance_scale / disturbance_phase: [disturbances.{fmu}] is a disturbance "
            f"FMU, which has no expression to scale or shift; valid: expression disturbances only"
        )
    out = {}
    for entry in doc["vehicles"]:
        name = entry["name"]
        v = draws.vehicles[name]
        specs = {**tables.get(ALL_VEHICLES, {}), **tables.get(name, {})}
        if specs:
            out[name] = {
                ch: _shifted(e, v.disturbance_scale, v.disturbance_phase_s) for ch, e in specs.items()
            }
    doc["disturbances"] = out


def apply(doc: dict, draws: RunDraws, nominal: Mapping[str, Mapping[str, float]]) -> dict:
    """A copy of the resolved scenario document ``doc`` with one run's draws: the seed, the loss, the
    initial states, the plant parameters (``nominal[vehicle][name]`` where the scenario sets none)
    and the disturbances."""
    doc = copy.deepcopy(doc)
    doc["simulation"]["seed"] = draws.seed
    if draws.loss is not None:
        doc.setdefault("network", {})["loss"] = draws.loss
    for entry in doc["vehicles"]:
        v = draws.vehicles[entry["name"]]
        state = entry.setdefault("initial_state", {})
        for s, offset in v.initial_state.items():
            state[s] = float(state.get(s, 0.0)) + offset
        params = entry.setdefault("parameters", {})
        for p, factor in v.parameters.items():
            base = params[p] if p in params else nominal[entry["name"]][p]
            params[p] = float(base) * factor
    if any(
        v.disturbance_scale is not None or v.disturbance_phase_s is not None for v in draws.vehicles.values()
    ):
        _apply_disturbances(doc, draws)
    return doc


def plant_nominal(fmu: Path, names: Sequence[str], what: str) -> dict[str, float]:
    """Start values of the plant FMU's variables ``names`` (its own nominal coefficients);
    ValueError naming ``what`` asked for them when the FMU lacks one (or is an SSP system, whose
    components' start values are not looked up here)."""
    if Path(fmu).suffix.lower() == ".ssp":
        raise ValueError(
            f"{what} names {list(names)}, whose start values in the SSP system {Path(fmu).name} are not "
            "looked up; valid: set each in the vehicle's parameters (the drawn factor multiplies that value)"
        )
    md = read_model_description(str(fmu))
    by_name = {v.name: v for v in md.modelVariables}
    missing = [n for n in names if n not in by_name or by_name[n].start is None]
    if missing:
        valid = sorted(
            v.name for v in md.modelVariables if v.causality == "parameter" and v.start is not None
        )
        raise ValueError(
            f"{what} names {missing}, which the plant FMU {fmu.name} has no variable with a start value "
            f"for; valid: {', '.join(valid)}"
        )
    return {n: float(by_name[n].start) for n in names}
