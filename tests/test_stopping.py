"""Stopping a run on a signal and pacing it in real time, in process: the handlers (installed in the
main thread only, restored afterwards, an ignored signal left ignored), the stop at a step boundary
with its reason, summary.json's ``realtime``, and `auv-cosim run`'s options and exit codes. The
signals are raised in the main thread (``signal.raise_signal``: handled before it returns); a
signal sent to the process may be taken by another of its threads, whose handler then runs later."""

import argparse
import csv
import json
import math
import signal
import threading
import time
from pathlib import Path

import pytest

from orchestrator import cli as top_cli
from orchestrator.runtime import cli as run_cli
from orchestrator.runtime.master import RunResult, run_scenario
from orchestrator.runtime.pacing import Pacer
from orchestrator.runtime.signals import SignalStop, StopSignals
from tests.test_master import FILES, short

OUTPUTS = ("timeseries.csv", "messages.csv", "scenario.toml")


def rows(out: Path) -> list[list[str]]:
    with open(out / "timeseries.csv", newline="") as fh:
        return list(csv.reader(fh))


@pytest.fixture
def sentinel_handlers():
    """SIGTERM and SIGHUP set to a handler of the test's, restored afterwards; the calls it got."""
    calls: list[int] = []
    saved = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGHUP)}

    def handler(signum, frame):
        calls.append(signum)

    for s in saved:
        signal.signal(s, handler)
    yield handler, calls
    for s, h in saved.items():
        signal.signal(s, h)


def test_stop_signals_flag_in_the_loop_raise_at_setup_and_on_a_second_signal(sentinel_handlers):
    handler, calls = sentinel_handlers
    with StopSignals() as s:
        assert signal.getsignal(signal.SIGTERM) != handler
        with pytest.raises(SignalStop) as info:  # while setting up: at once
            signal.raise_signal(signal.SIGTERM)
        assert info.value.signum == signal.SIGTERM and s.requested == []
        s.immediate = False  # the loop runs: the first signal is only recorded
        signal.raise_signal(signal.SIGHUP)
        signal.raise_signal(signal.SIGTERM)
        assert s.requested == [signal.SIGHUP, signal.SIGTERM]
        with pytest.raises(SignalStop) as info:  # the same kind again while stopping: at once
            signal.raise_signal(signal.SIGHUP)
        assert info.value.signum == signal.SIGHUP and isinstance(info.value, KeyboardInterrupt)
    assert signal.getsignal(signal.SIGTERM) is handler and signal.getsignal(signal.SIGHUP) is handler
    assert calls == []


def test_an_ignored_signal_stays_ignored_and_a_worker_thread_installs_nothing(sentinel_handlers):
    handler, _ = sentinel_handlers
    signal.signal(signal.SIGHUP, signal.SIG_IGN)  # as under nohup
    with StopSignals():
        assert signal.getsignal(signal.SIGHUP) == signal.SIG_IGN
        assert signal.getsignal(signal.SIGTERM) != handler
    assert signal.getsignal(signal.SIGTERM) is handler
    seen = {}

    def in_thread():
        with StopSignals():
            seen["term"] = signal.getsignal(signal.SIGTERM)

    t = threading.Thread(target=in_thread)
    t.start()
    t.join(timeout=60)
    assert seen["term"] is handler


@pytest.mark.parametrize(
    ("signum", "reason"),
    [
        (signal.SIGTERM, "stopped by SIGTERM at t = 1 s (step 100)"),
        (signal.SIGHUP, "stopped by SIGHUP at t = 1 s (step 100)"),
        (signal.SIGINT, "interrupted (Ctrl-C) at t = 1 s (step 100)"),
    ],
)
def test_a_signal_stops_the_run_at_a_step_boundary_with_partial_results(
    tmp_path, sentinel_handlers, signum, reason
):
    handler, calls = sentinel_handlers
    previous_int = signal.getsignal(signal.SIGINT)

    def progress(done, steps, t, sent, **_):
        if done == 100:
            signal.raise_signal(signum)  # handled at once: the flag; the loop stops before step 100

    res = run_scenario(short(tmp_path, 2.0), out_dir=tmp_path / "run", progress=progress)
    assert not res.completed and res.step == 100 and res.signal == signum
    assert res.stopped_reason == reason
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert s["completed"] is False and s["stopped_reason"] == reason and s["step"] == 100
    assert "realtime" not in s
    for f in FILES:
        assert (tmp_path / "run" / f).is_file()
    table = rows(tmp_path / "run")
    assert len(table) == 1 + 100 and all(len(r) == len(table[0]) for r in table)
    assert float(table[-1][0]) == 99 * 0.01  # the last row is step 99's
    assert signal.getsignal(signal.SIGTERM) is handler and signal.getsignal(signal.SIGINT) is previous_int
    assert calls == []


def test_a_run_in_a_worker_thread_leaves_the_handlers_alone(tmp_path, sentinel_handlers):
    handler, _ = sentinel_handlers
    seen = []

    def progress(done, steps, t, sent, **_):
        seen.append(signal.getsignal(signal.SIGTERM))

    result = {}
    t = threading.Thread(
        target=lambda: result.update(
            r=run_scenario(short(tmp_path, 0.5), out_dir=tmp_path / "r", progress=progress)
        )
    )
    t.start()
    t.join(timeout=120)
    assert result["r"].completed and seen and all(h is handler for h in seen)


FACTOR = 10.0  # 20 s in 2 s: 200 steps/s, a tenth of what the quick scenario runs at unpaced here


def test_realtime_paces_the_run_and_changes_no_output(tmp_path):
    sc = short(tmp_path, 20.0)
    base = run_scenario(sc, out_dir=tmp_path / "base")
    lateness = []
    t0 = time.perf_counter()
    paced = run_scenario(
        sc,
        out_dir=tmp_path / "paced",
        realtime=FACTOR,
        progress=lambda *a, **status: lateness.append(status["lateness"]),
    )
    wall = time.perf_counter() - t0
    assert base.completed and paced.completed
    for f in OUTPUTS:
        assert (tmp_path / "base" / f).read_bytes() == (tmp_path / "paced" / f).read_bytes(), f
    rt = paced.summary["realtime"]
    assert set(rt) == {"factor", "overruns", "max_lateness_s", "mean_lateness_s"}
    assert rt["factor"] == FACTOR and isinstance(rt["overruns"], int)
    assert 0.0 <= rt["mean_lateness_s"] <= rt["max_lateness_s"]
    assert json.loads((tmp_path / "paced" / "summary.json").read_text())["realtime"] == rt
    assert "realtime" not in base.summary
    paced_s = (sc.simulation.steps - 1) * sc.simulation.step / FACTOR  # when the last step may start
    assert wall >= paced_s  # the lower bound pacing guarantees
    assert len(lateness) == sc.simulation.steps // 50 and all(x >= 0 for x in lateness)
    print(
        f"\n20 s of the quick scenario at factor {FACTOR:g}: wall {wall:.3f} s (paced {paced_s:.3f} s), "
        f"unpaced {base.wall_time_s:.3f} s; overruns {rt['overruns']}, lateness max "
        f"{rt['max_lateness_s'] * 1e3:.2f} ms, mean {rt['mean_lateness_s'] * 1e3:.3f} ms"
    )


def test_a_factor_the_machine_cannot_meet_reports_overruns(tmp_path):
    res = run_scenario(short(tmp_path, 0.5), out_dir=tmp_path / "run", realtime=1e6)
    rt = res.summary["realtime"]
    assert res.completed and rt["overruns"] > 0 and rt["max_lateness_s"] > 1e-8


def test_the_pacer_sleeps_until_each_slot_and_never_when_late(monkeypatch):
    clock = {"now": 100.0}
    slept = []
    monkeypatch.setattr(time, "perf_counter", lambda: clock["now"])
    monkeypatch.setattr(
        time, "sleep", lambda s: (slept.append(s), clock.__setitem__("now", clock["now"] + s))
    )
    pacer = Pacer(0.01, 2.0)  # a step every 5 ms
    pacer(0)
    clock["now"] += 0.001
    pacer(1)  # 4 ms early: sleeps until its slot
    clock["now"] += 0.008
    pacer(2)  # 3 ms late: no sleep, not an overrun (less than one step behind)
    clock["now"] += 0.010
    pacer(3)  # 8 ms late: an overrun
    assert slept == [pytest.approx(0.004)]
    s = pacer.summary()
    assert s["factor"] == 2.0 and s["overruns"] == 1
    assert s["max_lateness_s"] == pytest.approx(0.008)
    assert s["mean_lateness_s"] == pytest.approx((0.0 + 0.0 + 0.003 + 0.008) / 4)


@pytest.mark.parametrize("factor", [0.0, -1.0, math.inf, math.nan])
def test_run_scenario_refuses_a_bad_factor(tmp_path, factor):
    with pytest.raises(ValueError, match="realtime factor"):
        run_scenario(short(tmp_path, 0.1), out_dir=tmp_path / "run", realtime=factor)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="auv-cosim run")
    run_cli.add_arguments(p)
    return p


def test_the_realtime_option(capsys):
    assert parser().parse_args([]).realtime is None
    assert parser().parse_args(["--realtime"]).realtime == 1.0
    assert parser().parse_args(["x.toml", "--realtime"]).realtime == 1.0
    assert parser().parse_args(["--realtime", "2.5", "x.toml"]).realtime == 2.5
    for bad in ("0", "-1", "inf", "nan", "fast"):
        with pytest.raises(SystemExit) as info:
            parser().parse_args(["--realtime", bad])
        assert info.value.code == 2
        assert "argument --realtime: FACTOR must be a finite number > 0" in capsys.readouterr().err


def test_run_help_lists_the_exit_codes(capsys):
    with pytest.raises(SystemExit):
        top_cli.main(["run", "--help"])
    out = capsys.readouterr().out
    assert "--realtime [FACTOR]" in out
    assert "exit codes:\n  0      the run completed\n" in out
    assert "  128+N  stopped by signal N" in out and "130 Ctrl-C (SIGINT), 143 SIGTERM, 129 SIGHUP" in out


@pytest.mark.parametrize(
    ("completed", "signum", "code"), [(True, None, 0), (False, None, 1), (False, 2, 130), (False, 15, 143)]
)
def test_the_exit_code_follows_the_result(tmp_path, monkeypatch, completed, signum, code):
    short(tmp_path, 0.1)
    summary = json.loads(json.dumps({"x": 1}))

    def fake_run(scenario, **kw):
        return RunResult(tmp_path, completed, "why", 0.0, 0, 10, 0.0, summary, signal=signum)

    monkeypatch.setattr(run_cli, "run_scenario", fake_run)
    monkeypatch.setattr(run_cli, "format_summary", lambda s: "summary")
    args = parser().parse_args([str(tmp_path / "scenario.in.toml"), "--no-progress"])
    assert run_cli.main(args) == code
