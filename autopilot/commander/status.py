"""The vehicle status (PX4's vehicle_status topic): written by the commander, read by the navigator."""

from __future__ import annotations

from dataclasses import dataclass

from autopilot.commander.landed import LandedState
from autopilot.commander.modes import FlightMode


@dataclass
class VehicleStatus:
    """Whether the motors are armed, the flight mode and the landed state. Only the commander writes it."""

    armed: bool = False
    mode: FlightMode = FlightMode.HOLD
    landed_state: LandedState = LandedState.ON_GROUND
