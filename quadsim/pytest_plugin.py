"""pytest plugin of quadsim: a ``vehicle`` fixture that flies a real simulated vehicle in your tests.

Installed with the package (entry point ``pytest11: quadsim = "quadsim.pytest_plugin"``). The
fixture starts the simulator and the autopilot on a free instance at a high speed-up, connects a
ground station to the autopilot over MAVLink 2 and gives you that ground station
(``quadsim.gcs.GroundStation``). Loading the plugin imports nothing but pytest: pymavlink, numpy
and the simulator are imported when a test first uses the fixture, so a ``conftest.py`` that sets
``MAVLINK20=1`` or ``MAVLINK_DIALECT`` still decides which dialect ``pymavlink.mavutil`` picks.

What the fixture's helpers do and return (every ``timeout_sim`` is in SIMULATED seconds,
measured on the vehicle's telemetry time stamps, so a test means the same at any speed-up; a
wall-clock cap stops a dead vehicle from hanging the test):

- ``upload_mission(mission)`` -> int, the number of items uploaded. ``mission``: a QGC WPL 110
  file, a QGC ``.plan`` file (its geofence and rally points go up too; a vehicle that refuses
  them gives a ``quadsim.gcs.PlanWarning`` and the mission flies without them), a
  ``autopilot.mission.Mission`` or a list of ``MissionItem``. Raises MissionUploadError if refused.
- ``upload_plan(path)`` -> ``PlanUpload`` (mission/fence/rally counts and what was refused).
- ``download_plan()`` -> ``PlanDownload`` (mission, fence, rally points, home) of what the vehicle holds.
- ``start_mission()`` -> None. Switches to Mission mode and ARMS (arming on the ground in Mission
  mode starts the mission with a take-off, as PX4 does); returns once the mission is active.
- ``takeoff(alt)`` -> float, the sim time when ``alt`` m above home is reached (arms if needed).
- ``arm()``, ``disarm()``, ``land()``, ``set_mode(name)`` (HOLD, MISSION, RETURN, LAND, TAKEOFF,
  OFFBOARD) -> None; raise CommandError when the vehicle refuses.
- ``wait_item_reached(seq, timeout_sim)``, ``wait_mission_complete(timeout_sim)``,
  ``wait_landed(timeout_sim)``, ``run_for(sim_seconds)`` -> float, the sim time (s) it happened;
  VehicleTimeout when it does not.
- ``set_param(name, value)`` -> float, the value the vehicle applied; ``get_param(name)`` ->
  float; ``inject(name, value)`` -> float, for SIM_* disturbances. ParamError if unknown/refused.
- ``position_ned()`` -> numpy array (north, east, down) m; ``sim_time()`` -> float s;
  ``track`` -> list of (t, north, east, down) for every LOCAL_POSITION_NED; ``statustexts`` ->
  list of (t, severity, text), long messages already reassembled from their chunks;
  ``reached`` -> list of (seq, t); ``armed``, ``mode``, ``home``; ``.mav``: the pymavlink connection.

Both processes are stopped after the test, also when it fails; their logs and the telemetry log
``flight.tlog`` are in the test's ``tmp_path``. The shipped mission files are found with
``quadsim.shipped_mission("square.txt")`` (or ``quadsim.missions_dir()``), also from a test
outside the repository.

Options per test: ``@pytest.mark.vehicle(speedup=50, scenario=None, seed=0, home=None, params=None)``
(``params``: vehicle parameters set before the test starts).

A complete disturbance test::

    import numpy as np
    import pytest

    @pytest.mark.vehicle(speedup=50, seed=1)
    def test_hover_rejects_a_push(vehicle):
        vehicle.takeoff(5.0)                       # arms, climbs, returns when at 5 m
        vehicle.run_for(3.0)                       # settle (simulated seconds)
        before = vehicle.position_ned()
        vehicle.inject("SIM_SHOVE_Y", 8.0)         # push east at 8 m/s^2 ...
        vehicle.inject("SIM_SHOVE_TIME", 300)      # ... for 300 ms, starting now
        vehicle.run_for(10.0)
        t, n, e, d = np.array(vehicle.track).T
        assert e.max() - before[1] > 0.3           # the push moved it (about 0.7 m) ...
        assert np.linalg.norm(vehicle.position_ned() - before) < 0.5   # and it came back
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Iterator, Mapping

import pytest

if TYPE_CHECKING:  # imported by the fixture when used: loading the plugin must not import pymavlink
    from quadsim.gcs import GroundStation

MARKER = "vehicle"


@dataclass(frozen=True)
class VehicleOptions:
    """The options of ``@pytest.mark.vehicle(...)``."""

    speedup: float = 50.0
    """Simulated seconds per wall second (0 = as fast as possible)."""
    scenario: str | Path | None = None
    """Scenario TOML file of timed disturbances for the simulator."""
    seed: int = 0
    """The simulator's random seed."""
    home: str | None = None
    """``"LAT,LON,ALT[,HDG]"``; None = the default home."""
    params: Mapping[str, float] | None = None
    """Vehicle parameters set before the test runs."""
    ready_timeout: float = 120.0
    """Wall seconds the vehicle may take to come up."""


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers",
        f"{MARKER}(speedup=50, scenario=None, seed=0, home=None, params=None): options of quadsim's vehicle fixture",
    )


def _options(request: pytest.FixtureRequest) -> VehicleOptions:
    marker = request.node.get_closest_marker(MARKER)
    if marker is None:
        return VehicleOptions()
    if marker.args:
        raise pytest.UsageError(f"@pytest.mark.{MARKER} takes keyword arguments only, got {marker.args!r}")
    try:
        return VehicleOptions(**marker.kwargs)
    except TypeError as exc:
        raise pytest.UsageError(f"@pytest.mark.{MARKER}: {exc}") from None


@pytest.fixture
def vehicle(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[GroundStation]:
    """A simulated vehicle on the ground at home, ready to arm, and a ground station connected to it.

    Yields a ``quadsim.gcs.GroundStation`` (see this module's docstring for its helpers).
    """
    from quadsim.launcher import VehicleProcesses

    opts = _options(request)
    procs = VehicleProcesses(
        None, opts.speedup, home=opts.home, seed=opts.seed, scenario=opts.scenario, default_links=False,
        log=tmp_path / "vehicle-logs", tlog=tmp_path / "flight.tlog", ready_timeout=opts.ready_timeout,
    )
    with procs:
        gcs = procs.gcs
        assert gcs is not None
        gcs.wait_ready(opts.ready_timeout)
        for name, value in (opts.params or {}).items():
            gcs.set_param(name, value)
        yield gcs
        # Shown with the test's output when it fails.
        print(f"quadsim vehicle {procs.sysid} (instance {procs.instance}): logs and flight.tlog in {tmp_path}")
