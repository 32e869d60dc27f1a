"""What the simulator and the autopilot share: the paper's model, frames and geodesy, and the wire.

``quadcore.model`` holds Table 1 and the paper's equations (both sides use them: the simulator
integrates them, the autopilot inverts them); ``quadcore.frames`` the frames and geodesy;
``quadcore.wire`` MAVLink framing, the simulator link's codec (both ends), ports and ids;
``quadcore.sim_params`` the SIM_* parameter table. Neither ``sitl`` nor ``autopilot`` imports
the other: each is built on this package alone.
"""
