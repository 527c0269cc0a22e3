"""Tier 2: the full vehicle on the bus. The plant and four qcar-ctrl processes (one per corner, front and rear
gains differ) in a private namespace on CAN FD frames, scored against the offline loop; one corner's actuator
failing; a controller on the other framing told so in one line and never driving the car."""

from __future__ import annotations

import json
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO, NetNS

from qcar_model.fullcar import CORNERS

pytestmark = pytest.mark.tier2


def bench(netns: NetNS, env: dict[str, str], out: Path, *opts: str) -> tuple[subprocess.CompletedProcess[str], dict]:
    r = subprocess.run(netns.python("-m", "hil.cli", "--vehicle", "full", "--out", str(out), *opts),
                       capture_output=True, text=True, env=env, cwd=REPO, timeout=600)
    assert r.returncode in (0, 3), r.stderr[-3000:]
    return r, json.loads((out / "bench.json").read_text())


def test_tier2_four_controllers_in_lockstep_match_the_offline_loop(
        netns: NetNS, child_env: dict[str, str], tmp_path: Path) -> None:
    r, score = bench(netns, child_env, tmp_path / "out", "--scenario", "full_iso_c", "--duration", "3", "--lockstep")
    assert r.returncode == 0, r.stderr[-2000:]
    assert abs(score["bus_vs_offline_worst"]) < 0.005, score["bus_vs_offline"]  # only the frames' quantisation
    plant = json.loads((tmp_path / "out" / "plant-summary.json").read_text())
    assert plant["frames"]["transport"]["classic"] == 0 and plant["lockstep_missed"] == 0
    assert plant["frames"]["sent"]["STATE"] == 4 * 3000
    for c in CORNERS:
        modes = plant["corners"][c]["controller_modes"]
        # on the plant's clock (qcar-ctrl --lockstep) a slow host never makes a controller DEGRADED
        assert plant["corners"][c]["received_ok"] >= 3000 and modes[-1] == "ACTIVE" and set(modes) <= {"INIT", "ACTIVE"}
        stats = json.loads((tmp_path / "out" / f"ctrl-stats-{c}.json").read_text())
        assert stats["transport"]["fd"] == 0 and stats["rejected"] == 0
        assert [t["to"] for t in stats["transitions"] if t["to"] != "STOPPED"] == ["ACTIVE"], stats["transitions"]
    assert score["bus"]["FL_force_rms"] > score["bus"]["RL_force_rms"] > 50  # front and rear gains differ
    assert "heave_w_rms" in r.stdout and "timing per corner" in r.stdout


def test_tier2_one_corner_fails_while_the_others_stay_healthy(
        netns: NetNS, child_env: dict[str, str], tmp_path: Path) -> None:
    r, score = bench(netns, child_env, tmp_path / "out", "--scenario", "full_fl_fails", "--duration", "8",
                     "--lockstep")
    assert r.returncode == 0, r.stderr[-2000:]
    plant = json.loads((tmp_path / "out" / "plant-summary.json").read_text())
    assert [plant["corners"][c]["m_a_end"] for c in CORNERS] == [0.1, 1.0, 1.0, 1.0]
    assert abs(score["bus_vs_offline_worst"]) < 0.005
    b = score["bus"]
    assert b["FL_force_rms"] < 0.85 * b["FR_force_rms"]  # 5 s healthy, 3 s at a tenth
    # (no mode sequence here: in lock-step the STATEs come at the pace of the slowest answer, not every period,
    # so a controller may hold for a few ms by the wall clock; the real-time test below checks the modes)
    assert max(b[f"{c}_stroke_peak"] for c in CORNERS) < 1 and max(b[f"{c}_tyre_peak"] for c in CORNERS) < 1


def test_tier2_real_time_four_corners_at_500_hz(netns: NetNS, child_env: dict[str, str], tmp_path: Path) -> None:
    """Real time: five processes on this machine's CPUs; 500 Hz holds here (docs/full-vehicle.md gives 1 kHz's).

    Each controller starts INIT -> ACTIVE (its own transition list, complete), and every later departure from
    ACTIVE while the plant ran is judged as the soak judges them: beside the stall witness and the plant's own
    lateness (hil.fullbench.departures). A run on a host in a storm gives no verdict on them: once more.
    """
    for attempt in range(1, 4):  # INVALID (exit 3) on a host in a storm, or unexplained changes in one: again
        r, score = bench(netns, child_env, tmp_path / f"out{attempt}", "--scenario", "full_iso_c",
                         "--duration", "4", "--rate", "500")
        if r.returncode == 0:
            left = {c: score["timing"][c]["unexplained_changes"] for c in CORNERS}
            if not any(left.values()) or not (score["host"] or {}).get("storm") or attempt == 3:
                break
            print(f"attempt {attempt}: unexplained mode changes {left} on a host in a storm: no verdict")
    assert r.returncode == 0, r.stderr[-2000:]
    assert abs(score["bus_vs_offline_worst"]) <= 0.03, score["bus_vs_offline"]
    for c in CORNERS:
        t = score["timing"][c]
        assert t["first_mode_change"] == ["INIT", "ACTIVE"], (c, t["first_mode_change"])
        assert t["modes"][0] == "INIT" and "ACTIVE" in t["modes"] and t["answer_latency_us"]["count"] > 1000
        assert t["unexplained_changes"] == [], (c, t["unexplained_changes"], t["ctrl_gaps"], score["host"])


def test_tier2_a_classic_controller_on_the_fd_bus_says_why_and_stays_passive(
        netns: NetNS, child_env: dict[str, str], tmp_path: Path) -> None:
    bus = ["--interface", "udp_multicast", "--iface", "239.74.163.23", "--port", "43523"]
    ctrl = subprocess.Popen(netns.python("-m", "controller.cli", *bus, "--corner", "FL", "--gains",
                                         "qcar_model/data/full_front.toml", "--duration", "6"),
                            stderr=subprocess.PIPE, text=True, env=child_env, cwd=REPO)
    try:
        assert ctrl.stderr is not None
        log = []
        end = time.monotonic() + 120
        while time.monotonic() < end:
            line = ctrl.stderr.readline()
            log.append(line)
            if "ready:" in line or not line:
                break
        plant = subprocess.run(netns.python("-m", "plant_emulator.cli", "run", "--vehicle", "full", *bus,
                                            "--scenario", "full_iso_c", "--duration", "1.5", "--json", "--quiet"),
                               capture_output=True, text=True, env=child_env, cwd=REPO, timeout=300)
        assert plant.returncode == 0, plant.stderr
    finally:
        ctrl.terminate()
        rest = ctrl.communicate(timeout=60)[1]
    journal = "".join(log) + rest
    wrong = [ln for ln in journal.splitlines() if "arrived as CAN FD" in ln]
    assert len(wrong) == 1 and "start this peer with --can-fd" in wrong[0], journal[-2000:]
    summary = json.loads(plant.stdout)
    assert summary["corners"]["FL"]["received_ok"] == 0  # its classic commands never drive the FD plant
    assert summary["frames"]["transport"]["classic"] > 100
    assert summary["scores"]["FL_force_rms"] == 0.0


def test_the_blueprint_lays_four_corners_out_as_the_car() -> None:
    from telemetry.recorder import blueprint

    root = blueprint(["FL", "FR", "RL", "RR"]).root_container
    car = root.contents[0]
    assert car.name == "car (front on top)"
    assert [[c.name for c in row.contents] for row in car.contents] == [["FL", "FR"], ["RL", "RR"]]
    assert [t.name for t in root.contents[1:]] == ["FL", "FR", "RL", "RR"]  # every panel, a tab per corner
    assert type(blueprint(["FL"]).root_container).__name__ == "Vertical"  # the quarter car as before


def test_tier2_the_recording_holds_every_corner(netns: NetNS, child_env: dict[str, str], tmp_path: Path) -> None:
    from rrd import read_rrd

    out = tmp_path / "out"
    r, score = bench(netns, child_env, out, "--scenario", "full_iso_c", "--duration", "2", "--lockstep", "--record")
    assert r.returncode == 0, r.stderr[-2000:]
    rec = read_rrd(out / "run.rrd")
    plant = json.loads((out / "plant-summary.json").read_text())
    for c in CORNERS:
        stroke = rec.values[f"/{c}/plant/stroke_ratio"]
        assert 1500 <= len(stroke) <= 2000  # a row per frame (some may still be in flight at the end)
        assert np.sqrt(np.mean(stroke ** 2)) == pytest.approx(score["bus"][f"{c}_stroke_rms"], rel=0.05)
        assert len(rec.values[f"/{c}/ctrl/force"]) > 1000  # every corner's controller published too
        assert plant["telemetry"][c]["dropped_rows"]["truth"] == 0
    assert rec.properties["qcar"]["vehicle"] == "full"
