"""Flight control mathematics: allocation (Eq. 24), the PD stabiliser (Eq. 23) and the integrated PD (Eq. 29-30).

Names are re-exported lazily (PEP 562), so importing one name does not compile every kernel.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "Allocation": "allocation",
    "BatchAllocation": "allocation",
    "allocate": "allocation",
    "allocate_batch": "allocation",
    "rotor_speeds_squared": "allocation",
    "StabilizationGains": "pd",
    "stabilization_pd": "pd",
    "ControlOutput": "integrated_pd",
    "IntegratedPD": "integrated_pd",
    "IntegratedPDGains": "integrated_pd",
    "eq26": "thrust_vector",
    "thrust_along": "thrust_vector",
}
__all__ = list(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
