"""A small MAVLink ground station on pymavlink: the only way the quadsim tools touch a vehicle.

``GroundStation`` listens on a UDP port (``udpin``), where the vehicle's autopilot sends its
telemetry (the launcher gives it ``--out udpout:127.0.0.1:PORT``), and answers it like any ground
station would: heartbeats at 1 Hz, commands with retries, the mission upload protocol, parameters.

A background thread reads every message, keeps the vehicle's state (armed, mode, landed state,
mission progress, position track, status texts), writes the telemetry log (``.tlog``: 8-byte
big-endian wall-clock microseconds, then the raw packet, both directions, as MAVProxy writes it)
and wakes the waiters. Waits for flight events are measured in SIMULATED seconds, taken from the
vehicle's own time stamps (``time_boot_ms``), so they mean the same at any speed-up; a wall-clock
cap and a stall detector keep a dead or frozen vehicle from hanging the caller. Protocol retries
(command acks, mission transfer, parameters) are on the wall clock, as the protocols define them.

The vehicle's identity is PX4's (docs/conventions.md): HEARTBEAT autopilot 12, PX4 custom_mode
``(main << 16) | (sub << 24)``, mission seq 0 is the first real item.
"""

from __future__ import annotations

import math
import os
import queue
import select
import struct
import socket
import threading
import time
import warnings
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO, Callable, Iterator, Sequence

import numpy as np
from pymavlink import mavutil
# The ground station speaks MAVLink 2 whatever MAVLINK20 says: mavutil's module-level dialect is
# picked from the environment when mavutil is first imported (MAVLink 1 without MAVLINK20), and
# MISSION_COUNT / MISSION_ITEM_INT / MISSION_ACK need their MAVLink 2 mission_type field.
from pymavlink.dialects.v20 import common as mavlink

from autopilot.mission import Mission, MissionItem, item_from_int_message
from quadcore.frames import GeoOrigin
from quadcore.wire import fastmav

PX4_MODES: dict[str, tuple[int, int]] = {
    "MISSION": (4, 4),
    "HOLD": (4, 3),
    "RETURN": (4, 5),
    "LAND": (4, 6),
    "TAKEOFF": (4, 2),
    "OFFBOARD": (6, 0),
}
"""PX4 (main mode, sub mode) of the modes the vehicle has."""

MISSION_STATE_ACTIVE = 3
MISSION_STATE_COMPLETE = 5
LANDED_ON_GROUND = 1
_AUTOPILOT_PX4 = 12
_ARMED = 128  # MAV_MODE_FLAG_SAFETY_ARMED
_CUSTOM_MODE_ENABLED = 1  # MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
_INT32_MAX = 2**31 - 1

_PARAM_STRUCT = {1: "<B", 2: "<b", 3: "<H", 4: "<h", 5: "<I", 6: "<i"}
"""struct format of the integer MAV_PARAM_TYPEs that PX4 packs bytewise into param_value."""


def px4_custom_mode(main: int, sub: int) -> int:
    """HEARTBEAT custom_mode of PX4 mode main/sub."""
    return (main << 16) | (sub << 24)


def px4_mode_name(custom_mode: int) -> str:
    """The name in ``PX4_MODES`` of a custom_mode, or ``"MODE(0x...)"`` for one the vehicle does not have."""
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    for name, (m, s) in PX4_MODES.items():
        if (m, s) == (main, sub):
            return name
    if main == 4 and sub == 1:
        return "READY"
    return f"MODE(0x{custom_mode:08x})"


def encode_param(value: float, param_type: int, bytewise: bool) -> float:
    """The float that carries ``value`` in PARAM_SET / PARAM_VALUE.

    PX4 (and any vehicle advertising MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE) packs an
    integer's bytes into the float; others cast the number (C-cast).
    """
    fmt = _PARAM_STRUCT.get(param_type)
    if fmt is None or not bytewise:
        return float(value)
    raw = struct.pack(fmt, int(round(value))).ljust(4, b"\0")
    return struct.unpack("<f", raw)[0]


def decode_param(param_value: float, param_type: int, bytewise: bool) -> float:
    """The parameter's value from the float of a PARAM_VALUE (inverse of ``encode_param``)."""
    fmt = _PARAM_STRUCT.get(param_type)
    if fmt is None or not bytewise:
        return float(param_value)
    raw = struct.pack("<f", param_value)[: struct.calcsize(fmt)]
    return float(struct.unpack(fmt, raw)[0])


class GcsError(RuntimeError):
    """The vehicle refused something or stopped answering; the message says what and why."""


class VehicleTimeout(GcsError, TimeoutError):
    """A wait ran out (simulated time, or the wall-clock cap, or the vehicle fell silent)."""


class CommandError(GcsError):
    """A COMMAND_LONG was not accepted."""

    def __init__(self, command: int, result: int | None, text: str = "") -> None:
        self.command = command
        self.result = result
        name = _enum_name("MAV_CMD", command)
        if result is None:
            msg = f"{name}: no COMMAND_ACK from the vehicle"
        else:
            msg = f"{name}: {_enum_name('MAV_RESULT', result)}"
        super().__init__(msg + (f" ({text})" if text else ""))


class MissionUploadError(GcsError):
    """The mission upload was refused or timed out."""

    def __init__(self, text: str, result: int | None = None) -> None:
        super().__init__(text)
        self.result = result
        """The MAV_MISSION_RESULT of the vehicle's MISSION_ACK, None for a time-out."""


class MissionDownloadError(GcsError):
    """A mission (or fence, or rally) download was refused or timed out."""


class PlanWarning(UserWarning):
    """Part of a plan (its geofence or rally points) was not uploaded: the vehicle refused it."""


class ParamError(GcsError):
    """A parameter is unknown to the vehicle or its value was refused."""


def _enum_name(enum: str, value: int) -> str:
    entry = mavlink.enums.get(enum, {}).get(value)
    return entry.name if entry is not None else f"{enum} {value}"


def load_mission(path: str | Path) -> tuple[MissionItem, ...]:
    """The mission items of a QGC WPL 110 file or a QGC .plan file, validated by the vehicle's own checks.

    Raises ``ValueError`` naming the file (and line or item) on any problem. A plan's geofence and
    rally points are not part of the result: ``quadsim.planfile.load_plan_or_wpl`` gives them.
    """
    from quadsim.planfile import load_plan_or_wpl

    return tuple(load_plan_or_wpl(path)[0].items)


TELEMETRY_BATCH_S = 0.004
"""Wall seconds the reader lets telemetry gather between reads while no protocol exchange waits for an answer."""
_READ_TIMEOUT_MS = 100
"""How long one read waits for a datagram, ms (the heartbeat and the closing are checked in between)."""
_LPN_ID = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
_LPN_CRC_EXTRA = fastmav.CRC_EXTRA[_LPN_ID]
_LPN_UNPACKER = mavlink.MAVLink_local_position_ned_message.unpacker
assert mavlink.MAVLink_local_position_ned_message.ordered_fieldnames == [
    "time_boot_ms", "x", "y", "z", "vx", "vy", "vz"], "the track's fast path unpacks LOCAL_POSITION_NED in this order"

STATUSTEXT_CHUNK = 50
"""Characters of STATUSTEXT.text: a longer message comes in chunks of this size (MAVLink 2 id / chunk_seq)."""
STATUSTEXT_STALE_S = 2.0
"""Wall seconds after which a long STATUSTEXT whose last chunk never came is shown as far as it got."""


def pin_thread(cores: set[int]) -> None:
    """Run the calling thread on ``cores`` only (Linux affinity is per thread); where that cannot be
    done (another OS, a restricted container) it stays where it is."""
    if cores and hasattr(os, "sched_setaffinity"):
        try:
            os.sched_setaffinity(0, cores)
        except OSError:
            pass


@dataclass(frozen=True)
class TextChunks:
    """The chunks received so far of one long STATUSTEXT (MAVLink 2 ``id`` != 0)."""

    severity: int
    """MAV_SEVERITY of the first chunk received."""
    parts: tuple[tuple[int, str], ...]
    """(chunk_seq, text) received, in arrival order."""
    started: float
    """Wall-clock time (monotonic s) of the first chunk."""


def add_text_chunk(pending: TextChunks | None, severity: int, chunk_seq: int, text: str,
                   now: float) -> tuple[TextChunks | None, str | None]:
    """Add one chunk of a long STATUSTEXT; returns (what is still pending, the whole text once complete).

    MAVLink 2 (common.xml STATUSTEXT): the chunks of one message share ``id``; ``chunk_seq`` counts
    from 0; a chunk shorter than 50 characters (its text ends in NUL) is the last one. A chunk
    seen twice keeps its first copy. Missing chunks before the last are shown as "...".
    """
    base = pending or TextChunks(int(severity), (), now)
    seen = {seq for seq, _ in base.parts}
    parts = base.parts if chunk_seq in seen else (*base.parts, (int(chunk_seq), text))
    state = TextChunks(base.severity, parts, base.started)
    if len(text) >= STATUSTEXT_CHUNK:
        return state, None
    return None, join_text_chunks(state, last=chunk_seq)


def join_text_chunks(chunks: TextChunks, last: int | None = None) -> str:
    """The text of chunks 0..last (all received ones without ``last``), "..." for each missing one."""
    by_seq = dict(chunks.parts)
    end = max(by_seq) if last is None else last
    return "".join(by_seq.get(k, "...") for k in range(end + 1))


@dataclass(frozen=True)
class PlanUpload:
    """What ``GroundStation.upload_plan`` put on the vehicle."""

    mission_items: int
    """Mission items uploaded."""
    fence_items: int
    """Geofence items uploaded (0: none in the plan, or refused)."""
    rally_items: int
    """Rally points uploaded (0: none in the plan, or refused)."""
    refused: tuple[str, ...]
    """One message per part of the plan the vehicle refused (its geofence, its rally points)."""


@dataclass(frozen=True)
class PlanDownload:
    """What ``GroundStation.download_plan`` read from the vehicle."""

    mission: Mission
    fence: Any
    """quadsim.planfile.Geofence (empty when the vehicle has none or no fence support)."""
    rally: tuple[Any, ...]
    """quadsim.planfile.RallyPoint of each rally point."""
    home: tuple[float, float, float] | None
    """The vehicle's home (lat deg, lon deg, alt m AMSL), None before a HOME_POSITION."""
    notes: tuple[str, ...]
    """Why a fence or rally list could not be read (e.g. refused by the vehicle)."""


class GroundStation:
    """A ground station for one vehicle on a UDP port it listens on.

    ``address`` is a pymavlink connection string; the default ``udpin:127.0.0.1:0`` takes a free
    port (``.port``) that the vehicle is then told to send to. ``target_system`` is the vehicle's
    system id (instance + 1); ``None`` locks onto the first vehicle heartbeat.
    ``tlog``: path of the telemetry log to write. ``health_check``: called during waits; returns
    ``None`` while the vehicle's processes run, else a text saying what died (raised as GcsError).
    ``min_speedup``, ``wall_margin``: a wait of T simulated seconds also fails after
    ``wall_margin + T / min_speedup`` wall seconds.
    ``stall_timeout``: wall seconds without any message from the vehicle that fail a wait.
    ``on_statustext``: called with (sim time s, severity, text) for each STATUSTEXT.
    """

    def __init__(
        self,
        address: str = "udpin:127.0.0.1:0",
        target_system: int | None = None,
        *,
        source_system: int = 255,
        source_component: int = mavlink.MAV_COMP_ID_MISSIONPLANNER,
        tlog: str | Path | None = None,
        health_check: Callable[[], str | None] | None = None,
        min_speedup: float = 1.0,
        wall_margin: float = 30.0,
        stall_timeout: float = 20.0,
        on_statustext: Callable[[float, int, str], None] | None = None,
        cores: set[int] | None = None,
    ) -> None:
        """``cores``: the CPU cores this reader thread runs on (``VehicleProcesses.ground_cores``);
        None: wherever the scheduler puts it."""
        if min_speedup <= 0:
            raise ValueError(f"min_speedup must be > 0, got {min_speedup!r}")
        self.target_system = target_system
        self.target_component = 1
        self._health_check = health_check
        self._min_speedup = float(min_speedup)
        self._wall_margin = float(wall_margin)
        self._stall_timeout = float(stall_timeout)
        self._on_statustext = on_statustext
        self._cores = cores
        self._tlog: BinaryIO | None = open(tlog, "wb") if tlog is not None else None
        self.mav = mavutil.mavlink_connection(address, source_system=source_system, source_component=source_component)
        # MAVLink 2 on this connection only. first_byte=False also keeps mavutil from "auto-switching"
        # on the first MAVLink 2 packet, which would set MAVLINK20 and re-select the dialect of every
        # pymavlink user in the process.
        self.mav.mav = mavlink.MAVLink(self.mav, srcSystem=source_system, srcComponent=source_component)
        self.mav.mav.robust_parsing = True
        self.mav.WIRE_PROTOCOL_VERSION = "2.0"
        self.mav.first_byte = False
        port = getattr(self.mav, "port", None)
        if isinstance(port, socket.socket) and port.type == socket.SOCK_DGRAM:
            # At a high speed-up telemetry comes in bursts; a large buffer rides out a slow moment of this reader.
            port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
        self._tlog_lock = threading.Lock()
        self._send_lock = threading.Lock()
        self._cond = threading.Condition()
        self._subs: list[tuple[frozenset[str], queue.Queue]] = []
        # vehicle state, guarded by self._cond
        self._heartbeat: Any = None
        self._last_rx_wall: float | None = None
        self._sim_time = 0.0
        self._have_time = False
        self._track: list[tuple[float, float, float, float, float, float, float]] = []
        self._landed_state: int | None = None
        self._mission_seq: int | None = None
        self._mission_state: int | None = None
        self._mission_total: int | None = None
        self._reached: list[tuple[int, float]] = []
        self._timeline: list[tuple[float, str, int]] = []
        self._last_noted: dict[str, int] = {}
        self._statustexts: list[tuple[float, int, str]] = []
        self._text_chunks: dict[int, TextChunks] = {}
        self._home: GeoOrigin | None = None
        self._health = 0  # SYS_STATUS onboard_control_sensors_health
        self._origin: GeoOrigin | None = None
        self._capabilities: int | None = None
        self._param_types: dict[str, int] = {}
        self.bad_packets = 0
        """Malformed packets received and dropped."""
        self._reader_error: str | None = None
        self._closed = False
        self._wake_r, self._wake_w = os.pipe()  # ``close`` ends the reader's wait for a datagram at once
        self.mav.mav.set_send_callback(self._log_sent)
        self._thread = threading.Thread(target=self._run, name="quadsim-gcs", daemon=True)
        self._thread.start()

    def _pin_reader(self) -> None:
        # The vehicle's telemetry wakes this thread ~50 times per simulated second; left to the scheduler
        # it is woken beside its waker, on the lockstep pair's core, and its parsing takes that core
        # from the pair. The launcher says where it belongs (``ground_cores``). Only this thread moves
        # (Linux affinity is per thread).
        if self._cores is not None:
            pin_thread(self._cores)

    # -- life cycle ---------------------------------------------------------------------------------

    @property
    def port(self) -> int:
        """The local UDP port this ground station listens on."""
        return int(self.mav.port.getsockname()[1])

    def close(self) -> None:
        """Stop the reader thread, close the socket and the telemetry log (idempotent)."""
        if self._closed:
            return
        self._closed = True
        os.write(self._wake_w, b"x")
        self._thread.join(timeout=5.0)
        self.mav.close()
        os.close(self._wake_r)
        os.close(self._wake_w)
        with self._tlog_lock:
            if self._tlog is not None:
                self._tlog.close()
                self._tlog = None

    def end_tlog(self) -> None:
        """Close the telemetry log now; the ground station goes on listening (and writes no log)."""
        with self._tlog_lock:
            if self._tlog is not None:
                self._tlog.close()
                self._tlog = None

    def __enter__(self) -> "GroundStation":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- the reader thread ----------------------------------------------------------------------------

    def _run(self) -> None:
        self._pin_reader()
        port = getattr(self.mav, "port", None)
        udp = port if (isinstance(port, socket.socket) and port.type == socket.SOCK_DGRAM
                       and getattr(self.mav, "udp_server", False)) else None
        poller = None
        if udp is not None:
            poller = select.poll()
            poller.register(udp.fileno(), select.POLLIN)
            poller.register(self._wake_r, select.POLLIN)
        next_heartbeat = 0.0
        while not self._closed:
            now = time.monotonic()
            if now >= next_heartbeat:
                next_heartbeat = now + 1.0
                self._send(self.mav.mav.heartbeat_send, mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID,
                           0, 0, mavlink.MAV_STATE_ACTIVE)
            try:
                if udp is not None and poller is not None:
                    self._read_udp(udp, poller)
                else:
                    self._read_pymavlink()
            except OSError:
                if self._closed:
                    return
                raise
            if self._text_chunks:
                with self._cond:
                    self._flush_text_chunks(time.monotonic() - STATUSTEXT_STALE_S)
            if not self._subs:
                # Telemetry in batches while no exchange waits for an answer: a reader blocked in recv is
                # woken by every datagram, and waking a thread on another (idle) core costs the sender
                # ~12 us of its sendto here; at 40x real time that is ~1,500 wake-ups a second.
                time.sleep(TELEMETRY_BATCH_S)

    def _read_pymavlink(self) -> None:
        """One read on any pymavlink connection: every message through pymavlink."""
        msg = self.mav.recv_match(blocking=True, timeout=_READ_TIMEOUT_MS / 1000.0)
        while msg is not None:
            self._handle_safely(msg)
            msg = self.mav.recv_msg()  # drain what pymavlink already buffered

    def _read_udp(self, sock: socket.socket, poller: Any) -> None:
        """One read on the listening UDP port: every datagram waiting, framed here.

        LOCAL_POSITION_NED is most of a flight's telemetry (the dense track): its frames are checked
        (CRC) and unpacked straight into the track (2.4 us a frame here; pymavlink's parser and
        ``_handle`` take 8.4 us, its ``recv_match`` bookkeeping more), and the waiters are woken once
        for all of them; every other frame goes through pymavlink and ``_handle``. On a busy machine
        the reader's CPU is taken from the vehicles (campaign jobs side by side).
        """
        if not poller.poll(_READ_TIMEOUT_MS):
            return
        clients, alive = self.mav.clients, self.mav.clients_last_alive
        # A subscriber to the position (a test's queue) gets every message from _handle.
        fast = not any("LOCAL_POSITION_NED" in types for types, _ in list(self._subs))
        rows = 0
        while True:
            try:
                data, addr = sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionRefusedError:
                # The ICMP answer to a heartbeat of ours sent to a closed port (the autopilot rebooting),
                # reported on the next receive; pymavlink's mavudp.recv skips it too.
                continue
            clients.add(addr)  # where this udpin link answers, as pymavlink's mavudp.recv keeps it
            alive[addr] = time.time()
            rows += self._datagram(data, fast)
        if rows:
            with self._cond:
                self._last_rx_wall = time.monotonic()
                self._cond.notify_all()

    def _datagram(self, data: bytes, fast: bool) -> int:
        """Handle the MAVLink frames of one datagram (``fast``: positions straight into the track); returns
        the track samples added that way (their waiters not yet woken)."""
        rows = 0
        at, n = 0, len(data)
        while at < n:
            if data[at] != fastmav.MAGIC_V2 or at + 12 > n:
                self._parse_slowly(data[at:])  # MAVLink 1, garbage or a cut frame: pymavlink sorts it out
                return rows
            length, incompat = data[at + 1], data[at + 2]
            end = at + 12 + length + (fastmav.SIGNATURE_LEN if incompat & fastmav.IFLAG_SIGNED else 0)
            msgid = data[at + 7] | (data[at + 8] << 8) | (data[at + 9] << 16)
            if (fast and msgid == _LPN_ID and not incompat and end <= n and data[at + 5] == self.target_system
                    and data[at + 6] == self.target_component and fastmav.frame_ok(data, at, length, _LPN_CRC_EXTRA)):
                self._write_tlog(data[at:end])
                t_ms, x, y, z, vx, vy, vz = fastmav.unpack_payload(data, at + 10, length, _LPN_UNPACKER)
                t = t_ms / 1000.0
                with self._cond:
                    if t >= self._sim_time:
                        self._sim_time = t
                        self._have_time = True
                    self._track.append((t, x, y, z, vx, vy, vz))
                rows += 1
            else:
                self._parse_slowly(data[at:min(end, n)])
            at = end
        return rows

    def _parse_slowly(self, frames: bytes) -> None:
        """Parse bytes with pymavlink (robust parsing: bad bytes come back as BAD_DATA) and handle each message."""
        for msg in self.mav.mav.parse_buffer(frames) or ():
            self._handle_safely(msg)

    def _handle_safely(self, msg: Any) -> None:
        try:
            self._handle(msg)
        except Exception as exc:  # keep reading; the waiters report it
            self._reader_error = f"ground station failed on {msg.get_type()}: {exc!r}"

    def _write_tlog(self, buf: bytes) -> None:
        with self._tlog_lock:
            if self._tlog is not None:
                usec = int(time.time() * 1.0e6) & ~3
                self._tlog.write(struct.pack(">Q", usec) + buf)

    def _log_sent(self, msg: Any, *args: Any, **kwargs: Any) -> None:
        self._write_tlog(msg.get_msgbuf())

    def _send(self, fn: Callable[..., None], *args: Any) -> None:
        with self._send_lock:
            fn(*args)

    def _handle(self, msg: Any) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            self.bad_packets += 1
            return
        self._write_tlog(msg.get_msgbuf())
        src, comp = msg.get_srcSystem(), msg.get_srcComponent()
        if self.target_system is None and mtype == "HEARTBEAT" and comp == 1 and _is_vehicle(msg):
            self.target_system = src
        if src != self.target_system or comp != self.target_component:
            return
        with self._cond:
            self._last_rx_wall = time.monotonic()
            t_ms = getattr(msg, "time_boot_ms", None)
            if t_ms is not None:
                t = float(t_ms) / 1000.0
                if t >= self._sim_time:
                    self._sim_time = t
                    self._have_time = True
            self._update_state(mtype, msg)
            self._cond.notify_all()
        for types, q in list(self._subs):
            if mtype in types:
                q.put(msg)

    def _update_state(self, mtype: str, msg: Any) -> None:
        if mtype == "HEARTBEAT":
            self._note("armed", int(bool(msg.base_mode & _ARMED)))
            self._heartbeat = msg
        elif mtype == "LOCAL_POSITION_NED":
            self._track.append((msg.time_boot_ms / 1000.0, msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz))
        elif mtype == "MISSION_ITEM_REACHED":
            self._reached.append((int(msg.seq), self._sim_time))
        elif mtype == "MISSION_CURRENT":
            self._mission_seq = int(msg.seq)
            self._note("current", int(msg.seq))
            self._mission_total = int(getattr(msg, "total", 0))
            self._mission_state = int(getattr(msg, "mission_state", 0))
        elif mtype == "EXTENDED_SYS_STATE":
            self._landed_state = int(msg.landed_state)
            self._note("landed", int(msg.landed_state))
        elif mtype == "SYS_STATUS":
            self._health = int(msg.onboard_control_sensors_health)
            self._note("health", self._health)
        elif mtype == "HOME_POSITION":
            self._home = _origin_or_none(msg.latitude, msg.longitude, msg.altitude)
        elif mtype == "GPS_GLOBAL_ORIGIN":
            self._origin = _origin_or_none(msg.latitude, msg.longitude, msg.altitude)
        elif mtype == "AUTOPILOT_VERSION":
            self._capabilities = int(msg.capabilities)
        elif mtype == "PARAM_VALUE":
            self._param_types[msg.param_id] = int(msg.param_type)
        elif mtype == "STATUSTEXT":
            text_id = int(getattr(msg, "id", 0) or 0)
            if text_id == 0:  # the whole message (or a MAVLink 1 sender)
                self._emit_text(int(msg.severity), msg.text)
                return
            before = self._text_chunks.get(text_id)
            pending, whole = add_text_chunk(before, int(msg.severity), int(getattr(msg, "chunk_seq", 0)),
                                            msg.text, time.monotonic())
            if whole is not None:
                self._text_chunks.pop(text_id, None)
                self._emit_text(before.severity if before is not None else int(msg.severity), whole)
            elif pending is not None:
                self._text_chunks[text_id] = pending

    def _emit_text(self, severity: int, text: str) -> None:
        entry = (self._sim_time, severity, text)
        self._statustexts.append(entry)
        if self._on_statustext is not None:
            self._on_statustext(*entry)

    def _flush_text_chunks(self, older_than: float) -> None:
        """Show the long STATUSTEXTs whose last chunk has not come since ``older_than`` (lock held)."""
        for text_id, chunks in list(self._text_chunks.items()):
            if chunks.started <= older_than:
                del self._text_chunks[text_id]
                self._emit_text(chunks.severity, join_text_chunks(chunks) + "...")

    def _note(self, kind: str, value: int) -> None:
        """Record a change of the vehicle's armed state, current mission item, landed state or health,
        stamped as it arrives (a waiter looks only after the reader's batch, TELEMETRY_BATCH_S of wall
        time, ~0.2 s simulated at 50x: the timeline keeps each change and when it came)."""
        if self._last_noted.get(kind) != value:
            self._last_noted[kind] = value
            self._timeline.append((self._sim_time, kind, value))

    @contextmanager
    def _subscription(self, *types: str) -> Iterator[queue.Queue]:
        """A queue receiving the vehicle's messages of these types while the block runs."""
        entry = (frozenset(types), queue.Queue())
        self._subs.append(entry)
        try:
            yield entry[1]
        finally:
            self._subs.remove(entry)

    # -- state -----------------------------------------------------------------------------------------

    def sim_time(self) -> float:
        """The vehicle's latest simulated time, s (from its telemetry time stamps)."""
        with self._cond:
            return self._sim_time

    @property
    def track(self) -> list[tuple[float, float, float, float]]:
        """Every LOCAL_POSITION_NED received: (t s, north m, east m, down m), oldest first."""
        with self._cond:
            return [p[:4] for p in self._track]

    def track_with_velocity(self) -> np.ndarray:
        """The track as an (n, 7) array: t, north, east, down (m), v_north, v_east, v_down (m/s)."""
        with self._cond:
            return np.array(self._track, dtype=float).reshape(-1, 7)

    def position_ned(self) -> np.ndarray:
        """The latest local position (north, east, down), m; GcsError if none was received."""
        with self._cond:
            if not self._track:
                raise GcsError("no LOCAL_POSITION_NED received from the vehicle yet")
            return np.array(self._track[-1][1:4])

    @property
    def armed(self) -> bool:
        with self._cond:
            return self._heartbeat is not None and bool(self._heartbeat.base_mode & _ARMED)

    @property
    def mode(self) -> str:
        """The vehicle's PX4 mode name from its latest heartbeat ("" before the first)."""
        with self._cond:
            return "" if self._heartbeat is None else px4_mode_name(self._heartbeat.custom_mode)

    @property
    def landed_state(self) -> int | None:
        """MAV_LANDED_STATE from EXTENDED_SYS_STATE (1 on ground, 2 in air, 3 takeoff, 4 landing)."""
        with self._cond:
            return self._landed_state

    @property
    def mission_state(self) -> int | None:
        """MISSION_CURRENT.mission_state (2 not started, 3 active, 5 complete), None before one."""
        with self._cond:
            return self._mission_state

    @property
    def mission_seq(self) -> int | None:
        with self._cond:
            return self._mission_seq

    @property
    def reached(self) -> list[tuple[int, float]]:
        """(seq, sim time s) of each MISSION_ITEM_REACHED since the last upload."""
        with self._cond:
            return list(self._reached)

    @property
    def timeline(self) -> list[tuple[float, str, int]]:
        """(sim time s, kind, value) of each change: "armed" (0/1), "current" (MISSION_CURRENT.seq),
        "landed" (MAV_LANDED_STATE), "health" (SYS_STATUS onboard_control_sensors_health). "current"
        restarts at each mission upload."""
        with self._cond:
            return list(self._timeline)

    @property
    def statustexts(self) -> list[tuple[float, int, str]]:
        """(sim time s, severity, text) of every STATUSTEXT received."""
        with self._cond:
            return list(self._statustexts)

    def origin(self) -> GeoOrigin | None:
        """The origin of the vehicle's local NED frame: GPS_GLOBAL_ORIGIN, else HOME_POSITION."""
        with self._cond:
            return self._origin or self._home

    @property
    def home(self) -> GeoOrigin | None:
        """The vehicle's home from HOME_POSITION (None before one)."""
        with self._cond:
            return self._home

    def _bytewise(self) -> bool:
        if self._capabilities is not None:
            return bool(self._capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE)
        return self._heartbeat is not None and self._heartbeat.autopilot == _AUTOPILOT_PX4

    # -- waiting -----------------------------------------------------------------------------------------

    def _check_alive(self) -> None:
        """Raise GcsError if the reader thread failed or the vehicle's processes ended (lock may be held)."""
        if self._reader_error is not None:
            raise GcsError(self._reader_error)
        if self._health_check is not None:
            problem = self._health_check()
            if problem:
                raise GcsError(problem)

    def wait_until(self, predicate: Callable[[], Any], timeout_sim: float, what: str) -> Any:
        """Wait until ``predicate()`` (called under the state lock) returns a truthy value; return it.

        ``timeout_sim``: simulated seconds from now. Also fails after ``wall_margin + timeout_sim /
        min_speedup`` wall seconds, and when nothing has come from the vehicle for ``stall_timeout``
        wall seconds. ``what`` names the event in the VehicleTimeout message.
        """
        wall_start = time.monotonic()
        wall_cap = self._wall_margin + timeout_sim / self._min_speedup
        with self._cond:
            deadline = self._sim_time + timeout_sim
            while True:
                value = predicate()
                if value:
                    return value
                now = time.monotonic()
                if self._have_time and self._sim_time >= deadline:
                    raise VehicleTimeout(f"{what}: not within {timeout_sim:g} s of simulated time "
                                         f"(vehicle time {self._sim_time:.1f} s)")
                if now - wall_start > wall_cap:
                    raise VehicleTimeout(f"{what}: not within the wall-clock cap of {wall_cap:.0f} s "
                                         f"(vehicle time {self._sim_time:.1f} s)")
                if self._last_rx_wall is not None and now - self._last_rx_wall > self._stall_timeout:
                    self._check_alive()
                    raise VehicleTimeout(f"{what}: nothing received from the vehicle for "
                                         f"{self._stall_timeout:g} s (wall)")
                self._cond.wait(0.25)
                self._check_alive()

    def run_for(self, sim_seconds: float) -> float:
        """Let the simulation run ``sim_seconds`` of simulated time; returns the sim time then."""
        end = self.sim_time() + sim_seconds
        return self.wait_until(lambda: self._sim_time >= end and self._sim_time, sim_seconds + 1.0,
                               f"running {sim_seconds:g} s")

    def wait_heartbeat(self, timeout_wall: float = 60.0) -> Any:
        """Wait (wall clock) for the vehicle's first HEARTBEAT; returns it."""
        end = time.monotonic() + timeout_wall
        with self._cond:
            while self._heartbeat is None:
                if time.monotonic() > end:
                    raise VehicleTimeout(f"no HEARTBEAT from the vehicle on UDP port {self.port} "
                                         f"within {timeout_wall:g} s")
                self._cond.wait(0.25)
                self._check_alive()
            return self._heartbeat

    def wait_ready(self, timeout_wall: float = 60.0, require_home: bool = True) -> None:
        """Wait until the vehicle heartbeats, streams its position and (``require_home``) knows its home.

        Also asks for AUTOPILOT_VERSION, which tells how the vehicle encodes integer parameters.
        """
        self.wait_heartbeat(timeout_wall)
        for msg_id in (mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, mavlink.MAVLINK_MSG_ID_HOME_POSITION):
            self._send(self.mav.mav.command_long_send, self.target_system, self.target_component,
                       mavlink.MAV_CMD_REQUEST_MESSAGE, 0, msg_id, 0, 0, 0, 0, 0, 0)
        end = time.monotonic() + timeout_wall
        with self._cond:
            while not self._track or (require_home and self._home is None and self._origin is None):
                if time.monotonic() > end:
                    missing = "LOCAL_POSITION_NED (is its simulator link up?)" if not self._track else "HOME_POSITION"
                    raise VehicleTimeout(f"the vehicle sends no {missing} within {timeout_wall:g} s")
                self._cond.wait(0.25)
                self._check_alive()

    # -- commands ---------------------------------------------------------------------------------------

    def command_long(self, command: int, *params: float, timeout_wall: float = 1.0, retries: int = 3,
                     check: bool = True) -> int | None:
        """Send COMMAND_LONG (params 1..7, missing ones 0) and return the COMMAND_ACK result.

        Re-sends (confirmation + 1) when no ack arrives within ``timeout_wall``; IN_PROGRESS
        extends the wait. With ``check``, anything but ACCEPTED raises CommandError.
        """
        if len(params) > 7:
            raise ValueError("COMMAND_LONG has 7 parameters")
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        result: int | None = None
        with self._subscription("COMMAND_ACK") as q:
            for confirmation in range(retries + 1):
                self._send(self.mav.mav.command_long_send, self.target_system, self.target_component,
                           command, confirmation, *p)
                end = time.monotonic() + timeout_wall
                while (left := end - time.monotonic()) > 0:
                    try:
                        ack = q.get(timeout=left)
                    except queue.Empty:
                        break
                    if ack.command != command:
                        continue
                    result = int(ack.result)
                    if result == mavlink.MAV_RESULT_IN_PROGRESS:
                        end = time.monotonic() + 10.0 * timeout_wall
                        continue
                    if check and result != mavlink.MAV_RESULT_ACCEPTED:
                        raise CommandError(command, result, self._latest_text())
                    return result
                self._check_alive()
        if check:
            raise CommandError(command, result, self._latest_text())
        return result

    def _latest_text(self) -> str:
        texts = self.statustexts
        return texts[-1][2] if texts else ""

    def set_message_interval(self, message_id: int, rate_hz: float) -> bool:
        """Ask for a message at ``rate_hz`` (vehicle time); True if the vehicle accepted."""
        interval = -1.0 if rate_hz <= 0 else 1e6 / rate_hz
        result = self.command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, message_id, interval, check=False)
        return result == mavlink.MAV_RESULT_ACCEPTED

    def set_mode(self, name: str, timeout_wall: float = 5.0) -> None:
        """Switch to PX4 mode ``name`` (a key of PX4_MODES) with MAV_CMD_DO_SET_MODE; wait for the heartbeat."""
        key = name.upper()
        if key not in PX4_MODES:
            raise ValueError(f"unknown mode {name!r}; known: {', '.join(PX4_MODES)}")
        main, sub = PX4_MODES[key]
        base = _CUSTOM_MODE_ENABLED | (_ARMED if self.armed else 0)
        self.command_long(mavlink.MAV_CMD_DO_SET_MODE, base, main, sub)
        want = px4_custom_mode(main, sub)
        self._wait_heartbeat_state(lambda hb: hb.custom_mode == want, f"mode {key}", timeout_wall)

    def _wait_heartbeat_state(self, test: Callable[[Any], bool], what: str, timeout_wall: float) -> None:
        end = time.monotonic() + timeout_wall
        with self._cond:
            while self._heartbeat is None or not test(self._heartbeat):
                if time.monotonic() > end:
                    raise VehicleTimeout(f"the vehicle's HEARTBEAT does not show {what} after {timeout_wall:g} s")
                self._cond.wait(0.1)

    @property
    def ready_to_arm(self) -> bool:
        """The vehicle's pre-arm checks pass (SYS_STATUS health bit PREARM_CHECK): sensors healthy, the
        estimator converged, home known."""
        with self._cond:
            return bool(self._health & mavlink.MAV_SYS_STATUS_PREARM_CHECK)

    def wait_ready_to_arm(self, timeout_sim: float = 60.0) -> float:
        """Wait until the pre-arm checks pass (the estimator needs some seconds of GPS); returns the sim time."""
        return self.wait_until(lambda: self._health & mavlink.MAV_SYS_STATUS_PREARM_CHECK and self._sim_time,
                               timeout_sim, "ready to arm (pre-arm checks)")  # fmt: skip

    def wait_held(self, hold_s: float, timeout_sim: float | None = None) -> float:
        """Wait until the simulation holds at SIM_HOLD_T = ``hold_s`` (its clock stops there); returns it.

        While it holds, whatever this ground station does (arm, start a mission, set parameters)
        happens at the same simulated instant in every run; ``release_hold`` lets time go on.
        """
        period = 0.05  # the slowest default stream with a time stamp (ATTITUDE) comes every 50 ms
        self.wait_until(lambda: self._sim_time >= hold_s - period, (timeout_sim or hold_s) + 5.0, "the hold")
        if self._sim_time >= hold_s:  # a message stamped at the hold itself: the clock cannot pass it
            return hold_s
        still_since, last = time.monotonic(), self._sim_time
        with self._cond:
            while time.monotonic() - still_since < 0.3:  # wall clock by design: the sim clock has stopped
                if self._sim_time >= hold_s:  # the message stamped at the hold came after all
                    break
                self._cond.wait(0.05)
                if self._sim_time != last:
                    still_since, last = time.monotonic(), self._sim_time
        return hold_s

    def release_hold(self) -> None:
        """Let simulated time go on after ``wait_held`` (SIM_HOLD_T = 0)."""
        self.set_param("SIM_HOLD_T", 0.0)

    def arm(self, force: bool = False, timeout_wall: float = 10.0, timeout_sim: float = 60.0) -> None:
        """Arm (MAV_CMD_COMPONENT_ARM_DISARM) once the pre-arm checks pass (unless ``force``); retries while
        the vehicle says TEMPORARILY_REJECTED."""
        if not force:
            self.wait_ready_to_arm(timeout_sim)
        end = time.monotonic() + timeout_wall
        while True:
            result = self.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196 if force else 0, check=False)
            if result == mavlink.MAV_RESULT_ACCEPTED:
                break
            if result != mavlink.MAV_RESULT_TEMPORARILY_REJECTED or time.monotonic() > end:
                raise CommandError(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, result, self._latest_text())
            time.sleep(0.2)  # protocol retry, wall clock by design
        self._wait_heartbeat_state(lambda hb: bool(hb.base_mode & _ARMED), "armed", 5.0)

    def disarm(self, force: bool = False) -> None:
        """Disarm (refused in flight unless ``force``)."""
        self.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196 if force else 0)
        self._wait_heartbeat_state(lambda hb: not hb.base_mode & _ARMED, "disarmed", 5.0)

    def takeoff(self, alt: float, timeout_sim: float = 60.0, tolerance: float = 0.3) -> float:
        """Arm if needed, take off to ``alt`` m above home, and wait until there; returns the sim time.

        NAV_TAKEOFF's param7 is AMSL under PX4's conventions, so it is home's altitude plus ``alt``;
        before a HOME_POSITION is known, all-NaN params with MIS_TAKEOFF_ALT set (as MAVSDK does).
        """
        if not (math.isfinite(alt) and alt > 0):
            raise ValueError(f"takeoff altitude must be a positive number of metres, got {alt!r}")
        if not self.armed:
            self.arm()
        home = self.home or self.origin()
        nan = math.nan
        if home is not None:
            self.command_long(mavlink.MAV_CMD_NAV_TAKEOFF, nan, nan, nan, nan, nan, nan, home.alt + alt)
        else:
            self.set_param("MIS_TAKEOFF_ALT", alt)
            self.command_long(mavlink.MAV_CMD_NAV_TAKEOFF, nan, nan, nan, nan, nan, nan, nan)
        return self.wait_until(
            lambda: self._track and -self._track[-1][3] >= alt - tolerance and self._sim_time,
            timeout_sim, f"take-off to {alt:g} m")

    def land(self) -> None:
        """Land where the vehicle is (MAV_CMD_NAV_LAND with NaN position)."""
        nan = math.nan
        self.command_long(mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, nan, nan, nan, nan)

    # -- parameters -------------------------------------------------------------------------------------

    def get_param(self, name: str, timeout_wall: float = 1.0, retries: int = 3) -> float:
        """The vehicle's value of parameter ``name`` (PARAM_REQUEST_READ); ParamError if it has none."""
        msg = self._param_exchange(
            name, lambda: self._send(self.mav.mav.param_request_read_send, self.target_system,
                                     self.target_component, name.encode("ascii"), -1),
            timeout_wall, retries)
        return decode_param(msg.param_value, msg.param_type, self._bytewise())

    def set_param(self, name: str, value: float, timeout_wall: float = 1.0, retries: int = 3) -> float:
        """Set parameter ``name`` (PARAM_SET) and return the value the vehicle reports back.

        ParamError if the vehicle does not know the name or keeps a different value (refused).
        """
        value = float(value)
        if not math.isfinite(value):
            raise ParamError(f"{name}: value must be finite, got {value!r}")
        ptype = self._param_types.get(name)
        if ptype is None:
            self.get_param(name, timeout_wall, retries)
            ptype = self._param_types[name]
        carried = encode_param(value, ptype, self._bytewise())
        msg = self._param_exchange(
            name, lambda: self._send(self.mav.mav.param_set_send, self.target_system, self.target_component,
                                     name.encode("ascii"), carried, ptype),
            timeout_wall, retries)
        applied = decode_param(msg.param_value, msg.param_type, self._bytewise())
        if not math.isclose(applied, value, rel_tol=1e-6, abs_tol=1e-6):
            text = self._latest_text()
            raise ParamError(f"{name}: the vehicle kept {applied:g} instead of {value:g}" + (f" ({text})" if text else ""))
        return applied

    def _param_exchange(self, name: str, send: Callable[[], None], timeout_wall: float, retries: int) -> Any:
        if not name or len(name) > 16 or not name.isascii():
            raise ParamError(f"parameter name must be 1-16 ASCII characters, got {name!r}")
        with self._subscription("PARAM_VALUE") as q:
            for _ in range(retries + 1):
                send()
                end = time.monotonic() + timeout_wall
                while (left := end - time.monotonic()) > 0:
                    try:
                        msg = q.get(timeout=left)
                    except queue.Empty:
                        break
                    if msg.param_id == name:
                        return msg
                self._check_alive()
        text = self._latest_text()
        raise ParamError(f"{name}: no PARAM_VALUE from the vehicle (unknown parameter?)" + (f" ({text})" if text else ""))

    def inject(self, name: str, value: float) -> float:
        """Set a simulator disturbance (a SIM_* parameter, relayed by the autopilot to the simulator)."""
        if not name.startswith("SIM_"):
            raise ValueError(f"inject() sets SIM_* simulator parameters, got {name!r}; use set_param()")
        return self.set_param(name, value)

    # -- missions -----------------------------------------------------------------------------------------

    def upload_mission(self, mission: str | Path | Mission | Sequence[Any], timeout_wall: float = 1.5, retries: int = 5) -> int:
        """Upload a mission and return its number of items.

        ``mission``: a file (QGC WPL 110 or QGC .plan), a Mission, or items with MISSION_ITEM_INT
        fields. A .plan's geofence and rally points are uploaded too (``upload_plan``); when the
        vehicle refuses them a ``PlanWarning`` says so and the mission is flown without them.
        The GCS side of the MAVLink mission protocol: MISSION_COUNT, then each MISSION_REQUEST_INT
        (or legacy MISSION_REQUEST) answered with MISSION_ITEM_INT, until MISSION_ACK. COUNT is
        re-sent while nothing is requested; ``retries`` silent periods of ``timeout_wall`` cancel.
        Progress (reached items, mission state) restarts on success. MissionUploadError if refused.
        """
        if isinstance(mission, (str, Path)):
            result = self.upload_plan(mission, timeout_wall, retries)
            for problem in result.refused:
                warnings.warn(problem, PlanWarning, stacklevel=2)
            return result.mission_items
        items = mission.items if isinstance(mission, Mission) else tuple(mission)
        n = self.upload_items(items, 0, timeout_wall, retries)
        with self._cond:
            self._reached.clear()
            self._timeline = [e for e in self._timeline if e[1] != "current"]
            self._last_noted.pop("current", None)
            self._mission_state = None
            self._mission_seq = None
            self._mission_total = n
        return n

    def upload_plan(self, path: str | Path, timeout_wall: float = 1.5, retries: int = 5) -> "PlanUpload":
        """Upload a QGC .plan (mission, then geofence and rally points) or a WPL file; returns what went up.

        A refused fence or rally list (MISSION_ACK error, e.g. a vehicle without geofence support)
        is reported in ``PlanUpload.refused`` and the rest goes on; a refused mission raises
        MissionUploadError. ValueError for a bad file.
        """
        from quadsim.planfile import MISSION_TYPE_FENCE, MISSION_TYPE_RALLY, fence_items, load_plan_or_wpl, rally_items

        mission, fence, rally = load_plan_or_wpl(path)
        n = self.upload_mission(mission, timeout_wall, retries)
        sent: dict[str, int] = {}
        refused: list[str] = []
        for what, items, mtype in (("geofence", fence_items(fence), MISSION_TYPE_FENCE),
                                   ("rally points", rally_items(rally), MISSION_TYPE_RALLY)):
            if not items:
                continue
            try:
                sent[what] = self.upload_items(items, mtype, timeout_wall, retries)
            except MissionUploadError as exc:
                if exc.result is None:
                    raise
                refused.append(f"{path}: the vehicle refused the {what} ({len(items)} items), flying the mission "
                               f"without them: {exc}")
        return PlanUpload(n, sent.get("geofence", 0), sent.get("rally points", 0), tuple(refused))

    def upload_items(self, items: Sequence[Any], mission_type: int = 0, timeout_wall: float = 1.5,
                     retries: int = 5) -> int:
        """Upload a list of ``mission_type`` (0 mission, 1 fence, 2 rally) with the mission protocol; returns the count.

        MissionUploadError (with the MAV_MISSION_RESULT in ``.result``) when the vehicle refuses,
        with ``.result`` None when it stops answering.
        """
        items = tuple(items)
        n = len(items)
        kind = {0: "mission", 1: "geofence", 2: "rally point list"}.get(mission_type, f"mission type {mission_type}")
        sent: set[int] = set()
        silent = 0
        with self._subscription("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK") as q:
            self._send(self.mav.mav.mission_count_send, self.target_system, self.target_component, n, mission_type)
            while True:
                try:
                    msg = q.get(timeout=timeout_wall)
                except queue.Empty:
                    silent += 1
                    self._check_alive()
                    if silent > retries:
                        self._send(self.mav.mav.mission_ack_send, self.target_system, self.target_component,
                                   mavlink.MAV_MISSION_OPERATION_CANCELLED, mission_type)
                        raise MissionUploadError(f"{kind} upload timed out after {len(sent)} of {n} items")
                    if not sent:
                        self._send(self.mav.mav.mission_count_send, self.target_system, self.target_component, n,
                                   mission_type)
                    continue
                if getattr(msg, "mission_type", 0) != mission_type:
                    continue
                silent = 0
                if msg.get_type() == "MISSION_ACK":
                    if msg.type == mavlink.MAV_MISSION_ACCEPTED and len(sent) == n:
                        return n
                    if msg.type == mavlink.MAV_MISSION_ACCEPTED:
                        continue  # an ack of an earlier transfer
                    where = f" at item {max(sent)}" if sent else ""
                    raise MissionUploadError(
                        f"the vehicle refused the {kind}{where}: {_enum_name('MAV_MISSION_RESULT', msg.type)}"
                        + (f" ({self._latest_text()})" if self._latest_text() else ""), int(msg.type))
                seq = int(msg.seq)
                if not 0 <= seq < n:
                    continue
                it = items[seq]
                self._send(self.mav.mav.mission_item_int_send, self.target_system, self.target_component, seq,
                           it.frame, it.command, it.current, it.autocontinue, it.param1, it.param2, it.param3,
                           it.param4, int(it.x), int(it.y), float(it.z), mission_type)
                sent.add(seq)

    def download_items(self, mission_type: int = 0, timeout_wall: float = 1.5, retries: int = 5) -> tuple[MissionItem, ...]:
        """Download the vehicle's list of ``mission_type`` (0 mission, 1 fence, 2 rally); returns its items.

        MISSION_REQUEST_LIST, MISSION_COUNT, then MISSION_REQUEST_INT for each item (re-sent after
        ``timeout_wall`` of silence, ``retries`` times), and a final MISSION_ACK. MissionDownloadError
        when the vehicle refuses (a MISSION_ACK error instead of a count) or stops answering.
        """
        kind = {0: "mission", 1: "geofence", 2: "rally points"}.get(mission_type, f"mission type {mission_type}")
        ts, tc = self.target_system, self.target_component

        def exchange(send: Callable[[], None], want: Callable[[Any], bool], what: str) -> Any:
            for _ in range(retries + 1):
                send()
                end = time.monotonic() + timeout_wall
                while (left := end - time.monotonic()) > 0:
                    try:
                        msg = q.get(timeout=left)
                    except queue.Empty:
                        break
                    if getattr(msg, "mission_type", 0) != mission_type:
                        continue
                    if msg.get_type() == "MISSION_ACK" and msg.type != mavlink.MAV_MISSION_ACCEPTED:
                        raise MissionDownloadError(
                            f"the vehicle refused the {kind} download: {_enum_name('MAV_MISSION_RESULT', msg.type)}"
                            + (f" ({self._latest_text()})" if self._latest_text() else ""))
                    if want(msg):
                        return msg
                self._check_alive()
            raise MissionDownloadError(f"{kind} download: no {what} from the vehicle")

        with self._subscription("MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ACK") as q:
            count = exchange(lambda: self._send(self.mav.mav.mission_request_list_send, ts, tc, mission_type),
                             lambda m: m.get_type() == "MISSION_COUNT", "MISSION_COUNT")
            items = []
            for seq in range(int(count.count)):
                msg = exchange(lambda: self._send(self.mav.mav.mission_request_int_send, ts, tc, seq, mission_type),
                               lambda m, seq=seq: m.get_type() == "MISSION_ITEM_INT" and m.seq == seq,
                               f"MISSION_ITEM_INT {seq}")
                items.append(item_from_int_message(msg))
            self._send(self.mav.mav.mission_ack_send, ts, tc, mavlink.MAV_MISSION_ACCEPTED, mission_type)
        return tuple(items)

    def download_plan(self, timeout_wall: float = 1.5, retries: int = 5) -> "PlanDownload":
        """What the vehicle holds: its mission and, when it has them, its geofence and rally points.

        A vehicle that refuses the fence or rally download (no support) gives empty ones and a
        note in ``PlanDownload.notes``; a refused mission download raises MissionDownloadError.
        """
        from quadsim.planfile import MISSION_TYPE_FENCE, MISSION_TYPE_RALLY, Geofence, fence_from_items, rally_from_items

        mission = Mission(self.download_items(0, timeout_wall, retries))
        notes: list[str] = []
        fence, rally = Geofence(), ()
        try:
            fence = fence_from_items(self.download_items(MISSION_TYPE_FENCE, timeout_wall, retries))
        except (MissionDownloadError, ValueError) as exc:
            notes.append(f"geofence not saved: {exc}")
        try:
            rally = rally_from_items(self.download_items(MISSION_TYPE_RALLY, timeout_wall, retries))
        except (MissionDownloadError, ValueError) as exc:
            notes.append(f"rally points not saved: {exc}")
        home = self.home
        return PlanDownload(mission, fence, tuple(rally), None if home is None else (home.lat, home.lon, home.alt),
                            tuple(notes))

    def start_mission(self, timeout_sim: float = 5.0) -> None:
        """Start the uploaded mission the PX4 way: mode MISSION, then arm (arming on the ground starts it).

        Falls back to MAV_CMD_MISSION_START when the vehicle refuses the mode or does not start.
        """
        try:
            self.set_mode("MISSION")
        except (CommandError, VehicleTimeout):
            if not self.armed:
                self.arm()
            self.command_long(mavlink.MAV_CMD_MISSION_START, 0, 0)
            return
        if not self.armed:
            self.arm()
        try:
            self.wait_until(lambda: self._mission_state == MISSION_STATE_ACTIVE or self._reached, timeout_sim,
                            "mission start")
        except VehicleTimeout:
            self.command_long(mavlink.MAV_CMD_MISSION_START, 0, 0)

    def _item_reached_at(self, seq: int) -> float | None:
        for s, t in self._reached:
            if s == seq:
                return t
        return None

    def wait_item_reached(self, seq: int, timeout_sim: float = 120.0) -> float:
        """Wait for MISSION_ITEM_REACHED(seq); returns the sim time it came (at once if it already did)."""
        return self.wait_until(lambda: self._item_reached_at(seq), timeout_sim, f"mission item {seq} reached")

    def mission_complete(self) -> bool:
        """True once the vehicle reports the mission COMPLETE (or, without mission_state, its last item reached)."""
        with self._cond:
            return self._complete()

    def _complete(self) -> bool:
        if self._mission_state == MISSION_STATE_COMPLETE:
            return True
        total = self._mission_total
        return self._mission_state == 0 and bool(total) and self._item_reached_at(total - 1) is not None

    def wait_mission_complete(self, timeout_sim: float = 600.0) -> float:
        """Wait until the mission is complete; returns the sim time."""
        return self.wait_until(lambda: self._complete() and self._sim_time, timeout_sim, "mission complete")

    def wait_landed(self, timeout_sim: float = 120.0, disarmed: bool = True) -> float:
        """Wait until landed (EXTENDED_SYS_STATE on ground) and, with ``disarmed``, disarmed; returns the sim time."""
        def landed() -> float | bool:
            ok = self._landed_state == LANDED_ON_GROUND
            if disarmed:
                ok = ok and self._heartbeat is not None and not self._heartbeat.base_mode & _ARMED
            return ok and self._sim_time

        return self.wait_until(landed, timeout_sim, "landed" + (" and disarmed" if disarmed else ""))


def _is_vehicle(hb: Any) -> bool:
    return hb.type not in (mavlink.MAV_TYPE_GCS, mavlink.MAV_TYPE_GIMBAL, mavlink.MAV_TYPE_ADSB,
                           mavlink.MAV_TYPE_ONBOARD_CONTROLLER) and hb.autopilot != mavlink.MAV_AUTOPILOT_INVALID


def _origin_or_none(lat_e7: int, lon_e7: int, alt_mm: int) -> GeoOrigin | None:
    try:
        return GeoOrigin(lat_e7 / 1e7, lon_e7 / 1e7, alt_mm / 1000.0)
    except ValueError:
        return None
