"""Source FMUs: compiling sources/ into a binary for this machine, and the one C compiler lookup.

:func:`prepare_fmu` extracts an FMU and, when it has no binary for this platform but C sources,
compiles them (:func:`compile_sources`) with the compiler :func:`find_compiler` names: ``$CC`` if
set, else the first of cc, gcc, clang on PATH. fmus/ builds its FMUs with the same compiler.
"""

from __future__ import annotations

import logging
import os
import shutil
import subprocess
import threading
import zipfile
from pathlib import Path

from orchestrator.fmi.inspection import FMUInfo
from orchestrator.fmi.plant import PlantError

log = logging.getLogger(__name__)


class CompilerNotFoundError(RuntimeError):
    """No C compiler on this machine (the message says what was looked for and how to provide one)."""


def find_compiler() -> str:
    """The C compiler: $CC if set, else the first of cc, gcc, clang on PATH."""
    env = os.environ.get("CC")
    candidates = [env] if env else ["cc", "gcc", "clang"]
    for name in candidates:
        found = shutil.which(name)
        if found:
            return found
    looked = f"$CC={env!r}" if env else "cc, gcc, clang"
    raise CompilerNotFoundError(
        f"no C compiler found (looked for {looked} on PATH); install one (Debian: apt-get install gcc) "
        f"or set CC to its path"
    )


def compile_sources(unzipdir: Path, info: FMUInfo) -> Path:
    """Compile a source FMU's C sources into binaries/<platform>/ of an extracted FMU (the C compiler
    of :func:`find_compiler`)."""
    import fmpy  # fmpy: its FMI headers (c-code/) and the shared-library suffix, when compiling

    md = info.model_description
    src = unzipdir / "sources"
    identifier = (md.coSimulation or md.modelExchange).modelIdentifier
    sources: list[str] = []
    defines: list[str] = [f"FMI_VERSION={info.fmi_version[0]}"]
    include_dirs = [src]
    if md.buildConfigurations:
        fs = md.buildConfigurations[0].sourceFileSets[0]
        sources = list(fs.sourceFiles)
        defines += [
            f"{d.name}={d.value}" if d.value is not None else d.name for d in fs.preprocessorDefinitions
        ]
        include_dirs += [src / d for d in fs.includeDirectories]
    else:
        for part in (md.coSimulation, md.modelExchange):
            if part is not None and getattr(part, "sourceFiles", None):
                sources = list(part.sourceFiles)
                break
    if not sources:
        sources = sorted(p.name for p in src.glob("*.c"))
    header_dir = Path(fmpy.__file__).parent / "c-code"
    out_dir = unzipdir / "binaries" / info.binary_platform
    out_dir.mkdir(parents=True, exist_ok=True)
    out = out_dir / f"{identifier}{fmpy.sharedLibraryExtension}"
    try:
        compiler = find_compiler()
    except CompilerNotFoundError as e:
        raise PlantError(
            f"{info.path}: no binary for {info.binary_platform}, and its sources/ cannot be compiled: {e}"
        ) from e
    cmd = [
        compiler,
        "-shared",
        "-fPIC",
        "-O2",
        "-DDISABLE_PREFIX",
        *(f"-D{d}" for d in defines),
        *(f"-I{d}" for d in include_dirs),
        f"-I{header_dir}",
        *(str(src / s) for s in sources),
        "-o",
        str(out),
        "-lm",
    ]
    res = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if res.returncode != 0:
        raise PlantError(
            f"{info.path}: no binary for {info.binary_platform} (present: {list(info.platforms)}), "
            f"and compiling its sources failed:\n{res.stderr[-2000:]}"
        )
    log.info("compiled %s from sources/ (%s)", info.path.name, ", ".join(sources))
    return out


MAX_LIVE_UNPACKED_BYTES = 8 * 1024**3
"""At most this many bytes of FMU archives unpacked by this process at once (8 GiB): one FMU may
unpack to as much (inspection.MAX_UNPACKED_BYTES), and a plant per vehicle unpacks its own copy."""
_live: dict[Path, int] = {}  # unzipdir -> the bytes unpacked there, until release_unpacked
_live_lock = threading.Lock()


def release_unpacked(unzipdir: Path) -> None:
    """The FMU unpacked into ``unzipdir`` is gone (its directory removed): its bytes count no more."""
    with _live_lock:
        _live.pop(Path(unzipdir), None)


def _reserve(info: FMUInfo, unzipdir: Path, zf: zipfile.ZipFile) -> None:
    size = sum(i.file_size for i in zf.infolist())  # declared sizes bound what extraction writes
    with _live_lock:
        in_use = sum(_live.values())
        if in_use + size > MAX_LIVE_UNPACKED_BYTES:
            raise PlantError(
                f"{info.path}: unpacking it takes {size} bytes beside the {in_use} bytes of the FMUs this "
                f"process has unpacked already, more than the {MAX_LIVE_UNPACKED_BYTES // 1024**3} GiB at "
                f"once (each plant unpacks its own copy: fewer vehicles on this FMU, or a smaller FMU)"
            )
        _live[Path(unzipdir)] = size


def prepare_fmu(info: FMUInfo, unzipdir: Path) -> None:
    """Extract the FMU into unzipdir and make sure a binary for this platform is there; the bytes
    count against MAX_LIVE_UNPACKED_BYTES until ``release_unpacked(unzipdir)``."""
    with zipfile.ZipFile(info.path) as zf:
        _reserve(info, unzipdir, zf)
        for member in zf.infolist():  # one by one, so that a member that cannot be unpacked is named
            try:
                zf.extract(member, unzipdir)
            except OSError as exc:  # e.g. a member under a path that another member made a file
                raise PlantError(
                    f"{info.path}: its member {member.filename!r} cannot be unpacked: "
                    f"{exc.strerror or exc} (a malformed archive: two members on one path?)"
                ) from None
    if info.has_binary:
        return
    if info.has_sources:
        compile_sources(unzipdir, info)
        return
    raise PlantError(
        f"{info.path}: no binary for this platform ({info.binary_platform}); platforms present: "
        f"{list(info.platforms) or 'none'}; no sources/ to compile. Export the FMU for "
        f"{info.binary_platform} (linux64 / x86_64-linux) or with source code."
    )
