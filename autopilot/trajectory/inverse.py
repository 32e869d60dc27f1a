"""Inverse dynamics of Section 5: accelerations to angles and thrust (Eq. 25-27), then to rotor speeds.

``angles_and_thrust`` is Eq. 26 (with ERRATA E8: the phi denominator is |d + g e_z|);
``drag_compensated`` is Eq. 27; ``feedforward_rotor_speeds`` runs the whole open-loop chain of the
paper's Section 5.1 example on a sampled trajectory: Eq. 26-27 -> angles -> rates and accelerations
by numerical differentiation -> body torques (inverse of Eq. 20, ERRATA E7) -> Eq. 24.
Pure computation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from autopilot.control.allocation import allocate_batch
from autopilot.control.thrust_vector import eq26
from quadcore.model.equations import body_torque_for
from quadcore.model.params import VehicleParams

@njit(cache=True, error_model="numpy")
def _eq26_rows(d: np.ndarray, psi: np.ndarray, g: float, m: float) -> np.ndarray:
    """Eq. 26 for each row of d (N, 3) with yaw psi (N,): an (N, 3) array of (phi, theta, T)."""
    out = np.empty((d.shape[0], 3))
    for i in range(d.shape[0]):
        out[i, 0], out[i, 1], out[i, 2] = eq26(d[i, 0], d[i, 1], d[i, 2], psi[i], g, m)
    return out


def angles_and_thrust(d: np.ndarray, psi: float, p: VehicleParams) -> tuple[float, float, float]:
    """(phi, theta, T) in rad, rad, N that produce the acceleration term d = (d_x, d_y, d_z) (m/s^2) at yaw psi (Eq. 26)."""
    d = np.asarray(d, dtype=float)
    if d.shape != (3,) or not (np.all(np.isfinite(d)) and math.isfinite(psi)):
        raise ValueError(f"angles_and_thrust: d must be a finite 3-vector and psi finite, got {d!r}, {psi!r}")
    return eq26(float(d[0]), float(d[1]), float(d[2]), float(psi), p.g, p.m)


def drag_compensated(acc: np.ndarray, vel: np.ndarray, p: VehicleParams) -> np.ndarray:
    """d = xi_ddot + A xi_dot / m (Eq. 27), m/s^2; acc and vel of shape (3,) or (N, 3)."""
    acc = np.asarray(acc, dtype=float)
    vel = np.asarray(vel, dtype=float)
    if acc.shape != vel.shape or acc.shape[-1] != 3:
        raise ValueError(f"drag_compensated: acc and vel must both be (3,) or (N, 3), got {acc.shape}, {vel.shape}")
    return acc + np.array([p.Ax, p.Ay, p.Az]) * vel / p.m  # Eq. 27


@dataclass(frozen=True)
class FeedForward:
    """Open-loop rotor commands for a sampled trajectory and the intermediate quantities, N samples."""

    t: np.ndarray
    """Sample times, s (N,)."""
    eta: np.ndarray
    """Planned Euler angles (phi, theta, psi), rad (N, 3)."""
    eta_dot: np.ndarray
    """Their rates, rad/s (N, 3)."""
    eta_ddot: np.ndarray
    """Their accelerations, rad/s^2 (N, 3)."""
    T: np.ndarray
    """Thrust, N (N,)."""
    tau: np.ndarray
    """Body torques, N m (N, 3), before allocation."""
    w: np.ndarray
    """Rotor speeds, rad/s (N, 4), after allocation into [0, w_max]."""
    saturated: np.ndarray
    """(N,) bool: samples whose thrust/torques were not feasible and were reduced by the allocation."""

    @property
    def feasible(self) -> bool:
        """True if every sample was allocated exactly."""
        return not bool(self.saturated.any())


def feedforward_rotor_speeds(
    t: np.ndarray, acc: np.ndarray, vel: np.ndarray, psi: np.ndarray, p: VehicleParams
) -> FeedForward:
    """Rotor speeds that fly the planned (acc, vel, psi) open loop, as in the example of Section 5.1.

    t: (N,) uniformly spaced times (s), N >= 3; acc, vel: (N, 3) planned xi_ddot (m/s^2), xi_dot (m/s);
    psi: (N,) planned yaw (rad). The angle rates and accelerations are central differences
    (``np.gradient``, second-order also at the ends) of the angles, and again of the rates: the
    paper's "simple derivation"; the error is O(dt^2) and its own trajectory is smooth enough for that.
    """
    t = np.asarray(t, dtype=float).reshape(-1)
    acc = np.asarray(acc, dtype=float)
    vel = np.asarray(vel, dtype=float)
    psi = np.asarray(psi, dtype=float).reshape(-1)
    n = t.shape[0]
    if n < 3:
        raise ValueError(f"feedforward_rotor_speeds: need at least 3 samples, got {n}")
    if acc.shape != (n, 3) or vel.shape != (n, 3) or psi.shape != (n,):
        raise ValueError(
            f"feedforward_rotor_speeds: expected acc, vel (N, 3) and psi (N,) with N = {n}, "
            f"got {acc.shape}, {vel.shape}, {psi.shape}"
        )
    if not all(np.all(np.isfinite(x)) for x in (t, acc, vel, psi)):
        raise ValueError("feedforward_rotor_speeds: inputs must be finite")
    steps = np.diff(t)
    dt = float(steps.mean())
    if not (dt > 0.0 and np.allclose(steps, dt, rtol=1e-6, atol=0.0)):
        raise ValueError("feedforward_rotor_speeds: t must be increasing with a uniform step")
    d = drag_compensated(acc, vel, p)  # Eq. 27
    rows = _eq26_rows(np.ascontiguousarray(d), psi, p.g, p.m)  # Eq. 26
    T = rows[:, 2]
    eta = np.stack([rows[:, 0], rows[:, 1], psi], axis=1)
    eta_dot = np.gradient(eta, dt, axis=0, edge_order=2)
    eta_ddot = np.gradient(eta_dot, dt, axis=0, edge_order=2)
    tau = np.empty((n, 3))
    for i in range(n):
        tau[i] = body_torque_for(eta[i], eta_dot[i], eta_ddot[i], p.Ixx, p.Iyy, p.Izz)  # Eq. 20 inverted, E7
    alloc = allocate_batch(T, tau, p)  # Eq. 24
    return FeedForward(t, eta, eta_dot, eta_ddot, T, tau, alloc.w, alloc.saturated)
