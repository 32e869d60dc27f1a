"""The simulator's control period in one compiled call: environment, plant, truth, sensors, framing.

``run_period`` composes the compiled pieces the simulator's owners already have, in the order
``SimServer`` ran them one Python call each: the environment's kernel (``sitl.environment``), the
injected motor failures, the model's RK4 steps (``quadcore.model.quadmodel``), the period's truth
(``sitl.truth``), the sensors' kernel (``sitl.sensors.suite``) and, on the periods without a GPS
fix or a battery report, the framing of the state datagram (``quadcore.wire.simlink``). The same
functions on the same arrays in the same order, so the results are bit for bit those of the
separate calls; what goes away is the Python between them (five crossings into compiled code, their
argument checks, method calls and attribute chains a period: in lockstep the two processes share
one core and every Python-level operation is paid about three times over in cache misses).

The Python parts of each owner stay with it and run around the kernel: ``Environment.begin_step``
(random block, timed events), ``SensorSuite.begin_period`` / ``end_period`` (random block, the GPS
fix), ``QuadModel.advanced`` (step count, errors).

The server's own per-period arrays are views of one float64 array (``A_*`` layout, ``arena``), so
that they cross into the kernel as one argument (each array argument costs ~60 ns to pass).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from quadcore.model import dynamics as dyn
from quadcore.model.quadmodel import R_W, _advance
from quadcore.wire import sim_layout as L
from quadcore.wire.simlink import _frame_period, _hil_frame, geodetic_constants
from quadcore.frames import GeoOrigin
from sitl.battery import clamp01
from sitl.environment import _env_step
from sitl.sensors.suite import BLOCK as SENSOR_BLOCK
from sitl.sensors.suite import _sample_kernel
from sitl.truth import truth_of_period

# The server's arena: rotor commands (rad/s; also the battery's load), TRUTH vector, truth_of_period's
# aux (model Euler angles, IMU start of period), body -> model rotation (3 x 3, row-major), the
# battery's accumulated load, the SENSOR vector, the model's derivative, the geodetic constants of
# home (simlink.geodetic_constants), and the zero GPS / BATT vectors framed when there is none.
A_W = 0
A_TRUTH = A_W + 4
A_AUX = A_TRUTH + L.TRUTH_SIZE
A_R = A_AUX + 10
A_BATT = A_R + 9
A_SENS = A_BATT + 2
A_XDOT = A_SENS + L.SENSOR_SIZE
A_GEO = A_XDOT + dyn.QUAT_STATE_SIZE  # room for the larger state (quaternion)
A_NO_GPS = A_GEO + 7
A_NO_BATT = A_NO_GPS + L.GPS_SIZE
A_SIZE = A_NO_BATT + L.BATT_SIZE

NOT_FINITE = -1
"""``run_period``'s result when the model's state became non-finite (nothing after the RK4 steps was done)."""

CMD_OTHER = 0
"""``rotor_commands``: the datagram is not the period's answer alone; nothing written (the general path)."""
CMD_ADVANCE = 1
"""``rotor_commands``: the period's commands are written, all four were in [0, 1]."""
CMD_CLIPPED = 2
"""``rotor_commands``: the period's commands are written, at least one was forced into [0, 1]."""

if dyn.QUAT_STATE_SIZE < dyn.EULER_STATE_SIZE:
    raise ImportError("sitl.period sizes the derivative's slot for the quaternion state, the larger one")


def arena(home: GeoOrigin) -> np.ndarray:
    """A zeroed A_* array for a vehicle at home (the geodetic constants filled in, R the identity)."""
    a = np.zeros(A_SIZE)
    a[A_GEO : A_GEO + 7] = geodetic_constants(home)
    a[A_R : A_R + 9] = np.eye(3).ravel()
    return a


@njit(cache=True, error_model="numpy")
def run_period(a, x, p, env_row, sens_k, integrate, off, time_usec, frame,
               kind, env, flags, dt, n, ground, rotors, stages, wrench, scratch, turb, env_noise, env_k, env_parts,
               sens_noise, sens_q, sens_st, ring, modes, stuck_valid, period, out, cell, ids):  # fmt: skip
    """One control period; returns the framed datagram's length (frame), 0 (not framed) or NOT_FINITE.

    First what changes from period to period, then what is fixed for the objects' life (the
    server passes that part as one tuple): a: the A_* arena; x, p, kind .. wrench: QuadModel's
    ``_advance`` inputs (the commands are a[A_W:]); scratch: its derivative buffer; env_row, turb ..
    env_parts: the environment's kernel inputs (env_row -1: no random numbers yet); sens_k,
    sens_noise .. stuck_valid: the sensors' (period index, arrays); period (s), integrate, off:
    ``truth_of_period``'s; time_usec, out, cell, ids: ``_frame_period``'s for the new state at
    time_usec (framed with neither HIL_GPS nor BATTERY_STATUS, only if ``frame``).
    """
    w_cmd = a[A_W : A_W + 4]
    _env_step(turb, env_noise, max(env_row, 0), env_row >= 0, x[0:3], x[3:6], period, env_k, env, env_parts)
    for i in range(4):
        if off & (1 << i):
            env[dyn.E_MUL + i] = 0.0  # an injected motor failure: that rotor is off
    if not _advance(kind, x, rotors, w_cmd, p, env, flags, dt, n, stages, wrench, ground):
        return NOT_FINITE
    truth = a[A_TRUTH : A_TRUTH + L.TRUTH_SIZE]
    R = a[A_R : A_R + 9].reshape((3, 3))
    truth_of_period(kind, x, rotors[R_W], p, env, flags, scratch, ground, a[A_XDOT : A_XDOT + x.shape[0]], truth,
                    a[A_AUX : A_AUX + 10], R, period, integrate, w_cmd, off, a[A_BATT : A_BATT + 2])  # fmt: skip
    sensors = a[A_SENS : A_SENS + L.SENSOR_SIZE]
    _sample_kernel(truth, sens_k, sens_noise, sens_k % SENSOR_BLOCK, sens_q, sens_st, ring, modes, stuck_valid,
                   sensors)  # fmt: skip
    if not frame:
        return 0
    return _frame_period(out, cell, ids, time_usec, truth, sensors, a[A_NO_GPS : A_NO_GPS + L.GPS_SIZE],
                         a[A_NO_BATT : A_NO_BATT + L.BATT_SIZE], 0, a[A_GEO : A_GEO + 7])  # fmt: skip


@njit(cache=True, error_model="numpy")
def sanitize_command(c):
    """A rotor command forced into [0, 1] as Python's min(max(c, 0.0), 1.0) does (-0.0 stays -0.0);
    NaN means no usable command: rotor off."""
    if c != c:
        return 0.0
    return clamp01(c)


@njit(cache=True, error_model="numpy")
def rotor_commands(buf, n, a, time_usec, w_max):
    """The period's rotor speed commands (rad/s) into a[A_W:], if the datagram buf[:n] is the answer awaited.

    That is: exactly one good unsigned HIL_ACTUATOR_CONTROLS frame (``simlink._hil_frame``; buf is
    ``LinkDecoder.buffer``) for the state at ``time_usec``. Controls 1..4 times w_max, each forced
    into [0, 1] (``sanitize_command``) if any of them is outside. Returns (CMD_ADVANCE or
    CMD_CLIPPED, the frame's mode); for any other datagram (CMD_OTHER, 0) with nothing written,
    and the server's general path (decode, dispatch) takes it. The one datagram of nearly every
    period so costs one compiled call, no message objects.
    """
    status, t, flags, c1, c2, c3, c4, mode = _hil_frame(buf, n)
    if status != 1 or t != np.uint64(time_usec):
        return CMD_OTHER, 0
    return command_speeds(a, c1, c2, c3, c4, w_max), mode


@njit(cache=True, error_model="numpy")
def command_speeds(a, c1, c2, c3, c4, w_max):
    """Controls 1..4 times w_max (rad/s) into a[A_W:], each forced into [0, 1] (``sanitize_command``)
    if any of them is outside; returns CMD_CLIPPED if one was, else CMD_ADVANCE. The fast path's and
    the general path's (``SimServer._on_controls``) one rule."""
    code = CMD_ADVANCE
    if not (0.0 <= c1 <= 1.0 and 0.0 <= c2 <= 1.0 and 0.0 <= c3 <= 1.0 and 0.0 <= c4 <= 1.0):
        code = CMD_CLIPPED
        c1, c2, c3, c4 = sanitize_command(c1), sanitize_command(c2), sanitize_command(c3), sanitize_command(c4)
    a[A_W] = c1 * w_max
    a[A_W + 1] = c2 * w_max
    a[A_W + 2] = c3 * w_max
    a[A_W + 3] = c4 * w_max
    return code
