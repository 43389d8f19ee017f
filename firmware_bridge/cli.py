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
    p.add_argument(
        "--impl", choices=("python", "hosted", "avr"), default="python",
        help="which motor controller: the Python model (default), or the reference C "
        "firmware, as the hosted build or the real AVR binary in simavr (make -C firmware "
        "hosted avr sim); the C ones take only --seed and --initial-pose",
    )  # fmt: skip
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
    if args.impl != "python":
        return _serve_c_firmware(args, seed, options)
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


def _serve_c_firmware(args: argparse.Namespace, seed: int, options: dict[str, str]) -> int:
    """The reference C firmware in a process of its own, its pty printed, until stopped."""
    import tempfile
    from pathlib import Path

    from firmware_bridge.firmware_process import FirmwareProcess
    from firmware_bridge.process_motor import parse_process_url
    from firmware_bridge.sim_firmware.pty_server import make_link, remove_link
    from fleet.errors import FleetError
    from fleet.signals import stop_on_signals

    if args.tcp is not None:
        raise FleetError(f"--impl {args.impl} serves a pty: --tcp is for the Python model")
    pose = options.pop("initial_pose", "0,0,0")
    if options:
        raise FleetError(
            f"--impl {args.impl} takes only --seed and --initial-pose of the simulated "
            f"firmware's options, not {', '.join('--' + n.replace('_', '-') for n in options)}"
        )
    scheme = {"hosted": "sim-hosted", "avr": "sim-avr"}[args.impl]
    _, robot, _, _ = parse_process_url(f"{scheme}://seed={seed}&initial_pose={pose}")
    stop = stop_on_signals()
    with tempfile.TemporaryDirectory(prefix="zf-firmware-") as folder:
        process = FirmwareProcess(args.impl, robot, Path(folder) / "truth.jsonl")
        device = process.device_path
        try:
            if args.link is not None:
                make_link(args.link, device)
                print(f"{args.link} -> {device}", flush=True)
            else:
                print(device, flush=True)
            while not stop.wait(0.2):
                if not process.alive():
                    raise FleetError(f"the {args.impl} firmware stopped: {process.stop()}")
        finally:
            said = process.stop()
            if args.link is not None:
                remove_link(args.link, device)
    # a clean stop exits 0 (the harness and the hosted build do on SIGTERM); anything else,
    # a sanitizer's report say, is the firmware's failure
    if process.process.returncode != 0:
        raise FleetError(f"the {args.impl} firmware exited {process.process.returncode}: {said}")
    return 0
