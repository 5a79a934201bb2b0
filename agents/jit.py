"""numba's start for the project's compiled kernels (agents/kernels.py, orchestrator/fmi/batch.py)
where they run on numba's JIT or their ahead-of-time module is built (agents/aot.py: a process that
loads that module imports no numba): the same numba, the same compiled code, a cheaper start.

``load_numba()`` imports numba and loads its target registries (every lowering implementation,
what the first cached kernel's load would load) once per process. numba's BLAS check
(``numba.np.linalg.ensure_blas``, run when its array functions load) imports
``scipy.linalg.cython_blas``, the Cython module whose function pointers numba's ``np.dot`` calls; as
a plain import it runs all of ``scipy.linalg`` first (0.2-0.3 s:
``python -X importtime -c "import scipy.linalg"``). Here that module is loaded by its file alone
(the same extension module, so the same
BLAS functions: the same bits) and registered under its name, where numba's check and its C helpers
find it. A later ``import scipy.linalg`` imports the package as usual (the module is not then an
attribute of the package: nothing here reads it so). Where scipy or that file is missing or does not
load, numba's own import runs and reports. ``load_blas_module()`` alone serves the ahead-of-time
module, whose ``np.dot`` imports that module by its name at its first call.
"""

from __future__ import annotations

import functools
import importlib.machinery
import importlib.util
import sys
from pathlib import Path

BLAS_MODULE = "scipy.linalg.cython_blas"


def load_blas_module() -> None:
    """scipy.linalg.cython_blas loaded by its file, without running scipy.linalg's __init__."""
    if BLAS_MODULE in sys.modules or "scipy.linalg" in sys.modules:
        return
    scipy_spec = importlib.util.find_spec("scipy")
    if scipy_spec is None or not scipy_spec.submodule_search_locations:
        return
    for location in scipy_spec.submodule_search_locations:
        for suffix in importlib.machinery.EXTENSION_SUFFIXES:
            path = Path(location) / "linalg" / f"cython_blas{suffix}"
            if path.is_file():
                loader = importlib.machinery.ExtensionFileLoader(BLAS_MODULE, str(path))
                spec = importlib.util.spec_from_file_location(BLAS_MODULE, path, loader=loader)
                module = importlib.util.module_from_spec(spec)
                sys.modules[BLAS_MODULE] = module
                try:
                    loader.exec_module(module)
                except ImportError:  # numba's own import of it then runs (and reports)
                    del sys.modules[BLAS_MODULE]
                return


@functools.cache
def load_numba() -> None:
    """numba imported and its CPU target's registries loaded (once per process; module docstring)."""
    load_blas_module()
    from numba.core.registry import cpu_target  # heavy (numba: 0.3 s of import): only for a kernel

    cpu_target.target_context.refresh()  # what the first kernel's compilation or cache load runs
