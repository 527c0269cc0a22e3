"""Membership functions of the T-S model (Section II of the paper).

The premise variables are xi1 = 1/ms and xi2 = 1/mu. With the sector-nonlinearity
construction, M1 = (1/ms - 1/ms_max) / (1/ms_min - 1/ms_max), so **M1 = 1 at the
lightest sprung mass** (the paper calls this fuzzy set "Heavy" because xi1 is large
there). N1 is built the same way from mu. Rules in order:
h1 = M1 N1, h2 = M1 N2, h3 = M2 N1, h4 = M2 N2 (eq. 10).

Masses outside the design range are clamped to it; the result says so, so callers
can count it (the T-S model is only exact inside the range).
"""

from __future__ import annotations

from typing import NamedTuple


class MembershipResult(NamedTuple):
    """Rule weights and whether the masses had to be clamped."""

    h: tuple[float, float, float, float]
    ms_clamped: bool
    mu_clamped: bool

    @property
    def clamped(self) -> bool:
        return self.ms_clamped or self.mu_clamped


def _weight(m: float, m_min: float, m_max: float) -> tuple[float, bool]:
    """Grade of the 'large xi' set for mass m (1 at m_min, 0 at m_max), and clamped flag."""
    clamped = not (m_min <= m <= m_max)  # NaN counts as out of range
    if clamped:
        m = m_min if not m >= m_min else m_max
    w = (1.0 / m - 1.0 / m_max) / (1.0 / m_min - 1.0 / m_max)
    # w is in [0, 1] up to rounding; keep it exactly there so sum(h) == 1 and h >= 0.
    return (1.0 if w > 1.0 else 0.0 if w < 0.0 else w), clamped


def memberships(ms: float, mu: float, ms_min: float, ms_max: float, mu_min: float, mu_max: float) -> MembershipResult:
    """Rule weights h1..h4 for sprung mass ``ms`` and unsprung mass ``mu`` (kg).

    Parameters
    ----------
    ms, mu : float
        Measured masses, kg.
    ms_min, ms_max, mu_min, mu_max : float
        Premise ranges of the design (from the gains file).

    Returns
    -------
    MembershipResult
        ``h`` with h >= 0 and sum(h) = 1; clamped flags per mass.
    """
    m1, c1 = _weight(ms, ms_min, ms_max)
    n1, c2 = _weight(mu, mu_min, mu_max)
    m2 = 1.0 - m1
    n2 = 1.0 - n1
    return MembershipResult((m1 * n1, m1 * n2, m2 * n1, m2 * n2), c1, c2)


def membership_drift_bound(ms_min: float, ms_max: float, mu_min: float, mu_max: float,
                           ms_rate: float, mu_rate: float, tau: float) -> float:
    """Bound delta on max_j |h_j(t - tau) - h_j(t)| when |dms/dt| <= ms_rate and |dmu/dt| <= mu_rate (kg/s).

    M1 = (1/ms - 1/ms_max) / (1/ms_min - 1/ms_max) has |dM1/dms| = ms^-2 / (1/ms_min - 1/ms_max),
    largest at ms_min, so |M1(t - tau) - M1(t)| <= dM = tau ms_rate ms_min^-2 / (1/ms_min - 1/ms_max)
    (and <= 1); N1 likewise from mu (dN). Every rule weight is a product of one M and one N grade
    in [0, 1], and |M'N' - MN| = |(M' - M) N' + M (N' - N)| <= dM + dN, so delta = min(1, dM + dN).
    Clamping the masses to the range only shrinks the change.
    """
    def grade_change(m_min: float, m_max: float, rate: float) -> float:
        return min(1.0, tau * rate / m_min**2 / (1.0 / m_min - 1.0 / m_max))

    return min(1.0, grade_change(ms_min, ms_max, ms_rate) + grade_change(mu_min, mu_max, mu_rate))
