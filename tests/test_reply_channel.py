"""The orchestrator's wait on the replies' channel (orchestrator/hosting/zenoh_base.py): what the main
thread does with each frame it takes from the channel, without Zenoh (a channel of fake samples)."""

from __future__ import annotations

import queue
from types import SimpleNamespace

import pytest

from agents.messages import Command, StepReply
from orchestrator.hosting.wire import GROUP_REPLY, encode_group, encode_step_reply
from orchestrator.hosting.zenoh_base import WAKE, ZenohHost

OWN, AGENT, STRANGER = "0a0a", "0b0b", "0c0c"


def sample(host: ZenohHost, gid: str, data: bytes, zid: str | None) -> SimpleNamespace:
    info = None if zid is None else SimpleNamespace(source_id=SimpleNamespace(zid=zid))
    return SimpleNamespace(
        key_expr=host.keys.reply(gid), source_info=info, payload=SimpleNamespace(to_bytes=lambda: data)
    )


class Channel:
    """The FIFO channel's recv: the samples given, then wake-up frames of the host's own (ticks)."""

    def __init__(self, host: ZenohHost, samples: list) -> None:
        self.host, self.samples, self.taken = host, list(samples), 0

    def recv(self):
        self.taken += 1
        return self.samples.pop(0) if self.samples else sample(self.host, WAKE, b"", OWN)


@pytest.fixture
def host() -> ZenohHost:
    h = ZenohHost(step_timeout_s=0.2)
    h._own_zid, h._configs, h._zids = OWN, {"L": {}}, {"L": AGENT}
    return h


def reply(k: int) -> bytes:
    return encode_group(GROUP_REPLY, k, [(0, encode_step_reply(StepReply(k, Command(1.0, 0.0, 0.0))))])


def test_a_wake_up_frame_is_heard_from_the_orchestrators_own_session_only(host):
    host._take(sample(host, WAKE, b"", OWN))
    assert host._events.empty() and sum(host._ledger.counts().values()) == 0
    host._take(sample(host, WAKE, b"", STRANGER))  # on the wake key from anyone else: dropped
    host._take(sample(host, WAKE, reply(1), None))
    counts = host._ledger.counts()
    assert host._events.empty() and counts["malformed_frames_dropped"] == 1  # the empty one
    assert counts["foreign_frames_dropped"] == 1


def test_a_reply_goes_to_the_collector_from_the_groups_session_only(host):
    host._collector.arm(3, ["L"])
    host._take(sample(host, "L", reply(3), STRANGER))
    assert not host._collector.done() and host._ledger.counts()["foreign_frames_dropped"] == 1
    host._take(sample(host, "L", reply(3), AGENT))
    assert host._collector.done() and host._collector.take() == {"L": reply(3)}
    host._take(sample(host, "L", b"\x01", AGENT))  # not a reply of this step: to the events
    assert host._events.get_nowait() == ("L", "msg", (b"\x01", AGENT))


def test_the_wait_returns_a_posted_event_and_gives_up_after_its_timeout(host):
    host._events.put(("L", "lost", None))  # what a callback's _post leaves before its wake-up frame
    host._replies = Channel(host, [sample(host, WAKE, b"", OWN)])
    assert host._next_event(5.0) == ("L", "lost", None)
    with pytest.raises(queue.Empty):  # only ticks come: empty once the timeout is past
        host._next_event(0.01)
    assert host._replies.taken >= 1


def test_a_step_whose_reply_never_comes_times_out_on_the_ticks(host):
    host._groups = {}
    host._replies = Channel(host, [])
    failures: dict[str, str] = {}
    host._collector.arm(7, ["L"])
    host._await_replies(7, {"L": ["L"]}, failures)
    assert failures == {"L": "no reply within 0.2 s (step timeout)"}
    assert host._waiting is False
