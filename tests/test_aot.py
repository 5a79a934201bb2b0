"""agents/aot.py: the ahead-of-time kernels give the JIT kernels' bits on real closed-loop inputs (the
fused follower, with its generator's and tracker's own steps after a plan, the fused leader, the
plant batch on real FMUs); a process loads them without importing numba; where the build fails (no
C compiler) the JIT kernels run, with a warning and a record of the failure.

The quick tests use the module from the ordinary cache (built there on first use, once per
machine and source version: a clean checkout's first compiled-kernel test pays that build); the
build into an empty cache is a slow test."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import agents.kernels as kn
from agents import aot
from orchestrator.fmi import batch as fmi_batch
from orchestrator.fmi.batch import PlantBatch
from tests.fixtures import plant_fixtures as _fx
from tests.test_kernels import (
    CONSENSUS_VARIANTS,
    LEADER_VARIANTS,
    first_difference,
    follower_steps,
    leader_steps,
)
from tests.test_plant_batch import H, batch_step, inputs, open_fleet
from tests.test_tracking import CASE1_INITIAL, CASE1_TRAJECTORY

ROOT = Path(__file__).resolve().parents[1]
auv_fmus = _fx.auv_fmus  # pytest fixture
auv_map = _fx.auv_map  # pytest fixture


def test_the_ahead_of_time_module_is_what_the_kernels_return(monkeypatch):
    monkeypatch.setenv(aot.COMPILED_ENV, "aot")
    for name in kn.AOT_EXPORTS:
        assert not hasattr(kn.compiled(name), "py_func"), name  # a plain extension function
    assert not hasattr(fmi_batch.kernel(), "py_func")
    monkeypatch.setenv(aot.COMPILED_ENV, "jit")
    for name in kn.AOT_EXPORTS:
        assert kn.compiled(name).py_func.__name__ == name  # numba's dispatcher
    assert fmi_batch.kernel().py_func.__name__ == "_step_all"
    monkeypatch.setenv(aot.COMPILED_ENV, "llvm")
    with pytest.raises(ValueError, match=r"AUV_COSIM_COMPILED = 'llvm' is not valid; valid: aot, jit"):
        kn.compiled("_follower_step")


def test_the_ahead_of_time_agent_kernels_give_the_jit_bits(monkeypatch):
    consensus, trigger, event = CONSENSUS_VARIANTS["case 2 (dynamic trigger, zero-order hold)"]
    leader = LEADER_VARIANTS["line, dynamic trigger"]
    out = {}
    for source in ("jit", "aot"):
        monkeypatch.setenv(aot.COMPILED_ENV, source)
        follower = follower_steps(consensus, trigger, "compiled", 2_500, monkeypatch, event)
        out[source] = follower, leader_steps(*leader, "compiled", 1_600, monkeypatch)
    for jit, ahead in zip(out["jit"], out["aot"], strict=True):
        assert first_difference(jit, ahead) is None


def test_the_ahead_of_time_plant_batch_gives_the_jit_bits(auv_fmus, auv_map, monkeypatch):
    fmu = auv_fmus["auv5dof-fmi2"]
    out = {}
    for source in ("jit", "aot"):
        monkeypatch.setenv(aot.COMPILED_ENV, source)
        plants = open_fleet(fmu, auv_map)
        try:
            batch = PlantBatch(plants)
            rng = np.random.default_rng(11)
            rows = []
            for k in range(300):
                batch_step(batch, k * H, inputs(rng, k, len(plants)))
                rows.append(np.array([p.measure() for p in plants]).tobytes())
            out[source] = rows
        finally:
            for p in plants:
                p.close()
    assert out["jit"] == out["aot"]


def test_a_build_in_the_package_cache_removes_the_other_versions_there(tmp_path, monkeypatch):
    """The build itself stood in for (a file written at the module's path): the package's own
    ``__pycache__`` keeps the new version's files alone; a shared cache directory keeps the others."""
    source = tmp_path / "pkg" / "kernels.py"
    source.parent.mkdir()
    source.write_text("x = 1\n")
    spec = aot.AotModule("demo_kernels", sources=(source,), key=str, exports=dict)
    monkeypatch.setattr(aot, "build", lambda spec, name, path: path.write_bytes(b"not a module"))
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    cache = source.parent / "__pycache__"
    cache.mkdir()
    stale = [cache / "demo_kernels_0123456789abcdef.so", cache / "demo_kernels_0123456789abcdef.lock"]
    for p in (*stale, cache / "other_module.so"):
        p.write_text("")
    assert aot.load(spec) is None  # the stand-in does not load (warned): the JIT kernels would run
    name = f"demo_kernels_{aot.digest(spec)}"
    assert sorted(p.name for p in cache.iterdir()) == sorted(
        ["other_module.so", f"{name}.lock", aot.module_file(cache, name).name]
    )
    shared = tmp_path / "shared"
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(shared))
    (shared / aot.CACHE_SUBDIR).mkdir(parents=True)
    kept = shared / aot.CACHE_SUBDIR / "demo_kernels_0123456789abcdef.so"
    kept.write_text("")
    aot.load(spec)
    assert kept.is_file() and aot.module_file(shared / aot.CACHE_SUBDIR, name).is_file()


CHILD = f"""
import logging
import sys
from agents.messages import Measurement
from agents.tracking import make_tracker
from agents.trajectory import make_trajectory
logging.basicConfig(level=logging.INFO)
traj = make_trajectory({CASE1_TRAJECTORY!r})
m = Measurement.from_sequence({CASE1_INITIAL!r})
"""
CHILD += """
rows = []
for kernel in ("reference", "compiled"):
    tr = make_tracker({"method": "fosmo-fotsmc"}, 0.01, kernel=kernel)
    rows.append([tuple(tr.step(k * 0.01, traj.reference(k * 0.01), m)) for k in range(300)])
print(rows[0] == rows[1], "numba" in sys.modules)
"""


def child(cache: Path, **env: str) -> subprocess.CompletedProcess:
    environ = {**os.environ, "NUMBA_CACHE_DIR": str(cache), **env}
    environ.pop(aot.COMPILED_ENV, None)
    environ.pop(kn.KERNEL_ENV, None)
    return subprocess.run(
        [sys.executable, "-c", CHILD], cwd=ROOT, env=environ, capture_output=True, text=True, timeout=900
    )


@pytest.mark.slow
def test_a_clean_cache_builds_once_then_loads_without_numba_and_no_compiler_means_jit(tmp_path):
    """An empty cache: a build with no C compiler fails (warning, a .failed record, the JIT kernels:
    the reference's commands); the record kept, the next process goes to the JIT kernels at once;
    the record deleted, a process builds (logged); the next loads the module without numba."""
    no_cc = child(tmp_path, CC="/nonexistent/cc")
    assert no_cc.returncode == 0, no_cc.stderr
    assert no_cc.stdout.split() == ["True", "True"]
    assert "the ahead-of-time build failed" in no_cc.stderr, no_cc.stderr
    records = sorted((tmp_path / aot.CACHE_SUBDIR).glob("*.failed"))
    assert [p.name.startswith("auv_cosim_agent_kernels_") for p in records] == [True]
    again = child(tmp_path)
    assert again.stdout.split() == ["True", "True"]
    assert "building" not in again.stderr and not list((tmp_path / aot.CACHE_SUBDIR).glob("*.so"))
    records[0].unlink()
    built = child(tmp_path)
    assert built.returncode == 0, built.stderr
    assert built.stdout.split() == ["True", "True"]
    assert "building the ahead-of-time kernels" in built.stderr and "built in" in built.stderr, built.stderr
    loaded = child(tmp_path)
    assert loaded.stdout.split() == ["True", "False"]  # the reference's commands, numba never imported
    assert "building" not in loaded.stderr
    leftovers = [p.name for p in (tmp_path / aot.CACHE_SUBDIR).iterdir() if "build-" in p.name]
    assert leftovers == []
