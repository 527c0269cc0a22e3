"""hil.procs: the command lines every bench and soak launches, read back by the programs' own parsers."""

from __future__ import annotations

import subprocess
import sys
from contextlib import ExitStack
from pathlib import Path

import pytest

from controller.cli import build_parser as ctrl_parser
from hil.procs import BenchBus, ctrl_argv, launch, plant_argv, rt_plan
from plant_emulator.cli import build_parser as plant_parser

BUS = BenchBus("239.74.163.99", 43699)


def _args(argv: list[str], module: str) -> list[str]:
    i = argv.index(module)
    assert argv[i - 2:i] == [sys.executable, "-m"]
    return argv[i + 1:]


def test_the_controllers_command_line_is_what_qcar_ctrl_reads() -> None:
    rt = rt_plan([0, 1])
    argv = ctrl_argv(BUS, "g.toml", 500.0, Path("s.json"), corner="RL", can_fd=True, vehicle_law="law.toml",
                     allow_uncertified=True, lockstep=True, telemetry=["--zenoh-connect", "tcp/127.0.0.1:1"],
                     rt=rt.ctrl, extra=["--fixed-phase"], prefix=["ip", "netns", "exec", "ns"])
    assert argv[:4] == ["ip", "netns", "exec", "ns"]
    a = ctrl_parser().parse_args(_args(argv, "controller.cli"))
    assert (a.interface, a.iface, a.port) == ("udp_multicast", BUS.group, BUS.port)
    assert (a.gains, a.rate, a.stats_json, a.corner, a.vehicle_law) == ("g.toml", 500.0, "s.json", "RL", "law.toml")
    assert a.can_fd and a.allow_uncertified and a.lockstep and a.fixed_phase
    assert (a.sched_fifo, a.mlockall, a.cpu) == (50, True, 0) and a.zenoh_connect == ["tcp/127.0.0.1:1"]
    # nothing asked, nothing given
    b = ctrl_parser().parse_args(_args(ctrl_argv(BUS, "g.toml", 1000.0, Path("s.json")), "controller.cli"))
    assert b.corner is None and not b.can_fd and not b.lockstep and b.sched_fifo is None and b.vehicle_law is None


@pytest.mark.parametrize("full", [False, True])
def test_the_plants_command_line_is_what_qcar_plant_reads(full: bool) -> None:
    rt = rt_plan([0, 1])
    argv = plant_argv(BUS, "full_iso_c" if full else "iso_c_physical", 250.0, full=full, duration=3.5,
                      lockstep=True, rt=rt.plant, quiet=True)
    a = plant_parser().parse_args(_args(argv, "plant_emulator.cli"))
    assert a.command == "run" and (a.vehicle == "full") is full and a.json and a.quiet and a.lockstep
    assert (a.iface, a.port, a.rate, a.duration) == (BUS.group, BUS.port, 250.0, 3.5)
    assert (a.sched_fifo, a.mlockall, a.cpu) == (60, True, 1)


def test_a_launched_child_is_stopped_and_its_log_kept_when_the_stack_closes(tmp_path: Path) -> None:
    code = "import sys, time; print('ready: up', file=sys.stderr, flush=True); print('more', file=sys.stderr, " \
           "flush=True); time.sleep(60)"
    with ExitStack() as stack:
        c = launch(stack, "sleeper", [sys.executable, "-c", code], {}, log_file=tmp_path / "sleeper.log")
        c.ready(timeout=30)
        assert c.proc.poll() is None
    assert c.proc.returncode is not None  # SIGTERM'd by the stack
    assert (tmp_path / "sleeper.log").read_text() == "ready: up\nmore\n"


def test_a_child_that_never_gets_ready_is_named_and_still_stopped(tmp_path: Path) -> None:
    with pytest.raises(RuntimeError, match="sleeper did not start"):
        with ExitStack() as stack:
            c = launch(stack, "sleeper", [sys.executable, "-c", "import sys; print('no', file=sys.stderr)"], {},
                       stdout=subprocess.DEVNULL)
            c.ready(timeout=30)
    assert c.proc.returncode is not None and "no\n" in "".join(c.log)
