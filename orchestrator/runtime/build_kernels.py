"""``auv-cosim build-kernels``: the ahead-of-time modules of the compiled kernels (agents/aot.py)
built now, where a run would otherwise build them on its first use: the agents' kernels
(agents/kernels.py) and the plant batch (orchestrator/fmi/batch.py).

For each module one line: its name (a digest of what it is compiled from), then "present" (its
file is there: nothing to do), "built in N s" or "failed" with the cause, and the file. A failure
recorded by an earlier build is reported as it stands; ``--rebuild`` builds every module again
(its file and any failure record replaced). Exit status 0 when every module is on disk, 1 when one
failed (runs then use numba's JIT kernels: the same results, numba's start), 2 for a bad
``$AUV_COSIM_COMPILED``.
"""

from __future__ import annotations

import argparse
import sys

from agents import aot
from agents import kernels as agent_kernels
from orchestrator.fmi import batch

MODULES: tuple[tuple[str, aot.AotModule], ...] = (
    ("agent kernels", agent_kernels.AOT_MODULE),
    ("plant batch", batch.AOT_MODULE),
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--rebuild",
        action="store_true",
        help="build every module again, its file and any recorded failure replaced",
    )


def main(args: argparse.Namespace) -> int:
    try:
        source = aot.source()
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if source == "jit":
        print(f"note: ${aot.COMPILED_ENV} = jit: runs use numba's JIT kernels, not these modules")
    width = max(len(label) for label, _ in MODULES)
    code = 0
    for label, spec in MODULES:
        built = aot.ensure(spec, rebuild=args.rebuild)
        print(f"{label:<{width}}  {built.name}  {describe(built)}", flush=True)
        if built.state == "failed":
            code = 1
    if code:
        print(
            "runs use numba's JIT kernels where a module failed (the same results, numba's start); "
            "--rebuild tries again",
            file=sys.stderr,
        )
    return code


def describe(built: aot.Built) -> str:
    """The state of one module as the verb prints it."""
    if built.state == "present":
        return f"present: {built.path}"
    if built.state == "built":
        return f"built in {built.seconds:.1f} s: {built.path}"
    record = f" (recorded in {built.record})" if built.record is not None else ""
    return f"failed: {built.reason}{record}"


def prepare(say) -> None:
    """Before a run: build the ahead-of-time modules that are not on disk yet (the first run on a
    machine, or after an upgrade of the project or numba), saying so through ``say`` (a run's
    agent processes would otherwise each wait for the build in silence). Nothing where they are
    there, where the compiled kernels are not asked for ($AUV_COSIM_COMPILED, $AUV_COSIM_AGENT_KERNEL),
    or where the source of a module does not check (the run reports that as it always does)."""
    try:
        wanted = aot.source() == "aot" and agent_kernels.resolve_kernel(None, "run") == "compiled"
    except ValueError:
        return
    for label, spec in MODULES if wanted else ():
        if aot.known(spec):
            continue
        say(
            f"building the {label} ahead of time (once per machine and version, about 15-60 s; "
            "`auv-cosim build-kernels` does it beforehand)"
        )
        say(f"{label}: {describe(aot.ensure(spec))}")
