"""The on-disk cache of sum-of-exponentials tables (agents/fractional.py): the same float64 values
as the quadrature search, read back without scipy, robust to a broken or unwritable cache."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from agents import fractional
from agents.fractional import SOE_CACHE_ENV, _soe_cache_file, _soe_search, soe_approximation

ARGS = (0.37, 8, 20_000, 1e-12)


@pytest.fixture
def cache_dir(tmp_path, monkeypatch):
    monkeypatch.setenv(SOE_CACHE_ENV, str(tmp_path / "cache"))
    soe_approximation.cache_clear()
    yield tmp_path / "cache"
    soe_approximation.cache_clear()


def _same(a, b):
    return a[0].tobytes() == b[0].tobytes() and a[1].tobytes() == b[1].tobytes() and a[2] == b[2]


def test_written_once_then_read_back_bit_for_bit(cache_dir):
    fresh = _soe_search(*ARGS)
    first = soe_approximation(*ARGS)
    path = _soe_cache_file(*ARGS)
    assert path is not None and path.parent.parent == cache_dir and path.is_file()
    soe_approximation.cache_clear()
    mtime = path.stat().st_mtime_ns
    again = soe_approximation(*ARGS)
    assert path.stat().st_mtime_ns == mtime  # read, not rewritten
    assert _same(fresh, first) and _same(fresh, again)
    assert list(cache_dir.rglob("*.tmp.npy")) == []


def test_other_arguments_other_file(cache_dir):
    assert _soe_cache_file(*ARGS) != _soe_cache_file(0.38, 8, 20_000, 1e-12)
    assert _soe_cache_file(*ARGS) != _soe_cache_file(0.37, 8, 20_001, 1e-12)


@pytest.mark.parametrize("content", [b"", b"not a numpy file", None])
def test_a_broken_table_is_recomputed_and_replaced(cache_dir, content):
    path = _soe_cache_file(*ARGS)
    path.parent.mkdir(parents=True)
    if content is None:
        np.save(path, np.array([1.0, 2.0]))  # a valid .npy of the wrong shape
    else:
        path.write_bytes(content)
    got = soe_approximation(*ARGS)
    assert _same(got, _soe_search(*ARGS))
    soe_approximation.cache_clear()
    assert _same(soe_approximation(*ARGS), got)  # the file was replaced by the good table


def test_empty_setting_turns_the_cache_off(tmp_path, monkeypatch):
    monkeypatch.setenv(SOE_CACHE_ENV, "")
    soe_approximation.cache_clear()
    assert _soe_cache_file(*ARGS) is None
    assert _same(soe_approximation(*ARGS), _soe_search(*ARGS))
    soe_approximation.cache_clear()


def test_an_unwritable_cache_is_ignored(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("a file where the cache directory would be")
    monkeypatch.setenv(SOE_CACHE_ENV, str(blocker))
    soe_approximation.cache_clear()
    assert _same(soe_approximation(*ARGS), _soe_search(*ARGS))
    soe_approximation.cache_clear()


def test_a_warm_cache_builds_an_operator_without_scipy(cache_dir):
    soe_approximation(*ARGS)
    root = Path(fractional.__file__).resolve().parents[1]
    code = (
        "import sys\n"
        "from agents.fractional import soe_approximation\n"
        f"x, c, err = soe_approximation{ARGS!r}\n"
        "print(x.size, any(m.startswith('scipy') for m in sys.modules))\n"
    )
    env = {"PATH": "", SOE_CACHE_ENV: str(cache_dir)}
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        cwd=root,
        env=env,
        timeout=120,
        check=True,
    )
    size, scipy_loaded = out.stdout.split()
    assert int(size) == soe_approximation(*ARGS)[0].size and scipy_loaded == "False"
