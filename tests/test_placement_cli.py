"""Agent placement as a user asks for it: `auv-cosim run --agents-per-process N` and a scenario's
`[hosting] groups`, validated at load, and byte-identical results for every placement."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from orchestrator.common import SCENARIOS_DIR
from orchestrator.runtime.master import run_scenario
from orchestrator.runtime.scenario import ScenarioError, load_scenario

QUICK = SCENARIOS_DIR / "examples" / "quick_formation.toml"
CLI = str(Path(sys.executable).with_name("auv-cosim"))


def with_hosting(tmp_path: Path, table: str) -> Path:
    text = QUICK.read_text() + "\n[hosting]\n" + table + "\n"
    path = tmp_path / "placed.toml"
    path.write_text(text)
    return path


def test_hosting_groups_are_loaded_and_resolved(tmp_path):
    scenario = load_scenario(with_hosting(tmp_path, 'groups = [["F2", "L"], ["F1"]]'))
    assert scenario.hosting_groups == (("F2", "L"), ("F1",))
    assert '[hosting]\ngroups = [\n    [\n        "F2",' in scenario.resolved_toml()
    assert "[hosting]" not in load_scenario(QUICK).resolved_toml()  # absent: the bytes as before


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ('groups = [["L", "F1"]]', "F2"),  # a vehicle left out
        ('groups = [["L", "F1"], ["F1", "F2"]]', "F1"),  # a vehicle twice
        ('groups = [["L", "F1", "F9"], ["F2"]]', "F9"),  # unknown
        ('group = [["L", "F1", "F2"]]', "unknown key"),
    ],
)
def test_bad_hosting_groups_name_the_key_and_the_vehicle(tmp_path, table, message):
    with pytest.raises(ScenarioError) as info:
        load_scenario(with_hosting(tmp_path, table))
    text = str(info.value)
    assert "hosting." in text and message in text and "placed.toml" in text


def test_agents_per_process_is_only_for_processes(tmp_path):
    out = subprocess.run(
        [
            CLI,
            "run",
            str(QUICK),
            "--agents",
            "inprocess",
            "--agents-per-process",
            "2",
            "--out",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 2 and "--agents-per-process" in out.stderr
    with pytest.raises(ValueError, match="only for agents='processes'"):
        run_scenario(load_scenario(QUICK), agents="inprocess", out_dir=tmp_path / "x", agents_per_process=2)


@pytest.mark.multiprocess
@pytest.mark.timeout(300)
def test_every_placement_gives_the_in_process_bytes(tmp_path):
    run_scenario(load_scenario(QUICK), agents="inprocess", out_dir=tmp_path / "inprocess")
    runs = {
        "per-2": [CLI, "run", str(QUICK), "--agents", "processes", "--agents-per-process", "2"],
        "all-in-one": [CLI, "run", str(QUICK), "--agents", "processes", "--agents-per-process", "8"],
        "scenario-groups": [
            CLI,
            "run",
            str(with_hosting(tmp_path, 'groups = [["F2", "L"], ["F1"]]')),
            "--agents",
            "processes",
        ],
    }
    for name, argv in runs.items():
        done = subprocess.run(
            [*argv, "--out", str(tmp_path / name), "--no-progress"],
            capture_output=True,
            text=True,
            timeout=240,
        )
        assert done.returncode == 0, done.stderr[-2000:]
        for f in ("timeseries.csv", "messages.csv"):
            assert (tmp_path / name / f).read_bytes() == (tmp_path / "inprocess" / f).read_bytes(), (name, f)
    logs = {name: sorted(p.name for p in (tmp_path / name / "agents").glob("*.log")) for name in runs}
    assert logs == {
        "per-2": ["agent-F2.log", "agent-L+F1.log"],
        "all-in-one": ["agent-L+F1+F2.log"],
        "scenario-groups": ["agent-F1.log", "agent-F2+L.log"],
    }
