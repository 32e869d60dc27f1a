"""Upload and download a geofence with MAVSDK's Geofence plugin (the native ``mavsdk`` 4.x binding).

A 40 m-half-width inclusion square about (lat, lon) and an exclusion circle of 7.5 m radius 20 m
north of it: ``upload_geofence(GeofenceData(polygons, circles))``, then ``download_geofence``.
Run by tests/test_fence_rally_protocol.py; prints one ``@@ {json}`` line per step, exit 0 on success.

    python mavsdk_geofence.py --url udpin://127.0.0.1:PORT --lat LAT --lon LON
"""

from __future__ import annotations

import argparse
import asyncio
import math
import sys
import time

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.geofence import Circle, FenceType, GeofenceAsync, GeofenceData, Point, Polygon
from mavsdk_common import emit

M_PER_DEG = 111_319.49


def offset(lat: float, lon: float, north: float, east: float) -> Point:
    return Point(lat + north / M_PER_DEG, lon + east / (M_PER_DEG * math.cos(math.radians(lat))))


async def run(args: argparse.Namespace) -> None:
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(args.url)
        system = await mavsdk.first_autopilot(timeout_s=30.0)
        if system is None:
            raise RuntimeError(f"no autopilot on {args.url}")
        emit("autopilot", sysid=await system.get_system_id())
        geofence = GeofenceAsync(system)
        square = [offset(args.lat, args.lon, n, e) for n, e in ((-40, -40), (40, -40), (40, 40), (-40, 40))]
        data = GeofenceData(polygons=[Polygon(square, FenceType.INCLUSION)],
                            circles=[Circle(offset(args.lat, args.lon, 20, 0), 7.5, FenceType.EXCLUSION)])
        t = time.monotonic()
        await geofence.upload_geofence(data)
        emit("uploaded", seconds=round(time.monotonic() - t, 3))
        got = await geofence.download_geofence()
        emit("downloaded", polygons=[[len(p.points), FenceType(p.fence_type).name] for p in got.polygons],
             circles=[[round(c.radius, 3), FenceType(c.fence_type).name] for c in got.circles])
        emit("done")


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--url", required=True)
    ap.add_argument("--lat", type=float, required=True)
    ap.add_argument("--lon", type=float, required=True)
    args = ap.parse_args()
    try:
        asyncio.run(run(args))
    except Exception as exc:  # a MAVSDK GeofenceError names its result
        emit("error", step=type(exc).__name__, reason=str(exc))
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
