"""Geofence and rally points over the mission protocol (mission_type FENCE and RALLY), and several
ground stations at once.

The first part drives ``MissionProtocol`` through real MAVLink 2 bytes with a fake wall clock (the
harness of tests/test_mission_protocol.py). The second starts real processes (``quadsim.launcher``:
simulator + autopilot) and talks to them as QGroundControl, MAVSDK's Geofence plugin and two
pymavlink ground stations on links of their own do. Every process a test starts is stopped.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as M

from autopilot.mavlink.mission_protocol import FENCE_FILE, RALLY_FILE, MissionProtocol, TransferState, opaque_id_of
from autopilot.mission import Mission, MissionItem, to_float_message, to_int_message
from autopilot.navigation.geofence import Fence
from quadcore.frames import DEFAULT_HOME
from tests.test_mission_protocol import MAVSDK, QGC, SYSID, Harness, acks, requests, square, upload

HOME = DEFAULT_HOME
FENCE, RALLY = 1, 2
CLIENT_SCRIPTS = Path(__file__).resolve().parent / "client_scripts"


def fitem(seq, cmd, n, e, p1=0.0, z=0.0, frame=0, mission_type=FENCE, home=HOME) -> MissionItem:
    lat, lon, _ = home.to_geodetic((n, e, 0.0))
    return MissionItem(seq, frame, cmd, 0, 1, p1, 0.0, 0.0, 0.0, round(lat * 1e7), round(lon * 1e7), z, mission_type)


def fence_list(home=HOME) -> Mission:
    """A 100 m inclusion square, an exclusion circle in it and a return point (QGC's item layout)."""
    corners = [(-50, -50), (50, -50), (50, 50), (-50, 50)]
    items = [fitem(i, 5001, n, e, p1=4.0, home=home) for i, (n, e) in enumerate(corners)]
    items += [fitem(4, 5004, 20, 20, p1=5.0, home=home), fitem(5, 5000, 10, 0, z=12.0, frame=3, home=home)]
    return Mission(tuple(items))


def rally_list(home=HOME) -> Mission:
    return Mission((fitem(0, 5100, 30, 0, z=10.0, frame=3, mission_type=RALLY, home=home),
                    fitem(1, 5100, 0, -40, z=15.0, frame=3, mission_type=RALLY, home=home)))


def typed_upload(h: Harness, items: Mission, mission_type: int, who=QGC, link="udp:14550", as_float=False) -> list:
    """Drive a whole upload of one mission_type, answering every request; all vehicle replies."""
    h.feed(M.MAVLink_mission_count_message(SYSID, 1, len(items), mission_type), who, link)
    replies = []
    for _ in range(3 * len(items) + 3):
        out = h.take()
        replies += out
        reqs = [m for m in out if m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST")]
        if not reqs:
            break
        conv = to_float_message if as_float else to_int_message
        h.feed(conv(items.items[reqs[-1].seq], SYSID, 1), who, link)
    return replies


def typed_download(h: Harness, mission_type: int, as_float=False, who=QGC) -> list:
    h.feed(M.MAVLink_mission_request_list_message(SYSID, 1, mission_type), who)
    (count,) = h.take()
    assert count.get_type() == "MISSION_COUNT" and count.mission_type == mission_type
    got = []
    for seq in range(count.count):
        req = M.MAVLink_mission_request_message if as_float else M.MAVLink_mission_request_int_message
        h.feed(req(SYSID, 1, seq, mission_type), who)
        (item,) = h.take()
        got.append(item)
    h.feed(M.MAVLink_mission_ack_message(SYSID, 1, M.MAV_MISSION_ACCEPTED, mission_type), who)
    return [count, *got]


class FenceHarness(Harness):
    """The harness with the fence and rally callbacks recorded."""

    def __init__(self, state_dir) -> None:
        super().__init__(state_dir)
        self.fences: list = []
        self.rallies: list = []
        self.proto = MissionProtocol(self.storage, self._send, self._broadcast, SYSID, 1,
                                     on_mission_changed=self.changes.append, clock=self.clock,
                                     on_fence_changed=self.fences.append, on_rally_changed=self.rallies.append)


@pytest.fixture
def fh(tmp_path):
    return FenceHarness(tmp_path / "state")


# --- upload, download, clear -----------------------------------------------------------------


@pytest.mark.parametrize("as_float", [False, True])
def test_fence_upload_and_download_round_trip(fh, as_float):
    fence = fence_list()
    replies = typed_upload(fh, fence, FENCE, as_float=as_float)
    kinds = "MISSION_REQUEST" if as_float else "MISSION_REQUEST_INT"
    assert [r[0] for r in requests(replies)] == ["MISSION_REQUEST_INT"] + [kinds] * 5  # mirrors a float uploader
    (ack,) = acks(replies)
    assert (ack.type, ack.mission_type, opaque_id_of(ack)) == (M.MAV_MISSION_ACCEPTED, FENCE, fh.proto.list_id(FENCE))
    # float32 latitudes are only good to ~0.5 m near -35 deg; MISSION_ITEM_INT keeps the items exact
    assert as_float or fh.proto.items(FENCE) == fence
    assert len(fh.proto.fence.polygons) == 1 and len(fh.proto.fence.circles) == 1
    assert fh.fences[-1] is fh.proto.fence and fh.changes == []  # the mission callback is not called
    count, *items = typed_download(fh, FENCE, as_float=as_float)
    assert count.count == 6 and opaque_id_of(count) == fh.proto.list_id(FENCE)
    assert [(i.get_type(), i.command, i.mission_type) for i in items] == [
        ("MISSION_ITEM" if as_float else "MISSION_ITEM_INT", c, FENCE) for c in (5001,) * 4 + (5004, 5000)]
    if as_float:
        assert items[0].x == pytest.approx(fence.items[0].x / 1e7, abs=1e-5)  # 1e-5 deg = 1.1 m
    else:
        assert [(i.x, i.y, i.param1) for i in items] == [(f.x, f.y, f.param1) for f in fence.items]
    assert fh.proto.state is TransferState.IDLE


def test_rally_upload_download_and_clear(fh):
    rally = rally_list()
    (ack,) = acks(typed_upload(fh, rally, RALLY))
    assert (ack.type, ack.mission_type) == (M.MAV_MISSION_ACCEPTED, RALLY)
    assert [(round(p.alt, 1), p.relative) for p in fh.proto.rally] == [(10.0, True), (15.0, True)]
    assert fh.rallies[-1] == fh.proto.rally
    count, *items = typed_download(fh, RALLY)
    assert count.count == 2 and [i.command for i in items] == [5100, 5100]
    fh.feed(M.MAVLink_mission_clear_all_message(SYSID, 1, RALLY))
    (ack,) = acks(fh.take())
    assert (ack.type, ack.mission_type) == (M.MAV_MISSION_ACCEPTED, RALLY)
    assert fh.proto.rally == () and fh.rallies[-1] == ()


def test_the_three_lists_are_independent_and_clear_all_clears_them(fh):
    upload(fh, square())
    typed_upload(fh, fence_list(), FENCE)
    typed_upload(fh, rally_list(), RALLY)
    fh.feed(M.MAVLink_mission_clear_all_message(SYSID, 1, FENCE))
    fh.take()
    assert fh.proto.fence.is_empty and len(fh.proto.mission) == 5 and len(fh.proto.rally) == 2
    typed_upload(fh, fence_list(), FENCE)
    fh.feed(M.MAVLink_mission_clear_all_message(SYSID, 1, M.MAV_MISSION_TYPE_ALL))
    (ack,) = acks(fh.take())
    assert ack.type == M.MAV_MISSION_ACCEPTED
    assert len(fh.proto.mission) == 0 and fh.proto.fence.is_empty and fh.proto.rally == ()
    assert fh.changes[-1] == Mission() and fh.fences[-1] == Fence() and fh.rallies[-1] == ()


def test_fence_and_rally_persist_across_restart(fh, tmp_path):
    fence, rally = fence_list(), rally_list()
    typed_upload(fh, fence, FENCE)
    typed_upload(fh, rally, RALLY)
    assert (tmp_path / "state" / FENCE_FILE).is_file() and (tmp_path / "state" / RALLY_FILE).is_file()
    again = FenceHarness(tmp_path / "state")
    assert again.proto.items(FENCE) == fence and again.proto.items(RALLY) == rally
    assert again.proto.fence == fh.proto.fence and again.proto.rally == fh.proto.rally
    assert again.proto.list_id(FENCE) == fence.opaque_id and again.proto.load_error == ""


def test_a_stored_fence_that_no_longer_validates_starts_empty(tmp_path):
    h = FenceHarness(tmp_path / "state")
    typed_upload(h, fence_list(), FENCE)
    doc = json.loads((tmp_path / "state" / FENCE_FILE).read_text())
    doc["items"] = doc["items"][:3]  # an open polygon, edited by hand
    (tmp_path / "state" / FENCE_FILE).write_text(json.dumps(doc))
    again = FenceHarness(tmp_path / "state")
    assert again.proto.fence.is_empty and "stored geofence item 0 invalid: MAV_MISSION_INVALID" in again.proto.load_error


# --- errors: the stored fence stays untouched ---------------------------------------------------


def _with(items: Mission, seq: int, **changes) -> Mission:
    return Mission(tuple(it.replace(**changes) if it.seq == seq else it for it in items.items))


@pytest.mark.parametrize("bad, code, text", [
    (_with(fence_list(), 2, param1=5.0), M.MAV_MISSION_INVALID_PARAM1, "Fence item 2: vertex count 5, its polyg"),
    (_with(fence_list(), 3, command=5003, param1=10.0), M.MAV_MISSION_INVALID, "Fence item 0: open inclusion polygon"),
    (_with(fence_list(), 4, param1=-3.0), M.MAV_MISSION_INVALID_PARAM1, "Fence item 4: circle radius -3 m"),
    (_with(fence_list(), 1, frame=1), M.MAV_MISSION_UNSUPPORTED_FRAME, "Fence item 1: frame 1 not supported"),
    (_with(fence_list(), 0, x=91 * 10**7), M.MAV_MISSION_INVALID_PARAM5_X, "Fence item 0: latitude 91 not in"),
    (_with(fence_list(), 5, command=16), M.MAV_MISSION_UNSUPPORTED, "Fence item 5: command 16 is not a fence"),
])
def test_bad_fence_gets_its_error_and_the_old_fence_stays(fh, tmp_path, bad, code, text):
    good = fence_list()
    typed_upload(fh, good, FENCE)
    stored = (tmp_path / "state" / FENCE_FILE).read_bytes()
    n_calls = len(fh.fences)
    replies = typed_upload(fh, bad, FENCE)
    (ack,) = acks(replies)
    assert (ack.type, ack.mission_type) == (code, FENCE)
    texts = [m.text for m in replies if m.get_type() == "STATUSTEXT"]
    assert texts and texts[0].startswith(text), texts
    assert fh.proto.items(FENCE) == good and len(fh.fences) == n_calls
    assert (tmp_path / "state" / FENCE_FILE).read_bytes() == stored


def test_bad_rally_item_refused(fh):
    typed_upload(fh, rally_list(), RALLY)
    bad = _with(rally_list(), 1, command=5001, param1=3.0)
    (ack,) = acks(typed_upload(fh, bad, RALLY))
    assert ack.type == M.MAV_MISSION_UNSUPPORTED and len(fh.proto.rally) == 2


def test_fence_commands_in_a_mission_upload_are_refused(fh):
    bad = Mission(tuple(it.replace(mission_type=0) for it in fence_list().items))
    (ack,) = acks(upload(fh, bad))
    assert ack.type == M.MAV_MISSION_UNSUPPORTED and len(fh.proto.mission) == 0


# --- several ground stations -----------------------------------------------------------------


def test_second_uploader_of_any_type_denied_until_the_first_ends_or_times_out(fh):
    fence, rally = fence_list(), rally_list()
    upload(fh, square())
    # QGC starts a fence upload and sends 2 of 6 items
    fh.feed(M.MAVLink_mission_count_message(SYSID, 1, 6, FENCE), QGC, "udp:14550")
    for seq in range(2):
        fh.take()
        fh.feed(to_int_message(fence.items[seq], SYSID, 1), QGC, "udp:14550")
    fh.take()
    # MAVSDK on another link tries rally, mission and fence uploads and a clear: all denied, nothing changes
    for mt in (RALLY, 0, FENCE):
        fh.feed(M.MAVLink_mission_count_message(SYSID, 1, 2, mt), MAVSDK, "udp:14540")
    fh.feed(M.MAVLink_mission_clear_all_message(SYSID, 1, M.MAV_MISSION_TYPE_ALL), MAVSDK, "udp:14540")
    assert [(a.type, a.mission_type) for a in acks(fh.take())] == [
        (M.MAV_MISSION_DENIED, RALLY), (M.MAV_MISSION_DENIED, 0), (M.MAV_MISSION_DENIED, FENCE),
        (M.MAV_MISSION_DENIED, M.MAV_MISSION_TYPE_ALL)]
    assert len(fh.proto.mission) == 5 and fh.proto.rally == ()
    # ... while QGC finishes its fence
    for seq in range(2, 6):
        fh.feed(to_int_message(fence.items[seq], SYSID, 1), QGC, "udp:14550")
    assert acks(fh.take())[-1].type == M.MAV_MISSION_ACCEPTED and fh.proto.items(FENCE) == fence
    # now MAVSDK may upload
    assert acks(typed_upload(fh, rally, RALLY, MAVSDK, "udp:14540"))[-1].type == M.MAV_MISSION_ACCEPTED
    # an abandoned upload blocks others only until it times out (6 requests 250 ms apart)
    fh.feed(M.MAVLink_mission_count_message(SYSID, 1, 6, FENCE), QGC, "udp:14550")
    fh.take()
    fh.feed(M.MAVLink_mission_count_message(SYSID, 1, 2, RALLY), MAVSDK, "udp:14540")
    assert acks(fh.take())[0].type == M.MAV_MISSION_DENIED
    for _ in range(6):
        fh.advance(0.26)
    assert acks(fh.take())[-1].type == M.MAV_MISSION_OPERATION_CANCELLED
    assert acks(typed_upload(fh, rally, RALLY, MAVSDK, "udp:14540"))[-1].type == M.MAV_MISSION_ACCEPTED
    assert fh.proto.items(FENCE) == fence and len(fh.proto.mission) == 5 and fh.proto.counters["denied"] == 5


def test_downloads_of_different_types_by_two_partners_at_once(fh):
    typed_upload(fh, fence_list(), FENCE)
    typed_upload(fh, rally_list(), RALLY)
    fh.feed(M.MAVLink_mission_request_list_message(SYSID, 1, FENCE), QGC)
    fh.feed(M.MAVLink_mission_request_list_message(SYSID, 1, RALLY), MAVSDK)
    assert [(c.count, c.mission_type) for c in fh.take()] == [(6, FENCE), (2, RALLY)]
    fh.feed(M.MAVLink_mission_request_int_message(SYSID, 1, 1, RALLY), MAVSDK)
    fh.feed(M.MAVLink_mission_request_int_message(SYSID, 1, 5, FENCE), QGC)
    a, b = fh.take()
    assert (a.command, a.seq, a.mission_type) == (5100, 1, RALLY) and (b.command, b.seq) == (5000, 5)


# --- real processes --------------------------------------------------------------------------


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _start(state_dir: Path, ports: list[int]):
    from quadsim.launcher import VehicleProcesses, VehicleStartError

    for instance in range(150, 170):
        vp = VehicleProcesses(instance=instance, speedup=1.0, default_links=False, ready_timeout=60.0,
                              state_dir=state_dir, out=[f"udpout:127.0.0.1:{p}" for p in ports], announce=None)
        try:
            vp.start()
            return vp
        except VehicleStartError as exc:
            if "in use" in str(exc):
                continue
            raise
    pytest.skip("no free instance in 150..169")


class RawGcs:
    """A pymavlink ground station on its own link (its own port), for hand-driven protocol exchanges."""

    def __init__(self, port: int, sysid: int, source_system: int, source_component: int = 190) -> None:
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=source_system,
                                               source_component=source_component)
        self.conn.mav = M.MAVLink(self.conn, srcSystem=source_system, srcComponent=source_component)
        self.sysid = sysid

    def wait(self, types, timeout: float = 5.0, pred=lambda m: True):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            m = self.conn.recv_match(type=types, blocking=True, timeout=0.2)
            if m is not None and pred(m):
                return m
        raise AssertionError(f"no {types} within {timeout} s")

    def close(self) -> None:
        self.conn.close()


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    """A running vehicle with two extra links: a hand-driven pymavlink GCS (A) and a quadsim GroundStation (B)."""
    from quadsim.gcs import GroundStation

    tmp = tmp_path_factory.mktemp("fence_pair")
    pa, pb = _free_udp_port(), _free_udp_port()
    vp = _start(tmp / "state", [pa, pb])
    a = RawGcs(pa, vp.sysid, 250)
    b = GroundStation(f"udpin:127.0.0.1:{pb}", vp.sysid, source_system=254, source_component=191)
    try:
        b.wait_heartbeat(30.0)
        a.wait("HEARTBEAT", 30.0)
        yield vp, a, b, tmp / "state"
    finally:
        a.close()
        b.close()
        vp.stop()


def test_qgc_plan_upload_order_then_download(pair, tmp_path):
    """QGroundControl's Plan upload: mission, then fence, then rally, each a full transfer (planfile + gcs)."""
    from quadsim.planfile import Geofence, FenceCircle, FencePolygon, Plan, RallyPoint, save_plan
    from autopilot.mission import load_wpl

    vp, _, b, state = pair
    h = vp.home
    corner = [h.to_geodetic((n, e, 0.0))[:2] for n, e in ((-60, -60), (60, -60), (60, 60), (-60, 60))]
    plan = Plan(load_wpl(Path(__file__).resolve().parents[1] / "missions" / "square.txt"),
                Geofence((FencePolygon(tuple(corner), True),), (FenceCircle(h.to_geodetic((30, 30, 0))[:2], 4.0, False),)),
                (RallyPoint(*h.to_geodetic((25, 0, 0))[:2], 12.0, 3),), (h.lat, h.lon, h.alt))
    path = tmp_path / "qgc.plan"
    save_plan(plan, path)
    t0 = time.monotonic()
    result = vp.gcs.upload_plan(path)
    wall = time.monotonic() - t0
    assert (result.mission_items, result.fence_items, result.rally_items, result.refused) == (6, 5, 1, ())
    got = b.download_plan()  # another ground station reads back what is stored
    assert len(got.mission) == 6 and len(got.fence.polygons) == 1 and len(got.fence.circles) == 1
    assert [round(v, 7) for v in got.fence.polygons[0].vertices[0]] == [round(v, 7) for v in corner[0]]
    assert len(got.rally) == 1 and got.rally[0].alt == pytest.approx(12.0)
    assert json.loads((state / FENCE_FILE).read_text())["items"][4][2] == 5004
    print(f"QGC-order plan upload (6 + 5 + 1 items): {wall * 1000:.0f} ms wall")


def test_fence_errors_over_the_wire_leave_the_stored_fence(pair):
    from quadsim.gcs import MissionUploadError

    vp, _, b, _ = pair
    good = fence_list(vp.home)
    b.upload_items(good.items, FENCE)
    open_polygon = good.items[:3] + (good.items[4].replace(seq=3),)
    for bad, code in ((open_polygon, M.MAV_MISSION_INVALID),
                      (_with(good, 1, param1=3.0).items, M.MAV_MISSION_INVALID_PARAM1),
                      (_with(good, 4, frame=1).items, M.MAV_MISSION_UNSUPPORTED_FRAME)):
        with pytest.raises(MissionUploadError) as exc:
            b.upload_items(bad, FENCE)
        assert exc.value.result == code
        assert b.download_items(FENCE) == good.items
    # legacy float MISSION_ITEM download of the same fence (as MAVProxy's fence module reads it)
    a = pair[1]
    a.conn.mav.mission_request_list_send(vp.sysid, 1, FENCE)
    count = a.wait("MISSION_COUNT", pred=lambda m: m.mission_type == FENCE)
    items = []
    for seq in range(count.count):
        a.conn.mav.mission_request_send(vp.sysid, 1, seq, FENCE)
        items.append(a.wait("MISSION_ITEM", pred=lambda m, s=seq: m.seq == s))
    a.conn.mav.mission_ack_send(vp.sysid, 1, M.MAV_MISSION_ACCEPTED, FENCE)
    assert [i.command for i in items] == [5001] * 4 + [5004, 5000]
    assert items[4].x == pytest.approx(good.items[4].x / 1e7, abs=4e-6)  # float32: 3.8e-6 deg steps at 35 deg


def test_two_concurrent_uploaders_and_parameter_echo(pair):
    from quadsim.gcs import MissionUploadError

    vp, a, b, _ = pair
    fence, rally = fence_list(vp.home), rally_list(vp.home)
    b.upload_items(rally.items, RALLY)
    # A starts a fence upload and stalls after the first request
    a.conn.mav.mission_count_send(vp.sysid, 1, len(fence), FENCE)
    req = a.wait(["MISSION_REQUEST_INT", "MISSION_REQUEST"], pred=lambda m: m.mission_type == FENCE)
    assert req.seq == 0
    a.conn.mav.send(to_int_message(fence.items[0], vp.sysid, 1))
    a.wait(["MISSION_REQUEST_INT"], pred=lambda m: m.seq == 1)
    t_denied = time.monotonic()
    with pytest.raises(MissionUploadError) as exc:  # B's rally upload meanwhile: busy
        b.upload_items(rally_list(vp.home).items[:1], RALLY)
    deny_wall = time.monotonic() - t_denied
    assert exc.value.result == M.MAV_MISSION_DENIED and deny_wall < 1.0
    with pytest.raises(MissionUploadError) as exc:  # and its mission upload too
        b.upload_items(square().items, 0)
    assert exc.value.result == M.MAV_MISSION_DENIED
    # A completes; its fence is stored, B's rally points are untouched
    for seq in range(1, len(fence)):
        a.conn.mav.send(to_int_message(fence.items[seq], vp.sysid, 1))
        if seq < len(fence) - 1:
            a.wait(["MISSION_REQUEST_INT"], pred=lambda m, s=seq: m.seq == s + 1)
    ack = a.wait("MISSION_ACK", pred=lambda m: m.mission_type == FENCE)
    assert ack.type == M.MAV_MISSION_ACCEPTED
    assert b.download_items(FENCE) == fence.items and b.download_items(RALLY) == rally.items
    # A stalls again and gives up: B is let in once the upload has timed out
    a.conn.mav.mission_count_send(vp.sysid, 1, 2, RALLY)
    a.wait(["MISSION_REQUEST_INT"], pred=lambda m: m.mission_type == RALLY)
    t0 = time.monotonic()
    while True:
        try:
            b.upload_items(rally.items[:1], RALLY, timeout_wall=0.3, retries=2)
            break
        except MissionUploadError as exc:
            assert exc.result == M.MAV_MISSION_DENIED and time.monotonic() - t0 < 5.0
            time.sleep(0.2)
    waited = time.monotonic() - t0
    cancel = a.wait("MISSION_ACK", pred=lambda m: m.mission_type == RALLY)
    assert cancel.type == M.MAV_MISSION_OPERATION_CANCELLED
    assert 1.0 < waited < 4.0, waited
    assert len(b.download_items(RALLY)) == 1 and b.download_items(FENCE) == fence.items
    print(f"busy: second uploader's MISSION_COUNT answered DENIED in {deny_wall * 1000:.0f} ms; "
          f"second uploader admitted {waited:.2f} s after the first stalled")
    # a parameter set by B is echoed to A's link (PARAM_VALUE is broadcast on every link)
    assert b.set_param("MPC_XY_CRUISE", 4.5) == pytest.approx(4.5)
    echo = a.wait("PARAM_VALUE", 5.0, pred=lambda m: m.param_id == "MPC_XY_CRUISE")
    assert echo.param_value == pytest.approx(4.5) and echo.get_srcSystem() == vp.sysid
    b.set_param("MPC_XY_CRUISE", 3.0)


def test_fence_and_rally_survive_an_autopilot_restart(tmp_path):
    port = _free_udp_port()
    vp = _start(tmp_path / "state", [port])
    try:
        fence, rally = fence_list(vp.home), rally_list(vp.home)
        vp.gcs.upload_items(fence.items, FENCE)
        vp.gcs.upload_items(rally.items, RALLY)
    finally:
        vp.stop()
    vp = _start(tmp_path / "state", [port])
    try:
        assert vp.gcs.download_items(FENCE) == fence.items and vp.gcs.download_items(RALLY) == rally.items
    finally:
        vp.stop()


@pytest.mark.timeout(120)
def test_mavsdk_geofence_plugin_upload(tmp_path):
    """MAVSDK's Geofence plugin: upload_geofence with a polygon and a circle, download_geofence back."""
    pytest.importorskip("mavsdk.asyncio")
    port = _free_udp_port()
    vp = _start(tmp_path / "state", [port])
    try:
        t0 = time.monotonic()
        cmd = [sys.executable, str(CLIENT_SCRIPTS / "mavsdk_geofence.py"), "--url", f"udpin://127.0.0.1:{port}",
               "--lat", repr(vp.home.lat), "--lon", repr(vp.home.lon)]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=90)
        out = proc.stdout + proc.stderr
        events = {e["event"]: e for e in (json.loads(l[3:]) for l in out.splitlines() if l.startswith("@@ "))}
        context = "\n" + "\n".join(out.splitlines()[-30:])
        assert proc.returncode == 0 and "done" in events, context
        items = vp.gcs.download_items(FENCE)
        assert [it.command for it in items] == [5001] * 4 + [5004], context
        assert all(it.param1 == 4.0 for it in items[:4]) and items[4].param1 == pytest.approx(7.5), context
        fence = Fence.from_items(items).localize(vp.home)
        assert fence.contains((0, 0), 5) and not fence.contains((0, 45), 5) and not fence.contains((20, 0), 5)
        down = events["downloaded"]
        assert down["polygons"] == [[4, "INCLUSION"]] and down["circles"] == [[7.5, "EXCLUSION"]], context
        print(f"MAVSDK geofence upload + download: {events['uploaded']['seconds']:.3f} s upload, "
              f"{time.monotonic() - t0:.1f} s wall in all")
    finally:
        vp.stop()
