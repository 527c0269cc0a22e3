"""Running one bench: the controller and the plant as two processes on the tier-2 bus, or in-process.

The recorder (``qcar-record``) is started around the run when ``--record`` asks for it,
and a stall witness (:mod:`qcar_rt.witness`) around every run, so the verdict can tell
the host's stalls from the plant's own lateness (:mod:`hil.verdict`).

Real time (:func:`hil.procs.rt_plan`): unless ``--no-rt``, the plant gets what a HIL plant
gets: SCHED_FIFO :data:`hil.procs.PLANT_PRIO` above the controller's :data:`hil.procs.CTRL_PRIO`,
mlockall, and where there are two CPUs or more the last one to itself; the controller
(as its unit deploys it: SCHED_FIFO, mlockall) and the bench's helpers (bus logger,
recorder) share the others. The witness watches every CPU, above both.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from contextlib import ExitStack
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hil.procs import BenchBus, ctrl_argv, end_process, launch, plant_argv, wait_line
from qcar_rt.log import get_logger

if TYPE_CHECKING:
    from hil.benchrun import BenchRun

GROUP = "239.74.163.21"
PORT = 43521
ZENOH_ENDPOINT = "tcp/127.0.0.1:47521"  # the recorder listens here (loopback, scouting off)
#: Every frame of a bench run, in candump -L form (``cantools decode can_db/qcar.dbc < OUT/bus.log``).
BUS_LOG = "bus.log"
WITNESS = "witness.json"
#: The bench's tier-2 bus (in its private namespace).
BUS = BenchBus(GROUP, PORT)


say = get_logger("qcar-bench").info


def start_witness(out: Path, cpus: list[int], prefix: list[str] | None = None,
                  threshold_us: float | None = None) -> subprocess.Popen[str]:
    """The stall witness on ``cpus`` (:mod:`qcar_rt.witness`), writing ``out`` when stopped; running on return."""
    extra = ["--threshold-us", str(threshold_us)] if threshold_us is not None else []
    wit = subprocess.Popen([*(prefix or []), sys.executable, "-m", "qcar_rt.witness", "--out", str(out),
                            "--cpus", ",".join(map(str, cpus)), *extra],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                           env=dict(os.environ, PYTHONUNBUFFERED="1"))
    try:
        wait_line(wit, "stdout", "ready", timeout=60)
    except RuntimeError:
        wit.kill()
        _, err = wit.communicate(timeout=10)
        raise RuntimeError("the stall witness did not start: " + err.strip()) from None
    return wit


def stop_witness(wit: subprocess.Popen[str], out: Path) -> dict[str, Any]:
    """End the witness (SIGTERM) and read what it wrote."""
    stopped = end_process(wit, 30)
    for pipe in (wit.stdout, wit.stderr):
        if pipe is not None:
            pipe.close()
    if not stopped:
        raise RuntimeError("the stall witness did not stop")
    try:
        data: dict[str, Any] = json.loads(out.read_text())
    except (OSError, ValueError) as exc:
        raise RuntimeError(f"the stall witness wrote no result: {exc}") from None
    return data


def start_recorder(out: Path, extra: list[str] | None = None) -> subprocess.Popen[str]:
    """``qcar-record`` listening on :data:`ZENOH_ENDPOINT`, writing ``OUT/run.rrd``; ``extra``: more of its options."""
    rec = subprocess.Popen([sys.executable, "-m", "telemetry.recorder", "--out", str(out / "run.rrd"), "--listen",
                            ZENOH_ENDPOINT, *(extra or [])], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                           env=dict(os.environ, PYTHONUNBUFFERED="1"))
    assert rec.stdout is not None
    if rec.stdout.readline().strip() != "ready":
        _, err = rec.communicate(timeout=30)
        raise RuntimeError("qcar-record did not start: " + err.strip())
    say(f"recording telemetry to {out / 'run.rrd'}")
    return rec


def stop_recorder(rec: subprocess.Popen[str], out: Path) -> None:
    rec.send_signal(signal.SIGINT)
    _, err = rec.communicate(timeout=60)
    (out / "record.log").write_text(err)
    if rec.returncode != 0:
        raise RuntimeError("qcar-record failed: " + err.strip())


def start_bus_logger(bus: list[str], out: Path) -> subprocess.Popen[str]:
    """A listener process on the bus that writes every frame to ``OUT/bus.log`` (candump -L)."""
    p = subprocess.Popen([sys.executable, "-m", "hil.buslisten", *bus, "--out", str(out / BUS_LOG)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env=dict(os.environ, PYTHONUNBUFFERED="1"))
    assert p.stdout is not None
    if p.stdout.readline().strip() != "ready":
        _, err = p.communicate(timeout=30)
        raise RuntimeError("the bus logger did not start: " + err.strip())
    return p


def stop_bus_logger(p: subprocess.Popen[str]) -> str:
    """End the listener (SIGTERM) once the run's last frames are out; its last line ("logged N frames ...")."""
    p.send_signal(signal.SIGTERM)
    out, err = p.communicate(timeout=30)
    if p.returncode != 0:
        raise RuntimeError("the bus logger failed: " + err.strip())
    return out.strip().splitlines()[-1] if out.strip() else ""


def run_processes(run: BenchRun) -> tuple[dict[str, Any], dict[str, Any]]:
    """The controller and the plant as two processes on the tier-2 bus, with a bus logger beside them."""
    logger = start_bus_logger(BUS.argv(), run.out)
    try:
        return _run_processes(run)
    finally:
        if logger.poll() is None:
            say(f"bus log {run.out / BUS_LOG}: {stop_bus_logger(logger)}")


def _run_processes(run: BenchRun) -> tuple[dict[str, Any], dict[str, Any]]:
    tel = ["--zenoh-connect", ZENOH_ENDPOINT] if run.record else []
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    stats_file = run.out / "ctrl-stats.json"
    with ExitStack() as stack:
        ctrl = launch(stack, "qcar-ctrl", ctrl_argv(BUS, run.gains, run.rate, stats_file, telemetry=tel,
                                                    allow_uncertified=run.allow_uncertified, lockstep=run.lockstep,
                                                    rt=run.rt.ctrl, extra=run.ctrl_opt), env, stdout=None,
                      log_file=run.out / "ctrl.log")
        ctrl.ready()
        say(f"controller up (pid {ctrl.pid}); running the plant for the scenario ...")
        plant = subprocess.run(plant_argv(BUS, run.scenario, run.rate, telemetry=tel, lockstep=run.lockstep,
                                          rt=run.rt.plant, extra=run.plant_opt),
                               capture_output=True, text=True, env=env)
        if plant.returncode != 0:
            raise RuntimeError("qcar-plant failed: " + plant.stderr.strip())
    return json.loads(plant.stdout), json.loads(stats_file.read_text())


def run_in_process(run: BenchRun) -> tuple[dict[str, Any], dict[str, Any]]:
    """The controller service (as qcar-ctrl builds it) and the plant in this process, on python-can's virtual bus."""
    import can

    from can_db import Corner, Node, receive_ids
    from controller.core import ControllerParams, SuspensionController
    from plant_emulator.busmode import BusOptions, BusPlant

    gains, sc = run.quarter
    out = run.out
    channel = f"qcar-bench-{os.getpid()}"
    corner = Corner.FL
    ctrl = SuspensionController(gains, ControllerParams(corner, run.rate))
    ctrl.configure()
    cbus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False,
                   can_filters=[{"can_id": i, "can_mask": 0x7FF} for i in receive_ids(Node.CTRL, corner)])
    pbus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False,
                   can_filters=[{"can_id": i, "can_mask": 0x7FF} for i in receive_ids(Node.PLANT, corner)])
    tel_c = tel_p = None
    if run.record:
        from telemetry.publisher import start_telemetry

        name = ctrl.gains_file.vehicle.name
        tel_c = start_telemetry(name, corner.name, "ctrl", [ZENOH_ENDPOINT], None, wait_s=10.0)
        tel_p = start_telemetry(name, corner.name, "plant", [ZENOH_ENDPOINT], None, wait_s=10.0)
    from can_db.buslog import BusLog
    from controller.assembly import build_service
    from controller.sdnotify import Notifier

    lbus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    log = BusLog(out / BUS_LOG)
    notifier = can.Notifier(lbus, [log.rx])
    stop = threading.Event()
    from dataclasses import replace

    sc = replace(sc, setup=replace(sc.setup, period=1.0 / run.rate))
    # the deployed service, housekeeping thread included (its journal's warnings on this process's stderr; no
    # sd_notify socket here): only the loop runs on a thread of its own instead of the main one
    ctrl_log = get_logger("qcar-ctrl (in-process)")
    ctrl_log.setLevel(logging.WARNING)
    with build_service(ctrl, cbus, ctrl_log, telemetry=tel_c, lockstep=run.lockstep, gains_path=run.gains,
                       notifier=Notifier(address="")) as built:
        th = threading.Thread(target=built.service.run, args=(stop.is_set,), name="qcar-ctrl-loop", daemon=True)
        th.start()
        time.sleep(0.2)
        try:
            summary = BusPlant(sc, pbus, BusOptions(corner=corner, lockstep=run.lockstep), telemetry=tel_p).run()
        finally:
            stop.set()
            th.join(timeout=5)
            if tel_p is not None:
                tel_p.close()
            pbus.shutdown()
    time.sleep(0.05)  # the listener's thread takes the last frames off the virtual bus
    notifier.stop()
    lbus.shutdown()
    log.close()
    say(f"bus log {out / BUS_LOG}: logged {log.written} frames, dropped {log.dropped}")
    return summary, built.stats()


