"""The MAVLink mission microservice, vehicle side (mavlink-devguide en/services/mission.md).

Upload: MISSION_COUNT -> MISSION_REQUEST_INT 0..n-1 -> items -> MISSION_ACK(ACCEPTED, opaque_id).
Download: MISSION_REQUEST_LIST -> MISSION_COUNT(n, opaque_id) -> one item per request.
Clear: MISSION_CLEAR_ALL -> MISSION_ACK(ACCEPTED).

The rules ground stations depend on (docs/ground-stations.md 1.3, 2.6, 3.1, 4):
- Updates are atomic: items are staged and replace the stored mission only when the whole
  upload is accepted; an error or an abandoned upload leaves the stored mission as it was.
- Each item is validated on receipt and refused with its specific MAV_MISSION_RESULT.
- An out-of-order or duplicate item is dropped and the expected one re-requested (a NACK with
  MAV_MISSION_INVALID_SEQUENCE makes QGC abort unless the vehicle is ArduPilot).
- Requests go out as MISSION_REQUEST_INT; after an uploader answered with a float MISSION_ITEM
  the next request mirrors it (MISSION_REQUEST), as PX4 does. Both item messages are accepted
  at any time. On download MISSION_REQUEST_INT gets MISSION_ITEM_INT and MISSION_REQUEST gets
  the float MISSION_ITEM.
- One upload at a time: a second partner that tries to change the mission (MISSION_COUNT,
  MISSION_CLEAR_ALL) during an upload gets MISSION_ACK(MAV_MISSION_DENIED). Downloads only read,
  so several partners may download at once (QGC downloads on connect, MAVProxy too), each from
  the mission its MISSION_COUNT announced.
- Time-outs run on the wall clock (docs/conventions.md, Time): a waited-for item is re-requested after
  250 ms up to 5 times, then the upload is cancelled. A download has no final-ACK requirement
  (MAVProxy never sends one): it returns to idle after 1.5 s without a request.
- Three lists, one per mission_type: MISSION (0), FENCE (1: MAV_CMD_NAV_FENCE_*, checked by
  autopilot.navigation.geofence) and RALLY (2: MAV_CMD_NAV_RALLY_POINT, autopilot.navigation.rally),
  each uploaded, downloaded, cleared (MISSION_CLEAR_ALL with its type, or ALL) and persisted on its
  own (mission.json, fence.json, rally.json in the state folder), as PX4's mavlink_mission.cpp does.
  A fence is checked item by item on receipt and as a whole after the last item (polygons closed,
  vertex counts consistent); a refused list gets its MAV_MISSION_RESULT and the stored one stays.
- The one-upload-at-a-time rule spans the three types (PX4's _transfer_in_progress): while QGC
  uploads its Plan's fence, a second ground station's rally upload is denied too. PX4 answers
  such an intruder with MAV_MISSION_ERROR; MAV_MISSION_DENIED is used here because it says what
  happened (the guide's "operation denied"), and the intruder may retry after the transfer.

pymavlink 2.4.50's dialects predate the opaque_id / mission_id extension fields (MAVLink
common.xml, 2024), so MISSION_COUNT, MISSION_ACK and MISSION_CURRENT are sent through small
subclasses that append them; extension fields do not change CRC_EXTRA, and a receiver with an
older dialect simply does not see them.
"""

from __future__ import annotations

import enum
import logging
import math
import struct
import time
from collections import Counter
from dataclasses import dataclass
from typing import Any, Callable

from pymavlink.dialects.v20 import common as mavlink

from autopilot.mission import (
    Mission,
    MissionItem,
    check_item,
    check_mission,
    item_from_message,
    mission_from_json,
    mission_to_json,
    result_name,
    to_float_message,
    to_int_message,
)
from autopilot.navigation.geofence import Fence, check_fence_item
from autopilot.navigation.items import ItemListError
from autopilot.navigation.rally import RallyPoint, check_rally_item, rally_from_items

log = logging.getLogger(__name__)

MISSION_FILE = "mission.json"
"""Name of the stored mission in the state folder."""
FENCE_FILE = "fence.json"
"""Name of the stored geofence (its FENCE items) in the state folder."""
RALLY_FILE = "rally.json"
"""Name of the stored rally points (their RALLY items) in the state folder."""

MISSION = mavlink.MAV_MISSION_TYPE_MISSION
FENCE = mavlink.MAV_MISSION_TYPE_FENCE
RALLY = mavlink.MAV_MISSION_TYPE_RALLY
ALL = mavlink.MAV_MISSION_TYPE_ALL

_STATUSTEXT_LEN = 50


# ---------------------------------------------------------------- messages with extension fields


def _pack_with_extensions(msg: Any, base: type, mav: Any, ext_format: str, ext_values: tuple,
                          force_mavlink1: bool) -> bytes:
    if force_mavlink1:  # MAVLink 1 has no extension fields
        return base.pack(msg, mav, force_mavlink1=True)
    payload = base.unpacker.pack(*(getattr(msg, name) for name in base.ordered_fieldnames))
    return msg._pack(mav, base.crc_extra, payload + struct.pack(ext_format, *ext_values))


class MissionCountMessage(mavlink.MAVLink_mission_count_message):
    """MISSION_COUNT with its opaque_id extension (uint32)."""

    fieldnames = [*mavlink.MAVLink_mission_count_message.fieldnames, "opaque_id"]

    def __init__(self, target_system: int, target_component: int, count: int, mission_type: int = 0,
                 opaque_id: int = 0) -> None:
        super().__init__(target_system, target_component, count, mission_type)
        self._fieldnames = MissionCountMessage.fieldnames
        self.opaque_id = opaque_id

    def pack(self, mav: Any, force_mavlink1: bool = False) -> bytes:
        return _pack_with_extensions(self, mavlink.MAVLink_mission_count_message, mav, "<I",
                                     (self.opaque_id,), force_mavlink1)


class MissionAckMessage(mavlink.MAVLink_mission_ack_message):
    """MISSION_ACK with its opaque_id extension (uint32)."""

    fieldnames = [*mavlink.MAVLink_mission_ack_message.fieldnames, "opaque_id"]

    def __init__(self, target_system: int, target_component: int, type: int, mission_type: int = 0,
                 opaque_id: int = 0) -> None:
        super().__init__(target_system, target_component, type, mission_type)
        self._fieldnames = MissionAckMessage.fieldnames
        self.opaque_id = opaque_id

    def pack(self, mav: Any, force_mavlink1: bool = False) -> bytes:
        return _pack_with_extensions(self, mavlink.MAVLink_mission_ack_message, mav, "<I",
                                     (self.opaque_id,), force_mavlink1)


class MissionCurrentMessage(mavlink.MAVLink_mission_current_message):
    """MISSION_CURRENT with the mission_id, fence_id and rally_points_id extensions (uint32 each),
    for the telemetry stream: MAVSDK MissionRaw detects mission changes from mission_id."""

    fieldnames = [*mavlink.MAVLink_mission_current_message.fieldnames, "mission_id", "fence_id", "rally_points_id"]

    def __init__(self, seq: int, total: int = 0, mission_state: int = 0, mission_mode: int = 0,
                 mission_id: int = 0, fence_id: int = 0, rally_points_id: int = 0) -> None:
        super().__init__(seq, total, mission_state, mission_mode)
        self._fieldnames = MissionCurrentMessage.fieldnames
        self.mission_id = mission_id
        self.fence_id = fence_id
        self.rally_points_id = rally_points_id

    def pack(self, mav: Any, force_mavlink1: bool = False) -> bytes:
        return _pack_with_extensions(self, mavlink.MAVLink_mission_current_message, mav, "<III",
                                     (self.mission_id, self.fence_id, self.rally_points_id), force_mavlink1)


_ID_OFFSETS = {"MISSION_COUNT": 5, "MISSION_ACK": 4, "MISSION_CURRENT": 6}


def opaque_id_of(msg: Any) -> int:
    """opaque_id of a MISSION_COUNT / MISSION_ACK (mission_id of a MISSION_CURRENT), also for a
    message decoded by a pymavlink dialect that does not know the field (read from its bytes)."""
    kind = msg.get_type()
    for name in ("opaque_id", "mission_id"):
        if hasattr(msg, name):
            return int(getattr(msg, name))
    buf = msg.get_msgbuf()
    if kind not in _ID_OFFSETS or not buf or buf[0] != 0xFD:  # MAVLink 1 carries no extensions
        return 0
    payload = bytes(buf[10:10 + buf[1]]).ljust(_ID_OFFSETS[kind] + 4, b"\0")  # trailing zeros are trimmed on the wire
    return struct.unpack_from("<I", payload, _ID_OFFSETS[kind])[0]


# ---------------------------------------------------------------- the protocol


LIST_TYPES = (MISSION, FENCE, RALLY)
"""The mission_types the vehicle stores a list of."""
_FILES = {MISSION: MISSION_FILE, FENCE: FENCE_FILE, RALLY: RALLY_FILE}
_NAMES = {MISSION: "mission", FENCE: "geofence", RALLY: "rally points"}


class TransferState(enum.Enum):
    """What the protocol is doing (MissionProtocol.state)."""

    IDLE = "idle"
    UPLOAD = "upload"
    DOWNLOAD = "download"


@dataclass(frozen=True)
class _Partner:
    """A ground station: its MAVLink identity and the link it talks on."""

    sysid: int
    compid: int
    link: Any

    def same(self, other: "_Partner") -> bool:
        return self.sysid == other.sysid and self.compid == other.compid and self.link == other.link


@dataclass
class _Upload:
    partner: _Partner
    count: int
    items: list
    deadline: float = math.inf
    last_request: float = -math.inf
    retries_left: int = 0
    int_mode: bool = True
    mode_toggled: bool = False
    mission_type: int = MISSION

    @property
    def expected(self) -> int:
        return len(self.items)


@dataclass
class _Download:
    partner: _Partner
    mission: Mission  # what MISSION_COUNT announced: later uploads do not change an ongoing download
    deadline: float
    mission_type: int = MISSION


@dataclass(frozen=True)
class _CompletedUpload:
    """An accepted upload whose final ACK may have been lost: its last item re-sent gets it again."""

    partner: _Partner
    last_seq: int
    ack: MissionAckMessage
    until: float
    mission_type: int = MISSION


def check_list_item(item: MissionItem, mission_type: int) -> tuple[int, str]:
    """(MAV_MISSION_RESULT, reason) of one item of a list of ``mission_type``, checked on receipt."""
    if mission_type == FENCE:
        return check_fence_item(item)
    if mission_type == RALLY:
        return check_rally_item(item)
    return check_item(item)


def check_list(items: tuple[MissionItem, ...], mission_type: int) -> tuple[int, int, str, Any]:
    """(MAV_MISSION_RESULT, first bad seq or -1, reason, parsed) of a whole list of ``mission_type``.

    ``parsed`` is the Fence / tuple of RallyPoint / Mission of an accepted list (None if refused).
    """
    if mission_type == MISSION:
        code, bad, reason = check_mission(items)
        return code, bad, reason, Mission(items) if code == mavlink.MAV_MISSION_ACCEPTED else None
    try:
        parsed = Fence.from_items(items) if mission_type == FENCE else rally_from_items(items)
    except ItemListError as exc:
        reason = str(exc)
        prefix = f"{'fence' if mission_type == FENCE else 'rally'} item {exc.seq}: "
        return exc.result, exc.seq, reason[len(prefix):] if reason.startswith(prefix) else reason, None
    return mavlink.MAV_MISSION_ACCEPTED, -1, "", parsed


class MissionProtocol:
    """The vehicle side of the mission protocol for the MISSION, FENCE and RALLY lists.

    One upload at a time, of any type; a second uploader (or a clear from another partner during
    an upload) gets MAV_MISSION_DENIED. Downloads are read-only and served to any number of
    partners at once, each from the list its MISSION_COUNT announced, so QGC's download on connect
    never fails because MAVProxy or a script is downloading too.
    """

    def __init__(
        self,
        storage: Any,
        send: Callable[[Any, Any], None],
        broadcast: Callable[[Any], None],
        sysid: int,
        compid: int = 1,
        on_mission_changed: Callable[[Mission], None] | None = None,
        on_set_current: Callable[[int], Any] | None = None,
        capacity: int = 1000,
        clock: Callable[[], float] = time.monotonic,
        *,
        timeout: float = 1.5,
        item_timeout: float = 0.25,
        retries: int = 5,
        current_seq: Callable[[], int] | None = None,
        on_fence_changed: Callable[[Fence], None] = lambda fence: None,
        on_rally_changed: Callable[[tuple[RallyPoint, ...]], None] = lambda points: None,
    ) -> None:
        """storage: a StateDir (load_json / save_json); send(msg, link) replies on the link a request
        came from; broadcast(msg) goes to every link. on_mission_changed(mission) is called after an
        accepted upload or clear of the mission, on_fence_changed(fence) and on_rally_changed(points)
        after one of the fence or the rally points; on_set_current(seq) answers MISSION_SET_CURRENT
        (truthy, or an object whose .result is 0, means success). capacity: most items of each list.
        clock: wall-clock seconds. timeout: a download partner's idle time-out, s; item_timeout: wait
        for a requested item before re-requesting it, s; retries: re-requests before an upload is
        cancelled. current_seq() (optional) gives the executor's current item, flagged `current` in
        mission downloads."""
        if not 0 <= capacity <= 0xFFFF:
            raise ValueError(f"capacity must be in [0, 65535], got {capacity}")
        self._storage = storage
        self._send = send
        self._broadcast = broadcast
        self.sysid = sysid
        self.compid = compid
        self._on_mission_changed = on_mission_changed
        self._on_fence_changed = on_fence_changed
        self._on_rally_changed = on_rally_changed
        self._on_set_current = on_set_current
        self.capacity = capacity
        self._clock = clock
        self._timeout = timeout
        self._item_timeout = item_timeout
        self._retries = retries
        self._current_seq = current_seq
        self.counters: Counter[str] = Counter()
        """Dropped and unusual traffic by reason (not_for_us, ignored, out_of_sequence, retries,
        timeouts, denied, rejected), for logs and tests."""
        self.load_error = ""
        """Why a stored list could not be used at start ("" if all could)."""
        self._lists: dict[int, Mission] = {}
        self._fence = Fence()
        self._rally: tuple[RallyPoint, ...] = ()
        errors = []
        for mt in LIST_TYPES:
            items, parsed, error = self._load(mt)
            self._set(mt, items, parsed)
            if error:
                errors.append(error)
        self.load_error = "; ".join(errors)
        self._upload: _Upload | None = None
        self._downloads: list[_Download] = []
        self._completed: _CompletedUpload | None = None
        self._handlers: dict[str, Callable[[Any, _Partner], None]] = {
            "MISSION_COUNT": self._on_count,
            "MISSION_ITEM_INT": self._on_item,
            "MISSION_ITEM": self._on_item,
            "MISSION_REQUEST_LIST": self._on_request_list,
            "MISSION_REQUEST_INT": self._on_request,
            "MISSION_REQUEST": self._on_request,
            "MISSION_ACK": self._on_ack,
            "MISSION_CLEAR_ALL": self._on_clear_all,
            "MISSION_SET_CURRENT": self._on_set_current_msg,
            "MISSION_WRITE_PARTIAL_LIST": self._on_partial,
            "MISSION_REQUEST_PARTIAL_LIST": self._on_partial,
        }

    # ------------------------------------------------------------ public

    @property
    def mission(self) -> Mission:
        """The stored (accepted) mission."""
        return self._lists[MISSION]

    @property
    def fence(self) -> Fence:
        """The stored (accepted) geofence; Fence() when there is none."""
        return self._fence

    @property
    def rally(self) -> tuple[RallyPoint, ...]:
        """The stored (accepted) rally points."""
        return self._rally

    def items(self, mission_type: int) -> Mission:
        """The stored list of ``mission_type`` (MISSION, FENCE or RALLY) as sent on download."""
        return self._lists[mission_type]

    def list_id(self, mission_type: int) -> int:
        """opaque_id of the stored list (MISSION_CURRENT's mission_id, fence_id, rally_points_id)."""
        return self._lists[mission_type].opaque_id

    @property
    def state(self) -> TransferState:
        """UPLOAD while an upload runs, DOWNLOAD while any partner downloads, else IDLE."""
        if self._upload is not None:
            return TransferState.UPLOAD
        return TransferState.DOWNLOAD if self._downloads else TransferState.IDLE

    def handle(self, msg: Any, link: Any) -> bool:
        """Process one received message; True if it was a mission message addressed to us."""
        handler = self._handlers.get(msg.get_type())
        if handler is None:
            return False
        target = (getattr(msg, "target_system", None), getattr(msg, "target_component", None))
        if target[0] != self.sysid or target[1] not in (self.compid, 0):
            self.counters["not_for_us"] += 1
            return False
        handler(msg, _Partner(msg.get_srcSystem(), msg.get_srcComponent(), link))
        return True

    def tick(self) -> None:
        """Run the wall-clock time-outs; call often (every loop pass)."""
        now = self._clock()
        if self._completed is not None and now >= self._completed.until:
            self._completed = None
        self._downloads = [d for d in self._downloads if now < d.deadline]  # finished without ACK, or gone
        up = self._upload
        if up is not None and now >= up.deadline:
            if up.retries_left > 0:
                up.retries_left -= 1
                self.counters["retries"] += 1
                self._request(up)
            else:
                self.counters["timeouts"] += 1
                log.warning("%s upload from %d/%d: no item %d after %d requests; cancelled", _NAMES[up.mission_type],
                            up.partner.sysid, up.partner.compid, up.expected, self._retries + 1)
                self._upload = None
                self._ack(up.partner, mavlink.MAV_MISSION_OPERATION_CANCELLED, up.mission_type)

    def set_mission(self, mission: Mission) -> int:
        """Replace the stored mission locally (e.g. from a file); returns a MAV_MISSION_RESULT.

        MAV_MISSION_DENIED while an upload is in progress, the validation error for an invalid
        mission; otherwise it is stored, persisted and announced like an upload.
        """
        if self._upload is not None:
            return mavlink.MAV_MISSION_DENIED
        if len(mission) > self.capacity:
            return mavlink.MAV_MISSION_NO_SPACE
        code, _, _ = check_mission(mission.items)
        if code != mavlink.MAV_MISSION_ACCEPTED:
            return code
        self._store(MISSION, mission, mission)
        self._announce(MISSION)
        return mavlink.MAV_MISSION_ACCEPTED

    # ------------------------------------------------------------ storage

    def _load(self, mt: int) -> tuple[Mission, Any, str]:
        """(items, parsed, error) of the stored list of type mt; an unusable one loads as empty."""
        empty = Mission()
        obj = self._storage.load_json(_FILES[mt], None)
        if obj is None:
            return empty, check_list((), mt)[3], ""
        try:
            items = mission_from_json(obj)
        except ValueError as exc:
            error = f"stored {_NAMES[mt]} unreadable: {exc}"
        else:
            code, bad, reason, parsed = check_list(items.items, mt)
            if code == mavlink.MAV_MISSION_ACCEPTED:
                return items, parsed, ""
            error = f"stored {_NAMES[mt]} item {bad} invalid: {result_name(code)}: {reason}"
        log.warning("%s; starting with none", error)
        return empty, check_list((), mt)[3], error

    def _set(self, mt: int, items: Mission, parsed: Any) -> None:
        self._lists[mt] = items
        if mt == FENCE:
            self._fence = parsed
        elif mt == RALLY:
            self._rally = parsed

    def _store(self, mt: int, items: Mission, parsed: Any, partner: _Partner | None = None) -> None:
        self._set(mt, items, parsed)
        if not self._storage.save_json(_FILES[mt], mission_to_json(items)):
            what = {MISSION: "Mission", FENCE: "Geofence", RALLY: "Rally points"}[mt]
            self._statustext(f"{what} not saved to disk (kept in memory)", mavlink.MAV_SEVERITY_WARNING, partner)

    def _announce(self, mt: int) -> None:
        if mt == MISSION:
            if self._on_mission_changed is not None:
                self._on_mission_changed(self.mission)
        elif mt == FENCE:
            self._on_fence_changed(self._fence)
        else:
            self._on_rally_changed(self._rally)

    # ------------------------------------------------------------ sending

    def _ack(self, partner: _Partner, result: int, mission_type: int, opaque_id: int = 0) -> MissionAckMessage:
        msg = MissionAckMessage(partner.sysid, partner.compid, result, mission_type, opaque_id)
        self._send(msg, partner.link)
        return msg

    def _statustext(self, text: str, severity: int, partner: _Partner | None = None) -> None:
        msg = mavlink.MAVLink_statustext_message(severity, text.encode("ascii", "replace")[:_STATUSTEXT_LEN])
        if partner is None:
            self._broadcast(msg)
        else:
            self._send(msg, partner.link)

    def _request(self, up: _Upload) -> None:
        p = up.partner
        cls = mavlink.MAVLink_mission_request_int_message if up.int_mode else mavlink.MAVLink_mission_request_message
        self._send(cls(p.sysid, p.compid, up.expected, up.mission_type), p.link)
        up.last_request = self._clock()
        up.deadline = up.last_request + self._item_timeout

    # ------------------------------------------------------------ partners

    def _uploader(self, who: _Partner) -> bool:
        return self._upload is not None and self._upload.partner.same(who)

    def _refuse_intruder(self, msg: Any, who: _Partner) -> bool:
        """MISSION_ACK(DENIED) to a partner that would change a list during another's upload (of any type)."""
        if self._upload is None or self._upload.partner.same(who):
            return False
        self.counters["denied"] += 1
        self._ack(who, mavlink.MAV_MISSION_DENIED, getattr(msg, "mission_type", MISSION))
        return True

    def _end_download(self, who: _Partner) -> _Download | None:
        for d in self._downloads:
            if d.partner.same(who):
                self._downloads.remove(d)
                return d
        return None

    def _end_transfers_of(self, who: _Partner) -> None:
        """A partner starting something new has given up what it was doing."""
        self._end_download(who)
        if self._uploader(who):
            self._upload = None

    # ------------------------------------------------------------ handlers

    def _on_count(self, msg: Any, who: _Partner) -> None:
        if self._refuse_intruder(msg, who):
            return
        self._end_transfers_of(who)
        self._completed = None
        mt, count = msg.mission_type, msg.count
        if mt not in LIST_TYPES:
            self._ack(who, mavlink.MAV_MISSION_UNSUPPORTED, mt)
            return
        if count > self.capacity:
            self._ack(who, mavlink.MAV_MISSION_NO_SPACE, mt)
            self._statustext(f"{_NAMES[mt].capitalize()} of {count} items, room for {self.capacity}",
                             mavlink.MAV_SEVERITY_WARNING, who)
            return
        if count == 0:
            self._accept(mt, Mission(), check_list((), mt)[3], who)
            return
        self._upload = _Upload(who, count, [], retries_left=self._retries, mission_type=mt)
        self._request(self._upload)

    def _on_item(self, msg: Any, who: _Partner) -> None:
        up = self._upload
        if up is None or not up.partner.same(who):
            done = self._completed
            if (up is None and done is not None and done.partner.same(who) and msg.seq == done.last_seq
                    and getattr(msg, "mission_type", MISSION) == done.mission_type):
                self._send(done.ack, who.link)  # our final ACK was lost and the uploader re-sent its last item
            else:
                self.counters["ignored"] += 1
            return
        if msg.seq != up.expected or getattr(msg, "mission_type", MISSION) != up.mission_type:
            self.counters["out_of_sequence"] += 1
            # A duplicate just after our request for the next item answers a retried request; that
            # request is still in flight, and asking again at once would double all further traffic.
            if msg.seq > up.expected or self._clock() - up.last_request >= self._item_timeout / 2:
                self._request(up)
            return
        try:
            item = item_from_message(msg)
        except ValueError as exc:
            self._reject(up, mavlink.MAV_MISSION_ERROR, msg.seq, str(exc))
            return
        code, reason = check_list_item(item, up.mission_type)
        if code != mavlink.MAV_MISSION_ACCEPTED:
            self._reject(up, code, item.seq, reason)
            return
        up.items.append(item)
        up.int_mode = msg.get_type() == "MISSION_ITEM_INT"
        up.retries_left = self._retries
        if up.expected < up.count:
            self._request(up)
            return
        items = tuple(up.items)
        code, bad, reason, parsed = check_list(items, up.mission_type)
        if code != mavlink.MAV_MISSION_ACCEPTED:
            self._reject(up, code, bad, reason)
            return
        self._upload = None
        self._accept(up.mission_type, Mission(items), parsed, who)

    def _reject(self, up: _Upload, code: int, seq: int, reason: str) -> None:
        """End the upload with an error; the stored list stays as it was."""
        self._upload = None
        self.counters["rejected"] += 1
        self._ack(up.partner, code, up.mission_type)
        # A STATUSTEXT holds 50 characters: the reasons put their key word first.
        kind = {MISSION: "Item", FENCE: "Fence item", RALLY: "Rally item"}[up.mission_type]
        text = f"{kind} {seq}: {reason}" if seq >= 0 else f"{_NAMES[up.mission_type].capitalize()}: {reason}"
        log.warning("%s upload from %d/%d refused (%s): %s", _NAMES[up.mission_type], up.partner.sysid,
                    up.partner.compid, result_name(code), reason)
        self._statustext(text, mavlink.MAV_SEVERITY_WARNING, up.partner)

    def _accept(self, mt: int, items: Mission, parsed: Any, who: _Partner) -> None:
        self._store(mt, items, parsed, who)
        ack = self._ack(who, mavlink.MAV_MISSION_ACCEPTED, mt, items.opaque_id)
        if len(items):
            self._completed = _CompletedUpload(who, len(items) - 1, ack, self._clock() + self._timeout, mt)
        self._announce(mt)

    def _on_request_list(self, msg: Any, who: _Partner) -> None:
        self._end_transfers_of(who)
        mt = msg.mission_type
        if mt not in LIST_TYPES:
            self._ack(who, mavlink.MAV_MISSION_UNSUPPORTED, mt)
            return
        stored = self._lists[mt]
        self._send(MissionCountMessage(who.sysid, who.compid, len(stored), mt, stored.opaque_id), who.link)
        if len(stored):
            self._downloads.append(_Download(who, stored, self._clock() + self._timeout, mt))

    def _on_request(self, msg: Any, who: _Partner) -> None:
        if self._uploader(who):
            self._upload = None  # the uploader now asks for items: it gave up its upload
        session = self._end_download(who)
        mt = msg.mission_type
        # A request outside a session is served too: MAVProxy re-requests after 2 s, we idle after 1.5 s.
        if session is not None and session.mission_type == mt:
            stored = session.mission
        else:
            stored = self._lists.get(mt, Mission())
        if mt not in LIST_TYPES or msg.seq >= len(stored):
            self._ack(who, mavlink.MAV_MISSION_ERROR, mt)
            self._statustext(f"Requested item {msg.seq}, {_NAMES.get(mt, 'list')} has {len(stored)}",
                             mavlink.MAV_SEVERITY_WARNING, who)
            return
        item = stored.items[msg.seq]
        if mt == MISSION and self._current_seq is not None:
            item = item.replace(current=int(msg.seq == self._current_seq()))
        convert = to_int_message if msg.get_type() == "MISSION_REQUEST_INT" else to_float_message
        self._send(convert(item, who.sysid, who.compid), who.link)
        self._downloads.append(_Download(who, stored, self._clock() + self._timeout, mt))

    def _on_ack(self, msg: Any, who: _Partner) -> None:
        if self._end_download(who) is not None:
            return  # the downloader's final ACK (or its cancel)
        up = self._upload
        if up is None or not up.partner.same(who):
            self.counters["ignored"] += 1
            return
        if msg.type == mavlink.MAV_MISSION_UNSUPPORTED and not up.mode_toggled:
            # The uploader cannot answer this request type (MAVSDK NACKs MISSION_REQUEST): switch once.
            up.mode_toggled = True
            up.int_mode = not up.int_mode
            self._request(up)
            return
        self._upload = None  # the uploader cancelled

    def _on_clear_all(self, msg: Any, who: _Partner) -> None:
        if self._refuse_intruder(msg, who):
            return
        self._end_transfers_of(who)
        self._completed = None
        mt = msg.mission_type
        if mt not in (*LIST_TYPES, ALL):
            self._ack(who, mavlink.MAV_MISSION_UNSUPPORTED, mt)
            return
        cleared = LIST_TYPES if mt == ALL else (mt,)
        for t in cleared:
            self._store(t, Mission(), check_list((), t)[3], who)
        self._ack(who, mavlink.MAV_MISSION_ACCEPTED, mt, self._lists[MISSION if mt == ALL else mt].opaque_id)
        for t in cleared:
            self._announce(t)

    def _on_set_current_msg(self, msg: Any, who: _Partner) -> None:
        seq, n = msg.seq, len(self.mission)
        if not 0 <= seq < n:
            self._statustext(f"Set current: item {seq} not in mission ({n} items)", mavlink.MAV_SEVERITY_WARNING)
            return
        result = self._on_set_current(seq) if self._on_set_current is not None else False
        code = getattr(result, "result", None)
        ok = (code == 0) if code is not None else bool(result)
        if not ok:  # success is reported by the MISSION_CURRENT stream (telemetry)
            text = getattr(result, "text", "") or f"Set current: item {seq} refused"
            self._statustext(text, mavlink.MAV_SEVERITY_WARNING)

    def _on_partial(self, msg: Any, who: _Partner) -> None:
        self._ack(who, mavlink.MAV_MISSION_UNSUPPORTED, getattr(msg, "mission_type", MISSION))
