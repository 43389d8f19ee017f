"""A WLAN link's behaviour, packet by packet: delay, jitter, burst loss, duplication, a
rate cap, stalls and cuts. Pure and seeded; the link emulator (`fleet.sim.link_emulator`)
applies it to real packets, one `LinkDirection` per robot and direction.

Each packet admitted at `now_s` gets the times its copies are to be released: none (lost),
one, or two (duplicated). Release times never go backwards within a direction (a queue,
not a scatter: no reordering unless the profile asks for it). The losses follow a
Gilbert–Elliott chain: in the good state no packet is lost, in the bad state each is
lost with `bad_loss`; the chain stays bad for `burst_packets` packets on average, and
is bad for the fraction of packets that gives the long-run `loss_rate`. With
`burst_hold_s` a bad state also ends with time, as a fade does: it outlasts a gap of t
between two packets with chance exp(−t / burst_hold_s). Without it a burst counted in
packets would hold a quiet link for seconds: a session's reconnect sends one SYN a
second, and five of them in a row would be lost to one burst of five. So `loss_rate` and
`burst_packets` are what a busy link meets (a robot's, some hundred packets a second); a
link that sends a packet a second loses fewer, in shorter bursts. A rate cap
serialises the packets at `rate_bit_s` behind a queue that holds at most `queue_s` of
the link's time: a packet that finds it full is dropped (tail drop, as an access point's
transmit queue does), so a link driven past its capacity loses packets, and TCP backs
off, instead of delaying everything by ever more. Every `stall_every_s` the link stalls for
`stall_s`: a packet sent meanwhile is held until the stall ends, as a radio holds its
queue while it retries. A cut link loses everything.

The three built-in profiles are ours, chosen to span a good lab network to a bad one,
not measured on any particular WLAN.
"""

from __future__ import annotations

import math
import random
import tomllib
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

from fleet.errors import FleetError

# A link's times and bursts past any WLAN's (a link that holds packets for an hour is
# cut: a scenario's link_events say so)
LINK_TIME_MAX_S = 3600.0
LINK_BURST_MAX_PACKETS = 1e6
_TIME_FIELDS = ("delay_s", "jitter_s", "burst_hold_s", "queue_s", "stall_every_s", "stall_s")


@dataclass(frozen=True)
class LinkProfile:
    name: str
    delay_s: float = 0.0  # mean one-way delay
    jitter_s: float = 0.0  # spread of the delay about its mean (std, clipped at ±3σ)
    loss_rate: float = 0.0  # long-run fraction of packets lost (on a busy link: below)
    burst_packets: float = 1.0  # mean length of a loss burst (1: losses independent)
    bad_loss: float = 1.0  # chance that a packet is lost in the bad state
    burst_hold_s: float | None = None  # a bad state's time scale (None: packets alone)
    duplicate_rate: float = 0.0  # fraction of packets delivered twice
    rate_bit_s: float | None = None  # the link's capacity (None: no cap)
    queue_s: float | None = None  # the most the rate cap queues, in link time (None: no end)
    stall_every_s: float | None = None  # a stall begins this often (None: never)
    stall_s: float = 0.0  # and lasts this long
    reorder: bool = False  # let a packet's jitter carry it past the one before

    def __post_init__(self) -> None:
        problems = []
        if not (math.isfinite(self.delay_s) and self.delay_s >= 0):
            problems.append(f"delay_s={self.delay_s!r}: must be ≥ 0 s")
        if not (math.isfinite(self.jitter_s) and self.jitter_s >= 0):
            problems.append(f"jitter_s={self.jitter_s!r}: must be ≥ 0 s")
        if not 0 <= self.loss_rate < 1:
            problems.append(f"loss_rate={self.loss_rate!r}: must be in [0, 1)")
        if not 0 < self.bad_loss <= 1:
            problems.append(f"bad_loss={self.bad_loss!r}: must be in (0, 1]")
        elif self.loss_rate > self.bad_loss:
            problems.append(f"loss_rate={self.loss_rate!r}: above bad_loss={self.bad_loss!r}")
        if not (math.isfinite(self.burst_packets) and self.burst_packets >= 1):
            problems.append(f"burst_packets={self.burst_packets!r}: must be ≥ 1")
        if not 0 <= self.duplicate_rate < 1:
            problems.append(f"duplicate_rate={self.duplicate_rate!r}: must be in [0, 1)")
        if self.rate_bit_s is not None and not (
            math.isfinite(self.rate_bit_s) and self.rate_bit_s > 0
        ):
            problems.append(f"rate_bit_s={self.rate_bit_s!r}: must be > 0 (or absent)")
        if self.burst_hold_s is not None and not (
            math.isfinite(self.burst_hold_s) and self.burst_hold_s > 0
        ):
            problems.append(f"burst_hold_s={self.burst_hold_s!r}: must be > 0 s (or absent)")
        if self.queue_s is not None and not (
            math.isfinite(self.queue_s) and self.queue_s > 0 and self.rate_bit_s is not None
        ):
            problems.append(f"queue_s={self.queue_s!r}: must be > 0 s, with a rate_bit_s")
        if self.stall_every_s is not None and not (
            math.isfinite(self.stall_every_s) and self.stall_every_s > self.stall_s >= 0
        ):
            every, stall = self.stall_every_s, self.stall_s
            problems.append(f"stall_every_s={every!r}: must be longer than stall_s={stall!r}")
        if not (math.isfinite(self.stall_s) and self.stall_s >= 0):
            problems.append(f"stall_s={self.stall_s!r}: must be ≥ 0 s")
        for name in _TIME_FIELDS:  # finite is not enough: the emulator's clock waits on them
            value = getattr(self, name)
            if value is not None and value > LINK_TIME_MAX_S:
                problems.append(f"{name}={value!r}: must be at most {LINK_TIME_MAX_S:g} s")
        if self.burst_packets > LINK_BURST_MAX_PACKETS:
            problems.append(
                f"burst_packets={self.burst_packets!r}: must be at most {LINK_BURST_MAX_PACKETS:g}"
            )
        if problems:
            raise FleetError(f"link profile {self.name!r}: {'; '.join(problems)}")

    @property
    def bad_fraction(self) -> float:
        """The share of packets that meet the chain in its bad state."""
        return self.loss_rate / self.bad_loss

    @property
    def bad_to_good(self) -> float:
        """The chance per packet that a bad state ends: one over the mean burst."""
        return 1.0 / self.burst_packets

    @property
    def good_to_bad(self) -> float:
        """The chance per packet that a good state ends, for the long-run bad fraction."""
        bad = self.bad_fraction
        return 0.0 if bad == 0 else bad * self.bad_to_good / (1.0 - bad)


# an access point's transmit queue, as link time: a quarter second; and a loss burst's
# time scale, half a second: on a busy link (a robot's, some hundred packets a second)
# bursts are as long in packets as the profile says (ours, as the profiles are)
QUEUE_S = 0.25
BURST_HOLD_S = 0.5

PROFILES: dict[str, LinkProfile] = {
    p.name: p
    for p in (
        LinkProfile("perfect"),
        LinkProfile(
            "wlan-good",
            delay_s=0.002,
            jitter_s=0.001,
            loss_rate=0.001,
            rate_bit_s=20e6,
            queue_s=QUEUE_S,
        ),
        LinkProfile(
            "wlan-busy",
            delay_s=0.008,
            jitter_s=0.006,
            loss_rate=0.02,
            burst_packets=3,
            burst_hold_s=BURST_HOLD_S,
            rate_bit_s=5e6,
            queue_s=QUEUE_S,
            stall_every_s=10.0,
            stall_s=0.15,
        ),
        LinkProfile(
            "wlan-poor",
            delay_s=0.025,
            jitter_s=0.020,
            loss_rate=0.08,
            burst_packets=5,
            burst_hold_s=BURST_HOLD_S,
            rate_bit_s=1e6,
            queue_s=QUEUE_S,
            stall_every_s=20.0,
            stall_s=1.0,
        ),
    )
}
_FIELDS = {f.name for f in fields(LinkProfile)} - {"name"}
# None: absent (a spec's JSON; a TOML file has no null, so it leaves them out)
_OPTIONAL_FIELDS = {"burst_hold_s", "rate_bit_s", "queue_s", "stall_every_s"}


def _of_its_type(key: str, value: object) -> bool:
    if key == "reorder":
        return isinstance(value, bool)
    if value is None:
        return key in _OPTIONAL_FIELDS
    return isinstance(value, int | float) and not isinstance(value, bool)


def profile_from_mapping(name: str, values: dict[str, Any]) -> LinkProfile:
    """A profile from a table (a TOML file's, a scenario's): unknown keys are an error."""
    values = dict(values)
    based_on = str(values.pop("based_on", "perfect"))  # a built-in profile, changed
    if based_on not in PROFILES:
        raise FleetError(f"link profile {name!r}: based_on {based_on!r} is not one of "
                         f"{', '.join(PROFILES)}")  # fmt: skip
    unknown = sorted(set(values) - _FIELDS)
    if unknown:
        known = ", ".join(["based_on", *sorted(_FIELDS)])
        raise FleetError(f"link profile {name!r}: unknown {', '.join(unknown)} (known: {known})")
    wrong = [
        f"{key}: must be {'true or false' if key == 'reorder' else 'a number'}, got {value!r}"
        for key, value in values.items()
        if not _of_its_type(key, value)
    ]
    if wrong:
        raise FleetError(f"link profile {name!r}: {'; '.join(wrong)}")
    return replace(PROFILES[based_on], name=name, **values)


def load_profile(name_or_path: str) -> LinkProfile:
    """A built-in profile by name, or one from a TOML file of the profile's fields."""
    if name_or_path in PROFILES:
        return PROFILES[name_or_path]
    path = Path(name_or_path)
    if not path.suffix == ".toml":
        raise FleetError(
            f"link profile {name_or_path!r}: not one of {', '.join(PROFILES)} nor a .toml file"
        )
    try:
        values = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as err:
        raise FleetError(f"link profile {path}: {err.strerror or err}") from None
    except UnicodeDecodeError:
        raise FleetError(f"link profile {path}: not UTF-8 text") from None
    except tomllib.TOMLDecodeError as err:
        raise FleetError(f"link profile {path}: not TOML: {err}") from None
    return profile_from_mapping(path.stem, values)


class LinkDirection:
    """One direction of one link: call `admit` for every packet, in time order."""

    def __init__(self, profile: LinkProfile, rng: random.Random, start_s: float = 0.0) -> None:
        self.profile = profile
        self.rng = rng
        self.start_s = start_s
        self.cut = False
        self.bad = False
        self._last_release_s = -math.inf
        self._last_admit_s: float | None = None
        self._free_at_s = -math.inf  # when the rate cap has sent what it holds
        self.admitted = self.lost = self.duplicated = self.held_by_stall = 0
        self.queue_dropped = 0  # of `lost`: those that found the queue full

    def set_profile(self, profile: LinkProfile) -> None:
        self.profile = profile

    def stall_end_s(self, now_s: float) -> float | None:
        """The end of the stall `now_s` falls in, or None."""
        p = self.profile
        if p.stall_every_s is None or p.stall_s <= 0:
            return None
        into_s = (now_s - self.start_s) % p.stall_every_s
        # the first stall comes a period after the start, not at once
        if now_s - self.start_s < p.stall_every_s or into_s >= p.stall_s:
            return None
        return now_s - into_s + p.stall_s

    def _lost(self, now_s: float) -> bool:
        p, rng = self.profile, self.rng
        last_s, self._last_admit_s = self._last_admit_s, now_s
        if p.loss_rate == 0:
            self.bad = False
            return False
        if self.bad and p.burst_hold_s is not None and last_s is not None:
            gap_s = max(0.0, now_s - last_s)
            self.bad = rng.random() < math.exp(-gap_s / p.burst_hold_s)
        if self.bad:
            self.bad = rng.random() >= p.bad_to_good
        else:
            self.bad = rng.random() < p.good_to_bad
        return self.bad and rng.random() < p.bad_loss

    def _delay_s(self) -> float:
        p = self.profile
        if p.jitter_s == 0:
            return p.delay_s
        spread = max(-3.0, min(3.0, self.rng.gauss(0.0, 1.0))) * p.jitter_s
        return max(0.0, p.delay_s + spread)

    def admit(self, now_s: float, size_bytes: int) -> list[float]:
        """When this packet's copies leave the link: [] lost, [t] once, [t, t'] twice."""
        self.admitted += 1
        if self.cut or self._lost(now_s):
            self.lost += 1
            return []
        p = self.profile
        send_s = now_s
        stall_end = self.stall_end_s(now_s)
        if stall_end is not None:
            self.held_by_stall += 1
            send_s = stall_end
        if p.rate_bit_s is not None:  # serialised behind what the link still holds
            if p.queue_s is not None and self._free_at_s - send_s > p.queue_s:
                self.lost += 1
                self.queue_dropped += 1
                return []
            send_s = max(send_s, self._free_at_s) + size_bytes * 8 / p.rate_bit_s
            self._free_at_s = send_s
        release_s = send_s + self._delay_s()
        if not p.reorder:
            release_s = max(release_s, self._last_release_s)
        self._last_release_s = max(self._last_release_s, release_s)
        copies = [release_s]
        if p.duplicate_rate and self.rng.random() < p.duplicate_rate:
            self.duplicated += 1
            copies.append(release_s)
        return copies


def stalls_between(
    profile: LinkProfile, start_s: float, from_s: float, until_s: float
) -> list[tuple[float, float]]:
    """The stalls of a link with `profile` whose clock started at `start_s`
    (`LinkDirection.stall_end_s`'s schedule): each (begin, end) that overlaps
    [from_s, until_s), clipped to it."""
    every_s, stall_s = profile.stall_every_s, profile.stall_s
    if every_s is None or stall_s <= 0 or not until_s > from_s:
        return []
    k = max(1, math.floor((from_s - start_s - stall_s) / every_s))
    found = []
    while (begin_s := start_s + k * every_s) < until_s:
        end_s = begin_s + stall_s
        if end_s > from_s:
            found.append((max(begin_s, from_s), min(end_s, until_s)))
        k += 1
    return found
