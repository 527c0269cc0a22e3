#!/usr/bin/env python3
"""The actuator-health estimate's accuracy over the full grid, offline (compiled kernels) and on the bus.

Run: ``python bench/bench_health.py [--gains FILE] [--seeds 3] [--bus] [--soak-min 10]``. Prints tables;
asserts nothing (the tests hold a small grid: tests/test_health.py).

* constant m_a in {1, 0.5, 0.3, 0.1} on ISO B, C, D (physical, 35 km/h) and the bump (eq. 39), 20 s (the
  bump 5 s), seeds 1000 + s no tuning used: the share of time after 2 s within max(0.05, 0.1 m_a), the mean
  error and the median confidence;
* the steps of the shipped health scenarios: seconds to 90 % of the change;
* the bias when the gains file's k_s or c_s is off by +-10 % (m_a = 0.5, ISO C);
* ``--soak-min`` minutes of ISO C with a healthy actuator: seconds flagged degraded (should be 0);
* ``--bus``: the step scenarios on the bus (qcar-bench, two processes), CTRL_HEALTH against PLANT_STATUS from
  the run's bus log.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from hil.health_eval import SETTLE_S, evaluate, from_bus_log
from plant_emulator.profiles import Fault
from plant_emulator.roads import PAPER_SPEED, iso_road
from plant_emulator.scenario import load_scenario
from plant_emulator.sim import Setup
from qcar_model.gainsfile import load_gains

STEPS = (("step_1_to_0.3", 5.0, 1.0, 0.3), ("step_1_to_0.1", 5.0, 1.0, 0.1), ("step_0.1_to_1", 5.0, 0.1, 1.0),
         ("dip_1_0.3_1", 5.0, 1.0, 0.3), ("dip_1_0.3_1", 10.0, 0.3, 1.0))
SCEN = "plant_emulator/scenarios/health_{}_iso_{}.toml"


#: ISO 8608 roughness Gq(n0) (m^3) of the classes the grid runs.
GQ = {"iso-B": 64e-6, "iso-C": 256e-6, "iso-D": 1024e-6}


def road_setup(road: str, seed: int, m_a: float, duration: float = 20.0) -> Setup:
    """The paper's vehicle, masses and delay on ``road`` (ISO class, physical, 35 km/h; or the bump), m_a constant."""
    base = load_scenario(SCEN.format("step_1_to_0.3", "c")).setup
    if road == "bump":
        return replace(load_scenario("paper_bump").setup, fault=Fault.constant(m_a))
    return replace(base, road=iso_road(GQ[road], PAPER_SPEED, duration + 1.0, [seed]), fault=Fault.constant(m_a),
                   duration=duration)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--gains", default="qcar_model/data/paper_Ka.toml", help="the controller's gains")
    ap.add_argument("--seeds", type=int, default=3, help="road seeds per cell (1000 + s)")
    ap.add_argument("--soak-min", type=float, default=10.0, help="minutes of healthy ISO C (0: skip)")
    ap.add_argument("--bus", action="store_true", help="also the step scenarios on the bus (qcar-bench)")
    args = ap.parse_args()
    g = load_gains(args.gains)
    print(f"gains {args.gains}; within = share of the time after {SETTLE_S:g} s with |est - m_a| <= "
          "max(0.05, 0.1 m_a)")
    print(f"{'road':<6}{'m_a':>5}{'within (min over seeds)':>25}{'mean error':>12}{'median conf':>13}")
    for road in ("iso-B", "iso-C", "iso-D", "bump"):
        for m_a in (1.0, 0.5, 0.3, 0.1):
            w, err, conf = [], [], []
            for s in range(1 if road == "bump" else args.seeds):
                run = evaluate(road_setup(road, 1000 + s, m_a), g)
                sel = run.t >= SETTLE_S
                w.append(run.within())
                err.append(float(np.mean(run.estimate[sel] - m_a)))
                conf.append(float(np.median(run.confidence[sel])))
            print(f"{road:<6}{m_a:>5g}{min(w):>25.3f}{np.mean(err):>+12.4f}{np.median(conf):>13.2f}")
    print("\nsteps (offline, ISO C and D, 90 % of the change):")
    for name, t_step, a, b in STEPS:
        for grade in ("c", "d"):
            run = evaluate(load_scenario(SCEN.format(name, grade)).setup, g)
            print(f"  {name:<16} at {t_step:>4g} s, {a:g} -> {b:g}, ISO {grade.upper()}: "
                  f"{run.step_time(t_step, a, b):.2f} s")
    for name in ("ramp_1_to_0.2", "intermittent"):
        run = evaluate(load_scenario(SCEN.format(name, "c")).setup, g)
        print(f"  {name:<16} ISO C: within {run.within():.3f}, mean |error| "
              f"{float(np.mean(np.abs(run.estimate - run.truth)[run.t >= SETTLE_S])):.3f}")
    print("\nbias with a wrong vehicle in the gains file (m_a = 0.5, ISO C, 20 s):")
    base = road_setup("iso-C", 1000, 0.5)
    for what, ks, cs in (("k_s -10 %", 0.9, 1.0), ("k_s +10 %", 1.1, 1.0), ("c_s -10 %", 1.0, 0.9),
                         ("c_s +10 %", 1.0, 1.1)):
        run = evaluate(base, g, ks_scale=ks, cs_scale=cs)
        print(f"  {what}: mean estimate {float(np.mean(run.estimate[run.t >= SETTLE_S])):.4f} "
              f"(bias {float(np.mean(run.estimate[run.t >= SETTLE_S])) - 0.5:+.4f})")
    if args.soak_min > 0:
        t = time.perf_counter()
        run = evaluate(road_setup("iso-C", 2000, 1.0, args.soak_min * 60.0), g)
        print(f"\n{args.soak_min:g} min of ISO C, healthy actuator: flagged degraded {run.false_degraded_s():.3f} s, "
              f"estimate min {float(run.estimate[run.t >= SETTLE_S].min()):.3f} "
              f"({time.perf_counter() - t:.0f} s wall)")
    if args.bus:
        print("\non the bus (qcar-bench, CTRL_HEALTH against PLANT_STATUS from the bus log):")
        with tempfile.TemporaryDirectory() as tmp:
            for name, t_step, a, b in STEPS[:3]:
                for grade in ("c", "d"):
                    out = Path(tmp) / f"{name}-{grade}"
                    r = subprocess.run([sys.executable, "-m", "hil.cli", "--gains", args.gains, "--allow-uncertified",
                                        "--scenario", SCEN.format(name, grade), "--out", str(out), "--json"],
                                       capture_output=True, text=True)
                    if r.returncode not in (0, 3):
                        print(f"  {name} ISO {grade.upper()}: bench failed (exit {r.returncode})")
                        continue
                    run = from_bus_log(str(out / "bus.log"))
                    pre = (run.t > SETTLE_S) & (run.t < t_step)
                    ok = float(np.mean(np.abs(run.estimate[pre] - a) <= max(0.05, 0.1 * a)))
                    print(f"  {name:<16} ISO {grade.upper()}: before the step within {ok:.3f}, 90 % of the change in "
                          f"{run.step_time(t_step, a, b):.2f} s{'' if r.returncode == 0 else ' (run INVALID)'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
