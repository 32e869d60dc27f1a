"""The simulator's parameter table: every SIM_* name a ground station or scenario can set.

It is the contract between the two processes: the simulator applies these values and the
autopilot lists them among its own parameters and relays a change over the simulator link, as
ArduPilot SITL's SIM_* parameters live on the vehicle. ArduPilot SITL's names and units where
ArduPilot has them (docs/conventions.md "Simulator parameters"), at most 16 characters.
"""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SimParamDef:
    """One simulator parameter (a SIM_* name a ground station can set)."""

    name: str
    """Parameter id, at most 16 characters (MAVLink param_id)."""
    default: float
    """Value at start-up."""
    min: float
    """Smallest accepted value."""
    max: float
    """Largest accepted value."""
    unit: str
    """Unit of the value ("" when dimensionless)."""
    description: str
    """What it does, one line."""
    integer: bool = False
    """Only whole numbers are accepted (a bit mask)."""
    trigger: bool = False
    """Setting it starts an event (a push, a twist, a gust) and the simulator puts it back to its
    default when the event is over: a parameter store should neither persist it nor re-send it on
    reconnection (that would repeat the event)."""


_P = SimParamDef
SIM_PARAMS: tuple[SimParamDef, ...] = (
    _P("SIM_WIND_SPD", 0.0, 0.0, 50.0, "m/s", "Steady wind speed"),
    _P("SIM_WIND_DIR", 0.0, -360.0, 360.0, "deg", "Direction the steady wind blows from (0 = from North, 90 = East)"),
    _P("SIM_WIND_DIR_Z", 0.0, -90.0, 90.0, "deg", "Vertical angle of the steady wind (as ArduPilot: > 0 blows up)"),
    _P("SIM_WIND_TURB", 0.0, 0.0, 20.0, "m/s", "Turbulence intensity: sigma of the horizontal Dryden components"),
    _P("SIM_GUST_SPD", 0.0, 0.0, 50.0, "m/s", "Peak speed of the 1-cosine discrete gust"),
    _P("SIM_GUST_DIR", 0.0, -360.0, 360.0, "deg", "Direction the gust blows from (0 = from North)"),
    _P("SIM_GUST_DUR", 1.0, 0.01, 60.0, "s", "Duration of the gust (peak at half of it)"),
    _P("SIM_GUST_START", 0.0, -1.0, 1.0e7, "s",
       "Sim time (> 0) at which a gust starts; -1 = now; 0 = none (reset to 0 when it ends)", trigger=True),
    _P("SIM_SHOVE_X", 0.0, -100.0, 100.0, "m/s/s", "Push acceleration, North"),
    _P("SIM_SHOVE_Y", 0.0, -100.0, 100.0, "m/s/s", "Push acceleration, East"),
    _P("SIM_SHOVE_Z", 0.0, -100.0, 100.0, "m/s/s", "Push acceleration, Down"),
    _P("SIM_SHOVE_TIME", 0.0, 0.0, 60000.0, "ms",
       "Setting it pushes for this long, starting now (reset to 0 when done)", trigger=True),
    _P("SIM_TWIST_X", 0.0, -500.0, 500.0, "rad/s/s", "Twist angular acceleration about body forward"),
    _P("SIM_TWIST_Y", 0.0, -500.0, 500.0, "rad/s/s", "Twist angular acceleration about body right"),
    _P("SIM_TWIST_Z", 0.0, -500.0, 500.0, "rad/s/s", "Twist angular acceleration about body down"),
    _P("SIM_TWIST_TIME", 0.0, 0.0, 60000.0, "ms",
       "Setting it twists for this long, starting now (reset to 0 when done)", trigger=True),
    _P("SIM_FORCE_RND", 0.0, 0.0, 20.0, "N", "Sigma of a random horizontal force on each axis (paper Fig. 14)"),
    _P("SIM_FORCE_TC", 1.0, 0.01, 600.0, "s", "The random force is resampled every SIM_FORCE_TC seconds"),
    _P("SIM_ENGINE_FAIL", 0.0, 0.0, 15.0, "", "Bit mask of the rotors SIM_ENGINE_MUL applies to (bit 0 = rotor 1)",
       integer=True),
    _P("SIM_ENGINE_MUL", 1.0, 0.0, 1.0, "", "Thrust multiplier of the rotors in SIM_ENGINE_FAIL (0 = dead)"),
    _P("SIM_PAYLOAD_KG", 0.0, 0.0, 5.0, "kg", "Extra mass at the centre of mass (inertia unchanged)"),
    _P("SIM_THRUST_SCALE", 1.0, 0.1, 3.0, "", "Multiplies the plant's lift constant k"),
    _P("SIM_DRAG_SCALE", 1.0, 0.0, 10.0, "", "Multiplies the plant's drag coefficients A_x, A_y, A_z"),
    _P("SIM_YAWDRAG_SCL", 1.0, 0.1, 10.0, "", "Multiplies the plant's rotor drag constant b"),
    _P("SIM_INERTIA_SCL", 1.0, 0.1, 10.0, "", "Multiplies the plant's body inertia Ixx, Iyy, Izz"),
    # Sensors (sitl.sensors; defaults and their sources: docs/sensors.md). ArduPilot's names and
    # units where it has them; the others are marked "(not in ArduPilot)".
    _P("SIM_ACC1_RND", 0.1, 0.0, 10.0, "m/s/s", "Accelerometer white noise, 1 sigma of each sample"),
    _P("SIM_GYR1_RND", 0.8, 0.0, 100.0, "deg/s", "Gyroscope white noise, 1 sigma of each sample"),
    _P("SIM_ACC1_BIAS_X", 0.0, -10.0, 10.0, "m/s/s", "Accelerometer constant bias, body forward"),
    _P("SIM_ACC1_BIAS_Y", 0.0, -10.0, 10.0, "m/s/s", "Accelerometer constant bias, body right"),
    _P("SIM_ACC1_BIAS_Z", 0.0, -10.0, 10.0, "m/s/s", "Accelerometer constant bias, body down"),
    _P("SIM_GYR1_BIAS_X", 0.0, -1.0, 1.0, "rad/s", "Gyroscope constant bias about body forward"),
    _P("SIM_GYR1_BIAS_Y", 0.0, -1.0, 1.0, "rad/s", "Gyroscope constant bias about body right"),
    _P("SIM_GYR1_BIAS_Z", 0.0, -1.0, 1.0, "rad/s", "Gyroscope constant bias about body down"),
    _P("SIM_ACC1_BON", 0.02, 0.0, 2.0, "m/s/s",
       "Accelerometer turn-on bias, 1 sigma per axis, drawn once at start (not in ArduPilot)"),
    _P("SIM_GYR1_BON", 0.0087, 0.0, 0.5, "rad/s",
       "Gyroscope turn-on bias, 1 sigma per axis, drawn once at start (not in ArduPilot)"),
    _P("SIM_ACC1_RW", 0.006, 0.0, 1.0, "m/s/s/sqrt(s)",
       "Accelerometer bias random walk: bias sigma grows as RW sqrt(t) (not in ArduPilot)"),
    _P("SIM_GYR1_RW", 3.9e-5, 0.0, 0.1, "rad/s/sqrt(s)",
       "Gyroscope bias random walk: bias sigma grows as RW sqrt(t) (not in ArduPilot)"),
    _P("SIM_MAG_RND", 6.3, 0.0, 1000.0, "mGauss", "Magnetometer white noise, 1 sigma of each sample"),
    _P("SIM_BARO_RND", 0.09, 0.0, 100.0, "m", "Barometer noise, 1 sigma in height of each sample"),
    _P("SIM_BARO_DRIFT", 0.0, -10.0, 10.0, "m/s", "Barometer altitude drifts at this rate"),
    _P("SIM_BARO_RW", 0.005, 0.0, 10.0, "m/sqrt(s)",
       "Barometer altitude random walk: drift sigma grows as RW sqrt(t) (not in ArduPilot)"),
    _P("SIM_GPS1_ENABLE", 1.0, 0.0, 1.0, "", "GPS receiver: 1 = fix, 0 = no fix (messages go on, no position)",
       integer=True),
    _P("SIM_GPS1_HZ", 5.0, 1.0, 50.0, "Hz", "GPS update rate", integer=True),
    _P("SIM_GPS1_LAG_MS", 120.0, 0.0, 1000.0, "ms", "GPS latency (rounded to whole control periods)", integer=True),
    _P("SIM_GPS1_NUMSATS", 10.0, 0.0, 40.0, "", "Satellites in view (below 4: no fix)", integer=True),
    _P("SIM_GPS1_HNSE", 0.15, 0.0, 100.0, "m",
       "GPS horizontal position error: 1 sigma per axis of the Gauss-Markov walk"),
    _P("SIM_GPS1_NOISE", 0.3, 0.0, 100.0, "m", "GPS vertical position error: 1 sigma of the Gauss-Markov walk"),
    _P("SIM_GPS1_TC", 60.0, 0.1, 3600.0, "s",
       "Correlation time of the GPS position error walk (not in ArduPilot)"),
    _P("SIM_GPS1_HWN", 0.05, 0.0, 100.0, "m",
       "GPS horizontal white position noise, 1 sigma per axis and fix (not in ArduPilot)"),
    _P("SIM_GPS1_VWN", 0.1, 0.0, 100.0, "m", "GPS vertical white position noise, 1 sigma per fix (not in ArduPilot)"),
    _P("SIM_GPS1_VERR_X", 0.05, 0.0, 10.0, "m/s", "GPS velocity noise north, 1 sigma per fix"),
    _P("SIM_GPS1_VERR_Y", 0.05, 0.0, 10.0, "m/s", "GPS velocity noise east, 1 sigma per fix"),
    _P("SIM_GPS1_VERR_Z", 0.1, 0.0, 10.0, "m/s", "GPS velocity noise down, 1 sigma per fix"),
    _P("SIM_GPS1_GLTCH_X", 0.0, -1.0, 1.0, "deg", "GPS glitch: offset added to the reported latitude"),
    _P("SIM_GPS1_GLTCH_Y", 0.0, -1.0, 1.0, "deg", "GPS glitch: offset added to the reported longitude"),
    _P("SIM_GPS1_GLTCH_Z", 0.0, -1000.0, 1000.0, "m", "GPS glitch: offset added to the reported altitude (up)"),
    # Battery (sitl.battery): ArduPilot's SIM_BATT_VOLTAGE and SIM_BATT_CAP_AH (0 = unlimited);
    # the others are not in ArduPilot. Defaults: a 3S 3 Ah pack, about 12.7 min of hover.
    _P("SIM_BATT_VOLTAGE", 12.6, 1.0, 100.0, "V", "Battery open-circuit voltage when full"),
    _P("SIM_BATT_CAP_AH", 3.0, 0.0, 1000.0, "Ah",
       "Battery capacity; 0 = unlimited (constant voltage, no drain)"),
    _P("SIM_BATT_CELLS", 3.0, 1.0, 14.0, "", "Battery cells in series (per-cell voltages) (not in ArduPilot)",
       integer=True),
    _P("SIM_BATT_RES_OHM", 0.04, 0.0, 1.0, "Ohm", "Battery internal resistance, whole pack (not in ArduPilot)"),
    _P("SIM_BATT_EFF", 0.75, 0.1, 1.0, "",
       "Motor and ESC efficiency: rotor shaft power b w^3 over electrical power (not in ArduPilot)"),
    _P("SIM_BATT_AVION_A", 0.5, 0.0, 20.0, "A", "Battery current of the avionics (not in ArduPilot)"),
    _P("SIM_HOLD_T", 0.0, 0.0, 1.0e7, "s",
       "Sim time at which the simulation holds still until this is set to 0 (0 = never): arm at a known instant"),
    _P("SIM_SPEEDUP", 1.0, 0.0, 1000.0, "", "Simulation speed-up over the wall clock (0 = as fast as possible)"),
)
"""The simulator parameters, in the order PARAM_REQUEST_LIST reports them."""
del _P

SIM_PARAM_BY_NAME: dict[str, SimParamDef] = {d.name: d for d in SIM_PARAMS}


def validate_sim_param(name: str, value: float) -> float:
    """The value as a float if ``name`` is a SIM_* parameter and ``value`` is acceptable, else ValueError."""
    d = SIM_PARAM_BY_NAME.get(name)
    if d is None:
        close = difflib.get_close_matches(str(name), SIM_PARAM_BY_NAME, n=1)
        hint = f"did you mean {close[0]}?" if close else f"known: {', '.join(SIM_PARAM_BY_NAME)}"
        raise ValueError(f"unknown simulator parameter {name!r} ({hint})")
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {v!r}")
    if not d.min <= v <= d.max:
        unit = f" {d.unit}" if d.unit else ""
        raise ValueError(f"{name} = {v:g} is out of range [{d.min:g}, {d.max:g}]{unit}")
    if d.integer and v != math.floor(v):
        raise ValueError(f"{name} must be a whole number, got {v:g}")
    if name == "SIM_GUST_START" and -1.0 < v < 0.0:
        raise ValueError(f"SIM_GUST_START = {v:g}: use -1 (now), 0 (none) or a sim time in seconds")
    return v
