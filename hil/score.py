"""Scoring a bench run against the offline run and the passive car, and the printed table.

Whether the run is scored is :mod:`hil.verdict`'s (:func:`hil.verdict.plant_verdict`): the plant's
overruns beside the stall witness, bus against offline within :data:`hil.verdict.BUS_OFFLINE_TOL`.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from hil.verdict import plant_verdict

if TYPE_CHECKING:
    from hil.benchrun import BenchRun


def score(run: BenchRun, plant: dict[str, Any], stats: dict[str, Any], where: str,
          witness: dict[str, Any] | None = None) -> dict[str, Any]:
    """The bench run scored: the bus run beside the offline run of the same scenario and the passive car."""
    from dataclasses import replace

    from plant_emulator.offline import Passive, Pdc, simulate

    g, sc = run.quarter
    setup = replace(sc.setup, period=1.0 / run.rate)
    passive, _ = simulate(setup, Passive(1))
    if g.bank:  # the bank's law is the service's own: the estimator and the selection in the loop
        from hil.inloop import ServiceLaw

        offline, _ = simulate(setup, ServiceLaw(g, rate=run.rate))
    else:
        offline, _ = simulate(setup, Pdc.from_files([g]))
    bus, off, pas = plant["metrics"], offline.lane(0), passive.lane(0)
    bus_vs_offline = bus["rms_accel"] / off["rms_accel"] - 1.0 if off["rms_accel"] else None
    v = plant_verdict(plant, witness, bus_vs_offline).as_dict()
    return {
        "scenario": sc.name, "scenario_source": run.scenario, "gains": run.gains, "bus": where, "rate_hz": run.rate,
        "active_bus": bus, "active_offline": off, "passive": pas,
        "accel_ratio_bus_vs_passive": bus["rms_accel"] / pas["rms_accel"] if pas["rms_accel"] else None,
        "bus_vs_offline": bus_vs_offline,
        "constraints_ok": bool(bus["stroke_ok"] and bus["tire_ok"]),
        "ctrl": {k: stats[k] for k in ("cycles", "overruns", "overrun_ratio", "latency_us", "jitter_us",
                                       "compute_us", "rejected", "mode", "early_cycles", "cpu", "memory")
                 if k in stats},
        "plant_frames": plant["frames"],
        "plant": {k: plant[k] for k in ("mode", "overruns", "overrun_ratio", "wake_late_us", "frame_work_us",
                                        "slack_work_us", "frames_ahead", "late_chunks", "answer_latency_us",
                                        "lockstep_missed") if k in plant},
        "rt": {"plant": plant.get("rt", []), "ctrl": stats.get("rt", [])},
        "plant_overruns": plant.get("overruns"),
        "plant_overrun_ratio": plant.get("overrun_ratio"),
        "verdict": v,
        "host": v["host"],
        "valid": v["valid"],
    }


def rt_summary(lines: list[str]) -> str:
    """The real-time settings asked for and granted, in a few words (``qcar_rt.rtsetup`` lines)."""
    keep = [ln for ln in lines if ln.startswith(("SCHED_FIFO: loop", "mlockall", "CPU affinity"))]
    return "; ".join(ln.replace("SCHED_FIFO: loop at priority", "SCHED_FIFO").replace("CPU affinity: ", "")
                     for ln in keep) or "none reported"


def print_score(score: dict[str, Any], out: Path) -> None:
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
    if score.get("plant_overruns") is not None:
        p, v = score["plant"], score["verdict"]
        work = p.get("frame_work_us") or {}
        extra = (f", frame work p50/p99 {work['p50']:.0f}/{work['p99']:.0f} us, chunk stage p99 "
                 f"{p['slack_work_us']['p99']:.0f} us" if work.get("p50") is not None else "")
        print(f"plant: overruns {score['plant_overruns']} ({score['plant_overrun_ratio'] * 100:.2f} % of its frames; "
              f"{v['plant_overruns_unexplained']} not explained by the host, "
              f"{v['plant_unexplained_ratio'] * 100:.2f} %){extra}")
    elif score["plant"].get("lockstep_missed") is not None:
        print(f"plant: lock-step, {score['plant']['lockstep_missed']} answers missed")
    h = score.get("host")
    if h is not None:
        print(f"host (stall witness): {h['stalls']} stalls, {h['stall_s'] * 1e3:.0f} ms in all, {h['slowdowns']} "
              f"slowdowns, lost cycles {h['lost_ratio_worst_cpu'] * 100:.2f} % (worst CPU)"
              f"{' - a storm' if h['storm'] else ''}")
    rt = score.get("rt") or {}
    if rt.get("plant") or rt.get("ctrl"):
        print(f"real time granted: plant {rt_summary(rt.get('plant', []))}; "
              f"controller {rt_summary(rt.get('ctrl', []))}")
    if not score["valid"]:
        print("INVALID: " + "; ".join(score["verdict"]["reasons"]) + ": these figures are not a score")
    rrd = f", {out}/run.rrd (open with `rerun {out}/run.rrd`)" if (out / "run.rrd").exists() else ""
    log = f", {out}/bus.log (every frame, candump -L)" if (out / "bus.log").exists() else ""
    print(f"outputs: {out}/bench.json, {out}/plant-summary.json, {out}/ctrl-stats.json{log}{rrd}")


