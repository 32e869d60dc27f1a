"""The one interface of the flight tasks, and the reference they give the controller."""

from __future__ import annotations

from typing import NamedTuple, Protocol

from autopilot.estimation.estimate import Estimate


class Reference(NamedTuple):
    """What the controller tracks: position (m), velocity (m/s), acceleration (m/s^2), model frame, and yaw (rad).

    A NamedTuple of plain 3-tuples, not arrays: one is built every control step.
    """

    pos: tuple
    vel: tuple
    acc: tuple
    psi: float


ZERO = (0.0, 0.0, 0.0)


class FlightTask(Protocol):
    """One thing the vehicle is doing."""

    def reference(self, t: float) -> Reference:
        """What to track at flight time t, s."""
        ...

    def update(self, est: Estimate) -> bool:
        """Advance on the estimate; True once the task is done."""
        ...
