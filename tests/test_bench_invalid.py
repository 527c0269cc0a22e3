"""qcar-bench refuses to score a run whose plant was not real time (the plant is the bench's reference)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import REPO, NetNS


@pytest.mark.tier2
def test_tier2_bench_marks_a_run_invalid_when_the_plant_overruns(netns: NetNS, child_env: dict[str, str],
                                                                 tmp_path: Path) -> None:
    sc = tmp_path / "short.toml"
    sc.write_text((REPO / "plant_emulator/scenarios/iso_c_physical.toml").read_text()
                  .replace("duration = 10.0", "duration = 3.0"))
    out = tmp_path / "out"
    # a plant that busy-waits 1.5 ms in every 1 ms frame: it must skip about a third of its frames
    r = subprocess.run(netns.python("-m", "hil.cli", "--gains", "qcar_model/data/paper_Ks.toml", "--scenario", str(sc),
                                    "--out", str(out), "--allow-uncertified", "--plant-opt=--slow-us=1500"),
                       capture_output=True, text=True, env=child_env, cwd=REPO, timeout=180)
    assert r.returncode == 3, r.stderr
    assert "INVALID" in r.stdout and "INVALID run" in r.stderr
    score = json.loads((out / "bench.json").read_text())
    assert score["valid"] is False and score["plant_overrun_ratio"] > 0.2


def test_the_bench_help_names_the_invalid_exit_code() -> None:
    r = subprocess.run([sys.executable, "-m", "hil.cli", "--help"], capture_output=True, text=True, cwd=REPO)
    assert "3 INVALID" in " ".join(r.stdout.split())
