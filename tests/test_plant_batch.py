"""Plain Co-Simulation plants stepped by one compiled call (orchestrator/fmi/batch.py) against the
same plants stepped one by one: the same bits, the same errors; and which plants the master batches.
Real FMUs: the reference AUV (FMI 2.0 batched; FMI 3.0 and Model Exchange keep their own step)."""

from __future__ import annotations

import numpy as np
import pytest

from agents.messages import Command
from orchestrator.fmi.batch import PlantBatch
from orchestrator.fmi.loader import open_plant
from orchestrator.fmi.plant import FMUStepError, PlantError
from orchestrator.runtime.master import plant_steppers
from tests.fixtures import plant_fixtures as _fx

auv_fmus = _fx.auv_fmus  # pytest fixture
auv_map = _fx.auv_map  # pytest fixture

H = 0.05


def open_fleet(fmu, imap, n: int = 3) -> list:
    return [open_plant(fmu, imap, name=f"V{i}", step=H, initial_state={"x": 2.0 * i}) for i in range(n)]


def inputs(rng: np.random.Generator, k: int, n: int) -> list[tuple[Command, tuple[float, ...]]]:
    """Commands and disturbances that change on most steps, repeat on some (no set call then), and
    include -0.0 (equal to 0.0: no set call either)."""
    out = []
    for i in range(n):
        c = Command(*(rng.normal(size=3) * 20.0)) if k % 4 else Command(-0.0, 0.0, -0.0)
        d = tuple(rng.normal(size=5)) if (k + i) % 3 else (0.0,) * 5
        out.append((c, d))
    return out


def batch_step(batch: PlantBatch, t: float, step_inputs) -> None:
    batch.step(t, H, [v for c, d in step_inputs for v in (*c, *d)])


def test_batch_gives_the_bits_of_each_plant_stepped_alone(auv_fmus, auv_map):
    fmu = auv_fmus["auv5dof-fmi2"]
    alone, together = open_fleet(fmu, auv_map), open_fleet(fmu, auv_map)
    try:
        batch = PlantBatch(together)
        rng = np.random.default_rng(7)
        for k in range(400):
            step_inputs = inputs(rng, k, len(alone))
            for p, (c, d) in zip(alone, step_inputs, strict=True):
                p.step(k * H, H, c, d)
            batch_step(batch, k * H, step_inputs)
            a = np.array([p.measure() for p in alone])
            b = np.array([p.measure() for p in together])
            assert a.tobytes() == b.tobytes(), k
            assert [p.time for p in alone] == [p.time for p in together]
        assert np.ptp(a[:, 0]) > 1.0  # the vehicles moved
    finally:
        for p in alone + together:
            p.close()


def failure(step) -> tuple:
    with pytest.raises(PlantError) as info:
        step()
    return type(info.value), str(info.value)


@pytest.mark.parametrize("fault", ["do_step", "nan_command"])
def test_a_failed_plant_raises_what_its_own_step_raises(auv_fmus, auv_map, fault):
    """doStep refused (asked from t = 5 s, the FMU is at 0.05 s: V0 fails) or a NaN command on V1
    (the FMU refuses the state it makes): the batch stops at that plant with the plant's own error
    (which plant, which call, the status, the time), and the plants after it are not stepped."""
    fmu = auv_fmus["auv5dof-fmi2"]
    alone, together = open_fleet(fmu, auv_map), open_fleet(fmu, auv_map)
    try:
        batch = PlantBatch(together)
        good = (Command(1.0, 0.0, 0.0), (0.0,) * 5)
        batch_step(batch, 0.0, [good] * 3)
        for p in alone:
            p.step(0.0, H, *good)
        bad = (Command(float("nan"), 0.0, 0.0), (0.0,) * 5)
        t, second = (5.0, [good] * 3) if fault == "do_step" else (H, [good, bad, good])

        def one_by_one():
            for p, (c, d) in zip(alone, second, strict=True):
                p.step(t, H, c, d)

        want, got = failure(one_by_one), failure(lambda: batch_step(batch, t, second))
        assert want == got
        assert [p.time for p in alone] == [p.time for p in together]
        if fault == "do_step":
            assert want[0] is FMUStepError and "plant 'V0'" in want[1]
            assert "doStep(t=5, h=0.05) returned status 3 (Error)" in want[1]
            assert [p.time for p in together] == [5.0, H, H]
        else:  # the reference FMU refuses a non-finite state itself: doStep returns Error
            assert want[0] is FMUStepError and "plant 'V1'" in want[1] and "is not finite" in want[1]
            assert [p.time for p in together] == [2 * H, H, H]  # V2 not stepped
    finally:
        for p in alone + together:
            p.close()


def test_only_plain_fmi2_co_simulation_plants_are_batched(auv_fmus, auv_map):
    """FMI 3.0 and Model Exchange keep their own step; a run mixing them batches each run of
    consecutive plain plants, in vehicle order."""
    fmi2, fmi3 = auv_fmus["auv5dof-fmi2"], auv_fmus["auv5dof-fmi3"]
    plants = [
        ("A", open_plant(fmi2, auv_map, name="A", step=H)),
        ("B", open_plant(fmi2, auv_map, name="B", step=H)),
        ("C", open_plant(fmi3, auv_map, name="C", step=H)),
        ("D", open_plant(fmi2, auv_map, name="D", step=H, interface="me")),
        ("E", open_plant(fmi2, auv_map, name="E", step=H)),
    ]
    try:
        assert plants[2][1].batch_parts() is None
        assert getattr(plants[3][1], "batch_parts", lambda: None)() is None
        steppers = plant_steppers(plants, H)
        assert [(b is not None, [n for n, _ in g]) for b, g in steppers] == [
            (True, ["A", "B"]),
            (False, ["C"]),
            (False, ["D"]),
            (True, ["E"]),
        ]
        assert all(b is None for b, _ in plant_steppers(plants, 2 * H))  # another step: each its own
        with pytest.raises(ValueError, match="plain Co-Simulation"):
            PlantBatch([plants[2][1]])
    finally:
        for _, p in plants:
            p.close()
