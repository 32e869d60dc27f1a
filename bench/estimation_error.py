"""Estimation error against the simulator's truth: hover at 10 m for 30 s and the square mission.

    .venv/bin/python bench/estimation_error.py              # one seeded run of each, the table
    .venv/bin/python bench/estimation_error.py --repeat 5   # seeds SEED..SEED+4, medians

Both processes run for real (``VehicleProcesses``, speed-up 0, default sensor noise, the EKF
flying). The simulator writes its ground truth at every control step (``--log``, ``_TruthLog`` of
``sitl/server.py``); the estimate is what the vehicle tells a ground station: LOCAL_POSITION_NED
and ATTITUDE, asked for at 250 Hz with SET_MESSAGE_INTERVAL so that every control step is seen,
read back from the ground station's telemetry log. Both are stamped with the simulated clock, so a
telemetry sample (``time_boot_ms``) and the truth row of the same step have the same millisecond:
they are matched exactly, never interpolated. The estimator is never compared with itself.

The flight helpers and the error measure are imported by ``tests/test_estimation_flight.py``.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import tempfile
import time
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Callable

import numpy as np
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from quadsim.gcs import GroundStation
from quadsim.launcher import VehicleProcesses

ROOT = Path(__file__).resolve().parent.parent
SQUARE = ROOT / "missions" / "square.txt"
SEED = 7
"""Seed of the simulator's random streams (sensors and environment) in the table's first run."""
HOLD_AT = 15.0
"""Sim time at which the simulator holds while the ground station arms: after the EKF converged (~11 s)."""
HOVER_ALT = 10.0
"""Hover height above home, m."""
HOVER_S = 30.0
"""Length of the measured hover, simulated s."""
TELEMETRY_HZ = 250.0
"""LOCAL_POSITION_NED and ATTITUDE rate: the control rate, every step."""
GOALS = {"horizontal_m": 0.3, "vertical_m": 0.2, "tilt_deg": 0.5, "heading_deg": 2.0}
"""Issue 7's goals for the RMS errors (no goal for the velocity)."""
CALIBRATED_ACC = {"SIM_ACC1_BON": 0.0, "SIM_ACC1_RW": 0.0}
"""An accelerometer without bias (turn-on or walk): in hover a horizontal bias b cannot be told from a
tilt of b / g (docs/sensors.md, SIM_ACC1_BON), so this isolates what the bias costs the tilt estimate."""


@dataclass(frozen=True)
class Track:
    """Positions, velocities and attitudes at the same steps, NED (docs/conventions.md, Frames)."""

    t_ms: np.ndarray
    """Simulated time of each step, integer milliseconds (the vehicle's time_boot_ms)."""
    ned: np.ndarray
    """(n, 3) position north, east, down about home, m."""
    vel: np.ndarray
    """(n, 3) velocity north, east, down, m/s."""
    euler: np.ndarray
    """(n, 3) roll, pitch, yaw (ZYX, body FRD to NED), rad."""

    def at(self, t_s: float) -> int:
        """Index of the first step at or after simulated time ``t_s``."""
        return int(np.searchsorted(self.t_ms, int(round(t_s * 1000.0))))


@dataclass(frozen=True)
class EstimationErrors:
    """RMS errors of the estimate against the truth over the matched steps of a window."""

    samples: int
    """Steps matched (truth and both telemetry messages of the same millisecond)."""
    horizontal_m: float
    """RMS horizontal position error, m."""
    vertical_m: float
    """RMS vertical position error, m."""
    velocity_mps: float
    """RMS of the 3D velocity error's norm, m/s."""
    tilt_deg: float
    """RMS angle between the true and the estimated body z axes, deg."""
    heading_deg: float
    """RMS heading (yaw) error, deg."""
    horizontal_max_m: float
    """Largest horizontal position error, m."""
    tilt_max_deg: float
    """Largest tilt error, deg."""


@dataclass(frozen=True)
class Flight:
    """What one flight left behind: truth, estimate, the ground station's view and its event times."""

    truth: Track
    estimate: Track
    window: tuple[float, float]
    """The measured part of the flight, simulated s."""
    statustexts: tuple[tuple[float, int, str], ...]
    """(sim time s, severity, text) of every STATUSTEXT."""
    events: dict[str, float]
    """Named simulated times (armed, at_altitude, glitch_on, ...)."""
    wall_s: float
    """Wall-clock seconds from the start of the processes to their stop."""


def read_truth(path: Path) -> Track:
    """The simulator's ground-truth log (``--log file.npz``), converted to NED (docs/conventions.md)."""
    with np.load(path) as d:
        t, xi, eta, xi_dot = d["t"], d["xi"], d["eta"], d["xi_dot"]
    c = np.array([1.0, -1.0, -1.0])  # model (x N, y W, z up) -> NED: a rotation of pi about x
    euler = eta * c  # roll = phi, pitch = -theta, yaw = -psi
    t_ms = np.round(t * 1000.0).astype(np.int64)
    keep = np.concatenate([np.diff(t_ms) > 0, [True]])  # a step logged twice (start, hold): its last row
    return Track(t_ms[keep], (xi * c)[keep], (xi_dot * c)[keep], euler[keep])


def read_estimate(tlog: Path, sysid: int) -> Track:
    """The vehicle's estimate from a telemetry log: steps with both LOCAL_POSITION_NED and ATTITUDE."""
    pos: dict[int, tuple[float, ...]] = {}
    att: dict[int, tuple[float, float, float]] = {}
    log = mavutil.mavlink_connection(str(tlog), dialect="common")
    try:
        while (msg := log.recv_match(type=["LOCAL_POSITION_NED", "ATTITUDE"])) is not None:
            if msg.get_srcSystem() != sysid or msg.get_srcComponent() != 1:
                continue
            if msg.get_type() == "LOCAL_POSITION_NED":
                pos[msg.time_boot_ms] = (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz)
            else:
                att[msg.time_boot_ms] = (msg.roll, msg.pitch, msg.yaw)
    finally:
        log.close()
    t_ms = np.array(sorted(pos.keys() & att.keys()), dtype=np.int64)
    p = np.array([pos[int(k)] for k in t_ms], dtype=float).reshape(-1, 6)
    e = np.array([att[int(k)] for k in t_ms], dtype=float).reshape(-1, 3)
    return Track(t_ms, p[:, 0:3], p[:, 3:6], e)


def body_z(euler: np.ndarray) -> np.ndarray:
    """(n, 3) body z axis in NED: the third column of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = euler[:, 0], euler[:, 1], euler[:, 2]
    return np.stack([
        np.cos(y) * np.sin(p) * np.cos(r) + np.sin(y) * np.sin(r),
        np.sin(y) * np.sin(p) * np.cos(r) - np.cos(y) * np.sin(r),
        np.cos(p) * np.cos(r),
    ], axis=1)  # fmt: skip


def angle_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle between unit vectors row by row, rad (atan2 of |a x b| and a.b: exact near 0)."""
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), np.sum(a * b, axis=1))


def tilt_from_level(euler: np.ndarray) -> np.ndarray:
    """Angle of the body z axis from the vertical, rad."""
    return angle_between(body_z(euler), np.tile([0.0, 0.0, 1.0], (len(euler), 1)))


def wrap_pi(a: np.ndarray) -> np.ndarray:
    """Angles wrapped to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def matched(truth: Track, estimate: Track, window: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """Indices (into truth, into estimate) of the steps in ``window`` (s) that both have."""
    lo, hi = (int(round(x * 1000.0)) for x in window)
    _, it, ie = np.intersect1d(truth.t_ms, estimate.t_ms, assume_unique=True, return_indices=True)
    inside = (truth.t_ms[it] >= lo) & (truth.t_ms[it] <= hi)
    return it[inside], ie[inside]


def estimation_errors(truth: Track, estimate: Track, window: tuple[float, float]) -> EstimationErrors:
    """The estimate's RMS errors against the truth over ``window`` (simulated s), matched by millisecond."""
    it, ie = matched(truth, estimate, window)
    if len(it) == 0:
        raise ValueError(f"no step of the window {window} has both truth and telemetry")
    dp = estimate.ned[ie] - truth.ned[it]
    dv = estimate.vel[ie] - truth.vel[it]
    tilt = angle_between(body_z(estimate.euler[ie]), body_z(truth.euler[it]))
    heading = wrap_pi(estimate.euler[ie, 2] - truth.euler[it, 2])
    horizontal = np.hypot(dp[:, 0], dp[:, 1])

    def rms(x: np.ndarray) -> float:
        return float(np.sqrt(np.mean(np.square(x))))

    return EstimationErrors(
        samples=len(it),
        horizontal_m=rms(horizontal),
        vertical_m=rms(dp[:, 2]),
        velocity_mps=rms(np.linalg.norm(dv, axis=1)),
        tilt_deg=math.degrees(rms(tilt)),
        heading_deg=math.degrees(rms(heading)),
        horizontal_max_m=float(horizontal.max()),
        tilt_max_deg=math.degrees(float(tilt.max())),
    )


def touchdown(truth: Track, after: float) -> float | None:
    """Simulated time of the first step on the ground (true altitude < 5 mm) once the vehicle has
    been above 1 m after ``after`` (s); None if it did not land.

    The model's ground is z = 0 (``ModelOptions.ground``): resting on it, the altitude is 0 exactly.
    """
    alt = -truth.ned[truth.at(after) :, 2]
    up = np.flatnonzero(alt > 1.0)
    if len(up) == 0:
        return None
    down = np.flatnonzero(alt[up[0] :] < 0.005)
    return None if len(down) == 0 else float(truth.t_ms[truth.at(after) + up[0] + down[0]]) / 1000.0


# ---------------------------------------------------------------------------------------- flying


def hold_then(gcs: GroundStation, t_s: float, action: Callable[[], None]) -> float:
    """Hold the simulation at ``t_s`` (SIM_HOLD_T), do ``action`` at that step, go on; returns the held time.

    Whatever ``action`` sets (a glitch, GPS off) then takes effect from the step after the held one,
    a known simulated instant, whatever the wall clock did meanwhile. The held time is the vehicle's
    newest time stamp while held: ``t_s`` rounded up to a step, or later if the simulation had
    already passed ``t_s`` when the parameter reached it.
    """
    gcs.set_param("SIM_HOLD_T", t_s)
    gcs.wait_held(t_s)
    held = gcs.sim_time()
    action()
    gcs.release_hold()
    return held


def start_at_hold(gcs: GroundStation, ekf_type: int, params: dict[str, float] | None = None) -> None:
    """Wait until the vehicle is ready to arm and the simulation holds at HOLD_AT; set the source and rates.

    ``params`` are set as soon as the vehicle answers (the first simulated second), before the
    estimator converges.
    """
    gcs.wait_ready(60.0)
    for name, value in (params or {}).items():
        gcs.set_param(name, value)
    assert gcs.set_param("AHRS_EKF_TYPE", ekf_type) == ekf_type
    gcs.wait_ready_to_arm(HOLD_AT)
    gcs.wait_held(HOLD_AT)
    for msg_id in (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink.MAVLINK_MSG_ID_ATTITUDE):
        assert gcs.set_message_interval(msg_id, TELEMETRY_HZ), f"message {msg_id} at {TELEMETRY_HZ:g} Hz refused"


def take_off(gcs: GroundStation, alt: float = HOVER_ALT) -> float:
    """Arm at the hold, take off to ``alt`` m above home (NAV_TAKEOFF, AMSL), release; returns when there (sim s).

    The vehicle then holds its position (PX4: Takeoff ends in Hold).
    """
    gcs.arm()
    home = gcs.home or gcs.origin()
    assert home is not None, "the vehicle knows no home"
    nan = math.nan
    gcs.command_long(mavlink.MAV_CMD_NAV_TAKEOFF, nan, nan, nan, nan, nan, nan, home.alt + alt)
    gcs.release_hold()
    return float(gcs.wait_until(lambda: -gcs.position_ned()[2] >= alt - 0.1 and gcs.sim_time(), 30.0,
                                f"take-off to {alt:g} m"))  # fmt: skip


def fly(
    workdir: Path,
    seed: int,
    script: Callable[[GroundStation], tuple[tuple[float, float], dict[str, float]]],
    ekf_type: int = 3,
    params: dict[str, float] | None = None,
) -> Flight:
    """Start the vehicle (held at HOLD_AT, ready to arm), run ``script``, stop, read truth and telemetry.

    ``script(gcs)`` flies and returns (the window to measure, named event times). ``ekf_type``:
    AHRS_EKF_TYPE (3 the EKF, 10 the simulator's truth). ``params``: set at start (``start_at_hold``).
    """
    workdir.mkdir(parents=True, exist_ok=True)
    truth_path, tlog = workdir / "truth.npz", workdir / "flight.tlog"
    wall = time.monotonic()
    with VehicleProcesses(speedup=0.0, default_links=False, seed=seed, hold_at=HOLD_AT, sim_log=truth_path,
                          tlog=tlog, log=workdir / "logs") as procs:  # fmt: skip
        gcs = procs.gcs
        assert gcs is not None
        start_at_hold(gcs, ekf_type, params)
        window, events = script(gcs)
        sysid = procs.sysid
        texts = tuple(gcs.statustexts)
    wall = time.monotonic() - wall  # the truth log is written when the simulator stops
    return Flight(read_truth(truth_path), read_estimate(tlog, sysid), window, texts, events, wall)


def hover_script(gcs: GroundStation) -> tuple[tuple[float, float], dict[str, float]]:
    """Take off to HOVER_ALT and hold there HOVER_S; the window is the hover."""
    t_alt = take_off(gcs)
    gcs.run_for(HOVER_S)
    return (t_alt, t_alt + HOVER_S), {"at_altitude": t_alt}


def square_script(gcs: GroundStation) -> tuple[tuple[float, float], dict[str, float]]:
    """Fly missions/square.txt from the hold (take-off, four legs, landing); the window is arm to disarm
    (``fly_square`` ends it at the true touchdown)."""
    gcs.upload_mission(SQUARE)
    gcs.start_mission()  # Mission mode, arm: the vehicle takes off when released
    gcs.release_hold()
    gcs.wait_mission_complete(timeout_sim=120.0)
    t_end = float(gcs.wait_landed(timeout_sim=30.0))
    return (HOLD_AT, t_end), {"disarmed": t_end}


def fly_hover(workdir: Path, seed: int = SEED, ekf_type: int = 3,
              params: dict[str, float] | None = None) -> tuple[Flight, EstimationErrors]:
    flight = fly(workdir, seed, hover_script, ekf_type, params)
    return flight, estimation_errors(flight.truth, flight.estimate, flight.window)


def fly_square(workdir: Path, seed: int = SEED, params: dict[str, float] | None = None) -> tuple[Flight, EstimationErrors]:
    """The square mission, measured from arming to the true touchdown.

    Not to the disarm: the vehicle's touchdown detector waits for an estimated height within 0.1 m
    of home, and with the estimate's height error on the ground that can take a minute (seeds 9,
    10), which would fill the window with the vehicle standing still.
    """
    flight = fly(workdir, seed, square_script, 3, params)
    down = touchdown(flight.truth, HOLD_AT)
    assert down is not None, "the square flight never touched down"
    flight = replace(flight, window=(flight.window[0], down), events={**flight.events, "touchdown": down})
    return flight, estimation_errors(flight.truth, flight.estimate, flight.window)


# ---------------------------------------------------------------------------------------- table

_COLUMNS = (
    ("horizontal_m", "horiz. m"), ("vertical_m", "vert. m"), ("velocity_mps", "vel. m/s"),
    ("tilt_deg", "tilt deg"), ("heading_deg", "head. deg"), ("horizontal_max_m", "h.max m"),
    ("tilt_max_deg", "t.max deg"),
)  # fmt: skip


def table(rows: dict[str, list[EstimationErrors]]) -> str:
    """The RMS table (medians over the runs of each row), with the goals as the last line."""
    out = [f"{'flight':36s}" + "".join(f"{h:>11s}" for _, h in _COLUMNS) + "   steps"]
    for name, runs in rows.items():
        med = {f.name: statistics.median(getattr(r, f.name) for r in runs) for f in fields(EstimationErrors)}
        label = f"{name} (median of {len(runs)})" if len(runs) > 1 else name
        out.append(f"{label:36s}" + "".join(f"{med[k]:11.3f}" for k, _ in _COLUMNS) + f"{int(med['samples']):8d}")
    out.append(f"{'goal (RMS)':36s}" + "".join(f"{'< ' + format(GOALS[k], 'g') if k in GOALS else '-':>11s}"
                                               for k, _ in _COLUMNS))  # fmt: skip
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=1, help="runs of each flight, seeds SEED, SEED+1, ...")
    ap.add_argument("--seed", type=int, default=SEED, help="seed of the first run")
    args = ap.parse_args(argv)
    flights: dict[str, Callable[[Path, int], tuple[Flight, EstimationErrors]]] = {
        "hover 10 m, 30 s": lambda d, seed: fly_hover(d, seed),
        "square mission": lambda d, seed: fly_square(d, seed),
        "hover, calibrated acc": lambda d, seed: fly_hover(d, seed, params=CALIBRATED_ACC),
        "square, calibrated acc": lambda d, seed: fly_square(d, seed, params=CALIBRATED_ACC),
        "hover, truth source": lambda d, seed: fly_hover(d, seed, ekf_type=10),
    }
    rows: dict[str, list[EstimationErrors]] = {name: [] for name in flights}
    with tempfile.TemporaryDirectory(prefix="estimation-error-") as tmp:
        for i in range(args.repeat):
            seed = args.seed + i
            for k, (name, run) in enumerate(flights.items()):
                flight, err = run(Path(tmp) / f"{k}-{seed}", seed)
                rows[name].append(err)
                print(f"  {name}, seed {seed}: {err.samples} steps over {flight.window[1] - flight.window[0]:.1f} s sim "
                      f"({flight.wall_s:.1f} s wall): horizontal {err.horizontal_m:.3f} m, vertical {err.vertical_m:.3f} m, "
                      f"velocity {err.velocity_mps:.3f} m/s, tilt {err.tilt_deg:.3f} deg, heading {err.heading_deg:.3f} deg",
                      file=sys.stderr, flush=True)  # fmt: skip
    print("## estimation error against the simulator's truth (RMS; default sensor noise, the EKF flying)")
    print(table(rows))
    print("calibrated acc: SIM_ACC1_BON = 0 and SIM_ACC1_RW = 0 (no accelerometer bias), the rest default;")
    print("truth source: AHRS_EKF_TYPE = 10 (the A/B sanity check: the measure itself is exact)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
