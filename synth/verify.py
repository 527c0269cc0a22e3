"""Independent verification of a gains file with numpy alone (no cvxpy).

1. Re-assemble every LMI from the vehicle data, the design data, the gains in the file
   and the stored certificate, and take the largest eigenvalue of each family:

   * synthesis certificates: the design LMIs (22)/(23) or (32)/(33) with Y_j = Ma0 K_j Pbar
     (so the gains actually in the file are checked), the output LMIs (24), and --
     after the change of variables of Theorem 2 -- the analysis LMIs (14)-(16) of Theorem 1;
   * analysis certificates: the analysis LMIs (14)-(16)/(29)-(31) directly.

   Every family must be below -margin; a positive-definite certificate (P, Q, S, R, eps) too.
2. Closed loop: eigenvalues of A_i + m_a B_i K_j for every pair (i, j) and fault level
   (the range's end points among them) with zero delay, and the frozen-vertex H-infinity
   norm from w to z1 by a frequency sweep with the delay as e^{-j w d} for d in
   {0, dbar/2, dbar} and m_a on a grid, beside the certified gamma.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from qcar_model.gainsfile import GainsFile
from qcar_model.vertices import vertices
from synth.certificate import Certificate, CertificateError
from synth.lmis import (
    N_RULES,
    OUTPUT_SIZES,
    Array,
    Spec,
    analysis_terms,
    assemble_numpy,
    blocks,
    output_block,
    pairs,
    scaled_vertices,
    scheduled_combinations,
    sizes_for,
    synthesis_terms,
)

#: Default: every LMI's largest eigenvalue must be below -VERIFY_MARGIN (scaled units).
VERIFY_MARGIN = 1e-9


@dataclass
class Family:
    name: str
    max_eig: float
    worst: str  # which member, e.g. "(22) M i=2 j=3"

    def passed(self, margin: float) -> bool:
        return self.max_eig < -margin


@dataclass
class Report:
    families: list[Family] = field(default_factory=list)
    closed_loop: dict[str, Any] = field(default_factory=dict)
    gamma: float | None = None
    hash_ok: bool = True

    def failures(self, margin: float) -> list[Family]:
        return [f for f in self.families if not f.passed(margin)]


def spec_of(g: GainsFile) -> Spec:
    """The LMI design data of a file (a baseline's: the reliable family over its fault range)."""
    from synth.baselines import analysis_method

    d = g.design
    return Spec(analysis_method(d.method, d.fault_min, d.fault_max), d.dbar_s, d.delay_rate_max, d.fault_min,
                d.fault_max, d.rho, d.variant, d.mismatch)


def _family(name: str, members: list[tuple[str, Array]]) -> Family:
    worst_name, worst = "", -np.inf
    for label, L in members:
        if not np.all(np.isfinite(L)):
            return Family(name, float("inf"), f"{label} (non-finite)")
        lam = float(np.max(np.linalg.eigvalsh((L + L.T) / 2)))
        if lam > worst:
            worst, worst_name = lam, label
    return Family(name, worst, worst_name)


def _at(lst: list[Any] | None, i: int) -> Any:
    """Entry of rule i of a common (one entry) or rule-dependent (four) variable; S absent = 0."""
    if lst is None:
        return np.zeros((4, 4))
    return lst[i] if len(lst) > 1 else lst[0]


def lmi_families(g: GainsFile, cert: Certificate) -> list[Family]:
    """Largest eigenvalue of each LMI family at the certificate, with the file's gains."""
    spec = spec_of(g)
    sc = cert.scaling
    verts = scaled_vertices(g.vehicle, sc)
    Ks = sc.to_scaled_gain(g.gains)
    sizes = sizes_for(spec)
    sd = float(np.sqrt(spec.dbar))
    fams: list[Family] = []
    eps = cert.epsbar
    scheduled = spec.variant == "scheduled"
    n_eps = (2 if scheduled else 2 * len(pairs())) if spec.reliable else 0
    if len(eps) != n_eps:
        return [Family("certificate eps", float("inf"), f"{len(eps)} Lemma-1 scalars, expected {n_eps}")]
    pos = [("P", cert.Pbar)] + [(f"Q[{k}]", q) for k, q in enumerate(cert.Qbar)]
    pos += [(f"R[{k}]", r) for k, r in enumerate(cert.Rbar)]
    pos += [(f"S[{k}]", s) for k, s in enumerate(cert.Sbar or [])]
    pos += [(f"eps {w}{i + 1}{j + 1}", np.array([[e]])) for (w, i, j), e in eps.items()]
    fams.append(_family("positivity (P, Q, S, R, eps > 0)", [(n, -m) for n, m in pos]))

    def e_of(w: str, i: int, j: int) -> float | None:
        if not spec.reliable:
            return None
        return cert.epsbar[(w, 0, 0) if scheduled else (w, i, j)]  # the current form's scalars

    def members_of(build: Callable[[int, int, Array, str], Array]) -> list[tuple[str, Array]]:
        """Every pair matrix (plant rule i, gain row), or (scheduled) the sums of them that the design imposed."""
        if not scheduled:
            return [(f"{w} i={i + 1} j={j + 1}", build(i, j, Ks[j : j + 1, :], w)) for i, j in pairs() for w in "MN"]
        out = []
        for w in "MN":
            for label, members in scheduled_combinations(spec.mismatch):
                out.append((f"{w} {label}", sum((build(i, 0, (np.asarray(c) @ Ks)[None, :], w) for i, c in members),
                                                np.zeros((sum(sizes), sum(sizes))))))
        return out

    if cert.kind == "synthesis":
        X = cert.Pbar
        name = "(22)/(23) Theorem 2" if spec.reliable else "(32)/(33) Corollary 2"
        def design_lmi(i: int, j: int, K: Array, w: str, X: Array = X) -> Array:
            Y = spec.Ma0 * K @ X
            t = synthesis_terms(verts[i], spec, X, _at(cert.Qbar, i), _at(cert.Sbar, i), _at(cert.Rbar, i),
                                _at(cert.Mbar, i), _at(cert.Nbar, i), Y, e_of(w, i, j), cert.gamma**2, w)
            return assemble_numpy(blocks(t, sizes, sd), sizes)

        fams.append(_family(f"{name} design LMIs", members_of(design_lmi)))
        out = [(f"i={i + 1} q={q + 1}", assemble_numpy(output_block(verts[i], q, X, spec.rho, True), OUTPUT_SIZES))
               for i in range(N_RULES) for q in range(2)]
        fams.append(_family("(24)/(34) output constraints", out))
        cert = to_theorem1(cert)
    name = "(14)-(16) Theorem 1" if spec.reliable else "(29)-(31) Corollary 1"
    P = cert.Pbar

    def analysis_lmi(i: int, j: int, K: Array, w: str) -> Array:
        t = analysis_terms(verts[i], spec, K, P, _at(cert.Qbar, i), _at(cert.Sbar, i),
                           _at(cert.Rbar, i), _at(cert.Mbar, i), _at(cert.Nbar, i), e_of(w, i, j),
                           cert.gamma**2, w)
        return assemble_numpy(blocks(t, sizes, sd), sizes)

    fams.append(_family(f"{name} analysis LMIs", members_of(analysis_lmi)))
    out = [(f"i={i + 1} q={q + 1}", assemble_numpy(output_block(verts[i], q, P, spec.rho, False), OUTPUT_SIZES))
           for i in range(N_RULES) for q in range(2)]
    fams.append(_family(f"{name} output constraints", out))
    return fams


def to_theorem1(c: Certificate) -> Certificate:
    """Change of variables of Theorem 2's proof: P = Pbar^-1, Q = P Qbar P, R = Rbar^-1,
    M = diag{P, P, P, 1} Mbar P, eps = 1/epsbar."""
    P: Array = np.asarray(np.linalg.inv(c.Pbar), dtype=float)

    def D(b: list[Array]) -> list[Array]:
        return [P @ b[0] @ P, P @ b[1] @ P, P @ b[2] @ P, b[3] @ P]

    return Certificate(
        kind="analysis",
        scaling=c.scaling,
        Pbar=P,
        Qbar=[P @ q @ P for q in c.Qbar],
        Sbar=[P @ s @ P for s in c.Sbar] if c.Sbar is not None else None,
        Rbar=[np.asarray(np.linalg.inv(r), dtype=float) for r in c.Rbar],
        Mbar=[D(m) for m in c.Mbar],
        Nbar=[D(n) for n in c.Nbar],
        epsbar={k: 1.0 / e for k, e in c.epsbar.items()},
        gamma=c.gamma,
    )


def rule_weights(m1: float, n1: float) -> Array:
    """h1..h4 from the two grades (eq. 10): M1 N1, M1 N2, M2 N1, M2 N2."""
    return np.array([m1 * n1, m1 * (1 - n1), (1 - m1) * n1, (1 - m1) * (1 - n1)])


def scheduled_grid(delta: float, n: int = 5) -> list[tuple[tuple[float, float], tuple[float, float]]]:
    """(plant grades, controller grades) pairs: a 5 x 5 grid of (M1, N1) and each moved by +-delta/2 in each
    grade (clipped to [0, 1]), so that |h_j - h'_j| <= delta as the scheduled certificate assumes."""
    out = []
    for m in np.linspace(0, 1, n):
        for k in np.linspace(0, 1, n):
            for dm in (-delta / 2, 0.0, delta / 2):
                for dk in (-delta / 2, 0.0, delta / 2):
                    out.append(((float(m), float(k)), (float(np.clip(m + dm, 0, 1)), float(np.clip(k + dk, 0, 1)))))
    return out


def fault_grid(spec: Spec, n: int = 5) -> list[float]:
    if not spec.reliable:
        return [1.0]
    return [float(x) for x in np.linspace(spec.fault_min, spec.fault_max, n)]


def closed_loop(g: GainsFile, n_freq: int = 1500) -> dict[str, Any]:
    """Zero-delay eigenvalues of every (A_i, K_j) pair and the frozen-vertex H-infinity sweep (physical units).

    The loop applies sum_j h_j K_j x to the plant sum_i h_i A_i, with the controller's h
    taken at t - d: every mixed pair must be stable, not only the matched (A_i, K_i). A
    scheduled design assumes the controller's weights within delta of the plant's instead,
    so there the check is A(h) + m_a B(h) K(h') on a grid of frozen weights h with h' moved
    by up to delta (:func:`scheduled_grid`). The sweep takes the matched pairs.

    Gains so large that the closed loop overflows or a frequency point is singular do
    not raise: that vertex counts as unstable (max real part inf) and that point's gain
    as unbounded (inf), so the check fails with a reason instead of a traceback.
    """
    spec = spec_of(g)
    verts = vertices(g.vehicle)
    w = np.logspace(-1, 4, n_freq)
    eig_rows = []
    worst = {"hinf": 0.0, "vertex": 0, "fault": 0.0, "delay": 0.0, "freq_hz": 0.0}
    by_delay: dict[str, float] = {}
    def add_eig(a_cl: Array, row: dict[str, Any]) -> None:
        max_real = float(np.max(np.linalg.eigvals(a_cl).real)) if np.all(np.isfinite(a_cl)) else np.inf
        eig_rows.append({**row, "max_real": max_real})

    if spec.variant == "scheduled":
        # matched weights: the plant's h and the controller's h' = h moved by up to delta (frozen), not any (i, j)
        for (hm, hn), (hm2, hn2) in scheduled_grid(spec.mismatch):
            h, h2 = rule_weights(hm, hn), rule_weights(hm2, hn2)
            A = sum(h[i] * verts[i].A for i in range(N_RULES))
            Bh = sum(h[i] * verts[i].B for i in range(N_RULES))
            K = h2 @ g.gains
            for ma in fault_grid(spec):
                with np.errstate(all="ignore"):
                    add_eig(A + ma * Bh @ K[None, :], {"grades": [hm, hn], "controller_grades": [hm2, hn2],
                                                        "fault": ma})
    else:
        for i, p in enumerate(verts):
            for j in range(len(verts)):  # every (A_i, K_j): the plant's rule i meets the controller's rule j
                Kj = g.gains[j : j + 1, :]
                for ma in fault_grid(spec):  # the fault range's end points among them
                    with np.errstate(all="ignore"):
                        add_eig(p.A + ma * p.B @ Kj, {"vertex": i + 1, "gain": j + 1, "fault": ma})
    for i, p in enumerate(verts):
        K = g.gains[i : i + 1, :]
        for ma in fault_grid(spec):
            for d in (0.0, spec.dbar / 2, spec.dbar):
                mags = np.empty(n_freq)
                for k, wk in enumerate(w):
                    e = np.exp(-1j * wk * d)
                    with np.errstate(all="ignore"):
                        try:
                            x = np.linalg.solve(1j * wk * np.eye(4) - p.A - ma * e * p.B @ K, p.B1)
                            mag = abs(((p.C1 + ma * e * p.D1 @ K) @ x)[0, 0])
                        except np.linalg.LinAlgError:  # singular at this point: the gain is unbounded here
                            mag = np.inf
                    mags[k] = mag if np.isfinite(mag) else np.inf
                k = int(np.argmax(mags))
                key = f"{d * 1e3:g} ms"
                by_delay[key] = max(by_delay.get(key, 0.0), float(mags[k]))
                if mags[k] > worst["hinf"]:
                    worst = {"hinf": float(mags[k]), "vertex": i + 1, "fault": ma, "delay": d,
                             "freq_hz": float(w[k] / 2 / np.pi)}
    return {
        "eigen": eig_rows,
        "stable_zero_delay": all(r["max_real"] < 0 for r in eig_rows),
        "hinf_worst": worst,
        "hinf_by_delay": by_delay,
    }


def certificate_families(g: GainsFile) -> list[Family]:
    """The certificate's checks: present when claimed, the same gamma, and every LMI family.

    Raises
    ------
    CertificateError
        The ``[certificate]`` table is malformed (names the field).
    """
    if "certificate" not in g.raw:
        if g.design.certified:
            return [Family("certificate", float("inf"), "design.certified = true but no [certificate] table")]
        return []
    cert = Certificate.from_dict(g.raw["certificate"])
    fams = []
    if g.design.gamma is not None and abs(cert.gamma - g.design.gamma) > 1e-9 * g.design.gamma:
        fams.append(Family("certificate gamma", float("inf"),
                           f"certificate.gamma {cert.gamma} != design.gamma {g.design.gamma}"))
    with np.errstate(all="ignore"):  # huge gains overflow to inf: the family then fails, it does not warn
        try:
            fams += lmi_families(g, cert)
        except np.linalg.LinAlgError as exc:
            fams.append(Family("LMI eigenvalues", float("inf"), f"not computable: {exc}"))
    view = fallback_view(g)
    if view is not None:  # the fallback's own certificate: the all-pairs LMIs with its one gain
        fams += [Family(f"fallback: {f.name}", f.max_eig, f.worst) for f in certificate_families(view)]
    for k in range(len(g.bank)):  # each bank member's Theorem 1 certificate on its own interval
        mv = member_view(g, k)
        if "certificate" not in mv.raw:
            fams.append(Family(f"bank member {k}", float("inf"), "no certificate"))
            continue
        fams += [Family(f"bank member {k}: {f.name}", f.max_eig, f.worst) for f in certificate_families(mv)]
    return [Family(f.name, np.inf, f.worst) if np.isnan(f.max_eig) else f for f in fams]  # NaN fails too


def fallback_view(g: GainsFile) -> GainsFile | None:
    """The file's certified [fallback] as a gains file of its own (four equal rules, variant base), or None."""
    fb = g.fallback
    if fb is None or fb.source != "[fallback]" or not fb.certified:
        return None
    raw = {**g.raw, "certificate": g.raw["fallback"]["certificate"]}
    raw.pop("fallback", None)
    design = replace(g.design, variant="base", mismatch=0.0, gamma=fb.gamma, certified=True)
    return replace(g, gains=np.tile(fb.gain, (N_RULES, 1)), design=design, raw=raw, fallback=None)


def member_view(g: GainsFile, k: int) -> GainsFile:
    """Bank member ``k`` as a gains file of its own: its gain in every rule, its interval as the fault range."""
    m = g.bank[k]
    row = g.raw["bank"]["members"][k]
    raw = {kk: vv for kk, vv in g.raw.items() if kk not in ("bank", "fallback", "certificate")}
    if "certificate" in row:
        raw["certificate"] = row["certificate"]
    design = replace(g.design, method="reliable", variant="base", mismatch=0.0, gamma=m.gamma, certified=m.certified,
                     fault_min=m.lo, fault_max=m.hi)
    return replace(g, gains=np.tile(m.gain, (N_RULES, 1)), design=design, raw=raw, fallback=None, bank=())


#: m_a steps at which a member's reach is re-checked (plus its ends and its interval's).
REACH_CHECK_STEP = 0.05


def bank_families(g: GainsFile) -> list[Family]:
    """The bank's own checks: the intervals cover [floor, 1] with overlaps (the reader checks that too) and
    every member's delayed loop is stable over its stated reach (numpy: eigenvalues and delay margins)."""
    if not g.bank:
        return []
    from synth.bank import REACH_DELAY_FACTOR, check_cover, stable_with_delay

    fams = []
    problem = check_cover(tuple((m.lo, m.hi) for m in g.bank), g.design.fault_min)
    fams.append(Family("bank cover", float("inf") if problem else -1.0, problem or "intervals cover the range"))
    for k, m in enumerate(g.bank):
        pts = sorted({m.reach_lo, m.lo, m.hi, m.reach_hi,
                      *np.arange(m.reach_lo, m.reach_hi, REACH_CHECK_STEP).tolist()})
        bad = [p for p in pts if not stable_with_delay(g.vehicle, m.gain, p, g.design.dbar_s)]
        fams.append(Family(f"bank member {k} reach", float("inf") if bad else -1.0,
                           f"unstable (or delay margin <= {REACH_DELAY_FACTOR:g} d-bar) at m_a = {bad[0]:.3g}"
                           if bad else f"stable over [{m.reach_lo:g}, {m.reach_hi:g}] ({len(pts)} points)"))
    return fams


def certificate_problem(g: GainsFile, margin: float = VERIFY_MARGIN) -> str | None:
    """Why the file's certificate does not hold, in one line, or None when it holds (or there is none).

    numpy only (what ``qcar-ctrl`` runs at configure time): :func:`certificate_families`
    without the closed-loop sweep.
    """
    try:
        bad = [f for f in certificate_families(g) if not f.passed(margin)]
    except CertificateError as exc:
        return str(exc)
    if not bad:
        return None
    f = bad[0]
    if f.name.startswith("certificate") or f.name == "LMI eigenvalues":
        return f"{f.name}: {f.worst}"
    return f"LMI {f.name} fails: max eig {f.max_eig:.3e} >= -{margin:g} at {f.worst}"


def verify(g: GainsFile, margin: float = VERIFY_MARGIN) -> Report:
    """Full verification report of a gains file (raises nothing for a failed check: see Report)."""
    rep = Report(gamma=g.design.gamma, hash_ok=g.hash_ok)
    rep.families += certificate_families(g)
    rep.families += bank_families(g)
    rep.closed_loop = closed_loop(g)
    return rep
