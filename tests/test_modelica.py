"""fmus/auv5dof/modelica/AUV5DOF.mo: rumoca compiles and simulates it, and it matches the C FMU.

rumoca has no time-varying inputs, so the wrapper model AUV5DOF.AUV5DOFTest drives the inputs with
equations (functions of time, and a pitch and yaw PD on the continuous state). The C FMU is driven
by the same functions through its Model Exchange interface (no sample-and-hold on either side).
"""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest

from fmus.build import AUV5DOF_DIR
from tests.auv_reference import AUVParams
from tests.conftest import STATE_NAMES

rumoca = pytest.importorskip("rumoca")

MODELICA_DIR = AUV5DOF_DIR / "modelica"
MO_FILE = MODELICA_DIR / "AUV5DOF.mo"
T_END = 60.0  # [s]

# AUV5DOF.AUV5DOFTest, written again in Python: initial state, inputs and PD gains
ETA0, NU0 = (0.0, 0.0, 1.0, 0.0, 0.0), (0.5, 0.0, 0.0, 0.0, 0.0)


def wrapper_inputs(t: float, s: np.ndarray) -> tuple[list[float], list[float]]:
    theta_ref, psi_ref = 0.1 * math.sin(0.2 * t), 0.5 * math.sin(0.1 * t)
    tau = [20 + 5 * math.sin(0.3 * t), 40 * (theta_ref - s[3]) - 10 * s[8], 20 * (psi_ref - s[4]) - 10 * s[9]]
    tau_d = [
        2 * math.sin(0.5 * t),
        3 * math.cos(0.4 * t),
        1.5 * math.sin(0.7 * t),
        0.5 * math.sin(0.6 * t),
        0.4 * math.cos(0.5 * t),
    ]
    return tau, tau_d


def simulate_rumoca(params: dict[str, float] | None = None) -> tuple[np.ndarray, np.ndarray]:
    model = rumoca.Session().load(str(MO_FILE), model="AUV5DOF.AUV5DOFTest")
    if params:
        model = model.with_params(**params)
    result = model.simulate(t=(0.0, T_END), dt=0.1, config=rumoca.SimConfig(rtol=1e-9, atol=1e-10))
    names = [f"auv.eta[{i}]" for i in range(1, 6)] + [f"auv.nu[{i}]" for i in range(1, 6)]
    t = np.asarray(result.time)
    y = np.column_stack([np.asarray(result[n]) for n in names])
    return t, y


def simulate_c_me(driver, fmu: Path, t_eval: np.ndarray, start: dict[str, float]) -> np.ndarray:
    from scipy.integrate import solve_ivp

    init = {f"{n}0": v for n, v in zip(STATE_NAMES, ETA0 + NU0, strict=True)}
    with driver(fmu, "me", {**init, **start}) as me:

        def rhs(t: float, s: np.ndarray) -> np.ndarray:
            return me.derivatives(t, s, *wrapper_inputs(t, s))

        sol = solve_ivp(
            rhs, (0.0, T_END), me.outputs(), method="DOP853", t_eval=t_eval, rtol=1e-10, atol=1e-12
        )
    assert sol.success, sol.message
    return sol.y.T


@pytest.mark.parametrize("BG_z", [0.0, 0.05])
def test_modelica_matches_the_c_fmu(auv_driver, auv_fmu2, BG_z: float) -> None:
    t, y_mo = simulate_rumoca({"auv.BG_z": BG_z} if BG_z else None)
    assert t[0] == 0.0 and t[-1] == pytest.approx(T_END)
    y_c = simulate_c_me(auv_driver, auv_fmu2, t, {"BG_z": BG_z})
    err = np.abs(y_mo - y_c).max(axis=0)
    print(f"BG_z = {BG_z}: max |rumoca - C FMU| per state:", dict(zip(STATE_NAMES, err, strict=True)))
    assert y_c[-1, 0] > 30.0  # it went forward
    assert err.max() < 1e-4


def test_modelica_parameters_are_appendix_a() -> None:
    model = rumoca.Session().load(str(MO_FILE), model="AUV5DOF.AUV5DOF")
    values = {p.name: p.value for p in model.parameters}
    for f in dataclasses.fields(AUVParams):
        if f.name != "g4":
            assert values[f.name] == pytest.approx(getattr(AUVParams(), f.name), abs=0.0), f.name
    assert values["BG_z"] == 0.0


def test_modelica_map_names_exist_in_the_model() -> None:
    """Every variable of modelica.map.toml is an element of the exported class AUV5DOF.AUV5DOF."""
    model = rumoca.Session().load(str(MO_FILE), model="AUV5DOF.AUV5DOF")
    dims = {v.name: v.dims for v in [*model.inputs, *model.states, *model.parameters]}
    data = tomllib.loads((MODELICA_DIR / "modelica.map.toml").read_text())
    bindings = [
        b
        for sec in ("measurement", "command", "disturbance", "initial", "parameters")
        for key, b in data[sec].items()
        if key != "missing"
    ]
    assert len(bindings) == 10 + 3 + 5 + 10 + 3
    for b in bindings:
        m = re.fullmatch(r"(\w+)(?:\[(\d+)\])?", b["variable"])
        assert m, b
        name, index = m.group(1), m.group(2)
        assert name in dims, b
        if index is not None:
            assert list(dims[name]) and 1 <= int(index) <= dims[name][0], b


def test_export_script_builds_the_model_of_the_map() -> None:
    mos = (MODELICA_DIR / "export_openmodelica.mos").read_text()
    assert re.search(r'loadFile\(".*AUV5DOF\.mo"\)', mos)
    call = r'buildModelFMU\(\s*AUV5DOF\.AUV5DOF\s*,\s*version\s*=\s*"2\.0"\s*,\s*fmuType\s*=\s*"me_cs"'
    assert re.search(call, mos)
