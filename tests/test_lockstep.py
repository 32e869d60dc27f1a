"""Lockstep: the same mission flown twice, at different speed-ups, gives the same telemetry bit for bit.

The vehicle flies on its estimator, fed with noisy sensors (the default noise): the sensors' random
streams are seeded, and the simulator holds at ARM_AT (SIM_HOLD_T) while the ground station arms, so
the estimator has seen the same samples when the flight starts, whatever the wall clock did.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from quadsim.launcher import VehicleProcesses

ROOT = Path(__file__).resolve().parent.parent
MISSION = ROOT / "missions" / "square.txt"
ARM_AT = 15.0
SCENARIO = ROOT / "scenarios" / "gusty_square.toml"
pytestmark = pytest.mark.e2e


def fly_held(procs: VehicleProcesses, params=None) -> np.ndarray:
    """The square on a started pair held at ARM_AT (``params`` set at the hold): its LOCAL_POSITION_NED
    track with velocity, a sample every control step (tests/test_reset.py flies it too)."""
    gcs = procs.gcs
    gcs.wait_ready(60.0)
    gcs.wait_ready_to_arm(ARM_AT)
    gcs.wait_held(ARM_AT)
    for name, value in (params or {}).items():
        gcs.set_param(name, value)
    assert gcs.set_message_interval(32, 250.0)  # LOCAL_POSITION_NED at every control step
    gcs.upload_mission(MISSION)
    gcs.start_mission()
    gcs.release_hold()
    gcs.wait_mission_complete(timeout_sim=120.0)
    gcs.wait_landed(timeout_sim=30.0)
    return gcs.track_with_velocity()


def _fly(speedup: float, scenario=None, params=None) -> np.ndarray:
    with VehicleProcesses(speedup=speedup, default_links=False, scenario=scenario, seed=5, hold_at=ARM_AT) as procs:
        procs.gcs.wait_ready(60.0)
        assert procs.gcs.set_param("AHRS_EKF_TYPE", 3) == 3  # the EKF flies (the default)
        return fly_held(procs, params)


@pytest.mark.parametrize(
    "scenario, params",
    [(None, None), (SCENARIO, {"SIM_WIND_SPD": 3.0, "SIM_WIND_DIR": 120.0, "SIM_WIND_TURB": 0.8})],
    ids=["calm", "gusts-and-turbulence"],
)
def test_the_same_flight_at_speedup_0_and_25_is_bit_identical(scenario, params):
    # With disturbances: the same seed and scenario give the same flight (the environment's clock
    # and random stream start when the vehicle arms, not when the simulator process started).
    fast, paced = _fly(0.0, scenario, params), _fly(25.0, scenario, params)
    # Both armed while the simulator held at ARM_AT: the same step. Compare every step from there on.
    runs = []
    for track in (fast, paced):
        start = int(np.argmax(track[:, 0] > ARM_AT))
        assert start > 0 and track[start, 0] - ARM_AT < 0.005, "no sample at every step after arming"
        runs.append(track[start:])
    n = min(len(r) for r in runs)
    assert n > 40 * 250  # the whole ~48 s flight, every 4 ms
    a, b = runs[0][:n], runs[1][:n]
    assert np.all(np.round(np.diff(a[:, 0]) * 1e3) == 4) and np.all(np.round(np.diff(b[:, 0]) * 1e3) == 4)  # every step
    assert np.array_equal(a[:, 1:], b[:, 1:]), f"first difference at sample {np.argmax(np.any(a[:, 1:] != b[:, 1:], axis=1))}"
    assert np.abs(a[:, 1:3]).max() > 19.0  # it really flew the 20 m square
