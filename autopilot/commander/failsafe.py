"""Failsafe decisions: the ``Failsafe`` interface, its actions, the registry and today's failsafes.

A failsafe watches one condition and, when the vehicle must act on it, returns a ``Decision``: an
action (PX4's failsafe actions, in rising severity) and the STATUSTEXT that says why. The commander
checks the registered failsafes (``FailsafeRegistry``) every armed control step, in the order they
were added, announces every decision and carries out the most severe action (as PX4's failsafe
framework does). A failsafe that needs inputs of its own (a battery reading, a fence, the time of a
ground station's last heartbeat) keeps a reference to their source or is fed by the application;
``FailsafeInputs`` is what all of them see.

Today's failsafes, without RC as on this vehicle:

- ``OffboardLoss`` (PX4's COM_OF_LOSS_T with COM_OBL_ACT): offboard setpoints older than the time-out,
  on both clocks, end offboard flight in Hold. Checked every step.
- ``PositionLoss``: the estimator stops trusting the horizontal position in a mode that holds or
  flies to positions: land where the vehicle is, on dead reckoning. Its trigger is an event (the
  application tells ``FlightController.position_lost`` on the step it happens), so it is checked
  then, not every step.

Geofence, battery and data-link loss failsafes implement ``Failsafe`` and are added with
``Commander.failsafes.add`` (the geofence's: ``autopilot.commander.geofence_failsafe``).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import TYPE_CHECKING, Iterator, NamedTuple, Protocol

from autopilot.commander.landed import LandedState
from autopilot.commander.modes import MODE_TABLE, FlightMode
from autopilot.estimation.estimate import Estimate
from autopilot.events import MAV_SEVERITY_CRITICAL, MAV_SEVERITY_WARNING

if TYPE_CHECKING:
    from autopilot.flight import FlightSettings
    from autopilot.navigator.offboard import OffboardSetpoints


class FailsafeAction(enum.IntEnum):
    """What a failsafe makes the vehicle do, in rising severity (the order of PX4's failsafe actions)."""

    WARN = 1
    """Announce only."""
    HOLD = 2
    """Hold where the vehicle is (Hold mode)."""
    RETURN = 3
    """Return to launch and land there (Return mode)."""
    LAND = 4
    """Land where the vehicle is (Land mode)."""
    TERMINATE = 5
    """Flight termination (PX4 "terminate", GF_ACTION 4): the motors stop at once; the vehicle falls."""


@dataclass(frozen=True)
class Decision:
    """A failsafe's verdict: the action, and the STATUSTEXT (MAV_SEVERITY, text) that announces it."""

    action: FailsafeAction
    severity: int
    text: str
    stop_ned: tuple[float, float, float] | None = None
    """Where to bring the vehicle to rest before the action (NED m about home): a predicted geofence
    breach stops short of the fence; None: the action starts where the vehicle is."""


class FailsafeInputs(NamedTuple):
    """What every failsafe sees when it is checked (immutable; a NamedTuple: one is made every armed step)."""

    est: Estimate
    """The latest estimate, on the flight clock."""
    wall_time: float | None
    """Wall-clock time, s (None when unknown: in-process tests)."""
    mode: FlightMode
    landed_state: LandedState
    flying: bool
    """Armed and flying a task (taking off, in the air or landing)."""
    settings: FlightSettings


class Failsafe(Protocol):
    """One failsafe."""

    name: str
    """Its key in the registry (e.g. "offboard_loss", "geofence")."""

    def check(self, inputs: FailsafeInputs) -> Decision | None:
        """The decision when the vehicle must act now, else None (called once per armed control step)."""
        ...


class FailsafeRegistry:
    """The failsafes the commander checks every armed control step, in the order they were added."""

    def __init__(self) -> None:
        self._failsafes: dict[str, Failsafe] = {}
        self._checks: tuple = ()
        """The registered failsafes' bound ``check`` methods, in order (looked up once, not every step)."""

    def add(self, failsafe: Failsafe) -> None:
        if failsafe.name in self._failsafes:
            raise ValueError(f"a failsafe named {failsafe.name!r} is registered already")
        self._failsafes[failsafe.name] = failsafe
        self._checks = (*self._checks, failsafe.check)

    def __getitem__(self, name: str) -> Failsafe:
        return self._failsafes[name]

    def __iter__(self) -> Iterator[Failsafe]:
        return iter(self._failsafes.values())

    def check(self, inputs: FailsafeInputs) -> list[Decision]:
        """Every registered failsafe's decision for this step, in registry order."""
        decisions = []
        for check in self._checks:
            d = check(inputs)
            if d is not None:
                decisions.append(d)
        return decisions


_OFFBOARD = FlightMode.OFFBOARD
"""Looked up once: OffboardLoss.check tests it every armed step."""


class OffboardLoss:
    """Offboard setpoints lost (COM_OF_LOSS_T): leave offboard and hold."""

    name = "offboard_loss"

    def __init__(self, setpoints: OffboardSetpoints):
        self.setpoints = setpoints

    def check(self, inputs: FailsafeInputs) -> Decision | None:
        if inputs.mode is not _OFFBOARD:
            return None
        # At a high speed-up a live stream looks sparse in sim time: also require wall-clock silence.
        if not self.setpoints.stale(inputs.est.t, inputs.wall_time, inputs.settings.offboard_loss_timeout):
            return None
        return Decision(FailsafeAction.HOLD, MAV_SEVERITY_WARNING, "Offboard setpoints lost: holding")


class PositionLoss:
    """Position lost in Hold, Mission, Return or Takeoff: land where the vehicle is, flying on dead
    reckoning meanwhile; other modes are left as they are (Land already descends; offboard is the
    script's to handle)."""

    name = "position_loss"

    def check(self, inputs: FailsafeInputs) -> Decision | None:
        if not inputs.flying or not MODE_TABLE[inputs.mode].needs_position:
            return None
        return Decision(FailsafeAction.LAND, MAV_SEVERITY_CRITICAL, "Failsafe: position lost, landing")
