"""Flight modes and the mission executor: a state machine on simulated time.

``FlightController.step(estimate)`` is one control step: it advances the
active task (take-off, go to, hold, land, ...) on the estimate's simulated
time, asks the task for a reference (position, velocity, acceleration, yaw),
runs the integrated PD controller (Eq. 29-30) and the feasible allocation
(Eq. 24) and returns rotor-speed commands. Commands from the ground station
(arm, modes, take-off, ...) change the mode and the task; they answer with a
``CommandResult`` carrying the MAVLink result code. Events (item reached,
messages for the operator) are queued for the telemetry to send.

Frames: the paper's model frame (x North, y West, z up), origin at home,
which is also the ground (z = 0). No I/O here.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Callable, NamedTuple

import numpy as np

from autopilot.control.allocation import allocate
from autopilot.estimation.estimate import Estimate
from autopilot.control.integrated_pd import IntegratedPD, IntegratedPDGains
from autopilot.mission import (
    CMD_DO_CHANGE_SPEED,
    CMD_DO_JUMP,
    CMD_DO_LAND_START,
    CMD_NAV_LAND,
    CMD_NAV_LOITER_TIME,
    CMD_NAV_LOITER_UNLIM,
    CMD_NAV_RETURN_TO_LAUNCH,
    CMD_NAV_TAKEOFF,
    CMD_NAV_WAYPOINT,
    Mission,
    MissionItem,
    item_position_ned,
)
from autopilot.trajectory.jounce import Leg
from quadcore.frames import GeoOrigin, model_from_ned, ned_from_model, wrap_pi
from quadcore.model.params import VehicleParams

# MAVLink constants used here (values from common.xml).
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_TEMPORARILY_REJECTED = 1
MAV_RESULT_DENIED = 2
MAV_RESULT_FAILED = 4
MAV_SEVERITY_CRITICAL = 2
MAV_SEVERITY_WARNING = 4
MAV_SEVERITY_NOTICE = 5
MAV_SEVERITY_INFO = 6


SATURATION_TAU_S = 0.5
"""Time constant, s, of the low-passed share of saturated control steps behind "Rotors saturated"."""
SATURATION_SHARE = 0.5
"""Share (0..1) of saturated steps, low-passed, at which the warning is given: ~0.35 s of continuous saturation."""


class FlightMode(enum.Enum):
    """The flight modes, with PX4's meanings (the encoding lives in autopilot.mavlink.modes)."""

    HOLD = "hold"
    MISSION = "mission"
    RETURN = "return"
    LAND = "land"
    TAKEOFF = "takeoff"
    OFFBOARD = "offboard"


class LandedState(enum.IntEnum):
    """MAV_LANDED_STATE."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


_NEEDS_POSITION = frozenset({FlightMode.HOLD, FlightMode.MISSION, FlightMode.RETURN, FlightMode.TAKEOFF})
"""Modes that hold or fly to positions: refused, and left by the failsafe, without a position estimate."""


class MissionState(enum.IntEnum):
    """MISSION_STATE."""

    UNKNOWN = 0
    NO_MISSION = 1
    NOT_STARTED = 2
    ACTIVE = 3
    PAUSED = 4
    COMPLETE = 5


@dataclass(frozen=True)
class CommandResult:
    """The outcome of a command: a MAV_RESULT code and, if not empty, a message for the operator."""

    result: int
    text: str = ""


@dataclass(frozen=True)
class Event:
    """Something the ground stations are told about (MISSION_ITEM_REACHED, STATUSTEXT, ...)."""

    kind: str
    """"item_reached", "statustext", "mode", "armed", "landed" or "mission_current"."""
    seq: int = -1
    severity: int = MAV_SEVERITY_INFO
    text: str = ""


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


class Reference(NamedTuple):
    """What the controller tracks: position (m), velocity (m/s), acceleration (m/s^2), model frame, and yaw (rad).

    A NamedTuple of plain 3-tuples, not arrays: one is built every control step.
    """

    pos: tuple
    vel: tuple
    acc: tuple
    psi: float


_ZERO = (0.0, 0.0, 0.0)


def _euler_rates(eta, nu) -> tuple[float, float, float]:
    """eta_dot = W_eta^-1 nu (Eq. 4) on floats: the matrix product for one control step."""
    phi, theta, _ = eta.tolist()
    p, q, r = nu.tolist()
    sph, cph, cth, tth = math.sin(phi), math.cos(phi), math.cos(theta), math.tan(theta)
    return (p + (sph * q + cph * r) * tth, cph * q - sph * r, (sph * q + cph * r) / cth)  # Eq. 4 (ERRATA E3)


class _Task:
    """One thing the vehicle is doing; ``update`` returns True when it is done."""

    def reference(self, t: float) -> Reference:
        raise NotImplementedError

    def update(self, est: Estimate) -> bool:
        return False


class _Hold(_Task):
    """Stay at a point."""

    def __init__(self, point: np.ndarray, psi: float):
        self.point = np.array(point, dtype=float)
        self.psi = psi

    def reference(self, t: float) -> Reference:
        return Reference(tuple(self.point.tolist()), _ZERO, _ZERO, self.psi)


class _Goto(_Task):
    """Fly a jounce-planned leg (Section 5.1) to a point; done once within the radius there."""

    def __init__(self, leg: Leg, psi: float, radius: float):
        self.leg = leg
        self.psi = psi
        self.radius = radius
        self.target = np.array(leg.end, dtype=float)

    def reference(self, t: float) -> Reference:
        pos, vel, acc = self.leg.motion(t)
        return Reference(pos, vel, acc, self.psi)

    def update(self, est: Estimate) -> bool:
        return float(np.linalg.norm(est.xi - self.target)) <= self.radius


class _Land(_Task):
    """Descend at the landing rate over a point until touchdown is detected."""

    TOUCHDOWN_ALT = 0.1  # m above ground
    TOUCHDOWN_SPEED = 0.2  # m/s
    TOUCHDOWN_TIME = 0.5  # s the two must hold

    def __init__(self, xy: np.ndarray, z0: float, t0: float, speed: float, psi: float):
        self.xy = np.array(xy[:2], dtype=float)
        self.z0 = z0
        self.t0 = t0
        self.speed = speed
        self.psi = psi
        self._still_since: float | None = None

    def reference(self, t: float) -> Reference:
        # Aim a little below the ground so that thrust keeps falling through touchdown.
        z = max(self.z0 - self.speed * (t - self.t0), -0.5)
        vz = -self.speed if z > -0.5 else 0.0
        return Reference((float(self.xy[0]), float(self.xy[1]), z), (0.0, 0.0, vz), _ZERO, self.psi)

    def update(self, est: Estimate) -> bool:
        low = est.xi[2] <= self.TOUCHDOWN_ALT and float(np.linalg.norm(est.xi_dot)) <= self.TOUCHDOWN_SPEED
        if not low:
            self._still_since = None
            return False
        if self._still_since is None:
            self._still_since = est.t
        return est.t - self._still_since >= self.TOUCHDOWN_TIME


class _Wait(_Task):
    """Hold a point for a while (waypoint hold time, NAV_LOITER_TIME)."""

    def __init__(self, point: np.ndarray, psi: float, until: float):
        self.hold = _Hold(point, psi)
        self.until = until

    def reference(self, t: float) -> Reference:
        return self.hold.reference(t)

    def update(self, est: Estimate) -> bool:
        return est.t >= self.until


class _Offboard(_Task):
    """Follow SET_POSITION_TARGET_LOCAL_NED setpoints (position, velocity or both)."""

    def __init__(self, point: np.ndarray, psi: float):
        self.point = np.array(point, dtype=float)
        self.vel = np.zeros(3)
        self.psi = psi
        self._t_last: float | None = None

    def set(self, pos: np.ndarray | None, vel: np.ndarray | None, psi: float | None) -> None:
        if pos is not None:
            self.point = np.array(pos, dtype=float)
        self.vel = np.zeros(3) if vel is None else np.array(vel, dtype=float)
        if psi is not None:
            self.psi = psi

    def reference(self, t: float) -> Reference:
        return Reference(tuple(self.point.tolist()), tuple(self.vel.tolist()), _ZERO, self.psi)

    def advance(self, t: float) -> None:
        # A velocity setpoint moves the reference point, so position error does not fight it.
        if self._t_last is not None:
            self.point = self.point + self.vel * (t - self._t_last)
        self._t_last = t


def _no_objection() -> str:
    return ""


class FlightController:
    """Modes, missions and the control loop of one vehicle, on simulated time."""

    def __init__(self, settings: FlightSettings | None = None):
        if settings is None:
            from autopilot.parameters import default_flight_settings  # the table imports this module's types

            settings = default_flight_settings()
        self.settings = settings
        self._pd = IntegratedPD(self.settings.gains)
        self.armed = False
        self.mode = FlightMode.HOLD
        self.landed_state = LandedState.ON_GROUND
        self.mission: Mission | None = None
        self.mission_seq = 0
        self.mission_state = MissionState.NO_MISSION
        self.home: GeoOrigin | None = None
        self.estimate: Estimate | None = None
        self._ref_pos: tuple | None = None
        self._events: list[Event] = []
        self._task: _Task | None = None
        self._plan: list = []  # remaining steps of a composite manoeuvre (RTL, mission item)
        self._speed = self.settings.cruise_speed
        self._jump_left: dict[int, int] = {}
        self._t_prev: float | None = None
        self._armed_at = 0.0
        self._landed_at: float | None = None
        self._offboard: _Offboard | None = None
        self._offboard_wall = -math.inf
        self._offboard_sim = -math.inf
        self._psi_hold = 0.0
        self._epoch_us: int | None = None
        self._last_t_us: int | None = None
        self._armed_wall: float | None = None
        self._takeoff_target: float | None = None
        self._speed_override = False  # a DO_CHANGE_SPEED is in force (else the cruise speed parameter)
        self._climb_speed = self.settings.climb_speed
        self._descent_speed = self.settings.descent_speed
        self._wall_now: float | None = None
        self.sim_healthy = True
        """False while the simulator link is down (set by the app): no arming on a stale estimate."""
        self.prearm_check: Callable[[], str] = _no_objection
        """The estimator's and sensors' pre-arm checks (set by the app): '' or why arming is refused."""
        self.position_valid = True
        """The estimate's horizontal position can be trusted (set by the app each step). When it stops
        being so in flight, the position-loss failsafe lands; modes that need a position are refused."""
        self.saturations = 0
        """Control steps whose thrust and torques the rotors could not all deliver (Eq. 24 infeasible)."""
        self._saturation_told = -math.inf
        self._saturation_level = 0.0  # low-passed share of saturated steps, 0..1 (see _track_saturation)
        self._saturation_t: float | None = None

    # ----------------------------------------------------------------- configuration

    def update_settings(self, settings: FlightSettings) -> None:
        """New parameters (gains, speeds, vehicle model) take effect at the next step."""
        gains_changed = settings.gains != self.settings.gains
        self.settings = settings
        if gains_changed:
            self._pd = IntegratedPD(settings.gains)
        if not self._speed_override:
            self._reset_speeds()

    def _reset_speeds(self) -> None:
        """Back to the parameters' speeds (a mission start, a mode change, -2 in DO_CHANGE_SPEED)."""
        s = self.settings
        self._speed, self._climb_speed, self._descent_speed = s.cruise_speed, s.climb_speed, s.descent_speed
        self._speed_override = False

    def set_home(self, origin: GeoOrigin) -> None:
        if origin != self.home:
            self.home = origin

    def set_mission(self, mission: Mission) -> None:
        """A newly accepted mission replaces the old one; progress restarts at its first item."""
        self.mission = mission
        self.mission_seq = 0
        self._jump_left = {}
        self.mission_state = MissionState.NOT_STARTED if mission.items else MissionState.NO_MISSION
        if self.mode is FlightMode.MISSION and self.armed and self.landed_state is not LandedState.ON_GROUND:
            self._hold_here("mission replaced in flight: holding")
        self._event("mission_current", seq=0)

    def drain_events(self) -> list[Event]:
        events, self._events = self._events, []
        return events

    # ----------------------------------------------------------------- commands

    def arm(self, force: bool = False) -> CommandResult:
        if self.armed:
            return CommandResult(MAV_RESULT_ACCEPTED)
        if not force:
            reason = self._prearm_failure()
            if reason:
                return CommandResult(MAV_RESULT_DENIED, f"Arming denied: {reason}")
        self.armed = True
        self._restart_flight_clock()
        self._armed_at = self.estimate.t if self.estimate else 0.0
        self._armed_wall = None
        self._pd.reset()
        self._event("armed", text="armed")
        if self.mode is FlightMode.MISSION and self._mission_ready():
            self._start_mission_items()
        elif self.mode is FlightMode.TAKEOFF:
            self._begin_takeoff(self._takeoff_target or self.settings.takeoff_alt)
        return CommandResult(MAV_RESULT_ACCEPTED)

    def disarm(self, force: bool = False) -> CommandResult:
        if not self.armed:
            return CommandResult(MAV_RESULT_ACCEPTED)
        if self.landed_state not in (LandedState.ON_GROUND,) and not force:
            return CommandResult(MAV_RESULT_DENIED, "Disarming denied: vehicle is flying (use force to stop the motors)")
        self._disarm("disarmed")
        return CommandResult(MAV_RESULT_ACCEPTED)

    def set_mode(self, mode: FlightMode) -> CommandResult:
        if mode in _NEEDS_POSITION and not self.position_valid and self.armed:
            return CommandResult(MAV_RESULT_DENIED, f"{mode.value} denied: no valid position estimate")
        if mode is FlightMode.MISSION:
            if not self._mission_ready():
                return CommandResult(MAV_RESULT_DENIED, "Mission mode denied: no mission uploaded")
            self._set_mode(mode)
            if self.armed:
                if self.mission_state is MissionState.COMPLETE:
                    self.mission_seq = 0
                    self._jump_left = {}
                self._start_mission_items(self.mission_seq)
            elif self.mission_state is MissionState.COMPLETE:
                self.mission_seq = 0
                self.mission_state = MissionState.NOT_STARTED
            return CommandResult(MAV_RESULT_ACCEPTED)
        if mode is FlightMode.HOLD:
            self._set_mode(mode)
            if self._flying():
                self._hold_here()
            return CommandResult(MAV_RESULT_ACCEPTED)
        if mode is FlightMode.TAKEOFF:
            return self.takeoff(None)
        if mode is FlightMode.LAND:
            return self.land()
        if mode is FlightMode.RETURN:
            return self.return_to_launch()
        if mode is FlightMode.OFFBOARD:
            return self._enter_offboard()
        return CommandResult(MAV_RESULT_DENIED, f"mode {mode} not supported")

    def takeoff(self, alt_rel: float | None) -> CommandResult:
        alt = self.settings.takeoff_alt if alt_rel is None or not math.isfinite(alt_rel) else float(alt_rel)
        if alt <= 0.2:
            return CommandResult(MAV_RESULT_DENIED, f"Takeoff denied: altitude {alt:.2f} m is too low")
        if self._flying() and self.landed_state is not LandedState.ON_GROUND:
            return CommandResult(MAV_RESULT_DENIED, "Takeoff denied: already flying")
        self._takeoff_target = alt
        self._set_mode(FlightMode.TAKEOFF)
        if self.armed:
            self._begin_takeoff(alt)
        return CommandResult(MAV_RESULT_ACCEPTED)

    def land(self, ned_xy: tuple | None = None) -> CommandResult:
        if not self.armed or self.landed_state is LandedState.ON_GROUND:
            self._set_mode(FlightMode.LAND)
            return CommandResult(MAV_RESULT_ACCEPTED)
        self._set_mode(FlightMode.LAND)
        est = self.estimate
        xy = est.xi[:2] if ned_xy is None else model_from_ned([ned_xy[0], ned_xy[1], 0.0])[:2]
        self._plan = []
        if float(np.linalg.norm(xy - est.xi[:2])) > self.settings.acceptance_radius:
            self._plan.append(("goto", np.array([xy[0], xy[1], est.xi[2]]), self._psi_hold, self.settings.acceptance_radius))
        self._plan.append(("land",))
        self._next_plan_step()
        return CommandResult(MAV_RESULT_ACCEPTED)

    def return_to_launch(self) -> CommandResult:
        if not self._flying():
            return CommandResult(MAV_RESULT_DENIED, "Return denied: not flying")
        self._set_mode(FlightMode.RETURN)
        self._plan = self._rtl_plan()
        self._next_plan_step()
        return CommandResult(MAV_RESULT_ACCEPTED)

    def start_mission(self, first: int = 0) -> CommandResult:
        if not self._mission_ready():
            return CommandResult(MAV_RESULT_DENIED, "Mission start denied: no mission uploaded")
        if not 0 <= first < len(self.mission.items):
            return CommandResult(MAV_RESULT_DENIED, f"Mission start denied: item {first} does not exist")
        self.mission_seq = first
        self._jump_left = {}
        self._set_mode(FlightMode.MISSION)
        if self.armed:
            self._start_mission_items(first)
            return CommandResult(MAV_RESULT_ACCEPTED)
        # pymavlink's set_mode_auto and QGC's ArduPilot flow arm after starting; PX4 arms in Mission mode.
        self.mission_state = MissionState.NOT_STARTED
        return CommandResult(MAV_RESULT_ACCEPTED)

    def set_current_item(self, seq: int, reset_jumps: bool = False) -> CommandResult:
        if self.mission is None or not self.mission.items:
            return CommandResult(MAV_RESULT_DENIED, "no mission")
        if seq == -1:
            seq = self.mission_seq
        if not 0 <= seq < len(self.mission.items):
            return CommandResult(MAV_RESULT_DENIED, f"Mission item {seq} does not exist")
        if reset_jumps:
            self._jump_left = {}
            if self.mission_state is MissionState.COMPLETE:
                self.mission_state = MissionState.NOT_STARTED
        self.mission_seq = seq
        if self.mode is FlightMode.MISSION and self._flying():
            self._start_item(seq)
        self._event("mission_current", seq=seq)
        return CommandResult(MAV_RESULT_ACCEPTED)

    def set_speed(self, speed: float) -> CommandResult:
        if not math.isfinite(speed):
            return CommandResult(MAV_RESULT_DENIED, "speed must be a number")
        if speed < 0:
            self._reset_speeds()
        elif speed == 0:
            return CommandResult(MAV_RESULT_DENIED, "speed 0 would never arrive")
        else:
            self._speed = min(speed, self.settings.max_speed)
            self._speed_override = True
        return CommandResult(MAV_RESULT_ACCEPTED)

    def reposition(self, pos_ned, yaw: float | None = None, speed: float | None = None) -> CommandResult:
        """Fly to a NED point and hold there (DO_REPOSITION; PX4 switches to Hold). NaN keeps a coordinate."""
        if not self._flying():
            return CommandResult(MAV_RESULT_DENIED, "Reposition denied: not flying")
        target = model_from_ned(pos_ned)
        for i in range(3):
            if not math.isfinite(target[i]):
                target[i] = self.estimate.xi[i]
        if target[2] < 0.5:
            return CommandResult(MAV_RESULT_DENIED, "Reposition denied: target below 0.5 m above home")
        psi = wrap_pi(-yaw) if yaw is not None and math.isfinite(yaw) else self._psi_hold
        v = speed if speed is not None and math.isfinite(speed) and speed > 0 else None
        self._set_mode(FlightMode.HOLD)
        self._plan = []
        self._goto(target, psi, self.settings.acceptance_radius, speed=None if v is None else min(v, self.settings.max_speed))
        return CommandResult(MAV_RESULT_ACCEPTED)

    def offboard_setpoint(self, pos_ned, vel_ned, yaw: float | None, wall_time: float) -> None:
        """A SET_POSITION_TARGET_LOCAL_NED setpoint (NED, m and m/s; yaw rad clockwise from North)."""
        pos = None if pos_ned is None else model_from_ned(pos_ned)
        vel = None if vel_ned is None else model_from_ned(vel_ned)
        psi = None if yaw is None or not math.isfinite(yaw) else wrap_pi(-yaw)
        if self._offboard is None:
            start = self.estimate.xi if self.estimate is not None else np.zeros(3)
            self._offboard = _Offboard(start, self._psi_hold)
        self._offboard.set(pos, vel, psi)
        self._offboard_wall = wall_time
        self._offboard_sim = self.estimate.t if self.estimate is not None else 0.0

    def _enter_offboard(self) -> CommandResult:
        if self._offboard is None:
            return CommandResult(MAV_RESULT_DENIED, "Offboard denied: no setpoint received yet")
        timeout = self.settings.offboard_loss_timeout
        sim_age = (self.estimate.t if self.estimate is not None else 0.0) - self._offboard_sim
        wall_age = math.inf if self._wall_now is None else self._wall_now - self._offboard_wall
        if sim_age > timeout and wall_age > timeout:
            return CommandResult(MAV_RESULT_DENIED, "Offboard denied: setpoints are not streaming (send them first)")
        self._set_mode(FlightMode.OFFBOARD)
        if self._flying():
            self._offboard._t_last = None
            self._task = self._offboard
            self._plan = []
        return CommandResult(MAV_RESULT_ACCEPTED)

    # ----------------------------------------------------------------- the control step

    def step(self, est: Estimate, wall_time: float | None = None) -> np.ndarray:
        """One control step at est.t; returns the rotor-speed commands, rad/s."""
        est = self._on_flight_clock(est)
        self._wall_now = wall_time
        dt = 0.004 if self._t_prev is None else max(est.t - self._t_prev, 1e-6)
        self._t_prev = est.t
        self.estimate = est
        if self.landed_state is LandedState.ON_GROUND and not self.armed:
            self._psi_hold = est.eta[2]
        if not self.armed:
            return np.zeros(4)
        self._check_offboard_loss(est, wall_time)
        self._advance(est)
        if not self.armed:
            return np.zeros(4)
        if self._task is None:
            self._ground_idle_timeout(est, wall_time)
            return np.full(4, self.settings.idle_speed)
        if isinstance(self._task, _Offboard) and est.t - self._offboard_sim > self.settings.offboard_loss_timeout:
            # Older than the time-out in simulated time, but the wall clock says the stream may still be
            # alive (a high speed-up): hold the point rather than fly on an old velocity for many seconds.
            self._task.vel = np.zeros(3)
        ref = self._task.reference(est.t)
        if isinstance(self._task, _Offboard):
            self._task.advance(est.t)
        out = self._pd.update(
            dt, est.xi, est.xi_dot, est.xi_ddot, est.eta, _euler_rates(est.eta, est.nu), ref.pos, ref.vel, ref.acc,
            ref.psi, 0.0, self.settings.vehicle,
        )  # fmt: skip
        self._ref_pos = ref.pos
        alloc = allocate(out.T, out.tau, self.settings.vehicle)
        self._track_saturation(est.t, alloc)
        return alloc.w

    def _track_saturation(self, t: float, alloc) -> None:
        """Count saturated steps; warn only when saturation is sustained while the vehicle must fly.

        A healthy flight saturates for single control steps: the reference's corner at each
        waypoint asks for one step of large roll/pitch torque, and at touchdown the ground holds the
        vehicle while the descent demand drives the thrust to zero, where no torque is feasible.
        Neither means the vehicle lacks authority. So the warning needs the share of saturated steps,
        low-passed with SATURATION_TAU_S, to reach SATURATION_SHARE (about 0.35 s of continuous
        saturation). On the ground and while landing only a thrust demand above what the rotors
        have counts (too heavy to lift off, or to brake the descent).
        """
        if alloc.saturated:
            self.saturations += 1
        last, self._saturation_t = self._saturation_t, t
        if last is None or not 0.0 < t - last <= 0.1:
            self._saturation_level = 0.0  # the first step after arming, or after a gap: start afresh
            return
        thrust_short = alloc.thrust_clipped and alloc.T_requested > alloc.T  # more thrust asked than exists
        flying = self.landed_state in (LandedState.IN_AIR, LandedState.TAKEOFF)
        counts = alloc.saturated and (flying or thrust_short)
        a = min(1.0, (t - last) / SATURATION_TAU_S)
        self._saturation_level += a * (float(counts) - self._saturation_level)
        if self._saturation_level >= SATURATION_SHARE:
            self._saturated(t, alloc)

    def _saturated(self, t: float, alloc) -> None:
        """Tell the operator, at most every 10 s (ERRATA: the paper's missing "best feasible torques")."""
        if t - self._saturation_told >= 10.0:
            self._saturation_told = t
            given_up = "thrust" if alloc.thrust_clipped else ("roll/pitch" if alloc.roll_pitch_scale < 1.0 else "yaw")
            self._event("statustext", severity=MAV_SEVERITY_WARNING,
                        text=f"Rotors saturated: {given_up} reduced (yaw {alloc.yaw_scale:.0%}, roll/pitch {alloc.roll_pitch_scale:.0%})")  # fmt: skip

    @property
    def setpoint_ned(self) -> np.ndarray | None:
        """The position the controller is tracking now, NED m (POSITION_TARGET_LOCAL_NED)."""
        if self.mode is FlightMode.OFFBOARD and self._offboard is not None:
            return ned_from_model(self._offboard.point)
        if not self.armed or self._ref_pos is None:
            return None
        return ned_from_model(self._ref_pos)

    # ----------------------------------------------------------------- internals

    def _on_flight_clock(self, est: Estimate) -> Estimate:
        """The estimate with its time counted from the last arming, in exact microseconds.

        A ground station's arm command lands on whichever control step the wall clock lets it;
        counting the flight's times from there, as integer microseconds, makes the flight after
        arming the same bit for bit whenever it starts (at any speed-up), not just the same to
        rounding, which a chaotic closed loop would amplify.
        """
        if est.t_us is None:
            return est
        self._last_t_us = est.t_us
        if self._epoch_us is None:
            self._epoch_us = est.t_us
        return est._replace(t=(est.t_us - self._epoch_us) * 1e-6)

    def _restart_flight_clock(self) -> None:
        """Arming: flight time restarts at 0 on the last state's step (times kept so far are moved along)."""
        if self._last_t_us is None or self._epoch_us is None:
            return
        shift = (self._last_t_us - self._epoch_us) * 1e-6
        self._epoch_us = self._last_t_us
        self._offboard_sim -= shift
        if self._t_prev is not None:
            self._t_prev -= shift
        if self.estimate is not None:
            self.estimate = self.estimate._replace(t=0.0)

    def _advance(self, est: Estimate) -> None:
        self._update_landed_state(est)
        if self._task is not None and self._task.update(est):
            self._task_done(est)

    def _task_done(self, est: Estimate) -> None:
        task = self._task
        if isinstance(task, _Land):
            self._touchdown(est)
            return
        if self._plan:
            self._next_plan_step()
            return
        if self.mode is FlightMode.MISSION and self.mission_state is MissionState.ACTIVE:
            self._item_finished()
            return
        if isinstance(task, (_Goto, _Wait)):
            # A take-off or manoeuvre finished: hold there (PX4 goes to Hold after Takeoff).
            if self.mode is FlightMode.TAKEOFF:
                self._set_mode(FlightMode.HOLD)
            self._task = _Hold(task.target if isinstance(task, _Goto) else task.hold.point, task.psi if isinstance(task, _Goto) else task.hold.psi)

    def _update_landed_state(self, est: Estimate) -> None:
        if isinstance(self._task, _Land):
            new = LandedState.LANDING
        elif est.xi[2] > 0.3:
            new = LandedState.TAKEOFF if self.mode is FlightMode.TAKEOFF else LandedState.IN_AIR
        elif self._task is not None and not isinstance(self._task, _Land):
            new = LandedState.TAKEOFF
        else:
            new = LandedState.ON_GROUND
        if new is not self.landed_state:
            self.landed_state = new
            self._event("landed", seq=int(new))

    def _touchdown(self, est: Estimate) -> None:
        self._task = None
        self._plan = []
        self.landed_state = LandedState.ON_GROUND
        self._landed_at = est.t
        self._event("landed", seq=int(LandedState.ON_GROUND), text="landed")
        if self.mode is FlightMode.MISSION and self.mission_state is MissionState.ACTIVE:
            self._item_finished()

    def _ground_idle_timeout(self, est: Estimate, wall_time: float | None) -> None:
        if self._landed_at is not None and est.t - self._landed_at >= self.settings.disarm_land_delay:
            self._disarm("auto-disarmed after landing")
            return
        if self._landed_at is not None:
            return
        if self._armed_wall is None:
            self._armed_wall = wall_time
        delay = self.settings.disarm_preflight_delay
        # A person arms, then clicks Start: at a speed-up of 20 ten simulated seconds are half a
        # wall second, so the wall clock must agree before an idle vehicle disarms itself.
        wall_idle = wall_time is None or self._armed_wall is None or wall_time - self._armed_wall >= delay
        if est.t - self._armed_at >= delay and wall_idle:
            self._disarm("auto-disarmed: no take-off after arming")

    def _disarm(self, why: str) -> None:
        self.armed = False
        self._task = None
        self._plan = []
        self._landed_at = None
        self.landed_state = LandedState.ON_GROUND
        self._pd.reset()
        self._event("armed", text=why)
        self._event("statustext", severity=MAV_SEVERITY_INFO, text=why)
        if self.mode in (FlightMode.LAND, FlightMode.RETURN, FlightMode.TAKEOFF):
            self._set_mode(FlightMode.HOLD)

    def _check_offboard_loss(self, est: Estimate, wall_time: float | None) -> None:
        if self.mode is not FlightMode.OFFBOARD:
            return
        timeout = self.settings.offboard_loss_timeout
        sim_stale = est.t - self._offboard_sim > timeout
        # At a high speed-up a live stream looks sparse in sim time: also require wall-clock silence.
        wall_stale = wall_time is None or wall_time - self._offboard_wall > timeout
        if sim_stale and wall_stale:
            self._event("statustext", severity=MAV_SEVERITY_WARNING, text="Offboard setpoints lost: holding")
            self._offboard = None
            self._set_mode(FlightMode.HOLD)
            if self._flying():
                self._hold_here()

    def _prearm_failure(self) -> str:
        if self.estimate is None or not self.sim_healthy:
            return "no state from the simulator"
        if self.home is None:
            return "home position not known"
        if self.landed_state is not LandedState.ON_GROUND:
            return "not on the ground"
        return self.prearm_check()

    def position_lost(self) -> None:
        """Failsafe (PX4's position-loss action without RC): in Hold, Mission, Return or Takeoff, land
        where the vehicle is, flying on dead reckoning meanwhile; other modes are left as they are
        (Land already descends; offboard is the script's to handle)."""
        if not self._flying() or self.mode not in _NEEDS_POSITION:
            return
        self._event("statustext", severity=MAV_SEVERITY_CRITICAL, text="Failsafe: position lost, landing")
        self.land()

    def _flying(self) -> bool:
        return self.armed and self._task is not None

    def _set_mode(self, mode: FlightMode) -> None:
        if mode is not self.mode:
            if self.mode is FlightMode.MISSION and self.mission_state is MissionState.ACTIVE:
                self.mission_state = MissionState.PAUSED
            self.mode = mode
            self._event("mode", text=mode.value)

    def _hold_here(self, text: str = "") -> None:
        est = self.estimate
        self._plan = []
        self._task = _Hold(est.xi.copy(), est.eta[2])
        if text:
            self._event("statustext", severity=MAV_SEVERITY_NOTICE, text=text)

    def _goto(self, target: np.ndarray, psi: float, radius: float, speed: float | None = None) -> None:
        """Plan a leg from where the vehicle really is (as in Fig. 14) and fly it."""
        est = self.estimate
        start = est.xi.copy()
        delta = target - start
        dist = float(np.linalg.norm(delta))
        s = self.settings
        v_xy = self._speed if speed is None else speed
        if dist < 1e-9:
            v_max, a_max = v_xy, s.acc_horizontal
        else:
            u = np.abs(delta) / dist
            vz_limit = self._climb_speed if delta[2] > 0 else self._descent_speed
            # The leg is straight: the speed along it is limited by the tightest axis.
            v_max = min(v_xy / max(math.hypot(u[0], u[1]), 1e-9), vz_limit / max(u[2], 1e-9))
            a_max = min(s.acc_horizontal / max(math.hypot(u[0], u[1]), 1e-9), s.acc_vertical / max(u[2], 1e-9))
        leg = Leg.plan(start, target, est.t, v_max, a_max)
        self._task = _Goto(leg, psi, radius)
        self._psi_hold = psi

    def _begin_takeoff(self, alt: float) -> None:
        est = self.estimate
        self._landed_at = None
        self._pd.reset()
        target = np.array([est.xi[0], est.xi[1], alt])
        self._goto(target, est.eta[2], min(0.3, self.settings.acceptance_radius))

    def _rtl_plan(self) -> list:
        est = self.estimate
        s = self.settings
        alt = max(s.rtl_alt, est.xi[2])
        r = s.acceptance_radius
        return [
            ("goto", np.array([est.xi[0], est.xi[1], alt]), self._psi_hold, r),
            ("goto", np.array([0.0, 0.0, alt]), self._psi_hold, r),
            ("land",),
        ]

    def _next_plan_step(self) -> None:
        step = self._plan.pop(0)
        if step[0] == "goto":
            _, target, psi, radius = step
            self._goto(target, psi, radius)
        elif step[0] == "wait":
            # Hold where the previous leg ended, for a while.
            est = self.estimate
            point = self._task.target if isinstance(self._task, _Goto) else est.xi.copy()
            self._task = _Wait(point, self._psi_hold, est.t + step[1])
        elif step[0] == "land":
            # Land on the point the previous leg aimed at, not wherever its acceptance radius let us stop.
            est = self.estimate
            xy = self._task.target if isinstance(self._task, _Goto) else est.xi
            self._task = _Land(xy, est.xi[2], est.t, self.settings.land_speed, self._psi_hold)

    # ----------------------------------------------------------------- missions

    def _mission_ready(self) -> bool:
        return self.mission is not None and len(self.mission.items) > 0

    def _start_mission_items(self, seq: int = 0) -> None:
        if seq == 0:
            self._reset_speeds()
        self._landed_at = None
        self._pd.reset()
        self.mission_state = MissionState.ACTIVE
        self._start_item(seq)

    def _start_item(self, seq: int) -> None:
        """Begin mission item seq; non-navigation items complete at once."""
        items = self.mission.items
        # DO items complete at once; a cycle of DO_JUMPs with no navigation item between them would
        # never let the step return. More than this many in a row is such a cycle.
        budget = 2 * len(items) + 2 + sum(max(int(i.param2), 0) for i in items if i.command == CMD_DO_JUMP)
        while True:
            if seq >= len(items):
                self._mission_complete()
                return
            budget -= 1
            if budget < 0:
                self._event("statustext", severity=MAV_SEVERITY_WARNING, text="Mission stopped: DO_JUMP loop without a navigation item")
                self.mission_state = MissionState.COMPLETE
                if self._flying():
                    self._hold_here()
                return
            self.mission_seq = seq
            self.mission_state = MissionState.ACTIVE
            self._event("mission_current", seq=seq)
            item = items[seq]
            if item.command == CMD_DO_CHANGE_SPEED:
                self._change_speed(int(item.param1), item.param2)
                self._event("item_reached", seq=seq)
                seq += 1
                continue
            if item.command == CMD_DO_LAND_START:  # only a marker (MAVProxy's `land` starts after it)
                self._event("item_reached", seq=seq)
                seq += 1
                continue
            if item.command == CMD_DO_JUMP:
                target = int(item.param1)
                left = self._jump_left.setdefault(seq, int(item.param2))
                self._event("item_reached", seq=seq)
                if left != 0 and 0 <= target < len(items):
                    if left > 0:
                        self._jump_left[seq] = left - 1
                    seq = target
                else:
                    seq += 1
                continue
            self._plan = self._item_plan(item)
            self._next_plan_step()
            return

    def _change_speed(self, kind: int, speed: float) -> None:
        """DO_CHANGE_SPEED: kind 0/1 air/ground (horizontal), 2 climb, 3 descent; -1 no change, -2 default."""
        if speed == -2:
            self._reset_speeds()
        elif speed > 0:
            s = self.settings
            if kind == 2:
                self._climb_speed = min(speed, s.climb_speed)  # MPC_Z_VEL_MAX_UP is the limit
            elif kind == 3:
                self._descent_speed = min(speed, s.descent_speed)
            else:
                self._speed = min(speed, s.max_speed)
            self._speed_override = True

    def _item_plan(self, item: MissionItem) -> list:
        """The steps that fly one navigation item, from where the vehicle is now."""
        est = self.estimate
        s = self.settings
        radius = item.param2 if item.command == CMD_NAV_WAYPOINT and item.param2 > 0 else s.acceptance_radius
        target = self._item_target(item)
        psi = self._psi_hold
        if item.command in (CMD_NAV_WAYPOINT, CMD_NAV_LOITER_TIME, CMD_NAV_LOITER_UNLIM) and math.isfinite(item.param4):
            psi = wrap_pi(-math.radians(item.param4))
        plan: list = []
        if self.landed_state is LandedState.ON_GROUND and item.command != CMD_NAV_TAKEOFF:
            # PX4 takes off by itself when a mission starts on the ground without a take-off item.
            climb = max(s.takeoff_alt, target[2] if target is not None else 0.0)
            plan.append(("goto", np.array([est.xi[0], est.xi[1], climb]), psi, min(0.3, radius)))
        if item.command == CMD_NAV_TAKEOFF:
            alt = target[2] if target is not None and target[2] > 0.2 else s.takeoff_alt
            plan.append(("goto", np.array([est.xi[0], est.xi[1], alt]), psi, min(0.5, radius)))
        elif item.command == CMD_NAV_WAYPOINT:
            plan.append(("goto", target, psi, radius))
            if item.param1 > 0:
                plan.append(("wait", item.param1))
        elif item.command == CMD_NAV_LOITER_TIME:
            plan.append(("goto", target, psi, radius))
            plan.append(("wait", max(item.param1, 0.0)))
        elif item.command == CMD_NAV_LOITER_UNLIM:
            plan.append(("goto", target, psi, radius))
            plan.append(("wait", math.inf))
        elif item.command == CMD_NAV_LAND:
            if float(np.linalg.norm(target[:2] - est.xi[:2])) > radius:
                plan.append(("goto", np.array([target[0], target[1], max(est.xi[2], 1.0)]), psi, radius))
            plan.append(("land",))
        elif item.command == CMD_NAV_RETURN_TO_LAUNCH:
            plan.extend(self._rtl_plan())
        return plan

    def _item_target(self, item: MissionItem) -> np.ndarray | None:
        """The item's position in the model frame; its missing coordinates taken from the vehicle."""
        est = self.estimate
        ned = item_position_ned(item, self.home) if self.home is not None else None
        if ned is None:
            return est.xi.copy()
        target = model_from_ned(ned)
        for i in range(3):
            if not math.isfinite(target[i]):
                target[i] = est.xi[i]
        return target

    def _item_finished(self) -> None:
        seq = self.mission_seq
        self._event("item_reached", seq=seq)
        self._start_item(seq + 1)

    def _mission_complete(self) -> None:
        self.mission_state = MissionState.COMPLETE
        self.mission_seq = max(len(self.mission.items) - 1, 0)
        self._event("mission_current", seq=self.mission_seq)
        self._event("statustext", severity=MAV_SEVERITY_INFO, text="Mission finished")
        if self._flying() and not isinstance(self._task, _Land):
            self._hold_here()

    def _event(self, kind: str, seq: int = -1, severity: int = MAV_SEVERITY_INFO, text: str = "") -> None:
        self._events.append(Event(kind, seq, severity, text))
