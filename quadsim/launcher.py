"""Start and stop one simulated vehicle: the simulator and the autopilot process, like sim_vehicle.py.

``VehicleProcesses`` runs ``python -m sitl`` and ``python -m autopilot`` for one instance N
(vehicle N+1, simulator port 4560+N, API port 14540+N, docs/conventions.md), with their output in log
files, and opens a private ground-station link to the autopilot (a ``GroundStation`` on a free UDP
port, given to the autopilot as ``--out udpout:127.0.0.1:PORT``). It waits until the vehicle
heartbeats there. ``stop()`` ends both processes (SIGTERM, then SIGKILL after a timeout); it runs
on leaving the ``with`` block, on exceptions, on Ctrl-C and at interpreter exit, so no process it
started outlives it. The children stay in the caller's process group, so a signal to the whole
group (a terminal's Ctrl-C, a CI job being cancelled) reaches them too.

Instances are reserved with a lock file per instance in the temp folder, so parallel runs
(campaign workers, tests side by side) never pick the same one.
"""

from __future__ import annotations

import atexit
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from collections import deque
from pathlib import Path
from typing import IO, Callable, Sequence

from quadcore.wire.ports import API_BASE_PORT, GCS_PORT
from quadsim import warmup
from quadsim.gcs import GcsError, GroundStation
from quadcore.frames import DEFAULT_HOME, GeoOrigin, parse_home
from quadcore.wire.ports import SITL_BASE_PORT

try:
    import fcntl
except ImportError:  # pragma: no cover - Windows: no cross-process reservation
    fcntl = None  # type: ignore[assignment]

_MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN = 246
"""common.xml: what ground stations send to reboot a vehicle."""

_PAUSE_HOLD_S = 0.001
"""SIM_HOLD_T of a paused pair: a time already passed, so the simulation holds at once."""

MAX_INSTANCE = 254
"""System id N + 1 must fit MAVLink's 1..255."""


def _to_stderr(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


class VehicleStartError(RuntimeError):
    """The vehicle's processes could not be started or did not come up; the message has their log tails."""


def instance_ports(instance: int) -> tuple[int, int]:
    """(simulator port, API port) of an instance."""
    return SITL_BASE_PORT + instance, API_BASE_PORT + instance


def _check_instance(instance: int) -> None:
    if isinstance(instance, bool) or not isinstance(instance, int) or not 0 <= instance <= MAX_INSTANCE:
        raise ValueError(f"instance must be an integer in 0..{MAX_INSTANCE}, got {instance!r}")


def _udp_port_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def instance_is_free(instance: int) -> bool:
    """True if nobody has bound the instance's simulator or API port on 127.0.0.1 (UDP).

    Instance 10's API port is the ground-station port 14550, which QGroundControl or MAVProxy
    legitimately listen on, so only its simulator port is checked (the autopilot sends to 14550
    once: quad-autopilot drops the duplicate link).
    """
    sitl, api = instance_ports(instance)
    return _udp_port_free(sitl) and (api == GCS_PORT or _udp_port_free(api))


def _candidates(start: int) -> list[int]:
    # Picked automatically, instance 10 (API port = 14550) is skipped: its API link would be the GCS link.
    ids = [i for i in range(MAX_INSTANCE + 1) if API_BASE_PORT + i != GCS_PORT]
    k = next((j for j, i in enumerate(ids) if i >= start), 0)
    return ids[k:] + ids[:k]


def free_instance(start: int | None = None) -> int:
    """An instance whose simulator and API ports are free, scanning upward from ``start``.

    The default start (20 + pid mod 200) spreads parallel processes over different instances and
    keeps clear of the low numbers people use by hand. RuntimeError if none is free.
    """
    first = 20 + os.getpid() % 200 if start is None else start
    for i in _candidates(first):
        if instance_is_free(i):
            return i
    raise RuntimeError("no free simulator instance: UDP ports 4560-4814 / 14540-14794 are all in use")


def lock_path(instance: int) -> Path:
    """The lock file that reserves ``instance`` while a quad-sim process uses it."""
    return Path(tempfile.gettempdir()) / f"quadsim-instance-{instance}.lock"


class _InstanceLock:
    """An exclusive, non-blocking lock on ``quadsim-instance-N.lock`` in the temp folder.

    The file exists only while the instance is reserved: ``release`` deletes it (still holding the
    lock, so nobody can take the lock in between). A process that opened the file just before it was
    deleted would lock a file nobody else can see, so ``acquire`` checks after locking that the path
    still names the file it locked, and otherwise tries again on the new one. A killed process
    leaves its file behind, unlocked: the next user of that instance locks it and deletes it.
    """

    def __init__(self, instance: int) -> None:
        self.instance = instance
        self.path = lock_path(instance)
        self._file: IO[bytes] | None = None

    def acquire(self) -> bool:
        if fcntl is None:
            return True
        for _ in range(10):
            f = open(self.path, "ab")
            try:
                fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                f.close()
                return False
            try:
                same = os.stat(self.path).st_ino == os.fstat(f.fileno()).st_ino
            except FileNotFoundError:
                same = False
            if same:
                self._file = f
                return True
            f.close()  # the holder released and deleted it meanwhile: lock the current file
        return False

    def choose_core(self, cores: Sequence[int]) -> int:
        """The core of ``cores`` the fewest other reserved instances run on (ties: by instance number); recorded in the lock file.

        Pairs of parallel processes (campaign jobs, tests side by side) then spread over the cores
        instead of sharing one by the chance of their instance numbers. The choice is made under one
        lock for all quad-sim processes, so two starting together see each other's.
        """
        first = cores[self.instance % len(cores)]
        if fcntl is None or self._file is None:
            return first
        with open(Path(tempfile.gettempdir()) / "quadsim-cores.lock", "ab") as guard:
            fcntl.flock(guard.fileno(), fcntl.LOCK_EX)
            loads = self.core_loads(cores)
            order = cores[cores.index(first):] + cores[:cores.index(first)]
            chosen = min(order, key=lambda c: loads[c])
            self._file.truncate(0)
            self._file.write(str(chosen).encode())
            self._file.flush()
        return chosen

    def core_loads(self, cores: Sequence[int]) -> dict[int, int]:
        """How many other reserved instances run on each of ``cores`` (the core in their lock files)."""
        loads = {c: 0 for c in cores}
        if fcntl is None:
            return loads
        for path in Path(tempfile.gettempdir()).glob("quadsim-instance-*.lock"):
            if path == self.path:
                continue
            core = _held_core(path)
            if core in loads:
                loads[core] += 1
        return loads

    def release(self) -> None:
        if self._file is not None:
            try:
                os.unlink(self.path)  # before closing: while we hold the lock, nobody else uses the file
            except OSError:
                pass
            self._file.close()  # closing drops the flock
            self._file = None


def _held_core(path: Path) -> int | None:
    """The core recorded in another process's instance lock file, None if nobody holds it (or none is recorded)."""
    try:
        with open(path, "rb") as f:
            try:
                fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:  # held: its owner runs a vehicle
                text = f.read().decode(errors="replace").strip()
                return int(text) if text.isdigit() else None
            return None  # left behind by a killed process (closing drops the lock just taken)
    except OSError:
        return None


ALLOWED_CORES: tuple[int, ...] = tuple(sorted(os.sched_getaffinity(0))) if hasattr(os, "sched_getaffinity") else ()
"""The CPU cores this process may use, as it started (a campaign worker later pins its own thread)."""

_HELD: dict[int, _InstanceLock] = {}
"""Instances ``reserve_instance`` holds for this process."""


def reserve_instance(instance: int) -> bool:
    """Reserve ``instance`` until this process exits, as the launcher reserves the instances it starts.

    For tests and tools that start a simulator or an autopilot by hand on an instance they chose by
    probing its ports: a launcher in another process then passes over it, instead of probing the same
    free ports a moment before that process binds them. True if reserved (or already held here).
    """
    _check_instance(instance)
    if instance in _HELD:
        return True
    lock = _InstanceLock(instance)
    if not lock.acquire():
        return False
    if not _HELD:
        atexit.register(_release_held)
    _HELD[instance] = lock
    return True


def _release_held() -> None:
    for lock in _HELD.values():
        lock.release()  # deletes the lock file (an unreleased one would only be taken over later)
    _HELD.clear()


def _reserve(instance: int | None) -> _InstanceLock:
    if instance is not None:
        _check_instance(instance)
        lock = _InstanceLock(instance)
        if not lock.acquire():
            raise VehicleStartError(f"instance {instance} is in use by another quad-sim process")
        if not instance_is_free(instance):
            lock.release()
            sitl, api = instance_ports(instance)
            raise VehicleStartError(f"instance {instance}: UDP port {sitl} or {api} on 127.0.0.1 is already in use")
        return lock
    start = None
    for _ in range(MAX_INSTANCE + 1):
        candidate = free_instance(start)
        lock = _InstanceLock(candidate)
        if lock.acquire():
            if instance_is_free(candidate):
                return lock
            lock.release()
        start = candidate + 1
    raise VehicleStartError("no free simulator instance (all reserved by other quad-sim processes)")


def group_homes(home: str | None, count: int, spacing_m: float) -> list[str]:
    """The ``--home`` of each of ``count`` vehicles started together: vehicle k is k * spacing_m north.

    PX4's multi-vehicle SITL script (gazebo-classic sitl_multiple_run.sh) spawns instance N at
    y = 3 N m, ArduPilot's sim_vehicle.py --count puts its instances on a line with
    --auto-offset-line; here the line is northward from ``home`` (default DEFAULT_HOME) at the same
    altitude and heading, so the vehicles never start inside each other.
    """
    if count < 1:
        raise ValueError(f"count must be >= 1, got {count}")
    if not (spacing_m >= 0.0 and spacing_m < 1e5):
        raise ValueError(f"spacing must be 0..100000 m, got {spacing_m!r}")
    origin, heading = (DEFAULT_HOME, 0.0) if home is None else parse_home(home)
    homes = []
    for k in range(count):
        lat, lon, _ = origin.to_geodetic((k * spacing_m, 0.0, 0.0))
        homes.append(f"{lat:.8f},{lon:.8f},{origin.alt:g},{heading:g}")
    return homes


def _tail(path: Path, lines: int = 15) -> str:
    try:
        with open(path, "r", encoding="utf-8", errors="replace") as f:
            return "".join(deque(f, maxlen=lines)).rstrip()
    except OSError:
        return "(no log)"


class VehicleProcesses:
    """The simulator and autopilot processes of one vehicle, with a ground-station link to it.

    ``instance``: None picks a free one. ``speedup``: simulated seconds per wall second (0 = as
    fast as possible). ``home``: ``"LAT,LON,ALT[,HDG]"`` (default: the home of docs/conventions.md).
    ``seed``: the simulator's random seed. ``scenario``: a scenario TOML file for the simulator.
    ``state_dir``: the autopilot's persistent state folder; None uses a fresh temporary folder
    (removed at stop), so every start has default parameters and no mission. ``out``: extra
    autopilot links (pymavlink connection strings). ``default_links``: keep the autopilot's links
    to 14550 and 14540+N. ``log``: folder for ``sitl.log`` and ``autopilot.log`` (each process's
    stdout and stderr); None uses a temporary folder, removed at a clean stop.
    ``sim_log``: the simulator's ground-truth log (``--log``). ``tlog``: the ground station's
    telemetry log. ``on_statustext``: called with the vehicle's STATUSTEXTs. ``pin_cpu``: run both
    processes on one CPU core (chosen by instance), which makes the lockstep hand-off much cheaper.
    ``autopilot``: "px4" or "generic" (quad-autopilot --autopilot). ``wipe``: start from default
    parameters and no mission (quad-autopilot --wipe; sim_vehicle.py -w), clearing ``state_dir``.
    ``announce``: where a notice goes when the start will compile the kernels (default stderr;
    None: silent). ``resettable``: the pair can be ``reset`` between flights (the autopilot runs
    with ``--wipe``, so every start and reset begins from defaults, and the simulator reads its
    scenario from a file of the pair's own, which a reset rewrites).
    """

    def __init__(
        self,
        instance: int | None = None,
        speedup: float = 1.0,
        home: str | None = None,
        seed: int = 0,
        scenario: str | Path | None = None,
        state_dir: str | Path | None = None,
        out: Sequence[str] = (),
        default_links: bool = True,
        log: str | Path | None = None,
        *,
        sim_log: str | Path | None = None,
        tlog: str | Path | None = None,
        autopilot: str = "px4",
        ready_timeout: float = 120.0,
        stop_timeout: float = 5.0,
        on_statustext: Callable[[float, int, str], None] | None = None,
        pin_cpu: bool = True,
        wipe: bool = False,
        announce: Callable[[str], None] | None = _to_stderr,
        hold_at: float = 0.0,
        resettable: bool = False,
    ) -> None:
        if not speedup >= 0:
            raise ValueError(f"speedup must be >= 0, got {speedup!r}")
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        self.home: GeoOrigin = DEFAULT_HOME
        if home is not None:
            self.home, _ = parse_home(home)  # ValueError with the reason
        if scenario is not None and not Path(scenario).is_file():
            raise ValueError(f"{scenario}: scenario file not found")
        if autopilot not in ("px4", "generic"):
            raise ValueError(f"autopilot must be 'px4' or 'generic', got {autopilot!r}")
        if instance is not None:
            _check_instance(instance)
        self._requested_instance = instance
        self.speedup = float(speedup)
        self._home_arg = home
        self.seed = seed
        self.hold_at = float(hold_at)
        """Simulated second at which the simulator holds until released (quad-sitl --hold-at; 0 = never)."""
        self.scenario = Path(scenario) if scenario is not None else None
        self._state_arg = Path(state_dir) if state_dir is not None else None
        self.out = list(out)
        self.default_links = default_links
        self._log_arg = Path(log) if log is not None else None
        self.sim_log = Path(sim_log) if sim_log is not None else None
        self._tlog = tlog
        self.autopilot = autopilot
        self.ready_timeout = ready_timeout
        self.stop_timeout = stop_timeout
        self._on_statustext = on_statustext
        self.pin_cpu = pin_cpu
        self.wipe = wipe
        self._announce = announce
        self.resettable = resettable
        self._scenario_copy: Path | None = None
        """A resettable pair's scenario file (what the simulator re-reads at a reboot)."""
        self._log_marks: dict[str, int] = {}
        """Size of each process's log at the last reset: where the current run's lines begin."""
        self.resets = 0
        """Resets since the start."""
        self.lifecycle_wall_s = 0.0
        """Wall seconds spent in ``start``, ``reset``, ``pause`` and ``stop`` so far (not flying)."""
        self._core: int | None = None
        """The CPU core both processes run on (``pin_cpu``)."""
        self._lock: _InstanceLock | None = None
        self._procs: dict[str, subprocess.Popen] = {}
        self._temp_dirs: list[Path] = []
        self._failed = False
        self.instance: int = -1
        self.gcs: GroundStation | None = None
        self.log_dir: Path | None = None
        self.state_dir: Path | None = None

    # -- life cycle ------------------------------------------------------------------------------

    def __enter__(self) -> "VehicleProcesses":
        """Start (unless ``start()`` was called already); the block's end stops everything."""
        return self if self._lock is not None else self.start()

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        if exc_type is not None and not issubclass(exc_type, (KeyboardInterrupt, SystemExit)):  # type: ignore[arg-type]
            self._failed = True
        self.stop()

    @property
    def sysid(self) -> int:
        """The vehicle's MAVLink system id."""
        return self.instance + 1

    def log_path(self, name: str) -> Path:
        """The log file of process ``name`` ("sitl" or "autopilot")."""
        assert self.log_dir is not None, "not started"
        return self.log_dir / f"{name}.log"

    def start(self) -> "VehicleProcesses":
        """Start both processes and wait until the vehicle heartbeats on the ground-station link."""
        if self._lock is not None:
            raise RuntimeError("VehicleProcesses already started")
        atexit.register(self.stop)
        t0 = time.monotonic()
        try:
            self._lock = _reserve(self._requested_instance)
            self.instance = self._lock.instance
            self.log_dir = self._log_arg or self._temp_dir("log")
            self.log_dir.mkdir(parents=True, exist_ok=True)
            self.state_dir = self._state_arg or self._temp_dir("state")
            if self.resettable:
                self._scenario_copy = self._temp_dir("boot") / "scenario.toml"
                self._write_scenario(self.scenario)
            self.gcs = self._ground_station()
            cold = not warmup.cache_is_warm()
            if cold and self._announce is not None:
                self._announce(warmup.cold_start_notice())
            self._spawn("sitl", self._sitl_args())
            self._spawn("autopilot", self._autopilot_args(self.gcs.port))
            self._come_up(cold)
        except BaseException as exc:
            self._failed = True
            self.stop()
            if isinstance(exc, (OSError, TimeoutError, GcsError)):
                raise VehicleStartError(f"vehicle {self.sysid} did not start: {exc}{self._log_report()}") from exc
            raise
        self.lifecycle_wall_s += time.monotonic() - t0
        return self

    def _ground_station(self, port: int = 0) -> GroundStation:
        """The ground station on ``port`` (0: a free one), with the flight's tlog and STATUSTEXT callback."""
        speed = self.speedup
        return GroundStation(
            address=f"udpin:127.0.0.1:{port}",
            target_system=self.sysid,
            tlog=self._tlog,
            health_check=self.check_alive,
            min_speedup=1.0 if speed == 0 else min(1.0, 0.5 * speed),
            on_statustext=self._on_statustext,
            cores=self.ground_cores(),
        )

    def _come_up(self, cold: bool = False) -> None:
        """Wait for the vehicle's heartbeat and give the simulator its speed-up: the end of a start and of a reset."""
        assert self.gcs is not None
        self.gcs.wait_heartbeat(self.ready_timeout)
        if cold:
            # Both processes have compiled their start-up kernels; the flight's few remaining
            # ones compile in a few seconds at the first take-off.
            warmup.mark_warm()
        # The autopilot owns the SIM_* parameters and sends them all to the simulator when the
        # link comes up, SIM_SPEEDUP included, which would replace the simulator's --speedup.
        # Retried for as long as a start may take: the autopilot compiles the estimator's kernels
        # on its first state after an install or an update, and answers nothing meanwhile.
        self.gcs.set_param("SIM_SPEEDUP", self.speedup, timeout_wall=2.0,
                           retries=max(3, int(self.ready_timeout / 2.0)))

    def _write_scenario(self, scenario: Path | None) -> None:
        # No scenario is an empty one: no events, no seed (the simulator gets --seed / the reboot's seed).
        assert self._scenario_copy is not None
        text = scenario.read_text(encoding="utf-8") if scenario is not None else ""
        self._scenario_copy.write_text(text, encoding="utf-8")

    # -- reset between flights ---------------------------------------------------------------------------

    def reset(self, seed: int, scenario: str | Path | None = None, *, tlog: str | Path | None = None,
              on_statustext: Callable[[float, int, str], None] | None = None) -> "VehicleProcesses":
        """Make this pair a fresh one with ``seed`` and ``scenario``, without starting a process.

        The ground station sends MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN (param1 = 1: the autopilot;
        param3 = 1, param4 = the simulator's component: the simulator too, with the seed's 16-bit
        halves in param5 / param6; autopilot.reset, sitl.reset). The simulator starts a new run at
        t = 0 with the new seed, the scenario (written to the file it re-reads) and default SIM_*
        parameters; the autopilot starts over from its command line, its state folder wiped. A new
        ground station (a new ``tlog``, ``on_statustext``) listens on the same port, and the reset
        ends as a start does (heartbeat, SIM_SPEEDUP). A ``pause``d pair (after its flight) can be reset. The same seed and scenario then fly bit
        for bit as on a freshly started pair. VehicleStartError if the pair does not come back.
        """
        from sitl.reset import seed_params
        from quadcore.wire.ports import SITL_COMPONENT_ID

        if not self.resettable:
            raise RuntimeError("this pair was not started with resettable=True")
        if self._lock is None or self.gcs is None:
            raise RuntimeError("VehicleProcesses not started")
        p5, p6 = seed_params(seed)  # ValueError for a seed a reboot cannot carry
        if scenario is not None and not Path(scenario).is_file():
            raise ValueError(f"{scenario}: scenario file not found")
        dead = self.check_alive()
        if dead is not None:
            raise VehicleStartError(dead)
        t0 = time.monotonic()
        try:
            self._write_scenario(Path(scenario) if scenario is not None else None)
            self._log_marks = {name: self.log_path(name).stat().st_size for name in self._procs}
            self.gcs.command_long(_MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1, 0, 1, SITL_COMPONENT_ID, p5, p6, 0,
                                  timeout_wall=2.0, retries=3)
            port = self.gcs.port
            self.gcs.close()
            self.gcs = None
            self.seed = seed
            self.scenario = Path(scenario) if scenario is not None else None
            self._tlog, self._on_statustext = tlog, on_statustext
            self.gcs = self._ground_station(port)  # the rebooted autopilot sends to the port of its command line
            self._come_up()
        except (OSError, TimeoutError, GcsError) as exc:
            self._failed = True
            raise VehicleStartError(f"vehicle {self.sysid} did not come back from a reset: {exc}"
                                    f"{self._log_report()}") from exc
        self.resets += 1
        self.lifecycle_wall_s += time.monotonic() - t0
        return self

    def pause(self) -> None:
        """End a flight on a resettable pair: the simulation holds still and the flight's telemetry log is closed.

        The flight's telemetry log is then complete, as at ``stop``; the held pair costs no CPU while
        the flight is analysed. The next ``reset`` starts from here.
        """
        if self.gcs is None:
            return
        t0 = time.monotonic()
        try:
            # Any hold time already passed holds at once (SIM_HOLD_T is a reboot's to reset).
            self.gcs.set_param("SIM_HOLD_T", _PAUSE_HOLD_S, timeout_wall=1.0, retries=2)
        except GcsError:  # a pair that does not answer is the reset's to report
            pass
        self.gcs.end_tlog()
        self.lifecycle_wall_s += time.monotonic() - t0

    def copy_run_logs(self, folder: str | Path) -> None:
        """Write each process's log lines since the last reset (all of them before one) to ``folder``/NAME.log."""
        out = Path(folder)
        out.mkdir(parents=True, exist_ok=True)
        for name in self._procs:
            with open(self.log_path(name), "rb") as f:
                f.seek(self._log_marks.get(name, 0))
                (out / f"{name}.log").write_bytes(f.read())

    def _temp_dir(self, kind: str) -> Path:
        d = Path(tempfile.mkdtemp(prefix=f"quadsim-{self.instance}-{kind}-"))
        self._temp_dirs.append(d)
        return d

    def _sitl_args(self) -> list[str]:
        args = ["--instance", str(self.instance), "--speedup", f"{self.speedup:g}", "--seed", str(self.seed)]
        if self._home_arg is not None:
            args += ["--home", self._home_arg]
        if self._scenario_copy is not None:
            args += ["--scenario", str(self._scenario_copy)]
        elif self.scenario is not None:
            args += ["--scenario", str(self.scenario)]
        if self.sim_log is not None:
            args += ["--log", str(self.sim_log)]
        if self.hold_at > 0.0:
            args += ["--hold-at", f"{self.hold_at:g}"]
        return args

    def _autopilot_args(self, gcs_port: int) -> list[str]:
        args = ["--instance", str(self.instance), "--state-dir", str(self.state_dir)]
        if not self.default_links:
            args.append("--no-default-links")
        for conn in [*self.out, f"udpout:127.0.0.1:{gcs_port}"]:
            args += ["--out", conn]
        if self.autopilot != "px4":
            args += ["--autopilot", self.autopilot]
        if self.wipe or self.resettable:
            args.append("--wipe")
        return args

    def _spawn(self, name: str, args: list[str]) -> None:
        cmd = [sys.executable, "-m", name, *args]
        with open(self.log_path(name), "wb") as logf:
            logf.write(f"$ {' '.join(cmd)}\n".encode())
            logf.flush()
            self._procs[name] = proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=logf, stderr=subprocess.STDOUT)
        core = self._pair_core()
        if core is not None:
            try:
                os.sched_setaffinity(proc.pid, {core})
            except OSError:  # the process already ended; check_alive reports it
                pass

    def _pair_core(self) -> int | None:
        """The core both processes run on (chosen once, ``pin_cpu``), or None when they are not pinned.

        Lockstep is strictly sequential, so the pair loses nothing on one core and gains a lot: a
        hand-off to a process on another (idle) vCPU costs ~40 us of wake-up here, ~3 us on the same one.
        """
        if not (self.pin_cpu and hasattr(os, "sched_setaffinity")):
            return None
        if self._core is None:
            assert self._lock is not None
            self._core = self._lock.choose_core(ALLOWED_CORES)
        return self._core

    def ground_cores(self) -> set[int] | None:
        """The CPU cores for this vehicle's ground-station side: its reader thread, a campaign worker's thread.

        Off the pair's core while some other core runs no vehicle: there the ground station never takes
        the core from the lockstep pair. When every core has a pair (campaign jobs side by side), the
        pair's own core: a job's ground station then works while its own pair waits (between runs,
        after a flight) instead of taking another job's core and leaving its own idle. None when the
        pair is not pinned.
        """
        core = self._pair_core()
        if core is None or self._lock is None:
            return None
        loads = self._lock.core_loads(ALLOWED_CORES)
        free = {c for c in ALLOWED_CORES if c != core and loads[c] == 0}
        return free or {core}

    def check_alive(self) -> str | None:
        """None while both processes run; else which one ended, with its exit code and log tail."""
        for name, proc in self._procs.items():
            rc = proc.poll()
            if rc is not None:
                self._failed = True
                return f"the {name} process of vehicle {self.sysid} exited with code {rc}{self._log_report(name)}"
        return None

    def _log_report(self, only: str | None = None) -> str:
        if self.log_dir is None:
            return ""
        names = [only] if only else list(self._procs)
        return "".join(f"\n--- last lines of {self.log_path(n)} ---\n{_tail(self.log_path(n))}" for n in names)

    def stop(self) -> None:
        """Stop both processes (autopilot first), close the link and release the instance; idempotent."""
        atexit.unregister(self.stop)
        t0 = time.monotonic()
        for name in ("autopilot", "sitl"):
            proc = self._procs.get(name)
            if proc is not None:
                rc = stop_process(proc, self.stop_timeout)
                if rc not in (0, 130, 143, -2, -15):  # a clean exit, or ended by SIGINT / SIGTERM
                    self._failed = True
        self._procs.clear()
        if self.gcs is not None:
            self.gcs.close()
        if self._lock is not None:
            self._lock.release()
            self._lock = None
        for d in self._temp_dirs:
            if self._failed and d == self.log_dir:
                print(f"quad-sim: vehicle logs kept in {d}", file=sys.stderr)
                continue
            shutil.rmtree(d, ignore_errors=True)
        self._temp_dirs.clear()
        self.lifecycle_wall_s += time.monotonic() - t0

    # -- what users connect to -------------------------------------------------------------------------

    def connection_help(self) -> str:
        """How to connect ground stations and scripts to this vehicle (text for the console)."""
        sitl_port, api_port = instance_ports(self.instance)
        lines = [f"vehicle {self.sysid} (instance {self.instance}) is up; simulator on UDP 127.0.0.1:{sitl_port}"]
        if self.default_links:
            lines += [
                f"  QGroundControl : listens on UDP {GCS_PORT} by default: just start it",
                f"  MAVProxy       : mavproxy.py --master=udpin:127.0.0.1:{GCS_PORT}",
                f"  MAVSDK         : await System().connect(system_address=\"udpin://0.0.0.0:{api_port}\")",
                f"  pymavlink      : mavutil.mavlink_connection(\"udpin:127.0.0.1:{api_port}\")",
            ]
        for conn in self.out:
            lines.append(f"  extra link     : {conn}")
        assert self.log_dir is not None
        lines.append(f"  logs           : {self.log_dir}")
        return "\n".join(lines)


def stop_process(proc: subprocess.Popen, timeout: float = 5.0) -> int:
    """SIGTERM ``proc``, SIGKILL it if it has not ended after ``timeout`` s; returns its exit code."""
    if proc.poll() is None:
        proc.terminate()
        try:
            return proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
    return proc.wait()
