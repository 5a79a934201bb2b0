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
from orchestrator.fmi.compile import prepare_fmu, release_unpacked
from orchestrator.fmi.fmi12_log import forget_log_sink, instantiate_fmi12
from orchestrator.fmi.inputs import INTERPOLATIONS, SETTABLE_TYPES, fmu_value, is_discrete, valid_values
from orchestrator.fmi.inspection import REAL_TYPES, FMUInfo
from orchestrator.fmi.interface_map import Binding, InterfaceMap, initial_settable
from orchestrator.fmi.plant import FMUStepError, Plant, PlantError, PlantNaNError, PlantTerminated
from orchestrator.fmi.variables import (
    FLOAT64_TYPES,
    Element,
    element_names,
    is_numeric,
    resolve,
    shape,
    size,
    type_label,
)

log = logging.getLogger(__name__)

LOG_LINES_KEPT = 40  # FMU log lines kept for error messages
# FMI 3.0 numeric type -> the suffix of FMPy's get/set method (an enumeration is an Int64)
FMI3_TYPES = {
    **{t: t for t in ("Float64", "Float32", "Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32")},
    **{t: t for t in ("Int64", "UInt64", "Boolean")},
    "Enumeration": "Int64",
}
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
        initial_inputs: Sequence[Any] | None = None,
        input_interpolation: str = "hold",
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
        self._initial_inputs = list(initial_inputs) if initial_inputs is not None else None
        if input_interpolation not in INTERPOLATIONS:
            raise PlantError(
                f"plant {name!r}: input_interpolation {input_interpolation!r} is invalid; valid: "
                f"{', '.join(map(repr, INTERPOLATIONS))}"
            )
        self.input_interpolation = input_interpolation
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
        outs = [(i, b, self._element(b.variable, "output")) for i, b in enumerate(self._out_bindings)]
        real = [(i, b, e) for i, b, e in outs if e.variable.type in FLOAT64_TYPES]
        # by type; a raw plant's integer, Boolean and enumeration outputs as exact ints (an Int64
        # or UInt64 has more digits than a double), a mapped plant's as canonical floats
        self._other_out = [
            (
                i,
                b,
                e,
                self.imap is None and e.variable.type != "Float32" and b.scale == 1.0 and b.offset == 0.0,
            )
            for i, b, e in outs
            if e.variable.type not in FLOAT64_TYPES
        ]
        self._real_out_index = [i for i, _, _ in real]
        self._meas_names = [b.variable for b in self._out_bindings]
        # one value reference per variable read (an array is read whole), its values in the buffer
        read, offset = [], {}
        for _, _, e in real:
            if e.variable.valueReference not in offset:
                offset[e.variable.valueReference] = sum(size(v) for v in read)
                read.append(e.variable)
        n_values = sum(size(v) for v in read)
        self._meas_pick = [offset[e.variable.valueReference] + (e.index or 0) for _, _, e in real]
        if self._meas_pick == list(range(n_values)):
            self._meas_pick = None  # scalars, each once, in order: the buffer is the measurement
        self._meas_vr = (VR * len(read))(*[v.valueReference for v in read])
        self._meas_buf = (Real * n_values)()
        self._unpack_meas = struct.Struct(f"={n_values}d").unpack_from
        self._meas_scale = [b.scale for _, b, _ in real]
        self._meas_offset = [b.offset for _, b, _ in real]
        self._all_real_out = not self._other_out
        # scale 1 and offset +0: s * v + o == v + 0.0 bit for bit (incl. -0.0 -> +0.0), cheaper
        self._meas_identity = all(
            s == 1.0 and o == 0.0 and math.copysign(1.0, o) > 0.0
            for s, o in zip(self._meas_scale, self._meas_offset, strict=True)
        )
        inputs = self._in_bindings
        groups = self._input_variables([b.variable for b in inputs])
        # continuous Float64 inputs: one set call on a prebuilt buffer (the hot path); the others
        # (discrete, other types) by type, each variable whole
        is_fast = [v.type in FLOAT64_TYPES and not is_discrete(v) for v, _ in groups]
        fast = [g for g, f in zip(groups, is_fast, strict=True) if f]
        self._in_fast = [i for _, idx in fast for i in idx]
        self._in_all_fast = self._in_fast == list(range(len(inputs)))
        self._in_typed = [
            (v, idx, is_discrete(v)) for (v, idx), f in zip(groups, is_fast, strict=True) if not f
        ]
        self._in_discrete = any(d for _, _, d in self._in_typed)
        # the continuous inputs (a Model Exchange ramp interpolates them), in input order
        self._in_continuous = sorted(
            self._in_fast + [i for _, idx, d in self._in_typed if not d for i in idx]
        )
        fast_bindings = [inputs[i] for i in self._in_fast]
        self._in_vr = (VR * len(fast))(*[v.valueReference for v, _ in fast])
        self._in_buf = (Real * len(fast_bindings))()
        self._in_inv_scale = [1.0 / b.scale for b in fast_bindings]
        self._in_offset = [b.offset for b in fast_bindings]
        # inverse scale 1 and offset +0: (v - o) * s == v bit for bit (-0.0 - 0.0 == -0.0)
        self._in_identity = all(
            s == 1.0 and o == 0.0 and math.copysign(1.0, o) > 0.0
            for s, o in zip(self._in_inv_scale, self._in_offset, strict=True)
        )
        self._last_typed: list[list[Any] | None] = [None] * len(self._in_typed)
        imap = self.imap
        self._dist_index = [i for i, d in enumerate(DISTURBANCE_NAMES) if imap and d in imap.disturbance]
        self._dist_missing = [
            i for i, d in enumerate(DISTURBANCE_NAMES) if imap and d not in imap.disturbance
        ]
        self._last_inputs: list[float] | None = None
        self._measurement: tuple[float, ...] = ()

    def _element(self, name: str, kind: str) -> Element:
        """The scalar (variable or FMI 3.0 array element) an output or input binding names."""
        e = resolve(name, self._by_name)
        if e is None:
            var = self._by_name.get(name)
            what = (
                f"is an array {type_label(var)}; valid: one of its elements, e.g. {element_names(var)[0]!r}"
            )
            raise PlantError(
                f"{self._where()}: {kind} {name!r} "
                + (what if var is not None else "is neither a variable nor an array element")
            )
        if not is_numeric(e.variable):
            raise PlantError(
                f"{self._where()}: {kind} {name!r} has type {e.variable.type}, which auv-cosim does not "
                f"read or set; valid: a numeric variable"
            )
        return e

    def _input_variables(self, names: list[str]) -> list[tuple[Any, list[int]]]:
        """The variables the inputs set, each once, with the positions of their values among the
        inputs: scalars, or whole arrays (every element, in order: FMI 3.0 sets an array in one call)."""
        out: list[tuple[Any, list[int]]] = []
        k = 0
        while k < len(names):
            var = self._by_name.get(names[k])
            element = resolve(names[k], self._by_name) if var is None else None
            var = element.variable if element is not None else var
            if var is None or var.type not in SETTABLE_TYPES:
                found = "not a variable" if var is None else f"type {var.type}"
                raise PlantError(
                    f"{self._where()}: input {names[k]!r}: {found}; valid: inputs of the types "
                    f"{', '.join(SETTABLE_TYPES)}"
                )
            whole = element_names(var) if shape(var) else [var.name]
            if names[k : k + len(whole)] != whole:
                raise PlantError(
                    f"{self._where()}: input {names[k]!r} is an element of the input array "
                    f"{var.name!r}, which is set whole; valid: all of {whole} in this order"
                )
            out.append((var, list(range(k, k + len(whole)))))
            k += len(whole)
        return out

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
            if variable in values:  # two aliases (or an alias and the name) of one variable
                raise PlantError(f"{where}: parameter {key!r} sets {variable!r}, as another parameter does")
            if b is not None and (isinstance(value, bool) or not isinstance(value, int | float)):
                raise PlantError(
                    f"{where}: parameter {key!r} = {value!r}; valid: a number (the map alias scales it)"
                )
            raw = b.to_fmu(float(value)) if b else value  # an int stays exact (Int64, UInt64)
            values[variable] = self._checked_value(var, raw, f"{where}: parameter {key!r}")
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
            if b.variable in values:
                raise PlantError(
                    f"{where}: initial_state {key!r} sets {b.variable!r}, which the parameters set too; "
                    "valid: one of the two"
                )
            values[b.variable] = self._checked_value(
                self._by_name[b.variable], b.to_fmu(float(value)), f"{where}: initial_state {key!r}"
            )
        return values

    def _checked_value(self, var: Any, value: Any, where: str) -> Any:
        """``value`` as the variable takes it (a whole number in its type's range, 0/1 for a
        Boolean, an enumeration item, within min/max, finite), else PlantError naming ``where``."""
        if isinstance(value, bool) and var.type != "Boolean":  # true for a mass: a typo, not 1
            raise PlantError(f"{where}: {value!r} for {var.name!r}; valid: {valid_values(var, self.version)}")
        try:
            return fmu_value(var, value, where, self.version)
        except ValueError as exc:
            raise PlantError(str(exc)) from None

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
        raw = b.to_fmu(float(value)) if b else value
        return variable, self._checked_value(var, raw, f"{where}: set_parameter {key!r}")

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
        # FMI 3.0 arrays: the number of value references and the number of values differ
        self._meas_nvr = size_type(len(self._meas_vr))
        self._meas_n = size_type(len(self._meas_buf))
        self._in_nvr = size_type(len(self._in_vr))
        self._in_n = size_type(len(self._in_buf))
        get, put = bare_function(get), bare_function(put)
        # FMI 1.0 / 2.0: what a fused hot path (CoSimulationPlant.step) calls itself, status checked
        self._bare_io = (get, put, comp_arg) if v != "3" else None

        def fail(function: str, status: int) -> None:
            from fmpy.fmi1 import FMICallException  # fmpy: loaded with the first FMU

            raise self._error(f"{function} failed", FMICallException(function, status))

        # nvr, n: the numbers of value references and of values, as instances of the size type
        if v == "3":

            def get_values(vr: Any, nvr: Any, buf: Any, n: Any) -> None:
                status = get(comp_arg, vr, nvr, buf, n)
                if status > 1:
                    fail(get_name, status)

            def set_values(vr: Any, nvr: Any, buf: Any, n: Any) -> None:
                status = put(comp_arg, vr, nvr, buf, n)
                if status > 1:
                    fail(set_name, status)
        else:

            def get_values(vr: Any, nvr: Any, buf: Any, n: Any) -> None:
                status = get(comp_arg, vr, nvr, buf)
                if status > 1:
                    fail(get_name, status)

            def set_values(vr: Any, nvr: Any, buf: Any, n: Any) -> None:
                status = put(comp_arg, vr, nvr, buf)
                if status > 1:
                    fail(set_name, status)

        self._get = get_values
        self._set = set_values
        self._io_fail = fail  # fail(function name, status): raises the plant's error
        self._io_names = (get_name, set_name)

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
            if shape(var):
                raise PlantError(
                    f"{self._where()}: {name!r} is an array {type_label(var)}; setting arrays is not "
                    f"supported (valid: scalar parameters and start values)"
                )
            if t in ("Integer", "Enumeration", "Int32") and not (
                float(value).is_integer() and -(2**31) <= value <= 2**31 - 1
            ):
                raise PlantError(
                    f"plant {self.name!r}: {name!r} = {value!r}: an FMU {t} takes a whole number in "
                    "[-2147483648, 2147483647]"
                )
            if self.version == "3" and t in FMI3_TYPES:
                cast = bool if t == "Boolean" else float if t.startswith("Float") else int
                getattr(fmu, f"set{FMI3_TYPES[t]}")(vr, [cast(value)])
            elif t in REAL_TYPES:
                fmu.setReal(vr, [value])
            elif t == "Boolean":
                fmu.setBoolean(vr, [bool(value)])
            elif t in ("Integer", "Enumeration"):
                fmu.setInteger(vr, [int(value)])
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

    def _apply_inputs(self, raw: Sequence[Any], discrete: bool = True) -> bool:
        """Set the inputs (binding units -> FMU units); returns True if they changed. ``discrete``
        False: the discrete inputs are left as they are (Model Exchange outside Event Mode)."""
        if raw == self._last_inputs:
            return False
        if len(raw) != len(self._in_bindings):
            raise PlantError(
                f"plant {self.name!r}: {len(raw)} input values; valid: {len(self._in_bindings)} "
                f"({', '.join(self.input_names)})"
            )
        buf = self._in_buf
        self._last_inputs = list(raw) if discrete or not self._in_discrete else None
        n = len(buf)
        if n:
            fast = raw if self._in_all_fast else [raw[i] for i in self._in_fast]
            if self._in_identity:
                buf[:] = fast
            else:
                scale, offset = self._in_inv_scale, self._in_offset
                buf[:] = [(v - o) * s for v, s, o in zip(fast, scale, offset, strict=True)]
            self._set(self._in_vr, self._in_nvr, buf, self._in_n)
        if self._in_typed:
            self._set_typed(raw, discrete)
        return True

    def _typed_values(self, k: int, raw: Sequence[Any]) -> list[Any]:
        """The FMU values of the k-th typed input variable (binding units -> FMU units, checked)."""
        var, idx, _ = self._in_typed[k]
        values = []
        for i in idx:
            b, v = self._in_bindings[i], raw[i]
            if not (b.scale == 1.0 and b.offset == 0.0) and not isinstance(v, str):
                v = b.to_fmu(float(v))
            try:
                values.append(fmu_value(var, v, f"{self._where()}: input {b.canonical!r}", self.version))
            except ValueError as e:
                raise PlantError(f"{e} (at t = {self.time:.6g} s)") from None
        return values

    def _discrete_changed(self, raw: Sequence[Any]) -> bool:
        """Whether a discrete input would change its value."""
        return any(
            d and self._typed_values(k, raw) != self._last_typed[k]
            for k, (_, _, d) in enumerate(self._in_typed)
        )

    def _set_typed(self, raw: Sequence[Any], discrete: bool = True) -> None:
        """Set the inputs that are not continuous Float64 (only those that changed)."""
        for k, (var, _, is_disc) in enumerate(self._in_typed):
            if is_disc and not discrete:
                continue
            values = self._typed_values(k, raw)
            if values == self._last_typed[k]:
                continue
            try:
                self._set_variable(var, values)
            except PlantError:
                raise
            except Exception as e:
                raise self._error(f"setting the input {var.name!r} = {values!r} failed", e) from e
            self._last_typed[k] = values

    def _set_variable(self, var: Any, values: list[Any]) -> None:
        """Set a variable (every value of an array) with the setter of its type."""
        fmu, t, vr = self._fmu, var.type, [var.valueReference]
        if t == "String":
            fmu.setString(vr, values)
        elif self.version == "3":
            getattr(fmu, f"set{FMI3_TYPES[t]}")(vr, values)
        elif t in REAL_TYPES:
            fmu.setReal(vr, [float(v) for v in values])
        elif t == "Boolean":
            fmu.setBoolean(vr, [bool(v) for v in values])
        else:
            fmu.setInteger(vr, [int(v) for v in values])

    def _apply_initial_inputs(self) -> None:
        """In initialisation: the inputs' values at the start time when given (``initial_inputs``),
        else 0 for the continuous Float64 inputs and their start values for the others."""
        if self._initial_inputs is not None:
            self._apply_inputs(self._initial_inputs)
            return
        if self._in_all_fast:
            self._apply_inputs([0.0] * len(self._in_bindings))
            return
        buf = self._in_buf
        if len(buf):
            buf[:] = [0.0] * len(buf)
            self._set(self._in_vr, self._in_nvr, buf, self._in_n)
        self._last_inputs = None

    def _read_measurement(self) -> None:
        buf = self._meas_buf
        if len(buf):
            self._get(self._meas_vr, self._meas_nvr, buf, self._meas_n)
        values = self._unpack_meas(buf)  # the doubles of the buffer in one struct call
        if self._meas_pick is not None:
            values = [values[j] for j in self._meas_pick]  # array elements, repeated variables
        if self._meas_identity:
            real = [v + 0.0 for v in values]
        else:
            real = [s * v + o for v, s, o in zip(values, self._meas_scale, self._meas_offset, strict=True)]
        if self._all_real_out:
            m = real
        else:
            m = [0.0] * len(self._out_bindings)
            for i, v in zip(self._real_out_index, real, strict=True):
                m[i] = v
            for i, b, e, exact in self._other_out:
                v = self._get_typed(e.variable)[e.index or 0]
                m[i] = int(v) if exact else b.to_canonical(float(v))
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

    def _get_typed(self, var: Any) -> list:
        """The values of a numeric variable that is not Float64 (every element of an array), as the
        FMU gives them (floats, ints, bools)."""
        fmu = self._fmu
        vr = [var.valueReference]
        if self.version == "3":
            getter = getattr(fmu, f"get{FMI3_TYPES.get(var.type, '-')}", None)
        elif var.type == "Boolean":
            getter = fmu.getBoolean
        else:
            getter = fmu.getInteger if var.type in ("Integer", "Enumeration") else None
        if getter is None:
            raise PlantError(f"plant {self.name!r}: output {var.name!r} has type {var.type}; valid: numbers")
        values = getter(vr, nValues=size(var)) if self.version == "3" else getter(vr)
        return list(values)

    def set_inputs(self, inputs: Sequence[float]) -> None:
        self._check_not_ended()
        self._apply_inputs(list(inputs))
        self._read_measurement()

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

    def _ended(self, t: float, how: str) -> PlantTerminated:
        """The FMU ended the simulation at ``t`` [s]: the plant's time and measurement become those of
        that instant (as far as the FMU still answers) and no further step is taken."""
        self.time = t
        self._ended_at = t
        try:
            self._read_measurement()
        except PlantError as e:
            log.debug("plant %s: no measurement after the FMU ended the simulation: %s", self.name, e)
        return PlantTerminated(
            self.name,
            t,
            f"plant {self.name!r} ({self.info.path.name}): the FMU ended the simulation at t = {t:.6g} s "
            f"({how})",
        )

    def _check_not_ended(self) -> None:
        t = getattr(self, "_ended_at", None)
        if t is not None:
            raise PlantError(
                f"plant {self.name!r} ({self.info.path.name}): the FMU ended the simulation at "
                f"t = {t:.6g} s; valid after that: close()"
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
        release_unpacked(self._tmp)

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
