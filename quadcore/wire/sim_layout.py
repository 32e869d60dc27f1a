"""Layouts of the float64 vectors that cross the simulator link, one source for both ends.

The simulator fills these vectors once per control period (truth from the model, sensors from
``sitl.sensors``), the codec in ``quadcore.wire.simlink`` frames them as PX4's simulator message
set, and the autopilot's end decodes them back into the same layouts. Index constants rather than
objects: the hot path is compiled and passes plain arrays.

Frames and units are MAVLink's: NED about home for positions, FRD body axes, SI units except where
a field says otherwise (gauss, hPa, degrees of latitude and longitude as HIL_SENSOR / HIL_GPS carry
them).
"""

from __future__ import annotations

# ---------------------------------------------------------------- truth (the simulator's exact state)
TRUTH_Q = 0
"""Attitude quaternion (w, x, y, z): the rotation from body FRD to NED (4 values)."""
TRUTH_RATE = 4
"""Body rates about FRD (p, q, r), rad/s (3 values)."""
TRUTH_EULER = 7
"""(roll, pitch, yaw) of that attitude, rad, yaw in (-pi, pi] (3 values)."""
TRUTH_POS = 10
"""Position NED relative to home, m (3 values)."""
TRUTH_VEL = 13
"""Velocity NED, m/s (3 values)."""
TRUTH_ACC = 16
"""Kinematic acceleration NED, m/s^2 (3 values; gravity not included)."""
TRUTH_SF = 19
"""Specific force in FRD, m/s^2: what an ideal accelerometer reads ((0, 0, -g) at rest) (3 values)."""
TRUTH_SIZE = 22

# ---------------------------------------------------------------- sensors (HIL_SENSOR, every period)
SENSOR_ACC = 0
"""Accelerometer, specific force FRD, m/s^2 (3 values)."""
SENSOR_GYRO = 3
"""Gyroscope, body rates FRD, rad/s (3 values)."""
SENSOR_MAG = 6
"""Magnetometer, field in FRD, gauss (3 values)."""
SENSOR_PRESS = 9
"""Static pressure, hPa."""
SENSOR_PALT = 10
"""Pressure altitude (ISA), m above mean sea level."""
SENSOR_TEMP = 11
"""Temperature, degC."""
SENSOR_FIELDS = 12
"""HIL_SENSOR.fields_updated bit mask, held as a float (see the FIELD_* bits)."""
SENSOR_SIZE = 13

FIELD_ACC = 0x007
"""fields_updated bits 0-2: accelerometer x, y, z."""
FIELD_GYRO = 0x038
"""Bits 3-5: gyroscope x, y, z."""
FIELD_MAG = 0x1C0
"""Bits 6-8: magnetometer x, y, z."""
FIELD_PRESS = 0x200
"""Bit 9: absolute pressure."""
FIELD_PALT = 0x800
"""Bit 11: pressure altitude."""
FIELD_TEMP = 0x1000
"""Bit 12: temperature."""
FIELD_BARO = FIELD_PRESS | FIELD_PALT | FIELD_TEMP
FIELD_ALL = FIELD_ACC | FIELD_GYRO | FIELD_MAG | FIELD_BARO

# ---------------------------------------------------------------- GPS receiver (HIL_GPS, at its own rate)
GPS_FIX = 0
"""GPS_FIX_TYPE: 0 no GPS, 1 no fix, 2 2D, 3 3D."""
GPS_LAT = 1
"""Latitude, deg (WGS-84)."""
GPS_LON = 2
"""Longitude, deg."""
GPS_ALT = 3
"""Altitude above mean sea level, m."""
GPS_EPH = 4
"""Horizontal position uncertainty (1 sigma), m."""
GPS_EPV = 5
"""Vertical position uncertainty (1 sigma), m."""
GPS_VEL_NED = 6
"""Velocity north, east, down, m/s (3 values)."""
GPS_SATS = 9
"""Satellites visible."""
GPS_COG = 10
"""Course over ground, deg in [0, 360)."""
GPS_SPEED = 11
"""Ground speed, m/s."""
GPS_SIZE = 12

# ---------------------------------------------------------------- battery (BATTERY_STATUS, at its own rate)
BATT_VOLTAGE = 0
"""Terminal voltage of the pack under the load, V (the per-cell voltages summed)."""
BATT_CURRENT = 1
"""Current drawn from the pack, A (>= 0)."""
BATT_CONSUMED = 2
"""Charge drawn since the pack was full, mAh."""
BATT_REMAINING = 3
"""Remaining fraction of the capacity, 0..1 (1 for an unlimited pack)."""
BATT_TEMP = 4
"""Pack temperature, degC."""
BATT_CELLS = 5
"""Cells in series (1..14): how many per-cell voltages BATTERY_STATUS carries."""
BATT_ENERGY = 6
"""Energy delivered at the terminals since full, J."""
BATT_SIZE = 7
