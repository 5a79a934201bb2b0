"""A sweep's results against one numeric setting: a table and a figure (``python -m``).

    python -m orchestrator.analysis.sweep_figure runs/sweep_bitrate [runs/other_sweep ...] \\
        --key bit_rate_bps --out docs/figures/shared_acoustic_bitrate.png

Reads ``results.csv`` of ``auv-cosim experiment sweep`` output directories (one row per run and
vehicle, orchestrator/analysis/sweep.py), takes the value of ``--key`` from each variant's name
(``bit_rate_bps=490``: the last part of a ``--set`` key) and, per line (a scenario, with the
variant's other settings in parentheses when it has any) and value, prints one markdown row: the
worst follower's steady formation error max and formation RMSE [m], the fleet's broadcasts (every
vehicle, leader included) and broadcasts per second (over the run's duration: ``stop_time`` of the
summary.json in the row's ``run_dir``, relative to the sweep's directory), and whether every run
completed. ``--out PNG``: the figure, two panels against the setting (log axes where every value
is positive): the worst steady
formation error (the sweep's ``--bound`` as a line) and the fleet's broadcasts per second, one line
per scenario.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from collections.abc import Sequence
from pathlib import Path

from orchestrator.analysis.figures import pyplot
from orchestrator.analysis.study import RESULTS_CSV, read_summary
from orchestrator.analysis.sweep import BOUND_M
from orchestrator.common import format_number


def _setting(variant: str, key: str, where: str) -> tuple[float, str]:
    """(the value of ``key`` in a variant name, the variant's other settings)."""
    parts = variant.split(",")
    for i, part in enumerate(parts):
        name, _, value = part.partition("=")
        if name == key:
            try:
                return float(value), ",".join(parts[:i] + parts[i + 1 :])
            except ValueError:
                break
    raise ValueError(f"{where}: variant {variant!r} has no numeric setting {key!r} (e.g. {key}=490)")


def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        return math.nan


def sweep_points(sweep_dir: Path | Sequence[Path], key: str) -> list[dict]:
    """One dict per (scenario and the variant's other settings, setting value), in the order of the
    results.csv files (module docstring)."""
    points: dict[tuple[str, float], dict] = {}
    for d in [sweep_dir] if isinstance(sweep_dir, str | Path) else sweep_dir:
        _read(Path(d) / RESULTS_CSV, key, points)
    out = []
    for p in points.values():
        p["steady_max"] = max(p.pop("steady"), default=math.nan)
        p["rmse_max"] = max(p.pop("rmse"), default=math.nan)
        p["rate"] = p["broadcasts"] / p["duration"]
        out.append(p)
    return out


def _read(path: Path, key: str, points: dict) -> None:
    if not path.is_file():
        raise ValueError(f"{path}: no such file (the output directory of `auv-cosim experiment sweep`)")
    with open(path, newline="", encoding="utf-8") as f:
        for line, row in enumerate(csv.DictReader(f), start=2):
            x, others = _setting(row["variant"], key, f"{path}:{line}")
            label = f"{row['scenario']} ({others})" if others else row["scenario"]
            p = points.setdefault(
                (label, x),
                {"scenario": label, "x": x, "steady": [], "rmse": [], "broadcasts": 0, "ok": True},
            )
            p["broadcasts"] += int(_number(row["broadcasts"]) or 0)
            p["ok"] &= row["completed"] == "True"
            if row["role"] == "follower":
                p["steady"].append(_number(row["steady_formation_error_max_m"]))
                p["rmse"].append(_number(row["formation_error_rmse_m"]))
            if "duration" not in p:  # run_dir: relative to the sweep's directory
                p["duration"] = float(read_summary(path.parent / row["run_dir"])["stop_time"])


def markdown(points: Sequence[dict], key: str) -> str:
    lines = [
        f"| scenario | {key} | worst steady formation error max [m] | worst formation RMSE [m] | "
        "fleet broadcasts | fleet broadcasts/s | completed |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for p in points:
        lines.append(
            f"| {p['scenario']} | {p['x']:g} | {format_number(p['steady_max'], '.3f')} | "
            f"{format_number(p['rmse_max'], '.3f')} | {p['broadcasts']} | {p['rate']:.2f} | "
            f"{'yes' if p['ok'] else 'no'} |"
        )
    return "\n".join(lines) + "\n"


def _all_positive(values: Sequence) -> bool:
    return bool(values) and all(isinstance(v, int | float) and math.isfinite(v) and v > 0 for v in values)


def _positive_or_zero(value) -> bool:
    return isinstance(value, int | float) and math.isfinite(value) and value >= 0


def write_figure(points: Sequence[dict], key: str, out: Path, bound_m: float = BOUND_M) -> None:
    plt = pyplot()
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    for scenario in dict.fromkeys(p["scenario"] for p in points):
        mine = sorted((p for p in points if p["scenario"] == scenario), key=lambda p: p["x"])
        xs = [p["x"] for p in mine]
        ax1.plot(xs, [p["steady_max"] for p in mine], marker="o", label=scenario)
        ax2.plot(xs, [p["rate"] for p in mine], marker="o", label=scenario)
    ax1.axhline(bound_m, color="tab:red", lw=1, ls="--", label=f"{bound_m:g} m")
    ax1.set_ylabel("worst follower's steady formation error max [m]")
    ax2.set_ylabel("fleet broadcasts per second")
    xs = [p["x"] for p in points]
    for ax, field in ((ax1, "steady_max"), (ax2, "rate")):
        # log axes where every value drawn is a positive number; linear where one is 0 or missing
        ys = [p[field] for p in points]
        drawn = any(_positive_or_zero(y) for y in ys)  # a panel of NaNs only has no data limits
        ax.set_xscale("log" if drawn and _all_positive(xs) else "linear")
        ax.set_yscale("log" if _all_positive(ys) else "linear")
        if not drawn:
            ax.text(0.5, 0.7, "no values (no steady sample in any run)", transform=ax.transAxes, ha="center")
            if xs and min(xs) < max(xs):
                ax.set_xlim(min(xs), max(xs))
        ax.set_xlabel(key)
        ax.grid(alpha=0.3, which="both")
    ax1.legend(fontsize=7)
    fig.tight_layout()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m orchestrator.analysis.sweep_figure", description=__doc__)
    parser.add_argument(
        "sweep_dirs", type=Path, nargs="+", help="--out directories of `auv-cosim experiment sweep`"
    )
    parser.add_argument(
        "--key", required=True, help="the numeric setting on the x axis (last part of --set KEY)"
    )
    parser.add_argument("--out", type=Path, help="write the figure to this PNG")
    parser.add_argument(
        "--bound", type=float, default=BOUND_M, help=f"the line in the error panel [m] ({BOUND_M:g})"
    )
    args = parser.parse_args(argv)
    try:
        points = sweep_points(args.sweep_dirs, args.key)
    except (ValueError, KeyError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(markdown(points, args.key), end="")
    if args.out is not None:
        write_figure(points, args.key, args.out, args.bound)
        print(f"figure: {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
