"""The simulator link's codec (quadcore.wire.simlink, both ends) and the autopilot's SimLink on real sockets.

Every message the codec frames is compared byte for byte with pymavlink's own packing; what it
decodes is compared with pymavlink's parser; the compiled fast path and the frame-by-frame path
must give the same bits. SimLink is driven by a fake SITL framing with the SITL's own encoder:
lockstep answers, duplicates, malformed input, the parameter and failure-injection relays, and the
health rule (a busy autopilot is not a lost simulator; a silent simulator is).
"""

from __future__ import annotations

import math
import selectors
import socket

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.mavlink.simlink import FailureAck, SimLink, _model_state, truth_estimate
from quadcore.frames import DEFAULT_HOME, GeoOrigin, body_from_frd, model_from_euler_ned, model_from_ned
from quadcore.model.equations import rotation_matrix
from quadcore.wire import sim_layout as L
from quadcore.wire.simlink import (
    MG,
    CommandLong,
    LinkDecoder,
    LinkEncoder,
    ParamSet,
    PeriodDecoder,
    SimFrame,
    _geodetic,
    geodetic_constants,
)

G = 9.81


def _random_period(rng: np.random.Generator, zeros: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Random truth, sensors and GPS vectors in their fields' ranges; zeros = 1..3 zero some tails."""
    truth = rng.normal(0.0, 3.0, L.TRUTH_SIZE)
    q = rng.normal(size=4)
    truth[L.TRUTH_Q : L.TRUTH_Q + 4] = q / np.linalg.norm(q)
    truth[L.TRUTH_EULER : L.TRUTH_EULER + 3] = rng.uniform(-1.5, 1.5, 3)
    truth[L.TRUTH_POS : L.TRUTH_POS + 3] = rng.normal(0.0, 300.0, 3)
    truth[L.TRUTH_SF : L.TRUTH_SF + 3] = rng.normal(0.0, 15.0, 3)
    sensors = rng.normal(0.0, 5.0, L.SENSOR_SIZE)
    sensors[L.SENSOR_PRESS] = rng.uniform(800.0, 1050.0)
    sensors[L.SENSOR_FIELDS] = float(rng.integers(0, L.FIELD_ALL + 1))
    gps = np.zeros(L.GPS_SIZE)
    gps[L.GPS_FIX] = float(rng.integers(0, 4))
    gps[L.GPS_LAT], gps[L.GPS_LON] = rng.uniform(-89.0, 89.0), rng.uniform(-179.9, 179.9)
    gps[L.GPS_ALT] = rng.uniform(-100.0, 5000.0)
    gps[L.GPS_EPH], gps[L.GPS_EPV] = rng.uniform(0.0, 50.0, 2)
    gps[L.GPS_VEL_NED : L.GPS_VEL_NED + 3] = rng.normal(0.0, 10.0, 3)
    gps[L.GPS_SATS] = float(rng.integers(0, 30))
    gps[L.GPS_COG] = rng.uniform(0.0, 360.0)
    gps[L.GPS_SPEED] = float(np.hypot(*gps[L.GPS_VEL_NED : L.GPS_VEL_NED + 2]))
    if zeros == 1:
        truth[L.TRUTH_SF :] = 0.0  # HIL_STATE_QUATERNION ends in zeros: truncated
        sensors[L.SENSOR_FIELDS] = 0.0  # HIL_SENSOR too
    elif zeros == 2:
        truth[L.TRUTH_POS : L.TRUTH_ACC] = 0.0  # LOCAL_POSITION_NED cut to its time
        gps[L.GPS_FIX :] = 0.0
        gps[L.GPS_LAT : L.GPS_FIX] = 0.0
    elif zeros == 3:
        truth[:] = 0.0
        sensors[:] = 0.0
        gps[:] = 0.0
    return truth, sensors, gps


def _int(x: float) -> int:
    """The codec's rounding: half up (the fields here are never clamped)."""
    return math.floor(x + 0.5)


def _expected_period(ref: mavlink.MAVLink, t: int, truth, sensors, gps, home: GeoOrigin) -> bytes:
    """The per-period datagram framed by pymavlink from the same values (integers computed here)."""
    s, tr = sensors, truth
    lat, lon, alt = _geodetic(geodetic_constants(home), *tr[L.TRUTH_POS : L.TRUTH_POS + 3])
    msgs = [
        ref.hil_sensor_encode(t, *s[0:9], s[L.SENSOR_PRESS], 0.0, s[L.SENSOR_PALT], s[L.SENSOR_TEMP],
                              int(s[L.SENSOR_FIELDS]), 0),
        ref.hil_state_quaternion_encode(
            t, list(tr[L.TRUTH_Q : L.TRUTH_Q + 4]), *tr[L.TRUTH_RATE : L.TRUTH_RATE + 3],
            _int(lat * 1e7), _int(lon * 1e7), _int(alt * 1000.0),
            *(_int(v * 100.0) for v in tr[L.TRUTH_VEL : L.TRUTH_VEL + 3]), 0, 0,
            *(_int(f / MG) for f in tr[L.TRUTH_SF : L.TRUTH_SF + 3])),
        ref.attitude_encode(t // 1000 & 0xFFFFFFFF, *tr[L.TRUTH_EULER : L.TRUTH_EULER + 3], *tr[L.TRUTH_RATE : L.TRUTH_RATE + 3]),
        ref.local_position_ned_encode(t // 1000 & 0xFFFFFFFF, *tr[L.TRUTH_POS : L.TRUTH_POS + 3],
                                      *tr[L.TRUTH_VEL : L.TRUTH_VEL + 3]),
    ]  # fmt: skip
    if gps is not None:
        msgs.append(ref.hil_gps_encode(
            t, int(gps[L.GPS_FIX]), _int(gps[L.GPS_LAT] * 1e7), _int(gps[L.GPS_LON] * 1e7),
            _int(gps[L.GPS_ALT] * 1000.0), _int(gps[L.GPS_EPH] * 100.0), _int(gps[L.GPS_EPV] * 100.0),
            _int(gps[L.GPS_SPEED] * 100.0), *(_int(v * 100.0) for v in gps[L.GPS_VEL_NED : L.GPS_VEL_NED + 3]),
            min(_int(gps[L.GPS_COG] * 100.0), 35999), int(gps[L.GPS_SATS]), 0, 0))  # fmt: skip
    out = b""
    for m in msgs:
        out += m.pack(ref)
        ref.seq = (ref.seq + 1) % 256
    return out


# ============================================================================ the SITL's end: framing


def test_every_sitl_message_is_framed_byte_for_byte_as_pymavlink_frames_it():
    rng = np.random.default_rng(11)
    home = GeoOrigin(47.397742, 8.545594, 488.0)
    enc = LinkEncoder(42, home=home)
    enc.seq = 250  # wraps to 0 inside a datagram
    ref = mavlink.MAVLink(None, 42, 25)
    ref.seq = 250
    for k in range(400):
        truth, sensors, gps = _random_period(rng, zeros=k % 4)
        t = int(rng.choice([0, 4000 * int(rng.integers(0, 10**6)), int(rng.integers(0, 2**62))]))
        with_gps = gps if k % 3 else None
        assert enc.period(t, truth, sensors, with_gps) == _expected_period(ref, t, truth, sensors, with_gps, home), k
    assert enc.seq == ref.seq
    origin = GeoOrigin(-35.363261, 149.165230, 584.0)
    expect = ref.heartbeat_encode(0, 8, 0, 0, 4, 3).pack(ref)
    ref.seq = (ref.seq + 1) % 256
    expect += ref.gps_global_origin_encode(-353632610, 1491652300, 584000, 123).pack(ref)
    ref.seq = (ref.seq + 1) % 256
    assert enc.heartbeat_origin(123, origin) == expect
    expect = ref.param_value_encode(b"SIM_WIND_SPD", 5.0, 9, 26, 3).pack(ref)
    ref.seq = (ref.seq + 1) % 256
    assert enc.param_value("SIM_WIND_SPD", 5.0, 26, 3) == expect
    expect = ref.command_ack_encode(420, 3, 0, 0, 7, 1).pack(ref)
    assert enc.command_ack(420, 3, 7, 1) == expect


def test_out_of_range_values_saturate_instead_of_failing():
    """A garbage sensor value never stops the SITL: floats beyond float32 become inf, integers clamp."""
    enc = LinkEncoder(1)
    truth, sensors, gps = _random_period(np.random.default_rng(2))
    sensors[0], sensors[1] = 1e39, math.nan
    truth[L.TRUTH_VEL] = 1e6  # 10^8 cm/s in an int16
    truth[L.TRUTH_SF + 1] = -math.inf
    gps[L.GPS_EPH], gps[L.GPS_COG], gps[L.GPS_SATS] = math.inf, math.nan, math.nan
    msgs = mavlink.MAVLink(None).parse_buffer(enc.period(4000, truth, sensors, gps))
    hs, hq, _, _, hg = msgs
    assert hs.xacc == math.inf and math.isnan(hs.yacc)
    assert hq.vx == 32767 and hq.yacc == -32768
    assert (hg.eph, hg.cog, hg.satellites_visible) == (65535, 65535, 255)
    with pytest.raises(ValueError, match="time_usec"):
        enc.period(-1, truth, sensors)
    with pytest.raises(ValueError, match="values"):
        enc.period(0, truth[:-1], sensors)


def test_truth_geodesy_matches_pymap3d():
    rng = np.random.default_rng(3)
    for home in (DEFAULT_HOME, GeoOrigin(78.2, 15.6, 10.0), GeoOrigin(-0.5, -179.9, 3500.0)):
        geo = geodetic_constants(home)
        for _ in range(100):
            ned = np.array([*rng.uniform(-5000, 5000, 2), rng.uniform(-1000, 50)])
            lat, lon, alt = _geodetic(geo, *ned)
            ref = home.to_geodetic(ned)
            assert abs(lat - ref[0]) < 1e-10 and abs((lon - ref[1] + 180) % 360 - 180) < 1e-10
            assert abs(alt - ref[2]) < 1e-6


def test_sitl_decoder_reads_commands_and_counts_garbage():
    ap = mavlink.MAVLink(None, 3, 1)
    dec = LinkDecoder()
    hil = ap.hil_actuator_controls_encode(8000, [0.25, 0.5, 0.75, 1.0] + [0.0] * 12, 128, 1).pack(ap)
    cmd = ap.command_long_encode(3, 25, 420, 2, 101, 1, 4, 0, 0, 0, 0).pack(ap)
    assert dec.decode(hil + cmd) == [
        dec.decode(hil)[0],
        CommandLong(3, 1, 3, 25, 420, 2, (101.0, 1.0, 4.0, 0.0, 0.0, 0.0, 0.0)),
    ]
    assert dec.decode(cmd[:-2]) == [] and dec.malformed == 1


# ============================================================================ the autopilot's end: parsing


def test_decoder_fields_are_pymavlinks_and_both_paths_agree_bit_for_bit():
    rng = np.random.default_rng(20240611)
    enc = LinkEncoder(61)
    dec = PeriodDecoder(G)
    parser = mavlink.MAVLink(None)
    f32 = lambda v: np.float64(np.float32(v))  # noqa: E731 - what a float field carries
    for k in range(600):
        truth, sensors, gps = _random_period(rng, zeros=k % 4)
        with_gps = gps if k % 2 else None
        t = int(rng.integers(0, 2**62))
        data = enc.period(t, truth, sensors, with_gps)
        frame, others = dec.decode(data)
        assert others == [] and frame.t_us == t and type(frame.t_us) is int
        walked, _ = dec._walk(data, np.empty(L.SENSOR_SIZE), np.empty(L.TRUTH_SIZE), np.empty(L.GPS_SIZE))
        for name in ("sensors", "truth", "gps"):
            a, b = getattr(frame, name), getattr(walked, name)
            assert (a is None and b is None) or a.tobytes() == b.tobytes(), name
        hs, hq, att, lpos, *hg = parser.parse_buffer(data)
        s = frame.sensors
        assert list(s[0:9]) == [hs.xacc, hs.yacc, hs.zacc, hs.xgyro, hs.ygyro, hs.zgyro, hs.xmag, hs.ymag, hs.zmag]
        assert (s[L.SENSOR_PRESS], s[L.SENSOR_PALT], s[L.SENSOR_TEMP]) == (hs.abs_pressure, hs.pressure_alt,
                                                                           hs.temperature)  # fmt: skip
        assert s[L.SENSOR_FIELDS] == hs.fields_updated == sensors[L.SENSOR_FIELDS]
        tr = frame.truth
        assert list(tr[L.TRUTH_Q : L.TRUTH_Q + 4]) == hq.attitude_quaternion
        assert list(tr[L.TRUTH_EULER : L.TRUTH_EULER + 3]) == [att.roll, att.pitch, att.yaw]
        assert list(tr[L.TRUTH_RATE : L.TRUTH_RATE + 3]) == [att.rollspeed, att.pitchspeed, att.yawspeed]
        assert list(tr[L.TRUTH_POS : L.TRUTH_VEL + 3]) == [lpos.x, lpos.y, lpos.z, lpos.vx, lpos.vy, lpos.vz]
        assert list(tr[L.TRUTH_SF : L.TRUTH_SF + 3]) == [hq.xacc * MG, hq.yacc * MG, hq.zacc * MG]
        np.testing.assert_allclose(tr[L.TRUTH_SF : L.TRUTH_SF + 3], truth[L.TRUTH_SF : L.TRUTH_SF + 3], atol=MG / 2)
        np.testing.assert_allclose(tr[L.TRUTH_POS : L.TRUTH_POS + 3], [f32(v) for v in truth[L.TRUTH_POS : L.TRUTH_POS + 3]])
        # TRUTH_ACC = R f + g e_down, R of the decoded (roll, pitch, yaw).
        eta = model_from_euler_ned(*tr[L.TRUTH_EULER : L.TRUTH_EULER + 3])
        acc_model = rotation_matrix(*eta) @ body_from_frd(tr[L.TRUTH_SF : L.TRUTH_SF + 3]) - [0.0, 0.0, G]
        np.testing.assert_allclose(tr[L.TRUTH_ACC : L.TRUTH_ACC + 3], model_from_ned(acc_model), atol=1e-9)
        if with_gps is None:
            assert frame.gps is None and hg == []
        else:
            (g,) = hg
            fg = frame.gps
            assert (fg[L.GPS_FIX], fg[L.GPS_SATS]) == (g.fix_type, g.satellites_visible)
            assert (fg[L.GPS_LAT], fg[L.GPS_LON], fg[L.GPS_ALT]) == (g.lat * 1e-7, g.lon * 1e-7, g.alt * 1e-3)
            assert abs(fg[L.GPS_LAT] - gps[L.GPS_LAT]) <= 0.6e-7 and abs(fg[L.GPS_ALT] - gps[L.GPS_ALT]) <= 6e-4
            np.testing.assert_allclose(fg[L.GPS_VEL_NED : L.GPS_VEL_NED + 3], gps[L.GPS_VEL_NED : L.GPS_VEL_NED + 3],
                                       atol=0.006)  # fmt: skip
            assert (fg[L.GPS_EPH], fg[L.GPS_EPV], fg[L.GPS_COG]) == (g.eph * 0.01, g.epv * 0.01, g.cog * 0.01)
    assert dec.malformed == 0 and dec.other == 0


def _frames(datagram: bytes) -> list[bytes]:
    """The unsigned MAVLink 2 frames of a datagram, split by their length bytes."""
    out, pos = [], 0
    while pos < len(datagram):
        end = pos + 12 + datagram[pos + 1]
        out.append(datagram[pos:end])
        pos = end
    return out


def test_other_packaging_takes_the_frame_walk_and_malformed_parts_are_counted():
    enc = LinkEncoder(61)
    truth, sensors, gps = _random_period(np.random.default_rng(5))
    good = enc.period(12_000, truth, sensors, gps)
    hs, hq, att, lpos, hg = _frames(good)
    ref, _ = PeriodDecoder(G).decode(good)

    def flipped(at: int) -> bytes:
        b = bytearray(good)
        b[at] ^= 0x10
        return bytes(b)

    cases = {
        # name: (datagram, carries the period, malformed counted, other frames)
        "sensor payload": (flipped(20), False, 2, 0),  # bad CRC, then a period without its HIL_SENSOR
        "gps crc": (flipped(len(good) - 1), True, 1, 0),  # the period stands; its GPS is dropped
        "lpos msgid": (flipped(len(hs) + len(hq) + len(att) + 7), False, 2, 0),
        "magic": (flipped(0), False, 1, 0),  # nothing after a bad first byte is parsed
        "cut": (good[:-1], True, 1, 0),  # the GPS frame cut short: the period without it
        "cut header": (good[: len(hs) + 5], False, 2, 0),
        "empty": (b"", False, 0, 0),
        "reordered": (hg + att + hs + lpos + hq, True, 0, 0),
        "with origin": (enc.heartbeat_origin(0, DEFAULT_HOME) + good, True, 0, 2),
    }
    for name, (data, has_period, malformed, other) in cases.items():
        dec = PeriodDecoder(G)
        frame, others = dec.decode(data)
        assert (frame is not None) == has_period, name
        assert (dec.malformed, dec.other, len(others)) == (malformed, other, other), name
        if has_period:
            assert frame.t_us == 12_000 and frame.truth.tobytes() == ref.truth.tobytes(), name
            assert frame.sensors.tobytes() == ref.sensors.tobytes(), name
            if name in ("gps crc", "cut"):
                assert frame.gps is None
            else:
                assert frame.gps.tobytes() == ref.gps.tobytes(), name


# ============================================================================ fly on truth


def test_model_state_matches_sitl_frames():
    """truth_estimate applies exactly the frames of docs/conventions.md (quadcore.frames) and Eq. 3."""
    rng = np.random.default_rng(7)
    for _ in range(200):
        acc, gyro, pos, vel = (rng.normal(0, 5, 3) for _ in range(4))
        roll, pitch = rng.uniform(-1.2, 1.2, 2)
        yaw = rng.uniform(-math.pi, math.pi)
        v = _model_state(*acc, *gyro, roll, pitch, yaw, *pos, *vel, G)
        eta = model_from_euler_ned(roll, pitch, yaw)
        expected_acc = rotation_matrix(eta[0], eta[1], eta[2]) @ body_from_frd(acc) + np.array([0.0, 0.0, -G])
        np.testing.assert_allclose(v[0:3], model_from_ned(pos), atol=1e-12)
        np.testing.assert_allclose(v[3:6], model_from_ned(vel), atol=1e-12)
        np.testing.assert_allclose(v[6:9], expected_acc, atol=1e-12)
        np.testing.assert_allclose(v[9:12], eta, atol=1e-12)
        np.testing.assert_allclose(v[12:15], body_from_frd(gyro), atol=1e-12)
        truth = np.zeros(L.TRUTH_SIZE)
        truth[L.TRUTH_SF : L.TRUTH_SF + 3], truth[L.TRUTH_RATE : L.TRUTH_RATE + 3] = acc, gyro
        truth[L.TRUTH_EULER : L.TRUTH_EULER + 3] = roll, pitch, yaw
        truth[L.TRUTH_POS : L.TRUTH_POS + 3], truth[L.TRUTH_VEL : L.TRUTH_VEL + 3] = pos, vel
        est = truth_estimate(SimFrame(123_456_000, np.zeros(L.SENSOR_SIZE), None, truth), G)
        assert est.t == pytest.approx(123.456) and est.t_us == 123_456_000
        assert np.concatenate([est.xi, est.xi_dot, est.xi_ddot, est.eta, est.nu]).tobytes() == v.tobytes()
    # At rest and level the accelerometer reads (0, 0, -g) in FRD: zero acceleration.
    np.testing.assert_allclose(_model_state(0, 0, -G, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, G)[6:9], 0.0, atol=1e-12)
    # yaw = -pi is psi = +pi (wrapped to (-pi, pi]), as quadcore.frames does it.
    assert _model_state(0, 0, -G, 0, 0, 0, 0, 0, -math.pi, 0, 0, 0, 0, 0, 0, G)[11] == pytest.approx(math.pi)


# ============================================================================ SimLink on real sockets


def rest_period(enc: LinkEncoder, t_us: int, gps: bool = False) -> bytes:
    """A period of a level vehicle at rest at home (exact sensors)."""
    truth, sensors = np.zeros(L.TRUTH_SIZE), np.zeros(L.SENSOR_SIZE)
    truth[L.TRUTH_Q] = 1.0
    truth[L.TRUTH_SF + 2] = sensors[L.SENSOR_ACC + 2] = -G
    fix = np.zeros(L.GPS_SIZE)
    fix[L.GPS_FIX], fix[L.GPS_LAT], fix[L.GPS_LON], fix[L.GPS_ALT] = 3, DEFAULT_HOME.lat, DEFAULT_HOME.lon, 584.0
    return enc.period(t_us, truth, sensors, fix if gps else None)


class FakeSitl:
    """The SITL's end of the simulator link, framed by the SITL's own encoder (quadcore.wire.simlink)."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(2.0)
        self.port = self.sock.getsockname()[1]
        self.enc = LinkEncoder(61)
        self.dec = LinkDecoder()

    def send(self, data: bytes, to: tuple) -> None:
        self.sock.sendto(data, to)

    def receive(self) -> list:
        data, _ = self.sock.recvfrom(65535)
        return self.dec.decode(data)

    def next_of(self, kind: type):
        """The next message of that type, skipping the others (hello heartbeats, parameter re-sends)."""
        while True:
            for m in self.receive():
                if type(m) is kind:
                    return m

    def close(self) -> None:
        self.sock.close()


def _read_when_ready(link: SimLink, timeout: float = 2.0):
    """Wait for the link's socket to be readable, then read one datagram, as the app's loop does."""
    sel = selectors.DefaultSelector()
    sel.register(link.fileno(), selectors.EVENT_READ)
    try:
        assert sel.select(timeout), "nothing arrived on the simulator link"
        return link.read()
    finally:
        sel.close()


@pytest.fixture
def sim_pair():
    sitl = FakeSitl()
    origins, values, health, acks = [], [], [], []
    now = [100.0]
    link = SimLink(61, sitl.port, w_max=1000.0, sim_params=lambda: [("SIM_WIND_SPD", 3.0), ("SIM_SPEEDUP", 1.0)],
                   on_origin=origins.append, on_param_value=lambda n, v: values.append((n, v)),
                   on_health=health.append, on_failure_ack=acks.append, clock=lambda: now[0])  # fmt: skip
    addr = link._sock.getsockname()
    try:
        yield sitl, link, addr, origins, values, health, acks, now
    finally:
        link.close()
        sitl.close()


def test_simlink_frame_answer_origin_and_reconnect_push(sim_pair):
    sitl, link, addr, origins, values, health, *_ = sim_pair
    sitl.send(sitl.enc.heartbeat_origin(0, DEFAULT_HOME), addr)
    assert _read_when_ready(link) is None and origins == [DEFAULT_HOME]
    truth, sensors, gps = _random_period(np.random.default_rng(1))
    sitl.send(sitl.enc.period(123_456_000, truth, sensors, gps), addr)
    frame = _read_when_ready(link)
    assert frame.t_us == 123_456_000
    np.testing.assert_allclose(frame.truth[L.TRUTH_POS : L.TRUTH_POS + 3], truth[L.TRUTH_POS : L.TRUTH_POS + 3],
                               rtol=1e-6)  # float32 on the wire  # fmt: skip
    assert frame.gps is not None and frame.gps[L.GPS_FIX] == gps[L.GPS_FIX]
    assert health == [True] and link.healthy
    # The first state is a (re)connection: SIM_WIND_SPD is pushed, SIM_SPEEDUP is read from the SITL.
    pushed = [sitl.receive() for _ in range(2)]
    kinds = sorted(type(m[0]).__name__ + ":" + m[0].name for m in pushed)
    assert kinds == ["ParamRequestRead:SIM_SPEEDUP", "ParamSet:SIM_WIND_SPD"]
    link.answer(frame.t_us, np.array([500.0, 1000.0, 1500.0, float("nan")]), armed=True)
    (ctrl,) = sitl.receive()
    assert ctrl.time_usec == 123_456_000 and ctrl.mode == 128 and ctrl.flags == 1
    assert ctrl.controls == pytest.approx((0.5, 1.0, 1.0, 0.0))  # clipped to [0, 1]; NaN = rotor off
    # The SITL's PARAM_VALUE reaches the callback and settles the relay.
    sitl.send(sitl.enc.param_value("SIM_WIND_SPD", 3.0, 20, 0), addr)
    assert _read_when_ready(link) is None and values == [("SIM_WIND_SPD", 3.0)]
    assert "SIM_WIND_SPD" not in link._pending
    # A new SITL run (its clock went back) is a reconnection too: the parameters go again.
    sitl.send(rest_period(sitl.enc, 0), addr)
    assert _read_when_ready(link).t_us == 0 and link.stats.reconnects == 2
    assert sorted(type(sitl.receive()[0]).__name__ for _ in range(2)) == ["ParamRequestRead", "ParamSet"]


def test_simlink_duplicate_state_answered_again_not_stepped(sim_pair):
    sitl, link, addr, *_ = sim_pair
    state = rest_period(sitl.enc, 4000)
    sitl.send(state, addr)
    frame = _read_when_ready(link)
    for _ in range(2):  # the reconnection push
        sitl.receive()
    link.answer(frame.t_us, np.full(4, 400.0), armed=False)
    first = sitl.receive()
    sitl.send(state, addr)  # the SITL re-sends after 0.5 s without (or with a lost) answer
    assert _read_when_ready(link) is None
    assert sitl.receive() == first and link.stats.duplicates == 1 and link.stats.states == 1


def test_simlink_drops_and_counts_malformed(sim_pair):
    sitl, link, addr, *_ = sim_pair
    good = rest_period(sitl.enc, 8000)
    bad_crc = bytearray(good)
    bad_crc[20] ^= 0xFF
    for junk in (b"\x00garbage", good[:30], bytes(bad_crc), good[: len(good) // 3 * 2]):
        sitl.send(junk, addr)
        assert _read_when_ready(link) is None
    assert link.stats.malformed >= 4 and link.stats.states == 0
    sitl.send(good, addr)
    assert _read_when_ready(link).t_us == 8000


def test_simlink_health_blames_only_a_silent_simulator(sim_pair):
    """Issue 9: a busy autopilot (compiling on arming) is not a lost simulator; a SITL that stops is."""
    sitl, link, addr, _, _, health, _, now = sim_pair
    link.tick()
    assert sitl.receive() == [] and sitl.dec.ignored == 1  # the hello HEARTBEAT: the SITL waits for one
    sitl.send(rest_period(sitl.enc, 4000), addr)
    link.answer(_read_when_ready(link).t_us, np.zeros(4), armed=True)
    # The autopilot is busy 2 s in flight.step before its answer: the SITL could not send anything.
    sitl.send(rest_period(sitl.enc, 8000), addr)
    frame = _read_when_ready(link)
    now[0] += 2.0
    link.answer(frame.t_us, np.zeros(4), armed=True)
    link.tick()  # the app's loop ticks after each answer
    # Busy 2 s after its answer (a ground-station request) while the next state waits in the socket.
    sitl.send(rest_period(sitl.enc, 12000), addr)
    sel = selectors.DefaultSelector()
    sel.register(link.fileno(), selectors.EVENT_READ)
    assert sel.select(2.0)
    sel.close()
    now[0] += 2.0
    link.tick()
    assert health == [True] and link.healthy and link.stats.reconnects == 1
    link.answer(link.read().t_us, np.zeros(4), armed=True)
    # Now the SITL is gone: nothing comes after the answer.
    now[0] += 0.99
    link.tick()
    assert link.healthy
    now[0] += 0.02
    link.tick()
    assert health == [True, False] and not link.healthy
    # It comes back: healthy again, and that is a reconnection (the parameters are pushed again).
    sitl.send(rest_period(sitl.enc, 16000), addr)
    _read_when_ready(link)
    assert health == [True, False, True] and link.stats.reconnects == 2


def test_simlink_parameter_retry(sim_pair):
    sitl, link, addr, *_, now = sim_pair
    sitl.send(rest_period(sitl.enc, 4000), addr)
    _read_when_ready(link)
    for _ in range(2):
        sitl.receive()
    link.relay_param("SIM_ENGINE_MUL", 0.5)
    (first,) = sitl.receive()
    now[0] += 0.3
    link.tick()  # within PARAM_RETRY_S: nothing re-sent
    now[0] += 0.3
    sitl.send(rest_period(sitl.enc, 8000), addr)
    _read_when_ready(link)
    link.tick()  # 0.6 s without PARAM_VALUE: sent again (with the unanswered reconnection push)
    again = {m.name: m.value for m in (sitl.next_of(ParamSet) for _ in range(2))}
    assert first.name == "SIM_ENGINE_MUL" and again == {"SIM_ENGINE_MUL": 0.5, "SIM_WIND_SPD": 3.0}
    assert link.stats.param_sets == 4


def test_simlink_relays_failure_injection_and_reports_each_ack(sim_pair):
    sitl, link, addr, _, _, _, acks, now = sim_pair
    sitl.send(rest_period(sitl.enc, 4000), addr)
    _read_when_ready(link)
    for _ in range(2):
        sitl.receive()
    link.inject_failure(mavlink.FAILURE_UNIT_SYSTEM_MOTOR, mavlink.FAILURE_TYPE_OFF, 1)
    link.inject_failure(mavlink.FAILURE_UNIT_SENSOR_GPS, mavlink.FAILURE_TYPE_OFF, 0)  # waits for the first's ACK
    cmd = sitl.next_of(CommandLong)
    assert (cmd.target_system, cmd.target_component, cmd.command, cmd.confirmation) == (61, 25, 420, 0)
    assert cmd.params[:3] == (101.0, 1.0, 1.0) and (cmd.source_system, cmd.source_component) == (61, 1)
    now[0] += 0.6
    link.tick()  # no ACK within FAILURE_RETRY_S: the same command again, confirmation 1
    again = sitl.next_of(CommandLong)
    assert again.params == cmd.params and again.confirmation == 1
    sitl.send(sitl.enc.command_ack(420, mavlink.MAV_RESULT_ACCEPTED, 61, 1), addr)
    assert _read_when_ready(link) is None
    assert acks == [FailureAck(101, 1, 1, mavlink.MAV_RESULT_ACCEPTED)] and link.last_failure_ack == acks[0]
    second = sitl.next_of(CommandLong)  # the queued one goes out now
    assert second.params[:3] == (4.0, 1.0, 0.0)
    sitl.send(sitl.enc.command_ack(420, mavlink.MAV_RESULT_UNSUPPORTED, 61, 1), addr)
    _read_when_ready(link)
    assert acks[1] == FailureAck(4, 1, 0, mavlink.MAV_RESULT_UNSUPPORTED)
    # Never answered: given up after FAILURE_MAX_TRIES sends, reported as FAILED.
    link.inject_failure(mavlink.FAILURE_UNIT_SENSOR_BARO, mavlink.FAILURE_TYPE_STUCK, 0)
    for _ in range(5):
        now[0] += 0.6
        link.tick()
    assert acks[2] == FailureAck(3, 2, 0, mavlink.MAV_RESULT_FAILED) and link.stats.failure_commands == 8
