"""Reproduce every experiment of the paper (Luukkonen 2011) and say, number by number, how close we are.

``quad-sim reproduce [SECTION ...] [--out DIR] [--seed N] [--no-progress]``
(or ``python -m quadsim.reproduce ...``) runs the experiments in-process on
``quadcore.model.quadmodel.QuadModel`` with the paper's dt = 1e-4 s and Table 1 parameters,
draws the paper's figures (``quadsim.plots``) and writes ``results.json`` and
``results.md``: one row per statement of the paper with the paper's value,
ours, and a verdict (reproduced / differs, and why where it differs).

Sections: 3 (open-loop steps, Fig. 2-4), 4 (PD stabilisation, Fig. 5-7),
5.1 (jounce plan and inverse dynamics, Fig. 10-13), 5.2 (integrated PD,
Fig. 15-17), 14 (checkpoint flight with disturbances, Fig. 14).

Each verdict is decided by the criterion written next to the measurement (the
row's ``criterion``), so a reader can judge it; where the paper's number is a
reading of a plot, the tolerance says so. Step sizes that the paper does not
give are solved for and recorded, and the rows they were solved for say so.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import asdict, dataclass, field
from functools import partial
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq, root
from tqdm import tqdm

from autopilot.control.allocation import allocate, rotor_speeds_squared
from autopilot.control.integrated_pd import IntegratedPD, IntegratedPDGains
from autopilot.control.pd import StabilizationGains, stabilization_pd
from autopilot.trajectory.inverse import drag_compensated, feedforward_rotor_speeds
from autopilot.trajectory.jounce import JounceProfile, Leg
from quadsim import plots
from quadcore.model.dynamics import E_FORCE
from quadcore.model.equations import coriolis_C, jacobian_J, rotation_matrix, thrust_torques, w_eta
from quadcore.model.quadmodel import QuadModel, QuadState
from quadcore.model.params import Formulation, ModelOptions, VehicleParams

DT = 1e-4
"""The paper's simulation interval, s (Section 3)."""
FORMULATION = Formulation.EULER_LAGRANGE
"""Equations of motion of every experiment: the paper's Eq. 20 with the generalised torque of ERRATA E7."""
CROSS_CHECK = Formulation.NEWTON_EULER
"""The other formulation, run on the Section 3 inputs to check that both give the same flight."""
RECORD_EVERY = 10
"""Physics steps between recorded samples (1 ms): the figures' resolution."""
DEFAULT_SEED = 2011
SECTIONS = ("3", "4", "5.1", "5.2", "14")
REPRODUCED, DIFFERS = "reproduced", "differs"


# ---------------------------------------------------------------------------------------------------------------------
# Results


@dataclass(frozen=True)
class Row:
    """One statement of the paper, checked."""

    section: str
    key: str
    """Short identifier of the statement within its section (e.g. "roll")."""
    figures: str
    statement: str
    paper: str
    """The paper's value, as the paper gives it."""
    measured: str
    """Our value, with units."""
    criterion: str
    """What "reproduced" means for this row."""
    verdict: str
    note: str = ""
    """Why it differs, or how the number was obtained (e.g. a step size solved to meet it)."""
    value: float | None = None
    """The headline measured number, SI units (degrees for angles), for machines."""


def _row(
    section: str,
    key: str,
    figures: str,
    statement: str,
    paper: str,
    measured: str,
    criterion: str,
    ok: bool,
    note: str = "",
    value: float | None = None,
) -> Row:
    return Row(section, key, figures, statement, paper, measured, criterion, REPRODUCED if ok else DIFFERS, note,
               None if value is None else float(value))


@dataclass
class Trace:
    """Recorded time series of one simulated flight (every ``RECORD_EVERY`` physics steps)."""

    t: np.ndarray
    w: np.ndarray
    xi: np.ndarray
    xi_dot: np.ndarray
    eta: np.ndarray


class _Recorder:
    def __init__(self) -> None:
        self._t: list[float] = []
        self._w: list[np.ndarray] = []
        self._xi: list[np.ndarray] = []
        self._v: list[np.ndarray] = []
        self._eta: list[np.ndarray] = []

    def sample(self, model: QuadModel, w: np.ndarray | None = None) -> None:
        """Record the model's state; ``w`` = the command about to be applied (defaults to the current speeds)."""
        self._t.append(model.t)
        self._w.append(np.array(model.w if w is None else w, dtype=float))
        self._xi.append(model.xi)
        self._v.append(model.xi_dot)
        self._eta.append(model.eta)

    def trace(self) -> Trace:
        return Trace(np.array(self._t), np.array(self._w), np.array(self._xi), np.array(self._v), np.array(self._eta))


@dataclass
class SectionResult:
    key: str
    title: str
    rows: list[Row]
    record: dict
    """What was chosen and measured besides the rows (step sizes, checkpoints, phase-end angles)."""
    figures: dict[str, Callable[[Path], Path]] = field(default_factory=dict)
    """File name -> a function drawing that figure into the given path."""
    elapsed_s: float = 0.0


def _model(formulation: Formulation = FORMULATION, params: VehicleParams | None = None) -> QuadModel:
    return QuadModel(params or VehicleParams(), ModelOptions(formulation=formulation), dt=DT)


def _steps(seconds: float) -> int:
    return int(round(seconds / DT))


def _progress(desc: str, total: int, enabled: bool) -> tqdm:
    return tqdm(total=total, desc=desc, unit="step", unit_scale=True, disable=not enabled, leave=False,
                file=sys.stderr, mininterval=0.5)


def _thrust(w: np.ndarray, p: VehicleParams) -> np.ndarray:
    return p.k * np.sum(np.asarray(w) ** 2, axis=-1)  # Eq. 7


# ---------------------------------------------------------------------------------------------------------------------
# Section 3: open-loop rotor-speed steps (Fig. 2-4)

PHASE_S = 0.25
"""Each half of a Section 3 manoeuvre (accelerate, then stop) lasts 0.25 s."""


@dataclass(frozen=True)
class StepSizes:
    """Section 3's rotor-speed steps, rad/s around the hover speed (the paper does not give them)."""

    ascend_up: float
    """Added to all four rotors for 0-0.25 s."""
    ascend_down: float
    """Taken from all four rotors for 0.25-0.5 s."""
    roll: float
    """w4 up / w2 down (0.5-0.75 s), then reversed (0.75-1.0 s)."""
    pitch: float
    """w3 up / w1 down (1.0-1.25 s), then reversed (1.25-1.5 s)."""
    yaw: float
    """w2, w4 up / w1, w3 down (1.5-1.75 s), then reversed (1.75-2.0 s); ERRATA T1."""


_ROLL = np.array([0.0, -1.0, 0.0, 1.0])
_PITCH = np.array([-1.0, 0.0, 1.0, 0.0])
_YAW = np.array([-1.0, 1.0, -1.0, 1.0])  # ERRATA T1: raising rotors 2 and 4 increases psi


def _ascent_segments(w_h: float, up: float, down: float) -> list[tuple[int, np.ndarray]]:
    n = _steps(PHASE_S)
    return [(n, np.full(4, w_h + up)), (n, np.full(4, w_h - down))]


def _manoeuvre_segments(w_h: float, pattern: np.ndarray, size: float) -> list[tuple[int, np.ndarray]]:
    n = _steps(PHASE_S)
    return [(n, w_h + size * pattern), (n, w_h - size * pattern)]


def section3_segments(s: StepSizes, w_h: float) -> list[tuple[int, np.ndarray]]:
    """The whole 2 s input of Fig. 2 as (number of steps, rotor speeds) pieces."""
    return (
        _ascent_segments(w_h, s.ascend_up, s.ascend_down)
        + _manoeuvre_segments(w_h, _ROLL, s.roll)
        + _manoeuvre_segments(w_h, _PITCH, s.pitch)
        + _manoeuvre_segments(w_h, _YAW, s.yaw)
    )


def _fly(model: QuadModel, start: QuadState | None, segments: Sequence[tuple[int, np.ndarray]]) -> QuadState:
    """Fly the pieces from ``start`` (None: at rest at the origin, hovering) and return the final state."""
    if start is None:
        model.reset()
    else:
        model.reset(start.xi, start.eta, start.xi_dot, start.nu, start.w)
    for n, w in segments:
        model.step(w, n)
    return model.snapshot()


def solve_step_sizes(
    p: VehicleParams,
    ascent_m: float = 0.1,
    roll_deg: float = 25.0,
    pitch_deg: float = 22.0,
    yaw_deg: float = 10.0,
    formulation: Formulation = FORMULATION,
) -> StepSizes:
    """Step sizes that reproduce Section 3's statements, solved phase by phase on the model itself.

    Ascent: the up and down steps that leave the vehicle ``ascent_m`` higher and at rest in z at 0.5 s
    ("after the ascend the quadcopter is stable again"). Each manoeuvre: the symmetric step (brentq)
    whose 0.5 s accelerate-then-stop turns its angle by the stated amount.
    """
    model = _model(formulation, p)
    w_h = p.hover_speed

    def ascent_residual(x: np.ndarray) -> list[float]:
        end = _fly(model, None, _ascent_segments(w_h, x[0], x[1]))
        return [end.xi[2] - ascent_m, end.xi_dot[2]]

    # Linear guess: equal thrust steps dT = 8 k w_h dw give z = (dT/m) t^2 after accelerating for t, stopping for t.
    guess = ascent_m * p.m / (PHASE_S**2 * 8 * p.k * w_h)
    sol = root(ascent_residual, [guess, guess], method="hybr", options={"xtol": 1e-12})
    if not sol.success:
        raise RuntimeError(f"Section 3 ascent steps not found: {sol.message}")
    up, down = (float(v) for v in sol.x)
    state = _fly(model, None, _ascent_segments(w_h, up, down))

    sizes = []
    for pattern, axis, target_deg in ((_ROLL, 0, roll_deg), (_PITCH, 1, pitch_deg), (_YAW, 2, yaw_deg)):
        start = state

        def turned(size: float, pattern=pattern, axis=axis, start=start) -> float:
            end = _fly(model, start, _manoeuvre_segments(w_h, pattern, size))
            return math.degrees(end.eta[axis] - start.eta[axis]) - target_deg

        hi = 10.0
        while turned(hi) < 0.0:
            hi *= 2.0
            if hi > w_h:
                raise RuntimeError(f"no rotor step below hover speed turns axis {axis} by {target_deg} deg")
        size = float(brentq(turned, 0.0, hi, xtol=1e-7))
        sizes.append(size)
        state = _fly(model, start, _manoeuvre_segments(w_h, pattern, size))
    return StepSizes(up, down, *sizes)


def _fly_recorded(
    model: QuadModel, segments: Sequence[tuple[int, np.ndarray]]
) -> tuple[Trace, list[QuadState]]:
    """Fly from rest recording every RECORD_EVERY steps; also return the state at the end of each piece."""
    model.reset()
    rec = _Recorder()
    rec.sample(model, segments[0][1])
    ends = []
    for n, w in segments:
        for _ in range(n // RECORD_EVERY):
            model.step(w, RECORD_EVERY)
            rec.sample(model)
        if n % RECORD_EVERY:
            model.step(w, n % RECORD_EVERY)
        ends.append(model.snapshot())
    return rec.trace(), ends


def section3(progress: bool = True) -> SectionResult:
    """Open-loop rotor-speed steps from hover over 2 s (Fig. 2-4)."""
    p = VehicleParams()
    w_h = p.hover_speed
    with tqdm(total=3, desc="Section 3 (solve steps, fly, cross-check)", disable=not progress, leave=False,
              file=sys.stderr) as bar:
        sizes = solve_step_sizes(p)
        bar.update()
        segments = section3_segments(sizes, w_h)
        trace, ends = _fly_recorded(_model(FORMULATION, p), segments)
        bar.update()
        other, _ = _fly_recorded(_model(CROSS_CHECK, p), segments)
        bar.update()
    # Phase ends: ascent 0.5 s, roll 1.0 s, pitch 1.5 s, yaw 2.0 s (every second piece).
    asc, roll, pitch, yaw = ends[1], ends[3], ends[5], ends[7]
    deg = np.degrees
    d_phi = deg(roll.eta[0] - asc.eta[0])
    d_theta = deg(pitch.eta[1] - roll.eta[1])
    d_psi = deg(yaw.eta[2] - pitch.eta[2])
    rate_after = {
        name: float(deg(np.max(np.abs(s.nu)))) for name, s in (("roll", roll), ("pitch", pitch), ("yaw", yaw))
    }
    thrust = _thrust(trace.w, p)
    T_h = p.m * p.g
    attitude = trace.t > 0.5 + 1e-9  # the sample at 0.5 s still holds the ascent command
    thrust_dev = float(np.max(np.abs(thrust[attitude] / T_h - 1.0)))
    diff_xi = float(np.max(np.abs(trace.xi - other.xi)))
    diff_eta = float(deg(np.max(np.abs(trace.eta - other.eta))))

    S = "3"
    F = "Fig. 3"
    by_solve = "step size solved (brentq) to meet this; the row checks the solve, not the model"
    rows = [
        _row(S, "ascent",
             F, "the quadcopter ascended 0.1 m in the first 0.5 s", "0.1 m", f"z(0.5 s) = {asc.xi[2]:.4f} m",
             "|z - 0.1| < 1 mm", abs(asc.xi[2] - 0.1) < 1e-3,
             f"up/down steps solved (scipy root) for z = 0.1 m and dz/dt = 0 at 0.5 s: +{sizes.ascend_up:.2f} / "
             f"-{sizes.ascend_down:.2f} rad/s", asc.xi[2]),
        _row(S, "stable",
             "Fig. 2-3", "the ascent is stopped by decreasing the rotor velocities significantly; after the "
             "ascent the quadcopter is stable again", "stable at 0.5 s",
             f"dz/dt(0.5 s) = {asc.xi_dot[2]:.2e} m/s, angles stay {np.degrees(np.abs(asc.eta).max()):.1e} deg; "
             f"down step -{sizes.ascend_down:.2f} rad/s = {100 * (1 - (1 - sizes.ascend_down / w_h) ** 2):.1f} % "
             "less thrust", "|dz/dt| < 1 mm/s and |angles| < 1e-6 deg at 0.5 s",
             abs(asc.xi_dot[2]) < 1e-3 and np.degrees(np.abs(asc.eta).max()) < 1e-6,
             "dz/dt = 0 is solved for (by construction); the down step is a little smaller than the up step "
             "because drag helps to stop", asc.xi_dot[2]),
        _row(S, "roll",
             "Fig. 4", "after 0.5 s of roll motion (w4 up, w2 down, then reversed) phi had increased approx. "
             "25 deg", "~25 deg", f"delta phi = {d_phi:.3f} deg (step {sizes.roll:.3f} rad/s)",
             "|delta - 25| < 0.5 deg",
             abs(d_phi - 25.0) < 0.5, by_solve, d_phi),
        _row(S, "stopped",
             "Fig. 4", "each manoeuvre is stopped by the reversed step (the angle holds after it)", "rates ~0",
             "max |body rate| at the end of roll / pitch / yaw: " + " / ".join(f"{v:.3f}" for v in rate_after.values())
             + " deg/s", "< 0.5 deg/s (vs ~100 deg/s peak)", max(rate_after.values()) < 0.5,
             "equal and opposite torque for equal times; only gyroscopic/Coriolis coupling is left",
             max(rate_after.values())),
        _row(S, "y_accel",
             "Fig. 3", "because of the roll angle the quadcopter accelerated in the direction of negative y",
             "y accelerates negative", f"dy/dt(1.0 s) = {roll.xi_dot[1]:.3f} m/s, y(2 s) = {yaw.xi[1]:.3f} m",
             "dy/dt < 0 after the roll and y(2 s) < 0", roll.xi_dot[1] < 0 and yaw.xi[1] < 0, "", yaw.xi[1]),
        _row(S, "pitch", "Fig. 4", "pitch motion (w3 up, w1 down, then reversed): theta had increased approx. 22 deg",
             "~22 deg", f"delta theta = {d_theta:.3f} deg (step {sizes.pitch:.3f} rad/s)", "|delta - 22| < 0.5 deg",
             abs(d_theta - 22.0) < 0.5, by_solve, d_theta),
        _row(S, "x_accel", "Fig. 3", "the acceleration in the direction of positive x is caused by the pitch angle",
             "x accelerates positive", f"dx/dt(1.5 s) = {pitch.xi_dot[0]:.3f} m/s, x(2 s) = {yaw.xi[0]:.3f} m",
             "dx/dt > 0 after the pitch and x(2 s) > 0", pitch.xi_dot[0] > 0 and yaw.xi[0] > 0, "", yaw.xi[0]),
        _row(S, "yaw",
             "Fig. 4", "yaw motion: psi increases approx. 10 deg (ERRATA T1: with w2, w4 raised; the text says "
             "w1, w3)", "~10 deg", f"delta psi = {d_psi:.3f} deg (step {sizes.yaw:.3f} rad/s on w2, w4 up / w1, w3 "
             "down)", "|delta - 10| < 0.5 deg and the solved step raises w2, w4",
             abs(d_psi - 10.0) < 0.5 and sizes.yaw > 0,
             by_solve + f"; its sign confirms ERRATA T1. psi was already {deg(pitch.eta[2]):.1f} deg at 1.5 s "
             "(pitching about the rolled body y axis turns psi, Eq. 4: dpsi/dt = q S_phi / C_theta), so "
             f"psi(2 s) = {deg(yaw.eta[2]):.1f} deg; read as psi(2 s) = 10 deg, the paper would differ", d_psi),
        _row(S, "thrust",
             "Fig. 2", "during the whole simulation the total thrust remained close to the initial (hover) "
             "thrust", "close to hover", f"max |T/T_hover - 1| over 0.5-2 s = {100 * thrust_dev:.3f} % "
             f"(ascent steps: {100 * (thrust.max() / T_h - 1):+.1f} / {100 * (thrust.min() / T_h - 1):+.1f} %)",
             "< 1 % during the attitude manoeuvres", thrust_dev < 0.01,
             "+-dw on opposite rotors changes sum w^2 only by 2 dw^2", thrust_dev),
        _row(S, "descent",
             "Fig. 3", "tilted thrust no longer carries the weight: the quadcopter accelerates in -z and is "
             "descending", "descending", f"z(2 s) - z(0.5 s) = {yaw.xi[2] - asc.xi[2]:.3f} m, dz/dt(2 s) = "
             f"{yaw.xi_dot[2]:.3f} m/s", "z(2 s) < z(0.5 s) and dz/dt(2 s) < 0",
             yaw.xi[2] < asc.xi[2] and yaw.xi_dot[2] < 0, "", yaw.xi[2] - asc.xi[2]),
        _row(S, "formulations", "Fig. 2-4", "Newton-Euler (Eq. 10-12) and Euler-Lagrange (Eq. 16-20) are equivalent",
             "equivalent", f"max |delta xi| = {diff_xi:.2e} m, max |delta eta| = {diff_eta:.2e} deg",
             "< 1e-6 m and < 1e-6 deg on the same inputs", diff_xi < 1e-6 and diff_eta < 1e-6,
             "only with the generalised torque W_eta^T tau_B of ERRATA E7 (and E6)", diff_xi),
    ]
    record = {
        "formulation": FORMULATION.value,
        "cross_check": CROSS_CHECK.value,
        "hover_speed_rad_s": w_h,
        "step_sizes_rad_s": asdict(sizes),
        "phase_ends": [
            {
                "phase": name,
                "t_s": round(s.t, 6),
                "xi_m": s.xi.round(5).tolist(),
                "eta_deg": np.degrees(s.eta).round(4).tolist(),
                "xi_dot_m_s": s.xi_dot.round(5).tolist(),
            }
            for name, s in (("ascent", asc), ("roll", roll), ("pitch", pitch), ("yaw", yaw))
        ],
    }
    title = "Section 3: open-loop steps"
    experiment = "Section 3: open-loop rotor steps (ascend, roll, pitch, yaw)"
    figures = {
        "fig02_control_inputs.png": partial(plots.rotor_speeds, t=trace.t, w=trace.w,
                                            title=f"Fig. 2 - {experiment}: control inputs"),
        "fig03_positions.png": partial(plots.positions, t=trace.t, xi=trace.xi,
                                       title=f"Fig. 3 - {experiment}: positions"),
        "fig04_angles.png": partial(plots.angles, t=trace.t, eta=trace.eta, title=f"Fig. 4 - {experiment}: angles"),
    }
    return SectionResult(S, title, rows, record, figures)


# ---------------------------------------------------------------------------------------------------------------------
# Closed loop: one controller call per physics step


class _Allocator:
    """Eq. 24 for each step; a request outside [0, w_max^2] goes to the saturating ``allocate`` (and is counted).

    ``allocate`` returns exactly Eq. 24 for feasible requests; calling Eq. 24 first only avoids its
    per-call cost (60 us) on the 10^5 feasible steps of a run.
    """

    def __init__(self, p: VehicleParams) -> None:
        self.p = p
        self.saturated_steps = 0
        self._upper = p.w_max**2

    def __call__(self, T: float, tau: np.ndarray) -> np.ndarray:
        u = rotor_speeds_squared(T, tau, self.p)  # Eq. 24
        if u.min() >= 0.0 and u.max() <= self._upper:
            return np.sqrt(u)
        self.saturated_steps += 1
        return allocate(T, tau, self.p).w


def _closed_loop(
    model: QuadModel,
    seconds: float,
    command: Callable[[QuadModel], np.ndarray],
    desc: str,
    progress: bool,
    stop: Callable[[QuadModel], bool] | None = None,
    hold: int = 1,
) -> Trace:
    """Fly ``seconds`` with w = command(model) recomputed every ``hold`` physics steps (held in between).

    Records every RECORD_EVERY steps (the command sampled is the one applied next); ``stop(model)``,
    checked after each control period, ends the flight early.
    """
    if hold < 1 or RECORD_EVERY % hold:
        raise ValueError(f"hold must divide RECORD_EVERY = {RECORD_EVERY}, got {hold}")
    periods = _steps(seconds) // hold
    if periods < 1:
        raise ValueError(f"a closed-loop flight needs at least one control period, got {seconds!r} s")
    rec = _Recorder()
    chunk = 2000 // hold
    with _progress(desc, periods * hold, progress) as bar:
        for i in range(periods):
            w = command(model)
            if (i * hold) % RECORD_EVERY == 0:
                rec.sample(model, w)
            model.step(w, hold)
            if (i + 1) % chunk == 0:
                bar.update(chunk * hold)
            if stop is not None and stop(model):
                break
    rec.sample(model, w)
    return rec.trace()


def _settling_time(t: np.ndarray, err: np.ndarray, band: float) -> float:
    """First time after which |err| stays within band (s); inf if it never does."""
    outside = np.nonzero(np.abs(err) > band)[0]
    if outside.size == 0:
        return float(t[0])
    last = outside[-1]
    return float(t[last + 1]) if last + 1 < t.size else math.inf


# ---------------------------------------------------------------------------------------------------------------------
# Section 4: PD stabilisation (Eq. 23, Table 2; Fig. 5-7)

S4_SECONDS = 10.0
S4_XI0 = (0.0, 0.0, 1.0)
S4_ETA0_DEG = (10.0, 10.0, 10.0)


def pd_flight_printed_vs_corrected(seconds: float = S4_SECONDS) -> dict[str, list[float]]:
    """ERRATA E7 check: the Section 4 flight with the printed Eq. 20 and with the corrected one.

    A separate, continuous-time integration (scipy solve_ivp, the PD evaluated inside the ODE) of
    Eq. 21 and Eq. 20 with the generalised torque either tau_B (as printed) or W_eta^T tau_B (E7),
    gyroscopic term included as in the model. The corrected run must agree with QuadModel's; the
    printed one shows what the paper's equations as printed would have drifted. Returns xi at the end.
    """
    p = VehicleParams()
    gains = StabilizationGains()
    e3 = np.array([0.0, 0.0, 1.0])
    drag = np.array([p.Ax, p.Ay, p.Az])

    def rhs(printed: bool):
        def f(_t: float, s: np.ndarray) -> np.ndarray:
            v, eta, eta_dot = s[3:6], s[6:9], s[9:12]
            T, tau = stabilization_pd(s[2], v[2], eta, eta_dot, p, gains)  # Eq. 23
            w = np.sqrt(np.clip(rotor_speeds_squared(T, tau, p), 0.0, None))  # Eq. 24 (feasible here)
            T, tau = thrust_torques(w, p)  # Eq. 7-8
            acc = (T * rotation_matrix(*eta)[:, 2] - drag * v) / p.m - p.g * e3  # Eq. 21
            W = w_eta(eta[0], eta[1])
            nu = W @ eta_dot  # Eq. 4
            og = w[0] - w[1] + w[2] - w[3]
            tau = tau + p.I_M * og * np.array([-nu[1], nu[0], 0.0])  # gyroscopic term of Eq. 11
            J = jacobian_J(eta[0], eta[1], p.Ixx, p.Iyy, p.Izz)  # Eq. 16
            C = coriolis_C(eta[0], eta[1], eta_dot[0], eta_dot[1], eta_dot[2], p.Ixx, p.Iyy, p.Izz)  # Eq. 19
            generalised = tau if printed else W.T @ tau  # Eq. 20 as printed / ERRATA E7
            return np.concatenate([v, acc, eta_dot, np.linalg.solve(J, generalised - C @ eta_dot)])

        return f

    s0 = np.zeros(12)
    s0[0:3] = S4_XI0
    s0[6:9] = np.radians(S4_ETA0_DEG)
    out = {}
    for name, printed in (("printed", True), ("corrected", False)):
        sol = solve_ivp(rhs(printed), (0.0, seconds), s0, method="RK45", rtol=1e-9, atol=1e-11)
        if not sol.success:
            raise RuntimeError(f"ERRATA E7 check ({name} Eq. 20) failed to integrate: {sol.message}")
        out[name] = sol.y[0:3, -1].tolist()
    return out


def section4(progress: bool = True) -> SectionResult:
    """Stabilise from xi = (0, 0, 1) m, eta = (10, 10, 10) deg to z_d = 0, eta_d = 0 with Eq. 23 and Eq. 24."""
    p = VehicleParams()
    gains = StabilizationGains()
    model = _model(FORMULATION, p)
    model.reset(xi=S4_XI0, eta=np.radians(S4_ETA0_DEG))
    alloc = _Allocator(p)

    def command(m: QuadModel) -> np.ndarray:
        xi, v = m.xi, m.xi_dot
        T, tau = stabilization_pd(xi[2], v[2], m.eta, m.eta_dot, p, gains)  # Eq. 23, z_d = 0, eta_d = 0
        return alloc(T, tau)

    tr = _closed_loop(model, S4_SECONDS, command, "Section 4 (PD stabilisation)", progress)
    z0 = S4_XI0[2]
    a0 = math.radians(max(S4_ETA0_DEG))
    t5 = {"z": _settling_time(tr.t, tr.xi[:, 2], 0.05 * z0)}
    t2 = {"z": _settling_time(tr.t, tr.xi[:, 2], 0.02 * z0)}
    for i, name in enumerate(("phi", "theta", "psi")):
        t5[name] = _settling_time(tr.t, tr.eta[:, i], 0.05 * a0)
        t2[name] = _settling_time(tr.t, tr.eta[:, i], 0.02 * a0)
    i5 = int(np.searchsorted(tr.t, 5.0 - 1e-9))
    x_end, y_end = tr.xi[-1, 0], tr.xi[-1, 1]
    speed_end = float(np.linalg.norm(tr.xi_dot[-1, :2]))
    ang_t5 = max(t5["phi"], t5["theta"], t5["psi"])
    ang_t2 = max(t2["phi"], t2["theta"], t2["psi"])
    e7 = pd_flight_printed_vs_corrected(S4_SECONDS)
    e7_agree = float(np.max(np.abs(np.array(e7["corrected"]) - tr.xi[-1])))
    S, F6, F7 = "4", "Fig. 6", "Fig. 7"
    reading = "settling time to a 5 % band of the initial error; the paper's 5 s is read off a plot: +-0.5 s"
    rows = [
        _row(S, "z_settle", F6, "the altitude is stabilised to zero after 5 s", "5 s",
             f"z settles (5 % band, 5 cm) at {t5['z']:.2f} s (2 % band: {t2['z']:.2f} s); z(5 s) = "
             f"{tr.xi[i5, 2] * 100:.1f} cm", reading, t5["z"] <= 5.5,
             "the z loop of Eq. 23 with Table 2 gains (plus drag A_z/m) has poles at about -0.62 and -2.41 1/s: "
             "the slow one sets the tail", t5["z"]),
        _row(S, "angle_settle", F7, "the angles are stabilised to zero after 5 s", "5 s",
             f"phi / theta / psi settle (5 % band, 0.5 deg) at {t5['phi']:.2f} / {t5['theta']:.2f} / "
             f"{t5['psi']:.2f} s (2 % band: max {ang_t2:.2f} s)", reading, ang_t5 <= 5.5, "", ang_t5),
        _row(S, "x_drift",
             F6, "before it is stabilised the quadcopter has moved over 1 m in the direction of positive x",
             "> 1 m", f"x({S4_SECONDS:g} s) = {x_end:.3f} m (horizontal speed then {speed_end * 100:.1f} cm/s)",
             "x > 1 m", x_end > 1.0,
             f"ERRATA E7: with Eq. 20 as printed (tau_B without W_eta^T) the same flight ends at x = "
             f"{e7['printed'][0]:.3f} m, y = {e7['printed'][1]:.3f} m: the 'over 1 m' needs the correction "
             f"(an independent solve_ivp run of the corrected form agrees with the model to {e7_agree * 1000:.2f} mm)",
             x_end),
        _row(S, "y_drift", F6, "... and 0.5 m in the direction of negative y", "-0.5 m",
             f"y({S4_SECONDS:g} s) = {y_end:.3f} m", "-0.6 m < y < -0.4 m (one significant digit in the paper)",
             -0.6 < y_end < -0.4, "", y_end),
    ]
    record = {
        "formulation": FORMULATION.value,
        "seconds": S4_SECONDS,
        "xi0_m": list(S4_XI0),
        "eta0_deg": list(S4_ETA0_DEG),
        "gains": asdict(gains),
        "settling_5pct_s": t5,
        "settling_2pct_s": t2,
        "final_xi_m": tr.xi[-1].round(4).tolist(),
        "allocation_saturated_steps": alloc.saturated_steps,
        "errata_e7_final_xi_m": {**e7, "corrected_vs_model_max_diff_m": e7_agree},
    }
    experiment = "Section 4: PD stabilisation from a disturbed attitude"
    figures = {
        "fig05_control_inputs.png": partial(plots.rotor_speeds, t=tr.t, w=tr.w,
                                            title=f"Fig. 5 - {experiment}: control inputs"),
        "fig06_positions.png": partial(plots.positions, t=tr.t, xi=tr.xi, title=f"Fig. 6 - {experiment}: positions"),
        "fig07_angles.png": partial(plots.angles, t=tr.t, eta=tr.eta, title=f"Fig. 7 - {experiment}: angles"),
    }
    return SectionResult(S, "Section 4: PD stabilisation", rows, record, figures)


# ---------------------------------------------------------------------------------------------------------------------
# Section 5.1: jounce plan, inverse dynamics, open-loop flight (Fig. 10-13)

JOUNCE_EXAMPLE = (1.0, 0.5, 2.0)
"""The paper's example: a = 1 m/s^4, b = 0.5 s, c = 2 s (jounce of x only)."""
S5_SECONDS = 8.0
"""The 6 s plan and 2 s at rest after it."""


@dataclass
class _Plan:
    """The Section 5 reference: x from the jounce profile, y = z = psi = 0, sampled every dt."""

    profile: JounceProfile
    t: np.ndarray
    pos: np.ndarray
    vel: np.ndarray
    acc: np.ndarray
    jerk: np.ndarray
    snap: np.ndarray


def _example_plan(seconds: float = S5_SECONDS) -> _Plan:
    profile = JounceProfile(*JOUNCE_EXAMPLE)
    t = np.arange(_steps(seconds) + 1) * DT
    pos, vel, acc, jerk, snap = profile.all(t)
    return _Plan(profile, t, pos, vel, acc, jerk, snap)


def _as_xyz(x: np.ndarray) -> np.ndarray:
    out = np.zeros((x.size, 3))
    out[:, 0] = x
    return out


def _corr(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.corrcoef(a, b)[0, 1])


def section51(progress: bool = True) -> SectionResult:
    """Plan x with the jounce generator, invert the dynamics to rotor speeds, fly them open loop."""
    p = VehicleParams()
    plan = _example_plan()
    ff = feedforward_rotor_speeds(plan.t, _as_xyz(plan.acc), _as_xyz(plan.vel), np.zeros(plan.t.size), p)
    model = _model(FORMULATION, p)
    model.reset()
    n = plan.t.size - 1
    rec = _Recorder()
    with _progress("Section 5.1 (open loop)", n, progress) as bar:
        for i in range(n):
            if i % RECORD_EVERY == 0:
                rec.sample(model, ff.w[i])
            model.step(ff.w[i], 1)  # w of sample i held over [t_i, t_i + dt]
            if (i + 1) % 2000 == 0:
                bar.update(2000)
        bar.update(n % 2000)
    rec.sample(model, ff.w[n])
    tr = rec.trace()
    idx = np.rint(tr.t / DT).astype(int)
    x_plan = plan.pos[idx]
    err_x = float(np.max(np.abs(tr.xi[:, 0] - x_plan)))
    yz = float(np.max(np.abs(tr.xi[:, 1:])))
    # Cruise: acceleration zero, theta holds the drag of the cruise speed V: tan(theta) = A_x V / (m g) (Eq. 26-27).
    prof = plan.profile
    cruise = (tr.t > 4 * prof.b + 0.1 * prof.c) & (tr.t < 4 * prof.b + 0.9 * prof.c)
    theta_cruise = np.degrees(tr.eta[cruise, 1])
    theta_expected = math.degrees(math.atan(p.Ax * prof.cruise_speed / (p.m * p.g)))
    accel = tr.t < 4 * prof.b
    decel = (tr.t > 4 * prof.b + prof.c) & (tr.t < prof.duration)
    th = np.degrees(tr.eta[:, 1])
    # Shapes (Pearson correlation over the 6 s plan): w3 - w1 (the pitch torque) against the planned jounce,
    # theta against the planned acceleration; and against the drag-compensated versions (Eq. 27 differentiated).
    moving = tr.t <= prof.duration
    w31 = ff.w[idx[moving], 2] - ff.w[idx[moving], 0]
    snap, jerk, acc, vel = (a[idx[moving]] for a in (plan.snap, plan.jerk, plan.acc, plan.vel))
    c_w_snap = _corr(w31, snap)
    c_w_comp = _corr(w31, snap + p.Ax / p.m * jerk)
    c_th_acc = _corr(th[moving], acc)
    c_th_comp = _corr(th[moving], acc + p.Ax / p.m * vel)
    S = "5.1"
    rows = [
        _row(S, "x_match", "Fig. 12 vs 10(e)", "the simulated position x is the same as the planned position x",
             f"same ({prof.distance:.3f} m planned)", f"max |x_sim - x_plan| = {err_x * 1000:.3f} mm over "
             f"{S5_SECONDS:g} s", "< 1 % of the planned distance (6.7 mm, below the figure's resolution)",
             err_x < 0.01 * prof.distance,
             "open loop: w sample i held over [t_i, t_i + dt]; angle rates by np.gradient (ERRATA E7, E8, E9 used)",
             err_x),
        _row(S, "yz_zero", "Fig. 12", "the positions y and z stay as zeroes", "0", f"max |y|, |z| = {yz * 1000:.3f} mm",
             "< 1 mm", yz < 1e-3, "", yz),
        _row(S, "theta_cruise",
             "Fig. 13", "theta increases during the acceleration, then stabilises to a constant value to "
             "compensate the drag at the planned constant velocity", f"constant (atan(A_x V / m g) = "
             f"{theta_expected:.3f} deg)", f"max theta while accelerating {th[accel].max():.3f} deg; during "
             f"the cruise {theta_cruise.mean():.3f} deg (spread {np.ptp(theta_cruise):.1e} deg)",
             "cruise theta within 1 % of atan(A_x V / m g), spread < 0.01 deg, theta > 0 while accelerating",
             abs(theta_cruise.mean() / theta_expected - 1) < 0.01 and np.ptp(theta_cruise) < 0.01
             and th[accel].max() > theta_expected, "", float(theta_cruise.mean())),
        _row(S, "theta_decel",
             "Fig. 13", "finally the angle is changed to the opposite direction to decelerate to a halt",
             "theta < 0, then rest", f"min theta while decelerating {th[decel].min():.3f} deg; at the end "
             f"theta = {th[-1]:.2e} deg, |v| = {np.linalg.norm(tr.xi_dot[-1]) * 1000:.2f} mm/s",
             "theta < 0 while decelerating; |theta_end| < 0.01 deg and |v_end| < 1 mm/s",
             th[decel].min() < 0 and abs(th[-1]) < 0.01 and np.linalg.norm(tr.xi_dot[-1]) < 1e-3, "",
             float(th[decel].min())),
        _row(S, "w_shape", "Fig. 11 vs 10(a)", "the shapes of w1 and w3 are similar to the planned jounce; they differ "
             "because the drag caused by the velocity has to be compensated", "similar",
             f"corr(w3 - w1, jounce) = {c_w_snap:.4f}; with drag compensation, corr(w3 - w1, jounce + A_x/m "
             f"jerk) = {c_w_comp:.4f}", "corr > 0.9, and higher once drag is compensated",
             c_w_snap > 0.9 and c_w_comp > c_w_snap, "", c_w_snap),
        _row(S, "theta_shape",
             "Fig. 13 vs 10(c)", "the shape of theta follows the shape of the planned acceleration (differing "
             "by the drag compensation)", "follows", f"corr(theta, acc) = {c_th_acc:.4f}; corr(theta, acc + "
             f"A_x/m vel) = {c_th_comp:.4f}", "corr > 0.9, and higher once drag is compensated",
             c_th_acc > 0.9 and c_th_comp > c_th_acc, "", c_th_acc),
    ]
    record = {
        "jounce_a_b_c": list(JOUNCE_EXAMPLE),
        "planned_distance_m": prof.distance,
        "cruise_speed_m_s": prof.cruise_speed,
        "plan_duration_s": prof.duration,
        "seconds": S5_SECONDS,
        "feedforward_saturated_samples": int(ff.saturated.sum()),
        "rotor_speed_range_rad_s": [float(ff.w.min()), float(ff.w.max())],
    }
    pt = plan.t[::RECORD_EVERY]
    planned_xyz = _as_xyz(plan.pos[::RECORD_EVERY])
    planned_eta = ff.eta[::RECORD_EVERY]
    experiment = "Section 5.1: jounce trajectory flown open loop (inverse dynamics)"
    figures = {
        "fig10_planned_x.png": partial(
            plots.planned_derivatives, t=pt, snap=plan.snap[::RECORD_EVERY], jerk=plan.jerk[::RECORD_EVERY],
            acc=plan.acc[::RECORD_EVERY], vel=plan.vel[::RECORD_EVERY], pos=plan.pos[::RECORD_EVERY],
            title="Fig. 10 - Section 5.1: planned x from the jounce of Eq. 28 (a = 1, b = 0.5, c = 2)"),
        "fig11_control_inputs.png": partial(plots.rotor_speeds, t=tr.t, w=tr.w,
                                            title=f"Fig. 11 - {experiment}: control inputs"),
        "fig12_positions.png": partial(plots.positions, t=tr.t, xi=tr.xi, planned=planned_xyz, planned_t=pt,
                                       title=f"Fig. 12 - {experiment}: positions vs planned"),
        "fig13_angles.png": partial(plots.angles, t=tr.t, eta=tr.eta, planned=planned_eta, planned_t=pt,
                                    title=f"Fig. 13 - {experiment}: angles vs Eq. 26"),
    }
    return SectionResult(S, "Section 5.1: heuristic trajectory, open loop", rows, record, figures)


# ---------------------------------------------------------------------------------------------------------------------
# Section 5.2: the integrated PD controller following the same plan (Eq. 29-30, Table 3; Fig. 15-17)

S52_SECONDS = 12.0
"""The 6 s plan and 6 s after it, to see the fluctuation die out."""


def _measure(m: QuadModel) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(xi, xi_dot, xi_ddot, eta, eta_dot) of the model now; xi_ddot as in ``QuadState`` (Eq. 21 at this state)."""
    return m.xi, m.xi_dot, m.derivative()[3:6], m.eta, m.eta_dot


class _Tracker:
    """The integrated PD fed from the model each physics step: w = allocate(IntegratedPD(state, reference)).

    The reference is sampled on the physics grid in advance (``follow``): evaluating the jounce
    profile per step would cost more than the controller. The acceleration of Eq. 29 is the model's
    xi_ddot at the current state, i.e. the one produced by the previous command (ERRATA Q2: a sampled
    loop cannot know the acceleration of the command it is computing).
    """

    def __init__(self, p: VehicleParams, gains: IntegratedPDGains, period: float = DT) -> None:
        self.p = p
        self.period = period
        self.pd = IntegratedPD(gains)
        self.alloc = _Allocator(p)
        self._ref = np.zeros((1, 3, 3))
        self._first = 0

    def follow(self, pos: np.ndarray, vel: np.ndarray, acc: np.ndarray, first_step: int) -> None:
        """Track (N, 3) samples, sample k at physics step first_step + k; the last one is held after the end."""
        self._ref = np.stack([pos, vel, acc], axis=1)
        self._first = first_step

    def __call__(self, m: QuadModel) -> np.ndarray:
        xi, v, a, eta, eta_dot = _measure(m)
        pos, vel, acc = self._ref[min(max(m.steps - self._first, 0), len(self._ref) - 1)]
        out = self.pd.update(self.period, xi, v, a, eta, eta_dot, pos, vel, acc, 0.0, 0.0, self.p)  # psi_d = 0
        return self.alloc(out.T, out.tau)


def _sign_changes(x: np.ndarray) -> int:
    s = np.sign(x[np.abs(x) > 1e-9])
    return int(np.count_nonzero(s[1:] != s[:-1]))


def lateral_loop_poles(K_P: float, K_D: float, K_att_P: float, K_att_D: float, p: VehicleParams) -> np.ndarray:
    """Poles (1/s) of one horizontal axis under Eq. 29-30 with K_DD = 1, linearised about hover.

    Small angles: x_ddot = g theta - (A_x/m) x_dot (Eq. 21); Eq. 29 with the current acceleration,
    theta_c = d / g (Eq. 26), theta_c_dot its exact derivative; Eq. 30 drives theta_ddot. A check of
    Table 3's gains independent of the simulation.
    """
    g, a = p.g, p.Ax / p.m

    def f(s: np.ndarray) -> np.ndarray:
        x, v, th, thd = s
        acc = g * th - a * v  # Eq. 21
        jerk = g * thd - a * acc
        d = -K_P * x - K_D * v - acc  # Eq. 29, reference 0, K_DD = 1
        th_c, th_c_dot = d / g, (-K_P * v - K_D * acc - jerk) / g  # Eq. 26 linearised
        return np.array([v, acc, thd, K_att_P * (th_c - th) + K_att_D * (th_c_dot - thd)])  # Eq. 30

    A = np.array([f(e) for e in np.eye(4)]).T
    return np.linalg.eigvals(A)


def _fmt_poles(poles: np.ndarray) -> str:
    seen = sorted({(round(z.real, 2), round(abs(z.imag), 2)) for z in poles}, key=lambda z: -z[0])
    return ", ".join(f"{re:+.2f}" + (f" +-{im:.2f}j" if im else "") for re, im in seen)


def section52(progress: bool = True) -> SectionResult:
    """Follow the Fig. 10 plan (x only; y = z = psi = 0) with the integrated PD of Eq. 29-30, Table 3 gains."""
    p = VehicleParams()
    gains = IntegratedPDGains()  # Table 3 as printed, no feed-forward: Eq. 29 alone gives d
    prof = JounceProfile(*JOUNCE_EXAMPLE)
    ux = np.array([1.0, 0.0, 0.0])

    tracker = _Tracker(p, gains)
    grid = np.arange(_steps(S52_SECONDS) + 1) * DT
    pos, vel, acc, _, _ = prof.all(grid)
    tracker.follow(np.outer(pos, ux), np.outer(vel, ux), np.outer(acc, ux), first_step=0)
    model = _model(FORMULATION, p)
    model.reset()
    tr = _closed_loop(model, S52_SECONDS, tracker, "Section 5.2 (integrated PD)", progress)
    plan_pos = np.outer(prof.pos(tr.t), ux)
    err = tr.xi - plan_pos
    err_n = np.linalg.norm(err, axis=1)
    i6 = int(np.searchsorted(tr.t, 6.0 - 1e-9))
    after = tr.t >= 6.0 - 1e-9
    dist = prof.distance
    e6, e_after, e_before = float(err_n[i6]), float(err_n[after].max()), float(err_n[~after].max())
    t_1pct = _settling_time(tr.t, err_n, 0.01 * dist)
    flips = _sign_changes(err[after, 0])
    th = np.degrees(tr.eta[:, 1])
    th_flips = _sign_changes(th)
    # Fig. 13's theta: Eq. 26-27 on the same plan (the open-loop flight of Section 5.1 follows it to 1e-6 deg).
    d_plan = drag_compensated(np.outer(acc, ux), np.outer(vel, ux), p)
    th_open = np.degrees(np.arctan(d_plan[:, 0] / p.g))  # Eq. 26 with psi = 0, d_y = d_z = 0
    open_range, open_flips = float(np.ptp(th_open)), _sign_changes(th_open)
    # Rotor-speed oscillation: peak-to-peak of w3 - w1 (the pitch command) while accelerating vs the last 4 s.
    w31 = tr.w[:, 2] - tr.w[:, 0]
    acc_phase = tr.t <= 4 * prof.b
    late = tr.t >= tr.t[-1] - 4.0
    osc_acc, osc_late = float(np.ptp(w31[acc_phase])), float(np.ptp(w31[late]))
    # y: the plan keeps y_d = 0 and nothing excites y but round-off; watch its envelope (ERRATA Q1).
    y_early = float(np.abs(tr.xi[(tr.t >= 3.0) & (tr.t < 7.5), 1]).max())
    y_late = float(np.abs(tr.xi[tr.t >= 7.5, 1]).max())
    poles_printed = lateral_loop_poles(gains.K_y_P, gains.K_y_D, gains.K_theta_P, gains.K_theta_D, p)
    poles_x = lateral_loop_poles(gains.K_x_P, gains.K_x_D, gains.K_theta_P, gains.K_theta_D, p)
    z_max = float(np.abs(tr.xi[:, 2]).max())
    S = "5.2"
    rows = [
        _row(S, "close_6s", "Fig. 16", "the position of the quadcopter is close to the planned position after 6 s",
             "close after 6 s", f"|xi - xi_plan| at 6 s = {e6 * 100:.2f} cm; max after 6 s {e_after * 100:.2f} cm "
             f"(max before 6 s {e_before * 100:.2f} cm; planned travel {dist * 100:.1f} cm)",
             "max error after 6 s < 10 % of the planned travel", e_after < 0.1 * dist,
             "Table 3 gains as printed (K_y,P = 8.55 too, ERRATA Q1: see the y row), no feed-forward; "
             "acceleration in Eq. 29 from the previous command (ERRATA Q2)", e6),
        _row(S, "fluctuates",
             "Fig. 16", "but the position keeps fluctuating close to the planned values for several seconds",
             "fluctuates several s", f"x error changes sign {flips} times after 6 s; within 1 % of the travel "
             f"({dist * 1000 * 0.01:.1f} mm) only from {t_1pct:.2f} s", ">= 2 sign changes after 6 s and settling "
             "(1 %) later than 8 s", flips >= 2 and t_1pct > 8.0, "", t_1pct),
        _row(S, "angles_vary", "Fig. 17", "the angles vary greatly during the simulation to achieve the wanted "
             "positions, velocities and accelerations", "vary greatly (vs Fig. 13)",
             f"theta in [{th.min():.2f}, {th.max():.2f}] deg (range {np.ptp(th):.2f} deg), {th_flips} sign "
             f"reversals; open loop on the same plan (Fig. 13): range {open_range:.2f} deg, {open_flips} "
             "reversal(s)", "more reversals and a larger range of theta than the open-loop flight of the same plan",
             th_flips > open_flips and np.ptp(th) > open_range,
             "theta reverses more often but its range is smaller than open loop: without feed-forward Eq. 29 "
             "lags the plan and asks for gentler angles; the paper's larger swings may come from its (unstated) "
             "commanded angle rates in Eq. 30 or acceleration measurement" if np.ptp(th) <= open_range
             else "", float(np.ptp(th))),
        _row(S, "w_oscillate",
             "Fig. 15", "the control inputs oscillated during the acceleration but then their behaviour "
             "became more stable", "oscillate, then stable", f"peak-to-peak of w3 - w1: {osc_acc:.3f} rad/s while "
             f"accelerating (0-{4 * prof.b:g} s), {osc_late:.3f} rad/s in the last 4 s", "peak-to-peak while "
             "accelerating > 2 x that of the last 4 s", osc_acc > 2 * osc_late, "", osc_acc),
        _row(S, "yz_zero", "Fig. 16", "(y and z planned 0) the positions y and z stay at zero", "0 (same as Fig. 10)",
             f"max |z| = {z_max * 1000:.3f} mm; max |y| = {max(y_early, y_late):.1e} m, its envelope growing "
             f"{y_late / max(y_early, 1e-300):.1f} x from 3-7.5 s to 7.5-12 s", "max |y|, |z| < 1 mm",
             max(y_early, y_late, z_max) < 1e-3,
             f"but K_y,P = 8.55 (Table 3 as printed) makes the y loop unstable: linearised Eq. 29-30 poles "
             f"{_fmt_poles(poles_printed)} 1/s (x with K_x,P = 1.85: {_fmt_poles(poles_x)}); y only stays "
             "near 0 because nothing but round-off excites it. Supports ERRATA Q1 (8.55 a typo of 1.85)",
             max(y_early, y_late)),
    ]
    record = {
        "formulation": FORMULATION.value,
        "seconds": S52_SECONDS,
        "gains": asdict(gains),
        "error_at_6s_m": e6,
        "max_error_after_6s_m": e_after,
        "settling_1pct_s": t_1pct,
        "allocation_saturated_steps": tracker.alloc.saturated_steps,
        "acceleration_feedback": "model xi_ddot at the current state (produced by the previous command)",
    }
    pt = tr.t
    experiment = "Section 5.2: integrated PD tracking the jounce trajectory"
    figures = {
        "fig15_control_inputs.png": partial(plots.rotor_speeds, t=tr.t, w=tr.w,
                                            title=f"Fig. 15 - {experiment}: control inputs"),
        "fig16_positions.png": partial(plots.positions, t=tr.t, xi=tr.xi, planned=plan_pos, planned_t=pt,
                                       title=f"Fig. 16 - {experiment}: positions vs planned"),
        "fig17_angles.png": partial(plots.angles, t=tr.t, eta=tr.eta, title=f"Fig. 17 - {experiment}: angles"),
    }
    return SectionResult(S, "Section 5.2: integrated PD controller", rows, record, figures)


# ---------------------------------------------------------------------------------------------------------------------
# Fig. 14: checkpoint flight in the x-y plane with random disturbance forces

CHECKPOINTS_XY = ((0.0, 0.0), (2.5, 1.5), (5.0, -0.5), (7.5, 1.5), (10.0, 0.0))
"""Start, three checkpoints, finish (m, z = 0): a zig-zag over 10 m like the pattern of Fig. 14."""
ACCEPT_RADIUS = 0.25
"""A checkpoint counts as reached within this distance (m); the next leg is planned from there."""
LEG_V_MAX, LEG_A_MAX = 1.5, 1.0
"""Speed (m/s) and acceleration (m/s^2) limits of each jounce leg (Leg.plan)."""
GUST_SIGMA_N, GUST_TAU_S, GUST_UPDATE_S = 0.15, 1.0, 0.01
"""Horizontal disturbance force: Ornstein-Uhlenbeck per axis, standard deviation (N, 3 % of the weight),
correlation time (s), and how often it changes (s)."""
FIG14_TIMEOUT_S = 60.0
FIG14_HOLD = 10
"""Physics steps per control update in Fig. 14: the controller runs at 1 kHz (an autopilot's rate; physics
stays at dt = 1e-4 s). Sections 4 and 5.2 update the controller every physics step, as the paper's
single-loop simulation would."""
FIG14_GAINS = IntegratedPDGains(K_y_P=1.85, feedforward=True)
"""Table 3 with K_y,P = 1.85 (ERRATA Q1: 8.55 makes the y loop unstable, see Section 5.2) and the plan's
Eq. 27 feed-forward added to Eq. 29 (the legs are faster than the Section 5 example)."""


class _Gusts:
    """Random horizontal force on the vehicle (model.env E_FORCE), an Ornstein-Uhlenbeck process per axis.

    Drawn from the stationary distribution at the start and updated every ``update_steps`` physics steps.
    """

    def __init__(self, rng: np.random.Generator, sigma: float, tau: float, update_steps: int) -> None:
        self.rng = rng
        self.update_steps = update_steps
        self.decay = math.exp(-update_steps * DT / tau)
        self.kick = sigma * math.sqrt(1.0 - self.decay**2)
        self.force = sigma * rng.standard_normal(2)
        self._next = 0

    def apply(self, m: QuadModel) -> None:
        """Set the force for the coming steps (called before each control period)."""
        while m.steps >= self._next:
            if self._next:
                self.force = self.decay * self.force + self.kick * self.rng.standard_normal(2)
            self._next += self.update_steps
        m.env[E_FORCE : E_FORCE + 2] = self.force


class _CheckpointPilot:
    """Fig. 14's method: plan a jounce leg from where the vehicle is to the next checkpoint; when within
    the acceptance radius, switch to the next checkpoint and plan again from there."""

    def __init__(self, tracker: _Tracker, gusts: _Gusts, checkpoints: np.ndarray, radius: float) -> None:
        self.tracker = tracker
        self.gusts = gusts
        self.checkpoints = checkpoints
        self.radius = radius
        self.target = 1
        self.legs: list[Leg] = []
        self.reached: list[tuple[float, float]] = []
        """(time, distance to the checkpoint) when each was reached."""
        self.switch_points: list[np.ndarray] = []

    @property
    def done(self) -> bool:
        return self.target >= len(self.checkpoints)

    def _plan(self, m: QuadModel) -> None:
        leg = Leg.plan(m.xi, self.checkpoints[self.target], m.t, LEG_V_MAX, LEG_A_MAX)
        grid = m.t + np.arange(_steps(leg.duration) + 2) * DT
        pos, vel, acc, _, _ = leg.sample(grid)
        self.tracker.follow(pos, vel, acc, first_step=m.steps)
        self.legs.append(leg)

    def __call__(self, m: QuadModel) -> np.ndarray:
        self.gusts.apply(m)
        if not self.legs:
            self._plan(m)
        if not self.done:
            dist = float(np.linalg.norm(m.xi - self.checkpoints[self.target]))
            if dist < self.radius:
                self.reached.append((m.t, dist))
                self.target += 1
                if not self.done:
                    self.switch_points.append(m.xi[:2])
                    self._plan(m)
        return self.tracker(m)


def section14(seed: int = DEFAULT_SEED, progress: bool = True) -> SectionResult:
    """Checkpoint flight with random disturbance forces, re-planned legs tracked by the integrated PD."""
    p = VehicleParams()
    rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(1)[0])
    cps = np.array([(x, y, 0.0) for x, y in CHECKPOINTS_XY])
    tracker = _Tracker(p, FIG14_GAINS, period=FIG14_HOLD * DT)
    gusts = _Gusts(rng, GUST_SIGMA_N, GUST_TAU_S, _steps(GUST_UPDATE_S))
    pilot = _CheckpointPilot(tracker, gusts, cps, ACCEPT_RADIUS)
    model = _model(FORMULATION, p)
    model.reset(xi=cps[0])
    tr = _closed_loop(model, FIG14_TIMEOUT_S, pilot, "Fig. 14 (checkpoint flight)", progress,
                      stop=lambda m: pilot.done, hold=FIG14_HOLD)
    n_cp = len(cps) - 1
    n_reached = len(pilot.reached)
    # The reference actually tracked, rebuilt from the legs: leg j from its t0 until the next leg's t0.
    starts = [leg.t0 for leg in pilot.legs] + [math.inf]
    ref = np.empty_like(tr.xi)
    for j, leg in enumerate(pilot.legs):
        sel = (tr.t >= starts[j] - 1e-12) & (tr.t < starts[j + 1] - 1e-12)
        ref[sel] = leg.sample(tr.t[sel])[0]
    dev = np.linalg.norm(tr.xi - ref, axis=1)
    off_cp = [float(np.linalg.norm(leg.start - cps[j])) for j, leg in enumerate(pilot.legs)]
    S, F = "14", "Fig. 14"
    t_end = pilot.reached[-1][0] if pilot.done else math.inf
    rows = [
        _row(S, "all_reached",
             F, "after going through all of the checkpoints, the quadcopter reaches the final destination",
             f"all {n_cp} (checkpoints and finish)", f"{n_reached} of {n_cp} reached, finish at {t_end:.2f} s "
             f"(acceptance radius {ACCEPT_RADIUS} m)", f"all reached within {FIG14_TIMEOUT_S:g} s",
             n_reached == n_cp, "legs tracked by the integrated PD (Table 3, K_y,P = 1.85, feed-forward on) "
             "where the paper flies them open loop; seeded random forces", n_reached),
        _row(S, "deviates",
             F, "because of random and unmodelled forces the realised position (X) differs from the planned "
             "one, and each new leg is calculated from the current, inaccurate location", "differs; re-planned",
             f"max |xi - planned| = {dev.max() * 100:.1f} cm (rms {np.sqrt(np.mean(dev**2)) * 100:.1f} cm); legs 2-"
             f"{len(pilot.legs)} start {', '.join(f'{d * 100:.0f}' for d in off_cp[1:])} cm from their checkpoint",
             f"max deviation > 1 cm and every re-planned leg starts off its checkpoint, within {ACCEPT_RADIUS} m",
             dev.max() > 0.01 and all(0.0 < d < ACCEPT_RADIUS for d in off_cp[1:]), "", float(dev.max())),
    ]
    record = {
        "seed": seed,
        "rng": "numpy SeedSequence(seed).spawn(1)[0] -> default_rng (PCG64)",
        "checkpoints_xy_m": [list(c) for c in CHECKPOINTS_XY],
        "acceptance_radius_m": ACCEPT_RADIUS,
        "leg_limits": {"v_max_m_s": LEG_V_MAX, "a_max_m_s2": LEG_A_MAX},
        "disturbance": {"kind": "Ornstein-Uhlenbeck horizontal force", "sigma_N": GUST_SIGMA_N,
                        "tau_s": GUST_TAU_S, "update_s": GUST_UPDATE_S},
        "gains": asdict(FIG14_GAINS),
        "control_rate_hz": 1.0 / (FIG14_HOLD * DT),
        "reached": [{"checkpoint": i + 1, "t_s": round(t, 4), "distance_m": round(d, 4)}
                    for i, (t, d) in enumerate(pilot.reached)],
        "legs": [{"t0_s": round(leg.t0, 4), "start_m": leg.start.round(4).tolist(), "end_m": leg.end.tolist(),
                  "duration_s": round(leg.duration, 4)} for leg in pilot.legs],
        "allocation_saturated_steps": tracker.alloc.saturated_steps,
    }
    planned = [leg.sample(leg.t0 + np.linspace(0.0, leg.duration, 200))[0][:, :2] for leg in pilot.legs]
    switch = np.array(pilot.switch_points).reshape(-1, 2)
    experiment = "Section 5.1: checkpoint flight with re-planned legs"
    figures = {
        "fig14_checkpoints.png": partial(
            plots.checkpoint_flight, checkpoints=cps[:, :2], flown=tr.xi[:, :2], planned_legs=planned,
            switch_points=switch, radius=ACCEPT_RADIUS,
            title=f"Fig. 14 - {experiment}: random forces, seed {seed}"),
    }
    return SectionResult(S, "Fig. 14: checkpoint flight with disturbances", rows, record, figures)


# ---------------------------------------------------------------------------------------------------------------------
# Running, results files, command line

DEFAULT_OUT = Path("out/reproduce")
_RUNNERS: dict[str, Callable[[int, bool], SectionResult]] = {
    "3": lambda seed, progress: section3(progress),
    "4": lambda seed, progress: section4(progress),
    "5.1": lambda seed, progress: section51(progress),
    "5.2": lambda seed, progress: section52(progress),
    "14": section14,
}


@dataclass
class Report:
    """Everything one reproduction run produced."""

    sections: list[SectionResult]
    seed: int
    elapsed_s: float
    files: list[Path]

    @property
    def rows(self) -> list[Row]:
        return [r for s in self.sections for r in s.rows]

    @property
    def all_reproduced(self) -> bool:
        return all(r.verdict == REPRODUCED for r in self.rows)


def parse_sections(names: Sequence[str]) -> list[str]:
    """The sections to run, in the paper's order; ValueError naming any unknown one. Empty = all."""
    unknown = [n for n in names if n not in SECTIONS]
    if unknown:
        raise ValueError(f"unknown section(s) {', '.join(repr(n) for n in unknown)}: choose from {', '.join(SECTIONS)}")
    return [s for s in SECTIONS if s in names] if names else list(SECTIONS)


def _jsonable(x):
    """Plain JSON values (numpy scalars and arrays to Python, non-finite floats to strings)."""
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        x = float(x)
        return x if math.isfinite(x) else str(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.bool_,)):
        return bool(x)
    return x


def _md_cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def results_markdown(report: Report) -> str:
    """results.md: the table of statements, then what was chosen for each section."""
    rows = report.rows
    n_ok = sum(r.verdict == REPRODUCED for r in rows)
    lines = [
        "# Reproduction of Luukkonen (2011), \"Modelling and control of quadcopter\"",
        "",
        f"{n_ok} of {len(rows)} statements reproduced. Model: `quadcore.model.quadmodel.QuadModel`, "
        f"{FORMULATION.value} (ERRATA E6, E7), dt = {DT:g} s, Table 1 parameters, RK4; seed {report.seed}; "
        f"wall time {report.elapsed_s:.1f} s "
        f"({', '.join(f'{s.key}: {s.elapsed_s:.1f} s' for s in report.sections)}).",
        "",
        "| Section | Figure | Statement of the paper | Paper | Measured | Verdict | Criterion | Note |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        verdict = f"**{r.verdict}**" if r.verdict == DIFFERS else r.verdict
        lines.append("| " + " | ".join(_md_cell(c) for c in (r.section, r.figures, r.statement, r.paper, r.measured,
                                                                verdict, r.criterion, r.note)) + " |")
    for s in report.sections:
        lines += ["", f"## {s.title}", "", f"Wall time {s.elapsed_s:.1f} s. Figures: "
                  + ", ".join(f"`{name}`" for name in s.figures) + ".", ""]
        if s.key == "3":
            lines += ["| phase end | t (s) | x, y, z (m) | phi, theta, psi (deg) |", "|---|---|---|---|"]
            for ph in s.record["phase_ends"]:
                lines.append(f"| {ph['phase']} | {ph['t_s']:g} | {', '.join(f'{v:.4f}' for v in ph['xi_m'])} | "
                             f"{', '.join(f'{v:.3f}' for v in ph['eta_deg'])} |")
            lines.append("")
        lines += ["```json", json.dumps(_jsonable(s.record), indent=1), "```"]
    return "\n".join(lines) + "\n"


def results_json(report: Report) -> dict:
    return _jsonable({
        "paper": "Luukkonen 2011, Modelling and control of quadcopter",
        "model": {"formulation": FORMULATION.value, "cross_check": CROSS_CHECK.value, "dt_s": DT,
                  "params": asdict(VehicleParams())},
        "seed": report.seed,
        "elapsed_s": report.elapsed_s,
        "reproduced": sum(r.verdict == REPRODUCED for r in report.rows),
        "statements": len(report.rows),
        "rows": [asdict(r) for r in report.rows],
        "sections": {s.key: {"title": s.title, "elapsed_s": s.elapsed_s, "figures": list(s.figures),
                             "record": s.record} for s in report.sections},
    })


def run(
    sections: Sequence[str] = SECTIONS,
    out: Path = DEFAULT_OUT,
    seed: int = DEFAULT_SEED,
    progress: bool = True,
    echo: Callable[[str], None] | None = print,
) -> Report:
    """Run the sections, draw their figures into ``out`` and write results.json and results.md there."""
    keys = parse_sections(list(sections))
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    results, files = [], []
    for key in keys:
        t0 = time.perf_counter()
        res = _RUNNERS[key](seed, progress)
        res.elapsed_s = time.perf_counter() - t0
        for name, draw in res.figures.items():
            files.append(draw(out / name))
        results.append(res)
        if echo:
            ok = sum(r.verdict == REPRODUCED for r in res.rows)
            echo(f"{res.title}: {ok} of {len(res.rows)} statements reproduced ({res.elapsed_s:.1f} s)")
    report = Report(results, seed, time.perf_counter() - start, files)
    (out / "results.json").write_text(json.dumps(results_json(report), indent=1) + "\n")
    (out / "results.md").write_text(results_markdown(report))
    report.files += [out / "results.json", out / "results.md"]
    if echo:
        echo(f"{sum(r.verdict == REPRODUCED for r in report.rows)} of {len(report.rows)} statements reproduced in "
             f"{report.elapsed_s:.1f} s; results in {out / 'results.md'}")
    return report


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="quad-sim reproduce",
        description="Reproduce the experiments of Luukkonen (2011) and compare each statement with ours. "
        "Exit status: 0 done, 1 some statement differs and --strict was given, 2 bad usage or unwritable --out.",
    )
    ap.add_argument("sections", nargs="*", metavar="SECTION",
                    help=f"sections to run: {', '.join(SECTIONS)} (default: all)")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"output folder (default: {DEFAULT_OUT})")
    ap.add_argument("--seed", type=int, default=DEFAULT_SEED,
                    help=f"seed of the Fig. 14 disturbances (default: {DEFAULT_SEED})")
    ap.add_argument("--no-progress", action="store_true", help="no progress bars")
    ap.add_argument("--strict", action="store_true", help="exit with status 1 if any statement differs")
    return ap


def main(argv: list[str] | None = None) -> int:
    """``quad-sim reproduce [SECTION ...] [--out DIR] [--seed N] [--no-progress] [--strict]``: the exit status."""
    ap = build_parser()
    try:
        args = ap.parse_args(argv)
    except SystemExit as exc:  # argparse has printed its message (or --help)
        return int(exc.code or 0)
    try:
        sections = parse_sections(args.sections)
    except ValueError as exc:
        print(f"quad-sim reproduce: error: {exc}", file=sys.stderr)
        return 2
    if args.seed < 0:
        print(f"quad-sim reproduce: error: --seed must be >= 0, got {args.seed}", file=sys.stderr)
        return 2
    try:
        report = run(sections, args.out, args.seed, progress=not args.no_progress)
    except OSError as exc:
        print(f"quad-sim reproduce: error: cannot write to {args.out}: {exc}", file=sys.stderr)
        return 2
    return 1 if args.strict and not report.all_reproduced else 0


if __name__ == "__main__":
    sys.exit(main())
