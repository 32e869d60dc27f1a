"""Frames: the paper's model frame (z up) and MAVLink's NED / FRD, and geodetic positions.

Per docs/conventions.md the model's x axis points North and z up, so its y axis
points West. Both changes of frame are a rotation of pi about x,
C = diag(1, -1, -1): NED = C model, FRD = C body, R_NED = C R C.
Geodetic conversion (WGS-84) is pymap3d's, around the home position, which
is the origin of the local NED frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pymap3d
from numba import njit

_C = np.array([1.0, -1.0, -1.0])


def ned_from_model(v) -> np.ndarray:
    """A position, velocity or acceleration in the model frame (x N, y W, z up) as NED."""
    return np.asarray(v, dtype=float) * _C


def model_from_ned(v) -> np.ndarray:
    """A NED vector in the model frame (the change is its own inverse)."""
    return np.asarray(v, dtype=float) * _C


def frd_from_body(v) -> np.ndarray:
    """A body-frame vector (x forward, y left, z up: the paper's body axes) as FRD."""
    return np.asarray(v, dtype=float) * _C


def body_from_frd(v) -> np.ndarray:
    """An FRD vector in the paper's body axes."""
    return np.asarray(v, dtype=float) * _C


@njit(cache=True)
def wrap_pi(angle: float) -> float:
    """Angle wrapped to (-pi, pi]. Compiled, so the simulator's and autopilot's kernels call it too."""
    a = np.fmod(angle + math.pi, 2.0 * math.pi)  # Numba has no math.fmod; np.fmod is the same C fmod
    if a <= 0.0:
        a += 2.0 * math.pi
    return a - math.pi


@njit(cache=True)
def rotation_from_quaternion(w: float, x: float, y: float, z: float, R: np.ndarray) -> None:
    """R (3 x 3, filled in place) of the unit quaternion (w, x, y, z): the rotation it describes, in
    whichever frame pair the quaternion relates (the model's body -> model frame, or FRD -> NED)."""
    R[0, 0] = 1.0 - 2.0 * (y * y + z * z)
    R[0, 1] = 2.0 * (x * y - w * z)
    R[0, 2] = 2.0 * (x * z + w * y)
    R[1, 0] = 2.0 * (x * y + w * z)
    R[1, 1] = 1.0 - 2.0 * (x * x + z * z)
    R[1, 2] = 2.0 * (y * z - w * x)
    R[2, 0] = 2.0 * (x * z - w * y)
    R[2, 1] = 2.0 * (y * z + w * x)
    R[2, 2] = 1.0 - 2.0 * (x * x + y * y)


def euler_ned_from_model(eta) -> tuple[float, float, float]:
    """(roll, pitch, yaw) of MAVLink's ATTITUDE from the paper's (phi, theta, psi)."""
    phi, theta, psi = eta
    return float(phi), float(-theta), wrap_pi(-psi)


def model_from_euler_ned(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """The paper's (phi, theta, psi) from MAVLink's (roll, pitch, yaw)."""
    return np.array([roll, -pitch, wrap_pi(-yaw)])


def heading_deg(psi: float) -> float:
    """Heading in degrees clockwise from North, in [0, 360), from the paper's yaw psi."""
    h = math.degrees(-psi) % 360.0
    return 0.0 if h >= 360.0 else h


@dataclass(frozen=True)
class GeoOrigin:
    """The geodetic origin of the local NED frame (the home position)."""

    lat: float
    """Latitude, degrees (WGS-84)."""
    lon: float
    """Longitude, degrees (WGS-84)."""
    alt: float
    """Altitude above mean sea level, m."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lat) and -90.0 <= self.lat <= 90.0):
            raise ValueError(f"latitude must be in [-90, 90] degrees, got {self.lat!r}")
        if not (math.isfinite(self.lon) and -180.0 <= self.lon <= 180.0):
            raise ValueError(f"longitude must be in [-180, 180] degrees, got {self.lon!r}")
        if not math.isfinite(self.alt):
            raise ValueError(f"altitude must be finite, got {self.alt!r}")

    def to_geodetic(self, ned) -> tuple[float, float, float]:
        """(lat deg, lon deg, alt m AMSL) of a local NED position."""
        n, e, d = (float(c) for c in ned)
        lat, lon, alt = pymap3d.ned2geodetic(n, e, d, self.lat, self.lon, self.alt)
        return float(lat), float(lon), float(alt)

    def to_ned(self, lat: float, lon: float, alt: float) -> np.ndarray:
        """Local NED position of (lat deg, lon deg, alt m AMSL)."""
        n, e, d = pymap3d.geodetic2ned(lat, lon, alt, self.lat, self.lon, self.alt)
        return np.array([float(n), float(e), float(d)])


DEFAULT_HOME = GeoOrigin(-35.363261, 149.165230, 584.0)
"""ArduPilot SITL's CMAC location, the default home (docs/conventions.md)."""


def parse_home(text: str) -> tuple[GeoOrigin, float]:
    """Parse --home LAT,LON,ALT,HEADING into (origin, heading in degrees clockwise from North)."""
    parts = [p.strip() for p in text.split(",")]
    if len(parts) not in (3, 4):
        raise ValueError(f"--home wants LAT,LON,ALT[,HEADING], got {text!r}")
    try:
        values = [float(p) for p in parts]
    except ValueError as exc:
        raise ValueError(f"--home wants numbers LAT,LON,ALT[,HEADING], got {text!r}") from exc
    heading = values[3] if len(values) == 4 else 0.0
    if not math.isfinite(heading):
        raise ValueError(f"--home heading must be finite, got {heading!r}")
    return GeoOrigin(values[0], values[1], values[2]), heading % 360.0
