"""The Zenoh agent hosts: :class:`ProcessHost` (``--agents processes``) and :class:`ExternalHost`
(``--agents external``), on the common part in orchestrator/hosting/zenoh_base.py (its docstring
describes the startup barrier, failure detection and who is heard)."""

from __future__ import annotations

import errno
import hashlib
import logging
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from orchestrator.common import wait_exit
from orchestrator.hosting.agent_factories import DEFAULT_FACTORY
from orchestrator.hosting.busywait import budget, usable_cpus
from orchestrator.hosting.credentials import RunSecret, choose_auth
from orchestrator.hosting.placement import check_groups, group_label, normalize_groups
from orchestrator.hosting.session import agent_environ, endpoint_problem, free_tcp_port
from orchestrator.hosting.wire import DEFAULT_KEY_PREFIX, KILL, encode_control
from orchestrator.hosting.zenoh_base import DEFAULT_EXTERNAL_ENDPOINT, ZenohHost

log = logging.getLogger(__name__)

UNIX_PATH_MAX = 104
"""The longest Unix socket path every POSIX system takes (sun_path: 108 bytes on Linux, 104 on the BSDs)."""


LOG_NAME_MAX = 200
"""The longest agent log file name [bytes]: file systems take 255."""


def log_file_name(vehicles: Sequence[str]) -> str:
    """``agent-<A>+<B>.log`` of an agent process's vehicles; past LOG_NAME_MAX bytes (a group of
    long names) the first vehicle, how many more, and a digest of the whole label, which keeps it
    unique: ``agent-<A>+3-more-<8 hex>.log``."""
    label = group_label(vehicles)
    name = f"agent-{label}.log"
    if len(name.encode()) <= LOG_NAME_MAX:
        return name
    digest = hashlib.sha256(label.encode()).hexdigest()[:8]
    first = vehicles[0].encode()[:64].decode(errors="ignore")  # 64 bytes of it at most
    return f"agent-{first}+{len(vehicles) - 1}-more-{digest}.log"


SOCKET_DIR_PREFIX = "auv-cosim-zenoh-"
REAP_GRACE_S = 2.0
"""How long a spawned agent process has to exit on its own after the run's STOP before SIGTERM [s]."""


def remove_stale_socket_dirs(tmp: Path) -> list[Path]:
    """Remove this user's socket directories of orchestrators that are gone (a SIGKILLed run leaves
    its directory behind): one whose ``orchestrator.sock`` no longer accepts a connection, or that
    holds no socket and is older than a minute (one being set up is younger). Returns them."""
    removed = []
    uid = os.getuid()
    for d in tmp.glob(SOCKET_DIR_PREFIX + "*"):
        try:
            st = d.lstat()
            if not d.is_dir() or d.is_symlink() or st.st_uid != uid:
                continue
            sock = d / "orchestrator.sock"
            if sock.exists():
                with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as probe:
                    probe.settimeout(0.2)
                    if probe.connect_ex(str(sock)) not in (errno.ECONNREFUSED, errno.ENOENT):
                        continue  # a live orchestrator listens there (or is too busy to answer: kept)
            elif time.time() - st.st_mtime < 60:
                continue
        except OSError:
            continue
        shutil.rmtree(d, ignore_errors=True)
        removed.append(d)
    return removed


class ProcessHost(ZenohHost):
    """The agent processes spawned on loopback, Zenoh peers (``--agents processes``): one per vehicle
    by default, or one per group of vehicles."""

    _mode = "peer"

    def __init__(
        self,
        *,
        groups: Sequence[Sequence[str]] | None = None,
        log_dir: str | Path | None = None,
        shutdown_timeout_s: float = 5.0,
        python: str | None = None,
        **kwargs: Any,
    ) -> None:
        """groups: the vehicles of each agent process, in stepping order (every vehicle exactly once,
        checked at start); None: one process per vehicle. log_dir: where each process's stderr goes
        (``agent-<name>.log``, ``agent-<A>+<B>.log`` for a group); a temporary dir if None."""
        kwargs.setdefault("startup_timeout_s", 60.0)
        kwargs.setdefault("key_prefix", f"{DEFAULT_KEY_PREFIX}/run-{os.getpid()}-{time.monotonic_ns()}")
        super().__init__(**kwargs)
        self.groups = normalize_groups(groups) if groups is not None else None
        self.shutdown_timeout_s = float(shutdown_timeout_s)
        self.python = python or sys.executable
        self._tmpdir: tempfile.TemporaryDirectory | None = None
        self.log_dir = Path(log_dir) if log_dir is not None else None
        self.endpoint = ""
        self.procs: dict[str, subprocess.Popen] = {}  # gid -> its process
        self._spawned: dict[str, list[str]] = {}  # gid -> the vehicles of that process
        self._logs: dict[str, Any] = {}
        self._secret: RunSecret | None = None
        self._socket_dir: str | None = None  # the private directory of the Unix socket endpoint

    def _prepare(self) -> None:
        names = list(self._configs)
        groups = check_groups(self.groups, names) if self.groups is not None else [[n] for n in names]
        self._spawned = {g[0]: g for g in groups}
        self.busy_wait_s = budget(len(groups), self.busy_wait_request)  # auto: spin if they fit the CPUs
        log.debug("busy-wait %g s: %d agent processes, %d CPUs", self.busy_wait_s, len(groups), usable_cpus())
        # this run's user and password: a session without them is refused at the transport
        self._secret = RunSecret()
        self._auth = self._secret.orchestrator_auth()

    def _listen_endpoints(self) -> list[str]:
        """A Unix socket in a directory of this user's alone (mode 0700) where the OS has them: no
        other user can even connect to it (on a TCP port anyone on the host could, and a flood of
        idle connections held the agents' start-up back until the barrier timed out). Else, or
        when the path would be too long for a socket, a free TCP port on loopback."""
        if hasattr(socket, "AF_UNIX") and os.name == "posix":
            if self._socket_dir is not None:  # a second try to open the session: a fresh directory
                shutil.rmtree(self._socket_dir, ignore_errors=True)
            remove_stale_socket_dirs(Path(tempfile.gettempdir()))
            self._socket_dir = tempfile.mkdtemp(prefix=SOCKET_DIR_PREFIX)  # 0700
            path = os.path.join(self._socket_dir, "orchestrator.sock")
            if len(path.encode()) < UNIX_PATH_MAX:
                self.endpoint = f"unixsock-stream/{path}"
                return [self.endpoint]
        self.endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
        return [self.endpoint]

    def _open_session(self, zenoh):
        for attempt in range(5):  # the free port may be taken between the probe and the bind
            try:
                session = super()._open_session(zenoh)
            except OSError as exc:
                if attempt == 4:
                    raise
                log.debug("%s; trying another port", exc)
                continue
            if self._secret is not None:  # Zenoh has read the dictionary: no file outlives even a SIGKILL
                self._secret.cleanup()
            return session
        raise AssertionError("unreachable")

    def _log_path(self, gid: str) -> Path:
        return Path(self.log_dir or ".") / log_file_name(self._spawned[gid])

    def _launch(self) -> None:
        if self.log_dir is None:
            self._tmpdir = tempfile.TemporaryDirectory(prefix="auv-cosim-agents-")
            self.log_dir = Path(self._tmpdir.name)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        env = agent_environ(os.environ)
        root = str(Path(__file__).resolve().parents[2])  # the repository: agents/ and orchestrator/
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        # One BLAS/OpenMP thread per agent: an agent's arrays are small, and idle pools of worker
        # threads in four processes only add to the contention for the cores.
        for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            env.setdefault(var, "1")
        if self._secret is not None:  # in the environment, not on the command line (`ps` shows that)
            env.update(self._secret.agent_environment())
        for gid, vehicles in self._spawned.items():
            cmd = [self.python, "-m", "orchestrator.hosting.agent_process"]
            for name in vehicles:
                cmd += ["--vehicle", name]
            cmd += ["--connect", self.endpoint, "--mode", "peer", "--key-prefix", self.keys.prefix]
            cmd += ["--lease-ms", str(self.lease_ms), "--parent-pid", str(os.getpid())]
            if self.factory != DEFAULT_FACTORY:  # the agents build only through factories they know
                cmd += ["--factory", self.factory]
            args, fds = self._step_link(gid)
            cmd += args
            logf = open(self._log_path(gid), "wb")  # closed in _reap
            self._logs[gid] = logf
            # Own session: Ctrl-C goes to the orchestrator alone, which then stops the agents.
            self.procs[gid] = subprocess.Popen(
                cmd,
                stdin=subprocess.DEVNULL,
                stdout=logf,
                stderr=logf,
                env=env,
                start_new_session=True,
                pass_fds=fds,
            )
            log.debug("spawned the agent process of %s: pid %d", group_label(vehicles), self.procs[gid].pid)

    def _step_link(self, gid: str) -> tuple[list[str], tuple[int, ...]]:
        """The extra arguments and inherited fds of group ``gid``'s process for its step link: none
        over Zenoh (orchestrator/hosting/pipe_host.py: a socket pair)."""
        return [], ()

    def process_of(self, name: str) -> subprocess.Popen:
        """The process that hosts vehicle ``name``."""
        for gid, vehicles in self._spawned.items():
            if name in vehicles and gid in self.procs:
                return self.procs[gid]
        raise KeyError(f"vehicle {name!r} has no agent process (valid: {', '.join(self._configs)})")

    def _tail(self, gid: str, lines: int = 8) -> str:
        if self.log_dir is None:
            return ""
        try:
            text = self._log_path(gid).read_text(errors="replace").strip().splitlines()
        except OSError:
            return ""
        return (" | last log lines: " + " / ".join(text[-lines:])) if text else ""

    def _exit_reason(self, gid: str, code: int) -> str:
        vehicles = self._spawned[gid]
        what = f"the agent process of {', '.join(vehicles)}" if len(vehicles) > 1 else "agent process"
        return f"{what} (pid {self.procs[gid].pid}) exited with code {code}{self._tail(gid)}"

    def _dead_groups(self) -> list[tuple[str, str]]:
        return [
            (gid, self._exit_reason(gid, proc.returncode))
            for gid, proc in self.procs.items()
            if proc.poll() is not None and not all(n in self._failed for n in self._spawned[gid])
        ]

    def _missing_message(self, missing: list[str]) -> str:
        parts = []
        for gid, vehicles in self._spawned.items():
            absent = [n for n in vehicles if n in missing]
            if not absent:
                continue
            proc = self.procs.get(gid)
            rc = proc.poll() if proc is not None else None
            state = self._exit_reason(gid, rc) if rc is not None else "not ready"
            parts.append(f"{', '.join(absent)} ({state})")
        return "vehicles still missing: " + ", ".join(parts)

    def _on_group_failure(self, gid: str) -> None:
        proc = self.procs.get(gid)
        vehicles = self._spawned.get(gid, ())
        if proc is not None and proc.poll() is None and all(n in self._failed for n in vehicles):
            proc.kill()  # hung or failed, every vehicle of it: make sure it does not linger
            proc.wait()

    def kill(self, name: str) -> None:
        """Scheduled kill_agent: SIGKILL that vehicle's process if it hosts no other live vehicle;
        otherwise the process drops that agent (and its liveliness token) and serves the others."""
        proc = self.process_of(name)
        gid = next(g for g, p in self.procs.items() if p is proc)
        self._killed.add(name)
        self._plans.clear()
        others = [
            n for n in self._spawned[gid] if n != name and n not in self._killed and n not in self._failed
        ]
        if others:
            self._send(gid, encode_control(KILL, name))
            log.info(
                "killed agent %s (its process, pid %d, goes on with %s)", name, proc.pid, ", ".join(others)
            )
            return
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait()
        log.info("killed agent %s (pid %d)", name, proc.pid)

    def _reap(self) -> None:
        """Wait for every spawned process: a short grace (one told STOP exits at once), then SIGTERM
        (it leaves through its finally blocks: one that never got the STOP, e.g. not yet subscribed
        when a start-up failed elsewhere), then, after the rest of the shutdown timeout, SIGKILL."""
        now = time.monotonic()
        deadline, grace = now + self.shutdown_timeout_s, now + min(REAP_GRACE_S, self.shutdown_timeout_s)
        for gid, proc in self.procs.items():
            try:
                try:
                    wait_exit(proc, max(0.0, grace - time.monotonic()))
                except subprocess.TimeoutExpired:
                    proc.terminate()
                    wait_exit(proc, max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning(
                    "the agent process of %s (pid %d) did not stop within %g s; killing it",
                    group_label(self._spawned[gid]),
                    proc.pid,
                    self.shutdown_timeout_s,
                )
                proc.kill()
                proc.wait()
            except BaseException:  # Ctrl-C while waiting: still leave no process behind
                proc.kill()
                proc.wait()
                raise
        for f in self._logs.values():
            f.close()
        if self._socket_dir is not None:
            shutil.rmtree(self._socket_dir, ignore_errors=True)
            self._socket_dir = None
        if self._tmpdir is not None:
            self._tmpdir.cleanup()
            self._tmpdir = None
        if self._secret is not None:
            self._secret.cleanup()


class ExternalHost(ZenohHost):
    """Agent processes started by hand, possibly on other hosts, each hosting one or more vehicles;
    the orchestrator is a Zenoh router and learns the placement from their READY frames."""

    REFUSE_LATECOMERS = True

    _mode = "router"

    def __init__(
        self,
        *,
        endpoint: str | None = None,
        credentials: str | Path | None = None,
        zenoh_config: str | Path | None = None,
        insecure: bool = False,
        **kwargs: Any,
    ) -> None:
        """endpoint: where the router listens, e.g. ``tls/192.168.1.10:7447`` (open that TCP port);
        default loopback port 7447 (``tls/`` with credentials, ``tcp/`` otherwise).
        credentials: a directory made by `auv-cosim credentials new` (mutual TLS); zenoh_config: a
        Zenoh config file (any of its options); insecure: neither, on a trusted network (warned).
        ValueError when none is given, or a ``tls/`` endpoint has no certificates."""
        kwargs.setdefault("startup_timeout_s", 300.0)
        super().__init__(**kwargs)
        if endpoint is None:
            endpoint = DEFAULT_EXTERNAL_ENDPOINT.replace(
                "tcp/", "tls/" if credentials is not None else "tcp/"
            )
        why = endpoint_problem(endpoint)
        if why:
            raise ValueError(why)
        self.endpoint = endpoint
        self.credentials = str(credentials) if credentials is not None else None
        self.zenoh_config = str(zenoh_config) if zenoh_config is not None else None
        self._auth = choose_auth("orchestrator", endpoint, credentials, zenoh_config, insecure, log)

    def _listen_endpoints(self) -> list[str]:
        return [self.endpoint]

    def connect_endpoint(self) -> str:
        """The endpoint an agent on another host should connect to."""
        proto, _, addr = self.endpoint.partition("/")
        host, _, port = addr.rpartition(":")
        if host in ("0.0.0.0", "[::]", ""):
            host = socket.gethostname()
        return f"{proto}/{host}:{port}"

    def agent_command(self, *names: str) -> str:
        """The command that starts one agent process hosting ``names``."""
        cmd = "auv-cosim agent " + " ".join(f"--vehicle {n}" for n in names)
        cmd += f" --connect {self.connect_endpoint()}"
        if self.keys.prefix != DEFAULT_KEY_PREFIX:
            cmd += f" --key-prefix {self.keys.prefix}"
        if self.credentials is not None:
            cmd += f" --credentials {self.credentials}"
        if self.zenoh_config is not None:
            cmd += " --zenoh-config FILE"
        if not self._auth.authenticated and self.credentials is None and self.zenoh_config is None:
            cmd += " --insecure"
        return cmd

    def _launch(self) -> None:
        log.info(
            "router listening on %s; waiting for %d agents. Start each with (or several in one "
            "process: --vehicle A --vehicle B ...):",
            self.endpoint,
            len(self._configs),
        )
        for name in self._configs:
            log.info("  %s", self.agent_command(name))

    def _missing_message(self, missing: list[str]) -> str:
        return (
            "vehicles still missing: "
            + ", ".join(missing)
            + "; start each with: "
            + "; ".join(self.agent_command(n) for n in missing)
        )

    def kill(self, name: str) -> None:
        """Scheduled kill_agent: the agent process drops that vehicle's agent, and SIGKILLs itself
        when it hosts no other (it may be on another host)."""
        gid = self._check_hosted(name)
        self._killed.add(name)
        self._plans.clear()
        self._send(gid, encode_control(KILL, name))
        log.info("sent kill to agent %s (agent process %s)", name, group_label(self._groups[gid].vehicles))
