"""Navigation geometry the navigator and the mission protocol share: the geofence and rally points.

``geofence``: the fence as uploaded (mission_type FENCE), its local NED form, containment, breach
prediction and the mission feasibility check, and PX4's GF_* parameters. ``rally``: rally points
(mission_type RALLY) and the choice of a return destination. ``items``: checks common to both
lists (global frames, coordinates) and the error they raise. Pure data and computation: no I/O.
"""
