"""``quad-autopilot``: the autopilot process of one simulated vehicle.

    quad-autopilot --instance N [--out CONN ...] [--no-default-links] [--autopilot px4|generic]
                   [--state-dir DIR] [--wipe] [--sim-port P]
                   [--no-signing] [--signing-trusted-link CONN|api|gcs ...]

Exit status: 0 after SIGINT/SIGTERM, 2 for bad arguments, 1 if a link or the state folder
cannot be opened.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from autopilot.mavlink.links import Endpoint, default_endpoints, parse_endpoint
from autopilot.mavlink.modes import Profile
from quadcore.wire.ports import SITL_BASE_PORT


def _instance(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"instance must be an integer, got {text!r}") from None
    if not 0 <= n <= 254:
        raise argparse.ArgumentTypeError(f"instance must be 0..254 (system id = instance + 1), got {n}")
    return n


def _port(text: str) -> int:
    try:
        p = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"port must be an integer, got {text!r}") from None
    if not 1 <= p <= 65535:
        raise argparse.ArgumentTypeError(f"port must be 1..65535, got {p}")
    return p


def _endpoint(text: str) -> Endpoint:
    try:
        return parse_endpoint(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _profile(text: str) -> Profile:
    try:
        return Profile.parse(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="quad-autopilot",
        description="The autopilot of a simulated quadcopter: flies the SITL (quad-sitl) and talks MAVLink 2 "
        "to ground stations (QGroundControl, MAVProxy, MAVSDK, pymavlink) like a real vehicle.",
    )
    p.add_argument("--instance", "-I", type=_instance, default=0,
                   help="instance N: system id N+1, simulator port 4560+N, API link 14540+N (default 0)")
    p.add_argument("--out", action="append", type=_endpoint, default=[], metavar="CONN",
                   help="add a ground-station link: udpout:HOST:PORT, udpin:HOST:PORT, tcpin:HOST:PORT or "
                   "tcp:HOST:PORT (repeatable)")
    p.add_argument("--no-default-links", action="store_true",
                   help="do not open the default links (udpout 127.0.0.1:14550 and 127.0.0.1:14540+N)")
    p.add_argument("--autopilot", type=_profile, default=Profile.PX4, metavar="px4|generic",
                   help="identity toward ground stations: px4 (default; what QGC, MAVSDK and MAVProxy all fly) "
                   "or generic (plain MAVLink)")
    p.add_argument("--state-dir", type=Path, default=None, metavar="DIR",
                   help="where parameters and the mission persist "
                   "(default $XDG_STATE_HOME or ~/.local/state, then quadsim/vehicle-{N+1})")
    p.add_argument("--wipe", "-w", action="store_true",
                   help="start from default parameters and no mission: delete the stored ones first "
                   "(like sim_vehicle.py -w)")
    p.add_argument("--sim-port", type=_port, default=None, metavar="P", help="the SITL's UDP port (default 4560+N)")
    p.add_argument("--no-signing", action="store_true",
                   help="MAVLink 2 signing off for this run: the stored key is ignored (not deleted) and "
                   "SETUP_SIGNING is refused")
    p.add_argument("--signing-trusted-link", action="append", default=[], metavar="CONN",
                   help="also accept SETUP_SIGNING on this link (a connection string as --out takes it, or "
                   "'api' / 'gcs' for the default links); the loopback API link 127.0.0.1:14540+N always is "
                   "(repeatable)")
    p.add_argument("--verbose", "-v", action="store_true", help="log more (link events, parameter relays)")
    return p  # fmt: skip


def link_endpoints(instance: int, default_links: bool, extra: list[Endpoint]) -> list[Endpoint]:
    """The links to open: the default ones (unless disabled), then ``extra``, each endpoint once.

    Instance 10's API port 14540 + 10 is the ground-station port 14550, and a user may also name
    a default link with --out: opening one endpoint twice would send every message twice to it
    (and a second udpin/tcpin on one port cannot even bind), so duplicates are dropped.
    """
    wanted = (default_endpoints(instance) if default_links else []) + list(extra)
    return list(dict.fromkeys(wanted))


def wipe_state(state_dir: Path) -> list[str]:
    """Delete the stored parameters and mission of ``state_dir`` (sim_vehicle.py -w); the names deleted."""
    from autopilot.mavlink.mission_protocol import FENCE_FILE, MISSION_FILE, RALLY_FILE
    from autopilot.mavlink.signing import SIGNING_FILE
    from autopilot.parameters import PARAMS_FILE
    from autopilot.storage import StateDir

    return StateDir(state_dir).wipe((PARAMS_FILE, MISSION_FILE, FENCE_FILE, RALLY_FILE, SIGNING_FILE))


def main(argv: list[str] | None = None) -> int:
    """Run the autopilot; returns the exit status."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse exits 2 on bad arguments, 0 on --help
        return int(exc.code or 0)
    endpoints = link_endpoints(args.instance, not args.no_default_links, args.out)
    if not endpoints:
        parser.print_usage(sys.stderr)
        print("quad-autopilot: error: --no-default-links without --out leaves no ground-station link", file=sys.stderr)
        return 2
    from autopilot.mavlink.links import trusted_endpoints

    try:
        trusted = trusted_endpoints(args.instance, endpoints, args.signing_trusted_link)
    except ValueError as exc:
        parser.print_usage(sys.stderr)
        print(f"quad-autopilot: error: {exc}", file=sys.stderr)
        return 2
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="quad-autopilot: %(levelname)s: %(message)s")  # fmt: skip

    # Imported here: the flight code (numba kernels) loads only when there is something to run.
    from autopilot.app import AppConfig

    config = AppConfig(
        instance=args.instance, endpoints=tuple(endpoints), profile=args.autopilot, state_dir=args.state_dir,
        sim_port=args.sim_port if args.sim_port is not None else SITL_BASE_PORT + args.instance,
    )  # fmt: skip
    while True:  # a MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN ends a run; the start-up then runs again (autopilot.reset)
        status, reboot = _run(args, config, trusted)
        if reboot is None:
            return status
        if reboot.simulator:
            from autopilot.reset import reboot_simulator

            result = reboot_simulator(config.sim_host, config.sitl_port, config.sysid, reboot)
            if result != 0:  # MAV_RESULT_ACCEPTED
                print(f"quad-autopilot: the simulator did not accept the reboot (result {result}); "
                      "starting again on its current run", file=sys.stderr, flush=True)  # fmt: skip
        print("quad-autopilot: rebooting", file=sys.stderr, flush=True)


def _run(args: argparse.Namespace, config, trusted) -> tuple[int, object]:
    """One start-up and run of the autopilot, as the command line says: (exit status, the reboot that ended it or None)."""
    from autopilot.app import AutopilotApp

    if args.wipe:
        from autopilot.app import default_state_dir

        try:
            wiped = wipe_state(args.state_dir if args.state_dir is not None else default_state_dir(args.instance))
        except OSError as exc:
            print(f"quad-autopilot: error: --wipe: {exc}", file=sys.stderr)
            return 1, None
        print(f"quad-autopilot: wiped: {', '.join(wiped) or 'nothing stored'}; starting from defaults",
              file=sys.stderr, flush=True)  # fmt: skip
    try:
        app = AutopilotApp(config)
    except (OSError, ValueError) as exc:
        print(f"quad-autopilot: error: {exc}", file=sys.stderr)
        return 1, None
    signing = _enable_signing(app, trusted, enabled=not args.no_signing)
    print(app.describe(), file=sys.stderr, flush=True)
    print(_signing_line(app, signing), file=sys.stderr, flush=True)
    status = app.run()
    sim = app.sim.stats
    print(f"quad-autopilot: stopped. {app.stats.summary()}; simulator link: {sim.states} states, "
          f"{sim.duplicates} re-sent, {sim.malformed} malformed, {sim.reconnects} (re)connections; "
          f"ground-station links: {app.links.malformed} malformed packets dropped", file=sys.stderr, flush=True)
    print(f"quad-autopilot: signing: {signing.stats.summary()}", file=sys.stderr, flush=True)
    return status, app.reboot_request


def _enable_signing(app, trusted, enabled: bool):
    """MAVLink 2 signing on the app's links, with the key stored in its state folder (autopilot.mavlink.signing)."""
    from autopilot.mavlink.signing import Signing, SigningKeyStore
    from quadcore.wire.ports import AUTOPILOT_COMPONENT_ID

    signing = Signing(SigningKeyStore(app.state), app.sysid, AUTOPILOT_COMPONENT_ID, enabled=enabled)
    app.links.enable_signing(signing, trusted)
    return signing


def _signing_line(app, signing) -> str:
    trusted = ", ".join(link.name for link in app.links.links if link.trusted) or "none"
    if not signing.enabled:
        state = "off for this run (--no-signing; a stored key is kept)"
    else:
        state = "on (key loaded from the state folder)" if signing.active else "off (no key; send SETUP_SIGNING)"
    return f"quad-autopilot: MAVLink 2 signing {state}; SETUP_SIGNING accepted on: {trusted}"


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
