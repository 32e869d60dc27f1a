"""Earth's magnetic field at a place: NOAA's World Magnetic Model (WMM2025), evaluated once per home.

Both processes need the same field: the simulator's magnetometer reads it (rotated into the body
frame) and the autopilot's estimator predicts it to fuse the compass heading and to convert it to
true North. So it lives here, and it is cheap after the first call: the spherical-harmonic sum
(about 0.15 ms in pure Python) runs once per (lat, lon, alt) and the result is cached.

The model is WMM2025 (NOAA NCEI / BGS, released 2024-12-17, valid 2025.0-2030.0) through the
``pygeomag`` package, whose output matches NOAA's own ``wmm-calculator`` to the last printed digit
and NOAA's published WMM2025 test values (tests/test_sensors.py). The date is fixed at
``WMM_EPOCH`` rather than taken from the clock, so a run is the same whenever it is made (the
field moves by about 0.1 % a year, which no flight notices).

Altitude: WMM wants the height above the WGS-84 ellipsoid; callers pass metres above mean sea level
(what GeoOrigin holds). The difference, the geoid height (tens of metres), changes the field by
well under 1 nT (the field falls by about 20 nT per km of height), far below any sensor's noise.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from pygeomag import GeoMag

WMM_COEFFICIENTS = "wmm/WMM_2025.COF"
"""The coefficient file inside pygeomag: WMM2025 (the main model, degree 12)."""
WMM_EPOCH = 2026.0
"""Decimal year at which the field is evaluated (fixed, for reproducible runs; inside WMM2025's life span)."""
NT_PER_GAUSS = 1.0e5
"""1 gauss = 1e-4 T = 1e5 nT."""


@functools.lru_cache(maxsize=1)
def _model() -> GeoMag:
    return GeoMag(coefficients_file=WMM_COEFFICIENTS)


@functools.lru_cache(maxsize=64)
def _field(lat_deg: float, lon_deg: float, alt_m: float, year: float) -> tuple[float, float, float, float]:
    """(north, east, down in nT, declination in deg) from WMM at one place and date; cached."""
    if not (math.isfinite(lat_deg) and -90.0 <= lat_deg <= 90.0):
        raise ValueError(f"latitude must be in [-90, 90] degrees, got {lat_deg!r}")
    if not (math.isfinite(lon_deg) and -180.0 <= lon_deg <= 180.0):
        raise ValueError(f"longitude must be in [-180, 180] degrees, got {lon_deg!r}")
    if not math.isfinite(alt_m):
        raise ValueError(f"altitude must be finite, got {alt_m!r}")
    r = _model().calculate(glat=lat_deg, glon=lon_deg, alt=alt_m / 1000.0, time=year)
    return float(r.x), float(r.y), float(r.z), float(r.d)


def field_ned_nt(lat_deg: float, lon_deg: float, alt_m: float, year: float = WMM_EPOCH) -> np.ndarray:
    """WMM field (X north, Y east, Z down) in nT at (lat deg, lon deg, alt m) and a decimal year."""
    x, y, z, _ = _field(float(lat_deg), float(lon_deg), float(alt_m), float(year))
    return np.array([x, y, z])


def earth_field_ned(lat_deg: float, lon_deg: float, alt_m: float) -> np.ndarray:
    """Earth's magnetic field at a place, gauss, NED (north, east, down), at WMM_EPOCH.

    A fresh array each call (the cached value cannot be modified through it).
    """
    return field_ned_nt(lat_deg, lon_deg, alt_m) / NT_PER_GAUSS


def declination_deg(lat_deg: float, lon_deg: float, alt_m: float) -> float:
    """Magnetic declination, degrees, positive when magnetic North lies East of true North (WMM_EPOCH)."""
    return _field(float(lat_deg), float(lon_deg), float(alt_m), WMM_EPOCH)[3]


def inclination_deg(lat_deg: float, lon_deg: float, alt_m: float) -> float:
    """Magnetic inclination (dip), degrees, positive when the field points below the horizon."""
    x, y, z, _ = _field(float(lat_deg), float(lon_deg), float(alt_m), WMM_EPOCH)
    return math.degrees(math.atan2(z, math.hypot(x, y)))
