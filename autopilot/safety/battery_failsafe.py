"""The battery failsafe: PX4's warning levels and actions, and its remaining-flight-time estimate.

Input: the battery reading the simulator sends (voltage, current, consumed charge, remaining
fraction; ``BatteryReadingLike``), whether the vehicle is armed, and the flight clock. Output: a
``Decision`` for the commander (mode change, STATUSTEXT, arming refusal) and BATTERY_STATUS
(charge_state, time_remaining).

PX4 semantics followed (src/lib/battery/battery.cpp, src/modules/commander/failsafe/failsafe.cpp,
HealthAndArmingChecks/checks/batteryCheck.cpp, commander_params.yaml):

* Levels from the remaining fraction, checked worst first with strict "<": emergency below
  BAT_EMERGEN_THR, critical below BAT_CRIT_THR, low below BAT_LOW_THR (defaults 0.05, 0.07, 0.15).
* While armed the level only rises (batteryCheck: "if armed, only allow increase of battery
  warning severity"). That is also the hysteresis in flight: a noisy reading that dips under a
  threshold once holds the level, and nothing flaps. On the ground the level may fall again
  (a fresh pack, a changed SIM_BATT_CAP_AH), but only once the fraction is ``hysteresis`` (0.01,
  not a PX4 parameter) above the threshold.
* COM_LOW_BAT_ACT: 0 warning only (PX4's default), 2 Land at critical, 3 Return at critical and
  Land at emergency; 1 (Return at both, still in PX4's code but not offered in its parameter
  list) is honoured. The low level only warns. If the vehicle was armed at a level (PX4: arming
  through COM_ARM_BAT_MIN, here also a forced arm), that level and lower only warn.
* Arming is refused at critical and worse (batteryCheck: arming-check failure for all modes when
  critical_or_higher; the low level is a warning only).
* Remaining flight time, for BATTERY_STATUS.time_remaining: remaining charge over the average
  current, as battery.cpp's computeRemainingTime: a first-order average of the current with a
  50 s time constant, started at BAT_AVRG_CURRENT and fed only while armed. The remaining charge
  is remaining fraction x capacity, the capacity being BAT1_CAPACITY when set (> 0), else the
  pack's own, consumed / (1 - remaining), as a smart battery reports its full-charge capacity
  (unknown until 0.1 % has been drawn, and for an unlimited pack: then no estimate).

``evaluate`` is pure: the caller keeps the returned state for the next call.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, replace
from typing import Mapping, Protocol

from pymavlink.dialects.v20 import common as M

from autopilot.param_def import INT32, REAL32, ParamDef

BATTERY_PARAMS: tuple[ParamDef, ...] = (
    ParamDef("BAT_LOW_THR", 0.15, REAL32, 0.12, 0.5, "norm",
             "Low battery threshold (remaining fraction): warning", "BAT"),
    ParamDef("BAT_CRIT_THR", 0.07, REAL32, 0.05, 0.5, "norm",
             "Critical battery threshold: COM_LOW_BAT_ACT, arming refused", "BAT"),
    ParamDef("BAT_EMERGEN_THR", 0.05, REAL32, 0.03, 0.5, "norm",
             "Emergency battery threshold: land now (COM_LOW_BAT_ACT 2, 3)", "BAT"),
    ParamDef("BAT_AVRG_CURRENT", 15.0, REAL32, 0.0, 500.0, "A",
             "Expected current in flight: start of the average for the remaining flight time", "BAT"),
    ParamDef("BAT1_CAPACITY", -1.0, REAL32, -1.0, 100000.0, "mAh",
             "Battery capacity (-1: the pack's own, from consumed charge and remaining fraction)", "BAT"),
    ParamDef("COM_LOW_BAT_ACT", 0, INT32, 0, 3, "",
             "Battery failsafe: 0 warning, 2 land, 3 return at critical, land at emergency", "COM"),
)  # fmt: skip
"""The battery failsafe's entries of the vehicle's parameter table (PX4 names, units, defaults, ranges)."""

_DEFAULTS = {d.name: d.default for d in BATTERY_PARAMS}

CURRENT_AVERAGE_TAU_S = 50.0
"""Time constant of PX4's average-current filter (battery.cpp, _current_average_filter_a), s."""


class BatteryLevel(enum.IntEnum):
    """PX4's battery warning levels (battery_status.warning), in rising severity."""

    OK = 0
    LOW = 1
    CRITICAL = 2
    EMERGENCY = 3

    @property
    def charge_state(self) -> int:
        """MAV_BATTERY_CHARGE_STATE for BATTERY_STATUS.charge_state."""
        return _CHARGE_STATE[self]

    @property
    def severity(self) -> int:
        """MAV_SEVERITY of the level's STATUSTEXT."""
        return _SEVERITY[self]


_CHARGE_STATE = {
    BatteryLevel.OK: M.MAV_BATTERY_CHARGE_STATE_OK,
    BatteryLevel.LOW: M.MAV_BATTERY_CHARGE_STATE_LOW,
    BatteryLevel.CRITICAL: M.MAV_BATTERY_CHARGE_STATE_CRITICAL,
    BatteryLevel.EMERGENCY: M.MAV_BATTERY_CHARGE_STATE_EMERGENCY,
}
_SEVERITY = {
    BatteryLevel.OK: M.MAV_SEVERITY_INFO,
    BatteryLevel.LOW: M.MAV_SEVERITY_WARNING,
    BatteryLevel.CRITICAL: M.MAV_SEVERITY_CRITICAL,
    BatteryLevel.EMERGENCY: M.MAV_SEVERITY_EMERGENCY,
}


class BatteryAction(enum.Enum):
    """What the commander does when a level is entered in flight."""

    NONE = "none"
    """Nothing (level unchanged, improved, or the vehicle is disarmed)."""
    WARN = "warn"
    """Announce only."""
    RETURN = "return"
    """Switch to Return (critical with COM_LOW_BAT_ACT 3)."""
    LAND = "land"
    """Switch to Land (critical with COM_LOW_BAT_ACT 2)."""
    LAND_NOW = "land-now"
    """Land where it is, at once, no return first (emergency with COM_LOW_BAT_ACT 2 or 3)."""


class BatteryReadingLike(Protocol):
    """The fields of a battery reading the failsafe reads (sitl.battery.BatteryReading has them)."""

    @property
    def current_a(self) -> float: ...
    @property
    def consumed_mah(self) -> float: ...
    @property
    def remaining(self) -> float: ...


@dataclass(frozen=True)
class BatteryFailsafeParams:
    """The battery failsafe's settings (from the BAT_* and COM_LOW_BAT_ACT values by ``from_store``)."""

    low_thr: float = _DEFAULTS["BAT_LOW_THR"]
    """BAT_LOW_THR: low below this remaining fraction."""
    crit_thr: float = _DEFAULTS["BAT_CRIT_THR"]
    """BAT_CRIT_THR: critical below this remaining fraction."""
    emergen_thr: float = _DEFAULTS["BAT_EMERGEN_THR"]
    """BAT_EMERGEN_THR: emergency below this remaining fraction."""
    low_bat_act: int = int(_DEFAULTS["COM_LOW_BAT_ACT"])
    """COM_LOW_BAT_ACT: 0 warning, 1 return (legacy), 2 land, 3 return then land at emergency."""
    avrg_current_a: float = _DEFAULTS["BAT_AVRG_CURRENT"]
    """BAT_AVRG_CURRENT: the average current's starting value, A."""
    capacity_mah: float = _DEFAULTS["BAT1_CAPACITY"]
    """BAT1_CAPACITY, mAh; <= 0: the pack's own (consumed / (1 - remaining))."""
    hysteresis: float = 0.01
    """On the ground, a level is left only this far (fraction) above its threshold (not PX4)."""
    current_tau_s: float = CURRENT_AVERAGE_TAU_S
    """Time constant of the average current, s (PX4's battery library constant)."""

    def __post_init__(self) -> None:
        for name in ("low_thr", "crit_thr", "emergen_thr", "hysteresis"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 <= v <= 1.0):
                raise ValueError(f"BatteryFailsafeParams.{name} must be a fraction in [0, 1], got {v!r}")
        if self.low_bat_act not in (0, 1, 2, 3):
            raise ValueError(f"BatteryFailsafeParams.low_bat_act must be 0, 1, 2 or 3, got {self.low_bat_act!r}")
        for name in ("avrg_current_a", "capacity_mah"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"BatteryFailsafeParams.{name} must be finite, got {getattr(self, name)!r}")
        if not (math.isfinite(self.current_tau_s) and self.current_tau_s > 0.0):
            raise ValueError(f"BatteryFailsafeParams.current_tau_s must be > 0, got {self.current_tau_s!r}")

    @classmethod
    def from_store(cls, values: Mapping[str, float]) -> BatteryFailsafeParams:
        """From parameter values by PX4 name (missing names keep PX4's default); e.g. ``ParamStore``'s."""

        def g(name: str) -> float:
            v = values.get(name)
            return float(_DEFAULTS[name] if v is None else v)

        return cls(
            low_thr=g("BAT_LOW_THR"), crit_thr=g("BAT_CRIT_THR"), emergen_thr=g("BAT_EMERGEN_THR"),
            low_bat_act=int(g("COM_LOW_BAT_ACT")), avrg_current_a=g("BAT_AVRG_CURRENT"),
            capacity_mah=g("BAT1_CAPACITY"),
        )  # fmt: skip


@dataclass(frozen=True)
class BatteryFailsafeState:
    """What the failsafe remembers between readings."""

    level: BatteryLevel = BatteryLevel.OK
    """The level in force (announced)."""
    level_at_arming: BatteryLevel = BatteryLevel.OK
    """The level when the vehicle was last armed: it and lower only warn in that flight."""
    was_armed: bool = False
    """Armed at the previous reading."""
    avg_current_a: float = math.nan
    """Average current, A (NaN until the first reading starts it at BAT_AVRG_CURRENT)."""
    last_t: float = math.nan
    """Flight-clock time of the previous reading, s (NaN before the first)."""
    remaining: float = 1.0
    """Remaining fraction of the previous reading."""


@dataclass(frozen=True)
class Decision:
    """What the commander does with one reading."""

    level: BatteryLevel
    """Level in force after this reading (BATTERY_STATUS.charge_state: ``level.charge_state``)."""
    action: BatteryAction
    """The action to take now: not NONE only at the reading where the level rose, armed."""
    announce: str | None
    """STATUSTEXT to send now (once per level change), at ``severity``; None: nothing to say."""
    severity: int
    """MAV_SEVERITY of ``announce``."""
    time_remaining_s: float | None
    """Remaining flight time at the average current, s (BATTERY_STATUS.time_remaining); None: unknown."""
    arming_refusal: str | None
    """Why arming is refused (critical or worse), or None."""

    def arming_refused_reason(self) -> str | None:
        """The arming refusal ("Arming denied: " + this), or None when the battery allows arming."""
        return self.arming_refusal


def level_of(remaining: float, params: BatteryFailsafeParams, margin: float = 0.0) -> BatteryLevel:
    """The level of a remaining fraction (thresholds raised by ``margin``), worst first as battery.cpp."""
    if remaining < params.emergen_thr + margin:
        return BatteryLevel.EMERGENCY
    if remaining < params.crit_thr + margin:
        return BatteryLevel.CRITICAL
    if remaining < params.low_thr + margin:
        return BatteryLevel.LOW
    return BatteryLevel.OK


def level_action(level: BatteryLevel, low_bat_act: int) -> BatteryAction:
    """The action a level demands under COM_LOW_BAT_ACT (failsafe.cpp fromBatteryWarningActParam)."""
    if level is BatteryLevel.OK:
        return BatteryAction.NONE
    if level is BatteryLevel.LOW or low_bat_act == 0:
        return BatteryAction.WARN
    if low_bat_act == 1:
        return BatteryAction.RETURN
    if level is BatteryLevel.CRITICAL:
        return BatteryAction.RETURN if low_bat_act == 3 else BatteryAction.LAND
    return BatteryAction.LAND_NOW


def _percent(remaining: float) -> int:
    # Rounded down, so that "15%" never shows at a level entered below 15 %.
    return max(0, math.floor(remaining * 100.0 + 1e-9))


_ACTION_TEXT = {
    BatteryAction.RETURN: "returning",
    BatteryAction.LAND: "landing",
    BatteryAction.LAND_NOW: "landing now",
    BatteryAction.WARN: "land now!",
}


def _announcement(level: BatteryLevel, action: BatteryAction, remaining: float, armed: bool) -> str:
    pct = _percent(remaining)
    if level is BatteryLevel.OK:
        return f"Battery ok: {pct}% left"
    if level is BatteryLevel.LOW:
        return f"Low battery: {pct}% left, return advised" if armed else f"Low battery: {pct}% left"
    name = "Critical" if level is BatteryLevel.CRITICAL else "Emergency"
    if not armed:
        return f"{name} battery: {pct}% left, arming refused"
    return f"{name} battery: {pct}% left, {_ACTION_TEXT[action]}"


def remaining_time_s(
    avg_current_a: float, reading: BatteryReadingLike, params: BatteryFailsafeParams
) -> float | None:
    """Remaining charge over the average current, s; None when the capacity is unknown."""
    remaining = float(reading.remaining)
    if params.capacity_mah > 0.0:
        capacity = params.capacity_mah
    else:
        used = 1.0 - remaining
        consumed = float(reading.consumed_mah)
        if not (math.isfinite(used) and math.isfinite(consumed)) or used < 1e-3 or consumed <= 0.0:
            return None  # nothing drawn yet, or an unlimited pack: no capacity to speak of
        capacity = consumed / used
    return max(remaining, 0.0) * capacity / max(avg_current_a * 1e3, 1e-6) * 3600.0


def evaluate(
    state: BatteryFailsafeState,
    reading: BatteryReadingLike,
    params: BatteryFailsafeParams,
    armed: bool,
    t: float,
) -> tuple[BatteryFailsafeState, Decision]:
    """One reading at flight-clock time ``t`` (s): the new state and what to do."""
    remaining = float(reading.remaining)
    valid = math.isfinite(remaining)
    level = state.level
    if valid:
        raw = level_of(remaining, params)
        if raw > level:
            level = raw  # worse: at once
        elif not armed:
            # Better, on the ground only, and only clear of the threshold by the hysteresis.
            level = min(level, level_of(remaining, params, params.hysteresis))
    else:
        remaining = state.remaining

    level_at_arming = level if (armed and not state.was_armed) else state.level_at_arming
    action = BatteryAction.NONE
    if armed and level > state.level:
        # PX4: a level the vehicle was armed at (or below) only warns in that flight.
        act = params.low_bat_act if level > level_at_arming else 0
        action = level_action(level, act)
    announce = _announcement(level, action, remaining, armed) if level != state.level else None

    # Average current (battery.cpp): started at BAT_AVRG_CURRENT, fed only while armed.
    avg = state.avg_current_a
    if not (math.isfinite(avg) and avg > 1e-7):
        avg = params.avrg_current_a
    dt = t - state.last_t if math.isfinite(state.last_t) else 0.0
    current = float(reading.current_a)
    if armed and dt > 0.0 and math.isfinite(current):
        avg += dt / (params.current_tau_s + dt) * (max(current, 0.0) - avg)
    time_left = remaining_time_s(avg, reading, params) if valid else None

    refusal = None
    if level >= BatteryLevel.CRITICAL:
        thr = params.emergen_thr if level is BatteryLevel.EMERGENCY else params.crit_thr
        refusal = f"battery {level.name.lower()}: {_percent(remaining)}% left (below {thr * 100:g}%)"

    new = replace(
        state, level=level, level_at_arming=level_at_arming, was_armed=armed, avg_current_a=avg,
        last_t=t if math.isfinite(t) else state.last_t, remaining=remaining,
    )  # fmt: skip
    return new, Decision(level, action, announce, level.severity, time_left, refusal)
