"""`auv-cosim fmu check FMU --map MAP`: can this FMU, with this interface map, serve as a plant?
(`fmu check FMU --draft-map OUT.toml` writes a draft map from the FMU's variables first:
orchestrator/fmi/draft_map.py.)

A checklist, each item PASS / FAIL / SKIP (skipped when an item it needs failed):

1. map        the interface map is valid on its own (orchestrator.fmi.interface_map.load_interface_map)
2. variables  every mapped variable exists in the FMU with the right causality and type
              (orchestrator.fmi.interface_map.check_against_model, the plant adapter's own check)
3. load       the plant adapter opens the FMU through the map (orchestrator.fmi.loader.open_plant) and
              returns a finite initial measurement
4. open loop  a step response: constant surge thrust with a weak pitch/yaw hold (open loop the pitch
              is unstable: the Munk moment), optionally plotted to PNG; passes when it stays finite,
              the vehicle accelerates forward and the attitude stays bounded
5. closed loop the default controller (agents.tracking, method "fosmo-fotsmc", the paper's nominal
              model) tracks a straight line through the plant adapter; passes when nothing is NaN and
              the final position error is small

Library function: :func:`check_fmu` (returns the items); the CLI prints them and exits non-zero on
any failure.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from agents.messages import MEASUREMENT_NAMES, Command, Measurement
from agents.tracking import make_tracker
from agents.trajectory import Line
from orchestrator.fmi.cli import add_strict_argument
from orchestrator.fmi.draft_map import draft_map_text
from orchestrator.fmi.inspection import check_fmu_file, inspect_fmu
from orchestrator.fmi.interface_map import InterfaceMapError, check_against_model, load_interface_map
from orchestrator.fmi.loader import is_system, open_plant
from orchestrator.fmi.plant import PlantError
from orchestrator.fmi.system_cli import system_model

log = logging.getLogger(__name__)

PASS, FAIL, SKIP = "PASS", "FAIL", "SKIP"

# open-loop step response
STEP_THRUST = 20.0  # constant surge thrust tau_u [N]
HOLD_THETA, HOLD_Q = 40.0, 15.0  # pitch hold: tau_q = -HOLD_THETA theta - HOLD_Q q [N m/rad, N m s/rad]
HOLD_PSI, HOLD_R = 20.0, 10.0  # yaw hold: tau_r = -HOLD_PSI (psi - psi0) - HOLD_R r [N m/rad, N m s/rad]
PULSE_Q, PULSE_R, PULSE_TIME = 2.0, 1.0, 1.0  # pitch and yaw moment pulses [N m] over the first 1 s
MAX_ATTITUDE = math.radians(30.0)  # |theta| beyond this under the pitch hold is a FAIL [rad]
# closed-loop smoke run
METHOD = "fosmo-fotsmc"
LINE_VELOCITY = (1.0, 0.0, 0.0)  # reference straight line p_r = p0 + v t [m/s]
LINE_START_OFFSET = {"y": 1.0, "z": 0.2}  # initial offset of the vehicle from the line [m]
LINE_START_SPEED = 0.5  # initial surge speed [m/s]


@dataclass
class CheckItem:
    """One line of the checklist."""

    name: str
    status: str  # PASS | FAIL | SKIP
    detail: str = ""
    data: dict = field(default_factory=dict)  # numbers behind the verdict (for tests and reports)


def check_fmu(
    fmu: Path | str,
    map_path: Path | str,
    *,
    interface: str = "auto",
    plot: Path | str | None = None,
    step: float = 0.01,
    open_loop_time: float = 10.0,
    closed_loop_time: float = 20.0,
    tolerance: float = 0.5,
    strict: bool = False,
) -> list[CheckItem]:
    """Run the checklist on one FMU with one interface map.

    step: communication step h [s]; open_loop_time, closed_loop_time: run lengths [s];
    tolerance: largest final position error of the closed-loop run [m]; plot: PNG of the open-loop
    step response (not written when the run cannot start); strict: open_plant's ``strict_fmi``.
    """
    fmu, map_path = Path(fmu), Path(map_path)
    items: list[CheckItem] = []
    try:
        imap = load_interface_map(map_path)
        items.append(
            CheckItem(
                "map",
                PASS,
                f"{map_path.name}: all measurements and commands mapped, "
                f"missing inputs declared: {list(imap.missing) or 'none'}",
            )
        )
    except InterfaceMapError as e:
        items.append(CheckItem("map", FAIL, str(e)))
        return _skip_rest(items, "the interface map is invalid")

    try:
        md = system_model(fmu) if is_system(fmu) else inspect_fmu(fmu).model_description
        warnings = check_against_model(imap, md, fmu_name=fmu.name)
        detail = (
            f"{len(imap.measurement)} measurements (outputs), {len(imap.command)} commands and "
            f"{len(imap.disturbance)} disturbances (inputs), {len(imap.initial)} initial, "
            f"{len(imap.parameters)} parameters found"
        )
        if warnings:
            detail += "; warnings: " + "; ".join(warnings)
        items.append(CheckItem("variables", PASS, detail))
    except (InterfaceMapError, PlantError) as e:
        items.append(CheckItem("variables", FAIL, str(e)))
        return _skip_rest(items, "the map does not fit the FMU")

    try:
        with open_plant(fmu, imap, name="check", step=step, interface=interface, strict_fmi=strict) as plant:
            m0 = plant.measure()
        if not all(math.isfinite(v) for v in m0):
            raise PlantError(f"{fmu.name}: initial measurement is not finite: {m0}")
        kind = type(plant).__name__
        items.append(
            CheckItem(
                "load", PASS, f"interface {interface} ({kind}), step {step:g} s, initial measurement finite"
            )
        )
    except (PlantError, InterfaceMapError, OSError) as e:
        items.append(CheckItem("load", FAIL, str(e)))
        return _skip_rest(items, "the plant does not load")

    run = dict(interface=interface, step=step, strict=strict)
    items.append(_open_loop(fmu, imap, **run, duration=open_loop_time, plot=plot))
    items.append(_closed_loop(fmu, imap, **run, duration=closed_loop_time, tolerance=tolerance))
    return items


def _skip_rest(items: list[CheckItem], why: str) -> list[CheckItem]:
    for name in ("map", "variables", "load", "open loop", "closed loop"):
        if all(i.name != name for i in items):
            items.append(CheckItem(name, SKIP, why))
    return items


def _hold(t: float, m: tuple[float, ...], psi0: float) -> tuple[float, float, float]:
    """Constant thrust, a weak pitch and heading hold (PD), and short pitch/yaw moment pulses."""
    theta, psi, q, r = m[3], m[4], m[8], m[9]
    pulse = 1.0 if t < PULSE_TIME else 0.0
    return (
        STEP_THRUST,
        -HOLD_THETA * theta - HOLD_Q * q + PULSE_Q * pulse,
        -HOLD_PSI * (psi - psi0) - HOLD_R * r + PULSE_R * pulse,
    )


def _simulate(
    fmu: Path,
    imap,
    *,
    interface: str,
    step: float,
    strict: bool,
    duration: float,
    initial: dict[str, float],
    control: Callable[[int, float, tuple[float, ...]], tuple[float, float, float]],
) -> tuple[list[float], list[tuple[float, ...]], str | None]:
    """Step the plant with a feedback law; returns times, measurements and the error that stopped it."""
    times, states = [0.0], []
    n = round(duration / step)
    try:
        with open_plant(
            fmu, imap, name="check", step=step, interface=interface, initial_state=initial, strict_fmi=strict
        ) as plant:
            states.append(plant.measure())
            for k in range(n):
                t = k * step
                cmd = control(k, t, states[-1])
                if not all(math.isfinite(c) for c in cmd):
                    return times, states, f"controller returned a non-finite command {cmd} at t = {t:g} s"
                plant.step(t, step, Command(*cmd), (0.0,) * 5)
                times.append((k + 1) * step)
                states.append(plant.measure())
    except PlantError as e:
        return times, states, str(e)
    return times, states, None


def _open_loop(
    fmu: Path, imap, *, interface: str, step: float, strict: bool, duration: float, plot
) -> CheckItem:
    psi0: list[float] = []

    def control(k: int, t: float, m: tuple[float, ...]) -> tuple[float, float, float]:
        if not psi0:
            psi0.append(m[4])
        return _hold(t, m, psi0[0])

    times, states, error = _simulate(
        fmu,
        imap,
        interface=interface,
        step=step,
        strict=strict,
        duration=duration,
        initial={},
        control=control,
    )
    if plot is not None and len(states) > 1:
        _plot_step_response(Path(plot), times[: len(states)], states, fmu.name, duration)
    name = "open loop"
    if error is not None:
        return CheckItem(name, FAIL, f"stopped at t = {times[len(states) - 1]:g} s: {error}")
    last = states[-1]
    u_end, dist = last[5], math.dist(states[0][:3], last[:3])
    max_att = max(abs(s[3]) for s in states)
    data = {"u_end": u_end, "distance": dist, "max_theta": max_att}
    psi_turn = last[4] - states[0][4]
    data["psi_turn"] = psi_turn
    detail = (
        f"{duration:g} s, tau_u = {STEP_THRUST:g} N, weak pitch/yaw hold, {PULSE_TIME:g} s moment "
        f"pulses: u(end) = {u_end:.3f} m/s, travelled {dist:.2f} m, max |theta| = "
        f"{math.degrees(max_att):.2f} deg, psi turned {math.degrees(psi_turn):.2f} deg"
    )
    if plot is not None:
        detail += f"; plot: {plot}"
    if u_end <= 0.1 or dist <= 0.5:
        return CheckItem(name, FAIL, detail + " (expected forward motion: u(end) > 0.1 m/s, > 0.5 m)", data)
    if max_att > MAX_ATTITUDE:
        return CheckItem(
            name, FAIL, detail + f" (expected |theta| <= {math.degrees(MAX_ATTITUDE):g} deg)", data
        )
    return CheckItem(name, PASS, detail, data)


def _plot_step_response(path: Path, times, states, title: str, duration: float) -> None:
    import matplotlib  # matplotlib: only when a plot is asked for

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # matplotlib: only when a plot is asked for

    panels = (
        ("x", 1.0, "x [m]"),
        ("z", 1.0, "z [m]"),
        ("u", 1.0, "u [m/s]"),
        ("w", 1.0, "w [m/s]"),
        ("theta", 180 / math.pi, "theta [deg]"),
        ("psi", 180 / math.pi, "psi [deg]"),
        ("q", 180 / math.pi, "q [deg/s]"),
        ("r", 180 / math.pi, "r [deg/s]"),
    )
    fig, axes = plt.subplots(4, 2, figsize=(9, 8), sharex=True)
    for ax, (key, scale, label) in zip(axes.flat, panels, strict=True):
        i = MEASUREMENT_NAMES.index(key)
        ax.plot(times, [s[i] * scale for s in states])
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    fig.suptitle(
        f"{title}: step response, tau_u = {STEP_THRUST:g} N, weak pitch/yaw hold, "
        f"{PULSE_TIME:g} s moment pulses ({duration:g} s)"
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _closed_loop(
    fmu: Path, imap, *, interface: str, step: float, strict: bool, duration: float, tolerance: float
) -> CheckItem:
    name = "closed loop"
    line = Line(velocity=LINE_VELOCITY, origin=(0.0, 0.0, 0.0))
    tracker = make_tracker({"method": METHOD}, h=step)
    initial = {**LINE_START_OFFSET, "u": LINE_START_SPEED}

    def control(k: int, t: float, m: tuple[float, ...]) -> tuple[float, float, float]:
        return tracker.step(t, line.reference(t), Measurement.from_sequence(m)).as_tuple()

    times, states, error = _simulate(
        fmu,
        imap,
        interface=interface,
        step=step,
        strict=strict,
        duration=duration,
        initial=initial,
        control=control,
    )
    if error is not None:
        stopped = times[len(states) - 1]
        return CheckItem(name, FAIL, f"{METHOD} on a straight line stopped at t = {stopped:g} s: {error}")
    errors = [math.dist(s[:3], line.reference(t).position) for t, s in zip(times, states, strict=True)]
    e0, e_end = errors[0], errors[-1]
    data = {"error_start": e0, "error_end": e_end}
    detail = (
        f"{METHOD} tracking a straight line at {math.hypot(*LINE_VELOCITY):g} m/s for {duration:g} s: "
        f"position error {e0:.3f} m -> {e_end:.3f} m"
    )
    if e_end > tolerance or e_end >= e0:
        expected = f" (expected a decreasing error, <= {tolerance:g} m at the end)"
        return CheckItem(name, FAIL, detail + expected, data)
    return CheckItem(name, PASS, detail, data)


# --------------------------------------------------------------------------------------------- CLI


def write_draft_map(fmu: Path, out: Path, map_path: Path | None) -> int:
    """`--draft-map OUT`: write a draft interface map of the FMU (orchestrator.fmi.draft_map)."""
    if map_path is not None:
        print("error: --draft-map writes a map, --map checks one: give one of them", file=sys.stderr)
        return 2
    if out.exists() or not out.parent.is_dir():
        why = "exists (not overwritten)" if out.exists() else f"directory {out.parent} does not exist"
        print(f"error: --draft-map {out}: {why}; valid: a new file", file=sys.stderr)
        return 2
    md = system_model(fmu) if is_system(fmu) else inspect_fmu(fmu).model_description
    text, todo = draft_map_text(md, fmu.name, str(out))
    out.write_text(text, encoding="utf-8")
    print(f"wrote {out}: a draft interface map for {fmu.name} (docs/interface-maps.md)")
    if todo:
        print(f"  to fill in (no variable matched): {', '.join(todo)}")
    print(f"  check every binding, then: auv-cosim fmu check {fmu} --map {out}")
    return 0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("fmu", type=Path, metavar="FMU", help="the plant FMU, or an .ssp system of FMUs")
    parser.add_argument(
        "--map",
        dest="map_path",
        type=Path,
        default=None,
        metavar="MAP",
        help="its interface map (TOML, see docs/interface-maps.md)",
    )
    parser.add_argument(
        "--draft-map",
        type=Path,
        default=None,
        metavar="OUT",
        help="write a draft interface map from the FMU's variables to OUT (a TOML file) instead of checking",
    )
    parser.add_argument("--plot", type=Path, metavar="PNG", help="write the open-loop step response here")
    parser.add_argument(
        "--interface",
        choices=("auto", "cs", "me"),
        default="auto",
        help="FMI interface to use (default: auto = Co-Simulation when present)",
    )
    parser.add_argument("--step", type=float, default=0.01, help="communication step h [s] (default 0.01)")
    parser.add_argument(
        "--tolerance",
        type=float,
        default=0.5,
        help="largest final position error of the closed-loop run [m] (default 0.5)",
    )
    add_strict_argument(parser)


def main(args: argparse.Namespace) -> int:
    try:
        check_fmu_file(args.fmu)  # not an FMU file at all: bad input, not a failed check
        if args.draft_map is not None:
            return write_draft_map(args.fmu, args.draft_map, args.map_path)
    except PlantError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.map_path is None:
        print(
            f"error: fmu check needs the FMU's interface map (--map MAP): a TOML file binding the "
            f"canonical names (x .. r, tau_u, tau_q, tau_r, tau_d1 .. tau_d5) to {args.fmu.name}'s "
            f"variables; docs/interface-maps.md says how to write one, and\n"
            f"  auv-cosim fmu check {args.fmu} --draft-map {args.fmu.stem}.map.toml\n"
            f"writes a draft from the FMU's variables",
            file=sys.stderr,
        )
        return 2
    items = check_fmu(
        args.fmu,
        args.map_path,
        interface=args.interface,
        plot=args.plot,
        step=args.step,
        tolerance=args.tolerance,
        strict=args.strict,
    )
    print(f"fmu check: {args.fmu} with {args.map_path}")
    for item in items:
        print(f"  [{item.status}] {item.name:<12} {item.detail}")
    failed = [i.name for i in items if i.status == FAIL]
    if failed:
        print(f"FAIL: {', '.join(failed)}: this FMU with this map cannot serve as a plant as it is")
        return 1
    if any(i.status == SKIP for i in items):
        print("INCOMPLETE: some items were skipped")
        return 1
    print("PASS: this FMU with this map can serve as a plant")
    return 0
