"""Simulated sensors: IMU, magnetometer, barometer, GPS receiver and their faults (docs/sensors.md).

Pure models (``imu``, ``magnetometer``, ``barometer``, ``gps``, ``faults``: state, input,
parameters and this period's random draws in, new state and readings out) under one lockstep
``SensorSuite`` (``suite``) that the SITL server samples once per control period.
"""

from sitl.sensors.suite import SensorParams, SensorSuite

__all__ = ["SensorParams", "SensorSuite"]
