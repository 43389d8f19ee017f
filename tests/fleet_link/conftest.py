"""A real Zenoh router for the tests here: its own process on a loopback port it picks."""

from __future__ import annotations

import pytest

from fleet.bus import FleetBus
from fleet.sim.processes import ANY_PORT_TCP, ChildGroup, command
from fleet.zenoh_config import client_config_dict


@pytest.fixture(scope="module")
def router(tmp_path_factory):
    with ChildGroup(tmp_path_factory.mktemp("router-logs")) as children:
        yield children.start(
            "router", command("ground_station.cli", "router", "--listen", ANY_PORT_TCP)
        ).wait_for_router(60.0)


@pytest.fixture
def bus_factory(router):
    opened = []

    def make(fleet_id: str = "t") -> FleetBus:
        bus = FleetBus(client_config_dict("local", [router]), fleet_id).open()
        opened.append(bus)
        return bus

    yield make
    for bus in opened:
        bus.close()
