"""MAVLink on the simulator link (interfaces A): the SITL's datagrams out, the autopilot's messages in.

Pure encoding and decoding, no sockets. Message definitions (payload layout,
CRC extra, ids) come from pymavlink's generated MAVLink 2 ``common`` dialect.
The per-period datagram is framed here directly from those definitions rather
than through ``MAVLink_message.pack``: the hot loop runs at 250 Hz and
pymavlink's generic path costs ~13 us for the three state messages (a new
header object, a Python zero-stripping loop and a CRC object per message),
``quadcore.wire.fastmav.Framer`` ~2 us, and the compiled ``_frame_state`` below (the
same bytes: payload, MAVLink 2 truncation, X.25 CRC) well under 1 us.
``tests/test_sitl_server.py`` checks that the bytes are identical to
pymavlink's. Likewise a datagram that is exactly one unsigned
HIL_ACTUATOR_CONTROLS frame is decoded on a fast path; anything else goes
through pymavlink's parser.

Field frames and units are MAVLink's (NED, FRD, SI); converting from the
model frame is the caller's job (``quadcore.frames``).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from typing import NamedTuple, Sequence, Union

import numpy as np
from numba import njit
from pymavlink.dialects.v20 import common as mavlink

from quadcore.wire.fastmav import Framer, crc16, x25_accumulate
from quadcore.frames import GeoOrigin
from quadcore.wire.ports import SITL_BASE_PORT, SITL_COMPONENT_ID  # noqa: F401 - re-exported for the two ends

IMU_FIELDS_UPDATED = 0x3F
"""HIGHRES_IMU.fields_updated: accelerometer and gyroscope x, y, z."""
PARAM_ID_LEN = 16

_IMU = Framer(mavlink.MAVLink_highres_imu_message)
_ATTITUDE = Framer(mavlink.MAVLink_attitude_message)
_LOCAL_POS = Framer(mavlink.MAVLink_local_position_ned_message)
_HEARTBEAT = Framer(mavlink.MAVLink_heartbeat_message)
_ORIGIN = Framer(mavlink.MAVLink_gps_global_origin_message)
_PARAM_VALUE = Framer(mavlink.MAVLink_param_value_message)

# ---------------------------------------------------------------- the state datagram, compiled

STATE_VALUES = 15
"""Floats LinkEncoder.state takes (see there)."""
_FLT_MAX = float(np.finfo(np.float32).max)
_IMU_CLS = mavlink.MAVLink_highres_imu_message
_ATT_CLS = mavlink.MAVLink_attitude_message
_POS_CLS = mavlink.MAVLink_local_position_ned_message
# _frame_state writes these wire layouts (pymavlink's ordered_fieldnames / struct formats) by hand.
_WIRE = {
    _IMU_CLS: ("<Q" + "f" * 13 + "HB", ["time_usec", "xacc", "yacc", "zacc", "xgyro", "ygyro", "zgyro", "xmag", "ymag",
                                       "zmag", "abs_pressure", "diff_pressure", "pressure_alt", "temperature",
                                       "fields_updated", "id"]),
    _ATT_CLS: ("<I" + "f" * 6, ["time_boot_ms", "roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed"]),
    _POS_CLS: ("<I" + "f" * 6, ["time_boot_ms", "x", "y", "z", "vx", "vy", "vz"]),
}  # fmt: skip
for _cls, (_fmt, _names) in _WIRE.items():
    if (_cls.unpacker.format, list(_cls.ordered_fieldnames)) != (_fmt, _names):
        raise ImportError(f"quadcore.wire.simlink frames {_cls.msgname} as {_fmt} {_names}; pymavlink now says "
                          f"{_cls.unpacker.format} {_cls.ordered_fieldnames}")  # fmt: skip
del _cls, _fmt, _names
_IMU_ID, _IMU_CRC_EXTRA, _IMU_SIZE = _IMU_CLS.id, _IMU_CLS.crc_extra, _IMU_CLS.unpacker.size
_ATT_ID, _ATT_CRC_EXTRA, _ATT_SIZE = _ATT_CLS.id, _ATT_CLS.crc_extra, _ATT_CLS.unpacker.size
_POS_ID, _POS_CRC_EXTRA, _POS_SIZE = _POS_CLS.id, _POS_CLS.crc_extra, _POS_CLS.unpacker.size
_STATE_MAX_LEN = 3 * 12 + _IMU_SIZE + _ATT_SIZE + _POS_SIZE  # three frames, untruncated
# The payloads are staged through typed views of one scratch buffer: native byte order must be MAVLink's.
_COMPILED_STATE = sys.byteorder == "little"


@njit(cache=True, error_model="numpy")
def _put_frame(out, at, payload, size, seq, sysid, compid, msgid, crc_extra):
    """payload[:size] framed as an unsigned MAVLink 2 message at out[at:]; returns the end offset."""
    n = size
    while n > 1 and payload[n - 1] == 0:  # MAVLink 2 drops trailing zeros, keeping at least one byte
        n -= 1
    out[at] = 0xFD
    out[at + 1] = n
    out[at + 2] = 0  # incompat flags: unsigned
    out[at + 3] = 0
    out[at + 4] = seq
    out[at + 5] = sysid
    out[at + 6] = compid
    out[at + 7] = msgid & 0xFF
    out[at + 8] = (msgid >> 8) & 0xFF
    out[at + 9] = msgid >> 16
    end = at + 10 + n
    out[at + 10 : end] = payload[:n]
    crc = 0xFFFF  # over everything after the magic byte, then the message's CRC extra
    for i in range(at + 1, end):
        crc = x25_accumulate(crc, out[i])
    crc = x25_accumulate(crc, crc_extra)
    out[end] = crc & 0xFF
    out[end + 1] = crc >> 8
    return end + 2


@njit(cache=True, error_model="numpy")
def _frame_state(out, scratch, seq, sysid, compid, time_usec, v):
    """LinkEncoder.state's three frames into out (seq, seq + 1, seq + 2); returns their length.

    Returns -1, writing nothing, when a field cannot be represented (a value beyond float32,
    not finite, a negative time): the caller then frames it with struct, which raises as before.
    """
    if time_usec < 0:
        return -1
    for i in range(STATE_VALUES):
        if not abs(v[i]) <= _FLT_MAX:
            return -1
    ms = (time_usec // 1000) & 0xFFFFFFFF
    u64, u32 = scratch.view(np.uint64), scratch.view(np.uint32)
    u16, f32 = scratch.view(np.uint16), scratch.view(np.float32)
    # HIGHRES_IMU: time_usec, specific force, rates, 7 unused floats, fields_updated, id.
    scratch[:] = 0
    u64[0] = time_usec
    for i in range(6):
        f32[2 + i] = v[i]  # float64 -> float32 rounds to nearest, as struct's "f"
    u16[30] = IMU_FIELDS_UPDATED
    at = _put_frame(out, 0, scratch, _IMU_SIZE, seq, sysid, compid, _IMU_ID, _IMU_CRC_EXTRA)
    # ATTITUDE: time_boot_ms, roll, pitch, yaw, then the body rates.
    u32[0] = ms
    for i in range(3):
        f32[1 + i] = v[6 + i]
        f32[4 + i] = v[3 + i]
    at = _put_frame(out, at, scratch, _ATT_SIZE, (seq + 1) & 0xFF, sysid, compid, _ATT_ID, _ATT_CRC_EXTRA)
    # LOCAL_POSITION_NED: time_boot_ms, position, velocity.
    u32[0] = ms
    for i in range(6):
        f32[1 + i] = v[9 + i]
    return _put_frame(out, at, scratch, _POS_SIZE, (seq + 2) & 0xFF, sysid, compid, _POS_ID, _POS_CRC_EXTRA)


class LinkEncoder:
    """Frames the SITL's messages with its identity (sysid N+1, compid 25) and one sequence counter."""

    def __init__(self, system_id: int, component_id: int = SITL_COMPONENT_ID):
        if not (1 <= system_id <= 255 and 0 <= component_id <= 255):
            raise ValueError(
                f"MAVLink system id must be 1..255 and component id 0..255, got {system_id}, {component_id}"
            )
        self.system_id = system_id
        self.component_id = component_id
        self.seq = 0
        self._out = np.zeros(_STATE_MAX_LEN, np.uint8)
        self._scratch = np.zeros(64, np.uint8)  # one payload; 64 bytes so every typed view fits whole

    def _next(self) -> int:
        s = self.seq
        self.seq = (s + 1) & 0xFF
        return s

    def state(self, time_usec: int, v: Sequence[float]) -> bytes:
        """The per-period datagram: HIGHRES_IMU, ATTITUDE, LOCAL_POSITION_NED (interfaces A).

        v holds 15 floats in MAVLink frames: specific force FRD (m/s^2), body rates FRD (rad/s),
        roll, pitch, yaw (rad), position NED (m), velocity NED (m/s); a float64 array is used as
        it is (no conversion).
        """
        if len(v) != STATE_VALUES:
            raise ValueError(f"the state datagram takes {STATE_VALUES} values, got {len(v)}")
        if _COMPILED_STATE:
            a = v if type(v) is np.ndarray and v.dtype == np.float64 else np.asarray(v, dtype=np.float64)
            n = _frame_state(self._out, self._scratch, self.seq, self.system_id, self.component_id, time_usec, a)
            if n > 0:
                self.seq = (self.seq + 3) & 0xFF
                return self._out[:n].tobytes()
        return self._state_struct(time_usec, v)

    def _state_struct(self, time_usec: int, v: Sequence[float]) -> bytes:
        """``state`` framed field by field with struct (the reference; raises on a value float32 cannot hold)."""
        ax, ay, az, p, q, r, roll, pitch, yaw, x, y, z, vx, vy, vz = v
        sysid, compid = self.system_id, self.component_id
        ms = (time_usec // 1000) & 0xFFFFFFFF
        return (
            _IMU.frame(self._next(), sysid, compid, time_usec, ax, ay, az, p, q, r,
                       0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, IMU_FIELDS_UPDATED, 0)
            + _ATTITUDE.frame(self._next(), sysid, compid, ms, roll, pitch, yaw, p, q, r)
            + _LOCAL_POS.frame(self._next(), sysid, compid, ms, x, y, z, vx, vy, vz)
        )  # fmt: skip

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


# What the autopilot sends that the SITL acts on.


class ActuatorControls(NamedTuple):
    """HIL_ACTUATOR_CONTROLS: the autopilot's answer to the state stamped time_usec."""

    time_usec: int
    """time_usec of the HIGHRES_IMU it answers."""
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


Incoming = Union[ActuatorControls, ParamSet, ParamRequestRead, ParamRequestList]

_HIL = mavlink.MAVLink_hil_actuator_controls_message
_HIL_ID_BYTES = _HIL.id.to_bytes(3, "little")
_HIL_UNPACK = _HIL.unpacker
_HIL_SIZE = _HIL.unpacker.size
_HIL_EXTRA = bytes((_HIL.crc_extra,))
_new_tuple = tuple.__new__


def _param_name(raw) -> str:
    if isinstance(raw, str):
        raw = raw.encode("latin-1", errors="replace")
    return raw.split(b"\x00", 1)[0].decode("ascii", errors="replace")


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

    def decode(self, data: bytes) -> list[Incoming]:
        """The messages of one datagram that the SITL acts on, in order."""
        n = len(data)
        # Fast path: one unsigned MAVLink 2 HIL_ACTUATOR_CONTROLS frame, the datagram of every period.
        # (magic, no incompat flags = unsigned, length consistent, message id 93).
        if n >= 12 and data[0] == 253 and data[2] == 0 and data[1] + 12 == n and data[7:10] == _HIL_ID_BYTES:
            # The CRC covers everything after the magic byte, then the message's CRC extra.
            if crc16(data[1 : n - 2] + _HIL_EXTRA) != data[n - 2] | (data[n - 1] << 8):
                self.malformed += 1
                return []
            if n - 12 >= _HIL_SIZE:
                t = _HIL_UNPACK.unpack_from(data, 10)
            else:  # MAVLink 2 truncated trailing zeros
                t = _HIL_UNPACK.unpack(data[10 : n - 2] + bytes(_HIL_SIZE - (n - 12)))
            # tuple.__new__: the NamedTuple without its Python-level __new__ (a third of this path's time).
            return [_new_tuple(ActuatorControls, (t[0], t[2:6], t[18], t[1]))]
        return self._decode_general(data)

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
                    out.append(ParamSet(m.target_system, m.target_component, _param_name(m.param_id),
                                        float(m.param_value), m.param_type))  # fmt: skip
                elif kind == "PARAM_REQUEST_READ":
                    out.append(ParamRequestRead(m.target_system, m.target_component, _param_name(m.param_id),
                                                int(m.param_index)))  # fmt: skip
                elif kind == "PARAM_REQUEST_LIST":
                    out.append(ParamRequestList(m.target_system, m.target_component))
                else:
                    self.ignored += 1
            except Exception:  # noqa: BLE001 - a message whose fields cannot be read is dropped
                self.malformed += 1
        if parser.buf_len() > 0:  # a frame cut short at the end of the datagram
            self.malformed += 1
        return out
