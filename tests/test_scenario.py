"""Tests of sitl.scenario: parsing, validation messages, and the runner applying events to an Environment."""

from __future__ import annotations

import numpy as np
import pytest

from quadcore.model.dynamics import E_FORCE, E_MUL, E_WIND
from sitl.environment import Environment
from quadcore.model.params import VehicleParams
from sitl.scenario import (
    GustEvent,
    PushEvent,
    RampEvent,
    RotorFailEvent,
    Scenario,
    ScenarioError,
    ScenarioRunner,
    SetEvent,
    TwistEvent,
)

EXAMPLE = """\
seed = 42                    # optional; the server's --seed wins if given

[[event]]
t = 2.0                      # sim seconds
set = { SIM_WIND_SPD = 5.0, SIM_WIND_DIR = 90.0 }

[[event]]
t = 10.0
ramp = { SIM_WIND_SPD = 8.0 }   # linear from the current value over `duration`
duration = 3.0

[[event]]
t = 12.0
gust = { speed = 4.0, direction = 270.0, duration = 2.0 }

[[event]]
t = 20.0
fail_rotor = 3               # 1..4
multiplier = 0.7

[[event]]
t = 25.0
push = { x = 0.0, y = 3.0, z = 0.0, duration = 0.5 }   # m/s^2 NED for duration s
note = "side push"

[[event]]
t = 26.0
twist = { z = 20.0, duration = 0.2 }

[campaign]
runs = 3
vary = { SIM_WIND_SPD = [0.0, 5.0] }
"""


def test_parse_example():
    sc = Scenario.parse(EXAMPLE, "example.toml")
    assert sc.seed == 42
    assert sc.source == "example.toml"
    assert [type(e) for e in sc.events] == [SetEvent, RampEvent, GustEvent, RotorFailEvent, PushEvent, TwistEvent]
    s, r, g, f, p, tw = sc.events
    assert s.t == 2.0 and s.params == (("SIM_WIND_SPD", 5.0), ("SIM_WIND_DIR", 90.0)) and s.line == 3
    assert r.params == (("SIM_WIND_SPD", 8.0),) and r.duration == 3.0 and r.line == 7
    assert (g.speed, g.direction, g.duration) == (4.0, 270.0, 2.0)
    assert f.rotors == (3,) and f.multiplier == 0.7
    assert p.accel_ned == (0.0, 3.0, 0.0) and p.duration == 0.5 and p.note == "side push"
    assert tw.alpha_frd == (0.0, 0.0, 20.0) and tw.duration == 0.2
    assert dict(sc.extra) == {"campaign": {"runs": 3, "vary": {"SIM_WIND_SPD": [0.0, 5.0]}}}


def test_empty_scenario_and_no_seed():
    sc = Scenario.parse("", "empty")
    assert sc.events == () and sc.seed is None and dict(sc.extra) == {}


H = "[[event]]\nt = 1.0\n"  # an event header and its time, lines 1 and 2


@pytest.mark.parametrize(
    "text, message",
    [
        # unknown key: line of the key, the field named
        (H + "set = { SIM_WIND_SPD = 1.0 }\ncolour = 'red'\n", r"x\.toml:4: event 1, field 'colour': unknown key"),
        # unknown SIM name
        (H + "set = { SIM_WIND_SPEED = 1.0 }\n", r"x\.toml:3: event 1, field 'set\.SIM_WIND_SPEED': unknown simulator"),
        # out of range, second event
        (
            "[[event]]\nt = 1.0\nset = { SIM_WIND_SPD = 1.0 }\n\n[[event]]\nt = 2.0\nset = { SIM_WIND_SPD = 99.0 }\n",
            r"x\.toml:7: event 2, field 'set\.SIM_WIND_SPD': SIM_WIND_SPD = 99 is out of range \[0, 50\] m/s",
        ),
        # non-increasing t
        (
            "[[event]]\nt = 3.0\nset = { SIM_WIND_SPD = 1.0 }\n[[event]]\nt = 3.0\nset = { SIM_WIND_SPD = 2.0 }\n",
            r"x\.toml:5: event 2, field 't': t = 3 s must be later than the previous event's t = 3 s",
        ),
        (
            "[[event]]\nt = -1.0\nset = { SIM_WIND_SPD = 1.0 }\n",
            r"x\.toml:2: event 1, field 't': must be a finite number",
        ),
        ("[[event]]\nset = { SIM_WIND_SPD = 1.0 }\n", r"x\.toml:1: event 1, field 't': missing"),
        (H + "ramp = { SIM_WIND_SPD = 1.0 }\n", r"event 1, field 'duration': missing"),
        (H + "ramp = { SIM_ENGINE_FAIL = 1 }\nduration = 1.0\n", r"field 'ramp\.SIM_ENGINE_FAIL': cannot be ramped"),
        (
            H + "set = { SIM_WIND_SPD = 1.0 }\nduration = 2.0\n",
            r"x\.toml:4: event 1, field 'duration': unknown key for a 'set'",
        ),
        (
            "[[event]]\nt = 1.0\nset = { SIM_WIND_SPD = 1.0 }\npush = { x = 1.0, duration = 1.0 }\n",
            r"x\.toml:1: event 1: needs exactly one action .* \(found: set, push\)",
        ),
        (H, r"needs exactly one action .*\(found: none\)"),
        (H + "fail_rotor = 5\n", r"x\.toml:3: event 1, field 'fail_rotor': must be a rotor number 1\.\.4"),
        (
            H + "fail_rotor = 2\nmultiplier = 1.5\n",
            r"x\.toml:4: event 1, field 'multiplier': SIM_ENGINE_MUL = 1\.5 is out of",
        ),
        (H + "gust = { speed = 4.0, direction = 0.0 }\n", r"field 'gust\.duration': missing"),
        (H + "gust = { speed = 4.0, direction = 0.0, duration = 1.0, z = 1 }\n", r"field 'gust\.z': unknown key"),
        (H + "gust = { speed = 80.0, direction = 0.0, duration = 1.0 }\n", r"field 'gust\.speed': SIM_GUST_SPD = 80"),
        (H + "push = { x = 1.0 }\n", r"field 'push\.duration': missing"),
        (
            H + "push = { x = 1.0, duration = 0.0 }\n",
            r"field 'push\.duration': must be a number of seconds in \(0, 60\]",
        ),
        (H + "twist = { x = 900.0, duration = 0.1 }\n", r"field 'twist\.x': SIM_TWIST_X = 900 is out of range"),
        (H + "set = { SIM_WIND_SPD = 'fast' }\n", r"field 'set\.SIM_WIND_SPD': SIM_WIND_SPD must be a number"),
        (H + "set = { SIM_GUST_START = 5.0 }\n", r"use a 'gust' event"),
        ("seed = -3\n", r"x\.toml: scenario, field 'seed': must be a non-negative integer"),
        ("sede = 3\n", r"x\.toml: scenario, field 'sede': unknown top-level key"),
        ("[[event]\nt = 1\n", r"x\.toml: not valid TOML: .*line 1"),
    ],
)
def test_validation_messages_name_line_and_field(text, message):
    with pytest.raises(ScenarioError, match=message):
        Scenario.parse(text, "x.toml")


def test_scenario_error_is_a_value_error():
    assert issubclass(ScenarioError, ValueError)


def test_load_from_file_and_missing_file(tmp_path):
    path = tmp_path / "wind.toml"
    path.write_text(EXAMPLE, encoding="utf-8")
    sc = Scenario.load(path)
    assert sc.source == str(path) and len(sc.events) == 6
    with pytest.raises(ScenarioError, match="cannot read scenario file"):
        Scenario.load(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text(H + "set = { SIM_NOPE = 1 }\n", encoding="utf-8")
    with pytest.raises(ScenarioError, match=rf"{bad}:3: event 1"):
        Scenario.load(bad)


def _fly(scenario: Scenario, seed: int, t_end: float, dt: float = 0.004):
    """The env sequence of a scenario on a vehicle hovering at 10 m, and the runner's log."""
    env = Environment(VehicleParams(), np.random.default_rng(seed))
    runner = ScenarioRunner(scenario)
    xi, v, R = np.array([0.0, 0.0, 10.0]), np.zeros(3), np.eye(3)
    out, log = [], []
    for k in range(round(t_end / dt)):
        t = k * 4000 / 1e6 if dt == 0.004 else k * dt  # as the server stamps time: step * period_us
        log += runner.apply(t, env)
        out.append(env.step(t, dt, xi, v, R))
    return env, runner, np.array(out), log


def test_runner_applies_events_at_their_times():
    sc = Scenario.parse(EXAMPLE, "example.toml")
    env, runner, e, log = _fly(sc, seed=1, t_end=27.0)
    t = np.arange(len(e)) * 0.004
    wind_y = e[:, E_WIND + 1]
    assert np.all(e[t < 2.0 - 1e-9, E_WIND : E_WIND + 3] == 0.0)
    assert wind_y[500] == pytest.approx(5.0)  # t = 2.000: set, wind from East blows +y
    # ramp 5 -> 8 over [10, 13]: linear
    for tt, expected in ((10.0, 5.0), (11.5, 6.5), (12.0 - 0.004, 5.0 + 3.0 * (2.0 - 0.004) / 3.0)):
        assert wind_y[round(tt / 0.004)] == pytest.approx(expected, abs=1e-9)
    assert wind_y[round(15.0 / 0.004)] == pytest.approx(8.0)  # after the ramp and the gust
    # gust from West (blows -y) at 12 s for 2 s, peak at 13 s, when the ramp reaches 8
    assert wind_y[round(13.0 / 0.004)] == pytest.approx(8.0 - 4.0, abs=0.01)
    assert wind_y[round(12.5 / 0.004)] == pytest.approx(5.0 + 2.5 - 2.0, abs=0.02)
    # rotor 3 at 70 % from 20 s
    assert np.array_equal(e[round(19.996 / 0.004), E_MUL:], [1, 1, 1, 1])
    assert np.array_equal(e[round(20.0 / 0.004), E_MUL:], [1, 1, 0.7, 1])
    # push 3 m/s^2 East for 0.5 s from 25 s: model -y force m a
    m = VehicleParams().m
    push = e[(t >= 25.0 - 1e-9) & (t < 25.5 - 1e-9), E_FORCE + 1]
    assert len(push) == 125 and np.allclose(push, -3.0 * m)
    assert np.all(e[(t >= 25.5 - 1e-9) & (t < 26.0 - 1e-9), E_FORCE : E_FORCE + 3] == 0.0)
    assert env.get_param("SIM_SHOVE_TIME") == 0.0 and env.get_param("SIM_TWIST_TIME") == 0.0
    assert runner.done and runner.next_time is None
    assert log[0] == "t=2.000 set SIM_WIND_SPD = 5, SIM_WIND_DIR = 90"
    assert log[1] == "t=10.000 ramp SIM_WIND_SPD 5 -> 8 over 3 s"
    assert log[2] == "t=12.000 gust 4 m/s from 270 deg for 2 s"
    assert log[3] == "t=13.000 ramp of SIM_WIND_SPD done at 8"
    assert log[4] == "t=20.000 rotor 3 thrust x0.7 (SIM_ENGINE_FAIL = 4)"
    assert log[5] == "t=25.000 push (0, 3, 0) m/s^2 NED for 0.5 s (side push)"
    assert log[6].startswith("t=26.000 twist (0, 0, 20) rad/s^2 FRD")
    assert len(log) == 7


def test_runner_catches_up_and_set_cancels_ramp():
    text = """
[[event]]
t = 1.0
ramp = { SIM_WIND_SPD = 10.0, SIM_WIND_TURB = 1.0 }
duration = 4.0
[[event]]
t = 2.0
set = { SIM_WIND_SPD = 2.0 }
[[event]]
t = 3.0
fail_rotor = [1, 2]
"""
    env = Environment(VehicleParams(), np.random.default_rng(0))
    runner = ScenarioRunner(Scenario.parse(text, "r"))
    assert runner.next_time == 1.0
    assert runner.apply(0.5, env) == []
    runner.apply(1.5, env)
    assert env.get_param("SIM_WIND_SPD") == pytest.approx(1.25)
    runner.apply(4.0, env)  # jumped: the set (2 s) cancelled the speed ramp, the fault applied
    assert env.get_param("SIM_WIND_SPD") == 2.0
    assert env.get_param("SIM_WIND_TURB") == pytest.approx(0.75)
    assert env.get_param("SIM_ENGINE_FAIL") == 3.0 and env.get_param("SIM_ENGINE_MUL") == 0.0
    assert not runner.done
    log = runner.apply(9.0, env)
    assert env.get_param("SIM_WIND_TURB") == 1.0 and runner.done
    assert log == ["t=5.000 ramp of SIM_WIND_TURB done at 1"]


def test_same_seed_and_scenario_give_the_same_environment():
    text = EXAMPLE.replace("t = 2.0 ", "t = 0.2 ").replace(
        "SIM_WIND_DIR = 90.0", "SIM_WIND_DIR = 90.0, SIM_WIND_TURB = 1.5, SIM_FORCE_RND = 0.3"
    )
    sc = Scenario.parse(text, "det")
    a = _fly(sc, seed=sc.seed, t_end=3.0)[2]
    b = _fly(Scenario.parse(text, "det"), seed=sc.seed, t_end=3.0)[2]
    c = _fly(sc, seed=sc.seed + 1, t_end=3.0)[2]
    assert np.array_equal(a, b)
    assert np.abs(a[:, E_WIND + 2]).max() > 0.05  # turbulence really on
    assert not np.allclose(a[:, :6], c[:, :6])
