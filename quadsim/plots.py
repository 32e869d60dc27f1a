"""Figures of the paper reproduction, drawn with matplotlib's Agg canvas.

Each function draws one figure from arrays and writes one PNG; nothing here
simulates. ``matplotlib.figure.Figure`` is used directly (not pyplot), so no
global backend or figure registry is touched and the functions are safe in
tests and headless runs.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Circle

_ROTOR_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red")
_AXIS_COLOURS = ("tab:blue", "tab:orange", "tab:green")
_DPI = 110


def _save(fig: Figure, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=_DPI)
    return path


def rotor_speeds(path: Path, t: np.ndarray, w: np.ndarray, title: str) -> Path:
    """Control inputs w_1..w_4 (rad/s) against time, one panel per rotor (Fig. 2, 5, 11, 15)."""
    fig = Figure(figsize=(8, 6.5), layout="constrained")
    axes = fig.subplots(2, 2, sharex=True)
    for i, ax in enumerate(axes.flat):
        ax.plot(t, w[:, i], color=_ROTOR_COLOURS[i], lw=1.0)
        ax.set_title(f"$\\omega_{i + 1}$")
        ax.set_ylabel("rad/s")
        ax.grid(True, alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("t (s)")
    fig.suptitle(title)
    return _save(fig, path)


_METRE_PREFIXES = ((1e-3, 1e3, "mm"), (1e-6, 1e6, "\u00b5m"), (0.0, 1e9, "nm"))
"""(smallest peak, factor, unit) for position panels whose peak is below 1 cm."""


def scaled_unit(peak: float, unit: str) -> tuple[float, str]:
    """The factor to multiply a panel's values by, and the unit to write in its label.

    A panel whose values stay far below its unit (y of Fig. 16 reaches 1.8e-7 m) would otherwise
    show matplotlib's detached "1e-7" offset text, easy to miss, so the scale goes into the label:
    metres get an SI prefix (peak below 1 cm: mm, um or nm, so the ticks read 1 to 999), any other
    unit a written factor (``"deg, x1e-6"``). A peak of 0.01 or more, or 0, keeps the unit.
    """
    peak = abs(float(peak))
    if not np.isfinite(peak) or peak == 0.0 or peak >= 1e-2:
        return 1.0, unit
    if unit == "m":
        for smallest, factor, name in _METRE_PREFIXES:
            if peak >= smallest:
                return factor, name
    exponent = int(np.floor(np.log10(peak)))
    return 10.0**-exponent, f"{unit}, x1e{exponent}"


def _three_panels(
    path: Path,
    t: np.ndarray,
    values: np.ndarray,
    labels: Sequence[str],
    unit: str,
    title: str,
    planned: np.ndarray | None,
    planned_t: np.ndarray | None,
) -> Path:
    fig = Figure(figsize=(8, 7), layout="constrained")
    axes = fig.subplots(3, 1, sharex=True)
    for i, ax in enumerate(axes):
        peak = np.max(np.abs(values[:, i])) if len(values) else 0.0
        if planned is not None and len(planned):
            peak = max(peak, float(np.max(np.abs(planned[:, i]))))
        factor, shown = scaled_unit(peak, unit)
        ax.plot(t, values[:, i] * factor, color=_AXIS_COLOURS[i], lw=1.2, label="simulated")
        if planned is not None:
            tp = t if planned_t is None else planned_t
            ax.plot(tp, planned[:, i] * factor, "k--", lw=1.0, label="planned")
            ax.legend(loc="best", fontsize=8)
        ax.set_ylabel(f"{labels[i]} ({shown})")
        ax.ticklabel_format(axis="y", style="plain", useOffset=False)  # the scale is in the label
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("t (s)")
    fig.suptitle(title)
    return _save(fig, path)


def positions(
    path: Path,
    t: np.ndarray,
    xi: np.ndarray,
    title: str,
    planned: np.ndarray | None = None,
    planned_t: np.ndarray | None = None,
) -> Path:
    """Positions x, y, z (m), with the planned positions dashed where the paper compares (Fig. 3, 6, 12, 16)."""
    return _three_panels(path, t, xi, ("x", "y", "z"), "m", title, planned, planned_t)


def angles(
    path: Path,
    t: np.ndarray,
    eta: np.ndarray,
    title: str,
    planned: np.ndarray | None = None,
    planned_t: np.ndarray | None = None,
) -> Path:
    """Euler angles phi, theta, psi given in radians, drawn in degrees (Fig. 4, 7, 13, 17)."""
    deg = None if planned is None else np.degrees(planned)
    return _three_panels(
        path, t, np.degrees(eta), ("$\\phi$", "$\\theta$", "$\\psi$"), "deg", title, deg, planned_t
    )


def planned_derivatives(
    path: Path,
    t: np.ndarray,
    snap: np.ndarray,
    jerk: np.ndarray,
    acc: np.ndarray,
    vel: np.ndarray,
    pos: np.ndarray,
    title: str,
) -> Path:
    """The jounce-generated plan of x: (a) jounce, (b) jerk, (c) acceleration, (d) velocity, (e) position (Fig. 10)."""
    fig = Figure(figsize=(8, 10), layout="constrained")
    axes = fig.subplots(5, 1, sharex=True)
    panels = (
        ("(a) jounce", "m/s$^4$", snap),
        ("(b) jerk", "m/s$^3$", jerk),
        ("(c) acceleration", "m/s$^2$", acc),
        ("(d) velocity", "m/s", vel),
        ("(e) position", "m", pos),
    )
    for ax, (name, unit, y) in zip(axes, panels):
        ax.plot(t, y, color="tab:blue", lw=1.2)
        ax.set_ylabel(unit)
        ax.set_title(name, fontsize=9, loc="left")
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("t (s)")
    fig.suptitle(title)
    return _save(fig, path)


def checkpoint_flight(
    path: Path,
    checkpoints: np.ndarray,
    flown: np.ndarray,
    planned_legs: Sequence[np.ndarray],
    switch_points: np.ndarray,
    radius: float,
    title: str,
) -> Path:
    """Fig. 14: planned legs (dashed), the flown path (solid), start/finish (black squares),
    checkpoints (white squares with the acceptance circle), and where each leg was re-planned (X).

    ``checkpoints`` includes the start as its first row and the finish as its last.
    """
    fig = Figure(figsize=(8, 7), layout="constrained")
    ax = fig.subplots()
    for i, leg in enumerate(planned_legs):
        ax.plot(leg[:, 0], leg[:, 1], "k--", lw=1.0, label="planned legs" if i == 0 else None)
    ax.plot(flown[:, 0], flown[:, 1], color="tab:blue", lw=1.5, label="flown")
    for i, (x, y) in enumerate(checkpoints):
        end = i in (0, len(checkpoints) - 1)
        ax.plot(x, y, "s", ms=10, mec="k", mfc="k" if end else "w", zorder=5)
        if i > 0:
            ax.add_patch(Circle((x, y), radius, fill=False, ls=":", color="grey"))
        ax.annotate(f"{i}", (x, y), textcoords="offset points", xytext=(8, 8), fontsize=9)
    if len(switch_points):
        ax.plot(switch_points[:, 0], switch_points[:, 1], "x", color="tab:red", ms=10, mew=2, label="re-planned from")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title)
    return _save(fig, path)

