"""Tier 3, in the VM (tests/vm/run-vcan.sh): qcar-ctrl and qcar-plant over a real SocketCAN vcan0.

can-utils are the independent peers: ``candump -L`` captures the traffic,
``cantools decode`` (an independent decoder) reads it back, cantools' own Profile-2
CRC checks every force frame, ``cansend`` injects a corrupted frame and a frame with
a bad counter, and ``ip link set vcan0 down/up`` takes the bus away mid-run.
Python is slow in the VM, so the loops run at 50 Hz (``QCAR_VM_RATE``) and readiness
timeouts are long.

The plant runs ``--lockstep``; the controller runs as deployed, on its own 50 Hz clock.
Under qemu's software emulation a real-time plant cannot keep up whenever the guest is
busy: in one run its state frames came 0.08, 0.13, 0.17, 0.22, 0.30, 0.40, 0.53, 0.74 s
apart (catching up the missed physics took longer than the time it covered), and in
another the stale commands made the active car worse than passive (0.853 against
0.648 m/s^2). In lock-step the plant waits for each answer, so guest stalls cost wall time,
not control quality. docs/architecture.md: the VM is "for function, not timing"; real-time closed
loops are the host tier-2 tests' job (1 kHz, separate processes).
Skips where there is no vcan0 (everywhere but the VM).
"""

from __future__ import annotations

import collections
import itertools
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from can_db import Corner, Kind, Mode, StateFrame, decode, encode
from hil.procs import wait_line

IFACE = os.environ.get("QCAR_VCAN", "vcan0")
# 100 Hz was tried with a real-time plant: the emulator needs ~7 ms per frame under qemu's software
# emulation and fell behind (60 % of its frames skipped). At 50 Hz the paper's K_a still beats
# passive by far offline (0.355 against 0.648 m/s^2 on this scenario).
RATE = os.environ.get("QCAR_VM_RATE", "50")
READY_TIMEOUT = float(os.environ.get("QCAR_VM_READY_TIMEOUT", "600"))
DURATION = 40.0
# The physics at 1 kHz, not the default 10 kHz (200 RK4 steps per 20 ms frame): in the guest the
# default made each lock-step step take ~77 ms, longer than DEGRADED_AFTER_PERIODS, and the
# controller spent the run flapping ACTIVE <-> DEGRADED (226 transitions). At 50 Hz frames 1 kHz
# is within ~1e-6 of 10 kHz (even 500 Hz is: tests/test_plant_physics.py).
SCENARIO = f"""
[scenario]
name = "vm-vcan"
duration = {DURATION}
period = {1.0 / float(RATE)}
substeps = 20
seed = 0
[road]
kind = "iso"
grade = "C"
convention = "physical"
[masses]
kind = "paper"
[delay]
kind = "paper"
[fault]
kind = "constant"
m_a = 0.3
[actuator]
cmd_timeout = 0.1
"""


def _vcan_reason() -> str | None:
    import socket

    if not hasattr(socket, "AF_CAN"):
        return "no AF_CAN in this Python"
    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError as exc:
        return f"kernel has no CAN sockets: {exc}"
    try:
        s.bind((IFACE,))
    except OSError as exc:
        return f"no {IFACE}: {exc}"
    finally:
        s.close()
    for tool in ("candump", "cansend", "ip"):
        if shutil.which(tool) is None:
            return f"{tool} not found (apt-get install can-utils iproute2)"
    return None


# QCAR_REQUIRE_VCAN=1 (set by tests/vm/inside.sh): fail instead of skipping when vcan0 is missing
_SKIP = _vcan_reason() is not None and os.environ.get("QCAR_REQUIRE_VCAN") != "1"
pytestmark = [pytest.mark.socketcan, pytest.mark.skipif(_SKIP, reason=str(_vcan_reason()))]


def log_dir(tmp_path: Path) -> Path:
    d = Path(os.environ.get("QCAR_VM_LOGDIR", str(tmp_path)))
    d.mkdir(parents=True, exist_ok=True)
    return d


def candump_frames(path: Path) -> list[tuple[float, int, bytes]]:
    return candump_frames_text(path.read_text())


class Tail:
    """The frames a growing candump log gained since the last call (the guest is slow:
    re-reading and decoding the whole log at every poll starved the plant)."""

    def __init__(self, path: Path) -> None:
        self.path, self.pos, self.rest = path, 0, ""

    def new(self) -> list[tuple[float, int, bytes]]:
        with self.path.open() as f:
            f.seek(self.pos)
            text = self.rest + f.read()
            self.pos = f.tell()
        done, _, self.rest = text.rpartition("\n")
        return candump_frames_text(done)


def candump_frames_text(text: str) -> list[tuple[float, int, bytes]]:
    out = []
    for line in text.splitlines():
        parts = line.split()
        if len(parts) != 3 or "#" not in parts[2]:
            continue
        fid, data = parts[2].split("#", 1)
        out.append((float(parts[0].strip("()")), int(fid, 16), bytes.fromhex(data)))
    return out


def send_out_of_sequence(sid: int) -> bytes:
    """``cansend`` a STATE frame (valid CRC, zero state) with the counter of the newest state.

    The receiver's expected counter moves with every state the plant sends, and any counter
    is the right one 1 time in 16: read from the capture and sent by a fresh ``cansend``
    (+8, as this test first did), the frame was a coin toss. Here the counter is taken from a
    raw socket the moment a state crosses the bus, and a ``cansend`` already waiting in a
    shell only has to be exec'd. The frame is then a repeat (REPEATED) if no state crossed
    in between and out of sequence (WRONG_SEQUENCE) if up to 14 did; only 15 would make it
    right, over 0.5 s in lock-step here (3 were seen). The test checks it in the capture.
    """
    import socket
    import struct

    payloads = {c: encode(StateFrame(0.0, 0.0, 0.0, 0.0), Corner.FL, c)[1] for c in range(16)}
    sender = subprocess.Popen(["sh", "-c", f'read f && exec cansend {IFACE} "$f"'], stdin=subprocess.PIPE, text=True)
    assert sender.stdin is not None
    with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as s:
        s.setsockopt(socket.SOL_CAN_RAW, socket.CAN_RAW_FILTER, struct.pack("=II", sid, socket.CAN_SFF_MASK))
        s.bind((IFACE,))
        s.settimeout(60.0)
        frame = s.recv(16)
        s.setblocking(False)
        try:  # take the newest, should more have queued
            while True:
                frame = s.recv(16)
        except BlockingIOError:
            pass
        dlc = frame[4]
        payload = payloads[frame[8:8 + dlc][1] & 0x0F]
        sender.stdin.write(f"{sid:03X}#{payload.hex().upper()}\n")
        sender.stdin.close()
    assert sender.wait(timeout=120) == 0
    return payload


def mode_at(transitions: list[tuple[str, float]], t: float) -> str | None:
    """The controller's mode at monotonic time t, from its (to, t) transitions."""
    before = [mo for mo, tt in transitions if tt <= t]
    return before[-1] if before else None


def wait_for(pred: Any, timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return
        time.sleep(0.5)
    raise AssertionError(f"timed out waiting for {what}")


def test_vm_closed_loop_over_vcan_with_candump_cansend_and_link_flap(tmp_path: Path) -> None:
    import cantools
    from cantools.autosar.end_to_end import compute_profile2_crc

    logs = log_dir(tmp_path)
    sc = logs / "vm-scenario.toml"
    sc.write_text(SCENARIO)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    procs: list[subprocess.Popen[Any]] = []
    fid = Kind.FORCE_CMD.frame_id(Corner.FL)
    sid = Kind.STATE.frame_id(Corner.FL)
    cid = Kind.CTRL_STATUS.frame_id(Corner.FL)
    dumps = [logs / "candump-1.log", logs / "candump-2.log"]

    def candump(path: Path) -> subprocess.Popen[Any]:
        p = subprocess.Popen(["candump", "-L", IFACE], stdout=path.open("w"), stderr=subprocess.DEVNULL)
        procs.append(p)
        return p

    def ctrl_status() -> Any:
        """The newest CTRL_STATUS frame in the capture."""
        return decode(cid, [d for _, i, d in candump_frames(dumps[0]) if i == cid][-1])[2]

    ctrl_log: list[str] = []
    t_phase: dict[str, float] = {}
    try:
        dump1 = candump(dumps[0])
        ctrl = subprocess.Popen([sys.executable, "-m", "controller.cli", "--interface", "socketcan", "--iface", IFACE,
                                 "--gains", "qcar_model/data/paper_Ka.toml", "--allow-uncertified", "--rate", RATE,
                                 "--stats-json", str(logs / "ctrl-stats.json")],
                                stderr=subprocess.PIPE, text=True, env=env)
        procs.append(ctrl)
        wait_line(ctrl, "stderr", "ready:", READY_TIMEOUT, ctrl_log)
        # numpy's kernel: numba's cache is for the host's CPU; the guest's emulated one would compile it again
        plant = subprocess.Popen([sys.executable, "-m", "plant_emulator.cli", "run", "--interface", "socketcan",
                                  "--iface", IFACE, "--scenario", str(sc), "--lockstep", "--json", "--quiet",
                                  "--kernel", "frame"],
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        procs.append(plant)
        # the controller answers in ACTIVE (the plant takes a while to import numpy in the VM)
        tail = Tail(dumps[0])
        wait_for(lambda: any(i == fid and decode(i, d)[2].mode is Mode.ACTIVE  # type: ignore[union-attr]
                             for _, i, d in tail.new()), READY_TIMEOUT, "ACTIVE force frames")
        t_phase["active"] = time.time()
        time.sleep(4.0)
        before = ctrl_status().rejected
        bad = bytearray(encode(StateFrame(0.0, 0.0, 0.0, 0.0), Corner.FL, 0)[1])
        bad[0] ^= 0xFF  # corrupted CRC
        subprocess.run(["cansend", IFACE, f"{sid:03X}#{bytes(bad).hex().upper()}"], check=True)
        time.sleep(0.3)
        injected = send_out_of_sequence(sid)
        t_phase["injected"] = time.time()
        time.sleep(3.0)
        after = ctrl_status().rejected
        # link down, then up: FAILSAFE, then ACTIVE again; nobody crashes. The times are taken
        # before each `ip` command: in the VM one can take over 0.5 s to return, and the link
        # is already down (and the controller already in FAILSAFE) before it does.
        t_phase["down"], mono_down = time.time(), time.monotonic()
        subprocess.run(["ip", "link", "set", IFACE, "down"], check=True)
        time.sleep(3.0)
        t_phase["up"], mono_up = time.time(), time.monotonic()
        subprocess.run(["ip", "link", "set", IFACE, "up"], check=True)
        mono_up_done = time.monotonic()
        if dump1.poll() is None:  # candump may or may not survive the link going down
            dump1.send_signal(signal.SIGINT)
        candump(dumps[1])
        out, plant_err = plant.communicate(timeout=READY_TIMEOUT)
        assert plant.returncode == 0, plant_err
        summary = json.loads(out)
        (logs / "plant-summary.json").write_text(out)
        time.sleep(0.5)
        ctrl.send_signal(signal.SIGTERM)
        _, rest = ctrl.communicate(timeout=60)
        ctrl_log.append(rest)
        assert ctrl.returncode == 0, "".join(ctrl_log)
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
                try:
                    p.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    p.kill()
        (logs / "ctrl.log").write_text("".join(ctrl_log))
    stats = json.loads((logs / "ctrl-stats.json").read_text())
    text = "".join(ctrl_log)
    assert "Traceback" not in text and "Traceback" not in plant_err

    from plant_emulator.offline import Passive, Pdc, simulate
    from plant_emulator.scenario import load_scenario
    from qcar_model.gainsfile import load_gains

    setup = replace(load_scenario(sc).setup, kernel="frame")  # numpy in the guest (see the plant's --kernel)
    passive = simulate(setup, Passive(1))[0].lane(0)["rms_accel"]
    offline = simulate(setup, Pdc.from_files([load_gains("qcar_model/data/paper_Ka.toml")]))[0].lane(0)["rms_accel"]
    m = summary["metrics"]
    modes = [(tr["to"], tr["t"]) for tr in stats["transitions"]]
    stats_out: dict[str, Any] = {
        "phases": t_phase, "mono": {"down": mono_down, "up": mono_up, "up_done": mono_up_done},
        "rms_accel": {"bus": m["rms_accel"], "offline": offline, "passive": passive},
        "sim_s": summary["sim_s"], "wall_s": summary["wall_s"], "lockstep_missed": summary["lockstep_missed"],
        "plant": summary["frames"], "ctrl_rejected": stats["rejected"], "ctrl_rx_counts": stats["rx_counts"],
        "transitions": stats["transitions"]}
    (logs / "vm-frame-stats.json").write_text(json.dumps(stats_out, indent=1))  # diagnostics even if a check fails

    # 1. the loop closed over real vcan, long enough, and helped
    assert summary["sim_s"] >= 20.0 and summary["wall_s"] >= 20.0
    assert m["rms_accel"] < passive, (m["rms_accel"], offline, passive)
    # 2. rejections are visible in the controller's status frames. The out-of-sequence frame is one
    # of them unless it came more than the STATE timeout (5 periods) after the last state: the E2E
    # rule then re-synchronises on it (accepted by design). One CI run here: 138 ms after, as the
    # exec of the waiting cansend took that long in the guest, with the timeout at 100 ms.
    timed = [(t, d) for t, i, d in candump_frames(dumps[0]) if i == sid]
    states = [d for _, d in timed]
    # the last frame with its payload: the plant's very first state is the zero state too, and with a
    # counter of 0 it equals the injected frame byte for byte (seen once in CI: the first match was
    # taken, its "previous state" was the capture's last and the gap came out at -8.8 s)
    k = len(states) - 1 - states[::-1].index(injected)
    assert k > 0, "the injected frame is not in the capture"
    crossed = (states[k - 1][1] - injected[1]) & 0x0F  # states between the socket read and the injection
    gap = timed[k][0] - timed[k - 1][0]
    stats_out["states_crossed_before_injection"] = crossed
    stats_out["injection_after_last_state_s"] = gap
    resync = gap > 5.0 / float(RATE)
    assert after >= before + (1 if resync else 2), (before, after, gap)
    if not resync:
        assert crossed != 15, crossed  # its counter really was wrong when it arrived
    # 3. link flap: FAILSAFE by the time the link has been down 3 s (the controller may already have
    # been there from a guest stall), then ACTIVE again; times are the controller's monotonic clock
    assert mode_at(modes, mono_up) == "FAILSAFE", (mono_down, mono_up, modes)
    assert any(mo == "ACTIVE" and mono_up < t < mono_up_done + 30 for mo, t in modes), (mono_up, modes)
    # 4. an independent decoder reads the captured traffic; every force frame's CRC and counter check out
    db = cantools.database.load_file("can_db/qcar.dbc")
    seen: dict[tuple[float, int, bytes], None] = {}
    for k, path in enumerate(dumps):
        dec = subprocess.run(["cantools", "decode", "can_db/qcar.dbc"], stdin=path.open(), capture_output=True,
                             text=True, timeout=600, env=env)
        assert dec.returncode == 0, dec.stderr
        frames = candump_frames(path)
        decoded = dec.stdout.count("FORCE_CMD_FL(")
        assert decoded == sum(1 for _, i, _ in frames if i == fid) > 0
        stats_out[f"capture_{k + 1}"] = {"frames_per_id": dict(collections.Counter(f"0x{i:03X}" for _, i, _ in frames)),
                                         "force_frames_decoded": decoded}
        seen.update(dict.fromkeys(frames))
    force = sorted((t, d) for t, i, d in seen if i == fid)
    id_list = [int(b, 16) for b in db.get_message_by_frame_id(fid).dbc.attributes["E2E_DataIDList"].value.split()]
    assert all(d[0] == compute_profile2_crc(d, id_list[d[1] & 0x0F]) for _, d in force)
    # the controller's alive counter steps by one between consecutive frames, except across the link flap
    for lo, hi in ((0.0, t_phase["down"]), (t_phase["up"] + 1.0, float("inf"))):
        seg = [d for t, d in force if lo <= t < hi]
        steps = collections.Counter(((b[1] & 0x0F) - (a[1] & 0x0F)) % 16 for a, b in itertools.pairwise(seg))
        assert len(seg) > 100 and set(steps) == {1}, steps
    stats_out["force_frames_crc_checked"] = len(force)
    (logs / "vm-frame-stats.json").write_text(json.dumps(stats_out, indent=1))
