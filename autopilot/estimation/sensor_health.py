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

Timeouts follow the spirit of PX4's sensor timeouts (a few samples of the slowest rate, well
under a second), so a failure is reported within the time a ground station would notice it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from pymavlink.dialects.v20 import common as M

from quadcore.wire.sim_layout import (
    FIELD_ACC,
    FIELD_GYRO,
    FIELD_MAG,
    FIELD_PRESS,
    GPS_FIX,
    GPS_SATS,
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
ALL_BITS = GYRO.bit | ACCEL.bit | MAG.bit | BARO.bit | GPS.bit


def _norm3(v: np.ndarray, at: int) -> float:
    return math.sqrt(float(v[at]) ** 2 + float(v[at + 1]) ** 2 + float(v[at + 2]) ** 2)


def _clipped(v: np.ndarray, at: int, full_scale: float) -> bool:
    """An axis at its full scale: a working sensor that saturated (a hard touchdown), not garbage."""
    return any(abs(abs(float(v[at + i])) - full_scale) <= 1e-6 * full_scale for i in range(3))


def plausible(sensors: np.ndarray, limits: HealthLimits) -> tuple[bool, bool, bool, bool]:
    """(gyro, accel, mag, baro) values that a working sensor could give (finite, within range).

    A reading with an axis exactly at full scale (``limits.acc_full_scale``, ``gyro_full_scale``)
    is a saturated working sensor, whatever its magnitude.
    """
    gyro = _norm3(sensors, SENSOR_GYRO)
    acc = _norm3(sensors, SENSOR_ACC)
    if gyro > limits.gyro_max and _clipped(sensors, SENSOR_GYRO, limits.gyro_full_scale):
        gyro = 0.0
    if acc > limits.acc_max and _clipped(sensors, SENSOR_ACC, limits.acc_full_scale):
        acc = 0.0
    mag = _norm3(sensors, SENSOR_MAG)
    press = float(sensors[SENSOR_PRESS])
    return (
        gyro <= limits.gyro_max,  # NaN compares False: garbage that is not a number fails too
        acc <= limits.acc_max,
        limits.mag_min <= mag <= limits.mag_max,
        limits.press_min <= press <= limits.press_max,
    )


class SensorHealth:
    """Health of each sensor from the frames seen so far; ``update`` once per frame."""

    def __init__(self, limits: HealthLimits | None = None) -> None:
        self.limits = limits or HealthLimits()
        self._last = {u.name: -math.inf for u in UNITS}
        """Time of each unit's newest fresh, plausible sample, s."""
        self._bad = {u.name: -math.inf for u in UNITS}
        """Time of each unit's newest fresh but implausible sample, s."""
        self._odd = {u.name: -math.inf for u in UNITS}
        """Time of each unit's newest implausible sample, s (one alone is an impact, two a failure)."""
        self._press: tuple[float, float] | None = None
        """(time s, hPa) of the newest fresh barometer sample, for the step check."""
        self._implausible = 0
        """Bits of the units now unhealthy because of an implausible sample (not a silence)."""
        self._gps_t: float | None = None
        """Time of the newest GPS message (any fix type), s."""
        self._gps_interval: float | None = None
        """Interval between the last two GPS messages, s."""
        self.bits = 0
        """SYS_STATUS health bits of the sensors now healthy."""
        self.gps_fix = 0
        """Fix type of the newest GPS sample (0 before any)."""
        self.gps_sats = 0
        self._events: list[tuple[int, str]] = []
        self._seen = 0
        """Bits that have been healthy at least once: a sensor is announced failed only after it worked."""

    def update(self, t_us: int, sensors: np.ndarray, gps: np.ndarray | None) -> int:
        """Fold in one frame at simulated time t_us; returns the new health bits."""
        t = t_us * 1e-6
        fields = int(sensors[SENSOR_FIELDS])
        ok_gyro, ok_acc, ok_mag, ok_baro = plausible(sensors, self.limits)
        lim = self.limits
        if fields & FIELD_PRESS:
            press = float(sensors[SENSOR_PRESS])
            prev = self._press
            if prev is not None and t - prev[0] <= lim.baro_timeout_s and abs(press - prev[1]) > lim.press_step_max:
                ok_baro = False
            self._press = (t, press)
        last, bad = self._last, self._bad
        window_of = {GYRO.name: lim.imu_timeout_s, ACCEL.name: lim.imu_timeout_s, MAG.name: lim.mag_timeout_s,
                     BARO.name: lim.baro_timeout_s}  # fmt: skip
        for unit, fresh, ok in ((GYRO, fields & FIELD_GYRO == FIELD_GYRO, ok_gyro),
                                (ACCEL, fields & FIELD_ACC == FIELD_ACC, ok_acc),
                                (MAG, fields & FIELD_MAG == FIELD_MAG, ok_mag),
                                (BARO, bool(fields & FIELD_PRESS), ok_baro)):  # fmt: skip
            if fresh:
                if ok:
                    last[unit.name] = t
                else:
                    odd = self._odd[unit.name]
                    if t - odd <= window_of[unit.name]:  # a second one within the window: a failed sensor
                        bad[unit.name] = t
                    self._odd[unit.name] = t
        if gps is not None:
            if self._gps_t is not None and t > self._gps_t:
                self._gps_interval = t - self._gps_t
            self._gps_t = t
            self.gps_fix = int(gps[GPS_FIX])
            self.gps_sats = int(gps[GPS_SATS])
            if self.gps_fix >= M.GPS_FIX_TYPE_3D_FIX:
                last[GPS.name] = t
        timeout = {**window_of, GPS.name: self._gps_timeout()}
        bits = implausible = 0
        for unit in UNITS:
            window = timeout[unit.name]
            if t - bad[unit.name] <= window:
                implausible |= unit.bit
            elif t - last[unit.name] <= window:
                bits |= unit.bit
        self._implausible = implausible
        self._announce(bits)
        self.bits = bits
        return bits

    def _gps_timeout(self) -> float:
        if self._gps_interval is None:
            return self.limits.gps_timeout_s
        return self.limits.gps_missed * self._gps_interval

    def _announce(self, bits: int) -> None:
        changed = bits ^ self.bits
        if not changed:
            return
        for unit in UNITS:
            if not changed & unit.bit:
                continue
            if bits & unit.bit:
                if self._seen & unit.bit:
                    text = f"{unit.name} recovered"
                    if unit is GPS:
                        text = f"GPS regained: 3D fix, {self.gps_sats} satellites"
                    self._events.append((M.MAV_SEVERITY_NOTICE, text))
                self._seen |= unit.bit
            elif self._seen & unit.bit:
                why = "no 3D fix" if unit is GPS else self._why(unit)
                self._events.append((M.MAV_SEVERITY_CRITICAL, f"{unit.name} failed: {why}"))

    def failure(self) -> str:
        """The first sensor that is not healthy, as a pre-arm reason ('' when all are)."""
        for unit in UNITS:
            if not self.bits & unit.bit:
                if unit is GPS:
                    return "GPS: no 3D fix" if self.gps_fix < M.GPS_FIX_TYPE_3D_FIX else "GPS: no recent fix"
                return f"{unit.name}: {self._why(unit)}"
        return ""

    def _why(self, unit: Unit) -> str:
        return "implausible data" if self._implausible & unit.bit else "no valid data"

    def drain_events(self) -> list[tuple[int, str]]:
        """(severity, text) of the changes since the last call, for STATUSTEXT."""
        events, self._events = self._events, []
        return events
