"""The data-link-loss failsafe (NAV_DLL_ACT after COM_DL_LOSS_T without a ground-station HEARTBEAT).

Decision logic (pure ``evaluate`` / ``heartbeat``): silence on both clocks, once a ground station
had been heard; the action once per loss, not in Land, waiting for a take-off; the regained link
announced and the failsafe mode kept; PX4's Return after a finished mission with NAV_DLL_ACT 0.
In process: the application's HEARTBEAT filter and parameter routing; a flight of the real flight
code with a simulated wall clock at speed-ups 5 and 0.5. End to end (real processes at speed-up 5):
a ground station that stops, measured against a passive listener that sends nothing.
"""

from __future__ import annotations

import math
import socket
import threading
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.commander.failsafe import FailsafeAction
from autopilot.commander.link_loss import (
    LINK_LOSS_PARAMS,
    LOST_TEXT,
    REGAINED_TEXT,
    LinkLoss,
    LinkLossParams,
    LinkLossState,
    evaluate,
    heartbeat,
    sim_seconds,
)
from autopilot.commander.modes import FlightMode
from autopilot.estimation.estimate import Estimate
from autopilot.events import MAV_SEVERITY_CRITICAL, MAV_SEVERITY_INFO, MAV_SEVERITY_WARNING, ModeChanged, StatusText
from autopilot.mavlink.links import parse_endpoint
from autopilot.parameters import INT32, ParamError, ParamStore
from quadsim.gcs import GroundStation, px4_mode_name
from quadsim.launcher import VehicleProcesses
from tests.inprocess import make_flight

RETURN = LinkLossParams(action=2, timeout=2.0)
HOLD_MODE, MISSION, LAND = FlightMode.HOLD, FlightMode.MISSION, FlightMode.LAND


def _heard(wall: float = 100.0, sim: float = 50.0) -> LinkLossState:
    return heartbeat(LinkLossState(), wall, sim)[0]


# ------------------------------------------------------------------ the decision logic


def test_parameters_are_px4s_names_types_and_defaults():
    store = ParamStore(None)
    act, loss_t = store.definition("NAV_DLL_ACT"), store.definition("COM_DL_LOSS_T")
    assert (act.ptype, act.default, act.min, act.max) == (INT32, 0, 0, 3)  # PX4: 0 disabled by default
    assert (loss_t.ptype, loss_t.default, loss_t.unit) == (INT32, 10, "s")  # PX4: 10 s
    assert {d.name for d in LINK_LOSS_PARAMS} == {"NAV_DLL_ACT", "COM_DL_LOSS_T"}
    with pytest.raises(ParamError, match="out of range"):
        store.set("NAV_DLL_ACT", 5)  # PX4's terminate: no flight termination here
    with pytest.raises(ParamError, match="out of range"):
        store.set("COM_DL_LOSS_T", 0)
    assert LinkLossParams.from_store({"NAV_DLL_ACT": 3.0}) == LinkLossParams(action=3, timeout=10.0)
    with pytest.raises(ValueError, match="0, 1, 2 or 3"):
        LinkLossParams(action=6)
    # No RC on this vehicle: the RC-loss parameters stay informational.
    assert store.get("COM_RC_IN_MODE") == 4 and "COM_RC_LOSS_T" not in store


def test_nothing_is_lost_before_a_ground_station_was_ever_heard():
    state, d = evaluate(LinkLossState(), 1e6, 1e6, RETURN, HOLD_MODE, flying=True)
    assert d is None and not state.lost and not state.seen


@pytest.mark.parametrize(
    "wall_age, sim_age, lost",
    [
        (2.01, 2.01, True),
        (1.99, 10.0, False),  # speed-up 5: the next 1 Hz heartbeat is 5 s of sim away, the wall says alive
        (30.0, 1.99, False),  # a stalled or paused simulation: nothing flew
        (2.0, 2.0, False),  # strictly longer than the time-out, as PX4's hrt_elapsed_time > COM_DL_LOSS_T
    ],
)
def test_loss_needs_silence_longer_than_com_dl_loss_t_on_both_clocks(wall_age, sim_age, lost):
    state, d = evaluate(_heard(100.0, 50.0), 100.0 + wall_age, 50.0 + sim_age, RETURN, HOLD_MODE, flying=True)
    assert state.lost is lost
    if lost:
        want = (FailsafeAction.RETURN, MAV_SEVERITY_CRITICAL, f"{LOST_TEXT}: returning")
        assert (d.action, d.severity, d.text) == want
    else:
        assert d is None
    # No wall clock at all (an in-process caller without one) counts as silent: the sim clock decides.
    assert evaluate(_heard(100.0, 50.0), None, 52.5, RETURN, HOLD_MODE, flying=True)[0].lost


def test_action_once_per_loss_then_regained_announced_and_the_next_loss_acts_again():
    state, d = evaluate(_heard(), 103.0, 53.0, RETURN, HOLD_MODE, flying=True)
    assert d.action is FailsafeAction.RETURN and state.acted
    for k in range(1, 50):  # the vehicle flies Return; the operator may even pick another mode: no re-trigger
        mode = HOLD_MODE if k > 25 else FlightMode.RETURN
        state, d = evaluate(state, 103.0 + 0.1 * k, 53.0 + 0.1 * k, RETURN, mode, True)
        assert d is None
    state, regained = heartbeat(state, 110.0, 60.0)
    assert (regained.action, regained.severity, regained.text) == (
        FailsafeAction.WARN, MAV_SEVERITY_INFO, REGAINED_TEXT)
    assert not state.lost and not state.acted
    assert heartbeat(state, 111.0, 61.0)[1] is None  # announced once
    state, d = evaluate(state, 113.5, 63.5, RETURN, HOLD_MODE, True)
    assert d.action is FailsafeAction.RETURN


@pytest.mark.parametrize("act, action, verb",
                         [(1, FailsafeAction.HOLD, "holding"), (3, FailsafeAction.LAND, "landing")])
def test_hold_and_land_actions(act, action, verb):
    _, d = evaluate(_heard(), 110.0, 60.0, LinkLossParams(act, 2.0), MISSION, True)
    assert (d.action, d.text) == (action, f"{LOST_TEXT}: {verb}")


def test_disabled_only_announces_except_after_a_finished_mission():
    off = LinkLossParams(action=0, timeout=2.0)
    state, d = evaluate(_heard(), 103.0, 53.0, off, HOLD_MODE, True)
    assert (d.action, d.severity, d.text) == (FailsafeAction.WARN, MAV_SEVERITY_WARNING, LOST_TEXT)
    state, d = evaluate(state, 104.0, 54.0, off, MISSION, True, mission_finished=lambda: False)
    assert d is None  # a mission still flying goes on
    state, d = evaluate(state, 105.0, 55.0, off, MISSION, True, mission_finished=lambda: True)
    assert d.action is FailsafeAction.RETURN  # PX4: no RC, no DLL action, mission done: return


def test_mission_finished_is_asked_only_when_a_lost_links_action_is_decided_in_mission_mode():
    off = LinkLossParams(action=0, timeout=2.0)
    asked = []

    def finished() -> bool:
        asked.append(True)
        return True

    state = _heard()
    for k in range(10):  # heard 1.0 s ago at most: the link is up, nothing to decide
        state, d = evaluate(state, 100.0 + 0.1 * k, 50.0 + 0.1 * k, off, MISSION, True, mission_finished=finished)
        assert d is None
    state, d = evaluate(state, 103.0, 53.0, off, HOLD_MODE, True, mission_finished=finished)
    assert asked == [] and d.action is FailsafeAction.WARN  # lost in Hold: the mission does not matter
    state, d = evaluate(state, 104.0, 54.0, off, MISSION, True, mission_finished=finished)
    assert len(asked) == 1 and d.action is FailsafeAction.RETURN
    state, d = evaluate(state, 105.0, 55.0, off, MISSION, True, mission_finished=finished)
    assert len(asked) == 1 and d is None  # acted once: not asked again


def test_not_acted_on_in_land_nor_on_the_ground_but_once_out_of_them():
    state, d = evaluate(_heard(), 103.0, 53.0, RETURN, LAND, True)
    assert (d.action, d.text) == (FailsafeAction.WARN, LOST_TEXT)  # PX4 ignores the loss while landing
    state, d = evaluate(state, 104.0, 54.0, RETURN, LAND, True)
    assert d is None and not state.acted
    state, d = evaluate(state, 105.0, 55.0, RETURN, HOLD_MODE, True)  # Land left while the link is still lost
    assert d.action is FailsafeAction.RETURN
    # Armed on the ground: announced, then acted on at the take-off; after the touchdown it would act again.
    ground, d = evaluate(_heard(), 103.0, 53.0, RETURN, HOLD_MODE, flying=False)
    assert d.action is FailsafeAction.WARN
    ground, d = evaluate(ground, 104.0, 54.0, RETURN, FlightMode.TAKEOFF, flying=True)
    assert d.action is FailsafeAction.RETURN
    ground, d = evaluate(ground, 130.0, 80.0, RETURN, FlightMode.RETURN, flying=False)
    assert d is None and not ground.acted


def test_already_in_the_failsafe_mode_is_not_entered_again():
    state, d = evaluate(_heard(), 103.0, 53.0, RETURN, FlightMode.RETURN, True)  # a battery Return flies already
    assert (d.action, d.text) == (FailsafeAction.WARN, LOST_TEXT) and state.acted


def test_a_restarted_simulator_clock_counts_from_its_new_time():
    state, d = evaluate(_heard(100.0, 500.0), 103.0, 1.0, RETURN, HOLD_MODE, True)
    assert d is None and state.last_sim == 1.0
    assert evaluate(state, 103.1, 3.5, RETURN, HOLD_MODE, True)[0].lost


def test_the_simulators_clock_not_the_flight_clock():
    # The flight clock restarts at arming; the simulator's microseconds go on.
    e = Estimate(0.0, np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), t_us=123_456_000)
    assert sim_seconds(e) == 123.456 and sim_seconds(e._replace(t_us=None)) == 0.0


# ------------------------------------------------------------------ in process: the application and the flight code


def test_app_feeds_only_ground_station_heartbeats_and_routes_the_parameters(tmp_path):
    from autopilot.app import AppConfig, AutopilotApp, COMPONENT_ID  # noqa: PLC0415

    config = AppConfig(instance=201, endpoints=(parse_endpoint("udpout:127.0.0.1:9"),), state_dir=tmp_path / "s",
                       sim_port=9)  # fmt: skip
    app = AutopilotApp(config)
    try:
        assert app.flight.commander.failsafes["link_loss"] is app.link_loss
        link = app.links.links[0]

        def hb(mav_type, sysid, compid):
            msg = mavlink.MAVLink_heartbeat_message(mav_type, 8, 0, 0, 4, 3)
            msg.pack(mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid))  # sets the source ids
            app._dispatch_msg(msg, link)

        hb(mavlink.MAV_TYPE_QUADROTOR, 7, 1)  # another vehicle
        hb(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, 250, 191)  # a companion computer
        hb(mavlink.MAV_TYPE_GCS, config.sysid, COMPONENT_ID)  # our own packet looped back
        assert not app.link_loss.state.seen
        hb(mavlink.MAV_TYPE_GCS, 255, 190)
        assert app.link_loss.state.seen and link.last_gcs_heartbeat == app.link_loss.state.last_wall
        app.store.set("NAV_DLL_ACT", 3)
        app._param_changed("NAV_DLL_ACT", 3.0)
        app.store.set("COM_DL_LOSS_T", 4)
        app._param_changed("COM_DL_LOSS_T", 4.0)
        assert app.link_loss.params == LinkLossParams(action=3, timeout=4.0)
    finally:
        app.close()


def _fly_with_a_ground_station(speedup: float, lose_at: float, regain_at: float, seconds: float):
    """The real flight code against the plant, in process: hover at 5 m, a ground station heard at 1 Hz
    of a simulated wall clock (sim time / speed-up) until ``lose_at`` s of sim time and again from
    ``regain_at``. Returns the flight, the failsafe, the mode changes and the status texts (sim time)."""
    f = make_flight()
    loss = LinkLoss(LinkLossParams(action=2, timeout=2.0))
    f.fc.commander.failsafes.add(loss)
    wall0 = 1000.0
    texts, modes, beats = [], [], []
    next_hb = 0.0
    assert f.fc.arm().result == 0 and f.fc.takeoff(5.0).result == 0
    n_sub = int(round(f.period / f.model.dt))
    while f.model.t < seconds:
        t = f.model.t
        wall = wall0 + t / speedup
        if (t < lose_at or t >= regain_at) and wall >= next_hb:
            next_hb = wall + 1.0
            beats.append(t)
            regained = loss.heartbeat(wall, t)
            if regained is not None:
                texts.append((t, regained.text))
        w = f.fc.step(f.estimate(), wall)
        for e in f.fc.drain_events():
            if isinstance(e, StatusText):
                texts.append((t, e.text))
            elif isinstance(e, ModeChanged):
                modes.append((t, e.mode))
        f.model.step(w, n_sub)
        f.track.append(f.model.xi.copy())
    return f, loss, modes, texts, beats


@pytest.mark.parametrize("speedup, expect_sim_delay", [(5.0, 10.0), (0.5, 2.0)])
def test_in_process_flight_returns_after_the_longer_of_the_two_clocks(speedup, expect_sim_delay):
    lose_at = 12.0
    f, loss, modes, texts, beats = _fly_with_a_ground_station(speedup, lose_at, regain_at=lose_at + 16.0, seconds=45.0)
    assert np.diff([t for t in beats if t < lose_at]) == pytest.approx(speedup, abs=0.005)  # 1 Hz, wall clock
    last_hb = max(t for t in beats if t < lose_at)
    (t_return,) = [t for t, m in modes if m is FlightMode.RETURN]
    assert t_return - last_hb == pytest.approx(expect_sim_delay, abs=0.005)  # max(T wall, T sim), to a step
    assert [x for _, x in texts if x.startswith(LOST_TEXT)] == [f"{LOST_TEXT}: returning"]
    assert [x for t, x in texts if x == REGAINED_TEXT and t >= lose_at + 16.0] == [REGAINED_TEXT]
    # The failsafe mode is kept after the regained link, to the touchdown at home (Hold only at the disarm).
    (after,) = [(t, m) for t, m in modes if t > t_return]
    assert after[1] is FlightMode.HOLD and after[0] > lose_at + 16.0
    assert not f.fc.armed and np.hypot(*f.model.xi[:2]) < 0.3 and not loss.lost


# ------------------------------------------------------------------ end to end, real processes


class Listener:
    """A ground station that only listens: it sends nothing, so for the vehicle it is no ground station.

    Records the vehicle's mode changes and status texts with the wall time (time.time) and the
    vehicle's simulated time (the latest time_boot_ms before them).
    """

    def __init__(self, sysid: int) -> None:
        self.sysid = sysid
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.1)
        self.port = self.sock.getsockname()[1]
        self._parser = mavlink.MAVLink(None)
        self._parser.robust_parsing = True
        self.sim = 0.0
        self.clock: list[tuple[float, float]] = []
        """(wall, sim) of every time-stamped message."""
        self.modes: list[tuple[float, float, str]] = []
        self.texts: list[tuple[float, float, str]] = []
        self.ned: list[tuple[float, float, float, float]] = []
        self._lock = threading.Lock()
        self._stop = False
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop:
            try:
                data = self.sock.recv(65535)
            except (socket.timeout, OSError):
                continue
            wall = time.time()
            for m in self._parser.parse_buffer(data) or []:
                if m.get_type() == "BAD_DATA" or m.get_srcSystem() != self.sysid or m.get_srcComponent() != 1:
                    continue
                with self._lock:
                    t_ms = getattr(m, "time_boot_ms", None)
                    if t_ms is not None and t_ms / 1000.0 >= self.sim:
                        self.sim = t_ms / 1000.0
                        self.clock.append((wall, self.sim))
                    kind = m.get_type()
                    if kind == "HEARTBEAT":
                        mode = px4_mode_name(m.custom_mode)
                        if not self.modes or self.modes[-1][2] != mode:
                            self.modes.append((wall, self.sim, mode))
                    elif kind == "STATUSTEXT":
                        self.texts.append((wall, self.sim, m.text))
                    elif kind == "LOCAL_POSITION_NED":
                        self.ned.append((self.sim, m.x, m.y, m.z))

    def wait(self, pred, timeout_wall: float, what: str):
        end = time.time() + timeout_wall
        while time.time() < end:
            with self._lock:
                v = pred(self)
            if v:
                return v
            time.sleep(0.02)
        raise AssertionError(f"listener: no {what} within {timeout_wall} s; "
                             f"modes {self.modes[-3:]}, texts {self.texts[-5:]}")

    def sim_at(self, wall: float) -> float:
        """The vehicle's simulated time at a wall time (linear between the samples around it)."""
        with self._lock:
            walls, sims = zip(*self.clock)
        return float(np.interp(wall, walls, sims))

    def text_after(self, text: str, wall: float):
        return next(((w, s, x) for w, s, x in self.texts if w >= wall and x.startswith(text)), None)

    def close(self) -> None:
        self._stop = True
        self._thread.join(2.0)
        self.sock.close()


def _heartbeat_clock(gcs: GroundStation) -> list[float]:
    """The wall times (time.time) at which ``gcs`` sends its HEARTBEATs, from now on."""
    sent: list[float] = []

    def note(msg, *_args):
        if msg.get_type() == "HEARTBEAT":
            sent.append(time.time())

    gcs.mav.mav.set_send_callback(note)
    return sent


def _reconnect(procs: VehicleProcesses, port: int) -> GroundStation:
    """The ground station comes back on its port (the vehicle's link still sends there)."""
    gcs = GroundStation(f"udpin:127.0.0.1:{port}", target_system=procs.sysid, health_check=procs.check_alive)
    procs.gcs = gcs  # stopped with the processes
    return gcs


SPEEDUP = 5.0
LOSS_T = 3.0
"""COM_DL_LOSS_T of the flight, s: 2 s of slack over the 1 Hz heartbeats for a busy machine, and at
speed-up 5 less than the 5 simulated seconds between two heartbeats (the sim clock alone would fire)."""


def _lose(gcs: GroundStation) -> float:
    """Stop the ground station (its heartbeats with it); returns the wall time of its last HEARTBEAT."""
    sent = _heartbeat_clock(gcs)
    end = time.time() + 3.0
    while len(sent) < 1 and time.time() < end:
        time.sleep(0.05)
    time.sleep(0.3)
    gcs.close()
    assert sent, "the ground station sent no HEARTBEAT in 3 s"
    return sent[-1]


def _assert_loss_timing(wall_delay: float, sim_delay: float) -> None:
    """Silence longer than COM_DL_LOSS_T on both clocks, and acted on as the later of the two crossed it
    (at speed-up 5 that is the wall clock, unless the machine is so busy that the simulation runs slower
    than real time)."""
    assert wall_delay > LOSS_T and sim_delay > LOSS_T, (wall_delay, sim_delay)
    assert min(wall_delay, sim_delay) - LOSS_T < 1.0, (wall_delay, sim_delay)  # a busy machine may stall a step


@pytest.mark.e2e
def test_link_loss_flight_disabled_then_return_and_regained():
    listener = Listener(sysid=0)
    try:
        with VehicleProcesses(speedup=SPEEDUP, default_links=False, seed=5,
                              out=[f"udpout:127.0.0.1:{listener.port}"]) as procs:  # fmt: skip
            listener.sysid = procs.sysid
            gcs = procs.gcs
            port = gcs.port
            gcs.wait_ready(60.0)
            for name, value in {"NAV_DLL_ACT": 0, "COM_DL_LOSS_T": LOSS_T, "RTL_RETURN_ALT": 5.0}.items():
                gcs.set_param(name, value)
            gcs.takeoff(5.0)
            gcs.run_for(20.0)  # 4 s of wall: 5 simulated seconds between heartbeats, > COM_DL_LOSS_T, no loss
            assert not [x for _, _, x in listener.texts if x.startswith(LOST_TEXT)]

            # NAV_DLL_ACT 0: the loss is announced, nothing else happens.
            first_hb = _lose(gcs)
            lost = listener.wait(lambda ls: ls.text_after(LOST_TEXT, first_hb), 15.0, "loss announcement")
            assert lost[2] == LOST_TEXT
            _assert_loss_timing(lost[0] - first_hb, lost[1] - listener.sim_at(first_hb))
            time.sleep(2.0)  # 10 more simulated seconds without a ground station
            assert listener.modes[-1][2] == "HOLD"
            held = np.array([n[1:] for n in listener.ned if n[0] >= lost[1]])
            assert np.ptp(held, axis=0).max() < 0.3 and abs(held[:, 2].mean() + 5.0) < 0.3  # still holding at 5 m
            gcs = _reconnect(procs, port)
            back = listener.wait(lambda ls: ls.text_after(REGAINED_TEXT, lost[0]), 10.0, "regained announcement")

            # NAV_DLL_ACT 2, 15 m north of home: the loss returns the vehicle.
            gcs.set_param("NAV_DLL_ACT", 2)
            home = gcs.home
            lat, lon, _ = home.to_geodetic([15.0, 0.0, 0.0])
            gcs.command_long(mavlink.MAV_CMD_DO_REPOSITION, -1, 0, 0, math.nan, lat, lon, home.alt + 5.0)
            gcs.wait_until(lambda: abs(gcs.position_ned()[0] - 15.0) < 0.5, 40.0, "reposition 15 m north")
            gcs.run_for(5.0)
            start = gcs.position_ned()
            last_hb = _lose(gcs)
            t_return = listener.wait(
                lambda ls: next(((w, s) for w, s, m in ls.modes if w > last_hb and m == "RETURN"), None), 15.0,
                "Return")  # fmt: skip
            wall_delay = t_return[0] - last_hb
            sim_delay = t_return[1] - listener.sim_at(last_hb)
            text = listener.text_after(LOST_TEXT, last_hb)
            assert text[2] == f"{LOST_TEXT}: returning"
            _assert_loss_timing(wall_delay, sim_delay)
            time.sleep(0.4)
            gcs = _reconnect(procs, port)
            regained = listener.wait(lambda ls: ls.text_after(REGAINED_TEXT, t_return[0]), 10.0, "regained")
            mode_then = [m for w, _, m in listener.modes if w <= regained[0]][-1]
            assert mode_then == "RETURN"  # the link is back, the failsafe mode stays
            gcs.wait_heartbeat()
            t_down = gcs.wait_landed(120.0)
            after = [m for w, _, m in listener.modes if w >= t_return[0]]
            assert after in (["RETURN"], ["RETURN", "HOLD"])  # Hold only at the disarm
            down = np.array([n[1:] for n in listener.ned if n[0] <= t_down][-1])
            miss = float(np.hypot(down[0], down[1]))
            assert miss < 0.5 and start[0] > 14.5
            print(f"\nlink loss at speed-up {SPEEDUP:g}, COM_DL_LOSS_T {LOSS_T:g} s. NAV_DLL_ACT 0: {lost[2]!r} "
                  f"{lost[0] - first_hb:.2f} s wall / {lost[1] - listener.sim_at(first_hb):.2f} s sim after the "
                  f"last heartbeat, held within {np.ptp(held, axis=0).max():.3f} m, "
                  f"{back[2]!r}. NAV_DLL_ACT 2: Return {wall_delay:.2f} s wall / {sim_delay:.2f} s sim after the last "
                  f"heartbeat, from {start[0]:.2f} m north; {regained[2]!r} {regained[0] - t_return[0]:.2f} s later, "
                  f"still in Return; touchdown {miss:.2f} m from home, "
                  f"{t_down - t_return[1]:.1f} s sim after the Return")
    finally:
        listener.close()
