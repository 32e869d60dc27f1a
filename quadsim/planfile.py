"""QGroundControl ``.plan`` files: mission, geofence and rally points, read and written.

A ``.plan`` file is JSON (QGC dev guide, "Plan File Format"; QGC's MissionController,
SimpleMissionItem/MissionItem, GeoFenceController, QGCFencePolygon/QGCFenceCircle and
RallyPointController load and save it)::

    {"fileType": "Plan", "version": 1, "groundStation": "QGroundControl",
     "mission": {"version": 2, "firmwareType": 12, "vehicleType": 2, "items": [SimpleItem, ...],
                 "plannedHomePosition": [lat, lon, alt AMSL], ...},
     "geoFence": {"version": 2, "polygons": [{"inclusion": true, "polygon": [[lat, lon], ...],
                  "version": 1}], "circles": [{"circle": {"center": [lat, lon], "radius": m},
                  "inclusion": true, "version": 1}]},
     "rallyPoints": {"version": 2, "points": [[lat, lon, alt above home], ...]}}

A SimpleItem is one MISSION_ITEM: ``command``, ``frame``, ``autoContinue``, ``params`` (param1..4,
then x/latitude, y/longitude, z/altitude; ``null`` is NaN) and ``doJumpId``, QGC's number of the
item (1 for the first, since QGC counts its planned home as item 0). A DO_JUMP's param1 names its
target by doJumpId, not by position; here it becomes the target's ``seq`` (no home item: seq 0 is
the first real item, as in PX4 and autopilot.mission). ComplexItems (survey, corridor scan,
structure scan, landing patterns) are QGC-side generators of many items and are refused with a
message naming them. Rally files of version 3 (``{"coordinate": [lat, lon, alt], "frame": F}``)
are read too; version 2 is written, which every QGC 4 release loads.

On the vehicle, the fence and the rally points are mission-protocol lists of their own
(mission_type FENCE and RALLY): ``fence_items`` / ``rally_items`` give their MAVLink items
(MAV_CMD_NAV_FENCE_* and MAV_CMD_NAV_RALLY_POINT, as QGC's GeoFenceManager and RallyPointManager
upload them) and ``fence_from_items`` / ``rally_from_items`` read them back.

Pure data and computation apart from ``load_*`` / ``save_*``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Iterable, Sequence

import numpy as np

from autopilot.mission import (
    CMD_DO_JUMP,
    INT32_MAX,
    Mission,
    MissionItem,
    check_mission,
    item_from_float_message,
    parse_wpl,
    result_name,
    save_wpl,
    to_float_message,
)
from quadcore.frames import DEFAULT_HOME

PLAN_SUFFIX = ".plan"
MISSION_TYPE_MISSION = 0
MISSION_TYPE_FENCE = 1
MISSION_TYPE_RALLY = 2

# MAV_CMD of the fence and rally lists (common.xml)
CMD_NAV_FENCE_RETURN_POINT = 5000
CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION = 5001
CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION = 5002
CMD_NAV_FENCE_CIRCLE_INCLUSION = 5003
CMD_NAV_FENCE_CIRCLE_EXCLUSION = 5004
CMD_NAV_RALLY_POINT = 5100

_FRAME_GLOBAL = 0
_FRAME_GLOBAL_RELATIVE_ALT = 3
_FRAME_GLOBAL_TERRAIN_ALT = 10
_RALLY_FRAMES = frozenset({_FRAME_GLOBAL, _FRAME_GLOBAL_RELATIVE_ALT, _FRAME_GLOBAL_TERRAIN_ALT,
                           5, 6, 11})  # and their _INT forms, which vehicles may report
_AUTOPILOT_PX4 = 12
_MAV_TYPE_QUADROTOR = 2
# QGroundControlQmlGlobal::AltMode of an item's altitude frame
_ALT_MODE = {_FRAME_GLOBAL_RELATIVE_ALT: 1, _FRAME_GLOBAL: 2, _FRAME_GLOBAL_TERRAIN_ALT: 4}


def _check_lat_lon(lat: float, lon: float, what: str) -> None:
    if not (math.isfinite(lat) and -90.0 <= lat <= 90.0):
        raise ValueError(f"{what}: latitude {lat!r} not in [-90, 90]")
    if not (math.isfinite(lon) and -180.0 <= lon <= 180.0):
        raise ValueError(f"{what}: longitude {lon!r} not in [-180, 180]")


@dataclass(frozen=True)
class FencePolygon:
    """A polygon geofence."""

    vertices: tuple[tuple[float, float], ...]
    """(latitude deg, longitude deg) of each vertex, in order (QGC winds them clockwise)."""
    inclusion: bool = True
    """True: the vehicle must stay inside; False: it must stay outside."""

    def __post_init__(self) -> None:
        verts = tuple((float(a), float(b)) for a, b in self.vertices)
        if len(verts) < 3:
            raise ValueError(f"a fence polygon needs at least 3 vertices, got {len(verts)}")
        for i, (lat, lon) in enumerate(verts):
            _check_lat_lon(lat, lon, f"fence polygon vertex {i}")
        object.__setattr__(self, "vertices", verts)
        object.__setattr__(self, "inclusion", bool(self.inclusion))


@dataclass(frozen=True)
class FenceCircle:
    """A circular geofence."""

    center: tuple[float, float]
    """(latitude deg, longitude deg) of the centre."""
    radius: float
    """Radius, m (> 0)."""
    inclusion: bool = True
    """True: the vehicle must stay inside; False: it must stay outside."""

    def __post_init__(self) -> None:
        lat, lon = (float(v) for v in self.center)
        _check_lat_lon(lat, lon, "fence circle centre")
        radius = float(self.radius)
        if not (math.isfinite(radius) and radius > 0):
            raise ValueError(f"fence circle radius must be a positive number of metres, got {self.radius!r}")
        object.__setattr__(self, "center", (lat, lon))
        object.__setattr__(self, "radius", radius)
        object.__setattr__(self, "inclusion", bool(self.inclusion))


@dataclass(frozen=True)
class Geofence:
    """The geofence of a plan: any number of polygons and circles, and an optional breach return point."""

    polygons: tuple[FencePolygon, ...] = ()
    circles: tuple[FenceCircle, ...] = ()
    breach_return: tuple[float, float, float] | None = None
    """(latitude deg, longitude deg, altitude m above home) to fly to on a breach; None = none."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "polygons", tuple(self.polygons))
        object.__setattr__(self, "circles", tuple(self.circles))
        if self.breach_return is not None:
            lat, lon, alt = (float(v) for v in self.breach_return)
            _check_lat_lon(lat, lon, "fence breach return point")
            object.__setattr__(self, "breach_return", (lat, lon, alt))

    def __len__(self) -> int:
        """Number of shapes (polygons and circles) plus the return point."""
        return len(self.polygons) + len(self.circles) + (self.breach_return is not None)


@dataclass(frozen=True)
class RallyPoint:
    """A rally (safe) point."""

    lat: float
    """Latitude, deg."""
    lon: float
    """Longitude, deg."""
    alt: float
    """Altitude, m, in ``frame``."""
    frame: int = _FRAME_GLOBAL_RELATIVE_ALT
    """MAV_FRAME of ``alt``: 3 above home (QGC's default), 0 AMSL, 10 above terrain."""

    def __post_init__(self) -> None:
        for name in ("lat", "lon", "alt"):
            object.__setattr__(self, name, float(getattr(self, name)))
        _check_lat_lon(self.lat, self.lon, "rally point")
        if not math.isfinite(self.alt):
            raise ValueError(f"rally point altitude must be finite, got {self.alt!r}")
        if self.frame not in _RALLY_FRAMES:
            raise ValueError(f"rally point frame {self.frame} is not a global frame (0, 3 or 10)")


@dataclass(frozen=True)
class Plan:
    """What a .plan file holds."""

    mission: Mission
    fence: Geofence = field(default_factory=Geofence)
    rally: tuple[RallyPoint, ...] = ()
    planned_home: tuple[float, float, float] | None = None
    """(latitude deg, longitude deg, altitude m AMSL) QGC plans with; None = not given."""


# --------------------------------------------------------------------------- numbers


def _num(v: Any, what: str) -> float:
    """A JSON number (null = NaN, as QGC writes NaN)."""
    if v is None:
        return math.nan
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError(f"{what}: expected a number or null, got {v!r}")
    return float(v)


def _short32(v: float) -> float | None:
    """The shortest decimal float that reads back as the same float32 (NaN as null, as QGC writes it)."""
    if math.isnan(v):
        return None
    if math.isinf(v):
        raise ValueError("an infinite value cannot be written to a .plan file")
    return float(np.format_float_positional(np.float32(v), unique=True, trim="-"))


def _coord(v: float) -> float | None:
    return None if math.isnan(v) else float(v)


def _pair(v: Any, what: str, n: int = 2) -> tuple[float, ...]:
    if not isinstance(v, list) or len(v) < n:
        raise ValueError(f"{what}: expected [latitude, longitude{', altitude' if n == 3 else ''}], got {v!r}")
    return tuple(_num(x, what) for x in v[:n])


def _obj(v: Any, what: str) -> dict:
    if not isinstance(v, dict):
        raise ValueError(f"{what}: expected a JSON object, got {type(v).__name__}")
    return v


def _list(d: dict, key: str, what: str, required: bool = True) -> list:
    if key not in d:
        if required:
            raise ValueError(f"{what}: missing key {key!r}")
        return []
    v = d[key]
    if not isinstance(v, list):
        raise ValueError(f"{what}.{key}: expected a list, got {type(v).__name__}")
    return v


# --------------------------------------------------------------------------- reading


def _mission_from_json(m: dict, name: str) -> Mission:
    raw = _list(m, "items", f"{name}: mission")
    rows: list[tuple[dict, int]] = []
    for i, it in enumerate(raw):
        where = f"{name}: mission item {i}"
        it = _obj(it, where)
        kind = it.get("type")
        if kind == "ComplexItem":
            raise ValueError(
                f"{where} is a ComplexItem ({it.get('complexItemType', 'unknown type')}): complex items are "
                "generated by QGroundControl and are not supported here; upload the plan to the vehicle from "
                "QGroundControl and save the items it flies with `quad-sim download OUT.plan`")
        if kind != "SimpleItem":
            raise ValueError(f"{where}: unknown item type {kind!r} (expected SimpleItem)")
        jump_id = it.get("doJumpId", i + 1)
        if isinstance(jump_id, bool) or not isinstance(jump_id, (int, float)):
            raise ValueError(f"{where}: doJumpId must be a number, got {jump_id!r}")
        rows.append((it, int(jump_id)))
    seq_of_jump_id: dict[int, int] = {}
    for seq, (_, jid) in enumerate(rows):
        seq_of_jump_id.setdefault(jid, seq)
    items: list[MissionItem] = []
    for seq, (it, _) in enumerate(rows):
        where = f"{name}: mission item {seq}"
        try:
            for key in ("command", "frame", "params", "autoContinue"):
                if key not in it:
                    raise ValueError(f"missing key {key!r}")
            params = it["params"]
            if not isinstance(params, list) or len(params) != 7:
                raise ValueError(f"params must be a list of 7 values, got {params!r}")
            p = [_num(v, f"params[{k}]") for k, v in enumerate(params)]
            command, frame = it["command"], it["frame"]
            for key, v in (("command", command), ("frame", frame)):
                if isinstance(v, bool) or not isinstance(v, int):
                    raise ValueError(f"{key} must be an integer, got {v!r}")
            if not isinstance(it["autoContinue"], bool):
                raise ValueError(f"autoContinue must be true or false, got {it['autoContinue']!r}")
            if command == CMD_DO_JUMP:
                target = seq_of_jump_id.get(int(p[0])) if math.isfinite(p[0]) else None
                if target is None:
                    raise ValueError(f"DO_JUMP to doJumpId {p[0]:g}, which no item has")
                p[0] = float(target)
            # The float MISSION_ITEM carries the same fields as a SimpleItem; its converter scales x/y.
            item = item_from_float_message(SimpleNamespace(
                seq=seq, frame=frame, command=command, current=int(seq == 0), autocontinue=int(it["autoContinue"]),
                param1=p[0], param2=p[1], param3=p[2], param4=p[3], x=p[4], y=p[5], z=p[6], mission_type=0))
        except ValueError as exc:
            raise ValueError(f"{where}: {exc}") from None
        items.append(item)
    code, bad, reason = check_mission(items)
    if code != 0:
        raise ValueError(f"{name}: mission item {bad}: {result_name(code)}: {reason}")
    return Mission(tuple(items))


def _fence_from_json(g: dict, name: str) -> Geofence:
    polygons, circles = [], []
    for i, poly in enumerate(_list(g, "polygons", f"{name}: geoFence", required=False)):
        where = f"{name}: geoFence polygon {i}"
        poly = _obj(poly, where)
        try:
            verts = tuple(_pair(v, f"vertex {k}") for k, v in enumerate(_list(poly, "polygon", "polygon")))
            polygons.append(FencePolygon(verts, bool(poly.get("inclusion", True))))
        except ValueError as exc:
            raise ValueError(f"{where}: {exc}") from None
    for i, circ in enumerate(_list(g, "circles", f"{name}: geoFence", required=False)):
        where = f"{name}: geoFence circle {i}"
        circ = _obj(circ, where)
        if circ.get("homeCentered"):
            raise ValueError(f"{where}: a home-centred circle (MAV_CMD_NAV_FENCE_HOME_CIRCLE_INCLUSION) is not supported")
        try:
            c = _obj(circ.get("circle"), "circle")
            circles.append(FenceCircle(_pair(c.get("center"), "center"), _num(c.get("radius"), "radius"),
                                       bool(circ.get("inclusion", True))))
        except ValueError as exc:
            raise ValueError(f"{where}: {exc}") from None
    breach = g.get("breachReturn")
    ret = None
    if isinstance(breach, list) and len(breach) >= 2:
        lat, lon = _pair(breach, f"{name}: geoFence breachReturn")
        alt = _num(breach[2], "breachReturn altitude") if len(breach) >= 3 else math.nan
        if math.isfinite(lat) and math.isfinite(lon):  # QGC writes an invalid coordinate as NaN/null
            ret = (lat, lon, 0.0 if math.isnan(alt) else alt)
    return Geofence(tuple(polygons), tuple(circles), ret)


def _rally_from_json(r: dict, name: str) -> tuple[RallyPoint, ...]:
    out = []
    for i, pt in enumerate(_list(r, "points", f"{name}: rallyPoints", required=False)):
        where = f"{name}: rally point {i}"
        try:
            if isinstance(pt, list):  # version 2: [lat, lon, alt above home]
                lat, lon, alt = _pair(pt, "point", 3)
                out.append(RallyPoint(lat, lon, alt))
            else:  # version 3
                pt = _obj(pt, "point")
                lat, lon, alt = _pair(pt.get("coordinate"), "coordinate", 3)
                frame = pt.get("frame", _FRAME_GLOBAL_RELATIVE_ALT)
                if isinstance(frame, bool) or not isinstance(frame, int):
                    raise ValueError(f"frame must be an integer, got {frame!r}")
                out.append(RallyPoint(lat, lon, alt, frame))
        except ValueError as exc:
            raise ValueError(f"{where}: {exc}") from None
    return tuple(out)


def parse_plan(text: str, name: str = "<string>") -> Plan:
    """Parse the JSON text of a QGC .plan file; ValueError("name: where: what") on any problem."""
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{name}:{exc.lineno}: not valid JSON: {exc.msg}") from None
    doc = _obj(doc, name)
    if doc.get("fileType") != "Plan":
        raise ValueError(f"{name}: fileType is {doc.get('fileType')!r}, expected 'Plan'")
    if doc.get("version") != 1:
        raise ValueError(f"{name}: plan version {doc.get('version')!r} is not supported (expected 1)")
    if "mission" not in doc:
        raise ValueError(f"{name}: missing key 'mission'")
    m = _obj(doc["mission"], f"{name}: mission")
    home = None
    if isinstance(m.get("plannedHomePosition"), list) and len(m["plannedHomePosition"]) == 3:
        lat, lon, alt = _pair(m["plannedHomePosition"], f"{name}: plannedHomePosition", 3)
        home = (lat, lon, alt)
    mission = _mission_from_json(m, name)
    fence = _fence_from_json(_obj(doc["geoFence"], f"{name}: geoFence"), name) if "geoFence" in doc else Geofence()
    rally = _rally_from_json(_obj(doc["rallyPoints"], f"{name}: rallyPoints"), name) if "rallyPoints" in doc else ()
    return Plan(mission, fence, rally, home)


def load_plan(path: str | PathLike) -> Plan:
    """Read a QGC .plan file (see parse_plan); ValueError naming the file on any problem."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"{p}: plan file not found")
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{p}: not a text file ({exc})") from None
    return parse_plan(text, str(p))


def load_plan_or_wpl(path: str | PathLike) -> tuple[Mission, Geofence, tuple[RallyPoint, ...]]:
    """(mission, geofence, rally points) of a QGC .plan file or a QGC WPL 110 file.

    Chosen by content, not name: a file whose first non-blank character is ``{`` is a plan; a WPL
    file has no fence and no rally points. ValueError naming the file (and line or item) on any problem.
    """
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"{p}: mission file not found")
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{p}: not a text file ({exc})") from None
    except OSError as exc:
        raise ValueError(f"{p}: cannot read mission file: {exc.strerror or exc}") from None
    return parse_plan_or_wpl(text, str(p))


def parse_plan_or_wpl(text: str, name: str = "<string>") -> tuple[Mission, Geofence, tuple[RallyPoint, ...]]:
    """(mission, geofence, rally points) of the text of a .plan or a WPL 110 file (see load_plan_or_wpl).

    For callers that carry a file's contents rather than its path (e.g. a campaign run on another machine).
    """
    if text.lstrip().startswith("{"):
        plan = parse_plan(text, name)
        return plan.mission, plan.fence, plan.rally
    return parse_wpl(text, name), Geofence(), ()


# --------------------------------------------------------------------------- writing


def _item_json(item: MissionItem) -> dict:
    msg = to_float_message(item, 0, 0)
    p1 = float(item.param1)
    jump_id = item.seq + 1  # QGC numbers items from 1: its planned home is item 0
    if item.command == CMD_DO_JUMP:
        p1 = p1 + 1.0
    d: dict[str, Any] = {}
    positional = item.x != INT32_MAX or item.y != INT32_MAX
    if item.frame in _ALT_MODE and positional:
        d["AMSLAltAboveTerrain"] = None
        d["Altitude"] = _short32(item.z)
        d["AltitudeMode"] = _ALT_MODE[item.frame]
    d.update({
        "autoContinue": bool(item.autocontinue),
        "command": int(item.command),
        "doJumpId": jump_id,
        "frame": int(item.frame),
        "params": [_short32(p1), _short32(item.param2), _short32(item.param3), _short32(item.param4),
                   _coord(float(msg.x)), _coord(float(msg.y)), _short32(item.z)],
        "type": "SimpleItem",
    })
    return d


def plan_to_json(plan: Plan) -> dict:
    """The plan as the JSON object QGroundControl writes (and loads)."""
    home = plan.planned_home or (DEFAULT_HOME.lat, DEFAULT_HOME.lon, DEFAULT_HOME.alt)
    fence: dict[str, Any] = {
        "circles": [{"circle": {"center": list(c.center), "radius": c.radius}, "inclusion": c.inclusion, "version": 1}
                    for c in plan.fence.circles],
        "polygons": [{"inclusion": p.inclusion, "polygon": [list(v) for v in p.vertices], "version": 1}
                     for p in plan.fence.polygons],
        "version": 2,
    }
    if plan.fence.breach_return is not None:
        fence["breachReturn"] = list(plan.fence.breach_return)
    relative = all(r.frame == _FRAME_GLOBAL_RELATIVE_ALT for r in plan.rally)
    if relative:
        rally: dict[str, Any] = {"points": [[r.lat, r.lon, r.alt] for r in plan.rally], "version": 2}
    else:  # another altitude frame needs version 3, which says the frame of each point
        rally = {"points": [{"coordinate": [r.lat, r.lon, r.alt], "frame": r.frame} for r in plan.rally], "version": 3}
    return {
        "fileType": "Plan",
        "geoFence": fence,
        "groundStation": "QGroundControl",
        "mission": {
            "cruiseSpeed": 15,
            "firmwareType": _AUTOPILOT_PX4,
            "globalPlanAltitudeMode": 0,  # AltitudeModeMixed: each item keeps its own frame
            "hoverSpeed": 5,
            "items": [_item_json(it) for it in plan.mission.items],
            "plannedHomePosition": list(home),
            "vehicleType": _MAV_TYPE_QUADROTOR,
            "version": 2,
        },
        "rallyPoints": rally,
        "version": 1,
    }


def format_plan(plan: Plan) -> str:
    """The plan as .plan JSON text (indented like QGC's files)."""
    return json.dumps(plan_to_json(plan), indent=4, allow_nan=False) + "\n"


def save_plan(plan: Plan, path: str | PathLike) -> None:
    """Write a .plan file (load_plan reads back the same mission, fence and rally points)."""
    Path(path).write_text(format_plan(plan), encoding="utf-8")


def save_plan_or_wpl(path: str | PathLike, mission: Mission, fence: Geofence = Geofence(),
                     rally: Sequence[RallyPoint] = (), home: tuple[float, float, float] | None = None) -> str:
    """Write a .plan (name ends in .plan) or a QGC WPL 110 file (any other name); returns the format written.

    ValueError when a WPL file would lose a fence or rally points (WPL holds a mission only).
    """
    p = Path(path)
    if p.suffix.lower() == PLAN_SUFFIX:
        save_plan(Plan(mission, fence, tuple(rally), home), p)
        return "plan"
    if len(fence) or rally:
        raise ValueError(f"{p}: a WPL file holds only the mission; the vehicle also has "
                         f"{len(fence)} fence shapes and {len(rally)} rally points: save to a .plan file")
    save_wpl(mission, p)
    return "wpl"


# --------------------------------------------------------------------------- MAVLink lists


def _global_item(seq: int, command: int, frame: int, lat: float, lon: float, z: float,
                 p1: float = 0.0, p2: float = 0.0, mission_type: int = MISSION_TYPE_FENCE) -> MissionItem:
    return MissionItem(seq=seq, frame=frame, command=command, current=0, autocontinue=1, param1=p1, param2=p2,
                       param3=0.0, param4=0.0, x=int(round(lat * 1e7)), y=int(round(lon * 1e7)), z=z,
                       mission_type=mission_type)


def fence_items(fence: Geofence) -> tuple[MissionItem, ...]:
    """The fence as mission_type FENCE items: one per polygon vertex (param1 = vertex count), one per circle
    (param1 = radius m), and the breach return point; frame GLOBAL as QGC's GeoFenceManager sends them."""
    items: list[MissionItem] = []
    for group, poly in enumerate(fence.polygons):
        cmd = CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION if poly.inclusion else CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
        for lat, lon in poly.vertices:
            # param2 is the inclusion group; every inclusion polygon in its own group, as QGC does
            items.append(_global_item(len(items), cmd, _FRAME_GLOBAL, lat, lon, 0.0, float(len(poly.vertices)),
                                      float(group) if poly.inclusion else 0.0))
    for circle in fence.circles:
        cmd = CMD_NAV_FENCE_CIRCLE_INCLUSION if circle.inclusion else CMD_NAV_FENCE_CIRCLE_EXCLUSION
        items.append(_global_item(len(items), cmd, _FRAME_GLOBAL, *circle.center, 0.0, circle.radius))
    if fence.breach_return is not None:
        lat, lon, alt = fence.breach_return
        items.append(_global_item(len(items), CMD_NAV_FENCE_RETURN_POINT, _FRAME_GLOBAL_RELATIVE_ALT, lat, lon, alt))
    return tuple(items)


def fence_from_items(items: Iterable[MissionItem]) -> Geofence:
    """Inverse of fence_items (a vehicle's FENCE list); ValueError on a malformed list."""
    items = tuple(items)
    polygons, circles, ret = [], [], None
    i = 0
    while i < len(items):
        it = items[i]
        lat, lon = it.x / 1e7, it.y / 1e7
        if it.command in (CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION):
            n = int(it.param1)
            group = items[i:i + n]
            if n < 3 or len(group) < n or any(g.command != it.command for g in group):
                raise ValueError(f"fence item {i}: polygon of {it.param1:g} vertices is incomplete")
            polygons.append(FencePolygon(tuple((g.x / 1e7, g.y / 1e7) for g in group),
                                         it.command == CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION))
            i += n
            continue
        if it.command in (CMD_NAV_FENCE_CIRCLE_INCLUSION, CMD_NAV_FENCE_CIRCLE_EXCLUSION):
            circles.append(FenceCircle((lat, lon), it.param1, it.command == CMD_NAV_FENCE_CIRCLE_INCLUSION))
        elif it.command == CMD_NAV_FENCE_RETURN_POINT:
            ret = (lat, lon, float(it.z))
        else:
            raise ValueError(f"fence item {i}: command {it.command} is not a fence command")
        i += 1
    return Geofence(tuple(polygons), tuple(circles), ret)


def rally_items(rally: Sequence[RallyPoint]) -> tuple[MissionItem, ...]:
    """The rally points as mission_type RALLY items (MAV_CMD_NAV_RALLY_POINT in the point's frame)."""
    return tuple(_global_item(i, CMD_NAV_RALLY_POINT, r.frame, r.lat, r.lon, r.alt, mission_type=MISSION_TYPE_RALLY)
                 for i, r in enumerate(rally))


def rally_from_items(items: Iterable[MissionItem]) -> tuple[RallyPoint, ...]:
    """Inverse of rally_items (a vehicle's RALLY list); ValueError on a non-rally item."""
    out = []
    for i, it in enumerate(items):
        if it.command != CMD_NAV_RALLY_POINT:
            raise ValueError(f"rally item {i}: command {it.command} is not MAV_CMD_NAV_RALLY_POINT")
        frame = {5: 0, 6: 3, 11: 10}.get(it.frame, it.frame)
        out.append(RallyPoint(it.x / 1e7, it.y / 1e7, float(it.z), frame))
    return tuple(out)
