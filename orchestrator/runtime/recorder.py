"""The recorder: it watches a run and writes its four files; it changes nothing (an observer).

Per run directory:

- ``timeseries.csv``: ``time``, then for each vehicle (scenario order) ``<vehicle>.<name>`` for the
  10 measured states (canonical names, at t_k, before the step), the 3 commands applied over
  [t_k, t_k + h), the 5 disturbances tau_d1..tau_d5 applied over the same step, and the agent's
  diagnostics (its own names, e.g. ref_x ref_y ref_z of the virtual reference). One row per step k
  whose agents answered (a step that then fails in a plant keeps its row: y_k and the command).
  The rows are formatted in a small writer process (a ``python -c`` child fed raw doubles through a
  pipe, chunk by chunk), so the float formatting runs on the other core; if the run's process dies,
  the child still writes every chunk it was sent (a crash loses at most the rows of one chunk).
  Floats are written with ``repr`` (shortest exact form), so two runs compare bit for bit.
- ``messages.csv``: ``step,time,source,destination,bytes,outcome,send_step`` - every copy offered to a
  channel (sent) and its fate (delivered at its delivery step, dropped_link_down or lost at its send
  step).
- ``scenario.toml``: the resolved scenario (with the seed used).
- ``summary.json``: written by :meth:`Recorder.write_summary` on every exit path.

The rows are also kept in memory (a float array) for the metrics at the end of the run.
"""

from __future__ import annotations

import json
import logging
import math
import struct
import subprocess
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from agents.messages import COMMAND_NAMES, DISTURBANCE_NAMES, MEASUREMENT_NAMES
from orchestrator.runtime.network import MessageRecord

log = logging.getLogger(__name__)

TIMESERIES = "timeseries.csv"
MESSAGES = "messages.csv"
SCENARIO = "scenario.toml"
SUMMARY = "summary.json"
MESSAGE_COLUMNS = ("step", "time", "source", "destination", "bytes", "outcome", "send_step")

# The writer child: reads chunks (header: rows, columns as two little-endian uint32; then
# rows * columns little-endian doubles) from stdin, appends them as CSV rows (repr of each float) to
# the file argv[1], flushing after each chunk; exits at end of input. No imports beyond the stdlib.
_WRITER_SOURCE = """
import sys, struct, array
path = sys.argv[1]
src = sys.stdin.buffer
with open(path, "a", encoding="utf-8", newline="") as out:
    while True:
        head = src.read(8)
        if len(head) < 8:
            break
        rows, cols = struct.unpack("<II", head)
        data = src.read(8 * rows * cols)
        values = array.array("d")
        values.frombytes(data[: 8 * cols * (len(data) // (8 * cols))] if cols else b"")
        if sys.byteorder != "little":
            values.byteswap()
        lines = [",".join(map(repr, values[i * cols:(i + 1) * cols])) for i in range(len(values) // cols)]
        if lines:
            out.write("\\n".join(lines) + "\\n")
            out.flush()
"""


def _json_clean(value: Any) -> Any:
    """NaN/inf -> null (JSON has no NaN), numpy scalars -> Python numbers, recursively."""
    if isinstance(value, Mapping):
        return {str(k): _json_clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_clean(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _widen_pipe(stream: Any) -> None:
    """Give the pipe to the writer process 1 MiB (Linux; the default is 64 KiB, less than one chunk),
    so that a chunk handed over while the writer is still formatting the previous one (another
    process holding the other core) does not block the step loop. Elsewhere the default stays."""
    try:
        import fcntl  # POSIX only: elsewhere the ImportError below keeps the default

        fcntl.fcntl(stream.fileno(), fcntl.F_SETPIPE_SZ, 1 << 20)
    except (ImportError, AttributeError, OSError) as exc:  # not Linux, or above fs.pipe-max-size
        log.debug("timeseries writer pipe keeps its default size (%s)", exc)


class Recorder:
    """Writes a run directory. Use as a context manager; ``close`` flushes everything written so far."""

    def __init__(
        self,
        out_dir: str | Path,
        *,
        vehicles: Sequence[str],
        diagnostics: Mapping[str, Sequence[str]],
        steps: int,
        chunk_rows: int = 250,
    ):
        self.out_dir = Path(out_dir)
        self.vehicles = tuple(vehicles)
        self.diagnostic_names = {n: tuple(diagnostics.get(n, ())) for n in self.vehicles}
        self.columns: list[str] = ["time"]
        self.offsets: dict[str, int] = {}  # vehicle -> first column index of its block
        for n in self.vehicles:
            self.offsets[n] = len(self.columns)
            self.columns += [
                f"{n}.{c}"
                for c in (*MEASUREMENT_NAMES, *COMMAND_NAMES, *DISTURBANCE_NAMES, *self.diagnostic_names[n])
            ]
        self.index = {c: i for i, c in enumerate(self.columns)}
        # per vehicle: (name, number of diagnostics, the NaNs recorded when they are missing)
        self._blocks = [
            (n, len(self.diagnostic_names[n]), (math.nan,) * len(self.diagnostic_names[n]))
            for n in self.vehicles
        ]
        self.data = np.full((max(steps, 0), len(self.columns)), np.nan)
        # a row goes straight into the bytes of self.data as native doubles: the same values as
        # numpy's element-wise conversion (float(x) of each), without its per-element type discovery
        self._pack_row = struct.Struct(f"={len(self.columns)}d").pack_into
        self._row_bytes = 8 * len(self.columns)
        self._data_bytes = memoryview(self.data).cast("B") if self.data.size else None
        self.rows = 0
        self.chunk_rows = chunk_rows
        self._sent = 0  # rows handed to the writer
        self._extra: list[list[float]] = []  # rows beyond the planned steps (never in a normal run)
        self._msg_buffer: list[str] = []
        self.out_dir.mkdir(parents=True, exist_ok=True)
        (self.out_dir / TIMESERIES).write_text(",".join(self.columns) + "\n", encoding="utf-8")
        self._msg = open(self.out_dir / MESSAGES, "w", encoding="utf-8", newline="")
        self._msg.write(",".join(MESSAGE_COLUMNS) + "\n")
        self._writer = subprocess.Popen(
            [sys.executable, "-c", _WRITER_SOURCE, str(self.out_dir / TIMESERIES)],
            stdin=subprocess.PIPE,
            stdout=subprocess.DEVNULL,
        )
        _widen_pipe(self._writer.stdin)
        self._closed = False

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def record_step(
        self,
        t: float,
        states: Mapping[str, Sequence[float]],
        commands: Mapping[str, Sequence[float]],
        disturbances: Mapping[str, Sequence[float]],
        diagnostics: Mapping[str, Sequence[float]],
    ) -> None:
        """One row: t_k [s]; per vehicle y_k, the command and disturbance over the step, diagnostics."""
        row: list = [t]  # numbers of any float type: the float64 array converts them exactly
        for n, width, nans in self._blocks:
            row += states[n]
            row += commands[n]
            row += disturbances[n]
            diag = diagnostics.get(n)
            row += diag if diag is not None and len(diag) == width else nans
        if self.rows < self.data.shape[0]:
            self._pack_row(self._data_bytes, self.rows * self._row_bytes, *row)
        else:
            self._extra.append(row)
        self.rows += 1
        if self.rows - self._sent >= self.chunk_rows:
            self._flush()

    def record_messages(self, records: Sequence[MessageRecord]) -> None:
        append = self._msg_buffer.append
        # the records of one step share its time object: repr (the shortest exact form, a few
        # thousand instructions) once per distinct object; the same object gives the same text
        last_t: object = None
        t_text = ""
        for step, t, source, destination, size, outcome, send_step in records:  # MessageRecord fields
            if t is not last_t:
                last_t, t_text = t, repr(t)
            append(f"{step},{t_text},{source},{destination},{size},{outcome},{send_step}")
        if len(self._msg_buffer) >= 4 * self.chunk_rows:
            self._flush()

    def _flush(self) -> None:
        if self.rows > self._sent:
            planned = self.data.shape[0]
            chunk = self.data[self._sent : min(self.rows, planned)]
            if self._extra and self.rows > planned:
                chunk = np.vstack([chunk, np.asarray(self._extra, dtype=float)])
                self._extra.clear()
            chunk = np.ascontiguousarray(chunk, dtype="<f8")
            self._writer.stdin.write(struct.pack("<II", *chunk.shape) + chunk.tobytes())
            self._writer.stdin.flush()
            self._sent = self.rows
        if self._msg_buffer:
            self._msg.write("\n".join(self._msg_buffer) + "\n")
            self._msg_buffer.clear()
            self._msg.flush()

    def column(self, name: str) -> np.ndarray:
        """One recorded column over the rows written so far."""
        return self.data[: min(self.rows, self.data.shape[0]), self.index[name]]

    def has(self, name: str) -> bool:
        return name in self.index

    def write_summary(self, summary: Mapping[str, Any]) -> None:
        path = self.out_dir / SUMMARY
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(_json_clean(summary), indent=2) + "\n", encoding="utf-8")
        tmp.replace(path)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self._flush()
        finally:
            self._msg.close()
            try:
                self._writer.stdin.close()
            finally:
                try:
                    code = self._writer.wait(timeout=120)
                except subprocess.TimeoutExpired:
                    self._writer.kill()
                    self._writer.wait()
                    code = "killed after 120 s"
                if code != 0:
                    log.error("the timeseries.csv writer process exited with %s", code)
