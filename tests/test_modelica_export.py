"""fmus/modelica_export.py: FMUs exported from Modelica by rumoca, run through the plant adapter.

rumoca 0.10.2 (PyPI) has no usable FMI target and its C target takes explicit ODEs only (no
events, no algebraic variables, no initial equations): the exporter says so clearly, and the models
it can export are checked against closed forms, FMPy and, for the AUV, the C FMU of fmus/auv5dof.
"""

from __future__ import annotations

import math
import re
import zipfile
from pathlib import Path

import numpy as np
import pytest

from agents.messages import Command
from fmus.build import AUV5DOF_DIR
from orchestrator.fmi.loader import open_fmu, open_plant

pytest.importorskip("rumoca")
from fmus.modelica_export import ModelicaExportError, export_modelica_fmu

MODELICA_DIR = Path(__file__).parent / "fixtures" / "modelica"
AUV_MO = MODELICA_DIR / "AUV5DOFExplicit.mo"
MODELICA_MAP = AUV5DOF_DIR / "modelica" / "modelica.map.toml"
T_END = 60.0  # [s]
H = 0.01  # communication step [s]


@pytest.fixture(scope="module")
def out_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("rumoca_fmus")


@pytest.mark.parametrize(
    ("mo", "model", "feature"),
    [
        (MODELICA_DIR / "BouncingBall.mo", "BouncingBall", "unsupported-feature:events"),
        (MODELICA_DIR / "Stair.mo", "Stair", "unsupported-feature:events"),
        (
            AUV5DOF_DIR / "modelica" / "AUV5DOF.mo",
            "AUV5DOF.AUV5DOF",
            "unsupported-feature:residual_equations",
        ),
    ],
)
def test_unsupported_models_are_refused_with_rumocas_reason(out_dir, mo, model, feature):
    reason = rf"{mo.name}: rumoca cannot export model '{model}'.*{feature}"
    with pytest.raises(ModelicaExportError, match=reason):
        export_modelica_fmu(mo, model, 2, out_dir)
    assert not (out_dir / f"{model.replace('.', '_')}-rumoca-fmi2.fmu").exists()


def test_bad_arguments_are_clear(out_dir, tmp_path):
    with pytest.raises(ModelicaExportError, match="fmi_version = 1 is not supported"):
        export_modelica_fmu(MODELICA_DIR / "Dahlquist.mo", "Dahlquist", 1, out_dir)
    with pytest.raises(ModelicaExportError, match="Modelica file not found"):
        export_modelica_fmu(tmp_path / "nope.mo", "Nope", 2, out_dir)
    with pytest.raises(ModelicaExportError, match="rumoca cannot export model 'Nope'"):
        export_modelica_fmu(MODELICA_DIR / "Dahlquist.mo", "Nope", 2, out_dir)


@pytest.mark.parametrize("fmi_version", [2, 3])
def test_export_is_a_valid_fmu_with_sources(out_dir, fmi_version):
    from fmpy import read_model_description
    from fmpy.validation import validate_fmu

    fmu = export_modelica_fmu(MODELICA_DIR / "VanDerPol.mo", "VanDerPol", fmi_version, out_dir)
    assert fmu.name == f"VanDerPol-rumoca-fmi{fmi_version}.fmu"
    assert validate_fmu(str(fmu)) == []
    md = read_model_description(str(fmu))
    assert md.fmiVersion == f"{fmi_version}.0" and md.generationTool.startswith("rumoca 0.")
    assert md.modelExchange is not None and md.coSimulation is not None
    var = {v.name: v for v in md.modelVariables}
    assert (var["x0"].causality, float(var["x0"].start)) == ("output", 2.0)
    assert (var["mu"].causality, float(var["mu"].start)) == ("parameter", 1.0)
    with zipfile.ZipFile(fmu) as zf:
        names = zf.namelist()
    assert "sources/VanDerPol_ode.c" in names and "sources/model.c" in names  # rumoca's C + glue


def test_export_is_cached_by_source(out_dir, tmp_path):
    mo = tmp_path / "Dahlquist.mo"
    mo.write_text((MODELICA_DIR / "Dahlquist.mo").read_text(encoding="utf-8"), encoding="utf-8")
    first = export_modelica_fmu(mo, "Dahlquist", 2, tmp_path)
    stamp = first.stat().st_mtime_ns
    assert export_modelica_fmu(mo, "Dahlquist", 2, tmp_path).stat().st_mtime_ns == stamp  # not rebuilt
    mo.write_text(mo.read_text(encoding="utf-8").replace("k = 1", "k = 3"), encoding="utf-8")
    second = export_modelica_fmu(mo, "Dahlquist", 2, tmp_path)
    with open_fmu(second, step=0.1, interface="cs") as p:
        for k in range(10):
            p.advance(k * 0.1, 0.1, [])
        assert p.measure()[0] == pytest.approx(math.exp(-3.0), rel=1e-6)  # the edited k = 3


@pytest.mark.parametrize("fmi_version", [2, 3])
@pytest.mark.parametrize("interface", ["cs", "me"])
def test_dahlquist_matches_the_closed_form(out_dir, fmi_version, interface):
    fmu = export_modelica_fmu(MODELICA_DIR / "Dahlquist.mo", "Dahlquist", fmi_version, out_dir)
    with open_fmu(fmu, step=0.1, interface=interface, parameters={"k": 0.5}) as p:
        for k in range(100):
            p.advance(k * 0.1, 0.1, [])
            # CS: 10 RK4 substeps per step (error ~1e-11); ME: the adapter's CVode (rtol 1e-8)
            rel = 1e-10 if interface == "cs" else 1e-6
            assert p.measure()[0] == pytest.approx(math.exp(-0.5 * (k + 1) * 0.1), rel=rel)


# ------------------------------------------------------------------ the AUV: rumoca export vs C FMU


def map_without_initial(tmp_path: Path) -> Path:
    """modelica.map.toml without [initial]: rumoca's export has no eta0/nu0 parameters (its C
    target takes no initial equations); its states take their start values directly."""
    text = MODELICA_MAP.read_text(encoding="utf-8")
    text, n = re.subn(r"(?ms)^\[initial\].*?(?=^\[)", "", text)
    assert n == 1
    path = tmp_path / "rumoca.map.toml"
    path.write_text(text, encoding="utf-8")
    return path


def closed_loop(fmu: Path, map_path: Path, interface: str) -> np.ndarray:
    """60 s of the AUV with held inputs: pitch/yaw PD closed on the sampled state, a surge force
    and disturbances as functions of time; returns the canonical measurement at every step."""
    rows = []
    with open_plant(
        fmu,
        map_path,
        name="auv1",
        step=H,
        interface=interface,
        initial_state={"u": 1.0, "z": 1.0},
        parameters={"mass": 35.0},
    ) as p:
        for k in range(round(T_END / H)):
            t = k * H
            m = p.measure()
            tau = Command(
                20.0 + 5.0 * math.sin(0.3 * t),
                40.0 * (0.1 * math.sin(0.2 * t) - m[3]) - 10.0 * m[8],
                20.0 * (0.5 * math.sin(0.1 * t) - m[4]) - 10.0 * m[9],
            )
            tau_d = (
                2 * math.sin(0.5 * t),
                3 * math.cos(0.4 * t),
                1.5 * math.sin(0.7 * t),
                0.5 * math.sin(0.6 * t),
                0.4 * math.cos(0.5 * t),
            )
            p.step(t, H, tau, tau_d)
            rows.append(p.measure())
    return np.array(rows)


@pytest.mark.parametrize(("fmi_version", "interface"), [(2, "cs"), (3, "cs"), (2, "me")])
def test_auv_export_matches_the_c_fmu(out_dir, tmp_path, auv_fmu2, fmi_version, interface):
    """AUV5DOFExplicit.mo exported by rumoca, loaded with the Modelica names (eta[1], nu[4], tau[2],
    ...), against the C FMU over 60 s with the same held inputs (to 1e-4)."""
    from fmus.build import builtin_map

    fmu = export_modelica_fmu(AUV_MO, "AUV5DOFExplicit", fmi_version, out_dir)
    y_mo = closed_loop(fmu, map_without_initial(tmp_path), interface)
    y_c = closed_loop(auv_fmu2, builtin_map("auv5dof-fmi2"), interface)
    err = np.abs(y_mo - y_c).max(axis=0)
    print(
        f"FMI {fmi_version}.0 {interface}: max |rumoca export - C FMU| = {err.max():.3e} "
        f"(per state {np.array2string(err, precision=2)})"
    )
    assert y_c[-1, 0] > 30.0 and abs(y_c[:, 4]).max() > 0.2  # it went forward and turned
    assert err.max() < 1e-4
