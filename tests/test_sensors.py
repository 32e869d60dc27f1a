"""The simulated sensors (sitl.sensors) and the geomagnetic model (quadcore.geomag), in process."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadcore.frames import DEFAULT_HOME, GeoOrigin
from quadcore.geomag import declination_deg, earth_field_ned, field_ned_nt, inclination_deg
from quadcore.sim_params import SIM_PARAM_BY_NAME
from quadcore.wire.sim_layout import (
    FIELD_ACC,
    FIELD_ALL,
    FIELD_BARO,
    FIELD_GYRO,
    FIELD_MAG,
    GPS_ALT,
    GPS_COG,
    GPS_EPH,
    GPS_EPV,
    GPS_FIX,
    GPS_LAT,
    GPS_LON,
    GPS_SATS,
    GPS_SPEED,
    GPS_VEL_NED,
    SENSOR_ACC,
    SENSOR_FIELDS,
    SENSOR_GYRO,
    SENSOR_MAG,
    SENSOR_PALT,
    SENSOR_PRESS,
    SENSOR_TEMP,
    TRUTH_POS,
    TRUTH_Q,
    TRUTH_RATE,
    TRUTH_SF,
    TRUTH_SIZE,
    TRUTH_VEL,
)
from sitl.sensors import SensorParams, SensorSuite
from sitl.sensors.barometer import isa_altitude_m, isa_pressure_pa, isa_temperature_k
from sitl.sensors.faults import FAILURE_TYPE_INTERMITTENT, WRONG_GYRO
from sitl.sensors.gps import geodetic_from_ned, gps_walk_step
from sitl.sensors.magnetometer import body_from_ned

PERIOD_US = 4000
G = 9.80665

# Sensor names, so that a test can ask for one noise only.
ALL_NOISE_OFF = {
    name: 0.0
    for name in SIM_PARAM_BY_NAME
    if name.startswith(("SIM_ACC1_", "SIM_GYR1_", "SIM_MAG_", "SIM_BARO_"))
    or name in ("SIM_GPS1_HNSE", "SIM_GPS1_NOISE", "SIM_GPS1_HWN", "SIM_GPS1_VWN")
    or name.startswith("SIM_GPS1_VERR_")
}


def params(**values: float) -> SensorParams:
    """Exact sensors except the SIM_* values given."""
    return SensorParams.from_sim_params({**ALL_NOISE_OFF, **values})


def suite(p: SensorParams | None = None, seed: int = 1, home: GeoOrigin = DEFAULT_HOME) -> SensorSuite:
    return SensorSuite(p if p is not None else SensorParams.defaults(), np.random.SeedSequence(seed), home, PERIOD_US)


def truth_at_rest(yaw: float = 0.0, pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0)) -> np.ndarray:
    t = np.zeros(TRUTH_SIZE)
    t[TRUTH_Q:TRUTH_Q + 4] = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
    t[TRUTH_SF + 2] = -G
    t[TRUTH_POS:TRUTH_POS + 3] = pos
    t[TRUTH_VEL:TRUTH_VEL + 3] = vel
    return t


def run(s: SensorSuite, n: int, truth: np.ndarray | None = None, t0: int = 0):
    """n periods at a constant truth: (sensor samples (n, 13), list of (t_us, fix or None))."""
    truth = truth_at_rest() if truth is None else truth
    sens = np.empty((n, 13))
    fixes = []
    for k in range(n):
        t = t0 + k * PERIOD_US
        sens[k], fix = s.sample(t, truth)
        fixes.append((t, fix))
    return sens, fixes


def gps_ned(home: GeoOrigin, fix: np.ndarray) -> np.ndarray:
    return home.to_ned(fix[GPS_LAT], fix[GPS_LON], fix[GPS_ALT])


# ---------------------------------------------------------------- geomagnetic model


@pytest.mark.parametrize(
    "h_km, lat, lon, x, y, z, dec",
    [  # NOAA's published WMM2025 test values (WMM2025_TEST_VALUES.txt), date 2025.0
        (0.0, 80.0, 0.0, 6521.6, 145.9, 54791.5, 1.28),
        (0.0, 0.0, 120.0, 39677.8, -109.6, -10580.2, -0.16),
        (0.0, -80.0, -120.0, 6117.5, 15751.9, -52022.5, 68.78),
        (100.0, 80.0, 0.0, 6216.0, 92.4, 52598.8, 0.85),
        (100.0, -80.0, -120.0, 5907.6, 14780.3, -49540.7, 68.21),
    ],
)
def test_wmm_matches_noaa_test_values(h_km, lat, lon, x, y, z, dec):
    f = field_ned_nt(lat, lon, h_km * 1000.0, year=2025.0)
    np.testing.assert_allclose(f, [x, y, z], atol=0.06)  # the table prints 0.1 nT
    assert math.degrees(math.atan2(f[1], f[0])) == pytest.approx(dec, abs=0.006)


def test_field_at_cmac_in_gauss_and_cached():
    home = DEFAULT_HOME
    b = earth_field_ned(home.lat, home.lon, home.alt)
    # NOAA's wmm-calculator 1.4.4 at 2026-01-01, same place: X 23009.35, Y 5173.50, Z -53084.20 nT, D 12.6718 deg.
    np.testing.assert_allclose(b, [0.2300935, 0.0517350, -0.5308420], atol=2e-7)
    assert np.linalg.norm(b) == pytest.approx(0.5808724, abs=1e-6)
    assert declination_deg(home.lat, home.lon, home.alt) == pytest.approx(12.6718, abs=1e-4)
    # Inclination atan2(Z, H) of those NOAA values.
    assert inclination_deg(home.lat, home.lon, home.alt) == pytest.approx(-66.0458, abs=1e-3)
    b[0] = 99.0  # a copy: the cache is not touched
    assert earth_field_ned(home.lat, home.lon, home.alt)[0] == pytest.approx(0.2300935, abs=2e-7)
    with pytest.raises(ValueError, match="latitude"):
        earth_field_ned(91.0, 0.0, 0.0)


# ---------------------------------------------------------------- exact sensors


def test_noise_zero_gives_exact_sensors():
    home = DEFAULT_HOME
    s = suite(SensorParams.exact(), home=home)
    rng = np.random.default_rng(5)
    for k in range(300):
        t = np.zeros(TRUTH_SIZE)
        q = rng.normal(size=4)
        t[TRUTH_Q:TRUTH_Q + 4] = q / np.linalg.norm(q)
        t[TRUTH_RATE:TRUTH_RATE + 3] = rng.normal(0, 1, 3)
        t[TRUTH_SF:TRUTH_SF + 3] = rng.normal(0, 10, 3)
        t[TRUTH_POS:TRUTH_POS + 3] = rng.normal(0, 50, 3)
        t[TRUTH_VEL:TRUTH_VEL + 3] = rng.normal(0, 5, 3)
        sens, fix = s.sample(k * PERIOD_US, t)
        assert np.array_equal(sens[SENSOR_ACC:SENSOR_ACC + 3], t[TRUTH_SF:TRUTH_SF + 3])
        assert np.array_equal(sens[SENSOR_GYRO:SENSOR_GYRO + 3], t[TRUTH_RATE:TRUTH_RATE + 3])
        w, x, y, z = t[TRUTH_Q:TRUTH_Q + 4]
        R = np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ])
        np.testing.assert_allclose(sens[SENSOR_MAG:SENSOR_MAG + 3], R.T @ s.field_ned, atol=1e-15)
        alt = home.alt - t[TRUTH_POS + 2]
        assert sens[SENSOR_PALT] == alt
        assert sens[SENSOR_PRESS] == isa_pressure_pa(alt) / 100.0
        assert sens[SENSOR_TEMP] == pytest.approx(isa_temperature_k(alt) - 273.15, abs=1e-12)
        assert int(sens[SENSOR_FIELDS]) == FIELD_ALL
        if fix is not None and k >= 30:  # 120 ms latency: the fix reports the truth of 30 periods ago
            assert fix[GPS_FIX] == 3 and fix[GPS_EPH] == 0.0 and fix[GPS_EPV] == 0.0
    # The latest fix equals the geodetic position of the truth 30 periods earlier, exactly.
    s2 = suite(SensorParams.exact(), home=home)
    truth = truth_at_rest(pos=(12.5, -7.25, -30.0), vel=(1.0, -2.0, 0.5))
    _, fixes = run(s2, 51, truth)
    fix = fixes[50][1]
    lat, lon, alt = home.to_geodetic(truth[TRUTH_POS:TRUTH_POS + 3])
    assert fix[GPS_LAT] == pytest.approx(lat, abs=1e-12) and fix[GPS_LON] == pytest.approx(lon, abs=1e-12)
    assert fix[GPS_ALT] == pytest.approx(alt, abs=1e-8)
    assert np.array_equal(fix[GPS_VEL_NED:GPS_VEL_NED + 3], truth[TRUTH_VEL:TRUTH_VEL + 3])
    assert fix[GPS_SPEED] == pytest.approx(math.sqrt(5.0)) and fix[GPS_COG] == pytest.approx(360 - 63.43495, abs=1e-4)


def test_geodetic_conversion_matches_frames():
    rng = np.random.default_rng(2)
    for home in (DEFAULT_HOME, GeoOrigin(47.397742, 8.545594, 488.0), GeoOrigin(78.2, 15.6, 10.0)):
        for _ in range(50):
            ned = rng.normal(0, 5000, 3)
            a = home.to_geodetic(ned)
            b = geodetic_from_ned(home.lat, home.lon, home.alt, *ned)
            assert abs(a[0] - b[0]) < 1e-11 and abs(a[1] - b[1]) < 1e-11 and abs(a[2] - b[2]) < 1e-6


def test_magnetometer_turns_with_the_vehicle():
    s = suite(SensorParams.exact())
    b = s.field_ned
    sens, _ = s.sample(0, truth_at_rest(yaw=math.pi / 2))  # nose East: North is on the left
    np.testing.assert_allclose(sens[SENSOR_MAG:SENSOR_MAG + 3], [b[1], -b[0], b[2]], atol=1e-15)
    np.testing.assert_allclose(body_from_ned(np.array([1.0, 0, 0, 0]), b), b)


def test_isa_standard_values():
    assert isa_pressure_pa(0.0) == pytest.approx(101325.0, abs=1e-9)
    assert isa_pressure_pa(1000.0) / 100.0 == pytest.approx(898.76, abs=0.005)  # ICAO standard atmosphere table
    assert isa_pressure_pa(5000.0) / 100.0 == pytest.approx(540.48, abs=0.01)
    assert isa_temperature_k(1000.0) - 273.15 == pytest.approx(8.501, abs=1e-3)  # 281.651 K (US Std Atm 1976)
    assert isa_altitude_m(89876.3) == pytest.approx(1000.0, abs=0.01)
    # Through the suite: home at sea level, 1000 m up.
    s = suite(SensorParams.exact(), home=GeoOrigin(0.0, 0.0, 0.0))
    sens, _ = s.sample(0, truth_at_rest())
    assert sens[SENSOR_PRESS] == pytest.approx(1013.25, abs=1e-9) and sens[SENSOR_TEMP] == pytest.approx(15.0)
    sens, _ = s.sample(PERIOD_US, truth_at_rest(pos=(0.0, 0.0, -1000.0)))
    assert sens[SENSOR_PRESS] == pytest.approx(898.76, abs=0.005) and sens[SENSOR_PALT] == 1000.0


# ---------------------------------------------------------------- noise statistics


def test_white_noise_matches_parameters():
    p = params(SIM_ACC1_RND=0.2, SIM_GYR1_RND=1.5, SIM_MAG_RND=8.0, SIM_BARO_RND=0.3)
    s = suite(p)
    truth = truth_at_rest()
    sens, _ = run(s, 20000, truth)
    rel = 0.03  # 3 sigma of a std estimate from 20000 samples is 1.5 %
    assert np.std(sens[:, SENSOR_ACC:SENSOR_ACC + 3], axis=0) == pytest.approx([0.2] * 3, rel=rel)
    assert np.std(sens[:, SENSOR_GYRO:SENSOR_GYRO + 3], axis=0) == pytest.approx([math.radians(1.5)] * 3, rel=rel)
    assert np.std(sens[:, SENSOR_MAG:SENSOR_MAG + 3], axis=0) == pytest.approx([0.008] * 3, rel=rel)
    assert np.std(sens[:, SENSOR_PALT]) == pytest.approx(0.3, rel=rel)
    np.testing.assert_allclose(np.mean(sens[:, SENSOR_ACC:SENSOR_ACC + 3], axis=0), [0, 0, -G], atol=0.01)
    np.testing.assert_allclose(np.mean(sens[:, SENSOR_MAG:SENSOR_MAG + 3], axis=0), s.field_ned, atol=3e-4)
    # The pressure is the ISA pressure of the noisy height.
    np.testing.assert_allclose(sens[:, SENSOR_PRESS] * 100.0, [isa_pressure_pa(h) for h in sens[:, SENSOR_PALT]])
    # Independent samples: no correlation from one period to the next.
    a = sens[:, SENSOR_ACC] - sens[:, SENSOR_ACC].mean()
    assert abs(np.dot(a[:-1], a[1:]) / np.dot(a, a)) < 0.03


def test_turn_on_bias_is_constant_and_spread_as_set():
    biases = []
    for seed in range(300):
        s = suite(params(SIM_ACC1_BON=0.05, SIM_GYR1_BON=0.01), seed=seed)
        sens, _ = run(s, 3)
        assert np.all(sens[0] == sens[2])  # constant: no noise, no walk
        biases.append(np.r_[sens[0, 0:3] - [0, 0, -G], sens[0, 3:6]])
    b = np.array(biases)
    assert np.std(b[:, 0:3]) == pytest.approx(0.05, rel=0.08)  # 900 draws: 3 sigma is 7 %
    assert np.std(b[:, 3:6]) == pytest.approx(0.01, rel=0.08)
    s = suite(params(SIM_ACC1_BIAS_X=0.3, SIM_GYR1_BIAS_Z=-0.02))
    sens, _ = s.sample(0, truth_at_rest())
    assert sens[SENSOR_ACC] == 0.3 and sens[SENSOR_GYRO + 2] == -0.02


def test_bias_random_walk_grows_as_sqrt_t():
    rw_a, rw_g = 0.01, 2e-4
    s = suite(params(SIM_ACC1_RW=rw_a, SIM_GYR1_RW=rw_g, SIM_BARO_RW=0.02))
    n = 250 * 200  # 200 s
    sens, _ = run(s, n)
    walks = {
        "acc": ((sens[:, 0:3] - [0, 0, -G]), rw_a),
        "gyro": (sens[:, 3:6], rw_g),
        "baro": ((sens[:, SENSOR_PALT:SENSOR_PALT + 1] - DEFAULT_HOME.alt), 0.02),
    }
    for name, (x, rw) in walks.items():
        for seconds in (1, 4, 16):
            lag = 250 * seconds
            inc = x[lag::lag] - x[:-lag:lag]  # independent increments over `seconds`
            expected = rw * math.sqrt(seconds)
            tol = 4.0 / math.sqrt(2 * inc.size)  # about 4 sigma of a std estimate
            assert np.sqrt(np.mean(inc ** 2)) == pytest.approx(expected, rel=tol), (name, seconds)


def test_baro_steady_drift():
    s = suite(params(SIM_BARO_DRIFT=0.5))
    sens, _ = run(s, 2501)
    assert sens[2500, SENSOR_PALT] - sens[0, SENSOR_PALT] == pytest.approx(5.0, abs=1e-9)  # 10 s at 0.5 m/s


def test_gps_noise_statistics_and_eph():
    home = DEFAULT_HOME
    p = params(SIM_GPS1_HZ=50, SIM_GPS1_HNSE=0.5, SIM_GPS1_NOISE=1.0, SIM_GPS1_TC=0.1, SIM_GPS1_HWN=0.3,
               SIM_GPS1_VWN=0.4, SIM_GPS1_VERR_X=0.1, SIM_GPS1_VERR_Y=0.2, SIM_GPS1_VERR_Z=0.3)
    s = suite(p, home=home)
    _, fixes = run(s, 250 * 120)
    f = np.array([fx for _, fx in fixes if fx is not None])
    assert len(f) == 50 * 120
    ned = np.array([gps_ned(home, fx) for fx in f])
    h, v = math.hypot(0.5, 0.3), math.hypot(1.0, 0.4)
    assert np.std(ned, axis=0) == pytest.approx([h, h, v], rel=0.05)  # walk decorrelates in 0.1 s: 6000 fixes
    assert np.all(f[:, GPS_EPH] == pytest.approx(h)) and np.all(f[:, GPS_EPV] == pytest.approx(v))
    assert np.std(f[:, GPS_VEL_NED:GPS_VEL_NED + 3], axis=0) == pytest.approx([0.1, 0.2, 0.3], rel=0.05)
    assert np.all(f[:, GPS_FIX] == 3) and np.all(f[:, GPS_SATS] == 10)


def test_gps_walk_is_an_exact_gauss_markov_process():
    # The pure step on an ensemble: unit variance kept, correlation exp(-t / tau) at any lag.
    rng = np.random.default_rng(4)
    tau, dt = 5.0, 0.004
    phi = math.exp(-dt / tau)
    z0 = rng.standard_normal(20000)
    z = z0.copy()
    for k in range(1, 1251):  # 5 s
        z = gps_walk_step(z, rng.standard_normal(z.size), phi)
        if k in (250, 1250):
            assert np.var(z) == pytest.approx(1.0, abs=0.04)
            assert np.mean(z0 * z) == pytest.approx(math.exp(-k * dt / tau), abs=0.03)
    # Through the suite: a slow walk of the set sigma between fixes.
    home = DEFAULT_HOME
    s = suite(params(SIM_GPS1_HZ=10, SIM_GPS1_HNSE=1.0, SIM_GPS1_TC=5.0), home=home)
    _, fixes = run(s, 250 * 300)
    north = np.array([gps_ned(home, fx)[0] for _, fx in fixes if fx is not None])
    x = north - north.mean()
    r1 = float(np.dot(x[:-1], x[1:]) / np.dot(x, x))
    assert r1 == pytest.approx(math.exp(-0.1 / 5.0), abs=0.01)
    assert np.std(np.diff(north)) == pytest.approx(math.sqrt(1 - math.exp(-0.2 / 5.0)), rel=0.1)


# ---------------------------------------------------------------- GPS timing, glitch, enable


def test_gps_rate_and_latency():
    s = suite(params(SIM_GPS1_HZ=5))
    _, fixes = run(s, 2500)
    times = [t for t, fx in fixes if fx is not None]
    assert len(times) == 50 and np.all(np.diff(times) == 200_000) and times[0] == 0
    # A step of the true position shows up SIM_GPS1_LAG_MS later.
    home = DEFAULT_HOME
    s = suite(params(SIM_GPS1_HZ=50, SIM_GPS1_LAG_MS=100), home=home)
    step_us = 1_000_000
    first_seen = None
    for k in range(400):
        t = k * PERIOD_US
        truth = truth_at_rest(pos=(10.0, 0.0, 0.0) if t >= step_us else (0.0, 0.0, 0.0))
        _, fix = s.sample(t, truth)
        if fix is not None and first_seen is None and gps_ned(home, fix)[0] > 5.0:
            first_seen = t
    assert first_seen == step_us + 100_000
    # Rounded to whole periods: 118 ms is 30 periods (120 ms) at 250 Hz.
    assert SensorParams.from_sim_params({"SIM_GPS1_LAG_MS": 118}).gps.lag_periods(PERIOD_US) == 30


def test_gps_glitch_offsets_position_not_velocity():
    home = DEFAULT_HOME
    s = suite(params(), home=home)
    clean = run(s, 1, truth_at_rest(vel=(1.0, 2.0, 0.0)))[1][0][1]
    s = suite(params(SIM_GPS1_GLTCH_X=0.0005), home=home)
    fix = run(s, 1, truth_at_rest(vel=(1.0, 2.0, 0.0)))[1][0][1]
    assert fix[GPS_LAT] - clean[GPS_LAT] == pytest.approx(0.0005, abs=1e-12)
    d = gps_ned(home, fix) - gps_ned(home, clean)
    a, e2, lat = 6378137.0, 0.00669437999014, math.radians(home.lat)
    meridian = a * (1 - e2) / (1 - e2 * math.sin(lat) ** 2) ** 1.5
    assert d[0] == pytest.approx(math.radians(0.0005) * meridian, abs=0.01)  # 55.46 m at CMAC
    assert 55.0 < d[0] < 56.2 and abs(d[1]) < 0.01
    assert np.array_equal(fix[GPS_VEL_NED:GPS_VEL_NED + 3], clean[GPS_VEL_NED:GPS_VEL_NED + 3])
    s = suite(params(SIM_GPS1_GLTCH_Y=0.0005, SIM_GPS1_GLTCH_Z=3.0), home=home)
    fix = run(s, 1)[1][0][1]
    d = gps_ned(home, fix)
    assert d[1] == pytest.approx(45.4, abs=0.2) and d[2] == pytest.approx(-3.0, abs=0.01)


def test_gps_disabled_or_few_satellites_gives_no_fix():
    for values, sats in (({"SIM_GPS1_ENABLE": 0}, 0), ({"SIM_GPS1_NUMSATS": 3}, 3)):
        s = suite(SensorParams.from_sim_params(values))
        _, fixes = run(s, 500)
        f = [fx for _, fx in fixes if fx is not None]
        assert len(f) == 10  # messages go on at 5 Hz
        for fx in f:
            assert fx[GPS_FIX] == 1 and fx[GPS_SATS] == sats
            assert fx[GPS_LAT] == 0.0 and fx[GPS_LON] == 0.0 and fx[GPS_ALT] == 0.0
            assert fx[GPS_EPH] == fx[GPS_EPV] == 655.35
    # Re-enabled at run time: fixes again, on the same walk.
    s = suite(SensorParams.from_sim_params({"SIM_GPS1_ENABLE": 0}))
    run(s, 100)
    s.set_params(SensorParams.defaults())
    _, fixes = run(s, 100, t0=100 * PERIOD_US)
    assert all(fx[GPS_FIX] == 3 for _, fx in fixes if fx is not None)


# ---------------------------------------------------------------- faults


def moving_truth(k: int) -> np.ndarray:
    t = truth_at_rest(yaw=0.01 * k, pos=(0.02 * k, 0.0, -0.01 * k), vel=(5.0, 0.0, -2.5))
    t[TRUTH_RATE:TRUTH_RATE + 3] = (0.001 * k, 0.0, 0.0)
    t[TRUTH_SF] = 0.001 * k
    return t


def run_moving(s: SensorSuite, n: int, k0: int = 0):
    out = []
    for k in range(k0, k0 + n):
        sens, fix = s.sample(k * PERIOD_US, moving_truth(k))
        out.append((sens, fix))
    return out


def test_fault_off_clears_fields_and_gps_messages():
    s = suite(SensorParams.exact())
    before = run_moving(s, 10)
    s.inject(0, 1)  # gyro OFF
    s.inject(3, 1, 1)  # baro OFF, instance 1
    s.inject(4, 1)  # gps OFF
    during = run_moving(s, 100, 10)
    for sens, fix in during:
        assert int(sens[SENSOR_FIELDS]) == FIELD_ALL & ~FIELD_GYRO & ~FIELD_BARO
        assert np.array_equal(sens[SENSOR_GYRO:SENSOR_GYRO + 3], before[-1][0][SENSOR_GYRO:SENSOR_GYRO + 3])
        assert fix is None
    assert during[-1][0][SENSOR_ACC] == moving_truth(109)[TRUTH_SF]  # the others go on
    assert s.failures() == {0: 1, 3: 1, 4: 1}
    for unit in (0, 3, 4):
        s.inject(unit, 0)  # OK clears
    after = run_moving(s, 60, 110)
    assert int(after[0][0][SENSOR_FIELDS]) == FIELD_ALL and after[0][0][SENSOR_GYRO] == moving_truth(110)[TRUTH_RATE]
    assert sum(fix is not None for _, fix in after) == 1 and s.failures() == {}


def test_fault_stuck_repeats_the_last_value():
    s = suite(SensorParams.exact())
    before = run_moving(s, 50)
    last_fix = [fx for _, fx in before if fx is not None][-1]
    s.inject(1, 2)  # accel STUCK
    s.inject(4, 2)  # gps STUCK
    during = run_moving(s, 200, 50)
    for sens, fix in during:
        assert np.array_equal(sens[SENSOR_ACC:SENSOR_ACC + 3], before[-1][0][SENSOR_ACC:SENSOR_ACC + 3])
        assert int(sens[SENSOR_FIELDS]) == FIELD_ALL
        if fix is not None:
            assert np.array_equal(fix, last_fix)
    assert sum(fix is not None for _, fix in during) == 4  # still at 5 Hz


def test_fault_garbage_is_random_within_range():
    s = suite(SensorParams.exact())
    s.inject(2, 3)  # mag GARBAGE
    s.inject(3, 3)  # baro GARBAGE
    during = run_moving(s, 500)
    mag = np.array([sens[SENSOR_MAG:SENSOR_MAG + 3] for sens, _ in during])
    press = np.array([sens[SENSOR_PRESS] for sens, _ in during])
    assert np.all(np.abs(mag) <= 4.0) and np.std(mag) > 1.5  # uniform on +-4 gauss: std 2.31
    assert np.all((press >= 300) & (press <= 1100)) and np.std(press) > 150
    assert int(during[0][0][SENSOR_FIELDS]) == FIELD_ALL  # garbage still arrives as data
    # GPS garbage: a total loss of 1-6 s, then a degraded fix.
    home = DEFAULT_HOME
    s = suite(SensorParams.exact(), home=home)
    s.inject(4, 3)
    fixes = [(k, fx) for k, (_, fx) in enumerate(run_moving(s, 250 * 10)) if fx is not None]
    lost = [k for k, fx in fixes if fx[GPS_FIX] < 3]
    found = [(k, fx) for k, fx in fixes if fx[GPS_FIX] == 3]
    assert lost and found and max(lost) < found[0][0]
    assert 1.0 <= (found[0][0] - lost[0]) * PERIOD_US * 1e-6 <= 6.2
    for k, fx in found:
        assert 20.0 <= fx[GPS_EPH] <= 40.0 and 30.0 <= fx[GPS_EPV] <= 54.0 and 1 <= fx[GPS_SATS] <= 6
        assert np.linalg.norm(gps_ned(home, fx)[:2] - moving_truth(k - 30)[TRUTH_POS:TRUTH_POS + 2]) <= 40 * 1.5


def test_fault_wrong_is_plausibly_wrong():
    s = suite(SensorParams.exact())
    good = run_moving(s, 1)[0][0]
    s.inject(0, 4)  # gyro WRONG
    s.inject(2, 4)  # mag WRONG
    s.inject(3, 4)  # baro WRONG
    sens = s.sample(PERIOD_US, moving_truth(0))[0]
    np.testing.assert_allclose(sens[SENSOR_GYRO:SENSOR_GYRO + 3], good[SENSOR_GYRO:SENSOR_GYRO + 3] + WRONG_GYRO)
    m0, m1 = good[SENSOR_MAG:SENSOR_MAG + 3], sens[SENSOR_MAG:SENSOR_MAG + 3]
    assert np.linalg.norm(m1) == pytest.approx(np.linalg.norm(m0)) and m1[2] == pytest.approx(m0[2])
    turn = math.degrees(math.atan2(m1[1], m1[0]) - math.atan2(m0[1], m0[0]))
    assert turn == pytest.approx(45.0)
    assert sens[SENSOR_PALT] == pytest.approx(good[SENSOR_PALT] + 10.0)
    assert sens[SENSOR_PRESS] == pytest.approx(isa_pressure_pa(sens[SENSOR_PALT]) / 100.0)
    # GPS WRONG: PX4's smooth drift toward East, 2 m/s after the 5 s onset, velocity coherent.
    home = DEFAULT_HOME
    s = suite(SensorParams.exact(), home=home)
    truth = truth_at_rest()
    run(s, 10, truth)
    s.inject(4, 4)
    _, fixes = run(s, 2501, truth, t0=10 * PERIOD_US)
    t, fix = [(t, fx) for t, fx in fixes if fx is not None][-1]
    assert t == 10_000_000 and fix[GPS_FIX] == 3 and fix[GPS_EPH] == 0.0  # looks healthy
    since, tau = (t - 10 * PERIOD_US) * 1e-6, 5.0
    e = math.exp(-since / tau)
    d = gps_ned(home, fix)
    assert d[1] == pytest.approx(2.0 * (since - tau * (1 - e)), abs=0.02) and abs(d[0]) < 0.02  # 11.3 m East
    assert fix[GPS_VEL_NED + 1] == pytest.approx(2.0 * (1 - e), abs=1e-9)


def test_fault_intermittent_drops_in_and_out():
    s = suite(SensorParams.exact())
    s.inject(3, FAILURE_TYPE_INTERMITTENT)
    s.inject(4, FAILURE_TYPE_INTERMITTENT)
    out = run_moving(s, 250 * 60)
    baro_on = np.array([int(sens[SENSOR_FIELDS]) & FIELD_BARO == FIELD_BARO for sens, _ in out])
    assert 0.35 < baro_on.mean() < 0.65  # equal mean dwell on and off
    switches = np.count_nonzero(np.diff(baro_on.astype(int)))
    assert 60 < switches < 180  # a switch every 0.5 s on average: 120 in 60 s
    assert all(int(sens[SENSOR_FIELDS]) & (FIELD_ACC | FIELD_GYRO | FIELD_MAG) for sens, _ in out)
    expected_fixes = 5 * 60
    got = sum(fx is not None for _, fx in out)
    assert 0.25 * expected_fixes < got < 0.75 * expected_fixes


def test_unsupported_failures_raise_and_motor_is_left_to_the_server():
    s = suite()
    for kind, name in ((5, "SLOW"), (6, "DELAYED"), (8, "unknown")):
        with pytest.raises(ValueError, match=f"failure type {kind} \\({name}\\) is not supported"):
            s.inject(0, kind)
    with pytest.raises(ValueError, match="failure unit 7 is not simulated"):
        s.inject(7, 1)
    with pytest.raises(ValueError, match="one instance"):
        s.inject(4, 1, 2)
    reference = suite()
    s.inject(101, 1)  # motor: accepted, the sensors are untouched
    a, _ = run(s, 300)
    b, _ = run(reference, 300)
    assert np.array_equal(a, b) and s.failures() == {}


# ---------------------------------------------------------------- determinism and parameters


def fingerprint(seed: int, faults: bool = True):
    s = suite(SensorParams.defaults(), seed=seed)
    out = []
    for k in range(1500):
        if faults and k == 500:
            s.inject(4, 3)
            s.inject(0, 7)
        sens, fix = s.sample(k * PERIOD_US, moving_truth(k))
        out.append(sens.tobytes() + (b"" if fix is None else fix.tobytes()))
    return b"".join(out)


def test_same_seed_is_bit_identical_different_seed_differs():
    assert fingerprint(7) == fingerprint(7)
    assert fingerprint(7) != fingerprint(8)


def test_changing_one_sensor_leaves_the_others_noise_alone():
    a, b = suite(seed=3), suite(seed=3)
    sa, fa = run(a, 100)
    sb, fb = run(b, 100)
    # Retune GPS and baro on b only: the IMU and magnetometer samples stay bit-identical,
    # and every sensor keeps its state (the turn-on bias is the same after the change).
    b.set_params(SensorParams.from_sim_params({"SIM_GPS1_HZ": 10, "SIM_GPS1_HNSE": 3.0, "SIM_BARO_RND": 1.0}))
    sa, fa = run(a, 500, t0=100 * PERIOD_US)
    sb, fb = run(b, 500, t0=100 * PERIOD_US)
    assert np.array_equal(sa[:, 0:9], sb[:, 0:9])
    assert not np.array_equal(sa[:, SENSOR_PALT], sb[:, SENSOR_PALT])
    assert sum(f is not None for _, f in fb) == 2 * sum(f is not None for _, f in fa)


def test_params_from_sim_values_and_units():
    p = SensorParams.from_sim_params({"SIM_GYR1_RND": 2.0, "SIM_MAG_RND": 5.0, "SIM_GPS1_ENABLE": 0.0})
    assert p.imu.gyr_rnd == pytest.approx(math.radians(2.0))  # ArduPilot's deg/s
    assert p.mag.rnd == pytest.approx(0.005)  # ArduPilot's milligauss
    assert not p.gps.enable and p.gps.hz == 5 and p.gps.lag_ms == 120
    d = SensorParams.defaults()
    assert d.imu.acc_rnd > 0 and d.imu.gyr_rnd > 0 and d.mag.rnd > 0 and d.baro.rnd > 0
    assert d.gps.hnse > 0 and d.gps.vnse > 0 and d.gps.eph == pytest.approx(math.hypot(0.15, 0.05))
    with pytest.raises(ValueError, match="acc_rnd"):
        SensorParams.from_sim_params({"SIM_ACC1_RND": -1.0})
    for name in ("SIM_GPS1_HZ", "SIM_GPS1_NOISE", "SIM_GPS1_LAG_MS", "SIM_GPS1_NUMSATS", "SIM_GPS1_ENABLE",
                 "SIM_GPS1_GLTCH_X", "SIM_GPS1_GLTCH_Y", "SIM_GPS1_GLTCH_Z", "SIM_ACC1_RND", "SIM_GYR1_RND",
                 "SIM_BARO_RND", "SIM_MAG_RND", "SIM_BARO_DRIFT", "SIM_ACC1_BIAS_X", "SIM_GYR1_BIAS_Z"):
        assert name in SIM_PARAM_BY_NAME and len(name) <= 16
