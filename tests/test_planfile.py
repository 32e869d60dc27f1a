"""QGroundControl .plan files (quadsim.planfile), the shipped missions as package data, and
(end to end) .plan files flown and saved through a real vehicle."""

from __future__ import annotations

import json
import math
import socket
import warnings
from pathlib import Path

import pytest

import quadsim
from autopilot.mission import Mission, MissionItem, load_wpl, save_wpl
from quadsim import cli
from quadsim.planfile import (
    CMD_NAV_FENCE_CIRCLE_INCLUSION,
    CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
    CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
    CMD_NAV_FENCE_RETURN_POINT,
    CMD_NAV_RALLY_POINT,
    FenceCircle,
    FencePolygon,
    Geofence,
    Plan,
    RallyPoint,
    fence_from_items,
    fence_items,
    format_plan,
    load_plan,
    load_plan_or_wpl,
    parse_plan,
    plan_to_json,
    rally_from_items,
    rally_items,
    save_plan,
    save_plan_or_wpl,
)

REPO = Path(__file__).resolve().parents[1]
MISSIONS = sorted((REPO / "missions").glob("*.txt"))

FENCE = Geofence(
    polygons=(FencePolygon(((-35.3628, 149.1648), (-35.3628, 149.1657), (-35.3637, 149.1657), (-35.3637, 149.1648))),
              FencePolygon(((-35.3631, 149.1651), (-35.3631, 149.1652), (-35.3632, 149.1652)), inclusion=False)),
    circles=(FenceCircle((-35.363261, 149.16523), 80.0),),
    breach_return=(-35.3633, 149.1653, 10.0),
)
RALLY = (RallyPoint(-35.3630, 149.1650, 15.0), RallyPoint(-35.3635, 149.1655, 20.0))


def _simple(command: int, params: list, frame: int = 3, jump_id: int | None = None, auto: bool = True) -> dict:
    d = {"autoContinue": auto, "command": command, "frame": frame, "params": params, "type": "SimpleItem"}
    if jump_id is not None:
        d["doJumpId"] = jump_id
    return d


def _plan_text(items: list, **extra) -> str:
    doc = {"fileType": "Plan", "version": 1, "groundStation": "QGroundControl",
           "mission": {"version": 2, "firmwareType": 12, "items": items,
                       "plannedHomePosition": [-35.363261, 149.16523, 584.0]},
           "geoFence": {"circles": [], "polygons": [], "version": 2},
           "rallyPoints": {"points": [], "version": 2}}
    doc.update(extra)
    return json.dumps(doc)


@pytest.mark.parametrize("path", MISSIONS, ids=lambda p: p.name)
def test_every_shipped_wpl_mission_survives_a_plan_round_trip(path, tmp_path):
    mission = load_wpl(path)
    out = tmp_path / (path.stem + ".plan")
    save_plan(Plan(mission), out)
    again = load_plan(out)
    assert again.mission.items == mission.items  # field for field, float32 for float32
    assert again.mission.opaque_id == mission.opaque_id
    doc = json.loads(out.read_text())
    assert doc["fileType"] == "Plan" and doc["version"] == 1 and doc["mission"]["version"] == 2
    assert [it["doJumpId"] for it in doc["mission"]["items"]] == list(range(1, len(mission) + 1))


def test_shipped_square_plan_is_the_square_mission():
    mission, fence, rally = load_plan_or_wpl(REPO / "missions" / "square.plan")
    assert mission.items == load_wpl(REPO / "missions" / "square.txt").items
    assert len(fence) == 0 and rally == ()


def test_qgc_fields_nan_and_do_jump_ids():
    items = [
        _simple(22, [15, 0, 0, None, -35.3632610, 149.1652300, 5], jump_id=1),
        _simple(16, [0, 1, 0, None, -35.3630807, 149.1652300, 5], jump_id=2),
        _simple(16, [0, 1, 0, None, -35.3630807, 149.1654500, 5], jump_id=3),
        # QGC names the target of a DO_JUMP by its doJumpId (2: the first waypoint), not by position
        _simple(177, [2, 3, 0, 0, 0, 0, 0], frame=2, jump_id=4),
        _simple(21, [0, 0, 0, None, -35.3632610, 149.1652300, 0], jump_id=5),
    ]
    plan = parse_plan(_plan_text(items), "t.plan")
    m = plan.mission
    assert [it.seq for it in m.items] == [0, 1, 2, 3, 4] and [it.current for it in m.items] == [1, 0, 0, 0, 0]
    assert m.items[3].param1 == 1.0 and m.items[3].param2 == 3.0  # seq of the waypoint, 3 repeats
    assert math.isnan(m.items[0].param4) and m.items[0].param1 == 15.0
    assert (m.items[1].x, m.items[1].y, m.items[1].z) == (-353630807, 1491652300, 5.0)
    assert plan.planned_home == (-35.363261, 149.16523, 584.0)
    written = plan_to_json(Plan(m))["mission"]["items"]
    assert written[3]["params"][0] == 2.0 and written[3]["doJumpId"] == 4  # back to QGC's numbering
    assert written[0]["params"][3] is None  # NaN is null, as QGC writes it
    assert parse_plan(format_plan(Plan(m))).mission.items == m.items


def test_complex_items_and_bad_files_are_refused_with_the_place_named():
    survey = {"type": "ComplexItem", "complexItemType": "survey", "version": 5, "polygon": []}
    with pytest.raises(ValueError, match=r"t.plan: mission item 1 is a ComplexItem \(survey\)"):
        parse_plan(_plan_text([_simple(22, [0, 0, 0, 0, -35.36, 149.16, 5]), survey]), "t.plan")
    with pytest.raises(ValueError, match="fileType is 'Mission', expected 'Plan'"):
        parse_plan(json.dumps({"fileType": "Mission", "version": 1}), "t.plan")
    with pytest.raises(ValueError, match="mission item 0: params must be a list of 7 values"):
        parse_plan(_plan_text([_simple(16, [0, 1, 0])]), "t.plan")
    with pytest.raises(ValueError, match="mission item 1: DO_JUMP to doJumpId 9, which no item has"):
        parse_plan(_plan_text([_simple(16, [0, 1, 0, 0, -35.36, 149.16, 5], jump_id=1),
                               _simple(177, [9, 1, 0, 0, 0, 0, 0], frame=2, jump_id=2)]), "t.plan")
    with pytest.raises(ValueError, match=r"mission item 0: MAV_MISSION_INVALID_PARAM5_X: latitude 91"):
        parse_plan(_plan_text([_simple(16, [0, 1, 0, 0, 91.0, 149.16, 5])]), "t.plan")
    with pytest.raises(ValueError, match="t.plan:1: not valid JSON"):
        parse_plan("{nope", "t.plan")
    with pytest.raises(ValueError, match="geoFence polygon 0: a fence polygon needs at least 3 vertices, got 2"):
        parse_plan(_plan_text([_simple(16, [0, 1, 0, 0, -35.36, 149.16, 5])], geoFence={
            "version": 2, "circles": [], "polygons": [{"inclusion": True, "polygon": [[1, 2], [3, 4]], "version": 1}]}),
            "t.plan")


def test_fence_and_rally_round_trip_through_the_file_and_the_mavlink_lists(tmp_path):
    mission = load_wpl(REPO / "missions" / "square.txt")
    path = tmp_path / "fenced.plan"
    save_plan(Plan(mission, FENCE, RALLY, (-35.363261, 149.16523, 584.0)), path)
    m, fence, rally = load_plan_or_wpl(path)
    assert m.items == mission.items and fence == FENCE and rally == RALLY
    doc = json.loads(path.read_text())
    assert doc["geoFence"]["polygons"][1]["inclusion"] is False
    assert doc["geoFence"]["circles"][0] == {"circle": {"center": [-35.363261, 149.16523], "radius": 80.0},
                                             "inclusion": True, "version": 1}
    assert doc["rallyPoints"] == {"points": [[-35.363, 149.165, 15.0], [-35.3635, 149.1655, 20.0]], "version": 2}
    items = fence_items(FENCE)
    assert [it.command for it in items] == [CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION] * 4 + [
        CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION] * 3 + [CMD_NAV_FENCE_CIRCLE_INCLUSION, CMD_NAV_FENCE_RETURN_POINT]
    assert [it.param1 for it in items[:7]] == [4.0] * 4 + [3.0] * 3 and items[7].param1 == 80.0
    assert {it.mission_type for it in items} == {1} and [it.seq for it in items] == list(range(9))
    assert fence_from_items(items) == FENCE
    r_items = rally_items(RALLY)
    assert [(it.command, it.frame, it.mission_type) for it in r_items] == [(CMD_NAV_RALLY_POINT, 3, 2)] * 2
    assert rally_from_items(r_items) == RALLY
    # QGC's rally version 3 says each point's altitude frame
    v3 = {"version": 3, "points": [{"coordinate": [-35.3630, 149.1650, 600.0], "frame": 0}]}
    _, _, rally3 = load_plan_or_wpl(_write(tmp_path / "v3.plan", _plan_text(
        [_simple(16, [0, 1, 0, 0, -35.36, 149.16, 5])], rallyPoints=v3)))
    assert rally3 == (RallyPoint(-35.3630, 149.1650, 600.0, 0),)
    assert json.loads(format_plan(Plan(Mission(), rally=rally3)))["rallyPoints"]["version"] == 3


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_save_by_extension_never_drops_a_fence_silently(tmp_path):
    mission = load_wpl(REPO / "missions" / "square.txt")
    assert save_plan_or_wpl(tmp_path / "a.txt", mission) == "wpl"
    assert load_wpl(tmp_path / "a.txt").items == mission.items
    assert save_plan_or_wpl(tmp_path / "a.plan", mission, FENCE, RALLY) == "plan"
    with pytest.raises(ValueError, match="holds only the mission.*4 fence shapes and 2 rally points: save to a .plan"):
        save_plan_or_wpl(tmp_path / "b.txt", mission, FENCE, RALLY)
    assert not (tmp_path / "b.txt").exists()
    m, fence, rally = load_plan_or_wpl(tmp_path / "a.txt")  # WPL: chosen by content, no fence
    assert m.items == mission.items and len(fence) == 0 and rally == ()
    with pytest.raises(ValueError, match="nothere.plan: mission file not found"):
        load_plan_or_wpl(tmp_path / "nothere.plan")


def test_shipped_missions_are_found_and_packaged():
    folder = quadsim.missions_dir()
    assert (folder / "square.txt").is_file() and quadsim.shipped_mission("square.plan").is_file()
    assert load_wpl(quadsim.shipped_mission("square.txt")).items == load_wpl(REPO / "missions" / "square.txt").items
    with pytest.raises(FileNotFoundError, match=r"no shipped mission 'nope.txt'.*square.txt"):
        quadsim.shipped_mission("nope.txt")
    # the wheel installs every shipped mission under share/quadsim/missions (pyproject data-files)
    pytest.importorskip("setuptools")
    from setuptools.config.pyprojecttoml import read_configuration

    with pytest.warns(Warning):  # setuptools flags data-files as a beta pyproject feature
        config = read_configuration(REPO / "pyproject.toml")
    data = dict(config["tool"]["setuptools"]["data-files"])
    shipped = sorted(p.name for p in (REPO / "missions").iterdir() if p.suffix in (".txt", ".plan"))
    assert sorted(Path(f).name for f in data["share/quadsim/missions"]) == shipped
    assert "square.plan" in shipped


# --- end to end: a real vehicle ---------------------------------------------------------------------------


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.e2e
def test_fly_the_shipped_square_plan(tmp_path, capsys):
    code = cli.main(["fly", str(REPO / "missions" / "square.plan"), "--speedup", "50", "--out", str(tmp_path),
                     "--timeout", "200"])
    out = capsys.readouterr().out
    assert code == 0, out
    assert "uploaded 6 mission items from" in out and "square.plan: completed" in out
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["completed"] and summary["all_waypoints_reached"] and summary["notes"] == []
    assert summary["max_error_m"] < 1.5


@pytest.mark.e2e
def test_vehicle_upload_download_file_round_trip(tmp_path):
    from quadsim.gcs import PlanWarning
    from quadsim.launcher import VehicleProcesses

    port = _free_udp_port()
    fenced = tmp_path / "fenced.plan"
    original = load_wpl(REPO / "missions" / "survey.txt")  # DO_CHANGE_SPEED, 13 items
    save_plan(Plan(original, FENCE, RALLY), fenced)
    with VehicleProcesses(None, 20.0, default_links=False, out=[f"udpout:127.0.0.1:{port}"],
                          log=tmp_path / "logs") as procs:
        gcs = procs.gcs
        gcs.wait_ready(procs.ready_timeout)
        result = gcs.upload_plan(fenced)
        assert result.mission_items == 13
        for what, n, want in (("geofence", result.fence_items, 9), ("rally points", result.rally_items, 2)):
            # Either the vehicle keeps it (FENCE / RALLY support) or it says no, and we say so.
            assert n == want or any(f"refused the {what}" in r for r in result.refused), result
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            gcs.upload_mission(fenced)  # the fixture's helper: one PlanWarning per refused part, never silence
        assert [(w.category, str(w.message)) for w in caught] == [(PlanWarning, r) for r in result.refused]
        got = gcs.download_plan()
        assert got.mission.items == original.items
        assert got.home is not None and abs(got.home[0] - -35.363261) < 1e-6
        if result.fence_items:
            assert got.fence == FENCE
        if result.rally_items:
            assert got.rally == RALLY
        # quad-sim download, through the vehicle's extra link, to both formats
        for name in ("saved.plan", "saved.txt"):
            args = ["download", str(tmp_path / name), "--connect", f"udpin:127.0.0.1:{port}"]
            code = cli.main(args)
            if name == "saved.txt" and (result.fence_items or result.rally_items):
                assert code == 2  # a WPL file cannot hold them: refused, not dropped
                continue
            assert code == 0
            assert load_plan_or_wpl(tmp_path / name)[0].items == original.items
    doc = json.loads((tmp_path / "saved.plan").read_text())
    assert doc["mission"]["plannedHomePosition"][:2] == pytest.approx([-35.363261, 149.16523], abs=1e-6)


def test_wpl_written_from_a_plan_loads_in_the_vehicle_loader(tmp_path):
    plan = load_plan(REPO / "missions" / "square.plan")
    save_wpl(plan.mission, tmp_path / "sq.txt")
    assert load_wpl(tmp_path / "sq.txt").items == plan.mission.items
    assert all(isinstance(it, MissionItem) for it in plan.mission.items)
