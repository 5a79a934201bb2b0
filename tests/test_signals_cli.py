"""`auv-cosim run` as a process, stopped by a signal once its progress bar has moved: SIGTERM and
SIGHUP stop it at a step boundary (exit 128 + N, summary.json says so, every row whole); SIGKILL
leaves whole lines only and no agent process outlives it by more than the Zenoh lease.

Every test here starts the command (and, with ``--agents processes``, its agents and Zenoh sessions):
``multiprocess``. The barrier before the signal is the progress bar's first non-zero time on stderr.
"""

from __future__ import annotations

import csv
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from orchestrator.hosting.session import LEASE_MS
from tests.test_recorder_writer import running, wait_gone

pytestmark = pytest.mark.multiprocess

ROOT = Path(__file__).resolve().parent.parent
CASE2 = ROOT / "scenarios" / "paper" / "case2_event.toml"  # 200 s: far from done when stopped
H = 0.01  # its step [s]
PROGRESS = re.compile(rb"t ?= ?(\d+\.\d)/")  # the bar (a terminal) or the plain line (a pipe)


def start_run(agents: str, out: Path) -> subprocess.Popen:
    exe = Path(sys.executable).parent / "auv-cosim"
    return subprocess.Popen(
        [str(exe), "run", str(CASE2), "--agents", agents, "--out", str(out)],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        cwd=ROOT,
        env=dict(os.environ, PYTHONPATH=str(ROOT)),
    )


def wait_for_progress(proc: subprocess.Popen, past_s: float = 0.0) -> bytes:
    """Read stderr until the progress bar shows a simulated time > ``past_s``; what was read."""
    seen = b""
    while not any(float(m) > past_s for m in PROGRESS.findall(seen)):
        chunk = os.read(proc.stderr.fileno(), 65536)
        if not chunk:
            raise AssertionError(f"the run ended before any progress: {seen[-3000:]!r}")
        seen += chunk
    return seen


def children(pid: int) -> dict[int, bytes]:
    """The child processes of ``pid``: pid -> command line."""
    found = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as f:
                ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            with open(f"/proc/{entry}/cmdline", "rb") as f:
                cmd = f.read()
        except OSError:
            continue
        if ppid == pid:
            found[int(entry)] = cmd
    return found


def whole_lines(path: Path) -> list[list[str]]:
    """The CSV's rows, after checking that every line is whole: it ends with a newline and has the
    header's number of fields."""
    data = path.read_bytes()
    assert data.endswith(b"\n"), f"{path.name} ends inside a line: {data[-200:]!r}"
    with open(path, newline="") as fh:
        table = list(csv.reader(fh))
    bad = [i for i, r in enumerate(table) if len(r) != len(table[0])]
    assert bad == [], f"{path.name}: lines {bad[:5]} do not have the header's {len(table[0])} fields"
    return table


def stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.kill()
        proc.wait()
    for stream in (proc.stdout, proc.stderr):
        stream.close()


@pytest.mark.timeout(300)
@pytest.mark.parametrize(
    ("agents", "signum"),
    [
        ("inprocess", signal.SIGTERM),
        ("inprocess", signal.SIGHUP),
        ("processes", signal.SIGTERM),
        ("processes", signal.SIGHUP),
    ],
)
def test_sigterm_and_sighup_stop_the_run_at_a_step_boundary(tmp_path, agents, signum):
    out = tmp_path / "run"
    proc = start_run(agents, out)
    try:
        wait_for_progress(proc)
        agent_pids = [p for p, cmd in children(proc.pid).items() if b"agent_process" in cmd]
        assert len(agent_pids) == (4 if agents == "processes" else 0)
        proc.send_signal(signum)
        stdout, _ = proc.communicate(timeout=120)
        assert proc.returncode == 128 + signum, stdout
        name = signal.Signals(signum).name
        s = json.loads((out / "summary.json").read_text())
        m = re.fullmatch(rf"stopped by {name} at t = (\S+) s \(step (\d+)\)", s["stopped_reason"])
        assert s["completed"] is False and m, s["stopped_reason"]
        step = int(m.group(2))
        assert step == s["step"] >= 50 and float(m.group(1)) == pytest.approx(step * H, rel=1e-5)
        assert f"STOPPED: {s['stopped_reason']}" in stdout.decode()
        rows = whole_lines(out / "timeseries.csv")
        assert len(rows) == 1 + step and float(rows[-1][0]) == (step - 1) * H  # steps 0..step-1
        msgs = whole_lines(out / "messages.csv")
        assert max(int(r[0]) for r in msgs[1:]) == step - 1  # nothing after the stop
        assert wait_gone(agent_pids, 0.0) == []  # the run reaped its agents before it exited
    finally:
        stop(proc)


@pytest.mark.timeout(300)
@pytest.mark.parametrize("agents", ["inprocess", "processes"])
def test_sigkill_leaves_whole_lines_and_no_agent_outlives_the_lease(tmp_path, agents):
    out = tmp_path / "run"
    proc = start_run(agents, out)
    agent_pids: list[int] = []
    try:
        wait_for_progress(proc, past_s=5.0)  # the first chunk (250 rows) is handed over
        kids = children(proc.pid)
        agent_pids = [p for p, cmd in kids.items() if b"agent_process" in cmd]
        writer = [p for p, cmd in kids.items() if b"timeseries.csv" in cmd]
        assert len(agent_pids) == (4 if agents == "processes" else 0) and len(writer) == 1
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=60)
        killed = time.monotonic()
        assert proc.returncode == -signal.SIGKILL
        margin_s = 9.0  # two shared cores under a test suite: generous
        left = wait_gone(agent_pids, LEASE_MS / 1000 + margin_s)
        outlived = time.monotonic() - killed
        assert left == [], f"agent processes {left} outlived the orchestrator by {outlived:.2f} s"
        assert wait_gone(writer, 60.0) == []  # the writer ends at the end of its input
        if agent_pids:
            print(f"\nthe last agent process was gone {outlived:.3f} s after the orchestrator's SIGKILL")
        rows = whole_lines(out / "timeseries.csv")
        assert len(rows) > 1 + 250 and [float(r[0]) for r in rows[1:]] == [
            k * H for k in range(len(rows) - 1)
        ]
        whole_lines(out / "messages.csv")
        assert not (out / "summary.json").exists()  # no teardown ran: only whole lines were promised
    finally:
        stop(proc)
        for pid in agent_pids:
            if running(pid):
                os.kill(pid, signal.SIGKILL)
