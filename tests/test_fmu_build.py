"""fmus/build.py: the archives it writes, build on demand, and its errors."""

from __future__ import annotations

import ctypes
import hashlib
import shutil
import subprocess
import zipfile
from pathlib import Path
from xml.etree import ElementTree

import pytest

from fmus import build, builder
from orchestrator.fmi import compile as fmi_compile


def test_validate_fmu_finds_zero_problems(auv_fmu) -> None:
    from fmpy.validation import validate_fmu

    problems = validate_fmu(str(auv_fmu))
    print(auv_fmu.name, "validate_fmu:", problems)
    assert problems == []


def test_archive_layout(auv_fmu2, auv_fmu3) -> None:
    from fmpy import read_model_description
    from fmpy.model_description import read_build_description

    for path, platform_dir in ((auv_fmu2, "linux64"), (auv_fmu3, "x86_64-linux")):
        md = read_model_description(str(path))
        assert md.modelExchange is not None and md.coSimulation is not None
        assert md.modelExchange.modelIdentifier == md.coSimulation.modelIdentifier == "AUV5DOF"
        assert md.numberOfContinuousStates == 10
        names = set(zipfile.ZipFile(path).namelist())
        assert f"binaries/{platform_dir}/AUV5DOF.so" in names
        assert {"sources/model.c", "sources/config.h", "sources/model.h", "sources/cosimulation.c"} <= names
        c_files = sorted(n.removeprefix("sources/") for n in names if n.endswith(".c"))
        if md.fmiVersion == "2.0":
            root = ElementTree.fromstring(zipfile.ZipFile(path).read("modelDescription.xml"))
            for kind in ("ModelExchange", "CoSimulation"):
                assert sorted(f.get("name") for f in root.find(kind).iter("File")) == c_files
            assert "sources/fmi3Functions.c" not in names
        else:
            (config,) = read_build_description(str(path))
            assert sorted(config.sourceFileSets[0].sourceFiles) == c_files
            assert "sources/fmi2Functions.c" not in names


def test_sources_recompile_into_a_working_binary(auv_fmu2, auv_fmu3, tmp_path: Path) -> None:
    """Another tool can rebuild the binary from sources/ alone (the listing in the archive)."""
    from fmpy.model_description import read_build_description

    cc = fmi_compile.find_compiler()
    for path, version in ((auv_fmu2, "2.0"), (auv_fmu3, "3.0")):
        root = tmp_path / path.stem
        zipfile.ZipFile(path).extractall(root)
        if version == "2.0":
            model = ElementTree.parse(root / "modelDescription.xml").getroot()
            c_files = [f.get("name") for f in model.find("CoSimulation").iter("File")]
            defines: list[str] = []
        else:
            (config,) = read_build_description(str(root))
            c_files = config.sourceFileSets[0].sourceFiles
            defines = [f"-D{d.name}={d.value}" for d in config.sourceFileSets[0].preprocessorDefinitions]
        so = root / "rebuilt.so"
        subprocess.run(
            [cc, "-shared", "-fPIC", "-O2", *defines, "-o", str(so), *c_files, "-lm"],
            cwd=root / "sources",
            check=True,
        )
        lib = ctypes.CDLL(str(so))
        get_version = getattr(lib, f"fmi{version[0]}GetVersion")
        get_version.restype = ctypes.c_char_p
        assert get_version().decode() == version


def test_build_is_reproducible(tmp_path: Path) -> None:
    a = builder.build_fmu(build.AUV5DOF_DIR, 2, tmp_path / "a")
    b = builder.build_fmu(build.AUV5DOF_DIR, 2, tmp_path / "b")
    assert hashlib.sha256(a.read_bytes()).digest() == hashlib.sha256(b.read_bytes()).digest()


def _copied_plant(tmp_path: Path, fmi_version: int = 2) -> tuple[Path, builder.BuiltinPlant]:
    model_dir = tmp_path / "auv5dof"
    shutil.copytree(build.AUV5DOF_DIR, model_dir, ignore=shutil.ignore_patterns("modelica"))
    return model_dir, builder.c_plant(model_dir, fmi_version, model_dir / "auv5dof.map.toml")


def test_ensure_rebuilds_only_when_a_source_changes(tmp_path: Path) -> None:
    model_dir, plant = _copied_plant(tmp_path)
    out = tmp_path / "out"
    fmu = builder.ensure_plant(plant, out)
    stamp = fmu.with_name(fmu.name + ".stamp").read_text()
    first = fmu.stat().st_mtime_ns

    assert builder.ensure_plant(plant, out) == fmu
    assert fmu.stat().st_mtime_ns == first  # up to date: not rebuilt

    with open(model_dir / "model.c", "a") as f:
        f.write("\n/* a change */\n")
    assert not builder.is_up_to_date(plant, out)
    assert builder.ensure_plant(plant, out) == fmu
    assert fmu.with_name(fmu.name + ".stamp").read_text() != stamp
    assert b"/* a change */" in zipfile.ZipFile(fmu).read("sources/model.c")

    fmu.unlink()  # missing: rebuilt
    assert builder.ensure_plant(plant, out).is_file()


def test_ensure_built_by_name(tmp_path: Path) -> None:
    path = build.ensure_built("auv5dof-fmi3", tmp_path)
    assert path == tmp_path / "auv5dof-fmi3.fmu" and path.is_file()
    assert builder.is_up_to_date(build.BUILTIN_PLANTS["auv5dof-fmi3"], tmp_path)
    assert build.builtin_map("auv5dof-fmi3").is_file()
    with pytest.raises(KeyError, match="auv5dof-fmi2"):
        build.ensure_built("no-such-plant", tmp_path)


def test_compile_error_shows_the_compiler_output(tmp_path: Path) -> None:
    model_dir, _ = _copied_plant(tmp_path)
    with open(model_dir / "model.c", "a") as f:
        f.write("\nthis is not C;\n")
    with pytest.raises(builder.BuildError, match=r"(?s)compiling AUV5DOF\.so failed.*model\.c.*error"):
        builder.build_fmu(model_dir, 3, tmp_path / "out")


def test_missing_compiler_is_a_clear_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CC", "no-such-compiler-anywhere")
    with pytest.raises(fmi_compile.CompilerNotFoundError, match=r"no-such-compiler-anywhere.*set CC"):
        fmi_compile.find_compiler()


def test_bad_model_directory_is_named(tmp_path: Path) -> None:
    with pytest.raises(builder.BuildError, match=f"{tmp_path}.*model.c is missing"):
        builder.build_fmu(tmp_path, 2, tmp_path / "out")
    with pytest.raises(builder.BuildError, match="fmi_version = 4"):
        builder.build_fmu(build.AUV5DOF_DIR, 4, tmp_path / "out")


def test_default_out_dir_is_a_user_cache(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv(builder.ENV_FMU_DIR, str(tmp_path / "mine"))
    assert builder.default_out_dir() == tmp_path / "mine"
    monkeypatch.delenv(builder.ENV_FMU_DIR)
    monkeypatch.delenv("XDG_CACHE_HOME", raising=False)
    assert builder.default_out_dir() == Path.home() / ".cache" / "auv-cosim" / "fmus"
    assert not builder.default_out_dir().is_relative_to(builder.FMUS_DIR.parent)


def test_cli_build_fmus_prints_the_paths(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The verb's own parser and main (orchestrator/cli.py wires them as `auv-cosim build-fmus`)."""
    import argparse

    parser = argparse.ArgumentParser(prog="auv-cosim build-fmus")
    build.add_arguments(parser)
    args = parser.parse_args(["--out", str(tmp_path), "auv5dof-fmi2", "auv5dof-fmi3"])
    assert build.main(args) == 0
    printed = capsys.readouterr().out.split()
    assert printed == [str(tmp_path / "auv5dof-fmi2.fmu"), str(tmp_path / "auv5dof-fmi3.fmu")]
    assert all(Path(p).is_file() for p in printed)
    assert build.main(parser.parse_args(["--out", str(tmp_path), "nope"])) == 2
    assert "unknown plant(s) nope" in capsys.readouterr().err
