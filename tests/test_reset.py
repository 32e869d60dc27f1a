"""A vehicle pair reset over MAVLink (MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, autopilot.reset / sitl.reset)
flies bit for bit as a freshly started pair with the same seed and scenario, and comes back wiped.

The flights are compared as tests/test_lockstep.py compares them: LOCAL_POSITION_NED at every
control step from the arming instant (the simulator holds at ARM_AT while the ground station arms).
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.reset import accept
from quadsim.gcs import CommandError
from quadsim.launcher import VehicleProcesses
from sitl.reset import seed_from_params, seed_params
from tests.test_lockstep import ARM_AT, MISSION, fly_held

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = ROOT / "scenarios" / "gusty_square.toml"
GUSTS = {"SIM_WIND_SPD": 3.0, "SIM_WIND_DIR": 120.0, "SIM_WIND_TURB": 0.8}


# --- the request's encoding and checks (no processes) ---------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1, 65535, 65536, 0x7FFFFFFF, 2**32 - 1])
def test_a_seed_travels_exactly_in_two_float32_halves(seed):
    p5, p6 = seed_params(seed)
    assert np.float32(p5) == p5 and np.float32(p6) == p6  # what COMMAND_LONG's float32 params carry
    assert seed_from_params(float(np.float32(p5)), float(np.float32(p6))) == seed
    assert float(np.float32(seed)) != seed or seed < 2**24  # why halves: a 31-bit seed does not fit one float32


@pytest.mark.parametrize("bad", [-1, 2**32, 1.5, True])
def test_a_seed_a_reboot_cannot_carry_is_refused(bad):
    with pytest.raises(ValueError):
        seed_params(bad)
    with pytest.raises(ValueError):
        seed_from_params(0.5, 0.0)


def test_reboot_checks_as_px4():
    ok = mavlink.MAV_RESULT_ACCEPTED
    req, res = accept(1, 1, 25, 7, 3, armed=False)  # 25 = SITL_COMPONENT_ID (MAV_COMP_ID_USER1)
    assert res.result == ok and req.simulator and req.sim_params == (7.0, 3.0)
    req, res = accept(1, 0, 0, 0, 0, armed=False)
    assert res.result == ok and not req.simulator  # the autopilot alone
    assert accept(1, 1, 25, 7, 3, armed=True)[1].result == mavlink.MAV_RESULT_DENIED  # never in flight
    assert accept(0, 0, 0, 0, 0, armed=False) == (None, accept(0, 0, 0, 0, 0, armed=False)[1])  # 0: nothing
    assert accept(2, 0, 0, 0, 0, armed=False)[1].result == mavlink.MAV_RESULT_UNSUPPORTED  # shutdown
    assert accept(1, 1, 99, 0, 0, armed=False)[1].result == mavlink.MAV_RESULT_UNSUPPORTED  # another component
    assert accept(1, 1, 25, 70000, 0, armed=False)[1].result == mavlink.MAV_RESULT_DENIED  # not a 16-bit half
    assert accept(1, 1, 25, math.nan, 0, armed=False)[1].result == mavlink.MAV_RESULT_DENIED


# --- flights --------------------------------------------------------------------------------------------


def _fly_on(procs: VehicleProcesses, params=None) -> np.ndarray:
    """The lockstep test's flight on a started pair: the track from the arming step on."""
    track = fly_held(procs, params)
    start = int(np.argmax(track[:, 0] > ARM_AT))
    assert start > 0 and track[start, 0] - ARM_AT < 0.005, "no sample at every step after arming"
    return track[start:]


def _fresh(seed: int, scenario=None, params=None) -> np.ndarray:
    with VehicleProcesses(speedup=0.0, default_links=False, scenario=scenario, seed=seed, hold_at=ARM_AT) as procs:
        return _fly_on(procs, params)


def _assert_identical(a: np.ndarray, b: np.ndarray) -> None:
    n = min(len(a), len(b))
    assert n > 40 * 250  # the whole ~48 s flight, every 4 ms
    a, b = a[:n], b[:n]
    assert np.all(np.round(np.diff(a[:, 0]) * 1e3) == 4) and np.all(np.round(np.diff(b[:, 0]) * 1e3) == 4)
    assert np.array_equal(a[:, 1:], b[:, 1:]), f"first difference at sample {np.argmax(np.any(a[:, 1:] != b[:, 1:], axis=1))}"
    assert np.abs(a[:, 1:3]).max() > 19.0  # it really flew the 20 m square


def _assert_wiped(procs: VehicleProcesses) -> None:
    """Default parameters, no mission, and nothing stored in the state folder, as a fresh start."""
    gcs = procs.gcs
    gcs.wait_ready(60.0)
    # Only what every start stores: the speed-up the launcher sets (VehicleProcesses._come_up). The
    # autopilot writes it (through a temporary file) after answering the PARAM_SET: give it a moment.
    end = time.monotonic() + 5.0
    while sorted(p.name for p in procs.state_dir.iterdir()) != ["params.json"] and time.monotonic() < end:
        time.sleep(0.02)
    assert sorted(p.name for p in procs.state_dir.iterdir()) == ["params.json"]
    assert json.loads((procs.state_dir / "params.json").read_text())["values"] == {"SIM_SPEEDUP": 0.0}
    assert gcs.get_param("SIM_WIND_SPD") == 0.0 and gcs.get_param("MPC_XY_CRUISE") == 3.0
    assert gcs.download_items() == ()
    assert gcs.sim_time() <= ARM_AT  # a new run, from t = 0 (the one before ended past 60 s)


@pytest.mark.e2e
@pytest.mark.parametrize(
    "first, then",
    [((7, None, {"MPC_XY_CRUISE": 4.0}), (5, SCENARIO, GUSTS)),
     ((9, SCENARIO, GUSTS), (5, None, None))],
    ids=["calm-then-gusts", "gusts-then-calm"],
)
def test_a_reset_pair_flies_bit_identically_to_a_fresh_pair(first, then):
    seed, scenario, params = then
    fresh = _fresh(seed, scenario, params)
    with VehicleProcesses(speedup=0.0, default_links=False, seed=first[0], scenario=first[1], hold_at=ARM_AT,
                          resettable=True) as procs:
        before = _fly_on(procs, first[2])  # leaves parameters, a mission and a landed vehicle behind
        stored = sorted(p.name for p in procs.state_dir.iterdir())
        assert "mission.json" in stored and "params.json" in stored
        procs.pause()
        procs.reset(seed, scenario)
        assert procs.resets == 1
        _assert_wiped(procs)
        reset = _fly_on(procs, params)
    _assert_identical(fresh, reset)
    # It flew the new seed and scenario, not the old ones.
    n = min(len(before), len(reset))
    assert not np.array_equal(before[:n, 1:], reset[:n, 1:])


@pytest.mark.e2e
def test_a_reset_is_refused_while_armed_and_the_flight_goes_on():
    with VehicleProcesses(speedup=0.0, default_links=False, seed=3, resettable=True) as procs:
        gcs = procs.gcs
        gcs.wait_ready(60.0)
        gcs.wait_ready_to_arm(ARM_AT)
        gcs.arm()
        with pytest.raises(CommandError, match="DENIED"):
            gcs.command_long(246, 1, 0, 1, 25, 0, 0, 0)
        t0 = gcs.sim_time()
        t = gcs.run_for(1.0)
        assert gcs.armed and t >= t0 + 1.0 and procs.resets == 0  # the same run goes on
        gcs.disarm(force=True)
