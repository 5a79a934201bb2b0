"""orchestrator/analysis/sweep_figure.py: a sweep's results.csv against one numeric setting."""

from __future__ import annotations

import csv
import json

import pytest

from orchestrator.analysis import sweep_figure
from orchestrator.analysis.sweep import CSV_COLUMNS


def _sweep(tmp_path, rows, extra=""):
    tmp_path.mkdir(parents=True, exist_ok=True)
    """A sweep directory with results.csv rows (scenario, rate, vehicle, role, steady, rmse, broadcasts)."""
    with open(tmp_path / "results.csv", "w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=CSV_COLUMNS)
        w.writeheader()
        for scenario, rate, vehicle, role, steady, rmse, broadcasts in rows:
            variant = f"{extra}bit_rate_bps={rate}"
            run_dir = tmp_path / "runs" / scenario / variant
            run_dir.mkdir(parents=True, exist_ok=True)
            (run_dir / "summary.json").write_text(json.dumps({"stop_time": 100.0}))
            w.writerow(
                {
                    "scenario": scenario,
                    "variant": variant,
                    "vehicle": vehicle,
                    "role": role,
                    "completed": "True",
                    "steady_formation_error_max_m": "" if steady is None else repr(steady),
                    "formation_error_rmse_m": "" if rmse is None else repr(rmse),
                    "broadcasts": broadcasts,
                    "run_dir": str(run_dir.relative_to(tmp_path)),
                }
            )
    return tmp_path


def test_points_take_the_worst_follower_and_the_whole_fleets_broadcasts(tmp_path):
    d = _sweep(
        tmp_path,
        [
            ("a", 80, "L", "leader", None, None, 10),
            ("a", 80, "F1", "follower", 0.2, 1.0, 40),
            ("a", 80, "F2", "follower", 0.7, 0.5, 50),
            ("a", 490, "L", "leader", None, None, 10),
            ("a", 490, "F1", "follower", 0.1, 0.3, 20),
        ],
    )
    points = sweep_figure.sweep_points(d, "bit_rate_bps")
    assert [(p["x"], p["steady_max"], p["rmse_max"], p["broadcasts"], p["rate"]) for p in points] == [
        (80.0, 0.7, 1.0, 100, 1.0),
        (490.0, 0.1, 0.3, 30, 0.3),
    ]
    table = sweep_figure.markdown(points, "bit_rate_bps")
    assert "| a | 80 | 0.700 | 1.000 | 100 | 1.00 | yes |" in table
    out = tmp_path / "fig" / "x.png"
    sweep_figure.write_figure(points, "bit_rate_bps", out)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_variant_without_the_setting_is_refused_naming_the_line_and_the_key(tmp_path, capsys):
    d = _sweep(tmp_path, [("a", 80, "F1", "follower", 0.2, 1.0, 40)])
    with pytest.raises(
        ValueError, match=r"results.csv:2: variant 'bit_rate_bps=80' has no numeric setting 'chi'"
    ):
        sweep_figure.sweep_points(d, "chi")
    assert sweep_figure.main([str(tmp_path / "missing"), "--key", "x"]) == 2
    assert "no such file" in capsys.readouterr().err


def test_several_sweeps_make_one_line_per_scenario_and_other_settings(tmp_path):
    one = _sweep(tmp_path / "one", [("a", 80, "F1", "follower", 0.2, 1.0, 40)])
    two = _sweep(tmp_path / "two", [("a", 80, "F1", "follower", 0.3, 1.0, 20)], extra="predictor=cv,")
    points = sweep_figure.sweep_points([one, two], "bit_rate_bps")
    assert [(p["scenario"], p["steady_max"]) for p in points] == [("a", 0.2), ("a (predictor=cv)", 0.3)]


def test_a_sweep_without_steady_samples_still_draws_its_figure(tmp_path):
    """Runs shorter than their transient windows have no steady error: that panel says so on linear
    axes (a log axis of no positive value cannot be drawn), the broadcasts panel stays logarithmic."""
    rows = [
        ("s", rate, v, role, None, 0.5, 100 + rate // 100)
        for rate in (100, 400)
        for v, role in (("L", "leader"), ("F1", "follower"))
    ]
    points = sweep_figure.sweep_points(_sweep(tmp_path / "sw", rows), "bit_rate_bps")
    out = tmp_path / "fig.png"
    sweep_figure.write_figure(points, "bit_rate_bps", out)
    assert out.stat().st_size > 5000
    assert (
        sweep_figure.main([str(tmp_path / "sw"), "--key", "bit_rate_bps", "--out", str(tmp_path / "m.png")])
        == 0
    )
