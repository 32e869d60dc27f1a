"""Inject a GPS failure with MAVSDK's Failure plugin (the native ``mavsdk`` 4.x binding, asyncio API).

What a MAVSDK user writes to test a failsafe: connect, wait for a healthy vehicle, enable failure
injection (PX4's SYS_FAILURE_EN with the Param plugin), ``failure.inject(SENSOR_GPS, OFF, 0)``,
watch ``telemetry.health()`` lose the global position, then ``inject(SENSOR_GPS, OK, 0)`` and
watch it come back.

MAVSDK's FailureImpl (src/mavsdk/plugins/failure/failure_impl.cpp) reads SYS_FAILURE_EN itself
when the plugin is made on a PX4 autopilot; while it is 0, ``inject`` answers DISABLED without
sending anything. The script checks that first (``disabled`` event), then sets the parameter,
records whether that same plugin object noticed (``same_plugin_after_set``), and injects for
real with a plugin made after the change.

Run as a subprocess by tests/test_failure_injection.py. Every step prints one line ``@@ {json}``;
exit code 0 only if every step succeeded, else the last line is ``"event": "error"``.

    python mavsdk_failure.py --url udpin://127.0.0.1:PORT --sysid 82 [--timeout 60]
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import time

from mavsdk.asyncio import Mavsdk
from mavsdk.asyncio.plugins.failure import FailureAsync, FailureError, FailureType, FailureUnit
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk_common import StepFailed, emit, poll, run_as_ground_station


async def inject(failure: FailureAsync, unit: FailureUnit, kind: FailureType, instance: int) -> str:
    """The Failure plugin's result name ("SUCCESS", "DISABLED", "DENIED", ...)."""
    try:
        result = await failure.inject(unit, kind, instance)
    except FailureError as exc:
        return exc.result.name
    return "SUCCESS" if result is None else getattr(result, "name", str(result))


async def run(args: argparse.Namespace, mavsdk: Mavsdk) -> None:
    await mavsdk.add_any_connection(args.url)
    system = await mavsdk.first_autopilot(timeout_s=30.0)
    if system is None:
        raise StepFailed("first_autopilot", f"no autopilot seen on {args.url}")
    sysid = await system.get_system_id()
    emit("autopilot", sysid=sysid, autopilot=(await system.autopilot_type()).name)
    if sysid != args.sysid:
        raise StepFailed("first_autopilot", f"system id {sysid}, expected {args.sysid}")
    telemetry = TelemetryAsync(system)
    param = ParamAsync(system)

    async def global_ok():
        h = await telemetry.health()
        return h.is_global_position_ok and h.is_home_position_ok

    await poll("health", global_ok, args.timeout)
    emit("healthy")

    # MAVSDK refuses on its own while the vehicle's SYS_FAILURE_EN is 0 (PX4's default)
    before = await param.get_param_int("SYS_FAILURE_EN")
    failure = FailureAsync(system)
    result = await inject(failure, FailureUnit.SENSOR_GPS, FailureType.OFF, 0)
    emit("disabled", SYS_FAILURE_EN=before, result=result)
    # DISABLED: MAVSDK had read the parameter; DENIED: it had not yet (its read is asynchronous and
    # then it sends anyway) and the vehicle refused, as PX4 does
    if result not in ("DISABLED", "DENIED"):
        raise StepFailed("inject_disabled", f"SYS_FAILURE_EN {before}: result {result}, expected DISABLED or DENIED")

    await param.set_param_int("SYS_FAILURE_EN", 1)
    value = await param.get_param_int("SYS_FAILURE_EN")
    emit("param", SYS_FAILURE_EN=value)
    # Does the plugin follow the change? (FailureImpl subscribes to SYS_FAILURE_EN.) Recorded, not
    # required: MAVSDK 4.1 keeps the value it read when the plugin was made, so a user enables
    # failure injection first and makes the Failure plugin after, as here.
    result = await inject(failure, FailureUnit.SENSOR_GPS, FailureType.OFF, 0)
    emit("same_plugin_after_set", result=result)
    failure.destroy()
    failure = FailureAsync(system)

    t = time.monotonic()
    result = await inject(failure, FailureUnit.SENSOR_GPS, FailureType.OFF, 0)
    emit("injected", result=result)
    if result != "SUCCESS":
        raise StepFailed("inject_off", f"result {result}")

    async def gps_lost():
        h = await telemetry.health()
        return h if not h.is_global_position_ok else None

    h = await poll("gps_lost", gps_lost, args.timeout)
    emit("gps_lost", seconds=round(time.monotonic() - t, 3), global_position_ok=h.is_global_position_ok,
         local_position_ok=h.is_local_position_ok, armable=h.is_armable)

    t = time.monotonic()
    result = await inject(failure, FailureUnit.SENSOR_GPS, FailureType.OK, 0)
    emit("restored", result=result)
    if result != "SUCCESS":
        raise StepFailed("inject_ok", f"result {result}")

    async def gps_back():
        h = await telemetry.health()
        return h if h.is_global_position_ok else None

    h = await poll("gps_back", gps_back, args.timeout)
    emit("gps_back", seconds=round(time.monotonic() - t, 3), global_position_ok=h.is_global_position_ok,
         armable=h.is_armable)
    emit("done")


async def main_async(args: argparse.Namespace) -> int:
    return await run_as_ground_station(lambda mavsdk: run(args, mavsdk))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--url", required=True, help="MAVSDK connection URL, e.g. udpin://127.0.0.1:14540")
    parser.add_argument("--sysid", type=int, required=True, help="expected system id of the vehicle")
    parser.add_argument("--timeout", type=float, default=60.0, help="wall s for each wait")
    return asyncio.run(main_async(parser.parse_args()))


if __name__ == "__main__":
    sys.exit(main())
