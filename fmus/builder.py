"""Build FMUs from C sources (Reference-FMUs layout), and build a plant only when it is stale.

A *model directory* holds the equations and the modelDescription templates::

    model.c, config.h (and any other *.c / *.h of the model)
    FMI2.xml, FMI3.xml     modelDescription templates; the placeholders
                           @INSTANTIATION_TOKEN@ (GUID / instantiationToken, derived from the source hash)
                           and @SOURCE_FILES@ (FMI 2.0 <SourceFiles> listing) are filled in by the build

The FMI plumbing (fmi2Functions.c / fmi3Functions.c, cosimulation.c, model.h, ...) comes from a
*plumbing directory* (default: ``fmus/common``); the FMI headers from ``fmus/common/include``.
Every source goes flat into the archive's ``sources/`` (with ``buildDescription.xml`` for FMI 3.0),
and the binary is compiled from exactly those files, so what ships is what was compiled.

Built FMUs are build outputs: they go to a per-user cache (``$AUV_COSIM_FMU_DIR``, else
``$XDG_CACHE_HOME/auv-cosim/fmus``, else ``~/.cache/auv-cosim/fmus``), never into the source tree.
:func:`ensure_plant` rebuilds a :class:`BuiltinPlant` when its .fmu is missing or its stamp (a hash
of the sources and of this build script) differs. This module imports no other module of fmus/: the
registry of built-in plants and the ``build-fmus`` verb are in fmus/build.py.
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import platform
import shutil
import subprocess
import tempfile
import uuid
import zipfile
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from xml.etree import ElementTree

from orchestrator.fmi.compile import CompilerNotFoundError, find_compiler

log = logging.getLogger(__name__)

FMUS_DIR = Path(__file__).resolve().parent
COMMON_DIR = FMUS_DIR / "common"
FMI_HEADERS_DIR = COMMON_DIR / "include"

ENV_FMU_DIR = "AUV_COSIM_FMU_DIR"

CFLAGS = ("-O2", "-fPIC", "-shared", "-fvisibility=hidden", "-std=c99", "-Wall")
LIBS = ("-lm",)

# FMI headers that go into sources/ for each FMI version
_FMI_HEADERS = {
    2: ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h"),
    3: ("fmi3Functions.h", "fmi3FunctionTypes.h", "fmi3PlatformTypes.h"),
}
_TOKEN_PLACEHOLDER = "@INSTANTIATION_TOKEN@"
_SOURCES_PLACEHOLDER = "@SOURCE_FILES@"
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)  # fixed timestamps: identical sources give an identical archive


class BuildError(RuntimeError):
    """An FMU could not be built (bad model directory, compile error, ...)."""


# --------------------------------------------------------------------------------------------
# where things go


def default_out_dir() -> Path:
    """The per-user FMU cache: $AUV_COSIM_FMU_DIR, else $XDG_CACHE_HOME/auv-cosim/fmus, else
    ~/.cache/auv-cosim/fmus."""
    env = os.environ.get(ENV_FMU_DIR)
    if env:
        return Path(env).expanduser()
    cache = os.environ.get("XDG_CACHE_HOME")
    base = Path(cache).expanduser() if cache else Path.home() / ".cache"
    return base / "auv-cosim" / "fmus"


def platform_dir(fmi_version: int) -> str:
    """The binaries/ subdirectory for this machine: e.g. linux64 (FMI 2.0), x86_64-linux (FMI 3.0)."""
    system = platform.system()
    machine = platform.machine().lower()
    arch = {"amd64": "x86_64", "x86_64": "x86_64", "arm64": "aarch64", "aarch64": "aarch64"}.get(machine)
    if system not in ("Linux", "Darwin") or arch is None:
        raise BuildError(
            f"building FMUs is supported on Linux and macOS (x86_64, aarch64), "
            f"not on {system} {platform.machine()}"
        )
    if fmi_version == 2:
        if arch != "x86_64" and system == "Linux":
            raise BuildError(
                f"FMI 2.0 defines no platform name for Linux on {platform.machine()} "
                f"(valid: linux64 = x86_64)"
            )
        return "linux64" if system == "Linux" else "darwin64"
    return f"{arch}-{'linux' if system == 'Linux' else 'darwin'}"


def _shared_library_suffix() -> str:
    return ".dylib" if platform.system() == "Darwin" else ".so"


# --------------------------------------------------------------------------------------------
# the sources of one build


def _check_fmi_version(fmi_version: int) -> int:
    if fmi_version not in (2, 3):
        raise BuildError(f"fmi_version = {fmi_version!r} is not supported (valid: 2, 3)")
    return fmi_version


def collect_sources(model_dir: Path, fmi_version: int, plumbing_dir: Path = COMMON_DIR) -> dict[str, Path]:
    """Every file that goes into sources/ (flat name -> file): the model's *.c/*.h, the plumbing
    (minus the other FMI versions' API files) and the FMI headers of this version."""
    _check_fmi_version(fmi_version)
    model_dir, plumbing_dir = Path(model_dir), Path(plumbing_dir)
    if not (model_dir / "model.c").is_file():
        raise BuildError(f"{model_dir}: not a model directory (model.c is missing)")
    other_api = {f"fmi{v}Functions.c" for v in (1, 2, 3) if v != fmi_version}
    files: dict[str, Path] = {}

    def add(path: Path) -> None:
        if path.name in files and files[path.name].resolve() != path.resolve():
            raise BuildError(
                f"two sources named {path.name}: {files[path.name]} and {path} (sources/ is flat: rename one)"
            )
        files[path.name] = path

    for path in sorted(plumbing_dir.glob("*.[ch]")):
        if path.name not in other_api:
            add(path)
    for path in sorted(model_dir.glob("*.[ch]")):
        add(path)
    for header in _FMI_HEADERS[fmi_version]:
        path = FMI_HEADERS_DIR / header
        if not path.is_file():
            raise BuildError(f"FMI header {path} is missing")
        add(path)
    return dict(sorted(files.items()))


def _template(model_dir: Path, fmi_version: int) -> Path:
    path = Path(model_dir) / f"FMI{fmi_version}.xml"
    if not path.is_file():
        raise BuildError(f"{model_dir}: the modelDescription template FMI{fmi_version}.xml is missing")
    return path


def _hash_files(paths: Iterable[Path], extra: Iterable[str] = ()) -> str:
    digest = hashlib.sha256()
    for item in extra:
        digest.update(item.encode() + b"\0")
    for path in paths:
        digest.update(path.name.encode() + b"\0")
        digest.update(path.read_bytes() + b"\0")
    return digest.hexdigest()


def _files_under(paths: Iterable[Path]) -> list[Path]:
    out: list[Path] = []
    for path in paths:
        path = Path(path)
        if path.is_dir():
            out += sorted(p for p in path.rglob("*") if p.is_file() and "__pycache__" not in p.parts)
        elif path.is_file():
            out.append(path)
        else:
            raise BuildError(f"source {path} does not exist")
    return out


def source_digest(model_dir: Path, fmi_version: int, plumbing_dir: Path = COMMON_DIR) -> str:
    """SHA-256 of everything a C build depends on: sources, template, flags and this script."""
    files = [
        *collect_sources(model_dir, fmi_version, plumbing_dir).values(),
        _template(model_dir, fmi_version),
        Path(__file__).resolve(),
    ]
    return _hash_files(files, extra=(f"fmi{fmi_version}", *CFLAGS, *LIBS))


def _instantiation_token(digest: str) -> str:
    return "{" + str(uuid.UUID(digest[:32])) + "}"


def _model_identifier(model_description: str, template: Path) -> str:
    try:
        root = ElementTree.fromstring(model_description)
    except ElementTree.ParseError as e:
        raise BuildError(f"{template}: not well-formed XML: {e}") from e
    ids = {el.get("modelIdentifier") for tag in ("ModelExchange", "CoSimulation") for el in root.findall(tag)}
    ids.discard(None)
    if len(ids) != 1:
        raise BuildError(
            f"{template}: expected one modelIdentifier shared by ModelExchange and "
            f"CoSimulation (one binary serves both), found {sorted(ids) or 'none'}"
        )
    return ids.pop()


def _build_description(model_identifier: str, c_files: list[str], defines: dict[str, str]) -> str:
    files = "\n".join(
        [f'      <SourceFile name="{name}"/>' for name in c_files]
        + [f'      <PreprocessorDefinition name="{k}" value="{v}"/>' for k, v in defines.items()]
    )
    return (
        '<?xml version="1.0" encoding="UTF-8"?>\n'
        '<fmiBuildDescription fmiVersion="3.0">\n'
        f'  <BuildConfiguration modelIdentifier="{model_identifier}">\n'
        '    <SourceFileSet language="C99">\n'
        f"{files}\n"
        "    </SourceFileSet>\n"
        '    <Library name="m" description="the C math library (libm)"/>\n'
        "  </BuildConfiguration>\n"
        "</fmiBuildDescription>\n"
    )


def _fmi2_source_files(c_files: list[str]) -> str:
    files = "\n".join(f'      <File name="{name}"/>' for name in c_files)
    return f"    <SourceFiles>\n{files}\n    </SourceFiles>"


# --------------------------------------------------------------------------------------------
# building


def _compile(cc: str, sources_dir: Path, c_files: list[str], defines: dict[str, str], output: Path) -> None:
    # run in sources/ with relative names: no temporary path ends up in the binary (reproducible)
    cmd = [
        cc,
        *CFLAGS,
        *(f"-D{k}={v}" for k, v in defines.items()),
        "-I",
        ".",
        "-o",
        str(output),
        *c_files,
        *LIBS,
    ]
    log.debug("compiling in %s: %s", sources_dir, " ".join(cmd))
    try:
        result = subprocess.run(cmd, capture_output=True, text=True, check=False, cwd=sources_dir)
    except OSError as e:
        raise CompilerNotFoundError(f"cannot run the C compiler {cc}: {e}") from e
    if result.returncode != 0:
        raise BuildError(
            f"compiling {output.name} failed (exit code {result.returncode}).\n"
            f"command: {' '.join(cmd)}\n{result.stdout}{result.stderr}".rstrip()
        )
    if result.stderr.strip():
        log.warning("compiler warnings for %s:\n%s", output.name, result.stderr.strip())


def _write_zip(root: Path, target: Path) -> None:
    """Zip the staged FMU directory with fixed timestamps and sorted entries (reproducible)."""
    entries = sorted(p for p in root.rglob("*") if p.is_file())
    entries.sort(
        key=lambda p: (
            p.relative_to(root).as_posix() != "modelDescription.xml",
            p.relative_to(root).as_posix(),
        )
    )
    tmp = target.with_name(f".{target.name}.{os.getpid()}.tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zf:
        for path in entries:
            info = zipfile.ZipInfo(path.relative_to(root).as_posix(), date_time=_ZIP_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = (0o755 if path.suffix in (".so", ".dylib") else 0o644) << 16
            zf.writestr(info, path.read_bytes())
    os.replace(tmp, target)


def build_fmu(
    model_dir: Path,
    fmi_version: int,
    out_dir: Path,
    *,
    filename: str | None = None,
    plumbing_dir: Path = COMMON_DIR,
    cc: str | None = None,
) -> Path:
    """Compile one FMU (FMI ``fmi_version`` = 2 or 3, ME + CS in one archive) from ``model_dir``.

    Returns the path of the .fmu written to ``out_dir`` (default name ``<model_dir>-fmi<N>.fmu``).
    Always builds; :func:`ensure_plant` builds only when stale. Raises
    :class:`CompilerNotFoundError` or :class:`BuildError` (with the compiler output).
    """
    _check_fmi_version(fmi_version)
    model_dir, plumbing_dir, out_dir = Path(model_dir), Path(plumbing_dir), Path(out_dir)
    cc = cc or find_compiler()
    sources = collect_sources(model_dir, fmi_version, plumbing_dir)
    template = _template(model_dir, fmi_version)
    digest = source_digest(model_dir, fmi_version, plumbing_dir)
    c_files = [name for name in sources if name.endswith(".c")]
    defines = {"FMI_VERSION": str(fmi_version)}  # for plumbing that selects the version by macro

    model_description = template.read_text(encoding="utf-8")
    uses_token = _TOKEN_PLACEHOLDER in model_description
    model_description = model_description.replace(_TOKEN_PLACEHOLDER, _instantiation_token(digest))
    model_description = model_description.replace(_SOURCES_PLACEHOLDER, _fmi2_source_files(c_files))
    model_identifier = _model_identifier(model_description, template)

    target = out_dir / (filename or f"{model_dir.name}-fmi{fmi_version}.fmu")
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="auv-cosim-build-") as tmp:
        root = Path(tmp)
        src = root / "sources"
        src.mkdir()
        for name, path in sources.items():
            shutil.copyfile(path, src / name)
        if uses_token:
            (src / "instantiation_token.h").write_text(
                "/* generated by fmus/builder.py: must match the modelDescription.xml */\n"
                f'#define INSTANTIATION_TOKEN "{_instantiation_token(digest)}"\n',
                encoding="utf-8",
            )
        if fmi_version == 3:
            (src / "buildDescription.xml").write_text(
                _build_description(model_identifier, c_files, defines), encoding="utf-8"
            )
        (root / "modelDescription.xml").write_text(model_description, encoding="utf-8")
        binaries = root / "binaries" / platform_dir(fmi_version)
        binaries.mkdir(parents=True)
        _compile(cc, src, c_files, defines, binaries / f"{model_identifier}{_shared_library_suffix()}")
        _write_zip(root, target)
    log.info("built %s (FMI %d.0, %s)", target, fmi_version, model_identifier)
    return target


# --------------------------------------------------------------------------------------------
# plants built on demand: a stamp beside each .fmu, a lock per build


def _stamp_path(fmu: Path) -> Path:
    return fmu.with_name(fmu.name + ".stamp")


@contextlib.contextmanager
def _locked(out_dir: Path, name: str) -> Iterator[None]:
    """An exclusive lock per FMU, so concurrent test sessions never build the same file twice."""
    import fcntl  # POSIX only: imported where the lock is taken, so importing fmus/ works elsewhere

    out_dir.mkdir(parents=True, exist_ok=True)
    with open(out_dir / f".{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


@dataclass(frozen=True)
class BuiltinPlant:
    """A plant FMU the project can build itself.

    filename:  the .fmu file name in the output directory
    build:     out_dir -> path of the freshly built .fmu (builds unconditionally)
    sources:   files or directories whose content decides staleness (this script is always added)
    map_path:  the plant's default interface map (TOML)
    digest_function: overrides the hash of ``sources`` (the C plants hash exactly what they compile)
    """

    filename: str
    build: Callable[[Path], Path]
    sources: tuple[Path, ...]
    map_path: Path
    description: str = ""
    digest_function: Callable[[], str] | None = field(default=None, compare=False)

    def digest(self) -> str:
        """The stamp value: a hash of the sources and of this build script."""
        if self.digest_function is not None:
            return self.digest_function()
        files = [*_files_under(self.sources), Path(__file__).resolve()]
        return _hash_files(files, extra=(self.filename,))


def c_plant(
    model_dir: Path, fmi_version: int, map_path: Path, *, filename: str | None = None, description: str = ""
) -> BuiltinPlant:
    """A built-in plant compiled from a Reference-FMUs-style model directory by :func:`build_fmu`."""
    name = filename or f"{Path(model_dir).name}-fmi{fmi_version}.fmu"
    return BuiltinPlant(
        filename=name,
        build=lambda out_dir: build_fmu(model_dir, fmi_version, out_dir, filename=name),
        sources=(Path(model_dir), COMMON_DIR),
        map_path=Path(map_path),
        description=description,
        digest_function=lambda: source_digest(model_dir, fmi_version),
    )


def is_up_to_date(plant: BuiltinPlant, out_dir: Path | None = None) -> bool:
    """True when the plant's .fmu exists and its stamp matches the current sources."""
    fmu = Path(out_dir or default_out_dir()) / plant.filename
    stamp = _stamp_path(fmu)
    return fmu.is_file() and stamp.is_file() and stamp.read_text(encoding="utf-8").strip() == plant.digest()


def rebuild(plant: BuiltinPlant, out_dir: Path | None = None) -> Path:
    """Build ``plant``'s .fmu now (whether or not it is stale) and stamp it; returns the .fmu path."""
    out = Path(out_dir or default_out_dir())
    with _locked(out, plant.filename):
        return _build_and_stamp(plant, out)


def _build_and_stamp(plant: BuiltinPlant, out: Path) -> Path:
    fmu = Path(plant.build(out))
    expected = out / plant.filename
    if fmu.resolve() != expected.resolve() or not fmu.is_file():
        raise BuildError(f"the build function of {plant.filename} returned {fmu}, expected {expected}")
    _stamp_path(fmu).write_text(plant.digest() + "\n", encoding="utf-8")
    return fmu


def ensure_plant(plant: BuiltinPlant, out_dir: Path | None = None) -> Path:
    """The path of ``plant``'s .fmu, built first if it is missing or stale."""
    out = Path(out_dir or default_out_dir())
    with _locked(out, plant.filename):
        if is_up_to_date(plant, out):
            return out / plant.filename
        log.info("building %s into %s (missing or stale)", plant.filename, out)
        return _build_and_stamp(plant, out)
