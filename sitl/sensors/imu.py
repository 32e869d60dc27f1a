"""The inertial measurement unit: accelerometer (specific force) and gyroscope (body rates), FRD.

Model, per axis and per sample k (one sample per control period T):

    reading_k = truth_k + b_const + sigma_on z_on + w_k + sigma n_k
    w_{k+1}  = w_k + RW sqrt(T) m_k

``b_const`` is ArduPilot's SIM_ACC1_BIAS / SIM_GYR1_BIAS vector, ``z_on`` three standard normals
drawn once when the unit is switched on (the turn-on bias, scaled by SIM_*_BON), ``w`` the bias
random walk (its standard deviation grows as RW sqrt(t)), ``n`` and ``m`` standard normals.
``sigma`` is the 1-sigma noise of one sample (SIM_ACC1_RND, SIM_GYR1_RND): ArduPilot's meaning.
A noise density D (unit/sqrt(Hz), how PX4's Gazebo plugin states it) corresponds to
sigma = D / sqrt(T) for a sampler integrating over the period T (Maybeck, Eq. 4-114 in PX4's
gazebo_imu_plugin), which is how the defaults were derived (docs/sensors.md).

The accelerometer reads truth[TRUTH_SF], the specific force (what an ideal accelerometer reads,
(0, 0, -g) at rest); the gyroscope truth[TRUTH_RATE].

Pure and compiled: ``imu_step(state, sf, rates, p, noise, dt)`` returns the new state and the
two readings; ``noise`` is this period's IMU_DRAWS standard normals from the IMU's own seeded
generator, so the arithmetic is bit-identical for the same draws.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

# ---------------------------------------------------------------- parameter vector (compiled side)
IMU_P_ACC_RND = 0
"""Accelerometer white noise, 1 sigma per sample, m/s^2."""
IMU_P_GYR_RND = 1
"""Gyroscope white noise, 1 sigma per sample, rad/s."""
IMU_P_ACC_RW = 2
"""Accelerometer bias random walk, m/s^2/sqrt(s)."""
IMU_P_GYR_RW = 3
"""Gyroscope bias random walk, rad/s/sqrt(s)."""
IMU_P_ACC_BON = 4
"""Accelerometer turn-on bias, 1 sigma, m/s^2."""
IMU_P_GYR_BON = 5
"""Gyroscope turn-on bias, 1 sigma, rad/s."""
IMU_P_ACC_BIAS = 6
"""Accelerometer constant bias FRD, m/s^2 (3 values)."""
IMU_P_GYR_BIAS = 9
"""Gyroscope constant bias FRD, rad/s (3 values)."""
IMU_P_SIZE = 12

# ---------------------------------------------------------------- state vector
IMU_S_ACC_WALK = 0
"""Accelerometer bias random walk, m/s^2 (3 values)."""
IMU_S_GYR_WALK = 3
"""Gyroscope bias random walk, rad/s (3 values)."""
IMU_S_ACC_ON = 6
"""Standard normals of the accelerometer turn-on bias (3 values; scaled by the BON parameter)."""
IMU_S_GYR_ON = 9
"""Standard normals of the gyroscope turn-on bias (3 values)."""
IMU_S_SIZE = 12

ACC_RANGE = 16.0 * 9.80665
"""Accelerometer full scale, m/s^2 per axis (+-16 g, a common consumer IMU range): a reading beyond
it clips, as a real one does (a hard touchdown's one-period impulse goes past it)."""
GYR_RANGE = math.radians(2000.0)
"""Gyroscope full scale, rad/s per axis (+-2000 deg/s)."""

IMU_DRAWS = 12
"""Standard normals per sample: accel white (3), gyro white (3), accel walk (3), gyro walk (3)."""
IMU_TURN_ON_DRAWS = 6
"""Standard normals drawn once at switch-on: accel (3) then gyro (3) turn-on bias."""


@dataclass(frozen=True)
class ImuParams:
    """Noise and bias of the simulated IMU (one accelerometer, one gyroscope)."""

    acc_rnd: float
    """Accelerometer white noise, 1 sigma of each sample, m/s^2 (SIM_ACC1_RND)."""
    gyr_rnd: float
    """Gyroscope white noise, 1 sigma of each sample, rad/s (SIM_GYR1_RND is in deg/s)."""
    acc_rw: float
    """Accelerometer bias random walk, m/s^2/sqrt(s): bias sigma after t seconds is acc_rw sqrt(t) (SIM_ACC1_RW)."""
    gyr_rw: float
    """Gyroscope bias random walk, rad/s/sqrt(s) (SIM_GYR1_RW)."""
    acc_bon: float
    """Accelerometer turn-on bias, 1 sigma per axis, m/s^2 (SIM_ACC1_BON)."""
    gyr_bon: float
    """Gyroscope turn-on bias, 1 sigma per axis, rad/s (SIM_GYR1_BON)."""
    acc_bias: tuple[float, float, float]
    """Accelerometer constant bias FRD, m/s^2 (SIM_ACC1_BIAS_X/_Y/_Z)."""
    gyr_bias: tuple[float, float, float]
    """Gyroscope constant bias FRD, rad/s (SIM_GYR1_BIAS_X/_Y/_Z)."""

    def __post_init__(self) -> None:
        for name in ("acc_rnd", "gyr_rnd", "acc_rw", "gyr_rw", "acc_bon", "gyr_bon"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"ImuParams.{name} must be finite and >= 0, got {v!r}")
        for name in ("acc_bias", "gyr_bias"):
            v = getattr(self, name)
            if len(v) != 3 or not all(math.isfinite(c) for c in v):
                raise ValueError(f"ImuParams.{name} must be three finite numbers, got {v!r}")

    def vector(self) -> np.ndarray:
        """The IMU_P_* parameter vector the compiled step reads."""
        p = np.empty(IMU_P_SIZE)
        p[IMU_P_ACC_RND], p[IMU_P_GYR_RND] = self.acc_rnd, self.gyr_rnd
        p[IMU_P_ACC_RW], p[IMU_P_GYR_RW] = self.acc_rw, self.gyr_rw
        p[IMU_P_ACC_BON], p[IMU_P_GYR_BON] = self.acc_bon, self.gyr_bon
        p[IMU_P_ACC_BIAS:IMU_P_ACC_BIAS + 3] = self.acc_bias
        p[IMU_P_GYR_BIAS:IMU_P_GYR_BIAS + 3] = self.gyr_bias
        return p


def imu_initial_state(turn_on: np.ndarray) -> np.ndarray:
    """State at switch-on: no walk yet, the IMU_TURN_ON_DRAWS standard normals of the turn-on bias."""
    s = np.zeros(IMU_S_SIZE)
    s[IMU_S_ACC_ON:IMU_S_ACC_ON + 3] = turn_on[0:3]
    s[IMU_S_GYR_ON:IMU_S_GYR_ON + 3] = turn_on[3:6]
    return s


@njit(cache=True, error_model="numpy")
def imu_step(state, sf, rates, p, noise, dt):
    """One IMU sample: (new state, accelerometer m/s^2 FRD, gyroscope rad/s FRD).

    state: IMU_S_* vector; sf: true specific force FRD (3); rates: true body rates FRD (3);
    p: IMU_P_* vector; noise: IMU_DRAWS standard normals; dt: sample period, s.
    """
    new = state.copy()
    acc = np.empty(3)
    gyr = np.empty(3)
    sq = math.sqrt(dt)
    for i in range(3):
        acc[i] = (sf[i] + p[IMU_P_ACC_BIAS + i] + p[IMU_P_ACC_BON] * state[IMU_S_ACC_ON + i]
                  + state[IMU_S_ACC_WALK + i] + p[IMU_P_ACC_RND] * noise[i])
        gyr[i] = (rates[i] + p[IMU_P_GYR_BIAS + i] + p[IMU_P_GYR_BON] * state[IMU_S_GYR_ON + i]
                  + state[IMU_S_GYR_WALK + i] + p[IMU_P_GYR_RND] * noise[3 + i])
        acc[i] = min(max(acc[i], -ACC_RANGE), ACC_RANGE)  # the sensor's full scale
        gyr[i] = min(max(gyr[i], -GYR_RANGE), GYR_RANGE)
        new[IMU_S_ACC_WALK + i] = state[IMU_S_ACC_WALK + i] + p[IMU_P_ACC_RW] * sq * noise[6 + i]
        new[IMU_S_GYR_WALK + i] = state[IMU_S_GYR_WALK + i] + p[IMU_P_GYR_RW] * sq * noise[9 + i]
    return new, acc, gyr
