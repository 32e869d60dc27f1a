"""``quad-sim``: start a simulated vehicle (like ArduPilot's sim_vehicle.py) and the user-facing jobs.

    quad-sim [run] [--instance N] [--speedup S] [--home LAT,LON,ALT,HDG] [--seed N] [--scenario FILE]
                   [--state-dir DIR] [--out CONN ...] [--no-default-links]
    quad-sim fly MISSION_FILE [--speedup S] [--instance N] [--out DIR] [--scenario FILE] [--seed N]
                 [--timeout SIMSECONDS] [--param NAME=VALUE ...] [--default-links] [--link CONN ...]
    quad-sim campaign SCENARIO.toml [--runs N] [--jobs J] [--scheduler tcp://HOST:PORT] [--out DIR]
    quad-sim reproduce [SECTION ...] [--out DIR] ...     (see quad-sim reproduce --help)
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import threading
from pathlib import Path
from typing import Sequence

_COMMANDS = ("run", "fly", "campaign", "reproduce")


def _param(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}")
    try:
        number = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{name}: {value!r} is not a number") from None
    if not math.isfinite(number):
        raise argparse.ArgumentTypeError(f"{name}: value must be finite")
    return name.strip(), number


def _speedup(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not v >= 0 or math.isinf(v):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0 (0 = as fast as possible), got {text!r}")
    return v


def _non_negative_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {v}")
    return v


def _positive_int(text: str) -> int:
    v = _non_negative_int(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {v}")
    return v


def _add_vehicle_options(p: argparse.ArgumentParser, speedup: float, instance_default: int | None) -> None:
    p.add_argument("--instance", type=_non_negative_int, default=instance_default,
                   help="instance N: vehicle N+1, simulator port 4560+N, API port 14540+N"
                   + (" (default: a free one)" if instance_default is None else f" (default {instance_default})"))
    p.add_argument("--speedup", type=_speedup, default=speedup,
                   help=f"simulated seconds per wall second, 0 = as fast as possible (default {speedup:g})")
    p.add_argument("--home", default=None, help="LAT,LON,ALT[,HDG] of the start (default -35.363261,149.165230,584,0)")
    p.add_argument("--seed", type=_non_negative_int, default=0, help="simulator random seed (default 0)")
    p.add_argument("--scenario", type=Path, default=None, help="scenario TOML file of timed disturbances")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="quad-sim",
        description="Simulated MAVLink quadcopter: start one (default), fly a mission file, run a Monte Carlo "
                    "campaign, or reproduce the paper.",
    )
    sub = parser.add_subparsers(dest="command", metavar="{run,fly,campaign,reproduce}")

    run = sub.add_parser("run", help="start the simulator and the autopilot and wait for ground stations (default)",
                         description="Start the simulator and the autopilot of one vehicle; Ctrl-C stops both.")
    _add_vehicle_options(run, 1.0, 0)
    run.add_argument("--state-dir", type=Path, default=None,
                     help="the autopilot's persistent parameters and mission (default: quad-autopilot's, "
                          "$XDG_STATE_HOME or ~/.local/state, then quadsim/vehicle-{N+1})")
    run.add_argument("--out", action="append", default=[], metavar="CONN",
                     help="extra autopilot link, a pymavlink connection string (udpout:HOST:PORT, udpin:..., tcpin:...); "
                          "may repeat")
    run.add_argument("--no-default-links", action="store_true",
                     help="do not send to 127.0.0.1:14550 and 127.0.0.1:14540+N")

    fly = sub.add_parser("fly", help="fly a mission file on a new vehicle and report how it went",
                         description="Fly a QGC WPL 110 mission file as a ground station over MAVLink; writes track.csv, "
                                     "path.png, summary.json and flight.tlog. Exit code 0 if the mission completed.")
    fly.add_argument("mission", type=Path, help="QGC WPL 110 mission file")
    _add_vehicle_options(fly, 10.0, None)
    fly.add_argument("--out", type=Path, default=Path("out/fly"), help="output folder (default out/fly)")
    fly.add_argument("--timeout", type=float, default=600.0, help="give up after this many simulated seconds (default 600)")
    fly.add_argument("--param", type=_param, action="append", default=[], metavar="NAME=VALUE",
                     help="set a vehicle parameter before the flight (e.g. SIM_WIND_SPD=4); may repeat")
    fly.add_argument("--default-links", action="store_true",
                     help="also send to 14550 / 14540+N, to watch the flight in QGroundControl")
    fly.add_argument("--link", action="append", default=[], metavar="CONN", help="extra autopilot link; may repeat")

    camp = sub.add_parser("campaign", help="Monte Carlo runs of a mission over seeds and parameter ranges",
                          description="Run the [campaign] of a scenario file; writes report.md, report.json and plots. "
                                      "Exit code 1 if any run fails a criterion.")
    camp.add_argument("scenario", type=Path, help="scenario TOML file with a [campaign] table")
    camp.add_argument("--runs", type=_positive_int, default=None, help="number of runs (default: the file's, else 10)")
    camp.add_argument("--jobs", type=_positive_int, default=1, help="runs in parallel on this machine (default 1)")
    camp.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT", help="run on this Dask scheduler instead")
    camp.add_argument("--out", type=Path, default=Path("out/campaign"), help="report folder (default out/campaign)")
    camp.add_argument("--seed", type=_non_negative_int, default=None, help="base seed (default: the file's, else 0)")
    camp.add_argument("--speedup", type=_speedup, default=None, help="simulator speed-up (default: the file's, else 0)")
    camp.add_argument("--no-progress", action="store_true", help="no progress bar")

    sub.add_parser("reproduce", help="reproduce the paper's experiments (quad-sim reproduce --help)", add_help=False)
    return parser


def _install_signal_handlers() -> None:
    """Ctrl-C and SIGTERM unwind the stack, so the vehicle processes get stopped.

    SIGINT is set explicitly because Python leaves it ignored when the shell started us in the
    background with SIGINT ignored (``quad-sim &`` in a script), and SIGTERM's default would end
    the process without running any clean-up.
    """
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))


def cmd_run(args: argparse.Namespace) -> int:
    from autopilot.app import default_state_dir
    from quadsim.launcher import VehicleProcesses, VehicleStartError

    state_dir = args.state_dir if args.state_dir is not None else default_state_dir(args.instance)

    def on_text(t: float, severity: int, text: str) -> None:
        print(f"[{t:8.1f} s] vehicle: {text}", flush=True)

    try:
        procs = VehicleProcesses(args.instance, args.speedup, home=args.home, seed=args.seed, scenario=args.scenario,
                                 state_dir=state_dir, out=args.out, default_links=not args.no_default_links,
                                 on_statustext=on_text)
    except ValueError as exc:
        print(f"quad-sim: error: {exc}", file=sys.stderr)
        return 2
    print(f"starting vehicle {args.instance + 1} (simulator and autopilot, speed-up {args.speedup:g}) ...", flush=True)
    try:
        with procs:
            print(procs.connection_help(), flush=True)
            print("Ctrl-C stops both processes.", flush=True)
            while True:
                problem = procs.check_alive()
                if problem:
                    print(f"quad-sim: {problem}", file=sys.stderr)
                    return 1
                threading.Event().wait(0.5)
    except VehicleStartError as exc:
        print(f"quad-sim: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("\nstopped", flush=True)
        return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``quad-sim``; returns the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "reproduce":
        from quadsim.reproduce import main as reproduce_main

        return reproduce_main(argv[1:])
    if not argv or argv[0] not in _COMMANDS and argv[0] not in ("-h", "--help"):
        argv = ["run", *argv]  # no subcommand: start a vehicle, as sim_vehicle.py does
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    _install_signal_handlers()
    try:
        if args.command == "fly":
            from quadsim import fly

            return fly.main(args)
        if args.command == "campaign":
            from quadsim import campaign

            return campaign.main(args)
        return cmd_run(args)
    except KeyboardInterrupt:
        print("\ninterrupted", file=sys.stderr)
        return 130
