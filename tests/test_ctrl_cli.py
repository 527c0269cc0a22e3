"""`qcar-ctrl` start-up: config layering, bad input, the shipped unit; sd_notify over a real AF_UNIX socket."""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from witnessed import stall_witness

from controller.cli import main
from controller.config import CtrlConfig, layered, load_config_file
from controller.core import ConfigError

KA = "qcar_model/data/paper_Ka.toml"


def test_layering_defaults_then_file_then_cli(tmp_path: Path) -> None:
    cfg_file = tmp_path / "ctrl.toml"
    cfg_file.write_text('[ctrl]\nrate = 500.0\ncorner = "RR"\ngains = "g.toml"\nmlockall = true\n')
    cfg = layered(str(cfg_file), {"rate": 250.0, "corner": None})
    assert cfg.rate == 250.0 and cfg.corner == "RR" and cfg.mlockall
    assert cfg.gains == str(tmp_path / "g.toml")  # relative to the config file
    assert cfg.force_limit == CtrlConfig().force_limit


@pytest.mark.parametrize(("body", "needle"), [
    ("[ctrl]\nrate = 'fast'\n", "ctrl.rate: expected"),
    ("[ctrl]\nspeed = 1\n", "ctrl.speed: unknown field"),
    ("[control]\n", "control: unknown field (allowed: corner, ctrl)"),
    ("[ctrl\n", "not valid TOML"),
    ("[ctrl]\nmlockall = 1\n", "ctrl.mlockall: expected bool"),
])
def test_bad_config_files_name_the_file_and_key(tmp_path: Path, body: str, needle: str) -> None:
    p = tmp_path / "ctrl.toml"
    p.write_text(body)
    with pytest.raises(ConfigError) as exc:
        load_config_file(p)
    assert str(p) in str(exc.value) and needle in str(exc.value)


def bad_gains(tmp_path: Path) -> str:
    text = Path(KA).read_text().replace("format_version = 2", "format_version = 9")
    p = tmp_path / "bad.toml"
    p.write_text(text)
    return str(p)


@pytest.mark.parametrize("argv", [
    ["--iface", "x", "--interface", "virtual"],  # no gains
    ["--iface", "x", "--interface", "virtual", "--gains", "missing.toml"],
    ["--iface", "x", "--interface", "virtual", "--gains", KA, "--rate", "-5"],
    ["--iface", "x", "--interface", "virtual", "--gains", KA, "--force-limit", "9000"],
    ["--iface", "x", "--interface", "virtual", "--gains", KA, "--corner", "MID"],
    ["--iface", "x", "--interface", "nosuchbus", "--gains", KA],
])
def test_bad_input_is_one_line_and_exit_2(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") <= 1 and "qcar-ctrl: " in err  # the gains line may precede a bus error


def test_a_malformed_gains_file_is_refused_naming_the_field(tmp_path: Path,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--iface", "x", "--interface", "virtual", "--gains", bad_gains(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "format_version" in err and "\n" not in err


def test_the_unit_file_is_type_notify_with_a_watchdog(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--print-unit"]) == 0
    unit = capsys.readouterr().out
    for line in ("Type=notify", "WatchdogSec=", "Restart=on-failure", "RestartPreventExitStatus=2",
                 "ExecReload=/bin/kill -HUP $MAINPID", "--corner %i", "DynamicUser=yes"):
        assert line in unit
    exec_start = next(ln for ln in unit.splitlines() if ln.startswith("ExecStart="))
    exe = exec_start.split("=", 1)[1].split()[0]
    assert Path(exe).is_absolute() and os.access(exe, os.X_OK), exec_start  # this very qcar-ctrl (or python)
    doc = next(ln for ln in unit.splitlines() if ln.startswith("Documentation="))
    assert doc.startswith("Documentation=file:///") and Path(doc.split("file://", 1)[1]).is_file(), doc
    assert main(["--print-config"]) == 0
    assert "[ctrl]" in capsys.readouterr().out


def test_systemd_finds_the_unit_valid_and_scores_it_ok_offline(tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--print-unit"]) == 0
    unit = tmp_path / "qcar-ctrl@FL.service"
    unit.write_text(capsys.readouterr().out)
    verify = subprocess.run(["systemd-analyze", "verify", "--man=no", unit.name], cwd=tmp_path,
                            capture_output=True, text=True, timeout=120)
    assert verify.returncode == 0 and not verify.stderr.strip(), verify.stderr
    sec = subprocess.run(["systemd-analyze", "security", "--offline=yes", "--no-pager", unit.name], cwd=tmp_path,
                         capture_output=True, text=True, timeout=120)
    m = re.search(r"Overall exposure level for \S+: (\d+\.\d+) (\w+)", sec.stdout)
    assert m is not None, sec.stdout[-500:] + sec.stderr
    print(f"systemd-analyze security --offline=yes: {m.group(1)} {m.group(2)}")
    assert float(m.group(1)) <= 3.0 and m.group(2) == "OK", m.group(0)


def test_the_vehicle_target_starts_four_instances_and_verifies(tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--print-target"]) == 0
    target = capsys.readouterr().out
    wants = next(ln for ln in target.splitlines() if ln.startswith("Wants="))
    assert wants.split("=", 1)[1].split() == [f"qcar-ctrl@{c}.service" for c in ("FL", "FR", "RL", "RR")]
    assert main(["--print-unit"]) == 0
    unit = capsys.readouterr().out
    assert "PartOf=qcar-vehicle.target" in unit  # stopping the target stops every instance
    (tmp_path / "qcar-vehicle.target").write_text(target)
    (tmp_path / "qcar-ctrl@.service").write_text(unit)
    verify = subprocess.run(["systemd-analyze", "verify", "--man=no", "qcar-vehicle.target", "qcar-ctrl@RL.service"],
                            cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert verify.returncode == 0 and not verify.stderr.strip(), verify.stderr


def test_one_config_file_for_four_corners(tmp_path: Path) -> None:
    from controller.config import layered
    from controller.core import ConfigError

    cfg = tmp_path / "ctrl.toml"
    cfg.write_text('[ctrl]\ngains = "front.toml"\ncan_fd = true\nrate = 500\n'
                   '[corner.RL]\ngains = "rear.toml"\n[corner.RR]\ngains = "rear.toml"\nrate = 250\n')
    got = {c: layered(str(cfg), {"corner": c}) for c in ("FL", "FR", "RL", "RR")}
    assert [Path(str(g.gains)).name for g in got.values()] == ["front.toml", "front.toml", "rear.toml", "rear.toml"]
    assert all(g.can_fd for g in got.values()) and [g.rate for g in got.values()] == [500, 500, 500, 250]
    assert layered(str(cfg), {"corner": "RR", "rate": 1000.0}).rate == 1000.0  # the command line wins
    for bad, field in (("[corner.XX]\nrate = 100\n", "corner.XX"), ("[corner.RL]\nrate = 1e6\n", "corner.RL.rate"),
                       ("[corner.FR]\ncorner = 'RL'\n", "corner.FR.corner")):
        cfg.write_text("[ctrl]\n" + bad)
        with pytest.raises(ConfigError, match=field.replace(".", r"\.")) as exc:
            layered(str(cfg), {"corner": "FL"})  # any corner's table is checked, whichever instance reads it
        assert "\n" not in str(exc.value)


#: qcar-ctrl exits within this long (s) of SIGTERM: zero force, the final status, the statistics.
EXIT_LIMIT_S = 1.0


def test_sd_notify_messages_arrive_in_order_on_a_real_socket(tmp_path: Path) -> None:
    addr = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(addr)
    sock.settimeout(0.2)
    env = dict(os.environ, NOTIFY_SOCKET=addr, WATCHDOG_USEC="200000", PYTHONPATH=os.getcwd())
    env.pop("WATCHDOG_PID", None)
    proc = subprocess.Popen([sys.executable, "-m", "controller.cli", "--interface", "virtual", "--iface", "notify-t",
                             "--gains", KA, "--allow-uncertified", "--rate", "200"],
                            env=env, stderr=subprocess.PIPE, text=True)
    msgs: list[str] = []
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and sum(m == "WATCHDOG=1" for m in msgs) < 3:
            try:
                msgs.append(sock.recv(4096).decode())
            except TimeoutError:
                pass
        with stall_witness(tmp_path) as w:
            t_term = time.monotonic()
            proc.send_signal(signal.SIGTERM)
            rc = proc.wait(timeout=10)
            t_exit = time.monotonic() - t_term
        while True:
            try:
                msgs.append(sock.recv(4096).decode())
            except TimeoutError:
                break
    finally:
        if proc.poll() is None:
            proc.kill()
        sock.close()
    err = proc.stderr.read() if proc.stderr else ""
    assert rc == 0, err
    assert t_exit < EXIT_LIMIT_S or w.explains(t_term, t_term + t_exit, t_exit - EXIT_LIMIT_S), \
        f"SIGTERM took {t_exit:.2f} s, {w.stall_s(t_term, t_term + t_exit):.2f} s of it witnessed host stalls"
    assert msgs[0].startswith("READY=1\nSTATUS=")
    assert msgs[-1] == "STOPPING=1"
    assert sum(m == "WATCHDOG=1" for m in msgs) >= 3
    assert any(m.startswith("STATUS=INIT") for m in msgs)  # no plant here: it stays in INIT
    assert "zero force sent" in err
