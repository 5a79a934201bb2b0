"""The scale scenarios (scenarios/scale/): 1 leader and 15 / 31 followers in ranks on the case-1 path
with the case-2 disturbances and the paper's dynamic trigger; every follower ends within 0.5 m of its
formation slot, and the follower topology is connected."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from orchestrator.common import SCENARIOS_DIR
from orchestrator.runtime.master import run_scenario
from orchestrator.runtime.scenario import load_scenario

BOUND_M = 0.5
FLEETS = {"fleet16": 15, "fleet32": 31}


def _connected(nodes: set[str], links: list[tuple[str, str]]) -> bool:
    adjacency = {n: set() for n in nodes}
    for a, b in links:
        adjacency[a].add(b)
        adjacency[b].add(a)
    seen, todo = set(), [next(iter(nodes))]
    while todo:
        n = todo.pop()
        if n not in seen:
            seen.add(n)
            todo.extend(adjacency[n] - seen)
    return seen == nodes


@pytest.mark.parametrize("name", FLEETS)
def test_fleet_file_is_ranked_and_its_follower_topology_connected(name):
    raw = tomllib.loads((SCENARIOS_DIR / "scale" / f"{name}.toml").read_text())
    followers = {v["name"] for v in raw["vehicles"] if v["role"] == "follower"}
    assert len(followers) == FLEETS[name]
    assert raw["simulation"]["stop_time"] == 60.0
    assert raw["agent"]["follower"]["trigger"]["type"] == "dynamic"
    pairs = [tuple(lk["between"]) for lk in raw["topology"]["links"]]
    follower_pairs = [p for p in pairs if set(p) <= followers]
    assert _connected(followers, follower_pairs)


def test_the_connectivity_check_sees_a_split_fleet():
    assert not _connected({"F1", "F2", "F3"}, [("F1", "F2")])
    assert _connected({"F1", "F2", "F3"}, [("F1", "F2"), ("F3", "F2")])


@pytest.mark.slow
@pytest.mark.parametrize("name", FLEETS)
def test_every_follower_ends_within_half_a_metre_of_its_slot(name, tmp_path: Path):
    scenario = load_scenario(SCENARIOS_DIR / "scale" / f"{name}.toml")
    result = run_scenario(scenario, out_dir=tmp_path / name, agents="inprocess")
    assert result.summary["completed"], result.summary["stopped_reason"]
    final = {
        n: v["formation_error_final_m"]
        for n, v in result.summary["vehicles"].items()
        if v["role"] == "follower"
    }
    assert len(final) == FLEETS[name]
    assert max(final.values()) < BOUND_M, final
