"""Trajectory mathematics: the jounce profile of Eq. 28 and the inverse dynamics of Eq. 25-27.

Names are re-exported lazily (PEP 562), as in ``autopilot.control``.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "JounceProfile": "jounce",
    "Leg": "jounce",
    "TrajectoryPoint": "jounce",
    "FeedForward": "inverse",
    "angles_and_thrust": "inverse",
    "drag_compensated": "inverse",
    "feedforward_rotor_speeds": "inverse",
}
__all__ = list(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
