"""The flight step on a Goto leg: the leg's jounce reference and the control step in one compiled call.

``trajectory`` (references) and ``control`` (controllers) do not import each other
(tests/test_layering.py); the flight step, above both, joins them here. On a leg the reference
``Leg.motion(t)`` (the jounce profile, Eq. 28, and its projection on the leg) and the control step
(Eq. 4, 29 -> 26 -> 30, 24: ``control.control_step``) are one crossing into compiled code instead of
two, with no reference tuples in between: the same operations in the same order, so the same bits.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from autopilot.control.control_step import ControlStep, StepResult, step_kernel
from autopilot.trajectory.jounce import Leg, leg_motion


_new_tuple = tuple.__new__
"""A NamedTuple from all its fields, without its constructor's argument handling (every control step)."""


@njit(cache=True, error_model="numpy")
def _step_on_leg(dt, xi, xi_dot, xi_ddot, eta, nu, t, table, psi_d, memory, work, w):
    pos, vel, acc = leg_motion(t, table)
    return step_kernel(dt, xi, xi_dot, xi_ddot, eta, nu, pos, vel, acc, psi_d, memory, work, w)


def step_on_leg(control: ControlStep, dt: float, xi, xi_dot, xi_ddot, eta, nu, t: float, leg: Leg,
                psi_d: float) -> StepResult:
    """``control(dt, ..., *leg.motion(t), psi_d)``: the control step with the leg's reference at t (s)."""
    if t >= leg.t_end:  # at rest at its end: Leg.motion's constant reference, no profile to evaluate
        pos, vel, acc = leg.motion(t)
        return control(dt, xi, xi_dot, xi_ddot, eta, nu, pos, vel, acc, psi_d)
    w = np.empty(4)
    result = _step_on_leg(dt, xi, xi_dot, xi_ddot, eta, nu, t, leg.motion_table, psi_d, control.pd.memory,
                          control.work, w)  # fmt: skip
    if result[0]:
        control.fail(result, dt)
    return _new_tuple(StepResult, (w, *result[1:]))
