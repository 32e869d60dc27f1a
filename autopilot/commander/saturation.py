"""The rotor-saturation monitor: warn the operator only when saturation is sustained in flight.

A healthy flight saturates for single control steps: the reference's corner at each waypoint asks
for one step of large roll/pitch torque, and at touchdown the ground holds the vehicle while the
descent demand drives the thrust to zero, where no torque is feasible. Neither means the vehicle
lacks authority. So the warning needs the share of saturated steps, low-passed with
SATURATION_TAU_S, to reach SATURATION_SHARE (about 0.35 s of continuous saturation). On the ground
and while landing only a thrust demand above what the rotors have counts (too heavy to lift off, or
to brake the descent).
"""

from __future__ import annotations

import math
from typing import NamedTuple, Protocol

from autopilot.events import MAV_SEVERITY_WARNING, StatusText

SATURATION_TAU_S = 0.5
"""Time constant, s, of the low-passed share of saturated control steps behind "Rotors saturated"."""
SATURATION_SHARE = 0.5
"""Share (0..1) of saturated steps, low-passed, at which the warning is given: ~0.35 s of continuous saturation."""
WARNING_INTERVAL_S = 10.0
"""Shortest time between two warnings, s."""
MAX_GAP_S = 0.1
"""A longer time between two steps, s, (or a first step) starts the low-pass afresh."""


_new_tuple = tuple.__new__
"""A NamedTuple from all its fields, without its constructor's argument handling (every control step)."""


class SaturationState(NamedTuple):
    """What the monitor remembers between control steps (immutable; a NamedTuple: one is made every step)."""

    count: int = 0
    """Control steps whose thrust and torques the rotors could not all deliver (Eq. 24 infeasible)."""
    level: float = 0.0
    """Low-passed share of saturated steps that count, 0..1."""
    t_last: float | None = None
    """Flight time of the previous step, s."""
    told_at: float = -math.inf
    """Flight time of the last warning, s."""


class AllocationOutcome(Protocol):
    """What the monitor reads of a step's allocation (``control.allocation.Allocation``, or the flight
    step's ``control.control_step.StepResult``)."""

    T: float
    """Achieved thrust, N."""
    T_requested: float
    """Requested thrust, N."""
    saturated: bool
    yaw_scale: float
    roll_pitch_scale: float
    thrust_clipped: bool


def track_saturation(state: SaturationState, t: float, alloc: AllocationOutcome, flying: bool) -> tuple[SaturationState, StatusText | None]:
    """The monitor after the allocation of the step at flight time t, s, and the warning to give, if any.

    ``flying``: the vehicle is in the air or taking off (landed state IN_AIR or TAKEOFF).
    """
    # Every control step: tuples built without the NamedTuple constructor's argument handling.
    count, level, last, told_at = state
    saturated = alloc.saturated
    if saturated:
        count += 1
    if last is None or not 0.0 < t - last <= MAX_GAP_S:
        # The first step after arming, or after a gap: start afresh.
        return _new_tuple(SaturationState, (count, 0.0, t, told_at)), None
    # More thrust asked than exists counts on the ground and while landing too.
    counts = saturated and (flying or (alloc.thrust_clipped and alloc.T_requested > alloc.T))
    a = (t - last) / SATURATION_TAU_S
    if not a < 1.0:
        a = 1.0  # min(1.0, a)
    level = level + a * ((1.0 if counts else 0.0) - level)
    state = _new_tuple(SaturationState, (count, level, t, told_at))
    if level < SATURATION_SHARE or t - told_at < WARNING_INTERVAL_S:
        return state, None
    # ERRATA: the paper's missing "best feasible torques": say which demand was given up.
    given_up = "thrust" if alloc.thrust_clipped else ("roll/pitch" if alloc.roll_pitch_scale < 1.0 else "yaw")
    text = f"Rotors saturated: {given_up} reduced (yaw {alloc.yaw_scale:.0%}, roll/pitch {alloc.roll_pitch_scale:.0%})"
    return state._replace(told_at=t), StatusText(MAV_SEVERITY_WARNING, text)
