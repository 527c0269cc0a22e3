"""controller.assembly.build_service: one assembly for qcar-ctrl and the in-process bench, torn down on every path."""

from __future__ import annotations

import contextlib
import logging
import threading
from pathlib import Path

import can
import pytest

from can_db import Corner
from controller.assembly import build_service
from controller.core import ControllerParams, SuspensionController
from controller.sdnotify import Notifier
from qcar_model.gainsfile import load_gains

KA = str(Path(__file__).parents[1] / "qcar_model" / "data" / "paper_Ka.toml")


class _Closing:
    """A telemetry stand-in that only records its close (the assembly owns what it is given)."""

    def __init__(self) -> None:
        self.closed = False

    def close(self, timeout: float = 2.0) -> None:
        self.closed = True

    def stats(self) -> dict[str, int]:
        return {"published": 0}

    def append(self, *a: object) -> None:
        pass


def _ctrl() -> SuspensionController:
    c = SuspensionController(load_gains(KA), ControllerParams(Corner.FL, 1000.0))
    c.configure()
    return c


def _housekeepers() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name == "qcar-housekeeping"]


@pytest.mark.parametrize("how", ["normal", "exception"])
def test_every_helper_is_stopped_and_the_bus_shut_whatever_ends_the_block(how: str, tmp_path: Path) -> None:
    bus = can.Bus(interface="virtual", channel=f"assembly-{how}", receive_own_messages=False)
    tel = _Closing()
    log = logging.getLogger("qcar.test-assembly")
    built = None
    with pytest.raises(RuntimeError) if how == "exception" else contextlib.nullcontext():
        with build_service(_ctrl(), bus, log, telemetry=tel, log_bus=str(tmp_path / "b.log"),  # type: ignore[arg-type]
                           notifier=Notifier(address="")) as built:
            assert len(_housekeepers()) == 1 and built.service.bus_log is not None
            built.service.run(lambda: False, duration=0.05)
            if how == "exception":
                raise RuntimeError("the caller failed")
    assert built is not None
    assert not _housekeepers() and tel.closed and bus._is_shutdown  # type: ignore[attr-defined]
    stats = built.stats()
    assert stats["cycles"] >= 1 and stats["bus_log"]["dropped"] == 0 and stats["bus_log"]["written"] > 0
    assert {"watchdog_kicks", "reloads", "gains_switches", "gc_cycles_at_end", "telemetry"} <= set(stats)


def test_a_bus_log_that_cannot_be_written_starts_nothing_and_shuts_the_bus(tmp_path: Path) -> None:
    from can_db.buslog import BusLogError

    bus = can.Bus(interface="virtual", channel="assembly-badlog", receive_own_messages=False)
    tel = _Closing()
    with pytest.raises(BusLogError):
        with build_service(_ctrl(), bus, logging.getLogger("qcar.test-assembly"), telemetry=tel,  # type: ignore[arg-type]
                           log_bus=str(tmp_path / "no-such-dir" / "b.log"), notifier=Notifier(address="")):
            raise AssertionError("the block must not run")
    assert not _housekeepers() and tel.closed and bus._is_shutdown  # type: ignore[attr-defined]


def test_the_in_process_bench_runs_the_deployed_service_with_its_housekeeping(tmp_path: Path) -> None:
    """hil.run.run_in_process builds the service as qcar-ctrl does: its stats carry the housekeeping's figures."""
    from hil.benchrun import BenchRun
    from hil.run import run_in_process
    from plant_emulator.scenario import load_scenario

    scenario = Path(__file__).parents[1] / "plant_emulator" / "scenarios" / "iso_c_physical.toml"
    run = BenchRun(out=tmp_path, gains=KA, scenario=str(scenario), rate=200.0, lockstep=True,
                   gains_file=load_gains(KA), loaded_scenario=load_scenario(str(scenario)))
    summary, stats = run_in_process(run)
    assert summary["frames"]["sent"]["STATE"] > 100 and stats["cycles"] > 100
    assert stats["reloads"] == {"switched": 0, "refused": 0, "unchanged": 0} and "watchdog_kicks" in stats
    assert not _housekeepers()

