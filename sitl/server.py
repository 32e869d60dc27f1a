"""The simulator process's loop (interfaces A): receive the rotor commands, step the plant, send the state.

Lockstep: simulated time advances by one control period only when the
HIL_ACTUATOR_CONTROLS answering the last state sent arrives; anything else
(stale answers, parameter traffic, garbage) leaves the vehicle frozen. So the
flight depends only on the sequence of messages, never on the wall clock, and
is the same at any speed-up. The wall clock is used only to pace (``speedup``)
and to re-send the state while the autopilot is silent.

One ``SimServer`` owns the UDP socket, the ``QuadModel``, the ``Environment``
(SIM_* parameters, disturbances), the sensors and the optional ``ScenarioRunner``. Each period
it fills the TRUTH vector (``quadcore.wire.sim_layout``) from the model, samples the sensors
from it, and sends one datagram (HIL_SENSOR, HIL_STATE_QUATERNION, ATTITUDE, LOCAL_POSITION_NED,
HIL_GPS when the receiver has a fix to give, BATTERY_STATUS at BATTERY_RATE_HZ; ``quadcore.wire.simlink``).
The flight battery (``sitl.battery``) is drained by the rotor speeds the autopilot commands, with
the plant's rotor drag constant and the SIM_BATT_* parameters in force. MAV_CMD_INJECT_FAILURE
in a COMMAND_LONG from the autopilot fails a sensor or a motor; it is answered by COMMAND_ACK.
"""

from __future__ import annotations

import gc
import math
import signal
import socket
import sys
import struct
import time
from dataclasses import dataclass, fields
from pathlib import Path
from typing import TextIO

import numpy as np

from pymavlink.dialects.v20 import common as mavlink

from quadcore.wire import sim_layout as L
from sitl.environment import SIM_PARAM_BY_NAME, SIM_PARAMS, Environment, validate_sim_param
from quadcore.frames import DEFAULT_HOME, GeoOrigin
from quadcore.wire.simlink import (
    SITL_BASE_PORT,
    SITL_COMPONENT_ID,
    ActuatorControls,
    CommandLong,
    LinkDecoder,
    LinkEncoder,
    ParamRequestList,
    ParamRequestRead,
    ParamSet,
)
from quadcore.model.quadmodel import NonFiniteStateError, QuadModel, SingularAttitudeError
from quadcore.model.params import Formulation, ModelOptions, VehicleParams
from sitl.battery import BatteryParams, BatteryState
from sitl.battery import step as battery_step
from sitl.scenario import RampEvent, Scenario, ScenarioRunner
from sitl.sensors.suite import SensorParams, SensorSuite
from sitl import period as K
from sitl.period import CMD_CLIPPED, CMD_OTHER, NOT_FINITE, command_speeds, rotor_commands, run_period
from sitl.truth import truth_of_period

ARMED_FLAG = 128  # MAV_MODE_FLAG_SAFETY_ARMED
"""HIL_ACTUATOR_CONTROLS.mode bit of an armed vehicle: the environment clock starts on the first one."""

RESEND_INTERVAL_S = 0.5
"""Wall-clock seconds without an answer after which the last state (and a heartbeat) is re-sent."""
WARNING_BUDGET = 20
"""Lines printed about rejected input before the rest is only counted (bad input must not flood stderr)."""
PACING_SLACK_S = 0.25
"""A paced run more than this far behind its wall-clock schedule starts a new schedule instead of catching up."""

BATTERY_RATE_HZ = 10
"""Rate of the power module's BATTERY_STATUS on the simulator link, Hz (every 25th period at 250 Hz)."""

_FORMULATION_CODE = {Formulation.QUATERNION: 0, Formulation.NEWTON_EULER: 1, Formulation.EULER_LAGRANGE: 2}
MOTOR_COUNT = 4


@dataclass(frozen=True)
class ServerConfig:
    """How one simulator process runs."""

    instance: int = 0
    """Instance N: vehicle N+1 (MAVLink system id N+1), port SITL_BASE_PORT + N."""
    rate: int = 250
    """Control (lockstep) rate, Hz; the period must be a whole number of microseconds."""
    physics_rate: int = 1000
    """Physics (RK4) rate, Hz; an integer multiple of ``rate``."""
    speedup: float = 1.0
    """Initial SIM_SPEEDUP: sim seconds per wall second; 0 = as fast as the two processes can."""
    home: GeoOrigin = DEFAULT_HOME
    """Geodetic origin of the local NED frame (GPS_GLOBAL_ORIGIN)."""
    heading_deg: float = 0.0
    """Initial heading of the vehicle, degrees clockwise from North."""
    formulation: Formulation = Formulation.QUATERNION
    """Equations of motion the plant integrates."""
    seed: int = 0
    """Root of every random draw (numpy SeedSequence)."""
    port: int | None = None
    """UDP port to bind; None = SITL_BASE_PORT + instance."""
    host: str = "127.0.0.1"
    """Address to bind (the simulator link is loopback only)."""
    scenario: Scenario | None = None
    """Timed events to apply, if any."""
    log_path: Path | None = None
    """Ground-truth log written on exit (.csv or .npz), if any."""
    hold_at: float = 0.0
    """Initial SIM_HOLD_T: simulated seconds at which the simulation holds still (0 = never)."""

    def __post_init__(self) -> None:
        if not (isinstance(self.instance, int) and 0 <= self.instance <= 254):
            raise ValueError(f"instance must be an integer 0..254 (system id = instance + 1), got {self.instance!r}")
        if not (isinstance(self.rate, int) and self.rate > 0 and 1_000_000 % self.rate == 0):
            raise ValueError(
                f"rate must be a positive integer number of Hz dividing 1000000 (a whole-microsecond period), "
                f"got {self.rate!r}"
            )
        if not (isinstance(self.physics_rate, int) and self.physics_rate > 0 and self.physics_rate % self.rate == 0):
            raise ValueError(
                f"physics rate {self.physics_rate!r} Hz must be an integer multiple of the control rate {self.rate} Hz"
            )
        validate_sim_param("SIM_SPEEDUP", self.speedup)
        validate_sim_param("SIM_HOLD_T", self.hold_at)
        if not math.isfinite(self.heading_deg):
            raise ValueError(f"heading must be finite, got {self.heading_deg!r}")
        if not (isinstance(self.seed, int) and self.seed >= 0):
            raise ValueError(f"seed must be a non-negative integer, got {self.seed!r}")
        if not (1 <= self.bind_port <= 65535):
            raise ValueError(f"port must be 1..65535, got {self.bind_port}")
        if self.log_path is not None and Path(self.log_path).suffix.lower() not in (".csv", ".npz"):
            raise ValueError(f"the log file must end in .csv or .npz, got {str(self.log_path)!r}")

    @property
    def bind_port(self) -> int:
        return self.port if self.port is not None else SITL_BASE_PORT + self.instance

    @property
    def system_id(self) -> int:
        return self.instance + 1

    @property
    def period_us(self) -> int:
        return 1_000_000 // self.rate

    @property
    def substeps(self) -> int:
        return self.physics_rate // self.rate


@dataclass
class Counters:
    """What happened on the link; printed as one line on exit."""

    steps: int = 0
    datagrams: int = 0
    malformed: int = 0
    stale: int = 0
    clipped: int = 0
    resends: int = 0
    reconnects: int = 0
    param_sets: int = 0
    param_rejected: int = 0
    commands: int = 0
    ignored: int = 0
    send_errors: int = 0
    period_us: float = 0.0
    """Mean wall time of one period's work (decode, environment, plant, truth, sensors, framing, send), us;
    ``PeriodStats`` has the parts."""

    def summary(self) -> str:
        return ", ".join(f"{f.name} {getattr(self, f.name):.2f}" if f.name == "period_us" else
                         f"{f.name} {getattr(self, f.name)}" for f in fields(self))  # fmt: skip


@dataclass
class PeriodStats:
    """Where the simulator's time goes per control period (perf_counter ns, summed over ``steps``).

    Sections are wall clock and include being preempted (on the pair's one core the autopilot may
    run inside any of them); the process CPU time per step is what this process itself costs.
    """

    steps: int = 0
    wait_ns: int = 0
    """Blocked in the receive (waiting for the autopilot), including the receive itself."""
    decode_ns: int = 0
    """Checking the datagram, up to the period's work: for the period's answer one compiled call
    (sitl.period.rotor_commands), for anything else decoding it and dispatching its messages."""
    plant_ns: int = 0
    """Scenario, environment, the model's RK4 steps, the period's truth and sensors, and (on the
    periods without a fix or a battery report) the datagram's framing: one compiled call (sitl.period)."""
    sensors_ns: int = 0
    """On the periods with a fix or a battery report: the fix, the battery report and the framing."""
    send_ns: int = 0
    """Sending the period's datagram (and a heartbeat when due)."""
    cpu_start_ns: int = 0
    """Process CPU time at the first period."""

    def summary(self) -> str:
        n = max(self.steps, 1)
        us = lambda ns: ns / n / 1000.0  # noqa: E731
        busy = self.decode_ns + self.plant_ns + self.sensors_ns + self.send_ns
        cpu = (time.process_time_ns() - self.cpu_start_ns) if self.steps else 0
        return (
            f"per period: decode {us(self.decode_ns):.1f} us, environment+model {us(self.plant_ns):.1f} us, "
            f"sensors {us(self.sensors_ns):.1f} us, encode+send {us(self.send_ns):.1f} us "
            f"(sum {us(busy):.1f} us), waiting {us(self.wait_ns):.1f} us; process CPU {us(cpu):.1f} us per period"
        )



class _TruthLog:
    """Ground truth at every control period: t, xi, eta, xi_dot, w (model frame), grown in place."""

    COLUMNS = ("t", "x", "y", "z", "phi", "theta", "psi", "vx", "vy", "vz", "w1", "w2", "w3", "w4")

    def __init__(self) -> None:
        self._rows = np.empty((4096, len(self.COLUMNS)))
        self._n = 0

    def append(self, t: float, x: np.ndarray, eta: np.ndarray, w: np.ndarray) -> None:
        if self._n == self._rows.shape[0]:
            self._rows = np.concatenate([self._rows, np.empty_like(self._rows)])
        row = self._rows[self._n]
        row[0] = t
        row[1:4] = x[0:3]
        row[4:7] = eta
        row[7:10] = x[3:6]
        row[10:14] = w
        self._n += 1

    def write(self, path: Path) -> None:
        data = self._rows[: self._n]
        if path.suffix.lower() == ".npz":
            np.savez(path, t=data[:, 0], xi=data[:, 1:4], eta=data[:, 4:7], xi_dot=data[:, 7:10], w=data[:, 10:14])
        else:
            np.savetxt(path, data, delimiter=",", header=",".join(self.COLUMNS), comments="", fmt="%.17g")


class StopRequested(Exception):
    """Raised by the signal handler to leave a blocking call at once."""


class SimServer:
    """The lockstep simulator of one vehicle on its UDP port."""

    def __init__(self, config: ServerConfig, params: VehicleParams | None = None, err: TextIO | None = None):
        self.config = config
        self.err = err if err is not None else sys.stderr
        self.counters = Counters()
        self.stats = PeriodStats()
        base = params or VehicleParams()
        # One root of randomness; children in a fixed order: [environment, sensors]. New children go
        # last, so that the environment keeps the first one (and a seed its disturbance stream).
        env_seq, sensor_seq = np.random.SeedSequence(config.seed).spawn(2)
        self.environment = Environment(base, np.random.Generator(np.random.PCG64(env_seq)), random_from_start=False)
        self.environment.set_param("SIM_SPEEDUP", config.speedup)
        self.environment.set_param("SIM_HOLD_T", config.hold_at)
        self._held: ActuatorControls | None = None
        """The answer to the state the simulation holds at (SIM_HOLD_T), applied on release."""
        self._sensor_params = SensorParams.from_sim_params(self.environment.param_values())
        self._sensor_names = _sensor_param_names()
        self.sensors = SensorSuite(self._sensor_params, sensor_seq, config.home, config.period_us)
        self._motors_off = 0  # bit i: rotor i + 1 failed by MAV_CMD_INJECT_FAILURE (no thrust, no drag torque)
        options = ModelOptions(formulation=config.formulation, ground=True)
        dt = 1.0 / config.physics_rate
        # Compile the stepping kernels now, not on the autopilot's first answer (seconds on a busy machine).
        QuadModel(self.environment.plant_params(), options, dt).step(np.zeros(4), 1)
        self.model = QuadModel(self.environment.plant_params(), options, dt)
        # At rest on the ground at home, rotors stopped (a vehicle starts disarmed); heading = -psi (docs/conventions.md).
        self.model.reset(eta=(0.0, 0.0, -math.radians(config.heading_deg)), w=np.zeros(4))
        self._plant_version = self.environment.plant_params_version
        # The flight battery: stepped at BATTERY_RATE_HZ on the mean shaft power of the periods in
        # between (sum w^3 accumulated each period; see _battery_report).
        self._batt_params = BatteryParams.from_sim_params(self.environment.param_values(), self.model.params)
        self._batt_state = BatteryState.full(self._batt_params)
        battery_step(self._batt_state, (0.0,) * 4, 0.0, self._batt_params)  # compiled now, not at the first report
        # Since the last report: the sum over the periods of sum_i |w_i|^3, (rad/s)^3, and the number
        # of periods (accumulated by _truth_of_period).
        # The server's per-period arrays: views of one array (sitl.period's A_* layout), the one
        # argument they are to the period's compiled call.
        self._arena = K.arena(config.home)
        self._batt_load = self._arena[K.A_BATT : K.A_BATT + 2]
        self._batt_every = max(1, config.rate // BATTERY_RATE_HZ)
        self._batt_vec = np.zeros(L.BATT_SIZE)
        self.runner = ScenarioRunner(config.scenario) if config.scenario is not None else None
        # A ramp moves its parameters every period; without one the runner has nothing to do between events.
        self._scenario_ramps = config.scenario is not None and any(
            isinstance(e, RampEvent) for e in config.scenario.events
        )
        self.encoder = LinkEncoder(config.system_id, SITL_COMPONENT_ID, config.home)
        self.decoder = LinkDecoder()
        # The period's command check, and the general path's, loaded now (n = 0: no frame; a copy of
        # the arena: nothing of the simulation moves).
        rotor_commands(self.decoder.buffer, 0, self._arena, 0, 0.0)
        command_speeds(self._arena.copy(), 0.0, 0.0, 0.0, 0.0, 0.0)
        self._param_index = {d.name: i for i, d in enumerate(SIM_PARAMS)}
        self._log = _TruthLog() if config.log_path is not None else None

        self._form = _FORMULATION_CODE[config.formulation]
        self._period_us = config.period_us
        self._period_s = config.period_us / 1e6
        self._substeps = config.substeps
        self._steps_per_second = config.rate
        self._w_max = self.model.params.w_max
        a = self._arena
        self._w_cmd = a[K.A_W : K.A_W + 4]
        self._truth = a[K.A_TRUTH : K.A_TRUTH + L.TRUTH_SIZE]  # filled in place every period (the sensors read it, the codec frames it)
        self._aux = a[K.A_AUX : K.A_AUX + 10]  # truth_of_period's eta and IMU start of period, one argument
        self._eta = self._aux[0:3]
        self._imu_prev = self._aux[3:10]  # attitude and velocity at the start of the period (imu_over_period)
        self._xdot = a[K.A_XDOT : K.A_XDOT + self.model.x.size]  # the model's derivative, filled in place
        self._sensor_vec = a[K.A_SENS : K.A_SENS + L.SENSOR_SIZE]
        # The period kernel's arguments fixed for the model's, environment's, sensors' and encoder's life.
        model = self.model
        rotors, stages, wrench = model.kernel_arrays
        self._m = (model.kind, model.env, model.flags, model.dt, self._substeps, model.ground, rotors, stages, wrench,
                   model.scratch, *self.environment.kernel_arrays, *self.sensors.kernel_arrays, self._period_s,
                   *self.encoder.kernel_arrays)  # fmt: skip
        # The period's kernel loaded (from numba's cache, or compiled) now, not in the flight's first
        # period, where it stalled the lockstep pair for a few hundred ms: one call on copies of its
        # arrays, so that nothing of the simulation moves.
        scratch = lambda v: v.copy() if isinstance(v, np.ndarray) else v  # noqa: E731
        run_period(self._arena.copy(), model.x.copy(), model.p.copy(), -1, 0, False, 0, 0, True,
                   *(scratch(v) for v in self._m))  # fmt: skip
        self._imu_prev_us = -1
        self._t_mark = 0  # perf_counter_ns at which the datagram being handled arrived (PeriodStats)
        self._R = a[K.A_R : K.A_R + 9].reshape(3, 3)  # a view (the arena is contiguous)
        self._steps = 0
        self._time_usec = 0
        self._flight_start_us: int | None = None  # the first armed step: scenario time 0
        self._peer: tuple[str, int] | None = None
        self._state_datagram: bytes | memoryview = b""
        self._last_send_ns = 0  # perf_counter_ns of the last state sent
        self._stopping = False
        self._serving = False
        self._warnings_left = WARNING_BUDGET
        self._set_speedup(config.speedup)
        self._refresh_state()

        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((config.host, config.bind_port))
        except OSError as exc:
            self.sock.close()
            raise OSError(
                f"cannot bind UDP {config.host}:{config.bind_port} ({exc.strerror or exc}); "
                f"is another quad-sitl --instance {config.instance} running?"
            ) from exc

    # ------------------------------------------------------------------ reporting

    @property
    def time_usec(self) -> int:
        """Simulated time of the current state, microseconds (step_count * period)."""
        return self._time_usec

    def describe(self) -> str:
        c = self.config
        h = c.home
        return (
            f"quad-sitl: instance {c.instance} (sysid {c.system_id}), UDP {c.host}:{c.bind_port}, "
            f"rate {c.rate} Hz (physics {c.physics_rate} Hz, {c.substeps} RK4 steps, {c.formulation.value}), "
            f"speedup {self._speedup:g}, home {h.lat:.7f},{h.lon:.7f},{h.alt:g} heading {c.heading_deg:g}, "
            f"seed {c.seed}"
        )

    def _say(self, text: str) -> None:
        print(f"quad-sitl: {text}", file=self.err, flush=True)

    def _warn(self, text: str) -> None:
        if self._warnings_left > 0:
            self._warnings_left -= 1
            self._say(text + ("" if self._warnings_left else " (further warnings are only counted)"))

    # ------------------------------------------------------------------ running

    def request_stop(self) -> None:
        """Leave the loop at the next opportunity (safe from a signal handler or another thread)."""
        self._stopping = True

    def run(self) -> int:
        """Serve until stopped. Returns the exit code: 0 when stopped, 1 when the simulation failed."""
        code = 0
        self._serving = True
        # What exists now lives as long as the run: out of the collector's way (as in the autopilot), so
        # that a full collection does not walk numba's and numpy's objects in the middle of a period.
        gc.collect()
        gc.freeze()
        try:
            self._loop()
        except StopRequested:
            pass
        except (NonFiniteStateError, SingularAttitudeError) as exc:
            self._say(f"simulation stopped: {exc}")
            code = 1
        finally:
            self._stopping = True
            self.close()
        return code

    def close(self) -> None:
        """Close the socket, write the log, print the counters (once)."""
        if self.sock.fileno() < 0:
            return
        self.sock.close()
        if self._log is not None and self.config.log_path is not None:
            try:
                self._log.write(Path(self.config.log_path))
            except OSError as exc:
                self._say(f"cannot write the log {self.config.log_path}: {exc}")
        self.counters.steps = self.stats.steps = self._steps
        self.counters.malformed = self.decoder.malformed
        st = self.stats
        self.counters.period_us = (st.decode_ns + st.plant_ns + st.sensors_ns + st.send_ns) / max(self._steps, 1) / 1000.0
        self.counters.ignored += self.decoder.ignored
        if self._steps:
            self._say(st.summary())
        # Last: tools and tests read the counters from the final line.
        self._say(f"stopped at t = {self._time_usec / 1e6:.3f} s sim; {self.counters.summary()}")

    def _loop(self) -> None:
        sock = self.sock
        # One timeout for good, not one per datagram (settimeout and the arithmetic for it were a
        # per-period cost): after any datagram, and when RESEND_INTERVAL_S passes in silence, the
        # state is re-sent if RESEND_INTERVAL_S has gone by since it was last sent. A silent
        # autopilot is so re-sent to every 0.5 to 1 s. The kernel's receive time-out, not Python's
        # socket time-out: that one polls before every receive, two system calls a period instead of one.
        set_receive_timeout(sock, RESEND_INTERVAL_S)
        # Received into the decoder's buffer: its fast path reads it in place, no bytes object a period.
        decoder = self.decoder
        recv, rx, buf = sock.recvfrom_into, decoder.rx, decoder.buffer
        clock = time.perf_counter_ns
        stats, counters = self.stats, self.counters
        arena, w_cmd = self._arena, self._w_cmd
        resend_ns = int(RESEND_INTERVAL_S * 1e9)
        while not self._stopping:
            t0 = clock()
            try:
                n, addr = recv(rx)
            except (BlockingIOError, TimeoutError):  # SO_RCVTIMEO ran out (EAGAIN)
                n = -1
            except OSError:  # e.g. ICMP port unreachable from an earlier send to a vanished autopilot
                continue
            t1 = clock()
            stats.wait_ns += t1 - t0
            if n >= 0:
                # The period's datagram, nearly every one: the autopilot's answer to the state, checked
                # and turned into rotor speeds in one compiled call; what that call does is what
                # _dispatch and _on_controls do with it. Anything else (a new peer, a hold, a stale
                # or bad frame, parameter or command traffic) takes the general path.
                if addr == self._peer and not self._holding():
                    code, mode = rotor_commands(buf, n, arena, self._time_usec, self._w_max)
                    if code != CMD_OTHER:
                        counters.datagrams += 1
                        if code == CMD_CLIPPED:
                            counters.clipped += 1
                        self._t_mark = t1
                        self._advance(w_cmd, armed=(mode & ARMED_FLAG) != 0)
                        continue  # the state was just sent: no re-send due
                ignored = decoder.ignored  # (a stray packet is told from a valid but unused message by it)
                self._dispatch(decoder.decode_received(n), addr, t1, ignored)
            if self._peer is not None and clock() - self._last_send_ns >= resend_ns:
                self.counters.resends += 1
                self._send_state(heartbeat=True)
                self._restart_pacing()  # the autopilot was away: no catching up afterwards

    def _dispatch(self, msgs: list, addr: tuple[str, int], t_recv: int, ignored: int) -> None:
        """The decoded messages of one datagram from addr; ``ignored``: the decoder's count before it."""
        self._t_mark = t_recv
        self.counters.datagrams += 1
        if addr != self._peer:
            if not msgs and self.decoder.ignored == ignored:
                return  # not one valid MAVLink frame: a stray packet does not take the autopilot's place
            if self._peer is not None:
                self.counters.reconnects += 1
            self._peer = addr
            self._send_state(heartbeat=True)  # a new autopilot: give it the current state at once
            self._restart_pacing()
        for msg in msgs:
            if type(msg) is ActuatorControls:
                self._on_controls(msg)
            elif type(msg) is ParamSet:
                self._on_param_set(msg)
            elif type(msg) is ParamRequestRead:
                self._on_param_read(msg)
            elif type(msg) is ParamRequestList:
                self._on_param_list(msg)
            elif type(msg) is CommandLong:
                self._on_command(msg)

    # ------------------------------------------------------------------ lockstep

    def _on_controls(self, msg: ActuatorControls) -> None:
        if msg.time_usec != self._time_usec:
            self.counters.stale += 1  # a duplicate, or an answer to an older state
            return
        if self._holding():
            # SIM_HOLD_T reached: keep the answer and do not advance. The loop re-sends the state
            # every RESEND_INTERVAL_S, so the autopilot's link stays up while a ground station arms,
            # uploads or sets parameters; whatever it does then happens at this one instant.
            self._held = msg
            return
        c1, c2, c3, c4 = msg.controls
        if command_speeds(self._arena, float(c1), float(c2), float(c3), float(c4), self._w_max) == CMD_CLIPPED:
            self.counters.clipped += 1
        self._advance(self._w_cmd, armed=bool(msg.mode & ARMED_FLAG))

    def _advance(self, w: np.ndarray, armed: bool = True) -> None:
        """One control period with rotor speed commands w (rad/s), then the new state out.

        The period's work is one compiled call (``sitl.period.run_period``: environment, plant,
        truth, sensors and, unless a fix or a battery report comes in it, the datagram); the owners'
        Python parts run around it.
        """
        clock, stats = time.perf_counter_ns, self.stats
        t0 = clock()
        if self._t_mark:  # called for a datagram just received (not, say, from a test directly)
            stats.decode_ns += t0 - self._t_mark
            self._t_mark = 0
        steps = self._steps
        if steps == 0:
            stats.cpu_start_ns = time.process_time_ns()
        if w is not self._w_cmd:
            self._w_cmd[:] = w
        env = self.environment
        t_us = self._time_usec
        t = t_us / 1e6
        if self._flight_start_us is None and armed:
            self._flight_start_us = t_us
            env.start_flight(t)
        self._environment_step(t)
        row = env.begin_step(t, self._period_s)
        sensors = self.sensors
        k = sensors.begin_period()
        steps += 1
        now_us = steps * self._period_us
        # The datagram is framed in the kernel unless a fix or a battery report is to go in it.
        battery_due = steps % self._batt_every == 0
        frame = not (battery_due or sensors.fix_due(now_us))
        model = self.model
        n = run_period(self._arena, model.x, model.p, row, k, self._imu_prev_us == t_us, self._motors_off, now_us, frame,
                       *self._m)  # fmt: skip
        model.advanced(self._substeps, n != NOT_FINITE)  # raises if the state is no longer finite
        # (The counters' and stats' step counts are written on close: no field writes a period.)
        self._steps = steps
        self._time_usec = now_us
        self._imu_prev_us = now_us
        if frame:
            sensors.end_period(now_us)  # no fix this period: only its index advances
            self._state_datagram = self.encoder.view(n)
            t2 = clock()
            stats.plant_ns += t2 - t0
        else:
            t1 = clock()
            stats.plant_ns += t1 - t0
            gps = sensors.end_period(now_us)
            battery = self._battery_report() if battery_due else None
            self._state_datagram = self.encoder.period_view(now_us, self._truth, self._sensor_vec, gps, battery)
            t2 = clock()
            stats.sensors_ns += t2 - t1
        if self._log is not None:
            self._log.append(now_us / 1e6, model.x, self._eta, model.w)
        if env.param_changes:
            for name, value in env.drain_param_changes():  # a push, twist or gust ended: its trigger is back to default
                self._send_param(name, value)
        if self._speedup > 0.0:
            t3 = clock()
            self._pace()  # not work: left out of the sections
            t2 += clock() - t3
        # _send_state, inline (two calls fewer a period).
        if steps % self._steps_per_second == 0:
            self._send(self.encoder.heartbeat_origin(now_us, self.config.home))
        try:
            self.sock.sendto(self._state_datagram, self._peer)
        except OSError:  # the autopilot's port is gone; it will come back from somewhere
            self.counters.send_errors += 1
        self._last_send_ns = t3 = clock()
        stats.send_ns += t3 - t2

    def _environment_step(self, t: float) -> None:
        """The scenario events due and the plant's parameters for the next period, at sim time t.

        The scenario's times and the environment's random stream count from the vehicle's first
        armed step, not from process start: a ground station arms on whichever step the wall clock
        lets it, and the same seed and scenario must give the same flight however long the
        vehicle waited on the ground.
        """
        env = self.environment
        runner = self.runner
        if runner is not None and not runner.done and self._flight_start_us is not None:
            t_flight = (self._time_usec - self._flight_start_us) / 1e6  # from integers: exact at any start
            due = runner.next_time
            # Asking the runner a period early is harmless (it applies only what is due), so this
            # condition need only include every period with something to do; it skips the dict
            # snapshot of _apply_scenario the rest of the time.
            if self._scenario_ramps or (due is not None and due - t_flight <= self._period_s):
                self._apply_scenario(t_flight)
        if env.plant_params_version != self._plant_version:
            model = self.model
            self._plant_version = env.plant_params_version
            model.params = env.plant_params()
            self._w_max = model.params.w_max
            self._sync_battery_params()  # the rotor drag constant b (SIM_YAWDRAG_SCL) is the plant's

    def _apply_scenario(self, t: float) -> None:
        before = self.environment.param_values()
        try:
            applied = self.runner.apply(t, self.environment)
        except ValueError as exc:  # validated on load; a value the environment still refuses is skipped
            self._warn(f"t = {t:.3f} s: scenario event not applied: {exc}")
            applied = []
        if applied:
            for text in applied:
                self._say(f"scenario: {text}")
            sensors = False
            battery = False
            for name, value in self.environment.param_values().items():
                if before[name] != value:  # keep the autopilot's copy of the SIM_* table in step
                    self._send_param(name, value)
                    sensors = sensors or name in self._sensor_names
                    battery = battery or name.startswith("SIM_BATT_")
            if sensors:
                self._sync_sensor_params()
            if battery:
                self._sync_battery_params()
        self._sync_speedup()  # a ramp may move SIM_SPEEDUP without an event

    def _refresh_state(self) -> None:
        """Observe the model, sample the sensors and frame the period's datagram (and the log row).

        Called once per simulated period (and once at start): a re-sent state is the same datagram,
        so the sensors' random streams advance with simulated time only, never with the wall clock.
        """
        self._frame_state(*self._sample())

    def _sample(self, load: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """The period's truth (into self._truth) and (HIL_SENSOR, HIL_GPS or None, BATT or None) vectors.

        load: the rotor speeds (rad/s) of the period just flown, for the battery; None when none was.
        """
        model = self.model
        # On the ground the derivative has the ground's reaction in it: the accelerometer reads -g there.
        integrate = self._imu_prev_us == self._time_usec - self._period_us  # else the first period (or the same instant again)
        if load is None:
            load, off = self._w_cmd, -1
        else:
            off = self._motors_off
        truth_of_period(self._form, model.x, model.w, model.p, model.env, model.flags, model.scratch, model.ground,
                         self._xdot, self._truth, self._aux, self._R, self._period_s, integrate, load, off,
                         self._batt_load)  # fmt: skip
        self._imu_prev_us = self._time_usec
        sensors, gps = self.sensors.sample(self._time_usec, self._truth)
        battery = self._battery_report() if self._steps % self._batt_every == 0 else None
        return sensors, gps, battery

    def _frame_state(self, sensors: np.ndarray, gps: np.ndarray | None, battery: np.ndarray | None) -> None:
        """The period's datagram (kept for re-sends) and the log row."""
        # A view of the encoder's buffer, not bytes: it is sent, and re-sent, only until the next period frames over it.
        self._state_datagram = self.encoder.period_view(self._time_usec, self._truth, sensors, gps, battery)
        if self._log is not None:
            model = self.model
            self._log.append(self._time_usec / 1e6, model.x, self._eta, model.w)

    def _battery_report(self) -> np.ndarray:
        """Step the battery over the periods since the last report; the BATT vector of its reading.

        One step of ``sitl.battery.step`` per report (10 Hz), not per period: compiled, the step
        still costs a few us of Python around its kernel (it was ~20 us before). Its load is the mean shaft power of the periods
        in between (the rotors at w_eq, with 4 w_eq^3 = the mean of sum_i |w_i|^3, give exactly it),
        so the charge and energy drawn are those of the mean power; the current's curvature in the
        power within a 0.1 s window is all that is lost (I = P / E + R P^2 / E^3 + ...).
        """
        acc = self._batt_load
        n, w3 = int(acc[1]), float(acc[0])
        dt = n * self._period_s
        w_eq = (w3 / n / 4.0) ** (1.0 / 3.0) if n else 0.0
        acc[:] = 0.0
        self._batt_state, r = battery_step(self._batt_state, (w_eq, w_eq, w_eq, w_eq), dt, self._batt_params)
        v = self._batt_vec
        v[L.BATT_VOLTAGE] = r.voltage_v
        v[L.BATT_CURRENT] = r.current_a
        v[L.BATT_CONSUMED] = r.consumed_mah
        v[L.BATT_REMAINING] = r.remaining
        v[L.BATT_TEMP] = r.temperature_c
        v[L.BATT_CELLS] = self._batt_params.cells
        v[L.BATT_ENERGY] = self._batt_state.energy_j
        return v

    def _sync_battery_params(self) -> None:
        """The SIM_BATT_* values and the plant's b in force from the next battery step.

        The pack keeps the charge it has delivered: a new SIM_BATT_CAP_AH is a pack of that size
        with as much drawn from it (remaining = 1 - consumed / capacity), as a ground station
        expects of a capacity setting; a changed voltage rescales the discharge curve.
        """
        self._batt_params = BatteryParams.from_sim_params(self.environment.param_values(), self.model.params)

    def _send(self, data: bytes) -> None:
        try:
            self.sock.sendto(data, self._peer)
        except OSError:  # the autopilot's port is gone; it will come back from somewhere
            self.counters.send_errors += 1

    def _send_state(self, heartbeat: bool) -> None:
        if heartbeat:
            self._send(self.encoder.heartbeat_origin(self._time_usec, self.config.home))
        self._send(self._state_datagram)
        self._last_send_ns = time.perf_counter_ns()

    # ------------------------------------------------------------------ pacing

    def _set_speedup(self, speedup: float) -> None:
        self._speedup = speedup
        self._restart_pacing()

    def _restart_pacing(self) -> None:
        self._pace_wall0 = time.perf_counter()
        self._pace_step0 = self._steps

    def _pace(self) -> None:
        """Hold the new state until its wall-clock time: sim time / speedup after the schedule start."""
        due = self._pace_wall0 + (self._steps - self._pace_step0) * self._period_s / self._speedup
        now = time.perf_counter()
        if due > now:
            time.sleep(due - now)
        elif now - due > PACING_SLACK_S:
            self._restart_pacing()

    # ------------------------------------------------------------------ parameters

    def _addressed(self, target_system: int, target_component: int) -> bool:
        return target_system in (0, self.config.system_id) and target_component in (0, SITL_COMPONENT_ID)

    def _send_param(self, name: str, value: float) -> None:
        if self._peer is not None:
            self._send(self.encoder.param_value(name, value, len(SIM_PARAMS), self._param_index[name]))

    def _sync_speedup(self) -> None:
        speedup = self.environment.get_param("SIM_SPEEDUP")
        if speedup != self._speedup:
            self._set_speedup(speedup)

    def _on_param_set(self, msg: ParamSet) -> None:
        if not self._addressed(msg.target_system, msg.target_component):
            self.counters.ignored += 1
            return
        if msg.name not in SIM_PARAM_BY_NAME:
            self.counters.param_rejected += 1
            self._warn(f"PARAM_SET of unknown parameter {msg.name!r} ignored")
            return
        # Applied between two steps: the next period runs with it (the step boundary).
        try:
            value = self.environment.set_param(msg.name, msg.value)
            self.counters.param_sets += 1
        except ValueError as exc:
            self.counters.param_rejected += 1
            self._warn(f"PARAM_SET rejected: {exc}")
            value = self.environment.get_param(msg.name)
        self._sync_speedup()
        if msg.name in self._sensor_names:
            self._sync_sensor_params()
        if msg.name.startswith("SIM_BATT_"):
            self._sync_battery_params()
        self._send_param(msg.name, value)
        held = self._held
        if held is not None and not self._holding():  # released: the period held back runs now
            self._held = None
            self._say(f"t = {self._time_usec / 1e6:.3f} s: hold released")
            self._restart_pacing()
            self._on_controls(held)

    def _holding(self) -> bool:
        hold = self.environment.get_param("SIM_HOLD_T")
        return hold > 0.0 and self._time_usec >= round(hold * 1e6)

    def _sync_sensor_params(self) -> None:
        """Hand the sensors their SIM_* parameters again if any of theirs changed."""
        params = SensorParams.from_sim_params(self.environment.param_values())
        if params != self._sensor_params:
            self._sensor_params = params
            self.sensors.set_params(params)

    def _on_param_read(self, msg: ParamRequestRead) -> None:
        if not self._addressed(msg.target_system, msg.target_component):
            self.counters.ignored += 1
            return
        if 0 <= msg.index < len(SIM_PARAMS):
            name = SIM_PARAMS[msg.index].name
        elif msg.index < 0 and msg.name in SIM_PARAM_BY_NAME:
            name = msg.name
        else:
            self.counters.ignored += 1
            return
        self._send_param(name, self.environment.get_param(name))

    def _on_param_list(self, msg: ParamRequestList) -> None:
        if not self._addressed(msg.target_system, msg.target_component):
            self.counters.ignored += 1
            return
        for name, value in self.environment.param_values().items():
            self._send_param(name, value)

    # ------------------------------------------------------------------ commands

    def _on_command(self, msg: CommandLong) -> None:
        """COMMAND_LONG: MAV_CMD_INJECT_FAILURE is carried out and ACKed; any other command is UNSUPPORTED.

        Sensor units go to the sensors (ValueError: UNSUPPORTED); FAILURE_UNIT_SYSTEM_MOTOR turns
        rotors off and on (``motor_failure``). Applied between two steps: the next period has it.
        The autopilot re-sends a command whose ACK it missed: applying one twice changes nothing.
        """
        if not self._addressed(msg.target_system, msg.target_component):
            self.counters.ignored += 1
            return
        self.counters.commands += 1
        if msg.command == mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN:
            return self._on_reboot(msg)
        result = mavlink.MAV_RESULT_UNSUPPORTED
        if msg.command == mavlink.MAV_CMD_INJECT_FAILURE:
            unit, kind, instance = (_rounded(p) for p in msg.params[:3])
            if unit is None or kind is None or instance is None:
                result = mavlink.MAV_RESULT_DENIED
            elif unit == mavlink.FAILURE_UNIT_SYSTEM_MOTOR:
                self._motors_off, result = motor_failure(self._motors_off, kind, instance)
            elif unit in _FAILURE_UNIT_NAMES:
                try:
                    self.sensors.inject(unit, kind, instance)
                    result = mavlink.MAV_RESULT_ACCEPTED
                except ValueError as exc:
                    self._warn(f"failure injection not supported: {exc}")
            if result == mavlink.MAV_RESULT_ACCEPTED:
                entry = mavlink.enums["FAILURE_TYPE"].get(kind)
                kind_name = entry.name.removeprefix("FAILURE_TYPE_").lower() if entry is not None else str(kind)
                self._say(f"t = {self._time_usec / 1e6:.3f} s: failure {_FAILURE_UNIT_NAMES[unit]} {kind_name} "
                          f"instance {instance}" + (f" (motors off: {self._motors_off:04b})"
                                                    if unit == mavlink.FAILURE_UNIT_SYSTEM_MOTOR else ""))  # fmt: skip
        if self._peer is not None:
            self._send(self.encoder.command_ack(msg.command, result, msg.source_system, msg.source_component))

    def _on_reboot(self, msg: CommandLong) -> None:
        """MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: a new run at t = 0 with a new seed, as a fresh start (sitl.reset)."""
        from sitl.reset import on_reboot_command  # sitl.reset imports this module

        on_reboot_command(self, msg)


def set_receive_timeout(sock: socket.socket, seconds: float) -> None:
    """Make ``sock`` blocking with a kernel receive time-out (SO_RCVTIMEO): a receive that waits longer
    raises BlockingIOError, in the one system call of the receive itself."""
    sock.settimeout(None)
    if sys.platform == "win32":  # a DWORD of milliseconds
        value = struct.pack("<L", max(1, int(seconds * 1000)))
    else:  # a struct timeval
        value = struct.pack("@ll", int(seconds), int((seconds % 1.0) * 1e6))
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, value)


def _sensor_param_names() -> frozenset[str]:
    """The SIM_* names the sensors read: those whose change changes SensorParams.from_sim_params.

    Found by trying each parameter at another valid value, so that the server needs no list of its
    own (the sensor models own their parameters); a scenario ramp of a wind parameter then costs
    no SensorParams rebuild (~13 us) per period.
    """
    base = SensorParams.from_sim_params({})
    names = []
    for d in SIM_PARAMS:
        other = d.max if d.max != d.default else d.min
        if SensorParams.from_sim_params({d.name: other}) != base:
            names.append(d.name)
    return frozenset(names)


def install_signal_handlers(server: SimServer) -> None:
    """SIGINT and SIGTERM stop the server cleanly (log written, counters printed, exit code 0)."""

    def handler(signum, frame) -> None:
        if server._stopping:
            return  # already shutting down: let the log be written
        server.request_stop()
        if server._serving:
            raise StopRequested()  # leave a blocking receive or a pacing sleep at once

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


# ---------------------------------------------------------------- commands (failure injection)

_FAILURE_UNIT_NAMES = {
    mavlink.FAILURE_UNIT_SENSOR_GYRO: "gyro", mavlink.FAILURE_UNIT_SENSOR_ACCEL: "accel",
    mavlink.FAILURE_UNIT_SENSOR_MAG: "mag", mavlink.FAILURE_UNIT_SENSOR_BARO: "baro",
    mavlink.FAILURE_UNIT_SENSOR_GPS: "gps", mavlink.FAILURE_UNIT_SYSTEM_MOTOR: "motor",
}  # fmt: skip


def _rounded(x: float) -> int | None:
    """A COMMAND_LONG parameter as PX4 reads an integer from it (x + 0.5 truncated); None if not finite."""
    return int(x + 0.5) if math.isfinite(x) and abs(x) < 2.0**31 else None


def motor_failure(mask: int, kind: int, instance: int) -> tuple[int, int]:
    """(new motors-off mask, MAV_RESULT) of INJECT_FAILURE(motor, kind, instance), as PX4's ``failure motor``.

    Types OK (restore) and OFF only; instance 1..4 is that rotor, 0 all of them.
    """
    if kind not in (mavlink.FAILURE_TYPE_OK, mavlink.FAILURE_TYPE_OFF):
        return mask, mavlink.MAV_RESULT_UNSUPPORTED
    if not 0 <= instance <= MOTOR_COUNT:
        return mask, mavlink.MAV_RESULT_DENIED
    bits = (1 << MOTOR_COUNT) - 1 if instance == 0 else 1 << (instance - 1)
    return (mask | bits if kind == mavlink.FAILURE_TYPE_OFF else mask & ~bits), mavlink.MAV_RESULT_ACCEPTED
