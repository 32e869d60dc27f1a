"""The data-link-loss failsafe: no ground-station HEARTBEAT for COM_DL_LOSS_T, then NAV_DLL_ACT.

A ground station is whatever sends HEARTBEAT with type MAV_TYPE_GCS from a system/component
other than the vehicle's own (QGroundControl, MAVSDK, MAVProxy and ``quadsim.gcs`` all do, at
1 Hz). The application feeds every such HEARTBEAT that passed the links' checks (with MAVLink
signing on, an unsigned or wrongly signed one never gets here) to ``LinkLoss.heartbeat``; the
link counts as one across every link and every ground station: it is lost only when none of
them has been heard for COM_DL_LOSS_T, and only once one had been heard at all (PX4: a vehicle
nobody ever connected to is not "lost").

PX4 semantics followed (commander_params.yaml, Commander::dataLinkCheck, failsafe/failsafe.cpp):

* NAV_DLL_ACT: 0 disabled (PX4's default), 1 Hold, 2 Return, 3 Land. PX4's 5 (terminate) and
  6 (disarm) are not offered: this vehicle has neither flight termination nor a lockdown.
* COM_DL_LOSS_T: 10 s by default, as PX4. PX4's minimum is 5 s; here 1 s is allowed so that
  scripted tests of the failsafe stay short.
* The loss is announced ("Connection to ground station lost", with the action taken) whatever
  NAV_DLL_ACT says, and the regained link too ("Data link regained"), once per loss.
* Acted on only while armed and flying, and not in Land (PX4 ignores the loss in Land and
  Precision Land). If the loss comes while the vehicle is armed on the ground, the action waits
  until it flies with the link still lost.
* Clear condition "on mode change or disarm": the action is taken once per loss. Regaining the
  link does not undo it: the vehicle stays in Hold / Return / Land until the operator picks
  another mode. An operator mode change while the link is still lost is obeyed (no re-trigger).
* With NAV_DLL_ACT 0 and no RC (COM_RC_IN_MODE 4, as on this vehicle), a lost link in Mission
  mode after the mission finished returns the vehicle (PX4: "trigger RTL to avoid losing the
  vehicle").
* COM_DLL_EXCEPT (mode exceptions) is not implemented: the loss acts in every mode but Land.

Time base: the loss needs COM_DL_LOSS_T to pass on BOTH clocks, the wall clock (the heartbeats
come on it) and the simulator's clock (the vehicle flies on it), as the offboard-loss failsafe
does. Wall clock alone would fire while a stalled or paused simulation flies nowhere; simulated
time alone would fire between two 1 Hz heartbeats at a speed-up above COM_DL_LOSS_T (at 50x a
heartbeat comes every 50 simulated seconds; PX4 SITL times the loss on its lockstep clock alone, so
a high PX4_SIM_SPEED_FACTOR has the same problem). So it fires after max(T wall seconds, T simulated seconds): at a speed-up k >= 1 after T
wall seconds (T k simulated), below 1 after T simulated seconds. The simulated time is the
simulator's own (``Estimate.t_us``), not the flight clock, which restarts at every arming.

RC: there is no RC link on this vehicle (COM_RC_IN_MODE 4), so PX4's RC-loss failsafe
(NAV_RCL_ACT, COM_RC_LOSS_T) has nothing to watch: NAV_RCL_ACT is informational.

``evaluate`` and ``heartbeat`` are pure; ``LinkLoss`` keeps the state and is the ``Failsafe``
the commander checks every armed control step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Callable, Mapping

from autopilot.commander.failsafe import Decision, FailsafeAction, FailsafeInputs
from autopilot.commander.modes import FlightMode
from autopilot.estimation.estimate import Estimate
from autopilot.events import MAV_SEVERITY_CRITICAL, MAV_SEVERITY_INFO, MAV_SEVERITY_WARNING
from autopilot.param_def import INT32, ParamDef

LINK_LOSS_PARAMS: tuple[ParamDef, ...] = (
    ParamDef("NAV_DLL_ACT", 0, INT32, 0, 3, "",
             "Ground-station link loss action: 0 disabled, 1 hold, 2 return, 3 land", "NAV"),
    ParamDef("COM_DL_LOSS_T", 10, INT32, 1, 300, "s",
             "Ground-station link loss time: no GCS HEARTBEAT this long (wall and sim clock)", "COM"),
)  # fmt: skip
"""The failsafe's entries of the vehicle's parameter table (PX4 names, types and defaults)."""

LINK_LOSS_PARAM_NAMES: frozenset[str] = frozenset(d.name for d in LINK_LOSS_PARAMS)

_DEFAULTS = {d.name: d.default for d in LINK_LOSS_PARAMS}

LOST_TEXT = "Connection to ground station lost"
"""PX4's announcement of the loss (commander event commander_gcs_lost)."""
REGAINED_TEXT = "Data link regained"
"""PX4's announcement of the regained link."""

_ACTIONS: dict[int, FailsafeAction] = {1: FailsafeAction.HOLD, 2: FailsafeAction.RETURN, 3: FailsafeAction.LAND}
"""NAV_DLL_ACT -> the action (0: none)."""
_MODE_OF = {FailsafeAction.HOLD: FlightMode.HOLD, FailsafeAction.RETURN: FlightMode.RETURN,
            FailsafeAction.LAND: FlightMode.LAND}  # fmt: skip
_VERB = {FailsafeAction.HOLD: "holding", FailsafeAction.RETURN: "returning", FailsafeAction.LAND: "landing"}


@dataclass(frozen=True)
class LinkLossParams:
    """The failsafe's settings (from NAV_DLL_ACT and COM_DL_LOSS_T by ``from_store``)."""

    action: int = int(_DEFAULTS["NAV_DLL_ACT"])
    """NAV_DLL_ACT: 0 disabled, 1 hold, 2 return, 3 land."""
    timeout: float = float(_DEFAULTS["COM_DL_LOSS_T"])
    """COM_DL_LOSS_T: lost after this long without a ground-station HEARTBEAT, s (both clocks)."""

    def __post_init__(self) -> None:
        if self.action not in (0, *_ACTIONS):
            raise ValueError(f"LinkLossParams.action must be 0, 1, 2 or 3, got {self.action!r}")
        if not (math.isfinite(self.timeout) and self.timeout > 0.0):
            raise ValueError(f"LinkLossParams.timeout must be > 0 s, got {self.timeout!r}")

    @classmethod
    def from_store(cls, values: Mapping[str, float]) -> LinkLossParams:
        """From parameter values by PX4 name (missing names keep PX4's default); e.g. ``ParamStore``'s."""

        def g(name: str) -> float:
            v = values.get(name)
            return float(_DEFAULTS[name] if v is None else v)

        return cls(action=int(g("NAV_DLL_ACT")), timeout=g("COM_DL_LOSS_T"))


@dataclass(frozen=True)
class LinkLossState:
    """What the failsafe remembers."""

    seen: bool = False
    """A ground-station HEARTBEAT has been received since the start."""
    last_wall: float = -math.inf
    """Wall-clock time of the latest one, s (time.monotonic)."""
    last_sim: float = -math.inf
    """Simulator time when it came, s."""
    lost: bool = False
    """The link is lost (announced)."""
    acted: bool = False
    """This loss's action has been taken (or found unnecessary): not again until the link comes
    back or the vehicle stops flying."""


def heartbeat(state: LinkLossState, wall: float, sim: float) -> tuple[LinkLossState, Decision | None]:
    """A ground-station HEARTBEAT at wall time ``wall`` and simulator time ``sim``, s.

    Returns the new state and, when it ends a loss, the announcement (WARN: it changes no mode;
    the vehicle stays in its failsafe mode until the operator changes it).
    """
    regained = Decision(FailsafeAction.WARN, MAV_SEVERITY_INFO, REGAINED_TEXT) if state.lost else None
    return LinkLossState(seen=True, last_wall=wall, last_sim=sim), regained


def due_action(params: LinkLossParams, mode: FlightMode, mission_finished: bool) -> FailsafeAction | None:
    """The action a lost link calls for in ``mode`` (None: nothing), as PX4's failsafe decides it."""
    if mode is FlightMode.LAND:
        return None  # PX4: the loss is ignored while landing (dll_loss_ignored_land)
    action = _ACTIONS.get(params.action)
    if action is None and mode is FlightMode.MISSION and mission_finished:
        return FailsafeAction.RETURN  # PX4: NAV_DLL_ACT 0, no RC, mission done: return rather than lose the vehicle
    return action


def _never_finished() -> bool:
    return False


def quiet(state: LinkLossState, sim_now: float, timeout: float) -> bool:
    """``evaluate`` at simulator time ``sim_now``, s, would return ``(state, None)``: no ground station
    yet, or the link is up and its last HEARTBEAT no older than ``timeout`` s in simulated time (the
    wall clock is not asked then). The test of every armed step while the link is up."""
    if not state.seen:
        return True
    return not state.lost and state.last_sim <= sim_now and not sim_now - state.last_sim > timeout


def evaluate(state: LinkLossState, wall_now: float | None, sim_now: float, params: LinkLossParams, mode: FlightMode,
             flying: bool, mission_finished: Callable[[], bool] = _never_finished,
             ) -> tuple[LinkLossState, Decision | None]:  # fmt: skip
    """One armed control step at wall time ``wall_now`` (None: unknown, counts as silent) and
    simulator time ``sim_now``, s: the new state and the decision (announcement and action), if any.

    ``mission_finished`` answers whether the mission has been flown to its end; it is asked only
    when a lost link's action is being decided in Mission mode (not on the steps with the link up)."""
    if quiet(state, sim_now, params.timeout):
        return state, None
    if sim_now < state.last_sim:
        state = replace(state, last_sim=sim_now)  # the simulator restarted: count from its new clock
    announce = False
    if not state.lost:
        wall_silent = wall_now is None or wall_now - state.last_wall > params.timeout
        if not (wall_silent and sim_now - state.last_sim > params.timeout):
            return state, None
        state = replace(state, lost=True, acted=False)
        announce = True
    if state.acted:
        if not flying:
            state = replace(state, acted=False)  # landed (or disarming): a new take-off meets the loss again
        return state, None
    action = due_action(params, mode, mode is FlightMode.MISSION and mission_finished())
    if action is None or not flying:
        # Nothing to do now; the action waits for a take-off, a finished mission or a mode other than Land.
        return state, (Decision(FailsafeAction.WARN, MAV_SEVERITY_WARNING, LOST_TEXT) if announce else None)
    state = replace(state, acted=True)
    if _MODE_OF[action] is mode:
        # Already there (Return on a low battery, say): entering it again would restart it.
        return state, (Decision(FailsafeAction.WARN, MAV_SEVERITY_CRITICAL, LOST_TEXT) if announce else None)
    return state, Decision(action, MAV_SEVERITY_CRITICAL, f"{LOST_TEXT}: {_VERB[action]}")


def sim_seconds(est: Estimate) -> float:
    """The simulator's time of an estimate, s (its own time when it has no microseconds: in-process tests)."""
    return est.t if est.t_us is None else est.t_us / 1e6


class LinkLoss:
    """The data-link-loss failsafe, registered with ``Commander.failsafes``; the application calls
    ``heartbeat`` for every ground-station HEARTBEAT and announces what it returns."""

    name = "link_loss"

    def __init__(self, params: LinkLossParams | None = None,
                 mission_finished: Callable[[], bool] = _never_finished) -> None:  # fmt: skip
        self.params = params if params is not None else LinkLossParams()
        self.state = LinkLossState()
        self._mission_finished = mission_finished
        """True when the mission has been flown to its end (PX4's mission_finished)."""

    def set_params(self, params: LinkLossParams) -> None:
        self.params = params

    @property
    def lost(self) -> bool:
        """The ground-station link is lost (detected while armed)."""
        return self.state.lost

    def heartbeat(self, wall: float, sim: float) -> Decision | None:
        """A ground-station HEARTBEAT (wall and simulator time, s): the announcement to send, if any."""
        self.state, regained = heartbeat(self.state, wall, sim)
        return regained

    def check(self, inputs: FailsafeInputs) -> Decision | None:
        sim_now = sim_seconds(inputs.est)
        if quiet(self.state, sim_now, self.params.timeout):
            return None  # evaluate's answer on every step with the link up, without its call
        self.state, decision = evaluate(self.state, inputs.wall_time, sim_now, self.params, inputs.mode,
                                        inputs.flying, self._mission_finished)  # fmt: skip
        return decision
