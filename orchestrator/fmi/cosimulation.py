"""The Co-Simulation adapter: set the inputs, ``doStep(t, h)``, read the outputs.

The step calls the library's fmiDoStep / fmi2DoStep / fmi3DoStep through a function built once
at initialisation with its arguments prebuilt; an FMU that cannot handle a variable
communication step is held to the step it was opened with.
"""

from __future__ import annotations

import ctypes
import math
from collections.abc import Sequence
from typing import Any

from agents.messages import DISTURBANCE_NAMES, Command
from orchestrator.fmi.fmu_plant import FMUPlant, bare_function
from orchestrator.fmi.plant import PlantError


def _do_step_function(fn: Any, component: Any, flag: Any) -> Any:
    """``do_step(t, h) -> status``: ``fn(component, t, h, flag)`` (fmiDoStep / fmi2DoStep) with the
    arguments prebuilt in their declared types and the pointer without argtypes (``bare_function``):
    the same C call at about 60 % of the cost of a call converting its arguments. Its ``parts``:
    (the bare function, component, t, h, flag), for the fused step to make the call itself."""
    types = fn.argtypes
    bare = bare_function(fn)
    comp, t_arg, h_arg, flag_arg = types[0](component), types[1](), types[2](), types[3](flag)

    def do_step(t: float, h: float) -> int:
        t_arg.value = t  # the double t, as the declared c_double argument would convert it
        h_arg.value = h
        return bare(comp, t_arg, h_arg, flag_arg)

    do_step.parts = (bare, comp, t_arg, h_arg, flag_arg)
    return do_step


class CoSimulationPlant(FMUPlant):
    """A Co-Simulation FMU: set inputs, doStep(t, h), read outputs."""

    def _initialise(self, start_values: dict[str, float]) -> None:
        fmu = self._fmu
        before, during = self._split_start_values(start_values)
        try:
            if self.version == "1":
                self._set_values(start_values)
                self._apply_initial_inputs()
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
                self._apply_initial_inputs()
                fmu.exitInitializationMode()
                # (t, h), noSetFMUStatePriorToCurrentPoint = 1
                self._do_step = _do_step_function(fmu._functions["fmi2DoStep"], fmu.component, 1)
            else:
                self._set_values(before)
                fmu.enterInitializationMode(startTime=self.start_time)
                self._set_values(during)
                self._apply_initial_inputs()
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
        self._fixed_h = None if flags.get("canHandleVariableCommunicationStepSize", False) else self.h
        self._fused = self._fused_parts()

    def _fused_parts(self) -> tuple | None:
        """What the fused step needs, when the plain case holds: FMI 1.0 / 2.0, every input a
        continuous Float64 in identity units, every disturbance mapped (in order), every output a
        Float64 scalar read once, in order, in identity units. Otherwise None (the general path)."""
        parts = getattr(self._do_step, "parts", None)
        plain = (
            self._bare_io is not None
            and parts is not None
            and self.imap is not None
            and self._in_all_fast
            and self._in_identity
            and not self._in_typed
            and self._dist_index == list(range(len(DISTURBANCE_NAMES)))
            and self._all_real_out
            and self._meas_pick is None
            and self._meas_identity
        )
        return (*self._bare_io, *parts) if plain else None

    def batch_parts(self) -> dict[str, Any] | None:
        """What a ``PlantBatch`` (orchestrator/fmi/batch.py) needs to make this plant's step itself,
        in the plain case (``_fused_parts``) of FMI 2.0: the library's fmi2SetReal, fmi2DoStep and
        fmi2GetReal pointers, the component, the value-reference arrays, the sizes, doStep's last
        argument, the inputs last set (None: none yet), the step; None otherwise (FMI 1.0 keeps the
        plant's own fused step)."""
        if self._fused is None or self.version != "2":
            return None
        get, put, comp_io, do_step, comp, _, _, flag_arg = self._fused
        if comp_io.value != comp.value:
            return None
        return {
            "set": put,
            "do_step": do_step,
            "get": get,
            "component": comp,
            "in_vr": self._in_vr,
            "out_vr": self._meas_vr,
            "n_in": len(self._in_vr),
            "n_out": len(self._meas_vr),
            "flag": flag_arg.value,
            "last": self._last_inputs,
            "step": self.h,
        }

    def set_measurement(self, values: Sequence[float]) -> None:
        """The outputs a ``PlantBatch`` read after its step (canonical: the plain case's identity)."""
        self._measurement = tuple(values)

    def batch_failed(self, t: float, h: float, call: int, status: int) -> None:
        """A ``PlantBatch`` step of this plant failed at ``call`` (orchestrator/fmi/batch.py: CALL_SET,
        CALL_DO_STEP, CALL_GET with the status, NON_FINITE): raise what the plant's own step raises."""
        if call == 1:
            self._io_fail(self._io_names[1], status)
        elif call == 2:
            self._step_failed(t, h, status)
        self.time = t + h
        if call == 3:
            self._io_fail(self._io_names[0], status)
        self._read_measurement()  # a non-finite output: the general read names it

    def step(self, t: float, h: float, command: Command, disturbance: Sequence[float]) -> None:
        """``FMUPlant.step`` fused for the plain case (``_fused_parts``): the same C calls in the same
        order (inputs set only when they changed, doStep, outputs read), without the Python calls
        between them; anything else (another step size, a bad disturbance) takes the general path."""
        fused = self._fused
        if fused is None or h != self.h or len(disturbance) != 5:
            FMUPlant.step(self, t, h, command, disturbance)
            return
        get, put, comp_io, do_step, comp, t_arg, h_arg, flag_arg = fused
        raw = [command[0], command[1], command[2], *disturbance]
        if raw != self._last_inputs:
            buf = self._in_buf
            buf[:] = raw
            self._last_inputs = raw
            status = put(comp_io, self._in_vr, self._in_nvr, buf)
            if status > 1:
                self._io_fail(self._io_names[1], status)
        t_arg.value = t
        h_arg.value = h
        status = do_step(comp, t_arg, h_arg, flag_arg)
        if status > 1:
            self._step_failed(t, h, status)
        self.time = t + h
        buf = self._meas_buf
        status = get(comp_io, self._meas_vr, self._meas_nvr, buf)
        if status > 1:
            self._io_fail(self._io_names[0], status)
        m = [v + 0.0 for v in self._unpack_meas(buf)]  # s * v + o with s = 1, o = +0 (-0.0 -> 0.0)
        total = sum(m)
        if total - total == 0.0:
            self._measurement = tuple(m)
        else:  # a non-finite output: the general read names it
            self._read_measurement()

    def advance(
        self, t: float, h: float, inputs: Sequence[Any], inputs_end: Sequence[Any] | None = None
    ) -> None:
        if (
            self._fixed_h is not None
            and h != self._fixed_h
            and abs(h - self._fixed_h) > 1e-12 * self._fixed_h
        ):
            self._check_not_ended()
            raise PlantError(
                f"plant {self.name!r}: step h = {h:g} s differs from the opened step {self._fixed_h:g} s, "
                f"but the FMU declares canHandleVariableCommunicationStepSize=false"
            )
        self._apply_inputs(inputs)
        # the library's fmiXDoStep, called directly (hot path)
        status = self._do_step(t, h)
        if status > 1 or (self.version == "3" and self._fmi3_flags[1].value):
            self._step_failed(t, h, status)
        self.time = t + h
        self._read_measurement()

    def _step_failed(self, t: float, h: float, status: int) -> None:
        """doStep returned more than Warning, or (FMI 3.0) asked to terminate: PlantTerminated when
        the FMU ended the simulation, else FMUStepError."""
        self._check_not_ended()
        self.time = t
        if self.version == "3" and self._fmi3_flags[1].value and status <= 2:
            last = self._fmi3_flags[3].value
            when = min(max(last, t), t + h) if math.isfinite(last) else t + h
            raise self._ended(when, f"fmi3DoStep(t={t:.6g}, h={h:g}): terminateSimulation = true")
        if status == 2 and self.version == "2" and self._terminated():
            raise self._ended(
                self._last_successful_time(t, h),
                f"fmi2DoStep(t={t:.6g}, h={h:g}) returned Discard, fmi2Terminated = true",
            )
        label = {2: "Discard", 3: "Error", 4: "Fatal", 5: "Pending"}.get(status, str(status))
        self._note_status(status)
        raise self._error(f"doStep(t={t:.6g}, h={h:g}) returned status {status} ({label})")

    def _terminated(self) -> bool:
        """After a Discard (FMI 2.0): did the FMU ask to terminate (getBooleanStatus(fmi2Terminated))?"""
        try:
            return bool(self._fmu.getBooleanStatus(3))  # fmi2StatusKind fmi2Terminated = 3
        except Exception:
            return False

    def _last_successful_time(self, t: float, h: float) -> float:
        """FMI 2.0 after a Discard: fmi2GetRealStatus(fmi2LastSuccessfulTime), within [t, t + h]."""
        try:
            last = float(self._fmu.getRealStatus(2))  # fmi2StatusKind fmi2LastSuccessfulTime = 2
        except Exception:
            return t
        return min(max(last, t), t + h) if math.isfinite(last) else t
