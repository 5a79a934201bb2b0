"""The plant adapter (orchestrator/fmi/plant.py) on real FMUs, judged as the FMI cross-check does.

Test FMUs (tests/fixtures/plant_fixtures.py): Dahlquist, VanDerPol and InputIntegrator exported
from Modelica by rumoca (FMI 2.0 and 3.0), and the hybrid BouncingBall (state events) and Stair
(time events, a discrete Integer) in C from tests/fixtures/event_fmus. Our own: the reference AUV
FMUs (fmus/build.py), and the FMI 3.0 AUV rewritten to look like an MWORKS Sysplorer export. Every
result is compared with FMPy's own simulate_fmu.
"""

from __future__ import annotations

import itertools
import math
import os
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

from agents.messages import Command
from orchestrator.fmi.cosimulation import CoSimulationPlant
from orchestrator.fmi.inspection import inspect_fmu
from orchestrator.fmi.interface_map import InterfaceMapError
from orchestrator.fmi.loader import open_fmu, open_plant
from orchestrator.fmi.model_exchange import ModelExchangePlant
from orchestrator.fmi.plant import FMUStepError, PlantError, PlantNaNError
from tests.fixtures import plant_fixtures as _fx

auv_fmus = _fx.auv_fmus  # pytest fixture
auv_map = _fx.auv_map  # pytest fixture
mworks_fmu = _fx.mworks_fmu  # pytest fixture
model_fmus = _fx.model_fmus  # pytest fixture
rewrite_fmu = _fx.rewrite_fmu


# (model, stop time [s], communication step [s]); Stair terminates itself at t = 9 s
CROSS_CHECK = [
    ("BouncingBall", 3.0, 0.01),
    ("Dahlquist", 10.0, 0.1),
    ("Dahlquist-fmi3", 10.0, 0.1),
    ("Stair", 8.0, 0.2),
    ("VanDerPol", 20.0, 0.01),
    ("VanDerPol-fmi3", 20.0, 0.01),
]  # InputIntegrator (inputs): tests/test_fmu_cli.py, with inputs from a CSV


def run_raw(fmu: Path, stop: float, h: float, **kw) -> tuple[np.ndarray, object]:
    """Simulate an FMU through the adapter; a structured array like FMPy's result."""
    with open_fmu(fmu, step=h, **kw) as p:
        rows = [(p.time, *p.measure())]
        for k in range(round(stop / h)):
            p.advance(k * h, h, [])
            rows.append((p.time, *p.measure()))
        names = ("time", *p.output_names)
    return np.array(rows, dtype=[(n, float) for n in names]), p


@pytest.mark.parametrize("interface", ["cs", "me"])
@pytest.mark.parametrize(("model", "stop", "h"), CROSS_CHECK)
def test_model_fmus_match_fmpy(model_fmus, model, stop, h, interface):
    from fmpy import simulate_fmu
    from fmpy.util import validate_result

    res, plant = run_raw(model_fmus[model], stop, h, interface=interface)
    assert isinstance(plant, CoSimulationPlant if interface == "cs" else ModelExchangePlant)
    ref = simulate_fmu(
        model_fmus[model],
        fmi_type="CoSimulation" if interface == "cs" else "ModelExchange",
        stop_time=stop,
        output_interval=h,
    )
    assert res["time"][-1] == pytest.approx(stop)
    assert validate_result(res, ref) == 0.0  # the cross-check rule: no sample outside the band
    for name in res.dtype.names[1:]:
        np.testing.assert_allclose(res[name][-1], ref[name][-1], rtol=2e-3, atol=1e-3)


def bounce_times(h0: float = 1.0, g: float = 9.81, e: float = 0.7, n: int = 4) -> list[float]:
    """Exact impact times of the bouncing ball (drop from h0, restitution e)."""
    t = math.sqrt(2 * h0 / g)
    v = math.sqrt(2 * g * h0)
    out = [t]
    for _ in range(n - 1):
        v *= e
        t += 2 * v / g
        out.append(t)
    return out


def test_bouncing_ball_events_located_at_least_as_well_as_fmpy(model_fmus):
    from fmpy import simulate_fmu

    exact = bounce_times()
    _, cvode = run_raw(model_fmus["BouncingBall"], 2.0, 0.01, interface="me")
    _, rk4 = run_raw(model_fmus["BouncingBall"], 2.0, 0.01, interface="me", solver="rk4")
    ref = simulate_fmu(
        model_fmus["BouncingBall"],
        fmi_type="ModelExchange",
        stop_time=2.0,
        output_interval=0.01,
        record_events=True,
    )
    t = ref["time"]
    fmpy_events = sorted({float(a) for a, b in itertools.pairwise(t) if a == b})[:4]
    err_fmpy = max(abs(a - b) for a, b in zip(fmpy_events, exact, strict=True))
    err_cvode = max(abs(a - b) for a, b in zip(cvode.event_times[:4], exact, strict=True))
    err_rk4 = max(abs(a - b) for a, b in zip(rk4.event_times[:4], exact, strict=True))
    print(
        f"bounce-time error: FMPy {err_fmpy:.2e} s, adapter CVode {err_cvode:.2e} s, "
        f"RK4+bisection {err_rk4:.2e} s"
    )
    assert err_cvode <= err_fmpy + 1e-12
    assert err_rk4 < 1e-9


@pytest.mark.parametrize("model", ["VanDerPol", "VanDerPol-fmi3"])
def test_van_der_pol_at_least_as_accurate_as_fmpy(model_fmus, model):
    """The rumoca-exported Van der Pol oscillator (mu = 1) against scipy at rtol 1e-12."""
    from fmpy import simulate_fmu
    from scipy.integrate import solve_ivp

    exact = solve_ivp(
        lambda t, x: [x[1], (1 - x[0] ** 2) * x[1] - x[0]],
        (0.0, 20.0),
        [2.0, 0.0],
        rtol=1e-12,
        atol=1e-12,
        dense_output=True,
    ).sol

    def err(res) -> float:
        ref = exact(res["time"])
        return max(float(np.abs(res["x0"] - ref[0]).max()), float(np.abs(res["x1"] - ref[1]).max()))

    ours = err(run_raw(model_fmus[model], 20.0, 0.01, interface="me")[0])
    ref = simulate_fmu(model_fmus[model], fmi_type="ModelExchange", stop_time=20.0, output_interval=0.01)
    fmpy = err(ref)
    cs = err(run_raw(model_fmus[model], 20.0, 0.01, interface="cs")[0])
    print(f"{model}: max error vs scipy: FMPy ME {fmpy:.1e}, adapter ME (CVode) {ours:.1e}, CS {cs:.1e}")
    assert ours <= fmpy
    assert cs < 1e-8  # the export's RK4, 10 substeps per 0.01 s


def test_stair_time_events_exact(model_fmus):
    res, plant = run_raw(model_fmus["Stair"], 5.1, 0.3, interface="me")  # 0.3 s: events fall inside steps
    assert plant.event_times == pytest.approx([1.0, 2.0, 3.0, 4.0, 5.0], abs=1e-12)
    assert list(res["counter"][[0, 3, 4, 7, -1]]) == [1, 1, 2, 3, 6]  # t = 0, 0.9, 1.2, 2.1, 5.1 s


def auv_run(fmu: Path, map_path: Path, n: int = 1000, **kw) -> tuple[tuple[float, ...], float]:
    """A closed-loop run (pitch/yaw PD on the sampled state); returns final state and us/step."""
    with open_plant(fmu, map_path, name="auv1", step=0.01, initial_state={"u": 1.0}, **kw) as p:
        t0 = time.perf_counter()
        for k in range(n):
            m = p.measure()
            p.step(
                k * 0.01,
                0.01,
                Command(20.0, -5.0 * m[3] - 2.0 * m[8], 0.4 - 3.0 * m[9]),
                (0.5 * math.sin(0.01 * k), 0.0, 0.0, 0.0, 0.0),
            )
        return p.measure(), (time.perf_counter() - t0) / n * 1e6


def test_auv_cs_me_and_versions_agree(auv_fmus, auv_map):
    results = {}
    for name, fmu in auv_fmus.items():
        for iface in ("cs", "me"):
            results[name, iface], us = auv_run(fmu, auv_map, interface=iface)
            print(f"{name} {iface}: {us:.1f} us/step")
    a = results["auv5dof-fmi2", "cs"]
    assert a[0] > 10.0  # the vehicle moved: 10 s at about 1.5 m/s
    assert results["auv5dof-fmi3", "cs"] == pytest.approx(a, abs=1e-12)  # same equations, same RK4
    for name in auv_fmus:
        # CVode restarts at every input jump (each step), so its local error (rtol 1e-8) accumulates
        assert results[name, "me"] == pytest.approx(a, abs=1e-4)
    rk4, _ = auv_run(auv_fmus["auv5dof-fmi2"], auv_map, interface="me", solver="rk4", solver_step=0.01)
    assert rk4 == pytest.approx(a, abs=1e-9)  # the same RK4 as the CS FMU's internal one


def test_cs_step_cost_under_100_us(auv_fmus, auv_map):
    best = min(auv_run(auv_fmus["auv5dof-fmi2"], auv_map, n=2000, interface="cs")[1] for _ in range(3))
    print(f"CS plant step through the adapter: {best:.1f} us")
    assert best < 100.0


def test_initial_state_parameters_and_disturbances(auv_fmus, auv_map):
    fmu = auv_fmus["auv5dof-fmi2"]
    with open_plant(
        fmu,
        auv_map,
        name="v",
        step=0.01,
        initial_state={"x": 3.0, "psi": 0.5, "u": 1.2},
        parameters={"mass": 35.0},
    ) as p:
        m = p.measure()
        assert (m[0], m[4], m[5]) == (3.0, 0.5, 1.2)
        p.step(0.0, 0.01, Command(), (0.0,) * 5)
        assert p.measure()[0] > 3.0
        with pytest.raises(PlantError, match="disturbance has 4 values"):
            p.step(0.01, 0.01, Command(), (0.0,) * 4)
    with pytest.raises(PlantError, match="not a canonical state"):
        open_plant(fmu, auv_map, name="v", step=0.01, initial_state={"speed": 1.0})
    with pytest.raises(PlantError, match="close matches"):
        open_plant(fmu, auv_map, name="v", step=0.01, parameters={"mas": 1.0})


def test_missing_disturbance_must_be_zero(auv_fmus, auv_map, tmp_path):
    text = auv_map.read_text(encoding="utf-8")
    text = text.replace('tau_d2 = { variable = "tau_d2" }\n', "").replace(
        "missing = []", 'missing = ["tau_d2"]'
    )
    mp = tmp_path / "no_d2.map.toml"
    mp.write_text(text, encoding="utf-8")
    with open_plant(auv_fmus["auv5dof-fmi2"], mp, name="v", step=0.01) as p:
        p.step(0.0, 0.01, Command(), (1.0, 0.0, 0.0, 0.0, 0.0))
        with pytest.raises(PlantError, match=r"tau_d2 = 0\.5 .*declares it missing"):
            p.step(0.01, 0.01, Command(), (0.0, 0.5, 0.0, 0.0, 0.0))


# ------------------------------------------------------------------ MWORKS emulation: flags acted on


def test_mworks_fixed_internal_step_runs_with_a_warning_or_strict_refuses(mworks_fmu, caplog):
    """fixedInternalStepSize is information for the importer (FMI 3.0): a step that is not a multiple
    runs, as in fmusim and FMPy, with one warning; strict_fmi keeps the refusal. The constant step
    that canHandleVariableCommunicationStepSize=false asks for stays enforced."""
    from fmpy import simulate_fmu
    from fmpy.util import validate_result

    fmu, mp = mworks_fmu
    info = inspect_fmu(fmu)
    assert info.flags["cs"]["fixedInternalStepSize"] == 0.002
    assert info.flags["cs"]["canHandleVariableCommunicationStepSize"] is False
    assert not info.has_sources
    with pytest.raises(PlantError, match=r"0\.003 s is not a multiple of .*fixedInternalStepSize 0\.002"):
        open_plant(fmu, mp, name="mw", step=0.003, interface="cs", isolate=False, strict_fmi=True)
    caplog.clear()
    with caplog.at_level("WARNING", logger="orchestrator.fmi.in_process"):
        for _ in range(2):  # one warning per FMU and step, however often it is opened
            res, _ = run_raw(
                fmu, 1.4, 0.0035, interface="cs", isolate=False, outputs=list(MWORKS_STATES), inputs=[]
            )
    warnings = [r.getMessage() for r in caplog.records if "fixedInternalStepSize" in r.getMessage()]
    assert len(warnings) == 1, warnings
    assert "AUV5DOF_MWORKS.fmu" in warnings[0] and "it runs" in warnings[0] and "--strict" in warnings[0]
    ref = simulate_fmu(
        fmu, fmi_type="CoSimulation", stop_time=1.4, output_interval=0.0035, output=list(MWORKS_STATES)
    )
    assert validate_result(res, ref) == 0.0
    with open_plant(fmu, mp, name="mw", step=0.01, interface="cs", isolate=False, strict_fmi=True) as p:
        p.step(0.0, 0.01, Command(10.0), (0.0,) * 5)
        assert p.measure()[5] > 0.0
        with pytest.raises(PlantError, match="canHandleVariableCommunicationStepSize=false"):
            p.step(0.01, 0.005, Command(), (0.0,) * 5)


MWORKS_STATES = ("auv.body.x", "auv.body.theta", "auv.body.v[1]", "auv.body.omega[3]")


def test_needs_execution_tool_names_the_tool_when_instantiation_fails(auv_fmus, tmp_path):
    """needsExecutionTool=true: the FMU needs its tool on the machine and reaches it itself (pythonfmu's
    FMUs declare it: they need Python). It is opened; a failed instantiation names the tool."""

    def edit(root):
        root.set("generationTool", "ToolX 1.0")
        root.set("instantiationToken", "{not-this-binary}")  # the binary refuses to instantiate
        for tag in ("CoSimulation", "ModelExchange"):
            root.find(tag).set("needsExecutionTool", "true")

    fmu = rewrite_fmu(auv_fmus["auv5dof-fmi3"], tmp_path / "tool.fmu", edit_xml=edit)
    assert inspect_fmu(fmu).flags["cs"]["needsExecutionTool"] is True
    with pytest.raises(PlantError, match=r"instantiating .*needsExecutionTool=true: it needs ToolX 1\.0"):
        open_fmu(fmu, step=0.01, inputs=[])


@pytest.mark.multiprocess
def test_mworks_once_per_process_runs_isolated(mworks_fmu, auv_fmus, auv_map):
    from orchestrator.fmi.isolated import IsolatedPlant

    fmu, mp = mworks_fmu
    runs = {}
    for iface in ("cs", "me"):
        with (
            open_plant(fmu, mp, name="a", step=0.01, interface=iface) as a,
            open_plant(fmu, mp, name="b", step=0.01, interface=iface) as b,
        ):
            assert isinstance(a, IsolatedPlant) and isinstance(b, IsolatedPlant)
            assert len({a.pid, b.pid, os.getpid()}) == 3  # each instance in its own process
            for k in range(100):
                a.step(k * 0.01, 0.01, Command(20.0, 0.0, 0.3), (0.0,) * 5)
                b.step(k * 0.01, 0.01, Command(10.0, 0.0, -0.3), (0.0,) * 5)
            runs[iface] = (a.measure(), b.measure())
        with open_plant(auv_fmus["auv5dof-fmi3"], auv_map, name="c", step=0.01, interface=iface) as c:
            assert isinstance(c, CoSimulationPlant if iface == "cs" else ModelExchangePlant)
            for k in range(100):
                c.step(k * 0.01, 0.01, Command(20.0, 0.0, 0.3), (0.0,) * 5)
            assert runs[iface][0] == c.measure()  # bit-identical to the in-process plant
    assert runs["cs"][0] != runs["cs"][1]


@pytest.mark.multiprocess
def test_isolated_plant_reports_worker_errors(mworks_fmu):
    fmu, mp = mworks_fmu
    with pytest.raises(PlantError, match="not a multiple"):
        open_plant(fmu, mp, name="a", step=0.003, interface="cs", strict_fmi=True)
    with open_plant(fmu, mp, name="a", step=0.01, interface="cs") as p:
        with pytest.raises(PlantError, match=r"disturbance has 2 values"):
            p.step(0.0, 0.01, Command(), (0.0, 0.0))


# ------------------------------------------------------------------ clear errors


def test_error_missing_file(tmp_path):
    with pytest.raises(PlantError, match="FMU file not found"):
        inspect_fmu(tmp_path / "nope.fmu")


def test_error_not_a_zip(tmp_path):
    bad = tmp_path / "bad.fmu"
    bad.write_text("not an archive")
    with pytest.raises(PlantError, match="not a zip archive"):
        inspect_fmu(bad)


def test_error_malformed_model_description(model_fmus, tmp_path):
    src = model_fmus["Dahlquist"]
    dst = tmp_path / "broken.fmu"
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "modelDescription.xml":
                data = data[: len(data) // 2]
            zout.writestr(item.filename, data)
    with pytest.raises(PlantError, match=r"malformed modelDescription\.xml"):
        inspect_fmu(dst)


@pytest.mark.parametrize("ident", ["../../../../tmp/evil", "/tmp/evil", "Dahl quist", "3x", ""])
def test_a_model_identifier_that_is_not_a_c_identifier_is_refused(model_fmus, tmp_path, ident):
    """The modelIdentifier names the binary: a path in it would load a library from outside the FMU."""

    def edit(root):
        for tag in ("CoSimulation", "ModelExchange"):
            if root.find(tag) is not None:
                root.find(tag).set("modelIdentifier", ident)

    fmu = rewrite_fmu(model_fmus["Dahlquist"], tmp_path / "ident.fmu", edit_xml=edit)
    with pytest.raises(PlantError, match=r"modelIdentifier=.* is not a C identifier"):
        inspect_fmu(fmu)
    with pytest.raises(PlantError, match=r"is not a C identifier"):
        open_fmu(fmu, step=0.1)


def test_a_variable_of_no_fmi_causality_is_refused(model_fmus, tmp_path):
    def edit(root):
        root.find("ModelVariables")[1].set("causality", "bogus")

    fmu = rewrite_fmu(model_fmus["Dahlquist"], tmp_path / "c.fmu", edit_xml=edit)
    with pytest.raises(PlantError, match=r"has causality 'bogus'; valid in FMI 2\.0: calculatedParameter"):
        inspect_fmu(fmu)


def test_an_fmu_without_its_guid_is_refused_naming_the_attribute(model_fmus, auv_fmus, tmp_path):
    fmu2 = rewrite_fmu(model_fmus["Dahlquist"], tmp_path / "g2.fmu", edit_xml=lambda r: r.attrib.pop("guid"))
    with pytest.raises(PlantError, match=r"has no guid \(required in FMI 2\.0"):
        inspect_fmu(fmu2)
    fmu3 = rewrite_fmu(
        auv_fmus["auv5dof-fmi3"], tmp_path / "g3.fmu", edit_xml=lambda r: r.attrib.pop("instantiationToken")
    )
    with pytest.raises(PlantError, match=r"has no instantiationToken \(required in FMI 3\.0"):
        inspect_fmu(fmu3)


def test_a_member_that_cannot_be_unpacked_is_named(model_fmus, tmp_path):
    fmu = rewrite_fmu(model_fmus["Dahlquist"], tmp_path / "clash.fmu")
    with zipfile.ZipFile(fmu, "a") as z:  # a file, then a member under it as if it were a directory
        z.writestr("resources/up", b"a file")
        z.writestr("resources/up/x.txt", b"under a file")
    with pytest.raises(PlantError, match=r"clash\.fmu: its member 'resources/up/x\.txt' cannot be unpacked"):
        open_fmu(fmu, step=0.1)


def test_error_no_binary_lists_platforms(model_fmus, tmp_path):
    dst = rewrite_fmu(
        model_fmus["Dahlquist"],
        tmp_path / "win.fmu",
        drop=("sources/",),
        rename={"binaries/linux64/Dahlquist.so": "binaries/win64/Dahlquist.dll"},
    )
    with pytest.raises(
        PlantError, match=r"no binary for this platform \(linux64\); platforms present: \['win64'\]"
    ):
        open_fmu(dst, step=0.1)


def test_source_fmu_is_compiled(model_fmus, tmp_path):
    from fmpy import simulate_fmu
    from fmpy.util import validate_result

    src_only = rewrite_fmu(model_fmus["BouncingBall"], tmp_path / "src.fmu", drop=("binaries/",))
    info = inspect_fmu(src_only)
    assert info.platforms == () and info.has_sources
    res, _ = run_raw(src_only, 3.0, 0.01, interface="cs")
    ref = simulate_fmu(
        model_fmus["BouncingBall"], fmi_type="CoSimulation", stop_time=3.0, output_interval=0.01
    )
    assert validate_result(res, ref) == 0.0


def test_error_mapped_variable_absent_lists_close_matches(mworks_fmu, auv_map):
    fmu, _ = mworks_fmu  # hierarchical names, but the plain map
    with pytest.raises(
        InterfaceMapError, match=r"\[measurement\] x: variable 'x' does not exist.*auv\.body\.x"
    ):
        open_plant(fmu, auv_map, name="v", step=0.01)


def test_error_fmu_status_carries_log_lines(model_fmus):
    with open_fmu(model_fmus["Dahlquist"], step=0.1, interface="cs") as p:
        with pytest.raises(
            FMUStepError,
            match=r"(?s)doStep.*returned status 3 \(Error\).*FMU log"
            r".*currentCommunicationPoint = 5 s but the FMU is at t = 0 s",
        ):
            p.advance(5.0, 0.1, [])  # the FMU is at t = 0: it refuses and says why
    with pytest.raises(
        FMUStepError, match=r"(?s)initialisation failed.*maximum value for variable .counter. is 10"
    ):
        open_fmu(model_fmus["Stair"], step=0.1, parameters={"counter": 10})


def test_error_fmu_terminates(model_fmus):
    with open_fmu(model_fmus["Stair"], step=0.5, interface="cs") as p:
        with pytest.raises(PlantError, match="ended the simulation"):
            for k in range(30):
                p.advance(k * 0.5, 0.5, [])


def test_error_nan_names_vehicle_variable_time(model_fmus):
    """x' = 1e300 x overflows in the first step. Through the adapter's RK4 (ME) the inf reaches
    the output and the adapter names it; the exported CS refuses the step itself and says why."""
    fmu = model_fmus["Dahlquist"]
    with open_fmu(fmu, name="auv3", step=0.1, interface="me", solver="rk4", parameters={"k": -1e300}) as p:
        with pytest.raises(
            PlantNaNError, match=r"plant 'auv3'.*output x \(FMU variable 'x'\) is inf at t = 0\.1 s"
        ):
            for k in range(10):
                p.advance(k * 0.1, 0.1, [])
    with open_fmu(fmu, name="auv3", step=0.1, interface="cs", parameters={"k": -1e300}) as p:
        with pytest.raises(FMUStepError, match=r"(?s)plant 'auv3'.*state 0 \(x\) is not finite"):
            p.advance(0.0, 0.1, [])


def test_fmi1_flags_read_from_the_xml(tmp_path):
    """An FMI 1.0 CS modelDescription (BouncingBall, tests/fixtures/event_fmus) as MWORKS exports it:
    once-per-process and binaries for Windows only. FMPy reports the flag false; we read the XML."""
    from fmpy import read_model_description

    xml = (Path(__file__).parent / "fixtures" / "event_fmus" / "BouncingBall" / "FMI1CS.xml").read_text()
    xml = xml.replace(
        'canHandleEvents="true"/>', 'canHandleEvents="true" canBeInstantiatedOnlyOncePerProcess="true"/>'
    )
    fmu = tmp_path / "BouncingBall_fmi1.fmu"
    with zipfile.ZipFile(fmu, "w") as zf:
        zf.writestr("modelDescription.xml", xml)
        zf.writestr("binaries/win64/BouncingBall.dll", b"MZ")
    assert (
        read_model_description(str(fmu), validate=False).coSimulation.canBeInstantiatedOnlyOncePerProcess
        is False
    )
    info = inspect_fmu(fmu)
    assert (info.fmi_version, info.interfaces, info.platforms) == ("1.0", ("cs",), ("win64",))
    assert info.only_once_per_process("cs")
    assert info.flags["cs"]["canHandleVariableCommunicationStepSize"] is True
    with pytest.raises(
        PlantError, match=r"no binary for this platform \(linux64\); platforms present: \['win64'\]"
    ):
        open_fmu(fmu, step=0.01, isolate=False)
