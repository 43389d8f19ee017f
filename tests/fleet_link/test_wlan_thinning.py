"""A router told which of its interfaces face the robots' WLAN sends each robot's state
and the target through them at most `--wlan-hz` times a second, and everything else as it
comes; one rule per robot, so no robot's states starve another's."""

from __future__ import annotations

import collections
import threading
import time

import pytest

from fleet.errors import FleetError
from fleet.keys import FleetKeys
from fleet.sim.processes import ANY_PORT_TCP, ChildGroup, command
from fleet.wlan_thinning import WlanThinning, wlan_thinning
from fleet.zenoh_config import client_config_dict, router_config_dict, to_zenoh

FLEET = "thin"


def test_the_thinning_is_one_rule_per_robot_and_the_target_on_the_given_interfaces():
    thinning = WlanThinning(("wlan0", "wlan1"), FLEET, ("r1", "r2"), 25.0)
    [item] = router_config_dict(["tcp/127.0.0.1:0"], thinning=thinning)["downsampling"]
    keys = FleetKeys(FLEET)
    assert item["interfaces"] == ["wlan0", "wlan1"] and item["flows"] == ["egress"]
    assert item["rules"] == [
        {"key_expr": keys.robot_state("r1"), "freq": 25.0},
        {"key_expr": keys.robot_state("r2"), "freq": 25.0},
        {"key_expr": keys.target, "freq": 25.0},
    ]
    assert wlan_thinning(None, FLEET, ["r1"], 25.0) is None
    for args, said in [
        ((["wlan0"], None, ["r1"], 25.0), "--fleet-id"),
        ((["wlan0"], FLEET, [], 25.0), "robot ids"),
        ((["wlan0"], FLEET, ["r1"], 0.0), "positive"),
        ((["wlan0"], FLEET, ["r1"], float("nan")), "positive"),
        ((["wlan0"], FLEET, ["ground"], 25.0), "reserved"),
    ]:
        with pytest.raises(FleetError, match=said):
            wlan_thinning(*args)


def test_a_router_thins_each_robots_state_and_the_target_on_its_wlan_links_only(tmp_path):
    import zenoh

    argv = ["router", "--listen", ANY_PORT_TCP, "--wlan-interface", "lo", "--wlan-hz", "10",
            "--fleet-id", FLEET, "--robots", "r1,r2"]  # fmt: skip
    keys = FleetKeys(FLEET)
    thinned = [keys.robot_state("r1"), keys.robot_state("r2"), keys.target]
    as_is = [keys.robot_state("r3"), keys.roster]  # r3 is not of the fleet the router knows
    with ChildGroup(tmp_path) as children:
        router_child = children.start("router", command("ground_station.cli", *argv))
        router = router_child.wait_for_router(60.0)
        got: collections.Counter[str] = collections.Counter()
        lock = threading.Lock()

        def count(sample: zenoh.Sample) -> None:
            with lock:
                got[str(sample.key_expr)] += 1

        client = to_zenoh(client_config_dict("local", [router]))
        with zenoh.open(client) as listener, zenoh.open(to_zenoh(client_config_dict(
            "local", [router]
        ))) as publisher:  # fmt: skip
            listener.declare_subscriber(f"fleet/{FLEET}/**", count)
            probe = keys.robot_state("r9")  # wait until the subscription has reached it
            deadline = time.monotonic() + 30.0
            while not got[probe] and time.monotonic() < deadline:
                publisher.put(probe, b"{}")
                time.sleep(0.05)
            assert got[probe], "the subscriber never heard the publisher"
            puts, began = 0, time.monotonic()
            while puts < 100:
                for key in (*thinned, *as_is):
                    publisher.put(key, b"{}")
                puts += 1
                time.sleep(0.01)
            elapsed_s = time.monotonic() - began

            def all_as_is() -> bool:
                with lock:
                    return all(got[key] >= puts for key in as_is)

            deadline = time.monotonic() + 10.0
            while not all_as_is() and time.monotonic() < deadline:
                time.sleep(0.05)
    with lock:
        counts = dict(got)
    # the keys the router does not thin came every time; the thinned ones at most 10 Hz
    # each, and each of them too (one rule per robot: none starved by the others)
    assert all(counts.get(key, 0) == puts for key in as_is), counts
    for key in thinned:
        assert 3 <= counts.get(key, 0) <= int(elapsed_s * 10) + 1 < puts, (key, counts)
    said = router_child.log_path.read_text()
    assert "robots' states and the target at most 10 Hz on lo" in said


def test_a_router_refuses_a_wlan_interface_it_does_not_have(capsys):
    from ground_station.cli import main

    argv = ["router", "--listen", ANY_PORT_TCP, "--wlan-interface", "lo", "--wlan-interface",
            "nosuch0", "--fleet-id", FLEET, "--robots", "r1"]  # fmt: skip
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "--wlan-interface nosuch0: no such interface here (this machine has " in err
    assert "lo" in err.split("this machine has ")[1]
