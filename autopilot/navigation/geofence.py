"""The geofence: the uploaded FENCE list, its local NED form, containment and breach prediction.

Two layers. ``Fence`` is what a ground station uploaded (mission_type FENCE, common.xml
MAV_CMD_NAV_FENCE_*), in latitude / longitude, validated by ``Fence.from_items``: it is what the
mission protocol stores and announces. ``LocalFence`` is that fence in the local NED frame about
home with the GF_MAX_HOR_DIST / GF_MAX_VER_DIST cylinder added (``Fence.localize(home, settings)``):
the navigator asks it ``contains``, ``breach_predicted`` and ``violations``.

Semantics follow PX4 (src/modules/navigator/geofence.cpp), the autopilot this vehicle presents
itself as: a position is inside when it is inside at least one inclusion zone (if there is any)
and inside no exclusion zone, within GF_MAX_HOR_DIST of home horizontally and at most
GF_MAX_VER_DIST above home (0 = that limit is off). The inclusion-group number of common.xml
(param2) is stored and sent back on download but, as in PX4, not used: QGroundControl puts each
polygon in a group of its own and MAVSDK puts every polygon in group 0, so the spec's "inside all
zones of a group" would make two disjoint MAVSDK polygons a fence nobody is inside. Zones have no
altitude limits (common.xml gives them none); the fence return point (MAV_CMD_NAV_FENCE_RETURN_POINT)
is kept and reported, PX4 does not fly to it either.

Breach prediction is PX4's GF_PREDICT (geofence_breach_avoidance.cpp): from the position and the
velocity, the point where the vehicle would come to rest if it braked now (``stopping_distance``)
is tested against the fence; where the straight path to it leaves the fence, the vehicle is told to
stop ``margin`` metres short of the boundary. PX4 brakes on a jerk-limited profile (MPC_JERK_AUTO);
this uses constant deceleration after a reaction time, d = v t_r + v^2 / (2 a), which is the same
profile with infinite jerk.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Iterable, Mapping, Sequence

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from autopilot.mission import MissionItem
from autopilot.navigation.items import (
    ACCEPTED,
    RELATIVE_FRAMES,
    ItemListError,
    check_altitude,
    check_global_position,
    check_sequence,
)
from autopilot.param_def import INT32, REAL32, ParamDef
from quadcore.frames import GeoOrigin

FENCE_TYPE = mavlink.MAV_MISSION_TYPE_FENCE
CMD_RETURN_POINT = mavlink.MAV_CMD_NAV_FENCE_RETURN_POINT  # 5000
CMD_POLYGON_INCLUSION = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION  # 5001
CMD_POLYGON_EXCLUSION = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION  # 5002
CMD_CIRCLE_INCLUSION = mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION  # 5003
CMD_CIRCLE_EXCLUSION = mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION  # 5004
FENCE_COMMANDS = frozenset({CMD_RETURN_POINT, CMD_POLYGON_INCLUSION, CMD_POLYGON_EXCLUSION,
                            CMD_CIRCLE_INCLUSION, CMD_CIRCLE_EXCLUSION})
_POLYGON_COMMANDS = frozenset({CMD_POLYGON_INCLUSION, CMD_POLYGON_EXCLUSION})
_CIRCLE_COMMANDS = frozenset({CMD_CIRCLE_INCLUSION, CMD_CIRCLE_EXCLUSION})

MAX_VERTICES = 128
"""Most vertices in one polygon (PX4's limit since PX4-Autopilot#18870); a bigger one is refused."""
_EARTH_RADIUS_M = 6_378_137.0  # WGS-84 equatorial radius, for the validation-only flat projection


# ---------------------------------------------------------------- parameters


class FenceAction(enum.IntEnum):
    """GF_ACTION: what the vehicle does on a geofence breach (PX4 geofence_params.yaml)."""

    NONE = 0
    WARNING = 1
    HOLD = 2
    RETURN = 3
    TERMINATE = 4
    LAND = 5


GEOFENCE_PARAMS: tuple[ParamDef, ...] = (
    ParamDef("GF_ACTION", 2, INT32, 0, 5, "",
             "Geofence violation action: 0 none, 1 warning, 2 hold, 3 return, 4 terminate, 5 land", "GF"),
    ParamDef("GF_MAX_HOR_DIST", 0.0, REAL32, 0.0, 10000.0, "m",
             "Max horizontal distance from home before a geofence breach (0 = off)", "GF"),
    ParamDef("GF_MAX_VER_DIST", 0.0, REAL32, 0.0, 10000.0, "m",
             "Max height above home before a geofence breach (0 = off)", "GF"),
    # PX4's default is 0 (experimental there, for fixed-wing flyaways); this multicopter stops
    # before the line by default, as the fence is meant to work here (issue 8, section 2).
    ParamDef("GF_PREDICT", 1, INT32, 0, 1, "",
             "Predict a breach from position and velocity and stop before the boundary (PX4 default 0)", "GF"),
)
"""PX4's geofence parameters (names, units, ranges; GF_PREDICT's default differs, see above)."""


def _default(name: str) -> float:
    return next(p.default for p in GEOFENCE_PARAMS if p.name == name)


@dataclass(frozen=True)
class GeofenceSettings:
    """The GF_* parameter values the navigator acts on."""

    action: FenceAction = FenceAction.HOLD
    """GF_ACTION: response to a breach."""
    max_hor_dist: float = 0.0
    """GF_MAX_HOR_DIST, m: largest horizontal distance from home; 0 = no limit."""
    max_ver_dist: float = 0.0
    """GF_MAX_VER_DIST, m: largest height above home; 0 = no limit."""
    predict: bool = True
    """GF_PREDICT: act when the stopping point would be outside, not only once outside."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "action", FenceAction(int(self.action)))
        for name in ("max_hor_dist", "max_ver_dist"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"GeofenceSettings.{name} must be a finite number >= 0 m, got {v!r}")
            object.__setattr__(self, name, v)

    @classmethod
    def from_store(cls, values: Mapping[str, float]) -> "GeofenceSettings":
        """From GF_* values by PX4 name (a missing name keeps its default), e.g. a ParamStore."""

        def g(name: str) -> float:
            try:
                return float(values[name])
            except KeyError:
                return _default(name)

        return cls(FenceAction(int(g("GF_ACTION"))), g("GF_MAX_HOR_DIST"), g("GF_MAX_VER_DIST"),
                   bool(int(g("GF_PREDICT"))))


# ---------------------------------------------------------------- the uploaded fence (geodetic)


@dataclass(frozen=True)
class FencePolygon:
    """A polygon zone: the vehicle stays inside (inclusion) or outside (exclusion)."""

    vertices: tuple[tuple[float, float], ...]
    """(latitude deg, longitude deg) of each vertex, in upload order; the last joins the first."""
    inclusion: bool
    """True for MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, False for _EXCLUSION."""
    group: int = 0
    """Inclusion group (param2); stored, not used (see the module docstring)."""


@dataclass(frozen=True)
class FenceCircle:
    """A circular zone."""

    center: tuple[float, float]
    """(latitude deg, longitude deg)."""
    radius: float
    """Radius, m (> 0)."""
    inclusion: bool
    """True for MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, False for _EXCLUSION."""
    group: int = 0
    """Inclusion group (param2); stored, not used."""


@dataclass(frozen=True)
class FenceReturnPoint:
    """MAV_CMD_NAV_FENCE_RETURN_POINT: where a breach recovery may fly to."""

    lat: float
    """Latitude, deg."""
    lon: float
    """Longitude, deg."""
    alt: float
    """Altitude, m: above home for frames 3/6, AMSL for frames 0/5."""
    relative: bool
    """True when ``alt`` is above home."""


@dataclass(frozen=True)
class Fence:
    """A validated geofence as uploaded: polygons, circles and an optional return point."""

    polygons: tuple[FencePolygon, ...] = ()
    circles: tuple[FenceCircle, ...] = ()
    return_point: FenceReturnPoint | None = None

    @property
    def is_empty(self) -> bool:
        """No zone at all (a return point alone does not fence anything)."""
        return not self.polygons and not self.circles

    @classmethod
    def from_items(cls, items: Iterable[MissionItem]) -> "Fence":
        """The fence of a FENCE list; ItemListError (a ValueError with ``result`` and ``seq``) if invalid.

        Each polygon's vertices are contiguous items of one command whose param1 is the polygon's
        vertex count (common.xml); a run of N * k vertices with param1 = N is k polygons. Refused:
        a polygon with fewer vertices than its param1 announced (open: the list ends, or another
        item comes, first; MAV_MISSION_INVALID), vertices of one polygon announcing different
        counts (MAV_MISSION_INVALID_PARAM1), fewer than 3 or more than MAX_VERTICES vertices
        (INVALID_PARAM1), a self-intersecting or zero-area polygon (INVALID), a circle radius
        that is not a finite number > 0 (INVALID_PARAM1), more than one return point (INVALID),
        and anything ``check_fence_item`` refuses.
        """
        items = tuple(items)
        check_sequence(items, FENCE_TYPE)
        for item in items:
            code, reason = check_fence_item(item)
            if code != ACCEPTED:
                raise ItemListError(f"fence item {item.seq}: {reason}", code, item.seq)
        polygons: list[FencePolygon] = []
        circles: list[FenceCircle] = []
        ret: FenceReturnPoint | None = None
        i = 0
        while i < len(items):
            it = items[i]
            if it.command in _POLYGON_COMMANDS:
                n = int(it.param1)
                kind = "inclusion" if it.command == CMD_POLYGON_INCLUSION else "exclusion"
                run = items[i:i + n]
                for k, v in enumerate(run):
                    if v.command != it.command:
                        raise ItemListError(f"fence item {i}: open {kind} polygon: {k} of {n} vertices, then item "
                                            f"{v.seq}", mavlink.MAV_MISSION_INVALID, i)
                    if v.param1 != it.param1:
                        raise ItemListError(f"fence item {v.seq}: vertex count {v.param1:g}, its polygon (item {i}) "
                                            f"has {n}", mavlink.MAV_MISSION_INVALID_PARAM1, v.seq)
                if len(run) < n:
                    raise ItemListError(f"fence item {i}: open {kind} polygon: {len(run)} of {n} vertices, then "
                                        f"the list ends", mavlink.MAV_MISSION_INVALID, i)
                poly = FencePolygon(tuple((v.x / 1e7, v.y / 1e7) for v in run), it.command == CMD_POLYGON_INCLUSION,
                                    int(it.param2) if math.isfinite(it.param2) else 0)
                problem = _polygon_problem(poly.vertices)
                if problem:
                    raise ItemListError(f"fence item {i}: {problem} {kind} polygon", mavlink.MAV_MISSION_INVALID, i)
                polygons.append(poly)
                i += n
                continue
            if it.command in _CIRCLE_COMMANDS:
                circles.append(FenceCircle((it.x / 1e7, it.y / 1e7), float(it.param1),
                                           it.command == CMD_CIRCLE_INCLUSION,
                                           int(it.param2) if math.isfinite(it.param2) else 0))
            else:  # return point (check_fence_item let nothing else through)
                if ret is not None:
                    raise ItemListError(f"fence item {i}: second return point", mavlink.MAV_MISSION_INVALID, i)
                ret = FenceReturnPoint(it.x / 1e7, it.y / 1e7, float(it.z), it.frame in RELATIVE_FRAMES)
            i += 1
        return cls(tuple(polygons), tuple(circles), ret)

    def localize(self, home: GeoOrigin, settings: GeofenceSettings = GeofenceSettings()) -> "LocalFence":
        """This fence in local NED metres about ``home``, with the GF_MAX_* limits of ``settings``."""
        polys = tuple(LocalPolygon(np.array([home.to_ned(lat, lon, home.alt)[:2] for lat, lon in p.vertices]),
                                   p.inclusion) for p in self.polygons)
        circles = tuple(LocalCircle(home.to_ned(c.center[0], c.center[1], home.alt)[:2], c.radius, c.inclusion)
                        for c in self.circles)
        ret = None
        if self.return_point is not None:
            r = self.return_point
            alt = home.alt + r.alt if r.relative else r.alt
            ret = tuple(float(v) for v in home.to_ned(r.lat, r.lon, alt))
        return LocalFence(polys, circles, settings.max_hor_dist, settings.max_ver_dist, ret)


def check_fence_item(item: MissionItem) -> tuple[int, str]:
    """(MAV_MISSION_RESULT, reason) of one FENCE item on its own; (0, "") when acceptable."""
    if item.command not in FENCE_COMMANDS:
        return mavlink.MAV_MISSION_UNSUPPORTED, f"command {item.command} is not a fence command (5000-5004)"
    code, reason = check_global_position(item)
    if code != ACCEPTED:
        return code, reason
    p1 = item.param1
    if item.command in _POLYGON_COMMANDS:
        if not (math.isfinite(p1) and p1.is_integer() and 3 <= p1 <= MAX_VERTICES):
            return mavlink.MAV_MISSION_INVALID_PARAM1, f"vertex count {p1:g} (want an integer 3..{MAX_VERTICES})"
    elif item.command in _CIRCLE_COMMANDS:
        if not (math.isfinite(p1) and p1 > 0.0):
            return mavlink.MAV_MISSION_INVALID_PARAM1, f"circle radius {p1:g} m (want a number > 0)"
    else:
        return check_altitude(item)
    return ACCEPTED, ""


def _flat(vertices: Sequence[tuple[float, float]]) -> np.ndarray:
    """Vertices in metres on a plane tangent at the first one (validation only: shapes, not distances)."""
    lat0, lon0 = vertices[0]
    k = math.radians(1.0) * _EARTH_RADIUS_M
    return np.array([((lat - lat0) * k, (lon - lon0) * k * math.cos(math.radians(lat0))) for lat, lon in vertices])


def _polygon_problem(vertices: Sequence[tuple[float, float]]) -> str:
    """Why a polygon cannot bound anything, as an adjective ("" if it can): edges that cross, or no area."""
    pts = _flat(vertices)
    n = len(pts)
    x, y = pts[:, 0], pts[:, 1]
    for i in range(n):
        a, b = pts[i], pts[(i + 1) % n]
        for j in range(i + 1, n):
            if j == i or (j + 1) % n == i or j == (i + 1) % n:
                continue  # adjacent edges share a vertex
            if _segments_cross(a, b, pts[j], pts[(j + 1) % n]):
                return f"self-intersecting (edges {i}-{(i + 1) % n}, {j}-{(j + 1) % n})"
    # After the crossing test: a bow-tie's two lobes cancel in the signed area.
    area = 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))
    if area < 1e-3:  # < 10 cm^2: collinear or repeated vertices
        return f"zero-area ({area:.2g} m^2)"
    return ""


def _cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))


def _segments_cross(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> bool:
    """Segments ab and cd share a point (touching counts: a polygon may not touch itself either)."""
    d1, d2, d3, d4 = _cross(c, d, a), _cross(c, d, b), _cross(a, b, c), _cross(a, b, d)
    if ((d1 > 0) != (d2 > 0)) and ((d3 > 0) != (d4 > 0)) and d1 and d2 and d3 and d4:
        return True

    def on(p, q, r, cr) -> bool:  # r on segment pq, given collinear
        return cr == 0 and min(p[0], q[0]) <= r[0] <= max(p[0], q[0]) and min(p[1], q[1]) <= r[1] <= max(p[1], q[1])

    return on(c, d, a, d1) or on(c, d, b, d2) or on(a, b, c, d3) or on(a, b, d, d4)


# ---------------------------------------------------------------- the fence about home (NED)


@dataclass(frozen=True, eq=False)
class LocalPolygon:
    """A polygon zone in local NED metres."""

    vertices: np.ndarray
    """(n, 2) north, east of each vertex, m."""
    inclusion: bool
    """Stay inside (True) or outside (False)."""

    def contains(self, ned_xy: np.ndarray) -> bool:
        """Even-odd ray casting (PX4 Geofence::insidePolygon): True strictly inside or on the boundary's inner side."""
        n, e = float(ned_xy[0]), float(ned_xy[1])
        v = self.vertices
        inside = False
        j = len(v) - 1
        for i in range(len(v)):
            (ni, ei), (nj, ej) = v[i], v[j]
            if (ei > e) != (ej > e) and n < (nj - ni) * (e - ei) / (ej - ei) + ni:
                inside = not inside
            j = i
        return inside

    def crossings(self, p: np.ndarray, d: np.ndarray) -> list[float]:
        """Parameters s in [0, 1] where the segment p + s d meets an edge."""
        out = []
        v = self.vertices
        for i in range(len(v)):
            a, b = v[i], v[(i + 1) % len(v)]
            e = b - a
            den = d[0] * e[1] - d[1] * e[0]
            if abs(den) < 1e-12:
                continue  # parallel: a grazing path changes nothing the midpoint tests would not see
            w = a - p
            s = (w[0] * e[1] - w[1] * e[0]) / den
            t = (w[0] * d[1] - w[1] * d[0]) / den
            if 0.0 <= s <= 1.0 and 0.0 <= t <= 1.0:
                out.append(float(s))
        return out


@dataclass(frozen=True, eq=False)
class LocalCircle:
    """A circular zone in local NED metres."""

    center: np.ndarray
    """(2,) north, east of the centre, m."""
    radius: float
    """m."""
    inclusion: bool
    """Stay inside (True) or outside (False)."""

    def contains(self, ned_xy: np.ndarray) -> bool:
        return float(np.hypot(ned_xy[0] - self.center[0], ned_xy[1] - self.center[1])) <= self.radius

    def crossings(self, p: np.ndarray, d: np.ndarray) -> list[float]:
        return _circle_crossings(p, d, self.center, self.radius)


def _circle_crossings(p: np.ndarray, d: np.ndarray, c: np.ndarray, r: float) -> list[float]:
    """s in [0, 1] where |p + s d - c| = r."""
    f = p - c
    a = float(d @ d)
    if a < 1e-18:
        return []
    b = 2.0 * float(f @ d)
    cc = float(f @ f) - r * r
    disc = b * b - 4.0 * a * cc
    if disc < 0.0:
        return []
    q = math.sqrt(disc)
    return [s for s in ((-b - q) / (2 * a), (-b + q) / (2 * a)) if 0.0 <= s <= 1.0]


class BreachKind(enum.Enum):
    """Which limit a breach is of (for the STATUSTEXT and SYS_STATUS)."""

    FENCE = "fence"
    """A polygon or circle zone."""
    MAX_HOR_DIST = "max_hor_dist"
    """GF_MAX_HOR_DIST."""
    MAX_VER_DIST = "max_ver_dist"
    """GF_MAX_VER_DIST."""


@dataclass(frozen=True)
class Breach:
    """A breach under way (the vehicle is outside) or predicted (its stopping point is outside)."""

    kind: BreachKind
    """Which limit."""
    reason: str
    """One line for a STATUSTEXT, e.g. "outside inclusion polygon 0"."""
    outside: bool
    """True if the vehicle is already outside; False for a prediction."""
    distance: float
    """m along the vehicle's path to the boundary (0 when already outside)."""
    stopping_distance: float
    """m the vehicle needs to stop from its current velocity."""
    boundary_ned: tuple[float, float, float]
    """Where the path meets the boundary (the current position when already outside), NED m."""
    stop_ned: tuple[float, float, float]
    """Where to bring the vehicle to rest: on its path, ``margin`` short of the boundary, or at the
    braking point if that is nearer (PX4 generateLoiterPointForMultirotor); the current position
    when already outside. It may lie behind the vehicle: it then comes back to it."""


@dataclass(frozen=True)
class FenceViolation:
    """A mission position the fence does not allow (the feasibility check)."""

    index: int
    """Index into the positions given to ``violations`` (the mission item's seq when one per item)."""
    reason: str
    """Why, e.g. "outside inclusion polygon 0" or "leg from 2 leaves the fence: exclusion circle 0"."""


_CLEARANCE_SLACK = 1e-6
"""m a disc must keep off the nearest boundary for ``LocalFence._surely_inside`` to trust it."""


def stopping_distance(speed: float, max_decel: float, reaction_time: float = 0.0) -> float:
    """m travelled before rest: reaction at constant speed, then constant deceleration (d = v t + v^2 / 2a)."""
    if not (max_decel > 0.0 and math.isfinite(max_decel)):
        raise ValueError(f"max_decel must be a finite number > 0 m/s^2, got {max_decel!r}")
    if reaction_time < 0.0:
        raise ValueError(f"reaction_time must be >= 0 s, got {reaction_time!r}")
    v = abs(float(speed))
    return v * reaction_time + v * v / (2.0 * max_decel)


@dataclass(frozen=True, eq=False)
class LocalFence:
    """A fence in local NED metres about home (N, E, D; altitude = -D above home) with the GF_MAX_* limits."""

    polygons: tuple[LocalPolygon, ...] = ()
    circles: tuple[LocalCircle, ...] = ()
    max_hor_dist: float = 0.0
    """GF_MAX_HOR_DIST, m (0 = off)."""
    max_ver_dist: float = 0.0
    """GF_MAX_VER_DIST, m (0 = off)."""
    return_point: tuple[float, float, float] | None = None
    """The fence return point, NED m, if the fence has one."""
    _zones: tuple = field(init=False, repr=False)
    _clear: list = field(init=False, repr=False)
    """[north, east, clearance]: a position found inside horizontally and its distance, m, to the nearest
    horizontal boundary (``_remember_clearance``); empty until one is found. A memo of the geometry:
    answers do not depend on it, only how much is recomputed."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "_zones", tuple(
            [(f"{'inclusion' if z.inclusion else 'exclusion'} polygon {i}", z) for i, z in enumerate(self.polygons)]
            + [(f"{'inclusion' if z.inclusion else 'exclusion'} circle {i}", z) for i, z in enumerate(self.circles)]))
        object.__setattr__(self, "_clear", [])
        # Every polygon edge as (start, direction), for the distance to the nearest boundary.
        edges = [(v, np.roll(v, -1, axis=0) - v) for v in (z.vertices for z in self.polygons)]
        object.__setattr__(self, "_edges", (np.concatenate([a for a, _ in edges]), np.concatenate([d for _, d in edges]))
                           if edges else None)  # fmt: skip

    @property
    def active(self) -> bool:
        """Anything to check: a zone or a GF_MAX_* limit."""
        return bool(self._zones) or self.max_hor_dist > 0.0 or self.max_ver_dist > 0.0

    # -------------------------------------------------------- containment

    def _horizontal_problem(self, ned_xy: np.ndarray) -> tuple[BreachKind, str] | None:
        if self.max_hor_dist > 0.0:
            dist = float(np.hypot(ned_xy[0], ned_xy[1]))
            if dist > self.max_hor_dist:
                return BreachKind.MAX_HOR_DIST, f"{dist:.1f} m from home, GF_MAX_HOR_DIST {self.max_hor_dist:g} m"
        included = None
        for name, zone in self._zones:
            inside = zone.contains(ned_xy)
            if not zone.inclusion and inside:
                return BreachKind.FENCE, f"inside {name}"
            if zone.inclusion:
                included = (included or False) or inside
        if included is False:
            names = [n for n, z in self._zones if z.inclusion]
            return BreachKind.FENCE, f"outside {names[0]}" if len(names) == 1 else "outside every inclusion zone"
        return None

    # -------------------------------------------------------- clearance (what spares the tests above)

    def _boundary_distance(self, n: float, e: float) -> float:
        """Distance, m, from (n, e) to the nearest horizontal boundary: polygon edge, circle, GF_MAX_HOR_DIST."""
        dist = math.inf
        if self.max_hor_dist > 0.0:
            dist = abs(self.max_hor_dist - math.hypot(n, e))
        for z in self.circles:
            dist = min(dist, abs(math.hypot(n - float(z.center[0]), e - float(z.center[1])) - z.radius))
        if self._edges is not None:  # type: ignore[attr-defined]
            a, d = self._edges  # type: ignore[attr-defined]
            w = np.array([n, e]) - a
            s = np.clip(np.einsum("ij,ij->i", w, d) / np.maximum(np.einsum("ij,ij->i", d, d), 1e-300), 0.0, 1.0)
            dist = min(dist, float(np.min(np.hypot(*(w - s[:, None] * d).T))))
        return dist

    def _remember_clearance(self, n: float, e: float) -> None:
        """(n, e) was found inside horizontally: remember it and how far the nearest boundary is."""
        self._clear[:] = (n, e, self._boundary_distance(n, e))

    def _surely_inside(self, n: float, e: float, reach: float) -> bool:
        """True if every point within ``reach`` m of (n, e) is inside horizontally, by the remembered clearance.

        The disc about the remembered position with its clearance as radius holds no boundary, so it is
        inside the fence wholly: a disc in it is too, and the exact tests (ray casting, distances, the
        path's crossings) cannot find otherwise while the disc keeps _CLEARANCE_SLACK m off the boundary
        (their rounding is ~1e-13 m here). False only means: do the exact tests.
        """
        memo = self._clear
        if not memo:
            return False
        n0, e0, clearance = memo
        return math.hypot(n - n0, e - e0) + reach + _CLEARANCE_SLACK < clearance

    def _vertical_problem(self, alt: float) -> tuple[BreachKind, str] | None:
        if self.max_ver_dist > 0.0 and alt > self.max_ver_dist:
            return BreachKind.MAX_VER_DIST, f"{alt:.1f} m above home, GF_MAX_VER_DIST {self.max_ver_dist:g} m"
        return None

    def problem(self, ned_xy, alt: float) -> tuple[BreachKind, str] | None:
        """(kind, reason) of the first limit a position breaks, or None when it is inside."""
        vertical = self._vertical_problem(float(alt))
        if vertical is not None:
            return vertical
        xy = np.asarray(ned_xy, dtype=float)[:2]
        n, e = xy.tolist()
        if self._surely_inside(n, e, 0.0):
            return None
        horizontal = self._horizontal_problem(xy)
        if horizontal is None:
            self._remember_clearance(n, e)
        return horizontal

    def contains(self, ned_xy, alt: float) -> bool:
        """Is (north, east) m about home at ``alt`` m above home inside the fence and the GF_MAX_* limits?"""
        return self.problem(ned_xy, alt) is None

    # -------------------------------------------------------- paths

    def _path_exit(self, p: np.ndarray, d: np.ndarray) -> tuple[float, tuple[BreachKind, str]] | None:
        """First s in [0, 1] where p + s d leaves the horizontal fence (p itself inside), and why."""
        cuts = {0.0, 1.0}
        for _, zone in self._zones:
            cuts.update(zone.crossings(p, d))
        if self.max_hor_dist > 0.0:
            cuts.update(_circle_crossings(p, d, np.zeros(2), self.max_hor_dist))
        ordered = sorted(cuts)
        # Between two consecutive boundary crossings the path is wholly in or out: test each piece's middle.
        for lo, hi in zip(ordered, ordered[1:]):
            why = self._horizontal_problem(p + 0.5 * (lo + hi) * d)
            if why is not None:
                return lo, why
        why = self._horizontal_problem(p + d)
        return (1.0, why) if why is not None else None

    def breach_predicted(self, pos_ned, vel_ned, max_decel: float, reaction_time: float = 0.0,
                         margin: float = 1.0, max_decel_vertical: float | None = None) -> Breach | None:
        """The breach the vehicle is in or heading for, or None.

        ``pos_ned``, ``vel_ned``: NED m and m/s about home. ``max_decel``: horizontal deceleration
        the vehicle brakes with, m/s^2 (``max_decel_vertical`` for climbs, default the same);
        ``reaction_time``: s before braking starts (a check period, a control delay). A breach is
        predicted when the point where the vehicle would come to rest is outside: horizontally
        along its ground track, vertically when climbing towards GF_MAX_VER_DIST. ``margin``: m
        short of the boundary that ``Breach.stop_ned`` stops. Of a horizontal and a vertical
        breach the nearer one is returned.
        """
        pos = np.asarray(pos_ned, dtype=float).reshape(3)
        vel = np.asarray(vel_ned, dtype=float).reshape(3)
        here = tuple(pos.tolist())
        vn, ve, vd = vel.tolist()
        # Far enough from every horizontal boundary that the braking path cannot reach one (the common
        # case, every control step): only the vertical limit is left to test. The braking distance on
        # floats (math.hypot) is padded by a relative 1e-9 against its rounding differing from np.hypot's.
        reach = stopping_distance(math.hypot(vn, ve), max_decel, reaction_time) * (1.0 + 1e-9)
        if self._surely_inside(here[0], here[1], reach) and self._vertical_problem(-here[2]) is None:
            if not (self.max_ver_dist > 0.0 and -vd > 1e-6):
                return None  # what _climb_breach says without a ceiling or a climb
            return self._climb_breach(here, -pos[2], -vel[2], max_decel, reaction_time, margin, max_decel_vertical)
        alt = -pos[2]
        v_xy = float(np.hypot(vel[0], vel[1]))
        d_stop = stopping_distance(v_xy, max_decel, reaction_time)
        now = self.problem(pos[:2], alt)
        if now is not None:
            return Breach(now[0], now[1], True, 0.0, d_stop, here, here)
        found: list[Breach] = []
        if v_xy > 1e-6 and d_stop > 0.0:
            unit = vel[:2] / v_xy
            hit = self._path_exit(pos[:2], unit * d_stop)
            if hit is not None:
                s, (kind, reason) = hit
                dist = s * d_stop
                stop_at = min(d_stop, dist - margin)
                boundary = (*(pos[:2] + unit * dist), pos[2])
                stop = (*(pos[:2] + unit * stop_at), pos[2])
                found.append(Breach(kind, reason, False, dist, d_stop, tuple(map(float, boundary)),
                                    tuple(map(float, stop))))
        climbing = self._climb_breach(here, alt, -vel[2], max_decel, reaction_time, margin, max_decel_vertical)
        if climbing is not None:
            found.append(climbing)
        return min(found, key=lambda b: b.distance) if found else None

    def _climb_breach(self, here: tuple[float, float, float], alt, climb, max_decel: float, reaction_time: float,
                      margin: float, max_decel_vertical: float | None) -> Breach | None:  # fmt: skip
        """The predicted GF_MAX_VER_DIST breach of a vehicle at ``here`` (NED m, ``alt`` m above home)
        climbing at ``climb`` m/s, or None (``breach_predicted``'s vertical half)."""
        if not (self.max_ver_dist > 0.0 and climb > 1e-6):
            return None
        a_v = max_decel if max_decel_vertical is None else max_decel_vertical
        h_stop = stopping_distance(climb, a_v, reaction_time)
        room = self.max_ver_dist - alt
        if h_stop < room:
            return None
        # The horizontal track during the climb is ignored here: the vertical limit is a plane.
        return Breach(BreachKind.MAX_VER_DIST,
                      f"climbing to {alt + h_stop:.1f} m above home, GF_MAX_VER_DIST {self.max_ver_dist:g} m",
                      False, room, h_stop, (here[0], here[1], -self.max_ver_dist),
                      (here[0], here[1], -(alt + min(h_stop, room - margin))))

    def violations(self, positions: Sequence, legs: bool = False) -> list[FenceViolation]:
        """Mission positions the fence forbids (PX4 FeasibilityChecker::checkGeofence), in order.

        ``positions``: one NED position (m about home) per mission item, None for items without one
        (DO_* commands); NaN north / east (TAKEOFF, LAND "here") checks the altitude only, NaN down
        (LAND without altitude) the horizontal position only. With ``legs`` each straight leg
        between consecutive horizontal positions is checked too (PX4 checks the points only).
        """
        out: list[FenceViolation] = []
        prev: tuple[int, np.ndarray] | None = None
        for i, pos in enumerate(positions):
            if pos is None:
                continue
            p = np.asarray(pos, dtype=float).reshape(3)
            if math.isfinite(p[2]):
                why = self._vertical_problem(-p[2])
                if why is not None:
                    out.append(FenceViolation(i, why[1]))
                    continue
            if not (math.isfinite(p[0]) and math.isfinite(p[1])):
                continue
            why = self._horizontal_problem(p[:2])
            if why is not None:
                out.append(FenceViolation(i, why[1]))
            elif legs and prev is not None:
                hit = self._path_exit(prev[1], p[:2] - prev[1])
                if hit is not None:
                    out.append(FenceViolation(i, f"leg from item {prev[0]} leaves the fence: {hit[1][1]}"))
            prev = (i, p[:2]) if why is None else prev
        return out
