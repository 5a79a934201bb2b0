"""Are two trees' results the same bits? Run the shipped scenarios in-process with two `auv-cosim`
executables (two checkouts, each with its own venv) and compare every run directory: timeseries.csv
and messages.csv byte for byte, summary.json but its wall time and real-time factor.

    .venv/bin/python benchmarks/compare_runs.py OTHER/.venv/bin/auv-cosim --out compare-runs
    .venv/bin/python benchmarks/compare_runs.py --compare compare-runs/a compare-runs/b

Exit code 0 when every run is the same, 1 otherwise (each difference printed).
"""

from __future__ import annotations

import argparse
import filecmp
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = [
    *sorted((ROOT / "scenarios/paper").glob("*.toml")),
    *sorted((ROOT / "scenarios/beyond").glob("*.toml")),
    *sorted((ROOT / "scenarios/swap").glob("*.toml")),
    *sorted((ROOT / "scenarios/examples").glob("quick_formation*.toml")),
    ROOT / "scenarios/scale/fleet32.toml",
]
VOLATILE = ("wall_time_s", "setup_time_s", "realtime_factor")  # the summary keys that depend on the machine


def run_all(executable: str, out: Path) -> None:
    for scenario in SCENARIOS:
        name = "_".join(scenario.relative_to(ROOT).with_suffix("").parts)
        cmd = [executable, "run", str(scenario), "--agents", "inprocess", "--no-progress"]
        cmd += ["--out", str(out / name)]
        rc = subprocess.run(cmd, cwd=ROOT, capture_output=True, check=False).returncode
        print(f"{executable}: {name} exit {rc}", flush=True)


def summary(run: Path) -> dict:
    s = json.loads((run / "summary.json").read_text())
    for key in VOLATILE:
        s.pop(key, None)
    return s


def compare(a: Path, b: Path) -> int:
    differences = 0
    for run in sorted(p for p in a.iterdir() if p.is_dir()):
        other = b / run.name
        files = ("timeseries.csv", "messages.csv")
        bad = [f for f in files if not filecmp.cmp(run / f, other / f, shallow=False)]
        if summary(run) != summary(other):
            bad.append("summary.json")
        print(f"{run.name}: {'differs: ' + ', '.join(bad) if bad else 'same'}")
        differences += len(bad)
    print(f"{differences} differing files")
    return 1 if differences else 0


def main() -> int:
    raw = argparse.RawDescriptionHelpFormatter
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=raw)
    parser.add_argument("other", nargs="?", help="the other tree's auv-cosim executable")
    parser.add_argument("--out", type=Path, default=Path("compare-runs"))
    parser.add_argument("--compare", nargs=2, type=Path, metavar=("A", "B"), help="only compare two roots")
    args = parser.parse_args()
    if args.compare:
        return compare(*args.compare)
    if not args.other:
        parser.error("give the other tree's auv-cosim executable, or --compare A B")
    this = str(Path(sys.executable).with_name("auv-cosim"))
    run_all(this, args.out / "a")
    run_all(args.other, args.out / "b")
    return compare(args.out / "a", args.out / "b")


if __name__ == "__main__":
    sys.exit(main())
