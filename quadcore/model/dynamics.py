"""Equations of motion as pure compiled functions ``f(x, u, p, env, out)``.

``x`` is the rigid-body state (layouts below), ``wr`` the rotor wrench
(thrust, torques, omega_Gamma) that ``rotor_wrench`` computes from rotor
speeds (Eq. 6-8), ``p`` the packed ``VehicleParams`` (``P_*`` indices),
``env`` the environment held constant over one step (``E_*`` indices), and
``out`` receives dx/dt. The rotors' own dynamics (an optional first-order
lag) have an exact solution, ``motor_response``, so rotor speeds are not
integrated. Nothing allocates in the quaternion kernel, the one the simulator
runs at 1 kHz; the Euler-angle kernels call the readable matrices of
``quadcore.model.equations`` and exist to reproduce and cross-check the paper.

Frames: the paper's inertial frame, z up; body z is the thrust axis.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from quadcore.model.equations import coriolis_C, jacobian_J, rotation_matrix, w_eta, w_eta_inv
from quadcore.model.params import P_AX, P_AY, P_AZ, P_B, P_G, P_IM, P_IXX, P_IYY, P_IZZ, P_K, P_L, P_M

# Quaternion state: position, velocity (inertial), attitude quaternion (w, x, y, z; body to
# inertial), body rates nu = (p, q, r).
QX, QV, QQ, QNU = 0, 3, 6, 10
QUAT_STATE_SIZE = 13
# Euler-angle state: position, velocity, eta = (phi, theta, psi), then nu (Newton-Euler) or
# eta_dot (Euler-Lagrange).
EX, EV, EETA, ERATE = 0, 3, 6, 9
EULER_STATE_SIZE = 12

# Environment input: wind velocity (inertial, m/s), external force (inertial, N), external torque
# (body, N m), per-rotor thrust multipliers (1 = healthy, 0 = dead).
E_WIND, E_FORCE, E_TORQUE, E_MUL = 0, 3, 6, 9
ENV_SIZE = 13

# Rotor wrench: what the four rotors exert, the input of the rigid-body equations.
W_T, W_TAU, W_GAMMA = 0, 1, 4
WRENCH_SIZE = 5

# Option flags (bit mask) of rotor_wrench.
F_GYRO = 1
"""Rotor gyroscopic term of Eq. 11."""
F_ROTOR_ACCEL = 2
"""I_M dw/dt in the yaw torque (Eq. 6)."""


def neutral_env() -> np.ndarray:
    """No wind, no external force or torque, all rotors healthy."""
    env = np.zeros(ENV_SIZE)
    env[E_MUL : E_MUL + 4] = 1.0
    return env


@njit(cache=True, error_model="numpy", inline="always")
def motor_response(w0, w_cmd, tau, t, w, wd):
    """Rotor speeds w and their rates wd at time t after a step command (exact first-order lag).

    tau = 0 means the rotors follow the command instantly, as in the paper.
    """
    # Branch-free on purpose: a data-dependent branch around these loops costs ~20x in Numba.
    lag = tau > 0.0
    decay = math.exp(-t / tau) if lag else 0.0
    inv_tau = 1.0 / tau if lag else 0.0
    for i in range(4):
        w[i] = w_cmd[i] + (w0[i] - w_cmd[i]) * decay
        wd[i] = (w_cmd[i] - w0[i]) * decay * inv_tau


@njit(cache=True, error_model="numpy", inline="always")
def rotor_wrench(w, wd, p, env, flags, out):
    """Thrust T (Eq. 7), body torques tau_B (Eq. 8, ERRATA E1) and omega_Gamma (Eq. 11) of rotor speeds w.

    env's thrust multipliers scale each rotor's lift and drag torque (a degraded or dead rotor).
    """
    k, b = p[P_K], p[P_B]
    s1 = env[E_MUL] * w[0] * w[0]
    s2 = env[E_MUL + 1] * w[1] * w[1]
    s3 = env[E_MUL + 2] * w[2] * w[2]
    s4 = env[E_MUL + 3] * w[3] * w[3]
    rotor_accel = 1.0 if flags & F_ROTOR_ACCEL else 0.0
    gyro = 1.0 if flags & F_GYRO else 0.0
    out[W_T] = k * (s1 + s2 + s3 + s4)  # Eq. 7
    out[W_TAU] = p[P_L] * k * (-s2 + s4)  # Eq. 8
    out[W_TAU + 1] = p[P_L] * k * (-s1 + s3)
    out[W_TAU + 2] = b * (-s1 + s2 - s3 + s4) + rotor_accel * p[P_IM] * (-wd[0] + wd[1] - wd[2] + wd[3])  # E1, Eq. 6
    out[W_GAMMA] = gyro * (w[0] - w[1] + w[2] - w[3])  # Eq. 11


@njit(cache=True, error_model="numpy", inline="always")
def _linear_acceleration(x, wr, p, env, r13, r23, r33, out):
    """Eq. 21 with air-relative velocity and an external force: xi_dot, xi_ddot into out[0:6]."""
    inv_m = 1.0 / p[P_M]
    T = wr[W_T]
    vx, vy, vz = x[3], x[4], x[5]
    out[0] = vx
    out[1] = vy
    out[2] = vz
    out[3] = (T * r13 - p[P_AX] * (vx - env[E_WIND]) + env[E_FORCE]) * inv_m  # Eq. 21
    out[4] = (T * r23 - p[P_AY] * (vy - env[E_WIND + 1]) + env[E_FORCE + 1]) * inv_m
    out[5] = (T * r33 - p[P_AZ] * (vz - env[E_WIND + 2]) + env[E_FORCE + 2]) * inv_m - p[P_G]


@njit(cache=True, error_model="numpy", inline="always")
def _body_rate_derivative(wr, p, env, pr, qr, rr):
    """Eq. 11: nu_dot from the rotor torques, the gyroscopic term and an external body torque."""
    Ixx, Iyy, Izz, I_M = p[P_IXX], p[P_IYY], p[P_IZZ], p[P_IM]
    og = wr[W_GAMMA]
    dp = ((Iyy - Izz) * qr * rr - I_M * qr * og + wr[W_TAU] + env[E_TORQUE]) / Ixx  # Eq. 11
    dq = ((Izz - Ixx) * pr * rr + I_M * pr * og + wr[W_TAU + 1] + env[E_TORQUE + 1]) / Iyy
    dr = ((Ixx - Iyy) * pr * qr + wr[W_TAU + 2] + env[E_TORQUE + 2]) / Izz
    return dp, dq, dr


@njit(cache=True, error_model="numpy", inline="always")
def f_quaternion(x, wr, p, env, out):
    """Newton-Euler (Eq. 10, 11, 21) with the attitude as a unit quaternion; wr is the rotor wrench."""
    qw, qx, qy, qz = x[QQ], x[QQ + 1], x[QQ + 2], x[QQ + 3]
    # Third column of R: the body thrust axis in the inertial frame.
    r13 = 2.0 * (qx * qz + qw * qy)
    r23 = 2.0 * (qy * qz - qw * qx)
    r33 = 1.0 - 2.0 * (qx * qx + qy * qy)
    _linear_acceleration(x, wr, p, env, r13, r23, r33, out)
    pr, qr, rr = x[QNU], x[QNU + 1], x[QNU + 2]
    # Attitude kinematics q_dot = 1/2 q (x) (0, nu): replaces eta_dot = W_eta^-1 nu (Eq. 4), no singularity.
    out[QQ] = 0.5 * (-qx * pr - qy * qr - qz * rr)
    out[QQ + 1] = 0.5 * (qw * pr + qy * rr - qz * qr)
    out[QQ + 2] = 0.5 * (qw * qr - qx * rr + qz * pr)
    out[QQ + 3] = 0.5 * (qw * rr + qx * qr - qy * pr)
    dp, dq, dr = _body_rate_derivative(wr, p, env, pr, qr, rr)
    out[QNU] = dp
    out[QNU + 1] = dq
    out[QNU + 2] = dr


@njit(cache=True, error_model="numpy")
def f_newton_euler(x, wr, p, env, out):
    """Newton-Euler in Euler angles: Eq. 21 for xi, Eq. 11 for nu, eta_dot = W_eta^-1 nu (Eq. 4)."""
    phi, theta, psi = x[EETA], x[EETA + 1], x[EETA + 2]
    R = rotation_matrix(phi, theta, psi)
    _linear_acceleration(x, wr, p, env, R[0, 2], R[1, 2], R[2, 2], out)
    nu = x[ERATE : ERATE + 3]
    eta_dot = w_eta_inv(phi, theta) @ nu  # Eq. 4
    dp, dq, dr = _body_rate_derivative(wr, p, env, nu[0], nu[1], nu[2])
    for i in range(3):
        out[EETA + i] = eta_dot[i]
    out[ERATE] = dp
    out[ERATE + 1] = dq
    out[ERATE + 2] = dr


@njit(cache=True, error_model="numpy")
def f_euler_lagrange(x, wr, p, env, out):
    """Euler-Lagrange: eta_ddot = J^-1 (W_eta^T tau - C eta_dot) (Eq. 16, 19, 20; ERRATA E6, E7)."""
    phi, theta, psi = x[EETA], x[EETA + 1], x[EETA + 2]
    R = rotation_matrix(phi, theta, psi)
    _linear_acceleration(x, wr, p, env, R[0, 2], R[1, 2], R[2, 2], out)
    eta_dot = x[ERATE : ERATE + 3].copy()
    W = w_eta(phi, theta)
    nu = W @ eta_dot  # Eq. 4
    og = wr[W_GAMMA]
    # Body torque less the gyroscopic term Gamma of Eq. 11, plus the external torque.
    tau = np.empty(3)
    tau[0] = wr[W_TAU] - p[P_IM] * nu[1] * og + env[E_TORQUE]
    tau[1] = wr[W_TAU + 1] + p[P_IM] * nu[0] * og + env[E_TORQUE + 1]
    tau[2] = wr[W_TAU + 2] + env[E_TORQUE + 2]
    J = jacobian_J(phi, theta, p[P_IXX], p[P_IYY], p[P_IZZ])  # Eq. 16
    C = coriolis_C(phi, theta, eta_dot[0], eta_dot[1], eta_dot[2], p[P_IXX], p[P_IYY], p[P_IZZ])  # Eq. 19
    eta_ddot = np.linalg.solve(J, W.T @ tau - C @ eta_dot)  # Eq. 20, ERRATA E7
    for i in range(3):
        out[EETA + i] = eta_dot[i]
        out[ERATE + i] = eta_ddot[i]


@njit(cache=True, error_model="numpy", inline="always")
def normalize_quaternion(x):
    """Project the attitude back onto the unit sphere after an integration step."""
    n = math.sqrt(x[QQ] ** 2 + x[QQ + 1] ** 2 + x[QQ + 2] ** 2 + x[QQ + 3] ** 2)
    for i in range(4):
        x[QQ + i] /= n
