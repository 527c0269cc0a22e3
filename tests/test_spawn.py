"""A helper started from a real-time thread runs SCHED_OTHER from its first instruction (qcar_rt.spawn)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
from conftest import REPO

from qcar_rt.spawn import run_sched_other

CHILD = "import os; print(os.sched_getscheduler(0))"
PARENT = f"""
import os, subprocess, sys
from qcar_rt.spawn import run_sched_other
os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
forked = subprocess.run([sys.executable, "-c", {CHILD!r}], capture_output=True, text=True).stdout.strip()
spawned = run_sched_other([sys.executable, "-c", {CHILD!r}], 60).stdout.strip()
print(forked, spawned)
"""


@pytest.mark.skipif(os.geteuid() != 0, reason="SCHED_FIFO needs root")
def test_a_forked_child_inherits_fifo_and_a_spawned_one_does_not() -> None:
    r = subprocess.run([sys.executable, "-c", PARENT], capture_output=True, text=True, timeout=120,
                       env=dict(os.environ, PYTHONPATH=str(REPO)))
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == [str(os.SCHED_FIFO), str(os.SCHED_OTHER)]


def test_output_exit_code_and_timeout() -> None:
    r = run_sched_other([sys.executable, "-c", "import sys; print('out'); print('err', file=sys.stderr); sys.exit(3)"],
                        60)
    assert (r.returncode, r.stdout, r.stderr) == (3, "out\n", "err\n")
    big = run_sched_other([sys.executable, "-c", "print('x' * 300000)"], 60)  # more than a pipe holds
    assert big.returncode == 0 and len(big.stdout) == 300001
    with pytest.raises(TimeoutError):
        run_sched_other([sys.executable, "-c", "import time; time.sleep(30)"], 0.5)
    with pytest.raises(OSError):
        run_sched_other(["/nonexistent/program"], 5)
