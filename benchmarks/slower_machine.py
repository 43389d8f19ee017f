"""Run a command as if on a machine K times slower: the test suite's time and timing margins
on slower hardware, measured rather than guessed.

`sudo uv run python -m benchmarks.slower_machine --factor 3 -- uv run pytest` puts the
command (and every process it starts) in a cgroup whose CPU quota is the machine's cores
divided by K: with 2 cores and K = 3, two thirds of one core in all. The quota is handed
out per short period (10 ms), so a real-time loop sees stalls of a few milliseconds, not
of a tenth of a second. What it cannot do is slow one thread alone: a single thread still
runs at full speed while it has quota left, so single-threaded work is slowed less than
K times (with 2 cores and K = 3, 1.5 times) and the figure is a lower bound for what is
single-threaded. Needs root and a cgroup filesystem (v2 `cpu.max`, or v1 `cpu`).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import subprocess
import sys
import time
from pathlib import Path

PERIOD_US = 10_000
_V2 = Path("/sys/fs/cgroup")
_V1 = Path("/sys/fs/cgroup/cpu")


def _make_group(name: str, quota_us: int) -> Path:
    """A cgroup with `quota_us` of CPU per PERIOD_US; its `cgroup.procs` file to join it."""
    if (_V2 / "cgroup.controllers").exists():
        group = _V2 / name
        group.mkdir(exist_ok=True)
        (group / "cpu.max").write_text(f"{quota_us} {PERIOD_US}\n")
    elif (_V1 / "cpu.cfs_quota_us").exists():
        group = _V1 / name
        group.mkdir(exist_ok=True)
        (group / "cpu.cfs_period_us").write_text(f"{PERIOD_US}\n")
        (group / "cpu.cfs_quota_us").write_text(f"{quota_us}\n")
    else:
        raise SystemExit("slower_machine: no cgroup cpu controller found under /sys/fs/cgroup")
    return group / "cgroup.procs"


def main() -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--factor", type=float, default=3.0, help="how many times slower")
    parser.add_argument("command", nargs=argparse.REMAINDER, help="-- then the command")
    args = parser.parse_args()
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    if not command or not args.factor >= 1:
        parser.error("give a factor ≥ 1 and a command after --")
    cores = os.cpu_count() or 1
    quota_us = max(1000, round(cores * PERIOD_US / args.factor))
    try:
        procs = _make_group(f"slower-x{args.factor:g}", quota_us)
    except PermissionError:
        raise SystemExit("slower_machine: making a cgroup needs root") from None
    print(f"slower_machine: {cores} cores, {quota_us / PERIOD_US:.2f} of one core in all "
          f"({args.factor:g}× slower)", flush=True)  # fmt: skip
    started = time.monotonic()
    try:
        # the child joins the group before it runs the command, so all it starts is in it
        join = lambda: procs.write_text(f"{os.getpid()}\n")  # noqa: E731
        returncode = subprocess.call(command, preexec_fn=join)
    except (OSError, subprocess.SubprocessError) as err:
        raise SystemExit(f"slower_machine: could not run {command[0]!r}: {err}") from None
    finally:
        with contextlib.suppress(OSError):  # empty once the command and its children end
            procs.parent.rmdir()
    print(f"slower_machine: exit {returncode} after {time.monotonic() - started:.0f} s")
    return returncode


if __name__ == "__main__":
    sys.exit(main())
