"""A Foxglove / Lichtblick layout for the channels of orchestrator/runtime/foxglove_stream.py.

The layout is the JSON that Foxglove's "Import layout" and Lichtblick's layout import read (the
``configById`` / ``layout`` form both apps export): a 3-D panel (the scene and the leader's path,
following the frame ``<leader>/level``: the leader's position with z up), plots (each vehicle's
position error to its reference, the surge commands against their limit, each follower's trigger
error against its threshold, broadcasts per second) and the log of the scenario's events. Panel
ids are ``<panel type>!<name>`` (the apps read the type off the id: "3D", "Plot", and "RosOut",
the log panel's type). The topics name the vehicles, so a layout is made for a fleet:

    python -m orchestrator.runtime.foxglove_layout --vehicles L F1 F2 F3 --out FILE

The shipped ``docs/foxglove/auv-cosim-layout.json`` is the one of the paper's fleet (L, F1, F2, F3),
written by that command.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from orchestrator.runtime.foxglove_stream import (
    EVENTS,
    LEADER_PATH,
    ROOT_FRAME,
    SCENE,
    follow_frame,
    vehicle_topic,
)

COLOURS = ("#f58231", "#4363d8", "#3cb44b", "#e6194b", "#911eb4", "#42d4f4", "#f032e6", "#bfef45")


# A panel's own title: Foxglove's config key and Lichtblick's (each app reads its own).
TITLE_KEYS = ("foxglovePanelTitle", "lichtblickPanelTitle")
REFERENCE_LINE = 0.5  # line width of a limit or threshold series (the apps' default is 1)
REFERENCE_STYLE = "dashed"  # and its style (Foxglove's; Lichtblick has none and draws it thinner)


def _series(topic: str, field: str, label: str, colour: str, reference: bool = False) -> dict:
    out = {
        "value": f"{topic}.{field}",
        "enabled": True,
        "timestampMethod": "receiveTime",  # the log time: simulated time (the messages have no header)
        "label": label,
        "color": colour,
    }
    if reference:
        out["lineSize"] = REFERENCE_LINE
        out["lineStyle"] = REFERENCE_STYLE
    return out


def _plot(title: str, paths: list[dict], y_label: str) -> dict:
    return {
        **dict.fromkeys(TITLE_KEYS, title),
        "paths": paths,
        "showLegend": True,
        "legendDisplay": "floating",
        "showPlotValuesInLegend": False,
        "showXAxisLabels": True,
        "showYAxisLabels": True,
        "isSynced": True,
        "xAxisVal": "timestamp",
        "xAxisLabel": "simulated time [s]",
        "yAxisLabel": y_label,
        "sidebarDimension": 240,
    }


def layout(vehicles: Sequence[str], leader: str | None = None) -> dict:
    """The layout of a fleet (``leader``: the vehicle the 3-D view follows; default the first)."""
    if not vehicles or len(set(vehicles)) != len(vehicles):
        raise ValueError(f"vehicles {list(vehicles)}: valid: one or more distinct names")
    leader = leader or vehicles[0]
    if leader not in vehicles:
        raise ValueError(f"leader {leader!r} is not one of the vehicles {list(vehicles)}")
    followers = [v for v in vehicles if v != leader]
    colour = {v: COLOURS[i % len(COLOURS)] for i, v in enumerate(vehicles)}
    follow = follow_frame(leader)
    three_d = {
        "followTf": follow,
        "followMode": "follow-position",
        "scene": {"transforms": {"showLabel": True, "axisScale": 1.5}},
        "transforms": {f"frame:{follow}": {"visible": False}},  # its axes would sit on the leader's
        "cameraState": {"distance": 60.0, "perspective": True, "phi": 50.0, "thetaOffset": 45.0},
        "topics": {SCENE: {"visible": True}, LEADER_PATH: {"visible": True}},
        "layers": {
            "grid": {
                "instanceId": "grid",
                "layerId": "foxglove.Grid",
                "label": "Grid",
                "visible": True,
                "frameId": ROOT_FRAME,
                "size": 200,
                "divisions": 20,
            }
        },
    }
    plots = vehicle_topic
    config = {
        "3D!scene": three_d,
        "Plot!errors": _plot(
            "position error to the reference (formation slot) [m]",
            [_series(plots(v, "plots"), "position_error_m", v, colour[v]) for v in vehicles],
            "m",
        ),
        "Plot!commands": _plot(
            "surge thrust tau_u and its limit [N]",
            [_series(plots(v, "plots"), "tau_u", v, colour[v]) for v in vehicles]
            + [_series(plots(leader, "plots"), "tau_u_limit", "limit", "#888888", reference=True)],
            "N",
        ),
        "Plot!trigger": _plot(
            "trigger error and threshold [m]",
            [_series(plots(v, "plots"), "trigger_error", f"{v} error", colour[v]) for v in followers]
            + [
                _series(plots(v, "plots"), "trigger_threshold", f"{v} threshold", colour[v], reference=True)
                for v in followers
            ],
            "m",
        ),
        "Plot!broadcasts": _plot(
            "broadcasts per second",
            [_series(plots(v, "plots"), "broadcasts_per_s", v, colour[v]) for v in vehicles],
            "1/s",
        ),
        "RosOut!events": {"topicToRender": EVENTS, "searchTerms": [], "minLogLevel": 1},
    }
    plots_column = {
        "first": {"first": "Plot!errors", "second": "Plot!commands", "direction": "column"},
        "second": {"first": "Plot!trigger", "second": "Plot!broadcasts", "direction": "column"},
        "direction": "column",
    }
    return {
        "configById": config,
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1.0},
        "layout": {
            "first": {
                "first": "3D!scene",
                "second": "RosOut!events",
                "direction": "column",
                "splitPercentage": 75,
            },
            "second": plots_column,
            "direction": "row",
            "splitPercentage": 55,
        },
    }


def layout_text(vehicles: Sequence[str], leader: str | None = None) -> str:
    return json.dumps(layout(vehicles, leader), indent=2) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m orchestrator.runtime.foxglove_layout", description=__doc__)
    p.formatter_class = argparse.RawDescriptionHelpFormatter
    p.add_argument("--vehicles", nargs="+", required=True, metavar="NAME", help="the fleet, leader first")
    p.add_argument("--leader", default=None, help="the vehicle the 3-D view follows (default: the first)")
    p.add_argument("--out", type=Path, default=None, help="the layout file (default: standard output)")
    args = p.parse_args(argv)
    try:
        text = layout_text(args.vehicles, args.leader)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.out is None:
        sys.stdout.write(text)
    else:
        args.out.write_text(text, encoding="utf-8")
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
