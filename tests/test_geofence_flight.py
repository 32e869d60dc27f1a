"""The geofence failsafe and the Return to the nearest rally point, flown.

In process (the flight code against the plant, no MAVLink): the brake task, the failsafe's decisions
(one per breach; GF_ACTION 0..5; GF_PREDICT 0 against 1), the mission check and Return's choice of
a safe point. End to end (real processes, speed-up 0, the simulator's truth log): a 30 m square
inclusion fence with a reposition aimed 50 m outside it (Hold, then Return), GF_MAX_HOR_DIST with
Land, a mission with an item outside the fence refused at start, and a Return with two rally
points that lands at the nearer one. Each flight prints its numbers.
"""

from __future__ import annotations

import math
import time
import queue

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M

from autopilot.commander.failsafe import FailsafeAction, FailsafeInputs
from autopilot.commander.geofence_failsafe import GeofenceFailsafe, mission_refusal
from autopilot.commander.landed import LandedState
from autopilot.estimation.estimate import Estimate
from autopilot.events import StatusText
from autopilot.flight import FlightMode
from autopilot.mission import Mission, MissionItem
from autopilot.navigation.geofence import Fence, FenceAction, GeofenceSettings
from autopilot.navigation.rally import RallyPoint
from autopilot.parameters import default_flight_settings
from autopilot.tasks import Brake
from quadcore.frames import DEFAULT_HOME, model_from_ned
from quadsim.gcs import CommandError, px4_mode_name
from quadsim.launcher import VehicleProcesses
from tests.inprocess import make_flight

HOME = DEFAULT_HOME
HALF = 15.0
"""Half the side of the 30 m square fence about home, m: its north edge is 15 m north."""
SQUARE = [(-HALF, -HALF), (HALF, -HALF), (HALF, HALF), (-HALF, HALF)]
ALT = 5.0
ARM_AT = 15.0


def fence_item(seq, cmd, n, e, p1, home=HOME, mission_type=1, z=0.0, frame=M.MAV_FRAME_GLOBAL) -> MissionItem:
    lat, lon, _ = home.to_geodetic((n, e, 0.0))
    return MissionItem(seq, frame, cmd, 0, 1, float(p1), 0.0, 0.0, 0.0, round(lat * 1e7), round(lon * 1e7), z,
                       mission_type)


def square_fence(home=HOME) -> list[MissionItem]:
    cmd = M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
    return [fence_item(i, cmd, n, e, len(SQUARE), home) for i, (n, e) in enumerate(SQUARE)]


def rally_items(points, home=HOME) -> list[MissionItem]:
    return [fence_item(i, M.MAV_CMD_NAV_RALLY_POINT, n, e, 0.0, home, 2, 10.0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT)
            for i, (n, e) in enumerate(points)]


def waypoint(seq, n, e, alt, home=HOME, cmd=M.MAV_CMD_NAV_WAYPOINT) -> MissionItem:
    lat, lon, _ = home.to_geodetic((n, e, 0.0))
    return MissionItem(seq, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, cmd, 0, 1, 0.0, 0.0, 0.0, math.nan,
                       round(lat * 1e7), round(lon * 1e7), alt, 0)


def texts(events) -> list[str]:
    return [e.text for e in events if isinstance(e, StatusText)]


# ------------------------------------------------------------------ in process


def test_brake_comes_to_rest_on_the_point_at_the_deceleration_it_needs():
    b = Brake(np.array([0.0, 0.0, 5.0]), np.array([3.0, 0.0, 0.0]), np.array([2.0, 0.0, 5.0]), 10.0, 0.0)
    assert b.deceleration == pytest.approx(9.0 / 4.0)  # v^2 / 2d
    mid = b.reference(10.0 + 2.0 / 3.0)  # half the 4/3 s profile
    assert mid.vel[0] == pytest.approx(1.5) and mid.acc[0] == pytest.approx(-2.25)
    assert mid.pos[0] == pytest.approx(1.5) and mid.pos[2] == 5.0
    end = b.reference(12.0)
    assert end.pos == (2.0, 0.0, 5.0) and end.vel == (0.0, 0.0, 0.0)
    behind = Brake(np.zeros(3), np.array([3.0, 0.0, 0.0]), np.array([-1.0, 0.0, 0.0]), 0.0, 0.0)
    assert behind.deceleration == 0.0 and behind.reference(0.0).pos == (-1.0, 0.0, 0.0)  # held: it comes back


def _inputs(pos_ned, vel_ned, mode=FlightMode.HOLD, flying=True) -> FailsafeInputs:
    est = Estimate(1.0, model_from_ned(pos_ned), model_from_ned(vel_ned), np.zeros(3), np.zeros(3), np.zeros(3))
    return FailsafeInputs(est, None, mode, LandedState.IN_AIR, flying, default_flight_settings())


def _failsafe(**settings) -> GeofenceFailsafe:
    gf = GeofenceFailsafe(GeofenceSettings(**settings))
    gf.set_fence(Fence.from_items(square_fence()))
    gf.set_home(HOME)
    return gf


def test_one_decision_per_breach_with_the_stop_point_inside():
    gf = _failsafe(action=FenceAction.HOLD)
    assert gf.present and gf.check(_inputs((5.0, 0.0, -5.0), (3.0, 0.0, 0.0))) is None  # stops 2.55 m on: inside
    d = gf.check(_inputs((12.6, 0.0, -5.0), (3.0, 0.0, 0.0)))  # stopping point 15.15 m: outside
    assert d.action is FailsafeAction.HOLD and d.text == "Approaching geofence: outside inclusion polygon 0, holding"
    # Brought to rest 1 m (the margin) short of the edge, on the track.
    assert d.stop_ned[0] == pytest.approx(HALF - 1.0, abs=0.01) and abs(d.stop_ned[1]) < 0.01
    assert gf.check(_inputs((13.0, 0.0, -5.0), (2.0, 0.0, 0.0))) is None  # the same breach: not again
    assert gf.check(_inputs((14.0, 0.0, -5.0), (0.0, 0.0, 0.0))) is None  # at rest inside: cleared
    assert gf.check(_inputs((14.0, 0.0, -5.0), (2.0, 0.0, 0.0))).action is FailsafeAction.HOLD  # a new one
    assert not gf.breached
    out = gf.check(_inputs((16.0, 0.0, -5.0), (0.0, 0.0, 0.0)))
    assert out is None and gf.breached  # outside, already acted on: health bit clear, no new decision


@pytest.mark.parametrize("action, expected, word", [
    (FenceAction.WARNING, FailsafeAction.WARN, ""), (FenceAction.RETURN, FailsafeAction.RETURN, ", returning"),
    (FenceAction.TERMINATE, FailsafeAction.TERMINATE, ", terminating"),
    (FenceAction.LAND, FailsafeAction.LAND, ", landing"),
])  # fmt: skip
def test_gf_action_maps_to_the_failsafe_action(action, expected, word):
    d = _failsafe(action=action).check(_inputs((12.6, 0.0, -5.0), (3.0, 0.0, 0.0)))
    assert d.action is expected and d.text.endswith("polygon 0" + word)
    assert (d.stop_ned is None) == (expected in (FailsafeAction.WARN, FailsafeAction.TERMINATE))
    assert _failsafe(action=FenceAction.NONE).check(_inputs((12.6, 0.0, -5.0), (3.0, 0.0, 0.0))) is None
    in_return = _failsafe(action=action).check(_inputs((12.6, 0.0, -5.0), (3.0, 0.0, 0.0), FlightMode.RETURN))
    terminate = expected is FailsafeAction.TERMINATE
    assert in_return.action is (FailsafeAction.TERMINATE if terminate else FailsafeAction.WARN)


def test_without_prediction_it_acts_once_outside():
    gf = _failsafe(action=FenceAction.HOLD, predict=False)
    assert gf.check(_inputs((14.9, 0.0, -5.0), (3.0, 0.0, 0.0))) is None
    d = gf.check(_inputs((15.1, 0.0, -5.0), (3.0, 0.0, 0.0)))
    assert d.text.startswith("Geofence breached: outside inclusion polygon 0") and d.stop_ned is None and gf.breached


def test_mission_check_names_the_first_item_outside():
    fence = Fence.from_items(square_fence()).localize(HOME, GeofenceSettings(max_ver_dist=20.0))
    inside = Mission((waypoint(0, 0, 0, 5, cmd=M.MAV_CMD_NAV_TAKEOFF), waypoint(1, 10, 10, 5)))
    assert mission_refusal(fence, inside, HOME) == ""
    out = Mission((*inside.items, waypoint(2, 40, 0, 5), waypoint(3, 0, 0, 30)))
    assert mission_refusal(fence, out, HOME) == "Mission item 2 outside geofence: outside inclusion polygon 0"
    assert mission_refusal(None, out, HOME) == "" and mission_refusal(fence, out, None) == ""


def test_sys_status_geofence_bits_follow_the_fence_and_the_breach():
    from autopilot.flight import FlightController  # noqa: PLC0415
    from autopilot.mavlink.telemetry import Telemetry  # noqa: PLC0415

    gf = GeofenceFailsafe()
    tel = Telemetry(FlightController(), lambda m: None, lambda m, link: None, 1, geofence=gf,
                    list_ids=lambda: (7, 9))
    bit = M.MAV_SYS_STATUS_GEOFENCE
    m = tel.sys_status()
    assert not m.onboard_control_sensors_present & bit and m.onboard_control_sensors_health & bit  # no fence
    gf.set_params(GeofenceSettings(max_hor_dist=20.0))
    m = tel.sys_status()
    assert m.onboard_control_sensors_present & m.onboard_control_sensors_enabled & bit
    assert m.onboard_control_sensors_health & bit
    gf.set_home(HOME)
    gf.check(_inputs((25.0, 0.0, -5.0), (0.0, 0.0, 0.0)))  # 25 m from home: outside
    assert gf.breached and not tel.sys_status().onboard_control_sensors_health & bit
    cur = tel.mission_current()
    assert (cur.fence_id, cur.rally_points_id) == (7, 9)


def _fly_at_the_fence(action: FenceAction, predict: bool = True, speed: float | None = None):
    """In process: take off to 5 m, reposition 50 m north of the fence's north edge; the track (model frame)."""
    f = make_flight()
    gf = GeofenceFailsafe(GeofenceSettings(action=action, predict=predict))
    gf.set_fence(Fence.from_items(square_fence()))
    gf.set_home(HOME)
    f.fc.commander.failsafes.add(gf)
    assert f.fc.arm().result == 0 and f.fc.takeoff(ALT).result == 0
    f.run(8.0)
    assert f.fc.reposition((HALF + 50.0, 0.0, -ALT), None, speed).result == 0
    start = len(f.track)
    f.run(40.0)
    return f, np.array(f.track[start:]), gf


@pytest.mark.parametrize("action", [FenceAction.HOLD, FenceAction.RETURN, FenceAction.LAND])
def test_predicted_breach_stops_short_of_the_fence_then_acts(action):
    f, track, gf = _fly_at_the_fence(action)
    past = track[:, 0].max() - HALF
    print(f"GF_ACTION {int(action)}: furthest north {track[:, 0].max():.2f} m ({past:+.2f} m past the line)")
    assert -1.5 < past < 0.0  # stopped inside, within the 1 m margin and the controller's tracking
    assert texts(f.events)[0].startswith("Approaching geofence: outside inclusion polygon 0")
    end = track[-1]
    if action is FenceAction.HOLD:
        assert f.fc.mode is FlightMode.HOLD and f.fc.armed
        assert abs(end[0] - (HALF - 1.0)) < 0.3 and abs(end[2] - ALT) < 0.2
    elif action is FenceAction.RETURN:
        assert not f.fc.armed and np.hypot(end[0], end[1]) < 0.5  # landed at home
    else:
        assert not f.fc.armed and abs(end[0] - (HALF - 1.0)) < 0.5 and end[2] < 0.05  # landed on the stop point


def test_a_climb_towards_gf_max_ver_dist_stops_below_it():
    f = make_flight()
    gf = GeofenceFailsafe(GeofenceSettings(action=FenceAction.HOLD, max_ver_dist=8.0))
    gf.set_home(HOME)
    f.fc.commander.failsafes.add(gf)
    assert f.fc.arm().result == 0 and f.fc.takeoff(15.0).result == 0
    f.run(20.0)
    track = np.array(f.track)
    print(f"GF_MAX_VER_DIST 8 m, take-off to 15 m: highest {track[:, 2].max():.2f} m, held at {track[-1, 2]:.2f} m")
    assert track[:, 2].max() < 8.0 and abs(track[-1, 2] - 7.0) < 0.1 and f.fc.mode is FlightMode.HOLD
    assert texts(f.events) == ["Approaching geofence: climbing to 8.0 m above home, GF_MAX_VER_DIST 8 m, holding"]


def test_terminate_stops_the_motors_and_without_prediction_the_vehicle_crosses():
    f, track, _ = _fly_at_the_fence(FenceAction.TERMINATE)
    assert not f.fc.armed and "Flight terminated: motors off" in texts(f.events)
    assert track[-1][2] < 0.05  # fell
    f, track, _ = _fly_at_the_fence(FenceAction.HOLD, predict=False)
    past = track[:, 0].max() - HALF
    print(f"GF_PREDICT 0: {past:+.2f} m past the line")
    assert past > 0.5 and texts(f.events)[0].startswith("Geofence breached")


def test_return_lands_at_the_nearest_rally_point():
    f = make_flight()
    points = (RallyPoint(*HOME.to_geodetic((20.0, 20.0, 0.0))[:2], 10.0),
              RallyPoint(*HOME.to_geodetic((-25.0, 5.0, 0.0))[:2], 10.0))
    f.fc.navigator.rally = points
    assert f.fc.arm().result == 0 and f.fc.takeoff(ALT).result == 0
    f.run(8.0)
    assert f.fc.reposition((25.0, 30.0, -ALT)).result == 0
    f.run(20.0)
    assert f.fc.return_to_launch().result == 0
    f.run(40.0, until=lambda fl: not fl.fc.armed)
    end = f.track[-1]
    rp0 = model_from_ned((20.0, 20.0, 0.0))
    assert not f.fc.armed and np.hypot(end[0] - rp0[0], end[1] - rp0[1]) < 0.3
    assert "Return: to rally point 0, 11 m away" in texts(f.events)


# ------------------------------------------------------------------ end to end


def _truth(path) -> np.ndarray:
    """The simulator's truth log: t, x, y, z (model frame: N, W, up), ..."""
    return np.loadtxt(path, delimiter=",", skiprows=1)


def _start(procs, params=None):
    gcs = procs.gcs
    gcs.wait_ready(60.0)
    gcs.wait_ready_to_arm(ARM_AT)
    gcs.wait_held(ARM_AT)
    for name, value in (params or {}).items():
        assert gcs.set_param(name, value) == pytest.approx(value)
    return gcs


def _reposition(gcs, n, e, alt=ALT):
    lat, lon, amsl = gcs.home.to_geodetic((n, e, -alt))
    gcs.command_long(M.MAV_CMD_DO_REPOSITION, -1, 1, 0, math.nan, lat, lon, amsl)


def _modes(log) -> list[str]:
    out: list[str] = []
    for m in log:
        if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1:
            name = px4_mode_name(m.custom_mode)
            if not out or out[-1] != name:
                out.append(name)
    return out


def _list_ids(m) -> tuple[int, int]:
    """(fence_id, rally_points_id) of a MISSION_CURRENT: extension fields pymavlink 2.4.50 does not decode,
    read from the frame's payload (MAVLink 2 header 10 bytes; trailing zero bytes truncated)."""
    buf = m.get_msgbuf()
    payload = bytes(buf[10:10 + buf[1]]).ljust(18, b"\0")
    return int.from_bytes(payload[10:14], "little"), int.from_bytes(payload[14:18], "little")


def _drain(q: queue.Queue) -> list:
    out = []
    while True:
        try:
            out.append(q.get_nowait())
        except queue.Empty:
            return out


@pytest.mark.e2e
def test_fence_flight_stops_before_the_line_holds_then_returns(tmp_path):
    truth_path = tmp_path / "truth.csv"
    with VehicleProcesses(speedup=0.0, default_links=False, seed=11, hold_at=ARM_AT, sim_log=truth_path) as procs:
        gcs = _start(procs, {"GF_ACTION": 2})
        with gcs._subscription("SYS_STATUS", "HEARTBEAT", "MISSION_CURRENT") as q:
            gcs.run_for(0.0)
            home = gcs.home
            assert gcs.upload_items(square_fence(home), 1) == 4
            gcs.release_hold()
            gcs.takeoff(ALT)
            _reposition(gcs, HALF + 50.0, 0.0)  # 65 m north: 50 m past the north edge
            gcs.wait_until(lambda: any(x.startswith("Approaching geofence") for _, _, x in gcs.statustexts), 60.0,
                           "the breach")
            gcs.run_for(8.0)  # brake and hold
            t_hold = gcs.sim_time()
            assert gcs.mode == "HOLD" and gcs.armed
            gcs.set_param("GF_ACTION", 3)
            _reposition(gcs, 0.0, HALF + 50.0)  # 65 m east
            gcs.wait_until(lambda: gcs.mode == "RETURN", 60.0, "the geofence Return")
            gcs.wait_landed(timeout_sim=90.0)
            log = _drain(q)
    truth = _truth(truth_path)
    north, east = truth[:, 1], -truth[:, 2]
    hold = truth[truth[:, 0] <= t_hold]
    after = truth[truth[:, 0] > t_hold]
    past_north = hold[:, 1].max() - HALF
    past_east = (-after[:, 2]).max() - HALF
    end = truth[-1]
    landing = float(np.hypot(end[1], end[2]))
    texts_ = [x for _, _, x in gcs.statustexts]
    print(f"\nGF_ACTION 2 (hold): furthest north {hold[:, 1].max():.2f} m, {past_north:+.2f} m past the fence; "
          f"held at N {hold[-1, 1]:.2f} m")
    print(f"GF_ACTION 3 (return): furthest east {(-after[:, 2]).max():.2f} m, {past_east:+.2f} m past the fence; "
          f"landed {landing:.2f} m from home")
    print([x for x in texts_ if "geofence" in x.lower() or x.startswith("Return")], _modes(log))
    assert past_north < 0.0 and past_east < 0.0  # stopped before the line, both times
    assert abs(hold[-1, 1] - (HALF - 1.0)) < 0.5  # and held 1 m short of it
    assert landing < 1.0 and north.max() < HALF and east.max() < HALF
    assert "Approaching geofence: outside inclusion polygon 0, holding" in texts_
    assert "Approaching geofence: outside inclusion polygon 0, returning" in texts_
    assert _modes(log)[-2:] == ["RETURN", "HOLD"]  # Hold again after the landing's disarm
    status = [m for m in log if m.get_type() == "SYS_STATUS"]
    gf_bit = M.MAV_SYS_STATUS_GEOFENCE
    assert status and all(m.onboard_control_sensors_present & gf_bit for m in status)
    assert all(m.onboard_control_sensors_enabled & gf_bit and m.onboard_control_sensors_health & gf_bit for m in status)
    ids = [_list_ids(m) for m in log if m.get_type() == "MISSION_CURRENT"]
    # The ids of the stored lists: the uploaded fence's (its CRC, as MISSION_ACK.opaque_id) and the empty rally list's.
    assert ids and ids[-1] == (Mission(tuple(square_fence(home))).opaque_id, Mission(()).opaque_id)


@pytest.mark.e2e
def test_max_hor_dist_lands_and_a_mission_outside_is_refused(tmp_path):
    truth_path = tmp_path / "truth.csv"
    with VehicleProcesses(speedup=0.0, default_links=False, seed=12, hold_at=ARM_AT, sim_log=truth_path) as procs:
        gcs = _start(procs, {"GF_ACTION": 5, "GF_MAX_HOR_DIST": 20.0})
        home = gcs.home
        mission = [waypoint(0, 0, 0, ALT, home, M.MAV_CMD_NAV_TAKEOFF), waypoint(1, 10, 0, ALT, home),
                   waypoint(2, 30, 0, ALT, home), waypoint(3, 0, 0, ALT, home, M.MAV_CMD_NAV_LAND)]
        gcs.upload_mission(mission)
        with pytest.raises(CommandError) as refused:
            gcs.command_long(M.MAV_CMD_MISSION_START, 0, 0)
        assert refused.value.result == M.MAV_RESULT_DENIED
        with pytest.raises(CommandError):
            gcs.set_mode("MISSION")
        want = "Mission start denied: Mission item 2 outside geofence: 30.0 m from home, GF_MAX_HOR_DIST 20 m"
        deadline = time.monotonic() + 5.0  # the simulation holds: the refusals' texts come on the wall clock
        while True:
            texts_ = [x for _, _, x in gcs.statustexts]
            if want in texts_ and any(x.startswith("Mission mode denied: Mission item 2") for x in texts_):
                break
            assert time.monotonic() < deadline, texts_
            time.sleep(0.05)
        gcs.release_hold()
        gcs.takeoff(ALT)
        _reposition(gcs, 0.0, 50.0)  # 50 m east
        gcs.wait_until(lambda: gcs.mode == "LAND", 60.0, "the geofence Land")
        gcs.wait_landed(timeout_sim=60.0)
    truth = _truth(truth_path)
    dist = np.hypot(truth[:, 1], truth[:, 2])
    end = truth[-1]
    print(f"\nGF_MAX_HOR_DIST 20 m, GF_ACTION 5: furthest {dist.max():.2f} m from home ({dist.max() - 20.0:+.2f} m), "
          f"landed {float(np.hypot(end[1], end[2])):.2f} m from home")
    assert dist.max() < 20.0 and 18.0 < float(np.hypot(end[1], end[2])) < 20.0


@pytest.mark.e2e
def test_return_lands_at_the_nearer_of_two_rally_points(tmp_path):
    truth_path = tmp_path / "truth.csv"
    rally = [(20.0, 20.0), (-25.0, 5.0)]
    with VehicleProcesses(speedup=0.0, default_links=False, seed=13, hold_at=ARM_AT, sim_log=truth_path) as procs:
        gcs = _start(procs, {"RTL_RETURN_ALT": 8.0})
        assert gcs.upload_items(rally_items(rally, gcs.home), 2) == 2
        gcs.release_hold()
        gcs.takeoff(ALT)
        _reposition(gcs, 28.0, 30.0)
        gcs.wait_until(lambda: np.hypot(*(gcs.position_ned()[:2] - (28.0, 30.0))) < 0.5, 60.0, "the reposition")
        gcs.command_long(M.MAV_CMD_NAV_RETURN_TO_LAUNCH)
        gcs.wait_landed(timeout_sim=90.0)
        texts_ = [x for _, _, x in gcs.statustexts]
    truth = _truth(truth_path)
    end = truth[-1]
    n, e = end[1], -end[2]
    miss = float(np.hypot(n - rally[0][0], e - rally[0][1]))
    print(f"\nReturn with rally points {rally}: landed at N {n:.2f} E {e:.2f}, {miss:.2f} m from rally point 0")
    chosen = [x for x in texts_ if x.startswith("Return: to ")]
    assert len(chosen) == 1  # hypot(8, 10) = 12.8 m from where the estimate says the vehicle is
    assert chosen[0] in ("Return: to rally point 0, 12 m away", "Return: to rally point 0, 13 m away")
    assert miss < 1.0
