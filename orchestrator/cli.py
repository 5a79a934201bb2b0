"""The `auv-cosim` command line: the verb table and nothing else.

Each verb lives in the module that owns its job (the role packages of orchestrator/ and fmus/); a
module that serves a verb exposes ``add_arguments(parser)`` and ``main(args) -> int`` (or
``add_arguments_<verb>`` / ``main_<verb>`` when one module serves several verbs). Only the module
of the verb being run is imported, so ``auv-cosim --help`` loads none of them.
"""

from __future__ import annotations

import argparse
import gc
import importlib
import logging
import os
import sys
from collections.abc import Sequence

DESCRIPTION = (
    "Co-simulation of multi-AUV formation control: every vehicle's plant is an FMU, every vehicle's\n"
    "observer, controller, consensus and event trigger run as an agent, talking over Eclipse Zenoh."
)
DOCS = "Docs: README.md and docs/ in the repository (docs/architecture.md: where each part lives)."

# verb path -> (module, help)
VERBS: dict[tuple[str, ...], tuple[str, str]] = {
    ("build-fmus",): ("fmus.build", "compile the reference plant FMUs from their C sources"),
    ("build-kernels",): (
        "orchestrator.runtime.build_kernels",
        "compile the agents' and the plant batch's kernels ahead of time (else on first use)",
    ),
    ("fmu", "inspect"): ("orchestrator.fmi.cli", "show an FMU's version, interfaces, flags, variables"),
    ("fmu", "simulate"): ("orchestrator.fmi.cli", "simulate one plant FMU alone, inputs from a CSV"),
    ("fmu", "check"): ("orchestrator.fmi.check", "can this FMU (with its map) serve as a plant?"),
    ("run",): ("orchestrator.runtime.cli", "run a formation scenario"),
    ("scenario", "new"): ("orchestrator.runtime.scenario_cli", "write a commented scenario that runs"),
    ("scenario", "check"): (
        "orchestrator.runtime.scenario_cli",
        "validate a scenario without running it; print it resolved with every default",
    ),
    ("agent",): (
        "orchestrator.hosting.agent_process",
        "run one agent process hosting one or more vehicles (--agents external)",
    ),
    ("credentials", "new"): (
        "orchestrator.hosting.certificates",
        "make a CA and mutual-TLS certificates for agents on other hosts",
    ),
    ("report",): ("orchestrator.analysis.report", "write figures and an HTML page from run directories"),
    ("export",): (
        "orchestrator.runtime.export",
        "write a run for other tools: a Modelica/Dymola .mat result, an MCAP recording, a CSV copy",
    ),
    ("reproduce",): ("orchestrator.analysis.reproduce", "run the paper's scenarios and write the report"),
    ("experiment", "mismatch"): (
        "orchestrator.analysis.experiments",
        "model mismatch: scaled plants, FOSMO on/off",
    ),
    ("experiment", "sweep"): (
        "orchestrator.analysis.sweep",
        "scenarios over a grid of settings, a table of errors",
    ),
    ("experiment", "montecarlo"): (
        "orchestrator.analysis.montecarlo",
        "N runs with spawned seeds and [randomize] draws: percentiles",
    ),
    ("experiment", "methods"): (
        "orchestrator.analysis.methods",
        "the paper's four methods under conditions where they can differ",
    ),
}
GROUPS = {
    "fmu": "FMU tools: inspect, simulate, check",
    "experiment": "studies over many runs",
    "scenario": "scenario files: new, check",
    "credentials": "authenticated sessions for agents on other hosts",
}


def _verb_list() -> str:
    width = max(len(" ".join(path)) for path in VERBS)
    lines = [f"  {' '.join(path):<{width}}  {help_text}" for path, (_, help_text) in VERBS.items()]
    return "verbs:\n" + "\n".join(lines) + "\n\n" + DOCS


def _selected(argv: Sequence[str]) -> tuple[str, ...] | None:
    """The verb path that argv names (options before it skipped), or None."""
    words = [a for a in argv if not a.startswith("-")]
    for path in VERBS:
        if tuple(words[: len(path)]) == path:
            return path
    return None


def _wire(sub: argparse.ArgumentParser, path: tuple[str, ...]) -> None:
    module = importlib.import_module(VERBS[path][0])
    name = path[-1].replace("-", "_")
    (getattr(module, f"add_arguments_{name}", None) or module.add_arguments)(sub)
    sub.set_defaults(_run=getattr(module, f"main_{name}", None) or module.main)


def build_parser(argv: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The parser; with argv, only the verb that argv names is wired (its module imported)."""
    selected = None if argv is None else _selected(argv)
    parser = argparse.ArgumentParser(
        prog="auv-cosim",
        description=DESCRIPTION,
        epilog=_verb_list(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log at DEBUG level")
    top = parser.add_subparsers(dest="verb", required=True, metavar="VERB")
    groups: dict[str, argparse._SubParsersAction] = {}
    for path, (_, help_text) in VERBS.items():
        if len(path) == 1:
            sub = top.add_parser(path[0], help=help_text, description=help_text)
        else:
            if path[0] not in groups:
                g = top.add_parser(path[0], help=GROUPS[path[0]], description=GROUPS[path[0]])
                groups[path[0]] = g.add_subparsers(dest=f"{path[0]}_verb", required=True, metavar="VERB")
            sub = groups[path[0]].add_parser(path[1], help=help_text, description=help_text)
        if argv is None or path == selected:
            _wire(sub, path)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the verb argv names (None: the program's own command line, sys.argv[1:])."""
    if argv is None:  # the program itself (console script, python -m): the process ends after this
        try:
            return _main(sys.argv[1:], program=True)
        except KeyboardInterrupt:  # Ctrl-C while the verb's modules load, before it runs
            print("interrupted", file=sys.stderr)
            return 130
        finally:
            # every live object to the collector's permanent generation: the interpreter's exit frees
            # by reference count alone, without its last collections over numba's registries (about
            # 0.3 s of CPU); the run's files and sessions are closed already, atexit handlers still run
            gc.freeze()
    return _main(argv, program=False)


def _main(argv: list[str], program: bool) -> int:
    if program:  # the verb's imports: long-lived objects, no garbage (as common.collector_paused)
        collecting = gc.isenabled()
        gc.disable()
        try:
            parser = build_parser(argv)
        finally:
            gc.freeze()
            if collecting:
                gc.enable()
    else:
        parser = build_parser(argv)
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO, format="%(levelname)s %(name)s: %(message)s"
    )
    try:
        code = int(args._run(args) or 0)
        sys.stdout.flush()  # a closed pipe shows here, inside the try, not at interpreter exit
        return code
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `auv-cosim fmu inspect X | head`: the reader left; end quietly
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # so that the interpreter's final flush does not fail
        return 141  # 128 + SIGPIPE, as a program killed by the closed pipe
    except OSError as exc:  # a file or directory the verb could not read or write: said, not a traceback
        logging.getLogger("orchestrator.cli").debug("%s", exc, exc_info=True)
        where = f"{exc.filename}: " if exc.filename is not None else ""
        print(f"auv-cosim {args.verb}: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
