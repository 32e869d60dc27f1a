"""The estimator against truth: analytic trajectories, synthetic noisy sensors made here, errors measured.

Truth: a smooth NED trajectory p(t) and heading; velocity and acceleration by central differences on
the 4 ms grid; the vehicle's linear drag -MCOEF (v - wind) (Luukkonen Eq. 21 over the mass: the
simulator's plant); attitude from the thrust direction (a multicopter's body z axis is along
-(a - g - drag)); body rates from successive attitudes; specific force R^T (a - g), whose body x/y
part is the drag the estimator's drag fusion reads. Sensors: accelerometer white
0.02 m/s^2 + bias, gyro white 0.003 rad/s + bias 0.005 rad/s, magnetometer (CMAC-like field,
declination 12 deg) + 0.005 gauss, baro 0.3 m, GPS at 5 Hz with a 200 ms lag, position error a
Gauss-Markov walk (0.5 m, 30 s) plus 0.2 m white, velocity 0.1 m/s. Every number is against truth.
"""

from __future__ import annotations

import math
import subprocess
import sys
import timeit
from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from autopilot.estimation.ekf import Ekf
from autopilot.estimation.params import EKF2_PARAM_SPECS, EKF2_PARAMS, EkfParams
from autopilot.estimation.status import ESTIMATOR_CONST_POS_MODE, ESTIMATOR_GPS_GLITCH
from quadcore.frames import DEFAULT_HOME
from quadcore.wire import sim_layout as L

DT = 0.004
G = 9.81
HOME = DEFAULT_HOME
DECL_DEG = 12.0
M_NED = np.array([0.24 * math.cos(math.radians(DECL_DEG)), 0.24 * math.sin(math.radians(DECL_DEG)), -0.52])
LAG_S = 0.2
GPS_PERIOD = 50  # steps: 5 Hz
# EKF2_GPS_DELAY matched to the receiver's lag; EKF2_BARO_NOISE to this baro (PX4's 3.5 m default is for
# real baros in prop wash: with it the GNSS height, Gauss-Markov and all, outweighs a 0.3 m baro).
PARAMS = EkfParams(gps_delay_s=LAG_S, mag_decl_deg=DECL_DEG, decl_type=0, baro_noise_m=0.5)
SETTLE_S = 30.0  # GNSS health time (10 s) + convergence, before errors count


# ------------------------------------------------------------------ truth
def hover(t):
    return np.zeros((t.size, 3)), np.zeros(t.size)


def ramp(t, t0, t1):
    """Smooth 0 -> 1 between t0 and t1 (C2)."""
    s = np.clip((t - t0) / (t1 - t0), 0.0, 1.0)
    return s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)


def circle_climb(t):
    """Rest, then a 10 m circle at ~3 m/s with the nose along the path, climbing 5 m, from t = 15 s."""
    r, w = 10.0, 0.3
    phase = w * np.cumsum(ramp(t, 15.0, 25.0)) * DT
    p = np.zeros((t.size, 3))
    p[:, 0] = r * np.sin(phase)
    p[:, 1] = r * (1.0 - np.cos(phase))
    p[:, 2] = -5.0 * ramp(t, 15.0, 35.0)
    yaw = phase  # tangent heading of this circle
    return p, yaw


def shuttle(t):
    """Back and forth along North: 2.5 m/s^2 peaks (latency shows while accelerating)."""
    p = np.zeros((t.size, 3))
    p[:, 0] = 4.0 * np.sin(0.8 * (t - 15.0)) * ramp(t, 15.0, 20.0)
    return p, np.full(t.size, 0.3)


def legs(t):
    """Take-off to 10 m (20-28 s), then 20 m North, East, South and West (up to 3.75 m/s, 14 deg of
    pitch), nose North throughout: the square mission's shape, flown without yawing."""
    p = np.zeros((t.size, 3))
    for i, (dn, de) in enumerate(((20.0, 0.0), (0.0, 20.0), (-20.0, 0.0), (0.0, -20.0))):
        s = ramp(t, 30.0 + 12.0 * i, 40.0 + 12.0 * i)
        p[:, 0] += dn * s
        p[:, 1] += de * s
    p[:, 2] = -10.0 * ramp(t, 20.0, 28.0)
    return p, np.zeros(t.size)


def make_truth(traj, duration, wind=(0.0, 0.0), mcoef=EkfParams().mcoef):
    t = (np.arange(int(round(duration / DT))) + 1) * DT
    p, yaw = traj(t)
    v = np.gradient(p, DT, axis=0)
    a = np.gradient(v, DT, axis=0)
    f = a - np.array([0.0, 0.0, G])  # specific force, NED
    drag = -mcoef * (v - np.array([wind[0], wind[1], 0.0]))
    thrust = f - drag  # what the rotors must give: the body z axis is along it
    zb = -thrust / np.linalg.norm(thrust, axis=1)[:, None]
    xc = np.stack([np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)], axis=1)
    yb = np.cross(zb, xc)
    yb /= np.linalg.norm(yb, axis=1)[:, None]
    xb = np.cross(yb, zb)
    R = np.stack([xb, yb, zb], axis=2)  # columns: body axes in NED
    rot = Rotation.from_matrix(R)
    gyro = np.empty((t.size, 3))
    gyro[1:] = (rot[:-1].inv() * rot[1:]).as_rotvec() / DT  # body rate over (t_k-1, t_k]
    gyro[0] = gyro[1]
    sf = np.einsum("kji,kj->ki", R, f)  # R^T f
    return {"t": t, "p": p, "v": v, "R": R, "rot": rot, "gyro": gyro, "sf": sf, "yaw": yaw}


def run(truth, params=PARAMS, seed=1, acc_bias=(0.05, -0.05, 0.1), glitch=None, gps_off_after=None, gm_sigma=0.5,
        gyro_out=None):
    """Fly the estimator through truth's sensors; returns per-step errors and everything it said.

    gyro_out = (t0, t1): the gyro fails at t0: two samples of garbage (25 rad/s, sent as fresh, as the
    first samples of a GARBAGE failure pass the health check), then no gyro fields until t1."""
    n = truth["t"].size
    ss = np.random.SeedSequence(seed).spawn(5)
    r_imu, r_mag, r_baro, r_gps, r_gm = (np.random.default_rng(s) for s in ss)
    acc = truth["sf"] + np.asarray(acc_bias) + r_imu.normal(0.0, 0.02, (n, 3))
    gyro = truth["gyro"] + np.array([0.005, -0.004, 0.003]) + r_imu.normal(0.0, 0.003, (n, 3))
    mag = np.einsum("kji,j->ki", truth["R"], M_NED) + r_mag.normal(0.0, 0.005, (n, 3))
    palt = HOME.alt - truth["p"][:, 2] + r_baro.normal(0.0, 0.3, n)
    lag = int(round(LAG_S / DT))
    beta = math.exp(-GPS_PERIOD * DT / 30.0)
    gm = np.zeros(3)
    gm_trace = []
    ekf = Ekf(params, G)
    ekf.set_home(HOME)
    sensors = np.zeros(L.SENSOR_SIZE)
    sensors[L.SENSOR_FIELDS] = L.FIELD_ALL
    est_p = np.empty((n, 3))
    est_v = np.empty((n, 3))
    est_q = np.empty((n, 4))
    statuses, events = [], []
    for k in range(n):
        sensors[L.SENSOR_ACC:L.SENSOR_ACC + 3] = acc[k]
        sensors[L.SENSOR_GYRO:L.SENSOR_GYRO + 3] = gyro[k]
        sensors[L.SENSOR_MAG:L.SENSOR_MAG + 3] = mag[k]
        sensors[L.SENSOR_PALT] = palt[k]
        gps = None
        t = truth["t"][k]
        sensors[L.SENSOR_FIELDS] = L.FIELD_ALL
        if gyro_out is not None and gyro_out[0] <= t < gyro_out[1]:
            if t < gyro_out[0] + 2 * DT - 1e-9:
                sensors[L.SENSOR_GYRO:L.SENSOR_GYRO + 3] = (25.0, -25.0, 25.0)
            else:
                sensors[L.SENSOR_FIELDS] = L.FIELD_ALL & ~L.FIELD_GYRO
        if k % GPS_PERIOD == 0 and k >= lag and (gps_off_after is None or t < gps_off_after):
            gm = beta * gm + math.sqrt(1.0 - beta * beta) * r_gm.normal(0.0, gm_sigma, 3) * np.array([1.0, 1.0, 1.5])
            gm_trace.append((t, gm[0], gm[1]))
            pos = truth["p"][k - lag] + gm + r_gps.normal(0.0, 0.2, 3)
            lat, lon, alt = HOME.to_geodetic(pos)
            if glitch is not None and glitch[0] <= t < glitch[1]:
                lat += 0.0005  # SIM_GPS1_GLTCH_X: degrees of latitude (~55 m)
            gps = np.zeros(L.GPS_SIZE)
            gps[L.GPS_FIX], gps[L.GPS_LAT], gps[L.GPS_LON], gps[L.GPS_ALT] = 3, lat, lon, alt
            gps[L.GPS_EPH], gps[L.GPS_EPV], gps[L.GPS_SATS] = 0.8, 1.2, 10
            gps[L.GPS_VEL_NED:L.GPS_VEL_NED + 3] = truth["v"][k - lag] + r_gps.normal(0.0, 0.1, 3)
        est = ekf.step(int(round(t * 1e6)), sensors, gps)
        est_p[k] = est.xi * np.array([1.0, -1.0, -1.0])  # model -> NED
        est_v[k] = est.xi_dot * np.array([1.0, -1.0, -1.0])
        est_q[k] = ekf.quaternion_ned
        if k % 25 == 0:
            statuses.append((t, ekf.status))
        events.extend((t, sev, text) for sev, text in ekf.drain_events())
    rot_est = Rotation.from_quat(est_q[:, [1, 2, 3, 0]])
    z_true = truth["R"][:, :, 2]
    z_est = rot_est.as_matrix()[:, :, 2]
    tilt = np.degrees(np.arccos(np.clip(np.sum(z_true * z_est, axis=1), -1.0, 1.0)))
    yaw_est = rot_est.as_euler("ZYX")[:, 0]
    yaw_true = truth["rot"].as_euler("ZYX")[:, 0]
    heading = np.degrees(np.angle(np.exp(1j * (yaw_est - yaw_true))))
    err_p = est_p - truth["p"]
    err_v = est_v - truth["v"]
    return {"t": truth["t"], "err_p": err_p, "err_v": err_v, "tilt": tilt, "heading": heading, "ekf": ekf,
            "est_v": est_v,
            "statuses": statuses, "events": events, "gm": np.array(gm_trace)}  # fmt: skip


def rms(x):
    return float(np.sqrt(np.mean(np.square(x))))


def errors(res, t0=SETTLE_S, t1=math.inf):
    m = (res["t"] >= t0) & (res["t"] < t1)
    e = res["err_p"][m]
    return {
        "h": rms(np.linalg.norm(e[:, :2], axis=1)), "v": rms(e[:, 2]),
        "vel": rms(np.linalg.norm(res["err_v"][m], axis=1)),
        "tilt": rms(res["tilt"][m]), "heading": rms(res["heading"][m]),
    }  # fmt: skip


# ------------------------------------------------------------------ accuracy
@pytest.fixture(scope="module")
def hover_run():
    return run(make_truth(hover, 90.0), gm_sigma=0.15)


def test_hover_with_default_gps_noise_is_at_the_gps_floor():
    """A 0.5 m Gauss-Markov GNSS error cannot be estimated away (no other absolute reference): the
    horizontal error is that walk's, not more."""
    res = run(make_truth(hover, 90.0), seed=7)
    e = errors(res)
    gm = res["gm"]
    floor = rms(np.hypot(gm[gm[:, 0] >= SETTLE_S, 1], gm[gm[:, 0] >= SETTLE_S, 2]))
    print(f"hover, 0.5 m GM GPS: horizontal {e['h']:.3f} m against the GPS walk's {floor:.3f} m, "
          f"vertical {e['v']:.3f} m, tilt {e['tilt']:.3f} deg, heading {e['heading']:.3f} deg")
    assert e["h"] < 1.1 * floor + 0.1
    assert e["v"] < 0.2 and e["tilt"] < 0.5 and e["heading"] < 2.0


def test_hover_accuracy_against_truth(hover_run):
    e = errors(hover_run)
    print(f"hover (0.15 m GM GPS): horizontal {e['h']:.3f} m, vertical {e['v']:.3f} m, velocity {e['vel']:.3f} m/s, "
          f"tilt {e['tilt']:.3f} deg, heading {e['heading']:.3f} deg")  # fmt: skip
    assert e["h"] < 0.3
    assert e["v"] < 0.2
    assert e["vel"] < 0.1
    assert e["tilt"] < 0.5  # includes the unobservable 0.07 m/s^2 horizontal accelerometer bias (0.4 deg)
    assert e["heading"] < 2.0
    st = hover_run["ekf"].status
    assert st.converged and st.position_valid and st.gps_fused and not st.dead_reckoning
    texts = [t for _, _, t in hover_run["events"]]
    assert "EKF: converged" in texts and not any("reset" in t for t in texts)


def test_maneuvering_accuracy_and_bias_convergence():
    """A climbing circle with the nose along the path: heading changes make every bias observable."""
    acc_bias = np.array([0.1, -0.1, 0.1])
    res = run(make_truth(circle_climb, 120.0), acc_bias=acc_bias, seed=2, gm_sigma=0.15)
    e = errors(res)
    ekf = res["ekf"]
    ba_err = ekf.accel_bias - acc_bias
    bg_err = ekf.gyro_bias - np.array([0.005, -0.004, 0.003])
    print(f"circle: horizontal {e['h']:.3f} m, vertical {e['v']:.3f} m, velocity {e['vel']:.3f} m/s, "
          f"tilt {e['tilt']:.3f} deg, heading {e['heading']:.3f} deg; accel bias error {ba_err}, gyro {bg_err}")
    assert e["h"] < 0.3
    assert e["v"] < 0.2
    assert e["tilt"] < 0.5
    assert e["heading"] < 2.0
    assert np.all(np.abs(ba_err) < 0.03)
    assert np.all(np.abs(bg_err) < 0.001)
    late = errors(res, 90.0)
    assert late["tilt"] < 0.25  # biases learnt: tilt error well under the hover ambiguity


def test_walking_vertical_accel_bias_does_not_leak_into_the_tilt_on_level_legs():
    """The square's failure mode (docs/sensors.md, "Accelerometer bias and the estimator's tilt").

    Without yawing, the horizontal bias and the tilt are one sum; pitched on a leg, the vertical channel
    sees the horizontal bias. With PX4's generic EKF2_ABIAS_INIT 0.2 / EKF2_ACC_B_NOISE 0.003 the filter
    explained the walking z bias's vertical residual with the loosely known horizontal bias, and the tilt
    followed; with this vehicle's values it does not.
    """
    truth = make_truth(legs, 90.0)
    bias = np.tile([0.02, -0.02, 0.0], (truth["t"].size, 1))
    bias[:, 2] = 0.05 * truth["t"] / 90.0  # z walks 0.05 m/s^2 in 90 s (SIM_ACC1_RW 0.006 x sqrt(70 s))
    generic = replace(PARAMS, abias_init=0.2, acc_b_noise=0.003)
    out = {}
    for name, params in (("this vehicle's", PARAMS), ("PX4's generic", generic)):
        res = run(truth, params, seed=4, acc_bias=bias, gm_sigma=0.15)
        out[name] = (errors(res, 30.0), res["ekf"].accel_bias[:2] - bias[-1, :2])
        print(f"legs, {name} EKF2_ABIAS_INIT / EKF2_ACC_B_NOISE: tilt {out[name][0]['tilt']:.3f} deg, "
              f"horizontal accel bias error {out[name][1]}")
    e, ba_err = out["this vehicle's"]
    assert e["tilt"] < 0.25 and e["h"] < 0.3 and e["v"] < 0.2 and e["heading"] < 2.0
    assert np.all(np.abs(ba_err) < 0.03)  # measured 0.022 on x (unobservable before the legs), 0.003 on y
    # The mechanism is real: the generic prior lets the bias go wrong (0.05 on y), and the tilt with it.
    assert np.max(np.abs(out["PX4's generic"][1])) > 1.5 * np.max(np.abs(ba_err))
    assert out["PX4's generic"][0]["tilt"] > 1.5 * e["tilt"]


# ------------------------------------------------------------------ glitches, loss
def test_glitch_of_55_m_for_10_s_is_rejected_without_reset():
    res = run(make_truth(hover, 80.0), glitch=(40.0, 50.0), seed=3)
    m = (res["t"] >= 40.0) & (res["t"] < 65.0)
    worst = float(np.max(np.linalg.norm(res["err_p"][m, :2], axis=1)))
    print(f"10 s glitch of 55 m: largest horizontal error {worst:.2f} m")
    assert worst < 3.0
    texts = [t for _, _, t in res["events"]]
    assert "EKF: GPS position rejected (glitch)" in texts
    assert "EKF: GPS position accepted again" in texts
    assert not any("reset" in t for t in texts)
    assert res["ekf"].position_resets == 0
    during = [s for t, s in res["statuses"] if 41.0 < t < 49.0]
    assert all(s.flags & ESTIMATOR_GPS_GLITCH and s.position_valid and not s.dead_reckoning for s in during)
    assert res["ekf"].status.converged


def test_permanent_offset_is_accepted_after_the_time_out():
    res = run(make_truth(hover, 100.0), glitch=(40.0, 1e9), seed=4)
    resets = [(t, text) for t, _, text in res["events"] if "position reset" in text]
    assert len(resets) == 1
    t_reset = resets[0][0]
    print(f"permanent 55 m offset: reset after {t_reset - 40.0:.1f} s")
    assert PARAMS.gps_reset_vel_s - 0.5 < t_reset - 40.0 < PARAMS.gps_reset_vel_s + 1.0
    offset_n = 0.0005 * math.radians(1.0) * 6.36e6  # ~55 m north at this latitude
    after = res["t"] > t_reset + 5.0
    assert abs(float(np.mean(res["err_p"][after, 0])) - offset_n) < 2.0  # the estimate follows the GPS
    assert res["ekf"].status.position_valid


def test_gps_loss_dead_reckons_then_invalidates_position():
    res = run(make_truth(hover, 60.0), gps_off_after=40.0, seed=5)
    by_t = res["statuses"]
    tout = PARAMS.noaid_tout_s
    assert all(s.position_valid and not s.dead_reckoning for t, s in by_t if 35.0 < t < 40.0)
    assert all(s.dead_reckoning and s.position_valid for t, s in by_t if 41.5 < t < 40.0 + tout - 0.5)
    late = [s for t, s in by_t if t > 40.0 + tout + 0.5]
    assert late and all(not s.position_valid and s.dead_reckoning and s.flags & ESTIMATOR_CONST_POS_MODE for s in late)
    texts = [t for _, _, t in res["events"]]
    assert "EKF: GPS lost, dead-reckoning" in texts
    assert "EKF: no aiding for EKF2_NOAID_TOUT, position invalid" in texts
    m = (res["t"] > 40.0) & (res["t"] < 40.0 + tout)
    drift = float(np.max(np.linalg.norm(res["err_p"][m, :2], axis=1)))
    print(f"GPS loss: horizontal error within EKF2_NOAID_TOUT {drift:.2f} m")
    assert drift < 3.0


def _loss_errors(res, t_off, span=20.0):
    m = (res["t"] >= t_off) & (res["t"] < t_off + span)
    at = int(np.searchsorted(res["t"], t_off))
    drift = np.linalg.norm(res["err_p"][m, :2] - res["err_p"][at, :2], axis=1)
    return float(res["tilt"][m].max()), float(np.linalg.norm(res["err_v"][m, :2], axis=1).max()), float(drift.max())


@pytest.mark.parametrize("wind", [(0.0, 0.0), (3.0, -2.0)], ids=["calm", "wind 3.6 m/s"])
def test_gps_loss_in_hover_drag_fusion_bounds_velocity_and_tilt(wind):
    """20 s of hover without GNSS. The horizontal accelerometer bias (0.07 m/s^2 here) and the tilt are
    one unobservable sum in hover; without drag fusion the filter's residual of it integrates into the
    velocity and the tilt error grows with the gyro bias error. The drag (f_xy = -mcoef R^T (v - w)) keeps
    the velocity relative to the air, and with the wind learnt while GNSS aided, the velocity itself."""
    truth = make_truth(hover, 65.0, wind=wind)
    on = run(truth, gps_off_after=45.0, seed=8)
    off = run(truth, params=replace(PARAMS, drag_ctrl=0), gps_off_after=45.0, seed=8)
    tilt_on, vel_on, drift_on = _loss_errors(on, 45.0)
    tilt_off, vel_off, drift_off = _loss_errors(off, 45.0)
    w = on["ekf"].wind_ne
    print(f"GPS loss in hover, wind {wind}: drag fusion on: tilt error max {tilt_on:.2f} deg, velocity error max "
          f"{vel_on:.3f} m/s, position drift {drift_on:.2f} m, wind estimate {w.round(2)}; off: tilt {tilt_off:.2f} deg, "
          f"velocity {vel_off:.3f} m/s, drift {drift_off:.2f} m")
    # In wind the true tilt is ~11 deg and the wind / accelerometer-bias split is only as good as the hover lets it.
    assert tilt_on < (1.0 if wind == (0.0, 0.0) else 1.5) and vel_on < 0.25 and drift_on < 2.0
    # EKF2_DRAG_NOISE 0.5 (so Dryden turbulence does not drag the velocity about) learns the wind to ~0.3 m/s.
    assert np.all(np.abs(w - np.asarray(wind)) < 0.4)
    if wind == (0.0, 0.0):
        assert drift_off > 2.0 * drift_on  # what the drag buys (without it the wind case is worse still)


def test_gyro_failure_abandons_attitude_and_realigns_keeping_the_biases():
    """Two garbage gyro samples, then 3 s without gyro fields, on the ground: the filter drops its
    attitude (it cannot hold a stale rate for 3 s), re-aligns when the gyro is back, re-starts GNSS
    fusion and converges again; the gyro bias it had learnt survives."""
    res = run(make_truth(hover, 70.0), gyro_out=(40.0, 43.0), seed=9, gm_sigma=0.15)
    texts = [(t, text) for t, _, text in res["events"]]
    lost = [t for t, text in texts if "IMU data lost" in text]
    assert lost and 40.0 < lost[0] < 40.1
    during = [s for t, s in res["statuses"] if 40.1 < t < 43.0]
    assert during and not any(s.attitude_valid for s in during)
    conv = [t for t, text in texts if text == "EKF: converged"]
    again = [t for t, s in res["statuses"] if t > 43.0 and s.converged]
    assert again, "never converged again"
    print(f"gyro out 3 s: attitude abandoned after {lost[0] - 40.0:.3f} s, converged again {again[0] - 43.0:.1f} s "
          f"after the gyro is back; first convergence at {conv[0]:.1f} s")
    assert again[0] - 43.0 < 5.0
    late = errors(res, 50.0)  # the re-started GNSS fusion begins from one fix (0.15 m walk + 0.2 m white)
    assert late["tilt"] < 0.5 and late["h"] < 0.45 and late["heading"] < 2.0
    assert np.all(np.abs(res["ekf"].gyro_bias - np.array([0.005, -0.004, 0.003])) < 0.002)


def test_latency_compensation_matters_while_accelerating():
    truth = make_truth(shuttle, 70.0)
    matched = errors(run(truth, seed=6, gm_sigma=0.15))
    zero = EkfParams(gps_delay_s=0.0, mag_decl_deg=DECL_DEG, decl_type=0, baro_noise_m=0.5)
    ignored = errors(run(truth, params=zero, seed=6, gm_sigma=0.15))
    print(f"shuttle 2.5 m/s^2, GPS lag 200 ms: EKF2_GPS_DELAY=200 ms horizontal {matched['h']:.3f} m, "
          f"velocity {matched['vel']:.3f} m/s; EKF2_GPS_DELAY=0 horizontal {ignored['h']:.3f} m, velocity {ignored['vel']:.3f} m/s")
    assert matched["h"] < 0.3
    assert ignored["h"] > 1.5 * matched["h"]
    assert ignored["vel"] > 1.5 * matched["vel"]


# ------------------------------------------------------------------ parameters, API, cost
def test_parameters_are_px4_named_and_convert_to_si():
    defs = EKF2_PARAMS
    assert [d.name for d in defs] == [s[0] for s in EKF2_PARAM_SPECS]
    assert all(d.name.startswith("EKF2_") and len(d.name) <= 16 for d in defs)
    p = EkfParams.from_store({"EKF2_GPS_DELAY": 200.0, "EKF2_NOAID_TOUT": 7e6})
    assert p.gps_delay_s == pytest.approx(0.2) and p.noaid_tout_s == pytest.approx(7.0)
    assert EkfParams.from_store({}) == EkfParams()
    assert EkfParams().gps_delay_s == pytest.approx(0.110)  # PX4's EKF2_GPS_DELAY default
    with pytest.raises(ValueError):
        EkfParams(gps_p_noise_m=-1.0)


@pytest.mark.parametrize("order", [("autopilot.estimation.params", "autopilot.parameters"),
                                   ("autopilot.parameters", "autopilot.estimation.params")])  # fmt: skip
def test_no_import_cycle_with_the_parameter_table(order):
    code = (f"import {order[0]}, {order[1]}; from autopilot.parameters import PARAMS; "
            "assert any(d.name == 'EKF2_GPS_DELAY' for d in PARAMS)")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_local_frame_matches_pymap3d():
    ekf = Ekf(PARAMS)
    ekf.set_home(HOME)
    lat, lon, alt = HOME.to_geodetic([300.0, -400.0, -20.0])
    st = ekf._st  # noqa: SLF001 - the kernel's scale factors are what this checks
    from autopilot.estimation import ekf as k

    n = (lat - st[k.S_LAT0]) * st[k.S_SCALE_N]
    e = (lon - st[k.S_LON0]) * st[k.S_SCALE_E]
    assert abs(n - 300.0) < 0.02 and abs(e + 400.0) < 0.02


def test_step_cost():
    res_truth = make_truth(hover, 20.0)
    ekf = Ekf(EkfParams(req_gps_health_s=1.0, mag_decl_deg=DECL_DEG, decl_type=0))
    ekf.set_home(HOME)
    s = np.zeros(L.SENSOR_SIZE)
    s[L.SENSOR_FIELDS] = L.FIELD_ALL
    s[L.SENSOR_ACC:L.SENSOR_ACC + 3] = res_truth["sf"][0]
    s[L.SENSOR_MAG:L.SENSOR_MAG + 3] = M_NED
    s[L.SENSOR_PALT] = HOME.alt
    gps = np.zeros(L.GPS_SIZE)
    gps[L.GPS_FIX], gps[L.GPS_LAT], gps[L.GPS_LON], gps[L.GPS_ALT] = 3, HOME.lat, HOME.lon, HOME.alt
    gps[L.GPS_EPH], gps[L.GPS_EPV], gps[L.GPS_SATS] = 0.8, 1.2, 10
    k = [0]

    def predict():
        k[0] += 1
        ekf.step(4000 * k[0], s, None)

    def with_gps():
        k[0] += 1
        ekf.step(4000 * k[0], s, gps)

    for i in range(1000):
        k[0] += 1
        ekf.step(4000 * k[0], s, gps if i % 50 == 0 else None)
    assert ekf.status.gps_fused
    t_p = float(np.median(timeit.repeat(predict, number=200, repeat=15))) / 200 * 1e6
    t_g = float(np.median(timeit.repeat(with_gps, number=200, repeat=15))) / 200 * 1e6
    print(f"step: predict only {t_p:.1f} us, predict + GPS fusion {t_g:.1f} us (median)")
    assert t_p < 80.0 and t_g < 80.0  # target 40 us; the bound leaves room for a loaded shared machine
