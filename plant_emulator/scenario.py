"""Scenario files (TOML): road, masses, delay, fault, actuator, duration, seed and rates.

Example (see ``plant_emulator/scenarios/`` for the shipped ones)::

    [scenario]
    name = "iso-c"
    duration = 10.0        # s
    period = 0.001         # bus period of the state frames, s (1 kHz)
    # substeps = 10        # RK4 steps per period (default: >= 10 kHz at any period)
    # MASS and PLANT_STATUS go out at the DBC's periods (GenMsgCycleTime), not the file's
    seed = 0
    # vehicle = "my_car.toml"   (default: the paper's Table I)

    [road]      # kind = sine | bump | iso | csv
    kind = "iso"
    grade = "C"             # ISO 8608 class A..H, or gq = 256e-6 (m^3)
    speed_kmh = 35.0        # or speed = 9.72 (m/s)
    convention = "physical" # or "paper"
    low_cut = 0.011         # spatial cut-off, 1/m (0: none; plant_emulator/roads.py)

    [masses]    # kind = paper | constant | table (file = CSV t, ms, mu)
    kind = "paper"

    [delay]     # kind = paper | constant (d = 0.005 s) | table (file = CSV t, d)
    kind = "paper"

    [fault]     # kind = constant (m_a) | step (t_f, before, after) | piecewise (times, gains)
    #           | ramp (t_start, t_end, before, after: linear, 10 ms steps)
    kind = "constant"       #        | random (lo, hi, hold; scenario seed) | failure (m_a = 0 from t_f)
    m_a = 0.3

    [actuator]  # all optional
    force_limit = 8000.0    # N
    lag_tau = 0.0           # s
    cmd_timeout = 0.02      # s

Relative file names are taken from the scenario file's folder. Every error names
the file and the field.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from plant_emulator.actuator import ActuatorConfig
from plant_emulator.profiles import Delay, DelayTable, Fault, Masses, MassTable, ProfileError
from plant_emulator.roads import (
    ISO_GRADES,
    LOW_CUT_N,
    BumpRoad,
    Road,
    RoadError,
    SineRoad,
    csv_road,
    iso_road,
)
from plant_emulator.sim import AUTO_SUBSTEPS, DEFAULT_PERIOD, Setup
from qcar_model.vehicle import SPRUNG_MASS, UNSPRUNG_MASS, VehicleFileError, load_vehicle, paper_vehicle
from qcar_rt.fields import Fields, Range
from qcar_rt.files import FileProblemError, read_toml
from qcar_rt.timing import RATE_MAX_HZ, RATE_MIN_HZ

#: Longest run a scenario may ask for, s (a week: far beyond any soak, far below what breaks the arithmetic).
MAX_DURATION_S = 7 * 86400.0
#: Most samples a generated (ISO) road may hold for the whole run (~8 bytes each, times and heights).
MAX_ROAD_SAMPLES = 25_000_000
#: Most draws a random fault may make for the whole run (each one a step of the profile).
MAX_FAULT_DRAWS = 1_000_000

_WHEN = Range(0.0, MAX_DURATION_S, unit="s", doc="a time within the longest run")
_SHARE = Range(0.0, 1.0, doc="actuator effectiveness m_a")
#: The documented range of every numeric field of a scenario file (docs/file-ranges.md is generated from it).
SCENARIO_RANGES: dict[str, Range] = {
    "scenario.duration": Range(0.0, MAX_DURATION_S, lo_open=True, unit="s", doc="length of the run (7 days at most)"),
    "scenario.period": Range(1 / RATE_MAX_HZ, 1 / RATE_MIN_HZ, unit="s",
                             doc=f"STATE period: the controller's {RATE_MIN_HZ:g}-{RATE_MAX_HZ:g} Hz"),
    "scenario.substeps": Range(1, 10_000, integer=True, doc="RK4 steps per period (default: >= 10 kHz)"),
    "scenario.seed": Range(0, 2**32 - 1, integer=True, doc="random road and fault draws"),
    "road.height": Range(-1.0, 1.0, unit="m", doc="bump height A (negative: a pothole)"),
    "road.length": Range(0.0, 1000.0, lo_open=True, unit="m", doc="bump length L"),
    "road.low_cut": Range(0.0, 1.0, unit="1/m", doc="ISO road low-frequency cut-off n_c (0: none)"),
    "road.speed": Range(0.0, 100.0, lo_open=True, unit="m/s", doc="vehicle speed"),
    "road.speed_kmh": Range(0.0, 360.0, lo_open=True, unit="km/h", doc="vehicle speed"),
    "road.start": _WHEN,
    "road.gq": Range(0.0, 1.0, lo_open=True, unit="m^3", doc="ISO 8608 roughness Gq(n0) (class H is 0.26)"),
    "road.dt": Range(1e-5, 1.0, unit="s", doc="ISO road sample step"),
    "masses.ms": SPRUNG_MASS,
    "masses.mu": UNSPRUNG_MASS,
    "delay.d": Range(0.0, 1.0, unit="s", doc="actuator delay"),
    "fault.m_a": _SHARE,
    "fault.before": _SHARE,
    "fault.after": _SHARE,
    "fault.gains": _SHARE,
    "fault.lo": _SHARE,
    "fault.hi": _SHARE,
    "fault.t_f": _WHEN,
    "fault.t_start": _WHEN,
    "fault.t_end": _WHEN,
    "fault.times": _WHEN,
    "fault.hold": Range(0.0, MAX_DURATION_S, lo_open=True, unit="s", doc="time between random draws"),
    "actuator.force_limit": Range(0.0, 1e6, lo_open=True, unit="N", doc="|f| limit, counted when it acts"),
    "actuator.lag_tau": Range(0.0, 1.0, unit="s", doc="first-order lag (0: none)"),
    "actuator.cmd_timeout": Range(0.0, 10.0, lo_open=True, unit="s", doc="no valid command this long: force 0"),
}


class ScenarioError(ValueError):
    """A scenario file is invalid; the message names the file and field."""


@dataclass(frozen=True)
class Scenario:
    """A loaded scenario: the physical setup, its seed and where it came from."""

    name: str
    setup: Setup
    seed: int
    source: str


def shipped_scenarios() -> dict[str, Path]:
    """The scenarios shipped with the package, by stem (e.g. ``paper_bump``)."""
    folder = Path(str(resources.files("plant_emulator") / "scenarios"))
    return {p.stem: p for p in sorted(folder.glob("*.toml"))}


def shipped_full_scenarios() -> dict[str, Path]:
    """The full-vehicle scenarios shipped with the package, by stem (e.g. ``full_iso_c``; read by
    :mod:`plant_emulator.fullscenario`)."""
    folder = Path(str(resources.files("plant_emulator") / "scenarios" / "full"))
    return {p.stem: p for p in sorted(folder.glob("*.toml"))}


def path_or_shipped(name_or_path: str, shipped: dict[str, Path]) -> Path | None:
    """``name_or_path`` as a file (one that exists, or any ``.toml`` path), else the shipped file of that stem,
    else None (the caller names what it looked for)."""
    p = Path(name_or_path)
    if p.exists() or p.suffix == ".toml":
        return p
    return shipped.get(name_or_path)


def resolve(name_or_path: str) -> Path:
    """A path, or the stem of a shipped scenario."""
    shipped = shipped_scenarios()
    p = path_or_shipped(name_or_path, shipped)
    if p is None:
        raise ScenarioError(f"{name_or_path}: no such file, and not a shipped scenario ({', '.join(shipped)})")
    return p


def _table(data: dict[str, Any], where: str, src: str) -> Fields:
    return Fields(data, where, src, ScenarioError, SCENARIO_RANGES)


def _read_csv(path: Path, ncols: int, src: str, field: str) -> list[list[float]]:
    try:
        with path.open(newline="") as fh:
            rows = [r for r in csv.reader(fh) if r and not r[0].lstrip().startswith("#")]
    except OSError as exc:
        raise ScenarioError(f"{src}: {field}: cannot read {path}: {exc.strerror}") from None
    out = []
    for i, r in enumerate(rows):
        try:
            out.append([float(c) for c in r[:ncols]])
        except ValueError:
            if i == 0:
                continue  # header
            raise ScenarioError(f"{src}: {field}: {path} row {i + 1} is not {ncols} numbers") from None
        if len(out[-1]) != ncols:
            raise ScenarioError(f"{src}: {field}: {path} row {i + 1} is not {ncols} numbers")
    return out


def _road(t: Fields, base: Path, duration: float, seed: int) -> Road:
    kind = t.str_("kind", choices=("sine", "bump", "iso", "csv"))
    if kind == "sine":
        t.unknown({"kind"})
        return SineRoad()
    speed = t.num("speed", positive=True) if "speed" in t.data else t.num("speed_kmh", 35.0, positive=True) / 3.6
    if kind == "bump":
        t.unknown({"kind", "height", "length", "speed", "speed_kmh", "start"})
        return BumpRoad(t.num("height", 0.05), t.num("length", 6.0, positive=True), speed, t.num("start", 0.0))
    if kind == "iso":
        t.unknown({"kind", "grade", "gq", "speed", "speed_kmh", "convention", "dt", "low_cut"})
        if "gq" in t.data:
            gq = t.num("gq", positive=True)
        else:
            grade = t.str_("grade", choices=tuple(ISO_GRADES))
            gq = ISO_GRADES[grade]
        dt = t.num("dt", 1e-3, positive=True)
        if duration / dt > MAX_ROAD_SAMPLES:
            raise t.err("dt", f"{duration:g} s at {dt:g} s is {duration / dt:.3g} road samples, more than "
                              f"{MAX_ROAD_SAMPLES:.3g}: take a larger dt or a shorter run")
        try:
            return iso_road(gq, speed, duration, [seed], dt=dt,
                            convention=t.str_("convention", "physical", choices=("physical", "paper")),
                            low_cut=t.num("low_cut", LOW_CUT_N))
        except RoadError as exc:
            raise t.err("kind", str(exc)) from None
    t.unknown({"kind", "file"})
    try:
        return csv_road(base / t.str_("file"))
    except RoadError as exc:
        raise t.err("file", str(exc)) from None


def _masses(t: Fields, base: Path) -> Masses | MassTable:
    kind = t.str_("kind", "paper", choices=("paper", "constant", "table"))
    if kind == "paper":
        t.unknown({"kind"})
        return Masses()
    if kind == "constant":
        t.unknown({"kind", "ms", "mu"})
        return Masses(t.num("ms", positive=True), 0.0, t.num("mu", positive=True), 0.0)
    t.unknown({"kind", "file"})
    rows = _read_csv(base / t.str_("file"), 3, t.src, "masses.file")
    a = np.array(rows)
    return MassTable.from_lists(list(a[:, 0]), list(a[:, 1]), list(a[:, 2]))


def _delay(t: Fields, base: Path) -> Delay | DelayTable:
    kind = t.str_("kind", "paper", choices=("paper", "constant", "table"))
    if kind == "paper":
        t.unknown({"kind"})
        return Delay()
    if kind == "constant":
        t.unknown({"kind", "d"})
        return Delay(t.num("d", lo=0.0), 0.0)
    t.unknown({"kind", "file"})
    rows = _read_csv(base / t.str_("file"), 2, t.src, "delay.file")
    a = np.array(rows)
    return DelayTable.from_lists(list(a[:, 0]), list(a[:, 1]))


def _fault(t: Fields, duration: float, seed: int) -> Fault:
    kind = t.str_("kind", "constant", choices=("constant", "step", "piecewise", "ramp", "random", "failure"))
    if kind == "constant":
        t.unknown({"kind", "m_a"})
        return Fault.constant(t.num("m_a", 1.0))
    if kind == "step":
        t.unknown({"kind", "t_f", "before", "after"})
        return Fault.step(t.num("t_f", lo=0.0), t.num("before", 1.0), t.num("after"))
    if kind == "failure":
        t.unknown({"kind", "t_f"})
        return Fault.step(t.num("t_f", 0.0, lo=0.0), 1.0, 0.0)
    if kind == "ramp":
        t.unknown({"kind", "t_start", "t_end", "before", "after"})
        t_start, t_end = t.num("t_start", lo=0.0), t.num("t_end", lo=0.0)
        if t_end < t_start:
            raise t.err("t_end", f"must not be before t_start ({t_start:g} s), got {t_end:g} s")
        return Fault.ramp(t_start, t_end, t.num("before", 1.0), t.num("after"))
    if kind == "piecewise":
        t.unknown({"kind", "times", "gains"})
        return Fault(tuple(t.nums("times")), tuple(t.nums("gains")))
    t.unknown({"kind", "lo", "hi", "hold"})
    hold = t.num("hold")
    if duration / hold > MAX_FAULT_DRAWS:
        raise t.err("hold", f"{duration:g} s at {hold:g} s is {duration / hold:.3g} draws, more than "
                            f"{MAX_FAULT_DRAWS:.3g}: take a longer hold or a shorter run")
    return Fault.random(t.num("lo"), t.num("hi"), hold, duration, seed)


def load_scenario(path: str | Path, duration: float | None = None) -> Scenario:
    """Read and validate a scenario file (or a shipped scenario's stem).

    ``duration`` (s) replaces the file's: the road and a random fault are then
    generated for the whole of it (a longer run must not drive on the end of a
    shorter road, which is flat).
    """
    p = resolve(str(path))
    src = str(p)
    try:
        data = read_toml(p, "scenario")
    except FileProblemError as exc:
        raise ScenarioError(str(exc)) from None
    extra = sorted(set(data) - {"scenario", "road", "masses", "delay", "fault", "actuator"})
    if extra:
        raise ScenarioError(f"{src}: unknown table [{extra[0]}]")

    def table(name: str) -> Fields:
        d = data.get(name, {})
        if not isinstance(d, dict):
            raise ScenarioError(f"{src}: [{name}] must be a table")
        return _table(d, name, src)

    sc = table("scenario")
    if sc.data.get("kind") == "full-vehicle":
        raise ScenarioError(f"{src}: a full-vehicle scenario (scenario.kind = \"full-vehicle\"): run it with "
                            "--vehicle full")
    for key in ("mass_period", "status_period"):
        if key in sc.data:  # the frames' periods are the bus contract's
            raise sc.err(key, "frame periods come from the DBC (GenMsgCycleTime), not the scenario: remove it")
    sc.unknown({"name", "duration", "period", "substeps", "seed", "vehicle"})
    too_long = f"is longer than the {MAX_DURATION_S:g} s (7 days) a run may last"
    if duration is None:
        duration = sc.num("duration")
    elif not (math.isfinite(duration) and 0 < duration <= MAX_DURATION_S):
        raise ScenarioError(f"--duration: {duration!r} s " + (too_long if duration > MAX_DURATION_S else
                                                              "must be a finite number > 0"))
    period = sc.num("period", DEFAULT_PERIOD, positive=True)
    substeps = sc.num("substeps", float(AUTO_SUBSTEPS))  # the default (auto) is not checked
    seed = sc.num("seed", 0.0)
    base = p.parent
    try:
        vehicle = load_vehicle(base / sc.str_("vehicle")) if "vehicle" in sc.data else paper_vehicle()
    except VehicleFileError as exc:
        raise sc.err("vehicle", str(exc)) from None
    if "road" not in data:
        raise ScenarioError(f"{src}: missing table [road]")
    try:
        road = _road(table("road"), base, duration, int(seed))
        masses = _masses(table("masses"), base)
        delay = _delay(table("delay"), base)
        fault = _fault(table("fault"), duration, int(seed))
    except ProfileError as exc:
        raise ScenarioError(f"{src}: {exc}") from None
    act = table("actuator")
    act.unknown({"force_limit", "lag_tau", "cmd_timeout"})
    actuator = ActuatorConfig(act.opt("force_limit", positive=True), act.num("lag_tau", 0.0, lo=0.0),
                              act.opt("cmd_timeout", positive=True))
    setup = Setup(vehicle, road, masses, delay, fault, actuator, duration, period, int(substeps))
    return Scenario(sc.str_("name", p.stem), setup, int(seed), src)
