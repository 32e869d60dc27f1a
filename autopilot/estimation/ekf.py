"""The vehicle's estimator: an error-state extended Kalman filter on a delayed fusion horizon.

Filter. Error-state (multiplicative) EKF, as PX4's EKF2 since v1.14: the nominal state is
attitude quaternion q (body FRD -> NED), velocity v and position p (NED about home), gyro bias b_g,
accelerometer bias b_a, a barometer offset b_b and the horizontal wind w (19 numbers); the covariance P
is kept over the 18-dimensional error state (d_theta, dv, dp, db_g, db_a, db_b, dw), with the attitude error a small
rotation in the NED frame (R_true = (I + [d_theta]x) R). Why error-state: the quaternion's unit norm
is never a filter constraint (the error is a 3-vector, P is never singular along it), and the error
dynamics are near-linear at the small errors a running filter has, so the Jacobians below stay
accurate; a full-state EKF would need a 4x4 quaternion block with a rank deficiency.

Prediction, every control period, from the IMU sample (zero-order hold of the last fresh one for at most
IMU_HOLD_S if a sensor's fields_updated bits are clear; longer, the IMU is lost: the attitude is abandoned
and re-aligned, biases kept, when both units deliver again; see _abandon_attitude):
    q <- q (x) exp((w_m - b_g) dt),  a = R (f_m - b_a) + (0, 0, g),  p <- p + v dt + a dt^2/2,  v <- v + a dt
    F = I + A dt with  d_theta' = -R db_g,  dv' = -[R f]x d_theta - R db_a,  dp' = dv  (w: a random walk,
    EKF2_WIND_NSD); F P F^T is formed from A's 27 non-zeros, not as two dense products.
Process noise follows PX4's parameter semantics: PX4 adds (sigma dt_ekf)^2 per prediction at its
EKF2_PREDICT_US = 10 ms, i.e. sigma^2 x 0.01 s of variance per second; we predict every 4 ms and add
the same variance per second, so the EKF2_* noise values mean what they mean on PX4.

Latency (as PX4's EKF2). The filter runs EKF2_GPS_DELAY behind the newest IMU sample: every sensor
vector is pushed into a ring buffer, and the filter consumes the entry that reaches the horizon
(t_now - delay, rounded to the nearest period), predicting with its IMU sample and fusing its baro
and magnetometer samples. A GNSS sample arriving now was measured `delay` ago, i.e. exactly at the
horizon, so it is fused at once against a state of the same time. The output predictor (what the
flight code flies on) is the delayed state re-integrated through the buffered IMU samples to now:
exact re-propagation of the nominal state (the ~28 samples cost ~1.5 us, see _propagate_into), instead of PX4's
complementary-filter output predictor; a correction at the horizon shows in the output the same
period, without PX4's smoothing time constant.

Measurements (scalar sequential updates, each injected into the nominal state at once):
GNSS horizontal position (noise max(eph, EKF2_GPS_P_NOISE)), 3D velocity (EKF2_GPS_V_NOISE, x1.5
down), GNSS height (max(epv, 1.5 EKF2_GPS_P_NOISE)) only while no baro is fused (the baro is the
height reference, as PX4 with EKF2_HGT_REF = baro; see _fuse_gps), baro height h = -p_d + b_b (EKF2_BARO_NOISE; b_b starts at the first pressure altitude, so the boot
height is 0), magnetic heading psi = decl - atan2(m_h,y, m_h,x) with m_h the measured field de-tilted
by the estimated roll and pitch (EKF2_HEAD_NOISE), and multirotor drag (EKF2_DRAG_CTRL, EKF2_MCOEF,
EKF2_DRAG_NOISE): the body x/y specific force averaged over DRAG_PERIOD_S is -mcoef R^T (v - w) + b_a
(see _fuse_drag). Why drag: in hover the tilt and the horizontal accelerometer bias are one unobservable
sum; once GNSS is lost the filter's residual of it (measured 0.05 m/s^2 in SITL after 12 s of aiding)
integrates into the velocity, and the vehicle, flying on that velocity, went 11 m in the 19 s of a
position-loss landing and tilted ever more against its own drag. The drag keeps the velocity relative
to the air observable, and the wind, learnt while GNSS aided, turns it into the velocity. Local NED from lat/lon uses the WGS-84 radii of
curvature at the origin (equirectangular; under 2 cm of error within 1 km of home).

Gating: a sample is fused only if every component's |innovation| < gate x sqrt(S) (EKF2_GPS_P_GATE,
EKF2_GPS_V_GATE, EKF2_BARO_GATE, EKF2_HDG_GATE); GNSS position and velocity are gated separately, so a
position glitch leaves its velocity in use.

Reset policy (against PX4's gnss_control.cpp). PX4 resets the horizontal position onto GNSS when
position fusion has been rejected for reset_timeout_max = 7 s and no *other position* source aids,
so GNSS velocity does not hold it off: a 10 s glitch of 55 m would be accepted after 7 s and the
vehicle would fly to it. Here the time-out depends on what still aids: EKF2_GPS_RST_VT (20 s) while
GNSS velocity has kept being fused since the last position fusion (the velocity-aided position
drifts a few decimetres in 20 s, so waiting is safe and a glitch shorter than that is ridden out),
EKF2_GPS_RST_T (7 s, PX4's value) otherwise. A permanent offset is accepted after the time-out, with
a STATUSTEXT. Velocity rejected for EKF2_GPS_RST_T is reset onto GNSS as in PX4.

Aiding states: horizontal aiding is GNSS position or velocity fusion. No aiding for 1 s after it
started: dead reckoning. For EKF2_NOAID_TOUT: the horizontal position is invalid and a constant-
position pseudo-measurement (EKF2_NOAID_NOISE; 0.5 m before GNSS was ever used, as PX4 on ground)
keeps the covariance bounded (ESTIMATOR_CONST_POS_MODE).
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np
from numba import njit

from autopilot.estimation.estimate import Estimate
from autopilot.estimation.params import EkfParams
from autopilot.estimation.status import (
    COM_ARM_EKF_HGT,
    COM_ARM_EKF_POS,
    COM_ARM_EKF_VEL,
    COM_ARM_EKF_YAW,
    CONVERGED_EPH_M,
    ESTIMATOR_ATTITUDE,
    ESTIMATOR_CONST_POS_MODE,
    ESTIMATOR_GPS_GLITCH,
    ESTIMATOR_POS_HORIZ_ABS,
    ESTIMATOR_POS_HORIZ_REL,
    ESTIMATOR_POS_VERT_ABS,
    ESTIMATOR_PRED_POS_HORIZ_ABS,
    ESTIMATOR_PRED_POS_HORIZ_REL,
    ESTIMATOR_VELOCITY_HORIZ,
    ESTIMATOR_VELOCITY_VERT,
    MAV_SEVERITY_CRITICAL,
    MAV_SEVERITY_INFO,
    MAV_SEVERITY_NOTICE,
    MAV_SEVERITY_WARNING,
    EstimatorStatus,
)
from quadcore.frames import GeoOrigin, rotation_from_quaternion
from quadcore.geomag import declination_deg
from quadcore.wire.sim_layout import (
    FIELD_ACC,
    FIELD_GYRO,
    FIELD_MAG,
    FIELD_PALT,
    GPS_ALT,
    GPS_EPH,
    GPS_EPV,
    GPS_FIX,
    GPS_LAT,
    GPS_LON,
    GPS_SATS,
    GPS_VEL_NED,
    SENSOR_ACC,
    SENSOR_FIELDS,
    SENSOR_GYRO,
    SENSOR_MAG,
    SENSOR_PALT,
)

_new_tuple = tuple.__new__

# ------------------------------------------------------------------ layouts of the kernel's arrays
# EkfParams.as_array() order.
P_GPS_CTRL, P_GPS_DELAY, P_GPS_P_NOISE, P_GPS_V_NOISE, P_GPS_P_GATE = 0, 1, 2, 3, 4
P_GPS_V_GATE, P_GPS_RST, P_GPS_RST_V, P_REQ_EPH, P_REQ_EPV = 5, 6, 7, 8, 9
P_REQ_NSATS, P_REQ_GPS_H, P_BARO_NOISE, P_BARO_GATE, P_HEAD_NOISE = 10, 11, 12, 13, 14
P_HDG_GATE, P_ACC_NOISE, P_GYR_NOISE, P_ACC_B_NOISE, P_GYR_B_NOISE = 15, 16, 17, 18, 19
P_ABIAS_INIT, P_GBIAS_INIT, P_ANGERR_INIT, P_NOAID_TOUT, P_NOAID_NOISE = 20, 21, 22, 23, 24
P_DRAG_CTRL, P_MCOEF, P_DRAG_NOISE, P_WIND_NSD = 25, 26, 27, 28

# Nominal state x.
X_Q, X_V, X_P, X_BG, X_BA, X_BB, X_W, X_SIZE = 0, 4, 7, 10, 13, 16, 17, 19
# Error state (rows of P).
E_TH, E_V, E_P, E_BG, E_BA, E_BB, E_W, E_SIZE = 0, 3, 6, 9, 12, 15, 16, 18

# Ring-buffer entry: t_us, dt, acc(3), gyro(3), mag(3), mag fresh, pressure altitude, baro fresh.
B_T, B_DT, B_ACC, B_GYR, B_MAG, B_MAGOK, B_PALT, B_BAROK, B_W = 0, 1, 2, 5, 8, 11, 12, 13, 14
BUF_CAP = 512
"""Ring-buffer capacity, entries: 300 ms (EKF2_GPS_DELAY's maximum) at up to 1.7 kHz."""

# Scalars of the filter's bookkeeping array st.
(S_HEAD, S_COUNT, S_T_PREV, S_T_FIRST, S_T_H, S_TILT, S_YAW, S_HAVE_ACC, S_HAVE_GYR, S_ACC, S_GYR,
 S_LP_ACC, S_LP_MAG, S_LP_PALT, S_LP_N, S_MAG_N, S_BARO_N, S_DECL, S_HOME, S_LAT0, S_LON0, S_ALT0, S_SCALE_N,
 S_SCALE_E, S_G, S_GPS_ON, S_EVER_GPS, S_T_POS, S_T_VEL, S_T_HGT, S_T_BARO, S_T_MAG, S_T_PASS, S_VEL_CONT,
 S_REJECT, S_FAKE_ON, S_FAKE_N, S_FAKE_E, S_T_FAKE, S_R_POS, S_R_VEL, S_R_HGT, S_R_MAG, S_F_POS, S_F_VEL,
 S_F_HGT, S_F_MAG, S_DR, S_PVALID, S_CONV, S_GPS_OK_NOW, S_BARO_INIT, S_T_GPS, S_RESETS, S_T_ACC_NEW,
 S_T_GYR_NEW, S_REALIGN, S_DRAG_X, S_DRAG_Y, S_DRAG_N, S_DRAG_DT, S_T_DRAG, S_R_DRAG, S_SIZE) = (
    0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 12, 15, 18, 21, 22, 23, 24, 25, 26, 27, 28, 29, 30, 31, 32, 33, 34, 35, 36,
    37, 38, 39, 40, 41, 42, 43, 44, 45, 46, 47, 48, 49, 50, 51, 52, 53, 54, 55, 56, 57, 58, 59, 60, 61, 62, 63,
    64, 65, 66, 67, 68, 69, 70, 71)

P_SIZE = P_WIND_NSD + 1
# The filter's workspace (Ekf.workspace): x, P, the ring buffer, st and the parameters side by side in one
# array, so that a compiled caller passes the filter as one argument (each costs ~0.1-0.2 us of dispatch).
W_X = 0
W_P = W_X + X_SIZE
W_BUF = W_P + E_SIZE * E_SIZE
W_ST = W_BUF + BUF_CAP * B_W
W_PRM = W_ST + S_SIZE
W_WORK = W_PRM + P_SIZE
"""Then scratch kept here instead of allocated per step: _predict's two 18 x 18 temporaries (F P and
F P F^T), the output predictor's state (W_XO) and a rotation matrix (W_R)."""
W_XO = W_WORK + 2 * E_SIZE * E_SIZE
W_R = W_XO + X_SIZE
W_SIZE = W_R + 9
OUT_SIZE = 19
"""kernel_step's output vector: position, velocity, acceleration (model frame), Euler angles,
body rates, then the attitude quaternion (NED) at 15-18."""

# Event bits returned by the kernel (the class turns them into STATUSTEXTs).
EV_TILT_ALIGNED = 1
EV_YAW_ALIGNED = 2
EV_GPS_START = 4
EV_GPS_GLITCH = 8
EV_GPS_GLITCH_END = 16
EV_POS_RESET = 32
EV_VEL_RESET = 64
EV_DEAD_RECKONING = 128
EV_GPS_REGAINED = 256
EV_POS_INVALID = 512
EV_CONVERGED = 1024
EV_CONVERGENCE_LOST = 2048
EV_IMU_LOST = 4096

ALIGN_S = 0.5
"""Seconds of IMU data averaged before the tilt (and heading) alignment."""
IMU_HOLD_S = 0.02
"""A missing gyro or accelerometer sample is replaced by the last fresh one for this long (5 periods: a
dropped frame or two). Longer, the IMU is lost: the attitude is abandoned and re-aligned when both are back.
Holding longer would integrate a stale rate: a unit that failed to GARBAGE has its first sample or two
passed as healthy (half of its vectors are inside the range sphere), and holding such a 20 rad/s sample
for the 3 s of an outage spun the attitude through hundreds of degrees."""
DEAD_RECKONING_S = 1.0
"""No horizontal aiding for this long (5 GNSS periods) is dead reckoning."""
FAKE_POS_PERIOD_S = 0.2
"""Period of the constant-position pseudo-measurement while unaided."""
BARO_OFFSET_NSD = 0.002
"""Random walk of the baro offset, m/sqrt(s): a slow drift (0.2 m in 3 hours at 1 sigma) that GNSS height
keeps the offset's variance alive for GNSS height fusion when the baro has failed."""
DRAG_PERIOD_S = 0.1
"""The specific force is averaged over this long at the horizon before each drag fusion (as PX4 down-samples
its drag samples): EKF2_DRAG_NOISE is the variance of such an average."""
DRAG_GATE = 5.0
"""Innovation gate of the drag fusion, standard deviations (PX4 has no parameter for it)."""
DRAG_RESET_S = 1.0
"""Drag rejected this long: the wind is reset to what the measured drag says (a take-off into a wind that
the ground, where drag is held off by friction, could not show; a gust front)."""
WIND_INIT_SD = 1.0
"""Wind uncertainty (1 sigma) at start and after a wind reset, m/s (PX4's initial_wind_uncertainty)."""
PX4_DT_EKF = 0.01
"""PX4's EKF2_PREDICT_US in s: the step at which its noise parameters add (sigma dt)^2 (module docstring)."""
RATIO_TAU_S = 1.0
"""Time constant of the filtered test ratios that the converged check reads, s."""
_WGS84_A = 6378137.0
_WGS84_E2 = 6.69437999014e-3


# ------------------------------------------------------------------ quaternion helpers (w, x, y, z)
@njit(cache=True, error_model="numpy")
def _qmul_parts(a0, a1, a2, a3, b0, b1, b2, b3):
    """The four numbers of the product a (x) b, without an array (the filter's updates run it per fusion)."""
    return (a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3,
            a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
            a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1,
            a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0)  # fmt: skip


@njit(cache=True, error_model="numpy")
def _qmul(a, b):
    out = np.empty(4)
    out[0], out[1], out[2], out[3] = _qmul_parts(a[0], a[1], a[2], a[3], b[0], b[1], b[2], b[3])
    return out


@njit(cache=True, error_model="numpy")
def _qexp_parts(vx, vy, vz):
    """_qexp's four numbers (w, x, y, z), without an array."""
    ang = math.sqrt(vx * vx + vy * vy + vz * vz)
    if ang < 1e-9:
        d0, d1, d2, d3 = 1.0, 0.5 * vx, 0.5 * vy, 0.5 * vz
    else:
        s = math.sin(0.5 * ang) / ang
        d0, d1, d2, d3 = math.cos(0.5 * ang), vx * s, vy * s, vz * s
    n = math.sqrt(d0 ** 2 + d1 ** 2 + d2 ** 2 + d3 ** 2)
    return d0 / n, d1 / n, d2 / n, d3 / n


@njit(cache=True, error_model="numpy")
def _qexp(vx, vy, vz):
    """The unit quaternion of the rotation vector (vx, vy, vz), rad."""
    out = np.empty(4)
    out[0], out[1], out[2], out[3] = _qexp_parts(vx, vy, vz)
    return out


@njit(cache=True, error_model="numpy")
def _qnormalize(q):
    n = math.sqrt(q[0] ** 2 + q[1] ** 2 + q[2] ** 2 + q[3] ** 2)
    for i in range(4):
        q[i] /= n


@njit(cache=True, error_model="numpy")
def _rot(q):
    """Rotation matrix body -> NED of q."""
    R = np.empty((3, 3))
    rotation_from_quaternion(q[0], q[1], q[2], q[3], R)
    return R


@njit(cache=True, error_model="numpy")
def _q_from_euler(roll, pitch, yaw):
    """q of R = Rz(yaw) Ry(pitch) Rx(roll) (NED, FRD)."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    q = np.empty(4)
    q[0] = cr * cp * cy + sr * sp * sy
    q[1] = sr * cp * cy - cr * sp * sy
    q[2] = cr * sp * cy + sr * cp * sy
    q[3] = cr * cp * sy - sr * sp * cy
    return q


@njit(cache=True, error_model="numpy")
def _euler(R):
    """(roll, pitch, yaw) of R = Rz Ry Rx."""
    roll = math.atan2(R[2, 1], R[2, 2])
    pitch = -math.asin(max(-1.0, min(1.0, R[2, 0])))
    yaw = math.atan2(R[1, 0], R[0, 0])
    return roll, pitch, yaw


@njit(cache=True, error_model="numpy")
def _wrap(a):
    while a > math.pi:
        a -= 2.0 * math.pi
    while a <= -math.pi:
        a += 2.0 * math.pi
    return a


@njit(cache=True, error_model="numpy")
def _mag_yaw(roll, pitch, mx, my, mz, decl):
    """Heading of the body x axis from the FRD field de-tilted by (roll, pitch): decl - atan2(m_h,y, m_h,x)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    # m_h = Ry(pitch) Rx(roll) m_b, rows 0 and 1.
    hx = cp * mx + sp * sr * my + sp * cr * mz
    hy = cr * my - sr * mz
    return _wrap(decl - math.atan2(hy, hx)), math.sqrt(hx * hx + hy * hy)


# ------------------------------------------------------------------ filter pieces
@njit(cache=True, error_model="numpy")
def _propagate_into(x, gyr, acc, dt, g, R):
    """The nominal state's strapdown step (module docstring) with one IMU sample; R (3 x 3) receives
    the new attitude's rotation matrix. Returns the bias-corrected specific force (fx, fy, fz).

    Why scalars and a caller's R: the output predictor runs this ~28 times a step, and the small
    arrays of _qexp / _qmul / _rot (five allocations a call) cost 5 us a step. The arithmetic is
    _qexp_parts, _qmul_parts, _qnormalize and _rot's, so the results are the same bits.
    """
    vx, vy, vz = (gyr[0] - x[X_BG]) * dt, (gyr[1] - x[X_BG + 1]) * dt, (gyr[2] - x[X_BG + 2]) * dt
    d0, d1, d2, d3 = _qexp_parts(vx, vy, vz)
    q0, q1, q2, q3 = _qmul_parts(x[X_Q], x[X_Q + 1], x[X_Q + 2], x[X_Q + 3], d0, d1, d2, d3)
    n = math.sqrt(q0 ** 2 + q1 ** 2 + q2 ** 2 + q3 ** 2)  # _qnormalize
    q0, q1, q2, q3 = q0 / n, q1 / n, q2 / n, q3 / n
    x[X_Q], x[X_Q + 1], x[X_Q + 2], x[X_Q + 3] = q0, q1, q2, q3
    rotation_from_quaternion(q0, q1, q2, q3, R)
    fx, fy, fz = acc[0] - x[X_BA], acc[1] - x[X_BA + 1], acc[2] - x[X_BA + 2]
    for i in range(3):
        a = R[i, 0] * fx + R[i, 1] * fy + R[i, 2] * fz + (g if i == 2 else 0.0)
        x[X_P + i] += x[X_V + i] * dt + 0.5 * a * dt * dt
        x[X_V + i] += a * dt
    return fx, fy, fz


@njit(cache=True, error_model="numpy")
def _predict(x, P, gyr, acc, dt, prm, g, work, R):
    """Nominal step and covariance P <- F P F^T + Q, F = I + G with the sparse G of the module docstring.

    F P F^T is formed as M = P + G P, then M + M G^T: G has 27 non-zeros, so this costs ~1,000
    multiply-adds against ~11,700 for the two dense 18 x 18 products. work (2 x 18 x 18) holds M and
    the result before it is copied into P; R (3 x 3) receives the new attitude's rotation matrix.
    """
    fx, fy, fz = _propagate_into(x, gyr, acc, dt, g, R)
    a0 = R[0, 0] * fx + R[0, 1] * fy + R[0, 2] * fz
    a1 = R[1, 0] * fx + R[1, 1] * fy + R[1, 2] * fz
    a2 = R[2, 0] * fx + R[2, 1] * fy + R[2, 2] * fz
    # -[a]x dt: the velocity error's dependence on the attitude error.
    S = np.zeros((3, 3))
    S[0, 1], S[0, 2] = a2 * dt, -a1 * dt
    S[1, 0], S[1, 2] = -a2 * dt, a0 * dt
    S[2, 0], S[2, 1] = a1 * dt, -a0 * dt
    Rd = R * dt
    M = work[0]
    M[:, :] = P
    for c in range(E_SIZE):
        for i in range(3):
            th = 0.0
            v = 0.0
            for j in range(3):
                th -= Rd[i, j] * P[E_BG + j, c]
                v += S[i, j] * P[E_TH + j, c] - Rd[i, j] * P[E_BA + j, c]
            M[E_TH + i, c] += th
            M[E_V + i, c] += v
            M[E_P + i, c] += dt * P[E_V + i, c]
    Pn = work[1]
    Pn[:, :] = M
    for r in range(E_SIZE):
        for i in range(3):
            th = 0.0
            v = 0.0
            for j in range(3):
                th -= Rd[i, j] * M[r, E_BG + j]
                v += S[i, j] * M[r, E_TH + j] - Rd[i, j] * M[r, E_BA + j]
            Pn[r, E_TH + i] += th
            Pn[r, E_V + i] += v
            Pn[r, E_P + i] += dt * M[r, E_V + i]
    k = PX4_DT_EKF * dt  # variance per step = sigma^2 * dt_ekf * dt (PX4's rate, see module docstring)
    qth = prm[P_GYR_NOISE] ** 2 * k
    qv = prm[P_ACC_NOISE] ** 2 * k
    qbg = prm[P_GYR_B_NOISE] ** 2 * k
    qba = prm[P_ACC_B_NOISE] ** 2 * k
    for i in range(3):
        Pn[E_TH + i, E_TH + i] += qth
        Pn[E_V + i, E_V + i] += qv
        Pn[E_BG + i, E_BG + i] += qbg
        Pn[E_BA + i, E_BA + i] += qba
    Pn[E_BB, E_BB] += BARO_OFFSET_NSD**2 * dt
    qw = prm[P_WIND_NSD] ** 2 * dt  # EKF2_WIND_NSD: a random walk, (m/s^2)/sqrt(Hz)
    Pn[E_W, E_W] += qw
    Pn[E_W + 1, E_W + 1] += qw
    # Symmetry against round-off; variances never negative.
    for i in range(E_SIZE):
        for j in range(i + 1, E_SIZE):
            m = 0.5 * (Pn[i, j] + Pn[j, i])
            Pn[i, j] = m
            Pn[j, i] = m
        if Pn[i, i] < 1e-12:
            Pn[i, i] = 1e-12
    P[:, :] = Pn


@njit(cache=True, error_model="numpy")
def _inject(x, ph, s, innov):
    """Add the error-state correction dx = (ph / s) innov (a scalar update's gain times its innovation)
    to the nominal state (attitude: left, NED-frame rotation).

    dx is formed element by element where it is used, in _fuse's order (k = ph / s, then k innov), and
    the quaternion through _qexp_parts, _qmul_parts and _qnormalize's arithmetic: the same bits as with
    the arrays, without the five a fusion used to allocate.
    """
    d0, d1, d2, d3 = _qexp_parts((ph[E_TH] / s) * innov, (ph[E_TH + 1] / s) * innov, (ph[E_TH + 2] / s) * innov)
    q0, q1, q2, q3 = _qmul_parts(d0, d1, d2, d3, x[X_Q], x[X_Q + 1], x[X_Q + 2], x[X_Q + 3])
    n = math.sqrt(q0 ** 2 + q1 ** 2 + q2 ** 2 + q3 ** 2)  # _qnormalize
    x[X_Q], x[X_Q + 1], x[X_Q + 2], x[X_Q + 3] = q0 / n, q1 / n, q2 / n, q3 / n
    for i in range(3):
        x[X_V + i] += (ph[E_V + i] / s) * innov
        x[X_P + i] += (ph[E_P + i] / s) * innov
        x[X_BG + i] += (ph[E_BG + i] / s) * innov
        x[X_BA + i] += (ph[E_BA + i] / s) * innov
    x[X_BB] += (ph[E_BB] / s) * innov
    x[X_W] += (ph[E_W] / s) * innov
    x[X_W + 1] += (ph[E_W + 1] / s) * innov


@njit(cache=True, error_model="numpy")
def _fuse(x, P, h, innov, r):
    """One scalar update: measurement row h (16), innovation = measured - predicted, variance r."""
    ph = P @ h
    s = h @ ph + r
    if not (s > 0.0):
        return
    _inject(x, ph, s, innov)
    for i in range(E_SIZE):
        k = ph[i] / s  # the gain
        for j in range(E_SIZE):
            P[i, j] -= k * ph[j]
    for i in range(E_SIZE):
        if P[i, i] < 1e-12:
            P[i, i] = 1e-12


@njit(cache=True, error_model="numpy")
def _ratio(innov, s, gate):
    """|innovation| / (gate sigma)."""
    return abs(innov) / (gate * math.sqrt(s)) if s > 0.0 else 1e9


@njit(cache=True, error_model="numpy")
def _lp(st, i, value, dt):
    a = min(1.0, dt / RATIO_TAU_S)
    st[i] += a * (value - st[i])


@njit(cache=True, error_model="numpy")
def _reset_yaw(x, P, yaw, var):
    roll, pitch, _ = _euler(_rot(x[X_Q:X_Q + 4]))
    x[X_Q:X_Q + 4] = _q_from_euler(roll, pitch, yaw)
    for i in range(E_SIZE):
        P[E_TH + 2, i] = 0.0
        P[i, E_TH + 2] = 0.0
    P[E_TH + 2, E_TH + 2] = var


@njit(cache=True, error_model="numpy")
def _reset_block(P, first, n, var):
    """Decorrelate error-state rows first..first+n and give them variance var."""
    for i in range(first, first + n):
        for j in range(E_SIZE):
            P[i, j] = 0.0
            P[j, i] = 0.0
        P[i, i] = var


@njit(cache=True, error_model="numpy")
def _fuse_baro(x, P, st, prm, palt):
    if st[S_BARO_INIT] == 0.0:
        x[X_BB] = palt + x[X_P + 2]  # the offset that makes the present height the baro height
        st[S_BARO_INIT] = 1.0
    h = np.zeros(E_SIZE)
    h[E_P + 2] = -1.0
    h[E_BB] = 1.0
    innov = palt - (-x[X_P + 2] + x[X_BB])
    r = prm[P_BARO_NOISE] ** 2
    s = P[E_P + 2, E_P + 2] + P[E_BB, E_BB] - 2.0 * P[E_P + 2, E_BB] + r
    ratio = _ratio(innov, s, prm[P_BARO_GATE])
    st[S_R_HGT] = ratio
    if ratio < 1.0:
        _fuse(x, P, h, innov, r)
        st[S_T_BARO] = st[S_T_H]


@njit(cache=True, error_model="numpy")
def _fuse_mag(x, P, st, prm, mx, my, mz):
    """Heading fusion, or the heading alignment if the heading is not aligned yet. Returns event bits."""
    R = _rot(x[X_Q:X_Q + 4])
    roll, pitch, yaw = _euler(R)
    yaw_m, strength = _mag_yaw(roll, pitch, mx, my, mz, st[S_DECL])
    if not (strength > 1e-3):
        return 0
    r = prm[P_HEAD_NOISE] ** 2
    if st[S_YAW] == 0.0:
        _reset_yaw(x, P, yaw_m, r)
        st[S_YAW] = 1.0
        st[S_T_MAG] = st[S_T_H]
        return EV_YAW_ALIGNED
    hh = R[0, 0] ** 2 + R[1, 0] ** 2
    h = np.zeros(E_SIZE)
    h[E_TH + 0] = -R[0, 0] * R[2, 0] / hh  # d yaw / d theta (module derivation: dR = [d_theta]x R)
    h[E_TH + 1] = -R[1, 0] * R[2, 0] / hh
    h[E_TH + 2] = 1.0
    innov = _wrap(yaw_m - yaw)
    s = h @ (P @ h) + r
    ratio = _ratio(innov, s, prm[P_HDG_GATE])
    st[S_R_MAG] = ratio
    if ratio < 1.0:
        _fuse(x, P, h, innov, r)
        st[S_T_MAG] = st[S_T_H]
    return 0


@njit(cache=True, error_model="numpy")
def _drag_row(x, k, i, h):
    """Drag prediction along body axis i (0 x, 1 y) and its measurement row h (see _fuse_drag)."""
    R = _rot(x[X_Q:X_Q + 4])
    u0, u1, u2 = x[X_V] - x[X_W], x[X_V + 1] - x[X_W + 1], x[X_V + 2]
    b0, b1, b2 = R[0, i], R[1, i], R[2, i]  # row i of R^T
    h[:] = 0.0
    h[E_TH + 0] = -k * (b1 * u2 - b2 * u1)  # -k (row i of R^T [u]x)
    h[E_TH + 1] = -k * (b2 * u0 - b0 * u2)
    h[E_TH + 2] = -k * (b0 * u1 - b1 * u0)
    h[E_V + 0], h[E_V + 1], h[E_V + 2] = -k * b0, -k * b1, -k * b2
    h[E_W + 0], h[E_W + 1] = k * b0, k * b1
    h[E_BA + i] = 1.0
    return -k * (b0 * u0 + b1 * u1 + b2 * u2) + x[X_BA + i]


@njit(cache=True, error_model="numpy")
def _fuse_drag(x, P, st, prm, ax, ay):
    """Multirotor momentum drag (PX4's EKF2_DRAG_CTRL with EKF2_MCOEF; ArduPilot's EK3_DRAG_MCOEF).

    Thrust is along body z, so the specific force along body x and y is the air's push on the rotors:
    f_xy = -mcoef (R^T (v - w))_xy + b_a,xy, w = (w_n, w_e, 0) the wind (the model's drag, Luukkonen
    Eq. 21, is this with mcoef = A/m). (ax, ay) is the measured force averaged over DRAG_PERIOD_S.
    It makes the velocity relative to the air observable: without GNSS it bounds the velocity (so the
    tilt and the gyro bias stay observable, and the dead-reckoned position drifts with the wind
    estimate's error instead of a double integral of the tilt error); with GNSS it estimates the wind
    and separates the horizontal accelerometer bias from the tilt, which hover alone cannot.
    Linearised about the estimate: v_body = R^T u + R^T [u]x d_theta (u = v - w, R_true = (I + [d_theta]x) R).
    """
    k = prm[P_MCOEF]
    r = prm[P_DRAG_NOISE]  # a variance, (m/s^2)^2, as PX4's EKF2_DRAG_NOISE
    h = np.zeros(E_SIZE)
    worst = 0.0
    for i in range(2):
        pred = _drag_row(x, k, i, h)
        worst = max(worst, _ratio((ax if i == 0 else ay) - pred, h @ (P @ h) + r, DRAG_GATE))
    st[S_R_DRAG] = worst
    if worst < 1.0:
        for i in range(2):
            pred = _drag_row(x, k, i, h)
            _fuse(x, P, h, (ax if i == 0 else ay) - pred, r)
        st[S_T_DRAG] = st[S_T_H]
    elif st[S_T_H] - st[S_T_DRAG] > DRAG_RESET_S * 1e6:
        # The air velocity the drag says (body z kept from the estimate), the wind that makes it so.
        R = _rot(x[X_Q:X_Q + 4])
        u0, u1, u2 = x[X_V] - x[X_W], x[X_V + 1] - x[X_W + 1], x[X_V + 2]
        vb0 = -(ax - x[X_BA]) / k
        vb1 = -(ay - x[X_BA + 1]) / k
        vb2 = R[0, 2] * u0 + R[1, 2] * u1 + R[2, 2] * u2
        for j in range(2):
            x[X_W + j] = x[X_V + j] - (R[j, 0] * vb0 + R[j, 1] * vb1 + R[j, 2] * vb2)
        _reset_block(P, E_W, 2, WIND_INIT_SD**2)
        st[S_T_DRAG] = st[S_T_H]


@njit(cache=True, error_model="numpy")
def _fuse_fake_pos(x, P, st, prm):
    """Constant-position pseudo-measurement while no horizontal aiding (PX4's fake position)."""
    noise = prm[P_NOAID_NOISE] if st[S_EVER_GPS] != 0.0 else 0.5
    r = noise * noise
    for i in range(2):
        h = np.zeros(E_SIZE)
        h[E_P + i] = 1.0
        target = st[S_FAKE_N] if i == 0 else st[S_FAKE_E]
        _fuse(x, P, h, target - x[X_P + i], r)


@njit(cache=True, error_model="numpy")
def _abandon_attitude(st):
    """The IMU is lost (no fresh gyro or accelerometer sample for IMU_HOLD_S): start a re-alignment.

    Nothing integrated since the loss (nor the held or garbage samples before it) can be trusted, and
    a filter predicting on nothing has no attitude; so, as at boot, it re-aligns from the specific
    force and field averaged over ALIGN_S once the IMU delivers again, keeping what the outage did not
    touch: the sensor biases and the baro offset (see _align). GNSS fusion restarts with a reset onto
    GNSS (position and velocity were integrated on the same samples). Returns EV_IMU_LOST.
    """
    st[S_TILT] = 0.0
    st[S_YAW] = 0.0
    st[S_REALIGN] = 1.0
    st[S_T_FIRST] = -1.0
    st[S_LP_N] = 0.0
    st[S_MAG_N] = 0.0
    st[S_BARO_N] = 0.0
    for i in range(3):
        st[S_LP_ACC + i] = 0.0
        st[S_LP_MAG + i] = 0.0
    st[S_LP_PALT] = 0.0
    st[S_COUNT] = 0.0  # the buffered samples are the suspect ones
    st[S_GPS_ON] = 0.0
    st[S_FAKE_ON] = 0.0
    st[S_DRAG_X] = st[S_DRAG_Y] = st[S_DRAG_N] = st[S_DRAG_DT] = 0.0
    return EV_IMU_LOST


@njit(cache=True, error_model="numpy")
def _align(x, P, st, prm):
    """Tilt from the averaged specific force, heading from the averaged field (if any), zero motion.

    A re-alignment after an IMU loss (S_REALIGN) keeps the biases, the baro offset and their covariance
    (the sensors are the same units; a gyro bias learnt over minutes is worth keeping) and the height
    the baro gives with that offset.
    """
    realign = st[S_REALIGN] != 0.0
    keep_pos = x[X_P:X_P + 2].copy()
    keep_x = x[X_BG:X_SIZE].copy()
    keep_p = P[E_BG:E_SIZE, E_BG:E_SIZE].copy()
    fx, fy, fz = st[S_LP_ACC], st[S_LP_ACC + 1], st[S_LP_ACC + 2]
    if realign:  # the kept accelerometer bias and the tilt were learnt together: level with it removed
        fx, fy, fz = fx - x[X_BA], fy - x[X_BA + 1], fz - x[X_BA + 2]
    roll = math.atan2(-fy, -fz)
    pitch = math.atan2(fx, math.sqrt(fy * fy + fz * fz))
    yaw = 0.0
    ev = EV_TILT_ALIGNED
    have_mag = st[S_MAG_N] > 0.0
    if have_mag:
        yaw, strength = _mag_yaw(roll, pitch, st[S_LP_MAG], st[S_LP_MAG + 1], st[S_LP_MAG + 2], st[S_DECL])
        have_mag = strength > 1e-3
    x[:] = 0.0
    x[X_Q:X_Q + 4] = _q_from_euler(roll, pitch, yaw)
    P[:, :] = 0.0
    for i in range(3):
        P[E_TH + i, E_TH + i] = prm[P_ANGERR_INIT] ** 2
        P[E_V + i, E_V + i] = 0.5**2  # at rest, within PX4's initial velocity uncertainty
        P[E_P + i, E_P + i] = 0.5**2
        P[E_BG + i, E_BG + i] = prm[P_GBIAS_INIT] ** 2
        P[E_BA + i, E_BA + i] = prm[P_ABIAS_INIT] ** 2
    P[E_P + 2, E_P + 2] = 0.1**2  # the height at boot is 0 by definition (the baro offset absorbs it)
    # The offset is the averaged boot pressure altitude (height 0 by definition): known to a decimetre.
    P[E_BB, E_BB] = 0.1**2
    P[E_W, E_W] = P[E_W + 1, E_W + 1] = WIND_INIT_SD**2
    if realign:
        x[X_P:X_P + 2] = keep_pos  # the last estimate: better than home until GNSS resets it
        for i in range(2):
            P[E_P + i, E_P + i] = prm[P_NOAID_NOISE] ** 2
        x[X_BG:X_SIZE] = keep_x
        P[E_BG:E_SIZE, E_BG:E_SIZE] = keep_p
        if st[S_BARO_N] > 0.0 and st[S_BARO_INIT] != 0.0:
            x[X_P + 2] = x[X_BB] - st[S_LP_PALT]  # h = -p_d + b_b
            P[E_P + 2, E_P + 2] = prm[P_BARO_NOISE] ** 2
        st[S_REALIGN] = 0.0
    elif st[S_BARO_N] > 0.0:
        x[X_BB] = st[S_LP_PALT]
        st[S_BARO_INIT] = 1.0
    st[S_TILT] = 1.0
    if have_mag:
        P[E_TH + 2, E_TH + 2] = prm[P_HEAD_NOISE] ** 2
        st[S_YAW] = 1.0
        ev |= EV_YAW_ALIGNED
    else:
        P[E_TH + 2, E_TH + 2] = math.pi**2
    return ev


@njit(cache=True, error_model="numpy")
def _fuse_gps(x, P, st, prm, gps):
    """GNSS checks, start, gated position/velocity/height fusion and the time-out resets at the horizon."""
    ev = 0
    th = st[S_T_H]
    ctrl = int(prm[P_GPS_CTRL])
    fix, eph, epv, sats = gps[GPS_FIX], gps[GPS_EPH], gps[GPS_EPV], gps[GPS_SATS]
    lat, lon, alt = gps[GPS_LAT], gps[GPS_LON], gps[GPS_ALT]
    ok = (fix >= 3.0 and eph <= prm[P_REQ_EPH] and epv <= prm[P_REQ_EPV] and sats >= prm[P_REQ_NSATS]
          and math.isfinite(lat) and math.isfinite(lon) and math.isfinite(alt) and st[S_HOME] != 0.0)  # fmt: skip
    for i in range(3):
        ok = ok and math.isfinite(gps[GPS_VEL_NED + i])
    st[S_GPS_OK_NOW] = 1.0 if ok else 0.0
    if not ok:
        st[S_T_PASS] = -1.0
        return ev
    st[S_T_GPS] = th
    if st[S_T_PASS] < 0.0:
        st[S_T_PASS] = th
    healthy = th - st[S_T_PASS] >= prm[P_REQ_GPS_H] * 1e6
    meas = np.empty(3)
    meas[0] = (lat - st[S_LAT0]) * st[S_SCALE_N]
    meas[1] = _wrap((lon - st[S_LON0]) * math.pi / 180.0) * 180.0 / math.pi * st[S_SCALE_E]
    meas[2] = -(alt - st[S_ALT0])
    vel = gps[GPS_VEL_NED:GPS_VEL_NED + 3]
    pos_noise = max(eph, prm[P_GPS_P_NOISE])
    r_pos = pos_noise * pos_noise
    r_hgt = max(epv, 1.5 * prm[P_GPS_P_NOISE]) ** 2
    r_vel = prm[P_GPS_V_NOISE] ** 2

    if st[S_GPS_ON] == 0.0:
        if healthy and st[S_TILT] != 0.0 and st[S_YAW] != 0.0:
            # Start: position and velocity onto GNSS (PX4 resets when it starts from an unaided filter).
            for i in range(2):
                x[X_P + i] = meas[i]
            for i in range(3):
                x[X_V + i] = vel[i]
            _reset_block(P, E_P, 2, r_pos)
            _reset_block(P, E_V, 3, r_vel)
            st[S_GPS_ON] = 1.0
            st[S_EVER_GPS] = 1.0
            st[S_T_POS] = th
            st[S_T_VEL] = th
            st[S_VEL_CONT] = 1.0
            st[S_FAKE_ON] = 0.0
            ev |= EV_GPS_START
        return ev

    # Velocity, all three axes gated together.
    if ctrl & 4:
        rv = 0.0
        innov = np.empty(3)
        for i in range(3):
            innov[i] = vel[i] - x[X_V + i]
            rr = r_vel * (2.25 if i == 2 else 1.0)
            rv = max(rv, _ratio(innov[i], P[E_V + i, E_V + i] + rr, prm[P_GPS_V_GATE]))
        st[S_R_VEL] = rv
        if th - st[S_T_VEL] > DEAD_RECKONING_S * 1e6:
            st[S_VEL_CONT] = 0.0  # a gap in velocity aiding: the long position time-out no longer applies
        if rv < 1.0:
            for i in range(3):
                h = np.zeros(E_SIZE)
                h[E_V + i] = 1.0
                _fuse(x, P, h, vel[i] - x[X_V + i], r_vel * (2.25 if i == 2 else 1.0))
            st[S_T_VEL] = th
        elif th - st[S_T_VEL] > prm[P_GPS_RST] * 1e6:
            for i in range(3):
                x[X_V + i] = vel[i]
            _reset_block(P, E_V, 3, r_vel)
            st[S_T_VEL] = th
            ev |= EV_VEL_RESET

    # Horizontal position, N and E gated together.
    if ctrl & 1:
        rp = 0.0
        for i in range(2):
            rp = max(rp, _ratio(meas[i] - x[X_P + i], P[E_P + i, E_P + i] + r_pos, prm[P_GPS_P_GATE]))
        st[S_R_POS] = rp
        if rp < 1.0:
            for i in range(2):
                h = np.zeros(E_SIZE)
                h[E_P + i] = 1.0
                _fuse(x, P, h, meas[i] - x[X_P + i], r_pos)
            st[S_T_POS] = th
            st[S_VEL_CONT] = 1.0
            if st[S_REJECT] != 0.0:
                st[S_REJECT] = 0.0
                ev |= EV_GPS_GLITCH_END
        else:
            if st[S_REJECT] == 0.0 and th - st[S_T_POS] < prm[P_NOAID_TOUT] * 1e6:
                ev |= EV_GPS_GLITCH
            st[S_REJECT] = 1.0
            timeout = prm[P_GPS_RST_V] if st[S_VEL_CONT] != 0.0 else prm[P_GPS_RST]
            if th - st[S_T_POS] > timeout * 1e6:
                for i in range(2):
                    x[X_P + i] = meas[i]
                _reset_block(P, E_P, 2, r_pos)
                st[S_T_POS] = th
                st[S_REJECT] = 0.0
                st[S_VEL_CONT] = 1.0
                st[S_RESETS] += 1.0
                ev |= EV_POS_RESET

    # Height: only while the baro (the height reference) is not being fused. As PX4 with EKF2_HGT_REF =
    # baro, whose other height sources get their own bias estimator and so never move the height: GNSS
    # height errors are correlated over tens of seconds, and fusing them as white noise pulled the
    # baro offset by the walk's mean (measured 0.17 m against a 0.2 m GNSS vertical walk).
    if ctrl & 2 and th - st[S_T_BARO] > DEAD_RECKONING_S * 1e6:
        h = np.zeros(E_SIZE)
        h[E_P + 2] = 1.0
        innov_h = meas[2] - x[X_P + 2]
        if _ratio(innov_h, P[E_P + 2, E_P + 2] + r_hgt, prm[P_BARO_GATE]) < 1.0:
            _fuse(x, P, h, innov_h, r_hgt)
            st[S_T_HGT] = th
    return ev


@njit(cache=True, error_model="numpy")
def kernel_step(ws, sensors, gps, has_gps, t_us, out):
    """One control period (see the module docstring) on the filter's workspace ws (W_* layout): the output
    vector into ``out`` (OUT_SIZE); returns the event bits.

    The caller gives ``out`` (a new array each step: the Estimate's vectors are views of it) so that no
    array is boxed on the way back (~0.5 us). Output: [0:3] position, [3:6] velocity, [6:9] acceleration, all in the model frame (x N, y W, z up),
    [9:12] Euler angles (phi, theta, psi), [12:15] body rates (model body axes), [15:19] q body FRD -> NED.
    """
    x, P, buf, st, prm, work, xo, R = workspace_views(ws)
    ev = 0
    g = st[S_G]
    fields = int(sensors[SENSOR_FIELDS])
    if (fields & FIELD_ACC) == FIELD_ACC and math.isfinite(sensors[SENSOR_ACC] + sensors[SENSOR_ACC + 1]
                                                       + sensors[SENSOR_ACC + 2]):
        st[S_ACC:S_ACC + 3] = sensors[SENSOR_ACC:SENSOR_ACC + 3]
        st[S_HAVE_ACC] = 1.0
        st[S_T_ACC_NEW] = t_us
    if (fields & FIELD_GYRO) == FIELD_GYRO and math.isfinite(sensors[SENSOR_GYRO] + sensors[SENSOR_GYRO + 1]
                                                         + sensors[SENSOR_GYRO + 2]):
        st[S_GYR:S_GYR + 3] = sensors[SENSOR_GYRO:SENSOR_GYRO + 3]
        st[S_HAVE_GYR] = 1.0
        st[S_T_GYR_NEW] = t_us
    mag_ok = (fields & FIELD_MAG) == FIELD_MAG and math.isfinite(sensors[SENSOR_MAG] + sensors[SENSOR_MAG + 1] + sensors[SENSOR_MAG + 2])
    baro_ok = (fields & FIELD_PALT) != 0 and math.isfinite(sensors[SENSOR_PALT])
    dt = 0.004 if st[S_T_PREV] < 0.0 else (t_us - st[S_T_PREV]) * 1e-6
    dt = min(0.05, max(1e-4, dt))
    st[S_T_PREV] = t_us
    hold_us = IMU_HOLD_S * 1e6
    imu_ok = (st[S_HAVE_ACC] != 0.0 and st[S_HAVE_GYR] != 0.0 and t_us - st[S_T_ACC_NEW] <= hold_us
              and t_us - st[S_T_GYR_NEW] <= hold_us)  # fmt: skip
    if not imu_ok and st[S_TILT] != 0.0:
        ev |= _abandon_attitude(st)

    # Averages for the alignment (running means from the first sample until aligned).
    if st[S_TILT] == 0.0 and imu_ok:
        if st[S_T_FIRST] < 0.0:
            st[S_T_FIRST] = t_us
        st[S_LP_N] += 1.0
        a = 1.0 / st[S_LP_N]
        for i in range(3):
            st[S_LP_ACC + i] += a * (st[S_ACC + i] - st[S_LP_ACC + i])
        if mag_ok:
            st[S_MAG_N] += 1.0
            for i in range(3):
                st[S_LP_MAG + i] += (sensors[SENSOR_MAG + i] - st[S_LP_MAG + i]) / st[S_MAG_N]
        if baro_ok:
            st[S_BARO_N] += 1.0
            st[S_LP_PALT] += (sensors[SENSOR_PALT] - st[S_LP_PALT]) / st[S_BARO_N]

    # Push this period's samples.
    if imu_ok:
        cnt = int(st[S_COUNT])
        if cnt >= BUF_CAP:  # cannot happen within the parameter ranges; drop the oldest rather than fail
            st[S_HEAD] = (st[S_HEAD] + 1) % BUF_CAP
            cnt -= 1
        slot = int((st[S_HEAD] + cnt) % BUF_CAP)
        e = buf[slot]
        e[B_T] = t_us
        e[B_DT] = dt
        e[B_ACC:B_ACC + 3] = st[S_ACC:S_ACC + 3]
        e[B_GYR:B_GYR + 3] = st[S_GYR:S_GYR + 3]
        e[B_MAG:B_MAG + 3] = sensors[SENSOR_MAG:SENSOR_MAG + 3]
        e[B_MAGOK] = 1.0 if mag_ok else 0.0
        e[B_PALT] = sensors[SENSOR_PALT]
        e[B_BAROK] = 1.0 if baro_ok else 0.0
        st[S_COUNT] = cnt + 1

    if st[S_TILT] == 0.0 and imu_ok and t_us - st[S_T_FIRST] >= ALIGN_S * 1e6:
        ev |= _align(x, P, st, prm)
        st[S_T_H] = t_us - prm[P_GPS_DELAY] * 1e6

    # Advance the fusion horizon.
    delay_us = prm[P_GPS_DELAY] * 1e6
    while st[S_COUNT] > 0:
        e = buf[int(st[S_HEAD])]
        if e[B_T] > t_us - delay_us + 0.5 * e[B_DT] * 1e6:
            break
        st[S_HEAD] = (st[S_HEAD] + 1) % BUF_CAP
        st[S_COUNT] -= 1
        if st[S_TILT] == 0.0:
            continue
        st[S_T_H] = e[B_T]
        _predict(x, P, e[B_GYR:B_GYR + 3], e[B_ACC:B_ACC + 3], e[B_DT], prm, g, work, R)
        if e[B_BAROK] != 0.0:
            _fuse_baro(x, P, st, prm, e[B_PALT])
            _lp(st, S_F_HGT, st[S_R_HGT], e[B_DT])
        if e[B_MAGOK] != 0.0:
            ev |= _fuse_mag(x, P, st, prm, e[B_MAG], e[B_MAG + 1], e[B_MAG + 2])
            _lp(st, S_F_MAG, st[S_R_MAG], e[B_DT])
        if prm[P_DRAG_CTRL] != 0.0 and prm[P_MCOEF] > 0.0:
            st[S_DRAG_X] += e[B_ACC]
            st[S_DRAG_Y] += e[B_ACC + 1]
            st[S_DRAG_N] += 1.0
            st[S_DRAG_DT] += e[B_DT]
            if st[S_DRAG_DT] >= DRAG_PERIOD_S - 1e-6:
                _fuse_drag(x, P, st, prm, st[S_DRAG_X] / st[S_DRAG_N], st[S_DRAG_Y] / st[S_DRAG_N])
                st[S_DRAG_X] = st[S_DRAG_Y] = st[S_DRAG_N] = st[S_DRAG_DT] = 0.0
        # Unaided: hold the position (constant-position pseudo-measurement).
        th = st[S_T_H]
        aided = st[S_GPS_ON] != 0.0 and th - max(st[S_T_POS], st[S_T_VEL]) <= prm[P_NOAID_TOUT] * 1e6
        if not aided:
            if st[S_FAKE_ON] == 0.0:
                st[S_FAKE_ON] = 1.0
                st[S_FAKE_N] = x[X_P]
                st[S_FAKE_E] = x[X_P + 1]
                st[S_T_FAKE] = -1e18
            if th - st[S_T_FAKE] >= FAKE_POS_PERIOD_S * 1e6:
                _fuse_fake_pos(x, P, st, prm)
                st[S_T_FAKE] = th
        else:
            st[S_FAKE_ON] = 0.0

    if has_gps and st[S_TILT] != 0.0:
        ev |= _fuse_gps(x, P, st, prm, gps)
        _lp(st, S_F_POS, st[S_R_POS], 1.0 / 5.0)
        _lp(st, S_F_VEL, st[S_R_VEL], 1.0 / 5.0)

    # Aiding states and their events.
    th = st[S_T_H]
    if st[S_TILT] != 0.0 and st[S_EVER_GPS] != 0.0:
        age = th - max(st[S_T_POS], st[S_T_VEL])
        dr = age > DEAD_RECKONING_S * 1e6
        valid = age <= prm[P_NOAID_TOUT] * 1e6
        if dr and st[S_DR] == 0.0:
            ev |= EV_DEAD_RECKONING
        if not dr and st[S_DR] != 0.0:
            ev |= EV_GPS_REGAINED
        if not valid and st[S_PVALID] != 0.0:
            ev |= EV_POS_INVALID
        st[S_DR] = 1.0 if dr else 0.0
        st[S_PVALID] = 1.0 if valid else 0.0
    eph = math.sqrt(P[E_P, E_P] + P[E_P + 1, E_P + 1])
    conv = (st[S_TILT] != 0.0 and st[S_YAW] != 0.0 and st[S_PVALID] != 0.0 and st[S_DR] == 0.0
            and st[S_F_POS] ** 2 < COM_ARM_EKF_POS and st[S_F_VEL] ** 2 < COM_ARM_EKF_VEL
            and st[S_F_HGT] ** 2 < COM_ARM_EKF_HGT and st[S_F_MAG] ** 2 < COM_ARM_EKF_YAW
            and eph < CONVERGED_EPH_M and st[S_REJECT] == 0.0)  # fmt: skip
    if conv and st[S_CONV] == 0.0:
        ev |= EV_CONVERGED
    if not conv and st[S_CONV] != 0.0:
        ev |= EV_CONVERGENCE_LOST
    st[S_CONV] = 1.0 if conv else 0.0

    # Output predictor: the horizon state re-integrated through the buffered samples to now.
    out[:] = 0.0
    if st[S_TILT] == 0.0:
        out[15] = 1.0
        return ev
    xo[:] = x
    n = int(st[S_COUNT])
    head = int(st[S_HEAD])
    for k in range(n):
        e = buf[(head + k) % BUF_CAP]
        _propagate_into(xo, e[B_GYR:B_GYR + 3], e[B_ACC:B_ACC + 3], e[B_DT], g, R)
    rotation_from_quaternion(xo[X_Q], xo[X_Q + 1], xo[X_Q + 2], xo[X_Q + 3], R)  # _rot, into the scratch
    roll, pitch, yaw = _euler(R)
    fx, fy, fz = st[S_ACC] - xo[X_BA], st[S_ACC + 1] - xo[X_BA + 1], st[S_ACC + 2] - xo[X_BA + 2]
    for i in range(3):
        c = 1.0 if i == 0 else -1.0  # NED -> model frame: diag(1, -1, -1)
        out[i] = c * xo[X_P + i]
        out[3 + i] = c * xo[X_V + i]
        out[6 + i] = c * (R[i, 0] * fx + R[i, 1] * fy + R[i, 2] * fz + (g if i == 2 else 0.0))
        out[12 + i] = c * (st[S_GYR + i] - xo[X_BG + i])
    out[9] = roll
    out[10] = -pitch
    out[11] = _wrap(-yaw)
    out[15:19] = xo[X_Q:X_Q + 4]
    return ev


@njit(cache=True, error_model="numpy")
def workspace_views(ws):
    """(x, P, buf, st, prm, work, xo, R): the views of the filter's workspace (W_* layout)."""
    return (ws[W_X:W_P], ws[W_P:W_BUF].reshape((E_SIZE, E_SIZE)), ws[W_BUF:W_ST].reshape((BUF_CAP, B_W)),
            ws[W_ST:W_PRM], ws[W_PRM:W_WORK], ws[W_WORK:W_XO].reshape((2, E_SIZE, E_SIZE)), ws[W_XO:W_R],
            ws[W_R:W_SIZE].reshape((3, 3)))  # fmt: skip


# ------------------------------------------------------------------ the estimator object
_EVENT_TEXT = (
    (EV_TILT_ALIGNED, MAV_SEVERITY_INFO, "EKF: tilt aligned"),
    (EV_YAW_ALIGNED, MAV_SEVERITY_INFO, "EKF: heading aligned (magnetometer)"),
    (EV_GPS_START, MAV_SEVERITY_INFO, "EKF: GPS checks passed, starting GPS fusion"),
    (EV_GPS_GLITCH, MAV_SEVERITY_WARNING, "EKF: GPS position rejected (glitch)"),
    (EV_GPS_GLITCH_END, MAV_SEVERITY_NOTICE, "EKF: GPS position accepted again"),
    (EV_VEL_RESET, MAV_SEVERITY_WARNING, "EKF: velocity reset onto GPS (fusion time-out)"),
    (EV_POS_RESET, MAV_SEVERITY_WARNING, "EKF: position reset onto GPS (fusion time-out)"),
    (EV_DEAD_RECKONING, MAV_SEVERITY_WARNING, "EKF: GPS lost, dead-reckoning"),
    (EV_GPS_REGAINED, MAV_SEVERITY_NOTICE, "EKF: GPS regained"),
    (EV_POS_INVALID, MAV_SEVERITY_CRITICAL, "EKF: no aiding for EKF2_NOAID_TOUT, position invalid"),
    (EV_CONVERGED, MAV_SEVERITY_INFO, "EKF: converged"),
    (EV_IMU_LOST, MAV_SEVERITY_WARNING, "EKF: IMU data lost, attitude abandoned (re-aligns when it is back)"),
)
"""What is announced. Convergence is a pre-arm quality, not a failure: losing it for a moment (the
jolt of a touchdown) is not news, so EV_CONVERGENCE_LOST has no text and "converged" is told once;
a vehicle that is not converged says so when it refuses to arm."""
_ONCE = EV_CONVERGED


def _declination_deg(home: GeoOrigin) -> float:
    """Declination at home from the World Magnetic Model (quadcore.geomag), deg."""
    return float(declination_deg(home.lat, home.lon, home.alt))


class Ekf:
    """The estimator the autopilot flies on: feed ``step`` every control period, read ``Estimate``s."""

    def __init__(self, params: EkfParams, vehicle_g: float = 9.81) -> None:
        self.workspace = np.zeros(W_SIZE)
        """x, P, the ring buffer, st, the parameters and scratch (W_* layout; ``workspace_views``): kernel_step's
        first argument, for a caller that runs the kernel inside its own compiled step (EstimateSource)
        and then calls ``finish``."""
        self._x, self._P, self._buf, self._st, self._prm = workspace_views(self.workspace)[:5]
        self._x[X_Q] = 1.0
        self._P[:, :] = np.eye(E_SIZE)
        st = self._st
        st[S_T_PREV] = -1.0
        st[S_T_FIRST] = -1.0
        st[S_T_PASS] = -1.0
        st[S_T_GPS] = -1e18
        st[S_G] = vehicle_g
        self._nogps = np.zeros(12)
        self.events: deque[tuple[int, str]] = deque(maxlen=64)
        """(MAV_SEVERITY, text) not drained yet, oldest first (read it to skip an empty drain)."""
        self._told = 0  # event bits of _ONCE already announced
        self._home: GeoOrigin | None = None
        self._q = np.array([1.0, 0.0, 0.0, 0.0])
        self._status: EstimatorStatus | None = None
        """status of the present step, built on demand (telemetry, pre-arm checks)."""
        self.set_params(params)

    # ------------------------------------------------------------------ configuration
    def set_params(self, params: EkfParams) -> None:
        """New tuning; takes effect at the next step (a changed delay moves the horizon)."""
        self._params = params
        self._prm[:] = params.as_array()
        self._status = None
        self._update_declination()

    def set_home(self, home: GeoOrigin) -> None:
        """The origin of the local NED frame (GPS_GLOBAL_ORIGIN). A moved origin shifts the state with it."""
        st = self._st
        lat0 = math.radians(home.lat)
        s2 = math.sin(lat0) ** 2
        m = _WGS84_A * (1.0 - _WGS84_E2) / (1.0 - _WGS84_E2 * s2) ** 1.5  # meridian radius of curvature
        nr = _WGS84_A / math.sqrt(1.0 - _WGS84_E2 * s2)  # prime-vertical radius of curvature
        if self._home is not None and home != self._home and st[S_TILT] != 0.0:
            shift = self._home.to_ned(home.lat, home.lon, home.alt)  # new origin in the old frame
            self._x[X_P:X_P + 3] -= shift
            st[S_FAKE_N] -= shift[0]
            st[S_FAKE_E] -= shift[1]
        self._home = home
        st[S_LAT0], st[S_LON0], st[S_ALT0] = home.lat, home.lon, home.alt
        st[S_SCALE_N] = math.radians(1.0) * (m + home.alt)
        st[S_SCALE_E] = math.radians(1.0) * (nr + home.alt) * math.cos(lat0)
        st[S_HOME] = 1.0
        self._status = None
        self._update_declination()

    def _update_declination(self) -> None:
        decl = self._params.mag_decl_deg
        if self._params.decl_type & 1 and self._home is not None:
            decl = _declination_deg(self._home)
        self._st[S_DECL] = math.radians(decl)

    @property
    def home(self) -> GeoOrigin | None:
        """The origin in use (None until set_home or the first GPS fix)."""
        return self._home

    @property
    def declination_deg(self) -> float:
        """The declination the heading fusion uses, deg."""
        return math.degrees(self._st[S_DECL])

    # ------------------------------------------------------------------ the step
    def step(self, t_us: int, sensors: np.ndarray, gps: np.ndarray | None) -> Estimate:
        """One control period: the sensor vector (SENSOR_* layout) and, when one arrived, a GPS vector."""
        if gps is None:
            g, has = self._nogps, False
        else:
            g, has = gps, True
            if self._home is None and gps[GPS_FIX] >= 3.0:
                self.set_home(GeoOrigin(float(gps[GPS_LAT]), float(gps[GPS_LON]), float(gps[GPS_ALT])))
        out = np.empty(OUT_SIZE)
        ev = kernel_step(self.workspace, sensors, g, has, float(t_us), out)
        return self.finish(t_us, out, ev)

    def finish(self, t_us: int, out: np.ndarray, ev: int) -> Estimate:
        """After kernel_step on ``arrays``: the events' texts and the Estimate of its output vector."""
        self._q = out[15:19]
        self._status = None
        if ev:
            for bit, severity, text in _EVENT_TEXT:
                if ev & bit and not bit & self._told:
                    self._told |= bit & _ONCE
                    if bit == EV_POS_RESET:
                        text = f"{text[:-1]}, {int(self._st[S_RESETS])} so far)"
                    self.events.append((severity, text))
        return _new_tuple(Estimate, (t_us * 1e-6, out[0:3], out[3:6], out[6:9], out[9:12], out[12:15], t_us))

    # ------------------------------------------------------------------ reports
    @property
    def test_ratios(self) -> tuple[float, float]:
        """Raw (unfiltered) test ratios of the newest magnetometer and barometer samples fused or
        rejected (>= 1: rejected by the gate; 0 before the first)."""
        st = self._st
        return st[S_R_MAG], st[S_R_HGT]

    @property
    def quaternion_view(self) -> np.ndarray:
        """quaternion_ned without the copy: a view of this step's output vector, which no step reuses
        (do not write into it)."""
        return self._q

    @property
    def quaternion_ned(self) -> np.ndarray:
        """Attitude now (output predictor), (w, x, y, z), body FRD -> NED: ATTITUDE_QUATERNION's q."""
        return self._q.copy()

    @property
    def gyro_bias(self) -> np.ndarray:
        """Estimated gyro bias, FRD, rad/s."""
        return self._x[X_BG:X_BG + 3].copy()

    @property
    def accel_bias(self) -> np.ndarray:
        """Estimated accelerometer bias, FRD, m/s^2."""
        return self._x[X_BA:X_BA + 3].copy()

    @property
    def wind_ne(self) -> np.ndarray:
        """Estimated horizontal wind (north, east), m/s: the drag fusion's (0 while it is off)."""
        return self._x[X_W:X_W + 2].copy()

    @property
    def baro_offset(self) -> float:
        """Estimated pressure altitude at height 0 of the local frame, m AMSL (home's altitude + baro error)."""
        return float(self._x[X_BB])

    @property
    def position_resets(self) -> int:
        """How many times the horizontal position was reset onto GPS after a fusion time-out."""
        return int(self._st[S_RESETS])

    @property
    def converged(self) -> bool:
        """status.converged without building the status."""
        return self._st[S_CONV] != 0.0

    @property
    def position_valid(self) -> bool:
        """status.position_valid without building the status."""
        return self._st[S_PVALID] != 0.0

    @property
    def status(self) -> EstimatorStatus:
        """The estimator's health now (see EstimatorStatus); built once per step, when first asked."""
        if self._status is None:
            self._status = self._build_status()
        return self._status

    def _build_status(self) -> EstimatorStatus:
        st, P = self._st, self._P
        tilt = st[S_TILT] != 0.0
        valid = st[S_PVALID] != 0.0
        dr = st[S_DR] != 0.0
        th = st[S_T_H]
        gps_fused = st[S_GPS_ON] != 0.0 and th - max(st[S_T_POS], st[S_T_VEL]) <= DEAD_RECKONING_S * 1e6
        flags = 0
        if tilt:
            flags |= ESTIMATOR_ATTITUDE
            if th - st[S_T_BARO] < 1e6 or gps_fused:
                flags |= ESTIMATOR_VELOCITY_VERT | ESTIMATOR_POS_VERT_ABS
        if valid:
            flags |= ESTIMATOR_VELOCITY_HORIZ | ESTIMATOR_POS_HORIZ_REL | ESTIMATOR_POS_HORIZ_ABS
        if st[S_FAKE_ON] != 0.0:
            flags |= ESTIMATOR_CONST_POS_MODE
        if tilt and st[S_YAW] != 0.0 and st[S_GPS_OK_NOW] != 0.0 and th - st[S_T_GPS] < 1e6:
            flags |= ESTIMATOR_PRED_POS_HORIZ_REL | ESTIMATOR_PRED_POS_HORIZ_ABS
        if st[S_REJECT] != 0.0:
            flags |= ESTIMATOR_GPS_GLITCH
        return EstimatorStatus(
            flags=flags, vel_ratio=float(st[S_F_VEL]), pos_horiz_ratio=float(st[S_F_POS]),
            pos_vert_ratio=float(st[S_F_HGT]), mag_ratio=float(st[S_F_MAG]),
            pos_horiz_accuracy=float(math.sqrt(P[E_P, E_P] + P[E_P + 1, E_P + 1])),
            pos_vert_accuracy=float(math.sqrt(P[E_P + 2, E_P + 2])),
            attitude_valid=bool(tilt), converged=bool(st[S_CONV] != 0.0), gps_fused=bool(gps_fused),
            position_valid=bool(valid), dead_reckoning=bool(dr),
        )  # fmt: skip

    def drain_events(self) -> list[tuple[int, str]]:
        """(MAV_SEVERITY, text) of what happened since the last call, oldest first, for STATUSTEXT."""
        out = list(self.events)
        self.events.clear()
        return out
