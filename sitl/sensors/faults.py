"""Sensor faults: MAV_CMD_INJECT_FAILURE's units and types with PX4's semantics, applied to the samples.

Units (FAILURE_UNIT): gyro 0, accel 1, mag 2, baro 3, GPS 4 are simulated here; the motor
(101, FAILURE_UNIT_SYSTEM_MOTOR) is the plant's business and the SITL server applies it
(``SensorSuite.inject`` accepts and ignores it). Instance: 1 = the first (the only) sensor of the
unit, 0 = all of them (PX4's convention); anything else is refused.

Types (FAILURE_TYPE), as PX4's failure_injection library applies them where a sample is produced:

* OK (0): clears the unit's failure.
* OFF (1): no data. HIL_SENSOR: the unit's fields_updated bits are cleared (the fields hold the
  last good value); GPS: no HIL_GPS message at all (PX4 suppresses the sample).
* STUCK (2): the last good sample is repeated, reported as fresh (bits set / messages on time).
* GARBAGE (3): random values drawn from the fault generator, uniform over the sensor's range
  (accel +-16 g, gyro +-2000 deg/s, mag +-4 gauss, pressure 300-1100 hPa, temperature -40..85 degC).
  GPS: PX4's two-phase jamming profile: a total loss of 1 to 6 s (no fix, no satellites), then a
  degraded 3D fix (2-6 satellites, eph 20-40 m, epv 30-54 m, position and velocity jittered by them).
* WRONG (4): plausible but wrong. Gyro +5 deg/s on each axis; accel +1 m/s^2 on each axis; mag:
  the field turned by 45 deg about the body's down axis (magnitude and dip unchanged, heading
  wrong); baro +10 m of altitude (pressure consistent). GPS: PX4's smooth-drift profile: the
  position drifts toward East at 2 m/s with a C1 onset (time constant 5 s), the velocity moving
  with it, the fix looking healthy.
* INTERMITTENT (7): the sensor drops in and out: a two-state (on / off) Markov chain per unit with a
  mean dwell of INTERMITTENT_DWELL_S in each state, advanced every period from the fault generator;
  while off the unit behaves as OFF.

Other types (SLOW 5, DELAYED 6, anything else): ValueError, the command's UNSUPPORTED.

Randomness: the fault generator is drawn FAULT_DRAWS uniforms every period whatever is active,
so injecting a fault never shifts the other sensors' noise.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from quadcore.wire.sim_layout import (
    FIELD_ACC,
    FIELD_BARO,
    FIELD_GYRO,
    FIELD_MAG,
    GPS_EPH,
    GPS_EPV,
    GPS_FIX,
    GPS_LAT,
    GPS_LON,
    GPS_SATS,
    GPS_VEL_NED,
    SENSOR_ACC,
    SENSOR_FIELDS,
    SENSOR_GYRO,
    SENSOR_MAG,
    SENSOR_PALT,
    SENSOR_PRESS,
    SENSOR_TEMP,
)
from sitl.sensors.barometer import isa_altitude_m, isa_pressure_pa
from sitl.sensors.gps import EP_UNKNOWN, GPS_FIX_3D, GPS_FIX_NO_FIX, WGS84_A, WGS84_E2, set_course

# ---------------------------------------------------------------- MAVLink numbers (FAILURE_UNIT, FAILURE_TYPE)
FAILURE_UNIT_SENSOR_GYRO = 0
FAILURE_UNIT_SENSOR_ACCEL = 1
FAILURE_UNIT_SENSOR_MAG = 2
FAILURE_UNIT_SENSOR_BARO = 3
FAILURE_UNIT_SENSOR_GPS = 4
FAILURE_UNIT_SYSTEM_MOTOR = 101
"""Applied by the SITL server to the plant, not by the sensors."""

FAILURE_TYPE_OK = 0
FAILURE_TYPE_OFF = 1
FAILURE_TYPE_STUCK = 2
FAILURE_TYPE_GARBAGE = 3
FAILURE_TYPE_WRONG = 4
FAILURE_TYPE_SLOW = 5
FAILURE_TYPE_DELAYED = 6
FAILURE_TYPE_INTERMITTENT = 7

SENSOR_UNITS = (FAILURE_UNIT_SENSOR_GYRO, FAILURE_UNIT_SENSOR_ACCEL, FAILURE_UNIT_SENSOR_MAG,
                FAILURE_UNIT_SENSOR_BARO, FAILURE_UNIT_SENSOR_GPS)
"""The units the sensor suite applies (their numbers are also their index in the modes array)."""
SUPPORTED_TYPES = (FAILURE_TYPE_OK, FAILURE_TYPE_OFF, FAILURE_TYPE_STUCK, FAILURE_TYPE_GARBAGE,
                   FAILURE_TYPE_WRONG, FAILURE_TYPE_INTERMITTENT)

_UNIT_NAMES = {0: "gyro", 1: "accel", 2: "mag", 3: "baro", 4: "gps", 101: "motor"}
_TYPE_NAMES = {0: "OK", 1: "OFF", 2: "STUCK", 3: "GARBAGE", 4: "WRONG", 5: "SLOW", 6: "DELAYED", 7: "INTERMITTENT"}

# ---------------------------------------------------------------- fault magnitudes
GARBAGE_ACC = 16.0 * 9.80665
"""Accelerometer garbage range, +- m/s^2 (a +-16 g MEMS full scale)."""
GARBAGE_GYRO = math.radians(2000.0)
"""Gyroscope garbage range, +- rad/s (+-2000 deg/s full scale)."""
GARBAGE_MAG = 4.0
"""Magnetometer garbage range, +- gauss."""
GARBAGE_PRESS = (300.0, 1100.0)
"""Barometer garbage pressure range, hPa."""
GARBAGE_TEMP = (-40.0, 85.0)
"""Barometer garbage temperature range, degC (the usual MEMS operating range)."""
WRONG_GYRO = math.radians(5.0)
"""Gyroscope WRONG offset on each axis, rad/s."""
WRONG_ACC = 1.0
"""Accelerometer WRONG offset on each axis, m/s^2."""
WRONG_MAG_YAW = math.radians(45.0)
"""Magnetometer WRONG: rotation of the reading about body down, rad."""
WRONG_BARO_M = 10.0
"""Barometer WRONG: altitude offset, m."""
WRONG_GPS_RATE = 2.0
"""GPS WRONG: drift speed, m/s (PX4 kWrongDriftRateMs)."""
WRONG_GPS_BEARING = math.radians(90.0)
"""GPS WRONG: drift direction, rad from North (PX4 kWrongBearingDeg: East)."""
WRONG_GPS_TAU = 5.0
"""GPS WRONG: onset time constant, s (PX4 kWrongBlendTau)."""
GARBAGE_GPS_BLACKOUT = (1.0, 6.0)
"""GPS GARBAGE: duration of the total loss, s (PX4: 1 s + up to 5 s)."""
INTERMITTENT_DWELL_S = 0.5
"""Mean time an INTERMITTENT sensor stays on, and off, s."""

# ---------------------------------------------------------------- the fault generator's draws per period
FU_GYRO = 0
"""Uniforms 0-2: gyro garbage."""
FU_ACC = 3
"""3-5: accel garbage."""
FU_MAG = 6
"""6-8: mag garbage."""
FU_BARO = 9
"""9-10: baro garbage (pressure, temperature)."""
FU_INTERMITTENT = 11
"""11-15: the intermittent chains of units 0-4."""
FU_GPS = 16
"""16-23: GPS garbage (blackout, satellites, eph, epv, north, east, v north, v east)."""
FAULT_DRAWS = 24


def check_failure(unit: int, kind: int, instance: int = 0) -> None:
    """ValueError with the reason if (unit, type, instance) is not a failure this vehicle simulates."""
    if unit not in _UNIT_NAMES:
        raise ValueError(f"failure unit {unit} is not simulated (gyro 0, accel 1, mag 2, baro 3, gps 4, motor 101)")
    if kind not in SUPPORTED_TYPES:
        name = _TYPE_NAMES.get(kind, "unknown")
        raise ValueError(
            f"failure type {kind} ({name}) is not supported "
            "(OK 0, OFF 1, STUCK 2, GARBAGE 3, WRONG 4, INTERMITTENT 7)"
        )
    if unit != FAILURE_UNIT_SYSTEM_MOTOR and instance not in (0, 1):
        raise ValueError(f"the {_UNIT_NAMES[unit]} has one instance: use 1 (or 0 for all), got {instance}")


def failure_name(unit: int, kind: int) -> str:
    """'gps OFF' and the like, for messages."""
    return f"{_UNIT_NAMES.get(unit, f'unit {unit}')} {_TYPE_NAMES.get(kind, f'type {kind}')}"


# ---------------------------------------------------------------- HIL_SENSOR faults (compiled)
_SLOT_START = np.array([SENSOR_GYRO, SENSOR_ACC, SENSOR_MAG, SENSOR_PRESS])
_SLOT_BITS = np.array([FIELD_GYRO, FIELD_ACC, FIELD_MAG, FIELD_BARO])
if SENSOR_PALT != SENSOR_PRESS + 1 or SENSOR_TEMP != SENSOR_PRESS + 2:
    raise ImportError("sitl.sensors.faults expects pressure, pressure altitude, temperature in a row")


@njit(cache=True, error_model="numpy")
def intermittent_step(on, u, p_flip):
    """The on/off chains after one period: each flips with probability p_flip (u: the uniforms)."""
    new = on.copy()
    for i in range(on.shape[0]):
        if u[i] < p_flip:
            new[i] = 1.0 - on[i]
    return new


@njit(cache=True, error_model="numpy")
def apply_sensor_faults(modes, on, sample, stuck, stuck_valid, u):
    """Apply the gyro / accel / mag / baro faults to a HIL_SENSOR sample (SENSOR_* layout) in place.

    modes: FAILURE_TYPE per unit (index = unit); on: the intermittent chains; stuck (SENSOR
    layout) / stuck_valid (per unit 0-3): the last good values, updated here; u: the period's
    FAULT_DRAWS uniforms in [0, 1).
    """
    fields = int(sample[SENSOR_FIELDS])
    for unit in range(4):
        mode = modes[unit]
        a = _SLOT_START[unit]
        if mode == FAILURE_TYPE_GARBAGE:
            if unit == FAILURE_UNIT_SENSOR_BARO:
                p = GARBAGE_PRESS[0] + (GARBAGE_PRESS[1] - GARBAGE_PRESS[0]) * u[FU_BARO]
                sample[SENSOR_PRESS] = p
                sample[SENSOR_PALT] = isa_altitude_m(p * 100.0)
                sample[SENSOR_TEMP] = GARBAGE_TEMP[0] + (GARBAGE_TEMP[1] - GARBAGE_TEMP[0]) * u[FU_BARO + 1]
            else:
                span = GARBAGE_GYRO if unit == 0 else (GARBAGE_ACC if unit == 1 else GARBAGE_MAG)
                first = FU_GYRO if unit == 0 else (FU_ACC if unit == 1 else FU_MAG)
                for i in range(3):
                    sample[a + i] = span * (2.0 * u[first + i] - 1.0)
        elif mode == FAILURE_TYPE_WRONG:
            if unit == FAILURE_UNIT_SENSOR_GYRO:
                for i in range(3):
                    sample[a + i] += WRONG_GYRO
            elif unit == FAILURE_UNIT_SENSOR_ACCEL:
                for i in range(3):
                    sample[a + i] += WRONG_ACC
            elif unit == FAILURE_UNIT_SENSOR_MAG:
                c, s = math.cos(WRONG_MAG_YAW), math.sin(WRONG_MAG_YAW)
                x, y = sample[a], sample[a + 1]
                sample[a], sample[a + 1] = c * x - s * y, s * x + c * y
            else:
                h = sample[SENSOR_PALT] + WRONG_BARO_M
                sample[SENSOR_PALT] = h
                sample[SENSOR_PRESS] = isa_pressure_pa(h) / 100.0
        off = mode == FAILURE_TYPE_OFF or (mode == FAILURE_TYPE_INTERMITTENT and on[unit] < 0.5)
        if off or mode == FAILURE_TYPE_STUCK:
            if stuck_valid[unit]:
                for i in range(3):
                    sample[a + i] = stuck[a + i]
            if off:
                fields &= ~_SLOT_BITS[unit]
        else:
            for i in range(3):
                stuck[a + i] = sample[a + i]
            stuck_valid[unit] = True
    sample[SENSOR_FIELDS] = float(fields)


# ---------------------------------------------------------------- HIL_GPS faults (at the fix rate, Python)
def _offset_latlon(fix: np.ndarray, north_m: float, east_m: float) -> None:
    """Move the fix by (north, east) metres with WGS-84's radii of curvature at its latitude."""
    lat = math.radians(fix[GPS_LAT])
    w = 1.0 - WGS84_E2 * math.sin(lat) ** 2
    meridian = WGS84_A * (1.0 - WGS84_E2) / w ** 1.5
    normal = WGS84_A / math.sqrt(w)
    clat = max(math.cos(lat), 1e-9)  # pole guard
    fix[GPS_LAT] += math.degrees(north_m / meridian)
    fix[GPS_LON] += math.degrees(east_m / (normal * clat))


def apply_gps_fault(mode: int, fix: np.ndarray, stuck: np.ndarray | None, on: bool,
                    since_onset_s: float, blackout_s: float, u: np.ndarray) -> np.ndarray | None:
    """The fix the receiver reports under a GPS fault (None: no message). Pure: returns a new array.

    fix: the healthy fix (GPS_* layout); stuck: the last good fix or None; on: the intermittent
    chain of the GPS; since_onset_s: time since the fault began (WRONG, GARBAGE); blackout_s: the
    GARBAGE loss duration drawn at onset; u: the period's FAULT_DRAWS uniforms.
    """
    if mode == FAILURE_TYPE_OFF or (mode == FAILURE_TYPE_INTERMITTENT and not on):
        return None
    if mode == FAILURE_TYPE_STUCK:
        return (stuck if stuck is not None else fix).copy()
    out = fix.copy()
    if out[GPS_FIX] < GPS_FIX_3D:  # no position to corrupt
        return out
    if mode == FAILURE_TYPE_WRONG:
        t = since_onset_s
        e = math.exp(-t / WRONG_GPS_TAU)
        vel = WRONG_GPS_RATE * (1.0 - e)
        dist = WRONG_GPS_RATE * (t - WRONG_GPS_TAU * (1.0 - e))
        cb, sb = math.cos(WRONG_GPS_BEARING), math.sin(WRONG_GPS_BEARING)
        _offset_latlon(out, dist * cb, dist * sb)
        out[GPS_VEL_NED] += vel * cb
        out[GPS_VEL_NED + 1] += vel * sb
        set_course(out)
    elif mode == FAILURE_TYPE_GARBAGE:
        g = u[FU_GPS:FU_GPS + 8]
        sym = 2.0 * g - 1.0
        if since_onset_s < blackout_s:
            out[:] = 0.0
            out[GPS_FIX] = GPS_FIX_NO_FIX
            out[GPS_EPH] = out[GPS_EPV] = EP_UNKNOWN
            return out
        out[GPS_SATS] = max(1.0, float(int(4 + 2.5 * sym[1])))
        out[GPS_EPH] = 20.0 + 20.0 * abs(sym[2])
        out[GPS_EPV] = 30.0 + 24.0 * abs(sym[3])
        _offset_latlon(out, out[GPS_EPH] * sym[4], out[GPS_EPH] * sym[5])
        out[GPS_VEL_NED] += 2.0 * sym[6]
        out[GPS_VEL_NED + 1] += 2.0 * sym[7]
        set_course(out)
    return out


def garbage_blackout_s(u: np.ndarray) -> float:
    """The GARBAGE total-loss duration from the onset period's uniforms, s."""
    lo, hi = GARBAGE_GPS_BLACKOUT
    return lo + (hi - lo) * float(u[FU_GPS])

