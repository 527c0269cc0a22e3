"""``qcar-synth``: design, verify and analyse the T-S fuzzy H-infinity gains.

Exit codes: 0 success; 1 a verification failed or the design is infeasible; 2 bad input.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from pathlib import Path
from typing import Any

import numpy as np

from qcar_model.fullcar import CORNERS, load_full_vehicle
from qcar_model.gainsfile import GainsFile, GainsFileError, load_gains, write_gains
from qcar_model.vehicle import Vehicle, VehicleFileError, load_vehicle
from qcar_rt.files import FileProblemError, writable_folder, writable_output
from qcar_rt.version import add_version
from synth.certificate import CertificateError
from synth.lmis import VARIANTS, Spec
from synth.verify import VERIFY_MARGIN, Report, lmi_families, spec_of, verify


class UsageError(ValueError):
    """Bad command-line input (one line, exit 2)."""


def parse_delay(text: str) -> float:
    """'10ms', '0.01s' or '0.01' (seconds) -> seconds."""
    m = re.fullmatch(r"\s*([0-9.eE+-]+)\s*(ms|s|us)?\s*", text)
    if not m:
        raise UsageError(f"--dbar: cannot read delay {text!r} (examples: 10ms, 0.01s)")
    try:
        v = float(m.group(1))
    except ValueError:
        raise UsageError(f"--dbar: cannot read delay {text!r}") from None
    return v * {"ms": 1e-3, "us": 1e-6, "s": 1.0, None: 1.0}[m.group(2)]


def parse_fault(text: str) -> tuple[float, float]:
    """'0.1:0.5' -> (0.1, 0.5)."""
    parts = text.split(":")
    try:
        lo, hi = (float(parts[0]), float(parts[1])) if len(parts) == 2 else (float(parts[0]),) * 2
    except ValueError:
        raise UsageError(f"--fault: expected MIN:MAX, e.g. 0.1:0.5, got {text!r}") from None
    return lo, hi


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="qcar-synth",
        description="Certified LMI synthesis of the reliable T-S fuzzy H-infinity suspension gains "
        "(Li, Liu, Gao, Shi, IEEE TFS 2012). The LMIs are rebuilt from the paper's proof; see "
        "the docs of synth/lmis.py.",
    )
    add_version(p)
    sub = p.add_subparsers(dest="cmd", required=True)
    d = sub.add_parser("design", help="solve Corollary 2 (standard) or Theorem 2 (reliable) for minimal gamma",
                       description="Solve the design SDP, verify the result with numpy, write the gains file.")
    d.add_argument("--method", choices=["standard", "reliable", "bank", "skyhook", "lqr", "vehicle"],
                   default="reliable",
                   help="standard: Corollary 2, no fault; reliable: Theorem 2 with --fault (default reliable); "
                   "bank: one H2 gain per interval of m_a (--grid, --bank-weights), each with its Theorem 1 "
                   "certificate, and the Theorem 2 design over [floor, 1] as the safe member (docs/bank.md); "
                   "skyhook (u = -c zs', --c) and lqr (--lqr-weights): baselines, not LMI-designed, written "
                   "uncertified with --fault/--dbar/--delay-rate-max as the data 'analyse' certifies against; "
                   "vehicle: one 4 x 16 law on the four corners' STATE frames of a full vehicle (--vehicle FULL.toml), "
                   "its cost ISO 2631-1 comfort, certified for every payload, each corner's m_a in "
                   "[--fault-floor, 1] and every delay up to --dbar (default 7ms) (docs/full-vehicle.md)")
    d.add_argument("--grid", default=None, metavar="LO:HI,...",
                   help="bank only: the members' m_a intervals, ordered, overlapping, from the floor to 1 "
                   "(default: 14 intervals about 1.2 wide from 0.1)")
    d.add_argument("--no-tune", action="store_true",
                   help="bank only: take each member's plain H2 gain. By default each member is tuned: H2 gains of "
                   "heavier force weights, with body damping added, are ranked by comfort on training roads "
                   "(ISO C and D, seeds 100-102) within a stroke budget and the service's 8 kN force limit, and the "
                   "best one with a Theorem 1 certificate is taken (docs/bank.md)")
    d.add_argument("--bank-weights", default=None, metavar="S,T,U",
                   help="bank only: H2 weights on stroke/zmax, tyre-load ratio and force per kN "
                   "(the acceleration's is 1; default 0.03,0.03,0.01)")
    d.add_argument("--workers", type=int, default=None, metavar="N",
                   help="bank: local Dask workers solving the members and the safe member (default: one per "
                   "CPU; 1: one after another here); vehicle: how many designs of the command-rate ladder to "
                   "design and certify at once (default 1, here)")
    d.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="bank and vehicle: a running Dask scheduler (tcp://HOST:PORT) whose workers solve them")
    d.add_argument("--c", type=float, default=None, metavar="NS_PER_M",
                   help="skyhook damping coefficient c, Ns/m (skyhook only; e.g. 5000)")
    d.add_argument("--lqr-weights", default="1,1,1,0.1", metavar="A,S,T,U",
                   help="lqr cost weights on acceleration / 1 m/s^2, stroke / zmax, tyre load / static load and "
                   "force / 800 N (default 1,1,1,0.1)")
    d.add_argument("--lqr-masses", default="nominal", metavar="MS,MU",
                   help="lqr design vertex: 'nominal' (middle of the premise ranges) or 'MS,MU' in kg")
    d.add_argument("--fault", default="0.1:0.5", help="actuator effectiveness MIN:MAX (reliable; default 0.1:0.5)")
    d.add_argument("--dbar", default=None, help="delay bound, e.g. 10ms (default 10ms; 7ms for --method vehicle)")
    d.add_argument("--fault-floor", type=float, default=0.1, metavar="MA",
                   help="vehicle only: the lowest actuator effectiveness of each corner the certificate covers "
                   "(default 0.1)")
    d.add_argument("--lag", type=float, default=0.002, metavar="S",
                   help="vehicle only: the actuators' first-order lag, s, in the model and the certificate "
                   "(default 0.002, the shipped scenarios')")
    d.add_argument("--delay-rate-max", type=float, default=None, metavar="MU",
                   help="bound mu on the delay rate |d'(t)| < 1 (the paper's mu; default 0.1)")
    d.add_argument("--mu", type=float, default=None, dest="mu_deprecated",
                   help="deprecated alias of --delay-rate-max (mu also names the unsprung mass)")
    d.add_argument("--rho", type=float, default=1.0, help="output-constraint level rho (default 1)")
    d.add_argument("--vehicle", help="vehicle TOML (default: the paper's Table I); with --corner, a full-vehicle "
                   "TOML (default: the shipped passenger car, qcar_model/data/full_vehicle.toml)")
    d.add_argument("--corner", choices=CORNERS, type=str.upper,
                   help="design for this corner of a full vehicle, as a quarter car: its axle's spring, damper "
                   "and tyre, its static sprung mass and unsprung mass with the file's spread (docs/full-vehicle.md)")
    d.add_argument("--variant", choices=list(VARIANTS), default="base",
                   help="s0: Remark 3 (S = 0, delay rate unknown); fuzzy-lyapunov: Remark 2 (rule-dependent "
                   "Q,S,R,M,N); scheduled: the controller's weights matched to the plant's up to delta from "
                   "--mass-rate (synth/scheduled.py), distinct rule gains, plus a certified common fallback gain")
    d.add_argument("--mass-rate", metavar="MS[,MU]",
                   help="scheduled: bounds on |dms/dt| and |dmu/dt|, kg/s (MU defaults to 0), e.g. 100,10 for the "
                   "paper's mass profile")
    d.add_argument("--premise-age", type=float, default=DEFAULT_PREMISE_AGE_S, metavar="S",
                   help=f"scheduled: the oldest masses the controller acts on, s, added to d-bar for delta "
                   f"(default {DEFAULT_PREMISE_AGE_S:g}: two MASS periods)")
    d.add_argument("--solver", default="auto",
                   help="auto (CVXOPT, then CLARABEL; CLARABEL first for the scheduled and common-gain designs, "
                   "where CVXOPT stops on a singular KKT matrix), CVXOPT, CLARABEL or SCS")
    d.add_argument("--slack", type=float, default=None,
                   help="relative gamma slack for the margin-maximising second phase (default 1e-3; 0 disables)")
    d.add_argument("-o", "--output", required=True, help="gains file to write (TOML)")
    d.add_argument("--report", help="also write a JSON report (design + verification)")
    d.add_argument("--report-html", metavar="FILE",
                   help="also write an HTML page: |T w->z1| per vertex and fault level beside gamma, closed-loop "
                   "poles, delay margins (needs the 'report' extra)")
    v = sub.add_parser("verify", help="re-assemble every LMI with numpy and check the certificate",
                       description="Independent check of a gains file with numpy alone (no cvxpy). Exit 1 naming "
                       "the LMI family that fails.")
    v.add_argument("gains")
    v.add_argument("--margin", type=float, default=VERIFY_MARGIN, help=f"required margin (default {VERIFY_MARGIN:g})")
    v.add_argument("--json", action="store_true", help="print the report as JSON")
    sw = sub.add_parser("sweep", help="the design envelope: gamma over d-bar x fault range, delay margins, the "
                        "healthy-against-faulty ride; a campaign (serial, local Dask cluster or --scheduler)",
                        description="Design (Theorem 2, phase 1 only: the minimal gamma) at every d-bar with every "
                        "fault range, each point a task: serially (--workers 1), on a local Dask cluster (default: "
                        "one worker per CPU) or on a running one (--scheduler). Per point: gamma, the designed "
                        "gain's delay margins at --m-a, and its ride (H2 of body acceleration over passive, healthy "
                        "and at the range's worst fault). Results are saved in OUT/points.jsonl as they arrive; a "
                        "run with the same OUT resumes. OUT/points.csv is the tidy table, OUT/sweep-*.png the "
                        "figures (with matplotlib). --margins: the delay margins of a given gains file instead.")
    sw.add_argument("--dbar", default="5ms,10ms,15ms,20ms", help="delay bounds (default 5ms,10ms,15ms,20ms)")
    sw.add_argument("--fault", default="0.1:0.5,0.1:1,0.3:1", help="fault ranges (default 0.1:0.5,0.1:1,0.3:1)")
    sw.add_argument("--delay-rate-max", type=float, default=DEFAULT_DELAY_RATE_MAX, metavar="MU")
    sw.add_argument("--rho", type=float, default=1.0)
    sw.add_argument("--vehicle", help="vehicle TOML (default: the paper's Table I)")
    sw.add_argument("--solver", default="auto")
    sw.add_argument("--out", default="out/sweep", metavar="DIR",
                    help="results: points.jsonl (resumable), points.csv, sweep-*.png (default out/sweep)")
    sw.add_argument("--workers", type=int, default=None, metavar="N",
                    help="local Dask workers (default: one per CPU); 1 runs the points one after another here")
    sw.add_argument("--scheduler", default=None, metavar="ADDRESS",
                    help="a running Dask scheduler, e.g. tcp://10.0.0.5:8786 (its workers need the same qcar)")
    sw.add_argument("--margins", metavar="GAINS", help="also: delay margins of this gains file")
    sw.add_argument("--m-a", default="0.1,0.5,1", help="fault levels for --margins (default 0.1,0.5,1)")
    sw.add_argument("--no-design", action="store_true", help="only the margins (no SDP)")
    sw.add_argument("--json", action="store_true")
    r = sub.add_parser("report", help="an HTML page of a gains file (frequency responses, poles, delay margins)",
                       description="Write an HTML page for any gains file: |T w->z1| per vertex and fault level "
                       "beside gamma, closed-loop poles, delay margins (synth/report.py; the 'report' extra).")
    r.add_argument("gains")
    r.add_argument("--html", required=True, help="the page to write (its figures also as <stem>-*.png)")
    a = sub.add_parser("analyse", help="certified gamma of the gains in a file (Theorem 1 / Corollary 1)",
                       description="Certified gamma of given gains with the design data of the file. "
                       "theorem1: the analysis LMIs (14)-(16); design: the design LMIs with the gains fixed.")
    a.add_argument("gains")
    a.add_argument("--form", choices=["theorem1", "design", "both"], default="both")
    a.add_argument("--member", default=None, metavar="K|all",
                   help="a design bank: analyse member K over its interval (default: every member, then the file's "
                   "own gains, the safe member)")
    a.add_argument("--solver", default="auto")
    a.add_argument("--json", action="store_true")
    return p


DEFAULT_DELAY_RATE_MAX = 0.1
#: Oldest masses the controller acts on (s): two periods of the 10 ms MASS frame.
DEFAULT_PREMISE_AGE_S = 0.02


def _delay_rate_max(args: argparse.Namespace) -> float:
    """--delay-rate-max, or the deprecated --mu (with a warning); both given is an error."""
    new, old = args.delay_rate_max, args.mu_deprecated
    if old is None:
        return DEFAULT_DELAY_RATE_MAX if new is None else float(new)
    if new is not None:
        raise UsageError("delay_rate_max: give --delay-rate-max or its deprecated alias --mu, not both")
    print("qcar-synth: warning: --mu is deprecated (mu also names the unsprung mass); use --delay-rate-max",
          file=sys.stderr)
    return float(old)


def _mass_rate(args: argparse.Namespace) -> Any:
    """--mass-rate MS[,MU] and --premise-age as a :class:`synth.scheduled.MassRate`."""
    from synth.scheduled import MassRate

    if args.mass_rate is None:
        raise UsageError("--mass-rate: required for --variant scheduled (kg/s, e.g. 100,10)")
    parts = args.mass_rate.split(",")
    try:
        vals = [float(x) for x in parts]
    except ValueError:
        vals = []
    if not 1 <= len(vals) <= 2 or not all(math.isfinite(x) and x >= 0 for x in vals):
        raise UsageError(f"--mass-rate: expected MS[,MU], two rates >= 0 in kg/s, got {args.mass_rate!r}")
    if not (math.isfinite(args.premise_age) and 0 <= args.premise_age <= 1):
        raise UsageError(f"--premise-age: expected seconds in [0, 1], got {args.premise_age!r}")
    return MassRate(vals[0], vals[1] if len(vals) > 1 else 0.0, args.premise_age)


def _spec_from_args(args: argparse.Namespace) -> Spec:
    from synth.baselines import analysis_method

    lo, hi = parse_fault(args.fault)
    if args.method == "standard":
        lo = hi = 1.0
    spec = Spec(analysis_method(args.method, lo, hi), parse_delay(args.dbar or "10ms"), _delay_rate_max(args), lo, hi,
                args.rho, args.variant)
    try:
        if getattr(args, "mass_rate", None) is not None and args.variant != "scheduled":
            raise ValueError("--mass-rate: only for --variant scheduled")
        spec.check()
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    return spec


def _load(path: str, check_hash: bool) -> GainsFile:
    try:
        return load_gains(path, check_hash=check_hash)
    except GainsFileError as exc:
        raise UsageError(str(exc)) from None


def _print_report(rep: Report, margin: float, out: Any = None) -> None:
    out = out or sys.stdout
    for f in rep.families:
        tag = "PASS" if f.passed(margin) else "FAIL"
        print(f"{tag}  {f.name:52s} max eig {f.max_eig: .3e}  (worst {f.worst})", file=out)
    cl = rep.closed_loop
    if cl:
        w = max(cl["eigen"], key=lambda r: r["max_real"])
        verdict = "stable" if cl["stable_zero_delay"] else "UNSTABLE"
        if "vertex" in w:
            print(f"closed loop, zero delay: largest real part of eig(A_i + m_a B_i K_j) over all 16 pairs = "
                  f"{w['max_real']:.4g} ({verdict}; at i={w['vertex']}, j={w['gain']}, m_a={w['fault']:g})", file=out)
        else:  # scheduled: frozen weights h (grades M1, N1) against the controller's h' within delta
            print(f"closed loop, zero delay: largest real part of eig(A(h) + m_a B(h) K(h')) over "
                  f"{len(cl['eigen'])} frozen weights with |h - h'| <= delta = {w['max_real']:.4g} ({verdict}; at "
                  f"grades {w['grades']}, controller's {w['controller_grades']}, m_a={w['fault']:g})", file=out)
        hw = cl["hinf_worst"]
        by = ", ".join(f"d={k}: {v:.4g}" for k, v in cl["hinf_by_delay"].items())
        print(f"frozen-vertex H-inf norm w->z1: worst {hw['hinf']:.4g} (vertex {hw['vertex']}, m_a={hw['fault']:g}, "
              f"d={hw['delay'] * 1e3:g} ms, {hw['freq_hz']:.3g} Hz); {by}", file=out)
        if rep.gamma:
            what = "certified gamma" if rep.families else "gamma stated in the file (no certificate)"
            print(f"{what} {rep.gamma:.4f}; worst frozen norm / gamma = {hw['hinf'] / rep.gamma:.3f}", file=out)
    if not rep.hash_ok:
        print("WARNING content_hash does not match the content (the file was edited after it was written)", file=out)


def _check_solver(solver: str) -> str:
    """``solver`` as cvxpy names it, once cvxpy (the 'synth' extra) is there and has it installed."""
    try:
        import cvxpy as cp
    except ImportError:
        raise UsageError("designing needs cvxpy: pip install 'qcar[synth]'") from None
    have = cp.installed_solvers()  # type: ignore[no-untyped-call]
    if solver != "auto" and solver.upper() not in have:
        raise UsageError(f"--solver: {solver!r} is not installed; use auto or one of {', '.join(sorted(have))}")
    return solver if solver == "auto" else solver.upper()


def _floats(text: str, n: int, option: str) -> list[float]:
    try:
        vals = [float(x) for x in text.split(",")]
    except ValueError:
        vals = []
    if len(vals) != n or not all(math.isfinite(x) for x in vals):
        raise UsageError(f"{option}: expected {n} comma-separated numbers, got {text!r}")
    return vals


def design_vehicle(args: argparse.Namespace) -> Vehicle:
    """The quarter car ``design`` works on: ``--vehicle``, or with ``--corner`` that corner of a full vehicle."""
    corner = getattr(args, "corner", None)
    if corner is None:
        return load_vehicle(args.vehicle)
    return load_full_vehicle(args.vehicle).corner_vehicle(CORNERS.index(corner))


def cmd_baseline(args: argparse.Namespace, spec: Spec) -> int:
    """``design --method skyhook|lqr``: the gains in closed form, written uncertified."""
    from synth.baselines import BaselineError, LqrWeights, baseline_document, lqr_gain, nominal_masses, skyhook_gains

    try:
        out = writable_output(args.output, "-o")
        vehicle = design_vehicle(args)
    except (FileProblemError, VehicleFileError) as exc:
        raise UsageError(str(exc)) from None
    try:
        if args.method == "skyhook":
            if args.c is None:
                raise UsageError("--c: skyhook needs the damping coefficient, e.g. --c 5000 (Ns/m)")
            K = skyhook_gains(args.c)
            params: dict[str, Any] = {"c": float(args.c)}
        else:
            if args.c is not None:
                raise UsageError("--c: only for --method skyhook")
            w = LqrWeights(*_floats(args.lqr_weights, 4, "--lqr-weights"))
            ms, mu = (nominal_masses(vehicle) if args.lqr_masses == "nominal"
                      else _floats(args.lqr_masses, 2, "--lqr-masses"))
            if not (vehicle.ms_min <= ms <= vehicle.ms_max and vehicle.mu_min <= mu <= vehicle.mu_max):
                raise UsageError(f"--lqr-masses: ({ms:g}, {mu:g}) kg is outside the premise ranges "
                                 f"ms [{vehicle.ms_min:g}, {vehicle.ms_max:g}], mu [{vehicle.mu_min:g}, "
                                 f"{vehicle.mu_max:g}]")
            K = np.tile(lqr_gain(vehicle, w, ms, mu), (4, 1))
            params = {"weights_accel": w.accel, "weights_stroke": w.stroke, "weights_tire": w.tire,
                      "weights_force": w.force, "ms": float(ms), "mu": float(mu)}
    except BaselineError as exc:
        raise UsageError(str(exc)) from None
    doc = baseline_document(args.method, K, vehicle, spec, params)
    write_gains(out, doc, f"qcar-synth design --method {args.method}: a baseline, not LMI-designed, no certificate")
    print("K = [" + ", ".join(f"{x: .5e}" for x in K[0]) + "] (all four rules)")
    print(f"wrote {out} (uncertified: run 'qcar-synth analyse {out}' for a certificate of these gains)")
    return 0


#: Rule gains closer than this (relative to the largest entry) are "the same gain".
EQUAL_RULES_RTOL = 1e-6


def equal_rules_note(K: np.ndarray) -> str | None:
    """The line ``design`` prints when the four rule gains came out equal, and why (docs/design-notes.md)."""
    K = np.asarray(K, dtype=float)
    scale = float(np.max(np.abs(K))) or 1.0
    if float(np.max(np.abs(K - K[0]))) > EQUAL_RULES_RTOL * scale:
        return None
    return ("note: the four rule gains are equal (to 1e-6): every pair (i, j) of these LMIs is imposed with "
            "common P, Q, S, R, M, N, so copying one Y_j into all keeps a solution feasible at the same gamma. "
            "The law is then u = K x whatever the masses: the memberships change nothing.")


def _verified_write(doc: dict[str, Any], out: Path, what: str, header: str) -> Report | None:
    """Verify a design's document, print the report, write it; None (nothing written) when it fails its check."""
    from qcar_model.gainsfile import parse_gains, with_hash

    rep = verify(parse_gains(with_hash(doc), str(out)))
    _print_report(rep, VERIFY_MARGIN, sys.stderr)
    bad = rep.failures(VERIFY_MARGIN)
    if bad:
        print(f"qcar-synth: {what} fails verification in {bad[0].name} ({bad[0].worst}); nothing written",
              file=sys.stderr)
        return None
    write_gains(out, doc, header)
    return rep


def cmd_bank(args: argparse.Namespace) -> int:
    """``design --method bank``: the members, their certificates, the safe member; verified, then written."""
    from qcar_rt.campaign import CampaignError
    from synth.bank import DEFAULT_GRID, DEFAULT_WEIGHTS, FLOOR, BankError, Weights, bank_table, design_bank, parse_grid
    from synth.design import DesignError
    from synth.document import result_document

    if args.variant != "base" or args.c is not None:
        raise UsageError("--method bank: no --variant or --c")
    try:
        grid = parse_grid(args.grid) if args.grid else DEFAULT_GRID
        w = DEFAULT_WEIGHTS
        if args.bank_weights:
            s_, t_, u_ = _floats(args.bank_weights, 3, "--bank-weights")
            w = Weights(s_, t_, u_)
            w.check()
        if args.workers is not None and args.workers < 1:
            raise BankError(f"--workers: must be at least 1, got {args.workers}")
        floor = min(lo for lo, _ in grid)
        spec = Spec("reliable", parse_delay(args.dbar or "10ms"), _delay_rate_max(args), floor, 1.0, args.rho)
        spec.check()
        out = writable_output(args.output, "-o")
        vehicle = design_vehicle(args)
        from synth.bank import check_cover

        problem = check_cover(grid, floor)
        if problem:
            raise BankError(f"--grid: {problem}")
    except (BankError, FileProblemError, VehicleFileError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    if floor != FLOOR:
        print(f"[qcar-synth] bank: floor {floor:g} (the lowest interval's start)", file=sys.stderr)
    args.solver = _check_solver(args.solver)
    try:
        res = design_bank(vehicle, spec.dbar, spec.delay_rate_max, spec.rho, grid, w, floor, args.solver,
                          workers=args.workers, scheduler=args.scheduler, tune=not args.no_tune)
    except CampaignError as exc:
        raise UsageError(str(exc)) from None
    except (BankError, DesignError) as exc:
        print(f"qcar-synth: {exc}", file=sys.stderr)
        return 1
    doc = result_document(res.safe, vehicle, spec, VERIFY_MARGIN, "qcar-synth design --method bank")
    doc["bank"] = bank_table(res)
    if _verified_write(doc, out, "the bank", f"qcar-synth design --method bank: {len(res.members)} members + "
                       f"the safe member (gamma {res.safe.gamma:.6g} over [{floor:g}, 1])") is None:
        return 1
    print(f"safe member: gamma = {res.safe.gamma:.4f} over m_a in [{floor:g}, 1] ({res.safe.seconds:.1f} s)")
    for k, m in enumerate(res.members):
        tuned = "" if m.train_score is None else f", +{m.added_damping:g} N s/m, force weight {m.force_weight:g}/kN"
        print(f"member {k}: m_a in [{m.lo:g}, {m.hi:g}], reach [{m.reach[0]:g}, {m.reach[1]:g}], "
              f"gamma {m.analysis.gamma:.4g}, K = [" + ", ".join(f"{x: .4e}" for x in m.K[0]) + f"]{tuned}")
    print(f"design time {res.seconds:.1f} s; wrote {out}")
    return 0


def cmd_design(args: argparse.Namespace) -> int:
    if args.method == "vehicle":
        from synth.vehicle_cli import VehicleUsageError, cmd_design_vehicle

        if args.corner is not None:
            raise UsageError("--corner: a vehicle law covers the four corners; leave --corner out")
        try:
            return cmd_design_vehicle(args, parse_delay)
        except VehicleUsageError as exc:
            raise UsageError(str(exc)) from None
    if args.method == "bank":
        return cmd_bank(args)
    if (args.grid is not None or args.bank_weights is not None or args.workers is not None or args.scheduler
            or args.no_tune):
        raise UsageError("--grid, --bank-weights, --workers, --scheduler and --no-tune: only for --method bank")
    spec = _spec_from_args(args)
    if args.method in ("skyhook", "lqr"):
        return cmd_baseline(args, spec)
    if args.c is not None:
        raise UsageError("--c: only for --method skyhook")
    args.solver = _check_solver(args.solver)
    from synth.design import GAMMA_SLACK, DesignError, design
    from synth.document import result_document

    try:
        out = writable_output(args.output, "-o")  # before a design that takes a minute
        if args.report_html:
            writable_output(args.report_html, "--report-html")
            import importlib.util

            if importlib.util.find_spec("matplotlib") is None:
                raise FileProblemError("--report-html: the report needs matplotlib: pip install 'qcar[report]'")
    except (FileProblemError, ImportError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    try:
        vehicle = design_vehicle(args)
    except VehicleFileError as exc:
        raise UsageError(str(exc)) from None
    slack = GAMMA_SLACK if args.slack is None else args.slack
    sched = None
    try:
        if spec.variant == "scheduled":
            from synth.scheduled import design_fields, design_scheduled, fallback_table

            sched = design_scheduled(vehicle, spec, _mass_rate(args), solver=args.solver, slack=slack)
            res = sched.scheduled
        else:
            res = design(vehicle, spec, solver=args.solver, slack=slack)
    except DesignError as exc:
        print(f"qcar-synth: {exc}", file=sys.stderr)
        return 1
    doc = result_document(res, vehicle, spec, VERIFY_MARGIN, "qcar-synth design")
    if sched is not None:
        doc["design"].update(design_fields(sched))
        doc["design"]["variant"] = "scheduled"
        doc["fallback"] = fallback_table(sched.fallback)
    rep = _verified_write(doc, out, "solver result",
                          f"qcar-synth design --method {spec.method} ({spec.variant}); gamma = {res.gamma:.6g}")
    if rep is None:
        return 1
    K = np.asarray(res.K)
    print(f"gamma = {res.gamma:.4f} (phase-1 optimum {res.gamma_min:.4f}); solver {res.solver} ({res.status}), "
          f"{res.seconds:.1f} s; LMI margin {res.margin:.2e}")
    for j in range(4):
        print(f"K{j + 1} = [" + ", ".join(f"{x: .5e}" for x in K[j]) + "]")
    note = equal_rules_note(K)
    if note:
        print(note)
    if sched is not None:
        spread = float(np.max(np.abs(K - K.mean(axis=0)))) / (float(np.max(np.abs(K))) or 1.0)
        print(f"scheduled: delta = {sched.delta:.4g}; gamma {sched.scheduled.gamma:.4f} against "
              f"{sched.fallback.gamma:.4f} for one common gain ({(sched.gain_ratio - 1) * 100:+.1f} %); "
              f"the rule gains differ by up to {spread * 100:.1f} % of the largest entry")
        print("fallback K = [" + ", ".join(f"{x: .5e}" for x in sched.fallback.K[0]) + "] (used when the masses "
              "go stale; certified over the whole premise range)")
    print(f"wrote {out}")
    if args.report_html:
        from synth.report import build

        build(load_gains(out), Path(args.report_html))
        print(f"wrote {args.report_html}")
    if args.report:
        report = {"gamma": res.gamma, "gamma_min": res.gamma_min, "solver": res.solver, "status": res.status,
                  "seconds": res.seconds, "margin": res.margin, "gains": K.tolist(),
                  "families": [f.__dict__ for f in rep.families], "closed_loop": rep.closed_loop}
        Path(args.report).write_text(json.dumps(report, indent=2))
        print(f"wrote {args.report}")
    return 0


def cmd_verify(args: argparse.Namespace) -> int:
    from synth.vehicle_cli import cmd_verify_vehicle, is_vehicle_path

    if is_vehicle_path(args.gains):
        return cmd_verify_vehicle(args.gains, args.json)
    g = _load(args.gains, check_hash=False)
    try:
        rep = verify(g, args.margin)
    except CertificateError as exc:
        print(f"FAIL  {args.gains}: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps({"families": [f.__dict__ | {"passed": f.passed(args.margin)} for f in rep.families],
                          "closed_loop": rep.closed_loop, "gamma": rep.gamma, "hash_ok": rep.hash_ok,
                          "certified": "certificate" in g.raw}, indent=2))
    else:
        if "certificate" not in g.raw:
            print(f"{args.gains}: no certificate (uncertified gains); closed-loop checks only")
        _print_report(rep, args.margin)
    bad = rep.failures(args.margin)
    if bad:
        print(f"qcar-synth verify: {args.gains}: LMI {bad[0].name} fails: max eig {bad[0].max_eig:.3e} >= "
              f"-{args.margin:g} at {bad[0].worst}", file=sys.stderr)
        return 1
    if not rep.closed_loop.get("stable_zero_delay", True):
        print(f"qcar-synth verify: {args.gains}: closed loop unstable at zero delay", file=sys.stderr)
        return 1
    if not rep.hash_ok:  # whatever the LMIs say, qcar-ctrl refuses such a file: verify must not pass it
        print(f"qcar-synth verify: {args.gains}: content_hash does not match the content (edited after it was "
              "written); qcar-ctrl refuses it", file=sys.stderr)
        return 1
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    """``sweep``: the design envelope as a campaign (see its --help)."""
    from qcar_rt.campaign import CampaignError

    try:
        dbars = [parse_delay(x) for x in args.dbar.split(",") if x]
        faults = [parse_fault(x) for x in args.fault.split(",") if x]
        m_as = tuple(float(x) for x in args.m_a.split(",") if x)
        vehicle = load_vehicle(args.vehicle)
    except (ValueError, VehicleFileError) as exc:
        raise UsageError(str(exc)) from None
    if not dbars or not faults or any(not 0 < m <= 1 for m in m_as):
        raise UsageError("--dbar and --fault need at least one value each; --m-a values must be in (0, 1]")
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers: must be at least 1, got {args.workers}")
    for d in dbars:
        for lo, hi in faults:
            try:
                Spec("reliable", d, args.delay_rate_max, lo, hi, args.rho).check()
            except ValueError as exc:
                raise UsageError(str(exc)) from None
    out: dict[str, Any] = {"points": [], "margins": None}
    if not args.no_design:
        args.solver = _check_solver(args.solver)
        from qcar_rt import campaign
        from synth.sweep import figures, tasks, write_csv

        try:
            folder = writable_folder(args.out, "--out")
        except FileProblemError as exc:
            raise UsageError(str(exc)) from None
        ts = tasks(vehicle, dbars, faults, args.delay_rate_max, args.rho, args.solver, m_as)
        try:
            points = campaign.run(ts, workers=args.workers, scheduler=args.scheduler, store=folder / "points.jsonl",
                                  what="qcar-synth sweep")
        except CampaignError as exc:
            raise UsageError(str(exc)) from None
        out["points"] = points
        write_csv(points, folder / "points.csv")
        import importlib.util

        if importlib.util.find_spec("matplotlib") is not None:
            figures(points, folder)
        out["out"] = str(folder)
    if args.margins:
        from qcar_model.vertices import vertices
        from synth.report import delay_margin

        g = _load(args.margins, check_hash=False)
        K = np.asarray(g.gains, dtype=float)
        out["margins"] = {"gains": args.margins, "rows": [
            {"m_a": m, "delay_margin_ms": 1e3 * min(delay_margin(p.A, p.B, K[i:i + 1], m)
                                                   for i, p in enumerate(vertices(g.vehicle)))} for m in m_as]}
    if args.json:
        print(json.dumps(out))
        return 0

    def fmt(x: float | None) -> str:
        return "no certificate found (infeasible or the solver failed)" if x is None else f"{x:.4f}"

    for r in out["points"]:
        ride = "" if r["rms_healthy"] is None else (f"; ride (H2 / passive) {r['rms_healthy']:.3f} healthy, "
                                                     f"{r['rms_faulty']:.3f} at m_a = {r['fault_min']:g}")
        print(f"d-bar {r['dbar_ms']:6.1f} ms, m_a in [{r['fault_min']:g}, {r['fault_max']:g}]: gamma "
              f"{fmt(r['gamma'])}{ride}")
    if out["points"]:
        print(f"outputs: {out['out']}/points.csv, points.jsonl (resumable), sweep-*.png")
    if out["margins"]:
        for r in out["margins"]["rows"]:
            print(f"{args.margins}: m_a = {r['m_a']:g}: constant-delay margin {r['delay_margin_ms']:.1f} ms "
                  "(the least over the four vertices)")
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from synth.report import DesignReportError, build

    g = _load(args.gains, check_hash=False)
    try:
        out = writable_output(args.html, "--html")
        pngs = build(g, Path(out))
    except (FileProblemError, DesignReportError) as exc:
        raise UsageError(str(exc)) from None
    print(f"wrote {out} ({len(pngs)} figures)")
    return 0


def _analysed(g: GainsFile, forms: list[str], solver: str) -> dict[str, dict[str, Any]]:
    """Each form's certified gamma of ``g``'s gains, every solution re-checked in numpy."""
    from synth.design import DesignError, analyse

    spec = spec_of(g)
    rows: dict[str, dict[str, Any]] = {}
    for form in forms:
        try:
            r = analyse(g.vehicle, spec, g.gains, form=form, solver=solver)
        except DesignError as exc:
            rows[form] = {"gamma": None, "error": str(exc)}
            continue
        # the solver's word is not a certificate: every LMI family again, in numpy, at its solution
        bad = [f for f in lmi_families(g, r.certificate) if not f.passed(VERIFY_MARGIN)]
        if bad:
            rows[form] = {"gamma": None, "status": r.status, "solver": r.solver,
                          "error": f"not certified: the solver said '{r.status}' (gamma {r.gamma:.4g}), but the numpy "
                                   f"re-check fails in {bad[0].name} (max eig {bad[0].max_eig:.3e} at {bad[0].worst})"}
            continue
        rows[form] = {"gamma": r.gamma, "solver": r.solver, "status": r.status, "seconds": r.seconds,
                      "rechecked": True}
    return rows


def cmd_analyse(args: argparse.Namespace) -> int:
    g = _load(args.gains, check_hash=False)
    args.solver = _check_solver(args.solver)
    from synth.verify import member_view

    if args.member is not None and not g.bank:
        raise UsageError(f"--member: {args.gains} is not a design bank")
    picked: list[int] = []
    if g.bank:
        if args.member in (None, "all"):
            picked = list(range(len(g.bank)))
        else:
            try:
                picked = [int(args.member)]
            except ValueError:
                raise UsageError(f"--member: expected an index or 'all', got {args.member!r}") from None
            if not 0 <= picked[0] < len(g.bank):
                raise UsageError(f"--member: {picked[0]} is not one of the bank's 0..{len(g.bank) - 1}")
    forms = ["theorem1", "design"] if args.form == "both" else [args.form]
    rows = _analysed(g, forms, args.solver)
    members = []
    for k in picked:  # each member over its own interval: Theorem 1 with its gain fixed
        m = g.bank[k]
        if not args.json:
            print(f"[qcar-synth] member {k} [{m.lo:g}, {m.hi:g}] ...", file=sys.stderr, flush=True)
        r = _analysed(member_view(g, k), ["theorem1"], args.solver)["theorem1"]
        members.append({"member": k, "lo": m.lo, "hi": m.hi, "stored_gamma": m.gamma, **r})
    if args.json:
        print(json.dumps({"gains": args.gains, "method": spec_of(g).method, "claimed_gamma": g.design.gamma,
                          "certified": rows, **({"members": members} if g.bank else {})}, indent=2))
    else:
        label = {"theorem1": "Theorem 1 / Corollary 1 (analysis LMIs)", "design": "design LMIs with gains fixed"}
        for form, row in rows.items():
            if row["gamma"] is None:
                print(f"{label[form]:42s}: no certificate ({row['error']})")
            else:
                print(f"{label[form]:42s}: gamma = {row['gamma']:.4f}  ({row['solver']}, {row['status']}; "
                      "re-checked in numpy)")
        if g.design.gamma is not None:
            print(f"{'gamma stated in the file':42s}: {g.design.gamma:.4f}")
        for r in members:
            what = f"bank member {r['member']}, m_a in [{r['lo']:g}, {r['hi']:g}]"
            stored = "" if r["stored_gamma"] is None else f"; the file states {r['stored_gamma']:.4f}"
            print(f"{what:42s}: " + (f"no certificate ({r['error']})" if r["gamma"] is None else
                                     f"Theorem 1 gamma = {r['gamma']:.4f} (re-checked in numpy{stored})"))
    ok = all(r["gamma"] is not None for r in rows.values()) and all(r["gamma"] is not None for r in members)
    return 0 if ok else 1


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        cmds = {"design": cmd_design, "verify": cmd_verify, "analyse": cmd_analyse, "report": cmd_report,
                "sweep": cmd_sweep}
        return cmds[args.cmd](args)
    except UsageError as exc:
        print(f"qcar-synth: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
