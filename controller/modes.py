"""The controller's mode policy (docs/architecture.md, From STATE to FORCE_CMD) as one small pure function.

::

    INIT ──K fresh valid states (and masses)──► ACTIVE
    ACTIVE ──no fresh valid state for DEGRADED_AFTER_PERIODS──► DEGRADED (last command decays)
    DEGRADED ──state older than failsafe_after()──► FAILSAFE (zero force = passive suspension)
    DEGRADED / FAILSAFE ──RECOVER_AFTER_STATES valid states with no stale gap──► ACTIVE
    any ──masses older than MASS_FAILSAFE_S──► FAILSAFE, unless the gains carry a fallback gain:
          then the masses do not matter to the mode (the law uses the fallback, flagged ``fallback``)

Time is passed in; nothing here reads a clock.
"""

from __future__ import annotations

from typing import NamedTuple

from can_db import Mode

#: Periods without a fresh valid state before ACTIVE becomes DEGRADED.
DEGRADED_AFTER_PERIODS = 3
#: State age (s) at which DEGRADED becomes FAILSAFE ...
FAILSAFE_AFTER_S = 0.020
#: ... but never fewer periods than this (a slow loop, e.g. 100 Hz in a VM).
FAILSAFE_MIN_PERIODS = 6
#: Consecutive fresh valid states needed to (re-)enter ACTIVE.
RECOVER_AFTER_STATES = 5
#: Time constant (s) of the command's decay in DEGRADED.
DECAY_TAU_S = 0.005
#: Age (s) of the newest valid masses beyond which the premise is unknown -> FAILSAFE.
MASS_FAILSAFE_S = 0.5


def stale_after(period: float) -> float:
    """State age (s) beyond which ACTIVE degrades (half a period of slack for the clocks' phase)."""
    return (DEGRADED_AFTER_PERIODS + 0.5) * period


def failsafe_after(period: float) -> float:
    return max(FAILSAFE_AFTER_S, FAILSAFE_MIN_PERIODS * period)


class Inputs(NamedTuple):
    fresh: bool  # a new valid state arrived in this cycle
    state_age: float  # now - receive time of the newest valid state (inf if none)
    mass_age: float  # now - receive time of the newest valid masses (inf if none)
    streak: int  # valid states received since the state stream last went stale
    fallback: bool = False  # the gains carry a fallback gain certified over the whole premise range


class Decision(NamedTuple):
    mode: Mode
    reason: str  # why the mode changed ("" if it did not)


#: The decisions that keep a mode, built once: most cycles return one (no tuple built per cycle).
_STAY = {m: Decision(m, "") for m in Mode}


def next_mode(mode: Mode, inp: Inputs, period: float) -> Decision:
    """The mode for this cycle given the previous one and the freshness of the inputs."""
    if inp.mass_age > MASS_FAILSAFE_S and not inp.fallback:
        if mode in (Mode.INIT, Mode.FAILSAFE):
            return _STAY[mode]
        return Decision(Mode.FAILSAFE, f"no valid MASS frame for {inp.mass_age * 1e3:.0f} ms")
    if mode in (Mode.INIT, Mode.DEGRADED, Mode.FAILSAFE) and inp.streak >= RECOVER_AFTER_STATES:
        return Decision(Mode.ACTIVE, f"{inp.streak} valid states without a stale gap")
    if mode is Mode.ACTIVE and inp.state_age > stale_after(period):
        return Decision(Mode.DEGRADED, f"no fresh valid state for {inp.state_age * 1e3:.1f} ms")
    if mode is Mode.DEGRADED and inp.state_age > failsafe_after(period):
        return Decision(Mode.FAILSAFE, f"state {inp.state_age * 1e3:.1f} ms old")
    return _STAY[mode]
