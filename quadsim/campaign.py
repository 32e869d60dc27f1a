"""``quad-sim campaign``: Monte Carlo runs of one mission over seeds and parameter ranges, with a report.

A campaign is a scenario file (``sitl.scenario``: the timed disturbances every run gets) with a
``[campaign]`` table::

    [campaign]
    mission = "missions/square.txt"   # relative to this file's folder, else to the working folder
    runs = 20                         # default 10; --runs overrides
    seed = 1                          # base seed of the runs' seeds and samples (default 0)
    speedup = 0                       # simulator speed-up (default 0 = as fast as it goes)
    timeout_s = 300                   # per run, simulated s (default 2 x max_duration_s, else 600)

    [campaign.ranges]                 # vehicle parameters drawn per run, uniform in [lo, hi]
    SIM_WIND_SPD = [0.0, 5.0]
    SIM_WIND_DIR = [0.0, 360.0]
    MPC_XY_CRUISE = 2.0               # a single number is the same in every run

    [campaign.criteria]               # a run passes when it completes and meets all of these
    max_tracking_error_m = 3.0
    rms_tracking_error_m = 1.0
    all_waypoints_reached = true
    waypoints_within_radius = true
    max_duration_s = 120

Run i gets its simulator seed and its parameter draws from child i of one
``numpy.random.SeedSequence(seed)``, so a run's values depend only on the base seed and i (not on
the number of runs or the order they finish in). Each run is ``quadsim.fly.fly_mission`` on a
vehicle pair of its worker (``VehiclePool``: one pair per job on a free instance and its own core,
started once and reset between runs, which flies as a new pair but spends the run's time flying,
not starting processes), in parallel local processes (``--jobs``) or on a Dask
cluster (``--scheduler tcp://HOST:PORT``). Both go through the same code: a worker may be another
machine, so each task carries the mission's and the scenario's text (not their paths); the worker
writes them into a temporary folder of its own, flies there, and sends back the summary, the
track for the plots and every file of the flight; the worker's folder is then deleted. The client
writes everything: the per-run folders ``runs/run_NNN/`` (track.csv, path.png, summary.json,
flight.tlog, logs/) and the report in ``--out`` (default out/campaign/): report.md, report.json,
tracking_error.png and worst_run_path.png. The report lists the scenario's events and, for every
run, the ``quad-sim fly`` command that flies that run again on its own.
"""

from __future__ import annotations

import atexit
import difflib
import json
import math
import shlex
import shutil
import signal
import sys
import tempfile
import threading
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field, replace
from multiprocessing import get_context
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np
from matplotlib.figure import Figure
from tqdm import tqdm

from quadsim.fly import DEFAULT_ARM_AT_S, FlightSummary, fly_mission, plot_path
from quadsim.gcs import pin_thread

DEFAULT_OUT = Path("out/campaign")
TRACK_POINTS = 2000
"""Most track points a run sends back for the report's plot."""
_FAILED_SHOWN = 5
"""Failed runs whose re-fly command the console shows (the report has all)."""

_CAMPAIGN_KEYS = {"mission", "runs", "seed", "speedup", "timeout_s", "ranges", "criteria"}
_NUMBER_CRITERIA = {
    "max_tracking_error_m": "largest distance from the planned path <= limit (m)",
    "rms_tracking_error_m": "RMS distance from the planned path <= limit (m)",
    "max_duration_s": "flight time (simulated) <= limit (s)",
}
_BOOL_CRITERIA = {
    "all_waypoints_reached": "the vehicle reported every navigation item reached",
    "waypoints_within_radius": "the track came within each waypoint's acceptance radius",
}


class CampaignError(ValueError):
    """A campaign file that cannot be run; the message names the file and the key."""


@dataclass(frozen=True)
class ParamRange:
    """A vehicle parameter drawn per run, uniformly in [low, high] (integers for INT32 parameters)."""

    name: str
    low: float
    high: float
    integer: bool = False


@dataclass(frozen=True)
class CampaignSpec:
    """A validated campaign."""

    scenario: Path
    """The scenario file, relative to the working folder when it is inside it (as shown in the report)."""
    mission: Path
    """The mission file, likewise."""
    runs: int
    seed: int
    speedup: float
    timeout_s: float
    """Per-run time-out, simulated s."""
    ranges: tuple[ParamRange, ...]
    criteria: tuple[tuple[str, float | bool], ...]
    """(name, limit) in file order; booleans for the yes/no criteria."""
    events: tuple[Any, ...] = ()
    """The scenario's events (``sitl.scenario`` event dataclasses), in time order."""
    scenario_text: str = ""
    """The scenario file's text, as the workers get it ("" = read ``scenario`` when planning)."""
    mission_text: str = ""
    """The mission file's text, likewise."""
    cwd: Path = field(default_factory=Path.cwd)
    """The folder relative paths are relative to (where the re-fly commands must run)."""


@dataclass(frozen=True)
class RunSpec:
    """Everything one run needs (picklable, sent to the worker, which may be another machine)."""

    index: int
    seed: int
    params: tuple[tuple[str, float], ...]
    """(name, value) drawn for this run, sorted by name."""
    mission: str
    """The mission file as the client names it (for the report and the re-fly command; never opened by the worker)."""
    scenario: str
    """The scenario file, likewise."""
    speedup: float
    timeout_s: float
    """Simulated s."""
    out_dir: str
    """The run's folder on the client; the worker never writes there."""
    mission_text: str = ""
    """The mission file's content: the worker flies a copy of it."""
    scenario_text: str = ""
    """The scenario file's content, likewise."""
    fresh_vehicle: bool = False
    """Fly on a new pair of processes instead of the worker's pair, reset (the same flight, slower)."""


@dataclass(frozen=True)
class RunResult:
    """What a run sends back: everything the client needs to write the run's files and the report."""

    spec: RunSpec
    summary: FlightSummary | None
    error: str = ""
    """Why the flight could not be set up (then ``summary`` is None)."""
    track: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    """Down-sampled flown track: t (s), north, east, down (m)."""
    files: tuple[tuple[str, bytes], ...] = ()
    """The flight's files (path relative to the run's folder, content), written by the client into ``spec.out_dir``."""
    vehicle_wall_s: float = 0.0
    """Wall seconds the run spent starting, resetting, pausing and stopping vehicle processes (not flying)."""


# --- the campaign file --------------------------------------------------------------------------------


def _number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _param_limits(name: str) -> tuple[float, float, bool]:
    """(min, max, integer) of a vehicle parameter; CampaignError if the vehicle has no such parameter."""
    from autopilot.parameters import INT32, PARAMS

    defs = {d.name: d for d in PARAMS}
    d = defs.get(name)
    if d is None:
        close = difflib.get_close_matches(name, defs, n=3)
        hint = f" (did you mean {', '.join(close)}?)" if close else ""
        raise CampaignError(f"unknown vehicle parameter {name!r}{hint}")
    if d.read_only:
        raise CampaignError(f"{name} is read-only")
    return d.min, d.max, d.ptype == INT32


def clean_path(path: str | Path, cwd: Path | None = None) -> Path:
    """``path`` without ``..`` and symlinks: relative to ``cwd`` if it lies inside it, else absolute."""
    base = (cwd or Path.cwd()).resolve()
    p = (base / path).resolve()
    try:
        return p.relative_to(base)
    except ValueError:
        return p


def parse_campaign(table: Any, scenario: Path, cwd: Path | None = None) -> CampaignSpec:
    """Validate a ``[campaign]`` table (as parsed from TOML) of the scenario file ``scenario``.

    Relative paths are relative to ``cwd`` (default: the working folder); the spec's paths are clean
    (``clean_path``) and it holds the mission file's text.
    """
    cwd = (cwd or Path.cwd()).resolve()
    scenario = clean_path(scenario, cwd)
    where = f"{scenario}: [campaign]"
    if not isinstance(table, Mapping):
        raise CampaignError(f"{scenario}: has no [campaign] table (a campaign needs at least: mission = \"FILE\")")
    unknown = set(table) - _CAMPAIGN_KEYS
    if unknown:
        raise CampaignError(f"{where}: unknown key(s) {', '.join(sorted(unknown))} "
                            f"(known: {', '.join(sorted(_CAMPAIGN_KEYS))})")
    mission = table.get("mission")
    if not isinstance(mission, str) or not mission:
        raise CampaignError(f"{where} mission: must be the path of a mission file (text), got {mission!r}")
    mission_path = _resolve(Path(mission), cwd / scenario.parent, cwd, f"{where} mission")
    try:
        mission_text = mission_path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise CampaignError(f"{where} mission: cannot read {clean_path(mission_path, cwd)}: {exc}") from None
    runs = table.get("runs", 10)
    if isinstance(runs, bool) or not isinstance(runs, int) or runs < 1:
        raise CampaignError(f"{where} runs: must be a whole number >= 1, got {runs!r}")
    seed = table.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise CampaignError(f"{where} seed: must be a whole number >= 0, got {seed!r}")
    speedup = table.get("speedup", 0.0)
    if not _number(speedup) or speedup < 0:
        raise CampaignError(f"{where} speedup: must be a number >= 0 (0 = as fast as possible), got {speedup!r}")
    criteria = _parse_criteria(table.get("criteria", {}), f"{where}.criteria")
    limits = dict(criteria)
    default_timeout = 2.0 * float(limits["max_duration_s"]) if "max_duration_s" in limits else 600.0
    timeout = table.get("timeout_s", default_timeout)
    if not _number(timeout) or timeout <= 0:
        raise CampaignError(f"{where} timeout_s: must be a number of simulated seconds > 0, got {timeout!r}")
    ranges = _parse_ranges(table.get("ranges", {}), f"{where}.ranges")
    return CampaignSpec(scenario, clean_path(mission_path, cwd), runs, seed, float(speedup), float(timeout), ranges,
                        criteria, mission_text=mission_text, cwd=cwd)


def _resolve(path: Path, base: Path, cwd: Path, what: str) -> Path:
    """The first of base/path, cwd/path that is a file (absolute), else CampaignError naming both."""
    if path.is_absolute():
        tried = [path]
    else:
        tried = [base / path, cwd / path]
    for p in tried:
        if p.is_file():
            return p
    shown = dict.fromkeys(str(clean_path(t, cwd)) for t in tried)  # the same clean path once
    raise CampaignError(f"{what}: file not found (looked for {' and '.join(shown)})")


def _parse_criteria(table: Any, where: str) -> tuple[tuple[str, float | bool], ...]:
    if not isinstance(table, Mapping):
        raise CampaignError(f"{where}: must be a table of criteria")
    out: list[tuple[str, float | bool]] = []
    for name, value in table.items():
        if name in _NUMBER_CRITERIA:
            if not _number(value) or value <= 0:
                raise CampaignError(f"{where} {name}: must be a number > 0, got {value!r}")
            out.append((name, float(value)))
        elif name in _BOOL_CRITERIA:
            if not isinstance(value, bool):
                raise CampaignError(f"{where} {name}: must be true or false, got {value!r}")
            out.append((name, value))
        else:
            known = sorted(_NUMBER_CRITERIA) + sorted(_BOOL_CRITERIA)
            raise CampaignError(f"{where}: unknown criterion {name!r} (known: {', '.join(known)})")
    return tuple(out)


def _parse_ranges(table: Any, where: str) -> tuple[ParamRange, ...]:
    if not isinstance(table, Mapping):
        raise CampaignError(f"{where}: must be a table NAME = [low, high]")
    out = []
    for name, value in table.items():
        if _number(value):
            low = high = float(value)
        elif (isinstance(value, list) and len(value) == 2 and all(_number(v) for v in value)):
            low, high = float(value[0]), float(value[1])
        else:
            raise CampaignError(f"{where} {name}: must be [low, high] (two numbers) or one number, got {value!r}")
        if low > high:
            raise CampaignError(f"{where} {name}: low {low:g} is above high {high:g}")
        try:
            pmin, pmax, integer = _param_limits(name)
        except CampaignError as exc:
            raise CampaignError(f"{where} {name}: {exc}") from None
        if low < pmin or high > pmax:
            raise CampaignError(f"{where} {name}: [{low:g}, {high:g}] is outside the parameter's range "
                                f"[{pmin:g}, {pmax:g}]")
        if integer and (low != math.floor(low) or high != math.floor(high)):
            raise CampaignError(f"{where} {name}: an integer parameter needs whole-number bounds")
        out.append(ParamRange(name, low, high, integer))
    return tuple(out)


def load_campaign(path: str | Path, cwd: Path | None = None) -> CampaignSpec:
    """Read and validate a scenario file with a [campaign] table (CampaignError on any problem)."""
    from sitl.scenario import Scenario, ScenarioError

    cwd = (cwd or Path.cwd()).resolve()
    p = clean_path(path, cwd)
    # Read once: the text the workers get is the text whose events the report lists.
    try:
        text = (cwd / p).read_text(encoding="utf-8")
    except OSError as exc:
        raise CampaignError(f"{p}: cannot read scenario file: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise CampaignError(f"{p}: not UTF-8 text: {exc}") from None
    try:
        scenario = Scenario.parse(text, str(p))
    except ScenarioError as exc:
        raise CampaignError(str(exc)) from None
    spec = parse_campaign(scenario.extra.get("campaign"), p, cwd)
    return replace(spec, events=scenario.events, scenario_text=text)


# --- sampling -------------------------------------------------------------------------------------------


def plan_runs(spec: CampaignSpec, out_dir: str | Path = DEFAULT_OUT, runs: int | None = None) -> list[RunSpec]:
    """The runs' seeds and parameter values: run i from child i of SeedSequence(spec.seed)."""
    n = spec.runs if runs is None else runs
    if n < 1:
        raise CampaignError(f"runs must be >= 1, got {n}")
    children = np.random.SeedSequence(spec.seed).spawn(n)
    mission_text = spec.mission_text or (spec.cwd / spec.mission).read_text(encoding="utf-8")
    scenario_text = spec.scenario_text or (spec.cwd / spec.scenario).read_text(encoding="utf-8")
    out = []
    for i, child in enumerate(children):
        sim_ss, param_ss = child.spawn(2)
        rng = np.random.default_rng(param_ss)
        params = []
        for r in sorted(spec.ranges, key=lambda r: r.name):
            if r.integer:
                value = float(rng.integers(int(r.low), int(r.high), endpoint=True))
            else:
                value = float(rng.uniform(r.low, r.high))
            params.append((r.name, value))
        out.append(RunSpec(
            index=i, seed=int(sim_ss.generate_state(1)[0] & 0x7FFFFFFF), params=tuple(params),
            mission=str(spec.mission), scenario=str(spec.scenario), speedup=spec.speedup, timeout_s=spec.timeout_s,
            out_dir=str(Path(out_dir) / "runs" / f"run_{i:03d}"), mission_text=mission_text,
            scenario_text=scenario_text,
        ))
    return out


# --- running ---------------------------------------------------------------------------------------------


class VehiclePool:
    """This worker process's resettable vehicle pairs: one per run in progress, reused for the next runs.

    A run takes an idle pair started with its speed-up (or starts one) and gives it back after a
    completed flight; ``fly_mission`` resets it to the run's seed and scenario (autopilot.reset,
    sitl.reset), which flies bit for bit as a new pair. A pair whose flight did not complete (it
    may still be flying) or failed is stopped: the next run starts a new one. Thread-safe (a Dask
    worker runs tasks in threads); the pairs are stopped at interpreter exit (VehicleProcesses).
    """

    def __init__(self) -> None:
        self._idle: list[Any] = []
        self._lock = threading.Lock()
        atexit.register(self.close)

    def acquire(self, speedup: float) -> tuple[Any, float]:
        """(a started, resettable pair flying at ``speedup``, wall seconds spent starting it: 0 if reused)."""
        from quadsim.launcher import VehicleProcesses

        with self._lock:
            reused = next((v for v in self._idle if v.speedup == speedup and v.check_alive() is None), None)
            if reused is not None:
                self._idle.remove(reused)
        if reused is not None:
            _join_ground_side(reused)
            return reused, 0.0
        v = VehicleProcesses(speedup=speedup, default_links=False, hold_at=DEFAULT_ARM_AT_S, resettable=True,
                             announce=None)
        v.start()
        _join_ground_side(v)
        return v, v.lifecycle_wall_s

    def release(self, vehicle: Any, reusable: bool) -> float:
        """Give a pair back (``reusable``) or stop it; the wall seconds a stop took."""
        if reusable and vehicle.check_alive() is None:
            with self._lock:
                self._idle.append(vehicle)
            return 0.0
        before = vehicle.lifecycle_wall_s
        vehicle.stop()
        return vehicle.lifecycle_wall_s - before

    def close(self) -> None:
        """Stop every idle pair."""
        with self._lock:
            idle, self._idle = self._idle, []
        for v in idle:
            v.stop()


def _join_ground_side(vehicle: Any) -> None:
    # The calling thread flies the run as its ground station (upload, waits, evaluation, plot): it goes
    # where the vehicle's reader goes (VehicleProcesses.ground_cores), which with every core busy is
    # its own pair's core, not another job's.
    cores = vehicle.ground_cores()
    if cores:
        pin_thread(cores)


_POOL = VehiclePool()


def run_one(run: RunSpec) -> RunResult:
    """Fly one run in a temporary folder of this process's machine and return everything it produced.

    Runs on the worker (a local process or a Dask worker, possibly on another machine): it opens no
    file of the client's, writes nothing outside its temporary folder, and never raises for a
    failed flight (the result says what happened). It flies on this process's pair from
    ``VehiclePool``, reset, unless the run asks for a fresh one.
    """
    with tempfile.TemporaryDirectory(prefix=f"quadsim-campaign-run{run.index:03d}-") as tmp:
        work = Path(tmp)
        # The names are kept (the mission loader goes by the suffix), each in its own folder so they cannot clash.
        mission = work / "mission" / (Path(run.mission).name or "mission.txt")
        scenario = work / "scenario" / (Path(run.scenario).name or "scenario.toml")
        for f in (mission, scenario):
            f.parent.mkdir()
        mission.write_text(run.mission_text, encoding="utf-8")
        scenario.write_text(run.scenario_text, encoding="utf-8")
        flight = work / "flight"
        summary: FlightSummary | None = None
        error = ""
        vehicle, vehicle_s = None, 0.0
        try:
            if not run.fresh_vehicle:
                vehicle, vehicle_s = _POOL.acquire(run.speedup)
            summary = fly_mission(mission, run.speedup, None, flight, scenario, run.seed, run.timeout_s,
                                  params=dict(run.params), log=None, vehicle=vehicle, telemetry="evaluated")
        except Exception as exc:  # a run that cannot be set up is a failed run, not a failed campaign
            error = f"{type(exc).__name__}: {exc}"
            # Messages name the worker's copies; the user knows the files by the client's names.
            error = error.replace(str(mission), run.mission).replace(str(scenario), run.scenario)
        finally:
            if vehicle is not None:
                vehicle_s += _POOL.release(vehicle, summary is not None and summary.completed)
        if summary is not None:
            vehicle_s += summary.vehicle_wall_s
        track = np.zeros((0, 4))
        csv_path = flight / "track.csv"
        if csv_path.is_file():
            data = np.loadtxt(csv_path, delimiter=",", skiprows=1, usecols=(0, 1, 2, 3), ndmin=2)
            step = max(1, math.ceil(len(data) / TRACK_POINTS))
            track = data[::step]
        if summary is not None:
            summary = replace(summary, mission=run.mission, out_dir=run.out_dir)
            (flight / "summary.json").write_text(json.dumps(summary.to_dict(), indent=2) + "\n")
        files = tuple((f.relative_to(flight).as_posix(), f.read_bytes())
                      for f in sorted(flight.rglob("*")) if f.is_file()) if flight.is_dir() else ()
    return RunResult(run, summary, error, track, files, vehicle_s)


def store_run(result: RunResult) -> RunResult:
    """Write a run's files into its folder on the client (``result.spec.out_dir``), replacing an older run's."""
    folder = Path(result.spec.out_dir)
    if folder.is_dir():
        shutil.rmtree(folder)  # files of an earlier campaign's run would look like this run's
    folder.mkdir(parents=True)
    for name, data in result.files:
        target = folder / name
        if folder.resolve() not in target.resolve().parents:
            raise ValueError(f"run {result.spec.index}: file {name!r} is outside the run's folder")
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(data)
    return result


def _worker_init() -> None:
    # A worker ended with SIGTERM must still stop its vehicle's processes (the with-blocks' exits run).
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))


def _gather(futures: Mapping[Any, RunSpec], completed: Iterable[Any], cancel: Callable[[], Any],
            progress: bool) -> list[RunResult]:
    """Collect the runs as they finish (any executor's futures), write each one's files; results in run order.

    The local pool and Dask both end here, so what the client writes cannot depend on where a run flew.
    """
    results: dict[int, RunResult] = {}
    bar = tqdm(total=len(futures), desc="campaign", unit="run", disable=not progress)
    try:
        for fut in completed:
            run = futures[fut]
            try:
                result = fut.result()
            except Exception as exc:  # the worker process itself died, or the task was lost
                result = RunResult(run, None, f"worker failed: {type(exc).__name__}: {exc}")
            results[run.index] = store_run(result)
            bar.update(1)
    except BaseException:
        cancel()
        raise
    finally:
        bar.close()
    return [results[r.index] for r in sorted(futures.values(), key=lambda r: r.index)]


def run_local(runs: Sequence[RunSpec], jobs: int, progress: bool = True) -> list[RunResult]:
    """Run in ``jobs`` local worker processes; results in run order."""
    if jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs}")
    with ProcessPoolExecutor(max_workers=jobs, mp_context=get_context("spawn"), initializer=_worker_init) as pool:
        futures = {pool.submit(run_one, r): r for r in runs}
        return _gather(futures, as_completed(futures), lambda: [f.cancel() for f in futures], progress)


def run_dask(runs: Sequence[RunSpec], address: str, progress: bool = True,
             say: Callable[[str], None] = lambda text: print(text, file=sys.stderr)) -> list[RunResult]:
    """Run on the Dask cluster whose scheduler is at ``address``; results in run order."""
    try:
        from distributed import Client
        from distributed import as_completed as dask_completed
    except ImportError:
        raise CampaignError("--scheduler needs Dask: pip install 'quadsim[dask]'") from None
    try:
        client = Client(address, timeout=30)
    except OSError as exc:
        raise CampaignError(f"--scheduler {address}: cannot reach the Dask scheduler: {exc}") from None
    with client:
        if not client.scheduler_info().get("workers"):
            say(f"no Dask worker is connected to {address} yet: the runs wait for one "
                f"(start one with: dask worker {address})")
        futures = {client.submit(run_one, r, pure=False): r for r in runs}
        return _gather(futures, dask_completed(futures), lambda: client.cancel(list(futures)), progress)


# --- judging and reporting -------------------------------------------------------------------------------


def evaluate(criteria: Iterable[tuple[str, float | bool]], summary: FlightSummary | None) -> dict[str, bool]:
    """Pass (True) / fail per criterion, "completed" first; a run without a summary fails all."""
    out = {"completed": summary is not None and summary.completed}
    for name, limit in criteria:
        if summary is None:
            out[name] = False
        elif name == "max_tracking_error_m":
            out[name] = summary.max_error_m <= float(limit)  # NaN (no samples) fails
        elif name == "rms_tracking_error_m":
            out[name] = summary.rms_error_m <= float(limit)
        elif name == "max_duration_s":
            out[name] = summary.completed and summary.flight_time_s <= float(limit)
        elif name == "all_waypoints_reached":
            out[name] = summary.all_waypoints_reached or not limit
        elif name == "waypoints_within_radius":
            out[name] = (bool(summary.waypoints) and all(w.within_radius for w in summary.waypoints)) or not limit
        else:
            raise ValueError(f"unknown criterion {name!r}")
    return out


def describe_event(event: Any) -> str:
    """What a scenario event does, in words and units."""
    from sitl.scenario import GustEvent, PushEvent, RampEvent, RotorFailEvent, SetEvent, TwistEvent

    if isinstance(event, SetEvent):
        text = "set " + ", ".join(f"{n} = {v:g}" for n, v in event.params)
    elif isinstance(event, RampEvent):
        text = "ramp " + ", ".join(f"{n} to {v:g}" for n, v in event.params) + f" over {event.duration:g} s"
    elif isinstance(event, GustEvent):
        text = (f"gust (1-cosine): peak {event.speed:g} m/s from {event.direction:g} deg, "
                f"lasting {event.duration:g} s")
    elif isinstance(event, RotorFailEvent):
        rotors = ", ".join(str(r) for r in event.rotors)
        what = "fails (no thrust)" if event.multiplier == 0 else f"thrust x{event.multiplier:g}"
        text = f"rotor{'s' if len(event.rotors) > 1 else ''} {rotors} {what}"
    elif isinstance(event, PushEvent):
        n, e, d = event.accel_ned
        text = f"push: {n:g}, {e:g}, {d:g} m/s^2 (north, east, down) for {event.duration:g} s"
    elif isinstance(event, TwistEvent):
        x, y, z = event.alpha_frd
        text = f"twist: {x:g}, {y:g}, {z:g} rad/s^2 (body forward, right, down) for {event.duration:g} s"
    else:
        text = type(event).__name__
    return f"{text} ({event.note})" if getattr(event, "note", "") else text


def param_text(value: float) -> str:
    """A parameter value as the vehicle stores it: the shortest text of its float32 (PARAM_SET sends float32).

    Setting this text gives the vehicle bit for bit the value the run had, in fewer digits than the
    float64 draw.
    """
    return np.format_float_positional(np.float32(value), unique=True, trim="-")


def _number_text(value: float) -> str:
    text = repr(float(value))
    return text[:-2] if text.endswith(".0") else text


def refly_argv(run: RunSpec) -> list[str]:
    """``quad-sim fly`` arguments that fly run ``run`` again on its own: its seed, scenario and drawn parameters.

    Paths are the client's (relative to the campaign's working folder); the flight goes to
    ``<run folder>/refly``.
    """
    argv = ["fly", run.mission, "--scenario", run.scenario, "--seed", str(run.seed),
            "--speedup", _number_text(run.speedup), "--timeout", _number_text(run.timeout_s)]
    for name, value in run.params:
        argv += ["--param", f"{name}={param_text(value)}"]
    return [*argv, "--out", str(Path(run.out_dir) / "refly")]


def refly_command(run: RunSpec) -> str:
    """``refly_argv`` as one shell command line."""
    return "quad-sim " + shlex.join(refly_argv(run))


def _fmt(v: float, digits: int = 2) -> str:
    return "–" if v is None or not math.isfinite(v) else f"{v:.{digits}f}"


def _worst(results: Sequence[RunResult], verdicts: Sequence[Mapping[str, bool]]) -> int | None:
    flown = [i for i, r in enumerate(results) if r.summary is not None and len(r.track)]
    if not flown:
        return None

    def key(i: int) -> tuple[int, float]:
        err = results[i].summary.max_error_m  # type: ignore[union-attr]
        return (sum(not ok for ok in verdicts[i].values()), err if math.isfinite(err) else math.inf)

    return max(flown, key=key)


def plot_errors(path: Path, results: Sequence[RunResult], limits: Mapping[str, float | bool]) -> Path:
    """Histogram of the runs' max and RMS tracking errors, with the criteria's limits."""
    fig = Figure(figsize=(8, 4.5), layout="constrained")
    ax = fig.subplots()
    maxes = [r.summary.max_error_m for r in results if r.summary is not None and math.isfinite(r.summary.max_error_m)]
    rmses = [r.summary.rms_error_m for r in results if r.summary is not None and math.isfinite(r.summary.rms_error_m)]
    values = maxes + rmses
    bins = np.linspace(0.0, max(values) * 1.05, 21) if values and max(values) > 0 else 10
    if maxes:
        ax.hist(maxes, bins=bins, alpha=0.6, color="tab:red", label="max per run")
    if rmses:
        ax.hist(rmses, bins=bins, alpha=0.6, color="tab:blue", label="RMS per run")
    for name, colour in (("max_tracking_error_m", "tab:red"), ("rms_tracking_error_m", "tab:blue")):
        if name in limits:
            ax.axvline(float(limits[name]), color=colour, ls="--", lw=1.2, label=f"limit {name}")
    ax.set_xlabel("tracking error (m)")
    ax.set_ylabel("runs")
    ax.set_title(f"tracking error over {len(results)} runs")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    return path


def write_report(out_dir: str | Path, spec: CampaignSpec, results: Sequence[RunResult]) -> bool:
    """report.md, report.json and the plots; returns True if every run met every criterion."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    verdicts = [evaluate(spec.criteria, r.summary) for r in results]
    passed = [all(v.values()) for v in verdicts]
    ok = all(passed)
    names = ["completed"] + [n for n, _ in spec.criteria]
    limits = dict(spec.criteria)
    pnames = sorted({name for r in results for name, _ in r.spec.params})
    plots = {"tracking_error": plot_errors(out / "tracking_error.png", results, limits).name}
    worst = _worst(results, verdicts)
    if worst is not None:
        w = results[worst]
        s = w.summary
        assert s is not None
        plots["worst_run_path"] = plot_path(
            out / "worst_run_path.png", np.array(s.planned_path).reshape(-1, 3), s.waypoints, w.track,
            f"worst run {w.spec.index} (seed {w.spec.seed}): max error {_fmt(s.max_error_m)} m").name

    md = [
        f"# Campaign report: {spec.scenario.name}",
        "",
        f"- scenario: `{spec.scenario}`",
        f"- mission: `{spec.mission}`",
        f"- working folder (paths are relative to it): `{spec.cwd}`",
        f"- runs: {len(results)}, base seed {spec.seed}, speed-up {spec.speedup:g}, time-out {spec.timeout_s:g} s",
        f"- result: **{'PASS' if ok else 'FAIL'}**: {sum(passed)} of {len(results)} runs met every criterion",
        "",
        "## Scenario events",
        "",
    ]
    if spec.events:
        md += ["Every run gets these; t is simulated seconds after arming.", "", "| t (s) | event |", "|---|---|"]
        md += [f"| {e.t:g} | {describe_event(e)} |" for e in spec.events]
    else:
        md.append("The scenario has no timed events.")
    md += [
        "",
        "## Criteria",
        "",
        "| criterion | limit | runs passing |",
        "|---|---|---|",
    ]
    descriptions = {**_NUMBER_CRITERIA, **_BOOL_CRITERIA, "completed": "mission complete (landed, disarmed)"}
    for n in names:
        limit = "yes" if n == "completed" else (str(limits[n]).lower() if isinstance(limits[n], bool) else f"{limits[n]:g}")
        md.append(f"| {n}: {descriptions[n]} | {limit} | {sum(v[n] for v in verdicts)} / {len(results)} |")
    md += ["", "## Runs", ""]
    header = ["run", "seed", *pnames, "duration (s)", "max err (m)", "RMS err (m)", *names, "result"]
    md.append("| " + " | ".join(header) + " |")
    md.append("|" + "---|" * len(header))
    for r, v, p in zip(results, verdicts, passed):
        values = dict(r.spec.params)
        s = r.summary
        cells = [str(r.spec.index), str(r.spec.seed), *[f"{values[n]:.3g}" if n in values else "" for n in pnames],
                 _fmt(s.flight_time_s, 1) if s else "–", _fmt(s.max_error_m) if s else "–",
                 _fmt(s.rms_error_m) if s else "–", *["pass" if v[n] else "**fail**" for n in names],
                 "PASS" if p else "**FAIL**"]
        md.append("| " + " | ".join(cells) + " |")
    problems = [(r.spec.index, r.error or (r.summary.reason if r.summary else "")) for r in results
                if r.error or (r.summary is not None and not r.summary.completed)]
    if problems:
        md += ["", "## Runs that did not complete", ""]
        md += [f"- run {i}: {text.splitlines()[0] if text else 'not completed'}" for i, text in problems]
    md += ["", "## Re-fly a single run", "",
           f"From `{spec.cwd}`: the run's seed, scenario and drawn parameters (as the vehicle stores them, "
           "float32), into the run's folder `refly/`.", ""]
    for r, p in zip(results, passed):
        tags = [t for t, on in (("worst", worst is not None and r.spec.index == results[worst].spec.index),
                                ("FAIL", not p)) if on]
        md += [f"- run {r.spec.index}" + (f" ({', '.join(tags)})" if tags else "") + ":", "",
               "  ```", f"  {refly_command(r.spec)}", "  ```", ""]
    md += ["## Plots", "", f"![tracking error]({plots['tracking_error']})"]
    if "worst_run_path" in plots:
        md.append(f"![worst run]({plots['worst_run_path']})")
    else:
        md += ["", "No run flew, so there is no path plot."]
    md.append("")
    (out / "report.md").write_text("\n".join(md))

    report = {
        "scenario": str(spec.scenario),
        "mission": str(spec.mission),
        "cwd": str(spec.cwd),
        "events": [{"t_s": e.t, "event": describe_event(e)} for e in spec.events],
        "base_seed": spec.seed,
        "speedup": spec.speedup,
        "timeout_s": spec.timeout_s,
        "ranges": [{"name": r.name, "low": r.low, "high": r.high, "integer": r.integer} for r in spec.ranges],
        "criteria": dict(spec.criteria),
        "passed": ok,
        "runs_passed": sum(passed),
        "worst_run": None if worst is None else results[worst].spec.index,
        "runs": [
            {
                "index": r.spec.index, "seed": r.spec.seed, "params": dict(r.spec.params), "out_dir": r.spec.out_dir,
                "passed": p, "criteria": v, "error": r.error, "refly": refly_command(r.spec),
                "summary": r.summary.to_dict() if r.summary is not None else None,
            }
            for r, v, p in zip(results, verdicts, passed)
        ],
        "plots": plots,
    }
    (out / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    return ok


def run_campaign(spec: CampaignSpec, out_dir: str | Path = DEFAULT_OUT, runs: int | None = None, jobs: int = 1,
                 scheduler: str | None = None, progress: bool = True,
                 fresh_vehicles: bool = False) -> tuple[bool, list[RunResult]]:
    """Plan, run (locally or on Dask) and report; returns (all passed, results).

    ``fresh_vehicles``: every run starts and stops its own processes instead of resetting its
    worker's pair (the same results, for comparison).
    """
    planned = plan_runs(spec, out_dir, runs)
    if fresh_vehicles:
        planned = [replace(r, fresh_vehicle=True) for r in planned]
    if scheduler:
        results = run_dask(planned, scheduler, progress)
    else:
        results = run_local(planned, jobs, progress)
    return write_report(out_dir, spec, results), results


def main(args: Any, say: Callable[[str], None] = print) -> int:
    """``quad-sim campaign`` with parsed arguments: 0 all passed, 1 a criterion failed, 2 a bad campaign."""
    try:
        spec = load_campaign(args.scenario)
        if args.seed is not None:
            spec = _replace(spec, seed=args.seed)
        if args.speedup is not None:
            spec = _replace(spec, speedup=args.speedup)
        if args.jobs < 1:
            raise CampaignError(f"--jobs must be >= 1, got {args.jobs}")
        if args.scheduler and not args.scheduler.startswith(("tcp://", "tls://", "inproc://", "ws://", "wss://")):
            raise CampaignError(f"--scheduler wants a Dask address like tcp://HOST:PORT, got {args.scheduler!r}")
        ok, results = run_campaign(spec, args.out, args.runs, args.jobs, args.scheduler, not args.no_progress)
    except CampaignError as exc:
        print(f"quad-sim campaign: error: {exc}", file=sys.stderr)
        return 2
    verdicts = [evaluate(spec.criteria, r.summary) for r in results]
    failed = [r for r, v in zip(results, verdicts) if not all(v.values())]
    say(f"{len(results) - len(failed)} of {len(results)} runs passed every criterion; "
        f"report: {clean_path(Path(args.out) / 'report.md')}")
    worst = _worst(results, verdicts)
    if worst is not None and results[worst] not in failed:
        say(f"re-fly the worst run ({results[worst].spec.index}): {refly_command(results[worst].spec)}")
    for r in failed[:_FAILED_SHOWN]:
        say(f"re-fly failed run {r.spec.index}: {refly_command(r.spec)}")
    if len(failed) > _FAILED_SHOWN:
        say(f"... and {len(failed) - _FAILED_SHOWN} more failed runs: their commands are in the report")
    return 0 if ok else 1


def _replace(spec: CampaignSpec, **changes: Any) -> CampaignSpec:
    if "seed" in changes and (changes["seed"] < 0):
        raise CampaignError(f"--seed must be >= 0, got {changes['seed']}")
    if "speedup" in changes and not changes["speedup"] >= 0:
        raise CampaignError(f"--speedup must be >= 0, got {changes['speedup']}")
    return replace(spec, **changes)
