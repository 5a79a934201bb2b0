"""Opening a plant FMU in this process: the interface chosen, the step checked, the adapter made.

:func:`open_in_process` is what an opened plant runs on, in the master's process or in a worker
(isolated.py); loader.py decides which.
"""

from __future__ import annotations

import logging
import math
from typing import Any

from orchestrator.fmi.cosimulation import CoSimulationPlant
from orchestrator.fmi.fmu_plant import FMUPlant
from orchestrator.fmi.inspection import INTERFACE_NAMES, FMUInfo
from orchestrator.fmi.interface_map import InterfaceMap
from orchestrator.fmi.model_exchange import ModelExchangePlant
from orchestrator.fmi.plant import PlantError

log = logging.getLogger(__name__)

STEP_TOLERANCE = 1e-9  # relative tolerance when checking that h is a multiple of a fixed step
ADAPTERS: dict[str, type[FMUPlant]] = {"cs": CoSimulationPlant, "me": ModelExchangePlant}


def choose_interface(info: FMUInfo, interface: str) -> str:
    """ "cs" or "me" for a request "auto" | "cs" | "me" (auto: Co-Simulation when the FMU has it)."""
    if interface not in ("auto", "cs", "me"):
        raise PlantError(f"{info.path}: interface {interface!r} is invalid; valid: 'auto', 'cs', 'me'")
    if not info.interfaces:
        declared = ", ".join(INTERFACE_NAMES[i] for i in info.declared)
        raise PlantError(
            f"{info.path}: provides only {declared}, which auv-cosim does not run; valid plant FMUs "
            f"have Co-Simulation or Model Exchange"
        )
    if interface == "auto":
        return "cs" if "cs" in info.interfaces else "me"
    if interface not in info.interfaces:
        raise PlantError(
            f"{info.path}: interface {interface!r} requested, but the FMU provides only "
            f"{list(info.interfaces)}"
        )
    return interface


def check_communication_step(
    info: FMUInfo, step: float, name: str = "", *, strict: bool = False, warn: bool = True
) -> None:
    """The communication step against the FMU's ``fixedInternalStepSize`` (FMI 3.0 CS).

    The standard makes that attribute information for the importer, not a constraint on the step
    (as fmusim and FMPy do, a step that is not a whole multiple runs, and the FMU reaches the
    communication point as it can). By default such a step runs with one warning (once per FMU
    and step in a process; ``warn=False``: none); ``strict`` refuses it when the FMU also declares
    canHandleVariableCommunicationStepSize=false (and warns otherwise).
    """
    flags = info.flags.get("cs", {})
    fixed = flags.get("fixedInternalStepSize")
    variable_ok = flags.get("canHandleVariableCommunicationStepSize", False)
    if not fixed or step_is_multiple(step, fixed):
        return
    multiples = ", ".join(f"{k * fixed:g}" for k in (1, 2, 5, 10))
    msg = (
        f"{info.path}: plant {name!r}: communication step {step:g} s is not a multiple of the FMU's "
        f"fixedInternalStepSize {fixed:g} s"
    )
    if strict and not variable_ok:
        raise PlantError(
            f"{msg}; valid with --strict (strict_fmi): k * {fixed:g} s (e.g. {multiples}) (the FMU "
            f"declares canHandleVariableCommunicationStepSize=false)"
        )
    key = (str(info.path), step, fixed)
    if warn and key not in _WARNED:
        _WARNED.add(key)
        refusal = "" if variable_ok else "; --strict (strict_fmi) refuses such a step"
        log.warning(
            "%s: it runs, the FMU reaching each communication point with internal steps of its own "
            "choosing, so results may differ from those at k * %g s (e.g. %s); FMI leaves the step "
            "to the importer%s",
            msg,
            fixed,
            multiples,
            refusal,
        )


_WARNED: set[tuple[str, float, float]] = set()  # (FMU, step, fixed step) warned about in this process


def step_is_multiple(step: float, fixed: float) -> bool:
    """Whether ``step`` is a whole multiple (>= 1) of ``fixed``, to STEP_TOLERANCE."""
    ratio = step / fixed
    return round(ratio) >= 1 and abs(ratio - round(ratio)) <= STEP_TOLERANCE * max(1.0, ratio)


def checked_interface(
    info: FMUInfo, name: str, step: float, interface: str, *, strict: bool = False, warn: bool = True
) -> str:
    """The interface to open ("cs" | "me"), after checking the request, the communication step and
    what the standard requires of the importer (``strict``: as :func:`check_communication_step`)."""
    iface = choose_interface(info, interface)
    if not (isinstance(step, int | float) and math.isfinite(step) and step > 0):
        raise PlantError(
            f"plant {name!r}: communication step {step!r} is invalid; valid: a positive number [s]"
        )
    if iface == "cs":
        check_communication_step(info, step, name, strict=strict, warn=warn)
    return iface


def open_in_process(
    info: FMUInfo,
    imap: InterfaceMap | None,
    *,
    name: str,
    step: float,
    interface: str,
    strict_fmi: bool = False,
    **kwargs: Any,
) -> FMUPlant:
    """The adapter of the interface (checked first, without warnings: the opener has warned) in this
    process; ``kwargs`` as ``FMUPlant``'s."""
    iface = checked_interface(info, name, step, interface, strict=strict_fmi, warn=False)
    return ADAPTERS[iface](info, imap, name=name, step=step, interface=iface, **kwargs)
