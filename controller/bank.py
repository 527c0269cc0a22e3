"""Which member of a design bank acts: a pure selection function and the supervisor's test.

A bank file (:mod:`synth.bank`) holds members, each a gain for an interval [lo, hi] of the
actuator's effectiveness m_a with its **reach** (the m_a range its delayed loop stays
stable over), and a safe member (the file's own gains: Theorem 2 over the whole range).
Like :mod:`controller.modes`, everything here is pure: time is an argument, nothing
reads a clock, nothing does I/O. :func:`select` and :meth:`Supervisor.check` are
REAL-TIME (called from ``SuspensionController.update`` every cycle): a few float
comparisons.

Selection (:func:`select`), from the health estimate m̂, its confidence c and its age:

1. **Safe** when the estimate cannot be trusted: c < :data:`SELECT_CONF_MIN`, no excited
   sample for :data:`STALE_S`, or m̂ outside the bank's range by more than
   :data:`RANGE_SLACK`; and while the supervisor holds.
2. **Stay** on the active member while m̂ lies in its interval widened by
   :data:`HYSTERESIS` (a noisy estimate on an edge does not chatter).
3. **Move** to the member whose interval holds m̂ nearest its middle (above the top
   member's interval: the top one). A member met above its interval acts harder than it
   was made for (towards its reach, which the supervisor watches), one met below it
   acts softer (every member is stable down to the floor). A move between members
   waits :data:`DWELL_S` after the last switch; a move to safe never waits.

The supervisor (:class:`Supervisor`) drops to safe **at once** (no blend: the old law
may be the one diverging) when the loop contradicts the active member: the fast
estimate (:attr:`controller.health.HealthEstimator.fast`) above the member's reach
times :data:`REACH_SHARE` (a member whose reach is the whole range cannot be tripped
so), or the stroke beyond :data:`STROKE_GUARD` of z_max. It then
holds safe for :data:`TRIP_HOLD_S`, and until the published estimate has caught up with
the fast one (within :data:`CAUGHT_UP`).

It holds safe from the **start** too, until an excited sample finds the published estimate
caught up with the fast one. The published estimate starts at its prior (1) and moves at
most 1.5 per second, so for the first half second after a cold start on a faulty actuator
it names a member made for a healthier one. Without this hold the bank took the top
member, which meets m_a = 0.1 with a tenth of its force, and then stepped down the bank
one dwell at a time.
"""

from __future__ import annotations

from typing import NamedTuple

#: The index that means "the safe member" (the file's own gains).
SAFE = -1
#: Below this confidence the estimate selects nothing: the safe member acts.
SELECT_CONF_MIN = 0.4
#: An estimate without an excited sample for this long (s) is stale: safe.
STALE_S = 1.0
#: An estimate this far outside [floor, 1] is out of range: safe (the estimate's own band is [0, 1.2]).
RANGE_SLACK = 0.08
#: The active member stays while the estimate lies in its interval widened by this much.
HYSTERESIS = 0.02
#: Least time between two switches from member to member (s); to safe: no wait.
DWELL_S = 0.3
#: The supervisor trips when the fast estimate exceeds this share of the active member's reach ...
REACH_SHARE = 0.8
#: A member whose reach ends at or above this is stable over the whole range: the estimate cannot trip it.
REACH_TOP = 1.0 - 1e-9
#: ... or the stroke |x1| exceeds this share of z_max.
STROKE_GUARD = 0.85
#: After a trip the safe member holds at least this long (s) ...
TRIP_HOLD_S = 1.0
#: ... and until the published estimate is within this of the fast one.
CAUGHT_UP = 0.1


class Member(NamedTuple):
    """What selection needs of a member."""

    lo: float
    hi: float
    reach_lo: float
    reach_hi: float


class Choice(NamedTuple):
    member: int  # index, or SAFE
    reason: str


def select(active: int, since: float, t: float, m_a: float, confidence: float, estimate_age: float,
           members: tuple[Member, ...], floor: float) -> Choice:
    """The member that should act at ``t`` (REAL-TIME). ``since``: the time of the last switch.

    See the module docstring for the rules. ``members`` are in interval order.
    """
    if confidence < SELECT_CONF_MIN:
        return Choice(SAFE, "estimate not confident")
    if estimate_age > STALE_S:
        return Choice(SAFE, "estimate stale")
    if not (floor - RANGE_SLACK <= m_a <= 1.0 + RANGE_SLACK):
        return Choice(SAFE, "estimate out of range")
    if active != SAFE:
        m = members[active]
        if m.lo - HYSTERESIS <= m_a <= m.hi + HYSTERESIS:
            return Choice(active, "")
    want, best = 0, 1e300
    for k in range(len(members)):  # of the intervals that hold the estimate, the one it is nearest the middle of
        m = members[k]
        d = abs(m_a - 0.5 * (m.lo + m.hi))
        if m.lo <= m_a <= m.hi and d < best:
            want, best = k, d
    if m_a > members[-1].hi:
        want = len(members) - 1
    elif m_a < members[0].lo:
        want = 0
    if active != SAFE and t - since < DWELL_S:
        return Choice(active, "")
    return Choice(want, "estimate in its interval")


class Supervisor:
    """The fast test that drops a member for the safe one (see the module docstring); time passed in."""

    def __init__(self, zmax: float) -> None:
        self.zmax = zmax
        self.tripped_at = -1e300
        self.holding = False
        self.settling = True  # from the start: until the estimate has caught up with the fast one
        self.trips = 0

    def check(self, t: float, active: Member | None, fast_m_a: float, fast_ok: bool, x1: float,
              m_a: float) -> str:
        """Why the safe member must act now ("" if it need not) (REAL-TIME).

        ``active`` is the member acting (None: the safe one); ``fast_ok`` says the fast estimate is
        excited enough to be read.
        """
        if active is not None:
            reason = ""
            if active.reach_hi < REACH_TOP and fast_ok and fast_m_a > REACH_SHARE * active.reach_hi:
                reason = f"fast estimate {fast_m_a:.2f} beyond the member's reach {active.reach_hi:.2f}"
            elif abs(x1) > STROKE_GUARD * self.zmax:
                reason = f"stroke {abs(x1) / self.zmax:.2f} z_max"
            if reason:
                self.tripped_at = t
                self.holding = True
                self.trips += 1
                return reason
            return ""
        if self.settling:
            if not (fast_ok and abs(m_a - fast_m_a) <= CAUGHT_UP):
                return "estimate settling"
            self.settling = False
        if self.holding:
            if t - self.tripped_at < TRIP_HOLD_S or (fast_ok and abs(m_a - fast_m_a) > CAUGHT_UP):
                return "supervisor holds"
            self.holding = False
        return ""
