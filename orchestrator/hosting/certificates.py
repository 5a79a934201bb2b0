"""`auv-cosim credentials new DIR`: the credentials of a run whose agents are on other hosts.

A certificate authority (``ca.pem``), the orchestrator's certificate and key (server
authentication; its host's names and addresses as subject alternative names) and the agents'
(client authentication only: an agent's certificate cannot serve as the orchestrator's), made with
the ``cryptography`` package (ECDSA P-256, SHA-256), plus the matching Zenoh configs
(``zenoh-orchestrator.json5``, ``zenoh-agent.json5``) for use with other Zenoh tools. Keys are
written 0600 in a 0700 directory. ``--credentials DIR`` on ``run`` and ``agent`` uses them
(orchestrator/hosting/credentials.py).
"""

from __future__ import annotations

import argparse
import datetime
import ipaddress
import json
import os
import socket
import stat
import sys
from pathlib import Path
from typing import Any

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from orchestrator.hosting.credentials import (
    AGENT,
    FILES,
    ORCHESTRATOR,
    ZENOH_CONFIGS,
    owned_by_this_user,
    tls_auth,
)

VALID_DAYS = 365


def _name(common: str):
    return x509.Name(
        [
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, "auv-cosim"),
            x509.NameAttribute(NameOID.COMMON_NAME, common),
        ]
    )


def _write_private(path: Path, data: bytes) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def make_credentials(
    directory: str | Path, hosts: list[str] | None = None, days: int = VALID_DAYS
) -> list[Path]:
    """A CA and the orchestrator's and agents' certificates and keys in ``directory`` (made 0700;
    refused if it already holds credentials); ``hosts``: the orchestrator's names and addresses (its
    certificate's subject alternative names; localhost and 127.0.0.1 always). Returns the files."""
    d = Path(directory).expanduser()
    existing = [n for n in FILES.values() if (d / n).exists()]
    if existing:
        raise ValueError(
            f"{directory} already holds credentials ({', '.join(existing)}); choose a new directory"
        )
    if d.is_symlink() or (d.exists() and not owned_by_this_user(d.stat())):
        why = (
            "is a symbolic link" if d.is_symlink() else f"belongs to uid {d.stat().st_uid}, not to this user"
        )
        raise ValueError(
            f"{directory} {why}: its owner could replace the credentials; choose a new directory"
        )
    d.mkdir(parents=True, exist_ok=True)
    os.chmod(d, stat.S_IRWXU)
    now = datetime.datetime.now(datetime.UTC)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = _name("auv-cosim run CA")
    ca = (
        x509.CertificateBuilder()
        .subject_name(ca_name)
        .issuer_name(ca_name)
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(False, False, False, False, False, True, True, False, False), critical=True
        )
        .sign(ca_key, hashes.SHA256())
    )
    pem = serialization.Encoding.PEM
    (d / FILES["ca"]).write_bytes(ca.public_bytes(pem))
    names = ["localhost", "127.0.0.1", socket.gethostname(), *(hosts or [])]
    sans: list[x509.GeneralName] = []
    for n in dict.fromkeys(names):
        try:
            sans.append(x509.IPAddress(ipaddress.ip_address(n)))
        except ValueError:
            sans.append(x509.DNSName(n))
    for role, usage in (
        (ORCHESTRATOR, ExtendedKeyUsageOID.SERVER_AUTH),
        (AGENT, ExtendedKeyUsageOID.CLIENT_AUTH),
    ):
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (
            x509.CertificateBuilder()
            .subject_name(_name(f"auv-cosim {role}"))
            .issuer_name(ca_name)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=days))
            .add_extension(x509.SubjectAlternativeName(sans), critical=False)
            .add_extension(x509.ExtendedKeyUsage([usage]), critical=False)  # an agent's cannot serve
            .sign(ca_key, hashes.SHA256())
        )
        (d / FILES[f"{role}_cert"]).write_bytes(cert.public_bytes(pem))
        _write_private(
            d / FILES[f"{role}_key"],
            key.private_bytes(pem, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()),
        )
    written = [d / n for n in FILES.values()]
    for role in (ORCHESTRATOR, AGENT):
        tls: dict[str, Any] = {}
        for key, value in tls_auth(d, role).settings:
            tls[key.rsplit("/", 1)[-1]] = json.loads(value)
        path = d / ZENOH_CONFIGS[role]
        path.write_text(json.dumps({"transport": {"link": {"tls": tls}}}, indent=2) + "\n")
        written.append(path)
    return written


def add_arguments_new(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "directory",
        type=Path,
        metavar="DIR",
        help="where to write them (made 0700; must not hold credentials)",
    )
    parser.add_argument(
        "--host",
        action="append",
        default=[],
        metavar="NAME_OR_ADDRESS",
        help="a name or address of the orchestrator's host, put in its certificate (repeatable; "
        "localhost, 127.0.0.1 and this host's name always are)",
    )
    parser.add_argument(
        "--days", type=int, default=VALID_DAYS, help=f"validity [days] (default {VALID_DAYS})"
    )
    parser.epilog = (
        "Copy DIR to every host that runs agents (ca.pem, agent.pem, agent-key.pem suffice there; "
        "keep orchestrator-key.pem on the orchestrator's host), then: auv-cosim run SCENARIO "
        "--agents external --endpoint tls/ADDRESS:7447 --credentials DIR, and on each agent host: "
        "auv-cosim agent --vehicle NAME --connect tls/ADDRESS:7447 --credentials DIR"
    )


def main_new(args: argparse.Namespace) -> int:
    if args.days < 1:
        print(f"--days {args.days}: valid is an integer >= 1", file=sys.stderr)
        return 2
    try:
        files = make_credentials(args.directory, args.host, args.days)
    except (ValueError, OSError) as exc:
        print(f"credentials new: {exc}", file=sys.stderr)
        return 2
    for f in files:
        print(f)
    return 0
