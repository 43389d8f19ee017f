"""The same agent tick in a crowd of N processes: what the machine alone adds as N grows.

`uv run python -m benchmarks.crowd [--sizes 10,50] [--ms-per-robot 2] [--seconds 15]
[--repeats 3] [--stagger]`. Each of N processes runs `benchmarks.tick`'s agent (robot 1
of `paper-case-1` on its own Zenoh session with no links, a loopback motor controller on
simulated time) and ticks it once a period, the period N × `--ms-per-robot` long, so the
machine carries the same CPU load at every N: only the number of processes that take
turns on its cores and caches changes. The processes wake together at the same instants,
as a lockstep fleet's agents do when the clock's tick arrives (`--stagger` spreads their
wakes evenly over the period instead). Each tick's CPU is taken with the thread's clock,
as the agent's stats take it, so waiting for a core is not counted: whatever grows with
N is the machine's caches and scheduler, not the agent's work, which is the same tick
with the same inputs at every N. Sizes alternate within each repeat; the best of the
repeats is printed per size, and the ratio of each size's best to the first size's.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks.tick import _feed, warmed_agent

START_AFTER_S = 0.5  # from the moment the last process is ready to the first common instant


def child(period_s: float, seconds: float, offset_s: float) -> None:
    """Warm one agent up, say "ready", read the common start instant (time.monotonic)
    from stdin, tick at start + offset_s + k·period_s for `seconds` and print the CPU of
    each tick (ms) as JSON."""
    with tempfile.TemporaryDirectory() as folder, warmed_agent(Path(folder)) as run:
        agent, others, tick = run
        print("ready", flush=True)
        start_s = float(sys.stdin.readline())
        cpu_ms: list[float] = []
        wake_s = start_s + offset_s
        while wake_s < start_s + seconds:
            delay_s = wake_s - time.monotonic()
            if delay_s > 0.0:
                time.sleep(delay_s)
            tick += 1
            _feed(agent, others, tick)
            agent.tick(None)
            cpu_ms.append(agent.stats.tick_cpu_ms[-1])
            wake_s += period_s
    print(json.dumps({"tick_cpu_ms": cpu_ms}))


def crowd(size: int, ms_per_robot: float, seconds: float, stagger: bool) -> dict[str, float]:
    """One run of `size` processes: the mean over them of each one's median tick CPU."""
    period_s = size * ms_per_robot / 1e3
    procs = []
    for k in range(size):
        offset_s = period_s * k / size if stagger else 0.0
        argv = ["--child", str(period_s), str(seconds), str(offset_s)]
        command = [sys.executable, "-m", "benchmarks.crowd", *argv]
        pipes = {"stdin": subprocess.PIPE, "stdout": subprocess.PIPE}
        procs.append(subprocess.Popen(command, text=True, **pipes))
    for proc in procs:
        assert proc.stdout is not None
        if proc.stdout.readline().strip() != "ready":
            raise SystemExit("a crowd process did not start")
    start_s = time.monotonic() + START_AFTER_S
    for proc in procs:
        assert proc.stdin is not None
        proc.stdin.write(f"{start_s!r}\n")
        proc.stdin.flush()
    medians, ticks = [], 0
    for proc in procs:
        out, _ = proc.communicate()
        if proc.returncode != 0:
            raise SystemExit(f"a crowd process failed (exit {proc.returncode})")
        samples = json.loads(out)["tick_cpu_ms"]
        if not samples:
            raise SystemExit("a crowd process ticked no tick: raise --seconds")
        medians.append(statistics.median(samples))
        ticks += len(samples)
    return {"processes": size, "period_ms": period_s * 1e3, "ticks": ticks,
            "cpu_ms_per_tick": statistics.fmean(medians)}  # fmt: skip


def main() -> None:
    if len(sys.argv) == 5 and sys.argv[1] == "--child":
        child(*(float(value) for value in sys.argv[2:]))
        return
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--sizes", default="10,50")
    parser.add_argument("--ms-per-robot", type=float, default=2.0)
    parser.add_argument("--seconds", type=float, default=15.0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--stagger", action="store_true")
    args = parser.parse_args()
    try:
        sizes = [int(size) for size in args.sizes.split(",")]
    except ValueError:
        parser.error(f"--sizes takes process counts, comma-separated, not {args.sizes!r}")
    if not sizes or min(sizes) < 1 or args.ms_per_robot <= 0.0 or args.repeats < 1:
        parser.error("sizes, --ms-per-robot and --repeats must be positive")
    runs: dict[int, list[float]] = {size: [] for size in sizes}
    for _ in range(args.repeats):
        for size in sizes:
            result = crowd(size, args.ms_per_robot, args.seconds, args.stagger)
            runs[size].append(result["cpu_ms_per_tick"])
            print(f"{size:3d} processes, a tick every {result['period_ms']:g} ms: "
                  f"{result['cpu_ms_per_tick']:.3f} ms CPU a tick", flush=True)  # fmt: skip
    first = min(runs[sizes[0]])
    for size in sizes:
        best = min(runs[size])
        print(f"best of {args.repeats}, {size:3d} processes: {best:.3f} ms a tick "
              f"({best / first:.2f}× {sizes[0]})")  # fmt: skip


if __name__ == "__main__":
    main()
