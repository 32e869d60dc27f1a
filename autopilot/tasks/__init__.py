"""Flight tasks: what the vehicle is doing now, as a reference for the controller (PX4's FlightTasks).

Every task has the one interface ``FlightTask``: ``reference(t)`` gives the position, velocity,
acceleration and yaw to track at flight time t, and ``update(est)`` says, from the estimate, whether
the task is done. The navigator picks the task; the control step asks it for the reference.

- ``base``: ``Reference`` and the ``FlightTask`` protocol.
- ``hold``: stay at a point.
- ``goto``: fly a jounce-planned leg to a point (``plan_leg`` sizes it from the speed limits).
- ``wait``: hold a point until a time (waypoint hold time, NAV_LOITER_TIME).
- ``land``: descend at the landing rate until touchdown.
- ``brake``: decelerate to rest at a point ahead, then hold it (a predicted geofence breach).
- ``offboard``: follow a script's setpoints (SET_POSITION_TARGET_LOCAL_NED).
"""

from autopilot.tasks.base import ZERO, FlightTask, Reference
from autopilot.tasks.brake import Brake
from autopilot.tasks.goto import Goto, plan_leg
from autopilot.tasks.hold import Hold
from autopilot.tasks.land import Land
from autopilot.tasks.offboard import Offboard
from autopilot.tasks.wait import Wait

__all__ = ["ZERO", "Brake", "FlightTask", "Goto", "Hold", "Land", "Offboard", "Reference", "Wait", "plan_leg"]
