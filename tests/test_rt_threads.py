"""Tier 2: with --sched-fifo P, every thread of qcar-ctrl and qcar-plant is SCHED_FIFO: the loop at P, the rest at P-1.

A SCHED_OTHER thread in a real-time process can hold the loop up: while it holds the GIL
(priority inversion through the GIL), or when the loop waits for its work. numpy's
OpenBLAS pool is started at import, before any scheduling is set, and zenoh starts its
runtime threads when telemetry opens; both must end up FIFO too.
"""

from __future__ import annotations

import os
import signal
import time

from procs import Procs

from qcar_rt.rtsetup import thread_policies

FIFO = os.SCHED_FIFO


def _wait_for_loop(pid: int, prio: int, timeout: float = 60.0) -> dict[int, tuple[str, int, int]]:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        threads = thread_policies(pid)
        if any(pol == FIFO and rt == prio for _, pol, rt in threads.values()):
            time.sleep(0.5)  # let every helper start (telemetry, zenoh's runtime)
            return thread_policies(pid)
        time.sleep(0.1)
    raise AssertionError(f"no thread of {pid} reached SCHED_FIFO {prio}: {thread_policies(pid)}")


def test_tier2_every_thread_of_ctrl_and_plant_is_fifo_below_the_loop(procs: Procs) -> None:
    ctrl = procs.ctrl("qcar_model/data/paper_Ks.toml", "--sched-fifo", "50", "--mlockall", "--telemetry",
                      "--zenoh-connect", "tcp/127.0.0.1:1")  # nothing listens: zenoh keeps retrying in its threads
    plant = procs.plant("iso_c_physical", "--sched-fifo", "40", "--mlockall", "--duration", "20")
    for p, prio in ((ctrl, 50), (plant, 40)):
        threads = _wait_for_loop(p.pid, prio)
        assert len(threads) >= 2, threads  # numpy's BLAS pool at least (plus housekeeping, zenoh in qcar-ctrl)
        assert all(pol == FIFO for _, pol, _ in threads.values()), threads
        prios = sorted(rt for _, _, rt in threads.values())
        assert prios.count(prio) == 1 and set(prios) == {prio - 1, prio}, threads
    plant.send_signal(signal.SIGTERM)
    ctrl.send_signal(signal.SIGTERM)
    assert plant.wait(timeout=30) == 0 and ctrl.wait(timeout=30) == 0
