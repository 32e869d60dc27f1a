"""The launcher: instance locks, several vehicles, instance 10, wiped starts, the autopilot identity, warm-up."""

from __future__ import annotations

import math
import os
import queue
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.cli import link_endpoints, wipe_state
from autopilot.mavlink.links import Endpoint
from autopilot.parameters import ParamStore
from autopilot.storage import StateDir
from quadcore.frames import DEFAULT_HOME, parse_home
from quadsim import launcher, warmup
from quadsim.cli import build_parser
from quadsim.launcher import (
    ALLOWED_CORES,
    VehicleProcesses,
    VehicleStartError,
    _InstanceLock,
    group_homes,
    instance_is_free,
    lock_path,
)

WIND_DEFAULT = ParamStore().get("SIM_WIND_SPD")


# --------------------------------------------------------------------------- lock files


def _unreserved_instance(start: int) -> int:
    """An instance from ``start`` up whose ports are free and that no process reserves. Free ports are not
    enough: a launcher in the other test worker holds its instance's lock while its processes start."""
    return next(i for i in range(start, start + 40) if instance_is_free(i) and not lock_path(i).exists())


def test_lock_file_exists_only_while_the_instance_is_reserved():
    instance = _unreserved_instance(200)
    lock = _InstanceLock(instance)
    assert lock.acquire() and lock.path.is_file()
    other = _InstanceLock(instance)
    assert not other.acquire()  # the reservation holds
    lock.release()
    assert not lock.path.exists()  # released: nothing left in /tmp
    assert other.acquire() and other.path.is_file()  # and the instance can be reserved again
    other.release()
    assert not other.path.exists()


def test_a_lock_file_left_by_a_killed_process_is_taken_over_and_removed():
    instance = _unreserved_instance(210)  # (overwriting a held lock's file would make the takeover fail)
    path = lock_path(instance)
    path.write_bytes(b"")  # what a SIGKILLed holder leaves: the file, no lock
    lock = _InstanceLock(instance)
    assert lock.acquire()
    lock.release()
    assert not path.exists()


def test_the_ground_side_keeps_off_the_pair_core_until_every_core_has_a_pair(tmp_path, monkeypatch):
    # Lock files (and the cores they record) in a folder of this test's own, so the other test worker's
    # vehicles do not count.
    if len(ALLOWED_CORES) < 2:
        pytest.skip("needs two CPU cores")
    monkeypatch.setattr(launcher.tempfile, "gettempdir", lambda: str(tmp_path))
    mine = _InstanceLock(230)
    assert mine.acquire()
    try:
        vehicle = VehicleProcesses(instance=230, announce=None)
        vehicle._lock, vehicle._core = mine, mine.choose_core(ALLOWED_CORES)
        others = set(ALLOWED_CORES) - {vehicle._core}
        assert vehicle.ground_cores() == others  # a core without a vehicle: the ground station goes there
        crowded = [_InstanceLock(232 + i) for i in range(len(others))]
        for lock in crowded:
            assert lock.acquire()
            lock.choose_core(ALLOWED_CORES)  # each takes the emptiest core: one per other core
        assert vehicle.ground_cores() == {vehicle._core}  # every core has a pair: its own pair's core
        for lock in crowded:
            lock.release()
        assert vehicle.ground_cores() == others
    finally:
        mine.release()


@pytest.mark.e2e
def test_a_vehicle_start_and_stop_leaves_no_lock_file_and_reports_generic_identity(tmp_path):
    with VehicleProcesses(speedup=0.0, default_links=False, autopilot="generic", announce=None) as procs:
        path = lock_path(procs.instance)
        assert path.is_file()
        assert procs.gcs is not None
        hb = procs.gcs.wait_heartbeat(10.0)
        assert hb.autopilot == mavlink.MAV_AUTOPILOT_GENERIC
    assert not path.exists()


# --------------------------------------------------------------------------- instance 10 and links


def test_instance_10_opens_the_ground_station_endpoint_once():
    links = link_endpoints(10, True, [])
    assert links == [Endpoint("udpout", "127.0.0.1", 14550)]  # API port 14540 + 10 is 14550
    assert len(link_endpoints(3, True, [])) == 2
    # naming a default link again with --out does not double it either
    again = link_endpoints(3, True, [Endpoint("udpout", "127.0.0.1", 14543), Endpoint("udpout", "10.0.0.2", 14550)])
    assert [str(e) for e in again] == ["udpout:127.0.0.1:14550", "udpout:127.0.0.1:14543", "udpout:10.0.0.2:14550"]


def test_instance_10_can_be_asked_for_explicitly():
    VehicleProcesses(instance=10)  # used to raise ValueError
    # 14550 may be bound by a ground station: that does not make instance 10 busy
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", 14550))
        except OSError:
            pass  # someone else's ground station listens there already: the same situation
        assert instance_is_free(10) == instance_is_free(10)  # no exception, and only 4570 decides
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sim:
            try:
                sim.bind(("127.0.0.1", 4570))
            except OSError:
                return
            assert not instance_is_free(10)


# --------------------------------------------------------------------------- several vehicles


def test_group_homes_are_spaced_north_like_px4s_multi_vehicle_script():
    homes = group_homes(None, 4, 3.0)
    assert len(homes) == 4 and homes[0].startswith(f"{DEFAULT_HOME.lat:.8f}")
    for k, text in enumerate(homes):
        origin, heading = parse_home(text)
        n, e, d = DEFAULT_HOME.to_ned(origin.lat, origin.lon, origin.alt)
        assert n == pytest.approx(3.0 * k, abs=0.01) and abs(e) < 0.01 and abs(d) < 0.01 and heading == 0.0
    origin, heading = parse_home(group_homes("47.0,8.0,400,90", 2, 10.0)[1])
    assert origin.alt == 400.0 and heading == 90.0
    assert parse_home("47.0,8.0,400")[0].to_ned(origin.lat, origin.lon, 400.0)[0] == pytest.approx(10.0, abs=0.01)


def test_run_and_fly_take_the_new_options():
    args = build_parser().parse_args(["run", "--count", "11", "--autopilot", "generic", "--wipe", "--spacing", "5"])
    assert (args.count, args.autopilot, args.wipe, args.spacing) == (11, "generic", True, 5.0)
    fly = build_parser().parse_args(["fly", "missions/square.txt", "--autopilot", "generic"])
    assert fly.autopilot == "generic"
    assert build_parser().parse_args(["warmup"]).command == "warmup"


def test_count_past_the_last_instance_is_a_usage_error(capsys):
    from quadsim.cli import main

    assert main(["run", "--instance", "250", "--count", "10"]) == 2
    assert "past instance 254" in capsys.readouterr().err


# --------------------------------------------------------------------------- wiped starts


def test_wipe_state_deletes_only_the_autopilots_documents(tmp_path):
    d = StateDir(tmp_path)
    d.save_json("params.json", {"version": 1, "values": {"SIM_WIND_SPD": 4.0}})
    d.save_json("mission.json", {"items": []})
    (tmp_path / "params.json.corrupt").write_text("{")
    (tmp_path / "notes.txt").write_text("mine")  # --state-dir . must not lose the user's files
    assert sorted(wipe_state(tmp_path)) == ["mission.json", "params.json", "params.json.corrupt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]
    assert wipe_state(tmp_path) == []


@pytest.mark.e2e
def test_parameters_persist_wipe_resets_and_preflight_storage_resets(tmp_path):
    state = tmp_path / "state"

    def vehicle(**kw):
        return VehicleProcesses(speedup=0.0, default_links=False, state_dir=state, announce=None, **kw)

    with vehicle() as v:
        assert v.gcs.get_param("SIM_WIND_SPD") == pytest.approx(WIND_DEFAULT)
        v.gcs.set_param("SIM_WIND_SPD", 4.0)
    with vehicle() as v:
        assert v.gcs.get_param("SIM_WIND_SPD") == pytest.approx(4.0)  # persisted across a restart
    with vehicle(wipe=True) as v:
        assert v.gcs.get_param("SIM_WIND_SPD") == pytest.approx(WIND_DEFAULT)  # --wipe: default again
        v.gcs.set_param("SIM_WIND_SPD", 6.0)
        v.gcs.set_param("MPC_XY_CRUISE", 4.5)
        with v.gcs._subscription("PARAM_VALUE") as q:
            assert v.gcs.command_long(mavlink.MAV_CMD_PREFLIGHT_STORAGE, 2) == mavlink.MAV_RESULT_ACCEPTED
            resent = {}
            try:
                while len(resent) < 2:
                    m = q.get(timeout=5.0)
                    resent[m.param_id] = m.param_value
            except queue.Empty:
                pass
        assert resent.get("SIM_WIND_SPD") == pytest.approx(WIND_DEFAULT)
        assert resent.get("MPC_XY_CRUISE") == pytest.approx(ParamStore().get("MPC_XY_CRUISE"))
        assert v.gcs.get_param("SIM_WIND_SPD") == pytest.approx(WIND_DEFAULT)
    with vehicle() as v:
        assert v.gcs.get_param("SIM_WIND_SPD") == pytest.approx(WIND_DEFAULT)  # the reset was saved


@pytest.mark.e2e
def test_explicit_instance_10_sends_to_14550_once():
    try:
        procs = VehicleProcesses(instance=10, speedup=0.0, announce=None).start()
    except VehicleStartError as exc:
        pytest.skip(f"instance 10 busy on this machine: {exc}")
    with procs:
        text = procs.log_path("autopilot").read_text()
    links_line = next(line for line in text.splitlines() if "links" in line)
    assert links_line.count("127.0.0.1:14550") == 1, links_line


# --------------------------------------------------------------------------- warm-up


def test_warm_marker_follows_the_fingerprint(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert not warmup.cache_is_warm()
    warmup.mark_warm()
    assert warmup.cache_is_warm()
    sources = warmup.kernel_sources()
    assert any(p.name == "allocation.py" for p in sources) and any(p.name == "period.py" for p in sources)
    first = warmup.fingerprint()
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "elsewhere"))  # another cache: compiles again
    assert warmup.fingerprint() != first and not warmup.cache_is_warm()


def test_a_cold_start_is_announced(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    said = []
    with VehicleProcesses(speedup=0.0, default_links=False, announce=said.append):
        pass
    assert len(said) == 1 and "compiling the flight code" in said[0] and "quad-sim warmup" in said[0]
    said.clear()
    with VehicleProcesses(speedup=0.0, default_links=False, announce=said.append):
        pass
    assert said == []  # the start marked the cache warm
