"""The execution: a fixed-step lock-step loop over plants, agents and the network.

For each communication step k (t_k = k h):

1. read every plant's outputs y_k (canonical measurement); a non-finite value or an FMU error
   stops the run, naming the vehicle and the time;
2. apply the events of step k (orchestrator/runtime/events.py);
3. build each active agent's StepRequest: y_k, the inbox the network delivers at step k, the events;
4. ``host.exchange`` (in-process, processes or external: the same call);
5. route each reply's outbox through the network model, in vehicle order (a message sent at step k
   meets the link state of step k and is delivered at k + delay);
6. record the step, set the plant inputs (the commands, zero-order hold, plus the scenario's
   disturbances at t_k) and step every FMU from t_k to t_k + h.

Disturbances come from expressions of t (a table over the grid, scenario.disturbance_table) or from
the outputs of a disturbance FMU ([disturbances.<vehicle or all>] fmu = ...): such an FMU is a
co-simulation slave stepped in the same lock-step, after the plants, from t_k to t_k + h; its outputs
read at t_k (before that step) are what the plants get over [t_k, t_k + h), the same zero-order hold
as the commands (orchestrator/runtime/disturbance_fmus.py).

A run is set up (network, event schedule, scenario.toml; then the host, plants, disturbance FMUs,
agents and recorder), looped (``_loop``, the in-process hot path: everything it uses per step is
bound to a local first) and torn down (everything closed, messages.csv, timeseries.csv and
summary.json completed) whatever happened.

Faults: an AgentFailure is handled by the scenario's policy - "stop" ends the run keeping the
results, "continue" holds that vehicle's thrust at zero and takes its links down from the next step
(its neighbours get topology events). Ctrl-C, SIGTERM and SIGHUP stop the run at a step boundary
(orchestrator/runtime/signals.py; a second one of the same kind stops it at once). Whatever happens,
the run directory gets its four files and summary.json says whether the run completed, why it
stopped, and where.

``realtime``: each step starts no earlier than t0 + k h / factor (orchestrator/runtime/pacing.py);
summary.json then says how late the steps started. Without it the loop never sleeps.
"""

from __future__ import annotations

import gc
import logging
import math
import signal
import time as _time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agents.messages import MEASUREMENT_NAMES, ZERO_COMMAND, AgentEvent, Measurement, StepReply, StepRequest
from orchestrator.common import collector_paused, output_dir_problem
from orchestrator.fmi.batch import PlantBatch, loads_without_numba
from orchestrator.fmi.loader import open_plant
from orchestrator.fmi.plant import FMUStepError, PlantError, PlantNaNError, PlantTerminated
from orchestrator.hosting.factory import AGENT_MODES, make_host
from orchestrator.hosting.host import AgentFailure
from orchestrator.hosting.placement import pack_groups
from orchestrator.runtime import health, metrics
from orchestrator.runtime.disturbance_fmus import DisturbanceSources, open_disturbance_fmus
from orchestrator.runtime.events import EventSchedule
from orchestrator.runtime.guards import DivergenceGuard, min_separation
from orchestrator.runtime.network import Network
from orchestrator.runtime.pacing import Pacer
from orchestrator.runtime.plan import RunPlan, make_plan
from orchestrator.runtime.recorder import SCENARIO, Recorder, remove_stale_outputs
from orchestrator.runtime.scenario import Scenario, ScenarioError
from orchestrator.runtime.signals import SignalStop, StopSignals, signal_name
from orchestrator.runtime.vehicle_io import ActuatorLag, SensorNoise

log = logging.getLogger(__name__)

REFERENCE_NAMES = ("ref_x", "ref_y", "ref_z")  # a vehicle's own reference in its diagnostics [m]
PROGRESS_EVERY = 50  # steps between progress callbacks

# called once per step after it is recorded: (k, t_k, y, commands, disturbances, diagnostics, the
# message records of the step), each a mapping by vehicle (records: a list); it must not block. Its
# start(scenario, diagnostic names, applied events, failures, network=, recorder=) is called once the
# agents are up (the network and recorder to read, never to write), its finish(summary) after the
# run directory is written (orchestrator/runtime/live.py)
StepObserver = Any

# (steps done, steps, t [s], messages sent so far, step_times={vehicle or agent process: mean wall
# time per step [s] since the last call}); with realtime pacing also lateness= of the last step [s]
Progress = Callable[..., None]


class StopRun(Exception):  # noqa: N818 - a reason to stop, not a bug
    """Ends the loop early with a reason (kept in summary.json)."""


@dataclass
class RunResult:
    out_dir: Path
    completed: bool
    stopped_reason: str  # "completed" or why it stopped
    stop_time: float  # simulated time reached [s]
    step: int  # steps completed
    steps: int  # steps planned
    wall_time_s: float
    summary: dict = field(default_factory=dict)
    signal: int | None = None  # the signal that stopped the run (SIGINT for Ctrl-C), if one did
    # the recorded time series by column, as timeseries.csv holds them (bit for bit): what a study
    # reads of its run without parsing the file back
    timeseries: dict[str, np.ndarray] = field(default_factory=dict, repr=False)


def _open_plants(plan: RunPlan) -> dict[str, Any]:
    plants: dict[str, Any] = {}
    try:
        for v in plan.plants:
            fmu, imap = v.plant_files()
            plants[v.name] = open_plant(
                fmu,
                imap,
                name=v.name,
                step=plan.h,
                interface=v.interface,
                initial_state=dict(v.initial_state),
                parameters=dict(v.parameters),
                strict_fmi=plan.strict_fmi,
                **v.system,
            )
    except BaseException as exc:
        for p in plants.values():
            p.close()
        if isinstance(exc, PlantError) and not isinstance(
            exc, PlantTerminated | FMUStepError | PlantNaNError
        ):
            # before step 0: the plant (or its parameters, initial state, map) cannot take what the
            # scenario names; refused input, as a disturbance FMU's variables are
            raise ScenarioError([f"{plan.path}: vehicle {v.name}: {exc}"]) from exc
        raise
    return plants


@dataclass
class _Resources:
    """What a run opens, in order, and closes whatever happened: the agent host, the plants, the
    disturbance FMUs, the recorder."""

    host: Any = None  # an AgentHost
    plants: dict[str, Any] = field(default_factory=dict)
    sources: DisturbanceSources | None = None
    recorder: Recorder | None = None
    series: bool = True  # the recorder writes timeseries.csv and messages.csv

    def open(self, plan: RunPlan, out_dir: Path, agents: str, endpoint: str | None, host_options) -> None:
        """The host (unless given), the plants and disturbance FMUs; then, the plant events checked,
        the agents started and the recorder opened with their diagnostics."""
        if self.host is None:
            self.host = make_host(agents, endpoint=endpoint, out_dir=out_dir, **(host_options or {}))
        self.plants = _open_plants(plan)
        if plan.scenario.disturbance_fmus:
            self.sources = open_disturbance_fmus(plan.scenario)
        _check_plant_events(plan, self.plants)
        self.host.start(plan.agent_configs)
        diag_names = self.host.diagnostic_names()
        self.recorder = Recorder(
            out_dir,
            vehicles=plan.names,
            diagnostics=diag_names,
            steps=plan.steps,
            series=self.series,
        )

    def close(self) -> None:
        """Close the host, the plants and the disturbance FMUs (an error is logged, not raised)."""
        closers = [p.close for p in self.plants.values()]
        if self.host is not None:
            closers.insert(0, self.host.close)
        if self.sources is not None:
            closers.append(self.sources.close)
        for closer in closers:
            try:
                closer()
            except Exception:
                log.warning("error while closing", exc_info=True)


def run_scenario(
    scenario: Scenario,
    *,
    agents: str = "inprocess",
    out_dir: str | Path,
    seed: int | None = None,
    progress: Progress | None = None,
    host=None,
    endpoint: str | None = None,
    host_options: dict | None = None,
    realtime: float | None = None,
    agents_per_process: int | None = None,
    observers: Sequence[StepObserver] = (),
    series_files: bool = True,
) -> RunResult:
    """Run a loaded scenario and write its run directory; returns what happened (never raises for a
    fault the run can record: agent failure, NaN, FMU error, Ctrl-C, SIGTERM, SIGHUP). Input that is
    refused only when an FMU opens (a plant's or a disturbance FMU's unknown variable or parameter, a
    value its type cannot take, a map that does not fit it) raises ScenarioError, its reason written.

    agents: where the agents run ("inprocess" | "processes" | "external"); host: an AgentHost to use
    instead (tests). seed: overrides the scenario's seed (the one used goes to scenario.toml).
    realtime: pace the steps at this factor of real time (1 = real time; None: as fast as possible).
    agents_per_process (agents="processes"): pack the vehicles in scenario order, N per agent
    process; without it the scenario's [hosting] groups place them, else one process per vehicle.
    observers: called once per step (``StepObserver``; a call must neither block nor raise; an error
    in ``finish`` is logged). series_files=False: no timeseries.csv and messages.csv (a study's run
    that needs only its summary and the series in memory, ``RunResult.timeseries``).
    In the main thread, SIGINT, SIGTERM and SIGHUP stop the run at a step boundary while it runs (a
    second one of the same kind raises SignalStop at once); the previous handlers are restored.
    """
    if agents not in AGENT_MODES:
        raise ValueError(f"agents={agents!r} is invalid; valid: {', '.join(AGENT_MODES)}")
    host_options = _placement(scenario, agents, agents_per_process, host_options)
    pacer = Pacer(scenario.simulation.step, realtime) if realtime is not None else None
    if pacer is not None and progress is not None:
        progress = pacer.with_lateness(progress)
    if seed is not None:
        scenario = scenario.with_seed(seed)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    why = output_dir_problem(out_dir)  # another user's directory: links planted to files we would overwrite
    if why:
        raise ValueError(f"run directory {out_dir}: {why}")
    if removed := remove_stale_outputs(out_dir):  # a previous run's: never taken for this one's
        log.info("run directory %s: removed the previous run's %s", out_dir, ", ".join(removed))
    wall0 = _time.perf_counter()
    plan = make_plan(scenario)  # everything the run reads of the scenario, resolved once
    network = plan.make_network()
    schedule = EventSchedule(plan.events, plan.links, plan.leader, plan.followers, plan.offsets)
    (out_dir / SCENARIO).write_text(scenario.resolved_toml(), encoding="utf-8")  # first, whatever follows
    state: dict[str, Any] = {
        "k": 0,
        "reason": "completed",
        "completed": False,
        "failures": [],
        "messages_sent": 0,
    }
    res = _Resources(host=host, series=series_files)
    with StopSignals() as signals:
        try:
            with collector_paused():  # what set-up builds: out of the loop's collections (frozen)
                res.open(plan, out_dir, agents, endpoint, host_options)
            signals.immediate = False  # from here on a signal stops the run at a step boundary
            for o in observers:
                o.start(
                    scenario,
                    res.host.diagnostic_names(),
                    schedule.applied,
                    state["failures"],
                    network=network,
                    recorder=res.recorder,
                )
            state["setup_s"] = _time.perf_counter() - wall0  # plants open, agents up (or waited for)
            _loop(
                plan,
                res.plants,
                res.host,
                network,
                schedule,
                res.recorder,
                state,
                progress,
                res.sources,
                stop=signals.requested,
                pace=pacer,
                observers=observers,
                # in process the agents' kernels are loaded anyway; elsewhere only without numba's start
                batch=agents == "inprocess" or loads_without_numba(),
            )
            state["completed"] = True
        except ScenarioError as exc:  # found when an FMU opens: refused input, for the caller to report
            _record_stop(state, exc, plan.h)
            raise
        except (StopRun, AgentFailure, KeyboardInterrupt, Exception) as exc:
            _record_stop(state, exc, plan.h)
        finally:
            gc.unfreeze()  # the set-up's objects collectable again (a study runs many runs in a process)
            if pacer is not None:
                state["realtime"] = pacer.summary()
            res.close()
            integrity = getattr(res.host, "integrity", lambda: None)()  # the Zenoh hosts: who was heard
            if integrity is not None:
                state["integrity"] = integrity
            summary = _write_results(plan, res.recorder, out_dir, network, schedule, state, wall0)
            _finish_observers(observers, summary, state.pop("last_records"))
    if not state["completed"]:
        log.warning("run stopped: %s", state["reason"])
    return RunResult(
        out_dir=out_dir,
        completed=state["completed"],
        stopped_reason=summary["stopped_reason"],
        stop_time=summary["stop_time"],
        step=summary["step"],
        steps=plan.steps,
        wall_time_s=summary["wall_time_s"],
        summary=summary,
        signal=state.get("signal"),
        timeseries=state.get("timeseries", {}),
    )


def _finish_observers(observers: Sequence[StepObserver], summary: dict, last_records: list) -> None:
    """Each observer's ``finish(summary)``; before it, for a run that stopped inside a step, its
    ``records_after_last_step(records)`` (when it has one) with the messages of that step."""
    for o in observers:
        try:
            after = getattr(o, "records_after_last_step", None)
            if after is not None and not summary["completed"]:
                after(last_records)
            o.finish(summary)
        except Exception:
            log.warning("an observer failed at the end of the run", exc_info=True)


def _placement(scenario: Scenario, agents: str, per_process: int | None, options: dict | None) -> dict:
    """The host options with the agent groups of a processes run: ``per_process`` vehicles each (in
    scenario order), else the scenario's [hosting] groups, else none (one process per vehicle)."""
    options = dict(options or {})
    if per_process is not None and agents != "processes":
        raise ValueError(
            f"agents per process = {per_process} is only for agents='processes' (not {agents!r})"
        )
    if agents == "processes" and "groups" not in options:
        if per_process is not None:
            options["groups"] = pack_groups(scenario.names, per_process)
        elif scenario.hosting_groups is not None:
            options["groups"] = [list(g) for g in scenario.hosting_groups]
    return options


def _record_stop(state: dict, exc: BaseException, h: float) -> None:
    """Why the run stopped early, into ``state``: a fault the run records instead of raising it."""
    if isinstance(exc, StopRun):
        state["reason"] = str(exc)
    elif isinstance(exc, AgentFailure):  # during start (k = -1) or under the "stop" policy
        when = "during startup" if exc.k < 0 else f"at t = {exc.k * h:.6g} s (step {exc.k})"
        state["reason"] = f"agent {exc.vehicle} failed {when}: {exc.reason}"
        state["failures"].append(
            {
                "vehicle": exc.vehicle,
                "step": exc.k,
                "time": exc.k * h if exc.k >= 0 else None,
                "reason": exc.reason,
            }
        )
    elif isinstance(exc, KeyboardInterrupt):  # Ctrl-C, or a SignalStop
        signum = exc.signum if isinstance(exc, SignalStop) else signal.SIGINT
        state["signal"] = int(signum)
        at = f"at t = {state['k'] * h:.6g} s (step {state['k']})"
        how = "interrupted (Ctrl-C)" if signum == signal.SIGINT else f"stopped by {signal_name(signum)}"
        state["reason"] = f"{how} {at}"
    elif isinstance(exc, PlantTerminated):  # the FMU asked to end the simulation: results up to then
        state["reason"] = (
            f"plant of {exc.vehicle} ended the simulation at t = {exc.time:.6g} s ({exc.message})"
        )
    else:  # FMU errors (PlantError) and anything unforeseen: keep the results
        log.debug("run stopped by an exception", exc_info=exc)
        state["reason"] = f"{type(exc).__name__}: {exc}"


def _write_results(
    plan: RunPlan,
    recorder: Recorder | None,
    out_dir: Path,
    network: Network,
    schedule: EventSchedule,
    state: dict,
    wall0: float,
) -> dict:
    """The rest of the run directory, whatever happened: messages.csv and timeseries.csv completed,
    summary.json written (its wall time counted from ``wall0``); returns the summary."""
    if recorder is None:  # stopped before the agents were up: still write the four files
        recorder = Recorder(out_dir, vehicles=plan.names, diagnostics={}, steps=0)
    state["last_records"] = last = network.take_log()  # a run that stopped inside a step: its messages
    recorder.record_messages(last)
    recorder.close()
    wall = _time.perf_counter() - wall0
    summary = build_summary(plan, recorder, network, schedule, state, wall)
    recorder.write_summary(summary)
    state["timeseries"] = recorder.timeseries()
    return summary


def _check_plant_events(plan: RunPlan, plants: dict[str, Any]) -> None:
    """Refuse, before any step, a plant set_parameter event its plant cannot apply (not tunable)."""
    for ev in plan.events:
        if ev.kind == "set_parameter" and ev.data["target"] == "plant":
            vehicle = ev.data["vehicle"]
            try:
                plants[vehicle].check_parameter(ev.data["name"], ev.data["value"])
            except PlantError as exc:  # refused input, before any step
                raise ScenarioError(
                    [
                        f"{plan.path}: events[{ev.index}] set_parameter on the plant of {vehicle} "
                        f"(t = {ev.time:g} s): {exc}"
                    ]
                ) from exc


def _loop(
    plan: RunPlan,
    plants: dict,
    host,
    network: Network,
    schedule: EventSchedule,
    recorder: Recorder,
    state: dict,
    progress: Progress | None,
    sources: DisturbanceSources | None = None,
    stop: list[int] | None = None,
    pace: Pacer | None = None,
    observers: Sequence[StepObserver] = (),
    batch: bool = True,
) -> None:
    """Steps 1-6 of the module docstring for k = 0..N-1 (``state["k"]``: the steps completed). The
    in-process hot path: what it uses per step is bound to a local first; a fault ends it by raising.

    stop: the signals received (StopSignals.requested): tested before each step, a signal in it
    ends the run there. pace: called with k before each step (realtime pacing). observers: called
    with each step once it is recorded. batch: the plain plants stepped by PlantBatch calls
    (``plant_steppers``), else each by its own step (the same bits)."""
    h, N = plan.h, plan.steps
    names = plan.names
    policy = plan.failure_policy
    failed: set[str] = set()
    pending_events: dict[str, list[AgentEvent]] = {}
    zero = ZERO_COMMAND.as_tuple()
    nan_diag = {n: () for n in names}
    dist_rows = _disturbance_rows(plan.disturbances, names)  # step k's {vehicle: 5 floats}, in turn
    isfinite = math.isfinite
    send = network.send
    take_log = network.take_log
    record_messages = recorder.record_messages
    event_steps = schedule.steps()  # the steps with events: the schedule is asked only there
    plant_list = [(n, plants[n]) for n in names]
    stop = stop if stop is not None else []
    noise = SensorNoise(plan.measurement_noise, names, plan.seed) if plan.measurement_noise else None
    lag = ActuatorLag(plan.actuator_lag, names, h) if plan.actuator_lag else None
    guard = DivergenceGuard(plan.guards, recorder.diagnostic_names, h)
    _check_measurement_size(plant_list)  # so that a Measurement can be made from it as is
    steppers = plant_steppers(plant_list, h) if batch else [(None, [p]) for p in plant_list]
    # checked finite below after step 0: a PlantBatch checks its plants' outputs itself
    own = [n for b, group in steppers if b is None for n, _ in group]
    plain = getattr(host, "step_all", None)  # the in-process host's step without request objects
    for k in range(N):
        if pace is not None:
            pace(k)
        if stop:
            raise SignalStop(stop[0])
        state["k"] = k
        t = k * h
        y: dict[str, tuple[float, ...]] = {n: plant.measure() for n, plant in plant_list}
        if not isfinite(sum([sum(y[n]) for n in (own if k else names)])):  # a non-finite value: the sum
            _check_finite(y, k, t)
        agent_events = (
            schedule.apply(k, t, network=network, host=host, plants=plants, inactive=failed)
            if k in event_steps
            else {}
        )
        if pending_events:
            for n, evs in pending_events.items():
                agent_events[n] = [*evs, *agent_events.get(n, [])]
            pending_events = {}
        inboxes = network.deliver(k, t, y)  # y: positions for the acoustic model
        seen = noise.apply(y) if noise is not None else y  # what the agents measure
        active = [n for n in names if n not in failed] if failed else names
        evs = {n: tuple(e) for n, e in agent_events.items()} if agent_events else {}  # most steps: none
        stepped = replies = None
        if plain is not None and not failed:  # in process: no request or reply objects
            try:
                stepped = plain(k, t, seen, inboxes, evs, names)
            except AgentFailure as exc:
                requests = _requests(k, t, seen, inboxes, evs, active)
                replies = _exchange(host, requests, policy, failed, state, h, exc)
        if stepped is None:
            if replies is None:
                requests = _requests(k, t, seen, inboxes, evs, active)
                try:
                    replies = host.exchange(requests) if requests else {}  # every agent answers
                except AgentFailure as exc:
                    replies = _exchange(host, requests, policy, failed, state, h, exc)
            for n in list(failed) if failed else ():
                if n in requests and n not in replies:  # failed at this step: its links down from now on
                    for b, topology in schedule.cut_links(n, network, failed):
                        pending_events.setdefault(b, []).append(topology)
            stepped = _from_replies(replies, names, zero, nan_diag)
        commands, diagnostics, sent = stepped
        for n, outbox in sent:
            for msg in outbox:
                if msg.source != n:
                    raise StopRun(f"agent {n} sent a message as {msg.source!r} at t = {t:.6g} s (step {k})")
                send(k, t, msg)
        dist_k = next(dist_rows)
        if sources:  # disturbance FMUs: their outputs at t_k replace their channels
            dist_k = sources.apply(dist_k)
        recorder.record_step(t, y, commands, dist_k, diagnostics)
        diverged = guard.check(k, t, y, diagnostics)
        if diverged is not None:
            state["k"] = k + 1  # this step's row is recorded: the reason is in it
            raise StopRun(diverged)
        log_k = take_log()
        if log_k:
            record_messages(log_k)
        for observe in observers:
            observe(k, t, y, commands, dist_k, diagnostics, log_k)
        step_plants(steppers, t, h, commands, dist_k, zero, lag)
        if sources:
            sources.advance(t, h)
        state["k"] = k + 1
        if progress is not None and ((k + 1) % PROGRESS_EVERY == 0 or k + 1 == N):
            state["messages_sent"] = network.totals()["sent"]
            progress(k + 1, N, (k + 1) * h, state["messages_sent"], step_times=host.step_times())


def _requests(k: int, t: float, seen: dict, inboxes: dict, evs: dict, active) -> dict[str, StepRequest]:
    """Step k's StepRequest of every active vehicle (its measurement, inbox and events)."""
    new = tuple.__new__  # a NamedTuple from a tuple of its fields, without its Python __new__
    return {
        n: new(StepRequest, (k, t, new(Measurement, seen[n]), inboxes.get(n, ()), evs.get(n, ())))
        for n in active
    }


def _from_replies(replies: dict, names, zero: tuple, nan_diag: dict) -> tuple[dict, dict, list]:
    """(commands, diagnostics, [(vehicle, outbox)]) from a step's replies, in vehicle order: a vehicle
    without a reply gets zero thrust and no diagnostics (NaNs in its row)."""
    commands: dict[str, tuple[float, ...]] = {}
    diagnostics: dict[str, tuple[float, ...]] = {}
    sent = []
    for n in names:
        rep: StepReply | None = replies.get(n)
        if rep is None:
            commands[n] = zero
            diagnostics[n] = nan_diag[n]
            continue
        _, commands[n], outbox, diagnostics[n] = rep  # a Command (a tuple) is recorded as is
        if outbox:
            sent.append((n, outbox))
    return commands, diagnostics, sent


def _disturbance_rows(table: np.ndarray, names: Sequence[str], chunk: int = 1024) -> Iterator[dict]:
    """Step after step, the disturbance table's row as {vehicle: its 5 floats}: the table
    (steps, vehicles, 5) converted to floats a chunk of steps at a time (the same values as each
    row's own ``tolist``). A chunk whose rows are all the same bits (no disturbance, or a constant
    one) gives one mapping for all its steps; a chunk where every vehicle has the same bits as the
    first (one disturbance for all) gives each step one list for all its vehicles (read only, as
    every row: nothing writes into them)."""
    for k0 in range(0, table.shape[0], chunk):
        block = table[k0 : k0 + chunk]
        bits = block.reshape(block.shape[0], -1).view(np.int64)  # -0.0 and NaN payloads told apart
        if (bits == bits[0]).all():
            row = dict(zip(names, block[0].tolist(), strict=True))
            for _ in range(block.shape[0]):
                yield row
            continue
        per_vehicle = block.view(np.int64)  # (steps, vehicles, 5)
        if (per_vehicle == per_vehicle[:, :1]).all():
            fromkeys = dict.fromkeys
            for values in block[:, 0].tolist():
                yield fromkeys(names, values)
            continue
        for values in block.tolist():
            yield dict(zip(names, values, strict=True))


def step_plants(
    steppers: list, t: float, h: float, commands: dict, dist_k: dict, zero: tuple, lag: ActuatorLag | None
) -> None:
    """Step every plant from t to t + h (``plant_steppers``' order): its command (``zero``: no reply,
    zero thrust), through the actuator lag if any, and its disturbances over the step."""
    for batch, group in steppers:
        if lag is not None:
            cmds = [lag.apply(n, ZERO_COMMAND if commands[n] is zero else commands[n]) for n, _ in group]
        else:
            cmds = [commands[n] for n, _ in group]  # zero thrust is three zeros either way
        if batch is None:  # a plant of the general path
            (n, plant), command = group[0], cmds[0]
            plant.step(t, h, ZERO_COMMAND if command is zero else command, dist_k[n])
        else:
            values: list[float] = []
            for c, (n, _) in zip(cmds, group, strict=True):
                values += c
                values += dist_k[n]
            batch.step(t, h, values)


def plant_steppers(plant_list: list[tuple[str, Any]], h: float) -> list[tuple[PlantBatch | None, list]]:
    """How the loop steps its plants, in vehicle order: each run of consecutive plain Co-Simulation
    plants (``batch_parts``, opened with the step h, the same numbers of inputs and outputs) as one
    PlantBatch (one compiled call), each other plant by its own step: [(batch or None, [(name,
    plant), ...])]. The same C calls in the same order as stepping each plant in turn."""
    steppers: list[tuple[PlantBatch | None, list]] = []
    run: list[tuple[str, Any]] = []
    shape = None

    def flush() -> None:
        if run:
            steppers.append((PlantBatch([p for _, p in run]), list(run)))
            run.clear()

    for n, plant in plant_list:
        parts = plant.batch_parts() if hasattr(plant, "batch_parts") else None
        if parts is None or parts["step"] != h:
            flush()
            steppers.append((None, [(n, plant)]))
            continue
        if (parts["n_in"], parts["n_out"]) != shape:
            flush()
            shape = (parts["n_in"], parts["n_out"])
        run.append((n, plant))
    flush()
    return steppers


def _check_finite(y: dict[str, Sequence[float]], k: int, t: float) -> None:
    """StopRun naming the first plant (vehicle order) and value that is not finite, if any (a sum of
    finite values can overflow: then nothing is raised)."""
    for n, values in y.items():
        bad = [(c, v) for c, v in zip(MEASUREMENT_NAMES, values, strict=True) if not math.isfinite(v)]
        if bad:
            name, v = bad[0]
            raise StopRun(f"plant of {n} returned {name} = {v} at t = {t:.6g} s (step {k})")


def _check_measurement_size(plant_list: list[tuple[str, Any]]) -> None:
    """Every plant measures the canonical measurement: as many values as MEASUREMENT_NAMES."""
    for n, plant in plant_list:
        size = len(plant.measure())
        if size != len(MEASUREMENT_NAMES):
            raise StopRun(
                f"plant of {n} measures {size} values; valid: {len(MEASUREMENT_NAMES)} "
                f"({' '.join(MEASUREMENT_NAMES)})"
            )


def _exchange(
    host,
    requests: dict[str, StepRequest],
    policy: str,
    failed: set[str],
    state: dict,
    h: float,
    failure: AgentFailure,
) -> dict[str, StepReply]:
    """Every active agent's reply of the step after ``host.exchange(requests)`` raised ``failure``:
    the agent that failed is recorded and, under the "continue" policy, added to ``failed`` and the
    agents still missing asked again."""
    replies: dict[str, StepReply] = {}
    pending = dict(requests)
    while True:
        _agent_failed(failure, policy, failed, state, h)
        replies.update({n: r for n, r in failure.replies.items() if n in pending})
        pending = {n: r for n, r in pending.items() if n not in replies and n not in failed}
        if not pending:
            return replies
        try:
            replies.update(host.exchange(pending))
            return replies
        except AgentFailure as exc:
            failure = exc


def _agent_failed(exc: AgentFailure, policy: str, failed: set[str], state: dict, h: float) -> None:
    """Record an agent's failure; StopRun under the "stop" policy, else the agent joins ``failed``."""
    k = exc.k
    state["failures"].append({"vehicle": exc.vehicle, "step": k, "time": k * h, "reason": exc.reason})
    if policy == "stop":  # the run ends here: the others of the step are recorded too (continue: asked again)
        state["failures"] += [
            {"vehicle": n, "step": k, "time": k * h, "reason": r} for n, r in exc.others.items()
        ]
        raise StopRun(
            f"agent {exc.vehicle} failed at t = {k * h:.6g} s (step {k}): {exc.reason}; failure policy 'stop'"
        ) from exc
    log.warning(
        "agent %s failed at t = %.6g s (step %d): %s; policy 'continue': zero thrust, links down",
        exc.vehicle,
        k * h,
        k,
        exc.reason,
    )
    failed.add(exc.vehicle)


# --------------------------------------------------------------------------------------------
# summary


def _reference(recorder: Recorder, name: str) -> np.ndarray | None:
    cols = [f"{name}.{c}" for c in REFERENCE_NAMES]
    if all(recorder.has(c) for c in cols):
        return np.column_stack([recorder.column(c) for c in cols])
    return None


def _leader_path(recorder: Recorder, leader: str) -> tuple[np.ndarray, np.ndarray]:
    """eta_0 [m] and psi_0 [rad] per row, by ``metrics.leader_path``'s rule."""
    eta0, psi0, from_reference = metrics.leader_path(
        lambda c: recorder.column(c) if recorder.has(c) else None, leader
    )
    if not from_reference:
        log.warning(
            "leader %s has no reference diagnostics (ref_x.., ref_vx, ref_vy): formation errors use "
            "its measured pose",
            leader,
        )
    return eta0, psi0


def build_summary(
    plan: RunPlan,
    recorder: Recorder,
    network: Network,
    schedule: EventSchedule,
    state: dict,
    wall_time_s: float,
) -> dict:
    """summary.json: how the run ended, and per-vehicle tracking, formation and load metrics (and,
    for a paced run, ``realtime``: its factor, overruns and lateness)."""
    h = plan.h
    rows = min(recorder.rows, recorder.data.shape[0])
    step = state["k"] if not state["completed"] else plan.steps
    total_time = step * h
    leader = plan.leader
    leader_ref, leader_heading = _leader_path(recorder, leader) if rows else (None, None)
    vehicles: dict[str, dict] = {}
    # the windows of the events that took place (a run stopped early: not those after its end);
    # the schedule applies them in this order
    fired = sorted(plan.events, key=lambda e: (e.step, e.index))[: len(schedule.applied)]
    windows = metrics.transient_windows([(e.kind, e.time) for e in fired])
    time = recorder.column("time") if rows else np.zeros(0)
    positions = {
        n: np.column_stack([recorder.column(f"{n}.{c}") for c in ("x", "y", "z")]) for n in plan.names if rows
    }
    closest = min_separation(time, positions) if rows else {}
    judged: dict[str, tuple[str, np.ndarray]] = {}  # the errors of the vehicles running at the end
    failed = {f["vehicle"] for f in state["failures"]}
    for n in plan.names:
        role = plan.roles[n]
        entry: dict[str, Any] = {"role": role}
        steady: tuple[float | None, float | None] = (None, None)
        if rows:
            pos = positions[n]
            ref = leader_ref if role == "leader" else _reference(recorder, n)
            err = metrics.position_errors(pos, ref) if ref is not None else np.full(rows, math.nan)
            if n not in failed:
                judged[n] = (role, err)
            entry["position_rmse_m"] = metrics.rmse(err)
            entry["position_mae_m"] = metrics.mae(err)
            if role == "follower":
                d = metrics.offset_series(rows, schedule.offset_history[n])
                ferr = metrics.formation_errors(pos, leader_ref, leader_heading, d)
                entry["formation_error_rmse_m"] = metrics.rmse(ferr)
                entry["formation_error_final_m"] = float(ferr[-1])
                steady = metrics.steady_max(time, ferr, windows)
                if n not in failed:
                    judged[n] = (role, ferr)
            else:
                entry["formation_error_rmse_m"] = None
                entry["formation_error_final_m"] = None
        else:
            entry.update(
                position_rmse_m=None,
                position_mae_m=None,
                formation_error_rmse_m=None,
                formation_error_final_m=None,
            )
        sends = network.broadcasts[n]
        fails = [f for f in state["failures"] if f["vehicle"] == n]
        alive = min(total_time, max(fails[0]["step"], 0) * h) if fails else total_time  # up to its failure
        baseline = metrics.periodic_baseline(alive, h) if alive > 0 else 0
        mn, mean = (x * h for x in metrics.inter_event_stats(sends))  # in steps, then [s]
        entry.update(
            broadcasts=len(sends),
            periodic_baseline=baseline,
            reduction_ratio=metrics.reduction_ratio(len(sends), baseline),
            min_inter_event_s=mn,
            mean_inter_event_s=mean,
            bytes_sent=network.broadcast_bytes[n],
            network=network.per_source[n].as_dict(),
        )
        entry["steady_formation_error_max_m"], entry["steady_formation_error_max_time_s"] = steady
        near = closest.get(n) or {}
        entry["min_separation_m"] = near.get("min_separation_m")
        entry["min_separation_with"] = near.get("min_separation_with")
        entry["min_separation_time_s"] = near.get("min_separation_time_s")
        if fails:
            entry["failed"] = fails[0]
        vehicles[n] = entry
    column = recorder.column
    done = rows and state["completed"]  # a run that stopped early says why in its stopped_reason
    warnings = (
        health.run_warnings(time, windows, judged, column, plan.agent_configs, plan.offsets) if done else []
    )
    net = network.totals()
    net["links"] = {f"{a}->{b}": c.as_dict() for (a, b), c in network.per_channel.items()}
    setup = state.get("setup_s")  # None: stopped before the first step
    stepping = wall_time_s - (setup or 0.0)  # the steps and the files: not a wait for external agents
    return {
        "scenario": str(plan.path),
        "completed": bool(state["completed"]),
        "stopped_reason": "completed" if state["completed"] else state["reason"],
        "stop_time": total_time,
        "step": step,
        "steps": plan.steps,
        "step_size_s": h,
        "seed": plan.seed,
        "failure_policy": plan.failure_policy,
        "steady_windows_s": [list(w) for w in windows],
        "safety_distance_m": plan.guards.safety_distance_m,
        "wall_time_s": wall_time_s,
        "setup_time_s": setup,
        "realtime_factor": (total_time / stepping) if stepping > 0 else None,
        **({"realtime": state["realtime"]} if "realtime" in state else {}),
        **({"integrity": state["integrity"]} if "integrity" in state else {}),
        "vehicles": vehicles,
        "network": net,
        "failures": state["failures"],
        "warnings": warnings,
        "events": [{"step": e.step, "time": e.t, "kind": e.kind, **e.data} for e in schedule.applied],
    }
