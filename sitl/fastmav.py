"""MAVLink 2 framing for the few messages of the lockstep hot path, without pymavlink's generic codec.

The simulator link carries four message types at 250 Hz in each direction; pymavlink's
pure-Python encoder and byte-by-byte parser cost 4-7 us per message, most of the
lockstep budget. This codec frames the same bytes (MAVLink 2, unsigned, trailing zeros
of the payload truncated as the spec asks) from pymavlink's generated message metadata
(wire-order ``struct`` format, ``crc_extra``) and a C CRC (fastcrc, the one pymavlink
itself uses when installed), and parses a datagram of such frames with one ``struct``
call per message. Anything it does not know goes to the caller as raw frames, so the
caller can hand them to pymavlink. The output is bit-for-bit what pymavlink produces
(tests/test_fastmav.py checks it).
"""

from __future__ import annotations

import struct

from pymavlink.dialects.v20 import common as mavlink

try:
    from fastcrc import crc16 as _fastcrc16

    def _crc(data: bytes, extra: int) -> int:
        return _fastcrc16.mcrf4xx(data + bytes((extra,)), 0xFFFF)

except ImportError:  # pragma: no cover - fastcrc is a dependency; keep working without it
    from pymavlink.generator.mavcrc import x25crc

    def _crc(data: bytes, extra: int) -> int:
        crc = x25crc(data)
        crc.accumulate(bytes((extra,)))
        return crc.crc


STX = 0xFD
HEADER = struct.Struct("<BBBBBBBHB")  # stx, len, incompat, compat, seq, sysid, compid, msgid (24 bits: low 16 + high 8)
IFLAG_SIGNED = 0x01


class _Spec:
    """What framing one message type needs, taken from pymavlink's generated class."""

    __slots__ = ("cls", "msgid", "struct", "size", "crc_extra", "array_fields")

    def __init__(self, cls):
        self.cls = cls
        self.msgid = cls.id
        self.struct = cls.unpacker
        self.size = cls.unpacker.size
        self.crc_extra = cls.crc_extra
        self.array_fields = any(cls.array_lengths)


class FastMav:
    """Pack and parse a fixed set of MAVLink 2 messages for one link end (own sequence number)."""

    def __init__(self, src_system: int, src_component: int, classes):
        self.src_system = src_system
        self.src_component = src_component
        self._seq = 0
        self._specs = {cls.id: _Spec(cls) for cls in classes}
        self.bad_frames = 0
        """Frames dropped: bad CRC, truncated, or not MAVLink 2."""

    def pack(self, cls, *values) -> bytes:
        """One frame of message cls with its fields in wire order (cls.ordered_fieldnames; arrays flattened)."""
        spec = self._specs[cls.id]
        payload = spec.struct.pack(*values).rstrip(b"\x00") or b"\x00"
        msgid = spec.msgid
        header = HEADER.pack(STX, len(payload), 0, 0, self._seq, self.src_system, self.src_component, msgid & 0xFFFF, msgid >> 16)
        self._seq = (self._seq + 1) & 0xFF
        body = header[1:] + payload
        return header[:1] + body + struct.pack("<H", _crc(body, spec.crc_extra))

    def parse(self, data: bytes) -> tuple[list[tuple[int, int, int, tuple]], list[bytes]]:
        """Split a datagram into known messages (msgid, sysid, compid, wire-order values) and other raw frames.

        Frames that fail their CRC or are cut short are dropped and counted in bad_frames.
        """
        known: list[tuple[int, int, int, tuple]] = []
        other: list[bytes] = []
        i, n = 0, len(data)
        while i < n:
            if data[i] != STX:
                # Not MAVLink 2 framing here (v1 or garbage): hand the rest to the generic parser.
                other.append(data[i:])
                break
            if n - i < 12:
                self.bad_frames += 1
                break
            length, incompat = data[i + 1], data[i + 2]
            end = i + 12 + length + (13 if incompat & IFLAG_SIGNED else 0)
            if end > n:
                self.bad_frames += 1
                break
            frame = data[i:end]
            i = end
            msgid = frame[7] | frame[8] << 8 | frame[9] << 16
            spec = self._specs.get(msgid)
            if spec is None or incompat & IFLAG_SIGNED:
                other.append(frame)
                continue
            body = frame[1 : 10 + length]
            if struct.unpack_from("<H", frame, 10 + length)[0] != _crc(body, spec.crc_extra):
                self.bad_frames += 1
                continue
            payload = frame[10 : 10 + length]
            if length < spec.size:
                payload = payload + bytes(spec.size - length)
            elif length > spec.size:
                payload = payload[: spec.size]  # a newer definition with extensions we do not read
            known.append((msgid, frame[5], frame[6], spec.struct.unpack(payload)))
        return known, other


def wire_fields(cls) -> list[str]:
    """Field names of cls in wire order: the order FastMav.pack takes and FastMav.parse returns values."""
    return list(cls.ordered_fieldnames)


__all__ = ["FastMav", "wire_fields", "mavlink"]
