"""The Foxglove / Lichtblick layout (orchestrator/runtime/foxglove_layout.py and the shipped
docs/foxglove/auv-cosim-layout.json) checked against what the applications read when a layout is
imported, and the recordings' JSON schemas against the applications' JSON-schema reader.

Each rule names the type or function of the applications' source it mirrors. Lichtblick:
repository lichtblick-suite/lichtblick, under packages/suite-base/src/ unless a path says otherwise.
Foxglove Studio's last open-source tree (repository foxglove/studio, under
packages/studio-base/src/) has the same types for every rule here; where the two differ, the rule
says so. The current Foxglove app is closed source; its panel config types come from Foxglove's own
package, foxglove-sdk's ``foxglove.layouts`` (generated from the app's layout schema): a key either
app knows is allowed (each app ignores keys it does not know), an enum value must be valid in both.
The checks are our own reading of those types (the apps themselves cannot run here)."""

from __future__ import annotations

import copy
import json
import re
import typing
from collections.abc import Callable
from pathlib import Path
from typing import Any

import foxglove.layouts as fl
import pytest

from orchestrator.runtime.foxglove_layout import layout
from orchestrator.runtime.foxglove_stream import follow_frame

ROOT = Path(__file__).resolve().parent.parent
SHIPPED = ROOT / "docs" / "foxglove" / "auv-cosim-layout.json"


def sdk_keys(cls, **required) -> set[str]:
    """The config keys the current Foxglove app reads for a foxglove.layouts config type."""
    return set(cls(**required)._to_dict())


def sdk_values(cls, name: str) -> set:
    """The values a foxglove.layouts config type allows for its field ``name`` (a Literal)."""
    hint = typing.get_type_hints(cls)[name]
    return {v for arg in typing.get_args(hint) for v in typing.get_args(arg)}


# context/CurrentLayoutContext/actions.ts, LayoutData (savedProps: deprecated, not written).
LAYOUT_KEYS = {"configById", "layout", "globalVariables", "playbackConfig", "userNodes", "version"}
# react-mosaic-component's MosaicParent, the tree of util/layout.ts.
MOSAIC_KEYS = {"direction", "first", "second", "splitPercentage"}
MOSAIC_DIRECTIONS = {"row", "column"}
# panels/index.ts, the built-in panels' `type`s of the panels this layout uses; the log panel keeps
# the legacy type "RosOut" (panels/Log/index.tsx, panelType).
PANEL_TYPES = {"3D", "Plot", "RosOut"}
# util/layout.ts PANEL_TITLE_CONFIG_KEY is "lichtblickPanelTitle"; Foxglove's is "foxglovePanelTitle".
TITLE_KEYS = {"foxglovePanelTitle", "lichtblickPanelTitle"}

# panels/Plot/utils/config.ts PlotConfig (Foxglove: panels/Plot/config.ts, without the axis labels).
# The type's required keys; the app would fill a missing one from panels/Plot/constants.ts
# DEFAULT_PLOT_CONFIG (components/Panel.tsx puts the saved config over the default), the layout
# writes them all.
PLOT_REQUIRED = {
    "paths": list,
    "showLegend": bool,
    "legendDisplay": str,
    "showPlotValuesInLegend": bool,
    "showXAxisLabels": bool,
    "showYAxisLabels": bool,
    "isSynced": bool,
    "xAxisVal": str,
    "sidebarDimension": (int, float),
}
PLOT_OPTIONAL = {
    "minXValue": (int, float),
    "maxXValue": (int, float),
    "minYValue": (int, float, str),
    "maxYValue": (int, float, str),
    "xAxisPath": dict,
    "xAxisLabel": str,
    "yAxisLabel": str,
    "followingViewWidth": (int, float),
    **dict.fromkeys(TITLE_KEYS, str),
}
PLOT_FOXGLOVE = sdk_keys(fl.PlotConfig)
# PlotLegendDisplay and PlotXAxisVal, each also in foxglove.layouts.PlotConfig.
LEGEND_DISPLAYS = {"floating", "top", "left", "none"} & sdk_values(fl.PlotConfig, "legend_display")
X_AXIS_VALS = {"timestamp", "index", "custom", "currentCustom"} & sdk_values(fl.PlotConfig, "x_axis_val")
# PlotPath: value, enabled, timestampMethod required; color, label, showLine, lineSize optional.
SERIES_REQUIRED = {"value": str, "enabled": bool, "timestampMethod": str}
SERIES_OPTIONAL = {"color": str, "label": str, "showLine": bool, "lineSize": (int, float)}
SERIES_FOXGLOVE = sdk_keys(fl.PlotSeries, value="/t.f")  # lineStyle: Foxglove only
LINE_STYLES = sdk_values(fl.PlotSeries, "line_style")
# util/time.ts TimestampMethod. headerStamp reads message.header.stamp (getTimestampForMessage):
# the project's JSON messages have no header, so their series must use receiveTime, which in a
# recording is the log time (players/IterablePlayer/Mcap/McapIndexedIterableSource.ts:
# receiveTime = logTime), i.e. simulated time.
TIMESTAMP_METHODS = {"receiveTime", "headerStamp"}
# packages/message-path/src/grammar.ne: a topic of "/"-separated ids ([a-zA-Z0-9_-]), then
# ".name" parts (name: an id). A plot needs at least one field.
ID = r"[A-Za-z0-9_-]+"
PLOT_PATH = re.compile(rf"(?P<topic>(?:/{ID})+)(?P<fields>(?:\.{ID})+)")

# panels/ThreeDeeRender/IRenderer.ts RendererConfig, and its parts.
THREE_D_KEYS = {
    "cameraState",
    "followTf",
    "followMode",
    "scene",
    "publish",
    "transforms",
    "topics",
    "layers",
    "imageMode",
}
THREE_D_FOXGLOVE = sdk_keys(fl.ThreeDeeConfig)
# FollowMode, also in foxglove.layouts.ThreeDeeConfig (which adds follow-heading).
FOLLOW_MODES = {"follow-pose", "follow-position", "follow-none"} & sdk_values(
    fl.ThreeDeeConfig, "follow_mode"
)
# panels/ThreeDeeRender/camera.ts CameraState (phi and thetaOffset in degrees).
CAMERA_STATE = {
    "distance": (int, float),
    "perspective": bool,
    "phi": (int, float),
    "target": list,
    "targetOffset": list,
    "targetOrientation": list,
    "thetaOffset": (int, float),
    "fovy": (int, float),
    "near": (int, float),
    "far": (int, float),
}
CAMERA_FOXGLOVE = sdk_keys(fl.ThreeDeeCameraState)
SCENE_KEYS = {
    "enableStats",
    "backgroundColor",
    "labelScaleFactor",
    "ignoreColladaUpAxis",
    "meshUpAxis",
    "mainLightMode",
    "directionalLightIntensity",
    "hemisphereLightIntensity",
    "transforms",
    "syncCamera",
    "topicsVisible",
} | sdk_keys(fl.BaseRendererSceneSettings)
SCENE_TRANSFORM_KEYS = {
    "editable",
    "showLabel",
    "labelSize",
    "axisScale",
    "lineWidth",
    "lineColor",
    "enablePreloading",
    "maxPreloadMessages",
}
# panels/ThreeDeeRender/settings.ts BaseSettings (a topic's settings in RendererConfig.topics).
TOPIC_KEYS = {"visible", "frameLocked"}
# panels/ThreeDeeRender/renderables/FrameAxes.ts: RendererConfig.transforms is keyed
# "frame:<frame id>", each a LayerSettingsTransform.
FRAME_KEY = re.compile(r"frame:.+")
FRAME_SETTINGS_KEYS = {"visible", "frameLocked", "xyzOffset", "rpyCoefficient"}
# panels/ThreeDeeRender/renderables/Grids.ts LayerSettingsGrid (with settings.ts
# CustomLayerSettings); RendererConfig.layers is keyed by the instanceId. MAX_DIVISIONS 4096.
GRID_LAYER = "foxglove.Grid"
GRID_KEYS = {
    "visible",
    "frameLocked",
    "instanceId",
    "layerId",
    "label",
    "order",
    "frameId",
    "size",
    "divisions",
    "lineWidth",
    "color",
    "position",
    "rotation",
} | sdk_keys(fl.BaseRendererGridLayerSettings)
MAX_GRID_DIVISIONS = 4096

# panels/Log/types.ts Config; LogLevel DEBUG 1 .. FATAL 5 (foxglove.Log's levels are the same numbers;
# panels/Log/filterMessages.ts drops a message below minLogLevel).
LOG_REQUIRED = {"searchTerms": list, "minLogLevel": int}
LOG_OPTIONAL = {"topicToRender": str, "nameFilter": dict}
LOG_FOXGLOVE = sdk_keys(fl.LogConfig)
LOG_LEVELS = range(1, 6)

# packages/mcap-support/src/parseJsonSchema.ts (Foxglove: the same file): each property's "type"
# is one of these strings; anything else (a list of types, "null") makes the app refuse the whole
# channel (players/IterablePlayer/Mcap/McapIndexedIterableSource.ts: an error, the topic skipped).
JSON_SCHEMA_TYPES = {"boolean", "string", "number", "integer", "object", "array"}


def _type_name(types) -> str:
    types = types if isinstance(types, tuple) else (types,)
    return " or ".join(t.__name__ for t in types)


def _is(value: Any, types) -> bool:
    """isinstance, with a bool not taken for a number (JSON true is no number)."""
    types = types if isinstance(types, tuple) else (types,)
    return isinstance(value, types) and (bool in types or not isinstance(value, bool))


def _keys(where: str, cfg: Any, required: dict, optional: dict, other: set[str] = frozenset()) -> list[str]:
    """Problems of a config object against its required and optional keys with their types
    (``other``: keys only the other app reads, their types unchecked)."""
    if not isinstance(cfg, dict):
        return [f"{where}: {cfg!r} is not an object"]
    out = [f"{where}: missing key {k!r}" for k in required if k not in cfg]
    types = {**required, **optional}
    for k, v in cfg.items():
        if k in other and k not in types:
            continue
        if k not in types:
            out.append(f"{where}: unknown key {k!r} (valid: {sorted(types.keys() | other)})")
        elif not _is(v, types[k]):
            out.append(f"{where}.{k}: {v!r} is not a {_type_name(types[k])}")
    return out


def _only(where: str, cfg: Any, allowed: set[str]) -> list[str]:
    if not isinstance(cfg, dict):
        return [f"{where}: {cfg!r} is not an object"]
    return [f"{where}: unknown key {k!r} (valid: {sorted(allowed)})" for k in cfg if k not in allowed]


def _choice(where: str, value: Any, valid) -> list[str]:
    return [] if value in valid else [f"{where}: {value!r} (valid: {sorted(valid)})"]


def _plot(pid: str, cfg: dict) -> list[str]:
    out = _keys(pid, cfg, PLOT_REQUIRED, PLOT_OPTIONAL, PLOT_FOXGLOVE)
    out += _choice(f"{pid}.legendDisplay", cfg.get("legendDisplay"), LEGEND_DISPLAYS)
    out += _choice(f"{pid}.xAxisVal", cfg.get("xAxisVal"), X_AXIS_VALS)
    titles = {cfg.get(k) for k in TITLE_KEYS}
    if len(titles) != 1 or None in titles:  # our rule: both apps show the same title
        out.append(f"{pid}: the title under each of {sorted(TITLE_KEYS)}, the same")
    for i, s in enumerate(cfg.get("paths") or []):
        where = f"{pid}.paths[{i}]"
        out += _keys(where, s, SERIES_REQUIRED, SERIES_OPTIONAL, SERIES_FOXGLOVE)
        if not isinstance(s, dict):
            continue
        if "lineStyle" in s:
            out += _choice(f"{where}.lineStyle", s["lineStyle"], LINE_STYLES)
        out += _choice(f"{where}.timestampMethod", s.get("timestampMethod"), {"receiveTime"})
        if not PLOT_PATH.fullmatch(str(s.get("value"))):
            out.append(f"{where}.value: {s.get('value')!r} is not a message path /topic.field")
        if not re.fullmatch(r"#[0-9a-fA-F]{6}", str(s.get("color", "#000000"))):
            out.append(f"{where}.color: {s.get('color')!r} (valid: #rrggbb)")
        if not s.get("lineSize", 1) > 0:
            out.append(f"{where}.lineSize: {s.get('lineSize')!r} (valid: > 0)")
    return out


def _three_d(pid: str, cfg: dict) -> list[str]:
    out = _only(pid, cfg, THREE_D_KEYS | THREE_D_FOXGLOVE)
    out += _choice(f"{pid}.followMode", cfg.get("followMode"), FOLLOW_MODES)
    if not isinstance(cfg.get("followTf"), str):
        out.append(f"{pid}.followTf: {cfg.get('followTf')!r} is not a frame id")
    out += _keys(f"{pid}.cameraState", cfg.get("cameraState", {}), {}, CAMERA_STATE, CAMERA_FOXGLOVE)
    if not 0 <= cfg.get("cameraState", {}).get("phi", 0) <= 180:
        out.append(f"{pid}.cameraState.phi: {cfg['cameraState']['phi']!r} (valid: 0 .. 180 degrees)")
    scene = cfg.get("scene", {})
    out += _only(f"{pid}.scene", scene, SCENE_KEYS)
    out += _only(f"{pid}.scene.transforms", scene.get("transforms", {}), SCENE_TRANSFORM_KEYS)
    for topic, settings in cfg.get("topics", {}).items():
        out += _only(f"{pid}.topics[{topic!r}]", settings, TOPIC_KEYS)
    for key, settings in cfg.get("transforms", {}).items():
        if not FRAME_KEY.fullmatch(key):
            out.append(f"{pid}.transforms: key {key!r} (valid: 'frame:<frame id>')")
        out += _only(f"{pid}.transforms[{key!r}]", settings, FRAME_SETTINGS_KEYS)
    for key, layer in cfg.get("layers", {}).items():
        where = f"{pid}.layers[{key!r}]"
        out += _only(where, layer, GRID_KEYS)
        out += _choice(f"{where}.layerId", layer.get("layerId"), {GRID_LAYER})
        if layer.get("instanceId") != key:
            out.append(f"{where}.instanceId: {layer.get('instanceId')!r} (valid: its key, {key!r})")
        divisions = layer.get("divisions", 1)
        if not (_is(divisions, int) and 1 <= divisions <= MAX_GRID_DIVISIONS):
            out.append(f"{where}.divisions: {divisions!r} (valid: 1 .. {MAX_GRID_DIVISIONS})")
    return out


def _log(pid: str, cfg: dict) -> list[str]:
    out = _keys(pid, cfg, LOG_REQUIRED, LOG_OPTIONAL, LOG_FOXGLOVE)
    out += _choice(f"{pid}.minLogLevel", cfg.get("minLogLevel"), LOG_LEVELS)
    if not all(isinstance(t, str) for t in cfg.get("searchTerms") or []):
        out.append(f"{pid}.searchTerms: {cfg.get('searchTerms')!r} is not a list of strings")
    return out


PANEL_CHECKS: dict[str, Callable[[str, dict], list[str]]] = {"3D": _three_d, "Plot": _plot, "RosOut": _log}


def _mosaic(node: Any, where: str, leaves: list[str]) -> list[str]:
    if isinstance(node, str):
        leaves.append(node)
        return []
    out = _only(where, node, MOSAIC_KEYS)
    if not isinstance(node, dict):
        return out
    out += _choice(f"{where}.direction", node.get("direction"), MOSAIC_DIRECTIONS)
    split = node.get("splitPercentage", 50)
    if not (_is(split, (int, float)) and 0 <= split <= 100):
        out.append(f"{where}.splitPercentage: {split!r} (valid: 0 .. 100)")
    for side in ("first", "second"):
        if side not in node:
            out.append(f"{where}: missing {side!r}")
        else:
            out += _mosaic(node[side], f"{where}.{side}", leaves)
    return out


def layout_problems(doc: Any) -> list[str]:
    """Every way ``doc`` differs from a layout the apps import and show as meant (empty: none)."""
    if not isinstance(doc, dict):
        return [f"{doc!r}: not an object"]
    # util/layout.ts validateLayoutData: configById and globalVariables objects, playbackConfig
    # an object with a number speed, userNodes an object, layout a string or an object, version
    # a number (Lichtblick opens versions up to providers/CurrentLayoutProvider/constants.ts
    # MAX_SUPPORTED_LAYOUT_VERSION; none is written).
    out = _only("layout file", doc, LAYOUT_KEYS)
    out += [
        f"{k}: missing or not an object"
        for k in ("configById", "globalVariables")
        if not isinstance(doc.get(k), dict)
    ]
    speed = (
        (doc.get("playbackConfig") or {}).get("speed")
        if isinstance(doc.get("playbackConfig"), dict)
        else None
    )
    if not _is(speed, (int, float)):
        out.append(f"playbackConfig: {doc.get('playbackConfig')!r} (valid: an object with a number 'speed')")
    if "userNodes" in doc and not isinstance(doc["userNodes"], dict):
        out.append("userNodes: not an object")
    if "version" in doc and not _is(doc["version"], (int, float)):
        out.append(f"version: {doc['version']!r} is not a number")
    config = doc.get("configById") if isinstance(doc.get("configById"), dict) else {}
    leaves: list[str] = []
    out += _mosaic(doc.get("layout"), "layout", leaves)
    if sorted(leaves) != sorted(config):  # every panel placed once, every config a panel's
        out.append(
            f"layout: panels {sorted(leaves)} (valid: once each, those of configById {sorted(config)})"
        )
    for pid, cfg in config.items():
        # util/layout.ts getPanelTypeFromId: the type is the id up to the first "!".
        kind = pid.split("!")[0]
        if "!" not in pid or kind not in PANEL_CHECKS:
            out.append(
                f"configById: panel id {pid!r} (valid: '<type>!<name>', type one of {sorted(PANEL_TYPES)})"
            )
        else:
            out += PANEL_CHECKS[kind](pid, cfg)
    return out


def json_schema_problems(name: str, schema: Any) -> list[str]:
    """Every way a channel's JSON schema differs from what the apps' JSON-schema reader takes."""
    if not isinstance(schema, dict) or schema.get("type") != "object":
        return [f"{name}: the schema is not {{'type': 'object', ...}}"]
    out = []
    for field, sub in (schema.get("properties") or {}).items():
        kind = sub.get("type") if isinstance(sub, dict) else None
        if isinstance(kind, list) or kind not in JSON_SCHEMA_TYPES:
            out.append(f"{name}.{field}: type {kind!r} (valid: one of {sorted(JSON_SCHEMA_TYPES)})")
        elif kind == "object":
            out += json_schema_problems(f"{name}.{field}", sub)
    return out


def test_the_shipped_layout_and_a_larger_fleets_pass_every_rule():
    doc = json.loads(SHIPPED.read_text(encoding="utf-8"))
    assert layout_problems(doc) == []
    assert {pid.split("!")[0] for pid in doc["configById"]} == PANEL_TYPES
    assert layout_problems(layout([f"V{i}" for i in range(9)], leader="V3")) == []


def test_the_3d_view_follows_the_leaders_level_frame():
    """The panel draws in its followTf frame with the camera's up along that frame's z at the
    start (renderables/CameraStateSettings.ts, follow-position: the orientation is kept from the
    first frame): a vehicle's own frame has z down, so the view follows ``<leader>/level``."""
    three_d = layout(["A", "B"], leader="B")["configById"]["3D!scene"]
    assert (three_d["followTf"], three_d["followMode"]) == (follow_frame("B"), "follow-position")
    assert three_d["transforms"] == {f"frame:{follow_frame('B')}": {"visible": False}}


def _set(path: str, value: Any) -> Callable[[dict], None]:
    def change(doc: dict) -> None:
        *parents, last = path.split("/")
        node = doc
        for p in parents:
            node = node[int(p)] if isinstance(node, list) else node[p]
        if value is KeyError:
            del node[last]
        else:
            node[last] = value

    return change


def _rename(old: str, new: str) -> Callable[[dict], None]:
    def change(doc: dict) -> None:
        doc["configById"][new] = doc["configById"].pop(old)
        doc["layout"]["first"]["second"] = new

    return change


BROKEN = [
    ("log panel as 'Log'", _rename("RosOut!events", "Log!events"), "panel id 'Log!events'"),
    ("a panel not placed", _set("layout/first/second", "Plot!errors"), "layout: panels"),
    ("no playback speed", _set("playbackConfig", {}), "playbackConfig"),
    ("version as text", _set("version", "1"), "version"),
    ("legacy follow mode", _set("configById/3D!scene/followMode", "follow"), "followMode"),
    ("camera key", _set("configById/3D!scene/cameraState/zoom", 2), "unknown key 'zoom'"),
    ("grid without id", _set("configById/3D!scene/layers/grid/instanceId", KeyError), "instanceId"),
    ("plot title key", _set("configById/Plot!errors/title", "x"), "unknown key 'title'"),
    ("one title only", _set("configById/Plot!errors/foxglovePanelTitle", KeyError), "the title under"),
    ("legend place", _set("configById/Plot!errors/legendDisplay", "bottom"), "legendDisplay"),
    ("x axis", _set("configById/Plot!errors/xAxisVal", "time"), "xAxisVal"),
    ("line style", _set("configById/Plot!commands/paths/4/lineStyle", "dash"), "lineStyle"),
    ("follow heading", _set("configById/3D!scene/followMode", "follow-heading"), "followMode"),
    ("legend none", _set("configById/Plot!errors/legendDisplay", "none"), "legendDisplay"),
    (
        "header stamp",
        _set("configById/Plot!errors/paths/0/timestampMethod", "headerStamp"),
        "timestampMethod",
    ),
    ("log time", _set("configById/Plot!errors/paths/0/timestampMethod", "logTime"), "timestampMethod"),
    ("no field", _set("configById/Plot!errors/paths/0/value", "/vehicles/L/plots"), "not a message path"),
    (
        "space in topic",
        _set("configById/Plot!errors/paths/0/value", "/vehicles/L L/plots.x"),
        "not a message path",
    ),
    ("enabled as text", _set("configById/Plot!errors/paths/0/enabled", "true"), "enabled"),
    ("log level 0", _set("configById/RosOut!events/minLogLevel", 0), "minLogLevel"),
    ("log terms missing", _set("configById/RosOut!events/searchTerms", KeyError), "searchTerms"),
]


@pytest.mark.parametrize(("change", "expected"), [b[1:] for b in BROKEN], ids=[b[0] for b in BROKEN])
def test_every_rule_can_fail(change, expected):
    doc = copy.deepcopy(json.loads(SHIPPED.read_text(encoding="utf-8")))
    change(doc)
    problems = layout_problems(doc)
    assert any(expected in p for p in problems), problems


def test_the_json_schema_rule_can_fail():
    assert json_schema_problems("s", {"type": "object", "properties": {"a": {"type": "number"}}}) == []
    union = {"type": "object", "properties": {"a": {"type": ["number", "null"]}, "b": {"type": "null"}}}
    assert len(json_schema_problems("s", union)) == 2
    nested = {"type": "object", "properties": {"o": {"type": "object", "properties": {"x": {}}}}}
    assert json_schema_problems("s", nested) == [
        "s.o.x: type None (valid: one of ['array', 'boolean', 'integer', 'number', 'object', 'string'])"
    ]


def test_the_fixed_frames_are_names_no_vehicle_may_take():
    """A vehicle's frame is named after it: one named like a fixed frame would make /tf a cycle."""
    from orchestrator.runtime.foxglove_stream import NED_FRAME, ROOT_FRAME
    from orchestrator.runtime.vehicle_names import RESERVED_NAMES

    assert {ROOT_FRAME, NED_FRAME} <= set(RESERVED_NAMES)
