"""The navigator: the flight task the vehicle flies now, the plan of steps after it, and the mission.

The commander decides (arming, the mode, failsafes) and calls the navigator to act; the navigator
turns manoeuvres (hold, take-off, go to, land, return, offboard) and mission items into flight tasks
(``autopilot.tasks``) one step at a time, and gives the control step the task's reference. It reads
the vehicle status (armed, mode, landed state) and never writes it. Model frame (x North, y West,
z up), origin at home; flight-clock times. No I/O here.

Return is PX4's RTL_TYPE 0, "return to closest safe point" (see ``autopilot.navigator.plans``):
climb to RTL_RETURN_ALT, fly to the nearest of home and the rally points (``rally``, set by the
application from the RALLY list; the choice is made once, where the Return starts, and announced
when there are rally points), land there. A failsafe that predicted a geofence breach hands Hold,
Return and Land a stop point: the vehicle first brakes to rest there (``Brake``), short of the
fence, and the manoeuvre starts from that point.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from autopilot.commander.command_result import ACCEPTED, CommandResult, denied
from autopilot.commander.landed import LandedState
from autopilot.commander.modes import FlightMode
from autopilot.commander.status import VehicleStatus
from autopilot.estimation.estimate import Estimate
from autopilot.events import MAV_SEVERITY_NOTICE, EventQueue, MissionCurrentChanged, StatusText
from autopilot.mission import CMD_NAV_RETURN_TO_LAUNCH, Mission, MissionItem
from autopilot.navigation.rally import RallyPoint, nearest
from autopilot.navigator.mission import FlyItem, MissionExecutor, MissionFinished, MissionState
from autopilot.navigator.offboard import OffboardSetpoints
from autopilot.navigator.plans import (
    TAKEOFF_RADIUS,
    BrakeStep,
    GotoStep,
    LandStep,
    PlanStep,
    WaitStep,
    item_plan,
    item_target,
    land_plan,
    return_plan,
)
from autopilot.navigator.speeds import default_speeds
from autopilot.tasks import Brake, FlightTask, Goto, Hold, Land, Offboard, Reference, Wait, plan_leg
from quadcore.frames import GeoOrigin, model_from_ned, ned_from_model, wrap_pi

if TYPE_CHECKING:
    from autopilot.flight import FlightSettings


class Navigator:
    """Flight tasks for the modes and the mission of one vehicle."""

    def __init__(self, settings: FlightSettings, status: VehicleStatus, events: EventQueue):
        self.settings = settings
        self.status = status
        self._events = events
        self.task: FlightTask | None = None
        """What the vehicle flies now (None: on the ground, or disarmed)."""
        self.plan: list[PlanStep] = []
        """The remaining steps of a composite manoeuvre (a Return, a mission item)."""
        self.psi_hold = 0.0
        """The yaw kept when a manoeuvre gives none, rad."""
        self.speeds = default_speeds(settings)
        self.mission = MissionExecutor(events)
        self.home: GeoOrigin | None = None
        self.offboard = OffboardSetpoints()
        self.rally: tuple[RallyPoint, ...] = ()
        """The rally points (safe points) a Return may go to instead of home (set by the application)."""

    @property
    def flying(self) -> bool:
        """Armed and flying a task."""
        return self.status.armed and self.task is not None

    @property
    def landing(self) -> bool:
        return isinstance(self.task, Land)

    def update_settings(self, settings: FlightSettings) -> None:
        self.settings = settings
        if not self.speeds.override:
            self.speeds = default_speeds(settings)

    # ----------------------------------------------------------------- the control step

    def reference(self, t: float) -> Reference:
        """What the controller tracks at flight time t, s (there must be a task)."""
        task = self.task
        offboard = isinstance(task, Offboard)
        if offboard and self.offboard.sim_stale(t, self.settings.offboard_loss_timeout):
            # Older than the time-out in simulated time, but the wall clock says the stream may still be
            # alive (a high speed-up): hold the point rather than fly on an old velocity for many seconds.
            task.vel = np.zeros(3)
        ref = task.reference(t)
        if offboard:
            task.advance(t)
        return ref

    def finish_task(self, est: Estimate) -> bool:
        """The task (not a landing: touchdown is the commander's) is done: go on with the plan or the
        mission. True when the manoeuvre is over and the vehicle now holds at its end."""
        if self.plan:
            self._next_step(est)
            return False
        if self.continue_mission(est):
            return False
        task = self.task
        if isinstance(task, Goto):
            self.task = Hold(task.target, task.psi)
            return True
        if isinstance(task, (Wait, Brake)):
            self.task = Hold(task.point, task.psi)
            return True
        return False

    def continue_mission(self, est: Estimate) -> bool:
        """In an active mission, the current item is done: on to the next. False if no mission flies."""
        if self.status.mode is not FlightMode.MISSION or not self.mission.active:
            return False
        self._start_item(est, self.mission.item_reached())
        return True

    def stop(self) -> None:
        """Touchdown or disarmed: no task."""
        self.task = None
        self.plan = []

    # ----------------------------------------------------------------- manoeuvres

    def hold_here(self, est: Estimate, text: str = "") -> None:
        self.plan = []
        self.task = Hold(est.xi.copy(), est.eta[2])
        if text:
            self._events.emit(StatusText(MAV_SEVERITY_NOTICE, text))

    def takeoff(self, est: Estimate, alt: float) -> None:
        """Climb straight up to alt, m above home."""
        self._goto(est, np.array([est.xi[0], est.xi[1], alt]), est.eta[2], min(TAKEOFF_RADIUS, self.settings.acceptance_radius))

    def brake(self, est: Estimate, stop: np.ndarray) -> None:
        """Come to rest at ``stop`` (m, ahead on the ground track), then hold it."""
        self.plan = [BrakeStep(np.array(stop, dtype=float))]
        self._next_step(est, continuing=False)

    def land(self, est: Estimate, xy: np.ndarray | None, stop: np.ndarray | None = None) -> None:
        """Land at xy, m (None: where the vehicle is); with ``stop`` (m), brake to rest there first and land on it."""
        if stop is not None:
            self.plan = [BrakeStep(np.array(stop, dtype=float)), LandStep()]
        else:
            xy = est.xi[:2] if xy is None else xy
            self.plan = land_plan(est.xi, xy, self.psi_hold, self.settings.acceptance_radius)
        self._next_step(est, continuing=False)

    def return_to_launch(self, est: Estimate, stop: np.ndarray | None = None) -> None:
        """Return to the nearest safe point and land (PX4 RTL_TYPE 0); with ``stop`` (m), brake to rest there first."""
        start = est.xi if stop is None else np.array(stop, dtype=float)
        destination = self.return_destination(start, announce=True)
        brake: list[PlanStep] = [] if stop is None else [BrakeStep(start)]
        self.plan = brake + return_plan(start, self.psi_hold, self.settings, destination)
        self._next_step(est, continuing=False)

    def return_destination(self, xi: np.ndarray, announce: bool = False) -> np.ndarray:
        """Where a Return from xi (m) lands: the nearest of home and the rally points (model frame, m)."""
        if not self.rally or self.home is None:
            return np.zeros(3)
        choice = nearest(self.rally, self.home, ned_from_model(xi))
        if announce:
            where = "home" if choice.is_home else f"rally point {choice.index}"
            self._events.emit(StatusText(MAV_SEVERITY_NOTICE, f"Return: to {where}, {choice.distance:.0f} m away"))
        dest = model_from_ned(choice.position_ned)
        dest[2] = 0.0  # the ground is flat at home's height: the landing ends there
        return dest

    def reposition(self, est: Estimate, target: np.ndarray, psi: float, speed: float | None) -> None:
        """Fly to target, m, and hold there; at ``speed``, m/s (None: the speed in force)."""
        self.plan = []
        self._goto(est, target, psi, self.settings.acceptance_radius, speed)

    def follow_offboard(self) -> None:
        """Fly the offboard setpoints (there must be some)."""
        self.offboard.task.restart()
        self.task = self.offboard.task
        self.plan = []

    def offboard_setpoint(self, est: Estimate | None, pos_ned, vel_ned, yaw: float | None, wall_time: float) -> None:
        """A SET_POSITION_TARGET_LOCAL_NED setpoint (NED, m and m/s; yaw rad clockwise from North)."""
        pos = None if pos_ned is None else model_from_ned(pos_ned)
        vel = None if vel_ned is None else model_from_ned(vel_ned)
        psi = None if yaw is None or not math.isfinite(yaw) else wrap_pi(-yaw)
        start = est.xi if est is not None else np.zeros(3)
        self.offboard.receive(pos, vel, psi, start, self.psi_hold, est.t if est is not None else 0.0, wall_time)

    def set_speed(self, speed: float) -> CommandResult:
        """DO_CHANGE_SPEED as a command: horizontal speed, m/s; negative: back to the parameter's."""
        if not math.isfinite(speed):
            return denied("speed must be a number")
        if speed < 0:
            self.speeds = default_speeds(self.settings)
        elif speed == 0:
            return denied("speed 0 would never arrive")
        else:
            self.speeds = replace(self.speeds, horizontal=min(speed, self.settings.max_speed), override=True)
        return ACCEPTED

    def _goto(self, est: Estimate, target: np.ndarray, psi: float, radius: float, speed: float | None = None) -> None:
        """Plan a leg from where the vehicle really is (as in Fig. 14) and fly it."""
        s, v = self.settings, self.speeds
        leg = plan_leg(est.xi.copy(), target, est.t, v.horizontal if speed is None else speed, v.climb, v.descent,
                       s.acc_horizontal, s.acc_vertical)  # fmt: skip
        self.task = Goto(leg, psi, radius)
        self.psi_hold = psi

    def _next_step(self, est: Estimate, continuing: bool = True) -> None:
        """Start the plan's next step. ``continuing``: the step follows the current task in the same
        manoeuvre (False for a Land or Return commanded now: a landing then starts where the vehicle
        is, not at the target of a leg it was flying, as PX4 lands where it is)."""
        step = self.plan.pop(0)
        if isinstance(step, GotoStep):
            self._goto(est, step.target, step.psi, step.radius)
            return
        if isinstance(step, BrakeStep):
            self.task = Brake(est.xi, est.xi_dot, step.point, est.t, self.psi_hold)
            return
        # Wait or land on the point the previous leg (or brake) aimed at, not wherever its acceptance
        # radius let us stop.
        aimed = self.task.target if continuing and isinstance(self.task, (Goto, Brake)) else None
        if isinstance(step, WaitStep):
            point = aimed if aimed is not None else est.xi.copy()
            self.task = Wait(point, self.psi_hold, est.t + step.seconds)
        elif isinstance(step, LandStep):
            self.task = Land(aimed if aimed is not None else est.xi, est.xi[2], est.t, self.settings.land_speed, self.psi_hold)

    # ----------------------------------------------------------------- missions

    def set_mission(self, est: Estimate | None, mission: Mission) -> None:
        """A newly accepted mission replaces the old one; progress restarts at its first item."""
        self.mission.load(mission)
        st = self.status
        if st.mode is FlightMode.MISSION and st.armed and st.landed_state is not LandedState.ON_GROUND:
            self.hold_here(est, "mission replaced in flight: holding")
        self._events.emit(MissionCurrentChanged(0))

    def start_mission(self, est: Estimate, seq: int) -> None:
        """Fly the mission from item seq (from 0: with the parameters' speeds)."""
        if seq == 0:
            self.speeds = default_speeds(self.settings)
        self.mission.state = MissionState.ACTIVE
        self._start_item(est, seq)

    def set_current_item(self, est: Estimate | None, seq: int, reset_jumps: bool = False) -> CommandResult:
        """MISSION_SET_CURRENT / DO_SET_MISSION_CURRENT: seq -1 keeps the item; in flight in Mission mode
        the vehicle flies to it at once."""
        m = self.mission
        if not m.ready:
            return denied("no mission")
        if seq == -1:
            seq = m.seq
        if not 0 <= seq < len(m.mission.items):
            return denied(f"Mission item {seq} does not exist")
        if reset_jumps:
            m.reset_jumps()
        m.seq = seq
        if self.status.mode is FlightMode.MISSION and self.flying:
            self._start_item(est, seq)
        self._events.emit(MissionCurrentChanged(seq))
        return ACCEPTED

    def _start_item(self, est: Estimate, seq: int) -> None:
        """Begin mission item seq; DO items complete at once (``MissionExecutor.walk``)."""
        step, self.speeds = self.mission.walk(seq, self.speeds, self.settings)
        if isinstance(step, FlyItem):
            self.plan = self._item_plan(est, step.item)
            self._next_step(est)
        elif isinstance(step, MissionFinished):
            if self.flying and not self.landing:
                self.hold_here(est)
        elif self.flying:  # a DO_JUMP loop: stopped
            self.hold_here(est)

    def _item_plan(self, est: Estimate, item: MissionItem) -> list[PlanStep]:
        target = item_target(item, self.home, est.xi)
        on_ground = self.status.landed_state is LandedState.ON_GROUND
        return_to = self.return_destination(est.xi, announce=True) if item.command == CMD_NAV_RETURN_TO_LAUNCH else None
        return item_plan(item, est.xi, target, on_ground, self.psi_hold, self.settings, return_to)
