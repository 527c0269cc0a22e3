"""The vehicle gains file (TOML): one 4 x 16 law on the four STATE frames, written by ``qcar-synth design
--method vehicle``.

Layout (``kind = "vehicle"``, format_version 2)::

    format_version = 2
    kind = "vehicle"
    content_hash = "sha256:<hex>"       # as the quarter car's (qcar_model.gainsfile.canonical_hash)
    gain = [[...16...], x4]            # rows: the commands of FL, FR, RL, RR; columns: the STATE frames of
                                       # FL, FR, RL, RR side by side, each [x1, x2, x3, x4] (N/m, N/m, Ns/m, Ns/m)
    [design]   method = "vehicle", certified, gamma, dbar_s, fault_min, payload_spread, lag_tau_s,
               pade_delay_s, speed_mps, weights (the cost's), note
    [vehicle] [front] [rear] [premise]  the full vehicle, as its TOML
    [figures]  the design model's H2 ratios to passive (heave, pitch, roll, stroke, tyre)
    [fallback] gain (4 x 16, block diagonal: each corner on its own STATE), gamma, fault_min (0: a
               stopped controller's corner is covered), weights, figures, certificate: what a
               controller runs when another corner or its controller is not current
    [solver]   name, seconds, design_seconds
    [certificate]  P, lambda, gamma, scale_x, scale_q, scale_d (synth.vehicle_certificate)

Every controller of the vehicle takes the same file and runs the row of its corner. The
quarter car's reader (:func:`qcar_model.gainsfile.load_gains`) refuses this kind by name.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from qcar_model.fullcar import CORNER_BLOCKS, FullVehicle, full_vehicle_from_tables
from qcar_model.gainsfile import FORMAT_VERSION, GainsFileError, canonical_hash, write_gains
from qcar_model.vehicle import VehicleFileError
from qcar_rt.files import FileProblemError, read_toml

KIND = "vehicle"


@dataclass(frozen=True)
class VehicleFallback:
    """The decentralised law a controller falls back to: row ``c`` acts on corner ``c``'s own STATE only."""

    K: NDArray[np.float64]  # (4, 16), block diagonal
    gamma: float
    fault_min: float
    certificate: dict[str, Any]


@dataclass(frozen=True)
class VehicleGains:
    path: str
    K: NDArray[np.float64]  # (4, 16)
    vehicle: FullVehicle
    certified: bool
    gamma: float | None
    dbar_s: float
    fault_min: float
    payload_spread: float
    lag_tau_s: float
    content_hash: str
    hash_ok: bool
    raw: dict[str, Any]
    fallback: VehicleFallback | None = None


def full_vehicle_tables(car: FullVehicle) -> dict[str, Any]:
    """The ``[vehicle]``, ``[front]``, ``[rear]`` and ``[premise]`` tables of ``car`` (its TOML's layout)."""
    axle = ("mu", "ks", "cs", "kt", "ct")
    return {
        "vehicle": {"name": car.name, "ms": car.ms, "ix": car.ix, "iy": car.iy, "a": car.a, "b": car.b,
                    "track_front": car.track_front, "track_rear": car.track_rear, "zmax": car.zmax, "g": car.g},
        "front": {k: getattr(car.front, k) for k in axle},
        "rear": {k: getattr(car.rear, k) for k in axle},
        "premise": {"sprung_spread": car.sprung_spread, "unsprung_spread": car.unsprung_spread},
    }


def _num(table: dict[str, Any], key: str, source: str, lo: float, hi: float, where: str = "design") -> float:
    v = table.get(key)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not lo <= v <= hi:
        raise GainsFileError(f"{source}: {where}.{key}: must be a number in [{lo:g}, {hi:g}], got {v!r}")
    return float(v)


def _gain(rows: Any, source: str, where: str) -> NDArray[np.float64]:
    if not (isinstance(rows, list) and len(rows) == 4 and all(isinstance(r, list) and len(r) == 16 for r in rows)):
        raise GainsFileError(f"{source}: {where}: must be 4 rows (FL, FR, RL, RR) of 16 numbers (the four STATE "
                             "frames)")
    for i, r in enumerate(rows):
        for k, x in enumerate(r):
            if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
                raise GainsFileError(f"{source}: {where}[{i}][{k}]: must be a finite number, got {x!r}")
    return np.array(rows, dtype=float)


def _fallback(data: dict[str, Any], source: str) -> VehicleFallback | None:
    fb = data.get("fallback")
    if fb is None:
        return None
    if not isinstance(fb, dict):
        raise GainsFileError(f"{source}: fallback: must be a table")
    K = _gain(fb.get("gain"), source, "fallback.gain")
    off = K * (1 - CORNER_BLOCKS)
    if np.any(off != 0):
        i, k = (int(v) for v in np.argwhere(off != 0)[0])
        raise GainsFileError(f"{source}: fallback.gain[{i}][{k}]: must be 0 (a corner's fallback acts on its own "
                             "STATE only)")
    cert = fb.get("certificate")
    if not isinstance(cert, dict):
        raise GainsFileError(f"{source}: fallback.certificate: missing table")
    return VehicleFallback(K, _num(fb, "gamma", source, 0.0, math.inf, "fallback"),
                           _num(fb, "fault_min", source, 0.0, 1.0, "fallback"), cert)


def parse_vehicle_gains(data: dict[str, Any], source: str, check_hash: bool = True) -> VehicleGains:
    """Validate a parsed vehicle gains file; one line naming the field on any problem."""
    if data.get("kind") != KIND:
        raise GainsFileError(f"{source}: kind: a vehicle gains file says kind = \"{KIND}\", got {data.get('kind')!r}")
    if data.get("format_version") != FORMAT_VERSION:
        raise GainsFileError(f"{source}: format_version: must be {FORMAT_VERSION}, got {data.get('format_version')!r}")
    K = _gain(data.get("gain"), source, "gain")
    design = data.get("design")
    if not isinstance(design, dict):
        raise GainsFileError(f"{source}: design: missing table")
    if design.get("method") != KIND:
        raise GainsFileError(f"{source}: design.method: must be \"{KIND}\", got {design.get('method')!r}")
    certified = design.get("certified")
    if not isinstance(certified, bool):
        raise GainsFileError(f"{source}: design.certified: must be true or false")
    gamma = _num(design, "gamma", source, 0.0, math.inf) if certified or "gamma" in design else None
    if certified and "certificate" not in data:
        raise GainsFileError(f"{source}: certificate: a certified design needs its [certificate]")
    try:
        car = full_vehicle_from_tables({k: data.get(k) for k in ("vehicle", "front", "rear", "premise")}, source)
    except VehicleFileError as exc:
        raise GainsFileError(str(exc)) from None
    stated = data.get("content_hash")
    hash_ok = isinstance(stated, str) and stated == canonical_hash(data)
    if check_hash and not hash_ok:
        raise GainsFileError(f"{source}: content_hash: does not match the content (the file was edited after it "
                             "was written; re-run qcar-synth design)")
    fallback = _fallback(data, source)
    return VehicleGains(source, K, car, certified, gamma,
                        _num(design, "dbar_s", source, 0.0, 1.0), _num(design, "fault_min", source, 0.0, 1.0),
                        _num(design, "payload_spread", source, 0.0, 0.5), _num(design, "lag_tau_s", source, 0.0, 1.0),
                        str(stated), hash_ok, data, fallback)


def is_vehicle_file(data: dict[str, Any]) -> bool:
    return data.get("kind") == KIND


def load_vehicle_gains(path: str | Path, check_hash: bool = True) -> VehicleGains:
    try:
        data = read_toml(Path(path), "vehicle gains file")
    except FileProblemError as exc:
        raise GainsFileError(str(exc)) from None
    return parse_vehicle_gains(data, str(path), check_hash)



def write_vehicle_gains(path: str | Path, data: dict[str, Any], header: str = "") -> None:
    """:func:`qcar_model.gainsfile.write_gains` for a vehicle law: read back with this reader before the rename."""
    write_gains(path, data, header, parse=parse_vehicle_gains)
