"""The lock-step's bounded busy-wait (orchestrator/hosting/busywait.py): the budget parsed and chosen
(auto: spin only when the orchestrator and its agent processes fit the CPUs), ``spin`` itself, the
collector waking a blocked orchestrator only, ``--busy-wait-us`` refused where nothing waits; with
real agent processes (``multiprocess``), over Zenoh and over the pipe with spinning forced on: the
same bits as in-process; auto's choice reaches the spawned processes. (An agent's error and a step
timeout while spinning: tests/test_pipe_link.py.)"""

from __future__ import annotations

import queue
import subprocess
import sys
from pathlib import Path

import pytest

from orchestrator.common import SCENARIOS_DIR
from orchestrator.hosting import busywait
from orchestrator.hosting.collector import TAKEN, ReplyCollector
from orchestrator.hosting.wire import GROUP_REPLY, encode_group
from orchestrator.hosting.zenoh_hosts import ProcessHost
from orchestrator.runtime.master import run_scenario
from tests.test_distributed import case2, case2_in_process  # noqa: F401 (a fixture, used below)
from tests.test_transport import (
    HOSTS,
    PROBE,
    agent_children,
    probe_configs,
    probe_requests,
)

CLI = str(Path(sys.executable).with_name("auv-cosim"))
QUICK = SCENARIOS_DIR / "examples" / "quick_formation.toml"
FORCED = 0.002  # spinning on whatever the machine: the path under test


@pytest.mark.parametrize(("text", "seconds"), [("auto", None), ("AUTO", None), ("0", 0.0), ("1000000", 1.0)])
def test_a_budget_is_auto_or_whole_microseconds(text, seconds):
    assert busywait.parse_budget(text) == seconds


@pytest.mark.parametrize("text", ["-1", "1000001", "1.5", "abc", ""])
def test_a_bad_budget_names_the_value_and_what_is_valid(text):
    with pytest.raises(ValueError) as info:
        busywait.parse_budget(text)
    assert f"--busy-wait-us {text!r} is not valid" in str(info.value)
    assert "auto, or whole microseconds from 0" in str(info.value) and "1000000" in str(info.value)


def test_auto_spins_only_when_the_orchestrator_and_its_processes_fit_the_cpus(monkeypatch):
    monkeypatch.setattr(busywait, "usable_cpus", lambda: 4)
    assert busywait.budget(3, None) == busywait.DEFAULT_BUDGET_S  # 1 + 3 processes on 4 CPUs
    assert busywait.budget(4, None) == 0.0
    assert busywait.budget(4, 0.0005) == 0.0005  # asked for: whatever the CPUs
    assert busywait.budget(1, 0.0) == 0.0
    assert busywait.usable_cpus.__module__ == __name__  # (the patched one)


def test_the_usable_cpus_are_at_least_one():
    assert busywait.usable_cpus() >= 1


def test_spin_returns_the_first_true_answer_or_none_when_the_budget_runs_out():
    answers = iter([None, [], 0, ["ready"], "never asked"])
    asked = []

    def ready():
        asked.append(1)
        return next(answers)

    assert busywait.spin(ready, 10.0) == ["ready"]
    assert len(asked) == 4
    assert busywait.spin(lambda: False, 0.0005) is None  # never ready: gives up after the budget
    assert busywait.spin(lambda: 1 / 0, 0.0) is None  # no budget: not asked at all


def _reply(k: int) -> bytes:
    return encode_group(GROUP_REPLY, k, [])


def test_the_collector_wakes_only_an_orchestrator_that_blocks():
    events: queue.SimpleQueue = queue.SimpleQueue()
    c = ReplyCollector(events)
    c.arm(0, ["A", "B"])
    assert c.offer("A", _reply(0)) == TAKEN
    assert c.offer("B", _reply(0)) == TAKEN  # busy-waiting (block not called): no wake-up queued
    assert c.done() and events.empty()
    assert not c.block()  # nothing owed: the caller does not wait
    c.arm(1, ["A", "B"])
    assert c.offer("A", _reply(1)) == TAKEN
    assert c.block()  # B still owed: its reply wakes the waiter
    assert events.empty()
    assert c.offer("B", _reply(1)) == TAKEN
    assert events.get_nowait() == ("", "all", None)
    c.arm(2, ["A"])  # a new step: no waiter until block says so
    assert c.offer("A", _reply(2)) == TAKEN and events.empty()


def _replied(host, k: int, gid: str = "A") -> None:
    host._collector.arm(k, [gid])
    assert host._collector.offer(gid, _reply(k)) == TAKEN


@pytest.mark.parametrize("busy_wait_s", [0.0, FORCED])
def test_news_queued_during_a_step_are_looked_at_by_a_wait_that_spins_too(busy_wait_s):
    """A malformed frame from a group's own session, queued after its reply: the next step's wait
    takes it (the group fails) instead of spinning past it, as the blocking wait does. (The wait
    alone, with the collector and the events queue of a host that was not started.)"""
    host = ProcessHost(busy_wait_s=busy_wait_s)
    host._zids["A"] = "zid-of-A"
    _replied(host, 5)
    host._events.put(("A", "msg", (b"\xee not a frame", "zid-of-A")))
    failures: dict[str, str] = {}
    host._await_replies(5, {"A": ["A"]}, failures)  # every reply in at once
    assert failures == {}
    host._collector.arm(6, ["A"])
    done = host._collector.done

    def reply_comes_while_spinning() -> bool:  # A's step-6 reply arrives at the first look
        host._collector.offer("A", _reply(6))
        return done()

    host._collector.done = reply_comes_while_spinning
    host._await_replies(6, {"A": ["A"]}, failures)
    assert failures == {"A": "malformed frame from its agent process (13 bytes) during step 6"}
    assert host._events.empty()
    _replied(host, 7)  # nothing queued: a spinning wait returns at once, a blocking one too
    host._await_replies(7, {"A": ["A"]}, failures)
    assert len(failures) == 1


def test_cli_refuses_a_busy_wait_where_nothing_waits_and_a_bad_value(tmp_path):
    def cli(*args):
        cmd = [CLI, "run", str(QUICK), "--no-progress", "--out", str(tmp_path / "out"), *args]
        return subprocess.run(cmd, capture_output=True, text=True, timeout=120)

    out = cli("--agents", "inprocess", "--busy-wait-us", "500")
    assert out.returncode == 2 and "--busy-wait-us: only for --agents processes or external" in out.stderr
    out = cli("--busy-wait-us", "soon")
    assert out.returncode == 2 and "--busy-wait-us 'soon' is not valid" in out.stderr, out.stderr
    assert not (tmp_path / "out" / "timeseries.csv").exists()


# -- with agent processes


@pytest.mark.multiprocess
@pytest.mark.timeout(600)
@pytest.mark.parametrize("link", ["zenoh", "pipe"])
def test_a_run_that_spins_gives_the_in_process_bytes(tmp_path, case2_in_process, link):  # noqa: F811
    sc = case2(3.0)
    options = {"agent_link": link, "busy_wait_s": FORCED}
    res = run_scenario(sc, agents="processes", out_dir=tmp_path, agents_per_process=2, host_options=options)
    assert res.completed, res.stopped_reason
    for f in ("timeseries.csv", "messages.csv"):
        assert (tmp_path / f).read_bytes() == (case2_in_process / f).read_bytes(), f
    assert agent_children() == []


@pytest.mark.multiprocess
@pytest.mark.timeout(120)
def test_auto_chooses_from_the_spawned_processes_and_the_cpus(monkeypatch):
    configs = probe_configs(2)
    monkeypatch.setattr(busywait, "usable_cpus", lambda: 2)
    for groups, expected in (([["L", "F1"]], busywait.DEFAULT_BUDGET_S), ([["L"], ["F1"]], 0.0)):
        with HOSTS["pipe"](factory=PROBE, groups=groups) as host:
            host.start(configs)
            assert host.busy_wait_s == expected, groups
            budgets = {p.args[p.args.index("--busy-wait-us") + 1] for p in host.procs.values()}
            assert budgets == {str(round(expected * 1e6))}
            host.exchange(probe_requests(list(configs), 0, {}))
    assert agent_children() == []
