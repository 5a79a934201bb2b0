"""agents/jit.py: numba started without scipy.linalg's package import, its np.dot the same BLAS call."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CHILD = """
import sys
import numpy as np
from agents.jit import load_numba
load_numba()
loaded = sorted(m for m in sys.modules if m.startswith("scipy.linalg"))
from numba import njit
dot = njit(lambda a, b: np.dot(a, b))
rng = np.random.default_rng(3)
a, b = rng.standard_normal(37), rng.standard_normal(37)
same = dot(a, b) == np.dot(a, b)
import scipy.linalg
print(loaded, same, scipy.linalg.solve(np.eye(2), np.ones(2)).tolist())
"""


def test_numba_starts_with_the_blas_module_alone_and_dot_is_numpys():
    out = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.split("\n")[0] == "['scipy.linalg.cython_blas'] True [1.0, 1.0]"
