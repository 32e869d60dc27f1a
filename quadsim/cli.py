"""``quad-sim``: start a simulated vehicle (like ArduPilot's sim_vehicle.py) and the user-facing jobs.

    quad-sim [run] [--instance N] [--count N [--spacing M]] [--speedup S] [--home LAT,LON,ALT,HDG] [--seed N]
                   [--scenario FILE] [--state-dir DIR] [--wipe] [--autopilot px4|generic] [--out CONN ...]
                   [--no-default-links]
    quad-sim fly MISSION_FILE [--speedup S] [--instance N] [--out DIR] [--scenario FILE] [--seed N]
                 [--timeout SIMSECONDS] [--param NAME=VALUE ...] [--default-links] [--link CONN ...]
    quad-sim download OUT.plan|OUT.txt [--instance N | --connect CONN] [--timeout S]
    quad-sim campaign SCENARIO.toml [--runs N] [--jobs J] [--scheduler tcp://HOST:PORT] [--out DIR]
    quad-sim reproduce [SECTION ...] [--out DIR] ...     (see quad-sim reproduce --help)
    quad-sim warmup                                      (compile the flight code ahead, once after install)
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import threading
from pathlib import Path
from typing import Sequence

_COMMANDS = ("run", "fly", "campaign", "reproduce", "warmup", "download")

SPACING_M = 3.0
"""Default distance between the homes of ``--count`` vehicles: PX4's multi-vehicle script
(Tools/simulation/gazebo-classic/sitl_multiple_run.sh) spawns instance N at y = 3 N m."""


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
    p.add_argument("--autopilot", choices=("px4", "generic"), default="px4",
                   help="identity toward ground stations: px4 (default) or generic (MAV_AUTOPILOT_GENERIC)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="quad-sim",
        description="Simulated MAVLink quadcopter: start one (default), fly a mission file, run a Monte Carlo "
                    "campaign, or reproduce the paper.",
    )
    sub = parser.add_subparsers(dest="command", metavar="{run,fly,campaign,reproduce,warmup,download}")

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
    run.add_argument("--wipe", "-w", action="store_true",
                     help="start from default parameters and no mission (like sim_vehicle.py -w)")
    run.add_argument("--count", type=_positive_int, default=1,
                     help="start N vehicles, instances --instance .. --instance+N-1, all sending to QGroundControl "
                          "on 14550 with system ids N+1 (default 1)")
    run.add_argument("--spacing", type=float, default=SPACING_M, metavar="M",
                     help=f"with --count: vehicle k starts k*M metres north of --home (default {SPACING_M:g}, as PX4's "
                          "multi-vehicle script)")

    fly = sub.add_parser("fly", help="fly a mission file on a new vehicle and report how it went",
                         description="Fly a QGC WPL 110 mission file as a ground station over MAVLink; writes track.csv, "
                                     "path.png, summary.json and flight.tlog. Exit code 0 if the mission completed.")
    fly.add_argument("mission", type=Path, help="QGC WPL 110 mission file")
    _add_vehicle_options(fly, 10.0, None)
    fly.add_argument("--out", type=Path, default=Path("out/fly"), help="output folder (default out/fly)")
    fly.add_argument("--arm-at", type=float, default=15.0, metavar="SECONDS",
                     help="arm at this simulated time: the simulator holds there until the vehicle is armed, so "
                          "a seed gives the same flight in every run (0 = as soon as it is ready; default 15)")
    fly.add_argument("--timeout", type=float, default=600.0, help="give up after this many simulated seconds (default 600)")
    fly.add_argument("--param", type=_param, action="append", default=[], metavar="NAME=VALUE",
                     help="set a vehicle parameter before the flight (e.g. SIM_WIND_SPD=4); may repeat")
    fly.add_argument("--default-links", action="store_true",
                     help="also send to 14550 / 14540+N, to watch the flight in QGroundControl")
    fly.add_argument("--link", action="append", default=[], metavar="CONN", help="extra autopilot link; may repeat")
    fly.add_argument("--wipe", "-w", action="store_true",
                     help="accepted for sim_vehicle.py habits: fly always starts wiped (a fresh state folder, "
                          "default parameters, no stored mission)")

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

    down = sub.add_parser("download", help="save what is on a vehicle (mission, geofence, rally points) to a file",
                          description="Download a running vehicle's mission, and its geofence and rally points when it has "
                                      "them, into a QGroundControl .plan file (OUT.plan) or a QGC WPL 110 file (any other "
                                      "name; mission only).")
    down.add_argument("file", type=Path, help="output file: NAME.plan (QGC plan, JSON) or NAME.txt (QGC WPL 110)")
    where = down.add_mutually_exclusive_group()
    where.add_argument("--instance", type=_non_negative_int, default=None,
                       help="the vehicle of instance N, listening on its API port 14540+N (default 0)")
    where.add_argument("--connect", default=None, metavar="CONN",
                       help="pymavlink connection string where the vehicle sends to, e.g. udpin:127.0.0.1:14551")
    down.add_argument("--timeout", type=float, default=15.0, help="wall seconds to wait for the vehicle (default 15)")

    sub.add_parser("reproduce", help="reproduce the paper's experiments (quad-sim reproduce --help)", add_help=False)
    sub.add_parser("warmup", help="compile the simulator and autopilot code ahead (about a minute, once after install)",
                   description="Start a vehicle at full speed, fly a 2 m hop and stop: every numba kernel is then "
                               "compiled and cached, so later starts take under a second.")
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
    """Start ``--count`` vehicles (default 1) and keep them running until Ctrl-C or one of them ends."""
    from autopilot.app import default_state_dir
    from quadsim.launcher import MAX_INSTANCE, VehicleProcesses, VehicleStartError, group_homes

    count = args.count
    if args.instance + count - 1 > MAX_INSTANCE:
        print(f"quad-sim: error: --instance {args.instance} --count {count} goes past instance {MAX_INSTANCE}",
              file=sys.stderr)
        return 2
    if count > 1 and args.state_dir is not None:
        print("quad-sim: error: --state-dir holds one vehicle's state; with --count each vehicle uses its own "
              "default folder (quadsim/vehicle-N)", file=sys.stderr)
        return 2

    def on_text_of(sysid: int):
        def on_text(t: float, severity: int, text: str) -> None:
            print(f"[{t:8.1f} s] vehicle {sysid}: {text}" if count > 1 else f"[{t:8.1f} s] vehicle: {text}", flush=True)
        return on_text

    try:
        homes = [args.home] if count == 1 else group_homes(args.home, count, args.spacing)
        fleet = []
        for k in range(count):
            instance = args.instance + k
            state_dir = args.state_dir if args.state_dir is not None else default_state_dir(instance)
            fleet.append(VehicleProcesses(instance, args.speedup, home=homes[k], seed=args.seed,
                                          scenario=args.scenario, state_dir=state_dir, out=args.out,
                                          default_links=not args.no_default_links, autopilot=args.autopilot,
                                          wipe=args.wipe, on_statustext=on_text_of(instance + 1)))
    except ValueError as exc:
        print(f"quad-sim: error: {exc}", file=sys.stderr)
        return 2
    which = f"vehicle {args.instance + 1}" if count == 1 else f"vehicles {args.instance + 1}..{args.instance + count}"
    print(f"starting {which} (simulator and autopilot, speed-up {args.speedup:g}) ...", flush=True)
    started: list = []
    try:
        for procs in fleet:
            procs.start()
            started.append(procs)
            print(procs.connection_help(), flush=True)
        print("Ctrl-C stops " + ("both processes." if count == 1 else f"all {2 * count} processes."), flush=True)
        while True:
            for procs in started:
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
    finally:
        for procs in reversed(started):
            procs.stop()


def cmd_download(args: argparse.Namespace) -> int:
    """``quad-sim download``: 0 when the file was written, 1 when the vehicle did not answer, 2 on a bad request."""
    from quadcore.wire.ports import API_BASE_PORT
    from quadsim.gcs import GcsError, GroundStation, VehicleTimeout
    from quadsim.planfile import save_plan_or_wpl

    instance = 0 if args.instance is None else args.instance
    address = args.connect or f"udpin:127.0.0.1:{API_BASE_PORT + instance}"
    target = None if args.connect else instance + 1
    try:
        gcs = GroundStation(address, target)
    except OSError as exc:
        print(f"quad-sim download: error: cannot open {address}: {exc}", file=sys.stderr)
        return 2
    with gcs:
        try:
            gcs.wait_heartbeat(args.timeout)
            try:
                gcs.wait_ready(min(args.timeout, 5.0))  # HOME_POSITION becomes the plan's planned home
            except VehicleTimeout:
                pass
            got = gcs.download_plan()
        except GcsError as exc:
            print(f"quad-sim download: error: {exc}", file=sys.stderr)
            return 1
    try:
        kind = save_plan_or_wpl(args.file, got.mission, got.fence, got.rally, got.home)
    except (ValueError, OSError) as exc:
        print(f"quad-sim download: error: {exc}", file=sys.stderr)
        return 2
    for note in got.notes:
        print(f"quad-sim download: {note}", file=sys.stderr)
    extra = f", {len(got.fence)} geofence shapes, {len(got.rally)} rally points" if kind == "plan" else ""
    print(f"saved {len(got.mission)} mission items{extra} of vehicle {gcs.target_system} to {args.file} "
          f"({'QGC plan' if kind == 'plan' else 'QGC WPL 110'})")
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
        if args.command == "download":
            return cmd_download(args)
        if args.command == "campaign":
            from quadsim import campaign

            return campaign.main(args)
        if args.command == "warmup":
            from quadsim import warmup

            return warmup.main()
        return cmd_run(args)
    except KeyboardInterrupt:
        print("\ninterrupted", file=sys.stderr)
        return 130
