"""Matrices of the quarter car, eqs. (2), (5), (6), and the four T-S vertices (eq. 10)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from qcar_model.vehicle import Vehicle

Array = NDArray[np.float64]


class Plant(NamedTuple):
    """x' = A x + B1 w + B u,  z1 = C1 x + D1 u,  z2 = C2 x  (eqs. 2, 5, 6)."""

    A: Array
    B: Array
    B1: Array
    C1: Array
    D1: Array
    C2: Array


def plant_matrices(v: Vehicle, ms: float, mu: float) -> Plant:
    """Eq. (2)/(6) at sprung mass ``ms`` and unsprung mass ``mu`` (kg).

    State x = [zs - zu, zu - zr, zs', zu'], disturbance w = zr', input u (N).
    """
    ks, kt, cs, ct = v.ks, v.kt, v.cs, v.ct
    A = np.array(
        [
            [0.0, 0.0, 1.0, -1.0],
            [0.0, 0.0, 0.0, 1.0],
            [-ks / ms, 0.0, -cs / ms, cs / ms],
            [ks / mu, -kt / mu, cs / mu, -(cs + ct) / mu],
        ]
    )
    B = np.array([[0.0], [0.0], [1.0 / ms], [-1.0 / mu]])
    B1 = np.array([[0.0], [-1.0], [0.0], [ct / mu]])
    C1 = A[2:3, :].copy()
    D1 = np.array([[1.0 / ms]])
    C2 = np.array([[1.0 / v.zmax, 0.0, 0.0, 0.0], [0.0, kt / ((ms + mu) * v.g), 0.0, 0.0]])
    return Plant(A, B, B1, C1, D1, C2)


def vertex_masses(v: Vehicle) -> list[tuple[float, float]]:
    """(ms, mu) of rules 1..4: rule 1 = (lightest ms, lightest mu), see membership.py."""
    return [(v.ms_min, v.mu_min), (v.ms_min, v.mu_max), (v.ms_max, v.mu_min), (v.ms_max, v.mu_max)]


def vertices(v: Vehicle) -> list[Plant]:
    """The four T-S rule models in rule order h1 = M1N1, h2 = M1N2, h3 = M2N1, h4 = M2N2."""
    return [plant_matrices(v, ms, mu) for ms, mu in vertex_masses(v)]
