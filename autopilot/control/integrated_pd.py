"""The integrated PD trajectory controller of Section 5.2 (Eq. 29-30, Table 3), with mission extensions.

One update: Eq. 29 turns position, velocity and acceleration errors into the acceleration term d;
Eq. 26 (ERRATA E8) turns d into commanded angles phi_c, theta_c and thrust T; Eq. 30 turns the
angle errors into body torques. The caller allocates (T, tau) to rotors (``allocation.allocate``).

Choices the paper leaves open (documented here, tested in tests/test_control.py):
- The commanded angle rates of Eq. 30 are the backward difference of the commanded angles over
  the update interval dt (zero on the first update after ``reset``).
- Eq. 26 is evaluated at the measured yaw, so the tilt is resolved in the vehicle's actual heading
  (identical to using psi_d when the yaw loop tracks, as in the paper's example).
- The yaw error psi_d - psi is wrapped to (-pi, pi], so a heading change takes the short way.

ERRATA Q2: Eq. 29's K_DD term needs the current acceleration, but a sampled loop only knows the
acceleration produced by the previous command. Then d_k ~ u_k - K_DD d_(k-1) (exactly so in z,
where the thrust acts at once): with K_DD = 1 (Table 3) this step-to-step mode has its pole at
z = -1. Measured with quadcore.model.quadmodel.QuadModel: at the paper's dt = 1e-4 s it does not decay and grows slowly
(2 % in 0.2 s; the paper example still stays within 8 cm and ends 1.3 cm off after 10 s); at a
250 Hz control rate it grows about 1.7x every 5 s and, with a steady push, runs away until the vehicle falls.
K_DD = 0.9 already damps it (> 1000x in 100 steps). Use K_DD < 1 for flight.

ERRATA Q1: with the printed K_y_P = 8.55 the loop is unstable as soon as y has to move (3.5 m off
10 s into the paper's profile flown along y); 1.85, as for x and z, tracks like x.

Extensions, all off by default (the paper's behaviour): an integral term on the position error
(Eq. 22's I term) with a clamped integral (anti-windup), and likewise on the roll and pitch errors
of Eq. 30 (for torques the model does not know of); the planned d = xi_ddot_d + A xi_dot_d / m
of Eq. 27 added to Eq. 29's output (feed-forward); a tilt limit on phi_c and theta_c.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import NamedTuple

import numpy as np

from autopilot.control.thrust_vector import eq26, thrust_along
from quadcore.frames import wrap_pi
from quadcore.model.params import VehicleParams


@dataclass(frozen=True)
class IntegratedPDGains:
    """Gains of Eq. 29-30 (Table 3) and the mission extensions."""

    K_x_P: float = 1.85
    """x position gain, 1/s^2 (m/s^2 of d per m)."""
    K_x_D: float = 0.75
    """x velocity gain, 1/s."""
    K_x_DD: float = 1.00
    """x acceleration gain, dimensionless (see ERRATA Q2)."""
    K_y_P: float = 8.55
    """y position gain, 1/s^2. ERRATA Q1: printed value kept; possibly a typo for 1.85."""
    K_y_D: float = 0.75
    """y velocity gain, 1/s."""
    K_y_DD: float = 1.00
    """y acceleration gain, dimensionless."""
    K_z_P: float = 1.85
    """z position gain, 1/s^2."""
    K_z_D: float = 0.75
    """z velocity gain, 1/s."""
    K_z_DD: float = 1.00
    """z acceleration gain, dimensionless."""
    K_phi_P: float = 3.00
    """Roll gain of Eq. 30, 1/s^2 (rad/s^2 per rad; multiplied by Ixx)."""
    K_phi_D: float = 0.75
    """Roll rate gain, 1/s."""
    K_theta_P: float = 3.00
    """Pitch gain, 1/s^2."""
    K_theta_D: float = 0.75
    """Pitch rate gain, 1/s."""
    K_psi_P: float = 3.00
    """Yaw gain, 1/s^2."""
    K_psi_D: float = 0.75
    """Yaw rate gain, 1/s."""
    K_I: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Integral gains on the x, y, z position error, 1/s^3 (m/s^2 per m s). 0 = the paper's PD."""
    integral_limit: float = 5.0
    """Anti-windup clamp on each axis' position-error integral, m s: the integral term supplies at
    most K_I * integral_limit m/s^2 (size it to the largest steady force / mass to be rejected)."""
    K_att_I: float = 0.0
    """Integral gain on the roll and pitch errors of Eq. 30, 1/s^3 (Eq. 22's I term). 0 = the paper.
    It takes up a steady torque the model does not know of (a weak rotor, an offset centre of mass)."""
    att_integral_limit: float = 2.0
    """Anti-windup clamp on each of the roll and pitch error integrals, rad s."""
    feedforward: bool = False
    """Add the planned d = xi_ddot_d + A xi_dot_d / m (Eq. 27) to Eq. 29's output."""
    tilt_max: float = math.pi / 2
    """Limit on |phi_c| and |theta_c|, rad; pi/2 = no limit (the paper)."""

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "feedforward":
                if not isinstance(v, bool):
                    raise ValueError(f"IntegratedPDGains.feedforward must be a bool, got {v!r}")
                continue
            values = tuple(v) if f.name == "K_I" else (v,)
            if f.name == "K_I" and len(values) != 3:
                raise ValueError(f"IntegratedPDGains.K_I must have 3 components (x, y, z), got {v!r}")
            for x in values:
                if isinstance(x, bool) or not (isinstance(x, (int, float)) and math.isfinite(x) and x >= 0.0):
                    raise ValueError(f"IntegratedPDGains.{f.name} must be finite and >= 0, got {v!r}")
        if not 0.0 < self.tilt_max <= math.pi / 2:
            raise ValueError(f"IntegratedPDGains.tilt_max must be in (0, pi/2] rad, got {self.tilt_max!r}")
        object.__setattr__(self, "K_I", tuple(float(x) for x in self.K_I))

    def vectors(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(K_P, K_D, K_DD, K_I) as (x, y, z) arrays."""
        return (
            np.array([self.K_x_P, self.K_y_P, self.K_z_P]),
            np.array([self.K_x_D, self.K_y_D, self.K_z_D]),
            np.array([self.K_x_DD, self.K_y_DD, self.K_z_DD]),
            np.array(self.K_I),
        )


class ControlOutput(NamedTuple):
    """One update's commands (a NamedTuple: one is made every control step)."""

    T: float
    """Thrust, N."""
    tau: np.ndarray
    """Body torques (tau_phi, tau_theta, tau_psi), N m (Eq. 30)."""
    phi_c: float
    """Commanded roll, rad."""
    theta_c: float
    """Commanded pitch, rad."""
    d: np.ndarray
    """Acceleration term of Eq. 29 (plus integral and feed-forward), m/s^2."""
    phi_c_dot: float = 0.0
    """Commanded roll rate used in Eq. 30 (backward difference), rad/s."""
    theta_c_dot: float = 0.0
    """Commanded pitch rate used in Eq. 30, rad/s."""


def _floats(v) -> list[float]:
    """A 3-vector as Python floats (arithmetic on NumPy scalars is several times slower)."""
    return v.tolist() if isinstance(v, np.ndarray) else [float(c) for c in v]


class IntegratedPD:
    """Eq. 29 -> Eq. 26 -> Eq. 30, with the state the paper's equations imply: previous commanded angles
    (for the angle-rate command) and the position-error integral."""

    def __init__(self, gains: IntegratedPDGains = IntegratedPDGains()):
        self.gains = gains
        self.reset()

    @property
    def gains(self) -> IntegratedPDGains:
        return self._gains

    @gains.setter
    def gains(self, value: IntegratedPDGains) -> None:
        """New gains take effect at the next update; the controller's state is kept (no bump)."""
        if not isinstance(value, IntegratedPDGains):
            raise TypeError(f"gains must be IntegratedPDGains, got {type(value).__name__}")
        self._gains = value
        # Plain floats: the update runs at 250 Hz, where NumPy's per-call overhead on 3-vectors dominates.
        self._axes = tuple(zip(*(v.tolist() for v in value.vectors())))  # per axis (K_P, K_D, K_DD, K_I)
        self._integrating = any(value.K_I)

    def reset(self) -> None:
        """Forget the integral and the previous commanded angles (e.g. at take-off or a mode change)."""
        self._integral = [0.0, 0.0, 0.0]
        self.att_integral = [0.0, 0.0]
        self._prev: tuple[float, float] | None = None

    def update(
        self,
        dt: float,
        xi: np.ndarray,
        xi_dot: np.ndarray,
        xi_ddot: np.ndarray,
        eta: np.ndarray,
        eta_dot: np.ndarray,
        ref_pos: np.ndarray,
        ref_vel: np.ndarray,
        ref_acc: np.ndarray,
        psi_d: float,
        psi_dot_d: float,
        p: VehicleParams,
    ) -> ControlOutput:
        """One control step of dt seconds: state (m, m/s, m/s^2, rad, rad/s) and reference -> thrust and torques."""
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ValueError(f"IntegratedPD.update: dt must be a positive number of seconds, got {dt!r}")
        g = self._gains
        pos, vel, acc = _floats(ref_pos), _floats(ref_vel), _floats(ref_acc)
        x, v, a = _floats(xi), _floats(xi_dot), _floats(xi_ddot)
        drag_per_mass = (p.Ax / p.m, p.Ay / p.m, p.Az / p.m)
        lim = g.integral_limit
        d = [0.0, 0.0, 0.0]
        for i, (kp, kd, kdd, ki) in enumerate(self._axes):
            e = pos[i] - x[i]
            di = kp * e + kd * (vel[i] - v[i]) + kdd * (acc[i] - a[i])  # Eq. 29
            if self._integrating:
                # Clamping anti-windup: the integral cannot store more than integral_limit (m s) per axis.
                self._integral[i] = min(max(self._integral[i] + e * dt, -lim), lim)
                di += ki * self._integral[i]
            if g.feedforward:
                di += acc[i] + drag_per_mass[i] * vel[i]  # Eq. 27 of the plan
            d[i] = di
        dx, dy, dz = d
        if not (math.isfinite(dx) and math.isfinite(dy) and math.isfinite(dz)):
            raise ValueError(f"IntegratedPD.update: non-finite acceleration command {d!r} (check the state and reference)")
        phi, theta, psi = _floats(eta)
        phi_c, theta_c, T = eq26(dx, dy, dz, psi, p.g, p.m)  # Eq. 26, ERRATA E8
        if abs(phi_c) > g.tilt_max or abs(theta_c) > g.tilt_max:
            phi_c = min(max(phi_c, -g.tilt_max), g.tilt_max)
            theta_c = min(max(theta_c, -g.tilt_max), g.tilt_max)
            T = thrust_along(dx, dy, dz, phi_c, theta_c, psi, p.m, p.g)  # Eq. 26's T at the limited attitude
        if self._prev is None:
            phi_c_dot = theta_c_dot = 0.0
        else:
            phi_c_dot = (phi_c - self._prev[0]) / dt
            theta_c_dot = (theta_c - self._prev[1]) / dt
        self._prev = (phi_c, theta_c)
        e_phi, e_theta = phi_c - phi, theta_c - theta
        i_phi = i_theta = 0.0
        if g.K_att_I > 0.0:
            lim = g.att_integral_limit
            ai = self.att_integral
            ai[0] = min(max(ai[0] + e_phi * dt, -lim), lim)
            ai[1] = min(max(ai[1] + e_theta * dt, -lim), lim)
            i_phi, i_theta = g.K_att_I * ai[0], g.K_att_I * ai[1]
        dphi, dtheta, dpsi = _floats(eta_dot)
        tau = np.array(
            [
                (g.K_phi_P * e_phi + i_phi + g.K_phi_D * (phi_c_dot - dphi)) * p.Ixx,  # Eq. 30 (+ Eq. 22's I)
                (g.K_theta_P * e_theta + i_theta + g.K_theta_D * (theta_c_dot - dtheta)) * p.Iyy,
                (g.K_psi_P * wrap_pi(psi_d - psi) + g.K_psi_D * (psi_dot_d - dpsi)) * p.Izz,
            ]
        )
        return ControlOutput(float(T), tau, phi_c, theta_c, np.array(d), phi_c_dot, theta_c_dot)

    @property
    def integral(self) -> np.ndarray:
        """The position-error integrals (x, y, z), m s."""
        return np.array(self._integral)
