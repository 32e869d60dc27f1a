"""The autopilot process (``python -m autopilot``): its links, the simulator link, telemetry and main loop.

Unit tests drive the pieces on real loopback sockets with the real flight controller (no mocks):
the geodetic fast path against pymap3d, the link layer's framing, and the telemetry schedule on
simulated time (the simulator link's codec and SimLink: tests/test_simlink_codec.py).

Process tests start the real SITL (``python -m sitl --instance K --speedup 0``) and the autopilot
(``python -m autopilot --instance K --no-default-links --out udpout:127.0.0.1:PORT``) as
subprocesses and look at the vehicle as a ground station does, with pymavlink listening on PORT.
Every process a test starts is stopped in a fixture or ``finally``; an instance K >= 60 is chosen
per test whose ports are free, so the file runs beside other tests.
"""

from __future__ import annotations

import math
import os
import selectors
import signal
import socket
import struct
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil

from autopilot.cli import main as cli_main
from autopilot.estimation.estimate import Estimate
from autopilot.flight import FlightController, FlightMode
from autopilot.mavlink.links import (
    LinkSet,
    TcpClientLink,
    TcpServerLink,
    UdpLink,
    default_endpoints,
    open_link,
    parse_endpoint,
)
from autopilot.mavlink.modes import Profile, px4_custom_mode
from autopilot.mavlink.telemetry import (
    DEFAULT_INTERVALS_US,
    PX4_FLIGHT_SW_VERSION,
    SENSORS_PRESENT,
    LocalGeodetic,
    ProtocolVersionMessage,
    Telemetry,
)
from autopilot.safety.battery_monitor import BatteryMonitor
from quadcore.frames import DEFAULT_HOME, GeoOrigin
from quadcore.wire import sim_layout as L
from sitl.battery import BatteryParams, BatteryState, open_circuit_voltage
from sitl.battery import step as battery_step
from tests.test_simlink_codec import FakeSitl, rest_period

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402 - the dialect the vehicle speaks
from quadsim.launcher import reserve_instance

ROOT = Path(__file__).resolve().parents[1]
PYTHON = sys.executable
READY_TIMEOUT_S = 150.0
"""Wall seconds for a SITL + autopilot pair to be flying-ready (numba compiles on a cold cache)."""
HEALTHY = SENSORS_PRESENT | mavlink.MAV_SYS_STATUS_GEOFENCE  # every present sensor healthy, PREARM_CHECK
# included; GEOFENCE in health only (no fence, so no breach: MAVProxy's fence module reads the bit)
SENSOR_BITS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
               | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_GPS)  # fmt: skip
PX4_HOLD = px4_custom_mode(4, 3)

pytestmark = pytest.mark.timeout(600)


# ============================================================================ unit: simulator link


def test_local_geodetic_matches_pymap3d():
    rng = np.random.default_rng(3)
    for home in (DEFAULT_HOME, GeoOrigin(78.2, 15.6, 10.0), GeoOrigin(-0.5, -179.9, 3500.0)):
        fast = LocalGeodetic(home)
        for _ in range(100):
            ned = np.array([*rng.uniform(-5000, 5000, 2), rng.uniform(-1000, 50)])
            lat, lon, alt = fast.to_geodetic(ned)
            ref = home.to_geodetic(ned)
            assert abs(lat - ref[0]) < 1e-10 and abs((lon - ref[1] + 180) % 360 - 180) < 1e-10
            assert abs(alt - ref[2]) < 1e-6


# ============================================================================ unit: links


def test_parse_endpoint_forms_and_errors():
    assert str(parse_endpoint("udpout:127.0.0.1:14550")) == "udpout:127.0.0.1:14550"
    assert parse_endpoint("udp:0.0.0.0:14551").scheme == "udpin"  # pymavlink's default direction
    assert parse_endpoint("tcpin://localhost:5760") == parse_endpoint("tcpin:localhost:5760")
    assert [str(e) for e in default_endpoints(3)] == ["udpout:127.0.0.1:14550", "udpout:127.0.0.1:14543"]
    for bad, why in (("serial:/dev/x", "expected"), ("udpout:host", "expected"), ("tcp:h:http", "not a number"),
                     ("udpin:h:70000", "outside")):  # fmt: skip
        with pytest.raises(ValueError, match=why):
            parse_endpoint(bad)


def _udp_peer() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(2.0)
    return s


def test_broadcast_packs_once_with_per_link_sequence_numbers():
    peers = [_udp_peer() for _ in range(3)]
    sel = selectors.DefaultSelector()
    links = LinkSet([open_link(f"udpout:127.0.0.1:{p.getsockname()[1]}", 61) for p in peers], sel)
    try:
        links.links[1].mav.seq = 200  # links count their own packets
        for i in range(3):
            links.broadcast(mavlink.MAVLink_attitude_message(i, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0))
        for k, peer in enumerate(peers):
            parser = mavlink.MAVLink(None)
            msgs = [parser.parse_buffer(peer.recv(1000))[0] for _ in range(3)]  # CRC checked by pymavlink
            assert [m.time_boot_ms for m in msgs] == [0, 1, 2]
            start = 200 if k == 1 else 0
            assert [m.get_seq() for m in msgs] == [start, start + 1, start + 2]
            assert all(m.get_srcSystem() == 61 and m.get_srcComponent() == 1 for m in msgs)
            assert msgs[0].get_msgbuf()[0] == 0xFD  # MAVLink 2
    finally:
        links.close()
        for p in peers:
            p.close()


def test_udp_links_receive_count_malformed_and_learn_peers():
    gcs = _udp_peer()
    out = open_link(f"udpout:127.0.0.1:{gcs.getsockname()[1]}", 61)
    listen = open_link("udpin:127.0.0.1:0", 61)
    assert isinstance(out, UdpLink) and isinstance(listen, UdpLink)
    try:
        gcs_mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        hb = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, 8, 0, 0, 0, 3).pack(gcs_mav)
        out.send(mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3))
        _, vehicle_addr = gcs.recvfrom(1000)  # the GCS answers where the vehicle's packets come from
        assert vehicle_addr == out.local_address
        for data in (hb, b"\xfd\x09garbage", hb[:-3]):  # good, bad prefix / length, cut frame
            gcs.sendto(data, vehicle_addr)
        time.sleep(0.05)
        msgs = out.read(out.sockets()[0])
        assert [m.get_type() for m in msgs] == ["HEARTBEAT"]
        assert out.stats.malformed == 2 and out.stats.received == 1
        out.note_heartbeat(msgs[0], 12.5)
        assert out.last_gcs_heartbeat == 12.5 and out.gcs_systems == {255: 12.5}
        # udpin: silent until a peer speaks, then answers it.
        listen.send(mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3))
        assert listen.stats.sent == 0
        gcs.sendto(hb, listen.local_address)
        time.sleep(0.05)
        assert [m.get_type() for m in listen.read(listen.sockets()[0])] == ["HEARTBEAT"]
        listen.send(mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3))
        assert mavlink.MAVLink(None).parse_buffer(gcs.recv(1000))[0].get_type() == "HEARTBEAT"
    finally:
        out.close()
        listen.close()
        gcs.close()


def test_tcp_server_and_client_links():
    sel = selectors.DefaultSelector()
    server = open_link("tcpin:127.0.0.1:0", 61)
    assert isinstance(server, TcpServerLink)
    port = server.local_address[1]
    client = open_link(f"tcp:127.0.0.1:{port}", 250)
    assert isinstance(client, TcpClientLink)
    links = LinkSet([server, client], sel)
    try:
        deadline = time.monotonic() + 3.0
        got_server, got_client = [], []
        client.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
        while time.monotonic() < deadline and not (got_server and got_client):
            links.tick(time.monotonic())
            if client.connected and server.clients and not got_client:
                server.send(mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3))
            client.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
            for key, _ in sel.select(0.05):
                (got_server if key.data is server else got_client).extend(links.read(key.fileobj, key.data))
        assert got_server and got_server[0].get_srcSystem() == 250
        assert got_client and got_client[0].get_srcSystem() == 61 and got_client[0].type == 2
    finally:
        links.close()


# ============================================================================ unit: telemetry


class _Recorder:
    def __init__(self) -> None:
        self.msgs: list = []

    def __call__(self, msg, link=None) -> None:
        self.msgs.append(msg)


def _fly_telemetry(seconds: float, healthy=lambda: True, home=DEFAULT_HOME, period_us: int = 4000,
                   speedup: float = 1.0):  # fmt: skip
    """The telemetry of a vehicle at rest, driven the way the app drives it (tick per state, wall_tick
    between), with a wall clock running ``speedup`` times slower than simulated time; the simulator's
    default pack reports at rest (avionics current only) every 100 ms, as the SITL sends it."""
    wall = [1000.0]
    fc = FlightController()
    rec = _Recorder()
    monitor = BatteryMonitor()
    tel = Telemetry(fc, rec, rec, 61, sim_healthy=healthy, clock=lambda: wall[0], battery=monitor)
    z = np.zeros(3)
    if home is not None:
        fc.set_home(home)
    pack, batt = BatteryState.full(BatteryParams()), np.zeros(L.BATT_SIZE)
    for k in range(int(round(seconds * 1e6 / period_us))):
        t_us = k * period_us
        wall[0] = 1000.0 + t_us * 1e-6 / speedup
        if t_us % 100_000 == 0:
            pack, r = battery_step(pack, (0.0,) * 4, 0.1 if t_us else 0.0, BatteryParams())
            batt[:] = (r.voltage_v, r.current_a, r.consumed_mah, r.remaining, r.temperature_c, 3, pack.energy_j)
            monitor.update(batt, fc.armed, t_us * 1e-6)
        w = fc.step(Estimate(t_us * 1e-6, z, z, z, z, z))
        tel.tick(t_us, w)
        tel.wall_tick()
    return fc, tel, rec


def test_streams_fire_on_simulated_time_at_default_rates():
    _, tel, rec = _fly_telemetry(10.0)
    counts = Counter(m.get_type() for m in rec.msgs)
    # t = 0 .. 9.996 s: a stream of interval T fires at 0, T, 2T, ... (HOME_POSITION also once on change).
    expected = {"HEARTBEAT": 10, "SYS_STATUS": 10, "ATTITUDE": 200, "LOCAL_POSITION_NED": 100,
                "GLOBAL_POSITION_INT": 100, "GPS_RAW_INT": 50, "HOME_POSITION": 5 + 1, "EXTENDED_SYS_STATE": 20,
                "VFR_HUD": 40, "MISSION_CURRENT": 10, "BATTERY_STATUS": 10}  # fmt: skip
    assert {k: counts[k] for k in expected} == expected
    assert counts["POSITION_TARGET_LOCAL_NED"] == 0  # only in offboard
    att = [m.time_boot_ms for m in rec.msgs if m.get_type() == "ATTITUDE"]
    # The first control step at or after each multiple of 50 ms: 12 or 13 steps of 4 ms apart.
    assert att == [math.ceil(50 * i / 4) * 4 for i in range(200)]


def test_telemetry_is_the_same_at_any_speedup():
    """Real time, 3x and 100x: the same messages, field for field, in the same order."""
    runs = []
    for speedup in (1.0, 3.0, 100.0):
        _, _, rec = _fly_telemetry(3.0, speedup=speedup)
        runs.append([(m.get_type(), tuple(sorted(m.to_dict().items()))) for m in rec.msgs])
    assert runs[0] == runs[1] == runs[2] and len(runs[0]) == 168


def test_heartbeat_on_the_wall_clock_when_the_simulation_stalls_or_crawls():
    # 10x slower than real time: the 1 Hz (sim) heartbeat would come every 10 s; the wall clock adds one at 2 s.
    _, _, rec = _fly_telemetry(1.0, speedup=0.1)
    assert Counter(m.get_type() for m in rec.msgs)["HEARTBEAT"] == 1 + 4  # t = 0, then every 2 s of 10 s wall
    # Stalled: no tick for a while, wall_tick alone sends HEARTBEAT + SYS_STATUS once a second.
    wall = [0.0]
    fc = FlightController()
    rec = _Recorder()
    tel = Telemetry(fc, rec, rec, 61, sim_healthy=lambda: False, clock=lambda: wall[0])
    for i in range(1000):
        wall[0] = i * 0.005
        tel.wall_tick()
    counts = Counter(m.get_type() for m in rec.msgs)
    assert counts == {"HEARTBEAT": 5, "SYS_STATUS": 5}  # 0, 1, 2, 3, 4 s of 5 s


def test_health_bits_follow_simulator_and_home():
    healthy = [False]
    fc, tel, rec = _fly_telemetry(1.0, healthy=lambda: healthy[0], home=None)
    status = tel.sys_status()
    assert status.onboard_control_sensors_present == status.onboard_control_sensors_enabled == 304151599
    assert status.onboard_control_sensors_health == mavlink.MAV_SYS_STATUS_SENSOR_BATTERY | mavlink.MAV_SYS_STATUS_GEOFENCE
    assert tel.heartbeat().system_status == mavlink.MAV_STATE_CRITICAL
    healthy[0] = True
    bits = tel.sys_status().onboard_control_sensors_health
    assert bits & mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO and not bits & mavlink.MAV_SYS_STATUS_SENSOR_GPS
    assert not bits & mavlink.MAV_SYS_STATUS_PREARM_CHECK  # no home yet: not ready to arm
    assert tel.gps_raw_int().fix_type == mavlink.GPS_FIX_TYPE_NO_GPS and tel.global_position_int() is None  # no receiver sample yet
    fc.set_home(DEFAULT_HOME)
    assert tel.sys_status().onboard_control_sensors_health == HEALTHY
    hb = tel.heartbeat()
    assert (hb.type, hb.autopilot, hb.custom_mode, hb.system_status) == (2, 12, PX4_HOLD, mavlink.MAV_STATE_STANDBY)
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and not hb.base_mode & 128


def test_set_interval_and_request_semantics():
    fc, tel, rec = _fly_telemetry(1.0)
    att = mavlink.MAVLINK_MSG_ID_ATTITUDE
    assert tel.set_interval(att, 200_000) == mavlink.MAV_RESULT_ACCEPTED and tel.interval(att) == 200_000
    assert tel.set_interval(att, -1) == mavlink.MAV_RESULT_ACCEPTED and tel.interval(att) == -1
    assert tel.set_interval(att, 0) == mavlink.MAV_RESULT_ACCEPTED and tel.interval(att) == 50_000
    assert tel.set_interval(mavlink.MAVLINK_MSG_ID_SCALED_IMU2, 10_000) == mavlink.MAV_RESULT_DENIED
    assert tel.set_interval(att, -5) == mavlink.MAV_RESULT_DENIED
    assert tel.interval(mavlink.MAVLINK_MSG_ID_SYSTEM_TIME) == -1  # available, off by default
    rec.msgs.clear()
    assert tel.request(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, "link") == mavlink.MAV_RESULT_ACCEPTED
    (ver,) = rec.msgs
    assert ver.flight_sw_version == PX4_FLIGHT_SW_VERSION
    for bit in ("MISSION_INT", "COMMAND_INT", "MAVLINK2", "PARAM_ENCODE_BYTEWISE", "SET_POSITION_TARGET_LOCAL_NED"):
        assert ver.capabilities & getattr(mavlink, "MAV_PROTOCOL_CAPABILITY_" + bit), bit
    assert not ver.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    assert tel.request(mavlink.MAVLINK_MSG_ID_MESSAGE_INTERVAL, "link", att) == mavlink.MAV_RESULT_ACCEPTED
    assert (rec.msgs[-1].message_id, rec.msgs[-1].interval_us) == (att, 50_000)
    assert tel.request(mavlink.MAVLINK_MSG_ID_HOME_POSITION, "link") == mavlink.MAV_RESULT_ACCEPTED
    assert rec.msgs[-1].latitude == round(DEFAULT_HOME.lat * 1e7)
    assert tel.request(300, "link") == mavlink.MAV_RESULT_ACCEPTED and rec.msgs[-1].max_version == 200
    for unsupported in (435, 395, 397, mavlink.MAVLINK_MSG_ID_SCALED_IMU2):
        assert tel.request(unsupported, "link") == mavlink.MAV_RESULT_UNSUPPORTED
    _, no_home, _ = _fly_telemetry(0.1, home=None)
    assert no_home.request(mavlink.MAVLINK_MSG_ID_HOME_POSITION, "link") == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    generic = Telemetry(fc, rec, rec, 61, profile=Profile.GENERIC).autopilot_version()
    assert generic.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST


def test_protocol_version_frame_decodes():
    """PROTOCOL_VERSION (not in pymavlink 2.4.50) is framed with CRC extra 217 as common.xml defines."""
    mav = mavlink.MAVLink(None, srcSystem=61, srcComponent=1)
    buf = ProtocolVersionMessage(200, 100, 200).pack(mav)
    assert buf[0] == 0xFD and buf[7] | buf[8] << 8 | buf[9] << 16 == 300
    crc = mavlink.x25crc(buf[1:-2])
    crc.accumulate(bytes((217,)))
    assert buf[-2] | buf[-1] << 8 == crc.crc
    assert int.from_bytes(buf[10:12], "little") == 200


def test_events_battery_and_offboard_target():
    fc, tel, rec = _fly_telemetry(0.5)
    rec.msgs.clear()
    z = np.zeros(3)
    assert fc.arm().result == 0
    t_us = 500_000
    w = fc.step(Estimate(t_us * 1e-6, z, z, z, z, z))
    tel.tick(t_us, w)
    hb = [m for m in rec.msgs if m.get_type() == "HEARTBEAT"]
    assert hb and hb[0].base_mode & 128 and hb[0].system_status == mavlink.MAV_STATE_ACTIVE  # at once, not at 1 Hz
    # Battery: the simulator's report (a full 3S pack at rest: 12.6 V less 0.5 A through 0.04 ohm).
    status = tel.battery_status()
    assert status.voltages[:4] == [4193, 4193, 4193, 65535] and status.voltages_ext == [0, 0, 0, 0]
    assert status.current_battery == 50 and status.battery_remaining == 100
    assert status.charge_state == mavlink.MAV_BATTERY_CHARGE_STATE_OK and status.time_remaining == 0  # no estimate yet
    sys_status = tel.sys_status()
    assert (sys_status.voltage_battery, sys_status.current_battery, sys_status.battery_remaining) == (12580, 50, 100)
    # A critical report: charge_state, the battery health bit clears, and not ready to arm.
    tel.battery.update(np.array([10.5, 14.0, 2820.0, 0.06, 30.0, 3, 1e5]), False, 0.6)
    status, bits = tel.battery_status(), tel.sys_status().onboard_control_sensors_health
    assert status.charge_state == mavlink.MAV_BATTERY_CHARGE_STATE_CRITICAL and status.battery_remaining == 6
    assert status.current_consumed == 2820 and status.energy_consumed == 1000 and status.temperature == 3000
    assert not bits & mavlink.MAV_SYS_STATUS_SENSOR_BATTERY and not bits & mavlink.MAV_SYS_STATUS_PREARM_CHECK
    assert tel.battery.arming_refusal() == "battery critical: 6% left (below 7%)"
    fc.offboard_setpoint(np.array([1.0, 2.0, -3.0]), None, None, time.monotonic())
    assert fc.set_mode(FlightMode.OFFBOARD).result == 0
    target = tel.position_target_local_ned()
    assert (target.x, target.y, target.z) == pytest.approx((1.0, 2.0, -3.0))


def test_cli_rejects_bad_arguments(capsys):
    assert cli_main(["--instance", "-1"]) == 2
    assert cli_main(["--out", "serial:/dev/ttyS0"]) == 2
    assert cli_main(["--autopilot", "ardupilot"]) == 2
    assert cli_main(["--no-default-links"]) == 2
    err = capsys.readouterr().err
    assert "instance must be 0..254" in err and "udpout:HOST:PORT" in err and "unknown autopilot profile" in err
    assert "leaves no ground-station link" in err


# ============================================================================ the app, in process


def test_app_wiring_in_process(tmp_path):
    """AutopilotApp's loop in a thread between a fake SITL and a raw UDP ground station: lockstep
    answers, dispatch (parameters, PING, ignored and malformed traffic) and the parameter routing."""
    from autopilot.app import AppConfig, AutopilotApp
    import threading

    sitl = FakeSitl()
    gcs = _udp_peer()
    config = AppConfig(instance=200, endpoints=(parse_endpoint(f"udpout:127.0.0.1:{gcs.getsockname()[1]}"),),
                       state_dir=tmp_path / "state", sim_port=sitl.port)  # fmt: skip
    app = AutopilotApp(config)
    thread = threading.Thread(target=app.run, daemon=True)
    thread.start()
    gmav = mavlink.MAVLink(None, srcSystem=250, srcComponent=190)
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True

    def gcs_messages(until, timeout=5.0):
        deadline, got = time.monotonic() + timeout, []
        while time.monotonic() < deadline:
            try:
                data, addr = gcs.recvfrom(65535)
            except socket.timeout:
                continue
            got.extend(m for m in parser.parse_buffer(data) or [] if m.get_type() != "BAD_DATA")
            if until(got):
                return got, addr
        raise AssertionError(f"ground station: timed out; got {Counter(m.get_type() for m in got)}")

    try:
        data, ap_sim_addr = sitl.sock.recvfrom(65535)  # the hello HEARTBEAT: the autopilot introduces itself
        sitl.send(sitl.enc.heartbeat_origin(0, DEFAULT_HOME), ap_sim_addr)
        for step in range(3):
            sitl.send(rest_period(sitl.enc, step * 4000), ap_sim_addr)
            while True:
                answers = [m for m in sitl.receive() if type(m).__name__ == "ActuatorControls"]
                if answers:
                    break
            assert answers[0].time_usec == step * 4000 and answers[0].controls == (0.0, 0.0, 0.0, 0.0)
        _, ap_gcs_addr = gcs_messages(lambda got: any(m.get_type() == "HOME_POSITION" for m in got))
        sysid = config.sysid
        out = [
            mavlink.MAVLink_ping_message(123, 7, 0, 0),
            mavlink.MAVLink_request_data_stream_message(sysid, 1, 0, 4, 1),  # MAVProxy's: ignored
            mavlink.MAVLink_param_set_message(sysid, 1, b"MPC_XY_CRUISE", 4.5, 9),
            mavlink.MAVLink_param_set_message(sysid + 1, 1, b"MPC_XY_CRUISE", 9.0, 9),  # another vehicle's
            mavlink.MAVLink_param_set_message(sysid, 1, b"SIM_WIND_SPD", 2.5, 9),
        ]
        for m in out:
            gcs.sendto(m.pack(gmav), ap_gcs_addr)
            gmav.seq = (gmav.seq + 1) & 0xFF
        gcs.sendto(b"\xfd\x05not mavlink at all", ap_gcs_addr)
        got, _ = gcs_messages(lambda got: sum(m.get_type() == "PARAM_VALUE" for m in got) >= 2
                              and any(m.get_type() == "PING" for m in got))  # fmt: skip
        ping = next(m for m in got if m.get_type() == "PING")
        assert (ping.seq, ping.time_usec, ping.target_system, ping.target_component) == (7, 123, 250, 190)
        values = {m.param_id: m.param_value for m in got if m.get_type() == "PARAM_VALUE"}
        assert values == {"MPC_XY_CRUISE": 4.5, "SIM_WIND_SPD": 2.5}
        relayed = []
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and not relayed:
            relayed = [m for m in sitl.receive() if getattr(m, "name", "") == "SIM_WIND_SPD" and m.value == 2.5]
        assert relayed and relayed[0].target_component == 25  # to the SITL (sysid N+1, compid 25)
    finally:
        app.request_stop()
        thread.join(10)
        gcs.close()
        sitl.close()
    assert not thread.is_alive()
    assert app.flight.settings.cruise_speed == 4.5  # a non-SIM parameter reaches the flight controller
    assert app.store.get("SIM_WIND_SPD") == 2.5 and app.sim.stats.states == 3
    assert app.links.malformed >= 1 and app.ignored >= 1 and app.handler_errors == 0


# ============================================================================ processes


def _port_free(port: int, kind=socket.SOCK_DGRAM) -> bool:
    s = socket.socket(socket.AF_INET, kind)
    try:
        s.bind(("127.0.0.1", port))
        return True
    except OSError:
        return False
    finally:
        s.close()


_used: set[int] = set()


def _pick_instance() -> tuple[int, int]:
    """An instance K >= 60 whose simulator port 4560+K and ground-station port 26000+K are free."""
    start = 60 + (os.getpid() * 7) % 150
    for i in range(190):
        k = 60 + (start - 60 + i) % 190
        if k not in _used and _port_free(4560 + k) and _port_free(26000 + k) and reserve_instance(k):
            _used.add(k)
            return k, 26000 + k
    pytest.skip("no free instance for the process test")


class Proc:
    """A subprocess with its output in a file, stopped by ``stop``."""

    def __init__(self, args: list[str], log: Path) -> None:
        self.log = log
        self._fh = open(log, "wb")
        self.p = subprocess.Popen([PYTHON, *args], cwd=ROOT, stdout=self._fh, stderr=subprocess.STDOUT)

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 15.0) -> int:
        if self.p.poll() is None:
            self.p.send_signal(sig)
            try:
                self.p.wait(timeout)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait(5)
        self._fh.close()
        return self.p.returncode

    def tail(self, n: int = 15) -> str:
        try:
            return "\n".join(self.log.read_text(errors="replace").splitlines()[-n:])
        except OSError:
            return ""


def start_sitl(k: int, tmp: Path, tag: str = "") -> Proc:
    return Proc(["-m", "sitl", "--instance", str(k), "--speedup", "0"], tmp / f"sitl{tag}.log")


def start_autopilot(k: int, port: int, tmp: Path) -> Proc:
    return Proc(["-m", "autopilot", "--instance", str(k), "--no-default-links", "--out", f"udpout:127.0.0.1:{port}",
                 "--state-dir", str(tmp / "state")], tmp / "autopilot.log")  # fmt: skip


class Gcs:
    """A pymavlink ground station listening where the autopilot sends."""

    def __init__(self, port: int, procs: list[Proc]) -> None:
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=250, source_component=190)
        # The vehicle runs at speed-up 0 (~40x): a large receive buffer, so that this pure-Python
        # reader falling behind for a moment does not drop datagrams that rate tests then miss.
        self.conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
        self.procs = procs
        self.sim_ms = -1
        """Simulated time of the newest message that carries one (time_boot_ms)."""
        self.texts: list[str] = []
        """Every STATUSTEXT received."""
        self.attitude_ms: list[int] = []
        """time_boot_ms of every ATTITUDE received."""

    def context(self) -> str:
        return "\n".join(f"--- {p.log.name} ---\n{p.tail()}" for p in self.procs)

    def recv(self, timeout: float = 0.5):
        m = self.conn.recv_match(blocking=True, timeout=timeout)
        if m is None or m.get_type() == "BAD_DATA":
            return m
        if hasattr(m, "time_boot_ms"):
            self.sim_ms = m.time_boot_ms
        if m.get_type() == "STATUSTEXT":
            self.texts.append(m.text)
        elif m.get_type() == "ATTITUDE":
            self.attitude_ms.append(m.time_boot_ms)
        return m

    def wait(self, pred, timeout: float, what: str):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            m = self.recv()
            if m is not None and m.get_type() != "BAD_DATA" and pred(m):
                return m
        raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}\n{self.context()}")

    def wait_ready(self, timeout: float = READY_TIMEOUT_S):
        return self.wait(lambda m: m.get_type() == "SYS_STATUS" and m.onboard_control_sensors_health == HEALTHY,
                         timeout, "SYS_STATUS with every sensor healthy")  # fmt: skip

    def command(self, command: int, *params: float, timeout: float = 10.0):
        """COMMAND_LONG to vehicle K+1 / compid 1; returns (COMMAND_ACK, messages seen meanwhile)."""
        p = list(params) + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(self.sysid, 1, command, 0, *p)
        seen = []
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            m = self.recv()
            if m is None or m.get_type() == "BAD_DATA":
                continue
            seen.append(m)
            if m.get_type() == "COMMAND_ACK" and m.command == command:
                # a requested message may come just after its ACK: keep listening briefly
                end = time.monotonic() + 0.3
                while time.monotonic() < end:
                    extra = self.recv(0.1)
                    if extra is not None:
                        seen.append(extra)
                return m, seen
        raise AssertionError(f"no COMMAND_ACK for command {command}\n{self.context()}")

    def collect(self, sim_seconds: float, timeout: float = 120.0) -> list[tuple[int, object]]:
        """(sim ms, message) for the next ``sim_seconds`` of simulated time."""
        out = []
        self.recv()
        t_end = None
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            m = self.recv()
            if m is None or m.get_type() == "BAD_DATA":
                continue
            if t_end is None and self.sim_ms >= 0:
                t_end = self.sim_ms + sim_seconds * 1000
            out.append((self.sim_ms, m))
            if t_end is not None and self.sim_ms >= t_end:
                return out
        raise AssertionError(f"only {len(out)} messages in {timeout:.0f} s\n{self.context()}")

    def close(self) -> None:
        self.conn.close()


def rates(samples: list[tuple[int, object]]) -> tuple[float, Counter]:
    """(simulated span in s, message counts) between the first and the last ATTITUDE."""
    att = [t for t, m in samples if m.get_type() == "ATTITUDE"]
    t0, t1 = att[0], att[-1]
    counts = Counter(m.get_type() for t, m in samples if t0 < t <= t1)
    return (t1 - t0) / 1000.0, counts


@pytest.fixture(scope="module")
def vehicle(tmp_path_factory):
    """One SITL + autopilot pair (instance K), ready to fly, and a pymavlink ground station."""
    tmp = tmp_path_factory.mktemp("vehicle")
    k, port = _pick_instance()
    sitl = start_sitl(k, tmp)
    ap = start_autopilot(k, port, tmp)
    gcs = Gcs(port, [sitl, ap])
    gcs.sysid = k + 1
    try:
        gcs.wait_ready()
        yield gcs
    finally:
        gcs.close()
        ap_status = ap.stop(signal.SIGTERM)
        sitl.stop()
        assert ap_status == 0, f"autopilot exit status {ap_status} after SIGTERM\n{ap.tail()}"


def test_heartbeat_identity(vehicle):
    hb = vehicle.wait(lambda m: m.get_type() == "HEARTBEAT", 10, "HEARTBEAT")
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (vehicle.sysid, 1)
    assert (hb.type, hb.autopilot) == (mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4)
    assert hb.custom_mode == PX4_HOLD and hb.base_mode == 29  # CUSTOM_MODE | STABILIZE | GUIDED | AUTO, disarmed
    assert hb.system_status == mavlink.MAV_STATE_STANDBY
    assert hb.get_msgbuf()[0] == 0xFD  # MAVLink 2


def test_default_stream_rates_over_simulated_time(vehicle):
    span, counts = rates(vehicle.collect(30.0))
    assert span >= 29.0
    for name, interval_us in DEFAULT_INTERVALS_US.items():
        if interval_us <= 0 or name == mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED:
            continue
        kind = mavlink.mavlink_map[name].msgname
        expected = span * 1e6 / interval_us
        assert abs(counts[kind] - expected) <= 1 + 0.02 * expected, (kind, counts[kind], expected)
    assert counts["POSITION_TARGET_LOCAL_NED"] == 0 and counts["STATUSTEXT"] == 0


def test_set_message_interval_changes_a_rate(vehicle):
    att, bat = mavlink.MAVLINK_MSG_ID_ATTITUDE, mavlink.MAVLINK_MSG_ID_BATTERY_STATUS
    try:
        ack, _ = vehicle.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, att, 100_000)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        ack, _ = vehicle.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, bat, -1)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        span, counts = rates(vehicle.collect(20.0))
        assert abs(counts["ATTITUDE"] / span - 10.0) < 0.3 and counts["BATTERY_STATUS"] == 0
        assert abs(counts["LOCAL_POSITION_NED"] / span - 10.0) < 0.3  # the others keep their rates
        ack, seen = vehicle.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_MESSAGE_INTERVAL, att)
        assert ack.result == 0
        assert any(m.get_type() == "MESSAGE_INTERVAL" and (m.message_id, m.interval_us) == (att, 100_000) for m in seen)
        ack, _ = vehicle.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_SCALED_IMU2, 10_000)
        assert ack.result == mavlink.MAV_RESULT_DENIED
    finally:
        for msg_id in (att, bat):
            ack, _ = vehicle.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 0)  # back to the default
            assert ack.result == 0
    span, counts = rates(vehicle.collect(10.0))
    assert abs(counts["ATTITUDE"] / span - 20.0) < 0.5 and counts["BATTERY_STATUS"] >= 9


def test_autopilot_version_and_other_requests(vehicle):
    for command, params in ((mavlink.MAV_CMD_REQUEST_MESSAGE, (mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,)),
                            (mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, (1,))):  # fmt: skip
        ack, seen = vehicle.command(command, *params)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        (ver,) = [m for m in seen if m.get_type() == "AUTOPILOT_VERSION"]
        assert ver.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
        assert ver.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        # Fence and rally lists are served: QGC's Plan view shows their tabs on these bits.
        assert ver.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
        assert ver.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
        assert ver.flight_sw_version == 0x010F0000 and ver.uid != 0
    ack, seen = vehicle.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION)
    assert ack.result == 0 and any(m.get_type() == "HOME_POSITION" for m in seen)
    ack, _ = vehicle.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 435)  # AVAILABLE_MODES: QGC moves on at once
    assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED


def test_health_home_and_position_once_ready(vehicle):
    samples = vehicle.collect(3.0)
    last = {m.get_type(): m for _, m in samples}
    status = last["SYS_STATUS"]
    assert status.onboard_control_sensors_present == status.onboard_control_sensors_enabled == SENSORS_PRESENT
    assert status.onboard_control_sensors_health == HEALTHY  # MAVSDK: gyro, accel, mag, GPS, armable
    # The simulator's pack at rest (SIM_BATT_VOLTAGE 12.6 V, 3 cells, 3 Ah): its open-circuit voltage at
    # the charge drawn so far (BATTERY_STATUS), less the avionics' 0.5 A through SIM_BATT_RES_OHM, in
    # whole mV a cell (12579 mV when full). Remaining rounded up, as PX4.
    params, batt = BatteryParams(), last["BATTERY_STATUS"]
    remaining = 1.0 - batt.current_consumed / 3000.0
    expected_mv = (open_circuit_voltage(remaining, params) - 0.5 * params.resistance_ohm) * 1000
    assert abs(status.voltage_battery - expected_mv) <= 6 and 12400 < status.voltage_battery <= 12579
    assert status.battery_remaining == batt.battery_remaining == math.ceil(remaining * 100 - 1e-9)
    assert status.current_battery == 50  # SIM_BATT_AVION_A, disarmed
    home = last["HOME_POSITION"]
    assert (home.latitude, home.longitude, home.altitude) == (-353632610, 1491652300, 584000)
    gpi = last["GLOBAL_POSITION_INT"]
    # On the ground at home, as the estimator has it: within the GPS receiver's error (0.5 m = 45e-7 deg).
    assert abs(gpi.lat - home.latitude) <= 45 and abs(gpi.lon - home.longitude) <= 55
    assert abs(gpi.relative_alt) < 100 and abs(gpi.alt - 584000) < 100  # mm
    assert last["GPS_RAW_INT"].fix_type == mavlink.GPS_FIX_TYPE_3D_FIX
    assert last["EXTENDED_SYS_STATE"].landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
    mc = last["MISSION_CURRENT"]
    assert mc.total == 0xFFFF and mc.mission_state == mavlink.MISSION_STATE_NO_MISSION


def _param(vehicle, name: str, timeout: float = 10.0):
    vehicle.conn.mav.param_request_read_send(vehicle.sysid, 1, name.encode(), -1)
    return vehicle.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name, timeout, f"PARAM_VALUE {name}")


def test_sim_parameters_round_trip_through_the_sitl(vehicle):
    # SIM_SPEEDUP is the SITL's command line (--speedup 0), read from it, not overwritten with the stored 1.
    assert _param(vehicle, "SIM_SPEEDUP").param_value == 0.0
    # A trigger: the SITL runs a (zero-magnitude) twist for 100 ms of sim time, then puts SIM_TWIST_TIME
    # back to 0 and says so; the autopilot's copy follows and the ground station is told.
    pv = _param(vehicle, "SIM_TWIST_TIME")
    assert pv.param_value == 0.0
    ptype = pv.param_type
    # Under the PX4 profile an INT32 travels bytewise in the float.
    wire_100 = struct.unpack("<f", struct.pack("<i", 100))[0] if ptype == mavlink.MAV_PARAM_TYPE_INT32 else 100.0
    vehicle.conn.mav.param_set_send(vehicle.sysid, 1, b"SIM_TWIST_TIME", wire_100, ptype)
    seen = []
    deadline = time.monotonic() + 20.0
    while time.monotonic() < deadline and not (len(seen) >= 2 and seen[-1] == 0.0):
        m = vehicle.recv()
        if m is not None and m.get_type() == "PARAM_VALUE" and m.param_id == "SIM_TWIST_TIME":
            seen.append(m.param_value)
    # The PARAM_SET's acknowledgement (100), then the SITL's reset (0) relayed to the ground station.
    assert len(seen) >= 2 and seen[0] == pytest.approx(wire_100) and seen[-1] == 0.0, (seen, vehicle.context())
    assert _param(vehicle, "SIM_TWIST_TIME").param_value == 0.0


def test_simulator_loss_and_recovery(tmp_path):
    """Autopilot first (no SITL): heartbeats, not ready. SITL up: ready. SITL killed: still heartbeating,
    sensors unhealthy. SITL restarted: healthy again, streams back on the new simulated clock."""
    k, port = _pick_instance()
    ap = start_autopilot(k, port, tmp_path)
    procs = [ap]
    gcs = Gcs(port, procs)
    gcs.sysid = k + 1
    sitl = None
    try:
        # 1. No simulator: the vehicle is there (1 Hz wall-clock HEARTBEAT), not healthy, not armable.
        hb = gcs.wait(lambda m: m.get_type() == "HEARTBEAT", 60, "HEARTBEAT without a simulator")
        assert hb.system_status == mavlink.MAV_STATE_CRITICAL and hb.get_srcSystem() == k + 1
        status = gcs.wait(lambda m: m.get_type() == "SYS_STATUS", 5, "SYS_STATUS without a simulator")
        assert status.onboard_control_sensors_present == SENSORS_PRESENT
        assert status.onboard_control_sensors_health & (SENSOR_BITS | mavlink.MAV_SYS_STATUS_PREARM_CHECK) == 0
        # 2. Simulator up.
        sitl = start_sitl(k, tmp_path, "1")
        procs.append(sitl)
        gcs.wait_ready()
        gcs.wait(lambda m: m.get_type() == "ATTITUDE" and m.time_boot_ms > 2000, 60, "ATTITUDE after 2 s of flight")
        # 3. Simulator killed: a STATUSTEXT once, heartbeats on the wall clock, sensors unhealthy.
        sitl.stop(signal.SIGKILL)
        gcs.wait(lambda m: m.get_type() == "STATUSTEXT" and "lost" in m.text, 10, "STATUSTEXT about the lost link")
        t0 = time.monotonic()
        seen = Counter()
        unhealthy = []
        while time.monotonic() - t0 < 4.0:
            m = gcs.recv(0.2)
            if m is None:
                continue
            seen[m.get_type()] += 1
            if m.get_type() == "SYS_STATUS":
                unhealthy.append(m.onboard_control_sensors_health & SENSOR_BITS == 0)
            if m.get_type() == "HEARTBEAT":
                assert m.system_status == mavlink.MAV_STATE_CRITICAL
        assert 3 <= seen["HEARTBEAT"] <= 6, seen
        assert unhealthy and all(unhealthy) and seen["ATTITUDE"] == 0 and seen["STATUSTEXT"] == 0
        # 4. Simulator back (a new process: its clock starts at 0 again).
        texts_before, att_before = len(gcs.texts), len(gcs.attitude_ms)
        sitl = start_sitl(k, tmp_path, "2")
        procs.append(sitl)
        gcs.wait_ready()
        assert any("Simulator link up" in t for t in gcs.texts[texts_before:])
        samples = gcs.collect(5.0)
        assert min(gcs.attitude_ms[att_before:]) < 1000  # the new run's telemetry, from its t = 0
        span, counts = rates(samples)
        assert abs(counts["ATTITUDE"] / span - 20.0) < 1.0
    finally:
        gcs.close()
        status = ap.stop(signal.SIGINT)
        if sitl is not None:
            sitl.stop()
    assert status == 0, f"autopilot exit status {status} after SIGINT\n{ap.tail()}"

