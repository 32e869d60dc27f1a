"""The navigator, in-process: mission stepping (DO_JUMP, DO_CHANGE_SPEED, DO_LAND_START), speeds, plans
and the task sequence of a Return (no plant, no MAVLink)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.commander.landed import LandedState
from autopilot.commander.modes import FlightMode
from autopilot.commander.status import VehicleStatus
from autopilot.estimation.estimate import Estimate
from autopilot.events import EventQueue, ItemReached, MissionCurrentChanged, StatusText
from autopilot.mission import Mission, MissionItem
from autopilot.navigator.mission import FlyItem, JumpLoop, MissionExecutor, MissionFinished, MissionState
from autopilot.navigator.navigator import Navigator
from autopilot.navigator.plans import GotoStep, LandStep, WaitStep, item_plan, return_plan
from autopilot.navigator.speeds import Speeds, change_speed, default_speeds
from autopilot.parameters import default_flight_settings
from autopilot.tasks import Goto, Hold, Land, Wait
from quadcore.frames import DEFAULT_HOME

S = default_flight_settings()  # cruise 3, max 6, climb 2, descent 1 m/s; NAV_ACC_RAD 1 m; RTL 10 m
WP, LOITER_UNLIM, LAND, TAKEOFF, JUMP, SPEED, LAND_START = 16, 17, 21, 22, 177, 178, 189


def mission(*rows) -> Mission:
    """Items from (command, param1, param2, z) rows, local NED at home (z down)."""
    items = [MissionItem(seq=i, frame=1, command=c, current=int(i == 0), autocontinue=1, param1=p1, param2=p2,
                         param3=0.0, param4=math.nan, x=0, y=0, z=z)
             for i, (c, p1, p2, z) in enumerate(rows)]  # fmt: skip
    return Mission(tuple(items))


def executor(m: Mission) -> tuple[MissionExecutor, EventQueue]:
    q = EventQueue()
    ex = MissionExecutor(q)
    ex.load(m)
    return ex, q


def test_do_items_complete_at_once_in_order_up_to_the_navigation_item():
    ex, q = executor(mission((SPEED, 1, 4.5, 0.0), (LAND_START, 0, 0, 0.0), (WP, 0, 0, -5.0)))
    step, speeds = ex.walk(0, default_speeds(S), S)
    assert isinstance(step, FlyItem) and step.item.seq == 2
    assert speeds == Speeds(4.5, 2.0, 1.0, override=True)
    assert (ex.seq, ex.state) == (2, MissionState.ACTIVE)
    assert q.drain() == [MissionCurrentChanged(0), ItemReached(0), MissionCurrentChanged(1), ItemReached(1),
                         MissionCurrentChanged(2)]  # fmt: skip


def test_do_jump_repeats_its_count_then_falls_through():
    ex, q = executor(mission((WP, 0, 0, -5.0), (JUMP, 0, 2, 0.0), (WP, 0, 0, -5.0)))
    targets = []
    for _ in range(3):
        step, _ = ex.walk(1, default_speeds(S), S)
        targets.append(step.item.seq)
    assert targets == [0, 0, 2]  # jumped back twice (repeat 2), then on
    assert ex.item_reached() == 3 and q.drain()[-1] == ItemReached(2)
    ex.restart(0)  # a new start refills the counters
    assert ex.walk(1, default_speeds(S), S)[0].item.seq == 0


def test_a_do_jump_cycle_without_navigation_stops_the_mission():
    ex, q = executor(mission((JUMP, 1, -1, 0.0), (JUMP, 0, -1, 0.0)))
    step, _ = ex.walk(0, default_speeds(S), S)
    assert isinstance(step, JumpLoop) and ex.state is MissionState.COMPLETE
    texts = [e.text for e in q.drain() if isinstance(e, StatusText)]
    assert texts == ["Mission stopped: DO_JUMP loop without a navigation item"]


def test_running_past_the_last_item_completes_the_mission():
    ex, q = executor(mission((WP, 0, 0, -5.0), (SPEED, 1, 2.0, 0.0)))
    step, _ = ex.walk(1, default_speeds(S), S)
    assert isinstance(step, MissionFinished) and (ex.seq, ex.state) == (1, MissionState.COMPLETE)
    assert q.drain()[-2:] == [MissionCurrentChanged(1), StatusText(6, "Mission finished")]
    ex.rewind()
    assert (ex.seq, ex.state) == (0, MissionState.NOT_STARTED)


def test_leaving_mission_mode_pauses_only_an_active_mission():
    ex, _ = executor(mission((WP, 0, 0, -5.0)))
    ex.pause()
    assert ex.state is MissionState.NOT_STARTED
    ex.walk(0, default_speeds(S), S)
    ex.pause()
    assert ex.state is MissionState.PAUSED


def test_do_change_speed_kinds_limits_and_defaults():
    v = default_speeds(S)
    assert change_speed(v, 1, 99.0, S).horizontal == 6.0  # MPC_XY_VEL_MAX
    assert change_speed(v, 2, 1.5, S) == Speeds(3.0, 1.5, 1.0, True)
    assert change_speed(v, 3, 9.0, S).descent == 1.0  # MPC_Z_VEL_MAX_DN
    faster = change_speed(v, 0, 5.0, S)
    assert change_speed(faster, 0, -1.0, S) is faster and change_speed(faster, 0, 0.0, S) is faster  # no change
    assert change_speed(faster, 0, -2.0, S) == v  # the default again


def test_return_plan_climbs_flies_home_and_lands():
    plan = return_plan(np.array([6.0, 3.0, 4.0]), 0.3, S)
    assert [type(p) for p in plan] == [GotoStep, GotoStep, LandStep]
    assert plan[0].target.tolist() == [6.0, 3.0, 10.0] and plan[1].target.tolist() == [0.0, 0.0, 10.0]
    assert return_plan(np.array([6.0, 3.0, 14.0]), 0.3, S)[1].target[2] == 14.0  # already higher: stays there


def test_item_plans():
    wp = mission((WP, 2.0, 3.0, -5.0)).items[0]  # hold 2 s, acceptance radius 3 m
    ground = item_plan(wp, np.zeros(3), np.array([10.0, 0.0, 5.0]), True, 0.0, S)
    assert [type(p) for p in ground] == [GotoStep, GotoStep, WaitStep]  # takes off first, as PX4
    assert ground[0].target.tolist() == [0.0, 0.0, 5.0] and ground[0].radius == 0.3
    assert ground[1].radius == 3.0 and ground[2].seconds == 2.0
    land = mission((LAND, 0, 0, 0.0)).items[0]
    far = item_plan(land, np.array([0.0, 0.0, 0.5]), np.array([5.0, 0.0, 0.0]), False, 0.0, S)
    assert far[0].target.tolist() == [5.0, 0.0, 1.0] and isinstance(far[1], LandStep)  # over the point at >= 1 m
    unlim = item_plan(mission((LOITER_UNLIM, 0, 0, -5.0)).items[0], np.zeros(3) + [0, 0, 5], np.array([1.0, 0.0, 5.0]), False, 0.0, S)
    assert unlim[-1] == WaitStep(math.inf)


def _est(t, xi) -> Estimate:
    z = np.zeros(3)
    return Estimate(t, np.array(xi, dtype=float), z, z, z, z)


def test_a_return_is_a_sequence_of_tasks_ending_in_a_landing_on_home():
    status = VehicleStatus(armed=True, mode=FlightMode.RETURN, landed_state=LandedState.IN_AIR)
    nav = Navigator(S, status, EventQueue())
    nav.return_to_launch(_est(0.0, (6.0, 3.0, 4.0)))
    assert isinstance(nav.task, Goto) and nav.task.target.tolist() == [6.0, 3.0, 10.0]
    assert nav.finish_task(_est(10.0, (6.0, 3.0, 10.0))) is False
    assert nav.task.target.tolist() == [0.0, 0.0, 10.0]
    nav.finish_task(_est(20.0, (0.5, 0.2, 10.0)))  # within the acceptance radius
    assert isinstance(nav.task, Land) and nav.task.xy.tolist() == [0.0, 0.0]  # on home, not where it stopped
    assert nav.task.reference(21.0).pos[2] == pytest.approx(10.0 - S.land_speed)


def test_a_finished_manoeuvre_holds_at_its_end():
    status = VehicleStatus(armed=True, mode=FlightMode.HOLD, landed_state=LandedState.IN_AIR)
    nav = Navigator(S, status, EventQueue())
    nav.reposition(_est(0.0, (0.0, 0.0, 5.0)), np.array([4.0, 0.0, 5.0]), 0.5, None)
    assert nav.finish_task(_est(5.0, (3.6, 0.0, 5.0))) is True
    assert isinstance(nav.task, Hold) and nav.task.point.tolist() == [4.0, 0.0, 5.0] and nav.task.psi == 0.5


def test_a_mission_item_with_hold_time_waits_on_its_point_then_moves_on():
    status = VehicleStatus(armed=True, mode=FlightMode.MISSION, landed_state=LandedState.IN_AIR)
    q = EventQueue()
    nav = Navigator(S, status, q)
    nav.home = DEFAULT_HOME  # items are placed relative to it (without one, where the vehicle is)
    nav.set_mission(_est(0.0, (0.0, 0.0, 5.0)), mission((WP, 2.0, 0, -5.0), (WP, 0, 0, -6.0)))  # replaced in flight: holds
    nav.start_mission(_est(0.0, (0.0, 0.0, 5.0)), 0)
    nav.finish_task(_est(1.0, (0.2, 0.0, 5.0)))
    assert isinstance(nav.task, Wait) and nav.task.until == 3.0 and nav.task.point.tolist() == [0.0, 0.0, 5.0]
    nav.finish_task(_est(3.0, (0.2, 0.0, 5.0)))
    assert nav.mission.seq == 1 and isinstance(nav.task, Goto) and nav.task.target.tolist() == [0.0, 0.0, 6.0]
    events = q.drain()
    assert StatusText(5, "mission replaced in flight: holding") in events and ItemReached(0) in events
