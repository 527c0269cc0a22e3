"""Full-vehicle scenario files: the quarter car's TOML format, for four corners.

A full-vehicle scenario says so in ``[scenario] kind = "full-vehicle"`` and has the quarter
car's tables (docs/file-ranges.md lists every field's range)::

    [scenario]
    kind = "full-vehicle"
    name = "full-iso-c-35"
    duration = 10.0          # s
    seed = 401               # the road's random draw

    [road]
    kind = "iso"             # or "bump"
    grade = "C"              # ISO 8608 class (iso)
    speed_kmh = 35.0         # or speed, m/s
    coherence_n = 0.15       # 1/m: left-right coherence exp(-n / coherence_n)^2 (iso)
    # bump: height (m), length (m), start (s: the front axle meets it), side = "both" | "left" | "right"

    [actuator]               # every corner's (the defaults shown)
    delay = 0.005            # s
    lag_tau = 0.002          # s
    force_limit = 8000.0     # N
    cmd_timeout = 0.02       # s without a valid command: that corner's force is zero

    [fault.FL]               # a corner's actuator effectiveness m_a (default: 1 throughout)
    kind = "step"            # or "constant" (m_a)
    before = 1.0
    after = 0.1
    t_f = 5.0                # s

The shipped ones are in ``plant_emulator/scenarios/full`` and go by their stem
(``qcar-bench --vehicle full --scenario full_iso_c``); any other is given as a path. Every
problem is one line naming the file and the field, as :class:`FullCarError`.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from typing import Any

from plant_emulator.fullcar import COHERENCE_N, CornerActuator, FullCarError, FullScenario
from plant_emulator.roads import ISO_GRADES
from plant_emulator.scenario import MAX_DURATION_S, SCENARIO_RANGES, path_or_shipped, shipped_full_scenarios
from qcar_model.fullcar import CORNERS
from qcar_rt.fields import Fields, Range
from qcar_rt.files import FileProblemError, read_toml

#: What ``[scenario] kind`` says of a full-vehicle file.
KIND = "full-vehicle"
_SHARE = SCENARIO_RANGES["fault.m_a"]
_WHEN = SCENARIO_RANGES["fault.t_f"]
#: The documented range of every numeric field (docs/file-ranges.md is generated from it).
FULL_SCENARIO_RANGES: dict[str, Range] = {
    "scenario.duration": SCENARIO_RANGES["scenario.duration"],
    "scenario.seed": SCENARIO_RANGES["scenario.seed"],
    "road.speed": SCENARIO_RANGES["road.speed"],
    "road.speed_kmh": SCENARIO_RANGES["road.speed_kmh"],
    "road.coherence_n": Range(0.0, 100.0, lo_open=True, unit="1/m",
                              doc="left-right coherence exp(-n / coherence_n)^2 (iso)"),
    "road.height": SCENARIO_RANGES["road.height"],
    "road.length": SCENARIO_RANGES["road.length"],
    "road.start": SCENARIO_RANGES["road.start"],
    "actuator.delay": Range(0.0, 1.0, unit="s", doc="every corner's actuator delay"),
    "actuator.lag_tau": SCENARIO_RANGES["actuator.lag_tau"],
    "actuator.force_limit": SCENARIO_RANGES["actuator.force_limit"],
    "actuator.cmd_timeout": SCENARIO_RANGES["actuator.cmd_timeout"],
    **{f"fault.{c}.{k}": r for c in CORNERS for k, r in (("m_a", _SHARE), ("before", _SHARE), ("after", _SHARE),
                                                         ("t_f", _WHEN))},
}
_DEFAULT = FullScenario("")


def resolve_full(name_or_path: str) -> Path:
    """A path, or the stem of a shipped full-vehicle scenario."""
    shipped = shipped_full_scenarios()
    p = path_or_shipped(name_or_path, shipped)
    if p is None:
        raise FullCarError(f"--scenario: {name_or_path}: no such file, and not a shipped full-vehicle scenario "
                           f"({', '.join(shipped)})")
    return p


def _fault(t: Fields) -> tuple[tuple[float, float], ...]:
    kind = t.str_("kind", choices=("constant", "step"))
    if kind == "constant":
        t.unknown({"kind", "m_a"})
        return ((0.0, t.num("m_a")),)
    t.unknown({"kind", "before", "after", "t_f"})
    t_f = t.num("t_f")
    before, after = t.num("before", 1.0), t.num("after")
    return ((0.0, after),) if t_f == 0 else ((0.0, before), (t_f, after))


def parse_full_scenario(data: dict[str, Any], src: str, duration: float | None = None) -> FullScenario:
    """A full-vehicle scenario from its parsed TOML; ``duration`` (s) replaces the file's."""
    def table(f: Fields | None, name: str, required: bool = True) -> Fields:
        d = (data if f is None else f.data).get(name, None if required else {})
        where = name if f is None else f.name(name)
        if not isinstance(d, dict):
            raise FullCarError(f"{src}: [{where}]: " + ("missing table" if d is None else "must be a table"))
        return Fields(d, where, src, FullCarError, FULL_SCENARIO_RANGES)

    sc = table(None, "scenario")
    quarter = "(a quarter car's scenario has no kind: run it without --vehicle full)"
    if "kind" not in sc.data:
        raise sc.err("kind", f"missing: a full-vehicle scenario says kind = {KIND!r} {quarter}")
    if sc.str_("kind") != KIND:
        raise sc.err("kind", f"must be {KIND!r} {quarter}")
    extra = sorted(set(data) - {"scenario", "road", "actuator", "fault"})
    if extra:
        raise FullCarError(f"{src}: unknown table [{extra[0]}]")
    sc.unknown({"kind", "name", "duration", "seed"})
    if duration is None:
        duration = sc.num("duration")
    elif not (math.isfinite(duration) and 0 < duration <= MAX_DURATION_S):
        raise FullCarError(f"--duration: must be in (0, {MAX_DURATION_S:g}] s, got {duration!r}")
    road = table(None, "road")
    kind = road.str_("kind", choices=("iso", "bump"))
    common = {"kind", "speed", "speed_kmh"}
    road.unknown(common | ({"grade", "coherence_n"} if kind == "iso" else {"height", "length", "start", "side"}))
    if ("speed" in road.data) == ("speed_kmh" in road.data):
        raise road.err("speed", "give one of speed (m/s) and speed_kmh")
    speed = road.num("speed") if "speed" in road.data else road.num("speed_kmh") / 3.6
    act = table(None, "actuator", required=False)
    act.unknown({"delay", "lag_tau", "force_limit", "cmd_timeout"})
    faults = table(None, "fault", required=False)
    faults.unknown(set(CORNERS))
    base = CornerActuator(delay=act.num("delay", 0.005), lag_tau=act.num("lag_tau", 0.002),
                          limit=act.num("force_limit", 8000.0))
    actuators = []
    for c in CORNERS:
        fault = _fault(table(faults, c)) if c in faults.data else ((0.0, 1.0),)
        actuators.append(replace(base, fault=fault))
    out = FullScenario(
        name=sc.str_("name"), road=kind, seed=int(sc.num("seed", 0.0)), duration=duration, speed=speed,
        actuators=tuple(actuators), cmd_timeout=act.num("cmd_timeout", _DEFAULT.cmd_timeout), source=src,
        grade=road.str_("grade", choices=tuple(ISO_GRADES)) if kind == "iso" else _DEFAULT.grade,
        coherence_n=road.num("coherence_n", COHERENCE_N) if kind == "iso" else COHERENCE_N,
        bump_height=road.num("height", _DEFAULT.bump_height) if kind == "bump" else _DEFAULT.bump_height,
        bump_length=road.num("length", _DEFAULT.bump_length) if kind == "bump" else _DEFAULT.bump_length,
        bump_start=road.num("start", _DEFAULT.bump_start) if kind == "bump" else _DEFAULT.bump_start,
        bump_side=road.str_("side", "both", choices=("both", "left", "right")) if kind == "bump" else "both")
    for c, a in zip(CORNERS, out.actuators, strict=True):
        a.check(f"{src}: {c}")
    return out


def full_scenario(name_or_path: str | Path, duration: float | None = None) -> FullScenario:
    """Read and check a full-vehicle scenario file, or a shipped one by stem (see the module docstring)."""
    p = resolve_full(str(name_or_path))
    try:
        data = read_toml(p, "full-vehicle scenario")
    except FileProblemError as exc:
        raise FullCarError(str(exc)) from None
    return parse_full_scenario(data, str(p), duration)
