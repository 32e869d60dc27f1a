"""The hot-path codec frames exactly the bytes pymavlink does, and parses what pymavlink sends."""

from __future__ import annotations

import pytest

from sitl.fastmav import FastMav, mavlink

CLASSES = (
    mavlink.MAVLink_highres_imu_message,
    mavlink.MAVLink_attitude_message,
    mavlink.MAVLink_local_position_ned_message,
    mavlink.MAVLink_hil_actuator_controls_message,
)


def _pymav_pair():
    tx = mavlink.MAVLink(None, srcSystem=7, srcComponent=25)
    tx.robust_parsing = True
    return tx


def _samples(tx):
    controls = [0.1 * i for i in range(16)]
    return [
        (mavlink.MAVLink_highres_imu_message, tx.highres_imu_encode(123456789, 0.5, -0.25, -9.81, 0.1, -0.2, 0.3, 0, 0, 0, 0, 0, 0, 0, 0x3F)),
        (mavlink.MAVLink_attitude_message, tx.attitude_encode(4000, 0.1, -0.2, 3.0, 0.01, 0.02, -0.03)),
        (mavlink.MAVLink_local_position_ned_message, tx.local_position_ned_encode(4000, 1.0, -2.0, -3.0, 0.0, 0.0, 0.0)),
        (mavlink.MAVLink_hil_actuator_controls_message, tx.hil_actuator_controls_encode(4000, controls, 128, 1)),
    ]


def _wire_values(msg):
    values = []
    for name in msg.ordered_fieldnames:
        v = getattr(msg, name)
        values.extend(v if isinstance(v, list) else [v])
    return values


def test_frames_are_bit_identical_to_pymavlink():
    tx = _pymav_pair()
    fast = FastMav(7, 25, CLASSES)
    for seq, (cls, msg) in enumerate(_samples(tx)):
        tx.seq = seq  # pymavlink's pack() does not advance the sequence (its send() does); FastMav's does
        expected = msg.pack(tx)
        assert fast.pack(cls, *_wire_values(msg)) == expected


def test_parses_a_datagram_of_frames_and_rejects_corruption():
    tx = _pymav_pair()
    fast = FastMav(1, 1, CLASSES)
    samples = _samples(tx)
    datagram = b"".join(msg.pack(tx) for _, msg in samples)
    known, other = fast.parse(datagram)
    assert other == []
    assert [k[0] for k in known] == [cls.id for cls, _ in samples]
    for (msgid, sysid, compid, values), (cls, msg) in zip(known, samples):
        assert (sysid, compid) == (7, 25)
        assert list(values) == pytest.approx(_wire_values(msg), rel=1e-6)
    corrupt = bytearray(datagram)
    corrupt[15] ^= 0xFF
    known, _ = fast.parse(bytes(corrupt))
    assert len(known) == len(samples) - 1 and fast.bad_frames == 1
    known, _ = fast.parse(datagram[:7])
    assert known == [] and fast.bad_frames == 2


def test_unknown_messages_are_passed_on_raw():
    tx = _pymav_pair()
    fast = FastMav(1, 1, CLASSES)
    hb = tx.heartbeat_encode(0, 8, 0, 0, 0).pack(tx)
    known, other = fast.parse(hb)
    assert known == [] and other == [hb]
    assert tx.parse_buffer(other[0])[0].get_type() == "HEARTBEAT"
