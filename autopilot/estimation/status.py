"""What the estimator reports about itself: ESTIMATOR_STATUS flags, test ratios, validity and events."""

from __future__ import annotations

from typing import NamedTuple

# MAVLink ESTIMATOR_STATUS_FLAGS (common.xml), bit values.
ESTIMATOR_ATTITUDE = 1
ESTIMATOR_VELOCITY_HORIZ = 2
ESTIMATOR_VELOCITY_VERT = 4
ESTIMATOR_POS_HORIZ_REL = 8
ESTIMATOR_POS_HORIZ_ABS = 16
ESTIMATOR_POS_VERT_ABS = 32
ESTIMATOR_POS_VERT_AGL = 64
ESTIMATOR_CONST_POS_MODE = 128
ESTIMATOR_PRED_POS_HORIZ_REL = 256
ESTIMATOR_PRED_POS_HORIZ_ABS = 512
ESTIMATOR_GPS_GLITCH = 1024
ESTIMATOR_ACCEL_ERROR = 2048

# MAV_SEVERITY for the STATUSTEXT of events.
MAV_SEVERITY_CRITICAL = 2
MAV_SEVERITY_WARNING = 4
MAV_SEVERITY_NOTICE = 5
MAV_SEVERITY_INFO = 6


class EstimatorStatus(NamedTuple):
    """The estimator's health at the last step (ESTIMATOR_STATUS and the pre-arm checks read it).

    Test ratios are |innovation| / (gate x innovation sigma) of the last sample of each source, low-pass
    filtered (time constant ~1 s): 1 is the gate; above it the source is being rejected.
    """

    flags: int
    """ESTIMATOR_STATUS_FLAGS bits (ESTIMATOR_* above)."""
    vel_ratio: float
    """GNSS velocity test ratio (largest axis)."""
    pos_horiz_ratio: float
    """GNSS horizontal position test ratio (larger axis)."""
    pos_vert_ratio: float
    """Barometric height test ratio."""
    mag_ratio: float
    """Magnetic heading test ratio."""
    pos_horiz_accuracy: float
    """1-sigma horizontal position accuracy, m (sqrt of the N and E variances' sum)."""
    pos_vert_accuracy: float
    """1-sigma vertical position accuracy, m."""
    attitude_valid: bool
    """Tilt aligned from the accelerometer (the attitude may be flown on)."""
    converged: bool
    """PX4-like pre-arm quality: tilt and heading aligned, GNSS fused, filtered test ratios below the
    COM_ARM_EKF_* defaults, horizontal accuracy below CONVERGED_EPH_M."""
    gps_fused: bool
    """GNSS position or velocity fused within the last second."""
    position_valid: bool
    """Horizontal position aided (position or velocity) within EKF2_NOAID_TOUT."""
    dead_reckoning: bool
    """No horizontal aiding for more than a second after aiding started (inertial dead reckoning)."""


CONVERGED_EPH_M = 1.0
"""Largest 1-sigma horizontal position accuracy at which the estimate counts as converged, m."""
COM_ARM_EKF_POS = 0.5
"""PX4's default pre-arm limit on the position test ratio."""
COM_ARM_EKF_VEL = 0.5
"""PX4's default pre-arm limit on the velocity test ratio."""
COM_ARM_EKF_HGT = 1.0
"""PX4's default pre-arm limit on the height test ratio."""
COM_ARM_EKF_YAW = 0.5
"""PX4's default pre-arm limit on the heading test ratio."""
