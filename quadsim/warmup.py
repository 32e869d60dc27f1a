"""Compile the numba kernels of both vehicle processes ahead: ``quad-sim warmup``.

The simulator and the autopilot run numba kernels compiled with ``cache=True``: the first start
after an install (or after the kernels' source changed) compiles them, about a minute on a busy 2-core
machine, and every later start loads them from numba's cache in well under a second. ``warmup``
does that compilation on purpose: it starts a vehicle at full speed, takes off to 2 m and lands
(which runs every kernel a flight uses: the model, the simulator link codec, the estimator, the
trajectory and the allocation), stops it, and leaves a marker so that the launcher knows the cache
is warm.

The marker is keyed by a fingerprint of everything the cache depends on: the Python and numba
versions and the path, size and modification time of every source file with cached kernels. Any
change (a new install, an edited kernel, another clone) gives another fingerprint, so the launcher
announces the compilation again exactly when numba will redo it.
"""

from __future__ import annotations

import hashlib
import math
import os
import sys
import time
from importlib import metadata
from pathlib import Path
from typing import Callable

PACKAGES = ("quadcore", "sitl", "autopilot")
"""The packages whose kernels the two vehicle processes compile."""

COLD_START_S = 60.0
"""Measured first start after install (2-core machine): what the launcher's notice quotes."""

_ROOT = Path(__file__).resolve().parent.parent


def kernel_sources() -> list[Path]:
    """The source files of the vehicle processes that define cached numba kernels, sorted."""
    found = []
    for pkg in PACKAGES:
        for path in sorted((_ROOT / pkg).rglob("*.py")):
            try:
                if "cache=True" in path.read_text(encoding="utf-8"):
                    found.append(path)
            except OSError:
                continue
    return found


def fingerprint() -> str:
    """A hash of what numba's cache of the kernels depends on (see the module docstring)."""
    h = hashlib.sha256()
    try:
        numba_version = metadata.version("numba")
    except metadata.PackageNotFoundError:
        numba_version = "none"
    h.update(f"{sys.version}|{numba_version}|{os.environ.get('NUMBA_CACHE_DIR', '')}".encode())
    for path in kernel_sources():
        st = path.stat()
        h.update(f"|{path}|{st.st_size}|{st.st_mtime_ns}".encode())
    return h.hexdigest()[:20]


def marker_path() -> Path:
    """The marker that says the kernels of this installation are compiled ($XDG_CACHE_HOME/quadsim)."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "quadsim" / f"kernels-compiled-{fingerprint()}"


def cache_is_warm() -> bool:
    """True if this installation's kernels have been compiled (by ``warmup`` or a completed start)."""
    try:
        return marker_path().is_file()
    except OSError:
        return False


def mark_warm() -> None:
    """Record that the kernels are compiled (best effort: a read-only home only costs a notice)."""
    try:
        path = marker_path()
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(time.strftime("%Y-%m-%dT%H:%M:%S") + "\n")
    except OSError:
        pass


def cold_start_notice() -> str:
    """What the launcher prints before a start that will compile."""
    return (f"quad-sim: compiling the flight code (first start after install or update, about {COLD_START_S:.0f} s; "
            "later starts take under a second; `quad-sim warmup` does this ahead) ...")  # fmt: skip


def warmup(say: Callable[[str], None] = print, instance: int | None = None) -> dict[str, float]:
    """Compile every kernel a flight uses; returns the wall seconds of each phase.

    Raises VehicleStartError if the vehicle does not start, GcsError if the hop fails.
    """
    from quadsim.launcher import VehicleProcesses

    phases: dict[str, float] = {}
    t0 = time.monotonic()
    say(f"compiling the simulator and autopilot kernels ({len(kernel_sources())} source files) ...")
    # speed-up 0: the hop itself takes a fraction of a second once compiled.
    with VehicleProcesses(instance, speedup=0.0, default_links=False, announce=None) as procs:
        gcs = procs.gcs
        assert gcs is not None
        phases["start"] = time.monotonic() - t0
        say(f"  processes up after {phases['start']:.1f} s; flying a 2 m hop to compile the flight code ...")
        t1 = time.monotonic()
        gcs.wait_ready(procs.ready_timeout)
        gcs.takeoff(2.0, timeout_sim=60.0)
        gcs.land()
        gcs.wait_landed(timeout_sim=60.0)
        phases["hop"] = time.monotonic() - t1
    mark_warm()
    phases["total"] = time.monotonic() - t0
    say(f"done in {phases['total']:.1f} s: later starts load the compiled kernels from numba's cache")
    return phases


def main(argv: list[str] | None = None) -> int:
    """``quad-sim warmup``: 0 when compiled, 1 if the vehicle failed."""
    from quadsim.gcs import GcsError
    from quadsim.launcher import VehicleStartError

    try:
        phases = warmup()
    except (VehicleStartError, GcsError) as exc:
        print(f"quad-sim warmup: error: {exc}", file=sys.stderr)
        return 1
    return 0 if phases["total"] >= 0.0 else 1
