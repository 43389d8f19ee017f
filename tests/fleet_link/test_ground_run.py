"""`ground-station run` as an operator starts it on a laptop: the router hosted in its own
process (the `local` profile's default), a recording of the fleet's keys, and the
operator's one-shot commands reaching it through that router."""

import subprocess

from waiting import eventually

from fleet.bus import FleetBus
from fleet.messages import FleetStatus, Mission
from fleet.recording import read_recording
from fleet.sim.processes import ANY_PORT_TCP, ChildGroup, command
from fleet.zenoh_config import client_config_dict


def test_run_hosts_the_router_records_and_takes_the_operators_estop(tmp_path):
    record = tmp_path / "run.mcap"
    with ChildGroup(tmp_path / "logs") as children:
        ground = children.start(
            "ground", command("ground_station.cli", "run", "paper-case-1", "--listen", ANY_PORT_TCP,
                              "--fleet-id", "lab", "--record", str(record), "--start"),
        )  # fmt: skip
        # no --router: the local profile hosts one, where --listen says, on the port it got
        endpoint = ground.wait_for_router(60)
        host, _, port = endpoint.rpartition(":")
        assert host == "tcp/127.0.0.1" and int(port) > 0
        zenoh = ["--connect", endpoint, "--fleet-id", "lab"]
        ground.wait_for_line("ground-station: ready", 60)
        with FleetBus(client_config_dict("local", [endpoint]), "lab") as bus:
            missions, _ = bus.query(bus.keys.mission, Mission)
            assert missions and missions[0].ring == ["r1", "r2", "r3", "r4", "r5"]

            def state():
                statuses, _ = bus.query(bus.keys.status, FleetStatus)
                return statuses[0].state if statuses else None

            assert state() == "running"
            estop = subprocess.run(
                command("ground_station.cli", "estop", *zenoh), capture_output=True,
                text=True, timeout=60, check=False,
            )  # fmt: skip
            assert estop.returncode == 0, estop.stderr
            assert eventually(lambda: state() == "estop", 30)
        assert children.stop("ground") == 0
    recorded = read_recording(record)
    assert [s.message.state for s in recorded["FleetStatus"]][-1] == "estop"
    assert len(recorded["TargetState"]) > 5  # the target it published, at target_hz
    assert recorded["Command"][-1].message.action == "estop"
