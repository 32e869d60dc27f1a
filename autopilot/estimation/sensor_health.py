"""Which sensors are alive: freshness and plausibility of what the simulator link delivers.

A real autopilot learns of a failed sensor from what the sensor sends (or stops sending), never
from the simulator: a unit switched OFF stops setting its ``fields_updated`` bits, a GARBAGE unit
sends values no healthy sensor could, a GPS that lost its fix reports fix type < 3. This module
turns that into one health bit per sensor (SYS_STATUS ``onboard_control_sensors_health``) and an
announcement when one changes. Pure: time is the simulated time of the frame.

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
    """No 3D fix from the receiver for this long, s (5 samples at the default 5 Hz)."""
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


def plausible(sensors: np.ndarray, limits: HealthLimits) -> tuple[bool, bool, bool, bool]:
    """(gyro, accel, mag, baro) values that a working sensor could give (finite, within range)."""
    gyro = _norm3(sensors, SENSOR_GYRO)
    acc = _norm3(sensors, SENSOR_ACC)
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
        last = self._last
        if fields & FIELD_GYRO == FIELD_GYRO and ok_gyro:
            last[GYRO.name] = t
        if fields & FIELD_ACC == FIELD_ACC and ok_acc:
            last[ACCEL.name] = t
        if fields & FIELD_MAG == FIELD_MAG and ok_mag:
            last[MAG.name] = t
        if fields & FIELD_PRESS and ok_baro:
            last[BARO.name] = t
        if gps is not None:
            self.gps_fix = int(gps[GPS_FIX])
            self.gps_sats = int(gps[GPS_SATS])
            if self.gps_fix >= M.GPS_FIX_TYPE_3D_FIX:
                last[GPS.name] = t
        lim = self.limits
        timeout = {GYRO.name: lim.imu_timeout_s, ACCEL.name: lim.imu_timeout_s, MAG.name: lim.mag_timeout_s,
                   BARO.name: lim.baro_timeout_s, GPS.name: lim.gps_timeout_s}  # fmt: skip
        bits = 0
        for unit in UNITS:
            if t - last[unit.name] <= timeout[unit.name]:
                bits |= unit.bit
        self._announce(bits)
        self.bits = bits
        return bits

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
                why = "no 3D fix" if unit is GPS else "no valid data"
                self._events.append((M.MAV_SEVERITY_CRITICAL, f"{unit.name} failed: {why}"))

    def failure(self) -> str:
        """The first sensor that is not healthy, as a pre-arm reason ('' when all are)."""
        for unit in UNITS:
            if not self.bits & unit.bit:
                if unit is GPS:
                    return "GPS: no 3D fix" if self.gps_fix < M.GPS_FIX_TYPE_3D_FIX else "GPS: no recent fix"
                return f"{unit.name}: no valid data"
        return ""

    def drain_events(self) -> list[tuple[int, str]]:
        """(severity, text) of the changes since the last call, for STATUSTEXT."""
        events, self._events = self._events, []
        return events
