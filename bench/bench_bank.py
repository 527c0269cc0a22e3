#!/usr/bin/env python3
"""The design bank against the tuned skyhook and the reliable default: the targets table of docs/bank.md.

Run: ``python bench/bench_bank.py --bank BANK.toml --default DEFAULT.toml [--seeds 0,1,2] [--json OUT]``
(``qcar-synth design --method bank`` and ``--method reliable --fault 0.1:0.5`` make the two files; a few
minutes). Prints tables; asserts nothing (tests/test_bank.py holds the behaviour).

* **Constant faults**, m_a in {1, 0.5, 0.3, 0.1}, ISO C and D (physical, 35 km/h; seeds 0-2, never used in
  tuning) and the paper's bump, 20 s: RMS body acceleration over the passive car's, the bank (the service's
  own controller in the loop, the estimate selecting: never the true m_a) beside the skyhook and the default,
  with the targets (<= 0.9 x skyhook, <= 0.8 x default) and the peak stroke and tyre-load ratios.
* **Fault steps** (the shipped health scenarios, seed 7, ISO C and D): peaks, and the RMS over the 2 s after
  each step against the default's over the same window (target <= 1.5), the switches and supervisor trips.
* the added cost of one bank cycle in ``SuspensionController.update`` against a plain gains file.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from hil.bank_eval import FAULTS, ROADS, constant_rows, scenario_setup, step_rows
from qcar_model.gainsfile import load_gains

SKYHOOK = "qcar_model/data/skyhook_tuned.toml"
STEPS = ("health_step_1_to_0.1", "health_step_0.1_to_1", "health_dip_1_0.3_1", "health_step_1_to_0.3",
         "health_intermittent", "health_ramp_1_to_0.2")


def update_cost(bank_path: str, default_path: str, n: int = 20000) -> dict[str, float]:
    """Mean µs per offline ServiceLaw frame (update + frame encoding) for each file, ISO C, m_a = 1."""
    from hil.inloop import ServiceLaw
    from plant_emulator.offline import simulate

    out = {}
    for name, path in (("bank", bank_path), ("default", default_path)):
        setup = scenario_setup("iso_c_physical")
        from dataclasses import replace

        setup = replace(setup, duration=n * setup.period)
        law = ServiceLaw(load_gains(path))
        c = law.ctrl
        t_upd = [0.0]
        orig = c.update

        def timed(*a: Any, _o: Any = orig, _t: list[float] = t_upd) -> Any:
            t0 = time.perf_counter_ns()
            r = _o(*a)
            _t[0] += time.perf_counter_ns() - t0
            return r

        setattr(c, "update", timed)  # noqa: B010 - time the real method in place
        simulate(setup, law)
        out[name] = t_upd[0] / 1e3 / n
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--bank", required=True)
    ap.add_argument("--default", required=True, help="the reliable default (m_a in [0.1, 0.5])")
    ap.add_argument("--skyhook", default=SKYHOOK)
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--json", help="also write every row here")
    args = ap.parse_args(argv)
    bank, default, sky = load_gains(args.bank), load_gains(args.default), load_gains(args.skyhook)
    seeds = tuple(int(s) for s in args.seeds.split(","))
    files = {"bank": ("service", bank), "skyhook": ("pdc", sky), "default": ("pdc", default)}
    t0 = time.perf_counter()
    rows = constant_rows(files, bank.vehicle, FAULTS, ROADS, seeds, progress=lambda m: print(m, file=sys.stderr))
    cell = {(r["controller"], r["m_a"], r["road"]): r for r in rows}
    print(f"constant faults, seeds {list(seeds)}: RMS accel / passive (peak stroke, tyre ratios); "
          f"{time.perf_counter() - t0:.0f} s")
    print(f"{'m_a':>4} {'road':6} {'bank':>22} {'skyhook':>8} {'default':>8} {'/sky':>6} {'/def':>6}  met")
    for f in FAULTS:
        for road in ROADS:
            b, s, d = cell[("bank", f, road)], cell[("skyhook", f, road)], cell[("default", f, road)]
            rs, rd = b["ratio"] / s["ratio"], b["ratio"] / d["ratio"]
            ok = rs <= 0.9 and rd <= 0.8 and b["stroke"] < 1 and b["tire"] < 1
            print(f"{f:>4g} {road:6} {b['ratio']:7.3f} ({b['stroke']:.2f}, {b['tire']:.2f}) sw {b['switches']:>3} "
                  f"{s['ratio']:8.3f} {d['ratio']:8.3f} {rs:6.2f} {rd:6.2f}  {'yes' if ok else 'NO'}")
    t0 = time.perf_counter()
    scen = [(f"{n}_iso_{g}", scenario_setup(f"plant_emulator/scenarios/{n}_iso_{g}.toml"))
            for n in STEPS for g in ("c", "d")]
    srows = step_rows(scen, bank, default, progress=lambda m: print(m, file=sys.stderr))
    print(f"\nfault steps (seed 7): peaks, worst 2 s window RMS bank / default; {time.perf_counter() - t0:.0f} s")
    print(f"{'scenario':34} {'bounded':>7} {'stroke':>6} {'tyre':>5} {'window':>6} {'at s':>5} {'all/pas':>7} "
          f"{'def/pas':>7} {'sw':>3} {'trips':>5}  met")
    for r in srows:
        ok = r["bounded"] and r["stroke"] < 1 and r["tire"] < 1 and r["window_ratio"] <= 1.5
        print(f"{r['scenario']:34} {r['bounded']!s:>7} {r['stroke']:6.2f} {r['tire']:5.2f} "
              f"{r['window_ratio']:6.2f} {r['worst_step_t']:5.1f} {r['ratio']:7.3f} {r['default_ratio']:7.3f} "
              f"{r['switches']:>3} {r['trips']:>5}  {'yes' if ok else 'NO'}")
    cost = update_cost(args.bank, args.default)
    print(f"\nupdate() per cycle, offline: bank {cost['bank']:.1f} µs, plain file {cost['default']:.1f} µs "
          f"(+{cost['bank'] - cost['default']:.1f} µs)")
    if args.json:
        Path(args.json).write_text(json.dumps({"constant": rows, "steps": srows, "update_us": cost}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
