"""A distributed run's emulated WLAN: each robot's agent in a network namespace of its
own, reaching the router over its own link through the link emulator.

The ground's ends of the links stay in this process's namespace, where the router, the
ground station, the recorder and this process itself run: the router listens on the
loopback as before and on each robot's link, and each robot dials its own link's
address, over the run's transport (`TRANSPORTS`): `tcp`; `quic` (TLS inside: the router
gets a certificate for every link's address, the robots the CA); or `udp`, Zenoh's
reliable UDP link with a best-effort lane beside its reliable streams (`?rel=1;
mixed_rel=1`: QUIC without TLS), so the per-tick streams, sent best effort, go as
datagrams that are never sent again. (A client session opens only its first endpoint
that answers, so a best-effort `udp/` link beside a `tcp/` one is not open to a robot:
only a peer opens both, and a peer's links bypass the router's access control.)

Both ends of every link run the TCP congestion control asked for (`--link-tcp`, by
default cubic, a stock Linux's), and the floor of TCP's retransmission timeout and the
immediate acknowledgements the docs have a WLAN's routes set (`--link-rto-min-ms`, 20;
`quickack`, unless `--link-delayed-acks`), all set on the links' routes whatever the
machine's own defaults: this VM's congestion control is BBR, which rides
loss far better than a robot's or a laptop's kernel would.

The routers thin the per-tick streams on the links (each robot's state and the target at
most `--link-stream-hz`, 25 by default, as `ground-station router --wlan-interface` does
on a real WLAN; fleet.wlan_thinning); the loopback's clients get every one.

The profile of a robot's link is its scenario `link_profile`, else
`--link-profile`, else `perfect`; the scenario's `[[link_events]]` are sent to the
emulator at their times of the run (real time only: link profiles act on wall time,
which lockstep would hide).
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fleet import defaults
from fleet.errors import FleetError
from fleet.router_link import ROUTER_BACK
from fleet.scenario import LinkEventConfig, Scenario
from fleet.sim import link_hosts
from fleet.sim.link_emulator import (
    LinkEmulator,
    checked_congestion_control,
    checked_rto_min_ms,
    ground_device,
    write_spec,
)
from fleet.sim.link_model import load_profile, stalls_between
from fleet.zenoh_config import client_config_dict

TRANSPORTS = defaults.LINK_TRANSPORTS
# a udp endpoint's metadata: reliable streams and a best-effort lane in one link
UDP_MIXED = "?rel=1;mixed_rel=1"


def _checked_transport(transport: str) -> str:
    if transport not in TRANSPORTS:
        raise FleetError(f"unknown link transport {transport!r}: {', '.join(TRANSPORTS)}")
    return transport


@dataclass(frozen=True)
class LinkSettings:
    """What the links' TCP runs with at both ends, and how often the routers pass each
    robot's state and the target on them; checked when made."""

    tcp_congestion_control: str = defaults.LINK_TCP_CONGESTION_CONTROL
    tcp_rto_min_ms: int | None = defaults.WLAN_TCP_RTO_MIN_MS  # None: the kernel's (200 ms)
    stream_hz: float | None = defaults.WLAN_STREAM_HZ  # None: every one
    tcp_quickack: bool = defaults.WLAN_TCP_QUICKACK  # False: the kernel's delayed ACKs

    def __post_init__(self) -> None:
        checked_congestion_control(self.tcp_congestion_control)
        if self.tcp_rto_min_ms is not None:
            checked_rto_min_ms(self.tcp_rto_min_ms)
        hz = self.stream_hz
        if hz is not None and not (math.isfinite(hz) and hz > 0):
            raise FleetError(
                f"--link-stream-hz must be a positive rate, or 0 for every one: {hz!r}"
            )

    @classmethod
    def from_args(cls, args: Any) -> LinkSettings:
        """From `--link-tcp`, `--link-rto-min-ms`, `--link-stream-hz` (0: the kernel's
        floor, every message) and `--link-delayed-acks`."""
        return cls(
            args.link_tcp, args.link_rto_min_ms or None, args.link_stream_hz or None,
            not args.link_delayed_acks,
        )  # fmt: skip


def wanted(scenario: Scenario, link_profile: str | None) -> bool:
    return link_profile is not None or scenario.emulates_links


def loopback_endpoint(endpoints: list[str]) -> str:
    """Of a router's endpoints, the loopback's: the ground's processes dial it (the links'
    are the robots')."""
    return next((e for e in endpoints if "/127.0.0.1:" in e), endpoints[0])


class EmulatedLinks:
    def __init__(
        self, scenario: Scenario, ring: list[str], link_profile: str | None, out_dir: Path,
        seed: int, transport: str = "tcp", settings: LinkSettings | None = None,
    ) -> None:  # fmt: skip
        self.profiles = {
            robot_id: robot.link_profile or link_profile or "perfect"
            for robot_id, robot in zip(ring, scenario.robots, strict=True)
        }
        self.events: list[LinkEventConfig] = sorted(scenario.link_events, key=lambda e: e.at_s)
        self.ring = ring
        self.out_dir = out_dir
        self.seed = seed
        self.transport = _checked_transport(transport)
        # two WLAN cells: each robot's first link goes to the cell it starts in, a mover's
        # second to the other (cut until it moves there)
        self.first_cell = {r: robot.cell for r, robot in zip(ring, scenario.robots, strict=True)}
        self.movers = sorted(scenario.handovers())
        self.cells = ("a", "b") if scenario.cells else ("a",)
        self.hosts: link_hosts.LinkHosts | None = None
        self.emulator: LinkEmulator | None = None
        self._timers: list[threading.Timer] = []
        self.applied: list[dict[str, Any]] = []
        self.at_run_end: dict[str, Any] | None = None  # `snapshot()`
        self.clock_unix_s: float | None = None  # when the emulator's clock started
        self.t0_s: float | None = None  # the run's t0 (`schedule`)
        self.run_end_s: float | None = None  # the end of its formation part (`snapshot`)
        self.settings = settings or LinkSettings()  # the links' TCP, the routers' thinning
        self.congestion_control: dict[str, str] = {}  # each side's TCP seen (`snapshot`)

    def start(self) -> None:
        """The namespaces, the links and the emulator, ready for the router to listen."""
        self.hosts = hosts = link_hosts.LinkHosts(
            self.ring, ground_namespace=False, second_links=self.movers
        )
        links = []
        for spec in hosts.link_specs():
            profile = self.profiles[hosts.robot_of_link(spec["robot_id"])]
            links.append(spec | {"up": profile, "down": profile})
        # a mover is out of its other cell's range until it moves there
        closed = [{"at_s": 0.0, "robot_id": hosts.second_link_id(r), "cut": True}
                  for r in self.movers]  # fmt: skip
        path = write_spec(self.out_dir / "links.json", links, self.seed, closed,
                          tcp_congestion_control=self.settings.tcp_congestion_control,
                          tcp_rto_min_ms=self.settings.tcp_rto_min_ms,
                          tcp_quickack=self.settings.tcp_quickack)  # fmt: skip
        self.emulator = LinkEmulator(path, self.out_dir / "logs" / "link-emulator.log")
        self.clock_unix_s = self.emulator.wait_ready()

    def _links_to(self, cell: str) -> list[tuple[str, bool]]:
        """The links (robot, second?) whose ground end is in `cell`."""
        first = [(r, False) for r in self.ring if self.first_cell[r] == cell]
        return first + [(r, True) for r in self.movers if self.first_cell[r] != cell]

    def ground_addresses(self, cell: str | None = None) -> list[str]:
        """The ground's address on each link (of `cell`'s): a quic router's certificate
        names them."""
        assert self.hosts is not None, "start the links first"
        cells = self.cells if cell is None else (cell,)
        return [self.hosts.ground_ip(r, second) for c in cells for r, second in self._links_to(c)]

    def listen(self, cell: str = "a") -> list[str]:
        """`cell`'s router's extra endpoints: one on each robot's link to that cell, over
        the transport, on a port it picks."""
        return [f"{self.transport}/{ip}:0{self._metadata}" for ip in self.ground_addresses(cell)]

    def router_args(self, cell: str, fleet_id: str) -> list[str]:
        """`cell`'s router's options for the links: its endpoints on them, and (with a
        stream rate) their devices as its WLAN interfaces, the per-tick streams thinned
        on them as a router facing a WLAN thins them (fleet.wlan_thinning)."""
        assert self.hosts is not None, "start the links first"
        argv = [a for endpoint in self.listen(cell) for a in ("--listen", endpoint)]
        hz = self.settings.stream_hz
        if hz is None:
            return argv
        slots = [self.hosts.slot(r, second) for r, second in self._links_to(cell)]
        argv += [a for slot in slots for a in ("--wlan-interface", ground_device(slot))]
        return [*argv, "--wlan-hz", f"{hz:g}", "--fleet-id", fleet_id,
                "--robots", ",".join(self.ring)]  # fmt: skip

    @property
    def _metadata(self) -> str:
        """What the transport's endpoints carry after the address."""
        return UDP_MIXED if self.transport == "udp" else ""

    def endpoints(self, robot_id: str, by_cell: dict[str, list[str]]) -> list[str]:
        """Of the routers' endpoints (each cell's router's), those on `robot_id`'s links
        (with the metadata the transport's links need): its first cell's first, where
        its session looks first (a client opens the first that answers)."""
        assert self.hosts is not None, "start the links first"
        first = self.first_cell[robot_id]
        links = [(first, False)]
        if robot_id in self.movers:
            links.append(("b" if first == "a" else "a", True))
        mine = []
        for cell, second in links:
            ip, endpoints = self.hosts.ground_ip(robot_id, second), by_cell.get(cell, [])
            found = [e for e in endpoints if e.startswith(f"{self.transport}/{ip}:")]
            if not found:
                raise FleetError(
                    f"the router does not listen on {self.transport} on {robot_id}'s link "
                    f"({ip}): {endpoints}"
                )
            mine.append(found[0].split("?", 1)[0] + self._metadata)
        return mine

    def client_config(self, endpoints: list[str], ca: Path | None) -> dict[str, Any] | None:
        """A robot's own Zenoh configuration for the transport (None: the wlan profile's):
        a quic link's client needs the CA."""
        if self.transport != "quic":
            return None
        return client_config_dict("wlan", endpoints, link_ca=ca)

    def wrap(self, robot_id: str, argv: list[str]) -> list[str]:
        """`argv` run in `robot_id`'s namespace."""
        assert self.hosts is not None, "start the links first"
        return self.hosts.robot(robot_id).wrap(argv)

    def schedule(self, t0_s: float) -> None:
        """Send each link event to the emulator at UNIX time t0_s + at_s."""
        self.t0_s = t0_s
        for event in self.events:
            delay_s = max(0.0, t0_s + event.at_s - time.time())
            timer = threading.Timer(delay_s, self._apply, args=(event,))
            timer.daemon = True
            timer.start()
            self._timers.append(timer)

    def _changes(self, event: LinkEventConfig) -> list[dict[str, Any]]:
        """The emulator's commands for a link event: a handover cuts the robot's link
        to the cell it leaves and heals its link to the one it enters."""
        if event.handover is None:
            return [event.change]
        assert self.hosts is not None, "start the links first"
        second = self.hosts.second_link_id(event.robot_id)
        into_first = event.handover == self.first_cell[event.robot_id]
        leaving, entering = (second, event.robot_id) if into_first else (event.robot_id, second)
        return [{"robot_id": leaving, "cut": True}, {"robot_id": entering, "heal": True}]

    def _apply(self, event: LinkEventConfig) -> None:
        emulator = self.emulator
        if emulator is None or not emulator.alive():
            return
        said = event.model_dump(exclude_none=True)
        try:
            for change in self._changes(event):
                emulator.send(change)
            self.applied.append(said)
        except FleetError as err:  # said in the summary, the run goes on
            self.applied.append({**said, "error": str(err)})

    def snapshot(self) -> None:
        """Keep the emulator's counts as they are now (the end of a run's formation
        part) and how many times each robot's agent has said its router was back."""
        self.run_end_s = time.time()
        emulator = self.emulator
        counts = emulator.counts() if emulator is not None and emulator.alive() else None
        back = {}
        for robot_id in self.ring:
            log = self.out_dir / "logs" / f"{robot_id}.log"
            text = log.read_text(errors="replace") if log.is_file() else ""
            back[robot_id] = text.count(ROUTER_BACK)
        self.at_run_end = {"counts": counts, "router_back": back}
        if self.hosts is not None:
            self.congestion_control = self.hosts.congestion_control()

    def stop(self) -> dict[str, Any]:
        """Stop the emulator (after the processes that use the links); what it counted."""
        for timer in self._timers:
            timer.cancel()
        counts = self.emulator.stop() if self.emulator is not None else None
        self.emulator = None
        return {"profiles": self.profiles, "transport": self.transport, "events": self.applied,
                "stream_hz": self.settings.stream_hz,
                "tcp_rto_min_ms": self.settings.tcp_rto_min_ms,
                "tcp_quickack": self.settings.tcp_quickack,
                "counts": counts, "at_run_end": self.at_run_end,
                "stalls_s": self.stalls_s(),
                "tcp_congestion_control": self.congestion_control}  # fmt: skip

    def stalls_s(self) -> dict[str, list[list[float]]]:
        """Each robot's link stalls in the run's formation part, as [begin, end] s after
        t0, by the profiles its link had then (its own, then its link events')."""
        clock_s, t0_s, end_s = self.clock_unix_s, self.t0_s, self.run_end_s
        if clock_s is None or t0_s is None or end_s is None:
            return {}
        start_s = clock_s - t0_s  # the emulator's clock, in the run's time
        out = {}
        for robot_id in self.ring:
            changes = [(0.0, self.profiles[robot_id])] + [
                (e.at_s, e.profile) for e in self.events
                if e.robot_id == robot_id and e.profile is not None
            ]  # fmt: skip
            bounds = [at_s for at_s, _ in changes[1:]] + [end_s - t0_s]
            stalls = []
            for (from_s, profile), until_s in zip(changes, bounds, strict=True):
                found = stalls_between(load_profile(profile), start_s, from_s, until_s)
                stalls += [[round(b, 3), round(e, 3)] for b, e in found]
            out[robot_id] = stalls
        return out

    def close(self) -> None:
        if self.emulator is not None:
            self.emulator.stop()
            self.emulator = None
        if self.hosts is not None:
            self.hosts.close()
            self.hosts = None


def emulated_links(
    scenario: Scenario, ring: list[str], link_profile: str | None, out_dir: Path, seed: int,
    lockstep: bool, say: Any = print, transport: str = "tcp",
    settings: LinkSettings | None = None,
) -> tuple[EmulatedLinks | None, str | None]:  # fmt: skip
    """The run's emulated links, or (None, why not) when the machine cannot make them:
    said, never silent; FleetError when the run asks for them where they mean nothing."""
    _checked_transport(transport)
    if not wanted(scenario, link_profile):
        if transport != "tcp":
            raise FleetError(
                f"--link-transport {transport} is for emulated links: give --link-profile"
            )
        return None, None
    if link_profile is not None:
        load_profile(link_profile)  # a bad name or file is said before anything starts
    if lockstep:
        raise FleetError(
            "link profiles act on wall time: a lockstep run would hide them (give --speedup 1)"
        )
    why_not = link_hosts.missing()
    if why_not is not None:
        say(f"links not emulated ({why_not}): every robot on the loopback", flush=True)
        return None, why_not
    return EmulatedLinks(scenario, ring, link_profile, out_dir, seed, transport, settings), None
