"""The autopilot process: the flight controller between the simulator link and the ground stations.

One single-threaded loop waits (``Poller``: epoll) on the simulator socket and every ground-station
socket. A state datagram from the SITL is served first and at once:

    estimate -> FlightController.step -> HIL_ACTUATOR_CONTROLS -> Telemetry.tick(sim time)

The answer goes out before the telemetry is built, so the SITL integrates the next period on
the other core while this process sends its streams. Then ground-station messages are dispatched
by type (PARAM_* to the parameter protocol; COMMAND_*, SET_MODE, SET_POSITION_TARGET_LOCAL_NED
and FILE_TRANSFER_PROTOCOL to the command protocol; MISSION_* to the mission protocol; HEARTBEAT
to the link's bookkeeping and, from a ground station, to the link-loss failsafe; PING answered;
REQUEST_DATA_STREAM and anything else ignored), and
every ``WALL_TICK_S`` the wall-clock duties run: protocol time-outs and paced parameter streams,
TCP reconnection, the simulator link's health, the HEARTBEAT fallback.

Parameters: a SIM_* change is relayed to the SITL; any other change rebuilds the flight
controller's settings. A PARAM_VALUE the SITL sends by itself (a push that ended, a scenario
event) updates the vehicle's copy and is announced to the ground stations.

Time spent per control period is measured (``LoopStats``) and printed at exit.
"""

from __future__ import annotations

import gc
import logging
import os
import signal
import socket
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from autopilot.commander.link_loss import LINK_LOSS_PARAM_NAMES, LinkLoss, LinkLossParams
from autopilot.flight import FlightController, FlightMode
from autopilot.mavlink.commands import CommandProtocol
from autopilot.mavlink.links import Endpoint, Link, LinkSet, default_endpoints, open_links
from autopilot.mavlink.mission_protocol import MissionProtocol
from autopilot.mavlink.modes import Profile
from autopilot.mavlink.params_protocol import ParamProtocol
from autopilot.mavlink.poller import Poller
from autopilot.estimation.params import EKF2_PARAMS, EkfParams
from autopilot.estimation.sensor_health import NOISE_PARAMS, SensorNoise
from autopilot.estimation.source import EstimateSource
from autopilot.mavlink.simlink import SimLink, truth_estimate
from autopilot.mavlink.telemetry import Telemetry
from autopilot.commander.geofence_failsafe import GeofenceFailsafe
from autopilot.mavlink.mission_protocol import FENCE, RALLY
from autopilot.navigation.geofence import GEOFENCE_PARAMS, Fence, GeofenceSettings
from autopilot.navigator.mission import MissionState
from autopilot.parameters import ParamError, ParamStore, f32
from autopilot.safety.battery_failsafe import BatteryAction, BatteryFailsafeParams
from autopilot.safety.battery_monitor import BATTERY_PARAM_NAMES, BatteryMonitor
from autopilot.storage import StateDir
from quadcore.wire.ports import AUTOPILOT_COMPONENT_ID as COMPONENT_ID
from quadcore.wire.ports import SITL_BASE_PORT

log = logging.getLogger(__name__)

WALL_TICK_S = 0.005
"""Period of the wall-clock duties (parameter streams are paced in 10 ms chunks)."""
SELECT_TIMEOUT_S = 0.05
"""Longest wait in the selector; signals wake it at once (set_wakeup_fd)."""

_PARAM_MSGS = ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET")
_COMMAND_MSGS = ("COMMAND_LONG", "COMMAND_INT", "SET_MODE", "SET_POSITION_TARGET_LOCAL_NED", "FILE_TRANSFER_PROTOCOL")
_MISSION_MSGS = (
    "MISSION_COUNT", "MISSION_ITEM", "MISSION_ITEM_INT", "MISSION_REQUEST", "MISSION_REQUEST_INT",
    "MISSION_REQUEST_LIST", "MISSION_ACK", "MISSION_CLEAR_ALL", "MISSION_SET_CURRENT",
    "MISSION_REQUEST_PARTIAL_LIST", "MISSION_WRITE_PARTIAL_LIST",
)  # fmt: skip


def default_state_dir(instance: int) -> Path:
    """$XDG_STATE_HOME/quadsim/vehicle-{N+1}, or ~/.local/state/quadsim/vehicle-{N+1}."""
    base = os.environ.get("XDG_STATE_HOME") or os.path.join(os.path.expanduser("~"), ".local", "state")
    return Path(base) / "quadsim" / f"vehicle-{instance + 1}"


@dataclass(frozen=True)
class AppConfig:
    """How one autopilot process is set up (the command line, checked)."""

    instance: int = 0
    """Instance N: system id N + 1, default ports from N (docs/conventions.md)."""
    endpoints: tuple[Endpoint, ...] | None = None
    """Ground-station links; None = the default ones (14550 and 14540 + N)."""
    profile: Profile = Profile.PX4
    """The identity presented to ground stations."""
    state_dir: Path | None = None
    """Where parameters and the mission persist; None = ``default_state_dir(instance)``."""
    sim_port: int | None = None
    """The SITL's UDP port; None = 4560 + N."""
    sim_host: str = "127.0.0.1"
    """The SITL's address."""

    def __post_init__(self) -> None:
        if not 0 <= self.instance <= 254:
            raise ValueError(f"instance must be 0..254 (system id 1..255), got {self.instance}")
        if self.sim_port is not None and not 1 <= self.sim_port <= 65535:
            raise ValueError(f"simulator port must be 1..65535, got {self.sim_port}")

    @property
    def sysid(self) -> int:
        return self.instance + 1

    @property
    def links(self) -> tuple[Endpoint, ...]:
        return tuple(default_endpoints(self.instance)) if self.endpoints is None else self.endpoints

    @property
    def sitl_port(self) -> int:
        return SITL_BASE_PORT + self.instance if self.sim_port is None else self.sim_port

    @property
    def state_path(self) -> Path:
        return default_state_dir(self.instance) if self.state_dir is None else Path(self.state_dir)


@dataclass
class LoopStats:
    """Where the control periods go: each section's time (perf_counter ns, summed over ``steps``).

    perf_counter (~0.2 us a call), not the thread's CPU clock: that clock is a system call, and on
    the test VM a system call in every section makes a step ~20 us slower than it is (the caches
    and TLB it costs). The answer wakes the SITL on this core, which usually preempts this process
    at once: the answer's section holds the SITL's period, the others are this process's own time
    (and whatever else the machine ran meanwhile).
    """

    steps: int = 0
    decode_ns: int = 0
    """Reading and decoding the simulator's datagram (sensors, GPS, truth)."""
    estimator_ns: int = 0
    """EstimateSource.update: sensor health and the EKF."""
    step_ns: int = 0
    """Position check and FlightController.step."""
    answer_ns: int = 0
    """Framing and sending HIL_ACTUATOR_CONTROLS."""
    telemetry_ns: int = 0
    """Telemetry.tick (events and streams due)."""
    wait_ns: int = 0
    """Blocked in the wait (for the SITL or a ground station), wall clock, every step."""
    gcs_msgs: int = 0
    """Ground-station messages dispatched."""
    gcs_ns: int = 0
    """Wall time spent on them."""
    started: float = field(default_factory=time.perf_counter)
    cpu_started: float = field(default_factory=lambda: _cpu_seconds())

    def cpu_per_step_us(self) -> float:
        """Process CPU time (user + system) per control step since the start, us."""
        return (_cpu_seconds() - self.cpu_started) / max(self.steps, 1) * 1e6

    def summary(self) -> str:
        """The sections' time per step and the process's own CPU per step (which also holds the waits'
        and sends' system calls, ground-station messages and the wall-clock duties)."""
        n = max(self.steps, 1)
        wall = time.perf_counter() - self.started
        us = lambda ns: ns / n / 1000.0  # noqa: E731
        busy = self.decode_ns + self.estimator_ns + self.step_ns + self.telemetry_ns
        return (
            f"{self.steps} control steps in {wall:.2f} s wall; per step: "
            f"decode {us(self.decode_ns):.1f} us, estimator {us(self.estimator_ns):.1f} us, "
            f"flight.step {us(self.step_ns):.1f} us, answer (and the SITL's period) {us(self.answer_ns):.1f} us, telemetry "
            f"{us(self.telemetry_ns):.1f} us (sum without the answer {us(busy):.1f} us), waiting "
            f"{us(self.wait_ns):.1f} us; "
            f"{self.gcs_msgs} ground-station messages, {self.gcs_ns / max(self.gcs_msgs, 1) / 1000.0:.1f} us each; "
            f"process CPU {self.cpu_per_step_us():.1f} us per step"
        )


class AutopilotApp:
    """The autopilot process: owns the sockets, the flight controller and the protocols."""

    reboot_request: Any = None
    """The accepted MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN (autopilot.reset.RebootRequest) that ended the loop, if any."""

    def __init__(self, config: AppConfig, err: TextIO | None = None) -> None:
        """Open everything; ValueError/OSError (with a clear message) if a link or folder cannot be opened."""
        self.config = config
        self.err = err if err is not None else sys.stderr
        self.sysid = config.sysid
        self.profile = config.profile
        self.stats = LoopStats()
        self.ignored = 0
        """Ground-station messages no protocol handles (REQUEST_DATA_STREAM, other ids, not for us)."""
        self.handler_errors = 0
        """Messages whose handler raised, and failed periodic duties (logged; the loop goes on)."""
        self._stop = False
        self._step_failures = 0
        self._last_t_usec = -1

        self.state = StateDir(config.state_path)
        self.store = ParamStore(self.state, sysid=self.sysid)
        self.flight = FlightController(self.store.flight_settings())
        self.selector = Poller()
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self.selector.register(self._wake_r, data="wake")
        vehicle = self.flight.settings.vehicle
        self.nav = EstimateSource(self._ekf_params(), self._source(), vehicle.g, truth_estimate,
                                  SensorNoise.from_params(self.store.get))  # fmt: skip
        self.battery = BatteryMonitor(self._battery_params())
        self.flight.prearm_check = self._prearm_failure  # the estimator's checks, then the battery's
        self.geofence = GeofenceFailsafe(self._geofence_settings())
        self.flight.commander.failsafes.add(self.geofence)  # fence, home and GF_* set below and on change
        self.flight.commander.mission_check = lambda: self.geofence.mission_refusal(self.flight.mission)
        self.link_loss = LinkLoss(self._link_loss_params(),
                                  mission_finished=lambda: self.flight.mission_state is MissionState.COMPLETE)
        self.flight.commander.failsafes.add(self.link_loss)  # fed every ground-station HEARTBEAT (_dispatch_msg)
        self._position_valid = False
        self.sim = SimLink(
            self.sysid, config.sitl_port, host=config.sim_host, w_max=vehicle.w_max, g=vehicle.g,
            sim_params=self.store.sim_items, on_origin=self._set_home,
            on_param_value=self._sim_param_value, on_health=self._sim_health, on_failure_ack=self._failure_ack,
        )  # fmt: skip
        self.selector.register(self.sim.fileno(), data="sim")
        try:
            self.links = LinkSet(open_links(config.links, self.sysid, COMPONENT_ID), self.selector)
        except BaseException:
            self.sim.close()
            raise
        self.missions = MissionProtocol(
            self.state, self.send, self.links.broadcast, self.sysid, COMPONENT_ID,
            on_mission_changed=self._mission_changed, on_set_current=self.flight.set_current_item,
            current_seq=lambda: self.flight.mission_seq,
            on_fence_changed=self._fence_changed, on_rally_changed=self._rally_changed,
        )  # fmt: skip
        self.telemetry = Telemetry(
            self.flight, self.links.broadcast, self.send, self.sysid, COMPONENT_ID, self.profile,
            sim_healthy=lambda: self.sim.healthy, mission=lambda: self.missions.mission, nav=self.nav,
            battery=self.battery, geofence=self.geofence,
            list_ids=lambda: (self.missions.list_id(FENCE), self.missions.list_id(RALLY)),
        )  # fmt: skip
        self.params = ParamProtocol(self.store, self.send, self.links.broadcast, self.sysid, COMPONENT_ID,
                                    self.profile, on_change=self._param_changed)  # fmt: skip
        self.commands = CommandProtocol(self.flight, self.store, self.telemetry, self.send, self.links.broadcast,
                                        self.sysid, COMPONENT_ID, self.profile,
                                        on_params_reset=self._params_reset,
                                        inject_failure=self.sim.inject_failure, reboot=self._reboot)  # fmt: skip
        if len(self.missions.mission.items) > 0:
            self.flight.set_mission(self.missions.mission)
        self.geofence.set_fence(self.missions.fence)  # the stored fence and rally points
        self.flight.navigator.rally = self.missions.rally
        self._dispatch: dict[str, Any] = {}
        for kind in _PARAM_MSGS:
            self._dispatch[kind] = self.params.handle
        for kind in _COMMAND_MSGS:
            self._dispatch[kind] = self.commands.handle
        for kind in _MISSION_MSGS:
            self._dispatch[kind] = self.missions.handle

    # ------------------------------------------------------------------ wiring

    def send(self, msg: Any, link: Link) -> None:
        """Reply on one link."""
        link.send(msg)

    def describe(self) -> str:
        """One line about what this process is and where it talks."""
        links = ", ".join(link.name for link in self.links.links) or "none"
        return (f"quad-autopilot vehicle {self.sysid} ({self.profile.name.lower()} profile): simulator "
                f"{self.config.sim_host}:{self.config.sitl_port}, links {links}, state {self.state.path}")  # fmt: skip

    def _ekf_params(self) -> EkfParams:
        return EkfParams.from_store({d.name: self.store.get(d.name) for d in EKF2_PARAMS})

    def _source(self) -> int:
        return int(self.store.get("AHRS_EKF_TYPE"))

    def _set_home(self, origin: Any) -> None:
        self.flight.set_home(origin)
        self.nav.set_home(origin)
        self.geofence.set_home(origin)

    def _geofence_settings(self) -> GeofenceSettings:
        return GeofenceSettings.from_store({d.name: self.store.get(d.name) for d in GEOFENCE_PARAMS})

    def _fence_changed(self, fence: Fence) -> None:
        """An accepted FENCE upload or clear: the failsafe and the mission check use it from the next step."""
        self.geofence.set_fence(fence)
        self.telemetry.mission_changed()  # MISSION_CURRENT.fence_id

    def _rally_changed(self, points: Any) -> None:
        """An accepted RALLY upload or clear: the next Return chooses among these and home."""
        self.flight.navigator.rally = tuple(points)
        self.telemetry.mission_changed()  # MISSION_CURRENT.rally_points_id

    def _link_loss_params(self) -> LinkLossParams:
        return LinkLossParams.from_store({name: self.store.get(name) for name in LINK_LOSS_PARAM_NAMES})

    def _gcs_heartbeat(self, msg: Any, now: float) -> None:
        """A HEARTBEAT that passed the links' checks: a ground station's feeds the link-loss failsafe
        (its time on the wall clock and on the simulator's, the last frame's)."""
        if msg.type != mavlink.MAV_TYPE_GCS:
            return
        regained = self.link_loss.heartbeat(now, max(self._last_t_usec, 0) / 1e6)  # as sim_seconds(est)
        if regained is not None:
            self.telemetry.statustext(regained.text, regained.severity)

    def _battery_params(self) -> BatteryFailsafeParams:
        return BatteryFailsafeParams.from_store({name: self.store.get(name) for name in BATTERY_PARAM_NAMES})

    def _prearm_failure(self) -> str:
        """The flight controller's pre-arm hook: '' or why arming is refused (estimator first, then battery)."""
        return self.nav.prearm_failure() or self.battery.arming_refusal()

    def _battery_report(self, battery: np.ndarray, t_usec: int) -> None:
        """A power-module report from the simulator: the failsafe's announcement and action, at once."""
        try:
            decision = self.battery.update(battery, self.flight.armed, t_usec * 1e-6)
            if decision.announce:
                self.telemetry.statustext(decision.announce, decision.severity)
            self._battery_failsafe(decision.action)
        except Exception:  # noqa: BLE001 - a failsafe bug must not stop the control loop
            self._duty_failed("battery failsafe")

    def _battery_failsafe(self, action: BatteryAction) -> None:
        """Carry out a battery action through the flight controller's commands (PX4: Return, Land).

        Return is not entered from Land (already the safer state) nor again in Return, whose
        landing phase it would restart; if Return is refused (armed but not flying a task) it lands.
        """
        flight = self.flight
        if action is BatteryAction.RETURN:
            if flight.mode in (FlightMode.RETURN, FlightMode.LAND):
                return
            result = flight.return_to_launch()
            if result.result != mavlink.MAV_RESULT_ACCEPTED:
                result = flight.land()
        elif action in (BatteryAction.LAND, BatteryAction.LAND_NOW):
            if flight.mode is FlightMode.LAND:
                return
            result = flight.land()
        else:
            return
        if result.text:
            self.telemetry.statustext(result.text, mavlink.MAV_SEVERITY_WARNING)

    def _failure_ack(self, ack: Any) -> None:
        if ack.result != mavlink.MAV_RESULT_ACCEPTED:
            self.telemetry.statustext(f"Simulator refused failure {ack.unit}/{ack.kind}: result {ack.result}",
                                      mavlink.MAV_SEVERITY_WARNING)  # fmt: skip

    def _param_changed(self, name: str, value: float) -> None:
        if self.store.definition(name).relay_to_sitl:
            self.sim.relay_param(name, value)
            if name in NOISE_PARAMS:  # the health monitor's stuck check knows which sensors are noisy
                self.nav.set_sensor_noise(SensorNoise.from_params(self.store.get))
            return
        if name.startswith("EKF2_") or name == "AHRS_EKF_TYPE":
            self.nav.set_params(self._ekf_params(), self._source())
            return
        if name in LINK_LOSS_PARAM_NAMES:
            self.link_loss.set_params(self._link_loss_params())
            return
        if name in BATTERY_PARAM_NAMES:
            self.battery.set_params(self._battery_params())
            return
        if name.startswith("GF_"):
            self.geofence.set_params(self._geofence_settings())
            return
        self.flight.update_settings(self.store.flight_settings())
        vehicle = self.flight.settings.vehicle
        self.sim.w_max = vehicle.w_max
        self.sim.g = vehicle.g

    def _params_reset(self, names: list[str]) -> None:
        """PREFLIGHT_STORAGE reset: apply each changed parameter as a PARAM_SET would, and re-send it."""
        for name in names:
            self._param_changed(name, self.store.get(name))
            self.params.notify(name)

    def _sim_param_value(self, name: str, value: float) -> None:
        """The SITL's applied value of a SIM_* parameter: keep the vehicle's copy in step."""
        if name not in self.store or not self.store.definition(name).relay_to_sitl:
            return
        if f32(self.store.get(name)) == f32(value):
            return
        try:
            self.store.set(name, value, persist=False)  # the simulator's own change (an event ended) is not the user's
        except ParamError as exc:
            log.warning("simulator reports %s = %g, which the autopilot refuses: %s", name, value, exc)
            return
        self.params.notify(name)

    def _sim_health(self, healthy: bool) -> None:
        self.flight.sim_healthy = healthy
        self.telemetry.sim_health_changed(healthy)

    def _mission_changed(self, mission: Any) -> None:
        self.flight.set_mission(mission)
        self.telemetry.mission_changed()

    # ------------------------------------------------------------------ the loop

    def request_stop(self) -> None:
        """Ask the loop to end (signal-safe)."""
        self._stop = True
        try:
            self._wake_w.send(b"\0")
        except OSError:
            pass

    def run(self) -> int:
        """Serve until SIGINT/SIGTERM or ``request_stop``; returns the exit status (0)."""
        previous = {}
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                previous[sig] = signal.signal(sig, lambda *_: self.request_stop())
            except ValueError:  # not the main thread: the caller stops us with request_stop()
                pass
        try:
            self._loop()
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
            self.close()
        return 0

    def _loop(self) -> None:
        wait = self.selector.wait
        perf = time.perf_counter_ns
        stats = self.stats
        next_wall = 0.0
        # Everything built so far lives as long as the process: out of the collector's way, so that a
        # full collection does not walk numba's, numpy's and pymavlink's objects in the middle of a step.
        t_gc = time.process_time()
        gc.collect()
        gc.freeze()
        log.debug("gc.collect + gc.freeze before the loop: %.0f ms CPU", (time.process_time() - t_gc) * 1e3)
        # The per-step counters start after that one-off collection (~0.1-0.3 s of CPU with numba's
        # objects loaded), which is start-up, not a control step's cost.
        load_t0, load_wait0 = time.monotonic(), 0
        stats.started, stats.cpu_started = time.perf_counter(), _cpu_seconds()
        while not self._stop:
            t0 = perf()
            ready = wait(SELECT_TIMEOUT_S)
            stats.wait_ns += perf() - t0
            for fileobj, data in ready:
                if data == "sim":
                    self._on_sim()
                elif data == "wake":
                    try:
                        self._wake_r.recv(64)
                    except OSError:
                        pass
                else:
                    self._on_link(fileobj, data)
            now = time.monotonic()
            if now >= next_wall:
                next_wall = now + WALL_TICK_S
                self._wall_tick()
                if now - load_t0 >= 1.0:
                    waited = stats.wait_ns - load_wait0
                    self.telemetry.load_permille = int(1000 * max(0.0, 1.0 - waited / 1e9 / (now - load_t0)))
                    load_t0, load_wait0 = now, stats.wait_ns

    def _on_sim(self) -> None:
        stats = self.stats
        clock = time.perf_counter_ns
        t0 = clock()
        frame = self.sim.read()
        t1 = clock()
        stats.decode_ns += t1 - t0
        if frame is None:
            return
        t_usec = frame.t_us
        flight = self.flight
        if t_usec < self._last_t_usec:
            self._sim_restarted()
        self._last_t_usec = t_usec
        if frame.battery is not None:  # 10 Hz; before the step, so that a failsafe's mode flies this step
            self._battery_report(frame.battery, t_usec)
        t_est = t1
        now = None
        try:
            est = self.nav.update(frame)
            t_est = clock()
            self._check_position(self.nav.position_valid)
            now = time.monotonic()  # the step's one wall-clock reading (the flight clock, the telemetry's stall watch)
            w = flight.step(est, now)
        except Exception:  # noqa: BLE001 - a flight-code bug must not take the process and its links down
            w = self._step_failed()
        t2 = clock()
        self.sim.answer(t_usec, w, flight.armed)
        t3 = clock()
        links = self.links
        links.hold()  # the step's telemetry: one datagram per link
        try:
            self.telemetry.tick(t_usec, w, now)
        except Exception:  # noqa: BLE001 - lost telemetry is bad, a vehicle without control is worse
            self._duty_failed("telemetry")
        links.release()
        t4 = clock()
        stats.steps += 1
        stats.estimator_ns += t_est - t1
        stats.step_ns += t2 - t_est
        stats.answer_ns += t3 - t2
        stats.telemetry_ns += t4 - t3

    def _check_position(self, valid: bool) -> None:
        """Tell the flight code whether the position can be trusted; its loss in flight is a failsafe.

        Sensor and estimator events (a failed sensor, a GPS glitch, a reset) go out as STATUSTEXT here,
        on the step they happen.
        """
        for severity, text in self.nav.drain_events():
            self.telemetry.statustext(text, severity)
        self.flight.position_valid = valid
        if self._position_valid and not valid and self.flight.armed:
            self.flight.position_lost()
        self._position_valid = valid

    def _reboot(self, cmd: Any, link: Link) -> Any:
        """MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: accepted, the loop ends and the start-up runs again (autopilot.reset)."""
        from autopilot import reset

        request, result = reset.accept(cmd.p1, cmd.p3, cmd.p4, cmd.p5, cmd.p6, self.flight.armed)
        if request is not None:
            self.reboot_request = request
            reset.quiesce(self)
        return result

    def _sim_restarted(self) -> None:
        # A new simulator run (its clock went back): the vehicle is where that run put it, not where
        # the flight controller was flying it. Stop the motors rather than fly on a teleported state.
        if self.flight.armed:
            self.flight.disarm(force=True)
            self.telemetry.statustext("Simulator restarted: motors stopped", mavlink.MAV_SEVERITY_WARNING)

    def _duty_failed(self, what: str) -> None:
        self.handler_errors += 1
        if self.handler_errors <= 10:
            log.exception("%s failed (the loop goes on)", what)

    def _step_failed(self) -> np.ndarray:
        self._step_failures += 1
        if self._step_failures <= 3:
            log.exception("FlightController.step failed; rotors commanded off")
            self.telemetry.statustext("Flight controller error: rotors off (see the autopilot log)",
                                      mavlink.MAV_SEVERITY_EMERGENCY)  # fmt: skip
        return np.zeros(4)

    def _on_link(self, sock: Any, link: Link) -> None:
        perf = time.perf_counter_ns
        t0 = perf()
        msgs = self.links.read(sock, link)
        for msg in msgs:
            self._dispatch_msg(msg, link)
        if msgs:
            try:
                self.telemetry.flush_events()
            except Exception:  # noqa: BLE001 - as the step's telemetry
                self._duty_failed("telemetry")
        self.stats.gcs_msgs += len(msgs)
        self.stats.gcs_ns += perf() - t0

    def _dispatch_msg(self, msg: Any, link: Link) -> None:
        if msg.get_srcSystem() == self.sysid and msg.get_srcComponent() == COMPONENT_ID:
            self.ignored += 1  # our own packet looped back (a udpin peer echoing)
            return
        kind = msg.get_type()
        try:
            handler = self._dispatch.get(kind)
            if handler is not None:
                if not handler(msg, link):
                    self.ignored += 1
            elif kind == "HEARTBEAT":
                now = time.monotonic()
                link.note_heartbeat(msg, now)
                self._gcs_heartbeat(msg, now)
            elif kind == "PING":
                self._ping(msg, link)
            else:
                self.ignored += 1  # REQUEST_DATA_STREAM (streams are set per message), telemetry of others, ...
        except Exception:  # noqa: BLE001 - one bad message must not stop the vehicle
            self.handler_errors += 1
            log.exception("handling %s from %d/%d failed", kind, msg.get_srcSystem(), msg.get_srcComponent())

    def _ping(self, msg: Any, link: Link) -> None:
        # A request has target 0/0; the answer echoes seq and time_usec, addressed to the requester.
        if msg.target_system == 0 and msg.target_component == 0:
            link.send(mavlink.MAVLink_ping_message(msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()))
        else:
            self.ignored += 1

    def _wall_tick(self) -> None:
        for name, duty in (("simulator link", self.sim.tick), ("parameter protocol", self.params.tick),
                           ("mission protocol", self.missions.tick), ("telemetry", self.telemetry.wall_tick)):  # fmt: skip
            try:
                duty()
            except Exception:  # noqa: BLE001 - one failing duty must not stop the others
                self._duty_failed(name)
        self.links.tick(time.monotonic())

    def close(self) -> None:
        """Close every socket (idempotent)."""
        if getattr(self, "_closed", False):
            return
        self._closed = True
        self.links.close()
        for obj in (self.sim.fileno(), self._wake_r):
            try:
                self.selector.unregister(obj)
            except (KeyError, ValueError):
                pass
        self.sim.close()
        self._wake_r.close()
        self._wake_w.close()
        self.selector.close()


def _cpu_seconds() -> float:
    t = os.times()
    return t.user + t.system


