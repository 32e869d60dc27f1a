"""The lockstep answer, HIL_ACTUATOR_CONTROLS, framed by one compiled call into a reused buffer.

The autopilot sends one of these per control period. Framed in Python (a 16-element list, the
clamp loop, ``struct`` packing, truncation, header, two CRC calls, three ``bytes`` objects) it
costs ~2 us warm and several times that cache-cold, where the two processes of a lockstep run
share one core. Here the clamp, the payload, MAVLink 2's trailing-zero truncation, the header and
the CRC are one Numba call writing into a buffer this process owns. The bytes are those of
``quadcore.wire.fastmav.Framer`` (and so pymavlink's ``pack``): tests/test_simlink_codec.py.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from pymavlink.dialects.v20 import common as mavlink

from quadcore.wire.fastmav import frame_in_place

_MSG = mavlink.MAVLink_hil_actuator_controls_message
_HEADER_LEN = 10  # magic, len, incompat, compat, seq, sysid, compid, msgid (3 bytes)
_PAYLOAD_LEN = _MSG.unpacker.size  # 81: time_usec u64, flags u64, controls f32[16], mode u8
_START = 6
"""The frame's offset in the buffer: puts the payload at 16, so that its u64 and f32 fields are aligned
and can be written through typed views of the buffer."""
_PAYLOAD = _START + _HEADER_LEN
_MODE = _PAYLOAD + 8 + 8 + 16 * 4
_CRC_EXTRA = _MSG.crc_extra
_MSG_ID = _MSG.id
_LOCKSTEP = mavlink.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP


@njit(cache=True, error_model="numpy")
def _frame(buf, words, controls, seq, sysid, compid, time_usec, w, inv_w_max, mode):  # noqa: PLR0913
    """Write the frame into buf (header at _START); returns its length in bytes.

    controls[i] = w[i] / w_max clamped to [0, 1], NaN -> 0 (rotor off), rounded to float32 as
    ``struct``'s 'f' does (round to nearest); controls[4:] are 0. Every payload byte is written:
    the CRC of a shorter (truncated) frame before this one lies inside the payload.
    """
    words[0] = time_usec
    words[1] = _LOCKSTEP
    for i in range(4):
        v = w[i] * inv_w_max
        controls[i] = 0.0 if v != v else (0.0 if v < 0.0 else (1.0 if v > 1.0 else v))
    controls[4:] = 0.0
    buf[_MODE] = mode
    return frame_in_place(buf, _START, _PAYLOAD_LEN, seq, sysid, compid, _MSG_ID, _CRC_EXTRA) - _START


class ActuatorFramer:
    """Frames HIL_ACTUATOR_CONTROLS into one buffer; ``frame`` returns a view of it, valid until the next call."""

    __slots__ = ("_buf", "_words", "_controls", "_view")

    def __init__(self) -> None:
        self._buf = np.zeros(_START + _HEADER_LEN + _PAYLOAD_LEN + 2, dtype=np.uint8)
        self._words = self._buf[_PAYLOAD : _PAYLOAD + 16].view(np.uint64)
        self._controls = self._buf[_PAYLOAD + 16 : _MODE].view(np.float32)
        self._view = memoryview(self._buf)[_START:]  # type: ignore[arg-type]
        self.frame(0, 1, 1, 0, np.zeros(4), 1.0, False)  # compile (or load from the cache) now, not on the first state

    def frame(self, seq: int, sysid: int, compid: int, time_usec: int, w: np.ndarray, inv_w_max: float,
              armed: bool) -> memoryview:  # fmt: skip
        """The frame of (time_usec, LOCKSTEP, w * inv_w_max clamped to [0, 1] as controls[0:4], mode)."""
        n = _frame(self._buf, self._words, self._controls, seq, sysid, compid, time_usec, w, inv_w_max,
                   mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)  # fmt: skip
        return self._view[:n]


__all__ = ["ActuatorFramer"]
