"""Flight modes and the mission executor, flown in-process against the plant (no MAVLink)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from autopilot.events import ItemReached, StatusText
from autopilot.flight import FlightMode, LandedState, MissionState
from autopilot.parameters import default_flight_settings

DEFAULTS = default_flight_settings()
MISSION_GAINS = DEFAULTS.gains
from autopilot.mission import load_wpl
from quadcore.model import dynamics as dyn
from tests.inprocess import make_flight

MISSIONS = Path(__file__).resolve().parent.parent / "missions"


def reached(flight) -> list[int]:
    return [e.seq for e in flight.events if isinstance(e, ItemReached)]


def fly_square(settings=None, wind_model_y=0.0):
    f = make_flight(settings=settings)
    f.model.env[dyn.E_WIND + 1] = wind_model_y
    f.fc.set_mission(load_wpl(MISSIONS / "square.txt"))
    assert f.fc.set_mode(FlightMode.MISSION).result == 0
    assert f.fc.arm().result == 0
    f.run(200, until=lambda fl: not fl.fc.armed)
    return f


def test_square_mission_is_flown_landed_and_disarmed():
    f = fly_square()
    assert reached(f) == [0, 1, 2, 3, 4, 5]
    assert f.fc.mission_state is MissionState.COMPLETE and not f.fc.armed
    track = np.array(f.track)
    assert track[:, 2].max() == pytest.approx(5.0, abs=0.2)
    assert np.linalg.norm(track[-1, :2]) < 0.5  # landed back over home
    assert f.model.t < 70.0


def test_steady_wind_needs_the_integral_term():
    # 5 m/s from the east (towards +y, west, in the model frame): drag A v_w = 1.25 N.
    with_i = fly_square(wind_model_y=5.0)
    assert reached(with_i) == [0, 1, 2, 3, 4, 5]
    pd_only = dataclasses.replace(MISSION_GAINS, K_I=(0.0, 0.0, 0.0))
    without = make_flight(settings=dataclasses.replace(DEFAULTS, gains=pd_only))
    without.model.env[dyn.E_WIND + 1] = 5.0
    without.fc.takeoff(5.0)
    without.fc.arm()
    without.run(30)
    # A PD position loop leaves F / (m K_P) = 1.25 / (0.468 * 1.85) = 1.44 m; the integral removes it.
    assert without.model.xi[1] == pytest.approx(1.25 / (0.468 * 1.85), rel=0.05)
    hold = make_flight()
    hold.model.env[dyn.E_WIND + 1] = 5.0
    hold.fc.takeoff(5.0)
    hold.fc.arm()
    hold.run(40)
    assert abs(hold.model.xi[1]) < 0.02


def test_weak_rotor_is_taken_up_by_the_attitude_integral():
    f = make_flight()
    f.fc.takeoff(5.0)
    f.fc.arm()
    f.run(8)
    f.model.env[dyn.E_MUL + 2] = 0.7  # rotor 3 at 70 % (the autopilot's model does not know)
    f.run(12)
    assert np.linalg.norm(f.model.xi - [0.0, 0.0, 5.0]) < 1.0
    assert abs(f.model.eta[1]) < math.radians(1.0)
    no_i = make_flight(settings=dataclasses.replace(DEFAULTS, gains=dataclasses.replace(MISSION_GAINS, K_att_I=0.0)))
    no_i.fc.takeoff(5.0)
    no_i.fc.arm()
    no_i.run(8)
    no_i.model.env[dyn.E_MUL + 2] = 0.7
    no_i.run(12)
    assert np.linalg.norm(no_i.model.xi - [0.0, 0.0, 5.0]) > 3.0  # without it the vehicle drifts away


def test_takeoff_hold_then_return_to_launch():
    f = make_flight()
    assert f.fc.arm().result == 0 and f.fc.landed_state is LandedState.ON_GROUND
    assert f.fc.takeoff(4.0).result == 0
    f.run(10)
    assert f.fc.mode is FlightMode.HOLD and f.model.xi[2] == pytest.approx(4.0, abs=0.05)
    assert f.fc.reposition(np.array([6.0, -3.0, -4.0])).result == 0  # NED: 6 m north, 3 m west
    f.run(15)
    assert f.model.xi == pytest.approx([6.0, 3.0, 4.0], abs=0.1)
    assert f.fc.return_to_launch().result == 0
    f.run(60, until=lambda fl: not fl.fc.armed)
    assert not f.fc.armed and np.linalg.norm(f.model.xi) < 0.3
    assert max(p[2] for p in f.track) == pytest.approx(10.0, abs=0.3)  # climbed to RTL_RETURN_ALT first


def test_commands_that_cannot_be_carried_out_are_refused():
    f = make_flight()
    assert f.fc.set_mode(FlightMode.MISSION).result == 2  # no mission
    assert f.fc.return_to_launch().result == 2  # not flying
    assert f.fc.set_mode(FlightMode.OFFBOARD).result == 2  # no setpoint yet
    assert f.fc.takeoff(0.1).result == 2
    assert f.fc.set_speed(float("nan")).result == 2
    f.fc.home = None
    result = f.fc.arm()
    assert result.result == 2 and "home" in result.text


def test_offboard_follows_setpoints_and_holds_when_they_stop():
    f = make_flight()
    f.fc.takeoff(3.0)
    f.fc.arm()
    f.run(8)
    f.fc.offboard_setpoint(np.array([2.0, 0.0, -3.0]), None, 0.0, wall_time=0.0)
    assert f.fc.set_mode(FlightMode.OFFBOARD).result == 0
    f.run(0.5)
    f.fc.offboard_setpoint(np.array([2.0, 0.0, -3.0]), None, 0.0, wall_time=0.0)
    f.run(0.5)
    # The stream stopped (in simulated and wall time): the vehicle leaves offboard and holds.
    f.run(6)
    assert f.fc.mode is FlightMode.HOLD
    assert f.model.xi[2] > 2.5


def test_do_jump_repeats_and_a_mission_can_be_restarted():
    f = make_flight()
    f.fc.set_mission(load_wpl(MISSIONS / "survey.txt"))
    f.fc.set_mode(FlightMode.MISSION)
    f.fc.arm()
    f.run(400, until=lambda fl: not fl.fc.armed)
    seqs = reached(f)
    jump = [i.seq for i in f.fc.mission.items if i.command == 177][0]
    assert seqs.count(jump) == 2  # once jumping back, once falling through
    assert f.fc.mission_state is MissionState.COMPLETE and not f.fc.armed
    assert seqs[-1] == len(f.fc.mission.items) - 1


def _mission(*rows):
    """Mission items from (command, param1, param2, z) rows, local NED frame at home."""
    from autopilot.mission import Mission, MissionItem

    items = [
        MissionItem(seq=i, frame=1, command=c, current=int(i == 0), autocontinue=1, param1=p1, param2=p2,
                    param3=0.0, param4=0.0, x=0, y=0, z=z)
        for i, (c, p1, p2, z) in enumerate(rows)
    ]  # fmt: skip
    return Mission(tuple(items))


def test_a_do_jump_loop_without_navigation_does_not_hang_the_autopilot():
    f = make_flight()
    f.fc.set_mission(_mission((177, 1, -1, 0.0), (177, 0, -1, 0.0)))  # jump to each other, forever
    f.fc.set_mode(FlightMode.MISSION)
    assert f.fc.arm().result == 0  # returns
    f.run(1)
    assert f.fc.mission_state is MissionState.COMPLETE
    assert any("DO_JUMP loop" in e.text for e in f.events if isinstance(e, StatusText))


def test_cruise_speed_parameter_applies_at_once_and_do_change_speed_overrides_it():
    f = make_flight()
    f.fc.takeoff(3.0)
    f.fc.arm()
    f.run(6)
    f.fc.update_settings(dataclasses.replace(f.fc.settings, cruise_speed=1.0))
    f.fc.reposition(np.array([10.0, 0.0, -3.0]))
    f.run(3)
    assert 0.8 < f.model.xi_dot[0] < 1.05  # MPC_XY_CRUISE = 1 m/s now
    f.fc.set_speed(2.0)
    f.fc.update_settings(dataclasses.replace(f.fc.settings, cruise_speed=0.5))  # the override stays
    f.fc.reposition(np.array([-10.0, 0.0, -3.0]))
    f.run(6)
    assert f.model.xi_dot[0] < -1.6


def test_refusals_that_protect_the_vehicle():
    f = make_flight()
    f.fc.sim_healthy = False
    assert f.fc.arm().result == 2  # no arming on a stale estimate
    f.fc.sim_healthy = True
    f.fc.takeoff(3.0)
    f.fc.arm()
    f.run(6)
    assert f.fc.takeoff(1.0).result == 2  # already flying: no "take-off" down to 1 m
    f.fc.offboard_setpoint(np.array([0.0, 0.0, -3.0]), None, None, wall_time=0.0)
    f.run(3)  # the stream stopped 3 s ago (and no wall clock says otherwise)
    assert f.fc.set_mode(FlightMode.OFFBOARD).result == 2


def test_rotor_saturation_is_counted_and_reported():
    f = make_flight()
    f.fc.takeoff(3.0)
    f.fc.arm()
    f.run(6)
    f.model.env[dyn.E_MUL + 1] = 0.2  # rotor 2 nearly dead: roll needs more than the rotors have
    f.run(1)
    assert f.fc.saturations > 0
    assert any(e.text.startswith("Rotors saturated") for e in f.events if isinstance(e, StatusText))
