"""The simulated battery end to end: the simulator's pack, the simulator link, the autopilot's failsafe.

Codec: the simulator link's BATTERY_STATUS is pymavlink's message byte for byte, and its two
finer-grained fields (consumed charge in uAh, remaining fraction x 1e9) decode exactly.

Flight (real processes, speed-up 0, armed at a known instant with SIM_HOLD_T): a 0.25 Ah pack
(SIM_BATT_CAP_AH; 64 s of hover) flies to a point 40 m north and loiters there until the battery
failsafe acts, with COM_LOW_BAT_ACT = 3 and thresholds scaled to the small pack (a landing from
5 m takes ~8 s, 12 % of this pack: PX4's default 5 % emergency level would run it flat before
touchdown): low -> warning, critical -> Return, emergency -> Land where it is. Then arming is
refused at emergency and at critical (DENIED, with the reason), and allowed again on a larger pack.
"""

from __future__ import annotations

import queue
import re
import socket

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.safety.battery_failsafe import BatteryFailsafeParams, BatteryFailsafeState, evaluate
from autopilot.safety.battery_monitor import BatteryMonitor
from quadcore.model.params import VehicleParams
from quadcore.wire import sim_layout as L
from quadcore.wire.simlink import LinkEncoder, ParamSet, PeriodDecoder
from quadsim.gcs import CommandError, px4_mode_name
from quadsim.launcher import VehicleProcesses
from sitl.battery import BatteryParams, hover_current, open_circuit_voltage

ARM_AT = 15.0
CAP_AH = 0.25
THRESHOLDS = {"BAT_LOW_THR": 0.5, "BAT_CRIT_THR": 0.4, "BAT_EMERGEN_THR": 0.25}
HOME_LAT, HOME_LON = -35.36326103, 149.16523003
NORTH_40M = HOME_LAT + 40.0 / 110_950.0  # 40 m north (a degree of latitude is 110.95 km at 35 deg S)


# ------------------------------------------------------------------ the codec


def _period(battery):
    truth, sensors = np.zeros(L.TRUTH_SIZE), np.zeros(L.SENSOR_SIZE)
    truth[L.TRUTH_Q] = 1.0
    return LinkEncoder(7).period(123_400_000, truth, sensors, None, battery)


@pytest.mark.parametrize("cells", [3, 12])
def test_battery_status_on_the_simulator_link_is_pymavlinks_and_decodes_exactly(cells):
    batt = np.array([11.987654, 13.456, 187.654321, 0.2493817265, 37.25, cells, 61_234.0])
    data = _period(batt)
    parser = mavlink.MAVLink(None)
    msgs = parser.parse_buffer(data)
    assert [m.get_type() for m in msgs][-1] == "BATTERY_STATUS"
    m = msgs[-1]
    cell_mv = round(11.987654 / cells * 1000)
    assert m.voltages == [cell_mv if i < cells else 0xFFFF for i in range(10)]
    assert m.voltages_ext == [cell_mv if 10 + i < cells else 0 for i in range(4)]
    assert (m.current_battery, m.current_consumed, m.energy_consumed, m.battery_remaining, m.temperature) == (
        1346, 187_654, 612, 25, 3725)  # cA; uAh on this link; hJ; % rounded; cdegC
    assert m.time_remaining == 249_381_727  # the remaining fraction x 1e9 on this link
    assert m.charge_state == mavlink.MAV_BATTERY_CHARGE_STATE_UNDEFINED  # the thresholds are the autopilot's
    # Byte for byte what pymavlink frames from the same fields (sequence number as sent).
    again = mavlink.MAVLink(None, srcSystem=7, srcComponent=25)
    again.seq = m.get_seq()
    assert m.pack(again) == data[-len(m.get_msgbuf()):]
    # Decoded: both paths, the exact remaining fraction, the charge to 1 uAh.
    dec = PeriodDecoder()
    frame, others = dec.decode(data)
    assert others == [] and frame.gps is None
    b = frame.battery
    assert b[L.BATT_REMAINING] == pytest.approx(0.2493817265, abs=1e-9)
    assert b[L.BATT_CONSUMED] == pytest.approx(187.654, abs=1e-9)
    assert b[L.BATT_VOLTAGE] == pytest.approx(cell_mv * cells / 1000, abs=1e-12)
    assert (b[L.BATT_CURRENT], b[L.BATT_TEMP], b[L.BATT_CELLS], b[L.BATT_ENERGY]) == pytest.approx(
        (13.46, 37.25, cells, 61_200.0))
    walked, _ = dec._walk(data, np.empty(L.SENSOR_SIZE), np.empty(L.TRUTH_SIZE), np.empty(L.GPS_SIZE))
    assert np.array_equal(walked.battery, b)
    assert dec.decode(_period(None))[0].battery is None  # the other periods carry none


def test_monitor_turns_reports_into_the_failsafes_decisions():
    mon = BatteryMonitor(BatteryFailsafeParams(low_bat_act=3))
    v = np.array([11.0, 14.0, 2850.0, 0.05, 30.0, 3, 1e5])
    d = mon.update(v, armed=True, t=1.0)
    ref = evaluate(BatteryFailsafeState(), mon.reading, BatteryFailsafeParams(low_bat_act=3), True, 1.0)[1]
    assert d == ref and mon.level.name == "CRITICAL" and mon.reading.cells == 3
    assert mon.arming_refusal() == "battery critical: 5% left (below 7%)"
    assert BatteryMonitor().arming_refusal() == "" and BatteryMonitor().time_remaining_s() is None


# ------------------------------------------------------------------ the simulator's end


def test_server_drains_the_pack_with_the_commanded_speeds_and_the_plants_b():
    """In process: 10 s of a hover with commands that vary every period (+-5 % a rotor), reported at 10 Hz.

    The server steps the pack once a report on the mean shaft power of its 25 periods. Against
    stepping it every period with each period's speeds, what is lost is the current's curvature in
    the power (I = P / E + R P^2 / E^3 + ...): a relative charge error of R P / E^2 (3.7 % at hover)
    times the squared variation of the power within a report (here 4.3 %: 7e-5; a real hover's
    commands vary far less from one period to the next).
    """
    from sitl.battery import BatteryState, step as battery_step  # noqa: PLC0415
    from sitl.server import ServerConfig, SimServer  # noqa: PLC0415
    from tests.test_sitl_server import free_instance  # noqa: PLC0415

    server = SimServer(ServerConfig(instance=free_instance(47)))
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    server._peer = sink.getsockname()
    rng = np.random.default_rng(np.random.SeedSequence(47).spawn(1)[0])
    try:
        w_h = VehicleParams().hover_speed
        ref, p, reports = BatteryState.full(BatteryParams()), BatteryParams(), []
        for k in range(2500):
            w = w_h * (1.0 + 0.05 * rng.uniform(-1.0, 1.0, 4))
            server._advance(w.copy(), armed=True)
            ref, _ = battery_step(ref, w, 0.004, p)
            if server._steps % 25 == 0:
                reports.append(server._batt_vec.copy())
        assert len(reports) == 100 and server._batt_state.consumed_ah == pytest.approx(ref.consumed_ah, rel=2e-4)
        assert server._batt_state.energy_j == pytest.approx(ref.energy_j, rel=2e-4)
        assert server._batt_state.consumed_ah < ref.consumed_ah  # the mean power draws a little less (convexity)
        assert 12.5 < reports[-1][L.BATT_CURRENT] < 14.0 and reports[-1][L.BATT_CELLS] == 3
        # The plant's b: SIM_YAWDRAG_SCL = 2 doubles the rotors' drag torque, so their shaft power.
        server._on_param_set(ParamSet(server.config.system_id, 25, "SIM_YAWDRAG_SCL", 2.0, 9))
        server._on_param_set(ParamSet(server.config.system_id, 25, "SIM_BATT_CAP_AH", 0.1, 9))
        drawn = server._batt_state.consumed_ah
        for _ in range(25):
            server._advance(np.full(4, w_h), armed=True)
        v = server._batt_vec
        assert server._batt_params.rotor_drag_b == pytest.approx(2 * VehicleParams().b)
        soc0 = 1.0 - (v[L.BATT_CONSUMED] / 1000.0 - v[L.BATT_CURRENT] * 0.1 / 3600.0) / 0.1  # at the step's start
        draggy = VehicleParams().replace(b=2 * VehicleParams().b)
        assert v[L.BATT_CURRENT] == pytest.approx(hover_current(draggy, BatteryParams(capacity_ah=0.1), soc0), rel=1e-9)
        # A smaller pack with the charge already drawn: remaining = 1 - consumed / 0.1 Ah.
        assert v[L.BATT_REMAINING] == pytest.approx(1.0 - v[L.BATT_CONSUMED] / 100.0, abs=1e-12)
        assert v[L.BATT_CONSUMED] > drawn * 1000.0
        # All rotors failed off (INJECT_FAILURE motor 0): the avionics' current only.
        server._motors_off = 0b1111
        for _ in range(25):
            server._advance(np.full(4, w_h), armed=True)
        assert server._batt_vec[L.BATT_CURRENT] == pytest.approx(0.5)
    finally:
        server.close()
        sink.close()


# ------------------------------------------------------------------ the flight


def _mission(tmp_path):
    path = tmp_path / "out_and_loiter.txt"
    path.write_text(
        "QGC WPL 110\n"
        f"0\t1\t3\t22\t0\t0\t0\t0\t{HOME_LAT:.8f}\t{HOME_LON:.8f}\t5\t1\n"
        f"1\t0\t3\t16\t0\t1\t0\t0\t{NORTH_40M:.8f}\t{HOME_LON:.8f}\t5\t1\n"
        f"2\t0\t3\t17\t0\t0\t0\t0\t{NORTH_40M:.8f}\t{HOME_LON:.8f}\t5\t1\n"
    )
    return path


def _drain(q: queue.Queue, out: list, clock: list) -> None:
    """Messages in arrival order, each stamped with the latest simulated time seen before it."""
    while True:
        try:
            m = q.get_nowait()
        except queue.Empty:
            return
        t_ms = getattr(m, "time_boot_ms", None)
        if t_ms is not None:
            clock[0] = t_ms / 1000.0
        out.append((clock[0], m))


def _arm_refused(gcs) -> str:
    """Arm, expect DENIED; the refusal's STATUSTEXT (it may follow the COMMAND_ACK by a step)."""
    before = len(gcs.statustexts)
    with pytest.raises(CommandError) as info:
        gcs.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0)
    assert info.value.result == mavlink.MAV_RESULT_DENIED
    gcs.run_for(0.2)
    denied = [x for _, _, x in gcs.statustexts[before:] if x.startswith("Arming denied")]
    assert len(denied) == 1, gcs.statustexts[before:]
    return denied[0]


@pytest.mark.e2e
def test_battery_failsafe_flight_return_then_land_and_arming_refused(tmp_path):
    vehicle, pack = VehicleParams(), BatteryParams(capacity_ah=CAP_AH)
    with VehicleProcesses(speedup=0.0, default_links=False, seed=3, hold_at=ARM_AT) as procs:
        gcs = procs.gcs
        log, clock = [], [0.0]
        with gcs._subscription("BATTERY_STATUS", "HEARTBEAT", "LOCAL_POSITION_NED", "ATTITUDE") as q:
            gcs.wait_ready(60.0)
            gcs.wait_ready_to_arm(ARM_AT)
            gcs.wait_held(ARM_AT)
            for name, value in {**THRESHOLDS, "COM_LOW_BAT_ACT": 3, "RTL_RETURN_ALT": 5.0}.items():
                gcs.set_param(name, value)
            assert gcs.set_message_interval(mavlink.MAVLINK_MSG_ID_BATTERY_STATUS, 10.0)
            gcs.upload_mission(_mission(tmp_path))
            assert gcs.set_param("SIM_BATT_CAP_AH", CAP_AH) == pytest.approx(CAP_AH)
            gcs.start_mission()
            gcs.release_hold()
            gcs.wait_until(lambda: gcs.mode == "LAND" or not gcs.armed, 200.0, "the emergency landing")
            gcs.wait_landed(timeout_sim=60.0)
            gcs.run_for(0.5)
            _drain(q, log, clock)

        texts = gcs.statustexts
        print("\n" + "\n".join(f"{t:7.2f} {s} {x}" for t, s, x in texts if t >= ARM_AT))

        def first_text(prefix):
            hits = [(t, x) for t, _, x in texts if x.startswith(prefix)]
            assert hits, f"no STATUSTEXT {prefix!r}: {[x for _, _, x in texts]}"
            return hits[0]

        t_low, low = first_text("Low battery")
        t_crit, crit = first_text("Critical battery")
        t_emer, emer = first_text("Emergency battery")
        assert low.endswith("return advised") and crit.endswith("returning") and emer.endswith("landing now")
        assert ARM_AT < t_low < t_crit < t_emer

        on_ground = [m for t, m in log if m.get_type() == "BATTERY_STATUS" and t < ARM_AT][-1]
        modes, pos, batt = [], [], []
        for t, m in log:
            kind = m.get_type()
            if kind == "HEARTBEAT" and m.get_srcComponent() == 1 and (not modes or modes[-1][1] != px4_mode_name(m.custom_mode)):
                modes.append((t, px4_mode_name(m.custom_mode)))
            elif kind == "LOCAL_POSITION_NED":
                pos.append((t, m.x, m.y, m.z))
            elif kind == "BATTERY_STATUS":
                batt.append((t, m))
        print(modes)
        names = [n for _, n in modes]
        assert names[:4] == ["HOLD", "MISSION", "RETURN", "LAND"], names  # (Hold again after the disarm)
        t_rtl = next(t for t, n in modes if n == "RETURN")
        t_land = next(t for t, n in modes if n == "LAND")
        assert abs(t_rtl - t_crit) <= 0.15 and abs(t_land - t_emer) <= 0.15  # the same report's step

        def at(t):
            return next(p for p in pos if p[0] >= t)

        def batt_at(t):
            return next(m for s, m in batt if s >= t)

        touchdown = next(t for t, kind, v in gcs.timeline if kind == "landed" and v == 1 and t > t_emer)
        # (the last position before touchdown: the estimate reads (0, 0, 0) for ~0.5 s at touchdown)
        p_crit, p_emer, p_down = at(t_crit), at(t_emer), [p for p in pos if p[0] <= touchdown - 0.5][-1]
        b_down = batt_at(touchdown)
        left = 1.0 - b_down.current_consumed / (CAP_AH * 1000.0)
        print(f"low {t_low - ARM_AT:.2f} s, critical {t_crit - ARM_AT:.2f} s at {p_crit[1]:.1f} m N, "
              f"emergency {t_emer - ARM_AT:.2f} s at {p_emer[1]:.1f} m N, touchdown {touchdown - ARM_AT:.2f} s at "
              f"({p_down[1]:.2f}, {p_down[2]:.2f}) m, {b_down.current_consumed} mAh drawn, {left:.3f} left "
              f"({b_down.battery_remaining} %), {b_down.voltages[0] * 3} mV, {b_down.current_battery / 100} A")
        # Critical in the loiter, 40 m out; emergency on the way home, and Land from there. (Where it
        # touches down is the navigator's: Land entered during Return's leg home lands on that leg's
        # target, home, not where the vehicle is; PX4 lands where it is.)
        assert p_crit[1] == pytest.approx(40.0, abs=1.5)
        assert 3.0 < p_emer[1] < p_crit[1] - 3.0
        assert -3.0 < p_down[1] < p_emer[1] + 3.0 and abs(p_down[2]) < 1.0 and p_down[3] > -0.5
        assert 0.05 < left < THRESHOLDS["BAT_EMERGEN_THR"]
        assert b_down.charge_state == mavlink.MAV_BATTERY_CHARGE_STATE_EMERGENCY

        # Remaining flight time (PX4's estimate, BATTERY_STATUS.time_remaining) in the loiter, against
        # the hover that was left: the charge down to the LiPo curve's collapse (2 %) over the model's
        # hover current, which rises as the voltage falls.
        b_low = batt_at(t_low)
        rem_low = 1.0 - b_low.current_consumed / (CAP_AH * 1000.0)
        s = np.linspace(0.02, rem_low, 200)
        truth = CAP_AH * 3600.0 * float(np.mean([1.0 / hover_current(vehicle, pack, x) for x in s])) * (rem_low - 0.02)
        print(f"time_remaining at the low warning {b_low.time_remaining} s; hover to empty {truth:.1f} s")
        assert b_low.time_remaining == pytest.approx(truth, rel=0.15)
        # Sag and current in the loiter's steady hover: the model's hover current at that charge,
        # and the terminal voltage its open-circuit voltage less I R.
        hover = [m for s, m in batt if t_low - 3.0 <= s <= t_low]
        for m in hover:
            rem = 1.0 - m.current_consumed / (CAP_AH * 1000.0)
            amps, volts = m.current_battery / 100.0, sum(m.voltages[:3]) / 1000.0
            assert amps == pytest.approx(hover_current(vehicle, pack, rem), rel=0.03)
            assert volts == pytest.approx(open_circuit_voltage(rem, pack) - amps * pack.resistance_ohm, abs=0.02)
        m = hover[-1]
        rem = 1.0 - m.current_consumed / (CAP_AH * 1000.0)
        print(f"loiter hover at {rem:.3f} left: {m.current_battery / 100} A (model {hover_current(vehicle, pack, rem):.2f} A), "
              f"{sum(m.voltages[:3]) / 1000:.3f} V (model {open_circuit_voltage(rem, pack) - m.current_battery / 100 * 0.04:.3f} V)")
        ground_v = sum(on_ground.voltages[:3]) / 1000.0
        first_hover = [m for s, m in batt if ARM_AT + 8.0 <= s][0]
        print(f"on the ground {ground_v:.3f} V {on_ground.current_battery / 100} A; flying out {sum(first_hover.voltages[:3]) / 1000:.3f} V "
              f"{first_hover.current_battery / 100} A; model hover current at full {hover_current(vehicle, BatteryParams()):.2f} A")
        assert on_ground.current_battery == 50
        assert ground_v - sum(first_hover.voltages[:3]) / 1000.0 > 0.45  # (I_hover - 0.5 A) 0.04 ohm and the curve

        # Arming: refused at emergency, then at critical (a larger capacity with the same charge
        # drawn), allowed on a pack with plenty left.
        text = _arm_refused(gcs)
        print(text)
        assert text.startswith("Arming denied: battery emergency: 1") and text.endswith("(below 25%)"), text
        consumed_ah = b_down.current_consumed / 1000.0
        gcs.set_param("SIM_BATT_CAP_AH", consumed_ah / (1.0 - 0.32))
        gcs.run_for(0.5)
        text = _arm_refused(gcs)
        print(text)
        # 32 % when set; the avionics go on drawing while the ground station waits for the refusal
        # (simulated time that depends on how quickly the wall clock lets it ask), so a little less.
        left = re.fullmatch(r"Arming denied: battery critical: (\d+)% left \(below 40%\)", text)
        assert left is not None and 28 <= int(left.group(1)) <= 32, text
        gcs.set_param("SIM_BATT_CAP_AH", 3.0)
        gcs.run_for(0.5)
        assert any(x.startswith("Battery ok: 9") for _, _, x in gcs.statustexts)
        gcs.arm()
        assert gcs.armed
