"""Real FMUs exported by MWORKS Sysplorer 2024a (FMI 1.0 / 2.0 / 3.0, CS and ME), judged as the FMI
cross-check does: ``fmu simulate`` with the case's ``_ref.opt`` (step, stop time) and inputs, then
FMPy's ``validate_result`` against the vendor's ``_ref.csv`` (0 = no sample outside the band).

The FMUs live beside the repository (``../shared/fixtures/mworks-sysplorer-2024a``): every test here
skips, saying so, where they are absent. The fast tests cover the two FMI 3.0 CS FMUs that declare
``fixedInternalStepSize="0.002"`` with ``canHandleVariableCommunicationStepSize="false"`` and
reference steps of 1e-3 and 1e-4 s; the slow test runs all 18 cases.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from orchestrator.cli import main

ROOT = Path(__file__).resolve().parents[1].parent / "shared" / "fixtures" / "mworks-sysplorer-2024a"
CASES = sorted(ROOT.glob("*/*/*/*/*.fmu")) if ROOT.is_dir() else []
# cases FMPy's simulate_fmu also fails against the vendor's reference (the references of the ME
# BouncingBall and CoupledClutches are themselves wrong; FMI 1.0 ME DFFREG: 76 % outliers in both)
FMPY_FAILS = {
    ("1.0", "me", "BouncingBall"),
    ("1.0", "me", "CoupledClutches"),
    ("1.0", "me", "DFFREG"),
    ("2.0", "me", "BouncingBall"),
    ("2.0", "me", "CoupledClutches"),
    ("3.0", "me", "BouncingBall"),
    ("3.0", "me", "CoupledClutches"),
}

needs_fixtures = pytest.mark.skipif(not CASES, reason=f"the Sysplorer fixture FMUs are not at {ROOT}")


def case_id(fmu: Path) -> tuple[str, str, str]:
    """(FMI version, interface, model) of a case: ``<version>/<cs|me>/<platform>/<model>/<model>.fmu``."""
    return fmu.parts[-5], fmu.parts[-4], fmu.stem


def read_opt(fmu: Path) -> dict[str, float]:
    lines = (fmu.parent / f"{fmu.stem}_ref.opt").read_text(encoding="utf-8").splitlines()
    return {k.strip(): float(v) for k, v in (line.split(",") for line in lines if "," in line)}


def simulate_case(fmu: Path, out: Path, *extra: str) -> int:
    """``auv-cosim fmu simulate`` on a case with its _ref.opt settings (and _in.csv); the exit code."""
    iface = case_id(fmu)[1]
    opt = read_opt(fmu)
    argv = ["fmu", "simulate", str(fmu), "--interface", iface, "--start", repr(opt["StartTime"])]
    argv += ["--stop", repr(opt["StopTime"]), "--step", repr(opt["StepSize"]), "--output", str(out)]
    inputs = fmu.parent / f"{fmu.stem}_in.csv"
    if inputs.is_file():
        argv += ["--input", str(inputs)]
    return main([*argv, *extra])


def outliers(fmu: Path, out: Path) -> float:
    """validate_result of the result against the vendor's reference (the share of samples outside)."""
    from fmpy.util import read_csv, validate_result

    ref = read_csv(str(fmu.parent / f"{fmu.stem}_ref.csv"))
    res = read_csv(str(out))
    assert set(ref.dtype.names) <= set(res.dtype.names)
    assert res["time"][-1] == pytest.approx(read_opt(fmu)["StopTime"])
    return validate_result(res, ref)


FIXED_STEP = [f for f in CASES if case_id(f)[:2] == ("3.0", "cs") and case_id(f)[2] != "BouncingBall"]


@needs_fixtures
@pytest.mark.parametrize("fmu", FIXED_STEP, ids=lambda f: "-".join(case_id(f)))
def test_fixed_internal_step_fmus_run_and_match_the_vendor_reference(fmu, tmp_path, capsys, caplog):
    """fixedInternalStepSize 0.002 s, reference step 1e-3 / 1e-4 s: FMI leaves that to the importer,
    so it runs (one warning naming the FMU and the attribute) and matches; --strict refuses it."""
    from orchestrator.fmi.inspection import inspect_fmu

    flags = inspect_fmu(fmu).flags["cs"]
    assert (
        flags["fixedInternalStepSize"] == 0.002 and flags["canHandleVariableCommunicationStepSize"] is False
    )
    out = tmp_path / "out.csv"
    with caplog.at_level("WARNING"):
        assert simulate_case(fmu, out) == 0
    warned = [r.getMessage() for r in caplog.records if "fixedInternalStepSize" in r.getMessage()]
    assert len(warned) == 1 and f"{fmu.name}" in warned[0] and "it runs" in warned[0]
    assert outliers(fmu, out) == 0.0
    capsys.readouterr()
    assert simulate_case(fmu, tmp_path / "strict.csv", "--strict") == 2
    err = capsys.readouterr().err
    assert "is not a multiple of the FMU's fixedInternalStepSize 0.002 s" in err and "Traceback" not in err


@needs_fixtures
@pytest.mark.slow
@pytest.mark.parametrize("fmu", CASES, ids=lambda f: "-".join(case_id(f)))
def test_every_case_passes_where_fmpy_passes(fmu, tmp_path):
    """All 18 cases: those FMPy passes pass with no sample outside the band (11 of 18); the others are
    run and reported (the vendor's reference is wrong, or FMPy fails the same way)."""
    out = tmp_path / "out.csv"
    assert simulate_case(fmu, out) == 0
    rel = outliers(fmu, out)
    if case_id(fmu) in FMPY_FAILS:
        pytest.xfail(f"FMPy also fails this case against the vendor reference ({rel:.0%} outside)")
    assert rel == 0.0
