"""One robot id, one robot: two agents started with the same id (a copied config), as
real processes on a real router with the ground station.

Started one after the other, the second refuses to start, in either order, and the id
frees once the first is gone. Started at the same instant, both find the id free: here
each starts on a router of its own before the two routers meet (through a relay the test
opens), which leaves them exactly there, without a race to win. Then both go waiting,
the ground station says so, the monitor shows it, and when one goes the other carries on.
"""

import contextlib
import signal
import socket
import threading

import pytest
from waiting import eventually

from fleet.bus import FleetBus
from fleet.messages import RobotState
from fleet.sim.distributed import motor_url, robot_config_toml
from fleet.sim.processes import ANY_PORT_TCP, ChildGroup, command
from fleet.zenoh_config import client_config_dict

FLEET = "dup"
START_S = 60.0


class Relay:
    """A TCP relay from a port to another, opened when asked: the link between two
    routers, which one of them dials until it answers. Its port is bound from the start
    (nothing else can take it) but refuses connections until `open()` listens on it."""

    def __init__(self, to_port: int) -> None:
        self.to_port = to_port
        self._server = socket.socket()
        self._server.bind(("127.0.0.1", 0))
        self.port = self._server.getsockname()[1]
        self._sockets: list[socket.socket] = []

    def open(self) -> None:
        self._server.listen()
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while True:
            try:
                near, _ = self._server.accept()
                far = socket.create_connection(("127.0.0.1", self.to_port))
            except OSError:
                return
            self._sockets += [near, far]
            for a, b in ((near, far), (far, near)):
                threading.Thread(target=self._pump, args=(a, b), daemon=True).start()

    @staticmethod
    def _pump(source: socket.socket, sink: socket.socket) -> None:
        with contextlib.suppress(OSError):
            while data := source.recv(65536):
                sink.sendall(data)
        for s in (source, sink):
            with contextlib.suppress(OSError):
                s.shutdown(socket.SHUT_RDWR)

    def close(self) -> None:
        for s in [self._server, *self._sockets]:
            with contextlib.suppress(OSError):
                s.close()


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    """A ground station hosting router 1, and router 2 that dials router 1 through a relay
    not open yet; a way to start agents as r1 on either, and what every robot publishes."""
    out = tmp_path_factory.mktemp("duplicate-ids")
    with ChildGroup(out / "logs") as children:
        ground = children.start("ground", command(
            "ground_station.cli", "run", "paper-case-1", "--router", "--listen", ANY_PORT_TCP,
            "--fleet-id", FLEET,
        ))  # fmt: skip
        first = ground.wait_for_router(START_S)
        relay = Relay(int(first.rpartition(":")[2]))
        second = children.start("router2", command(
            "ground_station.cli", "router", "--listen", ANY_PORT_TCP, "--connect",
            f"tcp/127.0.0.1:{relay.port}",
        )).wait_for_router(START_S)  # fmt: skip
        ground.wait_for_line("ground-station: ready", START_S)
        states: list[RobotState] = []
        with FleetBus(client_config_dict("local", [first]), FLEET) as bus:
            bus.subscribe(bus.keys.robot_state("r1"), RobotState, lambda k, s: states.append(s))

            def agent(name, router=first):
                """An agent as r1, its config its own copy (its own motor controller)."""
                url = motor_url("loopback", 1, (0.0, 0.0, 0.0), out / f"{name}.jsonl")
                config = out / f"{name}.toml"
                config.write_text(robot_config_toml("r1", FLEET, url, (0.0, 0.0, 0.0), router))
                return children.start(name, command("robot_agent.cli", "--config", str(config)))

            try:
                yield agent, ground, states, relay, (first, second), children
            finally:
                relay.close()


def connected(child):
    child.wait_for_line("robot-agent r1: connected", START_S)
    return child


def refused(child):
    assert child.process.wait(START_S) == 2
    said = " ".join(child.lines)
    assert "robot id r1 is taken: another agent holds its liveliness token" in said, said
    assert "robot-agent r1: connected" not in said
    return said


def test_a_second_agent_with_the_id_is_refused_in_either_order_and_the_id_frees(fleet):
    agent, *_ = fleet
    copy_a = connected(agent("copy-a"))
    said = refused(agent("copy-b"))
    assert "its last state was heard" in said and "s ago" in said  # when it was last heard
    copy_a.signal(signal.SIGKILL)  # the first one dies: its id frees at once
    copy_a.process.wait(10.0)
    copy_b = connected(agent("copy-b-again"))
    refused(agent("copy-a-again"))  # the other order: now copy b has it
    assert copy_b.alive()
    copy_b.stop()


def test_two_agents_that_both_found_the_id_free_both_wait_until_one_is_gone(fleet):
    agent, ground, states, relay, (first, second), children = fleet
    here = connected(agent("on-router-1"))
    there = connected(agent("on-router-2", router=second))  # router 2 is alone: id free
    states.clear()
    relay.open()  # the routers meet: each agent now hears the other on its own key

    def waiting_as_duplicates():
        recent = {s.session_id: s for s in states[-20:]}
        return len(recent) == 2 and all(
            s.mode == "waiting" and s.reason.startswith("duplicate robot id")
            for s in recent.values()
        )

    assert eventually(waiting_as_duplicates, 30.0), states[-4:]
    ground.wait_for_line("ground-station: duplicate robot id r1: 2 agents publish as it", 30.0)
    for child in (here, there):
        child.wait_for_line("robot-agent r1: duplicate robot id: another agent", 30.0)
    monitor = children.start("monitor", command(
        "ground_station.cli", "monitor", "--once", "1.0", "--connect", first, "--fleet-id", FLEET,
    ))  # fmt: skip
    assert monitor.process.wait(START_S) == 0
    assert any("duplicate robot id: r1 (2 agents)" in line for line in monitor.lines), monitor.lines
    there.stop()  # the one that should not be there goes; the other carries on
    ground.wait_for_line("ground-station: robot id r1 is one agent again", 30.0)
    here.wait_for_line(
        "robot-agent r1: the other agent with this robot id is no longer heard", 30.0
    )
    assert eventually(lambda: not states[-1].reason.startswith("duplicate"), 30.0)
    assert here.alive()
    here.stop()


def test_two_agents_started_at_once_never_both_run_unnoticed(fleet):
    """Started together on one router, whichever way the race goes: one is refused and
    the other runs, or both got through and both wait as duplicates. Never both as r1."""
    agent, _, states, *_ = fleet
    states.clear()
    both = [agent("at-once-a"), agent("at-once-b")]

    def settled(child):
        return child.process.poll() == 2 or any(
            line.startswith("robot-agent r1: connected") for line in child.lines
        )

    assert eventually(lambda: all(settled(c) for c in both), START_S)
    running = [c for c in both if c.process.poll() is None]
    assert running, "both refused: each would have seen the other's token before its own"
    if len(running) == 2:
        assert eventually(
            lambda: {s.session_id for s in states[-10:] if s.reason.startswith("duplicate")}
            == {s.session_id for s in states[-10:]} and len({s.session_id for s in states[-10:]})
            == 2, 30.0,
        )  # fmt: skip
    else:
        refused(next(c for c in both if c not in running))
    for child in running:
        child.stop()
