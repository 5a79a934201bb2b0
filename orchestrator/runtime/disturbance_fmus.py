"""The disturbance FMUs of a scenario at run time: opened at t = 0, checked against their variables,
stepped in the master's lock-step after the plants.

Their outputs read at t_k (before the step from t_k to t_k + h) are what the plants get over
[t_k, t_k + h), the same zero-order hold as the commands; a vehicle's channel from an FMU replaces
that channel of its expression row (scenario.disturbance_fmu_channels says which).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from agents.messages import DISTURBANCE_NAMES
from orchestrator.common import did_you_mean, show_key, show_value
from orchestrator.fmi.inspection import inspect_fmu
from orchestrator.fmi.interface_map import initial_settable
from orchestrator.fmi.loader import open_fmu
from orchestrator.runtime.disturbances import DisturbanceFMU
from orchestrator.runtime.scenario import Scenario, ScenarioError

log = logging.getLogger(__name__)


class DisturbanceSources:
    """The scenario's disturbance FMUs, opened (raw outputs, no inputs) and stepped in lock-step."""

    def __init__(self, scenario: Scenario, fmus: dict[str, Any], outputs: dict[str, tuple[str, ...]]):
        self._list = list(fmus.items())  # ("all" / vehicle, its opened FMU: a Plant in raw form)
        # vehicle -> [(column j, source, index of the output in that FMU's outputs, scale)]
        self.channels: dict[str, list[tuple[int, str, int, float]]] = {}
        for n in scenario.names:
            chans = scenario.disturbance_fmu_channels(n)
            self.channels[n] = [
                (DISTURBANCE_NAMES.index(ch), where, outputs[where].index(var), scale)
                for ch, (where, var, scale) in sorted(chans.items())
            ]

    def __bool__(self) -> bool:
        return bool(self._list)

    def apply(self, rows: dict[str, list[float]]) -> dict[str, list[float]]:
        """Each vehicle's 5 disturbances at t_k: its expression row with the FMU channels replaced by
        scale * (that FMU's output at t_k)."""
        values = {where: fmu.measure() for where, fmu in self._list}
        out: dict[str, list[float]] = {}
        for n, row in rows.items():
            chans = self.channels.get(n)
            if chans:
                row = list(row)
                for j, where, i, scale in chans:
                    row[j] = scale * values[where][i] if scale != 1.0 else values[where][i]
            out[n] = row
        return out

    def advance(self, t: float, h: float) -> None:
        for _, fmu in self._list:
            fmu.advance(t, h, ())

    def close(self) -> None:
        for _, fmu in self._list:
            try:
                fmu.close()
            except Exception:
                log.warning("error while closing a disturbance FMU", exc_info=True)


def _check_outputs(scenario: Scenario, where: str, src: DisturbanceFMU, path: Path) -> None:
    """ScenarioError unless every variable ``src`` names is an output of the FMU at ``path`` and
    every parameter it sets is a variable of the FMU whose start value can be set."""
    key = f"disturbances.{where}"
    try:
        md = inspect_fmu(path).model_description
    except Exception as exc:
        raise ScenarioError(
            [f"{scenario.path}: {key}.fmu = {show_value(src.fmu)}: cannot be read ({exc})"]
        ) from exc
    by_name = {v.name: v for v in md.modelVariables}
    valid = [v.name for v in md.modelVariables if v.causality == "output"]
    problems = []
    for ch, var in src.outputs.items():
        if var in by_name and by_name[var].causality == "output":
            continue
        hint = did_you_mean(show_key(var), valid)
        what = (
            f"is not an output of {path.name} (causality {by_name[var].causality})"
            if var in by_name
            else f"no such variable in {path.name}"
        )
        problems.append(
            f"{scenario.path}: {key}.outputs.{ch} = {show_value(var)}: {what}; {hint}"
            f"valid outputs: {', '.join(valid) or '(none)'}"
        )
    settable = [v.name for v in md.modelVariables if initial_settable(v)]
    for name, value in src.parameters.items():
        if name in by_name and initial_settable(by_name[name]):
            continue
        what = (
            f"cannot be set in {path.name} (causality {by_name[name].causality}, variability "
            f"{by_name[name].variability})"
            if name in by_name
            else f"no such variable in {path.name}"
        )
        problems.append(
            f"{scenario.path}: {key}.parameters.{show_key(name)} = {show_value(value)}: {what}; "
            f"{did_you_mean(show_key(name), settable)}valid parameters: {', '.join(settable) or '(none)'}"
        )
    if problems:
        raise ScenarioError(problems)


def open_disturbance_fmus(scenario: Scenario) -> DisturbanceSources:
    """Open every disturbance FMU of the scenario at t = 0 and check it: the FMU exists (a builtin is
    built on demand), each named variable exists and is an output. Raises ScenarioError naming the
    file, the key, the bad value and the valid outputs (close matches first)."""
    fmus: dict[str, Any] = {}
    outputs: dict[str, tuple[str, ...]] = {}
    try:
        for where, src in scenario.disturbance_fmus.items():
            path = src.fmu_file()
            _check_outputs(scenario, where, src, path)
            names = tuple(dict.fromkeys(src.outputs.values()))
            fmus[where] = open_fmu(
                path,
                step=scenario.simulation.step,
                name=f"disturbances.{where}",
                interface=src.interface,
                outputs=names,
                inputs=(),
                parameters=dict(src.parameters),
            )
            outputs[where] = names
    except BaseException:
        for f in fmus.values():
            f.close()
        raise
    return DisturbanceSources(scenario, fmus, outputs)
