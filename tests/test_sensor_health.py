"""Sensor health from what the sensors send: fresh bits, plausible values, a GPS fix."""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import common as M

from autopilot.estimation.sensor_health import ALL_BITS, BARO, GPS, GYRO, MAG, SensorHealth
from quadcore.wire.sim_layout import (
    FIELD_ALL, FIELD_GYRO, GPS_FIX, GPS_SATS, GPS_SIZE, SENSOR_ACC, SENSOR_FIELDS, SENSOR_GYRO, SENSOR_MAG,
    SENSOR_PRESS, SENSOR_SIZE,
)  # fmt: skip

PERIOD_US = 4000


def _sensors(fields: int = FIELD_ALL) -> np.ndarray:
    s = np.zeros(SENSOR_SIZE)
    s[SENSOR_ACC + 2] = -9.81
    s[SENSOR_MAG : SENSOR_MAG + 3] = (0.2, 0.0, 0.4)
    s[SENSOR_PRESS] = 1013.25
    s[SENSOR_FIELDS] = fields
    return s


def _gps(fix: int = 3, sats: int = 10) -> np.ndarray:
    g = np.zeros(GPS_SIZE)
    g[GPS_FIX], g[GPS_SATS] = fix, sats
    return g


def _run(health: SensorHealth, seconds: float, t0: float = 0.0, sensors=None, gps_fix: int = 3) -> float:
    """Frames for ``seconds`` from t0 at 250 Hz with GPS at 5 Hz; returns the end time."""
    n = int(round(seconds * 1e6 / PERIOD_US))
    k0 = int(round(t0 * 1e6 / PERIOD_US))
    for k in range(k0, k0 + n):
        gps = _gps(gps_fix) if k % 50 == 0 else None
        health.update(k * PERIOD_US, _sensors() if sensors is None else sensors, gps)
    return (k0 + n) * PERIOD_US / 1e6


def test_all_healthy_then_gyro_off_is_announced_and_recovers() -> None:
    h = SensorHealth()
    t = _run(h, 1.0)
    assert h.bits == ALL_BITS and h.failure() == ""
    assert h.drain_events() == []  # coming up is not news; only a change after working is
    no_gyro = _sensors(FIELD_ALL & ~FIELD_GYRO)
    t_fail = t
    t = _run(h, 0.05, t, no_gyro)
    assert h.bits & GYRO.bit, "a gap shorter than the timeout is not a failure"
    t = _run(h, 0.1, t, no_gyro)
    assert not h.bits & GYRO.bit and h.bits | GYRO.bit == ALL_BITS
    assert h.failure() == "Gyro: no valid data"
    events = h.drain_events()
    assert events == [(M.MAV_SEVERITY_CRITICAL, "Gyro failed: no valid data")]
    assert t - t_fail <= 0.15 + 1e-9
    _run(h, 0.1, t)
    assert h.bits == ALL_BITS
    assert h.drain_events() == [(M.MAV_SEVERITY_NOTICE, "Gyro recovered")]


def test_garbage_values_are_unhealthy() -> None:
    h = SensorHealth()
    t = _run(h, 1.0)
    bad = _sensors()
    bad[SENSOR_MAG : SENSOR_MAG + 3] = (40.0, -30.0, 12.0)  # tens of gauss: no Earth field
    bad[SENSOR_PRESS] = math.nan
    _run(h, 1.0, t, bad)
    assert not h.bits & MAG.bit and not h.bits & BARO.bit
    assert h.bits & GYRO.bit


def test_one_implausible_mag_or_baro_sample_is_withheld_but_fails_nothing() -> None:
    """A single implausible sample leaves the unit healthy. A magnetometer or barometer one is not
    trusted (the estimator must never fuse or average it); an IMU one is (it can be an impact)."""
    h = SensorHealth()
    t = _run(h, 1.0)
    assert h.trusted == ALL_BITS
    spike = _sensors()
    spike[SENSOR_GYRO : SENSOR_GYRO + 3] = math.radians(1500.0)  # 2598 deg/s: each axis within full scale
    spike[SENSOR_MAG : SENSOR_MAG + 3] = (3.0, 0.0, 0.0)  # 3 gauss: no Earth field
    spike[SENSOR_PRESS] = 900.0  # 113 hPa from the previous sample in 4 ms
    h.update(int(round(t * 1e6)), spike, None)
    assert h.bits == ALL_BITS, "one implausible sample does not fail a sensor"
    assert h.trusted == ALL_BITS & ~MAG.bit & ~BARO.bit
    h.update(int(round(t * 1e6)) + PERIOD_US, _sensors(), None)
    assert h.trusted & MAG.bit and h.bits == ALL_BITS & ~BARO.bit
    # The pressure steps back by 113 hPa: implausible again, the second within the window: failed.
    assert not h.trusted & BARO.bit


def test_gps_fix_lost_and_regained() -> None:
    h = SensorHealth()
    assert h.failure() == "Gyro: no valid data"  # nothing seen yet
    t = _run(h, 2.0, gps_fix=1)
    assert not h.bits & GPS.bit and h.failure() == "GPS: no 3D fix"
    t = _run(h, 1.0, t)
    assert h.bits & GPS.bit
    t = _run(h, 1.5, t, gps_fix=0)
    assert not h.bits & GPS.bit
    assert (M.MAV_SEVERITY_CRITICAL, "GPS failed: no 3D fix") in h.drain_events()
    _run(h, 0.5, t)
    assert h.drain_events() == [(M.MAV_SEVERITY_NOTICE, "GPS regained: 3D fix, 10 satellites")]
