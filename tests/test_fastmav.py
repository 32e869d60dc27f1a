"""The shared hot-path framing: bit-identical to pymavlink, and a frame's CRC is really checked."""

from __future__ import annotations

import inspect

import pytest

from quadcore.wire.fastmav import CRC_EXTRA, Framer, crc16, frame_ok, mavlink, resequence, unpack_payload


def _samples(tx):
    controls = [0.1 * i for i in range(16)]
    return [
        tx.highres_imu_encode(123456789, 0.5, -0.25, -9.81, 0.1, -0.2, 0.3, 0, 0, 0, 0, 0, 0, 0, 0x3F),
        tx.attitude_encode(4000, 0.1, -0.2, 3.0, 0.01, 0.02, -0.03),
        tx.local_position_ned_encode(4000, 1.0, -2.0, -3.0, 0.0, 0.0, 0.0),
        tx.hil_actuator_controls_encode(4000, controls, 128, 1),
        tx.heartbeat_encode(2, 12, 29, 0x04040000, 3),
        # The simulator link's other messages (the per-period ones: tests/test_simlink_codec.py).
        tx.hil_sensor_encode(4000, 0.1, -0.2, -9.8, 0.01, 0.02, 0.03, 0.2, 0.05, -0.5, 1013.2, 0, 584.0, 15.0, 0x1BFF, 0),
        tx.hil_state_quaternion_encode(4000, [1, 0, 0, 0], 0.1, 0.2, 0.3, -353632610, 1491652300, 584000, 10, -20,
                                       30, 0, 0, 0, 0, -1001),
        tx.hil_gps_encode(4000, 3, -353632610, 1491652300, 584000, 15, 30, 150, 100, -100, 5, 9000, 10, 0, 0),
        tx.gps_global_origin_encode(-353632610, 1491652300, 584000, 4000),
        tx.command_long_encode(1, 25, 420, 0, 101, 1, 1, 0, 0, 0, 0),
        tx.command_ack_encode(420, 0, 0, 0, 1, 1),
    ]


def _wire_values(msg):
    values = []
    for name in msg.ordered_fieldnames:
        v = getattr(msg, name)
        values.extend(v if isinstance(v, list) else [v])
    return values


def test_frames_are_bit_identical_to_pymavlink():
    tx = mavlink.MAVLink(None, srcSystem=7, srcComponent=25)
    for seq, msg in enumerate(_samples(tx)):
        tx.seq = seq  # pymavlink's pack() does not advance the sequence (its send() does)
        assert Framer(type(msg)).frame(seq, 7, 25, *_wire_values(msg)) == msg.pack(tx)


def test_crc_check_payload_restore_and_resequence():
    tx = mavlink.MAVLink(None, srcSystem=7, srcComponent=25)
    msg = _samples(tx)[1]
    frame = bytearray(msg.pack(tx))
    length = frame[1]
    assert frame_ok(frame, 0, length, CRC_EXTRA[msg.id])
    values = unpack_payload(frame, 10, length, type(msg).unpacker)
    assert list(values) == pytest.approx(_wire_values(msg), rel=1e-6)
    corrupt = bytearray(frame)
    corrupt[12] ^= 0x01
    assert not frame_ok(corrupt, 0, length, CRC_EXTRA[msg.id])
    resequence(frame, 42, CRC_EXTRA[msg.id])
    parsed = mavlink.MAVLink(None).parse_buffer(bytes(frame))
    assert parsed[0].get_seq() == 42 and parsed[0].get_type() == "ATTITUDE"
    assert crc16(b"123456789") == 0x6F91  # CRC-16/MCRF4XX check value


def _every_message():
    """(k, class, constructor arguments) for every message class of the dialect, with field values that
    differ from class to class (k: the class's place in the dialect)."""
    for k, cls in enumerate(mavlink.mavlink_map.values()):
        if cls.__name__ == "MAVLink_bad_data" or not hasattr(cls, "ordered_fieldnames"):
            continue
        lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
        args = []
        for name, ftype in zip(cls.fieldnames, cls.fieldtypes):
            value = b"ab" if ftype == "char" else (k % 7 + 0.37 if ftype in ("float", "double") else k % 5 + 1)
            args.append(value if ftype == "char" or not lengths[name] else [value] * lengths[name])
        yield k, cls, args


def test_pack_is_pymavlink_pack_for_every_numeric_message_and_falls_back_for_the_rest():
    # fastmav.pack frames the telemetry streams; it must give pymavlink's bytes for every message
    # of the dialect it takes on (numbers and arrays), and leave strings and own packs to pymavlink.
    from quadcore.wire import fastmav

    tx = mavlink.MAVLink(None, srcSystem=9, srcComponent=1)
    taken = 0
    for k, cls, args in _every_message():
        msg = cls(*args)
        tx.seq = k & 0xFF
        expected = msg.pack(tx)
        assert fastmav.pack(msg, tx) == expected, cls.__name__
        taken += fastmav._PACKERS[cls] is not None
    assert taken > 150  # most of the dialect takes the fast path
    statustext = mavlink.MAVLink_statustext_message(4, b"hello", 0, 0)
    assert fastmav._PACKERS.get(type(statustext), "unseen") is None  # char fields: pymavlink's pack


def test_unbuilt_packs_as_the_pymavlink_message_it_stands_for():
    # Telemetry sends its streams as Unbuilt (class + constructor arguments): every message of the
    # dialect must frame to pymavlink's bytes, with trailing extensions left to their defaults too,
    # and read as the pymavlink message (fields, get_type, id) where something looks at it.
    from quadcore.wire import fastmav

    tx = mavlink.MAVLink(None, srcSystem=9, srcComponent=1)
    framed = 0
    for k, cls, args in _every_message():
        required = sum(p.default is inspect.Parameter.empty for p in inspect.signature(cls.__init__).parameters.values()) - 1
        for given in (args, args[:required]):
            tx.seq = k & 0xFF
            expected = cls(*given).pack(tx)
            out = fastmav.Unbuilt(cls, *given)
            assert fastmav.pack(out, tx) == expected, cls.__name__
            assert out.id == cls(*given).id and out.get_type() == cls(*given).get_type()
        framed += fastmav._WIRE[cls] is not None
    assert framed > 150
    battery = fastmav.Unbuilt(mavlink.MAVLink_battery_status_message, 3, 0, 1, 2500, [4100] * 10, 50, 10, 20, 80)
    assert battery.id == 3  # pymavlink's object: the battery's id field shadows the message id
    hb = fastmav.Unbuilt(mavlink.MAVLink_heartbeat_message, 2, 12, 29, 0x04040000, 3, 3)
    assert hb.id == 0 and hb.custom_mode == 0x04040000 and hb.to_dict()["type"] == 2
