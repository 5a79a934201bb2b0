"""A plant that is an SSP system in a scenario: the keys beside `plant`, runs in-process and with
agent processes (byte-identical), scenarios/swap/case2_ssp.toml."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from orchestrator.runtime.master import run_scenario
from orchestrator.runtime.scenario import ScenarioError, load_scenario
from tests.test_distributed import agent_children

ROOT = Path(__file__).resolve().parent.parent
CASE2_SSP = ROOT / "scenarios" / "swap" / "case2_ssp.toml"


def _cut(sc, stop_time: float):
    return dataclasses.replace(sc, simulation=dataclasses.replace(sc.simulation, stop_time=stop_time))


def _write(tmp_path: Path, extra: str, plant: str = "auv-system") -> Path:
    text = CASE2_SSP.read_text(encoding="utf-8")
    text = text.replace(
        'name = "F1"\nrole = "follower"\nplant = "auv-system"',
        f'name = "F1"\nrole = "follower"\nplant = "{plant}"\n{extra}',
    )
    path = tmp_path / "s.toml"
    path.write_text(text, encoding="utf-8")
    return path


def test_case2_ssp_resolves_with_the_system_keys():
    sc = load_scenario(CASE2_SSP)
    by = {v.name: v for v in sc.vehicles}
    assert by["L"].plant == "auv5dof-fmi2" and by["L"].system == {}
    assert by["F1"].plant == "auv-system" and by["F1"].system == {"master": "gauss-seidel"}
    assert sc.to_dict()["vehicles"][1]["master"] == "gauss-seidel"


@pytest.mark.parametrize(
    ("extra", "plant", "expected"),
    [
        ('master = "seidel"', "auv-system", "master"),
        ('master = "jacobi"', "auv5dof-fmi2", "applies only to a plant that is an SSP system"),
        ('parameter_set = "heavy.txt"', "auv-system", "must be an .ssv file"),
    ],
)
def test_bad_system_keys_are_refused(tmp_path, extra, plant, expected):
    with pytest.raises(ScenarioError, match=expected):
        load_scenario(_write(tmp_path, extra, plant))


def test_a_parameter_set_and_jacobi_change_the_plant(tmp_path):
    """The heavy variant (gauss-seidel) and the jacobi master each change F1's rows. (Jacobi starts
    every connection at 0.0, as FMPy does, and delays each by a step: F1's sensors read 0 at the first
    step, so a closed loop on this system wants gauss-seidel; docs/plants.md.)"""
    base = run_scenario(_cut(load_scenario(CASE2_SSP), 1.0), agents="inprocess", out_dir=tmp_path / "base")
    assert base.completed
    rows = (tmp_path / "base" / "timeseries.csv").read_text().splitlines()
    for extra, stop in (('parameter_set = "resources/heavy.ssv"', 1.0), ('master = "jacobi"', 0.05)):
        sc = _cut(load_scenario(_write(tmp_path, extra)), stop)
        out = tmp_path / extra.split()[0]
        res = run_scenario(sc, agents="inprocess", out_dir=out)
        assert res.completed, res.stopped_reason
        got = (out / "timeseries.csv").read_text().splitlines()
        assert got[0] == rows[0] and got[1:] != rows[1 : len(got)], extra


def test_unknown_parameter_set_member_is_refused_on_opening(tmp_path):
    sc = _cut(load_scenario(_write(tmp_path, 'parameter_set = "resources/nosuch.ssv"')), 0.1)
    with pytest.raises(ScenarioError, match=r"vehicle F1: .*nosuch\.ssv"):  # refused input: exit 2
        run_scenario(sc, agents="inprocess", out_dir=tmp_path / "run")
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert not summary["completed"] and "nosuch.ssv" in summary["stopped_reason"]


@pytest.mark.multiprocess
@pytest.mark.slow
@pytest.mark.timeout(600)
def test_case2_ssp_in_processes_matches_in_process_bit_for_bit(tmp_path):
    sc = _cut(load_scenario(CASE2_SSP), 3.0)
    a = run_scenario(sc, agents="inprocess", out_dir=tmp_path / "in")
    b = run_scenario(sc, agents="processes", out_dir=tmp_path / "pr")
    assert a.completed and b.completed, (a.stopped_reason, b.stopped_reason)
    for f in ("timeseries.csv", "messages.csv"):
        assert (tmp_path / "in" / f).read_bytes() == (tmp_path / "pr" / f).read_bytes(), f
    assert agent_children() == []
