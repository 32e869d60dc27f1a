"""The simulator's truth of one control period: what the model's state says in MAVLink's frames.

Compiled pieces of the SITL's period (``sitl.period`` composes them): ``observe`` fills the TRUTH
vector (``quadcore.wire.sim_layout``) from the model's state and derivative, ``imu_over_period``
replaces its rate and specific force with an integrating IMU's view of the period that ended, and
``truth_of_period`` does both after the model's derivative (and adds the battery's load).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from quadcore.frames import rotation_from_quaternion
from quadcore.model import dynamics as dyn
from quadcore.model.equations import euler_from_rotation, rotation_matrix, w_eta
from quadcore.model.params import P_G
from quadcore.model.quadmodel import derivative_kernel
from quadcore.wire import sim_layout as L


@njit(cache=True, error_model="numpy")
def wrap_pi(a):
    """Angle wrapped to (-pi, pi] (as quadcore.frames.wrap_pi)."""
    a = np.fmod(a + math.pi, 2.0 * math.pi)  # numba has no math.fmod; np.fmod is the same C fmod
    if a <= 0.0:
        a += 2.0 * math.pi
    return a - math.pi


@njit(cache=True, error_model="numpy")
def observe(x, xdot, form, g, truth, eta, R):
    """The truth about state x (derivative xdot): fills truth (TRUTH_* layout), eta (the model's
    Euler angles, for the ground-truth log) and R (body -> model frame).

    Frames per docs/conventions.md: NED = (x, -y, -z) of the model frame, FRD = (x, -y, -z) of the
    body axes, (roll, pitch, yaw) = (phi, -theta, -psi). The specific force is R^T (xi_ddot + g e_z)
    in body axes: (0, 0, g) at rest, (0, 0, -g) in FRD, what an ideal accelerometer reads.
    The NED/FRD quaternion of a model-frame quaternion (w, x, y, z) is (w, x, -y, -z): the frame
    change is a half turn about x on both sides, R_ned = T R T with T = diag(1, -1, -1).
    """
    if form == 0:
        qw, qx, qy, qz = x[dyn.QQ], x[dyn.QQ + 1], x[dyn.QQ + 2], x[dyn.QQ + 3]
        rotation_from_quaternion(qw, qx, qy, qz, R)
        phi, theta, psi = euler_from_rotation(R)
        p, q, r = x[dyn.QNU], x[dyn.QNU + 1], x[dyn.QNU + 2]
        norm = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        truth[0], truth[1], truth[2], truth[3] = qw / norm, qx / norm, -qy / norm, -qz / norm
    else:
        phi, theta, psi = x[dyn.EETA], x[dyn.EETA + 1], x[dyn.EETA + 2]
        R[:, :] = rotation_matrix(phi, theta, psi)  # Eq. 3
        if form == 1:
            p, q, r = x[dyn.ERATE], x[dyn.ERATE + 1], x[dyn.ERATE + 2]
        else:
            nu = w_eta(phi, theta) @ x[dyn.ERATE : dyn.ERATE + 3]  # Eq. 4: the state holds eta_dot
            p, q, r = nu[0], nu[1], nu[2]
        # ZYX (yaw, pitch, roll) quaternion of the NED Euler angles (phi, -theta, -psi).
        cr, sr = math.cos(0.5 * phi), math.sin(0.5 * phi)
        cp, sp = math.cos(-0.5 * theta), math.sin(-0.5 * theta)
        cy, sy = math.cos(-0.5 * psi), math.sin(-0.5 * psi)
        truth[0] = cr * cp * cy + sr * sp * sy
        truth[1] = sr * cp * cy - cr * sp * sy
        truth[2] = cr * sp * cy + sr * cp * sy
        truth[3] = cr * cp * sy - sr * sp * cy
    a0, a1, a2 = xdot[3], xdot[4], xdot[5] + g
    truth[L.TRUTH_RATE] = p
    truth[L.TRUTH_RATE + 1] = -q
    truth[L.TRUTH_RATE + 2] = -r
    truth[L.TRUTH_EULER] = phi
    truth[L.TRUTH_EULER + 1] = -theta
    truth[L.TRUTH_EULER + 2] = wrap_pi(-psi)
    truth[L.TRUTH_POS] = x[0]
    truth[L.TRUTH_POS + 1] = -x[1]
    truth[L.TRUTH_POS + 2] = -x[2]
    truth[L.TRUTH_VEL] = x[3]
    truth[L.TRUTH_VEL + 1] = -x[4]
    truth[L.TRUTH_VEL + 2] = -x[5]
    truth[L.TRUTH_ACC] = xdot[3]
    truth[L.TRUTH_ACC + 1] = -xdot[4]
    truth[L.TRUTH_ACC + 2] = -xdot[5]
    truth[L.TRUTH_SF] = R[0, 0] * a0 + R[1, 0] * a1 + R[2, 0] * a2
    truth[L.TRUTH_SF + 1] = -(R[0, 1] * a0 + R[1, 1] * a1 + R[2, 1] * a2)
    truth[L.TRUTH_SF + 2] = -(R[0, 2] * a0 + R[1, 2] * a1 + R[2, 2] * a2)
    eta[0] = phi
    eta[1] = theta
    eta[2] = psi


@njit(cache=True, error_model="numpy")
def imu_over_period(prev, truth, period, g):
    """What an ideal integrating IMU reports for the period that just ended: mean rate and mean specific force.

    prev holds (q w, x, y, z, v n, e, d) at the start of the period and is updated to the end. The
    gyro's rate is the rotation from the start attitude to the end one over the period (its delta
    angle / T), the accelerometer's specific force the change of velocity over the period less
    gravity, in the body axes of the mid-period attitude (delta velocity / T). So the samples
    integrate to exactly the motion the model made, also across the ground's contact (which sets
    the vehicle level and at rest in one physics step): an instantaneous value would miss that
    impulse, and an estimator integrating it would be left with the tilt and velocity of before.
    """
    q0w, q0x, q0y, q0z = prev[0], prev[1], prev[2], prev[3]
    q1w, q1x, q1y, q1z = truth[0], truth[1], truth[2], truth[3]
    # delta = conj(q0) * q1: the rotation over the period in the start body axes (FRD).
    dw = q0w * q1w + q0x * q1x + q0y * q1y + q0z * q1z
    dx = q0w * q1x - q0x * q1w - q0y * q1z + q0z * q1y
    dy = q0w * q1y + q0x * q1z - q0y * q1w - q0z * q1x
    dz = q0w * q1z - q0x * q1y + q0y * q1x - q0z * q1w
    if dw < 0.0:  # the short way round
        dw, dx, dy, dz = -dw, -dx, -dy, -dz
    sn = math.sqrt(dx * dx + dy * dy + dz * dz)
    angle = 2.0 * math.atan2(sn, dw)
    if sn > 1e-15:
        ux, uy, uz = dx / sn, dy / sn, dz / sn
    else:
        ux, uy, uz = 0.0, 0.0, 0.0
    truth[L.TRUTH_RATE] = angle * ux / period
    truth[L.TRUTH_RATE + 1] = angle * uy / period
    truth[L.TRUTH_RATE + 2] = angle * uz / period
    # Mid-period attitude: q0 turned half way.
    hc, hs = math.cos(0.25 * angle), math.sin(0.25 * angle)
    hw, hx, hy, hz = hc, hs * ux, hs * uy, hs * uz
    mw = q0w * hw - q0x * hx - q0y * hy - q0z * hz
    mx = q0w * hx + q0x * hw + q0y * hz - q0z * hy
    my = q0w * hy - q0x * hz + q0y * hw + q0z * hx
    mz = q0w * hz + q0x * hy - q0y * hx + q0z * hw
    fn = (truth[L.TRUTH_VEL] - prev[4]) / period
    fe = (truth[L.TRUTH_VEL + 1] - prev[5]) / period
    fd = (truth[L.TRUTH_VEL + 2] - prev[6]) / period - g
    # R(m)^T f: NED to body FRD.
    truth[L.TRUTH_SF] = ((1.0 - 2.0 * (my * my + mz * mz)) * fn + 2.0 * (mx * my + mw * mz) * fe
                         + 2.0 * (mx * mz - mw * my) * fd)  # fmt: skip
    truth[L.TRUTH_SF + 1] = (2.0 * (mx * my - mw * mz) * fn + (1.0 - 2.0 * (mx * mx + mz * mz)) * fe
                             + 2.0 * (my * mz + mw * mx) * fd)  # fmt: skip
    truth[L.TRUTH_SF + 2] = (2.0 * (mx * mz + mw * my) * fn + 2.0 * (my * mz - mw * mx) * fe
                             + (1.0 - 2.0 * (mx * mx + my * my)) * fd)  # fmt: skip
    prev[0:4] = truth[0:4]
    prev[4:7] = truth[L.TRUTH_VEL : L.TRUTH_VEL + 3]


@njit(cache=True, error_model="numpy")
def truth_of_period(kind, x, w, p, env, flags, scratch, ground, xdot, truth, aux, R, period, integrate, load, off,
                     batt):  # fmt: skip
    """The period's TRUTH vector: the model's derivative, observe, then (integrate) the IMU's view
    of the period that ended.

    One compiled call per period instead of three (derivative, observation, integral): the model's
    arrays as QuadModel holds them (``derivative_kernel``'s arguments), xdot filled with dx/dt;
    aux: the model's Euler angles (3, for the ground-truth log) then the IMU's start of period
    (7, imu_over_period's prev); g is the plant's p[P_G]. ``integrate`` False (the first period,
    or the same instant again): the instantaneous values stand, and prev starts from them.

    The battery's load over the period just flown, unless off < 0 (no period flown): batt[0] +=
    sum_i |load_i|^3 over the rotors not failed off (bit i of off: rotor i + 1 draws nothing),
    batt[1] += 1 (see SimServer._battery_report). In here rather than in Python: a dozen float
    operations on numpy scalars were ~1 us a period.
    """
    if off >= 0:
        w0 = 0.0 if off & 1 else abs(load[0])
        w1 = 0.0 if off & 2 else abs(load[1])
        w2 = 0.0 if off & 4 else abs(load[2])
        w3 = 0.0 if off & 8 else abs(load[3])
        batt[0] += w0 * w0 * w0 + w1 * w1 * w1 + w2 * w2 * w2 + w3 * w3 * w3
        batt[1] += 1.0
    derivative_kernel(kind, x, w, p, env, flags, scratch, ground, xdot)
    g = p[P_G]
    prev = aux[3:10]
    observe(x, xdot, kind, g, truth, aux[0:3], R)
    if integrate:
        imu_over_period(prev, truth, period, g)
    else:
        prev[0:4] = truth[0:4]
        prev[4:7] = truth[L.TRUTH_VEL : L.TRUTH_VEL + 3]
