"""The design bank: one ride-comfort gain per interval of the actuator's effectiveness m_a.

Why a bank
----------
The reliable design (Theorem 2) holds one gain over the whole fault range, so it is
tuned for none of it: with a healthy actuator a tuned skyhook beats it. Knowing m_a
(the health estimate, :mod:`controller.health`) lets the controller pick a gain made
for the actuator it has. Each **member** is a gain for an interval [lo, hi] of m_a;
the intervals overlap and cover the range; the full-range reliable design is the
**safe member**, used whenever the estimate cannot be trusted.

The member design (a guaranteed-cost, robust H2 problem)
--------------------------------------------------------
For x' = A_i x + B1 w + m_a B u, u = K x, with the road's vertical velocity w as white
noise (an ISO 8608 road of waviness 2 has a white velocity spectrum), and the cost
output z = [z1 (body acceleration, eq. 5, with the applied force m_a u);
w_s x1 / zmax; w_t kt x2 / ((ms + mu) g); w_u u / 1 kN], the H2 norm from w to z is
at most sqrt(trace W) at every vertex when, with X > 0, Y = K X (Boyd et al. 1994,
Sec. 7.2.1, the guaranteed cost bound):

1. He(A_i X + m B Y) + B1 B1' < 0,
2. [[W, C_i X + m D_i Y], [(.)', X]] > 0,

for the four mass vertices i and m at the interval's ends (both LMIs are affine in
m, so the ends cover the interval, with one X: a common Lyapunov matrix). Minimise
trace W.

3. **Recovery** is the dangerous transition: a gain made for m_a = 0.1 acts ten times
   harder when the actuator comes back, and with the delay it is unstable from
   m_a ~ 0.3 on. Imposing stability up to m_a = 1 with the same X (``stable_at``)
   costs what the bank is for (measured, training roads: 0.53 of passive at m_a = 0.1
   against 0.35 without), so it is off by default, and each member instead carries its
   **reach**: the m_a range, around its interval, over which its closed loop with the
   delay d-bar stays stable at every mass vertex (:func:`reach`). The controller's
   supervisor (:mod:`controller.bank`) leaves a member for the safe one before the
   actuator's effectiveness leaves that reach (docs/bank.md has the argument).

4. **Tuning** (:mod:`synth.bank_tuning`, on by default): the H2 gain knows neither the service's
   force limit nor the roads' peaks. Each member is chosen among H2 gains of heavier force weights,
   with body damping added, by its comfort on training roads within a stroke and tyre budget; the
   best-ranked candidate that is stable with the delay and has its certificate is the member.

The certificates
----------------
Each member carries the Theorem 1 analysis (:func:`synth.design.analyse`, H-infinity
gamma with d-bar and the delay-rate bound, and the output constraints at rho) with
its gain fixed, over its own interval (what it is chosen for). What holds outside it
while the estimate catches up is its reach, checked for constant m_a (docs/bank.md,
"The safety argument").

References: S. Boyd, L. El Ghaoui, E. Feron, V. Balakrishnan, *Linear Matrix
Inequalities in System and Control Theory* (SIAM 1994), Secs. 5.1, 7.2; P. Gahinet,
"Explicit controller formulas for LMI-based H-infinity synthesis" (1996) for the
change of variables Y = K X.
"""

from __future__ import annotations

import itertools
import math
import warnings
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from qcar_model.vehicle import Vehicle
from qcar_model.vertices import plant_matrices, vertex_masses
from synth.design import GAMMA_SLACK, Log, SolveResult, analyse, design, progress
from synth.lmis import Array, Spec

#: Strict LMIs as <= -H2_EPS I in the scaled coordinates.
H2_EPS = 1e-7
#: The SDP's coordinates: x = diag(STATE_SCALE) x~ (cm, cm, dm/s, dm/s), u = FORCE_SCALE u~ (kN),
#: w = W_SCALE w~ (the road velocity in cm/s, so that B1 is of order one).
STATE_SCALE = (0.01, 0.01, 0.1, 0.1)
FORCE_SCALE = 1000.0
W_SCALE = 0.01


class BankError(ValueError):
    """A bad bank request or file (one line naming the field)."""


@dataclass(frozen=True)
class Weights:
    """Weights of the H2 cost output; the acceleration's is 1 (m/s^2)."""

    stroke: float = 0.1  # on x1 / zmax
    tire: float = 0.1  # on the tyre-load ratio kt x2 / ((ms + mu) g)
    force: float = 0.0375  # per kN of commanded force

    def check(self) -> None:
        for name in ("stroke", "tire", "force"):
            w = getattr(self, name)
            if not (np.isfinite(w) and w >= 0):
                raise BankError(f"weights.{name}: must be a finite number >= 0, got {w!r}")


def _scaled(v: Vehicle, ms: float, mu: float, w: Weights) -> tuple[Array, Array, Array, Array, Array, Array]:
    """(A, B, B1, Cz, Da, Du) in the SDP's coordinates at one mass vertex.

    z = Cz x + (m_a Da + Du) u: Da is the applied force's share (the acceleration), Du the
    commanded force's (its weight).
    """
    p = plant_matrices(v, ms, mu)
    T = np.diag(STATE_SCALE)
    Ti = np.linalg.inv(T)
    A = Ti @ p.A @ T
    B = Ti @ p.B * FORCE_SCALE
    B1 = Ti @ p.B1 * W_SCALE
    tire = v.kt / ((ms + mu) * v.g)
    Cz = np.vstack([p.C1, [[w.stroke / v.zmax, 0, 0, 0]], [[0, w.tire * tire, 0, 0]], [[0, 0, 0, 0]]]) @ T
    Da = np.array([[p.D1[0, 0] * FORCE_SCALE], [0.0], [0.0], [0.0]])
    Du = np.array([[0.0], [0.0], [0.0], [w.force]])
    return A, B, B1, Cz, Da, Du


def member_gain(v: Vehicle, lo: float, hi: float, weights: Weights, stable_at: tuple[float, ...] = (),
                alpha: float = 0.0, solver: str = "CLARABEL") -> tuple[Array, float]:
    """The H2 guaranteed-cost gain (1 x 4, physical: N per m, m/s) for m_a in [lo, hi] and its cost bound.

    The cost bound is sqrt(trace W) in the SDP's units (comparable between members of one
    vehicle and weighting only). Raises :class:`BankError` when the SDP does not solve.
    """
    import cvxpy

    cp: Any = cvxpy
    weights.check()
    if not (0 < lo < hi <= 1):
        raise BankError(f"member interval [{lo}, {hi}] must lie in (0, 1] with lo < hi")
    X: Any = cp.Variable((4, 4), symmetric=True)
    Y: Any = cp.Variable((1, 4))
    W: Any = cp.Variable((4, 4), symmetric=True)
    eye = np.eye(4)
    cons = [X >> H2_EPS * eye]
    for ms, mu in vertex_masses(v):
        A, B, B1, Cz, Da, Du = _scaled(v, ms, mu, weights)
        for m in (lo, hi):
            AX = A @ X + m * B @ Y
            cons.append(AX + AX.T + B1 @ B1.T << -H2_EPS * eye)
            Z = Cz @ X + (m * Da + Du) @ Y
            blk = cp.bmat([[W, Z], [Z.T, X]])
            cons.append((blk + blk.T) / 2 >> H2_EPS * np.eye(8))
        for m in sorted(set(stable_at) - {lo, hi}):
            AX = A @ X + m * B @ Y
            cons.append(AX + AX.T + 2 * alpha * X << -H2_EPS * eye)
    prob = cp.Problem(cp.Minimize(cp.trace(W)), cons)
    try:
        with warnings.catch_warnings():  # "may be inaccurate": the status says so, and the certificate decides
            warnings.simplefilter("ignore", UserWarning)
            prob.solve(solver=solver)
    except cp.error.SolverError as exc:
        raise BankError(f"member [{lo:g}, {hi:g}]: the H2 SDP failed ({exc})") from None
    if prob.status not in ("optimal", "optimal_inaccurate"):
        raise BankError(f"member [{lo:g}, {hi:g}]: the H2 SDP is {prob.status}")
    Ks = np.asarray(Y.value) @ np.linalg.inv(np.asarray(X.value))
    K: Array = FORCE_SCALE * Ks @ np.linalg.inv(np.diag(STATE_SCALE))
    return K, float(np.sqrt(max(prob.value, 0.0)))


def as_dict(w: Weights) -> dict[str, Any]:
    return {"stroke": w.stroke, "tire": w.tire, "force": w.force}


#: The default grid: 14 narrow intervals, each about 1.2 wide, overlapping by a few per cent. A member robust
#: over a wide interval is conservative (training roads, m_a = 1: over [0.82, 1] 0.92 of the skyhook's RMS,
#: over [0.9, 1] 0.85, over [0.95, 1] 0.79); narrower ones ask more of the estimate and switch more often.
DEFAULT_GRID: tuple[tuple[float, float], ...] = (
    (0.1, 0.12), (0.115, 0.14), (0.135, 0.165), (0.16, 0.2), (0.19, 0.235), (0.225, 0.28), (0.27, 0.33),
    (0.32, 0.39), (0.38, 0.46), (0.45, 0.55), (0.53, 0.66), (0.64, 0.8), (0.78, 0.92), (0.9, 1.0))
#: Weights tuned on the training roads (ISO C, seeds 100-102): the comfort hardly moves with them within the
#: stroke, tyre and force budget (docs/bank.md).
DEFAULT_WEIGHTS = Weights(stroke=0.03, tire=0.03, force=0.01)
#: The fault range's floor: the safe member (Theorem 2) covers [FLOOR, 1].
FLOOR = 0.1
#: The reach is searched on this grid of m_a (steps) and must keep this delay margin over d-bar.
REACH_STEP = 0.01
REACH_DELAY_FACTOR = 1.5


#: Frequencies of the loop-gain sweep behind the delay margin (rad/s).
_W = 2 * np.pi * np.logspace(-2, 3, 4000)


def delay_margin(A: Array, B: Array, K: Array, m_a: float) -> float:
    """The least constant delay (s) that destabilises u = m_a K x(t - d) of a loop stable at d = 0, or inf.

    The loop gain L(jw) = m_a K (jw I - A)^-1 B (batched over the sweep); at each crossing of |L| = 1 the
    phase left to -pi over the frequency (as :func:`synth.report.delay_margin`, vectorised).
    """
    n = A.shape[0]
    M = 1j * _W[:, None, None] * np.eye(n)[None] - A[None]
    L = m_a * (K @ np.linalg.solve(M, np.broadcast_to(B, (len(_W), n, 1))))[:, 0, 0]
    mag = np.abs(L) - 1.0
    ks = np.nonzero(np.sign(mag[:-1]) != np.sign(mag[1:]))[0]
    if len(ks) == 0:
        return math.inf
    a = mag[ks] / (mag[ks] - mag[ks + 1])
    wc = _W[ks] + a * (_W[ks + 1] - _W[ks])
    lc = L[ks] + a * (L[ks + 1] - L[ks])
    return float(np.min((np.angle(lc) % (2 * np.pi)) / wc))


def stable_with_delay(v: Vehicle, K: Array, m_a: float, dbar: float) -> bool:
    """u = m_a K x(t - d) is stable at every mass vertex for every constant d <= REACH_DELAY_FACTOR * dbar."""
    for ms, mu in vertex_masses(v):
        p = plant_matrices(v, ms, mu)
        if np.max(np.linalg.eigvals(p.A + m_a * p.B @ K).real) >= 0:
            return False
        if delay_margin(p.A, p.B, K, m_a) <= REACH_DELAY_FACTOR * dbar:
            return False
    return True


def reach(v: Vehicle, K: Array, lo: float, hi: float, dbar: float, floor: float = FLOOR) -> tuple[float, float]:
    """The widest [a, b] around [lo, hi] (REACH_STEP apart, within [floor, 1]) where the loop stays stable.

    Stable: :func:`stable_with_delay` at [lo, hi]'s ends and middle and at every step outwards (a constant
    m_a: what the switching can meet the member at). Raises :class:`BankError` if [lo, hi] itself is not.
    """
    for m in (lo, (lo + hi) / 2, hi):
        if not stable_with_delay(v, K, m, dbar):
            raise BankError(f"member [{lo:g}, {hi:g}]: its loop is not stable with the delay at m_a = {m:g}")
    b = hi
    while b < 1.0 - 1e-12:
        nxt = min(1.0, b + REACH_STEP)
        if not stable_with_delay(v, K, nxt, dbar):
            break
        b = nxt
    a = lo
    while a > floor + 1e-12:
        nxt = max(floor, a - REACH_STEP)
        if not stable_with_delay(v, K, nxt, dbar):
            break
        a = nxt
    return round(a, 6), round(b, 6)


@dataclass
class Member:
    """One member of the bank: the gain for m_a in [lo, hi], its reach and its Theorem 1 certificate."""

    lo: float
    hi: float
    K: Array  # 1 x 4, physical
    cost: float  # sqrt(trace W) of the H2 design (scaled units)
    reach: tuple[float, float]
    analysis: SolveResult
    force_weight: float | None = None  # the H2 design's force weight (per kN)
    added_damping: float = 0.0  # body damping added by the tuning (N s/m)
    train_score: float | None = None  # RMS accel / passive on the training roads (None: untuned)


@dataclass
class BankResult:
    members: list[Member]
    safe: SolveResult  # Theorem 2 over [floor, 1]
    safe_spec: Spec
    weights: Weights
    seconds: float


def check_cover(grid: tuple[tuple[float, float], ...], floor: float = FLOOR) -> str | None:
    """Why the intervals do not cover [floor, 1] with overlaps (in one line), or None."""
    if not grid:
        return "no members"
    iv = sorted(grid)
    for lo, hi in iv:
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo < hi <= 1):
            return f"interval [{lo:g}, {hi:g}] must satisfy 0 < lo < hi <= 1"
    if abs(iv[0][0] - floor) > 1e-9:
        return f"the lowest interval starts at {iv[0][0]:g}, not at the range's floor {floor:g}"
    if abs(iv[-1][1] - 1.0) > 1e-9:
        return f"the highest interval ends at {iv[-1][1]:g}, not at 1"
    for (a0, b0), (a1, b1) in itertools.pairwise(iv):
        if a1 >= b0:
            return f"intervals [{a0:g}, {b0:g}] and [{a1:g}, {b1:g}] do not overlap"
        if b1 <= b0:
            return f"interval [{a1:g}, {b1:g}] lies inside [{a0:g}, {b0:g}]"
    return None


def parse_grid(text: str) -> tuple[tuple[float, float], ...]:
    """``"0.1:0.2,0.15:0.3"`` as intervals (BankError naming the item)."""
    out = []
    for item in text.split(","):
        try:
            lo, hi = (float(x) for x in item.split(":"))
        except ValueError:
            raise BankError(f"--grid: {item!r} is not LO:HI") from None
        out.append((lo, hi))
    return tuple(out)


def member_candidates(v: Vehicle, lo: float, hi: float, weights: Weights) -> list[Any]:
    """The tuning's ranked candidates for [lo, hi] (:func:`synth.bank_tuning.tune_member` on this bank's H2
    design), best first; each a :class:`synth.bank_tuning.Candidate`."""
    from synth.bank_tuning import tune_member

    return tune_member(v, lo, hi, lambda fw: member_gain(v, lo, hi, replace(weights, force=fw)), weights.force)


#: Tuned candidates tried for a certificate before the plain H2 gain is taken.
CERTIFY_TRIES = 3


def _certified(v: Vehicle, lo: float, hi: float, K: Array, dbar: float, delay_rate_max: float, rho: float,
               floor: float, solver: str) -> tuple[tuple[float, float], SolveResult]:
    """The reach and the Theorem 1 certificate of the gain K on [lo, hi] (BankError when either fails)."""
    r = reach(v, K, lo, hi, dbar, floor)
    try:
        an = analyse(v, Spec("reliable", dbar, delay_rate_max, lo, hi, rho), np.tile(K, (4, 1)),
                     form="theorem1", solver=solver, slack=GAMMA_SLACK, log=lambda m: None)
    except Exception as exc:
        raise BankError(f"member [{lo:g}, {hi:g}]: no Theorem 1 certificate ({exc})") from None
    return r, an


def design_member(v: Vehicle, lo: float, hi: float, weights: Weights, dbar: float, delay_rate_max: float,
                  rho: float, floor: float, solver: str, tune: bool = True) -> Member:
    """One member: its gain (tuned, :mod:`synth.bank_tuning`, unless ``tune`` is false), reach and Theorem 1
    certificate on [lo, hi] (a plain function of its arguments: the bank's members are solved in parallel).

    With tuning, the best-ranked of the first :data:`CERTIFY_TRIES` candidates that is stable with the delay
    and certified is the member; if none is, the plain H2 gain, which must be.
    """
    if tune:
        for c in member_candidates(v, lo, hi, weights)[:CERTIFY_TRIES]:
            try:
                r, an = _certified(v, lo, hi, c.K, dbar, delay_rate_max, rho, floor, solver)
            except BankError:
                continue
            return Member(lo, hi, c.K, c.cost, r, an, c.force_weight, c.added_damping, c.score)
    K, cost = member_gain(v, lo, hi, weights)
    r, an = _certified(v, lo, hi, K, dbar, delay_rate_max, rho, floor, solver)
    return Member(lo, hi, K, cost, r, an, weights.force)


def design_safe(v: Vehicle, spec: Spec, solver: str) -> SolveResult:
    """The safe member: Theorem 2 over the whole range (a campaign task)."""
    return design(v, spec, solver=solver, log=lambda m: None)


def design_bank(v: Vehicle, dbar: float, delay_rate_max: float, rho: float = 1.0,
                grid: tuple[tuple[float, float], ...] = DEFAULT_GRID, weights: Weights = DEFAULT_WEIGHTS,
                floor: float = FLOOR, solver: str = "auto", log: Log = progress, workers: int | None = None,
                scheduler: str | None = None, tune: bool = True) -> BankResult:
    """Every member (H2 gain, tuned unless ``tune`` is false, reach, Theorem 1 certificate on its interval)
    and the safe member (Theorem 2).

    The solves are independent tasks of one campaign (:mod:`qcar_rt.campaign`): ``workers=1`` one after
    another here, else on a local Dask cluster (default: one worker per CPU) or the running one at
    ``scheduler``; the result is the serial one.

    Raises
    ------
    BankError
        Bad grid or weights, or a member that does not solve or cannot be certified.
    synth.design.DesignError
        The safe member's design does not solve.
    qcar_rt.campaign.CampaignError
        Dask missing for a parallel run, or a worker of another qcar.
    """
    import time

    from qcar_rt.campaign import Task, run

    problem = check_cover(grid, floor)
    if problem:
        raise BankError(f"--grid: {problem}")
    weights.check()
    t0 = time.perf_counter()
    iv = sorted(grid)
    safe_spec = Spec("reliable", dbar, delay_rate_max, floor, 1.0, rho)
    tasks = [Task({"kind": "bank-safe", "floor": floor}, design_safe, (v, safe_spec, solver),
                  f"safe member, Theorem 2 over [{floor:g}, 1]")]
    tasks += [Task({"kind": "bank-member", "lo": lo, "hi": hi, "tune": tune}, design_member,
                   (v, lo, hi, weights, dbar, delay_rate_max, rho, floor, solver, tune), f"member [{lo:g}, {hi:g}]")
              for lo, hi in iv]
    log(f"bank: the safe member (Theorem 2 over m_a in [{floor:g}, 1]) and {len(iv)} members")
    out = run(tasks, workers=workers, scheduler=scheduler, what="qcar-synth bank", log=log)
    safe: SolveResult = out[0]
    members: list[Member] = out[1:]
    for k, m in enumerate(members):
        tuned = "" if m.train_score is None else (f", force weight {m.force_weight:g}/kN, +{m.added_damping:g} N s/m, "
                                                  f"training {m.train_score:.3f} of passive")
        log(f"bank: member {k} [{m.lo:g}, {m.hi:g}]: K = {np.array2string(m.K[0], precision=0)}, reach "
            f"[{m.reach[0]:g}, {m.reach[1]:g}], gamma = {m.analysis.gamma:.4g} ({m.analysis.seconds:.1f} s){tuned}")
    return BankResult(members, safe, safe_spec, weights, time.perf_counter() - t0)


def bank_table(res: BankResult) -> dict[str, Any]:
    """The file's [bank] table: the weights, the floor and one inline table per member."""
    return {
        "floor": res.safe_spec.fault_min,
        "weights": as_dict(res.weights),
        "seconds": round(res.seconds, 3),
        "members": [{"lo": m.lo, "hi": m.hi, "gain": [float(x) for x in m.K[0]], "reach_lo": m.reach[0],
                     "reach_hi": m.reach[1], "cost": m.cost, "gamma": m.analysis.gamma, "certified": True,
                     **({} if m.force_weight is None else {"force_weight": m.force_weight}),
                     "added_damping": m.added_damping,
                     **({} if m.train_score is None else {"train_score": m.train_score}),
                     "certificate": m.analysis.certificate.to_dict()} for m in res.members],
    }


def member_spec(spec: Spec, lo: float, hi: float) -> Spec:
    """The Theorem 1 data of a member: the file's delay data over the member's interval."""
    return replace(spec, method="reliable", fault_min=lo, fault_max=hi, variant="base", mismatch=0.0)
