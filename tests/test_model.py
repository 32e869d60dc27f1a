"""The plant against physics: equilibria, conservation laws, convergence order, and the paper's algebra."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadcore.model import dynamics as dyn
from quadcore.model.equations import (
    body_torque_for,
    coriolis_C,
    euler_from_rotation,
    euler_lagrange_eta_ddot,
    jacobian_J,
    rotation_matrix,
    thrust_torques,
    w_eta,
    w_eta_inv,
    w_eta_inv_dot,
)
from quadcore.model.quadmodel import NonFiniteStateError, QuadModel, SingularAttitudeError
from quadcore.model.params import Formulation, ModelOptions, VehicleParams

P = VehicleParams()
ALL = list(Formulation)


def model(formulation=Formulation.QUATERNION, params=P, dt=1e-3, **options) -> QuadModel:
    return QuadModel(params, ModelOptions(formulation=formulation, **options), dt=dt)


@pytest.mark.parametrize("formulation", ALL)
def test_hover_at_w_h_stays_put(formulation):
    m = model(formulation)
    w_h = math.sqrt(P.m * P.g / (4 * P.k))
    assert w_h == pytest.approx(P.hover_speed)
    m.step(np.full(4, w_h), 10_000)  # 10 s
    assert m.t == pytest.approx(10.0)
    assert np.max(np.abs(m.xi)) < 1e-9
    assert np.max(np.abs(m.eta)) < 1e-12


def test_free_fall_reaches_drag_terminal_velocity():
    m = model(dt=1e-3)
    m.step(np.zeros(4), 5000)
    v_t = P.m * P.g / P.Az  # Eq. 21 with T = 0: m z_ddot = -m g - A_z z_dot
    expected = -v_t * (1.0 - math.exp(-P.Az / P.m * 5.0))
    assert m.xi_dot[2] == pytest.approx(expected, rel=1e-9)
    m.step(np.zeros(4), 60_000)
    assert m.xi_dot[2] == pytest.approx(-v_t, rel=1e-6)
    assert v_t == pytest.approx(18.36, abs=0.01)


def test_torque_free_rotation_conserves_energy_and_angular_momentum():
    params = P.replace(Ax=0.0, Ay=0.0, Az=0.0)
    m = model(params=params, dt=1e-3, gyroscopic=False)
    nu0 = np.array([1.0, 2.0, 0.5])
    m.reset(nu=nu0, w=np.zeros(4))
    I = params.inertia
    e0, h0 = 0.5 * nu0 @ I @ nu0, np.linalg.norm(I @ nu0)
    m.step(np.zeros(4), 10_000)
    nu = m.nu
    assert not np.allclose(nu, nu0, atol=1e-3)  # it really tumbles
    assert 0.5 * nu @ I @ nu == pytest.approx(e0, rel=1e-9)
    assert np.linalg.norm(I @ nu) == pytest.approx(h0, rel=1e-9)


def _manoeuvre(formulation, dt, T=1.0, **options):
    m = model(formulation, dt=dt, **options)
    m.reset(eta=np.radians([10.0, -5.0, 20.0]), nu=(0.3, -0.2, 0.1))
    w = P.hover_speed * np.array([1.02, 0.99, 1.0, 1.01])
    m.step(w, int(round(T / dt)))
    return np.concatenate([m.xi, m.xi_dot, m.eta, m.nu])


@pytest.mark.parametrize("formulation", ALL)
def test_rk4_error_falls_16x_when_dt_halves(formulation):
    ref = _manoeuvre(formulation, 1e-4)
    errors = [np.max(np.abs(_manoeuvre(formulation, dt) - ref)) for dt in (0.02, 0.01, 0.005)]
    ratios = [errors[0] / errors[1], errors[1] / errors[2]]
    for r in ratios:
        assert 13.0 < r < 19.0, f"convergence ratios {ratios}, errors {errors}"


def test_newton_euler_and_euler_lagrange_agree():
    # Eq. 20 omits the gyroscopic term, so compare with it off (ERRATA E7 makes the two equal).
    ne = _manoeuvre(Formulation.NEWTON_EULER, 1e-3, T=2.0, gyroscopic=False)
    el = _manoeuvre(Formulation.EULER_LAGRANGE, 1e-3, T=2.0, gyroscopic=False)
    assert np.max(np.abs(ne - el)) < 1e-9


def test_euler_lagrange_equals_newton_euler_with_gyroscopic_term():
    ne = _manoeuvre(Formulation.NEWTON_EULER, 1e-3, T=2.0)
    el = _manoeuvre(Formulation.EULER_LAGRANGE, 1e-3, T=2.0)
    assert np.max(np.abs(ne - el)) < 1e-9


def test_quaternion_and_euler_angles_give_the_same_trajectory_away_from_the_singularity():
    q = _manoeuvre(Formulation.QUATERNION, 1e-3, T=2.0)
    e = _manoeuvre(Formulation.NEWTON_EULER, 1e-3, T=2.0)
    diff = q - e
    diff[6:9] = (diff[6:9] + np.pi) % (2 * np.pi) - np.pi  # the quaternion reports angles wrapped
    assert np.max(np.abs(diff)) < 1e-9


def test_quaternion_model_survives_a_flip_euler_angles_do_not():
    flip = dict(eta=(0.0, 0.0, 0.0), nu=(0.0, 6.0, 0.0))  # a pitch rate of 6 rad/s: through 90 deg in 0.26 s
    m = model(Formulation.QUATERNION)
    m.reset(**flip)
    pitches = []
    for _ in range(100):
        m.step(np.full(4, P.hover_speed), 10)
        pitches.append(m.eta[1])
        R = m.R
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert max(pitches) > math.radians(85)  # it went over the top ...
    assert np.all(np.isfinite(m.x))  # ... and carried on
    assert abs(np.linalg.norm(m.x[dyn.QQ : dyn.QQ + 4]) - 1.0) < 1e-12
    e = model(Formulation.NEWTON_EULER)
    e.reset(**flip)
    with pytest.raises((SingularAttitudeError, NonFiniteStateError), match="theta|non-finite"):
        for _ in range(100):
            e.step(np.full(4, P.hover_speed), 10)


def test_non_finite_input_is_an_error_not_a_nan_flight():
    m = model()
    with pytest.raises(NonFiniteStateError, match="non-finite"):
        m.step(np.array([np.nan, 600.0, 600.0, 600.0]), 1)


def test_invalid_parameters_are_rejected_with_the_field_name():
    with pytest.raises(ValueError, match="VehicleParams.m"):
        VehicleParams(m=0.0)
    with pytest.raises(ValueError, match="VehicleParams.Ixx"):
        VehicleParams(Ixx=float("nan"))
    with pytest.raises(ValueError, match="dt"):
        QuadModel(dt=0.0)


def test_rotation_matrix_is_orthonormal_and_inverts_to_the_angles():
    rng = np.random.default_rng(1)
    for phi, theta, psi in rng.uniform([-3, -1.5, -3], [3, 1.5, 3], size=(200, 3)):
        R = rotation_matrix(phi, theta, psi)
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-14)
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-14)
        assert np.allclose(euler_from_rotation(R), (phi, theta, psi), atol=1e-9)
        assert np.allclose(w_eta(phi, theta) @ w_eta_inv(phi, theta), np.eye(3), atol=1e-12)


def test_w_eta_inverse_derivative_matches_finite_differences():
    # ERRATA E4: only the corrected entries agree with a numerical derivative.
    phi, theta, dphi, dtheta, h = 0.4, -0.3, 0.7, -1.1, 1e-6
    numeric = (w_eta_inv(phi + dphi * h, theta + dtheta * h) - w_eta_inv(phi - dphi * h, theta - dtheta * h)) / (2 * h)
    assert np.allclose(w_eta_inv_dot(phi, theta, dphi, dtheta), numeric, atol=1e-8)


def test_euler_lagrange_matrices_match_the_rigid_body():
    # J = W^T I W (Eq. 16) and W^T (I nu_dot + nu x I nu) = J eta_ddot + C eta_dot (ERRATA E6, E7).
    rng = np.random.default_rng(2)
    I = P.inertia
    for _ in range(50):
        eta = rng.uniform(-1.0, 1.0, 3)
        eta_dot = rng.uniform(-2.0, 2.0, 3)
        tau = rng.uniform(-0.05, 0.05, 3)
        W = w_eta(eta[0], eta[1])
        assert np.allclose(jacobian_J(eta[0], eta[1], P.Ixx, P.Iyy, P.Izz), W.T @ I @ W, atol=1e-15)
        eta_ddot = euler_lagrange_eta_ddot(eta, eta_dot, tau, P.Ixx, P.Iyy, P.Izz)
        assert np.allclose(body_torque_for(eta, eta_dot, eta_ddot, P.Ixx, P.Iyy, P.Izz), tau, atol=1e-12)
        # The same angular acceleration from Newton-Euler: nu_dot = I^-1 (tau - nu x I nu), then Eq. 12.
        nu = W @ eta_dot
        nu_dot = np.linalg.solve(I, tau - np.cross(nu, I @ nu))
        eta_ddot_ne = w_eta_inv_dot(eta[0], eta[1], eta_dot[0], eta_dot[1]) @ nu + w_eta_inv(eta[0], eta[1]) @ nu_dot
        assert np.allclose(eta_ddot, eta_ddot_ne, atol=1e-9)
        C = coriolis_C(eta[0], eta[1], *eta_dot, P.Ixx, P.Iyy, P.Izz)
        assert C.shape == (3, 3)


def test_thrust_and_torques_follow_the_rotor_numbering():
    w_h = P.hover_speed
    T, tau = thrust_torques(np.full(4, w_h), P)
    assert T == pytest.approx(P.m * P.g)
    assert np.allclose(tau, 0.0)
    _, tau = thrust_torques(np.array([w_h, w_h, w_h, w_h * 1.1]), P)
    assert tau[0] > 0 and tau[1] == 0  # rotor 4 (left, +y) up rolls positive
    _, tau = thrust_torques(np.array([w_h, w_h, w_h * 1.1, w_h]), P)
    assert tau[1] > 0  # rotor 3 (rear) up pitches positive
    _, tau = thrust_torques(np.array([w_h, w_h * 1.1, w_h, w_h * 1.1]), P)
    assert tau[2] > 0  # rotors 2 and 4 up: psi increases (ERRATA E1, T1)


def test_rotor_lag_and_rotor_acceleration_torque():
    params = P.replace(motor_tau=0.02)
    m = model(params=params, rotor_acceleration_torque=True)
    m.reset()
    w_h = P.hover_speed
    m.step(np.array([w_h, w_h * 1.2, w_h, w_h * 1.2]), 20)  # one time constant
    expected = w_h * 1.2 + (w_h - w_h * 1.2) * math.exp(-1.0)
    assert m.w[1] == pytest.approx(expected, rel=1e-12)
    assert m.nu[2] > 0
    with pytest.raises(ValueError, match="motor_tau"):
        model(rotor_acceleration_torque=True)


def test_ground_carries_the_vehicle_and_releases_it():
    m = model(ground=True)
    m.reset(w=np.zeros(4))
    m.step(np.zeros(4), 500)
    assert m.on_ground and m.xi[2] == 0.0 and m.t == pytest.approx(0.5)
    assert np.allclose(m.snapshot().xi_ddot, 0.0)  # the ground's normal force: no free fall reading
    m.step(np.full(4, P.hover_speed * 1.2), 1000)
    assert m.xi[2] > 1.0 and not m.on_ground


def test_wind_enters_the_drag_as_air_relative_velocity():
    m = model()
    m.env[dyn.E_WIND : dyn.E_WIND + 3] = (5.0, 0.0, 0.0)
    m.step(np.full(4, P.hover_speed), 60_000)
    assert m.xi_dot[0] == pytest.approx(5.0, rel=1e-6)  # carried along at the wind speed
    assert abs(m.xi_dot[2]) < 1e-9
