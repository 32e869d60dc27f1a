"""The estimate the flight code flies on: one immutable value per control step."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class Estimate(NamedTuple):
    """What the autopilot knows of the vehicle, in the model frame (z up), at simulated time t.

    Immutable and typed like the frozen dataclasses elsewhere, but a NamedTuple: one is built every
    control step, and a tuple is built in a fraction of a frozen dataclass's time.
    """

    t: float
    """Simulated time, s."""
    xi: np.ndarray
    """Position relative to home, m."""
    xi_dot: np.ndarray
    """Velocity, m/s."""
    xi_ddot: np.ndarray
    """Acceleration, m/s^2."""
    eta: np.ndarray
    """Euler angles (phi, theta, psi), rad."""
    nu: np.ndarray
    """Body rates (p, q, r), rad/s."""
    t_us: int | None = None
    """The same simulated time in whole microseconds, when the source has it (the simulator link)."""
