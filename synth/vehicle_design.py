"""The vehicle-level law: one 4 x 16 gain on the four STATE frames, chosen for ISO 2631-1 comfort.

Cost (H2, the road velocities white and independent per wheel)::

    J(K) = sum_v  [ (Wk heave)^2 / heave0^2 + wr ((We pitch)^2 / pitch0^2 + (We roll)^2 / roll0^2)
                    + ws sum_i s_i^2 / s0_i^2 + wt sum_i dF_i^2 / dF0_i^2 + wu sum_i (u_i / 1 kN)^2
                    + wd sum_i (d-bar u_i' / 1 kN)^2 ]

Each term is the H2 norm squared of that output of the closed loop at design vertex ``v``,
normalised by the passive car's (``heave0`` ...): the comfort terms are ratios to passive,
the quantity the targets state. ``s_i`` is the stroke, ``dF_i = kt_i t_i`` the dynamic tyre
load, ``u_i`` the command. The weightings are the ISO 2631-1 filters of
:mod:`qcar_model.comfort` (Wk on heave, We on pitch and roll), in state space. The actuator
delay enters as a first-order Pade per corner and the lag exactly.

The rate term buys the certificate's margin: it bounds each channel's change over the
delay by d-bar times its rate and holds only if the loop through those changes has gain
below one. ``wd`` prices the commands' rate ``u' = K C A x`` (C B = 0: the STATE signals
hold no force, so the rate is linear in K like the command itself).

The gain is static output feedback on ``y`` (the STATE signals), so J is minimised over K
directly (Levine and Athans' gradient): with the closed loop ``Acl = A + B K C``, the
Gramians ``Lc`` and ``Lo`` from two Lyapunov equations give ``dJ/dK = 2 (B' Lo + R K C) Lc C'``.
The start is the passive car (K = 0, stable), and every step stays inside the stable set
(a non-Hurwitz ``Acl`` is rejected by the line search).

The design vertices ``v`` are the healthy car and each corner failed to the fault floor, so
the other corners learn to carry a weak one.

``decentralised=True`` restricts K to its diagonal blocks (each corner's command on its own
STATE only; the gradient is masked): the vehicle law's fallback, which needs no other
corner's frame and, designed and certified with the fault floor at 0, covers a corner whose
controller stopped.

The result is certified afterwards, for every vertex of the payload and fault box and every
delay up to d-bar, by :mod:`synth.vehicle_certificate`; this module only chooses K.

References
----------
W. S. Levine, M. Athans, "On the determination of the optimal constant output feedback gains
for linear multivariable systems", IEEE TAC 15(1), 1970.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from qcar_model.comfort import weighting_tf
from qcar_model.fullcar import CORNER_BLOCKS, FullVehicle
from synth.vehicle_model import N_U, N_Y, vehicle_model

Array = NDArray[np.float64]
#: The design's road: white velocity high-passed at this spatial frequency (1/m), the ISO roads' own low cut-off
#: (plant_emulator.roads.LOW_CUT_N; a test keeps the two equal).
ROAD_CUT_N = 0.011


class VehicleDesignError(ValueError):
    """The vehicle-level design cannot be made as asked; the message names the cause."""


@dataclass(frozen=True)
class CostWeights:
    """Relative weights of :data:`J`'s terms (comfort ratios count 1 for heave)."""

    rotation: float = 1.5  # wr: pitch and roll against heave
    stroke: float = 0.05  # ws
    tyre: float = 0.4  # wt
    force: float = 2e-4  # wu, per (kN)^2 of command per unit road-velocity intensity
    rate: float = 0.0  # wr: on (d-bar u')^2 per (kN)^2, the command's rate over the delay bound
    fault_vertices: float = 0.25  # each corner failed to the floor, against 1 for the healthy car


@dataclass
class VehicleDesign:
    """The chosen gain and how it was found."""

    K: Array  # (4, 16) on the four STATE frames
    cost: float
    passive_cost: float
    ratios: dict[str, float]  # H2 ratios to passive at the healthy vertex: heave, pitch, roll, stroke, tyre
    iterations: int
    seconds: float
    weights: CostWeights = field(default_factory=CostWeights)


def _ss(name: str) -> tuple[Array, Array, Array, Array]:
    from scipy.linalg import matrix_balance
    from scipy.signal import tf2ss

    num, den = weighting_tf(name)
    num = num / den[0]
    den = den / den[0]
    a, b, c, d = (np.asarray(m, dtype=float) for m in tf2ss(num, den))
    # The companion form's coefficients span ten decades (omega^8 at 100 Hz): balance it, or the Lyapunov
    # solves lose every digit the gradient needs.
    _, (scale, _) = matrix_balance(a, permute=False, separate=True)
    a = a * scale[None, :] / scale[:, None]
    return a, b / scale[:, None], c * scale[None, :], d


@dataclass(frozen=True)
class _Augmented:
    """One vertex's design model: plant, Pade delays and weighting filters; outputs already normalised."""

    A: Array
    B: Array
    C: Array
    Bw: Array
    Cz: Array  # (n_z, n): comfort, stroke and tyre outputs (unweighted by the cost yet)


def _augmented(car: FullVehicle, lag_tau: float, delay: float, m_a: Array, road_cut: float) -> _Augmented:
    """State ``[x (18), zr (4), Pade (4), Wk (8), We (6), We (6)]``; input: white road velocity per wheel,
    high-passed at ``road_cut`` rad/s into the road heights ``zr`` (so that the road, and the car on it, stay
    bounded: the ISO roads' own low cut-off)."""
    m = vehicle_model(car, lag_tau, m_a)
    n0 = m.A.shape[0]
    filters = [_ss("Wk"), _ss("We"), _ss("We")]
    n = n0 + 8 + sum(f[0].shape[0] for f in filters)
    A = np.zeros((n, n))
    B = np.zeros((n, N_U))
    Bw = np.zeros((n, 4))
    A[:n0, :n0] = m.A
    zr, pd = slice(n0, n0 + 4), slice(n0 + 4, n0 + 8)
    # the road: zr' = -cut zr + e, and the car sees zr and zr'
    A[zr, zr] = -road_cut * np.eye(4)
    Bw[zr] = np.eye(4)
    A[:n0, zr] = m.Bh - road_cut * m.Bv
    Bw[:n0] = m.Bv
    # Pade(1) delay per corner: xi' = (2/d)(u - xi), applied = 2 xi - u (into the lag's input)
    a_d = 2.0 / delay
    A[pd, pd] = -a_d * np.eye(4)
    B[pd] = a_d * np.eye(4)
    A[:n0, pd] = 2.0 * m.Bu
    B[:n0] = -m.Bu
    rows = []
    o = n0 + 8
    for axis, (fa, fb, fc, fd) in enumerate(filters):
        k = fa.shape[0]
        A[o:o + k, o:o + k] = fa  # the filter's input: the body acceleration Cz[axis] x
        A[o:o + k, :n0] += fb @ m.Cz[axis:axis + 1]
        row = np.zeros(n)
        row[o:o + k] = fc[0]
        row[:n0] += fd[0, 0] * m.Cz[axis]
        rows.append(row)
        o += k
    C = np.zeros((N_Y, n))
    C[:, :n0] = m.Cy
    C[:, zr] = m.Dy
    stroke = C[0::4]
    tyre = np.diag(car.per_corner("kt")) @ C[1::4]
    return _Augmented(A, B, C, Bw, np.vstack([np.array(rows), stroke, tyre]))


def _h2_parts(a: _Augmented, K: Array) -> tuple[Array, Array] | None:
    """Closed loop ``Acl`` and its controllability Gramian, or None if ``Acl`` is not Hurwitz."""
    from scipy.linalg import solve_continuous_lyapunov

    Acl = a.A + a.B @ K @ a.C
    if np.max(np.linalg.eigvals(Acl).real) >= -1e-3:
        return None
    Lc = solve_continuous_lyapunov(Acl, -a.Bw @ a.Bw.T)
    return Acl, Lc


def _output_norms(a: _Augmented, K: Array) -> Array | None:
    """H2 norm squared of each row of ``Cz`` (and of each command) in closed loop."""
    parts = _h2_parts(a, K)
    if parts is None:
        return None
    _, Lc = parts
    z = np.einsum("ij,jk,ik->i", a.Cz, Lc, a.Cz)
    uc = K @ a.C
    u = np.einsum("ij,jk,ik->i", uc, Lc, uc)
    return np.concatenate([z, u])


def _problem(car: FullVehicle, lag_tau: float, delay: float, fault_floor: float, speed: float, dbar: float,
             road_cut_n: float, w: CostWeights, decentralised: bool
             ) -> tuple[Callable[[Array], tuple[float, Array]], _Augmented, Array, Array]:
    """The cost :data:`J` and its gradient in the scaled gain variables (``K = v * col_scale``), the road-only model
    and the passive car's output norms the ratios are of."""
    from scipy.linalg import solve_continuous_lyapunov

    if not (0.0 < delay <= 0.1 and 0.0 < lag_tau <= 0.1 and 0.0 <= fault_floor <= 1.0):
        raise VehicleDesignError(f"delay {delay!r} s and lag {lag_tau!r} s must be in (0, 0.1], "
                                 f"the fault floor {fault_floor!r} in [0, 1]")
    cut = 2 * np.pi * road_cut_n * speed
    verts = [(1.0, _augmented(car, lag_tau, delay, np.ones(4), cut))]
    for c in range(4):
        ma = np.ones(4)
        ma[c] = fault_floor
        verts.append((w.fault_vertices, _augmented(car, lag_tau, delay, ma, cut)))
    zero = np.zeros((N_U, N_Y))
    ref = _augmented(car, lag_tau, delay, np.ones(4), cut)  # the road alone: what the ratios are of
    passive = _output_norms(ref, zero)
    if passive is None:
        raise VehicleDesignError("the passive car is not stable in the design model")
    # normalise each output by the passive car's norm; the command by 1 kN
    out_w = np.concatenate([[1.0, w.rotation, w.rotation], np.full(4, w.stroke), np.full(4, w.tyre)])
    out_scale = out_w / passive[:11]
    r_u = w.force / 1e6
    r_d = w.rate * dbar**2 / 1e6
    # gain variables in scaled units: K = Kv * col_scale (N/m on displacements, N s/m on velocities)
    col_scale = np.tile([2e4, 2e4, 2e3, 2e3], 4)
    # a decentralised law: each corner's command on its own STATE only (the gradient masked to the diagonal blocks)
    mask = CORNER_BLOCKS if decentralised else np.ones((N_U, N_Y))

    def cost(v: Array) -> tuple[float, Array]:
        K = v.reshape(N_U, N_Y) * col_scale
        total, grad = 0.0, np.zeros((N_U, N_Y))
        for alpha, a in verts:
            parts = _h2_parts(a, K)
            if parts is None:
                return 1e12, np.zeros_like(v)
            Acl, Lc = parts
            CA = a.C @ a.A
            Q = a.Cz.T @ np.diag(out_scale) @ a.Cz + a.C.T @ K.T @ K @ a.C * r_u + CA.T @ K.T @ K @ CA * r_d
            Lo = solve_continuous_lyapunov(Acl.T, -Q)
            total += alpha * float(np.trace(a.Bw.T @ Lo @ a.Bw))
            grad += alpha * 2.0 * ((a.B.T @ Lo + r_u * K @ a.C) @ Lc @ a.C.T + r_d * K @ CA @ Lc @ CA.T)
        return total, (grad * col_scale * mask).ravel()

    return cost, ref, passive, col_scale


def cost_and_gradient(car: FullVehicle, K: Array, *, lag_tau: float = 0.002, delay: float = 0.006,
                      fault_floor: float = 0.1, speed: float = 35 / 3.6, dbar: float = 0.007,
                      weights: CostWeights | None = None, decentralised: bool = False) -> tuple[float, Array]:
    """:data:`J` at the gain ``K`` (4 x 16) and its gradient dJ/dK, as the design's search sees them (for tests)."""
    cost, _, _, col_scale = _problem(car, lag_tau, delay, fault_floor, speed, dbar, ROAD_CUT_N,
                                     weights or CostWeights(), decentralised)
    j, g = cost((np.asarray(K, dtype=float) / col_scale).ravel())
    return j, g.reshape(N_U, N_Y) / col_scale


def design_vehicle_law(car: FullVehicle, *, lag_tau: float = 0.002, delay: float = 0.006, fault_floor: float = 0.1,
                       speed: float = 35 / 3.6, dbar: float = 0.007, road_cut_n: float = ROAD_CUT_N,
                       weights: CostWeights | None = None, max_iter: int = 400, decentralised: bool = False,
                       progress: Callable[[str], None] | None = None) -> VehicleDesign:
    """Minimise :data:`J` over the 4 x 16 gain. ``delay`` is the design's actuator delay (Pade), ``lag_tau`` the
    actuator lag, ``fault_floor`` the effectiveness of a failed corner at the fault vertices."""
    from scipy.optimize import minimize

    w = weights or CostWeights()
    t0 = time.perf_counter()
    cost, ref, passive, col_scale = _problem(car, lag_tau, delay, fault_floor, speed, dbar, road_cut_n, w,
                                             decentralised)
    j0, _ = cost(np.zeros(N_U * N_Y))
    state = {"it": 0}

    def step(_: Array) -> None:
        state["it"] += 1
        if progress is not None and state["it"] % 25 == 0:
            progress(f"  iteration {state['it']}: cost {cost(_)[0] / j0:.4f} of passive")

    res = minimize(cost, np.zeros(N_U * N_Y), jac=True, method="L-BFGS-B", callback=step,
                   options={"maxiter": max_iter, "gtol": 1e-9, "ftol": 1e-12})
    if progress is not None:
        progress(f"  {res.nit} iterations, {res.nfev} evaluations: {res.message}")
    K = res.x.reshape(N_U, N_Y) * col_scale
    norms = _output_norms(ref, K)
    if norms is None or not np.isfinite(res.fun):
        raise VehicleDesignError(f"the gradient search ended outside the stable set ({res.message})")
    ratio = np.sqrt(norms[:11] / passive[:11])
    ratios = {"heave": float(ratio[0]), "pitch": float(ratio[1]), "roll": float(ratio[2]),
              "stroke": float(np.max(ratio[3:7])), "tyre": float(np.max(ratio[7:11]))}
    return VehicleDesign(K, float(res.fun), float(j0), ratios, int(res.nit), time.perf_counter() - t0, w)
