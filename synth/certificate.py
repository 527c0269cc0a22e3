"""The certificate stored in a gains file: the LMI variables at the solution.

``kind = "synthesis"``: the Theorem 2 / Corollary 2 variables (Pbar, Qbar, Sbar, Rbar,
Mbar, Nbar, epsbar), which with the gains re-assemble LMIs (22)-(24)/(32)-(34).
``kind = "analysis"``: the Theorem 1 / Corollary 1 variables (P, Q, S, R, M, N, eps) for
gains that were given, re-assembling (14)-(16)/(29)-(31). Matrices are in the SDP's
scaled coordinates (``scaling``); Q, S, R, M, N are lists with one entry (common) or
four (rule-dependent, Remark 2); S is absent for Remark 3 (S = 0).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from qcar_rt.fields import Fields, Range
from synth.lmis import Array, Scaling


class CertificateError(ValueError):
    """A certificate table is malformed (names the field)."""


#: The documented range of the [certificate]'s scalar fields (its matrices and eps: any finite number; whether they
#: certify anything is what the numpy re-check decides).
CERTIFICATE_RANGES: dict[str, Range] = {
    "scaling_state": Range(0.0, None, lo_open=True, doc="state scaling of the solved problem (4 numbers)"),
    "scaling_force": Range(0.0, None, lo_open=True, unit="N", doc="force scaling of the solved problem"),
    "gamma": Range(0.0, None, lo_open=True, doc="the gamma the certificate proves"),
}


@dataclass
class Certificate:
    kind: str
    scaling: Scaling
    Pbar: Array
    Qbar: list[Array]
    Sbar: list[Array] | None
    Rbar: list[Array]
    Mbar: list[list[Array]]
    Nbar: list[list[Array]]
    epsbar: dict[tuple[str, int, int], float]
    gamma: float

    def to_dict(self) -> dict[str, Any]:
        def mat(a: Array) -> list[list[float]]:
            return [[float(x) for x in row] for row in np.atleast_2d(a)]

        out: dict[str, Any] = {
            "kind": self.kind,
            "gamma": float(self.gamma),
            "scaling_state": [float(x) for x in self.scaling.state],
            "scaling_force": float(self.scaling.force),
            "P": mat(self.Pbar),
            "Q": [mat(q) for q in self.Qbar],
            "R": [mat(r) for r in self.Rbar],
            "M": [[mat(b) for b in mk] for mk in self.Mbar],
            "N": [[mat(b) for b in nk] for nk in self.Nbar],
        }
        if self.Sbar is not None:
            out["S"] = [mat(s) for s in self.Sbar]
        if self.epsbar:
            keys = sorted(self.epsbar)
            out["eps_keys"] = [f"{w}{i + 1}{j + 1}" for w, i, j in keys]
            out["eps"] = [float(self.epsbar[k]) for k in keys]
        return out

    @classmethod
    def from_dict(cls, d: dict[str, Any], where: str = "certificate") -> Certificate:
        f = Fields(d, where, "", CertificateError, {f"{where}.{k}": r for k, r in CERTIFICATE_RANGES.items()})
        need = f.need

        def arr(key: str, value: Any, shape: tuple[int, int]) -> Array:
            try:
                a = np.array(value, dtype=float)
            except (TypeError, ValueError):
                raise f.err(key, "not a numeric matrix") from None
            if a.shape != shape:
                raise f.err(key, f"shape {a.shape}, expected {shape}")
            if not np.all(np.isfinite(a)):
                raise f.err(key, "contains NaN or inf")
            return a

        def stack(key: str, value: Any) -> list[list[Array]]:
            if not isinstance(value, list) or len(value) not in (1, 4):
                raise f.err(key, "expected 1 or 4 free-weighting stacks")
            out = []
            for k, blocks in enumerate(value):
                if not isinstance(blocks, list) or len(blocks) != 4:
                    raise f.err(f"{key}[{k}]", "expected 4 blocks")
                rows = zip(blocks, (4, 4, 4, 1), strict=True)
                out.append([arr(f"{key}[{k}][{r}]", b, (s, 4)) for r, (b, s) in enumerate(rows)])
            return out

        def mats(key: str, value: Any) -> list[Array]:
            if not isinstance(value, list) or len(value) not in (1, 4):
                raise f.err(key, "expected 1 or 4 matrices")
            return [arr(f"{key}[{k}]", m, (4, 4)) for k, m in enumerate(value)]

        kind = f.str_("kind", choices=("synthesis", "analysis"))
        state = f.nums("scaling_state", length=4)
        sc = Scaling(state=(state[0], state[1], state[2], state[3]), force=f.num("scaling_force", positive=True))
        eps: dict[tuple[str, int, int], float] = {}
        if "eps" in d:
            keys, vals = need("eps_keys"), d["eps"]
            if not isinstance(keys, list) or not isinstance(vals, list) or len(keys) != len(vals):
                raise f.err("eps", "eps and eps_keys must be lists of equal length")
            for key, val in zip(keys, vals, strict=True):
                if not (isinstance(key, str) and len(key) == 3 and key[0] in "MN" and key[1:].isdigit()):
                    raise f.err("eps_keys", f"bad key {key!r}")
                if isinstance(val, bool) or not isinstance(val, (int, float)) or not np.isfinite(val):
                    raise f.err(f"eps[{key}]", "not a finite number")
                eps[(key[0], int(key[1]) - 1, int(key[2]) - 1)] = float(val)
        gamma = f.num("gamma", positive=True)
        return cls(
            kind=kind,
            scaling=sc,
            Pbar=arr("P", need("P"), (4, 4)),
            Qbar=mats("Q", need("Q")),
            Sbar=mats("S", d["S"]) if "S" in d else None,
            Rbar=mats("R", need("R")),
            Mbar=stack("M", need("M")),
            Nbar=stack("N", need("N")),
            epsbar=eps,
            gamma=gamma,
        )
