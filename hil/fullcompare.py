"""``qcar-bench --vehicle full --compare ENTRY...``: full-vehicle controllers in one table, offline and on the bus.

Each entry is a vehicle gains file (its law and its fallback) or ``FRONT.toml,REAR.toml`` corner
designs (one file: all four corners). Offline (:mod:`plant_emulator.fullcompare`): every entry
and a per-corner skyhook tuned on training roads within the same stroke budget, on every shipped
held-out scenario, as ratios to the passive car. On the bus, unless ``--offline-only``: one
ordinary four-corner bench run per entry on ``--scenario`` (``qcar-bench --vehicle full ... --json``,
in its own private network namespace), its weighted figures over passive beside the offline run's.
Everything goes to ``OUT/compare.json``, each bus run's files to ``OUT/bus-<k>/``.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

from hil.benchrun import CompareRun
from hil.run import say

AXES = ("heave", "pitch", "roll")


def _bus_run(cmp: CompareRun, entry: str, out: Path) -> dict[str, Any]:
    from plant_emulator.fullcompare import is_vehicle_law

    files = entry.split(",")
    law = len(files) == 1 and is_vehicle_law(files[0])  # read once already: controller_gains checked the entry
    cmd = [sys.executable, "-m", "hil.cli", "--out", str(out), *cmp.bench_flags(full=True),
           *(["--vehicle-law", files[0]] if law else ["--gains", files[0], "--rear-gains", files[-1]])]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode not in (0, 3) or not r.stdout.strip():
        raise RuntimeError((r.stderr.strip().splitlines() or [f"exit {r.returncode}"])[-1])
    result: dict[str, Any] = json.loads(r.stdout.strip().splitlines()[-1])
    return result


def run_full_compare(cmp: CompareRun) -> int:
    """The offline table, then the bus runs; 2 on bad input (one line), 1 if a bus run failed, else 0."""
    from plant_emulator.fullcar import FullCarError
    from plant_emulator.fullcompare import compare, controller_gains, format_rows, rows_json, skyhook, tune_skyhook
    from plant_emulator.fullscenario import full_scenario
    from qcar_model.fullcar import load_full_vehicle
    from qcar_model.gainsfile import GainsFileError

    car = load_full_vehicle()
    try:
        laws = {}
        for entry in cmp.entries:
            laws.update(controller_gains(car, entry))
        if not cmp.offline_only:
            full_scenario(cmp.scenario)
    except (GainsFileError, FullCarError) as exc:
        say(str(exc))
        return 2
    say("tuning the per-corner skyhook on the training roads (ISO C and D, 35 km/h, seeds 100-102) ...")
    c = tune_skyhook(car)
    laws[f"skyhook c={c:g}"] = skyhook(c)
    say(f"offline: {len(laws)} controllers on the held-out scenarios ...")
    rows = compare(car, laws)
    print("offline, held-out scenarios, ratios to passive (stroke: share of z_max; tyre: peak over passive's):")
    print(format_rows(rows))
    doc: dict[str, Any] = {"skyhook_c": c, "offline": rows_json(rows), "bus": []}
    failed = 0
    if not cmp.offline_only:
        print(f"on the bus, {cmp.scenario} at {cmp.rate:g} Hz{' (lock-step)' if cmp.lockstep else ''}: "
              "weighted RMS over passive, bus (offline)")
        for k, entry in enumerate(cmp.entries):
            say(f"bus run {k + 1}/{len(cmp.entries)}: {entry} on {cmp.scenario} ...")
            try:
                res = _bus_run(cmp, entry, cmp.out / f"bus-{k}")
            except (RuntimeError, ValueError, OSError) as exc:
                say(f"bus run {k + 1} failed: {exc}")
                failed += 1
                continue
            b, o, p = res["bus"], res["offline"], res["passive"]
            ratios = {ax: {"bus": b[f"{ax}_w_rms"] / p[f"{ax}_w_rms"], "offline": o[f"{ax}_w_rms"] / p[f"{ax}_w_rms"]}
                      for ax in AXES}
            doc["bus"].append({"entry": entry, "scenario": res["scenario"], "valid": res["valid"], "ratios": ratios,
                               "bus_vs_offline_worst": res["bus_vs_offline_worst"]})
            print(f"  {entry}: " + ", ".join(f"{ax} {r['bus']:.3f} ({r['offline']:.3f})" for ax, r in ratios.items())
                  + f"; bus against offline {res['bus_vs_offline_worst']:+.2%} at worst"
                  + ("" if res["valid"] else " INVALID (the plant overran)"))
    (cmp.out / "compare.json").write_text(json.dumps(doc, indent=1))
    print(f"outputs: {cmp.out}/compare.json")
    return 1 if failed else 0
