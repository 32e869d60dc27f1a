"""The flight clock: the estimate's time counted from the last arming, in exact microseconds.

A ground station's arm command lands on whichever control step the wall clock lets it; counting
the flight's times from there, as integer microseconds, makes the flight after arming the same bit
for bit whenever it starts (at any speed-up), not just the same to rounding, which a chaotic closed
loop would amplify.
"""

from __future__ import annotations

from autopilot.estimation.estimate import Estimate

FIRST_STEP_S = 0.004
"""The control step, s, assumed for the very first step (there is no previous one)."""


class FlightClock:
    """Flight time, and the control step's dt, from the estimates' simulated microseconds."""

    def __init__(self) -> None:
        self._epoch_us: int | None = None
        self._last_t_us: int | None = None
        self._t_prev: float | None = None

    def on_step(self, est: Estimate) -> tuple[Estimate, float]:
        """The estimate on the flight clock, and the time since the previous step, s.

        An estimate without microseconds (in-process tests) keeps its own time.
        """
        if est.t_us is not None:
            self._last_t_us = est.t_us
            if self._epoch_us is None:
                self._epoch_us = est.t_us
            # est._replace(t=...) without its keyword machinery (this runs every control step).
            est = tuple.__new__(type(est), ((est.t_us - self._epoch_us) * 1e-6, *est[1:]))
        dt = FIRST_STEP_S if self._t_prev is None else max(est.t - self._t_prev, 1e-6)
        self._t_prev = est.t
        return est, dt

    def restart(self) -> float | None:
        """Arming: flight time restarts at 0 on the last step. Returns how far times kept on this
        clock must move back, s (None when no estimate with microseconds has come yet)."""
        if self._last_t_us is None or self._epoch_us is None:
            return None
        shift = (self._last_t_us - self._epoch_us) * 1e-6
        self._epoch_us = self._last_t_us
        if self._t_prev is not None:
            self._t_prev -= shift
        return shift
