"""Rebooting the autopilot (and its simulator) on a ground station's request, in the same process.

A ground station reboots a vehicle with MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN (common.xml); PX4
accepts param1 = 1 when disarmed, answers COMMAND_ACK and resets the board, ArduPilot's SITL
re-executes itself with its own command line (``HAL_SITL::actually_reboot``). quad-autopilot does
the latter without a new process (the imported modules and compiled kernels stay loaded, which is
what a process start spends its time on):

- param1 = 1: reboot the autopilot (0: nothing to do, ACCEPTED, as PX4; 2 shutdown and 3
  bootloader: UNSUPPORTED). Refused with DENIED while armed, as PX4 refuses it.
- param3 = 1 with param4 = SITL_COMPONENT_ID (or 0, every component): reboot the simulator too
  (MAVLink's "component action"), with param5 / param6 = its new seed's 16-bit halves
  (``sitl.reset.seed_params``); the simulator starts a new run at t = 0, re-reading its scenario file.
- The COMMAND_ACK (ACCEPTED) goes out, the loop ends, every socket is closed, and the start-up
  runs again from the command line (``--wipe`` included: the state folder is wiped again, as at
  the first start); the new ``AutopilotApp`` is built only after the simulator acknowledged its own
  reboot, so the first state it sees is the new run's t = 0. A rebooted pair is a fresh pair.

``accept`` is the command's check (pure), ``quiesce`` what the accepting app does at once,
``reboot_simulator`` the relay the start-up makes before the new app is built.
"""

from __future__ import annotations

import math
import socket
import time
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from autopilot.flight import CommandResult
from quadcore.wire.ports import AUTOPILOT_COMPONENT_ID, SITL_COMPONENT_ID

SIM_ACK_TIMEOUT_S = 10.0
"""Wall seconds the relay waits for the simulator's COMMAND_ACK (it builds its new run first)."""
SIM_RETRY_S = 0.5
"""A relayed reboot not acknowledged within this time is sent again."""


@dataclass(frozen=True)
class RebootRequest:
    """An accepted MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN."""

    simulator: bool
    """Reboot the simulator too (param3 = 1 for its component)."""
    sim_params: tuple[float, float] = (0.0, 0.0)
    """param5, param6 as relayed to the simulator: its new seed's halves."""


def _whole(x: float, low: int, high: int) -> bool:
    return math.isfinite(x) and x == math.floor(x) and low <= x <= high


def accept(p1: float, p3: float, p4: float, p5: float, p6: float,
           armed: bool) -> tuple[RebootRequest | None, CommandResult]:
    """Check a reboot request: (the request to carry out, or None; the COMMAND_ACK's result and text)."""
    if p1 == 0.0 and p3 == 0.0:
        return None, CommandResult(mavlink.MAV_RESULT_ACCEPTED)  # PX4: 0 = do nothing for the autopilot
    if p1 != 1.0:
        return None, CommandResult(mavlink.MAV_RESULT_UNSUPPORTED,
                                   "Reboot: only param1 = 1 (reboot) is supported; shut down by ending the process")
    simulator = p3 == 1.0 and p4 in (0.0, float(SITL_COMPONENT_ID))
    if p3 != 0.0 and not simulator:
        return None, CommandResult(mavlink.MAV_RESULT_UNSUPPORTED,
                                   f"Reboot: component action {p3:g} for component {p4:g} not supported")
    if simulator and not (_whole(p5, 0, 0xFFFF) and _whole(p6, 0, 0xFFFF)):
        return None, CommandResult(mavlink.MAV_RESULT_DENIED,
                                   "Reboot denied: param5/param6 must be the simulator seed's 16-bit halves")
    if armed:
        return None, CommandResult(mavlink.MAV_RESULT_DENIED, "Reboot denied: disarm first")
    return RebootRequest(simulator, (float(p5), float(p6)) if simulator else (0.0, 0.0)), \
        CommandResult(mavlink.MAV_RESULT_ACCEPTED)


def quiesce(app: Any) -> None:
    """What an app does on accepting a reboot: nothing more from this simulator run, then the loop ends.

    The simulator link is closed at once, so a state already waiting is never stepped or streamed
    to the ground stations (its time belongs to the run being ended).
    """
    try:
        app.selector.unregister(app.sim.fileno())
    except (KeyError, ValueError):
        pass
    app.sim.close()
    app.request_stop()


def reboot_simulator(host: str, port: int, sysid: int, request: RebootRequest,
                     timeout: float = SIM_ACK_TIMEOUT_S) -> int | None:
    """Relay the reboot to the simulator at (host, port) and wait for its COMMAND_ACK; its MAV_RESULT (None: no answer).

    From a socket of its own: the old app's are closed, and the new app must not exist before the
    simulator's new run does. States the simulator sends meanwhile are not answered (so it does not step).
    """
    enc = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=AUTOPILOT_COMPONENT_ID)
    dec = mavlink.MAVLink(None)
    dec.robust_parsing = True
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind((host, 0))
        sock.connect((host, port))
        end = time.monotonic() + timeout
        confirmation = 0
        while time.monotonic() < end:
            cmd = enc.command_long_encode(sysid, SITL_COMPONENT_ID, mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN,
                                          confirmation, 1, 0, 0, 0, *request.sim_params, 0)
            try:
                sock.send(cmd.pack(enc))
            except OSError:  # nothing bound there yet (ECONNREFUSED of an earlier send): retried
                pass
            confirmation = min(confirmation + 1, 255)
            retry = time.monotonic() + SIM_RETRY_S
            while (left := min(retry, end) - time.monotonic()) > 0:
                sock.settimeout(left)
                try:
                    data = sock.recv(65535)
                except TimeoutError:
                    break
                except OSError:
                    time.sleep(min(0.01, left))
                    continue
                for msg in dec.parse_buffer(data) or []:
                    if (msg.get_type() == "COMMAND_ACK" and msg.command == mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN
                            and msg.target_system == sysid):
                        return int(msg.result)
    return None
