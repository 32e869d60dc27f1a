"""Mission items and missions: validation, target positions, QGC WPL 110 files.

Pure data and computation (file helpers aside): no sockets, no clocks.

A :class:`MissionItem` mirrors MAVLink's MISSION_ITEM_INT. For the global frames x and y
are latitude and longitude in degE7; for the local frames they are metres * 1e4; for
MAV_FRAME_MISSION (2) they are raw integers. QGroundControl and MAVProxy send frames 0 and 3
inside MISSION_ITEM_INT with scaled coordinates, so those count as scaled too
(docs/ground-stations.md 1.3, 3.1, 4.5). A float MISSION_ITEM is converted on
receipt. INT32_MAX in x or y stands for "not given" (NaN in a float message), as common.xml
allows.

Parameters and z are stored at float32 precision, the precision they have on the wire, so an
item read from a file equals the same item after an upload and a download.
"""

from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path
from typing import Any, Iterable

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from quadcore.frames import GeoOrigin

INT32_MAX = 2**31 - 1
"""x / y value meaning "not given" (common.xml: NaN or INT32_MAX mark optional values)."""
INT32_MIN = -(2**31)
"""x / y value a float coordinate that does not fit int32 is mapped to; always invalid."""

# MAV_FRAME groups
FRAME_GLOBAL = mavlink.MAV_FRAME_GLOBAL  # 0, AMSL
FRAME_LOCAL_NED = mavlink.MAV_FRAME_LOCAL_NED  # 1
FRAME_MISSION = mavlink.MAV_FRAME_MISSION  # 2
FRAME_GLOBAL_RELATIVE_ALT = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT  # 3
FRAME_GLOBAL_INT = mavlink.MAV_FRAME_GLOBAL_INT  # 5
FRAME_GLOBAL_RELATIVE_ALT_INT = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT  # 6

SUPPORTED_FRAMES = frozenset({0, 1, 2, 3, 5, 6})
_AMSL_FRAMES = frozenset({0, 5})
_RELATIVE_FRAMES = frozenset({3, 6})
_GLOBAL_FRAMES = _AMSL_FRAMES | _RELATIVE_FRAMES
# Scaling of x / y between the float message and the integer representation, for every frame
# that may arrive (also the unsupported ones, so that they can be decoded and then rejected).
_DEGE7_FRAMES = _GLOBAL_FRAMES | {mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT}
_METRE_E4_FRAMES = frozenset({1, 4, 7, 8, 9, 12, 20, 21})

# MAV_CMD
CMD_NAV_WAYPOINT = mavlink.MAV_CMD_NAV_WAYPOINT  # 16
CMD_NAV_LOITER_UNLIM = mavlink.MAV_CMD_NAV_LOITER_UNLIM  # 17
CMD_NAV_LOITER_TIME = mavlink.MAV_CMD_NAV_LOITER_TIME  # 19
CMD_NAV_RETURN_TO_LAUNCH = mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH  # 20
CMD_NAV_LAND = mavlink.MAV_CMD_NAV_LAND  # 21
CMD_NAV_TAKEOFF = mavlink.MAV_CMD_NAV_TAKEOFF  # 22
CMD_DO_JUMP = mavlink.MAV_CMD_DO_JUMP  # 177
CMD_DO_CHANGE_SPEED = mavlink.MAV_CMD_DO_CHANGE_SPEED  # 178
CMD_DO_LAND_START = mavlink.MAV_CMD_DO_LAND_START  # 189: a marker where the landing sequence begins

POSITIONAL_COMMANDS = frozenset(
    {CMD_NAV_WAYPOINT, CMD_NAV_LOITER_UNLIM, CMD_NAV_LOITER_TIME, CMD_NAV_LAND, CMD_NAV_TAKEOFF}
)
SUPPORTED_COMMANDS = POSITIONAL_COMMANDS | {CMD_NAV_RETURN_TO_LAUNCH, CMD_DO_JUMP, CMD_DO_CHANGE_SPEED, CMD_DO_LAND_START}
_HERE_COMMANDS = frozenset({CMD_NAV_TAKEOFF, CMD_NAV_LAND})  # lat/lon NaN or 0 = current position

# MAV_MISSION_RESULT
ACCEPTED = mavlink.MAV_MISSION_ACCEPTED
_INVALID_PARAM = (
    mavlink.MAV_MISSION_INVALID_PARAM1,
    mavlink.MAV_MISSION_INVALID_PARAM2,
    mavlink.MAV_MISSION_INVALID_PARAM3,
    mavlink.MAV_MISSION_INVALID_PARAM4,
)

WPL_HEADER = "QGC WPL 110"

_F32_MAX = float(np.finfo(np.float32).max)
_ITEM_STRUCT = struct.Struct("<HBHBBffffiifB")


def _f32(value: Any, name: str) -> float:
    """value rounded to float32 (NaN and infinities kept); ValueError if it does not fit."""
    v = float(value)
    if math.isnan(v):
        return math.nan
    if math.isinf(v):
        return v
    if abs(v) > _F32_MAX:
        raise ValueError(f"{name} = {v!r} does not fit a float32 MAVLink field")
    return float(np.float32(v))


def _check_int(value: Any, name: str, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    v = int(value)
    if not lo <= v <= hi:
        raise ValueError(f"{name} = {v} outside [{lo}, {hi}]")
    return v


_UINT_FIELDS = (("seq", 0xFFFF), ("frame", 0xFF), ("command", 0xFFFF), ("current", 0xFF),
                ("autocontinue", 0xFF), ("mission_type", 0xFF))


@dataclass(frozen=True)
class MissionItem:
    """One mission item, field for field MISSION_ITEM_INT (see the module docstring for x/y)."""

    seq: int
    """Position in the mission, from 0 (no home item: seq 0 is the first real item)."""
    frame: int
    """MAV_FRAME of x, y, z."""
    command: int
    """MAV_CMD."""
    current: int
    """1 for the current item (on upload QGC and MAVSDK mark seq 0)."""
    autocontinue: int
    """1 to continue with the next item when this one completes."""
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    """Latitude degE7 (global frames), metres * 1e4 (local frames) or raw param5."""
    y: int
    """Longitude degE7 (global frames), metres * 1e4 (local frames) or raw param6."""
    z: float
    """Altitude m (AMSL for frames 0/5, above home for 3/6), down m for frame 1, else param7."""
    mission_type: int = 0
    """MAV_MISSION_TYPE (0 = mission)."""

    def __post_init__(self) -> None:
        for name, hi in _UINT_FIELDS:
            object.__setattr__(self, name, _check_int(getattr(self, name), name, 0, hi))
        for name in ("x", "y"):
            object.__setattr__(self, name, _check_int(getattr(self, name), name, INT32_MIN, INT32_MAX))
        for name in ("param1", "param2", "param3", "param4", "z"):
            object.__setattr__(self, name, _f32(getattr(self, name), name))

    @property
    def params(self) -> tuple[float, float, float, float]:
        """(param1, param2, param3, param4)."""
        return (self.param1, self.param2, self.param3, self.param4)

    def replace(self, **changes: Any) -> "MissionItem":
        """A copy with some fields changed."""
        values = {name: getattr(self, name) for name in self.__dataclass_fields__}
        values.update(changes)
        return MissionItem(**values)

    def canonical_bytes(self) -> bytes:
        """The item packed field by field (NaN in one bit pattern): the input of Mission.opaque_id."""
        floats = [math.nan if math.isnan(v) else v for v in (*self.params, self.z)]
        return _ITEM_STRUCT.pack(
            self.seq, self.frame, self.command, self.current, self.autocontinue,
            floats[0], floats[1], floats[2], floats[3], self.x, self.y, floats[4], self.mission_type,
        )


def _opaque_id(items: tuple[MissionItem, ...]) -> int:
    crc = zlib.crc32(b"quadsim-mission-1" + struct.pack("<H", len(items) & 0xFFFF))
    for item in items:
        crc = zlib.crc32(item.canonical_bytes(), crc)
    return crc or 1  # 0 means "no id" on the wire (MISSION_ACK.opaque_id)


@dataclass(frozen=True)
class Mission:
    """An ordered, immutable list of mission items and its identifier."""

    items: tuple[MissionItem, ...] = ()
    """The items; items[i].seq is expected to be i (see validate_mission)."""
    opaque_id: int = field(init=False)
    """CRC32 of the items' canonical bytes, never 0 (MISSION_ACK / MISSION_COUNT.opaque_id,
    MISSION_CURRENT.mission_id)."""

    def __post_init__(self) -> None:
        items = tuple(self.items)
        for item in items:
            if not isinstance(item, MissionItem):
                raise TypeError(f"Mission items must be MissionItem, got {type(item).__name__}")
        object.__setattr__(self, "items", items)
        object.__setattr__(self, "opaque_id", _opaque_id(items))

    def __len__(self) -> int:
        return len(self.items)


# ---------------------------------------------------------------- MAVLink messages <-> items


def _coord_to_int(value: float, frame: int) -> int:
    """A float MISSION_ITEM x/y in the integer representation of its frame."""
    if math.isnan(value):
        return INT32_MAX
    if frame in _DEGE7_FRAMES:
        scaled = value * 1e7
    elif frame in _METRE_E4_FRAMES:
        scaled = value * 1e4
    else:
        scaled = value
    if not math.isfinite(scaled) or not INT32_MIN < round(scaled) < INT32_MAX:
        return INT32_MIN  # does not fit: kept as an always-invalid coordinate
    return int(round(scaled))


def _coord_to_float(value: int, frame: int) -> float:
    """An integer x/y as the float MISSION_ITEM carries it."""
    if value == INT32_MAX:
        return math.nan
    if frame in _DEGE7_FRAMES:
        return value / 1e7
    if frame in _METRE_E4_FRAMES:
        return value / 1e4
    return float(value)


def item_from_int_message(msg: Any) -> MissionItem:
    """MissionItem from a MISSION_ITEM_INT (fields taken as they are)."""
    return MissionItem(
        seq=msg.seq, frame=msg.frame, command=msg.command, current=msg.current,
        autocontinue=msg.autocontinue, param1=msg.param1, param2=msg.param2, param3=msg.param3,
        param4=msg.param4, x=msg.x, y=msg.y, z=msg.z, mission_type=getattr(msg, "mission_type", 0),
    )


def item_from_float_message(msg: Any) -> MissionItem:
    """MissionItem from a float MISSION_ITEM (x/y scaled for the frame; NaN -> INT32_MAX)."""
    return MissionItem(
        seq=msg.seq, frame=msg.frame, command=msg.command, current=msg.current,
        autocontinue=msg.autocontinue, param1=msg.param1, param2=msg.param2, param3=msg.param3,
        param4=msg.param4, x=_coord_to_int(float(msg.x), msg.frame), y=_coord_to_int(float(msg.y), msg.frame),
        z=msg.z, mission_type=getattr(msg, "mission_type", 0),
    )


def item_from_message(msg: Any) -> MissionItem:
    """MissionItem from a MISSION_ITEM_INT or a MISSION_ITEM."""
    kind = msg.get_type()
    if kind == "MISSION_ITEM_INT":
        return item_from_int_message(msg)
    if kind == "MISSION_ITEM":
        return item_from_float_message(msg)
    raise ValueError(f"not a mission item message: {kind}")


def to_int_message(item: MissionItem, target_sys: int, target_comp: int) -> mavlink.MAVLink_mission_item_int_message:
    """The item as MISSION_ITEM_INT addressed to (target_sys, target_comp)."""
    return mavlink.MAVLink_mission_item_int_message(
        target_sys, target_comp, item.seq, item.frame, item.command, item.current, item.autocontinue,
        item.param1, item.param2, item.param3, item.param4, item.x, item.y, item.z, item.mission_type,
    )


def to_float_message(item: MissionItem, target_sys: int, target_comp: int) -> mavlink.MAVLink_mission_item_message:
    """The item as the legacy float MISSION_ITEM (latitude/longitude in degrees, metres locally)."""
    return mavlink.MAVLink_mission_item_message(
        target_sys, target_comp, item.seq, item.frame, item.command, item.current, item.autocontinue,
        item.param1, item.param2, item.param3, item.param4,
        _coord_to_float(item.x, item.frame), _coord_to_float(item.y, item.frame), item.z, item.mission_type,
    )


# ---------------------------------------------------------------- validation


def _unset(v: int) -> bool:
    return v == INT32_MAX


def _means_here(item: MissionItem) -> bool:
    """TAKEOFF / LAND with no horizontal position: fly from / land at the current position."""
    if item.command not in _HERE_COMMANDS:
        return False
    if _unset(item.x) and _unset(item.y):
        return True
    return item.frame in _GLOBAL_FRAMES and item.x == 0 and item.y == 0


ALTITUDE_LIMIT = 10_000.0
"""Largest |altitude| (m, in the item's frame) accepted: beyond it a number is a mistake, not a flight."""


def _check_position(item: MissionItem) -> tuple[int, str]:
    if _means_here(item):
        return ACCEPTED, ""
    if item.frame in _GLOBAL_FRAMES:
        if _unset(item.x) or item.x == INT32_MIN or abs(item.x) > 90 * 10**7:
            lat = _coord_to_float(item.x, item.frame)
            return mavlink.MAV_MISSION_INVALID_PARAM5_X, f"latitude {lat} not in [-90, 90]"
        if _unset(item.y) or item.y == INT32_MIN or abs(item.y) > 180 * 10**7:
            lon = _coord_to_float(item.y, item.frame)
            return mavlink.MAV_MISSION_INVALID_PARAM6_Y, f"longitude {lon} not in [-180, 180]"
    else:  # local NED
        if _unset(item.x) or item.x == INT32_MIN:
            return mavlink.MAV_MISSION_INVALID_PARAM5_X, "x position missing or out of range"
        if _unset(item.y) or item.y == INT32_MIN:
            return mavlink.MAV_MISSION_INVALID_PARAM6_Y, "y position missing or out of range"
    return ACCEPTED, ""


def _is_whole(v: float) -> bool:
    return math.isfinite(v) and float(v).is_integer()


def check_item(item: MissionItem) -> tuple[int, str]:
    """(MAV_MISSION_RESULT, reason) for one item on its own; (0, "") when it is acceptable.

    The checks follow common.xml's parameter meanings for the supported commands; NaN marks a
    default where common.xml allows it (hold time, acceptance radius, yaw).
    """
    if item.frame not in SUPPORTED_FRAMES:
        return mavlink.MAV_MISSION_UNSUPPORTED_FRAME, f"frame {item.frame} not supported"
    if item.command not in SUPPORTED_COMMANDS:
        return mavlink.MAV_MISSION_UNSUPPORTED, f"command {item.command} not supported"
    for i, v in enumerate(item.params):
        if math.isinf(v):
            return _INVALID_PARAM[i], f"param{i + 1} is infinite"
    if math.isinf(item.z):
        return mavlink.MAV_MISSION_INVALID_PARAM7, "param7 / altitude is infinite"

    cmd, p1, p2 = item.command, item.param1, item.param2
    if cmd in POSITIONAL_COMMANDS:
        if item.frame == FRAME_MISSION:
            return mavlink.MAV_MISSION_UNSUPPORTED_FRAME, "MAV_FRAME_MISSION has no position"
        if cmd == CMD_NAV_WAYPOINT:
            if p1 < 0:
                return mavlink.MAV_MISSION_INVALID_PARAM1, f"hold time {p1} s is negative"
            if p2 < 0:
                return mavlink.MAV_MISSION_INVALID_PARAM2, f"acceptance radius {p2} m is negative"
        elif cmd == CMD_NAV_LOITER_TIME:
            if not (math.isfinite(p1) and p1 >= 0):
                return mavlink.MAV_MISSION_INVALID_PARAM1, f"loiter time {p1} s must be >= 0"
        # NAV_TAKEOFF param1 (minimum pitch) is ignored: QGC fills 15 deg (qgroundcontrol#9443)
        result = _check_position(item)
        if result[0] != ACCEPTED:
            return result
        if cmd != CMD_NAV_LAND:  # LAND descends to touchdown; its altitude is not used
            if math.isnan(item.z):
                return mavlink.MAV_MISSION_INVALID_PARAM7, "altitude is NaN"
            if not -ALTITUDE_LIMIT <= item.z <= ALTITUDE_LIMIT:
                return mavlink.MAV_MISSION_INVALID_PARAM7, f"altitude {item.z} m is out of range (+-{ALTITUDE_LIMIT:g} m)"
            if cmd == CMD_NAV_TAKEOFF:
                climbs = item.z > 0 if item.frame in _RELATIVE_FRAMES else (
                    item.z < 0 if item.frame == FRAME_LOCAL_NED else True)
                if not climbs:
                    return mavlink.MAV_MISSION_INVALID_PARAM7, f"takeoff altitude {item.z} is not above home"
    elif cmd == CMD_DO_CHANGE_SPEED:
        if p1 not in (0.0, 1.0, 2.0, 3.0):
            return mavlink.MAV_MISSION_INVALID_PARAM1, f"speed type {p1} not in 0..3"
        if not (math.isfinite(p2) and (p2 >= 0 or p2 in (-1.0, -2.0))):
            return mavlink.MAV_MISSION_INVALID_PARAM2, f"speed {p2} m/s (want >= 0, -1 no change, -2 default)"
    elif cmd == CMD_DO_JUMP:
        if not (_is_whole(p1) and p1 >= 0):
            return mavlink.MAV_MISSION_INVALID_PARAM1, f"jump target {p1} is not a sequence number"
        if p1 == item.seq:
            return mavlink.MAV_MISSION_INVALID_PARAM1, "DO_JUMP jumps to itself"
        if not (_is_whole(p2) and p2 >= -1):
            return mavlink.MAV_MISSION_INVALID_PARAM2, f"repeat count {p2} (want an integer >= -1)"
    return ACCEPTED, ""


def validate_item(item: MissionItem) -> int:
    """MAV_MISSION_RESULT of one item on its own: 0 (MAV_MISSION_ACCEPTED) or the error code."""
    return check_item(item)[0]


def check_mission(items: Iterable[MissionItem]) -> tuple[int, int, str]:
    """(MAV_MISSION_RESULT, seq of the first bad item or -1, reason) for a whole mission.

    Adds to check_item what needs the whole list: seq numbering and DO_JUMP targets.
    """
    items = tuple(items)
    for i, item in enumerate(items):
        if item.seq != i:
            return mavlink.MAV_MISSION_INVALID_SEQUENCE, i, f"item {i} has seq {item.seq}"
        code, reason = check_item(item)
        if code != ACCEPTED:
            return code, i, reason
        if item.command == CMD_DO_JUMP and item.param1 >= len(items):
            reason = f"DO_JUMP to {int(item.param1)}, mission has {len(items)} items"
            return mavlink.MAV_MISSION_INVALID_PARAM1, i, reason
    loop = _jump_loop(items)
    if loop >= 0:
        return mavlink.MAV_MISSION_INVALID_PARAM1, loop, f"DO_JUMP {loop} starts a loop with no navigation item in it"
    return ACCEPTED, -1, ""


def _jump_loop(items: tuple[MissionItem, ...]) -> int:
    """The seq of a DO_JUMP that can come back to itself through DO items only, else -1.

    Such a loop would run forever without the vehicle moving; with a navigation item in it, it is a
    patrol (a DO_JUMP with repeat -1 is one).
    """
    for start, item in enumerate(items):
        if item.command != CMD_DO_JUMP:
            continue
        seen, seq = set(), int(item.param1)
        while 0 <= seq < len(items) and items[seq].command not in POSITIONAL_COMMANDS and seq not in seen:
            seen.add(seq)
            if seq == start:
                return start
            nxt = items[seq]
            seq = int(nxt.param1) if nxt.command == CMD_DO_JUMP else seq + 1
    return -1


def validate_mission(mission: Mission | Iterable[MissionItem]) -> int:
    """MAV_MISSION_RESULT of a whole mission (0 = acceptable)."""
    items = mission.items if isinstance(mission, Mission) else mission
    return check_mission(items)[0]


def result_name(code: int) -> str:
    """'MAV_MISSION_INVALID_PARAM5_X' for 10, and so on."""
    entry = mavlink.enums["MAV_MISSION_RESULT"].get(code)
    return entry.name if entry is not None else f"MAV_MISSION_RESULT({code})"


# ---------------------------------------------------------------- positions


def item_position_ned(item: MissionItem, home: GeoOrigin) -> np.ndarray | None:
    """Target position (m, NED about home) of a positional item; None for DO_* and RTL.

    A coordinate the item leaves to the vehicle is NaN: north and east of a TAKEOFF / LAND
    without latitude and longitude ("here"), down of a LAND without altitude (it descends to
    touchdown anyway). Frames 3/6 altitudes are above home (alt AMSL = home.alt + z), 0/5 AMSL,
    frame 1 is NED metres.
    """
    if item.command not in POSITIONAL_COMMANDS:
        return None
    here = _means_here(item)
    if item.frame in _GLOBAL_FRAMES:
        alt = home.alt + item.z if item.frame in _RELATIVE_FRAMES else item.z
        if here:
            return np.array([math.nan, math.nan, home.alt - alt])
        if math.isnan(alt):  # LAND without altitude
            pos = home.to_ned(item.x / 1e7, item.y / 1e7, home.alt)
            pos[2] = math.nan
            return pos
        return home.to_ned(item.x / 1e7, item.y / 1e7, alt)
    if item.frame == FRAME_LOCAL_NED:
        if here:
            return np.array([math.nan, math.nan, item.z])
        return np.array([item.x / 1e4, item.y / 1e4, item.z])
    raise ValueError(f"item {item.seq}: frame {item.frame} has no position")


# ---------------------------------------------------------------- persistence (JSON-safe)


def _json_float(v: float) -> float | str | None:
    if math.isnan(v):
        return None
    if math.isinf(v):
        return "inf" if v > 0 else "-inf"
    return v


def _from_json_float(v: Any) -> float:
    if v is None:
        return math.nan
    if v in ("inf", "-inf"):
        return float(v)
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError(f"expected a number, got {v!r}")
    return float(v)


_JSON_FIELDS = ("seq", "frame", "command", "current", "autocontinue", "param1", "param2", "param3",
                "param4", "x", "y", "z", "mission_type")
_JSON_FLOATS = frozenset({"param1", "param2", "param3", "param4", "z"})


def mission_to_json(mission: Mission) -> dict:
    """The mission as plain JSON values (NaN as null), for the state folder."""
    rows = []
    for item in mission.items:
        rows.append([_json_float(getattr(item, f)) if f in _JSON_FLOATS else getattr(item, f) for f in _JSON_FIELDS])
    return {"format": "quadsim-mission", "version": 1, "fields": list(_JSON_FIELDS), "items": rows}


def mission_from_json(obj: Any) -> Mission:
    """Inverse of mission_to_json; ValueError on anything malformed."""
    if not isinstance(obj, dict) or obj.get("format") != "quadsim-mission" or obj.get("version") != 1:
        raise ValueError("not a quadsim-mission version 1 object")
    if obj.get("fields") != list(_JSON_FIELDS) or not isinstance(obj.get("items"), list):
        raise ValueError("mission object has unexpected fields")
    items = []
    for n, row in enumerate(obj["items"]):
        if not isinstance(row, list) or len(row) != len(_JSON_FIELDS):
            raise ValueError(f"mission item {n}: expected {len(_JSON_FIELDS)} values")
        values = {f: (_from_json_float(v) if f in _JSON_FLOATS else v) for f, v in zip(_JSON_FIELDS, row)}
        try:
            items.append(MissionItem(**values))
        except (TypeError, ValueError) as exc:
            raise ValueError(f"mission item {n}: {exc}") from exc
    return Mission(tuple(items))


# ---------------------------------------------------------------- QGC WPL 110


def _fmt32(v: float) -> str:
    """Shortest text that reads back as the same float32 ('nan', 'inf' included)."""
    if math.isnan(v):
        return "nan"
    if math.isinf(v):
        return "inf" if v > 0 else "-inf"
    text = np.format_float_positional(np.float32(v), unique=True, trim="-")
    return text


def _fmt_coord(value: int, frame: int) -> str:
    if value == INT32_MAX:
        return "nan"
    if frame in _DEGE7_FRAMES:
        # 0.3e-7 deg (3 mm) away from zero: MAVProxy uploads int(lat * 1e7), which truncates, and
        # would otherwise turn -35.3632610 into -353632609; rounding readers get the same integer.
        return f"{(value + math.copysign(0.3, value)) / 1e7:.8f}" if value else "0"
    if frame in _METRE_E4_FRAMES:
        return f"{value / 1e4:.4f}"
    return str(value)


def format_wpl(mission: Mission) -> str:
    """The mission as QGC WPL 110 text (tab-separated, one item a line, no home row)."""
    lines = [WPL_HEADER]
    for it in mission.items:
        fields = [
            str(it.seq), str(it.current), str(it.frame), str(it.command),
            _fmt32(it.param1), _fmt32(it.param2), _fmt32(it.param3), _fmt32(it.param4),
            _fmt_coord(it.x, it.frame), _fmt_coord(it.y, it.frame), _fmt32(it.z), str(it.autocontinue),
        ]
        lines.append("\t".join(fields))
    return "\n".join(lines) + "\n"


def _parse_int(text: str, name: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise ValueError(f"{name} must be an integer, got {text!r}") from None


def _parse_float(text: str, name: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise ValueError(f"{name} must be a number, got {text!r}") from None


def parse_wpl(text: str, name: str = "<string>", validate: bool = True) -> Mission:
    """Parse QGC WPL 110 text. Errors are ValueError("name:line: what").

    Lines: seq current frame command p1 p2 p3 p4 x(lat) y(lon) z autocontinue, separated by tabs
    or spaces, like pymavlink's mavwp; '#' lines and blank lines are skipped. As mavwp does, a
    seq-0 item with command 0 (Mission Planner's home row) becomes a NAV_WAYPOINT. With validate,
    the mission must also pass check_mission (an error names the item's line).
    """
    lines = text.splitlines()
    if not lines or lines[0].strip() != WPL_HEADER:
        got = lines[0].strip() if lines else ""
        raise ValueError(f"{name}:1: expected the header {WPL_HEADER!r}, got {got!r}")
    items: list[MissionItem] = []
    line_of: list[int] = []
    for lineno, raw in enumerate(lines[1:], start=2):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        where = f"{name}:{lineno}"
        if len(parts) != 12:
            raise ValueError(f"{where}: expected 12 values, got {len(parts)}")
        try:
            seq = _parse_int(parts[0], "seq")
            current = _parse_int(parts[1], "current")
            frame = _parse_int(parts[2], "frame")
            command = _parse_int(parts[3], "command")
            p = [_parse_float(parts[4 + i], f"param{i + 1}") for i in range(4)]
            x = _parse_float(parts[8], "x / latitude")
            y = _parse_float(parts[9], "y / longitude")
            z = _parse_float(parts[10], "z / altitude")
            autocontinue = _parse_int(parts[11], "autocontinue")
            if seq != len(items):
                raise ValueError(f"seq {seq}, expected {len(items)} (items are numbered from 0)")
            if seq == 0 and command == 0:
                command = CMD_NAV_WAYPOINT
            item = MissionItem(
                seq=seq, frame=frame, command=command, current=current, autocontinue=autocontinue,
                param1=p[0], param2=p[1], param3=p[2], param4=p[3],
                x=_coord_to_int(x, frame), y=_coord_to_int(y, frame), z=z,
            )
        except ValueError as exc:
            raise ValueError(f"{where}: {exc}") from None
        items.append(item)
        line_of.append(lineno)
    if validate:
        code, bad, reason = check_mission(items)
        if code != ACCEPTED:
            raise ValueError(f"{name}:{line_of[bad]}: item {bad}: {result_name(code)}: {reason}")
    return Mission(tuple(items))


def load_wpl(path: str | PathLike, validate: bool = True) -> Mission:
    """Read a QGC WPL 110 file (see parse_wpl); ValueError "file:line: ..." on bad content."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{p}: not a text file ({exc})") from None
    return parse_wpl(text, str(p), validate)


def save_wpl(mission: Mission, path: str | PathLike) -> None:
    """Write the mission as a QGC WPL 110 file (load_wpl reads back the same mission)."""
    Path(path).write_text(format_wpl(mission), encoding="utf-8")
