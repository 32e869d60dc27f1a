"""The autopilot's end of the simulator link (interfaces A): sensors and truth in, rotor commands out.

One UDP socket, connected to the SITL at 127.0.0.1:(4560 + N), so only the SITL's datagrams
reach it. Per control period the SITL sends one datagram (HIL_SENSOR, HIL_STATE_QUATERNION,
ATTITUDE, LOCAL_POSITION_NED, HIL_GPS when its receiver has a fix to give, BATTERY_STATUS when its
power module reports, at 10 Hz); ``read`` decodes the newest one into a ``SimFrame`` (sensors, GPS,
truth, battery; ``quadcore.wire.simlink``, the one codec of both ends) and ``answer`` sends the HIL_ACTUATOR_CONTROLS that lets the SITL advance (lockstep).
``truth_estimate`` turns a frame's truth into the model-frame ``Estimate`` the flight code flies
on when it flies on truth.

Also handled here: GPS_GLOBAL_ORIGIN (the home position), the relay of the SIM_* parameters
(PARAM_SET to the SITL, checked by its PARAM_VALUE answer and re-sent if unanswered; all of them
again whenever the SITL (re)appears), the relay of MAV_CMD_INJECT_FAILURE to the SITL (COMMAND_LONG,
re-sent until its COMMAND_ACK comes; the result goes to ``on_failure_ack``), and the link's health.

Health is judged on the wall clock by what the SITL owes: in lockstep it sends the next state
only after our answer, so the silence that counts starts at the later of the last state and the
last answer, and a datagram already waiting in the socket is not a silence. A pause of the
autopilot itself (Numba compiling a kernel on arming, a slow ground-station request) therefore
never reads as a lost simulator; a SITL that stops answering does, after HEALTH_TIMEOUT_S.
"""

from __future__ import annotations

import logging
import math
import select
import socket
import time
from collections import deque
from dataclasses import dataclass
from typing import Callable, NamedTuple

import numpy as np
from numba import njit
from pymavlink.dialects.v20 import common as mavlink

from autopilot.estimation.estimate import Estimate
from autopilot.mavlink.actuator_frame import ActuatorFramer
from quadcore.frames import GeoOrigin, wrap_pi
from quadcore.model.equations import rotation_matrix
from quadcore.wire import sim_layout as L
from quadcore.wire.ports import SITL_COMPONENT_ID
from quadcore.wire.simlink import PeriodDecoder, SimFrame, param_name

log = logging.getLogger(__name__)

HEALTH_TIMEOUT_S = 1.0
"""Wall-clock seconds the SITL may owe us a state (since our last answer or its last state) before
the simulator link is unhealthy."""
HELLO_INTERVAL_S = 0.5
"""While no state arrives, a HEARTBEAT goes to the SITL this often (it waits for a first packet)."""
PARAM_RETRY_S = 0.5
"""A relayed SIM_* PARAM_SET not answered by PARAM_VALUE within this time is sent again."""
PARAM_MAX_TRIES = 5
"""Sends of one relayed PARAM_SET before giving up (with a warning)."""
FAILURE_RETRY_S = 0.5
"""A relayed INJECT_FAILURE not answered by COMMAND_ACK within this time is sent again."""
FAILURE_MAX_TRIES = 5
"""Sends of one INJECT_FAILURE before giving up (reported as MAV_RESULT_FAILED)."""
ADOPTED_FROM_SITL = frozenset({"SIM_SPEEDUP", "SIM_HOLD_T"})
"""SIM_* parameters the SITL's command line decides for the run: on (re)connection they are read
from the SITL (PARAM_REQUEST_READ) instead of pushed to it, so ``quad-sitl --speedup 0`` is not
undone by the autopilot's stored value. A PARAM_SET from a ground station is still relayed."""

_new_tuple = tuple.__new__


class FailureAck(NamedTuple):
    """The SITL's answer to one relayed MAV_CMD_INJECT_FAILURE."""

    unit: int
    """FAILURE_UNIT as relayed."""
    kind: int
    """FAILURE_TYPE as relayed."""
    instance: int
    """Instance as relayed (0 = all)."""
    result: int
    """MAV_RESULT of the SITL's COMMAND_ACK (ACCEPTED, UNSUPPORTED, DENIED), or FAILED if it never answered."""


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
    """Times the SITL (re)appeared: the first state, a state after the link was lost, a new SITL run."""
    param_sets: int = 0
    """SIM_* PARAM_SETs relayed (each try counted)."""
    failure_commands: int = 0
    """INJECT_FAILURE COMMAND_LONGs relayed (each try counted)."""


class SimLink:
    """Client of the SITL: decodes its periods into SimFrames and answers them with rotor commands."""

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
        on_failure_ack: Callable[[FailureAck], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        """Open the socket toward the SITL at (host, port) as vehicle ``sysid`` (compid 1).

        ``w_max`` (rad/s) normalises the rotor commands; ``g`` (m/s^2) turns the truth's specific
        force into acceleration (TRUTH_ACC). ``sim_params()`` lists the SIM_* (name, value) pairs
        to send on (re)connection. ``on_origin`` receives GPS_GLOBAL_ORIGIN, ``on_param_value``
        every PARAM_VALUE the SITL sends (its applied value), ``on_health`` each change of health,
        ``on_failure_ack`` the SITL's answer to each ``inject_failure`` (also kept in
        ``last_failure_ack``).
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
        self.stats = SimLinkStats()
        self._sim_params = sim_params
        self._on_origin = on_origin
        self._on_param_value = on_param_value
        self._on_health = on_health
        self._on_failure_ack = on_failure_ack
        self._clock = clock
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setblocking(False)
        self._sock.bind((host, 0))
        self._sock.connect(self.address)
        self._codec = PeriodDecoder(g)
        self._encoder = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self._seq = 0
        self._last_state_wall: float | None = None
        self._last_answer_wall = -math.inf
        self._last_hello_wall = -math.inf
        self._healthy = False
        self._answered_usec = -1
        self._framer = ActuatorFramer()
        self._last_answer: bytes | memoryview = b""
        self._pending: dict[str, tuple[float, float, int]] = {}  # name -> (value, sent at, tries)
        self._superseded: dict[str, set[float]] = {}  # name -> values of PARAM_SETs a newer one replaced
        self._failures: deque[list] = deque()  # [unit, kind, instance, sent at, tries], the head in flight
        self.origin: GeoOrigin | None = None
        self.last_time_usec: int | None = None
        self.last_failure_ack: FailureAck | None = None
        """The SITL's answer to the latest relayed INJECT_FAILURE (polled alternative to on_failure_ack)."""
        truth_estimate(SimFrame(0, np.zeros(L.SENSOR_SIZE), None, np.zeros(L.TRUTH_SIZE)), g)  # compile now

    @property
    def g(self) -> float:
        """Gravity (m/s^2) the decoder adds to R f for TRUTH_ACC."""
        return self._codec.g

    @g.setter
    def g(self, value: float) -> None:
        self._codec.g = float(value)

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

    def read(self) -> SimFrame | None:
        """Read one datagram (call when the socket is readable); the period it carries if unanswered, else None.

        One datagram per call: in lockstep at most one state waits (the SITL sends the next only
        after the answer), and a second recv just to learn that the socket is empty costs more
        than the selector's next wake-up. Side messages (origin, parameter and command answers)
        are handled on the way. A state already answered (the SITL re-sends after 0.5 s without
        an answer) is answered again at once with the same commands and not returned, so the
        flight controller never steps twice on one instant.
        """
        try:
            data = self._sock.recv(65535)
        except OSError:  # nothing there (BlockingIOError), or ECONNREFUSED: an earlier send found no SITL
            return None
        stats = self.stats
        stats.datagrams += 1
        codec = self._codec
        malformed, other = codec.malformed, codec.other
        frame, others = codec.decode(data)
        if codec.malformed != malformed or codec.other != other:
            stats.malformed, stats.other = codec.malformed, codec.other
        for msg in others:
            self._other(msg)
        if frame is None:
            return None
        t_usec = frame.t_us
        if self._last_state_wall is None or not self._healthy or (
            self.last_time_usec is not None and t_usec < self.last_time_usec
        ):
            self._connected()  # the first state, the first after a loss, or a new SITL run (its clock went back)
        self._last_state_wall = self._clock()
        if not self._healthy:
            self._set_health(True)
        if t_usec == self._answered_usec:
            stats.duplicates += 1
            self._send(self._last_answer)
            return None
        stats.states += 1
        self.last_time_usec = t_usec
        return frame

    def _other(self, msg) -> None:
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
            name = param_name(msg.param_id)
            value = float(msg.param_value)
            pending = self._pending.get(name)
            if pending is not None and _f32(pending[0]) != _f32(value) and _f32(value) in self._superseded.get(name, ()):
                # The answer to an earlier PARAM_SET of this name: the newer one is still on its way (a
                # ground station set it twice, or reset it). Reporting this value would undo the newer.
                return
            self._pending.pop(name, None)
            self._superseded.pop(name, None)
            if self._on_param_value is not None:
                self._on_param_value(name, value)
        elif kind == "COMMAND_ACK":
            if msg.command == mavlink.MAV_CMD_INJECT_FAILURE and msg.result != mavlink.MAV_RESULT_IN_PROGRESS:
                if self._failures:
                    unit, kind_, instance, _, _ = self._failures.popleft()
                    self._failure_done(FailureAck(unit, kind_, instance, int(msg.result)))

    # ------------------------------------------------------------------ sending

    def answer(self, time_usec: int, w: np.ndarray, armed: bool) -> None:
        """HIL_ACTUATOR_CONTROLS for the state stamped ``time_usec``: controls = w / w_max in [0, 1]."""
        frame = self._framer.frame(self._next_seq(), self.sysid, 1, time_usec, w, 1.0 / self.w_max, armed)
        self._answered_usec = time_usec
        self._last_answer = frame  # a view of the framer's buffer: the next answer replaces both
        self.stats.answers += 1
        self._send(frame)
        self._last_answer_wall = self._clock()  # from now on the SITL owes the next state

    def relay_param(self, name: str, value: float) -> None:
        """Send one SIM_* parameter to the SITL (PARAM_SET, REAL32); re-sent until it answers."""
        older = self._pending.get(name)
        if older is not None:  # its answer may still come: it must not undo this one
            self._superseded.setdefault(name, set()).add(_f32(older[0]))
        self._pending[name] = (float(value), self._clock(), 1)
        self._send_param_set(name, float(value))

    def _send_param_set(self, name: str, value: float) -> None:
        msg = self._encoder.param_set_encode(self.sysid, SITL_COMPONENT_ID, name.encode("ascii"), value,
                                             mavlink.MAV_PARAM_TYPE_REAL32)  # fmt: skip
        self.stats.param_sets += 1
        self._send_msg(msg)

    def inject_failure(self, unit: int, kind: int, instance: int) -> None:
        """Relay MAV_CMD_INJECT_FAILURE (FAILURE_UNIT, FAILURE_TYPE, instance 0 = all) to the SITL.

        Sent as COMMAND_LONG to the SITL's component (SITL_COMPONENT_ID) and re-sent every
        FAILURE_RETRY_S until its COMMAND_ACK comes. Requests are carried out one after the other in
        the order given; each one's result reaches ``on_failure_ack`` and ``last_failure_ack`` as a
        FailureAck (MAV_RESULT_FAILED after FAILURE_MAX_TRIES unanswered sends).
        """
        self._failures.append([int(unit), int(kind), int(instance), 0.0, 0])
        if len(self._failures) == 1:
            self._send_failure()

    def _send_failure(self) -> None:
        head = self._failures[0]
        unit, kind, instance, _, tries = head
        head[3], head[4] = self._clock(), tries + 1
        msg = self._encoder.command_long_encode(self.sysid, SITL_COMPONENT_ID, mavlink.MAV_CMD_INJECT_FAILURE,
                                                min(tries, 255), unit, kind, instance, 0, 0, 0, 0)  # fmt: skip
        self.stats.failure_commands += 1
        self._send_msg(msg)

    def _failure_done(self, ack: FailureAck) -> None:
        self.last_failure_ack = ack
        if self._on_failure_ack is not None:
            self._on_failure_ack(ack)
        if self._failures:
            self._send_failure()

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
        """True while the SITL keeps up: it has owed us a state for less than HEALTH_TIMEOUT_S (wall clock)."""
        return self._healthy

    def _owed_s(self, now: float) -> float:
        """Wall seconds the SITL has owed a state: since the later of its last state and our last answer."""
        if self._last_state_wall is None:
            return math.inf
        return now - max(self._last_state_wall, self._last_answer_wall)

    def _datagram_waiting(self) -> bool:
        try:
            return bool(select.select([self._sock], [], [], 0.0)[0])
        except (OSError, ValueError):  # closed
            return False

    def tick(self) -> None:
        """Wall-clock duties: health, the hello HEARTBEAT while silent, parameter and command re-sends."""
        now = self._clock()
        owed = self._owed_s(now)
        silent = owed > HELLO_INTERVAL_S
        # A datagram already in the socket means the SITL did its part: the autopilot was busy.
        if self._healthy and owed > HEALTH_TIMEOUT_S and not self._datagram_waiting():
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
                    self._superseded.pop(name, None)
                    log.warning("the simulator did not confirm %s = %g after %d tries", name, value, tries)
                    continue
                self._pending[name] = (value, now, tries + 1)
                self._send_param_set(name, value)
        if self._failures and now - self._failures[0][3] >= FAILURE_RETRY_S:
            if self._failures[0][4] >= FAILURE_MAX_TRIES:
                unit, kind, instance, _, tries = self._failures.popleft()
                log.warning("the simulator did not answer INJECT_FAILURE(%d, %d, %d) after %d tries", unit, kind,
                            instance, tries)  # fmt: skip
                self._failure_done(FailureAck(unit, kind, instance, mavlink.MAV_RESULT_FAILED))
            else:
                self._send_failure()

    def _set_health(self, healthy: bool) -> None:
        self._healthy = healthy
        if self._on_health is not None:
            self._on_health(healthy)


# ---------------------------------------------------------------- fly on truth


@njit(cache=True, error_model="numpy")
def _model_state(ax, ay, az, gx, gy, gz, roll, pitch, yaw, x, y, z, vx, vy, vz, g):  # noqa: PLR0913
    """The estimate's vectors from NED/FRD quantities, as one array (15 floats).

    [xi, xi_dot, xi_ddot, eta, nu]: position and velocity (NED -> model, quadcore.frames.model_from_ned),
    acceleration from the specific force f (FRD -> body, body_from_frd): xi_ddot = R f + (0, 0, -g),
    R = Rz(psi) Ry(theta) Rx(phi) (Eq. 3), Euler angles (model_from_euler_ned: phi = roll,
    theta = -pitch, psi = -yaw wrapped to (-pi, pi]) and body rates (body_from_frd).
    One compiled call instead of five numpy ones: ~1 us against ~9 us (the per-period budget is
    ~100 us for both processes). tests/test_simlink_codec.py checks it against quadcore.frames.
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


@njit(cache=True, error_model="numpy")
def _model_from_truth(t, g):
    """_model_state of a TRUTH vector: specific force, body rates, Euler angles, position, velocity."""
    return _model_state(t[L.TRUTH_SF], t[L.TRUTH_SF + 1], t[L.TRUTH_SF + 2],
                        t[L.TRUTH_RATE], t[L.TRUTH_RATE + 1], t[L.TRUTH_RATE + 2],
                        t[L.TRUTH_EULER], t[L.TRUTH_EULER + 1], t[L.TRUTH_EULER + 2],
                        t[L.TRUTH_POS], t[L.TRUTH_POS + 1], t[L.TRUTH_POS + 2],
                        t[L.TRUTH_VEL], t[L.TRUTH_VEL + 1], t[L.TRUTH_VEL + 2], g)  # fmt: skip


def truth_estimate(frame: SimFrame, g: float) -> Estimate:
    """The model-frame Estimate (x N, y W, z up) of the simulator's truth in ``frame``, at its time.

    For flying on truth (A/B comparisons against the estimator): position and velocity from
    LOCAL_POSITION_NED, attitude and body rates from ATTITUDE, acceleration from
    HIL_STATE_QUATERNION's specific force (mG resolution) and ``g`` (m/s^2, the vehicle's).
    """
    v = _model_from_truth(frame.truth, g)
    t_us = frame.t_us
    # tuple.__new__: the NamedTuple without its Python-level __new__ (every field is given).
    return _new_tuple(Estimate, (t_us * 1e-6, v[0:3], v[3:6], v[6:9], v[9:12], v[12:15], t_us))


def _f32(x: float) -> float:
    """x as the float32 a PARAM_VALUE carries."""
    return float(np.float32(x))
