"""Which AgentHost runs the agents: in-process, spawned processes or processes started by hand."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from orchestrator.common import AGENT_LOGS
from orchestrator.hosting.host import InProcessHost
from orchestrator.hosting.pipe_host import PipeProcessHost
from orchestrator.hosting.pipe_link import check_agent_link
from orchestrator.hosting.zenoh_hosts import ExternalHost, ProcessHost

AGENT_MODES = ("inprocess", "processes", "external")


def make_host(agents: str, *, endpoint: str | None = None, out_dir: Path | None = None, **options: Any):
    """The AgentHost for a mode: "inprocess", "processes" (spawned, Zenoh) or "external" (Zenoh, by hand).

    options go to the host: e.g. ``groups=[["L", "F1"], ["F2", "F3"]]`` (ProcessHost: the vehicles of
    each agent process; ``pack_groups(names, n)`` makes chunks of n), ``step_timeout_s``, ...;
    ``agent_link="pipe"`` (processes only): the step frames over a socket pair per process.
    """
    link = check_agent_link(options.pop("agent_link", "zenoh"))
    if link != "zenoh" and agents != "processes":
        raise ValueError(
            f"agent link {link!r} is only for agents='processes' (spawned on this host), not {agents!r}: "
            "agents started by hand, possibly on other hosts, step over Zenoh"
        )
    if agents == "inprocess":
        return InProcessHost()
    if agents == "processes":
        if out_dir is not None:
            options.setdefault("log_dir", out_dir / AGENT_LOGS)
        return (PipeProcessHost if link == "pipe" else ProcessHost)(**options)
    if agents == "external":
        if options.get("groups") is not None:
            raise ValueError(
                "agent groups are chosen where the agents are started with --agents external: "
                "run one `auv-cosim agent --vehicle A --vehicle B ...` per group (groups= is for "
                "--agents processes)"
            )
        options.pop("groups", None)
        if endpoint is not None:
            options["endpoint"] = endpoint
        return ExternalHost(**options)
    raise ValueError(f"--agents {agents!r} is invalid; valid: {', '.join(AGENT_MODES)}")
