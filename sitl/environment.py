"""The simulated world around the vehicle: wind, turbulence, gusts, pushes, rotor faults, plant errors.

Everything is driven by the SIM_* parameters (ArduPilot SITL's names and units where
ArduPilot has them, docs/conventions.md "Simulator parameters"), so a ground station or a
scenario file changes the world at run time. Once per control period the SITL server calls
``Environment.step`` and holds the returned vector (``quadcore.model.dynamics`` E_* layout) for that
period; ``plant_params`` is the vehicle the model integrates, which may differ from the one the
autopilot believes in.

Frames: the model frame is x North, y West, z Up; NED = (x, -y, -z); body FRD = (x, -y, -z) of
the paper's body axes.

Randomness: one ``numpy.random.Generator`` (the one passed in) and a fixed number of draws per
step (``DRAWS_PER_STEP``), whatever the parameters, so a run is a function of its seed and its
parameter history, and changing one disturbance (say the random force) leaves the turbulence
sample path of the same seed unchanged. The draws are made ``BLOCK`` steps at a time (one call
instead of one per step); a Generator fills a block in the order of the per-step draws, so the
numbers are the same, only the generator runs ahead by up to a block.

Design choices (documented here so scripts can rely on them):

* Steady wind: ArduPilot's formula, SIM_WIND_DIR the direction it blows from, SIM_WIND_DIR_Z > 0
  blowing upward. Changes apply at once (ramp them with a scenario file for a smooth change).
* Turbulence: Dryden, MIL-F-8785C 3.7.2.3 / MIL-HDBK-1797 low-altitude form (scales from the
  height above ground, vertical sigma per the standard's ratio, about half of SIM_WIND_TURB near
  the ground), exact discretisation of the shaping filters; see ``_DrydenComponent``.
* Gust: full 1-cosine (``one_minus_cosine``). Setting SIM_GUST_START schedules one gust (-1 = now);
  SIM_GUST_SPD, _DIR and _DUR are read when the gust begins; a new start replaces a pending or
  running gust; 0 cancels; at the end SIM_GUST_START returns to 0.
* Push / twist: ArduPilot's semantics: setting SIM_SHOVE_TIME / SIM_TWIST_TIME (ms) starts it now
  with the SIM_SHOVE_* / SIM_TWIST_* values in effect, and the time returns to 0 when it is over.
  ``drain_param_changes`` lists such self-made changes for the server to report.
* Timed events enter each step as their mean over the step, so impulses are exact at any rate.
* Payload: a point mass at the centre of mass (adds mass, not inertia); SIM_INERTIA_SCL models an
  inertia error separately. Plant errors never touch the autopilot's own model.
* SIM_THRUST_SCALE / SIM_DRAG_SCALE / SIM_YAWDRAG_SCL / SIM_INERTIA_SCL multiply k, (A_x, A_y,
  A_z), b and (Ixx, Iyy, Izz). (The 16-character MAVLink limit shortens the last two names.)

Pure computation: no I/O, no clocks; time is the simulated time the caller passes in (the
simulator counts it from the vehicle's first arming).
"""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from quadcore.sim_params import SIM_PARAM_BY_NAME, SIM_PARAMS, SimParamDef, validate_sim_param
from quadcore.model.dynamics import E_FORCE, E_MUL, E_TORQUE, E_WIND, ENV_SIZE
from quadcore.model.params import VehicleParams

if (E_WIND, E_FORCE, E_TORQUE, E_MUL, ENV_SIZE) != (0, 3, 6, 9, 13):  # Environment.step writes this layout
    raise ImportError("sitl.environment expects the E_* layout wind(3), force(3), torque(3), rotor multipliers(4)")

FT = 0.3048
"""One foot, m (MIL-F-8785C states its turbulence scales in feet)."""


_PLANT_PARAMS = frozenset(
    {"SIM_PAYLOAD_KG", "SIM_THRUST_SCALE", "SIM_DRAG_SCALE", "SIM_YAWDRAG_SCL", "SIM_INERTIA_SCL"}
)
_WIND_PARAMS = frozenset({"SIM_WIND_SPD", "SIM_WIND_DIR", "SIM_WIND_DIR_Z"})
_ROTOR_PARAMS = frozenset({"SIM_ENGINE_FAIL", "SIM_ENGINE_MUL"})

DRAWS_PER_STEP = 7
"""Standard normals each step consumes: 1 (u turbulence) + 2 (v) + 2 (w) + 2 (random force)."""
BLOCK = 250
"""Steps of random numbers drawn at a time (one second at 250 Hz)."""

H_MIN = 10.0 * FT
"""Lowest height used for the turbulence scales, m: MIL-F-8785C's low-altitude model starts at 10 ft."""
V_MIN = 1.0
"""Lowest airspeed used for the turbulence time scales, m/s (Dryden's frozen-field model needs V > 0;
below it the turbulence is a field drifting past a hovering vehicle at 1 m/s)."""


def wind_from_direction(speed: float, from_deg: float, vertical_deg: float = 0.0) -> np.ndarray:
    """Wind velocity in the model frame (x N, y W, z up) of a wind blowing from ``from_deg``.

    ArduPilot's SIM_Aircraft::update_wind builds the NED vector (cos d cos z, sin d cos z, sin z) * V
    pointing where the wind comes from; the air moves the other way. A wind from North is (-V, 0, 0).
    """
    return np.array(_wind_tuple(speed, from_deg, vertical_deg))


def _wind_tuple(speed: float, from_deg: float, vertical_deg: float) -> tuple[float, float, float]:
    if speed == 0.0:
        return _ZERO3
    d, z = math.radians(from_deg), math.radians(vertical_deg)
    c = speed * math.cos(z)
    return (-c * math.cos(d), c * math.sin(d), speed * math.sin(z))


_ZERO3 = (0.0, 0.0, 0.0)
_GUST_EARLIEST = 1e-6  # s; SIM_GUST_START = 0 means none, so gust start times are > 0


def one_minus_cosine(tau: float, duration: float, amplitude: float) -> float:
    """Full 1-cosine discrete gust: (A/2)(1 - cos(2 pi tau / D)) for 0 <= tau <= D, else 0.

    MIL-F-8785C 3.7.4 gives the half-wave ramp (V_m/2)(1 - cos(pi x / d_m)) to a plateau; this
    is that ramp over d_m = D/2 followed by its mirror image, the shape of MIL-HDBK-1797's and
    CS/FAR-25.341's discrete gust: zero at both ends, peak A at D/2.
    """
    if tau <= 0.0 or tau >= duration:
        return 0.0
    return 0.5 * amplitude * (1.0 - math.cos(2.0 * math.pi * tau / duration))


def _one_minus_cosine_mean(t0: float, t1: float, duration: float, amplitude: float) -> float:
    """Mean of ``one_minus_cosine`` over [t0, t1] (t1 > t0): the exact zero-order hold of the gust."""
    a, b = max(t0, 0.0), min(t1, duration)
    if b <= a:
        return 0.0
    w = 2.0 * math.pi / duration
    integral = (b - a) - (math.sin(w * b) - math.sin(w * a)) / w
    return 0.5 * amplitude * integral / (t1 - t0)


# The turbulence arithmetic below runs every control period and is compiled (it was two thirds
# of Environment.step in Python). Numba emits the same IEEE operations in the same order, with the
# same libm exp/expm1/pow, as CPython, so the numbers are bit for bit those of the Python code.
@njit(cache=True, error_model="numpy")
def dryden_scales(h: float) -> tuple[float, float, float]:
    """(L_u, L_w, sigma_w / sigma_u) of the Dryden model at height h above ground (m); L in m.

    MIL-F-8785C 3.7.2.3 / MIL-HDBK-1797 low altitude (h < 1000 ft): L_w = h,
    L_u = L_v = h / (0.177 + 0.000823 h)^1.2, sigma_u / sigma_w = 1 / (0.177 + 0.000823 h)^0.4
    (h in ft). Above 2000 ft: L = 1750 ft, isotropic; in between, linear interpolation (MIL-HDBK-1797).
    Heights below 10 ft are clamped to 10 ft, the model's lower limit.
    """
    h_ft = max(h / FT, 10.0) if math.isfinite(h) else 10.0
    if h_ft <= 1000.0:
        d = 0.177 + 0.000823 * h_ft
        return h_ft / d**1.2 * FT, h_ft * FT, d**0.4
    f = min((h_ft - 1000.0) / 1000.0, 1.0)
    L = (1000.0 + f * 750.0) * FT
    return L, L, 1.0


@njit(cache=True, error_model="numpy")
def _exp_integrals(h: float) -> tuple[float, float, float]:
    """(I0, I1, I2) with I_n = integral_0^h u^n e^{-2u} du, accurate also for tiny h."""
    if h < 1e-3:
        # Taylor series sum_k (-2)^k / k! h^(n+k+1) / (n+k+1); the next terms are below 1e-12 relative.
        h2 = h * h
        h3 = h2 * h
        return (
            h - h2 + (2.0 / 3.0) * h3 - h3 * h / 3.0,
            0.5 * h2 - (2.0 / 3.0) * h3 + 0.5 * h3 * h - (4.0 / 15.0) * h3 * h2,
            h3 / 3.0 - 0.5 * h3 * h + 0.4 * h3 * h2 - (2.0 / 9.0) * h3 * h3,
        )
    # Closed forms written with E = e^{-2h} - 1 (expm1) so the small differences keep their digits.
    e = math.expm1(-2.0 * h)
    p1 = 0.5 * h
    p2 = 0.5 * h * h + p1
    return -0.5 * e, -p1 - (p1 + 0.25) * e, -p2 - (p2 + 0.25) * e


@njit(cache=True, error_model="numpy")
def _advance_first_order(x1: float, h: float, n0: float) -> float:
    """The first-order (u) filter state after dt = h T: an exact Ornstein-Uhlenbeck step, variance stays 1."""
    return math.exp(-h) * x1 + math.sqrt(-math.expm1(-2.0 * h)) * n0


@njit(cache=True, error_model="numpy")
def _advance_second_order(x1: float, x2: float, h: float, n0: float, n1: float) -> tuple[float, float]:
    """The second-order (v, w) filter states after dt = h T with two standard normals.

    x1' = (-x1 + sqrt(T) w) / T, x2' = (x1 - x2) / T, y = sqrt(3) x1 + (1 - sqrt(3)) x2:
    transition [[a, 0], [h a, a]], noise covariance I_n integrals (Van Loan, closed form).
    """
    a = math.exp(-h)
    q11, q12, q22 = _exp_integrals(h)
    l11 = math.sqrt(q11)
    l21 = q12 / l11
    l22 = math.sqrt(max(q22 - l21 * l21, 0.0))
    return a * x1 + l11 * n0, a * (h * x1 + x2) + l21 * n0 + l22 * n1


_SQRT3 = math.sqrt(3.0)


@njit(cache=True, error_model="numpy")
def _second_order_output(x1: float, x2: float) -> float:
    return _SQRT3 * x1 + (1.0 - _SQRT3) * x2


TURB_U, TURB_V1, TURB_V2, TURB_W1, TURB_W2 = 0, 1, 2, 3, 4
"""Layout of the Dryden filter states array: u (first order), then (x1, x2) of v and of w."""


@njit(cache=True, error_model="numpy")
def _turbulence_step(s, noise, xi, xi_dot, alt0, mean_x, mean_y, mean_z, dt, sigma_u, ex, ey):
    """Dryden turbulence (model frame) held over one step of dt, then the filters advanced by dt.

    s: the filter states (TURB_U, TURB_V1, TURB_V2, TURB_W1, TURB_W2), updated in place; noise:
    the step's standard normals (turbulence uses the first five); xi, xi_dot: position and
    velocity, model frame; alt0: height of the model origin above the ground, m; mean_*: mean
    wind, m/s; (ex, ey): unit vector the wind blows toward (the u axis). Returns (turbulence x,
    y, z in m/s, T_u, T_w, V).

    Axes per MIL-F-8785C low altitude: u along the horizontal mean wind (the direction
    SIM_WIND_DIR blows toward, even at zero speed, so a wind-speed ramp does not rotate the
    field), v horizontal across it, w vertical. Time scales T = L / V, V the airspeed relative to
    the mean wind (clamped to V_MIN), L from the height above ground.
    """
    L_u, L_w, ratio = dryden_scales(xi[2] + alt0)
    rx, ry, rz = xi_dot[0] - mean_x, xi_dot[1] - mean_y, xi_dot[2] - mean_z
    V = math.sqrt(rx * rx + ry * ry + rz * rz)
    V = V if V > V_MIN and math.isfinite(V) else V_MIN
    T_u, T_w = L_u / V, L_w / V
    sigma_w = sigma_u * ratio
    u = s[TURB_U]
    lat = _second_order_output(s[TURB_V1], s[TURB_V2])
    w = _second_order_output(s[TURB_W1], s[TURB_W2])
    tx, ty, tz = sigma_u * (u * ex - lat * ey), sigma_u * (u * ey + lat * ex), sigma_w * w
    h_u, h_w = dt / T_u, dt / T_w
    s[TURB_U] = _advance_first_order(s[TURB_U], h_u, noise[0])
    s[TURB_V1], s[TURB_V2] = _advance_second_order(s[TURB_V1], s[TURB_V2], h_u, noise[1], noise[2])  # L_v = L_u
    s[TURB_W1], s[TURB_W2] = _advance_second_order(s[TURB_W1], s[TURB_W2], h_w, noise[3], noise[4])
    return tx, ty, tz, T_u, T_w, V


# The step's inputs the kernel reads (``Environment._k``): parameters, written when they change, and
# the timed events' means, written only while a gust, push or twist runs (zero otherwise).
K_ALT0, K_SIGMA_U, K_EX, K_EY, K_STEADY, K_GUST, K_PUSH, K_TWIST, K_SIGMA_F, K_FRND, K_MUL = (
    0, 1, 2, 3, 4, 7, 10, 13, 16, 17, 19)
K_SIZE = 23
# The step's parts (``Environment.last_components``), written by the kernel.
C_STEADY, C_GUST, C_TURB, C_PUSH, C_RND, C_TWIST, C_SCALES = 0, 3, 6, 9, 12, 15, 18
C_SIZE = 21


@njit(cache=True, error_model="numpy")
def _env_step(s, noise_blk, row, random, xi, xi_dot, dt, k, out, parts):
    """The environment (E_* layout) into out and its parts into parts: one compiled call a step.

    s: the Dryden filter states (advanced in place when ``random``); noise_blk[row]: the step's
    standard normals; k: the K_* inputs. The same operations in the same order as the Python
    this replaced (mean = steady + gust, wind = mean + turbulence, force = push + random force),
    so the results are bit for bit the same.
    """
    mx = k[K_STEADY] + k[K_GUST]
    my = k[K_STEADY + 1] + k[K_GUST + 1]
    mz = k[K_STEADY + 2] + k[K_GUST + 2]
    if random:
        tx, ty, tz, T_u, T_w, V = _turbulence_step(s, noise_blk[row], xi, xi_dot, k[K_ALT0], mx, my, mz, dt,
                                                   k[K_SIGMA_U], k[K_EX], k[K_EY])  # fmt: skip
    else:
        tx, ty, tz, T_u, T_w, V = 0.0, 0.0, 0.0, math.inf, math.inf, 0.0
    sigma_f = k[K_SIGMA_F]
    rx, ry, rz = sigma_f * k[K_FRND], sigma_f * k[K_FRND + 1], 0.0
    out[0] = mx + tx
    out[1] = my + ty
    out[2] = mz + tz
    out[3] = k[K_PUSH] + rx
    out[4] = k[K_PUSH + 1] + ry
    out[5] = k[K_PUSH + 2] + rz
    for i in range(3):
        out[6 + i] = k[K_TWIST + i]
    for i in range(4):
        out[9 + i] = k[K_MUL + i]
    for i in range(3):
        parts[C_STEADY + i] = k[K_STEADY + i]
        parts[C_GUST + i] = k[K_GUST + i]
        parts[C_PUSH + i] = k[K_PUSH + i]
        parts[C_TWIST + i] = k[K_TWIST + i]
    parts[C_TURB], parts[C_TURB + 1], parts[C_TURB + 2] = tx, ty, tz
    parts[C_RND], parts[C_RND + 1], parts[C_RND + 2] = rx, ry, rz
    parts[C_SCALES], parts[C_SCALES + 1], parts[C_SCALES + 2] = T_u, T_w, V


class _DrydenComponent:
    """One Dryden turbulence component with unit variance, discretised exactly (zero-order hold).

    first order (longitudinal u): H(s) ~ 1 / (1 + T s), autocorrelation e^{-tau/T};
    second order (lateral v, vertical w): H(s) ~ (1 + sqrt(3) T s) / (1 + T s)^2, autocorrelation
    (1 - tau / 2T) e^{-tau/T}; T = L / V. The states are scaled so their stationary covariance
    does not depend on T, so T (height, airspeed) may change every step without a transient,
    and the state starts stationary, so there is no warm-up.
    """

    def __init__(self, second_order: bool, n0: float, n1: float) -> None:
        self.second_order = second_order
        if second_order:
            # Stationary covariance [[1/2, 1/4], [1/4, 1/4]]: Cholesky factor times two normals.
            self.x1 = n0 / math.sqrt(2.0)
            self.x2 = n0 * math.sqrt(2.0) / 4.0 + n1 / math.sqrt(8.0)
        else:
            self.x1, self.x2 = n0, 0.0

    def output(self) -> float:
        if self.second_order:
            return _second_order_output(self.x1, self.x2)
        return self.x1

    def advance(self, h: float, n0: float, n1: float) -> None:
        """Advance by dt = h T with two standard normals (n1 unused by the first-order filter)."""
        if self.second_order:
            self.x1, self.x2 = _advance_second_order(self.x1, self.x2, h, n0, n1)
        else:
            self.x1 = _advance_first_order(self.x1, h, n0)


@dataclass(frozen=True)
class EnvComponents:
    """What the last ``Environment.step`` produced, split by cause (for logs and tests)."""

    t: float
    """Start of the held interval, s (sim time)."""
    wind_steady: np.ndarray
    """Steady wind, model frame, m/s."""
    wind_gust: np.ndarray
    """Discrete gust (mean over the interval), model frame, m/s."""
    wind_turbulence: np.ndarray
    """Dryden turbulence, model frame, m/s."""
    force_push: np.ndarray
    """SIM_SHOVE force (mean over the interval), model frame, N."""
    force_random: np.ndarray
    """SIM_FORCE_RND force, model frame, N."""
    torque_twist: np.ndarray
    """SIM_TWIST torque (mean over the interval), body axes, N m."""
    turbulence_scales: tuple[float, float, float]
    """(T_u, T_w, V): turbulence time scales L/V (s) and the airspeed used (m/s)."""


@dataclass
class _Window:
    """A pending or running timed event [start, end) in sim time."""

    start: float
    end: float

    def overlap(self, t0: float, t1: float) -> float:
        """Fraction of [t0, t1) inside the window."""
        return max(0.0, min(t1, self.end) - max(t0, self.start)) / (t1 - t0)


@dataclass(frozen=True)
class _Gust:
    """A running discrete gust, its parameters latched when it began."""

    start: float
    duration: float
    amplitude: float
    from_deg: float


class Environment:
    """The SIM_* parameters and the disturbances they produce, stepped once per control period."""

    def __init__(
        self, base_params: VehicleParams, rng: np.random.Generator, origin_alt_agl: float = 0.0, random_from_start: bool = True
    ) -> None:
        """``base_params``: the true vehicle before plant errors; ``rng``: the only randomness source;
        ``origin_alt_agl``: height of the model origin above the ground, m (for the turbulence scales);
        ``random_from_start``: False holds turbulence and random forces until ``start_flight``."""
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        if not math.isfinite(origin_alt_agl):
            raise ValueError(f"origin_alt_agl must be finite, got {origin_alt_agl!r}")
        self._base = base_params
        self._rng = rng
        self._origin_alt_agl = float(origin_alt_agl)
        self._values: dict[str, float] = {d.name: float(d.default) for d in SIM_PARAMS}
        self._now = 0.0
        self.param_changes: list[tuple[str, float]] = []
        """What ``drain_param_changes`` returns next (read only: a caller may test it before draining,
        which spares the lockstep loop a call per period)."""
        n = rng.standard_normal(5)
        u, v = _DrydenComponent(False, n[0], 0.0), _DrydenComponent(True, n[1], n[2])
        w = _DrydenComponent(True, n[3], n[4])
        self._turb = np.array([u.x1, v.x1, v.x2, w.x1, w.x2])  # TURB_* layout, advanced by _turbulence_step
        self._noise_blk = np.empty((BLOCK, DRAWS_PER_STEP))  # BLOCK steps' draws, row _row is the next step's
        self._row = BLOCK  # none drawn yet
        self._k = np.zeros(K_SIZE)  # the kernel's inputs (K_* layout)
        self._k[K_ALT0] = self._origin_alt_agl
        self._parts = np.zeros(C_SIZE)  # the last step's parts (C_* layout)
        # Load the compiled kernel now (~0.2 s from Numba's cache) rather than in the first step; throwaway inputs.
        _env_step(self._turb.copy(), self._noise_blk, 0, True, np.zeros(3), np.zeros(3), 1.0, np.ones(K_SIZE),
                  np.empty(ENV_SIZE), np.empty(C_SIZE))  # fmt: skip
        self._force_next = 0.0  # sim time of the next resample
        self._flight_start: float | None = 0.0 if random_from_start else None  # when the random disturbances start
        self._shove: _Window | None = None
        self._twist: _Window | None = None
        self._gust_start: float | None = None  # a scheduled gust not yet begun
        self._gust: _Gust | None = None  # the running gust
        self._timed = False  # a gust, push or twist is pending or running, or its means are in _k (_timed_events)
        self._plant = base_params
        self._plant_version = 0
        self._last_t: float | None = None  # start of the last step (its parts are in _parts)
        # Functions of the parameters alone, derived when a parameter changes instead of every step.
        self._update_wind()
        self._update_rotors()
        self._k[K_SIGMA_U] = self._values["SIM_WIND_TURB"]
        self._k[K_SIGMA_F] = self._values["SIM_FORCE_RND"]

    # ------------------------------------------------------------------ parameters

    def set_param(self, name: str, value: float) -> float:
        """Validate and apply a SIM_* parameter; return the value applied (what PARAM_VALUE reports).

        A failed set changes nothing. Triggers (``SimParamDef.trigger``) start their event when
        set to a new value; setting one to its current value is a no-op, so a re-sent value does
        not restart a push or a gust. SIM_GUST_START = -1 resolves to the current sim time.
        """
        v = validate_sim_param(name, value)
        d = SIM_PARAM_BY_NAME[name]
        if d.trigger and v == self._values[name]:
            return v
        if name == "SIM_GUST_START":
            v = self._schedule_gust(v)
        elif name == "SIM_SHOVE_TIME":
            self._shove = _Window(self._now, self._now + v / 1000.0) if v > 0.0 else None
        elif name == "SIM_TWIST_TIME":
            self._twist = _Window(self._now, self._now + v / 1000.0) if v > 0.0 else None
        elif name == "SIM_FORCE_TC":
            self._force_next = min(self._force_next, self._now)  # resample now on the new time grid
        self._values[name] = v
        if d.trigger:
            self._timed = True  # a gust, push or twist to start (or cancel): the step looks at them
        if name == "SIM_WIND_TURB":
            self._k[K_SIGMA_U] = v
        elif name == "SIM_FORCE_RND":
            self._k[K_SIGMA_F] = v
        elif name in _WIND_PARAMS:
            self._update_wind()
        elif name in _ROTOR_PARAMS:
            self._update_rotors()
        elif name in _PLANT_PARAMS:
            self._update_plant()
        return v

    def get_param(self, name: str) -> float:
        """Current value of a SIM_* parameter (ValueError if unknown)."""
        try:
            return self._values[name]
        except KeyError:
            raise ValueError(f"unknown simulator parameter {name!r}") from None

    def param_values(self) -> dict[str, float]:
        """All SIM_* parameters, in SIM_PARAMS order."""
        return dict(self._values)

    def drain_param_changes(self) -> list[tuple[str, float]]:
        """Parameters the environment changed by itself since the last call (a trigger put back to
        its default when its push, twist or gust ended), for the server to report as PARAM_VALUE."""
        changes, self.param_changes = self.param_changes, []
        return changes

    def _schedule_gust(self, v: float) -> float:
        # 0 means "no gust", so a gust "now" at t = 0 starts 1 us later.
        start = max(self._now, _GUST_EARLIEST) if v == -1.0 else v
        if v > 0.0 and start < self._now - 1e-9:
            raise ValueError(
                f"SIM_GUST_START = {v:g} s is in the past (sim time is {self._now:.3f} s); use -1 for now"
            )
        self._gust = None  # a new schedule (or 0) replaces any pending or running gust
        self._gust_start = start if v != 0.0 else None
        return start if v != 0.0 else 0.0

    def _update_wind(self) -> None:
        v = self._values
        k = self._k
        k[K_STEADY : K_STEADY + 3] = _wind_tuple(v["SIM_WIND_SPD"], v["SIM_WIND_DIR"], v["SIM_WIND_DIR_Z"])
        d = math.radians(v["SIM_WIND_DIR"])
        # Unit vector the wind blows toward, model frame (x N, y W): the turbulence u axis (see _turbulence_step).
        # The lateral axis is 90 deg left of it; L_v = L_u (MIL-F-8785C).
        k[K_EX], k[K_EY] = -math.cos(d), math.sin(d)

    def _update_rotors(self) -> None:
        mask, mul = int(self._values["SIM_ENGINE_FAIL"]), self._values["SIM_ENGINE_MUL"]
        self._k[K_MUL : K_MUL + 4] = [mul if mask & (1 << i) else 1.0 for i in range(4)]

    # ------------------------------------------------------------------ plant

    def _update_plant(self) -> None:
        b, v = self._base, self._values
        inertia = v["SIM_INERTIA_SCL"]
        drag = v["SIM_DRAG_SCALE"]
        # The payload is a point mass at the centre of mass: it adds mass, not inertia.
        plant = b.replace(
            m=b.m + v["SIM_PAYLOAD_KG"],
            k=b.k * v["SIM_THRUST_SCALE"],
            b=b.b * v["SIM_YAWDRAG_SCL"],
            Ax=b.Ax * drag,
            Ay=b.Ay * drag,
            Az=b.Az * drag,
            Ixx=b.Ixx * inertia,
            Iyy=b.Iyy * inertia,
            Izz=b.Izz * inertia,
        )
        if plant != self._plant:
            self._plant = plant
            self._plant_version += 1

    def plant_params(self) -> VehicleParams:
        """The vehicle the model integrates: base params with payload and coefficient errors applied."""
        return self._plant

    @property
    def plant_params_version(self) -> int:
        """Increments whenever ``plant_params()`` changes."""
        return self._plant_version

    @property
    def now(self) -> float:
        """Sim time the next step starts at (the end of the last step), s."""
        return self._now

    @property
    def last_components(self) -> EnvComponents | None:
        """The parts of the last step's environment, or None before the first step."""
        if self._last_t is None:
            return None
        c = self._parts
        part = lambda at: c[at : at + 3].copy()  # noqa: E731 - a local shorthand
        scales = (float(c[C_SCALES]), float(c[C_SCALES + 1]), float(c[C_SCALES + 2]))
        return EnvComponents(self._last_t, part(C_STEADY), part(C_GUST), part(C_TURB), part(C_PUSH), part(C_RND),
                             part(C_TWIST), scales)  # fmt: skip

    # ------------------------------------------------------------------ stepping

    def start_flight(self, t: float) -> None:
        """Start the random disturbances (turbulence, random forces) at sim time t.

        Before it the random stream is not touched: the simulator calls this on the vehicle's first
        armed step, so the same seed gives the same disturbances relative to the flight however
        long the vehicle waited on the ground (a ground station arms whenever the wall clock lets it).
        Steady wind, gusts, pushes, twists and rotor faults act from the start.
        """
        if self._flight_start is None:
            self._flight_start = t
            self._force_next = t

    def step(
        self, t: float, dt: float, xi: np.ndarray, xi_dot: np.ndarray, R: np.ndarray, out: np.ndarray | None = None
    ) -> np.ndarray:
        """The environment (E_* layout) to hold over sim time [t, t + dt).

        ``xi``, ``xi_dot``: position and velocity (model frame) at t; ``R``: body-to-inertial
        rotation at t (unused by the present disturbances, which act in the inertial frame
        or in body axes directly). Timed events (push, twist, gust) enter as their mean over the
        interval, so their impulse is exact whatever the step and wherever they start.
        ``out``: a float64 array of ENV_SIZE to fill and return (the model's own ``env``, say)
        instead of a new one.
        """
        row = self.begin_step(t, dt)
        env = np.empty(ENV_SIZE) if out is None else out
        # Turbulence: advanced even when SIM_WIND_TURB = 0, so that turbulence switched on later
        # continues the seed's sample path (random: the draws start with the flight).
        _env_step(self._turb, self._noise_blk, max(row, 0), row >= 0, xi, xi_dot, dt, self._k, env, self._parts)
        return env

    def begin_step(self, t: float, dt: float) -> int:
        """``step`` up to its compiled kernel: the step's row of random numbers (-1: none, the
        random disturbances have not started) and the kernel's inputs (``kernel_arrays``) for [t, t + dt).

        For a caller that runs ``_env_step`` inside its own compiled period (``sitl.period``) with
        ``kernel_arrays``; exactly one such kernel call must follow, before the next parameter change.
        """
        if not (math.isfinite(t) and math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"step needs finite t and dt > 0, got t={t!r}, dt={dt!r}")
        t1 = t + dt
        self._now = t
        random = self._flight_start is not None
        row = self._row
        if random:
            if row == BLOCK:
                self._rng.standard_normal(out=self._noise_blk)  # the same numbers as BLOCK steps' own draws
                row = 0
            self._row = row + 1
            if t >= self._force_next - 1e-9:
                tc, t0 = self._values["SIM_FORCE_TC"], self._flight_start
                self._k[K_FRND : K_FRND + 2] = self._noise_blk[row, 5:7]  # unit variance, scaled by SIM_FORCE_RND
                self._force_next = t0 + (math.floor((t - t0) / tc + 1e-9) + 1.0) * tc  # on a grid from the flight's start
        if self._timed:
            self._timed_events(t, t1)
        # Nothing below reads them before the next step: set now, so that the kernel needs no second call.
        self._last_t = t
        self._now = t1
        return row if random else -1

    @property
    def kernel_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(Dryden states, random block, K_* inputs, C_* parts): ``_env_step``'s arrays, fixed for the
        environment's life (filled and advanced in place)."""
        return self._turb, self._noise_blk, self._k, self._parts

    def _timed_events(self, t: float, t1: float) -> None:
        """The means over [t, t1) of the gust, push and twist into the kernel's inputs (zero when none runs).

        Only called while one is pending or running, or its means of the last step are still in _k,
        so the common step does none of this.
        """
        k, v, plant = self._k, self._values, self._plant
        k[K_GUST : K_TWIST + 3] = 0.0
        k[K_GUST : K_GUST + 3] = self._gust_wind(t, t1)
        if self._shove is not None:
            # NED acceleration -> model frame (x, -y, -z), force = m a.
            f = plant.m * self._shove.overlap(t, t1)
            k[K_PUSH : K_PUSH + 3] = (f * v["SIM_SHOVE_X"], -f * v["SIM_SHOVE_Y"], -f * v["SIM_SHOVE_Z"])
            if t1 >= self._shove.end - 1e-12:
                self._shove = None
                self._end_trigger("SIM_SHOVE_TIME")
        if self._twist is not None:
            # FRD angular acceleration -> body (x, -y, -z), torque = I alpha.
            f = self._twist.overlap(t, t1)
            k[K_TWIST : K_TWIST + 3] = (
                f * plant.Ixx * v["SIM_TWIST_X"], -f * plant.Iyy * v["SIM_TWIST_Y"], -f * plant.Izz * v["SIM_TWIST_Z"]
            )  # fmt: skip
            if t1 >= self._twist.end - 1e-12:
                self._twist = None
                self._end_trigger("SIM_TWIST_TIME")
        pending = self._gust is not None or self._gust_start is not None or self._shove is not None or self._twist is not None
        # Once all are over, one more call puts their means back to zero.
        self._timed = pending or bool(k[K_GUST : K_TWIST + 3].any())

    def _end_trigger(self, name: str) -> None:
        default = SIM_PARAM_BY_NAME[name].default
        if self._values[name] != default:
            self._values[name] = default
            self.param_changes.append((name, default))

    def _gust_wind(self, t0: float, t1: float) -> tuple[float, float, float]:
        if self._gust is None:
            if self._gust_start is None or t1 <= self._gust_start:
                return _ZERO3
            # Speed, direction and duration are those in effect when the gust begins.
            v = self._values
            self._gust = _Gust(self._gust_start, v["SIM_GUST_DUR"], v["SIM_GUST_SPD"], v["SIM_GUST_DIR"])
            self._gust_start = None
        g = self._gust
        speed = _one_minus_cosine_mean(t0 - g.start, t1 - g.start, g.duration, g.amplitude)
        if t1 >= g.start + g.duration - 1e-12:
            self._gust = None
            self._end_trigger("SIM_GUST_START")
        return _wind_tuple(speed, g.from_deg, 0.0)
