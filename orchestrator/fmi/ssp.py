"""Reading an SSP file (System Structure and Parameterization, SSP 1.0 / 2.0) into a flat system.

The SystemStructure.ssd and its parameter sets (.ssv) are parsed by FMPy's ``fmpy.ssp.ssd``
(``read_ssd``, ``read_ssv``: the elements, components, connectors, connections, parameter
bindings, nested systems). FMPy's parser keeps neither a connector's type and unit nor a
connection's transformation (it looks for the transformation in the wrong namespace), nor the
SSD's DefaultExperiment: those few things are read here from the same XML with lxml
(:func:`_xml_extras`). On that, :func:`read_system`

- flattens nested systems: a component is named by its path (``sub.hull``); a connection through a
  sub-system's connector is traced back to the output (or system input) that drives it;
- checks every connection: both ends exist (element and connector), the start is an output of a
  component or an input of the system, the end an input of a component or an output of the
  system, the types agree, every component input and system output is driven exactly once;
- resolves a connection's ssc:LinearTransformation and the unit conversion between its ends;
- collects the parameter bindings (inline or referenced .ssv; names relative to the bound
  element, ``prefix`` removed) into per-component start values.

What it refuses (each with the file, the element and what is valid): no SystemStructure.ssd, XML
that is not well formed or not valid against the SSP schema, a component that is not an FMU
(``type`` other than application/x-fmu-sharedlibrary, e.g. a nested .ssp) or whose source is not
in the archive, SignalDictionaries, parameter mappings (.ssm), mapping transformations (Boolean,
Integer, Enumeration), connections to or from parameter connectors, ``inout`` connectors.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import shutil
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fmpy.ssp import ssd as fssd
from lxml import etree

from orchestrator.common import close_matches
from orchestrator.fmi.inspection import MAX_UNPACKED_BYTES, MAX_XML_BYTES
from orchestrator.fmi.plant import PlantError

log = logging.getLogger(__name__)

NS = fssd.ns
FMU_TYPES = ("application/x-fmu-sharedlibrary", None)  # no type: SSP's default is an FMU
IMPLEMENTATIONS = {"any": "auto", "CoSimulation": "cs", "ModelExchange": "me", None: "auto"}
UNSUPPORTED_TRANSFORMATIONS = (
    "BooleanMappingTransformation",
    "IntegerMappingTransformation",
    "EnumerationMappingTransformation",
)


class SSPError(PlantError):
    """An SSP file auv-cosim cannot run; the message names the file, the element and what is valid."""


@dataclass(frozen=True)
class Connector:
    """A connector of the root system (``element`` None) or of a component (``element`` its path)."""

    element: str | None
    name: str
    kind: str  # input | output | parameter | calculatedParameter
    type: str | None = None  # Real | Integer | Boolean | String | Enumeration | Binary; None: untyped
    unit: str | None = None

    @property
    def path(self) -> str:
        return self.name if self.element is None else f"{self.element}.{self.name}"


@dataclass(frozen=True)
class Link:
    """A resolved connection: ``end = factor * start + offset`` (transformation and unit conversion)."""

    start: Connector
    end: Connector
    factor: float = 1.0
    offset: float = 0.0


@dataclass
class ComponentSpec:
    name: str  # path in the system, e.g. "hull" or "sub.hull"
    source: str  # the archive member, e.g. "resources/hull.fmu"
    fmu: Path  # the extracted FMU file
    interface: str  # auto | cs | me (the SSD's implementation attribute)
    inputs: list[Connector] = field(default_factory=list)
    outputs: list[Connector] = field(default_factory=list)
    parameters: dict[str, Any] = field(default_factory=dict)  # FMU variable -> start value (bindings)
    unconnected: list[str] = field(default_factory=list)  # input connectors left at their start values


@dataclass
class SystemDescription:
    """A system flattened for stepping (``close()`` removes the extracted archive)."""

    path: Path
    name: str
    version: str
    inputs: list[Connector]
    outputs: list[Connector]
    components: list[ComponentSpec]
    links: list[Link]
    parameter_sets: list[str]  # the .ssv members of the archive
    default_experiment: dict[str, float]  # startTime / stopTime / stepSize, when the SSD gives them
    annotations: list[str]
    tmp: Path

    def component(self, name: str) -> ComponentSpec:
        for c in self.components:
            if c.name == name:
                return c
        raise SSPError(f"{self.path}: no component {name!r}; valid: {[c.name for c in self.components]}")

    def close(self) -> None:
        shutil.rmtree(self.tmp, ignore_errors=True)


def _open_archive(path: Path) -> zipfile.ZipFile:
    if not path.is_file():
        raise SSPError(f"{path}: SSP file not found (expected a .ssp zip archive)")
    try:
        zf = zipfile.ZipFile(path)
    except zipfile.BadZipFile as e:
        raise SSPError(
            f"{path}: not a zip archive ({e}); an .ssp file is a zip with SystemStructure.ssd"
        ) from e
    if "SystemStructure.ssd" not in zf.namelist():
        names = [n for n in zf.namelist() if n.endswith(".ssd")]
        zf.close()
        raise SSPError(
            f"{path}: no SystemStructure.ssd at the archive's root"
            + (f" (found {names}: only the default SystemStructure.ssd is read)" if names else "")
        )
    ssd, total = zf.getinfo("SystemStructure.ssd").file_size, sum(i.file_size for i in zf.infolist())
    for what, size, limit in (
        ("SystemStructure.ssd unpacks to", ssd, MAX_XML_BYTES),
        ("the archive unpacks to", total, MAX_UNPACKED_BYTES),
    ):
        if size > limit:  # a zip's declared sizes bound what reading its members gives
            zf.close()
            raise SSPError(f"{path}: {what} {size} bytes, more than the {limit // 1024**2} MiB an .ssp may")
    return zf


def _parse_ssd(path: Path, zf: zipfile.ZipFile) -> tuple[Any, Any]:
    """(FMPy's SystemStructureDescription, the lxml root) of the archive's SystemStructure.ssd."""
    try:
        root = etree.fromstring(zf.read("SystemStructure.ssd"))
    except etree.XMLSyntaxError as e:
        raise SSPError(f"{path}: SystemStructure.ssd is not well-formed XML: {e}") from e
    if root.tag != f"{{{NS['ssd']}}}SystemStructureDescription":
        raise SSPError(
            f"{path}: SystemStructure.ssd: root element {root.tag!r}; valid: ssd:SystemStructureDescription "
            f"(namespace {NS['ssd']})"
        )
    version = root.get("version", "")
    # FMPy's schema is SSP 1.0's: an SSP 1.x SystemStructure.ssd is validated against it, a 2.0 one is
    # not (its elements are checked below, as they are used). FMPy would also validate every .ssv it
    # reads against SSV 1.0, even with validate=False; tools write SSV files of other versions, so
    # only the SSD is validated (the values of an .ssv are checked when they are used).
    try:
        if version.startswith("1."):
            fssd.validate_tree(root, "SystemStructureDescription.xsd")
        with _no_schema_checks():
            desc = fssd.read_ssd(str(path), validate=False)
    except KeyError as e:  # a referenced .ssv / .ssm / signal dictionary missing from the archive
        said = str(e.args[0]) if e.args else str(e)  # zipfile's: "There is no item named 'x' in the archive"
        member = said.split("'")[1] if said.count("'") >= 2 else said
        raise SSPError(
            f"{path}: SystemStructure.ssd refers to {member!r}, which is not in the archive "
            "(a missing resource); valid: a member of the .ssp, e.g. resources/<name>.ssv"
        ) from e
    except etree.XMLSyntaxError as e:
        raise SSPError(f"{path}: a parameter file referenced by SystemStructure.ssd is not XML: {e}") from e
    except Exception as e:  # FMPy raises a bare Exception listing the schema violations
        text = str(e).replace("Failed to validate SystemStructure.ssd:", "").strip()
        raise SSPError(f"{path}: SystemStructure.ssd is not valid SSP {version} (schema): {text}") from e
    return desc, root


@contextlib.contextmanager
def _no_schema_checks() -> Any:
    """FMPy's parser with its schema validation (fmpy.ssp.ssd.validate_tree) switched off."""
    saved = fssd.validate_tree
    fssd.validate_tree = lambda *_: None
    try:
        yield
    finally:
        fssd.validate_tree = saved


def _xml_extras(root: Any) -> tuple[dict[str, tuple[str | None, str | None]], list[Any], dict[str, float]]:
    """What FMPy's parser drops: connector (type, unit) by path, each component's implementation
    attribute (key ``<component path>\\0implementation``, value (None, attribute)), the ssd:Connection
    elements in document order per system path, the DefaultExperiment."""
    types: dict[str, tuple[str | None, str | None]] = {}
    connections: list[tuple[str, Any]] = []

    def walk(system: Any, prefix: str) -> None:
        for c in system.findall("ssd:Connectors/ssd:Connector", NS):
            types[prefix + c.get("name")] = _connector_type(c)
        for elem in system.findall("ssd:Elements/*", NS):
            name = elem.get("name")
            if elem.tag == f"{{{NS['ssd']}}}System":
                walk(elem, f"{prefix}{name}.")
            else:
                for c in elem.findall("ssd:Connectors/ssd:Connector", NS):
                    types[f"{prefix}{name}.{c.get('name')}"] = _connector_type(c)
                types[f"{prefix}{name}\0implementation"] = (None, elem.get("implementation"))
        for c in system.findall("ssd:Connections/ssd:Connection", NS):
            connections.append((prefix, c))

    system = root.find("ssd:System", NS)
    walk(system, "")
    experiment: dict[str, float] = {}
    de = root.find("ssd:DefaultExperiment", NS)
    if de is not None:
        for k in ("startTime", "stopTime"):
            if de.get(k) is not None:
                experiment[k] = float(de.get(k))
    for master in root.iter(f"{{{NS['ssd']}}}FixedStepMaster"):
        if master.get("stepSize") is not None:
            experiment.setdefault("stepSize", float(master.get("stepSize")))
    return types, connections, experiment


def _connector_type(c: Any) -> tuple[str | None, str | None]:
    for t in ("Real", "Float64", "Float32", "Integer", "Int32", "Boolean", "String", "Enumeration", "Binary"):
        e = c.find(f"ssc:{t}", NS)
        if e is not None:
            return ("Real" if t.startswith("Float") else "Integer" if t == "Int32" else t), e.get("unit")
    return None, None


def read_system(path: Path | str, *, strict: bool = False) -> SystemDescription:
    """Read and check an .ssp file; the FMUs are extracted to a temporary directory (``close()``).
    A component input connected to nothing keeps the FMU's start value (a warning); ``strict``
    refuses it."""
    path = Path(path)
    zf = _open_archive(path)
    tmp = Path(tempfile.mkdtemp(prefix="ssp-"))
    try:
        with zf:
            desc, root = _parse_ssd(path, zf)
            members = set(zf.namelist())
            types, xml_connections, experiment = _xml_extras(root)
            reader = _Flattener(path, zf, members, types, tmp)
            reader.strict = strict
            reader.system(desc.system, "")
            links = reader.resolve(xml_connections)
            units = {u.name: u for u in desc.units}
            links = [_with_units(path, lk, units, reader.no_unit_conversion) for lk in links]
            parameter_sets = sorted(n for n in members if n.lower().endswith(".ssv"))
            annotations = [a.get("type", "") for a in root.iter(f"{{{NS['ssc']}}}Annotation")]
        return SystemDescription(
            path=path,
            name=desc.name or desc.system.name or path.stem,
            version=desc.version or "",
            inputs=reader.root_inputs,
            outputs=reader.root_outputs,
            components=reader.components,
            links=links,
            parameter_sets=parameter_sets,
            default_experiment=experiment,
            annotations=annotations,
            tmp=tmp,
        )
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


class _Flattener:
    """Walks FMPy's System tree: components by path, connectors, parameter bindings."""

    strict = False  # refuse a component input connected to nothing

    def __init__(self, path: Path, zf: zipfile.ZipFile, members: set[str], types: dict, tmp: Path) -> None:
        self.path, self.zf, self.members, self.types, self.tmp = path, zf, members, types, tmp
        self.copied: dict[str, Path] = {}  # archive member -> its copy in tmp
        self.components: list[ComponentSpec] = []
        self.connectors: dict[str, Connector] = {}  # path -> connector (components, root, sub-systems)
        self.relays: set[str] = set()  # sub-system connector paths
        self.root_inputs: list[Connector] = []
        self.root_outputs: list[Connector] = []
        self.elements: dict[str, set[str]] = {}  # system prefix -> element names in it
        self.system_bindings: list[tuple[str, Any]] = []  # (system prefix, binding)
        self.no_unit_conversion: set[str] = set()  # ends of connections with suppressUnitConversion
        self.connector_values: dict[str, Any] = {}  # system parameter connector -> its bound value
        self.parameter_links: list[tuple[str, str]] = []  # parameter connections (start, end)

    def where(self, element: str) -> str:
        return f"{self.path}: SystemStructure.ssd: {element}"

    def system(self, system: Any, prefix: str) -> None:
        label = f"system {prefix[:-1]!r}" if prefix else f"system {system.name!r}"
        for c in system.connectors:
            conn = self._connector(None if not prefix else prefix[:-1], c, label)
            if prefix:
                self.relays.add(conn.path)
            elif conn.kind == "input":
                self.root_inputs.append(conn)
            elif conn.kind == "output":
                self.root_outputs.append(conn)
        for b in system.parameterBindings:
            self.system_bindings.append((prefix, b))
        self.elements[prefix] = set()
        for e in system.elements:
            if isinstance(e, fssd.SignalDictionaryReference):
                raise SSPError(
                    f"{self.where(label)}: ssd:SignalDictionaryReference {e.name!r}: signal dictionaries are "
                    f"not supported; valid: connections between connectors"
                )
            if e.name in self.elements[prefix]:
                raise SSPError(
                    f"{self.where(label)}: two elements are named {e.name!r}; valid: a name of its own for "
                    "each element of a system (connections name them)"
                )
            self.elements[prefix].add(e.name)
            if isinstance(e, fssd.System):
                self.system(e, f"{prefix}{e.name}.")
            else:
                self.component(e, prefix)
        if system.signalDictionaries:
            raise SSPError(
                f"{self.where(label)}: ssd:SignalDictionaries are not supported; valid: connections between "
                f"connectors"
            )

    def _connector(self, element: str | None, c: Any, label: str) -> Connector:
        full = c.name if element is None else f"{element}.{c.name}"
        if c.kind not in ("input", "output", "parameter", "calculatedParameter"):
            raise SSPError(
                f"{self.where(label)}: connector {c.name!r} has kind {c.kind!r}; valid: input, output, "
                f"parameter, calculatedParameter"
            )
        ctype, unit = self.types.get(full, (None, None))
        conn = Connector(element, c.name, c.kind, ctype, unit)
        self.connectors[full] = conn
        return conn

    def component(self, c: Any, prefix: str) -> None:
        name = prefix + c.name
        label = f"component {name!r}"
        if c.type not in FMU_TYPES:
            raise SSPError(
                f"{self.where(label)}: type {c.type!r}: only FMU components run; valid: "
                f"application/x-fmu-sharedlibrary (a nested system goes inline as ssd:System)"
            )
        source = (c.source or "").strip()
        member = os.path.normpath(source).replace(os.sep, "/") if source else ""
        if not source or source.startswith(("/", "file:", "http:", "https:")) or member.startswith(".."):
            raise SSPError(
                f"{self.where(label)}: source {c.source!r}: valid: a path inside the .ssp archive, e.g. "
                f"'resources/{c.name}.fmu'"
            )
        if member not in self.members:
            fmus = sorted(n for n in self.members if n.endswith(".fmu"))
            raise SSPError(
                f"{self.where(label)}: source {source!r} is not in the archive (a missing resource); "
                f"FMUs in it: {fmus or 'none'}"
            )
        implementation = self.types.get(f"{name}\0implementation", (None, c.implementation))[1]
        if implementation not in IMPLEMENTATIONS:
            raise SSPError(
                f"{self.where(label)}: implementation {implementation!r}; valid: any, CoSimulation, "
                f"ModelExchange"
            )
        target = self.copied.get(member)  # a member several components use is copied once
        if target is None:
            target = self.tmp / f"{len(self.copied):03d}" / Path(member).name
            target.parent.mkdir()
            with self.zf.open(member) as src, target.open("wb") as dst:
                shutil.copyfileobj(src, dst)
            self.copied[member] = target
        spec = ComponentSpec(name, source, target, IMPLEMENTATIONS[implementation])
        for conn in c.connectors:
            k = self._connector(name, conn, label)
            if k.kind == "input":
                spec.inputs.append(k)
            elif k.kind in ("output", "calculatedParameter"):
                spec.outputs.append(k)
        for b in c.parameterBindings:
            spec.parameters.update(self._binding_values(b, label, ""))
        self.components.append(spec)

    def _binding_values(self, b: Any, label: str, prefix: str) -> dict[str, Any]:
        """The values of one ssd:ParameterBinding, names relative to the bound element."""
        if b.type not in (None, "application/x-ssp-parameter-set"):
            raise SSPError(
                f"{self.where(label)}: ParameterBinding type {b.type!r}; valid: "
                "application/x-ssp-parameter-set"
            )
        out: dict[str, Any] = {}
        for pset in b.parameterValues:
            for p in pset.parameters:
                name = p.name
                if b.prefix and name.startswith(b.prefix):
                    name = name[len(b.prefix) :]
                out[name] = _parameter_value(self.path, label, p)
        for mapping in b.parameterMapping:  # ssm:MappingEntry source (name in the set) -> target
            for entry in mapping.mappingEntries:
                if entry.source not in out:
                    continue
                value = out.pop(entry.source)
                t = entry.transformation
                if t is not None:
                    value = float(t.factor) * float(value) + float(t.offset)
                out[entry.target] = value
        return {prefix + k: v for k, v in out.items()}

    def apply_system_bindings(self) -> None:
        """Bindings on a system: ``component.variable`` names (relative to that system)."""
        by_name = {c.name: c for c in self.components}
        for prefix, b in self.system_bindings:
            label = f"system {prefix[:-1]!r}" if prefix else "the root system"
            for name, value in self._binding_values(b, label, prefix).items():
                comp = _owner(name, by_name)
                conn = self.connectors.get(name)
                if conn is not None and conn.kind in ("parameter", "input") and conn.element != name:
                    self.connector_values[name] = value  # a system's parameter connector
                    continue
                if comp is None:
                    raise SSPError(
                        f"{self.where(label)}: parameter {name!r} names no component variable; valid: "
                        f"'<component>.<variable>' with a component of {sorted(by_name)}"
                    )
                variable = name[len(comp.name) + 1 :]
                comp.parameters.setdefault(variable, value)  # the component's own binding wins

    def endpoint(self, prefix: str, element: str | None, connector: str, n: int, side: str) -> str:
        where = self.where(f"connection {n} ({side})")
        element = element or None  # startElement="" names the system itself, as no attribute does
        if not connector:
            raise SSPError(f"{where}: no {side}Connector attribute; valid: the name of a connector")
        if element is not None and element not in self.elements.get(prefix, ()):
            raise SSPError(
                f"{where}: element {element!r} does not exist in "
                f"{('system ' + repr(prefix[:-1])) if prefix else 'the root system'}; close matches: "
                f"{close_matches(element, sorted(self.elements.get(prefix, ())))}"
            )
        base = prefix + element + "." if element is not None else prefix
        full = base + connector
        if full not in self.connectors:
            known = [
                p[len(base) :] for p in self.connectors if p.startswith(base) and "." not in p[len(base) :]
            ]
            raise SSPError(
                f"{where}: {(element or 'the system')!r} has no connector {connector!r} (an unknown "
                f"connector); valid: {sorted(known)}"
            )
        return full

    def resolve(self, xml_connections: list[tuple[str, Any]]) -> list[Link]:
        self.apply_system_bindings()
        driven: dict[str, tuple[str, float, float, int]] = {}  # end path -> (start path, factor, offset, n)
        for n, (prefix, c) in enumerate(xml_connections, start=1):
            start = self.endpoint(prefix, c.get("startElement"), c.get("startConnector"), n, "start")
            end = self.endpoint(prefix, c.get("endElement"), c.get("endConnector"), n, "end")
            factor, offset = self._transformation(c, n)
            start, end = self._check_direction(prefix, start, end, n)
            if (start, end) in self.parameter_links:
                continue
            if end in driven:
                raise SSPError(
                    f"{self.where(f'connection {n}')}: {end!r} is already driven by connection "
                    f"{driven[end][3]} (from {driven[end][0]!r}); valid: one connection into each input"
                )
            driven[end] = (start, factor, offset, n)
            if c.get("suppressUnitConversion") in ("true", "1"):
                self.no_unit_conversion.add(end)
        self._pass_parameters()
        links = []
        sinks = [k for c in self.components for k in c.inputs] + self.root_outputs
        for sink in sinks:
            path = sink.path
            factor, offset, seen = 1.0, 0.0, [path]
            if path not in driven and sink.element is not None and not self.strict:
                spec = next(c for c in self.components if c.name == sink.element)
                spec.inputs.remove(sink)
                spec.unconnected.append(sink.name)
                log.warning(
                    "%s: component input %r is connected to nothing: it keeps its start value",
                    self.path,
                    path,
                )
                continue
            if path not in driven:
                what = "component input" if sink.element else "system output"
                raise SSPError(
                    f"{self.where(f'{what} {path!r}')}: connected to nothing (an unbound input"
                    f"{', refused with --strict / strict_fmi' if sink.element else ''}); valid: a "
                    f"connection into it from a component output or a system input"
                )
            src = path
            while src in driven:
                src, f, o, _ = driven[src]
                factor, offset = factor * f, factor * o + offset  # the outer connection applies last
                seen.append(src)
                if src not in self.relays:
                    break
            if src in self.relays:
                raise SSPError(
                    f"{self.where(f'connector {src!r}')}: the sub-system connector that drives "
                    f"{path!r} is connected to nothing; valid: connect it on the outside"
                )
            links.append(Link(self.connectors[src], sink, factor, offset))
        return links

    def _pass_parameters(self) -> None:
        """Parameter connections: a bound system parameter's value becomes the start value of the
        component parameters (or inputs) it is connected to, through any depth of sub-systems."""
        values = dict(self.connector_values)
        changed = True
        while changed:
            changed = False
            for start, end in self.parameter_links:
                if start in values and end not in values:
                    values[end] = values[start]
                    changed = True
        comps = {c.name: c for c in self.components}
        for path, value in values.items():
            k = self.connectors[path]
            if k.element in comps:
                comps[k.element].parameters.setdefault(k.name, value)

    def _transformation(self, c: Any, n: int) -> tuple[float, float]:
        for t in UNSUPPORTED_TRANSFORMATIONS:
            if c.find(f"ssc:{t}", NS) is not None or c.find(f"ssd:{t}", NS) is not None:
                raise SSPError(
                    f"{self.where(f'connection {n}')}: ssc:{t} is not supported; valid: "
                    f"ssc:LinearTransformation (factor, offset) between Real connectors"
                )
        t = c.find("ssc:LinearTransformation", NS)
        if t is None:
            t = c.find("ssd:LinearTransformation", NS)
        if t is None:
            return 1.0, 0.0
        try:
            return float(t.get("factor", 1.0)), float(t.get("offset", 0.0))
        except ValueError as e:
            raise SSPError(
                f"{self.where(f'connection {n}')}: LinearTransformation: {e}; valid: numbers"
            ) from e

    def _check_direction(self, prefix: str, start: str, end: str, n: int) -> tuple[str, str]:
        """(start, end) of a valid connection, the ends swapped when it is written end to start."""
        s, e = self.connectors[start], self.connectors[end]
        where = self.where(f"connection {n} ({start} -> {end})")
        if s.kind == "parameter" or e.kind == "parameter":  # a start value, passed on before the run
            if s.kind != "parameter" or e.kind not in ("parameter", "input"):
                s, e, start, end = e, s, end, start
            if s.kind != "parameter" or e.kind not in ("parameter", "input"):
                raise SSPError(
                    f"{where}: a parameter connection runs from a parameter connector to a parameter (or "
                    f"input) connector; here from a {s.kind} to a {e.kind}"
                )
            self.parameter_links.append((start, end))
            return start, end
        own = prefix[:-1] if prefix else None  # the connectors of the system holding the connection

        def source(k: Connector) -> bool:  # seen from inside, a system's input drives its contents
            return k.kind == "input" if k.element == own else k.kind in ("output", "calculatedParameter")

        def sink(k: Connector) -> bool:
            return k.kind == "output" if k.element == own else k.kind == "input"

        if not (source(s) and sink(e)):
            if source(e) and sink(s):  # written end to start (FMPy and OMSimulator accept it too)
                return self._check_direction(prefix, end, start, n)
            raise SSPError(
                f"{where}: runs from a {s.kind} to a {e.kind}; valid: from a component output (or a "
                f"system input) to a component input (or a system output)"
            )
        if s.type and e.type and s.type != e.type:
            raise SSPError(
                f"{where}: type mismatch: {start!r} is {s.type}, {end!r} is {e.type}; valid: connectors of "
                f"the same type"
            )
        return start, end


def _owner(name: str, by_name: dict[str, ComponentSpec]) -> ComponentSpec | None:
    """The component whose path is the longest prefix of ``name`` (``comp.var``)."""
    best = None
    for cname, comp in by_name.items():
        if name.startswith(cname + ".") and (best is None or len(cname) > len(best.name)):
            best = comp
    return best


class UnitValue(float):
    """A Real parameter value with the unit its .ssv gives (``unit``): checked against the FMU
    variable's unit when the component opens (values are not converted between units)."""

    unit: str
    where: str


def _parameter_value(path: Path, label: str, p: Any) -> Any:
    where = f"{path}: {label}: parameter {p.name!r}"
    try:
        if p.type == "Real":
            value = float(p.value)
            if not math.isfinite(value):
                raise ValueError("not finite")
            if getattr(p, "unit", None):
                value = UnitValue(value)
                value.unit, value.where = p.unit, where
            return value
        if p.type == "Enumeration" and not p.value.strip().lstrip("+-").isdigit():
            return p.value.strip()  # SSV: the item's name; the component's FMU gives its value
        if p.type in ("Integer", "Enumeration"):
            return int(p.value)
        if p.type == "Boolean":
            if p.value not in ("true", "false", "1", "0"):
                raise ValueError(f"Boolean {p.value!r}")
            return p.value in ("true", "1")
    except (TypeError, ValueError) as e:
        example = {"Real": "a finite number, e.g. 0.05", "Boolean": "true, false, 1 or 0"}.get(
            str(p.type), "a whole number, e.g. 3"
        )
        raise SSPError(f"{where}: value {p.value!r} is not a valid {p.type}; valid: {example}") from e
    raise SSPError(f"{where}: type {p.type}: valid parameter types: Real, Integer, Enumeration, Boolean")


def _with_units(path: Path, link: Link, units: dict[str, Any], suppressed: set[str]) -> Link:
    """The link with the unit conversion between its ends (SSP: automatic unless suppressed)."""
    a, b = link.start.unit, link.end.unit
    if not a or not b or a == b or link.end.path in suppressed:
        return link
    ua, ub = units.get(a), units.get(b)
    where = f"{path}: SystemStructure.ssd: connection {link.start.path} -> {link.end.path}"
    if ua is None or ub is None:
        missing = a if ua is None else b
        raise SSPError(
            f"{where}: unit {missing!r} is not defined in ssd:Units; valid: {sorted(units) or 'none defined'}"
        )
    dims = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")
    if any(getattr(ua, d) != getattr(ub, d) for d in dims):
        raise SSPError(f"{where}: units {a!r} and {b!r} have different dimensions; valid: the same dimension")
    # SI = factor * value + offset on each side: end = ((fa * start + oa) - ob) / fb
    f = ua.factor / ub.factor
    o = (ua.offset - ub.offset) / ub.factor
    return Link(link.start, link.end, f * link.factor, f * link.offset + o)


def read_parameter_set(system: SystemDescription, source: str | Path) -> dict[str, dict[str, Any]]:
    """An .ssv (a member of the archive, or a file) with ``component.variable`` names relative to the
    root system (FMPy's ``simulate_ssp(parameter_set=...)`` convention): component -> variable -> value."""
    member = str(source)
    try:
        if member in system.parameter_sets:
            pset = fssd.read_ssv(str(system.path), resource=member)
        elif Path(member).is_file():
            pset = fssd.read_ssv(member)
        else:
            raise SSPError(
                f"{system.path}: parameter set {member!r} is neither a member of the archive "
                f"{system.parameter_sets or '(none)'} nor a file"
            )
    except SSPError:
        raise
    except Exception as e:
        raise SSPError(f"{member}: not a valid SSP parameter set (.ssv): {e}") from e
    by_name = {c.name: c for c in system.components}
    out: dict[str, dict[str, Any]] = {}
    for p in pset.parameters:
        comp = _owner(p.name, by_name)
        if comp is None:
            raise SSPError(
                f"{member}: parameter {p.name!r} names no component variable; valid: "
                f"'<component>.<variable>' with a component of {sorted(by_name)}"
            )
        out.setdefault(comp.name, {})[p.name[len(comp.name) + 1 :]] = _parameter_value(
            Path(member), "parameter set", p
        )
    return out
