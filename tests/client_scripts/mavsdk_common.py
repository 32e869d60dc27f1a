"""What the MAVSDK client scripts share: their progress lines for the test, a polling wait, and the run.

The scripts run as ``python tests/client_scripts/NAME.py``, so this folder is on their path.
"""

from __future__ import annotations

import asyncio
import json
import time

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk

_T0 = time.monotonic()


def emit(event: str, **data: object) -> None:
    """One machine-readable progress line for the test."""
    print("@@ " + json.dumps({"event": event, "wall": round(time.monotonic() - _T0, 3), **data}), flush=True)


class StepFailed(Exception):
    def __init__(self, step: str, reason: str) -> None:
        super().__init__(f"{step}: {reason}")
        self.step = step
        self.reason = reason


async def poll(step: str, probe, timeout: float, period: float = 0.1):
    """Call the coroutine function ``probe`` until it returns a truthy value; StepFailed after ``timeout`` s."""
    end = time.monotonic() + timeout
    last = None
    while time.monotonic() < end:
        last = await probe()
        if last:
            return last
        await asyncio.sleep(period)
    raise StepFailed(step, f"not within {timeout:g} s (last value {last!r})")


async def run_as_ground_station(body) -> int:
    """Await ``body(mavsdk)`` on a MAVSDK that is a ground station: exit code 0, or 1 after an "error" line."""
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as mavsdk:
        try:
            await body(mavsdk)
        except StepFailed as exc:
            emit("error", step=exc.step, reason=exc.reason)
            return 1
        except Exception as exc:  # a MAVSDK error (ActionError, ParamError, ...) names its result
            emit("error", step=type(exc).__name__, reason=str(exc))
            return 1
    return 0
