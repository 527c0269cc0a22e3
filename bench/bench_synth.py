#!/usr/bin/env python3
"""Wall time and gamma of each design per available solver, and the variants (Remarks 2, 3).

Run: ``python bench/bench_synth.py [SOLVER ...]`` (several minutes; SCS may take long or fail).
The base designs run with each solver, the variants with ``auto``.
The last column is what ``qcar-synth design`` would do with the result: write it
("verified") or refuse it, naming the first LMI family that fails the numpy check.
Prints a table; asserts nothing.
"""

from __future__ import annotations

import sys
import time

from qcar_model import paper_vehicle
from qcar_model.gainsfile import parse_gains, with_hash
from synth.design import DesignError, SolveResult, design
from synth.document import result_document
from synth.lmis import Spec
from synth.verify import VERIFY_MARGIN, verify


def verdict(r: SolveResult, spec: Spec) -> str:
    """What ``qcar-synth design`` would do with this result: write it, or refuse it (numpy verification)."""
    doc = result_document(r, paper_vehicle(), spec, VERIFY_MARGIN, "bench")
    bad = verify(parse_gains(with_hash(doc), "bench")).failures(VERIFY_MARGIN)
    return "verified" if not bad else f"FAILS {bad[0].name.split()[0]}"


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
    print(f"{'design':38s} {'solver':9s} {'gamma*':>9s} {'gamma':>9s} {'status':>18s} {'wall s':>7s}  verify")
    for name, spec in cases:
        for solver in solvers if "base" in name else ["auto"]:
            t0 = time.perf_counter()
            try:
                r = design(v, spec, solver=solver, log=lambda s: None)
                secs = time.perf_counter() - t0
                print(f"{name:38s} {r.solver:9s} {r.gamma_min:9.4f} {r.gamma:9.4f} {r.status:>18s} "
                      f"{secs:7.1f}  {verdict(r, spec)}", flush=True)
            except DesignError as exc:
                print(f"{name:38s} {solver:9s} {'-':>9s} {'-':>9s} {'failed':>18s} {time.perf_counter() - t0:7.1f}"
                      f"  ({exc})", flush=True)


if __name__ == "__main__":
    main()
