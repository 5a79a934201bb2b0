"""Whether a run held its formation: summary.json ``warnings``, printed with the closing lines.

A run that ends without a fault may still not have done what it was for: a disturbance stronger than
the thrusters, a leader faster than the vehicles can go, gains that cannot close the loop. Nothing
diverges fast enough for the run's guards, and the errors grow for as long as the run lasts. So,
after the run, each vehicle still running at its end is judged over the *late steady samples*: the
second half of the run, outside the transient windows after t = 0 and after each event that moves
the formation (``metrics.transient_windows``), where the errors of a formation that is held have
settled:

- **not held**: the error (a follower's formation error, the leader's error from its own path) whose
  mean over the last half of those samples, and whose last value, exceed the formation's own length
  scale, the smallest distance between two slots (the leader's at the origin; ``MIN_SCALE_M`` at
  least): "up from" where that mean also exceeds the one over the first half by ``GROWTH``;
- and, said with it, **saturated**: a command at its limit (``|tau| >= limit``) in more than
  ``SATURATED_SHARE`` of those samples: the vehicle is asked for more than it has. (A vehicle whose
  commands sit at a limit while it holds its slot gets no warning: a bang-bang command can do that.)

These are warnings, not faults: the run's results are written as they are, and ``completed`` keeps
its meaning (every step was taken). A run with fewer than ``MIN_SAMPLES`` late steady samples (short,
or ending inside the transient windows of its events) is judged the same way over its last tenth of
samples instead, and the text says so; one of fewer than ``MIN_SAMPLES`` samples is not judged.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from agents.controllers import DEFAULT_LIMITS
from agents.messages import COMMAND_NAMES
from orchestrator.runtime import metrics

SATURATED_SHARE = 0.5
GROWTH = 1.1
MIN_SCALE_M = 1.0
MIN_SAMPLES = 10
END_SHARE = 10  # a run with no steady sample: judged over its last tenth (MIN_SAMPLES at least)


def length_scale(offsets: Mapping[str, Sequence[float]]) -> float:
    """The smallest distance between two slots of the formation (the leader's slot at the origin),
    at least MIN_SCALE_M [m]."""
    slots = [np.zeros(3), *(np.asarray(d, dtype=float) for d in offsets.values())]
    gaps = [float(np.linalg.norm(a - b)) for i, a in enumerate(slots) for b in slots[i + 1 :]]
    return max(MIN_SCALE_M, min((g for g in gaps if g > 0), default=MIN_SCALE_M))


def late_steady(time_s: np.ndarray, windows: Sequence[tuple[float, float]]) -> np.ndarray:
    """The late steady samples (module docstring) as a mask over ``time_s``."""
    time_s = np.asarray(time_s, dtype=float)
    if not len(time_s):
        return np.zeros(0, dtype=bool)
    return metrics.steady_mask(time_s, windows) & (time_s >= time_s[0] + (time_s[-1] - time_s[0]) / 2)


def command_limits(agent_config: Mapping) -> dict[str, float]:
    """A vehicle's command limits: its ``tracking.limits`` over the controllers' defaults."""
    tracking = agent_config.get("tracking") or {}
    return {**DEFAULT_LIMITS, **(tracking.get("limits") or {})}


def run_warnings(
    time_s: np.ndarray,
    windows: Sequence[tuple[float, float]],
    errors: Mapping[str, tuple[str, np.ndarray]],
    column,
    agent_configs: Mapping[str, Mapping],
    offsets: Mapping[str, Sequence[float]],
) -> list[str]:
    """summary.json ``warnings``: ``errors``: vehicle -> (its role, its error series) for each vehicle
    to judge (the ones still running at the end); ``column(name)``: a recorded column."""
    late = late_steady(time_s, windows)
    scale = length_scale(offsets)
    out = []
    for name, (role, err) in errors.items():
        what, consequence = (
            ("formation error", "the formation is not held")
            if role == "follower"
            else ("error from its path", "the leader does not follow its path")
        )
        commands = {c: column(f"{name}.{c}") for c in COMMAND_NAMES}
        limits = command_limits(agent_configs.get(name, {}))
        out += vehicle_warnings(name, what, consequence, err, commands, limits, late, scale)
    return out


def vehicle_warnings(
    name: str,
    what: str,
    consequence: str,
    errors: np.ndarray,
    commands: Mapping[str, np.ndarray],
    limits: Mapping[str, float],
    late: np.ndarray,
    scale: float,
) -> list[str]:
    """The warnings of one vehicle (module docstring); ``what``: the error's name in the text,
    ``consequence``: what it means, ``commands``: command name -> its column, ``limits``: command
    name -> its limit."""
    errors = np.asarray(errors, dtype=float)
    steady = int(late.sum()) >= MIN_SAMPLES
    if not steady:  # the run ends inside its transient windows: judged over its last samples
        if len(errors) < MIN_SAMPLES:
            return []
        late = np.zeros(len(errors), dtype=bool)
        late[-max(MIN_SAMPLES, len(errors) // END_SHARE) :] = True
    late_errors = errors[late]
    first, last = np.array_split(late_errors, 2)
    early_mean, late_mean, final = float(np.mean(first)), float(np.mean(last)), float(late_errors[-1])
    if not (math.isfinite(late_mean) and late_mean > scale and final > scale):
        return []
    trend = f"up from {early_mean:.3g} m" if late_mean > GROWTH * early_mean else f"{early_mean:.3g} m"
    over = "the run's last steady samples" if steady else f"the run's last {len(late_errors)} samples"
    text = (
        f"{name}: {what} {late_mean:.3g} m on average over {over} ({trend} before "
        f"them; slots {scale:.3g} m apart), {final:.3g} m at the end: {consequence}"
    )
    if not steady:
        text += (
            " (judged at the run's end: it has no steady sample, it ends inside the transient windows "
            "after its start and its events)"
        )
    at_limit = {c: np.abs(col[late]) >= limits[c] for c, col in commands.items() if c in limits}
    share = float(np.mean(np.any(np.column_stack(list(at_limit.values())), axis=1))) if at_limit else 0.0
    if share > SATURATED_SHARE:
        shares = sorted(((float(np.mean(hit)), c) for c, hit in at_limit.items() if hit.any()), reverse=True)
        which = ", ".join(f"{c} at {limits[c]:g}" for _share, c in shares)
        text += (
            f"; its commands were at their limits in {share:.0%} of those samples ({which}): it is asked "
            "for more than it has (a disturbance stronger than its thrusters, a path faster than it can go?)"
        )
    return [text]
