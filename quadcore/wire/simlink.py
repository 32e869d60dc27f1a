"""MAVLink on the simulator link (interfaces A): the one codec of both ends, no sockets.

The SITL's datagram of every control period carries PX4's simulator message set:

- HIL_SENSOR: accelerometer, gyroscope, magnetometer, barometer and ``fields_updated``, from the
  SENSOR vector (``quadcore.wire.sim_layout``);
- HIL_STATE_QUATERNION: the ground truth (attitude quaternion, body rates, lat/lon/alt, velocity
  in cm/s, specific force in mG);
- ATTITUDE and LOCAL_POSITION_NED: the same truth as floats, for viewers, tests and the
  autopilot's fly-on-truth mode;
- HIL_GPS, in the periods in which the simulated receiver outputs a fix (the GPS vector);
- BATTERY_STATUS, in the periods in which the simulated power module reports (10 Hz; the BATT
  vector), after HIL_GPS when both come.

BATTERY_STATUS on this link is MAVLink's message in MAVLink's units (per-cell voltages in mV,
current in cA, energy in hJ, temperature in cdegC, battery_remaining in %), except two fields
that carry what the autopilot's failsafe compares exactly, at a resolution the spec's units do
not give (1 % of a 0.25 Ah pack is 2.5 mAh, under a second of hover):

- ``current_consumed``: the charge drawn in **uAh** (MAVLink: mAh);
- ``time_remaining``: the **remaining fraction x 1e9** (MAVLink: seconds; the simulator makes no
  flight-time estimate, the autopilot does and fills the field in its own BATTERY_STATUS).

``charge_state`` is UNDEFINED: the thresholds are the autopilot's. The cell count is the number of
valid per-cell voltages (``voltages``, then ``voltages_ext`` for cells 11-14).

At 1 Hz HEARTBEAT + GPS_GLOBAL_ORIGIN follow in a datagram of their own, and PARAM_VALUE and
COMMAND_ACK (the answer to a relayed MAV_CMD_INJECT_FAILURE) when there is something to say.
The autopilot answers each period with HIL_ACTUATOR_CONTROLS (lockstep) and relays PARAM_SET,
PARAM_REQUEST_READ/LIST and COMMAND_LONG.

Both per-period directions are framed and parsed by compiled code written from pymavlink's
generated MAVLink 2 ``common`` definitions (payload layout, CRC extra, id), not through
``MAVLink_message.pack`` / ``parse_buffer``: pymavlink's generic path costs 4-7 us per message
and the whole lockstep budget of both processes is ~100 us per period. Bytes are written and
read explicitly little-endian, so the compiled path is the only one on any machine.
``tests/test_simlink_codec.py`` checks every message type byte for byte against pymavlink and
the decoder against pymavlink's parser.

Field frames and units are MAVLink's (NED, FRD, SI except where a field says otherwise);
converting from the model frame is the caller's job (``quadcore.frames``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple, Union

import numpy as np
from numba import njit
from pymavlink.dialects.v20 import common as mavlink

from quadcore.frames import DEFAULT_HOME, GeoOrigin
from quadcore.wire import sim_layout as L
from quadcore.wire.fastmav import Framer, frame_in_place, x25_accumulate
from quadcore.wire.ports import SITL_BASE_PORT, SITL_COMPONENT_ID  # noqa: F401 - re-exported for the two ends

PARAM_ID_LEN = 16
MG = 9.80665e-3
"""m/s^2 per mG (milli standard gravity), the unit of HIL_STATE_QUATERNION's accelerations."""
UINT16_UNKNOWN = 0xFFFF
"""HIL_GPS eph/epv/vel/cog value for 'unknown' (the MAVLink spec's UINT16_MAX)."""
WGS84_A = 6378137.0
"""WGS-84 semi-major axis, m."""
WGS84_E2 = 6.69437999014e-3
"""WGS-84 first eccentricity squared."""

_HEARTBEAT = Framer(mavlink.MAVLink_heartbeat_message)
_ORIGIN = Framer(mavlink.MAVLink_gps_global_origin_message)
_PARAM_VALUE = Framer(mavlink.MAVLink_param_value_message)
_COMMAND_ACK = Framer(mavlink.MAVLink_command_ack_message)

_SENS = mavlink.MAVLink_hil_sensor_message
_HSQ = mavlink.MAVLink_hil_state_quaternion_message
_ATT = mavlink.MAVLink_attitude_message
_LPOS = mavlink.MAVLink_local_position_ned_message
_GPS = mavlink.MAVLink_hil_gps_message
_BATT = mavlink.MAVLink_battery_status_message
# The compiled framer and parser write and read these wire layouts (pymavlink's struct formats and
# ordered_fieldnames) at hand-written offsets: refuse to load if pymavlink's definitions move.
_WIRE = {
    _SENS: ("<QfffffffffffffIB", ["time_usec", "xacc", "yacc", "zacc", "xgyro", "ygyro", "zgyro", "xmag", "ymag",
                                  "zmag", "abs_pressure", "diff_pressure", "pressure_alt", "temperature",
                                  "fields_updated", "id"]),
    _HSQ: ("<Q4ffffiiihhhHHhhh", ["time_usec", "attitude_quaternion", "rollspeed", "pitchspeed", "yawspeed", "lat",
                                   "lon", "alt", "vx", "vy", "vz", "ind_airspeed", "true_airspeed", "xacc", "yacc",
                                   "zacc"]),
    _ATT: ("<Iffffff", ["time_boot_ms", "roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed"]),
    _LPOS: ("<Iffffff", ["time_boot_ms", "x", "y", "z", "vx", "vy", "vz"]),
    _GPS: ("<QiiiHHHhhhHBBBH", ["time_usec", "lat", "lon", "alt", "eph", "epv", "vel", "vn", "ve", "vd", "cog",
                                "fix_type", "satellites_visible", "id", "yaw"]),
    _BATT: ("<iih10HhBBBbiB4HBI", ["current_consumed", "energy_consumed", "temperature", "voltages", "current_battery",
                                   "id", "battery_function", "type", "battery_remaining", "time_remaining",
                                   "charge_state", "voltages_ext", "mode", "fault_bitmask"]),
}  # fmt: skip
for _cls, (_fmt, _names) in _WIRE.items():
    if (_cls.unpacker.format, list(_cls.ordered_fieldnames)) != (_fmt, _names):
        raise ImportError(f"quadcore.wire.simlink frames {_cls.msgname} as {_fmt} {_names}; pymavlink now says "
                          f"{_cls.unpacker.format} {_cls.ordered_fieldnames}")  # fmt: skip
del _cls, _fmt, _names
_SENS_ID, _SENS_CRC, _SENS_SIZE = _SENS.id, _SENS.crc_extra, _SENS.unpacker.size  # 107, 65 bytes
_HSQ_ID, _HSQ_CRC, _HSQ_SIZE = _HSQ.id, _HSQ.crc_extra, _HSQ.unpacker.size  # 115, 64
_ATT_ID, _ATT_CRC, _ATT_SIZE = _ATT.id, _ATT.crc_extra, _ATT.unpacker.size  # 30, 28
_LPOS_ID, _LPOS_CRC, _LPOS_SIZE = _LPOS.id, _LPOS.crc_extra, _LPOS.unpacker.size  # 32, 28
_GPS_ID, _GPS_CRC, _GPS_SIZE = _GPS.id, _GPS.crc_extra, _GPS.unpacker.size  # 113, 39
_BATT_ID, _BATT_CRC, _BATT_SIZE = _BATT.id, _BATT.crc_extra, _BATT.unpacker.size  # 147, 54
PERIOD_MAX_LEN = 6 * 12 + _SENS_SIZE + _HSQ_SIZE + _ATT_SIZE + _LPOS_SIZE + _GPS_SIZE + _BATT_SIZE
"""Longest per-period datagram: six frames, untruncated (350 bytes)."""
BATT_CELLS_MAX = 14
"""Per-cell voltages BATTERY_STATUS can carry (10 in ``voltages``, 4 in ``voltages_ext``)."""
BATT_REMAINING_SCALE = 1e9
"""Units of the remaining fraction in the simulator link's BATTERY_STATUS.time_remaining."""
_BATT_FUNCTION_ALL = mavlink.MAV_BATTERY_FUNCTION_ALL
_BATT_TYPE_LIPO = mavlink.MAV_BATTERY_TYPE_LIPO
_BATT_CHARGE_UNDEFINED = mavlink.MAV_BATTERY_CHARGE_STATE_UNDEFINED
_FLT_MAX = float(np.finfo(np.float32).max)

# ---------------------------------------------------------------- the values of one period


class SimFrame(NamedTuple):
    """One control period as the autopilot receives it (layouts: quadcore.wire.sim_layout)."""

    t_us: int
    """Simulated time, us (HIL_SENSOR.time_usec): the stamp the HIL_ACTUATOR_CONTROLS answer repeats."""
    sensors: np.ndarray
    """SENSOR vector (HIL_SENSOR, float32 widened to float64; SENSOR_FIELDS = fields_updated)."""
    gps: np.ndarray | None
    """GPS vector when a HIL_GPS came in this period's datagram, else None."""
    truth: np.ndarray
    """TRUTH vector: ATTITUDE and LOCAL_POSITION_NED floats, HIL_STATE_QUATERNION's quaternion and
    specific force (mG resolution); TRUTH_ACC = R(roll, pitch, yaw) TRUTH_SF + (0, 0, g) with the
    decoder's g."""
    battery: np.ndarray | None = None
    """BATT vector when a BATTERY_STATUS came in this period's datagram (10 Hz), else None."""


# ---------------------------------------------------------------- compiled byte helpers (little-endian)


@njit(cache=True, inline="always")
def _put_u16(b, at, v):
    b[at] = v & 0xFF
    b[at + 1] = (v >> 8) & 0xFF


@njit(cache=True, inline="always")
def _put_u32(b, at, v):
    b[at] = v & 0xFF
    b[at + 1] = (v >> 8) & 0xFF
    b[at + 2] = (v >> 16) & 0xFF
    b[at + 3] = (v >> 24) & 0xFF


@njit(cache=True, inline="always")
def _put_u64(b, at, v):
    for i in range(8):
        b[at + i] = (v >> (8 * i)) & 0xFF


@njit(cache=True, inline="always")
def _put_f32(b, at, x, cell, cell_f):
    """x rounded to float32 (round to nearest, as struct's "f"; beyond its range: +-inf) at b[at:].

    cell_f is a float32 view of the uint32[1] cell: the bits go through it, then out byte by byte.
    """
    cell_f[0] = x
    _put_u32(b, at, np.int64(cell[0]))


@njit(cache=True, inline="always")
def _get_u16(b, at):
    return np.int64(b[at]) | (np.int64(b[at + 1]) << 8)


@njit(cache=True, inline="always")
def _get_u32(b, at):
    return np.int64(b[at]) | (np.int64(b[at + 1]) << 8) | (np.int64(b[at + 2]) << 16) | (np.int64(b[at + 3]) << 24)


@njit(cache=True, inline="always")
def _get_i16(b, at):
    v = _get_u16(b, at)
    return v - 65536 if v >= 32768 else v


@njit(cache=True, inline="always")
def _get_i32(b, at):
    v = _get_u32(b, at)
    return v - 4294967296 if v >= 2147483648 else v


@njit(cache=True, inline="always")
def _get_f32(b, at, cell, cell_f):
    """The float32 at b[at:] (through cell and its float32 view cell_f), widened exactly to float64."""
    cell[0] = np.uint32(_get_u32(b, at))
    return np.float64(cell_f[0])


@njit(cache=True, inline="always")
def _to_int(x, lo, hi, nan_value):
    """x rounded half up to an integer and clamped to [lo, hi]; NaN gives nan_value."""
    if x != x:
        return nan_value
    if x <= lo:
        return lo
    if x >= hi:
        return hi
    return np.int64(math.floor(x + 0.5))


@njit(cache=True, error_model="numpy")
def _put_frame(out, at, payload, size, seq, sysid, compid, msgid, crc_extra):
    """payload[:size] framed as an unsigned MAVLink 2 message at out[at:]; returns the end offset."""
    out[at + 10 : at + 10 + size] = payload[:size]
    return frame_in_place(out, at, size, seq, sysid, compid, msgid, crc_extra)


# ---------------------------------------------------------------- geodesy (truth lat/lon/alt)


def geodetic_constants(origin: GeoOrigin) -> np.ndarray:
    """What _geodetic needs of the origin: sin/cos of its latitude and longitude, its ECEF position."""
    lat0, lon0 = math.radians(origin.lat), math.radians(origin.lon)
    sl, cl, so, co = math.sin(lat0), math.cos(lat0), math.sin(lon0), math.cos(lon0)
    n0 = WGS84_A / math.sqrt(1.0 - WGS84_E2 * sl * sl)
    return np.array([sl, cl, so, co, (n0 + origin.alt) * cl * co, (n0 + origin.alt) * cl * so,
                     (n0 * (1.0 - WGS84_E2) + origin.alt) * sl])  # fmt: skip


@njit(cache=True, error_model="numpy")
def _geodetic(geo, n, e, d):
    """(lat deg, lon deg, alt m) of NED (n, e, d) about the origin of ``geo`` (geodetic_constants), WGS-84.

    Exact: NED -> ECEF, then Bowring's iteration to 1e-13 rad, as pymap3d.ned2geodetic (to ~1e-10 deg).
    """
    sl, cl, so, co = geo[0], geo[1], geo[2], geo[3]
    x = geo[4] - sl * co * n - so * e - cl * co * d
    y = geo[5] - sl * so * n + co * e - cl * so * d
    z = geo[6] + cl * n - sl * d
    p = math.hypot(x, y)
    lat = math.atan2(z, p * (1.0 - WGS84_E2))
    for _ in range(10):
        s = math.sin(lat)
        nn = WGS84_A / math.sqrt(1.0 - WGS84_E2 * s * s)
        new = math.atan2(z + WGS84_E2 * nn * s, p)
        done = abs(new - lat) < 1e-13
        lat = new
        if done:
            break
    s, c = math.sin(lat), math.cos(lat)
    alt = p * c + z * s - WGS84_A * math.sqrt(1.0 - WGS84_E2 * s * s)
    return math.degrees(lat), math.degrees(math.atan2(y, x)), alt


# ---------------------------------------------------------------- the SITL's end: framing

PRESENT_GPS = 1
"""_frame_period's ``present`` bit: frame HIL_GPS."""
PRESENT_BATT = 2
"""_frame_period's ``present`` bit: frame BATTERY_STATUS."""


@njit(cache=True, error_model="numpy")
def _frame_period(out, cell, ids, time_usec, truth, sensors, gps, batt, present, geo):
    """The per-period frames into out[:PERIOD_MAX_LEN]; returns their length.

    ids: (next sequence number, system id, component id), the sequence number advanced past the
    frames; present: PRESENT_GPS | PRESENT_BATT, the optional messages to frame. The payloads are
    staged in out[PERIOD_MAX_LEN:]. (Few arguments: each costs ~60 ns to pass to a compiled function.)
    Returns -1 for a negative time_usec, -2 for a vector of the wrong size, before anything is
    written (checked here: in Python the checks cost a fifth of the call).

    Floats are rounded to float32 (non-finite ones pass as they are); integers are rounded half up
    and clamped to their field's range; ints of a NaN are 0 (eph/epv/vel/cog: UINT16_MAX, unknown).
    """
    if time_usec < 0:
        return -1
    if (truth.shape[0] != L.TRUTH_SIZE or sensors.shape[0] != L.SENSOR_SIZE or gps.shape[0] != L.GPS_SIZE
            or batt.shape[0] != L.BATT_SIZE):  # fmt: skip
        return -2
    seq, sysid, compid = ids[0], ids[1], ids[2]
    p = out[PERIOD_MAX_LEN:]
    ms = (time_usec // 1000) & 0xFFFFFFFF
    cf = cell.view(np.float32)
    # HIL_SENSOR "<Q13fIB": time_usec, acc, gyro, mag, abs_pressure, diff_pressure, pressure_alt,
    # temperature, fields_updated, id.
    p[:] = 0
    _put_u64(p, 0, time_usec)
    for i in range(9):
        _put_f32(p, 8 + 4 * i, sensors[L.SENSOR_ACC + i], cell, cf)  # ACC, GYRO, MAG are consecutive
    _put_f32(p, 44, sensors[L.SENSOR_PRESS], cell, cf)
    _put_f32(p, 52, sensors[L.SENSOR_PALT], cell, cf)
    _put_f32(p, 56, sensors[L.SENSOR_TEMP], cell, cf)
    _put_u32(p, 60, _to_int(sensors[L.SENSOR_FIELDS], 0, 0xFFFFFFFF, 0))
    at = _put_frame(out, 0, p, _SENS_SIZE, seq, sysid, compid, _SENS_ID, _SENS_CRC)
    # HIL_STATE_QUATERNION "<Q4ffffiiihhhHHhhh": time_usec, q, rates, lat, lon, alt (mm), velocity
    # (cm/s), ind/true airspeed (0: not simulated), specific force (mG).
    p[:] = 0
    _put_u64(p, 0, time_usec)
    for i in range(4):
        _put_f32(p, 8 + 4 * i, truth[L.TRUTH_Q + i], cell, cf)
    for i in range(3):
        _put_f32(p, 24 + 4 * i, truth[L.TRUTH_RATE + i], cell, cf)
    lat, lon, alt = _geodetic(geo, truth[L.TRUTH_POS], truth[L.TRUTH_POS + 1], truth[L.TRUTH_POS + 2])
    _put_u32(p, 36, _to_int(lat * 1e7, -900000000, 900000000, 0))
    _put_u32(p, 40, _to_int(lon * 1e7, -1800000000, 1800000000, 0))
    _put_u32(p, 44, _to_int(alt * 1000.0, -2147483648, 2147483647, 0))
    for i in range(3):
        _put_u16(p, 48 + 2 * i, _to_int(truth[L.TRUTH_VEL + i] * 100.0, -32768, 32767, 0))
        _put_u16(p, 58 + 2 * i, _to_int(truth[L.TRUTH_SF + i] / MG, -32768, 32767, 0))
    at = _put_frame(out, at, p, _HSQ_SIZE, (seq + 1) & 0xFF, sysid, compid, _HSQ_ID, _HSQ_CRC)
    # ATTITUDE "<I6f": time_boot_ms, roll, pitch, yaw, rollspeed, pitchspeed, yawspeed.
    p[:] = 0
    _put_u32(p, 0, ms)
    for i in range(3):
        _put_f32(p, 4 + 4 * i, truth[L.TRUTH_EULER + i], cell, cf)
        _put_f32(p, 16 + 4 * i, truth[L.TRUTH_RATE + i], cell, cf)
    at = _put_frame(out, at, p, _ATT_SIZE, (seq + 2) & 0xFF, sysid, compid, _ATT_ID, _ATT_CRC)
    # LOCAL_POSITION_NED "<I6f": time_boot_ms, position, velocity.
    p[:] = 0
    _put_u32(p, 0, ms)
    for i in range(3):
        _put_f32(p, 4 + 4 * i, truth[L.TRUTH_POS + i], cell, cf)
        _put_f32(p, 16 + 4 * i, truth[L.TRUTH_VEL + i], cell, cf)
    at = _put_frame(out, at, p, _LPOS_SIZE, (seq + 3) & 0xFF, sysid, compid, _LPOS_ID, _LPOS_CRC)
    frames = 4
    if present & PRESENT_GPS:
        at = _frame_gps(out, at, p, (seq + frames) & 0xFF, sysid, compid, time_usec, gps)
        frames += 1
    if present & PRESENT_BATT:
        at = _frame_battery(out, at, p, (seq + frames) & 0xFF, sysid, compid, batt)
        frames += 1
    ids[0] = (seq + frames) & 0xFF
    return at


@njit(cache=True, error_model="numpy")
def _frame_gps(out, at, p, seq, sysid, compid, time_usec, gps):
    # HIL_GPS "<QiiiHHHhhhHBBBH": time_usec, lat, lon (1e7 deg), alt (mm), eph, epv (cm), vel (cm/s),
    # vn, ve, vd (cm/s), cog (cdeg), fix_type, satellites_visible, id, yaw (0: not available).
    p[:] = 0
    _put_u64(p, 0, time_usec)
    _put_u32(p, 8, _to_int(gps[L.GPS_LAT] * 1e7, -900000000, 900000000, 0))
    _put_u32(p, 12, _to_int(gps[L.GPS_LON] * 1e7, -1800000000, 1800000000, 0))
    _put_u32(p, 16, _to_int(gps[L.GPS_ALT] * 1000.0, -2147483648, 2147483647, 0))
    _put_u16(p, 20, _to_int(gps[L.GPS_EPH] * 100.0, 0, UINT16_UNKNOWN, UINT16_UNKNOWN))
    _put_u16(p, 22, _to_int(gps[L.GPS_EPV] * 100.0, 0, UINT16_UNKNOWN, UINT16_UNKNOWN))
    _put_u16(p, 24, _to_int(gps[L.GPS_SPEED] * 100.0, 0, UINT16_UNKNOWN - 1, UINT16_UNKNOWN))
    for i in range(3):
        _put_u16(p, 26 + 2 * i, _to_int(gps[L.GPS_VEL_NED + i] * 100.0, -32768, 32767, 0))
    _put_u16(p, 32, _to_int(gps[L.GPS_COG] * 100.0, 0, 35999, UINT16_UNKNOWN))
    p[34] = _to_int(gps[L.GPS_FIX], 0, 255, 0)
    p[35] = _to_int(gps[L.GPS_SATS], 0, 254, 255)  # 255: unknown
    return _put_frame(out, at, p, _GPS_SIZE, seq, sysid, compid, _GPS_ID, _GPS_CRC)


@njit(cache=True, error_model="numpy")
def _frame_battery(out, at, p, seq, sysid, compid, batt):
    """BATTERY_STATUS of the BATT vector at out[at:] (the link's units: module docstring); returns the end."""
    # "<iih10HhBBBbiB4HBI": current_consumed (uAh here), energy_consumed (hJ), temperature (cdegC),
    # voltages (mV a cell, UINT16_MAX unused), current_battery (cA), id, battery_function, type,
    # battery_remaining (%), time_remaining (remaining fraction x 1e9 here), charge_state,
    # voltages_ext (cells 11-14, 0 unused), mode, fault_bitmask.
    p[:] = 0
    _put_u32(p, 0, _to_int(batt[L.BATT_CONSUMED] * 1000.0, -2147483648, 2147483647, 0))
    _put_u32(p, 4, _to_int(batt[L.BATT_ENERGY] / 100.0, -2147483648, 2147483647, 0))
    _put_u16(p, 8, _to_int(batt[L.BATT_TEMP] * 100.0, -32767, 32767, 32767))  # INT16_MAX: unknown
    cells = _to_int(batt[L.BATT_CELLS], 1, BATT_CELLS_MAX, 1)
    cell_mv = _to_int(batt[L.BATT_VOLTAGE] / cells * 1000.0, 0, 65534, 0)
    for i in range(10):
        _put_u16(p, 10 + 2 * i, cell_mv if i < cells else UINT16_UNKNOWN)
    for i in range(4):
        _put_u16(p, 41 + 2 * i, cell_mv if 10 + i < cells else 0)
    _put_u16(p, 30, _to_int(batt[L.BATT_CURRENT] * 100.0, -1, 32767, -1))  # -1: unknown
    p[32] = 0  # id
    p[33] = _BATT_FUNCTION_ALL
    p[34] = _BATT_TYPE_LIPO
    p[35] = _to_int(batt[L.BATT_REMAINING] * 100.0, 0, 100, 255) & 0xFF  # int8; -1 (0xFF): unknown
    _put_u32(p, 36, _to_int(batt[L.BATT_REMAINING] * BATT_REMAINING_SCALE, 0, 1000000000, 0))
    p[40] = _BATT_CHARGE_UNDEFINED
    return _put_frame(out, at, p, _BATT_SIZE, seq, sysid, compid, _BATT_ID, _BATT_CRC)


class LinkEncoder:
    """Frames the SITL's messages with its identity (sysid N+1, compid 25) and one sequence counter."""

    def __init__(self, system_id: int, component_id: int = SITL_COMPONENT_ID, home: GeoOrigin | None = None):
        """``home``: the origin of the NED truth, for HIL_STATE_QUATERNION's lat/lon/alt (default: DEFAULT_HOME)."""
        if not (1 <= system_id <= 255 and 0 <= component_id <= 255):
            raise ValueError(
                f"MAVLink system id must be 1..255 and component id 0..255, got {system_id}, {component_id}"
            )
        self.system_id = system_id
        self.component_id = component_id
        self.home = home if home is not None else DEFAULT_HOME
        self._ids = np.array([0, system_id, component_id], np.int64)  # (next seq, sysid, compid) for the kernel
        self._geo = geodetic_constants(self.home)
        # The period's frames, then the largest payload (65 bytes) staged after them.
        self._out = np.zeros(PERIOD_MAX_LEN + 72, np.uint8)
        self._out_view = memoryview(self._out)
        self._cell = np.zeros(1, np.uint32)  # a float32's bits on their way to the payload
        self._no_gps = np.zeros(L.GPS_SIZE)
        self._no_batt = np.zeros(L.BATT_SIZE)

    @property
    def kernel_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(output buffer, float32 cell, (seq, sysid, compid)): ``_frame_period``'s arrays, fixed for the
        encoder's life, for a caller that frames the period inside its own compiled call; ``view(n)``
        is then the datagram."""
        return self._out, self._cell, self._ids

    def view(self, n: int) -> memoryview:
        """The first n bytes of the output buffer (the datagram ``_frame_period`` framed there), not copied."""
        return self._out_view[:n]

    @property
    def seq(self) -> int:
        """The sequence number of the next frame (one counter for all the SITL's messages)."""
        return int(self._ids[0])

    @seq.setter
    def seq(self, value: int) -> None:
        self._ids[0] = value & 0xFF

    def _next(self) -> int:
        s = self.seq
        self.seq = s + 1
        return s

    def period(self, time_usec: int, truth: np.ndarray, sensors: np.ndarray, gps: np.ndarray | None = None,
               battery: np.ndarray | None = None) -> bytes:
        """The per-period datagram: HIL_SENSOR, HIL_STATE_QUATERNION, ATTITUDE, LOCAL_POSITION_NED[, HIL_GPS]
        [, BATTERY_STATUS].

        truth, sensors, gps and battery are float64 arrays in the TRUTH, SENSOR, GPS and BATT layouts
        (quadcore.wire.sim_layout); gps None = no receiver output this period (no HIL_GPS), battery
        None = no power-module report this period (no BATTERY_STATUS).
        """
        return bytes(self.period_view(time_usec, truth, sensors, gps, battery))

    def period_view(self, time_usec: int, truth: np.ndarray, sensors: np.ndarray, gps: np.ndarray | None = None,
                    battery: np.ndarray | None = None) -> memoryview:
        """``period`` without the copy: a view of the encoder's buffer, valid until the next call.

        For a sender that sends it (and re-sends it) before the next period: no bytes object a period.
        """
        present = 0
        if gps is None:
            gps = self._no_gps
        else:
            present = PRESENT_GPS
        if battery is None:
            battery = self._no_batt
        else:
            present |= PRESENT_BATT
        n = _frame_period(self._out, self._cell, self._ids, time_usec, truth, sensors, gps, battery, present, self._geo)
        if n < 0:
            if n == -1:
                raise ValueError(f"time_usec must be >= 0, got {time_usec}")
            raise ValueError(f"truth, sensors, gps and battery must have {L.TRUTH_SIZE}, {L.SENSOR_SIZE}, "
                             f"{L.GPS_SIZE} and {L.BATT_SIZE} values, got {truth.shape}, {sensors.shape}, "
                             f"{gps.shape} and {battery.shape}")  # fmt: skip
        return self._out_view[:n]

    def heartbeat_origin(self, time_usec: int, origin: GeoOrigin) -> bytes:
        """HEARTBEAT (generic type, no autopilot, active) and GPS_GLOBAL_ORIGIN = the home position."""
        hb = _HEARTBEAT.frame(
            self._next(), self.system_id, self.component_id,
            0, mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_INVALID, 0, mavlink.MAV_STATE_ACTIVE, 3,
        )  # fmt: skip
        org = _ORIGIN.frame(
            self._next(), self.system_id, self.component_id,
            round(origin.lat * 1e7), round(origin.lon * 1e7), round(origin.alt * 1000.0), time_usec,
        )  # fmt: skip
        return hb + org

    def param_value(self, name: str, value: float, count: int, index: int) -> bytes:
        """PARAM_VALUE of a REAL32 parameter."""
        pid = name.encode("ascii")[:PARAM_ID_LEN]
        return _PARAM_VALUE.frame(
            self._next(), self.system_id, self.component_id,
            float(value), count, index, pid, mavlink.MAV_PARAM_TYPE_REAL32,
        )  # fmt: skip

    def command_ack(self, command: int, result: int, target_system: int, target_component: int) -> bytes:
        """COMMAND_ACK of ``command`` (MAV_RESULT ``result``) to the sender of its COMMAND_LONG."""
        return _COMMAND_ACK.frame(self._next(), self.system_id, self.component_id,
                                  command, result, 0, 0, target_system, target_component)  # fmt: skip


# ---------------------------------------------------------------- the SITL's end: what the autopilot sends


class ActuatorControls(NamedTuple):
    """HIL_ACTUATOR_CONTROLS: the autopilot's answer to the state stamped time_usec."""

    time_usec: int
    """time_usec of the HIL_SENSOR it answers."""
    controls: tuple[float, float, float, float]
    """Rotor 1..4 speed commands w_i / w_max (0..1 when valid; not checked here)."""
    mode: int
    """MAV_MODE_FLAG bits (128 = armed)."""
    flags: int
    """HIL_ACTUATOR_CONTROLS_FLAGS (1 = lockstep)."""


@dataclass(frozen=True)
class ParamSet:
    """PARAM_SET (the value as sent; a REAL32 is expected)."""

    target_system: int
    target_component: int
    name: str
    value: float
    param_type: int


@dataclass(frozen=True)
class ParamRequestRead:
    """PARAM_REQUEST_READ: by index when index >= 0, else by name."""

    target_system: int
    target_component: int
    name: str
    index: int


@dataclass(frozen=True)
class ParamRequestList:
    """PARAM_REQUEST_LIST."""

    target_system: int
    target_component: int


@dataclass(frozen=True)
class CommandLong:
    """COMMAND_LONG (MAV_CMD_INJECT_FAILURE is the one the SITL carries out)."""

    source_system: int
    """Sender's system id (the COMMAND_ACK goes back to it)."""
    source_component: int
    """Sender's component id."""
    target_system: int
    target_component: int
    command: int
    confirmation: int
    params: tuple[float, float, float, float, float, float, float]
    """param1..param7 as sent."""


Incoming = Union[ActuatorControls, ParamSet, ParamRequestRead, ParamRequestList, CommandLong]

_HIL = mavlink.MAVLink_hil_actuator_controls_message
_new_tuple = tuple.__new__
_HIL_ID_LO, _HIL_CRC, _HIL_PAYLOAD = _HIL.id, _HIL.crc_extra, _HIL.unpacker.size
if _HIL.id > 255 or _HIL.unpacker.format.lstrip("<") != "QQ16fB":  # _hil_frame reads this layout
    raise ImportError(f"HIL_ACTUATOR_CONTROLS is id {_HIL.id}, {_HIL.unpacker.format}: _hil_frame expects 93, <QQ16fB")


RX_SIZE = 65536
"""Bytes of LinkDecoder's receive buffer: more than any UDP datagram carries (65507)."""
_HIL_SCRATCH = 96
"""Bytes after the receive buffer where the fast path restores a truncated HIL_ACTUATOR_CONTROLS payload."""


@njit(cache=True, error_model="numpy")
def _hil_frame(buf, n):
    """The datagram buf[:n] if it is exactly one unsigned MAVLink 2 HIL_ACTUATOR_CONTROLS frame.

    Returns (status, time_usec, flags, control 1..4, mode): status 1 = that frame with a good CRC,
    -1 = that frame with a bad CRC, 0 = anything else (for the general parser; the other values
    are then 0). The payload "<QQ16fB" (time_usec, flags, controls, mode) is read after its
    truncated trailing zeros are restored in buf[RX_SIZE:]; float32 widens exactly to float64, as
    struct's "f".
    """
    if not (n >= 12 and buf[0] == 253 and buf[2] == 0 and np.int64(buf[1]) + 12 == n and buf[7] == _HIL_ID_LO
            and buf[8] == 0 and buf[9] == 0):  # fmt: skip
        return 0, np.uint64(0), np.uint64(0), 0.0, 0.0, 0.0, 0.0, 0
    crc = 0xFFFF  # over everything after the magic byte, then the message's CRC extra
    for i in range(1, n - 2):
        crc = x25_accumulate(crc, buf[i])
    crc = x25_accumulate(crc, _HIL_CRC)
    if crc != np.int64(buf[n - 2]) | (np.int64(buf[n - 1]) << 8):
        return -1, np.uint64(0), np.uint64(0), 0.0, 0.0, 0.0, 0.0, 0
    p = buf[RX_SIZE : RX_SIZE + _HIL_SCRATCH]
    k = min(n - 12, _HIL_PAYLOAD)
    p[:] = 0
    p[:k] = buf[10 : 10 + k]
    t = np.uint64(_get_u32(p, 0)) | (np.uint64(_get_u32(p, 4)) << np.uint64(32))
    flags = np.uint64(_get_u32(p, 8)) | (np.uint64(_get_u32(p, 12)) << np.uint64(32))
    c = p[16:32].view(np.float32)
    return 1, t, flags, np.float64(c[0]), np.float64(c[1]), np.float64(c[2]), np.float64(c[3]), np.int64(p[80])


def param_name(raw) -> str:
    """A MAVLink param_id (bytes or str, NUL-padded) as text."""
    if isinstance(raw, str):
        raw = raw.encode("latin-1", errors="replace")
    return bytes(raw).split(b"\x00", 1)[0].decode("ascii", errors="replace")


class LinkDecoder:
    """Decodes the autopilot's datagrams; counts what it drops instead of raising.

    Each datagram is parsed on its own (UDP keeps message boundaries), so a
    truncated or corrupt datagram cannot desynchronise the next one.
    """

    def __init__(self) -> None:
        self.malformed = 0
        """Datagrams, or parts of them, dropped as not valid MAVLink (bad prefix, CRC, length, truncated)."""
        self.ignored = 0
        """Valid messages the SITL has no use for (HEARTBEAT, other ids, ...)."""
        self.buffer = np.zeros(RX_SIZE + _HIL_SCRATCH, np.uint8)
        """The array under ``rx`` and the fast path's scratch after it, as ``_hil_frame`` reads it
        (a compiled caller may check the period's frame in place: ``sitl.period.rotor_commands``)."""
        self.rx = memoryview(self.buffer)[:RX_SIZE]
        """Receive a datagram into this (``socket.recvfrom_into``), then ``decode_received`` its length."""
        _hil_frame(self.buffer, 0)  # load the compiled check now, not on the first datagram

    def decode(self, data: bytes) -> list[Incoming]:
        """The messages of one datagram that the SITL acts on, in order."""
        n = len(data)
        if n > RX_SIZE:  # not from a UDP socket; no fast path
            return self._decode_general(bytes(data))
        self.rx[:n] = data
        return self.decode_received(n)

    def decode_received(self, n: int) -> list[Incoming]:
        """``decode`` of the n bytes received into ``rx``."""
        # Fast path, the datagram of every period: one unsigned MAVLink 2 HIL_ACTUATOR_CONTROLS frame,
        # checked and read in one compiled call.
        status, t, flags, c1, c2, c3, c4, mode = _hil_frame(self.buffer, n)
        if status > 0:
            # tuple.__new__: the NamedTuple without its Python-level __new__ (a third of this path's time).
            return [_new_tuple(ActuatorControls, (t, (c1, c2, c3, c4), mode, flags))]
        if status < 0:
            self.malformed += 1
            return []
        return self._decode_general(self.buffer[:n].tobytes())

    def _decode_general(self, data: bytes) -> list[Incoming]:
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True  # bad bytes come back as MAVLink_bad_data instead of an exception
        out: list[Incoming] = []
        try:
            msgs = parser.parse_buffer(data) or []
        except Exception:  # noqa: BLE001 - any parser failure on foreign bytes is a malformed datagram
            self.malformed += 1
            return out
        for m in msgs:
            kind = m.get_type()
            try:
                if kind == "BAD_DATA":
                    self.malformed += 1
                elif kind == "HIL_ACTUATOR_CONTROLS":
                    out.append(ActuatorControls(int(m.time_usec), tuple(m.controls[0:4]), int(m.mode), int(m.flags)))
                elif kind == "PARAM_SET":
                    out.append(ParamSet(m.target_system, m.target_component, param_name(m.param_id),
                                        float(m.param_value), m.param_type))  # fmt: skip
                elif kind == "PARAM_REQUEST_READ":
                    out.append(ParamRequestRead(m.target_system, m.target_component, param_name(m.param_id),
                                                int(m.param_index)))  # fmt: skip
                elif kind == "PARAM_REQUEST_LIST":
                    out.append(ParamRequestList(m.target_system, m.target_component))
                elif kind == "COMMAND_LONG":
                    out.append(CommandLong(m.get_srcSystem(), m.get_srcComponent(), m.target_system,
                                           m.target_component, int(m.command), int(m.confirmation),
                                           (float(m.param1), float(m.param2), float(m.param3), float(m.param4),
                                            float(m.param5), float(m.param6), float(m.param7))))  # fmt: skip
                else:
                    self.ignored += 1
            except Exception:  # noqa: BLE001 - a message whose fields cannot be read is dropped
                self.malformed += 1
        if parser.buf_len() > 0:  # a frame cut short at the end of the datagram
            self.malformed += 1
        return out


# ---------------------------------------------------------------- the autopilot's end: parsing


@njit(cache=True, error_model="numpy")
def _check_frame(buf, at, n):
    """(end, msgid, payload length) of an unsigned MAVLink 2 frame with a good CRC at buf[at:], else end -1.

    ``n`` is the datagram's length. CRC extra looked up by the caller: here only the ids the
    per-period datagram holds are known; any other id is returned with end -2 (not checked).
    """
    if n - at < 12 or buf[at] != 0xFD or buf[at + 2] != 0:  # magic; incompat flags 0 = unsigned
        return -1, -1, 0
    plen = np.int64(buf[at + 1])
    end = at + 12 + plen
    if end > n:
        return -1, -1, 0
    msgid = np.int64(buf[at + 7]) | (np.int64(buf[at + 8]) << 8) | (np.int64(buf[at + 9]) << 16)
    if msgid == _SENS_ID:
        extra = _SENS_CRC
    elif msgid == _HSQ_ID:
        extra = _HSQ_CRC
    elif msgid == _ATT_ID:
        extra = _ATT_CRC
    elif msgid == _LPOS_ID:
        extra = _LPOS_CRC
    elif msgid == _GPS_ID:
        extra = _GPS_CRC
    elif msgid == _BATT_ID:
        extra = _BATT_CRC
    else:
        return -2, msgid, plen
    crc = 0xFFFF  # over everything after the magic byte, then the message's CRC extra
    for i in range(at + 1, end - 2):
        crc = x25_accumulate(crc, buf[i])
    crc = x25_accumulate(crc, extra)
    if crc != np.int64(buf[end - 2]) | (np.int64(buf[end - 1]) << 8):
        return -1, msgid, plen
    return end, msgid, plen


@njit(cache=True, error_model="numpy")
def _payload(buf, at, plen, size, p):
    """The payload of the frame at buf[at:] into p[:size], MAVLink 2's truncated trailing zeros restored."""
    k = min(plen, size)
    for i in range(k):  # a loop, not a slice: buf may be a bytes object (no array made per datagram)
        p[i] = buf[at + 10 + i]
    p[k:size] = 0


@njit(cache=True, error_model="numpy")
def _decode_fields(ps, ph, pa, pl, pg, has_gps, g, sensors, truth, gps, cell):
    """The SENSOR, TRUTH (and GPS) vectors of the payloads of HIL_SENSOR, HIL_STATE_QUATERNION,
    ATTITUDE, LOCAL_POSITION_NED (and HIL_GPS); returns HIL_SENSOR.time_usec."""
    cf = cell.view(np.float32)
    t_us = np.int64(0)
    for i in range(8):
        t_us |= np.int64(ps[i]) << (8 * i)  # a uint64 on the wire; the SITL's times stay below 2^63
    for i in range(9):
        sensors[L.SENSOR_ACC + i] = _get_f32(ps, 8 + 4 * i, cell, cf)
    sensors[L.SENSOR_PRESS] = _get_f32(ps, 44, cell, cf)
    sensors[L.SENSOR_PALT] = _get_f32(ps, 52, cell, cf)
    sensors[L.SENSOR_TEMP] = _get_f32(ps, 56, cell, cf)
    sensors[L.SENSOR_FIELDS] = np.float64(_get_u32(ps, 60))
    for i in range(4):
        truth[L.TRUTH_Q + i] = _get_f32(ph, 8 + 4 * i, cell, cf)
    for i in range(3):
        truth[L.TRUTH_SF + i] = np.float64(_get_i16(ph, 58 + 2 * i)) * MG
        truth[L.TRUTH_EULER + i] = _get_f32(pa, 4 + 4 * i, cell, cf)
        truth[L.TRUTH_RATE + i] = _get_f32(pa, 16 + 4 * i, cell, cf)
        truth[L.TRUTH_POS + i] = _get_f32(pl, 4 + 4 * i, cell, cf)
        truth[L.TRUTH_VEL + i] = _get_f32(pl, 16 + 4 * i, cell, cf)
    # Kinematic acceleration NED = R f + g e_down, R from (roll, pitch, yaw) (ZYX, FRD -> NED).
    cr, sr = math.cos(truth[L.TRUTH_EULER]), math.sin(truth[L.TRUTH_EULER])
    cp, sp = math.cos(truth[L.TRUTH_EULER + 1]), math.sin(truth[L.TRUTH_EULER + 1])
    cy, sy = math.cos(truth[L.TRUTH_EULER + 2]), math.sin(truth[L.TRUTH_EULER + 2])
    fx, fy, fz = truth[L.TRUTH_SF], truth[L.TRUTH_SF + 1], truth[L.TRUTH_SF + 2]
    truth[L.TRUTH_ACC] = cp * cy * fx + (sr * sp * cy - cr * sy) * fy + (cr * sp * cy + sr * sy) * fz
    truth[L.TRUTH_ACC + 1] = cp * sy * fx + (sr * sp * sy + cr * cy) * fy + (cr * sp * sy - sr * cy) * fz
    truth[L.TRUTH_ACC + 2] = -sp * fx + sr * cp * fy + cr * cp * fz + g
    if has_gps:
        gps[L.GPS_LAT] = np.float64(_get_i32(pg, 8)) * 1e-7
        gps[L.GPS_LON] = np.float64(_get_i32(pg, 12)) * 1e-7
        gps[L.GPS_ALT] = np.float64(_get_i32(pg, 16)) * 1e-3
        eph, epv, vel, cog = _get_u16(pg, 20), _get_u16(pg, 22), _get_u16(pg, 24), _get_u16(pg, 32)
        gps[L.GPS_EPH] = math.inf if eph == UINT16_UNKNOWN else eph * 0.01
        gps[L.GPS_EPV] = math.inf if epv == UINT16_UNKNOWN else epv * 0.01
        gps[L.GPS_SPEED] = math.nan if vel == UINT16_UNKNOWN else vel * 0.01
        for i in range(3):
            gps[L.GPS_VEL_NED + i] = np.float64(_get_i16(pg, 26 + 2 * i)) * 0.01
        gps[L.GPS_COG] = math.nan if cog == UINT16_UNKNOWN else cog * 0.01
        gps[L.GPS_FIX] = np.float64(pg[34])
        gps[L.GPS_SATS] = np.float64(pg[35])
    return t_us


@njit(cache=True, error_model="numpy")
def _decode_battery(pb, batt):
    """The BATT vector of a BATTERY_STATUS payload in the link's units (module docstring)."""
    cells = 0
    cell_mv = 0
    for i in range(10):
        v = _get_u16(pb, 10 + 2 * i)
        if v != UINT16_UNKNOWN:
            cells += 1
            cell_mv += v
    for i in range(4):
        v = _get_u16(pb, 41 + 2 * i)
        if v != 0 and v != UINT16_UNKNOWN:
            cells += 1
            cell_mv += v
    batt[L.BATT_VOLTAGE] = cell_mv * 1e-3
    batt[L.BATT_CELLS] = np.float64(cells)
    cur = _get_i16(pb, 30)
    batt[L.BATT_CURRENT] = math.nan if cur == -1 else cur * 0.01
    batt[L.BATT_CONSUMED] = np.float64(_get_i32(pb, 0)) * 1e-3
    batt[L.BATT_ENERGY] = np.float64(_get_i32(pb, 4)) * 100.0
    temp = _get_i16(pb, 8)
    batt[L.BATT_TEMP] = math.nan if temp == 32767 else temp * 0.01
    batt[L.BATT_REMAINING] = np.float64(_get_i32(pb, 36)) / BATT_REMAINING_SCALE


# The decoder's float64 workspace: the four vectors of a period side by side, then g (m/s^2). One array
# is one argument of the compiled call (each costs ~0.1 us of dispatch) and the SimFrame's vectors are
# views of it made once.
V_SENSORS = 0
V_TRUTH = V_SENSORS + L.SENSOR_SIZE
V_GPS = V_TRUTH + L.TRUTH_SIZE
V_BATT = V_GPS + L.GPS_SIZE
V_G = V_BATT + L.BATT_SIZE
V_SIZE = V_G + 1
PART_GPS = 1
"""Bit of _decode_period's parts: the datagram carried a HIL_GPS."""
PART_BATT = 2
"""Bit of _decode_period's parts: the datagram carried a BATTERY_STATUS."""


@njit(cache=True, error_model="numpy")
def _decode_period(buf, vals, p, cell):
    """(time_usec, parts) if buf is exactly this codec's per-period datagram, filling vals (V_* layout).

    That is HIL_SENSOR, HIL_STATE_QUATERNION, ATTITUDE, LOCAL_POSITION_NED, optionally HIL_GPS and
    optionally BATTERY_STATUS, in that order, each unsigned with a good CRC, and nothing else; parts
    has PART_GPS and PART_BATT for the optional ones (their vectors are written only then).
    Otherwise (0, -1) and the caller walks the datagram frame by frame (which counts what is
    malformed). buf: the datagram (bytes or uint8 array); p (uint8[6, 72]) and cell (uint32[1]) are
    scratch space for the payloads.
    """
    n = len(buf)
    ids = (_SENS_ID, _HSQ_ID, _ATT_ID, _LPOS_ID)
    sizes = (_SENS_SIZE, _HSQ_SIZE, _ATT_SIZE, _LPOS_SIZE)
    at = 0
    for k in range(4):
        end, msgid, plen = _check_frame(buf, at, n)
        if end < 0 or msgid != ids[k]:
            return np.int64(0), -1
        _payload(buf, at, plen, sizes[k], p[k])
        at = end
    has_gps = False
    has_batt = False
    if at < n:
        end, msgid, plen = _check_frame(buf, at, n)
        if end < 0 or msgid != _GPS_ID and msgid != _BATT_ID:
            return np.int64(0), -1
        if msgid == _GPS_ID:
            _payload(buf, at, plen, _GPS_SIZE, p[4])
            has_gps = True
            at = end
            if at < n:
                end, msgid, plen = _check_frame(buf, at, n)
                if end < 0 or msgid != _BATT_ID:
                    return np.int64(0), -1
        if at < n:
            if end != n:
                return np.int64(0), -1
            _payload(buf, at, plen, _BATT_SIZE, p[5])
            has_batt = True
    t_us = _decode_fields(p[0], p[1], p[2], p[3], p[4], has_gps, vals[V_G], vals[V_SENSORS:V_TRUTH],
                          vals[V_TRUTH:V_GPS], vals[V_GPS:V_BATT], cell)  # fmt: skip
    if has_batt:
        _decode_battery(p[5], vals[V_BATT:V_G])
    return t_us, (PART_GPS if has_gps else 0) | (PART_BATT if has_batt else 0)


_PERIOD_IDS = {_SENS_ID: 0, _HSQ_ID: 1, _ATT_ID: 2, _LPOS_ID: 3, _GPS_ID: 4, _BATT_ID: 5}
_PERIOD_SIZES = (_SENS_SIZE, _HSQ_SIZE, _ATT_SIZE, _LPOS_SIZE, _GPS_SIZE, _BATT_SIZE)


class PeriodDecoder:
    """The autopilot's end: one SITL datagram -> its SimFrame (if it carries one) and its other messages.

    The per-period datagram is checked and decoded in one compiled call (~2 us); any other datagram
    is walked frame by frame: the per-period messages in any order through the same compiled field
    decoder (so both paths give the same bits), every other valid frame through pymavlink's decoder.
    Every CRC is checked; what is not a well-formed frame is dropped and counted in ``malformed``.
    """

    def __init__(self, g: float = 9.81) -> None:
        """``g`` (m/s^2): the gravity TRUTH_ACC adds to R f."""
        self.malformed = 0
        """Frames or datagram parts dropped (bad prefix, CRC, length; a period missing one of its parts)."""
        self.other = 0
        """Valid frames of other messages (HEARTBEAT, GPS_GLOBAL_ORIGIN, PARAM_VALUE, COMMAND_ACK, ...)."""
        self._mav = mavlink.MAVLink(None)
        self._mav.robust_parsing = True
        self._p = np.zeros((6, 72), np.uint8)
        self._cell = np.zeros(1, np.uint32)
        # Every period is decoded into these (V_* layout): a SimFrame's vectors are valid until the next
        # decode, which is all the autopilot needs (one frame per control step; what it keeps, it copies),
        # and no array is made per step. A GPS or battery vector is written only by a period carrying one.
        self._vals = np.zeros(V_SIZE)
        vals = self._vals
        self._sensors, self._truth = vals[V_SENSORS:V_TRUTH], vals[V_TRUTH:V_GPS]
        self._gps, self._batt = vals[V_GPS:V_BATT], vals[V_BATT:V_G]
        self.g = g
        # Compile (or load from Numba's cache) now, not on the first state.
        _decode_period(b"", vals, self._p, self._cell)
        _decode_battery(self._p[5], np.empty(L.BATT_SIZE))
        self._check(np.zeros(1, np.uint8), 0)

    @property
    def g(self) -> float:
        """Gravity (m/s^2) TRUTH_ACC adds to R f."""
        return float(self._vals[V_G])

    @g.setter
    def g(self, value: float) -> None:
        self._vals[V_G] = float(value)

    def decode(self, data: bytes) -> tuple[SimFrame | None, list]:
        """(the period's SimFrame or None, the other messages as pymavlink objects, in order).

        The SimFrame's vectors are the decoder's own arrays: the next decode overwrites them.
        """
        t_us, parts = _decode_period(data, self._vals, self._p, self._cell)
        if parts == 0:  # the usual period: no GPS, no battery report
            # tuple.__new__: the NamedTuple without its Python-level __new__ (every field is given).
            return _new_tuple(SimFrame, (t_us, self._sensors, None, self._truth, None)), []
        if parts > 0:
            return _new_tuple(SimFrame, (t_us, self._sensors, self._gps if parts & PART_GPS else None, self._truth,
                                         self._batt if parts & PART_BATT else None)), []  # fmt: skip
        return self._walk(data, self._sensors, self._truth, self._gps, self._batt)

    @staticmethod
    def _check(buf: np.ndarray, at: int) -> tuple[int, int, int]:
        return _check_frame(buf, at, buf.size)

    def _walk(self, data: bytes, sensors, truth, gps, batt=None) -> tuple[SimFrame | None, list]:
        buf = np.frombuffer(data, np.uint8)
        n = len(data)
        pos = 0
        seen = [False] * 6
        others = []
        while pos < n:
            if data[pos] != 0xFD or n - pos < 12:
                self.malformed += 1  # MAVLink 1, garbage or a cut frame: the rest is unusable
                break
            plen = data[pos + 1]
            end = pos + 12 + plen + (13 if data[pos + 2] & 0x01 else 0)  # a signed frame carries 13 more bytes
            if end > n:
                self.malformed += 1
                break
            checked, msgid, _ = _check_frame(buf, pos, n)
            k = _PERIOD_IDS.get(msgid, -1) if data[pos + 2] == 0 else -1
            if k >= 0:
                if checked < 0:
                    self.malformed += 1
                else:
                    _payload(buf, pos, plen, _PERIOD_SIZES[k], self._p[k])
                    seen[k] = True
            else:
                try:
                    msg = self._mav.decode(bytearray(data[pos:end]))
                except Exception:  # noqa: BLE001 - pymavlink raises MAVError and struct errors on bad frames
                    self.malformed += 1
                else:
                    self.other += 1
                    others.append(msg)
            pos = end
        if not any(seen):
            return None, others
        if not all(seen[:4]):
            self.malformed += 1  # a period must carry all four of its parts
            return None, others
        t_us = _decode_fields(self._p[0], self._p[1], self._p[2], self._p[3], self._p[4], seen[4],
                              self._vals[V_G], sensors, truth, gps, self._cell)  # fmt: skip
        if seen[5]:
            batt = np.empty(L.BATT_SIZE) if batt is None else batt
            _decode_battery(self._p[5], batt)
        return SimFrame(int(t_us), sensors, gps if seen[4] else None, truth, batt if seen[5] else None), others


__all__ = [
    "ActuatorControls", "CommandLong", "Incoming", "LinkDecoder", "LinkEncoder", "ParamRequestList",
    "ParamRequestRead", "ParamSet", "PeriodDecoder", "SimFrame", "SITL_BASE_PORT", "SITL_COMPONENT_ID",
    "geodetic_constants", "param_name",
]  # fmt: skip
