"""The compiled tracker (agents/kernels.py) against the reference parts (agents/kinematics.py,
observers.py, controllers.py, fractional.py): bit-identical commands and diagnostics over closed-loop
runs of case 1 with the reference plant, for the four shipped methods and the switches the kernel
covers; the configurations it does not cover run on the reference."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from agents.messages import Measurement
from agents.tracking import KERNEL_ENV, make_tracker
from agents.trajectory import make_trajectory
from tests.auv_reference import AUVParams, rk4_step
from tests.test_tracking import CASE1_INITIAL, CASE1_TRAJECTORY, METHODS, case1_disturbance

ROOT = Path(__file__).resolve().parents[1]


def run_both(config: dict, steps: int) -> tuple[int, list, list]:
    """Both kernels on the same closed loop (the reference's command drives the plant): the number of
    steps compared and, per kernel, every step's (command, diagnostics)."""
    trackers = [make_tracker(config, 0.01, kernel=k) for k in ("reference", "compiled")]
    assert [t.kernel for t in trackers] == ["reference", "compiled"]
    traj = make_trajectory(CASE1_TRAJECTORY)
    s = np.array(CASE1_INITIAL, dtype=float)
    out: list[list] = [[], []]
    for k in range(steps):
        t = k * 0.01
        ref, m = traj.reference(t), Measurement.from_sequence(s)
        for tracker, rows in zip(trackers, out, strict=True):
            cmd = tracker.step(t, ref, m)
            rows.append((tuple(cmd), tracker.diagnostics()))
        s = rk4_step(s, out[0][-1][0], case1_disturbance(t), 0.01, AUVParams())
    return steps, out[0], out[1]


def first_difference(ref: list, comp: list):
    for k, (a, b) in enumerate(zip(ref, comp, strict=True)):
        if a != b:
            return k, a, b
    return None


@pytest.mark.parametrize("method", METHODS)
def test_the_compiled_tracker_is_bit_identical_on_every_shipped_method(method):
    _, ref, comp = run_both({"method": method}, 3_000)
    assert first_difference(ref, comp) is None
    assert all(type(x) is float for x in (*comp[-1][0], *comp[-1][1]))


@pytest.mark.slow
@pytest.mark.parametrize("method", METHODS)
def test_the_compiled_tracker_is_bit_identical_over_the_whole_case_1(method):
    # 200 s of case 1: past the disturbance switch at 100 s, the operators' memory 20,000 samples long
    _, ref, comp = run_both({"method": method}, 20_000)
    assert first_difference(ref, comp) is None
    assert all(type(x) is float for x in (*comp[-1][0], *comp[-1][1]))
    assert np.all(np.isfinite(np.array([r[0] for r in comp])))


VARIANTS = {
    "compensation off": {"method": "fosmo-fotsmc", "compensation": False},
    "freeze memory, saturated rule": {
        "method": "fosmo-fotsmc",
        "overrides": {"controller": {"freeze_memory": True, "anti_windup": "saturated"}},
        "limits": {"tau_u": 20.0, "tau_q": 5.0, "tau_r": 5.0},
    },
    "freeze memory, continuous rule, tight limits": {
        "method": "eso-fotsmc",
        "overrides": {"controller": {"freeze_memory": True}},
        "limits": {"tau_u": 20.0, "tau_q": 5.0, "tau_r": 5.0},
    },
    "no anti-windup, smc": {
        "method": "smo-smc",
        "overrides": {"controller": {"anti_windup": "none"}},
        "limits": {"tau_u": 30.0, "tau_q": 8.0, "tau_r": 8.0},
    },
    "tsmc saturated": {
        "method": "fosmo-tsmc",
        "overrides": {"controller": {"anti_windup": "saturated"}},
        "limits": {"tau_u": 30.0, "tau_q": 8.0, "tau_r": 8.0},
    },
    "no sideslip, no filter, o_z = o": {
        "method": "fosmo-fotsmc",
        "overrides": {"kinematics": {"sideslip_compensation": False, "command_filter": 0.0, "o_z": 0.0}},
    },
    "another nominal model": {"method": "fosmo-fotsmc", "nominal_model": {"M": 40.0, "g4": 0.5}},
}


@pytest.mark.parametrize("name", VARIANTS)
def test_the_compiled_tracker_is_bit_identical_on_every_switch(name):
    _, ref, comp = run_both(VARIANTS[name], 3_000)
    assert first_difference(ref, comp) is None


def test_reset_restarts_the_compiled_tracker_bit_identically():
    tracker = make_tracker({"method": "fosmo-fotsmc"}, 0.01, kernel="compiled")
    traj = make_trajectory(CASE1_TRAJECTORY)
    m = Measurement.from_sequence(CASE1_INITIAL)
    first = [tracker.step(k * 0.01, traj.reference(k * 0.01), m) for k in range(50)]
    tracker.reset()
    again = [tracker.step(k * 0.01, traj.reference(k * 0.01), m) for k in range(50)]
    assert first == again


@pytest.mark.parametrize(
    "config",
    [
        {"method": "fosmo-fotsmc", "fractional_method": "gl"},
        {"method": "fosmo-fotsmc", "overrides": {"controller": {"initial_value": "caputo"}}},
    ],
    ids=["gl operators", "caputo initial value"],
)
def test_configurations_the_kernel_does_not_cover_run_on_the_reference(config):
    assert make_tracker(config, 0.01, kernel="compiled").kernel == "reference"


def test_the_environment_selects_the_kernel_and_a_bad_name_is_named(monkeypatch):
    monkeypatch.setenv(KERNEL_ENV, "reference")
    assert make_tracker({"method": "smo-smc"}, 0.01).kernel == "reference"
    monkeypatch.setenv(KERNEL_ENV, "fast")
    with pytest.raises(
        ValueError, match=r"kernel = 'fast' is not valid .*AUV_COSIM_AGENT_KERNEL.*compiled, reference"
    ):
        make_tracker({"method": "smo-smc"}, 0.01)


@pytest.mark.slow
def test_no_writable_cache_location_only_slows_the_start(tmp_path):
    """The package copied where its __pycache__ cannot be created and every other numba cache
    location under a regular file (so that even root cannot write there): the kernels are compiled
    in memory with one warning, and the commands are those of the reference."""
    pkg = tmp_path / "pkg"
    shutil.copytree(ROOT / "agents", pkg / "agents", ignore=shutil.ignore_patterns("__pycache__"))
    (pkg / "agents" / "__pycache__").write_text("")  # a file: no cache directory in the package
    blocker = tmp_path / "blocker"
    blocker.write_text("")
    code = (
        "from agents.tracking import make_tracker\n"
        "from agents.trajectory import make_trajectory\n"
        "from agents.messages import Measurement\n"
        f"traj = make_trajectory({CASE1_TRAJECTORY!r})\n"
        f"m = Measurement.from_sequence({CASE1_INITIAL!r})\n"
        "out = []\n"
        "for kernel in ('reference', 'compiled'):\n"
        "    tr = make_tracker({'method': 'fosmo-fotsmc'}, 0.01, kernel=kernel)\n"
        "    out.append([tuple(tr.step(k * 0.01, traj.reference(k * 0.01), m)) for k in range(200)])\n"
        "    assert tr.kernel == kernel\n"
        "print(out[0] == out[1])\n"
    )
    env = {
        **os.environ,
        "PYTHONPATH": str(pkg),
        "NUMBA_CACHE_DIR": str(blocker / "numba"),
        "HOME": str(blocker),
        "XDG_CACHE_HOME": str(blocker / "cache"),
    }
    res = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600
    )
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "True"
    assert res.stderr.count("no writable numba cache") == 1, res.stderr
    assert "compiling in memory" in res.stderr
