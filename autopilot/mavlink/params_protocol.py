"""The MAVLink parameter protocol (mavlink-devguide ``services/parameter.md``), vehicle side.

- PARAM_REQUEST_LIST: every parameter as PARAM_VALUE to the requesting link, paced by ``tick()``
  (``chunk`` values per call, at most one chunk per ``chunk_interval`` s of wall time), so the
  main loop stays responsive and a ground station's receive buffer is not flooded. A new request
  from the same link restarts its stream.
- PARAM_REQUEST_READ: by index (``param_index >= 0``) or by name (``param_index == -1``); an
  unknown name or index gets no PARAM_VALUE, as the protocol says.
- PARAM_SET: applied if valid, refused (with a STATUSTEXT saying why) if not; either way the
  current value is broadcast as PARAM_VALUE to every link (the protocol's acknowledgement).
  ``on_change(name, value)`` is called after every accepted set, even if the value did not
  change: for a trigger parameter (SIM_SHOVE_TIME ...) setting the same value again means "again".

Value encoding: under ``Profile.PX4`` an INT32 value travels bytewise in the float
(``struct`` int32 -> float32), which is what QGC, MAVSDK and, for a PX4 heartbeat, MAVProxy
decode; under ``Profile.GENERIC`` it is the float's value (C cast), the only encoding every
tool reads the same way under a non-PX4 heartbeat (docs/ground-stations.md §5.1). Incoming PARAM_SET values
are decoded by the message's own param_type with the same rule.

Requests are accepted when addressed to our system (or 0, broadcast) and to our component
(or 0, MAV_COMP_ID_ALL: QGC and pymavlink address parameters that way).
"""

from __future__ import annotations

import logging
import math
import struct
import time
from typing import Any, Callable

from pymavlink.dialects.v20 import common as mavlink

from autopilot.mavlink.commands import statustext
from autopilot.mavlink.modes import Profile
from autopilot.parameters import INT32, ParamDef, ParamError, ParamStore

log = logging.getLogger(__name__)

MAV_PARAM_TYPE = {INT32: mavlink.MAV_PARAM_TYPE_INT32, "REAL32": mavlink.MAV_PARAM_TYPE_REAL32}
"""MAV_PARAM_TYPE of each table type."""

# Bytewise decoding of an integer PARAM_SET: the union's first bytes hold the value (MAV_PARAM_TYPE 1-8).
_INT_FORMATS = {1: "<B", 2: "<b", 3: "<H", 4: "<h", 5: "<I", 6: "<i", 7: "<I", 8: "<i"}


def encode_value(d: ParamDef, value: float, profile: Profile) -> float:
    """PARAM_VALUE.param_value for a value of ``d``."""
    if d.ptype == INT32 and profile is Profile.PX4:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def decode_value(raw: float, param_type: int, profile: Profile) -> float:
    """The number a PARAM_SET carries, given its param_type and our profile."""
    fmt = _INT_FORMATS.get(int(param_type))
    if fmt is not None and profile is Profile.PX4:
        data = struct.pack("<f", raw)
        return float(struct.unpack(fmt, data[: struct.calcsize(fmt)])[0])
    return float(raw)


def param_name(raw: Any) -> str:
    """A param_id field as text (pymavlink gives str; raw bytes are accepted too)."""
    if isinstance(raw, (bytes, bytearray)):
        raw = bytes(raw).split(b"\0", 1)[0].decode("ascii", errors="replace")
    return str(raw).split("\0", 1)[0]


class ParamProtocol:
    """Serves a ParamStore to ground stations."""

    def __init__(
        self,
        store: ParamStore,
        send: Callable[[Any, Any], None],
        broadcast: Callable[[Any], None],
        sysid: int,
        compid: int = 1,
        profile: Profile = Profile.PX4,
        on_change: Callable[[str, float], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
        chunk: int = 20,
        chunk_interval: float = 0.01,
    ) -> None:
        """``send(msg, link)`` answers one link, ``broadcast(msg)`` goes to all; ``clock`` is wall time, s."""
        self.store = store
        self._send = send
        self._broadcast = broadcast
        self.sysid = sysid
        self.compid = compid
        self.profile = profile
        self.on_change = on_change
        self._clock = clock
        self.chunk = max(1, int(chunk))
        self.chunk_interval = chunk_interval
        self._streams: list[list[Any]] = []  # [link, next index], in request order
        self._last_chunk = -math.inf
        self._text_id = 0
        self.refused = 0
        """PARAM_SETs refused (unknown name, read-only, bad value)."""

    # incoming

    def handle(self, msg: Any, link: Any) -> bool:
        """Process a parameter message; True if it was one (whether or not it was for us)."""
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_LIST":
            if self._for_us(msg):
                self._start_stream(link)
        elif kind == "PARAM_REQUEST_READ":
            if self._for_us(msg):
                self._read(msg, link)
        elif kind == "PARAM_SET":
            if self._for_us(msg):
                self._set(msg)
        else:
            return False
        return True

    def _for_us(self, msg: Any) -> bool:
        return msg.target_system in (0, self.sysid) and msg.target_component in (0, self.compid)

    def _start_stream(self, link: Any) -> None:
        for stream in self._streams:
            if stream[0] is link:
                stream[1] = 0
                return
        self._streams.append([link, 0])

    def _read(self, msg: Any, link: Any) -> None:
        index = int(msg.param_index)
        if index < 0:
            name = param_name(msg.param_id)
            if name not in self.store:
                log.info("PARAM_REQUEST_READ for unknown parameter %r", name)
                return
            index = self.store.index_of(name)
        elif index >= self.store.count:
            log.info("PARAM_REQUEST_READ for index %d of %d", index, self.store.count)
            return
        self._send(self.value_message(index), link)

    def _set(self, msg: Any) -> None:
        name = param_name(msg.param_id)
        if name not in self.store:
            self.refused += 1
            self._broadcast_text(f"Unknown parameter {name}")
            return
        try:
            value = decode_value(msg.param_value, msg.param_type, self.profile)
            value = self.store.set(name, value)
        except ParamError as exc:
            self.refused += 1
            self._broadcast_text(str(exc))
        else:
            if self.on_change is not None:
                self.on_change(name, value)
        self._broadcast(self.value_message(self.store.index_of(name)))

    def _broadcast_text(self, text: str) -> None:
        self._text_id = self._text_id % 0xFFFF + 1
        for m in statustext(mavlink.MAV_SEVERITY_WARNING, text, self._text_id):
            self._broadcast(m)

    # outgoing

    def value_message(self, index: int) -> Any:
        """PARAM_VALUE of the parameter at ``index``."""
        d, value = self.store.by_index(index)
        return mavlink.MAVLink_param_value_message(
            d.name.encode("ascii"),
            encode_value(d, value, self.profile),
            MAV_PARAM_TYPE[d.ptype],
            self.store.count,
            index,
        )

    def notify(self, name: str) -> None:
        """Broadcast ``name``'s current value (after a change made other than by PARAM_SET)."""
        self._broadcast(self.value_message(self.store.index_of(name)))

    @property
    def streaming(self) -> bool:
        """True while a PARAM_REQUEST_LIST answer is still being sent."""
        return bool(self._streams)

    def tick(self) -> None:
        """Send the next chunk of any PARAM_REQUEST_LIST answers (call from the main loop)."""
        if not self._streams:
            return
        now = self._clock()
        if now - self._last_chunk < self.chunk_interval:
            return
        self._last_chunk = now
        budget = self.chunk
        while budget > 0 and self._streams:
            stream = self._streams[0]
            link, index = stream
            self._send(self.value_message(index), link)
            budget -= 1
            if index + 1 >= self.store.count:
                self._streams.pop(0)
            else:
                stream[1] = index + 1
                # Round-robin: a second ground station is not kept waiting behind the first.
                self._streams.append(self._streams.pop(0))
