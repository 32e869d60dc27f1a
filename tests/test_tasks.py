"""The flight tasks, in-process: each one's reference and when it is done (no plant, no MAVLink)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.estimation.estimate import Estimate
from autopilot.tasks import ZERO, FlightTask, Goto, Hold, Land, Offboard, Wait, plan_leg


def at(t: float, xi=(0.0, 0.0, 0.0), v=(0.0, 0.0, 0.0)) -> Estimate:
    z = np.zeros(3)
    return Estimate(t, np.array(xi, dtype=float), np.array(v, dtype=float), z, z, z)


def test_every_task_has_the_one_interface():
    tasks: list[FlightTask] = [
        Hold(np.zeros(3), 0.0),
        Goto(plan_leg(np.zeros(3), np.array([1.0, 0.0, 0.0]), 0.0, 1.0, 1.0, 1.0, 1.0, 1.0), 0.0, 0.5),
        Wait(np.zeros(3), 0.0, 1.0),
        Land(np.zeros(2), 1.0, 0.0, 0.5, 0.0),
        Offboard(np.zeros(3), 0.0),
    ]  # fmt: skip
    for task in tasks:
        ref = task.reference(0.0)
        assert len(ref.pos) == len(ref.vel) == len(ref.acc) == 3 and isinstance(ref.psi, float)
        assert task.update(at(0.0, (9.0, 9.0, 9.0), (3.0, 0.0, 0.0))) is False  # far away, fast: nothing done at t = 0


def test_hold_keeps_its_point_and_is_never_done():
    point = np.array([1.0, -2.0, 3.0])
    h = Hold(point, 0.7)
    point[0] = 99.0  # the task keeps its own copy
    assert h.reference(123.0) == ((1.0, -2.0, 3.0), ZERO, ZERO, 0.7)
    assert h.update(at(1e6, (1.0, -2.0, 3.0))) is False


@pytest.mark.parametrize("target, limit", [((20.0, 0.0, 0.0), 3.0), ((0.0, 0.0, 8.0), 2.0), ((0.0, 0.0, -8.0), 1.0)],
                         ids=["horizontal", "climb", "descent"])  # fmt: skip
def test_a_planned_leg_keeps_the_tightest_speed_limit_and_ends_on_its_target(target, limit):
    start = np.array([0.0, 0.0, 10.0])
    end = start + np.array(target)
    leg = plan_leg(start, end, 5.0, v_xy=3.0, v_up=2.0, v_down=1.0, a_xy=2.0, a_z=1.5)
    g = Goto(leg, 0.0, radius=0.5)
    ts = np.arange(5.0, 5.0 + leg.duration + 1.0, 0.01)
    speeds = [math.hypot(*g.reference(t).vel) for t in ts]
    assert max(speeds) == pytest.approx(limit, rel=0.02) and max(speeds) <= limit * (1 + 1e-9)
    assert g.reference(5.0).pos == pytest.approx(tuple(start)) and g.reference(ts[-1]).pos == pytest.approx(tuple(end))
    assert not g.update(at(0.0, end + [0.6, 0.0, 0.0])) and g.update(at(0.0, end + [0.0, 0.4, 0.0]))


def test_land_descends_at_its_rate_then_aims_below_ground():
    land = Land(np.array([2.0, 3.0, 9.0]), z0=4.0, t0=10.0, speed=0.5, psi=0.1)
    assert land.reference(12.0) == ((2.0, 3.0, 3.0), (0.0, 0.0, -0.5), ZERO, 0.1)
    assert land.reference(30.0).pos[2] == -0.5 and land.reference(30.0).vel == ZERO  # floored 0.5 m below ground


def test_touchdown_needs_a_blocked_descent_held_for_half_a_second():
    # Descending from 1 m at 0.5 m/s from t = 0: the reference passes z = -0.05 (0.1 m under a vehicle
    # resting at 0.05 m) at t = 2.1 s.
    land = Land(np.zeros(2), 1.0, 0.0, 0.5, 0.0)
    assert not land.update(at(1.0, (0.0, 0.0, 0.05)))  # still, but the descent is not blocked yet
    assert not land.update(at(2.2, (0.0, 0.0, 0.05)))  # blocked: the half second starts
    assert not land.update(at(2.4, (0.0, 0.0, 0.05), (0.0, 0.0, -0.3)))  # moving down: starts again
    assert not land.update(at(2.5, (0.0, 0.0, 0.05)))
    assert land.update(at(3.0, (0.0, 0.0, 0.05)))  # 0.5 s since 2.5
    # The estimated height is only a loose gate: 0.4 m off on the ground still lands ...
    assert Land(np.zeros(2), 1.0, 0.0, 0.5, 0.0).update(at(5.0, (0.0, 0.0, 0.4))) is False
    off = Land(np.zeros(2), 1.0, 0.0, 0.5, 0.0)
    off.update(at(5.0, (0.0, 0.0, 0.4)))
    assert off.update(at(5.5, (0.0, 0.0, 0.4)))
    # ... but not a hover 1.5 m up, nor a vehicle sliding sideways at 2 m/s.
    high = Land(np.zeros(2), 1.0, 0.0, 0.5, 0.0)
    assert not high.update(at(5.0, (0.0, 0.0, 1.5))) and not high.update(at(6.0, (0.0, 0.0, 1.5)))
    slide = Land(np.zeros(2), 1.0, 0.0, 0.5, 0.0)
    assert not slide.update(at(5.0, (0.0, 0.0, 0.05), (2.0, 0.0, 0.0)))
    assert not slide.update(at(6.0, (0.0, 0.0, 0.05), (2.0, 0.0, 0.0)))


def test_wait_holds_until_its_time():
    w = Wait(np.array([1.0, 1.0, 5.0]), 0.2, until=7.5)
    assert w.reference(0.0) == ((1.0, 1.0, 5.0), ZERO, ZERO, 0.2)
    assert not w.update(at(7.49)) and w.update(at(7.5))


def test_offboard_velocity_moves_the_point_and_a_position_resets_it():
    o = Offboard(np.array([0.0, 0.0, 3.0]), 0.0)
    o.set(None, np.array([1.0, -2.0, 0.0]), None)
    o.restart()
    for t in (10.0, 10.5, 11.0):
        ref = o.reference(t)
        o.advance(t)
    assert ref.pos == pytest.approx((0.5, -1.0, 3.0)) and ref.vel == (1.0, -2.0, 0.0)  # 0.5 s of motion before t = 11
    assert o.point == pytest.approx([1.0, -2.0, 3.0])
    o.set(np.array([5.0, 5.0, 5.0]), None, 1.2)
    assert o.reference(11.0) == ((5.0, 5.0, 5.0), ZERO, ZERO, 1.2)  # no velocity given: zero
    o.set(None, None, None)
    assert o.reference(11.0).pos == (5.0, 5.0, 5.0) and o.psi == 1.2  # None keeps the point and the yaw


def test_goto_is_done_exactly_when_numpys_norm_says_so_even_at_the_radius():
    # Goto.update decides on plain floats unless the distance is within 1e-9 of the radius; there it
    # asks np.linalg.norm. Points a few ulps either side of the radius must agree with the norm.
    rng = np.random.default_rng(7)
    target = np.array([3.0, -4.0, 5.0])
    leg = plan_leg(np.zeros(3), target, 0.0, 1.0, 1.0, 1.0, 1.0, 1.0)
    radius = 0.3
    goto = Goto(leg, 0.0, radius)
    decided = []
    for _ in range(2000):
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        scale = radius * (1.0 + rng.integers(-8, 9) * 2.0**-52)  # within a few ulps of the radius
        xi = target + scale * u
        expected = float(np.linalg.norm(xi - target)) <= radius
        assert goto.update(at(0.0, xi)) is expected
        decided.append(expected)
    assert 0 < sum(decided) < len(decided)  # both sides of the boundary were met
    assert goto.update(at(0.0, target + [radius * 0.99, 0.0, 0.0])) is True  # the float shortcut's two sides
    assert goto.update(at(0.0, target + [0.0, radius * 1.01, 0.0])) is False


def test_hold_and_wait_give_the_same_reference_every_step():
    h, w = Hold(np.array([1.0, 2.0, 3.0]), 0.5), Wait(np.array([4.0, 5.0, 6.0]), -0.5, 10.0)
    assert h.reference(0.0) is h.reference(99.0) and h.reference(0.0) == ((1.0, 2.0, 3.0), ZERO, ZERO, 0.5)
    assert w.reference(0.0) == ((4.0, 5.0, 6.0), ZERO, ZERO, -0.5) and w.point.tolist() == [4.0, 5.0, 6.0]
    assert w.psi == -0.5 and not w.update(at(9.99)) and w.update(at(10.0))
    with pytest.raises(AttributeError):
        h.point = np.zeros(3)  # a new point is a new Hold: the reference cannot go stale
