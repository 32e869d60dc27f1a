"""Commands, mode encoding, offboard setpoints and the FTP refusal, against a recording flight controller."""

from __future__ import annotations

import dataclasses
import math
import struct

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.estimation.estimate import Estimate
from autopilot.events import StatusText
from autopilot.flight import CommandResult, FlightController, FlightMode
from autopilot.mavlink.commands import CommandProtocol, statustext
from autopilot.mavlink.modes import (
    GENERIC_CUSTOM_MODES,
    Profile,
    decode_do_set_mode,
    decode_set_mode,
    encode,
    px4_custom_mode,
)
from autopilot.parameters import ParamStore, default_flight_settings
from quadcore.frames import DEFAULT_HOME, ned_from_model

NAN = math.nan
GCS = (255, 190)
MAVSDK = (245, 190)
OK, TEMP, DENIED, UNSUPPORTED, FAILED, FRAME = 0, 1, 2, 3, 4, 9


def wire(msg, src=GCS):
    mav = mavlink.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
    return mav.parse_char(msg.pack(mav))


class FakeFlight:
    """Records the flight API calls (interfaces B) and answers with a settable result."""

    def __init__(self):
        self.calls: list[tuple] = []
        self.result = CommandResult(OK)
        self.home = DEFAULT_HOME
        self.estimate = Estimate(
            t=1.0, xi=np.array([1.0, -2.0, 3.0]), xi_dot=np.zeros(3), xi_ddot=np.zeros(3), eta=np.zeros(3), nu=np.zeros(3)
        )  # model frame: NED (1, 2, -3)

    def _call(self, *call):
        self.calls.append(call)
        return self.result

    def arm(self, force=False):
        return self._call("arm", force)

    def disarm(self, force=False):
        return self._call("disarm", force)

    def set_mode(self, mode):
        return self._call("set_mode", mode)

    def takeoff(self, alt_rel):
        return self._call("takeoff", alt_rel)

    def land(self, ned_xy=None):
        return self._call("land", ned_xy)

    def return_to_launch(self):
        return self._call("rtl")

    def start_mission(self, first=0):
        return self._call("start_mission", first)

    def set_current_item(self, seq, reset_jumps=False):
        return self._call("set_current_item", seq, reset_jumps)

    def set_speed(self, speed):
        return self._call("set_speed", speed)

    def offboard_setpoint(self, pos_ned, vel_ned, yaw, wall_time):
        self.calls.append(("offboard", pos_ned, vel_ned, yaw, wall_time))


class GotoFlight(FakeFlight):
    def reposition(self, pos_ned, yaw, speed):
        return self._call("reposition", pos_ned, yaw, speed)


class FakeTelemetry:
    def __init__(self):
        self.calls: list[tuple] = []

    def set_interval(self, msg_id, interval_us):
        self.calls.append(("interval", msg_id, interval_us))
        return OK

    def request(self, msg_id, link, param2):
        self.calls.append(("request", msg_id, link, param2))
        return UNSUPPORTED if msg_id in (435, 395, 397) else OK


class Harness:
    def __init__(self, profile=Profile.PX4, flight=None, sysid=1):
        self.flight = flight if flight is not None else FakeFlight()
        self.telemetry = FakeTelemetry()
        self.sent: list[tuple] = []
        self.bcast: list = []
        self.t = 50.0
        self.proto = CommandProtocol(
            self.flight,
            ParamStore(None, sysid=sysid),
            self.telemetry,
            lambda m, link: self.sent.append((wire(m, (sysid, 1)), link)),
            lambda m: self.bcast.append(wire(m, (sysid, 1))),
            sysid=sysid,
            profile=profile,
            clock=lambda: self.t,
        )

    def long(self, command, *params, src=GCS, confirmation=0, target=(1, 1)):
        p = list(params) + [0.0] * (7 - len(params))
        msg = mavlink.MAVLink_command_long_message(target[0], target[1], command, confirmation, *p)
        return self._run(msg, src)

    def int(self, command, frame, p1=0.0, p2=0.0, p3=0.0, p4=0.0, x=0, y=0, z=0.0, src=GCS):
        msg = mavlink.MAVLink_command_int_message(1, 1, frame, command, 0, 0, p1, p2, p3, p4, x, y, z)
        return self._run(msg, src)

    def _run(self, msg, src):
        n = len(self.sent)
        assert self.proto.handle(wire(msg, src), "link0")
        acks = [m for m, _ in self.sent[n:] if m.get_type() == "COMMAND_ACK"]
        assert len(acks) <= 1
        return acks[0] if acks else None

    def texts(self):
        return [m.text for m in self.bcast if m.get_type() == "STATUSTEXT"]


# --------------------------------------------------------------------------- mode encoding


def test_px4_encoding_table():
    expect = {
        FlightMode.TAKEOFF: 33816576, FlightMode.HOLD: 50593792, FlightMode.MISSION: 67371008,
        FlightMode.RETURN: 84148224, FlightMode.LAND: 100925440, FlightMode.OFFBOARD: 393216,
    }  # fmt: skip
    for mode, custom in expect.items():
        assert encode(mode, Profile.PX4) == (29, custom)
        assert encode(mode, Profile.PX4, armed=True) == (157, custom)
        assert decode_set_mode(1, custom, Profile.PX4) is mode
    for mode in FlightMode:
        base, custom = encode(mode, Profile.GENERIC, armed=True)
        assert base & 32 == 0 and base & 128 and custom == GENERIC_CUSTOM_MODES[mode]
        assert decode_set_mode(base, custom, Profile.GENERIC) is mode
    assert len(set(GENERIC_CUSTOM_MODES.values())) == len(FlightMode)


def test_px4_decoding_of_other_modes():
    assert decode_set_mode(1, px4_custom_mode(3, 0), Profile.PX4) is FlightMode.HOLD  # POSCTL
    assert decode_set_mode(1, px4_custom_mode(2, 0), Profile.PX4) is FlightMode.HOLD  # ALTCTL
    assert decode_set_mode(1, px4_custom_mode(4, 1), Profile.PX4) is FlightMode.HOLD  # AUTO.READY
    for main, sub in ((1, 0), (7, 0), (5, 0), (4, 8), (4, 9), (3, 1)):  # MANUAL, STAB, ACRO, FOLLOW, PRECLAND, ORBIT
        assert decode_set_mode(1, px4_custom_mode(main, sub), Profile.PX4) is None
    assert decode_set_mode(0, 67371008, Profile.PX4) is None  # no CUSTOM_MODE_ENABLED
    assert decode_set_mode(1, 67371008 | 5, Profile.PX4) is None  # low bits are not PX4's
    # MAVSDK: DO_SET_MODE(1 | armed 128, main, sub)
    assert decode_do_set_mode(1 | 128, 4, 4, Profile.PX4) is FlightMode.MISSION
    assert decode_do_set_mode(1, 6, 0, Profile.PX4) is FlightMode.OFFBOARD
    assert decode_do_set_mode(1, 4, 5, Profile.PX4) is FlightMode.RETURN
    assert decode_do_set_mode(NAN, 4, 4, Profile.PX4) is None
    assert decode_do_set_mode(1, 4.5, 4, Profile.PX4) is None
    # MAVProxy under GENERIC: DO_SET_MODE(1, ArduCopter number)
    assert decode_do_set_mode(1, 5, 0, Profile.GENERIC) is FlightMode.HOLD
    assert decode_do_set_mode(1, 3, NAN, Profile.GENERIC) is FlightMode.MISSION
    assert decode_do_set_mode(1, 4, 4, Profile.GENERIC) is None


# --------------------------------------------------------------------------- commands


def test_arm_disarm_and_force():
    h = Harness()
    assert h.long(400, 1).result == OK
    assert h.long(400, 0).result == OK
    assert h.long(400, 0, 21196).result == OK
    assert h.long(400, 1, 2989).result == OK
    assert h.flight.calls == [("arm", False), ("disarm", False), ("disarm", True), ("arm", True)]
    ack = h.long(400, NAN)
    assert ack.result == DENIED and len(h.flight.calls) == 4
    assert h.long(400, 0.5).result == DENIED


def test_ack_goes_to_the_requester_and_carries_flight_result_text():
    h = Harness()
    h.flight.result = CommandResult(DENIED, "Arming denied: home position not known")
    ack = h.long(400, 1, src=MAVSDK)
    assert (ack.command, ack.result, ack.target_system, ack.target_component) == (400, DENIED, 245, 190)
    (text,) = [m for m in h.bcast if m.get_type() == "STATUSTEXT"]
    assert text.text == "Arming denied: home position not known" and text.severity == mavlink.MAV_SEVERITY_CRITICAL


def test_commands_for_other_vehicles_are_ignored():
    h = Harness(sysid=2)
    assert h.long(400, 1, target=(1, 1)) is None
    assert h.long(400, 1, target=(2, 7)) is None
    assert h.flight.calls == []
    assert h.long(400, 1, target=(0, 0)).result == OK  # broadcast
    assert h.long(400, 1, target=(2, 1)).result == OK


def test_takeoff_altitude_conventions():
    h = Harness()
    assert h.long(22, NAN, 0, 0, NAN, NAN, NAN, NAN).result == OK  # MAVSDK-PX4: all NaN -> MIS_TAKEOFF_ALT
    assert h.long(22, -1, 0, 0, NAN, NAN, NAN, DEFAULT_HOME.alt + 10.0).result == OK  # QGC: AMSL
    ack = h.long(22, 0, 0, 0, NAN, NAN, NAN, 10.0)  # a relative altitude sent to a PX4: below home
    assert ack.result == DENIED and "AMSL" in "".join(h.texts())
    assert h.flight.calls == [("takeoff", None), ("takeoff", pytest.approx(10.0))]
    assert h.long(22, 0, 0, 0, NAN, NAN, NAN, DEFAULT_HOME.alt + 500.0).result == DENIED  # above MIS_TAKEOFF_ALT's max
    h.flight.home = None
    assert h.long(22, 0, 0, 0, NAN, NAN, NAN, 600.0).result == DENIED
    g = Harness(Profile.GENERIC)
    assert g.long(22, NAN, 0, 0, NAN, NAN, NAN, 2.0).result == OK  # MAVSDK-generic: relative
    assert g.flight.calls == [("takeoff", 2.0)]
    # COMMAND_INT: the frame says which altitude
    assert g.int(22, mavlink.MAV_FRAME_GLOBAL_INT, z=DEFAULT_HOME.alt + 4.0).result == OK
    assert g.int(22, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, z=3.0).result == OK
    assert g.flight.calls[1:] == [("takeoff", pytest.approx(4.0)), ("takeoff", 3.0)]


def test_command_int_unsupported_frame():
    h = Harness(flight=GotoFlight())
    for cmd in (22, 21, 192):
        ack = h.int(cmd, mavlink.MAV_FRAME_LOCAL_NED, x=10000, y=0, z=-5.0)
        assert ack.result == FRAME and ack.command == cmd
    assert h.int(192, mavlink.MAV_FRAME_BODY_FRD).result == FRAME
    assert h.flight.calls == []
    # A non-positional command ignores the frame
    assert h.int(20, mavlink.MAV_FRAME_LOCAL_NED).result == OK
    assert h.flight.calls == [("rtl",)]


def test_land_rtl_loiter_mission_start():
    h = Harness()
    assert h.long(21, 0, 0, 0, NAN, NAN, NAN, NAN).result == OK
    lat, lon = DEFAULT_HOME.to_geodetic([10.0, -5.0, 0.0])[:2]
    assert h.long(21, 0, 0, 0, NAN, lat, lon, NAN).result == OK
    assert h.long(20).result == OK
    assert h.long(17).result == OK
    assert h.long(300, 0, 0).result == OK
    assert h.long(300, 2, 5).result == OK
    assert h.long(300, -1).result == DENIED
    assert h.long(21, 0, 0, 0, NAN, 95.0, lon, NAN).result == DENIED  # not a latitude
    calls = h.flight.calls
    assert calls[0] == ("land", None)
    # COMMAND_LONG carries lat/lon as float32: ~0.4 m resolution here (why COMMAND_INT exists)
    assert calls[1][0] == "land" and calls[1][1] == (pytest.approx(10.0, abs=0.5), pytest.approx(-5.0, abs=0.5))
    assert calls[2:] == [("rtl",), ("set_mode", FlightMode.HOLD), ("start_mission", 0), ("start_mission", 2)]


def test_do_set_mode_and_set_mode_message():
    h = Harness()
    assert h.long(176, 1 | 128, 4, 4, NAN).result == OK  # MAVSDK start_mission
    assert h.long(176, 1, 4, 3).result == OK  # MAVSDK hold
    ack = h.long(176, 1 | 16 | 64, 1, 0)  # MAVProxy "mode MANUAL"
    assert ack.result == DENIED and "PX4 MANUAL (1/0) not supported" in "".join(h.texts())
    assert h.long(176, NAN, NAN, NAN).result == DENIED
    assert h.flight.calls == [("set_mode", FlightMode.MISSION), ("set_mode", FlightMode.HOLD)]
    # QGC: SET_MODE(base | CUSTOM_MODE_ENABLED, 32-bit custom_mode), acknowledged as DO_SET_MODE
    n = len(h.sent)
    h.proto.handle(wire(mavlink.MAVLink_set_mode_message(1, 29, 67371008)), "q")
    h.proto.handle(wire(mavlink.MAVLink_set_mode_message(1, 1, px4_custom_mode(3))), "q")  # Position -> Hold
    h.proto.handle(wire(mavlink.MAVLink_set_mode_message(1, 1, px4_custom_mode(7))), "q")  # Stabilized
    h.proto.handle(wire(mavlink.MAVLink_set_mode_message(9, 1, 67371008)), "q")  # another vehicle
    acks = [m for m, _ in h.sent[n:]]
    assert [(a.command, a.result, a.target_system) for a in acks] == [(176, OK, 255), (176, OK, 255), (176, DENIED, 255)]
    assert h.flight.calls[2:] == [("set_mode", FlightMode.MISSION), ("set_mode", FlightMode.HOLD)]


def test_change_speed_and_mission_current():
    h = Harness()
    assert h.long(178, 1, 4.5, -1).result == OK
    assert h.long(178, 1, -1).result == OK  # common.xml: -1 = no change, not forwarded
    assert h.long(178, 1, -2).result == OK  # -2 = back to the default: set_speed(-1)
    assert h.long(178, 1, NAN).result == DENIED
    assert h.long(178, 2, 1.0).result == DENIED  # climb speed
    assert h.long(178, 1, -5).result == DENIED
    assert h.long(224, 3, 0).result == OK
    assert h.long(224, -1, 1).result == OK
    assert h.long(224, NAN).result == DENIED
    assert h.long(224, 1.5).result == DENIED
    assert h.flight.calls == [("set_speed", 4.5), ("set_speed", -1.0), ("set_current_item", 3, False),  # -2 -> default
                              ("set_current_item", -1, True)]  # fmt: skip


def test_reposition_pause_goto_and_unsupported():
    h = Harness()
    # QGC Pause: COMMAND_LONG or COMMAND_INT with no position
    assert h.long(192, -1, 1, 0, NAN, NAN, NAN, NAN).result == OK
    assert h.int(192, mavlink.MAV_FRAME_GLOBAL, -1, 1, 0, NAN, 2**31 - 1, 2**31 - 1, NAN).result == OK
    assert h.flight.calls == [("set_mode", FlightMode.HOLD)] * 2
    lat, lon = DEFAULT_HOME.to_geodetic([20.0, 10.0, 0.0])[:2]
    ack = h.int(192, mavlink.MAV_FRAME_GLOBAL_INT, -1, 1, 0, NAN, round(lat * 1e7), round(lon * 1e7), 590.0)
    assert ack.result == UNSUPPORTED and len(h.flight.calls) == 2
    g = Harness(flight=GotoFlight())
    ack = g.int(192, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 2.0, 1, 0, 0.5, round(lat * 1e7), round(lon * 1e7), 6.0)
    assert ack.result == OK
    (name, pos, yaw, speed), = g.flight.calls
    assert name == "reposition" and yaw == 0.5 and speed == 2.0
    np.testing.assert_allclose(pos, [20.0, 10.0, -6.0], atol=0.02)
    assert g.long(192, -1, 1, 0, NAN, NAN, NAN, DEFAULT_HOME.alt + 8.0).result == OK  # altitude only
    np.testing.assert_allclose(g.flight.calls[-1][1], [1.0, 2.0, -8.0], atol=0.01)
    assert g.flight.calls[-1][2] is None and g.flight.calls[-1][3] is None
    assert g.long(192, -1, 1, 0, NAN, lat, NAN, 5.0).result == DENIED  # half a position


def test_requests_are_delegated_to_telemetry():
    h = Harness()
    assert h.long(512, 148).result == OK
    assert h.long(512, 435, 0).result == UNSUPPORTED  # AVAILABLE_MODES: telemetry says no
    assert h.long(512, 397).result == UNSUPPORTED  # COMPONENT_METADATA
    assert h.long(520, 1).result == OK
    assert h.long(519, 1).result == OK
    assert h.long(410).result == OK
    assert h.long(511, 33, 100000).result == OK
    assert h.long(511, 33, -1).result == OK
    assert h.long(512, NAN).result == DENIED
    assert h.long(511, 33, NAN).result == DENIED
    assert h.telemetry.calls == [
        ("request", 148, "link0", 0.0), ("request", 435, "link0", 0.0), ("request", 397, "link0", 0.0),
        ("request", 148, "link0", 0.0), ("request", 300, "link0", 0.0), ("request", 242, "link0", 0.0),
        ("interval", 33, 100000), ("interval", 33, -1),
    ]  # fmt: skip
    # A retried request is executed again (the message may be what got lost)
    h.long(512, 242, confirmation=1)
    assert h.telemetry.calls[-1] == ("request", 242, "link0", 0.0)


def test_unknown_and_unsupported_commands():
    h = Harness()
    for cmd in (31000, 246, 193, 179):
        assert h.long(cmd, 1).result == UNSUPPORTED
    assert "restart" in "".join(h.texts())  # reboot explains itself
    assert h.flight.calls == [] and h.telemetry.calls == []


def test_retransmission_is_idempotent():
    h = Harness()
    h.flight.result = CommandResult(OK)
    assert h.long(22, NAN, 0, 0, NAN, NAN, NAN, NAN).result == OK
    h.flight.result = CommandResult(DENIED, "already flying")  # what a second execution would say
    assert h.long(22, NAN, 0, 0, NAN, NAN, NAN, NAN, confirmation=1).result == OK
    assert h.long(22, NAN, 0, 0, NAN, NAN, NAN, NAN, confirmation=2).result == OK
    assert h.flight.calls == [("takeoff", None)]
    assert h.texts() == []
    # Another sender, a fresh command (confirmation 0) or a late retry is executed
    assert h.long(22, NAN, 0, 0, NAN, NAN, NAN, NAN, confirmation=1, src=MAVSDK).result == DENIED
    assert h.long(22, NAN, 0, 0, NAN, NAN, NAN, NAN).result == DENIED
    h.t += 10.0
    assert h.long(22, NAN, 0, 0, NAN, NAN, NAN, NAN, confirmation=1).result == DENIED
    assert len(h.flight.calls) == 4


def test_flight_exception_becomes_failed():
    h = Harness()

    def broken(force=False):
        raise RuntimeError("boom")

    h.flight.arm = broken
    ack = h.long(400, 1)
    assert ack.result == FAILED and "RuntimeError" in "".join(h.texts())


def test_real_flight_controller_accepts_the_calls():
    store = ParamStore(None)
    fc = FlightController(store.flight_settings())
    h = Harness(flight=fc)
    ack = h.long(400, 1)
    assert ack.result == DENIED and "Arming denied" in "".join(h.texts())  # no state from the simulator yet
    assert h.long(176, 1, 4, 3).result == OK and fc.mode is FlightMode.HOLD
    assert h.long(178, 1, 4.0).result == OK
    assert h.long(176, 1, 4, 4).result == DENIED  # no mission uploaded


# --------------------------------------------------------------------------- offboard setpoints


def _setpoint(mask, frame=mavlink.MAV_FRAME_LOCAL_NED, pos=(1.0, 2.0, -3.0), vel=(0.5, 0.0, -0.1), yaw=0.3):
    return wire(mavlink.MAVLink_set_position_target_local_ned_message(0, 1, 1, frame, mask, *pos, *vel, 0, 0, 0, yaw, 0))


def test_offboard_setpoints():
    h = Harness()
    h.proto.handle(_setpoint(2552), "m")  # MAVSDK position + yaw
    h.proto.handle(_setpoint(2503), "m")  # MAVSDK velocity + yaw
    h.proto.handle(_setpoint(2552 | 1024), "m")  # position, yaw ignored
    h.proto.handle(_setpoint(0b110111111000, mavlink.MAV_FRAME_LOCAL_OFFSET_NED, pos=(1.0, 0.0, -1.0)), "m")
    calls = h.flight.calls
    assert [c[0] for c in calls] == ["offboard"] * 4
    np.testing.assert_allclose(calls[0][1], [1, 2, -3])
    assert calls[0][2] is None and calls[0][3] == pytest.approx(0.3) and calls[0][4] == 50.0
    assert calls[1][1] is None
    np.testing.assert_allclose(calls[1][2], [0.5, 0.0, -0.1], atol=1e-7)
    assert calls[2][3] is None
    np.testing.assert_allclose(calls[3][1], ned_from_model(h.flight.estimate.xi) + [1.0, 0.0, -1.0])
    assert h.sent == []  # setpoints are not acknowledged
    for bad in (
        _setpoint(2552, mavlink.MAV_FRAME_BODY_NED + 100),  # no such frame
        _setpoint(2552, mavlink.MAV_FRAME_GLOBAL),  # not a local frame
        _setpoint(0b110111111011),  # only z of the position
        _setpoint(0b110111111111 & ~(64 | 128 | 256)),  # acceleration only
        _setpoint(2552, pos=(NAN, 0.0, 0.0)),
    ):
        h.proto.handle(bad, "m")
    assert len(h.flight.calls) == 4 and h.proto.dropped == 5


def test_body_frame_setpoints_turn_with_the_heading():
    h = Harness()
    h.flight.estimate = h.flight.estimate._replace(eta=np.array([0.0, 0.0, -math.pi / 2]))  # heading east (NED yaw +90 deg)
    h.proto.handle(_setpoint(2503, mavlink.MAV_FRAME_BODY_NED, vel=(1.0, 0.0, 0.0)), "m")  # MAVSDK set_velocity_body
    np.testing.assert_allclose(h.flight.calls[-1][2], [0.0, 1.0, 0.0], atol=1e-12)  # forward = east
    h.proto.handle(_setpoint(2552, mavlink.MAV_FRAME_BODY_OFFSET_NED, pos=(2.0, 0.0, -1.0)), "m")
    here = ned_from_model(h.flight.estimate.xi)
    np.testing.assert_allclose(h.flight.calls[-1][1], here + [0.0, 2.0, -1.0], atol=1e-12)  # 2 m ahead, 1 m up


# --------------------------------------------------------------------------- FTP and STATUSTEXT


def test_ftp_is_refused_with_a_nak():
    h = Harness()
    req = struct.pack("<HBBBBBBI", 7, 0, 4, 20, 0, 0, 0, 0) + b"@PARAM/param.pck?withdefaults=1"
    h.proto.handle(wire(mavlink.MAVLink_file_transfer_protocol_message(0, 1, 1, list(req.ljust(251, b"\0"))),
                        src=(255, 230)), "mp")  # fmt: skip
    h.proto.handle(wire(mavlink.MAVLink_file_transfer_protocol_message(0, 1, 1, list(struct.pack("<HBB", 8, 0, 1).ljust(251, b"\0"))),
                        src=(255, 230)), "mp")  # fmt: skip
    (open_nak, _), (term_nak, _) = h.sent
    assert (open_nak.target_system, open_nak.target_component) == (255, 230)
    seq, session, opcode, size, req_opcode = struct.unpack_from("<HBBBB", bytes(open_nak.payload))
    assert (seq, session, opcode, size, req_opcode, open_nak.payload[12]) == (8, 0, 129, 1, 4, 10)  # FileNotFound
    assert struct.unpack_from("<HBBBB", bytes(term_nak.payload)) == (9, 0, 129, 1, 1)
    assert term_nak.payload[12] == 7  # UnknownCommand


def test_statustext_chunking():
    assert len(statustext(6, "short")) == 1 and statustext(6, "short")[0].id == 0
    text = "x" * 120
    parts = [wire(m) for m in statustext(4, text, chunk_id=9)]
    assert [(p.id, p.chunk_seq, len(p.text)) for p in parts] == [(9, 0, 50), (9, 1, 50), (9, 2, 20)]
    parts = [wire(m) for m in statustext(4, "y" * 100, chunk_id=3)]
    assert [len(p.text) for p in parts] == [50, 50, 0]  # an empty last chunk ends the text


def test_repeated_mode_changes_by_command_int_are_all_carried_out():
    h = Harness()
    hold, mission = (1.0, 4.0, 3.0), (1.0, 4.0, 4.0)
    for p in (hold, mission, hold):
        assert h.int(176, mavlink.MAV_FRAME_GLOBAL, *p).result == OK
    modes = [c[1] for c in h.flight.calls if c[0] == "set_mode"]
    assert [m.name for m in modes] == ["HOLD", "MISSION", "HOLD"]
    assert h.int(176, mavlink.MAV_FRAME_GLOBAL, *hold).result == OK  # an immediate repeat is a retransmission: acknowledged again
    assert len([c for c in h.flight.calls if c[0] == "set_mode"]) == 3


def test_land_at_lat_lon_zero_means_here():
    h = Harness()
    assert h.long(21, 0, 0, 0, NAN, 0.0, 0.0, 0.0).result == OK
    assert h.flight.calls[-1] == ("land", None)


# --------------------------------------------------------------------------- MAVProxy's everyday commands


class _Item:
    def __init__(self, command):
        self.command = command


class _Mission:
    def __init__(self, *commands):
        self.items = [_Item(c) for c in commands]


def test_mavproxy_land_is_do_land_start_and_flies_the_landing_sequence():
    # MAVProxy's `land` (mavproxy_misc.cmd_land): COMMAND_LONG DO_LAND_START, target component 0, all params 0.
    h = Harness()
    ack = h.long(mavlink.MAV_CMD_DO_LAND_START, target=(1, 0))
    assert ack.result == DENIED and h.flight.calls == []
    assert "long NAV_LAND" in "".join(h.texts())  # says what to type instead
    h.flight.mission = _Mission(16, 16, mavlink.MAV_CMD_DO_LAND_START, 16, 21)
    assert h.long(mavlink.MAV_CMD_DO_LAND_START, target=(1, 0)).result == OK
    assert h.flight.calls == [("start_mission", 3)]  # Mission mode from the item after the marker, as PX4
    h.flight.mission = _Mission(16, mavlink.MAV_CMD_DO_LAND_START)  # a marker with nothing after it
    assert h.long(mavlink.MAV_CMD_DO_LAND_START, 1, target=(1, 0)).result == DENIED


def test_mavproxy_takeoff_5_says_exactly_what_to_type():
    # MAVProxy's `takeoff 5` (mavproxy_cmdlong.cmd_takeoff): params 1-6 are 0, param7 = 5.
    h = Harness()
    ack = h.long(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0)
    assert ack.result == DENIED and h.flight.calls == []
    text = "".join(h.texts())
    assert f"takeoff {DEFAULT_HOME.alt + 5.0:g}" in text and "AMSL" in text
    assert h.long(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, DEFAULT_HOME.alt + 5.0).result == OK
    assert h.flight.calls == [("takeoff", pytest.approx(5.0))]


def test_preflight_storage_read_write_accepted_reset_restores_defaults():
    h = Harness()
    store = h.proto.store
    reset: list = []
    h.proto._on_params_reset = reset.append
    assert h.long(mavlink.MAV_CMD_PREFLIGHT_STORAGE, 0).result == OK  # read: loaded at start
    assert h.long(mavlink.MAV_CMD_PREFLIGHT_STORAGE, 1).result == OK  # write: saved on every change
    assert h.long(mavlink.MAV_CMD_PREFLIGHT_STORAGE, 3).result == DENIED
    default_wind = store.get("SIM_WIND_SPD")
    store.set("SIM_WIND_SPD", default_wind + 4.0)
    store.set("MPC_XY_CRUISE", 4.5)
    store.set("SIM_SPEEDUP", 20.0)
    h.flight.armed = True
    assert h.long(mavlink.MAV_CMD_PREFLIGHT_STORAGE, 2).result == DENIED and reset == []
    assert "disarm" in "".join(h.texts()).lower()
    h.flight.armed = False
    assert h.long(mavlink.MAV_CMD_PREFLIGHT_STORAGE, 2).result == OK
    assert sorted(reset[0]) == ["MPC_XY_CRUISE", "SIM_WIND_SPD"]
    assert store.get("SIM_WIND_SPD") == default_wind and store.get("MPC_XY_CRUISE") == ParamStore().get("MPC_XY_CRUISE")
    assert store.get("SIM_SPEEDUP") == 20.0 and store.get("MAV_SYS_ID") == 1.0  # the session's, kept


def test_long_statustext_arrives_in_id_chunks_that_pymavlink_decodes_and_joins():
    text = "Rotors saturated: roll/pitch reduced (yaw 0%, roll/pitch 34%) while climbing at 4 m/s"
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    frames = b"".join(m.pack(mav) for m in statustext(4, text) + statustext(4, text))
    rx = mavlink.MAVLink(None)
    decoded = rx.parse_buffer(frames)
    assert [m.get_type() for m in decoded] == ["STATUSTEXT"] * 4
    first, second = decoded[:2], decoded[2:]
    assert [m.chunk_seq for m in first] == [0, 1] and len({m.id for m in first}) == 1 and first[0].id != 0
    assert second[0].id != first[0].id  # each text has its own id
    assert "".join(m.text for m in first) == text
    assert len(first[0].text) == 50 and first[-1].text == text[50:]


# --------------------------------------------------------------------------- "Rotors saturated" only when real


def _saturation_texts(flight):
    return [e.text for e in flight.events if isinstance(e, StatusText) and e.text.startswith("Rotors saturated")]


def test_a_calm_square_flight_reports_no_rotor_saturation():
    from tests.test_flight import fly_square

    f = fly_square()
    assert not f.fc.armed and f.fc.mission_state.name == "COMPLETE"  # flown, landed, disarmed
    assert _saturation_texts(f) == []


def test_a_payload_beyond_the_rotors_is_still_reported():
    from autopilot.flight import FlightSettings
    from quadcore.model.params import VehicleParams
    from tests.inprocess import make_flight

    p = VehicleParams()
    heavy = p.replace(m=1.3 * 4 * p.k * p.w_max**2 / p.g)  # hover needs 130 % of the rotors' full thrust
    f = make_flight(plant=heavy, settings=dataclasses.replace(default_flight_settings(), vehicle=heavy))  # VEH_MASS set to the loaded mass
    assert f.fc.takeoff(3.0).result == 0 and f.fc.arm().result == 0
    f.run(3)
    texts = _saturation_texts(f)
    assert texts and "thrust" in texts[0]
    assert max(x[2] for x in f.track) < 0.5  # it indeed cannot climb
