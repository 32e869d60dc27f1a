"""The simulated flight battery: a LiPo pack drained by the rotors' mechanical power.

The simulator owns the battery, as ArduPilot SITL's ``SIM_Battery`` does: the autopilot only sees
what a power module would measure (voltage, current, consumed charge) plus the pack's remaining
fraction and temperature, sent over the simulator link.

Model, per step of ``dt`` seconds with the rotor speeds ``w`` held over the step:

* Load. The shaft power of rotor i is its drag torque times its speed, tau_Mi w_i = b w_i^3
  (Eq. 6: tau_Mi = b w_i^2), so the propulsion draws P = b sum |w_i|^3 / eta from the pack
  (eta: motor and ESC efficiency, electrical to shaft), plus a constant avionics current I_av.
* Pack. Terminal voltage V = OCV(soc) - I R (internal resistance R, the whole pack). The
  propulsion current I_m solves I_m (OCV - I_av R - I_m R) = P, a quadratic; its smaller root is
  the physical one (the larger is the far side of the maximum-power point). When the pack cannot
  deliver P at all (P > E^2 / 4R with E = OCV - I_av R) it delivers its maximum power, at
  I_m = E / 2R: a brown-out the plant does not yet feel (the rotors keep their commanded speeds).
* Open-circuit voltage. ArduPilot SITL's LiPo discharge table (libraries/SITL/SIM_Battery.cpp,
  ``soc_table``: resting cell voltage against state of charge, 4.173 V at 100 % down to the
  collapse below 2 %), scaled so that 100 % is SIM_BATT_VOLTAGE, as ArduPilot scales it to the
  frame's maximum voltage; linear between rows.
* Charge. soc = 1 - consumed / capacity; consumed integrates the current (held over the step, so
  the charge and the energy of a step are exact for the current reported). SIM_BATT_CAP_AH = 0
  is ArduPilot's "unlimited" battery: constant voltage SIM_BATT_VOLTAGE (no sag), remaining
  always 1, consumed charge still counted.
* Temperature (not in ArduPilot's parameters): the pack's Joule heat I^2 R into a lumped thermal
  mass that loses heat to the ambient air, C dT/dt = I^2 R - G (T - T_amb), discretised exactly
  for the step's constant heat, so any dt is stable.

Defaults and why: a 3S pack at ArduPilot's default SIM_BATT_VOLTAGE of 12.6 V. Table 1's
vehicle (m = 0.468 kg, k = 2.98e-6 N s^2, b = 1.14e-7 N m s^2) hovers at w_h = 620.6 rad/s, whose
shaft power is b 4 w_h^3 = 109.0 W; at eta = 0.75 (a small brushless motor and ESC at part
throttle: 145.3 W electrical) and 0.5 A of avionics, the hover draws 12.5 A from a full pack,
14.0 A at half charge and 16.2 A at 15 % (constant power, falling voltage). A 3 Ah pack (a common
3S size) then hovers 12.75 minutes from full to empty, 11.0 minutes to PX4's low-battery
threshold (15 %) and 11.9 to its critical one (7 %): the 10-15 minutes of a small quadcopter.
The paper's rotor constants imply a poor figure of merit (with 8-10 inch rotors on its 0.225 m
arms, the ideal induced power of its 4.6 N of hover thrust is 14-17 W), hence a larger pack than
so light a vehicle would carry; the endurance, which is what flight tests feel, is the
realistic quantity. The pack warms from 25 to about 40 degC over a full hover. (Numbers:
tests/test_battery.py.)

Pure: ``step(state, w, dt, params) -> (state, reading)`` with frozen values, no I/O, no clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import cached_property
from typing import Mapping, NamedTuple

import numpy as np
from numba import njit

from quadcore.model.params import VehicleParams
from quadcore.sim_params import SIM_PARAM_BY_NAME

# ArduPilot SITL's LiPo table (libraries/SITL/SIM_Battery.cpp, soc_table): (state of charge, %;
# resting cell voltage, V), read as data and ordered by rising charge for np.interp.
_SOC_PCT = np.array([
    0.001, 0.01, 0.2, 0.4, 0.6, 0.7, 0.8, 0.9, 1.0, 1.1, 1.2, 1.3, 1.5, 2.0, 3.85, 7.69, 11.54, 15.38,
    19.23, 23.08, 26.92, 30.77, 34.62, 38.46, 42.31, 46.15, 50.0, 53.85, 57.69, 61.54, 65.38, 69.23,
    73.08, 76.92, 80.77, 84.62, 88.46, 92.31, 96.15, 100.0,
])  # fmt: skip
_CELL_V = np.array([
    0.001, 0.01, 0.3, 0.6, 1.0, 1.3, 1.6, 1.9, 2.1, 2.3, 2.5, 2.7, 2.8, 2.977, 3.091, 3.165, 3.218, 3.296,
    3.379, 3.462, 3.503, 3.543, 3.588, 3.636, 3.679, 3.715, 3.742, 3.783, 3.801, 3.833, 3.854, 3.887,
    3.908, 3.943, 3.987, 4.039, 4.071, 4.085, 4.112, 4.173,
])  # fmt: skip
OCV_SOC: np.ndarray = _SOC_PCT / 100.0
"""State of charge of the table rows (fraction, rising)."""
OCV_CELL_V: np.ndarray = _CELL_V
"""Resting cell voltage of the table rows, V."""
CELL_FULL_V: float = float(_CELL_V[-1])
"""The table's cell voltage at 100 %, V (SIM_BATT_VOLTAGE corresponds to it)."""


@dataclass(frozen=True)
class BatteryParams:
    """The pack and its load (the SIM_BATT_* parameters, plus the rotor constant and thermal constants)."""

    full_voltage: float = 12.6
    """Open-circuit voltage of the full pack, V (SIM_BATT_VOLTAGE; ArduPilot's default, 3S)."""
    capacity_ah: float = 3.0
    """Capacity, Ah (SIM_BATT_CAP_AH); 0 = unlimited (ArduPilot: constant voltage, no drain)."""
    cells: int = 3
    """Cells in series (SIM_BATT_CELLS): the per-cell voltages of BATTERY_STATUS."""
    resistance_ohm: float = 0.04
    """Internal resistance of the whole pack, ohm (SIM_BATT_RES_OHM; ~13 mOhm a cell and wiring)."""
    efficiency: float = 0.75
    """Motor and ESC efficiency, shaft power over electrical power (SIM_BATT_EFF)."""
    avionics_a: float = 0.5
    """Constant current of the flight controller, receiver and sensors, A (SIM_BATT_AVION_A)."""
    rotor_drag_b: float = VehicleParams().b
    """Rotor drag constant b of the plant, N m s^2 (Eq. 6: tau_Mi = b w_i^2); VehicleParams.b."""
    ambient_c: float = 25.0
    """Air temperature the pack starts at and cools towards, degC."""
    heat_capacity_j_k: float = 200.0
    """Thermal mass of the pack, J/K (about 0.2 kg of cells at 1 kJ/(kg K))."""
    cooling_w_k: float = 0.5
    """Heat the pack loses to the air per kelvin above ambient, W/K (time constant C/G = 400 s)."""

    def __post_init__(self) -> None:
        for name, value in self.__dict__.items():
            if not (isinstance(value, (int, float)) and math.isfinite(value)):
                raise ValueError(f"BatteryParams.{name} must be a finite number, got {value!r}")
        if self.full_voltage <= 0.0:
            raise ValueError(f"BatteryParams.full_voltage must be > 0, got {self.full_voltage!r}")
        if int(self.cells) != self.cells or self.cells < 1:
            raise ValueError(f"BatteryParams.cells must be a whole number >= 1, got {self.cells!r}")
        if not 0.0 < self.efficiency <= 1.0:
            raise ValueError(f"BatteryParams.efficiency must be in (0, 1], got {self.efficiency!r}")
        for name in ("capacity_ah", "resistance_ohm", "avionics_a", "rotor_drag_b"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"BatteryParams.{name} must be >= 0, got {getattr(self, name)!r}")
        for name in ("heat_capacity_j_k", "cooling_w_k"):
            if getattr(self, name) <= 0.0:
                raise ValueError(f"BatteryParams.{name} must be > 0, got {getattr(self, name)!r}")

    @cached_property
    def kernel_args(self) -> tuple[float, ...]:
        """The fields ``_step`` reads, as floats in its order (computed once: a step is then one call)."""
        return (float(self.full_voltage), float(self.capacity_ah), float(self.resistance_ohm), float(self.efficiency),
                float(self.avionics_a), float(self.rotor_drag_b), float(self.ambient_c),
                float(self.heat_capacity_j_k), float(self.cooling_w_k))  # fmt: skip

    @classmethod
    def from_sim_params(cls, values: Mapping[str, float], vehicle: VehicleParams) -> BatteryParams:
        """From SIM_BATT_* values by name (missing names take their SIM_PARAMS default) and the
        plant's vehicle (its b, after SIM_YAWDRAG_SCL)."""

        def g(name: str) -> float:
            v = values.get(name)
            return float(SIM_PARAM_BY_NAME[name].default if v is None else v)

        return cls(
            full_voltage=g("SIM_BATT_VOLTAGE"), capacity_ah=g("SIM_BATT_CAP_AH"), cells=int(g("SIM_BATT_CELLS")),
            resistance_ohm=g("SIM_BATT_RES_OHM"), efficiency=g("SIM_BATT_EFF"), avionics_a=g("SIM_BATT_AVION_A"),
            rotor_drag_b=vehicle.b,
        )  # fmt: skip


@dataclass(frozen=True)
class BatteryState:
    """The pack between steps."""

    consumed_ah: float = 0.0
    """Charge drawn since the pack was full, Ah."""
    soc: float = 1.0
    """State of charge after the last step, fraction (1 - consumed / capacity; 1 when unlimited)."""
    energy_j: float = 0.0
    """Energy delivered at the terminals since full, J (the integral of V I; BATTERY_STATUS.energy_consumed)."""
    temperature_c: float = BatteryParams().ambient_c
    """Pack temperature, degC."""

    @classmethod
    def full(cls, params: BatteryParams) -> BatteryState:
        """A full pack at the ambient temperature."""
        return cls(temperature_c=params.ambient_c)

    @classmethod
    def at_remaining(cls, remaining: float, params: BatteryParams) -> BatteryState:
        """A pack with ``remaining`` (fraction) of its capacity left, at the ambient temperature
        (for tests and scenarios that start a flight on a partly used pack)."""
        r = min(max(float(remaining), 0.0), 1.0)
        return cls(consumed_ah=(1.0 - r) * params.capacity_ah, soc=r if params.capacity_ah > 0.0 else 1.0,
                   temperature_c=params.ambient_c)  # fmt: skip


class BatteryReading(NamedTuple):
    """What the power module and the pack report after a step (sent over the simulator link)."""

    voltage_v: float
    """Terminal voltage under the step's load, V."""
    current_a: float
    """Current drawn over the step, A (>= 0: the pack only discharges)."""
    consumed_mah: float
    """Charge drawn since full, mAh."""
    remaining: float
    """Remaining fraction of the capacity, 0..1 (1 when the capacity is unlimited)."""
    temperature_c: float
    """Pack temperature, degC."""


# The model's arithmetic is compiled (``_step``, ~1 us a call instead of ~20 us of Python for
# np.interp, np.sum and the dataclass copies); the public functions below are its thin Python faces,
# so that there is one implementation. Python's float semantics are kept: min(a, b) / max(a, b) are
# written as the comparisons Python makes (for NaN and -0.0), sums in the order np.sum takes four
# numbers, and the table lookup is np.interp's own arithmetic (``_table_cell_voltage``).


@njit(cache=True, error_model="numpy")
def _table_cell_voltage(soc):
    """np.interp(soc, OCV_SOC, OCV_CELL_V) with numpy's arithmetic (numpy/_core/src/multiarray/compiled_base.c:
    the row j with x_j <= soc < x_j+1, slope * (soc - x_j) + y_j, the other end's form if that is NaN)."""
    xp, fp = OCV_SOC, OCV_CELL_V
    last = xp.shape[0] - 1
    if soc != soc:
        return soc
    if soc < xp[0]:
        return fp[0]
    if soc > xp[last]:
        return fp[last]
    j = 0
    while j < last and xp[j + 1] <= soc:
        j += 1
    if j == last or xp[j] == soc:
        return fp[j]
    slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
    v = slope * (soc - xp[j]) + fp[j]
    if v != v:
        v = slope * (soc - xp[j + 1]) + fp[j + 1]
        if v != v and fp[j] == fp[j + 1]:
            v = fp[j]
    return v


@njit(cache=True, error_model="numpy")
def clamp01(v):
    """min(max(v, 0.0), 1.0), with Python's comparisons (NaN and -0.0 come through as there)."""
    if 0.0 > v:
        v = 0.0
    if 1.0 < v:
        v = 1.0
    return v


@njit(cache=True, error_model="numpy")
def _ocv(soc, full_voltage):
    """``open_circuit_voltage``: soc clamped to [0, 1]."""
    return full_voltage * _table_cell_voltage(clamp01(soc)) / CELL_FULL_V


@njit(cache=True, error_model="numpy")
def _shaft_power(w0, w1, w2, w3, b):
    """``shaft_power``: b sum |w_i|^3, summed left to right as np.sum sums four numbers."""
    a0, a1, a2, a3 = abs(w0), abs(w1), abs(w2), abs(w3)
    return b * (((a0 * a0 * a0 + a1 * a1 * a1) + a2 * a2 * a2) + a3 * a3 * a3)


@njit(cache=True, error_model="numpy")
def _load_current(ocv, power_w, r, avionics_a):
    """``load_current`` of a pack with internal resistance r (ohm) and avionics current (A)."""
    # A collapsed pack (the table's last 2 %) cannot push even the avionics current through r:
    # it gives at most ocv / 2r, which keeps the terminal voltage >= ocv / 2 >= 0.
    i_av = avionics_a
    if r > 0.0:
        cap = ocv / (2.0 * r)
        if cap < i_av:  # min(avionics_a, cap)
            i_av = cap
    e = ocv - i_av * r  # the open-circuit voltage the propulsion sees
    if e <= 0.0 or power_w <= 0.0:
        i_m = 0.0
    elif r == 0.0:
        i_m = power_w / e
    else:
        disc = e * e - 4.0 * r * power_w
        # The small root of r i^2 - e i + P = 0, in the form that does not cancel as r -> 0;
        # beyond the maximum-power point the pack gives what it can, at i = e / 2r.
        i_m = 2.0 * power_w / (e + math.sqrt(disc)) if disc >= 0.0 else e / (2.0 * r)
    i = i_m + i_av
    return ocv - i * r, i


@njit(cache=True, error_model="numpy")
def _step(consumed_ah, energy_j, temperature_c, w0, w1, w2, w3, dt, full_voltage, capacity_ah, resistance_ohm,
          efficiency, avionics_a, rotor_drag_b, ambient_c, heat_capacity_j_k, cooling_w_k):  # fmt: skip
    """``step`` on the state's and the parameters' fields: (consumed Ah, soc, energy J, temperature degC,
    voltage V, current A) after it."""
    power = _shaft_power(w0, w1, w2, w3, rotor_drag_b) / efficiency
    unlimited = capacity_ah <= 0.0
    if unlimited:
        # ArduPilot SITL with SIM_BATT_CAP_AH = 0: the voltage stays at SIM_BATT_VOLTAGE.
        volts = full_voltage
        amps = power / volts + avionics_a
    else:
        soc0 = 1.0 - consumed_ah / capacity_ah
        volts, amps = _load_current(_ocv(soc0, full_voltage), power, resistance_ohm, avionics_a)
    consumed = consumed_ah + amps * dt / 3600.0
    if unlimited:
        soc = 1.0
    else:
        soc = clamp01(1.0 - consumed / capacity_ah)
    # Lumped thermal mass, exact for the step's constant Joule heat: T relaxes towards
    # T_amb + heat / G with the time constant C / G.
    heat = amps * amps * (0.0 if unlimited else resistance_ohm)
    t_eq = ambient_c + heat / cooling_w_k
    decay = math.exp(-dt * cooling_w_k / heat_capacity_j_k)
    temp = t_eq + (temperature_c - t_eq) * decay
    return consumed, soc, energy_j + volts * amps * dt, temp, volts, amps


def open_circuit_voltage(soc: float, params: BatteryParams) -> float:
    """Resting pack voltage at a state of charge (fraction), V: the LiPo table scaled to full_voltage."""
    return _ocv(float(soc), params.full_voltage)


def shaft_power(w: np.ndarray | tuple[float, ...], params: BatteryParams) -> float:
    """Mechanical power of the 4 rotors at w (rad/s), W: sum of tau_Mi w_i = b w_i^3 (Eq. 6)."""
    w0, w1, w2, w3 = (float(x) for x in w)
    return _shaft_power(w0, w1, w2, w3, params.rotor_drag_b)


def load_current(ocv: float, power_w: float, params: BatteryParams) -> tuple[float, float]:
    """(terminal voltage V, total current A) of a pack at ``ocv`` feeding ``power_w`` of electrical
    propulsion power plus the avionics current, through the internal resistance."""
    return _load_current(float(ocv), float(power_w), params.resistance_ohm, params.avionics_a)


def step(
    state: BatteryState, w: np.ndarray | tuple[float, ...], dt: float, params: BatteryParams
) -> tuple[BatteryState, BatteryReading]:
    """Advance the pack by ``dt`` seconds with the 4 rotors at ``w`` (rad/s) over the step."""
    if not (math.isfinite(dt) and dt >= 0.0):
        raise ValueError(f"dt must be finite and >= 0, got {dt!r}")
    w0, w1, w2, w3 = (float(x) for x in w)
    consumed, soc, energy, temp, volts, amps = _step(
        float(state.consumed_ah), float(state.energy_j), float(state.temperature_c), w0, w1, w2, w3, float(dt),
        *params.kernel_args,
    )  # fmt: skip
    # The constructor, not dataclasses.replace (which costs as much as the step): every field is new.
    new = BatteryState(consumed_ah=consumed, soc=soc, energy_j=energy, temperature_c=temp)
    return new, BatteryReading(volts, amps, consumed * 1000.0, soc, temp)


def cell_voltages(reading: BatteryReading, params: BatteryParams) -> tuple[float, ...]:
    """Per-cell voltages for BATTERY_STATUS.voltages, V: the pack voltage shared evenly (as PX4 fills them)."""
    return (reading.voltage_v / params.cells,) * int(params.cells)


def hover_current(vehicle: VehicleParams, params: BatteryParams, soc: float = 1.0) -> float:
    """Current drawn in a hover of ``vehicle`` at a state of charge, A (rotors at w_h = sqrt(m g / 4k))."""
    power = shaft_power((vehicle.hover_speed,) * 4, replace(params, rotor_drag_b=vehicle.b)) / params.efficiency
    return load_current(open_circuit_voltage(soc, params), power, params)[1]
