"""The simulator process (quad-sitl) on a real UDP link, driven by a fake autopilot; its truth and faults.

(The codec itself, both ends, is tested in tests/test_simlink_codec.py.)

Every process test starts ``python -m sitl --instance K --speedup 0`` as a subprocess with its own
instance number K (so tests can run side by side) and kills it in a ``finally``.
"""

from __future__ import annotations

import math
import os
import selectors
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from sitl.environment import SIM_PARAMS
from quadcore.frames import euler_ned_from_model
from quadcore.wire import sim_layout as L
from quadcore.wire.simlink import ActuatorControls, LinkDecoder, ParamRequestList, ParamRequestRead, ParamSet
from quadcore.model.quadmodel import QuadModel
from quadcore.model.params import Formulation, ModelOptions, VehicleParams
from sitl.server import ServerConfig, SimServer, motor_failure
from sitl.truth import observe
from quadsim.launcher import reserve_instance

pytestmark = pytest.mark.timeout(180)

PARAMS = VehicleParams()
PERIOD_US = 4000
HOVER = float(np.float32(PARAMS.hover_speed / PARAMS.w_max))  # what a float32 controls[] field carries
_ROOT = Path(__file__).resolve().parents[1]
# Instances 150..254 (ports 4710..4814), away from the low numbers other tests favour. Each start
# probes for a free port and waits for the SITL's start-up line (printed once it has bound) before
# the fake autopilot sends anything, so runs side by side cannot talk to each other's simulator.
_FIRST_INSTANCE, _N_INSTANCES = 150, 105


def _port_free(inst: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        try:
            probe.bind(("127.0.0.1", 4560 + inst))
        except OSError:
            return False
    return True


def free_instance(k: int) -> int:
    """A free instance, starting from one that depends on k and this process (so parallel runs spread out)."""
    start = (os.getpid() * 7 + k * 11) % _N_INSTANCES
    for i in range(_N_INSTANCES):
        inst = _FIRST_INSTANCE + (start + 13 * i) % _N_INSTANCES
        if _port_free(inst) and reserve_instance(inst):
            return inst
    raise RuntimeError("no free simulator port in 4710..4814")


# ---------------------------------------------------------------------------------------- harness


PERIOD_KINDS = ["HIL_SENSOR", "HIL_STATE_QUATERNION", "ATTITUDE", "LOCAL_POSITION_NED"]


@dataclass
class State:
    """One period's datagram as the autopilot sees it."""

    raw: bytes
    time_usec: int
    sensor: mavlink.MAVLink_hil_sensor_message
    hsq: mavlink.MAVLink_hil_state_quaternion_message
    att: mavlink.MAVLink_attitude_message
    pos: mavlink.MAVLink_local_position_ned_message
    gps: mavlink.MAVLink_hil_gps_message | None = None

    @property
    def payloads(self) -> tuple[bytes, ...]:
        """The messages' payloads: the period, bit for bit, without the sequence numbers."""
        out, i = [], 0
        while i < len(self.raw):  # unsigned MAVLink 2 frames: 10 header bytes, payload, 2 CRC bytes
            n = self.raw[i + 1]
            out.append(self.raw[i + 10 : i + 10 + n])
            i += n + 12
        return tuple(out)


@dataclass
class FakeAutopilot:
    """The autopilot's side of the simulator link, at the MAVLink level."""

    inst: int
    sock: socket.socket = field(init=False)
    mav: mavlink.MAVLink = field(init=False)
    params: list = field(default_factory=list)
    heartbeats: int = 0
    origins: list = field(default_factory=list)
    acks: list = field(default_factory=list)

    def __post_init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.mav = mavlink.MAVLink(None, self.inst + 1, 1)
        self.addr = ("127.0.0.1", 4560 + self.inst)

    def close(self) -> None:
        self.sock.close()

    def send(self, msg: mavlink.MAVLink_message) -> None:
        self.sock.sendto(msg.pack(self.mav), self.addr)
        self.mav.seq = (self.mav.seq + 1) % 256

    def send_raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.addr)

    def answer(self, time_usec: int, controls=(HOVER,) * 4, mode: int = 128) -> None:
        self.send(self.mav.hil_actuator_controls_encode(time_usec, list(controls) + [0.0] * 12, mode, 1))

    def recv(self, timeout: float) -> State | None:
        """The next state datagram within timeout (other datagrams are recorded), else None."""
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            self.sock.settimeout(left)
            try:
                data, _ = self.sock.recvfrom(65535)
            except socket.timeout:
                return None
            except ConnectionRefusedError:  # ICMP from a hello sent before the SITL had bound its port
                continue
            msgs = mavlink.MAVLink(None).parse_buffer(data) or []
            kinds = [m.get_type() for m in msgs]
            if kinds[:4] == PERIOD_KINDS and kinds[4:] in ([], ["HIL_GPS"], ["BATTERY_STATUS"],
                                                           ["HIL_GPS", "BATTERY_STATUS"]):
                return State(data, msgs[0].time_usec, *(m for m in msgs if m.get_type() != "BATTERY_STATUS"))
            for m in msgs:
                if m.get_type() == "HEARTBEAT":
                    assert (m.get_srcSystem(), m.get_srcComponent()) == (self.inst + 1, 25)
                    self.heartbeats += 1
                elif m.get_type() == "GPS_GLOBAL_ORIGIN":
                    self.origins.append(m)
                elif m.get_type() == "PARAM_VALUE":
                    self.params.append(m)
                elif m.get_type() == "COMMAND_ACK":
                    self.acks.append(m)

    def connect(self, timeout: float = 90.0) -> State:
        """Say hello until the SITL (possibly still compiling its kernels) sends its first state."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.send(self.mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 3))
            state = self.recv(0.5)
            if state is not None:
                return state
        raise AssertionError("the SITL never answered")

    def fly(self, state: State, n: int, controls=lambda k: (HOVER,) * 4) -> list[State]:
        """n lockstep periods: answer each state, expect the next one exactly one period later."""
        out = []
        for k in range(n):
            self.answer(state.time_usec, controls(k))
            nxt = self.recv(10.0)
            while nxt is not None and nxt.time_usec == state.time_usec:  # re-sent while we were busy
                assert nxt.payloads == state.payloads
                nxt = self.recv(10.0)
            assert nxt is not None, f"no state after answering t = {state.time_usec} us"
            assert nxt.time_usec == state.time_usec + PERIOD_US, (state.time_usec, nxt.time_usec)
            out.append(nxt)
            state = nxt
        return out

    def assert_frozen(self, time_usec: int, wait: float) -> None:
        """For wait seconds no state newer than time_usec arrives (re-sends of it may)."""
        deadline = time.monotonic() + wait
        while (left := deadline - time.monotonic()) > 0:
            s = self.recv(left)
            assert s is None or s.time_usec == time_usec, (time_usec, s.time_usec)

    def wait_param(self, name: str, timeout: float = 5.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for i, m in enumerate(self.params):
                if m.param_id == name:
                    return self.params.pop(i)
            self.recv(0.05)
        raise AssertionError(f"no PARAM_VALUE {name}")


class Sitl:
    """A quad-sitl subprocess; stderr goes to a file so that it can never block on a full pipe."""

    def __init__(self, tmp_path: Path, inst: int, *args: str, speedup: str = "0"):
        self.inst = inst
        self.err_path = tmp_path / f"sitl{inst}.err"
        self._err = open(self.err_path, "w")
        cmd = [sys.executable, "-m", "sitl", "--instance", str(inst), "--speedup", speedup, *args]
        self.proc = subprocess.Popen(cmd, cwd=_ROOT, stdout=subprocess.DEVNULL, stderr=self._err)

    def wait_bound(self, timeout: float = 120.0) -> bool:
        """True once the start-up line is out (the port is bound); False if the process exited."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if "quad-sitl: instance" in self.stderr():
                return True
            if self.proc.poll() is not None:
                return False
            time.sleep(0.05)
        raise AssertionError(f"quad-sitl did not start within {timeout} s: {self.stderr()}")

    def stderr(self) -> str:
        self._err.flush()
        return self.err_path.read_text()

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 20.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        return self.proc.wait(timeout)

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)
        self._err.close()


@pytest.fixture
def sitl_factory(tmp_path):
    """Start SITL processes and fake autopilots; kill and close all of them afterwards."""
    procs: list[Sitl] = []
    aps: list[FakeAutopilot] = []

    def start(k: int, *args: str, speedup: str = "0") -> tuple[Sitl, FakeAutopilot]:
        for _ in range(5):  # another run may take the port between the probe and the bind
            s = Sitl(tmp_path, free_instance(k), *args, speedup=speedup)
            procs.append(s)
            if s.wait_bound():
                break
            assert "cannot bind" in s.stderr(), s.stderr()
        else:
            raise AssertionError("no simulator port could be bound")
        ap = FakeAutopilot(s.inst)
        aps.append(ap)
        return s, ap

    try:
        yield start
    finally:
        for s in procs:
            s.kill()
        for ap in aps:
            ap.close()


# ---------------------------------------------------------------------------------------- process tests


def test_hover_stays_put_in_lockstep(sitl_factory):
    sitl, ap = sitl_factory(0)
    s0 = ap.connect()
    assert s0.time_usec == 0
    assert ap.heartbeats >= 1 and ap.origins, "HEARTBEAT and GPS_GLOBAL_ORIGIN come with the first state"
    o = ap.origins[0]
    assert (o.latitude, o.longitude, o.altitude) == (-353632610, 1491652300, 584000)
    states = ap.fly(s0, 500)  # 2 s of sim time
    assert [s.time_usec for s in states] == [PERIOD_US * (k + 1) for k in range(500)]
    z = np.array([s.pos.z for s in states])
    assert np.max(np.abs(z)) < 1e-6
    assert max(abs(s.pos.x) + abs(s.pos.y) for s in states) < 1e-9
    assert max(abs(s.att.roll) + abs(s.att.pitch) + abs(s.att.yaw) for s in states) < 1e-9
    last = states[-1]
    assert last.att.time_boot_ms == 2000 and last.pos.time_boot_ms == 2000
    assert last.sensor.time_usec == last.hsq.time_usec == 2_000_000
    # Truth: specific force in FRD (0, 0, -g) in hover, in mG; level; at home.
    assert (last.hsq.xacc, last.hsq.yacc, last.hsq.zacc) == (0, 0, round(-PARAMS.g / 9.80665e-3))
    assert last.hsq.attitude_quaternion == [1.0, 0.0, 0.0, 0.0]
    assert (last.hsq.lat, last.hsq.lon, last.hsq.alt) == (-353632610, 1491652300, 584000)
    # Sensors: the accelerometer reads about -g along z in hover, the barometer about the home altitude.
    assert last.sensor.zacc == pytest.approx(-PARAMS.g, abs=1.0)
    assert last.sensor.pressure_alt == pytest.approx(584.0, abs=5.0)
    assert last.sensor.fields_updated & L.FIELD_ACC == L.FIELD_ACC
    assert ap.heartbeats >= 3  # t = 0, 1 s, 2 s
    # The receiver's fixes come at SIM_GPS1_HZ (5 Hz by default) in the datagrams of their periods.
    fixes = [s for s in states if s.gps is not None]
    assert 8 <= len(fixes) <= 10, len(fixes)  # 2 s; the first may wait for the receiver's lag
    assert all(s.gps.time_usec == s.time_usec for s in fixes)
    fix = fixes[-1].gps
    assert fix.fix_type == 3 and abs(fix.lat - -353632610) < 100 and abs(fix.lon - 1491652300) < 100


def test_ground_holds_a_disarmed_vehicle_and_it_climbs_when_thrust_exceeds_weight(sitl_factory):
    sitl, ap = sitl_factory(11)
    states = ap.fly(ap.connect(), 50, controls=lambda k: (0.0,) * 4)  # disarmed: rotors stopped
    for s in states:
        assert (s.pos.z, s.pos.vz) == (0.0, 0.0)
        # At rest on the ground the accelerometer reads -g (FRD), not the 0 of free fall.
        assert (s.hsq.xacc, s.hsq.yacc, s.hsq.zacc) == (0, 0, round(-PARAMS.g / 9.80665e-3))
        assert (s.sensor.xacc, s.sensor.yacc, s.sensor.zacc) == pytest.approx((0.0, 0.0, -PARAMS.g), abs=1.0)
    s = ap.fly(states[-1], 100, controls=lambda k: (HOVER * 1.1,) * 4)[-1]
    assert s.pos.z < -0.1 and s.pos.vz < -0.6  # NED: climbing (about 0.15 m and 0.74 m/s after 0.4 s)
    # In the air the accelerometer reads thrust and drag only: -(T - A_z v_up) / m along z (FRD).
    w = float(np.float32(HOVER * 1.1)) * PARAMS.w_max
    thrust = 4.0 * PARAMS.k * w * w
    assert s.hsq.zacc * 9.80665e-3 == pytest.approx(-(thrust + PARAMS.Az * s.pos.vz) / PARAMS.m, abs=5e-3)


def test_time_stands_still_without_answers(sitl_factory):
    sitl, ap = sitl_factory(1)
    state = ap.fly(ap.connect(), 10)[-1]
    frozen = state.time_usec
    # Stop answering for 1.3 s of wall time: the same state comes back about every 0.5 s, never a newer one.
    t0 = time.monotonic()
    resent = []
    while time.monotonic() - t0 < 1.3:
        s = ap.recv(1.3 - (time.monotonic() - t0))
        if s is not None:
            resent.append((time.monotonic() - t0, s))
    assert [s.time_usec for _, s in resent] == [frozen] * len(resent)
    assert 2 <= len(resent) <= 3, [t for t, _ in resent]
    assert resent[0][0] == pytest.approx(0.5, abs=0.25)
    assert all(s.payloads == state.payloads for _, s in resent)  # the very same state
    # A stale answer (an older time) and a duplicate do not advance time either.
    ap.answer(frozen - PERIOD_US)
    ap.assert_frozen(frozen, 0.2)
    nxt = ap.fly(state, 1)[0]
    assert nxt.time_usec == frozen + PERIOD_US
    ap.answer(frozen)  # the answer to the already-stepped state again
    ap.assert_frozen(nxt.time_usec, 0.2)
    ap.fly(nxt, 3)
    assert sitl.stop() == 0
    summary = sitl.stderr().strip().splitlines()[-1]
    assert "stale 2" in summary and "steps 14" in summary


def test_new_autopilot_address_gets_the_state_at_once(sitl_factory):
    sitl, ap = sitl_factory(2)
    state = ap.fly(ap.connect(), 5)[-1]
    other = FakeAutopilot(ap.inst)  # the autopilot restarted: a new socket, a new port
    try:
        t0 = time.monotonic()
        other.send(other.mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 3))
        s = other.recv(0.3)
        assert s is not None and time.monotonic() - t0 < 0.3
        assert s.time_usec == state.time_usec
        other.fly(s, 5)
        assert ap.recv(0.1) is None  # the old address hears nothing any more
    finally:
        other.close()


def test_malformed_and_invalid_input_does_not_crash_it(sitl_factory):
    sitl, ap = sitl_factory(3)
    state = ap.fly(ap.connect(), 3)[-1]
    good = ap.mav.hil_actuator_controls_encode(state.time_usec, [HOVER] * 4 + [0.0] * 12, 128, 1).pack(ap.mav)
    bad_crc = good[:-1] + bytes([good[-1] ^ 0xFF])
    ap.send_raw(b"\x00\xffnot mavlink at all\x13")  # garbage
    ap.send_raw(good[:20])  # truncated frame
    ap.send_raw(bad_crc)  # corrupted checksum
    ap.send_raw(b"")  # empty datagram
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stranger.sendto(b"\xfd junk from another port", ap.addr)  # must not take the autopilot's place
    stranger.close()
    ap.assert_frozen(state.time_usec, 0.2)  # nothing of that is an answer
    # Out-of-range and non-finite commands are clipped (counted), and the step happens.
    ap.answer(state.time_usec, (1.5, -0.2, float("nan"), float("inf")))
    s = ap.recv(5.0)
    assert s is not None and s.time_usec == state.time_usec + PERIOD_US
    s = ap.fly(s, 5)[-1]
    assert sitl.proc.poll() is None
    assert sitl.stop() == 0
    summary = sitl.stderr().strip().splitlines()[-1]
    counts = dict(item.rsplit(" ", 1) for item in summary.split("; ", 1)[1].split(", "))
    assert int(counts["malformed"]) >= 3 and counts["clipped"] == "1" and counts["steps"] == "9"
    assert counts["reconnects"] == "0"


def test_param_set_wind_makes_the_vehicle_drift_downwind(sitl_factory):
    sitl, ap = sitl_factory(4)
    state = ap.fly(ap.connect(), 5)[-1]
    # Take off a little first so that the ground does not hold the vehicle.
    state = ap.fly(state, 50, controls=lambda k: (HOVER * 1.02,) * 4)[-1]
    state = ap.fly(state, 1)[-1]
    v0 = np.array([state.pos.vx, state.pos.vy])
    ap.send(ap.mav.param_set_encode(ap.inst + 1, 25, b"SIM_WIND_SPD", 5.0, mavlink.MAV_PARAM_TYPE_REAL32))
    pv = ap.wait_param("SIM_WIND_SPD")
    names = [d.name for d in SIM_PARAMS]
    assert (pv.param_value, pv.param_type) == (5.0, mavlink.MAV_PARAM_TYPE_REAL32)
    assert (pv.param_count, pv.param_index) == (len(SIM_PARAMS), names.index("SIM_WIND_SPD"))
    # Same thrust, no attitude change: drag pulls the vehicle toward the air's velocity. The wind
    # blows from North (SIM_WIND_DIR = 0), so toward South: vx (NED) goes negative, as
    # m dv/dt = -A (v - v_wind), v_wind = (-5, 0), from the start of the next period on.
    states = ap.fly(state, 250)
    tau = PARAMS.m / PARAMS.Ax
    for k in (49, 124, 249):
        t = (k + 1) * PERIOD_US / 1e6
        expected = -5.0 + (v0[0] + 5.0) * math.exp(-t / tau)
        assert states[k].pos.vx == pytest.approx(expected, abs=2e-6), k
        assert abs(states[k].pos.vy) < 1e-6
    assert states[-1].pos.vx < -2.0 and states[-1].pos.x < state.pos.x - 1.0
    # A rejected value is answered with the unchanged one; reads and the list answer too.
    ap.send(ap.mav.param_set_encode(ap.inst + 1, 25, b"SIM_WIND_SPD", -3.0, mavlink.MAV_PARAM_TYPE_REAL32))
    assert ap.wait_param("SIM_WIND_SPD").param_value == 5.0
    ap.send(ap.mav.param_request_read_encode(ap.inst + 1, 25, b"SIM_WIND_DIR", -1))
    assert ap.wait_param("SIM_WIND_DIR").param_value == 0.0
    ap.send(ap.mav.param_request_read_encode(ap.inst + 1, 25, b"", names.index("SIM_ENGINE_MUL")))
    assert ap.wait_param("SIM_ENGINE_MUL").param_value == 1.0
    ap.params.clear()
    ap.send(ap.mav.param_request_list_encode(ap.inst + 1, 25))
    deadline = time.monotonic() + 5
    while len(ap.params) < len(SIM_PARAMS) and time.monotonic() < deadline:
        ap.recv(0.05)
    assert sorted(p.param_id for p in ap.params) == sorted(names)
    assert {p.param_id: p.param_value for p in ap.params}["SIM_WIND_SPD"] == 5.0


SCENARIO = """
[[event]]
t = 0.1
set = { SIM_WIND_SPD = 3.0, SIM_WIND_DIR = 90.0, SIM_WIND_TURB = 2.0, SIM_FORCE_RND = 0.5 }
"""


def _commands(k: int):
    """Deterministic, varying rotor commands: a slow roll/pitch wobble around hover."""
    d = 0.01 * math.sin(0.05 * k)
    return (HOVER * 1.03 + d, HOVER * 1.03 - d, HOVER * 1.03 + 0.5 * d, HOVER * 1.03 - 0.5 * d)


def test_same_seed_same_flight_at_any_speedup(sitl_factory, tmp_path):
    scenario = tmp_path / "turbulence.toml"
    scenario.write_text(SCENARIO)
    flights, walls = [], []
    for k, (seed, speedup) in enumerate((("7", "0"), ("7", "5"), ("8", "0"))):
        sitl, ap = sitl_factory(5 + k, "--seed", seed, "--scenario", str(scenario), speedup=speedup)
        s0 = ap.connect()
        t0 = time.monotonic()
        states = ap.fly(s0, 150 if seed == "7" else 60, controls=_commands)  # 0.6 s sim
        walls.append(time.monotonic() - t0)
        flights.append([s0.payloads] + [s.payloads for s in states])
        assert sitl.stop() == 0
        assert "SIM_WIND_TURB = 2" in sitl.stderr()  # the applied event is reported
    assert flights[0] == flights[1]  # bit-identical states
    assert walls[1] >= 0.6 / 5 * 0.95  # speedup 5 paces: 0.6 s of sim time in >= 0.12 s
    # The turbulence did act, and it is the seed's: the undisturbed flight has vy = 0.
    assert abs(states_vy(flights[0][-1])) > 1e-3
    truth = [[payloads[1:4] for payloads in f] for f in flights]  # HIL_STATE_QUATERNION, ATTITUDE, LOCAL_POSITION_NED
    assert truth[2][:26] == truth[0][:26]  # identical until the scenario turns the wind on at 0.1 s
    assert truth[2][60] != truth[0][60]
    assert flights[2][0][0] != flights[0][0][0]  # the sensors' noise is the seed's from the start (HIL_SENSOR)


def states_vy(payloads: tuple[bytes, ...]) -> float:
    """vy (NED) of a state given as its payloads."""
    return mavlink.MAVLink_local_position_ned_message.unpacker.unpack(payloads[3].ljust(28, b"\0"))[5]


def test_sigterm_exits_zero_and_writes_the_log(sitl_factory, tmp_path):
    log = tmp_path / "truth.npz"
    sitl, ap = sitl_factory(8, "--log", str(log), "--home", "47.397742,8.545594,488,90")
    s0 = ap.connect()
    assert s0.att.yaw == pytest.approx(math.pi / 2, abs=1e-6)  # --home heading = initial yaw
    states = ap.fly(s0, 25, controls=lambda k: (HOVER * 1.05,) * 4)
    assert sitl.stop(signal.SIGTERM) == 0
    data = np.load(log)
    assert data["t"].shape == (26,) and data["xi"].shape == (26, 3) and data["w"].shape == (26, 4)
    assert np.array_equal(data["t"], np.arange(26) * PERIOD_US / 1e6)  # exact: step count * period
    assert data["xi"][-1, 2] == pytest.approx(-states[-1].pos.z, rel=1e-6)
    assert data["eta"][0, 2] == pytest.approx(-math.pi / 2)
    assert np.allclose(data["w"][-1], float(np.float32(HOVER * 1.05)) * PARAMS.w_max)
    err = sitl.stderr()
    assert "instance" in err.splitlines()[0] and "stopped at t = 0.100 s" in err


def test_sigint_while_waiting_exits_zero_and_writes_csv(sitl_factory, tmp_path):
    log = tmp_path / "truth.csv"
    sitl, ap = sitl_factory(9, "--log", str(log))
    ap.fly(ap.connect(), 2)
    assert sitl.stop(signal.SIGINT) == 0
    lines = log.read_text().splitlines()
    assert lines[0] == "t,x,y,z,phi,theta,psi,vx,vy,vz,w1,w2,w3,w4" and len(lines) == 4


def _run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "sitl", *args], cwd=_ROOT, capture_output=True, text=True, timeout=120)


def test_bad_physics_rate_is_a_clear_usage_error():
    r = _run_cli("--rate", "250", "--physics-rate", "1100")
    assert r.returncode == 2
    assert "--physics-rate 1100 must be a positive integer multiple of --rate 250" in r.stderr
    r = _run_cli("--rate", "300")
    assert r.returncode == 2 and "multiple" in r.stderr


def test_bad_scenario_and_home_are_clear_errors(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[[event]]\nt = 1.0\nset = { SIM_WIND_SPD = 500.0 }\n")
    r = _run_cli("--scenario", str(bad), "--instance", str(free_instance(10)))
    assert r.returncode == 2 and "bad.toml:3" in r.stderr and "SIM_WIND_SPD" in r.stderr
    r = _run_cli("--home", "100,0,0")
    assert r.returncode == 2 and "latitude" in r.stderr
    r = _run_cli("--log", str(tmp_path / "x.txt"))
    assert r.returncode == 2 and ".csv or .npz" in r.stderr


# ---------------------------------------------------------------------------------------- codec and observation


def test_decoder_fast_and_general_paths_agree_and_count_garbage():
    ap = mavlink.MAVLink(None, 1, 1)
    dec = LinkDecoder()
    ctrl = [0.25, 0.5, 0.75, 1.0] + [0.0] * 12
    hil = ap.hil_actuator_controls_encode(8000, ctrl, 128, 1).pack(ap)
    zero = ap.hil_actuator_controls_encode(0, [0.0] * 16, 0, 0).pack(ap)  # payload truncated to 1 byte
    hb = ap.heartbeat_encode(6, 12, 0, 0, 4).pack(ap)
    ps = ap.param_set_encode(1, 25, b"SIM_WIND_SPD", 5.0, 9).pack(ap)
    rr = ap.param_request_read_encode(1, 25, b"SIM_WIND_DIR", -1).pack(ap)
    rl = ap.param_request_list_encode(1, 25).pack(ap)
    expect = ActuatorControls(8000, (0.25, 0.5, 0.75, 1.0), 128, 1)
    assert dec.decode(hil) == [expect]  # fast path
    assert dec.decode(zero) == [ActuatorControls(0, (0.0, 0.0, 0.0, 0.0), 0, 0)]
    assert dec.decode(hb + hil) == [expect]  # general path: same answer
    assert dec.decode(ps + rr + rl) == [
        ParamSet(1, 25, "SIM_WIND_SPD", 5.0, 9),
        ParamRequestRead(1, 25, "SIM_WIND_DIR", -1),
        ParamRequestList(1, 25),
    ]
    assert dec.ignored == 1 and dec.malformed == 0
    assert dec.decode(hil[:-1] + bytes([hil[-1] ^ 1])) == []  # bad CRC, fast path
    assert dec.decode(b"\x01\x02garbage" + hil) == [expect]  # junk before a good frame
    assert dec.decode(hil[:30]) == []  # truncated
    assert dec.decode(b"") == []
    assert dec.malformed == 3


@pytest.mark.parametrize("formulation", list(Formulation))
def test_truth_matches_the_model_and_conventions(formulation):
    rng = np.random.default_rng(3)
    model = QuadModel(PARAMS, ModelOptions(formulation=formulation))
    code = {Formulation.QUATERNION: 0, Formulation.NEWTON_EULER: 1, Formulation.EULER_LAGRANGE: 2}[formulation]
    T = np.diag([1.0, -1.0, -1.0])  # model <-> NED, body <-> FRD
    truth, eta, R = np.zeros(L.TRUTH_SIZE), np.zeros(3), np.zeros((3, 3))
    for _ in range(10):
        model.reset(xi=rng.normal(size=3), eta=rng.uniform(-1.2, 1.2, 3), xi_dot=rng.normal(size=3),
                    nu=rng.normal(size=3), w=rng.uniform(300, 900, 4))  # fmt: skip
        snap = model.snapshot()
        observe(model.x, model.derivative(), code, PARAMS.g, truth, eta, R)
        assert np.allclose(R, snap.R, atol=1e-12)
        assert np.allclose(eta, snap.eta, atol=1e-12)
        assert np.allclose(truth[L.TRUTH_EULER : L.TRUTH_EULER + 3], euler_ned_from_model(snap.eta), atol=1e-12)
        assert np.allclose(truth[L.TRUTH_RATE : L.TRUTH_RATE + 3], T @ snap.nu, atol=1e-12)
        assert np.allclose(truth[L.TRUTH_POS : L.TRUTH_POS + 3], T @ snap.xi)
        assert np.allclose(truth[L.TRUTH_VEL : L.TRUTH_VEL + 3], T @ snap.xi_dot)
        assert np.allclose(truth[L.TRUTH_ACC : L.TRUTH_ACC + 3], T @ snap.xi_ddot, atol=1e-12)
        f_body = snap.R.T @ (snap.xi_ddot + [0.0, 0.0, PARAMS.g])  # specific force, body axes
        assert np.allclose(truth[L.TRUTH_SF : L.TRUTH_SF + 3], T @ f_body, atol=1e-12)
        # The quaternion is unit and rotates FRD into NED: its matrix is T R T.
        qw, qx, qy, qz = truth[L.TRUTH_Q : L.TRUTH_Q + 4]
        assert qw * qw + qx * qx + qy * qy + qz * qz == pytest.approx(1.0, abs=1e-12)
        Rq = np.array([
            [1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy)],
            [2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qw * qx)],
            [2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy)],
        ])  # fmt: skip
        assert np.allclose(Rq, T @ snap.R @ T, atol=1e-9)
    model.reset()  # level, at rest: the accelerometer reads (0, 0, -g) in FRD
    observe(model.x, np.zeros(model.x.shape), code, PARAMS.g, truth, eta, R)
    assert np.array_equal(truth[L.TRUTH_SF : L.TRUTH_SF + 3], [0.0, 0.0, -PARAMS.g])


def test_seed_children_keep_the_environment_stream_and_give_the_sensors_their_own():
    """Adding the sensors' child did not change the environment's: old seeds keep their disturbances."""
    seed = 1234
    server = SimServer(ServerConfig(instance=free_instance(40), seed=seed))
    try:
        (old_env,) = np.random.SeedSequence(seed).spawn(1)
        expected = np.random.Generator(np.random.PCG64(old_env))
        expected.standard_normal(5)  # what Environment draws at construction
        assert server.environment._rng.bit_generator.state == expected.bit_generator.state
    finally:
        server.close()


def test_motor_failure_follows_px4_instances():
    off, ok, stuck = mavlink.FAILURE_TYPE_OFF, mavlink.FAILURE_TYPE_OK, mavlink.FAILURE_TYPE_STUCK
    accepted, denied, unsupported = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_DENIED, mavlink.MAV_RESULT_UNSUPPORTED
    assert motor_failure(0, off, 1) == (0b0001, accepted)
    assert motor_failure(0b0001, off, 3) == (0b0101, accepted)
    assert motor_failure(0b0101, ok, 1) == (0b0100, accepted)
    assert motor_failure(0b0100, off, 0) == (0b1111, accepted)  # 0 = all
    assert motor_failure(0b1111, ok, 0) == (0, accepted)
    assert motor_failure(0b0010, off, 5) == (0b0010, denied)
    assert motor_failure(0b0010, stuck, 1) == (0b0010, unsupported)


def test_injected_motor_failure_drops_the_vehicle_and_ok_restores_it(sitl_factory):
    sitl, ap = sitl_factory(12)
    state = ap.fly(ap.connect(), 5)[-1]
    climb = lambda k: (HOVER * 1.1,) * 4  # noqa: E731 - 1.21 times the weight
    state = ap.fly(state, 250, controls=climb)[-1]  # 1 s: climbing at about 2 m/s
    assert state.pos.vz < -1.5

    def command(unit: int, kind: int, instance: int, cmd: int = 420) -> int:
        ap.acks.clear()
        ap.send(ap.mav.command_long_encode(ap.inst + 1, 25, cmd, 0, unit, kind, instance, 0, 0, 0, 0))
        deadline = time.monotonic() + 5.0
        while not ap.acks and time.monotonic() < deadline:
            ap.recv(0.05)
        (ack,) = ap.acks
        assert (ack.command, ack.target_system, ack.target_component) == (cmd, ap.inst + 1, 1)
        return ack.result

    motor = mavlink.FAILURE_UNIT_SYSTEM_MOTOR
    assert command(motor, mavlink.FAILURE_TYPE_OFF, 1) == mavlink.MAV_RESULT_ACCEPTED
    assert command(motor, mavlink.FAILURE_TYPE_GARBAGE, 1) == mavlink.MAV_RESULT_UNSUPPORTED
    assert command(motor, mavlink.FAILURE_TYPE_OFF, 9) == mavlink.MAV_RESULT_DENIED
    assert command(mavlink.FAILURE_UNIT_SYSTEM_BATTERY, mavlink.FAILURE_TYPE_OFF, 0) == mavlink.MAV_RESULT_UNSUPPORTED
    assert command(0, 0, 0, cmd=mavlink.MAV_CMD_DO_SET_SERVO) == mavlink.MAV_RESULT_UNSUPPORTED
    # Rotor 1 gives no thrust any more: with the same commands the climb slows and the vehicle tumbles.
    states = ap.fly(state, 50, controls=climb)
    assert states[-1].pos.vz > state.pos.vz + 0.1  # NED: less upward speed (healthy, it would gain 0.4 m/s)
    assert abs(states[-1].att.roll) + abs(states[-1].att.pitch) > 0.1
    w = float(np.float32(HOVER * 1.1)) * PARAMS.w_max
    thrust_3 = 3.0 * PARAMS.k * w * w
    assert states[0].hsq.zacc * 9.80665e-3 == pytest.approx(-(thrust_3 + PARAMS.Az * states[0].pos.vz) / PARAMS.m,
                                                             abs=0.05)  # fmt: skip
    assert command(motor, mavlink.FAILURE_TYPE_OK, 0) == mavlink.MAV_RESULT_ACCEPTED
    s = ap.fly(states[-1], 1, controls=climb)[0]
    # Four rotors again: 11.9 m/s^2 of thrust along body z against 8.9 with three (drag: < 1).
    assert s.hsq.zacc * 9.80665e-3 < -10.4
    assert sitl.stop() == 0
    assert "failure motor off instance 1" in sitl.stderr() and "commands 6" in sitl.stderr().splitlines()[-1]


def test_autopilot_link_health_with_a_real_simulator(sitl_factory):
    """Issue 9: an autopilot busy for 1.5 s is not told that the simulator is lost; a killed SITL is."""
    from autopilot.mavlink.simlink import SimLink

    sitl, ap = sitl_factory(13)
    ap.close()  # the autopilot's own link takes over
    health = []
    link = SimLink(sitl.inst + 1, 4560 + sitl.inst, w_max=PARAMS.w_max, on_health=health.append)
    sel = selectors.DefaultSelector()
    sel.register(link.fileno(), selectors.EVENT_READ)

    def step(busy: float = 0.0) -> int:
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline:
            if sel.select(0.05):
                frame = link.read()
                if frame is not None:
                    time.sleep(busy)  # a slow flight step (Numba compiling on arming)
                    link.answer(frame.t_us, np.zeros(4), armed=False)
                    link.tick()
                    return frame.t_us
            link.tick()
        raise AssertionError("no state from the SITL")

    try:
        for _ in range(5):
            step()
        step(busy=1.5)
        t = step()
        time.sleep(1.5)  # busy between the answer and the next read: the next state waits in the socket
        link.tick()
        assert step() == t + PERIOD_US
        assert health == [True] and link.healthy
        sitl.kill()
        last_answer = time.monotonic()
        while link.healthy and time.monotonic() - last_answer < 5.0:  # the app's loop: read, answer, tick
            if sel.select(0.02):
                frame = link.read()
                if frame is not None:  # sent before the kill
                    link.answer(frame.t_us, np.zeros(4), armed=False)
                    last_answer = time.monotonic()
            link.tick()
        assert health == [True, False] and 1.0 <= time.monotonic() - last_answer < 1.3
    finally:
        sel.close()
        link.close()


def test_sim_sensor_parameters_reach_the_sensors_at_the_next_period():
    """PARAM_SET SIM_GPS1_HZ = 10: the receiver's fixes come twice as often from then on."""
    server = SimServer(ServerConfig(instance=free_instance(41)))
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.settimeout(5.0)
    server._peer = sink.getsockname()
    parser = mavlink.MAVLink(None)

    def fixes(periods: int) -> int:
        n = 0
        for _ in range(periods):
            server._advance(np.zeros(4), armed=False)
            while True:
                kinds = [m.get_type() for m in parser.parse_buffer(sink.recv(65535)) or []]
                if kinds[:1] == ["HIL_SENSOR"]:
                    break
            n += "HIL_GPS" in kinds
        return n

    try:
        assert server.sensors.params.gps.hz == 5
        assert fixes(250) == 5  # 1 s at the default 5 Hz
        server._on_param_set(ParamSet(server.config.system_id, 25, "SIM_GPS1_HZ", 10.0, 9))
        assert server.sensors.params.gps.hz == 10 and server.counters.param_sets == 1
        assert fixes(250) >= 9  # the fix already scheduled on the 5 Hz grid comes first
        assert fixes(250) == 10
        server._on_param_set(ParamSet(server.config.system_id, 25, "SIM_WIND_SPD", 3.0, 9))  # not a sensor's
        assert server.sensors.params.gps.hz == 10 and "SIM_WIND_SPD" not in server._sensor_names
    finally:
        server.close()
        sink.close()
