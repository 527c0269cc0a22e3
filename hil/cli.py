"""``qcar-bench``: run qcar-ctrl and qcar-plant against each other on a scenario and score the run.

    qcar-bench --gains gains.toml [--scenario iso_c_physical] [--out out/] [--in-process] [--json]
    qcar-bench --compare A.toml B.toml ... [--faults 0.1,0.3,0.5,1] [--roads iso-C,iso-D,bump] [--offline-only]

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
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from can_db.bus import only_lo, private_ns_possible, setup_lo
from hil.benchrun import BenchRun, CompareRun, compare_from_args, from_args
from hil.procs import RtPlan, kill_left, rt_plan
from hil.run import (
    WITNESS,
    run_in_process,
    run_processes,
    say,
    start_recorder,
    start_witness,
    stop_recorder,
    stop_witness,
)
from hil.score import print_score, score
from hil.verdict import FULL_BUS_OFFLINE_TOL, invalid_rule
from plant_emulator.scenario import shipped_full_scenarios
from qcar_rt.files import FileProblemError, writable_folder
from qcar_rt.helptext import summary
from qcar_rt.timing import RATE_MAX_HZ, RATE_MIN_HZ
from qcar_rt.version import add_version

INSIDE_FLAG = "--inside-netns"
#: Exit code of a run that is not scored because the plant was not real time.
EXIT_INVALID = 3


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="qcar-bench", description=summary(__doc__),
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="Runs in a private network namespace when root (unshare -n), else in-process "
                                       "on the virtual bus. Exit codes: 0 scored, 1 the run failed, 2 bad input, "
                                       f"3 INVALID (not scored: {invalid_rule()}; "
                                       f"{FULL_BUS_OFFLINE_TOL * 100:g} % on the heave, pitch and roll of "
                                       "--vehicle full). A stall witness (one SCHED_FIFO process per CPU) runs beside "
                                       "every run to tell the host's stalls from the plant's own lateness.")
    add_version(p)
    p.add_argument("--gains", help="gains file for the controller (required unless --compare); with --vehicle full, "
                   "the front corners' (qcar-synth design --corner FL)")
    p.add_argument("--vehicle", choices=("quarter", "full"), default="quarter",
                   help="quarter: one corner (default); full: the 7-DOF car and four qcar-ctrl processes, one per "
                   "corner, on CAN FD (--scenario: a full-vehicle scenario file or a shipped one, full_iso_c by "
                   "default: " + ", ".join(shipped_full_scenarios()) + "; docs/full-vehicle.md)")
    p.add_argument("--rear-gains", help="--vehicle full: the rear corners' gains file (qcar-synth design --corner RL; "
                   "default with --gains: qcar_model/data/full_rear.toml, the shipped Theorem 2 design over m_a in "
                   "[0.1, 1], as full_front.toml is for the front)")
    p.add_argument("--vehicle-law", metavar="FILE",
                   help="--vehicle full: every controller also runs this vehicle law (qcar-synth design --method "
                   "vehicle; qcar_model/data/full_vehicle_law.toml is the shipped one), falling back to its corner "
                   "design (--gains, --rear-gains) when another corner's STATE or controller is not current; the "
                   "offline run is the law's")
    p.add_argument("--compare", nargs="+", metavar="GAINS",
                   help="score several gains files instead: offline on --roads x --faults x --seeds, then one "
                   "bus run each on --scenario (see --offline-only); one table, OUT/compare.json. With --vehicle "
                   "full each is a vehicle law file (its law and fallback) or FRONT.toml,REAR.toml corner designs, "
                   "beside a per-corner skyhook tuned on training roads, offline on the held-out scenarios")
    p.add_argument("--faults", default="0.1,0.3,0.5,1", help="--compare: fault levels m_a (default 0.1,0.3,0.5,1)")
    p.add_argument("--roads", default="iso-C,iso-D,bump",
                   help="--compare: roads among iso-B, iso-C, iso-D (ISO 8608, physical, 35 km/h) and bump "
                   "(eq. 39) (default iso-C,iso-D,bump)")
    p.add_argument("--seeds", type=int, default=3, help="--compare: random-road realisations per cell (default 3)")
    p.add_argument("--duration", type=float, default=None,
                   help="--compare: offline seconds per run (default 20); --vehicle full: the run's length (default "
                   "the scenario's, 10 s)")
    p.add_argument("--offline-only", action="store_true", help="--compare: skip the bus runs")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="--compare: the offline fault levels as tasks on N local Dask workers (default: one per "
                   "CPU; 1: one after another here)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="--compare: a running Dask scheduler (tcp://HOST:PORT) for the offline fault levels")
    p.add_argument("--scenario", default="iso_c_physical", help="scenario file or shipped name")
    p.add_argument("--rate", type=float, default=1000.0, help="bus / loop rate, Hz (default 1000)")
    p.add_argument("--out", default="out", help="output folder (default out/)")
    p.add_argument("--in-process", action="store_true", help="use the in-process virtual bus, no namespace")
    p.add_argument("--json", action="store_true", help="print the score as JSON")
    p.add_argument("--record", action="store_true",
                   help="also run qcar-record and write OUT/run.rrd (needs the 'record' extra); open it with rerun")
    p.add_argument("--allow-uncertified", action="store_true",
                   help="let qcar-ctrl run gains without a certificate (the paper's K_s, K_a)")
    p.add_argument("--no-rt", action="store_true",
                   help="do not give the plant and the controller real-time settings (by default: the plant "
                   "SCHED_FIFO 60 with mlockall on a CPU of its own, the controller SCHED_FIFO 50 with mlockall)")
    p.add_argument("--lockstep", action="store_true",
                   help="deterministic closed loop: the plant waits for the answer to each STATE and the "
                   "controllers count time in STATE frames (qcar-ctrl --lockstep), not real time; for a host too "
                   "noisy for a valid real-time run")
    p.add_argument("--ctrl-opt", action="append", default=[],
                   help="extra qcar-ctrl option (repeatable), e.g. --ctrl-opt=--sched-fifo=50")
    p.add_argument("--plant-opt", action="append", default=[],
                   help="extra qcar-plant option (repeatable), e.g. --plant-opt=--sched-fifo=50")
    p.add_argument(INSIDE_FLAG, action="store_true", help=argparse.SUPPRESS)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.vehicle == "full":
        return main_full_vehicle(args, argv, parser)
    if args.vehicle_law:
        parser.error("--vehicle-law: only with --vehicle full")
    if args.compare:
        if args.gains:
            parser.error("give --gains or --compare, not both")
        from hil.compare import run_compare

        return _into_out(args, run_compare)
    if not args.gains:
        parser.error("--gains is required (or --compare GAINS...)")
    from controller.core import ConfigError
    from controller.trust import check_trust
    from plant_emulator.scenario import ScenarioError, load_scenario
    from qcar_model.gainsfile import GainsFileError, load_gains

    try:
        gains = load_gains(args.gains)
        scenario = load_scenario(args.scenario)
    except (GainsFileError, ScenarioError) as exc:
        say(str(exc))
        return 2
    if not args.rate > 0:
        say("--rate must be > 0")
        return 2
    notes: list[str] = []  # said once every check has passed (a refused run says one line)
    try:
        check_trust(gains, args.allow_uncertified, notes.append)  # as qcar-ctrl would, before anything starts
        out = writable_folder(args.out, "--out")
    except (FileProblemError, ConfigError) as exc:
        say(str(exc))
        return 2
    reexec = not args.in_process and not args.inside_netns and not only_lo() and private_ns_possible()
    for note in [] if reexec else notes:  # the run inside the namespace says them
        say(note)
    if reexec:
        say("starting a private network namespace (unshare -n) with only lo ...")
        return subprocess.run(["unshare", "-n", "--", sys.executable, "-m", "hil.cli", *argv,
                               INSIDE_FLAG]).returncode
    cpus = sorted(os.sched_getaffinity(0))
    plan = rt_plan(cpus)
    if not args.no_rt and not args.in_process and len(cpus) >= 2:
        os.sched_setaffinity(0, set(plan.helpers))  # the bench, its bus logger and recorder: off the plant's CPU
    run = from_args(args, out, RtPlan() if args.no_rt else plan, gains_file=gains, loaded_scenario=scenario)
    rec = wit = None
    witness: dict[str, Any] | None = None
    try:
        # a stall of half a period can make a tick overrun: the witness lists stalls from there on
        wit = start_witness(out / WITNESS, cpus, threshold_us=min(2000.0, 0.5e6 / args.rate))
        if args.record:
            rec = start_recorder(out, recorder_options(run))
        if args.in_process or not only_lo():
            if not args.in_process:
                say("no private network namespace here: running in-process on the virtual bus")
            plant, stats = run_in_process(run)
            where = "virtual, in-process"
        else:
            if args.inside_netns:
                setup_lo()
            plant, stats = run_processes(run)
            where = "udp_multicast, 2 processes, private netns"
        witness = stop_witness(wit, out / WITNESS)
        wit = None
        if rec is not None:
            stop_recorder(rec, out)
            rec = None
    except (RuntimeError, OSError, subprocess.SubprocessError) as exc:
        say(f"run failed: {exc}")
        return 1
    finally:
        kill_left(rec, wit)
    if args.lockstep:
        where += ", lock-step"
    (out / "plant-summary.json").write_text(json.dumps(plant, indent=1))
    if where.startswith("virtual"):  # the controller process writes its own otherwise
        from qcar_rt.stats import json_safe

        (out / "ctrl-stats.json").write_text(json.dumps(json_safe(stats), indent=1))
    result = score(run, plant, stats, where, witness)
    (out / "bench.json").write_text(json.dumps(result, indent=1))
    if args.json:
        print(json.dumps(result))
    else:
        print_score(result, out)
    if not result["valid"]:
        reasons = "; ".join(result["verdict"]["reasons"])
        host = result["host"]
        if host is not None and host["storm"]:
            say(f"INVALID run: {reasons}. This host is too noisy for a real-time run now (the stall witness lost "
                f"{host['lost_ratio_worst_cpu'] * 100:.1f} % of its cycles on one CPU): run again later, or use "
                "--lockstep for a deterministic closed loop")
        else:
            say(f"INVALID run: {reasons}")
        return EXIT_INVALID
    return 0


def _into_out(args: argparse.Namespace, run: Callable[[CompareRun], int]) -> int:
    """``run`` on the comparison the options describe, with ``--out`` checked writable first (else one line,
    exit 2)."""
    try:
        out = writable_folder(args.out, "--out")
    except FileProblemError as exc:
        say(str(exc))
        return 2
    return run(compare_from_args(args, out))


def main_full_vehicle(args: argparse.Namespace, argv: list[str], parser: argparse.ArgumentParser) -> int:
    """``--vehicle full``: check everything here, then run the five processes in a private namespace."""
    from controller.core import ConfigError
    from controller.trust import check_trust
    from hil.fullbench import main_full
    from plant_emulator.fullcar import FullCarError
    from plant_emulator.fullscenario import full_scenario
    from qcar_model.gainsfile import GainsFileError, load_gains

    if args.in_process:
        parser.error("--vehicle full: --in-process is not supported yet")
    if args.scenario == "iso_c_physical":  # the quarter car's default is not a full-vehicle scenario
        args = argparse.Namespace(**{**vars(args), "scenario": "full_iso_c"})
    if args.compare:
        if args.gains or args.vehicle_law:
            parser.error("--vehicle full --compare: the entries name the controllers; no --gains or --vehicle-law")
        from hil.fullcompare import run_full_compare

        return _into_out(args, run_full_compare)
    from importlib import resources

    data = resources.files("qcar_model").joinpath("data")
    front = args.gains or str(data.joinpath("full_front.toml"))  # the shipped corner designs
    rear = args.rear_gains or str(data.joinpath("full_rear.toml"))
    notes: list[str] = []
    try:
        fsc = full_scenario(args.scenario, args.duration)
        for path in (front, rear):
            check_trust(load_gains(path), args.allow_uncertified, notes.append)
        if args.vehicle_law:
            from qcar_model.vehiclegains import load_vehicle_gains

            load_vehicle_gains(args.vehicle_law)
        if not RATE_MIN_HZ <= args.rate <= RATE_MAX_HZ:
            raise FullCarError(f"--rate: must be in [{RATE_MIN_HZ:g}, {RATE_MAX_HZ:g}] Hz, got {args.rate!r}")
        out = writable_folder(args.out, "--out")
    except (FullCarError, GainsFileError, FileProblemError, ConfigError) as exc:
        say(str(exc))
        return 2
    if not args.inside_netns and not only_lo():
        if not private_ns_possible():
            say("--vehicle full: needs a private network namespace for its five processes (root, unshare and ip)")
            return 2
        say("starting a private network namespace (unshare -n) with only lo ...")
        return subprocess.run(["unshare", "-n", "--", sys.executable, "-m", "hil.cli", *argv,
                               INSIDE_FLAG]).returncode
    for note in notes:
        say(note)
    # lock-step is not real time: no priorities, no pinning, so the five processes spread over every CPU
    rt = RtPlan() if args.no_rt or args.lockstep else rt_plan(sorted(os.sched_getaffinity(0)))
    return main_full(from_args(args, out, rt, gains=front, rear_gains=rear, vehicle_law=args.vehicle_law,
                               duration=args.duration, loaded_full=fsc))


def recorder_options(run: BenchRun) -> list[str]:
    """``qcar-record`` options of a bench recording: its name, properties and the passive run beside it."""
    from hil.recording import recording_properties, write_passive

    gains, scenario = run.quarter
    props = recording_properties(scenario, run.scenario, gains, run.rate)
    name = f"{scenario.name} · {Path(run.gains).name} · {gains.content_hash[7:15]}"
    return ["--name", name, "--passive", str(write_passive(run.out, scenario, run.rate)),
            *(f"--property={k}={v}" for k, v in props.items())]


if __name__ == "__main__":
    raise SystemExit(main())
