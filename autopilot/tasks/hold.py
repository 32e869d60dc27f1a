"""Hold: stay at a point."""

from __future__ import annotations

import numpy as np

from autopilot.estimation.estimate import Estimate
from autopilot.tasks.base import ZERO, Reference


class Hold:
    """Stay at a point, at a yaw; never done (the navigator or the operator moves on)."""

    def __init__(self, point: np.ndarray, psi: float):
        self.point = np.array(point, dtype=float)
        self.psi = psi

    def reference(self, t: float) -> Reference:
        return Reference(tuple(self.point.tolist()), ZERO, ZERO, self.psi)

    def update(self, est: Estimate) -> bool:
        return False
