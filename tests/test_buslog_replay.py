"""Bus logs (candump -L via python-can) and ``qcar-replay``: a bench run's traffic through the controller again."""

from __future__ import annotations

import itertools
import json
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest
from conftest import REPO

from can_db import Corner, E2EReceiver, E2EStatus, Kind, Mode, StateFrame, encode
from can_db.buslog import BusLog, log_channel_name

DBC = REPO / "can_db/qcar.dbc"
KA = REPO / "qcar_model/data/paper_Ka.toml"
KS = REPO / "qcar_model/data/paper_Ks.toml"


def test_a_bus_log_is_candump_and_python_can_reads_it_back(tmp_path: Path) -> None:
    path = tmp_path / "bus.log"
    log = BusLog(path, "vcan0")
    sent = [encode(StateFrame(0.001 * k, 0.0, 0.0, 0.0), Corner.FL, k % 16) for k in range(40)]
    for k, (fid, payload) in enumerate(sent):
        if k % 2:
            log.tx(fid, payload)
        else:
            log.rx(can.Message(timestamp=1e9 + k * 1e-3, arbitration_id=fid, data=payload, is_extended_id=False))
    assert log.close() == 0 and log.written == 40
    lines = path.read_text().splitlines()
    assert len(lines) == 40 and all(ln.startswith("(") and " vcan0 " in ln and "#" in ln for ln in lines)
    back = list(can.LogReader(str(path)))
    assert [(m.arbitration_id, bytes(m.data)) for m in back] == sent
    assert [m.is_rx for m in back[:4]] == [True, False, True, False]
    r = subprocess.run([sys.executable, "-m", "cantools", "decode", str(DBC)], input=path.read_text(),
                       capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.count("STATE_FL(") == 40, r.stdout[:500]


def test_a_full_log_queue_drops_and_counts_and_never_blocks(tmp_path: Path) -> None:
    log = BusLog(tmp_path / "bus.log", capacity=8)
    fid, payload = encode(StateFrame(0.0, 0.0, 0.0, 0.0), Corner.FL, 0)
    t = time.perf_counter()
    for _ in range(1000):
        log.tx(fid, payload)
    assert time.perf_counter() - t < 1.0  # appends only (a generous bound: 1000 appends take ~2 ms)
    dropped = log.close()
    assert dropped > 0 and log.written + dropped == 1000


def test_log_channel_names() -> None:
    assert log_channel_name("vcan0") == "vcan0" and log_channel_name("239.74.163.1") == "can0"
    assert log_channel_name(None) == "can0"


def replay(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "controller.replay", *argv], capture_output=True, text=True,
                          cwd=REPO)


def test_replay_refuses_bad_input_with_one_line(tmp_path: Path) -> None:
    empty = tmp_path / "empty.log"
    empty.write_text("")
    junk = tmp_path / "junk.log"
    junk.write_text("(1.0) can0 101#00\n")  # a frame, but no FORCE_CMD
    for argv, needle in (([str(tmp_path / "none.log"), "--gains", str(KA)], "no such file"),
                         ([str(empty), "--gains", str(KA)], "no frames"),
                         ([str(junk), "--gains", str(KA)], "FORCE_CMD"),
                         ([str(junk)], "--gains"),
                         ([str(junk), "--gains", str(KA), "--corner", "XX"], "corner")):
        r = replay(*argv)
        assert r.returncode == 2 and needle in r.stderr and len(r.stderr.strip().splitlines()) == 1, (argv, r.stderr)


@pytest.mark.tier2
def test_tier2_a_bench_run_logs_every_frame_and_its_replay_is_bit_for_bit(tmp_path: Path, netns: object) -> None:
    scenario = tmp_path / "short.toml"
    scenario.write_text((REPO / "plant_emulator/scenarios/iso_c_physical.toml").read_text()
                        .replace("duration = 10.0", "duration = 3.0"))
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "hil.cli", "--gains", str(KA), "--allow-uncertified", "--scenario",
                        str(scenario), "--out", str(out), "--json"], capture_output=True, text=True, cwd=REPO)
    assert r.returncode in (0, 3), r.stderr
    log = out / "bus.log"
    lines = log.read_text().splitlines()
    # cantools reads every line; every FORCE_CMD passes the E2E check in order
    d = subprocess.run([sys.executable, "-m", "cantools", "decode", str(DBC)], input="\n".join(lines) + "\n",
                       capture_output=True, text=True)
    assert d.returncode == 0
    assert sum(1 for ln in d.stdout.splitlines() if ln.startswith("(")) == len(lines), d.stdout[-500:]
    msgs = list(can.LogReader(str(log)))
    fid = Kind.FORCE_CMD.frame_id(Corner.FL)
    cmds = [m for m in msgs if m.arbitration_id == fid]
    rx = E2EReceiver([fid], t0=cmds[0].timestamp)
    statuses = [rx.check(fid, bytes(m.data), m.timestamp).status for m in cmds]
    assert len(cmds) > 3000 * 0.9 and statuses.count(E2EStatus.OK) == len(cmds), statuses[:5]
    kinds = {m.arbitration_id & ~0xF for m in msgs}
    assert {Kind.STATE, Kind.MASS, Kind.FORCE_CMD, Kind.CTRL_STATUS, Kind.CTRL_INFO, Kind.PLANT_STATUS} <= kinds
    # the same gains: bit for bit, apart from the documented timing exceptions (bounded)
    same = replay(str(log), "--json", "-o", str(tmp_path / "replayed.log"))
    assert same.returncode == 0, same.stderr
    res = json.loads(same.stdout)
    assert res["same_gains"] and res["cycles"] == len(cmds)
    assert res["differ"]["value"] == 0 and res["differ"]["counter"] == 0, res
    # the exceptions are bounded by what caused them: a decay difference needs a DEGRADED command, a mode
    # difference a mode change next to it (a host stall makes both; a quiet run has none)
    modes = [m.data[1] >> 4 for m in cmds]
    changes = sum(a != b for a, b in itertools.pairwise(modes))
    assert res["differ"]["decay"] <= modes.count(Mode.DEGRADED), res
    assert res["differ"]["mode"] <= 2 * changes, res
    assert res["identical"] == res["cycles"] - res["differ"]["decay"] - res["differ"]["mode"]
    back = list(can.LogReader(str(tmp_path / "replayed.log")))
    assert len(back) == len(cmds)
    assert sum(bytes(a.data) == bytes(b.data) for a, b in zip(back, cmds, strict=True)) == res["identical"]
    # other gains: other commands while ACTIVE
    other = replay(str(log), "--gains", str(KS), "--json")
    assert other.returncode == 0, other.stderr
    o = json.loads(other.stdout)
    active = sum(1 for m in cmds if (m.data[1] >> 4) == Mode.ACTIVE)  # the mode: byte 1's high nibble
    assert not o["same_gains"] and o["differ"]["value"] >= 0.9 * active, o
    # the plant open loop: the recorded commands through the physics give the run's metrics
    pr = subprocess.run([sys.executable, "-m", "plant_emulator.cli", "replay", str(log), "--scenario", str(scenario),
                         "--json"], capture_output=True, text=True, cwd=REPO)
    assert pr.returncode == 0, pr.stderr
    summary = json.loads((out / "plant-summary.json").read_text())
    live, again = summary["metrics"], json.loads(pr.stdout)["metrics"]
    # within 1 % of a valid run; a plant that overran more than 0.5 % of its frames (INVALID: a loaded host)
    # read late commands at late ticks, which no log records, so there only the gross shape is held
    tol = 0.01 if summary["overrun_ratio"] <= 0.005 else 0.10
    for k in ("rms_accel", "rms_stroke", "rms_tire", "rms_force"):
        assert again[k] == pytest.approx(live[k], rel=tol), (k, again[k], live[k], summary["overrun_ratio"])
