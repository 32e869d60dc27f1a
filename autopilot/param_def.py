"""One parameter's definition (name, type, range, unit), and the float32 rounding ground stations see.

Its own module so that each part of the flight code can define its parameters next to itself (PX4
style: ``autopilot.estimation.params``), and ``autopilot.parameters`` gathers them into the table,
without an import cycle.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

INT32 = "INT32"
REAL32 = "REAL32"
_INT32_MIN, _INT32_MAX = -(2**31), 2**31 - 1


class ParamError(ValueError):
    """A parameter name or value was refused; the message says which and why."""


@dataclass(frozen=True)
class ParamDef:
    """One entry of the parameter table."""

    name: str
    """MAVLink param_id: ASCII, at most 16 characters."""
    default: float
    """Value when nothing was set, in ``unit``."""
    ptype: str = REAL32
    """``"INT32"`` or ``"REAL32"`` (MAV_PARAM_TYPE 6 / 9)."""
    min: float = -math.inf
    """Smallest accepted value, in ``unit``."""
    max: float = math.inf
    """Largest accepted value, in ``unit``."""
    unit: str = ""
    """Unit of the value as shown to users ("m/s", "deg", ...)."""
    description: str = ""
    """One line for users."""
    group: str = ""
    """Group name (the name's prefix family), for documentation and listings."""
    read_only: bool = False
    """Refuse PARAM_SET (the value is fixed at start-up)."""
    relay_to_sitl: bool = False
    """The simulator owns the effect: the application relays changes to the SITL."""
    trigger: bool = False
    """Setting it starts an event (a SIM_* push, twist, gust) that the simulator ends by resetting it:
    never persisted, never re-sent to the SITL on reconnection (that would repeat the event)."""

    def __post_init__(self) -> None:
        if not self.name or len(self.name) > 16 or not self.name.isascii() or "\0" in self.name:
            raise ValueError(f"parameter name must be 1-16 ASCII characters, got {self.name!r}")
        if self.ptype not in (INT32, REAL32):
            raise ValueError(f"{self.name}: ptype must be INT32 or REAL32, got {self.ptype!r}")
        if math.isnan(self.min) or math.isnan(self.max) or self.min > self.max:
            raise ValueError(f"{self.name}: invalid range [{self.min}, {self.max}]")
        if not (math.isfinite(self.default) and self.min <= self.default <= self.max):
            raise ValueError(f"{self.name}: default {self.default!r} outside [{self.min}, {self.max}]")
        object.__setattr__(self, "default", float(self.default))
        if self.ptype == INT32:
            if self.default != int(self.default):
                raise ValueError(f"{self.name}: INT32 default must be an integer, got {self.default!r}")
            object.__setattr__(self, "min", max(self.min, float(_INT32_MIN)))
            object.__setattr__(self, "max", min(self.max, float(_INT32_MAX)))

    @property
    def range_text(self) -> str:
        """The accepted range as a user reads it, e.g. ``[0, 20] m/s``."""
        unit = f" {self.unit}" if self.unit else ""
        return f"[{format_value(self.min)}, {format_value(self.max)}]{unit}"


def format_value(x: float) -> str:
    """A value as a user reads it in a message (shortest %g form)."""
    return f"{x:g}"


def f32(x: float) -> float:
    """x rounded to float32, as a ground station sees it (inf beyond float32's range)."""
    try:
        return struct.unpack("<f", struct.pack("<f", x))[0]
    except OverflowError:
        return math.copysign(math.inf, x)
