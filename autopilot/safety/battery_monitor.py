"""The battery monitor: the simulator's power-module reports in, the failsafe's decisions out.

The simulator sends a BATTERY_STATUS at 10 Hz (``quadcore.wire.simlink``; the BATT vector of
``quadcore.wire.sim_layout``). Each one becomes a ``BatteryReading`` and goes through the pure
failsafe (``autopilot.safety.battery_failsafe.evaluate``); the monitor keeps the failsafe's state
between reports and the latest reading and decision, which telemetry (BATTERY_STATUS, SYS_STATUS)
and the pre-arm check read. What to do with a decision (STATUSTEXT, Return, Land) is the
application's: it owns the flight controller.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from autopilot.safety.battery_failsafe import (
    BATTERY_PARAMS,
    BatteryFailsafeParams,
    BatteryFailsafeState,
    BatteryLevel,
    Decision,
    evaluate,
)
from quadcore.wire import sim_layout as L

BATTERY_PARAM_NAMES: frozenset[str] = frozenset(d.name for d in BATTERY_PARAMS)
"""The parameters whose change rebuilds the failsafe's settings."""


class BatteryReading(NamedTuple):
    """One power-module report, as received (the fields ``battery_failsafe.BatteryReadingLike`` names and more)."""

    voltage_v: float
    """Terminal voltage of the pack under load, V."""
    current_a: float
    """Current drawn, A (NaN: not measured)."""
    consumed_mah: float
    """Charge drawn since full, mAh."""
    remaining: float
    """Remaining fraction of the capacity, 0..1."""
    temperature_c: float
    """Pack temperature, degC (NaN: not measured)."""
    cells: int
    """Cells in series (the per-cell voltages of BATTERY_STATUS)."""
    energy_j: float
    """Energy delivered since full, J."""
    t: float
    """Simulated time of the report, s."""

    @classmethod
    def from_vector(cls, v: np.ndarray, t: float) -> BatteryReading:
        """From a BATT vector (``SimFrame.battery``) received at simulated time ``t`` (s)."""
        return cls(float(v[L.BATT_VOLTAGE]), float(v[L.BATT_CURRENT]), float(v[L.BATT_CONSUMED]),
                   float(v[L.BATT_REMAINING]), float(v[L.BATT_TEMP]), max(int(v[L.BATT_CELLS]), 1),
                   float(v[L.BATT_ENERGY]), float(t))  # fmt: skip


class BatteryMonitor:
    """The failsafe's state between the simulator's battery reports, and the latest of both."""

    def __init__(self, params: BatteryFailsafeParams | None = None) -> None:
        self.params = params or BatteryFailsafeParams()
        self.state = BatteryFailsafeState()
        self.reading: BatteryReading | None = None
        """The latest report (None before the first)."""
        self.decision: Decision | None = None
        """The failsafe's answer to it."""

    def set_params(self, params: BatteryFailsafeParams) -> None:
        """New BAT_* / COM_LOW_BAT_ACT settings: used from the next report."""
        self.params = params

    def update(self, battery: np.ndarray, armed: bool, t: float) -> Decision:
        """One report (a BATT vector) at simulated time ``t`` (s) with the vehicle ``armed`` or not."""
        reading = BatteryReading.from_vector(battery, t)
        self.state, decision = evaluate(self.state, reading, self.params, armed, t)
        self.reading, self.decision = reading, decision
        return decision

    @property
    def level(self) -> BatteryLevel:
        """The warning level in force (OK before the first report)."""
        return BatteryLevel.OK if self.decision is None else self.decision.level

    def arming_refusal(self) -> str:
        """Why the battery forbids arming ('' when it does not): the pre-arm hook's convention."""
        d = self.decision
        return "" if d is None or d.arming_refusal is None else d.arming_refusal

    def time_remaining_s(self) -> float | None:
        """Remaining flight time at the average current, s (None: unknown)."""
        d = self.decision
        t = None if d is None else d.time_remaining_s
        return t if t is not None and math.isfinite(t) else None
