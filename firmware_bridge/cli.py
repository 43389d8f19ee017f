"""`fleet firmware-sim`: a simulated motor controller on a pseudo-terminal or a TCP port."""

from __future__ import annotations

import argparse

from firmware_bridge.sim_firmware import parameters


def add_parser(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser(
        "firmware-sim",
        help="run a simulated motor controller on a pty (or a TCP port)",
        description="Open a pty, print its device path, and speak the serial protocol on it "
        "until Ctrl-C. Point a host (e.g. pyserial) at the printed path. With --link, print "
        "LINK -> DEVICE. With --tcp, listen on a TCP port instead and print the socket:// URL.",
    )
    p.add_argument("--link", metavar="PATH", help="also create a stable symlink PATH to the device")
    p.add_argument(
        "--tcp",
        metavar="[HOST:]PORT",
        help="serve on a TCP port instead of a pty (hosts open socket://HOST:PORT); "
        "HOST defaults to 127.0.0.1",
    )
    # --seed and one flag per FirmwareConfig field, declared in sim_firmware.parameters.
    parameters.add_arguments(p)
    p.set_defaults(func=handler)


def handler(args: argparse.Namespace) -> int:
    from firmware_bridge.sim_firmware.config import firmware_config_from_options
    from firmware_bridge.sim_firmware.pty_server import PtyFirmwareServer
    from firmware_bridge.sim_firmware.server import FirmwareServer
    from firmware_bridge.sim_firmware.tcp_server import TcpFirmwareServer
    from fleet.errors import FleetError
    from fleet.signals import stop_on_signals

    # The flags go the way a simulated motor controller's URL options go.
    options = parameters.options_from_arguments(args)
    seed_text = options.pop(parameters.SEED.name, None)
    seed = parameters.SEED.default if seed_text is None else parameters.parse_seed(seed_text)
    config = firmware_config_from_options(options)
    server: FirmwareServer
    if args.tcp is not None:
        if args.link is not None:
            raise FleetError("--link names a pty; it cannot be combined with --tcp")
        host, _, port_text = args.tcp.rpartition(":")
        host = host.removeprefix("[").removesuffix("]")  # [::1]:PORT, as IPv6 is written
        try:
            port = int(port_text)
        except ValueError:
            raise FleetError(f"--tcp wants [HOST:]PORT, got {args.tcp!r}") from None
        if not 0 <= port <= 65535:
            raise FleetError(f"--tcp: port {port} is not from 0 to 65535")
        try:
            server = TcpFirmwareServer(config, seed=seed, host=host or "127.0.0.1", port=port)
        except OSError as err:
            raise FleetError(f"cannot listen on {args.tcp}: {err}") from err
    else:
        try:
            server = PtyFirmwareServer(config, seed=seed, link_path=args.link)
        except OSError as err:
            raise FleetError(f"cannot set up the simulated device: {err}") from err
    stop = stop_on_signals()  # Ctrl-C and SIGTERM alike, within one pass of its loop
    device = getattr(server, "device_path", None)
    if args.link is not None and device is not None:  # the link, and the device behind it
        print(f"{server.address} -> {device}", flush=True)
    else:
        print(server.address, flush=True)
    try:
        server.serve(stop)
    finally:
        server.close()
    return 0
