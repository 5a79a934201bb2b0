"""``auv-cosim build-kernels`` (orchestrator/runtime/build_kernels.py, agents/aot.py ``ensure``):
the ahead-of-time modules reported present, built, or failed with the cause and its record; a
recorded failure reported without a build, ``--rebuild`` trying again; the exit status says which.

The quick tests use the ordinary cache (where the modules are built on first use anyway) or a cache
holding only failure records (no build); the builds into an empty cache are a slow test."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from agents import aot
from orchestrator import cli
from orchestrator.runtime import build_kernels

ROOT = Path(__file__).resolve().parents[1]


def _lines(out: str) -> dict[str, str]:
    """{module label: the rest of its line} of the verb's output."""
    rows = {}
    for line in out.splitlines():
        for label, _ in build_kernels.MODULES:
            if line.startswith(label + " "):
                rows[label] = line[len(label) :].strip()
    return rows


def test_every_module_is_on_disk_after_the_verb_and_present_the_second_time(capsys, monkeypatch):
    monkeypatch.delenv(aot.COMPILED_ENV, raising=False)
    assert cli.main(["build-kernels"]) == 0
    first = _lines(capsys.readouterr().out)
    assert set(first) == {label for label, _ in build_kernels.MODULES}
    for text in first.values():
        assert text.split()[1] in ("present:", "built"), text
        assert Path(text.rsplit(": ", 1)[1]).is_file(), text
    assert cli.main(["build-kernels"]) == 0
    second = _lines(capsys.readouterr().out)
    for label, spec in build_kernels.MODULES:
        name = f"{spec.prefix}_{aot.digest(spec)}"
        assert second[label].startswith(f"{name}  present: "), second[label]
        assert second[label].endswith(first[label].rsplit(": ", 1)[1])  # the same file


def test_a_recorded_failure_is_reported_without_a_build(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    monkeypatch.delenv(aot.COMPILED_ENV, raising=False)
    cache = tmp_path / aot.CACHE_SUBDIR
    cache.mkdir()
    records = {}
    for label, spec in build_kernels.MODULES:
        record = cache / f"{spec.prefix}_{aot.digest(spec)}.failed"
        record.write_text(f"CompileError: no compiler for the {label}\n")
        records[label] = record

    def no_build(*args):
        raise AssertionError("a recorded failure must not be built again without --rebuild")

    monkeypatch.setattr(aot, "build", no_build)
    assert cli.main(["build-kernels"]) == 1
    captured = capsys.readouterr()
    rows = _lines(captured.out)
    for label, record in records.items():
        assert f"failed: CompileError: no compiler for the {label} (recorded in {record})" in rows[label]
    assert "--rebuild tries again" in captured.err
    assert not list(cache.glob("*.so"))


def test_a_failed_build_is_recorded_and_exits_1(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    monkeypatch.delenv(aot.COMPILED_ENV, raising=False)

    def failing(spec, name, path):
        raise OSError(f"cc: not found (building {name})")

    monkeypatch.setattr(aot, "build", failing)
    assert cli.main(["build-kernels"]) == 1
    rows = _lines(capsys.readouterr().out)
    for label, spec in build_kernels.MODULES:
        name = f"{spec.prefix}_{aot.digest(spec)}"
        record = tmp_path / aot.CACHE_SUBDIR / f"{name}.failed"
        cause = f"OSError: cc: not found (building {name})"
        assert rows[label] == f"{name}  failed: {cause} (recorded in {record})"
        assert record.read_text().startswith("OSError: cc: not found")
    assert aot.load(build_kernels.MODULES[0][1]) is None  # a run goes to the JIT kernels at once


def test_a_bad_compiled_switch_is_refused_with_the_valid_values(capsys, monkeypatch):
    monkeypatch.setenv(aot.COMPILED_ENV, "fast")
    assert cli.main(["build-kernels"]) == 2
    err = capsys.readouterr().err
    assert "'fast' is not valid; valid: aot, jit" in err


def test_with_the_jit_switch_the_modules_are_built_and_a_note_says_runs_skip_them(capsys, monkeypatch):
    monkeypatch.setenv(aot.COMPILED_ENV, "jit")
    assert cli.main(["build-kernels"]) == 0
    out = capsys.readouterr().out
    assert "runs use numba's JIT kernels" in out
    assert len(_lines(out)) == len(build_kernels.MODULES)


def _verb(cache: Path, *args: str, **env: str) -> subprocess.CompletedProcess:
    environ = {**os.environ, "NUMBA_CACHE_DIR": str(cache), **env}
    environ.pop(aot.COMPILED_ENV, None)
    return subprocess.run(
        [sys.executable, "-m", "orchestrator.cli", "build-kernels", *args],
        cwd=ROOT,
        env=environ,
        capture_output=True,
        text=True,
        timeout=900,
    )


@pytest.mark.slow
def test_an_empty_cache_builds_then_reports_present_and_rebuild_replaces_a_failure(tmp_path):
    """Without a C compiler the builds fail (exit 1, recorded); --rebuild with one builds both
    (the records gone); the next call finds them present; a run then builds nothing."""
    no_cc = _verb(tmp_path, CC="/nonexistent/cc")
    assert no_cc.returncode == 1, no_cc.stderr
    rows = _lines(no_cc.stdout)
    assert all(" failed: " in text for text in rows.values()) and len(rows) == 2, no_cc.stdout
    cache = tmp_path / aot.CACHE_SUBDIR
    assert len(list(cache.glob("*.failed"))) == 2
    built = _verb(tmp_path, "--rebuild")
    assert built.returncode == 0, built.stderr
    rows = _lines(built.stdout)
    assert all(" built in " in text for text in rows.values()) and len(rows) == 2, built.stdout
    assert not list(cache.glob("*.failed")) and len(list(cache.glob("*.so"))) == 2
    again = _verb(tmp_path)
    assert again.returncode == 0 and all(" present: " in t for t in _lines(again.stdout).values())
    scenario = "scenarios/paper/case2_event.toml"
    out = str(tmp_path / "run")
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "orchestrator.cli",
            "run",
            scenario,
            "--agents",
            "inprocess",
            "--out",
            out,
            "--no-progress",
        ],
        cwd=ROOT,
        env={**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)},
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert run.returncode == 0, run.stderr
    assert "building" not in run.stderr, run.stderr


def test_a_run_builds_the_missing_modules_first_and_says_so(tmp_path, monkeypatch):
    """A first run on a machine (an empty cache): `run` builds the modules before it starts the
    agents, saying so, instead of each agent process waiting in silence; the next run says
    nothing, nor does one that does not use the ahead-of-time kernels. (The build itself is the
    slow path of the tests above; here it writes a stand-in file.)"""
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    monkeypatch.delenv(aot.COMPILED_ENV, raising=False)
    monkeypatch.delenv("AUV_COSIM_AGENT_KERNEL", raising=False)
    built = []
    monkeypatch.setattr(
        aot, "build", lambda spec, name, path: (built.append(name), Path(path).write_bytes(b""))
    )
    said: list[str] = []
    build_kernels.prepare(said.append)
    assert len(built) == len(build_kernels.MODULES) == len(said) // 2
    assert said[0].startswith("building the agent kernels ahead of time (once per machine and version")
    assert said[1].startswith("agent kernels: built in ")
    said.clear()
    build_kernels.prepare(said.append)
    assert said == []  # on disk now
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "other"))
    monkeypatch.setenv("AUV_COSIM_AGENT_KERNEL", "reference")
    build_kernels.prepare(said.append)
    assert said == [] and len(built) == len(build_kernels.MODULES)
