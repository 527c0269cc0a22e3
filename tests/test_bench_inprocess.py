"""`qcar-bench --in-process`: controller and plant in one process on the virtual bus (the no-namespace fallback)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from plant_emulator.hil import main


def test_bench_in_process_scores_a_short_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    sc = tmp_path / "short.toml"
    sc.write_text(Path("plant_emulator/scenarios/iso_c_physical.toml").read_text()
                  .replace("duration = 10.0", "duration = 3.0"))
    out = tmp_path / "out"
    assert main(["--gains", "qcar_model/data/paper_Ka.toml", "--scenario", str(sc), "--out", str(out),
                 "--in-process", "--rate", "500", "--json"]) == 0
    score = json.loads(capsys.readouterr().out)
    assert score["bus"].startswith("virtual")
    assert score["active_bus"]["samples"] == 1500
    assert score["accel_ratio_bus_vs_passive"] < 0.8 and score["constraints_ok"]
    assert abs(score["bus_vs_offline"]) < 0.15
    for name in ("bench.json", "plant-summary.json", "ctrl-stats.json"):
        assert (out / name).exists()
