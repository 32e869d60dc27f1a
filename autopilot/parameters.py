"""The autopilot's parameter table, its values, and the flight settings built from them.

One fixed, ordered table (``PARAMS``) of every parameter the vehicle has: the paper's
controller gains (Table 2 / Eq. 23 as ``STB_*``, Table 3 / Eq. 29-30 as ``TRK_*``), the
gains of the mission controller (``MC_*``), the vehicle model the autopilot believes
(``VEH_*``, Table 1 by default; it may differ from the simulated plant), speeds, radii and
delays under PX4's names (so QGroundControl's and MAVSDK's guided UI and ``set_takeoff_altitude``
work), a few PX4 parameters that ground stations read but this autopilot does not act on, and the
simulator's ``SIM_*`` disturbances (owned here, relayed to the SITL by the application).

Which gains fly: every automatic mode uses the mission controller (``MC_*``, built by
``mission_gains()`` into ``FlightSettings.gains``). ``STB_*`` and ``TRK_*`` show the paper's
Tables 2 and 3 to a ground station, for reference (``stabilization_gains()``,
``paper_tracking_gains()`` build them); nothing flies with them: the paper's experiments run
in-process (``quad-sim reproduce``, with the tables' values), and a mission flight uses ``MC_*``.

Values are kept in SI units as the table states them (speeds in m/s, times in s; MC_TILT_MAX
is in degrees at the MAVLink edge, like PX4's tilt parameters, and converted to radians in
the settings). A parameter's index never changes while the autopilot runs.

Persistence: only values that differ from the default are written (``params.json`` in the
state folder), so a new release's changed default reaches users who never touched it.
A value in the file that is unknown, read-only or out of range is ignored with a warning.
Trigger parameters (SIM_SHOVE_TIME, SIM_TWIST_TIME, SIM_GUST_START: setting one starts an event)
are never persisted and never re-sent to the SITL on reconnection, or a restart would repeat
the event. ``set(..., persist=False)`` (command-line overrides, values the SITL reports back)
changes the value without touching the file.

Decisions a reader may look for:
- MAV_SYS_ID is read-only: the system id is fixed by ``--instance`` (sysid = N + 1) because the
  ports, the SITL link and the ground stations' vehicle lists all follow from it; a PARAM_SET is
  refused (the PARAM_VALUE that answers it carries the real id).
- NAV_RCL_ACT and COM_RC_IN_MODE are informational: this vehicle has no RC link, so PX4's RC-loss
  failsafe has nothing to watch, and the values say so (4 = stick input disabled). The data-link
  loss failsafe is real: NAV_DLL_ACT and COM_DL_LOSS_T (``autopilot.commander.link_loss``).
- SYS_AUTOSTART 5001 is PX4's "Generic Quadcopter +" airframe, the paper's "+" layout.
- NAV_LOITER_RAD is left out: PX4 uses it for fixed-wing loiter circles; a multicopter holds a point.
  LNDMC_Z_VEL_MAX is left out too: the flight controller's touchdown detector has fixed thresholds.
"""

from __future__ import annotations

import logging
import math
import struct
from dataclasses import dataclass
from typing import TYPE_CHECKING, Iterator

from autopilot.control.integrated_pd import IntegratedPDGains
from autopilot.control.pd import StabilizationGains
from autopilot.estimation.params import EKF2_PARAMS
from autopilot.estimation.source import SOURCE_PARAMS
from autopilot.mavlink.failure_injection import FAILURE_PARAMS
from autopilot.safety.battery_failsafe import BATTERY_PARAMS
from autopilot.commander.link_loss import LINK_LOSS_PARAMS
from autopilot.navigation.geofence import GEOFENCE_PARAMS
from autopilot.param_def import INT32, REAL32, ParamDef, ParamError, format_value, f32  # noqa: F401 - re-exported
from autopilot.storage import StateDir
from quadcore.model.params import VehicleParams

if TYPE_CHECKING:
    from autopilot.flight import FlightSettings

log = logging.getLogger(__name__)

PARAMS_FILE = "params.json"
_FILE_VERSION = 1

# --- the table -----------------------------------------------------------------------------------


def _gain(name: str, default: float, unit: str, description: str, group: str, hi: float = 1000.0) -> ParamDef:
    return ParamDef(name, default, REAL32, 0.0, hi, unit, description, group)


_TABLE2 = StabilizationGains()
_STB = (
    # Eq. 23 / Table 2 (paper's stabilisation PD)
    _gain("STB_Z_P", _TABLE2.K_z_P, "1/s^2", "Eq. 23 altitude P gain K_z,P (Table 2)", "STB"),
    _gain("STB_Z_D", _TABLE2.K_z_D, "1/s", "Eq. 23 altitude D gain K_z,D (Table 2)", "STB"),
    _gain("STB_ROLL_P", _TABLE2.K_phi_P, "1/s^2", "Eq. 23 roll P gain K_phi,P (Table 2)", "STB"),
    _gain("STB_ROLL_D", _TABLE2.K_phi_D, "1/s", "Eq. 23 roll D gain K_phi,D (Table 2)", "STB"),
    _gain("STB_PITCH_P", _TABLE2.K_theta_P, "1/s^2", "Eq. 23 pitch P gain K_theta,P (Table 2)", "STB"),
    _gain("STB_PITCH_D", _TABLE2.K_theta_D, "1/s", "Eq. 23 pitch D gain K_theta,D (Table 2)", "STB"),
    _gain("STB_YAW_P", _TABLE2.K_psi_P, "1/s^2", "Eq. 23 yaw P gain K_psi,P (Table 2)", "STB"),
    _gain("STB_YAW_D", _TABLE2.K_psi_D, "1/s", "Eq. 23 yaw D gain K_psi,D (Table 2)", "STB"),
)

_TRK = (
    # Eq. 29-30 / Table 3 (paper's integrated PD)
    _gain("TRK_X_P", 1.85, "1/s^2", "Eq. 29 x P gain K_x,P (Table 3)", "TRK"),
    _gain("TRK_X_D", 0.75, "1/s", "Eq. 29 x D gain K_x,D (Table 3)", "TRK"),
    _gain("TRK_X_DD", 1.00, "", "Eq. 29 x acceleration gain K_x,DD (Table 3; ERRATA Q2)", "TRK", 10.0),
    # ERRATA Q1: printed K_y,P = 8.55 kept as the default (x and z use 1.85).
    _gain("TRK_Y_P", 8.55, "1/s^2", "Eq. 29 y P gain K_y,P (Table 3, printed value; ERRATA Q1)", "TRK"),
    _gain("TRK_Y_D", 0.75, "1/s", "Eq. 29 y D gain K_y,D (Table 3)", "TRK"),
    _gain("TRK_Y_DD", 1.00, "", "Eq. 29 y acceleration gain K_y,DD (Table 3; ERRATA Q2)", "TRK", 10.0),
    _gain("TRK_Z_P", 1.85, "1/s^2", "Eq. 29 z P gain K_z,P (Table 3)", "TRK"),
    _gain("TRK_Z_D", 0.75, "1/s", "Eq. 29 z D gain K_z,D (Table 3)", "TRK"),
    _gain("TRK_Z_DD", 1.00, "", "Eq. 29 z acceleration gain K_z,DD (Table 3; ERRATA Q2)", "TRK", 10.0),
    _gain("TRK_ROLL_P", 3.00, "1/s^2", "Eq. 30 roll P gain K_phi,P (Table 3)", "TRK"),
    _gain("TRK_ROLL_D", 0.75, "1/s", "Eq. 30 roll D gain K_phi,D (Table 3)", "TRK"),
    _gain("TRK_PITCH_P", 3.00, "1/s^2", "Eq. 30 pitch P gain K_theta,P (Table 3)", "TRK"),
    _gain("TRK_PITCH_D", 0.75, "1/s", "Eq. 30 pitch D gain K_theta,D (Table 3)", "TRK"),
    _gain("TRK_YAW_P", 3.00, "1/s^2", "Eq. 30 yaw P gain K_psi,P (Table 3)", "TRK"),
    _gain("TRK_YAW_D", 0.75, "1/s", "Eq. 30 yaw D gain K_psi,D (Table 3)", "TRK"),
)

_MC = (
    # The mission controller: Eq. 29-30 structure with its own gains, integral action and feed-forward,
    # tuned for a 250 Hz loop. Table 3's K_DD = 1 puts a step-to-step mode on the edge of stability
    # (ERRATA Q2) and grows at 250 Hz; the attitude loop must be much faster than the position loop; the
    # integral term rejects steady wind (K_I * MC_I_LIM = 5 m/s^2 covers a 5 m/s wind's drag
    # A v_w / m = 2.7 m/s^2 with room to spare).
    _gain("MC_XY_P", 1.85, "1/s^2", "Mission controller horizontal position P gain (Eq. 29 form)", "MC"),
    _gain("MC_XY_D", 2.0, "1/s", "Mission controller horizontal velocity D gain", "MC"),
    _gain("MC_XY_DD", 0.0, "", "Mission controller horizontal acceleration DD gain (ERRATA Q2)", "MC", 10.0),
    _gain("MC_Z_P", 2.0, "1/s^2", "Mission controller vertical position P gain", "MC"),
    _gain("MC_Z_D", 2.5, "1/s", "Mission controller vertical velocity D gain", "MC"),
    _gain("MC_Z_DD", 0.0, "", "Mission controller vertical acceleration DD gain (ERRATA Q2)", "MC", 10.0),
    _gain("MC_XY_I", 0.5, "1/s^3", "Mission controller horizontal integral gain", "MC", 100.0),
    _gain("MC_Z_I", 0.5, "1/s^3", "Mission controller vertical integral gain", "MC", 100.0),
    ParamDef("MC_I_LIM", 10.0, REAL32, 0.0, 100.0, "m s", "Anti-windup: limit of each axis' position-error integral", "MC"),
    _gain("MC_ATT_P", 36.0, "1/s^2", "Mission controller roll/pitch P gain (Eq. 30 form)", "MC", 5000.0),
    _gain("MC_ATT_D", 12.0, "1/s", "Mission controller roll/pitch D gain (Eq. 30 form)", "MC", 500.0),
    _gain("MC_ATT_I", 20.0, "1/s^3", "Mission controller roll/pitch integral gain (a weak rotor's torque)", "MC", 400.0),
    ParamDef("MC_ATT_I_LIM", 2.0, REAL32, 0.0, 10.0, "rad s", "Anti-windup: limit of the roll/pitch error integrals", "MC"),
    _gain("MC_YAW_P", 9.0, "1/s^2", "Mission controller yaw P gain (Eq. 30 form)", "MC", 5000.0),
    _gain("MC_YAW_D", 6.0, "1/s", "Mission controller yaw D gain (Eq. 30 form)", "MC", 500.0),
    ParamDef("MC_TILT_MAX", 35.0, REAL32, 5.0, 80.0, "deg", "Largest commanded tilt (roll/pitch)", "MC"),
)

_T1 = VehicleParams()
_VEH = (
    # The vehicle model the autopilot believes (Table 1 by default; the plant may differ).
    ParamDef("VEH_MASS", _T1.m, REAL32, 0.05, 50.0, "kg", "Mass m the controller assumes (Table 1)", "VEH"),
    ParamDef("VEH_IXX", _T1.Ixx, REAL32, 1e-5, 10.0, "kg m^2", "Inertia I_xx (Table 1)", "VEH"),
    ParamDef("VEH_IYY", _T1.Iyy, REAL32, 1e-5, 10.0, "kg m^2", "Inertia I_yy (Table 1)", "VEH"),
    ParamDef("VEH_IZZ", _T1.Izz, REAL32, 1e-5, 10.0, "kg m^2", "Inertia I_zz (Table 1)", "VEH"),
    ParamDef("VEH_K", _T1.k, REAL32, 1e-9, 1e-3, "N s^2", "Lift constant k (Table 1)", "VEH"),
    ParamDef("VEH_B", _T1.b, REAL32, 1e-11, 1e-4, "N m s^2", "Rotor drag constant b (Table 1)", "VEH"),
    ParamDef("VEH_L", _T1.l, REAL32, 0.02, 5.0, "m", "Arm length l (Table 1)", "VEH"),
    ParamDef("VEH_WMAX", _T1.w_max, REAL32, 50.0, 20000.0, "rad/s",
             "Maximum rotor speed w_max (read-only: the simulator link scales commands by it on both sides)", "VEH",
             read_only=True),
    ParamDef("VEH_AX", _T1.Ax, REAL32, 0.0, 20.0, "kg/s", "Drag coefficient A_x (Table 1, Eq. 21)", "VEH"),
    ParamDef("VEH_AY", _T1.Ay, REAL32, 0.0, 20.0, "kg/s", "Drag coefficient A_y (Table 1, Eq. 21)", "VEH"),
    ParamDef("VEH_AZ", _T1.Az, REAL32, 0.0, 20.0, "kg/s", "Drag coefficient A_z (Table 1, Eq. 21)", "VEH"),
)

_NAV = (
    ParamDef("MPC_XY_CRUISE", 3.0, REAL32, 0.1, 20.0, "m/s", "Horizontal speed of mission legs", "MPC"),
    ParamDef("MPC_XY_VEL_MAX", 6.0, REAL32, 0.5, 20.0, "m/s", "Largest horizontal speed", "MPC"),
    ParamDef("MPC_Z_VEL_MAX_UP", 2.0, REAL32, 0.1, 8.0, "m/s", "Largest climb rate", "MPC"),
    ParamDef("MPC_Z_VEL_MAX_DN", 1.0, REAL32, 0.1, 4.0, "m/s", "Largest descent rate", "MPC"),
    ParamDef("MPC_ACC_HOR", 2.0, REAL32, 0.2, 15.0, "m/s^2", "Horizontal acceleration of planned legs", "MPC"),
    ParamDef("MPC_ACC_VERT", 1.5, REAL32, 0.2, 15.0, "m/s^2", "Vertical acceleration of planned legs", "MPC"),
    ParamDef("MPC_LAND_SPEED", 0.7, REAL32, 0.1, 3.0, "m/s", "Descent rate of the final landing", "MPC"),
    ParamDef("NAV_ACC_RAD", 1.0, REAL32, 0.05, 200.0, "m", "Waypoint acceptance radius", "NAV"),
    ParamDef("MIS_TAKEOFF_ALT", 2.5, REAL32, 0.5, 200.0, "m", "Takeoff altitude above home (MAVSDK)", "MIS"),
    ParamDef("RTL_RETURN_ALT", 10.0, REAL32, 0.0, 500.0, "m", "Return altitude above home", "RTL"),
    ParamDef("COM_DISARM_LAND", 2.0, REAL32, -1.0, 20.0, "s", "Disarm this long after landing (<0: never)", "COM"),
    ParamDef("COM_DISARM_PRFLT", 10.0, REAL32, -1.0, 60.0, "s", "Disarm if no takeoff this long after arming (<0: never)",
             "COM"),
    ParamDef("COM_OF_LOSS_T", 1.0, REAL32, 0.1, 60.0, "s", "Offboard setpoint loss timeout", "COM"),
)

_PX4 = (
    # Read by QGC / MAVSDK; informational here (see the module docstring).
    ParamDef("NAV_RCL_ACT", 0, INT32, 0, 6, "", "RC loss action (0 = disabled; no RC)", "NAV"),
    ParamDef("COM_RC_IN_MODE", 4, INT32, 0, 4, "", "Manual control input (4 = stick input disabled)", "COM"),
    ParamDef("SYS_AUTOSTART", 5001, INT32, 0, 9999999, "", "Airframe id (5001 = PX4 Generic Quadcopter +)", "SYS"),
    ParamDef("MAV_SYS_ID", 1, INT32, 1, 255, "", "MAVLink system id (read-only: set by --instance)", "MAV",
             read_only=True),
)


def _sim_params() -> tuple[ParamDef, ...]:
    """The simulator's SIM_* table (quadcore.sim_params.SIM_PARAMS) as parameters relayed to the SITL."""
    from quadcore.sim_params import SIM_PARAMS

    defs = []
    for sp in SIM_PARAMS:
        defs.append(
            ParamDef(
                sp.name,
                float(sp.default),
                # INT32 toward ground stations (a bit mask reads as an integer); the relay to the SITL is REAL32.
                INT32 if sp.integer else REAL32,
                float(sp.min),
                float(sp.max),
                sp.unit,
                sp.description,
                "SIM",
                relay_to_sitl=True,
                trigger=sp.trigger,
            )
        )
    return tuple(defs)


PARAMS: tuple[ParamDef, ...] = (
    _STB + _TRK + _MC + _VEH + _NAV + _PX4 + EKF2_PARAMS + SOURCE_PARAMS + FAILURE_PARAMS + BATTERY_PARAMS
    + LINK_LOSS_PARAMS + GEOFENCE_PARAMS + _sim_params()
)
"""Every parameter, in index order (PARAM_VALUE.param_index)."""

_BY_NAME: dict[str, int] = {d.name: i for i, d in enumerate(PARAMS)}
if len(_BY_NAME) != len(PARAMS):
    raise RuntimeError("duplicate parameter names in PARAMS")


# --- the store ---------------------------------------------------------------------------------------


class ParamStore:
    """Current parameter values: validated sets, index/name lookup, atomic persistence."""

    def __init__(self, state_dir: StateDir | None = None, *, sysid: int = 1) -> None:
        """Values from the defaults, then from ``state_dir`` (if given); MAV_SYS_ID = ``sysid``."""
        self._dir = state_dir
        self._values = [d.default for d in PARAMS]
        self._stored: dict[str, float] = {}  # what the state file holds: persisted non-default values
        mav = PARAMS[_BY_NAME["MAV_SYS_ID"]]
        if not mav.min <= sysid <= mav.max or int(sysid) != sysid:
            raise ParamError(f"MAV_SYS_ID: system id {sysid!r} outside {mav.range_text}")
        self._values[_BY_NAME["MAV_SYS_ID"]] = float(sysid)
        if state_dir is not None:
            self._load()

    # lookup

    @property
    def count(self) -> int:
        """Number of parameters (PARAM_VALUE.param_count)."""
        return len(PARAMS)

    def index_of(self, name: str) -> int:
        """Index of ``name``; ParamError if unknown."""
        try:
            return _BY_NAME[name]
        except KeyError:
            raise ParamError(f"unknown parameter {name!r}") from None

    def definition(self, name: str) -> ParamDef:
        """The table entry of ``name``; ParamError if unknown."""
        return PARAMS[self.index_of(name)]

    def __contains__(self, name: object) -> bool:
        return name in _BY_NAME

    def get(self, name: str) -> float:
        """Current value of ``name``; ParamError if unknown."""
        return self._values[self.index_of(name)]

    def by_index(self, index: int) -> tuple[ParamDef, float]:
        """(definition, value) at ``index``; IndexError outside [0, count)."""
        if not 0 <= index < len(PARAMS):
            raise IndexError(f"parameter index {index} outside [0, {len(PARAMS)})")
        return PARAMS[index], self._values[index]

    def items(self) -> Iterator[tuple[ParamDef, float]]:
        """(definition, value) of every parameter, in index order."""
        return iter(list(zip(PARAMS, self._values)))

    def sim_items(self) -> list[tuple[str, float]]:
        """(name, value) of the parameters to send the SITL on (re)connection: SIM_* without triggers."""
        return [(d.name, v) for d, v in zip(PARAMS, self._values) if d.relay_to_sitl and not d.trigger]

    # changes

    def validate(self, name: str, value: object) -> float:
        """The value ``set`` would store for ``name`` (rounded, clamped to float32 noise), or ParamError."""
        d = self.definition(name)
        if d.read_only:
            raise ParamError(f"{name} is read-only (fixed at start-up)")
        return _coerce(d, value)

    def set(self, name: str, value: object, *, persist: bool = True) -> float:
        """Set ``name`` to ``value``; return the stored value. ParamError: unknown, read-only, NaN, range.

        INT32 values are rounded to the nearest integer. A REAL32 value equal in float32 to the
        current one (a ground station writing back what it read) keeps the current value exactly.
        ``persist=False`` (command-line overrides) keeps the value out of the state file.
        """
        i = self.index_of(name)
        v = self.validate(name, value)
        d = PARAMS[i]
        if d.ptype == REAL32 and f32(v) == f32(self._values[i]):
            v = self._values[i]
        self._values[i] = v
        if persist and not d.trigger:
            stored = dict(self._stored)
            if v == d.default:
                stored.pop(name, None)
            else:
                stored[name] = v
            if stored != self._stored:
                self._stored = stored
                if self._dir is not None:
                    self._save()
        return v

    def stabilization_gains(self) -> StabilizationGains:
        """The paper's Eq. 23 gains (STB_*, Table 2 by default), for reproducing Section 4."""
        g = self.get
        return StabilizationGains(
            K_z_P=g("STB_Z_P"), K_z_D=g("STB_Z_D"), K_phi_P=g("STB_ROLL_P"), K_phi_D=g("STB_ROLL_D"),
            K_theta_P=g("STB_PITCH_P"), K_theta_D=g("STB_PITCH_D"), K_psi_P=g("STB_YAW_P"), K_psi_D=g("STB_YAW_D"),
        )  # fmt: skip

    def paper_tracking_gains(self) -> IntegratedPDGains:
        """The paper's Eq. 29-30 gains (TRK_*, Table 3 by default): pure PD, no feed-forward, no tilt limit."""
        g = self.get
        return IntegratedPDGains(
            K_x_P=g("TRK_X_P"), K_x_D=g("TRK_X_D"), K_x_DD=g("TRK_X_DD"),
            K_y_P=g("TRK_Y_P"), K_y_D=g("TRK_Y_D"), K_y_DD=g("TRK_Y_DD"),
            K_z_P=g("TRK_Z_P"), K_z_D=g("TRK_Z_D"), K_z_DD=g("TRK_Z_DD"),
            K_phi_P=g("TRK_ROLL_P"), K_phi_D=g("TRK_ROLL_D"), K_theta_P=g("TRK_PITCH_P"),
            K_theta_D=g("TRK_PITCH_D"), K_psi_P=g("TRK_YAW_P"), K_psi_D=g("TRK_YAW_D"),
        )  # fmt: skip

    def mission_gains(self) -> IntegratedPDGains:
        """The mission controller's gains (MC_*): Eq. 29-30 with integral action, feed-forward, tilt limit."""
        g = self.get
        xy_p, xy_d, xy_dd = g("MC_XY_P"), g("MC_XY_D"), g("MC_XY_DD")
        att_p, att_d = g("MC_ATT_P"), g("MC_ATT_D")
        return IntegratedPDGains(
            K_x_P=xy_p, K_x_D=xy_d, K_x_DD=xy_dd, K_y_P=xy_p, K_y_D=xy_d, K_y_DD=xy_dd,
            K_z_P=g("MC_Z_P"), K_z_D=g("MC_Z_D"), K_z_DD=g("MC_Z_DD"),
            K_phi_P=att_p, K_phi_D=att_d, K_theta_P=att_p, K_theta_D=att_d,
            K_psi_P=g("MC_YAW_P"), K_psi_D=g("MC_YAW_D"),
            K_I=(g("MC_XY_I"), g("MC_XY_I"), g("MC_Z_I")), integral_limit=g("MC_I_LIM"),
            K_att_I=g("MC_ATT_I"), att_integral_limit=g("MC_ATT_I_LIM"),
            feedforward=True, tilt_max=math.radians(g("MC_TILT_MAX")),
        )  # fmt: skip

    def vehicle(self) -> VehicleParams:
        """The vehicle model the autopilot believes (VEH_*; g, I_M and motor_tau stay Table 1's)."""
        g = self.get
        return VehicleParams().replace(
            m=g("VEH_MASS"), Ixx=g("VEH_IXX"), Iyy=g("VEH_IYY"), Izz=g("VEH_IZZ"), k=g("VEH_K"),
            b=g("VEH_B"), l=g("VEH_L"), w_max=g("VEH_WMAX"), Ax=g("VEH_AX"), Ay=g("VEH_AY"), Az=g("VEH_AZ"),
        )  # fmt: skip

    def flight_settings(self) -> FlightSettings:
        """The current values as the flight controller's settings (SI units, radians)."""
        # Imported here: the flight module imports the mission module, which may use the storage helpers.
        from autopilot.flight import FlightSettings

        g = self.get
        land_delay, preflight_delay = g("COM_DISARM_LAND"), g("COM_DISARM_PRFLT")
        return FlightSettings(
            vehicle=self.vehicle(),
            gains=self.mission_gains(),
            cruise_speed=min(g("MPC_XY_CRUISE"), g("MPC_XY_VEL_MAX")),
            max_speed=g("MPC_XY_VEL_MAX"),
            climb_speed=g("MPC_Z_VEL_MAX_UP"),
            descent_speed=g("MPC_Z_VEL_MAX_DN"),
            acc_horizontal=g("MPC_ACC_HOR"),
            acc_vertical=g("MPC_ACC_VERT"),
            acceptance_radius=g("NAV_ACC_RAD"),
            takeoff_alt=g("MIS_TAKEOFF_ALT"),
            rtl_alt=g("RTL_RETURN_ALT"),
            land_speed=min(g("MPC_LAND_SPEED"), g("MPC_Z_VEL_MAX_DN")),
            # PX4: a negative delay disables the auto-disarm.
            disarm_land_delay=math.inf if land_delay < 0.0 else land_delay,
            disarm_preflight_delay=math.inf if preflight_delay < 0.0 else preflight_delay,
            offboard_loss_timeout=g("COM_OF_LOSS_T"),
        )

    def reset_to_defaults(self) -> list[str]:
        """Every parameter back to its default, and the state file emptied; the names that changed.

        MAV_CMD_PREFLIGHT_STORAGE param1 = 2 (MAVLink's "reset to defaults", as PX4's
        ``param reset``). Two keep their values: MAV_SYS_ID, which comes from the instance, not from
        the table (changing it would lose every ground station's link), and SIM_SPEEDUP, the run
        speed the launcher's command line chose for this session.
        """
        keep = {_BY_NAME["MAV_SYS_ID"], _BY_NAME["SIM_SPEEDUP"]}
        changed = []
        for i, d in enumerate(PARAMS):
            if i not in keep and self._values[i] != d.default:
                self._values[i] = d.default
                changed.append(d.name)
        stored = {name: v for name, v in self._stored.items() if _BY_NAME[name] in keep}
        if stored != self._stored:
            self._stored = stored
            if self._dir is not None:
                self._save()
        return changed

    # persistence

    def _save(self) -> None:
        assert self._dir is not None
        values = {name: (int(v) if PARAMS[_BY_NAME[name]].ptype == INT32 else v) for name, v in self._stored.items()}
        self._dir.save_json(PARAMS_FILE, {"version": _FILE_VERSION, "values": values})

    def _load(self) -> None:
        assert self._dir is not None
        doc = self._dir.load_json(PARAMS_FILE, None)
        if doc is None:
            return
        values = doc.get("values") if isinstance(doc, dict) else None
        if not isinstance(values, dict):
            log.warning("%s in %s has no 'values' table; using defaults", PARAMS_FILE, self._dir.path)
            return
        for name, raw in values.items():
            try:
                if not isinstance(raw, (int, float)) or isinstance(raw, bool):
                    raise ParamError(f"{name}: stored value {raw!r} is not a number")
                if name in self and self.definition(name).trigger:
                    raise ParamError(f"{name} starts an event and is never restored")
                v = self.validate(name, raw)
                self._values[self.index_of(name)] = v
                if v != PARAMS[_BY_NAME[name]].default:
                    self._stored[name] = v
            except ParamError as exc:
                log.warning("ignoring stored parameter in %s: %s", self._dir.file(PARAMS_FILE), exc)


def _coerce(d: ParamDef, value: object) -> float:
    if isinstance(value, (str, bytes)):
        raise ParamError(f"{d.name}: value {value!r} is not a number")
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ParamError(f"{d.name}: value {value!r} is not a number") from None
    if not math.isfinite(v):
        raise ParamError(f"{d.name}: value must be a finite number, got {v}")
    if d.ptype == INT32:
        v = float(math.floor(v + 0.5))
        if not d.min <= v <= d.max:
            raise ParamError(f"{d.name}: {format_value(v)} is out of range {d.range_text}")
        return v
    # A ground station holds float32: the bound it read back must be accepted, so compare in float32.
    if not f32(d.min) <= f32(v) <= f32(d.max):
        raise ParamError(f"{d.name}: {format_value(v)} is out of range {d.range_text}")
    return min(max(v, d.min), d.max)


def default_flight_settings() -> FlightSettings:
    """The flight settings every parameter at its default gives (the table is their one source)."""
    return ParamStore(None).flight_settings()


__all__ = ["default_flight_settings", "INT32", "PARAMS", "PARAMS_FILE", "ParamDef", "ParamError", "ParamStore", "REAL32"]
