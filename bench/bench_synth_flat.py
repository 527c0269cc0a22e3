#!/usr/bin/env python3
"""How flat is the optimum of Corollary 2 (problem (36)) in the gains?

Run: ``python bench/bench_synth_flat.py [SOLVER ...] [--slack 1e-3]`` (default CVXOPT; a
minute or two per solver). After phase 1 (min gamma) it keeps gamma <= (1 + slack) gamma*
and every LMI <= -eps, and picks points of that near-optimal set by different convex
tie-breaks: the phase-1 point itself, the shipped maximum common margin, min and max
tr(Pbar), and the minimum Frobenius norm of (Pbar, Y). For each it prints K and its
deviation from the paper's K_s (eq. (37)). Every point is a valid design with the same gamma
to within the slack, so the spread of K is how much the gains are fixed by the problem.
Prints figures; asserts nothing.
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import numpy as np

from qcar_model import paper_vehicle
from synth.design import LMI_EPS, synthesis_problem
from synth.document import PAPER_KS
from synth.lmis import Scaling, Spec


def main() -> None:
    import warnings

    import cvxpy

    cp: Any = cvxpy  # untyped library: keep mypy's strict checks for the rest

    warnings.filterwarnings("ignore", message="Solution may be inaccurate")

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("solvers", nargs="*", default=["CVXOPT"])
    ap.add_argument("--slack", type=float, default=1e-3, help="relative gamma slack (default 1e-3, as shipped)")
    args = ap.parse_args()
    spec, sc = Spec("standard", 0.01, 0.1), Scaling()
    paper = np.asarray(PAPER_KS, dtype=float).reshape(-1, 4)[0]
    print(f"Corollary 2, paper's data, gamma <= (1 + {args.slack:g}) gamma*; K row of rule 1, deviation from eq. (37)")
    print(f"{'solver':9s} {'tie-break':14s} {'gamma':>8s} {'K1':>8s} {'K2':>8s} {'K3':>8s} {'K4':>7s}   "
          f"{'dev K1..K4 (%)':30s} {'margin':>8s} {'s':>4s} status")
    for solver in args.solvers:
        lv, Y, lmis, _ = synthesis_problem(cp, paper_vehicle(), spec, sc)
        base = lv.positivity()
        t0 = time.perf_counter()
        p1 = cp.Problem(cp.Minimize(lv.g2), base + [L << -LMI_EPS * np.eye(k) for L, k in lmis])
        p1.solve(solver=solver)
        cap = [lv.g2 <= float(lv.g2.value) * (1 + args.slack) ** 2]
        strict = base + cap + [L << -LMI_EPS * np.eye(k) for L, k in lmis]
        t = cp.Variable()
        tiebreaks: dict[str, tuple[Any, list[Any]] | None] = {
            "phase 1": None,
            "max margin": (cp.Maximize(t), base + cap + [t >= LMI_EPS] + [L << -t * np.eye(k) for L, k in lmis]),
            "min tr Pbar": (cp.Minimize(cp.trace(lv.P)), strict),
            "max tr Pbar": (cp.Maximize(cp.trace(lv.P)), [*strict, lv.P << 1e6 * np.eye(4)]),
            "min |Pbar, Y|": (cp.Minimize(cp.sum_squares(lv.P) + sum(cp.sum_squares(y) for y in Y)), strict),
        }
        for name, prob in tiebreaks.items():
            t1 = time.perf_counter()
            status = p1.status
            if prob is not None:
                try:
                    p = cp.Problem(*prob)
                    p.solve(solver=solver)
                    status = p.status
                except cp.error.SolverError:
                    print(f"{solver:9s} {name:14s} solver failed")
                    continue
            X = np.asarray(lv.P.value)
            K = sc.to_physical_gain(np.vstack([np.asarray(y.value) @ np.linalg.inv(X) / spec.Ma0 for y in Y]))[0]
            dev = 100 * (K / paper - 1)
            margin = min(-float(np.max(np.linalg.eigvalsh(np.asarray(L.value)))) for L, _ in lmis)
            secs = time.perf_counter() - (t0 if prob is None else t1)
            print(f"{solver:9s} {name:14s} {np.sqrt(float(lv.g2.value)):8.4f} "
                  + " ".join(f"{k:8.0f}" for k in K[:3]) + f" {K[3]:7.0f}   "
                  + f"{' '.join(f'{d:+6.1f}' for d in dev):30s} {margin:8.1e} {secs:4.0f} {status}", flush=True)


if __name__ == "__main__":
    main()
