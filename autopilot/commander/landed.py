"""The landed state (MAV_LANDED_STATE) and its detector."""

from __future__ import annotations

import enum


class LandedState(enum.IntEnum):
    """MAV_LANDED_STATE."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


IN_AIR_ALT = 0.3
"""Height above home, m, above which a vehicle with a task is in the air (below it, still taking off)."""


def detect_landed_state(altitude: float, has_task: bool, landing: bool, taking_off: bool) -> LandedState:
    """The landed state at an altitude (m above home), from what the vehicle is doing.

    ``has_task``: it flies a task (it is armed and has left, or is leaving, the ground);
    ``landing``: the task is a landing; ``taking_off``: the mode is Takeoff. Touchdown itself is
    detected by the land task (``autopilot.tasks.land``), which ends the task.
    """
    if landing:
        return LandedState.LANDING
    if altitude > IN_AIR_ALT:
        return LandedState.TAKEOFF if taking_off else LandedState.IN_AIR
    if has_task:
        return LandedState.TAKEOFF
    return LandedState.ON_GROUND
