"""The vehicle law's certificate: stability and an L2 bound for every payload, corner fault and delay up to d-bar.

This is the paper's Theorem 1 taken to the full vehicle, with the delay handled as an
integral quadratic constraint rather than the Lyapunov-Krasovskii functional, because four
corners see four different, independently varying delays.

Closed loop (:mod:`synth.vehicle_model`). Corner ``i``'s command is
``u_i(t) = sum_j K_ij y_j(t - d_ij(t))``: the part from corner ``j``'s STATE frame is as old
as that frame is when the command takes effect (its sample's age, the one period by which a
cross-corner frame may trail the corner's own, the bus and the actuator's delay). Each of the
16 channels ``sigma_ij = K_ij y_j`` has its own ``d_ij(t)`` in ``[0, d-bar]``, measurable, of any
rate. Write ``sigma(t - d) = sigma(t) - q`` with ``q = int_{t-d}^t sigma'``. Then::

    x' = (A + Bu K Cy) x - Bu E q + (Bh + Bu K Dy) zr + Bv zr'       (E sums a row's channels)
    p  = sigma' = G (Cy A x + Cy Bh zr + (Cy Bv + Dy) zr')          (Cy Bu = 0: y holds no force)
    z  = Cz x                                                        (heave, pitch, roll accelerations)

and ``int_0^T q_k^2 <= d-bar^2 int_0^T p_k^2`` for every channel k and horizon T (Cauchy-Schwarz
twice, from rest; Kao and Lincoln 2004, Shustin and Fridman 2007). So if, at a vertex,

    [ He(P Acl)   -P Bu E   P Bd      d-bar Cp' L   Cz' ]
    [    *          -L        0            0          0  ]
    [    *           *     -g^2 I     d-bar Dp' L     0  ]   <  0,     P > 0,  L = diag(l) > 0,
    [    *           *        *           -L          0  ]
    [    *           *        *            *         -I  ]

then ``V = x'Px`` gives ``V' + d-bar^2 p'Lp - q'Lq + z'z - g^2 d'd < 0``; integrated, with the
constraint, ``||z||_2 <= g ||d||_2`` from rest, and the loop is stable (``d = 0``: x in L2 and V
non-increasing). ``d = [zr, zr']`` (m, m/s) are the road's heights and velocities under the four
wheels, counted as independent inputs (conservative: the bound holds for any pair), in cm and
dm/s (:data:`D_SCALE`): g is in m/s^2 and rad/s^2 per unit of those.

Vertices. The matrix is affine in each corner's effectiveness ``m_a,i`` and in the payload's
inverse factor ``r = 1 / payload`` (the body's mass and inertias scale together), each with
the others fixed (multi-affine). The largest eigenvalue of an affine matrix function is
convex along every coordinate line, so its maximum over the box is at a vertex: the 2 x 2^4 =
32 vertices (payload at both ends, each corner's m_a at the fault floor and at 1, independently)
cover every point of the box, and time-varying parameters too (the same P at every point).

Scaled units: states in cm, dm/s and kN, the channels in kN; ``d`` and ``z`` stay SI, so g is
physical. The design solves for P, l and g^2 with cvxpy (``qcar-synth design --method
vehicle``); :func:`check` re-checks the stored P, l and g in numpy at every vertex.

References
----------
C.-Y. Kao, B. Lincoln, "Simple stability criteria for systems with time-varying delays",
Automatica 40(8), 2004. E. Shustin, E. Fridman, "On delay-derivative-dependent stability of
systems with fast-varying delays", Automatica 43(9), 2007.
"""

from __future__ import annotations

import itertools
import os
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from qcar_model.fullcar import FullVehicle
from synth.vehicle_model import N_U, N_X, N_Y, vehicle_model

Array = NDArray[np.float64]
N_CH = N_U * 4  # one channel per (command row, source corner)
#: State scaling of the SDP: heights in cm, rates in dm/s, forces in kN.
X_SCALE = np.array([0.01] * 7 + [0.1] * 7 + [1000.0] * 4)
#: Channel scaling (kN).
Q_SCALE = 1000.0
#: Units of the road in the bound: heights in cm, velocities in dm/s (g is per unit of these).
D_SCALE = np.array([0.01] * 4 + [0.1] * 4)
#: Strictness of every inequality in the scaled SDP.
EPS = 1e-7


class VehicleCertificateError(ValueError):
    """A vehicle certificate is malformed or does not hold; the message says where."""


@dataclass(frozen=True)
class Box:
    """What the certificate covers: the delay bound, the fault floor, the payload spread and the lag."""

    dbar: float  # s
    fault_floor: float  # m_a,i in [fault_floor, 1] per corner, independently
    payload_spread: float  # body mass and inertias in [1 - spread, 1 + spread] x nominal
    lag_tau: float  # s, the actuator's first-order lag (a model fact, not a range)

    def vertices(self) -> list[tuple[float, Array]]:
        """The 32 ``(payload, m_a)`` vertices."""
        out = []
        for payload in (1.0 - self.payload_spread, 1.0 + self.payload_spread):
            for ma in itertools.product((self.fault_floor, 1.0), repeat=4):
                out.append((payload, np.array(ma)))
        return out


def channel_maps(K: Array) -> tuple[Array, Array]:
    """``G`` (16, 16): channel ``4 i + j`` is ``K[i, 4j:4j+4] y_j``; ``E`` (4, 16): a command's channels summed."""
    G = np.zeros((N_CH, N_Y))
    E = np.zeros((N_U, N_CH))
    for i in range(N_U):
        for j in range(4):
            G[4 * i + j, 4 * j:4 * j + 4] = K[i, 4 * j:4 * j + 4]
            E[i, 4 * i + j] = 1.0
    return G, E


@dataclass(frozen=True)
class ScaledLoop:
    """One vertex's closed loop in the SDP's scaled units (see the module docstring)."""

    Acl: Array
    Bq: Array
    Bd: Array
    Cp: Array
    Dp: Array
    Cz: Array


def scaled_loop(car: FullVehicle, box: Box, K: Array, payload: float, m_a: Array) -> ScaledLoop:
    m = vehicle_model(car, box.lag_tau, m_a, payload)
    G, E = channel_maps(K)
    Acl = m.A + m.Bu @ K @ m.Cy
    Bq = -m.Bu @ E
    Bd = np.hstack([m.Bh + m.Bu @ K @ m.Dy, m.Bv])
    Cp = G @ m.Cy @ m.A
    Dp = G @ np.hstack([m.Cy @ m.Bh, m.Cy @ m.Bv + m.Dy])
    T = X_SCALE
    D = D_SCALE
    return ScaledLoop(Acl * T[None, :] / T[:, None], Bq * Q_SCALE / T[:, None], Bd * D[None, :] / T[:, None],
                      Cp * T[None, :] / Q_SCALE, Dp * D[None, :] / Q_SCALE, m.Cz * T[None, :])


def lmi_blocks(L: ScaledLoop, P: Any, lam: Any, g2: Any, dbar: float, diag: Callable[[Any], Any]) -> list[list[Any]]:
    """The vertex's matrix (module docstring) as blocks, for numpy arrays or cvxpy expressions alike."""
    Lm = diag(lam)
    nd, nz = L.Bd.shape[1], L.Cz.shape[0]
    Z = np.zeros
    PA = P @ L.Acl
    return [
        [PA + PA.T, -(P @ L.Bq), P @ L.Bd, dbar * L.Cp.T @ Lm, L.Cz.T],
        [-(P @ L.Bq).T, -Lm, Z((N_CH, nd)), Z((N_CH, N_CH)), Z((N_CH, nz))],
        [(P @ L.Bd).T, Z((nd, N_CH)), -g2 * np.eye(nd), dbar * L.Dp.T @ Lm, Z((nd, nz))],
        [dbar * Lm @ L.Cp, Z((N_CH, N_CH)), dbar * Lm @ L.Dp, -Lm, Z((N_CH, nz))],
        [L.Cz, Z((nz, N_CH)), Z((nz, nd)), Z((nz, N_CH)), -np.eye(nz)],
    ]


def lmi_size(nd: int = 8, nz: int = 3) -> int:
    return N_X + N_CH + nd + N_CH + nz


@dataclass
class VehicleCertificate:
    """P (scaled, 18 x 18), the channel multipliers l (16) and the bound g, for a gain and a box."""

    P: Array
    lam: Array
    gamma: float
    seconds: float = 0.0
    solver: str = ""

    def as_table(self) -> dict[str, Any]:
        return {"P": [[float(v) for v in r] for r in self.P], "lambda": [float(v) for v in self.lam],
                "gamma": float(self.gamma), "scale_x": [float(v) for v in X_SCALE], "scale_q": Q_SCALE,
                "scale_d": [float(v) for v in D_SCALE]}


def certify(car: FullVehicle, box: Box, K: Array, solver: str = "CLARABEL") -> VehicleCertificate:
    """Find the smallest g (and its P, l) for which the 32 vertex LMIs hold; raise if none is feasible."""
    import time

    import cvxpy

    cp: Any = cvxpy  # untyped: its expressions are Any here
    t0 = time.perf_counter()
    P = cp.Variable((N_X, N_X), symmetric=True)
    lam = cp.Variable(N_CH)
    g2 = cp.Variable()
    n = lmi_size()
    cons = [P >> EPS * np.eye(N_X), lam >= EPS]
    for payload, ma in box.vertices():
        L = scaled_loop(car, box, K, payload, ma)
        M = cp.bmat(lmi_blocks(L, P, lam, g2, box.dbar, cp.diag))
        cons.append((M + M.T) / 2 << -EPS * np.eye(n))
    prob = cp.Problem(cp.Minimize(g2), cons)
    try:
        with warnings.catch_warnings():  # an inaccurate solution is judged below, by its status and the numpy check
            warnings.simplefilter("ignore", UserWarning)
            prob.solve(solver=solver, verbose=bool(os.environ.get("QCAR_SDP_VERBOSE")))
    except cp.error.SolverError as exc:
        raise VehicleCertificateError(f"the certificate's SDP failed in {solver}: {exc}") from None
    if prob.status not in ("optimal", "optimal_inaccurate") or P.value is None:
        raise VehicleCertificateError(f"no certificate: the SDP is {prob.status} for d-bar {box.dbar * 1e3:g} ms, "
                                      f"m_a >= {box.fault_floor:g} per corner, payload +-{box.payload_spread:.0%}")
    # State a bound a little above the optimum, so that the stored numbers pass their own check with room.
    gamma = 1.02 * float(np.sqrt(max(float(g2.value), 0.0)))
    cert = VehicleCertificate(np.asarray((P.value + P.value.T) / 2), np.asarray(lam.value), gamma,
                              time.perf_counter() - t0, solver)
    check(car, box, K, cert)
    return cert


@dataclass(frozen=True)
class CheckResult:
    """The certificate's worst margins: the largest eigenvalue of any vertex matrix (must be < 0), and P's and l's
    smallest (must be > 0), all in scaled units."""

    worst_lmi: float
    min_p: float
    min_lambda: float
    vertices: int


def check(car: FullVehicle, box: Box, K: Array, cert: VehicleCertificate) -> CheckResult:
    """Re-check ``cert`` for ``K`` on ``box`` in numpy; raise :class:`VehicleCertificateError` naming the first
    failure."""
    P = np.asarray(cert.P, dtype=float)
    lam = np.asarray(cert.lam, dtype=float)
    if P.shape != (N_X, N_X) or lam.shape != (N_CH,) or not (np.all(np.isfinite(P)) and np.all(np.isfinite(lam))):
        raise VehicleCertificateError(f"certificate: P must be {N_X} x {N_X} and lambda {N_CH} finite numbers")
    if not np.allclose(P, P.T, rtol=0, atol=1e-12 * max(1.0, float(np.max(np.abs(P))))):
        raise VehicleCertificateError("certificate.P: not symmetric")
    min_p = float(np.min(np.linalg.eigvalsh(P)))
    if min_p <= 0:
        raise VehicleCertificateError(f"certificate.P: not positive definite (smallest eigenvalue {min_p:.3g})")
    if float(np.min(lam)) <= 0:
        raise VehicleCertificateError(f"certificate.lambda: every multiplier must be > 0, smallest {np.min(lam):.3g}")
    worst = -np.inf
    g2 = cert.gamma**2
    for payload, ma in box.vertices():
        L = scaled_loop(car, box, K, payload, ma)
        M = np.block(lmi_blocks(L, P, lam, g2, box.dbar, np.diag))
        top = float(np.max(np.linalg.eigvalsh((M + M.T) / 2)))
        worst = max(worst, top)
        if top >= 0:
            raise VehicleCertificateError(
                f"certificate: the LMI fails at payload x{payload:g}, m_a = {', '.join(f'{v:g}' for v in ma)} "
                f"(largest eigenvalue {top:.3g} >= 0): the gain is not the one certified, or the bound is too low")
    return CheckResult(worst, min_p, float(np.min(lam)), len(box.vertices()))


def check_file(g: Any) -> dict[str, CheckResult]:
    """Re-check a vehicle gains file's certificates (:class:`qcar_model.vehiclegains.VehicleGains`): the law's and,
    if it has one, its fallback's; raise naming which fails."""
    box = Box(dbar=g.dbar_s, fault_floor=g.fault_min, payload_spread=g.payload_spread, lag_tau=g.lag_tau_s)
    out: dict[str, CheckResult] = {}
    parts = [("law", g.K, g.raw.get("certificate"), float(g.gamma or 0.0), box)]
    if g.fallback is not None:
        fb = g.fallback
        parts.append(("fallback", fb.K, fb.certificate, fb.gamma, Box(g.dbar_s, fb.fault_min, g.payload_spread,
                                                                      g.lag_tau_s)))
    for name, K, c, gamma, b in parts:
        if not isinstance(c, dict):
            raise VehicleCertificateError(f"{name}: no [certificate] table")
        try:
            cert = VehicleCertificate(np.array(c.get("P"), dtype=float), np.array(c.get("lambda"), dtype=float), gamma)
            out[name] = check(g.vehicle, b, K, cert)
        except VehicleCertificateError as exc:  # (a ValueError too: first)
            raise VehicleCertificateError(f"{name}: {exc}") from None
        except (ValueError, TypeError) as exc:
            raise VehicleCertificateError(f"{name}: certificate: {exc}") from None
    return out
