"""What an MCAP recording of a run holds, drawn with matplotlib from its channels alone.

    python -m orchestrator.analysis.mcap_figure RUN.mcap --at T --out FIGURE.png

Reads the recording with the ``mcap`` reader and its decoders
(:func:`orchestrator.runtime.mcap_export.read_recording`), nothing of the run directory, and draws

- left: the 3-D scene at simulated time T around the fleet (east, north and up: the ``ned`` frame of
  ``/tf`` with z turned up): each vehicle at its ``/tf`` pose with its heading, the formation slots and the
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

ZOOM_MARGIN_M = 6.0  # the scene view: the fleet's extent and this margin around it


def _last_at(messages: list, ns: int):
    """The last (log time, message) at or before ns."""
    times = [t for t, _ in messages]
    i = bisect.bisect_right(times, ns) - 1
    if i < 0:
        raise ExportError(f"no message at or before t = {ns / 1e9:g} s")
    return messages[i][1]


def _enu(p) -> tuple[float, float, float]:
    """A point of the ned frame as drawn: (east, north, up)."""
    return p.y, p.x, -p.z


def _scene_view(ax, rec, ns: int) -> None:
    """The /tf poses and /scene entities at ns in 3-D (east, north, up), around the fleet."""
    tf = _last_at(rec.messages[TF], ns)
    poses = {f.child_frame_id: f for f in tf.transforms if f.parent_frame_id == "ned"}
    scene = _last_at(rec.messages[SCENE], ns)
    path = _last_at(rec.messages[LEADER_PATH], ns)
    centre = [sum(_enu(f.translation)[i] for f in poses.values()) / len(poses) for i in range(3)]
    extent = max(abs(_enu(f.translation)[i] - centre[i]) for f in poses.values() for i in range(3))
    half = extent + ZOOM_MARGIN_M

    def inside(q) -> bool:
        return all(abs(v - c) <= half for v, c in zip(_enu(q), centre, strict=True))

    for line in path.entities[0].lines:
        pts = [_enu(q) if inside(q) else (math.nan,) * 3 for q in line.points]
        ax.plot(*zip(*pts, strict=True), color=COLOURS["path"][:3], lw=1, label="leader's reference path")
    for e in scene.entities:
        if e.id.startswith("link/"):
            state = {kv.key: kv.value for kv in e.metadata}.get("state", "up")
            ax.plot(*zip(*map(_enu, e.lines[0].points), strict=True), color=COLOURS[state][:3], lw=2.5)
        elif e.id.startswith("slot/"):
            ax.scatter(
                *([v] for v in _enu(e.spheres[0].pose.position)),
                s=160,
                facecolors="none",
                edgecolors=COLOURS["follower"][:3],
                lw=1.5,
                depthshade=False,
            )
    for e in scene.entities:
        if e.id.startswith("vehicle/"):
            name = e.id.partition("/")[2]
            p, q = poses[name].translation, poses[name].rotation
            psi = math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))
            theta = math.asin(max(-1.0, min(1.0, 2 * (q.w * q.y - q.x * q.z))))
            east, north, up = _enu(p)
            c = e.arrows[0].color
            ax.quiver(
                east,
                north,
                up,
                math.sin(psi) * math.cos(theta),
                math.cos(psi) * math.cos(theta),
                math.sin(theta),
                length=3.0,
                normalize=True,
                color=(c.r, c.g, c.b),
                lw=2.5,
            )
            ax.text(east, north, up + 0.8, name, fontsize=9)
    for state in ("up", "in_flight", "down"):
        ax.plot([], [], color=COLOURS[state][:3], lw=2.5, label=f"link {state.replace('_', ' ')}")
    ax.scatter([], [], s=80, facecolors="none", edgecolors=COLOURS["follower"][:3], label="formation slot")
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.set_box_aspect((1, 1, 1))
    ax.view_init(elev=25, azim=-60)
    ax.set_xlabel("y east [m]")
    ax.set_ylabel("x north [m]")
    ax.set_zlabel("-z up [m]")
    ax.set_title(f"/tf and /scene at t = {ns / 1e9:g} s", fontsize=10)
    ax.legend(fontsize=7, loc="upper left")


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
    _scene_view(fig.add_subplot(grid[:, 0], projection="3d"), rec, ns)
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
