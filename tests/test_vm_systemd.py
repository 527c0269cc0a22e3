"""Tier 3 with systemd as init (tests/vm/run-systemd.sh): qcar-ctrl@FL as an operator deploys it.

The unit is the one ``qcar-ctrl --print-unit`` writes, from a plain (non-editable)
install in its own venv (``QCAR_DEPLOY_VENV``), started by systemd against
``qcar-plant`` on a real SocketCAN vcan0, with ``candump -L`` as the independent
observer. Shown, with figures written to ``vm-systemd-figures.json``:

* ``systemctl start`` returns once READY=1 came (start-to-READY time), active/running;
* the loop thread runs SCHED_FIFO 50 under the unit (``/proc/PID/task/*/stat``), every
  other thread of the service SCHED_FIFO 49, with only CAP_SYS_NICE and CAP_IPC_LOCK;
* ``systemctl reload`` switches gains (CTRL_INFO carries the new hash);
* a plant that stops answering makes the controller FAILSAFE, and
  ``journalctl -p warning`` shows it;
* ``kill -STOP`` of the main PID: the watchdog kills and restarts it (restart time),
  the plant flags its command timeout meanwhile, ACTIVE again after;
* ``systemctl stop``: exit 0, the last FORCE_CMD is zero force, STOPPED;
* a bad gains file: exit 2 and no restart loop;
* ``systemd-analyze security`` of the loaded unit.

Skips where PID 1 is not systemd or there is no vcan0 (everywhere but that VM).
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_vm_vcan import IFACE, RATE, SCENARIO, Tail, _vcan_reason, log_dir

from can_db import Corner, Kind, Mode, decode
from can_db.frames import CtrlInfo, ForceCommand, PlantStatus
from qcar_model.gainsfile import load_gains
from qcar_rt.rtsetup import thread_policies

REPO = Path(__file__).resolve().parents[1]
UNIT = "qcar-ctrl@FL.service"
ETC = Path("/etc/qcar")
RUN_UNIT = Path("/run/systemd/system/qcar-ctrl@.service")
KS = REPO / "qcar_model/data/paper_Ks.toml"
KA = REPO / "qcar_model/data/paper_Ka.toml"


def _reason() -> str | None:
    try:
        if Path("/proc/1/comm").read_text().strip() != "systemd":
            return "PID 1 is not systemd"
    except OSError as exc:
        return f"cannot read /proc/1/comm: {exc}"
    if not os.environ.get("QCAR_DEPLOY_VENV"):
        return "QCAR_DEPLOY_VENV (a plain install of qcar) is not set"
    return _vcan_reason()


_SKIP = _reason() is not None and os.environ.get("QCAR_REQUIRE_SYSTEMD") != "1"
pytestmark = [pytest.mark.socketcan, pytest.mark.skipif(_SKIP, reason=str(_reason()))]


def run(*argv: str, check: bool = True, timeout: float = 300.0) -> subprocess.CompletedProcess[str]:
    r = subprocess.run(list(argv), capture_output=True, text=True, timeout=timeout)
    if check:
        assert r.returncode == 0, f"{' '.join(argv)}: exit {r.returncode}\n{r.stdout}\n{r.stderr}"
    return r


def show(prop: str) -> str:
    return run("systemctl", "show", "-p", prop, "--value", UNIT).stdout.strip()


def wait_until(pred: object, timeout: float, what: str, step: float = 0.25) -> float:
    """Seconds until ``pred()`` held."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if pred():  # type: ignore[operator]
            return time.monotonic() - t0
        time.sleep(step)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


class Frames:
    """The candump capture, decoded as it grows."""

    def __init__(self, path: Path) -> None:
        self.tail = Tail(path)
        self.all: list[tuple[float, Kind, object]] = []
        self.ids = {k.frame_id(Corner.FL): k for k in Kind}

    def poll(self) -> list[tuple[float, Kind, object]]:
        new = []
        for t, fid, data in self.tail.new():
            kind = self.ids.get(fid)
            if kind is None:
                continue
            try:
                _, _, v = decode(fid, data)
            except ValueError:
                continue
            new.append((t, kind, v))
        self.all += new
        return new

    def seen(self, pred: object, since: int = 0) -> bool:
        self.poll()
        return any(pred(v) for _, _, v in self.all[since:])  # type: ignore[operator]


def test_systemd_runs_the_hardened_unit_reloads_restarts_on_watchdog_and_stops_clean(tmp_path: Path) -> None:
    logdir = log_dir(tmp_path)
    figures: dict[str, object] = {}
    deploy = Path(os.environ["QCAR_DEPLOY_VENV"])
    exe = deploy / "bin" / "qcar-ctrl"
    unit = run(str(exe), "--print-unit").stdout
    assert f"ExecStart={exe} --corner %i" in unit, unit
    RUN_UNIT.write_text(unit)
    ETC.mkdir(parents=True, exist_ok=True)
    (ETC / "gains.toml").write_text(KS.read_text())
    (ETC / "ctrl.toml").write_text(f"""[ctrl]
gains = "/etc/qcar/gains.toml"
interface = "socketcan"
iface = "{IFACE}"
rate = {float(RATE)}
sched_fifo = 50
mlockall = true
strict_rt = true
allow_uncertified = true
""")
    for f in ETC.iterdir():
        f.chmod(0o644)
    run("systemctl", "daemon-reload")
    verify = run("systemd-analyze", "verify", "--man=no", str(RUN_UNIT), check=False)
    assert verify.returncode == 0, verify.stderr
    scenario = logdir / "systemd-scenario.toml"
    scenario.write_text(SCENARIO.replace("duration = 40.0", "duration = 3600.0"))
    cap = logdir / "systemd-candump.log"
    candump = subprocess.Popen(["candump", "-L", IFACE], stdout=cap.open("w"), stderr=subprocess.DEVNULL)
    plant = subprocess.Popen([sys.executable, "-m", "plant_emulator.cli", "run", "--interface", "socketcan",
                              "--iface", IFACE, "--scenario", str(scenario), "--lockstep", "--json", "--quiet"],
                             stdout=subprocess.DEVNULL, stderr=(logdir / "systemd-plant.log").open("w"), cwd=REPO)
    frames = Frames(cap)
    try:
        # --- start: READY=1 ------------------------------------------------------------------------
        t0 = time.monotonic()
        run("systemctl", "start", UNIT, timeout=600)
        figures["start_to_ready_s"] = round(time.monotonic() - t0, 2)
        assert run("systemctl", "is-active", UNIT).stdout.strip() == "active"
        assert (show("ActiveState"), show("SubState")) == ("active", "running")
        pid = int(show("MainPID"))
        pol = thread_policies(pid)
        figures["threads"] = {str(tid): list(p) for tid, p in pol.items()}
        fifo50 = [p for p in pol.values() if p[1] == os.SCHED_FIFO and p[2] == 50]
        assert len(fifo50) == 1, pol  # the loop thread
        assert all(p[1] == os.SCHED_FIFO and p[2] in (49, 50) for p in pol.values()), pol
        caps = dict(ln.split(":\t") for ln in Path(f"/proc/{pid}/status").read_text().splitlines() if ":\t" in ln)
        figures["cap_eff"], figures["uid"] = caps["CapEff"], caps["Uid"]
        assert int(caps["CapEff"], 16) == (1 << 14) | (1 << 23)  # CAP_IPC_LOCK, CAP_SYS_NICE
        assert caps["Uid"].split()[0] != "0"  # a dynamic user, not root
        wait_until(lambda: frames.seen(lambda v: isinstance(v, ForceCommand) and v.mode is Mode.ACTIVE), 300,
                   "ACTIVE force commands on the bus")
        # --- reload: the new gains' hash in CTRL_INFO -------------------------------------------------
        (ETC / "gains.toml").write_text(KA.read_text())
        mark = len(frames.all)
        run("systemctl", "reload", UNIT)
        ka = load_gains(KA).hash32
        figures["reload_to_new_hash_s"] = round(wait_until(
            lambda: frames.seen(lambda v: isinstance(v, CtrlInfo) and v.gains_hash == ka, since=mark), 120,
            "CTRL_INFO with the reloaded gains' hash"), 2)
        # --- FAILSAFE when the plant stops answering; journald shows it as a warning ------------------
        plant.send_signal(signal.SIGSTOP)
        mark = len(frames.all)
        wait_until(lambda: frames.seen(lambda v: isinstance(v, ForceCommand) and v.mode is Mode.FAILSAFE,
                                       since=mark), 60, "FAILSAFE")
        plant.send_signal(signal.SIGCONT)
        mark = len(frames.all)
        wait_until(lambda: frames.seen(lambda v: isinstance(v, ForceCommand) and v.mode is Mode.ACTIVE,
                                       since=mark), 120, "ACTIVE again")
        warnings = run("journalctl", "-u", UNIT, "-p", "warning", "-o", "cat", "--no-pager").stdout
        assert re.search(r"mode \w+ -> FAILSAFE", warnings), warnings
        info = run("journalctl", "-u", UNIT, "-p", "info", "-o", "cat", "--no-pager").stdout
        assert "gains switched" in info and "ready:" in info, info
        assert "ready:" not in warnings  # information is not a warning
        figures["journal_warnings"] = warnings.splitlines()[-5:]
        # --- watchdog: a stopped loop is killed and restarted; the plant times out meanwhile ------------
        mark = len(frames.all)
        os.kill(pid, signal.SIGSTOP)
        t0 = time.monotonic()
        wait_until(lambda: show("MainPID") not in ("0", str(pid)) and show("ActiveState") == "active", 300,
                   "the watchdog restart")
        figures["watchdog_restart_s"] = round(time.monotonic() - t0, 2)
        figures["restarts_after_watchdog"] = int(show("NRestarts"))  # 1; more would be a guest stall of > 2 s
        assert int(show("NRestarts")) >= 1
        wait_until(lambda: frames.seen(lambda v: isinstance(v, PlantStatus) and v.cmd_timeout, since=mark), 60,
                   "the plant's command timeout while the controller was stopped")
        mark = len(frames.all)
        wait_until(lambda: frames.seen(lambda v: isinstance(v, ForceCommand) and v.mode is Mode.ACTIVE,
                                       since=mark), 300, "ACTIVE after the restart")
        # --- stop: exit 0, the last command zero force STOPPED -----------------------------------------
        run("systemctl", "stop", UNIT, timeout=120)
        assert (show("ExecMainStatus"), show("Result")) == ("0", "success")
        time.sleep(1.0)
        frames.poll()
        last = [v for _, k, v in frames.all if k is Kind.FORCE_CMD][-1]
        assert isinstance(last, ForceCommand) and last.mode is Mode.STOPPED and last.force == 0.0, last
        # --- a bad gains file: exit 2, not restarted --------------------------------------------------
        (ETC / "gains.toml").write_text("not = [a gains file\n")
        run("systemctl", "reset-failed", UNIT, check=False)
        bad = run("systemctl", "start", UNIT, check=False, timeout=300)
        assert bad.returncode != 0
        wait_until(lambda: show("ActiveState") == "failed", 120, "the failed start")
        restarts = show("NRestarts")
        time.sleep(5.0)  # RestartSec is 1 s: a restart loop would have begun
        assert (show("ExecMainStatus"), show("NRestarts"), show("ActiveState")) == ("2", restarts, "failed")
        refused = run("journalctl", "-u", UNIT, "-p", "warning", "-o", "cat", "--no-pager").stdout
        assert "gains.toml" in refused.splitlines()[-1] or "gains.toml" in refused, refused
        sec = run("systemd-analyze", "security", "--no-pager", UNIT, check=False).stdout
        m = re.search(r"Overall exposure level for \S+: (\d+\.\d+) (\w+)", sec)
        assert m is not None, sec[-400:]
        figures["security"] = f"{m.group(1)} {m.group(2)}"
        assert float(m.group(1)) <= 3.0
    finally:
        (logdir / "systemd-journal.log").write_text(
            run("journalctl", "-u", UNIT, "-o", "short-monotonic", "--no-pager", check=False).stdout)
        (logdir / "vm-systemd-figures.json").write_text(json.dumps(figures, indent=1))
        run("systemctl", "stop", UNIT, check=False)
        for p in (plant, candump):
            if p.poll() is None:
                p.send_signal(signal.SIGCONT)
                p.kill()
                p.wait()
    print(json.dumps(figures, indent=1))
