"""FMU plant adapters: one vehicle's plant FMU behind the canonical interface (design §3, §4, §9).

``open_plant`` loads any FMI 1.0 / 2.0 / 3.0 FMU through an interface map and returns a
:class:`Plant` that the master steps in lock-step:

- Co-Simulation (:class:`CoSimulationPlant`): inputs set, ``doStep(t, h)``, outputs read; one
  ``set``/``get`` call per step on pre-built value-reference arrays (the hot path).
- Model Exchange (:class:`ModelExchangePlant`): integrated between communication points with
  SUNDIALS CVode (FMPy's binding; default) or a fixed-step RK4 / explicit Euler, the inputs held
  over the step (zero-order hold). Events are handled as a mature importer does: time events
  (``nextEventTime``), state events (event indicators: CVode's root finding, or sign change and
  bisection for the fixed-step methods), step events (``completedIntegratorStep``), and event
  iteration until no new discrete states are needed.
- Process isolation (:class:`IsolatedPlant`, orchestrator/fmi/isolated.py): an FMU that declares
  ``canBeInstantiatedOnlyOncePerProcess`` runs in its own worker process behind the same API.

The FMU is checked on load (:func:`inspect_fmu`): file present, a zip archive, a well-formed
modelDescription, FMI version and interface types, a binary for this platform (source FMUs are
compiled with the machine's C compiler), the capability flags. Failures raise :class:`PlantError`
(or a subclass) whose message names the file or variable, the bad value and what would be valid.
"""

from __future__ import annotations

import collections
import ctypes
import logging
import math
import os
import shutil
import struct
import subprocess
import tempfile
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal
from xml.etree import ElementTree

from agents.messages import DISTURBANCE_NAMES, MEASUREMENT_NAMES, Command
from orchestrator.common import close_matches
from orchestrator.fmi.interface_map import (
    Binding,
    InterfaceMap,
    InterfaceMapError,
    check_against_model,
    initial_settable,
    load_interface_map,
)

log = logging.getLogger(__name__)

Interface = Literal["auto", "cs", "me"]
Solver = Literal["cvode", "rk4", "euler"]

LOG_LINES_KEPT = 40  # FMU log lines kept for error messages
STEP_TOLERANCE = 1e-9
REAL_TYPES = (
    "Real",
    "Float64",
    "Float32",
)  # relative tolerance when checking that h is a multiple of a fixed step


class PlantError(RuntimeError):
    """An FMU that cannot be loaded or stepped; the message says which file/variable and why."""


class FMUStepError(PlantError):
    """An FMU returned an error status (the message carries the FMU's last log lines)."""


class PlantNaNError(PlantError):
    """A plant output is NaN or infinite (the message names vehicle, variable and time)."""


# --------------------------------------------------------------------------- inspection


@dataclass
class FMUInfo:
    """What an FMU is, read from its archive without instantiating it."""

    path: Path
    model_description: Any  # fmpy.model_description.ModelDescription
    fmi_version: str
    interfaces: tuple[str, ...]  # subset of ("cs", "me")
    platforms: tuple[str, ...]  # binaries/<platform> directories holding a shared library
    has_sources: bool
    flags: dict[str, dict[str, Any]] = field(default_factory=dict)  # interface -> capability flags

    @property
    def binary_platform(self) -> str:
        """The binaries/ directory name this machine needs for this FMI version."""
        return host_platform(self.fmi_version)

    @property
    def has_binary(self) -> bool:
        return self.binary_platform in self.platforms

    def only_once_per_process(self, interface: str) -> bool:
        return bool(self.flags.get(interface, {}).get("canBeInstantiatedOnlyOncePerProcess", False))


def host_platform(fmi_version: str) -> str:
    import fmpy

    return fmpy.platform_tuple if fmi_version.startswith("3") else fmpy.platform


CAPABILITY_FLAGS = (
    "canBeInstantiatedOnlyOncePerProcess",
    "canHandleVariableCommunicationStepSize",
    "fixedInternalStepSize",
    "canGetAndSetFMUstate",
    "canGetAndSetFMUState",
    "canSerializeFMUstate",
    "canSerializeFMUState",
    "providesDirectionalDerivative",
    "providesDirectionalDerivatives",
    "needsCompletedIntegratorStep",
    "needsExecutionTool",
    "canInterpolateInputs",
    "maxOutputDerivativeOrder",
    "canNotUseMemoryManagementFunctions",
    "providesAdjointDerivatives",
    "hasEventMode",
    "canRunAsynchronuously",
)


def inspect_fmu(fmu: Path | str) -> FMUInfo:
    """Check an FMU archive and read its modelDescription, platforms and capability flags."""
    from fmpy import read_model_description

    path = Path(fmu)
    if not path.exists():
        raise PlantError(f"{path}: FMU file not found")
    if path.is_dir():
        raise PlantError(f"{path}: is a directory; expected an .fmu file (a zip archive)")
    if not zipfile.is_zipfile(path):
        raise PlantError(
            f"{path}: not a zip archive; an FMU is a zip file holding modelDescription.xml, "
            f"binaries/ and/or sources/"
        )
    with zipfile.ZipFile(path) as zf:
        names = zf.namelist()
        if "modelDescription.xml" not in names:
            raise PlantError(f"{path}: no modelDescription.xml at the archive's root (files: {names[:10]})")
        xml = zf.read("modelDescription.xml")
    try:
        root = ElementTree.fromstring(xml)
    except ElementTree.ParseError as e:
        raise PlantError(f"{path}: malformed modelDescription.xml: {e}") from e
    if root.tag != "fmiModelDescription" or "fmiVersion" not in root.attrib:
        raise PlantError(
            f"{path}: modelDescription.xml root is <{root.tag}> without fmiVersion; expected "
            f'<fmiModelDescription fmiVersion="1.0|2.0|3.0">'
        )
    version = root.attrib["fmiVersion"]
    if not (version in ("1.0", "2.0") or version.startswith("3.")):
        raise PlantError(f"{path}: fmiVersion {version!r} is not supported; valid: 1.0, 2.0, 3.0")
    try:
        md = read_model_description(str(path), validate=False)
    except Exception as e:  # FMPy raises plain Exceptions, lxml errors, KeyErrors...
        raise PlantError(f"{path}: malformed modelDescription.xml (FMI {version}): {e}") from e

    interfaces = tuple(
        i for i, part in (("cs", md.coSimulation), ("me", md.modelExchange)) if part is not None
    )
    if not interfaces:
        raise PlantError(
            f"{path}: declares neither CoSimulation nor ModelExchange; valid plant FMUs have one"
        )

    platforms = set()
    for n in names:
        parts = n.split("/")
        if len(parts) == 3 and parts[0] == "binaries" and parts[2].endswith((".so", ".dll", ".dylib")):
            platforms.add(parts[1])
    has_sources = any(n.startswith("sources/") and n.endswith((".c", ".cpp")) for n in names)

    flags: dict[str, dict[str, Any]] = {}
    for iface, part in (("cs", md.coSimulation), ("me", md.modelExchange)):
        if part is None:
            continue
        flags[iface] = {
            k: _flag_value(getattr(part, k)) for k in CAPABILITY_FLAGS if getattr(part, k, None) is not None
        }
    if version == "1.0":
        # FMPy misreports FMI 1.0 capabilities (canBeInstantiatedOnlyOncePerProcess and
        # canHandleVariableCommunicationStepSize come back false): read them from the XML
        # (CS: Implementation/CoSimulation_*/Capabilities; the once-per-process flag anywhere for ME).
        caps: dict[str, Any] = {}
        for el in root.iter():
            if el.tag == "Capabilities":
                caps.update({k: _flag_value(v) for k, v in el.attrib.items()})
        once = any(
            el.attrib.get("canBeInstantiatedOnlyOncePerProcess", "false").lower() == "true"
            for el in root.iter()
        )
        for iface in flags:
            if iface == "cs":
                flags[iface].update(caps)
            flags[iface]["canBeInstantiatedOnlyOncePerProcess"] = once
    return FMUInfo(
        path=path,
        model_description=md,
        fmi_version=version,
        interfaces=interfaces,
        platforms=tuple(sorted(platforms)),
        has_sources=has_sources,
        flags=flags,
    )


def _flag_value(v: Any) -> Any:
    """FMPy returns some attributes as strings (fixedInternalStepSize): numbers become numbers."""
    if isinstance(v, str):
        low = v.strip().lower()
        if low in ("true", "false"):
            return low == "true"
        try:
            return float(v) if any(c in v for c in ".eE") else int(v)
        except ValueError:
            return v
    return v


def compile_sources(unzipdir: Path, info: FMUInfo) -> Path:
    """Compile a source FMU's C sources into binaries/<platform>/ of an extracted FMU (gcc/cc)."""
    import fmpy

    md = info.model_description
    src = unzipdir / "sources"
    identifier = (md.coSimulation or md.modelExchange).modelIdentifier
    sources: list[str] = []
    defines: list[str] = [f"FMI_VERSION={info.fmi_version[0]}"]
    include_dirs = [src]
    if md.buildConfigurations:
        fs = md.buildConfigurations[0].sourceFileSets[0]
        sources = list(fs.sourceFiles)
        defines += [
            f"{d.name}={d.value}" if d.value is not None else d.name for d in fs.preprocessorDefinitions
        ]
        include_dirs += [src / d for d in fs.includeDirectories]
    else:
        for part in (md.coSimulation, md.modelExchange):
            if part is not None and part.sourceFiles:
                sources = list(part.sourceFiles)
                break
    if not sources:
        sources = sorted(p.name for p in src.glob("*.c"))
    header_dir = Path(fmpy.__file__).parent / "c-code"
    out_dir = unzipdir / "binaries" / info.binary_platform
    out_dir.mkdir(parents=True, exist_ok=True)
    out = out_dir / f"{identifier}{fmpy.sharedLibraryExtension}"
    compiler = os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc")
    if compiler is None:
        raise PlantError(
            f"{info.path}: no binary for {info.binary_platform} and no C compiler (gcc/cc) to "
            f"compile its sources/"
        )
    cmd = [
        compiler,
        "-shared",
        "-fPIC",
        "-O2",
        "-DDISABLE_PREFIX",
        *(f"-D{d}" for d in defines),
        *(f"-I{d}" for d in include_dirs),
        f"-I{header_dir}",
        *(str(src / s) for s in sources),
        "-o",
        str(out),
        "-lm",
    ]
    res = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if res.returncode != 0:
        raise PlantError(
            f"{info.path}: no binary for {info.binary_platform} (present: {list(info.platforms)}), "
            f"and compiling its sources failed:\n{res.stderr[-2000:]}"
        )
    log.info("compiled %s from sources/ (%s)", info.path.name, ", ".join(sources))
    return out


def prepare_fmu(info: FMUInfo, unzipdir: Path) -> None:
    """Extract the FMU into unzipdir and make sure a binary for this platform is there."""
    with zipfile.ZipFile(info.path) as zf:
        zf.extractall(unzipdir)
    if info.has_binary:
        return
    if info.has_sources:
        compile_sources(unzipdir, info)
        return
    raise PlantError(
        f"{info.path}: no binary for this platform ({info.binary_platform}); platforms present: "
        f"{list(info.platforms) or 'none'}; no sources/ to compile. Export the FMU for "
        f"{info.binary_platform} (linux64 / x86_64-linux) or with source code."
    )


# --------------------------------------------------------------------------- the plant API


class Plant:
    """One vehicle's plant: canonical measurement out, canonical command and disturbance in.

    A plant opened without a map (:func:`open_fmu`) has the raw form of the same API:
    ``measure()`` returns ``output_names`` and ``advance(t, h, inputs)`` takes ``input_names``.
    """

    name: str
    time: float
    output_names: tuple[str, ...]
    input_names: tuple[str, ...]

    def measure(self) -> tuple[float, ...]:
        """The 10 canonical measurements (MEASUREMENT_NAMES order, canonical units) at ``self.time``."""
        raise NotImplementedError

    def step(self, t: float, h: float, command: Command, disturbance: Sequence[float]) -> None:
        """Advance from t to t + h [s], command and disturbances (5, canonical) held over the step."""
        raise NotImplementedError

    def advance(self, t: float, h: float, inputs: Sequence[float]) -> None:
        """Advance from t to t + h [s] with ``inputs`` (``input_names`` order) held over the step."""
        raise NotImplementedError

    def check_parameter(self, name: str, value: float) -> None:
        """Raise PlantError unless ``set_parameter(name, value)`` can change it during the run."""
        raise PlantError(
            f"plant {self.name!r} ({type(self).__name__}): this plant adapter cannot set parameters "
            f"during a run (parameter {name!r})"
        )

    def set_parameter(self, name: str, value: float) -> None:
        """Change a tunable parameter (FMU variable name or map alias, the alias's units) at
        ``self.time``; it applies from the next step on. Raises PlantError if it is not tunable."""
        self.check_parameter(name, value)
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    def __enter__(self) -> Plant:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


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
    """
    fmu = Path(fmu)
    imap = interface_map if isinstance(interface_map, InterfaceMap) else load_interface_map(interface_map)
    info = inspect_fmu(fmu)
    check_against_model(imap, info.model_description, fmu_name=fmu.name)
    return _open(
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
) -> Plant:
    """Open any FMU without an interface map (raw FMU variables; `fmu simulate`, cross-checks).

    outputs: variables returned by ``measure()`` (default: every output); inputs: Real variables
    set by ``advance()`` (default: every Real input); parameters: FMU variable -> start value.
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
    return _open(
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
        outputs=tuple(outputs),
        inputs=tuple(inputs),
    )


def _open(
    info: FMUInfo,
    *,
    imap: InterfaceMap | None,
    name: str,
    step: float,
    interface: str,
    isolate: bool | None,
    **kwargs: Any,
) -> Plant:
    iface = choose_interface(info, interface)
    if not (isinstance(step, int | float) and math.isfinite(step) and step > 0):
        raise PlantError(
            f"plant {name!r}: communication step {step!r} is invalid; valid: a positive number [s]"
        )
    if iface == "cs":
        check_communication_step(info, step, name)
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
        from orchestrator.fmi.isolated import IsolatedPlant

        return IsolatedPlant(info.path, imap, **kwargs)
    cls = CoSimulationPlant if iface == "cs" else ModelExchangePlant
    return cls(info, imap, **kwargs)


def choose_interface(info: FMUInfo, interface: str) -> str:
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


# ---- FMU log messages, FMI 1.0 / 2.0
#
# The FMI 1.0/2.0 logger is variadic (``message`` is a printf format), which ctypes cannot receive,
# so FMPy routes it through a C proxy (fmpy/logging) that formats the message and calls ONE
# process-wide Python callback: every ``addLoggerProxy`` (e.g. ``instantiate_fmu(logger=...)``)
# replaces it. Giving each plant its own callback there sent every FMI 1/2 FMU's messages in the
# process to the plant opened last, and once that plant was closed its ctypes thunk was freed
# while the proxy still pointed to it: the next message of any FMI 1/2 instance (FMPy's default
# callbacks included) jumped into freed memory and crashed the process. So the proxy is only ever
# given one callback that lives as long as the process, :func:`_dispatch_fmi12_log`, and each
# instance gets its own callbacks struct (alive until freeInstance, as FMI requires) whose
# componentEnvironment is a key to the plant's sink. FMI 1.0 has no componentEnvironment: its
# logger gets the instance (fmiComponent), registered once the instance exists.

_FMI12_LOG_SINKS: dict[int, Any] = {}  # componentEnvironment key or FMI 1.0 component -> WeakMethod
_FMI12_INSTANTIATING: list[Any] = []  # the sink of the instance being created (FMI 1.0 has no key yet)
_FMI12_KEYS = iter(range(1, 2**62))
_ABANDONED: list[Any] = []  # FMU objects after a Fatal status: never freed (see _FMUPlant._release)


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
    from fmpy.fmi1 import printLogMessage

    printLogMessage(env, instance or b"", status, category or b"", message or b"")


_FMI12_LOGGER: Any = None  # the ctypes thunk of _dispatch_fmi12_log; created once, never freed
_FMI12_MEMORY: tuple[Any, Any] | None = None  # calloc / free thunks for the callbacks structs


def _fmi12_callbacks(version: str, key: int) -> Any:
    """A new FMI 1.0/2.0 callbacks struct whose logger goes through FMPy's proxy to the dispatcher."""
    global _FMI12_LOGGER, _FMI12_MEMORY
    from fmpy import calloc, free
    from fmpy.fmi2 import (
        fmi2CallbackAllocateMemoryTYPE,
        fmi2CallbackFreeMemoryTYPE,
        fmi2CallbackLoggerTYPE,
    )

    if _FMI12_LOGGER is None:
        _FMI12_LOGGER = fmi2CallbackLoggerTYPE(_dispatch_fmi12_log)
        _FMI12_MEMORY = (fmi2CallbackAllocateMemoryTYPE(calloc), fmi2CallbackFreeMemoryTYPE(free))
    if version == "1":
        from fmpy.fmi1 import (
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
        from fmpy.fmi2 import fmi2CallbackFunctions

        callbacks = fmi2CallbackFunctions()
        callbacks.logger = _FMI12_LOGGER
        callbacks.allocateMemory, callbacks.freeMemory = _FMI12_MEMORY
        callbacks.componentEnvironment = key
    try:
        from fmpy.logging import addLoggerProxy

        # the proxy now calls _FMI12_LOGGER (process lifetime); the struct's logger becomes the proxy
        addLoggerProxy(ctypes.byref(callbacks))
    except Exception as e:  # as FMPy: without the proxy the messages arrive unformatted
        log.warning("FMPy's logger proxy is not available (%s): FMU messages are not formatted", e)
    return callbacks


def _instantiate_fmi12(plant: _FMUPlant, fmi_type: str) -> Any:
    """Instantiate an FMI 1.0/2.0 FMU (as fmpy.simulation.instantiate_fmu) with a per-plant log sink."""
    import weakref

    from fmpy.fmi1 import FMU1Model, FMU1Slave
    from fmpy.fmi2 import FMU2Model, FMU2Slave

    md = plant.md
    cs = fmi_type == "CoSimulation"
    kind = md.coSimulation if cs else md.modelExchange
    args = dict(guid=md.guid, unzipDirectory=str(plant._tmp), modelIdentifier=kind.modelIdentifier)
    key = next(_FMI12_KEYS)
    plant._log_key = key
    sink = weakref.WeakMethod(plant._log)
    callbacks = _fmi12_callbacks(plant.version, key)
    _FMI12_LOG_SINKS[key] = sink
    _FMI12_INSTANTIATING.append(sink)
    try:
        if plant.version == "1":
            fmu = (FMU1Slave if cs else FMU1Model)(**args)
            fmu.instantiate(functions=callbacks)
            _FMI12_LOG_SINKS[fmu.component] = sink
        else:
            fmu = (FMU2Slave if cs else FMU2Model)(**args)
            fmu.instantiate(callbacks=callbacks)
    except BaseException:
        _FMI12_LOG_SINKS.pop(key, None)
        raise
    finally:
        _FMI12_INSTANTIATING.remove(sink)
    return fmu


class _FMUPlant(Plant):
    """What CS and ME plants share: instance, logger, value-reference arrays, start values."""

    def __init__(
        self,
        info: FMUInfo,
        imap: InterfaceMap | None,
        *,
        name: str,
        step: float,
        interface: str,
        initial_state: dict[str, float],
        parameters: dict[str, float],
        start_time: float,
        solver: str,
        relative_tolerance: float,
        solver_step: float | None,
        outputs: Sequence[str] = (),
        inputs: Sequence[str] = (),
    ) -> None:
        self.info = info
        self.imap = imap
        self.name = name
        self.h = float(step)
        self.interface = interface
        self.time = float(start_time)
        self.start_time = float(start_time)
        self.version = info.fmi_version[0]  # "1" | "2" | "3"
        self.log_lines: collections.deque[str] = collections.deque(maxlen=LOG_LINES_KEPT)
        self._closed = False
        self._fmu = None
        md = info.model_description
        self.md = md
        self._by_name = {v.name: v for v in md.modelVariables}
        if imap is not None:
            self._out_bindings = list(imap.measurement)
            self._in_bindings = list(imap.command) + [
                imap.disturbance[d] for d in DISTURBANCE_NAMES if d in imap.disturbance
            ]
        else:
            self._out_bindings = [Binding(n, n) for n in outputs]
            self._in_bindings = [Binding(n, n) for n in inputs]
        self.output_names = tuple(b.canonical for b in self._out_bindings)
        self.input_names = tuple(b.canonical for b in self._in_bindings)
        self._tmp = Path(tempfile.mkdtemp(prefix=f"plant-{_safe(name)}-"))
        try:
            prepare_fmu(info, self._tmp)
            start_values = self._start_values(initial_state, parameters)
            self._build_arrays()
            self._instantiate()
            self._initialise(start_values)
            self._read_measurement()
        except BaseException:
            self._release()
            raise

    # ---- value references and arrays (built once; the hot path only fills them)

    def _build_arrays(self) -> None:
        Real = ctypes.c_double
        VR = ctypes.c_uint32
        outs = [(i, b, self._by_name[b.variable]) for i, b in enumerate(self._out_bindings)]
        real = [(i, b, v) for i, b, v in outs if v.type in REAL_TYPES]
        self._other_out = [(i, b, v) for i, b, v in outs if v.type not in REAL_TYPES]  # read by type
        self._real_out_index = [i for i, _, _ in real]
        self._meas_names = [b.variable for b in self._out_bindings]
        self._meas_vr = (VR * len(real))(*[v.valueReference for _, _, v in real])
        self._meas_buf = (Real * len(real))()
        self._unpack_meas = struct.Struct(f"={len(real)}d").unpack_from
        self._meas_scale = [b.scale for _, b, _ in real]
        self._meas_offset = [b.offset for _, b, _ in real]
        self._all_real_out = not self._other_out
        # scale 1 and offset +0: s * v + o == v + 0.0 bit for bit (incl. -0.0 -> +0.0), cheaper
        self._meas_identity = all(
            s == 1.0 and o == 0.0 and math.copysign(1.0, o) > 0.0
            for s, o in zip(self._meas_scale, self._meas_offset, strict=True)
        )
        inputs = self._in_bindings
        self._in_vr = (VR * len(inputs))(*[self._by_name[b.variable].valueReference for b in inputs])
        self._in_buf = (Real * len(inputs))()
        self._in_inv_scale = [1.0 / b.scale for b in inputs]
        self._in_offset = [b.offset for b in inputs]
        # inverse scale 1 and offset +0: (v - o) * s == v bit for bit (-0.0 - 0.0 == -0.0)
        self._in_identity = all(
            s == 1.0 and o == 0.0 and math.copysign(1.0, o) > 0.0
            for s, o in zip(self._in_inv_scale, self._in_offset, strict=True)
        )
        imap = self.imap
        self._dist_index = [i for i, d in enumerate(DISTURBANCE_NAMES) if imap and d in imap.disturbance]
        self._dist_missing = [
            i for i, d in enumerate(DISTURBANCE_NAMES) if imap and d not in imap.disturbance
        ]
        self._last_inputs: list[float] | None = None
        self._measurement: tuple[float, ...] = ()

    def _where(self) -> str:
        """The plant, its FMU file and its map, for error messages."""
        return f"plant {self.name!r} ({self.info.path.name}" + (
            f", map {self.imap.source})" if self.imap else ")"
        )

    def _parameter_variable(self, key: str, label: str, where: str) -> tuple[Binding | None, str, Any]:
        """(map alias binding or None, FMU variable name, its model variable) of a parameter given
        by map alias or FMU variable name; PlantError naming the close matches when it is neither."""
        aliases = self.imap.parameters if self.imap else {}
        b = aliases.get(key)
        variable = b.variable if b else key
        var = self._by_name.get(variable)
        if var is None:
            near = close_matches(key, list(self._by_name) + list(aliases))
            raise PlantError(
                f"{where}: {label} {key!r} is neither a map alias {sorted(aliases)} nor an FMU "
                f"variable; close matches: {near}"
            )
        return b, variable, var

    def _start_values(
        self, initial_state: dict[str, float], parameters: dict[str, float]
    ) -> dict[str, float]:
        """Resolve initial_state (canonical) and parameters (names/aliases) to FMU start values."""
        values: dict[str, float] = {}
        where = self._where()
        for key, value in parameters.items():
            b, variable, var = self._parameter_variable(key, "parameter", where)
            if not initial_settable(var):
                raise PlantError(
                    f"{where}: parameter {key!r} -> variable {variable!r} (causality "
                    f"{var.causality}, variability {var.variability}, initial {var.initial}) "
                    f"cannot be set; valid: a fixed or tunable parameter, or a start value"
                )
            values[variable] = b.to_fmu(float(value)) if b else float(value)
        for key, value in initial_state.items():
            if self.imap is None:
                raise PlantError(f"{where}: initial_state needs an interface map (canonical names)")
            if key not in MEASUREMENT_NAMES:
                raise PlantError(
                    f"{where}: initial_state key {key!r} is not a canonical state; valid: "
                    f"{list(MEASUREMENT_NAMES)}"
                )
            b = self.imap.initial.get(key)
            if b is None:
                mb = self.imap.measurement_binding(key)
                var = self._by_name[mb.variable]
                if not initial_settable(var):
                    raise PlantError(
                        f"{where}: initial_state {key!r}: no [initial] entry in the map, and the "
                        f"measurement variable {mb.variable!r} has no settable start value "
                        f"(causality {var.causality}, initial {var.initial}); add "
                        f'[initial] {key} = {{ variable = "..." }} to the map'
                    )
                b = mb
            values[b.variable] = b.to_fmu(float(value))
        return values

    # ---- parameters changed during the run (FMI: only variability "tunable")

    def _tunable(self, key: str, value: float) -> tuple[str, float]:
        """Resolve a set_parameter target to (FMU variable, FMU value); PlantError if not tunable."""
        where = self._where()
        b, variable, var = self._parameter_variable(key, "set_parameter", where)
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise PlantError(f"{where}: set_parameter {key!r} = {value!r}; valid: a finite number")
        if var.causality != "parameter" or var.variability != "tunable":
            tunable = [
                v.name
                for v in self.md.modelVariables
                if v.causality == "parameter" and v.variability == "tunable"
            ]
            raise PlantError(
                f"{where}: set_parameter {key!r} -> variable {variable!r} has causality "
                f"{var.causality!r}, variability {var.variability!r}: FMI allows changing a parameter "
                f"during a simulation only if its variability is 'tunable' (a 'fixed' one is set "
                f"before the run through the vehicle's parameters); tunable here: {tunable or 'none'}"
            )
        if var.type not in (*REAL_TYPES, "Integer", "Int32", "Boolean", "Enumeration"):
            raise PlantError(
                f"{where}: set_parameter {key!r}: variable {variable!r} has type {var.type}; valid: a number"
            )
        return variable, (b.to_fmu(float(value)) if b else float(value))

    def check_parameter(self, name: str, value: float) -> None:
        self._tunable(name, value)

    def set_parameter(self, name: str, value: float) -> None:
        variable, fmu_value = self._tunable(name, value)
        try:
            self._set_tunable(variable, fmu_value)
        except PlantError:
            raise
        except Exception as e:
            raise self._error(f"setting the tunable parameter {variable!r} = {fmu_value!r} failed", e) from e
        log.info("plant %s: t = %.6g s: %s = %r", self.name, self.time, variable, fmu_value)
        self._read_measurement()

    def _set_tunable(self, variable: str, value: float) -> None:
        self._set_values({variable: value})  # Co-Simulation: between two doStep calls

    # ---- FMU instance

    def _logger_fmi3(self, env: Any, status: int, category: bytes, message: bytes) -> None:
        self._log(status, category, message)

    def _log(self, status: int, category: bytes | None, message: bytes | None) -> None:
        label = (
            ("OK", "WARNING", "DISCARD", "ERROR", "FATAL", "PENDING")[status]
            if 0 <= status <= 5
            else str(status)
        )
        cat = category.decode("utf-8", "replace") if category else ""
        msg = message.decode("utf-8", "replace") if message else ""
        line = f"[{label}] {cat}: {msg}" if cat else f"[{label}] {msg}"
        self.log_lines.append(line)
        log.log(logging.WARNING if status >= 1 else logging.DEBUG, "plant %s: %s", self.name, line)

    def _instantiate(self) -> None:
        fmi_type = "CoSimulation" if self.interface == "cs" else "ModelExchange"
        try:
            if self.version == "3":
                from fmpy.simulation import instantiate_fmu

                # FMI 3.0's logMessage is not variadic: FMPy keeps the callback on the instance
                self._fmu = instantiate_fmu(
                    str(self._tmp), self.md, fmi_type=fmi_type, logger=self._logger_fmi3
                )
            else:
                self._fmu = _instantiate_fmi12(self, fmi_type)
        except Exception as e:
            raise self._error(f"instantiating the FMU ({fmi_type}) failed", e) from e
        fmu = self._fmu
        comp = fmu.component
        v = self.version
        # the hot path calls the library's functions directly (FMPy's wrappers cost ~5 us a call)
        # and checks the status itself: > Warning is an error, as in FMPy
        get_name, set_name = (
            ("fmi3GetFloat64", "fmi3SetFloat64") if v == "3" else (f"fmi{v}GetReal", f"fmi{v}SetReal")
        )
        get, put = fmu._functions[get_name], fmu._functions[set_name]
        # ... and through pointers without argtypes, with every argument prebuilt as an instance of
        # the declared argument type (the arrays stand for the pointers): the same C call, without
        # ctypes' per-call from_param conversions (about half the cost of a call)
        comp_arg = get.argtypes[0](comp)
        size_type = get.argtypes[2]
        self._meas_n = size_type(len(self._meas_buf))
        self._in_n = size_type(len(self._in_buf))
        get, put = _bare_function(get), _bare_function(put)

        def fail(function: str, status: int) -> None:
            from fmpy.fmi1 import FMICallException

            raise self._error(f"{function} failed", FMICallException(function, status))

        # n: the number of values as an instance of the size type (self._meas_n, self._in_n)
        if v == "3":

            def get_values(vr: Any, n: Any, buf: Any) -> None:
                status = get(comp_arg, vr, n, buf, n)
                if status > 1:
                    fail(get_name, status)

            def set_values(vr: Any, n: Any, buf: Any) -> None:
                status = put(comp_arg, vr, n, buf, n)
                if status > 1:
                    fail(set_name, status)
        else:

            def get_values(vr: Any, n: Any, buf: Any) -> None:
                status = get(comp_arg, vr, n, buf)
                if status > 1:
                    fail(get_name, status)

            def set_values(vr: Any, n: Any, buf: Any) -> None:
                status = put(comp_arg, vr, n, buf)
                if status > 1:
                    fail(set_name, status)

        self._get = get_values
        self._set = set_values

    def _set_values(self, values: dict[str, float]) -> None:
        fmu = self._fmu
        for name, value in values.items():
            var = self._by_name[name]
            vr = [var.valueReference]
            t = var.type
            if t in REAL_TYPES:
                if self.version == "3":
                    fmu.setFloat64(vr, [value])
                else:
                    fmu.setReal(vr, [value])
            elif t == "Boolean":
                fmu.setBoolean(vr, [bool(value)])
            elif t in ("Integer", "Enumeration", "Int32"):
                fmu.setInt32(vr, [int(value)]) if self.version == "3" else fmu.setInteger(vr, [int(value)])
            else:
                raise PlantError(f"plant {self.name!r}: cannot set {name!r} of type {t} (numbers only)")

    def _split_start_values(self, values: dict[str, float]) -> tuple[dict[str, float], dict[str, float]]:
        """FMI 2/3: exact/approx starts go in Instantiated; initial=calculated parameters not at all."""
        before = {k: v for k, v in values.items() if self._by_name[k].initial != "calculated"}
        during = {k: v for k, v in values.items() if k not in before}
        return before, during

    def _canonical_inputs(self, command: Command, disturbance: Sequence[float]) -> list[float]:
        """Command + mapped disturbances (canonical units); missing disturbances must be zero."""
        if len(disturbance) != 5:
            raise PlantError(
                f"plant {self.name!r}: disturbance has {len(disturbance)} values; valid: 5 "
                f"({', '.join(DISTURBANCE_NAMES)})"
            )
        for i in self._dist_missing:
            if disturbance[i] != 0.0:
                raise PlantError(
                    f"plant {self.name!r}: disturbance {DISTURBANCE_NAMES[i]} = {disturbance[i]!r} "
                    f"at t = {self.time:g} s, but the map {self.imap.source} declares it missing "
                    f"(the FMU has no such input); valid: 0, or map it in [disturbance]"
                )
        return [command.tau_u, command.tau_q, command.tau_r, *[disturbance[i] for i in self._dist_index]]

    def _apply_inputs(self, raw: Sequence[float]) -> bool:
        """Set the inputs (binding units -> FMU units); returns True if they changed."""
        if raw == self._last_inputs:
            return False
        buf = self._in_buf
        if len(raw) != len(buf):
            raise PlantError(
                f"plant {self.name!r}: {len(raw)} input values; valid: {len(buf)} "
                f"({', '.join(self.input_names)})"
            )
        self._last_inputs = list(raw)
        n = len(buf)
        if n:
            if self._in_identity:
                buf[:] = raw
            else:
                scale, offset = self._in_inv_scale, self._in_offset
                buf[:] = [(v - o) * s for v, s, o in zip(raw, scale, offset, strict=True)]
            self._set(self._in_vr, self._in_n, buf)
        return True

    def _read_measurement(self) -> None:
        buf = self._meas_buf
        if len(buf):
            self._get(self._meas_vr, self._meas_n, buf)
        if self._meas_identity:
            # the doubles of the buffer unpacked in one struct call (the values buf[:] gives)
            real = [v + 0.0 for v in self._unpack_meas(buf)]
        else:
            real = [s * v + o for v, s, o in zip(buf, self._meas_scale, self._meas_offset, strict=True)]
        if self._all_real_out:
            m = real
        else:
            m = [0.0] * len(self._out_bindings)
            for i, v in zip(self._real_out_index, real, strict=True):
                m[i] = v
            for i, b, var in self._other_out:
                m[i] = b.to_canonical(float(self._get_typed(var)))
        total = sum(m)  # NaN or inf anywhere makes the sum non-finite (so does an overflow: checked below)
        if total - total == 0.0:
            self._measurement = tuple(m)
            return
        for i, v in enumerate(m):
            if not math.isfinite(v):
                raise PlantNaNError(
                    f"plant {self.name!r} ({self.info.path.name}): output "
                    f"{self.output_names[i]} (FMU variable {self._meas_names[i]!r}) is {v} "
                    f"at t = {self.time:.6g} s"
                )
        self._measurement = tuple(m)

    def _get_typed(self, var: Any) -> float:
        fmu = self._fmu
        vr = [var.valueReference]
        if var.type == "Boolean":
            return float(fmu.getBoolean(vr)[0])
        if self.version == "3":
            getter = {
                "Int32": fmu.getInt32,
                "Int64": fmu.getInt64,
                "Int16": fmu.getInt16,
                "Int8": fmu.getInt8,
                "UInt32": fmu.getUInt32,
                "UInt64": fmu.getUInt64,
                "UInt16": fmu.getUInt16,
                "UInt8": fmu.getUInt8,
                "Enumeration": fmu.getInt64,
            }.get(var.type)
        else:
            getter = fmu.getInteger if var.type in ("Integer", "Enumeration") else None
        if getter is None:
            raise PlantError(f"plant {self.name!r}: output {var.name!r} has type {var.type}; valid: numbers")
        return float(getter(vr)[0])

    def step(self, t: float, h: float, command: Command, disturbance: Sequence[float]) -> None:
        if self.imap is None:
            raise PlantError(f"plant {self.name!r}: opened without an interface map; use advance()")
        self.advance(t, h, self._canonical_inputs(command, disturbance))

    def measure(self) -> tuple[float, ...]:
        return self._measurement

    def read_variables(self, names: Sequence[str]) -> list[float]:
        """Current values of arbitrary Real FMU variables (for `fmu simulate`, not the hot path)."""
        return [
            self._get_typed(self._by_name[n])
            if self._by_name[n].type not in REAL_TYPES
            else (self._fmu.getFloat64 if self.version == "3" else self._fmu.getReal)(
                [self._by_name[n].valueReference]
            )[0]
            for n in names
        ]

    def _error(
        self, what: str, exc: BaseException | None = None, cls: type[PlantError] = FMUStepError
    ) -> PlantError:
        status = getattr(exc, "status", None)
        if isinstance(status, int):
            self._note_status(status)
        lines = "\n".join(f"    {line}" for line in self.log_lines) or "    (the FMU logged nothing)"
        cause = f": {exc}" if exc is not None else ""
        what_fmu = f"{self.info.path.name}, FMI {self.info.fmi_version} {self.interface.upper()}"
        return cls(
            f"plant {self.name!r} ({what_fmu}): "
            f"{what} at t = {self.time:.6g} s{cause}\n  FMU log (last {len(self.log_lines)} lines):\n{lines}"
        )

    def _note_status(self, status: int) -> None:
        """Remember the worst status an FMI call returned (the error path's lifecycle depends on it)."""
        self._worst_status = max(getattr(self, "_worst_status", 0), int(status))

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        # FMI 2.0/3.0: after Error only freeInstance (or reset) may be called, not terminate
        if self._fmu is not None and getattr(self, "_worst_status", 0) < 3:
            try:
                self._fmu.terminate()
            except Exception as e:
                log.debug("plant %s: terminate failed: %s", self.name, e)
        self._release()

    def _release(self) -> None:
        fmu, self._fmu = self._fmu, None
        if fmu is not None:
            if getattr(self, "_worst_status", 0) >= 4:
                # Fatal: no FMI function may be called any more, not even freeInstance. The instance
                # is left allocated and the FMPy object (callbacks, library) kept for the process's
                # lifetime, so nothing the FMU still holds points to freed memory.
                log.warning("plant %s: the FMU returned Fatal; its instance is not freed", self.name)
                _ABANDONED.append(fmu)
            else:
                try:
                    fmu.freeInstance()
                except Exception as e:
                    log.debug("plant %s: freeInstance failed: %s", self.name, e)
                try:
                    fmu.freeLibrary()
                except Exception as e:
                    log.debug("plant %s: freeLibrary failed: %s", self.name, e)
            _FMI12_LOG_SINKS.pop(getattr(fmu, "component", None), None)  # FMI 1.0
        # the FMU may log until freeInstance returns: its key routes to this plant only until now
        _FMI12_LOG_SINKS.pop(getattr(self, "_log_key", None), None)
        shutil.rmtree(self._tmp, ignore_errors=True)

    def __del__(self) -> None:
        if not getattr(self, "_closed", True):
            try:
                self.close()
            except Exception:
                pass


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in name)[:40]


def _bare_function(fn: Any) -> Any:
    """The C function of the ctypes function ``fn`` as a pointer without argtypes (the same address
    and restype). Called with ctypes instances of exactly ``fn.argtypes`` (arrays for the pointers),
    it makes the same C call; only ctypes' per-argument ``from_param`` conversions are skipped."""
    return ctypes.CFUNCTYPE(fn.restype)(ctypes.cast(fn, ctypes.c_void_p).value)


def _do_step_function(fn: Any, component: Any, flag: Any) -> Any:
    """``do_step(t, h) -> status``: ``fn(component, t, h, flag)`` (fmiDoStep / fmi2DoStep) with the
    arguments prebuilt in their declared types and the pointer without argtypes (``_bare_function``):
    the same C call at about 60 % of the cost of a call converting its arguments."""
    types = fn.argtypes
    bare = _bare_function(fn)
    comp, t_arg, h_arg, flag_arg = types[0](component), types[1](), types[2](), types[3](flag)

    def do_step(t: float, h: float) -> int:
        t_arg.value = t  # the double t, as the declared c_double argument would convert it
        h_arg.value = h
        return bare(comp, t_arg, h_arg, flag_arg)

    return do_step


# --------------------------------------------------------------------------- Co-Simulation


class CoSimulationPlant(_FMUPlant):
    """A Co-Simulation FMU: set inputs, doStep(t, h), read outputs."""

    def _initialise(self, start_values: dict[str, float]) -> None:
        fmu = self._fmu
        before, during = self._split_start_values(start_values)
        try:
            if self.version == "1":
                self._set_values(start_values)
                self._apply_inputs([0.0] * len(self._in_bindings))
                fmu.initialize(tStart=self.start_time)
                # FMPy 0.3.32 declares fmi1DoStep's result as fmi1String (char*), not fmi1Status: OK
                # comes back as None, Error as a bad pointer. A fresh pointer with the FMI 1.0 signature:
                raw = fmu.dll[f"{self.md.coSimulation.modelIdentifier}_fmiDoStep"]
                raw.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_char]
                raw.restype = ctypes.c_int
                self._do_step = _do_step_function(raw, fmu.component, b"\x01")  # (t, h), newStep = 1
            elif self.version == "2":
                self._set_values(before)
                fmu.setupExperiment(startTime=self.start_time)
                fmu.enterInitializationMode()
                self._set_values(during)
                self._apply_inputs([0.0] * len(self._in_bindings))
                fmu.exitInitializationMode()
                # (t, h), noSetFMUStatePriorToCurrentPoint = 1
                self._do_step = _do_step_function(fmu._functions["fmi2DoStep"], fmu.component, 1)
            else:
                self._set_values(before)
                fmu.enterInitializationMode(startTime=self.start_time)
                self._set_values(during)
                self._apply_inputs([0.0] * len(self._in_bindings))
                fmu.exitInitializationMode()
                self._fmi3_flags = [ctypes.c_bool() for _ in range(3)] + [ctypes.c_double()]
                ev, term, early, last = (ctypes.byref(x) for x in self._fmi3_flags)
                do_step3 = fmu._functions["fmi3DoStep"]
                comp = fmu.component
                self._do_step = lambda t, h: do_step3(comp, t, h, True, ev, term, early, last)
        except PlantError:
            raise
        except Exception as e:
            raise self._error("initialisation failed", e) from e
        flags = self.info.flags.get("cs", {})
        self._fixed_h = None if flags.get("canHandleVariableCommunicationStepSize", True) else self.h

    def advance(self, t: float, h: float, inputs: Sequence[float]) -> None:
        if (
            self._fixed_h is not None
            and h != self._fixed_h
            and abs(h - self._fixed_h) > 1e-12 * self._fixed_h
        ):
            raise PlantError(
                f"plant {self.name!r}: step h = {h:g} s differs from the opened step {self._fixed_h:g} s, "
                f"but the FMU declares canHandleVariableCommunicationStepSize=false"
            )
        self._apply_inputs(inputs)
        # the library's fmiXDoStep, called directly (hot path)
        status = self._do_step(t, h)
        if status > 1:
            self.time = t
            if status == 2 and self._terminated():
                raise self._error(
                    f"the FMU ended the simulation in doStep(t={t:.6g}, h={h:g}) (status "
                    f"Discard, terminated = true)",
                    cls=PlantError,
                )
            label = {2: "Discard", 3: "Error", 4: "Fatal", 5: "Pending"}.get(status, str(status))
            self._note_status(status)
            raise self._error(f"doStep(t={t:.6g}, h={h:g}) returned status {status} ({label})")
        if self.version == "3" and self._fmi3_flags[1].value:
            raise self._error("the FMU requested termination (terminateSimulation) in doStep", cls=PlantError)
        self.time = t + h
        self._read_measurement()

    # --------------------------------------------------------------------------- Model Exchange

    def _terminated(self) -> bool:
        """After a Discard: did the FMU ask to terminate (FMI 1/2 getBooleanStatus(terminated))?"""
        try:
            if self.version == "3":
                return bool(self._fmi3_flags[1].value)
            return bool(self._fmu.getBooleanStatus(3))  # fmi1/2 StatusKind Terminated = 3
        except Exception:
            return False


class _NoInput:
    """FMPy's CVodeSolver calls input.apply(t) in its root function; our inputs are held (ZOH)."""

    def apply(self, *args: Any, **kwargs: Any) -> None:
        return None


class ModelExchangePlant(_FMUPlant):
    """A Model Exchange FMU integrated between communication points, with full event handling."""

    def _initialise(self, start_values: dict[str, float]) -> None:
        import numpy as np

        fmu = self._fmu
        v = self.version
        before, during = self._split_start_values(start_values)
        self.n_events = 0  # event iterations entered (time, state, step and input events)
        self.event_times: list[float] = []
        try:
            if v == "1":
                fmu.setTime(self.start_time)
                self._set_values(start_values)
                self._apply_inputs([0.0] * len(self._in_bindings))
                (_, _, _, terminate, self._next_defined, self._next_time) = fmu.initialize()
            else:
                self._set_values(before)
                if v == "2":
                    fmu.setupExperiment(startTime=self.start_time)
                    fmu.enterInitializationMode()
                else:
                    fmu.enterInitializationMode(startTime=self.start_time)
                self._set_values(during)
                self._apply_inputs([0.0] * len(self._in_bindings))
                fmu.exitInitializationMode()
                terminate = self._event_iteration()
                fmu.enterContinuousTimeMode()
            if terminate:
                raise self._error("the FMU requested termination during initialisation", cls=PlantError)
        except PlantError:
            raise
        except Exception as e:
            raise self._error("initialisation failed", e) from e

        md = self.md
        self.nx = md.numberOfContinuousStates
        self.nz = md.numberOfEventIndicators
        self._get_x = fmu.getContinuousStates
        self._set_x = fmu.setContinuousStates
        self._get_dx = fmu.getContinuousStateDerivatives if v == "3" else fmu.getDerivatives
        self._get_z = fmu.getEventIndicators
        self._needs_completed = bool(md.modelExchange.needsCompletedIntegratorStep) if v != "1" else True
        self.x = np.zeros(max(self.nx, 1))
        self._px = self.x.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
        self.z = np.zeros(max(self.nz, 1))
        self._pz = self.z.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
        self._read_z()
        self.solver_name = self._solver_name
        if self._solver_name == "cvode":
            from fmpy.sundials import CVodeSolver

            get_nominals = fmu.getNominalContinuousStates if v == "1" else fmu.getNominalsOfContinuousStates
            self._cvode = CVodeSolver(
                nx=self.nx,
                nz=self.nz,
                get_x=self._get_x,
                set_x=self._set_x,
                get_dx=self._get_dx,
                get_z=self._get_z,
                get_nominals=get_nominals,
                set_time=fmu.setTime,
                input=_NoInput(),
                startTime=self.time,
                relativeTolerance=self._rtol,
                maxStep=self.h,
                maxNumSteps=100000,
            )
        elif self._solver_name not in ("rk4", "euler"):
            raise PlantError(
                f"plant {self.name!r}: solver {self._solver_name!r} is invalid; valid: 'cvode', 'rk4', "
                f"'euler'"
            )

    def __init__(self, info: FMUInfo, imap: InterfaceMap | None, **kwargs: Any) -> None:
        self._solver_name = kwargs.get("solver", "cvode")
        self._rtol = float(kwargs.get("relative_tolerance", 1e-8))
        h = float(kwargs["step"])
        solver_step = kwargs.get("solver_step")
        self._dt = float(solver_step) if solver_step else min(h, 1e-3)
        self._cvode = None
        super().__init__(info, imap, **kwargs)

    # ---- events

    def _event_iteration(self) -> bool:
        """Event mode: iterate until no new discrete states are needed. Returns terminateSimulation."""
        fmu = self._fmu
        if self.version == "1":
            converged = False
            terminate = False
            while not converged and not terminate:
                (converged, _, _, terminate, self._next_defined, self._next_time) = fmu.eventUpdate()
            return bool(terminate)
        update = fmu.newDiscreteStates if self.version == "2" else fmu.updateDiscreteStates
        needed = True
        terminate = False
        while needed and not terminate:
            (needed, terminate, _, _, self._next_defined, self._next_time) = update()
        return bool(terminate)

    def _handle_event(self, t: float) -> None:
        fmu = self._fmu
        self.n_events += 1
        self.event_times.append(t)
        if self.version != "1":
            fmu.enterEventMode()
        terminate = self._event_iteration()
        if terminate:
            raise self._error(
                "the FMU requested termination (terminateSimulation) at an event", cls=PlantError
            )
        if self.version != "1":
            fmu.enterContinuousTimeMode()
        self._read_z()
        if self._cvode is not None:
            self._cvode.reset(t)

    def _set_tunable(self, variable: str, value: float) -> None:
        """Model Exchange: a tunable parameter is set in Event Mode (FMI 2/3), then the event is
        iterated and the integrator restarted (the right-hand side jumped)."""
        fmu = self._fmu
        if self.version != "1":
            fmu.enterEventMode()
        self._set_values({variable: value})
        self.n_events += 1
        self.event_times.append(self.time)
        if self._event_iteration():
            raise self._error(f"the FMU requested termination after {variable!r} was set", cls=PlantError)
        if self.version != "1":
            fmu.enterContinuousTimeMode()
        self._read_z()
        if self._cvode is not None:
            self._cvode.reset(self.time)

    def _read_z(self) -> None:
        if self.nz:
            self._get_z(self._pz, self.nz)

    def _completed_step(self) -> bool:
        fmu = self._fmu
        if self.version == "1":
            return bool(fmu.completedIntegratorStep())
        if not self._needs_completed:
            return False
        enter, terminate = fmu.completedIntegratorStep()
        if terminate:
            raise self._error("the FMU requested termination in completedIntegratorStep", cls=PlantError)
        return bool(enter)

    def _crossed(self, prez: Any, z: Any) -> bool:
        for a, b in zip(prez, z, strict=True):
            if (a < 0 <= b) or (a > 0 >= b):
                return True
        return False

    # ---- stepping

    def advance(self, t: float, h: float, inputs: Sequence[float]) -> None:
        fmu = self._fmu
        try:
            if self._apply_inputs(inputs):
                # a jump of the held input: its own event if an indicator changed sign
                prez = self.z[: self.nz].copy()
                self._read_z()
                if self.nz and self._crossed(prez, self.z[: self.nz]):
                    self._handle_event(self.time)
                elif self._cvode is not None:
                    self._cvode.reset(self.time)  # the right-hand side jumped
            t_end = t + h
            time = self.time
            if self._next_defined and abs(self._next_time - time) <= 1e-12 * max(1.0, abs(time)):
                self._handle_event(time)  # a time event due right at the communication point
            while t_end - time > 1e-12 * max(1.0, abs(t_end)):
                t_next = t_end
                if self._next_defined and time < self._next_time < t_end - 1e-13 * max(1.0, abs(t_end)):
                    t_next = self._next_time
                if self._cvode is not None:
                    state_event, _, t_reached = self._cvode.step(time, t_next)
                    if not state_event:
                        t_reached = t_next  # CVode returns t_next up to rounding: land exactly
                    fmu.setTime(t_reached)
                else:
                    state_event, t_reached = self._fixed_step(time, t_next)
                step_event = self._completed_step()
                time_event = self._next_defined and abs(t_reached - self._next_time) <= 1e-12 * max(
                    1.0, abs(t_reached)
                )
                time = t_reached
                self.time = time
                if state_event or time_event or step_event:
                    self._handle_event(time)
            self.time = t_end
        except PlantError:
            raise
        except Exception as e:
            raise self._error(f"integration from t={t:.6g} over h={h:g} failed", e) from e
        self._read_measurement()

    def _rhs(self, t: float, x: Any) -> Any:
        import numpy as np

        self._fmu.setTime(t)
        xs = np.ascontiguousarray(x, dtype=float)
        self._set_x(xs.ctypes.data_as(ctypes.POINTER(ctypes.c_double)), self.nx)
        dx = np.empty(self.nx)
        self._get_dx(dx.ctypes.data_as(ctypes.POINTER(ctypes.c_double)), self.nx)
        return dx

    def _integrate(self, t0: float, x0: Any, t1: float) -> Any:
        """Fixed-step RK4 / Euler from (t0, x0) to t1 with steps <= self._dt; leaves the FMU at t1."""
        import numpy as np

        x = np.array(x0, dtype=float)
        n = max(1, math.ceil((t1 - t0) / self._dt - 1e-9))
        dt = (t1 - t0) / n
        t = t0
        for i in range(n):
            if self.nx:
                if self._solver_name == "rk4":
                    k1 = self._rhs(t, x)
                    k2 = self._rhs(t + dt / 2, x + dt / 2 * k1)
                    k3 = self._rhs(t + dt / 2, x + dt / 2 * k2)
                    k4 = self._rhs(t + dt, x + dt * k3)
                    x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
                else:
                    x = x + dt * self._rhs(t, x)
            t = t0 + (i + 1) * dt
        self._fmu.setTime(t1)
        if self.nx:
            self.x[: self.nx] = x
            self._set_x(self._px, self.nx)
        return x

    def _fixed_step(self, time: float, t_next: float) -> tuple[bool, float]:
        """Integrate to t_next in fixed steps; on an indicator sign change, bisect to the crossing."""
        if self.nx:
            self._get_x(self._px, self.nx)
        t = time
        while t < t_next - 1e-13 * max(1.0, abs(t_next)):
            t1 = min(t + self._dt, t_next)
            if t_next - t1 < 1e-9 * self._dt:
                t1 = t_next
            x0 = self.x[: self.nx].copy()
            prez = self.z[: self.nz].copy()
            self._integrate(t, x0, t1)
            self._read_z()
            if self.nz and self._crossed(prez, self.z[: self.nz]):
                lo, hi = t, t1  # z has not crossed at lo, has at hi
                while hi - lo > 1e-12 * max(1.0, abs(hi)):
                    mid = 0.5 * (lo + hi)
                    self._integrate(t, x0, mid)
                    self._read_z()
                    if self._crossed(prez, self.z[: self.nz]):
                        hi = mid
                    else:
                        lo = mid
                self._integrate(t, x0, hi)  # just past the crossing
                self._read_z()
                return True, hi
            t = t1
        return False, t_next


def plant_summary(plant: Plant) -> str:
    """One line saying what a plant is (for logs and the CLI)."""
    if isinstance(plant, _FMUPlant):
        extra = f", solver {plant.solver_name}" if isinstance(plant, ModelExchangePlant) else ""
        return (
            f"{plant.name}: {plant.info.path.name} FMI {plant.info.fmi_version} {plant.interface.upper()}"
            f"{extra}, h = {plant.h:g} s"
        )
    return f"{plant.name}: {type(plant).__name__}"


__all__ = [
    "CoSimulationPlant",
    "FMUInfo",
    "FMUStepError",
    "InterfaceMapError",
    "ModelExchangePlant",
    "Plant",
    "PlantError",
    "PlantNaNError",
    "check_communication_step",
    "choose_interface",
    "compile_sources",
    "host_platform",
    "inspect_fmu",
    "open_fmu",
    "open_plant",
    "plant_summary",
    "prepare_fmu",
]
