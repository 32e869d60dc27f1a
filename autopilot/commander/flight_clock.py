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


_new_tuple = tuple.__new__
"""A NamedTuple from all its fields, without its constructor's argument handling (every control step)."""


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
        t_us = est.t_us
        if t_us is not None:
            self._last_t_us = t_us
            epoch = self._epoch_us
            if epoch is None:
                epoch = self._epoch_us = t_us
            t = (t_us - epoch) * 1e-6
            # est._replace(t=t) without its keyword machinery (this runs every control step).
            est = _new_tuple(type(est), (t, *est[1:]))
        else:
            t = est.t
        t_prev = self._t_prev
        if t_prev is None:
            dt = FIRST_STEP_S
        else:
            gap = t - t_prev
            dt = 1e-6 if 1e-6 > gap else gap  # max(gap, 1e-6), NaN included, without the builtin's call
        self._t_prev = t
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
