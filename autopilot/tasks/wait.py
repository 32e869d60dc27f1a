"""Wait: hold a point for a while (waypoint hold time, NAV_LOITER_TIME)."""

from __future__ import annotations

import numpy as np

from autopilot.estimation.estimate import Estimate
from autopilot.tasks.base import ZERO, Reference


class Wait:
    """Hold a point until flight time ``until``, s (inf: until told otherwise, NAV_LOITER_UNLIM)."""

    def __init__(self, point: np.ndarray, psi: float, until: float):
        self.point = np.array(point, dtype=float)
        self.psi = psi
        self.until = until

    def reference(self, t: float) -> Reference:
        return Reference(tuple(self.point.tolist()), ZERO, ZERO, self.psi)

    def update(self, est: Estimate) -> bool:
        return est.t >= self.until
