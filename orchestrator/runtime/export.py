"""`auv-cosim export RUN_DIR --format mat|csv|mcap [--out FILE]`: a run for other tools.

``--format mat`` (:func:`write_mat`) writes ``timeseries.csv`` as a Modelica trajectory result: the
MAT v4 file Dymola and OpenModelica write, which Dymola, OpenModelica's OMEdit, DyMat and the
other Modelica result readers read. Its matrices (the "binTrans" layout, one column per variable):

- ``Aclass``: the rows "Atrajectory", "1.1", "" and "binTrans";
- ``name``, ``description``: one column of characters per variable, blank-padded: the variable's
  ``timeseries.csv`` name (``time`` first, then ``<vehicle>.<name>``) and its description, which
  ends in ``[unit]`` where the unit is known (the canonical names of agents/messages.py, in
  Modelica's unit syntax: ``N.m`` for N m); agent diagnostics have no unit;
- ``dataInfo`` (int32, 4 x variables): per variable the matrix that holds it (0: ``time``, the
  abscissa of every matrix; 2: ``data_2``), its row there (1-based), 0 (interpolated linearly) and
  -1 (undefined outside the time range);
- ``data_1``: the first and last time (no constant variables are written);
- ``data_2`` (double, variables x rows): ``time`` and every column, in the CSV's order, values
  exactly as recorded (a missing value is NaN).

``--format csv`` copies ``timeseries.csv``.

``--format mcap`` writes the whole run (poses, a 3-D scene, per-vehicle plots, the network's
messages, the events) as an MCAP recording for Foxglove / Lichtblick: orchestrator/runtime/mcap_export.py.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

import numpy as np

from agents.messages import COMMAND_NAMES, DISTURBANCE_NAMES, MEASUREMENT_NAMES
from orchestrator.runtime.mcap_export import write_mcap
from orchestrator.runtime.recorder import MAT, RECORDING, TIMESERIES
from orchestrator.runtime.runfiles import ExportError, check_output_file, read_timeseries

__all__ = ["ExportError", "read_timeseries", "write_csv", "write_mat", "write_mcap"]

FORMATS = ("mat", "csv", "mcap")

# canonical name -> (description, unit in Modelica syntax), the units of agents/messages.py
CANONICAL: dict[str, tuple[str, str]] = {
    "x": ("earth-fixed x position", "m"),
    "y": ("earth-fixed y position", "m"),
    "z": ("earth-fixed z position (positive down)", "m"),
    "theta": ("pitch angle", "rad"),
    "psi": ("yaw angle", "rad"),
    "u": ("surge velocity (body-fixed)", "m/s"),
    "v": ("sway velocity (body-fixed)", "m/s"),
    "w": ("heave velocity (body-fixed)", "m/s"),
    "q": ("pitch rate", "rad/s"),
    "r": ("yaw rate", "rad/s"),
    "tau_u": ("surge thrust command, held over the step", "N"),
    "tau_q": ("pitch moment command, held over the step", "N.m"),
    "tau_r": ("yaw moment command, held over the step", "N.m"),
    "tau_d1": ("surge disturbance force", "N"),
    "tau_d2": ("sway disturbance force", "N"),
    "tau_d3": ("heave disturbance force", "N"),
    "tau_d4": ("pitch disturbance moment", "N.m"),
    "tau_d5": ("yaw disturbance moment", "N.m"),
}
CANONICAL_NAMES = (*MEASUREMENT_NAMES, *COMMAND_NAMES, *DISTURBANCE_NAMES)  # the keys of CANONICAL


def describe(column: str) -> tuple[str, str]:
    """(description, unit) of a ``timeseries.csv`` column; the unit is "" where it is not known."""
    if column == "time":
        return "simulation time", "s"
    vehicle, _, name = column.rpartition(".")
    if name in CANONICAL:
        text, unit = CANONICAL[name]
        return f"{vehicle}: {text}", unit
    return (f"{vehicle}: agent diagnostic {name}" if vehicle else column), ""


def char_matrix(strings: list[str]) -> np.ndarray:
    """The strings as a blank-padded character matrix with one string per column (binTrans)."""
    width = max(1, *(len(s) for s in strings))
    rows = np.array([list(s.ljust(width)) for s in strings], dtype="U1")
    return np.ascontiguousarray(rows.T)  # scipy writes the array's own buffer: C order, transposed


def trajectory(columns: list[str], values: np.ndarray) -> dict[str, np.ndarray]:
    """The matrices of a Modelica trajectory result (module docstring) for the columns and rows."""
    descriptions = []
    for c in columns:
        text, unit = describe(c)
        descriptions.append(f"{text} [{unit}]" if unit else text)
    for s in (*columns, *descriptions):
        if not s.isascii():
            raise ExportError(f"column {s!r}: MAT v4 text is 8-bit; valid: ASCII names and descriptions")
    info = np.zeros((4, len(columns)), dtype=np.int32)
    info[0, 1:] = 2  # data_2; time (column 0) is the abscissa: block 0
    info[1, :] = np.arange(1, len(columns) + 1)
    info[3, :] = -1
    t = values[:, 0]
    span = [t[0], t[-1]] if len(t) else [0.0, 0.0]
    return {
        "Aclass": np.array(["Atrajectory", "1.1", "", "binTrans"]),
        "name": char_matrix(columns),
        "description": char_matrix(descriptions),
        "dataInfo": info,
        "data_1": np.array([span], dtype=np.float64).T,
        "data_2": np.ascontiguousarray(values.T, dtype=np.float64),
    }


def write_mat(run_dir: Path | str, out_file: Path | str) -> Path:
    """Write ``run_dir``'s timeseries.csv to ``out_file`` as a Modelica trajectory result (MAT v4);
    returns ``out_file``. Raises ExportError naming the file on bad input."""
    from scipy.io import savemat  # scipy.io: only when a .mat is written

    run_dir, out_file = Path(run_dir), Path(out_file)
    columns, values = read_timeseries(run_dir / TIMESERIES)
    matrices = trajectory(columns, values)
    check_output_file(out_file)
    savemat(out_file, matrices, format="4", oned_as="column")
    return out_file


def write_csv(run_dir: Path | str, out_file: Path | str) -> Path:
    """Copy ``run_dir``'s timeseries.csv to ``out_file`` (checked to be a readable time series)."""
    run_dir, out_file = Path(run_dir), Path(out_file)
    source = run_dir / TIMESERIES
    read_timeseries(source)
    if out_file.resolve() == source.resolve():
        raise ExportError(f"--out {out_file}: is the run's own {TIMESERIES}; valid: another file")
    check_output_file(out_file)
    shutil.copyfile(source, out_file)
    return out_file


# --------------------------------------------------------------------------------------------- CLI


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="a run directory (auv-cosim run --out)")
    parser.add_argument(
        "--format",
        choices=FORMATS,
        default="mat",
        help="mat: Modelica/Dymola trajectory result (MAT v4), csv: a copy of timeseries.csv, mcap: the "
        "whole run as an MCAP recording for Foxglove / Lichtblick (docs/visualisation.md) (default: mat)",
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="FILE",
        help="the file to write (default for mat: RUN_DIR/timeseries.mat, for mcap: RUN_DIR/run.mcap; "
        "csv needs --out)",
    )


def main(args: argparse.Namespace) -> int:
    run_dir: Path = args.run_dir
    try:
        if not run_dir.is_dir():
            raise ExportError(f"{run_dir}: not a directory; valid: a run directory (auv-cosim run --out DIR)")
        if args.format == "mat":
            out = write_mat(run_dir, args.out or run_dir / MAT)
        elif args.format == "mcap":
            out = write_mcap(run_dir, args.out or run_dir / RECORDING)
        else:
            if args.out is None:
                raise ExportError(
                    f"--format csv needs --out FILE (the CSV is {run_dir / TIMESERIES} already)"
                )
            out = write_csv(run_dir, args.out)
    except (ExportError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {out}")
    return 0
