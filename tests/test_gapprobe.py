"""The gap probe measures what held a loop (its CPU time, waits, collections) and names the likeliest holder."""

from __future__ import annotations

import gc
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from qcar_rt.gapprobe import Gap, GapProbe


@pytest.fixture
def probe() -> Iterator[GapProbe]:
    """A probe recording gaps over 10 ms, unhooked from the collector after the test."""
    p = GapProbe(0.010)
    yield p
    p.close()


def _mark(probe: GapProbe) -> Gap | None:
    t = time.monotonic_ns()
    return probe.mark(t, t, t)


def test_short_gaps_are_not_recorded(probe: GapProbe) -> None:
    assert [_mark(probe) for _ in range(5)] == [None] * 5
    assert probe.count == 0 and probe.summary()["events"] == []


def test_the_cpu_time_over_a_gap_is_the_threads_own(probe: GapProbe) -> None:
    _mark(probe)
    cpu0 = time.thread_time()
    while time.thread_time() - cpu0 < 0.05:  # 50 ms of this thread's CPU, however long that takes here
        pass
    cpu = (time.thread_time() - cpu0) * 1e3
    g = _mark(probe)
    assert g is not None and g.gap_ms >= g.cpu_ms - 0.5 and abs(g.cpu_ms - cpu) < 1, (g, cpu)
    assert probe.summary()["events"][0]["cause"] == g.cause()


def test_sleeps_are_counted_as_voluntary_switches_and_collections_as_collections(probe: GapProbe) -> None:
    _mark(probe)
    for _ in range(12):
        time.sleep(0.001)
    g = _mark(probe)
    assert g is not None and g.nvcsw >= 12, g
    _mark(probe)
    gc.collect()
    time.sleep(0.012)
    g = _mark(probe)
    assert g is not None and g.gc >= 1 and "garbage collection" in g.cause(), g
    assert probe.summary()["collections"] >= 1
    probe.close()
    assert probe._on_gc not in gc.callbacks  # closed: unhooked


def test_a_thread_that_keeps_the_gil_shows_as_waits_of_the_loop(probe: GapProbe) -> None:
    go = threading.Event()

    def hold_gil() -> None:
        go.wait()
        sum(range(20_000_000))  # one C call: it keeps the GIL throughout (no eval-breaker check inside)

    th = threading.Thread(target=hold_gil)
    th.start()
    _mark(probe)
    go.set()
    time.sleep(0.001)  # the other thread takes the GIL; waking, this one waits for it until the sum ends
    g = _mark(probe)
    th.join()
    assert g is not None and g.cpu_ms < 0.5 * g.gap_ms and g.nvcsw > 20, g
    assert "waited" in g.cause() and "GIL" in g.cause()


def test_the_cause_reads_the_counters_in_order() -> None:
    base = Gap(t=0.0, gap_ms=12.0, wake_late_ms=11.0, work_ms=0.2, cpu_ms=0.3, minflt=0, majflt=0, nvcsw=1,
               nivcsw=0, gc=0)
    assert "off its CPU" in base.cause()
    assert "garbage collection" in base._replace(gc=1, cpu_ms=11.0).cause()
    assert "major page fault" in base._replace(majflt=2).cause()
    assert "computed 11.0 ms" in base._replace(cpu_ms=11.0, minflt=300).cause()
    assert "300 minor page faults" in base._replace(cpu_ms=11.0, minflt=300).cause()
    assert "waited 40 times" in base._replace(nvcsw=40, nivcsw=3).cause()
    assert "preempted 3 times" in base._replace(nvcsw=2, nivcsw=3).cause()


def test_the_cycle_cpu_is_the_threads_own_between_marks_and_sleep_costs_none(probe: GapProbe) -> None:
    """Three cycles: 5 ms of this thread's CPU, then two that only sleep 5 ms: the per-cycle figures are the
    thread's CPU clock between marks (an independent read of it here), not the wall-clock time."""
    _mark(probe)
    cpu0 = time.thread_time()
    while time.thread_time() - cpu0 < 0.005:
        pass
    busy_us = (time.thread_time() - cpu0) * 1e6
    _mark(probe)
    for _ in range(2):
        time.sleep(0.005)
        _mark(probe)
    s = probe.cpu_summary()
    assert s["count"] == 3 and abs(s["max"] - busy_us) < 0.03 * busy_us + 200, (s, busy_us)
    assert s["p50"] < 1000  # a 5 ms sleep is no CPU
    assert s["total_s"] == pytest.approx(s["mean"] * 3 / 1e6) and s["total_s"] >= busy_us / 1e6


def test_memory_is_read_from_the_status_file_and_an_unreadable_one_gives_nothing(tmp_path: Path) -> None:
    from qcar_rt.procstat import memory_kb, process_cpu_s

    status = tmp_path / "status"
    status.write_text("Name:\tqcar-ctrl\nVmHWM:\t  45000 kB\nVmRSS:\t  42100 kB\nVmLck:\t  42000 kB\nThreads:\t5\n")
    assert memory_kb(status) == {"peak_rss_kb": 45000, "rss_kb": 42100, "locked_kb": 42000}
    assert memory_kb(tmp_path / "none") == {}
    own = memory_kb()
    assert own["rss_kb"] > 1000 and own["peak_rss_kb"] >= own["rss_kb"]
    assert process_cpu_s() > 0
