"""Runtime benchmark: the Zenoh lock-step floor, the process host, and case 2 in both hosting modes.

Run from the project root:

    .venv/bin/python benchmarks/bench_runtime.py                 # everything (case 2 takes minutes)
    .venv/bin/python benchmarks/bench_runtime.py --skip-case2    # transport only (seconds)
    .venv/bin/python benchmarks/bench_runtime.py --zenoh-defaults  # the untuned settings, for comparison
    .venv/bin/python benchmarks/bench_runtime.py --wait-paths --steps 1500 --repeat 4  # how a reply wakes

Measured in one run, on the same machine state:

1. ``floor``: a bare 1 orchestrator + 4 process lock-step ping-pong over Zenoh pub/sub (peer mode,
   loopback, BLOCK, RELIABLE), payloads the size of a StepRequest / StepReply, the runtime's threads
   and hand-offs (``ZENOH_RUNTIME``s, replies sent in Zenoh's receiving thread, the main thread woken
   once per step). Steps/s and the round trip of one step (all four replies in). ``floor_one_put``:
   the same with one put per step on a wildcard key that all agents match (a combined frame).
2. ``process-host (null agent)``: the same with orchestrator/hosting/zenoh_hosts.ProcessHost, the real codec
   and agent runtime, and an agent that does nothing: the transport's own cost.
3. ``case 2``: the paper's case 2 (4 vehicles, 200 s, h = 0.01 s) through the master, with
   ``--agents processes`` and ``--agents inprocess``; speed against real time. The targets
   (docs/multi-host.md): processes within 1.5x of (floor + agents' compute) and >= 20x real time,
   in-process >= 40x real time.
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import re
import statistics
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from agents.messages import Command, Measurement, ReferenceMessage, StepRequest
from orchestrator.hosting.session import (
    ORCHESTRATOR_RUNTIME,
    ZENOH_RUNTIME_ENV,
    agent_environ,
    free_tcp_port,
    session_config,
    use_zenoh_runtime,
)
from orchestrator.hosting.wire import (
    GROUP_STEP,
    decode_step_group,
    decode_step_request,
    encode_group,
    encode_reply_group,
    encode_step_request,
)

ROOT = Path(__file__).resolve().parent.parent
REQUEST_BYTES = struct.calcsize("<BBqd10dHI") + 2 * (2 + 90)  # header + two inbox messages
REPLY_BYTES = struct.calcsize("<BBq3dHH") + 8 * 12 + 2 + 90  # header + 12 diagnostics + one outbox


# ---------------------------------------------------------------------------------------------
# 1. The bare floor


# Zenoh settings tried for the step round trip (``--zenoh-options``): name -> (config keys set on both
# sides, JSON5 values; the link: "tcp" on loopback or "unixsock" for a Unix domain socket)
ZENOH_OPTIONS: dict[str, tuple[dict[str, str], str]] = {
    "tcp (as shipped)": ({}, "tcp"),
    "tcp, QoS off": ({"transport/unicast/qos/enabled": "false"}, "tcp"),
    "tcp, low-latency transport": (
        {"transport/unicast/lowlatency": "true", "transport/unicast/qos/enabled": "false"},
        "tcp",
    ),
    "tcp, shared memory on": ({"transport/shared_memory/enabled": "true"}, "tcp"),
    "unixsock": ({}, "unixsock"),
    "unixsock, low-latency transport": (
        {"transport/unicast/lowlatency": "true", "transport/unicast/qos/enabled": "false"},
        "unixsock",
    ),
}


def _apply_settings(conf, settings: dict[str, str]):
    for key, value in settings.items():
        conf.insert_json5(key, value)
    return conf


def _endpoint(link: str, tmp: str) -> str:
    if link == "tcp":
        return f"tcp/127.0.0.1:{free_tcp_port()}"
    if link == "unixsock":
        return f"unixsock-stream/{tmp}/floor.sock"
    raise ValueError(f"link {link!r} is not valid (valid: tcp, unixsock)")


def echo_main(
    name: str, endpoint: str, prefix: str, indirect: bool = False, settings: dict[str, str] | None = None
) -> int:
    """The bare agent: reply REPLY_BYTES to every request, until the orchestrator's token goes.

    Like the agent runtime: the reply is published right in Zenoh's receiving worker
    (``indirect=False``; ``indirect``: in a Python thread of zenoh-python's, as with
    ``step_in_receiver=False``), with the agents' ``ZENOH_RUNTIME`` (session.agent_environ).
    """
    import zenoh  # heavy; only the Zenoh benchmarks need it

    conf = _apply_settings(session_config(mode="peer", connect=[endpoint]), settings or {})
    q: queue.SimpleQueue = queue.SimpleQueue()
    with zenoh.open(conf) as s:
        pub = s.declare_publisher(
            f"{prefix}/{name}/rep",
            congestion_control=zenoh.CongestionControl.BLOCK,
            reliability=zenoh.Reliability.RELIABLE,
            express=True,
        )
        reply = bytes(REPLY_BYTES)

        def on_request(sample) -> None:
            if sample.payload.to_bytes() == b"stop":
                q.put(None)
            else:
                pub.put(reply)

        sub = s.declare_subscriber(
            f"{prefix}/{name}/req", zenoh.handlers.Callback(on_request, indirect=indirect)
        )
        live = s.liveliness().declare_subscriber(
            f"{prefix}/orch", lambda sample: q.put(None) if sample.kind == zenoh.SampleKind.DELETE else None
        )
        tok = s.liveliness().declare_token(f"{prefix}/agent/{name}")
        q.get()
        for e in (tok, live, sub, pub):
            e.undeclare()
    return 0


def bench_floor(
    n_agents: int,
    steps: int,
    combined: bool = False,
    indirect: bool = False,
    settings: dict[str, str] | None = None,
    link: str = "tcp",
) -> dict:
    """combined: one put per step on ``<prefix>/*/req`` (every agent gets the same frame, n times the
    size) instead of one put per agent. settings: Zenoh config keys (JSON5 values) set in both the
    orchestrator's and the echo processes' sessions; link: "tcp" (loopback) or "unixsock"."""
    with tempfile.TemporaryDirectory(prefix="bench-floor-") as tmp:
        return _floor(n_agents, steps, combined, indirect, settings or {}, _endpoint(link, tmp))


def _floor(
    n_agents: int, steps: int, combined: bool, indirect: bool, settings: dict[str, str], endpoint: str
) -> dict:
    import zenoh  # heavy; only the Zenoh benchmarks need it

    prefix = f"bench/{os.getpid()}"
    names = [f"a{i}" for i in range(n_agents)]
    q: queue.SimpleQueue = queue.SimpleQueue()
    procs = []
    with zenoh.open(_apply_settings(session_config(mode="peer", listen=[endpoint]), settings)) as s:
        entities = [s.liveliness().declare_token(f"{prefix}/orch")]
        alive: set[str] = set()
        entities.append(
            s.liveliness().declare_subscriber(
                f"{prefix}/agent/*",
                lambda sample: q.put(("alive", str(sample.key_expr).rsplit("/", 1)[1])),
                history=True,
            )
        )
        pubs = {}
        for n in names:
            pubs[n] = s.declare_publisher(
                f"{prefix}/{n}/req",
                express=True,
                congestion_control=zenoh.CongestionControl.BLOCK,
                reliability=zenoh.Reliability.RELIABLE,
            )
            entities.append(pubs[n].declare_matching_listener(lambda st: q.put(("match", None))))
        all_pub = s.declare_publisher(
            f"{prefix}/*/req",
            express=True,
            congestion_control=zenoh.CongestionControl.BLOCK,
            reliability=zenoh.Reliability.RELIABLE,
        )
        entities.append(all_pub)
        # the orchestrator's pattern: one subscriber for all replies, the main thread woken once per
        # step, when the last reply is in
        counter = [0]

        def on_reply(sample) -> None:
            counter[0] += 1
            if counter[0] == n_agents:
                q.put(("rep", None))

        entities.append(s.declare_subscriber(f"{prefix}/*/rep", on_reply))
        try:
            for n in names:
                procs.append(
                    subprocess.Popen(
                        [
                            sys.executable,
                            __file__,
                            "--echo",
                            n,
                            "--connect",
                            endpoint,
                            "--prefix",
                            prefix,
                            *(["--indirect"] if indirect else []),
                            *(["--settings", json.dumps(settings)] if settings else []),
                        ],
                        start_new_session=True,
                        env=agent_environ(os.environ),
                    )
                )
            deadline = time.monotonic() + 60
            while len(alive) < n_agents or not all(p.matching_status.matching for p in pubs.values()):
                kind, who = q.get(timeout=max(0.01, deadline - time.monotonic()))
                if kind == "alive":
                    alive.add(who)
            payload = bytes(REQUEST_BYTES * (n_agents if combined else 1))
            rtts = []
            t_start = time.perf_counter()
            for _ in range(steps):
                t0 = time.perf_counter()
                counter[0] = 0
                if combined:
                    all_pub.put(payload)
                else:
                    for p in pubs.values():
                        p.put(payload)
                while q.get(timeout=5)[0] != "rep":
                    pass
                rtts.append(time.perf_counter() - t0)
            wall = time.perf_counter() - t_start
        finally:
            _stop_echoes(pubs.values(), procs, [*entities, *pubs.values()])
    return {"steps": steps, "wall_s": wall, "steps_per_s": steps / wall, **_rtt_stats(rtts)}


def wait_paths(steps: int, repeat: int) -> dict:
    """The orchestrator's put and wait against one echo process (a frame of four requests, its
    source info), interleaved ``repeat`` times: the reply read by the main thread from a
    ``FifoChannel``, or handed over by zenoh-python's callback thread through a queue (what
    zenoh_base.py does), and the publisher's priorities. Median round trip and the orchestrator's
    CPU per step [us]."""
    import zenoh  # heavy; only the Zenoh benchmarks need it

    endpoint, prefix = f"tcp/127.0.0.1:{free_tcp_port()}", f"bench/{os.getpid()}"
    alive: queue.SimpleQueue = queue.SimpleQueue()
    out: dict[str, list] = {}
    with zenoh.open(session_config(mode="peer", listen=[endpoint])) as s:
        entities = [s.liveliness().declare_token(f"{prefix}/orch")]
        entities.append(
            s.liveliness().declare_subscriber(f"{prefix}/agent/*", lambda _: alive.put(1), history=True)
        )
        pubs = {
            name: s.declare_publisher(
                f"{prefix}/a0/req",
                express=True,
                congestion_control=zenoh.CongestionControl.BLOCK,
                reliability=zenoh.Reliability.RELIABLE,
                priority=getattr(zenoh.Priority, name),
            )
            for name in ("DATA", "DATA_HIGH", "INTERACTIVE_HIGH", "REAL_TIME")
        }
        cmd = [sys.executable, __file__, "--echo", "a0", "--connect", endpoint, "--prefix", prefix]
        proc = subprocess.Popen(cmd, start_new_session=True, env=agent_environ(os.environ))
        try:
            alive.get(timeout=60)
            for p in pubs.values():  # matching: a Zenoh listener, as in _floor
                q: queue.SimpleQueue = queue.SimpleQueue()
                listener = p.declare_matching_listener(lambda st, q=q: q.put(st.matching))
                while not p.matching_status.matching:
                    q.get(timeout=60)
                listener.undeclare()
            payload = bytes(REQUEST_BYTES * 4)
            variants = [(f"fifo recv, priority {n}", n, True) for n in pubs] + [
                ("callback thread + queue, priority DATA", "DATA", False)
            ]
            for _ in range(repeat):
                for label, prio, fifo in variants:
                    pub = pubs[prio]
                    info = zenoh.SourceInfo(pub.id, 0)
                    if fifo:
                        sub = s.declare_subscriber(f"{prefix}/*/rep", zenoh.handlers.FifoChannel(64))
                        wait = sub.recv
                    else:
                        box: queue.SimpleQueue = queue.SimpleQueue()
                        sub = s.declare_subscriber(f"{prefix}/*/rep", lambda smp, b=box: b.put(smp))
                        wait = box.get
                    rtts = []
                    c0 = time.process_time()
                    for _ in range(steps):
                        t0 = time.perf_counter()
                        pub.put(payload, source_info=info)
                        wait().payload.to_bytes()
                        rtts.append(time.perf_counter() - t0)
                    cpu = (time.process_time() - c0) / steps * 1e6
                    sub.undeclare()
                    out.setdefault(label, []).append((statistics.median(rtts) * 1e6, cpu))
        finally:
            _stop_echoes([pubs["DATA"]], [proc], [*entities, *pubs.values()])
    return out


def _stop_echoes(pubs, procs, entities) -> None:
    """Tell the echo processes to stop (b"stop" on each of ``pubs``), wait for them (killed after
    10 s), undeclare the benchmark's Zenoh ``entities``."""
    for p in pubs:
        p.put(b"stop")
    for proc in procs:
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    for e in entities:
        e.undeclare()


def _rtt_stats(rtts: list[float]) -> dict:
    """Median, 90th and 99th percentile of the step round trips [us]."""
    q = statistics.quantiles(rtts, n=100)
    return {
        "median_step_rtt_us": statistics.median(rtts) * 1e6,
        "p90_step_rtt_us": q[89] * 1e6,
        "p99_step_rtt_us": q[98] * 1e6,
    }


# ---------------------------------------------------------------------------------------------
# 2. The process host with a null agent


class NullAgent:
    role = "follower"
    diagnostic_names = tuple(f"d{i}" for i in range(12))

    def __init__(self, config: dict) -> None:
        self.name = config["name"]
        self._command = Command(1.0, 2.0, 3.0)
        self._msg = ReferenceMessage
        self._diag = tuple(float(i) for i in range(12))

    def reset(self) -> None:
        pass

    def apply_event(self, event) -> None:
        pass

    def step(self, k, t, measurement, inbox):
        return self._command, [self._msg(self.name, k, t, (1.0, 2.0, 3.0), (0.1, 0.2, 0.3))]

    def diagnostics(self):
        return self._diag


def make_null_agent(config: dict) -> NullAgent:
    return NullAgent(config)


def bench_process_host(n_agents: int, steps: int, **host_options) -> dict:
    from orchestrator.hosting.zenoh_hosts import ProcessHost  # loads the agent stack: not for null agents

    names = [f"a{i}" for i in range(n_agents)]
    with ProcessHost(factory="benchmarks.bench_runtime:make_null_agent", **host_options) as host:
        t0 = time.perf_counter()
        host.start({n: {"name": n} for n in names})
        startup = time.perf_counter() - t0
        m = Measurement(*(0.1 * i for i in range(10)))
        last: dict = {}
        rtts = []
        t_start = time.perf_counter()
        for k in range(steps):
            inbox = tuple(msg for r in last.values() for msg in r.outbox)[:2]
            reqs = {n: StepRequest(k, k * 0.01, m, inbox) for n in names}
            t0 = time.perf_counter()
            last = host.exchange(reqs)
            rtts.append(time.perf_counter() - t0)
        wall = time.perf_counter() - t_start
    return {
        "steps": steps,
        "wall_s": wall,
        "steps_per_s": steps / wall,
        "startup_s": startup,
        **_rtt_stats(rtts),
    }


# ---------------------------------------------------------------------------------------------
# 3. Case 2 through the master


def bench_wake(repeats: int = 2000) -> dict:
    """CPU time of one StepRequest decode, hot (back to back) and right after the thread slept.

    An agent process sleeps between its steps; on a virtual machine whose idle vCPU halts (no halt
    polling), the code that runs right after the wake-up runs on cold caches, TLB and branch
    predictors. This measures that factor on pure Python work, without any transport.
    """
    msg = ReferenceMessage("L", 1, 0.01, (1.0, 2.0, 3.0), (0.1, 0.2, 0.3))
    frame = encode_step_request(StepRequest(1, 0.01, Measurement(*(0.1 * i for i in range(10))), (msg, msg)))
    out = {}
    for label, gap_s, spin in (
        ("hot", 0.0, False),
        ("after_spin_300us", 3e-4, True),
        ("after_sleep_300us", 3e-4, False),
        ("after_sleep_2ms", 2e-3, False),
    ):
        total = 0.0
        for _ in range(repeats):
            c0 = time.thread_time()
            decode_step_request(frame)
            total += time.thread_time() - c0
            if spin:
                end = time.perf_counter() + gap_s
                while time.perf_counter() < end:
                    pass
            elif gap_s:
                time.sleep(gap_s)
        out[label] = 1e6 * total / repeats
    return out


def bench_group_codec(repeats: int = 20000) -> dict:
    """CPU time, hot (back to back), of an agent process's codec for one group of four (case 2's
    shape: the leader's message in three inboxes, a neighbour's in one; 16 diagnostics per reply):
    decoding the GROUP_STEP frame into the four StepRequests, and encoding the GROUP_REPLY frame of
    the four replies (the functions the agent process calls: decode_step_group, encode_reply_group)."""
    m = Measurement(*(0.1 * i for i in range(10)))
    lead = ReferenceMessage("L", 5, 0.05, (1.0, 2.0, 3.0), (0.1, 0.2, 0.3), 0.4, "leader")
    nb = ReferenceMessage("F2", 4, 0.04, (1.0, 2.5, 3.0), (0.1, 0.2, 0.3))
    inboxes = ((), (lead,), (lead, nb), (lead,))
    wires: dict[int, bytes] = {}
    subs = [(i, encode_step_request(StepRequest(6, 0.06, m, box), wires)) for i, box in enumerate(inboxes)]
    frame, diag = encode_group(GROUP_STEP, 6, subs), tuple(0.5 * i for i in range(16))

    replies = [(i, (6, (1.0, 2.0, 3.0), diag, (lead,) if i == 0 else ())) for i in range(4)]

    def decode() -> None:
        decode_step_group(frame, 4, {})

    def encode() -> None:
        encode_reply_group(6, replies)

    out = {}
    for label, fn in (("decode_group_us", decode), ("encode_replies_us", encode)):
        c0 = time.thread_time()
        for _ in range(repeats):
            fn()
        out[label] = 1e6 * (time.thread_time() - c0) / repeats
    return out


_AGENT_LINE = re.compile(
    r"([\d.]+) us each .*?, ([\d.]+) us of the thread's CPU, of which ([\d.]+) us in "
    r"the agents' steps \(decode ([\d.]+) us, encode and publish ([\d.]+) us\); the process's CPU "
    r"([\d.]+) us per step"
)


def agent_costs(log_dir: Path) -> dict:
    """Per-step costs each agent logged when it stopped [us]: wall, serving thread's CPU, agent's CPU,
    decoding the group frame and encoding + publishing the reply (thread CPU), whole process's CPU
    (Zenoh's threads included)."""
    costs = {}
    for path in sorted(log_dir.glob("agent-*.log")):
        m = _AGENT_LINE.search(path.read_text(errors="replace"))
        if m:
            fields = (
                "wall_us",
                "thread_cpu_us",
                "agent_step_cpu_us",
                "decode_cpu_us",
                "encode_publish_cpu_us",
                "process_cpu_us",
            )
            costs[path.stem[len("agent-") :]] = dict(zip(fields, map(float, m.groups()), strict=True))
    return costs


def bench_case2(scenario: Path, mode: str, out: Path, **host_options) -> dict:
    """One run of the scenario through the master (as `auv-cosim run` does); speed vs real time."""
    from orchestrator.runtime.master import run_scenario  # FMPy: not for the null agents' processes
    from orchestrator.runtime.scenario import load_scenario  # FMPy: not for the null agents' processes

    sc = load_scenario(scenario)
    t0, c0 = time.perf_counter(), time.process_time()
    res = run_scenario(sc, agents=mode, out_dir=out, host_options=host_options or None)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    if not res.completed:
        raise RuntimeError(f"case 2 --agents {mode} stopped: {res.stopped_reason}")
    sim = res.stop_time
    return {
        "mode": mode,
        "steps": res.step,
        "simulated_s": sim,
        "wall_s": res.wall_time_s,
        "call_wall_s": wall,
        "orchestrator_cpu_s": cpu,
        "steps_per_s": res.step / res.wall_time_s,
        "real_time_factor": sim / res.wall_time_s,
        "agents": agent_costs(out / "agents"),
    }


def _rtt_text(r: dict) -> str:
    return (
        f"median {r['median_step_rtt_us']:.0f} us, p90 {r['p90_step_rtt_us']:.0f} us, "
        f"p99 {r['p99_step_rtt_us']:.0f} us"
    )


def zenoh_options(n_agents: int, steps: int, repeat: int, json_path: Path | None) -> int:
    """The bare lock-step floor under each of ZENOH_OPTIONS, the settings interleaved round by round
    (the same machine state for each): steps/s and the step round trip, with the load average."""
    rows = []
    print("| round | setting | load | steps/s | step round trip, median / p90 / p99 us | vs as shipped |")
    print("|---|---|---|---|---|---|")
    for rnd in range(repeat):
        base = None
        for name, (settings, link) in ZENOH_OPTIONS.items():
            load = os.getloadavg()[0]
            try:
                r = bench_floor(n_agents, steps, settings=settings, link=link)
            except Exception as exc:  # a setting this Zenoh build refuses: reported, not fatal
                rows.append({"round": rnd, "setting": name, "error": f"{type(exc).__name__}: {exc}"})
                print(f"| {rnd} | {name} | {load:.1f} | failed: {type(exc).__name__}: {exc} | | |")
                continue
            base = r["steps_per_s"] if base is None else base
            r.update(round=rnd, setting=name, load_average_1min=load, link=link, settings=settings)
            rows.append(r)
            print(
                f"| {rnd} | {name} | {load:.1f} | {r['steps_per_s']:.0f} | {_rtt_text(r)} | "
                f"{r['steps_per_s'] / base:.2f} |",
                flush=True,
            )
    if json_path:
        json_path.write_text(json.dumps(rows, indent=2))
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--steps",
        type=int,
        default=5000,
        help="lock-step steps for the floor and the null-agent host (default 5000)",
    )
    parser.add_argument("--agents", type=int, default=4)
    parser.add_argument("--case2", type=Path, default=ROOT / "scenarios" / "paper" / "case2_event.toml")
    parser.add_argument("--skip-case2", action="store_true")
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "out")
    parser.add_argument("--json", type=Path, help="also write the results to this JSON file")
    parser.add_argument(
        "--zenoh-defaults",
        action="store_true",
        help="Zenoh's default runtime threads (ZENOH_RUNTIME='()') and agent steps handed "
        "to a Python thread (step_in_receiver=False): the untuned settings, for comparison",
    )
    parser.add_argument("--echo", help=argparse.SUPPRESS)
    parser.add_argument("--connect", help=argparse.SUPPRESS)
    parser.add_argument("--prefix", help=argparse.SUPPRESS)
    parser.add_argument(
        "--zenoh-options",
        action="store_true",
        help="only the step round trip of 1 orchestrator + --agents echo processes under each Zenoh "
        "setting of ZENOH_OPTIONS (QoS off, low-latency transport, shared memory, a Unix socket), "
        "interleaved --repeat times",
    )
    parser.add_argument(
        "--wait-paths",
        action="store_true",
        help="only the orchestrator's put and wait against one echo process: the replies read from a "
        "FifoChannel or handed over by a callback thread, and the publisher's priorities (--steps, --repeat)",
    )
    parser.add_argument(
        "--repeat", type=int, default=3, help="--zenoh-options, --wait-paths: rounds (default 3)"
    )
    parser.add_argument("--indirect", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--settings", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.echo:
        settings = json.loads(args.settings) if args.settings else None
        return echo_main(args.echo, args.connect, args.prefix, args.indirect, settings)

    # before the first session: Zenoh reads it once per process (the echo processes inherit it)
    if args.zenoh_defaults:
        os.environ[ZENOH_RUNTIME_ENV] = "()"
    use_zenoh_runtime(ORCHESTRATOR_RUNTIME)
    host_options = {"step_in_receiver": False} if args.zenoh_defaults else {}
    print(
        f"{ZENOH_RUNTIME_ENV}: orchestrator {os.environ[ZENOH_RUNTIME_ENV]}, agents "
        f"{agent_environ(os.environ)[ZENOH_RUNTIME_ENV]}; agent steps "
        f"{'in a Python thread' if args.zenoh_defaults else 'in the Zenoh receiving thread'}"
    )

    if args.zenoh_options:
        return zenoh_options(args.agents, args.steps, args.repeat, args.json)
    if args.wait_paths:
        paths = wait_paths(args.steps, args.repeat)
        print(
            f"load average {os.getloadavg()[0]:.1f}; per round: "
            "median round trip / orchestrator CPU per step [us]"
        )
        for label, rounds in paths.items():
            print(f"  {label:40s} " + "  ".join(f"{rtt:5.0f} / {cpu:4.0f}" for rtt, cpu in rounds))
        if args.json:
            args.json.write_text(json.dumps(paths, indent=2))
        return 0
    results: dict = {
        "cpus": os.cpu_count(),
        "load_average_1min": os.getloadavg()[0],
        "zenoh_runtime": os.environ[ZENOH_RUNTIME_ENV],
        "zenoh_runtime_agents": agent_environ(os.environ)[ZENOH_RUNTIME_ENV],
        "host_options": host_options,
        "utc_start": time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime()),
    }
    wake = results["decode_cpu_us"] = bench_wake()
    print("StepRequest decode, CPU us: " + ", ".join(f"{k} {v:.1f}" for k, v in wake.items()))
    codec = results["group_codec_cpu_us"] = bench_group_codec()
    print(
        f"group of 4, hot: decode the request frame {codec['decode_group_us']:.1f} us, "
        f"encode the reply frame of the four {codec['encode_replies_us']:.1f} us (CPU)"
    )
    one = results["round_trip_1_agent"] = bench_floor(1, args.steps, indirect=args.zenoh_defaults)
    print(
        f"round trip, 1 orchestrator + 1 process: median {one['median_step_rtt_us']:.0f} us "
        f"({one['steps_per_s']:.0f} steps/s)"
    )
    floor = results["floor"] = bench_floor(args.agents, args.steps, indirect=args.zenoh_defaults)
    print(
        f"floor (bare Zenoh 1+{args.agents} lock-step, one put per agent): {floor['steps_per_s']:.0f} "
        f"steps/s, step round trip {_rtt_text(floor)}"
    )
    comb = results["floor_one_put"] = bench_floor(
        args.agents, args.steps, combined=True, indirect=args.zenoh_defaults
    )
    print(
        f"floor, one put per step on a wildcard key (all {args.agents} requests in one frame): "
        f"{comb['steps_per_s']:.0f} steps/s, step round trip {_rtt_text(comb)}"
    )
    ph = results["process_host_null"] = bench_process_host(args.agents, args.steps, **host_options)
    print(
        f"ProcessHost, null agents: {ph['steps_per_s']:.0f} steps/s, step round trip {_rtt_text(ph)} "
        f"({ph['steps_per_s'] / floor['steps_per_s']:.2f} of the floor), startup {ph['startup_s']:.2f} s"
    )
    if not args.skip_case2:
        for mode in ("inprocess", "processes"):
            r = results[f"case2_{mode}"] = bench_case2(
                args.case2, mode, args.out / f"case2-{mode}", **(host_options if mode == "processes" else {})
            )
            print(
                f"case 2 --agents {mode}: {r['steps']} steps in {r['wall_s']:.1f} s "
                f"(orchestrator CPU {r['orchestrator_cpu_s']:.1f} s): "
                f"{r['steps_per_s']:.0f} steps/s, {r['real_time_factor']:.1f}x real time"
            )
            for name, c in r["agents"].items():
                print(
                    f"  agent {name}: per step {c['wall_us']:.0f} us wall, {c['thread_cpu_us']:.0f} us CPU "
                    f"of the serving thread ({c['agent_step_cpu_us']:.0f} us in the agent's step), "
                    f"{c['process_cpu_us']:.0f} us CPU of the whole process"
                )
        inproc, procs = results["case2_inprocess"], results["case2_processes"]
        same = (args.out / "case2-inprocess" / "timeseries.csv").read_bytes() == (
            args.out / "case2-processes" / "timeseries.csv"
        ).read_bytes()
        results["case2_timeseries_identical"] = same
        print(f"case 2 timeseries.csv identical in both modes: {same}")
        # the agents' compute per step, as measured in-process (plants and recording are in it too)
        compute_s = inproc["wall_s"] / inproc["steps"]
        budget = 1.0 / floor["steps_per_s"] + compute_s
        ratio = (procs["wall_s"] / procs["steps"]) / budget
        results["process_vs_floor_plus_compute"] = ratio
        print(
            f"process mode per step = {ratio:.2f} x (floor step + in-process step); target <= 1.5; "
            f"real time: processes {procs['real_time_factor']:.1f}x (target >= 20), "
            f"in-process {inproc['real_time_factor']:.1f}x (target >= 40)"
        )
    results["load_average_1min_end"] = os.getloadavg()[0]
    print(
        f"load average (1 min) at start / end: {results['load_average_1min']:.1f} / "
        f"{results['load_average_1min_end']:.1f} on {results['cpus']} cpus"
    )
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
