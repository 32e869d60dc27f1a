"""Land: descend at the landing rate over a point until touchdown."""

from __future__ import annotations

import numpy as np

from autopilot.estimation.estimate import Estimate
from autopilot.tasks.base import ZERO, Reference


class Land:
    """Descend at ``speed``, m/s, from height z0 at flight time t0 over a point; done at touchdown."""

    TOUCHDOWN_ALT = 0.1  # m above ground
    TOUCHDOWN_SPEED = 0.2  # m/s
    TOUCHDOWN_TIME = 0.5  # s the two must hold

    def __init__(self, xy: np.ndarray, z0: float, t0: float, speed: float, psi: float):
        self.xy = np.array(xy[:2], dtype=float)
        self.z0 = z0
        self.t0 = t0
        self.speed = speed
        self.psi = psi
        self._still_since: float | None = None

    def reference(self, t: float) -> Reference:
        # Aim a little below the ground so that thrust keeps falling through touchdown.
        z = max(self.z0 - self.speed * (t - self.t0), -0.5)
        vz = -self.speed if z > -0.5 else 0.0
        return Reference((float(self.xy[0]), float(self.xy[1]), z), (0.0, 0.0, vz), ZERO, self.psi)

    def update(self, est: Estimate) -> bool:
        low = est.xi[2] <= self.TOUCHDOWN_ALT and float(np.linalg.norm(est.xi_dot)) <= self.TOUCHDOWN_SPEED
        if not low:
            self._still_since = None
            return False
        if self._still_since is None:
            self._still_since = est.t
        return est.t - self._still_since >= self.TOUCHDOWN_TIME
