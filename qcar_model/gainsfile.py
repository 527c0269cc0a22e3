"""The gains file (TOML): written by ``qcar-synth``, read by ``qcar-ctrl``.

Layout (format_version 2)::

    format_version = 2
    content_hash = "sha256:<hex>"     # over the canonical JSON of everything else
    gains = [[k11, k12, k13, k14], ...]  # 4 rows, rule order h1 = M1N1 .. h4 = M2N2; N/m, N/m, Ns/m, Ns/m
    [design]   method, variant, gamma, dbar_s, delay_rate_max, fault_min, fault_max, rho, certified, note
    [premise]  ms_min, ms_max, mu_min, mu_max (kg)
    [vehicle]  ks, kt, cs, ct, zmax, g, name
    [solver]   name, status, seconds, versions
    [verification]  margins found at the solution
    [certificate]   LMI variables (synth.certificate), absent for uncertified gains
    [baseline]      the parameters of a skyhook or LQR baseline (method "skyhook" / "lqr")
    [bank]          a design bank (``qcar-synth design --method bank``): floor, weights and
                    ``members``, one inline table per member (lo, hi, gain, reach_lo, reach_hi,
                    cost, gamma, certified, certificate; the tuning's force_weight,
                    added_damping, train_score); the file's own gains are the bank's
                    safe member (Theorem 2 over [floor, 1]). Files without it read as before.

Version 1 named the delay-rate bound ``mu`` (as the paper does, and as the unsprung
mass is named); version 2 calls it ``delay_rate_max``. Both are read; only version 2
is written. The content hash covers the file as written, so a version 1 file keeps
its hash.

The reader refuses a malformed file with one line naming the field (:class:`GainsFileError`).
This module imports nothing heavy: the controller uses it at start-up.
"""

from __future__ import annotations

import hashlib
import json
import math
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from qcar_model.vehicle import Vehicle, VehicleFileError, vehicle_from_tables
from qcar_rt.fields import Fields, Range
from qcar_rt.files import FileProblemError, read_toml

FORMAT_VERSION = 2
#: Versions this reader accepts, and the [design] key of the delay-rate bound in each.
READ_VERSIONS = {1: "mu", 2: "delay_rate_max"}
#: LMI designs, then the baselines (state feedback not designed by an LMI: never certified by qcar-synth design).
METHODS = ("standard", "reliable", "skyhook", "lqr")
VARIANTS = ("base", "s0", "fuzzy-lyapunov", "scheduled")
#: Rule gains this close (relative to the largest entry) are one gain: stale masses then change nothing.
EQUAL_GAINS_RTOL = 1e-9
#: Largest delay bound a gains file may state (s): 1 s is far beyond any actuator (the paper's is 10 ms).
DBAR_MAX_S = 1.0
_SHARE = Range(0.0, 1.0, doc="actuator effectiveness m_a the design covers")
#: The documented range of every numeric field of a gains file's [design] (its [vehicle] and [premise]: VEHICLE_RANGES;
#: the gains themselves and the [certificate]'s matrices: any finite number).
GAINS_RANGES: dict[str, Range] = {
    "design.gamma": Range(0.0, None, lo_open=True, doc="H-infinity level gamma"),
    "design.dbar_s": Range(0.0, DBAR_MAX_S, lo_open=True, unit="s", doc="delay bound d-bar"),
    "design.delay_rate_max": Range(0.0, 1.0, hi_open=True, doc="delay-rate bound mu of d'(t) <= mu (format 2)"),
    "design.mu": Range(0.0, 1.0, hi_open=True, doc="the same, as format 1 names it"),
    "design.fault_min": _SHARE,
    "design.fault_max": _SHARE,
    "design.rho": Range(0.0, None, lo_open=True, doc="the design's weighting rho"),
    "design.mismatch": Range(0.0, 1.0, hi_open=True,
                             doc="scheduled: bound delta on |h_j(t - d) - h_j(t)| the gains are certified for"),
    "design.mass_rate_ms": Range(0.0, None, unit="kg/s", doc="scheduled: sprung-mass rate bound behind delta"),
    "design.mass_rate_mu": Range(0.0, None, unit="kg/s", doc="scheduled: unsprung-mass rate bound behind delta"),
    "design.premise_age_s": Range(0.0, DBAR_MAX_S, unit="s",
                                  doc="scheduled: oldest masses the controller uses, added to dbar for delta"),
    "fallback.gamma": Range(0.0, None, lo_open=True, doc="H-infinity level of the fallback gain"),
    "bank.floor": Range(0.0, 1.0, lo_open=True, doc="bank: the lowest m_a the bank (and its safe member) covers"),
    "bank.seconds": Range(0.0, None, unit="s", doc="bank: design time"),
    "bank.members.lo": _SHARE,
    "bank.members.hi": _SHARE,
    "bank.members.reach_lo": Range(0.0, 1.0, doc="bank: lowest m_a the member's delayed loop is stable at"),
    "bank.members.reach_hi": Range(0.0, 1.0, doc="bank: highest m_a the member's delayed loop is stable at"),
    "bank.members.cost": Range(0.0, None, doc="bank: the member's H2 cost bound (scaled units)"),
    "bank.members.gamma": Range(0.0, None, lo_open=True, doc="bank: the member's Theorem 1 gamma on its interval"),
    "bank.members.force_weight": Range(0.0, None, doc="bank: the force weight of the member's H2 design, per kN"),
    "bank.members.added_damping": Range(0.0, None, unit="N s/m", doc="bank: body damping the tuning added"),
    "bank.members.train_score": Range(0.0, None, lo_open=True,
                                      doc="bank: the tuned member's RMS accel / passive on the training roads"),
}
#: Most members a bank may have (the CTRL_HEALTH frame carries the index in 4 bits; 15 means none).
BANK_MAX_MEMBERS = 15


class GainsFileError(ValueError):
    """A gains file is malformed; the message names the file and the field."""


@dataclass(frozen=True)
class Design:
    method: str
    variant: str
    gamma: float | None
    dbar_s: float
    delay_rate_max: float  # the paper's mu: |d'(t)| <= delay_rate_max
    fault_min: float
    fault_max: float
    rho: float
    certified: bool
    mismatch: float = 0.0  # scheduled: delta
    mass_rate_ms: float | None = None  # kg/s, scheduled
    mass_rate_mu: float | None = None
    premise_age_s: float | None = None


@dataclass(frozen=True)
class Fallback:
    """The one gain used when the masses are unknown (MASS stale): certified over the whole premise range."""

    gain: NDArray[np.float64]  # 1 x 4
    gamma: float | None
    certified: bool
    source: str  # "[fallback]" (its own table and certificate) or "rules" (K_1: certified by an all-pairs
    # certificate, which holds each pair (A_i, K_1) alone, or the one gain of equal rule gains)


@dataclass(frozen=True)
class BankMember:
    """One member of a design bank: the gain for m_a in [lo, hi] and the range its loop is stable over."""

    lo: float
    hi: float
    gain: NDArray[np.float64]  # 1 x 4
    reach_lo: float
    reach_hi: float
    gamma: float | None
    certified: bool


@dataclass(frozen=True)
class GainsFile:
    path: str
    gains: NDArray[np.float64]  # 4 x 4
    design: Design
    vehicle: Vehicle
    content_hash: str
    hash_ok: bool
    raw: dict[str, Any]
    fallback: Fallback | None = None
    bank: tuple[BankMember, ...] = ()

    @property
    def hash32(self) -> int:
        """First 32 bits of the content hash (carried in the CTRL_INFO frame)."""
        return int(self.content_hash.split(":", 1)[1][:8], 16)


def canonical_hash(data: Mapping[str, Any]) -> str:
    """sha256 over the canonical JSON of ``data`` without its ``content_hash``."""
    body = {k: v for k, v in data.items() if k != "content_hash"}
    text = json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return "sha256:" + hashlib.sha256(text.encode()).hexdigest()


def parse_gains(data: dict[str, Any], source: str, check_hash: bool = True) -> GainsFile:
    """Validate a parsed gains file. ``check_hash=False`` only reports a hash mismatch in ``hash_ok``."""
    if data.get("kind") == "vehicle":
        raise GainsFileError(f"{source}: kind: a vehicle law for four corners, not one corner's gains: give it to "
                             "qcar-ctrl as --vehicle-law with --corner, and the corner's own design as --gains")
    if "format_version" not in data:
        raise GainsFileError(f"{source}: format_version: missing")
    version = data["format_version"]
    if isinstance(version, bool) or version not in READ_VERSIONS:
        raise GainsFileError(f"{source}: format_version: unknown version {version!r} "
                             f"(this qcar reads {', '.join(map(str, READ_VERSIONS))})")
    if "gains" not in data:
        raise GainsFileError(f"{source}: gains: missing")
    rows = data["gains"]
    if not (isinstance(rows, list) and len(rows) == 4 and all(isinstance(r, list) and len(r) == 4 for r in rows)):
        raise GainsFileError(f"{source}: gains: must be 4 rows of 4 numbers (rule order h1..h4)")
    for i, r in enumerate(rows):
        for k, x in enumerate(r):
            if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
                raise GainsFileError(f"{source}: gains[{i}][{k}]: must be a finite number, got {x!r}")
    K = np.array(rows, dtype=float)
    d = Fields(data, "", source, GainsFileError, GAINS_RANGES).table("design")
    certified = d.flag("certified")
    gamma = d.opt("gamma")
    if certified and gamma is None:
        raise d.err("gamma", "a certified design needs gamma")
    design = Design(
        method=d.str_("method", choices=METHODS),
        variant=d.str_("variant", "base", choices=VARIANTS),
        gamma=gamma,
        dbar_s=d.num("dbar_s"),
        delay_rate_max=d.num(READ_VERSIONS[version]),
        fault_min=d.num("fault_min"),
        fault_max=d.num("fault_max"),
        rho=d.num("rho"),
        certified=certified,
        mismatch=d.num("mismatch", 0.0),
        mass_rate_ms=d.opt("mass_rate_ms"),
        mass_rate_mu=d.opt("mass_rate_mu"),
        premise_age_s=d.opt("premise_age_s"),
    )
    if design.mismatch and design.variant != "scheduled":
        raise d.err("mismatch", f"only a 'scheduled' design has a mismatch bound (variant is {design.variant!r})")
    if design.fault_min > design.fault_max:
        raise d.err("fault_min", f"must be <= fault_max ({design.fault_max:g}), got {design.fault_min!r}")
    try:
        vehicle = vehicle_from_tables(data, source)
    except VehicleFileError as exc:
        raise GainsFileError(str(exc)) from None
    ch = data.get("content_hash")
    if not isinstance(ch, str) or not ch.startswith("sha256:") or len(ch) != 71:
        raise GainsFileError(f"{source}: content_hash: missing or not 'sha256:<64 hex>'")
    ok = canonical_hash(data) == ch
    if check_hash and not ok:
        raise GainsFileError(f"{source}: content_hash: does not match the content (file edited after it was written?)")
    return GainsFile(source, K, design, vehicle, ch, ok, data, _fallback(data, source, K, design),
                     _bank(data, source, design))


def _gain_row(v: Any) -> NDArray[np.float64] | None:
    if isinstance(v, list) and len(v) == 4 and all(not isinstance(x, bool) and isinstance(x, (int, float))
                                                  and math.isfinite(x) for x in v):
        return np.array([v], dtype=float)
    return None


def _bank(data: dict[str, Any], source: str, design: Design) -> tuple[BankMember, ...]:
    """The [bank] table's members in order of their intervals (checked: ranges, order, overlap, cover)."""
    if "bank" not in data:
        return ()
    b = Fields(data, "", source, GainsFileError, GAINS_RANGES).table("bank")
    b.unknown(("floor", "weights", "seconds", "members"))
    floor = b.num("floor")
    b.opt("seconds")  # informative, range-checked
    if abs(design.fault_min - floor) > 1e-9 or abs(design.fault_max - 1.0) > 1e-9:
        raise b.err("floor", f"the safe member (the file's design) must cover [{floor:g}, 1], it covers "
                             f"[{design.fault_min:g}, {design.fault_max:g}]")
    rows = data["bank"].get("members")
    if not isinstance(rows, list) or not 1 <= len(rows) <= BANK_MAX_MEMBERS:
        raise b.err("members", f"must be a list of 1 to {BANK_MAX_MEMBERS} member tables")
    out: list[BankMember] = []
    for k, row in enumerate(rows):
        if not isinstance(row, dict):
            raise b.err(f"members[{k}]", "must be a table")
        f = Fields(row, f"bank.members[{k}]", source, GainsFileError,
                   {f"bank.members[{k}].{n.split('.')[-1]}": r for n, r in GAINS_RANGES.items()
                    if n.startswith("bank.members.")})
        f.unknown(("lo", "hi", "gain", "reach_lo", "reach_hi", "cost", "gamma", "certified", "certificate",
                   "force_weight", "added_damping", "train_score"))
        lo, hi = f.num("lo"), f.num("hi")
        gain = _gain_row(row.get("gain"))
        if gain is None:
            raise f.err("gain", "must be 4 finite numbers (u = K x)")
        ra, rb = f.num("reach_lo"), f.num("reach_hi")
        if not lo < hi:
            raise f.err("lo", f"must be below hi ({hi:g}), got {lo!r}")
        if not (ra <= lo and rb >= hi):
            raise f.err("reach_lo", f"the reach [{ra:g}, {rb:g}] must contain the interval [{lo:g}, {hi:g}]")
        certified = f.flag("certified", False)
        gamma = f.opt("gamma")
        for name in ("cost", "force_weight", "added_damping", "train_score"):
            f.opt(name)  # informative, range-checked
        if certified and (gamma is None or "certificate" not in row):
            raise f.err("certified", "a certified member needs gamma and a certificate")
        if out:
            prev = out[-1]
            if not prev.lo < lo < prev.hi < hi:
                raise f.err("lo", f"[{lo:g}, {hi:g}] must start inside the previous member's "
                                  f"[{prev.lo:g}, {prev.hi:g}] and end above it (ordered, overlapping)")
        out.append(BankMember(lo, hi, gain, ra, rb, gamma, certified))
    if abs(out[0].lo - floor) > 1e-9 or abs(out[-1].hi - 1.0) > 1e-9:
        raise b.err("members", f"the intervals cover [{out[0].lo:g}, {out[-1].hi:g}], not [{floor:g}, 1]")
    return tuple(out)


def _fallback(data: dict[str, Any], source: str, K: NDArray[np.float64], design: Design) -> Fallback | None:
    """The file's [fallback] table; else its rule gains when they are one gain; else None."""
    if "fallback" in data:
        f = Fields(data, "", source, GainsFileError, GAINS_RANGES).table("fallback")
        f.unknown(("gain", "gamma", "certified", "certificate"))
        row = data["fallback"].get("gain")
        if not (isinstance(row, list) and len(row) == 4
                and all(not isinstance(x, bool) and isinstance(x, (int, float)) and math.isfinite(x) for x in row)):
            raise f.err("gain", "must be 4 finite numbers (u = K x)")
        gain = np.array([row], dtype=float)
        certified = f.flag("certified", False)
        gamma = f.opt("gamma")
        if certified and (gamma is None or "certificate" not in data["fallback"]):
            raise f.err("certified", "a certified fallback needs gamma and a [fallback.certificate] table")
        return Fallback(gain, gamma, certified, "[fallback]")
    if design.certified and design.variant != "scheduled":
        # an all-pairs certificate holds every pair (A_i, K_j) alone: with K_1 in every rule each pair is
        # (i, 1), so K_1 is one gain certified over the whole premise range at the file's gamma
        return Fallback(K[0:1, :].copy(), design.gamma, True, "rules")
    scale = float(np.max(np.abs(K))) or 1.0
    if float(np.max(np.abs(K - K[0:1, :]))) <= EQUAL_GAINS_RTOL * scale:  # one gain: stale masses change nothing
        return Fallback(K[0:1, :].copy(), design.gamma, design.certified, "rules")
    return None


def load_gains(path: str | Path, check_hash: bool = True) -> GainsFile:
    """Read and validate a gains file (see module docs)."""
    p = Path(path)
    try:
        data = read_toml(p, "gains file")
    except FileProblemError as exc:
        raise GainsFileError(str(exc)) from None
    return parse_gains(data, str(p), check_hash)


# --- writing (a small TOML emitter for this file's shapes) -------------------------------------------

def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValueError(f"cannot write non-finite value {v!r}")
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {type(v).__name__}")


def dumps(data: Mapping[str, Any], header: str = "") -> str:
    """TOML text: top-level scalars and arrays first, then one [table] per dict (nested dicts inline)."""
    lines = [f"# {h}" if h else "#" for h in header.splitlines()] if header else []
    tables = {k: v for k, v in data.items() if isinstance(v, dict)}
    for k, v in data.items():
        if k not in tables:
            lines.append(f"{k} = {_value(v)}")
    for name, table in tables.items():
        lines.append("")
        lines.append(f"[{name}]")
        for k, v in table.items():
            if v is None:
                continue
            lines.append(f"{k} = {_value(v)}")
    return "\n".join(lines) + "\n"


def with_hash(data: dict[str, Any]) -> dict[str, Any]:
    """``data`` with ``format_version`` and ``content_hash`` first, the hash filled in."""
    clean = json.loads(json.dumps(data, allow_nan=False))  # tuples -> lists, None dropped below
    clean = {k: ({kk: vv for kk, vv in v.items() if vv is not None} if isinstance(v, dict) else v)
             for k, v in clean.items()}
    out = {"format_version": FORMAT_VERSION, "content_hash": ""}
    out.update({k: v for k, v in clean.items() if k not in out})
    out["content_hash"] = canonical_hash(out)
    return out


def write_gains(path: str | Path, data: dict[str, Any], header: str = "",
                parse: Callable[[dict[str, Any], str, bool], object] | None = None) -> None:
    """Write atomically (temp file + rename): a failed write never leaves half a file. ``parse`` is the reader
    the text must pass first (default :func:`parse_gains`; a vehicle law's is its own)."""
    p = Path(path)
    text = dumps(with_hash(data), header)
    (parse or parse_gains)(tomllib.loads(text), str(p), True)  # never write what we cannot read back
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(p)
