"""Process isolation for plant FMUs that may be instantiated only once per process.

An FMU that declares ``canBeInstantiatedOnlyOncePerProcess=true`` (MWORKS Sysplorer's ME FMUs and
FMI 1.0 CS FMUs do) gets its own worker process: :class:`IsolatedPlant` has the Plant API and
forwards each call over a pipe to :func:`serve`, which hosts an ordinary in-process plant
(:func:`~orchestrator.fmi.in_process.open_in_process`). A worker is spawned (not forked), so it
never inherits the parent's threads or sessions.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import traceback
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from agents.messages import Command
from orchestrator.fmi.in_process import open_in_process
from orchestrator.fmi.inspection import inspect_fmu
from orchestrator.fmi.interface_map import InterfaceMap
from orchestrator.fmi.plant import FMUStepError, Plant, PlantError, PlantNaNError, PlantTerminated

log = logging.getLogger(__name__)

START_TIMEOUT = 120.0  # s: spawning a worker imports fmpy and numpy
CALL_TIMEOUT = 600.0  # s: one step of a plant
_ERRORS = {"PlantError": PlantError, "FMUStepError": FMUStepError, "PlantNaNError": PlantNaNError}


def serve(conn: Any, fmu: str, imap: InterfaceMap | None, kwargs: dict) -> None:
    """Worker process: open the plant, then answer step / advance / set_parameter / close requests."""
    try:
        plant = open_in_process(inspect_fmu(Path(fmu)), imap, **kwargs)
    except BaseException as e:  # report every failure to the parent, then exit
        conn.send(("err", type(e).__name__, str(e) or traceback.format_exc()))
        conn.close()
        return
    conn.send(("ok", plant.measure(), plant.time, plant.output_names, plant.input_names, os.getpid()))
    try:
        while True:
            msg = conn.recv()
            op = msg[0]
            if op == "step":
                _, t, h, cmd, dist = msg
                try:
                    plant.step(t, h, Command(*cmd), dist)
                    conn.send(("ok", plant.measure(), plant.time))
                except BaseException as e:
                    conn.send(_error_reply(plant, e))
            elif op == "advance":
                _, t, h, inputs, inputs_end = msg
                try:
                    if inputs_end is None:
                        plant.advance(t, h, inputs)
                    else:
                        plant.advance(t, h, inputs, inputs_end)
                    conn.send(("ok", plant.measure(), plant.time))
                except BaseException as e:
                    conn.send(_error_reply(plant, e))
            elif op == "set_inputs":
                try:
                    plant.set_inputs(msg[1])
                    conn.send(("ok", plant.measure(), plant.time))
                except BaseException as e:
                    conn.send(_error_reply(plant, e))
            elif op in ("set_parameter", "check_parameter"):
                _, name, value = msg
                try:
                    getattr(plant, op)(name, value)
                    conn.send(("ok", plant.measure(), plant.time))
                except BaseException as e:
                    conn.send(_error_reply(plant, e))
            elif op == "close":
                break
    except EOFError:
        pass
    finally:
        plant.close()
        conn.close()


def _error_reply(plant: Plant, e: BaseException) -> tuple:
    """The reply for a failed call: the error's type and message; for PlantTerminated also its
    vehicle and time, and the plant's measurement and time at that instant."""
    if isinstance(e, PlantTerminated):
        return ("ended", e.vehicle, e.time, e.message, plant.measure(), plant.time)
    return ("err", type(e).__name__, str(e))


class IsolatedPlant(Plant):
    """A plant whose FMU lives in its own worker process (same API as an in-process plant)."""

    def __init__(self, fmu: Path, imap: InterfaceMap | None, *, name: str, **kwargs: Any) -> None:
        self.name = name
        self.fmu = Path(fmu)
        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(
            target=serve,
            args=(child, str(fmu), imap, dict(kwargs, name=name)),
            name=f"plant-{name}",
            daemon=True,
        )
        self._proc.start()
        child.close()
        self._closed = False
        msg = self._reply(START_TIMEOUT, "starting")
        self._measurement, self.time, self.output_names, self.input_names, self.pid = msg
        log.info("plant %s: %s in worker process %s", name, self.fmu.name, self.pid)

    def _reply(self, timeout: float, what: str) -> tuple:
        if not self._conn.poll(timeout):
            self._kill()
            raise PlantError(
                f"plant {self.name!r} ({self.fmu.name}): worker process did not answer within "
                f"{timeout:g} s while {what}"
            )
        try:
            msg = self._conn.recv()
        except EOFError as e:
            code = self._proc.exitcode
            self._kill()
            raise PlantError(
                f"plant {self.name!r} ({self.fmu.name}): worker process died while {what} (exit code {code})"
            ) from e
        if msg[0] == "ended":
            _, vehicle, t, message, self._measurement, self.time = msg
            raise PlantTerminated(vehicle, t, message)
        if msg[0] == "err":
            if what == "starting":
                self._kill()
            raise _ERRORS.get(msg[1], PlantError)(msg[2])
        return msg[1:]

    def measure(self) -> tuple[float, ...]:
        return self._measurement

    def step(self, t: float, h: float, command: Command, disturbance: Sequence[float]) -> None:
        if self._closed:
            raise PlantError(f"plant {self.name!r}: step after close")
        self._conn.send(("step", t, h, command.as_tuple(), tuple(disturbance)))
        self._measurement, self.time = self._reply(CALL_TIMEOUT, f"stepping at t = {t:g} s")

    def advance(
        self, t: float, h: float, inputs: Sequence[Any], inputs_end: Sequence[Any] | None = None
    ) -> None:
        if self._closed:
            raise PlantError(f"plant {self.name!r}: advance after close")
        end = tuple(inputs_end) if inputs_end is not None else None
        self._conn.send(("advance", t, h, tuple(inputs), end))
        self._measurement, self.time = self._reply(CALL_TIMEOUT, f"stepping at t = {t:g} s")

    def set_inputs(self, inputs: Sequence[float]) -> None:
        if self._closed:
            raise PlantError(f"plant {self.name!r}: set_inputs after close")
        self._conn.send(("set_inputs", tuple(inputs)))
        self._measurement, self.time = self._reply(CALL_TIMEOUT, f"setting inputs at t = {self.time:g} s")

    def check_parameter(self, name: str, value: float) -> None:
        if self._closed:
            raise PlantError(f"plant {self.name!r}: check_parameter after close")
        self._conn.send(("check_parameter", name, value))
        self._reply(CALL_TIMEOUT, f"checking parameter {name!r}")

    def set_parameter(self, name: str, value: float) -> None:
        if self._closed:
            raise PlantError(f"plant {self.name!r}: set_parameter after close")
        self._conn.send(("set_parameter", name, value))
        self._measurement, self.time = self._reply(CALL_TIMEOUT, f"setting {name!r} at t = {self.time:g} s")

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self._conn.send(("close",))
        except (BrokenPipeError, OSError):
            pass
        self._proc.join(10.0)
        self._kill()
        self._conn.close()

    def _kill(self) -> None:
        self._closed = True
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(5.0)
