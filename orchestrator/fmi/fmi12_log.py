"""FMU log messages of FMI 1.0 / 2.0 instances: one process-wide dispatcher, a sink per plant.

The FMI 1.0/2.0 logger is variadic (``message`` is a printf format), which ctypes cannot receive,
so FMPy routes it through a C proxy (fmpy/logging) that formats the message and calls ONE
process-wide Python callback: every ``addLoggerProxy`` (e.g. ``instantiate_fmu(logger=...)``)
replaces it. Giving each plant its own callback there would send every FMI 1/2 FMU's messages in
the process to the plant opened last, and once that plant is closed its ctypes thunk is freed
while the proxy still points to it: the next message of any FMI 1/2 instance (FMPy's default
callbacks included) would jump into freed memory and crash the process. So the proxy is only ever
given one callback that lives as long as the process, ``_dispatch_fmi12_log``, and each
instance gets its own callbacks struct (alive until freeInstance, as FMI requires) whose
componentEnvironment is a key to the plant's sink. FMI 1.0 has no componentEnvironment: its
logger gets the instance (fmiComponent), registered once the instance exists.

An adapter instantiates through :func:`instantiate_fmi12` and calls :func:`forget_log_sink` once
freeInstance has returned.
"""

from __future__ import annotations

import ctypes
import logging
import weakref
from collections.abc import Callable
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

_FMI12_LOG_SINKS: dict[int, Any] = {}  # componentEnvironment key or FMI 1.0 component -> WeakMethod
_FMI12_INSTANTIATING: list[Any] = []  # the sink of the instance being created (FMI 1.0 has no key yet)
_FMI12_KEYS = iter(range(1, 2**62))


def _dispatch_fmi12_log(
    env: int | None, instance: bytes | None, status: int, category: bytes | None, message: bytes | None
) -> None:
    """The one FMI 1.0/2.0 logger callback given to FMPy's proxy; routes a message to its plant."""
    ref = _FMI12_LOG_SINKS.get(env) if env is not None else None
    if ref is None and _FMI12_INSTANTIATING:
        ref = _FMI12_INSTANTIATING[-1]
    sink = ref() if ref is not None else None
    if sink is not None:
        sink(status, category, message)
        return
    # not a plant's instance (e.g. FMPy's default callbacks, as in simulate_fmu): FMPy's behaviour
    from fmpy.fmi1 import printLogMessage  # fmpy: loaded with the first FMU, not with this module

    printLogMessage(env, instance or b"", status, category or b"", message or b"")


_FMI12_LOGGER: Any = None  # the ctypes thunk of _dispatch_fmi12_log; created once, never freed
_FMI12_MEMORY: tuple[Any, Any] | None = None  # calloc / free thunks for the callbacks structs


def _fmi12_callbacks(version: str, key: int) -> Any:
    """A new FMI 1.0/2.0 callbacks struct whose logger goes through FMPy's proxy to the dispatcher."""
    global _FMI12_LOGGER, _FMI12_MEMORY
    from fmpy import calloc, free  # fmpy: loaded with the first FMU, not with this module
    from fmpy.fmi2 import (  # fmpy: loaded with the first FMU
        fmi2CallbackAllocateMemoryTYPE,
        fmi2CallbackFreeMemoryTYPE,
        fmi2CallbackLoggerTYPE,
    )

    if _FMI12_LOGGER is None:
        _FMI12_LOGGER = fmi2CallbackLoggerTYPE(_dispatch_fmi12_log)
        _FMI12_MEMORY = (fmi2CallbackAllocateMemoryTYPE(calloc), fmi2CallbackFreeMemoryTYPE(free))
    if version == "1":
        from fmpy.fmi1 import (  # fmpy: loaded with the first FMU
            fmi1CallbackAllocateMemoryTYPE,
            fmi1CallbackFreeMemoryTYPE,
            fmi1CallbackFunctions,
            fmi1CallbackLoggerTYPE,
        )

        callbacks = fmi1CallbackFunctions()
        callbacks.logger = ctypes.cast(_FMI12_LOGGER, fmi1CallbackLoggerTYPE)
        callbacks.allocateMemory = ctypes.cast(_FMI12_MEMORY[0], fmi1CallbackAllocateMemoryTYPE)
        callbacks.freeMemory = ctypes.cast(_FMI12_MEMORY[1], fmi1CallbackFreeMemoryTYPE)
        callbacks.stepFinished = None
    else:
        from fmpy.fmi2 import fmi2CallbackFunctions  # fmpy: loaded with the first FMU

        callbacks = fmi2CallbackFunctions()
        callbacks.logger = _FMI12_LOGGER
        callbacks.allocateMemory, callbacks.freeMemory = _FMI12_MEMORY
        callbacks.componentEnvironment = key
    try:
        from fmpy.logging import addLoggerProxy  # fmpy: loaded with the first FMU

        # the proxy now calls _FMI12_LOGGER (process lifetime); the struct's logger becomes the proxy
        addLoggerProxy(ctypes.byref(callbacks))
    except Exception as e:  # as FMPy: without the proxy the messages arrive unformatted
        log.warning("FMPy's logger proxy is not available (%s): FMU messages are not formatted", e)
    return callbacks


def instantiate_fmi12(
    md: Any, version: str, unzip_dir: Path, fmi_type: str, sink: Callable[[int, Any, Any], None]
) -> tuple[Any, int]:
    """Instantiate an FMI 1.0/2.0 FMU (as fmpy.simulation.instantiate_fmu) with its own log sink.

    md: the FMU's model description; version: "1" or "2"; unzip_dir: the extracted FMU; fmi_type:
    "CoSimulation" or "ModelExchange"; sink(status, category, message): a bound method, held weakly,
    that receives the instance's messages. Returns the FMPy FMU object and the instance's key (for
    :func:`forget_log_sink`).
    """
    from fmpy.fmi1 import FMU1Model, FMU1Slave  # fmpy: loaded with the first FMU
    from fmpy.fmi2 import FMU2Model, FMU2Slave  # fmpy: loaded with the first FMU

    cs = fmi_type == "CoSimulation"
    kind = md.coSimulation if cs else md.modelExchange
    args = dict(guid=md.guid, unzipDirectory=str(unzip_dir), modelIdentifier=kind.modelIdentifier)
    key = next(_FMI12_KEYS)
    ref = weakref.WeakMethod(sink)
    callbacks = _fmi12_callbacks(version, key)
    _FMI12_LOG_SINKS[key] = ref
    _FMI12_INSTANTIATING.append(ref)
    try:
        if version == "1":
            fmu = (FMU1Slave if cs else FMU1Model)(**args)
            fmu.instantiate(functions=callbacks)
            _FMI12_LOG_SINKS[fmu.component] = ref
        else:
            fmu = (FMU2Slave if cs else FMU2Model)(**args)
            fmu.instantiate(callbacks=callbacks)
    except BaseException:
        _FMI12_LOG_SINKS.pop(key, None)
        raise
    finally:
        _FMI12_INSTANTIATING.remove(ref)
    return fmu, key


def forget_log_sink(key: Any) -> None:
    """Stop routing messages of ``key`` (an instance's key, or an FMI 1.0 component) to its plant."""
    _FMI12_LOG_SINKS.pop(key, None)
