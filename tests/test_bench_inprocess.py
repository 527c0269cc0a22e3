"""`qcar-bench --in-process`: controller and plant in one process on the virtual bus (the no-namespace fallback)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hil.cli import main


def test_bench_in_process_scores_a_short_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    sc = tmp_path / "short.toml"
    sc.write_text(Path("plant_emulator/scenarios/iso_c_physical.toml").read_text()
                  .replace("duration = 10.0", "duration = 3.0"))
    out = tmp_path / "out"
    assert main(["--gains", "qcar_model/data/paper_Ka.toml", "--scenario", str(sc), "--out", str(out),
                 "--in-process", "--allow-uncertified", "--rate", "100", "--json"]) == 0
    score = json.loads(capsys.readouterr().out)
    assert score["bus"].startswith("virtual")
    assert score["active_bus"]["samples"] == 300  # 3 s at 100 Hz: one process, one GIL for both loops
    assert score["accel_ratio_bus_vs_passive"] < 0.8 and score["constraints_ok"]
    assert abs(score["bus_vs_offline"]) < 0.15
    for name in ("bench.json", "plant-summary.json", "ctrl-stats.json"):
        assert (out / name).exists()


def test_bench_record_writes_a_recording_of_the_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("zenoh")
    rerun_chunk = pytest.importorskip("rerun.chunk")
    sc = tmp_path / "short.toml"
    sc.write_text(Path("plant_emulator/scenarios/paper_bump.toml").read_text().replace("duration = 5.0",
                                                                                       "duration = 2.0"))
    out = tmp_path / "out"
    # in-process: zenoh over TCP on 127.0.0.1 with scouting off, nothing else
    assert main(["--gains", "qcar_model/data/paper_Ka.toml", "--scenario", str(sc), "--out", str(out),
                 "--in-process", "--allow-uncertified", "--rate", "100", "--record", "--json"]) == 0
    json.loads(capsys.readouterr().out)
    rows = {}
    for chunk in rerun_chunk.RrdReader(str(out / "run.rrd")).stream():
        rows[str(chunk.entity_path)] = rows.get(str(chunk.entity_path), 0) + chunk.num_rows
    assert rows.get("/FL/plant/accel") == 200  # 2 s at 100 Hz
    assert rows.get("/FL/ctrl/force", 0) > 100
