"""`auv-cosim fmu inspect` and `auv-cosim fmu simulate`: one FMU on its own (like `fmpy info/simulate`).

``inspect`` prints what an FMU is: FMI version, interfaces, platforms, capability flags and its
variables. ``simulate`` runs one plant alone through the same adapter the master uses
(orchestrator/fmi/loader.py), inputs from a CSV in the FMI cross-check format (first column time, a
header row with variable names), and writes the outputs as CSV (and a PNG plot).
"""

from __future__ import annotations

import argparse
import csv
import itertools
import logging
import math
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from agents.messages import COMMAND_NAMES, DISTURBANCE_NAMES, Command
from orchestrator.common import output_file, relative_tolerance
from orchestrator.fmi.compile import CompilerNotFoundError, find_compiler
from orchestrator.fmi.experiment import resolve_times
from orchestrator.fmi.in_process import choose_interface
from orchestrator.fmi.inputs import INTERPOLATIONS, InputTable, is_discrete, parse_number
from orchestrator.fmi.inspection import INTERFACE_NAMES, FMUInfo, host_platform, inspect_fmu
from orchestrator.fmi.interface_map import InterfaceMapError, load_interface_map
from orchestrator.fmi.loader import is_system, open_fmu, open_plant
from orchestrator.fmi.plant import Plant, PlantError, PlantTerminated
from orchestrator.fmi.system_cli import describe_system, open_system_raw, split_variables, system_experiment
from orchestrator.fmi.system_plant import DEFAULT_MASTER, MASTERS
from orchestrator.fmi.variables import clocks, element_names, shape, type_label, unused_variables

log = logging.getLogger(__name__)


# --------------------------------------------------------------------------- inspect


def add_arguments_inspect(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "fmu", type=Path, metavar="FMU", help="the .fmu file, or an .ssp (SSP system of FMUs)"
    )


def _fmt(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)


def describe_fmu(path: Path) -> str:
    """The text `fmu inspect` prints (a readable report; no FMU is instantiated)."""
    info = inspect_fmu(path)
    md = info.model_description
    return "\n".join([*_summary_lines(info), *_support_lines(info), *_flag_lines(info), *_variable_lines(md)])


def _summary_lines(info: FMUInfo) -> list[str]:
    """What the FMU is: version, names, interfaces, platforms, default experiment, sizes."""
    md = info.model_description
    lines = [
        f"FMU               {info.path}",
        f"FMI version       {info.fmi_version}",
        f"model name        {md.modelName}",
        f"description       {md.description or ''}",
        f"generation tool   {md.generationTool or ''}",
        f"GUID / token      {md.guid}",
    ]
    ifaces = []
    for label, part in (
        ("Co-Simulation", md.coSimulation),
        ("Model Exchange", md.modelExchange),
        ("Scheduled Execution", md.scheduledExecution),
    ):
        if part is not None:
            ifaces.append(f"{label} ({part.modelIdentifier})")
    lines.append(f"interfaces        {', '.join(ifaces)}")
    here = host_platform(info.fmi_version)
    plats = ", ".join(info.platforms) or "none"
    if info.has_binary:
        status = "binary present"
    else:
        status = "compile from sources" if info.has_sources else "NO BINARY"
    sources = " + sources" if info.has_sources else ""
    lines.append(f"platforms         {plats}{sources}   (this machine: {here}: {status})")
    de = md.defaultExperiment
    if de is not None:
        lines.append(
            f"default experiment start {_fmt(de.startTime)}, stop {_fmt(de.stopTime)}, step "
            f"{_fmt(de.stepSize)}, tolerance {_fmt(de.tolerance)}"
        )
    lines.append(
        f"continuous states {md.numberOfContinuousStates}, event indicators {md.numberOfEventIndicators}"
    )
    return lines


def _support_lines(info: FMUInfo) -> list[str]:
    """What auv-cosim can run of the FMU, and the variables it leaves alone."""
    md = info.model_description
    found = clocks(md)
    runs, cannot = [], []
    for iface in info.declared:
        label = INTERFACE_NAMES[iface]
        if iface == "se":
            cannot.append(f"{label} (auv-cosim runs Co-Simulation and Model Exchange)")
        elif iface == "me" and found:
            cannot.append(f"{label} (it has clocks, which auv-cosim does not activate)")
        else:
            runs.append(label + (" (its clocks are the FMU's own business)" if found else ""))
    how = _how_it_runs(info)
    if runs and how.startswith("cannot"):
        cannot.insert(0, f"{', '.join(runs)} on this machine: {how[len('cannot run: ') :]}")
        runs = []
    lines = [f"auv-cosim runs    {', '.join(runs) or 'nothing of this FMU'}" + (f" ({how})" if runs else "")]
    if cannot:
        lines.append(f"auv-cosim cannot  {'; '.join(cannot)}")
    arrays = [v for v in md.modelVariables if shape(v)]
    if arrays:
        listed = ", ".join(f"{v.name} {type_label(v)}" for v in arrays[:8]) + (
            ", ..." if len(arrays) > 8 else ""
        )
        lines.append(f"arrays            {listed}: one value per element (x[1], ...)")
    unused = unused_variables(md)
    if unused:  # a String input is set when named (an --input column), so it is not among them
        listed = ", ".join(
            f"{v.name} ({v.type})" for v in unused if not (v.type == "String" and v.causality == "input")
        )
        strings = [v.name for v in unused if v.type == "String" and v.causality == "input"]
        if listed:
            lines.append(f"left alone        {listed}: types auv-cosim does not read or set")
        if strings:
            lines.append(
                f"string inputs     {', '.join(strings)}: set from an --input column, else their start values"
            )
    for v in found:
        interval = f", interval {v.intervalDecimal:g} s" if v.intervalDecimal is not None else ""
        lines.append(f"clock             {v.name} ({v.causality}, {v.intervalVariability or '?'}{interval})")
    return lines


def _how_it_runs(info: FMUInfo) -> str:
    """How `fmu simulate` / a plant would load the FMU here: its binary, its sources compiled, or why
    it cannot (the checks orchestrator/fmi/compile.py's prepare_fmu makes)."""
    if info.has_binary:
        return f"its binary for {info.binary_platform}"
    if not info.has_sources:
        present = ", ".join(info.platforms) or "none"
        return f"cannot run: no binary for {info.binary_platform} (present: {present}) and no sources/"
    try:
        compiler = find_compiler()
    except CompilerNotFoundError as e:
        return f"cannot run: no binary for {info.binary_platform}, and sources/ need a C compiler: {e}"
    return f"compiled from its sources/ with {compiler} when opened (no binary for {info.binary_platform})"


def _flag_lines(info: FMUInfo) -> list[str]:
    """The capability flags, per interface."""
    lines = []
    for iface, flags in info.flags.items():
        lines.append(f"flags ({iface.upper()})")
        for k, v in flags.items():
            lines.append(f"    {k:<40} {_fmt(v)}")
    return lines


def _variable_lines(md: Any) -> list[str]:
    """The variables as a table: name, causality, variability, type, unit, start, description."""
    rows = [("name", "causality", "variability", "type", "unit", "start", "description")]
    for v in md.modelVariables:
        unit = v.unit or (v.declaredType.unit if v.declaredType is not None else None)
        rows.append(
            (
                v.name,
                v.causality or "",
                v.variability or "",
                type_label(v) if v.type else "",
                unit or "",
                _fmt(v.start),
                (v.description or "")[:60],
            )
        )
    widths = [min(max(len(r[i]) for r in rows), 40) for i in range(len(rows[0]) - 1)]
    lines = [f"variables ({len(md.modelVariables)})"]
    for n, r in enumerate(rows):
        lines.append(
            "    " + "  ".join(c.ljust(w) for c, w in zip(r[:-1], widths, strict=True)) + "  " + r[-1]
        )
        if n == 0:
            lines.append("    " + "  ".join("-" * w for w in widths) + "  " + "-" * 11)
    return lines


def main_inspect(args: argparse.Namespace) -> int:
    try:
        print(describe_system(args.fmu) if is_system(args.fmu) else describe_fmu(args.fmu))
    except PlantError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


# --------------------------------------------------------------------------- simulate


def add_arguments_simulate(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "fmu", type=Path, metavar="FMU", help="the .fmu file, or an .ssp (SSP system of FMUs)"
    )
    parser.add_argument(
        "--map",
        type=Path,
        default=None,
        metavar="MAP",
        help="interface map (TOML): canonical inputs/outputs instead of FMU variables",
    )
    parser.add_argument(
        "--interface",
        choices=("auto", "cs", "me"),
        default="auto",
        help="Co-Simulation or Model Exchange (default: CS when present)",
    )
    parser.add_argument(
        "--start",
        type=float,
        default=None,
        metavar="T0",
        help="start time [s] (default: the FMU's DefaultExperiment, else 0)",
    )
    parser.add_argument(
        "--stop",
        type=float,
        default=None,
        metavar="T",
        help="stop time [s] (default: the FMU's DefaultExperiment, else start + 1)",
    )
    parser.add_argument(
        "--step",
        type=float,
        default=None,
        metavar="H",
        help="communication step [s] (default: the FMU's DefaultExperiment, else (stop-start)/500)",
    )
    parser.add_argument(
        "--input",
        type=Path,
        default=None,
        metavar="CSV",
        help="inputs: CSV, first column time, header with variable (or canonical) names",
    )
    parser.add_argument(
        "--output",
        type=output_file,
        default=None,
        metavar="CSV",
        help="write the outputs here (time + every output / canonical measurement)",
    )
    parser.add_argument(
        "--plot", type=output_file, default=None, metavar="PNG", help="write a plot of the outputs"
    )
    parser.add_argument(
        "--solver",
        choices=("cvode", "rk4", "euler"),
        default="cvode",
        help="Model Exchange integrator (default: cvode)",
    )
    parser.add_argument(
        "--rtol",
        type=relative_tolerance,
        default=None,
        help="Model Exchange: CVode's relative tolerance, between 0 and 1 (default: the FMU's "
        "DefaultExperiment tolerance, else 1e-8)",
    )
    parser.add_argument(
        "--input-interpolation",
        choices=INTERPOLATIONS,
        default="linear",
        help="Model Exchange: continuous inputs linear over each step (default) or held at the step's "
        "start value (what FMPy does for an FMU without event indicators); discrete inputs are always "
        "held, Co-Simulation takes the inputs at each communication point",
    )
    parser.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="set a parameter (FMU variable or map alias) before initialisation; repeatable",
    )
    add_strict_argument(parser)
    parser.add_argument(
        "--master",
        choices=MASTERS,
        default=DEFAULT_MASTER,
        help=f"an .ssp system: how its components step (default {DEFAULT_MASTER}; docs/plants.md)",
    )
    parser.add_argument(
        "--parameter-set",
        default=None,
        metavar="SSV",
        help="an .ssp system: a parameter set (an .ssv in the archive, or a file) over the SSD's bindings",
    )
    parser.add_argument(
        "--variables",
        action="append",
        default=[],
        metavar="COMP.VAR,...",
        help="an .ssp system: also write these component outputs as component.variable columns",
    )


def add_strict_argument(parser: argparse.ArgumentParser) -> None:
    """``--strict``: refuse what FMI leaves to the importer instead of running it with a warning."""
    parser.add_argument(
        "--strict",
        action="store_true",
        help="refuse a communication step that is not a multiple of the FMU's fixedInternalStepSize "
        "when it declares canHandleVariableCommunicationStepSize=false (default: run it, with a warning)",
    )


def _parse_params(items: Sequence[str]) -> dict[str, float | int | bool | str]:
    """--param NAME=VALUE items: a whole number stays an exact int (Int64 / UInt64 need every digit),
    true / false a Boolean, other text stays text (an enumeration item's name); the plant checks
    each against its variable's type when it opens."""
    out: dict[str, float | int | bool | str] = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name.strip():
            raise ValueError(f"--param {item!r}: expected NAME=VALUE")
        try:
            out[name.strip()] = parse_number(value, _TextValueError)
        except _TextValueError:
            out[name.strip()] = value.strip()
    return out


class _TextValueError(Exception):
    """A --param value that is text, not a number."""


def simulate(
    fmu: Path,
    *,
    map_path: Path | None = None,
    interface: str = "auto",
    start: float | None = None,
    stop: float | None = None,
    step: float | None = None,
    input_csv: Path | None = None,
    solver: str = "cvode",
    rtol: float | None = None,
    parameters: dict[str, float] | None = None,
    strict: bool = False,
    notes: list[str] | None = None,
    input_interpolation: str = "linear",
    system: dict[str, Any] | None = None,
) -> tuple[list[str], list[tuple[float, ...]]]:
    """Simulate one FMU alone; returns (column names incl. "time", rows). ``strict``: open_fmu's
    ``strict_fmi``. An FMU that ends the simulation itself (PlantTerminated) ends the rows at that
    instant; the reason is appended to ``notes``. ``system``: open_system's keywords (an .ssp).
    ``rtol`` None: the FMU's DefaultExperiment tolerance, else 1e-8. Inputs: docs/plants.md, Inputs
    (the value at the start time set in initialisation, discrete inputs held, continuous ones
    interpolated as ``input_interpolation`` says, each step split at the input events within it)."""
    info: FMUInfo | None = None
    if is_system(fmu):
        t0, t1, h = system_experiment(fmu, start, stop, step)
    else:
        info = inspect_fmu(fmu)
        t0, t1, h = _experiment(info, start, stop, step)
    cs = info is not None and choose_interface(info, interface) == "cs"
    unused = [f"--rtol {rtol:g}"] if cs and rtol is not None else []
    unused += [f"--solver {solver}"] if cs and solver != "cvode" else []
    if unused and notes is not None:
        notes.append(
            f"{' and '.join(unused)}: for Model Exchange; this run is Co-Simulation (the FMU's own solver)"
        )
    if rtol is None:
        rtol = _default_tolerance(info)
    if input_interpolation not in INTERPOLATIONS:
        raise ValueError(f"input_interpolation {input_interpolation!r}; valid: {list(INTERPOLATIONS)}")
    table = InputTable(input_csv) if input_csv else None
    if table is not None and info is None:
        table.check_numbers()  # a system's inputs: numbers
    n_steps, last = _step_count(t0, t1, h, variable=_splits(info, interface) if info is not None else False)
    common = dict(
        step=h,
        interface=interface,
        parameters=parameters or {},
        start_time=t0,
        solver=solver,
        relative_tolerance=rtol,
        strict_fmi=strict,
        input_interpolation=input_interpolation,
    )
    if map_path is not None:
        plant, drive = _open_mapped(fmu, map_path, table, input_csv, h, {**common, **(system or {})})
    elif is_system(fmu):
        plant, drive = open_system_raw(fmu, table, input_csv, h, common, system or {})
    else:
        plant, drive = _open_raw(fmu, info, table, input_csv, h, common)
    names = ["time", *plant.output_names]
    rows = [(plant.time, *plant.measure())]
    try:  # the rows at t0 + k h (as FMPy labels them), and at t1 after a shortened last step
        for k in range(n_steps):
            drive(t0 + k * h, h)
            rows.append((t0 + (k + 1) * h, *plant.measure()))
        if last:
            drive(t0 + n_steps * h, last)
            rows.append((t1, *plant.measure()))
    except PlantTerminated as e:
        if plant.time > rows[-1][0]:
            rows.append((plant.time, *plant.measure()))
        if notes is not None:
            notes.append(f"{e.message}; the results end there")
    finally:
        plant.close()
    return names, rows


def _default_tolerance(info: FMUInfo | None) -> float:
    """The FMU's DefaultExperiment tolerance (checked: a number between 0 and 1), else 1e-8."""
    de = info.model_description.defaultExperiment if info is not None else None
    text = de.tolerance if de is not None else None
    if text is None or text == "":
        return 1e-8
    try:
        return relative_tolerance(str(text))
    except argparse.ArgumentTypeError as exc:
        raise ValueError(f"{info.path.name}: DefaultExperiment tolerance {exc}; or give --rtol") from None


def _experiment(
    info: FMUInfo, start: float | None, stop: float | None, step: float | None
) -> tuple[float, float, float]:
    """(start, stop, step) [s]: as given, else the FMU's DefaultExperiment (experiment.resolve_times)."""
    de = info.model_description.defaultExperiment
    declared = {a: getattr(de, a, None) for a in ("startTime", "stopTime", "stepSize")} if de else {}
    return resolve_times(start, stop, step, declared, str(info.path))


def _step_count(t0: float, t1: float, h: float, variable: bool) -> tuple[int, float]:
    """(whole steps h from t0 within t1, the length of a last, shorter step to t1 or 0), as FMPy
    steps: where t1 - t0 is not a multiple of h, a plant that takes a variable step (``variable``)
    ends with the shorter step, any other stops at the last multiple (a warning says where)."""
    span = t1 - t0
    n_steps = round(span / h)
    if n_steps * h > span and not math.isclose(n_steps * h, span, rel_tol=1e-9, abs_tol=1e-12):
        n_steps -= 1  # never past t1
    rest = span - n_steps * h
    if math.isclose(rest, 0.0, abs_tol=1e-9 * max(1.0, abs(t1))):
        return n_steps, 0.0
    if variable:
        return n_steps, rest
    log.warning(
        "stop - start = %g s is not a multiple of the step %g s, and this plant takes a fixed step: "
        "stopping at %g s%s",
        span,
        h,
        t0 + n_steps * h,
        " (the start: the step is longer than the run)" if n_steps == 0 else "",
    )
    return n_steps, 0.0


Drive = Callable[[float, float], None]  # drive(t, dt): one step of the plant from t to t + dt


def _segments(table: InputTable | None, t: float, h: float, split: bool) -> list[tuple[float, float]]:
    """The step [t, t + h] as (start, length) pieces, split at the input events within it (jumps of
    the file, changes of a discrete input) when ``split``."""
    cuts = [t, *(table.events(t, t + h) if table is not None and split else []), t + h]
    return [(a, b - a) for a, b in itertools.pairwise(cuts)]


def _splits(info: FMUInfo | None, interface: str) -> bool:
    """Whether a step may be split at input events: Model Exchange, or a Co-Simulation FMU that can
    handle a variable communication step (an .ssp system, ``info`` None: no)."""
    if info is None:
        return False
    if choose_interface(info, interface) == "me":
        return True
    return bool(info.flags.get("cs", {}).get("canHandleVariableCommunicationStepSize", False))


def _open_mapped(
    fmu: Path,
    map_path: Path,
    table: InputTable | None,
    input_csv: Path | None,
    h: float,
    common: dict[str, Any],
) -> tuple[Plant, Drive]:
    """The plant through its interface map; input columns are canonical inputs or mapped FMU inputs."""
    imap = load_interface_map(map_path)
    canon = list(COMMAND_NAMES) + list(DISTURBANCE_NAMES)
    bindings = {b.canonical: b for b in (*imap.command, *imap.disturbance.values())}
    by_var = {b.variable: b.canonical for b in bindings.values()}
    cols: list[int] = []
    info = None if is_system(fmu) else inspect_fmu(fmu)
    by_name = {v.name: v for v in info.model_description.modelVariables} if info is not None else {}
    if table is not None:
        table.check_numbers()
        for j, n in enumerate(table.names):
            c = n if n in canon else by_var.get(n)
            if c is None:
                raise ValueError(
                    f"{input_csv}: column {n!r} is neither a canonical input {canon} nor a "
                    f"mapped FMU input {sorted(by_var)}"
                )
            if c in imap.missing:
                raise ValueError(
                    f"{input_csv}: column {n!r}: the map {imap.source} declares the disturbance {c} "
                    f"missing (the FMU has no such input); valid: the mapped inputs {sorted(bindings)}"
                )
            cols.append(canon.index(c))
            var = by_name.get(bindings[c].variable) if c in bindings else None
            table.discrete[j] = var is not None and is_discrete(var)
    # the plant's raw inputs: the commands, then the mapped disturbances (DISTURBANCE_NAMES order)
    raw_slots = [0, 1, 2] + [3 + k for k, d in enumerate(DISTURBANCE_NAMES) if d in imap.disturbance]

    def raw_at(values: Sequence[Any]) -> list[Any]:
        u: list[Any] = [0.0] * 8
        for j, v in zip(cols, values, strict=True):
            u[j] = v
        return [u[k] for k in raw_slots]

    initial = raw_at(table.values(common["start_time"])) if table is not None else None
    plant = open_plant(fmu, imap, name=fmu.stem, initial_inputs=initial, **common)
    split = _splits(info, common["interface"])
    # Model Exchange: the inputs at each output row are set there (an event if a discrete one
    # changes), so a row shows them, as FMPy's do; Co-Simulation sets them before the next doStep
    me = info is not None and choose_interface(info, common["interface"]) == "me"

    def drive(t: float, step: float) -> None:
        if table is None:
            plant.step(t, step, Command(0.0, 0.0, 0.0), [0.0] * 5)
            return
        for a, dt in _segments(table, t, step, split):
            plant.advance(a, dt, raw_at(table.values(a)), raw_at(table.before(a + dt)))
        if me:
            plant.advance(t + step, 0.0, raw_at(table.values(t + step)))  # the inputs at the output row

    return plant, drive


def _open_raw(
    fmu: Path,
    info: FMUInfo,
    table: InputTable | None,
    input_csv: Path | None,
    h: float,
    common: dict[str, Any],
) -> tuple[Plant, Drive]:
    """The FMU without a map: input columns are FMU input variables (an FMI 3.0 array as ``a[i]``
    columns or one column ``a`` of space-separated values); the others keep their starts."""
    inputs = None
    initial = None
    if table is not None:
        md = info.model_description
        md_inputs = {n for v in md.modelVariables if v.causality == "input" for n in element_names(v)}
        arrays = {v.name for v in md.modelVariables if v.causality == "input" and shape(v)}
        bad = [n for n in table.names if n not in md_inputs and n not in arrays]
        if bad:
            text = (
                f"{input_csv}: column(s) {bad} are not inputs of {fmu.name}; valid: {sorted(md_inputs)}"
                + (f" (or a whole array in one column: {sorted(arrays)})" if arrays else "")
            )
            if common["strict_fmi"] or len(bad) == len(table.names):
                raise ValueError(text)
            log.warning("%s: ignored, as FMPy ignores them (--strict refuses them)", text)
            table.drop(bad)
        table.bind({v.name: v for v in md.modelVariables}, info.fmi_version)
        inputs = list(table.names)
        unset = sorted(md_inputs - set(inputs))
        if unset:
            log.warning("inputs not in %s keep their start values: %s", input_csv, ", ".join(unset))
        initial = table.values(common["start_time"])
    plant = open_fmu(
        fmu, name=fmu.stem, inputs=inputs if inputs is not None else [], initial_inputs=initial, **common
    )
    split = _splits(info, common["interface"])
    # Model Exchange: the inputs at each output row are set there (an event if a discrete one
    # changes), so a row shows them, as FMPy's do; Co-Simulation sets them before the next doStep
    me = info is not None and choose_interface(info, common["interface"]) == "me"

    def drive(t: float, step: float) -> None:
        if table is None:
            plant.advance(t, step, [])
            return
        for a, dt in _segments(table, t, step, split):
            plant.advance(a, dt, table.values(a), table.before(a + dt))
        if me:
            plant.advance(t + step, 0.0, table.values(t + step))  # the inputs at the output row

    return plant, drive


def write_csv(path: Path, names: Sequence[str], rows: Sequence[Sequence[float]]) -> None:
    with Path(path).open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(names)
        for r in rows:  # an integer output (an exact int) keeps every digit, as FMPy's write_csv
            w.writerow([str(int(v)) if isinstance(v, int) else repr(float(v)) for v in r])


def plot_outputs(path: Path, names: Sequence[str], rows: Sequence[Sequence[float]], title: str = "") -> None:
    import matplotlib  # matplotlib: only when a plot is asked for

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # matplotlib: only when a plot is asked for

    series = names[1:]
    n = max(1, len(series))
    fig, axes = plt.subplots(n, 1, figsize=(8, 1.6 * n + 1), sharex=True, squeeze=False)
    t = [r[0] for r in rows]
    for i, name in enumerate(series):
        ax = axes[i][0]
        ax.plot(t, [r[i + 1] for r in rows], lw=1.2)
        ax.set_ylabel(name, rotation=0, ha="right", va="center")
        ax.grid(True, alpha=0.3)
    axes[-1][0].set_xlabel("time [s]")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _system_arguments(args: argparse.Namespace) -> dict[str, Any] | None:
    """open_system's keywords from --master, --parameter-set, --variables (an .ssp only)."""
    if not is_system(args.fmu):
        given = [
            f for f, v in (("--parameter-set", args.parameter_set), ("--variables", args.variables)) if v
        ]
        if given:
            raise ValueError(f"{' and '.join(given)}: for an .ssp system only; {args.fmu.name} is an FMU")
        return None
    return dict(
        master=args.master, parameter_set=args.parameter_set, extra_outputs=split_variables(args.variables)
    )


def main_simulate(args: argparse.Namespace) -> int:
    notes: list[str] = []
    try:
        names, rows = simulate(
            args.fmu,
            map_path=args.map,
            interface=args.interface,
            start=args.start,
            stop=args.stop,
            step=args.step,
            input_csv=args.input,
            solver=args.solver,
            rtol=args.rtol,
            input_interpolation=args.input_interpolation,
            parameters=_parse_params(args.param),
            strict=args.strict,
            notes=notes,
            system=_system_arguments(args),
        )
    except (PlantError, InterfaceMapError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    for note in notes:
        print(f"note: {note}")
    if args.output:
        write_csv(args.output, names, rows)
        print(f"wrote {args.output} ({len(rows)} rows, columns: {', '.join(names)})")
    if args.plot:
        plot_outputs(args.plot, names, rows, title=args.fmu.name)
        print(f"wrote {args.plot}")
    if not args.output and not args.plot:
        last = rows[-1]
        print(f"simulated {args.fmu.name} to t = {last[0]:g} s ({len(rows) - 1} steps); final values:")
        for n, v in zip(names[1:], last[1:], strict=True):
            print(f"    {n:<20} {v:.10g}")
    return 0
