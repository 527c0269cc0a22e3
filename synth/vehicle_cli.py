"""``qcar-synth design --method vehicle`` and ``qcar-synth verify`` of a vehicle gains file.

The design (:mod:`synth.vehicle_design`) picks the 4 x 16 gain; the certificate
(:mod:`synth.vehicle_certificate`) is solved for it and checked in numpy before anything is
written. If a gain cannot be certified, the command-rate weight is raised along
:data:`RATE_LADDER` and the design repeated: the trade-off between comfort and the delay the
certificate covers is printed, never hidden.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from qcar_model.fullcar import FullVehicle, load_full_vehicle
from qcar_model.gainsfile import FORMAT_VERSION, GainsFileError, with_hash
from qcar_model.vehicle import VehicleFileError
from qcar_model.vehiclegains import KIND, full_vehicle_tables, load_vehicle_gains, write_vehicle_gains
from qcar_rt.files import FileProblemError, writable_output
from qcar_rt.version import version

#: The delay the vehicle law is certified for by default: the shipped scenarios' 5 ms actuator delay, one period of
#: sample hold and one period by which another corner's STATE may trail the corner's own (at 1 kHz).
DEFAULT_DBAR_S = 0.007
#: The command-rate weights tried in turn until a gain is certified (0: comfort alone).
RATE_LADDER = (0.0, 0.003, 0.01, 0.03, 0.1, 0.3, 1.0)


class VehicleUsageError(ValueError):
    """Bad arguments for the vehicle design; one line."""


def vehicle_document(car: Any, law: Rung, box: Any, fallback: Rung, fb_box: Any, solver: str) -> dict[str, Any]:
    from dataclasses import asdict

    def weights(r: Rung) -> dict[str, Any]:
        return asdict(r.design.weights) | {"rate": r.rate}

    doc: dict[str, Any] = {
        "format_version": FORMAT_VERSION,
        "kind": KIND,
        "gain": [[float(v) for v in row] for row in law.design.K],
        "design": {"method": KIND, "certified": True, "gamma": law.cert.gamma, "dbar_s": box.dbar,
                   "fault_min": box.fault_floor, "fault_max": 1.0, "payload_spread": box.payload_spread,
                   "lag_tau_s": box.lag_tau, "weights": weights(law),
                   "note": "L2 gain from the road (cm, dm/s) to body heave, pitch and roll accelerations <= gamma, "
                           "stable, for every payload in the spread, each corner's m_a in [fault_min, 1] "
                           "independently and time-varying, and every delay of every STATE-to-command channel in "
                           "[0, dbar_s] (synth/vehicle_certificate.py)"},
        **full_vehicle_tables(car),
        "figures": {k: float(v) for k, v in law.design.ratios.items()},
        "fallback": {"gain": [[float(v) for v in row] for row in fallback.design.K], "gamma": fallback.cert.gamma,
                     "fault_min": fb_box.fault_floor, "weights": weights(fallback),
                     "figures": {k: float(v) for k, v in fallback.design.ratios.items()},
                     "note": "decentralised: each corner's command on its own STATE; certified as the law is, with "
                             "each corner's m_a down to fault_min (0: a corner whose controller stopped)",
                     "certificate": fallback.cert.as_table()},
        "solver": {"name": solver, "seconds": law.cert.seconds + fallback.cert.seconds,
                   "design_seconds": law.design.seconds + fallback.design.seconds, "qcar": version()},
        "certificate": law.cert.as_table(),
    }
    return doc


@dataclass
class Rung:
    """One design of the ladder and its certificate, or why it has none."""

    rate: float
    design: Any
    cert: Any = None
    error: str = ""


def design_rung(car: FullVehicle, box: Any, rate: float, solver: str, decentralised: bool = False) -> Rung:
    """Design at command-rate weight ``rate`` and certify it (one campaign task)."""
    from synth.vehicle_certificate import VehicleCertificateError, certify
    from synth.vehicle_design import CostWeights, design_vehicle_law

    d = design_vehicle_law(car, lag_tau=box.lag_tau, delay=max(box.dbar - 0.001, 0.001), fault_floor=box.fault_floor,
                           dbar=box.dbar, weights=CostWeights(rate=rate), decentralised=decentralised)
    try:
        return Rung(rate, d, certify(car, box, d.K, solver=solver))
    except VehicleCertificateError as exc:
        return Rung(rate, d, error=str(exc))


def ladder(car: FullVehicle, box: Any, solver: str, workers: int, scheduler: str | None, what: str,
           decentralised: bool = False) -> Rung | None:
    """The first rung of :data:`RATE_LADDER` whose design certifies, ``workers`` rungs at a time; None if none."""
    from qcar_rt.campaign import Task, run

    batch = workers if scheduler is None else max(workers, 2)
    print(f"{what}: certifying 32 vertices (payload +-{box.payload_spread:.0%}, each corner's m_a in "
          f"[{box.fault_floor:g}, 1]) at d-bar {box.dbar * 1e3:g} ms; command-rate weights "
          f"{', '.join(map(str, RATE_LADDER))} in turn, {batch} at a time, until one is certified", flush=True)
    for first in range(0, len(RATE_LADDER), batch):
        rates = RATE_LADDER[first:first + batch]
        tasks = [Task({"rate": r, "decentralised": decentralised}, design_rung, (car, box, r, solver, decentralised),
                      f"rate {r:g}") for r in rates]
        rungs: list[Rung] = run(tasks, workers=len(tasks) if scheduler is None else workers, scheduler=scheduler,
                                what=what, progress=False, log=lambda m: print(m, flush=True))
        for r in rungs:
            q = r.design.ratios
            print(f"  command-rate weight {r.rate:g}: H2 ratios to passive heave {q['heave']:.3f}, pitch "
                  f"{q['pitch']:.3f}, roll {q['roll']:.3f} ({r.design.iterations} iterations, "
                  f"{r.design.seconds:.1f} s): " + (f"certified, gamma {r.cert.gamma:.4f} ({r.cert.seconds:.0f} s)"
                                                      if r.cert is not None else f"not certified ({r.error})"),
                  flush=True)
        done = [r for r in rungs if r.cert is not None]
        if done:
            return done[0]
    return None


def cmd_design_vehicle(args: argparse.Namespace, parse_delay: Any) -> int:
    from dataclasses import replace

    from qcar_rt.campaign import CampaignError
    from synth.vehicle_certificate import Box
    from synth.vehicle_design import VehicleDesignError

    try:
        out = writable_output(args.output, "-o")
        car = load_full_vehicle(args.vehicle)
    except (FileProblemError, VehicleFileError, ValueError) as exc:
        raise VehicleUsageError(str(exc)) from None
    dbar = DEFAULT_DBAR_S if args.dbar is None else parse_delay(args.dbar)
    floor = args.fault_floor
    if not 0.0 < floor <= 1.0:
        raise VehicleUsageError(f"--fault-floor: must be in (0, 1], got {floor!r}")
    if not 0.0 < args.lag <= 0.1:
        raise VehicleUsageError(f"--lag: must be in (0, 0.1] s, got {args.lag!r}")
    workers = 1 if args.workers is None and args.scheduler is None else (args.workers or 1)
    if workers < 1:
        raise VehicleUsageError(f"--workers: must be >= 1, got {workers}")
    box = Box(dbar=dbar, fault_floor=floor, payload_spread=car.sprung_spread, lag_tau=args.lag)
    fb_box = replace(box, fault_floor=0.0)
    solver = "CLARABEL" if args.solver in ("auto", None) else args.solver.upper()
    t0 = time.perf_counter()
    try:
        law = ladder(car, box, solver, workers, args.scheduler, f"vehicle law for {car.name}")
        if law is None:
            print(f"qcar-synth: no certified vehicle law within {len(RATE_LADDER)} designs (command-rate weight up "
                  f"to {RATE_LADDER[-1]:g}); try a smaller --dbar or a higher --fault-floor", file=sys.stderr)
            return 1
        fallback = ladder(car, fb_box, solver, workers, args.scheduler, "its decentralised fallback",
                          decentralised=True)
        if fallback is None:
            print(f"qcar-synth: no certified decentralised fallback within {len(RATE_LADDER)} designs",
                  file=sys.stderr)
            return 1
    except (CampaignError, VehicleDesignError) as exc:
        print(f"qcar-synth: {exc}", file=sys.stderr)
        return 1
    doc = with_hash(vehicle_document(car, law, box, fallback, fb_box, solver))
    write_vehicle_gains(out, doc, f"qcar-synth design --method vehicle; gamma = {law.cert.gamma:.6g} (fallback "
                                  f"{fallback.cert.gamma:.6g}), d-bar {dbar * 1e3:g} ms, m_a >= {floor:g} per corner")
    print(f"certified: the law at command-rate weight {law.rate:g}, gamma {law.cert.gamma:.4f}; the fallback at "
          f"{fallback.rate:g}, gamma {fallback.cert.gamma:.4f}; {time.perf_counter() - t0:.0f} s in all")
    print(f"wrote {out}")
    return 0


def cmd_verify_vehicle(path: str, as_json: bool) -> int:
    """Re-check a vehicle gains file's certificates (the law's and its fallback's) in numpy; exit 1 naming what
    fails."""
    import json

    from synth.vehicle_certificate import VehicleCertificateError, check_file

    try:
        g = load_vehicle_gains(path, check_hash=False)
    except GainsFileError as exc:
        print(f"qcar-synth: {exc}", file=sys.stderr)
        return 2
    if not g.certified:
        print(f"qcar-synth verify: {path}: not certified (design.certified = false)", file=sys.stderr)
        return 1
    try:
        res = check_file(g)
    except VehicleCertificateError as exc:
        print(f"FAIL  {path}: {exc}", file=sys.stderr)
        return 1
    if as_json:
        print(json.dumps({"kind": KIND, "gamma": g.gamma, "hash_ok": g.hash_ok,
                          **{k: {"worst_lmi": r.worst_lmi, "min_p": r.min_p, "min_lambda": r.min_lambda,
                                 "vertices": r.vertices} for k, r in res.items()}}, indent=2))
    else:
        law = res["law"]
        print(f"{path}: vehicle law, 4 x 16; certificate holds at all {law.vertices} vertices (payload "
              f"+-{g.payload_spread:.0%}, each corner's m_a in [{g.fault_min:g}, 1], every channel's delay in "
              f"[0, {g.dbar_s * 1e3:g}] ms): largest vertex eigenvalue {law.worst_lmi:.3e} < 0, "
              f"gamma = {g.gamma:.4f}")
        if g.fallback is not None:
            fb = res["fallback"]
            print(f"{path}: decentralised fallback; certificate holds at all {fb.vertices} vertices (each corner's "
                  f"m_a in [{g.fallback.fault_min:g}, 1]): largest vertex eigenvalue {fb.worst_lmi:.3e} < 0, "
                  f"gamma = {g.fallback.gamma:.4f}")
    if not g.hash_ok:
        print(f"qcar-synth verify: {path}: content_hash does not match the content (edited after it was written)",
              file=sys.stderr)
        return 1
    return 0


def is_vehicle_path(path: str) -> bool:
    """Whether ``path`` is a vehicle gains file (``kind = "vehicle"``); False for anything unreadable."""
    import tomllib

    try:
        return tomllib.loads(Path(path).read_text()).get("kind") == KIND
    except (OSError, ValueError):
        return False
