"""The emulated WLAN link's per-packet model: the loss chain gives the long-run rate and
the burst length a profile asks for, the delay its mean and spread without reordering,
the rate cap serialises, stalls hold, cuts lose everything, and bad profiles are refused
by name."""

from __future__ import annotations

import math
import random
import statistics

import pytest

from fleet.errors import FleetError
from fleet.sim.link_model import (
    PROFILES,
    LinkDirection,
    LinkProfile,
    load_profile,
    profile_from_mapping,
    stalls_between,
)


def _send(direction: LinkDirection, count: int, spacing_s: float, size: int = 200):
    """(admitted at, copies' release times) of `count` packets `spacing_s` apart."""
    return [(i * spacing_s, direction.admit(i * spacing_s, size)) for i in range(count)]


def _bursts(results) -> list[int]:
    bursts, run = [], 0
    for _, copies in results:
        if not copies:
            run += 1
        elif run:
            bursts.append(run)
            run = 0
    return bursts


@pytest.mark.parametrize("name", ["wlan-good", "wlan-busy", "wlan-poor"])
def test_each_profile_loses_at_its_rate_in_bursts_of_its_length(name):
    profile = PROFILES[name]
    # 200 packets a second, as a robot's busy link carries: bursts as long as asked
    results = _send(LinkDirection(profile, random.Random(3)), 100_000, 0.005)
    lost = sum(1 for _, copies in results if not copies) / len(results)
    # four standard deviations of a count of this many expected losses
    tolerance = max(0.1, 4 / math.sqrt(profile.loss_rate * len(results)))
    assert lost == pytest.approx(profile.loss_rate, rel=tolerance)
    bursts = statistics.fmean(_bursts(results))
    assert bursts == pytest.approx(profile.burst_packets, rel=tolerance)


def test_a_loss_burst_ends_with_time_on_a_quiet_link():
    # bursts of 50 packets on average: packets a second apart, as a reconnect's SYNs go,
    # would meet one burst for 50 s if it were counted in packets alone
    fading = LinkProfile("fade", loss_rate=0.2, burst_packets=50, burst_hold_s=0.5)
    counted = LinkProfile("count", loss_rate=0.2, burst_packets=50)
    quiet = [max(_bursts(_send(LinkDirection(p, random.Random(5)), 2000, 1.0)))
             for p in (fading, counted)]  # fmt: skip
    assert quiet[0] <= 5 < 50 <= quiet[1]
    # and on a busy link it holds its length in packets
    busy = statistics.fmean(_bursts(_send(LinkDirection(fading, random.Random(5)), 50_000, 0.002)))
    assert busy == pytest.approx(50, rel=0.25)
    with pytest.raises(FleetError, match="burst_hold_s"):
        LinkProfile("bad", burst_hold_s=0.0)


def test_the_delay_has_its_mean_and_spread_and_never_reorders_unless_asked():
    profile = LinkProfile("d", delay_s=0.020, jitter_s=0.005)
    results = _send(LinkDirection(profile, random.Random(1)), 20_000, 0.05)  # far apart
    delays = [copies[0] - t for t, copies in results]
    assert statistics.fmean(delays) == pytest.approx(0.020, abs=0.0005)
    assert statistics.stdev(delays) == pytest.approx(0.005, rel=0.1)
    assert min(delays) >= 0.020 - 3 * 0.005 - 1e-12 and max(delays) <= 0.020 + 3 * 0.005 + 1e-12
    close = _send(LinkDirection(profile, random.Random(1)), 5000, 0.001)  # closer than jitter
    releases = [copies[0] for _, copies in close]
    assert releases == sorted(releases)
    shuffled = _send(
        LinkDirection(LinkProfile("r", 0.020, 0.005, reorder=True), random.Random(1)), 5000, 0.001
    )
    releases = [copies[0] for _, copies in shuffled]
    assert releases != sorted(releases)


def test_a_rate_cap_serialises_packets_at_its_bit_rate():
    direction = LinkDirection(LinkProfile("cap", rate_bit_s=1e6), random.Random(0))
    results = [direction.admit(0.0, 1250) for _ in range(10)]  # 10 kbit each: 10 ms each
    assert [r[0] for r in results] == pytest.approx([0.01 * (k + 1) for k in range(10)])


def test_a_full_queue_drops_at_its_tail_and_takes_packets_again_as_it_empties():
    # 1 Mbit/s, 1250 B a packet (10 ms of link time), a queue of 50 ms
    direction = LinkDirection(LinkProfile("q", rate_bit_s=1e6, queue_s=0.05), random.Random(0))
    burst = [direction.admit(0.0, 1250) for _ in range(10)]
    assert [len(r) for r in burst] == [1] * 6 + [0] * 4  # 5 waiting ahead: the 7th is dropped
    assert direction.queue_dropped == direction.lost == 4
    assert burst[5][0] == pytest.approx(0.06)  # never delayed by more than the queue
    assert direction.admit(0.02, 1250) == [pytest.approx(0.07)]  # two sent: room again
    # a stall fills the queue and drops the rest, as a radio retrying does
    stalled = LinkProfile("qs", rate_bit_s=1e6, queue_s=0.05, stall_every_s=10.0, stall_s=1.0)
    direction = LinkDirection(stalled, random.Random(0))
    held = [direction.admit(10.0 + k * 0.01, 1250) for k in range(50)]
    assert sum(map(len, held)) == 6 and max(r[0] for r in held if r) == pytest.approx(11.06)
    with pytest.raises(FleetError, match="queue_s"):
        LinkProfile("bad", queue_s=0.1)  # no rate to queue at


def test_a_stall_holds_every_packet_until_it_ends_and_the_first_comes_a_period_late():
    profile = LinkProfile("stall", delay_s=0.001, stall_every_s=10.0, stall_s=0.15)
    direction = LinkDirection(profile, random.Random(0), start_s=100.0)
    assert direction.admit(100.05, 100) == [pytest.approx(100.051)]  # no stall at the start
    assert direction.admit(110.05, 100) == [pytest.approx(110.151)]  # held to the end
    assert direction.admit(110.20, 100) == [pytest.approx(110.201)]
    assert direction.held_by_stall == 1


def test_a_cut_loses_everything_and_duplicates_come_as_two_copies():
    direction = LinkDirection(LinkProfile("dup", duplicate_rate=0.5), random.Random(2))
    copies = [len(direction.admit(t * 0.01, 100)) for t in range(1000)]
    assert set(copies) == {1, 2} and 400 < copies.count(2) < 600
    direction.cut = True
    assert direction.admit(20.0, 100) == [] and direction.lost == 1


def test_profiles_come_by_name_or_from_a_file_and_bad_ones_are_refused_by_field(tmp_path):
    assert load_profile("wlan-busy") is PROFILES["wlan-busy"]
    path = tmp_path / "lab.toml"
    path.write_text('based_on = "wlan-busy"\nloss_rate = 0.05\n')
    lab = load_profile(str(path))
    assert lab.name == "lab" and lab.loss_rate == 0.05 and lab.stall_s == 0.15
    with pytest.raises(FleetError, match="not one of perfect, wlan-good"):
        load_profile("wlan-bad")
    with pytest.raises(FleetError, match="unknown loss"):
        profile_from_mapping("x", {"loss": 0.1})
    with pytest.raises(FleetError, match=r"loss_rate=1\.5"):
        profile_from_mapping("x", {"loss_rate": 1.5})
    with pytest.raises(FleetError, match=r"stall_every_s=0\.1: must be longer"):
        profile_from_mapping("x", {"stall_every_s": 0.1, "stall_s": 0.2})
    path.write_text("loss_rate = [")
    with pytest.raises(FleetError, match="not TOML"):
        load_profile(str(path))
    path.write_bytes(b"delay_s = 0.01 # \xff\n")
    with pytest.raises(FleetError, match=r"lab\.toml: not UTF-8 text"):
        load_profile(str(path))
    # finite, but a wait no clock can make, or a type the field does not take, by name
    with pytest.raises(FleetError, match=r"delay_s=1e\+308: must be at most 3600 s"):
        profile_from_mapping("x", {"delay_s": 1e308})
    with pytest.raises(FleetError, match=r"stall_every_s=1e\+300: must be at most 3600 s"):
        profile_from_mapping("x", {"stall_every_s": 1e300})
    with pytest.raises(FleetError, match=r"burst_packets=1e\+200: must be at most 1e\+06"):
        profile_from_mapping("x", {"burst_packets": 1e200})
    with pytest.raises(FleetError, match=r"'x': delay_s: must be a number, got '1'"):
        profile_from_mapping("x", {"delay_s": "1"})
    with pytest.raises(FleetError, match="loss_rate: must be a number, got True"):
        profile_from_mapping("x", {"loss_rate": True})
    with pytest.raises(FleetError, match="reorder: must be true or false, got 1"):
        profile_from_mapping("x", {"reorder": 1})
    with pytest.raises(FleetError, match="delay_s: must be a number, got None"):
        profile_from_mapping("x", {"delay_s": None})
    # None is an optional field's absence (a spec's JSON)
    assert (
        profile_from_mapping("x", {"based_on": "wlan-busy", "stall_every_s": None}).stall_every_s
        is None
    )


def test_a_run_refuses_a_bad_link_profile_before_anything_starts_root_or_not(tmp_path):
    from fleet.scenario_files import load_scenario
    from fleet.sim.emulated_links import emulated_links, loopback_endpoint

    scenario = load_scenario("paper-case-1")
    ring = ["r1", "r2", "r3", "r4", "r5"]
    with pytest.raises(FleetError, match="'wlan-bad': not one of"):
        emulated_links(scenario, ring, "wlan-bad", tmp_path, 0, lockstep=False)
    with pytest.raises(FleetError, match="lockstep run would hide them"):
        emulated_links(scenario, ring, "wlan-busy", tmp_path, 0, lockstep=True)
    assert emulated_links(scenario, ring, None, tmp_path, 0, lockstep=True) == (None, None)
    endpoints = ["tcp/10.231.0.1:4001", "tcp/127.0.0.1:4000"]
    assert loopback_endpoint(endpoints) == "tcp/127.0.0.1:4000"


def test_the_stall_schedule_is_the_one_the_link_applies():
    profile = LinkProfile("stall", stall_every_s=10.0, stall_s=1.5)
    direction = LinkDirection(profile, random.Random(0), start_s=-7.0)
    stalls = stalls_between(profile, -7.0, 0.0, 40.0)
    assert stalls == [pytest.approx((3.0, 4.5)), (13.0, 14.5), (23.0, 24.5), (33.0, 34.5)]
    for k in range(4000):
        t_s = k * 0.01
        inside = [end for begin, end in stalls if begin <= t_s < end]
        end_s = direction.stall_end_s(t_s)
        assert (end_s is None) == (not inside) and (
            end_s is None or end_s == pytest.approx(inside[0])
        )
    # clipped to the span asked for; none in the first period, none without stalls
    assert stalls_between(profile, -7.0, 3.5, 13.2) == [(3.5, 4.5), (13.0, 13.2)]
    assert stalls_between(profile, 0.0, 0.0, 9.9) == []
    assert stalls_between(LinkProfile("none"), 0.0, 0.0, 100.0) == []
