"""The scheduled design: rule gains that pay off because the controller's weights track the plant's.

Why the paper's design has one gain
-----------------------------------
In Theorem 2 the plant's weights h_i are taken at t and the controller's h_j at
t - d(t); nothing ties the two, so every pair (i, j) is imposed alone, with common
P, Q, S, R, M, N. Copying one Y_j into all four keeps every LMI feasible at the same
gamma: the optimum has (or may be moved to) four equal gains, u = K x.

What the physics gives
----------------------
The masses move slowly. With |dms/dt| <= r_s and |dmu/dt| <= r_u, and the controller
acting on masses at most tau = d-bar + a (a: the age of the newest MASS frame it uses)
old, every weight moves by at most delta over tau
(:func:`qcar_model.membership.membership_drift_bound`):

1. M1(ms) = (1/ms - 1/ms_max) / (1/ms_min - 1/ms_max), so
   |M1(t - tau) - M1(t)| <= dM = tau r_s / ms_min^2 / (1/ms_min - 1/ms_max); dN likewise;
2. h_j = M N (one grade of each), |M'N' - MN| <= |M' - M| + |N' - N| <= dM + dN = delta.

So h_j(t - d) = h_j(t) + e_j with e in E = {e : sum_j e_j = 0, |e_j| <= delta}
(both weight vectors sum to one).

The LMIs
--------
3. The closed-loop condition of Theorem 2's proof is G(h, h^d) = sum_ij h_i h^d_j Xi_ij < 0,
   with Xi_ij the pair matrix of :mod:`synth.lmis` (affine in Y_j). With a common Lemma-1
   scalar per family (one eps for the M and one for the N LMIs; the sum of the pair
   matrices then has the Schur form of the weighted system), G is affine in h^d.
4. Put h^d = h + e: G = sum_ij h_i h_j Xi_ij + sum_i h_i sum_k e_k Xi_ik
   = sum_ij h_i h_j Xi^e_ij, Xi^e_ij = Xi_ij + sum_k e_k Xi_ik (using sum_j h_j = 1). The
   constant blocks cancel in sum_k e_k Xi_ik (sum_k e_k = 0): the mismatch acts only
   through the gains, as a bounded perturbation sum_k e_k Y_k.
5. G is affine in e, so it suffices at the vertices of E, the six permutations of
   (delta, delta, -delta, -delta) (:func:`synth.lmis.mismatch_vertices`).
6. For each vertex, the matched double sum is negative when Xi^e_ii < 0 and
   Xi^e_ij + Xi^e_ji < 0 for i < j (the Tanaka-Wang relaxation, h_i >= 0): 10 LMIs per
   vertex and family, :func:`synth.lmis.scheduled_combinations`; 120 for delta > 0.
7. Equal gains make every mismatch term vanish and satisfy the relaxation whenever the
   all-pairs LMIs hold with the same Lemma-1 scalars, so without the fault (standard
   method) the scheduled gamma is never above the common-gain one; distinct Y_j can only
   lower it. With the fault (reliable) the all-pairs design has one scalar per pair and
   this one per family, so it can come out slightly above (the paper's vehicle: +0.3 %).

Measured (phase-1 gamma, ``qcar-synth design``): on the van (``van_vehicle.toml``,
standard, d-bar 10 ms) 11.878 for one common gain against 11.417 / 11.454 / 11.509 /
11.645 / 11.807 scheduled for delta = 0 / 0.008 / 0.02 / 0.05 / 0.1 (-3.9 % ... -0.6 %),
with rule gains that differ by up to 2x in an entry; on the paper's vehicle (reliable,
m_a in [0.1, 0.5]) nothing to win: 16.121 common, 16.121 at delta = 0, 16.168 at the
delta = 0.036 of the paper's mass profile. The relaxation (Tanaka-Wang, common P, Q, S,
R, M, N) is what limits it: the gains may differ, but one functional must serve every
vertex and every mismatch.

What it certifies: the H-infinity level gamma and the output constraints for every
mass trajectory whose rates stay within the bound, with the controller's weights no
more than tau old. ``qcar-ctrl`` watches the second assumption at run time (the
membership change over d-bar against delta, ``premise_mismatch``).

Every scheduled file also carries a **fallback**: one gain certified over the whole
premise range (the all-pairs design with a common gain), which ``qcar-ctrl`` uses when
the masses go stale instead of dropping to zero force.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

from qcar_model.membership import membership_drift_bound
from qcar_model.vehicle import Vehicle
from synth.design import GAMMA_SLACK, Log, SolveResult, design, progress
from synth.lmis import Spec


@dataclass(frozen=True)
class MassRate:
    """The premise's rate bounds and the age the controller's masses may have."""

    ms: float  # kg/s
    mu: float  # kg/s
    premise_age_s: float

    def delta(self, v: Vehicle, dbar: float) -> float:
        """Bound on |h_j(t - d) - h_j(t)| over tau = dbar + premise age."""
        return membership_drift_bound(v.ms_min, v.ms_max, v.mu_min, v.mu_max, self.ms, self.mu,
                                      dbar + self.premise_age_s)


@dataclass
class ScheduledResult:
    """The scheduled design, its mismatch bound, and the common-gain fallback design."""

    scheduled: SolveResult
    fallback: SolveResult
    delta: float
    rate: MassRate

    @property
    def gain_ratio(self) -> float:
        """gamma scheduled / gamma of the common gain (below 1: the rule gains pay off)."""
        return self.scheduled.gamma / self.fallback.gamma


def scheduled_spec(base: Spec, v: Vehicle, rate: MassRate) -> Spec:
    """``base`` as the scheduled variant with delta from ``rate``."""
    return replace(base, variant="scheduled", mismatch=rate.delta(v, base.dbar))


def design_scheduled(v: Vehicle, base: Spec, rate: MassRate, solver: str = "auto", slack: float = GAMMA_SLACK,
                     log: Log = progress) -> ScheduledResult:
    """The scheduled design and its fallback (the all-pairs design with one common gain, variant base).

    Raises
    ------
    synth.design.DesignError
        Either design did not solve.
    """
    spec = scheduled_spec(base, v, rate)
    log(f"scheduled: delta = {spec.mismatch:.4g} (|dms/dt| <= {rate.ms:g} kg/s, |dmu/dt| <= {rate.mu:g} kg/s over "
        f"d-bar + {rate.premise_age_s * 1e3:g} ms)")
    res = design(v, spec, solver=solver, slack=slack, log=log)
    log("fallback: the all-pairs design with one common gain (certified over the whole premise range)")
    fb = design(v, replace(base, variant="base", mismatch=0.0), solver=solver, slack=slack, log=log, common_gain=True)
    return ScheduledResult(res, fb, spec.mismatch, rate)


def design_fields(r: ScheduledResult) -> dict[str, Any]:
    """The [design] fields a scheduled file adds."""
    return {"mismatch": r.delta, "mass_rate_ms": r.rate.ms, "mass_rate_mu": r.rate.mu,
            "premise_age_s": r.rate.premise_age_s, "gamma_common_gain": r.fallback.gamma}


def fallback_table(fb: SolveResult) -> dict[str, Any]:
    """The [fallback] table: the common gain, its gamma and its own certificate."""
    return {"gain": [float(x) for x in fb.K[0]], "gamma": fb.gamma, "certified": True,
            "certificate": fb.certificate.to_dict()}
