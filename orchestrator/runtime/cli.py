"""`auv-cosim run SCENARIO`: run a formation scenario, with a progress bar and a one-screen summary."""

from __future__ import annotations

import argparse
import contextlib
import errno
import logging
import math
import socket
import sys
import time
import tomllib
from pathlib import Path

from orchestrator.common import (
    SCENARIOS_DIR,
    format_number,
    output_dir,
    output_dir_problem,
    read_text_file,
    seed_value,
)
from orchestrator.hosting.busywait import parse_budget
from orchestrator.hosting.credentials import choose_auth
from orchestrator.hosting.pipe_link import AGENT_LINKS
from orchestrator.hosting.session import endpoint_problem
from orchestrator.hosting.wire import check_key_prefix
from orchestrator.runtime.build_kernels import prepare as prepare_kernels
from orchestrator.runtime.export import write_mat
from orchestrator.runtime.live import (
    DEFAULT_BACKLOG,
    DEFAULT_HOST,
    DEFAULT_PORT,
    LINGER_S,
    LiveError,
    LiveView,
)
from orchestrator.runtime.load_warnings import load_and_warn
from orchestrator.runtime.master import run_scenario
from orchestrator.runtime.mcap_export import write_mcap
from orchestrator.runtime.network import outcome_text
from orchestrator.runtime.pacing import check_factor
from orchestrator.runtime.recorder import MAT, RECORDING
from orchestrator.runtime.scenario import ScenarioError
from orchestrator.runtime.shared_acoustic import DROP_REASONS
from orchestrator.runtime.signals import SignalStop

log = logging.getLogger(__name__)

MAX_LIVE_WAIT_S = 86400.0
"""--live-wait and --live-linger: at most a day."""
DEFAULT_SCENARIO = SCENARIOS_DIR / "paper" / "case2_event.toml"
"""The embedded default: the paper's case 2 with event-triggered communication."""

EXIT_CODES = """exit codes:
  0      the run completed
  1      the run started and stopped early (an agent failure, a non-finite state, an FMU
         error); the partial results are kept and summary.json says why
  2      the input was refused (the scenario or the options); nothing was run
  128+N  stopped by signal N at a step boundary, partial results kept:
         130 Ctrl-C (SIGINT), 143 SIGTERM, 129 SIGHUP"""


def _realtime_factor(text: str) -> float:
    """--realtime FACTOR: a finite number > 0."""
    try:
        return check_factor(float(text))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"FACTOR must be a finite number > 0 (1 = real time, 2 = twice as fast), not {text!r}"
        ) from None


def _busy_wait(text: str) -> float | None:
    """--busy-wait-us: auto (None) or whole microseconds, as seconds."""
    try:
        return parse_budget(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _port(text: str) -> int:
    """--live PORT: an integer 0-65535."""
    try:
        port = int(text)
    except ValueError:
        port = -1
    if not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"PORT must be a TCP port 0-65535 (0: any free port), not {text!r}")
    return port


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "scenario",
        type=Path,
        nargs="?",
        default=DEFAULT_SCENARIO,
        help="scenario TOML file (schema: docs/scenarios.md; default: the shipped "
        "scenarios/paper/case2_event.toml)",
    )
    parser.add_argument(
        "--agents",
        choices=("inprocess", "processes", "external"),
        default="processes",
        help="where the agents run: spawned processes over Zenoh (default), in this process, "
        "or started by hand (auv-cosim agent --vehicle NAME --connect ENDPOINT)",
    )
    parser.add_argument(
        "--out", type=output_dir, default=None, help="run directory (default: runs/<scenario file stem>)"
    )
    parser.add_argument("--seed", type=seed_value, default=None, help="random seed (default: the scenario's)")
    parser.add_argument(
        "--endpoint",
        default=None,
        help="--agents external: the orchestrator's router endpoint, e.g. tls/192.168.1.10:7447 "
        "(default: loopback port 7447, tls/ with --credentials, tcp/ otherwise)",
    )
    parser.add_argument(
        "--key-prefix",
        default=None,
        metavar="PREFIX",
        help="Zenoh key expression prefix of the run (--agents external: default auv-cosim, give the "
        "same to every `auv-cosim agent`; --agents processes: default a fresh one per run)",
    )
    parser.add_argument(
        "--credentials",
        metavar="DIR",
        default=None,
        help="--agents external: mutual TLS with the certificates made by `auv-cosim credentials new "
        "DIR` (the agents use the same DIR); the endpoint is then tls/HOST:PORT",
    )
    parser.add_argument(
        "--zenoh-config",
        metavar="FILE",
        default=None,
        help="--agents external: a Zenoh config file (JSON5) for anything else Zenoh offers "
        "(user/password, access control); its endpoints and mode are replaced by the run's",
    )
    parser.add_argument(
        "--insecure",
        action="store_true",
        help="--agents external without authentication, on a trusted network only (warns); the "
        "agents need --insecure too. --agents processes always authenticates (per-run credentials)",
    )
    parser.add_argument(
        "--realtime",
        nargs="?",
        const=1.0,
        default=None,
        type=_realtime_factor,
        metavar="FACTOR",
        help="pace the run: step k starts no earlier than k h / FACTOR after step 0 (FACTOR 1, the "
        "default when it is left out: real time; 2: twice as fast), for hardware or a person in the "
        "loop; summary.json gets realtime: factor, overruns, max and mean lateness. Give FACTOR, or "
        "put the option after the scenario",
    )
    parser.add_argument(
        "--agent-link",
        choices=AGENT_LINKS,
        default=None,
        help="--agents processes: how the step frames reach the spawned agent processes: over Zenoh "
        "(default) or over a socket pair per process (pipe: same host only, faster); the control "
        "plane stays on Zenoh either way",
    )
    parser.add_argument(
        "--busy-wait-us",
        type=_busy_wait,
        default=None,
        metavar="US",
        help="--agents processes or external: how long each wait of the lock-step (the orchestrator's "
        "for the replies; over --agent-link pipe also the agent's for its next request) spins before it "
        "blocks, in microseconds (0: never). Default auto: 2000 when the orchestrator and the agent "
        "processes it spawns fit this machine's CPUs, else 0 (agents started by hand: 0). The same "
        "results; more CPU for fewer wake-ups",
    )
    parser.add_argument(
        "--agents-per-process",
        type=int,
        default=None,
        metavar="N",
        help="--agents processes: N vehicles' agents per process, packed in scenario order (default: "
        "the scenario's [hosting] groups, else one process per vehicle)",
    )
    parser.add_argument(
        "--results",
        choices=("csv", "mat", "mcap"),
        default="csv",
        help="csv: the run directory's files (default); mat: also timeseries.mat, the time series as a "
        "Modelica/Dymola trajectory result (as `auv-cosim export RUN_DIR --format mat`); mcap: also "
        "run.mcap, the run as an MCAP recording for Foxglove / Lichtblick (as `auv-cosim export RUN_DIR "
        "--format mcap`)",
    )
    _add_live_arguments(parser)
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.epilog = EXIT_CODES
    parser.formatter_class = argparse.RawDescriptionHelpFormatter


def _add_live_arguments(parser: argparse.ArgumentParser) -> None:
    """--live and its options (docs/visualisation.md)."""
    parser.add_argument(
        "--live",
        nargs="?",
        const=DEFAULT_PORT,
        default=None,
        type=_port,
        metavar="PORT",
        help=f"stream the run to Foxglove / Lichtblick while it runs: a Foxglove WebSocket server on "
        f"--live-host (default {DEFAULT_HOST}) port PORT (default {DEFAULT_PORT}; 0: any free port), the "
        "channels of an MCAP export (docs/visualisation.md); a slow or absent client never slows the "
        "run down. Give PORT, or put the option after the scenario",
    )
    parser.add_argument(
        "--live-host",
        default=DEFAULT_HOST,
        metavar="ADDRESS",
        help=f"--live: the address the server listens on (default {DEFAULT_HOST}, this machine only)",
    )
    parser.add_argument(
        "--live-wait",
        type=float,
        default=0.0,
        metavar="SECONDS",
        help="--live: once the agents are up, wait up to SECONDS for a client to subscribe before the "
        "first step, so the viewer sees the whole run (default 0: start at once)",
    )
    parser.add_argument(
        "--live-backlog",
        type=int,
        default=DEFAULT_BACKLOG,
        metavar="MESSAGES",
        help=f"--live: the messages the server queues per client (default {DEFAULT_BACKLOG}): a client that "
        "falls further behind loses its oldest messages, and one more than MESSAGES steps behind is "
        "disconnected by the server (each published step sends the simulated time, which is never dropped)",
    )
    parser.add_argument(
        "--live-linger",
        type=float,
        default=LINGER_S,
        metavar="SECONDS",
        help=f"--live: after the run, keep the server up to SECONDS (default {LINGER_S:g}) while a client "
        "still subscribes, so a client that is behind gets the run's end",
    )


def format_summary(summary: dict) -> str:
    """The one-screen summary: how the run ended, a table per vehicle, the network totals."""
    lines = []
    state = "completed" if summary["completed"] else f"STOPPED: {summary['stopped_reason']}"
    rt = summary.get("realtime_factor")
    lines.append(
        f"{state}  t = {summary['stop_time']:.6g} s, {summary['step']}/{summary['steps']} steps, "
        f"wall {summary['wall_time_s']:.2f} s"
        + (f", of it {setup:.2f} s start-up" if (setup := summary.get("setup_time_s")) else "")
        + (f" ({rt:.0f}x real time)" if rt and rt >= 10 else "")
        + (f" ({rt:.2g}x real time)" if rt and rt < 10 else "")  # paced below 1x: 0.49x, not 0x
    )
    head = (
        f"{'vehicle':<10}{'role':<10}{'RMSE m':>9}{'MAE m':>9}{'form RMSE':>10}{'form end':>10}"
        f"{'sent':>8}{'periodic':>9}{'reduct':>8}{'min dt s':>9}{'bytes':>9}"
    )
    lines += [head, "-" * len(head)]
    for name, v in summary["vehicles"].items():
        lines.append(
            f"{name:<10}{v['role']:<10}{format_number(v['position_rmse_m']):>9}{format_number(v['position_mae_m']):>9}"
            f"{format_number(v['formation_error_rmse_m']):>10}{format_number(v['formation_error_final_m']):>10}"
            f"{v['broadcasts']:>8}{v['periodic_baseline']:>9}{format_number(v['reduction_ratio'], '.1%'):>8}"
            f"{format_number(v['min_inter_event_s'], '.2f'):>9}{v['bytes_sent']:>9}"
            + ("  FAILED" if "failed" in v else "")
        )
    integrity = summary.get("integrity")
    if integrity is not None:
        lines.append(integrity_text(integrity))
    n = summary["network"]
    lines.append(f"network: {outcome_text(n)}, {n['bytes']} bytes")
    if all(r in n for r in DROP_REASONS):  # the shared acoustic channel: why copies were lost
        reasons = ", ".join(f"{n[r]} {r}" for r in DROP_REASONS)
        lines.append(f"shared channel: {n['packets']} packets on the air; {reasons}")
    lines += separation_warnings(summary)
    lines += [f"warning: {w}" for w in summary.get("warnings", ())]
    return "\n".join(lines)


def separation_warnings(summary: dict) -> list[str]:
    """One line per pair of vehicles that came closer than summary's ``safety_distance_m``."""
    safety = summary.get("safety_distance_m")
    seen, lines = set(), []
    for name, v in summary["vehicles"].items():
        d, other = v.get("min_separation_m"), v.get("min_separation_with")
        if safety is None or d is None or d >= safety or frozenset((name, other)) in seen:
            continue
        seen.add(frozenset((name, other)))
        # as many digits as show it under the limit: never "within 1 m" of a 1 m limit
        shown = next((f"{d:.{n}g}" for n in (3, 6, 9, 12) if float(f"{d:.{n}g}") < safety), repr(d))
        lines.append(
            f"warning: {name} and {other} came within {shown} m of each other at t = "
            f"{v['min_separation_time_s']:.6g} s (simulation.safety_distance_m = {safety:g} m)"
        )
    return lines


def integrity_text(integrity: dict) -> str:
    """The closing line of a run with agent processes: authentication and the frames dropped."""
    how = integrity.get("authentication", "none")
    auth = f"authenticated ({how})" if integrity.get("authenticated") else "NOT authenticated (--insecure)"
    link = integrity.get("step_link", "zenoh")
    steps = "the steps over the step pipes" if link == "pipe" else "the steps over Zenoh"
    return (
        f"integrity: {auth}, {steps}; {integrity['foreign_frames_dropped']} foreign and "
        f"{integrity['malformed_frames_dropped']} malformed frames dropped, "
        f"{integrity['conflicting_replies']} conflicting replies"
        + (
            f", {integrity['stale_replies_dropped']} stale replies dropped"
            if integrity.get("stale_replies_dropped")
            else ""
        )
    )


def _host_options(args: argparse.Namespace) -> dict:
    """The host options of --key-prefix, --credentials, --zenoh-config, --insecure, checked
    (ValueError naming the option and what is valid)."""
    external_only = {"--credentials": args.credentials, "--zenoh-config": args.zenoh_config}
    if args.insecure:
        external_only["--insecure"] = True
    given = [name for name, value in external_only.items() if value]
    if args.agents != "external" and given:
        raise ValueError(
            f"{', '.join(given)}: only for --agents external (--agents processes authenticates every "
            "session with per-run credentials; --agents inprocess has no sessions)"
        )
    if args.key_prefix is not None and args.agents == "inprocess":
        raise ValueError("--key-prefix: only for --agents processes or external")
    options: dict = {}
    if args.agent_link is not None:
        if args.agents == "inprocess":
            raise ValueError(
                f"--agent-link {args.agent_link}: only for --agents processes or external, not --agents "
                "inprocess (nothing is linked)"
            )
        if args.agent_link == "pipe" and args.agents != "processes":
            raise ValueError(
                f"--agent-link {args.agent_link}: only for --agents processes (agents spawned on this "
                f"host), not --agents {args.agents}; agents started by hand step over Zenoh"
            )
        options["agent_link"] = args.agent_link
    if args.busy_wait_us is not None:
        if args.agents == "inprocess":
            raise ValueError("--busy-wait-us: only for --agents processes or external (nothing waits)")
        options["busy_wait_s"] = args.busy_wait_us
    if args.key_prefix is not None:
        options["key_prefix"] = check_key_prefix(args.key_prefix)
    if args.agents == "external":
        endpoint = args.endpoint or ("tls/127.0.0.1:7447" if args.credentials else "tcp/127.0.0.1:7447")
        why = endpoint_problem(endpoint)
        if why:
            raise ValueError(f"--endpoint: {why}")
        choose_auth("orchestrator", endpoint, args.credentials, args.zenoh_config, args.insecure, log)
        _check_port_free(endpoint)
        options.update(credentials=args.credentials, zenoh_config=args.zenoh_config, insecure=args.insecure)
    return options


def _check_port_free(endpoint: str) -> None:
    """ValueError naming the port if the TCP port of a tcp/ or tls/ endpoint is taken right now."""
    proto, _, addr = endpoint.partition("/")
    host, _, port = addr.partition("#")[0].rpartition(":")
    if proto not in ("tcp", "tls") or not port.isdigit():
        return
    host = host.strip("[]") or "0.0.0.0"
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, int(port)))
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                raise ValueError(
                    f"--endpoint {endpoint}: port {port} on {host} is in use (another run?); choose "
                    "another port, e.g. --endpoint " + endpoint.replace(f":{port}", f":{int(port) + 1}")
                ) from None
            raise ValueError(f"--endpoint {endpoint}: cannot listen on {host}:{port}: {exc}") from None


def main(args: argparse.Namespace) -> int:
    scenario = load_and_warn(args.scenario)
    if scenario is None:
        return 2
    if "randomize" in tomllib.loads(read_text_file(scenario.path, "scenario file")):  # Monte Carlo only
        print(
            "warning: the [randomize] table is for `auv-cosim experiment montecarlo`; this run uses "
            "the scenario's own values",
            file=sys.stderr,
        )
    out = args.out if args.out is not None else Path("runs") / args.scenario.stem
    why = output_dir_problem(out) if args.out is None else None  # --out itself: checked by argparse
    if why:
        print(
            f"{out} (the default run directory): {why}; give --out a directory of your own", file=sys.stderr
        )
        return 2
    if args.endpoint is not None and args.agents != "external":
        print("--endpoint is only for --agents external", file=sys.stderr)
        return 2
    try:
        host_options = _host_options(args)
    except ValueError as exc:
        print(exc, file=sys.stderr)
        return 2
    if args.agents_per_process is not None and (args.agents != "processes" or args.agents_per_process < 1):
        print(
            f"--agents-per-process {args.agents_per_process}: valid only with --agents processes, "
            "an integer >= 1",
            file=sys.stderr,
        )
        return 2

    live_options = args.live_host != DEFAULT_HOST or args.live_wait or args.live_linger != LINGER_S
    if (live_options or args.live_backlog != DEFAULT_BACKLOG) and args.live is None:
        print(
            "--live-host, --live-wait, --live-backlog and --live-linger are only for --live", file=sys.stderr
        )
        return 2
    for flag, value in (("--live-wait", args.live_wait), ("--live-linger", args.live_linger)):
        if not (math.isfinite(value) and 0 <= value <= MAX_LIVE_WAIT_S):  # beyond: past the clock's range
            print(f"{flag} {value}: valid: a number of seconds in [0, {MAX_LIVE_WAIT_S:g}]", file=sys.stderr)
            return 2
    if args.live_backlog < 1:
        print(
            f"--live-backlog {args.live_backlog}: valid: an integer >= 1 (messages per client)",
            file=sys.stderr,
        )
        return 2
    live = None
    if args.live is not None:
        try:
            live = LiveView(
                args.live,
                args.live_host,
                wait_s=args.live_wait,
                backlog=args.live_backlog,
                linger_s=args.live_linger,
            )
        except LiveError as exc:
            print(exc, file=sys.stderr)
            return 2
        print(f"live: Foxglove WebSocket server at {live.url}", file=sys.stderr, flush=True)
    try:
        try:  # refused input, before anything runs (a path the system refuses: /proc, /sys, ...)
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            print(
                f"--out {out}: cannot make the run directory: {exc.strerror or exc}; valid: a "
                "directory of yours to write in, or a new one inside a writable directory",
                file=sys.stderr,
            )
            return 2
        return _run(args, scenario, out, live, host_options)
    finally:
        if live is not None:
            live.close()


def _run(args: argparse.Namespace, scenario, out: Path, live: LiveView | None, host_options: dict) -> int:
    prepare_kernels(lambda text: print(text, file=sys.stderr, flush=True))  # a first run: said, not silent
    bar = None
    if not args.no_progress and not sys.stderr.isatty():  # a log, not a terminal: a plain line
        progress = plain_progress(scenario.path.stem, scenario.simulation.stop_time)
    elif not args.no_progress:
        from tqdm import tqdm  # heavy, and only for the progress bar (not with --no-progress)

        stop = scenario.simulation.stop_time
        bar = tqdm(
            total=stop,
            unit="s",
            unit_scale=False,
            desc=scenario.path.stem,
            bar_format="{desc}: {percentage:3.0f}%|{bar}| t={n:.1f}/{total:.0f} s [{elapsed}<{remaining}"
            "{postfix}]",
            file=sys.stderr,
        )
        last = {"t": 0.0}

        def progress(
            done: int,
            steps: int,
            t: float,
            messages: int,
            lateness: float | None = None,
            step_times: dict[str, float] | None = None,
        ) -> None:
            rate = bar.format_dict.get("elapsed") or 0.0
            bar.update(t - last["t"])
            last["t"] = t
            text = f"{done / rate:.0f} steps/s, {messages} msgs" if rate > 0 else f"{messages} msgs"
            if lateness is not None:
                text += f", late {lateness * 1e3:.1f} ms"
            if step_times:
                text += ", " + slowest_text(step_times)
            bar.set_postfix_str(text, refresh=False)
    else:
        progress = None
    redirect = contextlib.nullcontext()
    if bar is not None:  # log lines above the bar, not through it
        from tqdm.contrib.logging import logging_redirect_tqdm  # heavy (asyncio): only under a bar

        redirect = logging_redirect_tqdm()
    try:
        with redirect:
            result = run_scenario(
                scenario,
                agents=args.agents,
                out_dir=out,
                seed=args.seed,
                progress=progress,
                endpoint=args.endpoint,
                realtime=args.realtime,
                agents_per_process=args.agents_per_process,
                observers=[live] if live is not None else [],
                host_options=host_options or None,
            )
    except ScenarioError as exc:  # refused when an FMU opened (its variables or parameters)
        print(exc, file=sys.stderr)
        return 2
    except SignalStop as exc:  # a second signal while the run was stopping: no summary
        print(f"stopped by {exc} while stopping; the run directory may be incomplete", file=sys.stderr)
        return 128 + exc.signum
    finally:
        if bar is not None:
            _quietly(bar.close)
    _quietly(lambda: print(format_summary(result.summary) + f"\nresults: {result.out_dir}"))
    if live is not None:
        _quietly(lambda: print(live.report(), file=sys.stderr))
    if args.results == "mat":  # on every exit path that wrote the run directory, like the CSV
        _quietly(lambda: print(f"results: {write_mat(result.out_dir, result.out_dir / MAT)}"))
    elif args.results == "mcap":
        _quietly(lambda: print(f"results: {write_mcap(result.out_dir, result.out_dir / RECORDING)}"))
    if result.completed:
        return 0
    return 128 + result.signal if result.signal is not None else 1


def plain_progress(label: str, stop_time: float, every_s: float = 5.0, clock=time.monotonic):
    """A progress callback for a stderr that is not a terminal: one plain line at the first update
    (the run has started), then one every ``every_s`` seconds of wall time and one at the end; no
    carriage-return frames."""
    last: dict[str, float | None] = {"wall": None}

    def progress(done: int, steps: int, t: float, messages: int, lateness=None, step_times=None) -> None:
        now = clock()
        previous = last["wall"]
        if previous is not None and now - previous < every_s and done < steps:
            return
        last["wall"] = now
        print(f"{label}: t = {t:.1f}/{stop_time:g} s, {done}/{steps} steps, {messages} msgs", file=sys.stderr)

    return progress


def slowest_text(step_times: dict[str, float]) -> str:
    """``slowest F3 0.42 ms (others <= 0.31)``: the vehicle or agent process whose steps took longest
    since the last update (wall time per step, request to reply), against the next one."""
    ranked = sorted(step_times.items(), key=lambda item: (-item[1], item[0]))
    label, seconds = ranked[0]
    text = f"slowest {label} {seconds * 1e3:.2f} ms"
    if len(ranked) > 1:
        text += f" (others <= {ranked[1][1] * 1e3:.2f})"
    return text


def _quietly(write) -> None:
    """Write to the terminal, unless it is gone (a hang-up: SIGHUP, then EIO on every write)."""
    try:
        write()
    except OSError:
        log.debug("the terminal is gone; output dropped", exc_info=True)
