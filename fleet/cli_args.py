"""Value types for the command lines' options: a bad value is refused while the
arguments are parsed (argparse's usage line and exit code 2), naming what was expected,
before anything starts."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path

from fleet import defaults
from fleet.errors import FleetError
from fleet.keys import check_feed_key


def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None


def _whole_number(text: str, low: int, high: int | None = None) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
    if value < low or (high is not None and value > high):
        bounds = f"at least {low}" if high is None else f"from {low} to {high}"
        raise argparse.ArgumentTypeError(f"must be {bounds}, got {text}")
    return value


def positive(text: str, what: str, high: float = defaults.OPTION_MAX) -> float:
    """A number above 0 and at most `high`; `what` names it in the error ("rate in Hz")."""
    value = _number(text)
    if not 0 < value <= high:  # NaN is neither
        raise argparse.ArgumentTypeError(f"must be a positive {what} up to {high:g}, got {text}")
    return value


def positive_of(what: str, high: float = defaults.OPTION_MAX) -> Callable[[str], float]:
    """`positive` as an argparse type: `type=positive_of("period in s")`."""

    def parse(text: str) -> float:
        return positive(text, what, high)

    return parse


def non_negative_of(what: str, high: float = defaults.OPTION_MAX) -> Callable[[str], float]:
    """A number from 0 to `high`, as an argparse type."""

    def parse(text: str) -> float:
        value = _number(text)
        if not 0 <= value <= high:
            raise argparse.ArgumentTypeError(f"must be a {what} from 0 to {high:g}, got {text}")
        return value

    return parse


def seed(text: str) -> int:
    """A random seed: a whole number of at least 0 (numpy's generators take no other)."""
    return _whole_number(text, 0)


def positive_count(text: str) -> int:
    """A whole number of at least 1."""
    return _whole_number(text, 1)


def view_backlog(text: str) -> int:
    """How many messages a viewer may fall behind: from 1 to a million."""
    return _whole_number(text, 1, defaults.VIEW_BACKLOG_MAX_MESSAGES)


def realtime_priority(text: str) -> int:
    """A SCHED_FIFO priority, as `[loop] realtime_priority` takes it."""
    return _whole_number(text, defaults.REALTIME_PRIORITY_MIN, defaults.REALTIME_PRIORITY_MAX)


def unix_time_s(text: str) -> float:
    """A time as messages stamp it: UNIX seconds (or simulated ones), finite, from 0."""
    value = _number(text)
    if not 0 <= value <= defaults.MAX_TIME_S:
        raise argparse.ArgumentTypeError(
            f"must be a time from 0 to {defaults.MAX_TIME_S:g} s, got {text}"
        )
    return value


SPEEDUP_RANGE = (1e-3, 1e6)


def speedup(text: str) -> float | None:
    """`max` (None: as fast as the fleet goes) or a factor of real time."""
    if text == "max":
        return None
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"takes a number or max, got {text!r}") from None
    low, high = SPEEDUP_RANGE
    if not low <= value <= high:
        raise argparse.ArgumentTypeError(f"must be from {low:g} to {high:g}, or max, got {text}")
    return value


def path_arg(text: str) -> Path:
    """A file or folder path; an empty one, which would mean the current folder, is not."""
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty path: name a file or folder")
    return Path(text)


def fleet_id(text: str) -> str:
    """A fleet id, as every key of the fleet spells it."""
    from fleet.keys import check_id

    try:
        return check_id(text, "fleet id")
    except FleetError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def feed_key(text: str) -> str:
    """One Zenoh key of an outside feed (no wildcards)."""
    try:
        return check_feed_key(text)
    except FleetError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def add_view_backlog(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup, when: str = ""
) -> None:
    """`--view-backlog MESSAGES`, as every command that serves the view takes it; `when`
    says when it applies ("with --view: ")."""
    parser.add_argument(
        "--view-backlog", type=view_backlog, default=defaults.VIEW_BACKLOG_MESSAGES,
        metavar="MESSAGES",
        help=f"{when}messages a viewer may fall behind before it loses its oldest "
        "(default %(default)s)",
    )  # fmt: skip


def add_pose_fix_arguments(parser: argparse.ArgumentParser) -> None:
    """The simulated motion-capture feed's noise and latency (`--absolute-pose-hz`)."""
    parser.add_argument(
        "--pose-fix-std-m", type=positive_of("deviation in m"), default=defaults.POSE_FIX_STD_M,
        metavar="M", help="with --absolute-pose-hz: each fix's position noise, standard "
        "deviation (default %(default)s m)",
    )  # fmt: skip
    parser.add_argument(
        "--pose-fix-std-rad", type=positive_of("deviation in rad"),
        default=defaults.POSE_FIX_STD_RAD, metavar="RAD",
        help="with --absolute-pose-hz: each fix's heading noise (default %(default)s rad)",
    )  # fmt: skip
    parser.add_argument(
        "--pose-fix-latency-s", type=non_negative_of("latency in s"),
        default=defaults.POSE_FIX_LATENCY_S, metavar="S",
        help="with --absolute-pose-hz: how old each fix is when it arrives (default "
        "%(default)s s)",
    )  # fmt: skip


def add_link_tcp_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of the emulated links' TCP and of the routers' thinning on them, one
    definition for `fleet sim --distributed` and `fleet bench links`."""
    parser.add_argument(
        "--link-tcp", metavar="NAME", default=defaults.LINK_TCP_CONGESTION_CONTROL,
        help="the TCP congestion control both ends of every emulated link run, whatever "
        f"this machine's default: {defaults.LINK_TCP_CONGESTION_CONTROL} (the default: a "
        "stock Linux's, as on a robot and a laptop), bbr, reno, or another the kernel has",
    )  # fmt: skip
    parser.add_argument(
        "--link-stream-hz", type=float, default=defaults.WLAN_STREAM_HZ, metavar="HZ",
        help="each robot's state and the target go over the emulated links at most this "
        f"often, thinned by the router as on a real WLAN (default {defaults.WLAN_STREAM_HZ:g}; "
        "0: every one)",
    )  # fmt: skip
    parser.add_argument(
        "--link-rto-min-ms", type=int, default=defaults.WLAN_TCP_RTO_MIN_MS, metavar="MS",
        help="the floor of TCP's retransmission timeout on the emulated links' routes, as "
        f"docs/deploy.md sets a WLAN's (default {defaults.WLAN_TCP_RTO_MIN_MS}; 0: the "
        "kernel's, 200)",
    )  # fmt: skip
    parser.add_argument(
        "--link-delayed-acks", action="store_true",
        help="the kernel's delayed TCP acknowledgements on the emulated links (by default "
        "their routes acknowledge every segment at once, quickack, as docs/deploy.md sets "
        "a WLAN's)",
    )  # fmt: skip
