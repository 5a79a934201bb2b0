"""Agents on a second host, for real: two Linux network namespaces joined by a veth pair
(tests/netns.py). The orchestrator runs as a Zenoh router in one namespace, the agents are started
by hand in the other, as a user would on two machines; the results are byte-identical to the
in-process run. A pulled cable (the veth set down mid-run) is detected and reported, and the
orchestrator exits with its partial results. Both sides authenticate with mutual TLS, set up as
docs/security.md tells a user to (`auv-cosim credentials new`); an agent without a certificate is
refused with a clear message on both sides. Skipped where namespaces cannot be made (needs root)."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from orchestrator.common import SCENARIOS_DIR
from orchestrator.runtime.master import run_scenario
from orchestrator.runtime.scenario import load_scenario
from tests.netns import Hosts, skip_reason, two_hosts

pytestmark = [
    pytest.mark.multiprocess,
    pytest.mark.skipif(skip_reason() is not None, reason=str(skip_reason())),
]

QUICK = SCENARIOS_DIR / "examples" / "quick_formation.toml"
CLI = str(Path(sys.executable).with_name("auv-cosim"))
PORT = 7447


class Orchestrator:
    """`auv-cosim run --agents external` in namespace a; its stderr is read line by line, so a test can
    wait for a line it logs (the startup barrier, a scheduled event): explicit barriers, no sleep."""

    def __init__(self, hosts: Hosts, scenario: Path, out: Path, creds: Path, *extra: str) -> None:
        argv = [CLI, "run", str(scenario), "--agents", "external", "--out", str(out), "--no-progress"]
        argv += ["--endpoint", f"tls/{hosts.addr_a}:{PORT}", "--credentials", str(creds), *extra]
        self.proc = hosts.popen(hosts.ns_a, argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.lines: list[str] = []
        self.barrier = threading.Event()  # "startup barrier reached"
        self.link_down = threading.Event()  # the scenario's first link_down event was applied
        self.waiting = threading.Event()  # "waiting for agents: vehicles still missing ..." (every 10 s)
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stderr:
            self.lines.append(line)
            if "startup barrier reached" in line:
                self.barrier.set()
            if "link_down" in line:
                self.link_down.set()
            if "waiting for agents" in line:
                self.waiting.set()

    def wait(self, timeout: float) -> int:
        code = self.proc.wait(timeout=timeout)
        self._reader.join(timeout=5)
        return code

    def stderr(self) -> str:
        return "".join(self.lines)


def credentials(hosts: Hosts, directory: Path) -> Path:
    """`auv-cosim credentials new DIR --host ADDRESS`, as docs/security.md says."""
    made = subprocess.run(
        [CLI, "credentials", "new", str(directory), "--host", hosts.addr_a], capture_output=True
    )
    assert made.returncode == 0, made.stderr
    return directory


def start_agents(
    hosts: Hosts, groups: list[list[str]], logs: Path, creds: Path, *auth: str
) -> list[subprocess.Popen]:
    """One `auv-cosim agent --vehicle A [--vehicle B ...]` in namespace b per group."""
    logs.mkdir(parents=True, exist_ok=True)
    procs = []
    for group in groups:
        argv = [CLI, "agent", *(x for n in group for x in ("--vehicle", n))]
        argv += ["--connect", f"tls/{hosts.addr_a}:{PORT}", "--wait", "60"]
        argv += list(auth) if auth else ["--credentials", str(creds)]
        with open(logs / f"{'+'.join(group)}.log", "wb") as log:
            procs.append(hosts.popen(hosts.ns_b, argv, stdout=log, stderr=log))
    return procs


def stop(procs: list[subprocess.Popen], timeout: float = 20.0) -> list[int | None]:
    codes = []
    for p in procs:
        try:
            codes.append(p.wait(timeout=timeout))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
            codes.append(None)
    return codes


@pytest.mark.timeout(240)
@pytest.mark.parametrize("placement", ["one-per-vehicle", "groups"])
def test_agents_on_another_host_give_the_in_process_bytes(tmp_path: Path, placement: str):
    scenario = load_scenario(QUICK)
    run_scenario(scenario, out_dir=tmp_path / "inprocess", agents="inprocess")
    names = [v.name for v in scenario.vehicles]
    groups = [[n] for n in names] if placement == "one-per-vehicle" else [["F2", "L"], ["F1"]]
    with two_hosts() as hosts:
        creds = credentials(hosts, tmp_path / "creds")
        orch = Orchestrator(hosts, QUICK, tmp_path / "external", creds)
        agents = start_agents(hosts, groups, tmp_path / "agent-logs", creds)
        try:
            code = orch.wait(timeout=180)
        finally:
            agent_codes = stop(agents)
    assert code == 0, orch.stderr()[-3000:]
    assert orch.barrier.is_set()
    assert agent_codes == [0] * len(groups)
    for f in ("timeseries.csv", "messages.csv", "scenario.toml"):
        assert (tmp_path / "external" / f).read_bytes() == (tmp_path / "inprocess" / f).read_bytes(), f


@pytest.mark.timeout(240)
@pytest.mark.parametrize("placement", ["one-per-vehicle", "one-group"])
def test_a_pulled_cable_is_reported_and_the_partial_results_kept(tmp_path: Path, placement: str):
    out = tmp_path / "cut"
    names = [v.name for v in load_scenario(QUICK).vehicles]
    groups = [[n] for n in names] if placement == "one-per-vehicle" else [names]
    with two_hosts() as hosts:
        creds = credentials(hosts, tmp_path / "creds")
        orch = Orchestrator(hosts, QUICK, out, creds)
        agents = start_agents(hosts, groups, tmp_path / "agent-logs", creds)
        try:
            # mid-run: the quick scenario cuts a follower link at t = 8 s (of 20 s)
            assert orch.link_down.wait(timeout=120), orch.stderr()[-3000:]
            hosts.pull_cable()
            cut = time.monotonic()
            code = orch.wait(timeout=120)
            took = time.monotonic() - cut
        finally:
            agent_codes = stop(agents, timeout=30)
    assert code == 1, orch.stderr()[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] is False
    reason = summary["stopped_reason"]
    assert any(n in reason for n in names), reason
    if placement == "one-group":  # one process, one link: every vehicle it hosted is named
        assert all(n in reason for n in names) and "hosting " + ", ".join(names) in reason, reason
    assert "t =" in reason or "at step" in reason, reason
    assert agent_codes == [3] * len(groups)  # "the orchestrator's liveliness token disappeared"
    rows = (out / "timeseries.csv").read_text().splitlines()
    assert 1 < len(rows) < summary["steps"] + 1
    print(f"pulled cable ({placement}): orchestrator exited {took:.1f} s after the cut; {reason}")


@pytest.mark.timeout(240)
def test_an_agent_without_a_certificate_is_refused_with_a_clear_message_on_both_sides(tmp_path: Path):
    """The agent trusts the orchestrator's authority (it can check the server) but has no certificate
    of its own: the orchestrator's mutual TLS refuses it at the transport."""
    no_cert = tmp_path / "agent-no-cert.json5"
    with two_hosts() as hosts:
        creds = credentials(hosts, tmp_path / "creds")
        tls = {"root_ca_certificate": str(creds / "ca.pem"), "verify_name_on_connect": False}
        no_cert.write_text(json.dumps({"transport": {"link": {"tls": tls}}}))
        orch = Orchestrator(hosts, QUICK, tmp_path / "run", creds)
        try:
            (agent,) = start_agents(
                hosts, [["L"]], tmp_path / "logs", creds, "--zenoh-config", str(no_cert), "--wait", "10"
            )
            code = agent.wait(timeout=120)
            agent_log = (tmp_path / "logs" / "L.log").read_text()
            assert orch.waiting.wait(timeout=60), orch.stderr()[-3000:]
        finally:
            orch.proc.terminate()
            orch.wait(timeout=60)
    assert code == 1, agent_log
    assert "could not reach the orchestrator" in agent_log and "refused this session" in agent_log, agent_log
    assert "startup barrier reached" not in orch.stderr()
    waiting = next(line for line in orch.lines if "waiting for agents" in line)
    assert "L" in waiting and f"--credentials {creds}" in waiting, waiting
