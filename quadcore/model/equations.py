"""The paper's matrices and algebraic relations, written as the paper writes them.

These are readable functions of (angles, rates, inertia): compiled with Numba
so that the Euler-angle kernels in ``quadcore.model.dynamics`` call them, and callable
from Python, so that the autopilot imports the model's equations from this one
place (its inverse dynamics invert exactly these). No state, no I/O.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from quadcore.model.params import VehicleParams


@njit(cache=True, error_model="numpy")
def rotation_matrix(phi: float, theta: float, psi: float) -> np.ndarray:
    """Body-to-inertial rotation R = Rz(psi) Ry(theta) Rx(phi) (Eq. 3)."""
    cph, sph = math.cos(phi), math.sin(phi)
    cth, sth = math.cos(theta), math.sin(theta)
    cps, sps = math.cos(psi), math.sin(psi)
    return np.array(
        [
            [cps * cth, cps * sth * sph - sps * cph, cps * sth * cph + sps * sph],  # Eq. 3
            [sps * cth, sps * sth * sph + cps * cph, sps * sth * cph - cps * sph],
            [-sth, cth * sph, cth * cph],
        ]
    )


@njit(cache=True, error_model="numpy")
def euler_from_rotation(R: np.ndarray) -> tuple[float, float, float]:
    """(phi, theta, psi) of a rotation matrix, the inverse of Eq. 3 (theta in [-pi/2, pi/2])."""
    phi = math.atan2(R[2, 1], R[2, 2])
    theta = -math.asin(max(-1.0, min(1.0, R[2, 0])))
    psi = math.atan2(R[1, 0], R[0, 0])
    return phi, theta, psi


@njit(cache=True, error_model="numpy")
def w_eta(phi: float, theta: float) -> np.ndarray:
    """W_eta: Euler-angle rates to body rates, nu = W_eta eta_dot (Eq. 4)."""
    cph, sph = math.cos(phi), math.sin(phi)
    cth, sth = math.cos(theta), math.sin(theta)
    return np.array(
        [
            [1.0, 0.0, -sth],  # Eq. 4
            [0.0, cph, cth * sph],
            [0.0, -sph, cth * cph],
        ]
    )


@njit(cache=True, error_model="numpy")
def w_eta_inv(phi: float, theta: float) -> np.ndarray:
    """W_eta^-1: body rates to Euler-angle rates, eta_dot = W_eta^-1 nu (Eq. 4).

    Singular at theta = (2k - 1) pi / 2 (ERRATA E2): det W_eta = cos(theta).
    """
    cph, sph = math.cos(phi), math.sin(phi)
    cth, tth = math.cos(theta), math.tan(theta)
    return np.array(
        [
            [1.0, sph * tth, cph * tth],  # Eq. 4
            [0.0, cph, -sph],
            [0.0, sph / cth, cph / cth],  # ERRATA E3: S_phi / C_theta
        ]
    )


@njit(cache=True, error_model="numpy")
def w_eta_inv_dot(phi: float, theta: float, dphi: float, dtheta: float) -> np.ndarray:
    """Time derivative of W_eta^-1 (Eq. 12, corrected per ERRATA E4)."""
    cph, sph = math.cos(phi), math.sin(phi)
    cth, tth = math.cos(theta), math.tan(theta)
    return np.array(
        [
            [0.0, dphi * cph * tth + dtheta * sph / cth**2, -dphi * sph * tth + dtheta * cph / cth**2],  # E4
            [0.0, -dphi * sph, -dphi * cph],
            [0.0, dphi * cph / cth + dtheta * sph * tth / cth, -dphi * sph / cth + dtheta * cph * tth / cth],  # E4
        ]
    )


@njit(cache=True, error_model="numpy")
def jacobian_J(phi: float, theta: float, Ixx: float, Iyy: float, Izz: float) -> np.ndarray:
    """J = W_eta^T I W_eta, the inertia in Euler-angle coordinates (Eq. 16)."""
    cph, sph = math.cos(phi), math.sin(phi)
    cth, sth = math.cos(theta), math.sin(theta)
    j13 = -Ixx * sth
    j23 = (Iyy - Izz) * cph * sph * cth
    return np.array(
        [
            [Ixx, 0.0, j13],  # Eq. 16
            [0.0, Iyy * cph**2 + Izz * sph**2, j23],
            [j13, j23, Ixx * sth**2 + Iyy * sph**2 * cth**2 + Izz * cph**2 * cth**2],
        ]
    )


@njit(cache=True, error_model="numpy")
def coriolis_C(
    phi: float, theta: float, dphi: float, dtheta: float, dpsi: float, Ixx: float, Iyy: float, Izz: float
) -> np.ndarray:
    """Coriolis matrix C(eta, eta_dot) of Eq. 19, with ERRATA E6 in C21."""
    cph, sph = math.cos(phi), math.sin(phi)
    cth, sth = math.cos(theta), math.sin(theta)
    c11 = 0.0
    c12 = (Iyy - Izz) * (dtheta * cph * sph + dpsi * sph**2 * cth) + (Izz - Iyy) * dpsi * cph**2 * cth - Ixx * dpsi * cth
    c13 = (Izz - Iyy) * dpsi * cph * sph * cth**2
    c21 = (
        (Izz - Iyy) * (dtheta * cph * sph + dpsi * sph**2 * cth)  # ERRATA E6: S_phi^2
        + (Iyy - Izz) * dpsi * cph**2 * cth
        + Ixx * dpsi * cth
    )
    c22 = (Izz - Iyy) * dphi * cph * sph
    c23 = -Ixx * dpsi * sth * cth + Iyy * dpsi * sph**2 * sth * cth + Izz * dpsi * cph**2 * sth * cth
    c31 = (Iyy - Izz) * dpsi * cth**2 * sph * cph - Ixx * dtheta * cth
    c32 = (
        (Izz - Iyy) * (dtheta * cph * sph * sth + dphi * sph**2 * cth)
        + (Iyy - Izz) * dphi * cph**2 * cth
        + Ixx * dpsi * sth * cth
        - Iyy * dpsi * sph**2 * sth * cth
        - Izz * dpsi * cph**2 * sth * cth
    )
    c33 = (
        (Iyy - Izz) * dphi * cph * sph * cth**2
        - Iyy * dtheta * sph**2 * cth * sth
        - Izz * dtheta * cph**2 * cth * sth
        + Ixx * dtheta * cth * sth
    )
    return np.array([[c11, c12, c13], [c21, c22, c23], [c31, c32, c33]])  # Eq. 19


def thrust_torques(w: np.ndarray, p: VehicleParams) -> tuple[float, np.ndarray]:
    """Total thrust T (Eq. 7) and body torques tau_B (Eq. 8, yaw sign per ERRATA E1) of rotor speeds w."""
    w2 = np.asarray(w, dtype=float) ** 2
    T = p.k * w2.sum()  # Eq. 7
    tau = np.array(
        [
            p.l * p.k * (-w2[1] + w2[3]),  # Eq. 8
            p.l * p.k * (-w2[0] + w2[2]),
            p.b * (-w2[0] + w2[1] - w2[2] + w2[3]),  # ERRATA E1
        ]
    )
    return T, tau


@njit(cache=True, error_model="numpy")
def euler_lagrange_eta_ddot(
    eta: np.ndarray, eta_dot: np.ndarray, tau_B: np.ndarray, Ixx: float, Iyy: float, Izz: float
) -> np.ndarray:
    """Angular accelerations of Eq. 20 with the generalised torque W_eta^T tau_B (ERRATA E7)."""
    phi, theta = eta[0], eta[1]
    J = jacobian_J(phi, theta, Ixx, Iyy, Izz)
    C = coriolis_C(phi, theta, eta_dot[0], eta_dot[1], eta_dot[2], Ixx, Iyy, Izz)
    return np.linalg.solve(J, w_eta(phi, theta).T @ tau_B - C @ eta_dot)  # Eq. 20, E7


@njit(cache=True, error_model="numpy")
def body_torque_for(
    eta: np.ndarray, eta_dot: np.ndarray, eta_ddot: np.ndarray, Ixx: float, Iyy: float, Izz: float
) -> np.ndarray:
    """Inverse of Eq. 20: the body torque that produces eta_ddot, tau_B = W_eta^-T (J eta_ddot + C eta_dot) (E7)."""
    phi, theta = eta[0], eta[1]
    J = jacobian_J(phi, theta, Ixx, Iyy, Izz)
    C = coriolis_C(phi, theta, eta_dot[0], eta_dot[1], eta_dot[2], Ixx, Iyy, Izz)
    return np.linalg.solve(w_eta(phi, theta).T, J @ eta_ddot + C @ eta_dot)  # ERRATA E7
