"""Tests of the vehicle side of the MAVLink mission protocol (autopilot.mavlink.mission_protocol).

Every message goes through real MAVLink 2 bytes: the ground station's messages are packed with its
own identity and decoded by the vehicle's parser, and everything the protocol sends is packed as
the vehicle and decoded by the ground station's parser. Time is a fake wall clock.
"""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.mavlink.mission_protocol import (
    MISSION_FILE,
    MissionCurrentMessage,
    MissionProtocol,
    TransferState,
    opaque_id_of,
)
from autopilot.mission import INT32_MAX, Mission, MissionItem, item_position_ned, to_float_message, to_int_message
from autopilot.storage import StateDir
from quadcore.frames import DEFAULT_HOME

M = mavlink
HOME = DEFAULT_HOME
SYSID = 3
QGC = (255, 190)
MAVPROXY = (255, 230)
MAVSDK = (245, 190)


class Clock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


class Harness:
    """The protocol with fake links: every sent message is recorded as the ground station decodes it."""

    def __init__(self, state_dir, capacity: int = 1000, on_set_current=None) -> None:
        self.clock = Clock()
        self.sent: list[tuple[object, object]] = []
        self.broadcasts: list[object] = []
        self.changes: list[Mission] = []
        self._vehicle_out = M.MAVLink(None, srcSystem=SYSID, srcComponent=1)
        self._vehicle_in = M.MAVLink(None)
        self._gcs_in = M.MAVLink(None)
        self.storage = StateDir(state_dir)
        self.proto = MissionProtocol(
            self.storage, self._send, self._broadcast, SYSID, 1, on_mission_changed=self.changes.append,
            on_set_current=on_set_current, capacity=capacity, clock=self.clock,
        )

    def _send(self, msg, link) -> None:
        self.sent.append((self._gcs_in.decode(bytearray(msg.pack(self._vehicle_out))), link))

    def _broadcast(self, msg) -> None:
        self.broadcasts.append(self._gcs_in.decode(bytearray(msg.pack(self._vehicle_out))))

    def feed(self, msg, who=QGC, link="udp:14550") -> bool:
        """A ground-station message as the vehicle receives it."""
        gcs = M.MAVLink(None, srcSystem=who[0], srcComponent=who[1])
        return self.proto.handle(self._vehicle_in.decode(bytearray(msg.pack(gcs))), link)

    def take(self) -> list:
        out = [m for m, _ in self.sent]
        self.sent.clear()
        return out

    def advance(self, dt: float) -> None:
        self.clock.t += dt
        self.proto.tick()


@pytest.fixture
def h(tmp_path):
    return Harness(tmp_path / "state")


def geo(seq, command, frame, n, e, z, p=(0.0, 1.0, 0.0, 0.0)) -> MissionItem:
    lat, lon, _ = HOME.to_geodetic((n, e, 0.0))
    return MissionItem(seq, frame, command, int(seq == 0), 1, *p, round(lat * 1e7), round(lon * 1e7), z)


def square(z: float = 5.0, frame: int = 3) -> Mission:
    return Mission((
        geo(0, 22, frame, 0, 0, z, (15.0, 0, 0, math.nan)),
        geo(1, 16, frame, 20, 0, z), geo(2, 16, frame, 20, 20, z), geo(3, 16, frame, 0, 20, z),
        geo(4, 21, frame, 0, 0, 0.0, (0, 0, 0, math.nan)),
    ))


def upload(h: Harness, mission: Mission, who=QGC, link="udp:14550", as_float: bool = False) -> list:
    """Drive a whole upload the way QGC does (answer every request); returns all vehicle replies."""
    h.feed(M.MAVLink_mission_count_message(SYSID, 1, len(mission), 0), who, link)
    replies = []
    for _ in range(3 * len(mission) + 3):
        out = h.take()
        replies += out
        reqs = [m for m in out if m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST")]
        if not reqs:
            break
        item = mission.items[reqs[-1].seq]
        conv = to_float_message if as_float else to_int_message
        h.feed(conv(item, SYSID, 1), who, link)
    return replies


def acks(msgs) -> list:
    return [m for m in msgs if m.get_type() == "MISSION_ACK"]


def requests(msgs) -> list:
    return [(m.get_type(), m.seq) for m in msgs if m.get_type().startswith("MISSION_REQUEST")]


# --- upload ----------------------------------------------------------------------------------


@pytest.mark.parametrize("frame", [0, 1, 3, 5, 6])
def test_upload_int_items_in_every_frame(h, frame):
    if frame == 1:
        mission = Mission((
            MissionItem(0, 1, 22, 1, 1, 0, 0, 0, 0, INT32_MAX, INT32_MAX, -5.0),
            MissionItem(1, 1, 16, 0, 1, 1, 1, 0, 0, 200000, 100000, -5.0),
            MissionItem(2, 1, 21, 0, 1, 0, 0, 0, 0, 0, 0, 0.0),
        ))
        target = [20.0, 10.0, -5.0]
    else:
        z = HOME.alt + 5.0 if frame in (0, 5) else 5.0  # frames 0/5 are AMSL, 3/6 above home
        mission = Mission((geo(0, 22, frame, 0, 0, z), geo(1, 16, frame, 20, 10, z), geo(2, 21, frame, 0, 0, 0.0)))
        target = [20.0, 10.0, -5.0]
    replies = upload(h, mission)
    assert requests(replies) == [("MISSION_REQUEST_INT", 0), ("MISSION_REQUEST_INT", 1), ("MISSION_REQUEST_INT", 2)]
    (ack,) = acks(replies)
    assert (ack.type, ack.mission_type, ack.target_system, ack.target_component) == (0, 0, 255, 190)
    assert opaque_id_of(ack) == mission.opaque_id != 0
    assert h.proto.mission.items == mission.items and h.changes == [h.proto.mission]
    np.testing.assert_allclose(item_position_ned(h.proto.mission.items[1], HOME), target, atol=0.012)
    assert h.proto.state is TransferState.IDLE


def test_upload_with_mission_frame_items_and_mavsdk_nans(h):
    # MAVSDK: frame 6 items, DO_CHANGE_SPEED and RTL in MAV_FRAME_MISSION with NaN params.
    mission = Mission((
        MissionItem(0, 6, 22, 1, 1, math.nan, math.nan, math.nan, math.nan, INT32_MAX, INT32_MAX, 4.0),
        MissionItem(1, 2, 178, 0, 1, 1, 3.0, -1, 0, 0, 0, math.nan),
        geo(2, 16, 6, 10, 0, 4.0, (0.5, 1.0, 0, math.nan)),
        MissionItem(3, 2, 20, 0, 1, math.nan, math.nan, math.nan, math.nan, 0, 0, math.nan),
    ))
    (ack,) = acks(upload(h, mission, who=MAVSDK))
    assert ack.type == M.MAV_MISSION_ACCEPTED and (ack.target_system, ack.target_component) == MAVSDK
    assert h.proto.mission.opaque_id == mission.opaque_id


def test_upload_frame3_scaled_inside_mission_item_int_like_qgc_and_mavproxy(h):
    mission = square(frame=3)
    replies = upload(h, mission, who=MAVPROXY)
    assert acks(replies)[0].type == M.MAV_MISSION_ACCEPTED
    wp = h.proto.mission.items[2]
    assert (wp.frame, wp.x) == (3, mission.items[2].x) and abs(wp.x) > 10**8  # degE7, not degrees
    np.testing.assert_allclose(item_position_ned(wp, HOME), [20, 20, -5], atol=0.012)


def test_upload_float_items_mirrors_the_request_type(h):
    mission = square(frame=3)
    replies = upload(h, mission, as_float=True)
    # The first request is always MISSION_REQUEST_INT; after a float answer the vehicle mirrors it.
    assert requests(replies) == [("MISSION_REQUEST_INT", 0)] + [("MISSION_REQUEST", s) for s in range(1, 5)]
    assert acks(replies)[0].type == M.MAV_MISSION_ACCEPTED
    # float32 latitude has ~2 m resolution at 35 deg: compare positions, not integers
    for got, want in zip(_ned(h.proto.mission), _ned(mission)):
        np.testing.assert_allclose(got[:2], want[:2], atol=2.5)


def test_upload_float_items_in_local_frame(h):
    mission = Mission((
        MissionItem(0, 1, 22, 1, 1, 0, 0, 0, 0, 0, 0, -3.0),
        MissionItem(1, 1, 16, 0, 1, 0, 1, 0, 0, 123400, -56700, -3.0),
    ))
    upload(h, mission, as_float=True)
    np.testing.assert_allclose(item_position_ned(h.proto.mission.items[1], HOME), [12.34, -5.67, -3.0], atol=1e-4)


def test_mavsdk_nack_of_request_type_switches_once(h):
    h.feed(M.MAVLink_mission_count_message(SYSID, 1, 2, 0), MAVSDK)
    assert requests(h.take()) == [("MISSION_REQUEST_INT", 0)]
    h.feed(M.MAVLink_mission_ack_message(SYSID, 1, M.MAV_MISSION_UNSUPPORTED, 0), MAVSDK)
    assert requests(h.take()) == [("MISSION_REQUEST", 0)]
    h.feed(M.MAVLink_mission_ack_message(SYSID, 1, M.MAV_MISSION_UNSUPPORTED, 0), MAVSDK)
    assert h.take() == [] and h.proto.state is TransferState.IDLE


def test_count_zero_clears(h):
    upload(h, square())
    h.feed(M.MAVLink_mission_count_message(SYSID, 1, 0, 0))
    (ack,) = acks(h.take())
    assert ack.type == M.MAV_MISSION_ACCEPTED and len(h.proto.mission) == 0 and len(h.changes[-1]) == 0


def test_out_of_order_and_duplicate_items_are_re_requested_never_nacked(h):
    mission = square()
    h.feed(M.MAVLink_mission_count_message(SYSID, 1, 5, 0))
    h.take()
    h.feed(to_int_message(mission.items[1], SYSID, 1))  # ahead of sequence
    assert requests(h.take()) == [("MISSION_REQUEST_INT", 0)]
    h.feed(to_int_message(mission.items[0], SYSID, 1))
    assert requests(h.take()) == [("MISSION_REQUEST_INT", 1)]
    h.feed(to_int_message(mission.items[0], SYSID, 1))  # duplicate right away: our request 1 is in flight
    assert h.take() == []
    h.clock.t += 0.2
    h.feed(to_int_message(mission.items[0], SYSID, 1))  # duplicate later: ask for 1 again
    assert requests(h.take()) == [("MISSION_REQUEST_INT", 1)]
    for seq in range(1, 5):
        h.feed(to_int_message(mission.items[seq], SYSID, 1))
    out = h.take()
    assert [a.type for a in acks(out)] == [M.MAV_MISSION_ACCEPTED]
    assert h.proto.mission.items == mission.items
    assert h.proto.counters["out_of_sequence"] == 3


def test_lost_final_ack_is_sent_again_for_a_repeated_last_item(h):
    mission = square()
    upload(h, mission)
    h.feed(to_int_message(mission.items[-1], SYSID, 1))
    (ack,) = acks(h.take())
    assert ack.type == M.MAV_MISSION_ACCEPTED and opaque_id_of(ack) == mission.opaque_id
    assert len(h.changes) == 1


# --- errors leave the stored mission as it was ----------------------------------------------


def _bad(item: MissionItem, **changes) -> MissionItem:
    return item.replace(**changes)


@pytest.mark.parametrize(
    "make_bad, code",
    [
        (lambda it: _bad(it, frame=10), M.MAV_MISSION_UNSUPPORTED_FRAME),
        (lambda it: _bad(it, frame=11), M.MAV_MISSION_UNSUPPORTED_FRAME),
        (lambda it: _bad(it, command=31000), M.MAV_MISSION_UNSUPPORTED),
        (lambda it: _bad(it, x=INT32_MAX), M.MAV_MISSION_INVALID_PARAM5_X),  # NaN latitude
        (lambda it: _bad(it, y=round(181.0 * 1e7)), M.MAV_MISSION_INVALID_PARAM6_Y),
        (lambda it: _bad(it, z=math.nan), M.MAV_MISSION_INVALID_PARAM7),
        (lambda it: _bad(it, param2=-1.0), M.MAV_MISSION_INVALID_PARAM2),
    ],
)
def test_invalid_item_nacked_with_its_code_and_previous_mission_kept(h, tmp_path, make_bad, code):
    old = square(z=7.0)
    upload(h, old)
    h.changes.clear()
    new = square(z=9.0)
    bad_items = list(new.items)
    bad_items[2] = make_bad(bad_items[2])
    replies = upload(h, Mission(tuple(bad_items)))
    assert requests(replies) == [("MISSION_REQUEST_INT", s) for s in range(3)]  # nothing after the bad item
    (ack,) = acks(replies)
    assert ack.type == code and (ack.target_system, ack.target_component) == QGC
    texts = [m.text for m in replies if m.get_type() == "STATUSTEXT"]
    assert texts and texts[0].startswith("Item 2: ")
    assert h.proto.mission.opaque_id == old.opaque_id and h.changes == []
    assert h.proto.state is TransferState.IDLE
    restarted = MissionProtocol(StateDir(tmp_path / "state"), lambda m, l: None, lambda m: None, SYSID)
    assert restarted.mission == h.proto.mission


def test_invalid_float_latitude_nacked(h):
    upload(h, square(z=7.0))
    h.feed(M.MAVLink_mission_count_message(SYSID, 1, 2, 0))
    h.take()
    h.feed(M.MAVLink_mission_item_message(SYSID, 1, 0, 3, 16, 1, 1, 0, 1, 0, 0, math.nan, 149.0, 5.0))
    assert [a.type for a in acks(h.take())] == [M.MAV_MISSION_INVALID_PARAM5_X]
    assert h.proto.mission.items[0].z == 7.0


def test_do_jump_to_missing_item_checked_on_the_whole_mission(h):
    items = list(square().items)
    items.insert(4, MissionItem(4, 2, 177, 0, 1, 9, 1, 0, 0, 0, 0, 0))
    items[5] = items[5].replace(seq=5)
    replies = upload(h, Mission(tuple(items)))
    assert len(requests(replies)) == 6  # every item was accepted on its own
    assert [a.type for a in acks(replies)] == [M.MAV_MISSION_INVALID_PARAM1]
    assert len(h.proto.mission) == 0


def test_no_space_answered_immediately(tmp_path):
    h = Harness(tmp_path / "s", capacity=5)
    h.feed(M.MAVLink_mission_count_message(SYSID, 1, 6, 0))
    out = h.take()
    assert requests(out) == [] and [a.type for a in acks(out)] == [M.MAV_MISSION_NO_SPACE]
    assert acks(upload(h, square()))[0].type == M.MAV_MISSION_ACCEPTED  # 5 items fit


def test_upload_abandoned_half_way_times_out_and_keeps_the_mission(h):
    old = square(z=7.0)
    upload(h, old)
    new = square(z=9.0)
    h.feed(M.MAVLink_mission_count_message(SYSID, 1, 5, 0))
    h.take()
    h.feed(to_int_message(new.items[0], SYSID, 1))
    h.feed(to_int_message(new.items[1], SYSID, 1))
    assert requests(h.take()) == [("MISSION_REQUEST_INT", 1), ("MISSION_REQUEST_INT", 2)]
    h.advance(0.2)
    assert h.take() == []  # 250 ms item time-out not reached
    resent = []
    for _ in range(5):
        h.advance(0.26)
        resent += h.take()
    assert requests(resent) == [("MISSION_REQUEST_INT", 2)] * 5
    h.advance(0.26)
    (ack,) = acks(h.take())
    assert ack.type == M.MAV_MISSION_OPERATION_CANCELLED
    assert h.proto.state is TransferState.IDLE and h.proto.mission.opaque_id == old.opaque_id
    h.feed(to_int_message(new.items[2], SYSID, 1))  # a late item is ignored
    assert h.take() == [] and h.proto.mission.opaque_id == old.opaque_id


def test_second_uploader_is_denied_while_the_first_continues(h):
    first, second = square(z=7.0), square(z=9.0)
    h.feed(M.MAVLink_mission_count_message(SYSID, 1, 5, 0), QGC, "udp:14550")
    h.take()
    h.feed(to_int_message(first.items[0], SYSID, 1), QGC, "udp:14550")
    h.take()
    h.feed(M.MAVLink_mission_count_message(SYSID, 1, 5, 0), MAVSDK, "udp:14540")
    h.feed(M.MAVLink_mission_clear_all_message(SYSID, 1, 0), MAVSDK, "udp:14540")
    h.feed(to_int_message(second.items[1], SYSID, 1), MAVSDK, "udp:14540")  # not its transfer: ignored
    out = h.sent[:]
    h.take()
    assert [(m.type, m.target_system, m.target_component, link) for m, link in out] == [
        (M.MAV_MISSION_DENIED, 245, 190, "udp:14540"), (M.MAV_MISSION_DENIED, 245, 190, "udp:14540")]
    # Same ids on another link are another partner too.
    h.feed(M.MAVLink_mission_count_message(SYSID, 1, 5, 0), QGC, "udp:14541")
    assert [a.type for a in acks(h.take())] == [M.MAV_MISSION_DENIED]
    for seq in range(1, 5):
        h.feed(to_int_message(first.items[seq], SYSID, 1), QGC, "udp:14550")
    assert acks(h.take())[-1].type == M.MAV_MISSION_ACCEPTED
    assert h.proto.mission.opaque_id == first.opaque_id
    assert h.proto.counters["denied"] == 3


def test_a_download_during_an_upload_gets_the_stored_mission(h):
    old, new = square(z=7.0), square(z=9.0)
    upload(h, old)
    h.feed(M.MAVLink_mission_count_message(SYSID, 1, 5, 0), QGC)
    h.take()
    h.feed(M.MAVLink_mission_request_list_message(SYSID, 1, 0), MAVPROXY)
    (count,) = h.take()
    assert count.get_type() == "MISSION_COUNT" and opaque_id_of(count) == old.opaque_id
    for seq in range(5):
        h.feed(to_int_message(new.items[seq], SYSID, 1), QGC)
    h.take()
    assert h.proto.mission.opaque_id == new.opaque_id
    # MAVProxy keeps reading the mission its MISSION_COUNT announced
    h.feed(M.MAVLink_mission_request_int_message(SYSID, 1, 1, 0), MAVPROXY)
    (item,) = h.take()
    assert item.z == 7.0


# --- persistence -----------------------------------------------------------------------------


def test_mission_persists_across_restart(h, tmp_path):
    mission = square()
    upload(h, mission)
    again = MissionProtocol(StateDir(tmp_path / "state"), lambda m, l: None, lambda m: None, SYSID)
    assert again.mission.items == mission.items and again.mission.opaque_id == mission.opaque_id
    assert again.load_error == ""


def test_unusable_stored_mission_starts_empty(tmp_path):
    sd = StateDir(tmp_path / "s")
    sd.save_json(MISSION_FILE, {"format": "quadsim-mission", "version": 1, "fields": [], "items": 3})
    p = MissionProtocol(sd, lambda m, l: None, lambda m: None, SYSID)
    assert len(p.mission) == 0 and "unreadable" in p.load_error
    (sd.path / MISSION_FILE).write_text("{not json")
    assert len(MissionProtocol(sd, lambda m, l: None, lambda m: None, SYSID).mission) == 0


# --- download --------------------------------------------------------------------------------


def test_download_int_and_float(h):
    mission = square()
    upload(h, mission)
    h.feed(M.MAVLink_mission_request_list_message(SYSID, 1, 0))
    (count,) = h.take()
    assert (count.get_type(), count.count, count.mission_type) == ("MISSION_COUNT", 5, 0)
    assert opaque_id_of(count) == mission.opaque_id
    h.feed(M.MAVLink_mission_request_int_message(SYSID, 1, 2, 0))
    (item,) = h.take()
    assert item.get_type() == "MISSION_ITEM_INT" and (item.target_system, item.target_component) == QGC
    assert (item.seq, item.frame, item.x, item.y, item.z) == (2, 3, mission.items[2].x, mission.items[2].y, 5.0)
    h.feed(M.MAVLink_mission_request_message(SYSID, 1, 2, 0))
    (fitem,) = h.take()
    assert fitem.get_type() == "MISSION_ITEM"
    assert fitem.x == pytest.approx(mission.items[2].x / 1e7, abs=3e-6)  # float32 on the wire
    h.feed(M.MAVLink_mission_ack_message(SYSID, 1, 0, 0))
    assert h.proto.state is TransferState.IDLE
    h.feed(M.MAVLink_mission_request_int_message(SYSID, 1, 5, 0))  # beyond the end
    assert [a.type for a in acks(h.take())] == [M.MAV_MISSION_ERROR]


def test_mavproxy_pipelined_download_without_final_ack_returns_to_idle(h):
    mission = square()
    upload(h, mission, who=QGC)
    h.feed(M.MAVLink_mission_request_list_message(SYSID, 1, 0), MAVPROXY)
    h.take()
    for seq in range(5):  # up to 5 outstanding requests at once
        h.feed(M.MAVLink_mission_request_int_message(SYSID, 1, seq, 0), MAVPROXY)
    out = h.take()
    assert [(m.get_type(), m.seq) for m in out] == [("MISSION_ITEM_INT", s) for s in range(5)]
    assert [(m.target_system, m.target_component) for m in out] == [MAVPROXY] * 5
    assert h.proto.state is TransferState.DOWNLOAD
    h.advance(1.4)
    assert h.proto.state is TransferState.DOWNLOAD
    h.advance(0.2)
    assert h.proto.state is TransferState.IDLE and h.take() == []  # silently
    acks_ = acks(upload(h, square(z=8.0), who=MAVSDK))  # someone else may upload now
    assert acks_[0].type == M.MAV_MISSION_ACCEPTED
    h.feed(M.MAVLink_mission_request_int_message(SYSID, 1, 0, 0), MAVPROXY)  # MAVProxy's 2 s re-request
    (item,) = h.take()
    assert item.get_type() == "MISSION_ITEM_INT" and item.z == 8.0


def test_empty_mission_download(h):
    h.feed(M.MAVLink_mission_request_list_message(SYSID, 1, 0))
    (count,) = h.take()
    assert count.count == 0 and opaque_id_of(count) == Mission().opaque_id
    assert h.proto.state is TransferState.IDLE


# --- clear, other mission types, current item, addressing ------------------------------------


@pytest.mark.parametrize("mission_type", [0, 255])
def test_clear_all(h, mission_type):
    upload(h, square())
    h.feed(M.MAVLink_mission_clear_all_message(SYSID, 1, mission_type))
    (ack,) = acks(h.take())
    assert (ack.type, ack.mission_type) == (M.MAV_MISSION_ACCEPTED, mission_type)
    assert len(h.proto.mission) == 0 and len(h.changes[-1]) == 0


@pytest.mark.parametrize("mission_type", [1, 2])
def test_fence_and_rally_lists_are_apart_from_the_mission(h, mission_type):
    # Their own protocol tests are in tests/test_fence_rally_protocol.py; here: the mission is untouched.
    upload(h, square())
    h.feed(M.MAVLink_mission_request_list_message(SYSID, 1, mission_type))
    (count,) = h.take()
    assert (count.count, count.mission_type) == (0, mission_type)
    h.feed(M.MAVLink_mission_count_message(SYSID, 1, 3, mission_type))
    assert [(r.get_type(), r.seq, r.mission_type) for r in h.take()] == [("MISSION_REQUEST_INT", 0, mission_type)]
    h.feed(M.MAVLink_mission_count_message(SYSID, 1, 0, mission_type))
    h.feed(M.MAVLink_mission_clear_all_message(SYSID, 1, mission_type))
    assert [a.type for a in acks(h.take())] == [M.MAV_MISSION_ACCEPTED] * 2
    assert len(h.proto.mission) == 5


def test_set_current(tmp_path):
    calls = []

    def on_set_current(seq):
        calls.append(seq)
        return seq != 3

    h = Harness(tmp_path / "s", on_set_current=on_set_current)
    upload(h, square())
    h.feed(M.MAVLink_mission_set_current_message(SYSID, 1, 2))
    assert calls == [2] and h.broadcasts == [] and h.take() == []
    h.feed(M.MAVLink_mission_set_current_message(SYSID, 1, 3))
    assert calls == [2, 3] and [m.get_type() for m in h.broadcasts] == ["STATUSTEXT"]
    h.feed(M.MAVLink_mission_set_current_message(SYSID, 1, 9))
    assert calls == [2, 3] and "not in mission" in h.broadcasts[-1].text


def test_set_current_with_a_command_result_style_answer(tmp_path):
    class Result:
        def __init__(self, result, text=""):
            self.result, self.text = result, text

    h = Harness(tmp_path / "s", on_set_current=lambda seq: Result(2, "Mission item change denied"))
    upload(h, square())
    h.feed(M.MAVLink_mission_set_current_message(SYSID, 1, 1))
    assert [m.text for m in h.broadcasts] == ["Mission item change denied"]


def test_only_messages_for_us_are_handled(h):
    assert not h.feed(M.MAVLink_mission_request_list_message(SYSID + 1, 1, 0))
    assert not h.feed(M.MAVLink_mission_request_list_message(SYSID, 190, 0))
    assert h.take() == []
    assert h.feed(M.MAVLink_mission_request_list_message(SYSID, 0, 0))  # component broadcast
    assert [m.get_type() for m in h.take()] == ["MISSION_COUNT"]
    assert not h.feed(M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    assert h.proto.counters["not_for_us"] == 2


def test_extension_messages_carry_their_ids_on_the_wire():
    vehicle = M.MAVLink(None, srcSystem=1, srcComponent=1)
    msg = MissionCurrentMessage(4, 12, 3, 1, mission_id=0xDEADBEEF, fence_id=0, rally_points_id=7)
    buf = msg.pack(vehicle)
    decoded = M.MAVLink(None).decode(bytearray(buf))
    assert (decoded.seq, decoded.total, decoded.mission_state, decoded.mission_mode) == (4, 12, 3, 1)
    assert opaque_id_of(decoded) == 0xDEADBEEF
    # 6 base bytes + 3 x uint32 = 18, less the 3 zero high bytes of rally_points_id = 7 (MAVLink 2 trims them)
    assert buf[1] == 15
    assert struct.unpack("<HHBBIII", bytes(buf[10:10 + buf[1]]).ljust(18, b"\0")) == (4, 12, 3, 1, 0xDEADBEEF, 0, 7)


def test_local_set_mission_validates_persists_and_announces(h, tmp_path):
    assert h.proto.set_mission(Mission((geo(1, 16, 3, 1, 1, 5),))) == M.MAV_MISSION_INVALID_SEQUENCE
    assert h.proto.set_mission(square()) == M.MAV_MISSION_ACCEPTED and len(h.changes) == 1
    restarted = MissionProtocol(StateDir(tmp_path / "state"), lambda m, l: None, lambda m: None, SYSID)
    assert restarted.mission.opaque_id == square().opaque_id
    h.feed(M.MAVLink_mission_count_message(SYSID, 1, 2, 0))
    assert h.proto.set_mission(Mission()) == M.MAV_MISSION_DENIED  # an upload is in progress


def _ned(mission: Mission) -> list:
    return [item_position_ned(it, HOME) for it in mission.items]
