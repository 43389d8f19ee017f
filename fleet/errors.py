"""The one exception type for errors a user can fix (bad files, bad options, missing devices).

The CLI prints such an error as one line and exits non-zero, never with a traceback.
"""

from __future__ import annotations

import contextlib
import faulthandler
import signal
import sys
from collections.abc import Callable


class FleetError(Exception):
    """An error caused by user input or the environment, reported as one clear message."""


class StoppedEarly(Exception):  # noqa: N818 (not an error: the command was asked to stop)
    """A signal asked the command to stop before it had started (while it waited for the
    router): it leaves with status 0, as it would have from its loop."""


def warn(program: str, warnings: list[str]) -> None:
    """What a command goes on with but the user should know: one line each on stderr."""
    for text in warnings:
        print(f"{program}: warning: {text}", file=sys.stderr)


def dump_stacks_on_sigusr1() -> None:
    """SIGUSR1 writes every thread's stack to stderr: a process that will not stop can be
    asked where it is stuck before it is killed (`Child.stop` does)."""
    stream = sys.__stderr__  # the process's own, even where a caller swapped sys.stderr
    if stream is None:
        return
    # io.UnsupportedOperation (an OSError and a ValueError): a stream with no descriptor
    with contextlib.suppress(OSError, ValueError):
        faulthandler.register(signal.SIGUSR1, file=stream, all_threads=True)


def run_command(program: str, func: Callable[[], int | None]) -> int:
    """Run a command's handler: a FleetError is one line on stderr and exit status 2, a
    stop before it started (`StoppedEarly`) one line and 0, a Ctrl-C 130, never a
    traceback."""
    dump_stacks_on_sigusr1()
    try:
        return int(func() or 0)
    except FleetError as err:
        print(f"{program}: error: {err}", file=sys.stderr)
        return 2
    except StoppedEarly as stopped:
        print(f"{program}: {stopped}", file=sys.stderr)
        return 0
    except MemoryError:  # numpy's error for an array the machine cannot hold is one too
        print(f"{program}: error: not enough memory for this run (fewer robots, runs or "
              "steps?)", file=sys.stderr)  # fmt: skip
        return 2
    except KeyboardInterrupt:
        return 130
