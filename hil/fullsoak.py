"""The full vehicle's soak: the plant and four qcar-ctrl processes for minutes, judged corner by corner.

``python bench/bench_soak.py --vehicle full``. In one private namespace: the stall witness,
one observer per corner (:mod:`hil.observer`, ``--can-fd``), the four controllers as the
bench runs them (SCHED_FIFO 50, mlockall, on the first CPU) and the full vehicle's plant
(SCHED_FIFO 60, mlockall, on the last). Each corner is judged by the quarter car's rules
(:func:`hil.soak.judge`: its own observer, its controller's statistics, the plant's
overruns), so the same figures mean the same things.

FORCE_CMD gaps count from the first STATE to the last: the four controllers start one after
another before the plant does (each start, its ``mlockall`` above all, held the running ones
for up to 53 ms here while they idled in INIT), and shut down after it.

One more check for five processes on two CPUs: the four controllers' CPU time over the
run's wall time, against :data:`CTRL_CPU_SHARE_MAX` of the one CPU they share. The
kernel throttles real-time tasks at 95 % of a CPU (``sched_rt_runtime_us``); throttled
loops stall ~50 ms once a second, which the witness sees as host stalls and would excuse.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from hil.procs import BenchBus, Child, ctrl_argv, drain_lines, plant_argv, rt_plan, wait_line
from hil.run import start_witness
from hil.soak import SoakConfig, _kernel_log, _rss_kb, hog, judge
from qcar_model.fullcar import CORNERS

#: The most of one CPU the four controllers may use together. The kernel's RT throttling starts at 95 % of a CPU
#: for all its real-time tasks (the witness's and the observers' too): measured here, 57 % (500 Hz) held every
#: check, 84 % (1 kHz) left the witness 14 s of ~50 ms stalls in 10 min, which it then excused as the host's.
CTRL_CPU_SHARE_MAX = 0.75


def _cpu_s(pid: int) -> float | None:
    """User plus system CPU seconds of a process so far (``/proc/PID/stat``)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def run_full_soak(cfg: SoakConfig, out: Path, progress: Callable[[str], None] = lambda m: None,
                  front: str = "", rear: str = "") -> dict[str, Any]:
    """One soak of the full vehicle; returns the per-corner verdicts, the CPU check and the raw summaries."""
    out.mkdir(parents=True, exist_ok=True)
    py = [*cfg.prefix, sys.executable]
    bus = BenchBus(cfg.group, cfg.port)
    cpus = sorted(os.sched_getaffinity(0))
    rt = rt_plan(cpus)
    throttled_before = set(_kernel_log())
    procs: list[subprocess.Popen[Any]] = []
    hogs: list[subprocess.Popen[bytes]] = []
    logs: dict[str, list[str]] = {"plant": [], "witness": []}
    rss: dict[str, list[tuple[float, int]]] = {c: [] for c in CORNERS}
    ctrls: dict[str, subprocess.Popen[str]] = {}
    obs: dict[str, subprocess.Popen[str]] = {}
    try:
        procs.append(start_witness(out / "witness.json", cpus, list(cfg.prefix), cfg.witness_threshold_us))
        for c in CORNERS:
            o = subprocess.Popen([*py, "-m", "hil.observer", "--group", cfg.group, "--port", str(cfg.port),
                                  "--corner", c, "--can-fd", "--sched-fifo", "10", "--out",
                                  str(out / f"observer-{c}.json")],
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=cfg.env)
            procs.append(o)
            obs[c] = o
            wait_line(o, "stdout", "ready")
            logs[f"observer-{c}"] = []
            drain_lines(o.stderr, logs[f"observer-{c}"])
        if cfg.hog:
            hogs = hog(cpus)
            progress(f"CPU hog: {len(hogs)} busy SCHED_OTHER processes, one pinned to each CPU")
        children = [Child(f"qcar-ctrl {c}", ctrl_argv(bus, gains, cfg.rate, out / f"ctrl-stats-{c}.json", corner=c,
                                                     can_fd=True, rt=rt.ctrl, prefix=cfg.prefix), cfg.env)
                    for c, gains in zip(CORNERS, (front, front, rear, rear), strict=True)]
        for c, child in zip(CORNERS, children, strict=True):
            procs.append(child.proc)
            ctrls[c], logs[f"ctrl-{c}"] = child.proc, child.log
        for child in children:
            child.ready()
        cpu0 = {c: _cpu_s(p.pid) or 0.0 for c, p in ctrls.items()}
        plant = subprocess.Popen(plant_argv(bus, cfg.scenario, cfg.rate, full=True, duration=cfg.duration,
                                            quiet=True, rt=rt.plant, prefix=cfg.prefix),
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=cfg.env)
        procs.append(plant)
        drain_lines(plant.stderr, logs["plant"])
        plant_lines: list[str] = []
        plant_reader = drain_lines(plant.stdout, plant_lines)
        start = time.monotonic()
        next_note = 60.0
        while plant.poll() is None:
            time.sleep(1.0)
            el = time.monotonic() - start
            for c, p in ctrls.items():
                kb = _rss_kb(p.pid)
                if kb is not None:
                    rss[c].append((el, kb))
            if el >= next_note:
                progress(f"{el / 60:.0f} of {cfg.duration / 60:.0f} min")
                next_note += 60.0
        wall = time.monotonic() - start
        cpu_used = sum((_cpu_s(p.pid) or 0.0) - cpu0[c] for c, p in ctrls.items())
        plant_reader.join(timeout=60)
        if plant.wait() != 0:
            raise RuntimeError("qcar-plant failed: " + "".join(logs["plant"][-5:]))
        plant_summary = json.loads("".join(plant_lines).strip().splitlines()[-1])
        rest = [*ctrls.values(), *obs.values(), procs[0]]
        for p in rest:
            p.send_signal(signal.SIGTERM)
        for p in rest:
            p.wait(timeout=60)
        bad = [c for c, p in ctrls.items() if p.returncode != 0]
        if bad:
            raise RuntimeError(f"qcar-ctrl {bad[0]} exited {ctrls[bad[0]].returncode}: "
                               + "".join(logs[f"ctrl-{bad[0]}"][-5:]))
    finally:
        for p in [*procs, *hogs]:
            if p.poll() is None:
                p.kill()
                p.wait()
        for name, lines in logs.items():
            (out / f"{name}.log").write_text("".join(lines))
    throttled = [ln for ln in _kernel_log() if ln not in throttled_before]
    witness = json.loads((out / "witness.json").read_text())
    (out / "plant-summary.json").write_text(json.dumps(plant_summary))
    corners = {}
    for c in CORNERS:
        observer = json.loads((out / f"observer-{c}.json").read_text())
        # the run is the plant's: FORCE_CMD gaps while the four controllers start one after another (INIT, no
        # STATE yet) or after the last STATE (shutdown) are not the run's
        first, last = observer.get("first_state"), observer.get("last_state")
        if first is not None and last is not None:
            observer["gaps"] = [(a, b) for a, b in observer["gaps"] if a >= first and b <= last + 0.0025]
        stats = json.loads((out / f"ctrl-stats-{c}.json").read_text())
        corners[c] = judge(observer, witness, stats, plant_summary, rss[c], throttled, period=1.0 / cfg.rate)
    share = cpu_used / max(wall, 1e-9)
    checks = {"ctrl_cpu_share": share <= CTRL_CPU_SHARE_MAX,
              **{f"{c}: {k}": ok for c, v in corners.items() for k, ok in v["checks"].items()}}
    verdict: dict[str, Any] = {
        "config": {"duration_s": cfg.duration, "hog": cfg.hog, "rate_hz": cfg.rate, "front": front, "rear": rear,
                   "scenario": cfg.scenario, "cpus": cpus, "plant_rt": list(rt.plant), "ctrl_rt": list(rt.ctrl)},
        "corners": corners,
        "ctrl_cpu_share": share,
        "checks": checks,
        "plant": {k: plant_summary.get(k) for k in ("overruns", "overrun_ratio", "frame_work_us", "wake_late_us",
                                                    "cmd_timeouts")},
    }
    verdict["passed"] = all(checks.values())
    (out / "soak.json").write_text(json.dumps(verdict, indent=1))
    return verdict


def format_full(v: dict[str, Any]) -> str:
    """One column per corner: raw and witness-excused figures, then the checks that failed."""
    c0 = v["config"]
    w = next(iter(v["corners"].values()))["witness"]
    lines = [f"full-vehicle soak: {c0['duration_s'] / 60:g} min at {c0['rate_hz']:g} Hz, "
             f"{'with' if c0['hog'] else 'no'} CPU hog; five processes on CPUs {c0['cpus']}",
             f"witness: {w['stalls']} stalls, {w['stall_s'] * 1e3:.0f} ms in all, longest "
             f"{w['longest_stall_ms']:.1f} ms, lost cycles {w['lost_ratio_worst_cpu'] * 100:.3f} % (worst CPU)",
             f"{'figure (raw / not explained)':<40}" + "".join(f"{c:>16}" for c in v["corners"])]
    rows = [("FORCE_CMD gaps > 10 ms", "gaps_over_10ms"), ("plant command timeouts", "plant_cmd_timeouts"),
            ("mode changes after first ACTIVE", "mode_changes_after_active")]
    for name, key in rows:
        cells = [f"{x['raw'][key]} / {x['unexcused'][key]}" for x in v["corners"].values()]
        lines.append(f"{name:<40}" + "".join(f"{cell:>16}" for cell in cells))
    lines.append(f"{'ctrl overruns (% of cycles)':<40}" + "".join(
        f"{x['raw']['ctrl_overrun_ratio'] * 100:>15.2f}%" for x in v["corners"].values()))
    cells = []
    for x in v["corners"].values():
        lat = x["latency_p99_us"]
        cells.append("-" if lat["first_minute"] is None else f"{lat['first_minute']:.0f}/{lat['last_minute']:.0f}")
    lines.append(f"{'latency p99 first/last minute (us)':<40}" + "".join(f"{cell:>16}" for cell in cells))
    x = next(iter(v["corners"].values()))
    lines.append(f"plant overruns: {x['raw']['plant_overruns']} raw, {x['unexcused']['plant_overruns']} not explained "
                 f"({x['unexcused']['plant_overrun_ratio'] * 100:.3f} %); plant work p50/p99 "
                 f"{(v['plant']['frame_work_us'] or {}).get('p50', 0):.0f}/"
                 f"{(v['plant']['frame_work_us'] or {}).get('p99', 0):.0f} us")
    lines.append(f"the four controllers used {v['ctrl_cpu_share'] * 100:.0f} % of one CPU")
    failed = [k for k, ok in v["checks"].items() if not ok]
    lines.append("checks failed: " + ", ".join(failed) if failed else "every check passed")
    lines.append("PASSED" if v["passed"] else "FAILED")
    return "\n".join(lines)
