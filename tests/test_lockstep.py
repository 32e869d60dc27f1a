"""Lockstep: the same mission flown twice, at different speed-ups, gives the same telemetry bit for bit."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from quadsim.launcher import VehicleProcesses

MISSION = Path(__file__).resolve().parent.parent / "missions" / "square.txt"
pytestmark = pytest.mark.e2e


def _fly(speedup: float) -> np.ndarray:
    with VehicleProcesses(speedup=speedup, default_links=False) as procs:
        gcs = procs.gcs
        gcs.wait_ready(60.0)
        assert gcs.set_message_interval(32, 250.0)  # LOCAL_POSITION_NED at every control step
        gcs.upload_mission(MISSION)
        gcs.start_mission()
        gcs.wait_mission_complete(timeout_sim=120.0)
        gcs.wait_landed(timeout_sim=30.0)
        return gcs.track_with_velocity()


def test_the_same_flight_at_speedup_0_and_25_is_bit_identical():
    fast, paced = _fly(0.0), _fly(25.0)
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
