"""The Modelica Association's Reference-FMUs (FMI 2.0 and 3.0, built from the vendored sources of
tests/fixtures/reference_fmus) through `fmu simulate`, judged against FMPy's simulate_fmu with the
same DefaultExperiment and the models' own input files: every run FMPy completes completes here, and
gives FMPy's numbers at every output row (Co-Simulation to 1e-9, Model Exchange within 1e-4 of each
output's magnitude)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from orchestrator.cli import main
from orchestrator.fmi.cli import simulate
from orchestrator.fmi.plant import PlantError
from tests.fixtures.reference_fmus.build import INPUT_FILES, MODELS, build_reference_fmu

RUNS = [
    (model, version, interface, inp)
    for model, versions in MODELS.items()
    for version in versions
    for interface in ("cs", "me")
    for inp in (None, *INPUT_FILES.get(model, ()))
    # Roberts' Co-Simulation steps 1e8 s with its fixed internal step: FMPy does not finish it either
    if (model, interface) != ("Roberts", "cs")
]


def run_id(run: tuple) -> str:
    model, version, interface, inp = run
    return f"{model}-fmi{version}-{interface}" + (f"-{inp.parent.name}_{inp.name}" if inp else "")


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> dict[tuple[str, int], Path]:
    out = tmp_path_factory.mktemp("reference_fmus")
    return {(m, v): build_reference_fmu(m, v, out) for m, versions in MODELS.items() for v in versions}


def fmpy_column(ref: np.ndarray, name: str) -> np.ndarray | None:
    """FMPy's result column for one of our output names (an array element ``y[2]`` from ``y``)."""
    if name in ref.dtype.names:
        return np.asarray(ref[name], dtype=float)
    base, _, index = name.partition("[")
    if index and base in ref.dtype.names:
        values = np.asarray(ref[base], dtype=float).reshape(len(ref), -1)
        return values[:, int(index.rstrip("]")) - 1]
    return None


def exact_integer_inputs(inp: Path | None) -> set[str]:
    """Columns whose values FMPy reads as doubles that cannot hold them (|v| > 2**53): FMPy's numbers
    there are not the file's (Int64 / UInt64 extremes), so the file itself is the reference."""
    if inp is None:
        return set()
    import csv

    with inp.open(newline="") as f:
        rows = list(csv.reader(f))
    out = set()
    for j, name in enumerate(rows[0][1:], start=1):
        for r in rows[1:]:
            try:
                if abs(int(r[j])) > 2**53:
                    out.add(name.replace("_input", "_output"))
            except ValueError:
                pass
    return out


@pytest.mark.slow
@pytest.mark.parametrize("run", RUNS, ids=run_id)
def test_reference_fmu_matches_fmpy(reference, run):
    from fmpy import read_csv, read_model_description, simulate_fmu

    model, version, interface, inp = run
    fmu = reference[(model, version)]
    md = read_model_description(str(fmu))
    if inp is not None:
        header = inp.read_text().splitlines()[0].split(",")[1:]
        known = {v.name for v in md.modelVariables}
        unknown = [n for n in header if n not in known]
        if unknown:
            # FMPy drops columns that name no variable (here: an FMI 3.0 file on the FMI 2.0 FMU, so
            # it runs without those inputs); auv-cosim ignores them with a warning naming them, and
            # --strict refuses them by name; the results are compared with FMPy's below
            with pytest.raises(ValueError, match=r"column\(s\) \[.*\] are not inputs of"):
                simulate(fmu, interface=interface, input_csv=inp, strict=True)
    try:
        signals = read_csv(str(inp)) if inp is not None else None
    except ValueError:
        signals = None if inp is None else "unreadable"  # FMPy's read_csv cannot parse text cells
    if isinstance(signals, str):
        names, rows = simulate(fmu, interface=interface, input_csv=inp)
        assert len(rows) >= 2  # FMPy does not run it; ours completes
        return
    de = md.defaultExperiment
    # the same tolerance: the DefaultExperiment's, else ours (FMPy's own default is 1e-5)
    tolerance = float(de.tolerance) if de is not None and de.tolerance else 1e-8
    fmi_type = "CoSimulation" if interface == "cs" else "ModelExchange"
    t0, t1 = float(de.startTime or 0.0), float(de.stopTime)
    h = float(de.stepSize) if de.stepSize else (t1 - t0) / 500
    try:
        ref = simulate_fmu(
            str(fmu),
            fmi_type=fmi_type,
            input=signals,
            output_interval=h,
            record_events=False,
            relative_tolerance=tolerance,
        )
    except Exception as e:  # a run FMPy does not complete: ours completes or refuses by name
        try:
            simulate(fmu, interface=interface, input_csv=inp)
        except (ValueError, PlantError) as refused:
            assert inp is not None and str(inp) in str(refused)
        pytest.skip(f"FMPy does not complete this run: {e}")
    notes: list[str] = []
    names, rows = simulate(fmu, interface=interface, input_csv=inp, notes=notes)
    ours = np.array(rows, dtype=float)
    if notes and len(ours) == len(ref) + 1:
        ours = ours[:-1]  # the FMU ended the simulation: ours has the row of that instant, FMPy not
    assert len(ref) == len(ours), (len(ref), len(ours))
    assert np.allclose(ref["time"], ours[:, 0], rtol=0, atol=1e-9 * max(1.0, ours[-1, 0]))
    compared = 0
    skip = exact_integer_inputs(inp)
    for j, name in enumerate(names[1:], start=1):
        col = fmpy_column(ref, name)
        if col is None or name in skip:
            continue
        compared += 1
        if interface == "cs":
            tol = 1e-9 * max(1.0, float(np.max(np.abs(col))))
        else:
            tol = 1e-4 * max(1.0, float(np.max(np.abs(col))))
        err = np.abs(ours[:, j] - col)
        worst = int(np.argmax(err))
        assert err[worst] <= tol, f"{name} at t = {ours[worst, 0]}: ours {ours[worst, j]}, FMPy {col[worst]}"
    assert compared, f"no output compared: ours {names}, FMPy {ref.dtype.names}"


def test_feedthrough_every_integer_width_is_exact(reference, tmp_path):
    """Feedthrough's own input file: every FMI 3.0 integer type at both ends of its range, set and read
    back exactly (FMPy reads such a file as doubles: Int64 / UInt64 extremes do not survive)."""
    inp = INPUT_FILES["Feedthrough"][0]
    for interface in ("cs", "me"):
        names, rows = simulate(reference[("Feedthrough", 3)], interface=interface, input_csv=inp, stop=2)
        at = {n: i for i, n in enumerate(names)}
        first, last = rows[0], rows[-1]
        for t, lo, hi in (
            ("Int8", -128, 127),
            ("UInt8", 0, 255),
            ("Int16", -32768, 32767),
            ("UInt16", 0, 65535),
            ("Int32", -(2**31), 2**31 - 1),
            ("UInt32", 0, 2**32 - 1),
        ):
            assert first[at[f"{t}_output"]] == lo, (interface, t)  # the value at t0, set in initialisation
            assert last[at[f"{t}_output"]] == hi, (interface, t)
        # 64-bit: set and read back as exact ints (a double would round 2**63 - 1 to 2**63)
        assert last[at["Int64_output"]] == 2**63 - 1 and type(last[at["Int64_output"]]) is int
        assert last[at["UInt64_output"]] == 2**64 - 1 and first[at["Int64_output"]] == -(2**63)
        assert (
            type(last[at["Boolean_output"]]) is int and type(last[at["Float32_continuous_output"]]) is float
        )


def test_integer_outputs_keep_every_digit_in_the_csv(reference, tmp_path):
    """`fmu simulate --output`: an Int64 / UInt64 output beyond 2**53 is written with every digit (as
    FMPy's write_csv writes an integer column), a Boolean as 0/1, a Float64 as its repr."""
    inp = tmp_path / "in.csv"
    inp.write_text("time,Int64_input,UInt64_input,Boolean_input\n0,9007199254740993,18446744073709551615,1\n")
    out = tmp_path / "out.csv"
    args = ["fmu", "simulate", str(reference[("Feedthrough", 3)]), "--input", str(inp), "--stop", "1"]
    assert main([*args, "--step", "0.5", "--output", str(out)]) == 0
    header, *rows = [line.split(",") for line in out.read_text().splitlines()]
    row = dict(zip(header, rows[-1], strict=True))
    assert row["Int64_output"] == "9007199254740993" and row["UInt64_output"] == "18446744073709551615"
    assert row["Boolean_output"] == "1" and row["time"] == "1.0" and row["Float64_continuous_output"] == "0.0"


def test_feedthrough_discrete_input_is_held_and_an_event_in_me(reference, tmp_path):
    """Float64_discrete_input is piecewise constant: held between rows (not interpolated), set in
    Event Mode in Model Exchange (the FMU refuses it in Continuous-Time Mode), the t0 row applied."""
    csv = tmp_path / "in.csv"
    csv.write_text(
        "time,Float64_continuous_input,Float64_discrete_input,Int32_input,Boolean_input,Enumeration_input,"
        "Float32_continuous_input,Float32_discrete_input\n"
        "0,3,3,1,false,1,3,3\n1,3,3,1,false,1,3,3\n1,2,2,1,true,2,2,2\n2,4,3,5,true,2,4,3\n"
    )
    fmu = reference[("Feedthrough", 3)]
    for interface in ("cs", "me"):
        names, rows = simulate(fmu, interface=interface, input_csv=csv, stop=2, step=0.1)
        at = {n: i for i, n in enumerate(names)}
        by_t = {round(r[0], 6): r for r in rows}
        assert by_t[0.0][at["Float64_discrete_output"]] == 3.0
        assert by_t[0.0][at["Float64_continuous_output"]] == 3.0
        # between t = 1 and 2: discrete held at 2, continuous 2 -> 4 linearly, Int32 held at 1. A
        # Co-Simulation output at t shows the inputs set at t - h (before the step to t); Model
        # Exchange reads them at t
        lag = 0.1 if interface == "cs" else 0.0
        assert by_t[1.5][at["Float64_discrete_output"]] == 2.0
        assert by_t[1.5][at["Float64_continuous_output"]] == pytest.approx(3.0 - 2 * lag, abs=1e-12)
        assert by_t[1.5][at["Int32_output"]] == 1.0
        assert by_t[1.5][at["Boolean_output"]] == 1.0 and by_t[1.5][at["Enumeration_output"]] == 2.0
        assert by_t[1.5][at["Float32_discrete_output"]] == 2.0
        assert by_t[1.5][at["Float32_continuous_output"]] == pytest.approx(3.0 - 2 * lag, abs=1e-6)
        assert by_t[2.0][at["Int32_output"]] == (1.0 if lag else 5.0)
        assert by_t[2.0][at["Float64_discrete_output"]] == (2.0 if lag else 3.0)


@pytest.mark.parametrize(
    ("column", "cell", "message"),
    [
        (
            "Int8_input",
            "128",
            r"line 3, column 'Int8_input': 128 for 'Int8_input'; "
            r"valid: a whole number in \[-128, 127\]",
        ),
        ("UInt16_input", "-1", r"line 3, column 'UInt16_input': -1 .*valid: a whole number in \[0, 65535\]"),
        ("Int32_input", "1.5", r"line 3, column 'Int32_input': 1.5 .*valid: a whole number"),
        ("Boolean_input", "2", r"line 3, column 'Boolean_input': 2 .*valid: a Boolean: true / false / 1 / 0"),
        (
            "Enumeration_input",
            "7",
            r"column 'Enumeration_input': 7 .*valid: the value of an item of Option: 1 ",
        ),
        ("Float64_continuous_input", "abc", r"line 3, column 'Float64_continuous_input': 'abc'"),
    ],
)
def test_bad_input_values_are_refused_by_column_and_row(reference, tmp_path, capsys, column, cell, message):
    csv = tmp_path / "in.csv"
    csv.write_text(f"time,{column}\n0,1\n1,{cell}\n")
    argv = ["fmu", "simulate", str(reference[("Feedthrough", 3)]), "--input", str(csv), "--stop", "1"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    import re

    assert re.search(message, err), err
    assert str(csv) in err


def test_array_input_in_one_cell_or_element_columns(reference, tmp_path):
    """StateSpace's input u[3]: one cell of space-separated values, or u[1]..u[3] columns: the same."""
    one = tmp_path / "one.csv"
    one.write_text('time,u\n0,"1 2 3"\n5,"3 2 1"\n')
    cols = tmp_path / "cols.csv"
    cols.write_text("time,u[1],u[2],u[3]\n0,1,2,3\n5,3,2,1\n")
    fmu = reference[("StateSpace", 3)]
    for interface in ("cs", "me"):
        a = simulate(fmu, interface=interface, input_csv=one, step=0.5)
        b = simulate(fmu, interface=interface, input_csv=cols, step=0.5)
        assert a == b
        assert a[1][0][1:4] == (1.0, 2.0, 3.0)  # y = x + u at t0 (x0 = 0): the t0 row
    bad = tmp_path / "bad.csv"
    bad.write_text('time,u\n0,"1 2"\n')
    with pytest.raises(ValueError, match=r"line 2, column 'u': '1 2'; valid: 3 space-separated values"):
        simulate(fmu, input_csv=bad)


def test_string_input_is_set(reference, tmp_path):
    """A String input (upstream tests/resources/Feedthrough_in.csv; FMPy's reader cannot parse it)."""
    inp = INPUT_FILES["Feedthrough"][1]
    for version in (2, 3):
        for interface in ("cs", "me"):
            fmu = reference[("Feedthrough", version)]
            names, rows = simulate(fmu, interface=interface, input_csv=inp, stop=4, step=0.5)
            at = {n: i for i, n in enumerate(names)}
            by_t = {round(r[0], 6): r for r in rows}
            assert by_t[0.0][at["Int32_output"]] == 1.0 and by_t[4.0][at["Int32_output"]] == 2.0
            assert by_t[1.5][at["Float64_discrete_output"]] == 2.0  # after the jump at t = 1


def test_default_experiment_tolerance_is_used(reference, monkeypatch):
    """Roberts declares tolerance 1e-4: the default rtol; --rtol overrides it."""
    import orchestrator.fmi.cli as fmi_cli

    seen = []
    real = fmi_cli.open_fmu

    def spy(*args, **kwargs):
        seen.append(kwargs["relative_tolerance"])
        return real(*args, **kwargs)

    monkeypatch.setattr(fmi_cli, "open_fmu", spy)
    simulate(reference[("Roberts", 3)], interface="me", stop=1.0, step=0.5)
    simulate(reference[("Roberts", 3)], interface="me", stop=1.0, step=0.5, rtol=1e-7)
    simulate(reference[("Dahlquist", 3)], interface="me", stop=1.0, step=0.5)
    assert seen == [1e-4, 1e-7, 1e-8]
    assert math.isfinite(seen[0])


def test_inspect_says_what_simulate_will_do(reference, tmp_path, capsys):
    """`fmu inspect` on this machine: binary, compiled from sources, or cannot run, as `fmu simulate`
    then does (exit 0, 0, 2)."""
    import zipfile

    src = reference[("Dahlquist", 3)]
    no_binary = tmp_path / "sources-only.fmu"
    nothing = tmp_path / "no-binary.fmu"
    with zipfile.ZipFile(src) as zin:
        items = [(i, zin.read(i)) for i in zin.infolist()]
    for dst, keep in (
        (no_binary, lambda n: not n.startswith("binaries/")),
        (nothing, lambda n: n == "modelDescription.xml"),
    ):
        with zipfile.ZipFile(dst, "w") as zout:
            for i, data in items:
                if keep(i.filename):
                    zout.writestr(i, data)
    cases = ((src, "(its binary for x86_64-linux)", 0), (no_binary, "compiled from its sources/ with", 0))
    for fmu, said, code in (*cases, (nothing, "auv-cosim runs    nothing of this FMU", 2)):
        assert main(["fmu", "inspect", str(fmu)]) == 0
        out = capsys.readouterr().out
        assert said in out, out
        assert main(["fmu", "simulate", str(fmu), "--stop", "0.2"]) == code
        capsys.readouterr()
    assert main(["fmu", "inspect", str(nothing)]) == 0
    out = capsys.readouterr().out
    assert "auv-cosim cannot  Co-Simulation, Model Exchange on this machine: no binary for" in out
    assert "and no sources/" in out


def test_interface_map_binds_commands_to_integer_boolean_and_discrete_inputs(reference):
    """Through a map, commands drive an Int32, a discrete Float64 and a Boolean input (Model Exchange:
    set at events); a command an integer input cannot take is refused, naming it."""
    from agents.messages import MEASUREMENT_NAMES, Command
    from orchestrator.fmi.interface_map import parse_interface_map
    from orchestrator.fmi.loader import open_plant
    from orchestrator.fmi.plant import PlantError

    data = {
        "measurement": {n: {"variable": "Float64_continuous_output"} for n in MEASUREMENT_NAMES},
        "command": {
            "tau_u": {"variable": "Int32_input"},
            "tau_q": {"variable": "Float64_discrete_input", "scale": 2.0},
            "tau_r": {"variable": "Boolean_input"},
        },
        "disturbance": {"missing": ["tau_d1", "tau_d2", "tau_d3", "tau_d4", "tau_d5"]},
    }
    data["measurement"]["x"] = {"variable": "Float64_discrete_output"}
    imap = parse_interface_map(data, source="ft.map.toml")
    for interface in ("cs", "me"):
        with open_plant(reference[("Feedthrough", 3)], imap, name="ft", step=0.1, interface=interface) as p:
            p.step(0.0, 0.1, Command(7.0, 5.0, 1.0), (0.0,) * 5)
            if interface == "cs":
                p.step(0.1, 0.1, Command(7.0, 5.0, 1.0), (0.0,) * 5)  # CS: outputs show the inputs at t - h
            assert p.measure()[0] == 2.5  # tau_q = 2 * fmu: the FMU got 2.5
            with pytest.raises(
                PlantError, match=r"input 'tau_u'.*7\.5 for 'Int32_input'; valid: a whole number"
            ):
                p.step(p.time, 0.1, Command(7.5, 5.0, 1.0), (0.0,) * 5)
            with pytest.raises(
                PlantError, match=r"input 'tau_r'.*0\.5 for 'Boolean_input'; valid: a Boolean"
            ):
                p.step(p.time, 0.1, Command(7.0, 5.0, 0.5), (0.0,) * 5)


def test_simulate_with_map_refuses_a_column_for_a_missing_disturbance(reference, tmp_path, capsys):
    from agents.messages import MEASUREMENT_NAMES

    lines = ["[measurement]"] + [
        f'{n} = {{ variable = "Float64_continuous_output" }}' for n in MEASUREMENT_NAMES
    ]
    lines += [
        "[command]",
        'tau_u = { variable = "Int32_input" }',
        'tau_q = { variable = "Float64_discrete_input" }',
        'tau_r = { variable = "Float64_continuous_input" }',
        "[disturbance]",
        'missing = ["tau_d1", "tau_d2", "tau_d3", "tau_d4", "tau_d5"]',
    ]
    mp = tmp_path / "ft.map.toml"
    mp.write_text("\n".join(lines) + "\n")
    fmu = str(reference[("Feedthrough", 3)])
    good = tmp_path / "good.csv"
    good.write_text("time,tau_u,tau_r\n0,2,1.5\n1,3,2.5\n")
    out = tmp_path / "out.csv"
    assert main(["fmu", "simulate", fmu, "--map", str(mp), "--input", str(good), "--output", str(out)]) == 0
    rows = out.read_text().splitlines()
    assert (
        rows[1].split(",")[1] == "1.5"
    )  # x = Float64_continuous_output = tau_r at t0, set in initialisation
    bad = tmp_path / "bad.csv"
    bad.write_text("time,tau_u,tau_d2\n0,1,0.5\n")
    assert main(["fmu", "simulate", fmu, "--map", str(mp), "--input", str(bad)]) == 2
    assert "column 'tau_d2': the map" in capsys.readouterr().err


def test_inspect_lists_a_string_input_as_settable_not_left_alone(reference, capsys):
    """Feedthrough 3.0's String_input is set from an --input column (`fmu simulate`): `fmu inspect`
    says so, and lists only the types nothing reads or sets as left alone."""
    assert main(["fmu", "inspect", str(reference[("Feedthrough", 3)])]) == 0
    out = capsys.readouterr().out
    left_alone = next(line for line in out.splitlines() if line.startswith("left alone"))
    assert "String_output (String)" in left_alone and "String_input" not in left_alone
    assert "string inputs     String_input: set from an --input column, else their start values" in out


def test_a_parameter_or_start_value_is_checked_against_its_type_like_an_input(reference, tmp_path, capsys):
    """`fmu simulate --param`: a value the variable's type cannot hold is refused naming it and what
    is valid (never wrapped, truncated or rounded: 300 into an Int8 was 44), a whole number stays
    exact to the last digit, true/false are Booleans and an enumeration item may be named."""
    fmu = reference[("Feedthrough", 3)]
    base = ["fmu", "simulate", str(fmu), "--stop", "0.1", "--step", "0.1"]
    refused = {
        "Int8_input=300": "a whole number in [-128, 127] (Int8)",
        "Int16_input=2.5": "a whole number in [-32768, 32767] (Int16)",
        "UInt8_input=-1": "a whole number in [0, 255] (UInt8)",
        "UInt64_input=18446744073709551616": "a whole number in [0, 18446744073709551615] (UInt64)",
        "Boolean_input=2": "a Boolean: true / false / 1 / 0",
        "Float64_tunable_parameter=nan": "a finite number",
        "Float64_tunable_parameter=true": "True for 'Float64_tunable_parameter'; valid: a finite number",
        "Int32_input=false": "False for 'Int32_input'; valid: a whole number",
        "Enumeration_input=7": "an item of Option",
        "Int8_input=x": "'x' for 'Int8_input'; valid: a whole number in [-128, 127]",
    }
    for item, valid in refused.items():
        assert main([*base, "--param", item, "--output", str(tmp_path / "no.csv")]) == 2, item
        err = capsys.readouterr().err
        assert valid in err and item.split("=")[0] in err, (item, err)
        assert not (tmp_path / "no.csv").exists()
    out = tmp_path / "out.csv"
    taken = ["Int64_input=9007199254740993", "UInt64_input=18446744073709551615", "Boolean_input=true"]
    args = [*base, *(a for t in taken for a in ("--param", t)), "--param", "Enumeration_input=Option 2"]
    assert main([*args, "--output", str(out)]) == 0, capsys.readouterr().err
    header, *rows = [line.split(",") for line in out.read_text().splitlines()]
    row = dict(zip(header, rows[-1], strict=True))
    assert row["Int64_output"] == "9007199254740993" and row["UInt64_output"] == "18446744073709551615"
    assert row["Boolean_output"] == "1" and row["Enumeration_output"] == "2"
