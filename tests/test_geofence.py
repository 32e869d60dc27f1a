"""Geofence and rally geometry (autopilot.navigation): list validation, containment, breach prediction,
the mission feasibility check and the choice of a return destination. Pure computation, no processes."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M

from autopilot.mission import MissionItem
from autopilot.navigation.geofence import (
    GEOFENCE_PARAMS,
    BreachKind,
    Fence,
    FenceAction,
    GeofenceSettings,
    stopping_distance,
)
from autopilot.navigation.items import ItemListError
from autopilot.navigation.rally import RallyPoint, nearest, rally_from_items
from quadcore.frames import DEFAULT_HOME

HOME = DEFAULT_HOME


def item(seq, cmd, n, e, p1=0.0, p2=0.0, z=0.0, frame=0, mission_type=1) -> MissionItem:
    lat, lon, _ = HOME.to_geodetic((n, e, 0.0))
    return MissionItem(seq, frame, cmd, 0, 1, p1, p2, 0.0, 0.0, round(lat * 1e7), round(lon * 1e7), z, mission_type)


def polygon(corners, cmd=5001, start=0):
    return [item(start + i, cmd, n, e, p1=len(corners)) for i, (n, e) in enumerate(corners)]


SQUARE = [(-50, -50), (50, -50), (50, 50), (-50, 50)]  # 100 m square about home


def fence_of(items, **limits):
    return Fence.from_items(items).localize(HOME, GeofenceSettings(**limits))


# --- parameters ------------------------------------------------------------------------------


def test_params_are_px4s():
    by = {p.name: p for p in GEOFENCE_PARAMS}
    assert (by["GF_ACTION"].default, by["GF_ACTION"].ptype, by["GF_ACTION"].max) == (2.0, "INT32", 5.0)
    assert (by["GF_MAX_HOR_DIST"].default, by["GF_MAX_HOR_DIST"].unit, by["GF_MAX_HOR_DIST"].max) == (0.0, "m", 10000.0)
    assert by["GF_MAX_VER_DIST"].default == 0.0 and by["GF_PREDICT"].ptype == "INT32"
    s = GeofenceSettings.from_store({"GF_ACTION": 3, "GF_MAX_HOR_DIST": 120.0})
    assert (s.action, s.max_hor_dist, s.max_ver_dist, s.predict) == (FenceAction.RETURN, 120.0, 0.0, True)
    with pytest.raises(ValueError, match="max_ver_dist"):
        GeofenceSettings(max_ver_dist=-1.0)


# --- validation ------------------------------------------------------------------------------


def test_valid_fence_parses_every_shape():
    items = polygon(SQUARE) + polygon([(0, 100), (20, 120), (0, 140)], 5002, 4)
    items += [item(7, 5003, 0, 0, p1=200.0), item(8, 5004, 30, 30, p1=5.0), item(9, 5000, 10, 0, z=15.0, frame=3)]
    f = Fence.from_items(items)
    assert [(len(p.vertices), p.inclusion) for p in f.polygons] == [(4, True), (3, False)]
    assert [(c.radius, c.inclusion) for c in f.circles] == [(200.0, True), (5.0, False)]
    assert f.return_point is not None and f.return_point.relative and f.return_point.alt == 15.0
    local = f.localize(HOME)
    assert np.allclose(local.polygons[0].vertices, SQUARE, atol=0.02)
    assert np.allclose(local.return_point, (10.0, 0.0, -15.0), atol=0.02)


def test_two_polygons_in_one_run_of_vertices():
    f = Fence.from_items(polygon(SQUARE) + polygon([(60, 60), (70, 60), (70, 70), (60, 70)], start=4))
    assert len(f.polygons) == 2


@pytest.mark.parametrize("items, code, match", [
    (polygon(SQUARE)[:3], M.MAV_MISSION_INVALID, "open inclusion polygon: 3 of 4 vertices, then the list ends"),
    (polygon(SQUARE)[:3] + [item(3, 5003, 0, 0, p1=10.0)], M.MAV_MISSION_INVALID, "open inclusion polygon: 3 of 4 vertices, then item 3"),
    ([it.replace(param1=5.0) if it.seq == 2 else it for it in polygon(SQUARE)], M.MAV_MISSION_INVALID_PARAM1,
     r"fence item 2: vertex count 5, its polygon \(item 0\) has 4"),
    (polygon([(0, 0), (10, 0)]), M.MAV_MISSION_INVALID_PARAM1, "vertex count 2"),
    (polygon([(0, 0), (10, 10), (10, 0), (0, 10)]), M.MAV_MISSION_INVALID, "self-intersecting"),
    (polygon([(0, 0), (10, 0), (20, 0)]), M.MAV_MISSION_INVALID, "zero-area"),
    ([item(0, 5003, 0, 0, p1=0.0)], M.MAV_MISSION_INVALID_PARAM1, "radius 0"),
    ([item(0, 5004, 0, 0, p1=math.nan)], M.MAV_MISSION_INVALID_PARAM1, "radius nan"),
    ([item(0, 5003, 0, 0, p1=10.0, frame=1)], M.MAV_MISSION_UNSUPPORTED_FRAME, "frame 1"),
    ([item(0, 16, 0, 0)], M.MAV_MISSION_UNSUPPORTED, "not a fence command"),
    ([item(0, 5000, 0, 0), item(1, 5000, 5, 0)], M.MAV_MISSION_INVALID, "second return point"),
])
def test_bad_fences_are_refused_with_their_code(items, code, match):
    with pytest.raises(ItemListError, match=match) as exc:
        Fence.from_items(items)
    assert exc.value.result == code


# --- containment -----------------------------------------------------------------------------


def test_contains_inclusion_exclusion_and_limits():
    f = fence_of(polygon(SQUARE) + [item(4, 5004, 20, 20, p1=5.0)], max_ver_dist=30.0)
    assert f.contains((0, 0), 10) and f.contains((49.9, -49.9), 29.9)
    assert not f.contains((50.5, 0), 10)  # 0.5 m outside the square
    assert not f.contains((22, 22), 10)  # inside the exclusion circle (2.8 m from its centre)
    assert f.contains((24, 24), 10)  # 5.66 m from it: outside the exclusion
    assert not f.contains((0, 0), 30.5)
    assert f.problem((22, 22), 10) == (BreachKind.FENCE, "inside exclusion circle 0")


def test_any_inclusion_zone_is_enough_as_in_px4():
    f = fence_of([item(0, 5003, 0, 0, p1=10.0), item(1, 5003, 100, 0, p1=10.0)])
    assert f.contains((0, 5), 0) and f.contains((100, 5), 0) and not f.contains((50, 0), 0)


def test_max_horizontal_distance_alone():
    f = Fence().localize(HOME, GeofenceSettings(max_hor_dist=100.0))
    assert f.active and f.contains((70, 70), 5) and not f.contains((71, 71), 5)
    assert not Fence().localize(HOME).active


# --- prediction ------------------------------------------------------------------------------


def test_stopping_distance():
    assert stopping_distance(10.0, 5.0) == pytest.approx(10.0)
    assert stopping_distance(10.0, 5.0, 0.1) == pytest.approx(11.0)
    with pytest.raises(ValueError):
        stopping_distance(1.0, 0.0)


def test_breach_predicted_along_the_track_with_the_stop_short_of_the_line():
    f = fence_of(polygon(SQUARE))
    # 8 m/s north at north = 40 m, braking at 4 m/s^2: needs 8 m, has 10 m: no breach yet
    assert f.breach_predicted((40, 0, -10), (8, 0, 0), 4.0) is None
    # at 43 m it has 7 m: the stop point (8 m on) would be 1 m outside
    b = f.breach_predicted((43, 0, -10), (8, 0, 0), 4.0, margin=1.0)
    assert b is not None and not b.outside and b.kind is BreachKind.FENCE
    assert b.distance == pytest.approx(7.0, abs=0.02) and b.stopping_distance == pytest.approx(8.0)
    assert b.boundary_ned == pytest.approx((50.0, 0.0, -10.0), abs=0.02)
    assert b.stop_ned == pytest.approx((49.0, 0.0, -10.0), abs=0.02)  # 1 m short of the line
    # moving diagonally the path meets the east edge
    b = f.breach_predicted((0, 45, -10), (3, 4, 0), 2.5)  # 5 m/s, stops after 5 m, edge 5 / 0.8 = 6.25 m away
    assert b is None
    b = f.breach_predicted((0, 47, -10), (3, 4, 0), 2.5)
    assert b is not None and b.distance == pytest.approx(3.75, abs=0.02)
    # flying away from the line is never a breach
    assert f.breach_predicted((49, 0, -10), (-8, 0, 0), 1.0) is None


def test_breach_into_an_exclusion_zone_and_already_outside():
    f = fence_of(polygon(SQUARE) + [item(4, 5004, 0, 20, p1=5.0)])
    b = f.breach_predicted((0, 5, -10), (0, 5, 0), 1.0)  # 12.5 m to stop, the circle is 10 m ahead
    assert b is not None and b.reason == "inside exclusion circle 0" and b.distance == pytest.approx(10.0, abs=0.02)
    b = f.breach_predicted((60, 0, -10), (0, 0, 0), 1.0)
    assert b is not None and b.outside and b.stop_ned == (60.0, 0.0, -10.0)


def test_vertical_and_max_distance_prediction():
    f = Fence().localize(HOME, GeofenceSettings(max_hor_dist=100.0, max_ver_dist=40.0))
    b = f.breach_predicted((0, 0, -35), (0, 0, -3), 1.0)  # climbing 3 m/s, needs 4.5 m, has 5 m
    assert b is None
    b = f.breach_predicted((0, 0, -36), (0, 0, -3), 1.0, margin=0.5)
    assert b is not None and b.kind is BreachKind.MAX_VER_DIST and b.distance == pytest.approx(4.0)
    assert b.stop_ned[2] == pytest.approx(-39.5)
    b = f.breach_predicted((95, 0, -10), (6, 0, 0), 3.0)  # 6 m to stop, 5 m to the circle
    assert b is not None and b.kind is BreachKind.MAX_HOR_DIST and b.distance == pytest.approx(5.0, abs=0.02)


# --- feasibility -----------------------------------------------------------------------------


def test_violations_of_mission_positions_and_legs():
    f = fence_of(polygon(SQUARE) + [item(4, 5004, 0, 20, p1=5.0)], max_ver_dist=30.0)
    positions = [np.array([math.nan, math.nan, -10.0]), np.array([40.0, 0, -10]), None,
                 np.array([40.0, 40, -10]), np.array([0.0, 40, -10]), np.array([0.0, 0.0, -10]),
                 np.array([60.0, 0, -10]), np.array([0.0, 0, -35]), np.array([0.0, 20.0, math.nan])]
    got = [(v.index, v.reason) for v in f.violations(positions)]
    assert got == [(6, "outside inclusion polygon 0"),
                   (7, "35.0 m above home, GF_MAX_VER_DIST 30 m"),
                   (8, "inside exclusion circle 0")]
    legs = [(v.index, v.reason) for v in f.violations(positions, legs=True)]
    assert (5, "leg from item 4 leaves the fence: inside exclusion circle 0") in legs


# --- rally -----------------------------------------------------------------------------------


def test_rally_points_and_the_nearest_return_target():
    items = [item(0, 5100, 30, 0, z=10.0, frame=3, mission_type=2), item(1, 5100, 0, 60, z=HOME.alt + 5, frame=0,
                                                                          mission_type=2)]
    pts = rally_from_items(items)
    assert pts[0].relative and not pts[1].relative
    assert np.allclose(pts[1].ned(HOME), (0, 60, -5), atol=0.02)
    t = nearest(pts, HOME, (25, 5, -10))
    assert t.index == 0 and t.distance == pytest.approx(math.hypot(5, 5), abs=0.02)
    assert t.position_ned == pytest.approx((30, 0, -10), abs=0.02)
    assert nearest(pts, HOME, (5, 5, -10)).is_home
    assert nearest(pts, HOME, (0, 50, -3)).index == 1
    assert nearest((), HOME, (100, 100, 0)).is_home
    with pytest.raises(ItemListError) as exc:
        rally_from_items([item(0, 16, 0, 0, mission_type=2)])
    assert exc.value.result == M.MAV_MISSION_UNSUPPORTED
    with pytest.raises(ItemListError) as exc:
        rally_from_items([item(0, 5100, 0, 0, z=math.inf, mission_type=2)])
    assert exc.value.result == M.MAV_MISSION_INVALID_PARAM7
    assert RallyPoint(1.0, 2.0, 3.0).relative


def test_breach_prediction_with_the_remembered_clearance_equals_a_fresh_fences():
    """The clearance memo only spares work: along a random walk through and out of a fence with an
    inclusion polygon, an exclusion circle and GF_MAX_HOR_DIST / GF_MAX_VER_DIST, every prediction
    and containment answer equals that of a fresh LocalFence (no memo), and the memo is used."""
    from autopilot.navigation.geofence import LocalCircle, LocalFence, LocalPolygon

    def make() -> LocalFence:
        square = LocalPolygon(np.array([[-40.0, -40.0], [40.0, -40.0], [40.0, 40.0], [-40.0, 40.0]]), True)
        return LocalFence((square,), (LocalCircle(np.array([10.0, 5.0]), 6.0, False),), 50.0, 20.0)

    rng = np.random.default_rng(np.random.SeedSequence(7719).spawn(1)[0])
    fence = make()
    pos, answers, spared = np.array([0.0, 0.0, -5.0]), 0, 0
    for _ in range(3000):
        vel = rng.normal(0.0, 4.0, 3)
        pos = pos + 0.4 * vel
        pos[:2] = np.clip(pos[:2], -60.0, 60.0)
        pos[2] = float(np.clip(pos[2], -25.0, 0.0))
        memo_before = list(fence._clear)
        got, expected = fence.breach_predicted(pos, vel, 3.0, 0.1, 1.0), make().breach_predicted(pos, vel, 3.0, 0.1, 1.0)
        assert got == expected
        assert fence.contains(pos[:2], -pos[2]) == make().contains(pos[:2], -pos[2])
        answers += expected is not None
        spared += memo_before == fence._clear and bool(memo_before)
    assert answers > 300 and spared > 300  # both breaches and the memo's shortcut were exercised
