"""cvxpy SDPs: gain design (Theorem 2 / Corollary 2, problems (35)/(36)) and certified gamma of
given gains (Theorem 1 / Corollary 1, or the design LMIs with the gains fixed).

cvxpy is imported inside the functions only. Two phases:

1. minimise gamma^2 subject to every LMI <= -LMI_EPS I (the paper's problem);
2. keep gamma within ``gamma_slack`` of that optimum and maximise the common margin t of
   all LMIs (<= -t I). The optimum of (35)/(36) is very flat in the gains: within 0.1 % of
   gamma*, K_1 of Corollary 2 spans -2.1e4 .. -4.6e4 depending on the tie-break
   (``bench/bench_synth_flat.py``), so phase 1 alone returns an arbitrary point of that
   face, which depends on the solver; phase 2 picks the most strictly feasible one, whose
   certificate survives rounding and re-verification with a wide margin.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from qcar_model.vehicle import Vehicle
from synth.certificate import Certificate
from synth.lmis import (
    N_RULES,
    N_STATE,
    OUTPUT_SIZES,
    Array,
    Scaling,
    Spec,
    Terms,
    analysis_terms,
    blocks,
    output_block,
    pairs,
    scaled_vertices,
    scheduled_combinations,
    sizes_for,
    synthesis_terms,
    unit,
    weighted,
)

#: Every strict LMI is imposed as <= -LMI_EPS * I (scaled units), every positive variable >= LMI_EPS * I.
LMI_EPS = 1e-6
#: Phase 2 keeps gamma <= (1 + GAMMA_SLACK) * gamma* while it maximises the LMI margin.
GAMMA_SLACK = 1e-3
#: Tried in this order by solver "auto" (CVXOPT was clean and fastest here; Clarabel agrees but
#: often reports "inaccurate"; SCS failed on these SDPs).
AUTO_SOLVERS = ("CVXOPT", "CLARABEL")
#: ... except where CVXOPT stops with "Terminated (singular KKT matrix)" (its default Cholesky KKT
#: solver; the LDL 'robust' one ran > 10 min): the Theorem 1 analysis form (the paper's K_a: at
#: iteration 10, pres 8e-3, as the problem degenerates near its optimum), the common-gain and the
#: scheduled designs (at iteration 0). There Clarabel goes first; every result is re-checked in numpy.
AUTO_SOLVERS_CLARABEL_FIRST = ("CLARABEL", "CVXOPT")
#: Coordinates for the Theorem 1 analysis LMIs: there P (not Pbar) is the variable, and it is
#: well scaled in coarser units (measured: the paper's K_a solves here, fails in cm/dm-s).
ANALYSIS_SCALING = Scaling(state=(0.05, 0.05, 0.3, 1.0), force=1000.0)
Log = Callable[[str], None]


class DesignError(RuntimeError):
    """The SDP could not be solved; the message says which family blocks it where known."""


@dataclass
class SolveResult:
    gamma: float
    gamma_min: float
    status: str
    solver: str
    seconds: float
    K: Array  # physical gains, 4 x 4 (rows = rules)
    certificate: Certificate
    margin: float
    solver_versions: dict[str, str] = field(default_factory=dict)


def progress(msg: str) -> None:
    print(f"[qcar-synth] {msg}", file=sys.stderr, flush=True)


def versions() -> dict[str, str]:
    import cvxpy as cp

    out = {"cvxpy": str(getattr(cp, "__version__", "?")), "numpy": str(np.__version__)}
    for mod in ("cvxopt", "clarabel", "scs"):
        try:
            out[mod] = str(__import__(mod).__version__)
        except Exception:
            continue
    return out


def _bmat(cp: Any, B: list[list[Any]], sizes: tuple[int, ...]) -> Any:
    rows = []
    for r in range(len(sizes)):
        row = []
        for c in range(len(sizes)):
            blk = B[r][c] if r <= c else (None if B[c][r] is None else B[c][r].T)
            if blk is None:
                blk = np.zeros((sizes[r], sizes[c]))
            elif getattr(blk, "shape", None) == ():
                blk = cp.reshape(blk, (1, 1))
            row.append(blk)
        rows.append(row)
    L = cp.bmat(rows)
    return (L + L.T) / 2


@dataclass
class _Lyap:
    """Functional (17) variables, common (one entry) or rule-dependent (four, Remark 2)."""

    P: Any
    Q: list[Any]
    S: list[Any] | None
    R: list[Any]
    M: list[list[Any]]
    N: list[list[Any]]
    g2: Any

    def k(self, i: int) -> int:
        return i if len(self.Q) > 1 else 0

    def S_at(self, i: int) -> Any:
        return self.S[self.k(i)] if self.S is not None else np.zeros((N_STATE, N_STATE))

    def positivity(self) -> list[Any]:
        eye = LMI_EPS * np.eye(N_STATE)
        out = [self.P >> eye] + [q >> eye for q in self.Q] + [r >> eye for r in self.R]
        return out + ([s >> eye for s in self.S] if self.S is not None else [])

    def certificate(self, kind: str, sc: Scaling, eps: dict[tuple[str, int, int], Any]) -> Certificate:
        def val(e: Any) -> Array:
            return np.asarray(e.value, dtype=float)

        return Certificate(
            kind=kind,
            scaling=sc,
            Pbar=val(self.P),
            Qbar=[val(q) for q in self.Q],
            Sbar=[val(s) for s in self.S] if self.S is not None else None,
            Rbar=[val(r) for r in self.R],
            Mbar=[[val(b) for b in mk] for mk in self.M],
            Nbar=[[val(b) for b in nk] for nk in self.N],
            epsbar={key: float(e.value) for key, e in eps.items()},
            gamma=float(np.sqrt(self.g2.value)),
        )


def _lyap(cp: Any, spec: Spec) -> _Lyap:
    n = N_STATE
    nr = N_RULES if spec.variant == "fuzzy-lyapunov" else 1
    def sym() -> Any:
        return cp.Variable((n, n), symmetric=True)

    def stack() -> list[Any]:
        return [cp.Variable((s, n)) for s in (n, n, n, 1)]

    return _Lyap(
        P=sym(),
        Q=[sym() for _ in range(nr)],
        S=[sym() for _ in range(nr)] if spec.variant != "s0" else None,
        R=[sym() for _ in range(nr)],
        M=[stack() for _ in range(nr)],
        N=[stack() for _ in range(nr)],
        g2=cp.Variable(nonneg=True),
    )


#: Terms of plant rule i at the gain sum_k w_k G_k, family "M" or "N", Lemma-1 scalar.
TermsFn = Callable[[int, tuple[float, ...], str, Any], Terms]


def _lmis(cp: Any, spec: Spec, verts: list[Any], lv: _Lyap, terms: TermsFn, synthesis: bool
          ) -> tuple[list[tuple[Any, int]], dict[tuple[str, int, int], Any]]:
    """All pair LMIs and output LMIs as (expression, size); the Lemma-1 scalars by (M|N, i, j)."""
    sizes = sizes_for(spec)
    sd = float(np.sqrt(spec.dbar))
    out: list[tuple[Any, int]] = []
    eps: dict[tuple[str, int, int], Any] = {}
    if spec.variant == "scheduled":  # one Lemma-1 scalar per family (the sum over pairs needs it common)
        for which in ("M", "N"):
            e = None
            if spec.reliable:
                e = eps[(which, 0, 0)] = cp.Variable()
            for _, members in scheduled_combinations(spec.mismatch):
                mats = [_bmat(cp, blocks(terms(i, w, which, e), sizes, sd), sizes) for i, w in members]
                out.append((mats[0] if len(mats) == 1 else mats[0] + mats[1], sum(sizes)))
    else:
        for i, j in pairs():
            for which in ("M", "N"):
                e = None
                if spec.reliable:
                    e = eps[(which, i, j)] = cp.Variable()
                out.append((_bmat(cp, blocks(terms(i, unit(j), which, e), sizes, sd), sizes), sum(sizes)))
    for i in range(N_RULES):
        for q in range(2):
            out.append((_bmat(cp, output_block(verts[i], q, lv.P, spec.rho, synthesis), OUTPUT_SIZES), 5))
    return out, eps


def synthesis_problem(cp: Any, v: Vehicle, spec: Spec, sc: Scaling, common_gain: bool = False
                      ) -> tuple[_Lyap, list[Any], list[tuple[Any, int]], dict[tuple[str, int, int], Any]]:
    """The variables and LMIs of (35)/(36) in scaled units: (Lyapunov variables, Y_j, LMIs, Lemma-1 scalars).

    K_j = Y_j Pbar^-1 / M_a0 (scaled); the LMIs are ``(expression, size)``, pair LMIs first.
    ``common_gain``: one Y for every rule (u = K x whatever the weights).
    """
    verts = scaled_vertices(v, sc)
    lv = _lyap(cp, spec)
    Y = [cp.Variable((1, N_STATE))] * N_RULES if common_gain else [cp.Variable((1, N_STATE)) for _ in range(N_RULES)]

    def terms(i: int, w: tuple[float, ...], which: str, e: Any) -> Terms:
        k = lv.k(i)
        return synthesis_terms(verts[i], spec, lv.P, lv.Q[k], lv.S_at(i), lv.R[k], lv.M[k], lv.N[k], weighted(Y, w),
                               e, lv.g2, which)

    lmis, eps = _lmis(cp, spec, verts, lv, terms, synthesis=True)
    return lv, Y, lmis, eps


def _solve(cp: Any, prob: Any, solver: str) -> str:
    try:
        prob.solve(solver=solver, verbose=False)
    except cp.error.SolverError:
        return "solver_error"
    return str(prob.status)


def _two_phase(cp: Any, lv: _Lyap, lmis: list[tuple[Any, int]], eps: dict[Any, Any], solver: str,
               slack: float, log: Log, auto: tuple[str, ...] = AUTO_SOLVERS) -> tuple[str, str, float, float, float]:
    """Phase 1 min gamma^2, phase 2 max margin; returns (status, solver, gamma*, margin, seconds).

    ``auto``: the solvers "auto" tries, in order.
    """
    base = lv.positivity() + [e >= LMI_EPS for e in eps.values()]
    solvers = auto if solver == "auto" else (solver,)
    t0 = time.perf_counter()
    status, used = "not_run", solvers[0]
    for used in solvers:
        p1 = cp.Problem(cp.Minimize(lv.g2), base + [L << -LMI_EPS * np.eye(k) for L, k in lmis])
        log(f"phase 1 (min gamma) with {used} ...")
        status = _solve(cp, p1, used)
        log(f"phase 1: {status} after {time.perf_counter() - t0:.1f} s")
        if status in ("optimal", "optimal_inaccurate") or status.startswith("infeasible"):
            break
    if status not in ("optimal", "optimal_inaccurate"):
        return status, used, float("nan"), float("nan"), time.perf_counter() - t0
    g2_star = float(lv.g2.value)
    if slack > 0:
        t = cp.Variable()
        p2 = cp.Problem(
            cp.Maximize(t),
            base + [L << -t * np.eye(k) for L, k in lmis] + [t >= LMI_EPS, lv.g2 <= g2_star * (1 + slack) ** 2],
        )
        log(f"phase 2 (max margin, gamma <= {(1 + slack):.4f} gamma*) with {used} ...")
        s2 = _solve(cp, p2, used)
        log(f"phase 2: {s2} after {time.perf_counter() - t0:.1f} s")
        if s2 not in ("optimal", "optimal_inaccurate"):
            # Phase 2 is a refinement; fall back to the phase-1 point rather than fail.
            log("phase 2 failed: re-solving phase 1 to keep its point")
            _solve(cp, cp.Problem(cp.Minimize(lv.g2), base + [L << -LMI_EPS * np.eye(k) for L, k in lmis]), used)
        else:
            status = s2 if status == "optimal" else status
    margin = min(-float(np.max(np.linalg.eigvalsh(np.asarray(L.value)))) for L, _ in lmis)
    return status, used, float(np.sqrt(g2_star)), margin, time.perf_counter() - t0


class InfeasibleError(DesignError):
    """The solver certified infeasibility (as opposed to failing numerically)."""


def _diagnose(v: Vehicle, spec: Spec, solver: str, sc: Scaling, used: str, status: str, with_output: bool,
              log: Log, common_gain: bool = False) -> None:
    """Raise the error that says what blocks a design that did not solve.

    Interior-point solvers often stop with an error rather than a certificate of
    infeasibility, so the pair LMIs (22)/(23) are re-solved alone: if they solve, the output
    constraints (24) block the design; a solver failure is never reported as infeasibility.
    """
    certified = status.startswith("infeasible")
    what = "infeasible" if certified else f"no solution ({used}: {status})"
    hint = "" if certified or solver == "auto" else "; try --solver auto"
    if not with_output:
        raise (InfeasibleError if certified else DesignError)(
            f"{what}: the H-infinity pair LMIs (22)/(23) (dbar={spec.dbar * 1e3:g} ms, "
            f"delay_rate_max={spec.delay_rate_max}, fault [{spec.fault_min}, {spec.fault_max}]){hint}")
    if not (certified or status == "solver_error"):
        raise DesignError(f"solver {used} returned status '{status}'")
    log(f"{what}: re-solving without the output constraints (24) to find the blocking family")
    try:
        design(v, spec, solver, sc, with_output=False, slack=0.0, log=log, common_gain=common_gain)
    except InfeasibleError as exc:
        raise InfeasibleError(f"infeasible: {str(exc).split(': ', 1)[1]} are infeasible alone") from None
    except DesignError as exc:
        raise DesignError(f"{what}; without the output constraints (24): {exc}") from None
    if certified:
        raise InfeasibleError(f"infeasible: the output constraints (24) with rho={spec.rho} block the design "
                              "(the pair LMIs alone are feasible)")
    raise DesignError(f"{what} once the output constraints (24) with rho={spec.rho} are added (the pair LMIs "
                      "alone solve): (24) blocks the design or leaves it too ill-conditioned to solve"
                      + hint)


def design(
    v: Vehicle,
    spec: Spec,
    solver: str = "auto",
    scaling: Scaling | None = None,
    with_output: bool = True,
    slack: float = GAMMA_SLACK,
    log: Log = progress,
    common_gain: bool = False,
) -> SolveResult:
    """Minimise gamma subject to the synthesis LMIs (problem (35) or (36)), then maximise the margin.

    ``common_gain``: one gain for all four rules (the robust gain a scheduled file carries as its fallback).

    Raises
    ------
    DesignError
        Infeasible or failed; for an infeasible problem the message says whether the
        output constraints (24) are what blocks it (by re-solving without them).
    """
    import cvxpy as cp

    spec.check()
    sc = scaling or Scaling()
    lv, Y, lmis, eps = synthesis_problem(cp, v, spec, sc, common_gain)
    n_pair = len(lmis) - 2 * N_RULES
    if not with_output:
        lmis = lmis[:n_pair]
    what = "scheduled LMIs" if spec.variant == "scheduled" else "pair LMIs"
    log(f"design {spec.method} ({spec.variant}{', one common gain' if common_gain else ''}): {n_pair} {what} "
        f"of size {sum(sizes_for(spec))}{' + 8 output LMIs' if with_output else ''}")
    auto = AUTO_SOLVERS_CLARABEL_FIRST if common_gain or spec.variant == "scheduled" else AUTO_SOLVERS
    status, used, g_star, margin, secs = _two_phase(cp, lv, lmis, eps, solver, slack, log, auto)
    if status not in ("optimal", "optimal_inaccurate"):
        _diagnose(v, spec, solver, sc, used, status, with_output, log, common_gain)
    Xv = np.asarray(lv.P.value, dtype=float)
    Ks = np.vstack([np.asarray(Y[j].value) @ np.linalg.inv(Xv) / spec.Ma0 for j in range(N_RULES)])
    cert = lv.certificate("synthesis", sc, eps)
    return SolveResult(cert.gamma, g_star, status, used, secs, sc.to_physical_gain(Ks), cert, margin, versions())


def analyse(
    v: Vehicle,
    spec: Spec,
    K: Array,
    form: str = "theorem1",
    solver: str = "auto",
    scaling: Scaling | None = None,
    slack: float = 0.0,
    log: Log = progress,
) -> SolveResult:
    """Certified gamma of given physical gains K (4 x 4, rule order).

    ``form="theorem1"``: Theorem 1 / Corollary 1 (LMIs (14)-(16)/(29)-(31)), the exact analysis
    of the functional. ``form="design"``: the synthesis LMIs (22)-(24)/(32)-(34) with
    Y_j = Ma0 K_j Pbar fixed -- the gamma the design problem would certify for these gains, so
    gains that are an optimum of the design reach its optimal gamma.
    """
    import cvxpy as cp

    spec.check()
    if form not in ("theorem1", "design"):
        raise ValueError(f"form must be 'theorem1' or 'design', got {form!r}")
    sc = scaling or (ANALYSIS_SCALING if form == "theorem1" else Scaling())
    verts = scaled_vertices(v, sc)
    Ks = sc.to_scaled_gain(np.asarray(K, dtype=float))
    lv = _lyap(cp, spec)

    def terms(i: int, w: tuple[float, ...], which: str, e: Any) -> Terms:
        k = lv.k(i)
        Kw = np.asarray(w) @ Ks  # the gain sum_j w_j K_j
        if form == "design":
            Y = spec.Ma0 * Kw[None, :] @ lv.P
            return synthesis_terms(verts[i], spec, lv.P, lv.Q[k], lv.S_at(i), lv.R[k], lv.M[k], lv.N[k], Y, e,
                                   lv.g2, which)
        return analysis_terms(verts[i], spec, Kw[None, :], lv.P, lv.Q[k], lv.S_at(i), lv.R[k], lv.M[k],
                              lv.N[k], e, lv.g2, which)

    lmis, eps = _lmis(cp, spec, verts, lv, terms, synthesis=form == "design")
    log(f"analyse {spec.method} ({spec.variant}, {form} form) with the gains fixed")
    auto = AUTO_SOLVERS_CLARABEL_FIRST if form == "theorem1" or spec.variant == "scheduled" else AUTO_SOLVERS
    status, used, g_star, margin, secs = _two_phase(cp, lv, lmis, eps, solver, slack, log, auto)
    if status not in ("optimal", "optimal_inaccurate"):
        raise DesignError(f"analysis ({form}): no certificate for these gains (status '{status}' with {used})")
    cert = lv.certificate("synthesis" if form == "design" else "analysis", sc, eps)
    return SolveResult(cert.gamma, g_star, status, used, secs, np.asarray(K, dtype=float), cert, margin, versions())
