"""Fly a small square mission with MAVSDK (the native ``mavsdk`` 4.x binding, asyncio API).

What a MAVSDK user writes after the stock examples (``examples/mission.py``): connect, wait for the
autopilot, wait for ``health.is_global_position_ok and health.is_home_position_ok``, upload a
Mission-plugin plan (waypoints at 5 m relative altitude around home, the last one a LAND), arm,
``start_mission``, follow ``mission_progress`` to ``current == total``, then wait until the vehicle
is on the ground and disarmed.

Run as a subprocess by tests/test_clients.py. Every step prints one line ``@@ {json}`` (an event
name plus data) so the test can check what MAVSDK itself saw; MAVSDK's own log lines pass through
untouched. Exit code 0 only if every step succeeded; otherwise the last ``@@`` line has
``"event": "error"`` with the step and the reason.

    python mavsdk_mission.py --url udpin://127.0.0.1:PORT --sysid 82 [--side 10] [--alt 5] [--timeout 90]
"""

from __future__ import annotations

import argparse
import asyncio
import math
import sys
import time

from mavsdk.asyncio import Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mission import MissionAsync, MissionItem, MissionPlan
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk_common import StepFailed, emit, poll, run_as_ground_station

EARTH_M_PER_DEG = 111_319.49
"""Metres per degree of latitude (WGS-84 equatorial radius * pi / 180); plenty for a 10 m square."""


def square_plan(lat: float, lon: float, side: float, alt: float) -> list[MissionItem]:
    """Corners of a ``side`` m square north-east of (lat, lon), back home, where the vehicle lands."""
    dlat = side / EARTH_M_PER_DEG
    dlon = side / (EARTH_M_PER_DEG * math.cos(math.radians(lat)))
    corners = [(lat + dlat, lon), (lat + dlat, lon + dlon), (lat, lon + dlon), (lat, lon)]
    items = [MissionItem(latitude_deg=a, longitude_deg=o, relative_altitude_m=alt, speed_m_s=float("nan"),
                         is_fly_through=True, acceptance_radius_m=1.0) for a, o in corners]
    items[-1].vehicle_action = MissionItem.VehicleAction.LAND
    items[-1].is_fly_through = False
    return items


async def fly(args: argparse.Namespace, mavsdk: Mavsdk) -> None:
    await mavsdk.add_any_connection(args.url)
    emit("connection_added", url=args.url)

    system = await mavsdk.first_autopilot(timeout_s=args.connect_timeout)
    if system is None:
        raise StepFailed("first_autopilot", f"no autopilot seen on {args.url} within {args.connect_timeout:g} s")
    sysid = await system.get_system_id()
    emit("autopilot", sysid=sysid, autopilot=(await system.autopilot_type()).name,
         vehicle=(await system.vehicle_type()).name, connected=await system.is_connected(),
         components=await system.component_ids())
    if sysid != args.sysid:
        raise StepFailed("first_autopilot", f"system id {sysid}, expected {args.sysid}")

    telemetry = TelemetryAsync(system)
    action = ActionAsync(system)
    mission = MissionAsync(system)
    mission_raw = MissionRawAsync(system)
    param = ParamAsync(system)

    async def healthy():
        h = await telemetry.health()
        return h if h.is_global_position_ok and h.is_home_position_ok else None

    try:
        await poll("health", healthy, args.health_timeout)
    finally:
        h = await telemetry.health()
        emit("health", gyro=h.is_gyrometer_calibration_ok, accel=h.is_accelerometer_calibration_ok,
             mag=h.is_magnetometer_calibration_ok, local=h.is_local_position_ok,
             global_=h.is_global_position_ok, home=h.is_home_position_ok, armable=h.is_armable)
    home = await telemetry.home()
    pos = await telemetry.position()
    emit("home", lat=home.latitude_deg, lon=home.longitude_deg, alt=home.absolute_altitude_m)
    emit("position", lat=pos.latitude_deg, lon=pos.longitude_deg, alt=pos.absolute_altitude_m,
         rel=pos.relative_altitude_m)
    emit("state", armed=await telemetry.armed(), in_air=await telemetry.in_air(),
         mode=(await telemetry.flight_mode()).name, landed=(await telemetry.landed_state()).name)

    # parameters: an INT32 (PX4 bytewise encoding) and the REAL32 that Action's takeoff altitude
    # is stored in under PX4 (set_takeoff_altitude writes MIS_TAKEOFF_ALT with PARAM_SET)
    sys_id_param = await param.get_param_int("MAV_SYS_ID")
    alt_before = await param.get_param_float("MIS_TAKEOFF_ALT")
    await action.set_takeoff_altitude(args.alt + 0.5)
    emit("params", MAV_SYS_ID=sys_id_param, MIS_TAKEOFF_ALT_before=alt_before,
         MIS_TAKEOFF_ALT_after=await param.get_param_float("MIS_TAKEOFF_ALT"),
         takeoff_altitude=await action.get_takeoff_altitude())

    items = square_plan(home.latitude_deg, home.longitude_deg, args.side, args.alt)
    t = time.monotonic()
    await mission.upload_mission(MissionPlan(items))
    emit("uploaded", items=len(items), seconds=round(time.monotonic() - t, 3))

    raw = await mission_raw.download_mission()
    emit("downloaded", items=[[i.seq, i.frame, i.command, i.current, i.x, i.y, round(i.z, 3)] for i in raw])
    plan = await mission.download_mission()
    emit("mission_downloaded", items=[[i.latitude_deg, i.longitude_deg, round(i.relative_altitude_m, 3),
                                       i.vehicle_action.name] for i in plan.mission_items],
         sent=[[i.latitude_deg, i.longitude_deg, i.relative_altitude_m, i.vehicle_action.name] for i in items])

    await action.arm()
    emit("armed")
    await mission.start_mission()
    emit("mission_started")

    progress: list[list[int]] = []
    max_rel = -math.inf
    modes: list[str] = []
    in_air_seen = False

    async def watch_telemetry() -> None:
        nonlocal max_rel, in_air_seen
        while True:
            p = await telemetry.position()
            if math.isfinite(p.relative_altitude_m):
                max_rel = max(max_rel, p.relative_altitude_m)
            mode = (await telemetry.flight_mode()).name
            if not modes or modes[-1] != mode:
                modes.append(mode)
                emit("flight_mode", mode=mode)
            in_air_seen = in_air_seen or await telemetry.in_air()
            await asyncio.sleep(0.05)

    async def follow_progress() -> None:
        async for p in mission.subscribe_mission_progress():
            if not progress or progress[-1] != [p.current, p.total]:
                progress.append([p.current, p.total])
                emit("progress", current=p.current, total=p.total)
            if p.total > 0 and p.current >= p.total:
                return

    watcher = asyncio.create_task(watch_telemetry())
    try:
        try:
            await asyncio.wait_for(follow_progress(), args.timeout)
        except asyncio.TimeoutError:
            raise StepFailed("mission_progress", f"mission not finished within {args.timeout:g} s; "
                                                 f"progress {progress}") from None
        finished = await poll("is_mission_finished", mission.is_mission_finished, 10.0)
        emit("finished", finished=finished)

        async def on_ground():
            return not await telemetry.in_air() and not await telemetry.armed()

        await poll("landed_and_disarmed", on_ground, args.timeout)
    finally:
        watcher.cancel()
        pos = await telemetry.position()
        emit("summary", progress=progress, max_rel_alt=max_rel, modes=modes, in_air_seen=in_air_seen,
             final_lat=pos.latitude_deg, final_lon=pos.longitude_deg, final_rel=pos.relative_altitude_m,
             armed=await telemetry.armed(), in_air=await telemetry.in_air(),
             landed=(await telemetry.landed_state()).name)
    emit("done")


async def main_async(args: argparse.Namespace) -> int:
    async def announce_and_fly(mavsdk: Mavsdk) -> None:
        emit("mavsdk", version=await mavsdk.version())
        await fly(args, mavsdk)

    return await run_as_ground_station(announce_and_fly)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--url", required=True, help="MAVSDK connection URL, e.g. udpin://127.0.0.1:14540")
    parser.add_argument("--sysid", type=int, required=True, help="expected system id of the vehicle")
    parser.add_argument("--side", type=float, default=10.0, help="side of the square, m")
    parser.add_argument("--alt", type=float, default=5.0, help="altitude above home, m")
    parser.add_argument("--connect-timeout", type=float, default=30.0, help="wall s to see the autopilot")
    parser.add_argument("--health-timeout", type=float, default=30.0, help="wall s for the health checks")
    parser.add_argument("--timeout", type=float, default=90.0, help="wall s for the flight, and for the landing")
    return asyncio.run(main_async(parser.parse_args()))


if __name__ == "__main__":
    sys.exit(main())
