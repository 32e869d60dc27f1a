"""Rebooting the simulator over its link: a new run at t = 0 in the same process, as a fresh start would be.

A ground station reboots a vehicle with MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN; ArduPilot's SITL carries
it out by re-executing itself with its own command line (``HAL_SITL::actually_reboot``), so the
reboot re-reads everything a start reads. ``quad-sitl`` does the same without a new process (the
interpreter, the imported modules and the compiled kernels stay; they cost as much as the flight
itself to load): the autopilot relays the reboot on the simulator link as a COMMAND_LONG to the
simulator's component (SITL_COMPONENT_ID), and

- param1 = 1 (reboot; anything else is UNSUPPORTED), param5 / param6 = the new seed's low and high
  16 bits (a float32 parameter holds an integer exactly only up to 2^24; campaign seeds have 31 bits),
- the scenario file given by ``--scenario`` is read again (a changed file is the new scenario; one
  that does not parse refuses the reboot with DENIED and the run goes on),
- the running ``SimServer`` stops as at SIGTERM (its socket closed, its ground-truth log written,
  its counters printed), a new one is built from the command line's ``ServerConfig`` with the new
  seed and scenario: t = 0, the vehicle at rest at home, every SIM_* parameter at its default
  (SIM_SPEEDUP and SIM_HOLD_T at the command line's), the battery full, no failure injected,
- the new server binds the same port and only then sends COMMAND_ACK (ACCEPTED) to the requester,
  so the autopilot that starts over after the ACK finds a simulator to talk to. The new server
  waits for the first packet of its autopilot, as a fresh one does.

So a rebooted simulator is a fresh ``SimServer(config)``: the same seed and scenario fly bit for
bit as in a new process (tests/test_reset.py).
"""

from __future__ import annotations

import dataclasses
import math
import signal
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from sitl.scenario import Scenario, ScenarioError
from sitl.server import ServerConfig, SimServer, StopRequested

SEED_LIMIT = 1 << 32
"""Seeds a reboot can carry: two 16-bit halves in param5 and param6."""


@dataclass(frozen=True)
class BootArgs:
    """What a start reads and a reboot reads again: the command line's configuration and scenario file."""

    config: ServerConfig
    """The server's configuration as the command line gave it (its seed and scenario are a reboot's to change)."""
    scenario_path: Path | None = None
    """``--scenario``: read again at every reboot."""


@dataclass(frozen=True)
class Reboot:
    """An accepted reboot: the next run's configuration and whom to acknowledge."""

    config: ServerConfig
    peer: tuple[str, int] | None
    """Address the request came from (the COMMAND_ACK goes there)."""
    requester: tuple[int, int]
    """(system, component) of the requester."""


def seed_params(seed: int) -> tuple[float, float]:
    """(param5, param6) carrying ``seed``: its low and high 16 bits, each exact in a float32."""
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < SEED_LIMIT:
        raise ValueError(f"a reboot's seed must be an integer 0..{SEED_LIMIT - 1}, got {seed!r}")
    return float(seed & 0xFFFF), float(seed >> 16)


def seed_from_params(p5: float, p6: float) -> int:
    """The seed of ``seed_params``; ValueError if the halves are not whole numbers 0..65535."""
    for p in (p5, p6):
        if not (math.isfinite(p) and p == math.floor(p) and 0 <= p <= 0xFFFF):
            raise ValueError(f"param5 and param6 must be the seed's 16-bit halves (0..65535), got {p5!r}, {p6!r}")
    return int(p5) | (int(p6) << 16)


def reboot_config(boot: BootArgs, params: tuple[float, ...]) -> ServerConfig:
    """The configuration a reboot with COMMAND_LONG ``params`` starts: ValueError with the reason to refuse it."""
    seed = seed_from_params(params[4], params[5])
    scenario: Scenario | None = None
    if boot.scenario_path is not None:
        try:
            scenario = Scenario.load(boot.scenario_path)
        except ScenarioError as exc:
            raise ValueError(str(exc)) from None
    return dataclasses.replace(boot.config, seed=seed, scenario=scenario)


def on_reboot_command(server: SimServer, msg: Any) -> None:
    """MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN on the simulator link (called by ``SimServer._on_command``).

    Accepted: the server stops at the end of this datagram and ``serve`` builds the next one (which
    acknowledges). Refused (not param1 = 1, a bad seed, a scenario file that no longer parses, a
    server not started by ``serve``): COMMAND_ACK at once and the run goes on.
    """
    boot: BootArgs | None = getattr(server, "boot_args", None)
    result = mavlink.MAV_RESULT_UNSUPPORTED
    if boot is not None and _rounded(msg.params[0]) == 1:
        try:
            config = reboot_config(boot, msg.params)
        except ValueError as exc:
            server._warn(f"reboot refused: {exc}")
            result = mavlink.MAV_RESULT_DENIED
        else:
            server.reboot = Reboot(config, server._peer, (msg.source_system, msg.source_component))
            server._say(f"t = {server.time_usec / 1e6:.3f} s: reboot requested (seed {config.seed})")
            server.request_stop()
            return
    if server._peer is not None:
        server._send(server.encoder.command_ack(msg.command, result, msg.source_system, msg.source_component))


def _rounded(x: float) -> int | None:
    return int(x + 0.5) if math.isfinite(x) and abs(x) < 2.0**31 else None


def acknowledge(server: SimServer, reboot: Reboot) -> None:
    """The COMMAND_ACK of an accepted reboot, from the new server (its port is bound again)."""
    if reboot.peer is not None:
        ack = server.encoder.command_ack(mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, mavlink.MAV_RESULT_ACCEPTED,
                                         *reboot.requester)
        try:
            server.sock.sendto(ack, reboot.peer)
        except OSError:  # the requester is gone; its retry reaches this server, which reboots again
            server.counters.send_errors += 1


def serve(boot: BootArgs) -> int:
    """Run servers until one stops without a reboot: the simulator process's life. Exit code as ``SimServer.run``.

    SIGINT and SIGTERM stop the current server (as ``install_signal_handlers``) and end the
    process also when they come between two runs.
    """
    state: dict[str, Any] = {"server": None, "stop": False}

    def handler(signum: int, frame: Any) -> None:
        state["stop"] = True
        server = state["server"]
        if server is None or server._stopping:
            return  # between two runs, or already shutting down: let the log be written
        server.request_stop()
        if server._serving:
            raise StopRequested()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    config, reboot = boot.config, None
    while True:
        try:
            server = SimServer(config)
        except OSError as exc:
            print(f"quad-sitl: error: {exc}", file=sys.stderr)
            return 1
        server.boot_args = boot
        server.reboot = None
        state["server"] = server
        print(server.describe(), file=sys.stderr, flush=True)
        if reboot is not None:
            acknowledge(server, reboot)
        if state["stop"]:
            server.close()
            return 0
        code = server.run()
        reboot = server.reboot
        if reboot is None or code != 0 or state["stop"]:
            return code
        config = reboot.config
