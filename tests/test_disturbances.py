"""Scripted disturbance tests, written the way users write them (copy these).

Each test flies the real two processes over MAVLink at a high speed-up through the
``vehicle`` fixture that ships with the package (``quadsim.pytest_plugin``), or through
``quadsim.fly.fly_mission`` for whole missions, and asserts numbers. Every wait is in
simulated seconds, so the tests mean the same on a loaded machine.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from quadsim.fly import fly_mission

MISSIONS = Path(__file__).resolve().parent.parent / "missions"
pytestmark = pytest.mark.e2e


def _summary_text(s) -> str:
    return "; ".join(f"#{w.seq} {w.name} reached={w.reached} closest={w.closest_m:.2f} m" for w in s.waypoints)


def test_square_mission_in_5_ms_crosswind_reaches_every_waypoint(tmp_path):
    wind = {"SIM_WIND_SPD": 5.0, "SIM_WIND_DIR": 90.0}  # 5 m/s from the east: across the north legs
    s = fly_mission(MISSIONS / "square.txt", speedup=50, out_dir=tmp_path, params=wind, log=None, plot=False)
    assert s.completed, s.reason
    assert s.all_waypoints_reached, _summary_text(s)
    for w in s.waypoints:
        assert w.within_radius, _summary_text(s)
    # Integral action holds the track against a drag of A v_w = 1.25 N (over a quarter of the weight).
    assert s.max_error_m < 1.5, f"max cross-track error {s.max_error_m:.2f} m"
    assert s.rms_error_m < 0.6, f"RMS cross-track error {s.rms_error_m:.2f} m"


def test_turbulence_keeps_the_square_missions_cross_track_error_bounded(tmp_path):
    turbulence = {"SIM_WIND_TURB": 1.5, "SIM_WIND_SPD": 2.0, "SIM_WIND_DIR": 45.0}  # Dryden, sigma 1.5 m/s
    s = fly_mission(MISSIONS / "square.txt", speedup=50, out_dir=tmp_path, params=turbulence, seed=7, log=None, plot=False)
    assert s.completed and s.all_waypoints_reached, _summary_text(s)
    assert s.max_error_m < 1.5, f"max cross-track error {s.max_error_m:.2f} m"
    assert s.rms_error_m < 0.5, f"RMS cross-track error {s.rms_error_m:.2f} m"
    assert s.max_error_m > 0.2  # the turbulence really pushes it about (calm air: ~0.5 m at the corners)


@pytest.mark.vehicle(speedup=50, seed=7, params={"SIM_WIND_TURB": 1.5})
def test_turbulence_keeps_the_hover_within_a_bound(vehicle):
    vehicle.takeoff(5.0)
    vehicle.run_for(5.0)
    t0 = vehicle.sim_time()
    vehicle.run_for(30.0)  # 30 s of Dryden turbulence, sigma 1.5 m/s
    t, n, e, d = np.array(vehicle.track).T
    hover = t >= t0
    horizontal = np.hypot(n[hover] - n[hover].mean(), e[hover] - e[hover].mean())
    assert horizontal.max() < 1.0, f"horizontal excursion {horizontal.max():.2f} m"
    assert np.abs(-d[hover] - 5.0).max() < 0.5, "altitude left 5 +- 0.5 m"
    assert horizontal.std() > 0.005  # the turbulence really acts


@pytest.mark.vehicle(speedup=50)
def test_a_1_cosine_gust_during_hover_is_rejected_within_10_s(vehicle):
    vehicle.takeoff(5.0)
    vehicle.run_for(5.0)
    before = vehicle.position_ned()
    for name, value in {"SIM_GUST_SPD": 6.0, "SIM_GUST_DIR": 270.0, "SIM_GUST_DUR": 2.0, "SIM_GUST_START": -1}.items():
        vehicle.inject(name, value)  # a 6 m/s gust from the west over 2 s, starting now
    t_gust = vehicle.sim_time()
    vehicle.run_for(12.0)
    t, n, e, d = np.array(vehicle.track).T
    dist = np.linalg.norm(np.stack([n, e, d], axis=1) - before, axis=1)
    during = (t >= t_gust) & (t <= t_gust + 4.0)
    assert dist[during].max() > 0.05, "the gust did not move the vehicle"
    settled = t >= t_gust + 10.0
    # The vehicle holds its estimate, and the estimate follows the GPS receiver's correlated error
    # (SIM_GPS1_HNSE, 0.15 m 1 sigma, 60 s correlation): over the 22 s of this test the held point
    # itself moves by about 0.1 m (measured 0.10 m 10 s after the gust; on the truth it was 0.06 m).
    assert dist[settled].max() < 0.25, f"still {dist[settled].max():.2f} m off 10 s after the gust"


@pytest.mark.vehicle(speedup=50)
def test_rotor_3_at_70_percent_thrust_still_lands_safely(vehicle):
    vehicle.takeoff(5.0)
    vehicle.run_for(3.0)
    vehicle.inject("SIM_ENGINE_FAIL", 1 << 2)  # rotor 3 (bit 2) ...
    vehicle.inject("SIM_ENGINE_MUL", 0.7)  # ... gives 70 % of its thrust from now on
    vehicle.run_for(10.0)
    hold = vehicle.position_ned()
    t_land = vehicle.sim_time()
    vehicle.land()
    vehicle.wait_landed(timeout_sim=60.0)
    t, n, e, d, vn, ve, vd = vehicle.track_with_velocity().T
    assert abs(-hold[2] - 5.0) < 0.5, "it could not hold 5 m on three and a bit rotors"
    assert np.linalg.norm(vehicle.position_ned()[:2] - hold[:2]) < 1.0  # landed where it was
    assert not vehicle.armed  # touchdown detected, auto-disarmed
    touchdown = int(np.argmax((t > t_land) & (d > -0.02)))
    final = (t >= t[touchdown] - 1.0) & (t < t[touchdown])  # the last second before the ground
    assert vd[final].max() < 1.0, f"touched down at {vd[final].max():.2f} m/s"  # a landing, not a fall


def test_fig14_checkpoint_flight_with_random_forces_reaches_every_checkpoint(tmp_path):
    forces = {"SIM_FORCE_RND": 0.15, "SIM_FORCE_TC": 1.0}  # the paper's Fig. 14: random horizontal pushes
    s = fly_mission(MISSIONS / "fig14_checkpoints.txt", speedup=50, out_dir=tmp_path, params=forces, seed=3, log=None, plot=False)
    assert s.completed, s.reason
    assert s.all_waypoints_reached, _summary_text(s)
    assert all(w.within_radius for w in s.waypoints), _summary_text(s)
