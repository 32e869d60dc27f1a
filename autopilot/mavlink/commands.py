"""The MAVLink command protocol (mavlink-devguide ``services/command.md``) and mode/setpoint messages.

Handled here: COMMAND_LONG, COMMAND_INT, SET_MODE (msg 11), SET_POSITION_TARGET_LOCAL_NED
(offboard setpoints) and FILE_TRANSFER_PROTOCOL (answered with a NAK: this vehicle has no MAVLink
FTP server, and an immediate NAK makes MAVProxy fall back to PARAM_REQUEST_LIST at once instead
of after its time-out, docs/ground-stations.md §3.2).

Every command gets exactly one COMMAND_ACK, addressed to the requester:
- unknown commands: MAV_RESULT_UNSUPPORTED, quickly (MAVSDK and QGC wait for it);
- bad parameters (NaN where a number is needed, out of range, not an integer): MAV_RESULT_DENIED;
- COMMAND_INT with a frame a positional command cannot use: MAV_RESULT_COMMAND_UNSUPPORTED_MAV_FRAME;
- otherwise the flight controller's ``CommandResult``; its text is broadcast as STATUSTEXT.
A SET_MODE is acknowledged as MAV_CMD_DO_SET_MODE, as PX4 does.

Retransmissions (MAVSDK retries after 0.5 s, QGC after ~1.2 s, the ACK may have been lost) are
idempotent: the same command with the same parameters from the same sender within
``RETRANSMIT_WINDOW_S`` of wall time is answered with the first answer and not executed again
(COMMAND_LONG: only when ``confirmation > 0``, its retransmission marker; COMMAND_INT has no
marker). Requests for messages (REQUEST_MESSAGE and its legacy forms) are always executed again:
a retry usually means the message itself was lost.

Positions (docs/ground-stations.md §2.5, §5.2): NAV_TAKEOFF's param7 is AMSL under the PX4 profile (QGC's
convention; MAVSDK sends NaN = MIS_TAKEOFF_ALT) and relative to home under GENERIC (MAVSDK's
"standard" takeoff); COMMAND_INT carries its altitude reference in its frame. NaN (float) and
INT32_MAX (COMMAND_INT x/y; also INT32_MIN, which is what a NaN cast to int32 gives) mean "not
given". DO_REPOSITION with no position is QGC's Pause: Hold here. A DO_REPOSITION with a position
needs ``flight.reposition(pos_ned, yaw, speed) -> CommandResult``; without it the answer is
MAV_RESULT_UNSUPPORTED.
"""

from __future__ import annotations

import itertools
import logging
import math
import struct
import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from autopilot.flight import CommandResult, FlightMode
from autopilot.mavlink import failure_injection
from autopilot.mavlink.modes import Profile, decode_do_set_mode, decode_set_mode, describe
from autopilot.parameters import ParamStore
from quadcore.frames import ned_from_model

log = logging.getLogger(__name__)

RETRANSMIT_WINDOW_S = 5.0
"""Wall-clock seconds during which an identical command is treated as a retransmission."""
STATUSTEXT_LEN = 50
"""Characters in one STATUSTEXT chunk."""

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
DENIED = mavlink.MAV_RESULT_DENIED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
FAILED = mavlink.MAV_RESULT_FAILED
UNSUPPORTED_FRAME = 9  # MAV_RESULT_COMMAND_UNSUPPORTED_MAV_FRAME; newer than pymavlink 2.4.50's common.py

MSG_AUTOPILOT_VERSION, MSG_HOME_POSITION, MSG_PROTOCOL_VERSION = 148, 242, 300
"""Messages the legacy request commands (520, 410, 519) ask for (PROTOCOL_VERSION is not in pymavlink's common.py)."""

FORCE_MAGIC = (21196.0, 2989.0)
"""COMPONENT_ARM_DISARM param2 values meaning "force": the MAVLink spec's and ArduPilot/MAVProxy's."""

_INT32_MAX, _INT32_MIN = 2**31 - 1, -(2**31)
_FRAMES_AMSL = (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT)
_FRAMES_RELATIVE = (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
_POSITIONAL = (mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_DO_REPOSITION)
_REQUESTS = (
    mavlink.MAV_CMD_REQUEST_MESSAGE,
    mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
    mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION,
    mavlink.MAV_CMD_GET_HOME_POSITION,
    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
)

# SET_POSITION_TARGET_LOCAL_NED type_mask "ignore" bits.
_IGNORE_POS, _IGNORE_VEL, _IGNORE_ACC, _IGNORE_YAW = 0b111, 0b111000, 0b111000000, 1024

# MAVLink FTP (services/ftp.md): NAK opcode and the errors we answer with.
_FTP_NAK, _FTP_OPEN_RO, _FTP_ERR_UNKNOWN_COMMAND, _FTP_ERR_FILE_NOT_FOUND = 129, 4, 7, 10
_FTP_FILE_OPS = (3, 4, 5, 6, 12, 14, 15)  # list, open RO/RW/WO, create, CRC: "no such file"


_text_ids = itertools.count(1)


def next_text_id() -> int:
    """A STATUSTEXT id (1..65535) unique in this process for a long while, whichever module sends."""
    return next(_text_ids) % 0xFFFF + 1


def statustext(severity: int, text: str, chunk_id: int | None = None) -> list[Any]:
    """STATUSTEXT message(s) for ``text``: one if it fits in 50 characters, else MAVLink 2 chunks.

    common.xml STATUSTEXT: ``id`` 0 means the text is complete in one message; a longer text goes
    in 50-character chunks that share a nonzero ``id`` and count ``chunk_seq`` 0, 1, ...; the last
    chunk is shorter than 50 characters (NUL-padded on the wire), and an empty one is added when
    the text is a multiple of 50, so that a receiver always sees where it ends. ``chunk_id`` None
    takes the next process-wide id (``next_text_id``), so texts from different modules never share one.
    """
    data = text.encode("ascii", errors="replace")
    if len(data) <= STATUSTEXT_LEN:
        return [mavlink.MAVLink_statustext_message(severity, data, 0, 0)]
    chunk_id = (next_text_id() if chunk_id is None else chunk_id) & 0xFFFF or 1
    pieces = [data[i : i + STATUSTEXT_LEN] for i in range(0, len(data), STATUSTEXT_LEN)]
    if len(pieces[-1]) == STATUSTEXT_LEN:
        pieces.append(b"")
    return [mavlink.MAVLink_statustext_message(severity, p, chunk_id, seq) for seq, p in enumerate(pieces)]


@dataclass(frozen=True)
class _Cmd:
    """A COMMAND_LONG or COMMAND_INT, normalised."""

    command: int
    p1: float
    p2: float
    p3: float
    p4: float
    p5: float  # COMMAND_INT: x as a float (degE7 or m*1e4), INT32_MAX/MIN -> NaN
    p6: float
    p7: float
    frame: int | None  # None for COMMAND_LONG

    @property
    def lat_lon(self) -> tuple[float, float]:
        """(lat, lon) in degrees, NaN if not given.

        0, 0 counts as not given: it is what pymavlink scripts and MAVProxy's `long` send for "here"
        (as in mission items, autopilot.mission), and a vehicle flying to the Gulf of Guinea is never meant.
        """
        lat, lon = (self.p5, self.p6) if self.frame is None else (self.p5 / 1e7, self.p6 / 1e7)
        if lat == 0.0 and lon == 0.0:
            return math.nan, math.nan
        return lat, lon


def _int_param(v: int) -> float:
    return math.nan if v in (_INT32_MAX, _INT32_MIN) else float(v)


def _is_int(v: float) -> bool:
    return math.isfinite(v) and v == int(v)


class CommandProtocol:
    """Turns ground-station commands into flight-controller calls and answers them."""

    def __init__(
        self,
        flight: Any,
        store: ParamStore,
        telemetry: Any,
        send: Callable[[Any, Any], None],
        broadcast: Callable[[Any], None],
        sysid: int,
        compid: int = 1,
        profile: Profile = Profile.PX4,
        clock: Callable[[], float] = time.monotonic,
        on_params_reset: Callable[[list[str]], None] | None = None,
        inject_failure: Callable[[int, int, int], None] | None = None,
        reboot: Callable[[Any, Any], CommandResult] | None = None,
    ) -> None:
        """``flight``: the FlightController (interfaces B); ``telemetry``: has ``set_interval`` and ``request``.

        ``on_params_reset``: called with the names a PREFLIGHT_STORAGE reset changed, to apply them
        (relay SIM_* to the simulator, new flight settings) and re-send their PARAM_VALUEs.
        ``inject_failure(unit, type, instance)``: relays an accepted MAV_CMD_INJECT_FAILURE to the
        simulator, which applies it (None: the command is UNSUPPORTED, there is nothing to fail).
        ``reboot(command, link)``: carries out MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN (autopilot.reset);
        None: the command is UNSUPPORTED.
        """
        self._on_params_reset = on_params_reset
        self._inject_failure = inject_failure
        self.flight = flight
        self.store = store
        self.telemetry = telemetry
        self._send = send
        self._broadcast = broadcast
        self.sysid = sysid
        self.compid = compid
        self.profile = profile
        self._clock = clock
        self._recent: dict[tuple, tuple[tuple, int, float]] = {}  # requester -> (command key, result, time)
        self._text_id = 0
        self.dropped = 0
        """Setpoint messages ignored (unsupported frame or type_mask)."""
        self._handlers: dict[int, Callable[[_Cmd, Any], CommandResult]] = {
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM: self._arm_disarm,
            mavlink.MAV_CMD_NAV_TAKEOFF: self._takeoff,
            mavlink.MAV_CMD_NAV_LAND: self._land,
            mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: lambda c, link: self.flight.return_to_launch(),
            mavlink.MAV_CMD_NAV_LOITER_UNLIM: lambda c, link: self.flight.set_mode(FlightMode.HOLD),
            mavlink.MAV_CMD_MISSION_START: self._mission_start,
            mavlink.MAV_CMD_DO_SET_MODE: self._do_set_mode,
            mavlink.MAV_CMD_DO_CHANGE_SPEED: self._change_speed,
            mavlink.MAV_CMD_DO_SET_MISSION_CURRENT: self._set_mission_current,
            mavlink.MAV_CMD_DO_REPOSITION: self._reposition,
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: self._set_message_interval,
            mavlink.MAV_CMD_REQUEST_MESSAGE: self._request_message,
            mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: lambda c, link: self._request(MSG_AUTOPILOT_VERSION, link),
            mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION: lambda c, link: self._request(MSG_PROTOCOL_VERSION, link),
            mavlink.MAV_CMD_GET_HOME_POSITION: lambda c, link: self._request(MSG_HOME_POSITION, link),
            mavlink.MAV_CMD_DO_LAND_START: self._land_start,
            mavlink.MAV_CMD_PREFLIGHT_STORAGE: self._preflight_storage,
            mavlink.MAV_CMD_INJECT_FAILURE: self._inject,
            mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: reboot or (lambda c, link: CommandResult(
                UNSUPPORTED, "Reboot/shutdown not supported: restart the autopilot process"
            )),
        }

    # ------------------------------------------------------------------ dispatch

    def handle(self, msg: Any, link: Any) -> bool:
        """Process a message; True if it is one of this protocol's (whether or not it was for us)."""
        kind = msg.get_type()
        if kind == "COMMAND_LONG":
            if self._for_us(msg):
                cmd = _Cmd(msg.command, msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
                           msg.param7, None)  # fmt: skip
                self._command(cmd, msg, link, retransmission=msg.confirmation > 0)
        elif kind == "COMMAND_INT":
            if self._for_us(msg):
                cmd = _Cmd(msg.command, msg.param1, msg.param2, msg.param3, msg.param4, _int_param(msg.x),
                           _int_param(msg.y), msg.z, msg.frame)  # fmt: skip
                self._command(cmd, msg, link, retransmission=True)
        elif kind == "SET_MODE":
            if msg.target_system in (0, self.sysid):
                self._set_mode_message(msg, link)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            if self._for_us(msg):
                self._setpoint(msg)
        elif kind == "FILE_TRANSFER_PROTOCOL":
            if msg.target_system in (0, self.sysid) and msg.target_component in (0, self.compid):
                self._ftp_nak(msg, link)
        else:
            return False
        return True

    def _for_us(self, msg: Any) -> bool:
        return msg.target_system in (0, self.sysid) and msg.target_component in (0, self.compid)

    def _command(self, cmd: _Cmd, msg: Any, link: Any, retransmission: bool) -> None:
        requester = (msg.get_srcSystem(), msg.get_srcComponent())
        now = self._clock()
        key = (requester, cmd.command, cmd.frame, struct.pack("<7d", cmd.p1, cmd.p2, cmd.p3, cmd.p4, cmd.p5, cmd.p6, cmd.p7))
        last = self._recent.get(requester)
        # A retransmission repeats the sender's last command (an ACK got lost); anything it sent in
        # between makes a repeat a new command (Hold, Mission, Hold is three mode changes).
        if retransmission and last is not None and last[0] == key and now - last[2] <= RETRANSMIT_WINDOW_S:
            self._ack(cmd.command, last[1], requester, link)
            return
        outcome = self._execute(cmd, link)
        self._ack(cmd.command, outcome.result, requester, link)
        if outcome.text:
            self._text(outcome)
        if cmd.command not in _REQUESTS:
            self._recent[requester] = (key, outcome.result, now)

    def _execute(self, cmd: _Cmd, link: Any) -> CommandResult:
        handler = self._handlers.get(cmd.command)
        if handler is None:
            return CommandResult(UNSUPPORTED)
        if cmd.frame is not None and cmd.command in _POSITIONAL and cmd.frame not in _FRAMES_AMSL + _FRAMES_RELATIVE:
            return CommandResult(UNSUPPORTED_FRAME, f"Command {cmd.command}: frame {cmd.frame} not supported")
        try:
            return handler(cmd, link)
        except Exception as exc:  # a flight-code bug must not take the ground-station link down
            log.exception("command %d failed", cmd.command)
            return CommandResult(FAILED, f"Command {cmd.command} failed: {type(exc).__name__}")

    def _ack(self, command: int, result: int, requester: tuple[int, int], link: Any) -> None:
        ack = mavlink.MAVLink_command_ack_message(command, result, 0, 0, requester[0], requester[1])
        self._send(ack, link)

    def _text(self, outcome: CommandResult) -> None:
        severity = mavlink.MAV_SEVERITY_INFO if outcome.result == ACCEPTED else mavlink.MAV_SEVERITY_CRITICAL
        for m in statustext(severity, outcome.text):
            self._broadcast(m)

    # ------------------------------------------------------------------ commands

    def _arm_disarm(self, cmd: _Cmd, link: Any) -> CommandResult:
        if cmd.p1 not in (0.0, 1.0):
            return CommandResult(DENIED, f"Arm/disarm: param1 must be 1 (arm) or 0 (disarm), got {cmd.p1:g}")
        force = cmd.p2 in FORCE_MAGIC
        return self.flight.arm(force=force) if cmd.p1 == 1.0 else self.flight.disarm(force=force)

    def _takeoff(self, cmd: _Cmd, link: Any) -> CommandResult:
        alt = cmd.p7
        if math.isnan(alt):
            return self.flight.takeoff(None)  # MIS_TAKEOFF_ALT
        if not math.isfinite(alt):
            return CommandResult(DENIED, "Takeoff: altitude must be a number")
        amsl = cmd.frame in _FRAMES_AMSL if cmd.frame is not None else self.profile is Profile.PX4
        rel = float(alt)
        if amsl:
            home = self.flight.home
            if home is None:
                return CommandResult(DENIED, "Takeoff denied: home position not known yet")
            rel -= home.alt
            if rel <= 0.0:
                # Clearly meant relative (MAVProxy's `takeoff 5`). PX4 would climb to MIS_TAKEOFF_ALT
                # ("Using minimum takeoff altitude"), not to the height typed; refusing and saying
                # what to type flies the height the user meant on the next try.
                meant = f"{home.alt + alt:.1f}".rstrip("0").rstrip(".")
                return CommandResult(
                    DENIED, f"Takeoff denied: PX4 reads the altitude as AMSL and {alt:g} m is below home "
                    f"({home.alt:g} m AMSL); for {alt:g} m above home type: takeoff {meant}"
                )
        limit = self.store.definition("MIS_TAKEOFF_ALT").max  # the same bound as the parameter's
        if rel > limit:
            return CommandResult(DENIED, f"Takeoff denied: {rel:.1f} m above home exceeds {limit:g} m")
        return self.flight.takeoff(rel)

    def _land(self, cmd: _Cmd, link: Any) -> CommandResult:
        lat, lon = cmd.lat_lon
        if math.isnan(lat) and math.isnan(lon):
            return self.flight.land(None)
        ned = self._ned_of(lat, lon, None)
        if isinstance(ned, CommandResult):
            return ned
        return self.flight.land((float(ned[0]), float(ned[1])))

    def _land_start(self, cmd: _Cmd, link: Any) -> CommandResult:
        """MAV_CMD_DO_LAND_START (MAVProxy's `land`): fly the mission's landing sequence, as PX4 does.

        PX4's navigator looks for the DO_LAND_START marker in the mission and starts the mission
        there (in Mission mode); without one it answers "planned mission landing not available".
        Here the mission continues at the item after the marker; without one the answer is DENIED
        and says what to type instead.
        """
        mission = getattr(self.flight, "mission", None)
        items = mission.items if mission is not None else ()
        marker = next((i for i, it in enumerate(items) if it.command == mavlink.MAV_CMD_DO_LAND_START), None)
        if marker is None or marker + 1 >= len(items):
            return CommandResult(
                DENIED, "Land denied: the mission has no landing sequence (DO_LAND_START); "
                "to land here send NAV_LAND (MAVProxy: long NAV_LAND 0 0 0 0 0 0 0), to return home "
                "NAV_RETURN_TO_LAUNCH (long NAV_RETURN_TO_LAUNCH 0 0 0 0 0 0 0)"
            )
        return self.flight.start_mission(marker + 1)

    def _inject(self, cmd: _Cmd, link: Any) -> CommandResult:
        """MAV_CMD_INJECT_FAILURE: checked as PX4 checks it (SYS_FAILURE_EN), applied by the simulator."""
        if self._inject_failure is None:
            return CommandResult(UNSUPPORTED, "Failure injection needs the simulator")
        result, text = failure_injection.check(cmd.p1, cmd.p2, cmd.p3, self.store.get("SYS_FAILURE_EN") >= 1)
        if result == mavlink.MAV_RESULT_ACCEPTED:
            self._inject_failure(int(cmd.p1), int(cmd.p2), int(cmd.p3))
        return CommandResult(result, text)

    def _preflight_storage(self, cmd: _Cmd, link: Any) -> CommandResult:
        """MAV_CMD_PREFLIGHT_STORAGE: param1 0 read, 1 write, 2 reset to defaults (common.xml, PX4).

        Parameters are saved the moment they change and loaded at start, so read and write have
        nothing left to do. A reset is refused while armed, as PX4 refuses it: the gains and limits
        would change in flight.
        """
        action = cmd.p1
        if action in (0.0, 1.0):
            return CommandResult(ACCEPTED)
        if action != 2.0:
            return CommandResult(DENIED, f"Storage: param1 must be 0 (read), 1 (write) or 2 (reset), got {action:g}")
        if getattr(self.flight, "armed", False):
            return CommandResult(DENIED, "Parameter reset denied: disarm first")
        changed = self.store.reset_to_defaults()
        if self._on_params_reset is not None and changed:
            self._on_params_reset(changed)
        return CommandResult(ACCEPTED, f"Parameters reset to defaults ({len(changed)} changed)")

    def _mission_start(self, cmd: _Cmd, link: Any) -> CommandResult:
        first = 0.0 if math.isnan(cmd.p1) else cmd.p1
        if not _is_int(first) or first < 0:
            return CommandResult(DENIED, f"Mission start: first item must be an integer >= 0, got {cmd.p1:g}")
        return self.flight.start_mission(int(first))

    def _do_set_mode(self, cmd: _Cmd, link: Any) -> CommandResult:
        mode = decode_do_set_mode(cmd.p1, cmd.p2, cmd.p3, self.profile)
        if mode is None:
            return CommandResult(DENIED, self._mode_refusal(cmd.p1, cmd.p2, cmd.p3))
        return self.flight.set_mode(mode)

    def _change_speed(self, cmd: _Cmd, link: Any) -> CommandResult:
        kind = 1.0 if math.isnan(cmd.p1) else cmd.p1
        if kind not in (0.0, 1.0):
            return CommandResult(DENIED, f"Change speed: only air/ground speed (0/1) is supported, got {cmd.p1:g}")
        if not math.isfinite(cmd.p2):
            return CommandResult(DENIED, "Change speed: speed must be a number")
        if cmd.p2 == -1.0:  # common.xml: -1 = no change
            return CommandResult(ACCEPTED)
        if cmd.p2 == -2.0:  # common.xml: -2 = return to the default speed
            return self.flight.set_speed(-1.0)
        if cmd.p2 < 0.0:
            return CommandResult(DENIED, f"Change speed: speed must be > 0, -1 (no change) or -2 (default), got {cmd.p2:g}")
        return self.flight.set_speed(float(cmd.p2))

    def _set_mission_current(self, cmd: _Cmd, link: Any) -> CommandResult:
        if not _is_int(cmd.p1) or cmd.p1 < -1:
            return CommandResult(DENIED, f"Set mission current: item must be an integer >= -1, got {cmd.p1:g}")
        return self.flight.set_current_item(int(cmd.p1), reset_jumps=cmd.p2 == 1.0)

    def _reposition(self, cmd: _Cmd, link: Any) -> CommandResult:
        lat, lon = cmd.lat_lon
        if math.isnan(lat) != math.isnan(lon):
            return CommandResult(DENIED, "Reposition: latitude and longitude must both be given or both be NaN")
        alt = None if math.isnan(cmd.p7) else float(cmd.p7)
        if math.isnan(lat) and alt is None:
            return self.flight.set_mode(FlightMode.HOLD)  # QGC's Pause
        reposition = getattr(self.flight, "reposition", None)
        if reposition is None:
            return CommandResult(UNSUPPORTED, "Goto (DO_REPOSITION) is not supported yet; Pause is")
        est = self.flight.estimate
        if est is None:
            return CommandResult(DENIED, "Reposition denied: no position estimate yet")
        here = ned_from_model(est.xi)
        home = self.flight.home
        if math.isnan(lat) and home is not None:
            lat, lon = home.to_geodetic(here)[:2]  # altitude change only: keep the horizontal position
        target = self._ned_of(lat, lon, alt, cmd)
        if isinstance(target, CommandResult):
            return target
        if alt is None:
            target[2] = here[2]
        yaw = None if math.isnan(cmd.p4) else float(cmd.p4)
        speed = None if math.isnan(cmd.p1) or cmd.p1 <= 0.0 else float(cmd.p1)
        return reposition(target, yaw, speed)

    def _set_message_interval(self, cmd: _Cmd, link: Any) -> CommandResult:
        if not (_is_int(cmd.p1) and _is_int(cmd.p2)) or cmd.p1 < 0 or cmd.p2 < -1:
            return CommandResult(DENIED, "Set message interval: message id and interval must be integers")
        return CommandResult(self.telemetry.set_interval(int(cmd.p1), int(cmd.p2)))

    def _request_message(self, cmd: _Cmd, link: Any) -> CommandResult:
        if not _is_int(cmd.p1) or cmd.p1 < 0:
            return CommandResult(DENIED, f"Request message: message id must be an integer, got {cmd.p1:g}")
        return CommandResult(self.telemetry.request(int(cmd.p1), link, cmd.p2))

    def _request(self, msg_id: int, link: Any) -> CommandResult:
        return CommandResult(self.telemetry.request(msg_id, link, 0.0))

    # ------------------------------------------------------------------ helpers

    def _ned_of(self, lat: float, lon: float, alt: float | None, cmd: _Cmd | None = None) -> np.ndarray | CommandResult:
        """NED of a global position; alt (m) is AMSL or relative per the command's frame/profile; None = home's."""
        if not (math.isfinite(lat) and math.isfinite(lon) and -90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            return CommandResult(DENIED, f"Position ({lat:g}, {lon:g}) is not a valid latitude/longitude")
        home = self.flight.home
        if home is None:
            return CommandResult(DENIED, "Denied: home position not known yet")
        if alt is None:
            alt_amsl = home.alt
        elif cmd is not None and cmd.frame in _FRAMES_RELATIVE:
            alt_amsl = home.alt + alt
        else:
            alt_amsl = alt  # COMMAND_LONG positions and frames GLOBAL/GLOBAL_INT are AMSL
        return home.to_ned(lat, lon, alt_amsl)

    def _mode_refusal(self, p1: float, p2: float, p3: float) -> str:
        if not (math.isfinite(p1) and math.isfinite(p2)):
            return "Mode change denied: mode parameters must be numbers"
        if not int(p1) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return "Mode change denied: custom mode flag (base_mode 1) not set"
        if self.profile is Profile.PX4 and _is_int(p2) and (math.isnan(p3) or _is_int(p3)):
            main, sub = int(p2) & 0xFF, 0 if math.isnan(p3) else int(p3) & 0xFF
            return f"Mode change denied: {describe(main << 16 | sub << 24, self.profile)} not supported"
        return f"Mode change denied: mode {p2:g}/{p3:g} not supported"

    # ------------------------------------------------------------------ messages

    def _set_mode_message(self, msg: Any, link: Any) -> None:
        requester = (msg.get_srcSystem(), msg.get_srcComponent())
        mode = decode_set_mode(msg.base_mode, msg.custom_mode, self.profile)
        if mode is None:
            if not msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                why = "custom mode flag (base_mode 1) not set"
            else:
                why = f"{describe(msg.custom_mode, self.profile)} not supported"
            outcome = CommandResult(DENIED, f"Mode change denied: {why}")
        else:
            try:
                outcome = self.flight.set_mode(mode)
            except Exception as exc:
                log.exception("SET_MODE failed")
                outcome = CommandResult(FAILED, f"Mode change failed: {type(exc).__name__}")
        self._ack(mavlink.MAV_CMD_DO_SET_MODE, outcome.result, requester, link)
        if outcome.text:
            self._text(outcome)

    def _setpoint(self, msg: Any) -> None:
        mask = msg.type_mask
        frame = msg.coordinate_frame
        use_pos = not mask & _IGNORE_POS
        use_vel = not mask & _IGNORE_VEL
        partial = (mask & _IGNORE_POS) not in (0, _IGNORE_POS) or (mask & _IGNORE_VEL) not in (0, _IGNORE_VEL)
        body = frame in (mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED, mavlink.MAV_FRAME_BODY_FRD)
        if frame not in (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_OFFSET_NED) and not body or partial:
            self.dropped += 1
            return
        if not (use_pos or use_vel):
            # Acceleration-only or yaw-only setpoints: nothing this controller can follow.
            self.dropped += 1
            return
        pos = np.array([msg.x, msg.y, msg.z], dtype=float) if use_pos else None
        vel = np.array([msg.vx, msg.vy, msg.vz], dtype=float) if use_vel else None
        if (pos is not None and not np.all(np.isfinite(pos))) or (vel is not None and not np.all(np.isfinite(vel))):
            self.dropped += 1
            return
        est = self.flight.estimate
        if body or frame == mavlink.MAV_FRAME_LOCAL_OFFSET_NED:
            if est is None:
                self.dropped += 1
                return
        if body:
            # Body frames (MAVSDK's set_velocity_body): forward/right/down about the current heading,
            # as PX4 reads them (rotated by yaw only). BODY_NED positions are plain local NED.
            heading = -float(est.eta[2])  # NED yaw from the model's psi (docs/conventions.md)
            c, s_ = math.cos(heading), math.sin(heading)
            rot = np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])
            if vel is not None:
                vel = rot @ vel
            if pos is not None and frame != mavlink.MAV_FRAME_BODY_NED:
                pos = ned_from_model(est.xi) + rot @ pos
        if pos is not None and frame == mavlink.MAV_FRAME_LOCAL_OFFSET_NED:
            pos = ned_from_model(est.xi) + pos
        yaw = None if mask & _IGNORE_YAW or not math.isfinite(msg.yaw) else float(msg.yaw)
        self.flight.offboard_setpoint(pos, vel, yaw, self._clock())

    def _ftp_nak(self, msg: Any, link: Any) -> None:
        payload = bytes(msg.payload)
        seq, session, opcode = struct.unpack_from("<HBB", payload.ljust(4, b"\0"))
        error = _FTP_ERR_FILE_NOT_FOUND if opcode in _FTP_FILE_OPS else _FTP_ERR_UNKNOWN_COMMAND
        # Header: seq, session, opcode, size, req_opcode, burst_complete, padding, offset; then data.
        reply = struct.pack("<HBBBBBBI", (seq + 1) & 0xFFFF, session, _FTP_NAK, 1, opcode, 0, 0, 0) + bytes([error])
        self._send(
            mavlink.MAVLink_file_transfer_protocol_message(
                0, msg.get_srcSystem(), msg.get_srcComponent(), list(reply.ljust(251, b"\0"))
            ),
            link,
        )
