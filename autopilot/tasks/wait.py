"""Wait: hold a point for a while (waypoint hold time, NAV_LOITER_TIME)."""

from __future__ import annotations

import numpy as np

from autopilot.estimation.estimate import Estimate
from autopilot.tasks.base import Reference
from autopilot.tasks.hold import Hold


class Wait:
    """Hold a point until flight time ``until``, s (inf: until told otherwise, NAV_LOITER_UNLIM)."""

    def __init__(self, point: np.ndarray, psi: float, until: float):
        self._hold = Hold(point, psi)
        self.until = until

    @property
    def point(self) -> np.ndarray:
        """The point held, model frame, m."""
        return self._hold.point

    @property
    def psi(self) -> float:
        """The yaw held, rad."""
        return self._hold.psi

    def reference(self, t: float) -> Reference:
        return self._hold.reference(t)

    def update(self, est: Estimate) -> bool:
        return est.t >= self.until
