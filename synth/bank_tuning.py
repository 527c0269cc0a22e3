"""Per-member tuning of the design bank on training roads: the force weight and added body damping.

Why a member needs more than its H2 design
-------------------------------------------
A member's H2 gain (:func:`synth.bank.member_gain`) is optimal for a white road velocity, an
unlimited actuator and the weights it was given. Two things on the road it does not see:

1. **The force limit.** The service clamps every command to its force limit (8 kN by default,
   ``controller.core.DEFAULT_FORCE_LIMIT``). A member made for m_a = 0.1 asks for ten times the
   force it means to apply: measured on held-out ISO D, the H2 gain for [0.1, 0.12] commands up to
   29 kN, and clamped at 8 kN it rides 0.375 of passive instead of 0.286.
2. **The roads' spectrum and peaks.** Adding body (skyhook) damping to the H2 gain improves comfort
   and lowers the stroke at mid fault levels (the member for [0.45, 0.55] with 5 kN s/m added: 0.297
   of passive at 0.77 z_max on held-out ISO C / D, against 0.308 at 0.79; docs/bank.md).

The tuning (:func:`tune_member`)
--------------------------------
Candidates: the H2 gain for each force weight ``weights.force * s`` (s in :data:`FORCE_WEIGHT_STEPS`),
each with body damping c added (u += -c zs', c in :data:`ADDED_DAMPING`). Every candidate is run
offline in the compiled loop (:func:`plant_emulator.offline.simulate`, the ``fast`` extra; numpy
without it) on the training roads, ISO 8608 C and D in physical scaling at 35 km/h, 20 s, seeds
100-102 (never the seeds the scores are held out on, 0-2), at the interval's two ends with a constant
m_a and the service's force limit on the command. Its **score** is the mean RMS body acceleration
over the passive car's; it is **admissible** when on every lane the peak stroke stays within
:data:`STROKE_BUDGET` z_max and the tyre-load ratio within :data:`TIRE_BUDGET`, or within the
plain H2 gain's own peaks where those are higher (the plain gain is always admissible: it is the
untuned member). The training roads' peaks run about 0.05-0.1 z_max below the held-out ones, hence
a budget below 0.9.

The tuning only ranks the candidates; it certifies nothing. :func:`synth.bank.design_member`
takes the best-ranked one whose delayed loop is stable over its interval and which has a Theorem 1
certificate there, and falls back on the plain H2 gain (the member of an untuned bank) otherwise.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from qcar_model.vehicle import Vehicle
from synth.lmis import Array

#: Body damping added to the H2 gain (N s/m): u = K x - c zs'.
ADDED_DAMPING = (0.0, 2500.0, 5000.0, 7500.0, 10000.0, 15000.0, 20000.0)
#: Multipliers of the bank's force weight: a heavier weight asks for less force (what a low m_a needs).
FORCE_WEIGHT_STEPS = (1.0, 3.0, 10.0, 30.0)
#: Admissible peaks on the training roads: stroke / z_max and the tyre-load ratio.
STROKE_BUDGET = 0.75
TIRE_BUDGET = 0.6
#: The training roads and seeds (the scores hold out seeds 0-2).
TRAIN_ROADS = ("iso-C", "iso-D")
TRAIN_SEEDS = (100, 101, 102)
TRAIN_DURATION_S = 20.0
#: The command limit the candidates run with: the service's default (``controller.core.DEFAULT_FORCE_LIMIT``).
FORCE_LIMIT = 8000.0


@dataclass(frozen=True)
class Candidate:
    """One tuned gain and its training figures."""

    K: Array  # 1 x 4, physical
    cost: float  # the H2 cost bound of the gain before damping was added (scaled units)
    force_weight: float  # per kN, the H2 design's
    added_damping: float  # N s/m
    score: float  # mean RMS body acceleration over passive, training roads, both interval ends
    stroke: float  # peak stroke / z_max, worst lane
    tire: float  # peak tyre-load ratio, worst lane

    def label(self) -> str:
        return f"force weight {self.force_weight:g}/kN, +{self.added_damping:g} N s/m"


def training_figures(v: Vehicle, gains: list[Array], m_a: float, force_limit: float = FORCE_LIMIT,
                     roads: tuple[str, ...] = TRAIN_ROADS, seeds: tuple[int, ...] = TRAIN_SEEDS,
                     duration: float = TRAIN_DURATION_S) -> list[tuple[float, float, float]]:
    """(mean RMS accel / passive's, peak stroke / z_max, peak tyre-load ratio) of each 1 x 4 gain at m_a.

    One batched offline run: every gain on every training lane, at a constant ``m_a``; the command limit
    ``force_limit`` is an applied limit of ``m_a * force_limit`` (the same thing at a constant m_a).
    """
    from plant_emulator.actuator import ActuatorConfig
    from plant_emulator.compare import road_lanes
    from plant_emulator.offline import Passive, Pdc, simulate
    from plant_emulator.profiles import Fault
    from plant_emulator.roads import PiecewiseRoad
    from plant_emulator.sim import Setup

    road, tags = road_lanes(roads, list(seeds), duration)
    lanes, n = len(tags), len(gains)
    limit = ActuatorConfig(force_limit=m_a * force_limit)
    setup = Setup(v, road=PiecewiseRoad(road.times, np.tile(road.zr, (1, n))), fault=Fault.constant(m_a),
                  duration=duration, actuator=limit)
    G = np.concatenate([np.broadcast_to(np.asarray(k, float).reshape(1, 1, 4), (lanes, 4, 4)) for k in gains])
    m, _ = simulate(setup, Pdc(G, (v.ms_min, v.ms_max, v.mu_min, v.mu_max)))
    mp, _ = simulate(Setup(v, road=road, fault=Fault.constant(m_a), duration=duration,
                           actuator=ActuatorConfig()), Passive(lanes))
    passive = [mp.lane(i)["rms_accel"] for i in range(lanes)]
    out = []
    for j in range(n):
        ls = [m.lane(j * lanes + i) for i in range(lanes)]
        out.append((float(np.mean([a["rms_accel"] / p for a, p in zip(ls, passive, strict=True)])),
                    float(max(a["peak_stroke_ratio"] for a in ls)), float(max(a["peak_tire_ratio"] for a in ls))))
    return out


def tune_member(v: Vehicle, lo: float, hi: float, h2: Callable[[float], tuple[Array, float]], force_weight: float,
                force_limit: float = FORCE_LIMIT) -> list[Candidate]:
    """The admissible candidates for the member [lo, hi], best training score first (never empty).

    ``h2(w)`` is the member's H2 design for the force weight ``w`` (gain, cost); ``force_weight`` is the
    bank's, the first of the steps. A step whose design fails (``ValueError``, as
    :class:`synth.bank.BankError`) is left out, except the first: that one is the untuned member.
    """
    h2s: list[tuple[Array, float, float]] = []
    for s in FORCE_WEIGHT_STEPS:
        try:
            K, cost = h2(force_weight * s)
        except ValueError:
            if s == FORCE_WEIGHT_STEPS[0]:
                raise
            continue
        h2s.append((K, cost, force_weight * s))
    base = [(K, cost, fw, c) for K, cost, fw in h2s for c in ADDED_DAMPING]
    gains = [K + np.array([[0.0, 0.0, -c, 0.0]]) for K, _, _, c in base]
    ends = [training_figures(v, gains, m, force_limit) for m in (lo, hi)]
    cands = [Candidate(g, cost, fw, c, float(np.mean([e[j][0] for e in ends])), max(e[j][1] for e in ends),
                       max(e[j][2] for e in ends))
             for j, (g, (_, cost, fw, c)) in enumerate(zip(gains, base, strict=True))]
    plain = cands[0]  # the first weight without damping: the untuned member
    stroke, tire = max(STROKE_BUDGET, plain.stroke), max(TIRE_BUDGET, plain.tire)
    return sorted((c for c in cands if c.stroke <= stroke and c.tire <= tire), key=lambda c: c.score)
