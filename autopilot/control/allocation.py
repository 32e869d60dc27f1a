"""Control allocation: thrust and body torques to rotor speeds (Eq. 24) with saturation handling.

``rotor_speeds_squared`` is Eq. 24 as printed: it inverts Eq. 7-8 exactly but may ask for negative
or too large squared speeds. ``allocate`` returns the "best feasible torques" the paper's Section
5.2 asks for: every rotor in [0, w_max], thrust and roll/pitch torque kept exactly whenever
possible, yaw torque given up first (it is the weakest and least urgent axis), then roll/pitch
scaled as a vector (direction kept), and thrust clipped only if it is itself out of range.
Pure computation, vectorised over a batch in ``allocate_batch``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit

from quadcore.model.params import VehicleParams

# Per-rotor coefficients of Eq. 24: w_i^2 = T/(4k) + ROLL_i tau_phi/(2kl) + PITCH_i tau_theta/(2kl) + YAW_i tau_psi/(4b)
_ROLL = np.array([0.0, -1.0, 0.0, 1.0])
_PITCH = np.array([-1.0, 0.0, 1.0, 0.0])
_YAW = np.array([-1.0, 1.0, -1.0, 1.0])  # ERRATA E1 sign pattern


def rotor_speeds_squared(T: float, tau: np.ndarray, p: VehicleParams) -> np.ndarray:
    """Squared rotor speeds w_i^2 (rad^2/s^2) of Eq. 24; entries may be negative or above w_max^2."""
    tau = np.asarray(tau, dtype=float)
    return np.array(
        [
            T / (4 * p.k) - tau[1] / (2 * p.k * p.l) - tau[2] / (4 * p.b),  # Eq. 24
            T / (4 * p.k) - tau[0] / (2 * p.k * p.l) + tau[2] / (4 * p.b),
            T / (4 * p.k) + tau[1] / (2 * p.k * p.l) - tau[2] / (4 * p.b),
            T / (4 * p.k) + tau[0] / (2 * p.k * p.l) + tau[2] / (4 * p.b),
        ]
    )


class Allocation(NamedTuple):
    """A feasible rotor command and what it achieves (a NamedTuple: one is made every control step)."""

    w: np.ndarray
    """Rotor speeds, rad/s, shape (4,), each in [0, w_max]."""
    T: float
    """Achieved total thrust, N (Eq. 7 of w)."""
    tau: np.ndarray
    """Achieved body torques (tau_phi, tau_theta, tau_psi), N m (Eq. 8 of w)."""
    T_requested: float
    """Requested thrust, N."""
    tau_requested: np.ndarray
    """Requested body torques, N m."""
    saturated: bool
    """True if the request was not feasible and something was given up."""
    yaw_scale: float
    """Fraction of the requested yaw torque achieved, in [0, 1] (1 = full yaw)."""
    roll_pitch_scale: float
    """Fraction of the requested roll/pitch torque vector achieved, in [0, 1]."""
    thrust_clipped: bool
    """True if the requested thrust itself was outside [0, 4 k w_max^2]."""


@dataclass(frozen=True)
class BatchAllocation:
    """``allocate_batch`` result: the fields of ``Allocation`` with a leading batch axis N."""

    w: np.ndarray
    """Rotor speeds, rad/s, (N, 4)."""
    T: np.ndarray
    """Achieved thrust, N, (N,)."""
    tau: np.ndarray
    """Achieved torques, N m, (N, 3)."""
    saturated: np.ndarray
    """(N,) bool."""
    yaw_scale: np.ndarray
    """(N,) in [0, 1]."""
    roll_pitch_scale: np.ndarray
    """(N,) in [0, 1]."""
    thrust_clipped: np.ndarray
    """(N,) bool."""


@njit(cache=True, error_model="numpy")
def _scale_interval(base: np.ndarray, delta: np.ndarray, upper: float) -> tuple[float, float]:
    """The interval [lo, hi] of s with 0 <= base + s delta <= upper for every rotor (lo > hi: none).

    Each rotor's squared speed is linear in s, so the bounds are exact.
    """
    lo, hi = -np.inf, np.inf
    for i in range(4):
        if delta[i] > 0.0:
            lo = max(lo, -base[i] / delta[i])
            hi = min(hi, (upper - base[i]) / delta[i])
        elif delta[i] < 0.0:
            lo = max(lo, (upper - base[i]) / delta[i])
            hi = min(hi, -base[i] / delta[i])
        elif not 0.0 <= base[i] <= upper:
            return np.inf, -np.inf
    return lo, hi


@njit(cache=True, error_model="numpy")
def allocate_one(T, tau_phi, tau_theta, tau_psi, k, l, b, w_max):  # noqa: E741
    """The allocation of ``allocate``: (w (4,), T, tau (3,), yaw_scale, roll_pitch_scale, thrust_clipped)."""
    upper = w_max * w_max
    T_ach = min(max(T, 0.0), 4.0 * k * upper)
    base = np.empty(4)
    rp = np.empty(4)
    yaw = np.empty(4)
    exact = True
    for i in range(4):
        base[i] = T_ach / (4.0 * k)  # Eq. 24, thrust part
        rp[i] = (_ROLL[i] * tau_phi + _PITCH[i] * tau_theta) / (2.0 * k * l)  # Eq. 24, roll/pitch part
        yaw[i] = _YAW[i] * tau_psi / (4.0 * b)  # Eq. 24, yaw part
        exact = exact and 0.0 <= base[i] + rp[i] + yaw[i] <= upper
    s_rp, s_yaw = 1.0, 1.0
    if not exact:
        # Full roll/pitch with the largest yaw fraction in [0, 1] that fits (yaw may be what makes it fit).
        lo, hi = _scale_interval(base + rp, yaw, upper)
        lo, hi = max(lo, 0.0), min(hi, 1.0)
        if lo <= hi:
            s_yaw = hi
        else:
            # Not even yaw 0 fits: the largest roll/pitch vector at this thrust, then what yaw is left.
            s_rp = max(min(_scale_interval(base, rp, upper)[1], 1.0), 0.0)
            s_yaw = max(min(_scale_interval(base + s_rp * rp, yaw, upper)[1], 1.0), 0.0)
    u = np.empty(4)
    for i in range(4):
        u[i] = min(max(base[i] + s_rp * rp[i] + s_yaw * yaw[i], 0.0), upper)  # the clip only removes rounding
    tau = np.empty(3)
    tau[0] = l * k * (-u[1] + u[3])  # Eq. 8
    tau[1] = l * k * (-u[0] + u[2])
    tau[2] = b * (-u[0] + u[1] - u[2] + u[3])  # ERRATA E1
    return np.sqrt(u), k * (u[0] + u[1] + u[2] + u[3]), tau, s_yaw, s_rp, T_ach != T  # Eq. 7


@njit(cache=True, error_model="numpy")
def _allocate_rows(T, tau, k, l, b, w_max, w, T_out, tau_out, scales, clipped):  # noqa: E741
    """``allocate_one`` for each row of (T, tau), into the output arrays."""
    for n in range(T.shape[0]):
        w_n, T_n, tau_n, s_yaw, s_rp, clip_n = allocate_one(T[n], tau[n, 0], tau[n, 1], tau[n, 2], k, l, b, w_max)
        w[n] = w_n
        T_out[n] = T_n
        tau_out[n] = tau_n
        scales[n, 0] = s_yaw
        scales[n, 1] = s_rp
        clipped[n] = clip_n


def allocate_batch(T: np.ndarray, tau: np.ndarray, p: VehicleParams) -> BatchAllocation:
    """``allocate`` for N requests at once: T shape (N,), tau shape (N, 3)."""
    T = np.ascontiguousarray(T, dtype=float).reshape(-1)
    tau = np.ascontiguousarray(tau, dtype=float).reshape(-1, 3)
    if T.shape[0] != tau.shape[0]:
        raise ValueError(f"allocate: {T.shape[0]} thrusts but {tau.shape[0]} torque vectors")
    if not (np.all(np.isfinite(T)) and np.all(np.isfinite(tau))):
        raise ValueError("allocate: thrust and torques must be finite (a controller produced NaN or infinity)")
    n = T.shape[0]
    w, T_out, tau_out = np.empty((n, 4)), np.empty(n), np.empty((n, 3))
    scales, clipped = np.empty((n, 2)), np.empty(n, dtype=np.bool_)
    _allocate_rows(T, tau, p.k, p.l, p.b, p.w_max, w, T_out, tau_out, scales, clipped)
    saturated = clipped | (scales[:, 0] < 1.0) | (scales[:, 1] < 1.0)
    return BatchAllocation(w, T_out, tau_out, saturated, scales[:, 0], scales[:, 1], clipped)


def allocate(T: float, tau: np.ndarray, p: VehicleParams) -> Allocation:
    """Feasible rotor speeds for thrust T (N) and body torques tau (N m), priority thrust > roll/pitch > yaw.

    Feasible requests are returned as Eq. 24 gives them. Otherwise: thrust is clipped into
    [0, 4 k w_max^2] if it is out of range; then the yaw torque is scaled by the largest factor in
    [0, 1] that makes the request feasible with full thrust and roll/pitch; if none does, the
    roll/pitch torque vector is scaled by the largest feasible factor (yaw 0, thrust kept; its
    direction is kept) and yaw gets the largest factor the remaining headroom allows.
    Raises ValueError on non-finite input.
    """
    tau = np.asarray(tau, dtype=float)
    if tau.shape != (3,):
        raise ValueError(f"allocate: tau must have 3 components, got shape {tau.shape}")
    T = float(T)
    t0, t1, t2 = float(tau[0]), float(tau[1]), float(tau[2])
    if not all(math.isfinite(v) for v in (T, t0, t1, t2)):
        raise ValueError(f"allocate: thrust and torques must be finite, got T = {T!r}, tau = {tau!r}")
    w, T_ach, tau_ach, s_yaw, s_rp, clipped = allocate_one(T, t0, t1, t2, p.k, p.l, p.b, p.w_max)
    return Allocation(
        w=w,
        T=T_ach,
        tau=tau_ach,
        T_requested=T,
        tau_requested=tau.copy(),
        saturated=bool(clipped or s_yaw < 1.0 or s_rp < 1.0),
        yaw_scale=s_yaw,
        roll_pitch_scale=s_rp,
        thrust_clipped=bool(clipped),
    )
