"""Campaign runs on their worker's reset vehicle pair give the same results as runs on fresh processes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from quadsim.campaign import load_campaign, run_campaign

REPO = Path(__file__).resolve().parents[1]
SQUARE = REPO / "missions" / "square.txt"
GUSTY = REPO / "scenarios" / "gusty_square.toml"
pytestmark = pytest.mark.e2e

_WALL = {"wall_time_s", "flight_wall_s", "vehicle_wall_s", "instance", "out_dir", "statustexts"}
"""Summary fields that depend on the wall clock or the machine, not on the flight."""


def _campaign(tmp_path: Path) -> Path:
    p = tmp_path / "camp.toml"
    p.write_text(GUSTY.read_text().split("[campaign]")[0] + f"""
[campaign]
mission = "{SQUARE}"
runs = 3
seed = 11
speedup = 0

[campaign.ranges]
SIM_WIND_SPD = [0.0, 4.0]
MPC_XY_CRUISE = [2.0, 4.0]

[campaign.criteria]
all_waypoints_reached = true
""")
    return p


def _rows_from(csv: bytes, t0: float, t1: float) -> list[str]:
    rows = csv.decode().splitlines()[1:]
    return [r for r in rows if t0 <= float(r.split(",")[0]) <= t1]


def test_pooled_runs_equal_runs_on_fresh_processes(tmp_path):
    spec = load_campaign(_campaign(tmp_path))
    _, pooled = run_campaign(spec, tmp_path / "pooled", jobs=1, progress=False)
    _, fresh = run_campaign(spec, tmp_path / "fresh", jobs=1, progress=False, fresh_vehicles=True)
    assert [r.error for r in pooled] == ["", "", ""] and [r.error for r in fresh] == ["", "", ""]
    for p, f in zip(pooled, fresh):
        assert p.summary.completed and f.summary.completed
        a = {k: v for k, v in p.summary.to_dict().items() if k not in _WALL}
        b = {k: v for k, v in f.summary.to_dict().items() if k not in _WALL}
        assert a == b, f"run {p.spec.index}"
        # The flight, from the arming instant to its end (before it the telemetry rate depends on when
        # the ground station asked for it on the wall clock, after it on when it stopped listening):
        # every sample, as returned and as written.
        t0, t1 = p.summary.start_s, p.summary.end_s
        assert np.array_equal(*(r.track[(r.track[:, 0] >= t0) & (r.track[:, 0] <= t1)] for r in (p, f)))
        files_p, files_f = dict(p.files), dict(f.files)
        rows_p, rows_f = (_rows_from(files["track.csv"], t0, t1) for files in (files_p, files_f))
        assert rows_p == rows_f and len(rows_p) > 40 * 25
        # The run's own lines of the pair's logs: this run's simulator seed, one reboot into it.
        sitl_log = files_p["logs/sitl.log"].decode()
        assert f"seed {p.spec.seed}" in sitl_log and sitl_log.count("reboot requested") == 1
    # One pair flew all three runs (instance kept), each fresh run had its own.
    assert len({r.summary.instance for r in pooled}) == 1
    # The pooled runs spent less wall time on processes than the fresh ones (start + stop each).
    assert sum(r.vehicle_wall_s for r in pooled[1:]) < sum(r.vehicle_wall_s for r in fresh[1:])
