"""Tier 2: the full vehicle on the bus. The plant and four qcar-ctrl processes (one per corner, front and rear
gains differ) in a private namespace on CAN FD frames, scored against the offline loop; one corner's actuator
failing; a controller on the other framing told so in one line and never driving the car."""

from __future__ import annotations

import json
import math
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


LAW = "qcar_model/data/full_vehicle_law.toml"


def test_tier2_the_vehicle_law_in_lockstep_matches_the_offline_loop(
        netns: NetNS, child_env: dict[str, str], tmp_path: Path) -> None:
    r, score = bench(netns, child_env, tmp_path / "out", "--scenario", "full_iso_c", "--duration", "3", "--lockstep",
                     "--vehicle-law", LAW)
    assert r.returncode == 0, r.stderr[-2000:]
    assert abs(score["bus_vs_offline_worst"]) < 0.005, score["bus_vs_offline"]
    assert score["bus"]["heave_w_rms"] < 0.85 * score["passive"]["heave_w_rms"]  # the law, not the corner designs
    for c in CORNERS:
        law = json.loads((tmp_path / "out" / f"ctrl-stats-{c}.json").read_text())["vehicle_law"]
        assert law["cycles"] > 2900 and law["changes"][0]["acting"], law  # it acted from the start ...
        assert all(not ch["acting"] for ch in law["changes"][1:]), law  # ... and let go only at the end


#: Listens for CTRL_HEALTH_FL on the bus and prints (monotonic time, vehicle, cross_stale) per frame, as JSON lines.
HEALTH_LISTENER = """
import json, sys, time
from can_db.bus import open_bus
from can_db.frames import decode
bus = open_bus(sys.argv[1], "udp_multicast", [0x1B0], port=int(sys.argv[2]))
end = time.monotonic() + float(sys.argv[3])
while time.monotonic() < end:
    m = bus.recv(0.1)
    if m is not None and m.arbitration_id == 0x1B0:
        h = decode(m.arbitration_id, bytes(m.data))[2]
        print(json.dumps([time.monotonic(), h.vehicle, h.cross_stale]), flush=True)
bus.shutdown()
"""


def test_tier2_a_killed_controller_sends_the_others_to_the_fallback(
        netns: NetNS, child_env: dict[str, str], tmp_path: Path) -> None:
    """Real time, 500 Hz: kill RR's controller mid-run; FL, FR and RL each say so in one journal line, flag it in
    CTRL_HEALTH and run the law's fallback (the law's cycles stop), within one E2E timeout; the car stays
    bounded. The detection time is measured against the kill on the same monotonic clock."""
    import os
    import signal

    group, port = "239.74.163.29", "43529"
    bus = ["--interface", "udp_multicast", "--iface", group, "--port", port]
    gains = {"FL": "full_front", "FR": "full_front", "RL": "full_rear", "RR": "full_rear"}
    ctrls = {c: subprocess.Popen(netns.python("-m", "controller.cli", *bus, "--corner", c, "--can-fd", "--rate", "500",
                                              "--gains", f"qcar_model/data/{gains[c]}.toml", "--vehicle-law", LAW,
                                              "--stats-json", str(tmp_path / f"{c}.json"), "--duration", "60"),
                                 stderr=subprocess.PIPE, text=True, env=child_env, cwd=REPO) for c in CORNERS}
    logs: dict[str, list[str]] = {c: [] for c in CORNERS}
    listener = None
    try:
        for c, p in ctrls.items():
            assert p.stderr is not None
            for line in p.stderr:
                logs[c].append(line)
                if "ready:" in line:
                    break
        listener = subprocess.Popen(netns.python("-c", HEALTH_LISTENER, group, port, "12"), stdout=subprocess.PIPE,
                                    text=True, env=child_env, cwd=REPO)
        plant = subprocess.Popen(netns.python("-m", "plant_emulator.cli", "run", "--vehicle", "full", *bus,
                                              "--scenario", "full_iso_c", "--rate", "500", "--duration", "6",
                                              "--json", "--quiet"),
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=child_env, cwd=REPO)
        time.sleep(4.0)
        killed_at = time.monotonic()
        os.kill(ctrls["RR"].pid, signal.SIGKILL)
        out, err = plant.communicate(timeout=300)
        assert plant.returncode == 0, err[-2000:]
    finally:
        for c, p in ctrls.items():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
            logs[c].append(p.communicate(timeout=60)[1])
        health = listener.communicate(timeout=60)[0] if listener is not None else ""
    summary = json.loads(out)
    for c in ("FL", "FR", "RL"):
        law = json.loads((tmp_path / f"{c}.json").read_text())["vehicle_law"]
        off = [ch for ch in law["changes"]
               if not ch["acting"] and "RR controller" in ch["reason"] and ch["t"] > killed_at - 0.01]
        assert off, law
        print(f"{c}: {law['fallbacks']} fallbacks in all: " + ", ".join(
            f"{ch['t'] - killed_at:+.3f} s {ch['reason'][:40]}" for ch in law["changes"] if not ch["acting"]))
        delay = off[0]["t"] - killed_at
        print(f"{c}: the fallback took over {delay * 1e3:.1f} ms after the kill")
        assert -0.01 <= delay < 0.1, (c, delay)  # one E2E timeout is 10 ms at 500 Hz; the rest is the host's
        journal = "".join(logs[c])
        assert journal.count("vehicle law off") >= 1 and "RR controller is silent" in journal, journal[-1500:]
    rows = [json.loads(ln) for ln in health.splitlines() if ln.strip()]
    before = [r for r in rows if r[0] < killed_at - 0.5]
    after = [r for r in rows if r[0] > killed_at + 0.1]
    assert before and all(r[1] and not r[2] for r in before[-20:]), before[-5:]  # the law acts, FL says so
    assert after and all(r[2] and not r[1] for r in after[:20]), after[:5]  # then cross_stale, within 0.1 s
    s = summary["scores"]
    assert max(s[f"{c}_stroke_peak"] for c in CORNERS) < 1.0 and math.isfinite(s["heave_w_rms"])


def test_tier2_the_compare_table_runs_the_law_on_the_bus_on_a_held_out_scenario_file(
        netns: NetNS, child_env: dict[str, str], tmp_path: Path) -> None:
    """``--compare LAW --scenario full_heldout_iso_c_70``: the offline table, then one lock-step bus run of the law on
    the held-out file, its weighted figures over passive beside the offline run's (only the frames' quantisation
    between them) and better than passive."""
    law = str(REPO / "qcar_model" / "data" / "full_vehicle_law.toml")
    r = subprocess.run(netns.python("-m", "hil.cli", "--vehicle", "full", "--out", str(tmp_path), "--compare", law,
                                    "--scenario", "full_heldout_iso_c_70", "--duration", "2", "--lockstep"),
                       capture_output=True, text=True, env=child_env, cwd=REPO)
    assert r.returncode == 0, r.stderr[-2000:]
    doc = json.loads((tmp_path / "compare.json").read_text())
    (run,) = doc["bus"]
    assert run["entry"] == law and run["scenario"] == "full_heldout_iso_c_70" and run["valid"]
    assert abs(run["bus_vs_offline_worst"]) < 0.005
    for ax, ratio in run["ratios"].items():
        assert ratio["bus"] == pytest.approx(ratio["offline"], rel=0.005) and ratio["bus"] < 1.0, ax
