"""The steps that fly a mission item, a Return and a landing, from where the vehicle is (pure functions).

A plan is a list of steps the navigator turns into flight tasks one after the other: brake to a
stop, go to a point, wait there, land. Frames: the model frame (x North, y West, z up), origin at
home.

Return follows PX4's RTL_TYPE 0 ("return to closest safe point", rtl_params.yaml; Return Mode docs,
"Home/rally point return"): climb to RTL_RETURN_ALT (or stay higher), fly straight to the nearest
of home and the rally points (``autopilot.navigation.rally.nearest``, chosen by the navigator when
the Return starts) and land there. PX4 then descends to RTL_DESCEND_ALT and waits RTL_LAND_DELAY
before landing; here the descent is the landing itself (no such parameters), and as the ground is
flat at home's height a rally point's altitude does not change where the landing ends.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Union

import numpy as np

from autopilot.mission import (
    CMD_NAV_LAND,
    CMD_NAV_LOITER_TIME,
    CMD_NAV_LOITER_UNLIM,
    CMD_NAV_RETURN_TO_LAUNCH,
    CMD_NAV_TAKEOFF,
    CMD_NAV_WAYPOINT,
    MissionItem,
    item_position_ned,
)
from quadcore.frames import GeoOrigin, model_from_ned, wrap_pi

if TYPE_CHECKING:
    from autopilot.flight import FlightSettings

TAKEOFF_RADIUS = 0.3
"""Acceptance radius, m, at most, of the climb that takes off (a take-off command, or a mission that starts on the ground)."""
TAKEOFF_ITEM_RADIUS = 0.5
"""Acceptance radius, m, at most, of a NAV_TAKEOFF item."""
TAKEOFF_ITEM_MIN_ALT = 0.2
"""A NAV_TAKEOFF altitude, m above home, at or below which MIS_TAKEOFF_ALT is taken instead."""
LAND_APPROACH_MIN_ALT = 1.0
"""Lowest height, m, of the leg that flies over a NAV_LAND point before descending."""


@dataclass(frozen=True, eq=False)
class GotoStep:
    """Fly to ``target`` (m) at yaw ``psi`` (rad); done within ``radius`` (m)."""

    target: np.ndarray
    psi: float
    radius: float


@dataclass(frozen=True)
class WaitStep:
    """Hold where the previous leg ended for ``seconds`` (inf: until told otherwise)."""

    seconds: float


@dataclass(frozen=True)
class LandStep:
    """Land on the point the previous leg aimed at (or where the vehicle is)."""


@dataclass(frozen=True, eq=False)
class BrakeStep:
    """Come to rest at ``point`` (m), ahead on the ground track, decelerating from the vehicle's
    velocity (a predicted geofence breach: PX4 GF_PREDICT stops short of the fence)."""

    point: np.ndarray


PlanStep = Union[GotoStep, WaitStep, LandStep, BrakeStep]


def return_plan(xi: np.ndarray, psi: float, s: FlightSettings, destination: np.ndarray | None = None) -> list[PlanStep]:
    """Return (PX4 RTL_TYPE 0): climb to RTL_RETURN_ALT (or stay higher) over xi, fly over
    ``destination`` (the nearest safe point, model frame m; None: home), land there."""
    alt = max(s.rtl_alt, xi[2])
    r = s.acceptance_radius
    dx, dy = (0.0, 0.0) if destination is None else (float(destination[0]), float(destination[1]))
    return [GotoStep(np.array([xi[0], xi[1], alt]), psi, r), GotoStep(np.array([dx, dy, alt]), psi, r), LandStep()]


def land_plan(xi: np.ndarray, xy: np.ndarray, psi: float, radius: float) -> list[PlanStep]:
    """Land at xy (m): first fly there at the present height when it is farther than ``radius``, m."""
    plan: list[PlanStep] = []
    if float(np.linalg.norm(xy - xi[:2])) > radius:
        plan.append(GotoStep(np.array([xy[0], xy[1], xi[2]]), psi, radius))
    plan.append(LandStep())
    return plan


def item_target(item: MissionItem, home: GeoOrigin | None, xi: np.ndarray) -> np.ndarray:
    """The item's position in the model frame; its missing coordinates taken from the vehicle's, xi."""
    ned = item_position_ned(item, home) if home is not None else None
    if ned is None:
        return xi.copy()
    target = model_from_ned(ned)
    for i in range(3):
        if not math.isfinite(target[i]):
            target[i] = xi[i]
    return target


def item_plan(item: MissionItem, xi: np.ndarray, target: np.ndarray, on_ground: bool, psi: float,
              s: FlightSettings, return_to: np.ndarray | None = None) -> list[PlanStep]:
    """The steps that fly one navigation item from xi to its target (``item_target``).

    ``on_ground``: the vehicle has not taken off; ``psi``: the yaw held so far, rad; ``return_to``:
    where a NAV_RETURN_TO_LAUNCH item lands (model frame m; None: home).
    """
    radius = item.param2 if item.command == CMD_NAV_WAYPOINT and item.param2 > 0 else s.acceptance_radius
    if item.command in (CMD_NAV_WAYPOINT, CMD_NAV_LOITER_TIME, CMD_NAV_LOITER_UNLIM) and math.isfinite(item.param4):
        psi = wrap_pi(-math.radians(item.param4))
    plan: list[PlanStep] = []
    if on_ground and item.command != CMD_NAV_TAKEOFF:
        # PX4 takes off by itself when a mission starts on the ground without a take-off item.
        climb = max(s.takeoff_alt, target[2] if target is not None else 0.0)
        plan.append(GotoStep(np.array([xi[0], xi[1], climb]), psi, min(TAKEOFF_RADIUS, radius)))
    if item.command == CMD_NAV_TAKEOFF:
        alt = target[2] if target is not None and target[2] > TAKEOFF_ITEM_MIN_ALT else s.takeoff_alt
        plan.append(GotoStep(np.array([xi[0], xi[1], alt]), psi, min(TAKEOFF_ITEM_RADIUS, radius)))
    elif item.command == CMD_NAV_WAYPOINT:
        plan.append(GotoStep(target, psi, radius))
        if item.param1 > 0:
            plan.append(WaitStep(item.param1))
    elif item.command == CMD_NAV_LOITER_TIME:
        plan.append(GotoStep(target, psi, radius))
        plan.append(WaitStep(max(item.param1, 0.0)))
    elif item.command == CMD_NAV_LOITER_UNLIM:
        plan.append(GotoStep(target, psi, radius))
        plan.append(WaitStep(math.inf))
    elif item.command == CMD_NAV_LAND:
        if float(np.linalg.norm(target[:2] - xi[:2])) > radius:
            plan.append(GotoStep(np.array([target[0], target[1], max(xi[2], LAND_APPROACH_MIN_ALT)]), psi, radius))
        plan.append(LandStep())
    elif item.command == CMD_NAV_RETURN_TO_LAUNCH:
        plan.extend(return_plan(xi, psi, s, return_to))
    return plan
