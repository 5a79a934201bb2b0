"""What every role of the orchestrator shares, importing nothing of the project: where the shipped
scenarios are, close-match hints for error messages, how a number is printed in a table, how an
input file (a scenario, an interface map) is read, the command-line types of an output directory
and a seed, the collector paused over a start-up, and the wait for a child process's exit."""

from __future__ import annotations

import argparse
import contextlib
import difflib
import gc
import math
import os
import re
import select
import stat
import subprocess
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

SCENARIOS_DIR = Path(__file__).resolve().parents[1] / "scenarios"
"""The shipped scenarios (`scenarios/` at the top of the repository)."""


def close_matches(name: str, candidates: Sequence[str], n: int = 5) -> list[str]:
    """Up to n names among candidates close to name, for an error message: difflib's close matches
    first, then case-insensitive, dotted-suffix and substring matches."""
    candidates = list(candidates)
    found = difflib.get_close_matches(name, candidates, n=n, cutoff=0.5)
    low = name.lower()
    for c in candidates:
        if len(found) >= n:
            break
        if c not in found and (c.lower() == low or c.lower().endswith("." + low) or low in c.lower()):
            found.append(c)
    return found


def did_you_mean(value: str, valid: Sequence[str], n: int = 3) -> str:
    """The hint 'did you mean a, b? ' naming up to n close matches of value among valid; the empty
    string when none is close."""
    close = close_matches(value, valid, n=n)
    return f"did you mean {', '.join(close)}? " if close else ""


def format_number(value: float | int | None, spec: str = ".3f") -> str:
    """A number for a text table: '-' for a missing value (None or NaN), 'inf' / '-inf' for an
    infinite one, else format(value, spec)."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if isinstance(value, float) and math.isinf(value):
        return "inf" if value > 0 else "-inf"
    return format(value, spec)


SHOW_CHARS = 80
"""A value (or a key) in an error message is cut to this many characters."""


def show_value(value: Any) -> str:
    """A value as written in an error message: its repr, cut to SHOW_CHARS characters. A long string
    or container is cut before its repr is built, so a huge value costs no more than a short one."""
    if isinstance(value, str | list | tuple) and len(value) > SHOW_CHARS:
        value = value[:SHOW_CHARS]
    elif isinstance(value, Mapping) and len(value) > SHOW_CHARS:
        value = dict(list(value.items())[:SHOW_CHARS])
    elif isinstance(value, int) and value.bit_length() > 4 * SHOW_CHARS:
        return f"<an integer of about {int(value.bit_length() * math.log10(2)) + 1} digits>"
    try:
        text = repr(value)
    except (RecursionError, ValueError):  # a value nested too deeply, or an int too long to print
        text = f"<a {type(value).__name__}>"
    return text if len(text) <= SHOW_CHARS else text[: SHOW_CHARS - 3] + "..."


def show_key(key: Any) -> str:
    """A (dotted) key or a name in an error message, cut to SHOW_CHARS characters."""
    text = str(key)
    return text if len(text) <= SHOW_CHARS else text[: SHOW_CHARS - 3] + "..."


MAX_MESSAGE_CHARS = 1000
"""A problem line built from another module's message is cut to this many characters."""
_LONG_VALUE = re.compile(f"'[^'\\n]{{{SHOW_CHARS},}}'|\"[^\"\\n]{{{SHOW_CHARS},}}\"|[0-9]{{{SHOW_CHARS},}}")


def cut_message(text: str) -> str:
    """A message from another module (e.g. an agent's validator) fit for a problem line: each quoted
    value or run of digits longer than SHOW_CHARS cut to it, the whole kept to MAX_MESSAGE_CHARS
    (head and tail)."""
    text = _LONG_VALUE.sub(lambda m: m[0][: SHOW_CHARS - 4] + "..." + m[0][0] * (m[0][0] in "'\""), text)
    if len(text) > MAX_MESSAGE_CHARS:
        half = MAX_MESSAGE_CHARS // 2
        text = text[:half] + " ... " + text[-half:]
    return text


MAX_INPUT_FILE_BYTES = 16 * 1024 * 1024
"""A scenario or an interface map is at most this large (16 MiB)."""


class InputFileError(ValueError):
    """An input file that cannot be read as text; the message names the file and why."""


def read_text_file(path: Path, what: str, max_bytes: int = MAX_INPUT_FILE_BYTES) -> str:
    """The text of the input file ``path`` (``what`` names it in messages, e.g. "scenario file"):
    a regular file of at most ``max_bytes``, decoded as UTF-8 (a leading byte-order mark dropped).
    Raises InputFileError naming the file, and for a decoding error the byte offset and line of the
    first byte that is not UTF-8."""
    a = "an" if what[:1] in "aeiou" else "a"
    try:
        if not path.exists():
            raise InputFileError(f"{path}: no such {what}")
        if not path.is_file():
            kind = "a directory" if path.is_dir() else "not a regular file"
            raise InputFileError(f"{path}: is {kind}; valid: {a} {what} (a regular file)")
        size = path.stat().st_size
        if size > max_bytes:
            raise InputFileError(f"{path}: is {size} bytes; {a} {what} is at most {max_bytes} bytes")
        with open(path, "rb") as f:
            data = f.read(max_bytes + 1)
    except InputFileError:
        raise
    except (OSError, ValueError) as exc:
        raise InputFileError(f"{path}: cannot be read ({exc.__class__.__name__}: {exc})") from None
    if len(data) > max_bytes:
        raise InputFileError(f"{path}: is over {max_bytes} bytes; {a} {what} is at most {max_bytes} bytes")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise InputFileError(
            f"{path}: is not UTF-8 text: byte 0x{data[exc.start]:02x} at offset {exc.start} (line {line}) "
            f"cannot be decoded; valid: {a} {what} saved as UTF-8"
        ) from None
    return text.removeprefix("\ufeff")  # a byte-order mark (some Windows editors write one) is no content


def output_dir_problem(path: Path) -> str | None:
    """Why ``path`` cannot be (made) a directory to write results in, or None: it is a file, a file
    lies on the way to it, or the directory it would be made in is not writable. Nothing is created.
    The reason names the path on the way, not ``path`` itself ("is a file, not a directory")."""
    path = Path(os.path.abspath(path))
    for at in (path, *path.parents):
        if not at.exists():
            continue
        where = "" if at == path else f"{at} "
        if not at.is_dir():
            return f"{where}is a file, not a directory"
        if not os.access(at, os.W_OK | os.X_OK):
            return f"{where}is a directory this user cannot write in"
        if at == path:
            return _shared_dir_problem(at)
        return None
    return None


def _shared_dir_problem(path: Path) -> str | None:
    """An existing output directory that other users may write in without the sticky bit (mode
    0777 say, or a group-writable one of another owner): they could put links in it, named as the
    run's files, to files outside it, which the run would then overwrite. The same for a directory
    another user (not root) owns, whatever its mode: its owner may write in it."""
    st = path.stat()
    uid = os.getuid() if hasattr(os, "getuid") else st.st_uid  # no uids (Windows): the mode alone
    if st.st_uid not in (uid, 0):
        return (
            f"is a directory another user owns (uid {st.st_uid}; this user is uid {uid}): they could put "
            "links in it to files outside it, which the run would overwrite"
        )
    others = st.st_mode & stat.S_IWOTH or (st.st_mode & stat.S_IWGRP and st.st_uid != uid)
    if others and not st.st_mode & stat.S_ISVTX:
        return (
            f"is a directory other users may write in (mode {stat.S_IMODE(st.st_mode):04o}, owner uid "
            f"{st.st_uid}, not sticky): they could put links in it to files outside it, which the run "
            "would overwrite"
        )
    return None


def output_dir(text: str) -> Path:
    """argparse type of an output directory option (``--out DIR``): the path, or
    ArgumentTypeError saying why it cannot be one (:func:`output_dir_problem`)."""
    why = output_dir_problem(Path(text))
    if why:
        raise argparse.ArgumentTypeError(
            f"{text}: {why}; valid: a directory of your own to write in, or a new one inside a "
            "writable directory"
        )
    return Path(text)


def output_file(text: str) -> Path:
    """argparse type of an output file option (``--output CSV``, ``--plot PNG``): the path, or
    ArgumentTypeError when it is a directory or its directory cannot be written in (checked before
    any work, so a long run is not lost to a typo in the path)."""
    path = Path(text)
    parent = Path(os.path.abspath(path)).parent
    if path.is_dir():
        why = "is a directory"
    elif not parent.is_dir():
        why = (
            f"its directory {parent} does not exist"
            if not parent.exists()
            else f"{parent} is not a directory"
        )
    elif not os.access(parent, os.W_OK | os.X_OK):
        why = f"its directory {parent} is not writable by this user"
    else:
        return path
    raise argparse.ArgumentTypeError(f"{text}: {why}; valid: a file path in an existing, writable directory")


def relative_tolerance(text: str) -> float:
    """argparse type of ``--rtol``: a number strictly between 0 and 1, else ArgumentTypeError."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0.0 < value < 1.0:
        raise argparse.ArgumentTypeError(f"{text!r} is invalid; valid: a number between 0 and 1 (e.g. 1e-6)")
    return value


AGENT_LOGS = "agents"
"""The agent processes' logs in a run directory: agents/agent-*.log."""

SEED_MAX = 2**63 - 1
"""The largest seed (a scenario's simulation.seed is an integer of at most 64 bits, >= 0)."""


def seed_value(text: str) -> int:
    """argparse type of ``--seed``: an integer from 0 to SEED_MAX, else ArgumentTypeError."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 0 <= value <= SEED_MAX:
        raise argparse.ArgumentTypeError(f"{text!r} is invalid; valid: an integer from 0 to {SEED_MAX}")
    return value


@contextlib.contextmanager
def collector_paused() -> Iterator[None]:
    """The cyclic garbage collector paused over a block that builds long-lived objects and little
    garbage (a verb's imports, a run's set-up: numba's registries, the FMUs, the agents), and what
    exists at its end moved to the permanent generation (``gc.freeze``): without it the collector
    makes hundreds of collections over the growing heap there, and after it the first collection
    (young objects counted since the pause: all of them) and every full one would traverse them
    (benchmarks/README.md, "Start-up and shutdown"). Reference counting still frees;
    ``gc.unfreeze()`` hands the frozen objects back to the collector; the collector's previous
    state (enabled or not) is restored."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        gc.freeze()
        if enabled:
            gc.enable()


def wait_exit(proc: subprocess.Popen, timeout_s: float) -> int:
    """``proc.wait(timeout=timeout_s)``, woken the moment the child exits: where the OS gives a
    process file descriptor (Linux's pidfd), a ``poll`` on it; elsewhere Popen's own wait, which
    polls with sleeps that double from 0.5 ms to 50 ms and so oversleeps an exit by up to as long
    again (a run's writer or agent processes exiting after 30 ms: woken after 63 ms).
    subprocess.TimeoutExpired as Popen.wait raises it; the child is reaped on return."""
    if proc.returncode is not None:
        return proc.returncode
    pidfd_open = getattr(os, "pidfd_open", None)
    try:
        fd = pidfd_open(proc.pid) if pidfd_open is not None and timeout_s > 0 else None
    except OSError:  # a kernel without pidfds (before 5.3): Popen's own wait
        fd = None
    if fd is None:
        return proc.wait(timeout=timeout_s)
    try:
        poller = select.poll()
        poller.register(fd, select.POLLIN)
        if not poller.poll(timeout_s * 1000):  # readable once the process has exited
            raise subprocess.TimeoutExpired(proc.args, timeout_s)
    finally:
        os.close(fd)
    return proc.wait()
