"""Where a spread fleet's robots go: checked options, cells alternating so that ring
neighbours sit on different routers, and each robot's endpoint found among its router's."""

import pytest

from fleet.errors import FleetError
from fleet.scenario_files import load_scenario
from fleet.sim.distributed import DistributedOptions, run_distributed
from fleet.sim.spread_hosts import SpreadHosts, checked

RING = ["r1", "r2", "r3", "r4", "r5"]


def test_options_that_make_no_sense_are_refused():
    checked(0, 1, 5)
    checked(5, 2, 5)
    for hosts, routers, complaint in ((6, 1, "--hosts must be from 0 to 5"),
                                      (-1, 1, "--hosts"), (2, 3, "--routers must be 1 or 2"),
                                      (1, 2, "give no --hosts, or two or more")):  # fmt: skip
        with pytest.raises(FleetError, match=complaint):
            checked(hosts, routers, 5)


def test_without_hosts_every_second_robot_dials_the_second_routers_loopback_endpoint():
    with SpreadHosts(RING, hosts=0, routers=2) as spread:
        assert [spread.cell_of(r) for r in RING] == ["a", "b", "a", "b", "a"]
        assert spread.listen("a") == [] and spread.listen("b") == ["tcp/127.0.0.1:0"]
        by_cell = {"a": ["tcp/127.0.0.1:7001"], "b": ["tcp/127.0.0.1:7002"]}
        assert spread.endpoint("r1", by_cell) == "tcp/127.0.0.1:7001"
        assert spread.endpoint("r4", by_cell) == "tcp/127.0.0.1:7002"
        assert spread.wrap("r4", ["robot-agent"]) == ["robot-agent"]
        with pytest.raises(FleetError, match="does not listen where r2 dials"):
            spread.endpoint("r2", {"a": by_cell["a"], "b": ["tcp/10.0.0.1:7002"]})
        assert spread.summary()["cells"]["r5"] == "a"


def test_one_router_keeps_every_robot_in_cell_a():
    with SpreadHosts(RING, hosts=0, routers=1) as spread:
        assert {spread.cell_of(r) for r in RING} == {"a"}
        assert spread.listen("a") == [] and spread.summary()["hosts"] == 0


@pytest.mark.parametrize(
    "options, complaint",
    [
        (DistributedOptions(hosts=2, link_profile="wlan-good"), "--hosts and --routers"),
        (DistributedOptions(routers=2, router="tcp/127.0.0.1:1"), "--hosts and --routers"),
        (DistributedOptions(routers=2, profile="secure"), "--hosts and --routers"),
        (DistributedOptions(hosts=9), "--hosts must be from 0 to 5"),
    ],
)
def test_a_distributed_run_refuses_a_spread_it_cannot_make_before_starting(
    options, complaint, tmp_path
):
    with pytest.raises(FleetError, match=complaint):
        run_distributed(load_scenario("paper-case-1"), tmp_path, options)
    assert not (tmp_path / "logs").exists()  # nothing started


def test_without_root_the_hosts_are_said_missing_and_every_robot_is_on_the_loopback(
    monkeypatch,
):
    from fleet.sim import netns

    monkeypatch.setattr(netns, "missing", lambda: "network namespaces need root")
    said = []
    with SpreadHosts(RING, hosts=3, routers=2, say=lambda *a, **k: said.append(a[0])) as spread:
        assert said == ["robots not spread over hosts (network namespaces need root): every "
                        "robot on the loopback"]  # fmt: skip
        summary = spread.summary()
        assert (summary["hosts_asked"], summary["hosts"]) == (3, 0)
        assert summary["why_not"] == "network namespaces need root"
        assert spread.listen("b") == ["tcp/127.0.0.1:0"]  # cell b's robots on its loopback
        assert spread.wrap("r2", ["robot-agent"]) == ["robot-agent"]
