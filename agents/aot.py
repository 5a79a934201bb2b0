"""The compiled kernels ahead of time: numba's kernels (agents/kernels.py, orchestrator/fmi/batch.py)
compiled once by ``numba.pycc`` into a plain extension module, which a process then loads by its file
without importing numba (numpy alone), so a run's start does not pay numba's import and target set-up.

An ``AotModule`` names the entry points called from Python and their signatures (the exact types
the callers pass; an ahead-of-time function checks no argument type). ``load(spec)`` returns the
module, or None where the JIT path runs instead:

- The module's file is named by a digest of the kernels' sources, the numba and llvmlite versions
  (their ``_version.py``, read without importing them),
  the Python ABI and the machine's architecture (the code is compiled for the generic CPU of that
  architecture, ``numba.pycc``'s default), so a change to any of them builds a new module.
- It is looked for, and built, where numba keeps its cache: ``$NUMBA_CACHE_DIR/auv_cosim`` where
  that variable is set, else the ``__pycache__`` directory next to the sources where writable, else
  the user's cache directory (``$XDG_CACHE_HOME/auv-cosim``, default ``~/.cache/auv-cosim``).
- Where no file is found it is built once, on first use (this imports numba and compiles the
  kernels: seconds, logged with its duration), under a file lock (concurrent processes wait for one
  build), into a temporary directory and renamed into place (no partial file is ever seen). A build
  in the package's ``__pycache__`` removes the files of the module's other versions there.
- Where the build fails (no C compiler, for one: pycc links the module with the platform's C
  compiler), a warning names the cause, a ``<module>.failed`` file beside the module's place records
  it (later processes go to the JIT path at once; delete it to try again) and the JIT kernels run:
  the same results, numba's start.

``ensure(spec)`` puts a module on disk without loading it (found, built, or its failure recorded),
for ``auv-cosim build-kernels`` (orchestrator/runtime/build_kernels.py).

``$AUV_COSIM_COMPILED`` chooses where the compiled kernels come from: "aot" (default: this module,
with the JIT fallback) or "jit" (numba's JIT and its on-disk cache, always). Which arithmetic runs
(the compiled kernels or the plain-Python reference) is ``$AUV_COSIM_AGENT_KERNEL`` (agents/kernels.py).
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import importlib.machinery
import importlib.util
import logging
import os
import platform
import shutil
import sys
import tempfile
import time
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

from agents.jit import load_blas_module, load_numba

try:
    import fcntl
except ImportError:  # not POSIX: no lock; two builds may race, the rename keeps every file whole
    fcntl = None

log = logging.getLogger(__name__)

COMPILED_ENV = "AUV_COSIM_COMPILED"
COMPILED_SOURCES: tuple[str, ...] = ("aot", "jit")
CACHE_SUBDIR = "auv_cosim"  # under $NUMBA_CACHE_DIR


@dataclass(frozen=True)
class AotModule:
    """One ahead-of-time module: ``prefix`` (its name, the digest appended), ``sources`` (the files
    whose text keys it), ``key`` (more text that keys it, e.g. a digest of the callees' modules),
    ``exports`` (called at build time, numba loaded: {entry point: (Python function, numba
    signature)}, the callees njit dispatchers in the function's globals) and ``blas`` (its kernels
    call np.dot: BLAS's module is loaded first, agents/jit.py)."""

    prefix: str
    sources: tuple[Path, ...]
    key: Callable[[], str]
    exports: Callable[[], dict[str, tuple[Callable, str]]]
    blas: bool = False


def source() -> str:
    """Where the compiled kernels come from: $AUV_COSIM_COMPILED ("aot" by default), checked."""
    value = os.environ.get(COMPILED_ENV, "aot")
    if value not in COMPILED_SOURCES:
        valid = ", ".join(COMPILED_SOURCES)
        raise ValueError(f"${COMPILED_ENV} = {value!r} is not valid; valid: {valid}")
    return value


def ahead_of_time(spec: AotModule) -> ModuleType | None:
    """The module of ``spec`` where $AUV_COSIM_COMPILED allows it ("aot"), loaded (built on first
    use) once per process; None where it is "jit" or the module cannot be built or loaded: the
    caller runs the JIT kernels."""
    return _loaded(spec) if source() == "aot" else None


def digest(spec: AotModule) -> str:
    """sha256 (16 hex digits) of everything the compiled module depends on (module docstring)."""
    h = hashlib.sha256()
    for path in spec.sources:
        h.update(path.read_bytes())
    for dist in ("numba", "llvmlite"):
        h.update(f"\0{dist} ".encode() + _installed(dist))
    abi = importlib.machinery.EXTENSION_SUFFIXES[0]
    h.update(f"\0{spec.key()}\0{sys.implementation.cache_tag}{abi}\0{platform.machine()}".encode())
    return h.hexdigest()[:16]


def _installed(dist: str) -> bytes:
    """What names the installed version of ``dist`` (numba, llvmlite) without importing it or
    importlib.metadata (20-50 ms of a run's start): its package's ``_version.py``, which both write
    at their build (versioneer: the version and the commit), else the version in its metadata."""
    spec = importlib.util.find_spec(dist)  # a top-level package: found, not imported
    for location in (spec.submodule_search_locations or []) if spec is not None else []:
        path = Path(location) / "_version.py"
        if path.is_file():
            return path.read_bytes()
    from importlib import metadata  # heavy (email parsing): only for a package without _version.py

    return metadata.version(dist).encode()


def cache_dirs(spec: AotModule) -> list[Path]:
    """Where the module is looked for, in order; it is built in the first writable one."""
    env = os.environ.get("NUMBA_CACHE_DIR")
    if env:
        return [Path(env) / CACHE_SUBDIR]
    user = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "auv-cosim"
    return [spec.sources[0].parent / "__pycache__", user]


def module_file(directory: Path, name: str) -> Path:
    """The file of the module ``name`` in ``directory`` (beside it: ``<name>.lock``, ``<name>.failed``)."""
    return directory / f"{name}{importlib.machinery.EXTENSION_SUFFIXES[0]}"


def load(spec: AotModule) -> ModuleType | None:
    """The ahead-of-time module of ``spec``: loaded from its file, else built once and loaded;
    None (logged) where it cannot be built or loaded: the caller runs the JIT kernels."""
    name = f"{spec.prefix}_{digest(spec)}"
    dirs = cache_dirs(spec)
    path, failed = _lookup(dirs, name)
    if path is not None:
        return _load_file(spec, name, path)
    if failed is not None:
        log.info("%s: no ahead-of-time kernels (%s records why); the JIT kernels run", name, failed)
        return None
    directory = _writable(dirs)
    if directory is None:
        log.warning("%s: no writable cache directory (%s); the JIT kernels run", name, _listed(dirs))
        return None
    if _build_once(spec, name, directory):
        return None
    return _load_file(spec, name, module_file(directory, name))


@dataclass(frozen=True)
class Built:
    """What ``ensure`` found or did for one module: ``state`` "present" (its file was there),
    "built" (in ``seconds``) or "failed" (``reason``; ``record`` the file that records it, if
    any); ``path`` where the module's file is (or would be)."""

    name: str
    state: str
    path: Path | None
    seconds: float = 0.0
    reason: str = ""
    record: Path | None = None


def ensure(spec: AotModule, rebuild: bool = False) -> Built:
    """The module of ``spec`` on disk without loading it (``auv-cosim build-kernels``): found, or
    built where it is missing; rebuild: built again, its file and any failure record replaced. A
    failure recorded earlier is reported as is (rebuild tries again)."""
    name = f"{spec.prefix}_{digest(spec)}"
    dirs = cache_dirs(spec)
    if not rebuild:
        path, failed = _lookup(dirs, name)
        if path is not None:
            return Built(name, "present", path)
        if failed is not None:
            return Built(name, "failed", None, reason=_recorded(failed), record=failed)
    directory = _writable(dirs)
    if directory is None:
        return Built(name, "failed", None, reason=f"no writable cache directory ({_listed(dirs)})")
    start = time.monotonic()
    reason = _build_once(spec, name, directory, rebuild=rebuild)
    path = module_file(directory, name)
    if reason:
        return Built(name, "failed", path, reason=reason, record=directory / f"{name}.failed")
    return Built(name, "built", path, seconds=time.monotonic() - start)


def known(spec: AotModule) -> bool:
    """Whether the module of ``spec`` is on disk, or its build failed and was recorded (either way
    a process need not build it)."""
    return _lookup(cache_dirs(spec), f"{spec.prefix}_{digest(spec)}") != (None, None)


def _lookup(dirs: list[Path], name: str) -> tuple[Path | None, Path | None]:
    """(the module's file, None) or (None, its failure record) in the first of ``dirs`` that holds
    either; (None, None) where none does."""
    for directory in dirs:
        path = module_file(directory, name)
        if path.is_file():
            return path, None
        failed = directory / f"{name}.failed"
        if failed.is_file():
            return None, failed
    return None, None


def _writable(dirs: list[Path]) -> Path | None:
    """The first of ``dirs`` that exists (made if need be) and is writable."""
    for directory in dirs:
        with contextlib.suppress(OSError):
            directory.mkdir(parents=True, exist_ok=True)
        if os.access(directory, os.W_OK):
            return directory
    return None


def _listed(dirs: list[Path]) -> str:
    return ", ".join(str(d) for d in dirs)


def _recorded(failed: Path) -> str:
    """The cause a failure record holds (its first line)."""
    try:
        text = failed.read_text(encoding="utf-8", errors="replace").strip()
    except OSError as exc:
        return f"recorded in {failed}, unreadable ({exc})"
    return text.splitlines()[0] if text else f"recorded in {failed}"


def _load_file(spec: AotModule, name: str, path: Path) -> ModuleType | None:
    """The extension module at ``path``, loaded by its file (numba not imported)."""
    if spec.blas:
        load_blas_module()
    loader = importlib.machinery.ExtensionFileLoader(name, str(path))
    spec_ = importlib.util.spec_from_file_location(name, path, loader=loader)
    try:
        module = importlib.util.module_from_spec(spec_)  # the shared library opened here
        loader.exec_module(module)
    except (ImportError, OSError) as exc:
        log.warning("%s: the ahead-of-time kernels do not load (%s); the JIT kernels run", path, exc)
        return None
    sys.modules[name] = module  # as an import leaves it: the module lives as long as the process
    return module


@contextlib.contextmanager
def _locked(path: Path) -> Iterator[None]:
    """An exclusive lock on ``path`` (created) for the block: one build at a time."""
    with open(path, "a") as f:
        if fcntl is not None:
            fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            if fcntl is not None:
                fcntl.flock(f, fcntl.LOCK_UN)


def _build_once(spec: AotModule, name: str, directory: Path, rebuild: bool = False) -> str:
    """Build the module ``name`` into ``directory`` once: under the lock, where another process has
    not built it (or recorded its failure) meanwhile; rebuild: its file and record removed first.
    Returns "" where the module's file is there, else why not (the failure is recorded)."""
    path = module_file(directory, name)
    failed = directory / f"{name}.failed"
    with _locked(directory / f"{name}.lock"):
        if rebuild:
            for stale in (path, failed):  # a process that loaded the old file keeps its image
                with contextlib.suppress(FileNotFoundError):
                    stale.unlink()
        if not path.is_file() and not failed.is_file():
            log.info("%s: building the ahead-of-time kernels into %s (once)", name, directory)
            start = time.monotonic()
            try:
                build(spec, name, path)
            except Exception as exc:  # pycc / distutils / the C compiler: any failure means the JIT path
                failed.write_text(f"{type(exc).__name__}: {exc}\n")
                log.warning(
                    "%s: the ahead-of-time build failed (%s: %s; a C compiler is needed); the JIT "
                    "kernels run (%s records it: delete it to try again)",
                    name,
                    type(exc).__name__,
                    exc,
                    failed,
                )
                return f"{type(exc).__name__}: {exc}"
            log.info("%s: built in %.1f s", name, time.monotonic() - start)
            if directory == spec.sources[0].parent / "__pycache__":
                _remove_other_versions(spec, name, directory)
    return _recorded(failed) if failed.is_file() else ""


def _remove_other_versions(spec: AotModule, name: str, directory: Path) -> None:
    """The files of the module's other versions removed from the package's own ``__pycache__``
    (that checkout's sources changed: they are stale; a shared cache directory keeps them, for the
    other checkouts that may use it). A process that loaded one keeps its image."""
    for other in directory.glob(f"{spec.prefix}_*"):
        if not other.name.startswith(f"{name}."):
            with contextlib.suppress(OSError):
                other.unlink()


def build(spec: AotModule, name: str, path: Path) -> None:
    """Compile the entry points of ``spec`` into the extension module ``name`` at ``path``: built
    in a temporary directory beside it and renamed into place."""
    load_numba()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # numba.pycc's pending-deprecation warning
        from numba.pycc import CC  # heavy (numba's compiler and setuptools): only for a build

    exports = spec.exports()
    first = next(iter(exports.values()))[0]
    cc = CC(name, source_module=sys.modules[first.__module__])
    tmp = Path(tempfile.mkdtemp(prefix=f"{name}.build-", dir=path.parent))
    try:
        cc.output_dir = str(tmp)
        for entry, (func, signature) in exports.items():
            cc.export(entry, signature)(func)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            cc.compile()
        os.replace(tmp / cc.output_file, path)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


_loaded = functools.cache(load)  # one load (or build) per module and process
