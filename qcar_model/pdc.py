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
    """u = sum_j h_j K_j x for one state ``x`` (4), weights ``h`` (4) and gain rows ``gains`` (4 x 4).

    A rule with h_j = 0 adds nothing, not 0 * K_j x: with huge gains K_j x may be inf,
    and 0 * inf would turn the whole force into NaN.
    """
    x1, x2, x3, x4 = x
    u = 0.0
    for hj, (k1, k2, k3, k4) in zip(h, gains, strict=True):
        if hj:
            u += hj * (k1 * x1 + k2 * x2 + k3 * x3 + k4 * x4)
    return u


def pdc_forces(h: Array, gains: Array, x: Array) -> Array:
    """Batched law: weights ``h`` (4,), gains (L, 4, 4) per lane, states ``x`` (4, L) -> forces (L,)."""
    k_eff = np.einsum("j,ljk->lk", np.asarray(h, dtype=float), gains)
    out: Array = np.einsum("lk,kl->l", k_eff, x)
    return out
