"""Vehicle parameters (the paper's Table 1) and model options.

Everything here is a frozen dataclass: a parameter set is a value, so the
autopilot's model of the vehicle and the simulated plant can differ (a
thrust-coefficient error, a payload) without either side sharing state.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class VehicleParams:
    """Physical parameters of the "+" quadcopter (Table 1, Luukkonen 2011)."""

    g: float = 9.81
    """Gravitational acceleration, m/s^2."""
    m: float = 0.468
    """Mass, kg."""
    l: float = 0.225  # noqa: E741 - the paper's symbol
    """Distance from the centre of mass to each rotor, m."""
    k: float = 2.980e-6
    """Lift constant, N s^2 (f_i = k w_i^2, Eq. 6; unit per ERRATA E11)."""
    b: float = 1.140e-7
    """Rotor drag constant, N m s^2 (tau_Mi = b w_i^2, Eq. 6; unit per ERRATA E11)."""
    I_M: float = 3.357e-5
    """Rotor moment of inertia, kg m^2 (Eq. 6 and, as I_r, Eq. 11; ERRATA E10)."""
    Ixx: float = 4.856e-3
    """Body inertia about x, kg m^2."""
    Iyy: float = 4.856e-3
    """Body inertia about y, kg m^2 (unit per ERRATA E11)."""
    Izz: float = 8.801e-3
    """Body inertia about z, kg m^2."""
    Ax: float = 0.25
    """Linear drag coefficient along inertial x, kg/s (Eq. 21)."""
    Ay: float = 0.25
    """Linear drag coefficient along inertial y, kg/s (Eq. 21)."""
    Az: float = 0.25
    """Linear drag coefficient along inertial z, kg/s (Eq. 21)."""
    w_max: float = 1000.0
    """Maximum rotor speed, rad/s. Not in the paper; gives a thrust-to-weight ratio of 2.6."""
    motor_tau: float = 0.0
    """First-order rotor-speed time constant, s. 0 = rotors follow the command instantly (the paper)."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if not math.isfinite(value):
                raise ValueError(f"VehicleParams.{f.name} must be finite, got {value!r}")
        positive = ("g", "m", "l", "k", "b", "Ixx", "Iyy", "Izz", "w_max")
        for name in positive:
            if getattr(self, name) <= 0.0:
                raise ValueError(f"VehicleParams.{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("I_M", "Ax", "Ay", "Az", "motor_tau"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"VehicleParams.{name} must be >= 0, got {getattr(self, name)!r}")

    @property
    def hover_speed(self) -> float:
        """Rotor speed at which the four rotors carry the weight, rad/s: w_h = sqrt(m g / 4k)."""
        return math.sqrt(self.m * self.g / (4.0 * self.k))

    @property
    def inertia(self) -> np.ndarray:
        """Inertia matrix I of Eq. 5, kg m^2."""
        return np.diag([self.Ixx, self.Iyy, self.Izz])

    @property
    def drag(self) -> np.ndarray:
        """Drag coefficient matrix diag(A_x, A_y, A_z) of Eq. 21, kg/s."""
        return np.diag([self.Ax, self.Ay, self.Az])

    def replace(self, **changes: float) -> "VehicleParams":
        """A copy with some fields changed (payload, coefficient errors)."""
        return dataclasses.replace(self, **changes)

    def pack(self) -> np.ndarray:
        """The parameters as a float64 array in PARAM_LAYOUT order, for the compiled kernels."""
        return np.array([getattr(self, name) for name in PARAM_LAYOUT], dtype=np.float64)


PARAM_LAYOUT: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(VehicleParams))
"""Order of the fields in VehicleParams.pack(); the kernels index it with the P_* constants."""

(P_G, P_M, P_L, P_K, P_B, P_IM, P_IXX, P_IYY, P_IZZ, P_AX, P_AY, P_AZ, P_WMAX, P_MOTOR_TAU) = range(
    len(PARAM_LAYOUT)
)


class Formulation(enum.Enum):
    """Which equations of motion the simulator integrates."""

    QUATERNION = "quaternion"
    """Newton-Euler (Eq. 10, 11) with attitude as a unit quaternion: no singularity at theta = +-90 deg."""
    NEWTON_EULER = "newton-euler"
    """Newton-Euler (Eq. 10, 11) with Euler angles, eta_dot = W_eta^-1 nu (Eq. 4)."""
    EULER_LAGRANGE = "euler-lagrange"
    """Euler-Lagrange (Eq. 16, 19, 20) in Euler angles, with the generalised torque of ERRATA E7."""


@dataclass(frozen=True)
class ModelOptions:
    """Switches of the dynamic model that the paper leaves optional."""

    formulation: Formulation = Formulation.QUATERNION
    """Equations of motion to integrate."""
    gyroscopic: bool = True
    """Include the rotor gyroscopic term Gamma of Eq. 11 (I_M, omega_Gamma = w1 - w2 + w3 - w4)."""
    rotor_acceleration_torque: bool = False
    """Include I_M dw/dt in the yaw torque (Eq. 6, ERRATA E1); needs VehicleParams.motor_tau > 0."""
    ground: bool = False
    """A flat ground at z = 0 the vehicle rests on (not in the paper; the SITL needs it to take off and land)."""
