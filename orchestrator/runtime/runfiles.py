"""Reading a run directory's CSV files back: timeseries.csv as numbers, messages.csv as records.

Shared by the exports (orchestrator/runtime/export.py, orchestrator/runtime/mcap_export.py). A last
line cut short by a crash is left out, as the report does; any other bad line is an
:class:`ExportError` naming the file, the line and what is valid.
"""

from __future__ import annotations

import csv
import json
import math
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from orchestrator.runtime.netlog import MessageRecord
from orchestrator.runtime.recorder import MESSAGE_COLUMNS, MESSAGES, SUMMARY, TIMESERIES


class ExportError(ValueError):
    """A run directory or output that cannot be exported; the message names the file and why."""


def check_output_file(out_file: Path) -> None:
    """ExportError naming ``out_file`` and why unless it can be written (tried, without truncating an
    existing file or leaving a new one behind)."""
    if out_file.is_dir():
        raise ExportError(f"--out {out_file}: is a directory; valid: a file name")
    parent = out_file.parent
    if not parent.is_dir():
        why = "is not a directory" if parent.exists() else "does not exist"
        raise ExportError(f"--out {out_file}: {parent} {why}; valid: a file in an existing directory")
    try:
        if out_file.exists():
            with open(out_file, "ab"):  # neither truncated nor moved
                pass
        else:  # a probe beside it, removed: out_file itself appears only once it is whole
            with tempfile.NamedTemporaryFile(dir=parent, prefix=f".{out_file.name}.", suffix=".probe"):
                pass
    except OSError as exc:
        raise ExportError(
            f"--out {out_file}: cannot be written ({exc.strerror or exc}); valid: a file in a directory "
            "this user may write in"
        ) from None


def rows_problem(path: Path, rows: int, summary: Mapping[str, Any]) -> str | None:
    """Why the timeseries.csv ``path`` of ``rows`` whole rows is not the run's, or None: fewer rows
    than the steps its summary.json says the run recorded (a file cut short)."""
    step = summary.get("step")
    if isinstance(step, int) and not isinstance(step, bool) and rows < step:
        return (
            f"{path}: holds {rows} whole rows, but summary.json says the run recorded {step} steps: the "
            "file is cut short (copied while it was written, or a full disk?); valid: the run directory "
            "as the run left it (re-run the scenario to get it whole)"
        )
    return None


def read_timeseries(path: Path) -> tuple[list[str], np.ndarray]:
    """The columns and rows (float64; an empty field is NaN) of a timeseries.csv. A last line cut
    short by a crash is left out, as the report does; fewer rows than the summary.json beside it
    says were recorded is an ExportError (:func:`rows_problem`)."""
    if not path.is_file():
        raise ExportError(f"{path}: not found; a run directory holds {TIMESERIES} (auv-cosim run --out DIR)")
    with path.open(newline="", encoding="utf-8") as f:
        rows = list(csv.reader(f))
    if not rows or not rows[0]:
        raise ExportError(f"{path}: empty; expected a header row starting with 'time'")
    header = rows[0]
    if header[0] != "time" or len(set(header)) != len(header):
        raise ExportError(f"{path}: header {header[:3]}...: expected 'time' first and distinct column names")
    body = rows[1:]
    if body and len(body[-1]) != len(header):
        body = body[:-1]  # a crashed run's truncated last line
    values = np.empty((len(body), len(header)))
    for i, row in enumerate(body, start=2):
        if len(row) != len(header):
            raise ExportError(f"{path}: line {i} has {len(row)} fields, the header {len(header)}")
        try:
            values[i - 2] = [float(v) if v else math.nan for v in row]
        except ValueError as e:
            raise ExportError(f"{path}: line {i}: {e}; valid: numbers (or empty for a missing value)") from e
    try:
        summary = json.loads((path.parent / SUMMARY).read_text(encoding="utf-8"))
    except (OSError, ValueError):  # no summary beside it (a copied file), or an unreadable one
        summary = {}
    why = rows_problem(path, len(values), summary if isinstance(summary, dict) else {})
    if why:
        raise ExportError(why)
    return header, values


def read_messages(path: Path) -> list[MessageRecord]:
    """The lines of a messages.csv as records; a last line cut short by a crash is left out."""
    if not path.is_file():
        raise ExportError(f"{path}: not found; a run directory holds {MESSAGES} (auv-cosim run --out DIR)")
    with path.open(newline="", encoding="utf-8") as f:
        rows = list(csv.reader(f))
    if not rows or tuple(rows[0]) != MESSAGE_COLUMNS:
        raise ExportError(f"{path}: header {rows[0] if rows else []}: expected {','.join(MESSAGE_COLUMNS)}")
    body = rows[1:]
    if body and len(body[-1]) != len(MESSAGE_COLUMNS):
        body = body[:-1]
    out = []
    for i, r in enumerate(body, start=2):
        try:
            step, t, source, destination, size, outcome, send_step = r
            out.append(
                MessageRecord(int(step), float(t), source, destination, int(size), outcome, int(send_step))
            )
        except ValueError as e:
            raise ExportError(
                f"{path}: line {i} {','.join(r)!r}: {e}; valid: {len(MESSAGE_COLUMNS)} fields, integer "
                "step, bytes and send_step, a number time"
            ) from e
    return out
