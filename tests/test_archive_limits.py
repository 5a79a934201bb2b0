"""What an FMU or SSP archive handed to a user may cost before anything runs: an .ssp's
SystemStructure.ssd and its whole archive are bounded by their declared sizes as an FMU's are; an
archive member several components use is copied once; and the FMUs one process has unpacked at once
are bounded together (a plant per vehicle unpacks its own copy)."""

from __future__ import annotations

import zipfile

import pytest

from fmus.build import ensure_built
from orchestrator.fmi import compile as fmu_compile
from orchestrator.fmi import ssp
from orchestrator.fmi.loader import open_fmu
from orchestrator.fmi.plant import PlantError
from tests.fixtures.ssp_files import Comp, write_ssp

TAUS = ["tau_u", "tau_q", "tau_r"]


def test_an_ssp_over_its_size_limits_is_refused_before_it_is_read(monkeypatch):
    system = ensure_built("auv-system")
    with zipfile.ZipFile(system) as zf:
        ssd = zf.getinfo("SystemStructure.ssd").file_size
        total = sum(i.file_size for i in zf.infolist())
    monkeypatch.setattr(ssp, "MAX_XML_BYTES", ssd - 1)
    with pytest.raises(ssp.SSPError, match=rf"SystemStructure\.ssd unpacks to {ssd} bytes, more than"):
        ssp.read_system(system)
    monkeypatch.setattr(ssp, "MAX_XML_BYTES", ssd)
    monkeypatch.setattr(ssp, "MAX_UNPACKED_BYTES", total - 1)
    with pytest.raises(ssp.SSPError, match=rf"the archive unpacks to {total} bytes, more than"):
        ssp.read_system(system)
    monkeypatch.setattr(ssp, "MAX_UNPACKED_BYTES", total)
    ssp.read_system(system).close()


def test_one_member_for_many_components_is_copied_once(tmp_path):
    with zipfile.ZipFile(ensure_built("auv-system")) as zf:
        (tmp_path / "thrusters.fmu").write_bytes(zf.read("resources/thrusters.fmu"))
    comps = [Comp(f"t{i}", tmp_path / "thrusters.fmu", [f"{c}_cmd" for c in TAUS], TAUS) for i in range(5)]
    conns = [(None, f"{c}_{i}", f"t{i}", f"{c}_cmd") for i in range(5) for c in TAUS]
    conns += [(f"t{i}", c, None, f"{c}_{i}o") for i in range(5) for c in TAUS]
    ins, outs = [f"{c}_{i}" for i in range(5) for c in TAUS], [f"{c}_{i}o" for i in range(5) for c in TAUS]
    desc = ssp.read_system(write_ssp(tmp_path / "five.ssp", ins, outs, comps, conns))
    try:
        assert len({c.fmu for c in desc.components}) == 1 and len(desc.components) == 5
        assert len(list(desc.components[0].fmu.parent.parent.glob("*/*.fmu"))) == 1
    finally:
        desc.close()


def test_the_fmus_unpacked_at_once_are_bounded_together(monkeypatch):
    fmu = ensure_built("auv5dof-fmi2")
    with zipfile.ZipFile(fmu) as zf:
        one = sum(i.file_size for i in zf.infolist())
    monkeypatch.setattr(fmu_compile, "MAX_LIVE_UNPACKED_BYTES", 2 * one)
    first, second = open_fmu(fmu, step=0.01), open_fmu(fmu, step=0.01)
    try:
        with pytest.raises(PlantError, match=rf"unpacking it takes {one} bytes beside the {2 * one} bytes"):
            open_fmu(fmu, step=0.01)
    finally:
        first.close()
    open_fmu(fmu, step=0.01).close()  # the first one's bytes count no more once it is closed
    second.close()
