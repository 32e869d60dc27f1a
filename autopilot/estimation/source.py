"""What the flight code flies on: the estimator's output (default) or the simulator's truth.

Each simulator-link frame carries the sensors (HIL_SENSOR, HIL_GPS) and, for viewers and A/B
tests, the simulator's exact state. ``EstimateSource.update`` turns one frame into the one
``Estimate`` of that control step:

- AHRS_EKF_TYPE = 3 (default): the extended Kalman filter of ``autopilot.estimation.ekf``, fed
  only with the sensors, as a real vehicle flies;
- AHRS_EKF_TYPE = 10: the simulator's truth, as ArduPilot's ``AHRS_EKF_TYPE = 10`` flies SITL
  on the simulator's state; for comparing a flight with and without estimation errors.

Either way the sensors' health is tracked (``SensorHealth``) and the filter keeps running, so
ESTIMATOR_STATUS and the pre-arm checks tell the truth whichever source flies.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
from pymavlink.dialects.v20 import common as M

from autopilot.estimation.ekf import Ekf, EstimatorStatus
from autopilot.estimation.estimate import Estimate
from autopilot.estimation.params import EkfParams
from autopilot.estimation.sensor_health import ACCEL, BARO, GPS, GYRO, MAG, SensorHealth, SensorNoise
from autopilot.param_def import INT32, ParamDef
from quadcore.frames import GeoOrigin
from quadcore.wire.sim_layout import (
    FIELD_ACC,
    FIELD_GYRO,
    FIELD_MAG,
    FIELD_PALT,
    FIELD_PRESS,
    FIELD_TEMP,
    SENSOR_FIELDS,
    TRUTH_Q,
)

SOURCE_EKF = 3
"""AHRS_EKF_TYPE of the estimator (ArduPilot's number for EKF3)."""
SOURCE_TRUTH = 10
"""AHRS_EKF_TYPE of the simulator's truth (ArduPilot's number for SITL's state)."""

SOURCE_PARAMS = (
    ParamDef("AHRS_EKF_TYPE", SOURCE_EKF, INT32, SOURCE_EKF, SOURCE_TRUTH, "",
             "What the flight code flies on: 3 = the EKF (sensors only), 10 = the simulator's truth (A/B tests)",
             "AHRS"),
)  # fmt: skip
"""The source's parameter (ArduPilot's name and numbers; any value other than 10 means the EKF)."""

_UNIT_FIELDS = ((GYRO.bit, FIELD_GYRO), (ACCEL.bit, FIELD_ACC), (MAG.bit, FIELD_MAG),
                (BARO.bit, FIELD_PRESS | FIELD_PALT | FIELD_TEMP))  # fmt: skip
"""SYS_STATUS health bit of each inertial / air-data unit and the HIL_SENSOR fields it delivers."""
_UNITS_MASK = GYRO.bit | ACCEL.bit | MAG.bit | BARO.bit


def mask_unhealthy(sensors: np.ndarray, health_bits: int) -> np.ndarray:
    """The sensor vector with the fields_updated bits of every unit not in health_bits cleared.

    health_bits: ``SensorHealth.trusted``, which leaves out the unhealthy units and a magnetometer or
    barometer whose sample in this frame is implausible (the first garbage sample, before the unit
    is called failed).
    The filter then treats such a unit as switched off (it holds the last good IMU sample for a
    moment, then re-aligns; it skips the magnetometer and barometer, in fusion and in the alignment's
    averages), instead of integrating the values of a unit that sends garbage as fresh. The input is
    returned as it is when all are trusted.
    """
    if health_bits & _UNITS_MASK == _UNITS_MASK:
        return sensors
    fields = int(sensors[SENSOR_FIELDS])
    for bit, unit_fields in _UNIT_FIELDS:
        if not health_bits & bit:
            fields &= ~unit_fields
    out = sensors.copy()
    out[SENSOR_FIELDS] = float(fields)
    return out


class EstimateSource:
    """The estimator, the sensors' health and the choice of what flies, per control step."""

    def __init__(self, params: EkfParams, source: int, g: float,
                 truth_estimate: Callable[[object, float], Estimate], noise: SensorNoise | None = None) -> None:  # fmt: skip
        """``truth_estimate(frame, g)`` builds the model-frame Estimate from a frame's truth; ``noise``:
        the sensors' known noise (SensorHealth's stuck check; None: no unit is judged stuck)."""
        self.ekf = Ekf(params, g)
        self.health = SensorHealth(noise=noise)
        self.source = source
        self.g = g
        self._truth_estimate = truth_estimate
        self.sensors: np.ndarray | None = None
        """The newest sensor vector (SENSOR layout), for SCALED_IMU / HIGHRES_IMU / SCALED_PRESSURE."""
        self.gps: np.ndarray | None = None
        """The newest GPS receiver sample (GPS layout), for GPS_RAW_INT."""
        self.gps_t_us = -1
        """Simulated time that sample arrived, us."""
        self.quaternion = np.array([1.0, 0.0, 0.0, 0.0])
        """Attitude (w, x, y, z), body FRD to NED, of what flies: for ATTITUDE_QUATERNION."""
        self.gnss_checks_passed = False
        """The estimator has converged on the receiver's fix since it last had one: GPS is usable.
        Cleared only when the receiver loses its fix, not when another sensor fails."""
        self._events: list[tuple[int, str]] = []

    def set_sensor_noise(self, noise: SensorNoise | None) -> None:
        """The sensors' known noise, for the health monitor's stuck check (None: judge none)."""
        self.health.set_noise(noise)

    @property
    def flies_on_truth(self) -> bool:
        return self.source == SOURCE_TRUTH

    def set_home(self, home: GeoOrigin) -> None:
        self.ekf.set_home(home)

    def set_params(self, params: EkfParams, source: int) -> None:
        if source != self.source:
            what = "the simulator's truth (AHRS_EKF_TYPE 10)" if source == SOURCE_TRUTH else "the EKF"
            self._events.append((M.MAV_SEVERITY_NOTICE, f"Flying on {what}"))
        self.ekf.set_params(params)
        self.source = source

    def update(self, frame) -> Estimate:
        """One control step: health, the filter, and the estimate that flies."""
        t_us = frame.t_us
        self.sensors = frame.sensors
        if frame.gps is not None:
            self.gps = frame.gps
            self.gps_t_us = t_us
        ekf, health = self.ekf, self.health
        ratio_mag, ratio_baro = ekf.test_ratios
        bits = health.update(t_us, frame.sensors, frame.gps, ratio_mag, ratio_baro)
        # The filter sees only what the health monitor trusts, not even one implausible mag or baro sample
        # (the raw vector stays for telemetry); a stuck receiver's repeated fix is withheld like a missing one.
        trusted = health.trusted
        gps = frame.gps if trusted & GPS.bit or not health.stuck & GPS.bit else None
        est = ekf.step(t_us, mask_unhealthy(frame.sensors, trusted), gps)
        if not bits & GPS.bit:
            self.gnss_checks_passed = False
        elif ekf.converged:
            self.gnss_checks_passed = True
        if self.source == SOURCE_TRUTH:
            self.quaternion = np.asarray(frame.truth[TRUTH_Q:TRUTH_Q + 4], dtype=float)
            return self._truth_estimate(frame, self.g)
        self.quaternion = ekf.quaternion_view
        return est

    @property
    def status(self) -> EstimatorStatus:
        return self.ekf.status

    @property
    def position_valid(self) -> bool:
        """The horizontal position of what flies can be trusted (truth always can)."""
        return self.source == SOURCE_TRUTH or self.ekf.position_valid

    def prearm_failure(self) -> str:
        """Why the vehicle must not arm now ('' when it may), as PX4's pre-flight checks word it."""
        if self.source == SOURCE_TRUTH:
            return ""
        sensor = self.health.failure()
        if sensor:
            return sensor
        if not self.ekf.converged:
            return "EKF: estimate not converged yet"
        return ""

    def drain_events(self) -> list[tuple[int, str]]:
        """(severity, text) from the sensors' health, the filter and the source, for STATUSTEXT."""
        health, ekf = self.health, self.ekf
        if not (self._events or health.events or ekf.events):
            return []  # the usual step: asked every step, three empty drains cost more than the test
        events, self._events = self._events, []
        events += health.drain_events()
        events += ekf.drain_events()
        return events

