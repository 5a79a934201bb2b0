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
