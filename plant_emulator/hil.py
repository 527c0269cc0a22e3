"""``qcar-bench``: run qcar-ctrl and qcar-plant against each other on a scenario and score the run.

    qcar-bench --gains gains.toml [--scenario iso_c_physical] [--out out/] [--in-process] [--json]

Where it can (root, ``unshare`` and ``ip`` present) the bench re-executes itself in a
private network namespace that has only ``lo`` (``unshare -n``), routes multicast to
``lo`` and starts the controller and the plant there as two OS processes on the
tier-2 ``udp_multicast`` bus — nothing reaches the host's network. Elsewhere (or with
``--in-process``) both run in this process on python-can's ``virtual`` bus, in two
threads (expect more overruns: they share one interpreter).

The score: the plant's bus-mode metrics beside the offline run of the same scenario
with the same gains and the passive car, the controller's timing statistics, and
whether the paper's constraints held. Everything goes to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

GROUP = "239.74.163.21"
PORT = 43521
ZENOH_ENDPOINT = "tcp/127.0.0.1:47521"  # the recorder listens here (loopback, scouting off)
INSIDE_FLAG = "--inside-netns"


def _say(msg: str) -> None:
    print(f"qcar-bench: {msg}", file=sys.stderr, flush=True)


def private_ns_possible() -> bool:
    return os.geteuid() == 0 and shutil.which("unshare") is not None and shutil.which("ip") is not None


def only_lo() -> bool:
    return [n for _, n in socket.if_nameindex()] == ["lo"]


def setup_lo() -> None:
    for argv in (["link", "set", "lo", "up"], ["link", "set", "lo", "multicast", "on"],
                 ["route", "add", "224.0.0.0/4", "dev", "lo"]):
        subprocess.run(["ip", *argv], check=True, capture_output=True)


def _start_recorder(out: Path) -> subprocess.Popen[str]:
    rec = subprocess.Popen([sys.executable, "-m", "telemetry.recorder", "--out", str(out / "run.rrd"), "--listen",
                            ZENOH_ENDPOINT], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                           env=dict(os.environ, PYTHONUNBUFFERED="1"))
    assert rec.stdout is not None
    if rec.stdout.readline().strip() != "ready":
        _, err = rec.communicate(timeout=30)
        raise RuntimeError("qcar-record did not start: " + err.strip())
    _say(f"recording telemetry to {out / 'run.rrd'}")
    return rec


def _stop_recorder(rec: subprocess.Popen[str], out: Path) -> None:
    rec.send_signal(signal.SIGINT)
    _, err = rec.communicate(timeout=60)
    (out / "record.log").write_text(err)
    if rec.returncode != 0:
        raise RuntimeError("qcar-record failed: " + err.strip())


def _run_processes(args: argparse.Namespace, out: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    bus = ["--interface", "udp_multicast", "--iface", GROUP, "--port", str(PORT)]
    tel = ["--zenoh-connect", ZENOH_ENDPOINT] if args.record else []
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    stats_file = out / "ctrl-stats.json"
    argv = [sys.executable, "-m", "controller.cli", *bus, "--gains", args.gains, "--rate", str(args.rate),
            "--stats-json", str(stats_file), *tel, *args.ctrl_opt]
    ctrl = subprocess.Popen(argv, stderr=subprocess.PIPE, text=True, env=env)
    log = []
    try:
        assert ctrl.stderr is not None
        for line in ctrl.stderr:
            log.append(line)
            if "ready:" in line:
                break
        else:
            raise RuntimeError("qcar-ctrl did not start: " + "".join(log))
        _say(f"controller up (pid {ctrl.pid}); running the plant for the scenario ...")
        plant = subprocess.run([sys.executable, "-m", "plant_emulator.cli", "run", *bus, "--scenario", args.scenario,
                                "--rate", str(args.rate), "--json", *tel], capture_output=True, text=True, env=env)
        if plant.returncode != 0:
            raise RuntimeError("qcar-plant failed: " + plant.stderr.strip())
    finally:
        if ctrl.poll() is None:
            ctrl.send_signal(signal.SIGTERM)
        _, rest = ctrl.communicate(timeout=30)
        (out / "ctrl.log").write_text("".join(log) + (rest or ""))
    return json.loads(plant.stdout), json.loads(stats_file.read_text())


def _run_in_process(args: argparse.Namespace) -> tuple[dict[str, Any], dict[str, Any]]:
    import can

    from can_db import Corner, Kind
    from controller.core import ControllerParams, SuspensionController
    from controller.service import Service
    from plant_emulator.busmode import BusOptions, BusPlant
    from plant_emulator.scenario import load_scenario
    from qcar_model.gainsfile import load_gains

    channel = f"qcar-bench-{os.getpid()}"
    corner = Corner.FL
    ctrl = SuspensionController(load_gains(args.gains), ControllerParams(corner, args.rate))
    ctrl.configure()
    cbus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False,
                   can_filters=[{"can_id": i, "can_mask": 0x7FF} for i in ctrl.receive_ids])
    pbus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False,
                   can_filters=[{"can_id": k.frame_id(corner), "can_mask": 0x7FF}
                                for k in (Kind.FORCE_CMD, Kind.CTRL_STATUS)])
    tel_c = tel_p = None
    if args.record:
        from telemetry.publisher import Telemetry
        from telemetry.zconfig import factory

        zfac = factory([ZENOH_ENDPOINT], None)
        name = ctrl.gains_file.vehicle.name
        tel_c = Telemetry(name, corner.name, "ctrl", ("control", "timing"), zfac).start()
        tel_p = Telemetry(name, corner.name, "plant", ("truth",), zfac).start()
        tel_c.opened.wait(10.0)
        tel_p.opened.wait(10.0)
    svc = Service(ctrl, cbus, tel_c)
    stop = threading.Event()
    th = threading.Thread(target=svc.run, args=(stop.is_set,), name="qcar-ctrl-loop", daemon=True)
    th.start()
    time.sleep(0.2)
    sc = load_scenario(args.scenario)
    from dataclasses import replace

    sc = replace(sc, setup=replace(sc.setup, period=1.0 / args.rate))
    try:
        summary = BusPlant(sc, pbus, BusOptions(corner=corner), telemetry=tel_p).run()
    finally:
        stop.set()
        th.join(timeout=5)
        for tel in (tel_c, tel_p):
            if tel is not None:
                tel.close()
        cbus.shutdown()
        pbus.shutdown()
    return summary, svc.stats()


def _score(args: argparse.Namespace, plant: dict[str, Any], stats: dict[str, Any], where: str) -> dict[str, Any]:
    from dataclasses import replace

    from plant_emulator.offline import Passive, Pdc, simulate
    from plant_emulator.scenario import load_scenario
    from qcar_model.gainsfile import load_gains

    sc = load_scenario(args.scenario)
    setup = replace(sc.setup, period=1.0 / args.rate)
    passive, _ = simulate(setup, Passive(1))
    offline, _ = simulate(setup, Pdc.from_files([load_gains(args.gains)]))
    bus, off, pas = plant["metrics"], offline.lane(0), passive.lane(0)
    return {
        "scenario": sc.name, "gains": args.gains, "bus": where, "rate_hz": args.rate,
        "active_bus": bus, "active_offline": off, "passive": pas,
        "accel_ratio_bus_vs_passive": bus["rms_accel"] / pas["rms_accel"] if pas["rms_accel"] else None,
        "bus_vs_offline": bus["rms_accel"] / off["rms_accel"] - 1.0 if off["rms_accel"] else None,
        "constraints_ok": bool(bus["stroke_ok"] and bus["tire_ok"]),
        "ctrl": {k: stats[k] for k in ("cycles", "overruns", "overrun_ratio", "latency_us", "jitter_us",
                                       "compute_us", "rejected", "mode")},
        "plant_frames": plant["frames"],
    }


def _print(score: dict[str, Any], out: Path) -> None:
    rows = [("passive (offline)", score["passive"]), ("active, offline", score["active_offline"]),
            ("active, on the bus", score["active_bus"])]
    print(f"scenario {score['scenario']}, gains {score['gains']}, {score['rate_hz']:g} Hz, bus: {score['bus']}")
    print(f"{'':<28}{'rms accel':>12}{'peak accel':>12}{'rms stroke':>12}{'stroke/zmax':>12}{'rms tyre':>12}"
          f"{'tyre peak':>11}{'rms force':>11}")
    for name, m in rows:
        print(f"{name:<28}{m['rms_accel']:>12.4f}{m['peak_accel']:>12.4f}{m['rms_stroke']:>12.5f}"
              f"{m['peak_stroke_ratio']:>12.3f}{m['rms_tire']:>12.5f}{m['peak_tire_ratio']:>11.3f}"
              f"{m['rms_force']:>11.1f}")
    c = score["ctrl"]
    print(f"active/passive rms accel {score['accel_ratio_bus_vs_passive']:.3f}; bus vs offline "
          f"{score['bus_vs_offline'] * 100:+.1f} %; constraints {'held' if score['constraints_ok'] else 'VIOLATED'}")
    print(f"controller: {c['cycles']} cycles, overruns {c['overruns']} ({c['overrun_ratio'] * 100:.2f} %), "
          f"latency p50/p99 {c['latency_us']['p50']:.0f}/{c['latency_us']['p99']:.0f} us, rejected {c['rejected']}")
    rrd = f", {out}/run.rrd (open with `rerun {out}/run.rrd`)" if (out / "run.rrd").exists() else ""
    print(f"outputs: {out}/bench.json, {out}/plant-summary.json, {out}/ctrl-stats.json{rrd}")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="qcar-bench", description=(__doc__ or "").split("\n\n")[0].replace("``", ""),
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="Runs in a private network namespace when root (unshare -n), else in-process "
                                       "on the virtual bus.")
    p.add_argument("--gains", required=True, help="gains file for the controller")
    p.add_argument("--scenario", default="iso_c_physical", help="scenario file or shipped name")
    p.add_argument("--rate", type=float, default=1000.0, help="bus / loop rate, Hz (default 1000)")
    p.add_argument("--out", default="out", help="output folder (default out/)")
    p.add_argument("--in-process", action="store_true", help="use the in-process virtual bus, no namespace")
    p.add_argument("--json", action="store_true", help="print the score as JSON")
    p.add_argument("--record", action="store_true",
                   help="also run qcar-record and write OUT/run.rrd (needs the 'record' extra); open it with rerun")
    p.add_argument("--ctrl-opt", action="append", default=[],
                   help="extra qcar-ctrl option (repeatable), e.g. --ctrl-opt=--sched-fifo=50")
    p.add_argument(INSIDE_FLAG, action="store_true", help=argparse.SUPPRESS)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    from plant_emulator.scenario import ScenarioError, load_scenario
    from qcar_model.gainsfile import GainsFileError, load_gains

    try:
        load_gains(args.gains)
        load_scenario(args.scenario)
    except (GainsFileError, ScenarioError) as exc:
        _say(str(exc))
        return 2
    if not args.rate > 0:
        _say("--rate must be > 0")
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if not args.in_process and not args.inside_netns and not only_lo() and private_ns_possible():
        _say("starting a private network namespace (unshare -n) with only lo ...")
        return subprocess.run(["unshare", "-n", "--", sys.executable, "-m", "plant_emulator.hil", *argv,
                               INSIDE_FLAG]).returncode
    rec = None
    try:
        if args.record:
            rec = _start_recorder(out)
        if args.in_process or not only_lo():
            if not args.in_process:
                _say("no private network namespace here: running in-process on the virtual bus")
            plant, stats = _run_in_process(args)
            where = "virtual, in-process"
        else:
            if args.inside_netns:
                setup_lo()
            plant, stats = _run_processes(args, out)
            where = "udp_multicast, 2 processes, private netns"
        if rec is not None:
            _stop_recorder(rec, out)
            rec = None
    except (RuntimeError, OSError, subprocess.SubprocessError) as exc:
        _say(f"run failed: {exc}")
        return 1
    finally:
        if rec is not None and rec.poll() is None:
            rec.kill()
    (out / "plant-summary.json").write_text(json.dumps(plant, indent=1))
    if where.startswith("virtual"):  # the controller process writes its own otherwise
        from qcar_rt.stats import json_safe

        (out / "ctrl-stats.json").write_text(json.dumps(json_safe(stats), indent=1))
    score = _score(args, plant, stats, where)
    (out / "bench.json").write_text(json.dumps(score, indent=1))
    if args.json:
        print(json.dumps(score))
    else:
        _print(score, out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
