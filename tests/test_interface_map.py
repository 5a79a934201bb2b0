"""Interface maps (orchestrator/fmi/interface_map.py): the TOML on its own, then against a real FMU."""

from __future__ import annotations

import copy
import math
from pathlib import Path

import pytest

from agents.messages import COMMAND_NAMES, DISTURBANCE_NAMES, MEASUREMENT_NAMES
from orchestrator.common import close_matches
from orchestrator.fmi.interface_map import (
    Binding,
    InterfaceMap,
    InterfaceMapError,
    check_against_model,
    load_interface_map,
    parse_interface_map,
)
from tests.fixtures import plant_fixtures as _fx

auv_fmus = _fx.auv_fmus  # pytest fixture
auv_map = _fx.auv_map  # pytest fixture
mworks_fmu = _fx.mworks_fmu  # pytest fixture


DEG = math.pi / 180


def full_map() -> dict:
    return {
        "fmu": {"description": "test"},
        "measurement": {n: {"variable": n} for n in MEASUREMENT_NAMES},
        "command": {n: {"variable": n} for n in COMMAND_NAMES},
        "disturbance": {
            "tau_d1": {"variable": "tau_d1"},
            "missing": ["tau_d2", "tau_d3", "tau_d4", "tau_d5"],
        },
    }


def test_parse_valid_map_keeps_canonical_order_and_units():
    data = full_map()
    data["measurement"]["theta"] = {"variable": "body.theta_deg", "scale": DEG}
    data["measurement"]["z"] = {"variable": "depth", "scale": -1.0, "offset": 2.0}
    m = parse_interface_map(data, "t.map.toml")
    assert [b.canonical for b in m.measurement] == list(MEASUREMENT_NAMES)
    assert [b.canonical for b in m.command] == list(COMMAND_NAMES)
    assert list(m.disturbance) == ["tau_d1"] and m.missing == ("tau_d2", "tau_d3", "tau_d4", "tau_d5")
    theta = m.measurement_binding("theta")
    assert theta.to_canonical(90.0) == pytest.approx(math.pi / 2)
    z = m.measurement_binding("z")
    assert z.to_canonical(3.0) == -1.0 and z.to_fmu(-1.0) == 3.0


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d["measurement"].pop("psi"), r"\[measurement\] canonical name\(s\) \['psi'\] not mapped"),
        (lambda d: d["command"].update(tau_x={"variable": "a"}), r"\[command\] unknown key\(s\) \['tau_x'\]"),
        (lambda d: d.update(extra={}), r"unknown section\(s\) \['extra'\]"),
        (lambda d: d["measurement"]["x"].update(scale=0), r"\[measurement\] x: scale = 0 is invalid"),
        (lambda d: d["measurement"]["x"].update(scale=float("inf")), r"scale = inf is invalid"),
        (lambda d: d["measurement"]["x"].update(offset="1"), r"offset = '1' is invalid"),
        (lambda d: d["measurement"]["x"].update(unit="m"), r"\[measurement\] x: unknown key\(s\) \['unit'\]"),
        (lambda d: d["measurement"]["x"].update(variable=""), r"'variable' must be a non-empty"),
        (
            lambda d: d["disturbance"]["missing"].remove("tau_d5"),
            r"\['tau_d5'\] neither mapped nor listed in missing",
        ),
        (lambda d: d["disturbance"]["missing"].append("tau_d1"), r"\['tau_d1'\] both mapped and listed"),
        (lambda d: d["disturbance"]["missing"].append("tau_d9"), r"unknown disturbance 'tau_d9'"),
        (
            lambda d: d.update(initial={"speed": {"variable": "u0"}}),
            r"\[initial\] unknown key\(s\) \['speed'\]",
        ),
        (lambda d: d.pop("command"), r"section \[command\] is required"),
        (
            lambda d: d["command"].update(tau_r={"variable": "tau_q"}),
            r"\[command\] tau_q and \[command\] tau_r are both bound to the FMU input 'tau_q'",
        ),
        (
            lambda d: d["disturbance"].update(tau_d1={"variable": "tau_u"}),
            r"\[command\] tau_u and \[disturbance\] tau_d1 are both bound to the FMU input 'tau_u'",
        ),
        (
            lambda d: (
                d["command"].update(tau_r={"variable": "tau_q"}),
                d["disturbance"].update(tau_d1={"variable": "tau_u"}, tau_d5={"variable": "tau_u"}),
                d["disturbance"]["missing"].remove("tau_d5"),
            ),
            r"\[command\] tau_u, \[disturbance\] tau_d1 and \[disturbance\] tau_d5 are all bound to the "
            r"FMU input 'tau_u'; \[command\] tau_q and \[command\] tau_r are both bound to the FMU input "
            r"'tau_q'; valid: each input bound once",
        ),
        (
            lambda d: d.update(initial={"x": "x0", "y": {"variable": "x0"}}),
            r"\[initial\] x and \[initial\] y are both bound to 'x0'",
        ),
        (lambda d: d["measurement"]["x"].update(scale=10**400), r"scale = <an integer of about 401 digits>"),
        (lambda d: d["fmu"].update(description=["d" * 10**6]), r"description must be a string, got \['ddd"),
    ],
)
def test_parse_rejects_bad_maps_naming_file_key_and_value(edit, message):
    data = copy.deepcopy(full_map())
    edit(data)
    with pytest.raises(InterfaceMapError, match=message) as exc:
        parse_interface_map(data, "bad.map.toml")
    assert str(exc.value).startswith("bad.map.toml: ")


def test_load_from_file_and_toml_errors(tmp_path: Path):
    p = tmp_path / "m.map.toml"
    p.write_text("[measurement\nx = 1\n")
    with pytest.raises(InterfaceMapError, match=r"m\.map\.toml: not valid TOML"):
        load_interface_map(p)
    with pytest.raises(InterfaceMapError, match="interface map not found"):
        load_interface_map(tmp_path / "absent.toml")
    with pytest.raises(InterfaceMapError, match=r": is a directory; valid: an interface map"):
        load_interface_map(tmp_path)
    p.write_bytes(b'[fmu]\ndescription = "caf\xe9"\n')
    with pytest.raises(
        InterfaceMapError, match=r"m\.map\.toml: is not UTF-8 text: byte 0xe9 at offset 24 \(line 2\)"
    ):
        load_interface_map(p)


def test_messages_cut_long_values():
    data = copy.deepcopy(full_map())
    data["command"]["tau_u"] = {"variable": "v" * 10**6, "scale": "s" * 10**6}
    with pytest.raises(InterfaceMapError) as exc:
        parse_interface_map(data, "bad.map.toml")
    assert len(str(exc.value)) < 400


def test_shipped_map_fits_its_fmu(auv_fmus, auv_map):
    from fmpy import read_model_description

    m = load_interface_map(auv_map)
    md = read_model_description(str(auv_fmus["auv5dof-fmi2"]), validate=False)
    assert check_against_model(m, md) == []
    assert m.resolve_parameter("mass") == ("M", 1.0)
    assert m.resolve_parameter("d1") == ("d1", 1.0)


def test_check_against_model_causality_and_close_matches(auv_fmus, auv_map, tmp_path: Path):
    from fmpy import read_model_description

    md = read_model_description(str(auv_fmus["auv5dof-fmi2"]), validate=False)
    base = load_interface_map(auv_map)

    def with_measurement(name: str, variable: str):
        ms = tuple(Binding(b.canonical, variable) if b.canonical == name else b for b in base.measurement)
        return type(base)(**{**base.__dict__, "measurement": ms})

    with pytest.raises(
        InterfaceMapError, match=r"\[measurement\] x: variable 'xx' does not exist.*close matches"
    ):
        check_against_model(with_measurement("x", "xx"), md)
    with pytest.raises(InterfaceMapError, match=r"\[measurement\] x: variable 'tau_u' has causality 'input'"):
        check_against_model(with_measurement("x", "tau_u"), md)
    cmd = tuple(Binding(b.canonical, "x") if b.canonical == "tau_u" else b for b in base.command)
    with pytest.raises(
        InterfaceMapError, match=r"\[command\] tau_u: variable 'x' has causality 'output'.*tau_d1"
    ):
        check_against_model(type(base)(**{**base.__dict__, "command": cmd}), md)
    init = {**base.initial, "x": Binding("x", "tau_u")}  # inputs may carry a start value: accepted
    assert check_against_model(type(base)(**{**base.__dict__, "initial": init}), md) == []
    # a parameter alias on an input would be set again by the plant's inputs: refused
    params = {**base.parameters, "mass": Binding("mass", "tau_u")}
    with pytest.raises(
        InterfaceMapError,
        match=r"\[parameters\] mass: variable 'tau_u' \(causality 'input', variability 'continuous'\) cannot "
        r"be set as a parameter; valid: a variable of causality 'parameter'",
    ):
        check_against_model(type(base)(**{**base.__dict__, "parameters": params}), md)


def test_hierarchical_names_close_matches():
    names = ["auv.body.x", "auv.body.theta", "auv.body.v[1]", "thruster.tau_u"]
    assert "auv.body.theta" in close_matches("theta", names)
    assert "auv.body.x" in close_matches("x", names)


def test_mworks_map_validates(mworks_fmu):
    from orchestrator.fmi.inspection import inspect_fmu

    fmu, mp = mworks_fmu
    m = load_interface_map(mp)
    assert m.measurement_binding("u").variable == "auv.body.v[1]"
    assert check_against_model(m, inspect_fmu(fmu).model_description) == []
    assert DISTURBANCE_NAMES == tuple(m.disturbance)


def test_an_initial_state_bound_to_a_string_or_integer_variable_is_refused():
    """[initial] y -> a String (or Integer) input: settable before initialisation, but not a
    vehicle's state; `fmu check --map` said PASS and the plant then failed to open."""
    from fmpy import read_model_description

    xml = Path(__file__).resolve().parent / "fixtures" / "reference_fmus" / "Feedthrough" / "FMI3.xml"
    md = read_model_description(str(xml), validate=False)
    for variable, kind in (("String_input", "String"), ("Int32_input", "Int32")):
        imap = InterfaceMap(
            source="ft.map.toml",
            description="",
            measurement=tuple(Binding(n, "Float64_continuous_output") for n in MEASUREMENT_NAMES),
            command=tuple(Binding(n, "Float64_continuous_input") for n in COMMAND_NAMES),
            disturbance={},
            missing=tuple(DISTURBANCE_NAMES),
            initial={"y": Binding("y", variable)},
            parameters={},
        )
        with pytest.raises(InterfaceMapError, match=rf"\[initial\] y: variable '{variable}' has type {kind}"):
            check_against_model(imap, md)
