"""``quad-sitl``: the simulator process of one vehicle (interfaces A)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from quadcore.frames import DEFAULT_HOME, parse_home
from quadcore.model.params import Formulation


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="quad-sitl",
        description="Simulated quadcopter (Luukkonen 2011 model) on a lockstep MAVLink link to quad-autopilot.",
    )
    p.add_argument("--instance", type=int, default=0, help="instance N: vehicle N+1, UDP port 4560+N (default 0)")
    p.add_argument(
        "--speedup", type=float, default=1.0, help="sim seconds per wall second; 0 = as fast as possible (default 1)"
    )
    p.add_argument(
        "--home",
        default=None,
        help=f"LAT,LON,ALT[,HEADING]: origin (deg, deg, m AMSL) and initial heading (deg) "
        f"(default {DEFAULT_HOME.lat},{DEFAULT_HOME.lon},{DEFAULT_HOME.alt:g},0)",
    )
    p.add_argument(
        "--hold-at", type=float, default=0.0, metavar="SECONDS",
        help="hold the simulation still at this simulated time until SIM_HOLD_T is set to 0 (0 = never): "
        "a ground station arms there, so a flight starts at the same instant in every run (default 0)",
    )
    p.add_argument("--rate", type=int, default=250, help="control / lockstep rate, Hz (default 250)")
    p.add_argument("--physics-rate", type=int, default=1000, help="RK4 rate, Hz; a multiple of --rate (default 1000)")
    p.add_argument(
        "--formulation",
        choices=[f.value for f in Formulation],
        default=Formulation.QUATERNION.value,
        help="equations of motion (default quaternion)",
    )
    p.add_argument("--seed", type=int, default=None, help="random seed (default: the scenario's, else 0)")
    p.add_argument("--scenario", type=Path, default=None, help="TOML file of timed disturbance events")
    p.add_argument("--log", type=Path, default=None, help="ground-truth log written on exit (.csv or .npz)")
    p.add_argument("--port", type=int, default=None, help="UDP port to bind instead of 4560+N")
    return p


def main(argv: list[str] | None = None) -> int:
    """Run the simulator until SIGINT / SIGTERM. Exit codes: 0 stopped, 1 simulation failure, 2 bad usage."""
    parser = build_parser()
    args = parser.parse_args(argv)
    # Imported here so that --help and usage errors do not wait for the compiled kernels.
    from sitl.scenario import Scenario, ScenarioError
    from sitl.reset import BootArgs, serve
    from sitl.server import ServerConfig

    home, heading = DEFAULT_HOME, 0.0
    if args.home is not None:
        try:
            home, heading = parse_home(args.home)
        except ValueError as exc:
            parser.error(f"--home: {exc}")
    if args.physics_rate <= 0 or args.rate <= 0 or args.physics_rate % args.rate != 0:
        parser.error(f"--physics-rate {args.physics_rate} must be a positive integer multiple of --rate {args.rate}")
    if args.log is not None and not args.log.resolve().parent.is_dir():
        parser.error(f"--log: the folder {args.log.resolve().parent} does not exist")
    scenario = None
    if args.scenario is not None:
        try:
            scenario = Scenario.load(args.scenario)
        except ScenarioError as exc:
            print(f"quad-sitl: error: {exc}", file=sys.stderr)
            return 2
    seed = args.seed  # the command line wins over the scenario file's seed
    if seed is None:
        seed = scenario.seed if scenario is not None and scenario.seed is not None else 0
    try:
        config = ServerConfig(
            instance=args.instance,
            rate=args.rate,
            physics_rate=args.physics_rate,
            speedup=args.speedup,
            home=home,
            heading_deg=heading,
            formulation=Formulation(args.formulation),
            seed=seed,
            port=args.port,
            scenario=scenario,
            log_path=args.log,
            hold_at=args.hold_at,
        )
    except ValueError as exc:
        parser.error(str(exc))
    # Until stopped; a reboot over the link (sitl.reset) starts a new run from this configuration.
    return serve(BootArgs(config, args.scenario))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
