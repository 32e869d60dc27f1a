"""The autopilot's end of the simulator link (interfaces A): state in, rotor commands out.

One UDP socket, connected to the SITL at 127.0.0.1:(4560 + N), so only the
SITL's datagrams reach it. Per control period the SITL sends one datagram
(HIGHRES_IMU + ATTITUDE + LOCAL_POSITION_NED); ``read`` turns the newest one
into a ``flight.Estimate`` in the model frame and ``answer`` sends the
HIL_ACTUATOR_CONTROLS that lets the SITL advance (lockstep).

The per-period path is framed and parsed here directly from pymavlink's
message definitions (payload layout, CRC extra), not through pymavlink's
generic parser: ``MAVLink.parse_buffer`` costs ~21 us for the state datagram,
the direct path ~4 us, and the whole budget for both processes is ~100 us
per period. A datagram that is exactly the three unsigned state frames (every
period's) is checked and decoded in one compiled call, ``_decode_state``
(~1 us); any other datagram takes the frame-by-frame path. Every frame's CRC
is still checked; anything that is not a well-formed MAVLink 2 frame is
dropped and counted (``stats.malformed``). Frames other than the three state
messages go through pymavlink's decoder.

Also handled here: GPS_GLOBAL_ORIGIN (the home position), the relay of the
SIM_* parameters (PARAM_SET to the SITL, checked by its PARAM_VALUE answer and
re-sent if unanswered; all of them again whenever the SITL (re)appears), and
the link's health on the wall clock.
"""

from __future__ import annotations

import logging
import math
import socket
import sys
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np
from numba import njit
from pymavlink.dialects.v20 import common as mavlink

from autopilot.flight import Estimate
from quadcore.model.equations import rotation_matrix
from quadcore.wire.fastmav import CRC_EXTRA, IFLAG_SIGNED, MAGIC_V2, SIGNATURE_LEN, Framer, frame_ok, unpack_payload, x25_accumulate
from quadcore.frames import GeoOrigin, wrap_pi
from quadcore.wire.ports import SITL_COMPONENT_ID

log = logging.getLogger(__name__)

HEALTH_TIMEOUT_S = 1.0
"""Wall-clock seconds without a state after which the simulator link is unhealthy."""
RECONNECT_GAP_S = 1.0
"""A state after more than this many wall-clock seconds of silence is a (re)connection."""
HELLO_INTERVAL_S = 0.5
"""While no state arrives, a HEARTBEAT goes to the SITL this often (it waits for a first packet)."""
PARAM_RETRY_S = 0.5
"""A relayed SIM_* PARAM_SET not answered by PARAM_VALUE within this time is sent again."""
PARAM_MAX_TRIES = 5
"""Sends of one relayed PARAM_SET before giving up (with a warning)."""
ADOPTED_FROM_SITL = frozenset({"SIM_SPEEDUP"})
"""SIM_* parameters the SITL's command line decides for the run: on (re)connection they are read
from the SITL (PARAM_REQUEST_READ) instead of pushed to it, so ``quad-sitl --speedup 0`` is not
undone by the autopilot's stored value. A PARAM_SET from a ground station is still relayed."""

_IMU = mavlink.MAVLink_highres_imu_message
_ATT = mavlink.MAVLink_attitude_message
_LPOS = mavlink.MAVLink_local_position_ned_message
_HIL = mavlink.MAVLink_hil_actuator_controls_message
_HIL_FRAMER = Framer(_HIL)
# _decode_state reads these wire layouts (pymavlink's struct formats) through typed views of a scratch
# buffer, so it also needs MAVLink's (little-endian) byte order to be the machine's.
_STATE_WIRE = {_IMU: "<Q" + "f" * 13 + "HB", _ATT: "<I" + "f" * 6, _LPOS: "<I" + "f" * 6}
for _cls, _fmt in _STATE_WIRE.items():
    if _cls.unpacker.format != _fmt:
        raise ImportError(f"SimLink decodes {_cls.msgname} as {_fmt}; pymavlink now says {_cls.unpacker.format}")
del _cls, _fmt
_COMPILED_STATE = sys.byteorder == "little"
_new_tuple = tuple.__new__


@dataclass
class SimLinkStats:
    """Counters of the simulator link (for logs and the benchmark report)."""

    datagrams: int = 0
    """Datagrams received."""
    states: int = 0
    """New states handed to the flight controller."""
    duplicates: int = 0
    """Re-sent states already answered (answered again, not stepped again)."""
    malformed: int = 0
    """Datagrams or frames dropped as not valid MAVLink (prefix, length, CRC, missing state parts)."""
    other: int = 0
    """Valid frames of other messages (HEARTBEAT, PARAM_VALUE, ...)."""
    answers: int = 0
    """HIL_ACTUATOR_CONTROLS sent."""
    send_errors: int = 0
    """Datagrams the socket refused (SITL not running)."""
    reconnects: int = 0
    """Times the SITL (re)appeared after a silence (including the first time)."""
    param_sets: int = 0
    """SIM_* PARAM_SETs relayed (each try counted)."""


class SimLink:
    """Client of the SITL: decodes its states into estimates and answers them with rotor commands."""

    def __init__(
        self,
        sysid: int,
        port: int,
        *,
        host: str = "127.0.0.1",
        w_max: float = 1000.0,
        g: float = 9.81,
        sim_params: Callable[[], list[tuple[str, float]]] = list,
        on_origin: Callable[[GeoOrigin], None] | None = None,
        on_param_value: Callable[[str, float], None] | None = None,
        on_health: Callable[[bool], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        """Open the socket toward the SITL at (host, port) as vehicle ``sysid`` (compid 1).

        ``w_max`` (rad/s) normalises the rotor commands; ``g`` (m/s^2) turns the accelerometer's
        specific force into acceleration. ``sim_params()`` lists the SIM_* (name, value) pairs to
        send on (re)connection. ``on_origin`` receives GPS_GLOBAL_ORIGIN, ``on_param_value`` every
        PARAM_VALUE the SITL sends (its applied value), ``on_health`` each change of health.
        """
        if not 1 <= sysid <= 255:
            raise ValueError(f"system id must be 1..255, got {sysid}")
        if not 1 <= port <= 65535:
            raise ValueError(f"simulator port must be 1..65535, got {port}")
        if not (math.isfinite(w_max) and w_max > 0):
            raise ValueError(f"w_max must be a positive number of rad/s, got {w_max!r}")
        self.sysid = sysid
        self.address = (host, port)
        self.w_max = float(w_max)
        self.g = float(g)
        self.stats = SimLinkStats()
        self._sim_params = sim_params
        self._on_origin = on_origin
        self._on_param_value = on_param_value
        self._on_health = on_health
        self._clock = clock
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setblocking(False)
        self._sock.bind((host, 0))
        self._sock.connect(self.address)
        self._decoder = mavlink.MAVLink(None)
        self._decoder.robust_parsing = True
        self._encoder = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self._seq = 0
        self._last_state_wall: float | None = None
        self._last_hello_wall = -math.inf
        self._healthy = False
        self._answered_usec = -1
        self._last_answer = b""
        self._pending: dict[str, tuple[float, float, int]] = {}  # name -> (value, sent at, tries)
        self.origin: GeoOrigin | None = None
        self.last_time_usec: int | None = None
        _model_state(0.0, 0.0, -g, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, g)  # compile now, not in flight
        _decode_state(np.frombuffer(b"", np.uint8), self.g)  # the read-only view recv's bytes give

    # ------------------------------------------------------------------ socket

    def fileno(self) -> int:
        """The socket's file descriptor (for the application's selector)."""
        return self._sock.fileno()

    def close(self) -> None:
        """Close the socket."""
        self._sock.close()

    def _send(self, data: bytes) -> None:
        try:
            self._sock.send(data)
        except OSError:  # ECONNREFUSED from an earlier datagram, no SITL yet: it will come
            self.stats.send_errors += 1

    def _send_msg(self, msg) -> None:
        """A pymavlink message, framed with this link's sequence counter."""
        self._encoder.seq = self._next_seq()
        self._send(msg.pack(self._encoder))

    def _next_seq(self) -> int:
        s = self._seq
        self._seq = (s + 1) & 0xFF
        return s

    # ------------------------------------------------------------------ receiving

    def read(self) -> tuple[int, Estimate] | None:
        """Read one datagram (call when the socket is readable); its unanswered state, or None.

        One datagram per call: in lockstep at most one state waits (the SITL sends the next only
        after the answer), and a second recv just to learn that the socket is empty costs more
        than the selector's next wake-up. Side messages (origin, parameter answers) are handled
        on the way. A state already answered (the SITL re-sends after 0.5 s without an answer)
        is answered again at once with the same commands and not returned, so the flight
        controller never steps twice on one instant.
        """
        try:
            data = self._sock.recv(65535)
        except OSError:  # nothing there (BlockingIOError), or ECONNREFUSED: an earlier send found no SITL
            return None
        self.stats.datagrams += 1
        newest = self._parse(data)
        if newest is None:
            return None
        now = self._clock()
        if self._last_state_wall is None or now - self._last_state_wall > RECONNECT_GAP_S:
            self._connected()
        self._last_state_wall = now
        if not self._healthy:
            self._set_health(True)
        t_usec = newest[0]
        if t_usec == self._answered_usec:
            self.stats.duplicates += 1
            self._send(self._last_answer)
            return None
        self.stats.states += 1
        self.last_time_usec = t_usec
        return newest

    def _parse(self, data: bytes) -> tuple[int, Estimate] | None:
        """Split one datagram into frames; returns the state it carries, if any."""
        if _COMPILED_STATE:
            ok, t_usec, v = _decode_state(np.frombuffer(data, np.uint8), self.g)
            if ok:
                return t_usec, _to_estimate(t_usec, v)
        n = len(data)
        pos = 0
        imu = att = lpos = None
        while pos < n:
            if data[pos] != MAGIC_V2 or n - pos < 12:
                self.stats.malformed += 1  # MAVLink 1, garbage or a cut frame: the rest is unusable
                break
            plen = data[pos + 1]
            end = pos + 12 + plen + (SIGNATURE_LEN if data[pos + 2] & IFLAG_SIGNED else 0)
            if end > n:
                self.stats.malformed += 1
                break
            msgid = data[pos + 7] | (data[pos + 8] << 8) | (data[pos + 9] << 16)
            extra = CRC_EXTRA.get(msgid)
            if extra is None or not frame_ok(data, pos, plen, extra):
                self.stats.malformed += 1
                pos = end
                continue
            if msgid == 105:
                imu = unpack_payload(data, pos + 10, plen, _IMU.unpacker)
            elif msgid == 30:
                att = unpack_payload(data, pos + 10, plen, _ATT.unpacker)
            elif msgid == 32:
                lpos = unpack_payload(data, pos + 10, plen, _LPOS.unpacker)
            else:
                self._other(bytearray(data[pos:end]))
            pos = end
        if imu is None and att is None and lpos is None:
            return None
        if imu is None or att is None or lpos is None:
            self.stats.malformed += 1  # a state datagram must carry all three
            return None
        return imu[0], self._estimate(imu, att, lpos)

    def _estimate(self, imu: tuple, att: tuple, lpos: tuple) -> Estimate:
        """The model-frame estimate (x N, y W, z up) from the MAVLink NED/FRD fields."""
        v = _model_state(imu[1], imu[2], imu[3], imu[4], imu[5], imu[6], att[1], att[2], att[3],
                         lpos[1], lpos[2], lpos[3], lpos[4], lpos[5], lpos[6], self.g)  # fmt: skip
        return _to_estimate(imu[0], v)

    def _other(self, frame: bytearray) -> None:
        try:
            msg = self._decoder.decode(frame)
        except Exception:  # noqa: BLE001 - pymavlink raises MAVError and struct errors on bad fields
            self.stats.malformed += 1
            return
        self.stats.other += 1
        kind = msg.get_type()
        if kind == "GPS_GLOBAL_ORIGIN":
            try:
                origin = GeoOrigin(msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1e3)
            except ValueError as exc:
                log.warning("GPS_GLOBAL_ORIGIN from the simulator ignored: %s", exc)
                return
            if origin != self.origin:
                self.origin = origin
                if self._on_origin is not None:
                    self._on_origin(origin)
        elif kind == "PARAM_VALUE":
            name = _param_name(msg.param_id)
            self._pending.pop(name, None)
            if self._on_param_value is not None:
                self._on_param_value(name, float(msg.param_value))

    # ------------------------------------------------------------------ sending

    def answer(self, time_usec: int, w: np.ndarray, armed: bool) -> None:
        """HIL_ACTUATOR_CONTROLS for the state stamped ``time_usec``: controls = w / w_max in [0, 1]."""
        inv = 1.0 / self.w_max
        c = [0.0] * 16
        for i in range(4):
            v = float(w[i]) * inv
            c[i] = 0.0 if v != v else (0.0 if v < 0.0 else (1.0 if v > 1.0 else v))  # NaN -> rotor off
        frame = _HIL_FRAMER.frame(
            self._next_seq(), self.sysid, 1,
            time_usec, mavlink.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP, *c, mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0,
        )  # fmt: skip
        self._answered_usec = time_usec
        self._last_answer = frame
        self.stats.answers += 1
        self._send(frame)

    def relay_param(self, name: str, value: float) -> None:
        """Send one SIM_* parameter to the SITL (PARAM_SET, REAL32); re-sent until it answers."""
        self._pending[name] = (float(value), self._clock(), 1)
        self._send_param_set(name, float(value))

    def _send_param_set(self, name: str, value: float) -> None:
        msg = self._encoder.param_set_encode(self.sysid, SITL_COMPONENT_ID, name.encode("ascii"), value,
                                             mavlink.MAV_PARAM_TYPE_REAL32)  # fmt: skip
        self.stats.param_sets += 1
        self._send_msg(msg)

    def _connected(self) -> None:
        self.stats.reconnects += 1
        for name, value in self._sim_params():
            if name in ADOPTED_FROM_SITL:
                self._send_msg(self._encoder.param_request_read_encode(self.sysid, SITL_COMPONENT_ID,
                                                                       name.encode("ascii"), -1))  # fmt: skip
            else:
                self.relay_param(name, value)

    # ------------------------------------------------------------------ wall clock

    @property
    def healthy(self) -> bool:
        """True while states arrive (the last one less than HEALTH_TIMEOUT_S ago, wall clock)."""
        return self._healthy

    def tick(self) -> None:
        """Wall-clock duties: health, the hello HEARTBEAT while silent, parameter re-sends."""
        now = self._clock()
        silent = self._last_state_wall is None or now - self._last_state_wall > HELLO_INTERVAL_S
        if self._healthy and (self._last_state_wall is None or now - self._last_state_wall > HEALTH_TIMEOUT_S):
            self._set_health(False)
        if silent and now - self._last_hello_wall >= HELLO_INTERVAL_S:
            self._last_hello_wall = now
            hb = self._encoder.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_GENERIC, 0, 0,
                                                mavlink.MAV_STATE_STANDBY)  # fmt: skip
            self._send_msg(hb)
        if self._pending and not silent:
            for name, (value, sent, tries) in list(self._pending.items()):
                if now - sent < PARAM_RETRY_S:
                    continue
                if tries >= PARAM_MAX_TRIES:
                    del self._pending[name]
                    log.warning("the simulator did not confirm %s = %g after %d tries", name, value, tries)
                    continue
                self._pending[name] = (value, now, tries + 1)
                self._send_param_set(name, value)

    def _set_health(self, healthy: bool) -> None:
        self._healthy = healthy
        if self._on_health is not None:
            self._on_health(healthy)


@njit(cache=True, error_model="numpy")
def _model_state(ax, ay, az, gx, gy, gz, roll, pitch, yaw, x, y, z, vx, vy, vz, g):  # noqa: PLR0913
    """The estimate's vectors from the link's NED/FRD fields, as one array (15 floats).

    [xi, xi_dot, xi_ddot, eta, nu]: position and velocity (NED -> model, quadcore.frames.model_from_ned),
    acceleration from the specific force f (FRD -> body, body_from_frd): xi_ddot = R f + (0, 0, -g),
    R = Rz(psi) Ry(theta) Rx(phi) (Eq. 3), Euler angles (model_from_euler_ned: phi = roll,
    theta = -pitch, psi = -yaw wrapped to (-pi, pi]) and body rates (body_from_frd).
    One compiled call instead of five numpy ones: ~1 us against ~9 us (the per-period budget is
    ~100 us for both processes). tests/test_autopilot_process.py checks it against quadcore.frames.
    """
    out = np.empty(15)
    phi = roll
    theta = -pitch
    psi = wrap_pi(-yaw)
    R = rotation_matrix(phi, theta, psi)  # Eq. 3
    fx, fy, fz = ax, -ay, -az
    out[0], out[1], out[2] = x, -y, -z
    out[3], out[4], out[5] = vx, -vy, -vz
    out[6] = R[0, 0] * fx + R[0, 1] * fy + R[0, 2] * fz
    out[7] = R[1, 0] * fx + R[1, 1] * fy + R[1, 2] * fz
    out[8] = R[2, 0] * fx + R[2, 1] * fy + R[2, 2] * fz - g
    out[9], out[10], out[11] = phi, theta, psi
    out[12], out[13], out[14] = gx, -gy, -gz
    return out


def _to_estimate(t_usec: int, v: np.ndarray) -> Estimate:
    """The Estimate of _model_state's 15 floats at HIGHRES_IMU.time_usec ``t_usec``."""
    # tuple.__new__: the NamedTuple without its Python-level __new__ (every field is given).
    return _new_tuple(Estimate, (t_usec * 1e-6, v[0:3], v[3:6], v[6:9], v[9:12], v[12:15], t_usec))


_IMU_ID, _IMU_CRC_EXTRA, _IMU_SIZE = _IMU.id, _IMU.crc_extra, _IMU.unpacker.size
_ATT_ID, _ATT_CRC_EXTRA, _ATT_SIZE = _ATT.id, _ATT.crc_extra, _ATT.unpacker.size
_LPOS_ID, _LPOS_CRC_EXTRA, _LPOS_SIZE = _LPOS.id, _LPOS.crc_extra, _LPOS.unpacker.size


@njit(cache=True, error_model="numpy")
def _state_frame(buf, at, msgid, crc_extra, size, payload):
    """Check the unsigned MAVLink 2 frame of ``msgid`` at buf[at:]; returns its end offset, or -1.

    On success payload[:size] holds its payload with the trailing zeros MAVLink 2 truncated restored
    (bytes past the payload length read as zero; a longer payload's extra bytes are ignored, as
    struct's unpack_from does).
    """
    if buf.size - at < 12 or buf[at] != 0xFD or buf[at + 2] != 0:  # magic; incompat flags 0 = unsigned
        return -1
    plen = np.int64(buf[at + 1])
    end = at + 12 + plen
    if end > buf.size:
        return -1
    if np.int64(buf[at + 7]) | (np.int64(buf[at + 8]) << 8) | (np.int64(buf[at + 9]) << 16) != msgid:
        return -1
    crc = 0xFFFF  # over everything after the magic byte, then the message's CRC extra
    for i in range(at + 1, end - 2):
        crc = x25_accumulate(crc, buf[i])
    crc = x25_accumulate(crc, crc_extra)
    if crc != np.int64(buf[end - 2]) | (np.int64(buf[end - 1]) << 8):
        return -1
    n = min(plen, size)
    payload[:] = 0
    payload[:n] = buf[at + 10 : at + 10 + n]
    return end


@njit(cache=True, error_model="numpy")
def _decode_state(buf, g):
    """(True, time_usec, _model_state's 15 floats) if buf is exactly HIGHRES_IMU, ATTITUDE, LOCAL_POSITION_NED.

    Each frame unsigned, with a valid CRC, in that order and nothing else; otherwise (False, 0, empty)
    and the caller parses the datagram frame by frame (which counts what is malformed). The fields
    are those _parse takes from the unpacked payloads (float32 widened exactly to float64).
    """
    payload = np.empty(64, np.uint8)  # the largest payload (63), in a size every typed view fits whole
    f32, u64 = payload.view(np.float32), payload.view(np.uint64)
    fail = (False, np.uint64(0), np.empty(0))
    at = _state_frame(buf, 0, _IMU_ID, _IMU_CRC_EXTRA, _IMU_SIZE, payload)
    if at < 0:
        return fail
    # HIGHRES_IMU "<Q13f...": time_usec, then xacc, yacc, zacc, xgyro, ygyro, zgyro at floats 2..7.
    t_usec = u64[0]
    ax, ay, az = np.float64(f32[2]), np.float64(f32[3]), np.float64(f32[4])
    gx, gy, gz = np.float64(f32[5]), np.float64(f32[6]), np.float64(f32[7])
    at = _state_frame(buf, at, _ATT_ID, _ATT_CRC_EXTRA, _ATT_SIZE, payload)
    if at < 0:
        return fail
    roll, pitch, yaw = np.float64(f32[1]), np.float64(f32[2]), np.float64(f32[3])  # after time_boot_ms
    at = _state_frame(buf, at, _LPOS_ID, _LPOS_CRC_EXTRA, _LPOS_SIZE, payload)
    if at != buf.size:  # -1, or more after the three frames
        return fail
    x, y, z = np.float64(f32[1]), np.float64(f32[2]), np.float64(f32[3])
    vx, vy, vz = np.float64(f32[4]), np.float64(f32[5]), np.float64(f32[6])
    return True, t_usec, _model_state(ax, ay, az, gx, gy, gz, roll, pitch, yaw, x, y, z, vx, vy, vz, g)


def _param_name(raw) -> str:
    if isinstance(raw, str):
        return raw.split("\x00", 1)[0]
    return bytes(raw).split(b"\x00", 1)[0].decode("ascii", errors="replace")
