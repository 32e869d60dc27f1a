"""The pytest plugin leaves pymavlink alone: loading it imports nothing heavy, a user's conftest still
chooses MAVLink 2, and the ground station speaks MAVLink 2 whatever the environment says.

Each check runs in a fresh interpreter (a pytest or python subprocess), since pymavlink fixes its
dialect for the whole process on first import.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from importlib.metadata import entry_points
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

CONFTEST = """
import os
os.environ["MAVLINK20"] = "1"   # a user's conftest: MAVLink 2 for this test suite
"""

USER_TEST = """
import sys

# At collection (after conftest, with the quadsim plugin loaded), nobody has imported mavutil yet.
MAVUTIL_AT_COLLECTION = "pymavlink.mavutil" in sys.modules
HEAVY_AT_COLLECTION = sorted(m for m in ("numpy", "pymavlink", "quadsim.gcs", "quadsim.launcher") if m in sys.modules)


def test_user_gets_mavlink2():
    assert not MAVUTIL_AT_COLLECTION
    assert HEAVY_AT_COLLECTION == []
    assert "quadsim.pytest_plugin" in sys.modules   # the plugin is loaded, just light
    from pymavlink import mavutil

    assert mavutil.mavlink.WIRE_PROTOCOL_VERSION == "2.0"
    msg = mavutil.mavlink.MAVLink_mission_item_int_message(
        1, 1, 0, 6, 16, 1, 1, 0.0, 1.0, 0.0, 0.0, -353632610, 1491652300, 5.0, mission_type=0)
    assert msg.mission_type == 0
"""


def _plugin_args() -> list[str]:
    registered = any(ep.value == "quadsim.pytest_plugin" for ep in entry_points(group="pytest11"))
    return [] if registered else ["-p", "quadsim.pytest_plugin"]


def _clean_env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("MAVLINK20", "MAVLINK_DIALECT", "PYTEST_ADDOPTS")}
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def test_a_users_conftest_still_chooses_mavlink2(tmp_path):
    (tmp_path / "conftest.py").write_text(CONFTEST)
    (tmp_path / "test_user.py").write_text(USER_TEST)
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *_plugin_args(),
                        str(tmp_path / "test_user.py")], cwd=tmp_path, env=_clean_env(),
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "1 passed" in r.stdout


def test_loading_the_plugin_imports_nothing_heavy():
    code = textwrap.dedent("""
        import sys, time
        import pytest
        t = time.perf_counter()
        import quadsim.pytest_plugin
        cost = time.perf_counter() - t
        heavy = sorted(m for m in sys.modules if m.split(".")[0] in ("pymavlink", "numpy", "scipy", "numba",
                       "matplotlib", "autopilot", "sitl", "quadcore"))
        print(repr(heavy), f"{cost:.4f}")
    """)
    r = subprocess.run([sys.executable, "-c", code], env=_clean_env(), capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    heavy, cost = r.stdout.split()
    assert heavy == "[]"
    assert float(cost) < 0.05  # it was 0.32 s with gcs, pymavlink and numpy imported at load


def test_ground_station_speaks_mavlink2_without_changing_pymavlink_for_others():
    # No MAVLINK20 in the environment: mavutil picks MAVLink 1; the ground station must still send
    # MAVLink 2 frames (magic 0xFD) with mission_type, and receiving MAVLink 2 must not switch the
    # dialect of the rest of the process (mavutil's auto-switch sets MAVLINK20 and re-selects it).
    code = textwrap.dedent("""
        import os, socket, time
        from pymavlink import mavutil
        from pymavlink.dialects.v20 import common as v2
        from quadsim.gcs import GroundStation
        assert mavutil.mavlink.WIRE_PROTOCOL_VERSION == "1.0"
        gcs = GroundStation(target_system=7)
        peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        peer.bind(("127.0.0.1", 0))
        peer.settimeout(3.0)
        mav = v2.MAVLink(None, srcSystem=7, srcComponent=1)
        peer.sendto(v2.MAVLink_heartbeat_message(2, 12, 1, 0, 3, 3).pack(mav), ("127.0.0.1", gcs.port))
        gcs.wait_heartbeat(5.0)
        frames = []
        end = time.monotonic() + 5.0
        gcs._send(gcs.mav.mav.mission_count_send, 7, 1, 3, 1)   # a FENCE count, only MAVLink 2 has the field
        counts = []
        while time.monotonic() < end and not (counts and len(frames) >= 2):  # the count and a heartbeat
            data = peer.recv(1024)
            frames.append(data)
            counts += [m for m in (mav.parse_buffer(data) or []) if m.get_type() == "MISSION_COUNT"]
        gcs.close()
        print(all(d[0] == 0xFD for d in frames), counts[0].mission_type if counts else None,
              "MAVLINK20" in os.environ, mavutil.mavlink.WIRE_PROTOCOL_VERSION)
    """)
    r = subprocess.run([sys.executable, "-c", code], env=_clean_env(), capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["True", "1", "False", "1.0"]
