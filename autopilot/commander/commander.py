"""The commander: arming, the landed state, mode changes and failsafe decisions of one vehicle.

It owns the vehicle status (armed, mode, landed state) and carries out the ground station's
commands: it decides whether a command is allowed (pre-arm checks, the mode table, the position a
mode needs) and has the navigator act. Every armed control step it checks the failsafes, updates
the landed state and follows the task's progress (touchdown, a finished take-off); an armed vehicle
without a task disarms itself after COM_DISARM_LAND / COM_DISARM_PRFLT. No I/O here.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Callable


from autopilot.commander.arming import auto_disarm_reason, prearm_failure
from autopilot.commander.command_result import ACCEPTED, CommandResult, denied
from autopilot.commander.failsafe import (
    Decision,
    FailsafeAction,
    FailsafeInputs,
    FailsafeRegistry,
    OffboardLoss,
    PositionLoss,
)
from autopilot.commander.flight_clock import FlightClock
from autopilot.commander.landed import LandedState, detect_landed_state
from autopilot.commander.modes import MODE_TABLE, FlightMode
from autopilot.commander.status import VehicleStatus
from autopilot.estimation.estimate import Estimate
from autopilot.events import MAV_SEVERITY_INFO, ArmedChanged, EventQueue, LandedChanged, ModeChanged, StatusText
from autopilot.navigator.mission import MissionState
from autopilot.navigator.navigator import Navigator
from quadcore.frames import model_from_ned, wrap_pi

if TYPE_CHECKING:
    from autopilot.flight import FlightSettings

TAKEOFF_MIN_ALT = 0.2
"""Lowest take-off altitude accepted, m above home."""
REPOSITION_MIN_ALT = 0.5
"""Lowest reposition target accepted, m above home."""


_TAKEOFF, _ON_GROUND = FlightMode.TAKEOFF, LandedState.ON_GROUND
"""Looked up once: an enum member's lookup on its class costs more than the test (every control step)."""
_new_tuple = tuple.__new__


def _no_objection() -> str:
    return ""


class Commander:
    """Arming, modes, the landed state and the failsafes; the navigator flies what it decides."""

    def __init__(self, settings: FlightSettings, status: VehicleStatus, navigator: Navigator, clock: FlightClock,
                 events: EventQueue, reset_control: Callable[[], None]):  # fmt: skip
        self.settings = settings
        self.status = status
        self.navigator = navigator
        self._clock = clock
        self._events = events
        self._reset_control = reset_control
        """Forgets the controller's integrals (arming, disarming, take-off, mission start)."""
        self.estimate: Estimate | None = None
        """The latest estimate, on the flight clock (None before the first step)."""
        self._wall_now: float | None = None
        self._armed_at = 0.0
        self._armed_wall: float | None = None
        self._landed_at: float | None = None
        self._takeoff_target: float | None = None
        self.sim_healthy = True
        """False while the simulator link is down (set by the app): no arming on a stale estimate."""
        self.prearm_check: Callable[[], str] = _no_objection
        """The estimator's and sensors' pre-arm checks (set by the app): '' or why arming is refused."""
        self.mission_check: Callable[[], str] = _no_objection
        """The mission's feasibility (set by the app: the geofence's check): '' or why it may not start."""
        self.position_valid = True
        """The estimate's horizontal position can be trusted (set by the app each step). When it stops
        being so in flight, the position-loss failsafe lands; modes that need a position are refused."""
        self.failsafes = FailsafeRegistry()
        """The failsafes checked every armed control step."""
        self.failsafes.add(OffboardLoss(navigator.offboard))
        self.position_loss = PositionLoss()
        """Checked when the application reports the loss (``position_lost``), not every step."""

    @property
    def flying(self) -> bool:
        return self.navigator.flying

    # ----------------------------------------------------------------- every control step

    def update(self, est: Estimate, wall_time: float | None) -> None:
        """The step's estimate (flight clock) and wall time: failsafes, landed state, task progress."""
        self.estimate = est
        self._wall_now = wall_time
        status = self.status
        nav = self.navigator
        if not status.armed:
            if status.landed_state is _ON_GROUND:
                nav.psi_hold = est.eta[2]  # on the ground the yaw to keep is the vehicle's own
            return
        # _failsafe_inputs, spelled out (armed, so flying is having a task), without the NamedTuple
        # constructor's argument handling: every field is given.
        task = nav.task
        decisions = self.failsafes.check(_new_tuple(FailsafeInputs, (est, wall_time, status.mode, status.landed_state,
                                                                     task is not None, self.settings)))  # fmt: skip
        if decisions:
            self._carry_out(decisions)
            task = nav.task
        new = detect_landed_state(est.xi.item(2), task is not None, nav.landing, status.mode is _TAKEOFF)
        if new is not status.landed_state:
            status.landed_state = new
            self._events.emit(LandedChanged(new))
        if task is not None and task.update(est):
            self._task_done(est)

    def ground_idle(self, est: Estimate, wall_time: float | None) -> None:
        """An armed step without a task (landed, or not taken off yet): auto-disarm when it lasts."""
        if self._landed_at is None and self._armed_wall is None:
            self._armed_wall = wall_time
        s = self.settings
        why = auto_disarm_reason(est.t, wall_time, self._landed_at, self._armed_at, self._armed_wall,
                                 s.disarm_land_delay, s.disarm_preflight_delay)  # fmt: skip
        if why:
            self._disarm(why)

    def _task_done(self, est: Estimate) -> None:
        if self.navigator.landing:
            self._touchdown(est)
        elif self.navigator.finish_task(est) and self.status.mode is FlightMode.TAKEOFF:
            self._set_mode(FlightMode.HOLD)  # PX4 goes to Hold after Takeoff

    def _touchdown(self, est: Estimate) -> None:
        self.navigator.stop()
        self.status.landed_state = LandedState.ON_GROUND
        self._landed_at = est.t
        self._events.emit(LandedChanged(LandedState.ON_GROUND))
        self.navigator.continue_mission(est)

    # ----------------------------------------------------------------- failsafes

    def _failsafe_inputs(self, est: Estimate, wall_time: float | None) -> FailsafeInputs:
        st = self.status
        return FailsafeInputs(est, wall_time, st.mode, st.landed_state, self.flying, self.settings)

    def position_lost(self) -> None:
        """The estimator stopped trusting the position (the app tells, on the step it happens)."""
        if self.estimate is None:
            return  # nothing flies before the first estimate
        decision = self.position_loss.check(self._failsafe_inputs(self.estimate, self._wall_now))
        if decision is not None:
            self._carry_out([decision])

    def _carry_out(self, decisions: list[Decision]) -> None:
        """Announce every decision; carry out the most severe action (from its stop point, if it has one)."""
        for d in decisions:
            self._events.emit(StatusText(d.severity, d.text))
        top = max(decisions, key=lambda d: d.action)
        action = top.action
        if action is FailsafeAction.WARN:
            return
        if self.status.mode is FlightMode.OFFBOARD:
            self.navigator.offboard.clear()  # the script's stream is not followed: a new one starts afresh
        _FAILSAFE_RESPONSES[action](self, top.stop_ned)

    # ----------------------------------------------------------------- arming

    def arm(self, force: bool = False) -> CommandResult:
        status = self.status
        if status.armed:
            return ACCEPTED
        if not force:
            reason = prearm_failure(self.estimate is not None, self.sim_healthy, self.navigator.home is not None,
                                    status.landed_state, self.prearm_check())  # fmt: skip
            if reason:
                return denied(f"Arming denied: {reason}")
        if status.mode is FlightMode.MISSION and self.navigator.mission.ready and self.mission_check():
            # PX4: in Mission mode the mission's feasibility is a pre-arm check.
            return denied(f"Arming denied: {self.mission_check()}")
        status.armed = True
        shift = self._clock.restart()
        if shift is not None:
            self.navigator.offboard.shift(shift)
            if self.estimate is not None:
                self.estimate = self.estimate._replace(t=0.0)
        self._armed_at = self.estimate.t if self.estimate is not None else 0.0
        self._armed_wall = None
        self._reset_control()
        self._events.emit(ArmedChanged(True))
        if status.mode is FlightMode.MISSION and self.navigator.mission.ready:
            self._start_mission(0)
        elif status.mode is FlightMode.TAKEOFF:
            self._begin_takeoff(self._takeoff_target or self.settings.takeoff_alt)
        return ACCEPTED

    def disarm(self, force: bool = False) -> CommandResult:
        if not self.status.armed:
            return ACCEPTED
        if self.status.landed_state is not LandedState.ON_GROUND and not force:
            return denied("Disarming denied: vehicle is flying (use force to stop the motors)")
        self._disarm("disarmed")
        return ACCEPTED

    def _disarm(self, why: str) -> None:
        status = self.status
        status.armed = False
        self.navigator.stop()
        self._landed_at = None
        status.landed_state = LandedState.ON_GROUND
        self._reset_control()
        self._events.emit(ArmedChanged(False))
        self._events.emit(StatusText(MAV_SEVERITY_INFO, why))
        if status.mode in (FlightMode.LAND, FlightMode.RETURN, FlightMode.TAKEOFF):
            self._set_mode(FlightMode.HOLD)

    # ----------------------------------------------------------------- modes

    def set_mode(self, mode: FlightMode) -> CommandResult:
        """The operator selects a mode: the mode table says what it needs and how it is entered."""
        spec = MODE_TABLE.get(mode)
        if spec is None:
            return denied(f"mode {mode} not supported")
        if spec.needs_position and not self.position_valid and self.status.armed:
            return denied(f"{mode.value} denied: no valid position estimate")
        return spec.enter(self)

    def _set_mode(self, mode: FlightMode) -> None:
        if mode is not self.status.mode:
            if self.status.mode is FlightMode.MISSION:
                self.navigator.mission.pause()
            self.status.mode = mode
            self._events.emit(ModeChanged(mode))

    def enter_hold(self, stop_ned: tuple | None = None) -> CommandResult:
        """Hold where the vehicle is, or (``stop_ned``, NED m) brake to rest there and hold it."""
        self._set_mode(FlightMode.HOLD)
        if self.flying:
            if stop_ned is None:
                self.navigator.hold_here(self.estimate)
            else:
                self.navigator.brake(self.estimate, model_from_ned(stop_ned))
        return ACCEPTED

    def enter_mission(self) -> CommandResult:
        mission = self.navigator.mission
        if not mission.ready:
            return denied("Mission mode denied: no mission uploaded")
        if self.mission_check():
            return denied(f"Mission mode denied: {self.mission_check()}")
        self._set_mode(FlightMode.MISSION)
        if self.status.armed:
            if mission.state is MissionState.COMPLETE:
                mission.restart(0)
            self._start_mission(mission.seq)
        elif mission.state is MissionState.COMPLETE:
            mission.rewind()
        return ACCEPTED

    def enter_offboard(self) -> CommandResult:
        setpoints = self.navigator.offboard
        if setpoints.task is None:
            return denied("Offboard denied: no setpoint received yet")
        sim_now = self.estimate.t if self.estimate is not None else 0.0
        if setpoints.stale(sim_now, self._wall_now, self.settings.offboard_loss_timeout):
            return denied("Offboard denied: setpoints are not streaming (send them first)")
        self._set_mode(FlightMode.OFFBOARD)
        if self.flying:
            self.navigator.follow_offboard()
        return ACCEPTED

    def takeoff(self, alt_rel: float | None = None) -> CommandResult:
        """Take off to alt_rel, m above home (None or NaN: MIS_TAKEOFF_ALT); on arming if disarmed."""
        alt = self.settings.takeoff_alt if alt_rel is None or not math.isfinite(alt_rel) else float(alt_rel)
        if alt <= TAKEOFF_MIN_ALT:
            return denied(f"Takeoff denied: altitude {alt:.2f} m is too low")
        if self.flying and self.status.landed_state is not LandedState.ON_GROUND:
            return denied("Takeoff denied: already flying")
        self._takeoff_target = alt
        self._set_mode(FlightMode.TAKEOFF)
        if self.status.armed:
            self._begin_takeoff(alt)
        return ACCEPTED

    def land(self, ned_xy: tuple | None = None, stop_ned: tuple | None = None) -> CommandResult:
        """Land where the vehicle is, or at a NED point (north, east), m; or (``stop_ned``, NED m)
        brake to rest there and land on it."""
        self._set_mode(FlightMode.LAND)
        if not self.status.armed or self.status.landed_state is LandedState.ON_GROUND:
            return ACCEPTED
        xy = None if ned_xy is None else model_from_ned([ned_xy[0], ned_xy[1], 0.0])[:2]
        self.navigator.land(self.estimate, xy, None if stop_ned is None else model_from_ned(stop_ned))
        return ACCEPTED

    def return_to_launch(self, stop_ned: tuple | None = None) -> CommandResult:
        """Return to the nearest safe point and land; with ``stop_ned`` (NED m), brake to rest there first."""
        if not self.flying:
            return denied("Return denied: not flying")
        self._set_mode(FlightMode.RETURN)
        self.navigator.return_to_launch(self.estimate, None if stop_ned is None else model_from_ned(stop_ned))
        return ACCEPTED

    def terminate(self) -> CommandResult:
        """Flight termination (PX4 "terminate"): the motors stop at once, wherever the vehicle is."""
        if self.status.armed:
            self._disarm("Flight terminated: motors off")
        return ACCEPTED

    def start_mission(self, first: int = 0) -> CommandResult:
        mission = self.navigator.mission
        if not mission.ready:
            return denied("Mission start denied: no mission uploaded")
        if not 0 <= first < len(mission.mission.items):
            return denied(f"Mission start denied: item {first} does not exist")
        if self.mission_check():
            return denied(f"Mission start denied: {self.mission_check()}")
        mission.restart(first)
        self._set_mode(FlightMode.MISSION)
        if self.status.armed:
            self._start_mission(first)
        else:
            # pymavlink's set_mode_auto and QGC's ArduPilot flow arm after starting; PX4 arms in Mission mode.
            mission.state = MissionState.NOT_STARTED
        return ACCEPTED

    def reposition(self, pos_ned, yaw: float | None = None, speed: float | None = None) -> CommandResult:
        """Fly to a NED point and hold there (DO_REPOSITION; PX4 switches to Hold). NaN keeps a coordinate."""
        if not self.flying:
            return denied("Reposition denied: not flying")
        target = model_from_ned(pos_ned)
        for i in range(3):
            if not math.isfinite(target[i]):
                target[i] = self.estimate.xi[i]
        if target[2] < REPOSITION_MIN_ALT:
            return denied("Reposition denied: target below 0.5 m above home")
        psi = wrap_pi(-yaw) if yaw is not None and math.isfinite(yaw) else self.navigator.psi_hold
        v = speed if speed is not None and math.isfinite(speed) and speed > 0 else None
        self._set_mode(FlightMode.HOLD)
        self.navigator.reposition(self.estimate, target, psi, None if v is None else min(v, self.settings.max_speed))
        return ACCEPTED

    def _begin_takeoff(self, alt: float) -> None:
        self._landed_at = None
        self._reset_control()
        self.navigator.takeoff(self.estimate, alt)

    def _start_mission(self, seq: int) -> None:
        self._landed_at = None
        self._reset_control()
        self.navigator.start_mission(self.estimate, seq)


_FAILSAFE_RESPONSES: dict[FailsafeAction, Callable[[Commander, tuple | None], object]] = {
    FailsafeAction.HOLD: lambda c, stop: c.enter_hold(stop),
    FailsafeAction.RETURN: lambda c, stop: c.return_to_launch(stop),
    FailsafeAction.LAND: lambda c, stop: c.land(None, stop),
    FailsafeAction.TERMINATE: lambda c, stop: c.terminate(),
}
"""What the commander does for each failsafe action (WARN only announces), given the decision's stop
point (NED m, or None: from where the vehicle is)."""
