"""A stall witness: one SCHED_FIFO process per CPU, above the loop's priority, that records when it could not run.

These machines are VMs that lose a whole vCPU for 1–50 ms dozens of times a minute
(hypervisor steal); no code prevents it. A long-run timing figure is therefore judged
beside this witness: each child is pinned to one CPU, runs SCHED_FIFO at ``--prio``
(default 90, above the controller's 50) with its memory locked, and wakes on absolute
1 ms deadlines. A wake-up later than ``--threshold-us`` is a **stall** of that CPU:
nothing of lower priority can have run there either. Missed deadlines are its own
"lost cycles". Times are CLOCK_MONOTONIC seconds, the time line every process shares.

A vCPU can also run *slowly* without stopping (the host's own load): a witness that
only sleeps would not see it, while a process with a few hundred microseconds of work
a frame falls behind. So each wake-up also runs a fixed work unit (``--work-us``,
calibrated at start-up as the fastest of many runs); a unit that takes more than
``SLOW_FACTOR`` times that is a **slowdown** of that CPU ``[start, end, factor]``.

    python -m qcar_rt.witness --out witness.json [--cpus 0,1] [--prio 90] [--period-us 1000] [--threshold-us 2000]

Prints ``ready`` on stdout once every child runs; SIGTERM or SIGINT ends it and writes
``--out``: ``{"stalls": [[cpu, start_s, end_s], ...], "slowdowns": [[cpu, start_s, end_s, factor], ...],
"cycles": {cpu: n}, "lost": {cpu: n}, ...}``.
A stall the measured processes cause themselves (RT throttling, a FIFO spin) would
show here too: the soak bench checks the kernel log for RT throttling separately.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import signal
import sys
import time
from pathlib import Path
from types import FrameType

from qcar_rt import rtsetup
from qcar_rt.clock import sleep_until
from qcar_rt.signals import StopFlag

DEFAULT_PRIO = 90
DEFAULT_PERIOD_US = 1000.0
DEFAULT_THRESHOLD_US = 2000.0
DEFAULT_WORK_US = 20.0
#: A work unit this many times slower than calibrated is a slowdown of its CPU.
SLOW_FACTOR = 3.0
#: At most this many stalls and slowdowns are kept per CPU (fixed memory over hours).
KEPT = 100_000


def _work(n: int) -> None:
    x = 0
    for i in range(n):
        x += i


def _calibrate(target_ns: int) -> tuple[int, int]:
    """Iterations of :func:`_work` that take about ``target_ns`` at best, and that best time."""
    n = 64
    while True:
        best = min(_timed(n) for _ in range(20))
        if best >= target_ns or n > 1 << 24:
            break
        n *= 2
    n = max(1, round(n * target_ns / best))
    return n, min(_timed(n) for _ in range(200))


def _timed(n: int) -> int:
    t = time.perf_counter_ns()
    _work(n)
    return time.perf_counter_ns() - t


def _child(cpu: int, prio: int, period_ns: int, threshold_ns: int, work_ns: int, out: Path, ready_fd: int) -> int:
    stop = False

    def on_term(signum: int, frame: FrameType | None) -> None:
        nonlocal stop
        stop = True

    signal.signal(signal.SIGTERM, on_term)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent forwards SIGTERM
    notes = [rtsetup.cpu_affinity(cpu), rtsetup.mlockall(True), rtsetup.loop_priority(prio)]
    gc.collect()
    gc.disable()  # nothing here makes cycles; a collection would be a self-inflicted stall
    stalls: list[tuple[float, float]] = []
    slowdowns: list[tuple[float, float, float]] = []
    n_work, base_ns = _calibrate(work_ns) if work_ns > 0 else (0, 1)
    slow_ns = SLOW_FACTOR * base_ns
    cycles = lost = 0
    os.write(ready_fd, b"r")
    os.close(ready_fd)
    deadline = time.monotonic_ns() + period_ns
    while not stop:
        sleep_until(deadline)
        now = time.monotonic_ns()
        late = now - deadline
        cycles += 1
        if late > threshold_ns and len(stalls) < KEPT:
            stalls.append((deadline / 1e9, now / 1e9))
        if n_work:
            _work(n_work)
            took = time.monotonic_ns() - now
            if took > slow_ns and len(slowdowns) < KEPT:
                slowdowns.append((now / 1e9, (now + took) / 1e9, took / base_ns))
        if late >= period_ns:
            skipped = late // period_ns
            lost += skipped
            deadline += skipped * period_ns
        deadline += period_ns
    out.write_text(json.dumps({"cpu": cpu, "cycles": cycles, "lost": lost, "stalls": stalls, "slowdowns": slowdowns,
                               "work_ns": base_ns if n_work else 0, "notes": notes}))
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="qcar-witness", description=(__doc__ or "").split("\n\n")[0])
    ap.add_argument("--out", required=True, help="JSON file written at the end")
    ap.add_argument("--cpus", help="comma-separated CPUs to watch (default: every CPU this process may use)")
    ap.add_argument("--prio", type=int, default=DEFAULT_PRIO, help=f"SCHED_FIFO priority (default {DEFAULT_PRIO})")
    ap.add_argument("--period-us", type=float, default=DEFAULT_PERIOD_US, help="wake-up period (default 1000)")
    ap.add_argument("--threshold-us", type=float, default=DEFAULT_THRESHOLD_US,
                    help="a wake-up this late is a stall (default 2000)")
    ap.add_argument("--work-us", type=float, default=DEFAULT_WORK_US,
                    help=f"work unit per wake-up for the slowdown probe, 0 = off (default {DEFAULT_WORK_US:g})")
    args = ap.parse_args(argv)
    try:
        cpus = sorted(int(c) for c in args.cpus.split(",")) if args.cpus else sorted(os.sched_getaffinity(0))
    except ValueError:
        print(f"qcar-witness: --cpus must be comma-separated integers, got {args.cpus!r}", file=sys.stderr)
        return 2
    if not (1 <= args.prio <= 99 and args.period_us >= 100 and args.threshold_us > 0
            and 0 <= args.work_us <= args.period_us / 10):
        print("qcar-witness: need --prio in 1..99, --period-us >= 100, --threshold-us > 0, "
              "--work-us in [0, period/10]", file=sys.stderr)
        return 2
    out = Path(args.out)
    period_ns, threshold_ns = round(args.period_us * 1e3), round(args.threshold_us * 1e3)
    work_ns = round(args.work_us * 1e3)
    children: dict[int, int] = {}
    parts = {cpu: out.with_name(f"{out.name}.cpu{cpu}") for cpu in cpus}
    for cpu in cpus:
        r, w = os.pipe()
        pid = os.fork()
        if pid == 0:
            os.close(r)
            code = 1
            try:
                code = _child(cpu, args.prio, period_ns, threshold_ns, work_ns, parts[cpu], w)
            finally:
                os._exit(code)
        os.close(w)
        if os.read(r, 1) != b"r":
            print(f"qcar-witness: child for CPU {cpu} did not start", file=sys.stderr)
        os.close(r)
        children[cpu] = pid
    stop = StopFlag()
    print("ready", flush=True)
    while not stop:
        signal.pause()
    for pid in children.values():
        os.kill(pid, signal.SIGTERM)
    result: dict[str, object] = {"period_s": period_ns / 1e9, "threshold_s": threshold_ns / 1e9, "prio": args.prio,
                                 "cpus": cpus, "cycles": {}, "lost": {}, "stalls": [], "slowdowns": [], "work_ns": {},
                                 "slow_factor": SLOW_FACTOR, "notes": {}}
    for cpu, pid in children.items():
        os.waitpid(pid, 0)
        try:
            part = json.loads(parts[cpu].read_text())
            parts[cpu].unlink()
        except (OSError, ValueError):
            continue
        result["cycles"][str(cpu)] = part["cycles"]  # type: ignore[index]
        result["lost"][str(cpu)] = part["lost"]  # type: ignore[index]
        result["notes"][str(cpu)] = part["notes"]  # type: ignore[index]
        result["work_ns"][str(cpu)] = part["work_ns"]  # type: ignore[index]
        result["stalls"] += [[cpu, a, b] for a, b in part["stalls"]]  # type: ignore[operator]
        result["slowdowns"] += [[cpu, a, b, f] for a, b, f in part["slowdowns"]]  # type: ignore[operator]
    result["stalls"].sort(key=lambda s: s[1])  # type: ignore[attr-defined]
    result["slowdowns"].sort(key=lambda s: s[1])  # type: ignore[attr-defined]
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(json.dumps(result))
    tmp.replace(out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
