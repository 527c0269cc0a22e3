#!/usr/bin/env python3
"""Tune the skyhook and LQR baselines by a grid search, score them on held-out roads, pick the default design.

Run: ``python tools/tune_baselines.py [--designs GAINS ...] [--write]`` (a minute; the
designs are made beforehand with ``qcar-synth design``, see docs/baselines.md).

* **Training**: ISO 8608 class C, physical scaling, 35 km/h, seeds 100-102, 20 s, the
  paper's masses and delay, a healthy actuator (m_a = 1: what a baseline is designed
  for). Both baselines get the same objective: the lowest RMS body acceleration with
  the peak stroke and tyre-load ratios at most 0.5 (class D, held out, has twice
  class C's amplitude), the peak force within the DBC's 8000 N and the RMS force
  within a 1000 N actuator budget.
* **Held out**: ISO C and D (seeds 0-2, never used in training) and the paper's bump,
  at m_a = 0.1, 0.3, 0.5, 1.0: the table a user reads (``qcar-bench --compare``).
* **The default** among the certified ``--designs``: the rule is in
  :func:`pick_default` (and docs/baselines.md).

``--write`` writes the tuned baselines to ``qcar_model/data/skyhook_tuned.toml`` and
``lqr_tuned.toml`` and the page ``docs/baselines.md``; without it the figures are
printed only.
"""

from __future__ import annotations

import argparse
import itertools
import sys
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from plant_emulator.compare import Comparison, compare, format_comparison  # noqa: E402
from qcar_model.gainsfile import GainsFile, load_gains, parse_gains, with_hash  # noqa: E402
from qcar_model.vehicle import paper_vehicle  # noqa: E402
from synth.baselines import LqrWeights, baseline_document, lqr_gain, nominal_masses, skyhook_gains  # noqa: E402
from synth.lmis import Spec  # noqa: E402

TRAIN_SEEDS = [100, 101, 102]
TEST_SEEDS = [0, 1, 2]
TEST_ROADS = ("iso-C", "iso-D", "bump")
FAULTS = (0.1, 0.3, 0.5, 1.0)
DURATION = 20.0
FORCE_MAX = 8000.0
#: The actuator budget of both baselines on the training road (healthy): RMS force, N.
FORCE_RMS_MAX = 1000.0
#: Peak stroke and tyre-load ratios allowed on the training road: a factor 2 below the constraints, as ISO
#: class D (a held-out road) has twice class C's amplitude.
RATIO_MAX = 0.5
SKYHOOK_C = (1000.0, 2000.0, 3000.0, 5000.0, 7000.0, 10000.0, 15000.0, 20000.0, 25000.0, 30000.0, 40000.0, 50000.0,
             60000.0, 80000.0)
LQR_GRID = {"stroke": (0.1, 1.0, 10.0), "tire": (0.1, 1.0, 10.0),
            "force": (1e-4, 3e-4, 1e-3, 3e-3, 0.01, 0.03, 0.1, 0.3, 1.0)}
#: The baselines' analysis data (what ``qcar-synth analyse`` certifies them against): the paper's.
SPEC = Spec("reliable", 0.010, 0.1, 0.1, 0.5, 1.0)
#: The default must be within this share of the best baseline's healthy RMS acceleration ...
HEALTHY_TOLERANCE = 0.05
#: ... and better than it at every fault level up to this one.
FAULTY_UP_TO = 0.5


def _file(doc: dict[str, Any], name: str) -> GainsFile:
    return parse_gains(with_hash(doc), name)


def skyhook_file(c: float) -> GainsFile:
    return _file(baseline_document("skyhook", skyhook_gains(c), paper_vehicle(), SPEC, {"c": c}), f"skyhook c={c:g}")


def lqr_file(w: LqrWeights) -> GainsFile:
    v = paper_vehicle()
    ms, mu = nominal_masses(v)
    K = np.tile(lqr_gain(v, w, ms, mu), (4, 1))
    params = {"weights_accel": w.accel, "weights_stroke": w.stroke, "weights_tire": w.tire, "weights_force": w.force,
              "ms": ms, "mu": mu}
    return _file(baseline_document("lqr", K, v, SPEC, params),
                 f"lqr s={w.stroke:g} t={w.tire:g} u={w.force:g}")


def feasible(cell: dict[str, Any]) -> bool:
    """Within the training budget: force peak and RMS, stroke and tyre-load ratios with the class-D margin."""
    return bool(cell["peak_stroke_ratio"] <= RATIO_MAX and cell["peak_tire_ratio"] <= RATIO_MAX
                and cell["peak_force"] <= FORCE_MAX and cell["rms_force"] <= FORCE_RMS_MAX)


def grid_search(files: list[GainsFile]) -> tuple[Comparison, list[tuple[str, float, bool]]]:
    """Each candidate on the training road at m_a = 1: (name, RMS accel ratio, feasible)."""
    cmp = compare([(g.path, g) for g in files], paper_vehicle(), (1.0,), ("iso-C",), TRAIN_SEEDS, DURATION)
    rows = [(g.path, cmp.cells[(g.path, 1.0, "iso-C")]["accel_ratio"], feasible(cmp.cells[(g.path, 1.0, "iso-C")]))
            for g in files]
    return cmp, rows


def best(rows: list[tuple[str, float, bool]]) -> str:
    ok = [r for r in rows if r[2]]
    if not ok:
        raise SystemExit("no feasible candidate in the grid")
    return min(ok, key=lambda r: r[1])[0]


def mean_ratio(cmp: Comparison, name: str, fault: float) -> float:
    """RMS accel ratio to passive at ``fault``, averaged over the held-out roads."""
    return float(np.mean([cmp.cells[(name, fault, r)]["accel_ratio"] for r in cmp.roads]))


def worst_ratio(cmp: Comparison, name: str) -> float:
    """The worst over the fault levels of the mean (over held-out roads) RMS accel ratio."""
    return max(mean_ratio(cmp, name, f) for f in cmp.faults)


def pick_default(cmp: Comparison, designs: list[str], baseline: str) -> tuple[str | None, str]:
    """The rule, in two steps (the baseline is the best tuned skyhook).

    1. The bar: among the certified designs that beat the baseline at every m_a <= 0.5 (``FAULTY_UP_TO``;
       mean over the held-out roads) and hold the constraints everywhere, the one with the lowest healthy
       (m_a = 1) RMS acceleration, if that is within 5 % (``HEALTHY_TOLERANCE``) of the baseline's.
    2. Else the reliability rule: the certified design with the lowest worst case over the fault levels
       (what a reliable design promises), constraints held everywhere.
    """
    held = [d for d in designs if all(cmp.cells[(d, f, r)]["stroke_ok"] and cmp.cells[(d, f, r)]["tire_ok"]
                                      for f in cmp.faults for r in cmp.roads)]
    lead = [d for d in held
            if all(mean_ratio(cmp, d, f) < mean_ratio(cmp, baseline, f) for f in cmp.faults if f <= FAULTY_UP_TO)]
    if lead:
        d = min(lead, key=lambda n: mean_ratio(cmp, n, 1.0))
        gap = mean_ratio(cmp, d, 1.0) / mean_ratio(cmp, baseline, 1.0) - 1.0
        if gap <= HEALTHY_TOLERANCE:
            return d, (f"step 1: leads {baseline} at every m_a <= {FAULTY_UP_TO:g} and is {gap * 100:+.1f} % at "
                       f"m_a = 1 (allowed +{HEALTHY_TOLERANCE * 100:g} %)")
    if not held:
        return None, "no certified design holds the constraints on every held-out road and fault level"
    d = min(held, key=lambda n: worst_ratio(cmp, n))
    why = (f"{len(lead)} keep a lead at every m_a <= {FAULTY_UP_TO:g} but none is within "
           f"{HEALTHY_TOLERANCE * 100:g} % at m_a = 1" if lead else
           f"none keeps a lead over {baseline} at every m_a <= {FAULTY_UP_TO:g}")
    return d, f"step 2 ({why}): the lowest worst case over m_a, {worst_ratio(cmp, d):.3f}"


def trade_off(cmp: Comparison) -> list[tuple[str, list[float]]]:
    """Per controller, the mean (held-out roads) RMS accel ratio at each fault level, healthiest-best first."""
    rows = [(n, [mean_ratio(cmp, n, f) for f in cmp.faults]) for n in cmp.controllers if n != "passive"]
    return sorted(rows, key=lambda r: r[1][-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--designs", nargs="*", default=[], help="certified gains files to weigh for the default")
    ap.add_argument("--write", action="store_true", help="write the tuned baselines and docs/baselines.md")
    args = ap.parse_args()

    sky = [skyhook_file(c) for c in SKYHOOK_C]
    _, sky_rows = grid_search(sky)
    lqrs = [lqr_file(LqrWeights(1.0, s, t, u)) for s, t, u in itertools.product(*LQR_GRID.values())]
    _, lqr_rows = grid_search(lqrs)
    sky_best, lqr_best = best(sky_rows), best(lqr_rows)
    print("skyhook grid (training road, m_a = 1): " + ", ".join(
        f"{n.split('=')[1]} {r:.3f}{'' if ok else '!'}" for n, r, ok in sky_rows))
    print(f"  best: {sky_best}")
    print(f"lqr grid: {len(lqr_rows)} weightings, best {lqr_best} "
          f"({min(r for n, r, ok in lqr_rows if n == lqr_best):.3f})")

    chosen = {"skyhook_tuned": next(g for g in sky if g.path == sky_best),
              "lqr_tuned": next(g for g in lqrs if g.path == lqr_best)}
    designs = [(Path(p).stem, load_gains(p)) for p in args.designs]
    for name, g in designs:
        if not g.design.certified:
            raise SystemExit(f"{name}: not certified; the default must be")
    held = [("paper_Ka", load_gains(ROOT / "qcar_model/data/paper_Ka.toml")), *designs, *chosen.items()]
    cmp = compare(held, paper_vehicle(), FAULTS, TEST_ROADS, TEST_SEEDS, DURATION)
    table = format_comparison(cmp)
    print(table)
    baseline = "skyhook_tuned"  # the bar: the best tuned skyhook
    default, verdict = pick_default(cmp, [n for n, _ in designs], baseline)
    print(f"default: {default} ({verdict})")
    curve = trade_off(cmp)
    for n, row in curve:
        print(f"  trade-off {n:<24} " + "  ".join(f"m_a={f:g} {x:.3f}" for f, x in zip(FAULTS, row, strict=True)))
    if args.write:
        from qcar_model.gainsfile import write_gains

        for name, g in chosen.items():
            write_gains(ROOT / f"qcar_model/data/{name}.toml", {k: v for k, v in g.raw.items() if k != "content_hash"},
                        f"tuned by tools/tune_baselines.py: {g.path}")
        (ROOT / "docs/baselines.md").write_text(page(sky_rows, lqr_rows, sky_best, lqr_best, designs, table, curve,
                                                     default, verdict))
        print("wrote qcar_model/data/skyhook_tuned.toml, lqr_tuned.toml, docs/baselines.md")
    return 0


def page(sky_rows: list[tuple[str, float, bool]], lqr_rows: list[tuple[str, float, bool]], sky_best: str,
         lqr_best: str, designs: list[tuple[str, GainsFile]], table: str, curve: list[tuple[str, list[float]]],
         default: str | None, verdict: str) -> str:
    """docs/baselines.md from this run's figures."""
    ok_lqr = sorted((r for r in lqr_rows if r[2]), key=lambda r: r[1])[:5]
    lines = [
        "# Baselines: skyhook and LQR beside the certified design",
        "",
        "Generated by `python tools/tune_baselines.py --designs <files> --write` (do not edit by hand).",
        "",
        "## How the baselines were tuned",
        "",
        "Both by a grid search with the same objective: the lowest RMS body acceleration on the **training**",
        f"road (ISO 8608 class C, physical scaling, 35 km/h, seeds {TRAIN_SEEDS}, {DURATION:g} s, the paper's masses",
        "and delay, a healthy actuator m_a = 1), within the same budget: peak stroke and tyre-load ratios at",
        f"most {RATIO_MAX:g} (class D, held out, has twice class C's amplitude), peak force at most {FORCE_MAX:g} N,",
        f"RMS force at most {FORCE_RMS_MAX:g} N ('!' below: outside the budget).",
        "",
        "Skyhook c (Ns/m) and its training RMS ratio to passive:",
        "",
        "| c | " + " | ".join(n.split("=")[1] for n, _, _ in sky_rows) + " |",
        "| --- | " + " | ".join("---" for _ in sky_rows) + " |",
        "| ratio | " + " | ".join(f"{r:.3f}{'' if ok else '!'}" for _, r, ok in sky_rows) + " |",
        "",
        f"Chosen: **{sky_best}** (`qcar_model/data/skyhook_tuned.toml`): the largest c within the budget.",
        "",
        f"LQR (`synth/baselines.py`): acceleration weight 1, stroke x tyre x force weights over "
        f"{' x '.join(str(list(v)) for v in LQR_GRID.values())} ({len(lqr_rows)} weightings); best five within "
        "the budget:",
        "",
        "| weighting | training ratio |",
        "| --- | --- |",
        *[f"| {n} | {r:.3f} |" for n, r, _ in ok_lqr],
        "",
        f"Chosen: **{lqr_best}** (`qcar_model/data/lqr_tuned.toml`), at the nominal masses.",
        "",
        "## Held-out roads",
        "",
        f"ISO C and D (seeds {TEST_SEEDS}) and the paper's bump, m_a in {list(FAULTS)}, {DURATION:g} s "
        "(`qcar-bench --compare ... --offline-only` prints the same table):",
        "",
        "```",
        table,
        "```",
        "",
        "## The designs tried and the trade-off",
        "",
        "Certified designs (`qcar-synth design --method reliable --dbar 10ms --delay-rate-max 0.1`, fault",
        "range and rho as named): " + ", ".join(
            f"`{n}` (m_a in [{g.design.fault_min:g}, {g.design.fault_max:g}], rho {g.design.rho:g}, "
            f"gamma {g.design.gamma:.3g})" for n, g in designs) + ".",
        "",
        "Mean over the held-out roads of the RMS acceleration ratio to passive, per fault level:",
        "",
        "| controller | " + " | ".join(f"m_a = {f:g}" for f in FAULTS) + " |",
        "| --- | " + " | ".join("---" for _ in FAULTS) + " |",
        *[f"| {n} | " + " | ".join(f"{x:.3f}" for x in row) + " |" for n, row in curve],
        "",
        "## The default",
        "",
        pick_default.__doc__.replace("\n    ", "\n").strip() if pick_default.__doc__ else "",
        "",
        f"Result: **{default}** — {verdict}.",
        "",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
