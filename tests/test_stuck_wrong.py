"""STUCK and WRONG sensors (MAV_CMD_INJECT_FAILURE 2 and 4) in the sensor health monitor.

In process: the monitor against the simulator's own sensor models (default noise: no false alarm in
a minute; noise-free sensors on a parked vehicle repeat exactly and are not called stuck; a stuck
unit is flagged within its window). End to end (real processes, a pymavlink ground station, as
tests/test_failure_injection.py): the SYS_STATUS health bit clears and a STATUSTEXT names the
failure within a bounded simulated time, and both come back after OK.
"""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink import mavutil

from autopilot.estimation.sensor_health import HealthLimits, SensorHealth, SensorNoise
from quadcore.frames import DEFAULT_HOME
from quadcore.sim_params import SIM_PARAM_BY_NAME
from sitl.sensors.suite import SensorParams, SensorSuite
from tests.test_failure_injection import (
    ALL_SENSOR_BITS, SENSORS, _all_healthy, _hover_truth, enable_failures, health, health_time, inject,
    start_vehicle, wait_text,
)  # fmt: skip

mavlink = mavutil.mavlink
OK, STUCK, WRONG, ACCEPTED = (mavlink.FAILURE_TYPE_OK, mavlink.FAILURE_TYPE_STUCK, mavlink.FAILURE_TYPE_WRONG,
                              mavlink.MAV_RESULT_ACCEPTED)  # fmt: skip
PERIOD_US = 4000
DEFAULT_NOISE = SensorNoise.from_params(lambda name: SIM_PARAM_BY_NAME[name].default)
LIMITS = HealthLimits()
STUCK_DETECT_S = LIMITS.stuck_s + 0.3
"""A stuck IMU / mag / baro shows within its window plus margin (SYS_STATUS at 20 Hz, link)."""
GPS_STUCK_DETECT_S = LIMITS.gps_stuck_s + 0.6
"""Plus one 5 Hz fix interval and margin."""
WRONG_DETECT_S = LIMITS.reject_s + 0.6
"""The rejection window plus the EKF's 110 ms fusion delay and margin."""


def _run(suite: SensorSuite, h: SensorHealth, k0: int, n: int, stationary: bool = True) -> list[int]:
    bits = []
    for k in range(k0, k0 + n):
        h.update(k * PERIOD_US, *suite.sample(k * PERIOD_US, _hover_truth(k * 0.004)))
        bits.append(h.bits)
    return bits


def test_default_noise_a_minute_parked_no_false_alarm() -> None:
    suite = SensorSuite(SensorParams.defaults(), np.random.SeedSequence(11), DEFAULT_HOME, PERIOD_US)
    h = SensorHealth(noise=DEFAULT_NOISE)
    bits = _run(suite, h, 0, 250 * 60)
    assert all(b & ALL_SENSOR_BITS == ALL_SENSOR_BITS for b in bits[250:]), h.failure()
    assert h.drain_events() == []


def test_exact_sensors_parked_are_not_stuck() -> None:
    """Noise-free sensors on a parked vehicle repeat bit for bit: SensorNoise says they may."""
    suite = SensorSuite(SensorParams.exact(), np.random.SeedSequence(2), DEFAULT_HOME, PERIOD_US)
    exact = SensorParams.exact()
    assert exact.imu.gyr_rnd == 0.0
    h = SensorHealth(noise=SensorNoise())  # every noise 0, as SensorNoise.from_params gives for exact sensors
    bits = _run(suite, h, 0, 250 * 10)
    assert all(b & ALL_SENSOR_BITS == ALL_SENSOR_BITS for b in bits[250:]), h.failure()


@pytest.mark.parametrize("unit", [0, 1, 2, 3, 4], ids=["gyro", "accel", "mag", "baro", "gps"])
def test_stuck_flagged_within_its_window_and_clears(unit: int) -> None:
    suite = SensorSuite(SensorParams.defaults(), np.random.SeedSequence(5), DEFAULT_HOME, PERIOD_US)
    h = SensorHealth(noise=DEFAULT_NOISE)
    bit, name = SENSORS[unit]
    k = 250 * 5
    _run(suite, h, 0, k)
    assert h.bits & ALL_SENSOR_BITS == ALL_SENSOR_BITS
    suite.inject(unit, STUCK, 1)
    bits = _run(suite, h, k, 250 * 3)
    first = next(i for i, b in enumerate(bits) if not b & bit) * 0.004
    window = LIMITS.gps_stuck_s if unit == 4 else LIMITS.stuck_s
    slack = 0.25 if unit == 4 else 0.01  # the run starts at the last good sample (a period or fix before)
    assert window - slack <= first <= window + slack, first
    assert not any(b & bit for b in bits[int(first / 0.004):]), "stays unhealthy while stuck"
    assert all(b & (ALL_SENSOR_BITS & ~bit) == ALL_SENSOR_BITS & ~bit for b in bits), "only that unit"
    assert (mavlink.MAV_SEVERITY_CRITICAL, f"{name} failed: stuck (repeats its last value)") in h.drain_events()
    suite.inject(unit, OK, 1)
    bits = _run(suite, h, k + 250 * 3, 250)
    assert bits[-1] & bit
    assert (mavlink.MAV_SEVERITY_NOTICE, "GPS regained: 3D fix, 10 satellites" if unit == 4 else
            f"{name} recovered") in h.drain_events()


def test_inconsistent_after_reject_window() -> None:
    """The estimator's baro test ratio >= 1 without a break for reject_s: unhealthy; below 1: healthy."""
    suite = SensorSuite(SensorParams.defaults(), np.random.SeedSequence(6), DEFAULT_HOME, PERIOD_US)
    h = SensorHealth(noise=DEFAULT_NOISE)
    bit = SENSORS[3][0]
    for k in range(250 * 5):
        ratio = 3.0 if k >= 250 * 3 else 0.2  # rejected from t = 3 s
        h.update(k * PERIOD_US, *suite.sample(k * PERIOD_US, _hover_truth(k * 0.004)), 0.1, ratio)
        if k * 0.004 < 3.0 + LIMITS.reject_s - 0.01:
            assert h.bits & bit, k
    assert not h.bits & bit and h.failure() == "Barometer: inconsistent (rejected by the estimator)"
    assert h.trusted & bit, "the estimator keeps testing it"
    h.update(250 * 5 * PERIOD_US, *suite.sample(250 * 5 * PERIOD_US, _hover_truth(5.0)), 0.1, 0.5)
    assert h.bits & bit


# -- end to end ---------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def ground():
    vp = start_vehicle()
    with vp:
        vp.gcs.wait_ready_to_arm(60.0)
        yield vp


def _fail_and_recover(g, unit: int, kind: int, why: str, detect_s: float) -> None:
    bit, name = SENSORS[unit]
    enable_failures(g)
    _all_healthy(g, 10.0)
    n = len(g.statustexts)
    assert inject(g, unit, kind) == ACCEPTED
    t0 = g.sim_time()
    t_clear = g.wait_until(lambda: not health(g) & bit and health_time(g), detect_s + 2.0, f"{name} bit clear")
    t_text, severity, text = wait_text(g, n, f"{name} failed: {why}", detect_s + 2.0, f"{name} STATUSTEXT")
    print(f"{name} {why}: bit clear after {t_clear - t0:.3f} s, text after {t_text - t0:.3f} s")
    assert t_clear - t0 <= detect_s and t_text - t0 <= detect_s
    assert severity <= mavlink.MAV_SEVERITY_CRITICAL
    assert health(g) & (ALL_SENSOR_BITS & ~bit) == ALL_SENSOR_BITS & ~bit, "only the failed sensor is unhealthy"
    n = len(g.statustexts)
    assert inject(g, unit, OK) == ACCEPTED
    t_ok = g.sim_time()
    t_set = g.wait_until(lambda: health(g) & bit and health_time(g), 5.0, f"{name} bit set again")
    wait_text(g, n, "GPS regained" if name == "GPS" else f"{name} recovered", 5.0, f"{name} recovery STATUSTEXT")
    print(f"{name} OK: bit back after {t_set - t_ok:.3f} s")
    assert t_set - t_ok <= 2.0


@pytest.mark.e2e
@pytest.mark.timeout(300)
@pytest.mark.parametrize("unit", [0, 1, 2, 3, 4], ids=["gyro", "accel", "mag", "baro", "gps"])
def test_stuck_end_to_end(ground, unit: int) -> None:
    _fail_and_recover(ground.gcs, unit, STUCK, "stuck", GPS_STUCK_DETECT_S if unit == 4 else STUCK_DETECT_S)


@pytest.mark.e2e
@pytest.mark.timeout(300)
@pytest.mark.parametrize("unit", [3], ids=["baro"])
def test_wrong_end_to_end(ground, unit: int) -> None:
    _fail_and_recover(ground.gcs, unit, WRONG, "inconsistent", WRONG_DETECT_S)
