"""Authenticated Zenoh sessions: per-run user/password for spawned agents, mutual-TLS credentials
for agents on other hosts, and the `auv-cosim credentials new DIR` verb that makes them.

Nothing here is home-made cryptography: the sessions use Zenoh's own mechanisms (the
``transport/auth/usrpwd`` authenticator and the ``tls`` link with ``enable_mtls``), and the
certificates are made with the ``cryptography`` package.

- ``--agents processes``: :class:`RunSecret` makes a random user and password per run for the
  orchestrator and one for its agents, writes Zenoh's dictionary file (mode 0600 in a 0700
  directory) and hands the agents theirs through the environment of the processes it spawns (not
  their command line: ``ps`` shows that to every user). A session without them is refused at the
  transport: it can neither read nor publish anything.
- ``--agents external``: ``auv-cosim credentials new DIR`` (orchestrator/hosting/certificates.py)
  writes a certificate authority, the orchestrator's and the agents' certificates and keys, and the
  matching Zenoh configs;
  ``--credentials DIR`` on ``run`` and on ``agent`` uses them (mutual TLS: each side proves it holds
  a certificate of that authority).
"""

from __future__ import annotations

import json
import logging
import os
import secrets
import shutil
import stat
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

USER_ENV, PASSWORD_ENV = "AUV_COSIM_ZENOH_USER", "AUV_COSIM_ZENOH_PASSWORD"
"""The environment variables that carry a spawned agent's user and password (read, then removed)."""

CA, ORCHESTRATOR, AGENT = "ca", "orchestrator", "agent"
FILES = {
    "ca": "ca.pem",
    "orchestrator_cert": "orchestrator.pem",
    "orchestrator_key": "orchestrator-key.pem",
    "agent_cert": "agent.pem",
    "agent_key": "agent-key.pem",
}
ZENOH_CONFIGS = {ORCHESTRATOR: "zenoh-orchestrator.json5", AGENT: "zenoh-agent.json5"}


@dataclass(frozen=True)
class Auth:
    """What a session authenticates with: ``settings`` (Zenoh config key -> JSON value, inserted
    over the session's config) and a label for summary.json (``usrpwd``, ``mtls``, ``zenoh-config``
    or empty: none)."""

    settings: tuple[tuple[str, str], ...] = ()
    kind: str = ""
    config_file: str | None = None

    @property
    def authenticated(self) -> bool:
        return bool(self.kind)

    def apply(self, conf: Any) -> Any:
        for key, value in self.settings:
            conf.insert_json5(key, value)
        return conf


NO_AUTH = Auth()


def _usrpwd(user: str, password: str, dictionary: str | None = None) -> tuple[tuple[str, str], ...]:
    items = [
        ("transport/auth/usrpwd/user", json.dumps(user)),
        ("transport/auth/usrpwd/password", json.dumps(password)),
    ]
    if dictionary is not None:
        items.append(("transport/auth/usrpwd/dictionary_file", json.dumps(dictionary)))
    return tuple(items)


class RunSecret:
    """The user/password pair of one run (``--agents processes``); :meth:`cleanup` removes its files."""

    def __init__(self) -> None:
        self._dir = tempfile.mkdtemp(prefix="auv-cosim-auth-")  # mode 0700
        os.chmod(self._dir, stat.S_IRWXU)
        self.orchestrator = ("orchestrator", secrets.token_urlsafe(24))
        self.agent = ("agent", secrets.token_urlsafe(24))
        self.dictionary = os.path.join(self._dir, "users.txt")
        fd = os.open(self.dictionary, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "w") as f:
            f.write(f"{self.orchestrator[0]}:{self.orchestrator[1]}\n{self.agent[0]}:{self.agent[1]}\n")

    def orchestrator_auth(self) -> Auth:
        return Auth(_usrpwd(*self.orchestrator, self.dictionary), "usrpwd")

    def agent_environment(self) -> dict[str, str]:
        return {USER_ENV: self.agent[0], PASSWORD_ENV: self.agent[1]}

    def cleanup(self) -> None:
        """Remove the dictionary file and its directory (idempotent): once the orchestrator's session
        is open, Zenoh has read it."""
        shutil.rmtree(self._dir, ignore_errors=True)


def auth_from_environment(environ: dict[str, str] | None = None) -> Auth:
    """The user/password handed to a spawned agent (then removed from the environment), or NO_AUTH."""
    env = os.environ if environ is None else environ
    user, password = env.pop(USER_ENV, None), env.pop(PASSWORD_ENV, None)
    if not user or not password:
        return NO_AUTH
    return Auth(_usrpwd(user, password), "usrpwd")


def tls_auth(directory: str | Path, role: str) -> Auth:
    """Mutual TLS with the credentials in ``directory`` (from `credentials new`) for ``role``
    ("orchestrator" listens, "agent" connects). ValueError naming a missing or unreadable file."""
    d = Path(directory).expanduser().resolve()
    if not d.is_dir():
        raise ValueError(
            f"--credentials {directory}: not a directory (make one: auv-cosim credentials new DIR)"
        )
    cert, key = FILES[f"{role}_cert"], FILES[f"{role}_key"]
    for name in (FILES["ca"], cert, key):
        path = d / name
        if not path.is_file():
            raise ValueError(
                f"--credentials {directory}: {name} is missing (valid: a directory made by "
                f"`auv-cosim credentials new DIR`, holding {', '.join(sorted(FILES.values()))})"
            )
    why = _permission_problem(d, (FILES["ca"], cert, key), key)
    if why:
        raise ValueError(f"--credentials {directory}: {why}")
    side = "listen" if role == ORCHESTRATOR else "connect"
    items = [
        ("transport/link/tls/root_ca_certificate", json.dumps(str(d / FILES["ca"]))),
        (f"transport/link/tls/{side}_certificate", json.dumps(str(d / cert))),
        (f"transport/link/tls/{side}_private_key", json.dumps(str(d / key))),
        ("transport/link/tls/enable_mtls", "true"),
        ("transport/link/tls/verify_name_on_connect", "false"),
    ]
    return Auth(tuple(items), "mtls")


def owned_by_this_user(st: os.stat_result) -> bool:
    """Whether a file (its ``stat``) belongs to this process's user or to root (who can change
    anything anyway): a file another user owns, they may change whatever its mode says."""
    if not hasattr(os, "getuid"):  # no uids (Windows): the mode alone says
        return True
    return st.st_uid in (os.getuid(), 0)


def _permission_problem(d: Path, names: tuple[str, ...], key: str) -> str | None:
    """Why the credentials in ``d`` cannot be trusted, or None: another user owns the directory or
    one of ``names``, may write in the directory (so swap the CA or a certificate; unless it is
    sticky) or in one of ``names``, or may read the private key ``key`` (as ssh refuses an
    unprotected private key file)."""
    st = d.stat()
    for path, stt in ((d, st), *((d / n, (d / n).stat()) for n in names)):
        if not owned_by_this_user(stt):
            return (
                f"{path} belongs to uid {stt.st_uid}, not to this user (uid {os.getuid()}) or root: its "
                "owner could replace the CA or a certificate; make new credentials in a directory of your own"
            )
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH) and not st.st_mode & stat.S_ISVTX:
        return (
            f"the directory is writable by other users (mode {stat.S_IMODE(st.st_mode):04o}): they could "
            "replace the CA or a certificate; chmod 700 it"
        )
    for name in names:
        mode = (d / name).stat().st_mode
        if mode & (stat.S_IWGRP | stat.S_IWOTH):
            return f"{name} is writable by other users (mode {stat.S_IMODE(mode):04o}): chmod 600 it"
    mode = (d / key).stat().st_mode
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        return (
            f"the private key {key} is readable by other users (mode {stat.S_IMODE(mode):04o}): chmod 600 it"
        )
    return None


def file_auth(path: str | Path) -> Auth:
    """A Zenoh config file given with --zenoh-config: read by Zenoh itself (any of its options:
    access control, other authentication); its endpoints and mode are overridden by the run's."""
    p = Path(path).expanduser()
    if not p.is_file():
        raise ValueError(f"--zenoh-config {path}: no such file")
    import zenoh  # heavy: loaded only when a session is made

    try:
        conf = zenoh.Config.from_file(str(p))
    except Exception as exc:
        raise ValueError(f"--zenoh-config {path}: Zenoh refused it: {exc}") from None
    kinds = []
    for key, kind in (("transport/auth/usrpwd/user", "usrpwd"), ("transport/link/tls/enable_mtls", "mtls")):
        try:
            value = json.loads(conf.get_json(key))
        except Exception:
            value = None
        if value:
            kinds.append(kind)
    return Auth((), "+".join(kinds) or "", str(p))


_WARNED: set[str] = set()


def _insecure_warning(logger: logging.Logger, who: str) -> None:
    if who not in _WARNED:  # once per process
        _WARNED.add(who)
        logger.warning(
            "%s: --insecure: the Zenoh session is not authenticated; anyone who reaches the endpoint "
            "can read every frame and send its own (use it on a trusted network only; see "
            "docs/security.md)",
            who,
        )


def choose_auth(
    role: str,
    endpoint: str,
    credentials: str | Path | None,
    zenoh_config: str | Path | None,
    insecure: bool,
    logger: logging.Logger,
) -> Auth:
    """The authentication of an ``--agents external`` orchestrator (role "orchestrator") or a
    hand-started agent ("agent") from its options; ValueError naming the option and what is valid.

    Authenticated by default: mutual TLS with ``credentials`` (a ``tls/`` endpoint), or what the
    ``zenoh_config`` file sets up; without either, only ``insecure`` (explicit, warned once)."""
    tls = endpoint.startswith("tls/")
    auth = NO_AUTH
    if insecure and (credentials is not None or zenoh_config is not None):
        given = "--credentials" if credentials is not None else "--zenoh-config"
        raise ValueError(
            f"--insecure and {given} contradict each other: give {given} (authenticated sessions) or "
            "--insecure (none, on a trusted network), not both"
        )
    if credentials is not None:
        if not tls:
            raise ValueError(
                f"--credentials authenticates with mutual TLS: the endpoint must be tls/HOST:PORT, "
                f"not {endpoint}"
            )
        auth = tls_auth(credentials, role)
    if zenoh_config is not None:
        base = file_auth(zenoh_config)
        auth = Auth(auth.settings, "+".join(k for k in (auth.kind, base.kind) if k), base.config_file)
    if credentials is None and zenoh_config is None:
        if tls:
            raise ValueError(
                f"the endpoint {endpoint} is TLS: give --credentials DIR (made by `auv-cosim credentials "
                "new DIR`) or a --zenoh-config FILE with the transport/link/tls settings"
            )
        if not insecure:
            raise ValueError(
                "an external run authenticates its sessions: give --credentials DIR (made by `auv-cosim "
                "credentials new DIR`, with a tls/ endpoint) or --zenoh-config FILE, or --insecure on a "
                "trusted network (on both the run and every agent)"
            )
        _insecure_warning(logger, role)
    return auth


def agent_auth(
    credentials: str | None, zenoh_config: str | None, insecure: bool, endpoint: str, logger: logging.Logger
) -> Auth:
    """A hand-started agent's authentication (:func:`choose_auth`), or, for an agent spawned by
    ``--agents processes``, the per-run user and password its environment carries."""
    spawned = auth_from_environment()
    if spawned.authenticated and credentials is None and zenoh_config is None:
        return spawned
    return choose_auth(AGENT, endpoint, credentials, zenoh_config, insecure, logger)
