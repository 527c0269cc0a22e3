"""``qcar-ctrl``: the real-time suspension controller service.

    qcar-ctrl --iface vcan0 [--interface socketcan] --gains gains.toml [--rate 1000] [--corner FL]
              [--config /etc/qcar/ctrl.toml] [--sched-fifo 50] [--mlockall] [--cpu 1] [--stats-json FILE]
              [--log-bus FILE]

Start-up: check the gains file (one line naming the field on error, exit 2), open
the bus (exit 2 on error), report the real-time settings, ``READY=1``. SIGTERM or
SIGINT: zero force, final status frame, ``STOPPING=1``, timing statistics, exit 0.
SIGHUP: reload the gains file (checked again, switched between cycles, blended over
``RELOAD_RAMP_S``; refused with a warning if a check fails). Log lines carry journald
priorities when stderr is the journal (:mod:`qcar_rt.log`).
"""

from __future__ import annotations

# isort: off
import sys

from qcar_rt.lean import defer_mf4_backend

if __name__ == "__main__" or sys.argv[0].endswith("qcar-ctrl"):  # the program, not a library import
    defer_mf4_backend()  # before anything imports python-can: its MF4 backend only when a log needs it
# isort: on
import argparse
import json
import logging
import math
import signal
import threading
from dataclasses import replace
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING

from can_db import Corner
from controller.config import CtrlConfig, layered
from controller.core import ConfigError, ControllerParams, SuspensionController
from controller.trust import check_trust
from qcar_rt.log import get_logger
from qcar_rt.timing import RATE_MAX_HZ, RATE_MIN_HZ
from qcar_rt.version import add_version

if TYPE_CHECKING:
    from qcar_model.gainsfile import GainsFile
    from qcar_model.vehiclegains import VehicleGains


#: Configured by :func:`main` (:func:`qcar_rt.log.get_logger`): journald priorities under systemd.
log = logging.getLogger("qcar.qcar-ctrl")


def target_text() -> str:
    """The target ``qcar-vehicle.target`` that starts the four corners' instances."""
    from importlib import resources

    data = resources.files("controller") / "data"
    doc = Path(str(data / "qcar-ctrl.md")).resolve().as_uri()
    return (data / "qcar-vehicle.target").read_text().replace("{doc}", doc)


def unit_text() -> str:
    """The unit ``qcar-ctrl@.service``, with ExecStart this very qcar-ctrl and Documentation its deploy guide."""
    from importlib import resources

    data = resources.files("controller") / "data"
    exe = Path(sys.executable).parent / "qcar-ctrl"  # the entry point beside this interpreter (venv, pipx)
    exec_start = str(exe) if exe.is_file() else f"{sys.executable} -m controller.cli"
    doc = Path(str(data / "qcar-ctrl.md")).resolve().as_uri()
    return (data / "qcar-ctrl@.service").read_text().replace("{exec_start}", exec_start).replace("{doc}", doc)


def _report(lines: list[str]) -> None:
    """The real-time settings: one line each, a failed one as a warning."""
    from qcar_rt import rtsetup

    failed = set(rtsetup.failures(lines))
    for line in lines:
        (log.warning if line in failed else log.info)(line)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="qcar-ctrl",
        description="Real-time T-S fuzzy H-infinity suspension controller on a CAN bus (systemd Type=notify "
                    "service). Reads STATE and MASS frames, sends FORCE_CMD every cycle, CTRL_STATUS and CTRL_INFO "
                    "at their periods. Options override the config file, which overrides the defaults.",
        epilog="Modes: INIT -> ACTIVE after 5 valid states with no stale gap; DEGRADED after 3.5 periods "
               "without one (the command decays, tau 5 ms); FAILSAFE (zero force) when the state is 20 ms old; "
               "back to ACTIVE after 5 valid states. Signals: SIGTERM/SIGINT stop (zero force, exit 0); SIGHUP "
               "reloads the gains file (checked, then switched bumplessly; a bad file is refused, the old gains "
               "stay). Exit codes: 0 stopped by a signal or --duration, 1 runtime failure, 2 bad input.",
    )
    add_version(p)
    p.add_argument("--iface", help="CAN channel, e.g. vcan0 (default: python-can config CAN_CHANNEL)")
    p.add_argument("--interface", help="python-can interface name (default: python-can config, else socketcan)")
    p.add_argument("--port", type=int, help="udp_multicast port (tier-2 test bus)")
    p.add_argument("--gains", help="gains file written by qcar-synth (required here or in the config file)")
    p.add_argument("--vehicle-law", metavar="FILE",
                   help="a vehicle law (qcar-synth design --method vehicle): this corner's row of it acts on the "
                   "four corners' STATE frames while they and the other three controllers are current; the "
                   "--gains design acts otherwise (needs --corner; docs/full-vehicle.md)")
    p.add_argument("--rate", type=float, help=f"loop rate in Hz, {RATE_MIN_HZ:g} to {RATE_MAX_HZ:g} (default 1000)")
    p.add_argument("--corner", help="wheel corner FL|FR|RL|RR (frame-id offset, default FL)")
    p.add_argument("--force-limit", type=float, help="saturation |u| in N (default 8000, at most 8191.75)")
    p.add_argument("--config", help="TOML configuration file (default /etc/qcar/ctrl.toml if it exists)")
    p.add_argument("--sched-fifo", type=int, metavar="PRIO",
                   help="run the loop SCHED_FIFO at this priority (2-99) and every helper thread one below it")
    p.add_argument("--mlockall", action="store_true", default=None, help="lock all pages in memory")
    p.add_argument("--cpu", type=int, help="pin the loop to this CPU")
    p.add_argument("--strict-rt", action="store_true", default=None,
                   help="exit 2 if a requested --sched-fifo, --mlockall or --cpu cannot be applied "
                        "(default: report it and run on)")
    p.add_argument("--no-gc-freeze", dest="gc_freeze", action="store_false", default=None,
                   help="keep automatic garbage collection (default: collect, gc.freeze() and switch it "
                        "off before the loop)")
    p.add_argument("--fixed-phase", action="store_true", default=None,
                   help="run every cycle at its deadline (default: from the previous deadline on, answer this "
                        "corner's STATE as soon as it arrives; the rate stays fixed either way)")
    p.add_argument("--can-fd", action="store_true", default=None,
                   help="read and send CAN FD frames with bit-rate switching: the four-corner bus "
                        "(docs/full-vehicle.md; default: classic CAN, the quarter car's contract)")
    p.add_argument("--lockstep", action="store_true",
                   help="a lock-step bench's controller (qcar-plant run --lockstep): time is counted in this "
                        "corner's STATE frames, one period each, so a slow host does not make the states look "
                        "stale; never on a vehicle (the states then never go stale; controller/lockstep.py)")
    p.add_argument("--allow-uncertified", action="store_true", default=None,
                   help="run gains without a certificate (e.g. the paper's K_s, K_a); refused otherwise")
    p.add_argument("--stats-json", help="write the timing statistics here on exit")
    p.add_argument("--profile-cycle", action="store_true",
                   help="count the loop thread's CPU per stage of each cycle (wait, receive, update, send, "
                        "telemetry, journal and status frames, bookkeeping) into --stats-json's cycle_profile; "
                        "about 1 us a stage (a benchmark's option: bench/bench_cycle.py)")
    p.add_argument("--log-bus", metavar="FILE",
                   help="log every frame received and sent to FILE (.log = candump -L, .asc, .blf: python-can's "
                   "formats); written by a helper thread from a bounded queue, never blocking the loop")
    p.add_argument("--duration", type=float, help="stop by itself after this many seconds (benchmarks, tests)")
    from telemetry.zconfig import add_arguments

    add_arguments(p)
    p.add_argument("--print-unit", action="store_true", help="print the systemd unit qcar-ctrl@.service and exit")
    p.add_argument("--print-target", action="store_true",
                   help="print qcar-vehicle.target (the four corners' instances together) and exit")
    p.add_argument("--print-config", action="store_true", help="print an example ctrl.toml and exit")
    return p


def _controller(cfg: CtrlConfig) -> SuspensionController:
    from qcar_model.gainsfile import GainsFileError, load_gains

    if not cfg.gains:
        raise ConfigError("no gains file: give --gains FILE or ctrl.gains in the config file")
    try:
        gains = load_gains(cfg.gains)
    except GainsFileError as exc:
        raise ConfigError(str(exc)) from None
    try:
        corner = Corner.parse(cfg.corner)
    except ValueError as exc:
        raise ConfigError(f"corner: {exc}") from None
    params = ControllerParams(corner, cfg.rate, cfg.force_limit)  # bad options first: they are cheaper to fix
    law = _vehicle_law(cfg, corner, gains) if cfg.vehicle_law else None  # before the gains' own check's journal
    params = replace(params, certified=check_trust(gains, cfg.allow_uncertified, log.info, log.warning))
    ctrl = SuspensionController(gains, params, law)
    ctrl.configure()
    return ctrl


def _vehicle_law(cfg: CtrlConfig, corner: Corner, gains: GainsFile) -> VehicleGains:
    """The vehicle law of ``--vehicle-law``: readable, certified (re-checked in numpy, as ``qcar-synth verify``)
    and for the vehicle whose ``corner`` the ``--gains`` design was made for; one line otherwise."""
    import time

    from qcar_model.gainsfile import GainsFileError
    from qcar_model.vehiclegains import load_vehicle_gains
    from synth.vehicle_certificate import VehicleCertificateError, check_file

    assert cfg.vehicle_law is not None
    try:
        law = load_vehicle_gains(cfg.vehicle_law)
    except GainsFileError as exc:
        raise ConfigError(f"--vehicle-law: {exc}") from None
    want = law.vehicle.corner_vehicle(int(corner))
    have = gains.vehicle
    if any(abs(getattr(want, k) - getattr(have, k)) > 1e-6 * abs(getattr(want, k)) for k in ("ks", "cs", "kt")):
        raise ConfigError(f"--vehicle-law {law.path}: it is for {law.vehicle.name}, whose {corner.name} corner has "
                          f"ks {want.ks:g} N/m, cs {want.cs:g} N s/m, kt {want.kt:g} N/m; --gains {gains.path} is for "
                          f"ks {have.ks:g}, cs {have.cs:g}, kt {have.kt:g}: not the same car")
    if not law.certified:
        if not cfg.allow_uncertified:
            raise ConfigError(f"--vehicle-law {law.path}: not certified; --allow-uncertified runs it anyway")
        log.warning(f"WARNING: {law.path}: running an UNCERTIFIED vehicle law (--allow-uncertified)")
        return law
    t = time.perf_counter()
    try:
        check_file(law)
    except VehicleCertificateError as exc:
        raise ConfigError(f"--vehicle-law {law.path}: certificate does not hold: {exc}") from None
    fb = "its decentralised fallback" if law.fallback is not None else "the --gains design as its fallback"
    log.info(f"vehicle law {law.path}: row {corner.name} of 4 x 16, gamma {law.gamma:.4g}, d_bar "
             f"{law.dbar_s * 1e3:g} ms, m_a >= {law.fault_min:g} per corner, {fb}; certificates re-checked "
             f"({(time.perf_counter() - t) * 1e3:.0f} ms), hash {law.content_hash[:19]}")
    return law


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    get_logger("qcar-ctrl")
    if args.print_target:
        print(target_text(), end="")
        return 0
    if args.print_unit:
        print(unit_text(), end="")
        return 0
    if args.print_config:
        from importlib import resources

        print((resources.files("controller") / "data" / "ctrl.toml").read_text(), end="")
        return 0
    from can_db.bus import BusConfigError, open_bus
    from qcar_rt import rtsetup
    from qcar_rt.clock import MECHANISM
    from qcar_rt.files import FileProblemError, writable_output
    from qcar_rt.stats import json_safe
    from telemetry import zconfig

    try:
        if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
            raise ConfigError(f"--duration must be a finite number of seconds > 0, got {args.duration!r}")
        cfg = layered(args.config, vars(args))
        if cfg.vehicle_law and args.corner is None:
            raise ConfigError("--vehicle-law: name the corner this instance runs (--corner FL|FR|RL|RR): one law "
                              "serves the four")
        if cfg.stats_json:
            writable_output(cfg.stats_json, "--stats-json")  # now, not after an hour of running
        if cfg.log_bus:
            writable_output(cfg.log_bus, "--log-bus")
        if cfg.telemetry or cfg.zenoh_connect or cfg.zenoh_config:  # the extra and its config first, in one line
            zconfig.factory(cfg.zenoh_connect, cfg.zenoh_config)
        ctrl = _controller(cfg)
    except (ConfigError, FileProblemError, zconfig.ZenohConfigError) as exc:
        log.warning(str(exc))
        return 2
    g = ctrl.gains_file
    d = g.design
    log.info(f"gains {g.path}: {d.method} ({d.variant}), gamma {d.gamma}, d_bar {d.dbar_s * 1e3:g} ms, "
         f"m_a in [{d.fault_min:g}, {d.fault_max:g}], {'certified' if d.certified else 'NOT certified'}, "
         f"hash {g.content_hash[:19]}")
    if g.bank:
        log.info(f"design bank: {len(g.bank)} members over m_a in [{g.bank[0].lo:g}, {g.bank[-1].hi:g}]; the health "
                 "estimate selects, the file's own gains are the safe member")
    extra = {"port": cfg.port} if cfg.port else {}
    try:
        bus = open_bus(cfg.iface, cfg.interface, ctrl.receive_ids, **extra)
    except BusConfigError as exc:
        log.error(str(exc))
        return 2
    # Real-time settings before any thread exists: every thread started below inherits the CPU set and
    # SCHED_FIFO one below the loop (no SCHED_OTHER helper can hold the GIL the loop needs, see
    # qcar_rt.rtsetup); the loop thread is raised above them just before it starts.
    rt_lines = [rtsetup.cpu_affinity(cfg.cpu), rtsetup.mlockall(cfg.mlockall),
                rtsetup.helper_priority(cfg.sched_fifo), rtsetup.switch_interval(cfg.sched_fifo is not None)]
    _report(rt_lines)
    if cfg.strict_rt and rtsetup.failures(rt_lines):
        log.error(f"--strict-rt: {rtsetup.failures(rt_lines)[0]}; not starting")
        bus.shutdown()
        return 2
    telemetry = None
    if cfg.telemetry or cfg.zenoh_connect or cfg.zenoh_config:
        from telemetry.publisher import start_telemetry
        from telemetry.zconfig import ZenohConfigError

        try:
            telemetry = start_telemetry(cfg.vehicle_name or g.vehicle.name, ctrl.params.corner.name, "ctrl",
                                        cfg.zenoh_connect, cfg.zenoh_config,
                                        log=lambda m: log.warning(f"telemetry: {m}"))
        except ZenohConfigError as exc:
            log.warning(str(exc))
            bus.shutdown()
            return 2
        log.info(f"telemetry: publishing under {telemetry.prefix}/{{control,timing}}")
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    from can_db.buslog import BusLogError, log_channel_name
    from controller.assembly import build_service

    rc = 0
    try:
        # the helpers start after the RT settings: each inherits the CPU set and the priority below the loop
        with build_service(ctrl, bus, log, telemetry=telemetry, fixed_phase=bool(cfg.fixed_phase),
                           fd=bool(cfg.can_fd), lockstep=args.lockstep, profile_cycle=args.profile_cycle,
                           log_bus=cfg.log_bus, log_channel=log_channel_name(cfg.iface) if cfg.log_bus else "",
                           gains_path=cfg.gains, allow_uncertified=bool(cfg.allow_uncertified)) as built:
            svc, hk, notifier = built.service, built.housekeeping, built.notifier

            def on_hup(signum: int, frame: FrameType | None) -> None:
                hk.reload.set()  # the housekeeping thread checks the file; the loop only switches

            signal.signal(signal.SIGHUP, on_hup)
            # the start-up collection first, below the loop's priority: at it, on a CPU other loops share (four
            # corners on one CPU), its 20-70 ms held them all (qcar_rt.rtsetup.gc_freeze)
            loop_lines = [rtsetup.gc_freeze(cfg.gc_freeze), rtsetup.loop_priority(cfg.sched_fifo),
                          f"sleep: {MECHANISM}"]
            _report(loop_lines)
            if cfg.strict_rt and rtsetup.failures(loop_lines):
                log.error(f"--strict-rt: {rtsetup.failures(loop_lines)[0]}; not starting")
                return 2
            log.info(f"ready: {bus.channel_info}, corner {ctrl.params.corner.name}, {cfg.rate:g} Hz, "
                     f"force limit {cfg.force_limit:g} N, {'CAN FD' if cfg.can_fd else 'classic CAN'}"
                     f"{', lock-step (the plant clock: states never go stale)' if args.lockstep else ''}")
            notifier.notify(f"READY=1\nSTATUS=running at {cfg.rate:g} Hz, corner {ctrl.params.corner.name}")
            hk.ready.set()
            try:
                svc.run(stop.is_set, args.duration)
            except Exception as exc:  # a crash must still stop the actuator and tell systemd
                log.error(f"loop failed: {type(exc).__name__}: {exc}")
                rc = 1
            finally:
                rtsetup.leave_loop_priority()  # zero force is out (Service.run): the teardown yields to running loops
                notifier.notify("STOPPING=1")
    except BusLogError as exc:  # before the loop started: nothing was sent
        log.warning(str(exc))
        return 2
    stats = built.stats()
    stats["rt"] = [*rt_lines, *loop_lines]  # what was asked for and granted (qcar_rt.rtsetup lines)
    lat, jit = stats["latency_us"], stats["jitter_us"]
    log.info(f"stopped after {stats['cycles']} cycles: overruns {stats['overruns']} "
         f"({stats['overrun_ratio'] * 100:.2f} %), latency p50/p99/max {lat['p50']:.0f}/{lat['p99']:.0f}/"
         f"{lat['max']:.0f} us, wake jitter p50/p99/max {jit['p50']:.0f}/{jit['p99']:.0f}/{jit['max']:.0f} us, "
         f"rejected {stats['rejected']}, transitions {len(stats['transitions'])}")
    if cfg.stats_json:
        tmp = Path(cfg.stats_json + ".tmp")
        tmp.write_text(json.dumps(json_safe(stats), indent=1))
        tmp.replace(cfg.stats_json)
    return rc


if __name__ == "__main__":
    raise SystemExit(main())
