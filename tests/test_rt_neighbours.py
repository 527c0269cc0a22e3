"""Tier 2: a controller that starts or stops beside a running one on the same CPU does not hold it.

Four corners share one CPU at one SCHED_FIFO priority (``qcar-bench --vehicle full``), and
FIFO does not preempt among equals. The start-up garbage collection (``gc.freeze``) and the
teardown (a last collection, the statistics, the bus) once ran at the loop's priority: the
running loops on that CPU sent no command for 70 ms at each neighbour's start and 20 ms at
each stop (their own gap probes, ``qcar_rt/gapprobe.py``). Both now run below it.

Judged beside the stall witness: a gap the host's stalls account for is not the product's.
"""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

from procs import Procs

from hil.run import start_witness, stop_witness
from hil.verdict import merge_intervals

#: A command gap of the running controller longer than this, beyond the witnessed stalls inside it, is a hold.
HOLD_S = 0.015


def test_tier2_a_neighbour_starting_and_stopping_on_the_loops_cpu_does_not_hold_it(procs: Procs,
                                                                                    tmp_path: Path) -> None:
    cpu = min(os.sched_getaffinity(0))
    rt = ["--sched-fifo", "50", "--mlockall", "--cpu", str(cpu), "--rate", "1000"]
    wit = start_witness(tmp_path / "witness.json", sorted(os.sched_getaffinity(0)), threshold_us=1000)
    try:
        a = procs.ctrl("qcar_model/data/paper_Ks.toml", "--corner", "FL", *rt, "--stats-json", str(tmp_path / "a.json"))
        time.sleep(1.0)
        for _ in range(2):  # the neighbour starts (its collection), runs, and stops (its teardown), twice
            b = procs.ctrl("qcar_model/data/paper_Ks.toml", "--corner", "FR", *rt, "--duration", "1")
            assert b.wait(timeout=120) == 0, b.stderr.read() if b.stderr else ""
            time.sleep(0.5)
        a.send_signal(signal.SIGTERM)
        assert a.wait(timeout=60) == 0
    finally:
        witness = stop_witness(wit, tmp_path / "witness.json")
    gaps = json.loads((tmp_path / "a.json").read_text())["gaps"]
    assert gaps["count"] == len(gaps["events"])  # every gap kept
    stalls = merge_intervals([(s, e) for _, s, e in witness["stalls"]])
    held = []
    for g in gaps["events"]:
        a0, a1 = g["t"], g["t"] + g["gap_ms"] / 1e3
        stalled = sum(max(0.0, min(a1, e) - max(a0, s)) for s, e in stalls)
        if (a1 - a0) - stalled > HOLD_S:
            held.append(f"{g['gap_ms']:.1f} ms at {g['t']:.3f} s ({stalled * 1e3:.1f} ms witnessed): {g['cause']}")
    assert not held, "\n".join(held)
