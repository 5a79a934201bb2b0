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
from orchestrator.fmi.inspection import FMUInfo
from orchestrator.fmi.interface_map import InterfaceMap
from orchestrator.fmi.model_exchange import ModelExchangePlant
from orchestrator.fmi.plant import PlantError

log = logging.getLogger(__name__)

STEP_TOLERANCE = 1e-9  # relative tolerance when checking that h is a multiple of a fixed step
ADAPTERS: dict[str, type[FMUPlant]] = {"cs": CoSimulationPlant, "me": ModelExchangePlant}


def choose_interface(info: FMUInfo, interface: str) -> str:
    """ "cs" or "me" for a request "auto" | "cs" | "me" (auto: Co-Simulation when the FMU has it)."""
    if interface == "auto":
        return "cs" if "cs" in info.interfaces else "me"
    if interface not in ("cs", "me"):
        raise PlantError(f"{info.path}: interface {interface!r} is invalid; valid: 'auto', 'cs', 'me'")
    if interface not in info.interfaces:
        raise PlantError(
            f"{info.path}: interface {interface!r} requested, but the FMU provides only "
            f"{list(info.interfaces)}"
        )
    return interface


def check_communication_step(info: FMUInfo, step: float, name: str = "") -> None:
    """A CS FMU with a fixed internal step forces the communication step to be a multiple of it."""
    flags = info.flags.get("cs", {})
    fixed = flags.get("fixedInternalStepSize")
    variable_ok = flags.get("canHandleVariableCommunicationStepSize", True)
    if not fixed:
        return
    ratio = step / fixed
    if abs(ratio - round(ratio)) <= STEP_TOLERANCE * max(1.0, ratio) and round(ratio) >= 1:
        return
    multiples = ", ".join(f"{k * fixed:g}" for k in (1, 2, 5, 10))
    msg = (
        f"{info.path}: plant {name!r}: communication step {step:g} s is not a multiple of the FMU's "
        f"fixedInternalStepSize {fixed:g} s; valid: k * {fixed:g} s (e.g. {multiples})"
    )
    if not variable_ok:
        raise PlantError(msg + " (the FMU declares canHandleVariableCommunicationStepSize=false)")
    log.warning(msg)


def checked_interface(info: FMUInfo, name: str, step: float, interface: str) -> str:
    """The interface to open ("cs" | "me"), after checking the request and the communication step."""
    iface = choose_interface(info, interface)
    if not (isinstance(step, int | float) and math.isfinite(step) and step > 0):
        raise PlantError(
            f"plant {name!r}: communication step {step!r} is invalid; valid: a positive number [s]"
        )
    if iface == "cs":
        check_communication_step(info, step, name)
    return iface


def open_in_process(
    info: FMUInfo, imap: InterfaceMap | None, *, name: str, step: float, interface: str, **kwargs: Any
) -> FMUPlant:
    """The adapter of the interface (checked first) in this process; ``kwargs`` as ``FMUPlant``'s."""
    iface = checked_interface(info, name, step, interface)
    return ADAPTERS[iface](info, imap, name=name, step=step, interface=iface, **kwargs)
