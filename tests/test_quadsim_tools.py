"""The user tools of quadsim: ground-station client, launcher, fly, CLI and pytest plugin (campaigns:
tests/test_campaign.py).

Unit tests use a scripted MAVLink peer on loopback (a fake vehicle speaking the protocol) and
synthetic tracks; the end-to-end tests (marked e2e) fly real simulator + autopilot processes.
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mav2

from autopilot.mission import MissionItem, load_wpl
from quadsim import cli
from quadsim.fly import (
    FlightSummary,
    PlannedItem,
    VehicleSettings,
    WaypointResult,
    active_items,
    analyse,
    closest_approach,
    plan_mission,
    tracking_errors,
)
from quadsim.gcs import (
    GroundStation,
    MissionUploadError,
    ParamError,
    VehicleTimeout,
    decode_param,
    encode_param,
    px4_custom_mode,
    px4_mode_name,
)
from quadsim.launcher import (
    API_BASE_PORT,
    SITL_BASE_PORT,
    VehicleStartError,
    _reserve,
    free_instance,
    stop_process,
)
from quadcore.frames import DEFAULT_HOME

REPO = Path(__file__).resolve().parents[1]
SQUARE = REPO / "missions" / "square.txt"


# --- a scripted vehicle on loopback ------------------------------------------------------------------


class FakeVehicle:
    """Sends HEARTBEAT (PX4) and LOCAL_POSITION_NED to a ground station; answers by ``handlers``.

    Simulated time advances ``sim_rate`` sim seconds per wall second, in 10 ms wall ticks.
    """

    def __init__(self, gcs_port: int, sysid: int = 42, sim_rate: float = 100.0) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.01)
        self.mav = mav2.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.dest = ("127.0.0.1", gcs_port)
        self.sim_rate = sim_rate
        self.t_ms = 0
        self.handlers: dict[str, object] = {}
        self.received: list = []
        self.positions_sent = 0
        self._stop = False
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.dest)

    def _run(self) -> None:
        last = time.monotonic()
        tick = 0
        while not self._stop:
            try:
                data = self.sock.recv(4096)
            except (socket.timeout, OSError):
                data = b""
            for msg in self.mav.parse_buffer(data) or []:
                self.received.append(msg)
                handler = self.handlers.get(msg.get_type())
                if handler is not None:
                    handler(msg)
            now = time.monotonic()
            if now - last >= 0.01:
                last = now
                tick += 1
                self.t_ms += int(10 * self.sim_rate)
                if tick % 10 == 1:
                    self.send(mav2.MAVLink_heartbeat_message(2, 12, 1, px4_custom_mode(4, 3), 3, 3))
                self.send(mav2.MAVLink_local_position_ned_message(self.t_ms, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3))
                self.positions_sent += 1

    def close(self) -> None:
        self._stop = True
        self._thread.join(2.0)
        self.sock.close()


@pytest.fixture
def link(tmp_path):
    gcs = GroundStation(target_system=42, tlog=tmp_path / "test.tlog", stall_timeout=5.0, wall_margin=5.0)
    peer = FakeVehicle(gcs.port)
    yield gcs, peer
    peer.close()
    gcs.close()


# --- parameter encoding, modes ---------------------------------------------------------------------------


def test_param_encoding_bytewise_and_c_cast():
    carried = encode_param(5001, 6, bytewise=True)  # INT32
    assert np.frombuffer(np.float32(carried).tobytes(), dtype="<i4")[0] == 5001
    assert decode_param(carried, 6, bytewise=True) == 5001.0
    assert decode_param(encode_param(-7, 6, True), 6, True) == -7.0
    assert decode_param(encode_param(200, 1, True), 1, True) == 200.0  # UINT8
    assert encode_param(5001, 6, bytewise=False) == 5001.0
    assert encode_param(2.5, 9, bytewise=True) == 2.5  # REAL32 is never re-packed


def test_px4_modes():
    assert px4_custom_mode(4, 4) == 67371008  # the MISSION value MAVSDK and QGC use
    assert px4_custom_mode(6, 0) == 393216
    assert px4_mode_name(84148224) == "RETURN"
    assert px4_mode_name(17039360) == "READY"
    assert px4_mode_name(0x00010000).startswith("MODE(")


# --- the ground station against a scripted peer -----------------------------------------------------------------


def test_waits_run_on_simulated_time(link):
    gcs, peer = link
    gcs.wait_ready(5.0, require_home=False)
    t0 = gcs.sim_time()
    wall = time.monotonic()
    t1 = gcs.run_for(5.0)
    elapsed = time.monotonic() - wall
    assert t1 - t0 >= 5.0
    assert elapsed < 1.5  # 100 sim s per wall s: 5 sim s is ~0.05 wall s, not 5 s
    wall = time.monotonic()
    with pytest.raises(VehicleTimeout, match="simulated time"):
        gcs.wait_until(lambda: False, 3.0, "never")
    assert time.monotonic() - wall < 1.5
    assert gcs.mode == "HOLD" and not gcs.armed
    for junk in (b"\xfd\x09\x00\x00\x00garbage-garbage-garbage", b"hello world"):
        peer.sock.sendto(junk, peer.dest)
    n = len(gcs.track)
    gcs.run_for(2.0)
    assert gcs.bad_packets >= 1 and len(gcs.track) > n  # malformed packets are dropped and counted; reading goes on
    np.testing.assert_allclose(gcs.position_ned(), [1.0, 2.0, -3.0])
    track = gcs.track
    assert len(track) >= 8 and track[-1][1:] == (1.0, 2.0, -3.0)  # one sample per sim second
    times = [p[0] for p in track]
    assert times == sorted(times)


def test_reader_takes_every_frame_of_a_datagram_and_drops_bad_ones(tmp_path):
    # The reader unpacks LOCAL_POSITION_NED itself (the track's fast path) and hands the rest to pymavlink:
    # several frames in one datagram (as the autopilot batches a step's telemetry), a frame whose CRC is
    # wrong, a payload the sender truncated (MAVLink 2 drops trailing zeros) and another system's position.
    gcs = GroundStation(target_system=42, tlog=tmp_path / "t.tlog", stall_timeout=5.0, wall_margin=5.0)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        ours, other = mav2.MAVLink(None, srcSystem=42, srcComponent=1), mav2.MAVLink(None, srcSystem=7, srcComponent=1)
        lpos = lambda mav, t, x: mav2.MAVLink_local_position_ned_message(t, x, 2.0, -3.0, 0.5, 0.0, 0.0).pack(mav)  # noqa: E731
        good, truncated = lpos(ours, 1000, 1.0), lpos(ours, 2000, 4.0)
        bad = bytearray(lpos(ours, 3000, 9.0))
        bad[-1] ^= 0xFF
        heartbeat = mav2.MAVLink_heartbeat_message(2, 12, 1, px4_custom_mode(4, 3), 3, 3).pack(ours)
        assert len(truncated) < 12 + 28  # vy = vz = 0 were cut off the wire
        datagram = good + bytes(bad) + lpos(other, 4000, 8.0) + heartbeat + truncated
        sock.sendto(datagram, ("127.0.0.1", gcs.port))
        gcs.wait_heartbeat(5.0)
        deadline = time.monotonic() + 5.0
        while len(gcs.track) < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert [p[:2] for p in gcs.track] == [(1.0, 1.0), (2.0, 4.0)]
        assert gcs.track_with_velocity()[-1, 4:].tolist() == [0.5, 0.0, 0.0]
        assert gcs.bad_packets == 1 and gcs.mode == "HOLD" and gcs.sim_time() == 2.0
    finally:
        sock.close()
        gcs.close()
    log = mavutil.mavlink_connection(str(tmp_path / "t.tlog"))
    kinds = []
    while (msg := log.recv_match()) is not None:
        kinds.append((msg.get_type(), msg.get_srcSystem()))
    # Every good frame is logged as received, the other system's too; the broken one is not.
    assert [k for k in kinds if k[1] != 255] == [("LOCAL_POSITION_NED", 42), ("LOCAL_POSITION_NED", 7),
                                                 ("HEARTBEAT", 42), ("LOCAL_POSITION_NED", 42)]


def test_stalled_vehicle_fails_the_wait_on_the_wall_clock(tmp_path):
    gcs = GroundStation(target_system=42, stall_timeout=0.5, wall_margin=30.0)
    peer = FakeVehicle(gcs.port)
    try:
        gcs.wait_ready(5.0, require_home=False)
        peer.close()  # the vehicle falls silent
        wall = time.monotonic()
        with pytest.raises(VehicleTimeout, match="nothing received"):
            gcs.wait_until(lambda: False, 1000.0, "forever")
        assert time.monotonic() - wall < 3.0
    finally:
        gcs.close()


def _mission_items(n: int) -> list[MissionItem]:
    return [MissionItem(seq=i, frame=6, command=16, current=int(i == 0), autocontinue=1, param1=0.0, param2=1.0,
                        param3=0.0, param4=math.nan, x=-353632610 + 100 * i, y=1491652300 + 50 * i, z=5.0 + i)
            for i in range(n)]


def test_mission_upload_protocol(link):
    gcs, peer = link
    gcs.wait_ready(5.0, require_home=False)
    got: dict[int, object] = {}
    count = {}

    def on_count(msg):
        count["n"] = msg.count
        peer.send(mav2.MAVLink_mission_request_int_message(255, 190, 0, 0))

    def on_item(msg):
        first = msg.seq not in got
        got[msg.seq] = msg
        if msg.seq == 1 and first:  # ask again for item 1: a duplicate request must be answered
            peer.send(mav2.MAVLink_mission_request_int_message(255, 190, 1, 0))
        elif msg.seq + 1 < count["n"]:
            peer.send(mav2.MAVLink_mission_request_int_message(255, 190, msg.seq + 1, 0))
        else:
            peer.send(mav2.MAVLink_mission_ack_message(255, 190, 0, 0))

    peer.handlers.update(MISSION_COUNT=on_count, MISSION_ITEM_INT=on_item)
    items = _mission_items(4)
    assert gcs.upload_mission(items) == 4
    assert count["n"] == 4 and sorted(got) == [0, 1, 2, 3]
    for it in items:
        m = got[it.seq]
        assert (m.frame, m.command, m.x, m.y, m.target_system, m.target_component) == (6, 16, it.x, it.y, 42, 1)
        assert m.z == pytest.approx(it.z) and m.param2 == pytest.approx(1.0)


def test_mission_upload_refused_names_item_and_reason(link):
    gcs, peer = link
    gcs.wait_ready(5.0, require_home=False)

    peer.handlers["MISSION_COUNT"] = lambda m: peer.send(mav2.MAVLink_mission_request_int_message(255, 190, 0, 0))

    def on_item(msg):
        if msg.seq < 2:
            peer.send(mav2.MAVLink_mission_request_int_message(255, 190, msg.seq + 1, 0))
        else:
            peer.send(mav2.MAVLink_statustext_message(3, b"latitude 91 not in [-90, 90]"))
            peer.send(mav2.MAVLink_mission_ack_message(255, 190, mav2.MAV_MISSION_INVALID_PARAM5_X, 0))

    peer.handlers["MISSION_ITEM_INT"] = on_item
    with pytest.raises(MissionUploadError, match=r"item 2: MAV_MISSION_INVALID_PARAM5_X \(latitude 91"):
        gcs.upload_mission(_mission_items(3))


def test_mission_upload_times_out_when_nobody_asks(link):
    gcs, peer = link
    gcs.wait_ready(5.0, require_home=False)
    with pytest.raises(MissionUploadError, match="timed out after 0 of 2"):
        gcs.upload_mission(_mission_items(2), timeout_wall=0.1, retries=2)
    counts = [m for m in peer.received if m.get_type() == "MISSION_COUNT"]
    assert len(counts) == 3  # the first, and a re-send after each silent period but the last
    end = time.monotonic() + 2.0
    while time.monotonic() < end and not any(m.get_type() == "MISSION_ACK" for m in peer.received):
        time.sleep(0.01)
    acks = [m for m in peer.received if m.get_type() == "MISSION_ACK"]
    assert [a.type for a in acks] == [mav2.MAV_MISSION_OPERATION_CANCELLED]  # the vehicle is told to give up


def test_param_set_uses_px4_bytewise_integers_and_detects_refusal(link):
    gcs, peer = link
    gcs.wait_ready(5.0, require_home=False)
    store = {"SIM_ENGINE_FAIL": (0.0, 6), "NAV_ACC_RAD": (1.0, 9)}
    limits = {"NAV_ACC_RAD": (0.05, 200.0)}

    def value(name):
        v, ptype = store[name]
        return mav2.MAVLink_param_value_message(name.encode(), encode_param(v, ptype, True), ptype, len(store), 0)

    def on_read(msg):
        if msg.param_id in store:
            peer.send(value(msg.param_id))

    def on_set(msg):
        name = msg.param_id
        v = decode_param(msg.param_value, msg.param_type, True)
        lo, hi = limits.get(name, (-1e9, 1e9))
        if lo <= v <= hi:
            store[name] = (v, store[name][1])
        peer.send(value(name))  # the answer carries the value kept

    peer.handlers.update(PARAM_REQUEST_READ=on_read, PARAM_SET=on_set)
    assert gcs.set_param("SIM_ENGINE_FAIL", 5) == 5.0
    sets = [m for m in peer.received if m.get_type() == "PARAM_SET"]
    assert sets[-1].param_type == 6
    assert np.frombuffer(np.float32(sets[-1].param_value).tobytes(), dtype="<i4")[0] == 5
    assert gcs.get_param("NAV_ACC_RAD") == 1.0
    with pytest.raises(ParamError, match="kept 1 instead of 500"):
        gcs.set_param("NAV_ACC_RAD", 500.0)
    with pytest.raises(ParamError, match="NO_SUCH_PARAM: no PARAM_VALUE"):
        gcs.get_param("NO_SUCH_PARAM", timeout_wall=0.1, retries=1)
    with pytest.raises(ValueError, match="SIM_"):
        gcs.inject("NAV_ACC_RAD", 2.0)


def test_tlog_is_readable_by_pymavlink(tmp_path):
    tlog = tmp_path / "flight.tlog"
    gcs = GroundStation(target_system=42, tlog=tlog)
    peer = FakeVehicle(gcs.port)
    wall0 = time.time()
    try:
        gcs.wait_ready(5.0, require_home=False)
        gcs.run_for(150.0)
    finally:
        peer.close()
        time.sleep(0.2)
        received = len(gcs.track)
        gcs.close()
    log = mavutil.mavlink_connection(str(tlog))
    counts: dict[tuple[str, int], int] = {}
    stamps = []
    while (msg := log.recv_match()) is not None:
        key = (msg.get_type(), msg.get_srcSystem())
        counts[key] = counts.get(key, 0) + 1
        stamps.append(msg._timestamp)
    assert counts[("LOCAL_POSITION_NED", 42)] == received >= 100
    assert counts[("HEARTBEAT", 42)] >= 1
    assert counts.get(("HEARTBEAT", 255), 0) >= 1  # what the ground station sent is logged too
    assert stamps == sorted(stamps)
    assert wall0 - 1 <= stamps[0] <= stamps[-1] <= time.time() + 1  # 8-byte wall-clock microseconds


# --- the plan and the flight figures --------------------------------------------------------------------


def test_plan_of_the_square_mission():
    items = load_wpl(SQUARE).items
    plan = plan_mission(items, DEFAULT_HOME, [0.0, 0.0, 0.0], VehicleSettings(1.0, 2.5, 10.0))
    assert [p.seq for p in plan] == [0, 1, 2, 3, 4, 5]
    expected = [(0, 0, -5), (20, 0, -5), (20, 20, -5), (0, 20, -5), (0, 0, -5), (0, 0, 0)]
    for p, e in zip(plan, expected):
        np.testing.assert_allclose(p.target, e, atol=0.02)
    assert plan[0].legs[0][0] == (0.0, 0.0, 0.0)  # take-off: straight up from the start
    assert np.hypot(*plan[0].legs[0][1][:2]) < 1e-9
    assert [p.acceptance_radius for p in plan[1:5]] == [1.0] * 4
    assert math.isnan(plan[0].acceptance_radius) and math.isnan(plan[5].acceptance_radius)
    assert len(plan[5].legs) == 1  # landing over the last waypoint: straight down


def _item(seq, command, frame=1, x=0.0, y=0.0, z=0.0, p2=0.0):
    return MissionItem(seq=seq, frame=frame, command=command, current=0, autocontinue=1, param1=0.0, param2=p2,
                       param3=0.0, param4=0.0, x=int(round(x * 1e4)), y=int(round(y * 1e4)), z=z)


def test_plan_climbs_first_lands_elsewhere_and_returns():
    items = [
        _item(0, 16, x=10.0, y=0.0, z=-4.0),  # first item not a take-off: climb first (to max(2.5, 4))
        _item(1, 178, frame=2),  # DO_CHANGE_SPEED: no legs
        _item(2, 21, x=10.0, y=10.0, z=0.0),  # land 10 m away: over it, then down
        _item(3, 22, z=-6.0),  # take off again from there
        _item(4, 20, frame=2),  # return: climb to RTL alt, home, land
    ]
    plan = plan_mission(items, DEFAULT_HOME, [0.0, 0.0, 0.0], VehicleSettings(1.0, 2.5, 10.0))
    assert [p.seq for p in plan] == [0, 2, 3, 4]
    np.testing.assert_allclose(np.array(plan[0].legs), [[[0, 0, 0], [0, 0, -4]], [[0, 0, -4], [10, 0, -4]]])
    np.testing.assert_allclose(np.array(plan[1].legs), [[[10, 0, -4], [10, 10, -4]], [[10, 10, -4], [10, 10, 0]]])
    np.testing.assert_allclose(plan[2].target, [10, 10, -6])
    np.testing.assert_allclose(np.array(plan[3].legs)[:, 1], [[10, 10, -10], [0, 0, -10], [0, 0, 0]])
    assert plan[0].acceptance_radius == 1.0  # p2 = 0: NAV_ACC_RAD


def _straight_plan() -> tuple[list[MissionItem], tuple[PlannedItem, ...]]:
    items = [_item(0, 22, z=-5.0), _item(1, 178, frame=2), _item(2, 16, x=10.0, z=-5.0, p2=0.5)]
    return items, plan_mission(items, DEFAULT_HOME, [0.0, 0.0, 0.0], VehicleSettings(1.0, 2.5, 10.0))


def test_tracking_error_uses_the_active_leg():
    items, plan = _straight_plan()
    # Climb exactly on the leg, then fly north 0.3 m east of the line to the waypoint.
    t = np.arange(0.0, 20.0, 0.5)
    climb = t < 5.0
    pts = np.where(climb[:, None], np.c_[0 * t, 0 * t, -t], np.c_[(t - 5.0) * (10.0 / 15.0), 0.3 + 0 * t, -5 + 0 * t])
    timeline = [(0.0, "current", 0), (5.0, "current", 1), (5.0, "current", 2)]
    active = active_items(t, timeline, plan, [0, 1, 2])
    assert set(active[climb]) == {0} and set(active[~climb]) == {1}  # the DO item counts as the next nav item
    err = tracking_errors(pts, active, plan)
    np.testing.assert_allclose(err[climb], 0.0, atol=1e-12)
    np.testing.assert_allclose(err[~climb], 0.3, atol=1e-12)
    track = np.c_[t, pts]
    figures, _, _ = analyse(track, timeline, [(0, 5.0), (1, 5.0), (2, 19.5)], items, plan, 0.0, 19.5)
    assert figures["max_error_m"] == pytest.approx(0.3)
    assert figures["rms_error_m"] == pytest.approx(0.3 * math.sqrt(30 / 40))  # 10 samples on the climb, 30 off
    assert figures["flight_time_s"] == pytest.approx(19.5)
    wp = figures["waypoints"]
    assert [w.reached for w in wp] == [True, True]
    assert wp[1].closest_m == pytest.approx(math.hypot(10.0 - 14.5 * 10.0 / 15.0, 0.3))
    assert wp[1].within_radius is True  # 0.45 m from the target, radius 0.5 m
    assert figures["distance_m"] == pytest.approx(4.5 + math.hypot(0.3, 0.5) + 14.5 * 10 / 15)


def test_closest_approach_interpolates_between_samples():
    t = np.array([0.0, 1.0, 2.0])
    pts = np.array([[-1.0, 0.2, 0.0], [1.0, 0.2, 0.0], [3.0, 0.2, 0.0]])  # samples 1 m either side of x = 0
    assert closest_approach(t, pts, np.zeros(3), 0.0, 2.0) == pytest.approx(0.2)
    # Only the last sample is inside [1.5, 2]: the segment from the sample before it still counts.
    assert closest_approach(t, pts, np.zeros(3), 1.5, 2.0) == pytest.approx(math.hypot(1.0, 0.2))
    assert math.isnan(closest_approach(t, pts, np.zeros(3), 5.0, 6.0))


def _summary(max_err=0.8, rms=0.2, completed=True, duration=50.0, reached=True, closest=0.1) -> FlightSummary:
    wps = (WaypointResult(0, 22, (0.0, 0.0, -5.0), math.nan, True, 4.0, 0.3),
           WaypointResult(1, 16, (20.0, 0.0, -5.0), 1.0, reached, 13.0 if reached else None, closest))
    return FlightSummary(
        mission="m.txt", completed=completed, reason="" if completed else "mission: not within 10 s", instance=3,
        seed=7, speedup=50.0, params=(("SIM_WIND_SPD", 2.5),), start_s=0.1, end_s=0.1 + duration,
        flight_time_s=duration, distance_m=40.0, max_error_m=max_err, rms_error_m=rms, waypoints=wps,
        planned_path=((0.0, 0.0, 0.0), (0.0, 0.0, -5.0), (20.0, 0.0, -5.0)), out_dir="x")


def test_flight_summary_json_round_trip():
    s = _summary(max_err=math.nan)
    d = s.to_dict()
    text = json.dumps(d, allow_nan=False)  # strict JSON: NaN became null
    back = FlightSummary.from_dict(json.loads(text))
    assert math.isnan(back.max_error_m) and math.isnan(back.waypoints[0].acceptance_radius_m)
    assert back.to_dict() == d and back.params == s.params and back.waypoints[1] == s.waypoints[1]
    assert d["all_waypoints_reached"] is True and d["max_error_m"] is None
    assert d["waypoints"][1]["within_radius"] is True


# --- launcher -----------------------------------------------------------------------------------------------


def test_free_instance_skips_busy_ports_and_the_gcs_port():
    start = 30 + os.getpid() % 50
    while True:
        first = free_instance(start)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("127.0.0.1", API_BASE_PORT + first))
            except OSError:
                continue  # someone else took it in between; try again
            assert free_instance(first) > first
        break
    assert free_instance(10) != 10  # 14540 + 10 is the ground-station port 14550
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", SITL_BASE_PORT + first))
        assert free_instance(first) != first


def test_an_instance_is_reserved_once():
    lock = _reserve(None)
    try:
        with pytest.raises(VehicleStartError, match=f"instance {lock.instance} is in use"):
            _reserve(lock.instance)
        other = _reserve(None)
        assert other.instance != lock.instance
        other.release()
    finally:
        lock.release()
    _reserve(lock.instance).release()  # free again once released


def test_stop_process_kills_what_ignores_sigterm():
    code = "import signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); print('ready', flush=True); time.sleep(60)"
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "ready"
    wall = time.monotonic()
    rc = stop_process(proc, timeout=0.5)
    elapsed = time.monotonic() - wall
    assert rc == -signal.SIGKILL and 0.4 < elapsed < 5.0
    proc.stdout.close()
    quick = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    time.sleep(0.2)
    assert stop_process(quick, timeout=5.0) == -signal.SIGTERM


# --- command line ----------------------------------------------------------------------------------------------


def test_cli_usage_errors(tmp_path, capsys):
    assert cli.main(["fly", str(tmp_path / "missing.txt")]) == 2
    assert "missing.txt: mission file not found" in capsys.readouterr().err
    assert cli.main(["--speedup", "-1"]) == 2
    assert "must be a finite number >= 0" in capsys.readouterr().err
    assert cli.main(["fly", str(SQUARE), "--param", "SIM_WIND_SPD"]) == 2
    assert "expected NAME=VALUE" in capsys.readouterr().err
    assert cli.main(["reproduce", "--help"]) == 0  # delegated to quadsim.reproduce with its own options
    assert "usage: quad-sim reproduce" in capsys.readouterr().out


# --- end to end: real processes ------------------------------------------------------------------------------


@pytest.mark.e2e
def test_fly_square_mission(tmp_path):
    from quadsim.fly import fly_mission

    lines: list[str] = []
    s = fly_mission(SQUARE, speedup=50, out_dir=tmp_path, timeout=200, log=lines.append)
    assert s.completed, s.reason
    waypoints = [w for w in s.waypoints if w.command == 16]
    assert len(waypoints) == 4 and len(s.waypoints) == 6
    for w in waypoints:
        assert w.reached and w.closest_m <= w.acceptance_radius_m == 1.0, w
    assert all(w.reached for w in s.waypoints)
    assert 80.0 < s.distance_m < 100.0  # 5 up, 4 x 20 m, 5 down
    assert s.max_error_m < 1.5 and s.rms_error_m < 0.5
    assert 20.0 < s.flight_time_s < 120.0
    assert sum(" reached, " in line for line in lines) == 6
    for name in ("track.csv", "path.png", "summary.json", "flight.tlog"):
        assert (tmp_path / name).stat().st_size > 0
    assert FlightSummary.from_dict(json.loads((tmp_path / "summary.json").read_text())).to_dict() == s.to_dict()
    log = mavutil.mavlink_connection(str(tmp_path / "flight.tlog"))
    reached = []
    while (msg := log.recv_match(type="MISSION_ITEM_REACHED")) is not None:
        reached.append(msg.seq)
    assert reached == [0, 1, 2, 3, 4, 5]


def _docstring_example() -> str:
    """The code block of quadsim.pytest_plugin's docstring, as a user would copy it."""
    import quadsim.pytest_plugin as plugin

    doc = plugin.__doc__ or ""
    block = doc.split("A complete disturbance test::", 1)[1]
    return textwrap.dedent(block)


@pytest.mark.e2e
def test_pytest_plugin_docstring_example(tmp_path):
    from importlib.metadata import entry_points

    example = _docstring_example()
    assert "def test_hover_rejects_a_push(vehicle):" in example and "vehicle.inject(" in example
    (tmp_path / "test_example.py").write_text(example)
    registered = any(ep.value == "quadsim.pytest_plugin" for ep in entry_points(group="pytest11"))
    args = [sys.executable, "-m", "pytest", "-q", "-s", "-p", "no:cacheprovider", str(tmp_path / "test_example.py")]
    if not registered:
        args[3:3] = ["-p", "quadsim.pytest_plugin"]
    r = subprocess.run(args, cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "1 passed" in r.stdout



def test_tracking_error_after_a_do_jump_is_measured_from_where_the_vehicle_came():
    from quadsim.fly import PlannedItem, tracking_errors

    a, b, c = (0.0, 0.0, -5.0), (10.0, 0.0, -5.0), (10.0, 10.0, -5.0)
    plan = (
        PlannedItem(1, 16, b, ((a, b),), 1.0),
        PlannedItem(2, 16, c, ((b, c),), 1.0),
    )
    # Item 1, item 2, then a DO_JUMP back to item 1: flown straight from c to b.
    points = np.array([[5.0, 0.0, -5.0], [10.0, 5.0, -5.0], [10.0, 5.0, -5.0]])
    active = np.array([0, 1, 0])
    err = tracking_errors(points, active, plan)
    assert err.tolist() == [0.0, 0.0, 0.0]  # on the c-b line, not 5 m off the a-b leg


# --- long STATUSTEXTs and .plan uploads against the scripted peer (issue 9) -----------------------------------


def _chunks(text: str, text_id: int, severity: int = 4) -> list:
    """STATUSTEXT frames of ``text`` as a MAVLink 2 sender splits it: 50 characters a chunk, same id."""
    parts = [text[i:i + 50] for i in range(0, len(text), 50)] or [""]
    if len(parts[-1]) == 50:
        parts.append("")  # a NUL-only last chunk tells the receiver the text ended
    return [mav2.MAVLink_statustext_message(severity, p.encode(), text_id, k) for k, p in enumerate(parts)]


def test_long_statustexts_are_reassembled_one_line_per_message(tmp_path):
    from quadsim.gcs import TextChunks, add_text_chunk, join_text_chunks

    long_a = "Rotors saturated: roll/pitch reduced (yaw 0%, roll/pitch 34%) while holding position"
    long_b = "B" * 100  # exactly two full chunks, ended by an empty third one
    lines: list[tuple[int, str]] = []
    gcs = GroundStation(target_system=42, stall_timeout=5.0, wall_margin=5.0,
                        on_statustext=lambda t, sev, text: lines.append((sev, text)))
    peer = FakeVehicle(gcs.port)
    try:
        gcs.wait_ready(5.0, require_home=False)
        a, b = _chunks(long_a, 7, severity=4), _chunks(long_b, 8, severity=2)
        assert len(a) == 2 and len(b) == 3
        for msg in (a[0], b[0], mav2.MAVLink_statustext_message(6, b"short one", 0, 0), a[0], b[1], a[1], b[2]):
            peer.send(msg)  # interleaved, with a duplicate chunk
        gcs.wait_until(lambda: len(gcs.statustexts) >= 3, 60.0, "three texts")
        gcs.run_for(1.0)
        assert [text for _, _, text in gcs.statustexts] == ["short one", long_a, long_b]
        assert lines == [(6, "short one"), (4, long_a), (2, long_b)]
        peer.send(_chunks("C" * 60, 9)[0])  # the last chunk is lost: shown as far as it got, once
        gcs.wait_until(lambda: len(gcs.statustexts) >= 4, 1000.0, "the stale text")  # 2 wall s = 200 sim s
        assert gcs.statustexts[-1][2] == "C" * 50 + "..."
    finally:
        peer.close()
        gcs.close()
    pending, whole = add_text_chunk(None, 4, 1, "tail", 0.0)  # chunk 0 never came
    assert pending is None and whole == "...tail"
    assert join_text_chunks(TextChunks(4, ((0, "x" * 50), (2, "z")), 0.0)) == "x" * 50 + "...z"


def test_plan_upload_goes_on_without_a_refused_fence_and_says_so(link, tmp_path):
    import warnings as _warnings

    from quadsim.gcs import PlanWarning
    from quadsim.planfile import FenceCircle, Geofence, Plan, RallyPoint, save_plan

    gcs, peer = link
    gcs.wait_ready(5.0, require_home=False)
    got: dict[int, list] = {0: [], 1: [], 2: []}
    count: dict[int, int] = {}

    def on_count(msg):
        count[msg.mission_type] = msg.count
        if msg.mission_type == 1:  # a vehicle without geofence support
            peer.send(mav2.MAVLink_mission_ack_message(255, 190, mav2.MAV_MISSION_UNSUPPORTED, 1))
        else:
            peer.send(mav2.MAVLink_mission_request_int_message(255, 190, 0, msg.mission_type))

    def on_item(msg):
        got[msg.mission_type].append(msg)
        if msg.seq + 1 < count[msg.mission_type]:
            peer.send(mav2.MAVLink_mission_request_int_message(255, 190, msg.seq + 1, msg.mission_type))
        else:
            peer.send(mav2.MAVLink_mission_ack_message(255, 190, 0, msg.mission_type))

    peer.handlers.update(MISSION_COUNT=on_count, MISSION_ITEM_INT=on_item)
    path = tmp_path / "p.plan"
    save_plan(Plan(load_wpl(SQUARE), Geofence(circles=(FenceCircle((-35.3632, 149.1652), 50.0),)),
                   (RallyPoint(-35.3630, 149.1650, 12.0),)), path)
    result = gcs.upload_plan(path)
    assert (result.mission_items, result.fence_items, result.rally_items) == (6, 0, 1)
    assert len(result.refused) == 1 and "refused the geofence (1 items)" in result.refused[0]
    assert "MAV_MISSION_UNSUPPORTED" in result.refused[0] and "without them" in result.refused[0]
    assert [m.command for m in got[2]] == [5100] and got[2][0].x == -353630000 and got[2][0].z == 12.0
    assert [m.seq for m in got[0]] == [0, 1, 2, 3, 4, 5]
    with _warnings.catch_warnings(record=True) as caught:
        _warnings.simplefilter("always")
        assert gcs.upload_mission(path) == 6  # the fixture's helper warns, never drops silently
    assert [w.category for w in caught] == [PlanWarning]
