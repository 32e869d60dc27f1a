"""Flight modes on the wire: HEARTBEAT base_mode/custom_mode, SET_MODE and MAV_CMD_DO_SET_MODE.

Two profiles (docs/ground-stations.md §0, §2.4, §9):

``Profile.PX4`` (HEARTBEAT autopilot MAV_AUTOPILOT_PX4 = 12, the default): custom_mode is PX4's
``main_mode << 16 | sub_mode << 24`` (px4_custom_mode.h), the only encoding on which
QGroundControl, MAVSDK and MAVProxy agree. Our modes:

=========  =========  ===========
FlightMode PX4 main/sub custom_mode
=========  =========  ===========
TAKEOFF    4/2        33816576
HOLD       4/3        50593792
MISSION    4/4        67371008
RETURN     4/5        84148224
LAND       4/6        100925440
OFFBOARD   6/0        393216
=========  =========  ===========

Other PX4 modes a client may ask for: AUTO.READY (4/1), POSCTL (3/0) and ALTCTL (2/0) become
HOLD. Without stick input (COM_RC_IN_MODE = 4) Position and Altitude mode amount to holding the
current position, which is what Hold does, and READY is PX4's "auto, nothing to do"; the
heartbeat then reports Hold, honestly. Modes that need an operator's attitude sticks (MANUAL,
STABILIZED, ACRO, RATTITUDE) and the AUTO/POSCTL sub-modes this vehicle does not have (follow
target, precision land, orbit, VTOL ...) are refused (decoders return None).

``Profile.GENERIC`` (MAV_AUTOPILOT_GENERIC = 0): custom_mode is our own small numbering. The
numbers are those of ArduCopter's equivalent modes, because pymavlink and MAVProxy decode and set
the custom_mode of a non-PX4 quadrotor with ArduCopter's table (docs/ground-stations.md §0.4, §3.2), so
``mode LOITER`` / ``mode AUTO`` / ``mode RTL`` / ``mode LAND`` / ``mode GUIDED`` in MAVProxy mean
Hold / Mission / Return / Land / Offboard and its display agrees. ArduCopter has no take-off mode:
TAKEOFF is 100. (MAVSDK decodes PX4 numbers whatever the autopilot says, so under GENERIC its mode
display disagrees; that is what GENERIC costs, §9.)

base_mode: CUSTOM_MODE_ENABLED, plus SAFETY_ARMED when armed, plus AUTO | GUIDED | STABILIZE
(informational; every mode of ours is autonomous and stabilised), as PX4 reports: 29 disarmed,
157 armed. HIL_ENABLED is never set (MAVSDK copies it back into DO_SET_MODE). A mode request
without CUSTOM_MODE_ENABLED is refused: without it custom_mode has no meaning, and the standard
base_mode flags do not name one of our modes. The SAFETY_ARMED bit of a request is ignored:
arming is MAV_CMD_COMPONENT_ARM_DISARM's job (QGC copies the current flags into SET_MODE).
"""

from __future__ import annotations

import enum
import math

from autopilot.flight import FlightMode

MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_AUTO_ENABLED = 4
MAV_MODE_FLAG_GUIDED_ENABLED = 8
MAV_MODE_FLAG_STABILIZE_ENABLED = 16
MAV_MODE_FLAG_SAFETY_ARMED = 128
_INFO_FLAGS = MAV_MODE_FLAG_AUTO_ENABLED | MAV_MODE_FLAG_GUIDED_ENABLED | MAV_MODE_FLAG_STABILIZE_ENABLED


class Profile(enum.Enum):
    """The identity the vehicle presents; the value is HEARTBEAT.autopilot (MAV_AUTOPILOT)."""

    PX4 = 12
    GENERIC = 0

    @property
    def autopilot(self) -> int:
        """MAV_AUTOPILOT value for HEARTBEAT.autopilot."""
        return self.value

    @classmethod
    def parse(cls, name: str) -> "Profile":
        """``"px4"`` or ``"generic"`` (case-insensitive), as given to ``--autopilot``."""
        try:
            return cls[name.strip().upper()]
        except KeyError:
            raise ValueError(f"unknown autopilot profile {name!r}: use 'px4' or 'generic'") from None


# PX4 main modes and AUTO sub-modes (px4_custom_mode.h).
PX4_MAIN_MANUAL, PX4_MAIN_ALTCTL, PX4_MAIN_POSCTL, PX4_MAIN_AUTO = 1, 2, 3, 4
PX4_MAIN_ACRO, PX4_MAIN_OFFBOARD, PX4_MAIN_STABILIZED, PX4_MAIN_RATTITUDE = 5, 6, 7, 8
PX4_AUTO_READY, PX4_AUTO_TAKEOFF, PX4_AUTO_LOITER, PX4_AUTO_MISSION = 1, 2, 3, 4
PX4_AUTO_RTL, PX4_AUTO_LAND = 5, 6

_PX4_MAIN_NAMES = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED",
                   8: "RATTITUDE", 9: "SIMPLE", 10: "TERMINATION"}  # fmt: skip
_PX4_AUTO_NAMES = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND", 8: "FOLLOW_TARGET",
                   9: "PRECLAND", 10: "VTOL_TAKEOFF"}  # fmt: skip

_PX4_ENCODE: dict[FlightMode, tuple[int, int]] = {
    FlightMode.TAKEOFF: (PX4_MAIN_AUTO, PX4_AUTO_TAKEOFF),
    FlightMode.HOLD: (PX4_MAIN_AUTO, PX4_AUTO_LOITER),
    FlightMode.MISSION: (PX4_MAIN_AUTO, PX4_AUTO_MISSION),
    FlightMode.RETURN: (PX4_MAIN_AUTO, PX4_AUTO_RTL),
    FlightMode.LAND: (PX4_MAIN_AUTO, PX4_AUTO_LAND),
    FlightMode.OFFBOARD: (PX4_MAIN_OFFBOARD, 0),
}
_PX4_DECODE: dict[tuple[int, int], FlightMode] = {v: k for k, v in _PX4_ENCODE.items()}
_PX4_DECODE.update(
    {
        (PX4_MAIN_AUTO, PX4_AUTO_READY): FlightMode.HOLD,
        (PX4_MAIN_POSCTL, 0): FlightMode.HOLD,
        (PX4_MAIN_ALTCTL, 0): FlightMode.HOLD,
    }
)

GENERIC_CUSTOM_MODES: dict[FlightMode, int] = {
    FlightMode.HOLD: 5,  # ArduCopter LOITER
    FlightMode.MISSION: 3,  # AUTO
    FlightMode.RETURN: 6,  # RTL
    FlightMode.LAND: 9,  # LAND
    FlightMode.OFFBOARD: 4,  # GUIDED
    FlightMode.TAKEOFF: 100,  # no ArduCopter equivalent
}
"""custom_mode of each FlightMode under Profile.GENERIC."""
_GENERIC_DECODE = {v: k for k, v in GENERIC_CUSTOM_MODES.items()}


def px4_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    """PX4's 32-bit custom_mode for (main_mode, sub_mode)."""
    return (main_mode & 0xFF) << 16 | (sub_mode & 0xFF) << 24


def px4_split(custom_mode: int) -> tuple[int, int]:
    """(main_mode, sub_mode) of a PX4 custom_mode."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def encode(mode: FlightMode, profile: Profile, armed: bool = False) -> tuple[int, int]:
    """(base_mode, custom_mode) for HEARTBEAT."""
    base = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | _INFO_FLAGS
    if armed:
        base |= MAV_MODE_FLAG_SAFETY_ARMED
    if profile is Profile.PX4:
        return base, px4_custom_mode(*_PX4_ENCODE[mode])
    return base, GENERIC_CUSTOM_MODES[mode]


def decode_set_mode(base_mode: int, custom_mode: int, profile: Profile) -> FlightMode | None:
    """The FlightMode a SET_MODE (msg 11) asks for, or None if it names no mode we fly."""
    if not int(base_mode) & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return None
    custom_mode = int(custom_mode) & 0xFFFFFFFF
    if profile is Profile.PX4:
        if custom_mode & 0xFFFF:  # PX4 leaves the low 16 bits zero; anything else is not a PX4 mode
            return None
        return _PX4_DECODE.get(px4_split(custom_mode))
    return _GENERIC_DECODE.get(custom_mode)


def decode_do_set_mode(param1: float, param2: float, param3: float, profile: Profile) -> FlightMode | None:
    """The FlightMode of MAV_CMD_DO_SET_MODE(base_mode, custom mode, custom sub-mode), or None.

    Under PX4, param2 is the main mode and param3 the sub-mode (MAVSDK, MAVProxy, pymavlink);
    under GENERIC, param2 is the whole custom_mode (MAVProxy's ``DO_SET_MODE(1, n)``) and param3
    must be 0 or NaN. Non-finite, negative or non-integer values name no mode.
    """
    base = _as_uint(param1, 0xFF)
    main = _as_uint(param2, 0xFF if profile is Profile.PX4 else 0xFFFFFFFF)
    sub = 0 if param3 is None or (isinstance(param3, float) and math.isnan(param3)) else _as_uint(param3, 0xFF)
    if base is None or main is None or sub is None:
        return None
    if profile is Profile.PX4:
        return decode_set_mode(base, px4_custom_mode(main, sub), profile)
    if sub != 0:
        return None
    return decode_set_mode(base, main, profile)


def describe(custom_mode: int, profile: Profile) -> str:
    """A mode number as a user reads it, for refusals: ``"PX4 MANUAL (1/0)"``, ``"custom_mode 7"``."""
    if profile is Profile.PX4:
        main, sub = px4_split(int(custom_mode) & 0xFFFFFFFF)
        name = _PX4_MAIN_NAMES.get(main, "unknown")
        if main == PX4_MAIN_AUTO:
            name += "." + _PX4_AUTO_NAMES.get(sub, "unknown")
        return f"PX4 {name} ({main}/{sub})"
    return f"custom_mode {int(custom_mode)}"


def _as_uint(x: float, limit: int) -> int | None:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    if not math.isfinite(v) or v < 0 or v != int(v) or v > limit:
        return None
    return int(v)
