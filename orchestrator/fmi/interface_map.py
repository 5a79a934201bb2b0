"""Interface maps: canonical vehicle names <-> one FMU's variables.

An interface map is a small TOML file per FMU (format: docs/plants.md)::

    [measurement]  x = { variable = "body.r_0[1]" }  theta = { variable = "theta_deg", scale = 0.0174533 }
    [command]      tau_u = { variable = "tau_u" }
    [disturbance]  tau_d1 = { variable = "tau_d1" }   missing = ["tau_d2", ...]
    [initial]      x = { variable = "x0" }
    [parameters]   mass = { variable = "M" }

Every binding obeys ``canonical = scale * fmu + offset`` (so ``fmu = (canonical - offset) / scale``).
Loading validates the file on its own (:func:`load_interface_map`); binding it to an FMU validates it
against the modelDescription (:func:`check_against_model`): every variable must exist (close matches
are listed when not) and have a causality that fits its role.
"""

from __future__ import annotations

import logging
import math
import sys
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agents.messages import COMMAND_NAMES, DISTURBANCE_NAMES, MEASUREMENT_NAMES
from orchestrator.common import InputFileError, close_matches, read_text_file, show_key, show_value
from orchestrator.fmi.variables import NUMERIC_TYPES, element_names, resolve, shape, type_label

log = logging.getLogger(__name__)

SECTIONS = ("fmu", "measurement", "command", "disturbance", "initial", "parameters")
BINDING_KEYS = ("variable", "scale", "offset")


class InterfaceMapError(ValueError):
    """A map that is malformed, or that does not fit its FMU. The message names file, key and value."""


@dataclass(frozen=True, slots=True)
class Binding:
    """One canonical name bound to one FMU variable: ``canonical = scale * fmu + offset``."""

    canonical: str
    variable: str
    scale: float = 1.0
    offset: float = 0.0

    def to_canonical(self, fmu_value: float) -> float:
        return self.scale * fmu_value + self.offset

    def to_fmu(self, canonical_value: float) -> float:
        return (canonical_value - self.offset) / self.scale


@dataclass(frozen=True)
class InterfaceMap:
    """A validated interface map (canonical order everywhere, see agents.messages)."""

    source: str  # file name (or "<dict>") used in error messages
    description: str
    measurement: tuple[Binding, ...]  # MEASUREMENT_NAMES order
    command: tuple[Binding, ...]  # COMMAND_NAMES order
    disturbance: dict[str, Binding]  # mapped disturbances, DISTURBANCE_NAMES order
    missing: tuple[str, ...]  # disturbances the FMU lacks (declared)
    initial: dict[str, Binding] = field(default_factory=dict)  # canonical state -> start variable
    parameters: dict[str, Binding] = field(default_factory=dict)  # alias -> FMU variable

    def measurement_binding(self, name: str) -> Binding:
        return self.measurement[MEASUREMENT_NAMES.index(name)]

    def resolve_parameter(self, key: str) -> tuple[str, float]:
        """Map a scenario parameter (an alias or an FMU variable name) to (FMU variable, scale)."""
        b = self.parameters.get(key)
        return (b.variable, b.scale) if b is not None else (key, 1.0)


def load_interface_map(path: Path | str) -> InterfaceMap:
    """Read and validate an interface-map TOML file (not yet against an FMU)."""
    path = Path(path)
    if not path.exists():
        raise InterfaceMapError(f"{path}: interface map not found")
    try:
        data = tomllib.loads(read_text_file(path, "interface map"))
    except InputFileError as e:
        raise InterfaceMapError(str(e)) from None
    except tomllib.TOMLDecodeError as e:
        raise InterfaceMapError(f"{path}: not valid TOML: {e}") from e
    except RecursionError:
        raise InterfaceMapError(f"{path}: not valid TOML: nested too deeply") from None
    except ValueError as e:  # e.g. an integer of more digits than Python converts
        raise InterfaceMapError(f"{path}: not valid TOML: {show_key(e)}") from None
    return parse_interface_map(data, source=str(path))


def parse_interface_map(data: Mapping[str, Any], source: str = "<dict>") -> InterfaceMap:
    """Validate the content of a map (as loaded from TOML). Raises InterfaceMapError."""
    unknown = sorted(set(data) - set(SECTIONS))
    if unknown:
        raise InterfaceMapError(
            f"{source}: unknown section(s) {_names(unknown)}; valid sections: {list(SECTIONS)}"
        )
    for sec in SECTIONS:
        if sec in data and not isinstance(data[sec], Mapping):
            raise InterfaceMapError(f"{source}: [{sec}] must be a table, got {show_value(data[sec])}")

    fmu_sec = data.get("fmu", {})
    bad = sorted(set(fmu_sec) - {"description"})
    if bad:
        raise InterfaceMapError(f"{source}: [fmu] unknown key(s) {_names(bad)}; valid keys: ['description']")
    description = fmu_sec.get("description", "")
    if not isinstance(description, str):
        raise InterfaceMapError(
            f"{source}: [fmu] description must be a string, got {show_value(description)}"
        )

    measurement = _required_section(data, "measurement", MEASUREMENT_NAMES, source)
    command = _required_section(data, "command", COMMAND_NAMES, source)

    dist_sec = dict(data.get("disturbance", {}))
    missing_raw = dist_sec.pop("missing", [])
    if not isinstance(missing_raw, list) or not all(isinstance(m, str) for m in missing_raw):
        raise InterfaceMapError(
            f"{source}: [disturbance] missing must be a list of names from "
            f"{list(DISTURBANCE_NAMES)}, got {show_value(missing_raw)}"
        )
    for m in missing_raw:
        if m not in DISTURBANCE_NAMES:
            raise InterfaceMapError(
                f"{source}: [disturbance] missing: unknown disturbance {show_value(m)}; valid: "
                f"{list(DISTURBANCE_NAMES)}"
            )
    bad = sorted(set(dist_sec) - set(DISTURBANCE_NAMES))
    if bad:
        raise InterfaceMapError(
            f"{source}: [disturbance] unknown key(s) {_names(bad)}; valid keys: "
            f"{list(DISTURBANCE_NAMES)} and 'missing'"
        )
    both = sorted(set(dist_sec) & set(missing_raw))
    if both:
        raise InterfaceMapError(f"{source}: [disturbance] {both} both mapped and listed in missing")
    undeclared = [d for d in DISTURBANCE_NAMES if d not in dist_sec and d not in missing_raw]
    if undeclared:
        raise InterfaceMapError(
            f"{source}: [disturbance] {undeclared} neither mapped nor listed in missing "
            f"(inputs the FMU lacks are declared, never guessed)"
        )
    disturbance = {
        d: _binding(dist_sec[d], "disturbance", d, source) for d in DISTURBANCE_NAMES if d in dist_sec
    }
    missing = tuple(d for d in DISTURBANCE_NAMES if d in missing_raw)
    _check_inputs_unique(source, command, disturbance)

    init_sec = data.get("initial", {})
    bad = sorted(set(init_sec) - set(MEASUREMENT_NAMES))
    if bad:
        raise InterfaceMapError(
            f"{source}: [initial] unknown key(s) {_names(bad)}; valid keys: {list(MEASUREMENT_NAMES)}"
        )
    initial = {n: _binding(init_sec[n], "initial", n, source) for n in MEASUREMENT_NAMES if n in init_sec}
    _check_initial_unique(source, initial)

    par_sec = data.get("parameters", {})
    parameters = {str(k): _binding(v, "parameters", str(k), source) for k, v in par_sec.items()}

    return InterfaceMap(
        source=source,
        description=description,
        measurement=measurement,
        command=command,
        disturbance=disturbance,
        missing=missing,
        initial=initial,
        parameters=parameters,
    )


def _required_section(
    data: Mapping[str, Any], sec: str, names: tuple[str, ...], source: str
) -> tuple[Binding, ...]:
    table = data.get(sec)
    if table is None:
        raise InterfaceMapError(f"{source}: section [{sec}] is required (keys {list(names)})")
    bad = sorted(set(table) - set(names))
    if bad:
        raise InterfaceMapError(f"{source}: [{sec}] unknown key(s) {_names(bad)}; valid keys: {list(names)}")
    absent = [n for n in names if n not in table]
    if absent:
        raise InterfaceMapError(
            f"{source}: [{sec}] canonical name(s) {absent} not mapped; all of {list(names)} are required"
        )
    return tuple(_binding(table[n], sec, n, source) for n in names)


def _finite_number(value: Any) -> bool:
    """A number (not a bool) that is finite as a float (a TOML integer may be too large for one)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return False
    return math.isfinite(value) if isinstance(value, float) else abs(value) <= sys.float_info.max


def _names(keys: list) -> str:
    """Unknown keys for a message: each cut to a readable length, at most 10 of them."""
    shown = [show_key(k) for k in keys[:10]]
    return str(shown) + (f" and {len(keys) - 10} more" if len(keys) > 10 else "")


def _check_inputs_unique(source: str, command: tuple[Binding, ...], disturbance: dict[str, Binding]) -> None:
    """Each FMU input is bound by one canonical name only (a command or a disturbance): every input
    bound more than once is named, with all its names."""
    bound: dict[str, list[str]] = {}
    for sec, bindings in (("command", command), ("disturbance", tuple(disturbance.values()))):
        for b in bindings:
            bound.setdefault(b.variable, []).append(f"[{sec}] {b.canonical}")
    clashes = [(v, names) for v, names in bound.items() if len(names) > 1]
    if clashes:
        what = "; ".join(
            f"{', '.join(names[:-1])} and {names[-1]} are {'both' if len(names) == 2 else 'all'} bound to "
            f"the FMU input {show_value(v)}"
            for v, names in clashes
        )
        raise InterfaceMapError(f"{source}: {what}; valid: each input bound once (one value per step)")


def _check_initial_unique(source: str, initial: dict[str, Binding]) -> None:
    """Each start variable of [initial] sets one canonical state only."""
    bound: dict[str, str] = {}
    for b in initial.values():
        if b.variable in bound:
            raise InterfaceMapError(
                f"{source}: [initial] {bound[b.variable]} and [initial] {b.canonical} are both bound to "
                f"{show_value(b.variable)}; valid: each start variable bound once"
            )
        bound[b.variable] = b.canonical


def _binding(entry: Any, sec: str, key: str, source: str) -> Binding:
    where = f"{source}: [{sec}] {show_key(key)}"
    if isinstance(entry, str):
        entry = {"variable": entry}
    if not isinstance(entry, Mapping):
        raise InterfaceMapError(
            f'{where}: expected a table like {{ variable = "name", scale = 1.0, '
            f"offset = 0.0 }}, got {show_value(entry)}"
        )
    bad = sorted(set(entry) - set(BINDING_KEYS))
    if bad:
        raise InterfaceMapError(f"{where}: unknown key(s) {_names(bad)}; valid keys: {list(BINDING_KEYS)}")
    variable = entry.get("variable")
    if not isinstance(variable, str) or not variable:
        raise InterfaceMapError(
            f"{where}: 'variable' must be a non-empty FMU variable name, got {show_value(variable)}"
        )
    scale = entry.get("scale", 1.0)
    offset = entry.get("offset", 0.0)
    if not _finite_number(scale) or scale == 0:
        raise InterfaceMapError(
            f"{where}: scale = {show_value(scale)} is invalid; valid: a finite non-zero number"
        )
    if not _finite_number(offset):
        raise InterfaceMapError(f"{where}: offset = {show_value(offset)} is invalid; valid: a finite number")
    return Binding(canonical=key, variable=variable, scale=float(scale), offset=float(offset))


# --------------------------------------------------------------------------- against an FMU


def _variable_or_error(name: str, by_name: dict, where: str, element_ok: bool = False) -> Any:
    """The variable ``name`` (or, with ``element_ok``, the array an element ``a[i]`` of it belongs to)."""
    var = by_name.get(name)
    if var is None and element_ok:
        e = resolve(name, by_name)
        var = e.variable if e is not None else None
    if var is None:
        near = close_matches(name, list(by_name))
        hint = (
            f"; close matches: {near}"
            if near
            else f"; the FMU has {len(by_name)} variables (see `auv-cosim fmu inspect`)"
        )
        raise InterfaceMapError(f"{where}: variable {name!r} does not exist in the FMU{hint}")
    return var


def _is_real(var: Any) -> bool:
    return var.type in ("Real", "Float64", "Float32")


def check_against_model(imap: InterfaceMap, model_description: Any, fmu_name: str = "FMU") -> list[str]:
    """Check every mapped variable against an FMU's modelDescription.

    Rules: measurements must be readable Real variables with causality output (a ``local`` variable
    is accepted with a warning: some tools do not expose states as outputs), or an element ``a[i]``
    of such an FMI 3.0 array; commands and disturbances must be scalar numeric inputs;
    [initial] variables must be parameters or have an exact start value (settable before
    initialisation); [parameters] must be parameters (fixed or tunable).
    Commands and disturbances may be of any numeric type: a value a variable cannot take (a fraction
    for an integer, outside its range) is refused when it is set.
    Returns the warnings; raises InterfaceMapError listing every violation.
    """
    problems, warnings = map_problems(imap, model_description, fmu_name)
    if len(problems) == 1:
        raise InterfaceMapError(problems[0])
    if problems:
        listed = "\n".join(f"  - {p}" for p in problems)
        raise InterfaceMapError(f"{imap.source} does not fit {fmu_name}: {len(problems)} problems:\n{listed}")
    return warnings


def map_problems(
    imap: InterfaceMap, model_description: Any, fmu_name: str = "FMU"
) -> tuple[list[str], list[str]]:
    """(every violation of :func:`check_against_model`'s rules, the warnings), in map order."""
    by_name = {v.name: v for v in model_description.modelVariables}
    src = f"{imap.source} (for {fmu_name})"
    problems: list[str] = []
    warnings: list[str] = []
    checks = [(f"{src}: [measurement] {b.canonical}", b, _check_measurement) for b in imap.measurement]
    checks += [(f"{src}: [command] {b.canonical}", b, _check_input) for b in imap.command]
    checks += [(f"{src}: [disturbance] {b.canonical}", b, _check_input) for b in imap.disturbance.values()]
    checks += [(f"{src}: [initial] {b.canonical}", b, _check_initial) for b in imap.initial.values()]
    checks += [(f"{src}: [parameters] {b.canonical}", b, _check_parameter) for b in imap.parameters.values()]
    for where, b, check in checks:
        try:
            warning = check(where, b, by_name, model_description)
        except InterfaceMapError as e:
            problems.append(str(e))
            continue
        if warning:
            log.warning(warning)
            warnings.append(warning)
    return problems, warnings


def _check_measurement(where: str, b: Binding, by_name: dict, md: Any) -> str | None:
    var = _variable_or_error(b.variable, by_name, where, element_ok=True)
    if shape(var) and b.variable == var.name:
        raise InterfaceMapError(
            f"{where}: variable {b.variable!r} is an array {type_label(var)}; valid: one of its "
            f"elements, e.g. {element_names(var)[0]!r}"
        )
    if not _is_real(var):
        raise InterfaceMapError(
            f"{where}: variable {b.variable!r} has type {var.type}; valid: a floating-point variable "
            "(Real, Float64 or Float32)"
        )
    if var.causality == "output":
        return None
    if var.causality == "local":
        return (
            f"{where}: variable {b.variable!r} has causality 'local', not 'output': readable, but the "
            f"FMU does not promise it at communication points"
        )
    raise InterfaceMapError(
        f"{where}: variable {b.variable!r} has causality {var.causality!r}; valid for a "
        f"measurement: 'output' (or 'local' with a warning)"
    )


def _check_input(where: str, b: Binding, by_name: dict, md: Any) -> None:
    var = _variable_or_error(b.variable, by_name, where)
    if var.causality != "input":
        inputs = [v.name for v in md.modelVariables if v.causality == "input"]
        raise InterfaceMapError(
            f"{where}: variable {b.variable!r} has causality {var.causality!r}; "
            f"valid: 'input' (the FMU's inputs: {inputs})"
        )
    if var.type not in NUMERIC_TYPES or shape(var):
        raise InterfaceMapError(
            f"{where}: variable {b.variable!r} has type {type_label(var)}; valid: a scalar number "
            f"(Real / Float32 / Float64, an integer type, Boolean or Enumeration)"
        )


def _check_initial(where: str, b: Binding, by_name: dict, md: Any) -> None:
    var = _variable_or_error(b.variable, by_name, where)
    if not initial_settable(var) or shape(var):
        raise InterfaceMapError(
            f"{where}: variable {b.variable!r} (causality {var.causality!r}, variability "
            f"{var.variability!r}, initial {var.initial!r}) cannot set an initial "
            f"state; valid: a scalar parameter, or a variable with initial='exact' and a start value"
        )
    if not _is_real(var):  # a state of the vehicle is a real number, set through the binding's scale
        raise InterfaceMapError(
            f"{where}: variable {b.variable!r} has type {var.type}; valid: a floating-point variable "
            "(Real, Float64 or Float32)"
        )


def _check_parameter(where: str, b: Binding, by_name: dict, md: Any) -> None:
    var = _variable_or_error(b.variable, by_name, where)
    # an input is set again by the plant's inputs (a --param on it would do nothing), and FMI lets no
    # one set a calculatedParameter: a parameter must be one the importer may set before the run
    if var.causality in ("input", "calculatedParameter") or not initial_settable(var):
        raise InterfaceMapError(
            f"{where}: variable {b.variable!r} (causality {var.causality!r}, variability "
            f"{var.variability!r}) cannot be set as a parameter; valid: a variable of causality "
            "'parameter' (fixed or tunable), or one with initial='exact' and a start value"
        )


def initial_settable(var: Any) -> bool:
    """Whether a start value can be set on this variable before initialisation (FMI 2/3 rules)."""
    if var.variability == "constant" or var.causality == "independent":
        return False
    if var.causality == "parameter":
        return var.variability in ("fixed", "tunable")
    if var.causality == "input":
        return True
    return (var.initial in ("exact", "approx") and var.start is not None) or (
        var.initial is None and var.start is not None
    )
