"""Telemetry: the vehicle's message streams, scheduled on simulated time, and one-shot requests.

Streams and their default rates (docs/ground-stations.md §9.1, about PX4's normal
link): HEARTBEAT 1 Hz, SYS_STATUS 1 Hz, ATTITUDE 20 Hz, LOCAL_POSITION_NED 10 Hz,
GLOBAL_POSITION_INT 10 Hz, GPS_RAW_INT 5 Hz, HOME_POSITION 0.5 Hz, EXTENDED_SYS_STATE 2 Hz,
VFR_HUD 4 Hz, MISSION_CURRENT 1 Hz, BATTERY_STATUS 1 Hz, POSITION_TARGET_LOCAL_NED 10 Hz (only
in offboard), ATTITUDE_QUATERNION 10 Hz, HIGHRES_IMU 5 Hz, SCALED_PRESSURE 1 Hz, ESTIMATOR_STATUS 1 Hz. SYSTEM_TIME can be switched on with MAV_CMD_SET_MESSAGE_INTERVAL.

A stream with interval T fires at the first control step at or after each multiple of T of
simulated time, so the telemetry of a flight is the same message for message at any speed-up
(at 250 Hz control ATTITUDE alternates 12 and 13 steps apart: exactly 20 Hz on average).
Events fire at the step they happen: MISSION_ITEM_REACHED and STATUSTEXT from the flight
controller's events, HEARTBEAT at once on a mode or arming change, EXTENDED_SYS_STATE on a
landed-state change, MISSION_CURRENT when the item, the mission or the mode changes,
HOME_POSITION when home changes.

Ground stations must not lose the vehicle when the simulator stalls or is gone: ``wall_tick``
sends HEARTBEAT and SYS_STATUS on the wall clock, once a second, while no state is arriving
(and at least every 2 s when the simulation runs slower than real time).

What the messages say comes from where a real vehicle's would: ATTITUDE, ATTITUDE_QUATERNION,
LOCAL_POSITION_NED, GLOBAL_POSITION_INT and VFR_HUD from the estimate the flight code flies on;
GPS_RAW_INT from the GPS receiver's newest sample (not from the estimate, not from truth);
HIGHRES_IMU and SCALED_PRESSURE from the sensors; ESTIMATOR_STATUS from the filter.

Health (SYS_STATUS, MAVSDK's ``telemetry.health()``, docs/ground-stations.md): the sensors, the
controllers and the motor outputs are present and enabled always. Each sensor's health bit is
its own (``autopilot.estimation.sensor_health``: fresh, plausible data; GPS: a 3D fix); AHRS is
healthy while the filter's attitude is valid, XY position control while its horizontal position
is; the controllers' bits need the simulator link; PREARM_CHECK ("ready to arm") is set exactly
when the pre-arm checks pass (home known, every sensor healthy, the estimate converged). So
MAVSDK's health checks pass when the vehicle can fly, not before, and a failed sensor shows.
GEOFENCE is present and enabled while a fence zone or a GF_MAX_* limit is set, and healthy unless
the vehicle is outside it (``autopilot.commander.geofence_failsafe``); MISSION_CURRENT carries the
stored fence's and rally points' ids (fence_id, rally_points_id).

Battery: the simulator's pack (``sitl.battery``), reported over the simulator link at 10 Hz and
read through the battery monitor (``autopilot.safety.battery_monitor``): BATTERY_STATUS carries its
per-cell voltages, current, consumed charge and energy, temperature and remaining charge, plus the
failsafe's charge_state (OK, LOW, CRITICAL, EMERGENCY at BAT_LOW_THR / BAT_CRIT_THR /
BAT_EMERGEN_THR) and time_remaining (PX4's estimate: remaining charge over the average current;
0 while unknown); SYS_STATUS its voltage, current and remaining charge, and a battery health bit
that clears at the critical level (PX4's battery check). Before the first report the fields say
"unknown" as common.xml has them (UINT16_MAX mV, -1 cA, -1 %) and BATTERY_STATUS is not sent.
"""

from __future__ import annotations

import math
import struct
import time
from dataclasses import dataclass
from typing import Any, Callable, Protocol

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from autopilot.estimation.sensor_health import ALL_BITS as _SENSOR_BITS
from autopilot.events import ArmedChanged, Event, ItemReached, LandedChanged, MissionCurrentChanged, ModeChanged, StatusText
from autopilot.flight import FlightMode
from autopilot.mavlink.commands import statustext
from autopilot.mavlink.mission_protocol import MissionCurrentMessage
from autopilot.mavlink.modes import Profile, encode
from autopilot.safety.battery_failsafe import BatteryLevel
from autopilot.safety.battery_monitor import BatteryMonitor
from quadcore.frames import euler_ned_from_model, heading_deg
from quadcore.wire.fastmav import Unbuilt
from quadcore.wire.sim_layout import (
    GPS_ALT, GPS_COG, GPS_EPH, GPS_EPV, GPS_FIX, GPS_LAT, GPS_LON, GPS_SATS, GPS_SPEED, SENSOR_ACC, SENSOR_FIELDS,
    SENSOR_PALT, SENSOR_PRESS, SENSOR_TEMP,
)  # fmt: skip


class NavView(Protocol):
    """What telemetry reads of the estimate source (``autopilot.estimation.source.EstimateSource``)."""

    sensors: np.ndarray | None
    gps: np.ndarray | None
    gps_t_us: int
    quaternion: np.ndarray
    health: Any
    flies_on_truth: bool
    position_valid: bool
    gnss_checks_passed: bool

    @property
    def status(self) -> Any: ...

    def prearm_failure(self) -> str: ...

M = mavlink
GPS_STALE_US = 1_000_000
"""A GPS sample older than this (simulated us) is no fix any more in GPS_RAW_INT."""
UINT16_MAX = 0xFFFF
INT16_MAX = 0x7FFF

HEARTBEAT_FALLBACK_S = 1.0
"""Wall-clock HEARTBEAT period while the simulator is stalled or absent."""
STALL_S = 0.25
"""No state for this long (wall clock) counts as a stalled simulation for the fallback."""
SLOW_SIM_FALLBACK_S = 2.0
"""Even while states arrive, never more than this between two HEARTBEATs (slow-motion runs)."""

PX4_FLIGHT_SW_VERSION = 0x010F0000
"""AUTOPILOT_VERSION.flight_sw_version under the PX4 profile: v1.15.0, FIRMWARE_VERSION_TYPE_DEV
(QGC warns about PX4 versions below 1.4.1; DEV type skips its "not latest stable" check)."""
OWN_FLIGHT_SW_VERSION = 0x00010000
"""flight_sw_version under the GENERIC profile: this project's 0.1.0, DEV."""
_UID_PREFIX = int.from_bytes(b"QSIM", "big") << 32

SENSORS_PRESENT = (
    M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL | M.MAV_SYS_STATUS_SENSOR_3D_MAG
    | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | M.MAV_SYS_STATUS_SENSOR_GPS
    | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | M.MAV_SYS_STATUS_AHRS | M.MAV_SYS_STATUS_SENSOR_BATTERY | M.MAV_SYS_STATUS_PREARM_CHECK
)  # fmt: skip
"""SYS_STATUS present = enabled bits (304151599, docs/ground-stations.md §9.1)."""
_GPS = M.MAV_SYS_STATUS_SENSOR_GPS
_PREARM = M.MAV_SYS_STATUS_PREARM_CHECK
_AHRS = M.MAV_SYS_STATUS_AHRS
_XY = M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
_BATTERY = M.MAV_SYS_STATUS_SENSOR_BATTERY  # healthy below the critical level (_battery_health)
_NEEDS_SIM = SENSORS_PRESENT & ~(_SENSOR_BITS | _AHRS | _XY | _PREARM | _BATTERY)
_GEOFENCE = M.MAV_SYS_STATUS_GEOFENCE
"""Present and enabled while a fence zone or a GF_MAX_* limit is set; healthy unless the vehicle is
outside it. Healthy also without a fence: MAVProxy's fence module reads a clear health bit as a breach."""

# MISSION_CURRENT.mission_mode (common.xml; no enum in pymavlink 2.4.50): 1 in mission mode, 2 suspended.
_MISSION_MODE_MISSION, _MISSION_MODE_SUSPENDED = 1, 2
_POS_TARGET_MASK = 0b1101_1111_1000  # ignore velocity, acceleration, yaw and yaw rate: a position target

_ID = {
    "HEARTBEAT": M.MAVLINK_MSG_ID_HEARTBEAT,
    "SYS_STATUS": M.MAVLINK_MSG_ID_SYS_STATUS,
    "SYSTEM_TIME": M.MAVLINK_MSG_ID_SYSTEM_TIME,
    "GPS_RAW_INT": M.MAVLINK_MSG_ID_GPS_RAW_INT,
    "ATTITUDE": M.MAVLINK_MSG_ID_ATTITUDE,
    "LOCAL_POSITION_NED": M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    "GLOBAL_POSITION_INT": M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    "MISSION_CURRENT": M.MAVLINK_MSG_ID_MISSION_CURRENT,
    "VFR_HUD": M.MAVLINK_MSG_ID_VFR_HUD,
    "POSITION_TARGET_LOCAL_NED": M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
    "BATTERY_STATUS": M.MAVLINK_MSG_ID_BATTERY_STATUS,
    "HOME_POSITION": M.MAVLINK_MSG_ID_HOME_POSITION,
    "EXTENDED_SYS_STATE": M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    "ATTITUDE_QUATERNION": M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
    "HIGHRES_IMU": M.MAVLINK_MSG_ID_HIGHRES_IMU,
    "SCALED_PRESSURE": M.MAVLINK_MSG_ID_SCALED_PRESSURE,
    "ESTIMATOR_STATUS": M.MAVLINK_MSG_ID_ESTIMATOR_STATUS,
}

DEFAULT_INTERVALS_US: dict[int, int] = {
    _ID["HEARTBEAT"]: 1_000_000,
    _ID["SYS_STATUS"]: 1_000_000,
    _ID["ATTITUDE"]: 50_000,
    _ID["LOCAL_POSITION_NED"]: 100_000,
    _ID["GLOBAL_POSITION_INT"]: 100_000,
    _ID["GPS_RAW_INT"]: 200_000,
    _ID["HOME_POSITION"]: 2_000_000,
    _ID["EXTENDED_SYS_STATE"]: 500_000,
    _ID["VFR_HUD"]: 250_000,
    _ID["MISSION_CURRENT"]: 1_000_000,
    _ID["BATTERY_STATUS"]: 1_000_000,
    _ID["POSITION_TARGET_LOCAL_NED"]: 100_000,
    _ID["SYSTEM_TIME"]: -1,
    _ID["ATTITUDE_QUATERNION"]: 100_000,
    _ID["HIGHRES_IMU"]: 200_000,
    _ID["SCALED_PRESSURE"]: 1_000_000,
    _ID["ESTIMATOR_STATUS"]: 1_000_000,
}
"""Default stream interval of every message that can stream, us of simulated time (-1 = off)."""

class ProtocolVersionMessage(M.MAVLink_message):
    """PROTOCOL_VERSION (300), which pymavlink 2.4.50's dialects lack (common.xml: CRC extra 217)."""

    id = 300
    msgname = "PROTOCOL_VERSION"
    fieldnames = ["version", "min_version", "max_version", "spec_version_hash", "library_version_hash"]
    crc_extra = 217
    unpacker = struct.Struct("<HHH8s8s")

    def __init__(self, version: int, min_version: int, max_version: int,
                 spec_version_hash: bytes = bytes(8), library_version_hash: bytes = bytes(8)) -> None:
        super().__init__(ProtocolVersionMessage.id, ProtocolVersionMessage.msgname)
        self._fieldnames = ProtocolVersionMessage.fieldnames
        self.version, self.min_version, self.max_version = version, min_version, max_version
        self.spec_version_hash, self.library_version_hash = spec_version_hash, library_version_hash

    def pack(self, mav: Any, force_mavlink1: bool = False) -> bytes:
        payload = self.unpacker.pack(self.version, self.min_version, self.max_version, self.spec_version_hash,
                                     self.library_version_hash)  # fmt: skip
        return self._pack(mav, self.crc_extra, payload, force_mavlink1=force_mavlink1)


@dataclass
class _Stream:
    msg_id: int
    interval_us: int  # -1 = off
    next_due: int  # simulated us
    build: Callable[[], Any]


class Telemetry:
    """Builds and schedules the vehicle's telemetry; answers message requests."""

    def __init__(
        self,
        flight: Any,
        broadcast: Callable[[Any], None],
        send: Callable[[Any, Any], None],
        sysid: int,
        compid: int = 1,
        profile: Profile = Profile.PX4,
        *,
        sim_healthy: Callable[[], bool] = lambda: True,
        mission: Callable[[], Any] = lambda: None,
        nav: NavView | None = None,
        battery: BatteryMonitor | None = None,
        geofence: Any = None,
        list_ids: Callable[[], tuple[int, int]] = lambda: (0, 0),
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        """``flight`` is the FlightController (its state is read, never changed); ``broadcast(msg)``
        goes to every ground-station link, ``send(msg, link)`` to one. ``sim_healthy()`` tells if
        states are arriving, ``mission()`` returns the stored Mission (or None). ``nav`` is the
        estimate source (sensors, GPS receiver, filter status); without one (unit tests of the
        scheduling) the sensor messages are not sent and sensor health follows the simulator link.
        ``geofence`` (the geofence failsafe: ``present``, ``breached``) gives SYS_STATUS its geofence
        bits; ``list_ids()`` the (fence_id, rally_points_id) of MISSION_CURRENT. ``clock`` is wall time.
        """
        self.flight = flight
        self._broadcast = broadcast
        self._send = send
        self.sysid = sysid
        self.compid = compid
        self.profile = profile
        self._sim_healthy = sim_healthy
        self._mission = mission
        self.nav = nav
        self.battery = battery if battery is not None else BatteryMonitor()
        self.geofence = geofence
        self._list_ids = list_ids
        self._clock = clock
        builders: dict[int, Callable[[], Any]] = {
            _ID["HEARTBEAT"]: self.heartbeat,
            _ID["SYS_STATUS"]: self.sys_status,
            _ID["SYSTEM_TIME"]: self.system_time,
            _ID["GPS_RAW_INT"]: self.gps_raw_int,
            _ID["ATTITUDE"]: self.attitude,
            _ID["LOCAL_POSITION_NED"]: self.local_position_ned,
            _ID["GLOBAL_POSITION_INT"]: self.global_position_int,
            _ID["MISSION_CURRENT"]: self.mission_current,
            _ID["VFR_HUD"]: self.vfr_hud,
            _ID["POSITION_TARGET_LOCAL_NED"]: self.position_target_local_ned,
            _ID["BATTERY_STATUS"]: self.battery_status,
            _ID["HOME_POSITION"]: self.home_position,
            _ID["EXTENDED_SYS_STATE"]: self.extended_sys_state,
            _ID["ATTITUDE_QUATERNION"]: self.attitude_quaternion,
            _ID["HIGHRES_IMU"]: self.highres_imu,
            _ID["SCALED_PRESSURE"]: self.scaled_pressure,
            _ID["ESTIMATOR_STATUS"]: self.estimator_status,
        }
        self._streams = {mid: _Stream(mid, DEFAULT_INTERVALS_US[mid], 0, b) for mid, b in builders.items()}
        self._active = [s for s in self._streams.values() if s.interval_us > 0]
        self._next_due = 0
        self.t_us = -1
        """Simulated time of the last tick, us (-1 before the first)."""
        self._w: np.ndarray | None = None
        self._home_sent = None
        self._geo_cache: tuple[int, tuple[float, float, float]] | None = None
        self._geo: LocalGeodetic | None = None
        self._last_hb_wall = -math.inf
        self._last_tick_wall = -math.inf
        self._text_id = 0
        self.load_permille = 0
        """SYS_STATUS.load: the main loop's busy fraction, set by the application."""
        self.sent = 0
        """Messages handed to ``broadcast``."""

    # ------------------------------------------------------------------ scheduling

    def tick(self, t_us: int, w: np.ndarray | None = None, now: float | None = None) -> None:
        """Called after every control step: events, on-change messages and the streams due at ``t_us``.

        ``w``: the rotor commands just sent (rad/s), for VFR_HUD's throttle; ``now``: the step's wall
        clock (``clock``'s time; None: read it here). Most steps have nothing due (at the default rates
        streams fall due on every 50 ms of simulated time: one step in 12.5), and return after the events.
        """
        if t_us < self.t_us:  # the simulator restarted: its clock starts again
            self._restart()
        self.t_us = t_us
        self._w = w
        self._last_tick_wall = self._clock() if now is None else now
        flight = self.flight
        events = flight.drain_events()
        if events:
            self._on_events(events)
        if flight.home is not self._home_sent:
            self._home_sent = flight.home
            self._emit(self.home_position())
        if t_us < self._next_due:
            return
        nxt = 1 << 62
        emit = self._emit
        for s in self._active:
            due = s.next_due
            if t_us >= due:
                emit(s.build())
                interval = s.interval_us
                due = s.next_due = (t_us // interval + 1) * interval
            if due < nxt:
                nxt = due
        self._next_due = nxt

    def flush_events(self) -> None:
        """Send what the flight controller's events call for now, not at the next control step: a
        command's HEARTBEAT (armed, the new mode) reaches the ground station at once even while the
        simulation holds or crawls, as a vehicle answers on its own clock."""
        events = self.flight.drain_events()
        if events:
            self._on_events(events)

    def wall_tick(self) -> None:
        """Wall-clock fallback: HEARTBEAT + SYS_STATUS while the simulation stalls or crawls (and the
        flight controller's events, e.g. a refusal's text, which would otherwise wait for the next step)."""
        now = self._clock()
        since_hb = now - self._last_hb_wall
        stalled = now - self._last_tick_wall > STALL_S
        if stalled:
            events = self.flight.drain_events()
            if events:
                self._on_events(events)
        if (stalled and since_hb >= HEARTBEAT_FALLBACK_S) or since_hb >= SLOW_SIM_FALLBACK_S:
            self._emit(self.heartbeat())
            self._emit(self.sys_status())

    def _restart(self) -> None:
        for s in self._streams.values():
            s.next_due = 0
        self._next_due = 0
        self._geo_cache = None

    def _reschedule(self) -> None:
        self._active = [s for s in self._streams.values() if s.interval_us > 0]
        self._next_due = min((s.next_due for s in self._active), default=1 << 62)

    def _emit(self, msg: Any) -> None:
        if msg is None:
            return
        if msg.id == 0:
            self._last_hb_wall = self._clock()
        self.sent += 1
        self._broadcast(msg)

    def _on_events(self, events: list[Event]) -> None:
        for ev in events:
            if isinstance(ev, ItemReached):
                self._emit(Unbuilt(M.MAVLink_mission_item_reached_message, max(ev.seq, 0)))
            elif isinstance(ev, StatusText):
                self.statustext(ev.text, ev.severity)
            elif isinstance(ev, (ModeChanged, ArmedChanged)):
                self._emit(self.heartbeat())
                if isinstance(ev, ModeChanged):
                    self._emit(self.mission_current())
            elif isinstance(ev, LandedChanged):
                self._emit(self.extended_sys_state())
            elif isinstance(ev, MissionCurrentChanged):
                self._emit(self.mission_current())

    def mission_changed(self) -> None:
        """The stored mission changed (upload, clear): announce the new total and mission_id."""
        self._emit(self.mission_current())

    def sim_health_changed(self, healthy: bool) -> None:
        """The simulator link came or went: say so and show it in SYS_STATUS at once."""
        if healthy:
            self.statustext("Simulator link up: sensor data flowing", M.MAV_SEVERITY_INFO)
        else:
            self.statustext("Simulator link lost: no sensor data", M.MAV_SEVERITY_CRITICAL)
        self._emit(self.heartbeat())
        self._emit(self.sys_status())

    def statustext(self, text: str, severity: int = M.MAV_SEVERITY_INFO) -> None:
        """Broadcast ``text`` as STATUSTEXT (chunked if longer than 50 characters)."""
        self._text_id = self._text_id % 0xFFFF + 1
        for m in statustext(severity, text, self._text_id):
            self._emit(m)

    # ------------------------------------------------------------------ rates and requests

    def interval(self, msg_id: int) -> int:
        """Current interval of ``msg_id``, us: -1 off, 0 not available (MESSAGE_INTERVAL semantics)."""
        s = self._streams.get(msg_id)
        return 0 if s is None else s.interval_us

    def set_interval(self, msg_id: int, interval_us: int) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL: -1 stops the stream, 0 restores its default, > 0 sets it (us).

        Returns MAV_RESULT: ACCEPTED, or DENIED for a message this vehicle cannot stream or a
        negative interval other than -1 (the command is supported, the parameter is not).
        """
        s = self._streams.get(int(msg_id))
        if s is None or interval_us < -1:
            return M.MAV_RESULT_DENIED
        s.interval_us = DEFAULT_INTERVALS_US[s.msg_id] if interval_us == 0 else int(interval_us)
        if s.interval_us > 0:
            s.next_due = 0 if self.t_us < 0 else (self.t_us // s.interval_us + 1) * s.interval_us
        self._reschedule()
        return M.MAV_RESULT_ACCEPTED

    def request(self, msg_id: int, link: Any, param2: float = 0.0) -> int:
        """MAV_CMD_REQUEST_MESSAGE: send ``msg_id`` once on ``link``; returns MAV_RESULT.

        AUTOPILOT_VERSION, PROTOCOL_VERSION, MESSAGE_INTERVAL (param2 = message id) and every
        streamable message are served; HOME_POSITION before home is known, and a stream without
        data yet (no state from the simulator), get TEMPORARILY_REJECTED; AVAILABLE_MODES, the
        component information messages and anything else, UNSUPPORTED.
        """
        msg_id = int(msg_id)
        if msg_id == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            msg = self.autopilot_version()
        elif msg_id == ProtocolVersionMessage.id:
            msg = ProtocolVersionMessage(200, 100, 200)
        elif msg_id == M.MAVLINK_MSG_ID_MESSAGE_INTERVAL:
            if not (math.isfinite(param2) and 0 <= param2 <= 0xFFFF and param2 == int(param2)):
                return M.MAV_RESULT_DENIED
            msg = M.MAVLink_message_interval_message(int(param2), self.interval(int(param2)))
        elif msg_id in self._streams:
            msg = self._streams[msg_id].build()
            if msg is None:
                return M.MAV_RESULT_TEMPORARILY_REJECTED
        else:  # AVAILABLE_MODES (435), COMPONENT_INFORMATION (395), COMPONENT_METADATA (397), ...
            return M.MAV_RESULT_UNSUPPORTED
        self._send(msg, link)
        return M.MAV_RESULT_ACCEPTED

    # ------------------------------------------------------------------ messages

    def heartbeat(self) -> Any:
        f = self.flight
        base, custom = encode(f.mode, self.profile, f.armed)
        if not self._sim_healthy():
            status = M.MAV_STATE_CRITICAL
        elif f.armed:
            status = M.MAV_STATE_ACTIVE
        else:
            status = M.MAV_STATE_STANDBY
        return Unbuilt(M.MAVLink_heartbeat_message, M.MAV_TYPE_QUADROTOR, self.profile.autopilot, base, custom, status, 3)

    def health_bits(self) -> int:
        """SYS_STATUS onboard_control_sensors_health."""
        gf = self.geofence
        health = (0 if gf is not None and gf.breached else _GEOFENCE) | self._battery_health()
        if not self._sim_healthy():
            return health
        health |= _NEEDS_SIM
        nav = self.nav
        if nav is None:  # no sensors to judge: healthy while states flow, GPS once home is known
            health |= (_SENSOR_BITS & ~_GPS) | _AHRS | _XY
            ready = self.flight.home is not None and not self.battery.arming_refusal()
            return health | (_GPS if self.flight.home is not None else 0) | (_PREARM if ready else 0)
        status = nav.status
        bits = nav.health.bits
        if not (nav.flies_on_truth or nav.gnss_checks_passed):
            # As PX4 reports it: the GPS is healthy once the estimator's GNSS checks have passed and it
            # has a global position (MAVSDK's is_global_position_ok, on which its examples arm).
            bits &= ~_GPS
        health |= bits
        if nav.flies_on_truth or status.attitude_valid:
            health |= _AHRS
        if nav.position_valid:
            health |= _XY
        if self.flight.home is not None and not nav.prearm_failure() and not self.battery.arming_refusal():
            health |= _PREARM
        return health

    def sys_status(self) -> Any:
        r = self.battery.reading
        if r is None:  # common.xml's "unknown" values until the simulator's first report
            mv, ca, pct = UINT16_MAX, -1, -1
        else:
            mv, ca, pct = min(int(round(r.voltage_v * 1000)), UINT16_MAX - 1), _centi_amps(r.current_a), _percent(r.remaining)
        present = SENSORS_PRESENT | (_GEOFENCE if self.geofence is not None and self.geofence.present else 0)
        return Unbuilt(M.MAVLink_sys_status_message,
            present, present, self.health_bits(), min(int(self.load_permille), 1000),
            mv, ca, pct, 0, 0, 0, 0, 0, 0,
        )  # fmt: skip

    def system_time(self) -> Any:
        return Unbuilt(M.MAVLink_system_time_message, int(time.time() * 1e6), self._boot_ms())

    def _boot_ms(self) -> int:
        return (max(self.t_us, 0) // 1000) & 0xFFFFFFFF

    def attitude(self) -> Any:
        est = self.flight.estimate
        if est is None:
            return None
        roll, pitch, yaw = euler_ned_from_model(est.eta)
        p, q, r = _ned(est.nu)
        return Unbuilt(M.MAVLink_attitude_message, self._boot_ms(), roll, pitch, yaw, p, q, r)

    def local_position_ned(self) -> Any:
        est = self.flight.estimate
        if est is None:
            return None
        x, y, z = _ned(est.xi)
        vx, vy, vz = _ned(est.xi_dot)
        return Unbuilt(M.MAVLink_local_position_ned_message, self._boot_ms(), x, y, z, vx, vy, vz)

    def _geodetic(self) -> tuple[float, float, float] | None:
        """(lat, lon, alt AMSL) of the current estimate, computed once per control step."""
        est, home = self.flight.estimate, self.flight.home
        if est is None or home is None:
            return None
        cache = self._geo_cache
        if cache is not None and cache[0] == self.t_us:
            return cache[1]
        if self._geo is None or self._geo.origin != home:
            self._geo = LocalGeodetic(home)
        geo = self._geo.to_geodetic(_ned(est.xi))
        self._geo_cache = (self.t_us, geo)
        return geo

    def global_position_int(self) -> Any:
        geo = self._geodetic()
        if geo is None:
            return None
        est = self.flight.estimate
        vn, ve, vd = _ned(est.xi_dot)
        return Unbuilt(M.MAVLink_global_position_int_message,
            self._boot_ms(), _deg_e7(geo[0]), _deg_e7(geo[1]), int(round(geo[2] * 1000)),
            int(round(est.xi[2] * 1000)), _cms(vn), _cms(ve), _cms(vd), _cdeg(heading_deg(est.eta[2])),
        )  # fmt: skip

    def gps_raw_int(self) -> Any:
        """The receiver's newest sample as it reported it (fix type, satellites, eph/epv)."""
        nav = self.nav
        gps = None if nav is None else nav.gps
        if gps is None or (self.t_us - nav.gps_t_us) > GPS_STALE_US or gps[GPS_FIX] < M.GPS_FIX_TYPE_2D_FIX:
            fix = M.GPS_FIX_TYPE_NO_GPS if gps is None else M.GPS_FIX_TYPE_NO_FIX
            sats = 0 if gps is None else int(gps[GPS_SATS])
            return Unbuilt(M.MAVLink_gps_raw_int_message, max(self.t_us, 0), fix, 0, 0, 0, UINT16_MAX, UINT16_MAX, 0,
                                                 UINT16_MAX, sats)  # fmt: skip
        speed = float(gps[GPS_SPEED])
        cog = _cdeg(float(gps[GPS_COG]) % 360.0) if speed >= 0.1 else UINT16_MAX
        eph, epv = float(gps[GPS_EPH]), float(gps[GPS_EPV])
        return Unbuilt(M.MAVLink_gps_raw_int_message,
            nav.gps_t_us, int(gps[GPS_FIX]), _deg_e7(gps[GPS_LAT]), _deg_e7(gps[GPS_LON]),
            int(round(gps[GPS_ALT] * 1000)), _dop(eph), _dop(epv), min(int(round(speed * 100)), UINT16_MAX - 1),
            cog, int(gps[GPS_SATS]), 0, int(round(eph * 1000)), int(round(epv * 1000)), 100, 0, 0,
        )  # fmt: skip

    def attitude_quaternion(self) -> Any:
        est, nav = self.flight.estimate, self.nav
        if est is None or nav is None:
            return None
        w, x, y, z = (float(v) for v in nav.quaternion)
        p, q, r = _ned(est.nu)
        return Unbuilt(M.MAVLink_attitude_quaternion_message, self._boot_ms(), w, x, y, z, p, q, r, [0.0, 0.0, 0.0, 0.0])

    def highres_imu(self) -> Any:
        nav = self.nav
        s = None if nav is None else nav.sensors
        if s is None:
            return None
        return Unbuilt(M.MAVLink_highres_imu_message,
            max(self.t_us, 0), *(float(v) for v in s[SENSOR_ACC:SENSOR_ACC + 9]), float(s[SENSOR_PRESS]), 0.0,
            float(s[SENSOR_PALT]), float(s[SENSOR_TEMP]), int(s[SENSOR_FIELDS]) & 0xFFFF, 0,
        )  # fmt: skip

    def scaled_pressure(self) -> Any:
        nav = self.nav
        s = None if nav is None else nav.sensors
        if s is None:
            return None
        return Unbuilt(M.MAVLink_scaled_pressure_message, self._boot_ms(), float(s[SENSOR_PRESS]), 0.0,
                                                 int(round(float(s[SENSOR_TEMP]) * 100)), 0)  # fmt: skip

    def estimator_status(self) -> Any:
        nav = self.nav
        if nav is None or self.t_us < 0:
            return None
        st = nav.status
        return Unbuilt(M.MAVLink_estimator_status_message,
            self.t_us, int(st.flags), float(st.vel_ratio), float(st.pos_horiz_ratio), float(st.pos_vert_ratio),
            float(st.mag_ratio), 0.0, 0.0, _finite(st.pos_horiz_accuracy), _finite(st.pos_vert_accuracy),
        )  # fmt: skip

    def vfr_hud(self) -> Any:
        est = self.flight.estimate
        if est is None:
            return None
        vn, ve, vd = _ned(est.xi_dot)
        speed = math.hypot(vn, ve)
        home = self.flight.home
        alt = float(est.xi[2]) + (home.alt if home is not None else 0.0)
        throttle = 0
        w = self._w
        if w is not None:
            throttle = int(round(min(max(_mean(w) / self.flight.settings.vehicle.w_max, 0.0), 1.0) * 100))
        heading = int(round(heading_deg(est.eta[2]))) % 360
        return Unbuilt(M.MAVLink_vfr_hud_message, speed, speed, heading, throttle, alt, -vd)

    def extended_sys_state(self) -> Any:
        return Unbuilt(M.MAVLink_extended_sys_state_message, M.MAV_VTOL_STATE_UNDEFINED, int(self.flight.landed_state))

    def home_position(self) -> Any:
        home = self.flight.home
        if home is None:
            return None
        return Unbuilt(M.MAVLink_home_position_message,
            _deg_e7(home.lat), _deg_e7(home.lon), int(round(home.alt * 1000)), 0.0, 0.0, 0.0,
            [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, max(self.t_us, 0),
        )  # fmt: skip

    def mission_current(self) -> Any:
        f = self.flight
        mission = self._mission()
        if mission is None or len(mission.items) == 0:
            total, mission_id = UINT16_MAX, 0 if mission is None else mission.opaque_id
        else:
            total, mission_id = len(mission.items), mission.opaque_id
        mode = _MISSION_MODE_MISSION if f.mode is FlightMode.MISSION else _MISSION_MODE_SUSPENDED
        fence_id, rally_id = self._list_ids()
        return MissionCurrentMessage(max(int(f.mission_seq), 0), total, int(f.mission_state), mode, mission_id,
                                     fence_id, rally_id)

    def position_target_local_ned(self) -> Any:
        f = self.flight
        if f.mode is not FlightMode.OFFBOARD:  # first: the setpoint of a mission leg costs a trajectory evaluation
            return None
        sp = f.setpoint_ned
        if sp is None:
            return None
        return Unbuilt(M.MAVLink_position_target_local_ned_message,
            self._boot_ms(), M.MAV_FRAME_LOCAL_NED, _POS_TARGET_MASK, float(sp[0]), float(sp[1]), float(sp[2]),
            0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
        )  # fmt: skip

    def battery_status(self) -> Any:
        """The simulator's latest report with the failsafe's charge_state and time_remaining; None before one."""
        mon = self.battery
        r = mon.reading
        if r is None:
            return None
        cells = max(1, min(int(r.cells), 14))
        cell_mv = min(int(round(r.voltage_v / cells * 1000)), UINT16_MAX - 1)
        voltages = [cell_mv if i < cells else UINT16_MAX for i in range(10)]
        voltages_ext = [cell_mv if 10 + i < cells else 0 for i in range(4)]
        temp = int(round(r.temperature_c * 100)) if math.isfinite(r.temperature_c) else INT16_MAX
        left = mon.time_remaining_s()
        decision = mon.decision
        charge = decision.level.charge_state if decision is not None else M.MAV_BATTERY_CHARGE_STATE_UNDEFINED
        return Unbuilt(M.MAVLink_battery_status_message,
            0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO, max(-32767, min(temp, INT16_MAX)), voltages,
            _centi_amps(r.current_a), int(round(r.consumed_mah)), int(round(r.energy_j / 100.0)),
            _percent(r.remaining), 0 if left is None else min(int(round(left)), 2**31 - 1), charge, voltages_ext,
        )  # fmt: skip

    def autopilot_version(self) -> Any:
        caps = (
            M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
            | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
            | M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE | M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
        )  # fmt: skip
        if self.profile is Profile.PX4:
            caps |= M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
            version = PX4_FLIGHT_SW_VERSION
        else:
            caps |= M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
            version = OWN_FLIGHT_SW_VERSION
        return M.MAVLink_autopilot_version_message(
            caps, version, 0, 0, 0, bytes(8), bytes(8), bytes(8), 0, 0, _UID_PREFIX | self.sysid,
        )  # fmt: skip

    # ------------------------------------------------------------------ battery

    def _battery_health(self) -> int:
        """SYS_STATUS battery health: set while a report is in and the level is below critical (PX4's
        battery check fails at critical and worse)."""
        mon = self.battery
        if mon.reading is None or mon.level >= BatteryLevel.CRITICAL:
            return 0
        return M.MAV_SYS_STATUS_SENSOR_BATTERY


_WGS84_A = 6378137.0
_WGS84_F = 1.0 / 298.257223563
_WGS84_E2 = _WGS84_F * (2.0 - _WGS84_F)


class LocalGeodetic:
    """NED (m) around an origin -> (lat deg, lon deg, alt m) on WGS-84, as GeoOrigin.to_geodetic.

    The same exact transformation (NED -> ECEF -> geodetic, Bowring's iteration to 1e-13 rad)
    in plain floating point: ~3 us against ~170 us for pymap3d's general-purpose routine, which
    would cost ~10 us per control period at the 15 fixes per second GLOBAL_POSITION_INT and
    GPS_RAW_INT need. Agreement with pymap3d is checked in tests/test_autopilot_process.py.
    """

    def __init__(self, origin: Any) -> None:
        self.origin = origin
        lat0, lon0 = math.radians(origin.lat), math.radians(origin.lon)
        self._sl, self._cl = math.sin(lat0), math.cos(lat0)
        self._so, self._co = math.sin(lon0), math.cos(lon0)
        n0 = _WGS84_A / math.sqrt(1.0 - _WGS84_E2 * self._sl * self._sl)
        self._x0 = (n0 + origin.alt) * self._cl * self._co
        self._y0 = (n0 + origin.alt) * self._cl * self._so
        self._z0 = (n0 * (1.0 - _WGS84_E2) + origin.alt) * self._sl

    def to_geodetic(self, ned: Any) -> tuple[float, float, float]:
        n, e, d = float(ned[0]), float(ned[1]), float(ned[2])
        sl, cl, so, co = self._sl, self._cl, self._so, self._co
        x = self._x0 - sl * co * n - so * e - cl * co * d
        y = self._y0 - sl * so * n + co * e - cl * so * d
        z = self._z0 + cl * n - sl * d
        p = math.hypot(x, y)
        lat = math.atan2(z, p * (1.0 - _WGS84_E2))
        for _ in range(10):
            s_lat = math.sin(lat)
            nn = _WGS84_A / math.sqrt(1.0 - _WGS84_E2 * s_lat * s_lat)
            new = math.atan2(z + _WGS84_E2 * nn * s_lat, p)
            if abs(new - lat) < 1e-13:
                lat = new
                break
            lat = new
        s_lat, c_lat = math.sin(lat), math.cos(lat)
        alt = p * c_lat + z * s_lat - _WGS84_A * math.sqrt(1.0 - _WGS84_E2 * s_lat * s_lat)
        return math.degrees(lat), math.degrees(math.atan2(y, x)), alt


def _ned(v: Any) -> tuple[float, float, float]:
    """``quadcore.frames.ned_from_model(v)`` (also ``frd_from_body``: the same axis change) as three floats,
    without building an array: the same products (x 1, y -1, z -1), so the same values to the bit."""
    return float(v[0]), float(v[1]) * -1.0, float(v[2]) * -1.0


def _mean(w: Any) -> float:
    """``float(np.mean(w))`` of the rotor commands: for four values numpy adds them in order and divides
    by 4 (no pairwise split below 8), which plain floats do the same to the bit at a tenth of the cost."""
    if len(w) != 4:
        return float(np.mean(w))
    a, b, c, d = (float(x) for x in w)
    return (a + b + c + d) / 4.0


def _percent(remaining: float) -> int:
    """battery_remaining, %: rounded up, as PX4 fills it (ceilf: 0 % only when empty); -1 unknown."""
    return max(0, min(100, math.ceil(remaining * 100.0 - 1e-9))) if math.isfinite(remaining) else -1


def _centi_amps(amps: float) -> int:
    """current_battery, cA (-1: not measured)."""
    return max(-1, min(int(round(amps * 100)), INT16_MAX)) if math.isfinite(amps) else -1


def _dop(sigma_m: float) -> int:
    """GPS_RAW_INT eph/epv (a dilution of precision x 100) from a 1-sigma error in m, as PX4 fills it."""
    return min(int(round(sigma_m * 100)), UINT16_MAX - 1) if math.isfinite(sigma_m) else UINT16_MAX


def _finite(x: float, cap: float = 1e6) -> float:
    return min(float(x), cap) if math.isfinite(x) else cap


def _deg_e7(deg: float) -> int:
    return int(round(deg * 1e7))


def _cms(v: float) -> int:
    return max(-32767, min(32767, int(round(v * 100))))


def _cdeg(deg: float) -> int:
    c = int(round(deg * 100))
    return 0 if c >= 36000 else c
