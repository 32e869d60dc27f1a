"""The compiled lockstep answer frames the bytes pymavlink does, including after a shorter frame in its buffer."""

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from autopilot.mavlink.actuator_frame import ActuatorFramer


def _pymavlink(seq: int, sysid: int, t_us: int, w: np.ndarray, w_max: float, armed: bool) -> bytes:
    controls = [0.0] * 16
    for i in range(4):
        v = float(w[i]) / w_max
        controls[i] = 0.0 if v != v else min(max(v, 0.0), 1.0)
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
    mav.seq = seq
    msg = mavlink.MAVLink_hil_actuator_controls_message(
        t_us, controls, mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0, mavlink.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP
    )
    return msg.pack(mav)


def test_frames_equal_pymavlink_bit_for_bit():
    framer = ActuatorFramer()
    rng = np.random.default_rng(np.random.SeedSequence(10).spawn(1)[0])
    cases = [(np.zeros(4), False), (np.full(4, np.nan), True), (np.array([np.inf, -np.inf, -0.0, 1e-300]), False)]
    cases += [(rng.uniform(-300.0, 1300.0, 4) * (rng.random(4) > 0.3), bool(rng.random() < 0.5)) for _ in range(2000)]
    lengths = set()
    for k, (w, armed) in enumerate(cases):
        seq, sysid, t_us = k & 0xFF, 1 + k % 255, int(rng.integers(0, 10**12))
        got = bytes(framer.frame(seq, sysid, 1, t_us, w, 1.0 / 1000.0, armed))
        assert got == _pymavlink(seq, sysid, t_us, w, 1000.0, armed), k
        lengths.add(len(got))
    assert len(lengths) > 3  # truncated frames of several lengths were among them, after full ones
