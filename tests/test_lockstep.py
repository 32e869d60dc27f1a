"""Lockstep: the same mission flown twice, at different speed-ups, gives the same telemetry bit for bit."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from quadsim.launcher import VehicleProcesses

ROOT = Path(__file__).resolve().parent.parent
MISSION = ROOT / "missions" / "square.txt"
SCENARIO = ROOT / "scenarios" / "gusty_square.toml"
pytestmark = pytest.mark.e2e


def _fly(speedup: float, scenario=None, params=None) -> np.ndarray:
    with VehicleProcesses(speedup=speedup, default_links=False, scenario=scenario, seed=5) as procs:
        gcs = procs.gcs
        gcs.wait_ready(60.0)
        for name, value in (params or {}).items():
            gcs.set_param(name, value)
        assert gcs.set_message_interval(32, 250.0)  # LOCAL_POSITION_NED at every control step
        gcs.upload_mission(MISSION)
        gcs.start_mission()
        gcs.wait_mission_complete(timeout_sim=120.0)
        gcs.wait_landed(timeout_sim=30.0)
        return gcs.track_with_velocity()


@pytest.mark.parametrize(
    "scenario, params",
    [(None, None), (SCENARIO, {"SIM_WIND_SPD": 3.0, "SIM_WIND_DIR": 120.0, "SIM_WIND_TURB": 0.8})],
    ids=["calm", "gusts-and-turbulence"],
)
def test_the_same_flight_at_speedup_0_and_25_is_bit_identical(scenario, params):
    # With disturbances: the same seed and scenario give the same flight (the environment's clock
    # and random stream start when the vehicle arms, not when the simulator process started).
    fast, paced = _fly(0.0, scenario, params), _fly(25.0, scenario, params)
    # The ground station arms on whichever step its command lands: align the runs on lift-off.
    runs = []
    for track in (fast, paced):
        lift = int(np.argmax(track[:, 3] < -0.001))
        assert lift > 0, "never lifted off"
        runs.append(track[lift:])
    n = min(len(r) for r in runs)
    assert n > 40 * 250  # the whole ~48 s flight, every 4 ms
    a, b = runs[0][:n], runs[1][:n]
    assert np.all(np.round(np.diff(a[:, 0]) * 1e3) == 4) and np.all(np.round(np.diff(b[:, 0]) * 1e3) == 4)  # every step
    assert np.array_equal(a[:, 1:], b[:, 1:]), f"first difference at sample {np.argmax(np.any(a[:, 1:] != b[:, 1:], axis=1))}"
    assert np.abs(a[:, 1:3]).max() > 19.0  # it really flew the 20 m square
