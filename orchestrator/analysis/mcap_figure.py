"""What an MCAP recording of a run holds, drawn with matplotlib from its channels alone.

    python -m orchestrator.analysis.mcap_figure RUN.mcap --at T --out FIGURE.png

Reads the recording with the ``mcap`` reader and its decoders
(:func:`orchestrator.runtime.mcap_export.read_recording`), nothing of the run directory, and draws

- left: the 3-D scene at simulated time T seen from above (x north up, y east right, as the ``ned``
  frame of ``/tf``): each vehicle at its ``/tf`` pose with its heading, the formation slots and the
  links of the last ``/scene`` message at or before T (coloured by state as the scene colours
  them: green up, amber a message in flight, red down) and the leader's path of
  ``/scene/leader_path`` up to T;
- right, against simulated time: each vehicle's position error to its reference and each
  follower's broadcasts per second (``/vehicles/<v>/plots``), one follower's trigger error against
  its threshold, the ``/events`` log entries as vertical lines, and T.

This is not a screenshot of Foxglove or Lichtblick: it is the same data, drawn by this command.
"""

from __future__ import annotations

import argparse
import bisect
import math
import sys
from pathlib import Path

from orchestrator.analysis.figures import pyplot
from orchestrator.runtime.foxglove_stream import COLOURS, EVENTS, LEADER_PATH, SCENE, TF, vehicle_topic
from orchestrator.runtime.mcap_export import read_recording
from orchestrator.runtime.runfiles import ExportError

ZOOM_MARGIN_M = 12.0  # the scene view: the fleet's extent and this margin around it


def _last_at(messages: list, ns: int):
    """The last (log time, message) at or before ns."""
    times = [t for t, _ in messages]
    i = bisect.bisect_right(times, ns) - 1
    if i < 0:
        raise ExportError(f"no message at or before t = {ns / 1e9:g} s")
    return messages[i][1]


def _scene_view(ax, rec, ns: int) -> None:
    tf = _last_at(rec.messages[TF], ns)
    poses = {f.child_frame_id: f for f in tf.transforms if f.parent_frame_id == "ned"}
    scene = _last_at(rec.messages[SCENE], ns)
    path = _last_at(rec.messages[LEADER_PATH], ns)
    for line in path.entities[0].lines:
        ax.plot(
            [p.y for p in line.points],
            [p.x for p in line.points],
            color=COLOURS["path"][:3],
            lw=1,
            label="leader's reference path (/scene/leader_path)",
        )
    for e in scene.entities:
        if e.id.startswith("link/"):
            state = {kv.key: kv.value for kv in e.metadata}.get("state", "up")
            pts = e.lines[0].points
            ax.plot([p.y for p in pts], [p.x for p in pts], color=COLOURS[state][:3], lw=2.5, alpha=0.9)
        elif e.id.startswith("slot/"):
            c = e.spheres[0].pose.position
            ax.scatter([c.y], [c.x], s=160, facecolors="none", edgecolors=COLOURS["follower"][:3], lw=1.5)
    for e in scene.entities:
        if e.id.startswith("vehicle/"):
            name = e.id.partition("/")[2]
            p, q = poses[name].translation, poses[name].rotation
            psi = math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))
            colour = e.arrows[0].color
            ax.quiver(
                [p.y],
                [p.x],
                [math.sin(psi)],
                [math.cos(psi)],
                color=(colour.r, colour.g, colour.b),
                scale=18,
                width=0.012,
                zorder=5,
            )
            ax.annotate(name, (p.y, p.x), textcoords="offset points", xytext=(6, 6), fontsize=9)
    for state in ("up", "in_flight", "down"):
        ax.plot([], [], color=COLOURS[state][:3], lw=2.5, label=f"link {state.replace('_', ' ')}")
    ax.scatter([], [], s=80, facecolors="none", edgecolors=COLOURS["follower"][:3], label="formation slot")
    xs = [poses[n].translation.y for n in poses]
    ys = [poses[n].translation.x for n in poses]
    half = max(max(xs) - min(xs), max(ys) - min(ys)) / 2 + ZOOM_MARGIN_M
    cx, cy = (max(xs) + min(xs)) / 2, (max(ys) + min(ys)) / 2
    ax.set_xlim(cx - half, cx + half)
    ax.set_ylim(cy - half, cy + half)
    ax.set_aspect("equal")
    ax.set_xlabel("y east [m]")
    ax.set_ylabel("x north [m]")
    ax.set_title(f"/tf and /scene at t = {ns / 1e9:g} s, seen from above", fontsize=10)
    ax.legend(fontsize=7, loc="best")
    ax.grid(alpha=0.3)


def _series(rec, topic: str, field: str) -> tuple[list[float], list[float]]:
    ts, ys = [], []
    for t, m in rec.messages.get(topic, []):
        v = m.get(field)
        if isinstance(v, int | float):
            ts.append(t / 1e9)
            ys.append(float(v))
    return ts, ys


def _plots(axes, rec, vehicles: list[str], ns: int) -> None:
    err, trig, rate = axes
    slots = {e.id for e in _last_at(rec.messages[SCENE], ns).entities if e.id.startswith("slot/")}
    followers = [v for v in vehicles if f"slot/{v}" in slots]
    for v in vehicles:
        err.plot(*_series(rec, vehicle_topic(v, "plots"), "position_error_m"), lw=0.8, label=v)
    for v in followers:
        rate.plot(*_series(rec, vehicle_topic(v, "plots"), "broadcasts_per_s"), lw=0.8, label=v)
    if followers:
        f = followers[0]
        trig.plot(
            *_series(rec, vehicle_topic(f, "plots"), "trigger_error"), lw=0.6, label=f"{f} trigger error"
        )
        trig.plot(
            *_series(rec, vehicle_topic(f, "plots"), "trigger_threshold"),
            lw=1,
            ls="--",
            label=f"{f} threshold",
        )
        casts = [m["t"] for _, m in rec.messages.get(vehicle_topic(f, "broadcasts"), [])]
        trig.plot(casts, [0.0] * len(casts), "|", ms=6, color="k", label=f"{f} broadcasts")
    err.set_yscale("log")
    err.set_ylabel("position error [m]")
    trig.set_ylabel("trigger [m]")
    rate.set_ylabel("broadcasts / s")
    rate.set_xlabel("simulated time [s]")
    events = [(t / 1e9, m.message.split(" ")[0]) for t, m in rec.messages.get(EVENTS, [])]
    for ax in axes:
        for t, _ in events:
            ax.axvline(t, color="tab:red", lw=0.6, alpha=0.5)
        ax.axvline(ns / 1e9, color="k", lw=1)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
    err.set_title("/vehicles/<v>/plots; red lines: /events entries", fontsize=10)


def write_figure(mcap: Path, at_s: float, out: Path) -> Path:
    rec = read_recording(mcap)
    vehicles = [t.split("/")[2] for t in rec.messages if t.startswith("/vehicles/") and t.endswith("/state")]
    plt = pyplot()
    fig = plt.figure(figsize=(13, 6.5))
    grid = fig.add_gridspec(3, 2, width_ratios=(1.1, 1))
    ns = round(at_s * 1e9)
    _scene_view(fig.add_subplot(grid[:, 0]), rec, ns)
    first = fig.add_subplot(grid[0, 1])
    axes = [first, fig.add_subplot(grid[1, 1], sharex=first), fig.add_subplot(grid[2, 1], sharex=first)]
    _plots(axes, rec, vehicles, ns)
    fig.suptitle(
        f"{mcap.name}: drawn from the recording's channels by orchestrator.analysis.mcap_figure", fontsize=10
    )
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m orchestrator.analysis.mcap_figure", description=__doc__)
    p.formatter_class = argparse.RawDescriptionHelpFormatter
    p.add_argument("mcap", type=Path, metavar="RUN.mcap")
    p.add_argument("--at", type=float, required=True, metavar="T", help="simulated time of the scene [s]")
    p.add_argument("--out", type=Path, required=True, metavar="FIGURE.png")
    args = p.parse_args(argv)
    try:
        if not args.mcap.is_file():
            raise ExportError(f"{args.mcap}: not found; valid: an MCAP file (auv-cosim export --format mcap)")
        print(f"wrote {write_figure(args.mcap, args.at, args.out)}")
    except (ExportError, OSError, KeyError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
