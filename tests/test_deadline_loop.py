"""qcar_rt.deadline: the one tick loop's policy, on injected times (pure) and once for real.

The pure checks drive :meth:`DeadlineLoop.finish`/:meth:`~DeadlineLoop.woke` with times
written down here (no clock read): the skip-don't-burst rule, the overrun list and its
dropped count, the receive clock's re-sync by cycle count. The real run asserts only
what machine noise cannot change: every cycle is run or counted as skipped, in order,
and a tick made slow on purpose is an overrun of at least the deadlines it passed.
"""

from __future__ import annotations

import time

from qcar_rt.deadline import LATE_EVENT_S, DeadlineLoop

P = 1_000_000  # 1 ms in ns


def loop(kept: int = 10) -> DeadlineLoop:
    d = DeadlineLoop(P / 1e9, overrun_events_kept=kept)
    d.start(10 * P)
    return d


def test_a_cycle_done_in_time_is_followed_by_the_next() -> None:
    d = loop()
    assert d.deadline(3) == 13 * P
    assert d.finish(3, 13 * P + P // 2) == 4
    assert d.overruns.skipped == 0 and d.overruns.events == []


def test_a_late_cycle_skips_the_deadlines_past_and_runs_the_latest_never_a_burst() -> None:
    d = loop()
    # cycle 2's work ends 3.4 periods after its deadline: 3, 4 and 5 are due; 5 runs now, 3 and 4 are skipped
    assert d.finish(2, d.deadline(2) + 3 * P + 4 * P // 10) == 5
    assert d.overruns.skipped == 2
    assert d.overruns.events == [(d.deadline(2) / 1e9, (d.deadline(2) + 3.4 * P) / 1e9, 2)]
    # ending just past the next deadline skips nothing: that cycle runs late, the one after is on time
    assert d.finish(5, d.deadline(6) + 1) == 6 and d.overruns.skipped == 2


def test_overruns_past_the_list_are_counted_as_dropped() -> None:
    d = loop(kept=2)
    k = 0
    for _ in range(5):  # each cycle ends two periods late: one skipped each time
        k = d.finish(k, d.deadline(k) + 2 * P + 1)
    assert d.overruns.skipped == 5 and len(d.overruns.events) == 2 and d.overruns.dropped == 3
    s = d.summary(k + 1)
    assert s["overruns"] == 5 and s["overrun_events_dropped"] == 3 and s["overrun_ratio"] == 5 / (k + 1)


def test_the_receive_clock_is_resynced_each_second_and_a_skip_never_postpones_it() -> None:
    d = loop()
    n = []
    d.rxclock.resync = lambda: n.append(1)  # type: ignore[method-assign]
    k = 0
    while k < 999:
        k = d.finish(k, d.deadline(k) + 1)
    assert not n
    k = d.finish(998, d.deadline(998) + 5 * P)  # skips 999 and 1000, the resync cycle: it happens anyway
    assert k == 1003 and len(n) == 1
    while k < 2002:
        k = d.finish(k, d.deadline(k) + 1)
    assert len(n) == 1
    d.finish(k, d.deadline(k) + 1)
    assert len(n) == 2


def test_lateness_is_recorded_and_the_worst_wake_ups_listed() -> None:
    d = loop()
    d.woke(d.deadline(0), d.deadline(0) + 50_000)
    d.woke(d.deadline(1), d.deadline(1) + round(2 * LATE_EVENT_S * 1e9))
    assert d.late.count == 2
    assert d.late_events == [(d.deadline(1) / 1e9, 2 * LATE_EVENT_S)]


class Hooks:
    """Counts the calls; tick 5 takes 3.5 periods of work."""

    def __init__(self) -> None:
        self.ticks: list[int] = []
        self.before: list[int] = []

    def wait_rx(self, timeout_s: float) -> bool:
        return False  # no descriptor: frames at the tick

    def on_rx(self, k: int) -> None:
        raise AssertionError("wait_rx said there was nothing to read")

    def before_sleep(self, k: int) -> None:
        self.before.append(k)

    def on_tick(self, k: int, woke_ns: int) -> None:
        self.ticks.append(k)
        if k == 5:
            end = time.perf_counter() + 0.0035
            while time.perf_counter() < end:
                pass


def test_a_real_run_runs_every_cycle_or_counts_it_skipped() -> None:
    d = DeadlineLoop(1e-3, 40)
    h = Hooks()
    nxt = d.run(h, lambda: False)
    assert nxt > 40 and h.ticks == h.before and h.ticks[0] == 0 and h.ticks == sorted(set(h.ticks))
    # every cycle from 0 to 40 was run or is an overrun's skip: nothing lost, nothing twice
    assert len(h.ticks) + d.overruns.skipped == nxt
    # tick 5's 3.5 periods of work pass deadlines 6, 7 and 8: 8 runs at once, 6 and 7 are skipped (noise can only add)
    assert d.overruns.skipped >= 2
    assert any(dl == d.deadline(5) / 1e9 and n >= 2 for dl, _, n in d.overruns.events)
    assert d.late.count == len(h.ticks)


def test_asked_to_stop_the_loop_runs_no_cycle() -> None:
    h = Hooks()
    assert DeadlineLoop(1e-3, 40).run(h, lambda: True) == 0 and h.ticks == []
