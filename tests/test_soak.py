"""Tier 2, 3 minutes: qcar-ctrl as deployed against qcar-plant under a CPU hog, judged from the bus beside a witness.

Two busy SCHED_OTHER processes are pinned to the CPUs for the whole run; the
SCHED_FIFO controller and plant must be immune to them. An independent observer on
the bus counts FORCE_CMD gaps, mode changes and plant command timeouts; a stall
witness per CPU (SCHED_FIFO 90) says which of them the machine itself explains
(:mod:`hil.soak`). The table is printed whatever the outcome (``pytest -s`` shows it).

Asserted: no unexplained plant command timeout, FORCE_CMD gap over 10 ms or mode
change after ACTIVE; a real-time plant; no RT throttling. A departure from ACTIVE is
explained by a witnessed stall, or by a late-STATE gap on the bus (the plant itself
sent no STATE long enough for a correct controller to degrade: these are counted and
printed apart, and the plant's unexplained overruns are held to 0.5 % of its frames).
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from conftest import NetNS

from hil.soak import SoakConfig, format_verdict, run_soak

SOAK_S = float(os.environ.get("QCAR_SOAK_S", "180"))


@pytest.mark.tier2
@pytest.mark.slow
def test_tier2_soak_under_a_cpu_hog_has_no_unexplained_timeout_gap_or_mode_change(
        netns: NetNS, child_env: dict[str, str], theorem2_gains: Path, tmp_path: Path) -> None:
    cfg = SoakConfig(gains=str(theorem2_gains), duration=SOAK_S, hog=True, prefix=netns.cmd(), env=child_env,
                     group="239.74.163.42", port=43642)
    v = run_soak(cfg, tmp_path / "soak", progress=print)
    print(format_verdict(v))
    left = v["unexcused"]
    # the plant is the reference: apart from the overruns a witnessed stall or slowdown explains, it must keep time
    assert v["checks"]["plant_real_time"], \
        f"the plant was not real time: {left['plant_overruns']} frames unexplained {left['plant_overrun_events']}"
    assert left["plant_cmd_timeouts"] == 0, left["timeouts"]
    assert left["gaps_over_10ms"] == 0, left["gaps"]
    assert left["mode_changes_after_active"] == 0, left["mode_changes"]
    assert v["checks"]["no_rt_throttling"], v["rt_throttling"]
    assert v["observer_frames"]["FORCE_CMD"] > 0.95 * SOAK_S * 1000
