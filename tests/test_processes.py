"""The fleet's child processes: one that will not stop says where it is stuck, then goes."""

import sys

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
