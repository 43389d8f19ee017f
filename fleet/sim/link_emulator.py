"""The link emulator: a userspace forwarder that carries each robot's packets to the
ground's namespace and back through `fleet.sim.link_model`, so the kernel's own TCP and
UDP meet delay, jitter, burst loss, duplication, a rate cap, stalls and cuts.

    python -m fleet.sim.link_emulator SPEC.json

SPEC (JSON):

    {"seed": 7,
     "links": [{"robot_id": "r1", "robot_ns": "zf12", "ground_ns": "zfg3",
                "robot_ip": "10.231.0.50", "ground_ip": "10.231.0.49", "slot": 12,
                "up": "wlan-busy", "down": {"based_on": "wlan-busy", "delay_s": 0.02}}],
     "events": [{"at_s": 5.0, "robot_id": "r1", "cut": true},
                {"at_s": 8.0, "robot_id": "r1", "heal": true},
                {"at_s": 9.0, "robot_id": "r1", "profile": "wlan-poor"}],
     "tcp_congestion_control": "cubic", "tcp_rto_min_ms": 20, "tcp_quickack": true}

A profile is a built-in name, a .toml file, or a table of `LinkProfile` fields (with
`name` and `based_on` if wanted). "up" is robot → ground, "down" ground → robot. For each
link the emulator makes two TUN devices here, `zfu<slot>` and `zfd<slot>` (`slot` is the
link's index when not given), moves the first into the robot's namespace and the second
into the ground's, gives them the point-to-point addresses `robot_ip peer ground_ip` and
`ground_ip peer robot_ip` (the peer route comes with them), turns their IPv6 off (no
router solicitations on the link) and brings them up. With `tcp_congestion_control` (a
name the kernel has), `tcp_rto_min_ms` (absent or null: each namespace's default, and
the kernel's 200 ms) and `tcp_quickack` (true: every segment acknowledged at once; absent
or false: the kernel's delayed acknowledgements) each end's route to the other carries
them (`congctl`, `rto_min`, `quickack 1`), so every TCP connection over the link, dialled
or accepted, runs with them at both ends;
then it prints
`link-emulator: ready {"clock_unix_s": T}`, T the UNIX time its clock started: events
and the profiles' stalls count from it.

An event (`at_s` seconds after ready, on the monotonic clock) or a command (a JSON line
on stdin, the same without `at_s`, applied at once) does one of: `"profile": P` sets the
link's profile, `"cut": true` loses every packet, `"heal": true` ends a cut; both
directions, or only `"direction": "up"` or `"down"`. `{"stats": true}` prints the counts
so far (`link-emulator: stats-so-far {...}`). Each command is answered with
`link-emulator: applied {...}` or `link-emulator: refused REASON`, each event with
`link-emulator: event {...}`. End of stdin only ends the commands (the emulator may run
with stdin /dev/null, events alone).

One thread: a select(2) loop over every TUN device's fd, and a heap of the packets on
their way, each written to the other end's device when the model releases it; the loop
sleeps until the next release or event (select's timeout is in microseconds, epoll's in
milliseconds, which would release packets up to 1 ms late). Nothing blocks: a write the
kernel refuses (EAGAIN, ENOBUFS, a device gone) is a loss of its own, `lost_write`.
SIGTERM or SIGINT (or SIGHUP) ends it with code 0, and so does the end of every device
(their namespaces deleted): the devices close (and disappear) and it prints one line
`link-emulator: stats {...}`, per robot and direction: packets_in, bytes_in, lost (by
the model, cuts and a full queue's tail drops included), queue_dropped, delivered
(copies written, duplicates included), bytes_delivered, lost_write, duplicated,
held_by_stall, pending (still on their way at the end), and the direction's profile
and whether it is cut.

`LinkEmulator` runs it as a child of this process and tells it what to do.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import heapq
import json
import math
import os
import random
import re
import select
import shutil
import signal
import struct
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any, TextIO

from fleet.errors import FleetError
from fleet.sim.link_model import LinkDirection, LinkProfile, load_profile, profile_from_mapping
from fleet.sim.processes import Child

PREFIX = "link-emulator: "
READY = f"{PREFIX}ready"
STATS = f"{PREFIX}stats "
STATS_SO_FAR = f"{PREFIX}stats-so-far "
APPLIED = f"{PREFIX}applied "
REFUSED = f"{PREFIX}refused "
EVENT = f"{PREFIX}event "

TUN_PATH = "/dev/net/tun"
TUNSETIFF = 0x400454CA
IFF_TUN = 0x0001
IFF_NO_PI = 0x1000
IFNAMSIZ = 16
FD_SETSIZE = 1024
READ_BYTES = 65536  # more than any packet a TUN device of MTU 1500 hands over
READS_PER_WAKE = 64  # packets read from one device before releases are looked at again
DIRECTIONS = ("up", "down")
_WRITE_LOSSES = {errno.EAGAIN, errno.ENOBUFS}


# --- the spec -------------------------------------------------------------------------


def profile_of(value: Any, where: str) -> LinkProfile:
    """A profile from a spec: a built-in name or .toml file, or a table of fields."""
    if isinstance(value, str):
        return load_profile(value)
    if isinstance(value, dict):
        values = dict(value)
        name = str(values.pop("name", "custom"))
        return profile_from_mapping(name, values)
    raise FleetError(f"{where}: a profile is a name or a table, not {value!r}")


@dataclass(frozen=True)
class LinkSpec:
    robot_id: str
    robot_ns: str
    ground_ns: str
    robot_ip: str
    ground_ip: str
    up: LinkProfile
    down: LinkProfile
    robot_dev: str  # in the robot's namespace: where its up packets enter
    ground_dev: str  # in the ground's: where its down packets enter


@dataclass(frozen=True)
class Action:
    """What an event or a command does to one link."""

    robot_id: str
    directions: tuple[str, ...]
    cut: bool | None = None  # True: cut, False: heal, None: neither
    profile: LinkProfile | None = None
    at_s: float | None = None  # an event's time after ready; None for a command
    stats: bool = False  # a command that asks for the counts so far

    def describe(self) -> dict[str, Any]:
        said: dict[str, Any] = {}
        if self.stats:
            return {"stats": True}
        if self.at_s is not None:
            said["at_s"] = self.at_s
        said["robot_id"] = self.robot_id
        said["direction"] = "both" if len(self.directions) == 2 else self.directions[0]
        if self.cut is True:
            said["cut"] = True
        elif self.cut is False:
            said["heal"] = True
        if self.profile is not None:
            said["profile"] = self.profile.name
        return said


@dataclass(frozen=True)
class Spec:
    seed: int
    links: tuple[LinkSpec, ...]
    events: tuple[Action, ...]
    tcp_congestion_control: str | None = None  # None: each namespace's own
    tcp_rto_min_ms: int | None = None  # None: the kernel's (200 ms)
    tcp_quickack: bool = False  # False: the kernel's delayed acknowledgements


def _text(entry: dict[str, Any], key: str, where: str, empty: bool = False) -> str:
    value = entry.get(key)
    if not isinstance(value, str) or not (value or empty):
        raise FleetError(f"{where}: {key!r} must be a non-empty string, not {value!r}")
    return value


def action_of(entry: Any, robot_ids: set[str], where: str, timed: bool) -> Action:
    """An event (`timed`) or a command from its JSON object."""
    if not isinstance(entry, dict):
        raise FleetError(f"{where}: must be a JSON object, not {entry!r}")
    if not timed and entry.get("stats") is True and set(entry) == {"stats"}:
        return Action(robot_id="", directions=(), stats=True)
    known = {"robot_id", "direction", "profile", "cut", "heal"} | ({"at_s"} if timed else set())
    unknown = sorted(set(entry) - known)
    if unknown:
        raise FleetError(
            f"{where}: unknown {', '.join(unknown)} (known: {', '.join(sorted(known))})"
        )
    robot_id = _text(entry, "robot_id", where)
    if robot_id not in robot_ids:
        raise FleetError(f"{where}: no link for robot {robot_id!r}")
    direction = entry.get("direction", "both")
    if direction not in ("both", *DIRECTIONS):
        raise FleetError(f"{where}: direction must be up, down or both, not {direction!r}")
    directions = DIRECTIONS if direction == "both" else (direction,)
    what = [key for key in ("profile", "cut", "heal") if key in entry]
    if len(what) != 1:
        raise FleetError(f"{where}: needs exactly one of profile, cut: true, heal: true")
    at_s: float | None = None
    if timed:
        at = entry.get("at_s")
        if isinstance(at, bool) or not isinstance(at, int | float) or not math.isfinite(at):
            raise FleetError(f"{where}: at_s must be a number of seconds, not {at!r}")
        at_s = float(at)
    if what[0] == "profile":
        profile = profile_of(entry["profile"], where)
        return Action(robot_id, directions, profile=profile, at_s=at_s)
    if entry[what[0]] is not True:
        raise FleetError(f"{where}: {what[0]} must be true, not {entry[what[0]]!r}")
    return Action(robot_id, directions, cut=what[0] == "cut", at_s=at_s)


def robot_device(slot: int) -> str:
    """The name of the link's device in the robot's namespace."""
    return f"zfu{slot}"


def ground_device(slot: int) -> str:
    """The name of the link's device at the ground's end: the interface the ground's
    router reaches that robot through."""
    return f"zfd{slot}"


def spec_of(raw: Any) -> Spec:
    """The spec from its parsed JSON; FleetError naming the first thing wrong."""
    if not isinstance(raw, dict):
        raise FleetError("link-emulator spec: must be a JSON object")
    known = {"seed", "links", "events", "tcp_congestion_control", "tcp_rto_min_ms", "tcp_quickack"}
    unknown = sorted(set(raw) - known)
    if unknown:
        raise FleetError(f"link-emulator spec: unknown {', '.join(unknown)}")
    seed = raw.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise FleetError(f"link-emulator spec: seed must be an integer, not {seed!r}")
    entries = raw.get("links")
    if not isinstance(entries, list) or not entries:
        raise FleetError("link-emulator spec: links must be a non-empty list")
    links = []
    for k, entry in enumerate(entries):
        where = f"link-emulator spec: links[{k}]"
        if not isinstance(entry, dict):
            raise FleetError(f"{where}: must be a JSON object")
        slot = entry.get("slot", k)
        if isinstance(slot, bool) or not isinstance(slot, int) or slot < 0:
            raise FleetError(f"{where}: slot must be an integer ≥ 0, not {slot!r}")
        robot_dev, ground_dev = robot_device(slot), ground_device(slot)
        if len(robot_dev) >= IFNAMSIZ:
            raise FleetError(f"{where}: slot {slot} makes a device name too long")
        links.append(
            LinkSpec(
                robot_id=_text(entry, "robot_id", where),
                robot_ns=_text(entry, "robot_ns", where),
                # "": the ground's end stays in the emulator's own namespace
                ground_ns=_text(entry, "ground_ns", where, empty=True),
                robot_ip=_text(entry, "robot_ip", where),
                ground_ip=_text(entry, "ground_ip", where),
                up=profile_of(entry.get("up", "perfect"), f"{where}.up"),
                down=profile_of(entry.get("down", "perfect"), f"{where}.down"),
                robot_dev=robot_dev,
                ground_dev=ground_dev,
            )
        )
    ids = [link.robot_id for link in links]
    if len(set(ids)) != len(ids):
        raise FleetError(f"link-emulator spec: a robot has two links: {ids}")
    devices = [dev for link in links for dev in (link.robot_dev, link.ground_dev)]
    if len(set(devices)) != len(devices):
        raise FleetError("link-emulator spec: two links have the same slot")
    raw_events = raw.get("events", [])
    if not isinstance(raw_events, list):
        raise FleetError("link-emulator spec: events must be a list")
    events = [
        action_of(entry, set(ids), f"link-emulator spec: events[{k}]", timed=True)
        for k, entry in enumerate(raw_events)
    ]
    events.sort(key=lambda event: event.at_s or 0.0)
    congestion = raw.get("tcp_congestion_control")
    if congestion is not None:
        checked_congestion_control(congestion, "link-emulator spec: tcp_congestion_control")
    rto_min_ms = raw.get("tcp_rto_min_ms")
    if rto_min_ms is not None:
        checked_rto_min_ms(rto_min_ms, "link-emulator spec: tcp_rto_min_ms")
    quickack = raw.get("tcp_quickack", False)
    if not isinstance(quickack, bool):
        raise FleetError(
            f"link-emulator spec: tcp_quickack must be true or false, not {quickack!r}"
        )
    return Spec(seed, tuple(links), tuple(events), congestion, rto_min_ms, quickack)


def checked_rto_min_ms(value: Any, where: str = "--link-rto-min-ms") -> int:
    """`value` if it can be a route's minimum TCP retransmission timeout in ms, else
    FleetError."""
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 10_000:
        raise FleetError(f"{where} must be a whole number of ms from 1 to 10000, not {value!r}")
    return value


def checked_congestion_control(name: Any, where: str = "--link-tcp") -> str:
    """`name` if it can name a TCP congestion control (cubic, bbr, …: whether the kernel
    has it, its routes say when the links are made), else FleetError."""
    if not isinstance(name, str) or not re.fullmatch(r"[a-z][a-z0-9_]{0,15}", name):
        raise FleetError(
            f"{where} must name a TCP congestion control (cubic, bbr, reno, …), not {name!r}"
        )
    return name


def load_spec(path: Path) -> Spec:
    try:
        raw = json.loads(path.read_text(encoding="utf-8"))
    except OSError as err:
        raise FleetError(f"link-emulator spec {path}: {err.strerror or err}") from None
    except json.JSONDecodeError as err:
        raise FleetError(f"link-emulator spec {path}: not JSON: {err}") from None
    return spec_of(raw)


# --- the devices ----------------------------------------------------------------------


def open_tun(name: str) -> int:
    """A new TUN device `name` (IP packets, no header), its fd non-blocking."""
    fd = os.open(TUN_PATH, os.O_RDWR | os.O_NONBLOCK | os.O_CLOEXEC)
    try:
        request = struct.pack("16sH22x", name.encode(), IFF_TUN | IFF_NO_PI)
        fcntl.ioctl(fd, TUNSETIFF, request)
    except OSError:
        os.close(fd)
        raise
    return fd


def _ip_batch(lines: list[str], namespace: str | None = None) -> None:
    where = [] if not namespace else ["-n", namespace]
    done = subprocess.run(
        ["ip", *where, "-b", "-"], input="\n".join(lines) + "\n", capture_output=True,
        text=True, timeout=30.0,
    )  # fmt: skip
    if done.returncode != 0:  # on one line: the log's last line is what a run reports
        said = "; ".join(line.strip() for line in done.stderr.splitlines() if line.strip())
        raise FleetError(f"ip {' '.join(where)} -b: {said or done.returncode}")


def _ipv6_off(namespace: str, devices: list[str]) -> None:
    """IPv6 off on `devices` (best effort: a kernel without IPv6 has nothing to turn off)."""
    if shutil.which("sysctl") is None:
        return
    settings = [f"net.ipv6.conf.{dev}.disable_ipv6=1" for dev in devices]
    inside = ["ip", "netns", "exec", namespace] if namespace else []
    subprocess.run(
        [*inside, "sysctl", "-q", "-w", *settings], capture_output=True, timeout=30.0
    )  # fmt: skip


def make_devices(
    links: tuple[LinkSpec, ...], tcp_congestion_control: str | None = None,
    tcp_rto_min_ms: int | None = None, tcp_quickack: bool = False,
) -> list[tuple[int, int]]:  # fmt: skip
    """Each link's (robot-side fd, ground-side fd), the devices moved, addressed, up.
    With `tcp_congestion_control` (`tcp_rto_min_ms`, `tcp_quickack`), each end's route to
    the other carries it (`congctl`, `rto_min`, `quickack 1`): a TCP connection over the
    link, dialled or accepted, runs with it at both ends, whatever its namespace's
    default (and nothing else on the machine changes)."""
    fds: list[tuple[int, int]] = []
    try:
        for link in links:
            robot_fd = open_tun(link.robot_dev)
            try:
                fds.append((robot_fd, open_tun(link.ground_dev)))
            except OSError:
                os.close(robot_fd)
                raise
        moves = []
        for link in links:
            moves.append(f"link set {link.robot_dev} netns {link.robot_ns}")
            if link.ground_ns:
                moves.append(f"link set {link.ground_dev} netns {link.ground_ns}")
        _ip_batch(moves)
        inside: dict[str, list[tuple[str, str, str]]] = {}  # namespace: (dev, local, peer)
        for link in links:
            inside.setdefault(link.robot_ns, []).append(
                (link.robot_dev, link.robot_ip, link.ground_ip)
            )
            inside.setdefault(link.ground_ns, []).append(
                (link.ground_dev, link.ground_ip, link.robot_ip)
            )
        for namespace, devices in inside.items():
            _ipv6_off(namespace, [dev for dev, _, _ in devices])
            lines = [f"addr add {local} peer {peer} dev {dev}" for dev, local, peer in devices]
            lines += [f"link set {dev} up" for dev, _, _ in devices]
            metrics = ""
            if tcp_congestion_control is not None:
                metrics += f" congctl {tcp_congestion_control}"
            if tcp_rto_min_ms is not None:
                metrics += f" rto_min {tcp_rto_min_ms}ms"
            if tcp_quickack:
                metrics += " quickack 1"
            if metrics:
                lines += [
                    f"route replace {peer} dev {dev} proto kernel scope link src {local}{metrics}"
                    for dev, local, peer in devices
                ]  # fmt: skip
            _ip_batch(lines, namespace)
    except BaseException:
        for pair in fds:
            for fd in pair:
                os.close(fd)
        raise
    return fds


# --- forwarding -----------------------------------------------------------------------


@dataclass(eq=False)
class Direction:
    """One direction of one link as it runs: its model, where it writes, its counts."""

    robot_id: str
    name: str  # "up" or "down"
    model: LinkDirection
    in_fd: int
    out_fd: int
    bytes_in: int = 0
    delivered: int = 0
    bytes_delivered: int = 0
    lost_write: int = 0
    pending: int = 0
    write_errors: dict[str, int] = field(default_factory=dict)

    def counts(self) -> dict[str, Any]:
        model = self.model
        counts: dict[str, Any] = {
            "profile": model.profile.name,
            "cut": model.cut,
            "packets_in": model.admitted,
            "bytes_in": self.bytes_in,
            "lost": model.lost,
            "queue_dropped": model.queue_dropped,
            "delivered": self.delivered,
            "bytes_delivered": self.bytes_delivered,
            "lost_write": self.lost_write,
            "duplicated": model.duplicated,
            "held_by_stall": model.held_by_stall,
            "pending": self.pending,
        }
        if self.write_errors:
            counts["write_errors"] = dict(self.write_errors)
        return counts


def _say(line: str, out: TextIO = sys.stdout) -> None:
    with contextlib.suppress(OSError, ValueError):
        out.write(line + "\n")
        out.flush()


class _Waiter:
    """Waits for any of `fds` to be readable, or a timeout: with select(2) while every fd
    fits it, since its timeout is in microseconds where epoll's is in milliseconds
    (rounded up, which would release packets up to 1 ms late); with epoll beyond."""

    def __init__(self, fds: list[int]) -> None:
        self.fds = list(fds)
        self._epoll: select.epoll | None = None
        if max(fds) >= FD_SETSIZE:
            self._epoll = select.epoll()
            for fd in fds:
                try:
                    self._epoll.register(fd, select.EPOLLIN)
                except OSError:  # /dev/null or a file, which epoll refuses: never ready
                    self.fds.remove(fd)

    def wait(self, timeout_s: float | None) -> list[int]:
        if self._epoll is not None:
            return [fd for fd, _ in self._epoll.poll(-1 if timeout_s is None else timeout_s)]
        return select.select(self.fds, [], [], timeout_s)[0]

    def remove(self, fd: int) -> None:
        if fd in self.fds:
            self.fds.remove(fd)
            if self._epoll is not None:
                self._epoll.unregister(fd)

    def close(self) -> None:
        if self._epoll is not None:
            self._epoll.close()


class Emulator:
    """The forwarding loop over every link's two devices (fds made by `make_devices`)."""

    def __init__(self, spec: Spec, fds: list[tuple[int, int]], start_s: float) -> None:
        self.spec = spec
        self.start_s = start_s
        self.stopping = False
        self.links: dict[str, dict[str, Direction]] = {}
        self._by_fd: dict[int, Direction] = {}
        for link, (robot_fd, ground_fd) in zip(spec.links, fds, strict=True):
            pair = {}
            for name, profile, in_fd, out_fd in (
                ("up", link.up, robot_fd, ground_fd),
                ("down", link.down, ground_fd, robot_fd),
            ):
                rng = random.Random(f"{spec.seed}/{link.robot_id}/{name}")
                model = LinkDirection(profile, rng, start_s)
                pair[name] = self._by_fd[in_fd] = Direction(
                    link.robot_id, name, model, in_fd, out_fd
                )
            self.links[link.robot_id] = pair
        self._heap: list[tuple[float, int, Direction, bytes]] = []
        self._seq = 0
        self._events = [
            (start_s + (event.at_s or 0.0), k, event) for k, event in enumerate(spec.events)
        ]
        heapq.heapify(self._events)
        self._stdin_buffer = b""

    def counts(self) -> dict[str, dict[str, dict[str, Any]]]:
        return {
            robot_id: {name: d.counts() for name, d in pair.items()}
            for robot_id, pair in self.links.items()
        }

    def apply(self, action: Action) -> None:
        for name in action.directions:
            model = self.links[action.robot_id][name].model
            if action.profile is not None:
                model.set_profile(action.profile)
            if action.cut is not None:
                model.cut = action.cut

    def _read(self, direction: Direction) -> bool:
        """Packets waiting on `direction`'s device, admitted; False once it is gone."""
        admit, heap, fd = direction.model.admit, self._heap, direction.in_fd
        for _ in range(READS_PER_WAKE):
            try:
                packet = os.read(fd, READ_BYTES)
            except BlockingIOError:
                return True
            except OSError as err:  # the device is gone (its namespace deleted)
                _say(f"{PREFIX}{direction.robot_id} {direction.name}: {err}", sys.stderr)
                return False
            if not packet:
                return True
            size = len(packet)
            direction.bytes_in += size
            for release_s in admit(time.monotonic(), size):
                self._seq += 1
                direction.pending += 1
                heapq.heappush(heap, (release_s, self._seq, direction, packet))
        return True

    def _release_due(self, now_s: float) -> None:
        heap = self._heap
        while heap and heap[0][0] <= now_s:
            _, _, direction, packet = heapq.heappop(heap)
            direction.pending -= 1
            try:
                os.write(direction.out_fd, packet)
            except OSError as err:
                direction.lost_write += 1
                if err.errno not in _WRITE_LOSSES:
                    name = errno.errorcode.get(err.errno or 0, str(err.errno))
                    direction.write_errors[name] = direction.write_errors.get(name, 0) + 1
                continue
            direction.delivered += 1
            direction.bytes_delivered += len(packet)

    def _events_due(self, now_s: float) -> None:
        while self._events and self._events[0][0] <= now_s:
            _, _, event = heapq.heappop(self._events)
            self.apply(event)
            said = dict(event.describe(), applied_at_s=round(time.monotonic() - self.start_s, 6))
            _say(EVENT + json.dumps(said))

    def _commands(self, data: bytes) -> None:
        self._stdin_buffer += data
        *lines, self._stdin_buffer = self._stdin_buffer.split(b"\n")
        robot_ids = set(self.links)
        for raw in lines:
            text = raw.decode("utf-8", "replace").strip()
            if not text:
                continue
            try:
                try:
                    entry = json.loads(text)
                except json.JSONDecodeError as err:
                    raise FleetError(f"not JSON: {err}") from None
                action = action_of(entry, robot_ids, "command", timed=False)
            except FleetError as err:
                _say(REFUSED + str(err))
                continue
            if action.stats:
                _say(STATS_SO_FAR + json.dumps(self.counts()))
                continue
            self.apply(action)
            _say(APPLIED + json.dumps(action.describe()))

    def run(self, wake_fd: int, commands_fd: int | None) -> None:
        """Forward until `stopping` is set (a signal, which also writes to `wake_fd`)."""
        watched: dict[int, Direction | str] = dict(self._by_fd)
        watched[wake_fd] = "wake"
        if commands_fd is not None:
            watched[commands_fd] = "commands"
        waiter = _Waiter(list(watched))
        devices_left = len(self._by_fd)
        heap, events, inf = self._heap, self._events, math.inf
        try:
            while not self.stopping:
                now_s = time.monotonic()
                if heap and heap[0][0] <= now_s:
                    self._release_due(now_s)
                if events and events[0][0] <= now_s:
                    self._events_due(now_s)
                next_s = min(heap[0][0] if heap else inf, events[0][0] if events else inf)
                timeout_s = None if next_s == inf else max(0.0, next_s - time.monotonic())
                for fd in waiter.wait(timeout_s):
                    what = watched[fd]
                    if isinstance(what, Direction):
                        if not self._read(what):
                            waiter.remove(fd)
                            devices_left -= 1
                            if devices_left == 0:  # its namespaces deleted: nothing to do
                                _say(f"{PREFIX}every device is gone", sys.stderr)
                                self.stopping = True
                    elif what == "wake":
                        with contextlib.suppress(BlockingIOError):
                            os.read(wake_fd, 4096)
                    else:
                        try:
                            chunk = os.read(fd, 65536)
                        except OSError:
                            chunk = b""
                        if chunk:
                            self._commands(chunk)
                        else:  # end of commands, not of the emulator
                            waiter.remove(fd)
        finally:
            waiter.close()


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if args in (["-h"], ["--help"]):
        print(__doc__)
        return 0
    if len(args) != 1:
        _say("usage: python -m fleet.sim.link_emulator SPEC.json", sys.stderr)
        return 2
    try:
        spec = load_spec(Path(args[0]))
    except FleetError as err:
        _say(str(err), sys.stderr)
        return 2
    stop_signals = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)
    wake_read, wake_write = os.pipe2(os.O_NONBLOCK | os.O_CLOEXEC)
    emulator: Emulator | None = None

    def on_signal(signum: int, frame: FrameType | None) -> None:
        if emulator is not None:
            emulator.stopping = True
        else:
            raise KeyboardInterrupt  # still making the devices: unwind and close them

    signal.set_wakeup_fd(wake_write)
    for signum in stop_signals:
        signal.signal(signum, on_signal)
    try:
        fds = make_devices(
            spec.links, spec.tcp_congestion_control, spec.tcp_rto_min_ms, spec.tcp_quickack
        )
    except KeyboardInterrupt:
        return 0
    except (OSError, FleetError) as err:
        _say(f"{PREFIX}cannot make the links: {err}", sys.stderr)
        return 1
    try:
        start_s, start_unix_s = time.monotonic(), time.time()
        emulator = Emulator(spec, fds, start_s)
        _say(READY + " " + json.dumps({"clock_unix_s": start_unix_s}))
        emulator.run(wake_read, sys.stdin.fileno() if sys.stdin is not None else None)
    finally:
        for pair in fds:
            for fd in pair:
                os.close(fd)
    _say(STATS + json.dumps(emulator.counts()))
    return 0


# --- as a child of this process -------------------------------------------------------


def emulator_argv(spec_path: Path) -> list[str]:
    """The emulator's command line (a `ChildGroup` may start it: events only, no stdin)."""
    return [sys.executable, "-m", "fleet.sim.link_emulator", str(spec_path)]


def write_spec(
    path: Path, links: list[dict[str, Any]], seed: int = 0,
    events: list[dict[str, Any]] | None = None, tcp_congestion_control: str | None = None,
    tcp_rto_min_ms: int | None = None, tcp_quickack: bool = False,
) -> Path:  # fmt: skip
    """A spec file for the emulator, checked as the emulator will check it."""
    raw = {"seed": seed, "links": links, "events": events or [],
           "tcp_congestion_control": tcp_congestion_control,
           "tcp_rto_min_ms": tcp_rto_min_ms, "tcp_quickack": tcp_quickack}  # fmt: skip
    spec_of(raw)
    path.write_text(json.dumps(raw, indent=2) + "\n", encoding="utf-8")
    return path


class LinkEmulator:
    """The emulator run by this process, with a pipe to its stdin for commands; its
    output goes to `log_path`. A context manager: it is stopped on leaving."""

    def __init__(self, spec_path: Path, log_path: Path) -> None:
        self.log_path = log_path
        self._stopped = False
        self.child = Child("link emulator", emulator_argv(spec_path), log_path, stdin_pipe=True)
        self.process = self.child.process

    @property
    def lines(self) -> list[str]:
        return self.child.lines

    def _wait_for(self, prefixes: tuple[str, ...], after: int, timeout_s: float) -> str:
        return self.child.wait_for_any(prefixes, timeout_s, after)

    def wait_ready(self, timeout_s: float = 30.0) -> float:
        """Wait until its links are up; the UNIX time its clock started (the time its
        events and stalls count from)."""
        said = self._wait_for((READY,), 0, timeout_s).removeprefix(READY)
        return float(json.loads(said)["clock_unix_s"])

    def send(self, command: dict[str, Any], timeout_s: float = 10.0) -> str:
        """Give it `command` and wait for its answer (FleetError if it refuses)."""
        assert self.process.stdin is not None
        after = len(self.lines)
        self.process.stdin.write(json.dumps(command) + "\n")
        self.process.stdin.flush()
        answer = self._wait_for((APPLIED, REFUSED, STATS_SO_FAR), after, timeout_s)
        if answer.startswith(REFUSED):
            raise FleetError(f"link emulator: {answer.removeprefix(REFUSED)}")
        return answer

    def cut(self, robot_id: str, direction: str = "both") -> None:
        self.send({"robot_id": robot_id, "cut": True, "direction": direction})

    def heal(self, robot_id: str, direction: str = "both") -> None:
        self.send({"robot_id": robot_id, "heal": True, "direction": direction})

    def set_profile(
        self, robot_id: str, profile: str | dict[str, Any], direction: str = "both"
    ) -> None:
        self.send({"robot_id": robot_id, "profile": profile, "direction": direction})

    def counts(self) -> dict[str, Any]:
        """The counts so far, per robot and direction."""
        return json.loads(self.send({"stats": True}).removeprefix(STATS_SO_FAR))

    def cpu_s(self) -> float:
        """The CPU time (user and system) it has used so far."""
        stat = Path(f"/proc/{self.process.pid}/stat").read_text()
        fields = stat[stat.rindex(")") + 2 :].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")

    def alive(self) -> bool:
        return self.process.poll() is None

    def kill(self) -> None:
        """SIGKILL: no stats, but its devices still go with it."""
        if self.alive():
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.process.pid, signal.SIGKILL)
        self.process.wait(10.0)

    def stop(self, timeout_s: float = 10.0) -> dict[str, Any] | None:
        """SIGTERM, wait (SIGKILL if it will not go); its final counts, if it printed them."""
        if not self._stopped:
            self._stopped = True
            self.child.stop(timeout_s)
            if self.process.stdin is not None:
                with contextlib.suppress(OSError):
                    self.process.stdin.close()
        final = [line for line in self.lines if line.startswith(STATS)]
        return json.loads(final[-1].removeprefix(STATS)) if final else None

    def __enter__(self) -> LinkEmulator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


if __name__ == "__main__":
    sys.exit(main())
