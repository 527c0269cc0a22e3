"""Tier 2: ``qcar-plant`` as its own OS process on udp_multicast against a small responder."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import NetNS

from can_db import Corner, Kind
from plant_emulator.offline import simulate
from plant_emulator.scenario import load_scenario

RESPONDER = str(Path(__file__).parent / "peers" / "plant_responder.py")
pytestmark = pytest.mark.tier2

SCENARIO = """
[scenario]
name = "bus-test"
duration = 3.0
[road]
kind = "sine"
[masses]
kind = "paper"
[delay]
kind = "constant"
d = 0.005
[fault]
kind = "constant"
m_a = 0.5
[actuator]
cmd_timeout = 0.02
"""


def run_pair(netns: NetNS, env: dict[str, str], scenario: Path, port: int, answer_for: float,
             *plant_args: str) -> tuple[dict[str, Any], dict[str, Any]]:
    bus = ["--group", "239.74.163.9", "--port", str(port)]
    resp = subprocess.Popen(netns.python(RESPONDER, *bus, "--answer-for", str(answer_for), "--listen", "60"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        assert resp.stdout is not None
        assert "ready" in resp.stdout.readline()
        plant = subprocess.run(
            netns.python("-m", "plant_emulator.cli", "run", "--interface", "udp_multicast", "--iface", bus[1],
                         "--port", str(port), "--scenario", str(scenario), "--json", "--quiet", *plant_args),
            capture_output=True, text=True, timeout=120, env=env)
        assert plant.returncode == 0, plant.stderr
        out, err = resp.communicate(timeout=60)
    finally:
        if resp.poll() is None:
            resp.kill()
    assert resp.returncode == 0, err
    return json.loads(plant.stdout), json.loads(out.strip().splitlines()[-1])


def rate(times: list[float]) -> float:
    return (len(times) - 1) / (times[-1] - times[0])


def test_tier2_plant_frame_rates_e2e_status_and_command_timeout(netns: NetNS, child_env: dict[str, str],
                                                               tmp_path: Path) -> None:
    sc = tmp_path / "bus.toml"
    sc.write_text(SCENARIO)
    plant, resp = run_pair(netns, child_env, sc, 43310, 1.5)
    # the DBC periods (1 ms, 10 ms, 10 ms), counted, not timed: one STATE a tick, every tick run or counted as
    # skipped, MASS and PLANT_STATUS every tenth tick run, and every frame sent seen on the bus (the rates measured
    # here are printed; how exactly the plant keeps time is bench/bench_plant.py's, beside the stall witness)
    rates = {k: rate(v) for k, v in resp["arrivals"].items()}
    diag = f"rates {rates}, plant overruns {plant['overruns']}, wake late {plant['wake_late_us']}"
    sent, ticks = plant["frames"]["sent"], plant["ticks"]
    assert ticks + plant["overruns"] == 3001 and sent["STATE"] == ticks, diag  # 3 s at 1 kHz: ticks 0..3000
    for kind in ("MASS", "PLANT_STATUS"):
        assert 301 - plant["overruns"] <= sent[kind] <= 301, (kind, diag)
    for kind in ("STATE", "MASS", "PLANT_STATUS"):
        assert len(resp["arrivals"][kind]) == sent[kind], (kind, diag)
    # each overrun is listed with the frames it skipped (the soak judges them one by one)
    assert sum(n for _, _, n in plant["overrun_events"]) == plant["overruns"]
    assert all(a < b for a, b, _ in plant["overrun_events"]) and plant["overrun_events_dropped"] == 0
    # every plant frame passed qcar's E2E receiver and, apart from it, autosar-e2e's CRC check and a counter that
    # steps by one (tests/peers/plant_responder.py IndependentCheck)
    for counts in resp["counts"].values():
        assert set(counts) == {"ok"}, counts
    for kind, fid in ((k, str(k.frame_id(Corner.FL))) for k in (Kind.STATE, Kind.MASS, Kind.PLANT_STATUS)):
        ind = resp["independent"][fid]
        assert ind == {"crc_ok": len(resp["arrivals"][kind.name]), "crc_bad": 0, "counter_jumps": 0}, (kind, ind)
    # every answer reached the actuator (1.5 s of answers, fewer by the states a host stall made the plant skip)
    assert plant["frames"]["received_ok"] == resp["answered"] > 500, diag
    assert plant["frames"]["rejected"] == {}
    # plant status: m_a and d as in the scenario; applied = m_a * command while answered
    st = resp["status"]
    live = [s for s in st if 0.1 < s["t"] < 1.4]
    dead = [s for s in st if s["t"] > 1.5 + 0.1]
    assert live and dead
    assert all(s["m_a"] == 0.5 and s["d"] == pytest.approx(0.005, abs=1e-5) for s in st)
    assert all(s["applied"] == 200.0 and not s["timeout"] and s["age"] < 0.02 for s in live)
    # after the responder falls silent: command timeout -> zero applied force, flagged
    assert all(s["applied"] == 0.0 and s["timeout"] for s in dead)
    assert plant["cmd_timeouts"] >= 1 and plant["cmd_age_max_s"] > 1.0
    assert plant["metrics"]["samples"] == 3000


@dataclass
class ConstantForce:
    force: float
    lanes: int = 1

    def forces(self, t: float, x: np.ndarray, ms: float, mu: float) -> np.ndarray:
        return np.full(self.lanes, self.force)


def test_tier2_plant_lockstep_is_deterministic_and_equals_the_offline_run(netns: NetNS, child_env: dict[str, str],
                                                                        tmp_path: Path) -> None:
    sc = tmp_path / "bus.toml"
    sc.write_text(SCENARIO)
    a, _ = run_pair(netns, child_env, sc, 43311, 600.0, "--lockstep")
    b, _ = run_pair(netns, child_env, sc, 43312, 600.0, "--lockstep")
    assert a["lockstep_missed"] == 0
    assert a["metrics"] == b["metrics"]
    offline, _ = simulate(load_scenario(sc).setup, ConstantForce(400.0))
    ref = offline.lane(0)
    for key in ("rms_accel", "rms_stroke", "rms_tire", "rms_force", "peak_accel"):
        assert a["metrics"][key] == pytest.approx(ref[key], rel=1e-9), key
    assert a["sim_s"] == 3.0
    print(f"lock-step 3 s simulated in {a['wall_s']:.2f} s wall", file=sys.stderr)
