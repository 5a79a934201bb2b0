"""`auv-cosim export --format mcap` and `run --results mcap`: a run directory as an MCAP recording
with Foxglove's well-known schemas, read back with the `mcap` library's reader and the decoders of
the encodings used (protobuf through mcap-protobuf-support, JSON), and compared with the run's own
files: every channel, the message counts, the poses to the float, the messages line by line, the
CSVs rebuilt byte for byte."""

from __future__ import annotations

import csv
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from orchestrator.analysis.mcap_figure import main as figure_main
from orchestrator.cli import main
from orchestrator.runtime.foxglove_layout import layout, layout_text
from orchestrator.runtime.foxglove_layout import main as layout_main
from orchestrator.runtime.foxglove_stream import from_json_number, yaw_pitch_quaternion
from orchestrator.runtime.master import run_scenario
from orchestrator.runtime.mcap_export import METADATA, read_recording, run_files, write_mcap
from orchestrator.runtime.runfiles import ExportError
from orchestrator.runtime.scenario import load_scenario
from tests.test_foxglove_layout import json_schema_problems

ROOT = Path(__file__).resolve().parent.parent
QUICK = ROOT / "scenarios" / "examples" / "quick_formation.toml"


@pytest.fixture(scope="module")
def quick(tmp_path_factory) -> tuple[Path, object]:
    """The shipped quick formation (leader + 2 followers, a link cut at 8-12 s), 20 s in process,
    and its recording read back."""
    out = tmp_path_factory.mktemp("quick") / "run"
    run_scenario(load_scenario(QUICK), agents="inprocess", out_dir=out)
    mcap = write_mcap(out, out / "run.mcap")
    return out, read_recording(mcap)


def csv_rows(path: Path) -> list[list[str]]:
    with path.open(newline="", encoding="utf-8") as f:
        return list(csv.reader(f))


def columns(run: Path) -> dict[str, list[float]]:
    rows = csv_rows(run / "timeseries.csv")
    return {c: [float(r[i]) for r in rows[1:]] for i, c in enumerate(rows[0])}


def test_every_channel_with_its_schema_and_encoding(quick):
    _, rec = quick
    vehicles = ("L", "F1", "F2")
    expected = {
        "/tf": ("foxglove.FrameTransforms", "protobuf"),
        "/scene": ("foxglove.SceneUpdate", "protobuf"),
        "/scene/leader_path": ("foxglove.SceneUpdate", "protobuf"),
        "/events": ("foxglove.Log", "protobuf"),
        "/network/messages": ("auv_cosim.NetworkMessage", "json"),
        "/network/load": ("auv_cosim.NetworkLoad", "json"),
    }
    for v in vehicles:
        expected[f"/vehicles/{v}/state"] = ("auv_cosim.VehicleState", "json")
        expected[f"/vehicles/{v}/plots"] = ("auv_cosim.VehiclePlots", "json")
        expected[f"/vehicles/{v}/broadcasts"] = ("auv_cosim.Broadcast", "json")
    assert {t: (rec.schemas[t], rec.encodings[t]) for t in rec.schemas} == expected
    assert rec.message_count == sum(len(m) for m in rec.messages.values())


def test_counts_equal_the_steps_and_events(quick):
    run, rec = quick
    summary = json.loads((run / "summary.json").read_text())
    steps = summary["step"]
    assert steps == 2000
    for topic in ("/tf", "/scene", "/network/load"):
        assert rec.count(topic) == steps, topic
    for v, entry in summary["vehicles"].items():
        assert rec.count(f"/vehicles/{v}/state") == steps
        assert rec.count(f"/vehicles/{v}/plots") == steps
        assert rec.count(f"/vehicles/{v}/broadcasts") == entry["broadcasts"], v
    assert rec.count("/network/messages") == len(csv_rows(run / "messages.csv")) - 1
    # the leader's path once a second of simulated time (steps 0, 100, .., 1900) and at the last step
    assert rec.count("/scene/leader_path") == 20 + 1
    # two link events and the run's end
    assert [m.message for _, m in rec.messages["/events"]] == [
        'link_down {"between": ["F1", "F2"]}',
        'link_up {"between": ["F1", "F2"]}',
        "completed",
    ]
    assert [t for t, _ in rec.messages["/events"]] == [8_000_000_000, 12_000_000_000, 19_990_000_000]


def test_poses_equal_the_timeseries_to_the_float(quick):
    run, rec = quick
    cols = columns(run)
    for i, (log_time, msg) in enumerate(rec.messages["/tf"]):
        t = cols["time"][i]
        assert log_time == round(t * 1e9)
        frames = {tf.child_frame_id: tf for tf in msg.transforms}
        assert frames["ned"].parent_frame_id == "world"
        for v in ("L", "F1", "F2"):
            tf = frames[v]
            assert tf.parent_frame_id == "ned"
            assert tf.timestamp.seconds * 10**9 + tf.timestamp.nanos == log_time
            assert (tf.translation.x, tf.translation.y, tf.translation.z) == (
                cols[f"{v}.x"][i],
                cols[f"{v}.y"][i],
                cols[f"{v}.z"][i],
            )
            theta, psi = cols[f"{v}.theta"][i], cols[f"{v}.psi"][i]
            q = (tf.rotation.x, tf.rotation.y, tf.rotation.z, tf.rotation.w)
            assert q == yaw_pitch_quaternion(theta, psi)
            if i % 97 == 0:  # the rotation itself, by a library: yaw, pitch, roll back
                yaw, pitch, roll = Rotation.from_quat(q).as_euler("ZYX")
                assert math.isclose(pitch, theta, abs_tol=1e-12) and abs(roll) < 1e-12
                assert math.isclose(math.remainder(yaw - psi, 2 * math.pi), 0.0, abs_tol=1e-12)


def test_vehicle_state_is_every_column_and_the_csvs_rebuild_byte_for_byte(quick):
    run, rec = quick
    cols = columns(run)
    names = [c.partition(".")[2] for c in cols if c.startswith("F1.")]
    states = [m for _, m in rec.messages["/vehicles/F1/state"]]
    assert list(states[0]) == ["t", "k", *names]
    for i in (0, 1, 999, 1999):
        assert states[i]["k"] == i
        got = [from_json_number(states[i][n]) for n in names]
        assert np.array_equal(got, [cols[f"F1.{n}"][i] for n in names], equal_nan=True)
    timeseries, messages = run_files(rec)
    assert timeseries.encode() == (run / "timeseries.csv").read_bytes()
    assert messages.encode() == (run / "messages.csv").read_bytes()
    assert rec.attachments["scenario.toml"] == (run / "scenario.toml").read_bytes()
    assert rec.attachments["summary.json"] == (run / "summary.json").read_bytes()
    assert json.loads(rec.metadata[METADATA]["columns"]) == list(cols)


def test_network_messages_equal_messages_csv(quick):
    run, rec = quick
    rows = csv_rows(run / "messages.csv")
    header, body = rows[0], rows[1:]
    got = [m for _, m in rec.messages["/network/messages"]]
    assert len(got) == len(body)
    for m, r in zip(got, body, strict=True):
        assert [str(m[c]) if c != "time" else repr(m[c]) for c in header] == r
    assert {m["outcome"] for m in got} == {"sent", "delivered", "dropped_link_down"}
    loads = [m for _, m in rec.messages["/network/load"]]
    summary = json.loads((run / "summary.json").read_text())
    for key in ("sent", "delivered", "dropped_link_down", "lost"):
        assert loads[-1][key] == summary["network"][key]
    # every outcome of the ideal model is a field from the first step on, 0 until one happens (a
    # plot of dropped_link_down starts at 0, not at the first cut)
    assert {"sent", "delivered", "dropped_link_down", "lost"} <= set(loads[0])
    assert loads[0]["dropped_link_down"] == loads[0]["lost"] == 0


def link_states(rec, link: str) -> list[str]:
    out = []
    for _, update in rec.messages["/scene"]:
        (entity,) = [e for e in update.entities if e.id == f"link/{link}"]
        out.append({kv.key: kv.value for kv in entity.metadata}["state"])
    return out


def test_links_are_down_while_cut_and_in_flight_while_a_copy_travels(quick):
    run, rec = quick
    states = link_states(rec, "F1-F2")
    assert set(states[800:1200]) == {"down"} and "down" not in states[:800] + states[1200:]
    # independently of the stream: a copy over F1-F2 in flight after step k = sent at or before k,
    # its fate (delivered / dropped) after k
    body = csv_rows(run / "messages.csv")[1:]
    flying = np.zeros(2000, dtype=int)
    for step, _t, src, dst, _b, outcome, send_step in body:
        if {src, dst} == {"F1", "F2"} and outcome != "sent" and int(step) > int(send_step):
            flying[int(send_step) : int(step)] += 1
    for k in range(2000):
        if not 800 <= k < 1200:
            assert states[k] == ("in_flight" if flying[k] else "up"), k
    assert "in_flight" in states and "up" in states
    # the leader broadcasts every step with a one-step delay: its links always carry a copy
    assert set(link_states(rec, "L-F1")) == {"in_flight"}


def test_plots_slots_and_broadcast_events(quick):
    run, rec = quick
    cols = columns(run)
    plots = [m for _, m in rec.messages["/vehicles/F1/plots"]]
    casts = [m for _, m in rec.messages["/vehicles/F1/broadcasts"]]
    cast_steps = {c["k"] for c in casts}
    for i in (5, 500, 1500):
        p = plots[i]
        ref = [cols[f"F1.ref_{c}"][i] for c in "xyz"]
        pos = [cols[f"F1.{c}"][i] for c in "xyz"]
        assert p["position_error_m"] == math.dist(pos, ref)
        assert p["tau_u"] == cols["F1.tau_u"][i] and p["tau_u_limit"] == 150.0
        assert p["tau_u_at_limit"] == int(abs(cols["F1.tau_u"][i]) >= 150.0)
        assert p["trigger_threshold"] == cols["F1.trigger_threshold"][i]
        assert p["broadcast"] == int(i in cast_steps)
        assert p["broadcasts_per_s"] == len([s for s in cast_steps if i - 100 < s <= i]) / 1.0
    slot = next(e for e in rec.messages["/scene"][700][1].entities if e.id == "slot/F1")
    centre = slot.spheres[0].pose.position
    assert (centre.x, centre.y, centre.z) == tuple(cols[f"F1.ref_{c}"][700] for c in "xyz")
    path = rec.messages["/scene/leader_path"][-1][1].entities[0].lines[0].points
    assert len(path) == 2000 and (path[-1].x, path[-1].y) == (cols["L.ref_x"][-1], cols["L.ref_y"][-1])


def run_and_record(tmp_path: Path, text: str):
    """The scenario ``text`` run in process into tmp_path/run and recorded: (the run directory,
    its summary, the recording read back)."""
    path = tmp_path / "kill.toml"
    path.write_text(text)
    out = tmp_path / "run"
    run_scenario(load_scenario(path), agents="inprocess", out_dir=out)
    summary = json.loads((out / "summary.json").read_text())
    return out, summary, read_recording(write_mcap(out, tmp_path / "x.mcap"))


def test_a_run_with_a_failed_agent(tmp_path):
    """kill_agent under the 'continue' policy: the failure is logged, the vehicle's links go down
    at the step of the failure (the copies sent to it then are dropped) and the scenario's later
    link_up of F1-F2 leaves that link down (as the master does); the recording still rebuilds the
    files."""
    text = QUICK.read_text().replace("stop_time = 20.0", "stop_time = 14.0")
    assert 'policy = "stop"' in text
    text = text.replace('policy = "stop"', 'policy = "continue"')
    text += '\n[[events]]\ntime = 3.0\nkind = "kill_agent"\nvehicle = "F2"\n'
    out, summary, rec = run_and_record(tmp_path, text)
    (fail,) = summary["failures"]
    texts = [m.message for _, m in rec.messages["/events"]]
    assert texts[0].startswith("kill_agent") and texts[1].startswith(
        f"agent F2 failed at step {fail['step']}"
    )
    states = link_states(rec, "L-F2")
    assert states[fail["step"] - 1] != "down" and set(states[fail["step"] :]) == {"down"}
    assert set(link_states(rec, "F1-F2")[fail["step"] :]) == {"down"}
    body = csv_rows(out / "messages.csv")[1:]
    assert ["dropped_link_down"] == [
        r[5] for r in body if r[6] == str(fail["step"]) and r[2:4] == ["L", "F2"] and r[5] != "sent"
    ]
    levels = [m.level for _, m in rec.messages["/events"]]
    assert texts[-1] == "completed" and levels[1] == 4  # the failure is an error entry (foxglove.LogLevel)
    timeseries, messages = run_files(rec)
    assert timeseries.encode() == (out / "timeseries.csv").read_bytes()
    assert messages.encode() == (out / "messages.csv").read_bytes()


def test_a_run_stopped_by_an_agent_failure_keeps_the_events_of_the_step_it_stopped_in(tmp_path):
    """kill_agent under the 'stop' policy: the run stops in the step of the kill, which has no row;
    the recording still logs the kill, the failure and the run's end, each at that step's time."""
    text = QUICK.read_text().replace("stop_time = 20.0", "stop_time = 5.0").split("[[events]]")[0]
    text += '\n[[events]]\ntime = 3.0\nkind = "kill_agent"\nvehicle = "F2"\n\n[failure]\npolicy = "stop"\n'
    _, summary, rec = run_and_record(tmp_path, text)
    assert not summary["completed"] and summary["failures"][0]["step"] == 300 == summary["step"]
    assert [(t, m.message.split(" ")[0]) for t, m in rec.messages["/events"]] == [
        (3_000_000_000, "kill_agent"),
        (3_000_000_000, "agent"),
        (3_000_000_000, "stopped:"),
    ]
    assert rec.count("/tf") == 300  # the rows of steps 0 .. 299


def test_a_run_cut_short_keeps_its_whole_rows(quick, tmp_path):
    run, _ = quick
    cut = tmp_path / "cut"
    shutil.copytree(run, cut, ignore=shutil.ignore_patterns("*.mcap"))
    lines = (run / "timeseries.csv").read_text().splitlines(keepends=True)
    (cut / "timeseries.csv").write_text("".join(lines[:301]) + lines[301][:17])  # 300 rows, a torn line
    # the summary still says 2000 steps: a file cut short, refused rather than exported as the run
    with pytest.raises(
        ExportError, match=r"holds 300 whole rows, but summary\.json says the run recorded 2000"
    ):
        write_mcap(cut, tmp_path / "cut.mcap")
    summary = json.loads((cut / "summary.json").read_text())
    (cut / "summary.json").write_text(json.dumps({**summary, "step": 300, "completed": False}))
    rec = read_recording(write_mcap(cut, tmp_path / "cut.mcap"))  # a torn last line: left out
    assert rec.count("/tf") == 300
    assert run_files(rec)[0] == "".join(lines[:301])


def test_a_run_stopped_before_its_first_step(quick, tmp_path):
    run, _ = quick
    cut = tmp_path / "cut"
    shutil.copytree(run, cut, ignore=shutil.ignore_patterns("*.mcap"))
    header = (run / "timeseries.csv").read_text().splitlines(keepends=True)[0]
    (cut / "timeseries.csv").write_text(header)
    (cut / "messages.csv").write_text("step,time,source,destination,bytes,outcome,send_step\n")
    summary = json.loads((cut / "summary.json").read_text())
    summary.update(completed=False, stopped_reason="agent F1 failed during startup", events=[], step=0)
    (cut / "summary.json").write_text(json.dumps(summary))
    rec = read_recording(write_mcap(cut, tmp_path / "cut.mcap"))
    assert rec.count("/tf") == 0 and rec.count("/network/messages") == 0
    assert [(t, m.message) for t, m in rec.messages["/events"]] == [
        (0, "stopped: agent F1 failed during startup")
    ]
    assert run_files(rec) == (header, "step,time,source,destination,bytes,outcome,send_step\n")


def test_the_out_file_is_never_a_run_file(quick, tmp_path):
    run, _ = quick
    copy = tmp_path / "run"
    shutil.copytree(run, copy, ignore=shutil.ignore_patterns("*.mcap"))
    before = (copy / "timeseries.csv").read_bytes()
    with pytest.raises(ExportError, match=r"the run.s own timeseries\.csv"):
        write_mcap(copy, copy / "timeseries.csv")
    assert (copy / "timeseries.csv").read_bytes() == before


def _one_row_run(d: Path, timeseries: str) -> None:
    """``d``'s timeseries.csv replaced, its summary saying the run recorded one step."""
    (d / "timeseries.csv").write_text(timeseries)
    summary = json.loads((d / "summary.json").read_text())
    (d / "summary.json").write_text(json.dumps({**summary, "step": 1, "completed": False}))


@pytest.mark.parametrize(
    ("change", "needle"),
    [
        (lambda d: (d / "timeseries.csv").unlink(), "timeseries.csv: not found"),
        (lambda d: (d / "scenario.toml").unlink(), "scenario.toml: not found"),
        (lambda d: (d / "messages.csv").write_text("a,b\n"), "messages.csv: header"),
        (
            lambda d: (d / "messages.csv").write_text(
                "step,time,source,destination,bytes,outcome,send_step\nx,0.0,L,F1,81,sent,0\n1,0.0,L,F1,8,sent,1\n"
            ),
            "messages.csv: line 2",
        ),
        (lambda d: (d / "summary.json").write_text("{"), "summary.json: not JSON"),
        (
            lambda d: _one_row_run(d, "time,L.x\n0.0,1.0\n"),
            "columns do not match the vehicles",
        ),
    ],
)
def test_bad_run_directories_are_refused_by_name(quick, tmp_path, capsys, change, needle):
    run, _ = quick
    bad = tmp_path / "bad"
    shutil.copytree(run, bad, ignore=shutil.ignore_patterns("*.mcap"))
    change(bad)
    with pytest.raises(ExportError, match=needle.replace(".", r"\.")):
        write_mcap(bad, tmp_path / "out.mcap")
    assert main(["export", str(bad), "--format", "mcap", "--out", str(tmp_path / "o.mcap")]) == 2
    assert needle in capsys.readouterr().err
    assert not (tmp_path / "o.mcap").exists() and not list(tmp_path.glob(".o.mcap*"))


def test_export_verb_default_name_and_bad_out(quick, tmp_path, capsys):
    run, _ = quick
    copy = tmp_path / "run"
    shutil.copytree(run, copy, ignore=shutil.ignore_patterns("*.mcap"))
    assert main(["export", str(copy), "--format", "mcap"]) == 0
    assert read_recording(copy / "run.mcap").count("/tf") == 2000
    assert main(["export", str(copy), "--format", "mcap", "--out", str(tmp_path / "no" / "x.mcap")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["export", str(copy), "--format", "mcap", "--out", str(tmp_path)]) == 2
    assert "is a directory" in capsys.readouterr().err


def test_run_results_mcap_keeps_the_run_files(tmp_path):
    """`run --results mcap` writes run.mcap beside the four files, which stay those of a plain run."""
    plain, with_mcap = tmp_path / "plain", tmp_path / "mcap"
    base = ["run", str(QUICK), "--agents", "inprocess", "--no-progress"]
    assert main([*base, "--out", str(plain)]) == 0
    assert main([*base, "--out", str(with_mcap), "--results", "mcap"]) == 0
    for name in ("timeseries.csv", "messages.csv", "scenario.toml"):
        assert (plain / name).read_bytes() == (with_mcap / name).read_bytes(), name
    rec = read_recording(with_mcap / "run.mcap")
    assert run_files(rec)[0].encode() == (plain / "timeseries.csv").read_bytes()


@pytest.mark.slow
def test_case2_round_trips_exactly(tmp_path):
    """The paper's case 2 (20,000 steps, four vehicles): the recording rebuilds timeseries.csv and
    messages.csv byte for byte, and holds one pose per vehicle and step."""
    out = tmp_path / "case2"
    run_scenario(
        load_scenario(ROOT / "scenarios" / "paper" / "case2_event.toml"), agents="inprocess", out_dir=out
    )
    rec = read_recording(write_mcap(out, out / "run.mcap"))
    timeseries, messages = run_files(rec)
    assert timeseries.encode() == (out / "timeseries.csv").read_bytes()
    assert messages.encode() == (out / "messages.csv").read_bytes()
    assert rec.count("/tf") == 20000
    summary = json.loads((out / "summary.json").read_text())
    for v, entry in summary["vehicles"].items():
        assert rec.count(f"/vehicles/{v}/broadcasts") == entry["broadcasts"], v
    assert [m.message.split(" ")[0] for _, m in rec.messages["/events"]] == [
        *(e["kind"] for e in summary["events"]),
        "completed",
    ]


def layout_topics(doc: dict) -> set[tuple[str, str | None]]:
    """(topic, field) of every series, 3-D topic and log topic of a layout."""
    out: set[tuple[str, str | None]] = set()
    for key, cfg in doc["configById"].items():
        if key.startswith("Plot!"):
            for s in cfg["paths"]:
                topic, _, field = s["value"].partition(".")
                out.add((topic, field))
        elif key.startswith("3D!"):
            out |= {(t, None) for t in cfg["topics"]}
        elif key.startswith("RosOut!"):
            out.add((cfg["topicToRender"], None))
    return out


def json_schemas(path: Path) -> dict[str, dict]:
    """topic -> its JSON schema, of every channel of a recording with one."""
    from mcap.reader import make_reader

    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    out = {}
    for ch in summary.channels.values():
        schema = summary.schemas.get(ch.schema_id)
        if schema is not None and schema.encoding == "jsonschema":
            out[ch.topic] = json.loads(schema.data)
    return out


def test_the_json_schemas_are_ones_the_apps_read(quick):
    """Every JSON channel's schema passes the rule of the apps' JSON-schema reader (a channel it
    refuses is missing in the app), and each plots message holds exactly its schema's fields."""
    run, rec = quick
    schemas = json_schemas(run / "run.mcap")
    assert len(schemas) == 2 + 3 * 3  # the network's two channels, three per vehicle
    for topic, schema in schemas.items():
        assert json_schema_problems(topic, schema) == [], topic
        assert rec.encodings[topic] == "json"
    for v in ("L", "F1", "F2"):
        topic = f"/vehicles/{v}/plots"
        fields = set(schemas[topic]["properties"])
        assert {"position_error_m", "tau_u", "trigger_error", "broadcasts_per_s"} <= fields, topic
        assert all(set(m) == fields for _, m in rec.messages[topic]), topic
    # every field a message of a JSON channel carries is in its schema (the apps offer only those)
    for topic, schema in schemas.items():
        fields = set(schema["properties"])
        sent = set().union(*(set(m) for _, m in rec.messages[topic])) if rec.messages[topic] else set()
        assert sent <= fields, (topic, sent - fields)
    assert {"bytes", "trigger_error", "trigger_threshold"} <= set(
        schemas["/vehicles/F1/broadcasts"]["properties"]
    )
    assert {"sent", "delivered", "dropped_link_down"} <= set(schemas["/network/load"]["properties"])


def test_the_layout_names_only_channels_and_fields_of_a_recording(quick):
    _, rec = quick
    refs = layout_topics(layout(["L", "F1", "F2"]))
    assert {t for t, _ in refs} >= {"/scene", "/scene/leader_path", "/events", "/vehicles/F2/plots"}
    for topic, field in refs:
        assert topic in rec.messages, topic
        if field is not None:
            assert field in rec.messages[topic][-1][1], (topic, field)
    mosaic = json.dumps(layout(["L", "F1", "F2"])["layout"])
    assert all(f'"{key}"' in mosaic for key in layout(["L", "F1", "F2"])["configById"])  # every panel placed


def test_the_shipped_layout_is_the_paper_fleets(capsys, tmp_path):
    shipped = ROOT / "docs" / "foxglove" / "auv-cosim-layout.json"
    assert shipped.read_text() == layout_text(["L", "F1", "F2", "F3"])
    assert layout_main(["--vehicles", "L", "F1", "--out", str(tmp_path / "x.json")]) == 0
    assert json.loads((tmp_path / "x.json").read_text())["configById"]["3D!scene"]["followTf"] == "L/level"
    assert layout_main(["--vehicles", "L", "L"]) == 2
    assert "distinct" in capsys.readouterr().err
    assert layout_main(["--vehicles", "L", "F1", "--leader", "X"]) == 2


def test_the_figure_command_draws_from_the_recording(quick, tmp_path, capsys):
    run, _ = quick
    out = tmp_path / "fig.png"
    assert figure_main([str(run / "run.mcap"), "--at", "10", "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert figure_main([str(tmp_path / "none.mcap"), "--at", "1", "--out", str(out)]) == 2
    assert "not found" in capsys.readouterr().err
    assert figure_main([str(run / "run.mcap"), "--at", "-1", "--out", str(out)]) == 2
    assert "no message at or before" in capsys.readouterr().err


@pytest.fixture(scope="module")
def case2_recording(tmp_path_factory):
    """The paper's case 2 (the fleet of the shipped layout) cut to its first second (its events,
    all later, left out), exported."""
    from dataclasses import replace

    scenario = load_scenario(ROOT / "scenarios" / "paper" / "case2_event.toml")
    scenario = replace(scenario, simulation=replace(scenario.simulation, stop_time=1.0), events=())
    out = tmp_path_factory.mktemp("case2") / "run"
    run_scenario(scenario, agents="inprocess", out_dir=out)
    path = write_mcap(out, out / "run.mcap")
    return read_recording(path), scenario, path


def test_the_shipped_layout_and_the_case2_channels_match_both_ways(case2_recording):
    """Every topic and field the shipped layout names is a channel (field) of a case 2 recording,
    and the main panels show every vehicle's channel they are for: a renamed channel or field
    breaks this test, not the layout silently."""
    rec, scenario, path = case2_recording
    doc = json.loads((ROOT / "docs" / "foxglove" / "auv-cosim-layout.json").read_text())
    schemas = json_schemas(path)
    for topic, field in layout_topics(doc):
        assert topic in rec.messages, topic
        if field is not None:
            assert field in rec.messages[topic][-1][1], (topic, field)
            # the apps' path editor reads the fields off the schema (else it marks the path invalid)
            assert schemas[topic]["properties"][field] == {"type": "number"}, (topic, field)
    cfg = doc["configById"]
    shown = {key: {s["value"] for s in c["paths"]} for key, c in cfg.items() if key.startswith("Plot!")}
    plots = sorted(t for t in rec.messages if t.startswith("/vehicles/") and t.endswith("/plots"))
    assert len(plots) == 4  # L, F1, F2, F3
    for topic in plots:
        last = rec.messages[topic][-1][1]
        assert {"position_error_m", "tau_u", "broadcasts_per_s"} <= set(last), topic
        assert f"{topic}.position_error_m" in shown["Plot!errors"], topic
        assert f"{topic}.tau_u" in shown["Plot!commands"], topic
        assert f"{topic}.broadcasts_per_s" in shown["Plot!broadcasts"], topic
        if topic.split("/")[2] in scenario.followers:  # the event trigger (the leader's is periodic)
            assert "trigger_threshold" in last
            assert {f"{topic}.trigger_error", f"{topic}.trigger_threshold"} <= shown["Plot!trigger"], topic
    scene_topics = {t for t, s in rec.schemas.items() if s == "foxglove.SceneUpdate"}
    assert set(cfg["3D!scene"]["topics"]) == scene_topics
    frames = {tf.child_frame_id: tf for tf in rec.messages["/tf"][-1][1].transforms}
    follow = frames[cfg["3D!scene"]["followTf"]]  # at the leader, with the root's axes (z up)
    leader = rec.messages[f"/vehicles/{scenario.names[0]}/state"][-1][1]
    assert follow.parent_frame_id == "world" and follow.child_frame_id == f"{scenario.names[0]}/level"
    assert (follow.rotation.x, follow.rotation.y, follow.rotation.z, follow.rotation.w) == (0, 0, 0, 1)
    assert (follow.translation.x, follow.translation.y, follow.translation.z) == (
        leader["x"],
        -leader["y"],
        -leader["z"],
    )
    assert cfg["3D!scene"]["layers"]["grid"]["frameId"] in {
        tf.parent_frame_id for tf in rec.messages["/tf"][-1][1].transforms
    }
    log_topics = {t for t, s in rec.schemas.items() if s == "foxglove.Log"}
    assert {c["topicToRender"] for k, c in cfg.items() if k.startswith("RosOut!")} == log_topics


def doc_figure_commands() -> dict[str, list[list[str]]]:
    """Each figure docs/visualisation.md shows -> the commands of the doc's code block that writes it
    (continued lines joined, split as a shell does)."""
    import re
    import shlex

    text = (ROOT / "docs" / "visualisation.md").read_text(encoding="utf-8")
    blocks = [b.replace("\\\n", " ") for b in re.findall(r"```bash\n(.*?)```", text, flags=re.S)]
    out = {}
    for figure in re.findall(r"!\[[^\]]*\]\((figures/[^)]+)\)", text):
        block = next((b for b in blocks if f"--out docs/{figure}" in b), None)
        assert block is not None, f"docs/visualisation.md shows {figure} but no command of it writes it"
        out[figure] = [shlex.split(line) for line in block.splitlines() if line.strip()]
    return out


def png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", path
    return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")


def test_every_figure_of_the_doc_is_made_by_a_command_in_it():
    figures = doc_figure_commands()
    assert figures
    for figure, commands in figures.items():
        assert (ROOT / "docs" / figure).is_file(), figure
        assert all(c[0] in ("auv-cosim", "python") for c in commands), commands
        assert any(c[:3] == ["python", "-m", "orchestrator.analysis.mcap_figure"] for c in commands)


@pytest.mark.slow
def test_the_doc_figure_commands_still_make_the_figures(tmp_path):
    """The doc's commands as written (the run directory and the figure in a temporary directory, no
    progress bar): they succeed and draw a picture of the shipped one's size."""
    for figure, commands in doc_figure_commands().items():
        out = tmp_path / Path(figure).name
        for argv in commands:
            argv = [str(tmp_path / a) if a.startswith("runs/") else a for a in argv]
            argv = [str(out) if a == f"docs/{figure}" else a for a in argv]
            if argv[0] == "auv-cosim":
                assert main([*argv[1:], "--no-progress"]) == 0, argv
            else:
                assert figure_main(argv[3:]) == 0, argv
        assert png_size(out) == png_size(ROOT / "docs" / figure)
