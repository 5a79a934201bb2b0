"""`fmu simulate`'s start, stop and step: from the options, else the DefaultExperiment, checked
before anything opens, each refusal naming the option or attribute and its value."""

from __future__ import annotations

import math

import pytest

from orchestrator.fmi.experiment import MAX_STEPS, resolve_times


def test_the_options_win_over_the_default_experiment_and_the_defaults_fill_in():
    declared = {"startTime": "1", "stopTime": "3.0", "stepSize": 0.5}
    assert resolve_times(None, None, None, declared, "m.fmu") == (1.0, 3.0, 0.5)
    assert resolve_times(0.0, 2.0, 0.25, declared, "m.fmu") == (0.0, 2.0, 0.25)
    assert resolve_times(None, None, None, {}, "m.fmu") == (0.0, 1.0, 1 / 500)
    assert resolve_times(None, 10.0, None, {"stepSize": ""}, "m.fmu") == (0.0, 10.0, 10.0 / 500)


@pytest.mark.parametrize(
    "given, declared, said",
    [
        ((None, 0.1, 0.0), {}, "--step 0.0: valid: a positive, finite number of seconds"),
        ((None, 0.1, math.nan), {}, "--step nan: valid: a positive"),
        ((None, 0.1, -1.0), {}, "--step -1.0: valid: a positive"),
        ((None, math.inf, 0.1), {}, "--stop inf: valid: a finite time"),
        ((2.0, 1.0, 0.1), {}, "--start 2.0 / --stop 1.0: valid: a stop after the start"),
        ((None, 1e6, 1e-6), {}, f"1e+12 steps from 0 to 1e+06 s, more than {MAX_STEPS:,}"),
        (
            (None, None, None),
            {"stopTime": "abc"},
            "m.fmu: DefaultExperiment stopTime='abc' (--stop not given): not a",
        ),
        (
            (None, None, None),
            {"stepSize": "-0.02"},
            "m.fmu: DefaultExperiment stepSize='-0.02' (--step not given)",
        ),
    ],
)
def test_bad_times_are_refused_naming_where_they_came_from(given, declared, said):
    with pytest.raises(ValueError) as info:
        resolve_times(*given, declared, "m.fmu")
    assert said in str(info.value)


def test_fmu_simulate_with_a_zero_step_exits_2_without_a_traceback(tmp_path):
    import subprocess
    import sys

    from fmus.build import ensure_built

    fmu = ensure_built("auv5dof-fmi2")
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "orchestrator.cli",
            "fmu",
            "simulate",
            str(fmu),
            "--stop",
            "0.1",
            "--step",
            "0",
        ],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
    )
    assert p.returncode == 2, p.stderr
    assert "--step 0.0: valid: a positive, finite number of seconds" in p.stderr
    assert "Traceback" not in p.stderr
