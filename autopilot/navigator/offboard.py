"""The offboard setpoint stream: the latest setpoint (as the offboard task) and when it came."""

from __future__ import annotations

import math

import numpy as np

from autopilot.tasks.offboard import Offboard


class OffboardSetpoints:
    """Setpoints from a script (SET_POSITION_TARGET_LOCAL_NED) and their times on both clocks."""

    def __init__(self) -> None:
        self.task: Offboard | None = None
        """The task that follows them, from the first setpoint on (None: none since the last loss)."""
        self.sim_t = -math.inf
        """Flight time of the last setpoint, s."""
        self.wall_t = -math.inf
        """Wall time of the last setpoint, s."""

    def receive(self, pos: np.ndarray | None, vel: np.ndarray | None, psi: float | None, start: np.ndarray,
                start_psi: float, sim_t: float, wall_t: float) -> None:
        """A setpoint (model frame, m, m/s, rad; None: not given) at flight time sim_t and wall time
        wall_t, s. The first one after a loss starts from ``start`` and ``start_psi``."""
        if self.task is None:
            self.task = Offboard(start, start_psi)
        self.task.set(pos, vel, psi)
        self.wall_t = wall_t
        self.sim_t = sim_t

    def stale(self, sim_now: float, wall_now: float | None, timeout: float) -> bool:
        """Older than ``timeout``, s, on the flight clock and on the wall clock (None: no wall clock)."""
        wall_stale = wall_now is None or wall_now - self.wall_t > timeout
        return self.sim_stale(sim_now, timeout) and wall_stale

    def sim_stale(self, sim_now: float, timeout: float) -> bool:
        """Older than ``timeout``, s, in flight time alone."""
        return sim_now - self.sim_t > timeout

    def clear(self) -> None:
        """Lost: the next stream starts from where the vehicle is then."""
        self.task = None

    def shift(self, dt: float) -> None:
        """The flight clock restarted ``dt`` s later: the last setpoint's time moves back with it."""
        self.sim_t -= dt
