"""Baseline controllers a user would pick instead of the LMI design: skyhook damping and a nominal LQR.

Both are state feedback u = K x on the state of eq. (2), x = [zs - zu, zu - zr, zs', zu'],
so they are written as ordinary gains files (the same gain in all four rule rows) and
run in qcar-ctrl, the emulator and the bench unchanged. They are marked
``method = "skyhook"`` / ``"lqr"`` and ``certified = false``: no LMI designed them.
``qcar-synth analyse`` then asks for a certificate of the file's design data (d-bar,
delay rate, fault range) with the gains fixed (Theorem 1 form, eqs. (14)-(16), or
the design LMIs), and says "no certificate" where none exists.

* **Skyhook** (Karnopp): a damper to an inertial "sky", u = -c zs', i.e.
  K = [0, 0, -c, 0].
* **LQR** at one mass vertex (nominal: the middle of the premise ranges): minimise
  the integral of w_a (z1 / a_ref)^2 + w_s (x1 / zmax)^2 + w_t (kt x2 / F_static)^2
  + w_u (u / u_ref)^2 with z1 the body acceleration of eq. (5) (it has a direct
  feed-through 1/ms of u, hence the cross term N of the Riccati equation). Each
  output is scaled by its limit or reference so that the weights are comparable:
  zmax for the stroke, the static tyre load (ms + mu) g for the tyre deflection,
  ``A_REF`` for the acceleration and ``U_REF`` for the force. The gain is
  K = -R^-1 (B' P + N') from the continuous-time algebraic Riccati equation
  (scipy, imported only here; the ``synth`` extra brings it with cvxpy).

References: D. Karnopp, M. J. Crosby, R. A. Harwood, "Vibration control using semi-active
force generators", J. Eng. Ind. 96 (1974); B. D. O. Anderson, J. B. Moore, *Optimal
Control: Linear Quadratic Methods* (1990), Sec. 3.4 (cross-weighted cost).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from qcar_model.vehicle import Vehicle
from qcar_model.vertices import plant_matrices
from synth.lmis import Array, Spec

BASELINES = ("skyhook", "lqr")
#: Reference body acceleration of the LQR cost (m/s^2): ISO 2631's "a little uncomfortable" level.
A_REF = 1.0
#: Reference force of the LQR cost (N): a tenth of the DBC's force range.
U_REF = 800.0


class BaselineError(ValueError):
    """Bad baseline parameters (one line naming the parameter)."""


@dataclass(frozen=True)
class LqrWeights:
    """Weights of the LQR cost on (acceleration, stroke, tyre deflection, force), each output scaled."""

    accel: float = 1.0
    stroke: float = 1.0
    tire: float = 1.0
    force: float = 0.1

    def check(self) -> None:
        for name in ("accel", "stroke", "tire", "force"):
            w = getattr(self, name)
            if not (math.isfinite(w) and w >= 0):
                raise BaselineError(f"lqr weight {name}: must be a finite number >= 0, got {w!r}")
        if not self.force > 0:
            raise BaselineError(f"lqr weight force: must be > 0 (else the force is free), got {self.force!r}")


def skyhook_gains(c: float) -> Array:
    """K = [0, 0, -c, 0] in every rule row: u = -c zs' (``c`` in Ns/m, > 0)."""
    if not (math.isfinite(c) and c > 0):
        raise BaselineError(f"skyhook c: must be a finite number > 0 (Ns/m), got {c!r}")
    return np.tile(np.array([0.0, 0.0, -float(c), 0.0]), (4, 1))


def lqr_gain(v: Vehicle, w: LqrWeights, ms: float, mu: float) -> Array:
    """The LQR state-feedback row (1, 4) at masses ``ms``, ``mu`` (see the module docstring)."""
    from scipy.linalg import solve_continuous_are

    w.check()
    p = plant_matrices(v, ms, mu)
    f_static = (ms + mu) * v.g
    # outputs y = Cy x + Dy u, each divided by its reference
    Cy = np.vstack([p.C1 / A_REF, [[1.0 / v.zmax, 0.0, 0.0, 0.0]], [[0.0, v.kt / f_static, 0.0, 0.0]],
                    np.zeros((1, 4))])
    Dy = np.vstack([p.D1 / A_REF, [[0.0]], [[0.0]], [[1.0 / U_REF]]])
    W = np.diag([w.accel, w.stroke, w.tire, w.force])
    Q, R, N = Cy.T @ W @ Cy, Dy.T @ W @ Dy, Cy.T @ W @ Dy
    P = solve_continuous_are(p.A, p.B, Q, R, s=N)
    K = -np.linalg.solve(R, p.B.T @ P + N.T)
    cl = np.linalg.eigvals(p.A + p.B @ K)
    if not np.all(cl.real < 0):  # the Riccati solution guarantees it; check it anyway
        raise BaselineError(f"lqr: closed loop not stable at ms = {ms:g}, mu = {mu:g} (eigenvalues {cl})")
    return np.asarray(K, dtype=float)


def nominal_masses(v: Vehicle) -> tuple[float, float]:
    """The middle of the premise ranges."""
    return (v.ms_min + v.ms_max) / 2.0, (v.mu_min + v.mu_max) / 2.0


def baseline_document(method: str, K: Array, v: Vehicle, spec: Spec, params: dict[str, Any]) -> dict[str, Any]:
    """An uncertified gains file of a baseline; ``spec`` is the design data ``analyse`` certifies against."""
    from synth.document import _design_table, _vehicle_tables, gains_rows

    if method not in BASELINES:
        raise BaselineError(f"method must be one of {', '.join(BASELINES)}, got {method!r}")
    note = (f"{method} baseline, not LMI-designed: no certificate "
            "(qcar-synth analyse looks for one with these gains fixed)")
    doc: dict[str, Any] = {"gains": gains_rows(K), "design": _design_table(spec, None, False, note)}
    doc["design"]["method"] = method
    doc["design"]["source"] = "qcar-synth design --method " + method
    doc["baseline"] = dict(params)
    doc.update(_vehicle_tables(v))
    return doc


def analysis_method(method: str, fault_min: float, fault_max: float) -> str:
    """The LMI family that certifies a file's gains: a baseline's is the reliable one over a fault range."""
    if method in BASELINES:
        return "reliable" if fault_min < fault_max else "standard"
    return method
