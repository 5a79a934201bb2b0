"""Reading an FMU is limited to regular files of a sane size (orchestrator.fmi.inspection.check_fmu_file):
a device, a FIFO, a directory or a symlink to one is refused by every opener without being read."""

from __future__ import annotations

import os
import threading
from pathlib import Path

import pytest

from orchestrator.cli import main
from orchestrator.fmi import inspection
from orchestrator.fmi.inspection import MAX_FMU_BYTES, check_fmu_file, inspect_fmu
from orchestrator.fmi.loader import open_fmu, open_plant
from orchestrator.fmi.plant import PlantError

AUV_MAP = Path(__file__).resolve().parents[1] / "fmus" / "auv5dof" / "auv5dof.map.toml"


def run_cli(argv: list[str], capsys) -> tuple[int, str]:
    """Run the CLI in a thread with a deadline: a FIFO that blocks the read fails the test, not CI."""
    result: list[int] = []
    worker = threading.Thread(target=lambda: result.append(main(argv)), daemon=True)
    worker.start()
    worker.join(60)
    assert not worker.is_alive(), f"{argv} did not return (blocked reading a special file?)"
    return result[0], capsys.readouterr().err


@pytest.fixture
def specials(tmp_path: Path) -> dict[str, Path]:
    """A directory, /dev/zero, an .fmu symlink to it and a FIFO named x.fmu."""
    fifo = tmp_path / "x.fmu"
    os.mkfifo(fifo)
    link = tmp_path / "zero.fmu"
    link.symlink_to("/dev/zero")
    (tmp_path / "dir.fmu").mkdir()
    return {
        "directory": tmp_path / "dir.fmu",
        "character device": Path("/dev/zero"),
        "symlink": link,
        "FIFO": fifo,
    }


@pytest.mark.parametrize("kind", ["directory", "character device", "symlink", "FIFO"])
def test_special_files_are_refused_by_every_verb(specials, kind, capsys):
    path = specials[kind]
    expected = {"symlink": "a character device", "FIFO": "a FIFO"}.get(kind, f"a {kind}")
    for argv in (
        ["fmu", "inspect", str(path)],
        ["fmu", "simulate", str(path)],
        ["fmu", "check", str(path), "--map", str(AUV_MAP)],
    ):
        code, err = run_cli(argv, capsys)
        assert code == 2, (argv, code, err)
        assert f"{path}: not a regular file" in err and expected in err, (argv, err)
        assert "Traceback" not in err and "not found" not in err
    if kind == "symlink":
        with pytest.raises(PlantError, match="a symbolic link to /dev/zero"):
            check_fmu_file(path)


def test_openers_check_the_file(specials):
    for path in specials.values():
        for opener in (
            lambda p: inspect_fmu(p),
            lambda p: open_fmu(p, step=0.1),
            lambda p: open_plant(p, AUV_MAP, name="v", step=0.1),
        ):
            with pytest.raises(PlantError, match="not a regular file"):
                opener(path)


def test_missing_and_oversized_files(tmp_path, monkeypatch):
    with pytest.raises(PlantError, match="FMU file not found"):
        check_fmu_file(tmp_path / "nope.fmu")
    dangling = tmp_path / "dangling.fmu"
    dangling.symlink_to(tmp_path / "gone.fmu")
    with pytest.raises(PlantError, match="FMU file not found"):
        check_fmu_file(dangling)
    assert MAX_FMU_BYTES == 2 * 1024**3
    big = tmp_path / "big.fmu"
    with big.open("wb") as f:  # sparse: 1 MiB + 1 byte on the size limit lowered to 1 MiB
        f.truncate(1024**2 + 1)
    monkeypatch.setattr(inspection, "MAX_FMU_BYTES", 1024**2)
    with pytest.raises(
        PlantError, match=r"big\.fmu: 1048577 bytes, more than the 1 MiB an FMU file may have"
    ):
        inspect_fmu(big)


def test_zip_members_are_limited(tmp_path, monkeypatch):
    import zipfile

    fmu = tmp_path / "bomb.fmu"
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("modelDescription.xml", "<" + " " * (2 * 1024**2) + "/>")
    monkeypatch.setattr(inspection, "MAX_XML_BYTES", 1024**2)
    with pytest.raises(
        PlantError, match=r"modelDescription\.xml unpacks to 2097155 bytes, more than the 1 MiB"
    ):
        inspect_fmu(fmu)
    monkeypatch.setattr(inspection, "MAX_XML_BYTES", 8 * 1024**2)
    monkeypatch.setattr(inspection, "MAX_UNPACKED_BYTES", 1024**2)
    with pytest.raises(PlantError, match=r"the archive unpacks to 2097155 bytes, more than the 1 MiB"):
        inspect_fmu(fmu)
