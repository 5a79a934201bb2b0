"""The FMU verbs on an SSP system: what `fmu inspect SYSTEM.ssp` prints, and how `fmu simulate
SYSTEM.ssp` opens and drives it (orchestrator/fmi/cli.py dispatches here for an .ssp file).

Inspection reads the SSD and each component's modelDescription; nothing is instantiated.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from orchestrator.fmi.experiment import resolve_times
from orchestrator.fmi.inspection import INTERFACE_NAMES, inspect_fmu
from orchestrator.fmi.loader import open_fmu
from orchestrator.fmi.plant import Plant
from orchestrator.fmi.ssp import SystemDescription, read_system
from orchestrator.fmi.system_plant import MASTERS, feedthrough, step_order, system_model_description

log = logging.getLogger(__name__)

Drive = Callable[[float, float], None]  # drive(t, dt): one step from t to t + dt


def system_model(path: Path) -> Any:
    """The system's modelDescription as one FMU (system_plant.system_model_description): for
    interface maps and draft maps."""
    system = read_system(path)
    try:
        mds = [inspect_fmu(c.fmu).model_description for c in system.components]
        return system_model_description(system, mds)
    finally:
        system.close()


def system_experiment(
    path: Path, start: float | None, stop: float | None, step: float | None
) -> tuple[float, float, float]:
    """(start, stop, step) [s]: as given, else the SSD's DefaultExperiment (and FixedStepMaster
    stepSize), else 0, start + 1, (stop - start) / 500."""
    system = read_system(path)
    system.close()
    return resolve_times(start, stop, step, system.default_experiment, str(path))


def open_system_raw(
    path: Path, table: Any, input_csv: Path | None, h: float, common: dict[str, Any], system: dict[str, Any]
) -> tuple[Plant, Drive]:
    """The system without a map: input columns are system input connectors (the others are 0, or
    the start value of what one drives when that takes no 0: an enumeration without an item 0)."""
    plant = open_fmu(path, name=path.stem, **common, **system)
    names = list(plant.input_names)
    cols: list[int] = []
    if table is not None:
        bad = [n for n in table.names if n not in names]
        if bad:
            plant.close()
            raise ValueError(
                f"{input_csv}: column(s) {bad} are not inputs of the system {path.name}; valid: {names}"
            )
        cols = [names.index(n) for n in table.names]
        discrete = plant.discrete_inputs()
        table.discrete = [discrete[j] for j in cols]  # Integer, Boolean, Enumeration: held

    def at(t: float) -> list[Any]:
        u: list[Any] = list(plant.input_defaults)  # 0.0, or the start of an input that takes no 0.0
        if table is not None:
            for j, v in zip(cols, table.values(t), strict=True):
                u[j] = v
        return u

    if table is not None:  # the values at the start time, before the first step (as for an FMU)
        plant.set_inputs(at(common.get("start_time", 0.0)))

    def drive(t: float, step: float) -> None:
        plant.advance(t, step, at(t))

    return plant, drive


def describe_system(path: Path) -> str:
    """The text `fmu inspect SYSTEM.ssp` prints."""
    system = read_system(path)
    try:
        return "\n".join(_describe(system))
    finally:
        system.close()


def _describe(system: SystemDescription) -> list[str]:
    lines = [
        f"SSP system        {system.path}",
        f"SSP version       {system.version}",
        f"system            {system.name}",
        f"default experiment {system.default_experiment or 'none'}",
        f"inputs ({len(system.inputs)})       " + ", ".join(_conn(k) for k in system.inputs),
        f"outputs ({len(system.outputs)})      " + ", ".join(_conn(k) for k in system.outputs),
        f"components ({len(system.components)})",
    ]
    infos = []
    for c in system.components:
        info = inspect_fmu(c.fmu)
        infos.append(info)
        md = info.model_description
        runs = ", ".join(INTERFACE_NAMES[i] for i in info.interfaces) or "nothing (no CS or ME)"
        status = (
            "binary present"
            if info.has_binary
            else ("compile from sources" if info.has_sources else "NO BINARY")
        )
        fixed = info.flags.get("cs", {}).get("fixedInternalStepSize")
        lines.append(
            f"    {c.name:<14} {c.source}: FMI {info.fmi_version} {md.modelName}; runs {runs}; {status}"
        )
        if fixed:
            lines.append(f"    {'':<14} fixedInternalStepSize {fixed:g} s")
        lines.append(f"    {'':<14} in:  {', '.join(k.name for k in c.inputs) or '-'}")
        lines.append(f"    {'':<14} out: {', '.join(k.name for k in c.outputs) or '-'}")
        if c.unconnected:
            lines.append(f"    {'':<14} connected to nothing (start values kept): {', '.join(c.unconnected)}")
        if c.parameters:
            bound = ", ".join(f"{k} = {v!r}" for k, v in c.parameters.items())
            lines.append(f"    {'':<14} bound parameters: {bound}")
    lines.append(f"connections ({len(system.links)}, resolved through sub-systems)")
    for lk in system.links:
        conv = "" if (lk.factor, lk.offset) == (1.0, 0.0) else f"   (x {lk.factor:g} + {lk.offset:g})"
        lines.append(f"    {lk.start.path} -> {lk.end.path}{conv}")
    lines.append(f"parameter sets    {', '.join(system.parameter_sets) or 'none'}")
    direct = {
        c.name: feedthrough(c, i.model_description) for c, i in zip(system.components, infos, strict=True)
    }
    try:
        order = " -> ".join(system.components[i].name for i in step_order(system, direct))
        gs = f"gauss-seidel order {order}"
    except Exception as e:
        gs = f"gauss-seidel refused: {e}"
    lines.append(f"auv-cosim runs    masters {', '.join(MASTERS)}; {gs}")
    return lines


def _conn(k: Any) -> str:
    return k.name + (f" [{k.unit}]" if k.unit else "")


def split_variables(items: Sequence[str]) -> list[str]:
    """``--variables a.b,c.d`` (repeatable) as a flat list of ``component.variable`` names."""
    return [n.strip() for item in items for n in item.split(",") if n.strip()]
