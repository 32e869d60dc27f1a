"""The simulated vehicle: state, rotor speeds and the compiled stepping loop.

``QuadModel`` is the one stateful object of the plant. It owns the state
vector of the chosen formulation, advances it with RK4 (``quadcore.model.integrate``)
through the pure equations of ``quadcore.model.dynamics``, and reports the paper's
quantities (xi, eta, nu, ...) whatever the internal representation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from quadcore.model import dynamics as dyn
from quadcore.model.equations import euler_from_rotation, rotation_matrix, w_eta, w_eta_inv
from quadcore.model.integrate import make_rk4, make_stages
from quadcore.model.params import P_MOTOR_TAU, P_WMAX, Formulation, ModelOptions, VehicleParams


class NonFiniteStateError(RuntimeError):
    """The integration produced NaN or infinity: the flight is invalid from here on."""


class SingularAttitudeError(RuntimeError):
    """An Euler-angle formulation reached theta = +-90 deg, where W_eta is singular (ERRATA E2)."""


@dataclass(frozen=True)
class QuadState:
    """A snapshot of the vehicle in the paper's frames (inertial z up, body z = thrust axis)."""

    t: float
    """Simulated time, s."""
    xi: np.ndarray
    """Position (x, y, z), m."""
    xi_dot: np.ndarray
    """Velocity, m/s."""
    xi_ddot: np.ndarray
    """Acceleration, m/s^2 (Eq. 21 evaluated at this state)."""
    eta: np.ndarray
    """Euler angles (phi, theta, psi), rad."""
    eta_dot: np.ndarray
    """Euler-angle rates, rad/s."""
    nu: np.ndarray
    """Body rates (p, q, r), rad/s."""
    R: np.ndarray
    """Body-to-inertial rotation matrix (Eq. 3)."""
    w: np.ndarray
    """Rotor speeds, rad/s."""


_F64 = np.dtype(np.float64)  # (== np.float64 converts the type to a dtype on every call)
_KIND = {Formulation.QUATERNION: 0, Formulation.NEWTON_EULER: 1, Formulation.EULER_LAGRANGE: 2}
R_W, R_CMD, R_BUF, R_DBUF = 0, 1, 2, 3
"""Rows of QuadModel's rotor array: speeds w, commands w_cmd (rad/s), and the motor response's
speed and acceleration buffers (one argument to the stepping kernel instead of four)."""
_RK4_QUATERNION = make_rk4(dyn.f_quaternion, dyn.QUAT_STATE_SIZE)
_RK4_NEWTON_EULER = make_rk4(dyn.f_newton_euler, dyn.EULER_STATE_SIZE)
_RK4_EULER_LAGRANGE = make_rk4(dyn.f_euler_lagrange, dyn.EULER_STATE_SIZE)


# One cached function for the three formulations: Numba caches a module-level function together
# with the closures it calls, so a new process loads it in well under a second instead of
# compiling for seconds (closures alone are never cache hits).
@njit(error_model="numpy", cache=True)
def _advance(kind, x, rotors, w_in, p, env, flags, dt, n, stages, wrench, ground):
    """n RK4 steps with rotor commands w_in held (motor lag solved exactly); False if x became non-finite.

    rotors: the R_* rows; w_cmd receives w_in clipped to [0, w_max] (a NaN stays NaN, and so makes
    the state non-finite). ground (ModelOptions.ground): below z = 0 after the steps the ground
    pushes back: the vehicle is put on it, level, at rest (_settle); if it was already on the ground
    before them, static friction holds it where it was (wind or a push on a parked vehicle does not
    slide it along). Here, not in Python: a parked vehicle comes here every physics call.
    """
    resting = ground and x[2] <= 0.0
    px, py, psi = (x[0], x[1], _heading(kind, x)) if resting else (0.0, 0.0, 0.0)
    # Rows of 2-D buffers: Numba checks one array argument much faster than a tuple of arrays
    # (and each argument costs ~60 ns to pass).
    k1, k2, k3, k4, xs = stages[0], stages[1], stages[2], stages[3], stages[4]
    u0, uh, u1 = wrench[0], wrench[1], wrench[2]
    w, w_cmd, wbuf, wdbuf = rotors[R_W], rotors[R_CMD], rotors[R_BUF], rotors[R_DBUF]
    tau, w_max = p[P_MOTOR_TAU], p[P_WMAX]
    for i in range(4):
        c = w_in[i]
        w_cmd[i] = w_max if c > w_max else (0.0 if c < 0.0 else c)
    for _ in range(n):
        # The rotor wrench at the three times RK4 samples: t, t + dt/2, t + dt.
        dyn.motor_response(w, w_cmd, tau, 0.0, wbuf, wdbuf)
        dyn.rotor_wrench(wbuf, wdbuf, p, env, flags, u0)
        dyn.motor_response(w, w_cmd, tau, 0.5 * dt, wbuf, wdbuf)
        dyn.rotor_wrench(wbuf, wdbuf, p, env, flags, uh)
        dyn.motor_response(w, w_cmd, tau, dt, wbuf, wdbuf)
        dyn.rotor_wrench(wbuf, wdbuf, p, env, flags, u1)
        if kind == 0:
            _RK4_QUATERNION(x, u0, uh, u1, p, env, dt, k1, k2, k3, k4, xs)
            dyn.normalize_quaternion(x)
        elif kind == 1:
            _RK4_NEWTON_EULER(x, u0, uh, u1, p, env, dt, k1, k2, k3, k4, xs)
        else:
            _RK4_EULER_LAGRANGE(x, u0, uh, u1, p, env, dt, k1, k2, k3, k4, xs)
        for i in range(4):
            w[i] = wbuf[i]
    finite = True
    for i in range(x.shape[0]):
        finite = finite and math.isfinite(x[i])
    if finite and ground and x[2] <= 0.0:
        if not resting:
            px, py, psi = x[0], x[1], _heading(kind, x)
        _settle(kind, x, px, py, psi)
    return finite


@njit(error_model="numpy", cache=True)
def derivative_kernel(kind, x, w, p, env, flags, scratch, ground, out):
    """dx/dt of the formulation ``kind`` at x with rotor speeds w (rotor accelerations taken as 0), into out.

    scratch: QuadModel's (2, WRENCH_SIZE) buffer (row 0 the wrench, row 1 zeros: the rotor
    accelerations). ground: the ground is modelled; on it (z <= 0) its normal force and friction
    balance a net force that pushes into it. Compiled callers (the SITL's truth kernel) call it
    directly: no second crossing into compiled code per period.
    """
    wr = scratch[0]
    dyn.rotor_wrench(w, scratch[1, 0:4], p, env, flags, wr)
    if kind == 0:
        dyn.f_quaternion(x, wr, p, env, out)
    elif kind == 1:
        dyn.f_newton_euler(x, wr, p, env, out)
    else:
        dyn.f_euler_lagrange(x, wr, p, env, out)
    if ground and x[2] <= 0.0 and out[5] <= 0.0:
        out[3] = 0.0
        out[4] = 0.0
        out[5] = 0.0




@njit(error_model="numpy", cache=True)
def quaternion_from_euler(phi: float, theta: float, psi: float) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of R = Rz(psi) Ry(theta) Rx(phi) (Eq. 3)."""
    c1, s1 = math.cos(psi / 2), math.sin(psi / 2)
    c2, s2 = math.cos(theta / 2), math.sin(theta / 2)
    c3, s3 = math.cos(phi / 2), math.sin(phi / 2)
    return np.array(
        [
            c1 * c2 * c3 + s1 * s2 * s3,
            c1 * c2 * s3 - s1 * s2 * c3,
            c1 * s2 * c3 + s1 * c2 * s3,
            s1 * c2 * c3 - c1 * s2 * s3,
        ]
    )


@njit(error_model="numpy", cache=True)
def _heading(kind, x):
    """psi of the state x of formulation ``kind``, as ``QuadModel.eta[2]`` (compiled: the ground
    contact asks for it every physics call while the vehicle is parked)."""
    if kind != 0:
        return x[dyn.EETA + 2]
    w, qx, qy, qz = x[dyn.QQ], x[dyn.QQ + 1], x[dyn.QQ + 2], x[dyn.QQ + 3]
    # atan2(R[1, 0], R[0, 0]) of rotation_from_quaternion's R (euler_from_rotation), the same operations.
    return math.atan2(2 * (qx * qy + w * qz), 1 - 2 * (qy * qy + qz * qz))


@njit(error_model="numpy", cache=True)
def _settle(kind, x, px, py, psi):
    """x put on the ground in place: at (px, py, 0), level with heading psi, at rest (as ``reset``)."""
    x[:] = 0.0
    x[0] = px
    x[1] = py
    if kind == 0:
        x[dyn.QQ : dyn.QQ + 4] = quaternion_from_euler(0.0, 0.0, psi)
    else:
        x[dyn.EETA + 2] = psi  # zero rates are zero Euler-angle rates too (Eq. 4)


def rotation_from_quaternion(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion (w, x, y, z)."""
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


class QuadModel:
    """The plant: one vehicle's state advanced by fixed-step RK4.

    ``params`` may be replaced at any time (payload change, coefficient
    errors); ``env`` (``quadcore.model.dynamics.E_*`` layout) is the environment for the
    next call of ``step``.
    """

    def __init__(self, params: VehicleParams | None = None, options: ModelOptions | None = None, dt: float = 1e-3):
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
        self.options = options or ModelOptions()
        if self.options.rotor_acceleration_torque and (params or VehicleParams()).motor_tau <= 0.0:
            raise ValueError("rotor_acceleration_torque needs VehicleParams.motor_tau > 0 (dw/dt is otherwise infinite)")
        self.dt = dt
        self.params = params or VehicleParams()
        self.env = dyn.neutral_env()
        self.flags = (dyn.F_GYRO if self.options.gyroscopic else 0) | (
            dyn.F_ROTOR_ACCEL if self.options.rotor_acceleration_torque else 0
        )
        quat = self.options.formulation is Formulation.QUATERNION
        self._n = dyn.QUAT_STATE_SIZE if quat else dyn.EULER_STATE_SIZE
        self._kind = _KIND[self.options.formulation]
        self._stages = make_stages(self._n)
        self._wrench = np.zeros((3, dyn.WRENCH_SIZE))
        self.scratch = np.zeros((2, dyn.WRENCH_SIZE))
        """derivative_kernel's buffer (the wrench; zero rotor accelerations)."""
        self._rotors = np.zeros((4, 4))  # R_* rows
        self.ground = self.options.ground
        """ModelOptions.ground (read only; an attribute the SITL's per-period kernel reads)."""
        self.x = np.zeros(self._n)
        self.w = self._rotors[R_W]
        """Rotor speeds, rad/s (a row of the rotor array: advanced in place)."""
        self.w_cmd = self._rotors[R_CMD]
        """The commands in force, rad/s (clipped to [0, w_max])."""
        self.t = 0.0
        self.steps = 0
        self.reset()

    @property
    def params(self) -> VehicleParams:
        return self._params

    @params.setter
    def params(self, value: VehicleParams) -> None:
        self._params = value
        self.p = value.pack()
        """The parameters packed for the kernels (P_* layout, read only: set ``params`` instead)."""

    def reset(self, xi=(0.0, 0.0, 0.0), eta=(0.0, 0.0, 0.0), xi_dot=(0.0, 0.0, 0.0), nu=(0.0, 0.0, 0.0), w=None) -> None:
        """Put the vehicle at rest (by default) at xi with attitude eta; rotors at w (default: hover)."""
        x = np.zeros(self._n)
        x[0:3] = xi
        x[3:6] = xi_dot
        if self.options.formulation is Formulation.QUATERNION:
            x[dyn.QQ : dyn.QQ + 4] = quaternion_from_euler(*eta)
            x[dyn.QNU : dyn.QNU + 3] = nu
        else:
            x[dyn.EETA : dyn.EETA + 3] = eta
            rates = np.asarray(nu, dtype=float)
            if self.options.formulation is Formulation.EULER_LAGRANGE:
                rates = w_eta_inv(eta[0], eta[1]) @ rates  # Eq. 4: the state holds eta_dot
            x[dyn.ERATE : dyn.ERATE + 3] = rates
        self.x = x
        self.w[:] = self.params.hover_speed if w is None else np.asarray(w, dtype=float)
        self.w_cmd[:] = self.w
        self.t = 0.0
        self.steps = 0

    def step(self, w_cmd, n: int = 1) -> None:
        """Advance n physics steps of dt with the rotor-speed commands w_cmd (rad/s) held."""
        w_in = w_cmd if isinstance(w_cmd, np.ndarray) and w_cmd.dtype == _F64 else np.asarray(w_cmd, dtype=float)
        ok = _advance(self._kind, self.x, self._rotors, w_in, self.p, self.env, self.flags, self.dt, n, self._stages,
                      self._wrench, self.ground)  # fmt: skip
        self.advanced(n, ok)

    @property
    def kind(self) -> int:
        """The formulation's code in the compiled kernels (0 quaternion, 1 Newton-Euler, 2 Euler-Lagrange)."""
        return self._kind

    @property
    def kernel_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rotor rows R_*, RK4 stages, wrench buffer): ``_advance``'s work arrays, fixed for the model's
        life, for a caller that runs ``_advance`` inside its own compiled period (then ``advanced``)."""
        return self._rotors, self._stages, self._wrench

    def advanced(self, n: int, ok: bool) -> None:
        """``step`` after its kernel: n physics steps were taken (ok: the state is finite); raises
        NonFiniteStateError or SingularAttitudeError as ``step`` does."""
        self.steps += n
        self.t = self.steps * self.dt
        if not ok:
            raise NonFiniteStateError(
                f"the state became non-finite at t = {self.t:.4f} s (rotor commands {self.w_cmd.tolist()}, "
                f"env {self.env.tolist()}); the flight cannot continue"
            )
        if self._kind != 0:  # not the quaternion formulation
            theta = self.x[dyn.EETA + 1]
            # Near or past +-90 deg W_eta^-1 (Eq. 4) blows up; a finite step may jump across it.
            if abs(theta) > 0.5 * math.pi - 1e-3:
                raise SingularAttitudeError(
                    f"theta reached {math.degrees(theta):.3f} deg at t = {self.t:.4f} s: W_eta is singular there "
                    "(ERRATA E2); use Formulation.QUATERNION to fly through it"
                )

    @property
    def on_ground(self) -> bool:
        """True while the ground carries the vehicle (ModelOptions.ground)."""
        return self.options.ground and self.x[2] <= 0.0

    # The paper's quantities, whatever the internal representation.

    @property
    def xi(self) -> np.ndarray:
        return self.x[0:3].copy()

    @property
    def xi_dot(self) -> np.ndarray:
        return self.x[3:6].copy()

    @property
    def R(self) -> np.ndarray:
        if self.options.formulation is Formulation.QUATERNION:
            return rotation_from_quaternion(self.x[dyn.QQ : dyn.QQ + 4])
        return rotation_matrix(*self.x[dyn.EETA : dyn.EETA + 3])

    @property
    def eta(self) -> np.ndarray:
        if self.options.formulation is Formulation.QUATERNION:
            return np.array(euler_from_rotation(self.R))
        return self.x[dyn.EETA : dyn.EETA + 3].copy()

    @property
    def nu(self) -> np.ndarray:
        if self.options.formulation is Formulation.EULER_LAGRANGE:
            e = self.x[dyn.EETA : dyn.EETA + 3]
            return w_eta(e[0], e[1]) @ self.x[dyn.ERATE : dyn.ERATE + 3]  # Eq. 4
        index = dyn.QNU if self.options.formulation is Formulation.QUATERNION else dyn.ERATE
        return self.x[index : index + 3].copy()

    @property
    def eta_dot(self) -> np.ndarray:
        e = self.eta
        return w_eta_inv(e[0], e[1]) @ self.nu  # Eq. 4

    def derivative(self, out: np.ndarray | None = None) -> np.ndarray:
        """dx/dt at the current state and rotor speeds (into ``out``, float64 of the state's size, if given)."""
        if out is None:
            out = np.empty(self._n)
        derivative_kernel(self._kind, self.x, self.w, self.p, self.env, self.flags, self.scratch, self.ground, out)
        return out

    def snapshot(self) -> QuadState:
        """The current state in the paper's quantities."""
        return QuadState(
            t=self.t,
            xi=self.xi,
            xi_dot=self.xi_dot,
            xi_ddot=self.derivative()[3:6],
            eta=self.eta,
            eta_dot=self.eta_dot,
            nu=self.nu,
            R=self.R,
            w=self.w.copy(),
        )
