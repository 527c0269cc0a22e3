"""A handler that keeps the loop running also says why, once: the first error's message is logged and kept in stats."""

from __future__ import annotations

import logging
import os
from pathlib import Path

import can
import pytest

from can_db import Corner
from controller.core import ControllerParams, SuspensionController
from controller.service import Service
from qcar_model.gainsfile import load_gains
from telemetry.publisher import Telemetry
from telemetry.schema import TimingRow

KA = str(Path(__file__).parents[1] / "qcar_model" / "data" / "paper_Ka.toml")


class _Refusing:
    def __init__(self) -> None:
        self.calls = 0

    def put(self, payload: bytes) -> None:
        self.calls += 1
        raise RuntimeError(f"session closed (call {self.calls})")


def test_a_failed_telemetry_put_is_said_once_kept_and_counted() -> None:
    said: list[str] = []
    tel = Telemetry("car", "FL", "ctrl", ("timing",), lambda: None, log=said.append)  # its thread never started
    pub = _Refusing()
    for k in range(3):
        tel.append("timing", TimingRow(mono=float(k), jitter_us=1.0, compute_us=2.0, latency_us=3.0, overruns=0))
        tel._publish({"timing": pub})
    st = tel.stats()
    assert pub.calls == 3 and st["put_errors"] == 3 and st["batches"] == 0
    assert st["first_put_error"] == "ctrl/timing: RuntimeError: session closed (call 1)"
    assert len(said) == 1 and "session closed (call 1)" in said[0] and "put_errors" in said[0]


def test_a_failed_send_is_said_once_in_the_journal_and_kept_in_stats() -> None:
    ctrl = SuspensionController(load_gains(KA), ControllerParams(Corner.FL, 1000.0))
    ctrl.configure()
    bus = can.Bus(interface="virtual", channel="errors-named", receive_own_messages=False)
    svc = Service(ctrl, bus)

    def refuse(fid: int, payload: bytes) -> None:
        raise OSError(105, "No buffer space available")

    svc.tx.send = refuse  # type: ignore[method-assign]
    try:
        svc.run(lambda: False, duration=0.05)
    finally:
        bus.shutdown()
    st = svc.stats()
    assert st["bus_errors"] >= 10 and st["first_send_error"] == "OSError: [Errno 105] No buffer space available"
    lines = [msg for level, msg in svc.log_queue if "a send failed" in msg]
    assert len(lines) == 1 and [lv for lv, m in svc.log_queue if "a send failed" in m] == [logging.WARNING]


def test_on_ci_a_missing_dependency_fails_the_test_instead_of_skipping_it() -> None:
    on_ci = os.environ.get("CI", "").lower() == "true"
    with pytest.raises(pytest.fail.Exception if on_ci else pytest.skip.Exception, match="qcar_no_such_module"):
        pytest.importorskip("qcar_no_such_module")
    assert pytest.importorskip("numpy").__name__ == "numpy"  # what imports is returned either way
