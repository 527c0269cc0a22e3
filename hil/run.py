"""Running one bench: the controller and the plant as two processes on the tier-2 bus, or in-process.

The recorder (``qcar-record``) is started around the run when ``--record`` asks for it,
and a stall witness (:mod:`qcar_rt.witness`) around every run, so the verdict can tell
the host's stalls from the plant's own lateness (:mod:`hil.verdict`).

Real time (:func:`rt_options`): unless ``--no-rt``, the plant gets what a HIL plant
gets: SCHED_FIFO :data:`PLANT_PRIO` above the controller's :data:`CTRL_PRIO`,
mlockall, and where there are two CPUs or more the last one to itself; the controller
(as its unit deploys it: SCHED_FIFO, mlockall) and the bench's helpers (bus logger,
recorder) share the others. The witness watches every CPU, above both.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import IO, Any

from qcar_rt.log import get_logger

GROUP = "239.74.163.21"
PORT = 43521
ZENOH_ENDPOINT = "tcp/127.0.0.1:47521"  # the recorder listens here (loopback, scouting off)
#: Every frame of a bench run, in candump -L form (``cantools decode can_db/qcar.dbc < OUT/bus.log``).
BUS_LOG = "bus.log"
#: SCHED_FIFO priorities of a bench run: the plant (the reference) above the controller.
PLANT_PRIO = 60
CTRL_PRIO = 50
WITNESS = "witness.json"


say = get_logger("qcar-bench").info


def drain_lines(pipe: IO[str] | None, sink: list[str]) -> threading.Thread:
    """Read ``pipe`` into ``sink`` line by line until EOF, in a thread: a child must never block on a full pipe
    (a plant's summary lists every overrun and can be far larger than a pipe's 64 KiB; a controller logs each
    mode change)."""
    assert pipe is not None

    def run() -> None:
        for line in pipe:
            sink.append(line)

    th = threading.Thread(target=run, daemon=True)
    th.start()
    return th


def rt_options(cpus: list[int]) -> tuple[list[str], list[str], list[int]]:
    """The plant's and the controller's real-time options on ``cpus``, and the CPUs left for the helpers.

    With two CPUs or more the plant takes the last to itself; the controller is pinned
    to the first, and the helpers may use every CPU but the plant's.
    """
    plant = ["--sched-fifo", str(PLANT_PRIO), "--mlockall"]
    ctrl = ["--sched-fifo", str(CTRL_PRIO), "--mlockall"]
    if len(cpus) < 2:
        return plant, ctrl, cpus
    return [*plant, "--cpu", str(cpus[-1])], [*ctrl, "--cpu", str(cpus[0])], cpus[:-1]


def wait_line(p: subprocess.Popen[str], stream: str, needle: str, timeout: float = 120.0,
              sink: list[str] | None = None) -> None:
    """Read ``p``'s ``stream`` ("stdout" or "stderr") until a line holds ``needle``; raise if it ends first.

    The lines read go to ``sink`` when one is given (a caller that keeps the process's log).
    """
    pipe = p.stdout if stream == "stdout" else p.stderr
    assert pipe is not None
    end = time.monotonic() + timeout
    seen: list[str] = [] if sink is None else sink
    while time.monotonic() < end:
        line = pipe.readline()
        if not line:
            raise RuntimeError(f"process {p.pid} ended before '{needle}': {''.join(seen)}")
        seen.append(line)
        if needle in line:
            return
    raise RuntimeError(f"no '{needle}' within {timeout:g} s: {''.join(seen)}")


def end_process(p: subprocess.Popen[Any], timeout: float, sig: int = signal.SIGTERM) -> bool:
    """Send ``sig`` to ``p`` if it still runs and wait up to ``timeout`` s; kill and reap it if it does not end.

    True if it ended by itself. (It waits, it does not read: a caller whose pipes another thread drains, or
    whose child writes little, is safe.)
    """
    if p.poll() is None:
        p.send_signal(sig)
    try:
        p.wait(timeout=timeout)
        return True
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait()
        return False


def kill_left(*procs: subprocess.Popen[Any] | None) -> None:
    """Kill and reap each helper a failed run left running (None: never started, or already stopped)."""
    for p in procs:
        if p is not None and p.poll() is None:
            p.kill()
            p.wait()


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


def run_processes(args: argparse.Namespace, out: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    bus = ["--interface", "udp_multicast", "--iface", GROUP, "--port", str(PORT)]
    logger = start_bus_logger(bus, out)
    try:
        return _run_processes(args, out, bus)
    finally:
        if logger.poll() is None:
            say(f"bus log {out / BUS_LOG}: {stop_bus_logger(logger)}")


def _run_processes(args: argparse.Namespace, out: Path, bus: list[str]) -> tuple[dict[str, Any], dict[str, Any]]:
    tel = ["--zenoh-connect", ZENOH_ENDPOINT] if args.record else []
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    stats_file = out / "ctrl-stats.json"
    plant_rt, ctrl_rt = (args.rt_plant, args.rt_ctrl) if not args.no_rt else ([], [])
    argv = [sys.executable, "-m", "controller.cli", *bus, "--gains", args.gains, "--rate", str(args.rate),
            "--stats-json", str(stats_file), *tel, *(["--allow-uncertified"] if args.allow_uncertified else []),
            *(["--lockstep"] if args.lockstep else []), *ctrl_rt, *args.ctrl_opt]
    ctrl = subprocess.Popen(argv, stderr=subprocess.PIPE, text=True, env=env)
    log: list[str] = []
    reader: threading.Thread | None = None
    try:
        assert ctrl.stderr is not None
        for line in ctrl.stderr:
            log.append(line)
            if "ready:" in line:
                break
        else:
            raise RuntimeError("qcar-ctrl did not start: " + "".join(log))
        reader = drain_lines(ctrl.stderr, log)
        say(f"controller up (pid {ctrl.pid}); running the plant for the scenario ...")
        plant = subprocess.run([sys.executable, "-m", "plant_emulator.cli", "run", *bus, "--scenario", args.scenario,
                                "--rate", str(args.rate), "--json", *tel,
                                *(["--lockstep"] if args.lockstep else []), *plant_rt, *args.plant_opt],
                               capture_output=True, text=True, env=env)
        if plant.returncode != 0:
            raise RuntimeError("qcar-plant failed: " + plant.stderr.strip())
    finally:
        end_process(ctrl, 30)
        if reader is not None:
            reader.join(timeout=10)
        else:
            log.append(ctrl.stderr.read() if ctrl.stderr is not None else "")
        (out / "ctrl.log").write_text("".join(log))
    return json.loads(plant.stdout), json.loads(stats_file.read_text())


def run_in_process(args: argparse.Namespace, out: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    import can

    from can_db import Corner, Node, receive_ids
    from controller.core import ControllerParams, SuspensionController
    from plant_emulator.busmode import BusOptions, BusPlant
    from plant_emulator.scenario import load_scenario
    from qcar_model.gainsfile import load_gains

    channel = f"qcar-bench-{os.getpid()}"
    corner = Corner.FL
    ctrl = SuspensionController(load_gains(args.gains), ControllerParams(corner, args.rate))
    ctrl.configure()
    cbus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False,
                   can_filters=[{"can_id": i, "can_mask": 0x7FF} for i in receive_ids(Node.CTRL, corner)])
    pbus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False,
                   can_filters=[{"can_id": i, "can_mask": 0x7FF} for i in receive_ids(Node.PLANT, corner)])
    tel_c = tel_p = None
    if args.record:
        from telemetry.publisher import start_telemetry

        name = ctrl.gains_file.vehicle.name
        tel_c = start_telemetry(name, corner.name, "ctrl", [ZENOH_ENDPOINT], None, wait_s=10.0)
        tel_p = start_telemetry(name, corner.name, "plant", [ZENOH_ENDPOINT], None, wait_s=10.0)
    from can_db.buslog import BusLog
    from controller.assembly import build_service
    from controller.sdnotify import Notifier
    from qcar_rt.log import get_logger

    lbus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    log = BusLog(out / BUS_LOG)
    notifier = can.Notifier(lbus, [log.rx])
    stop = threading.Event()
    sc = load_scenario(args.scenario)
    from dataclasses import replace

    sc = replace(sc, setup=replace(sc.setup, period=1.0 / args.rate))
    # the deployed service, housekeeping thread included (its journal's warnings on this process's stderr; no
    # sd_notify socket here): only the loop runs on a thread of its own instead of the main one
    ctrl_log = get_logger("qcar-ctrl (in-process)")
    ctrl_log.setLevel(logging.WARNING)
    with build_service(ctrl, cbus, ctrl_log, telemetry=tel_c, lockstep=args.lockstep, gains_path=args.gains,
                       notifier=Notifier(address="")) as built:
        th = threading.Thread(target=built.service.run, args=(stop.is_set,), name="qcar-ctrl-loop", daemon=True)
        th.start()
        time.sleep(0.2)
        try:
            summary = BusPlant(sc, pbus, BusOptions(corner=corner, lockstep=args.lockstep), telemetry=tel_p).run()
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


