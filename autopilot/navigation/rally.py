"""Rally (safe) points: the RALLY list (MAV_CMD_NAV_RALLY_POINT) and the choice of a return destination.

Return follows PX4's RTL_TYPE 0 (rtl_params.yaml: "return to closest safe point"): the vehicle flies
to whichever of home and the rally points is nearest horizontally to where it is, and lands there.
``nearest`` makes that choice; the navigator flies it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable, Sequence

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
from quadcore.frames import GeoOrigin

RALLY_TYPE = mavlink.MAV_MISSION_TYPE_RALLY
CMD_RALLY_POINT = mavlink.MAV_CMD_NAV_RALLY_POINT  # 5100


@dataclass(frozen=True)
class RallyPoint:
    """A rally point as uploaded."""

    lat: float
    """Latitude, deg."""
    lon: float
    """Longitude, deg."""
    alt: float
    """Altitude, m: above home when ``relative``, else AMSL."""
    relative: bool = True
    """Frame 3/6 (above home, what QGroundControl sends) rather than 0/5 (AMSL)."""

    def ned(self, home: GeoOrigin) -> np.ndarray:
        """Position in local NED metres about ``home``."""
        alt = home.alt + self.alt if self.relative else self.alt
        return home.to_ned(self.lat, self.lon, alt)


def check_rally_item(item: MissionItem) -> tuple[int, str]:
    """(MAV_MISSION_RESULT, reason) of one RALLY item; (0, "") when acceptable."""
    if item.command != CMD_RALLY_POINT:
        return mavlink.MAV_MISSION_UNSUPPORTED, f"command {item.command} is not MAV_CMD_NAV_RALLY_POINT (5100)"
    code, reason = check_global_position(item)
    if code != ACCEPTED:
        return code, reason
    return check_altitude(item)


def rally_from_items(items: Iterable[MissionItem]) -> tuple[RallyPoint, ...]:
    """The rally points of a RALLY list; ItemListError (a ValueError with ``result``, ``seq``) if invalid."""
    items = tuple(items)
    check_sequence(items, RALLY_TYPE)
    out = []
    for item in items:
        code, reason = check_rally_item(item)
        if code != ACCEPTED:
            raise ItemListError(f"rally item {item.seq}: {reason}", code, item.seq)
        out.append(RallyPoint(item.x / 1e7, item.y / 1e7, float(item.z), item.frame in RELATIVE_FRAMES))
    return tuple(out)


@dataclass(frozen=True)
class ReturnTarget:
    """Where Return goes."""

    index: int
    """Index of the rally point, or -1 for home."""
    position_ned: tuple[float, float, float]
    """NED m about home (home is (0, 0, 0)); the down value is the point's altitude, for landing."""
    distance: float
    """Horizontal distance from the vehicle at the moment of the choice, m."""

    @property
    def is_home(self) -> bool:
        return self.index < 0


def nearest(points: Sequence[RallyPoint], home: GeoOrigin, pos_ned) -> ReturnTarget:
    """The nearest (horizontally) of home and ``points`` to ``pos_ned`` (NED m about ``home``).

    Ties go to home, then to the earlier rally point, so the choice is deterministic.
    """
    pos = np.asarray(pos_ned, dtype=float).reshape(3)
    if not (math.isfinite(pos[0]) and math.isfinite(pos[1])):
        raise ValueError(f"vehicle position must be finite, got {pos.tolist()}")
    best = ReturnTarget(-1, (0.0, 0.0, 0.0), float(np.hypot(pos[0], pos[1])))
    for i, rp in enumerate(points):
        p = rp.ned(home)
        d = float(np.hypot(p[0] - pos[0], p[1] - pos[1]))
        if d < best.distance:
            best = ReturnTarget(i, (float(p[0]), float(p[1]), float(p[2])), d)
    return best
