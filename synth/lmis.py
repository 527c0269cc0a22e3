"""The LMIs of Theorem 1/2 and Corollary 1/2, rebuilt from the proof (numpy only).

The printed LMIs (14)-(16), (22)-(24), (29)-(34) are damaged by OCR. This module is
what we concluded from the proof; the block structure below is the single source of
truth for the cvxpy design (:mod:`synth.design`) and the numpy verifier
(:mod:`synth.verify`). Nothing here imports cvxpy: every function works on numpy
arrays, and on cvxpy expressions when :mod:`synth.design` passes them in.

Reconstruction
--------------
Closed loop (12), pair (i, j) with h_i at t and h_j^d at t - d(t)::

    x' = A_i x + m_a B_i K_j x(t-d) + B1_i w,   z1 = C1_i x + m_a D1_i K_j x(t-d)

Functional (17): V = x'Px + int_{t-dbar}^t x'Qx + int_{t-d(t)}^t x'Sx +
int_{-dbar}^0 int_{t+a}^t x_dot' R x_dot. Its derivative (18) -- the printed one has
Q and S swapped in the delayed term and S for R in the d-bar term -- is::

    V' <= 2x'Px' + x'(Q+S)x - (1-mu) x_d'S x_d - x_dbar'Q x_dbar
          + dbar x_dot'R x_dot - int_{t-dbar}^t x_dot'R x_dot

With xi = [x, x_d, x_dbar, w] and the free-weighting identities
2 xi'M (x - x_d - int_{t-d}^t x_dot) = 0 and 2 xi'N (x_d - x_dbar - int_{t-dbar}^{t-d} x_dot) = 0
(M, N stack four blocks, the last one 1 x n for w), the bound
-2 xi'M int x_dot <= d xi'M R^-1 M'xi + int x_dot'R x_dot and its twin give
V' + z1'z1 - gamma^2 w'w <= xi' [Phi + d M R^-1 M' + (dbar - d) N R^-1 N'] xi, which is
affine in d(t) in [0, dbar]: it suffices at d = dbar (the "M" LMI) and d = 0 (the "N"
LMI). Schur complements give, in block order [x, x_d, x_dbar, w | m | z1 | r]::

    [ Theta + sym(Xi2)   sqrt(dbar) M   Psi   sqrt(dbar) Upsilon R ]
    [        *               -R          0           0             ]  < 0
    [        *                *         -I           0             ]
    [        *                *          *          -R             ]

    Theta: (x,x) sym(PA)+Q+S, (x,x_d) m_a PBK, (x,w) PB1, (x_d,x_d) -(1-mu)S,
           (x_dbar,x_dbar) -Q, (w,w) -gamma^2
    Xi2 = [M, N-M, -N, 0] (column blocks),  Psi = [C1, m_a D1 K, 0, 0]',
    Upsilon = [A, m_a B K, 0, B1]'

**All 16 (i, j) pairs** are needed: h_j^d is taken at t - d(t), so h_i h_j^d is not
symmetric and the usual i < j relaxation does not apply.

Fault (Lemma 1). m_a = Ma0 (1 + L_a), |L_a| <= J_a with Ma0 = (m_lo + m_hi)/2 and
J_a = (m_hi - m_lo)/(m_hi + m_lo) -- 2/3 for [0.1, 0.5], not the 0.2 printed. The
m_a-dependent part is (m_a - Ma0)(U V' + V U') with U = [PB, 0, 0, 0 | 0 | D1 | sqrt(dbar) RB]
and V = [0, K', 0, 0 | 0 | 0 | 0]; Lemma 1 bounds it by eps^-1 J_a U U' + eps J_a Ma0^2 V V',
two more Schur columns: U with -eps/J_a, and eps Ma0 V with -eps/J_a (Theorem 1,
eps_1ij for the M LMI, eps_2ij for the N LMI). The standard design (Corollary 1/2) is
m_a = 1 without these two columns.

Synthesis (Theorem 2 / Corollary 2). Congruence with diag{X, X, X, 1, X, 1, R^-1, eps^-1,
eps^-1}, X = Pbar = P^-1, and Qbar = XQX, Sbar = XSX, Rbar = R^-1,
Mbar = diag{X, X, X, 1} M X, Nbar likewise, Y_j = Ma0 K_j X, epsbar = 1/eps, turns every
block linear except -X R X = -Pbar Rbar^-1 Pbar in the (m, m) block, which is bounded by
Rbar - 2 Pbar (from (Rbar - Pbar) Rbar^-1 (Rbar - Pbar) >= 0). The synthesis LMI is::

    (x,x) sym(A Pbar)+Qbar+Sbar, (x,x_d) B Y_j, (x,w) B1, (x_d,x_d) -(1-mu)Sbar,
    (x_dbar,x_dbar) -Qbar, (w,w) -gamma^2, + sym(Xi2bar)
    m column sqrt(dbar) Mbar (Nbar),  (m,m) Rbar - 2 Pbar
    z1 column [(C1 Pbar)', (D1 Y_j)', 0, 0],  (z1,z1) -1
    r column sqrt(dbar) [(A Pbar)', (B Y_j)', 0, B1'],  (r,r) -Rbar
    f1 column epsbar [B, 0, 0, 0 | 0 | D1 | sqrt(dbar) B],  (f1,f1) -epsbar/J_a
    f2 column [0, Y_j', 0, 0 | 0 | 0 | 0],  (f2,f2) -epsbar/J_a

and K_j = Ma0^-1 Y_j Pbar^-1. Output constraints (16)/(24): rho {C2_i}_q' {C2_i}_q < P
for q = 1, 2 and every rule, i.e. [[-Pbar, sqrt(rho) Pbar C2q'], [*, -1]] < 0; with
x'Px < rho they give |z2_q| < 1 for disturbance energy below (rho - V(0))/gamma^2.

Variants. Remark 3 (``s0``): S = 0, for a delay of unknown rate (mu unused).
Remark 2 (``fuzzy-lyapunov``): Q, S, R, M, N rule-dependent (index i of the pair).
Note: the paper's remark ignores the time derivative of h_i inside the integral terms,
so that certificate holds for frozen (slowly varying) masses only; the gains file says so.

Numerics. The LMIs are written in scaled coordinates x = Tx x~, u = Tu u~ (w and z1 stay
SI, so gamma is physical); every strict inequality is "<= -eps I" with an explicit eps.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from qcar_model.vehicle import Vehicle
from qcar_model.vertices import Plant, vertices

Array = NDArray[np.float64]
N_STATE = 4
N_RULES = 4
#: Block sizes in LMI order: x, x_d, x_dbar, w, m, z1, r, f1, f2.
BLOCKS_STANDARD = (4, 4, 4, 1, 4, 1, 4)
BLOCKS_RELIABLE = (*BLOCKS_STANDARD, 1, 1)
#: Design variants: the paper's (base), Remark 3 (s0), Remark 2 (fuzzy-lyapunov), and the scheduled design.
VARIANTS = ("base", "s0", "fuzzy-lyapunov", "scheduled")


@dataclass(frozen=True)
class Scaling:
    """Coordinates of the SDP: x = diag(state) x~, u = force u~ (w, z1 stay SI)."""

    state: tuple[float, float, float, float] = (0.01, 0.01, 0.1, 0.1)  # cm, cm, dm/s, dm/s: CVXOPT converges here
    force: float = 1000.0  # kN

    @property
    def Tx(self) -> Array:
        return np.diag(np.array(self.state, dtype=float))

    def to_scaled_gain(self, K: Array) -> Array:
        """K~ = Tu^-1 K Tx for u = K x."""
        Ks: Array = np.asarray(K, dtype=float) @ self.Tx / self.force
        return Ks

    def to_physical_gain(self, Ks: Array) -> Array:
        """K = Tu K~ Tx^-1."""
        K: Array = self.force * np.asarray(Ks, dtype=float) @ np.linalg.inv(self.Tx)
        return K


@dataclass(frozen=True)
class Spec:
    """Design data that fixes the LMIs: delay bound, rate, fault range, rho, variant."""

    method: str  # "standard" | "reliable"
    dbar: float  # s
    delay_rate_max: float  # mu of the paper: |d'(t)| <= delay_rate_max < 1
    fault_min: float = 1.0
    fault_max: float = 1.0
    rho: float = 1.0
    variant: str = "base"  # "base" | "s0" | "fuzzy-lyapunov" | "scheduled"
    mismatch: float = 0.0  # scheduled: delta, the bound on |h_j(t - d(t)) - h_j(t)| (see scheduled_combinations)

    @property
    def reliable(self) -> bool:
        return self.method == "reliable"

    @property
    def Ma0(self) -> float:
        return (self.fault_min + self.fault_max) / 2.0 if self.reliable else 1.0

    @property
    def Ja(self) -> float:
        return (self.fault_max - self.fault_min) / (self.fault_max + self.fault_min) if self.reliable else 0.0

    def check(self) -> None:
        if self.method not in ("standard", "reliable"):
            raise ValueError(f"method must be 'standard' or 'reliable', got {self.method!r}")
        if self.variant not in VARIANTS:
            raise ValueError(f"variant must be one of {', '.join(VARIANTS)}, got {self.variant!r}")
        if not (np.isfinite(self.mismatch) and 0 <= self.mismatch < 1):
            raise ValueError(f"the membership mismatch bound must be in [0, 1), got {self.mismatch!r}")
        if self.mismatch and self.variant != "scheduled":
            raise ValueError("a membership mismatch bound is only used by the 'scheduled' variant")
        if not (np.isfinite(self.dbar) and self.dbar > 0):
            raise ValueError(f"dbar must be a positive delay bound, got {self.dbar!r}")
        if not (np.isfinite(self.delay_rate_max) and 0 <= self.delay_rate_max < 1):
            raise ValueError(f"delay_rate_max must be in [0, 1), got {self.delay_rate_max!r}")
        if not (np.isfinite(self.rho) and self.rho > 0):
            raise ValueError(f"rho must be positive, got {self.rho!r}")
        if self.reliable and not (0 < self.fault_min < self.fault_max <= 1):
            raise ValueError(
                f"fault range must satisfy 0 < min < max <= 1 (m_a is an effectiveness), "
                f"got [{self.fault_min}, {self.fault_max}]"
            )


def scaled_vertices(v: Vehicle, sc: Scaling) -> list[Plant]:
    """The four rule models in the SDP's coordinates."""
    Tx, Txi, Tu = sc.Tx, np.linalg.inv(sc.Tx), sc.force
    out = []
    for p in vertices(v):
        out.append(
            Plant(
                A=Txi @ p.A @ Tx,
                B=Txi @ p.B * Tu,
                B1=Txi @ p.B1,
                C1=p.C1 @ Tx,
                D1=p.D1 * Tu,
                C2=p.C2 @ Tx,
            )
        )
    return out


@dataclass
class Terms:
    """Blocks of one LMI, operands already multiplied (numpy arrays or cvxpy expressions).

    Indices: 0 x, 1 x_d, 2 x_dbar, 3 w, 4 m, 5 z1, 6 r, 7 f1, 8 f2.
    """

    a00: Any
    a01: Any
    a03: Any
    a11: Any
    a22: Any
    gamma2: Any
    W: Sequence[Any]  # free-weighting stack (4 blocks) of this LMI: M or N
    M: Sequence[Any]
    N: Sequence[Any]
    mm: Any
    z0: Any
    z1: Any
    r0: Any
    r1: Any
    r3: Any
    rr: Any
    f1: tuple[Any, Any, Any, Any] | None = None  # rows x, z1, r and the diagonal
    f2: tuple[Any, Any] | None = None  # row x_d and the diagonal


def _xi2(M: Sequence[Any], N: Sequence[Any], r: int, c: int) -> Any:
    """Block (r, c) of Xi2 = [M, N - M, -N, 0]."""
    if c == 0:
        return M[r]
    if c == 1:
        return N[r] - M[r]
    if c == 2:
        return -N[r]
    return None


def blocks(t: Terms, sizes: Sequence[int], sqrt_dbar: float) -> list[list[Any]]:
    """Upper-triangular block list of the LMI (None = zero); the lower part is the transpose."""
    nb = len(sizes)
    B: list[list[Any]] = [[None] * nb for _ in range(nb)]

    def add(r: int, c: int, val: Any) -> None:
        if val is None:
            return
        B[r][c] = val if B[r][c] is None else B[r][c] + val

    add(0, 0, t.a00)
    add(0, 1, t.a01)
    add(0, 3, t.a03)
    add(1, 1, t.a11)
    add(2, 2, t.a22)
    add(3, 3, -t.gamma2 * np.eye(1))
    for r in range(4):  # sym(Xi2), upper triangle
        for c in range(r, 4):
            s1 = _xi2(t.M, t.N, r, c)
            s2 = _xi2(t.M, t.N, c, r)
            add(r, c, s1)
            if s2 is not None:
                add(r, c, s2.T)
    for r in range(4):
        add(r, 4, sqrt_dbar * t.W[r])
    add(4, 4, t.mm)
    add(0, 5, t.z0)
    add(1, 5, t.z1)
    add(5, 5, -np.eye(1))
    add(0, 6, sqrt_dbar * t.r0)
    add(1, 6, sqrt_dbar * t.r1)
    add(3, 6, sqrt_dbar * t.r3)
    add(6, 6, t.rr)
    if t.f1 is not None:
        fx, fz, fr, fd = t.f1
        add(0, 7, fx)
        add(5, 7, fz)
        add(6, 7, fr)
        add(7, 7, fd)
    if t.f2 is not None:
        fxd, fd2 = t.f2
        add(1, 8, fxd)
        add(8, 8, fd2)
    return B


def assemble_numpy(B: list[list[Any]], sizes: Sequence[int]) -> Array:
    """Dense symmetric matrix from an upper-triangular block list of numpy arrays."""
    offs = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
    L = np.zeros((offs[-1], offs[-1]))
    for r in range(len(sizes)):
        for c in range(r, len(sizes)):
            blk = B[r][c]
            if blk is None:
                continue
            blk = np.asarray(blk, dtype=float).reshape(sizes[r], sizes[c])
            L[offs[r]:offs[r + 1], offs[c]:offs[c + 1]] = blk
            if r != c:
                L[offs[c]:offs[c + 1], offs[r]:offs[r + 1]] = blk.T
    return L


def sizes_for(spec: Spec) -> tuple[int, ...]:
    return BLOCKS_RELIABLE if spec.reliable else BLOCKS_STANDARD


def synthesis_terms(
    p: Plant,
    spec: Spec,
    X: Any,
    Qb: Any,
    Sb: Any,
    Rb: Any,
    Mb: Sequence[Any],
    Nb: Sequence[Any],
    Y: Any,
    epsb: Any,
    gamma2: Any,
    which: str,
) -> Terms:
    """Terms of the synthesis LMI (22)/(23) or (32)/(33) for one pair; ``which`` is "M" or "N"."""
    sd = float(np.sqrt(spec.dbar))
    AX = p.A @ X
    BY = p.B @ Y
    t = Terms(
        a00=AX + AX.T + Qb + Sb,
        a01=BY,
        a03=p.B1,
        a11=-(1.0 - spec.delay_rate_max) * Sb,
        a22=-Qb,
        gamma2=gamma2,
        W=Mb if which == "M" else Nb,
        M=Mb,
        N=Nb,
        mm=Rb - 2 * X,
        z0=(p.C1 @ X).T,
        z1=(p.D1 @ Y).T,
        r0=AX.T,
        r1=BY.T,
        r3=p.B1.T,
        rr=-Rb,
    )
    if spec.reliable:
        inv_ja = 1.0 / spec.Ja
        t.f1 = (epsb * p.B, epsb * p.D1, epsb * sd * p.B, -inv_ja * epsb * np.eye(1))
        t.f2 = (Y.T, -inv_ja * epsb * np.eye(1))
    return t


def analysis_terms(
    p: Plant,
    spec: Spec,
    K: Any,
    P: Any,
    Q: Any,
    S: Any,
    R: Any,
    M: Sequence[Any],
    N: Sequence[Any],
    eps: Any,
    gamma2: Any,
    which: str,
) -> Terms:
    """Terms of the analysis LMI (14)/(15) or (29)/(30) for fixed gains K (scaled), one pair."""
    sd = float(np.sqrt(spec.dbar))
    BK = spec.Ma0 * (p.B @ K)
    PA = P @ p.A
    RB = R @ p.B
    t = Terms(
        a00=PA + PA.T + Q + S,
        a01=P @ BK,
        a03=P @ p.B1,
        a11=-(1.0 - spec.delay_rate_max) * S,
        a22=-Q,
        gamma2=gamma2,
        W=M if which == "M" else N,
        M=M,
        N=N,
        mm=-R,
        z0=p.C1.T,
        z1=(spec.Ma0 * (p.D1 @ K)).T,
        r0=(R @ p.A).T,
        r1=(R @ BK).T,
        r3=(R @ p.B1).T,
        rr=-R,
    )
    if spec.reliable:
        inv_ja = 1.0 / spec.Ja
        t.f1 = (P @ p.B, p.D1, sd * RB, -inv_ja * eps * np.eye(1))
        t.f2 = (eps * spec.Ma0 * K.T, -inv_ja * eps * np.eye(1))
    return t


def output_block(p: Plant, q: int, X: Any, rho: float, synthesis: bool) -> list[list[Any]]:
    """(24) [[-Pbar, sqrt(rho) Pbar C2q'], [*, -1]] or (16) [[-P, sqrt(rho) C2q'], [*, -1]]."""
    c = p.C2[q : q + 1, :]
    off = np.sqrt(rho) * ((X @ c.T) if synthesis else c.T)
    return [[-X, off], [None, -np.eye(1)]]


OUTPUT_SIZES = (4, 1)


def pairs() -> list[tuple[int, int]]:
    """All 16 (i, j) rule pairs (see module docs: no i < j relaxation)."""
    return [(i, j) for i in range(N_RULES) for j in range(N_RULES)]


def unit(j: int) -> tuple[float, ...]:
    """Gain weights of rule j alone."""
    return tuple(1.0 if k == j else 0.0 for k in range(N_RULES))


def mismatch_vertices(delta: float) -> list[tuple[float, ...]]:
    """Vertices of E = {e : sum_j e_j = 0, |e_j| <= delta} in R^4: the permutations of (delta, delta, -delta, -delta).

    A vertex of the box cut by one hyperplane has three coordinates at a bound; the fourth is
    minus their sum, +-delta or +-3 delta, and only +-delta lies in the box. delta = 0 gives e = 0.
    """
    if delta == 0:
        return [(0.0,) * N_RULES]
    out = []
    for plus in itertools.combinations(range(N_RULES), N_RULES // 2):
        out.append(tuple(delta if k in plus else -delta for k in range(N_RULES)))
    return out


def scheduled_combinations(delta: float) -> list[tuple[str, list[tuple[int, tuple[float, ...]]]]]:
    """The scheduled design's LMIs: each a sum of pair matrices Xi_i(G) of plant rule i and gain G = sum_k w_k G_k.

    Derivation (module :mod:`synth.scheduled` has it step by step): with the controller's
    weights h_j(t - d) = h_j(t) + e_j, sum_j e_j = 0, |e_j| <= delta, the closed-loop LMI is
    G(h, e) = sum_ij h_i (h_j + e_j) Xi_ij = sum_ij h_i h_j Xi^e_ij with
    Xi^e_ij = Xi_ij + sum_k e_k Xi_ik (sum_j h_j = 1). Xi_ik is affine in the gain and the
    e_k sum to zero, so Xi^e_ij is the pair matrix of rule i at the gain G_j + sum_k e_k G_k.
    G is affine in e: it suffices at the vertices of E (:func:`mismatch_vertices`); for each,
    the matched double sum is negative when Xi^e_ii < 0 and Xi^e_ij + Xi^e_ji < 0 for i < j
    (Tanaka-Wang). Each entry: (label, [(plant rule i, gain weights w), ...]).
    """
    out = []
    for v, e in enumerate(mismatch_vertices(delta)):
        def gain(j: int, e: tuple[float, ...] = e) -> tuple[float, ...]:
            return tuple((1.0 if k == j else 0.0) + e[k] for k in range(N_RULES))

        for i in range(N_RULES):
            for j in range(i, N_RULES):
                terms = [(i, gain(i))] if i == j else [(i, gain(j)), (j, gain(i))]
                out.append((f"e{v + 1} i={i + 1} j={j + 1}", terms))
    return out


def weighted(gains: Sequence[Any], w: Sequence[float]) -> Any:
    """sum_k w_k gains[k] (numpy arrays or cvxpy expressions), skipping zero weights."""
    total = None
    for g, c in zip(gains, w, strict=True):
        if c != 0.0:
            total = c * g if total is None else total + c * g
    assert total is not None
    return total
