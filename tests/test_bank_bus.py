"""Tier 2: the design bank on the bus. qcar-ctrl with the shipped bank and qcar-plant as separate processes,
the actuator recovering from m_a = 0.1 to 1 (the hard transition): CTRL_HEALTH carries the members and the
supervisor's drop, the journal has one line per switch, and the run matches the offline one (the service's
own controller in the loop) within 3 %."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import can
import pytest
from conftest import REPO, NetNS

from can_db import Corner, Kind, decode

pytestmark = pytest.mark.tier2


def test_tier2_bank_on_the_bus_recovery_trips_the_supervisor_and_matches_offline(
        netns: NetNS, child_env: dict[str, str], tmp_path: Path) -> None:
    out = tmp_path / "out"
    attempts = []
    for _ in range(2):  # a run on a host in a storm is INVALID (exit 3): once more, as the demo does
        r = subprocess.run(netns.python("-m", "hil.cli", "--gains", "qcar_model/data/bank_default.toml",
                                        "--scenario", "health_step_0.1_to_1_iso_d", "--out", str(out)),
                           capture_output=True, text=True, env=child_env, cwd=REPO, timeout=300)
        attempts.append(r)
        if r.returncode != 3:
            break
    assert r.returncode == 0, r.stderr[-2000:]
    score = json.loads((out / "bench.json").read_text())
    assert abs(score["bus_vs_offline"]) <= 0.03, score["bus_vs_offline"]
    assert score["constraints_ok"]
    stats = json.loads((out / "ctrl-stats.json").read_text())
    bank = stats["bank"]
    assert bank["members"] == 14 and bank["supervisor_trips"] >= 1 and bank["active"] == 13
    changes = bank["changes"]
    assert changes[0]["from"] == -1 and changes[0]["to"] <= 4  # from safe, once settled, to a low member
    trip = next(c for c in changes if c["to"] == -1)
    assert trip["from"] <= 1 and "reach" in trip["reason"]
    journal = (out / "ctrl.log").read_text().splitlines()
    assert sum(line.split(": ", 1)[-1].startswith("bank: ") for line in journal) == len(changes)
    members, t_start, t_trip = [], None, None
    health_id, state_id = Kind.CTRL_HEALTH.frame_id(Corner.FL), Kind.STATE.frame_id(Corner.FL)
    for m in can.LogReader(str(out / "bus.log")):
        if m.arbitration_id == state_id and t_start is None:
            t_start = m.timestamp  # the plant's first state: its t = 0
        if m.arbitration_id == health_id:
            _, _, h = decode(m.arbitration_id, bytes(m.data))
            assert h.bank
            members.append(h.member)
            if h.supervisor and t_trip is None:
                t_trip = m.timestamp
    assert t_start is not None and t_trip is not None and 15 in members and 13 in members and min(members) <= 1
    assert 4.95 < t_trip - t_start < 5.45, t_trip - t_start  # the recovery at 5 s; CTRL_HEALTH every 20 ms
    # the report shows the members over time
    r = subprocess.run(netns.python("-m", "hil.report", str(out), "--html", str(out / "report.html")),
                       capture_output=True, text=True, env=child_env, cwd=REPO, timeout=300)
    assert r.returncode == 0, r.stderr
    png = out / "report-bank.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    assert "Design bank: members over time" in (out / "report.html").read_text()
