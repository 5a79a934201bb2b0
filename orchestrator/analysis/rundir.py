"""A run directory, loaded: what the recorder writes (``timeseries.csv``, ``messages.csv``,
``scenario.toml``, ``summary.json``; orchestrator.runtime.recorder), read back as a :class:`Run`.

A run's kind is told from its content: one vehicle is a case-1 run, several vehicles a formation
run (periodic or event-triggered). A partial run (stopped early, or a crashed run's truncated last
line) loads with what was recorded.
"""

from __future__ import annotations

import csv
import json
import math
import tomllib
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from agents.agent import DEFAULT_TRACKING, DEFAULT_TRIGGER
from orchestrator.runtime.recorder import MESSAGES, SCENARIO, SUMMARY, TIMESERIES
from orchestrator.runtime.runfiles import rows_problem

REQUIRED_FILES: tuple[str, ...] = (SUMMARY, SCENARIO, TIMESERIES, MESSAGES)


class RunDirError(ValueError):
    """A directory given to the report is not a readable run directory."""


@dataclass
class Run:
    """One run directory, loaded: summary, resolved scenario and the time series by column."""

    path: Path
    summary: dict
    scenario: dict
    columns: dict[str, np.ndarray]
    label: str = ""
    _messages: list[dict] | None = field(default=None, repr=False)

    # -- identity ------------------------------------------------------------------------------
    @property
    def vehicles(self) -> list[str]:
        """Vehicle names in the recorder's order (summary.json), leader first when marked."""
        names = list(self.summary.get("vehicles", {}))
        if not names:
            names = sorted({c.split(".", 1)[0] for c in self.columns if "." in c})
        leaders = [v for v in names if self.role(v) == "leader"]
        return leaders + [v for v in names if v not in leaders]

    def role(self, vehicle: str) -> str:
        role = self.summary.get("vehicles", {}).get(vehicle, {}).get("role")
        if role is None:
            role = str(_vehicle_table(self.scenario, vehicle).get("role", ""))
        return str(role)

    @property
    def leader(self) -> str | None:
        return next((v for v in self.vehicles if self.role(v) == "leader"), None)

    @property
    def followers(self) -> list[str]:
        return [v for v in self.vehicles if self.role(v) == "follower"]

    @property
    def kind(self) -> str:
        """ "case1" for a single-vehicle run, "formation" for a run with several vehicles."""
        return "case1" if len(self.vehicles) == 1 else "formation"

    def agent_config(self, vehicle: str) -> dict:
        """The vehicle's agent table of the resolved scenario (``[[vehicles]] agent``)."""
        agent = _vehicle_table(self.scenario, vehicle).get("agent", {})
        return agent if isinstance(agent, dict) else {}

    def method(self, vehicle: str) -> str:
        """The vehicle's control method (``agent.tracking.method``; the agents' default when unset)."""
        tracking = self.agent_config(vehicle).get("tracking", DEFAULT_TRACKING)
        return str(tracking.get("method", DEFAULT_TRACKING["method"]))

    def trigger_config(self, vehicle: str) -> dict:
        """The vehicle's trigger table (``agent.trigger``; the agents' default when unset)."""
        return dict(self.agent_config(vehicle).get("trigger", DEFAULT_TRIGGER))

    def trigger(self, vehicle: str) -> str:
        """The vehicle's trigger type ("periodic", "static", "dynamic")."""
        return str(self.trigger_config(vehicle).get("type"))

    @property
    def communication(self) -> str:
        """ "periodic" when every follower broadcasts periodically, else "event"."""
        followers = self.followers
        if followers and all(self.trigger(f) == "periodic" for f in followers):
            return "periodic"
        return "event" if followers else "none"

    @property
    def scenario_stop_time(self) -> float | None:
        """The scenario's stop time [s] (not where a partial run stopped)."""
        sim = self.scenario.get("simulation", {})
        value = sim.get("stop_time", self.scenario.get("stop_time"))
        return float(value) if isinstance(value, int | float) else None

    @property
    def completed(self) -> bool:
        return bool(self.summary.get("completed", False))

    @property
    def events(self) -> list[dict]:
        """The events of scenario.toml that took place, in time order: all of them in a completed
        run, the ones applied before the end in a run that stopped early (as many as summary.json's
        ``events`` lists: the run applies them in time order, so they are the first ones). A
        summary without ``events``: all of them."""
        listed = [e for e in self.scenario.get("events", []) if isinstance(e, dict) and "time" in e]
        ordered = sorted(listed, key=lambda e: float(e["time"]))  # stable: the file's order at one time
        applied = self.summary.get("events")
        return ordered[: len(applied)] if isinstance(applied, list) else ordered

    def thinned(self, max_points: int = 4000) -> Run:
        """A view with every n-th row (for drawing long lines; numbers use the full run)."""
        n = len(self.columns["time"])
        stride = max(1, math.ceil(n / max_points))
        if stride == 1:
            return self
        columns = {k: v[::stride] for k, v in self.columns.items()}
        return Run(
            path=self.path,
            summary=self.summary,
            scenario=self.scenario,
            columns=columns,
            label=self.label,
            _messages=self._messages,
        )

    # -- data ----------------------------------------------------------------------------------
    @property
    def time(self) -> np.ndarray:
        return self.columns["time"]

    def series(self, vehicle: str, name: str) -> np.ndarray | None:
        return self.columns.get(f"{vehicle}.{name}")

    def has(self, vehicle: str, *names: str) -> bool:
        return all(f"{vehicle}.{n}" in self.columns for n in names)

    def position(self, vehicle: str) -> np.ndarray:
        return np.column_stack([self.columns[f"{vehicle}.{a}"] for a in ("x", "y", "z")])

    def reference(self, vehicle: str) -> np.ndarray | None:
        if not self.has(vehicle, "ref_x", "ref_y", "ref_z"):
            return None
        return np.column_stack([self.columns[f"{vehicle}.ref_{a}"] for a in ("x", "y", "z")])

    def messages(self) -> list[dict]:
        if self._messages is None:
            with open(self.path / MESSAGES, newline="") as f:
                self._messages = list(csv.DictReader(f))
        return self._messages

    def trigger_times(self, vehicle: str) -> np.ndarray:
        """Broadcast instants [s] of a vehicle: its ``triggered`` diagnostic, else messages.csv."""
        flag = self.series(vehicle, "triggered")
        if flag is not None:
            return self.time[np.nan_to_num(flag) > 0.5]
        steps = sorted(
            {
                (int(m["step"]), float(m["time"]))
                for m in self.messages()
                if m.get("source") == vehicle and m.get("outcome") == "sent"
            }
        )
        return np.array([t for _, t in steps], dtype=float)


def _vehicle_table(scenario: dict, vehicle: str) -> dict:
    """The vehicle's ``[[vehicles]]`` table in the resolved scenario (empty when absent)."""
    vehicles = scenario.get("vehicles", {})
    table: dict = {}
    if isinstance(vehicles, dict):
        table = vehicles.get(vehicle, {})
    elif isinstance(vehicles, list):
        table = next((v for v in vehicles if isinstance(v, dict) and v.get("name") == vehicle), {})
    return table if isinstance(table, dict) else {}


def load_run(path: str | Path) -> Run:
    """Load a run directory; raise RunDirError naming the directory and the missing/bad file."""
    path = Path(path)
    if not path.is_dir():
        raise RunDirError(f"{path}: not a directory (a run directory holds {', '.join(REQUIRED_FILES)})")
    missing = [name for name in REQUIRED_FILES if not (path / name).is_file()]
    if missing:
        raise RunDirError(
            f"{path}: not a run directory: missing {', '.join(missing)} "
            f"(a run directory holds {', '.join(REQUIRED_FILES)})"
        )
    try:
        summary = json.loads((path / SUMMARY).read_text())
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as exc:
        raise RunDirError(f"{path / SUMMARY}: not valid JSON: {exc}") from exc
    why = _summary_problem(summary)
    if why:
        raise RunDirError(f"{path / SUMMARY}: {why} (a run's summary.json, as `auv-cosim run` writes it)")
    try:
        scenario = tomllib.loads((path / SCENARIO).read_text())
    except tomllib.TOMLDecodeError as exc:
        raise RunDirError(f"{path / SCENARIO}: not valid TOML: {exc}") from exc
    columns = _read_timeseries(path / TIMESERIES)
    why = rows_problem(path / TIMESERIES, len(columns["time"]), summary)
    if why:
        raise RunDirError(why)
    return Run(path=path, summary=summary, scenario=scenario, columns=columns, label=path.name)


SUMMARY_KEYS = {"completed": bool, "step": int, "steps": int, "vehicles": dict}
"""What every summary.json holds, and of which type (the rest is read where it is used)."""


def _summary_problem(summary: object) -> str | None:
    """Why ``summary`` (parsed JSON) is not a run's summary, or None."""
    if not isinstance(summary, dict):
        return f"is a JSON {type(summary).__name__}, not an object"
    missing = [k for k in SUMMARY_KEYS if k not in summary]
    if missing:
        return f"lacks {', '.join(missing)}"
    for key, kind in SUMMARY_KEYS.items():
        if not isinstance(summary[key], kind) or (kind is int and isinstance(summary[key], bool)):
            return f"{key} = {summary[key]!r} is not a JSON {'object' if kind is dict else kind.__name__}"
    bad = [n for n, v in summary["vehicles"].items() if not isinstance(v, dict)]
    return f"vehicles.{bad[0]} is not an object" if bad else None


def _read_timeseries(path: Path) -> dict[str, np.ndarray]:
    with open(path, newline="") as f:
        header = next(csv.reader(f), None)
        if header is None:
            raise RunDirError(f"{path}: is empty (expected a header line starting with 'time')")
        if not header or header[0] != "time":
            raise RunDirError(f"{path}: the first column must be 'time' (header: {header!r})")
        try:
            with warnings.catch_warnings():  # a run stopped at step 0 has a header and no rows
                warnings.filterwarnings("ignore", message="loadtxt: input contained no data")
                data = np.loadtxt(f, delimiter=",", ndmin=2)
        except ValueError:  # e.g. a truncated last line of a crashed run: read row by row
            data = None
    width = len(header)
    if data is not None and data.shape[1] in (0, width):
        data = data.reshape(len(data), width)
        return {name: data[:, i] for i, name in enumerate(header)}
    with open(path, newline="") as f:
        rows = [r for r in csv.reader(f) if r][1:]
    if rows and len(rows[-1]) != width:  # a partial run may end with a truncated line
        rows = rows[:-1]
    try:
        data = np.array(rows, dtype=float).reshape(len(rows), width)
    except ValueError as exc:
        raise RunDirError(f"{path}: rows must hold {width} numbers each: {exc}") from exc
    return {name: data[:, i] for i, name in enumerate(header)}
