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
        return _LANDING
    if altitude > IN_AIR_ALT:
        return _TAKEOFF if taking_off else _IN_AIR
    if has_task:
        return _TAKEOFF
    return _ON_GROUND


# The members, looked up once: detect_landed_state runs every armed control step, and an enum
# member's lookup on its class costs more than the tests.
_ON_GROUND, _IN_AIR, _TAKEOFF, _LANDING = LandedState.ON_GROUND, LandedState.IN_AIR, LandedState.TAKEOFF, LandedState.LANDING
