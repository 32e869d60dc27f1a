"""Tests of sitl.environment: SIM_* parameters, wind, Dryden turbulence, gusts, pushes, faults, plant errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadcore.model.dynamics import E_FORCE, E_MUL, E_TORQUE, E_WIND
from sitl.environment import (
    BLOCK,
    DRAWS_PER_STEP,
    FT,
    SIM_PARAMS,
    Environment,
    _DrydenComponent,
    dryden_scales,
    one_minus_cosine,
    wind_from_direction,
)
from quadcore.model.params import VehicleParams

BASE = VehicleParams()
R0 = np.eye(3)
REST = np.zeros(3)


def make_env(seed: int = 1, **params: float) -> Environment:
    env = Environment(BASE, np.random.default_rng(seed))
    for name, value in params.items():
        env.set_param(name, value)
    return env


def run(env: Environment, n: int, dt: float, xi=(0.0, 0.0, 10.0), xi_dot=REST, t0: float = 0.0) -> np.ndarray:
    xi, xi_dot = np.asarray(xi, float), np.asarray(xi_dot, float)
    return np.array([env.step(t0 + k * dt, dt, xi, xi_dot, R0) for k in range(n)])


def autocorr(x: np.ndarray, lag: int) -> float:
    x = x - x.mean()
    return float(np.dot(x[:-lag], x[lag:]) / np.dot(x, x))


# ---------------------------------------------------------------- parameter table


def test_param_table_is_well_formed():
    names = [d.name for d in SIM_PARAMS]
    assert len(names) == len(set(names))
    for d in SIM_PARAMS:
        assert d.name.startswith("SIM_") and len(d.name) <= 16, d.name  # MAVLink param_id limit
        assert d.min <= d.default <= d.max, d.name
        assert d.description
    for required in (
        "SIM_WIND_SPD", "SIM_WIND_DIR", "SIM_WIND_DIR_Z", "SIM_WIND_TURB", "SIM_ENGINE_FAIL", "SIM_ENGINE_MUL",
        "SIM_SHOVE_X", "SIM_SHOVE_Y", "SIM_SHOVE_Z", "SIM_SHOVE_TIME", "SIM_TWIST_X", "SIM_TWIST_Y",
        "SIM_TWIST_Z", "SIM_TWIST_TIME", "SIM_SPEEDUP",
    ):
        assert required in names
    assert {d.name for d in SIM_PARAMS if d.trigger} == {"SIM_SHOVE_TIME", "SIM_TWIST_TIME", "SIM_GUST_START"}


def test_set_param_validates_and_returns_applied_value():
    env = make_env()
    assert env.set_param("SIM_WIND_SPD", 7) == 7.0
    assert env.get_param("SIM_WIND_SPD") == 7.0
    assert env.param_values()["SIM_WIND_SPD"] == 7.0
    assert list(env.param_values()) == [d.name for d in SIM_PARAMS]
    with pytest.raises(ValueError, match=r"SIM_WIND_SPD = 51 is out of range \[0, 50\] m/s"):
        env.set_param("SIM_WIND_SPD", 51.0)
    with pytest.raises(ValueError, match=r"unknown simulator parameter .SIM_WIND_SPEED. \(did you mean SIM_WIND_SPD\?\)"):
        env.set_param("SIM_WIND_SPEED", 1.0)
    with pytest.raises(ValueError, match="SIM_WIND_DIR must be finite"):
        env.set_param("SIM_WIND_DIR", float("nan"))
    with pytest.raises(ValueError, match="SIM_ENGINE_FAIL must be a whole number"):
        env.set_param("SIM_ENGINE_FAIL", 1.5)
    with pytest.raises(ValueError, match="must be a number"):
        env.set_param("SIM_WIND_DIR", "north")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="unknown simulator parameter"):
        env.get_param("SIM_NOPE")
    assert env.get_param("SIM_WIND_SPD") == 7.0  # failed sets change nothing
    assert env.set_param("SIM_SPEEDUP", 0) == 0.0


# ---------------------------------------------------------------- steady wind


@pytest.mark.parametrize(
    "from_deg, dir_z, expected",
    [
        (0.0, 0.0, (-5.0, 0.0, 0.0)),  # from North: blows South
        (90.0, 0.0, (0.0, 5.0, 0.0)),  # from East: blows West = +y in the model frame
        (180.0, 0.0, (5.0, 0.0, 0.0)),
        (270.0, 0.0, (0.0, -5.0, 0.0)),
        (0.0, 90.0, (0.0, 0.0, 5.0)),  # ArduPilot: positive vertical angle blows upward
        (0.0, 30.0, (-5.0 * math.cos(math.radians(30)), 0.0, 2.5)),
    ],
)
def test_steady_wind_vector(from_deg, dir_z, expected):
    assert np.allclose(wind_from_direction(5.0, from_deg, dir_z), expected, atol=1e-12)
    env = make_env(SIM_WIND_SPD=5.0, SIM_WIND_DIR=from_deg, SIM_WIND_DIR_Z=dir_z)
    e = run(env, 3, 0.004)
    assert np.allclose(e[:, E_WIND : E_WIND + 3], expected, atol=1e-12)
    assert np.allclose(e[:, E_FORCE:E_MUL], 0.0) and np.allclose(e[:, E_MUL:], 1.0)


# ---------------------------------------------------------------- turbulence


def test_dryden_scales_follow_mil_f_8785c():
    h = 10.0
    h_ft = h / FT
    d = 0.177 + 0.000823 * h_ft
    L_u, L_w, ratio = dryden_scales(h)
    assert L_w == pytest.approx(h)
    assert L_u == pytest.approx(h_ft / d**1.2 * FT)
    assert L_u == pytest.approx(67.37, abs=0.05)  # 10 m = 32.8 ft: L_u = 32.8 / 0.204^1.2 = 221 ft
    assert ratio == pytest.approx(d**0.4) and 0.5 < ratio < 0.55
    assert dryden_scales(1000 * FT) == pytest.approx((1000 * FT, 1000 * FT, 1.0))
    assert dryden_scales(3000 * FT) == pytest.approx((1750 * FT, 1750 * FT, 1.0))
    assert dryden_scales(1500 * FT)[0] == pytest.approx(1375 * FT)
    assert dryden_scales(-4.0) == dryden_scales(0.5) == dryden_scales(10 * FT)  # clamped at 10 ft


@pytest.mark.parametrize("second_order, h", [(False, 0.5), (True, 0.5), (True, 1e-3), (True, 2.0)])
def test_dryden_discretisation_is_exact(second_order, h):
    """Unit variance at any step size, and the lag-one correlation of the continuous process."""
    rng = np.random.default_rng(3)
    c = _DrydenComponent(second_order, *rng.standard_normal(2))
    n = 40000
    noise = rng.standard_normal((n, 2))
    y = np.empty(n)
    for k in range(n):
        y[k] = c.output()
        c.advance(h, noise[k, 0], noise[k, 1])
    expected = (1.0 - h / 2.0) * math.exp(-h) if second_order else math.exp(-h)
    assert np.var(y) == pytest.approx(1.0, rel=0.1 if h < 0.01 else 0.04)
    if h >= 0.01:
        assert autocorr(y, 1) == pytest.approx(expected, abs=0.02)


@pytest.fixture(scope="module")
def turbulence_run():
    """20 min of turbulence at 5 m, flying North at 30 m/s through still air, 50 Hz."""
    env = make_env(seed=7, SIM_WIND_TURB=2.0)
    dt = 0.02
    e = run(env, 60000, dt, xi=(0.0, 0.0, 5.0), xi_dot=(30.0, 0.0, 0.0))
    return env, dt, e[:, E_WIND : E_WIND + 3]


def test_turbulence_intensity(turbulence_run):
    env, _, w = turbulence_run
    ratio = dryden_scales(5.0)[2]
    std = w.std(axis=0)
    assert std[0] == pytest.approx(2.0, rel=0.1)
    assert std[1] == pytest.approx(2.0, rel=0.1)
    assert std[2] == pytest.approx(2.0 * ratio, rel=0.1)  # vertical per MIL-F-8785C, ~0.5 sigma_u at 5 m
    assert np.allclose(w.mean(axis=0), 0.0, atol=0.3)


def _time_to_one_over_e(x: np.ndarray, dt: float) -> float:
    x = x - x.mean()
    var = np.dot(x, x)
    for lag in range(1, len(x) // 10):
        if np.dot(x[:-lag], x[lag:]) / var < math.exp(-1.0):
            return lag * dt
    raise AssertionError("no decorrelation")


def test_turbulence_time_scales(turbulence_run):
    env, dt, w = turbulence_run
    L_u, L_w, _ = dryden_scales(5.0)
    T_u, T_w, V = env.last_components.turbulence_scales
    assert V == pytest.approx(30.0) and T_u == pytest.approx(L_u / 30.0) and T_w == pytest.approx(L_w / 30.0)
    # With no mean wind u is North (first-order: 1/e at T); v, w second-order: 1/e at 0.627 T.
    assert _time_to_one_over_e(w[:, 0], dt) == pytest.approx(T_u, rel=0.3)
    assert _time_to_one_over_e(w[:, 1], dt) == pytest.approx(0.627 * T_u, rel=0.3)
    assert _time_to_one_over_e(w[:, 2], dt) == pytest.approx(0.627 * T_w, rel=0.3)
    # The scales really depend on height and airspeed: vertical decorrelates much faster at 5 m.
    assert T_w < T_u / 5


def test_turbulence_starts_stationary():
    """No warm-up: the first sample already has the full intensity (over many seeds)."""
    xi = np.array([0.0, 0.0, 10.0])
    first = np.array([make_env(seed=s, SIM_WIND_TURB=1.5).step(0.0, 0.004, xi, REST, R0)[:2] for s in range(600)])
    assert first.std(axis=0) == pytest.approx([1.5, 1.5], rel=0.1)


def test_turbulence_follows_mean_wind_axis():
    """u (first order, slowest) is along the mean wind: a wind from East puts it on the y axis."""
    env = make_env(seed=2, SIM_WIND_TURB=1.0, SIM_WIND_SPD=10.0, SIM_WIND_DIR=90.0)
    w = run(env, 20000, 0.02, xi=(0.0, 0.0, 5.0))[:, E_WIND : E_WIND + 3]
    assert w[:, 1].mean() == pytest.approx(10.0, abs=0.3)
    assert _time_to_one_over_e(w[:, 1], 0.02) > 1.3 * _time_to_one_over_e(w[:, 0], 0.02)


def test_seeds_reproduce_and_differ():
    params = dict(SIM_WIND_TURB=1.0, SIM_FORCE_RND=0.5, SIM_FORCE_TC=0.1, SIM_WIND_SPD=3.0)
    a = run(make_env(11, **params), 500, 0.004)
    b = run(make_env(11, **params), 500, 0.004)
    c = run(make_env(12, **params), 500, 0.004)
    assert np.array_equal(a, b)
    assert not np.allclose(a[:, :6], c[:, :6])


def test_fixed_draws_per_step_keep_turbulence_independent_of_other_disturbances():
    rng = np.random.default_rng(5)
    env = Environment(BASE, rng)
    # Drawn BLOCK steps at a time: after 10 steps the first block, after BLOCK + 1 the second.
    run(env, 10, 0.004)
    assert np.array_equal(rng.bit_generator.state["state"]["state"], _state_after(5, 5 + BLOCK * DRAWS_PER_STEP))
    run(env, BLOCK - 9, 0.004)
    assert np.array_equal(rng.bit_generator.state["state"]["state"], _state_after(5, 5 + 2 * BLOCK * DRAWS_PER_STEP))
    calm = run(make_env(21, SIM_WIND_TURB=1.0), 300, 0.004)
    pushed = run(make_env(21, SIM_WIND_TURB=1.0, SIM_FORCE_RND=2.0, SIM_FORCE_TC=0.05), 300, 0.004)
    assert np.array_equal(calm[:, E_WIND : E_WIND + 3], pushed[:, E_WIND : E_WIND + 3])
    assert np.abs(pushed[:, E_FORCE]).max() > 0.1


def _state_after(seed: int, n_normals: int):
    rng = np.random.default_rng(seed)
    rng.standard_normal(n_normals)
    return rng.bit_generator.state["state"]["state"]


# ---------------------------------------------------------------- gusts


def test_one_minus_cosine_shape():
    assert one_minus_cosine(0.0, 2.0, 4.0) == 0.0
    assert one_minus_cosine(1.0, 2.0, 4.0) == pytest.approx(4.0)
    assert one_minus_cosine(2.0, 2.0, 4.0) == 0.0
    assert one_minus_cosine(0.5, 2.0, 4.0) == pytest.approx(2.0)
    assert one_minus_cosine(-0.1, 2.0, 4.0) == one_minus_cosine(2.1, 2.0, 4.0) == 0.0


def test_gust_in_environment_peaks_mid_duration_and_resets_trigger():
    dt = 0.001
    env = make_env(SIM_GUST_SPD=4.0, SIM_GUST_DIR=270.0, SIM_GUST_DUR=2.0)
    run(env, 500, dt)  # 0.5 s of calm
    assert env.set_param("SIM_GUST_START", -1) == pytest.approx(0.5)  # "now" resolves to the sim time
    e = run(env, 2600, dt, t0=0.5)
    gust = e[:, E_WIND : E_WIND + 3]
    assert np.allclose(gust[:, [0, 2]], 0.0, atol=1e-12)
    speed = -gust[:, 1]  # from West: blows East = -y
    assert speed.max() == pytest.approx(4.0, abs=1e-5)
    assert np.argmax(speed) * dt == pytest.approx(1.0, abs=2 * dt)  # mid-duration
    assert speed[0] < 1e-5 and speed[1999] < 1e-5 and np.all(speed[2000:] == 0.0)
    assert env.get_param("SIM_GUST_START") == 0.0
    assert env.drain_param_changes() == [("SIM_GUST_START", 0.0)]
    assert env.drain_param_changes() == []


def test_gust_scheduled_latched_and_impulse_exact_at_coarse_steps():
    dt = 0.3  # coarse and not aligned with the gust
    env = make_env(SIM_GUST_SPD=3.0, SIM_GUST_DIR=0.0, SIM_GUST_DUR=1.0)
    assert env.set_param("SIM_GUST_START", 1.1) == 1.1
    before = run(env, 3, dt)
    assert np.all(before[:, E_WIND : E_WIND + 3] == 0.0)  # nothing over [0, 0.9)
    first = env.step(0.9, dt, np.zeros(3), REST, R0)  # [0.9, 1.2) holds the first 0.1 s of the gust
    env.set_param("SIM_GUST_SPD", 40.0)  # the running gust keeps what it started with
    env.set_param("SIM_GUST_DUR", 5.0)
    after = run(env, 5, dt, t0=1.2)
    wind_x = np.concatenate([[first[E_WIND]], after[:, E_WIND]])
    impulse = -wind_x.sum() * dt  # from North: blows South = -x
    assert impulse == pytest.approx(3.0 * 1.0 / 2.0, rel=1e-12)  # integral of the 1-cosine = A D / 2
    assert np.all(wind_x[4:] == 0.0)  # over after 2.1 s
    assert np.abs(wind_x).max() < 3.0
    with pytest.raises(ValueError, match="in the past"):
        env.set_param("SIM_GUST_START", 1.0)
    with pytest.raises(ValueError, match="-1 \\(now\\), 0 \\(none\\)"):
        env.set_param("SIM_GUST_START", -0.5)


def test_gust_cancelled_by_zero_and_now_at_time_zero_is_not_none():
    env = make_env(SIM_GUST_SPD=3.0, SIM_GUST_DUR=1.0)
    assert env.set_param("SIM_GUST_START", -1) == pytest.approx(1e-6)  # 0 would read as "none"
    assert env.get_param("SIM_GUST_START") > 0.0
    run(env, 100, 0.001)
    env.set_param("SIM_GUST_START", 0)
    assert np.all(run(env, 10, 0.001, t0=0.1)[:, E_WIND] == 0.0)


# ---------------------------------------------------------------- pushes and twists


def test_shove_is_ned_acceleration_times_plant_mass_with_exact_impulse():
    env = make_env(SIM_PAYLOAD_KG=0.2, SIM_SHOVE_X=1.0, SIM_SHOVE_Y=3.0, SIM_SHOVE_Z=-2.0)
    run(env, 3, 0.004)
    env.set_param("SIM_SHOVE_TIME", 10)  # 10 ms from t = 0.012, not a multiple of 4 ms
    e = run(env, 6, 0.004, t0=0.012)
    m = BASE.m + 0.2
    impulse = e[:, E_FORCE : E_FORCE + 3].sum(axis=0) * 0.004
    assert impulse == pytest.approx(m * 0.010 * np.array([1.0, -3.0, 2.0]), rel=1e-9)  # NED -> (x, -y, -z)
    assert np.allclose(e[0, E_FORCE : E_FORCE + 3], m * np.array([1.0, -3.0, 2.0]))
    assert np.all(e[3:, E_FORCE : E_FORCE + 3] == 0.0)
    assert env.get_param("SIM_SHOVE_TIME") == 0.0
    assert env.drain_param_changes() == [("SIM_SHOVE_TIME", 0.0)]


def test_twist_is_frd_angular_acceleration_times_inertia():
    env = make_env(SIM_TWIST_X=2.0, SIM_TWIST_Y=-1.0, SIM_TWIST_Z=10.0, SIM_INERTIA_SCL=2.0)
    env.set_param("SIM_TWIST_TIME", 8)
    e = run(env, 4, 0.004)
    inertia = 2.0 * np.array([BASE.Ixx, BASE.Iyy, BASE.Izz])
    assert np.allclose(e[0, E_TORQUE : E_TORQUE + 3], inertia * np.array([2.0, 1.0, -10.0]))  # FRD -> (x, -y, -z)
    assert np.all(e[2:, E_TORQUE : E_TORQUE + 3] == 0.0)
    assert env.drain_param_changes() == [("SIM_TWIST_TIME", 0.0)]


def test_random_force_is_piecewise_constant_horizontal_with_sigma():
    env = make_env(seed=4, SIM_FORCE_RND=0.8, SIM_FORCE_TC=0.1)
    e = run(env, 25000, 0.004)  # 100 s, 1000 samples
    f = e[:, E_FORCE : E_FORCE + 3]
    assert np.all(f[:, 2] == 0.0)
    changes = np.flatnonzero(np.any(np.diff(f[:, :2], axis=0) != 0.0, axis=1)) + 1
    assert np.all(np.diff(changes) == 25)  # resampled every 0.1 s exactly
    samples = f[::25, :2]
    assert samples.std(axis=0) == pytest.approx([0.8, 0.8], rel=0.1)


# ---------------------------------------------------------------- rotors and plant


def test_engine_fail_mask_and_multiplier():
    env = make_env(SIM_ENGINE_FAIL=0b0101, SIM_ENGINE_MUL=0.3)
    assert np.array_equal(run(env, 1, 0.004)[0, E_MUL:], [0.3, 1.0, 0.3, 1.0])
    env.set_param("SIM_ENGINE_FAIL", 8)
    env.set_param("SIM_ENGINE_MUL", 0.0)
    assert np.array_equal(run(env, 1, 0.004, t0=0.004)[0, E_MUL:], [1.0, 1.0, 1.0, 0.0])


def test_plant_params_and_version():
    env = make_env()
    assert env.plant_params() == BASE and env.plant_params_version == 0
    env.set_param("SIM_WIND_SPD", 3.0)
    assert env.plant_params_version == 0
    env.set_param("SIM_PAYLOAD_KG", 0.1)
    env.set_param("SIM_THRUST_SCALE", 0.9)
    env.set_param("SIM_DRAG_SCALE", 2.0)
    env.set_param("SIM_YAWDRAG_SCL", 1.5)
    p = env.plant_params()
    assert env.plant_params_version == 4
    assert p.m == pytest.approx(BASE.m + 0.1) and p.k == pytest.approx(0.9 * BASE.k)
    assert (p.Ax, p.Ay, p.Az) == pytest.approx((0.5, 0.5, 0.5)) and p.b == pytest.approx(1.5 * BASE.b)
    assert (p.Ixx, p.Izz) == (BASE.Ixx, BASE.Izz)  # point-mass payload
    env.set_param("SIM_DRAG_SCALE", 2.0)  # same value: no change
    assert env.plant_params_version == 4
    env.set_param("SIM_PAYLOAD_KG", 0.0)
    env.set_param("SIM_THRUST_SCALE", 1.0)
    env.set_param("SIM_DRAG_SCALE", 1.0)
    env.set_param("SIM_YAWDRAG_SCL", 1.0)
    assert env.plant_params() == BASE and env.plant_params_version == 8


def test_step_rejects_bad_time():
    env = make_env()
    with pytest.raises(ValueError, match="dt > 0"):
        env.step(0.0, 0.0, np.zeros(3), REST, R0)
    with pytest.raises(ValueError, match="finite"):
        env.step(float("nan"), 0.004, np.zeros(3), REST, R0)


def test_triggers_are_idempotent_and_failed_sets_change_nothing():
    env = make_env(SIM_GUST_SPD=2.0, SIM_GUST_DUR=1.0, SIM_SHOVE_X=1.0)
    run(env, 250, 0.004)  # to t = 1.0
    assert env.set_param("SIM_GUST_START", -1) == pytest.approx(1.0)
    assert env.set_param("SIM_SHOVE_TIME", 100) == 100.0
    first = run(env, 10, 0.004, t0=1.0)
    # A ground station re-sends the same values mid-event (t = 1.04 s): nothing restarts.
    assert env.set_param("SIM_GUST_START", env.get_param("SIM_GUST_START")) == pytest.approx(1.0)
    assert env.set_param("SIM_SHOVE_TIME", 100) == 100.0
    # A stale start time in the past is refused and leaves the running gust alone.
    with pytest.raises(ValueError, match="in the past"):
        env.set_param("SIM_GUST_START", 0.5)
    rest = run(env, 290, 0.004, t0=1.04)
    both = np.concatenate([first, rest])
    assert -both[:, E_WIND].sum() * 0.004 == pytest.approx(2.0 * 1.0 / 2.0, rel=1e-9)  # one whole gust
    assert both[:, E_FORCE].sum() * 0.004 == pytest.approx(BASE.m * 1.0 * 0.1, rel=1e-9)  # one 100 ms push
    assert env.get_param("SIM_GUST_START") == 0.0 and env.get_param("SIM_SHOVE_TIME") == 0.0
    assert sorted(env.drain_param_changes()) == [("SIM_GUST_START", 0.0), ("SIM_SHOVE_TIME", 0.0)]
