"""The vehicle's estimation error against the simulator's truth, in real flights (issue 7, section 6).

Real processes (``VehicleProcesses``, speed-up 0, an instance chosen by the launcher), default
sensor noise, seeded. The truth is the simulator's ``--log`` (every control step); the estimate is
the vehicle's telemetry (LOCAL_POSITION_NED and ATTITUDE at 250 Hz, from the ground station's
telemetry log), matched step by step on the shared simulated clock. The measure and the flight
scripts are in ``bench/estimation_error.py``, which prints the same numbers as a table.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from bench.estimation_error import (
    CALIBRATED_ACC,
    GOALS,
    HOVER_ALT,
    SEED,
    Flight,
    estimation_errors,
    fly,
    fly_hover,
    fly_square,
    hold_then,
    take_off,
    tilt_from_level,
    touchdown,
)
from quadsim.gcs import GroundStation

pytestmark = pytest.mark.e2e

GLITCH_DEG = 0.0005
"""SIM_GPS1_GLTCH_X: latitude offset, deg (about 55 m North)."""
GLITCH_S = 10.0
SETTLE_S = 5.0
"""Hover before a fault is injected, simulated s."""


def _describe(err) -> str:
    return (f"horizontal {err.horizontal_m:.3f} m, vertical {err.vertical_m:.3f} m, velocity {err.velocity_mps:.3f} m/s, "
            f"tilt {err.tilt_deg:.3f} deg, heading {err.heading_deg:.3f} deg RMS over {err.samples} steps")  # fmt: skip


# Telemetry coverage. The autopilot sends both messages at every step, but at speed-up 0 on a loaded
# machine the ground station's reader can fall seconds behind and the kernel then drops datagrams
# (measured once: 15.9 s of simulated time lost in one square flight while 4 flights ran); the
# matched steps still measure the error, so a coverage of 80 % is required, not 100 %.
COVERAGE = 0.8


def _assert_goals_except_tilt(err, steps: int) -> None:
    assert err.samples >= COVERAGE * steps, f"telemetry missed steps: {err.samples} of {steps}"
    print(_describe(err))
    assert err.horizontal_m < GOALS["horizontal_m"], _describe(err)
    assert err.vertical_m < GOALS["vertical_m"], _describe(err)
    assert err.heading_deg < GOALS["heading_deg"], _describe(err)
    assert err.velocity_mps < 0.15, _describe(err)  # no goal in the issue; measured 0.06-0.08 m/s
    # The estimate is not the truth: a measure that compared the estimator with itself would give 0.
    assert err.horizontal_m > 0.01 and err.tilt_deg > 0.01, _describe(err)


# Tilt. In hover a horizontal accelerometer bias b cannot be told from a tilt of b / g (no estimator
# fusing GPS and a magnetometer heading can), and the square, flown without yawing, shows it only
# through its 9 deg of pitch on the legs. With PX4's generic EKF2_ABIAS_INIT (0.2) and
# EKF2_ACC_B_NOISE (0.003) the filter pushed the vertical residual of the walking z bias into the
# horizontal bias there (0.79 deg RMS over the square, seeds 7-9 median); with this vehicle's values
# (autopilot/estimation/params.py, docs/sensors.md "Accelerometer bias and the estimator's tilt")
# seed 7 gave 0.31 deg in hover and 0.39 over the square, so the goal itself is the bound.
TILT_BOUND_DEG = GOALS["tilt_deg"]
GOAL_SEEDS = (7, 8, 9)
"""Issue 7's goals are medians over these seeds (``bench/estimation_error.py --repeat 3``)."""


def test_hover_at_10_m_estimation_error(tmp_path: Path) -> None:
    flight, err = fly_hover(tmp_path, SEED)
    assert flight.window[1] - flight.window[0] == pytest.approx(30.0, abs=0.01)
    _assert_goals_except_tilt(err, 30 * 250)
    assert err.tilt_deg < TILT_BOUND_DEG, _describe(err)
    # It really hovered at 10 m: the truth, not the estimate, says so.
    it = slice(flight.truth.at(flight.window[0]), flight.truth.at(flight.window[1]))
    assert np.abs(-flight.truth.ned[it, 2] - HOVER_ALT).max() < 0.5


def test_square_mission_estimation_error(tmp_path: Path) -> None:
    flight, err = fly_square(tmp_path, SEED)  # measured from arming to the true touchdown
    _assert_goals_except_tilt(err, int((flight.window[1] - flight.window[0]) * 250))
    assert flight.window[1] - flight.window[0] > 40.0  # take-off, 80 m of legs, landing
    assert err.tilt_deg < TILT_BOUND_DEG, _describe(err)
    ned = flight.truth.ned[flight.truth.at(flight.window[0]) : flight.truth.at(flight.window[1])]
    assert np.ptp(ned[:, 0]) > 19.0 and np.ptp(ned[:, 1]) > 19.0  # it flew the 20 m square


@pytest.mark.parametrize("fly_it", [fly_hover, fly_square], ids=["hover", "square"])
def test_with_a_calibrated_accelerometer_the_tilt_goal_is_met(tmp_path: Path, fly_it) -> None:
    # The same flights and seed without accelerometer bias: the tilt error above is the bias's.
    flight, err = fly_it(tmp_path, SEED, params=CALIBRATED_ACC)
    _assert_goals_except_tilt(err, int((flight.window[1] - flight.window[0]) * 250))
    assert err.tilt_deg < GOALS["tilt_deg"], _describe(err)


@pytest.mark.slow
@pytest.mark.parametrize("fly_it", [fly_hover, fly_square], ids=["hover", "square"])
def test_goals_hold_as_medians_over_seeds_7_to_9(tmp_path: Path, fly_it) -> None:
    # The measure: the median over three seeds of each RMS error. One seed alone can miss the
    # tilt goal in hover (seed 8 draws a 0.08 m/s^2 y bias, unobservable there: 0.47 deg by itself).
    runs = [fly_it(tmp_path / str(seed), seed)[1] for seed in GOAL_SEEDS]
    for err in runs:
        print(_describe(err))
    for key, goal in GOALS.items():
        median = float(np.median([getattr(err, key) for err in runs]))
        assert median < goal, f"{key}: median {median:.3f} of {[round(getattr(e, key), 3) for e in runs]} >= {goal}"


def test_truth_source_has_no_estimation_error(tmp_path: Path) -> None:
    # A/B sanity check of the measure: with AHRS_EKF_TYPE = 10 the vehicle reports the simulator's
    # own state, so what is left is the float32 rounding of the telemetry (and a frame or clock
    # mismatch between the two sides would show here as metres and degrees).
    _, err = fly_hover(tmp_path, SEED, ekf_type=10)
    assert err.samples >= COVERAGE * 30 * 250
    print(_describe(err))
    assert err.horizontal_m < 1e-5 and err.vertical_m < 1e-5 and err.velocity_mps < 1e-5, _describe(err)
    assert err.tilt_deg < 1e-3 and err.heading_deg < 1e-3, _describe(err)


def _since(flight: Flight, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray]:
    """True positions from t0 to t1 (s) relative to the one at t0 (NED, m), and the true attitudes."""
    i0, i1 = flight.truth.at(t0), flight.truth.at(t1)
    return flight.truth.ned[i0:i1] - flight.truth.ned[i0], flight.truth.euler[i0:i1]


def _texts(flight: Flight, needle: str, t0: float = 0.0) -> list[float]:
    return [t for t, _, text in flight.statustexts if needle in text and t >= t0]


def test_gps_glitch_of_55_m_is_rejected_while_holding(tmp_path: Path) -> None:
    def script(gcs: GroundStation):
        t_alt = take_off(gcs)
        on = hold_then(gcs, round(t_alt + SETTLE_S, 1), lambda: gcs.inject("SIM_GPS1_GLTCH_X", GLITCH_DEG))
        off = hold_then(gcs, on + GLITCH_S, lambda: gcs.inject("SIM_GPS1_GLTCH_X", 0.0))
        gcs.run_for(10.0)  # and after the glitch: GPS accepted again, no jump
        return (on, off + 10.0), {"at_altitude": t_alt, "glitch_on": on, "glitch_off": off}

    flight = fly(tmp_path, SEED, script)
    on, off = flight.events["glitch_on"], flight.events["glitch_off"]
    assert off - on == pytest.approx(GLITCH_S, abs=0.01)
    moved, attitude = _since(flight, on, flight.window[1])
    drift = float(np.linalg.norm(moved, axis=1).max())
    tilt = math.degrees(float(tilt_from_level(attitude).max()))
    err = estimation_errors(flight.truth, flight.estimate, (on, off))
    rejected = _texts(flight, "GPS position rejected", on)
    accepted = _texts(flight, "GPS position accepted again", off)
    print(f"glitch {on:.3f}-{off:.3f} s: true position moved at most {drift:.2f} m, true tilt at most {tilt:.2f} deg; "
          f"rejected at {rejected[:1]}, accepted again at {accepted[:1]}; estimate off by at most "
          f"{err.horizontal_max_m:.2f} m during the glitch")  # fmt: skip
    assert drift < 3.0, f"the true position moved {drift:.2f} m during and after the glitch"
    assert tilt < 3.0, f"the true tilt reached {tilt:.2f} deg"
    assert rejected and rejected[0] < on + 1.0, flight.statustexts
    assert accepted, flight.statustexts
    assert not _texts(flight, "position lost", on), flight.statustexts  # velocity kept aiding: no failsafe
    assert err.horizontal_max_m < 3.0, _describe(err)  # the estimate did not follow the 55 m jump


def test_gps_loss_while_holding_lands_where_it_was(tmp_path: Path) -> None:
    def script(gcs: GroundStation):
        t_alt = take_off(gcs)
        off = hold_then(gcs, round(t_alt + SETTLE_S, 1), lambda: gcs.inject("SIM_GPS1_ENABLE", 0))
        landed = float(gcs.wait_landed(timeout_sim=60.0))  # landed and disarmed
        return (off, landed), {"at_altitude": t_alt, "gps_off": off, "disarmed": landed}

    flight = fly(tmp_path, SEED, script)
    off, disarmed = flight.events["gps_off"], flight.events["disarmed"]
    failsafe = _texts(flight, "Failsafe: position lost, landing", off)
    assert failsafe, flight.statustexts
    touchdown_t = touchdown(flight.truth, off)
    assert touchdown_t is not None, "never touched down"
    moved, attitude = _since(flight, off, disarmed)
    where = float(np.hypot(*moved[flight.truth.at(touchdown_t) - flight.truth.at(off), :2]))
    worst = float(np.hypot(moved[:, 0], moved[:, 1]).max())
    print(f"GPS off at {off:.3f} s; failsafe at {failsafe[0]:.3f} s; touchdown at {touchdown_t:.3f} s "
          f"({touchdown_t - off:.1f} s after), {where:.2f} m from where it was (at most {worst:.2f} m); "
          f"disarmed at {disarmed:.3f} s")  # fmt: skip
    assert where < 10.0 and worst < 10.0, f"touched down {where:.2f} m away, at most {worst:.2f} m"
    assert math.degrees(float(tilt_from_level(attitude).max())) < 10.0  # it descended, did not tumble
    assert off < failsafe[0] < touchdown_t <= disarmed
    assert touchdown_t - off < 40.0
