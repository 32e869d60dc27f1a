"""The flight code of one vehicle, composed as PX4's: commander, navigator, flight tasks, control.

``FlightController.step(estimate)`` is one control step, on the estimate's simulated time::

    estimate -> flight clock -> commander (arming, failsafes, landed state, task progress)
             -> navigator's flight task -> reference -> integrated PD (Eq. 29-30)
             -> feasible allocation (Eq. 24) -> rotor-speed commands

Commands from the ground station (arm, modes, take-off, ...) go to the commander, which decides
and has the navigator act; they answer with a ``CommandResult`` carrying the MAVLink result code.
Events (``autopilot.events``: item reached, messages for the operator, ...) are queued for the
telemetry to send.

Frames: the paper's model frame (x North, y West, z up), origin at home, which is also the
ground (z = 0). No I/O here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from autopilot.commander.command_result import CommandResult
from autopilot.commander.commander import Commander
from autopilot.commander.flight_clock import FlightClock
from autopilot.commander.landed import LandedState
from autopilot.commander.modes import FlightMode
from autopilot.commander.saturation import SaturationState, track_saturation
from autopilot.commander.status import VehicleStatus
from autopilot.control.control_step import ControlStep
from autopilot.leg_step import step_on_leg
from autopilot.control.integrated_pd import IntegratedPD, IntegratedPDGains, pack_vehicle
from autopilot.estimation.estimate import Estimate
from autopilot.events import Event, EventQueue
from autopilot.mission import Mission
from autopilot.navigator.mission import MissionState
from autopilot.navigator.navigator import Navigator
from autopilot.tasks.goto import Goto
from quadcore.frames import GeoOrigin, ned_from_model
from quadcore.model.params import VehicleParams

__all__ = ["CommandResult", "FlightController", "FlightMode", "FlightSettings", "LandedState", "MissionState"]


@dataclass(frozen=True)
class FlightSettings:
    """The autopilot's configuration, built from its parameters.

    No defaults here: the parameter table (``autopilot.parameters``) is the one source of them,
    and ``autopilot.parameters.default_flight_settings()`` builds this from it.
    """

    vehicle: VehicleParams
    """The vehicle model the autopilot believes (may differ from the plant)."""
    gains: IntegratedPDGains
    """Gains of the mission controller (Eq. 29-30 structure)."""
    cruise_speed: float
    """Horizontal cruise speed of mission legs, m/s (MPC_XY_CRUISE)."""
    max_speed: float
    """Upper bound for DO_CHANGE_SPEED, m/s (MPC_XY_VEL_MAX)."""
    climb_speed: float
    """Maximum climb rate, m/s (MPC_Z_VEL_MAX_UP)."""
    descent_speed: float
    """Maximum descent rate in flight, m/s (MPC_Z_VEL_MAX_DN)."""
    acc_horizontal: float
    """Peak horizontal acceleration of planned legs, m/s^2 (MPC_ACC_HOR)."""
    acc_vertical: float
    """Peak vertical acceleration of planned legs, m/s^2 (MPC_ACC_VERT)."""
    acceptance_radius: float
    """Waypoint acceptance radius when the item gives none, m (NAV_ACC_RAD)."""
    takeoff_alt: float
    """Take-off altitude above home when none is given, m (MIS_TAKEOFF_ALT)."""
    rtl_alt: float
    """Return altitude above home, m (RTL_RETURN_ALT)."""
    land_speed: float
    """Final descent rate, m/s (MPC_LAND_SPEED)."""
    disarm_land_delay: float
    """Auto-disarm delay after touchdown, s of sim time (COM_DISARM_LAND)."""
    disarm_preflight_delay: float
    """Auto-disarm delay when armed on the ground and not taking off, s of sim time (COM_DISARM_PRFLT)."""
    offboard_loss_timeout: float
    """Offboard setpoints older than this (sim and wall clock) end offboard flight, s (COM_OF_LOSS_T)."""
    idle_speed: float = 300.0
    """Rotor speed when armed on the ground, rad/s (spinning, far below lift-off)."""


_FLYING = (LandedState.IN_AIR, LandedState.TAKEOFF)
"""Landed states in which a saturated step counts towards the saturation warning."""


class FlightController:
    """Modes, missions and the control loop of one vehicle, on simulated time (the app's one entry)."""

    def __init__(self, settings: FlightSettings | None = None):
        if settings is None:
            from autopilot.parameters import default_flight_settings  # the table imports this module's types

            settings = default_flight_settings()
        self.settings = settings
        self.events = EventQueue()
        self.status = VehicleStatus()
        self.clock = FlightClock()
        self.navigator = Navigator(settings, self.status, self.events)
        self.commander = Commander(settings, self.status, self.navigator, self.clock, self.events, self._reset_control)
        self._pd = IntegratedPD(settings.gains)
        self._control = ControlStep(self._pd, pack_vehicle(settings.vehicle))
        self._ref_pos: tuple | None = None
        self._ref_leg: tuple | None = None
        """(leg, t) when the last step tracked a Goto leg at t, s: its reference position is leg.motion(t)'s,
        worked out only when asked (``setpoint_ned``); otherwise ``_ref_pos`` is the last step's."""
        self._saturation = SaturationState()

    # ----------------------------------------------------------------- the control step

    def step(self, est: Estimate, wall_time: float | None = None) -> np.ndarray:
        """One control step at est.t; returns the rotor-speed commands, rad/s."""
        est, dt = self.clock.on_step(est)
        self.commander.update(est, wall_time)
        status = self.status
        if not status.armed:
            return np.zeros(4)
        task = self.navigator.task
        if task is None:
            self.commander.ground_idle(est, wall_time)
            return np.full(4, self.settings.idle_speed)
        t = est.t
        if type(task) is Goto:
            # navigator.reference(t) is the leg's motion at t here: evaluated inside the compiled step.
            leg = task.leg
            alloc = step_on_leg(self._control, dt, est.xi, est.xi_dot, est.xi_ddot, est.eta, est.nu, t, leg, task.psi)
            self._ref_leg = (leg, t)
        else:
            ref = self.navigator.reference(t)
            alloc = self._control(dt, est.xi, est.xi_dot, est.xi_ddot, est.eta, est.nu, ref.pos, ref.vel, ref.acc,
                                  ref.psi)  # fmt: skip
            self._ref_pos = ref.pos
            self._ref_leg = None
        self._saturation, warning = track_saturation(self._saturation, t, alloc, status.landed_state in _FLYING)
        if warning is not None:
            self.events.emit(warning)
        return alloc.w

    def _reset_control(self) -> None:
        self._pd.reset()

    # ----------------------------------------------------------------- configuration

    def update_settings(self, settings: FlightSettings) -> None:
        """New parameters (gains, speeds, vehicle model) take effect at the next step."""
        gains_changed = settings.gains != self.settings.gains
        self.settings = self.commander.settings = settings
        if gains_changed:
            self._pd = IntegratedPD(settings.gains)
        self._control = ControlStep(self._pd, pack_vehicle(settings.vehicle))
        self.navigator.update_settings(settings)

    def set_home(self, origin: GeoOrigin) -> None:
        if origin != self.home:
            self.home = origin

    def set_mission(self, mission: Mission) -> None:
        """A newly accepted mission replaces the old one; progress restarts at its first item."""
        self.navigator.set_mission(self.estimate, mission)

    def drain_events(self) -> list[Event]:
        return self.events.drain()

    # ----------------------------------------------------------------- commands

    def arm(self, force: bool = False) -> CommandResult:
        return self.commander.arm(force)

    def disarm(self, force: bool = False) -> CommandResult:
        return self.commander.disarm(force)

    def set_mode(self, mode: FlightMode) -> CommandResult:
        return self.commander.set_mode(mode)

    def takeoff(self, alt_rel: float | None) -> CommandResult:
        return self.commander.takeoff(alt_rel)

    def land(self, ned_xy: tuple | None = None) -> CommandResult:
        return self.commander.land(ned_xy)

    def return_to_launch(self) -> CommandResult:
        return self.commander.return_to_launch()

    def start_mission(self, first: int = 0) -> CommandResult:
        return self.commander.start_mission(first)

    def reposition(self, pos_ned, yaw: float | None = None, speed: float | None = None) -> CommandResult:
        """Fly to a NED point and hold there (DO_REPOSITION; PX4 switches to Hold). NaN keeps a coordinate."""
        return self.commander.reposition(pos_ned, yaw, speed)

    def position_lost(self) -> None:
        """Failsafe (PX4's position-loss action without RC): see ``autopilot.commander.failsafe.PositionLoss``."""
        self.commander.position_lost()

    def set_current_item(self, seq: int, reset_jumps: bool = False) -> CommandResult:
        return self.navigator.set_current_item(self.estimate, seq, reset_jumps)

    def set_speed(self, speed: float) -> CommandResult:
        return self.navigator.set_speed(speed)

    def offboard_setpoint(self, pos_ned, vel_ned, yaw: float | None, wall_time: float) -> None:
        """A SET_POSITION_TARGET_LOCAL_NED setpoint (NED, m and m/s; yaw rad clockwise from North)."""
        self.navigator.offboard_setpoint(self.estimate, pos_ned, vel_ned, yaw, wall_time)

    # ----------------------------------------------------------------- state, for the telemetry and the app

    @property
    def armed(self) -> bool:
        return self.status.armed

    @property
    def mode(self) -> FlightMode:
        return self.status.mode

    @property
    def landed_state(self) -> LandedState:
        return self.status.landed_state

    @property
    def estimate(self) -> Estimate | None:
        """The latest estimate, on the flight clock."""
        return self.commander.estimate

    @property
    def home(self) -> GeoOrigin | None:
        return self.navigator.home

    @home.setter
    def home(self, origin: GeoOrigin | None) -> None:
        self.navigator.home = origin

    @property
    def mission(self) -> Mission | None:
        return self.navigator.mission.mission

    @property
    def mission_seq(self) -> int:
        return self.navigator.mission.seq

    @property
    def mission_state(self) -> MissionState:
        return self.navigator.mission.state

    @property
    def sim_healthy(self) -> bool:
        """False while the simulator link is down (set by the app): no arming on a stale estimate."""
        return self.commander.sim_healthy

    @sim_healthy.setter
    def sim_healthy(self, healthy: bool) -> None:
        self.commander.sim_healthy = healthy

    @property
    def prearm_check(self) -> Callable[[], str]:
        """The estimator's and sensors' pre-arm checks (set by the app): '' or why arming is refused."""
        return self.commander.prearm_check

    @prearm_check.setter
    def prearm_check(self, check: Callable[[], str]) -> None:
        self.commander.prearm_check = check

    @property
    def position_valid(self) -> bool:
        """The horizontal position can be trusted (set by the app each step)."""
        return self.commander.position_valid

    @position_valid.setter
    def position_valid(self, valid: bool) -> None:
        self.commander.position_valid = valid

    @property
    def saturations(self) -> int:
        """Control steps whose thrust and torques the rotors could not all deliver (Eq. 24 infeasible)."""
        return self._saturation.count

    @property
    def setpoint_ned(self) -> np.ndarray | None:
        """The position the controller is tracking now, NED m (POSITION_TARGET_LOCAL_NED)."""
        offboard = self.navigator.offboard.task
        if self.mode is FlightMode.OFFBOARD and offboard is not None:
            return ned_from_model(offboard.point)
        if not self.armed:
            return None
        if self._ref_leg is not None:
            leg, t = self._ref_leg
            return ned_from_model(leg.motion(t)[0])
        if self._ref_pos is None:
            return None
        return ned_from_model(self._ref_pos)
