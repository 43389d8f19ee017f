"""`fleet firmware-sim`: a simulated motor controller on a pseudo-terminal or a TCP port."""

from __future__ import annotations

import argparse
import signal
import threading

from fleet import defaults


def add_parser(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser(
        "firmware-sim",
        help="run a simulated motor controller on a pty (or a TCP port)",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        description="Open a pty, print its device path, and speak the serial protocol on it "
        "until Ctrl-C. Point a host (e.g. pyserial) at the printed path. With --tcp, listen "
        "on a TCP port instead and print the socket:// URL.",
    )
    p.add_argument("--seed", type=int, default=defaults.SIM_SEED, help="noise seed")
    p.add_argument("--link", metavar="PATH", help="also create a stable symlink PATH to the device")
    p.add_argument(
        "--tcp",
        metavar="[HOST:]PORT",
        help="serve on a TCP port instead of a pty (hosts open socket://HOST:PORT); "
        "HOST defaults to 127.0.0.1",
    )
    p.add_argument(
        "--telemetry-hz", type=float, default=defaults.TELEMETRY_HZ, help="telemetry rate, Hz"
    )
    p.add_argument(
        "--watchdog-s",
        type=float,
        default=defaults.WATCHDOG_S,
        help="wheels stop after this long without a valid command, s",
    )
    p.add_argument(
        "--wheel-radius-m", type=float, default=defaults.WHEEL_RADIUS_M, help="nominal, m"
    )
    p.add_argument(
        "--wheel-separation-m",
        type=float,
        default=defaults.WHEEL_SEPARATION_M,
        help="nominal, m",
    )
    p.add_argument(
        "--counts-per-rev",
        type=int,
        default=defaults.ENCODER_COUNTS_PER_REV,
        help="encoder counts per wheel revolution",
    )
    p.add_argument(
        "--wheel-radius-mismatch",
        type=float,
        default=defaults.SIM_WHEEL_RADIUS_MISMATCH,
        help="left/right radius difference, as a fraction",
    )
    p.add_argument(
        "--wheel-separation-error",
        type=float,
        default=defaults.SIM_WHEEL_SEPARATION_ERROR,
        help="true separation off nominal, as a fraction",
    )
    p.add_argument(
        "--wheel-slip-std",
        type=float,
        default=defaults.SIM_WHEEL_SLIP_STD,
        help="relative ground-speed noise per step (0: no slip)",
    )
    p.add_argument(
        "--wheel-radius-error",
        type=float,
        default=defaults.SIM_WHEEL_RADIUS_ERROR,
        help="mean wheel radius off nominal, as a fraction",
    )
    p.add_argument(
        "--gyro-scale-error",
        type=float,
        default=defaults.SIM_GYRO_SCALE_ERROR,
        help="gyro scale-factor error, as a fraction",
    )
    p.add_argument(
        "--protocol-version",
        type=int,
        default=defaults.SERIAL_PROTOCOL_VERSION,
        help="protocol version to claim (to try a host's version check)",
    )
    p.set_defaults(func=handler)


def handler(args: argparse.Namespace) -> int:
    from firmware_bridge.sim_firmware.model import FirmwareConfig
    from firmware_bridge.sim_firmware.pty_server import PtyFirmwareServer
    from firmware_bridge.sim_firmware.server import FirmwareServer
    from firmware_bridge.sim_firmware.tcp_server import TcpFirmwareServer
    from fleet.errors import FleetError

    config = FirmwareConfig(
        wheel_radius_m=args.wheel_radius_m,
        wheel_separation_m=args.wheel_separation_m,
        counts_per_rev=args.counts_per_rev,
        wheel_radius_mismatch=args.wheel_radius_mismatch,
        wheel_separation_error=args.wheel_separation_error,
        wheel_slip_std=args.wheel_slip_std,
        wheel_radius_error=args.wheel_radius_error,
        gyro_scale_error=args.gyro_scale_error,
        watchdog_s=args.watchdog_s,
        telemetry_hz=args.telemetry_hz,
        protocol_version=args.protocol_version,
    )
    server: FirmwareServer
    if args.tcp is not None:
        if args.link is not None:
            raise FleetError("--link names a pty; it cannot be combined with --tcp")
        host, _, port_text = args.tcp.rpartition(":")
        try:
            port = int(port_text)
        except ValueError:
            raise FleetError(f"--tcp wants [HOST:]PORT, got {args.tcp!r}") from None
        try:
            server = TcpFirmwareServer(config, seed=args.seed, host=host or "127.0.0.1", port=port)
        except OSError as err:
            raise FleetError(f"cannot listen on {args.tcp}: {err}") from err
    else:
        try:
            server = PtyFirmwareServer(config, seed=args.seed, link_path=args.link)
        except OSError as err:
            raise FleetError(f"cannot set up the simulated device: {err}") from err
    stop = threading.Event()
    # SIGTERM (systemd, docker, kill) ends the simulator as cleanly as Ctrl-C does.
    previous = signal.signal(signal.SIGTERM, lambda signum, frame: stop.set())
    print(server.address, flush=True)
    try:
        server.serve(stop)
    except KeyboardInterrupt:
        pass
    finally:
        server.close()
        signal.signal(signal.SIGTERM, previous)
    return 0
