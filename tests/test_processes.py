"""The fleet's child processes: one that will not stop says where it is stuck, then goes."""

import contextlib
import os
import signal
import subprocess
import sys

from waiting import eventually

from fleet.sim.processes import ChildGroup

STUCK = """
import signal, time
from fleet.errors import run_command
signal.signal(signal.SIGTERM, lambda *a: None)  # deaf to the polite request
print("ready", flush=True)
def wait_forever():
    time.sleep(600)
run_command("stuck", wait_forever)
"""


def test_a_child_that_will_not_stop_dumps_its_stacks_to_its_log_and_is_killed(tmp_path):
    with ChildGroup(tmp_path) as children:
        child = children.start("stuck", [sys.executable, "-c", STUCK])
        child.wait_for_line("ready", 60)
        assert child.stop(timeout_s=0.5) == -9
        assert not child.alive()
    log = (tmp_path / "stuck.log").read_text()
    assert "in wait_forever" in log and "in run_command" in log


# an owner of two children: "router" (stopped last, as a fleet's router is) and "slow",
# which takes a second to go once asked
SLOW = """
import signal, sys, time
def going(*_):
    print("stopping", flush=True)
    time.sleep(1.0)
    sys.exit(0)
signal.signal(signal.SIGTERM, going)
print("ready", flush=True)
time.sleep(600)
"""
IDLE = "import time; print('ready', flush=True); time.sleep(600)"
OWNER = f"""
import sys, time
from pathlib import Path
from fleet.sim.processes import ChildGroup
with ChildGroup(Path(sys.argv[1])) as children:
    started = [children.start("router", [sys.executable, "-c", {IDLE!r}]),
               children.start("slow", [sys.executable, "-c", {SLOW!r}])]
    for child in started:
        child.wait_for_line("ready", 60)
    print(*(child.process.pid for child in started), flush=True)
    time.sleep(600)
"""


def _gone(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


def test_a_second_sigterm_while_the_owner_stops_its_children_leaves_none_running(tmp_path):
    """A supervisor may send SIGTERM twice (to the process group, then to the process):
    the owner goes on stopping every child, the one it stops last included."""
    owner = subprocess.Popen([sys.executable, "-c", OWNER, str(tmp_path)],
                             stdout=subprocess.PIPE, text=True)  # fmt: skip
    pids = []
    try:
        pids = [int(p) for p in owner.stdout.readline().split()]
        assert len(pids) == 2
        owner.send_signal(signal.SIGTERM)
        # the slow child is stopping (a second to go): the owner waits for it, signalled
        assert eventually(lambda: "stopping" in (tmp_path / "slow.log").read_text(), 30)
        owner.send_signal(signal.SIGTERM)
        owner.wait(30)
    finally:
        owner.kill()
        owner.wait()
        left = eventually(lambda: all(_gone(pid) for pid in pids), 10)
        for pid in pids:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
    assert left


def test_wait_frozen_says_when_every_thread_of_a_child_has_stopped(tmp_path):
    threads = (
        "import threading, time; [threading.Thread(target=time.sleep, args=(600,), "
        "daemon=True).start() for _ in range(3)]; print('ready', flush=True); time.sleep(600)"
    )
    with ChildGroup(tmp_path) as children:
        child = children.start("threads", [sys.executable, "-c", threads])
        child.wait_for_line("ready", 60)
        assert not child.wait_frozen(0.05)  # running (asleep, not stopped)
        child.signal(signal.SIGSTOP)
        assert child.wait_frozen(10.0)
        child.signal(signal.SIGCONT)
        assert eventually(lambda: not child.wait_frozen(0.0))
        child.stop()
