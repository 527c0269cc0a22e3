"""Road profiles: ISO 8608 random roads as white road velocity (eqs. 41-43).

With the displacement PSD Gq(n) = Gq(n0) (n/n0)^-2 and f = n V, the road velocity
w = zr' is white with one-sided PSD Gw = 4 pi^2 Gq(n0) n0^2 V (eq. 43; the paper
prints 4 pi). A sampled white noise at step dt with one-sided PSD Gw has variance
Gw / (2 dt): that is the ``physical`` convention.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

N0 = 0.1  # reference spatial frequency, 1/m
#: ISO 8608 class roughness Gq(n0) in m^3 (geometric mean of each class). The paper
#: labels 16e-6, 64e-6, 256e-6, 1024e-6 as grades B-E; by ISO 8608 they are A-D.
ISO_GRADES = {g: 16e-6 * 4.0**i for i, g in enumerate("ABCDEFGH")}


def road_velocity_psd(gq_n0: float, speed: float) -> float:
    """One-sided PSD of the road velocity, (m/s)^2/Hz, for roughness ``gq_n0`` (m^3) at ``speed`` (m/s)."""
    return 4.0 * math.pi**2 * gq_n0 * N0**2 * speed


def iso_road_velocity(gq_n0: float, speed: float, dt: float, n: int, seed: int) -> NDArray[np.float64]:
    """``n`` samples of white road velocity (m/s) at step ``dt``, physical scaling."""
    sigma = math.sqrt(road_velocity_psd(gq_n0, speed) / (2.0 * dt))
    return np.random.default_rng(seed).normal(0.0, sigma, n)
