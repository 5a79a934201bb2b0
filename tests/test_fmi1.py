"""FMI 1.0 through the plant adapter: our own FMI 1.0 ME and CS FMUs (tests/fixtures/fmi1).

Dahlquist x' = -k x (closed form x0 exp(-k t)) and a BouncingBall with a state event (closed form
between bounces), each as two FMI 1.0 archives (ME, CS), stepped by FMPy and by
orchestrator.fmi.loader.open_fmu; once-per-process isolation and the FMU's log on a doStep error.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest

from orchestrator.fmi.inspection import inspect_fmu
from orchestrator.fmi.loader import open_fmu
from orchestrator.fmi.plant import FMUStepError
from tests.fixtures.fmi1.build import build_fmi1_fmu

H = 0.1  # communication step [s]
T_END = 2.0  # [s]
G, E, H0 = 9.81, 0.7, 1.0  # BouncingBall: gravity [m/s2], restitution [1], initial height [m]


@pytest.fixture(scope="session")
def fmi1_fmus(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """'<model>-<me|cs>' -> FMI 1.0 FMU, plus 'Dahlquist-cs-once' (canBeInstantiatedOnlyOncePerProcess)."""
    out = tmp_path_factory.mktemp("fmi1_fmus")
    fmus = {
        f"{m}-{i}": build_fmi1_fmu(m, i, out) for m in ("Dahlquist", "BouncingBall") for i in ("me", "cs")
    }
    fmus["Dahlquist-cs-once"] = build_fmi1_fmu("Dahlquist", "cs", out, once_per_process=True)
    return fmus


def ball(t: float) -> tuple[float, float]:
    """Closed-form (h [m], v [m/s]) of the ball dropped from H0 at rest, valid up to its third bounce."""
    t1 = math.sqrt(2 * H0 / G)
    if t < t1:
        return H0 - G / 2 * t**2, -G * t
    v1 = E * G * t1  # rebound speed after the first bounce
    t2 = t1 + 2 * v1 / G
    if t < t2:
        return v1 * (t - t1) - G / 2 * (t - t1) ** 2, v1 - G * (t - t1)
    v2 = E * v1
    return v2 * (t - t2) - G / 2 * (t - t2) ** 2, v2 - G * (t - t2)


def run(plant, n: int) -> list[tuple[float, ...]]:
    rows = [(plant.time, *plant.measure())]
    for i in range(n):
        plant.advance(i * H, H, [])
        rows.append((plant.time, *plant.measure()))
    return rows


@pytest.mark.parametrize("key", ["Dahlquist-me", "Dahlquist-cs", "BouncingBall-me", "BouncingBall-cs"])
def test_fmpy_reads_and_simulates_fmi1(fmi1_fmus: dict[str, Path], key: str) -> None:
    import fmpy

    md = fmpy.read_model_description(str(fmi1_fmus[key]), validate=True)
    assert md.fmiVersion == "1.0"
    model, iface = key.split("-")
    assert (md.coSimulation is not None, md.modelExchange is not None) == (iface == "cs", iface == "me")
    assert (md.coSimulation or md.modelExchange).modelIdentifier == model
    res = fmpy.simulate_fmu(str(fmi1_fmus[key]), stop_time=T_END, output_interval=H)
    assert res["time"][-1] == pytest.approx(T_END)
    if model == "Dahlquist":
        np.testing.assert_allclose(res["x"], np.exp(-res["time"]), rtol=1e-5)
    else:
        i = int(np.argmin(abs(res["time"] - 0.8)))  # between the first and second bounce
        assert res["h"][i] == pytest.approx(ball(res["time"][i])[0], abs=1e-4)


@pytest.mark.parametrize(
    ("iface", "solver", "rtol"),
    [("cs", "cvode", 1e-10), ("me", "cvode", 1e-6), ("me", "rk4", 1e-10), ("me", "euler", 2e-3)],
)
def test_open_fmu_dahlquist_matches_closed_form(
    fmi1_fmus: dict[str, Path], iface: str, solver: str, rtol: float
) -> None:
    """CS: RK4 substeps of 1e-3 s inside the FMU; ME: the adapter's solver (euler: 1e-3 s steps,
    global error ~ k^2 t dt / 2 relative)."""
    k = 0.5
    with open_fmu(
        fmi1_fmus[f"Dahlquist-{iface}"], step=H, interface=iface, parameters={"k": k}, solver=solver
    ) as p:
        assert p.info.fmi_version == "1.0" and p.interface == iface
        assert type(p).__name__ == ("CoSimulationPlant" if iface == "cs" else "ModelExchangePlant")
        assert p.output_names == ("x",)
        rows = run(p, round(T_END / H))
    t = np.array([r[0] for r in rows])
    x = np.array([r[1] for r in rows])
    assert t[-1] == pytest.approx(T_END)
    np.testing.assert_allclose(x, np.exp(-k * t), rtol=rtol, atol=0)
    if solver == "euler":  # the method's global error, not a bug: ~ k^2 t dt / 2 relative
        assert 1 - x[-1] / math.exp(-k * T_END) == pytest.approx(k**2 * T_END * 1e-3 / 2, rel=0.1)


@pytest.mark.parametrize("iface", ["cs", "me"])
def test_open_fmu_bouncing_ball_state_event(fmi1_fmus: dict[str, Path], iface: str) -> None:
    t1 = math.sqrt(2 * H0 / G)
    with open_fmu(fmi1_fmus[f"BouncingBall-{iface}"], step=H, interface=iface) as p:
        assert p.output_names == ("h", "v")
        rows = run(p, 15)  # to t = 1.5 s: two bounces (t1 = 0.452 s, t2 = 1.084 s)
        if iface == "me":
            assert p.n_events >= 2
            assert p.event_times[0] == pytest.approx(t1, abs=1e-6)
    for t, h, v in rows:
        h_ref, v_ref = ball(t)
        assert h == pytest.approx(h_ref, abs=1e-5), t
        assert v == pytest.approx(v_ref, abs=1e-5), t
    assert min(h for _, h, _ in rows) >= -1e-9


@pytest.mark.parametrize("key", ["Dahlquist-me", "Dahlquist-cs", "BouncingBall-me", "BouncingBall-cs"])
def test_open_fmu_matches_fmpy_simulate(fmi1_fmus: dict[str, Path], key: str) -> None:
    import fmpy
    from fmpy.util import validate_result

    fmu = fmi1_fmus[key]
    ref = fmpy.simulate_fmu(str(fmu), stop_time=T_END, output_interval=H)
    with open_fmu(fmu, step=H) as p:
        rows = run(p, round(T_END / H))
        names = p.output_names
    res = np.array(rows, dtype=[("time", float)] + [(n, float) for n in names])
    assert set(names) <= set(ref.dtype.names)
    assert validate_result(res, ref) == 0


def test_once_per_process_flag_is_honoured(fmi1_fmus: dict[str, Path]) -> None:
    """FMPy misreports the FMI 1.0 flag; the adapter reads it from the XML (inspect_fmu)."""
    assert inspect_fmu(fmi1_fmus["Dahlquist-cs-once"]).only_once_per_process("cs") is True
    assert inspect_fmu(fmi1_fmus["Dahlquist-cs"]).only_once_per_process("cs") is False


@pytest.mark.multiprocess
def test_once_per_process_fmu_runs_isolated(fmi1_fmus: dict[str, Path]) -> None:
    from orchestrator.fmi.isolated import IsolatedPlant

    k = 0.5
    with open_fmu(fmi1_fmus["Dahlquist-cs-once"], step=H, parameters={"k": k}) as p:
        assert isinstance(p, IsolatedPlant)
        assert p.pid != os.getpid()
        rows = run(p, 10)
    for t, x in rows:
        assert x == pytest.approx(math.exp(-k * t), rel=1e-10)
    with open_fmu(fmi1_fmus["Dahlquist-cs"], step=H) as p:
        assert not isinstance(p, IsolatedPlant)


def test_dostep_error_carries_the_fmu_log(fmi1_fmus: dict[str, Path]) -> None:
    """An Error from <id>_fmiDoStep: the message carries the FMU's own (formatted) log line, routed
    to the instance that logged it (FMI 1.0: the logger's first argument is the instance)."""
    fmu = fmi1_fmus["Dahlquist-cs"]
    with open_fmu(fmu, step=H, name="a") as a, open_fmu(fmu, step=H, name="b") as b:
        a.advance(0.0, H, [])
        b.advance(0.0, H, [])
        with pytest.raises(FMUStepError) as err:
            b.advance(5.0, H, [])  # b is at t = 0.1 s: the slave rejects the communication point
        msg = str(err.value)
        assert "status 3 (Error)" in msg
        assert (
            "[ERROR] error: fmiDoStep: currentCommunicationPoint = 5 s, but the slave is at t = 0.1 s" in msg
        )
        assert "'b'" in msg
        assert not any("currentCommunicationPoint" in line for line in a.log_lines)
        a.advance(H, H, [])  # the other instance is unaffected
        assert a.measure()[0] == pytest.approx(math.exp(-2 * H), rel=1e-10)
