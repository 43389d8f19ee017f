"""What Zenoh's threads cost a receiver per message, and whether it grows with the bytes.

`uv run python -m benchmarks.rxcost [--sizes 100,1300,13000] [--rate-hz 50] [--seconds 8]
[--repeats 3] [--handler ring|callback]`. Three processes on loopback, as in a fleet: a
router, a publisher that puts one payload of the given size at `--rate-hz` (express, as
the lockstep streams are), and this process, a client subscribed as an agent is: a
`RingChannel` drained by the main thread every 20 ms (the agent's streams), or a Python
callback (its mission, status and lockstep clock), each message's bytes read. For each
size in turn, and once with the publisher silent (the idle cost of a session and its
router), it takes the CPU of this process's threads other than the main one (Zenoh's
receiving, runtime and timer threads, and a callback's thread) and the router's whole CPU
over the same window, from /proc (`schedstat`, in ns). A message's cost is the window's
CPU minus the idle window's, divided by the messages received. Sizes alternate within
each repeat; the best of the repeats is printed per size.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from fleet.listeners import bound_endpoints
from fleet.sim.processes import ANY_PORT_TCP
from fleet.zenoh_config import client_config_dict, router_config_dict, to_zenoh

KEY = "bench/rxcost/payload"
DRAIN_S = 0.02  # the agent's loop period


def _router() -> None:
    """A router on a port the system picks; says "ready ENDPOINT" with the real port."""
    import zenoh

    with zenoh.open(to_zenoh(router_config_dict([ANY_PORT_TCP]))) as session:
        print("ready", bound_endpoints(session, [ANY_PORT_TCP])[0], flush=True)
        sys.stdin.readline()  # until the parent closes stdin


def _publisher(endpoint: str) -> None:
    """Read "SIZE SECONDS RATE" lines; put SIZE bytes at RATE for SECONDS, say "done"."""
    import zenoh

    with zenoh.open(to_zenoh(client_config_dict(connect=[endpoint]))) as session:
        publisher = session.declare_publisher(
            KEY, congestion_control=zenoh.CongestionControl.BLOCK, express=True
        )
        print("ready", flush=True)
        for line in sys.stdin:
            size, seconds, rate_hz = line.split()
            payload = b"x" * int(size)
            period_s = 1.0 / float(rate_hz)
            start_s = time.monotonic()
            sent = 0
            while (due_s := start_s + sent * period_s) < start_s + float(seconds):
                delay_s = due_s - time.monotonic()
                if delay_s > 0:
                    time.sleep(delay_s)
                publisher.put(payload)
                sent += 1
            print(f"done {sent}", flush=True)


def _run_time_s(proc: Path) -> float:
    """Time on a CPU, in ns resolution (`schedstat`; `stat`'s ticks are 10 ms, too coarse
    for a few hundred messages)."""
    return int((proc / "schedstat").read_text().split()[0]) / 1e9


def _threads_cpu_s(pid: int, but_main: bool = False) -> float:
    """CPU of a process's threads, or of those other than the main one (tid = pid)."""
    total_s = 0.0
    for task in Path(f"/proc/{pid}/task").iterdir():
        if not (but_main and task.name == str(pid)):
            try:
                total_s += _run_time_s(task)
            except OSError:
                continue  # a thread that ended meanwhile
    return total_s


class Receiver:
    """The subscription, as the agent holds one: a `RingChannel` the main thread drains
    (`ring`), or a Python callback (`callback`: zenoh-python runs it on a thread of its
    own, woken for each sample, as the agent's mission, status and clock subscriptions)."""

    def __init__(self, session: Any, handler: str) -> None:
        import zenoh

        self.messages = self.bytes = 0
        self._ring = handler == "ring"
        if self._ring:
            self._subscriber = session.declare_subscriber(KEY, zenoh.handlers.RingChannel(64))
        else:
            self._subscriber = session.declare_subscriber(KEY, self._take)

    def _take(self, sample: Any) -> None:
        self.messages += 1
        self.bytes += len(sample.payload.to_bytes())

    def drain(self) -> None:
        if self._ring:
            while (sample := self._subscriber.try_recv()) is not None:
                self._take(sample)

    def close(self) -> None:
        self._subscriber.undeclare()


def _window(
    receiver: Receiver, publisher: subprocess.Popen[str] | None, size: int, args: Any,
    router: int,
) -> dict[str, float]:  # fmt: skip
    """One window: the publisher's burst of `size` bytes (or silence), drained as an agent
    drains; the CPU of Zenoh's threads here and of the router, and the messages read."""
    if publisher is not None:
        assert publisher.stdin is not None
        publisher.stdin.write(f"{size} {args.seconds} {args.rate_hz}\n")
        publisher.stdin.flush()
    threads0_s = _threads_cpu_s(os.getpid(), but_main=True)
    process0_s = _threads_cpu_s(os.getpid())
    router0_s, start_s = _threads_cpu_s(router), time.monotonic()
    messages0, bytes0 = receiver.messages, receiver.bytes
    while time.monotonic() - start_s < args.seconds:
        time.sleep(DRAIN_S)
        receiver.drain()
    if publisher is not None:  # the rest of the burst, inside the window
        assert publisher.stdout is not None
        publisher.stdout.readline()
        time.sleep(2 * DRAIN_S)
        receiver.drain()
    wall_s = time.monotonic() - start_s
    return {
        "wall_s": wall_s,
        "received": receiver.messages - messages0,
        "bytes": receiver.bytes - bytes0,
        "threads_cpu_s": _threads_cpu_s(os.getpid(), but_main=True) - threads0_s,
        "process_cpu_s": _threads_cpu_s(os.getpid()) - process0_s,
        "router_cpu_s": _threads_cpu_s(router) - router0_s,
    }


def _spawn(role: str, *args: str) -> tuple[subprocess.Popen[str], list[str]]:
    """A child in `role`, once it says "ready"; the words it said after that."""
    child = subprocess.Popen(
        [sys.executable, "-m", "benchmarks.rxcost", "--role", role, *args],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    assert child.stdout is not None
    said = child.stdout.readline().split()
    if said[:1] != ["ready"]:
        child.kill()
        child.wait()
        raise SystemExit(f"the {role} did not start")
    return child, said[1:]


def per_msg_us(window: dict[str, float], key: str, idle_s_per_s: float) -> float:
    """A window's CPU under `key` less the idle rate's over its wall time, a message."""
    spent_s = window[key] - idle_s_per_s * window["wall_s"]
    return spent_s / max(window["received"], 1) * 1e6


def measure(args: Any) -> dict[str, Any]:
    import zenoh

    router, (endpoint,) = _spawn("router")
    publisher = None
    try:
        publisher, _ = _spawn("publisher", "--endpoint", endpoint)
        config = to_zenoh(client_config_dict(connect=[endpoint]))
        with zenoh.open(config) as session:
            receiver = Receiver(session, args.handler)
            time.sleep(0.5)  # the subscription reaches the router and the publisher
            runs: dict[str, list[dict[str, float]]] = {"idle": []}
            for _ in range(args.repeats):
                runs["idle"].append(_window(receiver, None, 0, args, router.pid))
                for size in args.sizes:
                    window = _window(receiver, publisher, size, args, router.pid)
                    runs.setdefault(str(size), []).append(window)
            receiver.close()
    finally:
        for child in (publisher, router):
            if child is not None and child.stdin is not None:
                child.stdin.close()
                try:
                    child.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    child.kill()
                    child.wait()
    idle = runs.pop("idle")
    idle_threads_s_per_s = min(w["threads_cpu_s"] / w["wall_s"] for w in idle)
    idle_router_s_per_s = min(w["router_cpu_s"] / w["wall_s"] for w in idle)
    idle_process_s_per_s = min(w["process_cpu_s"] / w["wall_s"] for w in idle)
    result: dict[str, Any] = {
        "handler": args.handler,
        "rate_hz": args.rate_hz,
        "seconds": args.seconds,
        "repeats": args.repeats,
        "idle_threads_ms_per_s": idle_threads_s_per_s * 1e3,
        "idle_router_ms_per_s": idle_router_s_per_s * 1e3,
        "idle_process_ms_per_s": idle_process_s_per_s * 1e3,
        "sizes": [],
    }
    for size, windows in runs.items():
        result["sizes"].append(
            {
                "payload_bytes": int(size),
                "received": [int(w["received"]) for w in windows],
                "receiver_us_per_msg": min(
                    per_msg_us(w, "threads_cpu_s", idle_threads_s_per_s) for w in windows
                ),
                "process_us_per_msg": min(
                    per_msg_us(w, "process_cpu_s", idle_process_s_per_s) for w in windows
                ),
                "router_us_per_msg": min(
                    per_msg_us(w, "router_cpu_s", idle_router_s_per_s) for w in windows
                ),
            }
        )
    return result


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="100,1300,13000", help="payload bytes, in turn")
    parser.add_argument("--rate-hz", type=float, default=50.0)
    parser.add_argument("--seconds", type=float, default=8.0, help="one window")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument(
        "--handler", choices=["ring", "callback"], default="ring",
        help="a ring the main thread drains, or a Python callback on a thread of its own",
    )  # fmt: skip
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--role", choices=["router", "publisher"], help=argparse.SUPPRESS)
    parser.add_argument("--endpoint", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.role == "router":
        return _router()
    if args.role == "publisher":
        return _publisher(args.endpoint)
    try:
        args.sizes = [int(size) for size in args.sizes.split(",")]
    except ValueError:
        parser.error(f"--sizes takes payload sizes in bytes, comma-separated, not {args.sizes!r}")
    if min(args.sizes) < 0 or not (args.rate_hz > 0 and args.seconds > 0 and args.repeats >= 1):
        parser.error("sizes must be ≥ 0, --rate-hz and --seconds positive, --repeats ≥ 1")
    result = measure(args)
    if args.json:
        print(json.dumps(result, indent=2))
        return
    print(f"{args.handler} subscriber, {args.rate_hz:g} Hz")
    print(
        f"idle: receiver's Zenoh threads {result['idle_threads_ms_per_s']:.2f} ms/s, "
        f"its whole process {result['idle_process_ms_per_s']:.2f} ms/s, "
        f"router {result['idle_router_ms_per_s']:.2f} ms/s"
    )
    for row in result["sizes"]:
        print(
            f"{row['payload_bytes']:>7} B at {args.rate_hz:g} Hz: receiver's Zenoh threads "
            f"{row['receiver_us_per_msg']:.0f} µs/msg, its whole process "
            f"{row['process_us_per_msg']:.0f}, router {row['router_us_per_msg']:.0f} "
            f"µs/msg (best of {args.repeats}; received {row['received']})"
        )


if __name__ == "__main__":
    main()
