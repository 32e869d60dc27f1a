"""The estimator's parameters: PX4 EKF2 names, units and defaults, and the frozen ``EkfParams``.

``EKF2_PARAMS`` is the one table (``autopilot.param_def.ParamDef`` entries that the vehicle's
parameter table gathers) and ``EkfParams.from_store`` reads the values back, converted to SI.

Defaults are PX4's (src/modules/ekf2/params_*.yaml, module.yaml). Where PX4 has no parameter for a
choice this estimator makes, the name keeps PX4's style and the description says "not PX4":
EKF2_GPS_RST_T and EKF2_GPS_RST_VT (see ``autopilot.estimation.ekf`` for the reset policy).
Four defaults are this airframe's, not PX4's generic ones: EKF2_DRAG_CTRL = 1 (PX4: 0) and EKF2_MCOEF =
the model's drag A/m. Without drag fusion a hovering multicopter's horizontal velocity is unobservable
once GNSS is lost, and a 0.05 m/s^2 tilt/accelerometer-bias residual alone puts it 10 m off in 20 s.
EKF2_ABIAS_INIT and EKF2_ACC_B_NOISE describe this vehicle's calibrated accelerometer (see
``_AIRFRAME_ABIAS_INIT``): with PX4's generic values the tilt error over the square mission was 0.79 deg.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from autopilot.param_def import ParamDef

_I = "INT32"
_R = "REAL32"
_INF = math.inf
_AIRFRAME_MCOEF = 0.25 / 0.468
"""EKF2_MCOEF of this vehicle, 1/s: the model's linear drag A_x / m (Luukkonen Eq. 21, 0.25 kg/s over
0.468 kg; quadcore.model.params.VehicleParams). PX4's default (0.15) is a generic airframe's; PX4's
airframe files set it per vehicle, as this default does (a plant with other drag needs its own value)."""
_AIRFRAME_ABIAS_INIT = 0.05
"""EKF2_ABIAS_INIT of this vehicle, m/s^2: the 1-sigma accelerometer bias of its (calibrated) IMU over a
flight, from the simulated sensor's statistics (docs/sensors.md): the turn-on residual SIM_ACC1_BON =
0.02 and the walk SIM_ACC1_RW = 0.006 m/s^2/sqrt(s), sqrt(0.02^2 + 0.006^2 x 60 s) = 0.05 a minute after
boot. PX4's 0.2 is an uncalibrated unit's spread. Why it matters: in level flight the horizontal bias
and the tilt are one unobservable sum (b / g), so the prior decides how far apart the filter lets them
drift; with 0.2 (1.2 deg of tilt) the vertical channel's residual of the
walking z bias, seen through the 9 deg pitch of a 3 m/s leg, was pushed into the horizontal bias and
the tilt (seed 8: 0.2 m/s^2 wrong on y, 1.3 deg of tilt error; docs/sensors.md, Accelerometer bias)."""
_AIRFRAME_ACC_B_NOISE = 0.01
"""EKF2_ACC_B_NOISE of this vehicle, m/s^3: PX4's maximum. The simulated walk (0.006 m/s^2/sqrt(s)) would
need 0.06 in PX4's units (variance noise^2 x 0.01 s per second, see ``EkfParams.acc_b_noise``), beyond
PX4's range; PX4's default 0.003 lets the filter's bias walk 0.0003 m/s^2/sqrt(s), 20 times slower."""

# (name, default, ptype, min, max, unit, description), in PX4's units.
EKF2_PARAM_SPECS: tuple[tuple[str, float, str, float, float, str, str], ...] = (
    ("EKF2_GPS_CTRL", 7, _I, 0, 7, "", "GNSS aiding bits: 0 lat/lon, 1 altitude (while no baro), 2 3D velocity"),
    ("EKF2_GPS_DELAY", 110.0, _R, 0.0, 300.0, "ms", "GNSS measurement delay relative to IMU measurements"),
    ("EKF2_GPS_P_NOISE", 0.5, _R, 0.01, 10.0, "m", "Measurement noise for GNSS position (floor on eph)"),
    ("EKF2_GPS_V_NOISE", 0.3, _R, 0.01, 5.0, "m/s", "Measurement noise for GNSS velocity"),
    ("EKF2_GPS_P_GATE", 5.0, _R, 1.0, _INF, "SD", "Gate size for GNSS position fusion"),
    ("EKF2_GPS_V_GATE", 5.0, _R, 1.0, _INF, "SD", "Gate size for GNSS velocity fusion"),
    ("EKF2_GPS_RST_T", 7.0, _R, 1.0, 120.0, "s",
     "Not PX4: reset horizontal position onto GNSS after this long rejected, nothing else aiding"),
    ("EKF2_GPS_RST_VT", 20.0, _R, 1.0, 300.0, "s",
     "Not PX4: the same time-out while GNSS velocity is still fused (a glitch rides it out)"),
    ("EKF2_REQ_EPH", 3.0, _R, 2.0, 100.0, "m", "Required EPH to use GNSS"),
    ("EKF2_REQ_EPV", 5.0, _R, 2.0, 100.0, "m", "Required EPV to use GNSS"),
    ("EKF2_REQ_NSATS", 6, _I, 4, 12, "", "Required satellite count to use GNSS"),
    ("EKF2_REQ_GPS_H", 10.0, _R, 0.1, 60.0, "s", "Required GNSS health time on startup"),
    ("EKF2_BARO_NOISE", 0.5, _R, 0.01, 15.0, "m",
     "Measurement noise for barometric altitude (PX4 3.5 for real baros; 0.5 fits the simulated one)"),
    ("EKF2_BARO_GATE", 5.0, _R, 1.0, _INF, "SD", "Gate size for barometric and GNSS height fusion"),
    ("EKF2_HEAD_NOISE", 0.3, _R, 0.01, 1.0, "rad", "Measurement noise for magnetic heading fusion"),
    ("EKF2_HDG_GATE", 2.6, _R, 1.0, _INF, "SD", "Gate size for magnetic heading fusion"),
    ("EKF2_MAG_DECL", 0.0, _R, -180.0, 180.0, "deg", "Magnetic declination (used unless EKF2_DECL_TYPE bit 0)"),
    ("EKF2_DECL_TYPE", 3, _I, 0, 3, "", "Declination bits: 0 from the geomagnetic model at the origin"),
    ("EKF2_ACC_NOISE", 0.35, _R, 0.01, 1.0, "m/s^2", "Accelerometer noise for covariance prediction"),
    ("EKF2_GYR_NOISE", 0.015, _R, 0.0001, 0.1, "rad/s", "Rate gyro noise for covariance prediction"),
    ("EKF2_ACC_B_NOISE", _AIRFRAME_ACC_B_NOISE, _R, 0.0, 0.01, "m/s^3",
     "Process noise for IMU accelerometer bias prediction (PX4 0.003; this IMU's walk needs PX4's maximum)"),
    ("EKF2_GYR_B_NOISE", 0.001, _R, 0.0, 0.01, "rad/s^2", "Process noise for IMU rate gyro bias prediction"),
    ("EKF2_ABIAS_INIT", _AIRFRAME_ABIAS_INIT, _R, 0.0, 0.5, "m/s^2",
     "1-sigma IMU accelerometer switch-on bias (PX4 0.2, an uncalibrated unit; this one is calibrated)"),
    ("EKF2_GBIAS_INIT", 0.1, _R, 0.0, 0.2, "rad/s", "1-sigma IMU gyro switch-on bias"),
    ("EKF2_ANGERR_INIT", 0.1, _R, 0.0, 1.0, "rad", "1-sigma tilt angle uncertainty after gravity vector alignment"),
    ("EKF2_NOAID_TOUT", 5000000, _I, 500000, 10000000, "us",
     "Maximum inertial dead-reckoning time before the horizontal position is invalid"),
    ("EKF2_NOAID_NOISE", 10.0, _R, 0.5, 50.0, "m", "Measurement noise for non-aiding (constant) position"),
    ("EKF2_DRAG_CTRL", 1, _I, 0, 1, "", "Multirotor drag fusion (wind estimation; bounds velocity without GNSS)"),
    ("EKF2_MCOEF", round(_AIRFRAME_MCOEF, 3), _R, 0.0, 1.0, "1/s", "Propeller momentum drag coefficient for multi-rotor wind estimation"),
    ("EKF2_DRAG_NOISE", 0.5, _R, 0.01, 10.0, "(m/s^2)^2",
     "Specific drag force observation noise variance (PX4 2.5; 0.5 bounds dead reckoning yet rides out turbulence)"),
    ("EKF2_WIND_NSD", 0.05, _R, 0.0, 1.0, "m/s^2/sqrt(Hz)", "Process noise spectral density for wind velocity prediction"),
)

_BY_NAME = {s[0]: s for s in EKF2_PARAM_SPECS}


EKF2_PARAMS: tuple[ParamDef, ...] = tuple(
    ParamDef(n, float(d), t, float(lo), float(hi), u, desc, "EKF2") for n, d, t, lo, hi, u, desc in EKF2_PARAM_SPECS
)
"""The EKF2_* entries of the vehicle's parameter table (group "EKF2")."""


def _default(name: str) -> float:
    return float(_BY_NAME[name][1])


@dataclass(frozen=True)
class EkfParams:
    """The estimator's tuning in SI units (built from the EKF2_* values by ``from_store``)."""

    gps_ctrl: int = int(_default("EKF2_GPS_CTRL"))
    """EKF2_GPS_CTRL bit mask: 1 horizontal position, 2 height (used while the baro is not fused), 4 velocity."""
    gps_delay_s: float = _default("EKF2_GPS_DELAY") * 1e-3
    """GNSS delay, s: the fusion horizon runs this far behind the IMU."""
    gps_p_noise_m: float = _default("EKF2_GPS_P_NOISE")
    """GNSS position noise floor (1 sigma), m; the receiver's eph is used when larger."""
    gps_v_noise_mps: float = _default("EKF2_GPS_V_NOISE")
    """GNSS velocity noise (1 sigma), m/s (x1.5 vertically, as PX4)."""
    gps_p_gate: float = _default("EKF2_GPS_P_GATE")
    """GNSS position innovation gate, standard deviations."""
    gps_v_gate: float = _default("EKF2_GPS_V_GATE")
    """GNSS velocity innovation gate, standard deviations."""
    gps_reset_s: float = _default("EKF2_GPS_RST_T")
    """Position reset time-out when nothing else aids, s."""
    gps_reset_vel_s: float = _default("EKF2_GPS_RST_VT")
    """Position reset time-out while GNSS velocity keeps being fused, s."""
    req_eph_m: float = _default("EKF2_REQ_EPH")
    """Largest eph at which GNSS is used, m."""
    req_epv_m: float = _default("EKF2_REQ_EPV")
    """Largest epv at which GNSS is used, m."""
    req_nsats: int = int(_default("EKF2_REQ_NSATS"))
    """Fewest satellites at which GNSS is used."""
    req_gps_health_s: float = _default("EKF2_REQ_GPS_H")
    """GNSS checks must pass this long before fusion starts, s."""
    baro_noise_m: float = _default("EKF2_BARO_NOISE")
    """Barometric height noise (1 sigma), m."""
    baro_gate: float = _default("EKF2_BARO_GATE")
    """Height innovation gate (baro and GNSS height), standard deviations."""
    head_noise_rad: float = _default("EKF2_HEAD_NOISE")
    """Magnetic heading noise (1 sigma), rad."""
    hdg_gate: float = _default("EKF2_HDG_GATE")
    """Heading innovation gate, standard deviations."""
    mag_decl_deg: float = _default("EKF2_MAG_DECL")
    """Declination used when EKF2_DECL_TYPE bit 0 is clear (or no geomagnetic model is available), deg."""
    decl_type: int = int(_default("EKF2_DECL_TYPE"))
    """Bit 0: declination from quadcore.geomag at the origin."""
    acc_noise: float = _default("EKF2_ACC_NOISE")
    """Accelerometer noise, m/s^2 (PX4 semantics: variance (sigma dt)^2 per 10 ms prediction)."""
    gyr_noise: float = _default("EKF2_GYR_NOISE")
    """Gyro noise, rad/s (same semantics)."""
    acc_b_noise: float = _default("EKF2_ACC_B_NOISE")
    """Accelerometer bias random walk, m/s^3."""
    gyr_b_noise: float = _default("EKF2_GYR_B_NOISE")
    """Gyro bias random walk, rad/s^2."""
    abias_init: float = _default("EKF2_ABIAS_INIT")
    """Initial accelerometer bias uncertainty (1 sigma), m/s^2."""
    gbias_init: float = _default("EKF2_GBIAS_INIT")
    """Initial gyro bias uncertainty (1 sigma), rad/s."""
    angerr_init: float = _default("EKF2_ANGERR_INIT")
    """Initial tilt uncertainty (1 sigma), rad."""
    noaid_tout_s: float = _default("EKF2_NOAID_TOUT") * 1e-6
    """Dead-reckoning limit, s: beyond it the horizontal position is invalid."""
    noaid_noise_m: float = _default("EKF2_NOAID_NOISE")
    """Noise of the constant-position fusion that bounds an unaided filter, m."""
    drag_ctrl: int = int(_default("EKF2_DRAG_CTRL"))
    """1: fuse the body x/y specific force as rotor momentum drag (estimates the wind; bounds the velocity)."""
    mcoef: float = _default("EKF2_MCOEF")
    """Momentum drag coefficient, 1/s: drag specific force per m/s of air velocity along body x and y."""
    drag_noise: float = _default("EKF2_DRAG_NOISE")
    """Variance of the drag specific force averaged over 0.1 s, (m/s^2)^2 (PX4's meaning: a variance)."""
    wind_nsd: float = _default("EKF2_WIND_NSD")
    """Wind random walk, m/s^2/sqrt(Hz)."""

    def __post_init__(self) -> None:
        for name, value in self.__dict__.items():
            signed = name == "mag_decl_deg"  # the only value that may be negative
            if not (isinstance(value, (int, float)) and math.isfinite(value) and (signed or value >= 0.0)):
                raise ValueError(f"EkfParams.{name} must be a finite number (>= 0 but for mag_decl_deg), got {value!r}")
        if self.gps_delay_s > 0.5:
            raise ValueError(f"EkfParams.gps_delay_s must be at most 0.5 s, got {self.gps_delay_s!r}")

    @classmethod
    def from_store(cls, values: Mapping[str, float]) -> EkfParams:
        """From EKF2_* values by PX4 name (missing names keep PX4's default); e.g. ``ParamStore``'s."""

        def g(name: str) -> float:
            try:
                return float(values[name])
            except KeyError:
                return _default(name)

        return cls(
            gps_ctrl=int(g("EKF2_GPS_CTRL")), gps_delay_s=g("EKF2_GPS_DELAY") * 1e-3,
            gps_p_noise_m=g("EKF2_GPS_P_NOISE"), gps_v_noise_mps=g("EKF2_GPS_V_NOISE"),
            gps_p_gate=g("EKF2_GPS_P_GATE"), gps_v_gate=g("EKF2_GPS_V_GATE"),
            gps_reset_s=g("EKF2_GPS_RST_T"), gps_reset_vel_s=g("EKF2_GPS_RST_VT"),
            req_eph_m=g("EKF2_REQ_EPH"), req_epv_m=g("EKF2_REQ_EPV"), req_nsats=int(g("EKF2_REQ_NSATS")),
            req_gps_health_s=g("EKF2_REQ_GPS_H"), baro_noise_m=g("EKF2_BARO_NOISE"), baro_gate=g("EKF2_BARO_GATE"),
            head_noise_rad=g("EKF2_HEAD_NOISE"), hdg_gate=g("EKF2_HDG_GATE"), mag_decl_deg=g("EKF2_MAG_DECL"),
            decl_type=int(g("EKF2_DECL_TYPE")), acc_noise=g("EKF2_ACC_NOISE"), gyr_noise=g("EKF2_GYR_NOISE"),
            acc_b_noise=g("EKF2_ACC_B_NOISE"), gyr_b_noise=g("EKF2_GYR_B_NOISE"), abias_init=g("EKF2_ABIAS_INIT"),
            gbias_init=g("EKF2_GBIAS_INIT"), angerr_init=g("EKF2_ANGERR_INIT"),
            noaid_tout_s=g("EKF2_NOAID_TOUT") * 1e-6, noaid_noise_m=g("EKF2_NOAID_NOISE"),
            drag_ctrl=int(g("EKF2_DRAG_CTRL")), mcoef=g("EKF2_MCOEF"), drag_noise=g("EKF2_DRAG_NOISE"),
            wind_nsd=g("EKF2_WIND_NSD"),
        )  # fmt: skip

    def as_array(self) -> np.ndarray:
        """The values in the order of the compiled kernel's P_* indices (autopilot.estimation.ekf)."""
        return np.array([
            self.gps_ctrl, self.gps_delay_s, self.gps_p_noise_m, self.gps_v_noise_mps, self.gps_p_gate,
            self.gps_v_gate, self.gps_reset_s, self.gps_reset_vel_s, self.req_eph_m, self.req_epv_m,
            self.req_nsats, self.req_gps_health_s, self.baro_noise_m, self.baro_gate, self.head_noise_rad,
            self.hdg_gate, self.acc_noise, self.gyr_noise, self.acc_b_noise, self.gyr_b_noise,
            self.abias_init, self.gbias_init, self.angerr_init, self.noaid_tout_s, self.noaid_noise_m,
            self.drag_ctrl, self.mcoef, self.drag_noise, self.wind_nsd,
        ], dtype=np.float64)  # fmt: skip
