"""The closing lines of `auv-cosim run` and the report's network row: every outcome a network model
counts is in words (an acoustic modem's busy drops too), and a paced run below real time says how far
below."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from orchestrator.runtime.cli import format_summary
from orchestrator.runtime.network import outcome_text

ACOUSTIC = """
[network]
model = "acoustic"
loss = 0.1
[network.acoustic]
bit_rate_bps = 490
busy_policy = "drop"
range_50_m = 10.0
range_width_m = 2.0
"""


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "orchestrator.cli", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=300,
    )


def run_new_scenario(tmp_path: Path, name: str, edit) -> tuple[dict, str]:
    """`scenario new NAME.toml` (3 vehicles in a V, 20 s), its text passed through ``edit``, run in
    process into tmp_path/NAME: (its summary, the run's stdout)."""
    made = _cli(
        "scenario",
        "new",
        f"{name}.toml",
        "--vehicles",
        "3",
        "--formation",
        "v",
        "--stop-time",
        "20",
        cwd=tmp_path,
    )
    assert made.returncode == 0, made.stderr
    path = tmp_path / f"{name}.toml"
    path.write_text(edit(path.read_text()))
    run = _cli("run", path.name, "--agents", "inprocess", "--out", name, "--no-progress", cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    return json.loads((tmp_path / name / "summary.json").read_text()), run.stdout


def test_a_busy_modem_s_drops_are_in_the_closing_line_and_the_report(tmp_path):
    summary, stdout = run_new_scenario(tmp_path, "r", lambda text: text.partition("[network]")[0] + ACOUSTIC)
    net = summary["network"]
    assert net["dropped_busy"] > 0  # a 490 bit/s modem cannot carry a broadcast every step
    line = f"network: {outcome_text(net)}, {net['bytes']} bytes"
    assert f"{net['dropped_busy']} dropped (modem busy)" in line and line in stdout
    report = _cli("report", "r", "--out", "rep", cwd=tmp_path)
    assert report.returncode == 0, report.stderr
    page = (
        "".join(p.read_text() for p in (tmp_path / "rep").glob("*.md"))
        or (tmp_path / "rep" / "index.html").read_text()
    )
    assert f"{net['dropped_busy']} dropped (modem busy)" in page


def test_the_ideal_network_has_no_busy_count_and_slow_pacing_is_not_zero():
    ideal = {"sent": 10, "delivered": 8, "dropped_link_down": 1, "lost": 1, "bytes": 80}
    assert outcome_text(ideal) == "10 sent, 8 delivered, 1 dropped (link down), 1 lost"
    assert outcome_text(ideal, sent=False) == "8 delivered, 1 dropped (link down), 1 lost"
    summary = {
        "completed": True,
        "stop_time": 3.0,
        "step": 300,
        "steps": 300,
        "wall_time_s": 6.1,
        "realtime_factor": 0.49,
        "vehicles": {},
        "network": ideal,
    }
    assert "(0.49x real time)" in format_summary(summary)
    assert "(85x real time)" in format_summary({**summary, "realtime_factor": 84.9})
    assert "wall 6.10 s, of it 1.25 s start-up (0.49x" in format_summary({**summary, "setup_time_s": 1.25})


def test_a_separation_just_under_the_safety_distance_is_not_shown_as_equal_to_it():
    from orchestrator.runtime.cli import separation_warnings

    def summary(d: float) -> dict:
        near = {"min_separation_m": d, "min_separation_time_s": 0.1}
        return {
            "safety_distance_m": 1.0,
            "vehicles": {
                "F1": {**near, "min_separation_with": "F3"},
                "F3": {**near, "min_separation_with": "F1"},
            },
        }

    (line,) = separation_warnings(summary(0.99975))
    assert "came within 0.99975 m of each other" in line  # not "within 1 m" of a 1 m limit
    (line,) = separation_warnings(summary(0.9999999))
    assert "came within 0.9999999 m" in line
    (line,) = separation_warnings(summary(0.5))
    assert "came within 0.5 m" in line
    assert separation_warnings(summary(1.0)) == []
