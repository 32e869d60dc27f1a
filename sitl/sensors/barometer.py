"""The barometer: ISA static pressure and temperature at the true altitude, with noise and drift.

International Standard Atmosphere, troposphere (ICAO Doc 7488 / ISO 2533; valid below 11 km):

    T(h) = T0 - L h,    p(h) = p0 (T(h) / T0)^(g0 / (R L))

with T0 = 288.15 K, p0 = 101325 Pa, L = 0.0065 K/m, g0 = 9.80665 m/s^2, R = 287.05287 J/(kg K)
(exponent 5.25588), H the geopotential altitude, H = r0 h / (r0 + h) for the geometric altitude h
above mean sea level (r0 = 6356766 m, US Standard Atmosphere 1976): p(0) = 1013.25 hPa,
p(1000 m) = 898.76 hPa, the tables' values.

The errors are in height, as ArduPilot states SIM_BARO_RND (m): per sample

    h_meas = h_true + d_k + w_k + sigma n_k,    d_{k+1} = d_k + DRIFT T,   w_{k+1} = w_k + RW sqrt(T) m_k

(DRIFT: SIM_BARO_DRIFT, a steady drift in m/s as ArduPilot's; RW: SIM_BARO_RW, a random walk,
the slow wander of a real sensor) and the pressure reported is p(h_meas), so pressure, pressure
altitude and the noise stay consistent. Temperature: T(h_true) in degrees Celsius, noise-free.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

ISA_T0 = 288.15
"""Sea-level temperature, K."""
ISA_P0 = 101325.0
"""Sea-level pressure, Pa."""
ISA_LAPSE = 0.0065
"""Temperature lapse rate in the troposphere, K/m."""
ISA_G0 = 9.80665
"""Standard gravity, m/s^2."""
ISA_R = 287.05287
"""Specific gas constant of dry air, J/(kg K)."""
ISA_EXP = ISA_G0 / (ISA_R * ISA_LAPSE)
"""The exponent g0 / (R L) = 5.25588."""
KELVIN = 273.15
"""0 degC in K."""
ISA_R0 = 6356766.0
"""Earth radius for geopotential altitude, m (US Standard Atmosphere 1976)."""

BARO_S_DRIFT = 0
"""Accumulated steady drift, m."""
BARO_S_WALK = 1
"""Random-walk drift, m."""
BARO_S_SIZE = 2

BARO_P_RND = 0
BARO_P_DRIFT = 1
BARO_P_RW = 2
BARO_P_SIZE = 3

BARO_DRAWS = 2
"""Standard normals per sample: white noise, random-walk increment."""


@dataclass(frozen=True)
class BaroParams:
    """Noise and drift of the simulated barometer."""

    rnd: float
    """White noise, 1 sigma of each sample, in height, m (SIM_BARO_RND)."""
    drift: float
    """Steady drift of the altitude, m/s (SIM_BARO_DRIFT)."""
    rw: float
    """Random walk of the altitude, m/sqrt(s): its sigma after t seconds is rw sqrt(t) (SIM_BARO_RW)."""

    def __post_init__(self) -> None:
        for name in ("rnd", "rw"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"BaroParams.{name} must be finite and >= 0, got {v!r}")
        if not math.isfinite(self.drift):
            raise ValueError(f"BaroParams.drift must be finite, got {self.drift!r}")

    def vector(self) -> np.ndarray:
        """The BARO_P_* parameter vector the compiled step reads."""
        return np.array([self.rnd, self.drift, self.rw])


@njit(cache=True, error_model="numpy")
def geopotential_m(h):
    """Geopotential altitude of the geometric altitude h (m above mean sea level), m'."""
    return ISA_R0 * h / (ISA_R0 + h)


@njit(cache=True, error_model="numpy")
def isa_pressure_pa(h):
    """ISA static pressure at the geometric altitude h (m above mean sea level), Pa."""
    return ISA_P0 * ((ISA_T0 - ISA_LAPSE * geopotential_m(h)) / ISA_T0) ** ISA_EXP


@njit(cache=True, error_model="numpy")
def isa_temperature_k(h):
    """ISA temperature at the geometric altitude h (m), K."""
    return ISA_T0 - ISA_LAPSE * geopotential_m(h)


@njit(cache=True, error_model="numpy")
def isa_altitude_m(p_pa):
    """Pressure altitude (geometric, m above mean sea level) of a static pressure: isa_pressure_pa's inverse."""
    H = ISA_T0 / ISA_LAPSE * (1.0 - (p_pa / ISA_P0) ** (1.0 / ISA_EXP))
    return ISA_R0 * H / (ISA_R0 - H)


@njit(cache=True, error_model="numpy")
def baro_step(state, alt_true, p, noise, dt):
    """One barometer sample: (new state, pressure hPa, pressure altitude m, temperature degC).

    state: BARO_S_*; alt_true: true altitude above mean sea level, m; p: BARO_P_*;
    noise: BARO_DRAWS standard normals; dt: sample period, s.
    """
    h = alt_true + state[BARO_S_DRIFT] + state[BARO_S_WALK] + p[BARO_P_RND] * noise[0]
    new = state.copy()
    new[BARO_S_DRIFT] = state[BARO_S_DRIFT] + p[BARO_P_DRIFT] * dt
    new[BARO_S_WALK] = state[BARO_S_WALK] + p[BARO_P_RW] * math.sqrt(dt) * noise[1]
    return new, isa_pressure_pa(h) / 100.0, h, isa_temperature_k(alt_true) - KELVIN
