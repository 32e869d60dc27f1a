"""Tests of the trajectory mathematics: the jounce profile (Eq. 28, ERRATA E9), legs, and the inverse
dynamics of Eq. 25-27 flown open loop through the paper's plant (quadcore.model.quadmodel.QuadModel)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import cumulative_simpson

from autopilot.trajectory.inverse import angles_and_thrust, drag_compensated, feedforward_rotor_speeds
from autopilot.trajectory.jounce import JounceProfile, Leg
from quadcore.model.equations import rotation_matrix
from quadcore.model.quadmodel import QuadModel
from quadcore.model.params import Formulation, ModelOptions, VehicleParams

P = VehicleParams()
PAPER = JounceProfile(a=1.0, b=0.5, c=2.0)  # Fig. 10


# --- the jounce profile -------------------------------------------------------------------------


def test_paper_example_numbers():
    assert PAPER.duration == 6.0
    assert PAPER.cruise_speed == pytest.approx(3 * 0.125 * (math.pi**2 + 4) / math.pi**3, rel=1e-15)
    assert PAPER.cruise_speed == pytest.approx(0.16774, abs=1e-5)
    assert PAPER.distance == pytest.approx(0.67097, abs=1e-5)
    assert PAPER.peak_acceleration == pytest.approx(0.18090, abs=1e-5)
    assert PAPER.vel(3.0) == pytest.approx(PAPER.cruise_speed, rel=1e-12)  # cruising
    assert PAPER.acc(1.0) == pytest.approx(PAPER.peak_acceleration, rel=1e-12)  # at t = 2b


def test_closed_forms_are_the_integrals_of_the_snap():
    """Integrate the snap numerically four times (Simpson on a grid through the breakpoints)."""
    for profile in (PAPER, JounceProfile(a=3.7, b=0.8, c=0.0), JounceProfile.for_distance(25.0, 4.0, 2.0)):
        a, b, c = profile.a, profile.b, profile.c
        breaks = [0.0, b, 3 * b, 4 * b, 4 * b + c, 5 * b + c, 7 * b + c, 8 * b + c]
        t = np.unique(np.concatenate([np.linspace(t0, t1, 10_001) for t0, t1 in zip(breaks, breaks[1:])]))
        x = profile.snap(t)
        for closed_form in (profile.jerk, profile.acc, profile.vel, profile.pos):
            x = cumulative_simpson(x, x=t, initial=0.0)
            exact = closed_form(t)
            # Measured relative error ~1e-14 (paper profile, 60 001 points).
            assert np.max(np.abs(x - exact)) < 1e-9 * np.max(np.abs(exact))


def test_profile_ends_at_rest_at_its_distance():
    for profile in (PAPER, JounceProfile(a=0.2, b=2.0, c=7.5)):
        end = profile.duration
        scale = (profile.peak_jerk, profile.peak_acceleration, profile.cruise_speed)
        for t in (end, end + 1.0, end + 100.0):
            assert abs(profile.jerk(t)) < 1e-12 * scale[0]
            assert abs(profile.acc(t)) < 1e-12 * scale[1]
            assert abs(profile.vel(t)) < 1e-12 * scale[2]
            assert profile.pos(t) == pytest.approx(profile.distance, rel=1e-12)
        assert profile.pos(-1.0) == 0.0 and profile.vel(-1.0) == 0.0 and profile.snap(-1.0) == 0.0


def test_jerk_returns_to_zero_after_4b_and_the_printed_form_does_not():
    a, b = PAPER.a, PAPER.b
    t = np.linspace(0.0, 4 * b, 40_001)
    assert abs(PAPER.jerk(4 * b)) < 1e-14 and abs(PAPER.acc(4 * b)) < 1e-14

    # Eq. 28 as printed: the middle piece -a sin(pi t / b - pi) on [b, 3b] is a full period.
    printed = np.where(
        t <= b, a * np.sin(math.pi * t / b),
        np.where(t <= 3 * b, -a * np.sin(math.pi * t / b - math.pi), a * np.sin(math.pi * t / b - 3 * math.pi)),
    )  # fmt: skip
    corrected = PAPER.snap(t)
    jerk_printed = cumulative_simpson(printed, x=t, initial=0.0)
    jerk_corrected = cumulative_simpson(corrected, x=t, initial=0.0)
    assert jerk_printed[-1] == pytest.approx(4 * a * b / math.pi, rel=1e-9)  # ERRATA E9: 0.637 m/s^3 left over
    assert abs(jerk_corrected[-1]) < 1e-12
    # The printed jounce goes +, -, +, + over the four b-wide quarters.
    quarters = [printed[(t > i * b) & (t < (i + 1) * b)] for i in range(4)]
    assert [bool(np.all(q > 0)) for q in quarters] == [True, False, True, True]
    assert np.all(quarters[1] < 0)


def test_peaks_match_sampled_extremes():
    profile = JounceProfile(a=2.0, b=0.7, c=1.3)
    t = np.linspace(0.0, profile.duration, 200_001)
    assert np.max(np.abs(profile.acc(t))) == pytest.approx(profile.peak_acceleration, rel=1e-8)
    assert np.max(np.abs(profile.jerk(t))) == pytest.approx(profile.peak_jerk, rel=1e-8)
    assert np.max(profile.vel(t)) == pytest.approx(profile.cruise_speed, rel=1e-12)
    assert np.min(profile.vel(t)) >= 0.0  # never backs up


@pytest.mark.parametrize("distance", [0.01, 0.3, 1.0, 4.0, 10.0, 100.0])
@pytest.mark.parametrize("j_max", [None, 3.0])
def test_for_distance_respects_limits_and_distance(distance, j_max):
    v_max, a_max = 5.0, 2.0
    profile = JounceProfile.for_distance(distance, v_max, a_max, j_max)
    assert profile.distance == pytest.approx(distance, rel=1e-12)
    assert profile.pos(profile.duration) == pytest.approx(distance, rel=1e-12)
    assert profile.cruise_speed <= v_max * (1 + 1e-12)
    t = np.linspace(0.0, profile.duration, 20_001)
    assert np.max(np.abs(profile.acc(t))) <= a_max * (1 + 1e-9)
    if j_max is not None:
        assert np.max(np.abs(profile.jerk(t))) <= j_max * (1 + 1e-9)
    # Quickest within the family: a long leg cruises at v_max; a short one has no cruise and is
    # limited by a_max (or j_max).
    if profile.c > 0.0:
        assert profile.cruise_speed == pytest.approx(v_max, rel=1e-12)
    else:
        assert profile.peak_acceleration == pytest.approx(a_max, rel=1e-9) or (
            j_max is not None and profile.peak_jerk == pytest.approx(j_max, rel=1e-9)
        )


def test_for_distance_long_leg_uses_both_limits():
    profile = JounceProfile.for_distance(100.0, 5.0, 2.0)
    assert profile.cruise_speed == pytest.approx(5.0) and profile.peak_acceleration == pytest.approx(2.0)
    assert profile.c == pytest.approx(100.0 / 5.0 - 4 * profile.b)


@pytest.mark.parametrize(
    "args, match",
    [
        ((-1.0, 5.0, 2.0), "distance"),
        ((math.nan, 5.0, 2.0), "distance"),
        ((10.0, 0.0, 2.0), "v_max"),
        ((10.0, 5.0, -2.0), "a_max"),
        ((10.0, 5.0, math.inf), "a_max"),
        ((10.0, 5.0, 2.0, 0.0), "j_max"),
    ],
)
def test_for_distance_rejects_nonsense(args, match):
    with pytest.raises(ValueError, match=match):
        JounceProfile.for_distance(*args)


@pytest.mark.parametrize("kw", [dict(a=-1.0, b=1.0), dict(a=1.0, b=0.0), dict(a=1.0, b=1.0, c=-1.0), dict(a=math.nan, b=1.0)])
def test_profile_rejects_nonsense(kw):
    with pytest.raises(ValueError, match="JounceProfile"):
        JounceProfile(**kw)


# --- legs -----------------------------------------------------------------------------------------


def test_leg_follows_the_profile_along_the_line_and_clamps():
    start, end = np.array([1.0, 2.0, 3.0]), np.array([4.0, -2.0, 3.0])  # 5 m
    leg = Leg.plan(start, end, t0=10.0, v_max=2.0, a_max=1.0)
    assert leg.profile.distance == pytest.approx(5.0)
    unit = np.array([0.6, -0.8, 0.0])
    np.testing.assert_allclose(leg.direction, unit)
    before = leg.reference(9.0)
    np.testing.assert_array_equal(before.pos, start)
    assert not before.vel.any() and not before.acc.any()
    mid_t = 10.0 + leg.duration / 2
    mid = leg.reference(mid_t)
    s = leg.profile.pos(leg.duration / 2)
    np.testing.assert_allclose(mid.pos, start + s * unit, rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(mid.vel, leg.profile.vel(leg.duration / 2) * unit, rtol=1e-14, atol=1e-14)
    after = leg.reference(leg.t_end + 0.5)
    np.testing.assert_array_equal(after.pos, end)
    assert not (after.vel.any() or after.acc.any() or after.jerk.any() or after.snap.any())
    # Vectorised sampling agrees with reference().
    t = np.array([9.0, 11.0, mid_t, leg.t_end, leg.t_end + 1.0])
    pos, vel, acc, _, _ = leg.sample(t)
    for i, ti in enumerate(t):
        r = leg.reference(ti)
        np.testing.assert_allclose(pos[i], r.pos, atol=1e-12)
        np.testing.assert_allclose(vel[i], r.vel, atol=1e-12)
        np.testing.assert_allclose(acc[i], r.acc, atol=1e-12)


def test_zero_length_leg_stays_put():
    p0 = np.array([1.0, 1.0, 5.0])
    leg = Leg.plan(p0, p0, t0=2.0, v_max=3.0, a_max=1.0)
    assert leg.duration == 0.0
    for t in (0.0, 2.0, 3.0):
        r = leg.reference(t)
        np.testing.assert_array_equal(r.pos, p0)
        assert not r.vel.any()


def test_leg_rejects_nonsense():
    with pytest.raises(ValueError, match="3-vectors"):
        Leg.plan([0.0, 0.0], [1.0, 0.0, 0.0], 0.0, 1.0, 1.0)
    with pytest.raises(ValueError, match="finite"):
        Leg.plan([0.0, 0.0, math.nan], [1.0, 0.0, 0.0], 0.0, 1.0, 1.0)
    with pytest.raises(ValueError, match="covers"):
        Leg(np.zeros(3), np.array([1.0, 0.0, 0.0]), PAPER, 0.0)


# --- Eq. 25-27 ------------------------------------------------------------------------------------


def test_eq26_inverts_eq25():
    """For an attitude and thrust, the acceleration of Eq. 21 (no drag) maps back to them (with ERRATA E8)."""
    rng = np.random.default_rng(11)
    for _ in range(200):
        phi, theta = rng.uniform(-0.6, 0.6, 2)
        psi = rng.uniform(-math.pi, math.pi)
        T = rng.uniform(1.0, 10.0)
        d = rotation_matrix(phi, theta, psi)[:, 2] * T / P.m - np.array([0.0, 0.0, P.g])
        got = angles_and_thrust(d, psi, P)
        np.testing.assert_allclose(got, (phi, theta, T), rtol=1e-10, atol=1e-12)
    # The printed phi (no sqrt in the denominator) gets it wrong.
    d = rotation_matrix(0.3, 0.1, 0.0)[:, 2] * 6.0 / P.m - np.array([0.0, 0.0, P.g])
    printed_phi = math.asin(-d[1] / (d[0] ** 2 + d[1] ** 2 + (d[2] + P.g) ** 2))
    assert abs(printed_phi - 0.3) > 0.2


def test_eq27_adds_drag_over_mass():
    d = drag_compensated(np.array([0.1, 0.2, -0.3]), np.array([1.0, -2.0, 0.5]), P)
    np.testing.assert_allclose(d, [0.1 + 0.25 / P.m, 0.2 - 0.5 / P.m, -0.3 + 0.125 / P.m], rtol=1e-15)
    with pytest.raises(ValueError, match="drag_compensated"):
        drag_compensated(np.zeros(3), np.zeros((2, 3)), P)


def test_angles_and_thrust_rejects_nonsense():
    with pytest.raises(ValueError, match="finite"):
        angles_and_thrust(np.array([math.nan, 0.0, 0.0]), 0.0, P)
    # Falling faster than free fall: finite, nearly zero thrust, tilted toward the horizontal request.
    phi, theta, T = angles_and_thrust(np.array([1.0, 0.0, -2 * P.g]), 0.0, P)
    assert theta > 1.5 and abs(phi) < 1e-12 and math.isfinite(T)


def _paper_feedforward(dt: float, seconds: float):
    t = np.arange(int(round(seconds / dt))) * dt
    x, v, a, _, _ = PAPER.all(t)
    zeros = np.zeros_like(t)
    acc = np.stack([a, zeros, zeros], axis=1)
    vel = np.stack([v, zeros, zeros], axis=1)
    return t, feedforward_rotor_speeds(t, acc, vel, zeros, P)


def test_feedforward_chain_quantities():
    t, ff = _paper_feedforward(1e-3, 6.5)
    assert ff.feasible
    # At rest at t = 0 (up to the one-sided second difference of the angles at the first sample).
    np.testing.assert_allclose(ff.w[0], P.hover_speed, rtol=1e-5)
    # theta follows the drag-compensated acceleration: theta = atan(d_x / g) (Eq. 26-27), phi = 0.
    d_x = PAPER.acc(t) + P.Ax * PAPER.vel(t) / P.m
    np.testing.assert_allclose(ff.eta[:, 1], np.arctan(d_x / P.g), rtol=1e-12, atol=1e-15)
    assert np.max(np.abs(ff.eta[:, 0])) < 1e-15
    # Pitch is made by rotors 1 and 3 only; 2 and 4 stay equal (Fig. 11).
    np.testing.assert_allclose(ff.w[:, 1], ff.w[:, 3], rtol=1e-12)
    with pytest.raises(ValueError, match="uniform"):
        feedforward_rotor_speeds(np.array([0.0, 1.0, 3.0]), np.zeros((3, 3)), np.zeros((3, 3)), np.zeros(3), P)


@pytest.mark.parametrize(
    "options",
    [
        ModelOptions(formulation=Formulation.EULER_LAGRANGE, gyroscopic=False),  # Eq. 20 has no gyroscopic term
        ModelOptions(formulation=Formulation.QUATERNION, gyroscopic=False),
    ],
    ids=["euler-lagrange", "quaternion"],
)
def test_feedforward_flies_the_planned_x_open_loop(options):
    """Section 5.1's example: the rotor speeds of Eq. 24-27, fed open loop at dt = 1e-4, give the planned x."""
    dt = 1e-4
    t, ff = _paper_feedforward(dt, 7.0)
    assert ff.feasible
    model = QuadModel(P, options, dt)
    pos = np.empty((t.size + 1, 3))
    pos[0] = model.xi
    for k in range(t.size):
        model.step(ff.w[k], 1)  # the command of sample k held over [t_k, t_k + dt)
        pos[k + 1] = model.xi
    planned = PAPER.pos(np.arange(t.size + 1) * dt)
    # Measured: max |x - planned| = 8.4e-6 m (both formulations; the zero-order hold of the
    # commands is the error), |y| < 1e-16 m, |z| < 4.4e-9 m, x(7 s) = 0.670975 m.
    assert np.max(np.abs(pos[:, 0] - planned)) < 2e-5
    assert np.max(np.abs(pos[:, 1])) < 1e-9 and np.max(np.abs(pos[:, 2])) < 1e-7
    assert pos[-1, 0] == pytest.approx(PAPER.distance, abs=2e-5)


def test_scalar_evaluation_matches_the_vectorised_one():
    from autopilot.trajectory.jounce import JounceProfile

    prof = JounceProfile(1.0, 0.5, 2.0)
    t = np.linspace(-1.0, prof.duration + 1.0, 777)
    vectorised = np.array(prof.all(t)).T
    scalar = np.array([prof.at(x) for x in t])
    assert np.allclose(scalar, vectorised, rtol=0, atol=1e-12)


def test_leg_motion_is_reference_on_floats():
    from autopilot.trajectory.jounce import Leg

    leg = Leg.plan(np.array([1.0, -2.0, 3.0]), np.array([6.0, 2.0, 5.0]), 10.0, 2.0, 1.5)
    for t in np.linspace(9.0, leg.t_end + 1.0, 97):
        pos, vel, acc = leg.motion(t)
        ref = leg.reference(t)
        assert np.allclose(pos, ref.pos, atol=1e-12) and np.allclose(vel, ref.vel, atol=1e-12)
        assert np.allclose(acc, ref.acc, atol=1e-12)


def test_compiled_leg_motion_equals_the_python_evaluation_bit_for_bit():
    """Leg.motion (compiled) against JounceProfile.at (CPython: libm pow for tau**2, tau**3) projected
    on the leg, on every piece of a cruising leg, a short one (c = 0: coinciding piece starts) and a
    zero-length one: the same floats, not just close."""
    from autopilot.trajectory.jounce import Leg

    rng = np.random.default_rng(np.random.SeedSequence(2917).spawn(1)[0])
    legs = [Leg.plan(np.array([1.0, -2.0, 3.0]), np.array([61.0, 22.0, 15.0]), 10.0, 5.0, 2.0),
            Leg.plan(np.array([0.3, 0.1, 2.0]), np.array([0.9, -0.4, 2.5]), 3.25, 5.0, 2.0),
            Leg.plan(np.array([4.0, 4.0, 4.0]), np.array([4.0, 4.0, 4.0]), 1.0, 5.0, 2.0)]  # fmt: skip
    differing = 0
    for leg in legs:
        starts = leg.profile._pieces_py[0]
        times = np.concatenate((rng.uniform(leg.t0 - 1.0, leg.t_end + 1.0, 4000), leg.t0 + np.array(starts)))
        (ux, uy, uz), (x0, y0, z0) = leg._unit_py, leg._start_py
        for t in times.tolist():
            if t >= leg.t_end:
                continue
            s, v, a, _, _ = leg.profile.at(t - leg.t0)
            expected = ((x0 + s * ux, y0 + s * uy, z0 + s * uz), (v * ux, v * uy, v * uz), (a * ux, a * uy, a * uz))
            got = leg.motion(t)
            differing += got != expected
    assert differing == 0
    assert legs[1].profile.c == 0.0  # the short leg really has coinciding piece starts
