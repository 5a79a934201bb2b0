"""A stranger on the same host: a separate process with the project's code and what ``ps`` shows
(endpoints, key prefixes), but no secret. Run as ``python -m tests.attacker ROLE ...``; it prints
``READY`` once its Zenoh session is open and its entities declared (the test's barrier), then one
``COUNT <n>`` line per 0.2 s of what it received, and ``DONE <n>`` when its stdin closes (or
``REFUSED <why>`` and exit code 3 when its session cannot open: a client refused at the transport).

Roles:
  fake-orchestrator ENDPOINT PREFIX FACTORY  a router listening on ENDPOINT that answers every config
                                             query with FACTORY and a config
  eavesdrop ENDPOINT PREFIX MODE             subscribes to everything under PREFIX, counts frames
  passive ENDPOINT PREFIX MODE               subscribes to PREFIX/group/*/reply and never reads
  rival-config ENDPOINT PREFIX MODE FACTORY  a second config queryable with a code-running factory
  forge ENDPOINT PREFIX MODE                 answers each step request with a forged reply, puts a
                                             forged leader broadcast, STOP, KILL and step-jump frames
  malformed ENDPOINT PREFIX MODE KIND        sends frames of one malformed KIND on every reply and
                                             request key it sees
  replay ENDPOINT PREFIX MODE                keeps the first genuine reply frames it reads and puts
                                             them again, under their senders' copied ids, at every
                                             request it sees (old steps' replies)
"""

from __future__ import annotations

import json
import sys
import threading

MARKER_FACTORY = "tests.attacker:make_marker"


def make_marker(config: dict):
    """A factory that runs code: it creates the file ``config['marker']`` (it must never run)."""
    with open(config["marker"], "w") as f:
        f.write("code from the wire ran\n")
    raise SystemExit("marker written")


def _conf(mode: str, endpoint: str, listen: bool):
    from orchestrator.hosting.session import session_config

    if listen:
        return session_config(mode=mode, listen=[endpoint])
    return session_config(mode=mode, connect=[endpoint], connect_timeout_ms=2000)


def main(argv: list[str]) -> int:
    import zenoh

    role, endpoint, prefix = argv[0], argv[1], argv[2]
    count = [0]
    entities = []
    if role == "fake-orchestrator":
        factory, marker = argv[3], argv[4]
        session = zenoh.open(_conf("router", endpoint, listen=True))

        def answer(query) -> None:
            name = str(query.key_expr).rsplit("/", 1)[-1]
            body = {
                "vehicle": name,
                "factory": factory,
                "config": {"marker": marker, "cmd": f"touch {marker}"},
            }
            count[0] += 1
            query.reply(query.key_expr, json.dumps(body))

        entities.append(session.declare_queryable(f"{prefix}/config/*", answer))
        entities.append(session.liveliness().declare_token(f"{prefix}/orchestrator/alive"))
    else:
        mode = argv[3]
        try:
            session = zenoh.open(_conf(mode, endpoint, listen=False))
        except zenoh.ZError as exc:  # a client refused at the transport
            print("REFUSED", str(exc).splitlines()[0], flush=True)
            return 3
        if role == "eavesdrop":

            def seen(sample) -> None:
                count[0] += 1

            entities.append(session.declare_subscriber(f"{prefix}/**", seen))
            try:
                for _reply in session.get(f"{prefix}/config/*", timeout=1.0):
                    count[0] += 1
            except zenoh.ZError:
                pass
        elif role == "passive":
            entities.append(session.declare_subscriber(f"{prefix}/group/*/reply"))  # a FIFO never read
        elif role == "rival-config":
            factory, marker = argv[4], argv[5]

            def rival(query) -> None:
                name = str(query.key_expr).rsplit("/", 1)[-1]
                body = {"vehicle": name, "factory": factory, "config": {"marker": marker}}
                count[0] += 1
                query.reply(query.key_expr, json.dumps(body))

            entities.append(session.declare_queryable(f"{prefix}/config/*", rival, complete=True))
        elif role == "replay":
            entities += _replayer(zenoh, session, prefix, count)
        elif role in ("forge", "malformed"):
            entities += _forger(zenoh, session, prefix, count, argv[4] if role == "malformed" else "")
        else:
            raise SystemExit(f"unknown role {role!r}")
    print("READY", flush=True)
    done = threading.Event()
    threading.Thread(target=lambda: (sys.stdin.read(), done.set()), daemon=True).start()
    while not done.wait(0.2):
        print("COUNT", count[0], flush=True)
    for e in reversed(entities):
        e.undeclare()
    session.close()
    print("DONE", count[0], flush=True)
    return 0


def _forger(zenoh, session, prefix: str, count: list[int], kind: str) -> list:
    """Forged or malformed frames toward both sides: replies to each request, control frames to each
    agent; ``kind`` names the malformed frame (empty: forged well-formed frames)."""
    from agents.messages import Command, ReferenceMessage, StepReply
    from orchestrator.hosting.wire import (
        GROUP_REPLY,
        GROUP_STEP,
        KILL,
        READY,
        STOP,
        decode_group,
        encode_control,
        encode_group,
        encode_step_reply,
    )

    pubs: dict[str, object] = {}

    def pub(key: str):
        if key not in pubs:
            pubs[key] = session.declare_publisher(key)
        return pubs[key]

    def malformed(k: int) -> dict[str, list[bytes]]:
        return {
            "one-byte": [b"\x15"],
            "empty": [b""],
            "truncated": [encode_group(GROUP_REPLY, k, [(0, b"\x11\x02")])[:-1]],
            "bad-index": [
                encode_group(GROUP_REPLY, k, [(9, encode_step_reply(StepReply(k, Command(1, 2, 3))))])
            ],
            "version": [bytes([GROUP_REPLY, 99]) + b"\x00" * 12],
            "ready-not-json": [bytes([READY]) + b"not json", bytes([READY]) + b"[]"],
            "huge": [bytes([GROUP_REPLY, 2]) + b"\xff" * (1 << 16)],
            "nan": [
                encode_group(
                    GROUP_REPLY, k, [(0, encode_step_reply(StepReply(k, Command(float("nan"), 0.0, 0.0))))]
                )
            ],
        }

    def malformed_frames(name: str, k: int) -> list[bytes]:
        return malformed(k)[name]

    kinds = list(malformed(0)) if kind == "all" else [kind]

    def on_request(sample) -> None:
        data = sample.payload.to_bytes()
        key = str(sample.key_expr)
        reply_key = key.rsplit("/", 1)[0] + "/reply"
        count[0] += 1
        if len(data) < 12 or data[0] != GROUP_STEP:
            return
        k, entries = decode_group(data, GROUP_STEP)
        if kind:
            for frame in malformed_frames(kinds[k % len(kinds)], k):
                pub(reply_key).put(frame)
                pub(key).put(frame)
                pub(f"{prefix}/group/X9/reply").put(frame)  # a group of no one: decoded, counted
            return
        forged = encode_step_reply(
            StepReply(
                k,
                Command(50.0, -5.0, 5.0),
                (ReferenceMessage("L", k, 0.1 * k, (1e3, 1e3, 0.0), (9.0, 9.0, 0.0), 1.0, "leader"),),
            )
        )
        pub(reply_key).put(encode_group(GROUP_REPLY, k, [(i, forged) for i, _, _ in entries]))
        pub(key).put(encode_group(GROUP_STEP, k + 7, []))  # a step jump toward the agent
        if k % 50 == 25:
            pub(key).put(encode_control(STOP))
            name = key.rsplit("/", 2)[-2]
            pub(key).put(encode_control(KILL, name))

    sub = session.declare_subscriber(f"{prefix}/group/*/request", on_request)
    return [sub]


def _replayer(zenoh, session, prefix: str, count: list[int]) -> list:
    """Old replies again: the first 20 reply frames of each group, with the source id they came
    with, put 10 at a time at every request (a replay by anyone who can read the frames)."""
    kept: dict[str, list[tuple[bytes, object]]] = {}
    pubs: dict[str, object] = {}
    lock = threading.Lock()

    def on_reply(sample) -> None:
        key = str(sample.key_expr)
        with lock:
            frames = kept.setdefault(key, [])
            if len(frames) < 20 and sample.source_info is not None:
                frames.append((sample.payload.to_bytes(), sample.source_info.source_id))

    def on_request(sample) -> None:
        key = str(sample.key_expr).rsplit("/", 1)[0] + "/reply"
        with lock:
            frames = list(kept.get(key, ()))
            if key not in pubs:
                pubs[key] = session.declare_publisher(key)
        for data, source in frames[:10]:
            pubs[key].put(data, source_info=zenoh.SourceInfo(source, 0))
            count[0] += 1

    return [
        session.declare_subscriber(f"{prefix}/group/*/reply", on_reply),
        session.declare_subscriber(f"{prefix}/group/*/request", on_request),
    ]


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))


def make_nan_agent(config: dict):
    """A probe agent (tests/test_transport.py) whose command turns NaN at step ``config['nan_at']``."""
    from tests.test_transport import make_probe_agent

    agent = make_probe_agent({k: v for k, v in config.items() if k != "nan_at"})
    step, nan_at = agent.step, config.get("nan_at")

    def nan_step(k, t, measurement, inbox):
        command, outbox = step(k, t, measurement, inbox)
        return ((float("nan"), *tuple(command)[1:]) if k == nan_at else command), outbox

    agent.step = nan_step
    return agent
