"""The compiled control step: estimate and reference to a feasible rotor command, in one Numba call.

Euler-angle rates from the body rates (Eq. 4), the integrated PD controller (Eq. 29 -> 26 -> 30,
``integrated_pd.integrated_pd_update``) and the feasible allocation (Eq. 24,
``allocation.allocation_fields``): the same compiled functions ``IntegratedPD.update`` and ``allocate``
run, composed so that a 250 Hz step crosses from Python into compiled code once (every crossing
costs about a microsecond of argument checking). Bit for bit the computation of the uncompiled step
it replaces: the same operations in the same order, and the same libm sin/cos/tan.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from autopilot.control.allocation import Allocation, allocation_fields
from autopilot.control.integrated_pd import (
    NONFINITE_D,
    O_T,
    O_TAU,
    OUT_SIZE,
    V_B,
    V_K,
    V_L,
    V_WMAX,
    IntegratedPD,
    check_dt,
    integrated_pd_update,
    nonfinite_d_error,
)

NONFINITE_ALLOCATION = 2
"""Return code of ``_step``: the thrust or a torque is not finite (no allocation made)."""


@njit(cache=True, error_model="numpy")
def euler_rates(phi: float, theta: float, p: float, q: float, r: float) -> tuple[float, float, float]:
    """eta_dot = W_eta^-1 nu (Eq. 4) on floats: (phi_dot, theta_dot, psi_dot), rad/s, from the body rates."""
    sph, cph, cth, tth = math.sin(phi), math.cos(phi), math.cos(theta), math.tan(theta)
    return (p + (sph * q + cph * r) * tth, cph * q - sph * r, (sph * q + cph * r) / cth)  # Eq. 4 (ERRATA E3)


@njit(cache=True, error_model="numpy")
def _step(dt, xi, xi_dot, xi_ddot, eta, nu, pos, vel, acc, psi_d, gains, veh, state, out):
    """Eq. 4 -> integrated PD -> Eq. 24: (code, Allocation's fields); code 0, NONFINITE_D or NONFINITE_ALLOCATION."""
    dphi, dtheta, dpsi = euler_rates(eta[0], eta[1], nu[0], nu[1], nu[2])  # Eq. 4
    code = integrated_pd_update(dt, xi, xi_dot, xi_ddot, eta, dphi, dtheta, dpsi, pos, vel, acc, psi_d, 0.0,
                                gains, veh, state, out)  # fmt: skip
    T, t0, t1, t2 = out[O_T], out[O_TAU], out[O_TAU + 1], out[O_TAU + 2]
    tau_req = out[O_TAU : O_TAU + 3].copy()
    if code == 0 and not (math.isfinite(T) and math.isfinite(t0) and math.isfinite(t1) and math.isfinite(t2)):
        code = NONFINITE_ALLOCATION
    if code != 0:
        return code, (np.zeros(4), 0.0, np.zeros(3), 0.0, tau_req, True, 0.0, 0.0, True)
    return 0, allocation_fields(T, t0, t1, t2, tau_req, veh[V_K], veh[V_L], veh[V_B], veh[V_WMAX])  # Eq. 24


class ControlStep:
    """The controller (``IntegratedPD``: gains and state) and the vehicle model, as the compiled step reads them."""

    def __init__(self, pd: IntegratedPD, vehicle: np.ndarray):
        self.pd = pd
        self.vehicle = vehicle
        """``integrated_pd.pack_vehicle`` of the vehicle model the autopilot believes."""
        self._out = np.empty(OUT_SIZE)

    def __call__(self, dt: float, xi, xi_dot, xi_ddot, eta, nu, pos, vel, acc, psi_d: float) -> Allocation:
        """One step of dt seconds: the estimate (m, m/s, m/s^2, rad, body rates rad/s) and the reference
        (3-tuples pos, vel, acc in m, m/s, m/s^2; yaw rad) -> the feasible allocation of the PD's command.

        Raises ValueError as ``IntegratedPD.update`` (bad dt, non-finite command) and ``allocate``
        (non-finite thrust or torques) do.
        """
        check_dt(dt)
        pd = self.pd
        code, fields = _step(dt, xi, xi_dot, xi_ddot, eta, nu, pos, vel, acc, psi_d, pd.packed_gains, self.vehicle,
                             pd.state, self._out)  # fmt: skip
        if code == NONFINITE_D:
            raise nonfinite_d_error(self._out)
        if code == NONFINITE_ALLOCATION:
            T, tau = fields[3], fields[4]
            raise ValueError(f"allocate: thrust and torques must be finite, got T = {T!r}, tau = {tau!r}")
        return tuple.__new__(Allocation, fields)  # the kernel returns the fields in Allocation's order
