"""`auv-cosim run --live`: the Foxglove SDK's WebSocket server streaming a run while it runs.

Real clients speak the Foxglove WebSocket protocol to a real run (`websockets`, the subprotocol the
SDK serves): they wait for the channels to be advertised, subscribe, and get the poses and scenes in
order and equal to what the run records. A client that stops reading or vanishes changes neither the
run's completion nor its bytes. The barrier is the protocol itself: the run waits (``--live-wait``)
until a client has subscribed; every wait has a timeout."""

from __future__ import annotations

import asyncio
import base64
import csv
import json
import re
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from orchestrator.cli import main
from orchestrator.runtime.foxglove_stream import FoxgloveStream, nanoseconds
from orchestrator.runtime.live import LiveError, LiveView
from orchestrator.runtime.master import run_scenario
from orchestrator.runtime.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
QUICK = ROOT / "scenarios" / "examples" / "quick_formation.toml"
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
MESSAGE_DATA = 1  # binary opcode: subscription id (uint32 LE), log time (uint64 LE), payload
TIMEOUT_S = 120


@pytest.fixture(scope="module")
def baseline(tmp_path_factory) -> Path:
    """The quick formation without a live view (in process: the same bytes as agent processes)."""
    out = tmp_path_factory.mktemp("baseline") / "run"
    run_scenario(load_scenario(QUICK), agents="inprocess", out_dir=out)
    return out


def same_files(a: Path, b: Path) -> None:
    for name in ("timeseries.csv", "messages.csv"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name


def exported_stream(run: Path):
    """The stream an MCAP export of the run directory feeds, step by step (on a context with no
    sink: nothing is written)."""
    import foxglove

    from orchestrator.runtime.mcap_export import _feed, _layout, _summary
    from orchestrator.runtime.runfiles import MESSAGES, TIMESERIES, read_messages, read_timeseries

    columns, values = read_timeseries(run / TIMESERIES)
    layout, _ = _layout(run, columns)
    stream = FoxgloveStream(foxglove.Context(), layout)
    _feed(stream, layout, values, read_messages(run / MESSAGES), _summary(run))
    return stream


def state_of(stream) -> dict:
    """What a client that subscribes later is shown from: totals, links, broadcasts, the path."""
    return {
        "outcomes": dict(stream.outcomes),
        "in_flight": dict(stream.in_flight),
        "up": dict(stream.up),
        "failed": set(stream.failed),
        "recent": {n: list(q) for n, q in stream.recent.items()},
        "path": list(stream.path),
        "last": stream.last,
    }


def test_no_client_changes_nothing_and_nothing_is_sent(baseline, tmp_path):
    """No client: the same files, nothing sent, the worker never woken during the run, and the
    state a client is shown from (read from the run's memory at its end) equal to an export's, fed
    step by step."""
    live = LiveView(port=0)
    try:
        run_scenario(load_scenario(QUICK), agents="inprocess", out_dir=tmp_path / "run", observers=[live])
    finally:
        live.close()
    same_files(baseline, tmp_path / "run")
    assert state_of(live.stream) == state_of(exported_stream(tmp_path / "run"))
    assert live.wakes == 2  # the worker's first turn and the run's end: no polling without a client
    assert live.stats() == {
        "published": 0,
        "idle": 2000,
        "skipped": 0,
        "dropped": 0,
        "outbox_full": 0,
        "clients_behind": [],
    }


def test_a_taken_port_is_refused_before_the_run(tmp_path, capsys):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(LiveError, match=f"--live {port}"):
            LiveView(port=port)
        assert main(["run", str(QUICK), "--out", str(tmp_path / "r"), "--live", str(port)]) == 2
    assert "the Foxglove server did not start" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--live", "70000"], "PORT must be a TCP port 0-65535"),
        (["--live", "x"], "PORT must be a TCP port"),
        (["--live-wait", "5"], "only for --live"),
        (["--live", "0", "--live-wait", "-1"], "--live-wait -1.0: valid"),
        (["--live-backlog", "5000"], "only for --live"),
        (["--live-linger", "5"], "only for --live"),
        (["--live", "0", "--live-backlog", "0"], "--live-backlog 0: valid: an integer >= 1"),
        (["--live", "0", "--live-linger", "nan"], "--live-linger nan: valid"),
        (
            ["--live", "0", "--live-wait", "1e10"],
            "--live-wait 10000000000.0: valid: a number of seconds in [0, 86400]",
        ),
        (["--live", "0", "--live-linger", "1e10"], "--live-linger 10000000000.0: valid"),
    ],
)
def test_bad_live_options(argv, needle, tmp_path, capsys):
    code = None
    try:
        code = main(["run", str(QUICK), "--out", str(tmp_path / "r"), *argv])
    except SystemExit as exc:  # argparse refuses a bad type with exit 2
        code = exc.code
    assert code == 2
    assert needle in capsys.readouterr().err


# --------------------------------------------------------------------------- real clients


def start_run(out: Path, *extra: str, scenario: Path = QUICK) -> tuple[subprocess.Popen, str, Path]:
    """`auv-cosim run --live 0` in a process of its own; returns it, the server's URL (read from its
    stderr, which goes to a file) and that file."""
    err = out.parent / f"{out.name}.stderr"
    cmd = [sys.executable, "-m", "orchestrator.cli", "run", str(scenario), "--out", str(out), "--no-progress"]
    cmd += ["--live", "0", "--live-wait", "60", *extra]
    with err.open("wb") as f:
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=f, cwd=ROOT)
    end = time.monotonic() + TIMEOUT_S
    while time.monotonic() < end:
        found = re.search(r"live: Foxglove WebSocket server at (ws://\S+)", err.read_text(errors="replace"))
        if found:
            return proc, found.group(1), err
        if proc.poll() is not None:
            break
        time.sleep(0.05)
    proc.kill()
    proc.wait()
    raise AssertionError(f"no server URL from the run: {err.read_text(errors='replace')}")


def protobuf_class(channel: dict):
    """The message class of an advertised protobuf channel, from its schema (a FileDescriptorSet)."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel["schema"]))
    pool = descriptor_pool.DescriptorPool()
    for fd in fds.file:
        pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(channel["schemaName"]))


async def subscribe(url: str, topics: list[str]):
    """Connect, wait for the topics to be advertised, subscribe (subscription id i + 1 for topic i)."""
    import websockets

    ws = await websockets.connect(url, subprotocols=SUBPROTOCOLS, proxy=None, max_size=None)
    channels: dict[str, dict] = {}
    while not set(topics) <= set(channels):
        msg = await asyncio.wait_for(ws.recv(), TIMEOUT_S)
        if isinstance(msg, str):
            m = json.loads(msg)
            if m["op"] == "advertise":
                channels.update({c["topic"]: c for c in m["channels"]})
    subs = [{"id": i + 1, "channelId": channels[t]["id"]} for i, t in enumerate(topics)]
    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
    return ws, channels


# a run streamed to a client that reads everything: a backlog larger than the quick formation's
# messages (2,000 steps, a few topics), so the SDK neither drops nor disconnects a client that a
# loaded machine slows down, and a linger the client ends (it leaves on the run's end)
WHOLE_RUN = ["--live-backlog", "100000", "--live-linger", str(TIMEOUT_S)]


async def read_all(url: str, topics: list[str]) -> tuple[dict[str, list[tuple[int, bytes]]], dict]:
    """Everything sent on the topics (one of them /events) up to the run's end (its last /events
    entry, from the run, not a scenario event), then leave."""
    ws, channels = await subscribe(url, topics)
    log_class = protobuf_class(channels["/events"])

    def the_end(topic: str, payload: bytes) -> bool:
        return topic == "/events" and log_class.FromString(payload).name == "run"

    got = await read_until_closed(ws, topics, until=the_end)
    await ws.close()
    return got, channels


async def read_until_closed(ws, topics: list[str], got: dict | None = None, seen=None, until=None) -> dict:
    """Every message on the topics (subscription i + 1 for topic i) until the connection closes
    (or ``until(topic, payload)`` holds for one), appended to ``got`` as it comes;
    ``seen(topic, log_time)`` after each. A status message from the server (it disconnects a client
    that is too far behind with one) fails the read."""
    import websockets

    got = {t: [] for t in topics} if got is None else got
    try:
        while True:
            msg = await asyncio.wait_for(ws.recv(), TIMEOUT_S)
            if isinstance(msg, str):
                m = json.loads(msg)
                assert m.get("op") != "status" or m.get("level", 0) < 2, f"the server says: {m}"
            elif msg[0] == MESSAGE_DATA:
                sub, log_time = struct.unpack_from("<IQ", msg, 1)
                topic, payload = topics[sub - 1], msg[13:]
                got[topic].append((log_time, payload))
                if seen is not None:
                    seen(topic, log_time)
                if until is not None and until(topic, payload):
                    break
    except websockets.ConnectionClosed:
        pass
    return got


def rows(run: Path) -> dict[int, dict[str, float]]:
    with (run / "timeseries.csv").open(newline="") as f:
        return {round(float(r["time"]) * 1e9): {k: float(v) for k, v in r.items()} for r in csv.DictReader(f)}


class Client:
    """A real client in a thread of its own (its own event loop): connects, subscribes to the
    topics and reads until the server closes the connection or it leaves."""

    def __init__(self, url: str, topics: list[str]):
        self.url, self.topics = url, topics
        self.subscribed = threading.Event()
        self.ended = threading.Event()  # it got the run's end (the last /events entry)
        self.got: dict[str, list[tuple[int, bytes]]] = {t: [] for t in topics}
        self.channels: dict = {}
        self.thread = threading.Thread(target=lambda: asyncio.run(self._main()), daemon=True)
        self.thread.start()

    async def _main(self) -> None:
        self.loop = asyncio.get_running_loop()
        self.ws, self.channels = await subscribe(self.url, self.topics)
        self.subscribed.set()
        await read_until_closed(self.ws, self.topics, self.got, self._seen)

    def _seen(self, topic: str, log_time: int) -> None:
        if topic == "/events" and log_time == nanoseconds(1999 * 0.01):  # the quick formation's last step
            self.ended.set()

    def leave(self) -> None:
        assert self.subscribed.wait(TIMEOUT_S)
        asyncio.run_coroutine_threadsafe(self.ws.close(), self.loop).result(TIMEOUT_S)
        self.thread.join(TIMEOUT_S)


class Clients:
    """An observer ahead of the live view: at the steps of ``script`` a real client joins (the loop
    waits at that step until the live view has seen its subscription) or the last one leaves (the
    loop waits until the live view has seen that no client is left); the barriers are the SDK
    listener's notices, no sleep."""

    def __init__(self, live: LiveView, topics: list[str], script: dict[int, str]):
        self.live, self.topics, self.script = live, topics, script
        self.clients: list[Client] = []

    def start(self, *args, **kwargs) -> None:
        pass

    def finish(self, summary) -> None:
        pass

    def __call__(self, k, *step) -> None:
        action = self.script.get(k)
        if action == "join":
            self.clients.append(Client(self.live.url, self.topics))
            channels = [c for c in self.live.stream.channels() if c.topic() in self.topics]
            # every topic subscribed (the SDK adds the sinks one by one)
            assert self.live.wait_until(lambda: all(c.has_sinks() for c in channels), TIMEOUT_S)
            assert self.live.wait_for_client(TIMEOUT_S)
        elif action == "leave":
            self.clients[-1].leave()
            assert self.live.wait_until(lambda: not self.live.want, TIMEOUT_S)


def expected_by_step(run: Path, h: float) -> tuple[dict, dict, dict]:
    """From messages.csv, after each step j: the copies by outcome so far, the copies in flight per
    link (sent, not yet delivered or dropped) and F1's broadcasts per second."""
    from orchestrator.runtime.runfiles import MESSAGES, read_messages

    records = read_messages(run / MESSAGES)
    window = round(1.0 / h)
    outcomes: dict[str, int] = {"sent": 0, "delivered": 0}
    flight: dict[frozenset, int] = {}
    casts: list[int] = []
    by_step_outcomes, by_step_flight, by_step_rate = {}, {}, {}
    i = 0
    for j in range(round(20.0 / h)):
        while i < len(records) and records[i].step <= j:
            r = records[i]
            outcomes[r.outcome] = outcomes.get(r.outcome, 0) + 1
            key = frozenset((r.source, r.destination))
            flight[key] = flight.get(key, 0) + (1 if r.outcome == "sent" else -1)
            if r.outcome == "sent" and r.source == "F1" and r.send_step == j and casts[-1:] != [j]:
                casts.append(j)
            i += 1
        by_step_outcomes[j] = dict(outcomes)
        by_step_flight[j] = dict(flight)
        by_step_rate[j] = len([s for s in casts if s > j - window]) / (window * h)
    return by_step_outcomes, by_step_flight, by_step_rate


def run_with_clients(scenario: Path, run: Path, topics: list[str], script: dict[int, str]):
    """The scenario in process with a live view and the clients of ``script``; the live view (its
    server stopped) and the clients (their threads ended). The clients read in this process beside
    the run: a backlog larger than the run's messages (``WHOLE_RUN``)."""
    live = LiveView(port=0, backlog=100_000)
    clients = Clients(live, topics, script)
    try:
        run_scenario(load_scenario(scenario), agents="inprocess", out_dir=run, observers=[clients, live])
        # the server drops what a client has not read when it stops: the client still connected
        # and reading /events reads up to the run's end first
        watching = [c for c in clients.clients[-1:] if "/events" in c.topics and c.thread.is_alive()]
        assert all(c.ended.wait(TIMEOUT_S) for c in watching)
    finally:
        live.close()
        for c in clients.clients:
            c.thread.join(TIMEOUT_S)
    return live, clients.clients


def check_loads(loads: list[tuple[int, bytes]], outcomes: dict, flight: dict, h: float) -> None:
    """Each /network/load message against messages.csv at its step: copies by outcome, in flight."""
    for log_time, payload in loads:
        j = round(log_time * 1e-9 / h)
        msg = json.loads(payload)
        assert msg["in_flight"] == sum(flight[j].values()), j
        fields = {c: v for c, v in msg.items() if c not in ("t", "in_flight")}  # the model's, 0s too
        assert {c: v for c, v in fields.items() if v or c in ("sent", "delivered")} == outcomes[j], j


JOINS = [  # (id, script, marks): the quick suite keeps a mid-run join, a rejoin and the end
    ("first-steps", {1: "join"}, [pytest.mark.slow]),
    ("mid-run-link-cut", {1000: "join"}, []),
    ("late", {1990: "join"}, [pytest.mark.slow]),
    ("end", {1999: "join"}, []),
    ("leaves-and-another-joins", {500: "join", 700: "leave", 1500: "join"}, []),
]


@pytest.mark.parametrize("script", [pytest.param(s, id=i, marks=m) for i, s, m in JOINS])
def test_a_client_that_joins_later_is_shown_the_exact_state(baseline, tmp_path, script):
    """Clients subscribe (and one leaves) at the steps of ``script`` (of 2000; the link F1-F2 is
    down over steps 800-1199): at a join the live view takes the state from the run's memory and
    publishes from the next step. Every load, F1 plot, scene link and leader path a client gets
    equals what messages.csv and timeseries.csv give at that step; the last client gets the
    scenario events nobody was shown and the run's end; the live view's state at the end equals an
    export's."""
    topics = ["/network/load", "/vehicles/F1/plots", "/scene", "/scene/leader_path", "/events"]
    run = tmp_path / "run"
    live, clients = run_with_clients(QUICK, run, topics, script)
    same_files(baseline, run)
    assert state_of(live.stream) == state_of(exported_stream(run))
    steps = sorted(script)
    spans = [
        (a, b if b is not None else 2000)
        for a, b in zip(steps, [*steps[1:], None], strict=True)
        if script[a] == "join"
    ]
    watched = sum(b - a - 1 for a, b in spans)  # the steps after each join until a leave or the end
    stats = live.stats()
    sent_or_skipped = stats["published"] + stats["skipped"]
    assert stats["dropped"] == 0 and sent_or_skipped + stats["idle"] == 2000
    if "leave" in script.values():  # steps still queued when the client left are taken as idle
        assert 0 < sent_or_skipped <= watched
    else:  # idle: the steps before the join (the join's own step is read from the run's memory)
        assert sent_or_skipped == watched
    h = 0.01
    outcomes, flight, rate = expected_by_step(run, h)
    recorded = rows(baseline)
    times = sorted(recorded)
    # the SDK drops a client's oldest messages when it reads too slowly, and what it still holds
    # for a client that leaves: a client gets at most what was published while it watched
    received = sum(len(c.got["/network/load"]) for c in clients)
    assert received <= stats["published"]
    for client, (at, until) in zip(clients, spans, strict=True):
        got = client.got
        loads = got["/network/load"]
        assert loads or at == 1999
        for log_time, _ in loads:
            assert nanoseconds(at * h) < log_time < nanoseconds(until * h)
        if stats["skipped"] == 0 and received == stats["published"] and loads:
            assert loads[0][0] == nanoseconds((at + 1) * h)  # from the step after the join
        check_loads(loads, outcomes, flight, h)
        for log_time, payload in got["/vehicles/F1/plots"]:
            j = round(log_time * 1e-9 / h)
            assert json.loads(payload)["broadcasts_per_s"] == rate[j], j
        scene_class = protobuf_class(client.channels["/scene"])
        for log_time, payload in got["/scene"]:
            j = round(log_time * 1e-9 / h)
            entities = scene_class.FromString(payload).entities
            links = {e.id: e.metadata[0].value for e in entities if e.id.startswith("link/")}
            for a, b in (("F1", "F2"), ("L", "F1")):
                in_flight = flight[j].get(frozenset((a, b)), 0)
                down = b == "F2" and 800 <= j < 1200
                assert links[f"link/{a}-{b}"] == ("down" if down else "in_flight" if in_flight else "up"), j
        path_class = protobuf_class(client.channels["/scene/leader_path"])
        paths = got["/scene/leader_path"]
        for log_time, payload in paths:
            (entity,) = path_class.FromString(payload).entities
            points = [(p.x, p.y, p.z) for p in entity.lines[0].points]
            want = [(recorded[t]["L.ref_x"], recorded[t]["L.ref_y"], recorded[t]["L.ref_z"]) for t in times]
            assert points == want[: times.index(log_time) + 1], log_time
        log_class = protobuf_class(client.channels["/events"])
        texts = [log_class.FromString(p).message for _, p in got["/events"]]
        if until == 2000:  # the last client: the last path at the run's end, the events nobody was shown
            assert paths and paths[-1][0] == times[-1]
            assert texts == [
                'link_down {"between": ["F1", "F2"]}',
                'link_up {"between": ["F1", "F2"]}',
                "completed",
            ]
        else:  # it left before the link cut
            assert texts == []


NETWORKS = [  # the quick formation's [network] replaced: every model's outcomes in messages.csv
    ("acoustic", 'model = "acoustic"\nloss = 0.05\n', [pytest.mark.slow]),  # busy modems, losses
    ("shared_acoustic", 'model = "shared_acoustic"\nloss = 0.05\n', []),  # replaced queues, ...
]


@pytest.mark.parametrize("network", [pytest.param(n, id=i, marks=m) for i, n, m in NETWORKS])
def test_a_joining_client_is_shown_the_exact_state_on_every_network_model(tmp_path, network):
    """The state read from the network's counts (each model's outcomes, its modems' queues) at a
    join mid-run and at the end equals what messages.csv gives at that step."""
    text = QUICK.read_text(encoding="utf-8").replace("delay_steps = 1\nloss = 0.0\n", network)
    assert network in text
    path = tmp_path / "quick.toml"
    path.write_text(text, encoding="utf-8")
    run = tmp_path / "run"
    live, (client,) = run_with_clients(path, run, ["/network/load"], {1000: "join"})
    assert state_of(live.stream) == state_of(exported_stream(run))
    outcomes, flight, _ = expected_by_step(run, 0.01)
    assert len(outcomes[1999]) > 3  # more outcomes than sent, delivered and one drop
    assert client.got["/network/load"]
    check_loads(client.got["/network/load"], outcomes, flight, 0.01)


@pytest.mark.multiprocess
@pytest.mark.timeout(300)
def test_a_client_gets_poses_and_scenes_in_order_from_agent_processes(baseline, tmp_path):
    out = tmp_path / "live"
    proc, url, err = start_run(out, "--agents", "processes", *WHOLE_RUN)
    try:
        topics = ["/tf", "/scene", "/events", "/vehicles/F1/state"]
        got, channels = asyncio.run(asyncio.wait_for(read_all(url, topics), TIMEOUT_S * 2))
        assert proc.wait(timeout=TIMEOUT_S) == 0, err.read_text()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    same_files(baseline, out)
    stats = re.search(
        r"live: steps (\d+) published, (\d+) idle, (\d+) skipped, (\d+) dropped", err.read_text()
    )
    published, idle, skipped, dropped = map(int, stats.groups())
    assert published + skipped + idle + dropped == 2000 and idle == 0 and published > 0
    recorded = rows(baseline)
    tf_class, scene_class, log_class = (protobuf_class(channels[t]) for t in ("/tf", "/scene", "/events"))
    for topic in ("/tf", "/scene", "/vehicles/F1/state"):
        times = [t for t, _ in got[topic]]
        assert times and times == sorted(set(times)), topic  # in order, each step once
        assert len(times) <= published and set(times) <= set(recorded)
    assert got["/tf"][0][0] == 0  # subscribed before the first step (--live-wait)
    for log_time, payload in got["/tf"]:
        row = recorded[log_time]
        frames = {tf.child_frame_id: tf for tf in tf_class.FromString(payload).transforms}
        for v in ("L", "F1", "F2"):
            p = frames[v].translation
            assert (p.x, p.y, p.z) == (row[f"{v}.x"], row[f"{v}.y"], row[f"{v}.z"])
    for log_time, payload in got["/scene"][:50]:
        ids = {e.id for e in scene_class.FromString(payload).entities}
        assert {"vehicle/L", "vehicle/F1", "slot/F1", "link/F1-F2"} <= ids, log_time
    for log_time, payload in got["/vehicles/F1/state"][::100]:
        assert json.loads(payload)["x"] == recorded[log_time]["F1.x"]
    texts = [log_class.FromString(p).message for _, p in got["/events"]]
    assert texts == ['link_down {"between": ["F1", "F2"]}', 'link_up {"between": ["F1", "F2"]}', "completed"]


@pytest.mark.multiprocess
@pytest.mark.timeout(300)
def test_a_client_gets_the_run_of_agents_started_by_hand(baseline, tmp_path):
    """--agents external: the fleet in one `auv-cosim agent` process started as a user starts it
    (before the router, waiting for it); the client reads the run as with agent processes."""
    from orchestrator.hosting.session import free_tcp_port

    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    exe = Path(sys.executable).parent / "auv-cosim"
    agent_log = tmp_path / "agent.log"
    argv = [str(exe), "agent", "--vehicle", "L", "--vehicle", "F1", "--vehicle", "F2"]
    with agent_log.open("wb") as f:
        agent = subprocess.Popen(
            [*argv, "--connect", endpoint, "--wait", "120", "--insecure"],
            stdin=subprocess.DEVNULL,
            stdout=f,
            stderr=f,
            cwd=ROOT,
        )
    out = tmp_path / "live"
    proc = None
    try:
        proc, url, err = start_run(
            out, "--agents", "external", "--endpoint", endpoint, "--insecure", *WHOLE_RUN
        )
        got, channels = asyncio.run(asyncio.wait_for(read_all(url, ["/tf", "/events"]), TIMEOUT_S * 2))
        assert proc.wait(timeout=TIMEOUT_S) == 0, err.read_text()
        assert agent.wait(timeout=60) == 0, agent_log.read_text()  # STOP at the run's end
    finally:
        for p in (proc, agent):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait()
    same_files(baseline, out)
    recorded = rows(baseline)
    tf_class, log_class = (protobuf_class(channels[t]) for t in ("/tf", "/events"))
    times = [t for t, _ in got["/tf"]]
    assert times and times[0] == 0 and times == sorted(set(times)) and set(times) <= set(recorded)
    for log_time, payload in got["/tf"][::50]:
        frames = {tf.child_frame_id: tf.translation for tf in tf_class.FromString(payload).transforms}
        row = recorded[log_time]
        assert all(
            (frames[v].x, frames[v].y, frames[v].z) == (row[f"{v}.x"], row[f"{v}.y"], row[f"{v}.z"])
            for v in ("L", "F1", "F2")
        )
    texts = [log_class.FromString(p).message for _, p in got["/events"]]
    assert texts == ['link_down {"between": ["F1", "F2"]}', 'link_up {"between": ["F1", "F2"]}', "completed"]


async def stall_and_vanish(url: str, proc: subprocess.Popen) -> tuple[int, str]:
    """One client subscribes to every channel and never reads; another reads a little and drops its
    connection without a close handshake. The first stays connected until the run has ended; the
    run's exit code and the address of the client that never read."""
    topics = ["/tf", "/scene", "/scene/leader_path", "/events", "/network/messages", "/network/load"]
    topics += [f"/vehicles/{v}/{k}" for v in ("L", "F1", "F2") for k in ("state", "plots", "broadcasts")]
    stalled, _ = await subscribe(url, topics)
    host, port = stalled.transport.get_extra_info("sockname")[:2]
    vanishing, _ = await subscribe(url, ["/tf", "/scene"])
    for _ in range(20):
        await asyncio.wait_for(vanishing.recv(), TIMEOUT_S)
    vanishing.transport.abort()
    code = await asyncio.to_thread(proc.wait, TIMEOUT_S)
    stalled.transport.abort()
    return code, f"{host}:{port}"


@pytest.mark.multiprocess
@pytest.mark.timeout(300)
@pytest.mark.parametrize("paced", [False, True], ids=["unpaced", "paced"])
def test_a_client_that_stops_reading_or_vanishes_changes_nothing(baseline, tmp_path, paced):
    """The run completes with the same bytes; the SDK's drops for the client that never reads are
    reported (its outbox-full notice names the client)."""
    out = tmp_path / "live"
    extra = ["--agents", "processes", *(["--realtime", "8"] if paced else [])]
    proc, url, err = start_run(out, *extra)
    try:
        code, stalled = asyncio.run(asyncio.wait_for(stall_and_vanish(url, proc), TIMEOUT_S * 2))
        assert code == 0, err.read_text()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    same_files(baseline, out)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] and ("realtime" in summary) == paced
    text = err.read_text()
    assert re.search(r"live: steps \d+ published", text)
    # the SDK's server dropped the oldest messages of the client that never read: its notice, counted
    assert re.search(rf"dropped queued messages of \d client\(s\) that did not read \([^)]*{stalled}", text)


def test_a_client_offering_only_the_old_subprotocol_name_is_told_why(caplog):
    """The SDK's server speaks foxglove.sdk.v1 only: a client that offers only foxglove.websocket.v1
    is refused at the handshake (HTTP 400), and the live view says once which clients connect; a
    client offering foxglove.sdk.v1 connects."""
    import websockets

    live = LiveView(port=0)
    url = f"ws://127.0.0.1:{live.port}"

    async def attempt(protocols: list[str]) -> str:
        try:
            async with websockets.connect(url, subprotocols=protocols, proxy=None) as ws:
                return ws.subprotocol
        except websockets.exceptions.InvalidStatus as exc:
            return f"refused {exc.response.status_code}"

    try:
        with caplog.at_level("WARNING", logger="orchestrator"):
            assert asyncio.run(attempt(["foxglove.websocket.v1"])) == "refused 400"
            assert asyncio.run(attempt(["foxglove.websocket.v1"])) == "refused 400"
            assert asyncio.run(attempt(["foxglove.sdk.v1"])) == "foxglove.sdk.v1"
            deadline = time.monotonic() + 10  # the SDK logs from its own thread
            while live.hint.said is False and time.monotonic() < deadline:
                time.sleep(0.01)
    finally:
        live.close()
    hints = [
        r for r in caplog.records if "This server speaks the subprotocol foxglove.sdk.v1" in r.getMessage()
    ]
    assert len(hints) == 1, [r.getMessage() for r in caplog.records]


def test_a_run_stopped_inside_a_step_shows_that_step_s_events_and_messages(tmp_path):
    """kill_agent F1 at 5 s under the stop policy: the run ends inside step 500 (no row). A client
    there from the start is shown what the recording holds: the kill, the failure and the end at
    5 s, and every message record of messages.csv, the stop step's too."""
    from orchestrator.runtime.runfiles import MESSAGES, read_messages

    kill = '[[events]]\ntime = 5.0\nkind = "kill_agent"\nvehicle = "F1"\n\n[failure]'
    text = QUICK.read_text()
    assert text.count("[failure]") == 1 and 'policy = "stop"' in text
    src = tmp_path / "stop.toml"
    src.write_text(text.replace("[failure]", kill))
    run = tmp_path / "run"
    live = LiveView(port=0, backlog=100_000)
    clients = Clients(live, ["/events", "/network/messages"], {1: "join"})
    try:
        result = run_scenario(load_scenario(src), agents="inprocess", out_dir=run, observers=[clients, live])
    finally:
        live.close()
        for c in clients.clients:
            c.thread.join(TIMEOUT_S)
    assert not result.completed and result.step == 500
    (client,) = clients.clients
    log_class = protobuf_class(client.channels["/events"])
    at_stop = [log_class.FromString(p) for t, p in client.got["/events"] if t == nanoseconds(5.0)]
    assert [e.name for e in at_stop] == ["scenario", "failure", "run"], at_stop
    # the stop step's messages are the recording's (a step the worker fell behind on is not sent:
    # the others need not all be there)
    from orchestrator.runtime.mcap_export import read_recording, write_mcap

    recorded = read_recording(write_mcap(run, tmp_path / "run.mcap")).messages["/network/messages"]
    stop = nanoseconds(5.0)
    shown = [json.loads(p) for t, p in client.got["/network/messages"] if t == stop]
    assert shown and len(shown) == len([m for t, m in recorded if t == stop])
    assert len(shown) == len([r for r in read_messages(run / MESSAGES) if r.step == 500])


FROZEN_CLIENT = """
import asyncio, sys
from tests.test_live import read_until_closed, subscribe
async def main():
    topics = ["/tf", "/scene", "/network/messages", "/events"]
    ws, _ = await subscribe(sys.argv[1], topics)
    print("SUBSCRIBED", flush=True)
    await read_until_closed(ws, topics)
asyncio.run(main())
"""


@pytest.mark.multiprocess
@pytest.mark.timeout(300)
def test_a_frozen_viewer_does_not_keep_the_run_from_exiting(tmp_path):
    """A viewer that subscribes and then stops reading without closing (suspended: SIGSTOP) fills
    its socket; the SDK's stop waits for it to drain. The run still ends on its own, with its files,
    within the linger and the bounded wait for the server (it hung until the viewer was killed)."""
    import os
    import signal

    out = tmp_path / "live"
    fleet = ROOT / "scenarios" / "scale" / "fleet32.toml"  # 32 vehicles: more than the socket buffers hold
    proc, url, err = start_run(out, "--agents", "inprocess", "--live-backlog", "100000", scenario=fleet)
    viewer = subprocess.Popen(
        [sys.executable, "-c", FROZEN_CLIENT, url], stdout=subprocess.PIPE, text=True, cwd=ROOT
    )
    try:
        assert viewer.stdout.readline().strip() == "SUBSCRIBED"  # the barrier: its subscription sent
        os.kill(viewer.pid, signal.SIGSTOP)
        assert proc.wait(timeout=TIMEOUT_S * 2) == 0, err.read_text()
        assert json.loads((out / "summary.json").read_text())["completed"]
    finally:
        for p in (proc, viewer):
            if p.poll() is None:
                p.kill()
                p.wait()


def test_an_ipv6_live_host_gives_a_url_a_client_can_open():
    """--live-host ::1: the URL brackets the address (ws://[::1]:PORT, RFC 3986); a client opens it."""
    import socket

    try:
        socket.create_server(("::1", 0), family=socket.AF_INET6).close()
    except OSError as exc:
        pytest.skip(f"no IPv6 loopback here: {exc}")
    live = LiveView(port=0, host="::1")
    try:
        assert live.url == f"ws://[::1]:{live.port}"
        assert asyncio.run(asyncio.wait_for(_first_op(live.url), TIMEOUT_S)) == "serverInfo"
    finally:
        live.close()


async def _first_op(url: str) -> str:
    """The op of the first message the server sends a client that connects to ``url``."""
    import websockets

    async with websockets.connect(url, subprotocols=SUBPROTOCOLS, proxy=None) as ws:
        return json.loads(await ws.recv())["op"]
