"""``qcar-plant``: the quarter-car emulator on a CAN bus, offline runs and the paper's tables.

    qcar-plant [run] --iface vcan0 --scenario FILE [--interface socketcan] [--lockstep] [--json]
    qcar-plant offline --scenario FILE [--gains FILE ...] [--json]
    qcar-plant table [--json] [--seeds 10] [--fault 0.1] [--convention paper|physical] [--gains FILE ...]
    qcar-plant replay bus.log --scenario FILE [--json]
    qcar-plant scenarios

Exit codes: 0 ok, 1 the run failed (bus error), 2 bad input (one line naming the
file or field).
"""

from __future__ import annotations

# isort: off
import sys

from qcar_rt.lean import defer_mf4_backend

if __name__ == "__main__" or sys.argv[0].endswith("qcar-plant"):  # the program, not a library import
    defer_mf4_backend()  # before anything imports python-can: its MF4 backend only when a log needs it
# isort: on
import argparse
import gc
import json
import math
from dataclasses import replace
from typing import Any

from can_db import Corner, Node, receive_ids
from plant_emulator.scenario import Scenario, ScenarioError, load_scenario, shipped_full_scenarios, shipped_scenarios
from qcar_rt.log import get_logger
from qcar_rt.signals import StopFlag
from qcar_rt.timing import RATE_MAX_HZ, RATE_MIN_HZ
from qcar_rt.version import add_version

COMMANDS = ("run", "offline", "table", "replay", "scenarios", "figures")
#: --kernel choices, as plant_emulator.sim.KERNELS (not imported here: --help stays light).
KERNEL_CHOICES = ("auto", "compiled", "frame", "substep")
KERNEL_HELP = ("physics kernel: 'compiled' (numba, the 'fast' extra), 'frame' or 'substep' (numpy, the latter the "
               "reference); 'auto' (default) is 'compiled' where numba is installed, else 'frame'")


_log = get_logger("qcar-plant")
_err = _log.warning  # refused input, failed settings
_progress = _log.info


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="qcar-plant",
        description="Quarter-car emulator (eq. 1): road, masses, actuator delay and fault. Without a command, "
                    "'run' is assumed: the emulator runs as a peer on a CAN bus.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="Shipped scenarios: " + ", ".join(shipped_scenarios()) + " (pass the name or a file).",
    )
    add_version(p)
    sub = p.add_subparsers(dest="command")
    run = sub.add_parser("run", help="run a scenario on a CAN bus (default command)")
    run.add_argument("--iface", help="CAN channel, e.g. vcan0 (udp_multicast: the group address)")
    run.add_argument("--interface", help="python-can interface (default: python-can config, else socketcan)")
    run.add_argument("--port", type=int, help="udp_multicast port (python-can default otherwise)")
    run.add_argument("--scenario", required=True, help="scenario TOML file or shipped name (with --vehicle full: a "
                     "full-vehicle scenario file, kind = \"full-vehicle\", or a shipped one: "
                     + ", ".join(shipped_full_scenarios()) + ")")
    run.add_argument("--vehicle", choices=("quarter", "full"), default="quarter",
                     help="quarter: one corner (default); full: the 7-DOF car of qcar_model/data/full_vehicle.toml, "
                     "all four corners' frames, CAN FD (docs/full-vehicle.md)")
    run.add_argument("--can-fd", action="store_true",
                     help="send and read CAN FD frames with bit-rate switching (implied by --vehicle full)")
    run.add_argument("--corner", default="FL", help="FL, FR, RL or RR (frame id offset), default FL")
    run.add_argument("--duration", type=float, help="override the scenario duration, s")
    run.add_argument("--rate", type=float, help="override the state frame rate, Hz (e.g. 100 in a slow VM)")
    run.add_argument("--lockstep", action="store_true",
                     help="wait for the answer to each state frame: deterministic, not real time")
    run.add_argument("--lockstep-wait", type=float, default=2.0, help="seconds to wait per answer (lock-step)")
    run.add_argument("--sched-fifo", type=int, metavar="PRIO",
                     help="run the plant's loop SCHED_FIFO at this priority, helper threads one below (real time)")
    run.add_argument("--mlockall", action="store_true", help="lock all pages in memory")
    run.add_argument("--cpu", type=int, help="pin the plant to this CPU (e.g. the one qcar-ctrl --cpu leaves free)")
    run.add_argument("--strict-rt", action="store_true",
                     help="exit 2 if --sched-fifo, --mlockall or --cpu cannot be applied "
                          "(default: report it and run on)")
    run.add_argument("--slow-us", type=float, default=0.0, metavar="US",
                     help="busy-wait this many microseconds every frame: a plant that cannot keep time, to test "
                          "that qcar-bench refuses to score it (default 0)")
    run.add_argument("--kernel", choices=KERNEL_CHOICES, default="auto", help=KERNEL_HELP)
    run.add_argument("--json", action="store_true", help="print the summary as JSON on stdout")
    run.add_argument("--log-bus", metavar="FILE",
                     help="log every frame received and sent to FILE (.log = candump -L, .asc, .blf); written by a "
                     "helper thread from a bounded queue, never blocking the plant's loop")
    run.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    from telemetry.zconfig import add_arguments

    add_arguments(run)

    off = sub.add_parser("offline", help="run a scenario in-process (no bus), passive and with gains files")
    off.add_argument("--scenario", required=True, help="scenario TOML file or shipped name")
    off.add_argument("--gains", action="append", default=[], help="gains file (repeatable); passive always runs")
    off.add_argument("--duration", type=float, help="override the scenario duration, s")
    off.add_argument("--rate", type=float, help="override the controller rate, Hz")
    off.add_argument("--kernel", choices=KERNEL_CHOICES, default="auto", help=KERNEL_HELP)
    off.add_argument("--json", action="store_true", help="print JSON on stdout")

    from plant_emulator.table import DEFAULT_SEEDS as TABLE_SEEDS

    tab = sub.add_parser("table", help="reproduce the paper's Tables II-IV (mean over seeds)")
    tab.add_argument("--seeds", type=int, default=TABLE_SEEDS,
                     help=f"random-road samples per row (default {TABLE_SEEDS}; row r, sample s has seed 1000 r + s)")
    tab.add_argument("--duration", type=float, default=100.0, help="seconds per run (paper: 100)")
    tab.add_argument("--fault", type=float, default=0.1, help="actuator effectiveness m_a for the active columns")
    tab.add_argument("--convention", choices=("paper", "physical"), default="paper",
                     help="random-road scaling (see plant_emulator/roads.py)")
    tab.add_argument("--substeps", type=int, default=10, help="RK4 steps per 1 ms frame (default 10 = 10 kHz)")
    tab.add_argument("--gains", action="append", default=[], help="further gains files to add as columns")
    tab.add_argument("--kernel", choices=KERNEL_CHOICES, default="auto", help=KERNEL_HELP)
    tab.add_argument("--json", action="store_true", help="print the rows as JSON on stdout")
    tab.add_argument("--workers", type=int, default=None, metavar="N",
                     help="the table's rows as tasks on N local Dask workers (default: one per CPU; 1: one after "
                     "another here)")
    tab.add_argument("--scheduler", default=None, metavar="ADDRESS",
                     help="a running Dask scheduler (tcp://HOST:PORT) for the rows")

    rep = sub.add_parser("replay", help="open loop: a run's recorded FORCE_CMDs (a bus log) through the physics",
                         description="Rebuild the bus plant's time line from its STATE frames in the log and drive "
                         "the scenario's physics with the recorded FORCE_CMDs, as the live plant applied them "
                         "(plant_emulator/replay.py); prints the metrics.")
    rep.add_argument("log", help="bus log of a run (qcar-bench's OUT/bus.log, qcar-plant --log-bus)")
    rep.add_argument("--scenario", required=True, help="the run's scenario (TOML file or shipped name)")
    rep.add_argument("--rate", type=float, help="the run's rate, Hz, if not the scenario's")
    rep.add_argument("--corner", default="FL", help="corner (default FL)")
    rep.add_argument("--kernel", choices=KERNEL_CHOICES, default="auto", help=KERNEL_HELP)
    rep.add_argument("--json", action="store_true", help="print JSON on stdout")

    sub.add_parser("scenarios", help="list the shipped scenarios")
    fg = sub.add_parser("figures", help="reproduce the paper's Figs. 3-10 as one HTML page with PNGs, each beside "
                                        "the claim it checks and the measured values (the 'report' extra)")
    fg.add_argument("--out", default="out/figures", help="output folder (default out/figures)")
    return p


def _kernel(args: argparse.Namespace) -> str:
    """The kernel --kernel stands for; ValueError (one line, what to install) if it cannot be had."""
    from plant_emulator.sim import resolve_kernel

    return resolve_kernel(args.kernel)


def _scenario(args: argparse.Namespace) -> Scenario:
    sc = load_scenario(args.scenario, getattr(args, "duration", None))  # the road is made for the run's length
    setup = replace(sc.setup, kernel=_kernel(args))
    if getattr(args, "rate", None) is not None:
        from plant_emulator.scenario import SCENARIO_RANGES

        rng = SCENARIO_RANGES["scenario.period"]  # the option is the period's range, in Hz
        assert rng.lo is not None and rng.hi is not None
        if not (math.isfinite(args.rate) and 1.0 / rng.hi <= args.rate <= 1.0 / rng.lo):
            raise ScenarioError(f"--rate: must be in [{1.0 / rng.hi:g}, {1.0 / rng.lo:g}] Hz, got {args.rate!r}")
        setup = replace(setup, period=1.0 / args.rate)
    return replace(sc, setup=setup)


def _print_metrics(name: str, m: dict[str, Any]) -> None:
    print(f"{name:<28} rms accel {m['rms_accel']:.4g} m/s^2  peak {m['peak_accel']:.4g}  "
          f"rms stroke {m['rms_stroke']:.4g} m  peak stroke/zmax {m['peak_stroke_ratio']:.3f}  "
          f"rms tyre load {m['rms_tire']:.4g}  peak {m['peak_tire_ratio']:.3f}  "
          f"rms force {m['rms_force']:.4g} N  peak {m['peak_force']:.4g} N")


def _plant_telemetry(args: argparse.Namespace, vehicle_name: str, corner: str) -> Any:
    """The plant's publisher for one corner (the plant is not real-time critical at start-up: zenoh may take 10 s)."""
    from telemetry.publisher import start_telemetry

    return start_telemetry(args.vehicle_name or vehicle_name, corner, "plant", args.zenoh_connect, args.zenoh_config,
                           log=lambda m: _progress(f"telemetry: {m}"), wait_s=10.0)


def cmd_run_full(args: argparse.Namespace) -> int:
    """``run --vehicle full``: the full vehicle's plant for four controllers (plant_emulator.fullbus)."""
    from can_db.bus import BusConfigError, open_bus
    from plant_emulator.fullcar import FullCarError
    from plant_emulator.fullscenario import full_scenario
    from qcar_model.fullcar import load_full_vehicle
    from qcar_rt import rtsetup

    try:
        sc = full_scenario(args.scenario, args.duration)
        rate = 1000.0 if args.rate is None else args.rate
        if not (math.isfinite(rate) and RATE_MIN_HZ <= rate <= RATE_MAX_HZ):
            raise FullCarError(f"--rate: must be in [{RATE_MIN_HZ:g}, {RATE_MAX_HZ:g}] Hz, got {args.rate!r}")
        if args.log_bus or args.slow_us:
            raise FullCarError("--log-bus and --slow-us are not yet supported with --vehicle full")
        from plant_emulator.fullbus import FullBusPlant

        vehicle = load_full_vehicle()
    except (FullCarError, ValueError) as exc:
        _err(str(exc))
        return 2
    rt_lines = [rtsetup.cpu_affinity(args.cpu), rtsetup.mlockall(args.mlockall),
                rtsetup.helper_priority(args.sched_fifo), rtsetup.switch_interval(args.sched_fifo is not None)]
    extra = {"port": args.port} if args.port else {}
    ids = [i for c in Corner for i in receive_ids(Node.PLANT, c)]
    try:
        bus = open_bus(args.iface, args.interface, ids, **extra)
    except BusConfigError as exc:
        _err(str(exc))
        return 2
    stop = StopFlag()
    telemetry: dict[str, Any] = {}
    if args.telemetry or args.zenoh_connect or args.zenoh_config:
        from telemetry.zconfig import ZenohConfigError

        try:  # one publisher per corner, as four quarter-car plants would publish
            for c in Corner:
                telemetry[c.name] = _plant_telemetry(args, vehicle.name, c.name)
        except ZenohConfigError as exc:
            _err(str(exc))
            bus.shutdown()
            return 2

    def close_telemetry() -> None:
        for tel in telemetry.values():
            tel.close()

    try:
        plant = FullBusPlant(sc, vehicle, bus, period=1.0 / rate, lockstep=args.lockstep,
                             lockstep_wait=args.lockstep_wait, progress=None if args.quiet else _progress,
                             telemetry=telemetry)
    except FullCarError as exc:
        bus.shutdown()
        close_telemetry()
        _err(str(exc))
        return 2
    rt_lines += [rtsetup.gc_freeze(True), rtsetup.loop_priority(args.sched_fifo)]  # collect below the loop's priority
    if args.strict_rt and rtsetup.failures(rt_lines):
        _err(f"--strict-rt: {rtsetup.failures(rt_lines)[0]}; not starting")
        bus.shutdown()
        close_telemetry()
        return 2
    if not args.quiet:
        for line in rt_lines:
            _progress(line)
        _progress(f"ready: full vehicle '{vehicle.name}', scenario '{sc.name}' on {bus.channel_info}, four corners, "
                  f"{rate:g} Hz, CAN FD, {sc.duration:g} s{' (lock-step)' if args.lockstep else ''}")
    try:
        summary = plant.run(lambda: bool(stop))
    finally:
        bus.shutdown()
        close_telemetry()
    if telemetry:
        summary["telemetry"] = {c: tel.stats() for c, tel in telemetry.items()}
    summary["stopped_by_signal"] = bool(stop)
    summary["rt"] = rt_lines
    if args.json:
        print(json.dumps(summary))
    else:
        got = summary["scores"]
        print(f"{sc.name} (bus): heave {got.get('heave_w_rms', 0):.4g} m/s^2 (Wk), pitch "
              f"{got.get('pitch_w_rms', 0):.4g}, roll {got.get('roll_w_rms', 0):.4g} rad/s^2 (We); "
              f"command timeouts {summary['cmd_timeouts']}")
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    if args.vehicle == "full":
        return cmd_run_full(args)
    from can_db.bus import BusConfigError, open_bus
    from plant_emulator.busmode import BusOptions, BusPlant
    from qcar_rt import rtsetup
    from qcar_rt.files import FileProblemError, writable_output

    try:
        sc = _scenario(args)
        corner = Corner.parse(args.corner)
        if not (0.0 <= args.slow_us < 1e6):
            raise ValueError(f"--slow-us must be in [0, 1e6), got {args.slow_us!r}")
        if args.log_bus:
            writable_output(args.log_bus, "--log-bus")
    except (ScenarioError, ValueError, FileProblemError) as exc:
        _err(str(exc))
        return 2
    # before any thread exists, so the telemetry threads inherit SCHED_FIFO one below the loop (qcar_rt.rtsetup)
    rt_lines = [rtsetup.cpu_affinity(args.cpu), rtsetup.mlockall(args.mlockall),
                rtsetup.helper_priority(args.sched_fifo), rtsetup.switch_interval(args.sched_fifo is not None)]
    if args.strict_rt and rtsetup.failures(rt_lines):
        _err(f"--strict-rt: {rtsetup.failures(rt_lines)[0]}; not starting")
        return 2
    extra = {"port": args.port} if args.port else {}
    try:
        bus = open_bus(args.iface, args.interface, receive_ids(Node.PLANT, corner), **extra)
    except BusConfigError as exc:
        _err(str(exc))
        return 2
    stop = StopFlag()
    opts = BusOptions(corner=corner, lockstep=args.lockstep, lockstep_wait=args.lockstep_wait,
                      slow_s=args.slow_us * 1e-6)
    telemetry = None
    if args.telemetry or args.zenoh_connect or args.zenoh_config:
        from telemetry.zconfig import ZenohConfigError

        try:
            telemetry = _plant_telemetry(args, sc.setup.vehicle.name, corner.name)
        except ZenohConfigError as exc:
            _err(str(exc))
            bus.shutdown()
            return 2
    plant = BusPlant(sc, bus, opts, progress=None if args.quiet else _progress, telemetry=telemetry, fd=args.can_fd)
    if args.log_bus:
        from can_db.buslog import BusLog, BusLogError, log_channel_name

        try:
            plant.bus_log = BusLog(args.log_bus, log_channel_name(args.iface))
        except BusLogError as exc:
            _err(str(exc))
            bus.shutdown()
            if telemetry is not None:
                telemetry.close()
            return 2
    # no full collection mid-run; the start-up one below the loop's priority (qcar_rt.rtsetup.gc_freeze)
    rt_lines += [rtsetup.gc_freeze(True), rtsetup.loop_priority(args.sched_fifo)]
    if args.strict_rt and rtsetup.failures(rt_lines):
        _err(f"--strict-rt: {rtsetup.failures(rt_lines)[0]}; not starting")
        bus.shutdown()
        if telemetry is not None:
            telemetry.close()
        return 2
    if not args.quiet:
        for line in rt_lines:
            _progress(line)
        _progress(f"ready: scenario '{sc.name}' on {bus.channel_info}, corner {corner.name}, "
                  f"{1 / sc.setup.period:g} Hz (physics {sc.setup.internal_rate / 1e3:g} kHz, "
                  f"{sc.setup.kernel} kernel), "
                  f"{sc.setup.duration:g} s"
                  f"{' (lock-step)' if args.lockstep else ''}")
    try:
        summary = plant.run(lambda: bool(stop))
    finally:
        bus.shutdown()
        if telemetry is not None:
            telemetry.close()
    if telemetry is not None:
        summary["telemetry"] = telemetry.stats()
    if plant.bus_log is not None:
        dropped = plant.bus_log.close()
        summary["bus_log"] = {"path": args.log_bus, "written": plant.bus_log.written, "dropped": dropped}
    summary["stopped_by_signal"] = bool(stop)
    summary["rt"] = rt_lines  # what was asked for and granted (qcar_rt.rtsetup lines)
    summary["gc_pending"] = rtsetup.gc_pending()
    summary["gc_cycles_at_end"] = gc.collect()  # reference cycles the run left behind (collection was off)
    if args.json:
        print(json.dumps(summary))
    else:
        _print_metrics(f"{sc.name} (bus)", summary["metrics"])
        f = summary["frames"]
        print(f"frames sent {f['sent']}, force frames ok {f['received_ok']}, rejected {f['rejected']}, "
              f"largest command age {summary['cmd_age_max_s']} s, command timeouts {summary['cmd_timeouts']}")
    return 0


def cmd_offline(args: argparse.Namespace) -> int:
    from plant_emulator.offline import Passive, Pdc, simulate
    from qcar_model.gainsfile import GainsFileError, load_gains

    try:
        sc = _scenario(args)
        files = [load_gains(g) for g in args.gains]
    except (ScenarioError, GainsFileError, ValueError) as exc:
        _err(str(exc))
        return 2
    results: dict[str, Any] = {}
    m, _ = simulate(sc.setup, Passive(1))
    results["passive"] = m.lane(0)
    for f in files:
        try:
            ctrl = Pdc.from_files([f])
        except ValueError as exc:
            _err(str(exc))
            return 2
        m, _ = simulate(sc.setup, ctrl)
        results[f.path] = m.lane(0)
    if args.json:
        print(json.dumps({"scenario": sc.name, "results": results}))
    else:
        for name, met in results.items():
            _print_metrics(name, met)
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    from can_db.buslog import BusLogError, read_log
    from plant_emulator.replay import PlantReplayError, replay_plant

    try:
        sc = _scenario(args)
        corner = Corner.parse(args.corner)
        res = replay_plant(read_log(args.log), sc, corner)
    except (ScenarioError, BusLogError, PlantReplayError, ValueError) as exc:
        _err(str(exc))
        return 2
    if args.json:
        print(json.dumps(res))
    else:
        print(f"{args.log}: {res['commands']} valid commands over {res['states']} STATE frames")
        _print_metrics(f"{sc.name} (replayed)", res["metrics"])
    return 0


def cmd_table(args: argparse.Namespace) -> int:
    from plant_emulator.table import format_table, run_table
    from qcar_model.gainsfile import GainsFileError, load_gains
    from qcar_rt.campaign import CampaignError

    if args.seeds < 1 or not args.duration > 0 or not 0 <= args.fault <= 1 or args.substeps < 1 or \
            (args.workers is not None and args.workers < 1):
        _err("need --seeds >= 1, --duration > 0, --fault in [0, 1], --substeps >= 1, --workers >= 1")
        return 2
    import os

    try:
        extra = [load_gains(g) for g in args.gains]
        run = run_table(extra, args.seeds, args.duration, args.fault, args.convention, args.substeps, _progress,
                        kernel=_kernel(args), workers=args.workers or (os.cpu_count() or 1),
                        scheduler=args.scheduler)
    except (GainsFileError, ValueError, CampaignError) as exc:
        _err(str(exc))
        return 2
    if args.json:
        print(json.dumps({"seeds": run.seeds, "duration": run.duration, "fault": run.fault,
                          "convention": run.convention, "kernel": run.kernel, "wall_s": run.wall_s, "rows": run.rows}))
    else:
        print(format_table(run))
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] not in COMMANDS and argv[0] not in ("-h", "--help", "--version"):
        argv.insert(0, "run")
    args = build_parser().parse_args(argv)
    if args.command is None:
        build_parser().print_help()
        return 2
    if args.command == "scenarios":
        for name, path in shipped_scenarios().items():
            print(f"{name:<26} {path}")
        for name, path in shipped_full_scenarios().items():
            print(f"{name:<26} {path}  (--vehicle full)")
        return 0
    if args.command == "figures":
        return cmd_figures(args)
    return {"run": cmd_run, "offline": cmd_offline, "table": cmd_table, "replay": cmd_replay}[args.command](args)


def cmd_figures(args: argparse.Namespace) -> int:
    from plant_emulator.figures import FiguresError, build
    from qcar_rt.files import FileProblemError, writable_folder

    try:
        out = writable_folder(args.out, "--out")
        page, pngs, claims = build(out)
    except (FiguresError, FileProblemError) as exc:
        _err(str(exc))
        return 2
    for claim, measured, ok in claims:
        print(f"{'holds' if ok else 'DOES NOT HOLD':<14}{claim}: {measured}")
    print(f"wrote {page} ({len(pngs)} figures, also {out}/fig-*.png)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
