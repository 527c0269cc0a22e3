"""``qcar-bench --compare GAINS...``: several controllers, offline on a grid and on the bus on one scenario.

Offline (:func:`plant_emulator.compare.compare`): every controller and the passive car
on the same roads, seeds and fault levels, one table. On the bus: one ordinary bench
run per gains file (``qcar-bench --gains F --scenario S --json``, each in its own
private network namespace where possible) and a table of the bus figures beside the
offline run of the same scenario. Everything goes to ``--out``: ``compare.json``
(offline and bus), and each bus run's usual files in ``OUT/bus-<k>-<name>/``.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

from hil.benchrun import CompareRun
from hil.run import say

#: Offline seconds per run of the comparison's grid unless --duration says otherwise.
DEFAULT_OFFLINE_S = 20.0


def _floats(text: str, option: str) -> tuple[float, ...]:
    try:
        return tuple(float(x) for x in text.split(","))
    except ValueError:
        raise ValueError(f"{option}: expected comma-separated numbers, got {text!r}") from None


def _bus_run(cmp: CompareRun, gains: str, out: Path) -> dict[str, Any]:
    cmd = [sys.executable, "-m", "hil.cli", "--gains", gains, "--out", str(out), *cmp.bench_flags()]
    r = subprocess.run(cmd, capture_output=True, text=True)
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith("{")]
    if r.returncode not in (0, 3) or not lines:
        tail = (r.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise RuntimeError(f"bus run of {gains} failed (exit {r.returncode}): {tail}")
    result: dict[str, Any] = json.loads(lines[-1])
    return result


class BankLaw:
    """A design bank's offline law: the service's own controller, one per lane (picklable: a campaign task)."""

    def __init__(self, rate: float) -> None:
        self.rate = rate

    def __call__(self, g: Any, lanes: int) -> Any:
        from hil.inloop import ServiceLaw
        from plant_emulator.offline import Mixed

        return Mixed([ServiceLaw(g, rate=self.rate) for _ in range(lanes)])


def run_compare(cmp: CompareRun) -> int:
    """The ``--compare`` mode of qcar-bench; returns the exit code."""
    from controller.core import ConfigError
    from controller.trust import check_trust
    from plant_emulator.compare import CompareError, compare, format_comparison
    from plant_emulator.scenario import ScenarioError, load_scenario
    from qcar_model.gainsfile import GainsFileError, load_gains
    from qcar_rt.campaign import CampaignError

    try:
        files = [(p, load_gains(p)) for p in cmp.entries]
        sc = load_scenario(cmp.scenario)
        faults = _floats(cmp.faults, "--faults")
        roads = tuple(r for r in cmp.roads.split(",") if r)
        for _, g in files:
            check_trust(g, cmp.allow_uncertified, lambda _msg: None)
    except (GainsFileError, ScenarioError, ConfigError, ValueError) as exc:
        say(str(exc))
        return 2
    names = [Path(p).stem for p, _ in files]
    if len(set(names)) != len(names):
        names = [f"{k}-{n}" for k, n in enumerate(names)]
    try:
        table = compare(list(zip(names, (g for _, g in files), strict=True)), files[0][1].vehicle, faults, roads,
                        list(range(cmp.seeds)), cmp.duration or DEFAULT_OFFLINE_S, progress=say,
                        law=BankLaw(cmp.rate), workers=cmp.workers or (os.cpu_count() or 1), scheduler=cmp.scheduler,
                        store=cmp.out / "offline-points.jsonl")
    except (CompareError, CampaignError) as exc:
        say(str(exc))
        return 2
    if not cmp.json:
        print(format_comparison(table))
    doc: dict[str, Any] = {"offline": table.as_json(), "bus": None}
    (cmp.out / "compare.json").write_text(json.dumps(doc, indent=1))
    if cmp.offline_only:
        print(json.dumps(doc) if cmp.json else f"outputs: {cmp.out}/compare.json")
        return 0
    bus: list[dict[str, Any]] = []
    for k, ((path, _), name) in enumerate(zip(files, names, strict=True)):
        sub = cmp.out / f"bus-{k}-{re.sub(r'[^A-Za-z0-9_.-]', '_', name)}"
        say(f"bus run {k + 1}/{len(files)}: {path} on {sc.name} ...")
        try:
            res = _bus_run(cmp, path, sub)
        except RuntimeError as exc:
            say(str(exc))
            return 1
        bus.append({"controller": name, "gains": path, "out": str(sub), **res})
    doc["bus"] = {"scenario": sc.name, "runs": bus}
    (cmp.out / "compare.json").write_text(json.dumps(doc, indent=1))
    if cmp.json:
        print(json.dumps(doc))
    else:
        print_bus(bus, sc.name, cmp.rate, cmp.out)
    return 0 if all(r["valid"] for r in bus) else 3


def print_bus(bus: list[dict[str, Any]], scenario: str, rate: float, out: Path) -> None:
    print(f"\non the bus, scenario {scenario} ({rate:g} Hz):")
    print(f"{'controller':<26}{'acc/pas bus':>12}{'offline':>9}{'bus vs off':>11}{'z/zmax':>8}{'tyre':>6}"
          f"{'F rms':>7}{'latency p99 us':>16}  valid")
    for r in bus:
        b, o, p = r["active_bus"], r["active_offline"], r["passive"]
        print(f"{r['controller'][-25:]:<26}{r['accel_ratio_bus_vs_passive']:>12.3f}"
              f"{o['rms_accel'] / p['rms_accel']:>9.3f}{r['bus_vs_offline'] * 100:>10.1f}%"
              f"{b['peak_stroke_ratio']:>8.2f}{b['peak_tire_ratio']:>6.2f}{b['rms_force']:>7.0f}"
              f"{r['ctrl']['latency_us']['p99']:>16.0f}  "
              f"{'yes' if r['valid'] else 'NO: ' + '; '.join(r['verdict']['reasons'])}")
    print(f"outputs: {out}/compare.json, {out}/bus-*/")
