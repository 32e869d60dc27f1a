"""MAV_CMD_INJECT_FAILURE end to end: real simulator and autopilot processes, a pymavlink ground station.

What is checked is what a ground station sees: the COMMAND_ACK (PX4's semantics: DENIED while
SYS_FAILURE_EN = 0, UNSUPPORTED for a unit or type the simulator cannot make, DENIED for a bad
instance), the SYS_STATUS health bit of the failed sensor, the STATUSTEXT announcing it, the
pre-arm check refusing to arm, and, in flight, the position-loss failsafe (GPS off: land where it
is) and a motor failure (the quad falls). The true position comes from the simulator's truth log.

The ground tests share one vehicle (``ground``): each leaves every sensor healthy again, which the
next one asserts before it starts. Speed-up 0 (as fast as the lockstep goes); times are simulated.
MAVSDK's Failure plugin is driven by tests/client_scripts/mavsdk_failure.py.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Iterator

import numpy as np
import pytest
from pymavlink import mavutil

from quadsim.gcs import CommandError, GroundStation
from quadsim.launcher import VehicleProcesses

mavlink = mavutil.mavlink
pytestmark = pytest.mark.e2e

CLIENT_SCRIPTS = Path(__file__).resolve().parent / "client_scripts"
INJECT = mavlink.MAV_CMD_INJECT_FAILURE
ACCEPTED, DENIED, UNSUPPORTED = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_DENIED, mavlink.MAV_RESULT_UNSUPPORTED
OK, OFF, GARBAGE, INTERMITTENT = (mavlink.FAILURE_TYPE_OK, mavlink.FAILURE_TYPE_OFF, mavlink.FAILURE_TYPE_GARBAGE,
                                  mavlink.FAILURE_TYPE_INTERMITTENT)  # fmt: skip
MOTOR = mavlink.FAILURE_UNIT_SYSTEM_MOTOR
SENSORS = {
    # FAILURE_UNIT: (SYS_STATUS bit, the name in the vehicle's STATUSTEXT)
    mavlink.FAILURE_UNIT_SENSOR_GYRO: (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO, "Gyro"),
    mavlink.FAILURE_UNIT_SENSOR_ACCEL: (mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL, "Accelerometer"),
    mavlink.FAILURE_UNIT_SENSOR_MAG: (mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG, "Magnetometer"),
    mavlink.FAILURE_UNIT_SENSOR_BARO: (mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE, "Barometer"),
    mavlink.FAILURE_UNIT_SENSOR_GPS: (mavlink.MAV_SYS_STATUS_SENSOR_GPS, "GPS"),
}
ALL_SENSOR_BITS = sum(bit for bit, _ in SENSORS.values())
DETECT_S = 1.0
"""A sensor switched off must show in SYS_STATUS within this much simulated time (brief: 1 s)."""
SYS_STATUS_HZ = 20.0
"""SYS_STATUS rate asked for (default 1 Hz), so that the bit's change is seen to within 50 ms."""


def health(g: GroundStation) -> int:
    """SYS_STATUS onboard_control_sensors_health as last received (call under the station's lock, i.e.
    from a ``wait_until`` predicate). GroundStation keeps it privately; it has no public accessor."""
    return g._health  # noqa: SLF001 - see the docstring


def health_time(g: GroundStation) -> float:
    """Simulated time of the SYS_STATUS that last changed the health bits: its "health" timeline entry
    (the station reads telemetry in batches, so its clock when a waiter looks may be a batch later).
    Call under the station's lock, as health()."""
    return next(t for t, kind, _ in reversed(g._timeline) if kind == "health")  # noqa: SLF001 - see the docstring


def inject(g: GroundStation, unit: int, kind: int, instance: int = 1) -> int | None:
    """MAV_CMD_INJECT_FAILURE (param1 unit, param2 type, param3 instance); the COMMAND_ACK result."""
    return g.command_long(INJECT, unit, kind, instance, check=False)


def texts_after(g: GroundStation, n: int) -> list[tuple[float, int, str]]:
    return g.statustexts[n:]


def wait_text(g: GroundStation, n: int, fragment: str, timeout_sim: float, what: str) -> tuple[float, int, str]:
    """The first STATUSTEXT after index n containing ``fragment``."""
    def found():
        return next((e for e in g._statustexts[n:] if fragment in e[2]), None)  # noqa: SLF001 - under the lock
    return g.wait_until(found, timeout_sim, what)


def start_vehicle(**kwargs) -> VehicleProcesses:
    vp = VehicleProcesses(speedup=0.0, default_links=False, announce=None, ready_timeout=60.0, **kwargs)
    vp.start()
    g = vp.gcs
    assert g is not None
    g.wait_ready()
    g.set_message_interval(mavlink.MAVLINK_MSG_ID_SYS_STATUS, SYS_STATUS_HZ)
    return vp


def enable_failures(g: GroundStation) -> None:
    assert g.set_param("SYS_FAILURE_EN", 1) == 1


@pytest.fixture(scope="module")
def ground() -> Iterator[VehicleProcesses]:
    """One vehicle on the ground, ready to arm, for the ground tests (they leave it healthy)."""
    vp = start_vehicle()
    with vp:
        vp.gcs.wait_ready_to_arm(60.0)
        yield vp


def _all_healthy(g: GroundStation, timeout_sim: float = 5.0) -> None:
    g.wait_until(lambda: health(g) & ALL_SENSOR_BITS == ALL_SENSOR_BITS, timeout_sim, "all sensors healthy")


# -- 1. the command's checks -------------------------------------------------------------------------

@pytest.mark.timeout(240)
def test_refused_until_enabled_then_checked(ground: VehicleProcesses) -> None:
    g = ground.gcs
    assert g.get_param("SYS_FAILURE_EN") == 0, "PX4's default: failure injection off"
    n = len(g.statustexts)
    assert inject(g, mavlink.FAILURE_UNIT_SENSOR_GPS, OFF) == DENIED
    wait_text(g, n, "SYS_FAILURE_EN", 2.0, "the refusal's STATUSTEXT")
    time.sleep(0.3)
    g.run_for(0.5)
    assert health(g) & ALL_SENSOR_BITS == ALL_SENSOR_BITS, "a refused failure changed nothing"

    enable_failures(g)
    assert inject(g, mavlink.FAILURE_UNIT_SENSOR_GPS, OK) == ACCEPTED  # clearing what is not failed: fine
    assert inject(g, mavlink.FAILURE_UNIT_SENSOR_OPTICAL_FLOW, OFF) == UNSUPPORTED  # not simulated
    assert inject(g, mavlink.FAILURE_UNIT_SENSOR_GPS, mavlink.FAILURE_TYPE_SLOW) == UNSUPPORTED
    assert inject(g, mavlink.FAILURE_UNIT_SENSOR_GPS, mavlink.FAILURE_TYPE_DELAYED) == UNSUPPORTED
    assert inject(g, MOTOR, mavlink.FAILURE_TYPE_STUCK) == UNSUPPORTED  # a motor is on or off
    assert inject(g, mavlink.FAILURE_UNIT_SENSOR_GYRO, OFF, instance=2) == DENIED  # one gyro
    assert inject(g, MOTOR, OFF, instance=5) == DENIED  # four motors
    assert inject(g, mavlink.FAILURE_UNIT_SENSOR_GYRO, OFF, instance=-1) == DENIED
    g.run_for(0.5)
    assert health(g) & ALL_SENSOR_BITS == ALL_SENSOR_BITS, "refused failures changed nothing"


# -- 2. each sensor off on the ground: health bit, announcement, pre-arm, recovery ---------------------

@pytest.mark.timeout(240)
@pytest.mark.parametrize("unit", list(SENSORS), ids=[name for _, name in SENSORS.values()])
def test_sensor_off_on_the_ground(ground: VehicleProcesses, unit: int) -> None:
    g = ground.gcs
    bit, name = SENSORS[unit]
    enable_failures(g)
    _all_healthy(g)
    g.wait_ready_to_arm(30.0)
    n = len(g.statustexts)
    assert inject(g, unit, OFF) == ACCEPTED
    t_inject = g.sim_time()
    t_clear = g.wait_until(lambda: not health(g) & bit and health_time(g), 5.0, f"{name} health bit clear")
    t_text, severity, text = wait_text(g, n, f"{name} failed", 5.0, f"{name} failure STATUSTEXT")
    print(f"{name} OFF: health bit clear after {t_clear - t_inject:.3f} s, text after {t_text - t_inject:.3f} s: {text!r}")
    assert t_clear - t_inject <= DETECT_S
    assert t_text - t_inject <= DETECT_S
    assert severity <= mavlink.MAV_SEVERITY_CRITICAL
    assert health(g) & (ALL_SENSOR_BITS & ~bit) == ALL_SENSOR_BITS & ~bit, "only the failed sensor is unhealthy"

    with pytest.raises(CommandError) as refused:
        g.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0)
    assert refused.value.result == DENIED
    denial = wait_text(g, n, "Arming denied", 2.0, "the arming refusal")[2]
    assert name in denial, denial
    assert not g.armed

    n = len(g.statustexts)
    assert inject(g, unit, OK) == ACCEPTED
    t_ok = g.sim_time()
    t_set = g.wait_until(lambda: health(g) & bit and health_time(g), 5.0, f"{name} health bit set again")
    back = "GPS regained" if name == "GPS" else f"{name} recovered"
    wait_text(g, n, back, 5.0, f"{name} recovery STATUSTEXT")
    print(f"{name} OK: health bit back after {t_set - t_ok:.3f} s")
    assert t_set - t_ok <= DETECT_S + 1.0

    g.wait_ready_to_arm(30.0)
    g.arm()
    assert g.armed
    g.disarm()


# -- 4b. GARBAGE and INTERMITTENT: the health monitor sees them ----------------------------------------

@pytest.mark.timeout(240)
@pytest.mark.parametrize("unit", [mavlink.FAILURE_UNIT_SENSOR_GYRO, mavlink.FAILURE_UNIT_SENSOR_BARO],
                         ids=["gyro", "baro"])
def test_garbage_is_implausible(ground: VehicleProcesses, unit: int) -> None:
    """GARBAGE: values uniform over the sensor's range, sent as fresh. The health bit must clear (the
    values are implausible: half of a garbage gyro vector lies outside the range sphere; a garbage
    barometer jumps hundreds of hPa per sample) and stay clear while the garbage lasts."""
    g = ground.gcs
    bit, name = SENSORS[unit]
    enable_failures(g)
    _all_healthy(g)
    n = len(g.statustexts)
    assert inject(g, unit, GARBAGE) == ACCEPTED
    t0 = g.sim_time()
    t_clear = g.wait_until(lambda: not health(g) & bit and health_time(g), 5.0, f"{name} garbage detected")
    wait_text(g, n, f"{name} failed: implausible data", 5.0, "the garbage STATUSTEXT")
    print(f"{name} GARBAGE: health bit clear after {t_clear - t0:.3f} s")
    assert t_clear - t0 <= DETECT_S
    t_garbage = g.sim_time()
    g.run_for(3.0)  # three seconds of garbage: the bit never comes back, in any SYS_STATUS
    back = [t for t, kind, h in g.timeline if kind == "health" and t >= t_garbage and h & bit]
    assert not back and not health(g) & bit, f"{name} reported healthy during garbage at {back}"
    assert inject(g, unit, OK) == ACCEPTED
    g.wait_until(lambda: health(g) & bit, 5.0, f"{name} healthy after OK")


@pytest.mark.timeout(240)
def test_estimator_recovers_after_gyro_garbage() -> None:
    """Three seconds of garbage gyro on the ground, then OK: the vehicle must become ready to arm again.

    The estimate source hides the samples of a unit SensorHealth calls unhealthy from the EKF, which
    abandons its attitude when the IMU stays missing (the first garbage samples pass the health check)
    and re-aligns when the gyro is back, keeping its biases."""
    vp = start_vehicle()
    with vp:
        g = vp.gcs
        g.wait_ready_to_arm(60.0)
        enable_failures(g)
        assert inject(g, mavlink.FAILURE_UNIT_SENSOR_GYRO, GARBAGE) == ACCEPTED
        g.run_for(3.0)
        assert inject(g, mavlink.FAILURE_UNIT_SENSOR_GYRO, OK) == ACCEPTED
        g.wait_ready_to_arm(40.0)


@pytest.mark.timeout(240)
@pytest.mark.parametrize("unit", [mavlink.FAILURE_UNIT_SENSOR_GYRO, mavlink.FAILURE_UNIT_SENSOR_BARO],
                         ids=["gyro", "baro"])
def test_intermittent_drops_in_and_out(ground: VehicleProcesses, unit: int) -> None:
    """INTERMITTENT: the sensor drops out and comes back (mean 0.5 s each way): over 10 s the health
    bit clears and sets several times, each change announced."""
    g = ground.gcs
    bit, name = SENSORS[unit]
    enable_failures(g)
    _all_healthy(g)
    n = len(g.statustexts)
    t0 = g.sim_time()
    assert inject(g, unit, INTERMITTENT) == ACCEPTED
    g.run_for(10.0)
    t_ok = g.sim_time()
    assert inject(g, unit, OK) == ACCEPTED
    # Every SYS_STATUS (20 Hz simulated) that changed the bit, as the station received them.
    states = [True] + [bool(h & bit) for t, kind, h in g.timeline if kind == "health" and t0 <= t <= t_ok]
    changes = sum(a != b for a, b in zip(states, states[1:]))
    g.wait_until(lambda: health(g) & bit, 5.0, f"{name} healthy after OK")
    texts = [t for _, _, t in texts_after(g, n)]
    failed = sum(f"{name} failed" in t for t in texts)
    recovered = sum(f"{name} recovered" in t for t in texts)
    print(f"{name} INTERMITTENT: {changes} health changes in SYS_STATUS (20 Hz), {failed} failed / {recovered} recovered texts in 10 s")
    # Dropouts are announced when they outlast the unit's timeout (gyro 0.1 s, baro 0.5 s): with a
    # mean of 0.5 s off, about 9 of the gyro's ~10 dropouts in 10 s do, and 3.7 of the baro's
    # (e^-1 of them; when the chain starts depends on the step the command lands on).
    least = 3 if unit == mavlink.FAILURE_UNIT_SENSOR_GYRO else 1
    assert changes >= 2 * least  # each announced dropout clears the bit and sets it again
    assert failed >= least and recovered >= least


# -- 4a. motor failure -------------------------------------------------------------------------------

@pytest.mark.timeout(240)
def test_motor_off_on_the_ground_is_acked_by_the_simulator(ground: VehicleProcesses) -> None:
    g = ground.gcs
    enable_failures(g)
    n = len(g.statustexts)
    assert inject(g, MOTOR, OFF, instance=1) == ACCEPTED
    g.run_for(1.0)
    refused = [t for _, _, t in texts_after(g, n) if "Simulator refused" in t]
    assert not refused, refused  # the autopilot reports a SITL answer other than ACCEPTED
    sitl_log = ground.log_path("sitl").read_text(errors="replace")
    assert "failure motor off instance 1 (motors off: 0001)" in sitl_log, sitl_log[-2000:]
    assert inject(g, MOTOR, OK, instance=0) == ACCEPTED
    g.run_for(0.5)
    assert "failure motor ok instance 0 (motors off: 0000)" in ground.log_path("sitl").read_text(errors="replace")


@pytest.mark.timeout(300)
def test_motor_off_in_hover_the_quad_falls(tmp_path: Path) -> None:
    sim_log = tmp_path / "truth.csv"
    vp = start_vehicle(sim_log=sim_log)
    with vp:
        g = vp.gcs
        enable_failures(g)
        g.takeoff(10.0, timeout_sim=60.0)
        g.run_for(3.0)
        z0 = -g.position_ned()[2]
        assert inject(g, MOTOR, OFF, instance=1) == ACCEPTED
        t_fail = g.sim_time()
        g.run_for(2.0)
    truth = _read_truth(sim_log)
    after = truth[(truth[:, 0] >= t_fail) & (truth[:, 0] <= t_fail + 2.0)]
    assert len(after) > 100
    drop = after[0, 3] - after[:, 3].min()  # model frame: z up
    print(f"motor 1 off at {t_fail:.2f} s, {z0:.1f} m: {drop:.1f} m lost in 2 s")
    assert drop > 3.0, f"a quad with a dead rotor kept its altitude (lost only {drop:.2f} m)"


# -- 3. GPS off in hover: the position-loss failsafe lands it where it is -------------------------------

def _read_truth(path: Path) -> np.ndarray:
    """The simulator's truth log (t, x, y, z model frame: N, W, up; ...) as an array."""
    return np.loadtxt(path, delimiter=",", skiprows=1)


@pytest.mark.timeout(400)
def test_gps_off_in_hover_lands_where_it_was(tmp_path: Path) -> None:
    sim_log = tmp_path / "truth.csv"
    vp = start_vehicle(sim_log=sim_log)
    landed_at: float | None = None
    with vp:
        g = vp.gcs
        enable_failures(g)
        g.takeoff(10.0, timeout_sim=60.0)
        g.run_for(5.0)  # settle in the hold
        assert g.mode == "HOLD", g.mode
        n = len(g.statustexts)
        assert inject(g, mavlink.FAILURE_UNIT_SENSOR_GPS, OFF) == ACCEPTED
        t_off = g.sim_time()
        t_fs, _, _ = wait_text(g, n, "position lost", 30.0, "the position-loss failsafe")
        g.wait_until(lambda: g.mode == "LAND", 5.0, "mode LAND")
        try:
            landed_at = g.wait_landed(90.0, disarmed=True)
        except TimeoutError:
            pass  # measured below from the truth; the assertion says what happened
        texts = [t for _, _, t in texts_after(g, n)]
    truth = _read_truth(sim_log)
    t, xy, z = truth[:, 0], truth[:, 1:3], truth[:, 3]
    at_loss = xy[np.searchsorted(t, t_off)]
    after = t >= t_off
    first_contact = np.flatnonzero(after & (z < 0.2))
    assert first_contact.size, "never came down"
    k = first_contact[0]
    touchdown = float(np.hypot(*(xy[k] - at_loss)))
    speed = float(np.hypot(*truth[k, 7:9]))
    climb_after = float(z[k:].max())
    wander = float(np.hypot(*(xy[after] - at_loss).T).max())
    print(f"GPS off at {t_off:.1f} s; failsafe after {t_fs - t_off:.2f} s; first contact after {t[k] - t_off:.1f} s, "
          f"{touchdown:.2f} m from where GPS was lost, at {speed:.2f} m/s; highest after contact {climb_after:.2f} m; "
          f"farthest {wander:.1f} m; landed+disarmed at {landed_at}; texts {texts[:12]}")
    assert t_fs - t_off <= 10.0
    assert touchdown <= 10.0, f"touched down {touchdown:.1f} m from where GPS was lost"
    assert climb_after < 1.0 and wander <= 10.0, f"no fly-away: rose to {climb_after:.1f} m, went {wander:.1f} m"
    assert landed_at is not None, "touchdown not detected: still armed"


# -- 5. MAVSDK's Failure plugin ----------------------------------------------------------------------

def _free_udp_port() -> int:
    import socket
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.timeout(300)
def test_mavsdk_failure_plugin() -> None:
    pytest.importorskip("mavsdk.asyncio")
    port = _free_udp_port()
    vp = VehicleProcesses(speedup=1.0, default_links=False, announce=None, ready_timeout=60.0,
                          out=[f"udpout:127.0.0.1:{port}"])
    with vp.start():
        cmd = [sys.executable, str(CLIENT_SCRIPTS / "mavsdk_failure.py"), "--url", f"udpin://127.0.0.1:{port}",
               "--sysid", str(vp.sysid), "--timeout", "60"]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=240)
        out = proc.stdout + proc.stderr
        events = [json.loads(line[3:]) for line in proc.stdout.splitlines() if line.startswith("@@ ")]
        by_name = {e["event"]: e for e in events}
        assert proc.returncode == 0, f"mavsdk_failure.py failed:\n{out[-4000:]}"
        # refused while SYS_FAILURE_EN = 0: by MAVSDK itself if its own read of the parameter was
        # done (DISABLED), else by the vehicle (DENIED)
        assert by_name["disabled"]["result"] in ("DISABLED", "DENIED")
        assert by_name["param"]["SYS_FAILURE_EN"] == 1
        print("MAVSDK events:", [(e["event"], e.get("result"), e.get("seconds")) for e in events])
        assert by_name["injected"]["result"] == "SUCCESS"
        lost = by_name["gps_lost"]
        assert lost["global_position_ok"] is False and lost["seconds"] <= 10.0
        assert by_name["restored"]["result"] == "SUCCESS"
        assert by_name["gps_back"]["global_position_ok"] is True
        texts = [t for _, _, t in vp.gcs.statustexts]
        assert any("GPS failed" in t for t in texts) and any("GPS regained" in t for t in texts), texts


# -- the health monitor against the simulator's own sensor models (in process, no sockets) ------------

def _suite_and_health(seed: int = 1):
    from autopilot.estimation.sensor_health import SensorHealth
    from quadcore.frames import DEFAULT_HOME
    from sitl.sensors.suite import SensorParams, SensorSuite

    return SensorSuite(SensorParams.defaults(), np.random.SeedSequence(seed), DEFAULT_HOME, 4000), SensorHealth()


def _hover_truth(t: float, climb: float = 0.0) -> np.ndarray:
    from quadcore.wire import sim_layout as L

    truth = np.zeros(L.TRUTH_SIZE)
    truth[L.TRUTH_Q] = 1.0
    truth[L.TRUTH_POS + 2] = -climb * t  # NED: up is negative down
    truth[L.TRUTH_VEL + 2] = -climb
    truth[L.TRUTH_SF + 2] = -9.80665
    return truth


@pytest.mark.parametrize("unit", [0, 1, 2, 3], ids=["gyro", "accel", "mag", "baro"])
def test_health_monitor_sees_garbage_at_once_and_throughout(unit: int) -> None:
    suite, h = _suite_and_health()
    bit = SENSORS[unit][0]
    k = 0
    for k in range(250 * 5):
        h.update(k * 4000, *suite.sample(k * 4000, _hover_truth(k * 0.004)))
    assert h.bits & ALL_SENSOR_BITS == ALL_SENSOR_BITS and h.drain_events() == []
    suite.inject(unit, GARBAGE, 1)
    states = []
    for k in range(k + 1, k + 1 + 250 * 5):
        h.update(k * 4000, *suite.sample(k * 4000, _hover_truth(k * 0.004)))
        states.append(bool(h.bits & bit))
    assert not any(states[2:]), f"healthy in {sum(states)} of {len(states)} garbage periods"
    assert h.bits & (ALL_SENSOR_BITS & ~bit) == ALL_SENSOR_BITS & ~bit
    name = SENSORS[unit][1]
    assert (mavlink.MAV_SEVERITY_CRITICAL, f"{name} failed: implausible data") in h.drain_events()
    suite.inject(unit, OK, 1)
    for k in range(k + 1, k + 1 + 250):
        h.update(k * 4000, *suite.sample(k * 4000, _hover_truth(k * 0.004)))
    assert h.bits & bit and h.drain_events() == [(mavlink.MAV_SEVERITY_NOTICE, f"{name} recovered")]


def test_health_monitor_no_false_alarm_in_a_fast_climb() -> None:
    """Default noise, 5 m/s climb for 60 s: the range and pressure-step checks never fire."""
    suite, h = _suite_and_health(seed=7)
    for k in range(250 * 60):
        h.update(k * 4000, *suite.sample(k * 4000, _hover_truth(k * 0.004, climb=5.0)))
        if k > 250:
            assert h.bits & ALL_SENSOR_BITS == ALL_SENSOR_BITS, (k, h.failure())
    assert h.drain_events() == []


@pytest.mark.parametrize("gps_hz", [5.0, 1.0])
def test_health_monitor_gps_loss_within_three_intervals(gps_hz: float) -> None:
    from sitl.sensors.suite import SensorParams, SensorSuite
    from autopilot.estimation.sensor_health import SensorHealth
    from quadcore.frames import DEFAULT_HOME

    params = SensorParams.from_sim_params({"SIM_GPS1_HZ": gps_hz})
    suite, h = SensorSuite(params, np.random.SeedSequence(3), DEFAULT_HOME, 4000), SensorHealth()
    gps_bit = SENSORS[mavlink.FAILURE_UNIT_SENSOR_GPS][0]
    k = 0
    for k in range(250 * 20):  # 20 s at the receiver's rate: never late
        h.update(k * 4000, *suite.sample(k * 4000, _hover_truth(k * 0.004)))
        if k > 250 * 3:
            assert h.bits & gps_bit, k
    suite.inject(mavlink.FAILURE_UNIT_SENSOR_GPS, OFF, 1)
    k0 = k
    while h.bits & gps_bit:
        k += 1
        h.update(k * 4000, *suite.sample(k * 4000, _hover_truth(k * 0.004)))
    assert (k - k0) * 0.004 <= 3.0 / gps_hz + 0.01


def test_first_garbage_baro_sample_stays_out_of_the_realignment() -> None:
    """Gyro GARBAGE makes the EKF drop its attitude; baro GARBAGE starting while it re-aligns must not
    get its first sample (implausible, but one is not yet a failure) into the alignment's pressure
    average: the height would start far off with a tight variance and every good baro sample after
    it would be rejected (the baro then reported inconsistent)."""
    from autopilot.estimation.params import EkfParams
    from autopilot.estimation.sensor_health import HealthLimits
    from autopilot.estimation.source import SOURCE_EKF, EstimateSource
    from quadcore.frames import DEFAULT_HOME
    from quadcore.wire.simlink import SimFrame

    suite, _ = _suite_and_health(3)
    src = EstimateSource(EkfParams(), SOURCE_EKF, 9.80665, lambda frame, g: None)
    src.set_home(DEFAULT_HOME)
    baro = SENSORS[mavlink.FAILURE_UNIT_SENSOR_BARO][0]
    reject_s = HealthLimits().reject_s
    k, est = 0, None

    def run(seconds: float) -> None:
        nonlocal k, est
        for k in range(k + 1, k + 1 + int(round(seconds / 0.004))):
            truth = _hover_truth(k * 0.004)
            est = src.update(SimFrame(k * 4000, *suite.sample(k * 4000, truth), truth))

    run(10.0)
    assert src.status.attitude_valid and src.health.bits & ALL_SENSOR_BITS == ALL_SENSOR_BITS
    suite.inject(mavlink.FAILURE_UNIT_SENSOR_GYRO, GARBAGE, 1)
    run(1.0)
    assert not src.status.attitude_valid, "the garbage gyro made the filter drop its attitude"
    suite.inject(mavlink.FAILURE_UNIT_SENSOR_GYRO, OK, 1)
    run(0.2)  # the gyro is trusted again after its 0.1 s window: the 0.5 s alignment average has begun
    assert not src.status.attitude_valid
    suite.inject(mavlink.FAILURE_UNIT_SENSOR_BARO, GARBAGE, 1)
    run(1.0)
    assert src.status.attitude_valid, "re-aligned during the baro garbage"
    suite.inject(mavlink.FAILURE_UNIT_SENSOR_BARO, OK, 1)
    run(1.0 + reject_s)  # long enough for a baro the filter keeps rejecting to be called inconsistent
    ratio, height = src.ekf.test_ratios[1], est.xi[2]
    print(f"baro back for {1.0 + reject_s:.1f} s: test ratio {ratio:.2f}, height {height:.2f} m")
    assert 0.0 < ratio < 1.0, "the baro is fused again"
    assert src.health.bits & baro, src.health.failure()
    assert abs(height) < 1.0
