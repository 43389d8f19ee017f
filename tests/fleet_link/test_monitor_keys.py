"""The operator's keys in the monitor: pure, then through a real pty to a real router."""

import re
import sys

from waiting import eventually

from fleet.messages import Command
from fleet.sim.pty_child import PtyChild
from ground_station.monitor_keys import NOT_PERMITTED, OperatorKeys


def test_estop_and_stop_go_at_once_clear_and_start_ask_first():
    keys = OperatorKeys(permitted=True)
    assert keys.press("e") == ("estop", "estop: sending")
    assert keys.press("x") == ("stop", "stop: sending")
    assert keys.question() is None
    assert keys.press("c") == (
        None,
        "clear every robot's e-stop? y to confirm, any other key cancels",
    )
    # asked until answered: the monitor keeps it on the line whatever else it says
    assert keys.question() == "clear every robot's e-stop? y to confirm, any other key cancels"
    assert keys.press("y") == ("clear", "clear: sending")
    assert keys.question() is None
    assert keys.press("s")[0] is None
    assert keys.press("n") == (None, "start cancelled")
    assert keys.press("y") == (None, None)  # nothing pending: not one of ours
    assert keys.press("q") == (None, None)


def test_a_watching_monitor_sends_nothing_whatever_the_key():
    keys = OperatorKeys(permitted=False)
    for key in "ecsxy":
        action, said = keys.press(key)
        assert action is None and said in (NOT_PERMITTED, None)
    assert keys.press("e") == (None, NOT_PERMITTED)


def monitor_on_a_pty(router, fleet_id, *extra):
    """`ground-station monitor` on a pseudo-terminal, as an operator runs it."""
    return PtyChild([sys.executable, "-m", "ground_station.cli", "monitor", "--connect", router,
                     "--fleet-id", fleet_id, *extra])  # fmt: skip


def newest_keys_line(operator):
    """The keys' line of the newest frame drawn, as plain words (its wrapping undone)."""
    drawn = operator.output.decode(errors="replace")
    frame = re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", drawn[drawn.rfind("keys: e") :])
    return " ".join(frame.split())


def test_the_operators_keys_reach_the_fleet_and_a_watching_monitors_send_nothing(
    router, bus_factory
):
    listener = bus_factory("keys")
    heard = []
    listener.subscribe(listener.keys.cmd, Command, lambda key, c: heard.append(c.action))
    operator = monitor_on_a_pty(router, "keys", "--operator")
    try:
        assert eventually(lambda: operator.shows("keys: e e-stop"), 60.0)
        operator.press("e")
        assert eventually(lambda: heard == ["estop"], 30.0)  # at once
        operator.press("c")
        # the e-stop's delivery reports up to a second after the key: once it has, the
        # line must still ask (it once replaced the question, and `y` went unasked)
        both = ("times: every robot in estop", "e-stop? y to confirm")
        assert eventually(lambda: all(w in newest_keys_line(operator) for w in both), 30.0)
        assert heard == ["estop"]  # not before the confirmation
        operator.press("y")
        assert eventually(lambda: heard == ["estop", "clear"], 30.0)
        operator.press("s")
        operator.press("n")  # cancelled
        assert eventually(lambda: operator.shows("start cancelled"), 30.0)
        operator.press("x")
        assert eventually(lambda: heard == ["estop", "clear", "stop"], 30.0)
    finally:
        assert operator.close() == 0
    watcher = monitor_on_a_pty(router, "keys")
    try:
        assert eventually(lambda: watcher.shows("keys: e e-stop"), 60.0)
        for key in "ecysx":
            watcher.press(key)
        assert eventually(lambda: watcher.shows("not permitted: this monitor watches only"), 30)
    finally:
        assert watcher.close() == 0
    # it has exited: what it would have sent went out with its session, before its close
    assert heard == ["estop", "clear", "stop"]
