"""Eq. 26: the attitude and collective thrust that give a wanted acceleration.

Both the integrated PD controller (Eq. 29-30) and the open-loop inverse dynamics of Section 5
(``autopilot.trajectory.inverse``) go through it, so it lives with the controllers and the
trajectory package imports it from here (one direction only). Pure, compiled.
"""

from __future__ import annotations

import math

from numba import njit

VERTICAL_FLOOR = 1e-3
"""Floor on d_z + g, m/s^2: a request to fall faster than free fall cannot be met by any tilt; the
floor keeps theta's arctan finite and on the requested side (the thrust is then nearly zero)."""


@njit(cache=True, error_model="numpy")
def thrust_along(dx: float, dy: float, dz: float, phi: float, theta: float, psi: float, m: float, g: float) -> float:
    """T of Eq. 26: m (d + g e_z) projected on the body thrust axis R e_z of attitude (phi, theta, psi), N.

    With the angles of Eq. 26 this is m |d + g e_z|; with other (e.g. tilt-limited) angles it is
    the thrust whose component along the achievable thrust axis matches the request.
    """
    sph, cph = math.sin(phi), math.cos(phi)
    sth, cth = math.sin(theta), math.cos(theta)
    sps, cps = math.sin(psi), math.cos(psi)
    return m * (dx * (sth * cps * cph + sps * sph) + dy * (sth * sps * cph - cps * sph) + (dz + g) * cth * cph)  # Eq. 26


@njit(cache=True, error_model="numpy")
def eq26(dx: float, dy: float, dz: float, psi: float, g: float, m: float) -> tuple[float, float, float]:
    """Eq. 26 on scalars: (phi, theta, T) for d = (dx, dy, dz) at yaw psi; g in m/s^2, m in kg."""
    sps, cps = math.sin(psi), math.cos(psi)
    dzg = max(dz + g, VERTICAL_FLOOR)
    norm = math.sqrt(dx * dx + dy * dy + dzg * dzg)
    phi = math.asin(min(max((dx * sps - dy * cps) / norm, -1.0), 1.0))  # Eq. 26, ERRATA E8: sqrt in the denominator
    theta = math.atan((dx * cps + dy * sps) / dzg)  # Eq. 26
    return phi, theta, thrust_along(dx, dy, dzg - g, phi, theta, psi, m, g)
