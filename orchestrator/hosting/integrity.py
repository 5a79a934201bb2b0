"""Who sent a frame, and the count of the frames a receiver dropped (summary.json ``integrity``).

Every frame of a run is put with its sender's Zenoh source info (:func:`source_info`): the
publisher's global id, whose ``zid`` is the id of the sending session. A receiver accepts a frame
only from the session it expects (the orchestrator: the session that sent a group's READY; an
agent: the session of its orchestrator) and drops the others, counted, with one log line per
sender and reason (:class:`FrameLedger`). Zenoh fills the source info in from what the sender
declares: on a run whose sessions are authenticated (per-run user/password, mutual TLS) only a
session holding the run's credentials can declare anything at all; see docs/security.md.
"""

from __future__ import annotations

import logging
import threading
from typing import Any

MAX_WARNINGS = 50
"""Warnings a receiver logs for dropped frames (one per reason, sender and key), then debug only."""


def source_info(zenoh, publisher) -> Any:
    """The ``zenoh.SourceInfo`` to put with every frame of ``publisher`` (built once per publisher)."""
    return zenoh.SourceInfo(publisher.id, 0)


def sender_zid(sample) -> str | None:
    """The Zenoh id of the session that sent ``sample``, or None when it declared none."""
    info = sample.source_info
    if info is None:
        return None
    sid = info.source_id
    return str(sid.zid) if sid is not None else None


class FrameLedger:
    """The frames one receiver dropped: foreign (not from the expected session), malformed (that do
    not decode), conflicting (a second, different reply for the same group and step) and stale (a
    reply of the expected session for another step: a replay); one
    warning per (reason, sender, key), the rest at debug level. Thread-safe (Zenoh's callbacks)."""

    def __init__(self, logger: logging.Logger, label: str) -> None:
        self.log, self.label = logger, label
        self.foreign = 0
        self.malformed = 0
        self.conflicting = 0
        self.stale = 0
        self._lock = threading.Lock()
        self._said: set[tuple[str, str | None, str]] = set()

    def _note(self, reason: str, key: str, sender: str | None, why: str) -> None:
        first = (reason, sender, key) not in self._said and len(self._said) < MAX_WARNINGS
        if first:
            self._said.add((reason, sender, key))
            if len(self._said) == MAX_WARNINGS:
                self.log.warning(
                    "%s: %d kinds of dropped frames seen; the rest at debug level", self.label, MAX_WARNINGS
                )
        level = logging.WARNING if first else logging.DEBUG
        more = " (further ones from it at debug level)" if first else ""
        self.log.log(
            level,
            "%s: dropped a %s frame on %s from session %s: %s%s",
            self.label,
            reason,
            key,
            sender,
            why,
            more,
        )

    def foreign_frame(self, key: str, sender: str | None, expected: str | None = None) -> None:
        with self._lock:
            self.foreign += 1
            why = f"this run expects session {expected} there" if expected else "not a session of this run"
            self._note("foreign", key, sender, why)

    def malformed_frame(self, key: str, sender: str | None, why: str) -> None:
        with self._lock:
            self.malformed += 1
            self._note("malformed", key, sender, why)

    def conflicting_reply(self, key: str, sender: str | None, why: str) -> None:
        with self._lock:
            self.conflicting += 1
            self._note("conflicting", key, sender, why)

    def stale_reply(self, key: str, sender: str | None, why: str) -> None:
        """A reply of the expected session for a step other than the one awaited (a replay, or a
        reply the run had stopped waiting for)."""
        with self._lock:
            self.stale += 1
            self._note("stale", key, sender, why)

    def counts(self) -> dict[str, int]:
        with self._lock:
            return {
                "foreign_frames_dropped": self.foreign,
                "malformed_frames_dropped": self.malformed,
                "conflicting_replies": self.conflicting,
                "stale_replies_dropped": self.stale,
            }
