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
from numba import njit
from pymavlink.dialects.v20 import common as M

from autopilot.estimation.ekf import (
    OUT_SIZE, S_CONV, S_R_HGT, S_R_MAG, W_PRM, W_ST, Ekf, EstimatorStatus, kernel_step,
)  # fmt: skip
from autopilot.estimation.estimate import Estimate
from autopilot.estimation.params import EkfParams
from autopilot.estimation.sensor_health import (
    ACCEL,
    BARO,
    GPS,
    GYRO,
    H_STUCK,
    MAG,
    SensorHealth,
    SensorNoise,
    health_step,
    trusted_bits,
)
from autopilot.estimation.sensor_health import workspace_views as health_views
from autopilot.param_def import INT32, ParamDef
from quadcore.frames import GeoOrigin
from quadcore.wire.sim_layout import (
    FIELD_ACC,
    FIELD_GYRO,
    FIELD_MAG,
    FIELD_PALT,
    FIELD_PRESS,
    FIELD_TEMP,
    GPS_SIZE,
    SENSOR_FIELDS,
    SENSOR_SIZE,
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
_GPS_BIT = GPS.bit


@njit(cache=True, error_model="numpy")
def _masked_fields(fields, health_bits):
    """fields_updated with the bits of every unit not in health_bits cleared."""
    for bit, unit_fields in _UNIT_FIELDS:
        if not health_bits & bit:
            fields &= ~unit_fields
    return fields


@njit(cache=True, error_model="numpy")
def filter_inputs(hws, ews, masked, sensors, gps, has_gps, t_us):
    """The health monitor's step on one frame and what the filter may see of it: (health bits, sensor
    vector, fuse the GPS vector).

    hws, ews: SensorHealth.workspace, Ekf.workspace (the filter's newest test ratios, Ekf.test_ratios,
    go to the monitor). The filter sees only what the health monitor trusts (SensorHealth.trusted: the
    healthy units, less a magnetometer or barometer whose sample in this frame is implausible), not even
    one implausible mag or baro sample: the fields_updated bits of the others are cleared, in a copy
    written into the scratch ``masked`` (the raw vector stays for telemetry; the input itself is
    returned when all are trusted). The filter then treats such a unit as switched off (it holds the
    last good IMU sample for a moment, then re-aligns; it skips the magnetometer and barometer, in
    fusion and in the alignment's averages) instead of integrating garbage as fresh. A stuck
    receiver's repeated fix is withheld like a missing one.
    """
    hs, lim = health_views(hws)
    st = ews[W_ST:W_PRM]
    bits = health_step(hs, lim, sensors, gps, has_gps, t_us, st[S_R_MAG], st[S_R_HGT])
    trusted = trusted_bits(hs, bits)
    use_gps = has_gps and (trusted & _GPS_BIT != 0 or np.int64(hs[H_STUCK]) & _GPS_BIT == 0)
    if trusted & _UNITS_MASK == _UNITS_MASK:
        return bits, sensors, use_gps
    masked[:] = sensors
    masked[SENSOR_FIELDS] = np.float64(_masked_fields(np.int64(sensors[SENSOR_FIELDS]), trusted))
    return bits, masked, use_gps


@njit(cache=True, error_model="numpy")
def estimator_step(hws, ews, masked, sensors, gps, has_gps, t_us, out):
    """filter_inputs, then the filter's kernel_step on what it may see: one compiled call per control step.

    Eight arguments (the two workspaces, not their seven arrays: each argument costs ~0.1-0.2 us of
    dispatch). out: the kernel's output vector (19, new each step). Returns (health bits, the kernel's
    event bits, the filter has converged); the caller passes out and the event bits to ``Ekf.finish``.
    """
    bits, s, use_gps = filter_inputs(hws, ews, masked, sensors, gps, has_gps, t_us)
    ev = kernel_step(ews, s, gps, use_gps, np.float64(t_us), out)
    return bits, ev, ews[W_ST + S_CONV] != 0.0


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
        self._masked = np.zeros(SENSOR_SIZE)  # filter_inputs' scratch
        self._no_gps = np.zeros(GPS_SIZE)  # the GPS argument of a frame without one (not read)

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
        """One control step: health, the filter, and the estimate that flies.

        One compiled call (estimator_step) does the health monitor's step and the filter's; Python runs
        for announcements and for the first GPS fix, which sets the filter's origin before it is fused.
        """
        t_us, sensors, gps, truth, _ = frame
        self.sensors = sensors
        ekf, health = self.ekf, self.health
        if gps is None:
            gps_in, has_gps = self._no_gps, False
        else:
            self.gps = gps
            self.gps_t_us = t_us
            gps_in, has_gps = gps, True
        if has_gps and ekf.home is None:
            bits, filter_sensors, use_gps = filter_inputs(health.workspace, ekf.workspace, self._masked, sensors,
                                                          gps, True, t_us)  # fmt: skip
            if bits != health.bits:
                health.changed(bits)
            est = ekf.step(t_us, filter_sensors, gps if use_gps else None)
            converged = ekf.converged
        else:
            out = np.empty(OUT_SIZE)
            bits, ev, converged = estimator_step(health.workspace, ekf.workspace, self._masked, sensors, gps_in,
                                                 has_gps, t_us, out)  # fmt: skip
            if bits != health.bits:
                health.changed(bits)
            est = ekf.finish(t_us, out, ev)
        if not bits & _GPS_BIT:
            self.gnss_checks_passed = False
        elif converged:
            self.gnss_checks_passed = True
        if self.source == SOURCE_TRUTH:
            self.quaternion = truth[TRUTH_Q:TRUTH_Q + 4].copy()  # the frame's vectors are the decoder's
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

