"""FMU log messages and the error-path lifecycle, across instances in ONE process (regressions).

FMPy formats the FMI 1.0/2.0 variadic log messages in a C proxy that calls one process-wide Python
callback. The plant adapter used to install its own per-plant callback there: once that plant was
gone the proxy pointed to a freed ctypes thunk, and the next message of any FMI 2.0 instance in
the process (here the reference AUV through FMPy's default callbacks) crashed the interpreter
(segfault), and while two plants were open the messages of both went to the one opened last.
"""

from __future__ import annotations

import gc
import math

import pytest

from orchestrator.fmi.loader import open_fmu
from orchestrator.fmi.plant import FMUStepError
from tests.fixtures import plant_fixtures as _fx

model_fmus = _fx.model_fmus  # pytest fixture


def _plant_error_scenario(model_fmus, version: int) -> None:
    """tests/test_plant.py::test_error_fmu_status_carries_log_lines (doStep Error, failed init)."""
    dahlquist = model_fmus["Dahlquist" if version == 2 else "Dahlquist-fmi3"]
    with open_fmu(dahlquist, step=0.1, interface="cs") as p:
        with pytest.raises(FMUStepError, match=r"currentCommunicationPoint = 5 s but the FMU is at t = 0 s"):
            p.advance(5.0, 0.1, [])
    with pytest.raises(FMUStepError, match=r"(?s)initialisation failed.*maximum value for variable"):
        open_fmu(model_fmus["Stair"], step=0.1, parameters={"counter": 10})


@pytest.mark.parametrize("version", [2, 3], ids=["fmi2", "fmi3"])
def test_plant_errors_then_auv_error_in_one_process(model_fmus, auv_fmu, auv_driver, version, capfd) -> None:
    """The two scenarios that crashed CI, back to back: closed failed plants, then an AUV (FMPy
    default callbacks) whose doStep fails and logs; the message reaches FMPy's default printer."""
    from fmpy.fmi1 import FMICallException

    _plant_error_scenario(model_fmus, version)
    gc.collect()  # the closed plants' callbacks are really gone
    with auv_driver(auv_fmu, "cs", {"theta0": math.pi / 2, "r0": 1e300}) as fmu:
        with pytest.raises(FMICallException):
            fmu.do_step(0.0, 0.01)
    assert "is not finite after the RK4 substep" in capfd.readouterr().out
    _plant_error_scenario(model_fmus, version)  # and the other way round


@pytest.mark.parametrize("model", ["Dahlquist", "Dahlquist-fmi3"])
def test_open_plants_keep_their_own_log_lines(model_fmus, model) -> None:
    """Two plants open at once: each FMU's messages go to its own plant, not the last one opened."""
    with open_fmu(model_fmus[model], name="a", step=0.1, interface="cs") as a:
        with open_fmu(model_fmus[model], name="b", step=0.1, interface="cs") as b:
            with pytest.raises(FMUStepError, match=r"(?s)plant 'a'.*FMU is at t = 0 s"):
                a.advance(5.0, 0.1, [])
            assert any("currentCommunicationPoint = 5 s" in line for line in a.log_lines)
            assert list(b.log_lines) == []
            b.advance(0.0, 0.1, [])  # b is unaffected
            with pytest.raises(FMUStepError, match=r"(?s)plant 'b'.*currentCommunicationPoint = 7 s"):
                b.advance(7.0, 0.1, [])
            assert not any("= 7 s" in line for line in a.log_lines)


@pytest.mark.parametrize("model", ["Dahlquist", "Dahlquist-fmi3"])
def test_no_terminate_after_error(model_fmus, model) -> None:
    """After doStep returned Error the adapter frees the instance without terminate (FMI 2.0/3.0:
    from Error only freeInstance or reset); the FMU plumbing refuses terminate there and says so."""
    p = open_fmu(model_fmus[model], step=0.1, interface="cs")
    with pytest.raises(FMUStepError):
        p.advance(5.0, 0.1, [])
    n = len(p.log_lines)
    p.close()
    assert n >= 1
    assert not any("Terminate" in line for line in p.log_lines), list(p.log_lines)


@pytest.mark.parametrize("version", [2, 3], ids=["fmi2", "fmi3"])
def test_plumbing_refuses_terminate_after_error(auv_fmu2, auv_fmu3, version, capfd) -> None:
    """The FMU side of the same rule, seen through FMPy: terminate after a failed doStep is Error."""
    from fmpy import extract, read_model_description
    from fmpy.fmi1 import FMICallException

    path = auv_fmu2 if version == 2 else auv_fmu3
    md = read_model_description(str(path))
    unzip = extract(str(path))
    lines: list[bytes] = []
    if version == 2:
        from fmpy.fmi2 import FMU2Slave

        fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier)
        fmu.instantiate()
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
    else:
        from fmpy.fmi3 import FMU3Slave

        fmu = FMU3Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier)
        fmu.instantiate(logMessage=lambda env, status, cat, msg: lines.append(msg))
        fmu.enterInitializationMode(startTime=0.0)
    fmu.exitInitializationMode()
    with pytest.raises(FMICallException):
        fmu.doStep(currentCommunicationPoint=3.0, communicationStepSize=0.1)  # the FMU is at t = 0
    with pytest.raises(FMICallException, match="Terminate failed with status 3"):
        fmu.terminate()
    fmu.freeInstance()
    said = capfd.readouterr().out if version == 2 else b"\n".join(lines).decode()  # FMPy prints FMI 2
    assert f"fmi{version}Terminate may not be called after" in said, said
