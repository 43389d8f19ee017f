"""A distributed run spread as a real fleet is: robots on several hosts, two routers.

`--hosts N` puts the robots' agents in N network namespaces, robot k (0-based, ring
order) on host k mod N, so that consecutive robots sit on different hosts (all but the
last and the first, where the ring closes, when the fleet is one more than a multiple
of N). Each host is a
namespace joined to this one by a veth pair (`netns.VethNamespace`): its agents reach
their router over a real interface with the kernel's own TCP, with no link emulation in
the way, so lockstep runs are as valid over it as on the loopback. Several agents share
a host as robots share nothing but a network: each is its own process with its own
Zenoh session.

`--routers 2` starts a second router meshed with the first (router-to-router links,
Zenoh's own routing), as a fleet spread over two cells would have: the ground station,
the recorder and the clock stay on the first (cell a); the robots of every second host
(hosts 1, 3, …; without hosts, every second robot) dial the second (cell b), so that
ring links between hosts of the two cells cross the mesh. A host is in one cell, as a
board is: with an odd number of hosts cell a has one more. Two routers need no host or
two or more. A spread lockstep run gives the firmwares the same commands as a loopback
run of the same seed (docs/scale.md).

Without root the hosts cannot be made: the run says why and puts every robot on this
machine's loopback, never silently; two routers need nothing special.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from fleet.errors import FleetError
from fleet.sim import netns
from fleet.sim.processes import ANY_PORT_TCP

MAX_HOSTS = 64
ROUTERS = (1, 2)
CELLS = ("a", "b")


def checked(hosts: int, routers: int, robots: int) -> None:
    """FleetError unless `hosts` and `routers` make sense for a fleet of `robots`."""
    if routers not in ROUTERS:
        raise FleetError(f"--routers must be 1 or 2, not {routers}")
    if routers == 2 and hosts == 1:
        raise FleetError("--routers 2 puts every second host in the second cell: give no "
                         "--hosts, or two or more")  # fmt: skip
    if not 0 <= hosts <= min(MAX_HOSTS, robots):
        most = min(MAX_HOSTS, robots)
        raise FleetError(f"--hosts must be from 0 to {most} (at most one a robot), not {hosts}")


class SpreadHosts:
    """The run's hosts (namespaces, maybe none) and each robot's cell; a context manager."""

    def __init__(
        self, ring: list[str], hosts: int, routers: int, say: Callable[..., Any] = print
    ) -> None:  # fmt: skip
        checked(hosts, routers, len(ring))
        self.ring = ring
        self.routers = routers
        self.hosts_asked = hosts
        self.why_not = netns.missing() if hosts else None
        if self.why_not is not None:
            say(f"robots not spread over hosts ({self.why_not}): every robot on the "
                "loopback", flush=True)  # fmt: skip
        self._hosts: list[netns.VethNamespace] = []
        count = hosts if self.why_not is None else 0
        try:
            for _ in range(count):
                self._hosts.append(netns.VethNamespace())
        except BaseException:
            self.close()
            raise

    @property
    def hosts(self) -> int:
        """How many hosts the robots really run on (0: this machine's loopback)."""
        return len(self._hosts)

    def _host(self, robot_id: str) -> netns.VethNamespace | None:
        if not self._hosts:
            return None
        return self._hosts[self.ring.index(robot_id) % len(self._hosts)]

    def cell_of(self, robot_id: str) -> str:
        """The cell (router) `robot_id` belongs to: its host's, alternating."""
        if self.routers == 1:
            return CELLS[0]
        k = self.ring.index(robot_id)
        slot = k % len(self._hosts) if self._hosts else k
        return CELLS[slot % 2]

    def _hosts_of(self, cell: str) -> list[netns.VethNamespace]:
        return [h for i, h in enumerate(self._hosts) if self.routers == 1 or CELLS[i % 2] == cell]

    def listen(self, cell: str) -> list[str]:
        """The endpoints `cell`'s router listens on for the hosts of that cell (and, for
        cell b's router, the loopback its robots dial when there are no hosts)."""
        endpoints = [f"tcp/{host.host_ip}:0" for host in self._hosts_of(cell)]
        if cell != CELLS[0] and not self._hosts:
            endpoints.append(ANY_PORT_TCP)
        return endpoints

    def endpoint(self, robot_id: str, by_cell: dict[str, list[str]]) -> str:
        """The endpoint `robot_id` dials: its cell's router's, on its host's link."""
        cell_endpoints = by_cell[self.cell_of(robot_id)]
        host = self._host(robot_id)
        prefix = "tcp/127.0.0.1:" if host is None else f"tcp/{host.host_ip}:"
        found = [e for e in cell_endpoints if e.startswith(prefix)]
        if not found:
            raise FleetError(
                f"the router of cell {self.cell_of(robot_id)} does not listen where "
                f"{robot_id} dials ({prefix}…): {cell_endpoints}"
            )
        return found[0]

    def placement(self, robot_id: str) -> tuple[str, str | None]:
        """Where `robot_id` runs: its cell and its host's name (None: this machine)."""
        host = self._host(robot_id)
        return self.cell_of(robot_id), None if host is None else host.name

    def wrap(self, robot_id: str, argv: list[str]) -> list[str]:
        """`argv` run on `robot_id`'s host (here, without hosts)."""
        host = self._host(robot_id)
        return argv if host is None else host.wrap(argv)

    def summary(self) -> dict[str, Any]:
        """What the run was spread over, for its summary."""
        return {
            "hosts_asked": self.hosts_asked,
            "hosts": self.hosts,
            "namespaces": [host.name for host in self._hosts],
            "why_not": self.why_not,
            "routers": self.routers,
            "cells": {robot_id: self.cell_of(robot_id) for robot_id in self.ring},
        }

    def close(self) -> None:
        """Delete the hosts (after the processes in them have stopped)."""
        for host in self._hosts:
            host.close()
        self._hosts = []

    def __enter__(self) -> SpreadHosts:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
