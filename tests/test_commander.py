"""The commander, in-process: landed state, pre-arm and auto-disarm rules, the flight clock, the
saturation monitor, the mode table and the failsafe registry (no plant, no MAVLink)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from autopilot.tasks.land import Land

from autopilot.commander.arming import auto_disarm_reason, prearm_failure
from autopilot.commander.commander import Commander
from autopilot.commander.failsafe import (
    Decision,
    FailsafeAction,
    FailsafeInputs,
    OffboardLoss,
    PositionLoss,
)
from autopilot.commander.flight_clock import FlightClock
from autopilot.commander.landed import LandedState, detect_landed_state
from autopilot.commander.modes import MODE_TABLE, FlightMode
from autopilot.commander.saturation import SaturationState, track_saturation
from autopilot.commander.status import VehicleStatus
from autopilot.control.allocation import Allocation
from autopilot.estimation.estimate import Estimate
from autopilot.events import ArmedChanged, EventQueue, ModeChanged, StatusText
from autopilot.navigator.navigator import Navigator
from autopilot.navigator.offboard import OffboardSetpoints
from autopilot.parameters import default_flight_settings
from autopilot.tasks import Goto, Hold, Land
from quadcore.frames import DEFAULT_HOME

S = default_flight_settings()  # COM_DISARM_LAND 2 s, COM_DISARM_PRFLT 10 s, COM_OF_LOSS_T 1 s
Z = np.zeros(3)


def est(t: float, xi=(0.0, 0.0, 0.0), t_us: int | None = None) -> Estimate:
    return Estimate(t, np.array(xi, dtype=float), Z, Z, Z, Z, t_us)


# --------------------------------------------------------------------------- pure rules


@pytest.mark.parametrize("alt, has_task, landing, taking_off, expected", [
    (0.0, False, False, False, LandedState.ON_GROUND),
    (0.1, True, False, False, LandedState.TAKEOFF),  # spinning up, not yet 0.3 m up
    (0.5, True, False, True, LandedState.TAKEOFF),  # Takeoff mode until it holds
    (0.5, True, False, False, LandedState.IN_AIR),
    (5.0, True, True, False, LandedState.LANDING),
    (0.0, True, True, False, LandedState.LANDING),  # touchdown is the land task's to detect
])  # fmt: skip
def test_landed_state_detector(alt, has_task, landing, taking_off, expected):
    assert detect_landed_state(alt, has_task, landing, taking_off) is expected


def test_prearm_checks_in_order():
    ok = dict(has_estimate=True, sim_healthy=True, home_known=True, landed_state=LandedState.ON_GROUND, estimator_check="")
    assert prearm_failure(**ok) == ""
    assert prearm_failure(**{**ok, "sim_healthy": False, "home_known": False}) == "no state from the simulator"
    assert prearm_failure(**{**ok, "home_known": False}) == "home position not known"
    assert prearm_failure(**{**ok, "landed_state": LandedState.IN_AIR}) == "not on the ground"
    assert prearm_failure(**{**ok, "estimator_check": "EKF not aligned"}) == "EKF not aligned"


def test_auto_disarm_after_landing_and_when_no_take_off_follows():
    after = dict(land_delay=2.0, preflight_delay=10.0)
    assert auto_disarm_reason(11.9, None, 10.0, 0.0, None, **after) == ""
    assert auto_disarm_reason(12.0, None, 10.0, 0.0, None, **after) == "auto-disarmed after landing"
    assert auto_disarm_reason(9.9, None, None, 0.0, None, **after) == ""
    assert auto_disarm_reason(10.0, None, None, 0.0, None, **after) == "auto-disarmed: no take-off after arming"
    # 20 s of sim time in 1 s of wall time (speed-up 20): the person has not had time to click Start.
    assert auto_disarm_reason(20.0, 101.0, None, 0.0, 100.0, **after) == ""
    assert auto_disarm_reason(20.0, 110.0, None, 0.0, 100.0, **after) == "auto-disarmed: no take-off after arming"


def test_flight_clock_counts_exact_microseconds_from_arming():
    clock = FlightClock()
    e, dt = clock.on_step(est(0.0, t_us=7_000_000))
    assert e.t == 0.0 and dt == 0.004  # the first step: the nominal period
    e, dt = clock.on_step(est(0.0, t_us=7_004_000))
    assert e.t == pytest.approx(0.004) and dt == pytest.approx(0.004)
    assert clock.restart() == pytest.approx(0.004)  # arming: time restarts on the last step
    e, dt = clock.on_step(est(0.0, t_us=7_008_000))
    assert e.t == 0.004 and dt == pytest.approx(0.004)  # exactly 4000 us after the arming step
    assert FlightClock().restart() is None  # nothing to restart before a timed estimate
    assert FlightClock().on_step(est(3.25))[0].t == 3.25  # no microseconds: the estimate's own time


def _alloc(saturated: bool, thrust_short: bool = False) -> Allocation:
    return Allocation(np.zeros(4), 5.0, Z, 6.0 if thrust_short else 5.0, Z, saturated, 1.0, 0.8, thrust_short)


def _run_saturation(pattern, flying=True, t0=0.0, state=None, dt=0.004):
    state = state or SaturationState()
    texts = []
    for k, sat in enumerate(pattern):
        state, warning = track_saturation(state, t0 + k * dt, _alloc(sat), flying)
        if warning is not None:
            texts.append((t0 + k * dt, warning.text))
    return state, texts


def test_single_saturated_steps_are_counted_but_not_reported():
    state, texts = _run_saturation([k % 25 == 0 for k in range(2500)])  # one step in 25, for 10 s
    assert state.count == 100 and texts == []


def test_sustained_saturation_is_reported_after_about_a_third_of_a_second_then_every_10_s():
    state, texts = _run_saturation([True] * 5000)  # 20 s saturated
    assert len(texts) == 2 and texts[0][0] == pytest.approx(0.35, abs=0.01) and texts[1][0] - texts[0][0] == pytest.approx(10.0, abs=0.005)
    assert texts[0][1] == "Rotors saturated: roll/pitch reduced (yaw 100%, roll/pitch 80%)"
    _, on_ground = _run_saturation([True] * 500, flying=False)  # the ground holds it: not a lack of authority
    assert on_ground == []


# --------------------------------------------------------------------------- the commander


class Vehicle:
    """A commander and its navigator, stepped by hand on estimates at rest (no plant)."""

    def __init__(self):
        self.events = EventQueue()
        self.status = VehicleStatus()
        self.nav = Navigator(S, self.status, self.events)
        self.nav.home = DEFAULT_HOME
        self.resets = 0
        self.cmd = Commander(S, self.status, self.nav, FlightClock(), self.events, self._reset)
        self.t = 0.0

    def _reset(self):
        self.resets += 1

    def step(self, xi=(0.0, 0.0, 0.0), dt=0.004, wall=None):
        self.t += dt
        self.cmd.update(est(self.t, xi), wall)
        if self.status.armed and self.nav.task is None:
            self.cmd.ground_idle(est(self.t, xi), wall)


def test_every_mode_has_a_row_in_the_mode_table():
    assert set(MODE_TABLE) == set(FlightMode)
    needs = {m for m, spec in MODE_TABLE.items() if spec.needs_position}
    assert needs == {FlightMode.HOLD, FlightMode.MISSION, FlightMode.RETURN, FlightMode.TAKEOFF}


def test_arming_takeoff_and_modes_that_need_a_position():
    v = Vehicle()
    assert v.cmd.arm().result == 2  # no estimate yet
    v.step()
    assert v.cmd.arm().result == 0 and v.status.armed and v.resets == 1
    assert v.cmd.takeoff(4.0).result == 0 and v.status.mode is FlightMode.TAKEOFF and isinstance(v.nav.task, Goto)
    v.step((0.0, 0.0, 2.0))
    assert v.status.landed_state is LandedState.TAKEOFF
    v.step((0.0, 0.0, 4.0))  # within the take-off's 0.3 m: done, and PX4 goes to Hold
    assert v.status.mode is FlightMode.HOLD and isinstance(v.nav.task, Hold)
    v.step((0.0, 0.0, 4.0))
    assert v.status.landed_state is LandedState.IN_AIR
    v.cmd.position_valid = False
    for mode in (FlightMode.HOLD, FlightMode.MISSION, FlightMode.RETURN, FlightMode.TAKEOFF):
        r = v.cmd.set_mode(mode)
        assert r.result == 2 and r.text == f"{mode.value} denied: no valid position estimate"
    assert v.cmd.set_mode(FlightMode.LAND).result == 0 and isinstance(v.nav.task, Land)
    assert v.cmd.set_mode(FlightMode.OFFBOARD).text == "Offboard denied: no setpoint received yet"
    assert v.cmd.disarm().result == 2 and v.cmd.disarm(force=True).result == 0 and not v.status.armed
    assert v.status.mode is FlightMode.HOLD  # Land ends with the motors


def test_touchdown_then_auto_disarm_after_com_disarm_land():
    v = Vehicle()
    v.step()
    v.cmd.arm()
    v.cmd.takeoff(3.0)
    v.step((0.0, 0.0, 3.0))
    v.cmd.land()
    t_land = None
    while v.status.armed and v.t < 10.0:
        v.step((0.0, 0.0, 0.0))
        if t_land is None and v.nav.task is None:
            t_land = v.t
    # On the ground from the command on: touchdown once the descending reference is TOUCHDOWN_PUSH below
    # the vehicle (the ground blocks the descent), then TOUCHDOWN_TIME of that.
    blocked = (3.0 + Land.TOUCHDOWN_PUSH) / S.land_speed
    assert t_land == pytest.approx(0.004 * 3 + blocked + Land.TOUCHDOWN_TIME, abs=0.01)
    assert v.t - t_land == pytest.approx(S.disarm_land_delay, abs=0.005)
    texts = [e.text for e in v.events.drain() if isinstance(e, StatusText)]
    assert texts[-1] == "auto-disarmed after landing"


@dataclass
class LowBattery:
    """A failsafe as the next ones will be: it holds its own input and decides once."""

    level: float = 1.0
    told: bool = False
    name: str = "test_battery"

    def check(self, inputs: FailsafeInputs) -> Decision | None:
        if self.level > 0.1 or self.told:
            return None
        self.told = True
        return Decision(FailsafeAction.RETURN, 2, "Battery critical: returning")


def test_a_registered_failsafe_is_checked_every_armed_step_and_its_action_carried_out():
    v = Vehicle()
    battery = LowBattery()
    v.cmd.failsafes.add(battery)
    with pytest.raises(ValueError):
        v.cmd.failsafes.add(LowBattery())  # one failsafe per name
    v.step()
    v.cmd.arm()
    v.cmd.takeoff(5.0)
    v.step((0.0, 0.0, 5.0))
    v.step((3.0, 0.0, 5.0))
    battery.level = 0.05
    v.step((3.0, 0.0, 5.0))
    assert v.status.mode is FlightMode.RETURN and isinstance(v.nav.task, Goto) and v.nav.task.target.tolist() == [3.0, 0.0, 10.0]
    events = v.events.drain()
    assert StatusText(2, "Battery critical: returning") in events and ModeChanged(FlightMode.RETURN) in events
    assert [e for e in events if isinstance(e, ArmedChanged)] == [ArmedChanged(True)]


def test_the_most_severe_of_simultaneous_decisions_is_carried_out_and_all_are_announced():
    v = Vehicle()

    class Always:
        def __init__(self, name, action):
            self.name, self.action = name, action

        def check(self, inputs):
            return Decision(self.action, 4, self.name)

    v.step()
    v.cmd.arm()
    v.cmd.takeoff(5.0)
    v.step((0.0, 0.0, 5.0))
    v.cmd.failsafes.add(Always("hold", FailsafeAction.HOLD))
    v.cmd.failsafes.add(Always("land", FailsafeAction.LAND))
    v.cmd.failsafes.add(Always("warn", FailsafeAction.WARN))
    v.step((0.0, 0.0, 5.0))
    assert v.status.mode is FlightMode.LAND and isinstance(v.nav.task, Land)
    assert [e.text for e in v.events.drain() if isinstance(e, StatusText)][-3:] == ["hold", "land", "warn"]


def _inputs(mode, flying=True, t=10.0, wall=None) -> FailsafeInputs:
    return FailsafeInputs(est(t), wall, mode, LandedState.IN_AIR if flying else LandedState.ON_GROUND, flying, S)


def test_offboard_loss_needs_silence_on_both_clocks():
    sp = OffboardSetpoints()
    sp.receive(None, None, None, Z, 0.0, sim_t=9.5, wall_t=100.0)
    fs = OffboardLoss(sp)
    assert fs.check(_inputs(FlightMode.OFFBOARD, t=10.4)) is None
    assert fs.check(_inputs(FlightMode.OFFBOARD, t=10.6, wall=100.5)) is None  # the wall clock says it is alive
    d = fs.check(_inputs(FlightMode.OFFBOARD, t=10.6, wall=101.1))
    assert d == Decision(FailsafeAction.HOLD, 4, "Offboard setpoints lost: holding")
    assert fs.check(_inputs(FlightMode.HOLD, t=50.0)) is None  # only in offboard


def test_position_loss_lands_only_in_modes_that_need_a_position():
    fs = PositionLoss()
    assert fs.check(_inputs(FlightMode.MISSION)).action is FailsafeAction.LAND
    assert fs.check(_inputs(FlightMode.LAND)) is None and fs.check(_inputs(FlightMode.OFFBOARD)) is None
    assert fs.check(_inputs(FlightMode.HOLD, flying=False)) is None


def test_offboard_loss_in_flight_drops_the_stream_and_holds():
    v = Vehicle()
    v.step()
    v.cmd.arm()
    v.cmd.takeoff(3.0)
    v.step((0.0, 0.0, 3.0))
    v.nav.offboard_setpoint(v.cmd.estimate, np.array([1.0, 0.0, -3.0]), None, None, wall_time=0.0)
    assert v.cmd.set_mode(FlightMode.OFFBOARD).result == 0 and v.nav.task is v.nav.offboard.task
    while v.status.mode is FlightMode.OFFBOARD and v.t < 5.0:
        v.step((0.5, 0.0, 3.0))
    assert v.status.mode is FlightMode.HOLD and v.t == pytest.approx(0.008 + 1.0, abs=0.005)  # COM_OF_LOSS_T
    assert isinstance(v.nav.task, Hold) and v.nav.task.point.tolist() == [0.5, 0.0, 3.0]
    assert v.nav.offboard.task is None  # a new stream starts from where the vehicle then is
    assert not math.isinf(v.nav.offboard.sim_t)
