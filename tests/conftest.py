"""Shared pytest fixtures.

The reference plant FMUs are built once per test session into a temporary directory (never the
user's cache, never the source tree), from the sources in the working tree.
"""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def fmu_build_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A per-session output directory for FMUs built by the tests."""
    return tmp_path_factory.mktemp("fmus")


@pytest.fixture(scope="session")
def auv_fmu2(fmu_build_dir: Path) -> Path:
    """The reference 5-DOF AUV, FMI 2.0 (ME + CS), built from fmus/auv5dof."""
    from fmus.build import ensure_built

    return ensure_built("auv5dof-fmi2", fmu_build_dir)


@pytest.fixture(scope="session")
def auv_fmu3(fmu_build_dir: Path) -> Path:
    """The reference 5-DOF AUV, FMI 3.0 (ME + CS), built from fmus/auv5dof."""
    from fmus.build import ensure_built

    return ensure_built("auv5dof-fmi3", fmu_build_dir)


@pytest.fixture(scope="session", params=[2, 3], ids=["fmi2", "fmi3"])
def auv_fmu(request: pytest.FixtureRequest, auv_fmu2: Path, auv_fmu3: Path) -> Path:
    """The reference AUV FMU, once per FMI version."""
    return auv_fmu2 if request.param == 2 else auv_fmu3


STATE_NAMES = ("x", "y", "z", "theta", "psi", "u", "v", "w", "q", "r")
INPUT_NAMES = ("tau_u", "tau_q", "tau_r", "tau_d1", "tau_d2", "tau_d3", "tau_d4", "tau_d5")


class AUVFmu:
    """A thin FMPy low-level driver of the reference AUV FMU (FMI 2.0 or 3.0, CS or ME), for tests.

    ``start``: start values by variable name, set before initialization (e.g. ``{"u0": 1.0}``).
    """

    def __init__(self, path: Path, interface: str = "cs", start: dict[str, float] | None = None) -> None:
        import ctypes

        import numpy as np
        from fmpy import extract, read_model_description

        self._np, self._ctypes = np, ctypes
        self.md = read_model_description(str(path))
        self.fmi3 = self.md.fmiVersion.startswith("3")
        self.interface = interface
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.types = {v.name: v.type for v in self.md.modelVariables}
        self._unzip = extract(str(path))
        self.failed = 0  # the worst status an FMI call returned (3 Error, 4 Fatal)
        kind = self.md.coSimulation if interface == "cs" else self.md.modelExchange
        kwargs = dict(
            guid=self.md.guid,
            unzipDirectory=self._unzip,
            modelIdentifier=kind.modelIdentifier,
            instanceName=f"auv-{interface}",
        )
        if self.fmi3:
            from fmpy.fmi3 import FMU3Model, FMU3Slave

            self.fmu = (FMU3Slave if interface == "cs" else FMU3Model)(**kwargs)
        else:
            from fmpy.fmi2 import FMU2Model, FMU2Slave

            self.fmu = (FMU2Slave if interface == "cs" else FMU2Model)(**kwargs)
        self.fmu.instantiate()
        if self.fmi3:
            self.fmu.enterInitializationMode(startTime=0.0)
        else:
            self.fmu.setupExperiment(startTime=0.0)
            self.fmu.enterInitializationMode()
        for name, value in (start or {}).items():
            self.set(name, value)
        self.fmu.exitInitializationMode()
        if interface == "me":
            if self.fmi3:
                self.fmu.updateDiscreteStates()
            else:
                self.fmu.newDiscreteStates()
            self.fmu.enterContinuousTimeMode()
        self._state_vrs = [self.vr[n] for n in STATE_NAMES]
        self._input_vrs = [self.vr[n] for n in INPUT_NAMES]
        self._x = (ctypes.c_double * 10)()
        self._dx = (ctypes.c_double * 10)()

    def set(self, name: str, value: float) -> None:
        vr = [self.vr[name]]
        if self.types[name] in ("Integer", "Int32"):
            (self.fmu.setInt32 if self.fmi3 else self.fmu.setInteger)(vr, [int(value)])
        else:
            (self.fmu.setFloat64 if self.fmi3 else self.fmu.setReal)(vr, [float(value)])

    def get(self, names) -> list[float]:
        vrs = [self.vr[n] for n in names]
        return list(self.fmu.getFloat64(vrs) if self.fmi3 else self.fmu.getReal(vrs))

    def outputs(self):
        return self._np.array(self.get(STATE_NAMES))

    def set_inputs(self, tau, tau_d) -> None:
        values = [*map(float, tau), *map(float, tau_d)]
        (self.fmu.setFloat64 if self.fmi3 else self.fmu.setReal)(self._input_vrs, values)

    def do_step(self, t: float, h: float) -> None:
        try:
            self.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
        except Exception as e:
            self.failed = max(self.failed, getattr(e, "status", 3))
            raise

    def derivatives(self, t: float, x, tau, tau_d):
        """ME: d/dt of the 10 states at (t, x) with the given inputs."""
        self.fmu.setTime(t)
        for i, xi in enumerate(x):
            self._x[i] = xi
        self.fmu.setContinuousStates(self._x, 10)
        self.set_inputs(tau, tau_d)
        if self.fmi3:
            self.fmu.getContinuousStateDerivatives(self._dx, 10)
        else:
            self.fmu.getDerivatives(self._dx, 10)
        return self._np.array(self._dx[:])

    def close(self) -> None:
        import shutil

        if self.failed < 3:  # FMI 2.0/3.0: after Error only freeInstance (or reset) is allowed
            self.fmu.terminate()
        self.fmu.freeInstance()
        shutil.rmtree(self._unzip, ignore_errors=True)

    def __enter__(self) -> AUVFmu:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@pytest.fixture(scope="session")
def auv_driver() -> type[AUVFmu]:
    """The AUVFmu driver class (FMPy low-level API over the reference AUV FMU)."""
    return AUVFmu
