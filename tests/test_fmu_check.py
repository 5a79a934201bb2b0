"""`auv-cosim fmu check`: the checklist on the reference FMU, on the REMUS-100 FMU, and on bad maps."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import pytest

from orchestrator.fmi import check as fmu_check

ROOT = Path(__file__).resolve().parent.parent
REMUS_MAP = ROOT / "fmus" / "remus100" / "remus100.map.toml"
REFERENCE_MAP = ROOT / "fmus" / "auv5dof" / "auv5dof.map.toml"
ITEMS = ["map", "variables", "load", "open loop", "closed loop"]


@pytest.fixture(scope="module")
def remus_fmu() -> Path:
    from fmus.build import ensure_built

    return ensure_built("remus100")


@pytest.fixture(scope="module")
def reference_fmu() -> Path:
    from fmus.build import ensure_built

    return ensure_built("auv5dof-fmi2")


def run_cli(argv: list[str], capsys) -> tuple[int, str]:
    parser = argparse.ArgumentParser()
    fmu_check.add_arguments(parser)
    code = fmu_check.main(parser.parse_args(argv))
    return code, capsys.readouterr().out


def statuses(out: str) -> dict[str, str]:
    found = re.findall(r"\[(PASS|FAIL|SKIP)\] (\w+(?: \w+)?)", out)
    return {name: status for status, name in found}


def test_remus_passes_every_item(remus_fmu, tmp_path, capsys):
    png = tmp_path / "remus_step.png"
    code, out = run_cli([str(remus_fmu), "--map", str(REMUS_MAP), "--plot", str(png)], capsys)
    assert code == 0, out
    assert statuses(out) == dict.fromkeys(ITEMS, "PASS")
    assert png.stat().st_size > 10_000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "PASS: this FMU with this map can serve as a plant" in out


def test_reference_fmu_passes_every_item(reference_fmu, tmp_path):
    if not REFERENCE_MAP.is_file():
        pytest.skip(f"the reference map {REFERENCE_MAP.name} is not there yet")
    items = fmu_check.check_fmu(reference_fmu, REFERENCE_MAP, plot=tmp_path / "ref.png")
    assert [(i.name, i.status) for i in items] == [(n, "PASS") for n in ITEMS], [i.detail for i in items]
    closed = items[-1].data
    assert closed["error_end"] < 0.5 * closed["error_start"]
    assert items[3].data["u_end"] > 0.5  # 20 N of thrust against the paper's surge damping


def test_closed_loop_numbers_on_remus(remus_fmu):
    items = {i.name: i for i in fmu_check.check_fmu(remus_fmu, REMUS_MAP)}
    closed, step = items["closed loop"].data, items["open loop"].data
    assert closed["error_start"] == pytest.approx((1.0**2 + 0.2**2) ** 0.5)
    assert closed["error_end"] < 0.5 * closed["error_start"]
    assert step["u_end"] > 1.0 and step["max_theta"] < 0.2


def test_absent_variable_fails_clearly(remus_fmu, tmp_path, capsys):
    bad = tmp_path / "typo.map.toml"
    bad.write_text(REMUS_MAP.read_text().replace('"auv.body.u"', '"auv.body.speed_u"'))
    code, out = run_cli([str(remus_fmu), "--map", str(bad), "--plot", str(tmp_path / "x.png")], capsys)
    assert code == 1
    got = statuses(out)
    assert got["map"] == "PASS" and got["variables"] == "FAIL"
    assert [got[n] for n in ("load", "open loop", "closed loop")] == ["SKIP"] * 3
    line = next(x for x in out.splitlines() if "[FAIL] variables" in x)
    assert "[measurement] u" in line and "'auv.body.speed_u' does not exist" in line
    assert "auv.body.u" in line.split("close matches")[1]  # the near match is offered
    assert not (tmp_path / "x.png").exists()


def test_wrong_causality_fails(remus_fmu, tmp_path):
    bad = tmp_path / "causality.map.toml"
    bad.write_text(
        REMUS_MAP.read_text().replace(
            'tau_u = { variable = "auv.thruster.tau_u" }', 'tau_u = { variable = "auv.body.u" }'
        )
    )
    items = {i.name: i for i in fmu_check.check_fmu(remus_fmu, bad)}
    detail = items["variables"].detail
    assert items["variables"].status == "FAIL"
    assert "causality 'output'" in detail and "auv.thruster.tau_u" in detail


def test_invalid_map_fails_first_item(remus_fmu, tmp_path):
    bad = tmp_path / "incomplete.map.toml"
    text = REMUS_MAP.read_text().replace("missing = []\n", "")
    bad.write_text(text.replace('tau_d3 = { variable = "auv.disturbance.tau_d3" }\n', ""))
    items = fmu_check.check_fmu(remus_fmu, bad)
    assert [i.status for i in items] == ["FAIL", "SKIP", "SKIP", "SKIP", "SKIP"]
    assert "tau_d3" in items[0].detail and "missing" in items[0].detail


def test_me_interface_is_refused_for_a_cs_only_fmu(remus_fmu):
    items = {i.name: i for i in fmu_check.check_fmu(remus_fmu, REMUS_MAP, interface="me")}
    assert items["load"].status == "FAIL" and "'me'" in items["load"].detail
    assert items["closed loop"].status == "SKIP"


# ------------------------------------------------------------------ every problem; no map; draft maps


def test_every_absent_variable_is_listed(remus_fmu, tmp_path, capsys):
    bad = tmp_path / "typos.map.toml"
    text = REMUS_MAP.read_text().replace('"auv.body.u"', '"auv.body.speed_u"')
    bad.write_text(text.replace('"auv.rudder.tau_r"', '"rudder.tau"').replace('"auv.body.q"', '"auv.q"'))
    code, out = run_cli([str(remus_fmu), "--map", str(bad)], capsys)
    assert code == 1 and statuses(out)["variables"] == "FAIL"
    detail = out.split("[FAIL] variables", 1)[1].split("[SKIP]", 1)[0]
    assert "3 problems" in detail
    for key, name in (
        ("[measurement] u", "auv.body.speed_u"),
        ("[measurement] q", "auv.q"),
        ("[command] tau_r", "rudder.tau"),
    ):
        assert f"{key}: variable {name!r} does not exist" in detail, detail


def test_without_a_map_says_how_to_write_one(remus_fmu, capsys):
    parser = argparse.ArgumentParser()
    fmu_check.add_arguments(parser)
    assert fmu_check.main(parser.parse_args([str(remus_fmu)])) == 2
    err = capsys.readouterr().err
    assert "--map MAP" in err and "docs/interface-maps.md" in err
    assert f"auv-cosim fmu check {remus_fmu} --draft-map remus100.map.toml" in err


def bindings(path: Path, sections=("measurement", "command", "disturbance", "initial")) -> dict:
    from orchestrator.fmi.interface_map import load_interface_map

    imap = load_interface_map(path)
    out = {}
    for sec in sections:
        value = getattr(imap, sec)
        items = value.values() if isinstance(value, dict) else value
        out[sec] = sorted((b.canonical, b.variable, round(b.scale, 15), b.offset) for b in items)
    out["missing"] = imap.missing
    return out


def test_draft_map_of_remus_is_its_shipped_map(remus_fmu, tmp_path, capsys):
    """Hierarchical names (auv.body.x), angles and rates in degrees, initial-state parameters."""
    draft = tmp_path / "remus.map.toml"
    code, out = run_cli([str(remus_fmu), "--draft-map", str(draft)], capsys)
    assert code == 0 and f"wrote {draft}" in out and "to fill in" not in out
    assert bindings(draft) == bindings(REMUS_MAP)
    assert "unit deg -> rad" in draft.read_text() and "unit deg/s -> rad/s" in draft.read_text()
    parser = argparse.ArgumentParser()
    fmu_check.add_arguments(parser)
    assert fmu_check.main(parser.parse_args([str(remus_fmu), "--draft-map", str(draft)])) == 2
    assert "exists (not overwritten)" in capsys.readouterr().err


def test_draft_map_of_the_reference_fmu_passes_the_check(reference_fmu, tmp_path, capsys):
    draft = tmp_path / "ref.map.toml"
    assert run_cli([str(reference_fmu), "--draft-map", str(draft)], capsys)[0] == 0
    assert bindings(draft, ("measurement", "command", "disturbance")) == bindings(
        REFERENCE_MAP, ("measurement", "command", "disturbance")
    )
    items = fmu_check.check_fmu(reference_fmu, draft, open_loop_time=2.0, closed_loop_time=2.0)
    assert [i.status for i in items[:3]] == ["PASS"] * 3, items


def test_draft_map_of_mworks_names_and_rumoca_vectors(tmp_path, capsys):
    """MWORKS-style names (auv.body.v[1], auv.body.omega[3], thruster.tau_u) and a Modelica model's
    vectors (eta[1], nu[4], tau[2], tau_d[5]) are found; what is not there is left to fill in."""
    from orchestrator.fmi.draft_map import draft_map_text
    from tests.fixtures.plant_fixtures import MWORKS_NAMES

    class Var:
        def __init__(self, name, causality, unit=None):
            self.name, self.causality, self.unit, self.type = name, causality, unit, "Real"
            self.declaredType, self.shape = None, ()

    class MD:
        def __init__(self, variables):
            self.modelVariables = variables

    mworks = [Var(n, "input" if k.startswith("tau") else "output") for k, n in MWORKS_NAMES.items()]
    mworks += [Var(f"tau_d{i}", "input") for i in range(1, 6)] + [Var("auv.body.phi", "output")]
    text, todo = draft_map_text(MD(mworks), "m.fmu", "m.map.toml")
    path = tmp_path / "m.map.toml"
    path.write_text(text)
    got = {c: v for c, v, _, _ in bindings(path)["measurement"] + bindings(path)["command"]}
    assert got == MWORKS_NAMES and todo == []

    vectors = [Var(f"eta[{i}]", "output") for i in range(1, 6)] + [
        Var(f"nu[{i}]", "output") for i in range(1, 5)
    ]
    vectors += [Var(f"tau[{i}]", "input") for i in range(1, 4)] + [Var("tau_d[1]", "input")]
    text, todo = draft_map_text(MD(vectors), "v.fmu", "v.map.toml")
    assert todo == ["r"] and '# r = { variable = "?" }  # TODO: yaw rate [rad/s]' in text
    assert 'theta = { variable = "eta[4]" }' in text and 'tau_q = { variable = "tau[2]" }' in text
    assert 'missing = ["tau_d2", "tau_d3", "tau_d4", "tau_d5"]' in text
    path.write_text(text)
    from orchestrator.fmi.interface_map import InterfaceMapError, load_interface_map

    with pytest.raises(InterfaceMapError, match=r"\['r'\] not mapped"):
        load_interface_map(path)
