"""Ride and handling metrics of a run, accumulated sample by sample for many lanes.

Body acceleration z1 (eq. 5, ride comfort), suspension stroke x1 and its ratio
x1/zmax (constraint 3), relative dynamic tyre load kt x2 / ((ms + mu) g)
(constraint 4, Table IV's quantity), and the applied actuator force.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

#: Metric names, in report order.
NAMES = ("rms_accel", "peak_accel", "rms_stroke", "peak_stroke_ratio", "rms_tire", "peak_tire_ratio",
         "rms_force", "peak_force")


class Metrics:
    """Running sums and peaks per lane; :meth:`summary` gives the figures."""

    def __init__(self, lanes: int = 1) -> None:
        self.n = 0
        self._sq = {k: np.zeros(lanes) for k in ("accel", "stroke", "tire", "force")}
        self._pk = {k: np.zeros(lanes) for k in ("accel", "stroke_ratio", "tire_ratio", "force")}

    def add(self, accel: Array, stroke: Array, stroke_ratio: Array, tire_ratio: Array, force: Array) -> None:
        """One sample per lane (arrays of shape (L,))."""
        self.n += 1
        for k, v in (("accel", accel), ("stroke", stroke), ("tire", tire_ratio), ("force", force)):
            self._sq[k] += v * v
        for k, v in (("accel", accel), ("stroke_ratio", stroke_ratio), ("tire_ratio", tire_ratio),
                     ("force", force)):
            np.maximum(self._pk[k], np.abs(v), out=self._pk[k])

    def add_many(self, accel: Array, stroke: Array, stroke_ratio: Array, tire_ratio: Array, force: Array) -> None:
        """Many samples per lane at once (arrays of shape (N, L)); equal to N calls of :meth:`add` up to rounding."""
        self.n += accel.shape[0]
        for k, v in (("accel", accel), ("stroke", stroke), ("tire", tire_ratio), ("force", force)):
            self._sq[k] += np.einsum("nl,nl->l", v, v)
        for k, v in (("accel", accel), ("stroke_ratio", stroke_ratio), ("tire_ratio", tire_ratio),
                     ("force", force)):
            np.maximum(self._pk[k], np.abs(v).max(axis=0), out=self._pk[k])

    def add_totals(self, n: int, sq: Array, pk: Array) -> None:
        """``n`` samples per lane summarised elsewhere (the compiled loop): sums of squares ``sq`` (4, L) of
        accel, stroke, tyre ratio, force and peaks ``pk`` (4, L) of accel, stroke ratio, tyre ratio, force."""
        self.n += n
        for i, k in enumerate(("accel", "stroke", "tire", "force")):
            self._sq[k] += sq[i]
        for i, k in enumerate(("accel", "stroke_ratio", "tire_ratio", "force")):
            np.maximum(self._pk[k], pk[i], out=self._pk[k])

    def lane(self, i: int) -> dict[str, Any]:
        """Figures of lane ``i``: RMS and peaks, and whether constraints (3), (4) held (< 1)."""
        n = max(self.n, 1)

        def rms(k: str) -> float:
            return math.sqrt(float(self._sq[k][i]) / n)

        out: dict[str, Any] = {
            "rms_accel": rms("accel"),
            "peak_accel": float(self._pk["accel"][i]),
            "rms_stroke": rms("stroke"),
            "peak_stroke_ratio": float(self._pk["stroke_ratio"][i]),
            "rms_tire": rms("tire"),
            "peak_tire_ratio": float(self._pk["tire_ratio"][i]),
            "rms_force": rms("force"),
            "peak_force": float(self._pk["force"][i]),
            "samples": self.n,
        }
        out["stroke_ok"] = out["peak_stroke_ratio"] < 1.0
        out["tire_ok"] = out["peak_tire_ratio"] < 1.0
        return out
