"""Export a Modelica model to an FMU (FMI 2.0 or 3.0, ME + CS) with the rumoca Modelica compiler.

rumoca (the Python package on PyPI, 0.10.x) lists the targets ``fmi2`` and ``fmi3``, but its
published wheels are built without the Cargo feature ``fmi``: asking for them fails with "FMI
targets require the `fmi` feature", and the targets declare events unsupported anyway. What the
wheel does generate is C: the target ``c-ode`` writes ``<Model>_ode.c`` with the right-hand side
``<Model>_derivative_rhs(time, y, p, out)`` of an explicit ODE (y = the states in
``model.states.names`` order, p = the parameters then the inputs, in ``model.parameters.names``
and ``model.inputs.names`` order). That target accepts only explicit ODEs: no events (``when``,
``reinit``, relations), no algebraic variables, no computed parameters or initial equations; rumoca
refuses anything else with "unsupported-feature:..." and :func:`export_modelica_fmu` passes its
message on.

The export therefore is: rumoca compiles the ``.mo`` (parse, flatten, causalize) and generates the
equations in C; this module writes the variable table (config.h), the glue that hands the FMI
plumbing's variables to rumoca's function (model.c) and the modelDescription templates from
rumoca's variable list (names, start values, units, descriptions, causality); ``fmus.builder``
compiles them, with the FMI plumbing of ``fmus/common``, into the FMU with its ``sources/``
(:func:`build_modelica_fmu`). Built FMUs are cached like the built-in plants:
``<out_dir>/<Model>-rumoca-fmi<N>.fmu`` with a stamp of the ``.mo`` text, the model name, the
rumoca version and the build scripts.
"""

from __future__ import annotations

import hashlib
import logging
import math
import tempfile
from dataclasses import dataclass
from pathlib import Path

from fmus.builder import COMMON_DIR, BuildError, BuiltinPlant, build_fmu, default_out_dir, ensure_plant

log = logging.getLogger(__name__)

N_SUBSTEPS = 10  # Co-Simulation: classical RK4 substeps per communication step (fmus/common)


def _quoteattr(text: str) -> str:
    """``text`` as a quoted XML attribute value (xml.sax.saxutils.quoteattr)."""
    from xml.sax.saxutils import quoteattr  # imports urllib.request (30 ms): only when an FMU is written

    return quoteattr(text)


class ModelicaExportError(BuildError):
    """rumoca cannot export this model (unsupported feature, parse error, ...)."""


@dataclass(frozen=True)
class ExportVariable:
    """One scalar of the exported model: its Modelica name and where the C glue keeps it."""

    name: str
    kind: str  # "state", "parameter" or "input"
    start: float
    unit: str | None = None
    description: str | None = None
    output: bool = False  # a state declared `output`


@dataclass(frozen=True)
class RumocaModel:
    """What rumoca generated for one model: the C right-hand side and the variable table."""

    name: str  # Modelica class name, e.g. "Dahlquist"
    identifier: str  # C identifier of the model (and of the FMU)
    states: tuple[ExportVariable, ...]
    parameters: tuple[ExportVariable, ...]
    inputs: tuple[ExportVariable, ...]
    c_files: dict[str, str]  # rumoca's generated files: name -> text


def _rumoca():
    try:
        import rumoca  # rumoca: the Modelica compiler, loaded only when a model is exported
    except ImportError as e:  # pragma: no cover - rumoca is a test dependency
        raise ModelicaExportError("exporting Modelica needs the rumoca package (pip install rumoca)") from e
    return rumoca


def rumoca_version() -> str:
    """The installed rumoca's version."""
    rumoca = _rumoca()
    return str(rumoca.version() if callable(rumoca.version) else rumoca.version)


def _constant(nodes: list[dict], index: int | None, where: str) -> float:
    """Evaluate a constant expression of rumoca's DAE storage (literals, unary minus, + - * /).

    rumoca's C target refuses start values and bindings that refer to parameters (they need an
    initialization system), so nothing else reaches here."""
    if index is None:
        return 0.0
    node = nodes[index]
    if "literal" in node:
        (value,) = node["literal"].values()
        return float(value)
    if "unary" in node and node["unary"]["operator"] == "negate":
        return -_constant(nodes, node["unary"]["operand"], where)
    if "binary" in node:
        op = node["binary"]["operator"]
        a = _constant(nodes, node["binary"]["lhs"], where)
        b = _constant(nodes, node["binary"]["rhs"], where)
        ops = {"add": a + b, "subtract": a - b, "multiply": a * b}
        if op in ops:
            return ops[op]
        if op == "divide":
            return a / b
    raise ModelicaExportError(
        f"{where}: the start value is not a constant expression rumoca's "
        f"exporter can evaluate (node {node}); use a literal"
    )


def scope_temporaries(c_source: str) -> str:
    """Put the temporaries of each ``__out[i] = ...;`` assignment in a block of their own.

    rumoca 0.10.2's c-ode target numbers the temporaries of every derivative from ``__r0`` again,
    in one scope, so a model with two or more states does not compile ("redefinition of __r0").
    Each group of ``const double __rN = ...;`` lines ends with its ``__out[i] = ...;`` line: the
    group becomes ``{ ... }``. Nothing else in the generated code changes.
    """
    lines, out, open_block = c_source.splitlines(), [], False
    for line in lines:
        stripped = line.strip()
        if stripped.startswith("const double __r") and not open_block:
            out.append("    {")
            open_block = True
        out.append(line)
        if stripped.startswith("__out[") and open_block:
            out.append("    }")
            open_block = False
    if open_block:
        raise ModelicaExportError("rumoca's generated right-hand side has temporaries after the last output")
    return "\n".join(out) + "\n"


def _c_identifier(name: str) -> str:
    out = "".join(c if c.isalnum() else "_" for c in name)
    return out if out and not out[0].isdigit() else f"m_{out}"


def generate(mo_file: Path, model_name: str) -> RumocaModel:
    """Compile ``model_name`` from ``mo_file`` with rumoca and generate its C right-hand side."""
    rumoca = _rumoca()
    mo_file = Path(mo_file)
    if not mo_file.is_file():
        raise ModelicaExportError(f"Modelica file not found: {mo_file}")
    try:
        model = rumoca.Session().load(str(mo_file), model=model_name)
        generated = model.codegen("c-ode")
    except Exception as e:  # rumoca raises CompileError, ParseError or RuntimeError
        raise ModelicaExportError(f"{mo_file}: rumoca cannot export model {model_name!r} to C: {e}") from e
    storage = model.to_dict()["storage"]
    nodes = storage["expressions"]["nodes"]
    by_name = {v["name"]: v for v in storage["variables"]}

    def variables(name: str, kind: str) -> list[ExportVariable]:
        """The scalars of one (scalar or 1-D array) variable, ``x`` or ``x[1]`` .. ``x[n]``."""
        if name not in by_name:
            raise ModelicaExportError(f"{mo_file}: {model_name}.{name} is not in rumoca's variable list")
        var = by_name[name]
        attrs = var["attributes"]
        where = f"{mo_file}: {model_name}.{name}"
        dims = storage["value_types"][var["value_type"]]["dimensions"]
        if len(dims) > 1:
            raise ModelicaExportError(
                f"{where}: {len(dims)}-D arrays are not supported (scalars and vectors are)"
            )
        expr = attrs["binding"] if kind == "parameter" else attrs["start"]
        size = int(dims[0]) if dims else 0
        node = nodes[expr] if expr is not None else {}
        if "array" in node:
            raise ModelicaExportError(
                f"{where}: array start values are not supported; write "
                f"`each start = <constant>` (and set elements through the FMU)"
            )
        starts = [_constant(nodes, expr, where)] * max(size, 1)
        names = [f"{name}[{i + 1}]" for i in range(size)] if size else [name]
        for n, v in zip(names, starts, strict=True):
            if not math.isfinite(v):
                raise ModelicaExportError(f"{where}: start value of {n} = {v} is not finite")
        return [
            ExportVariable(
                n,
                kind,
                v,
                attrs.get("unit"),
                attrs.get("description"),
                output=attrs.get("declared_causality") == "output",
            )
            for n, v in zip(names, starts, strict=True)
        ]

    states = tuple(v for n in model.states.names for v in variables(n, "state"))
    parameters = tuple(v for n in model.parameters.names for v in variables(n, "parameter"))
    inputs = tuple(v for n in model.inputs.names for v in variables(n, "input"))
    c_files = {
        Path(path).name: scope_temporaries(content) if path.endswith(".c") else content
        for path, content in generated
    }
    identifier = _c_identifier(model_name)  # rumoca's name: AUV5DOF.AUV5DOF -> AUV5DOF_AUV5DOF
    expected = f"{identifier}_ode.c"
    if expected not in c_files:
        raise ModelicaExportError(f"rumoca's c-ode target wrote {sorted(c_files)}, expected {expected}")
    header = c_files.get(f"{identifier}_ode.h", "")
    for what, n in (("Y", len(states)), ("P", len(parameters) + len(inputs))):
        if f"_{what}_LEN = {n}," not in header:
            raise ModelicaExportError(
                f"{mo_file}: rumoca's {identifier}_ode.h does not declare "
                f"{what}_LEN = {n} (the exporter's variable count)"
            )
    return RumocaModel(model_name, identifier, states, parameters, inputs, c_files)


# ------------------------------------------------------------------------------------------------
# the model directory for fmus.builder: config.h, model.c, FMI2.xml, FMI3.xml + rumoca's C


def _value_references(m: RumocaModel) -> dict[str, int]:
    """time = 0, states 1..NX, derivatives NX+1..2NX, parameters, inputs, n_substeps last."""
    vr = {"time": 0}
    nx = len(m.states)
    for i, s in enumerate(m.states):
        vr[s.name] = 1 + i
        vr[f"der({s.name})"] = 1 + nx + i
    for i, v in enumerate((*m.parameters, *m.inputs)):
        vr[v.name] = 1 + 2 * nx + i
    vr["n_substeps"] = 1 + 2 * nx + len(m.parameters) + len(m.inputs)
    return vr


def _config_h(m: RumocaModel) -> str:
    nx, npu = len(m.states), len(m.parameters) + len(m.inputs)
    names = ", ".join(f'"{s.name}"' for s in m.states)
    return f"""/* {m.name}: variable table for the FMI plumbing (generated by fmus/modelica_export.py).
 * value references: time 0, states 1..{nx}, derivatives {nx + 1}..{2 * nx},
 * parameters then inputs {2 * nx + 1}..{2 * nx + npu}, n_substeps {2 * nx + npu + 1}. */
#ifndef config_h
#define config_h

#define MODEL_IDENTIFIER {m.identifier}
#define MODEL_IDENTIFIER_STRING "{m.identifier}"
#define NX {nx}
#define NPU {npu}
#define STATE_NAMES {{{names}}}
#define CS_SUBSTEPS n_substeps

typedef unsigned int ValueReference;

enum {{ vr_time = 0, vr_first_state = 1, vr_first_der = {nx + 1}, vr_first_param = {2 * nx + 1},
       vr_n_substeps = {2 * nx + npu + 1} }};

typedef struct {{
    double y[NX];     /* states, in rumoca's order */
    double p[NPU];    /* parameters then inputs, in rumoca's order */
    int n_substeps;
}} ModelData;

#endif /* config_h */
"""


def _model_c(m: RumocaModel) -> str:
    starts = "\n".join(
        [f"    p->y[{i}] = {s.start!r};  /* {s.name} */" for i, s in enumerate(m.states)]
        + [f"    p->p[{i}] = {v.start!r};  /* {v.name} */" for i, v in enumerate((*m.parameters, *m.inputs))]
    )
    n_param = len(m.parameters)
    return f"""/* {m.name}: glue between the FMI plumbing (fmus/common) and rumoca's generated
 * {m.identifier}_derivative_rhs (generated by fmus/modelica_export.py). */
#include "model.h"
#include "{m.identifier}_ode.h"

void setStartValues(ModelInstance *comp) {{
    ModelData *p = &comp->modelData;
{starts}
    p->n_substeps = {N_SUBSTEPS};
}}

Status calculateValues(ModelInstance *comp) {{
    (void)comp;
    return OK;
}}

void getDerivatives(ModelInstance *comp, double dx[], size_t nx) {{
    (void)nx;
    if ({m.identifier}_derivative_rhs(comp->time, comp->modelData.y, comp->modelData.p, dx) != 0) {{
        logError(comp, "the generated right-hand side of {m.name} failed at t = %.17g s", comp->time);
    }}
}}

void getContinuousStates(ModelInstance *comp, double x[], size_t nx) {{
    for (size_t i = 0; i < nx; i++) x[i] = comp->modelData.y[i];
}}

void setContinuousStates(ModelInstance *comp, const double x[], size_t nx) {{
    for (size_t i = 0; i < nx; i++) comp->modelData.y[i] = x[i];
}}

Status getFloat64(ModelInstance *comp, ValueReference vr, double *value) {{
    if (vr == vr_time) {{
        *value = comp->time;
    }} else if (vr >= vr_first_state && vr < vr_first_der) {{
        *value = comp->modelData.y[vr - vr_first_state];
    }} else if (vr >= vr_first_der && vr < vr_first_param) {{
        double dx[NX];
        getDerivatives(comp, dx, NX);
        *value = dx[vr - vr_first_der];
    }} else if (vr >= vr_first_param && vr < vr_n_substeps) {{
        *value = comp->modelData.p[vr - vr_first_param];
    }} else {{
        logError(comp, "Unknown Float64 value reference %u.", vr);
        return Error;
    }}
    return OK;
}}

Status setFloat64(ModelInstance *comp, ValueReference vr, double value) {{
    if (vr >= vr_first_state && vr < vr_first_der) {{
        if (!IN_INITIALIZATION(comp)) {{
            logError(comp, "The start value of state %u can only be set before initialization ends.", vr);
            return Error;
        }}
        comp->modelData.y[vr - vr_first_state] = value;
    }} else if (vr >= vr_first_param && vr < vr_n_substeps) {{
        if (vr < vr_first_param + {n_param} && !IN_INITIALIZATION(comp)) {{
            logError(comp, "Parameter %u has variability fixed: set it before initialization ends.", vr);
            return Error;
        }}
        comp->modelData.p[vr - vr_first_param] = value;
    }} else {{
        logError(comp, "Float64 value reference %u cannot be set.", vr);
        return Error;
    }}
    return OK;
}}

Status getInt32(ModelInstance *comp, ValueReference vr, int *value) {{
    if (vr != vr_n_substeps) {{
        logError(comp, "Unknown Int32 value reference %u.", vr);
        return Error;
    }}
    *value = comp->modelData.n_substeps;
    return OK;
}}

Status setInt32(ModelInstance *comp, ValueReference vr, int value) {{
    if (vr != vr_n_substeps || !IN_INITIALIZATION(comp)) {{
        logError(comp, "Int32 value reference %u cannot be set (n_substeps: before initialization "
                 "ends).", vr);
        return Error;
    }}
    comp->modelData.n_substeps = value;
    return OK;
}}
"""


def _attrs(v: ExportVariable) -> str:
    out = ""
    if v.unit:
        out += f" unit={_quoteattr(v.unit)}"
    return out


def _description(v: ExportVariable | None, fallback: str) -> str:
    return _quoteattr(v.description if v and v.description else fallback)


def _units(m: RumocaModel) -> str:
    units = sorted({v.unit for v in (*m.states, *m.parameters, *m.inputs) if v.unit} | {"s"})
    tag = "\n".join(f"    <Unit name={_quoteattr(u)}/>" for u in units)
    return f"  <UnitDefinitions>\n{tag}\n  </UnitDefinitions>\n"


def _header(m: RumocaModel, fmi_version: int, version: str) -> str:
    token = "guid" if fmi_version == 2 else "instantiationToken"
    events = ' numberOfEventIndicators="0"' if fmi_version == 2 else ""
    return (
        f'<?xml version="1.0" encoding="UTF-8"?>\n'
        f'<fmiModelDescription fmiVersion="{fmi_version}.0" modelName={_quoteattr(m.name)}\n'
        f'  {token}="@INSTANTIATION_TOKEN@"\n'
        f"  description={_quoteattr(f'{m.name}, exported from Modelica with rumoca {version}')}\n"
        f"  generationTool={_quoteattr(f'rumoca {version} + auv-cosim fmus/modelica_export.py')}\n"
        f'  variableNamingConvention="structured"{events}>\n'
    )


def _fmi2_xml(m: RumocaModel, version: str) -> str:
    vr = _value_references(m)
    xml = _header(m, 2, version)
    xml += (
        f'  <ModelExchange modelIdentifier="{m.identifier}" canNotUseMemoryManagementFunctions="true">\n'
        f"@SOURCE_FILES@\n  </ModelExchange>\n"
        f'  <CoSimulation modelIdentifier="{m.identifier}" canHandleVariableCommunicationStepSize="true"'
        f' canNotUseMemoryManagementFunctions="true">\n@SOURCE_FILES@\n  </CoSimulation>\n'
    )
    xml += _units(m)
    rows: list[str] = [
        '    <ScalarVariable name="time" valueReference="0" causality="independent" '
        'variability="continuous" description="simulation time [s]">\n'
        '      <Real unit="s"/>\n    </ScalarVariable>'
    ]
    index = {"time": 1}

    def add(name: str, body: str, real: str) -> None:
        index[name] = len(index) + 1
        rows.append(
            f'    <ScalarVariable name={_quoteattr(name)} valueReference="{vr.get(name)}" {body}>\n'
            f"      {real}\n    </ScalarVariable>"
        )

    for s in m.states:
        causality = "output" if s.output else "local"
        add(
            s.name,
            f'causality="{causality}" variability="continuous" initial="exact" '
            f"description={_description(s, 'state')}",
            f'<Real start="{s.start!r}"{_attrs(s)}/>',
        )
    for s in m.states:
        add(
            f"der({s.name})",
            f'causality="local" variability="continuous" initial="calculated" '
            f"description={_quoteattr(f'derivative of {s.name}')}",
            f'<Real derivative="{index[s.name]}"/>',
        )
    for p in m.parameters:
        add(
            p.name,
            f'causality="parameter" variability="fixed" initial="exact" '
            f"description={_description(p, 'parameter')}",
            f'<Real start="{p.start!r}"{_attrs(p)}/>',
        )
    for u in m.inputs:
        add(
            u.name,
            f'causality="input" variability="continuous" description={_description(u, "input")}',
            f'<Real start="{u.start!r}"{_attrs(u)}/>',
        )
    index["n_substeps"] = len(index) + 1
    rows.append(
        f'    <ScalarVariable name="n_substeps" valueReference="{vr["n_substeps"]}"'
        f' causality="parameter" variability="fixed" initial="exact"'
        f' description="Co-Simulation: RK4 substeps per step">\n'
        f'      <Integer start="{N_SUBSTEPS}"/>\n    </ScalarVariable>'
    )
    outputs = "".join(f'      <Unknown index="{index[s.name]}"/>\n' for s in m.states if s.output)
    ders = "".join(f'      <Unknown index="{index[f"der({s.name})"]}"/>\n' for s in m.states)
    xml += "  <ModelVariables>\n" + "\n".join(rows) + "\n  </ModelVariables>\n"
    xml += "  <ModelStructure>\n"
    if outputs:
        xml += f"    <Outputs>\n{outputs}    </Outputs>\n"
    xml += f"    <Derivatives>\n{ders}    </Derivatives>\n"
    xml += f"    <InitialUnknowns>\n{ders}    </InitialUnknowns>\n"
    xml += "  </ModelStructure>\n</fmiModelDescription>\n"
    return xml


def _fmi3_xml(m: RumocaModel, version: str) -> str:
    vr = _value_references(m)
    xml = _header(m, 3, version)
    xml += (
        f'  <ModelExchange modelIdentifier="{m.identifier}"/>\n'
        f'  <CoSimulation modelIdentifier="{m.identifier}" canHandleVariableCommunicationStepSize="true"'
        f' hasEventMode="false"/>\n'
    )
    xml += _units(m)
    rows = [
        '    <Float64 name="time" valueReference="0" causality="independent" variability="continuous"'
        ' unit="s" description="simulation time [s]"/>'
    ]
    for s in m.states:
        causality = "output" if s.output else "local"
        rows.append(
            f'    <Float64 name={_quoteattr(s.name)} valueReference="{vr[s.name]}"'
            f' causality="{causality}" variability="continuous" initial="exact"'
            f' start="{s.start!r}"{_attrs(s)}'
            f" description={_description(s, 'state')}/>"
        )
    for s in m.states:
        name = f"der({s.name})"
        rows.append(
            f'    <Float64 name={_quoteattr(name)} valueReference="{vr[name]}" causality="local"'
            f' variability="continuous" initial="calculated" derivative="{vr[s.name]}"'
            f" description={_quoteattr(f'derivative of {s.name}')}/>"
        )
    for p in m.parameters:
        rows.append(
            f'    <Float64 name={_quoteattr(p.name)} valueReference="{vr[p.name]}"'
            f' causality="parameter" variability="fixed" initial="exact"'
            f' start="{p.start!r}"{_attrs(p)}'
            f" description={_description(p, 'parameter')}/>"
        )
    for u in m.inputs:
        rows.append(
            f'    <Float64 name={_quoteattr(u.name)} valueReference="{vr[u.name]}" causality="input"'
            f' variability="continuous" start="{u.start!r}"{_attrs(u)}'
            f" description={_description(u, 'input')}/>"
        )
    rows.append(
        f'    <Int32 name="n_substeps" valueReference="{vr["n_substeps"]}" causality="parameter"'
        f' variability="fixed" initial="exact" start="{N_SUBSTEPS}" min="1"'
        f' description="Co-Simulation: RK4 substeps per step"/>'
    )
    structure = [f'    <Output valueReference="{vr[s.name]}"/>' for s in m.states if s.output]
    structure += [
        f'    <ContinuousStateDerivative valueReference="{vr[f"der({s.name})"]}"/>' for s in m.states
    ]
    structure += [f'    <InitialUnknown valueReference="{vr[f"der({s.name})"]}"/>' for s in m.states]
    xml += "  <ModelVariables>\n" + "\n".join(rows) + "\n  </ModelVariables>\n"
    xml += "  <ModelStructure>\n" + "\n".join(structure) + "\n  </ModelStructure>\n</fmiModelDescription>\n"
    return xml


def write_model_dir(m: RumocaModel, model_dir: Path) -> Path:
    """Write the fmus.builder model directory of ``m`` (config.h, model.c, FMI2.xml, FMI3.xml, rumoca's C)."""
    if not m.states:
        raise ModelicaExportError(f"{m.name} has no continuous state; the exporter needs at least one")
    model_dir = Path(model_dir)
    model_dir.mkdir(parents=True, exist_ok=True)
    version = rumoca_version()
    for name, text in m.c_files.items():
        (model_dir / name).write_text(text, encoding="utf-8")
    (model_dir / "config.h").write_text(_config_h(m), encoding="utf-8")
    (model_dir / "model.c").write_text(_model_c(m), encoding="utf-8")
    (model_dir / "FMI2.xml").write_text(_fmi2_xml(m, version), encoding="utf-8")
    (model_dir / "FMI3.xml").write_text(_fmi3_xml(m, version), encoding="utf-8")
    return model_dir


def build_modelica_fmu(
    mo_file: Path, model_name: str, fmi_version: int, out_dir: Path, filename: str
) -> Path:
    """Export ``model_name`` of ``mo_file`` with rumoca and compile it into ``<out_dir>/<filename>``
    (FMI ``fmi_version`` = 2 or 3, ME + CS, with sources/), always; returns the .fmu path."""
    model = generate(mo_file, model_name)
    with tempfile.TemporaryDirectory(prefix="auv-cosim-rumoca-") as tmp:
        model_dir = write_model_dir(model, Path(tmp) / model.identifier)
        return build_fmu(model_dir, fmi_version, Path(out_dir), filename=filename)


def _digest(mo_file: Path, model_name: str, fmi_version: int) -> str:
    h = hashlib.sha256()
    for part in (model_name, str(fmi_version), rumoca_version()):
        h.update(part.encode() + b"\0")
    for path in (
        Path(mo_file),
        Path(__file__).resolve(),
        Path(__file__).with_name("builder.py"),
        *sorted(COMMON_DIR.rglob("*.[ch]")),
    ):
        h.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()


def export_modelica_fmu(
    mo_file: Path, model_name: str, fmi_version: int = 2, out_dir: Path | None = None
) -> Path:
    """The FMU (FMI ``fmi_version`` = 2 or 3, ME + CS, with sources/) of ``model_name`` in ``mo_file``.

    Exported with rumoca and compiled with the machine's C compiler into ``out_dir`` (default: the
    per-user FMU cache of fmus.builder) as ``<Model>-rumoca-fmi<N>.fmu``; rebuilt only when the
    ``.mo`` text, the model name, rumoca or the build scripts changed. Raises
    :class:`ModelicaExportError` when rumoca cannot export the model (its message says why) and
    :class:`fmus.builder.BuildError` when compiling fails.
    """
    if fmi_version not in (2, 3):
        raise ModelicaExportError(f"fmi_version = {fmi_version!r} is not supported (valid: 2, 3)")
    mo_file = Path(mo_file).resolve()
    if not mo_file.is_file():
        raise ModelicaExportError(f"Modelica file not found: {mo_file}")
    filename = f"{_c_identifier(model_name)}-rumoca-fmi{fmi_version}.fmu"

    def build(target_dir: Path) -> Path:
        fmu = build_modelica_fmu(mo_file, model_name, fmi_version, target_dir, filename)
        log.info("exported %s from %s with rumoca %s: %s", model_name, mo_file.name, rumoca_version(), fmu)
        return fmu

    # map_path is not used by ensure_plant; an export has no default interface map
    plant = BuiltinPlant(
        filename=filename,
        build=build,
        sources=(mo_file,),
        map_path=mo_file,
        description=f"{model_name} exported with rumoca",
        digest_function=lambda: _digest(mo_file, model_name, fmi_version),
    )
    return ensure_plant(plant, Path(out_dir) if out_dir is not None else default_out_dir())
