"""Ports and MAVLink ids: where each process of instance N listens and who it says it is (docs/conventions.md)."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

SITL_BASE_PORT = 4560
"""The SITL of instance N listens on 127.0.0.1:(SITL_BASE_PORT + N)."""
GCS_PORT = 14550
"""The ground-station port every instance sends to."""
API_BASE_PORT = 14540
"""The API (MAVSDK) port of instance N is API_BASE_PORT + N."""
SITL_COMPONENT_ID = mavlink.MAV_COMP_ID_USER1
"""The SITL's component id on the simulator link (25)."""
AUTOPILOT_COMPONENT_ID = mavlink.MAV_COMP_ID_AUTOPILOT1
"""The autopilot's component id (1)."""


def system_id(instance: int) -> int:
    """The MAVLink system id of instance N: N + 1, as PX4 SITL numbers its instances."""
    return instance + 1
