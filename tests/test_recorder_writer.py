"""The timeseries writer process on its exit paths: it ignores the stop signals, a chunk cut short
gives its whole rows, and when it dies (SIGKILL, even inside a write) the recorder completes the file
itself, byte-identical to what the writer would have written."""

import os
import signal
import struct
import subprocess
import sys
import time

import numpy as np
import pytest

from orchestrator.common import wait_exit
from orchestrator.runtime.recorder import _WRITER_SOURCE, Recorder

ROWS = 50


def running(pid: int) -> bool:
    """The process exists and is not a zombie (an orphan's zombie may wait for init to reap it)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def wait_gone(pids: list[int], timeout_s: float) -> list[int]:
    """Poll until none of ``pids`` runs or ``timeout_s`` has passed; the ones still running."""
    deadline = time.monotonic() + timeout_s
    while True:
        alive = [p for p in pids if running(p)]
        if not alive or time.monotonic() > deadline:
            return alive
        time.sleep(0.005)


def record(rec: Recorder, start: int, stop: int) -> None:
    for k in range(start, stop):
        rec.record_step(
            k * 0.01, {"A": [k / 3 + i for i in range(10)]}, {"A": (k / 7, 0.0, -1.0)}, {"A": [0.1] * 5}, {}
        )


def reference(tmp_path) -> bytes:
    with Recorder(tmp_path / "ref", vehicles=["A"], diagnostics={}, steps=ROWS, chunk_rows=10) as rec:
        record(rec, 0, ROWS)
    return (tmp_path / "ref" / "timeseries.csv").read_bytes()


def test_the_writer_ignores_the_stop_signals(tmp_path):
    rec = Recorder(tmp_path / "run", vehicles=["A"], diagnostics={}, steps=ROWS, chunk_rows=10)
    record(rec, 0, 20)
    path = tmp_path / "run" / "timeseries.csv"
    deadline = time.monotonic() + 60
    while path.read_bytes().count(b"\n") < 21:  # the barrier: its handlers are set, it has written
        assert time.monotonic() < deadline, "the writer wrote nothing"
        time.sleep(0.005)
    for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        rec._writer.send_signal(s)
    record(rec, 20, ROWS)
    rec.close()
    assert rec._writer.returncode == 0
    assert path.read_bytes() == reference(tmp_path)


def test_a_dead_writer_s_rows_are_written_at_close_and_a_torn_line_is_cut(tmp_path):
    rec = Recorder(tmp_path / "run", vehicles=["A"], diagnostics={}, steps=ROWS, chunk_rows=10)
    record(rec, 0, 25)  # two chunks sent
    rec._writer.kill()
    rec._writer.wait()
    path = tmp_path / "run" / "timeseries.csv"
    with open(path, "ab") as f:  # as if the kill had cut a write short
        f.write(b"0.25,1.0833,2.08")
    record(rec, 25, ROWS)  # the next chunk meets a broken pipe: kept in memory
    rec.close()
    assert path.read_bytes() == reference(tmp_path)
    assert rec.column("A.x").tolist() == [k / 3 for k in range(ROWS)]


def test_a_chunk_cut_short_in_the_pipe_gives_its_whole_rows(tmp_path):
    path = tmp_path / "timeseries.csv"
    path.write_text("a,b,c\n")
    values = np.arange(30, dtype="<f8") / 7  # 10 rows of 3
    data = struct.pack("<II", 10, 3) + values.tobytes()
    cut = data[: 8 + 8 * 3 * 4 + 12]  # 4 whole rows and a half
    proc = subprocess.run([sys.executable, "-c", _WRITER_SOURCE, str(path)], input=cut, timeout=60)
    assert proc.returncode == 0
    lines = path.read_text().splitlines()
    assert lines[1:] == [",".join(map(repr, values[3 * i : 3 * i + 3].tolist())) for i in range(4)]
    assert path.read_bytes().endswith(b"\n")


def test_whole_lines_when_the_recording_process_is_killed_mid_chunk(tmp_path):
    # the run's process is SIGKILLed while it hands a chunk to the writer: only whole rows land
    script = f"""
import os, signal, struct
from orchestrator.runtime.recorder import Recorder
rec = Recorder({str(tmp_path)!r}, vehicles=["A"], diagnostics={{}}, steps=100, chunk_rows=10)
for k in range(25):
    rec.record_step(k * 0.1, {{"A": [k / 3] * 10}}, {{"A": (0.0, 0.0, 0.0)}}, {{"A": [0.0] * 5}}, {{}})
half = struct.pack("<II", 10, len(rec.columns)) + bytes(8 * len(rec.columns) * 3 + 5)
rec._writer.stdin.write(half)
rec._writer.stdin.flush()
print(rec._writer.pid, flush=True)
os.kill(os.getpid(), signal.SIGKILL)
"""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    proc = subprocess.run(
        [sys.executable, "-c", script], cwd=root, timeout=60, stdout=subprocess.PIPE, text=True
    )
    assert proc.returncode == -9
    writer = int(proc.stdout.split()[0])
    assert wait_gone([writer], 60.0) == [], "the orphaned writer did not exit at the end of its input"
    text = (tmp_path / "timeseries.csv").read_text()
    lines = text.splitlines()
    assert text.endswith("\n") and len(lines) == 1 + 20 + 3
    width = len(lines[0].split(","))
    assert all(len(line.split(",")) == width for line in lines)


def test_wait_exit_gives_the_exit_code_and_times_out_on_a_child_that_runs_on():
    """orchestrator.common.wait_exit, which waits for the writer and for agent processes: the child's
    exit code (reaped), Popen.wait's TimeoutExpired for one still running, the code again once known."""
    quick = subprocess.Popen([sys.executable, "-c", "raise SystemExit(7)"])
    assert wait_exit(quick, 60) == 7 and quick.returncode == 7
    assert wait_exit(quick, 0) == 7  # known already: no wait
    slow = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        with pytest.raises(subprocess.TimeoutExpired):
            wait_exit(slow, 0.2)
        assert slow.poll() is None
    finally:
        slow.kill()
        assert wait_exit(slow, 60) == -signal.SIGKILL


def test_the_writer_exits_at_the_end_of_its_input_with_every_row_written(tmp_path):
    """The writer leaves by os._exit once its file is closed: exit code 0, no row lost."""
    with Recorder(tmp_path / "r", vehicles=["A"], diagnostics={}, steps=ROWS, chunk_rows=10) as rec:
        record(rec, 0, ROWS)
        writer = rec._writer
    assert writer.returncode == 0
    assert (tmp_path / "r" / "timeseries.csv").read_bytes() == reference(tmp_path)
