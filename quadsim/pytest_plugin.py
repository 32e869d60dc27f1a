"""pytest plugin of quadsim: a ``vehicle`` fixture that flies a real simulated vehicle in your tests.

Installed with the package (entry point ``pytest11: quadsim = "quadsim.pytest_plugin"``). The
fixture starts the simulator and the autopilot on a free instance at a high speed-up, connects a
ground station to the autopilot over MAVLink and gives you that ground station
(``quadsim.gcs.GroundStation``): ``.mav`` (the pymavlink connection), ``upload_mission(path or
items)``, ``set_param(name, value)``, ``get_param(name)``, ``arm()``, ``set_mode(name)``,
``start_mission()``, ``takeoff(alt)``, ``land()``, ``wait_item_reached(seq, timeout_sim)``,
``wait_mission_complete(timeout_sim)``, ``wait_landed()``, ``run_for(sim_seconds)``,
``inject(name, value)`` (a SIM_* disturbance), ``track`` (every LOCAL_POSITION_NED as (t, n, e, d)),
``position_ned()``, ``sim_time()``, ``statustexts``. Every time-out is in SIMULATED seconds,
measured on the vehicle's telemetry time stamps, so a test means the same at any speed-up
(a wall-clock cap stops a dead vehicle from hanging the test). Both processes are stopped after
the test, also when it fails; their logs and the telemetry log ``flight.tlog`` are in the test's
``tmp_path``.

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
from typing import Iterator, Mapping

import pytest

from quadsim.gcs import GroundStation
from quadsim.launcher import VehicleProcesses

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
    """A simulated vehicle on the ground at home, ready to arm, and a ground station connected to it."""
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
