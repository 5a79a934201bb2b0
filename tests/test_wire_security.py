"""What an agent process and the orchestrator do with bytes from the wire, without a network: the
agent factories an agent process knows, the checked config answer, and decoders that are total
(any bytes give a frame or a FrameError, never another exception), generated with hypothesis."""

from __future__ import annotations

import json
import math
import os
import re
import struct

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agents.messages import AgentEvent, Command, Measurement, ReferenceMessage, StepReply, StepRequest
from orchestrator.hosting.agent_factories import (
    DEFAULT_FACTORY,
    MAX_CONFIG_BYTES,
    FactoryRegistry,
    check_factory_spec,
    parse_config_answer,
)
from orchestrator.hosting.wire import (
    BYE,
    ERROR,
    GROUP_REPLY,
    GROUP_STEP,
    KILL,
    READY,
    REPLY,
    START_ERROR,
    STOP,
    FrameError,
    decode_control,
    decode_group,
    decode_step_reply,
    decode_step_request,
    encode_control,
    encode_group,
    encode_step_reply,
    encode_step_request,
)

# -- factories


def test_an_unknown_factory_is_refused_by_name_and_nothing_is_imported(tmp_path, monkeypatch):
    registry = FactoryRegistry()
    assert registry.resolve(DEFAULT_FACTORY).__name__ == "make_agent"
    marker = tmp_path / "ran"
    for name in ("os:system", "subprocess:run", "tests.attacker:make_marker", "builtins:exec", 42, None):
        with pytest.raises(ValueError) as info:
            registry.resolve(name)
        msg = str(info.value)
        assert repr(name) in msg and "not known to this agent process" in msg, msg
        assert DEFAULT_FACTORY in msg and "--factory" in msg
    assert not marker.exists()
    import sys

    monkeypatch.delitem(sys.modules, "tests.attacker", raising=False)
    with pytest.raises(ValueError):
        registry.resolve("tests.attacker:make_marker")
    assert "tests.attacker" not in sys.modules  # refused before any import


def test_factories_named_on_the_command_line_are_known_and_specs_are_checked():
    spec = "tests.test_transport:make_probe_agent"
    assert callable(FactoryRegistry([spec]).resolve(spec))
    for bad in ("os", "os:", ":system", "os:sys tem", "a b:c", "os:system;rm"):
        with pytest.raises(ValueError, match="is not valid"):
            check_factory_spec(bad)


def _answer(**over) -> bytes:
    body = {"vehicle": "L", "config": {"role": "leader"}, "factory": DEFAULT_FACTORY}
    body.update(over)
    return json.dumps(body).encode()


def test_the_config_answer_is_data_checked_key_by_key():
    assert parse_config_answer(_answer(), "L")["factory"] == DEFAULT_FACTORY
    cases = {
        b"not json": "is not JSON",
        b"[1, 2]": "not a JSON object",
        b"[" * 100_000: "is not JSON",
        _answer(vehicle="F1"): "key 'vehicle' = 'F1', expected 'L'",
        _answer(config="touch /tmp/x"): "key 'config' must be an object",
        _answer(factory=["os", "system"]): "key 'factory'",
        _answer(step_timeout_s=-1): "step_timeout_s",
        _answer(step_in_receiver="yes"): "step_in_receiver",
        _answer(code="print(1)"): "unknown keys ['code']",
        json.dumps({"vehicle": "L", "factory": DEFAULT_FACTORY}).encode(): "lacks ['config']",
        _answer(config={"role": "leader", "step": float("nan")}): "config.step = nan is not a finite number",
        b" " * (MAX_CONFIG_BYTES + 1): "bytes (at most",
    }
    for payload, expected in cases.items():
        with pytest.raises(ValueError) as info:
            parse_config_answer(payload, "L")
        assert expected in str(info.value), (payload[:60], str(info.value))


# -- total decoders

MSG = ReferenceMessage("L", 3, 0.3, (1.0, 2.0, 0.0), (0.5, 0.0, 0.0), 0.1, "leader")
REQ = StepRequest(3, 0.3, Measurement(*range(10)), (MSG,), (AgentEvent(kind="set_gain", data={"k": 1.5}),))
REP = StepReply(3, Command(1.0, -2.0, 0.5), (MSG,), (0.25, 1e300))


def _valid_frames() -> list[bytes]:
    req, rep = encode_step_request(REQ), encode_step_reply(REP)
    return [
        encode_group(GROUP_STEP, 3, [(0, req), (1, req)]),
        encode_group(GROUP_REPLY, 3, [(0, rep), (1, encode_control(ERROR, "boom"))]),
        encode_control(READY, {"group": ["L"]}),
        encode_control(START_ERROR, {"vehicle": "L"}),
        encode_control(STOP),
        encode_control(KILL, "L"),
        encode_control(BYE),
    ]


def _decode_any(data: bytes) -> None:
    """Decode ``data`` the way the receivers do: a group frame and its entries, or a control frame."""
    if data[:1] in (bytes([GROUP_STEP]), bytes([GROUP_REPLY])):
        _k, entries = decode_group(data, data[0], size=2)
        for _i, start, end in entries:
            if data[0] == GROUP_STEP:
                decode_step_request(data, start, end)
            elif data[start] == REPLY:
                decode_step_reply(data, start, end)
            else:
                decode_control(data, start, end)
    else:
        decode_control(data)


def test_valid_frames_round_trip_bit_for_bit():
    req, rep = encode_step_request(REQ), encode_step_reply(REP)
    assert decode_step_request(req) == REQ
    got = decode_step_reply(rep)
    assert struct.pack("<3d", *got.command) == struct.pack("<3d", *REP.command) and got == REP
    for frame in _valid_frames():
        _decode_any(frame)


@pytest.mark.parametrize(
    "frame, why",
    [
        (b"", "empty frame"),
        (bytes([GROUP_REPLY]), "group frame of 1 bytes"),
        (encode_group(GROUP_REPLY, 1, [(0, encode_step_reply(REP))])[:-1], "runs past the end"),
        (encode_group(GROUP_REPLY, 1, [(5, encode_step_reply(REP))]), "entry indices [5]"),
        (encode_group(GROUP_REPLY, 1, [(0, b"\x11"), (0, b"\x11")]), "entry indices [0, 0]"),
        (bytes([GROUP_REPLY, 99]) + bytes(10), "wire version 99"),
        (bytes([READY]) + b"not json", "not JSON"),
        (bytes([READY]) + b"[]", "not an object"),
        (bytes([READY]) + b"[" * 100_000, "not JSON"),  # nested past the parser's stack: no RecursionError
        (bytes([0x7F]), "unknown control frame kind 0x7f"),
        (bytes([GROUP_REPLY, 2]) + b"\xff" * (17 << 20), "group frame of"),
    ],
)
def test_each_malformed_frame_is_a_frame_error_naming_why(frame, why):
    with pytest.raises(FrameError) as info:
        _decode_any(frame)
    assert why in str(info.value), str(info.value)


def _mutations(frame: bytes):
    return st.one_of(
        st.integers(0, len(frame)).map(lambda n: frame[:n]),  # truncated
        st.tuples(st.integers(0, len(frame) - 1), st.integers(0, 255)).map(
            lambda p: frame[: p[0]] + bytes([p[1]]) + frame[p[0] + 1 :]  # one byte changed
        ),
        st.binary(max_size=64).map(lambda extra: frame + extra),  # trailing garbage
    )


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(st.binary(max_size=300), st.sampled_from(_valid_frames()).flatmap(_mutations)))
def test_any_bytes_decode_or_raise_frame_error_only(data):
    try:
        _decode_any(data)
    except FrameError:
        pass


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=3, max_size=3),
    st.lists(st.floats(), max_size=6),
)
def test_any_reply_round_trips_bit_for_bit(command, diagnostics):
    rep = StepReply(7, Command(*command), (), tuple(diagnostics))
    got = decode_step_reply(encode_step_reply(rep))
    assert struct.pack(f"<{3 + len(diagnostics)}d", *got.command, *got.diagnostics) == struct.pack(
        f"<{3 + len(diagnostics)}d", *command, *diagnostics
    )
    assert all(math.isfinite(x) for x in command) == all(math.isfinite(x) for x in got.command)


# -- conflicting replies, non-finite commands, refused options


def test_a_second_different_reply_for_the_same_step_is_a_conflict_never_first_wins():
    import queue

    from orchestrator.hosting.collector import CONFLICT, DUPLICATE, OTHER, TAKEN, ReplyCollector

    collector = ReplyCollector(queue.SimpleQueue())
    genuine = encode_group(GROUP_REPLY, 4, [(0, encode_step_reply(REP))])
    forged = encode_group(GROUP_REPLY, 4, [(0, encode_step_reply(StepReply(4, Command(9.0, 9.0, 9.0))))])
    collector.arm(4, ["L"])
    assert collector.offer("L", b"") == OTHER and collector.offer("L", b"\x15") == OTHER
    assert collector.offer("L", genuine) == TAKEN
    assert collector.offer("L", genuine) == DUPLICATE
    assert collector.offer("L", forged) == CONFLICT
    assert collector.take() == {"L": genuine} and collector.conflicts == [("L", 4)]
    collector.arm(5, ["L"])  # a late different reply of the step before is a conflict too
    assert collector.offer("L", forged) == CONFLICT and collector.conflicts == [("L", 4), ("L", 4)]
    # the other way round: the forged one first, the genuine one second: still a conflict
    collector = ReplyCollector(queue.SimpleQueue())
    collector.arm(4, ["L"])
    assert collector.offer("L", forged) == TAKEN and collector.offer("L", genuine) == CONFLICT


def test_a_non_finite_command_is_the_agents_failure_in_process_too():
    from orchestrator.hosting.host import AgentFailure, InProcessHost

    class NanAgent:
        diagnostic_names = ()

        def step(self, k, t, measurement, inbox):
            return Command(0.0, float("inf") if k == 2 else 0.0, 0.0), []

        def diagnostics(self):
            return ()

    host = InProcessHost()
    host.add_agent("L", NanAgent())
    req = {"L": StepRequest(1, 0.01, Measurement(*range(10)))}
    assert host.exchange(req)["L"].command == Command(0.0, 0.0, 0.0)
    with pytest.raises(AgentFailure) as info:
        host.exchange({"L": StepRequest(2, 0.02, Measurement(*range(10)))})
    assert info.value.vehicle == "L" and "non-finite command (0.0, inf, 0.0) (step 2)" in info.value.reason


@pytest.mark.parametrize(
    "argv, expected",
    [
        (["--agents", "external"], "an external run authenticates its sessions"),
        (["--agents", "external", "--endpoint", "tls/127.0.0.1:7447"], "is TLS: give --credentials DIR"),
        (
            ["--agents", "external", "--credentials", "CREDS", "--endpoint", "tcp/127.0.0.1:7447"],
            "tls/HOST:PORT",
        ),
        (["--agents", "external", "--credentials", "NOWHERE"], "not a directory"),
        (["--agents", "processes", "--insecure"], "--insecure: only for --agents external"),
        (["--agents", "inprocess", "--key-prefix", "lab"], "--key-prefix: only for"),
        (["--agents", "external", "--insecure", "--key-prefix", "a/*"], "key prefix 'a/*' is not valid"),
        (["--agents", "external", "--zenoh-config", "NOWHERE.json5"], "no such file"),
        (
            ["--agents", "external", "--insecure", "--credentials", "CREDS"],
            "--insecure and --credentials contradict",
        ),
        (["--agents", "external", "--insecure", "--endpoint", "127.0.0.1:7447"], "is not a Zenoh endpoint"),
    ],
)
def test_refused_security_options_exit_2_and_write_nothing(tmp_path, capsys, argv, expected):
    from orchestrator.cli import main

    creds = tmp_path / "creds"
    creds.mkdir()
    argv = [str(creds) if a == "CREDS" else str(tmp_path / a) if a.startswith("NOWHERE") else a for a in argv]
    out = tmp_path / "run"
    quick = "scenarios/examples/quick_formation.toml"
    assert main(["run", quick, "--no-progress", "--out", str(out), *argv]) == 2
    assert expected in capsys.readouterr().err
    assert not out.exists()


def test_a_port_in_use_exits_2_naming_it_and_writes_no_run_directory(tmp_path, capsys):
    import socket

    from orchestrator.cli import main

    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        out = tmp_path / "run"
        argv = ["run", "scenarios/examples/quick_formation.toml", "--agents", "external", "--insecure"]
        assert main([*argv, "--endpoint", f"tcp/127.0.0.1:{port}", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"port {port} on 127.0.0.1 is in use" in err, err
    assert not out.exists()


def test_credentials_new_writes_a_ca_and_keys_only_the_owner_reads(tmp_path, capsys):
    import stat

    from cryptography import x509
    from cryptography.x509.oid import ExtendedKeyUsageOID

    from orchestrator.cli import main

    d = tmp_path / "creds"
    assert main(["credentials", "new", str(d), "--host", "192.168.7.1", "--host", "orch.lab"]) == 0
    assert stat.S_IMODE(d.stat().st_mode) == 0o700
    for key in ("orchestrator-key.pem", "agent-key.pem"):
        assert stat.S_IMODE((d / key).stat().st_mode) == 0o600
    ca = x509.load_pem_x509_certificate((d / "ca.pem").read_bytes())
    orch = x509.load_pem_x509_certificate((d / "orchestrator.pem").read_bytes())
    agent = x509.load_pem_x509_certificate((d / "agent.pem").read_bytes())
    for cert in (orch, agent):
        cert.verify_directly_issued_by(ca)
    sans = orch.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert "orch.lab" in sans.get_values_for_type(x509.DNSName)
    assert "192.168.7.1" in [str(a) for a in sans.get_values_for_type(x509.IPAddress)]
    eku = agent.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
    assert list(eku) == [ExtendedKeyUsageOID.CLIENT_AUTH]  # an agent's certificate cannot serve
    assert (
        json.loads((d / "zenoh-agent.json5").read_text())["transport"]["link"]["tls"]["enable_mtls"] is True
    )
    assert main(["credentials", "new", str(d)]) == 2  # never overwritten
    assert "already holds credentials" in capsys.readouterr().err


def test_credentials_others_could_swap_or_read_are_refused_naming_the_fix(tmp_path):
    """A credentials directory (or a file in it) that other users may write, or a private key they
    may read, is refused for both roles with the mode and the chmod that fixes it."""
    import os
    import shutil

    from orchestrator.cli import main
    from orchestrator.hosting.credentials import tls_auth

    good = tmp_path / "creds"
    assert main(["credentials", "new", str(good)]) == 0
    assert tls_auth(good, "agent").kind == tls_auth(good, "orchestrator").kind == "mtls"
    cases = [
        ("", 0o777, "the directory is writable by other users (mode 0777)", "chmod 700 it"),
        ("ca.pem", 0o666, "ca.pem is writable by other users (mode 0666)", "chmod 600 it"),
        ("agent-key.pem", 0o644, "the private key agent-key.pem is readable by other users (mode 0644)", ""),
    ]
    for i, (name, mode, why, fix) in enumerate(cases):
        bad = tmp_path / f"bad{i}"
        shutil.copytree(good, bad)
        os.chmod(bad / name if name else bad, mode)
        with pytest.raises(ValueError, match=re.escape(f"--credentials {bad}: {why}") + ".*" + fix):
            tls_auth(bad, "agent")
    sticky = tmp_path / "sticky"
    shutil.copytree(good, sticky)
    os.chmod(sticky, 0o1777)  # like /tmp: others cannot replace what is in it
    assert tls_auth(sticky, "orchestrator").kind == "mtls"


@pytest.mark.skipif(
    not hasattr(os, "geteuid") or os.geteuid() != 0, reason="chown to another user needs root"
)
def test_credentials_another_user_owns_are_refused_and_never_made_in_their_directory(tmp_path, capsys):
    """The owner of a directory may write in it whatever its mode: a credentials directory, or a
    file in it, that another user owns is refused (they could add their CA), and `credentials new`
    does not fill a directory someone else made (or a symbolic link) with the run's keys."""
    import shutil

    from orchestrator.cli import main
    from orchestrator.hosting.credentials import tls_auth

    good = tmp_path / "creds"
    assert main(["credentials", "new", str(good)]) == 0
    for name in ("", "ca.pem", "orchestrator.pem", "orchestrator-key.pem"):
        bad = tmp_path / f"owned-{name or 'dir'}"
        shutil.copytree(good, bad)
        os.chown(bad / name if name else bad, 12345, 12345)
        with pytest.raises(ValueError, match=r"uid 12345, not to this user.*of your own"):
            tls_auth(bad, "orchestrator")
    theirs = tmp_path / "theirs"
    theirs.mkdir(mode=0o700)
    os.chown(theirs, 12345, 12345)
    link = tmp_path / "link"
    link.symlink_to(tmp_path / "elsewhere", target_is_directory=True)
    for d, why in ((theirs, "belongs to uid 12345"), (link, "is a symbolic link")):
        assert main(["credentials", "new", str(d)]) == 2
        assert why in capsys.readouterr().err
        assert not (d / "ca.pem").exists()


def test_dropped_frames_are_all_counted_but_warned_about_a_bounded_number_of_times():
    import logging

    from orchestrator.hosting.integrity import MAX_WARNINGS, FrameLedger

    class Count(logging.Handler):
        warnings = 0

        def emit(self, record):
            Count.warnings += record.levelno >= logging.WARNING

    logger = logging.getLogger("tests.ledger")
    logger.addHandler(Count())
    logger.propagate = False
    ledger = FrameLedger(logger, "orchestrator")
    for i in range(500):  # a stranger on a new key every frame
        ledger.foreign_frame(f"auv-cosim/group/X{i}/reply", "z")
        ledger.malformed_frame("auv-cosim/group/L/reply", "z", "short")
    assert ledger.counts() == {
        "foreign_frames_dropped": 500,
        "malformed_frames_dropped": 500,
        "conflicting_replies": 0,
        "stale_replies_dropped": 0,
    }
    assert Count.warnings == MAX_WARNINGS + 1  # one per kind up to the cap, and the notice of the cap
