"""Tests of autopilot.mission: items, validation, target positions, QGC WPL files, shipped missions."""

from __future__ import annotations

import json
import math
import struct
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavwp
from pymavlink.dialects.v20 import common as mavlink
from scipy.integrate import quad

from autopilot.mission import (
    INT32_MAX,
    Mission,
    MissionItem,
    check_mission,
    format_wpl,
    item_from_message,
    item_position_ned,
    load_wpl,
    mission_from_json,
    mission_to_json,
    parse_wpl,
    save_wpl,
    to_float_message,
    to_int_message,
    validate_item,
    validate_mission,
)
from quadcore.frames import DEFAULT_HOME, GeoOrigin

HOME = DEFAULT_HOME
MISSIONS = Path(__file__).resolve().parents[1] / "missions"
M = mavlink


def degE7(v: float) -> int:
    return round(v * 1e7)


def geo_item(seq=0, command=16, frame=3, n=0.0, e=0.0, z=5.0, p=(0.0, 1.0, 0.0, 0.0), home=HOME) -> MissionItem:
    lat, lon, _ = home.to_geodetic((n, e, 0.0))
    return MissionItem(seq, frame, command, int(seq == 0), 1, *p, degE7(lat), degE7(lon), z)


# --- items and messages ----------------------------------------------------------------------


def test_item_fields_are_float32_and_checked():
    it = MissionItem(0, 3, 16, 1, 1, 0.1, 1.0, 0.0, math.nan, 1, 2, 5.3)
    assert it.param1 == float(np.float32(0.1)) and it.param1 != 0.1
    assert math.isnan(it.param4)
    with pytest.raises(ValueError, match="x"):
        MissionItem(0, 3, 16, 1, 1, 0, 0, 0, 0, 2**31, 0, 0)
    with pytest.raises(ValueError, match="seq"):
        MissionItem(-1, 3, 16, 1, 1, 0, 0, 0, 0, 0, 0, 0)
    with pytest.raises(ValueError, match="float32"):
        MissionItem(0, 3, 16, 1, 1, 1e39, 0, 0, 0, 0, 0, 0)
    with pytest.raises(ValueError, match="integer"):
        MissionItem(0, 3.0, 16, 1, 1, 0, 0, 0, 0, 0, 0, 0)


def test_int_message_is_taken_as_is_and_round_trips():
    msg = M.MAVLink_mission_item_int_message(1, 1, 4, 3, 16, 0, 1, 0.5, 2.0, 0.0, 90.0, -353632610, 1491652300, 12.5)
    it = item_from_message(msg)
    assert (it.seq, it.frame, it.command, it.x, it.y, it.z, it.param4) == (4, 3, 16, -353632610, 1491652300, 12.5, 90.0)
    back = to_int_message(it, 255, 190)
    fields = (back.target_system, back.target_component, back.x, back.y, back.param1)
    assert fields == (255, 190, -353632610, 1491652300, 0.5)
    assert item_from_message(back) == it


@pytest.mark.parametrize("frame", [0, 3, 5, 6])
def test_float_message_global_frames_scaled_by_1e7(frame):
    msg = M.MAVLink_mission_item_message(1, 1, 0, frame, 16, 1, 1, 0, 0, 0, 0, -35.363261, 149.16523, 7.0)
    it = item_from_message(msg)
    assert (it.x, it.y) == (-353632610, 1491652300)
    f = to_float_message(it, 255, 190)
    assert f.x == pytest.approx(-35.363261, abs=1e-12) and f.y == pytest.approx(149.16523, abs=1e-12)


def test_float_message_local_frame_scaled_by_1e4_and_nan_means_unset():
    msg = M.MAVLink_mission_item_message(1, 1, 0, 1, 16, 1, 1, 0, 0, 0, 0, 12.3456, -7.25, -3.0)
    it = item_from_message(msg)
    assert (it.x, it.y, it.z) == (123456, -72500, -3.0)
    assert to_float_message(it, 0, 0).x == pytest.approx(12.3456)
    nan = M.MAVLink_mission_item_message(1, 1, 0, 3, 22, 1, 1, 0, 0, 0, 0, math.nan, math.nan, 5.0)
    it = item_from_message(nan)
    assert (it.x, it.y) == (INT32_MAX, INT32_MAX)
    assert math.isnan(to_float_message(it, 0, 0).x)
    # A float coordinate that does not fit int32 is kept as an always-invalid value, never a crash.
    huge = M.MAVLink_mission_item_message(1, 1, 0, 3, 16, 1, 1, 0, 0, 0, 0, 1000.0, 0.0, 5.0)
    assert validate_item(item_from_message(huge)) == M.MAV_MISSION_INVALID_PARAM5_X


# --- validation ------------------------------------------------------------------------------

BASE = geo_item(0, 16, 3, 5.0, 5.0, 5.0)


@pytest.mark.parametrize(
    "changes, code",
    [
        (dict(frame=10), M.MAV_MISSION_UNSUPPORTED_FRAME),  # terrain
        (dict(frame=11), M.MAV_MISSION_UNSUPPORTED_FRAME),
        (dict(frame=8), M.MAV_MISSION_UNSUPPORTED_FRAME),  # body NED
        (dict(frame=4), M.MAV_MISSION_UNSUPPORTED_FRAME),  # local ENU
        (dict(frame=2), M.MAV_MISSION_UNSUPPORTED_FRAME),  # MISSION frame has no position
        (dict(command=31000), M.MAV_MISSION_UNSUPPORTED),
        (dict(command=84), M.MAV_MISSION_UNSUPPORTED),  # VTOL takeoff
        (dict(x=INT32_MAX), M.MAV_MISSION_INVALID_PARAM5_X),  # NaN latitude
        (dict(x=degE7(90.001)), M.MAV_MISSION_INVALID_PARAM5_X),
        (dict(y=degE7(-180.5)), M.MAV_MISSION_INVALID_PARAM6_Y),
        (dict(y=INT32_MAX), M.MAV_MISSION_INVALID_PARAM6_Y),
        (dict(z=math.nan), M.MAV_MISSION_INVALID_PARAM7),
        (dict(z=math.inf), M.MAV_MISSION_INVALID_PARAM7),
        (dict(param1=-1.0), M.MAV_MISSION_INVALID_PARAM1),  # negative hold
        (dict(param2=-0.5), M.MAV_MISSION_INVALID_PARAM2),  # negative acceptance radius
        (dict(param3=math.inf), M.MAV_MISSION_INVALID_PARAM3),
        (dict(param1=math.nan, param2=math.nan, param4=math.nan), M.MAV_MISSION_ACCEPTED),  # NaN = defaults
        (dict(frame=6), M.MAV_MISSION_ACCEPTED),
        (dict(frame=0, z=590.0), M.MAV_MISSION_ACCEPTED),
        (dict(frame=5, z=590.0), M.MAV_MISSION_ACCEPTED),
        (dict(frame=1, x=10000, y=-20000, z=-3.0), M.MAV_MISSION_ACCEPTED),
    ],
)
def test_waypoint_validation(changes, code):
    assert validate_item(BASE.replace(**changes)) == code


@pytest.mark.parametrize(
    "item, code",
    [
        # QGC pre-fills NAV_TAKEOFF param1 (pitch) = 15: ignored (qgroundcontrol#9443)
        (geo_item(0, 22, 3, 0, 0, 5.0, (15.0, 0, 0, math.nan)), M.MAV_MISSION_ACCEPTED),
        # NaN = here
        (MissionItem(0, 6, 22, 1, 1, 0, 0, 0, math.nan, INT32_MAX, INT32_MAX, 5.0), M.MAV_MISSION_ACCEPTED),
        (MissionItem(0, 6, 22, 1, 1, 0, 0, 0, 0, 0, 0, 5.0), M.MAV_MISSION_ACCEPTED),  # 0/0 = here
        (MissionItem(0, 6, 22, 1, 1, 0, 0, 0, 0, 0, 0, 0.0), M.MAV_MISSION_INVALID_PARAM7),  # not above home
        (MissionItem(0, 6, 22, 1, 1, 0, 0, 0, 0, 0, 0, math.nan), M.MAV_MISSION_INVALID_PARAM7),
        (MissionItem(0, 6, 22, 1, 1, 0, 0, 0, 0, INT32_MAX, 5, 5.0), M.MAV_MISSION_INVALID_PARAM5_X),  # half "here"
        (MissionItem(0, 6, 21, 1, 1, 0, 0, 0, 0, INT32_MAX, INT32_MAX, math.nan), M.MAV_MISSION_ACCEPTED),  # LAND here
        (MissionItem(0, 6, 16, 1, 1, 0, 0, 0, 0, 0, 0, 5.0), M.MAV_MISSION_ACCEPTED),  # a WP at 0,0 is a place
        (MissionItem(0, 6, 16, 1, 1, 0, 0, 0, 0, INT32_MAX, INT32_MAX, 5.0), M.MAV_MISSION_INVALID_PARAM5_X),
        (geo_item(0, 19, 3, 1, 1, 5, (-2.0, 0, 0, 0)), M.MAV_MISSION_INVALID_PARAM1),  # negative loiter time
        (geo_item(0, 19, 3, 1, 1, 5, (math.nan, 0, 0, 0)), M.MAV_MISSION_INVALID_PARAM1),
        (geo_item(0, 17, 3, 1, 1, 5, (0, 0, 0, 0)), M.MAV_MISSION_ACCEPTED),
        # MAVSDK's RTL
        (MissionItem(0, 2, 20, 1, 1, math.nan, math.nan, math.nan, math.nan, 0, 0, math.nan), M.MAV_MISSION_ACCEPTED),
        (MissionItem(0, 2, 178, 1, 1, 1, 5.0, -1, 0, 0, 0, 0), M.MAV_MISSION_ACCEPTED),
        (MissionItem(0, 2, 178, 1, 1, 1, -2.0, -1, 0, 0, 0, 0), M.MAV_MISSION_ACCEPTED),
        (MissionItem(0, 2, 178, 1, 1, 7, 5.0, -1, 0, 0, 0, 0), M.MAV_MISSION_INVALID_PARAM1),
        (MissionItem(0, 2, 178, 1, 1, 1, -3.0, -1, 0, 0, 0, 0), M.MAV_MISSION_INVALID_PARAM2),
        (MissionItem(3, 2, 177, 0, 1, 3, 1, 0, 0, 0, 0, 0), M.MAV_MISSION_INVALID_PARAM1),  # jump to itself
        (MissionItem(3, 2, 177, 0, 1, 1.5, 1, 0, 0, 0, 0, 0), M.MAV_MISSION_INVALID_PARAM1),
        (MissionItem(3, 2, 177, 0, 1, 1, -2, 0, 0, 0, 0, 0), M.MAV_MISSION_INVALID_PARAM2),
        (MissionItem(3, 2, 177, 0, 1, 1, -1, 0, 0, 0, 0, 0), M.MAV_MISSION_ACCEPTED),
    ],
)
def test_command_validation(item, code):
    assert validate_item(item) == code


def test_mission_checks_jump_targets_and_numbering():
    jump = MissionItem(2, 2, 177, 0, 1, 1, 1, 0, 0, 0, 0, 0)
    items = [geo_item(0, 22, 3, 0, 0, 5), geo_item(1, 16, 3, 10, 0, 5), jump]
    assert validate_mission(items) == M.MAV_MISSION_ACCEPTED
    bad = items[:2] + [items[2].replace(param1=3.0)]
    assert check_mission(bad) == (M.MAV_MISSION_INVALID_PARAM1, 2, "DO_JUMP to 3, mission has 3 items")
    assert check_mission([items[1]])[0] == M.MAV_MISSION_INVALID_SEQUENCE


# --- positions -------------------------------------------------------------------------------


@pytest.mark.parametrize("frame, z, down", [(3, 5.0, -5.0), (6, 5.0, -5.0), (0, 589.0, -5.0), (5, 579.0, 5.0)])
def test_global_positions_about_home(frame, z, down):
    # 20 m north, 10 m east of home; degE7 quantises to 1.1 cm in latitude, 0.9 cm in longitude.
    it = geo_item(1, 16, frame, 20.0, 10.0, z)
    ned = item_position_ned(it, HOME)
    np.testing.assert_allclose(ned, [20.0, 10.0, down], atol=0.01)


def test_relative_altitude_follows_another_home():
    home = GeoOrigin(47.397742, 8.545594, 488.0)  # PX4's default home
    it = geo_item(1, 16, 3, -30.0, 15.0, 12.0, home=home)
    np.testing.assert_allclose(item_position_ned(it, home), [-30.0, 15.0, -12.0], atol=0.01)


def test_local_frame_is_ned_metres_and_special_cases():
    it = MissionItem(1, 1, 16, 0, 1, 0, 1, 0, 0, 125000, -32500, -4.0)
    np.testing.assert_array_equal(item_position_ned(it, HOME), [12.5, -3.25, -4.0])
    takeoff_here = MissionItem(0, 3, 22, 1, 1, 15, 0, 0, 0, 0, 0, 5.0)
    ned = item_position_ned(takeoff_here, HOME)
    assert math.isnan(ned[0]) and math.isnan(ned[1]) and ned[2] == -5.0
    land_no_alt = geo_item(2, 21, 6, 3.0, 4.0, math.nan)
    ned = item_position_ned(land_no_alt, HOME)
    np.testing.assert_allclose(ned[:2], [3.0, 4.0], atol=0.01)
    assert math.isnan(ned[2])
    assert item_position_ned(MissionItem(3, 2, 20, 0, 1, 0, 0, 0, 0, 0, 0, 0), HOME) is None
    assert item_position_ned(MissionItem(3, 2, 178, 0, 1, 1, 3, -1, 0, 0, 0, 0), HOME) is None


# --- identity and persistence ----------------------------------------------------------------


def test_opaque_id_is_a_nonzero_crc_of_the_items():
    a = Mission((geo_item(0, 22, 3, 0, 0, 5), geo_item(1, 16, 3, 10, 0, 5)))
    same = Mission(tuple(it.replace() for it in a.items))
    changed = Mission((a.items[0], a.items[1].replace(param2=1.5)))
    assert a.opaque_id == same.opaque_id != 0
    assert changed.opaque_id != a.opaque_id
    assert Mission().opaque_id != 0
    odd_nan = struct.unpack("<f", b"\x01\x00\xc0\xff")[0]  # a NaN with a payload and the sign bit
    odd = Mission((a.items[0].replace(param4=odd_nan),))
    assert odd.opaque_id == Mission((a.items[0].replace(param4=math.nan),)).opaque_id


def test_json_round_trip_keeps_nan_and_rejects_garbage():
    takeoff_here = MissionItem(0, 6, 22, 1, 1, 0, 0, 0, math.nan, INT32_MAX, INT32_MAX, 5.0)
    m = Mission((takeoff_here, geo_item(1, 16, 3, 10, 0, 5)))
    obj = mission_to_json(m)
    text = json.dumps(obj, allow_nan=False)  # strict JSON: NaN is stored as null
    back = mission_from_json(json.loads(text))
    assert back.opaque_id == m.opaque_id and math.isnan(back.items[0].param4)
    with pytest.raises(ValueError):
        mission_from_json({"format": "quadsim-mission", "version": 1, "fields": obj["fields"], "items": [[1, 2]]})
    with pytest.raises(ValueError):
        mission_from_json([1, 2, 3])


# --- QGC WPL 110 -----------------------------------------------------------------------------


def test_wpl_round_trip(tmp_path):
    m = Mission((
        MissionItem(0, 3, 22, 1, 1, 15, 0, 0, math.nan, INT32_MAX, INT32_MAX, 5.0),
        geo_item(1, 16, 3, 20.0, -7.0, 5.5, (0.3, 1.0, 0.0, 90.0)),
        MissionItem(2, 1, 16, 0, 1, 0, 0.7, 0, 0, 123456, -65432, -2.25),
        MissionItem(3, 2, 178, 0, 1, 1, 3.3, -1, 0, 0, 0, 0),
        MissionItem(4, 2, 177, 0, 1, 1, 2, 0, 0, 0, 0, 0),
        geo_item(5, 21, 6, 0, 0, 0.0),
    ))
    path = tmp_path / "m.txt"
    save_wpl(m, path)
    text = path.read_text()
    assert text.splitlines()[0] == "QGC WPL 110"
    assert text.splitlines()[3].split("\t")[8:11] == ["12.3456", "-6.5432", "-2.25"]
    back = load_wpl(path)
    assert back.items == m.items and back.opaque_id == m.opaque_id
    assert format_wpl(back) == text
    # truncating readers (MAVProxy) get the same degE7 integers as rounding ones
    lat = float(text.splitlines()[2].split("\t")[8])
    assert int(lat * 1e7) == round(lat * 1e7) == m.items[1].x


def test_wpl_errors_name_file_and_line(tmp_path):
    good = "0\t1\t3\t16\t0\t1\t0\t0\t-35.3632610\t149.1652300\t5\t1"
    second = good.replace("0\t1", "1\t0", 1)
    cases = [
        ("QGC WPL 100\n" + good, 1, "expected the header 'QGC WPL 110'"),
        ("QGC WPL 110\n# comment\n\n" + good + "\n1\t0\t3\t16\t0\t1\t0\t0\t1\t2\n", 5, "expected 12 values, got 10"),
        ("QGC WPL 110\n" + good.replace("0\t1\t3", "x\t1\t3", 1), 2, "seq must be an integer"),
        ("QGC WPL 110\n" + good.replace("-35.3632610", "north"), 2, "x / latitude must be a number"),
        ("QGC WPL 110\n" + good + "\n" + good.replace("0\t1", "2\t0", 1), 3, "seq 2, expected 1"),
        ("QGC WPL 110\n" + good + "\n" + second.replace("-35.3632610", "95.0"), 3,
         "item 1: MAV_MISSION_INVALID_PARAM5_X"),
        ("QGC WPL 110\n" + good.replace("\t16\t", "\t31000\t"), 2, "item 0: MAV_MISSION_UNSUPPORTED"),
        ("", 1, "expected the header"),
    ]
    for i, (text, line, fragment) in enumerate(cases):
        path = tmp_path / f"bad{i}.txt"
        path.write_text(text)
        with pytest.raises(ValueError) as exc:
            load_wpl(path)
        assert str(exc.value).startswith(f"{path}:{line}: "), str(exc.value)
        assert fragment in str(exc.value)
    # Without validation an invalid item loads (a ground-station tool may want to inspect it).
    assert parse_wpl(cases[6][0], validate=False).items[0].command == 31000


def test_mission_planner_home_row_rewritten_like_mavwp():
    m = parse_wpl("QGC WPL 110\n0\t1\t0\t0\t0\t0\t0\t0\t-35.3632610\t149.1652300\t584\t1\n")
    assert m.items[0].command == 16


# --- the shipped missions --------------------------------------------------------------------

FILES = ["square.txt", "fig14_checkpoints.txt", "section52_path.txt", "survey.txt"]


def _ned(mission: Mission) -> list:
    return [item_position_ned(it, HOME) for it in mission.items]


@pytest.mark.parametrize("name", FILES)
def test_shipped_file_agrees_with_pymavlink_and_validates(name):
    path = MISSIONS / name
    ours = load_wpl(path)
    loader = mavwp.MAVWPLoader()
    assert loader.load(str(path)) == len(ours) > 2
    theirs = [item_from_message(loader.wp(i)) for i in range(loader.count())]
    assert tuple(theirs) == ours.items
    # MAVProxy uploads int(lat * 1e7) (truncating, MAVProxy/modules/lib/mission_item_protocol.py): same integers.
    for w, it in zip(loader.wpoints, ours.items):
        if it.frame == 3:
            assert (int(w.x * 1.0e7), int(w.y * 1.0e7)) == (it.x, it.y)
    assert validate_mission(ours) == M.MAV_MISSION_ACCEPTED
    assert [it.current for it in ours.items] == [1] + [0] * (len(ours) - 1)  # exactly one current, like QGC/MAVSDK
    first, last = ours.items[0], ours.items[-1]
    assert first.command == 22 and first.frame == 3  # no home row: seq 0 is the take-off
    assert last.command in (21, 20)
    np.testing.assert_allclose(_ned(ours)[0][:2], [0.0, 0.0], atol=0.01)  # takes off at the default home
    assert all(it.frame in (2, 3) for it in ours.items)


def test_square_mission_geometry():
    m = load_wpl(MISSIONS / "square.txt")
    assert [it.command for it in m.items] == [22, 16, 16, 16, 16, 21]
    assert m.items[0].z == 5.0
    corners = np.array(_ned(m)[1:5])
    np.testing.assert_allclose(corners, [[20, 0, -5], [20, 20, -5], [0, 20, -5], [0, 0, -5]], atol=0.012)
    assert all((it.param1, it.param2) == (1.0, 1.0) for it in m.items[1:5])
    np.testing.assert_allclose(_ned(m)[5], [0, 0, 0], atol=0.012)


def test_fig14_checkpoints_zigzag_north():
    m = load_wpl(MISSIONS / "fig14_checkpoints.txt")
    wps = np.array([p for it, p in zip(m.items, _ned(m)) if it.command == 16])
    assert 5 <= len(wps) <= 6
    assert np.all(np.diff(wps[:, 0]) > 1.0) and wps[-1, 0] == pytest.approx(10.0, abs=0.02)
    east = wps[:-1, 1]
    assert np.all(np.sign(east[:-1]) == -np.sign(east[1:])) and np.all(np.abs(east) > 1.0)  # alternating sides
    assert m.items[-1].command == 21


def test_section52_path_is_the_fig10_displacement():
    # Eq. 28 with ERRATA E9 (middle piece -a sin(pi (t - b) / (2b))), a = 1, b = 0.5, c = 2:
    # the cruise speed is V = integral_0^{4b} (4b - t)^2 / 2 f(t) dt = a b^3 (3/pi + 12/pi^3) = 0.16774 m/s,
    # the accelerating and decelerating parts cover 2 b V each and the cruise c V:
    # displacement = 4 b V + c V = 0.67097 m along +x (north).
    a, b, c = 1.0, 0.5, 2.0

    def f(t):
        if t <= b:
            return a * math.sin(math.pi * t / b)
        if t <= 3 * b:
            return -a * math.sin(math.pi * (t - b) / (2 * b))
        return a * math.sin(math.pi * (t - 3 * b) / b)

    V = quad(lambda t: (4 * b - t) ** 2 / 2 * f(t), 0, 4 * b, points=[b, 3 * b], epsabs=1e-13)[0]
    displacement = 4 * b * V + c * V
    assert displacement == pytest.approx(0.670974, abs=1e-6)
    try:
        from autopilot.trajectory.jounce import JounceProfile
    except ImportError:
        pass
    else:
        assert JounceProfile(a, b, c).distance == pytest.approx(displacement, rel=1e-9)
    m = load_wpl(MISSIONS / "section52_path.txt")
    assert [it.command for it in m.items] == [22, 16, 21] and m.items[0].z == 2.0
    leg = _ned(m)[1]
    np.testing.assert_allclose(leg, [displacement, 0.0, -2.0], atol=0.006)  # degE7 = 1.1 cm in latitude


def test_survey_lawnmower():
    m = load_wpl(MISSIONS / "survey.txt")
    commands = [it.command for it in m.items]
    for cmd in (178, 19, 177):
        assert commands.count(cmd) == 1
    assert commands[-1] == 20
    wps = np.array([p for it, p in zip(m.items, _ned(m)) if it.command == 16])
    assert np.ptp(wps[:, 0]) == pytest.approx(40.0, abs=0.02) and np.ptp(wps[:, 1]) == pytest.approx(30.0, abs=0.02)
    # legs alternate north / south along parallel tracks
    legs = np.diff(wps[:, 0])
    assert np.count_nonzero(np.abs(legs) > 39) == 4
    jump = m.items[commands.index(177)]
    assert jump.param2 == 1 and m.items[int(jump.param1)].command == 16 and jump.param1 < jump.seq
    speed = m.items[commands.index(178)]
    assert (speed.param1, speed.param2) == (1.0, 5.0)
    assert m.items[commands.index(19)].param1 > 0


def test_jump_loops_without_navigation_and_absurd_altitudes_are_refused():
    from autopilot.mission import check_mission

    def item(seq, command, p1=0.0, p2=0.0, z=5.0, frame=3):
        return MissionItem(seq, frame, command, int(seq == 0), 1, p1, p2, 0.0, 0.0, -353632610, 1491652300, z)

    loop = (item(0, 177, 1, -1), item(1, 177, 0, -1))
    assert check_mission(loop)[:2] == (mavlink.MAV_MISSION_INVALID_PARAM1, 0)
    patrol = (item(0, 16), item(1, 16), item(2, 177, 0, -1))  # forever, but it flies: allowed
    assert check_mission(patrol)[0] == mavlink.MAV_MISSION_ACCEPTED
    assert check_mission((item(0, 16, z=1e6),))[0] == mavlink.MAV_MISSION_INVALID_PARAM7
