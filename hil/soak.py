"""The soak run: qcar-ctrl as deployed against qcar-plant for minutes, judged from the bus beside a stall witness.

Processes (all in one private, loopback-only network namespace; each its own OS process):

* the stall witness (:mod:`qcar_rt.witness`, SCHED_FIFO 90, one child per CPU);
* the observer (:mod:`hil.observer`), an independent bus peer (SCHED_FIFO 10);
* ``qcar-ctrl --sched-fifo 50 --mlockall`` and ``qcar-plant --sched-fifo 50 --mlockall``;
* optionally a CPU hog: one busy SCHED_OTHER process pinned to each CPU.

The run is judged by :func:`judge`: raw figures from the observer, the controller's
and the plant's summaries, and the same figures with what the witness explains taken
out. The rules (named constants below):

* a FORCE_CMD gap [a, b] is excused when the witnessed stall time (the union over all
  CPUs) inside [a - 1 ms, b] is at least ``(b - a) - GAP_LIMIT_S``: without the stall
  it would not have exceeded the limit;
* a mode change away from ACTIVE, or a plant command timeout, at time t is excused
  when a witnessed stall of at least ``EXCUSE_STALL_S`` ended within
  ``EXCUSE_WINDOW_S`` before t or was under way at t; a return to ACTIVE is excused
  with the departure it ends (:func:`unexplained_changes`);
* a departure from ACTIVE inside a **late-STATE gap** seen on the bus (no STATE from
  the plant for ``stale_after(period) - period``, :func:`late_state_gaps`) is the
  controller reacting correctly to a late input: it is counted apart
  (``mode_changes_in_late_state_gaps``), not as the controller's; the plant's own
  real-time quality is judged by its overrun ratio;
* controller overruns may exceed the witness's own lost cycles (the worst CPU) by at
  most ``OVERRUN_EXCESS_MAX``;
* the plant is the reference, so it is judged overrun by overrun (its summary lists
  each one, :data:`qcar_rt.deadline.OVERRUN_EVENTS_KEPT`): an overrun of the tick
  whose deadline is a and whose work ended at b is excused when a witnessed stall or
  slowdown (any CPU) lies in [a - m, b + m] (m: :data:`hil.verdict.PLANT_EXCUSE_MARGIN_S`);
  the frames it skipped count against the plant otherwise, as do overruns past the
  list's end, and at most :data:`hil.verdict.PLANT_UNEXPLAINED_MAX` of all frames may be left
  (:func:`hil.verdict.unexplained_plant_overruns`, the bench's rule too). A ratio against the witness's lost cycles is
  not enough: a slowed vCPU loses the witness nothing and the plant whole frames, and
  a plant that is not pinned is hit by the stalls of either CPU;
* RT throttling in the kernel log is never excused: the measured processes caused it.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from controller.modes import stale_after
from hil.procs import BenchBus, Child, ctrl_argv, drain_lines, plant_argv, wait_line
from hil.run import start_witness
from hil.verdict import (
    merge_intervals,
    plant_verdict,
    storm_share,
    unexplained_plant_overruns,
    witness_marks,
)

GAP_LIMIT_S = 0.010
EXCUSE_STALL_S = 0.002
EXCUSE_WINDOW_S = 0.060
OVERRUN_EXCESS_MAX = 0.0005
RSS_GROWTH_MAX_KB = 1024
RUN_END_GRACE_S = 0.0025  # a mode change this soon after the last STATE is the end of the run
LATENCY_P99_GROWTH_MAX = 1.2
RT_THROTTLING = re.compile(r"RT throttling activated")
#: A departure from ACTIVE this many periods after a late-STATE gap ended still belongs to it.
STATE_GAP_SLACK_PERIODS = 2


@dataclass
class SoakConfig:
    gains: str
    duration: float = 1800.0
    hog: bool = False
    rate: float = 1000.0
    scenario: str = "iso_c_physical"
    ctrl_prio: int = 50
    plant_prio: int = 50
    group: str = "239.74.163.41"
    port: int = 43641
    prefix: Sequence[str] = ()  # argv prefix that runs a command in the namespace (e.g. ip netns exec NS)
    # wake-ups this late are recorded (mode changes are judged with EXCUSE_STALL_S): the witness's own period, so
    # every cycle it lost is inside a listed stall and a gap's overlap with stalls counts them all (at 2 ms, a
    # run of 1-2 ms stalls that together held a CPU for a gap's length was not listed: CI, a calm-looking
    # witness that lost 0.1 % of its cycles beside an 11.8 ms FORCE_CMD gap)
    witness_threshold_us: float = 1000.0
    env: dict[str, str] = field(default_factory=lambda: dict(os.environ, PYTHONUNBUFFERED="1"))


def _overlap(stalls: list[tuple[float, float]], a: float, b: float) -> float:
    return sum(max(0.0, min(b, e) - max(a, s)) for s, e in stalls if e > a and s < b)


def _stall_before(stalls: Sequence[tuple[float, float]], t: float) -> bool:
    """A stall of at least EXCUSE_STALL_S that ended within EXCUSE_WINDOW_S before t, or was under way at t."""
    return any(e - s >= EXCUSE_STALL_S and e >= t - EXCUSE_WINDOW_S and s <= t + 0.001 for s, e in stalls)


def witness_explains(stalls: Sequence[tuple[float, float]]) -> Callable[[float], bool]:
    """Whether a witnessed stall explains an event at t (:func:`_stall_before`)."""
    return lambda t: _stall_before(stalls, t)


def late_state_gaps(state_gaps: Sequence[tuple[float, float]], period: float) -> list[tuple[float, float]]:
    """The STATE gaps, seen on the bus, long enough to make a correct controller degrade.

    The controller degrades when its newest state is older than ``stale_after(period)``
    at a cycle; its cycle may lag the plant's by up to one period, so a gap of
    ``stale_after(period) - period`` between two STATE frames suffices.
    """
    need = stale_after(period) - period
    return [(a, b) for a, b in state_gaps if b - a >= need]


def state_gap_explains(gaps: Sequence[tuple[float, float]], period: float) -> Callable[[float], bool]:
    """Whether a departure from ACTIVE at t happened inside a late-STATE gap (or within two periods of its end)."""
    slack = STATE_GAP_SLACK_PERIODS * period
    return lambda t: any(a <= t <= b + slack for a, b in gaps)


def unexplained_changes(changes: Sequence[tuple[float, str, str]],
                        explains: Callable[[float], bool]) -> list[tuple[float, str, str]]:
    """The mode changes ``(t, old, new)`` that ``explains`` does not account for.

    A departure from ACTIVE is explained when ``explains(t)``; the changes after it, up
    to and including the return to ACTIVE, go with it.
    """
    left = []
    excusing = False  # inside an excursion from ACTIVE that is explained
    for t, old, new in changes:
        if old == "ACTIVE":
            excusing = explains(t)
        if not excusing:
            left.append((t, old, new))
        if new == "ACTIVE":
            excusing = False
    return left


def gap_causes(gaps: Sequence[tuple[float, float]], ctrl: dict[str, Any]) -> list[str]:
    """For each bus-side FORCE_CMD gap, what the controller's own gap probe says held its loop then.

    The controller's gaps (``stats["gaps"]``, :mod:`qcar_rt.gapprobe`) are on the same monotonic line; a
    bus gap with none of the controller's beside it was made on the way (the frames left on time).
    """
    events = (ctrl.get("gaps") or {}).get("events", [])
    out = []
    for a, b in gaps:
        near = [e for e in events if e["t"] <= b + 0.001 and e["t"] + e["gap_ms"] / 1e3 >= a - 0.001]
        out.append("; ".join(f"{e['gap_ms']:.1f} ms from {e['t']:.3f} s: {e['cause']} (cpu {e['cpu_ms']:.1f} ms, "
                             f"wake {e['wake_late_ms']:+.1f} ms late, work {e['work_ms']:.1f} ms, faults "
                             f"{e['minflt']}/{e['majflt']}, switches {e['nvcsw']}/{e['nivcsw']})" for e in near)
                   or "the controller sent on time (no gap of its own): the frames were held on the way")
    return out


def judge(observer: dict[str, Any], witness: dict[str, Any], ctrl: dict[str, Any], plant: dict[str, Any],
          rss_kb: list[tuple[float, int]], throttled: list[str], period: float = 1e-3) -> dict[str, Any]:
    """Raw and excused figures of one soak run, and the verdict of each acceptance rule."""
    stalls = merge_intervals([(a, b) for _, a, b in witness["stalls"]])
    gaps = [(a, b) for a, b in observer["gaps"] if b - a > GAP_LIMIT_S]
    gaps_left = [(a, b) for a, b in gaps if (b - a) - _overlap(stalls, a - 0.001, b) > GAP_LIMIT_S]
    first_active = next((t for t, _, new in observer["modes"] if new == "ACTIVE"), None)
    # the run ends when the plant stops: what the controller does after its last STATE is not judged
    end = observer.get("last_state") or math.inf
    changes = [(t, old, new) for t, old, new in observer["modes"]
               if first_active is not None and first_active < t <= end + RUN_END_GRACE_S]
    by_witness = witness_explains(stalls)
    late_gaps = late_state_gaps([tuple(g) for g in observer.get("state_gaps", [])], period)
    by_plant = state_gap_explains(late_gaps, period)
    not_by_witness = unexplained_changes(changes, by_witness)
    changes_left = unexplained_changes(not_by_witness, by_plant)
    timeouts = [t for t in observer["cmd_timeouts"] if first_active is not None and first_active < t <= end]
    timeouts_left = [t for t in timeouts if not by_witness(t)]
    lost = storm_share(witness)
    overrun_ratio = ctrl.get("overrun_ratio", 0.0)
    pv = plant_verdict(plant, witness)
    plant_frames = pv.plant_ticks
    plant_left = pv.plant_overruns_unexplained
    events = plant.get("overrun_events")
    plant_left_events = unexplained_plant_overruns(events, int(plant.get("overrun_events_dropped") or 0),
                                                   witness_marks(witness)[1])[1] if events is not None else []
    minutes = observer["latency_us_per_minute"]
    lat_first = minutes[0]["p99"] if minutes else None
    lat_last = minutes[-2]["p99"] if len(minutes) >= 3 else (minutes[-1]["p99"] if minutes else None)  # last full one
    rss_after = [kb for t, kb in rss_kb if t >= 60.0]
    rss_growth = (max(rss_after) - rss_after[0]) if rss_after else None
    checks = {
        "gaps_over_10ms": len(gaps_left) == 0,
        "plant_cmd_timeouts": len(timeouts_left) == 0,
        "mode_changes_after_active": first_active is not None and len(changes_left) == 0,
        "overruns_vs_witness": overrun_ratio - lost <= OVERRUN_EXCESS_MAX,
        "rss_growth": rss_growth is None or rss_growth <= RSS_GROWTH_MAX_KB,
        "latency_p99_growth": (lat_first is None or lat_last is None or lat_last <= LATENCY_P99_GROWTH_MAX * lat_first),
        "no_rt_throttling": not throttled,
        "plant_real_time": pv.plant_real_time,
    }
    return {
        "witness": {"stalls": len(witness["stalls"]), "stall_s": sum(b - a for a, b in stalls),
                    "slowdowns": len(witness.get("slowdowns", [])),
                    "longest_stall_ms": max(((b - a) * 1e3 for a, b in stalls), default=0.0),
                    "lost_ratio_worst_cpu": lost},
        "raw": {"gaps_over_10ms": len(gaps), "max_gap_ms": max(((b - a) * 1e3 for a, b in gaps), default=0.0),
                "plant_cmd_timeouts": len(timeouts), "mode_changes_after_active": len(changes),
                "mode_changes_in_late_state_gaps": len(not_by_witness) - len(changes_left),
                "late_state_gaps": len(late_gaps),
                "ctrl_overruns": ctrl.get("overruns"), "ctrl_overrun_ratio": overrun_ratio,
                "plant_overruns": plant.get("overruns"), "plant_overrun_ratio": plant.get("overrun_ratio"),
                "plant_frame_work_us": plant.get("frame_work_us"), "plant_slack_work_us": plant.get("slack_work_us")},
        "unexcused": {"gaps_over_10ms": len(gaps_left), "plant_cmd_timeouts": len(timeouts_left),
                      "mode_changes_after_active": len(changes_left),
                      "overrun_excess_over_witness": overrun_ratio - lost,
                      "plant_overrun_excess_over_witness": plant.get("overrun_ratio", 0.0) - lost,
                      "plant_overruns": plant_left, "plant_overrun_ratio": plant_left / plant_frames,
                      "plant_overrun_events": plant_left_events[:20],
                      "gaps": gaps_left[:20], "gap_causes": gap_causes(gaps_left[:20], ctrl),
                      "mode_changes": changes_left[:20], "timeouts": timeouts_left[:20]},
        "latency_p99_us": {"first_minute": lat_first, "last_minute": lat_last,
                           "per_minute": [m["p99"] for m in minutes]},
        "rss_kb": {"after_1_min": rss_after[0] if rss_after else None, "max_after_1_min": max(rss_after, default=None),
                   "growth": rss_growth},
        "rt_throttling": throttled,
        "checks": checks,
        "passed": all(checks.values()),
    }


def _rss_kb(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def _kernel_log() -> list[str]:
    try:
        r = subprocess.run(["dmesg"], capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return []
    return [ln for ln in r.stdout.splitlines() if RT_THROTTLING.search(ln)]


def hog(cpus: Sequence[int]) -> list[subprocess.Popen[bytes]]:
    """One busy SCHED_OTHER process pinned to each CPU (ended by the caller, by PID)."""
    code = "import os, sys\nos.sched_setaffinity(0, {int(sys.argv[1])})\nwhile True:\n    pass\n"
    return [subprocess.Popen([sys.executable, "-c", code, str(c)]) for c in cpus]


def run_soak(cfg: SoakConfig, out: Path, progress: Callable[[str], None] = lambda m: None) -> dict[str, Any]:
    """Run one soak and return :func:`judge`'s verdict with the raw summaries; files go to ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    py = [*cfg.prefix, sys.executable]
    bus = BenchBus(cfg.group, cfg.port)
    throttled_before = set(_kernel_log())
    procs: list[subprocess.Popen[Any]] = []
    hogs: list[subprocess.Popen[bytes]] = []
    logs: dict[str, list[str]] = {"ctrl": [], "plant": [], "observer": [], "witness": []}
    rss: list[tuple[float, int]] = []
    try:
        wit = start_witness(out / "witness.json", sorted(os.sched_getaffinity(0)), list(cfg.prefix),
                            cfg.witness_threshold_us)
        procs.append(wit)
        obs = subprocess.Popen([*py, "-m", "hil.observer", "--group", cfg.group, "--port", str(cfg.port),
                                "--sched-fifo", "10", "--out", str(out / "observer.json")],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=cfg.env)
        procs.append(obs)
        wait_line(obs, "stdout", "ready")
        drain_lines(obs.stderr, logs["observer"])
        if cfg.hog:
            hogs = hog(sorted(os.sched_getaffinity(0)))
            progress(f"CPU hog: {len(hogs)} busy SCHED_OTHER processes, one pinned to each CPU")
        child = Child("qcar-ctrl", ctrl_argv(bus, cfg.gains, cfg.rate, out / "ctrl-stats.json", prefix=cfg.prefix,
                                             rt=("--sched-fifo", str(cfg.ctrl_prio), "--mlockall")), cfg.env)
        ctrl, logs["ctrl"] = child.proc, child.log
        procs.append(ctrl)
        child.ready()
        plant = subprocess.Popen(plant_argv(bus, cfg.scenario, cfg.rate, duration=cfg.duration, quiet=True,
                                            rt=("--sched-fifo", str(cfg.plant_prio), "--mlockall"), prefix=cfg.prefix),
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
            kb = _rss_kb(ctrl.pid)
            if kb is not None:
                rss.append((el, kb))
            if el >= next_note:
                progress(f"{el / 60:.0f} of {cfg.duration / 60:.0f} min, controller RSS {kb} kB")
                next_note += 60.0
        plant_reader.join(timeout=60)
        plant_out = "".join(plant_lines)
        if plant.wait() != 0:
            raise RuntimeError("qcar-plant failed: " + "".join(logs["plant"][-5:]))
        plant_summary = json.loads(plant_out.strip().splitlines()[-1])
        for p in (ctrl, obs, wit):
            p.send_signal(signal.SIGTERM)
        for p in (ctrl, obs, wit):
            p.wait(timeout=60)
        if ctrl.returncode != 0:
            raise RuntimeError(f"qcar-ctrl exited {ctrl.returncode}: " + "".join(logs["ctrl"][-5:]))
    finally:
        for p in [*procs, *hogs]:
            if p.poll() is None:
                p.kill()
                p.wait()
        for name, lines in logs.items():
            (out / f"{name}.log").write_text("".join(lines))
    throttled = [ln for ln in _kernel_log() if ln not in throttled_before]
    observer = json.loads((out / "observer.json").read_text())
    witness = json.loads((out / "witness.json").read_text())
    ctrl_stats = json.loads((out / "ctrl-stats.json").read_text())
    (out / "plant-summary.json").write_text(json.dumps(plant_summary))
    verdict = judge(observer, witness, ctrl_stats, plant_summary, rss, throttled, period=1.0 / cfg.rate)
    verdict["config"] = {"duration_s": cfg.duration, "hog": cfg.hog, "rate_hz": cfg.rate, "gains": cfg.gains,
                         "scenario": cfg.scenario, "ctrl_prio": cfg.ctrl_prio, "plant_prio": cfg.plant_prio}
    verdict["ctrl"] = {k: ctrl_stats.get(k) for k in ("cycles", "overruns", "overrun_ratio", "latency_us",
                                                       "jitter_us", "compute_us", "dropped", "rejected", "mode")}
    verdict["observer_frames"] = observer["frames"]
    (out / "soak.json").write_text(json.dumps(verdict, indent=1))
    return verdict


def format_verdict(v: dict[str, Any]) -> str:
    """The soak table: raw and excused figures side by side, and each check."""
    raw, left, w = v["raw"], v["unexcused"], v["witness"]
    lat, rss = v["latency_p99_us"], v["rss_kb"]
    c = v["config"]
    rows = [
        ("FORCE_CMD gaps > 10 ms (bus side)", raw["gaps_over_10ms"], left["gaps_over_10ms"]),
        ("plant command timeouts", raw["plant_cmd_timeouts"], left["plant_cmd_timeouts"]),
        ("mode changes after first ACTIVE", raw["mode_changes_after_active"], left["mode_changes_after_active"]),
        ("  of which in late-STATE gaps (plant late)", raw["mode_changes_in_late_state_gaps"], "-"),
        ("ctrl overruns (ratio)", f"{raw['ctrl_overruns']} ({raw['ctrl_overrun_ratio'] * 100:.3f} %)",
         f"{left['overrun_excess_over_witness'] * 100:+.3f} % vs witness"),
        ("plant overruns (frames skipped)",
         f"{raw['plant_overruns']} ({(raw['plant_overrun_ratio'] or 0) * 100:.3f} %)",
         f"{left['plant_overruns']} ({left['plant_overrun_ratio'] * 100:.3f} %)"),
    ]
    lines = [f"soak: {c['duration_s'] / 60:g} min at {c['rate_hz']:g} Hz, {'with' if c['hog'] else 'no'} CPU hog, "
             f"gains {c['gains']}",
             f"witness: {w['stalls']} stalls, {w['stall_s'] * 1e3:.0f} ms in all, longest {w['longest_stall_ms']:.1f} "
             f"ms, lost cycles {w['lost_ratio_worst_cpu'] * 100:.3f} % (worst CPU), "
             f"{w['slowdowns']} slowdowns",
             f"{'figure':<44}{'raw':>14}{'not explained':>30}"]
    lines += [f"{name:<44}{a!s:>14}{b!s:>30}" for name, a, b in rows]
    for (a, b), why in zip(left["gaps"], left.get("gap_causes", []), strict=False):
        lines.append(f"  unexplained FORCE_CMD gap {(b - a) * 1e3:.1f} ms at {a:.3f} s: {why}")
    lines.append(f"max gap {raw['max_gap_ms']:.1f} ms; plant overruns "
                 f"{left['plant_overrun_excess_over_witness'] * 100:+.3f} % vs the witness's lost cycles; "
                 f"late-STATE gaps {raw['late_state_gaps']}")
    fw, sw = raw.get("plant_frame_work_us") or {}, raw.get("plant_slack_work_us") or {}
    if fw.get("p50") is not None:
        lines.append(f"plant work per frame p50/p99 {fw['p50']:.0f}/{fw['p99']:.0f} us to the STATE, chunk stage "
                     f"p99 {sw.get('p99') or 0:.0f} us after it")
    lines.append(f"latency p99 (bus side) first / last minute: {lat['first_minute']} / {lat['last_minute']} us")
    lines.append(f"controller RSS after 1 min {rss['after_1_min']} kB, growth {rss['growth']} kB")
    if v["rt_throttling"]:
        lines.append(f"RT THROTTLING in the kernel log: {v['rt_throttling'][:3]}")
    lines.append("checks: " + ", ".join(f"{k} {'ok' if ok else 'FAIL'}" for k, ok in v["checks"].items()))
    lines.append("PASSED" if v["passed"] else "FAILED")
    return "\n".join(lines)
