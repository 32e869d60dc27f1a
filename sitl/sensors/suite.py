"""The vehicle's sensor suite: IMU, magnetometer, barometer and GPS receiver, sampled in lockstep.

The SITL server builds one ``SensorSuite`` per vehicle and calls ``sample(t_us, truth)`` exactly
once per control period with the model's truth vector (``quadcore.wire.sim_layout`` TRUTH_*); it
returns the HIL_SENSOR vector (SENSOR_*) and, on the periods the receiver outputs a fix, the
HIL_GPS vector (GPS_*). ``set_params`` applies SIM_* changes at run time and keeps the sensors'
states (biases, walks); ``inject`` applies MAV_CMD_INJECT_FAILURE's sensor faults
(``sitl.sensors.faults``).

Determinism: the suite spawns one child of the SeedSequence it is given per sensor, in this order:
imu, mag, baro, gps, faults, and each child's Generator is drawn a fixed number of numbers per
period whatever the parameters and faults (drawn BLOCK periods at a time, which changes nothing in
the sequence), so the same seed and the same parameter / fault history give the same samples bit
for bit, and changing one sensor's parameters leaves the others' noise untouched. No clock is read:
time is the t_us passed in.

Cost: one compiled kernel per period does the IMU, magnetometer, barometer, the GPS error walk,
the delay line and the HIL_SENSOR faults; the GPS fix (geodetic conversion) is assembled in Python
only on fix periods (5 Hz by default).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numba import njit

from quadcore.frames import GeoOrigin
from quadcore.geomag import earth_field_ned
from quadcore.sim_params import SIM_PARAM_BY_NAME
from quadcore.wire.sim_layout import (
    FIELD_ALL,
    SENSOR_ACC,
    SENSOR_FIELDS,
    SENSOR_GYRO,
    SENSOR_MAG,
    SENSOR_PALT,
    SENSOR_PRESS,
    SENSOR_SIZE,
    SENSOR_TEMP,
    TRUTH_POS,
    TRUTH_Q,
    TRUTH_RATE,
    TRUTH_SF,
    TRUTH_SIZE,
    TRUTH_VEL,
)
from sitl.sensors.barometer import BARO_DRAWS, BARO_P_SIZE, BARO_S_SIZE, BaroParams, baro_step
from sitl.sensors.faults import (
    FAILURE_TYPE_GARBAGE,
    FAILURE_TYPE_OFF,
    FAILURE_TYPE_OK,
    FAILURE_TYPE_STUCK,
    FAILURE_TYPE_WRONG,
    FAILURE_UNIT_SENSOR_GPS,
    FAILURE_UNIT_SYSTEM_MOTOR,
    FAULT_DRAWS,
    FU_INTERMITTENT,
    INTERMITTENT_DWELL_S,
    apply_gps_fault,
    apply_sensor_faults,
    check_failure,
    garbage_blackout_s,
    intermittent_step,
)
from sitl.sensors.gps import GPS_DRAWS, GPS_INITIAL_DRAWS, GpsParams, gps_fix, gps_walk_step
from sitl.sensors.imu import IMU_DRAWS, IMU_P_SIZE, IMU_S_SIZE, IMU_TURN_ON_DRAWS, ImuParams, imu_initial_state, imu_step
from sitl.sensors.magnetometer import MAG_DRAWS, MagParams, mag_step

BLOCK = 250
"""Periods of random numbers drawn at a time from each generator (one second at 250 Hz)."""
MAX_LAG_MS = SIM_PARAM_BY_NAME["SIM_GPS1_LAG_MS"].max
"""Longest latency the delay line holds, ms."""

# Columns of the one block of a period's random numbers (each sensor's own generator fills its own
# columns): the kernel reads one row of one array instead of five arrays' rows (five views and
# five arguments a period).
N_IMU = 0
N_MAG = N_IMU + IMU_DRAWS
N_BARO = N_MAG + MAG_DRAWS
N_GPS = N_BARO + BARO_DRAWS
N_FAULT = N_GPS + GPS_DRAWS
N_SIZE = N_FAULT + FAULT_DRAWS

# The kernel's inputs travel in two float arrays instead of a dozen arguments (each argument costs
# ~60 ns to pass to a compiled function). Q_*: parameters, written by set_params; S_*: the
# sensors' states, advanced in place by the kernel (the suite's own arrays are views of it).
Q_DT, Q_HOME_ALT, Q_MAG_RND, Q_GPS_PHI, Q_P_FLIP, Q_FIELD = 0, 1, 2, 3, 4, 5
Q_IMU = Q_FIELD + 3
Q_BARO = Q_IMU + IMU_P_SIZE
Q_SIZE = Q_BARO + BARO_P_SIZE
S_IMU = 0
S_BARO = S_IMU + IMU_S_SIZE
S_GPS = S_BARO + BARO_S_SIZE
S_ON = S_GPS + GPS_INITIAL_DRAWS  # the GPS walk's state: one value per initial draw
S_STUCK = S_ON + 5
S_SIZE = S_STUCK + SENSOR_SIZE


def _value(values: Mapping[str, float], name: str) -> float:
    v = values.get(name)
    return float(SIM_PARAM_BY_NAME[name].default if v is None else v)


@dataclass(frozen=True)
class SensorParams:
    """Everything the sensor models need, in SI units (built from the SIM_* values)."""

    imu: ImuParams
    """Accelerometer and gyroscope."""
    mag: MagParams
    """Magnetometer."""
    baro: BaroParams
    """Barometer."""
    gps: GpsParams
    """GPS receiver."""

    @classmethod
    def from_sim_params(cls, values: Mapping[str, float]) -> "SensorParams":
        """From SIM_* values (name -> value, ArduPilot's units); a missing name takes its default."""
        v = lambda name: _value(values, name)  # noqa: E731 - a local shorthand
        imu = ImuParams(
            acc_rnd=v("SIM_ACC1_RND"),
            gyr_rnd=math.radians(v("SIM_GYR1_RND")),
            acc_rw=v("SIM_ACC1_RW"),
            gyr_rw=v("SIM_GYR1_RW"),
            acc_bon=v("SIM_ACC1_BON"),
            gyr_bon=v("SIM_GYR1_BON"),
            acc_bias=(v("SIM_ACC1_BIAS_X"), v("SIM_ACC1_BIAS_Y"), v("SIM_ACC1_BIAS_Z")),
            gyr_bias=(v("SIM_GYR1_BIAS_X"), v("SIM_GYR1_BIAS_Y"), v("SIM_GYR1_BIAS_Z")),
        )
        mag = MagParams(rnd=v("SIM_MAG_RND") / 1000.0)
        baro = BaroParams(rnd=v("SIM_BARO_RND"), drift=v("SIM_BARO_DRIFT"), rw=v("SIM_BARO_RW"))
        gps = GpsParams(
            enable=v("SIM_GPS1_ENABLE") != 0.0,
            hz=int(v("SIM_GPS1_HZ")),
            lag_ms=int(v("SIM_GPS1_LAG_MS")),
            numsats=int(v("SIM_GPS1_NUMSATS")),
            hnse=v("SIM_GPS1_HNSE"),
            vnse=v("SIM_GPS1_NOISE"),
            tc=v("SIM_GPS1_TC"),
            hwn=v("SIM_GPS1_HWN"),
            vwn=v("SIM_GPS1_VWN"),
            verr=(v("SIM_GPS1_VERR_X"), v("SIM_GPS1_VERR_Y"), v("SIM_GPS1_VERR_Z")),
            glitch=(v("SIM_GPS1_GLTCH_X"), v("SIM_GPS1_GLTCH_Y"), v("SIM_GPS1_GLTCH_Z")),
        )
        return cls(imu, mag, baro, gps)

    @classmethod
    def defaults(cls) -> "SensorParams":
        """The SIM_* defaults (docs/sensors.md)."""
        return cls.from_sim_params({})

    @classmethod
    def exact(cls) -> "SensorParams":
        """Noise-free, bias-free sensors (GPS latency, rate and satellites as by default)."""
        zero = {
            name: 0.0
            for name in SIM_PARAM_BY_NAME
            if name.startswith(("SIM_ACC1_", "SIM_GYR1_", "SIM_MAG_", "SIM_BARO_"))
            or name in ("SIM_GPS1_HNSE", "SIM_GPS1_NOISE", "SIM_GPS1_HWN", "SIM_GPS1_VWN")
            or name.startswith("SIM_GPS1_VERR_")
        }
        return cls.from_sim_params(zero)


@njit(cache=True, error_model="numpy")
def _sample_kernel(truth, k, noise_blk, row, q, st, ring, modes, stuck_valid, out):
    """One period of every sensor: writes the HIL_SENSOR vector into out, advances the states in place.

    noise_blk[row]: the period's random numbers (N_* columns); q: the Q_* parameters; st: the S_*
    states; k: the period's index (the delay line's slot). False, and nothing done, if truth is not
    TRUTH_SIZE long (checked here, not in Python: a shape tuple a period).
    """
    if truth.shape[0] != TRUTH_SIZE:
        return False
    noise = noise_blk[row]
    imu_n = noise[N_IMU:N_MAG]
    mag_n = noise[N_MAG:N_BARO]
    baro_n = noise[N_BARO:N_GPS]
    gps_n = noise[N_GPS:N_FAULT]
    fault_u = noise[N_FAULT:N_SIZE]
    dt = q[Q_DT]
    imu_s = st[S_IMU:S_BARO]
    baro_s = st[S_BARO:S_GPS]
    gps_z = st[S_GPS:S_ON]
    on = st[S_ON:S_STUCK]
    stuck = st[S_STUCK:S_SIZE]
    new_imu, acc, gyr = imu_step(imu_s, truth[TRUTH_SF:TRUTH_SF + 3], truth[TRUTH_RATE:TRUTH_RATE + 3],
                                 q[Q_IMU:Q_BARO], imu_n, dt)
    imu_s[:] = new_imu
    mag = mag_step(truth[TRUTH_Q:TRUTH_Q + 4], q[Q_FIELD:Q_FIELD + 3], q[Q_MAG_RND], mag_n)
    new_baro, press, palt, temp = baro_step(baro_s, q[Q_HOME_ALT] - truth[TRUTH_POS + 2], q[Q_BARO:Q_SIZE],
                                            baro_n, dt)
    baro_s[:] = new_baro
    for i in range(3):
        out[SENSOR_ACC + i] = acc[i]
        out[SENSOR_GYRO + i] = gyr[i]
        out[SENSOR_MAG + i] = mag[i]
    out[SENSOR_PRESS] = press
    out[SENSOR_PALT] = palt
    out[SENSOR_TEMP] = temp
    out[SENSOR_FIELDS] = float(FIELD_ALL)
    apply_sensor_faults(modes, on, out, stuck, stuck_valid, fault_u)
    on[:] = intermittent_step(on, fault_u[FU_INTERMITTENT:FU_INTERMITTENT + 5], q[Q_P_FLIP])
    # GPS: the walk advances every period; the delay line keeps this period's truth position / velocity.
    gps_z[:] = gps_walk_step(gps_z, gps_n, q[Q_GPS_PHI])
    j = k % ring.shape[0]
    for i in range(3):
        ring[j, i] = truth[TRUTH_POS + i]
        ring[j, 3 + i] = truth[TRUTH_VEL + i]
    return True


class SensorSuite:
    """The simulated sensors of one vehicle (see the module docstring)."""

    def __init__(self, params: SensorParams, seed: np.random.SeedSequence, home: GeoOrigin, period_us: int):
        if period_us <= 0:
            raise ValueError(f"period_us must be > 0, got {period_us!r}")
        self.home = home
        self.period_us = int(period_us)
        self._dt = self.period_us * 1e-6
        imu_seq, mag_seq, baro_seq, gps_seq, fault_seq = seed.spawn(5)
        self._rng_imu = np.random.Generator(np.random.PCG64(imu_seq))
        self._rng_mag = np.random.Generator(np.random.PCG64(mag_seq))
        self._rng_baro = np.random.Generator(np.random.PCG64(baro_seq))
        self._rng_gps = np.random.Generator(np.random.PCG64(gps_seq))
        self._rng_fault = np.random.Generator(np.random.PCG64(fault_seq))
        self._q = np.zeros(Q_SIZE)
        self._st = np.zeros(S_SIZE)
        self._imu_s = self._st[S_IMU:S_BARO]
        self._baro_s = self._st[S_BARO:S_GPS]
        self._gps_z = self._st[S_GPS:S_ON]
        self._on = self._st[S_ON:S_STUCK]
        self._stuck = self._st[S_STUCK:S_SIZE]
        # Drawn once at switch-on, before any per-period block.
        self._imu_s[:] = imu_initial_state(self._rng_imu.standard_normal(IMU_TURN_ON_DRAWS))
        self._gps_z[:] = self._rng_gps.standard_normal(GPS_INITIAL_DRAWS)  # the walk starts stationary
        self._on[:] = 1.0
        self._field = earth_field_ned(home.lat, home.lon, home.alt)
        self._ring = np.zeros((int(math.ceil(MAX_LAG_MS * 1000.0 / self.period_us)) + 2, 6))
        self._modes = np.zeros(5, dtype=np.int64)
        self._stuck_valid = np.zeros(4, dtype=np.bool_)
        q = self._q
        q[Q_DT] = self._dt
        q[Q_HOME_ALT] = home.alt
        q[Q_FIELD : Q_FIELD + 3] = self._field
        q[Q_P_FLIP] = -math.expm1(-self._dt / INTERMITTENT_DWELL_S)
        self._gps_onset_us: int | None = None
        self._gps_blackout_s = 0.0
        self._gps_last_good: np.ndarray | None = None
        self._k = 0
        self._next_gps_us = 0
        self._noise_blk = np.empty((BLOCK, N_SIZE))
        self._gps_faulted = False  # a GPS failure was injected and the next sample has not seen it yet
        self.set_params(params)

    # ------------------------------------------------------------ parameters and faults
    @property
    def params(self) -> SensorParams:
        """The parameters in force."""
        return self._params

    @property
    def field_ned(self) -> np.ndarray:
        """Earth's field at home, gauss NED (a copy)."""
        return self._field.copy()

    def set_params(self, params: SensorParams) -> None:
        """Apply new parameters from the next sample on; biases, walks and drifts carry over."""
        self._params = params
        q = self._q
        q[Q_IMU:Q_BARO] = params.imu.vector()
        q[Q_MAG_RND] = params.mag.rnd
        q[Q_BARO:Q_SIZE] = params.baro.vector()
        q[Q_GPS_PHI] = math.exp(-self._dt / params.gps.tc)
        self._lag_n = min(params.gps.lag_periods(self.period_us), self._ring.shape[0] - 1)
        self._gps_interval_us = params.gps.interval_us()

    def inject(self, unit: int, kind: int, instance: int = 0) -> None:
        """Apply MAV_CMD_INJECT_FAILURE (FAILURE_UNIT, FAILURE_TYPE, instance: 0 all, 1 the first).

        ValueError with the reason if unsupported. The motor unit (101) is accepted and ignored:
        the SITL server applies it to the plant.
        """
        check_failure(unit, kind, instance)
        if unit == FAILURE_UNIT_SYSTEM_MOTOR:
            return
        self._modes[unit] = kind
        if unit == FAILURE_UNIT_SENSOR_GPS:
            self._gps_faulted = True  # the next sample looks at it even without a fix due
            self._gps_onset_us = None  # WRONG / GARBAGE start at the next sample
            if kind == FAILURE_TYPE_OK:
                self._gps_blackout_s = 0.0

    def failures(self) -> dict[int, int]:
        """The active failures, FAILURE_UNIT -> FAILURE_TYPE (OK units left out)."""
        return {u: int(m) for u, m in enumerate(self._modes) if m != FAILURE_TYPE_OK}

    # ------------------------------------------------------------ sampling
    def sample(self, t_us: int, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """The sensors at simulated time t_us from the truth vector (TRUTH_*, float64[TRUTH_SIZE]).

        Returns (HIL_SENSOR vector float64[SENSOR_SIZE], HIL_GPS vector float64[GPS_SIZE] or None
        on the periods without a fix message). Call once per control period, in order.
        """
        k = self.begin_period()
        out = np.empty(SENSOR_SIZE)  # new each period: the caller may keep it
        if not _sample_kernel(truth, k, self._noise_blk, k % BLOCK, self._q, self._st, self._ring, self._modes,
                              self._stuck_valid, out):  # fmt: skip
            raise ValueError(f"truth must have shape ({TRUTH_SIZE},), got {truth.shape}")
        return out, self.end_period(t_us)

    def begin_period(self) -> int:
        """``sample`` up to its compiled kernel: the period's index k (the kernel's row is k % BLOCK),
        the block of random numbers drawn when it starts. Exactly one kernel call with
        ``kernel_arrays`` and then ``end_period`` must follow (``sitl.period`` runs the kernel)."""
        k = self._k
        if k % BLOCK == 0:
            blk = self._noise_blk
            blk[:, N_IMU:N_MAG] = self._rng_imu.standard_normal((BLOCK, IMU_DRAWS))
            blk[:, N_MAG:N_BARO] = self._rng_mag.standard_normal((BLOCK, MAG_DRAWS))
            blk[:, N_BARO:N_GPS] = self._rng_baro.standard_normal((BLOCK, BARO_DRAWS))
            blk[:, N_GPS:N_FAULT] = self._rng_gps.standard_normal((BLOCK, GPS_DRAWS))
            blk[:, N_FAULT:N_SIZE] = self._rng_fault.random((BLOCK, FAULT_DRAWS))
        return k

    @property
    def kernel_arrays(self) -> tuple[np.ndarray, ...]:
        """(random block, Q_* parameters, S_* states, delay line, fault modes, stuck validity):
        ``_sample_kernel``'s arrays, fixed for the suite's life (written and advanced in place)."""
        return self._noise_blk, self._q, self._st, self._ring, self._modes, self._stuck_valid

    def fix_due(self, t_us: int) -> bool:
        """Whether ``end_period(t_us)`` may return a fix (a fix is due or a GPS fault is to start)."""
        return t_us >= self._next_gps_us or self._gps_faulted

    def end_period(self, t_us: int) -> np.ndarray | None:
        """``sample`` after its kernel: the HIL_GPS vector of period t_us, or None on the periods without one."""
        k = self._k
        self._k = k + 1
        if t_us < self._next_gps_us and not self._gps_faulted:
            return None  # the common period: no fix due, no GPS fault to start
        i = k % BLOCK
        blk = self._noise_blk
        noise = blk[i]
        gps_mode = int(self._modes[FAILURE_UNIT_SENSOR_GPS])
        fault_u = noise[N_FAULT:N_SIZE]
        if self._gps_onset_us is None and gps_mode in (FAILURE_TYPE_WRONG, FAILURE_TYPE_GARBAGE):
            self._gps_onset_us = t_us
            self._gps_blackout_s = garbage_blackout_s(fault_u)
        self._gps_faulted = False  # its onset is taken (or it needs none)
        if t_us < self._next_gps_us:
            return None
        gps_n = noise[N_GPS:N_FAULT]
        interval = self._gps_interval_us
        self._next_gps_us = (t_us // interval + 1) * interval
        j = (k - self._lag_n) % self._ring.shape[0] if k >= self._lag_n else 0
        row = self._ring[j]
        fix = gps_fix(self._params.gps, self.home, row[0:3], row[3:6], self._gps_z, gps_n)
        if gps_mode == FAILURE_TYPE_OK:
            self._gps_last_good = fix
            return fix
        since = 0.0 if self._gps_onset_us is None else (t_us - self._gps_onset_us) * 1e-6
        reported = apply_gps_fault(gps_mode, fix, self._gps_last_good, bool(self._on[FAILURE_UNIT_SENSOR_GPS] >= 0.5),
                                   since, self._gps_blackout_s, fault_u)
        if gps_mode not in (FAILURE_TYPE_OFF, FAILURE_TYPE_STUCK):
            self._gps_last_good = fix
        return reported
