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
from numba import njit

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


# The compiled update takes the gains and the vehicle as flat float arrays (built once, when they
# change): a Numba call pays per argument, and attribute access on dataclasses is not compiled.
# Index layout of ``pack_gains``:
_KP, _KD, _KDD, _KI = 0, 3, 6, 9  # per axis x, y, z
_I_LIM, _PHI_P, _PHI_D, _THETA_P, _THETA_D, _PSI_P, _PSI_D, _ATT_I, _ATT_I_LIM, _FF, _TILT, _INTEGRATING = range(12, 24)
GAINS_SIZE = 24
# of ``pack_vehicle``:
V_M, V_G, V_AX, V_AY, V_AZ, V_IXX, V_IYY, V_IZZ, V_K, V_L, V_B, V_WMAX = range(12)
VEHICLE_SIZE = 12
# of the controller state (``IntegratedPD.state``):
# position-error integral (3), roll and pitch error integrals (2), previous phi_c and theta_c (2), and whether
# there is a previous command (1.0) or not (0.0: the first update after ``reset``).
S_INT, S_ATT_INT, S_PREV, S_HAS_PREV = 0, 3, 5, 7
STATE_SIZE = 8
# of ``IntegratedPD.memory``: the packed gains, then the state.
MEMORY_SIZE = GAINS_SIZE + STATE_SIZE
# of the update's output array:
O_T, O_TAU, O_PHI_C, O_THETA_C, O_D, O_PHI_C_DOT, O_THETA_C_DOT = 0, 1, 4, 5, 6, 9, 10
OUT_SIZE = 11
NONFINITE_D = 1
"""Return code of ``integrated_pd_update``: Eq. 29 gave a non-finite acceleration command."""


def pack_gains(g: IntegratedPDGains) -> np.ndarray:
    """The gains as the flat array ``integrated_pd_update`` reads (layout: the _K* indices above)."""
    v = np.empty(GAINS_SIZE)
    v[_KP : _KP + 3] = (g.K_x_P, g.K_y_P, g.K_z_P)
    v[_KD : _KD + 3] = (g.K_x_D, g.K_y_D, g.K_z_D)
    v[_KDD : _KDD + 3] = (g.K_x_DD, g.K_y_DD, g.K_z_DD)
    v[_KI : _KI + 3] = g.K_I
    v[_I_LIM:] = (g.integral_limit, g.K_phi_P, g.K_phi_D, g.K_theta_P, g.K_theta_D, g.K_psi_P, g.K_psi_D,
                  g.K_att_I, g.att_integral_limit, float(g.feedforward), g.tilt_max, float(any(g.K_I)))  # fmt: skip
    return v


def pack_vehicle(p: VehicleParams) -> np.ndarray:
    """The vehicle parameters the control step needs, as a flat array (layout: the V_* indices)."""
    return np.array([p.m, p.g, p.Ax, p.Ay, p.Az, p.Ixx, p.Iyy, p.Izz, p.k, p.l, p.b, p.w_max])


@njit(cache=True, error_model="numpy")
def integrated_pd_update(dt, xi, xi_dot, xi_ddot, eta, dphi, dtheta, dpsi, pos, vel, acc, psi_d, psi_dot_d,
                         gains, veh, state, out):  # fmt: skip
    """One update (Eq. 29 -> Eq. 26 -> Eq. 30) into ``out``, advancing ``state``; 0, or NONFINITE_D.

    xi, xi_dot, xi_ddot, eta and pos, vel, acc are 3-sequences (m, m/s, m/s^2, rad); (dphi, dtheta,
    dpsi) the Euler-angle rates, rad/s. On NONFINITE_D the position integral has advanced (as the
    uncompiled controller did) but nothing else, and ``out[O_D:O_D+3]`` holds the command.
    """
    m = veh[V_M]
    lim = gains[_I_LIM]
    integrating = gains[_INTEGRATING] != 0.0
    feedforward = gains[_FF] != 0.0
    for i in range(3):
        e = pos[i] - xi[i]
        kp, kd, kdd = gains[_KP + i], gains[_KD + i], gains[_KDD + i]
        di = kp * e + kd * (vel[i] - xi_dot[i]) + kdd * (acc[i] - xi_ddot[i])  # Eq. 29
        if integrating:
            # Clamping anti-windup: the integral cannot store more than integral_limit (m s) per axis.
            state[S_INT + i] = min(max(state[S_INT + i] + e * dt, -lim), lim)
            di += gains[_KI + i] * state[S_INT + i]
        if feedforward:
            di += acc[i] + veh[V_AX + i] / m * vel[i]  # Eq. 27 of the plan
        out[O_D + i] = di
    dx, dy, dz = out[O_D], out[O_D + 1], out[O_D + 2]
    if not (math.isfinite(dx) and math.isfinite(dy) and math.isfinite(dz)):
        return NONFINITE_D
    phi, theta, psi = eta[0], eta[1], eta[2]
    phi_c, theta_c, T = eq26(dx, dy, dz, psi, veh[V_G], m)  # Eq. 26, ERRATA E8
    tilt_max = gains[_TILT]
    if abs(phi_c) > tilt_max or abs(theta_c) > tilt_max:
        phi_c = min(max(phi_c, -tilt_max), tilt_max)
        theta_c = min(max(theta_c, -tilt_max), tilt_max)
        T = thrust_along(dx, dy, dz, phi_c, theta_c, psi, m, veh[V_G])  # Eq. 26's T at the limited attitude
    if state[S_HAS_PREV] == 0.0:
        phi_c_dot = theta_c_dot = 0.0
    else:
        phi_c_dot = (phi_c - state[S_PREV]) / dt
        theta_c_dot = (theta_c - state[S_PREV + 1]) / dt
    state[S_PREV], state[S_PREV + 1], state[S_HAS_PREV] = phi_c, theta_c, 1.0
    e_phi, e_theta = phi_c - phi, theta_c - theta
    i_phi = i_theta = 0.0
    k_att_i = gains[_ATT_I]
    if k_att_i > 0.0:
        lim = gains[_ATT_I_LIM]
        state[S_ATT_INT] = min(max(state[S_ATT_INT] + e_phi * dt, -lim), lim)
        state[S_ATT_INT + 1] = min(max(state[S_ATT_INT + 1] + e_theta * dt, -lim), lim)
        i_phi, i_theta = k_att_i * state[S_ATT_INT], k_att_i * state[S_ATT_INT + 1]
    out[O_T] = T
    # Eq. 30 (+ Eq. 22's I)
    out[O_TAU] = (gains[_PHI_P] * e_phi + i_phi + gains[_PHI_D] * (phi_c_dot - dphi)) * veh[V_IXX]
    out[O_TAU + 1] = (gains[_THETA_P] * e_theta + i_theta + gains[_THETA_D] * (theta_c_dot - dtheta)) * veh[V_IYY]
    out[O_TAU + 2] = (gains[_PSI_P] * wrap_pi(psi_d - psi) + gains[_PSI_D] * (psi_dot_d - dpsi)) * veh[V_IZZ]
    out[O_PHI_C], out[O_THETA_C], out[O_PHI_C_DOT], out[O_THETA_C_DOT] = phi_c, theta_c, phi_c_dot, theta_c_dot
    return 0


def nonfinite_d_error(out: np.ndarray) -> ValueError:
    """The error for a NONFINITE_D update (the command is in ``out``)."""
    d = out[O_D : O_D + 3].tolist()
    return ValueError(f"IntegratedPD.update: non-finite acceleration command {d!r} (check the state and reference)")


def check_dt(dt: float) -> None:
    if not (dt > 0.0 and math.isfinite(dt)):
        raise ValueError(f"IntegratedPD.update: dt must be a positive number of seconds, got {dt!r}")


def _vec3(v) -> np.ndarray:
    return np.asarray(v, dtype=float).reshape(3)


class IntegratedPD:
    """Eq. 29 -> Eq. 26 -> Eq. 30, with the state the paper's equations imply: previous commanded angles
    (for the angle-rate command) and the position-error integral."""

    def __init__(self, gains: IntegratedPDGains = IntegratedPDGains()):
        self.memory = np.zeros(MEMORY_SIZE)
        """The packed gains, then the state, in one array: what a compiled step reads and advances
        (one array argument, not two: a compiled call pays per array)."""
        self.packed_gains = self.memory[:GAINS_SIZE]
        """The gains as ``integrated_pd_update`` reads them (a view of ``memory``)."""
        self.state = self.memory[GAINS_SIZE:]
        """The controller's state (layout: the S_* indices; a view of ``memory``), advanced in place by every update."""
        self.gains = gains

    @property
    def gains(self) -> IntegratedPDGains:
        return self._gains

    @gains.setter
    def gains(self, value: IntegratedPDGains) -> None:
        """New gains take effect at the next update; the controller's state is kept (no bump)."""
        if not isinstance(value, IntegratedPDGains):
            raise TypeError(f"gains must be IntegratedPDGains, got {type(value).__name__}")
        self._gains = value
        self.packed_gains[:] = pack_gains(value)

    def reset(self) -> None:
        """Forget the integral and the previous commanded angles (e.g. at take-off or a mode change)."""
        self.state[:] = 0.0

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
        check_dt(dt)
        out = np.empty(OUT_SIZE)
        dphi, dtheta, dpsi = _vec3(eta_dot).tolist()
        code = integrated_pd_update(float(dt), _vec3(xi), _vec3(xi_dot), _vec3(xi_ddot), _vec3(eta), dphi, dtheta, dpsi,
                                    _vec3(ref_pos), _vec3(ref_vel), _vec3(ref_acc), float(psi_d), float(psi_dot_d),
                                    self.packed_gains, pack_vehicle(p), self.state, out)  # fmt: skip
        if code == NONFINITE_D:
            raise nonfinite_d_error(out)
        return ControlOutput(float(out[O_T]), out[O_TAU : O_TAU + 3].copy(), float(out[O_PHI_C]), float(out[O_THETA_C]),
                             out[O_D : O_D + 3].copy(), float(out[O_PHI_C_DOT]), float(out[O_THETA_C_DOT]))  # fmt: skip

    @property
    def att_integral(self) -> np.ndarray:
        """The roll and pitch error integrals, rad s."""
        return self.state[S_ATT_INT : S_ATT_INT + 2].copy()

    @property
    def integral(self) -> np.ndarray:
        """The position-error integrals (x, y, z), m s."""
        return self.state[S_INT : S_INT + 3].copy()
