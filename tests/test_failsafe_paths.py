"""Every failure path ends in zero force: non-finite forces, loop exceptions, SIGTERM at slow rates, bad rates."""

from __future__ import annotations

import math
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import pytest
from test_controller_core import KA, MID, SID, started
from witnessed import stall_witness

from can_db import Corner, ForceCommand, Kind, Mode, decode
from controller.cli import main as ctrl_main
from controller.core import ConfigError, ControllerParams, Output, SuspensionController
from controller.service import Service
from qcar_model.gainsfile import load_gains

HUGE = 1e308


def test_non_finite_force_goes_failsafe_with_zero_force_and_is_counted() -> None:
    c, f, t = started()
    sign = (1.0, -1.0, 1.0, -1.0)
    c._K = tuple((s * HUGE,) * 4 for s in sign)  # a file with huge finite gains, rules of opposite sign
    x = (0.1, 0.1, 1.0, 1.0)  # extreme but valid: K_1 x = inf, K_2 x = -inf, sum h_j K_j x = NaN
    for k in range(3):
        t += 1e-3
        out = c.update(t, 1e-3, [(SID, f.state(x), t - 2e-4)] + ([(MID, f.mass(973.0, 114.0), t - 3e-4)] if k == 0
                                                                  else []))
        assert out.command.force == 0.0 and out.command.mode is Mode.FAILSAFE
        _, _, cmd = decode(out.frame_id, out.payload)
        assert isinstance(cmd, ForceCommand) and cmd.force == 0.0 and cmd.mode is Mode.FAILSAFE
    assert c.counts.nonfinite == 1  # ACTIVE again needs a new run of valid states: one non-finite cycle so far
    assert out.transition is None or out.transition.new is not Mode.ACTIVE


class _Exploding(SuspensionController):
    def __init__(self, after: int) -> None:
        super().__init__(KA, ControllerParams(Corner.FL, 1000.0))
        self.after = after

    def update(self, time: float, period: float, received: object) -> Output:  # type: ignore[override]
        if self.counts.commands >= self.after:
            raise RuntimeError("injected failure in update()")
        return super().update(time, period, received)  # type: ignore[arg-type]


def _virtual_pair(channel: str) -> tuple[can.BusABC, can.BusABC]:
    ctrl_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    peer = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    return ctrl_bus, peer


def test_an_exception_in_update_sends_zero_force_stopped_and_a_status_frame_last() -> None:
    ctrl = _Exploding(after=50)
    ctrl.configure()
    cbus, peer = _virtual_pair("failsafe-exc")
    svc = Service(ctrl, cbus)
    with pytest.raises(RuntimeError, match="injected"):
        svc.run(lambda: False, duration=5.0)
    frames = []
    while (m := peer.recv(timeout=0.2)) is not None:
        frames.append(m)
    cbus.shutdown()
    peer.shutdown()
    cmds = [decode(m.arbitration_id, bytes(m.data))[2] for m in frames if m.arbitration_id == Kind.FORCE_CMD.frame_id(
        Corner.FL)]
    assert len(cmds) == 51
    last = cmds[-1]
    assert isinstance(last, ForceCommand) and last.mode is Mode.STOPPED and last.force == 0.0
    assert frames[-1].arbitration_id == Kind.CTRL_STATUS.frame_id(Corner.FL)  # then the final status
    assert any("loop failed" in line for _, line in svc.log_queue)


def test_ctrl_cli_exits_non_zero_after_a_loop_exception_with_zero_force_last(monkeypatch: pytest.MonkeyPatch,
                                                                           capsys: pytest.CaptureFixture[str]) -> None:
    peer = can.Bus(interface="virtual", channel="failsafe-cli", receive_own_messages=False)

    def boom(self: SuspensionController, *a: object) -> Output:
        raise ZeroDivisionError("injected")

    monkeypatch.setattr(SuspensionController, "update", boom)
    rc = ctrl_main(["--interface", "virtual", "--iface", "failsafe-cli", "--gains", "qcar_model/data/paper_Ka.toml",
                    "--allow-uncertified", "--duration", "1"])
    assert rc == 1
    assert "loop failed: ZeroDivisionError" in capsys.readouterr().err
    got = []
    while (m := peer.recv(timeout=0.2)) is not None:
        got.append(m)
    peer.shutdown()
    cmd = [decode(m.arbitration_id, bytes(m.data))[2] for m in got if m.arbitration_id == 0x100]
    assert cmd and isinstance(cmd[-1], ForceCommand) and cmd[-1].mode is Mode.STOPPED and cmd[-1].force == 0.0


@pytest.mark.parametrize("rate", [9.99, 5000.1, 1e9, 0.01, -5.0, math.inf, math.nan])
def test_rates_outside_10_to_5000_hz_are_refused(rate: float) -> None:
    with pytest.raises(ConfigError, match="rate must be in"):
        ControllerParams(Corner.FL, rate)


@pytest.mark.parametrize("rate", ["1e9", "0.01", "5001"])
def test_ctrl_cli_refuses_a_bad_rate_with_exit_2(rate: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert ctrl_main(["--interface", "virtual", "--iface", "x", "--gains", "qcar_model/data/paper_Ka.toml",
                      "--rate", rate]) == 2
    assert "--rate: must be in [10, 5000] Hz" in capsys.readouterr().err


#: A stop is honoured within this long (s) at any rate: the loop asks for it at least every 50 ms of a sleep.
STOP_LIMIT_S = 0.1


@pytest.mark.parametrize("rate", [10.0, 5000.0])
def test_stop_is_honoured_within_100_ms_at_every_allowed_rate(rate: float, tmp_path: Path) -> None:
    """Judged beside the stall witness: time over the limit that the host's stalls account for is the host's."""
    ctrl = SuspensionController(load_gains("qcar_model/data/paper_Ka.toml"), ControllerParams(Corner.FL, rate))
    ctrl.configure()
    cbus, peer = _virtual_pair(f"failsafe-stop-{rate:g}")
    svc = Service(ctrl, cbus)
    stop = threading.Event()
    th = threading.Thread(target=svc.run, args=(stop.is_set,))
    with stall_witness(tmp_path) as w:
        th.start()
        time.sleep(0.35)  # mid-period at 10 Hz
        t = time.monotonic()
        stop.set()
        th.join(timeout=5)
        took = time.monotonic() - t
    cbus.shutdown()
    peer.shutdown()
    assert not th.is_alive()
    assert took < STOP_LIMIT_S or w.explains(t, t + took, took - STOP_LIMIT_S), \
        f"stopped after {took * 1e3:.0f} ms, {w.stall_s(t, t + took) * 1e3:.0f} ms of it witnessed host stalls"


def test_the_plant_never_applies_a_non_finite_force() -> None:
    from plant_emulator.busmode import BusOptions, BusPlant
    from plant_emulator.scenario import load_scenario

    bus = can.Bus(interface="virtual", channel="failsafe-plant", receive_own_messages=False)
    plant = BusPlant(load_scenario("iso_c_physical"), bus, BusOptions())
    for force in (math.nan, math.inf, -math.inf):
        plant._apply(ForceCommand(force, Mode.ACTIVE, 0), 0.001)
    plant._apply(ForceCommand(100.0, Mode.ACTIVE, 0), 0.002)
    bus.shutdown()
    assert plant.nonfinite_cmds == 3
    assert plant.sim.actuator.received and plant.sim.actuator.last_valid == 0.002


def _run_cli(*argv: str) -> subprocess.CompletedProcess[str]:
    # a separate process: --sched-fifo changes the scheduling of the process that runs it (and of every
    # thread it has and starts), which must not be pytest's
    return subprocess.run([sys.executable, "-m", *argv], capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("prio", ["0", "100", "-1"])
def test_strict_rt_makes_an_impossible_sched_fifo_fatal_and_the_default_runs_on(prio: str) -> None:
    base = ["controller.cli", "--interface", "virtual", "--iface", "strict-rt", "--gains",
            "qcar_model/data/paper_Ka.toml", "--allow-uncertified", "--duration", "0.2", "--sched-fifo", prio]
    r = _run_cli(*base, "--strict-rt")
    assert r.returncode == 2, r.stderr
    assert re.search(r"--strict-rt: SCHED_FIFO: (loop )?failed", r.stderr) and "ready:" not in r.stderr, r.stderr
    r = _run_cli(*base)  # without it: reported, run on
    assert r.returncode == 0 and re.search(r"SCHED_FIFO: (loop )?failed", r.stderr), r.stderr


def test_plant_strict_rt_refuses_an_impossible_priority() -> None:
    r = _run_cli("plant_emulator.cli", "run", "--interface", "virtual", "--iface", "strict-rt-p", "--scenario",
                 "iso_c_physical", "--duration", "0.1", "--sched-fifo", "100", "--strict-rt")
    assert r.returncode == 2 and re.search(r"--strict-rt: SCHED_FIFO: (loop )?failed", r.stderr), r.stderr


def test_plant_cpu_pins_it_or_is_fatal_under_strict_rt() -> None:
    base = ["plant_emulator.cli", "run", "--interface", "virtual", "--iface", "cpu-p", "--scenario",
            "iso_c_physical", "--duration", "0.1"]
    r = _run_cli(*base, "--cpu", "0")
    assert r.returncode == 0 and "CPU affinity: pinned to CPU 0" in r.stderr, r.stderr
    r = _run_cli(*base, "--cpu", "99", "--strict-rt")
    assert r.returncode == 2 and "--strict-rt: CPU affinity: failed" in r.stderr, r.stderr
