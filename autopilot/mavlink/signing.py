"""MAVLink 2 message signing on the ground-station links (mavlink.io/en/guide/message_signing.html).

A signed frame carries 13 more bytes after its CRC: the link id (1 byte), a timestamp (6 bytes,
little-endian, 10 us units since 2015-01-01 00:00:00 UTC) and a signature, the first 6 bytes of
``SHA-256(secret_key + frame)`` where ``frame`` runs from the magic byte to the timestamp (the
spec's ``sha256_48``; a plain hash of key and message, not an HMAC). The incompatibility flag
0x01 says the block is there; it is inside the CRC, so signing a frame re-computes its CRC.

The vehicle's rules (the spec's, with the choices PX4 and ArduPilot make where it leaves one):

- **Setting the key.** SETUP_SIGNING (256) addressed to this vehicle is accepted only on a trusted
  link: by default the loopback API link (127.0.0.1:14540+N, where pymavlink scripts and MAVSDK
  talk), others only when ``quad-autopilot --signing-trusted-link CONN`` names them. On a trusted
  link it is accepted signed or not (a lost key can be replaced from the local machine, as
  ArduPilot's USB channel and PX4's USB link allow); elsewhere it is refused and counted. An
  all-zero key with timestamp 0 switches signing off and deletes the stored key (MAVProxy's
  ``signing remove``, ArduPilot, PX4). No parameter needs setting first.
- **Persistence.** The key and a timestamp reserve live in ``signing.json`` in the state folder
  (written atomically, mode 0600: the spec says the key must not leak) and are loaded at start.
  Every timestamp the vehicle sends is below the stored reserve (``RESERVE_TICKS`` ahead); the
  reserve moves on before it is reached, so a restart, even after a crash, never reuses one.
- **Outgoing.** With a key, every message on every ground-station link is signed, with the
  link's id (its index in the vehicle's link list) and a timestamp that is the larger of the
  wall clock and the last one sent plus 1 (one counter for all links, so it rises on each).
- **Incoming.** Unsigned and wrongly signed messages are dropped and counted, except
  RADIO_STATUS (the spec's example; the one id ArduPilot, PX4 and MAVProxy all let through;
  ArduPilot adds RADIO, which is not in the common dialect, PX4 adds ADSB_VEHICLE and COLLISION,
  which this vehicle does not use). HEARTBEAT is not let through (neither autopilot does): a
  ground station without the key is not counted as present. A correctly signed message whose
  timestamp is not newer than the last one accepted from the same (system, component, link id)
  stream is a replay; the first message of a new stream more than one minute (6,000,000 ticks)
  behind the vehicle's timestamp is stale; both are dropped and counted. The signature is
  checked before the stream's timestamp is updated, so a forged frame cannot move a stream on.
- **Switching it off.** ``quad-autopilot --no-signing`` ignores the stored key for that run
  (SETUP_SIGNING is then refused, the key file untouched); the zero-key SETUP_SIGNING above
  removes the key; ``--wipe`` deletes it with the rest of the state.
"""

from __future__ import annotations

import enum
import hashlib
import hmac
import logging
import struct
import time
from dataclasses import dataclass, field
from typing import Any, Callable

from pymavlink.dialects.v20 import common as mavlink

from quadcore.wire.fastmav import IFLAG_SIGNED, MAGIC_V2, SIGNATURE_LEN, crc16

log = logging.getLogger(__name__)

SIGNING_FILE = "signing.json"
"""The state-folder document holding the key and the timestamp reserve."""
KEY_LEN = 32
"""Bytes of a secret key (SETUP_SIGNING.secret_key)."""
EPOCH_2015_UNIX_S = 1420070400
"""2015-01-01 00:00:00 UTC in Unix seconds: the signing timestamp's origin."""
TICKS_PER_S = 100_000
"""Signing timestamp units (10 us) per second."""
STALE_TICKS = 6_000_000
"""A new stream's first timestamp may lag the vehicle's by at most this (one minute, the spec's)."""
RESERVE_TICKS = 30 * TICKS_PER_S
"""How far ahead of the last timestamp sent the persisted reserve is (30 s); it is moved on when
half of it is used up, so the state file is written about every 15 s while signing is on, and a
vehicle restarted after a crash starts at most 30 s ahead of the wall clock."""
UNSIGNED_ALLOWED = frozenset({mavlink.MAVLINK_MSG_ID_RADIO_STATUS})
"""Message ids accepted without a (valid) signature on any link."""
MAX_STREAMS = 256
"""Streams remembered; beyond that the longest silent one is forgotten (it then counts as new)."""

_TAIL = struct.Struct("<BIH")  # link id, timestamp low 32 bits, high 16 bits


def wall_ticks(unix_s: float) -> int:
    """The signing timestamp of a Unix time (10 us units since 2015-01-01 UTC, 0 before then)."""
    return max(0, int((unix_s - EPOCH_2015_UNIX_S) * TICKS_PER_S))


def frame_timestamp(frame: bytes | bytearray) -> int:
    """The 48-bit timestamp of a signed frame."""
    _, lo, hi = _TAIL.unpack_from(frame, len(frame) - SIGNATURE_LEN)
    return lo | (hi << 32)


def sign_frame(frame: bytes | bytearray, seq: int, crc_extra: bytes, link_id: int, timestamp: int, key: bytes) -> bytes:
    """An unsigned MAVLink 2 ``frame`` signed: sequence ``seq``, flag set, CRC re-computed, signature block appended."""
    buf = bytearray(frame)
    buf[2] |= IFLAG_SIGNED
    buf[4] = seq
    with memoryview(buf) as mv:
        crc = crc16(crc_extra, crc16(mv[1:-2]))
    buf[-2] = crc & 0xFF
    buf[-1] = crc >> 8
    buf += _TAIL.pack(link_id, timestamp & 0xFFFFFFFF, (timestamp >> 32) & 0xFFFF)
    # One-shot hash of key + frame: cheaper than copying a hash pre-fed with the key (the key is
    # 32 bytes, less than SHA-256's 64-byte block, so nothing would be saved by pre-feeding it).
    buf += hashlib.sha256(key + buf).digest()[:6]
    return bytes(buf)


def signature_ok(frame: bytes | bytearray, key: bytes) -> bool:
    """True if the signed ``frame``'s 6-byte signature matches ``key``."""
    return hmac.compare_digest(hashlib.sha256(key + frame[:-6]).digest()[:6], bytes(frame[-6:]))


def is_signed(frame: bytes | bytearray) -> bool:
    """True for a MAVLink 2 frame with the signed flag and room for the signature block."""
    return len(frame) > 12 + SIGNATURE_LEN and frame[0] == MAGIC_V2 and bool(frame[2] & IFLAG_SIGNED)


class Verdict(enum.Enum):
    """What the signing check made of an incoming message."""

    SIGNED = "signed"
    """Correct signature, newer timestamp: accepted."""
    ALLOWED_UNSIGNED = "allowed unsigned"
    """Not (correctly) signed, but of a kind let through (RADIO_STATUS, SETUP_SIGNING on a trusted link)."""
    UNSIGNED = "unsigned"
    """Refused: no signature."""
    BAD_SIGNATURE = "bad signature"
    """Refused: the signature does not match the key."""
    REPLAYED = "replayed"
    """Refused: timestamp not newer than the last accepted from its (system, component, link id) stream."""
    STALE = "stale"
    """Refused: the first message of a stream, more than a minute behind the vehicle's timestamp."""

    @property
    def accepted(self) -> bool:
        return self in (Verdict.SIGNED, Verdict.ALLOWED_UNSIGNED)


@dataclass
class SigningStats:
    """Counters of the signing checks (all links together) and of SETUP_SIGNING."""

    verdicts: dict[Verdict, int] = field(default_factory=lambda: {v: 0 for v in Verdict})
    """Incoming messages by verdict."""
    signed_sent: int = 0
    """Frames signed and sent (each link's copy counted)."""
    setup_accepted: int = 0
    """SETUP_SIGNING messages that set or removed the key."""
    setup_refused: int = 0
    """SETUP_SIGNING messages refused (untrusted link, --no-signing, a zero key with a timestamp)."""
    sign_ns: int = 0
    """Time spent signing outgoing frames (perf_counter ns)."""

    @property
    def rejected(self) -> int:
        """Incoming messages dropped by the checks."""
        return sum(n for v, n in self.verdicts.items() if not v.accepted)

    def summary(self) -> str:
        v = self.verdicts
        per = self.sign_ns / max(self.signed_sent, 1) / 1000.0
        return (f"{v[Verdict.SIGNED]} signed accepted, {v[Verdict.ALLOWED_UNSIGNED]} unsigned allowed, "
                f"refused: {v[Verdict.UNSIGNED]} unsigned, {v[Verdict.BAD_SIGNATURE]} bad signature, "
                f"{v[Verdict.REPLAYED]} replayed, {v[Verdict.STALE]} stale; SETUP_SIGNING {self.setup_accepted} "
                f"accepted, {self.setup_refused} refused; {self.signed_sent} frames signed, "
                f"{per:.1f} us each")  # fmt: skip


@dataclass(frozen=True)
class SigningOptions:
    """The command line's say on signing."""

    enabled: bool = True
    """False (``--no-signing``): the stored key is ignored for this run and SETUP_SIGNING is refused."""
    trusted: tuple[str, ...] = ()
    """Extra links on which SETUP_SIGNING is accepted (``--signing-trusted-link``): connection
    strings as ``--out`` takes them, or ``api`` / ``gcs`` for the default links."""


class SigningKeyStore:
    """The key and the timestamp reserve in the state folder (``signing.json``)."""

    def __init__(self, state: Any) -> None:
        """``state`` is the autopilot's StateDir."""
        self._state = state

    def load(self) -> tuple[bytes, int] | None:
        """(key, timestamp reserve), or None if no key is stored (or the file is unusable: logged)."""
        doc = self._state.load_json(SIGNING_FILE, None)
        if doc is None:
            return None
        try:
            key = bytes.fromhex(doc["secret_key"])
            stamp = int(doc["timestamp"])
            if len(key) != KEY_LEN or stamp < 0:
                raise ValueError(f"key of {len(key)} bytes, timestamp {stamp}")
        except (KeyError, TypeError, ValueError) as exc:
            log.warning("signing key file %s is unusable (%s): signing is OFF; set a key again with SETUP_SIGNING",
                        self._state.file(SIGNING_FILE), exc)  # fmt: skip
            return None
        return key, stamp

    def save(self, key: bytes, timestamp: int) -> bool:
        """Store the key and reserve atomically; False (logged) if the disk refused.

        StateDir writes through ``tempfile.mkstemp``, which creates the file readable and writable
        by its owner only (0600); ``os.replace`` keeps that mode, so the key is never world-readable.
        """
        return self._state.save_json(SIGNING_FILE, {"secret_key": key.hex(), "timestamp": int(timestamp)})

    def remove(self) -> None:
        """Delete the stored key (signing switched off)."""
        self._state.wipe((SIGNING_FILE,))


class Signing:
    """The vehicle's signing state: the key, the outgoing timestamp, the incoming streams, the counters."""

    def __init__(self, store: SigningKeyStore | None, sysid: int, compid: int, enabled: bool = True,
                 clock: Callable[[], float] = time.time) -> None:  # fmt: skip
        """Load the stored key (unless ``enabled`` is False: ``--no-signing``); ``clock`` is Unix time, s."""
        self._store = store
        self.sysid = sysid
        self.compid = compid
        self.enabled = enabled
        self._clock = clock
        self.stats = SigningStats()
        self._key: bytes | None = None
        self._timestamp = 0
        self._reserved = 0
        self._streams: dict[tuple[int, int, int], int] = {}
        self._warned: set[tuple[str, int, Verdict]] = set()
        if enabled and store is not None:
            loaded = store.load()
            if loaded is not None:
                key, reserve = loaded
                # Everything sent before was below the stored reserve; the wall clock may be ahead of it.
                self._activate(key, max(reserve, wall_ticks(clock())))

    @property
    def active(self) -> bool:
        """True while a key is set: outgoing frames are signed and incoming ones checked."""
        return self._key is not None

    @property
    def timestamp(self) -> int:
        """The last timestamp sent (or the start value)."""
        return self._timestamp

    def _activate(self, key: bytes, timestamp: int) -> bool:
        if key != self._key:
            self._streams.clear()  # another key: what was seen under the old one says nothing
        self._key = key
        self._timestamp = timestamp
        return self._reserve(timestamp)

    def _reserve(self, timestamp: int) -> bool:
        self._reserved = timestamp + RESERVE_TICKS
        if self._store is None or self._key is None:
            return True
        return self._store.save(self._key, self._reserved)

    # ------------------------------------------------------------------ outgoing

    def next_timestamp(self) -> int:
        """The timestamp of the next frame sent: above the last one and not behind the wall clock."""
        ts = max(self._timestamp + 1, wall_ticks(self._clock()))
        self._timestamp = ts
        if ts >= self._reserved:  # only a jump (a peer's clock far ahead) gets here before tick() moved it
            self._reserve(ts)
        return ts

    def sign(self, frame: bytes | bytearray, seq: int, crc_extra: bytes, link_id: int) -> bytes:
        """``frame`` (unsigned MAVLink 2) signed for link ``link_id`` with sequence ``seq``."""
        t0 = time.perf_counter_ns()
        out = sign_frame(frame, seq, crc_extra, link_id, self.next_timestamp(), self._key)
        stats = self.stats
        stats.sign_ns += time.perf_counter_ns() - t0
        stats.signed_sent += 1
        return out

    # ------------------------------------------------------------------ incoming

    def check(self, msg: Any, trusted: bool) -> Verdict:
        """The verdict on a parsed message (its ``_msgbuf`` is the frame as received); counted."""
        verdict = self._verdict(msg, trusted)
        self.stats.verdicts[verdict] += 1
        return verdict

    def _verdict(self, msg: Any, trusted: bool) -> Verdict:
        frame = msg.get_msgbuf()
        msgid = msg.get_msgId()
        allowed = msgid in UNSIGNED_ALLOWED or (trusted and msgid == mavlink.MAVLINK_MSG_ID_SETUP_SIGNING)
        if not is_signed(frame):
            return Verdict.ALLOWED_UNSIGNED if allowed else Verdict.UNSIGNED
        if not signature_ok(frame, self._key):
            return Verdict.ALLOWED_UNSIGNED if allowed else Verdict.BAD_SIGNATURE
        ts = frame_timestamp(frame)
        stream = (msg.get_srcSystem(), msg.get_srcComponent(), frame[-SIGNATURE_LEN])
        last = self._streams.get(stream)
        if last is not None:
            if ts <= last:
                return Verdict.REPLAYED
            del self._streams[stream]  # re-inserted below: the dict stays ordered by last use
        elif ts + STALE_TICKS < self._timestamp:
            return Verdict.STALE
        self._streams[stream] = ts
        if len(self._streams) > MAX_STREAMS:
            del self._streams[next(iter(self._streams))]
        if ts > self._timestamp:  # the spec: adopt a newer timestamp from a correctly signed message
            self._timestamp = ts
        return Verdict.SIGNED

    def first_refusal(self, link_name: str, msg: Any, verdict: Verdict) -> bool:
        """True the first time a source is refused for this reason on this link (to log it once)."""
        key = (link_name, msg.get_srcSystem(), verdict)
        if key in self._warned or len(self._warned) > 1000:
            return False
        self._warned.add(key)
        return True

    # ------------------------------------------------------------------ SETUP_SIGNING

    def setup(self, msg: Any, trusted: bool) -> tuple[bool, str]:
        """Apply a SETUP_SIGNING addressed to us; (accepted, the STATUSTEXT to answer with)."""
        if not self.enabled:
            self.stats.setup_refused += 1
            return False, "Signing: off for this run (--no-signing)"
        if not trusted:
            self.stats.setup_refused += 1
            return False, "Signing: SETUP_SIGNING refused on this link"
        key = bytes(msg.secret_key)
        initial = int(msg.initial_timestamp)
        if len(key) != KEY_LEN:  # pragma: no cover - the decoder always gives 32
            self.stats.setup_refused += 1
            return False, "Signing: key must be 32 bytes"
        if not any(key):
            if initial != 0:
                self.stats.setup_refused += 1
                return False, "Signing: all-zero key refused"
            self._key = None
            self._streams.clear()
            if self._store is not None:
                try:
                    self._store.remove()
                except OSError as exc:
                    log.warning("cannot delete the signing key file: %s", exc)
                    self.stats.setup_accepted += 1
                    return True, "Signing: off (key file not deleted)"
            self.stats.setup_accepted += 1
            return True, "Signing: off, key removed"
        saved = self._activate(key, max(initial, wall_ticks(self._clock()), self._timestamp + 1))
        self.stats.setup_accepted += 1
        return True, "Signing: on" if saved else "Signing: on (key NOT saved)"

    # ------------------------------------------------------------------ upkeep

    def tick(self) -> None:
        """Move the persisted reserve on when half of it is used (called on the wall clock)."""
        if self.active:
            ts = max(self._timestamp, wall_ticks(self._clock()))
            if self._reserved - ts < RESERVE_TICKS // 2:
                self._reserve(ts)

    def close(self) -> None:
        """Store the last timestamp sent, so a clean restart starts right after it, not at the reserve."""
        if self.active and self._store is not None and self._key is not None:
            self._store.save(self._key, self._timestamp + 1)
            self._reserved = self._timestamp + 1


def setup_target_ok(msg: Any, sysid: int, compid: int) -> bool:
    """SETUP_SIGNING is for this vehicle: its system id, and its component or 0."""
    return msg.target_system == sysid and msg.target_component in (0, compid)


def statustext(text: str, severity: int) -> Any:
    """A single STATUSTEXT (the signing texts fit in its 50 characters)."""
    return mavlink.MAVLink_statustext_message(severity, text.encode("ascii", "replace")[:50], 0, 0)
