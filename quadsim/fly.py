"""``quad-sim fly``: fly a mission file on a fresh simulated vehicle, as a ground station, and report.

``fly_mission`` starts the simulator and the autopilot (``quadsim.launcher``), talks to the
autopilot only over MAVLink (``quadsim.gcs``): uploads the mission, switches to MISSION and arms
(PX4 style: arming on the ground in MISSION mode starts the mission), follows the progress, and
ends when the mission is complete and the vehicle has landed and disarmed (missions without a
landing end at mission complete), or at the time-out in simulated seconds. It then writes into
the output folder:

- ``track.csv``: the flown track (LOCAL_POSITION_NED) with the active item and tracking error,
- ``path.png``: planned against flown path, top view and altitude,
- ``summary.json``: the ``FlightSummary``,
- ``flight.tlog``: the telemetry log, for MAVExplorer / MAVProxy (``mavlogdump.py flight.tlog``).

The tracking error of a track sample is its distance from the straight planned path of the item
that was active then (from the previous item's target to this item's target: the legs the
vehicle flies for it, e.g. climb-then-go for a first waypoint on the ground, or climb, go home,
descend for a return). The planned path is computed here, by the ground station, from the file
and the vehicle's parameters (NAV_ACC_RAD, MIS_TAKEOFF_ALT, RTL_RETURN_ALT); which item was
active comes from the vehicle's MISSION_CURRENT messages.
"""

from __future__ import annotations

import contextlib
import csv
import json
import math
import sys
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np
from matplotlib.figure import Figure
from pymavlink.dialects.v20 import common as mavlink
from matplotlib.patches import Circle

from autopilot.mission import (
    CMD_NAV_LAND,
    CMD_NAV_LOITER_TIME,
    CMD_NAV_LOITER_UNLIM,
    CMD_NAV_RETURN_TO_LAUNCH,
    CMD_NAV_TAKEOFF,
    CMD_NAV_WAYPOINT,
    MissionItem,
    item_position_ned,
)
from quadsim.gcs import GcsError, GroundStation, ParamError, VehicleTimeout
from quadsim.planfile import load_plan_or_wpl
from quadsim.launcher import VehicleProcesses, VehicleStartError
from quadcore.frames import GeoOrigin

DEFAULT_OUT = Path("out/fly")
EVALUATED_ONLY_OFF = ("ATTITUDE", "ATTITUDE_QUATERNION", "GLOBAL_POSITION_INT", "GPS_RAW_INT", "VFR_HUD",
                      "POSITION_TARGET_LOCAL_NED", "HIGHRES_IMU", "SCALED_PRESSURE", "ESTIMATOR_STATUS",
                      "BATTERY_STATUS")
"""The streams ``telemetry="evaluated"`` turns off: the flight's evaluation reads none of them (it reads
the track, the mission progress, the landed state, the health, home and the texts)."""
TRACK_RATE_HZ = 25.0
"""LOCAL_POSITION_NED rate asked of the vehicle (simulated time), for a dense track."""
_NAV_COMMANDS = {CMD_NAV_WAYPOINT, CMD_NAV_LOITER_UNLIM, CMD_NAV_LOITER_TIME, CMD_NAV_RETURN_TO_LAUNCH,
                 CMD_NAV_LAND, CMD_NAV_TAKEOFF}
_RADIUS_COMMANDS = {CMD_NAV_WAYPOINT, CMD_NAV_LOITER_TIME, CMD_NAV_LOITER_UNLIM}
_COMMAND_NAMES = {CMD_NAV_WAYPOINT: "WAYPOINT", CMD_NAV_LOITER_UNLIM: "LOITER_UNLIM", CMD_NAV_LOITER_TIME: "LOITER_TIME",
                  CMD_NAV_RETURN_TO_LAUNCH: "RETURN_TO_LAUNCH", CMD_NAV_LAND: "LAND", CMD_NAV_TAKEOFF: "TAKEOFF"}


class FlyError(RuntimeError):
    """The flight could not be set up (vehicle did not start, mission refused, ...)."""


# --- the plan: pure geometry -----------------------------------------------------------------------


@dataclass(frozen=True)
class PlannedItem:
    """One navigation item of the mission as the ground station expects it to be flown."""

    seq: int
    command: int
    target: tuple[float, float, float]
    """Where the item ends, NED m about the origin."""
    legs: tuple[tuple[tuple[float, float, float], tuple[float, float, float]], ...]
    """Straight segments (start, end) flown for this item, NED m."""
    acceptance_radius: float
    """Radius of the sphere around ``target`` that counts as reached, m; NaN if the item has none."""


@dataclass(frozen=True)
class VehicleSettings:
    """The vehicle parameters the plan depends on."""

    acceptance_radius: float = 1.0
    """NAV_ACC_RAD, m (the radius of waypoints that give none)."""
    takeoff_alt: float = 2.5
    """MIS_TAKEOFF_ALT, m above home."""
    rtl_alt: float = 10.0
    """RTL_RETURN_ALT, m above home."""


def plan_mission(items: Sequence[MissionItem], origin: GeoOrigin, start: Sequence[float],
                 settings: VehicleSettings = VehicleSettings()) -> tuple[PlannedItem, ...]:
    """The straight legs of each navigation item, starting on the ground at ``start`` (NED m).

    Mirrors PX4's multicopter behaviour: a first item that is not a take-off is preceded by a
    vertical climb (to the larger of MIS_TAKEOFF_ALT and its altitude); a take-off climbs
    vertically; a landing flies over the point, then descends; a return climbs to RTL_RETURN_ALT,
    flies home and lands. Coordinates an item leaves to the vehicle ("here") are taken from the
    previous point. DO_JUMP loops are not unrolled here; ``tracking_errors`` measures a jumped-to
    item against the line from where the vehicle came.
    """
    prev = np.asarray(start, dtype=float)
    on_ground = True
    planned: list[PlannedItem] = []
    for item in items:
        if item.command not in _NAV_COMMANDS:
            continue
        legs: list[tuple[np.ndarray, np.ndarray]] = []
        if item.command == CMD_NAV_RETURN_TO_LAUNCH:
            up = np.array([prev[0], prev[1], min(prev[2], -settings.rtl_alt)])
            home_up = np.array([0.0, 0.0, up[2]])
            points = [up, home_up, np.array([0.0, 0.0, 0.0])]
        else:
            ned = item_position_ned(item, origin)
            target = np.where(np.isnan(ned), prev, ned) if ned is not None else prev.copy()
            if item.command == CMD_NAV_TAKEOFF:
                alt = -target[2] if -target[2] > 0.2 else settings.takeoff_alt
                points = [np.array([prev[0], prev[1], -alt])]
            elif item.command == CMD_NAV_LAND:
                ground = 0.0 if ned is None or math.isnan(ned[2]) else ned[2]
                over = np.array([target[0], target[1], min(prev[2], -1.0)])
                points = ([over] if np.hypot(*(over[:2] - prev[:2])) > settings.acceptance_radius else []) + [
                    np.array([target[0], target[1], ground])]
            else:
                points = [target]
                if on_ground:
                    climb = max(settings.takeoff_alt, -target[2])
                    points.insert(0, np.array([prev[0], prev[1], -climb]))
        for p in points:
            legs.append((prev, p))
            prev = p
        on_ground = item.command in (CMD_NAV_LAND, CMD_NAV_RETURN_TO_LAUNCH)
        radius = math.nan
        if item.command in _RADIUS_COMMANDS:
            radius = item.param2 if item.command == CMD_NAV_WAYPOINT and item.param2 > 0 else settings.acceptance_radius
        planned.append(PlannedItem(
            seq=item.seq, command=item.command, target=_tup(prev),
            legs=tuple((_tup(a), _tup(b)) for a, b in legs), acceptance_radius=float(radius)))
    return tuple(planned)


def _tup(v: np.ndarray) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


def planned_polyline(plan: Sequence[PlannedItem]) -> np.ndarray:
    """The planned path as an (n, 3) array of NED points: the first leg's start, then every leg's end."""
    points = [plan[0].legs[0][0]] if plan and plan[0].legs else []
    for item in plan:
        points.extend(b for _, b in item.legs)
    return np.array(points, dtype=float).reshape(-1, 3)


def point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances of points ``p`` (n, 3) from the segment a-b (3,)."""
    p = np.atleast_2d(p)
    ab = b - a
    denom = float(ab @ ab)
    if denom == 0.0:
        return np.linalg.norm(p - a, axis=1)
    s = np.clip((p - a) @ ab / denom, 0.0, 1.0)
    return np.linalg.norm(p - (a + s[:, None] * ab), axis=1)


def active_items(times: np.ndarray, timeline: Sequence[tuple[float, str, int]],
                 plan: Sequence[PlannedItem], all_seqs: Sequence[int]) -> np.ndarray:
    """For each time, the index in ``plan`` of the item the vehicle was flying (-1 before any).

    The vehicle's current item comes from the "current" entries of the ground station's timeline;
    a non-navigation item counts as the next navigation item after it.
    """
    nav_index = {it.seq: i for i, it in enumerate(plan)}
    index_of_seq: dict[int, int] = {}
    for seq in sorted(set(all_seqs) | set(nav_index)):
        later = [i for s, i in nav_index.items() if s >= seq]
        index_of_seq[seq] = min(later) if later else -1
    changes = [(t, index_of_seq.get(v, -1)) for t, kind, v in timeline if kind == "current"]
    out = np.full(len(times), -1, dtype=int)
    if not changes:
        return out
    t_change = np.array([c[0] for c in changes])
    idx = np.array([c[1] for c in changes])
    k = np.searchsorted(t_change, times, side="right") - 1
    ok = k >= 0
    out[ok] = idx[k[ok]]
    return out


def tracking_errors(points: np.ndarray, active: np.ndarray, plan: Sequence[PlannedItem]) -> np.ndarray:
    """Distance (m) of each point from the legs of its active item; NaN where none is active.

    An item reached by a DO_JUMP (not from the item before it in the plan) is measured against
    the straight line from the item the vehicle came from, which is what it flies.
    """
    err = np.full(len(points), np.nan)
    if len(points) == 0:
        return err
    starts = np.flatnonzero(np.r_[True, active[1:] != active[:-1]])
    ends = np.r_[starts[1:], len(active)]
    prev = -1
    for a, b in zip(starts, ends):
        i = int(active[a])
        if i < 0 or not plan[i].legs:
            prev = i if i >= 0 else prev
            continue
        legs = plan[i].legs
        if prev >= 0 and i != prev + 1:
            legs = ((plan[prev].target, plan[i].target),)
        err[a:b] = np.min([point_segment_distance(points[a:b], np.array(p), np.array(q)) for p, q in legs], axis=0)
        prev = i
    return err


def closest_approach(times: np.ndarray, points: np.ndarray, target: np.ndarray, t0: float, t1: float) -> float:
    """Smallest distance (m) between ``target`` and the track, linearly interpolated, within [t0, t1]."""
    mask = (times >= t0) & (times <= t1)
    idx = np.nonzero(mask)[0]
    if len(idx) == 0:
        return math.nan
    # Include the samples just outside the window so the segments crossing its ends count.
    lo, hi = max(idx[0] - 1, 0), min(idx[-1] + 1, len(points) - 1)
    seg = points[lo:hi + 1]
    if len(seg) == 1:
        return float(np.linalg.norm(seg[0] - target))
    return float(min(point_segment_distance(target, a, b)[0] for a, b in zip(seg[:-1], seg[1:])))


def path_length(points: np.ndarray) -> float:
    """Length of the polyline through ``points`` (n, 3), m."""
    if len(points) < 2:
        return 0.0
    return float(np.sum(np.linalg.norm(np.diff(points, axis=0), axis=1)))


# --- results -----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class WaypointResult:
    """How one navigation item went."""

    seq: int
    command: int
    target_ned: tuple[float, float, float]
    """Planned end point, NED m."""
    acceptance_radius_m: float
    """NaN for items without an acceptance sphere (take-off, land, return)."""
    reached: bool
    """The vehicle reported MISSION_ITEM_REACHED for it."""
    reached_at_s: float | None
    """Simulated time of the first MISSION_ITEM_REACHED, s."""
    closest_m: float
    """Closest approach of the flown track to the target while the item was active, m."""

    @property
    def within_radius(self) -> bool:
        """Reached, and (if it has an acceptance radius) the track came within it."""
        if not self.reached:
            return False
        return math.isnan(self.acceptance_radius_m) or self.closest_m <= self.acceptance_radius_m

    @property
    def name(self) -> str:
        return _COMMAND_NAMES.get(self.command, f"CMD {self.command}")


@dataclass(frozen=True)
class FlightSummary:
    """The outcome of one mission flight."""

    mission: str
    completed: bool
    """Mission complete (and, if it lands, landed and disarmed) before the time-out."""
    reason: str
    """Why not completed ("" if completed)."""
    instance: int
    seed: int
    speedup: float
    params: tuple[tuple[str, float], ...]
    """Parameters set before the flight, as the vehicle applied them."""
    start_s: float
    """Simulated time of arming, s."""
    end_s: float
    """Simulated time of landing (else the end of the flight), s."""
    flight_time_s: float
    distance_m: float
    """Length of the flown track between start and end, m."""
    max_error_m: float
    """Largest distance from the planned path, m (NaN without samples)."""
    rms_error_m: float
    """Root mean square distance from the planned path, m."""
    waypoints: tuple[WaypointResult, ...]
    planned_path: tuple[tuple[float, float, float], ...]
    """The planned polyline, NED m."""
    out_dir: str
    wall_time_s: float = 0.0
    flight_wall_s: float = 0.0
    """Wall seconds from the mission start to its end (flight_time_s / flight_wall_s = real-time factor)."""
    statustexts: tuple[str, ...] = field(default=())
    notes: tuple[str, ...] = field(default=())
    """What did not go as the file asked but did not stop the flight (e.g. a geofence the vehicle refused)."""
    vehicle_wall_s: float = 0.0
    """Wall seconds spent starting (or resetting) and stopping (or pausing) the vehicle's processes."""

    @property
    def all_waypoints_reached(self) -> bool:
        return bool(self.waypoints) and all(w.reached for w in self.waypoints)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dictionary (NaN becomes null)."""
        d = asdict(self)
        d["params"] = dict(self.params)
        d["all_waypoints_reached"] = self.all_waypoints_reached
        for w, wd in zip(self.waypoints, d["waypoints"]):
            wd["within_radius"] = w.within_radius
            wd["name"] = w.name
        return _json_safe(d)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "FlightSummary":
        """Inverse of ``to_dict``."""
        def f(v: Any) -> float:
            return math.nan if v is None else float(v)

        wps = tuple(
            WaypointResult(int(w["seq"]), int(w["command"]), tuple(f(c) for c in w["target_ned"]),
                           f(w["acceptance_radius_m"]), bool(w["reached"]),
                           None if w["reached_at_s"] is None else float(w["reached_at_s"]), f(w["closest_m"]))
            for w in d["waypoints"])
        return cls(
            mission=d["mission"], completed=bool(d["completed"]), reason=d["reason"], instance=int(d["instance"]),
            seed=int(d["seed"]), speedup=float(d["speedup"]),
            params=tuple((k, float(v)) for k, v in d["params"].items()),
            start_s=f(d["start_s"]), end_s=f(d["end_s"]), flight_time_s=f(d["flight_time_s"]),
            distance_m=f(d["distance_m"]), max_error_m=f(d["max_error_m"]), rms_error_m=f(d["rms_error_m"]),
            waypoints=wps, planned_path=tuple(tuple(f(c) for c in p) for p in d["planned_path"]),
            out_dir=d["out_dir"], wall_time_s=float(d.get("wall_time_s", 0.0)),
            flight_wall_s=float(d.get("flight_wall_s", 0.0)),
            statustexts=tuple(d.get("statustexts", ())), notes=tuple(d.get("notes", ())),
            vehicle_wall_s=float(d.get("vehicle_wall_s", 0.0)),
        )


def _json_safe(v: Any) -> Any:
    if isinstance(v, float):
        return None if not math.isfinite(v) else v
    if isinstance(v, dict):
        return {k: _json_safe(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_json_safe(x) for x in v]
    return v


def analyse(
    track: np.ndarray,
    timeline: Sequence[tuple[float, str, int]],
    reached: Sequence[tuple[int, float]],
    items: Sequence[MissionItem],
    plan: Sequence[PlannedItem],
    start_s: float,
    end_s: float,
) -> tuple[dict[str, Any], np.ndarray, np.ndarray]:
    """Flight figures from a track (n, >=4: t, north, east, down, ...) between ``start_s`` and ``end_s``.

    Returns (figures for FlightSummary, active plan index per sample, tracking error per sample).
    """
    t = track[:, 0]
    pts = track[:, 1:4]
    active = active_items(t, timeline, plan, [it.seq for it in items])
    in_flight = (t >= start_s) & (t <= end_s)
    active = np.where(in_flight, active, -1)
    err = tracking_errors(pts, active, plan)
    valid = err[~np.isnan(err)]
    first_reached: dict[int, float] = {}
    for seq, tr in reached:
        first_reached.setdefault(seq, tr)
    became_current: dict[int, float] = {}
    for tc, kind, v in timeline:
        if kind == "current":
            became_current.setdefault(v, tc)
    results = []
    prev_end = start_s
    for it in plan:
        t0 = min(became_current.get(it.seq, prev_end), prev_end)
        t1 = first_reached.get(it.seq, end_s)
        closest = closest_approach(t, pts, np.array(it.target), t0, t1)
        results.append(WaypointResult(it.seq, it.command, it.target, it.acceptance_radius, it.seq in first_reached,
                                      first_reached.get(it.seq), closest))
        prev_end = t1 if it.seq in first_reached else prev_end
    figures = dict(
        start_s=start_s,
        end_s=end_s,
        flight_time_s=max(end_s - start_s, 0.0),
        distance_m=path_length(pts[in_flight]),
        max_error_m=float(valid.max()) if len(valid) else math.nan,
        rms_error_m=float(np.sqrt(np.mean(valid**2))) if len(valid) else math.nan,
        waypoints=tuple(results),
    )
    return figures, active, err


# --- output files ---------------------------------------------------------------------------------------


def write_track_csv(path: Path, track: np.ndarray, active: np.ndarray, err: np.ndarray,
                    plan: Sequence[PlannedItem]) -> None:
    """track.csv: one row per LOCAL_POSITION_NED sample."""
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t_s", "north_m", "east_m", "down_m", "vn_m_s", "ve_m_s", "vd_m_s", "item_seq", "error_m"])
        for row, a, e in zip(track, active, err):
            vel = [f"{v:.4f}" for v in row[4:7]] if len(row) >= 7 else ["", "", ""]
            w.writerow([f"{row[0]:.3f}", f"{row[1]:.4f}", f"{row[2]:.4f}", f"{row[3]:.4f}", *vel,
                        plan[a].seq if a >= 0 else "", "" if math.isnan(e) else f"{e:.4f}"])


def plot_path(path: Path, planned: np.ndarray, waypoints: Sequence[WaypointResult], track: np.ndarray,
              title: str) -> Path:
    """path.png: planned (dashed) vs flown (solid) path from above (east right, north up) and altitude vs time."""
    # Fixed margins, not a layout engine, and a fixed legend corner, not "best": a campaign draws one
    # plot a run, and those two searches were most of its 0.5 s.
    fig = Figure(figsize=(12, 5.5))
    fig.subplots_adjust(left=0.06, right=0.985, bottom=0.1, top=0.86, wspace=0.2)
    top, alt = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1.1, 1]})
    if len(planned):
        top.plot(planned[:, 1], planned[:, 0], "k--", lw=1.0, label="planned")
    if len(track):
        top.plot(track[:, 2], track[:, 1], color="tab:blue", lw=1.3, label="flown")
    for w in waypoints:
        n, e, _ = w.target_ned
        colour = "tab:green" if w.within_radius else "tab:red"
        top.plot(e, n, "s", ms=7, mec="k", mfc=colour, zorder=5)
        if math.isfinite(w.acceptance_radius_m):
            top.add_patch(Circle((e, n), w.acceptance_radius_m, fill=False, ls=":", color="grey"))
        top.annotate(str(w.seq), (e, n), textcoords="offset points", xytext=(6, 6), fontsize=8)
    top.set_xlabel("east (m)")
    top.set_ylabel("north (m)")
    top.set_aspect("equal", adjustable="datalim")
    top.grid(True, alpha=0.3)
    top.legend(loc="upper right", fontsize=8)
    top.set_title("top view")
    if len(track):
        alt.plot(track[:, 0], -track[:, 3], color="tab:blue", lw=1.3, label="flown")
    for w in waypoints:
        if w.reached_at_s is not None:
            alt.plot(w.reached_at_s, -w.target_ned[2], "s", ms=6, mec="k", mfc="w", zorder=5)
            alt.annotate(str(w.seq), (w.reached_at_s, -w.target_ned[2]), textcoords="offset points", xytext=(4, 4),
                         fontsize=8)
    alt.set_xlabel("simulated time (s)")
    alt.set_ylabel("altitude above home (m)")
    alt.grid(True, alpha=0.3)
    alt.set_title("altitude (squares: planned, where each item was reached)")
    fig.suptitle(title)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    return path


def format_summary(s: FlightSummary) -> str:
    """The summary as the console shows it."""
    state = "completed" if s.completed else f"NOT completed: {s.reason}"
    lines = [
        f"mission {s.mission}: {state}",
        f"  flight time      {s.flight_time_s:8.1f} s (simulated)",
        f"  distance flown   {s.distance_m:8.1f} m",
        f"  tracking error   max {s.max_error_m:.2f} m, RMS {s.rms_error_m:.2f} m (from the planned straight legs)",
        "  items:",
    ]
    for w in s.waypoints:
        radius = f"radius {w.acceptance_radius_m:.2f} m" if math.isfinite(w.acceptance_radius_m) else "no radius"
        when = f"reached at {w.reached_at_s:7.1f} s" if w.reached_at_s is not None else "NOT reached        "
        ok = "ok" if w.within_radius else "MISSED"
        lines.append(f"    {w.seq:3d} {w.name:<16} {when}  closest {w.closest_m:6.2f} m ({radius})  {ok}")
    for name, value in s.params:
        lines.append(f"  param {name} = {value:g}")
    for note in s.notes:
        lines.append(f"  WARNING: {note}")
    lines.append(f"  files in {s.out_dir}: track.csv path.png summary.json flight.tlog")
    return "\n".join(lines)


# --- the flight ------------------------------------------------------------------------------------------


def _read_settings(gcs: GroundStation) -> VehicleSettings:
    defaults = VehicleSettings()
    values = {}
    for field_name, param in (("acceptance_radius", "NAV_ACC_RAD"), ("takeoff_alt", "MIS_TAKEOFF_ALT"),
                              ("rtl_alt", "RTL_RETURN_ALT")):
        try:
            values[field_name] = gcs.get_param(param)
        except ParamError:
            values[field_name] = getattr(defaults, field_name)
    return VehicleSettings(**values)


def _interp_position(track: np.ndarray, t: float) -> np.ndarray:
    return np.array([np.interp(t, track[:, 0], track[:, k]) for k in (1, 2, 3)])


DEFAULT_ARM_AT_S = 15.0
"""``quad-sim fly`` arms at this simulated second: the estimator has converged by then (about 11 s:
0.5 s of alignment, then EKF2_REQ_GPS_H = 10 s of good GPS), and the flight starts at one instant."""


def fly_mission(
    mission_path: str | Path,
    speedup: float = 10.0,
    instance: int | None = None,
    out_dir: str | Path = DEFAULT_OUT,
    scenario: str | Path | None = None,
    seed: int = 0,
    timeout: float = 600.0,
    *,
    params: Mapping[str, float] | None = None,
    home: str | None = None,
    default_links: bool = False,
    out: Sequence[str] = (),
    log: Callable[[str], None] | None = print,
    plot: bool = True,
    autopilot: str = "px4",
    arm_at: float = DEFAULT_ARM_AT_S,
    vehicle: VehicleProcesses | None = None,
    telemetry: str = "full",
) -> FlightSummary:
    """Fly the mission file (QGC WPL 110 or QGC .plan) on a new vehicle and return its FlightSummary.

    The files go to ``out_dir``. A .plan's geofence and rally points are uploaded after the
    mission; if the vehicle refuses them the flight goes on with the mission only, and the
    refusal is printed and kept in ``FlightSummary.notes``.

    ``timeout``: simulated seconds from arming. ``params``: vehicle parameters to set before the
    upload (e.g. SIM_WIND_SPD). ``default_links``: keep the autopilot's links to 14550 / 14540+N
    (to watch the flight in QGroundControl); ``out``: more links. ``log``: where progress lines go
    (None: silent). ``arm_at``: the simulated second at which the vehicle arms: the simulator holds
    there until the ground station has armed, so the same seed gives the same flight in every run
    and at any speed-up (0: arm as soon as the pre-arm checks pass). Raises FlyError (or ValueError for bad arguments) when the flight cannot be
    set up; a flight that does not finish returns a summary with ``completed=False``.

    ``vehicle``: fly on this started, resettable pair (``VehicleProcesses(resettable=True)``,
    started with this speed-up, ``home``, ``autopilot``, links and ``hold_at=arm_at``) instead of
    a new one: it is ``reset`` to ``seed`` and ``scenario`` first, which flies bit for bit as a
    new pair, and left running afterwards (its logs of this flight are copied to ``logs/``).

    ``telemetry``: "full" keeps the vehicle's streams (the tlog has everything a ground station
    shows); "evaluated" turns off the streams the evaluation does not read (``EVALUATED_ONLY_OFF``),
    as campaigns do: on a busy machine every message costs the vehicle and this ground station.
    """
    if telemetry not in ("full", "evaluated"):
        raise ValueError(f"telemetry must be 'full' or 'evaluated', got {telemetry!r}")
    say_lock = threading.Lock()  # the ground station's receiver thread reports STATUSTEXTs too

    def say(text: str) -> None:
        if log is not None:
            with say_lock:
                log(text)

    mission_path = Path(mission_path)
    # The whole file is checked (a plan's fence and rally points too) before anything starts.
    items = load_plan_or_wpl(mission_path)[0].items  # ValueError with file and line or item
    if not items:
        raise ValueError(f"{mission_path}: the mission has no items")
    if not (math.isfinite(timeout) and timeout > 0):
        raise ValueError(f"timeout must be a positive number of simulated seconds, got {timeout!r}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    wall0 = time.monotonic()
    lands = any(it.command in (CMD_NAV_LAND, CMD_NAV_RETURN_TO_LAUNCH) for it in items)

    def on_text(t: float, severity: int, text: str) -> None:
        say(f"[{t:7.1f} s] vehicle: {text}")

    if vehicle is None:
        procs = VehicleProcesses(instance, speedup, home=home, seed=seed, scenario=scenario, out=out,
                                 default_links=default_links, log=out_dir / "logs", tlog=out_dir / "flight.tlog",
                                 on_statustext=on_text, autopilot=autopilot, hold_at=arm_at)
    else:
        procs = vehicle
        asked = (float(speedup), home, autopilot, bool(default_links), list(out), float(arm_at))
        have = (procs.speedup, procs._home_arg, procs.autopilot, procs.default_links, procs.out, procs.hold_at)
        if asked != have:
            raise ValueError(f"the vehicle was started with (speedup, home, autopilot, default_links, out, hold_at) "
                             f"= {have}, the flight asks for {asked}")
    applied: list[tuple[str, float]] = []
    completed, reason = False, ""
    lifecycle0 = procs.lifecycle_wall_s
    try:
        if vehicle is None:
            procs.start()
        else:
            vehicle.reset(seed, scenario, tlog=out_dir / "flight.tlog", on_statustext=on_text)
    except VehicleStartError as exc:
        raise FlyError(str(exc)) from exc
    with procs if vehicle is None else contextlib.nullcontext(procs):
        gcs = procs.gcs
        assert gcs is not None
        try:
            gcs.wait_ready(procs.ready_timeout)
        except GcsError as exc:
            raise FlyError(f"vehicle {procs.sysid} is not ready: {exc}") from exc
        say(f"vehicle {procs.sysid} (instance {procs.instance}) ready, speed-up {speedup:g}")
        gcs.set_message_interval(32, TRACK_RATE_HZ)  # LOCAL_POSITION_NED; the default rate also works
        if telemetry == "evaluated":  # as a ground station sets the rates it needs (MAVSDK per plugin)
            for name in EVALUATED_ONLY_OFF:
                gcs.set_message_interval(getattr(mavlink, f"MAVLINK_MSG_ID_{name}"), 0.0)
        try:
            for name, value in (params or {}).items():
                applied.append((name, gcs.set_param(name, value)))
            settings = _read_settings(gcs)
            uploaded = gcs.upload_plan(mission_path)
        except GcsError as exc:
            raise FlyError(str(exc)) from exc
        extra = "".join(f", {k} {what}" for k, what in ((uploaded.fence_items, "geofence items"),
                                                         (uploaded.rally_items, "rally points")) if k)
        say(f"uploaded {uploaded.mission_items} mission items{extra} from {mission_path}")
        for problem in uploaded.refused:
            say(f"WARNING: {problem}")
        origin = gcs.origin() or procs.home
        try:
            if arm_at > 0.0:
                gcs.wait_ready_to_arm(arm_at)
                gcs.wait_held(arm_at)
        except GcsError as exc:
            raise FlyError(f"cannot start the mission: {exc}") from exc
        # Where the flight starts: taken at the held instant, so the plan (and every tracking error)
        # is the same in every run of a seed, however fast the vehicle came up on the wall clock.
        start_ned = gcs.position_ned()
        plan = plan_mission(items, origin, start_ned, settings)
        targets = {p.seq: np.array(p.target) for p in plan}
        try:
            gcs.start_mission()
            if arm_at > 0.0:
                gcs.release_hold()
        except GcsError as exc:
            raise FlyError(f"cannot start the mission: {exc}") from exc
        start_s = next((t for t, kind, v in reversed(gcs.timeline) if kind == "armed" and v == 1), gcs.sim_time())
        say(f"[{start_s:7.1f} s] armed in MISSION mode, mission started")
        flight_wall0 = time.monotonic()

        def finished() -> bool:
            if not gcs.mission_complete():
                return False
            return not lands or (gcs.landed_state == 1 and not gcs.armed)

        shown = 0
        try:
            while True:
                gcs.wait_until(lambda: finished() or len(gcs.reached) > shown,
                               max(start_s + timeout - gcs.sim_time(), 0.0), "mission")
                track = gcs.track_with_velocity()
                for seq, t in gcs.reached[shown:]:
                    if seq in targets:
                        d = float(np.linalg.norm(_interp_position(track, t) - targets[seq]))
                        say(f"[{t:7.1f} s] item {seq} {_COMMAND_NAMES[items[seq].command]} reached, "
                            f"{d:.2f} m from its target")
                    shown += 1
                    upcoming = [p for p in plan if p.seq > seq]
                    if upcoming and seq in targets:
                        nxt = upcoming[0]
                        d = float(np.linalg.norm(track[-1, 1:4] - np.array(nxt.target)))
                        say(f"[{gcs.sim_time():7.1f} s] next: item {nxt.seq} {_COMMAND_NAMES[nxt.command]}, "
                            f"{d:.1f} m away")
                if finished():
                    completed = True
                    break
        except VehicleTimeout as exc:
            reason = str(exc)
        except GcsError as exc:  # a vehicle process ended during the flight
            reason = str(exc)
        end_wall_sim = gcs.sim_time()
        flight_wall = time.monotonic() - flight_wall0
        track = gcs.track_with_velocity()
        timeline = gcs.timeline
        reached = gcs.reached
        texts = tuple(f"{t:.1f} s: {text}" for t, _, text in gcs.statustexts)
        if vehicle is not None:
            vehicle.pause()
            vehicle.copy_run_logs(out_dir / "logs")
    landings = [t for t, kind, v in timeline if kind == "landed" and v == 1 and t > start_s]
    end_s = landings[-1] if (completed and lands and landings) else end_wall_sim
    figures, active, err = analyse(track, timeline, reached, items, plan, start_s, end_s)
    summary = FlightSummary(
        mission=str(mission_path), completed=completed, reason=reason, instance=procs.instance, seed=seed,
        speedup=float(speedup), params=tuple(applied), planned_path=tuple(map(_tup, planned_polyline(plan))),
        out_dir=str(out_dir), wall_time_s=time.monotonic() - wall0, flight_wall_s=flight_wall, statustexts=texts,
        notes=uploaded.refused, vehicle_wall_s=procs.lifecycle_wall_s - lifecycle0,
        **figures,
    )
    write_track_csv(out_dir / "track.csv", track, active, err, plan)
    (out_dir / "summary.json").write_text(json.dumps(summary.to_dict(), indent=2) + "\n")
    if plot:
        plot_path(out_dir / "path.png", planned_polyline(plan), summary.waypoints, track[:, :4],
                  f"{mission_path.name}: max error {summary.max_error_m:.2f} m, RMS {summary.rms_error_m:.2f} m")
    return summary


def main(args: Any) -> int:
    """``quad-sim fly`` with parsed arguments: 0 if the mission completed, 1 if not, 2 on a setup error."""
    try:
        summary = fly_mission(args.mission, args.speedup, args.instance, args.out, args.scenario, args.seed,
                              args.timeout, params=dict(args.param), home=args.home,
                              default_links=args.default_links, out=args.link,
                              autopilot=getattr(args, "autopilot", "px4"), arm_at=args.arm_at)
    except (ValueError, FlyError) as exc:
        print(f"quad-sim fly: error: {exc}", file=sys.stderr)
        return 2
    print(format_summary(summary))
    return 0 if summary.completed else 1
