"""End-to-end flights with real third-party MAVLink clients: MAVSDK, MAVProxy and a plain pymavlink script.

Each test starts its own vehicle (``python -m sitl`` + ``python -m autopilot`` through
``quadsim.launcher.VehicleProcesses``, instance 80..99, sped up) with an extra ``--out
udpout:127.0.0.1:PORT`` link where the client listens, as a user would point MAVSDK at 14540 or
MAVProxy at 14550. The client flies a mission the way its users do; the test checks what the
client itself saw (its own output) and, where useful, what the launcher's ground station saw on
its separate link. Every process a test starts is stopped in ``finally`` blocks.

On failure the message carries the client's last output lines and the vehicle's state as the
launcher's link saw it (mode, armed, landed state, reached items, last status texts); the
launcher keeps the processes' logs of a failed run and prints where.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import socket
import struct
import subprocess
import sys
import threading
import time
from collections import deque
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator, Sequence

import pytest
from pymavlink import mavutil, mavwp

from autopilot.parameters import PARAMS
from quadsim.launcher import VehicleProcesses, VehicleStartError
from quadcore.frames import DEFAULT_HOME

mavlink = mavutil.mavlink

REPO = Path(__file__).resolve().parents[1]
SQUARE = REPO / "missions" / "square.txt"
CLIENT_SCRIPTS = Path(__file__).resolve().parent / "client_scripts"
SPEEDUP = 20.0
"""Simulated seconds per wall second: the ~40 s square flies in a few wall seconds (lockstep keeps it exact)."""
FLIGHT_WALL_S = 60.0
"""Wall-clock cap of one flight, generous for a loaded 2-core CI machine."""

pytestmark = pytest.mark.e2e


# -- helpers shared by the tests ----------------------------------------------------------------------

def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 nobody has bound right now (the client binds it just after)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextmanager
def vehicle(instances: Sequence[int], out_ports: Sequence[int], speedup: float = SPEEDUP) -> Iterator[VehicleProcesses]:
    """A running vehicle on the first free instance of ``instances``, sending to each of ``out_ports``."""
    busy: list[str] = []
    for instance in instances:
        vp = VehicleProcesses(instance=instance, speedup=speedup, default_links=False, ready_timeout=30.0,
                              out=[f"udpout:127.0.0.1:{p}" for p in out_ports])
        try:
            vp.start()
        except VehicleStartError as exc:
            if "in use" in str(exc):
                busy.append(str(exc))
                continue
            raise
        with vp:  # stops both processes on leaving, keeps their logs if the block raised
            yield vp
        return
    pytest.skip("no free instance among %s: %s" % (list(instances), "; ".join(busy)))


def vehicle_report(vp: VehicleProcesses) -> str:
    """The vehicle's state as the launcher's own ground-station link saw it, for failure messages."""
    g = vp.gcs
    if g is None:
        return "(no ground-station link)"
    try:
        pos = g.position_ned().round(2).tolist()
    except Exception as exc:  # no position yet is itself the information
        pos = f"none ({exc})"
    lines = [
        f"vehicle {vp.sysid}: sim time {g.sim_time():.1f} s, mode {g.mode!r}, armed {g.armed}, "
        f"landed_state {g.landed_state}, mission seq {g.mission_seq} state {g.mission_state}, position NED {pos}",
        f"reached {g.reached}",
        f"timeline {g.timeline[-20:]}",
        "status texts: " + " | ".join(f"{t:.1f}s [{sev}] {txt}" for t, sev, txt in g.statustexts[-10:]),
    ]
    problem = vp.check_alive()
    if problem:
        lines.append(problem)
    return "\n".join(lines)


def load_wpl(path: Path) -> list:
    """The items of a QGC WPL 110 file as pymavlink loads them (MISSION_ITEM, float)."""
    loader = mavwp.MAVWPLoader()
    loader.load(str(path))
    return [loader.wp(i) for i in range(loader.count())]


def float32(x: float) -> float:
    """``x`` rounded to the nearest float32, as a float MAVLink field carries it."""
    return struct.unpack("<f", struct.pack("<f", x))[0]


def _param_default(name: str) -> float:
    """The default of one of the vehicle's parameters (a fresh state folder has the defaults)."""
    return next(float(d.default) for d in PARAMS if d.name == name)


def metres_between(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    """Horizontal distance, m (flat earth; fine over tens of metres)."""
    dn = (lat2 - lat1) * 111_319.49
    de = (lon2 - lon1) * 111_319.49 * math.cos(math.radians(lat1))
    return math.hypot(dn, de)


# -- 1. MAVSDK ---------------------------------------------------------------------------------------

def _mavsdk_events(stdout: str) -> list[dict]:
    return [json.loads(line[3:]) for line in stdout.splitlines() if line.startswith("@@ ")]


@pytest.mark.timeout(180)
def test_mavsdk_square_mission() -> None:
    """MAVSDK's stock-example flow: health, Mission-plugin upload, arm, start_mission, progress to the end, landed."""
    pytest.importorskip("mavsdk.asyncio")
    port = free_udp_port()
    with vehicle(range(80, 86), [port]) as vp:
        t0 = time.monotonic()
        cmd = [sys.executable, str(CLIENT_SCRIPTS / "mavsdk_mission.py"), "--url", f"udpin://127.0.0.1:{port}",
               "--sysid", str(vp.sysid), "--side", "10", "--alt", "5", "--timeout", str(FLIGHT_WALL_S)]
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=2.5 * FLIGHT_WALL_S + 60)
            out, rc = proc.stdout + proc.stderr, proc.returncode
        except subprocess.TimeoutExpired as exc:
            out = (exc.stdout or b"").decode(errors="replace") if isinstance(exc.stdout, bytes) else (exc.stdout or "")
            rc = None
        wall = time.monotonic() - t0
        events = _mavsdk_events(out)
        by = {}
        for e in events:
            by.setdefault(e["event"], []).append(e)
        context = (f"\n--- MAVSDK script (rc {rc}, {wall:.1f} s wall), last lines ---\n"
                   + "\n".join(out.splitlines()[-40:]) + "\n--- vehicle ---\n" + vehicle_report(vp))
        print(f"MAVSDK square mission: {wall:.1f} s wall")
        assert rc == 0 and "done" in by, "MAVSDK flight did not complete" + context

        ap = by["autopilot"][0]
        assert ap["sysid"] == vp.sysid and ap["autopilot"] == "PX4" and ap["vehicle"] == "MULTICOPTER", context
        assert 1 in ap["components"], context
        health = by["health"][-1]
        for key in ("gyro", "accel", "mag", "local", "global_", "home", "armable"):
            assert health[key] is True, f"MAVSDK health.{key} is {health[key]}" + context
        home = by["home"][0]
        assert home["lat"] == pytest.approx(DEFAULT_HOME.lat, abs=1e-6), context
        assert home["lon"] == pytest.approx(DEFAULT_HOME.lon, abs=1e-6), context
        assert home["alt"] == pytest.approx(DEFAULT_HOME.alt, abs=0.5), context
        pos0 = by["position"][0]
        assert metres_between(home["lat"], home["lon"], pos0["lat"], pos0["lon"]) < 0.5, context
        assert abs(pos0["rel"]) < 0.5, context

        params = by["params"][0]
        assert params["MAV_SYS_ID"] == vp.sysid, context
        assert params["MIS_TAKEOFF_ALT_before"] == pytest.approx(_param_default("MIS_TAKEOFF_ALT")), context
        assert params["MIS_TAKEOFF_ALT_after"] == pytest.approx(5.5) == params["takeoff_altitude"], context

        # What the vehicle stored from MAVSDK's upload, read back with MissionRaw: four waypoints,
        # then MAVSDK's LAND, 5 m above home, exactly one current item. MAVSDK 4 sends frame 3
        # (GLOBAL_RELATIVE_ALT) inside MISSION_ITEM_INT, older versions 6 (_INT, now deprecated).
        raw = by["downloaded"][0]["items"]
        commands = [it[2] for it in raw]
        assert commands == [mavlink.MAV_CMD_NAV_WAYPOINT] * 4 + [mavlink.MAV_CMD_NAV_LAND], context
        assert [it[0] for it in raw] == list(range(len(raw))), context
        assert [it[3] for it in raw] == [1, 0, 0, 0, 0], context
        assert all(it[1] in (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
                   for it in raw), context
        assert [it[6] for it in raw[:4]] == [pytest.approx(5.0, abs=1e-3)] * 4, context
        # ... and with the Mission plugin, which only accepts what it can map back to its own items
        got, sent = by["mission_downloaded"][0]["items"], by["mission_downloaded"][0]["sent"]
        assert len(got) == len(sent) == 4, context
        for g, s in zip(got, sent):
            assert g[0] == pytest.approx(s[0], abs=1e-7) and g[1] == pytest.approx(s[1], abs=1e-7), context
            assert g[2] == pytest.approx(s[2], abs=1e-3) and g[3] == s[3], context

        summary = by["summary"][-1]
        progress = [tuple(p) for p in summary["progress"]]
        total = by["uploaded"][0]["items"]
        assert all(t == total for _, t in progress), f"progress totals {progress}, uploaded {total}" + context
        currents = [c for c, _ in progress]
        assert currents == sorted(currents), f"progress went backwards: {progress}" + context
        assert set(range(total + 1)) <= set(currents), f"progress skipped items: {progress}" + context
        assert by["finished"][0]["finished"] is True, context
        assert "MISSION" in summary["modes"], f"MAVSDK flight modes {summary['modes']}" + context
        assert summary["in_air_seen"] is True, context
        assert 4.5 <= summary["max_rel_alt"] <= 6.0, f"max relative altitude {summary['max_rel_alt']}" + context
        assert summary["armed"] is False and summary["in_air"] is False, context
        assert summary["landed"] == "ON_GROUND", context
        assert metres_between(home["lat"], home["lon"], summary["final_lat"], summary["final_lon"]) < 1.5, context
        assert abs(summary["final_rel"]) < 0.3, context

        # the launcher's link saw a MISSION_ITEM_REACHED for every MAVLink item MAVSDK uploaded
        reached = {s for s, _ in vp.gcs.reached}
        assert set(range(len(raw))) <= reached, f"MISSION_ITEM_REACHED seqs {sorted(reached)}" + context


# -- 2. MAVProxy -------------------------------------------------------------------------------------

class MavProxy:
    """MAVProxy run interactively, fed commands through its stdin, its console output collected line by line."""

    def __init__(self, port: int, workdir: Path) -> None:
        exe = shutil.which("mavproxy.py", path=str(Path(sys.executable).parent)) or shutil.which("mavproxy.py")
        if exe is None:
            pytest.skip("mavproxy.py not installed")
        env = dict(os.environ, PYTHONUNBUFFERED="1", HOME=str(workdir))  # HOME: no user .mavinit.scr
        self.lines: list[str] = []
        self._cond = threading.Condition()
        self.proc = subprocess.Popen(
            [sys.executable, "-u", exe, f"--master=udpin:127.0.0.1:{port}", "--no-state"],
            cwd=workdir, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            text=True, bufsize=1)
        self._reader = threading.Thread(target=self._read, name="mavproxy-stdout", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            with self._cond:
                self.lines.append(line.rstrip("\n"))
                self._cond.notify_all()
        with self._cond:
            self._cond.notify_all()

    def send(self, command: str) -> int:
        """Type a command; returns the output position it was typed at (for ``expect(since=...)``)."""
        with self._cond:
            mark = len(self.lines)
        assert self.proc.stdin is not None
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()
        return mark

    def expect(self, pattern: str, timeout: float, since: int = 0) -> re.Match:
        """The first output line from ``since`` on that matches ``pattern``; AssertionError after ``timeout`` s."""
        rx = re.compile(pattern)
        end = time.monotonic() + timeout
        with self._cond:
            i = since
            while True:
                while i < len(self.lines):
                    m = rx.search(self.lines[i])
                    if m:
                        return m
                    i += 1
                left = end - time.monotonic()
                if left <= 0 or (self.proc.poll() is not None and i >= len(self.lines)):
                    raise AssertionError(f"MAVProxy printed no line matching {pattern!r} within {timeout:g} s"
                                         f" (rc {self.proc.poll()})\n{self.tail()}")
                self._cond.wait(min(left, 0.25))

    def lines_from(self, since: int) -> list[str]:
        with self._cond:
            return list(self.lines[since:])

    def tail(self, n: int = 40) -> str:
        with self._cond:
            return "--- MAVProxy, last lines ---\n" + "\n".join(self.lines[-n:])

    def stop(self) -> None:
        if self.proc.poll() is None:
            try:  # end of input is how an interactive MAVProxy quits ('exit' needs 'set requireexit 1')
                assert self.proc.stdin is not None
                self.proc.stdin.close()
                self.proc.wait(5.0)
            except (OSError, ValueError, subprocess.TimeoutExpired):
                pass
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._reader.join(2.0)


_WP_LINE = re.compile(r"(?P<cmd>\d+) (?P<frame>\d+) (?P<lat>-?\d+\.\d+) (?P<lon>-?\d+\.\d+) (?P<alt>-?\d+\.\d+) "
                      r"p1=\S+ p2=\S+ p3=\S+ p4=\S+ cur=(?P<cur>\d) auto=(?P<auto>\d)")


@pytest.mark.timeout(180)
def test_mavproxy_square_mission(tmp_path: Path) -> None:
    """MAVProxy: parameters, ``wp load``/``wp list`` of square.txt, ``mode MISSION``, ``arm throttle``, the flight to landing."""
    expected = load_wpl(SQUARE)
    assert len(expected) == 6
    port = free_udp_port()
    with vehicle(range(86, 92), [port], speedup=10.0) as vp:
        t0 = time.monotonic()
        mp = MavProxy(port, tmp_path)
        try:
            context = lambda: "\n" + mp.tail() + "\n--- vehicle ---\n" + vehicle_report(vp)  # noqa: E731
            m = mp.expect(r"Detected vehicle (\d+):(\d+)", 30.0)
            assert (int(m.group(1)), int(m.group(2))) == (vp.sysid, 1), context()
            m = mp.expect(r"Received (\d+) parameters", 40.0)
            n_params = int(m.group(1))
            assert n_params >= 20, context()

            # parameters: show, set (PX4 REAL32), read back both through MAVProxy and on the other link
            mark = mp.send("param show MIS_TAKEOFF_ALT")
            m = mp.expect(r"^(?:\S+> )?MIS_TAKEOFF_ALT\s+(-?[\d.]+)", 10.0, since=mark)
            shown = float(m.group(1))
            assert shown == pytest.approx(vp.gcs.get_param("MIS_TAKEOFF_ALT"), abs=1e-4), context()
            mp.send("param set MIS_TAKEOFF_ALT 4")
            end = time.monotonic() + 10.0
            while (value := vp.gcs.get_param("MIS_TAKEOFF_ALT")) != pytest.approx(4.0, abs=1e-5):
                assert time.monotonic() < end, f"MIS_TAKEOFF_ALT is {value} after 'param set ... 4'" + context()
                time.sleep(0.2)
            mark = mp.send("param show MIS_TAKEOFF_ALT")
            m = mp.expect(r"MIS_TAKEOFF_ALT\s+(-?[\d.]+)", 10.0, since=mark)
            assert float(m.group(1)) == pytest.approx(4.0, abs=1e-5), context()

            # mission upload, then MAVProxy's own download
            mark = mp.send(f"wp load {SQUARE}")
            mp.expect(rf"Loaded 6 waypoints from {re.escape(str(SQUARE))}", 10.0, since=mark)
            mp.expect(r"Sent all 6 waypoints", 15.0, since=mark)
            mark = mp.send("wp list")
            mp.expect(r"Requesting 6 waypoints", 10.0, since=mark)
            end = time.monotonic() + 15.0
            while len(listed := [w for w in map(_WP_LINE.search, mp.lines_from(mark)) if w]) < 6:
                assert time.monotonic() < end, f"'wp list' showed {len(listed)} of 6 items" + context()
                time.sleep(0.1)
            for w, e in zip(listed, expected):
                assert int(w["cmd"]) == e.command, context()
                assert float(w["lat"]) == pytest.approx(e.x, abs=1e-7), context()
                assert float(w["lon"]) == pytest.approx(e.y, abs=1e-7), context()
                assert float(w["alt"]) == pytest.approx(e.z, abs=1e-3), context()
                assert int(w["auto"]) == e.autocontinue, context()
            assert len(listed) == 6, context()

            # PX4 mode names. MAVProxy 1.8.75 with pymavlink 2.4.50 cannot send them: ``mode MISSION``
            # passes px4_map's (base, main, sub) tuple to set_mode_px4() as param1 and fails with
            # "required argument is not a float" before anything is sent (a client bug, any PX4
            # vehicle). Its users then type the command by hand: DO_SET_MODE(1, 4 = AUTO, 4 = MISSION).
            mark = mp.send("mode MISSION")
            m = mp.expect(r"Mode MISSION|ERROR in command \['MISSION'\]: required argument is not a float", 10.0,
                          since=mark)
            if m.group(0) != "Mode MISSION":
                print("MAVProxy 'mode MISSION' failed in the client (px4_map tuple bug); using 'long DO_SET_MODE 1 4 4'")
                mark = mp.send("long DO_SET_MODE 1 4 4")
                mp.expect(r"Mode MISSION", 10.0, since=mark)
            mp.expect(r"^MISSION> ", 10.0, since=mark)  # the prompt shows the mode decoded the PX4 way
            end = time.monotonic() + 5.0
            while vp.gcs.mode != "MISSION":  # the same HEARTBEAT reaches the other link a moment apart
                assert time.monotonic() < end, "the launcher's link does not see mode MISSION" + context()
                time.sleep(0.05)
            # a MAVProxy user arms once the vehicle has a position ("GPS lock at ... meters")
            mp.expect(r"GPS lock at (\d+) meters", 60.0)
            vp.gcs.wait_ready(timeout_wall=30.0)
            mark = mp.send("arm throttle")
            mp.expect(r"\bARMED\b", 10.0, since=mark)

            # the flight, seen by MAVProxy (MISSION_CURRENT announcements) and on the launcher's link
            for seq in range(1, 6):
                mp.expect(rf"\bwaypoint {seq}\b", FLIGHT_WALL_S, since=mark)
            landed_at = vp.gcs.wait_landed(timeout_sim=120.0, disarmed=True)
            mp.expect(r"\bDISARMED\b", 10.0, since=mark)
            reached = [s for s, _ in vp.gcs.reached]
            assert reached == list(range(6)), f"MISSION_ITEM_REACHED order {reached}" + context()
            track = vp.gcs.track
            assert max(-d for _, _, _, d in track) == pytest.approx(5.0, abs=0.6), context()
            assert max(n for _, n, _, _ in track) == pytest.approx(20.0, abs=1.5), context()
            assert max(e for _, _, e, _ in track) == pytest.approx(20.0, abs=1.5), context()
            assert math.hypot(track[-1][1], track[-1][2]) < 1.5, context()
            print(f"MAVProxy square mission: {time.monotonic() - t0:.1f} s wall, landed at sim {landed_at:.1f} s, "
                  f"{n_params} parameters")
        finally:
            mp.stop()


# -- 3. plain pymavlink --------------------------------------------------------------------------------

class Link:
    """A pymavlink connection plus a record of everything it saw, like a user's script keeps."""

    def __init__(self, port: int) -> None:
        self.mav = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=0)
        self.reached: list[int] = []
        self.last: dict[str, object] = {}
        self.max_rel_alt = -math.inf
        self.track: deque = deque(maxlen=100_000)
        self.texts: deque = deque(maxlen=20)

    def recv(self, types: Sequence[str] | None, timeout: float):
        """The next message of one of ``types`` (any if None) within ``timeout`` s, noting every message on the way."""
        end = time.monotonic() + timeout
        while (left := end - time.monotonic()) > 0:
            msg = self.mav.recv_match(blocking=True, timeout=min(left, 0.2))
            if msg is None:
                continue
            mtype = msg.get_type()
            if msg.get_srcComponent() != 1:
                continue
            self.last[mtype] = msg
            if mtype == "MISSION_ITEM_REACHED":
                self.reached.append(int(msg.seq))
            elif mtype == "GLOBAL_POSITION_INT":
                self.max_rel_alt = max(self.max_rel_alt, msg.relative_alt / 1000.0)
            elif mtype == "LOCAL_POSITION_NED":
                self.track.append((msg.x, msg.y, msg.z))
            elif mtype == "STATUSTEXT":
                self.texts.append(msg.text)
            if types is None or mtype in types:
                return msg
        return None

    def command(self, command: int, *params: float, timeout: float = 1.0, retries: int = 3) -> int | None:
        """COMMAND_LONG, retried like users do; the COMMAND_ACK result (None if never acknowledged)."""
        p = list(params) + [0.0] * (7 - len(params))
        for confirmation in range(retries + 1):
            self.mav.mav.command_long_send(self.mav.target_system, self.mav.target_component, command,
                                           confirmation, *p)
            end = time.monotonic() + timeout
            while (left := end - time.monotonic()) > 0:
                ack = self.recv(["COMMAND_ACK"], left)
                if ack is not None and ack.command == command:
                    return int(ack.result)
        return None

    def report(self) -> str:
        keep = ("HEARTBEAT", "SYS_STATUS", "EXTENDED_SYS_STATE", "MISSION_CURRENT", "GLOBAL_POSITION_INT",
                "HOME_POSITION", "COMMAND_ACK", "MISSION_ACK")
        return "\n".join(["--- pymavlink link, last messages ---", f"reached {self.reached}",
                          "texts: " + " | ".join(self.texts)]
                         + [str(self.last[k]) for k in keep if k in self.last])


def _upload_float(link: Link, items: list) -> tuple[int, list[str]]:
    """Legacy upload: MISSION_COUNT, each request answered with a float MISSION_ITEM; (ack type, request types)."""
    mav = link.mav
    requests: list[str] = []
    mav.waypoint_count_send(len(items))
    sent: set[int] = set()
    silent = 0
    while True:
        msg = link.recv(["MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"], 1.5)
        if msg is None:
            silent += 1
            assert silent <= 3, f"upload stalled after items {sorted(sent)}; requests {requests}\n" + link.report()
            if not sent:
                mav.waypoint_count_send(len(items))
            continue
        if getattr(msg, "mission_type", 0) != 0:
            continue
        if msg.get_type() == "MISSION_ACK":
            return int(msg.type), requests
        requests.append(f"{msg.get_type()}({msg.seq})")
        wp = items[msg.seq]
        wp.target_system, wp.target_component = mav.target_system, mav.target_component
        mav.mav.send(wp)
        sent.add(int(msg.seq))


def _download_int(link: Link) -> list:
    """MISSION_REQUEST_LIST, then MISSION_REQUEST_INT per item, then the final MISSION_ACK."""
    mav = link.mav
    for _ in range(3):
        mav.mav.mission_request_list_send(mav.target_system, mav.target_component, 0)
        count = link.recv(["MISSION_COUNT"], 1.5)
        if count is not None:
            break
    assert count is not None, "no MISSION_COUNT answer to MISSION_REQUEST_LIST\n" + link.report()
    items = []
    for seq in range(count.count):
        for _ in range(3):
            mav.mav.mission_request_int_send(mav.target_system, mav.target_component, seq, 0)
            item = link.recv(["MISSION_ITEM_INT"], 1.0)
            if item is not None and item.seq == seq:
                items.append(item)
                break
        else:
            raise AssertionError(f"no MISSION_ITEM_INT {seq}\n" + link.report())
    mav.mav.mission_ack_send(mav.target_system, mav.target_component, mavlink.MAV_MISSION_ACCEPTED, 0)
    return items


@pytest.mark.timeout(180)
def test_pymavlink_square_mission() -> None:
    """A plain pymavlink script: legacy float upload of square.txt, arm, MAV_CMD_MISSION_START, every item reached, landed."""
    items = load_wpl(SQUARE)
    port = free_udp_port()
    link: Link | None = None
    with vehicle(range(92, 100), [port]) as vp:
        try:
            t0 = time.monotonic()
            link = Link(port)
            context = lambda: "\n" + link.report() + "\n--- vehicle ---\n" + vehicle_report(vp)  # noqa: E731
            hb = link.mav.wait_heartbeat(timeout=20)
            assert hb is not None, "no HEARTBEAT" + context()
            assert (link.mav.target_system, hb.get_srcComponent()) == (vp.sysid, 1), context()
            assert (hb.type, hb.autopilot) == (mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4), context()
            assert link.mav.target_component == 0  # pymavlink scripts address the system, not component 1
            home = link.recv(["HOME_POSITION"], 20.0)
            assert home is not None, "no HOME_POSITION streamed within 20 s" + context()
            assert home.latitude == round(DEFAULT_HOME.lat * 1e7) and home.longitude == round(DEFAULT_HOME.lon * 1e7)

            ack, requests = _upload_float(link, items)
            print("upload requests:", " ".join(requests))
            assert ack == mavlink.MAV_MISSION_ACCEPTED, f"MISSION_ACK type {ack}; requests {requests}" + context()
            assert sorted({int(r.split("(")[1][:-1]) for r in requests}) == list(range(6)), requests
            # PX4's behaviour, which legacy scripts that only handle MISSION_REQUEST rely on after the
            # first item: once the client answered with a float MISSION_ITEM, the vehicle asks in floats
            assert all(r.startswith("MISSION_REQUEST(") for r in requests[1:]), requests

            stored = _download_int(link)
            assert [it.command for it in stored] == [w.command for w in items], context()
            for it, w in zip(stored, items):
                # a float MISSION_ITEM carries lat/lon as float32 (1.5e-5 deg steps at 149 deg): the
                # vehicle must store exactly what was sent, to the degE7 unit
                assert abs(it.x - round(float32(w.x) * 1e7)) <= 1 and abs(it.y - round(float32(w.y) * 1e7)) <= 1, (
                    f"item {it.seq}: stored {it.x}, {it.y}, sent {float32(w.x)!r}, {float32(w.y)!r}" + context())
                assert it.z == pytest.approx(w.z, abs=1e-3)
            assert [it.seq for it in stored] == list(range(6))

            # As a pymavlink script waits before arming a real vehicle (ArduPilot's autotest
            # wait_ready_to_arm): SYS_STATUS says the pre-arm checks pass (the estimator has converged).
            deadline = time.monotonic() + 60.0
            while time.monotonic() < deadline:
                status = link.recv(["SYS_STATUS"], 5.0)
                if status is not None and status.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK:
                    break
            else:
                raise AssertionError("never ready to arm" + context())
            assert link.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED, context()
            link.mav.set_mode_auto()  # MAV_CMD_MISSION_START, as pymavlink users call it
            ack = link.recv(["COMMAND_ACK"], 3.0)
            assert ack is not None and ack.command == mavlink.MAV_CMD_MISSION_START, context()
            assert ack.result == mavlink.MAV_RESULT_ACCEPTED, context()

            end = time.monotonic() + FLIGHT_WALL_S
            in_air = False
            while True:
                assert time.monotonic() < end, f"flight not over within {FLIGHT_WALL_S:g} s wall" + context()
                link.recv(["EXTENDED_SYS_STATE", "HEARTBEAT"], 1.0)
                ext = link.last.get("EXTENDED_SYS_STATE")
                if ext is not None and ext.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR:
                    in_air = True
                hb = link.last.get("HEARTBEAT")
                if (in_air and set(range(6)) <= set(link.reached) and ext is not None
                        and ext.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
                        and hb is not None and not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED):
                    break
            wall = time.monotonic() - t0
            assert link.reached == list(range(6)), f"MISSION_ITEM_REACHED order {link.reached}" + context()
            assert link.max_rel_alt == pytest.approx(5.0, abs=0.6), context()
            north = max(p[0] for p in link.track)
            east = max(p[1] for p in link.track)
            assert north == pytest.approx(20.0, abs=1.5) and east == pytest.approx(20.0, abs=1.5), context()
            x, y, z = link.track[-1]
            assert math.hypot(x, y) < 1.5 and abs(z) < 0.3, context()
            cur = link.last["MISSION_CURRENT"]
            assert getattr(cur, "mission_state", None) == mavlink.MISSION_STATE_COMPLETE, context()
            print(f"pymavlink square mission: {wall:.1f} s wall")
        finally:
            if link is not None:
                link.mav.close()
