"""ISO 2631-1 frequency weightings as transfer functions: the comfort measure of the full vehicle.

Used to score runs (:func:`plant_emulator.fullcar.iso2631_weight`) and, as state-space filters,
in the vehicle-level design's cost (:mod:`synth.vehicle_design`).

References
----------
ISO 2631-1:1997, *Mechanical vibration and shock -- Evaluation of human exposure to whole-body
vibration*, Annex A (the weightings' transfer functions), Tables 3 and 4 (their factors).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

#: ISO 2631-1:1997, Table A.2: band limits f1, f2 and the a-v transition (f3, f4, Q4) and upward step
#: (f5, Q5, f6, Q6) of each weighting used here, Hz (None: no upward step). Every weighting but Wf has
#: its high pass at f1 = 0.4 Hz (as BS 6841); ``tests/test_fullcar.py`` checks both against the
#: standard's tabulated factors (Tables 3 and 4).
WEIGHTINGS: dict[str, tuple[float, float, float, float, float, tuple[float, float, float, float] | None]] = {
    "Wk": (0.4, 100.0, 12.5, 12.5, 0.63, (2.37, 0.91, 3.35, 0.91)),  # vertical, seated/standing
    "We": (0.4, 100.0, 1.0, 1.0, 0.63, None),  # rotational (pitch, roll)
}


def weighting_tf(name: str) -> tuple[Array, Array]:
    """Numerator and denominator (descending powers of s) of the ISO 2631-1 weighting ``name``."""
    f1, f2, f3, f4, q4, step = WEIGHTINGS[name]
    w1, w2, w3, w4 = (2 * math.pi * f for f in (f1, f2, f3, f4))
    q1 = 1 / math.sqrt(2)
    num = np.polymul([1.0, 0.0, 0.0], [w2**2])  # high pass at f1 (s^2) times low pass at f2
    den = np.polymul([1.0, w1 / q1, w1**2], [1.0, w2 / q1, w2**2])
    num = np.polymul(num, [w4**2 / w3, w4**2])  # a-v transition: (1 + s/w3) / (1 + s/(Q4 w4) + s^2/w4^2)
    den = np.polymul(den, [1.0, w4 / q4, w4**2])
    if step is not None:  # upward step (1 + s/(Q5 w5) + s^2/w5^2) / (1 + s/(Q6 w6) + s^2/w6^2) (f5/f6)^2
        f5, q5, f6, q6 = step
        w5, w6 = 2 * math.pi * f5, 2 * math.pi * f6
        num = np.polymul(num, [1.0, w5 / q5, w5**2])  # the (f5/f6)^2 cancels the polynomials' own scale
        den = np.polymul(den, [1.0, w6 / q6, w6**2])
    return np.asarray(num, dtype=float), np.asarray(den, dtype=float)
