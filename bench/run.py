"""Benchmarks: print numbers (medians of repeated runs), assert nothing.

    make bench                      # everything
    .venv/bin/python bench/run.py physics floor

The machine is shared and noisy: read medians and ratios, not single runs.
"""

from __future__ import annotations

import argparse
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
REPEATS = 5


def _median_runs(fn, repeats: int = REPEATS) -> tuple[float, list[float]]:
    runs = [fn() for _ in range(repeats)]
    return statistics.median(runs), runs


def bench_physics() -> None:
    """RK4 steps per second of one vehicle, loop inside the compiled kernel."""
    from quadcore.model.quadmodel import QuadModel
    from quadcore.model.params import Formulation, ModelOptions

    print("## physics: RK4 steps/s, one vehicle, one core")
    for formulation, n in ((Formulation.QUATERNION, 2_000_000), (Formulation.NEWTON_EULER, 200_000), (Formulation.EULER_LAGRANGE, 100_000)):
        for dt in (1e-4, 1e-3):
            m = QuadModel(options=ModelOptions(formulation=formulation), dt=dt)
            w = m.w * np.array([1.001, 0.999, 1.0, 1.0])
            m.step(w, 10)  # compile

            def run() -> float:
                m.reset()
                t0 = time.perf_counter()
                m.step(w, n)
                return n / (time.perf_counter() - t0)

            med, runs = _median_runs(run)
            print(
                f"{formulation.value:15s} dt={dt:g}: {med / 1e6:6.2f} M steps/s (median of {len(runs)}: "
                f"{', '.join(f'{r / 1e6:.2f}' for r in runs)}), real-time factor {med * dt:,.0f}x"
            )
    m = QuadModel(dt=1e-3)
    m.step(m.w, 4)

    def per_call() -> float:
        t0 = time.perf_counter()
        for _ in range(20_000):
            m.step(m.w, 4)
        return (time.perf_counter() - t0) / 20_000 * 1e6

    med, _ = _median_runs(per_call)
    print(f"one 250 Hz control period (4 physics steps) called from Python: {med:.2f} us")


def bench_floor() -> None:
    """The bare pymavlink + loopback UDP round trip: the ceiling of any two-process lockstep."""
    print("## floor: pymavlink encode+parse round trip over loopback UDP (two processes)")
    cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    _floor_run("processes on any core", None)
    if cores:
        _floor_run(f"both processes pinned to core {cores[0]} (as quad-sim runs a vehicle)", cores[0])


def _floor_run(label: str | None, core: int | None) -> float:
    """Round trips per second / 250 of the bare pymavlink echo (printed unless ``label`` is None)."""
    from pymavlink.dialects.v20 import common as mavlink

    before = os.sched_getaffinity(0) if core is not None else None
    if core is not None:
        os.sched_setaffinity(0, {core})  # the child inherits it
    child = subprocess.Popen([sys.executable, "-c", _ECHO], stdout=subprocess.PIPE, text=True)
    try:
        port = int(child.stdout.readline())
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=25)
        rx = mavlink.MAVLink(None, srcSystem=250, srcComponent=0)

        def run(n: int = 5000) -> float:
            t0 = time.perf_counter()
            for i in range(n):
                imu = mav.highres_imu_encode(i, 0, 0, -9.81, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0x3F)
                sock.sendto(imu.pack(mav), ("127.0.0.1", port))
                data = sock.recv(2048)
                rx.parse_buffer(data)
            return n / (time.perf_counter() - t0)

        run(200)
        med, runs = _median_runs(run)
        if label is not None:
            print(f"{label}: {med:,.0f} round trips/s (median of {len(runs)}), i.e. {med / 250:.0f}x real time at 250 Hz")
        return med / 250.0
    finally:
        child.kill()
        child.wait()
        if before is not None:
            os.sched_setaffinity(0, before)


_ECHO = """
import socket
from pymavlink.dialects.v20 import common as mavlink
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); s.bind(("127.0.0.1", 0))
print(s.getsockname()[1], flush=True)
rx = mavlink.MAVLink(None); tx = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
while True:
    data, addr = s.recvfrom(2048)
    for m in rx.parse_buffer(data) or []:
        out = tx.hil_actuator_controls_encode(m.time_usec, [0.5] * 16, 0, 1)
        s.sendto(out.pack(tx), addr)
"""


def bench_reproduce() -> None:
    """Wall time of `quad-sim reproduce` end to end (all sections, figures included)."""
    print("## reproduce: quad-sim reproduce, end to end")
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "quadsim.reproduce", "--no-progress", "--out", tmp], check=True, cwd=ROOT)
        print(f"wall time: {time.perf_counter() - t0:.1f} s (one run; includes Numba compilation from a warm cache)")


def bench_lockstep() -> None:
    """Two processes in lockstep (250 Hz control, 1 kHz physics) flying missions/square.txt as fast as they can.

    Each repeat measures the pinned floor and then the pair, back to back, so that their ratio
    compares the two under the same load; the median of the ratios is the figure.
    """
    from quadsim.fly import fly_mission

    print("## lockstep: SITL + autopilot flying the square mission at speed-up 0 (as fast as possible)")
    cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    rtfs: list[float] = []
    ratios: list[float] = []
    breakdowns: list[list[str]] = []
    for _ in range(LOCKSTEP_REPEATS):
        floor = _floor_run(None, cores[0]) if cores else None
        with tempfile.TemporaryDirectory() as tmp:
            s = fly_mission(ROOT / "missions" / "square.txt", speedup=0, out_dir=tmp, log=None, plot=False)
            breakdowns.append(_per_step_lines(Path(tmp) / "logs"))
        if not s.completed:
            raise RuntimeError(f"the benchmark flight did not complete: {s.reason}")
        rtf = s.flight_time_s / s.flight_wall_s
        rtfs.append(rtf)
        if floor is not None:
            ratios.append(rtf / floor)
            print(f"  floor {floor:.1f}x, lockstep {rtf:.1f}x: ratio {rtf / floor:.2f}")
    print(f"real-time factor: {statistics.median(rtfs):.1f}x (median of {len(rtfs)}: {', '.join(f'{r:.1f}' for r in rtfs)})")
    if ratios:
        print(f"lockstep / floor (both pinned to core {cores[0]}, measured back to back): {statistics.median(ratios):.2f} "
              f"(median of {len(ratios)}; sensors, estimator and telemetry on)")
    median_run = sorted(range(len(rtfs)), key=rtfs.__getitem__)[len(rtfs) // 2]
    print("per-step breakdown of the median run (each process's own counters, printed when it stops):")
    for line in breakdowns[median_run]:
        print(f"  {line}")


LOCKSTEP_REPEATS = 5


def _per_step_lines(log_dir: Path) -> list[str]:
    """The stop summaries in which the simulator and the autopilot say where a control period went."""
    lines = []
    for log in sorted(log_dir.glob("*")):
        for line in log.read_text(errors="replace").splitlines():
            if "per step" in line or "per period" in line:
                lines.append(line.strip())
    return lines


def bench_estimator() -> None:
    """Per-step cost of the estimation chain: the simulator's sensors, the sensors' health, the EKF."""
    from autopilot.estimation.ekf import Ekf
    from autopilot.estimation.params import EkfParams
    from autopilot.estimation.sensor_health import SensorHealth
    from quadcore.frames import DEFAULT_HOME
    from quadcore.wire import sim_layout as L
    from sitl.sensors.suite import SensorParams, SensorSuite

    print("## estimator: cost per 250 Hz step, called from Python, a parked vehicle with default sensor noise")
    period = 4000
    suite = SensorSuite(SensorParams.from_sim_params({}), np.random.SeedSequence(1), DEFAULT_HOME, period)
    truth = np.zeros(L.TRUTH_SIZE)
    truth[L.TRUTH_Q] = 1.0
    truth[L.TRUTH_SF + 2] = -9.81
    warm, n = 5000, 25_000
    frames = [suite.sample(k * period, truth) for k in range(warm + n)]
    t0 = time.perf_counter()
    for k in range(warm, warm + n):
        suite.sample(k * period, truth)
    sample_us = (time.perf_counter() - t0) / n * 1e6
    health = SensorHealth()
    t0 = time.perf_counter()
    for k in range(warm + n):
        health.update(k * period, *frames[k])
    health_us = (time.perf_counter() - t0) / (warm + n) * 1e6
    ekf = Ekf(EkfParams())
    ekf.set_home(DEFAULT_HOME)
    for k in range(warm):  # align, pass the GPS checks, fuse
        ekf.step(k * period, *frames[k])
    clock = time.perf_counter_ns
    chunks: list[tuple[list[int], list[int]]] = []
    for c in range(5):  # five chunks of 5000 steps, on in simulated time
        imu, gps = [], []
        for k in range(warm + c * 5000, warm + (c + 1) * 5000):
            sensors, fix = frames[k]
            t = clock()
            ekf.step(k * period, sensors, fix)
            (imu if fix is None else gps).append(clock() - t)
        chunks.append((imu, gps))
    print(f"simulator: SensorSuite.sample: {sample_us:.1f} us")
    print(f"autopilot: SensorHealth.update: {health_us:.1f} us")
    for label, i in (("Ekf.step, IMU prediction only", 0), ("Ekf.step with a GPS sample (5 Hz)", 1)):
        meds = [statistics.median(ch[i]) / 1000.0 for ch in chunks]
        print(f"autopilot: {label}: {statistics.median(meds):.1f} us (medians of 5 chunks: "
              f"{', '.join(f'{m:.1f}' for m in meds)})")


_CEILING_LOOP = "import os, sys\nos.sched_setaffinity(0, {int(sys.argv[1])})\ns = 0\nfor i in range(4_000_000):\n    s += i * i % 7\n"


def _machine_ceiling() -> tuple[float, list[float]]:
    """What 2 jobs can get over 1 on this machine at best: two CPU-bound processes, one pinned per core,
    against one alone (2 x alone / side by side; 2.0 on two independent cores). Median of 3."""
    cores = sorted(os.sched_getaffinity(0))[:2] if hasattr(os, "sched_getaffinity") else []
    if len(cores) < 2:
        return float("nan"), []

    def timed(*which: int) -> float:
        t0 = time.perf_counter()
        procs = [subprocess.Popen([sys.executable, "-c", _CEILING_LOOP, str(c)]) for c in which]
        for p in procs:
            p.wait()
        return time.perf_counter() - t0

    def one() -> float:
        return 2.0 * timed(cores[0]) / timed(*cores)

    return _median_runs(one, 3)


CAMPAIGN_REPEATS = 3


def bench_campaign() -> None:
    """Campaign throughput with 1 and 2 jobs: flight-seconds per wall-second, speed-up, share of wall time not flying.

    Each job flies its runs on one vehicle pair, reset between runs (quadsim.campaign.VehiclePool).
    The start/stop share is the wall time the runs spent starting, resetting, pausing and stopping
    vehicle processes (RunResult.vehicle_wall_s, summed over the runs) over jobs x the campaign's wall time.
    Each job count flies a short and a long campaign, the job counts taking turns, three times: the
    difference of the two is the steady state (wall seconds a run adds), the rest the campaign's
    fixed cost (worker and first vehicle start-up, report). Beside them, the machine's own ceiling
    for two jobs (``_machine_ceiling``).
    """
    from quadsim.campaign import load_campaign, run_campaign

    short, long = 4, 12
    print(f"## campaign: square mission, wind 0-5 m/s, 1 job and 2 jobs (one reset pair per job), "
          f"{short} and {long} runs, {CAMPAIGN_REPEATS} times")
    walls: dict[tuple[int, int], list[float]] = {}
    shares: dict[tuple[int, int], list[tuple[float, float, float]]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        specs = {}
        for runs in (short, long):
            scenario = Path(tmp) / f"campaign{runs}.toml"
            scenario.write_text(
                f'[campaign]\nmission = "{ROOT / "missions" / "square.txt"}"\nruns = {runs}\nspeedup = 0\n'
                "[campaign.ranges]\nSIM_WIND_SPD = [0.0, 5.0]\n[campaign.criteria]\nall_waypoints_reached = true\n"
            )
            specs[runs] = load_campaign(scenario)
        for _ in range(CAMPAIGN_REPEATS):
            for runs in (short, long):
                for jobs in (1, 2):
                    t0 = time.perf_counter()
                    _, results = run_campaign(specs[runs], runs=runs, jobs=jobs, out_dir=Path(tmp) / "out",
                                              progress=False)
                    wall = time.perf_counter() - t0
                    failed = sum(r.summary is None or not r.summary.completed for r in results)
                    if failed:
                        raise RuntimeError(f"{failed} of the benchmark campaign's runs did not complete")
                    flown = sum(r.summary.flight_time_s for r in results)
                    vehicle = sum(r.vehicle_wall_s for r in results)
                    flying = sum(r.summary.flight_wall_s for r in results)
                    walls.setdefault((jobs, runs), []).append(wall)
                    shares.setdefault((jobs, runs), []).append((flown / wall, 100.0 * vehicle / (jobs * wall),
                                                                100.0 * flying / (jobs * wall)))
    med = {k: statistics.median(v) for k, v in walls.items()}
    for runs in (short, long):
        for jobs in (1, 2):
            rate, starting, flying = (statistics.median(x) for x in zip(*shares[jobs, runs]))
            print(f"{runs:2d} runs, {jobs} job{'s' if jobs > 1 else ' '}: {med[jobs, runs]:5.1f} s wall "
                  f"({', '.join(f'{w:.1f}' for w in walls[jobs, runs])}): {rate:4.1f} flight-s per wall-s; "
                  f"starting/resetting/stopping vehicles {starting:4.1f} %, flying (arm to landing) {flying:4.1f} % "
                  f"of the jobs' wall time")
    per_run = {j: (med[j, long] - med[j, short]) / (long - short) for j in (1, 2)}
    fixed = {j: med[j, short] - short * per_run[j] for j in (1, 2)}
    print(f"speed-up 1 -> 2 jobs: {med[1, long] / med[2, long]:.2f}x over {long} runs, {med[1, short] / med[2, short]:.2f}x "
          f"over {short}; steady state {per_run[1] / per_run[2]:.2f}x ({per_run[1]:.2f} -> {per_run[2]:.2f} wall s a run); "
          f"fixed cost {fixed[1]:.1f} / {fixed[2]:.1f} s a campaign (from the medians)")
    ceiling, runs_ = _machine_ceiling()
    print(f"machine ceiling for 2 jobs (two CPU-bound processes, one per core, against one alone): {ceiling:.2f}x "
          f"(median of {len(runs_)}: {', '.join(f'{r:.2f}' for r in runs_)})")


def bench_estimation_error() -> None:
    """The estimator's RMS error against the simulator's truth in hover and over the square (bench/estimation_error.py)."""
    print("## estimation error: EKF against the simulator's truth, default sensor noise (seeds 7-9, medians)")
    subprocess.run([sys.executable, str(ROOT / "bench" / "estimation_error.py"), "--repeat", "3"], check=True, cwd=ROOT)


BENCHES = {
    "physics": bench_physics,
    "floor": bench_floor,
    "estimator": bench_estimator,
    "estimation_error": bench_estimation_error,
    "lockstep": bench_lockstep,
    "campaign": bench_campaign,
    "reproduce": bench_reproduce,
}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("which", nargs="*", help=f"benchmarks to run, of {', '.join(BENCHES)} (default: all)")
    args = parser.parse_args()
    unknown = [w for w in args.which if w not in BENCHES]
    if unknown:
        parser.error(f"unknown benchmark(s) {unknown}; choose from {list(BENCHES)}")
    print(f"python {sys.version.split()[0]}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}")
    for name in args.which or BENCHES:
        BENCHES[name]()
        print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
