"""MAV_CMD_INJECT_FAILURE with PX4's semantics: checked here, carried out by the simulator.

PX4 refuses the command (DENIED) while SYS_FAILURE_EN = 0, so a test cannot break a vehicle by
accident; MAVSDK's Failure plugin reads the same parameter. Units: the sensors gyro, accel, mag,
baro and GPS, and the motors; types OK (clear the failure), OFF, STUCK, GARBAGE, WRONG and
INTERMITTENT. Anything else is UNSUPPORTED, as PX4 answers a failure its simulator cannot make.
The simulator applies an accepted failure to what it sends (sensors) or to the plant (motors):
the autopilot learns of it only through its sensors, as a real vehicle would.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as M

from autopilot.param_def import INT32, ParamDef

FAILURE_PARAMS = (
    ParamDef("SYS_FAILURE_EN", 0, INT32, 0, 1, "", "Allow MAV_CMD_INJECT_FAILURE (1); refused while 0", "SYS"),
)
"""The failure-injection parameter (PX4's name, default and meaning)."""

SENSOR_UNITS = {
    M.FAILURE_UNIT_SENSOR_GYRO: "gyro",
    M.FAILURE_UNIT_SENSOR_ACCEL: "accel",
    M.FAILURE_UNIT_SENSOR_MAG: "mag",
    M.FAILURE_UNIT_SENSOR_BARO: "baro",
    M.FAILURE_UNIT_SENSOR_GPS: "gps",
}
UNITS = {**SENSOR_UNITS, M.FAILURE_UNIT_SYSTEM_MOTOR: "motor"}
"""FAILURE_UNIT -> the name of PX4's ``failure`` command."""
TYPES = {
    M.FAILURE_TYPE_OK: "ok",
    M.FAILURE_TYPE_OFF: "off",
    M.FAILURE_TYPE_STUCK: "stuck",
    M.FAILURE_TYPE_GARBAGE: "garbage",
    M.FAILURE_TYPE_WRONG: "wrong",
    M.FAILURE_TYPE_INTERMITTENT: "intermittent",
}
"""FAILURE_TYPE -> its name."""
MOTOR_TYPES = (M.FAILURE_TYPE_OK, M.FAILURE_TYPE_OFF)
"""A motor is either working or off (a weak motor is SIM_ENGINE_MUL)."""
MOTOR_COUNT = 4


def check(unit: float, kind: float, instance: float, enabled: bool) -> tuple[int, str]:
    """(MAV_RESULT, reason) for INJECT_FAILURE(unit, kind, instance); ACCEPTED means: relay it."""
    if not enabled:
        return M.MAV_RESULT_DENIED, "Failure injection disabled: set SYS_FAILURE_EN to 1"
    if not all(math.isfinite(v) and v == int(v) for v in (unit, kind, instance)):
        return M.MAV_RESULT_DENIED, "INJECT_FAILURE: unit, type and instance must be whole numbers"
    unit, kind, instance = int(unit), int(kind), int(instance)
    if unit not in UNITS:
        return M.MAV_RESULT_UNSUPPORTED, f"INJECT_FAILURE: unit {unit} not simulated"
    if kind not in TYPES or (unit == M.FAILURE_UNIT_SYSTEM_MOTOR and kind not in MOTOR_TYPES):
        return M.MAV_RESULT_UNSUPPORTED, f"INJECT_FAILURE: type {kind} not supported for {UNITS[unit]}"
    top = MOTOR_COUNT if unit == M.FAILURE_UNIT_SYSTEM_MOTOR else 1
    if not 0 <= instance <= top:
        return M.MAV_RESULT_DENIED, f"INJECT_FAILURE: instance {instance} out of range 0..{top} (0 = all)"
    return M.MAV_RESULT_ACCEPTED, f"Failure injected: {UNITS[unit]} {TYPES[kind]}" + (
        f" (instance {instance})" if instance else ""
    )
