"""The magnetometer: Earth's field at home (WMM2025, ``quadcore.geomag``) in the body frame, plus noise.

    reading = R(q)^T B_ned + sigma n

with R(q) the truth attitude (body FRD to NED, quaternion w, x, y, z) and B_ned the field at home,
computed once per home (the vehicle never flies far enough for the field to change measurably:
it varies by a few nT per km horizontally against a noise of hundreds of nT). Units: gauss, as
HIL_SENSOR carries them; SIM_MAG_RND is in milligauss (ArduPilot's unit).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

MAG_DRAWS = 3
"""Standard normals per sample (x, y, z white noise)."""


@dataclass(frozen=True)
class MagParams:
    """Noise of the simulated magnetometer."""

    rnd: float
    """White noise, 1 sigma of each sample and axis, gauss (SIM_MAG_RND is in milligauss)."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rnd) and self.rnd >= 0.0):
            raise ValueError(f"MagParams.rnd must be finite and >= 0, got {self.rnd!r}")


@njit(cache=True, error_model="numpy")
def body_from_ned(q, v):
    """R(q)^T v: an NED vector in body FRD axes, q = (w, x, y, z) the rotation from FRD to NED."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    out = np.empty(3)
    # Columns of R(q) (body-to-NED) dotted with v.
    out[0] = (1.0 - 2.0 * (y * y + z * z)) * v[0] + 2.0 * (x * y + w * z) * v[1] + 2.0 * (x * z - w * y) * v[2]
    out[1] = 2.0 * (x * y - w * z) * v[0] + (1.0 - 2.0 * (x * x + z * z)) * v[1] + 2.0 * (y * z + w * x) * v[2]
    out[2] = 2.0 * (x * z + w * y) * v[0] + 2.0 * (y * z - w * x) * v[1] + (1.0 - 2.0 * (x * x + y * y)) * v[2]
    return out


@njit(cache=True, error_model="numpy")
def mag_step(q, field_ned, rnd, noise):
    """One magnetometer sample, gauss FRD: the home field rotated into the body plus white noise.

    Stateless; q: truth quaternion (w, x, y, z); field_ned: gauss NED (3); rnd: sigma, gauss;
    noise: MAG_DRAWS standard normals.
    """
    b = body_from_ned(q, field_ned)
    for i in range(3):
        b[i] += rnd * noise[i]
    return b
