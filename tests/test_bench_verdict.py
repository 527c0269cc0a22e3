"""The bench's verdict beside the stall witness (``hil.verdict``), with injected plant and witness data.

No timing is measured here: the plant's overrun list and the witness's stalls are made up, so
the logic is tried at its edges (an overrun a stall explains, one it misses by a hair, the
0.5 % threshold on either side, the bus-vs-offline tolerance, a storm).
"""

from __future__ import annotations

from typing import Any

import pytest

from hil.procs import rt_plan
from hil.verdict import (
    BUS_OFFLINE_TOL,
    FULL_BUS_OFFLINE_TOL,
    PLANT_EXCUSE_MARGIN_S,
    PLANT_UNEXPLAINED_MAX,
    STORM_LOST_SHARE,
    invalid_rule,
    judge,
    plant_verdict,
)

FRAMES = 10_000


def verdict(p: dict[str, Any], w: dict[str, Any] | None, off: float | None) -> dict[str, Any]:
    return plant_verdict(p, w, off).as_dict()


def plant(events: list[tuple[float, float, int]], dropped: int = 0) -> dict[str, Any]:
    skipped = sum(n for _, _, n in events) + dropped
    return {"overruns": skipped, "overrun_events": events, "overrun_events_dropped": dropped,
            "ticks": FRAMES - skipped, "frames": {"sent": {"STATE": FRAMES - skipped}}}


def witness(stalls: tuple[tuple[float, float], ...] | list[tuple[float, float]] = (),
            slowdowns: tuple[tuple[float, float], ...] | list[tuple[float, float]] = (),
            lost: float = 0.0) -> dict[str, Any]:
    cycles = 100_000
    return {"stalls": [[0, a, b] for a, b in stalls], "slowdowns": [[1, a, b, 4.0] for a, b in slowdowns],
            "cycles": {"0": cycles, "1": cycles}, "lost": {"0": round(lost * cycles / (1 - lost)), "1": 0}}


def test_overruns_inside_witnessed_stalls_are_the_hosts_and_the_run_is_valid() -> None:
    # 200 overruns of 3 frames each (6 % of the frames), each inside a stall on some CPU
    events = [(10.0 + i, 10.0 + i + 0.004, 3) for i in range(200)]
    stalls = [(10.0 + i - 0.0005, 10.0 + i + 0.003) for i in range(200)]
    v = verdict(plant(events), witness(stalls), 0.01)
    assert v["valid"] and v["reasons"] == []
    assert v["plant_overruns"] == 600 and v["plant_overruns_explained"] == 600 and v["plant_overruns_unexplained"] == 0


def test_without_a_witness_nothing_is_excused() -> None:
    events = [(10.0 + i, 10.0 + i + 0.004, 3) for i in range(200)]
    v = verdict(plant(events), None, 0.01)
    assert not v["valid"] and v["plant_overruns_unexplained"] == 600 and v["host"] is None
    assert "no host stall explains" in v["reasons"][0]


def test_a_slowdown_explains_as_a_stall_does() -> None:
    events = [(5.0, 5.003, 10), (6.0, 6.003, 10), (7.0, 7.003, 40)]
    v = verdict(plant(events), witness(slowdowns=[(4.999, 5.001), (5.999, 6.001), (6.999, 7.001)]), 0.0)
    assert v["valid"] and v["plant_overruns_unexplained"] == 0


@pytest.mark.parametrize("gap, explained", [(PLANT_EXCUSE_MARGIN_S * 0.9, True), (PLANT_EXCUSE_MARGIN_S * 1.1, False)])
def test_the_excuse_margin_edge(gap: float, explained: bool) -> None:
    # a stall that ended `gap` before the tick's deadline: within the margin it explains the overrun, past it not
    events = [(20.0, 20.002, 60)]  # 0.6 % of the frames: over the threshold unless excused
    v = verdict(plant(events), witness([(19.99, 20.0 - gap)]), 0.0)
    assert v["valid"] is explained
    assert v["plant_overruns_unexplained"] == (0 if explained else 60)


@pytest.mark.parametrize("skipped, valid", [(int(PLANT_UNEXPLAINED_MAX * FRAMES), True),
                                            (int(PLANT_UNEXPLAINED_MAX * FRAMES) + 1, False)])
def test_the_unexplained_threshold_edge(skipped: int, valid: bool) -> None:
    # an unexplained share exactly at 0.5 % is allowed, one frame more is not; an explained one beside it changes
    # nothing
    events = [(30.0, 30.002, skipped), (40.0, 40.002, 500)]
    v = verdict(plant(events), witness([(39.999, 40.001)]), 0.0)
    assert v["plant_overruns_unexplained"] == skipped and v["plant_overruns_explained"] == 500
    assert v["valid"] is valid


def test_overruns_the_plant_could_not_list_count_against_it() -> None:
    v = verdict(plant([], dropped=60), witness([(0.0, 1000.0)]), 0.0)  # a stall over everything explains no dropped
    assert not v["valid"] and v["plant_overruns_unexplained"] == 60


@pytest.mark.parametrize("off, valid", [(BUS_OFFLINE_TOL * 0.99, True), (-BUS_OFFLINE_TOL * 0.99, True),
                                        (BUS_OFFLINE_TOL * 1.01, False), (-BUS_OFFLINE_TOL * 1.01, False)])
def test_bus_against_offline_tolerance(off: float, valid: bool) -> None:
    v = verdict(plant([]), witness(), off)
    assert v["valid"] is valid
    assert valid or "bus and offline differ" in v["reasons"][0]


@pytest.mark.parametrize("lost, storm", [(STORM_LOST_SHARE * 0.5, False), (STORM_LOST_SHARE * 3, True)])
def test_the_host_figures_and_the_storm_flag(lost: float, storm: bool) -> None:
    v = verdict(plant([]), witness([(1.0, 1.004), (2.0, 2.001)], lost=lost), 0.0)
    h = v["host"]
    assert h["stalls"] == 2 and h["stall_s"] == pytest.approx(0.005) and h["storm"] is storm
    assert h["lost_ratio_worst_cpu"] == pytest.approx(lost, rel=1e-3)


def test_lockstep_missed_answers_make_a_run_invalid() -> None:
    p = {"lockstep_missed": 2, "ticks": FRAMES, "frames": {"sent": {"STATE": FRAMES}}}
    v = verdict(p, witness(), 0.0)
    assert not v["valid"] and "lock-step" in v["reasons"][0]
    assert verdict({**p, "lockstep_missed": 0}, witness(), 0.0)["valid"]


def test_the_verdict_counts_ticks_not_frames_and_takes_the_four_corner_tolerance() -> None:
    """A four-corner plant sends four STATEs a tick: its summary's ``ticks`` are what the share is of."""
    events = [(30.0, 30.002, 30)]  # 30 of 5000 ticks due (0.6 %): over the limit; of 4 x 5000 STATEs it would not be
    p = {"ticks": 5000 - 30, "overruns": 30, "overrun_events": events, "overrun_events_dropped": 0,
         "frames": {"sent": {"STATE": 4 * (5000 - 30)}}}
    v = plant_verdict(p, witness())
    assert v.plant_ticks == 5000 and not v.valid and not v.plant_real_time
    assert plant_verdict(p, witness([(29.999, 30.001)])).valid  # witnessed: the host's
    # the tolerance is the caller's: 4 % off is scored at 5 %, not at the four-corner car's 3 %
    quiet = {**p, "overrun_events": []}
    assert plant_verdict(quiet, witness(), 0.04).valid
    assert not plant_verdict(quiet, witness(), 0.04, FULL_BUS_OFFLINE_TOL).valid
    assert judge(ticks=100, overruns=0, events=None, dropped=0, witness=None).as_dict()["plant_overrun_ratio"] == 0


def test_the_help_and_the_rule_in_words_come_from_the_constants() -> None:
    from hil.cli import build_parser

    rule = invalid_rule()
    assert f"{PLANT_UNEXPLAINED_MAX * 100:g} %" in rule and f"{BUS_OFFLINE_TOL * 100:g} %" in rule
    assert " ".join(rule.split()) in " ".join((build_parser().epilog or "").split())


def test_the_rt_plan_gives_the_plant_a_cpu_of_its_own_and_the_higher_priority() -> None:
    plan = rt_plan([0, 1])
    assert plan.plant == ("--sched-fifo", "60", "--mlockall", "--cpu", "1")
    assert plan.ctrl == ("--sched-fifo", "50", "--mlockall", "--cpu", "0") and plan.helpers == (0,)
    plan = rt_plan([3])  # one CPU: priorities and mlockall only
    assert "--cpu" not in plan.plant + plan.ctrl and plan.helpers == (3,)
    assert int(plan.plant[1]) > int(plan.ctrl[1])
