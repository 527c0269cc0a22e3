"""The pass/fail rules of qcar's bench runs and soaks, in one place: the constants, a :class:`Verdict`, the counting.

Whether a run is scored (:func:`judge`, from explicit counts; :func:`plant_verdict`, from a
plant's summary) is decided here for ``qcar-bench`` (quarter car and four corners), the soak,
the four-corner soak and ``qcar-report``; help texts and report prose are built from the
constants (:func:`invalid_rule`), never typed again.

The plant is the reference, so it is judged overrun by overrun beside the stall witness
(:mod:`qcar_rt.witness`): an overrun of the tick whose deadline is a and whose work ended at
b is the host's when a witnessed stall or slowdown (any CPU) lies within
:data:`PLANT_EXCUSE_MARGIN_S` of [a, b]. The frames it skipped count against the plant
otherwise, as do the overruns it could not list (``overrun_events_dropped``). A run is INVALID
when

* more than :data:`PLANT_UNEXPLAINED_MAX` of the plant's ticks were skipped in overruns
  nothing witnessed explains (a plant late on its own is not real time), or
* the lock-step plant waited in vain for an answer, or
* bus and offline differ by more than the tolerance: :data:`BUS_OFFLINE_TOL` for the
  quarter car's RMS body acceleration, :data:`FULL_BUS_OFFLINE_TOL` for the four-corner
  car's weighted heave, pitch and roll.

Why 5 % on the quarter car: the bus loop carries what the offline run does not (the answer
latency, ~0.2 ms on top of d(t), STATE quantisation, the states skipped in host stalls, the
controller's held commands when it overruns). On valid runs here they measured +0.3 % to +2 %,
while runs whose plant lost 15-20 % of its frames to the host were +6 % to +12 % off. The
four-corner car's lock-step runs agree with offline to ~0.05 %, real-time ones to ~1 %: 3 %.

A host in a storm (the witness lost more than :data:`STORM_LOST_SHARE` of some CPU's cycles)
is reported as one; the tests take a short run's timing verdict from another run then.
"""

from __future__ import annotations

import bisect
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

#: The plant may skip this share of its ticks in overruns no witnessed stall or slowdown explains.
PLANT_UNEXPLAINED_MAX = 0.005
#: A plant overrun is explained by a stall or slowdown this close to its tick (s).
PLANT_EXCUSE_MARGIN_S = 0.001
#: Quarter car: the largest relative difference of bus and offline RMS body acceleration of a scored run.
BUS_OFFLINE_TOL = 0.05
#: Four corners: the largest relative difference of bus and offline weighted heave, pitch and roll RMS.
FULL_BUS_OFFLINE_TOL = 0.03
#: A host whose witness lost more than this share of its cycles on some CPU was in a storm: its sub-threshold
#: stalls (not listed, yet enough to delay one frame past a mode threshold) are too many for a short run's
#: timing verdict.
STORM_LOST_SHARE = 0.01


def merge_intervals(intervals: Sequence[tuple[float, float]]) -> list[tuple[float, float]]:
    """The union of ``intervals`` as sorted, disjoint intervals."""
    out: list[tuple[float, float]] = []
    for a, b in sorted(intervals):
        if out and a <= out[-1][1]:
            out[-1] = (out[-1][0], max(out[-1][1], b))
        else:
            out.append((a, b))
    return out


def storm_share(witness: dict[str, Any]) -> float:
    """The largest share of its cycles the witness lost on any CPU (``qcar_rt.witness`` output)."""
    shares = [witness["lost"][cpu] / max(1, witness["cycles"][cpu] + witness["lost"][cpu])
              for cpu in witness.get("cycles", {})]
    return max(shares, default=0.0)


def witness_marks(witness: dict[str, Any]) -> tuple[list[tuple[float, float]], list[tuple[float, float]]]:
    """The witness's stalls, and its stalls with its slowdowns, each merged over every CPU (monotonic s)."""
    stalls = merge_intervals([(a, b) for _, a, b in witness.get("stalls", [])])
    return stalls, merge_intervals([*stalls, *((a, b) for _, a, b, _f in witness.get("slowdowns", []))])


def unexplained_plant_overruns(events: Sequence[Sequence[float]], dropped: int,
                               marks: Sequence[tuple[float, float]]) -> tuple[int, list[tuple[float, float, int]]]:
    """Ticks the plant skipped in overruns that no witnessed stall or slowdown explains.

    ``events`` are the plant's ``(deadline, work_end, skipped)``; ``marks`` the merged
    stall and slowdown intervals of every CPU. Overruns the plant could not list
    (``dropped`` ticks) are counted as unexplained. Returns the count and the events.
    """
    starts = [s for s, _ in marks]  # merged: sorted, disjoint, so the ends rise too
    left: list[tuple[float, float, int]] = []
    skipped = dropped
    m = PLANT_EXCUSE_MARGIN_S
    for a, b, n in events:
        # the last mark starting before b + m has the latest end of all such marks
        i = bisect.bisect_right(starts, b + m)
        if i and marks[i - 1][1] >= a - m:
            continue
        skipped += int(n)
        left.append((a, b, int(n)))
    return skipped, left


def invalid_rule(tolerance: float = BUS_OFFLINE_TOL) -> str:
    """The INVALID rule in words, from the constants (for ``--help`` and reports)."""
    return (f"the plant skipped more than {PLANT_UNEXPLAINED_MAX * 100:g} % of its ticks in overruns no host stall "
            f"explains, or bus and offline differ by more than {tolerance * 100:g} %")


@dataclass(frozen=True)
class Verdict:
    """Whether a run is scored, why not, and the plant's overruns beside the witness."""

    reasons: tuple[str, ...]
    plant_ticks: int  # ticks due: run or skipped
    plant_overruns: int  # ticks skipped
    plant_overruns_unexplained: int
    plant_overruns_explained: int
    host: dict[str, Any] | None  # the witness's figures; None: no witness ran

    @property
    def valid(self) -> bool:
        return not self.reasons

    @property
    def plant_real_time(self) -> bool:
        """The plant kept time: its unexplained overruns are within :data:`PLANT_UNEXPLAINED_MAX`."""
        return self.plant_overruns_unexplained / self.plant_ticks <= PLANT_UNEXPLAINED_MAX

    def as_dict(self) -> dict[str, Any]:
        """The verdict as the bench's JSON holds it."""
        t = self.plant_ticks
        return {"valid": self.valid, "reasons": list(self.reasons), "plant_ticks": t,
                "plant_overruns": self.plant_overruns, "plant_overrun_ratio": self.plant_overruns / t,
                "plant_overruns_explained": self.plant_overruns_explained,
                "plant_overruns_unexplained": self.plant_overruns_unexplained,
                "plant_unexplained_ratio": self.plant_overruns_unexplained / t, "host": self.host}


def judge(*, ticks: int, overruns: int, events: Sequence[Sequence[float]] | None, dropped: int,
          witness: dict[str, Any] | None, lockstep_missed: int = 0, bus_vs_offline: float | None = None,
          tolerance: float = BUS_OFFLINE_TOL) -> Verdict:
    """The verdict of one run from explicit counts.

    Parameters
    ----------
    ticks
        The plant's ticks run (the skipped ones are ``overruns``).
    overruns, events, dropped
        Ticks skipped; the listed overruns ``(deadline, work_end, skipped)`` (None: none listed, so none
        is explained); the ticks skipped in overruns past the list.
    witness
        :mod:`qcar_rt.witness` output; None: no witness ran, so no overrun is explained.
    lockstep_missed
        Answers a lock-step plant waited for in vain.
    bus_vs_offline, tolerance
        Bus over offline minus 1 (None: not compared) and the largest ``|bus_vs_offline|`` scored.
    """
    due = max(ticks + overruns, 1)
    w = witness or {}
    stalls, marks = witness_marks(w)
    left = overruns if events is None else unexplained_plant_overruns(events, dropped, marks)[0]
    reasons = []
    if lockstep_missed:
        reasons.append(f"the plant waited in vain for {lockstep_missed} answers (lock-step)")
    if left / due > PLANT_UNEXPLAINED_MAX:
        reasons.append(f"the plant overran {left / due * 100:.2f} % of its frames that no host stall explains "
                       f"(more than {PLANT_UNEXPLAINED_MAX * 100:g} %)")
    if bus_vs_offline is not None and abs(bus_vs_offline) > tolerance:
        reasons.append(f"bus and offline differ by {bus_vs_offline * 100:+.1f} % (more than {tolerance * 100:g} %)")
    host = None
    if witness is not None:
        storm = storm_share(w)
        host = {"stalls": len(w.get("stalls", [])), "stall_s": sum(b - a for a, b in stalls),
                "slowdowns": len(w.get("slowdowns", [])), "lost_ratio_worst_cpu": storm,
                "storm": storm > STORM_LOST_SHARE}
    return Verdict(tuple(reasons), due, overruns, left, overruns - left if events is not None else 0, host)


def plant_verdict(plant: dict[str, Any], witness: dict[str, Any] | None, bus_vs_offline: float | None = None,
                  tolerance: float = BUS_OFFLINE_TOL) -> Verdict:
    """:func:`judge` on a plant's summary (either plant's: ``ticks``, ``overruns``, ``overrun_events``,
    ``overrun_events_dropped``, ``lockstep_missed``)."""
    return judge(ticks=int(plant["ticks"]), overruns=int(plant.get("overruns") or 0),
                 events=plant.get("overrun_events"), dropped=int(plant.get("overrun_events_dropped") or 0),
                 witness=witness, lockstep_missed=int(plant.get("lockstep_missed") or 0),
                 bus_vs_offline=bus_vs_offline, tolerance=tolerance)
