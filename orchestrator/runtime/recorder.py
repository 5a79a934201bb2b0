"""The recorder: it watches a run and writes its four files; it changes nothing (an observer).

Per run directory:

- ``timeseries.csv``: ``time``, then for each vehicle (scenario order) ``<vehicle>.<name>`` for the
  10 measured states (canonical names, at t_k, before the step), the 3 commands applied over
  [t_k, t_k + h), the 5 disturbances tau_d1..tau_d5 applied over the same step, and the agent's
  diagnostics (its own names, e.g. ref_x ref_y ref_z of the virtual reference). One row per step k
  whose agents answered (a step that then fails in a plant keeps its row: y_k and the command).
  The rows are formatted in a small writer process (a ``python -c`` child fed raw doubles through a
  pipe, chunk by chunk), so the float formatting runs on the other core. Floats are written as
  ``repr`` writes them (shortest exact form), so two runs compare bit for bit: each chunk in one
  orjson call, the values orjson writes in another notation put in as their repr (``repr`` of
  each float where orjson or numpy is missing).
- ``messages.csv``: ``step,time,source,destination,bytes,outcome,send_step`` - every copy offered to a
  channel (sent) and its fate (delivered at its delivery step, dropped_link_down or lost at its send
  step).
- ``scenario.toml``: the resolved scenario (with the seed used).
- ``summary.json``: written by :meth:`Recorder.write_summary` on every exit path.

The rows are also kept in memory (a float array) for the metrics at the end of the run.
``Recorder(..., series=False)`` (a study's run that keeps only its summary) writes neither CSV file
and starts no writer process: the rows are kept in memory only, scenario.toml and summary.json are
written as always.

Whole lines on every exit path. Both CSV files are written in chunks of complete lines, each chunk
with one ``os.write`` (repeated on a short write for the rest of the chunk), never through a
buffer that could end a write inside a line. The writer process runs in a session of its own and
ignores SIGINT, SIGTERM and SIGHUP: a Ctrl-C, a hang-up or a signal to the run's process group
does not reach it, and it exits when its input ends (the run closed it, or the run's process
died). It writes only the whole rows of what it got: a chunk cut short in the pipe by the death of
the run's process gives its complete rows. What holds:

- the run stopped in any way its process survives (completed, a fault, Ctrl-C, SIGTERM, SIGHUP):
  both files complete, every line whole;
- the writer process died (even by SIGKILL): the run logs it, keeps going, and at ``close`` cuts a
  torn last line of timeseries.csv and writes the rows it lacks from memory, in the same format;
- the run's process SIGKILLed: the writer still writes every row it was sent, whole, and then
  exits (the rows not yet handed over, less than one chunk, are lost); messages.csv holds the
  chunks written before the kill. The one cut the kernel can make:
  Linux ends a write to a regular file between two pages when the writer gets SIGKILL during it,
  so a SIGKILL that lands inside a chunk's ``os.write`` of messages.csv (or inside the writer's, if
  the writer itself is SIGKILLed and the run dies too) can leave that file ending in a cut line;
  every earlier line is whole.
"""

from __future__ import annotations

import json
import logging
import math
import os
import struct
import subprocess
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from agents.messages import COMMAND_NAMES, DISTURBANCE_NAMES, MEASUREMENT_NAMES
from orchestrator.common import AGENT_LOGS, wait_exit
from orchestrator.runtime.netlog import MessageRecord

log = logging.getLogger(__name__)

TIMESERIES = "timeseries.csv"
MESSAGES = "messages.csv"
SCENARIO = "scenario.toml"
SUMMARY = "summary.json"
MAT = "timeseries.mat"  # `run --results mat`
RECORDING = "run.mcap"  # `run --results mcap`: the recording's default name in a run directory


def remove_stale_outputs(out_dir: Path) -> list[str]:
    """Remove from the run directory ``out_dir`` the files a previous run wrote and this one may not
    (its .mat, its recording, its agents' logs), so none is taken for this run's; the names removed."""
    stale = [out_dir / MAT, out_dir / RECORDING, *sorted((out_dir / AGENT_LOGS).glob("agent-*.log"))]
    removed = []
    for path in stale:
        if path.is_file() or path.is_symlink():  # a link itself, never what it points to
            path.unlink()
            removed.append(str(path.relative_to(out_dir)))
    return removed


MESSAGE_COLUMNS = ("step", "time", "source", "destination", "bytes", "outcome", "send_step")

_BINARY = getattr(os, "O_BINARY", 0)  # no newline translation where the OS has text-mode files

# The writer child: ignores SIGINT, SIGTERM and SIGHUP; reads chunks (header: rows, columns as two
# little-endian uint32; then rows * columns little-endian doubles) from stdin and appends each as
# CSV rows (repr of each float) to the file argv[1] with one os.write (repeated on a short write);
# a chunk cut short gives its whole rows; exits at end of input (``os._exit``: the file is closed, no
# interpreter shutdown to wait for). The text: orjson's numpy
# serialisation of the chunk (one C call: the shortest round-trip digits, as repr writes them), with
# the values it writes in another notation than repr (non-finite; 0 < |x| < 1e-4 and |x| >= 1e16,
# which repr writes with an exponent such as 1e-05 or 1e+16) put in as their repr; without orjson
# or numpy, repr of each float.
_WRITER_SOURCE = """
import array, os, signal, struct, sys
try:
    import numpy, orjson
except ImportError:
    numpy = orjson = None

def fast_lines(data, rows, cols):
    a = numpy.frombuffer(data, dtype="<f8", count=rows * cols).astype(float).reshape(rows, cols)
    size = numpy.abs(a)
    with numpy.errstate(invalid="ignore"):
        other = ~numpy.isfinite(a) | ((size < 1e-4) & (a != 0.0)) | (size >= 1e16)
    if other.any():  # those values as null in orjson's text, then each null replaced by the repr
        reprs = [repr(v).encode() for v in a[other].tolist()]
        a = a.copy()
        a[other] = numpy.nan
        parts = orjson.dumps(a, option=orjson.OPT_SERIALIZE_NUMPY).split(b"null")
        text = b"".join([x for pair in zip(parts, reprs) for x in pair] + [parts[-1]])
    else:
        text = orjson.dumps(a, option=orjson.OPT_SERIALIZE_NUMPY)
    return text[2:-2].replace(b"],[", b"\\n") + b"\\n"

for name in ("SIGINT", "SIGTERM", "SIGHUP"):
    if hasattr(signal, name):
        signal.signal(getattr(signal, name), signal.SIG_IGN)
fd = os.open(sys.argv[1], os.O_WRONLY | os.O_APPEND | getattr(os, "O_BINARY", 0))
src = sys.stdin.buffer
while True:
    head = src.read(8)
    if len(head) < 8:
        break
    rows, cols = struct.unpack("<II", head)
    data = src.read(8 * rows * cols)
    whole = len(data) // (8 * cols) if cols else 0
    if orjson is not None and whole:
        out = memoryview(fast_lines(data, whole, cols))
        while out:
            out = out[os.write(fd, out):]
        continue
    values = array.array("d")
    values.frombytes(data[: 8 * cols * (len(data) // (8 * cols))] if cols else b"")
    if sys.byteorder != "little":
        values.byteswap()
    lines = [",".join(map(repr, values[i * cols:(i + 1) * cols])) for i in range(len(values) // cols)]
    if lines:
        out = memoryview(("\\n".join(lines) + "\\n").encode())
        while out:
            out = out[os.write(fd, out):]
os.close(fd)
os._exit(0)  # every row is written: no interpreter shutdown (numpy's and orjson's) to wait for
"""


def _write_all(fd: int, data: bytes) -> None:
    """Write all of ``data`` to ``fd``: one os.write, repeated for the rest after a short write."""
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view) :]


def _csv_lines(rows: np.ndarray) -> bytes:
    """Rows as the writer process writes them: repr of each float, comma-separated, one per line."""
    return "".join(",".join(map(repr, row)) + "\n" for row in rows.tolist()).encode()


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


def _row_filler(blocks: Sequence[tuple[str, int, tuple]], pack_row: Any) -> Any:
    """``fill(buf, offset, t, states, commands, disturbances, diagnostics)``: one row packed into
    ``buf`` at ``offset`` by one ``pack_row`` call, the vehicles' blocks in order (``blocks``: (name,
    number of diagnostics, the NaNs recorded instead of missing ones)). The function is generated
    for the run's vehicles, so that a row is one call over the vehicles' sequences unpacked in
    place (no list grown block by block, no loop over the vehicles): the same doubles as packing
    the row's list. The names reach it as values of its namespace, never as source text."""
    env: dict[str, Any] = {"pack": pack_row}
    lines = ["def fill(buf, off, t, s, c, d, g):"]
    args = ["buf", "off", "t"]
    for i, (name, width, nans) in enumerate(blocks):
        env[f"v{i}"], env[f"w{i}"], env[f"nan{i}"] = name, width, nans
        lines += [
            f"    g{i} = g.get(v{i})",
            f"    if g{i} is None or len(g{i}) != w{i}:",
            f"        g{i} = nan{i}",
        ]
        args += [f"*s[v{i}]", f"*c[v{i}]", f"*d[v{i}]", f"*g{i}"]
    lines.append(f"    pack({', '.join(args)})")
    exec(compile("\n".join(lines), "<recorder row>", "exec"), env)  # our own source: no input text
    return env["fill"]


PIPE_DEFAULT = 1 << 16  # [bytes] a pipe's capacity where it cannot be read or set (POSIX's usual)


def _widen_pipe(stream: Any) -> int:
    """Give the pipe to the writer process 1 MiB (Linux; the default is 64 KiB, less than one chunk),
    so that a chunk handed over while the writer is still formatting the previous one (another
    process holding the other core) does not block the step loop. Elsewhere the default stays.
    Returns the pipe's capacity [bytes]."""
    try:
        import fcntl  # POSIX only: elsewhere the ImportError below keeps the default

        return fcntl.fcntl(stream.fileno(), fcntl.F_SETPIPE_SZ, 1 << 20)
    except (ImportError, AttributeError, OSError) as exc:  # not Linux, or above fs.pipe-max-size
        log.debug("timeseries writer pipe keeps its default size (%s)", exc)
        return PIPE_DEFAULT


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
        series: bool = True,
    ):
        self.out_dir = Path(out_dir)
        self.series = series  # False: no timeseries.csv, no messages.csv, no writer process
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
        self._fill_row = _row_filler(self._blocks, self._pack_row)
        self._row_bytes = 8 * len(self.columns)
        self._data_bytes = memoryview(self.data).cast("B") if self.data.size else None
        self.rows = 0
        self.chunk_rows = chunk_rows
        self._send_rows = chunk_rows  # rows per chunk handed to the writer (set with its pipe)
        self._sent = 0  # rows handed to the writer
        self._extra: list[np.ndarray] = []  # rows beyond the planned steps (never in a normal run)
        self._msg_buffer: list[str] = []
        self._msg_middles: dict[tuple, str] = {}  # (source, destination, bytes, outcome) -> its text
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self._writer_lost = False  # the writer process died: close writes the missing rows
        self._closed = False
        self._msg_fd: int | None = None
        if not series:
            return
        (self.out_dir / TIMESERIES).write_text(",".join(self.columns) + "\n", encoding="utf-8")
        flags = os.O_WRONLY | os.O_CREAT | os.O_TRUNC | _BINARY
        self._msg_fd = os.open(self.out_dir / MESSAGES, flags, 0o666)
        _write_all(self._msg_fd, (",".join(MESSAGE_COLUMNS) + "\n").encode())
        self._writer = subprocess.Popen(
            [sys.executable, "-c", _WRITER_SOURCE, str(self.out_dir / TIMESERIES)],
            stdin=subprocess.PIPE,
            stdout=subprocess.DEVNULL,
            start_new_session=True,  # no terminal or process-group signal reaches it
        )
        # a chunk at most half the pipe (a wide row: fewer rows), so that handing one over while the
        # writer formats the previous one never waits for the writer
        pipe = _widen_pipe(self._writer.stdin)
        self._send_rows = min(chunk_rows, max(1, (pipe // 2 - 8) // self._row_bytes))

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
        """One row: t_k [s]; per vehicle y_k, the command and disturbance over the step, diagnostics
        (NaNs where a vehicle's are missing or not as many as its names)."""
        if self.rows < self.data.shape[0]:
            self._fill_row(
                self._data_bytes, self.rows * self._row_bytes, t, states, commands, disturbances, diagnostics
            )
        else:  # beyond the planned steps: the same packing into a row of its own
            row = bytearray(self._row_bytes)
            self._fill_row(row, 0, t, states, commands, disturbances, diagnostics)
            self._extra.append(np.frombuffer(row))
        self.rows += 1
        if self.rows - self._sent >= self._send_rows:
            self._flush()

    def record_messages(self, records: Sequence[MessageRecord]) -> None:
        if not self.series:
            return
        append = self._msg_buffer.append
        # the records of one step share its step and time objects: their text (repr of t, the
        # shortest exact form, a few thousand instructions) once per distinct pair; the middle of a
        # line (source to outcome) once per distinct content, kept for the run
        middles = self._msg_middles
        last_step: object = None
        last_t: object = None
        last_send: object = None
        head = step_text = send_text = ""
        for step, t, source, destination, size, outcome, send_step in records:  # MessageRecord fields
            if t is not last_t or step is not last_step:
                last_step, last_t, step_text = step, t, str(step)
                head = f"{step_text},{t!r},"
            middle = middles.get((source, destination, size, outcome))
            if middle is None:
                middle = middles[(source, destination, size, outcome)] = (
                    f"{source},{destination},{size},{outcome},"
                )
            if send_step is step:
                append(f"{head}{middle}{step_text}")
                continue
            if send_step != last_send:  # the deliveries of one step mostly share their send step
                last_send, send_text = send_step, str(send_step)
            append(f"{head}{middle}{send_text}")
        if len(self._msg_buffer) >= 4 * self.chunk_rows:
            self._flush()

    def _rows(self, start: int, stop: int) -> np.ndarray:
        """Rows [start, stop) as recorded (those beyond the planned steps included)."""
        planned = self.data.shape[0]
        rows = self.data[min(start, planned) : min(stop, planned)]
        if stop > planned:
            extra = self._extra[max(start - planned, 0) : stop - planned]
            rows = np.vstack([rows, np.asarray(extra, dtype=float).reshape(-1, len(self.columns))])
        return rows

    def _flush(self) -> None:
        if not self.series:
            return
        if self.rows > self._sent:
            if not self._writer_lost:
                chunk = np.ascontiguousarray(self._rows(self._sent, self.rows), dtype="<f8")
                try:  # the header, then the rows' bytes as they lie in the array (no copy)
                    self._writer.stdin.write(struct.pack("<II", *chunk.shape))
                    self._writer.stdin.write(memoryview(chunk).cast("B"))
                    self._writer.stdin.flush()
                except OSError as exc:  # BrokenPipeError: the writer process is gone
                    self._writer_lost = True
                    log.error("the timeseries.csv writer process is gone (%s); its rows follow at close", exc)
            self._sent = self.rows
        if self._msg_buffer:
            _write_all(self._msg_fd, ("\n".join(self._msg_buffer) + "\n").encode())
            self._msg_buffer.clear()

    def timeseries(self) -> dict[str, np.ndarray]:
        """Every recorded row by column (the rows beyond the planned steps included): the values of
        timeseries.csv, bit for bit (the file holds their repr, which reads back exactly)."""
        rows = self._rows(0, self.rows)
        return {name: rows[:, i] for i, name in enumerate(self.columns)}

    def column(self, name: str) -> np.ndarray:
        """One recorded column over the rows written so far (those beyond the planned steps too)."""
        return self._rows(0, self.rows)[:, self.index[name]]

    def has(self, name: str) -> bool:
        return name in self.index

    def write_summary(self, summary: Mapping[str, Any]) -> None:
        path = self.out_dir / SUMMARY
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(_json_clean(summary), indent=2) + "\n", encoding="utf-8")
        tmp.replace(path)

    def close(self) -> None:
        """Flush both files, let the writer process finish (up to 120 s) and, if it died before it
        wrote every row, write the rest here. Idempotent."""
        if self._closed:
            return
        self._closed = True
        if not self.series:
            return
        try:
            self._flush()
        finally:
            if self._msg_fd is not None:
                os.close(self._msg_fd)
                self._msg_fd = None
            try:
                self._writer.stdin.close()
            except OSError:  # the writer process is gone (a broken pipe)
                self._writer_lost = True
            finally:
                try:
                    code = wait_exit(self._writer, 120)
                except subprocess.TimeoutExpired:
                    self._writer.kill()
                    self._writer.wait()
                    code = "killed after 120 s"
                if code != 0 or self._writer_lost:
                    log.error("the timeseries.csv writer process exited with %s", code)
                    self._complete_timeseries()

    def _complete_timeseries(self) -> None:
        """After the writer process died: cut a torn last line of timeseries.csv, then append the
        rows it lacks from memory, formatted as the writer formats them."""
        path = self.out_dir / TIMESERIES
        data = path.read_bytes()
        end = data.rfind(b"\n") + 1
        written = max(data.count(b"\n", 0, end) - 1, 0)  # data lines (the header is the first)
        fd = os.open(path, os.O_WRONLY | _BINARY)
        try:
            os.ftruncate(fd, end)
            os.lseek(fd, end, os.SEEK_SET)
            for start in range(written, self.rows, self.chunk_rows):
                _write_all(fd, _csv_lines(self._rows(start, min(start + self.chunk_rows, self.rows))))
        finally:
            os.close(fd)
        log.warning("timeseries.csv: %d rows written by the recorder itself", max(self.rows - written, 0))
