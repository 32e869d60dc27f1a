"""The geofence failsafe (PX4 geofence with GF_ACTION / GF_PREDICT) and the mission's fence check.

Checked every armed control step (``autopilot.commander.failsafe``). The fence is the uploaded FENCE
list (``set_fence``) about home (``set_home``) with the GF_MAX_HOR_DIST / GF_MAX_VER_DIST limits
(``set_params``), localized once when one of them changes (``autopilot.navigation.geofence``).

Behaviour, as PX4's navigator (geofence_breach_check) and commander:

- GF_PREDICT = 1: a breach is *predicted* when the point where the vehicle would come to rest,
  braking now at MPC_ACC_HOR after ``reaction_time``, is outside (or a climb would pass
  GF_MAX_VER_DIST). The decision carries the stop point (``Breach.stop_ned``: on the ground track,
  ``margin`` short of the boundary), so the vehicle brakes to rest there, inside, and then GF_ACTION
  runs from that point. "Approaching geofence: <why>" is announced. GF_PREDICT = 0: the action runs
  once the vehicle is outside ("Geofence breached: <why>"), from where it is.
- GF_ACTION: 0 none (nothing is done or said), 1 warning (announced only: the vehicle flies on, as
  PX4's warning does not stop it either), 2 hold (brake to the stop point and hold there: PX4
  generates a loiter point inside the fence), 3 return (brake, then Return to the nearest safe
  point), 4 terminate (PX4 flight termination: the motors stop at once, the vehicle falls), 5 land
  (brake, then land on the stop point).
- One breach, one decision: after acting, the failsafe waits until the vehicle is inside again and
  no breach is predicted before it acts again. In Return or Land (already the safe manoeuvres) a
  breach is announced but not acted on, except termination.
- ``breached`` (the vehicle is outside now) drives the SYS_STATUS geofence health bit.

The mission check (PX4 FeasibilityChecker::checkGeofence): ``mission_refusal`` names the first
mission item whose position the fence forbids; the commander refuses to start such a mission.
No I/O here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from autopilot.commander.failsafe import Decision, FailsafeAction, FailsafeInputs
from autopilot.commander.modes import FlightMode
from autopilot.events import MAV_SEVERITY_CRITICAL, MAV_SEVERITY_WARNING
from autopilot.mission import Mission, item_position_ned
from autopilot.navigation.geofence import Breach, Fence, FenceAction, GeofenceSettings, LocalFence
from quadcore.frames import GeoOrigin, ned_from_model

_ACTIONS: dict[FenceAction, tuple[FailsafeAction, str]] = {
    FenceAction.WARNING: (FailsafeAction.WARN, ""),
    FenceAction.HOLD: (FailsafeAction.HOLD, "holding"),
    FenceAction.RETURN: (FailsafeAction.RETURN, "returning"),
    FenceAction.TERMINATE: (FailsafeAction.TERMINATE, "terminating"),
    FenceAction.LAND: (FailsafeAction.LAND, "landing"),
}
"""GF_ACTION -> the failsafe action and the word that ends its announcement."""


@dataclass(frozen=True)
class GeofenceFailsafeParams:
    """How the prediction is made (no PX4 parameter for these)."""

    reaction_time: float = 0.1
    """s at constant speed before braking starts: the controller's lag behind the braking reference."""
    margin: float = 1.0
    """m short of the boundary where a predicted breach brings the vehicle to rest."""


@dataclass(frozen=True)
class FenceCheck:
    """One step's verdict: the breach (None if none), and whether the vehicle is outside now."""

    breach: Breach | None
    outside: bool


def check_position(fence: LocalFence, est_xi, est_xi_dot, settings: GeofenceSettings, max_decel: float,
                   params: GeofenceFailsafeParams) -> FenceCheck:
    """The breach the vehicle (model frame position and velocity) is in or, with GF_PREDICT, heading for."""
    pos, vel = ned_from_model(est_xi), ned_from_model(est_xi_dot)
    if settings.predict:
        breach = fence.breach_predicted(pos, vel, max_decel, params.reaction_time, params.margin)
        return FenceCheck(breach, breach is not None and breach.outside)
    problem = fence.problem(pos[:2], -pos[2])
    if problem is None:
        return FenceCheck(None, False)
    here = tuple(float(v) for v in pos)
    return FenceCheck(Breach(problem[0], problem[1], True, 0.0, 0.0, here, here), True)


def announcement(breach: Breach, word: str) -> str:
    """The STATUSTEXT of a breach: "Geofence breached: <why>" or "Approaching geofence: <why>", then the action."""
    head = "Geofence breached" if breach.outside else "Approaching geofence"
    return f"{head}: {breach.reason}" + (f", {word}" if word else "")


def mission_refusal(fence: LocalFence | None, mission: Mission | None, home: GeoOrigin | None) -> str:
    """Why the fence forbids ``mission`` ("" if it does not): the first item outside, as PX4's feasibility check."""
    if fence is None or not fence.active or mission is None or home is None:
        return ""
    positions = [item_position_ned(item, home) for item in mission.items]
    bad = fence.violations(positions)
    if not bad:
        return ""
    return f"Mission item {bad[0].index} outside geofence: {bad[0].reason}"


class GeofenceFailsafe:
    """The geofence failsafe (``Failsafe``) of one vehicle; its fence, home and GF_* are set by the application."""

    name = "geofence"

    def __init__(self, settings: GeofenceSettings = GeofenceSettings(),
                 params: GeofenceFailsafeParams = GeofenceFailsafeParams()):
        self.settings = settings
        self.params = params
        self._fence = Fence()
        self._home: GeoOrigin | None = None
        self.local: LocalFence | None = None
        """The fence about home with the GF_MAX_* limits (None before home is known)."""
        self.breached = False
        """The vehicle is outside the fence now (SYS_STATUS geofence health)."""
        self.last_breach: Breach | None = None
        """The breach last acted on or announced."""
        self._acted = False
        self._active = False
        """There is a fence to check: ``local`` is set and active (worked out when it changes, not every step)."""

    # ---------------------------------------------------------- configuration

    @property
    def fence(self) -> Fence:
        return self._fence

    def set_fence(self, fence: Fence) -> None:
        self._fence = fence
        self._localize()

    def set_home(self, home: GeoOrigin | None) -> None:
        if home != self._home:
            self._home = home
            self._localize()

    def set_params(self, settings: GeofenceSettings) -> None:
        self.settings = settings
        self._localize()

    @property
    def present(self) -> bool:
        """A fence zone or a GF_MAX_* limit is set (SYS_STATUS geofence present and enabled)."""
        return not self._fence.is_empty or self.settings.max_hor_dist > 0.0 or self.settings.max_ver_dist > 0.0

    def _localize(self) -> None:
        self.local = None if self._home is None else self._fence.localize(self._home, self.settings)
        self._active = self.local is not None and self.local.active
        self._acted = False

    def mission_refusal(self, mission: Mission | None) -> str:
        """"" or why ``mission`` may not start (an item outside the fence)."""
        return mission_refusal(self.local, mission, self._home)

    # ---------------------------------------------------------- every armed step

    def check(self, inputs: FailsafeInputs) -> Decision | None:
        fence = self.local
        if not self._active or not inputs.flying:
            self.breached = False
            self._acted = False
            return None
        est = inputs.est
        verdict = check_position(fence, est.xi, est.xi_dot, self.settings, inputs.settings.acc_horizontal, self.params)
        self.breached = verdict.outside
        breach = verdict.breach
        if breach is None:
            self._acted = False  # inside, and not heading out: the next breach is a new one
            return None
        if self._acted or self.settings.action is FenceAction.NONE:
            return None
        self._acted = True
        self.last_breach = breach
        action, word = _ACTIONS[self.settings.action]
        severity = MAV_SEVERITY_CRITICAL if breach.outside else MAV_SEVERITY_WARNING
        if inputs.mode in (FlightMode.RETURN, FlightMode.LAND) and action is not FailsafeAction.TERMINATE:
            return Decision(FailsafeAction.WARN, severity, announcement(breach, ""))
        stop = None if breach.outside or action in (FailsafeAction.WARN, FailsafeAction.TERMINATE) else breach.stop_ned
        if stop is not None and not all(math.isfinite(v) for v in stop):
            stop = None
        return Decision(action, severity, announcement(breach, word), stop)
