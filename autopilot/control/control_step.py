"""The compiled control step: estimate and reference to a feasible rotor command, in one Numba call.

Euler-angle rates from the body rates (Eq. 4), the integrated PD controller (Eq. 29 -> 26 -> 30,
``integrated_pd.integrated_pd_update``) and the feasible allocation (Eq. 24,
``allocation.allocate_one``): the same compiled functions ``IntegratedPD.update`` and ``allocate``
run, composed so that a 250 Hz step crosses from Python into compiled code once. Every crossing
costs about a microsecond of argument checking and every array handed back half a microsecond, so
the rotor speeds are written into an array the caller made and the rest comes back as floats.
Bit for bit the computation of the uncompiled step it replaces: the same operations in the same
order, and the same libm sin/cos/tan.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from autopilot.control.allocation import allocate_one
from autopilot.control.integrated_pd import (
    GAINS_SIZE,
    NONFINITE_D,
    O_T,
    O_TAU,
    OUT_SIZE,
    V_B,
    V_K,
    V_L,
    V_WMAX,
    VEHICLE_SIZE,
    IntegratedPD,
    check_dt,
    integrated_pd_update,
    nonfinite_d_error,
)

NONFINITE_ALLOCATION = 2
"""Return code of ``step_kernel``: the thrust or a torque is not finite (no allocation made)."""
BAD_DT = 3
"""Return code of ``step_kernel``: dt is not a positive number of seconds (nothing done; ``check_dt``'s error)."""


_new_tuple = tuple.__new__
"""A NamedTuple from all its fields, without its constructor's argument handling (every control step)."""


class StepResult(NamedTuple):
    """One control step's rotor command and how feasible the controller's request was (``Allocation``'s
    fields the flight step uses; a NamedTuple: one is made every control step)."""

    w: np.ndarray
    """Rotor speeds, rad/s, shape (4,), each in [0, w_max]."""
    T: float
    """Achieved total thrust, N (Eq. 7 of w)."""
    T_requested: float
    """Thrust the controller asked for, N."""
    saturated: bool
    """True if the request was not feasible and something was given up."""
    yaw_scale: float
    """Fraction of the requested yaw torque achieved, in [0, 1]."""
    roll_pitch_scale: float
    """Fraction of the requested roll/pitch torque vector achieved, in [0, 1]."""
    thrust_clipped: bool
    """True if the requested thrust itself was outside [0, 4 k w_max^2]."""


@njit(cache=True, error_model="numpy")
def euler_rates(phi: float, theta: float, p: float, q: float, r: float) -> tuple[float, float, float]:
    """eta_dot = W_eta^-1 nu (Eq. 4) on floats: (phi_dot, theta_dot, psi_dot), rad/s, from the body rates."""
    sph, cph, cth, tth = math.sin(phi), math.cos(phi), math.cos(theta), math.tan(theta)
    return (p + (sph * q + cph * r) * tth, cph * q - sph * r, (sph * q + cph * r) / cth)  # Eq. 4 (ERRATA E3)


@njit(cache=True, error_model="numpy")
def step_kernel(dt, xi, xi_dot, xi_ddot, eta, nu, pos, vel, acc, psi_d, memory, work, w):
    """Eq. 4 -> integrated PD -> Eq. 24, the rotor speeds into ``w``: (code, T, T_requested, saturated,
    yaw_scale, roll_pitch_scale, thrust_clipped); code 0, BAD_DT, NONFINITE_D or NONFINITE_ALLOCATION.

    ``memory`` is ``IntegratedPD.memory`` (gains, state), ``work`` is ``ControlStep.work`` (vehicle, out):
    two array arguments for four, since a compiled call pays per array."""
    if not (dt > 0.0 and math.isfinite(dt)):  # check_dt's test, before anything changes
        return BAD_DT, 0.0, 0.0, True, 0.0, 0.0, True
    gains, state = memory[:GAINS_SIZE], memory[GAINS_SIZE:]
    veh, out = work[:VEHICLE_SIZE], work[VEHICLE_SIZE:]
    dphi, dtheta, dpsi = euler_rates(eta[0], eta[1], nu[0], nu[1], nu[2])  # Eq. 4
    code = integrated_pd_update(dt, xi, xi_dot, xi_ddot, eta, dphi, dtheta, dpsi, pos, vel, acc, psi_d, 0.0,
                                gains, veh, state, out)  # fmt: skip
    T, t0, t1, t2 = out[O_T], out[O_TAU], out[O_TAU + 1], out[O_TAU + 2]
    if code == 0 and not (math.isfinite(T) and math.isfinite(t0) and math.isfinite(t1) and math.isfinite(t2)):
        code = NONFINITE_ALLOCATION
    if code != 0:
        return code, 0.0, T, True, 0.0, 0.0, True
    speeds, T_ach, _, s_yaw, s_rp, clipped = allocate_one(T, t0, t1, t2, veh[V_K], veh[V_L], veh[V_B], veh[V_WMAX])
    w[:] = speeds  # Eq. 24
    return 0, T_ach, T, clipped or s_yaw < 1.0 or s_rp < 1.0, s_yaw, s_rp, clipped


class ControlStep:
    """The controller (``IntegratedPD``: gains and state) and the vehicle model, as the compiled step reads them."""

    def __init__(self, pd: IntegratedPD, vehicle: np.ndarray):
        self.pd = pd
        self.work = np.empty(VEHICLE_SIZE + OUT_SIZE)
        """The vehicle, then the compiled step's scratch output, in one array (``step_kernel``'s ``work``)."""
        self.vehicle = self.work[:VEHICLE_SIZE]
        """``integrated_pd.pack_vehicle`` of the vehicle model the autopilot believes (a view of ``work``)."""
        self.vehicle[:] = vehicle
        self.out = self.work[VEHICLE_SIZE:]
        """The compiled step's scratch output (the PD's command, for the error messages; a view of ``work``)."""

    def __call__(self, dt: float, xi, xi_dot, xi_ddot, eta, nu, pos, vel, acc, psi_d: float) -> StepResult:
        """One step of dt seconds: the estimate (m, m/s, m/s^2, rad, body rates rad/s) and the reference
        (3-tuples pos, vel, acc in m, m/s, m/s^2; yaw rad) -> the feasible allocation of the PD's command.

        Raises ValueError as ``IntegratedPD.update`` (bad dt, non-finite command) and ``allocate``
        (non-finite thrust or torques) do.
        """
        w = np.empty(4)
        result = step_kernel(dt, xi, xi_dot, xi_ddot, eta, nu, pos, vel, acc, psi_d, self.pd.memory, self.work, w)
        if result[0]:
            self.fail(result, dt)
        return _new_tuple(StepResult, (w, *result[1:]))

    def fail(self, result: tuple, dt: float) -> None:
        """Raise the ValueError the compiled step's code (``result[0]``, not 0) stands for, for a step of dt s."""
        code, _, T_requested, *_ = result
        out = self.out
        if code == BAD_DT:
            check_dt(dt)  # raises: the kernel's test is check_dt's
        if code == NONFINITE_D:
            raise nonfinite_d_error(out)
        tau = out[O_TAU : O_TAU + 3]
        raise ValueError(f"allocate: thrust and torques must be finite, got T = {T_requested!r}, tau = {tau!r}")
