"""The PDC control law u = sum_j h_j(xi) K_j x (eq. 11), shared by the controller and the emulator.

Pure functions, no I/O. :func:`pdc_force` is the scalar form the real-time loop
calls (plain floats: cheaper than numpy for a 4x4 problem); :func:`pdc_forces` is
the batched numpy form used offline for many lanes at once.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]
Gains = Sequence[Sequence[float]]


def pdc_force(h: Sequence[float], gains: Gains, x: Sequence[float]) -> float:
    """u = sum_j h_j K_j x for one state ``x`` (4), weights ``h`` (4) and gain rows ``gains`` (4 x 4)."""
    u = 0.0
    for hj, k in zip(h, gains, strict=True):
        if hj:
            u += hj * (k[0] * x[0] + k[1] * x[1] + k[2] * x[2] + k[3] * x[3])
    return u


def pdc_forces(h: Array, gains: Array, x: Array) -> Array:
    """Batched law: weights ``h`` (4,), gains (L, 4, 4) per lane, states ``x`` (4, L) -> forces (L,)."""
    k_eff = np.einsum("j,ljk->lk", np.asarray(h, dtype=float), gains)
    out: Array = np.einsum("lk,kl->l", k_eff, x)
    return out
