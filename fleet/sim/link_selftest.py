"""What the link emulator really delivers, measured through it with the kernel's UDP.

    python -m fleet.sim.link_selftest [--profile NAME|FILE] [--seconds S] [--robots N]
                                      [--rate-hz R] [--size-bytes B] [--seed N] [--json]

`run_selftest` sets up `LinkHosts` (robots r1…rN) and a link emulator with the profile
both ways, and runs a prober at each end of each link (`--probe`, inside the robot's and
the ground's namespace): each sends numbered packets stamped with `time.time()` (the
namespaces share the clock) to the other at `rate_hz`, and records when each arrives.
Per direction ("up": robot → ground, "down": ground → robot, over every robot) it reports
the one-way delay (p50, p99, mean, std, max), the loss rate, the loss bursts (runs of
consecutive missing sequence numbers) and their mean length, duplicates, the packets the
emulator held in a stall and the other counts it kept, beside the profile's own figures;
and the emulator's CPU time over the run. A table, or `--json` for a bench.

A prober binds its socket, prints `probe: ready`, and waits for the go file to appear;
that holds the common start (a wall-clock time), so no prober sends before every other
listens. It prints `probe: result {...}` (its count sent and every arrival) and exits.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import socket
import struct
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from fleet.errors import FleetError
from fleet.signals import termination_unwinds
from fleet.sim.link_emulator import LinkEmulator, write_spec
from fleet.sim.link_hosts import LinkHosts, missing
from fleet.sim.link_model import LinkProfile, load_profile
from fleet.sim.processes import ChildGroup, command
from fleet.sim.quantile import nearest_rank

PORT = 47_631  # the probers' port, on each link's own addresses
READY = "probe: ready"
RESULT = "probe: result "
HEADER = struct.Struct("!Id")  # sequence number, time.time() when sent
START_DELAY_S = 0.2  # from the go file to the common start


def profile_table(profile: LinkProfile) -> dict[str, Any]:
    """A profile as the emulator's spec takes it (every field, so no built-in is needed)."""
    return dataclasses.asdict(profile)


# --- the prober, in a namespace -------------------------------------------------------


def probe(
    bind_ip: str, peer_ip: str, port: int, seconds_s: float, rate_hz: float,
    size_bytes: int, linger_s: float, go_path: Path,
) -> dict[str, Any]:  # fmt: skip
    """Send to `peer_ip` and receive from it until `seconds_s` + `linger_s` after the
    start the go file gives; the count sent and every arrival (seq, sent_s, received_s)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind((bind_ip, port))
    sock.settimeout(0.05)
    print(READY, flush=True)
    deadline = time.monotonic() + 120.0
    while not go_path.exists() or not go_path.read_text().strip():
        if time.monotonic() > deadline:
            raise FleetError(f"no go file {go_path} in 120 s")
        time.sleep(0.005)
    start_unix_s = float(go_path.read_text())
    count = max(1, round(seconds_s * rate_hz))
    padding = b"\0" * max(0, size_bytes - HEADER.size)
    arrivals: list[tuple[int, float, float]] = []
    sent = send_errors = 0

    def receive(until_unix_s: list[float]) -> None:
        while time.time() < until_unix_s[0]:
            try:
                data = sock.recv(65536)
            except TimeoutError:
                continue
            except OSError:  # an ICMP error from a peer not (yet) listening
                continue
            received_s = time.time()
            if len(data) >= HEADER.size:
                seq, sent_s = HEADER.unpack_from(data)
                arrivals.append((seq, sent_s, received_s))

    until = [math.inf]
    receiver = threading.Thread(target=receive, args=(until,), daemon=True)
    receiver.start()
    time.sleep(max(0.0, start_unix_s - time.time()))
    start_mono_s = time.monotonic()
    for seq in range(count):
        time.sleep(max(0.0, start_mono_s + seq / rate_hz - time.monotonic()))
        try:
            sock.sendto(HEADER.pack(seq, time.time()) + padding, (peer_ip, port))
            sent += 1
        except OSError:
            send_errors += 1
    until[0] = time.time() + linger_s
    receiver.join()
    sock.close()
    return {"sent": count, "send_errors": send_errors, "arrivals": arrivals}


# --- the figures ----------------------------------------------------------------------


def direction_figures(results: list[dict[str, Any]]) -> dict[str, Any]:
    """One direction's figures from its receivers' results (each with its sender's count)."""
    delays: list[float] = []
    sent = lost = bursts = duplicates = 0
    for result in results:
        count = result["sent"]
        first: dict[int, float] = {}
        for seq, sent_s, received_s in result["arrivals"]:
            if seq in first or not 0 <= seq < count:
                duplicates += seq in first
                continue
            first[seq] = received_s - sent_s
        delays.extend(first.values())
        run = 0
        for seq in range(count + 1):  # one past the end closes a trailing burst
            if seq < count and seq not in first:
                run += 1
            elif run:
                bursts += 1
                lost += run
                run = 0
        sent += count
    ordered = sorted(delays)
    n = len(ordered)
    mean = sum(ordered) / n if n else None
    std = (
        math.sqrt(sum((d - mean) ** 2 for d in ordered) / (n - 1))
        if mean is not None and n > 1
        else None
    )
    return {
        "sent": sent,
        "received": n,
        "lost": lost,
        "loss_rate": lost / sent if sent else None,
        "loss_bursts": bursts,
        "mean_burst_packets": lost / bursts if bursts else None,
        "duplicates": duplicates,
        "delay_p50_s": nearest_rank(ordered, 0.50),
        "delay_p99_s": nearest_rank(ordered, 0.99),
        "delay_mean_s": mean,
        "delay_std_s": std,
        "delay_max_s": ordered[-1] if ordered else None,
    }


def profile_figures(profile: LinkProfile) -> dict[str, Any]:
    """What the profile itself says, in the measured figures' terms."""
    held = None  # in the long run: the first stall comes a period after the start
    if profile.stall_every_s is not None and profile.stall_s > 0:
        held = profile.stall_s / profile.stall_every_s
    return {
        "name": profile.name,
        "delay_mean_s": profile.delay_s,
        "delay_std_s": profile.jitter_s,
        "loss_rate": profile.loss_rate,
        "mean_burst_packets": profile.burst_packets if profile.loss_rate else None,
        "duplicate_rate": profile.duplicate_rate,
        "rate_bit_s": profile.rate_bit_s,
        "stall_every_s": profile.stall_every_s,
        "stall_s": profile.stall_s,
        "held_by_stall_fraction": held,
    }


_EMULATOR_COUNTS = ("packets_in", "lost", "delivered", "lost_write", "duplicated",
                    "held_by_stall", "pending")  # fmt: skip


def run_selftest(
    profile: LinkProfile, seconds_s: float = 10.0, rate_hz: float = 20.0,
    size_bytes: int = 200, robots: int = 1, seed: int = 0, log_dir: Path | None = None,
) -> dict[str, Any]:  # fmt: skip
    """Probe `robots` links of `profile` (both ways) for `seconds_s`: the figures."""
    why_not = missing()
    if why_not is not None:
        raise FleetError(f"link self-test: {why_not}")
    if log_dir is None:
        log_dir = Path(tempfile.mkdtemp(prefix="link-selftest-"))
    log_dir.mkdir(parents=True, exist_ok=True)
    # long enough for the last packet: its delay, a stall, and a backlog behind a rate cap
    linger_s = 0.3 + profile.delay_s + 3 * profile.jitter_s + profile.stall_s
    if profile.rate_bit_s is not None:
        sending_s = seconds_s * rate_hz * (size_bytes + 28) * 8 / profile.rate_bit_s
        linger_s += max(0.0, sending_s - seconds_s)
    robot_ids = [f"r{k + 1}" for k in range(robots)]
    links = profile_table(profile)
    with LinkHosts(robot_ids) as hosts:
        spec = write_spec(log_dir / "link-emulator.json", hosts.link_specs(links), seed)
        with LinkEmulator(spec, log_dir / "link-emulator.log") as emulator:
            emulator.wait_ready()
            ready_s = time.monotonic()
            cpu_ready_s = emulator.cpu_s()
            go_path = log_dir / "go"
            go_path.unlink(missing_ok=True)
            results: dict[tuple[str, str], dict[str, Any]] = {}  # (robot_id, side): result
            with ChildGroup(log_dir / "probes") as children:
                for robot_id in robot_ids:
                    robot_ip, ground_ip = hosts.robot_ip(robot_id), hosts.ground_ip(robot_id)
                    for side, ns, bind, peer in (
                        ("robot", hosts.robot(robot_id), robot_ip, ground_ip),
                        ("ground", hosts.ground, ground_ip, robot_ip),
                    ):
                        argv = command("fleet.sim.link_selftest", "--probe", bind, peer,
                                       "--port", str(PORT), "--seconds", str(seconds_s),
                                       "--rate-hz", str(rate_hz), "--size-bytes",
                                       str(size_bytes), "--linger-s", str(linger_s),
                                       "--go", str(go_path))  # fmt: skip
                        children.start(f"{robot_id}-{side}", ns.wrap(argv))
                for child in children.children:
                    child.wait_for_line(READY, 60.0)
                go_path.write_text(f"{time.time() + START_DELAY_S!r}\n")
                for child in children.children:
                    line = child.wait_for_line(RESULT, seconds_s + linger_s + 60.0)
                    robot_id, _, side = child.name.rpartition("-")
                    results[robot_id, side] = json.loads(line.removeprefix(RESULT))
            wall_s = time.monotonic() - ready_s
            cpu_s = emulator.cpu_s() - cpu_ready_s
            counts = emulator.stop()
    if counts is None:
        raise FleetError(f"the link emulator printed no counts; see {log_dir}")
    directions = {}
    for name, sender, receiver in (("up", "robot", "ground"), ("down", "ground", "robot")):
        figures = direction_figures([
            {"sent": results[r, sender]["sent"], "arrivals": results[r, receiver]["arrivals"]}
            for r in robot_ids
        ])  # fmt: skip
        figures["send_errors"] = sum(results[r, sender]["send_errors"] for r in robot_ids)
        emulated = {key: sum(counts[r][name][key] for r in robot_ids) for key in _EMULATOR_COUNTS}
        figures["held_by_stall"] = emulated["held_by_stall"]
        figures["held_by_stall_fraction"] = (
            emulated["held_by_stall"] / emulated["packets_in"] if emulated["packets_in"] else None
        )
        figures["emulator"] = emulated
        directions[name] = figures
    return {
        "profile": profile_figures(profile),
        "seconds_s": seconds_s,
        "rate_hz": rate_hz,
        "size_bytes": size_bytes,
        "robots": robots,
        "seed": seed,
        "directions": directions,
        "emulator_cpu_s": cpu_s,
        "emulator_wall_s": wall_s,
        "emulator_cpu_share": cpu_s / wall_s if wall_s > 0 else None,
        "log_dir": str(log_dir),
    }


# --- the command ----------------------------------------------------------------------


def _ms(value: float | None) -> str:
    return "–" if value is None else f"{value * 1e3:.2f} ms"


def _share(value: float | None) -> str:
    return "–" if value is None else f"{value * 100:.2f} %"


def _number(value: float | None) -> str:
    return "–" if value is None else f"{value:.2f}"


def _held(direction: dict[str, Any]) -> str:
    return f"{direction['held_by_stall']} ({_share(direction['held_by_stall_fraction'])})"


def table(report: dict[str, Any]) -> str:
    """The report as a table: measured up, measured down, the profile's figures."""
    up, down, p = report["directions"]["up"], report["directions"]["down"], report["profile"]
    rows: list[tuple[str, str, str, str]] = [
        ("delay p50", _ms(up["delay_p50_s"]), _ms(down["delay_p50_s"]), ""),
        ("delay p99", _ms(up["delay_p99_s"]), _ms(down["delay_p99_s"]), ""),
        ("delay mean", _ms(up["delay_mean_s"]), _ms(down["delay_mean_s"]), _ms(p["delay_mean_s"])),
        ("delay std", _ms(up["delay_std_s"]), _ms(down["delay_std_s"]), _ms(p["delay_std_s"])),
        ("delay max", _ms(up["delay_max_s"]), _ms(down["delay_max_s"]), ""),
        ("loss rate", _share(up["loss_rate"]), _share(down["loss_rate"]), _share(p["loss_rate"])),
        ("mean loss burst", _number(up["mean_burst_packets"]),
         _number(down["mean_burst_packets"]), _number(p["mean_burst_packets"])),
        ("duplicates", str(up["duplicates"]), str(down["duplicates"]),
         _share(p["duplicate_rate"])),
        ("held by a stall", _held(up), _held(down), _share(p["held_by_stall_fraction"])),
        ("lost writing", str(up["emulator"]["lost_write"]),
         str(down["emulator"]["lost_write"]), ""),
        ("sent / received", f"{up['sent']} / {up['received']}",
         f"{down['sent']} / {down['received']}", ""),
    ]  # fmt: skip
    head = ("", "up (measured)", "down (measured)", f"profile {p['name']}")
    widths = [max(len(row[k]) for row in [head, *rows]) for k in range(4)]
    lines = ["  ".join(cell.ljust(widths[k]) for k, cell in enumerate(row)).rstrip()
             for row in [head, *rows]]  # fmt: skip
    cpu = report["emulator_cpu_share"]
    lines.append(
        f"{report['robots']} link(s), {report['rate_hz']:g} Hz each way, "
        f"{report['size_bytes']} B, {report['seconds_s']:g} s; emulator CPU "
        f"{report['emulator_cpu_s']:.2f} s ({_share(cpu)} of one core)"
    )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m fleet.sim.link_selftest",
        description="Measure what the link emulator delivers, with UDP probes both ways.",
    )
    parser.add_argument("--profile", default="wlan-busy", help="a built-in name or a .toml")
    parser.add_argument("--seconds", type=float, default=10.0, help="how long each probes")
    parser.add_argument("--robots", type=int, default=1, help="how many links at once")
    parser.add_argument("--rate-hz", type=float, default=20.0, help="packets a second, each way")
    parser.add_argument("--size-bytes", type=int, default=200, help="each probe's UDP payload")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="the figures as JSON")
    parser.add_argument("--log-dir", type=Path, help="where the logs go (a new folder in /tmp)")
    # a prober's own options: `--probe BIND PEER`, run inside a namespace by the self-test
    parser.add_argument("--probe", nargs=2, metavar=("BIND", "PEER"), help=argparse.SUPPRESS)
    parser.add_argument("--port", type=int, default=PORT, help=argparse.SUPPRESS)
    parser.add_argument("--linger-s", type=float, default=1.0, help=argparse.SUPPRESS)
    parser.add_argument("--go", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    try:
        if args.probe is not None:
            if args.go is None:
                parser.error("--probe needs --go")
            result = probe(args.probe[0], args.probe[1], args.port, args.seconds, args.rate_hz,
                           args.size_bytes, args.linger_s, args.go)  # fmt: skip
            print(RESULT + json.dumps(result), flush=True)
            return 0
        if args.robots < 1 or args.seconds <= 0 or args.rate_hz <= 0:
            parser.error("--robots, --seconds and --rate-hz must be positive")
        if not HEADER.size <= args.size_bytes <= 1400:
            parser.error(f"--size-bytes must be in {HEADER.size}…1400")
        profile = load_profile(args.profile)
        with termination_unwinds():  # SIGTERM too leaves no namespace behind
            report = run_selftest(profile, args.seconds, args.rate_hz, args.size_bytes,
                                  args.robots, args.seed, args.log_dir)  # fmt: skip
    except FleetError as err:
        print(f"link self-test: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    print(json.dumps(report, indent=2) if args.json else table(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
