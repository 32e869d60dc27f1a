"""Goto: fly a jounce-planned leg (Section 5.1) to a point."""

from __future__ import annotations

import math

import numpy as np

from autopilot.estimation.estimate import Estimate
from autopilot.tasks.base import Reference
from autopilot.trajectory.jounce import Leg


def plan_leg(start: np.ndarray, target: np.ndarray, t0: float, v_xy: float, v_up: float, v_down: float,
             a_xy: float, a_z: float) -> Leg:
    """A straight leg from start to target beginning at t0, s, within the speed (m/s) and
    acceleration (m/s^2) limits: horizontal v_xy and a_xy, climb v_up, descent v_down, vertical a_z."""
    delta = target - start
    dist = float(np.linalg.norm(delta))
    if dist < 1e-9:
        v_max, a_max = v_xy, a_xy
    else:
        u = np.abs(delta) / dist
        vz_limit = v_up if delta[2] > 0 else v_down
        # The leg is straight: the speed along it is limited by the tightest axis.
        v_max = min(v_xy / max(math.hypot(u[0], u[1]), 1e-9), vz_limit / max(u[2], 1e-9))
        a_max = min(a_xy / max(math.hypot(u[0], u[1]), 1e-9), a_z / max(u[2], 1e-9))
    return Leg.plan(start, target, t0, v_max, a_max)


_BAND = 1e-9
"""Relative margin of Goto.update's float shortcut: rounding differences are ~1e-15."""


class Goto:
    """Fly a leg; done once within ``radius``, m, of its end."""

    def __init__(self, leg: Leg, psi: float, radius: float):
        self.leg = leg
        self.psi = psi
        self.radius = radius
        self.target = np.array(leg.end, dtype=float)
        self._target_py = tuple(self.target.tolist())
        self._r2_lo, self._r2_hi = radius * radius * (1.0 - _BAND), radius * radius * (1.0 + _BAND)

    def reference(self, t: float) -> Reference:
        # Reference(pos, vel, acc, psi) without the NamedTuple constructor's keyword handling (every step).
        return tuple.__new__(Reference, (*self.leg.motion(t), self.psi))

    def update(self, est: Estimate) -> bool:
        # Done when np.linalg.norm(xi - target) <= radius. The norm is the square root of a BLAS dot
        # product (summed in its own order, with FMA), so plain float arithmetic may differ from it in
        # the last bits: decide on floats only when the squared distance is clearly away from the
        # radius (more than _BAND relative, far beyond rounding), and ask NumPy's norm near the boundary.
        x, y, z = est.xi.tolist()
        tx, ty, tz = self._target_py
        d2 = (x - tx) * (x - tx) + (y - ty) * (y - ty) + (z - tz) * (z - tz)
        if d2 > self._r2_hi:
            return False
        if d2 < self._r2_lo:
            return True
        return float(np.linalg.norm(est.xi - self.target)) <= self.radius
