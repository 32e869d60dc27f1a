"""``quad-sim campaign``: the campaign file, sampling, criteria, the report, the re-fly commands, and runs
that ship contents (not paths) to their worker.

Unit tests use synthetic results; the end-to-end tests (marked e2e) fly real simulator + autopilot
processes, locally and on a Dask scheduler and worker started as separate processes.
"""

from __future__ import annotations

import json
import math
import os
import shlex
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from quadsim import campaign, cli
from quadsim.fly import FlightSummary, WaypointResult

REPO = Path(__file__).resolve().parents[1]
SQUARE = REPO / "missions" / "square.txt"
GUSTY = REPO / "scenarios" / "gusty_square.toml"
PNG = b"\x89PNG\r\n\x1a\n"


def _summary(max_err=0.8, rms=0.2, completed=True, duration=50.0, reached=True, closest=0.1) -> FlightSummary:
    wps = (WaypointResult(0, 22, (0.0, 0.0, -5.0), math.nan, True, 4.0, 0.3),
           WaypointResult(1, 16, (20.0, 0.0, -5.0), 1.0, reached, 13.0 if reached else None, closest))
    return FlightSummary(
        mission="m.txt", completed=completed, reason="" if completed else "mission: not within 10 s", instance=3,
        seed=7, speedup=50.0, params=(("SIM_WIND_SPD", 2.5),), start_s=0.1, end_s=0.1 + duration,
        flight_time_s=duration, distance_m=40.0, max_error_m=max_err, rms_error_m=rms, waypoints=wps,
        planned_path=((0.0, 0.0, 0.0), (0.0, 0.0, -5.0), (20.0, 0.0, -5.0)), out_dir="x")


def _campaign_file(tmp_path: Path, body: str) -> Path:
    (tmp_path / "m.txt").write_text(SQUARE.read_text())
    p = tmp_path / "camp.toml"
    p.write_text(textwrap.dedent(body))
    return p


GOOD = """
    [[event]]
    t = 5.0
    set = { SIM_WIND_TURB = 0.5 }

    [campaign]
    mission = "m.txt"
    runs = 5
    seed = 3
    speedup = 40

    [campaign.ranges]
    SIM_WIND_SPD = [0.0, 5.0]
    SIM_WIND_DIR = [0.0, 360.0]
    SIM_ENGINE_FAIL = [0, 3]
    MPC_XY_CRUISE = 2.0

    [campaign.criteria]
    max_tracking_error_m = 3.0
    all_waypoints_reached = true
    max_duration_s = 120
"""


# --- the campaign file --------------------------------------------------------------------------------------


def test_campaign_file_is_parsed(tmp_path):
    spec = campaign.load_campaign(_campaign_file(tmp_path, GOOD))
    assert spec.mission == tmp_path / "m.txt" and spec.runs == 5 and spec.seed == 3 and spec.speedup == 40.0
    assert spec.timeout_s == 240.0  # 2 x max_duration_s
    ranges = {r.name: r for r in spec.ranges}
    assert (ranges["SIM_WIND_SPD"].low, ranges["SIM_WIND_SPD"].high) == (0.0, 5.0)
    assert ranges["SIM_ENGINE_FAIL"].integer and not ranges["SIM_WIND_DIR"].integer
    assert ranges["MPC_XY_CRUISE"].low == ranges["MPC_XY_CRUISE"].high == 2.0
    assert spec.criteria == (("max_tracking_error_m", 3.0), ("all_waypoints_reached", True), ("max_duration_s", 120.0))
    assert spec.mission_text == SQUARE.read_text() and "[campaign]" in spec.scenario_text
    assert [(e.t, e.params) for e in spec.events] == [(5.0, (("SIM_WIND_TURB", 0.5),))]


def test_paths_are_clean_and_relative_to_the_working_folder(tmp_path):
    # The shipped layout: scenarios/x.toml names ../missions/m.txt.
    (tmp_path / "missions").mkdir()
    (tmp_path / "scenarios").mkdir()
    (tmp_path / "missions" / "m.txt").write_text(SQUARE.read_text())
    (tmp_path / "scenarios" / "x.toml").write_text(textwrap.dedent(GOOD).replace('"m.txt"', '"../missions/m.txt"'))
    spec = campaign.load_campaign("scenarios/x.toml", cwd=tmp_path)
    assert spec.scenario == Path("scenarios/x.toml") and spec.mission == Path("missions/m.txt")
    assert spec.cwd == tmp_path.resolve()
    # From inside scenarios/ the same files are ../...: outside the working folder, so absolute.
    inner = campaign.load_campaign("x.toml", cwd=tmp_path / "scenarios")
    assert inner.mission == (tmp_path / "missions" / "m.txt").resolve() and inner.scenario == Path("x.toml")
    assert campaign.clean_path("a/../b/./c.txt", tmp_path) == Path("b/c.txt")
    (tmp_path / "scenarios" / "y.toml").write_text(textwrap.dedent(GOOD).replace('"m.txt"', '"../missions/nope.txt"'))
    with pytest.raises(campaign.CampaignError, match=r"file not found \(looked for missions/nope.txt and /"):
        campaign.load_campaign("scenarios/y.toml", cwd=tmp_path)


@pytest.mark.parametrize("change, message", [
    (("runs = 5", "runs = 0"), "runs: must be a whole number >= 1"),
    (('mission = "m.txt"', 'mission = "nope.txt"'), "mission: file not found"),
    (("SIM_WIND_SPD = [0.0, 5.0]", "SIM_WIND_SPD = [5.0, 1.0]"), "low 5 is above high 1"),
    (("SIM_WIND_SPD = [0.0, 5.0]", "SIM_WIND_SPD = [0.0, 500.0]"), r"outside the parameter's range \[0, 50\]"),
    (("SIM_WIND_SPD = [0.0, 5.0]", "SIM_WIND_SPED = [0.0, 5.0]"), "did you mean SIM_WIND_SPD"),
    (("SIM_WIND_SPD = [0.0, 5.0]", 'SIM_WIND_SPD = "fast"'), "must be \\[low, high\\]"),
    (("SIM_ENGINE_FAIL = [0, 3]", "SIM_ENGINE_FAIL = [0, 2.5]"), "whole-number bounds"),
    (("max_duration_s = 120", "max_time = 120"), "unknown criterion 'max_time'"),
    (("all_waypoints_reached = true", "all_waypoints_reached = 1"), "must be true or false"),
    (("seed = 3", "sed = 3"), "unknown key"),
])
def test_campaign_file_errors_are_clear(tmp_path, change, message):
    old, new = change
    assert old in GOOD
    path = _campaign_file(tmp_path, GOOD.replace(old, new))
    with pytest.raises(campaign.CampaignError, match=message) as info:
        campaign.load_campaign(path)
    assert str(path) in str(info.value)


def test_campaign_needs_a_campaign_table(tmp_path):
    path = _campaign_file(tmp_path, "[[event]]\nt = 1.0\nset = { SIM_WIND_SPD = 1.0 }\n")
    with pytest.raises(campaign.CampaignError, match=r"has no \[campaign\] table"):
        campaign.load_campaign(path)


# --- sampling and criteria ------------------------------------------------------------------------------------


def test_sampling_is_deterministic_and_independent_of_the_run_count(tmp_path):
    spec = campaign.load_campaign(_campaign_file(tmp_path, GOOD))
    a = campaign.plan_runs(spec, tmp_path / "out")
    b = campaign.plan_runs(spec, tmp_path / "out")
    more = campaign.plan_runs(spec, tmp_path / "out", runs=8)
    assert a == b and more[:5] == a
    assert len({r.seed for r in more}) == 8
    for r in more:
        p = dict(r.params)
        assert 0.0 <= p["SIM_WIND_SPD"] <= 5.0 and 0.0 <= p["SIM_WIND_DIR"] <= 360.0
        assert p["SIM_ENGINE_FAIL"] in (0.0, 1.0, 2.0, 3.0) and p["MPC_XY_CRUISE"] == 2.0
        # The worker gets the files' contents, not paths it would resolve in its own folder.
        assert r.mission_text == SQUARE.read_text() and r.scenario_text == spec.scenario_text
    assert len({dict(r.params)["SIM_WIND_SPD"] for r in more}) == 8
    other = campaign.plan_runs(campaign._replace(spec, seed=4), tmp_path / "out")
    assert [r.seed for r in other] != [r.seed for r in a]
    assert a[2].out_dir == str(tmp_path / "out" / "runs" / "run_002")


def test_criteria_evaluation():
    crit = (("max_tracking_error_m", 1.0), ("rms_tracking_error_m", 0.5), ("all_waypoints_reached", True),
            ("waypoints_within_radius", True), ("max_duration_s", 60.0))
    assert all(campaign.evaluate(crit, _summary()).values())
    v = campaign.evaluate(crit, _summary(max_err=1.5, duration=70.0, closest=1.2))
    assert (v["max_tracking_error_m"], v["max_duration_s"], v["waypoints_within_radius"]) == (False, False, False)
    assert v["rms_tracking_error_m"] and v["completed"] and v["all_waypoints_reached"]
    v = campaign.evaluate(crit, _summary(reached=False, completed=False))
    assert not v["completed"] and not v["all_waypoints_reached"] and not v["max_duration_s"]
    assert not campaign.evaluate(crit, _summary(max_err=math.nan))["max_tracking_error_m"]
    assert not any(campaign.evaluate(crit, None).values())


# --- the worker's side and the client's side -------------------------------------------------------------------


def test_a_run_flies_the_shipped_text_not_the_named_file(tmp_path, monkeypatch):
    # The worker's folder has no such file; the shipped text is not a mission, so the flight stops at the
    # mission loader, before any vehicle starts, and says so with the client's name of the file.
    worker_cwd = tmp_path / "worker"
    worker_cwd.mkdir()
    monkeypatch.chdir(worker_cwd)
    run = campaign.RunSpec(index=4, seed=9, params=(), mission="scenarios/../missions/square.txt",
                           scenario="scenarios/gusty_square.toml", speedup=0.0, timeout_s=60.0,
                           out_dir=str(tmp_path / "client" / "run_004"), mission_text="not a mission\n",
                           scenario_text=GUSTY.read_text())
    result = campaign.run_one(run)
    assert result.summary is None and result.error.startswith("ValueError: scenarios/../missions/square.txt")
    assert "mission file not found" not in result.error  # it read the text it was sent
    assert "quadsim-campaign-run004-" not in result.error  # no worker temp path leaks into the report
    assert list(worker_cwd.iterdir()) == [] and not (tmp_path / "client").exists()


def test_store_run_writes_the_workers_files_on_the_client(tmp_path):
    run = campaign.RunSpec(index=0, seed=1, params=(), mission="m.txt", scenario="s.toml", speedup=0.0,
                           timeout_s=60.0, out_dir=str(tmp_path / "runs" / "run_000"))
    folder = Path(run.out_dir)
    folder.mkdir(parents=True)
    (folder / "path.png").write_bytes(b"an older campaign's plot")
    files = (("track.csv", b"t_s,north_m\n0.0,1.0\n"), ("logs/sitl.log", b"$ python -m sitl\n"))
    campaign.store_run(campaign.RunResult(run, None, "FlyError: x", files=files))
    assert sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file()) == [
        "logs/sitl.log", "track.csv"]
    assert (folder / "track.csv").read_bytes() == files[0][1]
    with pytest.raises(ValueError, match="outside the run's folder"):
        campaign.store_run(campaign.RunResult(run, None, "", files=(("../../evil.txt", b"x"),)))
    assert not (tmp_path / "evil.txt").exists()


# --- the report ------------------------------------------------------------------------------------------------


def _runs_table(md: str) -> list[str]:
    section = md.split("## Runs\n", 1)[1].split("\n## ", 1)[0]
    return [line for line in section.splitlines() if line.startswith("| ") and line.split("|")[1].strip().isdigit()]


def test_report_from_results(tmp_path):
    spec = campaign.load_campaign(_campaign_file(tmp_path, GOOD))
    runs = campaign.plan_runs(spec, tmp_path / "out", runs=3)
    track = np.c_[np.linspace(0, 50, 60), np.linspace(0, 20, 60), np.full(60, 0.5), np.full(60, -5.0)]
    results = [
        campaign.RunResult(runs[0], _summary(max_err=0.8), "", track),
        campaign.RunResult(runs[1], _summary(max_err=3.4), "", track),  # fails max_tracking_error_m
        campaign.RunResult(runs[2], None, "FlyError: vehicle 5 did not start"),
    ]
    ok = campaign.write_report(tmp_path / "out", spec, results)
    assert ok is False
    md = (tmp_path / "out" / "report.md").read_text()
    rows = _runs_table(md)
    assert len(rows) == 3
    assert "0.80" in rows[0] and rows[0].rstrip().endswith("PASS |")
    assert "3.40" in rows[1] and "**fail**" in rows[1] and "**FAIL**" in rows[1]
    assert "1 of 3 runs met every criterion" in md and "FlyError: vehicle 5 did not start" in md
    assert f"| {runs[0].seed} |" in rows[0]
    assert "| 5 | set SIM_WIND_TURB = 0.5 |" in md.split("## Scenario events", 1)[1].split("## Criteria")[0]
    # Every run's re-fly command, the worst (run 1) and the failed ones marked.
    refly = md.split("## Re-fly a single run", 1)[1].split("## Plots")[0]
    assert "- run 0:" in refly and "- run 1 (worst, FAIL):" in refly and "- run 2 (FAIL):" in refly
    for r in runs:
        assert campaign.refly_command(r) in refly
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["passed"] is False and report["runs_passed"] == 1 and report["worst_run"] == 1
    assert report["runs"][1]["criteria"]["max_tracking_error_m"] is False
    assert report["runs"][0]["summary"]["max_error_m"] == 0.8
    assert report["runs"][2]["refly"] == campaign.refly_command(runs[2])
    assert report["events"] == [{"t_s": 5.0, "event": "set SIM_WIND_TURB = 0.5"}]
    for name in ("tracking_error.png", "worst_run_path.png"):
        assert (tmp_path / "out" / name).read_bytes()[:8] == PNG
    assert campaign.write_report(tmp_path / "out2", spec, results[:1]) is True
    # No run flew: no path plot, and the report says so instead of linking a missing file.
    campaign.write_report(tmp_path / "out3", spec, results[2:])
    md3 = (tmp_path / "out3" / "report.md").read_text()
    assert "worst_run_path.png" not in md3 and "No run flew" in md3
    assert not (tmp_path / "out3" / "worst_run_path.png").exists()


def test_the_shipped_campaign_report_lists_its_events_and_clean_paths(tmp_path):
    spec = campaign.load_campaign("scenarios/gusty_square.toml", cwd=REPO)
    assert spec.mission == Path("missions/square.txt")
    runs = campaign.plan_runs(spec, tmp_path / "out", runs=1)
    campaign.write_report(tmp_path / "out", spec, [campaign.RunResult(runs[0], None, "FlyError: x")])
    md = (tmp_path / "out" / "report.md").read_text()
    assert "- mission: `missions/square.txt`" in md and "../" not in md
    assert "| 20 | gust (1-cosine): peak 4 m/s from 270 deg, lasting 2 s |" in md
    assert "| 30 | push: 0, 2, 0 m/s^2 (north, east, down) for 0.3 s |" in md


def test_event_descriptions():
    from sitl.scenario import Scenario

    scenario = Scenario.parse(textwrap.dedent("""
        [[event]]
        t = 1.0
        ramp = { SIM_WIND_SPD = 8.0 }
        duration = 3.0
        [[event]]
        t = 2.5
        fail_rotor = [3, 1]
        multiplier = 0.7
        [[event]]
        t = 3.0
        fail_rotor = 2
        note = "motor 2 burns out"
        [[event]]
        t = 4.0
        twist = { z = 20.0, duration = 0.2 }
    """))
    assert [campaign.describe_event(e) for e in scenario.events] == [
        "ramp SIM_WIND_SPD to 8 over 3 s",
        "rotors 1, 3 thrust x0.7",
        "rotor 2 fails (no thrust) (motor 2 burns out)",
        "twist: 0, 0, 20 rad/s^2 (body forward, right, down) for 0.2 s",
    ]


def test_refly_command_is_accepted_by_quad_sim_fly():
    spec = campaign.load_campaign("scenarios/gusty_square.toml", cwd=REPO)
    runs = campaign.plan_runs(spec, "out/campaign", runs=3)
    parser = cli.build_parser()
    for run in runs:
        words = shlex.split(campaign.refly_command(run))
        assert words[0] == "quad-sim"
        args = parser.parse_args(words[1:])
        assert args.command == "fly" and args.mission == Path("missions/square.txt")
        assert args.scenario == Path("scenarios/gusty_square.toml") and args.seed == run.seed
        assert args.speedup == spec.speedup == 0.0 and args.timeout == spec.timeout_s == 180.0
        assert args.out == Path(f"out/campaign/runs/run_{run.index:03d}/refly")
        # The vehicle stores float32: the printed value gives it the run's value bit for bit.
        assert [n for n, _ in args.param] == ["SIM_WIND_DIR", "SIM_WIND_SPD", "SIM_WIND_TURB"]
        for (name, printed), (_, drawn) in zip(args.param, run.params):
            assert np.float32(printed) == np.float32(drawn), name
            assert len(campaign.param_text(drawn)) <= 10  # not the 17 digits of the float64 draw
    assert campaign.param_text(3.0) == "3" and campaign.param_text(0.1) == "0.1"


def test_campaign_cli_usage_errors(tmp_path, capsys):
    bad = _campaign_file(tmp_path, GOOD.replace("runs = 5", "runs = -1"))
    assert cli.main(["campaign", str(bad)]) == 2
    assert "runs: must be a whole number >= 1" in capsys.readouterr().err
    good = _campaign_file(tmp_path, GOOD)
    assert cli.main(["campaign", str(good), "--scheduler", "localhost:8786"]) == 2
    assert "tcp://HOST:PORT" in capsys.readouterr().err


# --- end to end: real processes ------------------------------------------------------------------------------


SHORT_CAMPAIGN = """
    [campaign]
    mission = "short.txt"
    runs = 2
    seed = 11
    speedup = 50

    [campaign.ranges]
    SIM_WIND_SPD = [0.0, 2.0]

    [campaign.criteria]
    max_tracking_error_m = 3.0
    all_waypoints_reached = true
    waypoints_within_radius = true
    max_duration_s = 90
"""

SHORT_MISSION = """QGC WPL 110
0\t1\t3\t22\t0\t0\t0\t0\t0\t0\t3\t1
1\t0\t1\t16\t0\t1.0\t0\t0\t8\t0\t-3\t1
2\t0\t3\t21\t0\t0\t0\t0\t0\t0\t0\t1
"""
RUN_FILES = ("track.csv", "path.png", "summary.json", "flight.tlog", "logs/sitl.log", "logs/autopilot.log")


def _check_campaign_output(out: Path, runs: int) -> dict:
    report = json.loads((out / "report.json").read_text())
    assert report["passed"] is True and report["runs_passed"] == runs
    seeds = [r["seed"] for r in report["runs"]]
    assert len(set(seeds)) == runs
    for r in report["runs"]:
        s = r["summary"]
        assert s["completed"] and s["all_waypoints_reached"]
        assert s["max_error_m"] < 3.0 and 0.0 <= r["params"]["SIM_WIND_SPD"] <= 5.0
        assert s["params"]["SIM_WIND_SPD"] == pytest.approx(r["params"]["SIM_WIND_SPD"], rel=1e-6)
        # Every file of the flight is on the client, in the run's folder, and the summary names it.
        run_dir = Path(r["out_dir"]) if Path(r["out_dir"]).is_absolute() else Path(report["cwd"]) / r["out_dir"]
        for name in RUN_FILES:
            assert (run_dir / name).stat().st_size > 0, run_dir / name
        assert json.loads((run_dir / "summary.json").read_text())["out_dir"] == r["out_dir"] == s["out_dir"]
        assert s["mission"] == report["mission"]
    md = (out / "report.md").read_text()
    assert md.count("| PASS |") == runs
    for name in ("tracking_error.png", "worst_run_path.png"):
        assert (out / name).read_bytes()[:8] == PNG and f"]({name})" in md
    return report


@pytest.mark.e2e
def test_campaign_local_two_runs_and_a_refly(tmp_path):
    (tmp_path / "short.txt").write_text(SHORT_MISSION)
    (tmp_path / "camp.toml").write_text(textwrap.dedent(SHORT_CAMPAIGN))
    rc = cli.main(["campaign", str(tmp_path / "camp.toml"), "--jobs", "2", "--out", str(tmp_path / "out"),
                   "--no-progress"])
    assert rc == 0
    report = _check_campaign_output(tmp_path / "out", 2)
    # The printed command flies the worst run again: same seed, scenario and parameters, same flight.
    worst = report["runs"][report["worst_run"]]
    words = shlex.split(worst["refly"])
    r = subprocess.run([sys.executable, "-m", "quadsim", *words[1:]], cwd=report["cwd"], capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    again = json.loads((tmp_path / "out" / "runs" / f"run_{worst['index']:03d}" / "refly" / "summary.json").read_text())
    assert again["seed"] == worst["seed"] and again["params"] == worst["summary"]["params"]
    # Close, not bit for bit: the vehicle arms after a set-up time on the ground that varies from start
    # to start (measured: 0.04 m apart at speed-up 50, 1e-5 m at speed-up 0).
    assert again["max_error_m"] == pytest.approx(worst["summary"]["max_error_m"], abs=0.1)
    assert again["flight_time_s"] == pytest.approx(worst["summary"]["flight_time_s"], abs=0.5)


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stop_group(proc: subprocess.Popen) -> None:
    """End a process started here with start_new_session=True, and the children it started, by its id."""
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(15)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)
        except ProcessLookupError:
            pass
    else:  # the leader ended; its children (a nanny's worker) may not have
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


@pytest.mark.e2e
@pytest.mark.slow
def test_campaign_on_a_separate_dask_scheduler_and_worker(tmp_path):
    """As a user runs it: `dask scheduler`, `dask worker` in another folder, the campaign from the repository."""
    distributed = pytest.importorskip("distributed")
    dask = Path(sys.executable).with_name("dask")
    if not dask.is_file():
        pytest.skip(f"no dask command next to {sys.executable}")
    address = f"tcp://127.0.0.1:{_free_port()}"
    folders = {name: tmp_path / name for name in ("scheduler", "worker", "out")}
    for f in folders.values():
        f.mkdir()
    procs: list[subprocess.Popen] = []
    logs = {name: tmp_path / f"{name}.log" for name in ("scheduler", "worker")}

    def start(name: str, args: list[str]) -> None:
        with open(logs[name], "wb") as log:
            procs.append(subprocess.Popen([str(dask), *args], cwd=folders[name], stdin=subprocess.DEVNULL,
                                          stdout=log, stderr=subprocess.STDOUT, start_new_session=True))

    def log_text() -> str:
        return "".join(f"\n--- {n} ---\n{p.read_text(errors='replace')[-3000:]}" for n, p in logs.items() if p.exists())

    try:
        start("scheduler", ["scheduler", "--host", "127.0.0.1", "--port", address.rsplit(":", 1)[1], "--no-dashboard"])
        start("worker", ["worker", address, "--nworkers", "1", "--nthreads", "1", "--no-dashboard"])
        with distributed.Client(address, timeout=60) as probe:
            probe.wait_for_workers(1, timeout=60)
        t0 = time.monotonic()
        r = subprocess.run([sys.executable, "-m", "quadsim", "campaign", "scenarios/gusty_square.toml", "--scheduler",
                            address, "--runs", "2", "--out", str(folders["out"]), "--no-progress"],
                           cwd=REPO, capture_output=True, text=True, timeout=400)
        wall = time.monotonic() - t0
        print(f"\nDask campaign, 2 runs, separate scheduler + worker: {wall:.1f} s wall\n{r.stdout}{r.stderr}")
        assert r.returncode == 0, r.stdout + r.stderr + log_text()
        assert r.stdout.startswith("2 of 2 runs passed every criterion")
        report = _check_campaign_output(folders["out"], 2)
        assert report["mission"] == "missions/square.txt" and report["scenario"] == "scenarios/gusty_square.toml"
        assert [e["t_s"] for e in report["events"]] == [20.0, 30.0]
        assert "../" not in (folders["out"] / "report.md").read_text()
        # The worker flew in its own temporary folders and left nothing where it was started.
        assert list(folders["worker"].iterdir()) == [], log_text()
    finally:
        for proc in reversed(procs):  # the worker first, then the scheduler
            _stop_group(proc)
    assert all(p.returncode is not None for p in procs)
