"""Checks shared by the FENCE and RALLY lists, and the error a bad list raises.

Fence and rally items carry a global position: PX4's mavlink_mission.cpp accepts MAV_FRAME_GLOBAL and
GLOBAL_RELATIVE_ALT and their _INT forms for them and answers any other frame with
MAV_MISSION_UNSUPPORTED_FRAME; the same is done here.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink

from autopilot.mission import INT32_MAX, INT32_MIN, MissionItem

ACCEPTED = mavlink.MAV_MISSION_ACCEPTED
AMSL_FRAMES = frozenset({mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT})  # 0, 5
RELATIVE_FRAMES = frozenset({mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})  # 3, 6
GLOBAL_FRAMES = AMSL_FRAMES | RELATIVE_FRAMES


class ItemListError(ValueError):
    """A FENCE or RALLY list that cannot be accepted: the message says why, ``result`` is the
    MAV_MISSION_RESULT a MISSION_ACK carries for it and ``seq`` the first bad item (-1: the list)."""

    def __init__(self, message: str, result: int = mavlink.MAV_MISSION_INVALID, seq: int = -1) -> None:
        super().__init__(message)
        self.result = result
        self.seq = seq


def check_global_position(item: MissionItem) -> tuple[int, str]:
    """(MAV_MISSION_RESULT, reason) of an item's frame and latitude / longitude; (0, "") if usable."""
    if item.frame not in GLOBAL_FRAMES:
        return mavlink.MAV_MISSION_UNSUPPORTED_FRAME, f"frame {item.frame} not supported (global frames 0, 3, 5, 6)"
    if item.x in (INT32_MAX, INT32_MIN) or abs(item.x) > 90 * 10**7:
        return mavlink.MAV_MISSION_INVALID_PARAM5_X, f"latitude {item.x / 1e7:g} not in [-90, 90]"
    if item.y in (INT32_MAX, INT32_MIN) or abs(item.y) > 180 * 10**7:
        return mavlink.MAV_MISSION_INVALID_PARAM6_Y, f"longitude {item.y / 1e7:g} not in [-180, 180]"
    return ACCEPTED, ""


def check_altitude(item: MissionItem) -> tuple[int, str]:
    """(MAV_MISSION_RESULT, reason) of an altitude that must be a finite number."""
    if not math.isfinite(item.z):
        return mavlink.MAV_MISSION_INVALID_PARAM7, f"altitude {item.z} is not a finite number"
    return ACCEPTED, ""


def check_sequence(items: tuple[MissionItem, ...], mission_type: int) -> None:
    """ItemListError unless items[i].seq == i and every item has ``mission_type``."""
    for i, item in enumerate(items):
        if item.seq != i:
            raise ItemListError(f"item {i} has seq {item.seq}", mavlink.MAV_MISSION_INVALID_SEQUENCE, i)
        if item.mission_type != mission_type:
            raise ItemListError(f"item {i} has mission_type {item.mission_type}, expected {mission_type}",
                                mavlink.MAV_MISSION_ERROR, i)
