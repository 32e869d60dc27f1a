"""The navigator (PX4's navigator): which flight task the vehicle flies, for missions, Return and Land.

- ``navigator``: the ``Navigator``: the current task and the plan of the steps after it, the
  manoeuvres (hold, take-off, go to, land, return, offboard) and the mission driving.
- ``mission``: the mission executor: the current item, DO_JUMP counters, DO_CHANGE_SPEED and
  DO_LAND_START stepping, MISSION_STATE.
- ``plans``: the steps that fly a mission item, a Return and a landing (pure functions).
- ``speeds``: the speed limits in force (parameters or DO_CHANGE_SPEED).
- ``offboard``: the offboard setpoint stream.

It reads the vehicle status the commander writes (armed, mode, landed state) and never changes it:
mode changes and touchdown are the commander's.
"""
