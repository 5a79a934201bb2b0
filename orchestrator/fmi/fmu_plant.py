"""The shared base of the FMU plant adapters (:class:`FMUPlant`): one FMU instance behind the Plant API.

On opening, the FMU is extracted into a temporary directory (compiled from its sources when it has
no binary for this machine), its start values resolved through the interface map, the value
reference arrays of the hot path built, the FMU instantiated with its own log sink and initialised
by the subclass (cosimulation.py, model_exchange.py). Each step then sets the inputs and reads the
measurement with one ``set``/``get`` call each on the prebuilt arrays, calling the library's
functions directly (:func:`bare_function`).
"""

from __future__ import annotations

import collections
import ctypes
import logging
import math
import shutil
import struct
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from agents.messages import DISTURBANCE_NAMES, MEASUREMENT_NAMES, Command
from orchestrator.common import close_matches
from orchestrator.fmi.compile import prepare_fmu
from orchestrator.fmi.fmi12_log import forget_log_sink, instantiate_fmi12
from orchestrator.fmi.inspection import REAL_TYPES, FMUInfo
from orchestrator.fmi.interface_map import Binding, InterfaceMap, initial_settable
from orchestrator.fmi.plant import FMUStepError, Plant, PlantError, PlantNaNError

log = logging.getLogger(__name__)

LOG_LINES_KEPT = 40  # FMU log lines kept for error messages
_ABANDONED: list[Any] = []  # FMU objects after a Fatal status: never freed (see FMUPlant._release)


class FMUPlant(Plant):
    """What the Co-Simulation and Model Exchange adapters share: the FMU instance and its log, the
    value-reference arrays of the hot path, start values, tunable parameters, errors and release.

    A subclass provides ``_initialise(start_values)`` (initialisation mode and what stepping needs)
    and ``advance(t, h, inputs)``."""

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
                from fmpy.simulation import instantiate_fmu  # fmpy: loaded with the first FMU

                # FMI 3.0's logMessage is not variadic: FMPy keeps the callback on the instance
                self._fmu = instantiate_fmu(
                    str(self._tmp), self.md, fmi_type=fmi_type, logger=self._logger_fmi3
                )
            else:
                self._fmu, self._log_key = instantiate_fmi12(
                    self.md, self.version, self._tmp, fmi_type, self._log
                )
        except Exception as e:
            raise self._error(f"instantiating the FMU ({fmi_type}) failed{self._tool_hint()}", e) from e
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
        get, put = bare_function(get), bare_function(put)

        def fail(function: str, status: int) -> None:
            from fmpy.fmi1 import FMICallException  # fmpy: loaded with the first FMU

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

    def _tool_hint(self) -> str:
        """For a failed instantiation: the tool an FMU declaring needsExecutionTool=true needs."""
        if not self.info.flags.get(self.interface, {}).get("needsExecutionTool"):
            return ""
        tool = self.md.generationTool or "the tool that exported it"
        return (
            f" (the FMU declares needsExecutionTool=true: it needs {tool} installed on this machine, "
            f"which it starts or contacts itself)"
        )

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
            forget_log_sink(getattr(fmu, "component", None))  # FMI 1.0
        # the FMU may log until freeInstance returns: its key routes to this plant only until now
        forget_log_sink(getattr(self, "_log_key", None))
        shutil.rmtree(self._tmp, ignore_errors=True)

    def __del__(self) -> None:
        if not getattr(self, "_closed", True):
            try:
                self.close()
            except Exception:
                pass


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in name)[:40]


def bare_function(fn: Any) -> Any:
    """The C function of the ctypes function ``fn`` as a pointer without argtypes (the same address
    and restype). Called with ctypes instances of exactly ``fn.argtypes`` (arrays for the pointers),
    it makes the same C call; only ctypes' per-argument ``from_param`` conversions are skipped."""
    return ctypes.CFUNCTYPE(fn.restype)(ctypes.cast(fn, ctypes.c_void_p).value)
