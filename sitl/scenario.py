"""Scenario files: timed disturbance events (TOML) and the runner that applies them to an Environment.

A scenario is a list of ``[[event]]`` tables, each with a time ``t`` (s, >= 0, strictly
increasing) and exactly one action. Times are the environment's: simulated seconds since the
vehicle first armed (sitl.server starts the environment clock there, so a flight does not depend
on how long it waited on the ground)::

    seed = 42                                           # optional; the server's --seed wins
    [[event]]
    t = 2.0
    set = { SIM_WIND_SPD = 5.0, SIM_WIND_DIR = 90.0 }   # SIM_* parameters, at once
    [[event]]
    t = 10.0
    ramp = { SIM_WIND_SPD = 8.0 }                       # linear from the value at t, over duration
    duration = 3.0
    [[event]]
    t = 12.0
    gust = { speed = 4.0, direction = 270.0, duration = 2.0 }   # 1-cosine gust, m/s, deg from, s
    [[event]]
    t = 20.0
    fail_rotor = 3                                      # rotor 1..4, or a list of them
    multiplier = 0.7                                    # thrust multiplier (default 0 = dead), shared
    [[event]]
    t = 25.0
    push = { x = 0.0, y = 3.0, z = 0.0, duration = 0.5 }    # m/s^2 NED for duration s
    [[event]]
    t = 30.0
    twist = { x = 0.0, y = 0.0, z = 20.0, duration = 0.2 }  # rad/s^2 body FRD for duration s

An event may carry a ``note`` (text) that the runner's description repeats. Other top-level
tables (e.g. ``[campaign]``) are kept verbatim in ``Scenario.extra`` for other tools.
Everything is checked on load; errors name the file, the line and the field.

Parsing is pure (text in, values out); only ``Scenario.load`` reads a file.
"""

from __future__ import annotations

import math
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, Mapping, Union

from sitl.environment import SIM_PARAM_BY_NAME, Environment, validate_sim_param

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib


class ScenarioError(ValueError):
    """A scenario file that cannot be used; the message names the file, line and field."""


@dataclass(frozen=True)
class SetEvent:
    """Set SIM_* parameters at t."""

    t: float
    """Sim time, s."""
    params: tuple[tuple[str, float], ...]
    """(name, value) pairs, applied in file order."""
    line: int = 0
    """Line of the event's [[event]] header (0 = unknown)."""
    note: str = ""


@dataclass(frozen=True)
class RampEvent:
    """Move SIM_* parameters linearly from their values at t to targets at t + duration."""

    t: float
    """Sim time, s."""
    params: tuple[tuple[str, float], ...]
    """(name, target) pairs."""
    duration: float
    """Length of the ramp, s."""
    line: int = 0
    note: str = ""


@dataclass(frozen=True)
class GustEvent:
    """A 1-cosine discrete gust starting at t."""

    t: float
    """Sim time, s."""
    speed: float
    """Peak speed, m/s."""
    direction: float
    """Direction it blows from, deg (0 = from North)."""
    duration: float
    """Length, s."""
    line: int = 0
    note: str = ""


@dataclass(frozen=True)
class RotorFailEvent:
    """Scale the thrust of some rotors (SIM_ENGINE_FAIL bits are added, SIM_ENGINE_MUL set)."""

    t: float
    """Sim time, s."""
    rotors: tuple[int, ...]
    """Rotor numbers 1..4 (docs/conventions.md numbering)."""
    multiplier: float
    """Thrust multiplier, shared by every failed rotor (0 = dead)."""
    line: int = 0
    note: str = ""


@dataclass(frozen=True)
class PushEvent:
    """A push: an acceleration in NED for a duration (SIM_SHOVE_*)."""

    t: float
    """Sim time, s."""
    accel_ned: tuple[float, float, float]
    """Acceleration North, East, Down, m/s^2."""
    duration: float
    """Length, s."""
    line: int = 0
    note: str = ""


@dataclass(frozen=True)
class TwistEvent:
    """A twist: an angular acceleration in body FRD for a duration (SIM_TWIST_*)."""

    t: float
    """Sim time, s."""
    alpha_frd: tuple[float, float, float]
    """Angular acceleration about forward, right, down, rad/s^2."""
    duration: float
    """Length, s."""
    line: int = 0
    note: str = ""


ScenarioEvent = Union[SetEvent, RampEvent, GustEvent, RotorFailEvent, PushEvent, TwistEvent]

_ACTIONS = ("set", "ramp", "gust", "fail_rotor", "push", "twist")
# Keys each action allows besides t, note and the action itself.
_COMPANIONS = {"set": (), "ramp": ("duration",), "gust": (), "fail_rotor": ("multiplier",), "push": (), "twist": ()}
_HEADER = re.compile(r"^\s*\[\[\s*event\s*\]\]")


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


class _Locator:
    """Line numbers of events and their fields, found by scanning the text for [[event]] headers."""

    def __init__(self, text: str, source: str) -> None:
        self.source = source
        self.lines = text.splitlines()
        self.headers = [i + 1 for i, line in enumerate(self.lines) if _HEADER.match(line)]

    def header(self, index: int) -> int:
        return self.headers[index] if index < len(self.headers) else 0

    def field_line(self, index: int, key: str) -> int:
        """Line of ``key = ...`` inside event ``index``'s block, else its header line."""
        start = self.header(index)
        if not start:
            return 0
        end = self.headers[index + 1] - 1 if index + 1 < len(self.headers) else len(self.lines)
        pattern = re.compile(rf"^\s*{re.escape(key)}\s*=")
        for n in range(start, end):
            line = self.lines[n]
            if re.match(r"^\s*\[", line):  # another table starts: the event's block is over
                break
            if pattern.match(line):
                return n + 1
        return start

    def error(self, index: int | None, key: str | None, message: str) -> ScenarioError:
        line = 0
        if index is not None:
            line = self.field_line(index, key.split(".")[0]) if key else self.header(index)
        where = f"{self.source}:{line}" if line else self.source
        what = f"event {index + 1}" if index is not None else "scenario"
        if key:
            what += f", field '{key}'"
        return ScenarioError(f"{where}: {what}: {message}")


@dataclass(frozen=True)
class Scenario:
    """A validated scenario: its events in time order, an optional seed, and unknown tables."""

    events: tuple[ScenarioEvent, ...]
    seed: int | None = None
    """Random seed from the file (the server's --seed overrides it)."""
    extra: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))
    """Top-level tables this module does not interpret (e.g. [campaign]), as parsed."""
    source: str = "<scenario>"
    """Where it came from (file path or a name), for messages."""

    @classmethod
    def load(cls, path: str | Path) -> "Scenario":
        """Read and validate a scenario file (ScenarioError on any problem)."""
        p = Path(path)
        try:
            text = p.read_text(encoding="utf-8")
        except OSError as e:
            raise ScenarioError(f"{p}: cannot read scenario file: {e.strerror or e}") from None
        except UnicodeDecodeError as e:
            raise ScenarioError(f"{p}: not UTF-8 text: {e}") from None
        return cls.parse(text, str(p))

    @classmethod
    def parse(cls, text: str, source_name: str = "<scenario>") -> "Scenario":
        """Validate scenario TOML text; ``source_name`` is used in error messages."""
        loc = _Locator(text, source_name)
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as e:
            raise ScenarioError(f"{source_name}: not valid TOML: {e}") from None
        seed = data.get("seed")
        if seed is not None and (not isinstance(seed, int) or isinstance(seed, bool) or seed < 0):
            raise loc.error(None, "seed", f"must be a non-negative integer, got {seed!r}")
        extra: dict[str, Any] = {}
        for key, value in data.items():
            if key in ("seed", "event"):
                continue
            is_table = isinstance(value, dict) or (
                isinstance(value, list) and value and all(isinstance(v, dict) for v in value)
            )
            if not is_table:
                raise loc.error(None, key, "unknown top-level key (expected 'seed', [[event]] or a table)")
            extra[key] = value
        raw = data.get("event", [])
        if not isinstance(raw, list) or not all(isinstance(e, dict) for e in raw):
            raise loc.error(None, "event", "must be a list of [[event]] tables")
        events: list[ScenarioEvent] = []
        last_t = -math.inf
        for i, ev in enumerate(raw):
            event = _parse_event(ev, i, loc)
            if event.t <= last_t:
                raise loc.error(i, "t", f"t = {event.t:g} s must be later than the previous event's t = {last_t:g} s")
            last_t = event.t
            events.append(event)
        return cls(tuple(events), seed, MappingProxyType(extra), source_name)


def _parse_event(ev: dict, i: int, loc: _Locator) -> ScenarioEvent:
    actions = [a for a in _ACTIONS if a in ev]
    if len(actions) != 1:
        found = ", ".join(actions) if actions else "none"
        raise loc.error(i, None, f"needs exactly one action of {', '.join(_ACTIONS)} (found: {found})")
    action = actions[0]
    allowed = {"t", "note", action, *_COMPANIONS[action]}
    for key in ev:
        if key not in allowed:
            raise loc.error(i, key, f"unknown key for a '{action}' event (allowed: {', '.join(sorted(allowed))})")
    if "t" not in ev:
        raise loc.error(i, "t", "missing: every event needs a sim time t (s)")
    t = ev["t"]
    if not _is_number(t) or not math.isfinite(t) or t < 0:
        raise loc.error(i, "t", f"must be a finite number of seconds >= 0, got {t!r}")
    t = float(t)
    note = ev.get("note", "")
    if not isinstance(note, str):
        raise loc.error(i, "note", f"must be text, got {note!r}")
    line = loc.header(i)
    body = ev[action]

    def number(value: Any, key: str, lo: float, hi: float, unit: str) -> float:
        if not _is_number(value) or not math.isfinite(value) or not lo <= value <= hi:
            raise loc.error(i, key, f"must be a number in [{lo:g}, {hi:g}] {unit}, got {value!r}")
        return float(value)

    def table(keys: dict[str, bool]) -> dict:
        """The action's inline table, checked for unknown and missing keys (keys: name -> required)."""
        if not isinstance(body, dict):
            raise loc.error(i, action, f"must be a table like {{ {', '.join(f'{k} = ...' for k in keys)} }}")
        for k in body:
            if k not in keys:
                raise loc.error(i, f"{action}.{k}", f"unknown key (allowed: {', '.join(keys)})")
        for k, required in keys.items():
            if required and k not in body:
                raise loc.error(i, f"{action}.{k}", "missing")
        return body

    if action in ("set", "ramp"):
        if not isinstance(body, dict) or not body:
            raise loc.error(i, action, "must be a non-empty table of SIM_* parameters, e.g. { SIM_WIND_SPD = 5.0 }")
        params = []
        for name, value in body.items():
            key = f"{action}.{name}"
            d = SIM_PARAM_BY_NAME.get(name)
            if d is None:
                try:
                    validate_sim_param(name, 0.0)
                except ValueError as e:
                    raise loc.error(i, key, str(e)) from None
            if action == "ramp" and (d.integer or d.trigger):
                raise loc.error(i, key, "cannot be ramped (a bit mask or an event trigger); use 'set'")
            if name == "SIM_GUST_START" and _is_number(value) and value > 0:
                raise loc.error(i, key, "use a 'gust' event (or -1 = now); a future time would bypass the event order")
            try:
                params.append((name, validate_sim_param(name, value)))
            except ValueError as e:
                raise loc.error(i, key, str(e)) from None
        if action == "set":
            return SetEvent(t, tuple(params), line, note)
        if "duration" not in ev:
            raise loc.error(i, "duration", "missing: a ramp needs a duration (s)")
        duration = number(ev["duration"], "duration", 1e-3, 1e6, "s")
        return RampEvent(t, tuple(params), duration, line, note)
    if action == "gust":
        b = table({"speed": True, "direction": True, "duration": True})
        return GustEvent(
            t,
            _checked_param(loc, i, "gust.speed", "SIM_GUST_SPD", b["speed"]),
            _checked_param(loc, i, "gust.direction", "SIM_GUST_DIR", b["direction"]),
            _checked_param(loc, i, "gust.duration", "SIM_GUST_DUR", b["duration"]),
            line,
            note,
        )
    if action == "fail_rotor":
        rotors = body if isinstance(body, list) else [body]
        if not rotors or not all(isinstance(r, int) and not isinstance(r, bool) and 1 <= r <= 4 for r in rotors):
            raise loc.error(i, "fail_rotor", f"must be a rotor number 1..4 or a list of them, got {body!r}")
        multiplier = _checked_param(loc, i, "multiplier", "SIM_ENGINE_MUL", ev.get("multiplier", 0.0))
        return RotorFailEvent(t, tuple(sorted(set(rotors))), multiplier, line, note)
    # push, twist
    b = table({"x": False, "y": False, "z": False, "duration": True})
    prefix = "SIM_SHOVE" if action == "push" else "SIM_TWIST"
    vec = tuple(_checked_param(loc, i, f"{action}.{k}", f"{prefix}_{k.upper()}", b.get(k, 0.0)) for k in "xyz")
    duration = b["duration"]
    if not _is_number(duration) or not 0 < duration <= 60.0:
        raise loc.error(i, f"{action}.duration", f"must be a number of seconds in (0, 60], got {duration!r}")
    cls = PushEvent if action == "push" else TwistEvent
    return cls(t, vec, float(duration), line, note)  # type: ignore[arg-type]


def _checked_param(loc: _Locator, i: int, key: str, param: str, value: Any) -> float:
    """A field that becomes SIM_* parameter ``param``: the parameter's own range applies."""
    try:
        return validate_sim_param(param, value)
    except ValueError as e:
        raise loc.error(i, key, str(e)) from None


@dataclass
class _Ramp:
    name: str
    start_t: float
    start_value: float
    target: float
    duration: float

    def value(self, t: float) -> float:
        f = min(max((t - self.start_t) / self.duration, 0.0), 1.0)
        return self.start_value + (self.target - self.start_value) * f


class ScenarioRunner:
    """Applies a scenario's events to an Environment as sim time passes.

    Call ``apply(t, env)`` at each step boundary before ``env.step``. Events due at or before t
    are applied in file order (several at once if the caller jumped ahead); ramps in progress
    are advanced. A 'set' or a new ramp of a parameter cancels a ramp of it in progress.
    """

    _EPS = 1e-9  # sim times are sums of periods: tolerate rounding so an event at 2.0 fires at 2.0

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self._next = 0
        self._ramps: dict[str, _Ramp] = {}

    @property
    def done(self) -> bool:
        """Every event applied and no ramp in progress."""
        return self._next >= len(self.scenario.events) and not self._ramps

    @property
    def next_time(self) -> float | None:
        """Sim time of the next event not yet applied, or None."""
        events = self.scenario.events
        return events[self._next].t if self._next < len(events) else None

    def apply(self, t: float, env: Environment) -> list[str]:
        """Apply everything due at or before sim time t; return what was applied, for the log."""
        log: list[str] = []
        events = self.scenario.events
        while self._next < len(events) and events[self._next].t <= t + self._EPS:
            event = events[self._next]
            self._next += 1
            text = self._apply_event(event, t, env)
            log.append(f"t={event.t:.3f} {text}" + (f" ({event.note})" if event.note else ""))
        for name in list(self._ramps):
            ramp = self._ramps[name]
            env.set_param(name, ramp.value(t))
            if t + self._EPS >= ramp.start_t + ramp.duration:
                del self._ramps[name]
                log.append(f"t={ramp.start_t + ramp.duration:.3f} ramp of {name} done at {ramp.target:g}")
        return log

    def _apply_event(self, event: ScenarioEvent, t: float, env: Environment) -> str:
        if isinstance(event, SetEvent):
            for name, value in event.params:
                self._ramps.pop(name, None)
                env.set_param(name, value)
            return "set " + ", ".join(f"{n} = {v:g}" for n, v in event.params)
        if isinstance(event, RampEvent):
            parts = []
            for name, target in event.params:
                start = env.get_param(name)
                self._ramps[name] = _Ramp(name, event.t, start, target, event.duration)
                parts.append(f"{name} {start:g} -> {target:g}")
            return f"ramp {', '.join(parts)} over {event.duration:g} s"
        if isinstance(event, GustEvent):
            env.set_param("SIM_GUST_SPD", event.speed)
            env.set_param("SIM_GUST_DIR", event.direction)
            env.set_param("SIM_GUST_DUR", event.duration)
            env.set_param("SIM_GUST_START", -1.0)
            return f"gust {event.speed:g} m/s from {event.direction:g} deg for {event.duration:g} s"
        if isinstance(event, RotorFailEvent):
            mask = int(env.get_param("SIM_ENGINE_FAIL"))
            for r in event.rotors:
                mask |= 1 << (r - 1)
            env.set_param("SIM_ENGINE_MUL", event.multiplier)
            env.set_param("SIM_ENGINE_FAIL", float(mask))
            rotors = ", ".join(str(r) for r in event.rotors)
            return f"rotor {rotors} thrust x{event.multiplier:g} (SIM_ENGINE_FAIL = {mask})"
        prefix, unit, vec = (
            ("SIM_SHOVE", "m/s^2 NED", event.accel_ned)
            if isinstance(event, PushEvent)
            else ("SIM_TWIST", "rad/s^2 FRD", event.alpha_frd)
        )
        for axis, value in zip("XYZ", vec):
            env.set_param(f"{prefix}_{axis}", value)
        env.set_param(f"{prefix}_TIME", event.duration * 1000.0)
        kind = "push" if isinstance(event, PushEvent) else "twist"
        return f"{kind} ({vec[0]:g}, {vec[1]:g}, {vec[2]:g}) {unit} for {event.duration:g} s"
