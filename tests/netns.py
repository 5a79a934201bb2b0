"""Two Linux network namespaces joined by a veth pair: two "hosts" for real multi-host tests.

``two_hosts()`` creates namespaces ``<tag>-a`` and ``<tag>-b``, a veth pair between them with
link-local addresses (169.254.<n>.1/24 in a, .2 in b), loopback up in both, and removes everything
on exit, killing every process left in the namespaces. It needs root (CI runs as root); where
namespaces cannot be made, ``skip_reason()`` says why, and tests skip with that reason.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

IP = shutil.which("ip") or "/usr/sbin/ip"


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run([IP, *args], capture_output=True, text=True, check=check, timeout=20)


def skip_reason() -> str | None:
    """Why namespaces cannot be created here, or None when they can."""
    if os.geteuid() != 0:
        return "network namespaces need root (CI runs the tests as root)"
    if not os.path.exists(IP):
        return "no `ip` command (Debian: apt-get install iproute2)"
    probe = f"auvprobe{os.getpid()}"
    made = _ip("netns", "add", probe, check=False)
    if made.returncode != 0:
        return f"cannot create a network namespace: {made.stderr.strip()}"
    _ip("netns", "del", probe, check=False)
    return None


@dataclass
class Hosts:
    """Namespaces a and b; ``addr_a`` / ``addr_b`` their veth addresses; ``veth_a`` the interface in a."""

    ns_a: str
    ns_b: str
    addr_a: str
    addr_b: str
    veth_a: str
    veth_b: str

    def command(self, ns: str, argv: Sequence[str]) -> list[str]:
        """argv run inside namespace ns."""
        return [IP, "netns", "exec", ns, *argv]

    def popen(self, ns: str, argv: Sequence[str], **kwargs) -> subprocess.Popen:
        return subprocess.Popen(self.command(ns, argv), **kwargs)

    def pull_cable(self) -> None:
        """Set both ends of the veth pair down: packets stop at once, no FIN or RST is sent."""
        _ip("-n", self.ns_a, "link", "set", self.veth_a, "down")
        _ip("-n", self.ns_b, "link", "set", self.veth_b, "down")


def _kill_all_in(ns: str) -> None:
    pids = _ip("netns", "pids", ns, check=False).stdout.split()
    for pid in pids:
        with contextlib.suppress(ProcessLookupError, ValueError):
            os.kill(int(pid), signal.SIGKILL)


@contextlib.contextmanager
def two_hosts(tag: str | None = None) -> Iterator[Hosts]:
    tag = tag or f"auv{os.getpid() % 100000}"
    subnet = 1 + os.getpid() % 250
    hosts = Hosts(
        ns_a=f"{tag}-a",
        ns_b=f"{tag}-b",
        addr_a=f"169.254.{subnet}.1",
        addr_b=f"169.254.{subnet}.2",
        veth_a=f"{tag}a",
        veth_b=f"{tag}b",
    )
    try:
        for ns in (hosts.ns_a, hosts.ns_b):
            _ip("netns", "add", ns)
            _ip("-n", ns, "link", "set", "lo", "up")
        _ip("link", "add", hosts.veth_a, "type", "veth", "peer", "name", hosts.veth_b)
        for ns, dev, addr in (
            (hosts.ns_a, hosts.veth_a, hosts.addr_a),
            (hosts.ns_b, hosts.veth_b, hosts.addr_b),
        ):
            _ip("link", "set", dev, "netns", ns)
            _ip("-n", ns, "addr", "add", f"{addr}/24", "dev", dev)
            _ip("-n", ns, "link", "set", dev, "up")
        yield hosts
    finally:
        for ns in (hosts.ns_a, hosts.ns_b):
            _kill_all_in(ns)
            _ip("netns", "del", ns, check=False)  # deleting a namespace removes its veth end too
        _ip("link", "del", hosts.veth_a, check=False)
