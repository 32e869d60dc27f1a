"""The simulated battery (sitl.battery) and the autopilot's battery failsafe (autopilot.safety.battery_failsafe)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.safety.battery_failsafe import (
    BATTERY_PARAMS,
    BatteryAction,
    BatteryFailsafeParams,
    BatteryFailsafeState,
    BatteryLevel,
    evaluate,
    level_action,
)
from quadcore.model.params import VehicleParams
from quadcore.sim_params import SIM_PARAM_BY_NAME, SIM_PARAMS
from sitl.battery import (
    OCV_CELL_V,
    OCV_SOC,
    BatteryParams,
    BatteryReading,
    BatteryState,
    cell_voltages,
    hover_current,
    load_current,
    open_circuit_voltage,
    shaft_power,
    step,
)

T1 = VehicleParams()  # Table 1: m = 0.468 kg, k = 2.98e-6 N s^2, b = 1.14e-7 N m s^2
P = BatteryParams()
W_HOVER = math.sqrt(0.468 * 9.81 / (4 * 2.98e-6))  # 620.61 rad/s, by hand


# ------------------------------------------------------------------ simulator model


def test_ocv_at_full_empty_and_table_rows():
    assert open_circuit_voltage(1.0, P) == pytest.approx(12.6, abs=1e-12)  # SIM_BATT_VOLTAGE at 100 %
    # Empty: the table's bottom row (0.001 V a cell), scaled; nothing below it.
    assert open_circuit_voltage(0.0, P) == pytest.approx(3 * 0.001 * 4.2 / 4.173, rel=1e-9)
    assert open_circuit_voltage(-0.5, P) == open_circuit_voltage(0.0, P)
    # ArduPilot's rows: 50 % rests at 3.742 V a cell, 3.85 % at 3.091 V (on a 4.173 V full cell).
    assert open_circuit_voltage(0.50, P) == pytest.approx(12.6 * 3.742 / 4.173, rel=1e-12)  # 11.299 V
    assert open_circuit_voltage(0.0385, P) == pytest.approx(12.6 * 3.091 / 4.173, rel=1e-12)  # 9.333 V
    # Scales with the full voltage (a 4S pack) and rises with the charge.
    assert open_circuit_voltage(0.5, BatteryParams(full_voltage=16.8)) == pytest.approx(16.8 * 3.742 / 4.173)
    v = [open_circuit_voltage(s, P) for s in np.linspace(0.0, 1.0, 401)]
    assert np.all(np.diff(v) > 0)
    assert np.all(np.diff(OCV_SOC) > 0) and np.all(np.diff(OCV_CELL_V) > 0)


def test_hover_current_against_hand_calculation():
    assert T1.hover_speed == pytest.approx(W_HOVER, rel=1e-12)
    p_shaft = 1.14e-7 * 4 * W_HOVER**3  # Eq. 6: tau_Mi w_i = b w_i^3
    assert p_shaft == pytest.approx(109.0, abs=0.01)
    assert shaft_power((W_HOVER,) * 4, P) == pytest.approx(p_shaft, rel=1e-12)
    p_el = p_shaft / 0.75  # 145.33 W
    e = 12.6 - 0.5 * 0.04  # full pack, less the avionics' own drop
    i_m = (e - math.sqrt(e * e - 4 * 0.04 * p_el)) / (2 * 0.04)  # 0.04 i^2 - e i + P = 0
    assert i_m + 0.5 == pytest.approx(12.51, abs=0.005)
    assert hover_current(T1, P) == pytest.approx(i_m + 0.5, rel=1e-12)
    v, i = load_current(12.6, p_el, P)
    assert v * (i - 0.5) == pytest.approx(p_el, rel=1e-12)  # the propulsion gets exactly its power
    # Constant power: the current rises as the pack empties.
    assert hover_current(T1, P, 0.5) == pytest.approx(14.04, abs=0.01)
    assert hover_current(T1, P, 0.15) == pytest.approx(16.16, abs=0.01)


def test_sag_under_load():
    half = BatteryState.at_remaining(0.5, P)
    ocv = open_circuit_voltage(0.5, P)
    _, idle = step(half, (0.0,) * 4, 0.01, P)
    _, hover = step(half, (W_HOVER,) * 4, 0.01, P)
    assert idle.current_a == pytest.approx(0.5)  # avionics only
    assert idle.voltage_v == pytest.approx(ocv - 0.5 * 0.04)
    assert hover.voltage_v == pytest.approx(ocv - hover.current_a * 0.04)
    assert idle.voltage_v - hover.voltage_v == pytest.approx((hover.current_a - 0.5) * 0.04)  # 0.54 V
    assert 0.5 < idle.voltage_v - hover.voltage_v < 0.6
    _, stiff = step(half, (W_HOVER,) * 4, 0.01, BatteryParams(resistance_ohm=0.0))
    assert stiff.voltage_v == pytest.approx(ocv, abs=1e-12)
    # Beyond the maximum-power point the pack gives E^2/4R at half its open-circuit voltage.
    v, i = load_current(ocv, 1e5, P)
    e = ocv - 0.5 * 0.04
    assert v == pytest.approx(e / 2) and (i - 0.5) * v == pytest.approx(e * e / (4 * 0.04))


def _hover(params: BatteryParams, until_soc: float, dt: float) -> tuple[BatteryState, list[BatteryReading], float]:
    state, readings, t = BatteryState.full(params), [], 0.0
    w = np.full(4, W_HOVER)
    while state.soc > until_soc:
        state, r = step(state, w, dt, params)
        readings.append(r)
        t += dt
    return state, readings, t


def test_energy_conservation():
    dt = 0.02
    state, readings, t = _hover(P, 0.2, dt)
    amps = np.array([r.current_a for r in readings])
    volts = np.array([r.voltage_v for r in readings])
    delivered = state.energy_j
    assert delivered == pytest.approx(float(np.sum(volts * amps)) * dt, rel=1e-9)
    # Load side: the propulsion's electrical power and the avionics at the terminal voltage.
    load = shaft_power((W_HOVER,) * 4, P) / P.efficiency * t + float(np.sum(volts * 0.5)) * dt
    assert delivered == pytest.approx(load, rel=0.01)
    # Source side: the chemical energy of the charge drawn (the OCV curve integrated exactly over
    # it: piecewise linear) is what the terminals delivered plus the Joule heat in R.
    cap_as = P.capacity_ah * 3600.0
    s = np.concatenate(([state.soc], OCV_SOC[OCV_SOC > state.soc]))
    ocv = np.array([open_circuit_voltage(x, P) for x in s])
    chemical = float(np.sum((ocv[1:] + ocv[:-1]) / 2 * np.diff(s))) * cap_as
    joule = float(np.sum(amps * amps * 0.04)) * dt
    assert delivered + joule == pytest.approx(chemical, rel=0.01)
    assert abs(delivered + joule - chemical) / chemical < 2e-3
    assert 0.03 < joule / chemical < 0.06  # about 4.5 % lost in the pack


def test_hover_drains_at_the_predicted_rate():
    # One minute of a 4-rotor hover at 250 Hz (the simulator's rate): the charge drawn is the
    # hover current's, which rises a little as the voltage falls.
    state = BatteryState.full(P)
    w = np.full(4, W_HOVER)
    for _ in range(250 * 60):
        state, reading = step(state, w, 0.004, P)
    i0, i1 = hover_current(T1, P, 1.0), hover_current(T1, P, state.soc)
    assert reading.consumed_mah == pytest.approx((i0 + i1) / 2 * 60 / 3.6, rel=2e-3)  # about 210 mAh
    assert reading.remaining == pytest.approx(1 - reading.consumed_mah / 3000.0, rel=1e-12)
    # Endurance: the quadrature t = C int ds / I(s) against the stepped hover to empty.
    s = np.linspace(0.0, 1.0, 20001)
    inv = np.array([1.0 / hover_current(T1, P, x) for x in s])
    predicted = P.capacity_ah * 3600.0 * float(np.sum((inv[1:] + inv[:-1]) / 2 * np.diff(s)))
    _, _, to_empty = _hover(P, 0.0, 0.05)
    assert to_empty == pytest.approx(predicted, rel=0.01)
    assert 10 * 60 < to_empty < 15 * 60  # 12.75 min: a realistic small quadcopter
    _, _, to_low = _hover(P, 0.15, 0.05)
    assert to_low == pytest.approx(11.03 * 60, abs=3.0)


def test_unlimited_pack_and_temperature():
    unlimited = BatteryParams(capacity_ah=0.0)
    state = BatteryState.full(unlimited)
    for _ in range(600):
        state, r = step(state, (W_HOVER,) * 4, 0.1, unlimited)
    assert (r.voltage_v, r.remaining, state.soc) == (12.6, 1.0, 1.0)  # ArduPilot: constant voltage
    assert r.consumed_mah == pytest.approx(r.current_a * 60 / 3.6)
    assert r.temperature_c == 25.0  # no resistance modelled: no heat
    # Joule heat warms the pack towards T_amb + I^2 R / G, with C / G = 400 s.
    state, readings, _ = _hover(P, 0.02, 0.1)  # down to the collapse, where the current dies away
    temps = [x.temperature_c for x in readings]
    assert np.all(np.diff(temps) >= 0) and 38.0 < temps[-1] < 42.0
    cool = state
    for _ in range(400):
        cool, r = step(cool, (0.0,) * 4, 1.0, P)
    assert r.temperature_c - 25.0 == pytest.approx((temps[-1] - 25.0) * math.exp(-1.0), abs=0.05)


def test_empty_pack_never_reports_a_negative_voltage():
    state = BatteryState.at_remaining(0.0, P)
    state, r = step(state, (W_HOVER,) * 4, 0.1, P)
    assert 0.0 <= r.voltage_v < 0.01 and r.remaining == 0.0


def test_parameters_from_the_sim_table():
    names = [d.name for d in SIM_PARAMS]
    batt = [n for n in names if n.startswith("SIM_BATT_")]
    assert batt == ["SIM_BATT_VOLTAGE", "SIM_BATT_CAP_AH", "SIM_BATT_CELLS", "SIM_BATT_RES_OHM", "SIM_BATT_EFF",
                    "SIM_BATT_AVION_A"]  # fmt: skip
    assert names[-1] == "SIM_SPEEDUP" and all(len(n) <= 16 for n in batt)
    assert BatteryParams.from_sim_params({}, T1) == P  # the table's defaults are the model's
    p = BatteryParams.from_sim_params({"SIM_BATT_CAP_AH": 0.5, "SIM_BATT_CELLS": 4}, T1.replace(b=2e-7))
    assert (p.capacity_ah, p.cells, p.rotor_drag_b) == (0.5, 4, 2e-7)
    assert SIM_PARAM_BY_NAME["SIM_BATT_VOLTAGE"].default == 12.6  # ArduPilot's
    assert cell_voltages(BatteryReading(12.0, 1.0, 0.0, 1.0, 25.0), P) == (4.0, 4.0, 4.0)
    with pytest.raises(ValueError, match="efficiency"):
        BatteryParams(efficiency=0.0)
    with pytest.raises(ValueError, match="dt"):
        step(BatteryState(), (0.0,) * 4, -1.0, P)


# ------------------------------------------------------------------ autopilot failsafe


def _reading(remaining: float, current: float = 12.0, capacity_mah: float = 3000.0) -> BatteryReading:
    return BatteryReading(11.0, current, (1.0 - remaining) * capacity_mah, remaining, 25.0)


def _run(remainings, params=BatteryFailsafeParams(), armed=True, state=None, t0=0.0):
    state = state or BatteryFailsafeState()
    out = []
    for k, r in enumerate(remainings):
        state, d = evaluate(state, _reading(r), params, armed, t0 + k)
        out.append(d)
    return state, out


def test_param_table_is_px4s():
    by = {d.name: d for d in BATTERY_PARAMS}
    assert {n: d.default for n, d in by.items()} == {
        "BAT_LOW_THR": 0.15, "BAT_CRIT_THR": 0.07, "BAT_EMERGEN_THR": 0.05, "BAT_AVRG_CURRENT": 15.0,
        "BAT1_CAPACITY": -1.0, "COM_LOW_BAT_ACT": 0.0,
    }  # fmt: skip
    assert (by["BAT_LOW_THR"].min, by["BAT_CRIT_THR"].min, by["BAT_EMERGEN_THR"].min) == (0.12, 0.05, 0.03)
    assert by["COM_LOW_BAT_ACT"].ptype == "INT32" and by["BAT_LOW_THR"].unit == "norm"
    assert BatteryFailsafeParams.from_store({}) == BatteryFailsafeParams()
    p = BatteryFailsafeParams.from_store({"COM_LOW_BAT_ACT": 3, "BAT_CRIT_THR": 0.1, "BAT1_CAPACITY": 2200})
    assert (p.low_bat_act, p.crit_thr, p.capacity_mah) == (3, 0.1, 2200.0)
    with pytest.raises(ValueError):
        BatteryFailsafeParams(low_bat_act=4)


def test_levels_at_each_threshold():
    p = BatteryFailsafeParams()
    for remaining, level in [(0.5, BatteryLevel.OK), (0.15, BatteryLevel.OK), (0.1499, BatteryLevel.LOW),
                             (0.07, BatteryLevel.LOW), (0.0699, BatteryLevel.CRITICAL),
                             (0.05, BatteryLevel.CRITICAL), (0.0499, BatteryLevel.EMERGENCY)]:  # fmt: skip
        _, d = evaluate(BatteryFailsafeState(), _reading(remaining), p, False, 0.0)
        assert d.level is level, remaining
    assert [lv.charge_state for lv in BatteryLevel] == [1, 2, 3, 4]  # MAV_BATTERY_CHARGE_STATE OK..EMERGENCY


@pytest.mark.parametrize(
    "act, expected",
    [
        (0, [BatteryAction.WARN, BatteryAction.WARN, BatteryAction.WARN]),
        (2, [BatteryAction.WARN, BatteryAction.LAND, BatteryAction.LAND_NOW]),
        (3, [BatteryAction.WARN, BatteryAction.RETURN, BatteryAction.LAND_NOW]),
        (1, [BatteryAction.WARN, BatteryAction.RETURN, BatteryAction.RETURN]),
    ],
)
def test_actions_at_each_threshold(act, expected):
    p = BatteryFailsafeParams(low_bat_act=act)
    _, ds = _run([0.5, 0.14, 0.14, 0.06, 0.06, 0.04, 0.04], p)
    assert [d.action for d in ds] == [BatteryAction.NONE, expected[0], BatteryAction.NONE, expected[1],
                                      BatteryAction.NONE, expected[2], BatteryAction.NONE]  # fmt: skip
    assert [level_action(lv, act) for lv in list(BatteryLevel)[1:]] == expected
    # Straight from ok to emergency in one reading: the emergency action.
    _, ds = _run([0.5, 0.01], p)
    assert ds[1].action is expected[2] and ds[1].level is BatteryLevel.EMERGENCY


def test_announcements_once_per_level_despite_noise():
    rng = np.random.default_rng(np.random.SeedSequence(8).spawn(1)[0])
    remaining = np.clip(np.linspace(0.3, 0.0, 3000) + rng.normal(0.0, 0.004, 3000), 0.0, 1.0)
    _, ds = _run(remaining, BatteryFailsafeParams(low_bat_act=3))
    said = [(d.announce, d.severity) for d in ds if d.announce]
    assert [s for _, s in said] == [4, 2, 0]  # MAV_SEVERITY WARNING, CRITICAL, EMERGENCY
    assert said[0][0].startswith("Low battery: 1") and said[0][0].endswith("% left, return advised")
    assert said[1][0].startswith("Critical battery: ") and said[1][0].endswith("returning")
    assert said[2][0].startswith("Emergency battery: ") and said[2][0].endswith("landing now")
    assert all(len(text) <= 50 for text, _ in said)  # one STATUSTEXT each
    acts = [d.action for d in ds if d.action is not BatteryAction.NONE]
    assert acts == [BatteryAction.WARN, BatteryAction.RETURN, BatteryAction.LAND_NOW]
    # Armed, the level never falls back even when the reading recovers.
    state, _ = _run([0.14, 0.5, 0.9])
    assert state.level is BatteryLevel.LOW


def test_hysteresis_on_the_ground():
    rng = np.random.default_rng(np.random.SeedSequence(9).spawn(1)[0])
    noisy = 0.15 + rng.uniform(-0.004, 0.004, 500)
    state, ds = _run(noisy, armed=False)
    assert sum(d.announce is not None for d in ds) == 1 and state.level is BatteryLevel.LOW
    state, ds = _run([0.155, 0.159], armed=False, state=state)
    assert state.level is BatteryLevel.LOW and not any(d.announce for d in ds)  # within the band
    state, ds = _run([0.1601], armed=False, state=state)
    assert state.level is BatteryLevel.OK and ds[0].announce == "Battery ok: 16% left"
    assert all(d.action is BatteryAction.NONE for d in ds)  # disarmed: no action ever


def test_arming_refused_below_critical():
    for remaining, refused in [(0.5, False), (0.10, False), (0.069, True), (0.03, True)]:
        _, d = evaluate(BatteryFailsafeState(), _reading(remaining), BatteryFailsafeParams(), False, 0.0)
        assert (d.arming_refused_reason() is not None) is refused, remaining
    _, d = evaluate(BatteryFailsafeState(), _reading(0.069), BatteryFailsafeParams(), False, 0.0)
    assert d.arming_refused_reason() == "battery critical: 6% left (below 7%)"
    assert d.announce == "Critical battery: 6% left, arming refused"
    _, d = evaluate(BatteryFailsafeState(), _reading(0.03), BatteryFailsafeParams(), False, 0.0)
    assert d.arming_refused_reason() == "battery emergency: 3% left (below 5%)"


def test_forced_arm_at_critical_only_warns_until_worse():
    p = BatteryFailsafeParams(low_bat_act=3)
    state, _ = _run([0.06], p, armed=False)
    state, ds = _run([0.06, 0.055, 0.04], p, armed=True, state=state, t0=1.0)
    assert [d.action for d in ds] == [BatteryAction.NONE, BatteryAction.NONE, BatteryAction.LAND_NOW]
    assert state.level_at_arming is BatteryLevel.CRITICAL


def test_time_remaining_on_a_constant_draw():
    capacity, amps, dt = 3000.0, 12.0, 1.0
    for params in (BatteryFailsafeParams(), BatteryFailsafeParams(capacity_mah=capacity)):
        state, consumed = BatteryFailsafeState(), 50.0  # drawn on the ground already
        errors = []
        for k in range(300):
            consumed += amps * dt / 3.6
            r = BatteryReading(11.0, amps, consumed, 1.0 - consumed / capacity, 25.0)
            state, d = evaluate(state, r, params, True, k * dt)
            truth = (capacity - consumed) / (amps * 1e3) * 3600.0
            errors.append(d.time_remaining_s / truth - 1.0)
        # Starts from BAT_AVRG_CURRENT = 15 A (12/15 of the truth), converges with tau = 50 s.
        assert errors[0] == pytest.approx(12.0 / 15.0 - 1.0, abs=0.01)
        assert abs(errors[150]) < 0.05 and abs(errors[-1]) < 0.005
    # A pack that reports no drain (unlimited) has no estimate; nor has a fresh one.
    _, d = evaluate(BatteryFailsafeState(), BatteryReading(12.6, 12.0, 500.0, 1.0, 25.0),
                    BatteryFailsafeParams(), True, 0.0)  # fmt: skip
    assert d.time_remaining_s is None
    # Disarmed, the average is not fed: it stays at BAT_AVRG_CURRENT.
    state, _ = _run([0.9] * 100, armed=False)
    assert state.avg_current_a == 15.0


def test_simulated_hover_to_the_failsafes():
    # The simulator's pack feeding the failsafe at 10 Hz in a hover with COM_LOW_BAT_ACT = 3.
    fs, p = BatteryFailsafeState(), BatteryFailsafeParams(low_bat_act=3)
    state, t, events, estimate_at_half = BatteryState.full(P), 0.0, {}, None
    w = np.full(4, W_HOVER)
    while state.soc > 0.0:
        state, reading = step(state, w, 0.1, P)
        t += 0.1
        fs, d = evaluate(fs, reading, p, True, t)
        if d.action is not BatteryAction.NONE:
            events[d.action] = t
        if estimate_at_half is None and reading.remaining < 0.5:
            estimate_at_half = (t, d.time_remaining_s)
    assert events[BatteryAction.WARN] == pytest.approx(11.03 * 60, abs=3.0)
    assert events[BatteryAction.RETURN] == pytest.approx(11.89 * 60, abs=3.0)
    assert events[BatteryAction.LAND_NOW] == pytest.approx(12.11 * 60, abs=3.0)
    # At half charge the estimate (the average current so far, ~13.3 A) is longer than what is
    # left, because the current rises to 17 A as the voltage falls: within 12 %.
    t_half, est = estimate_at_half
    assert est == pytest.approx(t - t_half, rel=0.12)
