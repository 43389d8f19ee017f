"""Keeping freed memory: numpy's large temporaries reuse pages instead of faulting in new ones."""

import subprocess
import sys

PROBE = """
import resource, sys
import numpy as np
from fleet.sim.allocator import retain_freed_memory

def faults_of_a_batch_like_churn():
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(200):  # several 640 KB temporaries alive at once, then all freed
        arrays = [np.ones((5, 8, 1000), dtype=complex) for _ in range(6)]
        del arrays
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before

faults_of_a_batch_like_churn()  # let glibc's own thresholds settle first
default = faults_of_a_batch_like_churn()
assert retain_freed_memory()
faults_of_a_batch_like_churn()
retained = faults_of_a_batch_like_churn()
print(default, retained)
"""


def test_retained_memory_stops_the_page_faults_of_a_batch_step():
    # in a process of its own: the setting is process-wide
    done = subprocess.run(
        [sys.executable, "-c", PROBE], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    default, retained = (int(v) for v in done.stdout.split())
    assert default > 10_000  # each round's temporaries came back as fresh pages
    assert retained < default / 20
