"""The `auv-cosim` command line: a thin layer over library functions (FMPy's style).

Each verb lives in the module that owns its job; this file only wires the verbs. A module that
serves a verb exposes ``add_arguments(parser)`` and ``main(args) -> int``.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

# verb path -> (module, help). Modules are imported lazily so `--help` stays fast.
VERBS: dict[tuple[str, ...], tuple[str, str]] = {
    ("build-fmus",): ("fmus.build", "compile the reference plant FMUs from their C sources"),
    ("fmu", "inspect"): ("orchestrator.fmi.cli", "show an FMU's version, interfaces, flags, variables"),
    ("fmu", "simulate"): ("orchestrator.fmi.cli", "simulate one plant FMU alone, inputs from a CSV"),
    ("fmu", "check"): ("orchestrator.fmi.check", "can this FMU (with its map) serve as a plant?"),
    ("run",): ("orchestrator.runtime.cli", "run a formation scenario"),
    ("agent",): (
        "orchestrator.hosting.agent_process",
        "run one vehicle's agent process (for --agents external)",
    ),
    ("report",): ("orchestrator.analysis.report", "write figures and an HTML page from run directories"),
    ("reproduce",): ("orchestrator.analysis.reproduce", "run the paper's scenarios and write the report"),
    ("experiment", "mismatch"): (
        "orchestrator.analysis.experiments",
        "model mismatch: scaled plants, FOSMO on/off",
    ),
    ("experiment", "sweep"): (
        "orchestrator.analysis.sweep",
        "scenarios over a grid of settings, a table of errors",
    ),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="auv-cosim", description=__doc__.splitlines()[0])
    parser.add_argument("-v", "--verbose", action="store_true", help="log at DEBUG level")
    top = parser.add_subparsers(dest="verb", required=True, metavar="VERB")
    groups: dict[str, argparse._SubParsersAction] = {}
    for path, (module_name, help_text) in VERBS.items():
        if len(path) == 1:
            sub = top.add_parser(path[0], help=help_text, description=help_text)
        else:
            if path[0] not in groups:
                g = top.add_parser(path[0], help=f"{path[0]} tools", description=f"{path[0]} tools")
                groups[path[0]] = g.add_subparsers(dest=f"{path[0]}_verb", required=True, metavar="VERB")
            sub = groups[path[0]].add_parser(path[1], help=help_text, description=help_text)
        module = importlib.import_module(module_name)
        adder = getattr(module, f"add_arguments_{path[-1].replace('-', '_')}", None) or module.add_arguments
        adder(sub)
        runner = getattr(module, f"main_{path[-1].replace('-', '_')}", None) or module.main
        sub.set_defaults(_run=runner)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO, format="%(levelname)s %(name)s: %(message)s"
    )
    try:
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
