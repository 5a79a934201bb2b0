"""The Model Exchange adapter: the FMU integrated between communication points, events handled.

Integration with SUNDIALS CVode (FMPy's binding; default) or a fixed-step RK4 / explicit Euler, the
inputs held over the step (zero-order hold). Events are handled as a mature importer does: time
events (``nextEventTime``), state events (event indicators: CVode's root finding, or sign change
and bisection for the fixed-step methods), step events (``completedIntegratorStep``), and event
iteration until no new discrete states are needed.
"""

from __future__ import annotations

import ctypes
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from orchestrator.fmi.fmu_plant import FMUPlant
from orchestrator.fmi.inspection import FMUInfo
from orchestrator.fmi.interface_map import InterfaceMap
from orchestrator.fmi.plant import PlantError


class _NoInput:
    """FMPy's CVodeSolver calls input.apply(t) in its root function; our inputs are held (ZOH)."""

    def apply(self, *args: Any, **kwargs: Any) -> None:
        return None


class ModelExchangePlant(FMUPlant):
    """A Model Exchange FMU integrated between communication points, with full event handling."""

    def _initialise(self, start_values: dict[str, float]) -> None:
        fmu = self._fmu
        v = self.version
        before, during = self._split_start_values(start_values)
        self.n_events = 0  # event iterations entered (time, state, step and input events)
        self.event_times: list[float] = []
        try:
            if v == "1":
                fmu.setTime(self.start_time)
                self._set_values(start_values)
                self._apply_initial_inputs()
                (_, _, _, terminate, self._next_defined, self._next_time) = fmu.initialize()
            else:
                self._set_values(before)
                if v == "2":
                    fmu.setupExperiment(startTime=self.start_time)
                    fmu.enterInitializationMode()
                else:
                    fmu.enterInitializationMode(startTime=self.start_time)
                self._set_values(during)
                self._apply_initial_inputs()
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
        if self._solver_name == "cvode":
            from fmpy.sundials import CVodeSolver  # fmpy: loads the SUNDIALS libraries, for CVode only

            get_nominals = fmu.getNominalContinuousStates if v == "1" else fmu.getNominalsOfContinuousStates
            self._cvode = CVodeSolver(
                nx=self.nx,
                nz=self.nz,
                get_x=self._get_x,
                set_x=self._set_x,
                get_dx=self._get_dx,
                get_z=self._get_z,
                get_nominals=get_nominals,
                set_time=self._set_time if self._interpolates() else fmu.setTime,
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
        self._ramp: tuple[float, float, list, list] | None = None  # (t, h, inputs at t, at t + h)
        super().__init__(info, imap, **kwargs)

    # ---- inputs

    def _interpolates(self) -> bool:
        """Continuous inputs interpolated linearly over a step (input_interpolation "linear")."""
        return self.input_interpolation == "linear" and bool(self._in_continuous)

    def _set_time(self, t: float) -> None:
        """fmiSetTime, and with a ramp the continuous inputs at t (linear between the step's ends)."""
        self._fmu.setTime(t)
        ramp = self._ramp
        if ramp is not None:
            t0, h, a, b = ramp
            w = (t - t0) / h  # CVode may look past the step end: the line goes on
            raw = list(a)
            for i in self._in_continuous:
                raw[i] = a[i] + w * (b[i] - a[i])
            self._apply_inputs(raw)

    def _input_step(
        self, t: float, h: float, inputs: Sequence[Any], inputs_end: Sequence[Any] | None
    ) -> None:
        """The inputs at the start of a step: a change of a discrete input is an event (FMI: discrete
        inputs are set in Event Mode only); a jump of a continuous one is an event if an indicator
        changed sign, else the integrator restarts. ``inputs_end``: the inputs at t + h, for a ramp."""
        fmu = self._fmu
        if self._in_discrete and self._discrete_changed(inputs):
            if self.version != "1":
                fmu.enterEventMode()
            self._apply_inputs(inputs)
            self.n_events += 1
            self.event_times.append(self.time)
            if self._event_iteration():
                raise self._ended(self.time, "terminateSimulation = true after an input changed")
            if self.version != "1":
                fmu.enterContinuousTimeMode()
            self._read_z()
            if self._cvode is not None:
                self._cvode.reset(self.time)
        elif self._apply_inputs(inputs):
            # a jump of the held input: its own event if an indicator changed sign
            prez = self.z[: self.nz].copy()
            self._read_z()
            if self.nz and self._crossed(prez, self.z[: self.nz]):
                self._handle_event(self.time)
            elif self._cvode is not None:
                self._cvode.reset(self.time)  # the right-hand side jumped
        if inputs_end is not None and self._interpolates():
            if len(inputs_end) != len(inputs):
                raise PlantError(
                    f"plant {self.name!r}: {len(inputs_end)} input values at the step's end; valid: "
                    f"{len(inputs)} ({', '.join(self.input_names)})"
                )
            self._ramp = (t, h, list(inputs), list(inputs_end))
            if self._cvode is not None:
                # CVode may have stepped past t on the previous ramp: restart on this one
                self._cvode.reset(self.time)
        else:
            self._ramp = None

    def set_inputs(self, inputs: Sequence[Any]) -> None:
        """Inputs set between two steps (a system's master sets a component's inputs at t0): as at a
        step's start, a discrete input that changes is an event, set in Event Mode (FMI refuses it in
        Continuous-Time Mode), and the integrator restarts on a continuous one's jump."""
        self._check_not_ended()
        try:
            self._input_step(self.time, 0.0, list(inputs), None)
        except PlantError:
            raise
        except Exception as e:
            raise self._error(f"setting the inputs at t={self.time:.6g} failed", e) from e
        self._read_measurement()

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
            raise self._ended(t, "terminateSimulation = true at an event")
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
            raise self._ended(self.time, f"terminateSimulation = true after {variable!r} was set")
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
            raise self._ended(self.time, "terminateSimulation = true in completedIntegratorStep")
        return bool(enter)

    def _crossed(self, prez: Any, z: Any) -> bool:
        for a, b in zip(prez, z, strict=True):
            if (a < 0 <= b) or (a > 0 >= b):
                return True
        return False

    # ---- stepping

    def advance(
        self, t: float, h: float, inputs: Sequence[Any], inputs_end: Sequence[Any] | None = None
    ) -> None:
        self._check_not_ended()
        fmu = self._fmu
        try:
            self._input_step(t, h, inputs, inputs_end)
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
                    if self._ramp is not None:
                        self._set_time(t_reached)
                    else:
                        fmu.setTime(t_reached)
                else:
                    state_event, t_reached = self._fixed_step(time, t_next)
                self.time = t_reached
                step_event = self._completed_step()
                time_event = self._next_defined and abs(t_reached - self._next_time) <= 1e-12 * max(
                    1.0, abs(t_reached)
                )
                time = t_reached
                if state_event or time_event or step_event:
                    self._handle_event(time)
            self.time = t_end
            self._ramp = None
        except PlantError:
            raise
        except Exception as e:
            raise self._error(f"integration from t={t:.6g} over h={h:g} failed", e) from e
        self._read_measurement()

    def _rhs(self, t: float, x: Any) -> Any:
        if self._ramp is not None:
            self._set_time(t)
        else:
            self._fmu.setTime(t)
        xs = np.ascontiguousarray(x, dtype=float)
        self._set_x(xs.ctypes.data_as(ctypes.POINTER(ctypes.c_double)), self.nx)
        dx = np.empty(self.nx)
        self._get_dx(dx.ctypes.data_as(ctypes.POINTER(ctypes.c_double)), self.nx)
        return dx

    def _integrate(self, t0: float, x0: Any, t1: float) -> Any:
        """Fixed-step RK4 / Euler from (t0, x0) to t1 with steps <= self._dt; leaves the FMU at t1."""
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
        if self._ramp is not None:
            self._set_time(t1)
        else:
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
