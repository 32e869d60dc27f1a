"""Arming: the pre-arm checks and the auto-disarm rules (PX4's COM_DISARM_LAND, COM_DISARM_PRFLT)."""

from __future__ import annotations

from autopilot.commander.landed import LandedState


def prearm_failure(has_estimate: bool, sim_healthy: bool, home_known: bool, landed_state: LandedState,
                   estimator_check: str) -> str:
    """Why arming is refused, or '' when it is allowed.

    ``estimator_check``: the answer of the estimator's and sensors' pre-arm checks ('' if they pass).
    """
    if not has_estimate or not sim_healthy:
        return "no state from the simulator"
    if not home_known:
        return "home position not known"
    if landed_state is not LandedState.ON_GROUND:
        return "not on the ground"
    return estimator_check


def auto_disarm_reason(t: float, wall: float | None, landed_at: float | None, armed_at: float,
                       armed_wall: float | None, land_delay: float, preflight_delay: float) -> str:
    """Why an armed vehicle without a task disarms itself now, or '' when it stays armed.

    Times in s: t and landed_at (touchdown, None if it has not landed since arming) and armed_at on
    the flight clock; wall and armed_wall (the wall time of the first idle step) on the wall clock,
    None when unknown. land_delay: COM_DISARM_LAND; preflight_delay: COM_DISARM_PRFLT.
    """
    if landed_at is not None:
        return "auto-disarmed after landing" if t - landed_at >= land_delay else ""
    # A person arms, then clicks Start: at a speed-up of 20 ten simulated seconds are half a
    # wall second, so the wall clock must agree before an idle vehicle disarms itself.
    wall_idle = wall is None or armed_wall is None or wall - armed_wall >= preflight_delay
    if t - armed_at >= preflight_delay and wall_idle:
        return "auto-disarmed: no take-off after arming"
    return ""
