"""kuka_core/allocator.py: glibc's malloc thresholds for the dashboard and the sweep workers.

Counted in minor page faults (getrusage), not time: each policy runs in its own process
(mallopt is process-wide), allocating and filling the same 4 MB array 20 times, as a sweep
worker allocates the same log run after run."""

from __future__ import annotations

import subprocess
import sys

import pytest

PROGRAM = """
import resource, sys
import numpy as np
from kuka_core import allocator
policy = sys.argv[1]
ok = {"reuse": allocator.reuse_large_blocks, "return": allocator.return_large_blocks}[policy]()
a = np.ones(512 * 1024); del a  # (the first one faults in either case)
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(20):
    a = np.empty(512 * 1024)  # 4 MB
    a.fill(1.0)
    del a
print(int(ok), resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def faults(policy: str) -> tuple[bool, int]:
    out = subprocess.run([sys.executable, "-c", PROGRAM, policy], capture_output=True, text=True, check=True)
    ok, n = out.stdout.split()
    return ok == "1", int(n)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_a_sweep_worker_reuses_its_large_blocks_and_the_dashboard_returns_them():
    reuse_ok, reused = faults("reuse")
    return_ok, returned = faults("return")
    if not (reuse_ok and return_ok):
        pytest.skip("not glibc: mallopt refused")
    pages = 20 * 4 * 1024 * 1024 // 4096  # the 20 arrays' pages
    assert returned > 0.25 * pages  # each array mapped fresh: its pages fault in again (the kernel may map a few per fault)
    assert reused < 0.02 * pages  # served from the untrimmed heap: the pages are already there
