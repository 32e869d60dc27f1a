"""Tests of the control mathematics: allocation (Eq. 24), the PD stabiliser (Eq. 23), the integrated PD (Eq. 29-30).

The closed-loop tests fly the paper's plant (quadcore.model.quadmodel.QuadModel) with these controllers; their
numbers were measured with this code and are quoted in the assertions' comments.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.control.allocation import allocate, allocate_batch, rotor_speeds_squared
from autopilot.control.integrated_pd import IntegratedPD, IntegratedPDGains
from autopilot.control.pd import StabilizationGains, stabilization_pd
from autopilot.trajectory.jounce import JounceProfile
from quadcore.model.dynamics import E_FORCE
from quadcore.model.equations import thrust_torques
from quadcore.model.quadmodel import QuadModel
from quadcore.model.params import ModelOptions, VehicleParams

P = VehicleParams()
U = P.w_max**2
T_MAX = 4 * P.k * U
ZERO = np.zeros(3)


# --- allocation -------------------------------------------------------------------------------


def _random_feasible(rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.uniform(0.05, 0.95, size=(n, 4)) * P.w_max


def test_eq24_inverts_eq7_8_exactly():
    rng = np.random.default_rng(1)
    for w in _random_feasible(rng, 200):
        T, tau = thrust_torques(w, P)
        np.testing.assert_allclose(rotor_speeds_squared(T, tau, P), w**2, rtol=1e-12)


def test_eq24_reports_infeasible_squares_unclipped():
    # Hover thrust with a roll torque larger than the rotors can give: rotor 2 would need w^2 < 0;
    # near full thrust a moderate one asks rotor 4 for more than w_max.
    assert rotor_speeds_squared(P.m * P.g, np.array([0.7, 0.0, 0.0]), P)[1] < 0.0
    assert rotor_speeds_squared(0.9 * T_MAX, np.array([0.2, 0.0, 0.0]), P)[3] > U


def test_feasible_requests_are_returned_exactly():
    rng = np.random.default_rng(2)
    for w in _random_feasible(rng, 200):
        T, tau = thrust_torques(w, P)
        a = allocate(T, tau, P)
        assert not a.saturated and not a.thrust_clipped
        assert a.yaw_scale == 1.0 and a.roll_pitch_scale == 1.0
        np.testing.assert_allclose(a.w, w, rtol=1e-12)
        assert a.T == pytest.approx(T, rel=1e-12)
        np.testing.assert_allclose(a.tau, tau, rtol=1e-9, atol=1e-15)


def test_yaw_only_infeasible_keeps_thrust_and_roll_pitch():
    T = P.m * P.g
    tau = np.array([0.05, -0.08, 0.2])  # yaw torque far beyond 4 b w_max^2 / 2 at hover
    a = allocate(T, tau, P)
    assert a.saturated and not a.thrust_clipped
    assert a.roll_pitch_scale == 1.0 and 0.0 < a.yaw_scale < 1.0
    assert a.T == pytest.approx(T, rel=1e-12)
    np.testing.assert_allclose(a.tau[:2], tau[:2], rtol=1e-12)
    assert a.tau[2] == pytest.approx(a.yaw_scale * tau[2], rel=1e-12)
    assert a.tau[2] > 0.0
    # Largest feasible: a rotor sits on a bound (0 or w_max).
    assert np.min(np.abs(np.r_[a.w, a.w - P.w_max])) < 1e-6


def test_yaw_that_makes_the_request_fit_is_kept():
    # Roll/pitch alone would push rotor 3 above w_max; the requested yaw (-w3^2 in Eq. 8) brings it back.
    T = 0.8 * T_MAX
    tau = np.array([0.0, 0.3, 0.02])
    assert rotor_speeds_squared(T, np.r_[tau[:2], 0.0], P)[2] > U
    a = allocate(T, tau, P)
    assert not a.saturated and a.yaw_scale == 1.0 and a.roll_pitch_scale == 1.0
    np.testing.assert_allclose(a.tau, tau, rtol=1e-12)
    # With 8x the yaw, rotors 2 and 4 overflow: the largest yaw fraction that fits is kept (measured 0.57).
    a = allocate(T, tau * [1, 1, 8], P)
    assert a.roll_pitch_scale == 1.0 and 0.0 < a.yaw_scale < 1.0
    np.testing.assert_allclose(a.tau[:2], tau[:2], rtol=1e-12)


def test_roll_pitch_scaled_as_a_vector_keeping_thrust():
    T = 0.8 * T_MAX
    tau = np.array([0.3, -0.4, 0.01])
    a = allocate(T, tau, P)
    assert a.saturated and 0.0 < a.roll_pitch_scale < 1.0
    assert a.T == pytest.approx(T, rel=1e-12)
    np.testing.assert_allclose(a.tau[:2], a.roll_pitch_scale * tau[:2], rtol=1e-12)
    assert np.all(a.w >= 0.0) and np.all(a.w <= P.w_max)
    # No larger roll/pitch scale is feasible at this thrust (with yaw 0).
    bigger = rotor_speeds_squared(T, np.r_[(a.roll_pitch_scale + 1e-9) * tau[:2], 0.0], P)
    assert np.any((bigger < 0.0) | (bigger > U))


@pytest.mark.parametrize("T, expected", [(-1.0, 0.0), (2 * T_MAX, T_MAX)])
def test_thrust_outside_range_is_clipped(T, expected):
    a = allocate(T, np.array([0.01, 0.01, 0.001]), P)
    assert a.thrust_clipped and a.saturated
    assert a.T == pytest.approx(expected, abs=1e-12)
    assert np.all(a.w >= 0.0) and np.all(a.w <= P.w_max)


def test_allocation_beats_plain_clipping_on_random_infeasible_requests():
    rng = np.random.default_rng(7)
    n = 2000
    T = rng.uniform(0.2, 1.0, n) * T_MAX
    tau = rng.normal(size=(n, 3)) * np.array([0.3, 0.3, 0.03])
    u = np.array([rotor_speeds_squared(T[i], tau[i], P) for i in range(n)])
    bad = np.any((u < 0.0) | (u > U), axis=1)
    T, tau, u = T[bad], tau[bad], u[bad]
    assert bad.sum() > 500  # measured 870 of 2000
    a = allocate_batch(T, tau, P)
    assert np.all((a.w >= 0.0) & (a.w <= P.w_max))
    clipped = [thrust_torques(w, P) for w in np.sqrt(np.clip(u, 0.0, U))]
    T_clip = np.array([c[0] for c in clipped])
    tau_clip = np.array([c[1] for c in clipped])

    # Thrust: exact with the allocation (measured max 1.8e-15 N), off by 0.52 N on average when clipping.
    assert np.max(np.abs(a.T - T)) < 1e-12
    assert np.mean(np.abs(T_clip - T)) > 0.3
    # Roll/pitch direction: exact with the allocation; clipping turns it by up to 66 deg (cos 0.41).
    def cos_angle(x, y):
        return np.sum(x * y, axis=1) / (np.linalg.norm(x, axis=1) * np.linalg.norm(y, axis=1))

    keep = a.roll_pitch_scale > 0.0
    assert np.min(cos_angle(a.tau[keep, :2], tau[keep, :2])) > 1.0 - 1e-12
    assert np.min(cos_angle(tau_clip[:, :2], tau[:, :2])) < 0.6
    # Cross-axis roll/pitch error (perpendicular to the request): 0 versus 0.027 N m mean when clipping.
    unit = tau[:, :2] / np.linalg.norm(tau[:, :2], axis=1)[:, None]

    def perpendicular(x):
        return np.linalg.norm(x - np.sum(x * unit, axis=1)[:, None] * unit, axis=1)

    assert np.max(perpendicular(a.tau[:, :2])) < 1e-12
    assert np.mean(perpendicular(tau_clip[:, :2])) > 0.01
    # Yaw never reverses (up to rounding when it is given up entirely).
    assert np.all(a.tau[:, 2] * np.sign(tau[:, 2]) > -1e-12)


def test_batch_matches_single():
    rng = np.random.default_rng(3)
    T = rng.uniform(-0.1, 1.2, 50) * T_MAX
    tau = rng.normal(size=(50, 3)) * 0.2
    b = allocate_batch(T, tau, P)
    for i in range(50):
        a = allocate(T[i], tau[i], P)
        np.testing.assert_allclose(a.w, b.w[i], rtol=1e-14)
        assert a.saturated == b.saturated[i] and a.yaw_scale == b.yaw_scale[i]


@pytest.mark.parametrize("T, tau", [(math.nan, [0, 0, 0]), (1.0, [0, math.inf, 0]), (1.0, [0, 0])])
def test_allocation_rejects_bad_input(T, tau):
    with pytest.raises(ValueError, match="allocate"):
        allocate(T, np.array(tau, dtype=float), P)


# --- Section 4 PD stabiliser (Eq. 23) -------------------------------------------------------------


def test_stabilization_gains_are_table_2():
    g = StabilizationGains()
    assert (g.K_z_P, g.K_z_D) == (1.5, 2.5)
    assert (g.K_phi_P, g.K_phi_D, g.K_theta_P, g.K_theta_D, g.K_psi_P, g.K_psi_D) == (6, 1.75, 6, 1.75, 6, 1.75)
    with pytest.raises(ValueError, match="K_z_P"):
        StabilizationGains(K_z_P=-1.0)


def test_stabilization_pd_is_eq23():
    eta = np.radians([10.0, -5.0, 20.0])
    eta_dot = np.array([0.1, -0.2, 0.3])
    T, tau = stabilization_pd(1.0, 0.5, eta, eta_dot, P, z_d=0.2, z_dot_d=0.1, eta_d=(0.0, 0.1, 0.0))
    expected_T = (P.g + 2.5 * (0.1 - 0.5) + 1.5 * (0.2 - 1.0)) * P.m / (math.cos(eta[0]) * math.cos(eta[1]))
    assert T == pytest.approx(expected_T, rel=1e-14)
    np.testing.assert_allclose(
        tau,
        [
            (1.75 * -0.1 + 6 * -eta[0]) * P.Ixx,
            (1.75 * 0.2 + 6 * (0.1 - eta[1])) * P.Iyy,
            (1.75 * -0.3 + 6 * -eta[2]) * P.Izz,
        ],
        rtol=1e-14,
    )


def test_section4_stabilisation_reproduces_the_paper():
    """xi0 = (0, 0, 1) m, eta0 = (10, 10, 10) deg, z_d = 0: stable after 5 s, x drifts > 1 m, y ~ -0.5 m."""
    # The quaternion model gives the same numbers as Euler-Lagrange (to 1e-8 m) and is compiled once per run.
    model = QuadModel(P, ModelOptions(gyroscopic=False), 1e-3)
    model.reset(xi=(0.0, 0.0, 1.0), eta=np.radians([10.0, 10.0, 10.0]))
    saturated = 0
    for _ in range(10_000):
        T, tau = stabilization_pd(model.xi[2], model.xi_dot[2], model.eta, model.eta_dot, P)
        a = allocate(T, tau, P)
        saturated += a.saturated
        model.step(a.w, 1)
        if model.steps == 5000:
            eta5, z5 = model.eta, model.xi[2]
    # Measured at 5 s: angles (0.019, 0.007, 0.009) deg, z = 0.060 m; at 10 s x = 1.117 m, y = -0.477 m.
    assert saturated == 0
    assert np.max(np.abs(np.degrees(eta5))) < 0.05 and abs(z5) < 0.07
    assert 1.0 < model.xi[0] < 1.25 and -0.55 < model.xi[1] < -0.4 and abs(model.xi[2]) < 0.005


# --- Section 5.2 integrated PD (Eq. 29-30) --------------------------------------------------------


def test_integrated_gains_are_table_3():
    g = IntegratedPDGains()
    assert (g.K_x_P, g.K_x_D, g.K_x_DD) == (1.85, 0.75, 1.0)
    assert (g.K_y_P, g.K_y_D, g.K_y_DD) == (8.55, 0.75, 1.0)  # ERRATA Q1: printed value kept
    assert (g.K_z_P, g.K_z_D, g.K_z_DD) == (1.85, 0.75, 1.0)
    assert (g.K_phi_P, g.K_phi_D, g.K_theta_P, g.K_theta_D, g.K_psi_P, g.K_psi_D) == (3, 0.75, 3, 0.75, 3, 0.75)
    assert g.K_I == (0.0, 0.0, 0.0) and g.feedforward is False and g.tilt_max == pytest.approx(math.pi / 2)


@pytest.mark.parametrize(
    "kw", [dict(K_x_P=-1.0), dict(K_I=(0.1, 0.1)), dict(K_I=(0.1, math.nan, 0.1)), dict(tilt_max=2.0), dict(feedforward=1)]
)
def test_integrated_gains_reject_nonsense(kw):
    with pytest.raises(ValueError):
        IntegratedPDGains(**kw)


def _update(c: IntegratedPD, dt=0.01, xi=ZERO, xi_dot=ZERO, xi_ddot=ZERO, eta=ZERO, eta_dot=ZERO, ref=ZERO, psi_d=0.0):
    return c.update(dt, xi, xi_dot, xi_ddot, eta, eta_dot, ref, ZERO, ZERO, psi_d, 0.0, P)


def test_hover_on_reference_commands_weight_and_no_torque():
    out = _update(IntegratedPD())
    assert out.T == pytest.approx(P.m * P.g, rel=1e-14)
    assert out.phi_c == 0.0 and out.theta_c == 0.0
    np.testing.assert_allclose(out.tau, 0.0, atol=1e-18)


def test_one_update_follows_eq29_eq26_eq30():
    c = IntegratedPD()
    out = _update(c, ref=np.array([1.0, 0.0, 0.0]))  # 1 m behind in x, at rest, level
    assert out.d[0] == pytest.approx(1.85)  # Eq. 29
    assert out.theta_c == pytest.approx(math.atan(1.85 / P.g), rel=1e-14)  # Eq. 26
    assert out.phi_c == pytest.approx(0.0, abs=1e-15)
    assert out.T == pytest.approx(P.m * math.hypot(1.85, P.g), rel=1e-14)
    # First update: commanded rate 0 (no previous command), so tau_theta = K_P theta_c Iyy (Eq. 30).
    assert out.tau[1] == pytest.approx(3.0 * out.theta_c * P.Iyy, rel=1e-14)
    # Second update, 2 cm closer: the commanded pitch rate is the backward difference over dt.
    out2 = _update(c, dt=0.01, ref=np.array([0.98, 0.0, 0.0]))
    assert out2.theta_c_dot == pytest.approx((out2.theta_c - out.theta_c) / 0.01, rel=1e-12)
    assert out2.tau[1] == pytest.approx((3.0 * out2.theta_c + 0.75 * out2.theta_c_dot) * P.Iyy, rel=1e-12)


def test_yaw_error_takes_the_short_way():
    out = _update(IntegratedPD(), eta=np.array([0.0, 0.0, math.radians(170)]), psi_d=math.radians(-170))
    assert out.tau[2] == pytest.approx(3.0 * math.radians(20) * P.Izz, rel=1e-12)


def test_tilt_limit_and_thrust_at_the_limited_attitude():
    c = IntegratedPD(IntegratedPDGains(tilt_max=math.radians(20)))
    out = _update(c, ref=np.array([0.0, 0.0, 0.0]), xi=np.array([-10.0, 0.0, 0.0]))
    assert out.theta_c == pytest.approx(math.radians(20))
    # The thrust is the request projected on the limited thrust axis.
    assert out.T == pytest.approx(P.m * (out.d[0] * math.sin(out.theta_c) + P.g * math.cos(out.theta_c)), rel=1e-12)


def test_integral_is_clamped():
    c = IntegratedPD(IntegratedPDGains(K_I=(0.5, 0.5, 0.5), integral_limit=0.3))
    for _ in range(100):
        _update(c, dt=0.01, ref=np.array([1.0, -2.0, 0.001]))
    np.testing.assert_allclose(c.integral, [0.3, -0.3, 0.001], rtol=1e-12)
    c.reset()
    np.testing.assert_array_equal(c.integral, 0.0)


def test_update_rejects_bad_dt_and_state():
    c = IntegratedPD()
    with pytest.raises(ValueError, match="dt"):
        _update(c, dt=0.0)
    with pytest.raises(ValueError, match="non-finite"):
        _update(c, xi=np.array([math.nan, 0.0, 0.0]))


def _fly(model: QuadModel, controller: IntegratedPD, dt: float, substeps: int, n: int, ref_pos, ref_vel, ref_acc):
    """Closed loop: the acceleration the controller sees is the one the last command produced (ERRATA Q2)."""
    pos = np.empty((n + 1, 3))
    d_z = np.empty(n)
    pos[0] = model.xi
    for k in range(n):
        out = controller.update(
            dt, model.xi, model.xi_dot, model.derivative()[3:6], model.eta, model.eta_dot,
            ref_pos[k], ref_vel[k], ref_acc[k], 0.0, 0.0, P,
        )  # fmt: skip
        d_z[k] = out.d[2]
        model.step(allocate(out.T, out.tau, P).w, substeps)
        pos[k + 1] = model.xi
    return pos, d_z


def test_paper_example_closed_loop_at_dt_1e4_stays_bounded():
    """Table 3 gains, dt = 1e-4 s, x follows a = 1, b = 0.5, c = 2 (Fig. 10); y, z held at 0, for 10 s."""
    dt, n = 1e-4, 100_000
    t = np.arange(n + 1) * dt
    x, v, a, _, _ = JounceProfile(1.0, 0.5, 2.0).all(t)
    ex = np.array([1.0, 0.0, 0.0])
    model = QuadModel(P, ModelOptions(), dt)
    pos, _ = _fly(model, IntegratedPD(), dt, 1, n, x[:, None] * ex, v[:, None] * ex, a[:, None] * ex)
    err = np.linalg.norm(pos - x[:, None] * ex, axis=1)
    # Measured: max 0.081 m at t = 2.27 s, 0.0025 m at 9 s, 0.0134 m at 10 s (still fluctuating, as the
    # paper says of Fig. 16); y ~ 1e-8 m, z ~ 3e-5 m.
    assert err.max() < 0.1
    assert err[-1] < 0.02
    assert np.max(np.abs(pos[:, 1])) < 1e-6 and np.max(np.abs(pos[:, 2])) < 1e-3


def _step_to_step_amplitude(k_dd: float, dt: float, substeps: int, seconds: float) -> np.ndarray:
    """|d_z(k) - d_z(k-1)| while hovering after a 1 mm/s vertical velocity glitch, Table 3 with K_y_P = 1.85."""
    model = QuadModel(P, ModelOptions(), dt / substeps)
    model.reset(xi_dot=(0.0, 0.0, 1e-3))
    gains = IntegratedPDGains(K_y_P=1.85, K_x_DD=k_dd, K_y_DD=k_dd, K_z_DD=k_dd)
    n = int(round(seconds / dt))
    hold = np.zeros((n, 3))
    _, d_z = _fly(model, IntegratedPD(gains), dt, substeps, n, hold, hold, hold)
    return np.abs(np.diff(d_z))


def test_errata_q2_k_dd_1_leaves_a_step_to_step_mode_undamped():
    # At the paper's dt = 1e-4 s: the alternating part of d_z does not decay with K_DD = 1 (measured
    # 2.16e-4 -> 2.20e-4 m/s^2 over 2000 steps); with K_DD = 0.9 it falls by > 1000x within 100 steps.
    amp1 = _step_to_step_amplitude(1.0, 1e-4, 1, 0.2)
    amp09 = _step_to_step_amplitude(0.9, 1e-4, 1, 0.2)
    assert amp1[-20:].max() >= 0.99 * amp1[:20].max()
    assert amp09[100:120].max() < 1e-3 * amp09[:20].max()


def test_errata_q2_k_dd_1_grows_at_the_250_hz_control_rate():
    # Control at 250 Hz (4 ms, physics 1 ms x 4): with K_DD = 1 the same mode grows (measured x1.7 per 5 s,
    # 2.4e-4 -> 5.6e-3 m/s^2 in 30 s; with a steady push it runs away and the vehicle falls); K_DD = 0.9 damps it.
    amp1 = _step_to_step_amplitude(1.0, 4e-3, 4, 30.0)
    amp09 = _step_to_step_amplitude(0.9, 4e-3, 4, 30.0)
    assert amp1[-250:].max() > 10.0 * amp1[:250].max()
    assert amp09[-250:].max() < 1e-4 * amp09[:250].max()


def test_errata_q1_printed_k_y_p_is_unstable_when_y_moves():
    """The paper's example moves only x, which hides K_y_P = 8.55; move along y instead (dt 1e-3, 10 s)."""
    dt, n = 1e-3, 10_000
    t = np.arange(n + 1) * dt
    y, v, a, _, _ = JounceProfile(1.0, 0.5, 2.0).all(t)
    ey = np.array([0.0, 1.0, 0.0])
    refs = (y[:, None] * ey, v[:, None] * ey, a[:, None] * ey)
    errors = {}
    for k_y_p in (8.55, 1.85):
        model = QuadModel(P, ModelOptions(), dt)
        pos, _ = _fly(model, IntegratedPD(IntegratedPDGains(K_y_P=k_y_p)), dt, 1, n, *refs)
        errors[k_y_p] = np.linalg.norm(pos - refs[0], axis=1)
    # Measured: 8.55 -> 3.5 m off after 10 s and growing; 1.85 -> at most 0.08 m, like x.
    assert errors[8.55][-1] > 1.0
    assert errors[1.85].max() < 0.1


@pytest.mark.parametrize("k_i, bound", [((0.3, 0.3, 0.3), 0.01), ((0.0, 0.0, 0.0), None)])
def test_integral_removes_the_offset_of_a_steady_force(k_i, bound):
    """A steady 0.3, -0.2, 0.4 N push while holding the origin, control at 250 Hz, K_DD = 0.5 (see Q2)."""
    force = np.array([0.3, -0.2, 0.4])
    gains = IntegratedPDGains(
        K_y_P=1.85, K_x_DD=0.5, K_y_DD=0.5, K_z_DD=0.5, K_I=k_i, integral_limit=10.0, feedforward=True
    )
    model = QuadModel(P, ModelOptions(), 1e-3)
    model.env[E_FORCE : E_FORCE + 3] = force
    n = 10_000  # 40 s
    hold = np.zeros((n, 3))
    pos, _ = _fly(model, IntegratedPD(gains), 4e-3, 4, n, hold, hold, hold)
    settled = np.abs(pos[-1250:]).max(axis=0)  # last 5 s
    if bound is not None:
        # Measured: 2.7 mm at 30 s, below 0.1 mm at 35-40 s.
        assert np.all(settled < bound)
    else:
        # The PD alone settles where K_P e balances the push: e = F / (m K_P) = (0.347, 0.231, 0.462) m.
        np.testing.assert_allclose(np.abs(pos[-1]), np.abs(force) / (P.m * 1.85), rtol=0.01)


def _euler_rates_py(eta, nu):
    """Eq. 4 on Python floats (CPython's libm): the oracle for the compiled rates."""
    phi, theta, _ = (float(x) for x in eta)
    p, q, r = (float(x) for x in nu)
    sph, cph, cth, tth = math.sin(phi), math.cos(phi), math.cos(theta), math.tan(theta)
    return (p + (sph * q + cph * r) * tth, cph * q - sph * r, (sph * q + cph * r) / cth)


def test_compiled_control_step_is_pd_update_then_allocate_bit_for_bit():
    # The flight step's one compiled call must give exactly what IntegratedPD.update followed by allocate
    # gives (with Eq. 4 evaluated on Python floats), step after step, with the mission extensions on
    # (integrals, feed-forward, tilt limit) and through saturated requests.
    from autopilot.control.control_step import ControlStep, euler_rates
    from autopilot.control.integrated_pd import pack_vehicle
    from autopilot.parameters import default_flight_settings

    s = default_flight_settings()
    gains, p = s.gains, s.vehicle
    assert any(gains.K_I) and gains.K_att_I > 0 and gains.feedforward and gains.tilt_max < math.pi / 2
    step, ref_pd = ControlStep(IntegratedPD(gains), pack_vehicle(p)), IntegratedPD(gains)
    rng = np.random.default_rng(3)
    saturated = 0
    for k in range(400):
        scale = 0.05 if k % 4 else 3.0  # every fourth step a violent one, to saturate the rotors
        xi, xi_dot, xi_ddot = rng.normal(size=3), rng.normal(size=3) * scale, rng.normal(size=3) * scale
        eta, nu = rng.normal(size=3) * 0.3, rng.normal(size=3) * scale
        pos, vel, acc = (tuple(rng.normal(size=3).tolist()) for _ in range(3))
        psi = float(rng.normal())
        rates = _euler_rates_py(eta, nu)
        assert euler_rates(eta[0], eta[1], nu[0], nu[1], nu[2]) == rates
        out = ref_pd.update(0.004, xi, xi_dot, xi_ddot, eta, np.array(rates), pos, vel, acc, psi, 0.0, p)
        expected = allocate(out.T, out.tau, p)
        got = step(0.004, xi, xi_dot, xi_ddot, eta, nu, pos, vel, acc, psi)
        assert got.w.tobytes() == expected.w.tobytes() and got.T == expected.T and got.T_requested == expected.T_requested
        assert (got.saturated, got.thrust_clipped) == (expected.saturated, expected.thrust_clipped)
        assert (got.yaw_scale, got.roll_pitch_scale) == (expected.yaw_scale, expected.roll_pitch_scale)
        assert step.pd.state.tobytes() == ref_pd.state.tobytes()
        saturated += got.saturated
    assert 20 < saturated < 400


def test_compiled_control_step_rejects_what_the_pd_and_allocation_reject():
    from autopilot.control.control_step import ControlStep
    from autopilot.control.integrated_pd import pack_vehicle

    step = ControlStep(IntegratedPD(), pack_vehicle(P))
    with pytest.raises(ValueError, match="dt"):
        step(0.0, ZERO, ZERO, ZERO, ZERO, ZERO, (0.0,) * 3, (0.0,) * 3, (0.0,) * 3, 0.0)
    with pytest.raises(ValueError, match="non-finite"):
        step(0.004, np.array([math.nan, 0.0, 0.0]), ZERO, ZERO, ZERO, ZERO, (0.0,) * 3, (0.0,) * 3, (0.0,) * 3, 0.0)
    with pytest.raises(ValueError, match="allocate"):  # a finite command at a non-finite attitude
        step(0.004, ZERO, ZERO, ZERO, np.array([math.inf, 0.0, 0.0]), ZERO, (0.0,) * 3, (0.0,) * 3, (0.0,) * 3, 0.0)


def test_control_step_on_a_leg_is_the_step_on_the_legs_motion_bit_for_bit():
    # leg_step.step_on_leg evaluates Leg.motion inside the compiled call: the same rotor speeds, outcome
    # and controller state as the step given leg.motion(t), before, during and after the leg.
    from autopilot.control.control_step import ControlStep
    from autopilot.leg_step import step_on_leg
    from autopilot.control.integrated_pd import pack_vehicle
    from autopilot.parameters import default_flight_settings
    from autopilot.trajectory.jounce import Leg

    s = default_flight_settings()
    on_leg, plain = (ControlStep(IntegratedPD(s.gains), pack_vehicle(s.vehicle)) for _ in range(2))
    leg = Leg.plan(np.array([0.0, 0.0, 2.0]), np.array([8.0, -3.0, 4.0]), 1.0, 3.0, 2.0)
    rng = np.random.default_rng(np.random.SeedSequence(4451).spawn(1)[0])
    times = np.arange(0.5, leg.t_end + 1.0, 0.004).tolist()
    for t in times:
        xi, xi_dot, xi_ddot = rng.normal(size=3), rng.normal(size=3) * 0.3, rng.normal(size=3) * 0.3
        eta, nu = rng.normal(size=3) * 0.2, rng.normal(size=3) * 0.3
        got = step_on_leg(on_leg, 0.004, xi, xi_dot, xi_ddot, eta, nu, t, leg, 0.3)
        expected = plain(0.004, xi, xi_dot, xi_ddot, eta, nu, *leg.motion(t), 0.3)
        assert got.w.tobytes() == expected.w.tobytes() and got[1:] == expected[1:]
        assert on_leg.pd.state.tobytes() == plain.pd.state.tobytes()
    assert times[0] < leg.t0 and times[-1] > leg.t_end
