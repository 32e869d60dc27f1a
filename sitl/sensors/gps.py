"""The GPS receiver: fixes at SIM_GPS1_HZ with a correlated error walk, white noise and latency.

Position error, per axis (north, east, down), a first-order Gauss-Markov process with
correlation time tau (SIM_GPS1_TC) and stationary 1-sigma s (SIM_GPS1_HNSE horizontally,
SIM_GPS1_NOISE vertically), plus white noise per fix (SIM_GPS1_HWN, SIM_GPS1_VWN):

    e = s z,   z_{k+1} = phi z_k + sqrt(1 - phi^2) n_k,   phi = exp(-T / tau)      (exact discretisation)

z is kept with unit variance and advanced every control period T (so the walk is the same
whatever the fix rate), starting from its stationary distribution. Velocity: white noise per fix,
1 sigma SIM_GPS1_VERR_X/_Y/_Z per NED axis (ArduPilot's VERR is a uniform amplitude; here it is a
Gaussian sigma). Latency: each fix reports the truth of SIM_GPS1_LAG_MS earlier, rounded to whole
control periods (a delay line of past truth samples). Glitch: SIM_GPS1_GLTCH_X / _Y (degrees of
latitude / longitude) and _Z (metres, up) are added to the reported position, not to the
velocity, as ArduPilot's SIM_GPS does.

Fix type: 3 (3D) when SIM_GPS1_ENABLE = 1 and at least 4 satellites (SIM_GPS1_NUMSATS) are in view,
as PX4's simulated receiver; otherwise 1 (no fix): the messages go on at the same rate, as a real
receiver that has lost lock, with no position (zeros), zero satellites when disabled and eph/epv at
655.35 m (UINT16_MAX cm: "unknown" in HIL_GPS / GPS_RAW_INT). eph / epv are the 1-sigma of the
reported error, sqrt(s^2 + white^2), horizontal (per axis) and vertical.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from quadcore.frames import GeoOrigin
from quadcore.wire.sim_layout import (
    GPS_ALT,
    GPS_COG,
    GPS_EPH,
    GPS_EPV,
    GPS_FIX,
    GPS_LAT,
    GPS_LON,
    GPS_SATS,
    GPS_SIZE,
    GPS_SPEED,
    GPS_VEL_NED,
)

GPS_FIX_NO_FIX = 1
"""GPS_FIX_TYPE_NO_FIX: a receiver without a position."""
GPS_FIX_3D = 3
"""GPS_FIX_TYPE_3D_FIX."""
MIN_SATS_FOR_FIX = 4
"""Fewer satellites than this give no fix (PX4's simulated receiver)."""
EP_UNKNOWN = 655.35
"""eph / epv reported without a fix, m: UINT16_MAX in the cm fields of HIL_GPS ("unknown")."""

GPS_DRAWS = 9
"""Standard normals per control period: walk (3, N E D), white position (3), white velocity (3)."""
GPS_INITIAL_DRAWS = 3
"""Standard normals drawn once at switch-on: the walk's stationary starting point."""


@dataclass(frozen=True)
class GpsParams:
    """The simulated GPS receiver."""

    enable: bool
    """True: the receiver has a fix (SIM_GPS1_ENABLE = 1); False: messages without position."""
    hz: int
    """Fix rate, Hz (SIM_GPS1_HZ)."""
    lag_ms: int
    """Latency of each fix, ms (SIM_GPS1_LAG_MS), applied in whole control periods."""
    numsats: int
    """Satellites in view (SIM_GPS1_NUMSATS); below 4 there is no fix."""
    hnse: float
    """Horizontal position error walk, stationary 1 sigma per axis, m (SIM_GPS1_HNSE)."""
    vnse: float
    """Vertical position error walk, stationary 1 sigma, m (SIM_GPS1_NOISE)."""
    tc: float
    """Correlation time of the position error walk, s (SIM_GPS1_TC)."""
    hwn: float
    """Horizontal white position noise, 1 sigma per axis and fix, m (SIM_GPS1_HWN)."""
    vwn: float
    """Vertical white position noise, 1 sigma per fix, m (SIM_GPS1_VWN)."""
    verr: tuple[float, float, float]
    """Velocity noise, 1 sigma per NED axis and fix, m/s (SIM_GPS1_VERR_X/_Y/_Z)."""
    glitch: tuple[float, float, float]
    """Glitch offsets: latitude deg, longitude deg, altitude m up (SIM_GPS1_GLTCH_X/_Y/_Z)."""

    def __post_init__(self) -> None:
        if not 1 <= self.hz <= 1000:
            raise ValueError(f"GpsParams.hz must be in [1, 1000] Hz, got {self.hz!r}")
        if self.lag_ms < 0 or self.numsats < 0:
            raise ValueError(f"GpsParams.lag_ms and numsats must be >= 0, got {self.lag_ms!r}, {self.numsats!r}")
        for name in ("hnse", "vnse", "hwn", "vwn"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"GpsParams.{name} must be finite and >= 0, got {v!r}")
        if not (math.isfinite(self.tc) and self.tc > 0.0):
            raise ValueError(f"GpsParams.tc must be > 0 s, got {self.tc!r}")
        if len(self.verr) != 3 or not all(math.isfinite(c) and c >= 0.0 for c in self.verr):
            raise ValueError(f"GpsParams.verr must be three numbers >= 0, got {self.verr!r}")
        if len(self.glitch) != 3 or not all(math.isfinite(c) for c in self.glitch):
            raise ValueError(f"GpsParams.glitch must be three finite numbers, got {self.glitch!r}")

    @property
    def has_fix(self) -> bool:
        """The receiver reports a 3D position."""
        return self.enable and self.numsats >= MIN_SATS_FOR_FIX

    @property
    def eph(self) -> float:
        """1-sigma horizontal position error per axis, m (walk and white noise)."""
        return math.hypot(self.hnse, self.hwn)

    @property
    def epv(self) -> float:
        """1-sigma vertical position error, m."""
        return math.hypot(self.vnse, self.vwn)

    def interval_us(self) -> int:
        """Time between fixes, us."""
        return int(round(1e6 / self.hz))

    def lag_periods(self, period_us: int) -> int:
        """The latency in whole control periods (nearest)."""
        return int(round(self.lag_ms * 1000.0 / period_us))


WGS84_A = 6378137.0
"""WGS-84 semi-major axis, m."""
WGS84_F = 1.0 / 298.257223563
"""WGS-84 flattening."""
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)
"""First eccentricity squared."""


@njit(cache=True, error_model="numpy")
def geodetic_from_ned(lat0_deg, lon0_deg, alt0, n, e, d):
    """(lat deg, lon deg, alt m) of a NED offset from (lat0, lon0, alt0), WGS-84, exact.

    The same conversion as GeoOrigin.to_geodetic (pymap3d's ned2geodetic: NED -> ECEF about the
    origin -> geodetic), compiled: the fix is assembled in about a microsecond instead of 150.
    ECEF to geodetic by the fixed-point iteration on latitude (Bowring's form), which contracts by
    about e^2 per step: 8 steps reach the double-precision floor near the Earth's surface.
    """
    lat0 = math.radians(lat0_deg)
    lon0 = math.radians(lon0_deg)
    s0, c0 = math.sin(lat0), math.cos(lat0)
    sl, cl = math.sin(lon0), math.cos(lon0)
    n0 = WGS84_A / math.sqrt(1.0 - WGS84_E2 * s0 * s0)
    x0 = (n0 + alt0) * c0 * cl
    y0 = (n0 + alt0) * c0 * sl
    z0 = (n0 * (1.0 - WGS84_E2) + alt0) * s0
    u = -d
    x = x0 - sl * e - s0 * cl * n + c0 * cl * u
    y = y0 + cl * e - s0 * sl * n + c0 * sl * u
    z = z0 + c0 * n + s0 * u
    p = math.hypot(x, y)
    lon = math.atan2(y, x)
    lat = math.atan2(z, p * (1.0 - WGS84_E2))
    for _ in range(8):
        sn = math.sin(lat)
        nn = WGS84_A / math.sqrt(1.0 - WGS84_E2 * sn * sn)
        lat = math.atan2(z + WGS84_E2 * nn * sn, p)
    sn, cn = math.sin(lat), math.cos(lat)
    h = p * cn + z * sn - WGS84_A * math.sqrt(1.0 - WGS84_E2 * sn * sn)
    return math.degrees(lat), math.degrees(lon), h


@njit(cache=True, error_model="numpy")
def gps_walk_step(z, noise, phi):
    """The unit-variance Gauss-Markov walk after one period: phi z + sqrt(1 - phi^2) n (per element)."""
    out = np.empty(z.shape[0])
    q = math.sqrt(1.0 - phi * phi)
    for i in range(z.shape[0]):
        out[i] = phi * z[i] + q * noise[i]
    return out


def gps_fix(p: GpsParams, home: GeoOrigin, pos_ned, vel_ned, z, noise) -> np.ndarray:
    """One fix (GPS_* layout) from the delayed truth position / velocity (NED about home).

    z: the walk (unit variance, 3); noise: the period's GPS_DRAWS standard normals (white
    position at 3..5, velocity at 6..8). Pure: no state, no randomness of its own.
    """
    out = np.zeros(GPS_SIZE)
    if not p.has_fix:
        out[GPS_FIX] = GPS_FIX_NO_FIX
        out[GPS_SATS] = p.numsats if p.enable else 0
        out[GPS_EPH] = out[GPS_EPV] = EP_UNKNOWN
        return out
    s = (p.hnse, p.hnse, p.vnse)
    w = (p.hwn, p.hwn, p.vwn)
    ned = [float(pos_ned[i]) + s[i] * float(z[i]) + w[i] * float(noise[3 + i]) for i in range(3)]
    lat, lon, alt = geodetic_from_ned(home.lat, home.lon, home.alt, ned[0], ned[1], ned[2])
    vel = [float(vel_ned[i]) + p.verr[i] * float(noise[6 + i]) for i in range(3)]
    out[GPS_FIX] = GPS_FIX_3D
    out[GPS_LAT] = lat + p.glitch[0]
    out[GPS_LON] = lon + p.glitch[1]
    out[GPS_ALT] = alt + p.glitch[2]
    out[GPS_EPH] = p.eph
    out[GPS_EPV] = p.epv
    out[GPS_VEL_NED:GPS_VEL_NED + 3] = vel
    out[GPS_SATS] = p.numsats
    set_course(out)
    return out


def set_course(fix: np.ndarray) -> None:
    """Fill GPS_SPEED and GPS_COG (deg in [0, 360)) from the fix's NED velocity, in place."""
    vn, ve = fix[GPS_VEL_NED], fix[GPS_VEL_NED + 1]
    fix[GPS_SPEED] = math.hypot(vn, ve)
    cog = math.degrees(math.atan2(ve, vn)) % 360.0
    fix[GPS_COG] = 0.0 if cog >= 360.0 else cog
