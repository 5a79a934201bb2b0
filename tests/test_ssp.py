"""SSP systems as plants: read, stepped by the jacobi and gauss-seidel masters, checked against FMPy.

FMPy's ``simulate_ssp`` is the independent engine: with ``--master jacobi`` the outputs of
`auv-cosim fmu simulate SYSTEM.ssp` match it to round-off. Its rows are labelled with the time at
the start of the step whose result they hold (row i holds the values at t_{i+1}), ours with the
time the values belong to (row 0 is t_0): FMPy's row i is our row i + 1.
"""

from __future__ import annotations

import csv
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy.ssp.simulation import simulate_ssp
from fmpy.ssp.ssd import read_ssv

from fmus.build import ensure_built
from orchestrator.cli import main as cli_main
from orchestrator.fmi.loader import open_fmu
from orchestrator.fmi.plant import PlantError
from orchestrator.fmi.ssp import SSPError, read_system
from tests.fixtures import plant_fixtures as _fx
from tests.fixtures.ssp_files import Comp, Sub, write_ssp

auv_fmus = _fx.auv_fmus  # pytest fixture
auv_map = _fx.auv_map  # pytest fixture
mworks_fmu = _fx.mworks_fmu  # pytest fixture

STATES = ["x", "y", "z", "theta", "psi", "u", "v", "w", "q", "r"]
TAUS = ["tau_u", "tau_q", "tau_r"]
H, STOP = 0.01, 2.0


@pytest.fixture(scope="module")
def parts(tmp_path_factory) -> dict[str, Path]:
    """hull.fmu (the reference 5-DOF AUV), thrusters.fmu, sensors.fmu: from the built reference system."""
    out = tmp_path_factory.mktemp("parts")
    with zipfile.ZipFile(ensure_built("auv-system")) as zf:
        for name in ("hull", "thrusters", "sensors"):
            (out / f"{name}.fmu").write_bytes(zf.read(f"resources/{name}.fmu"))
    return {n: out / f"{n}.fmu" for n in ("hull", "thrusters", "sensors")}


def _inputs_csv(path: Path, names: list[str], stop: float = STOP, h: float = H) -> Path:
    t = np.arange(0, round(stop / h) + 1) * h
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["time", *names])
        for tk in t:
            w.writerow([repr(float(tk))] + [repr(float(_u(j, tk))) for j in range(len(names))])
    return path


def _u(j: int, t: float) -> float:
    return [40.0 + 20.0 * np.sin(0.7 * t), 3.0 * np.cos(1.3 * t), 2.0 * np.sin(0.4 * t + 1.0)][j % 3] * (
        1 + j // 3
    )


def _read_csv(path: Path) -> dict[str, np.ndarray]:
    with path.open() as f:
        rows = list(csv.reader(f))
    return {n: np.array([float(r[i]) for r in rows[1:]]) for i, n in enumerate(rows[0])}


def _fmpy(ssp: Path, csv_path: Path, names: list[str], parameter_set=None, stop: float = STOP) -> np.ndarray:
    data = _read_csv(csv_path)
    inputs = {n: (lambda t, n=n: float(np.interp(t, data["time"], data[n]))) for n in names}
    return simulate_ssp(str(ssp), stop_time=stop, step_size=H, input=inputs, parameter_set=parameter_set)


def _simulate(ssp: Path, csv_path: Path, out: Path, *extra: str) -> dict[str, np.ndarray]:
    argv = ["fmu", "simulate", str(ssp), "--input", str(csv_path), "--output", str(out)]
    argv += ["--step", str(H), "--stop", str(STOP), *extra]
    assert cli_main(argv) == 0
    return _read_csv(out)


def _compare(ours: dict[str, np.ndarray], ref: np.ndarray, outputs: list[str], tol: float = 1e-9) -> float:
    n = len(ref)
    worst = 0.0
    for name in outputs:
        d = np.max(np.abs(ours[name][1 : n + 1] - ref[name]))
        assert d <= tol * max(1.0, np.max(np.abs(ref[name]))), (name, d)
        worst = max(worst, d)
    return worst


def _chain(parts: dict[str, Path], tmp: Path) -> Path:
    """system tau_* -> thrusters (T = 0: feed-through) -> thrusters2 (feed-through) -> hull -> x..r."""
    t2 = tmp / "thrusters2.fmu"
    t2.write_bytes(parts["thrusters"].read_bytes())
    comps = [
        Comp("thr", parts["thrusters"], [f"{c}_cmd" for c in TAUS], TAUS),
        Comp("thr2", t2, [f"{c}_cmd" for c in TAUS], TAUS),
        Comp("hull", parts["hull"], TAUS, STATES),
    ]
    conns = [(None, c, "thr", f"{c}_cmd") for c in TAUS]
    conns += [("thr", c, "thr2", f"{c}_cmd") for c in TAUS]
    conns += [("thr2", c, "hull", c) for c in TAUS]
    conns += [("hull", s, None, s) for s in STATES]
    return write_ssp(tmp / "chain.ssp", TAUS, STATES, comps, conns)


def test_chain_with_feedthrough_matches_fmpy(parts, tmp_path):
    ssp = _chain(parts, tmp_path)
    csv_path = _inputs_csv(tmp_path / "in.csv", TAUS)
    ours = _simulate(ssp, csv_path, tmp_path / "out.csv", "--master", "jacobi")
    ref = _fmpy(ssp, csv_path, TAUS)
    assert list(ours) == ["time", *STATES]
    assert ours["time"][1] == pytest.approx(H) and ours["time"][-1] == pytest.approx(STOP)
    _compare(ours, ref, STATES)
    assert np.max(np.abs(ref["x"])) > 0.1  # the vehicle moved: the comparison is not of zeros


def test_gauss_seidel_has_no_delay_in_a_feedthrough_chain(parts, tmp_path):
    """Jacobi: each connection carries the value of the previous step, so the hull at the end of a
    chain of two feed-through thrusters (three connections) sees the system input three steps late
    (zero at first).
    Gauss-Seidel steps thr, thr2, hull in that order with the values just produced: the hull sees
    the input of the same step, exactly as the hull alone driven by the input."""
    ssp = _chain(parts, tmp_path)
    n = 150
    u = [[_u(j, k * H) for j in range(3)] + [0.0] * 5 for k in range(n)]

    def run(path: Path, master: str | None, inputs: list[list[float]]) -> np.ndarray:
        kw = {"master": master} if master else {"inputs": ["tau_u", "tau_q", "tau_r"], "outputs": STATES}
        p = open_fmu(path, step=H, **kw)
        rows = [p.measure()]
        for k in range(n):
            p.advance(k * H, H, inputs[k][: len(p.input_names)])
            rows.append(p.measure())
        p.close()
        return np.array(rows)

    jac = run(ssp, "jacobi", u)
    gs = run(ssp, "gauss-seidel", u)
    alone = run(parts["hull"], None, u)
    delayed = run(parts["hull"], None, [[0.0] * 8] * 3 + u[:-3])
    assert np.array_equal(gs, alone)  # no delay, bit for bit
    assert np.array_equal(jac, delayed)  # three steps of delay, bit for bit
    assert np.max(np.abs(gs - jac)) > 1e-3


def test_parameter_set_from_ssv_matches_fmpy(tmp_path):
    """The reference system binds resources/standard.ssv (lagged, saturated thrusters, a 1 cm
    position quantum); FMPy gets the same set through its own argument."""
    ssp = ensure_built("auv-system")
    csv_path = _inputs_csv(tmp_path / "in.csv", TAUS)
    ours = _simulate(ssp, csv_path, tmp_path / "out.csv", "--master", "jacobi")
    ref = _fmpy(ssp, csv_path, TAUS, parameter_set=read_ssv(str(ssp), resource="resources/standard.ssv"))
    _compare(ours, ref, STATES)
    x = ours["x"][1:]
    assert np.allclose(x, np.round(x / 0.01) * 0.01, atol=1e-12)  # quantised: the set was applied
    plain = _fmpy(ssp, csv_path, TAUS)  # without the set FMPy differs: the comparison can fail
    assert np.max(np.abs(plain["x"] - ref["x"])) > 1e-3


def test_heavy_parameter_set_on_the_command_line(tmp_path):
    ssp = ensure_built("auv-system")
    csv_path = _inputs_csv(tmp_path / "in.csv", TAUS)
    ours = _simulate(
        ssp, csv_path, tmp_path / "out.csv", "--master", "jacobi", "--parameter-set", "resources/heavy.ssv"
    )
    ref = _fmpy(ssp, csv_path, TAUS, parameter_set=read_ssv(str(ssp), resource="resources/heavy.ssv"))
    _compare(ours, ref, STATES)


def test_independent_vehicles_and_a_third_party_style_component(parts, tmp_path):
    """Four hulls side by side, each with its own inputs and outputs (copies of one FMU file)."""
    comps, conns, ins, outs = [], [], [], []
    for i in range(4):
        fmu = tmp_path / f"hull{i}.fmu"
        fmu.write_bytes(parts["hull"].read_bytes())
        comps.append(Comp(f"v{i}", fmu, TAUS, ["x", "psi", "u"]))
        for c in TAUS:
            ins.append(f"{c}_{i}")
            conns.append((None, f"{c}_{i}", f"v{i}", c))
        for s in ("x", "psi", "u"):
            outs.append(f"{s}_{i}")
            conns.append((f"v{i}", s, None, f"{s}_{i}"))
    ssp = write_ssp(tmp_path / "four.ssp", ins, outs, comps, conns)
    csv_path = _inputs_csv(tmp_path / "in.csv", ins)
    for master in ("jacobi", "gauss-seidel"):
        ours = _simulate(ssp, csv_path, tmp_path / f"out-{master}.csv", "--master", master)
        if master == "jacobi":
            _compare(ours, _fmpy(ssp, csv_path, ins), outs)
    # independent components: gauss-seidel differs from jacobi only by the input's one-step delay
    assert not np.array_equal(ours["x_0"], _read_csv(tmp_path / "out-jacobi.csv")["x_0"])


def test_nested_system_matches_fmpy(parts, tmp_path):
    """The thrusters inside a sub-system: connections are traced through its connectors."""
    sub = Sub(
        "drive",
        [f"c_{c}" for c in TAUS],
        [f"f_{c}" for c in TAUS],
        [Comp("thr", parts["thrusters"], [f"{c}_cmd" for c in TAUS], TAUS)],
        [(None, f"c_{c}", "thr", f"{c}_cmd") for c in TAUS] + [("thr", c, None, f"f_{c}") for c in TAUS],
    )
    comps = [Comp("hull", parts["hull"], TAUS, STATES)]
    conns = [(None, c, "drive", f"c_{c}") for c in TAUS] + [("drive", f"f_{c}", "hull", c) for c in TAUS]
    conns += [("hull", s, None, s) for s in STATES]
    ssp = write_ssp(tmp_path / "nested.ssp", TAUS, STATES, comps, conns, subs=[sub])
    system = read_system(ssp)
    assert [c.name for c in system.components] == ["hull", "drive.thr"]
    assert {(lk.start.path, lk.end.path) for lk in system.links} >= {
        ("tau_u", "drive.thr.tau_u_cmd"),
        ("drive.thr.tau_u", "hull.tau_u"),
    }
    system.close()
    csv_path = _inputs_csv(tmp_path / "in.csv", TAUS)
    ours = _simulate(
        ssp, csv_path, tmp_path / "out.csv", "--master", "jacobi", "--variables", "drive.thr.tau_u"
    )
    _compare(ours, _fmpy(ssp, csv_path, TAUS), STATES)
    assert "drive.thr.tau_u" in ours


def test_whole_command_in_a_process(parts, tmp_path):
    ssp = _chain(parts, tmp_path)
    csv_path = _inputs_csv(tmp_path / "in.csv", TAUS)
    out = tmp_path / "out.csv"
    cmd = [sys.executable, "-m", "orchestrator.cli", "fmu", "simulate", str(ssp), "--input", str(csv_path)]
    cmd += ["--output", str(out), "--step", str(H), "--stop", str(STOP), "--master", "jacobi"]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    _compare(_read_csv(out), _fmpy(ssp, csv_path, TAUS), STATES)


def test_reference_system_reproduces_the_monolithic_fmu(parts):
    """Ideal thrusters (T = 0, no saturation) and sensors (no bias, no quantum), gauss-seidel: the
    system's measurement equals the monolithic reference FMU's, state by state."""
    ssp = ensure_built("auv-system")
    ideal = {"thrusters.T": 0.0, "thrusters.tau_u_max": 1e9, "thrusters.tau_q_max": 1e9}
    ideal |= {"thrusters.tau_r_max": 1e9, "sensors.q_pos": 0.0}
    from orchestrator.fmi.loader import open_plant

    sys_plant = open_plant(
        ssp, ensure_built_map(), name="s", step=0.05, parameters=ideal, initial_state={"psi": 0.3, "u": 0.5}
    )
    mono = open_plant(
        ensure_built("auv5dof-fmi2"),
        ensure_built_map("auv5dof-fmi2"),
        name="m",
        step=0.05,
        interface="cs",
        initial_state={"psi": 0.3, "u": 0.5},
    )
    from agents.messages import Command

    worst = 0.0
    for k in range(400):
        t = k * 0.05
        cmd = Command(30.0 + 10 * np.sin(t), 2.0 * np.cos(0.5 * t), 1.5 * np.sin(0.3 * t))
        dist = [0.5, 0.1, 0.0, 0.2, -0.1]
        sys_plant.step(t, 0.05, cmd, dist)
        mono.step(t, 0.05, cmd, dist)
        worst = max(worst, float(np.max(np.abs(np.array(sys_plant.measure()) - np.array(mono.measure())))))
    assert worst <= 1e-12
    assert abs(mono.measure()[0]) > 1.0
    sys_plant.close()
    mono.close()


def ensure_built_map(name: str = "auv-system") -> Path:
    from fmus.build import builtin_map

    return builtin_map(name)


# ---------------------------------------------------------------------------------- refusals


def _run_cli(*argv: str, capsys) -> tuple[int, str]:
    code = cli_main(list(argv))
    return code, capsys.readouterr().err


def test_algebraic_loop_is_refused_naming_it(parts, tmp_path, capsys):
    """Two feed-through sensors feeding each other: no order can give either the other's output of
    the same step. Jacobi runs it (each connection one step late)."""
    s2 = tmp_path / "sensors2.fmu"
    s2.write_bytes(parts["sensors"].read_bytes())
    comps = [Comp("a", parts["sensors"], ["x"], ["x_m"]), Comp("b", s2, ["x"], ["x_m"])]
    conns = [("a", "x_m", "b", "x"), ("b", "x_m", "a", "x"), ("a", "x_m", None, "y")]
    ssp = write_ssp(tmp_path / "loop.ssp", [], ["y"], comps, conns)
    code, err = _run_cli("fmu", "simulate", str(ssp), "--master", "gauss-seidel", capsys=capsys)
    assert code == 2
    assert "algebraic loop" in err and "a.x_m -> b.x_m -> a.x_m" in err
    assert _run_cli("fmu", "simulate", str(ssp), "--master", "jacobi", "--stop", "0.1", capsys=capsys)[0] == 0


def test_a_cycle_through_a_state_is_ordered_not_refused(parts, tmp_path):
    """hull -> sensors -> back into the hull: the hull's outputs do not depend directly on its
    inputs, so gauss-seidel steps the hull first (with the sensors' output of t_k), then the sensors."""
    comps = [
        Comp("sens", parts["sensors"], ["u"], ["u_m"]),
        Comp("hull", parts["hull"], ["tau_u", "tau_d1"], ["u"]),
    ]
    conns = [
        ("hull", "u", "sens", "u"),
        ("sens", "u_m", "hull", "tau_d1"),
        (None, "f", "hull", "tau_u"),
        ("sens", "u_m", None, "y"),
    ]
    ssp = write_ssp(tmp_path / "cycle.ssp", ["f"], ["y"], comps, conns)
    p = open_fmu(ssp, step=H, master="gauss-seidel")
    assert [p.system.components[i].name for i in p.order] == ["hull", "sens"]
    for k in range(10):
        p.advance(k * H, H, [10.0])
    assert p.measure()[0] > 0
    p.close()


def _bad(tmp_path: Path, parts, **change) -> Path:
    comps = [
        Comp("hull", parts["hull"], change.get("inputs", ["tau_u"]), ["x"], types=change.get("types", {}))
    ]
    conns = change.get("conns", [(None, "f", "hull", "tau_u"), ("hull", "x", None, "y")])
    return write_ssp(
        tmp_path / "bad.ssp", ["f"], ["y"], comps, conns, ssd=change.get("ssd"), skip=change.get("skip", ())
    )


@pytest.mark.parametrize(
    ("change", "expected"),
    [
        ({"skip": ("resources/hull.fmu",)}, ["missing resource", "resources/hull.fmu"]),
        (
            {"conns": [(None, "f", "hull", "tau_x"), ("hull", "x", None, "y")]},
            ["no connector 'tau_x'", "connection 1"],
        ),
        (
            {"conns": [(None, "f", "hul", "tau_u"), ("hull", "x", None, "y")]},
            ["element 'hul' does not exist", "hull"],
        ),
        ({"conns": [(None, "f", "hull", "tau_u")]}, ["system output 'y'", "unbound input"]),
        ({"types": {"tau_u": "Integer"}}, ["type mismatch"]),
        (
            {
                "inputs": ["tau_u", "tau_x"],
                "conns": [
                    (None, "f", "hull", "tau_u"),
                    (None, "f", "hull", "tau_x"),
                    ("hull", "x", None, "y"),
                ],
            },
            ["'tau_x' is not a variable of the FMU", "unknown connector"],
        ),
        (  # an input connector connected to nothing must still be an input of the FMU
            {"inputs": ["tau_u", "bogus"]},
            ["input connector 'bogus' is not a variable of the FMU", "unknown connector"],
        ),
        ({"inputs": ["tau_u", "x"]}, ["input connector 'x' is the FMU's output", "unknown connector"]),
        ({"ssd": "<ssd:SystemStructureDescription"}, ["not well-formed XML"]),
        (
            {
                "ssd": '<?xml version="1.0"?><ssd:SystemStructureDescription '
                'xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription" version="1.0" '
                'name="x"><ssd:Bogus/></ssd:SystemStructureDescription>'
            },
            ["not valid SSP 1.0", "Bogus"],
        ),
    ],
)
def test_bad_systems_are_refused_with_exit_2(parts, tmp_path, capsys, change, expected):
    ssp = _bad(tmp_path, parts, **change)
    code, err = _run_cli("fmu", "simulate", str(ssp), "--stop", "0.1", capsys=capsys)
    assert code == 2, err
    assert str(ssp) in err
    for text in expected:
        assert text in err, err
    assert not list(Path(tempfile.gettempdir()).glob("ssp-*/000/hull.fmu"))  # nothing left extracted


def test_an_unconnected_component_input_keeps_its_start_value_or_is_refused_strictly(parts, tmp_path, capsys):
    ssp = _bad(tmp_path, parts, inputs=["tau_u", "tau_q"])
    code, err = _run_cli("fmu", "simulate", str(ssp), "--stop", "0.1", "--strict", capsys=capsys)
    assert code == 2 and "'hull.tau_q'" in err and "unbound input" in err and str(ssp) in err
    with open_fmu(ssp, step=H, master="jacobi") as p:
        assert p.system.component("hull").unconnected == ["tau_q"]
        p.advance(0.0, H, [5.0])


def test_missing_binary_for_this_platform(parts, tmp_path, capsys):
    stripped = tmp_path / "nobin.fmu"
    with zipfile.ZipFile(parts["hull"]) as src, zipfile.ZipFile(stripped, "w") as dst:
        for item in src.infolist():
            if not item.filename.startswith(("binaries/", "sources/")):
                dst.writestr(item, src.read(item.filename))
    comps = [Comp("hull", stripped, ["tau_u"], ["x"])]
    ssp = write_ssp(
        tmp_path / "nobin.ssp", ["f"], ["y"], comps, [(None, "f", "hull", "tau_u"), ("hull", "x", None, "y")]
    )
    code, err = _run_cli("fmu", "simulate", str(ssp), "--stop", "0.1", capsys=capsys)
    assert code == 2 and "binar" in err.lower(), err


def test_not_an_archive_and_no_ssd(tmp_path, capsys):
    junk = tmp_path / "junk.ssp"
    junk.write_text("hello")
    code, err = _run_cli("fmu", "inspect", str(junk), capsys=capsys)
    assert code == 2 and "not a zip archive" in err
    empty = tmp_path / "empty.ssp"
    with zipfile.ZipFile(empty, "w") as zf:
        zf.writestr("other.ssd", "<x/>")
    code, err = _run_cli("fmu", "inspect", str(empty), capsys=capsys)
    assert code == 2 and "no SystemStructure.ssd" in err and "other.ssd" in err
    with pytest.raises(SSPError, match="not found"):
        read_system(tmp_path / "nothing.ssp")


def test_unsupported_elements_are_named(parts, tmp_path):
    mapping = (
        '<ssc:BooleanMappingTransformation><ssc:MapEntry source="true" target="false"/>'
        "</ssc:BooleanMappingTransformation>"
    )
    ssp = _bad(tmp_path, parts, conns=[(None, "f", "hull", "tau_u", mapping), ("hull", "x", None, "y")])
    with pytest.raises(SSPError, match="BooleanMappingTransformation is not supported"):
        read_system(ssp)


def test_linear_transformation_and_unit_conversion(parts, tmp_path):
    """ssc:LinearTransformation scales a connection (FMPy ignores it: not compared)."""
    lt = '<ssc:LinearTransformation factor="2.0" offset="1.0"/>'
    ssp = _bad(tmp_path, parts, conns=[(None, "f", "hull", "tau_u", lt), ("hull", "x", None, "y")])
    system = read_system(ssp)
    link = next(lk for lk in system.links if lk.end.path == "hull.tau_u")
    assert (link.factor, link.offset) == (2.0, 1.0)
    system.close()


def test_inspect_lists_components_and_order(capsys):
    ssp = ensure_built("auv-system")
    assert cli_main(["fmu", "inspect", str(ssp)]) == 0
    out = capsys.readouterr().out
    for text in (
        "components (3)",
        "thrusters.tau_u -> hull.tau_u",
        "resources/heavy.ssv",
        "gauss-seidel order thrusters -> hull -> sensors",
    ):
        assert text in out


def test_check_and_draft_map(tmp_path, capsys):
    ssp = ensure_built("auv-system")
    code = cli_main(["fmu", "check", str(ssp), "--map", str(ensure_built_map())])
    out = capsys.readouterr().out
    assert code == 0, out
    draft = tmp_path / "draft.toml"
    assert cli_main(["fmu", "check", str(ssp), "--draft-map", str(draft)]) == 0
    assert 'variable = "x"' in draft.read_text()


def test_fmu_only_flags_refused_for_an_fmu(parts, capsys):
    code, err = _run_cli("fmu", "simulate", str(parts["hull"]), "--parameter-set", "x.ssv", capsys=capsys)
    assert code == 2 and "--parameter-set" in err


def test_parameters_errors_name_the_component(tmp_path):
    ssp = ensure_built("auv-system")
    with pytest.raises(PlantError, match="components"):
        open_fmu(ssp, step=H, parameters={"nosuch.M": 1.0})
    with pytest.raises(PlantError, match=r"'fmu.hull' \(hull.fmu\).*NoSuchVariable"):
        open_fmu(ssp, step=H, parameters={"hull.NoSuchVariable": 1.0})


def test_component_flags_as_for_a_single_fmu(mworks_fmu, tmp_path, capsys):
    """An MWORKS-like component (FMI 3.0 CS, fixedInternalStepSize 0.002 s without variable steps,
    canBeInstantiatedOnlyOncePerProcess: its own worker process): --strict refuses a step that is not
    a multiple of its fixed step, naming the system and the component; 0.01 s runs, and
    gauss-seidel's start-up pass reaches the worker."""
    fmu, _ = mworks_fmu
    comps = [Comp("auv", fmu, ["thruster.tau_u"], ["auv.body.x"])]
    conns = [(None, "f", "auv", "thruster.tau_u"), ("auv", "auv.body.x", None, "y")]
    ssp = write_ssp(tmp_path / "mw.ssp", ["f"], ["y"], comps, conns)
    code, err = _run_cli(
        "fmu", "simulate", str(ssp), "--step", "0.003", "--stop", "0.03", "--strict", capsys=capsys
    )
    assert code == 2 and "fixedInternalStepSize" in err and "component 'auv'" in err and str(ssp) in err
    with open_fmu(ssp, step=0.01, master="gauss-seidel") as p:
        assert type(p.components[0]).__name__ == "IsolatedPlant"
        for k in range(20):
            p.advance(k * 0.01, 0.01, [20.0])
        assert p.measure()[0] > 0.0


def test_a_model_exchange_component(parts, tmp_path):
    """implementation="ModelExchange": the component runs through the integrator adapter."""
    ssp = _bad(tmp_path, parts)
    text = zipfile.ZipFile(ssp).read("SystemStructure.ssd").decode()
    text = text.replace(
        'source="resources/hull.fmu"', 'source="resources/hull.fmu" implementation="ModelExchange"'
    )
    ssp2 = _bad(tmp_path, parts, ssd=text)
    with open_fmu(ssp2, step=0.01, master="gauss-seidel") as me, open_fmu(ssp, step=0.01) as cs:
        assert type(me.components[0]).__name__ == "ModelExchangePlant"
        for k in range(100):
            me.advance(k * 0.01, 0.01, [30.0])
            cs.advance(k * 0.01, 0.01, [30.0])
        assert me.measure()[0] == pytest.approx(cs.measure()[0], rel=1e-6, abs=1e-9)


SYSPLORER = Path(__file__).resolve().parents[1].parent / "shared" / "fixtures" / "mworks-sysplorer-2024a"
SYSPLORER_CS = SYSPLORER / "2.0" / "cs" / "linux64"


@pytest.mark.skipif(not SYSPLORER_CS.is_dir(), reason=f"the Sysplorer fixture FMUs are not at {SYSPLORER}")
def test_third_party_components_match_fmpy(parts, tmp_path):
    """The reference hull feeding MWORKS Sysplorer's CoupledClutches (FMI 2.0 CS, a third-party FMU),
    beside Sysplorer's BouncingBall: 20 s at 0.01 s, every system output against FMPy."""
    cc, bb = (SYSPLORER_CS / m / f"{m}.fmu" for m in ("CoupledClutches", "BouncingBall"))
    comps = [
        Comp("hull", parts["hull"], ["tau_u", "tau_r"], ["x", "u", "psi"]),
        Comp("cc", cc, ["step2"], ["J1_w", "J4_w"]),
        Comp("bb", bb, [], ["h"]),
    ]
    conns = [(None, "f", "hull", "tau_u"), (None, "g", "hull", "tau_r"), ("hull", "u", "cc", "step2")]
    conns += [("hull", "x", None, "x"), ("hull", "psi", None, "psi"), ("cc", "J1_w", None, "w1")]
    conns += [("cc", "J4_w", None, "w4"), ("bb", "h", None, "h")]
    outs = ["x", "psi", "w1", "w4", "h"]
    ssp = write_ssp(tmp_path / "tp.ssp", ["f", "g"], outs, comps, conns)
    csv_path = _inputs_csv(tmp_path / "in.csv", ["f", "g"], stop=20.0)
    argv = ["fmu", "simulate", str(ssp), "--input", str(csv_path), "--output", str(tmp_path / "o.csv")]
    assert cli_main([*argv, "--step", "0.01", "--stop", "20", "--master", "jacobi"]) == 0
    ours = _read_csv(tmp_path / "o.csv")
    _compare(ours, _fmpy(ssp, csv_path, ["f", "g"], stop=20.0), outs)


def test_a_set_bound_to_a_component_with_fmpy_style_names(parts, tmp_path):
    """One .ssv for both engines: bound to the component in the SSD (names relative to it, or with
    the component's name in front, as FMPy's parameter_set needs them) and given to FMPy."""
    member = "resources/hull.ssv"
    comps = [Comp("hull", parts["hull"], TAUS, STATES, binding=member)]
    conns = [(None, c, "hull", c) for c in TAUS] + [("hull", s, None, s) for s in STATES]
    ssp = write_ssp(
        tmp_path / "b.ssp", TAUS, STATES, comps, conns, ssv={member: {"hull.M": 60.0, "hull.u0": 1.0}}
    )
    csv_path = _inputs_csv(tmp_path / "in.csv", TAUS)
    ours = _simulate(ssp, csv_path, tmp_path / "o.csv", "--master", "jacobi")
    assert ours["u"][0] == 1.0  # the set applied (the hull starts at 1 m/s)
    _compare(ours, _fmpy(ssp, csv_path, TAUS, parameter_set=read_ssv(str(ssp), resource=member)), STATES)


def test_set_parameter_during_a_run_names_component_and_rule(tmp_path):
    ssp = ensure_built("auv-system")
    with open_fmu(ssp, step=H) as p:
        with pytest.raises(PlantError, match=r"'thrusters.T'|variable 'T'.*tunable"):
            p.check_parameter("thrusters.T", 0.3)
        with pytest.raises(PlantError, match="components"):
            p.check_parameter("T", 0.3)


def test_nothing_left_extracted_after_close_or_failure(tmp_path, monkeypatch):
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    tempfile.tempdir = None  # re-read TMPDIR
    try:
        ssp = ensure_built("auv-system")
        open_fmu(ssp, step=H).close()
        with pytest.raises(PlantError, match="master"):
            open_fmu(ssp, step=H, master="newton")
        with pytest.raises(PlantError):
            open_fmu(ssp, step=H, parameters={"hull.NoSuch": 1.0})
        assert [p.name for p in tmp_path.iterdir()] == []
    finally:
        tempfile.tempdir = None


@pytest.mark.parametrize(
    ("value", "expected"),
    [
        ('<ssv:Boolean value="true"/>', "a Boolean value for the FMU's Real variable 'M'"),
        ('<ssv:Real value="NaN"/>', "value 'NaN' is not a valid Real"),
        ('<ssv:Real value="inf"/>', "value 'inf' is not a valid Real"),
        ('<ssv:Integer value="1.5"/>', "value '1.5' is not a valid Integer; valid: a whole number"),
        ('<ssv:Real value="60000" unit="g"/>', "unit 'g', but the FMU variable 'M' is in"),
    ],
)
def test_a_bound_value_of_the_wrong_type_or_unit_is_refused(parts, tmp_path, capsys, value, expected):
    member = "resources/hull.ssv"
    comps = [Comp("hull", parts["hull"], TAUS, STATES, binding=member)]
    conns = [(None, c, "hull", c) for c in TAUS] + [("hull", s, None, s) for s in STATES]
    ssp = write_ssp(tmp_path / "t.ssp", TAUS, STATES, comps, conns, ssv={member: {"M": value}})
    code, err = _run_cli("fmu", "simulate", str(ssp), "--stop", "0.1", capsys=capsys)
    assert code == 2, err
    assert str(ssp) in err and expected in err, err


def test_an_integer_value_for_a_real_and_a_unit_the_variable_has_are_taken(parts, tmp_path):
    from fmpy import read_model_description

    unit = next(v.unit for v in read_model_description(str(parts["hull"])).modelVariables if v.name == "M")
    member = "resources/hull.ssv"
    comps = [Comp("hull", parts["hull"], TAUS, STATES, binding=member)]
    conns = [(None, c, "hull", c) for c in TAUS] + [("hull", s, None, s) for s in STATES]
    for i, element in enumerate(['<ssv:Integer value="60"/>', f'<ssv:Real value="60.0" unit="{unit}"/>']):
        if unit is None and "unit" in element:
            continue
        ssp = write_ssp(tmp_path / f"ok{i}.ssp", TAUS, STATES, comps, conns, ssv={member: {"M": element}})
        with open_fmu(ssp, step=H, master="jacobi") as p:
            assert p.system.component("hull").parameters["M"] == 60.0


def test_two_elements_of_one_name_and_a_component_that_is_no_fmu_are_named(parts, tmp_path, capsys):
    twice = [Comp("hull", parts["hull"], ["tau_u"], ["x"]), Comp("hull", parts["hull"], ["tau_u"], ["x"])]
    ssp = write_ssp(
        tmp_path / "twice.ssp", ["f"], ["y"], twice, [(None, "f", "hull", "tau_u"), ("hull", "x", None, "y")]
    )
    code, err = _run_cli("fmu", "simulate", str(ssp), "--stop", "0.1", capsys=capsys)
    assert code == 2 and "two elements are named 'hull'" in err, err
    fake = tmp_path / "fake.fmu"
    fake.write_text("not an FMU")
    comps = [Comp("hull", fake, ["tau_u"], ["x"])]
    ssp = write_ssp(
        tmp_path / "fake.ssp", ["f"], ["y"], comps, [(None, "f", "hull", "tau_u"), ("hull", "x", None, "y")]
    )
    code, err = _run_cli("fmu", "simulate", str(ssp), "--stop", "0.1", capsys=capsys)
    assert code == 2, err
    assert f"{ssp}: component 'hull' (resources/fake.fmu): resources/fake.fmu: not a zip archive" in err, err
    assert tempfile.gettempdir() + "/ssp-" not in err  # the member, not where it was unpacked


def test_a_parameter_set_missing_from_the_archive_is_named(parts, tmp_path, capsys):
    member = "resources/hull.ssv"
    comps = [Comp("hull", parts["hull"], TAUS, STATES, binding=member)]
    conns = [(None, c, "hull", c) for c in TAUS] + [("hull", s, None, s) for s in STATES]
    ssp = write_ssp(tmp_path / "m.ssp", TAUS, STATES, comps, conns, ssv={member: {"M": 60.0}}, skip=(member,))
    code, err = _run_cli("fmu", "simulate", str(ssp), "--stop", "0.1", capsys=capsys)
    assert code == 2 and "refers to 'resources/hull.ssv', which is not in the archive" in err, err


def test_a_system_s_discrete_inputs_are_held_set_at_t0_and_set_in_event_mode_for_me(tmp_path, capsys):
    """An integer system input feeding a component's Int32 input is held between the input file's
    rows (never interpolated to -2 between 3 and -7), the file's values at the start time are set
    before the first step (row 0 shows them, as for an FMU alone), and a Model Exchange component's
    discrete input is set in Event Mode (the FMU refuses it in Continuous-Time Mode): both
    interfaces run the default master."""
    from tests.fixtures.reference_fmus.build import build_reference_fmu

    ft = build_reference_fmu("Feedthrough", 2, tmp_path)
    comp = Comp(
        "a",
        ft,
        ["Int32_input", "Float64_continuous_input"],
        ["Int32_output", "Float64_continuous_output"],
        types={"Int32_input": "Integer", "Int32_output": "Integer"},
    )
    conns = [
        (None, "i_in", "a", "Int32_input"),
        (None, "r_in", "a", "Float64_continuous_input"),
        ("a", "Int32_output", None, "i_out"),
        ("a", "Float64_continuous_output", None, "r_out"),
    ]
    types = {"i_in": "Integer", "i_out": "Integer"}
    ssp = write_ssp(tmp_path / "ft.ssp", ["i_in", "r_in"], ["i_out", "r_out"], [comp], conns, types=types)
    inp = tmp_path / "in.csv"
    inp.write_text("time,i_in,r_in\n0,3,0.5\n0.5,-7,1.5\n1,-7,1.5\n")
    for interface in ("cs", "me"):
        out = tmp_path / f"{interface}.csv"
        args = ["fmu", "simulate", str(ssp), "--interface", interface, "--step", "0.25", "--stop", "1"]
        code, err = _run_cli(*args, "--input", str(inp), "--output", str(out), capsys=capsys)
        assert code == 0, err
        rows = {float(r["time"]): r for r in csv.DictReader(out.open())}
        assert float(rows[0.0]["i_out"]) == 3 and float(rows[0.0]["r_out"]) == 0.5, (interface, rows[0.0])
        assert float(rows[0.25]["i_out"]) == 3, (interface, rows[0.25])  # held, not interpolated
        assert float(rows[1.0]["i_out"]) == -7, (interface, rows[1.0])


def test_an_ssv_enumeration_is_given_by_its_item_s_name(tmp_path, capsys):
    """SSV 1.0: ssv:Enumeration's value is the item's name ("Option 2"), set as its value (2); a
    name the type does not have is refused naming the items."""
    from tests.fixtures.reference_fmus.build import build_reference_fmu

    ft = build_reference_fmu("Feedthrough", 2, tmp_path)
    member = "resources/ft.ssv"
    ENUM = 'Enumeration name="Option"'  # the connectors' SSP type element
    comp = Comp("a", ft, [], ["Enumeration_output"], binding=member, types={"Enumeration_output": ENUM})
    conns = [("a", "Enumeration_output", None, "e_out")]
    for name, code in (("Option 2", 0), ("Option 9", 2)):
        ssv = {member: {"Enumeration_input": f'<ssv:Enumeration value="{name}"/>'}}
        ssp = write_ssp(tmp_path / "e.ssp", [], ["e_out"], [comp], conns, ssv=ssv, types={"e_out": ENUM})
        out = tmp_path / "e.csv"
        got, err = _run_cli(
            "fmu", "simulate", str(ssp), "--step", "0.5", "--stop", "1", "--output", str(out), capsys=capsys
        )
        assert got == code, err
        if code:
            assert "'Option 9'" in err and "1 (Option 1), 2 (Option 2)" in err, err
        else:
            assert {float(r["e_out"]) for r in csv.DictReader(out.open())} == {2.0}


def test_a_component_connector_in_another_unit_than_its_fmu_variable_is_refused(tmp_path, capsys):
    """The thrusters' tau_u output declared in kN while the FMU's variable is in N: the connection
    to the hull (N) would scale the thrust by 1000 without the FMU ever having it in kN. Refused
    naming the connector and both units; the shipped system runs."""
    shipped = ensure_built("auv-system")
    bad = tmp_path / "kn.ssp"
    with zipfile.ZipFile(shipped) as zin, zipfile.ZipFile(bad, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "SystemStructure.ssd":
                text = data.decode()
                old = '<ssd:Connector name="tau_u" kind="output"><ssc:Real unit="N"/></ssd:Connector>'
                assert text.count(old) == 1
                text = text.replace(old, old.replace('unit="N"', 'unit="kN"'))
                kilo = '<ssc:Unit name="kN"><ssc:BaseUnit kg="1" m="1" s="-2" factor="1000"/></ssc:Unit>'
                text = text.replace("</ssd:Units>", f"  {kilo}\n  </ssd:Units>")
                data = text.encode()
            zout.writestr(item, data)
    code, err = _run_cli("fmu", "simulate", str(bad), "--stop", "0.1", capsys=capsys)
    assert code == 2 and "connector 'tau_u' is declared in 'kN' but the FMU variable is in 'N'" in err, err
    assert _run_cli("fmu", "simulate", str(shipped), "--stop", "0.1", capsys=capsys)[0] == 0


def test_an_enumeration_connection_carries_a_valid_item_before_the_first_step(tmp_path, capsys):
    """FMPy's master carries 0.0 on every connection before the first step; an enumeration without
    an item 0 takes none, so it gets its start value instead (Jacobi, and Gauss-Seidel's unset
    system input): a.Enumeration_output -> b.Enumeration_input, a's input left to the system."""
    from tests.fixtures.reference_fmus.build import build_reference_fmu

    ft = build_reference_fmu("Feedthrough", 2, tmp_path)
    enum = 'Enumeration name="Option"'
    a = Comp(
        "a",
        ft,
        ["Enumeration_input"],
        ["Enumeration_output"],
        types=dict.fromkeys(("Enumeration_input", "Enumeration_output"), enum),
    )
    b = Comp("b", ft, ["Enumeration_input"], ["Enumeration_output"], types=a.types)
    conns = [
        (None, "e_in", "a", "Enumeration_input"),
        ("a", "Enumeration_output", "b", "Enumeration_input"),
        ("b", "Enumeration_output", None, "e_out"),
    ]
    types = {"e_in": enum, "e_out": enum}
    ssp = write_ssp(tmp_path / "en.ssp", ["e_in"], ["e_out"], [a, b], conns, types=types)
    for master in ("jacobi", "gauss-seidel"):
        out = tmp_path / f"{master}.csv"
        args = ["fmu", "simulate", str(ssp), "--master", master, "--step", "0.25", "--stop", "1"]
        code, err = _run_cli(*args, "--output", str(out), capsys=capsys)
        assert code == 0, (master, err)
        assert {float(r["e_out"]) for r in csv.DictReader(out.open())} == {1.0}, master
