"""Which sensors are alive: freshness and plausibility of what the simulator link delivers.

A real autopilot learns of a failed sensor from what the sensor sends (or stops sending), never
from the simulator: a unit switched OFF stops setting its ``fields_updated`` bits, a GARBAGE unit
sends values no healthy sensor could, a GPS that lost its fix reports fix type < 3. This module
turns that into one health bit per sensor (SYS_STATUS ``onboard_control_sensors_health``) and an
announcement when one changes. Pure: time is the simulated time of the frame.

A sensor is healthy while it has delivered a plausible sample within its timeout AND none of its
fresh samples within that timeout was implausible. The second condition matters for GARBAGE
(uniform over the sensor's range): about half of a garbage gyro's or accelerometer's vectors lie
inside the range sphere, so "a good sample lately" alone would call a garbage sensor healthy.
Plausible means within the sensor's range and, for the barometer (whose garbage stays inside
300-1100 hPa), no pressure step between consecutive samples that no flight and no noise could
make: PX4's data validator likewise flags a sensor on error density, not on its last good sample.

Two failures send fresh, in-range values and need other cues (MAV_CMD_INJECT_FAILURE STUCK and WRONG):

- Stuck (PX4's DataValidator ERROR_FLAG_STALE_DATA: more than VALUE_EQUAL_COUNT_DEFAULT = 100 equal
  values in a row): a sensor whose noise is known to be above zero (``SensorNoise``) cannot repeat
  its sample bit for bit; one that does for ``stuck_s`` is frozen. Judged only for such sensors: a
  noise-free simulated sensor on a parked vehicle repeats legitimately (PX4 flags it; we do not).
  GPS: latitude, longitude and altitude repeated for ``gps_stuck_s`` while the receiver reports a fix.
- Inconsistent (WRONG: a plausible offset): the estimator's innovation gate rejects the sensor's
  samples (test ratio >= 1) for ``reject_s`` without a break, as PX4's EKF2 flags a height or heading
  source whose innovations keep failing. Judged for the barometer and the magnetometer, whose raw
  test ratios the filter reports every sample. The filter already leaves such samples out (its gate),
  so such a unit is reported but not hidden from it; it is healthy again once its samples pass.
  What this catches depends on the gates: WRONG's +10 m barometer (4x its gate) is flagged in ~1.1 s;
  WRONG's 45 deg magnetometer sits at the default heading gate (EKF2_HDG_GATE x EKF2_HEAD_NOISE = 45
  deg) and is accepted, as WRONG's gyro / accelerometer offsets are absorbed by the bias states and
  GPS's smooth drift by the velocity fusion: no monitor without a redundant sensor can see those.

Timeouts follow the spirit of PX4's sensor timeouts (a few samples of the slowest rate, well
under a second), so a failure is reported within the time a ground station would notice it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, NamedTuple

import numpy as np
from numba import njit
from pymavlink.dialects.v20 import common as M

from quadcore.wire.sim_layout import (
    FIELD_ACC,
    FIELD_GYRO,
    FIELD_MAG,
    FIELD_PRESS,
    GPS_ALT,
    GPS_FIX,
    GPS_LAT,
    GPS_LON,
    GPS_SATS,
    GPS_SIZE,
    SENSOR_ACC,
    SENSOR_FIELDS,
    SENSOR_GYRO,
    SENSOR_MAG,
    SENSOR_PRESS,
)


@dataclass(frozen=True)
class HealthLimits:
    """When a sensor counts as failed."""

    imu_timeout_s: float = 0.1
    """No accelerometer or gyro sample for this long, s (25 periods at 250 Hz)."""
    mag_timeout_s: float = 0.5
    """No magnetometer sample for this long, s."""
    baro_timeout_s: float = 0.5
    """No barometer sample for this long, s."""
    gps_timeout_s: float = 1.0
    """No 3D fix from the receiver for this long, s, until its message rate is known."""
    gps_missed: float = 3.0
    """Then: no 3D fix for this many of the receiver's message intervals (0.6 s at the default
    5 Hz, 3 s at 1 Hz): a lost fix shows within a second at any rate, and messages arriving on time
    never look late."""
    # One implausible sample alone is an impact (the period of a touchdown, when the ground stops the
    # vehicle at once), not a failed sensor: a sensor is unhealthy from its second implausible sample
    # within its timeout. Garbage is implausible again and again.
    acc_full_scale: float = 16.0 * 9.80665
    """The accelerometer's full scale per axis, m/s^2: a reading clipped there is saturated, not garbage."""
    gyro_full_scale: float = math.radians(2000.0)
    """The gyroscope's full scale per axis, rad/s."""
    acc_max: float = 16.0 * 9.81
    """Largest plausible specific force, m/s^2 (a 16 g accelerometer range)."""
    gyro_max: float = math.radians(2000.0)
    """Largest plausible rate, rad/s (a 2000 deg/s gyro range)."""
    mag_min: float = 0.05
    """Smallest plausible field magnitude, gauss (the Earth's is 0.25-0.65)."""
    mag_max: float = 2.0
    """Largest plausible field magnitude, gauss."""
    press_min: float = 300.0
    """Lowest plausible static pressure, hPa (about 9 km)."""
    press_max: float = 1100.0
    """Highest plausible static pressure, hPa."""
    press_step_max: float = 2.0
    """Largest plausible pressure change between consecutive barometer samples, hPa (about 17 m at
    sea level; a multirotor moves centimetres in one 4 ms period and the noise is ~0.01 hPa)."""
    stuck_s: float = 0.4
    """A noisy gyro, accelerometer, magnetometer or barometer repeating its sample bit for bit this
    long is stuck, s (PX4's 100 equal values in a row, at 250 Hz)."""
    gps_stuck_s: float = 1.0
    """A noisy receiver repeating its position bit for bit this long while reporting a 3D fix is stuck,
    s (5 fixes at 5 Hz; the 1 cm resolution of HIL_GPS makes a repeat of all three ~1e-3 per fix)."""
    reject_s: float = 1.0
    """The estimator rejecting a barometer or magnetometer for this long without a break makes it
    inconsistent (unhealthy), s."""


@dataclass(frozen=True)
class SensorNoise:
    """What the health monitor knows of each sensor's noise: enough to know a healthy one never repeats.

    In SITL the noise is the simulator's SIM_* parameters (which the autopilot owns and relays); a
    real autopilot would take it from the sensor's datasheet. 0 = noise-free (or unknown): such a
    sensor may repeat its sample exactly, and is never judged stuck.
    """

    gyro: float = 0.0
    """Gyroscope white noise, 1 sigma per sample, deg/s (SIM_GYR1_RND)."""
    accel: float = 0.0
    """Accelerometer white noise, 1 sigma per sample, m/s^2 (SIM_ACC1_RND)."""
    mag: float = 0.0
    """Magnetometer white noise, 1 sigma per sample, mGauss (SIM_MAG_RND)."""
    baro: float = 0.0
    """Barometer noise, 1 sigma in height per sample, m (SIM_BARO_RND)."""
    gps: float = 0.0
    """GPS white position noise per fix, the larger of horizontal and vertical, m (SIM_GPS1_HWN, SIM_GPS1_VWN)."""

    @classmethod
    def from_params(cls, get: Callable[[str], float]) -> "SensorNoise":
        """From the SIM_* values, ``get(name)`` (e.g. the autopilot's parameter store)."""
        return cls(gyro=get("SIM_GYR1_RND"), accel=get("SIM_ACC1_RND"), mag=get("SIM_MAG_RND"),
                   baro=get("SIM_BARO_RND"), gps=max(get("SIM_GPS1_HWN"), get("SIM_GPS1_VWN")))  # fmt: skip


NOISE_PARAMS = ("SIM_GYR1_RND", "SIM_ACC1_RND", "SIM_MAG_RND", "SIM_BARO_RND", "SIM_GPS1_HWN", "SIM_GPS1_VWN")
"""The parameters SensorNoise.from_params reads (a change of one is passed on to the monitor)."""


class Unit(NamedTuple):
    """One monitored sensor: its name for the operator and its SYS_STATUS bit."""

    name: str
    bit: int


GYRO = Unit("Gyro", M.MAV_SYS_STATUS_SENSOR_3D_GYRO)
ACCEL = Unit("Accelerometer", M.MAV_SYS_STATUS_SENSOR_3D_ACCEL)
MAG = Unit("Magnetometer", M.MAV_SYS_STATUS_SENSOR_3D_MAG)
BARO = Unit("Barometer", M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE)
GPS = Unit("GPS", M.MAV_SYS_STATUS_SENSOR_GPS)
UNITS = (GYRO, ACCEL, MAG, BARO, GPS)
"""In the kernel's unit order (also MAV_CMD_INJECT_FAILURE's FAILURE_UNIT numbers 0-4)."""
ALL_BITS = GYRO.bit | ACCEL.bit | MAG.bit | BARO.bit | GPS.bit
_UNIT_BITS = np.array([u.bit for u in UNITS], dtype=np.int64)

# ------------------------------------------------------------------ the compiled monitor's arrays
# State (per unit, 5 each, in UNITS order): time of the newest fresh plausible sample, of the newest
# implausible one that was a second within its window (a failure), of the newest implausible one,
# and of the first of the present run of bit-identical samples; then the previous samples compared.
H_LAST, H_BAD, H_ODD, H_RUN, H_REJ = 0, 5, 10, 15, 20
"""H_REJ: start of the present unbroken rejection by the estimator (inf: not rejected)."""
H_PREV = 25
"""Previous fresh sample: gyro 25-27, accel 28-30, mag 31-33, pressure 34, GPS lat, lon, alt 35-37."""
H_PRESS_T, H_PRESS_V, H_GPS_T, H_GPS_INT, H_GPS_FIX, H_GPS_SATS = 38, 39, 40, 41, 42, 43
"""Newest barometer sample (time, hPa; time -inf before any); newest GPS message time (-inf before
any) and the interval before it (-1 until two came); its fix type and satellites."""
H_IMPLAUSIBLE, H_STUCK, H_REJECTED, H_ODD_NOW, H_SIZE = 44, 45, 46, 47, 48
"""Bits of the units now unhealthy for implausible data, stuck data, the estimator's rejection; then
(H_ODD_NOW) bits of the magnetometer or barometer if its sample in the newest frame is fresh and
implausible, healthy or not (see SensorHealth.trusted)."""

(L_IMU_TO, L_MAG_TO, L_BARO_TO, L_GPS_TO, L_GPS_MISSED, L_ACC_FS, L_GYRO_FS, L_ACC_MAX, L_GYRO_MAX, L_MAG_MIN,
 L_MAG_MAX, L_P_MIN, L_P_MAX, L_P_STEP, L_STUCK, L_GPS_STUCK, L_REJECT, L_JUDGE, L_SIZE) = (
    0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 22)
"""Limits array: HealthLimits' fields, then (L_JUDGE, 5) 1.0 for each unit whose stuck check applies."""
HW_SIZE = H_SIZE + L_SIZE
"""The monitor's workspace (SensorHealth.workspace): its state (H_*), then its limits (L_*), one array
so that a compiled caller passes the monitor as one argument."""

_HAS_PREV = (SENSOR_GYRO, SENSOR_ACC, SENSOR_MAG)


def limits_array(limits: HealthLimits, noise: SensorNoise | None) -> np.ndarray:
    """The kernel's limits vector (L_* layout)."""
    n = noise or SensorNoise()
    judge = [1.0 if v > 0.0 else 0.0 for v in (n.gyro, n.accel, n.mag, n.baro, n.gps)]
    return np.array([limits.imu_timeout_s, limits.mag_timeout_s, limits.baro_timeout_s, limits.gps_timeout_s,
                     limits.gps_missed, limits.acc_full_scale, limits.gyro_full_scale, limits.acc_max,
                     limits.gyro_max, limits.mag_min, limits.mag_max, limits.press_min, limits.press_max,
                     limits.press_step_max, limits.stuck_s, limits.gps_stuck_s, limits.reject_s, *judge])  # fmt: skip


def new_state() -> np.ndarray:
    """The monitor's state before any frame (H_* layout)."""
    hs = np.zeros(H_SIZE)
    hs[H_LAST:H_REJ] = -math.inf
    hs[H_REJ:H_REJ + 5] = math.inf
    hs[H_PRESS_T] = hs[H_GPS_T] = -math.inf
    hs[H_GPS_INT] = -1.0
    return hs


@njit(cache=True, error_model="numpy")
def _norm3(v, at):
    return math.sqrt(v[at] ** 2 + v[at + 1] ** 2 + v[at + 2] ** 2)


@njit(cache=True, error_model="numpy")
def _clipped(v, at, full_scale):
    """An axis at its full scale: a working sensor that saturated (a hard touchdown), not garbage."""
    for i in range(3):
        if abs(abs(v[at + i]) - full_scale) <= 1e-6 * full_scale:
            return True
    return False


@njit(cache=True, error_model="numpy")
def _plausible(sensors, lim):
    """(gyro, accel, mag, baro) values that a working sensor could give (finite, within range).

    A reading with an axis exactly at full scale is a saturated working sensor, whatever its magnitude.
    """
    gyro = _norm3(sensors, SENSOR_GYRO)
    acc = _norm3(sensors, SENSOR_ACC)
    if gyro > lim[L_GYRO_MAX] and _clipped(sensors, SENSOR_GYRO, lim[L_GYRO_FS]):
        gyro = 0.0
    if acc > lim[L_ACC_MAX] and _clipped(sensors, SENSOR_ACC, lim[L_ACC_FS]):
        acc = 0.0
    mag = _norm3(sensors, SENSOR_MAG)
    press = sensors[SENSOR_PRESS]
    # NaN compares False: garbage that is not a number fails too.
    return (gyro <= lim[L_GYRO_MAX], acc <= lim[L_ACC_MAX], lim[L_MAG_MIN] <= mag <= lim[L_MAG_MAX],
            lim[L_P_MIN] <= press <= lim[L_P_MAX])  # fmt: skip


@njit(cache=True, error_model="numpy")
def _same_run(hs, u, at, v, n, t):
    """Compare a fresh sample (n values of v from at) with the unit's previous one; a change restarts its run."""
    p = H_PREV + 3 * u
    same = True
    for i in range(n):
        if v[at + i] != hs[p + i]:
            same = False
        hs[p + i] = v[at + i]
    if not same:
        hs[H_RUN + u] = t


@njit(cache=True, error_model="numpy")
def health_step(hs, lim, sensors, gps, has_gps, t_us, ratio_mag, ratio_baro):
    """Fold one frame into the monitor's state hs (H_* layout); returns the SYS_STATUS health bits.

    ratio_mag, ratio_baro: the estimator's newest raw test ratios of the two (>= 1: rejected; 0 before
    it tests them). Pure apart from hs; the caller announces changes.
    """
    t = t_us * 1e-6
    fields = int(sensors[SENSOR_FIELDS])
    ok_gyro, ok_acc, ok_mag, ok_baro = _plausible(sensors, lim)
    if fields & FIELD_PRESS:
        press = sensors[SENSOR_PRESS]
        if t - hs[H_PRESS_T] <= lim[L_BARO_TO] and abs(press - hs[H_PRESS_V]) > lim[L_P_STEP]:
            ok_baro = False
        hs[H_PRESS_T] = t
        hs[H_PRESS_V] = press
    imu_to, mag_to, baro_to = lim[L_IMU_TO], lim[L_MAG_TO], lim[L_BARO_TO]
    odd_now = 0
    for u in range(4):
        if u == 0:
            fresh, ok, window = fields & FIELD_GYRO == FIELD_GYRO, ok_gyro, imu_to
        elif u == 1:
            fresh, ok, window = fields & FIELD_ACC == FIELD_ACC, ok_acc, imu_to
        elif u == 2:
            fresh, ok, window = fields & FIELD_MAG == FIELD_MAG, ok_mag, mag_to
        else:
            fresh, ok, window = (fields & FIELD_PRESS) != 0, ok_baro, baro_to
        if fresh:
            if ok:
                hs[H_LAST + u] = t
                if u == 3:
                    _same_run(hs, u, SENSOR_PRESS, sensors, 1, t)
                else:
                    _same_run(hs, u, SENSOR_GYRO if u == 0 else (SENSOR_ACC if u == 1 else SENSOR_MAG), sensors, 3, t)
            else:
                if t - hs[H_ODD + u] <= window:  # a second one within the window: a failed sensor
                    hs[H_BAD + u] = t
                hs[H_ODD + u] = t
                # A magnetometer or barometer value out of range (or a pressure step) is no measurement
                # at all. An IMU vector outside the range sphere can be one: an impact (a touchdown
                # reads 2155 deg/s with every axis within the 2000 deg/s full scale), which is fused.
                if u >= 2:
                    odd_now |= _UNIT_BITS[u]
        # The estimator's verdict counts only on samples it was given (fresh and plausible).
        ratio = ratio_mag if u == 2 else (ratio_baro if u == 3 else 0.0)
        if not (fresh and ok) or not ratio >= 1.0:
            hs[H_REJ + u] = math.inf
        elif hs[H_REJ + u] == math.inf:
            hs[H_REJ + u] = t
    if has_gps:
        if t > hs[H_GPS_T] and hs[H_GPS_T] != -math.inf:
            hs[H_GPS_INT] = t - hs[H_GPS_T]
        hs[H_GPS_T] = t
        hs[H_GPS_FIX] = int(gps[GPS_FIX])
        hs[H_GPS_SATS] = int(gps[GPS_SATS])
        if hs[H_GPS_FIX] >= 3:  # GPS_FIX_TYPE_3D_FIX
            hs[H_LAST + 4] = t
            p = H_PREV + 10
            if gps[GPS_LAT] != hs[p] or gps[GPS_LON] != hs[p + 1] or gps[GPS_ALT] != hs[p + 2]:
                hs[H_RUN + 4] = t
            hs[p], hs[p + 1], hs[p + 2] = gps[GPS_LAT], gps[GPS_LON], gps[GPS_ALT]
        else:  # no fix, no position to judge
            hs[H_RUN + 4] = t
    gps_to = lim[L_GPS_TO] if hs[H_GPS_INT] < 0.0 else lim[L_GPS_MISSED] * hs[H_GPS_INT]
    bits = implausible = stuck = rejected = 0
    for u in range(5):
        window = imu_to if u < 2 else (mag_to if u == 2 else (baro_to if u == 3 else gps_to))
        bit = _UNIT_BITS[u]
        if t - hs[H_BAD + u] <= window:
            implausible |= bit
        elif t - hs[H_LAST + u] <= window:
            # The run up to the newest fresh sample: a unit that stopped sending (OFF) is late, not stuck.
            if lim[L_JUDGE + u] != 0.0 and hs[H_LAST + u] - hs[H_RUN + u] > (lim[L_GPS_STUCK] if u == 4 else lim[L_STUCK]):
                stuck |= bit
            elif t - hs[H_REJ + u] > lim[L_REJECT]:
                rejected |= bit
            else:
                bits |= bit
    hs[H_IMPLAUSIBLE] = implausible
    hs[H_STUCK] = stuck
    hs[H_REJECTED] = rejected
    hs[H_ODD_NOW] = odd_now
    return bits


@njit(cache=True, error_model="numpy")
def trusted_bits(hs, bits):
    """SensorHealth.trusted of the monitor's state hs after the health_step that returned bits."""
    return (bits | np.int64(hs[H_REJECTED])) & ~np.int64(hs[H_ODD_NOW])


@njit(cache=True, error_model="numpy")
def workspace_views(ws):
    """(state, limits): the views of the monitor's workspace (HW_SIZE) that health_step takes."""
    return ws[:H_SIZE], ws[H_SIZE:HW_SIZE]


class SensorHealth:
    """Health of each sensor from the frames seen so far; ``update`` once per frame.

    The per-frame work is one compiled call (``health_step``); Python runs only when a bit changes.
    """

    def __init__(self, limits: HealthLimits | None = None, noise: SensorNoise | None = None) -> None:
        self.limits = limits or HealthLimits()
        self.workspace = np.concatenate([new_state(), limits_array(self.limits, noise)])
        """state and lim side by side (``workspace_views`` in compiled code)."""
        self.state = self.workspace[:H_SIZE]
        """The compiled monitor's state (H_* layout)."""
        self.lim = self.workspace[H_SIZE:]
        """Its limits (L_* layout)."""
        self.bits = 0
        """SYS_STATUS health bits of the sensors now healthy."""
        self.events: list[tuple[int, str]] = []
        """(severity, text) of the changes not drained yet (read it to skip an empty drain)."""
        self._seen = 0
        """Bits that have been healthy at least once: a sensor is announced failed only after it worked."""
        self._no_gps = np.zeros(GPS_SIZE)

    def set_noise(self, noise: SensorNoise | None) -> None:
        """The sensors' known noise (which units the stuck check applies to)."""
        self.lim[:] = limits_array(self.limits, noise)

    @property
    def gps_fix(self) -> int:
        """Fix type of the newest GPS sample (0 before any)."""
        return int(self.state[H_GPS_FIX])

    @property
    def gps_sats(self) -> int:
        return int(self.state[H_GPS_SATS])

    def update(self, t_us: int, sensors: np.ndarray, gps: np.ndarray | None,
               ratio_mag: float = 0.0, ratio_baro: float = 0.0) -> int:  # fmt: skip
        """Fold in one frame at simulated time t_us (and the estimator's newest mag and baro test
        ratios, 0 without one); returns the new health bits."""
        has = gps is not None
        bits = health_step(self.state, self.lim, sensors, gps if has else self._no_gps, has, t_us, ratio_mag, ratio_baro)
        if bits != self.bits:
            self.changed(bits)
        return bits

    def changed(self, bits: int) -> None:
        """Announce what changed from self.bits to bits, and keep bits (after a health_step call)."""
        self._announce(bits)
        self.bits = bits

    def _announce(self, bits: int) -> None:
        changed = bits ^ self.bits
        for unit in UNITS:
            if not changed & unit.bit:
                continue
            if bits & unit.bit:
                if self._seen & unit.bit:
                    text = f"{unit.name} recovered"
                    if unit is GPS:
                        text = f"GPS regained: 3D fix, {self.gps_sats} satellites"
                    self.events.append((M.MAV_SEVERITY_NOTICE, text))
                self._seen |= unit.bit
            elif self._seen & unit.bit:
                self.events.append((M.MAV_SEVERITY_CRITICAL, f"{unit.name} failed: {self._why(unit)}"))

    def failure(self) -> str:
        """The first sensor that is not healthy, as a pre-arm reason ('' when all are)."""
        for unit in UNITS:
            if not self.bits & unit.bit:
                if unit is GPS and not self._flagged(unit):
                    return "GPS: no 3D fix" if self.gps_fix < M.GPS_FIX_TYPE_3D_FIX else "GPS: no recent fix"
                return f"{unit.name}: {self._why(unit)}"
        return ""

    def _flagged(self, unit: Unit) -> bool:
        st = self.state
        return bool((int(st[H_IMPLAUSIBLE]) | int(st[H_STUCK]) | int(st[H_REJECTED])) & unit.bit)

    def _why(self, unit: Unit) -> str:
        st = self.state
        if int(st[H_IMPLAUSIBLE]) & unit.bit:
            return "implausible data"
        if int(st[H_STUCK]) & unit.bit:
            return "stuck (repeats its last value)"
        if int(st[H_REJECTED]) & unit.bit:
            return "inconsistent (rejected by the estimator)"
        return "no 3D fix" if unit is GPS else "no valid data"

    @property
    def stuck(self) -> int:
        """Bits of the units now judged stuck."""
        return int(self.state[H_STUCK])

    @property
    def trusted(self) -> int:
        """Bits of the units whose newest samples the estimator may see: the healthy ones and those only
        its own gate rejects (it leaves their samples out already, and must keep testing them), less a
        magnetometer or barometer whose newest sample is implausible. One implausible sample does not
        fail a sensor, but such a value is no measurement: fused or averaged into an alignment (the
        first sample of a garbage barometer while the EKF re-aligns), it would start the height far off
        with a tight variance, and the filter would reject every good sample after it. (An implausible
        IMU sample can be a real impact and is fused; two fail the unit and the filter re-aligns.)"""
        return trusted_bits(self.state, self.bits)

    def drain_events(self) -> list[tuple[int, str]]:
        """(severity, text) of the changes since the last call, for STATUSTEXT."""
        events, self.events = self.events, []
        return events
