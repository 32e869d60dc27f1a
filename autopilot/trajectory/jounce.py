"""The heuristic jounce (snap) profile of Section 5.1 (Eq. 28) and straight 3-D legs built on it.

The accelerating half is Eq. 28 with ERRATA E9's middle piece, ``-a sin(pi (t - b) / (2b))`` on
[b, 3b], so that jerk and then acceleration return to zero and the vehicle cruises; after a cruise
time c the mirror image ``-f(t - (4b + c))`` (the ERRATA's reading of "mirror image") brings it back
to rest. Every derivative is integrated in closed form, piece by piece.

Closed forms: cruise speed V = 3 a b^3 (pi^2 + 4) / pi^3, peak acceleration a b^2 (pi + 4) / pi^2
(at t = 2b), peak jerk 2 a b / pi, distance V (4b + c). The paper's example (a = 1, b = 0.5, c = 2,
Fig. 10) cruises at 0.168 m/s and covers 0.671 m in 6 s.
Pure computation.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np
from numba import njit

_PI = math.pi
_K_VA = _PI * (_PI + 4.0) / (3.0 * (_PI**2 + 4.0))
"""V = b A_peak / _K_VA: cruise speed over (b times peak acceleration)."""
_K_AJ = (_PI + 4.0) / (2.0 * _PI)
"""J_peak = A_peak / (_K_AJ b)."""


def _half_sine_integrals(tau, A, om, j0, a0, v0, p0, sin=np.sin, cos=np.cos):
    """Snap A sin(om tau) from a state (jerk j0, acc a0, vel v0, pos p0) at tau = 0, integrated exactly.

    A = 0 gives the polynomial motion of a constant jerk (om is then irrelevant but must be finite).
    Vectorised over tau with NumPy's sin/cos; pass math.sin/math.cos for one scalar time (the 250 Hz loop).
    """
    s, c = sin(om * tau), cos(om * tau)
    k = A / om
    tau2, tau3 = tau**2, tau**3  # each power once (the same values as written out twice)
    snap = A * s
    jerk = j0 + k * (1.0 - c)
    acc = a0 + j0 * tau + k * (tau - s / om)
    vel = v0 + a0 * tau + j0 * tau2 / 2 + k * (tau2 / 2 + (c - 1.0) / om**2)
    pos = p0 + v0 * tau + a0 * tau2 / 2 + j0 * tau3 / 6 + k * (tau3 / 6 + (s - om * tau) / om**3)
    return snap, jerk, acc, vel, pos


# Columns of ``JounceProfile._table``: one row per piece, for the compiled scalar evaluation (``leg_motion``).
_C_START, _C_AMP, _C_OM, _C_OM2, _C_OM3, _C_J0, _C_A0, _C_V0, _C_P0 = range(9)
_GEOM_ROW = 8
"""Row of ``Leg.motion_table`` after the 8 pieces: the leg's unit direction and start (columns 0-5),
its start time t0 and the exponents 2 and 3 (``_G_T0``, ``_G_TWO``, ``_G_THREE``)."""
_G_T0, _G_TWO, _G_THREE = 6, 7, 8


@njit(cache=True, error_model="numpy")
def leg_motion(t, table):
    """``JounceProfile.at`` + ``Leg.motion``'s projection in one compiled call, bit for bit the same:
    ((x, y, z), (vx, vy, vz), (ax, ay, az)) at time t, s, of the leg whose ``Leg.motion_table`` is ``table``.

    The same operations in the same order as ``_half_sine_integrals`` with math.sin/math.cos. CPython's
    ``tau**2`` and ``tau**3`` call libm pow; Numba would turn a constant exponent into multiplications
    (x*x*x rounds twice and differs from pow in the last bit), so the exponents are run-time values
    (the table's ``_G_TWO``, ``_G_THREE``) and libm pow is called here too. om**2, om**3 are the table's,
    from Python. ``table``: the profile's 8 pieces, then the row ``_GEOM_ROW`` (unit direction, start in
    m, t0 in s, the exponents): the leg in one array argument (a compiled call pays per argument).
    """
    geom = table[_GEOM_ROW]
    tc = t - geom[_G_T0]
    if 0.0 > tc:  # max(t - t0, 0.0), as JounceProfile.at clamps (NaN stays NaN)
        tc = 0.0
    # bisect.bisect_right(starts, tc) - 1, clamped to [0, 7]
    lo, hi = 0, 8
    while lo < hi:
        mid = (lo + hi) // 2
        if tc < table[mid, _C_START]:
            hi = mid
        else:
            lo = mid + 1
    i = min(max(lo - 1, 0), 7)
    row = table[i]
    tau = tc - row[_C_START]
    A, om = row[_C_AMP], row[_C_OM]
    j0, a0, v0 = row[_C_J0], row[_C_A0], row[_C_V0]
    s, c = math.sin(om * tau), math.cos(om * tau)
    k = A / om
    tau2, tau3 = tau ** geom[_G_TWO], tau ** geom[_G_THREE]
    acc = a0 + j0 * tau + k * (tau - s / om)
    vel = v0 + a0 * tau + j0 * tau2 / 2 + k * (tau2 / 2 + (c - 1.0) / row[_C_OM2])
    pos = row[_C_P0] + v0 * tau + a0 * tau2 / 2 + j0 * tau3 / 6 + k * (tau3 / 6 + (s - om * tau) / row[_C_OM3])
    ux, uy, uz, x0, y0, z0 = geom[0], geom[1], geom[2], geom[3], geom[4], geom[5]
    return (x0 + pos * ux, y0 + pos * uy, z0 + pos * uz), (vel * ux, vel * uy, vel * uz), (acc * ux, acc * uy, acc * uz)


@dataclass(frozen=True)
class JounceProfile:
    """A rest-to-rest scalar motion: Eq. 28 (ERRATA E9), a cruise of c seconds, then its mirror image."""

    a: float
    """Amplitude of the jounce (snap), m/s^4."""
    b: float
    """Time scale, s: the accelerating part lasts 4b, so does the decelerating part."""
    c: float = 0.0
    """Cruise time between the two parts, s."""

    def __post_init__(self) -> None:
        for name in ("a", "b", "c"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0.0):
                raise ValueError(f"JounceProfile.{name} must be a finite number >= 0, got {v!r}")
        if self.b == 0.0 and self.a != 0.0:
            raise ValueError(f"JounceProfile: b = 0 is only valid with a = 0 (a standstill), got a = {self.a!r}")
        object.__setattr__(self, "_pieces", self._build_pieces())
        starts, amps, oms, states = self._pieces  # type: ignore[attr-defined]
        # The same pieces as plain floats, for the scalar path (at): no NumPy dispatch per control step.
        object.__setattr__(self, "_pieces_py", (starts.tolist(), amps.tolist(), oms.tolist(), states.tolist()))
        # And as one table for the compiled path (``leg_motion``); om**2 and om**3 by CPython's pow, as in ``at``.
        om_py = oms.tolist()
        table = np.column_stack((starts, amps, oms, [o**2 for o in om_py], [o**3 for o in om_py], states))
        object.__setattr__(self, "_table", np.ascontiguousarray(table))

    def _build_pieces(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Start times, amplitudes, frequencies and initial states (jerk, acc, vel, pos) of the 8 pieces."""
        a, b, c = self.a, self.b, self.c
        om1 = _PI / b if b > 0.0 else 1.0
        om2 = _PI / (2.0 * b) if b > 0.0 else 1.0
        # Eq. 28: +a sin(pi t/b) on [0, b]; ERRATA E9: -a sin(pi (t-b)/(2b)) on [b, 3b]; +a sin(pi t/b - 3 pi) on [3b, 4b]
        starts = np.array([0.0, b, 3 * b, 4 * b, 4 * b + c, 5 * b + c, 7 * b + c, 8 * b + c])
        amps = np.array([a, -a, a, 0.0, -a, a, -a, 0.0])  # mirror image: -f(t - (4b + c))
        oms = np.array([om1, om2, om1, 1.0, om1, om2, om1, 1.0])
        states = np.zeros((8, 4))
        for i in range(1, 8):
            tau = starts[i] - starts[i - 1]
            _, j, ac, v, x = _half_sine_integrals(tau, amps[i - 1], oms[i - 1], *states[i - 1])
            states[i] = (j, ac, v, x)
        # The last piece is the vehicle at rest at the end; remove rounding so it is exactly at rest.
        states[7, :3] = 0.0
        return starts, amps, oms, states

    def _evaluate(self, t) -> tuple[np.ndarray, ...]:
        starts, amps, oms, states = self._pieces  # type: ignore[attr-defined]
        t = np.asarray(t, dtype=float)
        tc = np.clip(t, 0.0, None)
        i = np.clip(np.searchsorted(starts, tc, side="right") - 1, 0, 7)
        tau = tc - starts[i]
        st = states[i]
        return _half_sine_integrals(tau, amps[i], oms[i], st[..., 0], st[..., 1], st[..., 2], st[..., 3])

    def at(self, t: float) -> tuple[float, float, float, float, float]:
        """(pos, vel, acc, jerk, snap) at one time t (s): the scalar form of ``all``, ~10x cheaper."""
        starts, amps, oms, states = self._pieces_py  # type: ignore[attr-defined]
        tc = max(float(t), 0.0)
        i = min(max(bisect.bisect_right(starts, tc) - 1, 0), 7)
        j0, a0, v0, p0 = states[i]
        snap, jerk, acc, vel, pos = _half_sine_integrals(tc - starts[i], amps[i], oms[i], j0, a0, v0, p0, math.sin, math.cos)
        return pos, vel, acc, jerk, snap

    def snap(self, t):
        """Jounce d^4x/dt^4, m/s^4, at time(s) t (s); 0 before 0 and after the end."""
        return self._evaluate(t)[0]

    def jerk(self, t):
        """Jerk, m/s^3."""
        return self._evaluate(t)[1]

    def acc(self, t):
        """Acceleration, m/s^2."""
        return self._evaluate(t)[2]

    def vel(self, t):
        """Velocity, m/s."""
        return self._evaluate(t)[3]

    def pos(self, t):
        """Displacement from the start, m; constant (= distance) after the end."""
        return self._evaluate(t)[4]

    def all(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(pos, vel, acc, jerk, snap) at t in one evaluation."""
        snap, jerk, acc, vel, pos = self._evaluate(t)
        return pos, vel, acc, jerk, snap

    @property
    def duration(self) -> float:
        """Total time 8b + c, s."""
        return 8.0 * self.b + self.c

    @property
    def cruise_speed(self) -> float:
        """Speed after the accelerating part, m/s: 3 a b^3 (pi^2 + 4) / pi^3."""
        return 3.0 * self.a * self.b**3 * (_PI**2 + 4.0) / _PI**3

    @property
    def distance(self) -> float:
        """Total displacement V (4b + c), m."""
        return self.cruise_speed * (4.0 * self.b + self.c)

    @property
    def peak_acceleration(self) -> float:
        """Largest |acceleration|, m/s^2, reached at t = 2b: a b^2 (pi + 4) / pi^2."""
        return self.a * self.b**2 * (_PI + 4.0) / _PI**2

    @property
    def peak_jerk(self) -> float:
        """Largest |jerk|, m/s^3: 2 a b / pi."""
        return 2.0 * self.a * self.b / _PI

    @classmethod
    def from_peaks(cls, b: float, peak_acceleration: float, c: float = 0.0) -> "JounceProfile":
        """The profile with time scale b (s) whose peak acceleration is the given one (m/s^2)."""
        return cls(a=peak_acceleration * _PI**2 / (b**2 * (_PI + 4.0)), b=b, c=c)

    @classmethod
    def for_distance(
        cls, distance: float, v_max: float, a_max: float, j_max: float | None = None
    ) -> "JounceProfile":
        """The quickest profile of this family that covers ``distance`` (m) within the limits.

        Cruise speed <= v_max (m/s), peak acceleration <= a_max (m/s^2) and, if given, peak jerk
        <= j_max (m/s^3). A long leg reaches v_max and cruises; a shorter one (c = 0) peaks at a
        lower speed. Distance 0 gives a standstill of zero duration.
        """
        for name, v in (("distance", distance), ("v_max", v_max), ("a_max", a_max)):
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise ValueError(f"JounceProfile.for_distance: {name} must be a finite number, got {v!r}")
        if distance < 0.0:
            raise ValueError(f"JounceProfile.for_distance: distance must be >= 0 m, got {distance!r}")
        if v_max <= 0.0 or a_max <= 0.0:
            raise ValueError(f"JounceProfile.for_distance: v_max and a_max must be > 0, got {v_max!r}, {a_max!r}")
        if j_max is not None and not (math.isfinite(j_max) and j_max > 0.0):
            raise ValueError(f"JounceProfile.for_distance: j_max must be > 0 or None, got {j_max!r}")
        if distance == 0.0:
            return cls(a=0.0, b=0.0, c=0.0)
        # Reaching v_max: at a_max if the jerk limit allows it, else jerk-limited at a lower peak acceleration.
        A, b = a_max, _K_VA * v_max / a_max
        if j_max is not None and A / (_K_AJ * b) > j_max:
            b = math.sqrt(_K_VA * v_max / (_K_AJ * j_max))
            A = _K_AJ * j_max * b
        if 4.0 * b * v_max <= distance:
            return cls.from_peaks(b, A, c=distance / v_max - 4.0 * b)
        # Short leg, no cruise: distance = 4 b V = 4 b^2 A / _K_VA; the smallest b meeting a_max and j_max.
        b = math.sqrt(distance * _K_VA / (4.0 * a_max))
        if j_max is not None:
            b = max(b, (distance * _K_VA / (4.0 * _K_AJ * j_max)) ** (1.0 / 3.0))
        return cls.from_peaks(b, distance * _K_VA / (4.0 * b**2), c=0.0)


@dataclass(frozen=True)
class TrajectoryPoint:
    """The reference at one time, inertial frame (z up), SI units."""

    t: float
    """Time, s."""
    pos: np.ndarray
    """Position, m."""
    vel: np.ndarray
    """Velocity, m/s."""
    acc: np.ndarray
    """Acceleration, m/s^2."""
    jerk: np.ndarray
    """Jerk, m/s^3."""
    snap: np.ndarray
    """Jounce, m/s^4."""


@dataclass(frozen=True)
class Leg:
    """A straight rest-to-rest leg from ``start`` to ``end`` (m) following ``profile`` along the line, from t0 (s)."""

    start: np.ndarray
    """Start position, m (3,)."""
    end: np.ndarray
    """End position, m (3,)."""
    profile: JounceProfile
    """Scalar motion along the unit direction."""
    t0: float
    """Start time, s."""

    def __post_init__(self) -> None:
        start = np.array(self.start, dtype=float).reshape(-1)
        end = np.array(self.end, dtype=float).reshape(-1)
        if start.shape != (3,) or end.shape != (3,):
            raise ValueError(f"Leg: start and end must be 3-vectors, got shapes {start.shape}, {end.shape}")
        if not (np.all(np.isfinite(start)) and np.all(np.isfinite(end)) and math.isfinite(self.t0)):
            raise ValueError("Leg: start, end and t0 must be finite")
        length = float(np.linalg.norm(end - start))
        if not math.isclose(self.profile.distance, length, rel_tol=1e-9, abs_tol=1e-9):
            raise ValueError(f"Leg: the profile covers {self.profile.distance} m but the leg is {length} m long")
        object.__setattr__(self, "start", start)
        object.__setattr__(self, "end", end)
        object.__setattr__(self, "t0", float(self.t0))
        object.__setattr__(self, "_unit", (end - start) / length if length > 0.0 else np.zeros(3))
        object.__setattr__(self, "_unit_py", tuple(self._unit.tolist()))  # type: ignore[attr-defined]
        object.__setattr__(self, "_start_py", tuple(start.tolist()))
        object.__setattr__(self, "_end_py", tuple(end.tolist()))
        geom = np.zeros((1, self.profile._table.shape[1]))  # type: ignore[attr-defined]
        geom[0, :6] = np.concatenate((self._unit, start))  # type: ignore[attr-defined]
        geom[0, _G_T0], geom[0, _G_TWO], geom[0, _G_THREE] = self.t0, 2.0, 3.0
        object.__setattr__(self, "motion_table", np.ascontiguousarray(np.vstack((self.profile._table, geom))))  # type: ignore[attr-defined]
        """The profile's pieces and the leg's geometry, as ``leg_motion`` reads them (row ``_GEOM_ROW``)."""
        object.__setattr__(self, "t_end", self.t0 + self.profile.duration)
        """Time at which the leg is complete, s (an attribute, not a property: read every control step)."""

    @classmethod
    def plan(cls, start, end, t0: float, v_max: float, a_max: float, j_max: float | None = None) -> "Leg":
        """The quickest leg within the speed, acceleration (and jerk) limits (``JounceProfile.for_distance``)."""
        start = np.asarray(start, dtype=float)
        end = np.asarray(end, dtype=float)
        if start.shape != (3,) or end.shape != (3,) or not (np.all(np.isfinite(start)) and np.all(np.isfinite(end))):
            raise ValueError(f"Leg.plan: start and end must be finite 3-vectors, got {start!r}, {end!r}")
        return cls(start, end, JounceProfile.for_distance(float(np.linalg.norm(end - start)), v_max, a_max, j_max), t0)

    @property
    def duration(self) -> float:
        """Time from t0 to rest at the end, s."""
        return self.profile.duration

    @property
    def direction(self) -> np.ndarray:
        """Unit vector from start to end (zeros for a zero-length leg)."""
        return self._unit.copy()  # type: ignore[attr-defined]

    def reference(self, t: float) -> TrajectoryPoint:
        """Position and derivatives at time t (s); at rest at start before t0 and at end after t_end."""
        t = float(t)
        if t >= self.t_end:
            z = np.zeros(3)
            return TrajectoryPoint(t, self.end.copy(), z, z.copy(), z.copy(), z.copy())
        s, v, a, j, sn = self.profile.at(t - self.t0)
        u = self._unit  # type: ignore[attr-defined]
        return TrajectoryPoint(t, self.start + s * u, v * u, a * u, j * u, sn * u)

    def motion(self, t: float) -> tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]:
        """(pos, vel, acc) at time t as plain float 3-tuples: ``reference`` without arrays, for a 250 Hz loop."""
        t = float(t)
        if t >= self.t_end:  # type: ignore[attr-defined]
            end = self._end_py  # type: ignore[attr-defined]
            return end, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        # JounceProfile.at and the projection along the leg, compiled (the same values as in Python).
        return leg_motion(t, self.motion_table)  # type: ignore[attr-defined]

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(pos, vel, acc, jerk, snap), each (N, 3), at the times t (N,), clamped like ``reference``."""
        t = np.asarray(t, dtype=float).reshape(-1)
        s, v, a, j, sn = self.profile.all(t - self.t0)
        u = self._unit  # type: ignore[attr-defined]
        pos = self.start + s[:, None] * u
        pos[t >= self.t_end] = self.end
        return pos, v[:, None] * u, a[:, None] * u, j[:, None] * u, sn[:, None] * u
