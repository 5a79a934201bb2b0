"""The recorder: exact floats, incremental chunks, message log, summary with nulls."""

import csv
import json
import math
import subprocess
import sys
import time
from pathlib import Path

from orchestrator.runtime.netlog import MessageRecord
from orchestrator.runtime.recorder import Recorder


def test_rows_are_exact_and_flushed_in_chunks(tmp_path):
    values = [0.1 + 0.2, 1 / 3, -2.5e-17, 123456.789012345678]
    rec = Recorder(tmp_path, vehicles=["A"], diagnostics={"A": ("ref_x", "ref_y")}, steps=10, chunk_rows=2)
    cols = rec.columns
    assert cols[:3] == ["time", "A.x", "A.y"] and cols[11:14] == ["A.tau_u", "A.tau_q", "A.tau_r"]
    assert cols[14:19] == [f"A.tau_d{i}" for i in range(1, 6)] and cols[-2:] == ["A.ref_x", "A.ref_y"]
    for k in range(3):
        state = [values[k % 4] * (k + 1)] * 10
        rec.record_step(
            k * 0.01, {"A": state}, {"A": (1.0, 2.0, 3.0)}, {"A": [0.0] * 5}, {"A": (values[1], math.nan)}
        )
    assert rec._sent == 2  # a chunk of two rows went to the writer, the third is held
    rec.close()
    with open(tmp_path / "timeseries.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 3
    assert float(rows[1]["A.x"]) == values[1] * 2  # bit-exact round trip through repr
    assert float(rows[2]["time"]) == 2 * 0.01
    assert math.isnan(float(rows[0]["A.ref_y"]))
    assert rec.column("A.x").tolist() == [values[0], values[1] * 2, values[2] * 3]


def test_missing_diagnostics_become_nan(tmp_path):
    with Recorder(tmp_path, vehicles=["A"], diagnostics={"A": ("d",)}, steps=1) as rec:
        rec.record_step(0.0, {"A": [0.0] * 10}, {"A": (0.0, 0.0, 0.0)}, {"A": [0.0] * 5}, {"A": ()})
    assert math.isnan(rec.column("A.d")[0])


def test_messages_and_summary(tmp_path):
    with Recorder(tmp_path, vehicles=["A", "B"], diagnostics={}, steps=0) as rec:
        rec.record_messages(
            [
                MessageRecord(3, 0.03, "A", "B", 81, "sent", 3),
                MessageRecord(4, 0.04, "A", "B", 81, "delivered", 3),
            ]
        )
        rec.write_summary({"completed": False, "x": math.nan, "nested": {"y": [math.inf, 1.0]}})
    rows = list(csv.DictReader(open(tmp_path / "messages.csv")))
    assert rows[1] == {
        "step": "4",
        "time": "0.04",
        "source": "A",
        "destination": "B",
        "bytes": "81",
        "outcome": "delivered",
        "send_step": "3",
    }
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s == {"completed": False, "x": None, "nested": {"y": [None, 1.0]}}


def test_close_twice_is_safe_and_the_writer_is_gone(tmp_path):
    rec = Recorder(tmp_path, vehicles=["A"], diagnostics={}, steps=0)
    rec.close()
    rec.close()
    assert rec._writer.returncode == 0
    assert rec._msg_fd is None  # messages.csv closed


def test_chunks_survive_the_death_of_the_recording_process(tmp_path):
    # the run's process is SIGKILLed after two chunks: the writer child still writes both
    script = f"""
import os, signal
from orchestrator.runtime.recorder import Recorder
rec = Recorder({str(tmp_path)!r}, vehicles=["A"], diagnostics={{}}, steps=100, chunk_rows=10)
for k in range(25):
    rec.record_step(k * 0.1, {{"A": [k / 3] * 10}}, {{"A": (0.0, 0.0, 0.0)}}, {{"A": [0.0] * 5}}, {{}})
os.kill(os.getpid(), signal.SIGKILL)
"""
    proc = subprocess.run([sys.executable, "-c", script], cwd=Path(__file__).resolve().parents[1], timeout=60)
    assert proc.returncode == -9
    for _ in range(100):  # the orphaned writer finishes on its own
        rows = list(csv.DictReader(open(tmp_path / "timeseries.csv")))
        if len(rows) == 20:
            break
        time.sleep(0.05)
    assert len(rows) == 20
    assert float(rows[19]["A.x"]) == 19 / 3


def test_rows_beyond_the_planned_steps_are_kept_as_the_planned_ones(tmp_path):
    """A run that records more rows than it planned (steps=2 here): the extra rows go through the
    same packing (NaNs for missing diagnostics included) and reach the file and the columns."""
    rec = Recorder(tmp_path, vehicles=["A"], diagnostics={"A": ("d",)}, steps=2, chunk_rows=2)
    for k in range(5):
        diag = {"A": (k / 3,)} if k % 2 else {}
        rec.record_step(k * 0.01, {"A": [k + 0.1] * 10}, {"A": (1.0, 2.0, 3.0)}, {"A": [0.5] * 5}, diag)
    rec.close()
    with open(tmp_path / "timeseries.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [float(r["time"]) for r in rows] == [k * 0.01 for k in range(5)]
    assert rec.column("A.x").tolist() == [k + 0.1 for k in range(5)]
    d = rec.column("A.d").tolist()
    assert [d[1], d[3]] == [1 / 3, 3 / 3] and all(math.isnan(d[k]) for k in (0, 2, 4))
    assert [float(r["A.d"]) for r in rows][3] == 1.0 and math.isnan(float(rows[4]["A.d"]))
