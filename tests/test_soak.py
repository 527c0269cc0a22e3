"""Tier 2, 3 minutes: qcar-ctrl as deployed against qcar-plant under a CPU hog, judged from the bus beside a witness.

Two busy SCHED_OTHER processes are pinned to the CPUs for the whole run; the
SCHED_FIFO controller and plant must be immune to them. An independent observer on
the bus counts FORCE_CMD gaps, mode changes and plant command timeouts; a stall
witness per CPU (SCHED_FIFO 90) says which of them the machine itself explains
(:mod:`hil.soak`). The table is printed whatever the outcome (``pytest -s`` shows it).

Asserted: no unexplained plant command timeout and no unexplained FORCE_CMD gap over
10 ms, a real-time plant, no RT throttling. **Not asserted:** mode changes after ACTIVE.
Short ACTIVE -> DEGRADED -> ACTIVE blips (about 5 ms, 0-2 per 3 minutes here, when the
plant woke 2.5-7 ms late with no stall on the witness) are still open; they are printed
and counted here, not hidden.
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
def test_tier2_soak_under_a_cpu_hog_has_no_unexplained_command_timeout_or_gap(
        netns: NetNS, child_env: dict[str, str], theorem2_gains: Path, tmp_path: Path) -> None:
    cfg = SoakConfig(gains=str(theorem2_gains), duration=SOAK_S, hog=True, prefix=netns.cmd(), env=child_env,
                     group="239.74.163.42", port=43642)
    v = run_soak(cfg, tmp_path / "soak", progress=print)
    print(format_verdict(v))
    left = v["unexcused"]
    assert v["raw"]["plant_overrun_ratio"] <= 0.005, "the plant was not real time: the run proves nothing"
    assert left["plant_cmd_timeouts"] == 0, left["timeouts"]
    print(f"mode changes after ACTIVE not explained by the witness (not asserted): {left['mode_changes']}")
    assert left["gaps_over_10ms"] == 0, left["gaps"]
    assert v["checks"]["no_rt_throttling"], v["rt_throttling"]
    assert v["observer_frames"]["FORCE_CMD"] > 0.95 * SOAK_S * 1000
