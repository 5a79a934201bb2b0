"""The plant API: what the master steps, whatever runs behind it, and the errors a plant raises.

A :class:`Plant` is one vehicle's plant with canonical measurements out and canonical commands and
disturbances in; the adapters (cosimulation.py, model_exchange.py, on the shared base of
fmu_plant.py) and the worker-process plant (isolated.py) implement it, and loader.py opens one.
Failures raise :class:`PlantError` (or a subclass) whose message names the file or variable, the
bad value and what would be valid.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from agents.messages import Command


class PlantError(RuntimeError):
    """An FMU that cannot be loaded or stepped; the message says which file/variable and why."""


class FMUStepError(PlantError):
    """An FMU returned an error status (the message carries the FMU's last log lines)."""


class PlantTerminated(PlantError):  # noqa: N818 (a valid end of the simulation, not an error)
    """The FMU ended the simulation itself (FMI 2.0 CS: doStep Discard with fmi2Terminated; FMI 3.0:
    terminateSimulation; ME: at an event): a valid end, not a failure. ``vehicle`` and ``time`` [s]:
    the plant and the instant it ended; the plant's ``time`` and ``measure()`` are then those of
    that instant, and only ``close()`` may follow."""

    def __init__(self, vehicle: str, time: float, message: str) -> None:
        super().__init__(message)
        self.vehicle = vehicle
        self.time = time
        self.message = message

    def __reduce__(self) -> tuple:
        return (type(self), (self.vehicle, self.time, self.message))


class PlantNaNError(PlantError):
    """A plant output is NaN or infinite (the message names vehicle, variable and time)."""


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

    def advance(
        self, t: float, h: float, inputs: Sequence[Any], inputs_end: Sequence[Any] | None = None
    ) -> None:
        """Advance from t to t + h [s] with ``inputs`` (``input_names`` order: numbers, or text for a
        String input) held over the step; with ``inputs_end`` (the inputs at t + h) and a plant opened
        with ``input_interpolation="linear"``, a Model Exchange FMU's continuous inputs are
        interpolated linearly over the step instead (Co-Simulation takes the inputs at t)."""
        raise NotImplementedError

    def set_inputs(self, inputs: Sequence[float]) -> None:
        """Set ``inputs`` (``input_names`` order) at ``self.time`` without stepping; ``measure()`` then
        gives the outputs for them (direct feed-through). A system's master uses it at the start."""
        raise PlantError(f"plant {self.name!r} ({type(self).__name__}): cannot set inputs between steps")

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
