"""What the MAVSDK client scripts share: their progress lines for the test, and a polling wait.

The scripts run as ``python tests/client_scripts/NAME.py``, so this folder is on their path.
"""

from __future__ import annotations

import asyncio
import json
import time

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
