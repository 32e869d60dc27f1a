"""Parameters: the table, validation, persistence (StateDir) and the MAVLink parameter protocol."""

from __future__ import annotations

import json
import logging
import math
import struct

import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.mavlink.modes import Profile
from autopilot.mavlink.params_protocol import ParamProtocol, decode_value, encode_value
from autopilot.parameters import INT32, PARAMS, PARAMS_FILE, REAL32, ParamDef, ParamError, ParamStore, default_flight_settings
from autopilot.storage import StateDir
from quadcore.sim_params import SIM_PARAMS
from quadcore.model.params import VehicleParams

GCS = (255, 190)


def wire(msg, src=GCS):
    """``msg`` as it arrives after packing on the wire (float32 fields, header source ids)."""
    mav = mavlink.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
    mav.robust_parsing = True
    return mav.parse_char(msg.pack(mav))


def f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


# --------------------------------------------------------------------------- storage


def test_state_dir_round_trip_is_atomic(tmp_path):
    sd = StateDir(tmp_path / "a" / "b")
    assert (tmp_path / "a" / "b").is_dir()
    assert sd.load_json("x.json", {"d": 1}) == {"d": 1}  # missing file: the default
    assert sd.save_json("x.json", {"v": [1, 2.5, math.nan]})
    back = sd.load_json("x.json", None)
    assert back["v"][:2] == [1, 2.5] and math.isnan(back["v"][2])
    assert sorted(p.name for p in (tmp_path / "a" / "b").iterdir()) == ["x.json"]  # no temporary left behind


def test_state_dir_corrupt_file_is_set_aside(tmp_path, caplog):
    sd = StateDir(tmp_path)
    (tmp_path / "m.json").write_text('{"half": ')
    with caplog.at_level(logging.WARNING, logger="autopilot.storage"):
        assert sd.load_json("m.json", "default") == "default"
    assert "not valid JSON" in caplog.text
    assert not (tmp_path / "m.json").exists()
    assert (tmp_path / "m.json.corrupt").read_text() == '{"half": '
    (tmp_path / "bin.json").write_bytes(b"\xff\xfe\x00")
    assert sd.load_json("bin.json", 7) == 7
    assert (tmp_path / "bin.json.corrupt").exists()


def test_state_dir_rejects_paths_as_names(tmp_path):
    sd = StateDir(tmp_path)
    for bad in ("../x.json", "a/b", "", ".."):
        with pytest.raises(ValueError):
            sd.load_json(bad, None)


# --------------------------------------------------------------------------- the table


def test_table_names_types_and_paper_defaults():
    names = [d.name for d in PARAMS]
    assert len(names) == len(set(names))
    assert all(1 <= len(n) <= 16 and n.isascii() for n in names)
    assert all(d.ptype in (INT32, REAL32) and d.min <= d.default <= d.max for d in PARAMS)
    s = ParamStore(None)
    # Table 2 (Eq. 23)
    assert [s.get(n) for n in ("STB_Z_P", "STB_Z_D", "STB_ROLL_P", "STB_ROLL_D", "STB_YAW_P", "STB_YAW_D")] == [
        1.5, 2.5, 6.0, 1.75, 6.0, 1.75,
    ]  # fmt: skip
    # Table 3 (Eq. 29-30), K_y,P as printed (ERRATA Q1)
    assert [s.get(n) for n in ("TRK_X_P", "TRK_X_D", "TRK_X_DD", "TRK_Y_P", "TRK_Z_P", "TRK_PITCH_P", "TRK_YAW_D")] == [
        1.85, 0.75, 1.0, 8.55, 1.85, 3.0, 0.75,
    ]  # fmt: skip
    t1 = VehicleParams()
    assert (s.get("VEH_MASS"), s.get("VEH_K"), s.get("VEH_B"), s.get("VEH_IZZ"), s.get("VEH_WMAX")) == (
        t1.m, t1.k, t1.b, t1.Izz, t1.w_max,
    )  # fmt: skip
    assert (s.get("MIS_TAKEOFF_ALT"), s.get("RTL_RETURN_ALT"), s.get("MPC_XY_CRUISE"), s.get("NAV_ACC_RAD")) == (
        2.5, 10.0, 3.0, 1.0,
    )  # fmt: skip
    assert s.definition("SYS_AUTOSTART").ptype == INT32 and s.get("SYS_AUTOSTART") == 5001
    assert s.get("COM_RC_IN_MODE") == 4 and s.get("NAV_DLL_ACT") == 0


def test_sim_params_are_reexported_and_flagged():
    s = ParamStore(None)
    for sp in SIM_PARAMS:
        d = s.definition(sp.name)
        assert d.relay_to_sitl and d.group == "SIM"
        assert (d.default, d.min, d.max, d.unit) == (sp.default, sp.min, sp.max, sp.unit)
        assert d.trigger == sp.trigger
        assert d.ptype == (INT32 if sp.integer else REAL32)
    assert not s.definition("MPC_XY_CRUISE").relay_to_sitl
    names = [n for n, _ in s.sim_items()]
    assert "SIM_WIND_SPD" in names and "SIM_SHOVE_TIME" not in names  # triggers are not re-sent


def test_param_def_validation():
    with pytest.raises(ValueError, match="16"):
        ParamDef("SEVENTEEN_CHARS_X", 0.0)
    with pytest.raises(ValueError, match="default"):
        ParamDef("X", 5.0, REAL32, 0.0, 1.0)
    with pytest.raises(ValueError, match="integer"):
        ParamDef("X", 0.5, INT32)


# --------------------------------------------------------------------------- set / get


def test_set_validates_and_rounds():
    s = ParamStore(None)
    with pytest.raises(ParamError, match="unknown parameter 'NOPE'"):
        s.set("NOPE", 1.0)
    with pytest.raises(ParamError, match="finite"):
        s.set("MPC_XY_CRUISE", math.nan)
    with pytest.raises(ParamError, match=r"out of range \[0, 50\] m/s"):
        s.set("SIM_WIND_SPD", 100.0)
    with pytest.raises(ParamError, match="not a number"):
        s.set("SIM_WIND_SPD", "5")
    assert s.get("SIM_WIND_SPD") == 0.0
    assert s.set("NAV_DLL_ACT", 1.6) == 2.0 and s.get("NAV_DLL_ACT") == 2.0
    with pytest.raises(ParamError, match="out of range"):
        s.set("NAV_DLL_ACT", 6.6)  # rounds to 7 > 6
    assert s.set("SIM_WIND_SPD", 7.5) == 7.5
    assert s.index_of("STB_Z_P") == 0 and s.by_index(0)[1] == 1.5
    assert [d.name for d, _ in s.items()] == [d.name for d in PARAMS]


def test_sysid_is_read_only():
    s = ParamStore(None, sysid=7)
    assert s.get("MAV_SYS_ID") == 7
    with pytest.raises(ParamError, match="read-only"):
        s.set("MAV_SYS_ID", 3)
    assert s.get("MAV_SYS_ID") == 7


def test_float32_round_trip_keeps_exact_values():
    s = ParamStore(None)
    # A ground station writes back the float32 it read: the value stays exactly Table 1's.
    assert s.set("VEH_K", f32(2.980e-6)) == 2.980e-6
    # The float32 of the bound (slightly above 1e-3) is accepted and clamped to the bound.
    assert f32(1e-3) > 1e-3
    assert s.set("VEH_K", f32(1e-3)) == 1e-3
    with pytest.raises(ParamError):
        s.set("VEH_K", 1.1e-3)


def test_flight_settings_follow_parameters():
    s = ParamStore(None)
    fs = s.flight_settings()
    assert fs.vehicle == VehicleParams()
    g = fs.gains
    assert (g.K_x_P, g.K_y_D, g.K_z_P, g.K_phi_P, g.K_theta_D, g.K_psi_P) == (1.85, 2.0, 2.0, 36.0, 12.0, 9.0)
    assert g.K_I == (0.5, 0.5, 0.5) and g.integral_limit == 10.0 and g.feedforward
    assert (g.K_att_I, g.att_integral_limit) == (20.0, 2.0)
    assert g.tilt_max == pytest.approx(math.radians(35.0))
    assert (fs.cruise_speed, fs.max_speed, fs.takeoff_alt, fs.rtl_alt, fs.disarm_land_delay) == (3.0, 6.0, 2.5, 10.0, 2.0)
    s.set("VEH_MASS", 0.6)
    s.set("MC_TILT_MAX", 20.0)
    s.set("COM_DISARM_LAND", -1.0)
    s.set("MPC_XY_CRUISE", 12.0)  # above MPC_XY_VEL_MAX: capped
    fs = s.flight_settings()
    assert fs.vehicle.m == 0.6 and fs.vehicle.k == VehicleParams().k
    assert fs.gains.tilt_max == pytest.approx(math.radians(20.0))
    assert fs.disarm_land_delay == math.inf and fs.cruise_speed == 6.0
    assert s.paper_tracking_gains().K_y_P == 8.55 and s.stabilization_gains().K_phi_D == 1.75


# --------------------------------------------------------------------------- persistence


def test_persistence_saves_only_changed_values(tmp_path):
    sd = StateDir(tmp_path)
    s = ParamStore(sd)
    s.set("MIS_TAKEOFF_ALT", 5.0)
    s.set("SIM_WIND_SPD", 3.0)
    s.set("SIM_SHOVE_TIME", 500.0)  # a trigger: never persisted
    s.set("SIM_SPEEDUP", 10.0, persist=False)  # a command-line override
    doc = json.loads((tmp_path / PARAMS_FILE).read_text())
    assert doc["values"] == {"MIS_TAKEOFF_ALT": 5.0, "SIM_WIND_SPD": 3.0}
    s2 = ParamStore(StateDir(tmp_path))
    assert s2.get("MIS_TAKEOFF_ALT") == 5.0 and s2.get("SIM_WIND_SPD") == 3.0
    assert s2.get("SIM_SHOVE_TIME") == 0.0 and s2.get("SIM_SPEEDUP") == 1.0
    s2.set("MIS_TAKEOFF_ALT", 2.5)  # back to the default: dropped from the file
    assert json.loads((tmp_path / PARAMS_FILE).read_text())["values"] == {"SIM_WIND_SPD": 3.0}


def test_persisted_bad_values_are_ignored_with_a_warning(tmp_path, caplog):
    (tmp_path / PARAMS_FILE).write_text(
        json.dumps({"version": 1, "values": {"RTL_RETURN_ALT": 20, "GONE_PARAM": 1, "SIM_WIND_SPD": 99.0,
                                             "MAV_SYS_ID": 9, "NAV_ACC_RAD": "x"}})  # fmt: skip
    )
    with caplog.at_level(logging.WARNING, logger="autopilot.parameters"):
        s = ParamStore(StateDir(tmp_path), sysid=2)
    assert s.get("RTL_RETURN_ALT") == 20.0
    assert s.get("SIM_WIND_SPD") == 0.0 and s.get("MAV_SYS_ID") == 2 and s.get("NAV_ACC_RAD") == 1.0
    for word in ("GONE_PARAM", "SIM_WIND_SPD", "MAV_SYS_ID", "NAV_ACC_RAD"):
        assert word in caplog.text


def test_corrupt_params_file_gives_defaults(tmp_path):
    (tmp_path / PARAMS_FILE).write_text("not json")
    s = ParamStore(StateDir(tmp_path))
    assert s.get("MIS_TAKEOFF_ALT") == 2.5
    assert (tmp_path / (PARAMS_FILE + ".corrupt")).exists()


# --------------------------------------------------------------------------- the protocol


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


class Harness:
    """A ParamProtocol with recording send/broadcast; outgoing messages are packed and parsed back."""

    def __init__(self, store=None, profile=Profile.PX4, sysid=1):
        self.sent: list[tuple] = []
        self.bcast: list = []
        self.changes: list[tuple[str, float]] = []
        self.clock = Clock()
        self.store = store or ParamStore(None, sysid=sysid)
        self.proto = ParamProtocol(
            self.store,
            lambda m, link: self.sent.append((wire(m, (sysid, 1)), link)),
            lambda m: self.bcast.append(wire(m, (sysid, 1))),
            sysid=sysid,
            profile=profile,
            on_change=lambda n, v: self.changes.append((n, v)),
            clock=self.clock,
        )

    def values(self, name):
        return [m for m in self.bcast if m.get_type() == "PARAM_VALUE" and m.param_id == name]

    def texts(self):
        """STATUSTEXTs with MAVLink 2 chunks joined."""
        out: list[str] = []
        chunked: dict[int, str] = {}
        for m in self.bcast:
            if m.get_type() != "STATUSTEXT":
                continue
            if m.id == 0:
                out.append(m.text)
            else:
                chunked[m.id] = chunked.get(m.id, "") + m.text
        return out + list(chunked.values())


def test_request_list_is_paced_and_complete():
    h = Harness()
    n = h.store.count
    assert h.proto.handle(wire(mavlink.MAVLink_param_request_list_message(1, 0)), "gcs")
    assert h.sent == []  # nothing in the handler itself
    h.proto.tick()
    assert len(h.sent) == 20
    h.proto.tick()  # same wall-clock instant: paced
    assert len(h.sent) == 20
    while h.proto.streaming:
        h.clock.t += 0.02
        h.proto.tick()
    msgs = [m for m, link in h.sent]
    assert len(msgs) == n and {link for _, link in h.sent} == {"gcs"}
    assert [m.param_index for m in msgs] == list(range(n))
    assert all(m.param_count == n for m in msgs)
    assert [m.param_id for m in msgs] == [d.name for d in PARAMS]
    assert msgs[0].param_id == "STB_Z_P" and msgs[0].param_value == pytest.approx(1.5)
    assert msgs[0].param_type == mavlink.MAV_PARAM_TYPE_REAL32


def test_request_list_two_links_round_robin_and_other_targets_ignored():
    h = Harness()
    h.proto.handle(wire(mavlink.MAVLink_param_request_list_message(1, 1)), "a")
    h.proto.handle(wire(mavlink.MAVLink_param_request_list_message(0, 0)), "b")
    h.proto.handle(wire(mavlink.MAVLink_param_request_list_message(2, 1)), "c")  # another vehicle
    h.proto.handle(wire(mavlink.MAVLink_param_request_list_message(1, 5)), "d")  # another component
    h.proto.tick()
    links = [link for _, link in h.sent]
    assert links[:4] == ["a", "b", "a", "b"]
    while h.proto.streaming:
        h.clock.t += 1.0
        h.proto.tick()
    all_links = [link for _, link in h.sent]
    assert all_links.count("a") == h.store.count and all_links.count("b") == h.store.count
    assert set(all_links) == {"a", "b"}


def test_request_read_by_name_and_index():
    h = Harness()
    h.proto.handle(wire(mavlink.MAVLink_param_request_read_message(1, 1, b"RTL_RETURN_ALT", -1)), "g")
    i = h.store.index_of("MC_XY_P")
    h.proto.handle(wire(mavlink.MAVLink_param_request_read_message(1, 1, b"ignored", i)), "g")
    h.proto.handle(wire(mavlink.MAVLink_param_request_read_message(1, 1, b"NO_SUCH", -1)), "g")
    h.proto.handle(wire(mavlink.MAVLink_param_request_read_message(1, 1, b"", h.store.count)), "g")
    assert [(m.param_id, round(m.param_value, 3), m.param_index) for m, _ in h.sent] == [
        ("RTL_RETURN_ALT", 10.0, h.store.index_of("RTL_RETURN_ALT")),
        ("MC_XY_P", 1.85, i),
    ]


def test_int32_is_bytewise_under_px4_and_plain_under_generic():
    d = ParamStore(None).definition("SYS_AUTOSTART")
    raw = encode_value(d, 5001, Profile.PX4)
    assert struct.unpack("<i", struct.pack("<f", raw))[0] == 5001
    assert raw != 5001.0 and raw < 1e-40  # a denormal, not the number
    assert encode_value(d, 5001, Profile.GENERIC) == 5001.0
    assert decode_value(raw, mavlink.MAV_PARAM_TYPE_INT32, Profile.PX4) == 5001.0
    assert decode_value(3.0, mavlink.MAV_PARAM_TYPE_REAL32, Profile.PX4) == 3.0
    assert decode_value(3.0, mavlink.MAV_PARAM_TYPE_INT32, Profile.GENERIC) == 3.0
    # Through the wire, both ways
    for profile, expect in ((Profile.PX4, 5001), (Profile.GENERIC, 5001.0)):
        h = Harness(profile=profile)
        h.proto.handle(wire(mavlink.MAVLink_param_request_read_message(1, 1, b"SYS_AUTOSTART", -1)), "g")
        (m, _), = h.sent
        assert m.param_type == mavlink.MAV_PARAM_TYPE_INT32
        got = struct.unpack("<i", struct.pack("<f", m.param_value))[0] if profile is Profile.PX4 else m.param_value
        assert got == expect


def test_param_set_applies_broadcasts_and_persists(tmp_path):
    store = ParamStore(StateDir(tmp_path))
    h = Harness(store)
    h.proto.handle(wire(mavlink.MAVLink_param_set_message(1, 1, b"MIS_TAKEOFF_ALT", 7.25, 9)), "g")
    (v,) = h.values("MIS_TAKEOFF_ALT")
    assert v.param_value == 7.25 and v.param_index == store.index_of("MIS_TAKEOFF_ALT")
    assert h.changes == [("MIS_TAKEOFF_ALT", 7.25)]
    assert ParamStore(StateDir(tmp_path)).get("MIS_TAKEOFF_ALT") == 7.25
    # INT32, bytewise as QGC/MAVSDK send it to a PX4
    raw = struct.unpack("<f", struct.pack("<i", 1))[0]
    h.proto.handle(wire(mavlink.MAVLink_param_set_message(1, 0, b"NAV_RCL_ACT", raw, 6)), "g")
    assert store.get("NAV_RCL_ACT") == 1.0
    (v,) = h.values("NAV_RCL_ACT")
    assert struct.unpack("<i", struct.pack("<f", v.param_value))[0] == 1
    # MAVProxy without a cached type sends REAL32: the face value
    h.proto.handle(wire(mavlink.MAVLink_param_set_message(1, 0, b"NAV_RCL_ACT", 3.0, 9)), "g")
    assert store.get("NAV_RCL_ACT") == 3.0


def test_param_set_refused_answers_with_the_old_value():
    h = Harness()
    h.proto.handle(wire(mavlink.MAVLink_param_set_message(1, 1, b"SIM_WIND_SPD", 5.0, 9)), "g")
    h.proto.handle(wire(mavlink.MAVLink_param_set_message(1, 1, b"SIM_WIND_SPD", 80.0, 9)), "g")
    h.proto.handle(wire(mavlink.MAVLink_param_set_message(1, 1, b"SIM_WIND_SPD", math.nan, 9)), "g")
    assert [v.param_value for v in h.values("SIM_WIND_SPD")] == [5.0, 5.0, 5.0]
    assert h.changes == [("SIM_WIND_SPD", 5.0)]
    assert h.proto.refused == 2
    assert any("out of range [0, 50] m/s" in t for t in h.texts())
    h.proto.handle(wire(mavlink.MAVLink_param_set_message(1, 1, b"MAV_SYS_ID", 9.0, 9)), "g")
    (v,) = h.values("MAV_SYS_ID")
    assert struct.unpack("<i", struct.pack("<f", v.param_value))[0] == 1
    # An unknown name gets no PARAM_VALUE, only a STATUSTEXT
    n = len(h.bcast)
    h.proto.handle(wire(mavlink.MAVLink_param_set_message(1, 1, b"BOGUS", 1.0, 9)), "g")
    assert [m.get_type() for m in h.bcast[n:]] == ["STATUSTEXT"] and "BOGUS" in h.bcast[-1].text
    # Not for us: nothing at all
    n = len(h.bcast)
    h.proto.handle(wire(mavlink.MAVLink_param_set_message(3, 1, b"SIM_WIND_SPD", 1.0, 9)), "g")
    assert len(h.bcast) == n and h.store.get("SIM_WIND_SPD") == 5.0


def test_trigger_set_calls_on_change_every_time():
    h = Harness()
    for _ in range(2):
        h.proto.handle(wire(mavlink.MAVLink_param_set_message(1, 1, b"SIM_SHOVE_TIME", 300.0, 9)), "g")
    assert h.changes == [("SIM_SHOVE_TIME", 300.0)] * 2
    h.store.set("SIM_SHOVE_TIME", 0.0)  # the SITL reset it; the application tells the ground stations
    h.proto.notify("SIM_SHOVE_TIME")
    assert [v.param_value for v in h.values("SIM_SHOVE_TIME")] == [300.0, 300.0, 0.0]


def test_default_flight_settings_come_from_the_parameter_table():
    """One source of defaults: the settings a FlightController gets by default are the table's values."""
    from autopilot.flight import FlightController

    table = {d.name: d.default for d in PARAMS}
    s = FlightController().settings
    assert s == default_flight_settings()
    assert s.cruise_speed == table["MPC_XY_CRUISE"] and s.takeoff_alt == table["MIS_TAKEOFF_ALT"]
    assert s.gains.K_x_P == table["MC_XY_P"] and s.gains.K_att_I == table["MC_ATT_I"]
    assert s.vehicle.m == table["VEH_MASS"]
    store = ParamStore(None)
    store.set("MPC_XY_CRUISE", 4.5, persist=False)
    assert store.flight_settings().cruise_speed == 4.5 != default_flight_settings().cruise_speed
