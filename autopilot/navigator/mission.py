"""The mission executor: which item is current, and the DO items done on the way to the next navigation item.

``walk(seq)`` starts at item seq: DO_CHANGE_SPEED, DO_LAND_START and DO_JUMP complete at once (each
announced as reached) until a navigation item, the end of the mission, or a DO_JUMP cycle without a
navigation item; the navigator flies the navigation item. The events (MISSION_CURRENT, item
reached, "Mission finished") go out in the order PX4 sends them.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import TYPE_CHECKING, Union

from autopilot.events import (
    MAV_SEVERITY_INFO,
    MAV_SEVERITY_WARNING,
    EventQueue,
    ItemReached,
    MissionCurrentChanged,
    StatusText,
)
from autopilot.mission import CMD_DO_CHANGE_SPEED, CMD_DO_JUMP, CMD_DO_LAND_START, Mission, MissionItem
from autopilot.navigator.speeds import Speeds, change_speed

if TYPE_CHECKING:
    from autopilot.flight import FlightSettings


class MissionState(enum.IntEnum):
    """MISSION_STATE."""

    UNKNOWN = 0
    NO_MISSION = 1
    NOT_STARTED = 2
    ACTIVE = 3
    PAUSED = 4
    COMPLETE = 5


@dataclass(frozen=True)
class FlyItem:
    """The walk stopped at a navigation item: fly it."""

    item: MissionItem


@dataclass(frozen=True)
class MissionFinished:
    """The walk ran past the last item: the mission is complete."""


@dataclass(frozen=True)
class JumpLoop:
    """DO_JUMPs jump to each other with no navigation item between them: the mission is stopped."""


WalkResult = Union[FlyItem, MissionFinished, JumpLoop]


class MissionExecutor:
    """The mission's progress: the current item (``seq``), MISSION_STATE (``state``), DO_JUMP counters."""

    def __init__(self, events: EventQueue):
        self._events = events
        self.mission: Mission | None = None
        self.seq = 0
        self.state = MissionState.NO_MISSION
        self._jump_left: dict[int, int] = {}

    @property
    def ready(self) -> bool:
        """A mission with items is loaded."""
        return self.mission is not None and len(self.mission.items) > 0

    @property
    def active(self) -> bool:
        return self.state is MissionState.ACTIVE

    def load(self, mission: Mission) -> None:
        """A newly accepted mission replaces the old one; progress restarts at its first item."""
        self.mission = mission
        self.seq = 0
        self._jump_left = {}
        self.state = MissionState.NOT_STARTED if mission.items else MissionState.NO_MISSION

    def restart(self, first: int) -> None:
        """Start over at item ``first``, with every DO_JUMP's repeat count full again."""
        self.seq = first
        self._jump_left = {}

    def rewind(self) -> None:
        """A completed mission, selected again while disarmed: ready to fly from item 0 (the DO_JUMP
        counters are kept; a mission start or MISSION_SET_CURRENT with reset refills them)."""
        self.seq = 0
        self.state = MissionState.NOT_STARTED

    def reset_jumps(self) -> None:
        """DO_SET_MISSION_CURRENT with reset: the DO_JUMP counters are full again, and a completed
        mission can be flown again."""
        self._jump_left = {}
        if self.state is MissionState.COMPLETE:
            self.state = MissionState.NOT_STARTED

    def pause(self) -> None:
        """Mission mode left: an active mission is paused (resumed from ``seq``)."""
        if self.state is MissionState.ACTIVE:
            self.state = MissionState.PAUSED

    def item_reached(self) -> int:
        """The current navigation item is done: announce it; returns the next item's seq."""
        self._events.emit(ItemReached(self.seq))
        return self.seq + 1

    def walk(self, seq: int, speeds: Speeds, settings: FlightSettings) -> tuple[WalkResult, Speeds]:
        """Make item ``seq`` current and carry out the DO items from there on (see the module).

        Returns what to do next and the speeds after any DO_CHANGE_SPEED on the way.
        """
        items = self.mission.items
        # DO items complete at once; a cycle of DO_JUMPs with no navigation item between them would
        # never let the step return. More than this many in a row is such a cycle.
        budget = 2 * len(items) + 2 + sum(max(int(i.param2), 0) for i in items if i.command == CMD_DO_JUMP)
        while True:
            if seq >= len(items):
                self._complete()
                return MissionFinished(), speeds
            budget -= 1
            if budget < 0:
                self._events.emit(StatusText(MAV_SEVERITY_WARNING, "Mission stopped: DO_JUMP loop without a navigation item"))
                self.state = MissionState.COMPLETE
                return JumpLoop(), speeds
            self.seq = seq
            self.state = MissionState.ACTIVE
            self._events.emit(MissionCurrentChanged(seq))
            item = items[seq]
            if item.command == CMD_DO_CHANGE_SPEED:
                speeds = change_speed(speeds, int(item.param1), item.param2, settings)
                self._events.emit(ItemReached(seq))
                seq += 1
            elif item.command == CMD_DO_LAND_START:  # only a marker (MAVProxy's `land` starts after it)
                self._events.emit(ItemReached(seq))
                seq += 1
            elif item.command == CMD_DO_JUMP:
                target = int(item.param1)
                left = self._jump_left.setdefault(seq, int(item.param2))
                self._events.emit(ItemReached(seq))
                if left != 0 and 0 <= target < len(items):
                    if left > 0:
                        self._jump_left[seq] = left - 1
                    seq = target
                else:
                    seq += 1
            else:
                return FlyItem(item), speeds

    def _complete(self) -> None:
        self.state = MissionState.COMPLETE
        self.seq = max(len(self.mission.items) - 1, 0)
        self._events.emit(MissionCurrentChanged(self.seq))
        self._events.emit(StatusText(MAV_SEVERITY_INFO, "Mission finished"))
