"""The flight modes, with PX4's meanings, and the mode table: what each needs and how it is entered.

The MAVLink encoding of the modes lives in autopilot.mavlink.modes.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable, Mapping

if TYPE_CHECKING:
    from autopilot.commander.command_result import CommandResult
    from autopilot.commander.commander import Commander


class FlightMode(enum.Enum):
    """The flight modes (PX4: Hold = AUTO_LOITER, Mission = AUTO_MISSION, Return = AUTO_RTL, ...)."""

    HOLD = "hold"
    MISSION = "mission"
    RETURN = "return"
    LAND = "land"
    TAKEOFF = "takeoff"
    OFFBOARD = "offboard"


@dataclass(frozen=True)
class ModeSpec:
    """One row of the mode table."""

    needs_position: bool
    """The mode holds or flies to positions: refused while armed without a position estimate, and
    left by the position-loss failsafe."""
    enter: Callable[[Commander], CommandResult]
    """Enters the mode (its own refusals included) when the operator selects it."""


MODE_TABLE: Mapping[FlightMode, ModeSpec] = {
    FlightMode.HOLD: ModeSpec(True, lambda c: c.enter_hold()),
    FlightMode.MISSION: ModeSpec(True, lambda c: c.enter_mission()),
    FlightMode.RETURN: ModeSpec(True, lambda c: c.return_to_launch()),
    FlightMode.LAND: ModeSpec(False, lambda c: c.land()),
    FlightMode.TAKEOFF: ModeSpec(True, lambda c: c.takeoff(None)),
    FlightMode.OFFBOARD: ModeSpec(False, lambda c: c.enter_offboard()),
}
"""Every flight mode: set_mode looks the mode up here instead of an if-chain."""
