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
from orchestrator.fmi.inspection import REAL_TYPES, FMUInfo, inspect_fmu
from orchestrator.fmi.interface_map import InterfaceMap, check_against_model, load_interface_map
from orchestrator.fmi.isolated import IsolatedPlant
from orchestrator.fmi.plant import Plant, PlantError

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

    outputs: variables returned by ``measure()`` (default: every output); inputs: Real variables
    set by ``advance()`` (default: every Real input); parameters: FMU variable -> start value;
    strict_fmi: as for :func:`open_plant`.
    """
    info = inspect_fmu(fmu)
    md = info.model_description
    by_name = {v.name: v for v in md.modelVariables}
    if outputs is None:
        outputs = [v.name for v in md.modelVariables if v.causality == "output"]
    if inputs is None:
        inputs = [v.name for v in md.modelVariables if v.causality == "input" and v.type in REAL_TYPES]
    for kind, names in (("output", outputs), ("input", inputs)):
        for n in names:
            if n not in by_name:
                raise PlantError(
                    f"{info.path}: {kind} variable {n!r} does not exist; close matches: "
                    f"{close_matches(n, list(by_name))}"
                )
    for n in inputs:
        if by_name[n].type not in REAL_TYPES:
            raise PlantError(f"{info.path}: input {n!r} has type {by_name[n].type}; valid: Real/Float64")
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
