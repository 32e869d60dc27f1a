"""Offboard: follow SET_POSITION_TARGET_LOCAL_NED setpoints (position, velocity or both)."""

from __future__ import annotations

import numpy as np

from autopilot.estimation.estimate import Estimate
from autopilot.tasks.base import ZERO, Reference


class Offboard:
    """Track the latest setpoint; a velocity setpoint moves the point along. Never done."""

    def __init__(self, point: np.ndarray, psi: float):
        self.point = np.array(point, dtype=float)
        self.vel = np.zeros(3)
        self.psi = psi
        self._t_last: float | None = None

    def set(self, pos: np.ndarray | None, vel: np.ndarray | None, psi: float | None) -> None:
        """A new setpoint, model frame (m, m/s, rad); None keeps the point or the yaw, no velocity is 0."""
        if pos is not None:
            self.point = np.array(pos, dtype=float)
        self.vel = np.zeros(3) if vel is None else np.array(vel, dtype=float)
        if psi is not None:
            self.psi = psi

    def restart(self) -> None:
        """Followed from now on: the point moves with the velocity only from the next reference on."""
        self._t_last = None

    def reference(self, t: float) -> Reference:
        return Reference(tuple(self.point.tolist()), tuple(self.vel.tolist()), ZERO, self.psi)

    def advance(self, t: float) -> None:
        # A velocity setpoint moves the reference point, so position error does not fight it.
        if self._t_last is not None:
            self.point = self.point + self.vel * (t - self._t_last)
        self._t_last = t

    def update(self, est: Estimate) -> bool:
        return False
