"""Land: descend at the landing rate over a point until touchdown."""

from __future__ import annotations

import numpy as np

from autopilot.estimation.estimate import Estimate
from autopilot.tasks.base import ZERO, Reference


class Land:
    """Descend at ``speed``, m/s, from height z0 at flight time t0 over a point; done at touchdown."""

    # Touchdown as PX4's multicopter land detector sees it: a descent is commanded but the vehicle
    # no longer moves down (the ground holds it), nor much sideways, for a while. The estimated
    # height is only a loose gate: on the ground it can be some decimetres off (baro drift).
    TOUCHDOWN_ALT = 1.0  # m: below this estimated height the detector is armed
    TOUCHDOWN_VZ = 0.25  # m/s: vertical speed of a vehicle the ground stops (PX4 LNDMC_Z_VEL_MAX 0.25)
    TOUCHDOWN_VXY = 1.5  # m/s: horizontal speed (PX4 LNDMC_XY_VEL_MAX)
    TOUCHDOWN_PUSH = 0.1  # m: the reference is at least this far below the estimate (descent blocked)
    TOUCHDOWN_TIME = 0.5  # s all of it must hold

    def __init__(self, xy: np.ndarray, z0: float, t0: float, speed: float, psi: float):
        self.xy = np.array(xy[:2], dtype=float)
        self.z0 = z0
        self.t0 = t0
        self.speed = speed
        self.psi = psi
        self._still_since: float | None = None

    def _z_ref(self, t: float) -> float:
        # Aim a little below the ground so that thrust keeps falling through touchdown.
        return max(self.z0 - self.speed * (t - self.t0), -0.5)

    def reference(self, t: float) -> Reference:
        z = self._z_ref(t)
        vz = -self.speed if z > -0.5 else 0.0
        x, y = self.xy.tolist()
        return Reference((x, y, z), (0.0, 0.0, vz), ZERO, self.psi)

    def update(self, est: Estimate) -> bool:
        z_ref = self._z_ref(est.t)
        z = est.xi.item(2)
        v = est.xi_dot
        low = (
            z <= self.TOUCHDOWN_ALT
            and z_ref <= z - self.TOUCHDOWN_PUSH
            and abs(float(v[2])) <= self.TOUCHDOWN_VZ
            and float(np.hypot(v[0], v[1])) <= self.TOUCHDOWN_VXY
        )
        if not low:
            self._still_since = None
            return False
        if self._still_since is None:
            self._still_since = est.t
        return est.t - self._still_since >= self.TOUCHDOWN_TIME
