"""Where robots and the ground station run when their links are emulated: one network
namespace for the ground (router, ground station), one per robot, and for each robot a
point-to-point link of its own between its namespace and the ground's.

`LinkHosts(robot_ids)` claims the namespaces: the ground's `zfg<slot>` and each robot's
`zf<slot>`, slots claimed atomically as `netns.claim_slot` does. A robot's link gets the
/30 of its namespace's slot (`netns.subnet_of`): the ground side `.1`, the robot side
`.2`. The namespaces start with `lo` alone; the link emulator (`fleet.sim.link_emulator`)
puts a TUN device at each end of each link and forwards between them, so nothing reaches
the ground from a robot until it runs. `link_specs()` says what the emulator needs to know.

A robot that moves between two WLAN cells (`second_links`) gets a second link from the
same namespace to the ground's, with a /30 of its own (its slot held by a namespace of
its own that nothing runs in, so that no other set takes it): in the emulator's spec
that link is `<robot>@2`.

`close()` deletes the namespaces (also those of a half-made set): stop the processes in
them first (a namespace lasts as long as a process in it). An emulator still running
loses its devices with them, and ends.
"""

from __future__ import annotations

import os
import subprocess
from collections.abc import Iterable
from typing import Any

from fleet.sim import netns

TUN_PATH = "/dev/net/tun"
SECOND_LINK = "@2"  # a robot's second link is `<robot>@2` in the emulator's spec


def missing() -> str | None:
    """Why emulated links cannot be made here, or None when they can."""
    why_not = netns.missing()
    if why_not is not None:
        return why_not
    if not os.path.exists(TUN_PATH):
        return f"emulated links need TUN devices ({TUN_PATH} is missing)"
    if not os.access(TUN_PATH, os.R_OK | os.W_OK):
        return f"emulated links need TUN devices ({TUN_PATH} cannot be opened)"
    return None


class LinkHosts:
    """The ground's namespace and each robot's, addressed; a context manager."""

    def __init__(
        self, robot_ids: Iterable[str], ground_namespace: bool = True,
        second_links: Iterable[str] = (),
    ) -> None:  # fmt: skip
        """With `ground_namespace` False the ground's ends of the links are in this
        process's own namespace, where the router and the ground station then run."""
        ids = list(robot_ids)
        if len(set(ids)) != len(ids) or not all(ids):
            raise ValueError(f"robot ids must be distinct and non-empty: {ids!r}")
        seconds = list(second_links)
        if set(seconds) - set(ids):
            raise ValueError(f"second links for robots that are not here: {seconds!r}")
        self._robots: dict[str, netns.Namespace] = {}
        self._second: dict[str, netns.Namespace] = {}  # slot holders
        self.ground: netns.Namespace | None = netns.Namespace("zfg") if ground_namespace else None
        try:
            for robot_id in ids:
                self._robots[robot_id] = netns.Namespace("zf")
            for robot_id in seconds:
                self._second[robot_id] = netns.Namespace("zf")
        except BaseException:
            self.close()
            raise

    @property
    def robot_ids(self) -> list[str]:
        return list(self._robots)

    def robot(self, robot_id: str) -> netns.Namespace:
        """The namespace `robot_id` runs in."""
        return self._robots[robot_id]

    def slot(self, robot_id: str, second: bool = False) -> int:
        """The slot of `robot_id`'s link (its second): the emulator names its devices by it."""
        return (self._second if second else self._robots)[robot_id].slot

    def ground_ip(self, robot_id: str, second: bool = False) -> str:
        """The ground namespace's address on `robot_id`'s link (its second link): what
        that robot dials."""
        return netns.subnet_of(self.slot(robot_id, second))[0]

    def robot_ip(self, robot_id: str, second: bool = False) -> str:
        """`robot_id`'s address on its link (its second), as the ground sees it."""
        return netns.subnet_of(self.slot(robot_id, second))[1]

    @staticmethod
    def second_link_id(robot_id: str) -> str:
        """The emulator's name for `robot_id`'s second link."""
        return f"{robot_id}{SECOND_LINK}"

    @staticmethod
    def robot_of_link(link_id: str) -> str:
        """The robot a link of the emulator's spec belongs to (its first or second)."""
        return link_id.removesuffix(SECOND_LINK)

    def namespace_names(self) -> list[str]:
        """Every namespace of this set, the ground's first."""
        ground = [] if self.ground is None else [self.ground.name]
        robots = [*self._robots.values(), *self._second.values()]
        return [*ground, *(ns.name for ns in robots)]

    def link_specs(
        self, up: str | dict[str, Any] = "perfect", down: str | dict[str, Any] | None = None
    ) -> list[dict[str, Any]]:
        """The emulator spec's `links`: every robot's, `up` (robot → ground) and `down`
        (ground → robot) a profile's name or table (`down` as `up` unless given)."""
        ground_ns = "" if self.ground is None else self.ground.name
        specs = []
        for robot_id, ns in self._robots.items():
            for second in (False, True) if robot_id in self._second else (False,):
                specs.append({
                    "robot_id": self.second_link_id(robot_id) if second else robot_id,
                    "robot_ns": ns.name,
                    "ground_ns": ground_ns,
                    "robot_ip": self.robot_ip(robot_id, second),
                    "ground_ip": self.ground_ip(robot_id, second),
                    "slot": self.slot(robot_id, second),
                    "up": up,
                    "down": up if down is None else down,
                })  # fmt: skip
        return specs

    def congestion_control(self) -> dict[str, str]:
        """The TCP congestion control the connections over the links run now, at the
        ground's end and at the robots' (one name, or each robot's where they differ; "no
        TCP connection" where there is none, as over quic or udp), read from the sockets
        themselves (`ss -ti`): what the emulator's routes gave them, or else each
        namespace's default."""
        ground_ns = None if self.ground is None else self.ground.name
        links = {r: [False, True] if r in self._second else [False] for r in self._robots}
        robot_ips = [self.robot_ip(r, second) for r, seconds in links.items() for second in seconds]
        ground = _sockets_congestion_control(ground_ns, robot_ips)
        robots = {
            r: _sockets_congestion_control(ns.name, [self.ground_ip(r, s) for s in links[r]])
            for r, ns in self._robots.items()
        }  # fmt: skip
        names = sorted(set(robots.values()))
        said = names[0] if len(names) == 1 else ", ".join(f"{r} {c}" for r, c in robots.items())
        return {"ground": ground, "robots": said}

    def close(self) -> None:
        for ns in [*self._robots.values(), *self._second.values()]:
            ns.close()
        if self.ground is not None:
            self.ground.close()

    def __enter__(self) -> LinkHosts:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


NO_TCP = "no TCP connection"


def _sockets_congestion_control(namespace: str | None, peer_ips: list[str]) -> str:
    """The congestion control of the established TCP connections here (None) or in
    `namespace` with any of `peer_ips`: one name, or the names seen joined by "+"."""
    with open("/proc/sys/net/ipv4/tcp_available_congestion_control") as available:
        known = set(available.read().split())
    peers = " or ".join(f"dst {ip}" for ip in peer_ips)
    argv = ["ss", "-tinH", "state", "established", f"( {peers} )"]
    if namespace is not None:
        argv = netns.wrap_in(namespace, argv)
    done = subprocess.run(argv, capture_output=True, text=True, timeout=10.0, check=True)
    seen = sorted({word for word in done.stdout.split() if word in known})
    return "+".join(seen) if seen else NO_TCP
