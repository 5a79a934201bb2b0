"""Opening a plant FMU: :func:`open_plant` (through an interface map) and :func:`open_fmu` (raw).

``open_plant`` loads any FMI 1.0 / 2.0 / 3.0 FMU through an interface map and returns a
:class:`~orchestrator.fmi.plant.Plant` that the master steps in lock-step:

- Co-Simulation (:class:`~orchestrator.fmi.cosimulation.CoSimulationPlant`): inputs set,
  ``doStep(t, h)``, outputs read; one ``set``/``get`` call per step on pre-built value-reference
  arrays (the hot path).
- Model Exchange (:class:`~orchestrator.fmi.model_exchange.ModelExchangePlant`): integrated between
  communication points with CVode or a fixed-step method, events handled.
- Process isolation (:class:`~orchestrator.fmi.isolated.IsolatedPlant`): an FMU that declares
  ``canBeInstantiatedOnlyOncePerProcess`` runs in its own worker process behind the same API.

The FMU is checked on load (:func:`~orchestrator.fmi.inspection.inspect_fmu`): file present, a zip
archive, a well-formed modelDescription, FMI version and interface types, a binary for this
platform (source FMUs are compiled with the machine's C compiler), the capability flags. Failures
raise :class:`~orchestrator.fmi.plant.PlantError` (or a subclass) whose message names the file or
variable, the bad value and what would be valid.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

from orchestrator.common import close_matches
from orchestrator.fmi.in_process import ADAPTERS, checked_interface
from orchestrator.fmi.inspection import FMUInfo, inspect_fmu
from orchestrator.fmi.interface_map import InterfaceMap, check_against_model, load_interface_map
from orchestrator.fmi.isolated import IsolatedPlant
from orchestrator.fmi.plant import Plant, PlantError
from orchestrator.fmi.variables import (
    FLOAT64_TYPES,
    clocks,
    element_names,
    is_numeric,
    resolve,
    unused_variables,
)

log = logging.getLogger(__name__)

Interface = Literal["auto", "cs", "me"]
Solver = Literal["cvode", "rk4", "euler"]


def open_plant(
    fmu: Path | str,
    interface_map: Path | str | InterfaceMap,
    *,
    name: str,
    step: float,
    interface: Interface = "auto",
    initial_state: dict[str, float] | None = None,
    parameters: dict[str, float] | None = None,
    start_time: float = 0.0,
    solver: Solver = "cvode",
    relative_tolerance: float = 1e-8,
    solver_step: float | None = None,
    isolate: bool | None = None,
    strict_fmi: bool = False,
) -> Plant:
    """Load a plant FMU through its interface map, instantiate and initialise it at ``start_time``.

    step: the communication step h [s] the master will use (checked against a fixed internal step).
    interface: "cs" | "me" | "auto" (Co-Simulation when the FMU has it, else Model Exchange).
    initial_state: canonical names (x, y, ..., r) in canonical units, set through the map's [initial].
    parameters: FMU variable names or map aliases ([parameters]) -> value (alias values are mapped
        with the alias's scale/offset).
    solver, relative_tolerance, solver_step: Model Exchange integration (CVode with that tolerance, or
        fixed-step "rk4"/"euler" with internal step ``solver_step`` [s], default min(h, 1e-3)).
    isolate: run the FMU in its own worker process; None = when the FMU declares
        canBeInstantiatedOnlyOncePerProcess.
    strict_fmi: refuse, rather than run with a warning, a step that FMI leaves to the importer: one
        that is not a multiple of the FMU's fixedInternalStepSize when it declares
        canHandleVariableCommunicationStepSize=false (docs/plants.md, capability flags).
    """
    fmu = Path(fmu)
    imap = interface_map if isinstance(interface_map, InterfaceMap) else load_interface_map(interface_map)
    info = inspect_fmu(fmu)
    check_against_model(imap, info.model_description, fmu_name=fmu.name)
    return open_inspected(
        info,
        imap=imap,
        name=name,
        step=step,
        interface=interface,
        initial_state=dict(initial_state or {}),
        parameters=dict(parameters or {}),
        start_time=start_time,
        solver=solver,
        relative_tolerance=relative_tolerance,
        solver_step=solver_step,
        isolate=isolate,
        strict_fmi=strict_fmi,
    )


def open_fmu(
    fmu: Path | str,
    *,
    step: float,
    name: str = "fmu",
    interface: Interface = "auto",
    outputs: Sequence[str] | None = None,
    inputs: Sequence[str] | None = None,
    parameters: dict[str, float] | None = None,
    start_time: float = 0.0,
    solver: Solver = "cvode",
    relative_tolerance: float = 1e-8,
    solver_step: float | None = None,
    isolate: bool | None = None,
    strict_fmi: bool = False,
) -> Plant:
    """Open any FMU without an interface map (raw FMU variables; `fmu simulate`, cross-checks).

    outputs: variables returned by ``measure()`` (default: every numeric output; an FMI 3.0 array is
    one value per element, ``x[1]`` ..); inputs: Float64 variables set by ``advance()`` (default:
    every Float64 input; arrays whole); parameters: FMU variable -> start value; strict_fmi: as for
    :func:`open_plant`. Variables of types auv-cosim does not use (String, Binary, Clock) are left
    alone (:func:`raw_variables`).
    """
    info = inspect_fmu(fmu)
    outputs, inputs = raw_variables(info, outputs, inputs)
    return open_inspected(
        info,
        imap=None,
        name=name,
        step=step,
        interface=interface,
        initial_state={},
        parameters=dict(parameters or {}),
        start_time=start_time,
        solver=solver,
        relative_tolerance=relative_tolerance,
        solver_step=solver_step,
        isolate=isolate,
        strict_fmi=strict_fmi,
        outputs=tuple(outputs),
        inputs=tuple(inputs),
    )


def raw_variables(
    info: FMUInfo, outputs: Sequence[str] | None, inputs: Sequence[str] | None
) -> tuple[list[str], list[str]]:
    """The scalars ``open_fmu`` reads and sets. Names may be variables (an FMI 3.0 array stands for
    all its elements, ``x[1]`` ..) or array elements. By default every numeric output and every Float64
    input; variables of the types auv-cosim does not use (String, Binary, Clock) are left alone, with
    a note. PlantError naming the variable otherwise."""
    md = info.model_description
    by_name = {v.name: v for v in md.modelVariables}

    def expand(kind: str, names: Sequence[str]) -> list[str]:
        out: list[str] = []
        for n in names:
            var = by_name.get(n)
            if var is not None:
                if not is_numeric(var):
                    raise PlantError(
                        f"{info.path}: {kind} variable {n!r} has type {var.type}, which auv-cosim does not "
                        f"read or set; valid: numeric variables"
                    )
                out += element_names(var)
            elif resolve(n, by_name) is not None:
                out.append(n)
            else:
                raise PlantError(
                    f"{info.path}: {kind} variable {n!r} does not exist; close matches: "
                    f"{close_matches(n, list(by_name))}"
                )
        return out

    unused = unused_variables(md)
    if unused and (outputs is None or inputs is None):
        log.info(
            "%s: left alone (types auv-cosim does not use): %s",
            info.path.name,
            ", ".join(f"{v.name} ({v.type} {v.causality})" for v in unused),
        )
    if outputs is None:
        outputs = [v.name for v in md.modelVariables if v.causality == "output" and is_numeric(v)]
    if inputs is None:
        inputs = [v.name for v in md.modelVariables if v.causality == "input" and v.type in FLOAT64_TYPES]
        held = [
            v for v in md.modelVariables if v.causality == "input" and is_numeric(v) and v.name not in inputs
        ]
        if held:
            log.info(
                "%s: inputs set only as Float64: %s keep their start values",
                info.path.name,
                ", ".join(f"{v.name} ({v.type})" for v in held),
            )
    return expand("output", outputs), expand("input", inputs)


def check_clocks(info: FMUInfo, iface: str) -> None:
    """Model Exchange with clocks needs the importer to tick them in Event Mode: refused. In
    Co-Simulation without event mode the FMU handles its clocks itself: noted."""
    found = clocks(info.model_description)
    if not found:
        return
    names = ", ".join(v.name for v in found)
    if iface == "me":
        raise PlantError(
            f"{info.path}: Model Exchange with clocks ({names}): auv-cosim does not activate clocks; "
            f"valid: Co-Simulation (the FMU handles its clocks itself), or an FMU without clocks"
        )
    log.info(
        "%s: clocks %s are handled by the FMU itself (Co-Simulation without event mode)", info.path, names
    )


def open_inspected(
    info: FMUInfo,
    *,
    imap: InterfaceMap | None,
    name: str,
    step: float,
    interface: str,
    isolate: bool | None,
    strict_fmi: bool = False,
    **kwargs: Any,
) -> Plant:
    """Open an inspected FMU (``imap`` already checked against it, or None for raw variables): in this
    process, or in a worker process when ``isolate`` is true, or None and the FMU declares
    canBeInstantiatedOnlyOncePerProcess. ``kwargs``: the adapter's other arguments (``FMUPlant``)."""
    iface = checked_interface(info, name, step, interface, strict=strict_fmi)
    check_clocks(info, iface)
    kwargs.update(name=name, step=step, interface=iface)
    if isolate is None:
        isolate = info.only_once_per_process(iface)
        if isolate:
            log.info(
                "plant %s: %s declares canBeInstantiatedOnlyOncePerProcess: running it in its own process",
                name,
                info.path.name,
            )
    if isolate:
        return IsolatedPlant(info.path, imap, strict_fmi=strict_fmi, **kwargs)
    return ADAPTERS[iface](info, imap, **kwargs)
