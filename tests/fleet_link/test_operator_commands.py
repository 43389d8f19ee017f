"""What the operator's one-shot commands say and refuse, on a real router."""

import threading
import time

from tests_fleet_helpers import robot_state
from waiting import eventually

from fleet.messages import Command


def publishing(bus, states_of, stop):
    """Publish each robot's state every 20 ms, as agents do, until `stop`."""

    def run():
        seq = 0
        while not stop.is_set():
            seq += 1
            for robot_id, mode in states_of().items():
                state = robot_state(robot_id, stamp_s=time.time()).model_copy(
                    update={"mode": mode, "seq": seq}
                )
                bus.publish(bus.keys.robot_state(robot_id), state)
            stop.wait(0.02)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread


def test_start_is_refused_while_an_estop_holds_a_robot_and_sent_once_it_is_cleared(
    router, bus_factory, capsys
):
    from ground_station.cli import main

    robots, commands, stop = bus_factory("ops"), bus_factory("ops"), threading.Event()
    heard = []
    commands.subscribe(commands.keys.cmd, Command, lambda key, c: heard.append(c))
    modes = {"r1": "estop", "r2": "running", "r3": "estop"}
    thread = publishing(robots, lambda: dict(modes), stop)
    argv = ["--connect", router, "--fleet-id", "ops"]
    try:
        assert main(["start", *argv]) == 2
        err = capsys.readouterr().err
        assert (
            "start NOT sent: e-stop latched on r1, r3: clear it first (`ground-station clear`)"
            in err
        )
        assert main(["start", "--robot", "r2", *argv]) == 0  # r2 is not held
        assert "start sent to r2" in capsys.readouterr().out
        modes.update(r1="idle", r3="idle")  # cleared
        time.sleep(0.1)
        assert main(["start", *argv]) == 0
        assert "start sent to every robot" in capsys.readouterr().out
    finally:
        stop.set()
        thread.join()
    assert eventually(lambda: len(heard) >= 2)  # nothing was sent for the refused one
    assert [(c.action, c.robot_id) for c in heard] == [("start", "r2"), ("start", None)]
