"""A run directory as an MCAP recording for Foxglove / Lichtblick, and such a recording read back.

:func:`write_mcap` feeds a run directory's ``timeseries.csv``, ``messages.csv``, the events and
failures of ``summary.json`` and the vehicles, links and limits of ``scenario.toml`` step by step
through :class:`~orchestrator.runtime.foxglove_stream.FoxgloveStream` into the Foxglove SDK's MCAP
writer (zstd chunks, message indexes, statistics); the channels and topics are that module's. The
file also holds

- a metadata record ``auv_cosim`` (``columns``: timeseries.csv's header as JSON; ``scenario``,
  ``seed``, ``step_size_s``, ``steps``, ``completed``, ``stopped_reason``);
- the attachments ``scenario.toml`` and ``summary.json``, as they are in the run directory.

:func:`read_recording` reads a recording with the ``mcap`` library's reader, decoding the protobuf
channels with ``mcap-protobuf-support`` and the JSON ones with ``json``; :func:`run_files` rebuilds
``timeseries.csv`` and ``messages.csv`` from it, byte for byte (every value crosses as a double and
is printed with ``repr``, as the recorder prints it).
"""

from __future__ import annotations

import io
import json
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from orchestrator.runtime.foxglove_stream import (
    NETWORK_MESSAGES,
    FoxgloveStream,
    StreamLayout,
    from_json_number,
    layout_of,
    vehicle_topic,
)
from orchestrator.runtime.recorder import MESSAGE_COLUMNS, MESSAGES, SCENARIO, SUMMARY, TIMESERIES
from orchestrator.runtime.runfiles import ExportError, check_output_file, read_messages, read_timeseries
from orchestrator.runtime.scenario import ScenarioError, load_scenario

METADATA = "auv_cosim"
PROFILE = ""  # no ROS profile: Foxglove's own schemas


def _layout(run_dir: Path, columns: list[str]) -> tuple[StreamLayout, Any]:
    """The stream layout from scenario.toml, its diagnostics read off the timeseries header."""
    path = run_dir / SCENARIO
    if not path.is_file():
        raise ExportError(f"{path}: not found; a run directory holds {SCENARIO} (auv-cosim run --out DIR)")
    try:
        scenario = load_scenario(path)
    except ScenarioError as e:
        raise ExportError(f"{path}: not a loadable scenario: {e}") from e
    diagnostics: dict[str, list[str]] = {n: [] for n in scenario.names}
    probe = layout_of(scenario, {})
    for c in columns[1:]:
        vehicle, _, name = c.partition(".")
        if vehicle in diagnostics and name not in probe.names(vehicle):
            diagnostics[vehicle].append(name)
    layout = layout_of(scenario, diagnostics)
    if layout.columns() != columns:
        raise ExportError(
            f"{run_dir / TIMESERIES}: its columns do not match the vehicles of {path} "
            f"({len(columns)} columns, expected {len(layout.columns())}: time, then per vehicle "
            "x .. r, tau_u .., tau_d1 .., diagnostics)"
        )
    return layout, scenario


def _summary(run_dir: Path) -> dict:
    path = run_dir / SUMMARY
    if not path.is_file():
        return {}
    try:
        summary = json.loads(path.read_text(encoding="utf-8"))
    except ValueError as e:
        raise ExportError(f"{path}: not JSON: {e}") from e
    if not isinstance(summary, dict):
        raise ExportError(f"{path}: not a JSON object")
    return summary


def write_mcap(run_dir: Path | str, out_file: Path | str) -> Path:
    """Write ``run_dir`` as an MCAP recording to ``out_file`` (replaced if it exists; written to a
    temporary file beside it first); returns ``out_file``. Raises ExportError naming the file."""
    import foxglove  # the Foxglove SDK: only when a recording is made
    from foxglove.mcap import MCAPCompression, MCAPWriteOptions  # same reason

    run_dir, out_file = Path(run_dir), Path(out_file)
    columns, values = read_timeseries(run_dir / TIMESERIES)
    records = read_messages(run_dir / MESSAGES)
    layout, scenario = _layout(run_dir, columns)
    summary = _summary(run_dir)
    for name in (TIMESERIES, MESSAGES, SCENARIO, SUMMARY):
        if out_file.resolve() == (run_dir / name).resolve():
            raise ExportError(f"--out {out_file}: is the run's own {name}; valid: another file")
    check_output_file(out_file)
    tmp = out_file.with_name(f".{out_file.name}.tmp{os.getpid()}")
    tmp.unlink(missing_ok=True)
    ctx = foxglove.Context()
    options = MCAPWriteOptions(compression=MCAPCompression.Zstd, profile=PROFILE, compression_threads=0)
    try:
        try:
            writer = foxglove.open_mcap(tmp, context=ctx, writer_options=options)
        except Exception as exc:  # the SDK's own error type: the file beside out_file cannot be made
            raise ExportError(f"--out {out_file}: cannot write {tmp} ({exc})") from None
        try:
            stream = FoxgloveStream(ctx, layout)
            _feed(stream, layout, values, records, summary)
            stream.finish(summary or None)
            _extras(writer, run_dir, columns, scenario, summary)
        finally:
            writer.close()
        tmp.replace(out_file)
    finally:
        tmp.unlink(missing_ok=True)
    return out_file


def _feed(stream: FoxgloveStream, layout: StreamLayout, values, records, summary: dict) -> None:
    """Every row of the time series as one step, with the message records logged up to it (in the
    file's order) and the events applied at it; the records after the last row at the end."""
    events: dict[int, list[dict]] = {}
    for ev in summary.get("events", []):
        events.setdefault(int(ev["step"]), []).append(ev)
    failures = [f for f in summary.get("failures", []) if f.get("step") is not None]
    spans = []
    start = 1
    for n in layout.vehicles:
        width = len(layout.names(n))
        spans.append((n, start, start + width))
        start += width
    h = layout.step
    i = 0
    for row in values.tolist():
        t = row[0]
        k = round(t / h)
        j = i
        while j < len(records) and records[j].step <= k:
            j += 1
        blocks = {n: row[a:b] for n, a, b in spans}
        stream.step(k, t, blocks, records[i:j], events.pop(k, ()), failures)
        i = j
    if i < len(records):  # logged after the last row (a run that stopped inside a step)
        stream.records(records[i:])
    for k in sorted(events):  # applied at a step the run stopped in (not recorded): at its time
        stream.note(k, events.pop(k), failures)
    steps = [f["step"] for f in failures if f["step"] >= 0]
    if steps:  # a failure at the step the run stopped in
        stream.note(max(steps), (), failures)


def _extras(writer, run_dir: Path, columns: list[str], scenario, summary: dict) -> None:
    meta = {
        "columns": json.dumps(columns),
        "scenario": str(summary.get("scenario", scenario.path)),
        "seed": str(scenario.simulation.seed),
        "step_size_s": repr(scenario.simulation.step),
        "steps": str(scenario.simulation.steps),
        "completed": json.dumps(summary.get("completed")),
        "stopped_reason": str(summary.get("stopped_reason", "")),
    }
    writer.write_metadata(METADATA, meta)
    for name, media in ((SCENARIO, "application/toml"), (SUMMARY, "application/json")):
        path = run_dir / name
        if path.is_file():
            writer.attach(log_time=0, create_time=0, name=name, media_type=media, data=path.read_bytes())


# ------------------------------------------------------------------------------------- reading


class _JsonDecoders:
    """A decoder factory of the mcap reader for channels with the "json" message encoding."""

    def decoder_for(self, message_encoding: str, schema):
        return json.loads if message_encoding == "json" else None


@dataclass
class Recording:
    """An MCAP recording decoded: per topic its schema name, message encoding and decoded
    messages as (log time [ns], message) in file order; metadata records; attachments."""

    schemas: dict[str, str] = field(default_factory=dict)
    encodings: dict[str, str] = field(default_factory=dict)
    messages: dict[str, list[tuple[int, Any]]] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)
    message_count: int = 0  # the file's statistics record

    def count(self, topic: str) -> int:
        return len(self.messages.get(topic, ()))


def iter_decoded(path: Path | str) -> Iterator[tuple[str, int, Any]]:
    """(topic, log time [ns], decoded message) of every message of an MCAP file, in the order written."""
    from mcap.reader import make_reader  # the mcap reader: only where a recording is read
    from mcap_protobuf.decoder import DecoderFactory  # protobuf decoding: same reason

    with Path(path).open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory(), _JsonDecoders()])
        for _schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
            yield channel.topic, message.log_time, decoded


def read_recording(path: Path | str) -> Recording:
    """Everything of an MCAP recording, decoded (see :class:`Recording`)."""
    from mcap.reader import make_reader  # the mcap reader: only where a recording is read

    rec = Recording()
    path = Path(path)
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        if summary is None:
            raise ExportError(f"{path}: an MCAP file without a summary section (cut short?)")
        for ch in summary.channels.values():
            schema = summary.schemas.get(ch.schema_id)
            rec.schemas[ch.topic] = schema.name if schema else ""
            rec.encodings[ch.topic] = ch.message_encoding
            rec.messages[ch.topic] = []
        rec.message_count = summary.statistics.message_count if summary.statistics else 0
        for m in reader.iter_metadata():
            rec.metadata[m.name] = dict(m.metadata)
        for a in reader.iter_attachments():
            rec.attachments[a.name] = bytes(a.data)
    for topic, log_time, decoded in iter_decoded(path):
        rec.messages[topic].append((log_time, decoded))
    return rec


def run_files(rec: Recording) -> tuple[str, str]:
    """timeseries.csv and messages.csv of the run a recording was made from, rebuilt from its
    ``/vehicles/<v>/state`` and ``/network/messages`` channels."""
    try:
        columns = json.loads(rec.metadata[METADATA]["columns"])
    except KeyError:
        raise ExportError(f"the recording has no '{METADATA}' metadata record with the columns") from None
    vehicles: list[str] = []
    names: dict[str, list[str]] = {}
    for c in columns[1:]:
        v, _, name = c.partition(".")
        if v not in names:
            vehicles.append(v)
            names[v] = []
        names[v].append(name)
    states = {v: [m for _, m in rec.messages.get(vehicle_topic(v, "state"), [])] for v in vehicles}
    rows = len(states[vehicles[0]]) if vehicles else 0
    out = io.StringIO()
    out.write(",".join(columns) + "\n")
    for i in range(rows):
        values = [float(states[vehicles[0]][i]["t"])]
        for v in vehicles:
            s = states[v][i]
            values += [from_json_number(s[c]) for c in names[v]]
        out.write(",".join(map(repr, values)) + "\n")
    msgs = io.StringIO()
    msgs.write(",".join(MESSAGE_COLUMNS) + "\n")
    for _, m in rec.messages.get(NETWORK_MESSAGES, []):
        msgs.write(
            f"{m['step']},{m['time']!r},{m['source']},{m['destination']},{m['bytes']},{m['outcome']},{m['send_step']}\n"
        )
    return out.getvalue(), msgs.getvalue()
