"""The [disturbances] tables of a scenario, checked: per vehicle (or ``all``), each channel
tau_d1..tau_d5 an expression of t (orchestrator/runtime/expressions.py), or the outputs of a
disturbance FMU (:class:`DisturbanceFMU`; opened and stepped by orchestrator/runtime/disturbance_fmus.py).

Expressions are checked on their syntax and evaluated over the whole time grid (piece by piece,
within a budget of operations), so a value that is not finite is found at load time; an FMU source
is checked as far as it can be without opening the FMU (its variables are checked when it is
opened).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from agents.messages import DISTURBANCE_NAMES
from orchestrator.common import show_key
from orchestrator.runtime.checker import Checker, is_finite
from orchestrator.runtime.expressions import (
    EXPR_FUNCTIONS,
    MAX_EXPR_CHARS,
    check_expression,
    evaluate_expression,
    expression_operations,
    grid_chunks,
)
from orchestrator.runtime.fmu_ref import INTERFACES, check_fmu_ref, fmu_file

ALL_VEHICLES = "all"  # [disturbances.all] applies to every vehicle (a vehicle may not be named so)
DISTURBANCE_FMU_KEYS = ("fmu", "outputs", "scale", "parameters", "interface")  # an FMU source's keys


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

    def fmu_file(self) -> Path:
        """The FMU file (a builtin is built on demand)."""
        return fmu_file(self.fmu, self.path)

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


MAX_EXPR_WORK = 2 * 10**8
"""At load, the expressions are evaluated over the whole time grid: at most this many operations
(each expression's operations times the grid points it covers, summed over the scenario)."""


@dataclass(frozen=True)
class _Evaluation:
    """One expression to evaluate at load over the grid points in [lower, upper) [s]."""

    key: str
    expr: str
    lower: float
    upper: float


def _check_channel_value(chk: Checker, expr: Any, key: str, lower: float, upper: float) -> list[_Evaluation]:
    """One number or expression applying over [lower, upper) [s]: its syntax checked now, its
    evaluation over the grid returned (done by :func:`check_disturbances` once all are known)."""
    if isinstance(expr, bool) or not isinstance(expr, int | float | str):
        chk.error(key, expr, "must be a number or an expression of t (a string)")
        return []
    if not isinstance(expr, str):
        if not is_finite(expr):
            chk.error(key, expr, "must be a finite number or an expression of t (a string)")
        return []
    problems = check_expression(expr)
    if problems:
        chk.error(
            key,
            expr,
            "; ".join(problems) + f"; allowed: numbers, t, pi, + - * / **, "
            f"{', '.join(EXPR_FUNCTIONS)}(cond, a, b) with one of < <= > >=, "
            f"at most {MAX_EXPR_CHARS} characters",
        )
        return []
    return [_Evaluation(key, expr, lower, upper)]


def _evaluate(chk: Checker, job: _Evaluation, steps: int, h: float) -> None:
    """Evaluate one expression at t = 0 and over its grid points, piece by piece; report the first
    time it is not finite, or why it cannot be evaluated."""
    try:
        at_zero = evaluate_expression(job.expr, np.asarray([0.0]))
        covered = False  # whether the expression applies at a point of the grid
        for _, t in grid_chunks(steps, h):
            tt = t[(t >= job.lower) & (t < job.upper)]
            if not tt.size:
                continue
            covered = True
            bad = ~np.isfinite(evaluate_expression(job.expr, tt))
            if bad.any():
                chk.error(job.key, job.expr, f"is not finite at t = {float(tt[bad][0])} s")
                return
        if not covered and not np.isfinite(at_zero).all():
            chk.error(job.key, job.expr, "is not finite at t = 0.0 s")
    except Exception as exc:
        chk.error(job.key, job.expr, f"cannot be evaluated: {show_key(exc)}")


def _check_channel(chk: Checker, spec: Any, dotted: str) -> list[_Evaluation]:
    """One channel: a number, an expression, or a list of segments {until, expr}; the evaluations
    it needs."""
    if not isinstance(spec, list):
        return _check_channel_value(chk, spec, dotted, -math.inf, math.inf)
    if not spec:
        chk.error(dotted, spec, "a list of segments needs at least one {until = .., expr = ..}")
        return []
    jobs: list[_Evaluation] = []
    lower = -math.inf
    for i, seg in enumerate(spec):
        key = f"{dotted}[{i}]"
        if not chk.keys(seg, key, ("until", "expr"), required=("expr",)):
            continue
        last = i == len(spec) - 1
        if "until" in seg:
            until = chk.number(seg, "until", key)
            if until is not None and until <= lower:
                chk.error(key + ".until", seg["until"], f"must be > the previous segment's until ({lower} s)")
            upper = until if until is not None else math.inf
        elif not last:
            chk.missing(key + ".until", "every segment but the last needs until [s]")
            upper = math.inf
        else:
            upper = math.inf
        if "expr" in seg:
            jobs += _check_channel_value(chk, seg["expr"], key + ".expr", lower, upper)
        lower = upper
    return jobs


def _check_fmu_outputs(chk: Checker, table: Mapping, key: str) -> tuple[dict[str, str], bool]:
    """``outputs``: channel -> FMU output variable, a channel not also given as an expression."""
    outputs: dict[str, str] = {}
    out_t = table.get("outputs")
    if "outputs" not in table:
        chk.missing(key + ".outputs", 'a table channel = FMU output variable, e.g. { tau_d1 = "F_x" }')
        return outputs, False
    if not isinstance(out_t, Mapping) or not out_t:
        chk.error(key + ".outputs", out_t, "must be a non-empty table channel = FMU output variable name")
        return outputs, False
    ok = True
    chk.keys(out_t, key + ".outputs", DISTURBANCE_NAMES)
    for ch, var in out_t.items():
        if ch not in DISTURBANCE_NAMES:
            ok = False
        elif not isinstance(var, str) or not var:
            chk.error(f"{key}.outputs.{ch}", var, "must be the name of an output variable of the FMU")
            ok = False
        elif ch in table:
            chk.error(
                f"{key}.outputs.{ch}", var, f"{key}.{ch} is also given as an expression; give one of the two"
            )
            ok = False
        else:
            outputs[ch] = var
    return outputs, ok


def _check_fmu_scale(chk: Checker, table: Mapping, key: str, outputs: Mapping[str, str]) -> tuple[dict, bool]:
    """``scale``: one number for every output, or a table channel = number (1.0 where not given)."""
    scale: dict[str, float] = {ch: 1.0 for ch in outputs}
    sc = table.get("scale", 1.0)
    if isinstance(sc, Mapping):
        ok = True
        chk.keys(sc, key + ".scale", tuple(outputs) or DISTURBANCE_NAMES)
        for ch in sc:
            val = chk.number(sc, ch, key + ".scale")
            if val is None:
                ok = False
            elif ch in scale:
                scale[ch] = val
        return scale, ok
    val = chk.number(table, "scale", key, default=None) if "scale" in table else 1.0
    if val is None:
        chk.problems[-1] += " (or a table channel = number)"
        return scale, False
    return {ch: val for ch in outputs}, True


def _check_disturbance_fmu(
    chk: Checker, table: Mapping, key: str, where: str, base: Path
) -> DisturbanceFMU | None:
    """An FMU disturbance source of [disturbances.<where>], checked as far as possible without
    opening the FMU (that is done, with its variables, by open_disturbance_fmus)."""
    fmu = table.get("fmu")
    path: Path | None = None
    if "fmu" not in table:
        chk.missing(key + ".fmu", "an FMU source needs fmu = builtin name or FMU path (with outputs)")
        fmu_ok = False
    else:
        fmu_ok, path = check_fmu_ref(chk, fmu, key + ".fmu", base, noun="FMU", path_noun="a path")
    outputs, outputs_ok = _check_fmu_outputs(chk, table, key)
    scale, scale_ok = _check_fmu_scale(chk, table, key, outputs)
    params, params_ok = chk.number_table(
        table.get("parameters", {}), key + ".parameters", "FMU variable name"
    )
    interface = chk.choice(table, "interface", key, INTERFACES, default="auto")
    if not (fmu_ok and outputs_ok and scale_ok and params_ok) or interface is None:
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


def check_disturbances(
    chk: Checker, table: Any, names: tuple[str, ...], steps: int, h: float | None, base: Path
) -> tuple[dict[str, dict[str, Any]], dict[str, DisturbanceFMU]]:
    """[disturbances] of a scenario with vehicles ``names``, time grid t_k = k h (k < steps; none
    when the [simulation] is invalid) and directory ``base``: (where -> channel -> spec as written,
    where -> FMU source), ``where`` "all" or a vehicle. Every expression is evaluated over the grid,
    piece by piece, unless that would cost more than MAX_EXPR_WORK operations (then that is reported)."""
    disturbances: dict[str, dict[str, Any]] = {}
    sources: dict[str, DisturbanceFMU] = {}
    if not chk.keys(table, "disturbances", (ALL_VEHICLES, *names)):
        return disturbances, sources
    jobs: list[_Evaluation] = []
    for where, chans in table.items():
        if where != ALL_VEHICLES and where not in names:
            continue
        key = f"disturbances.{where}"
        if not chk.keys(chans, key, (*DISTURBANCE_NAMES, *DISTURBANCE_FMU_KEYS)):
            continue
        disturbances[where] = {}
        for ch, spec in chans.items():
            if ch in DISTURBANCE_NAMES:
                jobs += _check_channel(chk, spec, f"{key}.{ch}")
                disturbances[where][ch] = copy.deepcopy(spec)
        if any(k in chans for k in DISTURBANCE_FMU_KEYS):
            src = _check_disturbance_fmu(chk, chans, key, where, base)
            if src is not None:
                sources[where] = src
    if h is None:
        steps = 0
    work = sum(expression_operations(job.expr) for job in jobs) * max(steps, 1)
    if work > MAX_EXPR_WORK:
        chk.error(
            "disturbances",
            f"{len(jobs)} expression(s)",
            f"evaluating them over the {steps} steps of the run costs about {work:.3g} operations; "
            f"at most {MAX_EXPR_WORK:.0e}: shorten the run, use a larger step or simpler expressions",
        )
        return disturbances, sources
    for job in jobs:
        _evaluate(chk, job, steps, h or 1.0)
    return disturbances, sources
