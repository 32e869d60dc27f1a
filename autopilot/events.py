"""What the flight code tells the ground stations about, as types (the telemetry turns them into MAVLink).

Each event is a small frozen dataclass; the flight code appends them to one ``EventQueue`` in the
order they happen and the telemetry drains it after every control step (MISSION_ITEM_REACHED,
STATUSTEXT, HEARTBEAT on a mode or arming change, EXTENDED_SYS_STATE, MISSION_CURRENT). No I/O here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Union

if TYPE_CHECKING:
    from autopilot.commander.landed import LandedState
    from autopilot.commander.modes import FlightMode

# MAV_SEVERITY values used by the flight code (common.xml).
MAV_SEVERITY_CRITICAL = 2
MAV_SEVERITY_WARNING = 4
MAV_SEVERITY_NOTICE = 5
MAV_SEVERITY_INFO = 6


@dataclass(frozen=True)
class ItemReached:
    """Mission item ``seq`` is done (MISSION_ITEM_REACHED)."""

    seq: int


@dataclass(frozen=True)
class StatusText:
    """A message for the operator (STATUSTEXT)."""

    severity: int
    """MAV_SEVERITY."""
    text: str


@dataclass(frozen=True)
class ModeChanged:
    """The flight mode changed (HEARTBEAT, MISSION_CURRENT.mission_mode)."""

    mode: FlightMode


@dataclass(frozen=True)
class ArmedChanged:
    """The vehicle armed or disarmed (HEARTBEAT); why it disarmed goes out as a StatusText."""

    armed: bool


@dataclass(frozen=True)
class LandedChanged:
    """The landed state changed (EXTENDED_SYS_STATE.landed_state)."""

    state: LandedState


@dataclass(frozen=True)
class MissionCurrentChanged:
    """The current mission item, or the mission's progress, changed (MISSION_CURRENT)."""

    seq: int


Event = Union[ItemReached, StatusText, ModeChanged, ArmedChanged, LandedChanged, MissionCurrentChanged]


class EventQueue:
    """The events of the flight code, in the order they happened, until the telemetry drains them."""

    def __init__(self) -> None:
        self._events: list[Event] = []

    def emit(self, event: Event) -> None:
        self._events.append(event)

    def drain(self) -> list[Event]:
        events, self._events = self._events, []
        return events
