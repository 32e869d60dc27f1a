"""The attitude-and-altitude PD controller of Section 4 (Eq. 23, Table 2).

It stabilises z and the three Euler angles; x and y are not controlled (the paper's point: the
vehicle drifts). ERRATA E12: the paper calls it PID, but Eq. 23 has no integral term.
Pure computation, no state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from quadcore.model.params import VehicleParams


@dataclass(frozen=True)
class StabilizationGains:
    """Gains of Eq. 23 (Table 2). Each torque is the gain times the inertia, so gains are per s^2 / per s."""

    K_z_P: float = 1.5
    """Altitude proportional gain, 1/s^2 (m/s^2 of commanded acceleration per m of error)."""
    K_z_D: float = 2.5
    """Altitude derivative gain, 1/s (m/s^2 per m/s)."""
    K_phi_P: float = 6.0
    """Roll proportional gain, 1/s^2 (rad/s^2 per rad)."""
    K_phi_D: float = 1.75
    """Roll derivative gain, 1/s (rad/s^2 per rad/s)."""
    K_theta_P: float = 6.0
    """Pitch proportional gain, 1/s^2."""
    K_theta_D: float = 1.75
    """Pitch derivative gain, 1/s."""
    K_psi_P: float = 6.0
    """Yaw proportional gain, 1/s^2."""
    K_psi_D: float = 1.75
    """Yaw derivative gain, 1/s."""

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0.0):
                raise ValueError(f"StabilizationGains.{f.name} must be a finite number >= 0, got {v!r}")


COS_FLOOR = 1e-2
"""Floor on C_phi C_theta in the thrust of Eq. 23, so that T stays finite near 90 deg of tilt."""


def stabilization_pd(
    z: float,
    z_dot: float,
    eta: np.ndarray,
    eta_dot: np.ndarray,
    p: VehicleParams,
    gains: StabilizationGains = StabilizationGains(),
    z_d: float = 0.0,
    z_dot_d: float = 0.0,
    eta_d=(0.0, 0.0, 0.0),
    eta_dot_d=(0.0, 0.0, 0.0),
) -> tuple[float, np.ndarray]:
    """Thrust T (N) and body torques tau (N m) of Eq. 23 for altitude z (m, up) and angles eta (rad).

    The thrust's 1/(C_phi C_theta) is floored at COS_FLOOR (beyond ~84 deg of combined tilt the
    paper's formula would ask for unbounded thrust); the allocation then caps it at 4 k w_max^2.
    """
    phi, theta, psi = (float(v) for v in eta)
    dphi, dtheta, dpsi = (float(v) for v in eta_dot)
    g = gains
    tilt = max(math.cos(phi) * math.cos(theta), COS_FLOOR)
    T = (p.g + g.K_z_D * (z_dot_d - z_dot) + g.K_z_P * (z_d - z)) * p.m / tilt  # Eq. 23
    tau = np.array(
        [
            (g.K_phi_D * (eta_dot_d[0] - dphi) + g.K_phi_P * (eta_d[0] - phi)) * p.Ixx,  # Eq. 23
            (g.K_theta_D * (eta_dot_d[1] - dtheta) + g.K_theta_P * (eta_d[1] - theta)) * p.Iyy,
            (g.K_psi_D * (eta_dot_d[2] - dpsi) + g.K_psi_P * (eta_d[2] - psi)) * p.Izz,
        ]
    )
    return float(T), tau
