"""Gains-file documents: from a design result, and the paper's own gains (eqs. 37 and 40)."""

from __future__ import annotations

from typing import Any

import numpy as np

from qcar_model.vehicle import Vehicle, paper_vehicle
from synth.design import SolveResult
from synth.lmis import Array, Spec

#: Eq. (37): the paper's standard fuzzy H-infinity gains, the same for all four rules.
PAPER_KS = np.round(1e4 * np.tile(np.array([-3.3260, 5.6998, -2.5167, 0.2824]), (4, 1)), 6)
#: Eq. (40): the paper's reliable gains K_a1..K_a4 (reported gamma_min = 28.6991).
PAPER_KA = np.round(1e4 * np.array(
    [
        [4.1910, -0.9700, -2.5381, 0.5713],
        [4.1916, -0.9829, -2.5381, 0.5711],
        [4.1964, -0.9751, -2.5382, 0.5706],
        [4.2149, -0.9439, -2.5388, 0.5701],
    ]
), 6)
PAPER_SPEC_STANDARD = Spec("standard", 0.010, 0.1, 1.0, 1.0, 1.0)
PAPER_SPEC_RELIABLE = Spec("reliable", 0.010, 0.1, 0.1, 0.5, 1.0)


def _vehicle_tables(v: Vehicle) -> dict[str, Any]:
    return {
        "premise": {"ms_min": v.ms_min, "ms_max": v.ms_max, "mu_min": v.mu_min, "mu_max": v.mu_max},
        "vehicle": {"name": v.name, "ks": v.ks, "kt": v.kt, "cs": v.cs, "ct": v.ct, "zmax": v.zmax, "g": v.g},
    }


def _design_table(spec: Spec, gamma: float | None, certified: bool, note: str) -> dict[str, Any]:
    return {
        "method": spec.method,
        "variant": spec.variant,
        "gamma": gamma,
        "dbar_s": spec.dbar,
        "delay_rate_max": spec.delay_rate_max,
        "fault_min": spec.fault_min if spec.reliable else 1.0,
        "fault_max": spec.fault_max if spec.reliable else 1.0,
        "rho": spec.rho,
        "certified": certified,
        "note": note,
    }


def gains_rows(K: Array) -> list[list[float]]:
    return [[float(x) for x in row] for row in np.asarray(K, dtype=float)]


def result_document(res: SolveResult, v: Vehicle, spec: Spec, min_margin: float, source: str) -> dict[str, Any]:
    """The gains file of a design (or design-form analysis) with its certificate."""
    note = ("Remark 2 variant: the certificate ignores the time derivative of the memberships "
            "(valid for frozen or slowly varying masses only)") if spec.variant == "fuzzy-lyapunov" else ""
    doc: dict[str, Any] = {"gains": gains_rows(res.K)}
    doc["design"] = _design_table(spec, res.gamma, True, note)
    doc["design"]["gamma_min"] = res.gamma_min
    doc["design"]["source"] = source
    doc.update(_vehicle_tables(v))
    doc["solver"] = {"name": res.solver, "status": res.status, "seconds": round(res.seconds, 3),
                     "versions": res.solver_versions}
    doc["verification"] = {"lmi_margin_at_solution": res.margin, "required_margin": min_margin}
    doc["certificate"] = res.certificate.to_dict()
    return doc


def paper_document(method: str) -> dict[str, Any]:
    """The paper's K_s (eq. 37) or K_a (eq. 40) as an uncertified gains file."""
    if method == "standard":
        K, spec, gamma = PAPER_KS, PAPER_SPEC_STANDARD, None
        note = "K_s of eq. (37), transcribed from the paper; no certificate (run qcar-synth analyse)"
    else:
        K, spec, gamma = PAPER_KA, PAPER_SPEC_RELIABLE, 28.6991
        note = ("K_a of eq. (40), transcribed from the paper with its reported gamma_min; "
                "no certificate (run qcar-synth analyse)")
    doc: dict[str, Any] = {"gains": gains_rows(K), "design": _design_table(spec, gamma, False, note)}
    doc["design"]["source"] = "Li, Liu, Gao, Shi, IEEE TFS 2012"
    doc.update(_vehicle_tables(paper_vehicle()))
    return doc
