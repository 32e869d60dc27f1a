"""MAVLink 2 framing without pymavlink's generic codec: the one place both processes frame bytes.

The simulator link carries a few message types at 250 Hz each way, and ground-station telemetry
is sent on several links; pymavlink's pure-Python ``pack`` and byte-by-byte parser cost 4-7 us
per message, most of the lockstep budget. The pieces here frame the same bytes (MAVLink 2,
unsigned, trailing zeros of the payload truncated as the spec asks) from pymavlink's generated
message metadata (wire-order ``struct`` format, ``crc_extra``, id) and its C CRC (fastcrc, which
pymavlink itself uses when installed). tests/test_fastmav.py checks them bit for bit against
pymavlink.
"""

from __future__ import annotations

import inspect
import operator
import struct
from typing import Any, Callable

from numba import njit
from pymavlink.dialects.v20 import common as mavlink

MAGIC_V2 = 0xFD
IFLAG_SIGNED = 0x01
SIGNATURE_LEN = 13
_HEADER = struct.Struct("<BBBBBBHB")  # len, incompat, compat, seq, sysid, compid, msgid (low 16, high 8)
_MAGIC = b"\xfd"
CRC_EXTRA = {msgid: bytes((cls.crc_extra,)) for msgid, cls in mavlink.mavlink_map.items()}
"""The CRC extra byte of every message of the common dialect, by id."""


@njit(cache=True, error_model="numpy")
def x25_accumulate(crc, b):
    """One byte into MAVLink's CRC-16/MCRF4XX (X.25), as pymavlink's x25crc.accumulate (for compiled framing)."""
    tmp = (b ^ crc) & 0xFF
    tmp = (tmp ^ (tmp << 4)) & 0xFF
    return ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF


@njit(cache=True, error_model="numpy")
def frame_in_place(out, at, size, seq, sysid, compid, msgid, crc_extra):
    """Frame the payload already at out[at + 10 : at + 10 + size] as an unsigned MAVLink 2 message starting
    at out[at] (header, trailing-zero truncation, CRC); returns the frame's end offset. For compiled framers."""
    n = size
    while n > 1 and out[at + 10 + n - 1] == 0:  # MAVLink 2 drops trailing zeros, keeping at least one byte
        n -= 1
    out[at] = MAGIC_V2
    out[at + 1] = n
    out[at + 2] = 0  # incompat flags: unsigned
    out[at + 3] = 0  # compat flags
    out[at + 4] = seq
    out[at + 5] = sysid
    out[at + 6] = compid
    out[at + 7] = msgid & 0xFF
    out[at + 8] = (msgid >> 8) & 0xFF
    out[at + 9] = msgid >> 16
    end = at + 10 + n
    crc = 0xFFFF  # over everything after the magic byte, then the message's CRC extra
    for i in range(at + 1, end):
        crc = x25_accumulate(crc, out[i])
    crc = x25_accumulate(crc, crc_extra)
    out[end] = crc & 0xFF
    out[end + 1] = crc >> 8
    return end + 2


def crc16(data, initial: int = 0xFFFF) -> int:
    """MAVLink's CRC-16/MCRF4XX of ``data`` (any bytes-like object), continuing from ``initial``."""
    if mavlink.mcrf4xx is not None:
        return mavlink.mcrf4xx(data, initial)
    crc = mavlink.x25crc()  # pragma: no cover - pure Python, ~15 us per frame
    crc.crc = initial
    crc.accumulate(bytes(data))
    return crc.crc


class Framer:
    """Frames one message type: ``frame(seq, sysid, compid, *fields)`` with the fields in wire order.

    Wire order is the class's ``ordered_fieldnames`` (largest types first), arrays flattened.
    """

    __slots__ = ("_payload", "_extra", "_lo", "_hi")

    def __init__(self, cls: type[mavlink.MAVLink_message]):
        self._payload = cls.unpacker
        self._extra = bytes((cls.crc_extra,))
        self._lo = cls.id & 0xFFFF
        self._hi = cls.id >> 16

    def frame(self, seq: int, sysid: int, compid: int, *wire_fields) -> bytes:
        payload = self._payload.pack(*wire_fields).rstrip(b"\x00") or b"\x00"  # MAVLink 2 truncation, >= 1 byte
        body = _HEADER.pack(len(payload), 0, 0, seq, sysid, compid, self._lo, self._hi) + payload
        # The CRC covers everything after the magic byte, then the message's CRC extra.
        return _MAGIC + body + crc16(self._extra, crc16(body)).to_bytes(2, "little")


_Packer = tuple[Framer, Callable[[Any], tuple]]
_PACKERS: dict[type, _Packer | None] = {}


class Unbuilt:
    """A message to send, not built as a pymavlink object: its class and its constructor's arguments.

    Telemetry sends about a hundred stream messages per simulated second and reads none of them
    back; building each as a pymavlink object (~2 us) only for ``pack`` to read its fields again
    costs more than framing it. ``pack`` frames an Unbuilt straight from ``args``. Anything that
    reads it as a message (a field, ``get_type()``, ``to_dict()``, a pymavlink ``pack``) gets the
    pymavlink message ``cls(*args)``, built on first use, so it stands in for one everywhere.
    """

    __slots__ = ("cls", "args", "id", "crc_extra", "_msg")

    def __init__(self, cls: type[mavlink.MAVLink_message], *args: Any) -> None:
        self.cls = cls
        self.args = args
        # What the built message's ``id`` would say: the message id, or the field of that name
        # (BATTERY_STATUS has one, which shadows the message id in pymavlink's objects).
        self.crc_extra = cls.crc_extra
        self._msg = None
        at = _ID_FIELD.get(cls)
        self.id = cls.id if at is None else args[at] if at < len(args) else self.message().id

    def message(self) -> mavlink.MAVLink_message:
        """The pymavlink message (built once)."""
        msg = self._msg
        if msg is None:
            msg = self._msg = self.cls(*self.args)
        return msg

    def __getattr__(self, name: str) -> Any:
        return getattr(self.message(), name)

    def __repr__(self) -> str:
        return f"Unbuilt({self.message()!r})"


_ID_FIELD = {c: c.fieldnames.index("id") for c in mavlink.mavlink_map.values() if "id" in getattr(c, "fieldnames", ())}
"""The constructor position of a field called ``id`` (BATTERY_STATUS, RAW_IMU, ...), by message class."""


def _wire_of(cls: type) -> Callable[[tuple], tuple] | None:
    """The wire-order field values (arrays flattened) from ``cls``'s constructor arguments, or None
    if ``cls`` is not framed here (see ``_packer_of``)."""
    if _packer_of(cls) is None:
        return None
    params = list(inspect.signature(cls.__init__).parameters.values())[1:]
    names = [p.name for p in params]
    if sorted(names) != sorted(cls.ordered_fieldnames):
        return None
    defaults = tuple(p.default for p in params)
    order = [names.index(n) for n in cls.ordered_fieldnames]
    lengths = [n for n in cls.array_lengths]  # aligned with ordered_fieldnames
    count = len(names)
    if not any(lengths):
        get = operator.itemgetter(*order)
        if count == 1:
            return lambda args: (args + defaults[len(args):])[:1]
        return lambda args: get(args if len(args) == count else args + defaults[len(args):])

    def flat(args: tuple) -> tuple:
        if len(args) != count:
            args = args + defaults[len(args):]
        out: list = []
        for i, n in zip(order, lengths):
            if n:
                out.extend(args[i])
            else:
                out.append(args[i])
        return tuple(out)

    return flat


_WIRE: dict[type, tuple[Framer, Callable[[tuple], tuple]] | None] = {}


def pack(msg: mavlink.MAVLink_message, mav: mavlink.MAVLink) -> bytes:
    """``msg.pack(mav)``, bit for bit, framed here for an unsigned MAVLink 2 encoder (~3 us, not ~8).

    Telemetry packs about a hundred messages per simulated second. Messages whose class packs
    itself differently (char fields, a ``pack`` of its own, such as the extension-carrying ones of
    the mission protocol) and signed or MAVLink 1 encoders go through pymavlink's ``pack``.
    Unlike pymavlink's, the message keeps no copy of its frame (``get_msgbuf``): sent messages are
    not read back.
    """
    cls = type(msg)
    if cls is Unbuilt:
        return _pack_unbuilt(msg, mav)
    try:
        packer = _PACKERS[cls]
    except KeyError:
        packer = _PACKERS[cls] = _packer_of(cls)
    if packer is None or mav.signing.sign_outgoing or mavlink.WIRE_PROTOCOL_VERSION != "2.0":
        return msg.pack(mav)
    framer, values = packer
    return framer.frame(mav.seq, mav.srcSystem, mav.srcComponent, *values(msg))


def _pack_unbuilt(msg: Unbuilt, mav: mavlink.MAVLink) -> bytes:
    cls = msg.cls
    try:
        wire = _WIRE[cls]
    except KeyError:
        fields = _wire_of(cls)
        wire = _WIRE[cls] = None if fields is None else (Framer(cls), fields)
    if wire is None or mav.signing.sign_outgoing or mavlink.WIRE_PROTOCOL_VERSION != "2.0":
        return msg.message().pack(mav)
    framer, fields = wire
    return framer.frame(mav.seq, mav.srcSystem, mav.srcComponent, *fields(msg.args))


def _packer_of(cls: type) -> _Packer | None:
    pack_fn = getattr(cls, "pack", None)
    if getattr(pack_fn, "__module__", None) != mavlink.__name__ or "char" in getattr(cls, "fieldtypes", ["char"]):
        return None  # a pack of its own, or strings (their raw bytes are kept apart): pymavlink's pack
    names = list(cls.ordered_fieldnames)
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))  # aligned in wire order
    if not any(lengths.get(n, 0) for n in names):
        get = operator.attrgetter(*names)
        return Framer(cls), (get if len(names) > 1 else (lambda m: (get(m),)))

    def flat(m: Any) -> tuple:
        out: list = []
        for n in names:
            v = getattr(m, n)
            if lengths.get(n, 0):
                out.extend(v)
            else:
                out.append(v)
        return tuple(out)

    return Framer(cls), flat


def resequence(frame: bytearray, seq: int, crc_extra: bytes) -> None:
    """Give an unsigned MAVLink 2 frame another sequence number (and the CRC that goes with it)."""
    frame[4] = seq
    crc = crc16(crc_extra, crc16(memoryview(frame)[1:-2]))
    frame[-2] = crc & 0xFF
    frame[-1] = crc >> 8


def frame_ok(data, start: int, length: int, crc_extra: bytes) -> bool:
    """True if the unsigned-part CRC of the frame at ``data[start:]`` with payload ``length`` checks out."""
    crc_at = start + 10 + length
    mv = memoryview(data)
    return crc16(crc_extra, crc16(mv[start + 1 : crc_at])) == data[crc_at] | (data[crc_at + 1] << 8)


def unpack_payload(data, start: int, length: int, unpacker: struct.Struct) -> tuple:
    """Unpack a MAVLink 2 payload, restoring the trailing zeros the sender truncated."""
    size = unpacker.size
    if length >= size:
        return unpacker.unpack_from(data, start)
    return unpacker.unpack(bytes(data[start : start + length]) + bytes(size - length))


__all__ = ["CRC_EXTRA", "Framer", "Unbuilt", "crc16", "frame_in_place", "frame_ok", "pack", "resequence", "unpack_payload", "x25_accumulate", "mavlink"]
