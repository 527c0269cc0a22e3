"""Tier 2, 90 s: qcar-ctrl as deployed against qcar-plant under a CPU hog, judged from the bus beside a witness.

Two busy SCHED_OTHER processes are pinned to the CPUs for the whole run; the
SCHED_FIFO controller and plant must be immune to them. An independent observer on
the bus counts FORCE_CMD gaps, mode changes and plant command timeouts; a stall
witness per CPU (SCHED_FIFO 90) says which of them the machine itself explains
(:mod:`hil.soak`). The table is printed whatever the outcome (``pytest -s`` shows it).

Asserted in every run: no unexplained plant command timeout, FORCE_CMD gap over 10 ms or
mode change after ACTIVE; no RT throttling. A run on a host in a storm gives no verdict on
the gaps and mode changes, nor a run whose plant did not keep time on the mode changes:
it is run again (the last run always gives one). A departure from ACTIVE is explained by a
witnessed stall, or by a late-STATE gap on the bus (the plant itself sent no STATE long
enough for a correct controller to degrade: these are counted and printed apart). So one
run of at most ATTEMPTS must also have a real-time plant: a run whose plant skipped more
than 0.5 % of its frames beyond what the witness explains gives no verdict (its late
STATEs excuse the controller) and is run again.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from conftest import NetNS

from hil.soak import SoakConfig, format_verdict, run_soak
from hil.verdict import STORM_LOST_SHARE

#: 90 s in CI (QCAR_SOAK_S to change it); the long soaks are benchmarks: python bench/bench_soak.py --duration 1800
SOAK_S = float(os.environ.get("QCAR_SOAK_S", "90"))
#: Runs until one has a real-time plant (the reference); each run must pass the controller's checks.
ATTEMPTS = 3


@pytest.mark.tier2
@pytest.mark.slow
def test_tier2_soak_under_a_cpu_hog_has_no_unexplained_timeout_gap_or_mode_change(
        netns: NetNS, child_env: dict[str, str], theorem2_gains: Path, tmp_path: Path) -> None:
    cfg = SoakConfig(gains=str(theorem2_gains), duration=SOAK_S, hog=True, prefix=netns.cmd(), env=child_env,
                     group="239.74.163.42", port=43642)
    for attempt in range(1, ATTEMPTS + 1):
        v = run_soak(cfg, tmp_path / f"soak{attempt}", progress=print)
        print(format_verdict(v))
        left = v["unexcused"]
        # the controller's checks hold in every run, whatever the plant did
        assert left["plant_cmd_timeouts"] == 0, left["timeouts"]
        # a gap or a mode change nothing listed explains, on a host in a storm (the witness lost more than
        # STORM_LOST_SHARE of its cycles on a CPU), gives no verdict: sub-threshold stalls are not listed
        storm = v["witness"]["lost_ratio_worst_cpu"]
        if left["gaps_over_10ms"] and storm > STORM_LOST_SHARE and attempt < ATTEMPTS:
            print(f"attempt {attempt}: {left['gaps_over_10ms']} unexplained FORCE_CMD gaps on a host in a storm "
                  f"(the witness lost {storm * 100:.1f} %): no verdict from this run")
            continue
        assert left["gaps_over_10ms"] == 0, (left["gaps"], storm)
        if left["mode_changes_after_active"] and storm > STORM_LOST_SHARE and attempt < ATTEMPTS:
            print(f"attempt {attempt}: {left['mode_changes_after_active']} unexplained mode changes on a host "
                  f"in a storm (the witness lost {storm * 100:.1f} %): no verdict from this run")
            continue
        # nor does a run whose plant, the reference, did not keep time: its STATEs were late for reasons the
        # witness does not list (seen: 0.62 % of the plant's frames and 0.62 % of the controller's cycles beyond
        # the witness's, with the witness itself calm), so a departure from ACTIVE in it is not the controller's
        if left["mode_changes_after_active"] and not v["checks"]["plant_real_time"] and attempt < ATTEMPTS:
            print(f"attempt {attempt}: {left['mode_changes_after_active']} unexplained mode changes with a plant "
                  f"that was not real time ({left['plant_overruns']} frames unexplained): no verdict from this run")
            continue
        assert left["mode_changes_after_active"] == 0, (left["mode_changes"], storm)
        assert v["checks"]["no_rt_throttling"], v["rt_throttling"]
        assert v["observer_frames"]["FORCE_CMD"] > 0.95 * SOAK_S * 1000
        # the plant is the reference: a run in which it did not keep time (beyond what a witnessed stall or
        # slowdown explains) gives no verdict, since late STATEs excuse the controller's departures from ACTIVE
        if v["checks"]["plant_real_time"]:
            return
        print(f"attempt {attempt}: the plant was not real time ({left['plant_overruns']} frames unexplained, "
              f"{left['plant_overrun_ratio'] * 100:.3f} %): no verdict from this run")
    pytest.fail(f"the plant was not real time in {ATTEMPTS} runs: {left['plant_overruns']} frames unexplained "
                f"{left['plant_overrun_events']}")
