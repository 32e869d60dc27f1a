"""The speed limits in force: the parameters' (MPC_XY_CRUISE, MPC_Z_VEL_MAX_UP/DN) or a DO_CHANGE_SPEED's."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from autopilot.flight import FlightSettings

SPEED_NO_CHANGE = -1.0
"""DO_CHANGE_SPEED speed value: leave the speed as it is."""
SPEED_DEFAULT = -2.0
"""DO_CHANGE_SPEED speed value: back to the parameter's speed."""
SPEED_CLIMB = 2
SPEED_DESCENT = 3
"""DO_CHANGE_SPEED speed types beyond 0 (airspeed) and 1 (ground speed), both horizontal here."""


@dataclass(frozen=True)
class Speeds:
    """The speeds legs are planned with."""

    horizontal: float
    """Horizontal speed of legs, m/s."""
    climb: float
    """Climb rate limit, m/s."""
    descent: float
    """Descent rate limit, m/s."""
    override: bool = False
    """A DO_CHANGE_SPEED is in force: a new cruise-speed parameter does not replace it."""


def default_speeds(s: FlightSettings) -> Speeds:
    """The parameters' speeds (a mission start, -2 in DO_CHANGE_SPEED, a negative speed command)."""
    return Speeds(s.cruise_speed, s.climb_speed, s.descent_speed)


def change_speed(speeds: Speeds, kind: int, speed: float, s: FlightSettings) -> Speeds:
    """DO_CHANGE_SPEED: kind 0/1 air/ground (horizontal), 2 climb, 3 descent; speed in m/s, capped
    by the parameters' limits; -1 (or 0) no change, -2 the default."""
    if speed == SPEED_DEFAULT:
        return default_speeds(s)
    if not speed > 0:
        return speeds
    if kind == SPEED_CLIMB:
        return replace(speeds, climb=min(speed, s.climb_speed), override=True)  # MPC_Z_VEL_MAX_UP is the limit
    if kind == SPEED_DESCENT:
        return replace(speeds, descent=min(speed, s.descent_speed), override=True)
    return replace(speeds, horizontal=min(speed, s.max_speed), override=True)
