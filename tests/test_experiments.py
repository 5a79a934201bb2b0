"""`auv-cosim experiment mismatch` on a short horizon, and the tracking config's compensation switch."""

import csv
import math
import tomllib

import numpy as np
import pytest

from agents.messages import Measurement, Reference
from agents.tracking import make_tracker
from orchestrator.analysis.experiments import (
    DAMPING_TERMS,
    MASS_TERMS,
    make_cases,
    on_path_state,
    run_mismatch,
)
from orchestrator.analysis.rundir import load_run
from orchestrator.cli import main as cli

M_NOMINAL = 33.68  # kg (Appendix A, the reference FMU's start value)
X_U_NOMINAL = -8.105  # kg/s


def test_mismatch_command_on_a_two_case_grid(tmp_path, capsys):
    out = tmp_path / "mm"
    code = cli(
        [
            "experiment",
            "mismatch",
            "--out",
            str(out),
            "--stop",
            "1.0",
            "--jobs",
            "1",
            "--methods",
            "fosmo-fotsmc",
            "--mass",
            "0.3",
            "--damping=-0.3",
        ]
    )
    assert code == 0
    with open(out / "results.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [
        (r["method"], r["compensation"], float(r["mass_scale"]), float(r["damping_scale"])) for r in rows
    ] == [("fosmo-fotsmc", "on", 0.3, -0.3), ("fosmo-fotsmc", "off", 0.3, -0.3)]
    for r in rows:
        assert r["completed"] == "True" and float(r["stop_time_s"]) == pytest.approx(1.0)
        for key in (
            "position_rmse_m",
            "position_mae_m",
            "settled_rmse_m",
            "settled_u_rmse_mps",
            "settled_r_rmse_radps",
        ):
            assert math.isfinite(float(r[key])) and float(r[key]) > 0.0
    printed = capsys.readouterr().out
    assert "| fosmo-fotsmc | +30 % | -30 % |" in printed
    assert (out / "results.md").read_text() in printed
    assert (out / "mismatch.png").stat().st_size > 1000
    # the plant got the scaled coefficients, the agent the compensation switch
    runs = {}
    for r in rows:
        run_dir = out / r["run_dir"]
        resolved = tomllib.loads((run_dir / "scenario.toml").read_text())
        vehicle = resolved["vehicles"][0]
        assert vehicle["parameters"]["M"] == pytest.approx(1.3 * M_NOMINAL)
        assert vehicle["parameters"]["X_u"] == pytest.approx(0.7 * X_U_NOMINAL)
        assert set(vehicle["parameters"]) == set(MASS_TERMS) | set(DAMPING_TERMS)
        assert vehicle["agent"]["tracking"]["compensation"] is (r["compensation"] == "on")
        runs[r["compensation"]] = load_run(run_dir)
    on, off = runs["on"].columns, runs["off"].columns
    assert not np.array_equal(on["auv.tau_u"], off["auv.tau_u"])  # Delta_hat = 0 changes the commands
    assert np.max(np.abs(off["auv.dhat_u"])) > 0.0  # the observer still runs with compensation off


def test_bad_grid_values_are_refused():
    with pytest.raises(ValueError, match=r"--mass scale -1.5 is invalid"):
        make_cases(mass_scales=(-1.5,))
    assert len(make_cases()) == 2 * 3 * 3 * 2
    assert cli(["experiment", "mismatch", "--methods", "smo-smx", "--stop", "1"]) == 2


def test_compensation_off_sets_delta_hat_to_zero_in_the_control_law():
    ref = Reference(position=(1.0, 0.5, 0.2), velocity=(1.0, 0.0, 0.1))
    with pytest.raises(ValueError, match=r"'compensation' = 'no'"):
        make_tracker({"method": "fosmo-fotsmc", "compensation": "no"}, 0.01)
    trackers = {c: make_tracker({"method": "fosmo-fotsmc", "compensation": c}, 0.01) for c in (True, False)}
    cmds = {c: [] for c in trackers}
    for k in range(200):
        m = Measurement(
            x=0.0, y=0.0, z=0.0, theta=0.0, psi=0.0, u=0.5 + 0.001 * k, v=0.0, w=0.0, q=0.0, r=0.0
        )
        for c, tr in trackers.items():
            cmds[c].append(tr.step(k * 0.01, ref, m).as_tuple())
    on, off = np.array(cmds[True]), np.array(cmds[False])
    assert np.array_equal(on[0], off[0])  # Delta_hat starts at 0
    assert np.max(np.abs(on - off)) > 1e-3
    # the observer (same inputs up to the applied command) estimates a disturbance in both
    assert any(abs(x) > 0 for x in trackers[False].diagnostics()[3:6])


def test_results_are_reproducible_and_on_path_starts_on_the_reference(tmp_path):
    case = make_cases(["smo-smc"], [0.0], [0.3], [False])
    a = run_mismatch(tmp_path / "a", cases=case, stop_time=0.5, jobs=1, start="on-path").rows
    run_mismatch(tmp_path / "b", cases=case, stop_time=0.5, jobs=1, start="on-path")
    assert (tmp_path / "a" / "results.csv").read_bytes() == (tmp_path / "b" / "results.csv").read_bytes()
    again = run_mismatch(tmp_path / "a", cases=case, stop_time=0.5, jobs=1, start="on-path")
    assert again.skipped == 1 and again.rows == a  # resumed: read back, not run again
    assert (tmp_path / "a" / "results.csv").read_bytes() == (tmp_path / "b" / "results.csv").read_bytes()
    assert a[0]["start"] == "on-path" and a[0]["position_rmse_m"] < 0.05  # m: no initial offset
    state = on_path_state({"type": "figure8_helix"})  # pdot(0) = (3, 3, 0.5) m/s
    assert (state["x"], state["y"], state["z"]) == (0.0, 0.0, 0.0)
    assert state["psi"] == pytest.approx(math.pi / 4) and state["u"] == pytest.approx(math.sqrt(18.25))
    assert state["theta"] == pytest.approx(-math.atan2(0.5, math.sqrt(18.0)))  # diving: nose down


@pytest.mark.multiprocess
@pytest.mark.timeout(300)
def test_a_local_cluster_gives_the_same_results_as_one_process(tmp_path):
    cases = make_cases(["fosmo-fotsmc"], [-0.3], [0.0, 0.3], [True])
    run_mismatch(tmp_path / "serial", cases=cases, stop_time=0.5, jobs=1)
    run_mismatch(tmp_path / "pool", cases=cases, stop_time=0.5, jobs=2)
    serial = (tmp_path / "serial" / "results.csv").read_bytes()
    assert serial == (tmp_path / "pool" / "results.csv").read_bytes()
    assert serial.count(b"\n") == 3  # header + 2 cases
