"""The simulator process (quad-sitl) on a real UDP link, driven by a fake autopilot; and its MAVLink codec.

Every process test starts ``python -m sitl --instance K --speedup 0`` as a subprocess with its own
instance number K (so tests can run side by side) and kills it in a ``finally``.
"""

from __future__ import annotations

import math
import os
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
from quadcore.frames import GeoOrigin, euler_ned_from_model
from quadcore.wire.simlink import ActuatorControls, LinkDecoder, LinkEncoder, ParamRequestList, ParamRequestRead, ParamSet
from quadcore.model.quadmodel import QuadModel
from quadcore.model.params import Formulation, ModelOptions, VehicleParams
from sitl.server import OBS_ETA, OBS_SIZE, _observe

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
        if _port_free(inst):
            return inst
    raise RuntimeError("no free simulator port in 4710..4814")


# ---------------------------------------------------------------------------------------- harness


@dataclass
class State:
    """One state datagram as the autopilot sees it."""

    raw: bytes
    time_usec: int
    imu: mavlink.MAVLink_highres_imu_message
    att: mavlink.MAVLink_attitude_message
    pos: mavlink.MAVLink_local_position_ned_message

    @property
    def payloads(self) -> tuple[bytes, ...]:
        """The three messages' payloads: the state, bit for bit, without the sequence numbers."""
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
            if kinds == ["HIGHRES_IMU", "ATTITUDE", "LOCAL_POSITION_NED"]:
                return State(data, msgs[0].time_usec, *msgs)
            for m in msgs:
                if m.get_type() == "HEARTBEAT":
                    assert (m.get_srcSystem(), m.get_srcComponent()) == (self.inst + 1, 25)
                    self.heartbeats += 1
                elif m.get_type() == "GPS_GLOBAL_ORIGIN":
                    self.origins.append(m)
                elif m.get_type() == "PARAM_VALUE":
                    self.params.append(m)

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
    # Accelerometer = specific force in FRD: (0, 0, -g) in hover.
    assert (last.imu.xacc, last.imu.yacc) == (0.0, 0.0)
    assert last.imu.zacc == pytest.approx(-PARAMS.g, abs=1e-5)
    assert last.imu.fields_updated == 0x3F
    assert ap.heartbeats >= 3  # t = 0, 1 s, 2 s


def test_ground_holds_a_disarmed_vehicle_and_it_climbs_when_thrust_exceeds_weight(sitl_factory):
    sitl, ap = sitl_factory(11)
    states = ap.fly(ap.connect(), 50, controls=lambda k: (0.0,) * 4)  # disarmed: rotors stopped
    for s in states:
        assert (s.pos.z, s.pos.vz) == (0.0, 0.0)
        # At rest on the ground the accelerometer reads -g (FRD), not the 0 of free fall.
        assert (s.imu.xacc, s.imu.yacc, s.imu.zacc) == pytest.approx((0.0, 0.0, -PARAMS.g), abs=1e-6)
    s = ap.fly(states[-1], 100, controls=lambda k: (HOVER * 1.1,) * 4)[-1]
    assert s.pos.z < -0.1 and s.pos.vz < -0.6  # NED: climbing (about 0.15 m and 0.74 m/s after 0.4 s)
    # In the air the accelerometer reads thrust and drag only: -(T - A_z v_up) / m along z (FRD).
    w = float(np.float32(HOVER * 1.1)) * PARAMS.w_max
    thrust = 4.0 * PARAMS.k * w * w
    assert s.imu.zacc == pytest.approx(-(thrust + PARAMS.Az * s.pos.vz) / PARAMS.m, abs=1e-5)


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
    assert flights[2][:26] == flights[0][:26]  # identical until the scenario turns the wind on at 0.1 s
    assert flights[2][60] != flights[0][60]


def states_vy(payloads: tuple[bytes, ...]) -> float:
    """vy (NED) of a state given as its three payloads."""
    return mavlink.MAVLink_local_position_ned_message.unpacker.unpack(payloads[2].ljust(28, b"\0"))[5]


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


def test_encoder_frames_equal_pymavlink():
    rng = np.random.default_rng(1)
    enc = LinkEncoder(42)
    enc.seq = 254  # wraps to 0 inside the datagram
    ref = mavlink.MAVLink(None, 42, 25)
    ref.seq = 254
    for _ in range(20):
        v = rng.uniform(-20, 20, 15).tolist()
        v[4] = 0.0  # a zero field in the middle; trailing zeros are stripped (MAVLink 2)
        t = int(rng.integers(0, 2**40))
        ms = t // 1000
        expect = b""
        for msg in (
            ref.highres_imu_encode(t, *v[0:6], 0, 0, 0, 0, 0, 0, 0, 0x3F, 0),
            ref.attitude_encode(ms, *v[6:9], *v[3:6]),
            ref.local_position_ned_encode(ms, *v[9:15]),
        ):
            expect += msg.pack(ref)
            ref.seq = (ref.seq + 1) % 256
        assert enc.state(t, v) == expect
    origin = GeoOrigin(-35.363261, 149.165230, 584.0)
    expect = ref.heartbeat_encode(0, 8, 0, 0, 4, 3).pack(ref)
    ref.seq = (ref.seq + 1) % 256
    expect += ref.gps_global_origin_encode(-353632610, 1491652300, 584000, 123).pack(ref)
    ref.seq = (ref.seq + 1) % 256
    assert enc.heartbeat_origin(123, origin) == expect
    expect = ref.param_value_encode(b"SIM_WIND_SPD", 5.0, 9, 26, 3).pack(ref)
    assert enc.param_value("SIM_WIND_SPD", 5.0, 26, 3) == expect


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
def test_observation_matches_the_model_and_conventions(formulation):
    rng = np.random.default_rng(3)
    model = QuadModel(PARAMS, ModelOptions(formulation=formulation))
    code = {Formulation.QUATERNION: 0, Formulation.NEWTON_EULER: 1, Formulation.EULER_LAGRANGE: 2}[formulation]
    for _ in range(10):
        eta = rng.uniform(-1.2, 1.2, 3)
        xi, xi_dot, nu = rng.normal(size=(3, 3))
        model.reset(xi=xi, eta=eta, xi_dot=xi_dot, nu=nu, w=rng.uniform(300, 900, 4))
        snap = model.snapshot()
        obs, R = np.zeros(OBS_SIZE), np.zeros((3, 3))
        _observe(model.x, model.derivative(), code, PARAMS.g, obs, R)
        assert np.allclose(R, snap.R, atol=1e-12)
        assert np.allclose(obs[OBS_ETA : OBS_ETA + 3], snap.eta, atol=1e-12)
        assert np.allclose(obs[6:9], euler_ned_from_model(snap.eta), atol=1e-12)
        assert np.allclose(obs[3:6], snap.nu * [1, -1, -1], atol=1e-12)
        assert np.allclose(obs[9:12], snap.xi * [1, -1, -1]) and np.allclose(obs[12:15], snap.xi_dot * [1, -1, -1])
        f_body = snap.R.T @ (snap.xi_ddot + [0.0, 0.0, PARAMS.g])  # specific force, body axes
        assert np.allclose(obs[0:3], f_body * [1, -1, -1], atol=1e-12)
    model.reset()  # level, at rest: the accelerometer reads (0, 0, -g) in FRD
    _observe(model.x, np.zeros(model.x.shape), code, PARAMS.g, obs, R)
    assert np.array_equal(obs[0:3], [0.0, 0.0, -PARAMS.g])
