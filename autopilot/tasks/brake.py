"""Brake: come to rest at a point ahead on the ground track at constant deceleration, then hold it.

A predicted geofence breach stops the vehicle short of the line (PX4 GF_PREDICT): the reference
decelerates from the vehicle's own velocity along a straight line to the stop point, so the
controller is told to brake rather than handed a step it would overshoot. The profile is the one
the prediction assumes (``autopilot.navigation.geofence.stopping_distance``): v(t) = v0 - a t, with
a = v0^2 / (2 d) for a stop point d metres ahead; the height is held.
"""

from __future__ import annotations

import math

import numpy as np

from autopilot.estimation.estimate import Estimate
from autopilot.tasks.base import ZERO, Reference


class Brake:
    """Decelerate from (start, velocity at t0) to rest at ``point`` (model frame, m), then hold it.

    Done once the profile has ended and the vehicle is slower than ``REST_SPEED``; it holds
    ``point`` meanwhile and afterwards (the navigator then moves on).
    """

    REST_SPEED = 0.3
    """m/s: below this, after the profile, the vehicle counts as stopped."""
    MIN_DISTANCE = 0.05
    """m: a stop point nearer than this (or behind the vehicle) is held at once."""

    def __init__(self, start: np.ndarray, velocity: np.ndarray, point: np.ndarray, t0: float, psi: float):
        self.point = np.array(point, dtype=float)
        self.target = self.point
        """Where the brake ends (the navigator lands or climbs from here)."""
        self.psi = psi
        self.t0 = t0
        start = np.array(start, dtype=float)
        ahead = self.point[:2] - start[:2]
        dist = float(np.hypot(ahead[0], ahead[1]))
        v = np.array(velocity[:2], dtype=float)
        speed = float(np.hypot(v[0], v[1]))
        along = float(v @ ahead) / dist if dist > 1e-9 else 0.0
        if dist < self.MIN_DISTANCE or along <= 1e-6:
            self._duration = 0.0  # nothing to brake along: hold the point
            self._start, self._unit, self._v0, self._a = self.point, np.zeros(2), 0.0, 0.0
        else:
            # Brake along the line to the stop point with the speed the vehicle has along it; the
            # cross-track part is the controller's to cancel (the point is on the track when predicted).
            v0 = min(speed, along) if speed > 0 else 0.0
            self._unit = ahead / dist
            self._v0 = v0
            self._a = v0 * v0 / (2.0 * dist)
            self._duration = v0 / self._a
            self._start = start
        self._z = float(self.point[2])

    @property
    def deceleration(self) -> float:
        """The profile's deceleration, m/s^2 (0 when the point is held at once)."""
        return self._a

    def reference(self, t: float) -> Reference:
        tau = t - self.t0
        if tau >= self._duration:
            return Reference(tuple(self.point.tolist()), ZERO, ZERO, self.psi)
        tau = max(tau, 0.0)
        s = self._v0 * tau - 0.5 * self._a * tau * tau
        v = self._v0 - self._a * tau
        u = self._unit
        pos = (float(self._start[0] + u[0] * s), float(self._start[1] + u[1] * s), self._z)
        vel = (float(u[0] * v), float(u[1] * v), 0.0)
        acc = (float(-u[0] * self._a), float(-u[1] * self._a), 0.0)
        return Reference(pos, vel, acc, self.psi)

    def update(self, est: Estimate) -> bool:
        if est.t - self.t0 < self._duration:
            return False
        return math.hypot(float(est.xi_dot[0]), float(est.xi_dot[1])) < self.REST_SPEED
