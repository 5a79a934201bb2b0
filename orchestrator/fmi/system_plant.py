"""A system of FMUs (an .ssp file) behind the Plant API: the components and the master that steps them.

Each component is an FMU opened raw (:func:`~orchestrator.fmi.loader.open_fmu`: Co-Simulation or
Model Exchange through the project's adapters, its ``fixedInternalStepSize`` checked against the
communication step as for any plant) with its connectors as inputs and outputs. One plant step
from t_k to t_k + h is one step of the system's master (:data:`MASTERS`):

- ``jacobi``: every component steps from t_k with the values the connections carried at the end
  of the previous step: the other components' outputs at t_k and the system inputs as they were
  at the previous step (at the first step every connection carries 0.0); then every connection is
  applied. This is exactly the loop of FMPy's ``fmpy.ssp.simulation.simulate_ssp``, so a system
  input set at t_k reaches the components one step later, and a chain of n components adds n
  steps of delay.
- ``gauss-seidel``: the components step one after the other in a dependency order found from the
  connections (:func:`step_order`), each with the system inputs at t_k and the outputs its
  predecessors just produced, so a chain of direct feed-through adds no delay. A cycle of
  connections is cut at the inputs of a component without direct feed-through (that component
  sees the others' outputs at t_k); a cycle through direct feed-through only is an algebraic loop,
  refused at load with the loop named.

The plant's measurement is the system's output connectors (through an interface map, as for an
FMU); ``component.variable`` outputs may be added (``extra_outputs``).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Any

from fmpy.model_description import ModelDescription, ModelVariable

from agents.messages import DISTURBANCE_NAMES, MEASUREMENT_NAMES, Command
from orchestrator.common import close_matches
from orchestrator.fmi.inputs import fmu_value, is_discrete
from orchestrator.fmi.inspection import REAL_TYPES, inspect_fmu
from orchestrator.fmi.interface_map import Binding, InterfaceMap, check_against_model
from orchestrator.fmi.plant import Plant, PlantError, PlantNaNError
from orchestrator.fmi.ssp import ComponentSpec, SSPError, SystemDescription

log = logging.getLogger(__name__)

MASTERS = ("jacobi", "gauss-seidel")
DEFAULT_MASTER = "gauss-seidel"


def feedthrough(spec: ComponentSpec, md: Any) -> dict[str, set[str]]:
    """Input connector -> the output connectors of the component that depend on it directly (the
    modelDescription's ModelStructure; an output without a dependency list depends on every input)."""
    outs = {k.name for k in spec.outputs}
    deps: dict[str, set[str]] = {k.name: set() for k in spec.inputs}
    declared = {u.variable.name: u for u in (md.outputs or [])}
    for out in outs:
        unknown = declared.get(out)
        if unknown is None or unknown.dependencies is None:
            for i in deps:
                deps[i].add(out)
            continue
        names = {v.name for v in unknown.dependencies}
        for i in deps:
            if i in names:
                deps[i].add(out)
    return deps


def step_order(system: SystemDescription, direct: dict[str, dict[str, set[str]]]) -> list[int]:
    """The Gauss-Seidel order of the components (indices): a component after those whose outputs it
    reads, ties in SSD order. ``direct``: per component, :func:`feedthrough`. Raises SSPError naming
    an algebraic loop."""
    index = {c.name: i for i, c in enumerate(system.components)}
    edges: dict[int, set[int]] = {i: set() for i in index.values()}  # i -> components reading i
    ports: dict[tuple[int, str], list[tuple[int, str]]] = {}  # (comp, output) -> [(comp, input)]
    for lk in system.links:
        if lk.start.element is not None and lk.end.element is not None:
            a, b = index[lk.start.element], index[lk.end.element]
            edges[a].add(b)
            ports.setdefault((a, lk.start.name), []).append((b, lk.end.name))
    loop = _algebraic_loop(system, ports, direct)
    if loop:
        raise SSPError(
            f"{system.path}: an algebraic loop between components with direct feed-through: "
            f"{' -> '.join(loop)}; valid for gauss-seidel: a cycle through at least one component whose "
            f"outputs do not depend directly on the looped input (or master 'jacobi', which delays "
            f"every connection by one step)"
        )
    # cut cycles at the inputs without direct feed-through, then order (Kahn, SSD order for ties)
    cut = {
        (a, b)
        for (a, out), ends in ports.items()
        for b, inp in ends
        if not direct[system.components[b].name].get(inp) and _reaches(edges, b, a)
    }
    preds = {i: {a for a in edges if i in edges[a] and (a, i) not in cut and a != i} for i in edges}
    order: list[int] = []
    ready = sorted(i for i, p in preds.items() if not p)
    while ready:
        i = ready.pop(0)
        order.append(i)
        for j in sorted(edges[i]):
            if i in preds[j]:
                preds[j].discard(i)
                if not preds[j] and j not in order and j not in ready:
                    ready.append(j)
                    ready.sort()
    if len(order) < len(edges):  # a cycle left (all of it cut-free but not algebraic): SSD order
        order += [i for i in sorted(edges) if i not in order]
    return order


def _reaches(edges: dict[int, set[int]], start: int, goal: int) -> bool:
    seen, stack = set(), [start]
    while stack:
        i = stack.pop()
        if i == goal:
            return True
        if i not in seen:
            seen.add(i)
            stack.extend(edges[i])
    return False


def _algebraic_loop(
    system: SystemDescription, ports: dict[tuple[int, str], list[tuple[int, str]]], direct: dict
) -> list[str]:
    """A cycle of (output -> input, input -> output through direct feed-through), as connector
    paths; [] when there is none."""
    names = [c.name for c in system.components]
    graph: dict[tuple[int, str], list[tuple[int, str]]] = {}
    for (a, out), ends in ports.items():
        for b, inp in ends:
            graph.setdefault((a, out), []).extend((b, o) for o in sorted(direct[names[b]].get(inp, ())))
    state: dict[tuple[int, str], int] = {}
    path: list[tuple[int, str]] = []

    def visit(node: tuple[int, str]) -> list[tuple[int, str]]:
        state[node] = 1
        path.append(node)
        for nxt in graph.get(node, ()):
            if state.get(nxt) == 1:
                return [*path[path.index(nxt) :], nxt]
            if nxt not in state:
                found = visit(nxt)
                if found:
                    return found
        path.pop()
        state[node] = 2
        return []

    for node in sorted(graph):
        if node not in state:
            cycle = visit(node)
            if cycle:
                return [f"{names[c]}.{o}" for c, o in cycle]
    return []


def system_model_description(system: SystemDescription, component_mds: Sequence[Any]) -> ModelDescription:
    """A modelDescription of the system as one FMU, for interface maps: the system's connectors as
    inputs and outputs, every component variable as ``component.variable`` (its causality kept)."""
    md = ModelDescription()
    md.fmiVersion = "2.0"
    md.modelName = system.name
    vr = 0
    for k in system.inputs + system.outputs:
        md.modelVariables.append(
            ModelVariable(
                name=k.name, valueReference=vr, type="Real", causality=k.kind, variability="continuous"
            )
        )
        vr += 1
    for spec, cmd in zip(system.components, component_mds, strict=True):
        for v in cmd.modelVariables:
            var = ModelVariable(
                name=f"{spec.name}.{v.name}",
                valueReference=vr,
                type=v.type,
                causality="local" if v.causality in ("input", "output") else v.causality,
                variability=v.variability,
                initial=v.initial,
            )
            var.start = v.start
            md.modelVariables.append(var)
            vr += 1
    return md


def _own_names(spec: ComponentSpec, md: Any, system: str) -> dict[str, Any]:
    """The component's bound parameters by FMU variable name: a name written with the component's
    path in front (``hull.M`` in a set bound to ``hull``, as FMPy's parameter sets name them) that is
    not itself a variable is taken as the variable after the path."""
    by_name = {v.name: v for v in md.modelVariables}
    out: dict[str, Any] = {}
    for key, value in spec.parameters.items():
        own = key[len(spec.name) + 1 :] if key.startswith(spec.name + ".") else None
        name = own if key not in by_name and own in by_name else key
        var = by_name.get(name)
        out[name] = _checked_binding(spec, var, name, value, system) if var is not None else value
    return out


def ssp_type(var: Any) -> str:
    """An FMU variable's type in SSP's terms: Real (Real, Float64, Float32), Integer (Integer and
    every Int / UInt), else its own (Boolean, Enumeration, String ...)."""
    if var.type in REAL_TYPES:
        return "Real"
    return "Integer" if var.type.startswith(("Int", "UInt")) else var.type


_BOUND_FITS = {
    "Real": ("Real", "Integer"),
    "Integer": ("Integer",),
    "Enumeration": ("Integer", "Enumeration"),  # an item's value, or (SSV) its name
    "Boolean": ("Boolean",),
}
"""The types of bound value each variable type takes (an Integer is exact for a Real)."""


def _checked_binding(spec: ComponentSpec, var: Any, name: str, value: Any, system: str) -> Any:
    """A bound value for the FMU variable ``var``: of its type (a Boolean for a Real, a Real for an
    Integer are refused; an Integer for a Real is exact) and, for a Real given with a unit, in the
    variable's unit (values are not converted: a unit the variable does not declare is refused)."""
    vtype = ssp_type(var)
    given = (
        "Boolean"
        if isinstance(value, bool)
        else "Integer"
        if isinstance(value, int)
        else "Enumeration"
        if isinstance(value, str)
        else "Real"
    )
    where = getattr(value, "where", None) or f"{system}: component {spec.name!r}: parameter {name!r}"
    if given not in _BOUND_FITS.get(vtype, (given,)):
        raise SSPError(
            f"{where}: a {given} value for the FMU's {var.type} variable {name!r}; valid: a {vtype}"
        )
    unit = getattr(value, "unit", None)
    if unit is not None:
        declared = var.unit or (var.declaredType.unit if var.declaredType is not None else None)
        if declared != unit:
            raise SSPError(
                f"{where}: unit {unit!r}, but the FMU variable {name!r} is in {declared or 'no unit'}; "
                f"valid: the value in the variable's unit, given without a unit or with unit={declared!r} "
                "(parameter values are not converted between units)"
            )
        return float(value)
    return value


def _carried_before(var: Any) -> Any:
    """What a connection carries into the input ``var`` before the first step: 0.0 (as FMPy's
    master), or the variable's start value when it takes no 0.0 (an enumeration without an item 0,
    a minimum above 0)."""
    if var is None:
        return 0.0
    try:
        fmu_value(var, 0.0, var.name)
        return 0.0
    except ValueError:
        pass
    try:
        return fmu_value(var, var.start, var.name) if var.start is not None else 0.0
    except ValueError:
        return 0.0


class SystemPlant(Plant):
    """The components of an SSP system stepped by one master; raw (``imap`` None: ``measure()``
    gives ``output_names``, ``advance()`` takes ``input_names``) or through an interface map."""

    def __init__(
        self,
        system: SystemDescription,
        imap: InterfaceMap | None,
        *,
        name: str,
        step: float,
        master: str = DEFAULT_MASTER,
        parameters: dict[str, Any] | None = None,
        initial_state: dict[str, float] | None = None,
        start_time: float = 0.0,
        extra_outputs: Sequence[str] = (),
        open_component: Any,
        **component_kwargs: Any,
    ) -> None:
        self.system, self.imap, self.name, self.master = system, imap, name, master
        if master not in MASTERS:
            system.close()
            raise PlantError(f"plant {name!r}: master {master!r} is invalid; valid: {', '.join(MASTERS)}")
        self.h = float(step)
        self.time = float(start_time)
        self.components: list[Plant] = []
        try:
            infos = [self._inspect(c) for c in system.components]
            mds = [i.model_description for i in infos]
            self.model_description = system_model_description(system, mds)
            self._component_mds = mds
            starts = self._start_values(parameters or {}, initial_state or {})
            extra = self._extra_outputs(extra_outputs)
            direct = {c.name: feedthrough(c, md) for c, md in zip(system.components, mds, strict=True)}
            self.order = step_order(system, direct) if master == "gauss-seidel" else list(range(len(mds)))
            if imap is not None:
                check_against_model(imap, self.model_description, fmu_name=system.path.name)
            override = component_kwargs.pop("interface", "auto")
            for i, spec in enumerate(system.components):
                self._check_connectors(spec, mds[i])
                values = {**_own_names(spec, mds[i], str(system.path)), **starts.get(spec.name, {})}
                self.components.append(
                    self._open(
                        open_component,
                        spec,
                        step=step,
                        name=f"{name}.{spec.name}",
                        interface=spec.interface if override == "auto" else override,
                        outputs=[k.name for k in spec.outputs] + extra.get(spec.name, []),
                        inputs=[k.name for k in spec.inputs],
                        parameters=values,
                        start_time=start_time,
                        **component_kwargs,
                    )
                )
            self._wire(extra)
        except BaseException:
            self.close()
            raise

    # ---- set-up

    def _open(self, open_component: Any, spec: ComponentSpec, **kwargs: Any) -> Plant:
        """A component opened raw; its errors name the system and the component, not the temporary file."""
        try:
            return open_component(spec.fmu, **kwargs)
        except PlantError as e:
            text = str(e).replace(str(spec.fmu), spec.source)
            raise SSPError(f"{self.system.path}: component {spec.name!r} ({spec.source}): {text}") from e

    def _inspect(self, spec: ComponentSpec) -> Any:
        """inspect_fmu of a component, its errors naming the system and the component's member."""
        try:
            return inspect_fmu(spec.fmu)
        except PlantError as e:
            text = str(e).replace(str(spec.fmu), spec.source)
            raise SSPError(f"{self.system.path}: component {spec.name!r} ({spec.source}): {text}") from e

    def _where(self) -> str:
        return f"plant {self.name!r} ({self.system.path.name})"

    def _check_connectors(self, spec: ComponentSpec, md: Any) -> None:
        by_name = {v.name: v for v in md.modelVariables}
        fmu = f"{self.system.path}: component {spec.name!r} ({spec.source})"
        for k in spec.inputs + spec.outputs:
            var = by_name.get(k.name)
            if var is None:
                raise SSPError(
                    f"{fmu}: connector {k.name!r} is not a variable of the FMU (an unknown connector); "
                    f"close matches: {close_matches(k.name, list(by_name))}"
                )
            want = ("input",) if k.kind == "input" else ("output", "calculatedParameter", "local")
            if var.causality not in want:
                raise SSPError(
                    f"{fmu}: connector {k.name!r} has kind {k.kind} but the FMU variable's causality is "
                    f"{var.causality}; valid: kind input for FMU inputs, output for FMU outputs"
                )
            vtype = ssp_type(var)
            if k.type and k.type != vtype:
                raise SSPError(
                    f"{fmu}: connector {k.name!r} is declared {k.type} but the FMU variable is {var.type} "
                    f"(a type mismatch); valid: the variable's own type"
                )
            unit = var.unit or (var.declaredType.unit if var.declaredType is not None else None)
            if k.unit and unit and k.unit != unit:  # the conversions would scale values the FMU never had
                raise SSPError(
                    f"{fmu}: connector {k.name!r} is declared in {k.unit!r} but the FMU variable is in "
                    f"{unit!r}; valid: the variable's own unit (a connection converts between its ends' "
                    "units, the connector's must be the FMU's)"
                )
        inputs = [v.name for v in md.modelVariables if v.causality == "input"]
        for name in spec.unconnected:  # input connectors left at their start values: FMU inputs too
            var = by_name.get(name)
            if var is None or var.causality != "input":
                what = "is not a variable of the FMU" if var is None else f"is the FMU's {var.causality}"
                raise SSPError(
                    f"{fmu}: input connector {name!r} {what} (an unknown connector); close matches "
                    f"among its inputs: {close_matches(name, inputs)}"
                )

    def _start_values(self, parameters: dict[str, Any], initial: dict[str, float]) -> dict[str, dict]:
        """Scenario parameters (``component.variable`` or map aliases) and the canonical initial
        state (the map's [initial]) as component -> variable -> value."""
        out: dict[str, dict[str, Any]] = {}
        aliases = self.imap.parameters if self.imap else {}
        for key, value in parameters.items():
            b = aliases.get(key)
            comp, var = self._split(b.variable if b else key, "parameter")
            out.setdefault(comp, {})[var] = b.to_fmu(float(value)) if b else value
        for key, value in initial.items():
            if self.imap is None or key not in MEASUREMENT_NAMES or key not in self.imap.initial:
                raise PlantError(
                    f"{self._where()}: initial_state {key!r} needs an [initial] entry in the interface map "
                    f"naming a component parameter ('component.variable'); valid keys: "
                    f"{sorted(self.imap.initial) if self.imap else []}"
                )
            b = self.imap.initial[key]
            comp, var = self._split(b.variable, "initial_state")
            out.setdefault(comp, {})[var] = b.to_fmu(float(value))
        return out

    def _split(self, dotted: str, label: str) -> tuple[str, str]:
        names = sorted((c.name for c in self.system.components), key=len, reverse=True)
        for n in names:
            if dotted.startswith(n + "."):
                return n, dotted[len(n) + 1 :]
        raise PlantError(
            f"{self._where()}: {label} {dotted!r} is not 'component.variable' for a component of the "
            f"system; components: {sorted(names)}"
        )

    def _extra_outputs(self, extra: Sequence[str]) -> dict[str, list[str]]:
        out: dict[str, list[str]] = {}
        for dotted in extra:
            comp, var = self._split(dotted, "output")
            out.setdefault(comp, []).append(var)
        self.extra_names = list(extra)
        return out

    def _wire(self, extra: dict[str, list[str]]) -> None:
        """Slots: every component output, then the system inputs; each link reads one slot."""
        comps = self.system.components
        self._out_slot: dict[tuple[str | None, str], int] = {}
        n = 0
        self._base: list[int] = []
        for spec, plant in zip(comps, self.components, strict=True):
            self._base.append(n)
            for name in plant.output_names:
                self._out_slot[(spec.name, name)] = n
                n += 1
        self._first_input_slot = n
        for k in self.system.inputs:
            self._out_slot[(None, k.name)] = n
            n += 1
        self._values = [0.0] * n
        by_end = {lk.end.path: lk for lk in self.system.links}
        self._feeds: list[list[tuple[int, float, float]]] = []
        for spec in comps:
            self._feeds.append([self._feed(by_end[k.path]) for k in spec.inputs])
        self._sys_out = [self._feed(by_end[k.path]) for k in self.system.outputs]
        self._extra_slots = [
            self._out_slot[(c, v)] for dotted in self.extra_names for c, v in [self._split(dotted, "output")]
        ]
        self.output_names = tuple(k.name for k in self.system.outputs) + tuple(self.extra_names)
        self.input_names = tuple(k.name for k in self.system.inputs)
        # jacobi: what the connections carry into each component (FMPy: 0.0 before the first step;
        # an input that takes no 0.0, an enumeration without an item 0 say, its start value)
        variables = [{v.name: v for v in md.modelVariables} for md in self._component_mds]
        self._latched = [
            [_carried_before(variables[i].get(k.name)) for k in spec.inputs] for i, spec in enumerate(comps)
        ]
        index = {c.name: i for i, c in enumerate(comps)}
        # per system input, the component input variables it drives (None: a connector the FMU lacks)
        self._driven = [
            [
                variables[index[lk.end.element]].get(lk.end.name)
                for lk in self.system.links
                if (lk.start.element, lk.start.name) == (None, k.name) and lk.end.element in index
            ]
            for k in self.system.inputs
        ]
        for k, driven in zip(self.system.inputs, self._driven, strict=True):  # what it drives takes first
            values = [_carried_before(v) for v in driven]
            self._values[self._out_slot[(None, k.name)]] = next((v for v in values if v != 0.0), 0.0)
        s0 = self._first_input_slot
        self.input_defaults = tuple(self._values[s0 : s0 + len(self.system.inputs)])
        self._latched_out = [0.0] * len(self._sys_out)
        for i, plant in enumerate(self.components):
            self._store(i, plant.measure())
        if self.master == "gauss-seidel":
            self._propagate()
        if self.imap is not None:
            self._bind_map()
        self._read()

    def _propagate(self) -> None:
        """Gauss-Seidel at the start: in step order, each component's inputs set from what drives
        them (system inputs 0), so feed-through outputs hold at t0 (a sensor shows the initial state)."""
        vals = self._values
        for i in self.order:
            feeds = self._feeds[i]
            if feeds:
                self.components[i].set_inputs([f * vals[s] + o for s, f, o in feeds])
                self._store(i, self.components[i].measure())

    def set_inputs(self, inputs: Sequence[float]) -> None:
        """The system inputs set between two steps (at the start time, before the first step).
        Gauss-Seidel: propagated through the components in step order, so feed-through outputs show
        them; Jacobi: as FMPy's master, the components see them from the first step on."""
        if len(inputs) != len(self.input_names):
            raise PlantError(f"{self._where()}: {len(inputs)} input values; valid: {len(self.input_names)}")
        s0 = self._first_input_slot
        self._values[s0 : s0 + len(inputs)] = inputs
        if self.master == "gauss-seidel":
            self._propagate()
        self._read()

    def discrete_inputs(self) -> list[bool]:
        """Per system input (``input_names`` order): whether it is discrete, so held between two
        rows of an input file and never interpolated: declared Integer, Boolean or Enumeration, or
        connected to a discrete input of a component."""
        return [
            bool(k.type and k.type != "Real") or any(v is not None and is_discrete(v) for v in driven)
            for k, driven in zip(self.system.inputs, self._driven, strict=True)
        ]

    def _feed(self, link: Any) -> tuple[int, float, float]:
        return self._out_slot[(link.start.element, link.start.name)], link.factor, link.offset

    def _store(self, i: int, values: Sequence[float]) -> None:
        base = self._base[i]
        self._values[base : base + len(values)] = values

    def _bind_map(self) -> None:
        imap = self.imap
        names = list(self.input_names)
        self._meas_index = [self.output_names.index(b.variable) for b in imap.measurement]
        self._meas_bindings = list(imap.measurement)
        bindings = list(imap.command) + [
            imap.disturbance[d] for d in DISTURBANCE_NAMES if d in imap.disturbance
        ]
        self._in_bindings: list[Binding] = bindings
        self._in_index = [names.index(b.variable) for b in bindings]
        self._dist_index = [i for i, d in enumerate(DISTURBANCE_NAMES) if d in imap.disturbance]
        self._dist_missing = [i for i, d in enumerate(DISTURBANCE_NAMES) if d not in imap.disturbance]

    # ---- stepping

    def advance(self, t: float, h: float, inputs: Sequence[float]) -> None:
        if len(inputs) != len(self.input_names):
            raise PlantError(
                f"{self._where()}: {len(inputs)} input values; valid: {len(self.input_names)} "
                f"({', '.join(self.input_names)})"
            )
        vals = self._values
        s0 = self._first_input_slot
        if self.master == "jacobi":
            for i, plant in enumerate(self.components):
                plant.advance(t, h, self._latched[i])
            for i, plant in enumerate(self.components):
                self._store(i, plant.measure())
            vals[s0 : s0 + len(inputs)] = inputs
            self._latched = [[f * vals[s] + o for s, f, o in feeds] for feeds in self._feeds]
            self._latched_out = [f * vals[s] + o for s, f, o in self._sys_out]
        else:
            vals[s0 : s0 + len(inputs)] = inputs
            for i in self.order:
                plant = self.components[i]
                plant.advance(t, h, [f * vals[s] + o for s, f, o in self._feeds[i]])
                self._store(i, plant.measure())
        self.time = t + h
        self._read()

    def _read(self) -> None:
        vals = self._values
        if self.master == "jacobi":
            # a system output fed by a component reads it after the step (FMPy applies that
            # connection after stepping); one fed by a system input reads the latched value
            outs = [
                f * vals[s] + o if s < self._first_input_slot else latched
                for (s, f, o), latched in zip(self._sys_out, self._latched_out, strict=True)
            ]
        else:
            outs = [f * vals[s] + o for s, f, o in self._sys_out]
        raw = outs + [vals[s] for s in self._extra_slots]
        self._raw = tuple(raw)
        if self.imap is None:
            self._measurement = self._raw
            return
        m = tuple(b.to_canonical(raw[j]) for b, j in zip(self._meas_bindings, self._meas_index, strict=True))
        for name, v in zip(MEASUREMENT_NAMES, m, strict=True):
            if v != v or v in (float("inf"), float("-inf")):
                raise PlantNaNError(f"{self._where()}: output {name} is {v} at t = {self.time:.6g} s")
        self._measurement = m

    def measure(self) -> tuple[float, ...]:
        return self._measurement

    def raw_outputs(self) -> tuple[float, ...]:
        """The system outputs (and extra component outputs) in ``output_names`` order."""
        return self._raw

    def step(self, t: float, h: float, command: Command, disturbance: Sequence[float]) -> None:
        if self.imap is None:
            raise PlantError(f"{self._where()}: opened without an interface map; use advance()")
        if len(disturbance) != 5:
            raise PlantError(f"{self._where()}: disturbance has {len(disturbance)} values; valid: 5")
        for i in self._dist_missing:
            if disturbance[i] != 0.0:
                raise PlantError(
                    f"{self._where()}: disturbance {DISTURBANCE_NAMES[i]} = {disturbance[i]!r} at t = "
                    f"{self.time:g} s, but the map {self.imap.source} does not map it; valid: 0"
                )
        canonical = [command.tau_u, command.tau_q, command.tau_r, *[disturbance[i] for i in self._dist_index]]
        inputs = list(self.input_defaults)  # an unmapped system input: 0.0, or what it drives takes
        for b, j, v in zip(self._in_bindings, self._in_index, canonical, strict=True):
            inputs[j] = b.to_fmu(v)
        self.advance(t, h, inputs)

    # ---- parameters during the run: component.variable (or a map alias)

    def _target(self, name: str) -> tuple[int, str, Any]:
        aliases = self.imap.parameters if self.imap else {}
        b = aliases.get(name)
        comp, var = self._split(b.variable if b else name, "set_parameter")
        i = [c.name for c in self.system.components].index(comp)
        return i, var, (lambda v: b.to_fmu(v) if b else v)

    def check_parameter(self, name: str, value: float) -> None:
        i, var, conv = self._target(name)
        self.components[i].check_parameter(var, conv(value))

    def set_parameter(self, name: str, value: float) -> None:
        i, var, conv = self._target(name)
        self.components[i].set_parameter(var, conv(value))
        self._store(i, self.components[i].measure())
        self._read()

    def close(self) -> None:
        comps, self.components = getattr(self, "components", []), []
        for c in comps:
            try:
                c.close()
            except Exception as e:
                log.debug("%s: closing a component failed: %s", self._where(), e)
        self.system.close()  # the extracted archive (idempotent)
