#!/usr/bin/env python3
"""Wall time and gamma of each design per available solver, and the variants (Remarks 2, 3).

Run: ``python bench/bench_synth.py [SOLVER ...]`` (several minutes; SCS may take long or fail).
The base designs run with each solver, the variants with ``auto``.
Prints a table; asserts nothing.
"""

from __future__ import annotations

import sys
import time

from qcar_model import paper_vehicle
from synth.design import DesignError, design
from synth.lmis import Spec


def main() -> None:
    v = paper_vehicle()
    solvers = sys.argv[1:] or ["CVXOPT", "CLARABEL", "SCS"]
    cases = [
        ("standard base", Spec("standard", 0.01, 0.1)),
        ("reliable base", Spec("reliable", 0.01, 0.1, 0.1, 0.5)),
        ("standard s0 (Remark 3)", Spec("standard", 0.01, 0.1, variant="s0")),
        ("reliable s0 (Remark 3)", Spec("reliable", 0.01, 0.1, 0.1, 0.5, variant="s0")),
        ("standard fuzzy-lyapunov (Remark 2)", Spec("standard", 0.01, 0.1, variant="fuzzy-lyapunov")),
        ("reliable fuzzy-lyapunov (Remark 2)", Spec("reliable", 0.01, 0.1, 0.1, 0.5, variant="fuzzy-lyapunov")),
    ]
    print(f"{'design':38s} {'solver':9s} {'gamma*':>9s} {'gamma':>9s} {'status':>18s} {'wall s':>7s}")
    for name, spec in cases:
        for solver in solvers if "base" in name else ["auto"]:
            t0 = time.perf_counter()
            try:
                r = design(v, spec, solver=solver, log=lambda s: None)
                print(f"{name:38s} {solver:9s} {r.gamma_min:9.4f} {r.gamma:9.4f} {r.status:>18s} "
                      f"{time.perf_counter() - t0:7.1f}", flush=True)
            except DesignError as exc:
                print(f"{name:38s} {solver:9s} {'-':>9s} {'-':>9s} {'failed':>18s} {time.perf_counter() - t0:7.1f}"
                      f"  ({exc})", flush=True)


if __name__ == "__main__":
    main()
