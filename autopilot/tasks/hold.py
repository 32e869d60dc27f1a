"""Hold: stay at a point."""

from __future__ import annotations

import numpy as np

from autopilot.estimation.estimate import Estimate
from autopilot.tasks.base import ZERO, Reference


class Hold:
    """Stay at a point, at a yaw; never done (the navigator or the operator moves on)."""

    def __init__(self, point: np.ndarray, psi: float):
        self._point = np.array(point, dtype=float)
        self._psi = psi
        self._ref = Reference(tuple(self._point.tolist()), ZERO, ZERO, psi)
        """The reference is the same at every step: built once."""

    @property
    def point(self) -> np.ndarray:
        """The point held, model frame, m (fixed: a new point is a new Hold)."""
        return self._point

    @property
    def psi(self) -> float:
        """The yaw held, rad."""
        return self._psi

    def reference(self, t: float) -> Reference:
        return self._ref

    def update(self, est: Estimate) -> bool:
        return False
