"""Every numeric field of every qcar file format has a documented range, and the reader enforces it.

The ranges live in one table per format (``SCENARIO_RANGES``, ``VEHICLE_RANGES``,
``GAINS_RANGES``, ``CERTIFICATE_RANGES``, ``CONFIG_RANGES``); ``docs/file-ranges.md``
is generated from them. Here: the page is current, and for every field a value just
beyond each finite bound (and a fraction, for an integer field) is refused with one
line naming the file and the field, while the bound itself is accepted where the
range is closed.
"""

from __future__ import annotations

import copy
import re
import sys
import tomllib
from pathlib import Path
from typing import Any

import pytest

from controller.config import CONFIG_RANGES, load_config_file
from controller.core import ConfigError
from plant_emulator.fullcar import FullCarError
from plant_emulator.fullscenario import FULL_SCENARIO_RANGES, parse_full_scenario
from plant_emulator.scenario import SCENARIO_RANGES, ScenarioError, load_scenario
from qcar_model.gainsfile import GAINS_RANGES, GainsFileError, parse_gains
from qcar_model.vehicle import VEHICLE_RANGES, VehicleFileError, vehicle_from_tables
from qcar_rt.fields import Range
from synth.certificate import CERTIFICATE_RANGES, Certificate, CertificateError

REPO = Path(__file__).resolve().parents[1]


def test_the_committed_page_is_generated_from_the_tables() -> None:
    sys.path.insert(0, str(REPO / "tools"))
    try:
        import gen_file_ranges
    finally:
        sys.path.pop(0)
    assert (REPO / "docs" / "file-ranges.md").read_text() == gen_file_ranges.render()


def _beyond(rng: Range) -> list[float]:
    """Values just outside ``rng`` (and a fraction for an integer field)."""
    out = []
    for bound, sign, open_ in ((rng.lo, -1.0, rng.lo_open), (rng.hi, 1.0, rng.hi_open)):
        if bound is None:
            continue
        step = 1.0 if rng.integer else max(abs(bound) * 1e-9, 1e-12)
        out.append(bound if open_ else bound + sign * step)
    if rng.integer:
        out.append((rng.lo or 0) + 1.5)
    return out


def _edges(rng: Range) -> list[float]:
    return [b for b, o in ((rng.lo, rng.lo_open), (rng.hi, rng.hi_open)) if b is not None and not o]


def _cases(table: dict[str, Range]) -> list[tuple[str, float, bool]]:
    """(field, value, accepted) for every field of ``table``."""
    return [(k, v, False) for k, r in table.items() for v in _beyond(r)] + \
           [(k, v, True) for k, r in table.items() for v in _edges(r)]


# --- scenario files ---------------------------------------------------------------------------------------------------

#: The table and kind a scenario field belongs to, and what else that kind needs.
_KIND = {"road.height": ("road", {"kind": "bump"}), "road.length": ("road", {"kind": "bump"}),
         "road.speed": ("road", {"kind": "bump"}), "road.speed_kmh": ("road", {"kind": "bump"}),
         "road.start": ("road", {"kind": "bump"}), "road.gq": ("road", {"kind": "iso"}),
         "road.dt": ("road", {"kind": "iso", "grade": "C"}), "road.low_cut": ("road", {"kind": "iso", "grade": "C"}),
         "masses.ms": ("masses", {"kind": "constant", "ms": 973.0, "mu": 114.0}),
         "masses.mu": ("masses", {"kind": "constant", "ms": 973.0, "mu": 114.0}),
         "delay.d": ("delay", {"kind": "constant"}),
         "fault.m_a": ("fault", {"kind": "constant"}),
         "fault.before": ("fault", {"kind": "step", "t_f": 0.5, "after": 0.5}),
         "fault.after": ("fault", {"kind": "step", "t_f": 0.5}),
         "fault.t_f": ("fault", {"kind": "step", "after": 0.5}),
         "fault.t_start": ("fault", {"kind": "ramp", "t_end": 604800.0, "after": 0.5}),
         "fault.t_end": ("fault", {"kind": "ramp", "t_start": 0.0, "after": 0.5}),
         "fault.lo": ("fault", {"kind": "random", "hi": 1.0, "hold": 0.5}),
         "fault.hi": ("fault", {"kind": "random", "lo": 0.0, "hold": 0.5}),
         "fault.hold": ("fault", {"kind": "random", "lo": 0.1, "hi": 0.9}),
         "fault.times": ("fault", {"kind": "piecewise"}), "fault.gains": ("fault", {"kind": "piecewise"})}


def _toml(doc: dict[str, dict[str, Any]]) -> str:
    def val(v: Any) -> str:
        if isinstance(v, str):
            return f'"{v}"'
        if isinstance(v, list):
            return "[" + ", ".join(val(x) for x in v) + "]"
        return repr(int(v)) if isinstance(v, int) else repr(float(v))

    return "".join(f"[{t}]\n" + "".join(f"{k} = {val(v)}\n" for k, v in body.items()) for t, body in doc.items())


def _scenario_with(field: str, value: float) -> dict[str, dict[str, Any]]:
    doc: dict[str, dict[str, Any]] = {"scenario": {"duration": 1.0}, "road": {"kind": "sine"}}
    table, key = field.split(".")
    if field in _KIND:
        t, base = _KIND[field]
        doc[t] = dict(base)
    doc.setdefault(table, {})
    if field == "fault.times":
        doc["fault"].update({"times": [0.0, value] if value > 0 else [value, 0.5], "gains": [1.0, 0.5]})
    elif field == "fault.gains":
        doc["fault"].update({"times": [0.0, 0.5], "gains": [1.0, value]})
    else:
        doc[table][key] = int(value) if SCENARIO_RANGES[field].integer and value == int(value) else value
    if field == "scenario.duration" and value > 1e5:
        doc["scenario"]["period"] = 0.1  # a long run: nothing is allocated per frame, but keep it light
    return doc


@pytest.mark.parametrize(("field", "value", "accepted"), _cases(SCENARIO_RANGES))
def test_scenario_fields(field: str, value: float, accepted: bool, tmp_path: Path) -> None:
    path = tmp_path / "s.toml"
    path.write_text(_toml(_scenario_with(field, value)))
    if accepted:
        load_scenario(path)
        return
    with pytest.raises(ScenarioError) as exc:
        load_scenario(path)
    msg = str(exc.value)
    assert msg.startswith(f"{path}: {field}: must be ") and "\n" not in msg, msg


# --- full-vehicle scenario files ------------------------------------------------------------------------------------

def _full_with(field: str, value: float) -> dict[str, Any]:
    """The shipped full_fl_fails as parsed TOML, with ``field`` set to ``value`` (and what its kind needs)."""
    doc = tomllib.loads((REPO / "plant_emulator/scenarios/full/full_fl_fails.toml").read_text())
    parts = field.split(".")
    if parts[0] == "road" and parts[1] in ("height", "length", "start"):
        doc["road"] = {"kind": "bump", "speed_kmh": 35.0}
    if parts[0] == "road" and parts[1] == "speed":
        del doc["road"]["speed_kmh"]
    if parts[0] == "fault":
        doc["fault"] = {parts[1]: {"kind": "constant"} if parts[2] == "m_a" else
                        {"kind": "step", "after": 0.5, "t_f": 1.0}}
    target = doc
    for p in parts[:-1]:
        target = target.setdefault(p, {})
    target[parts[-1]] = int(value) if FULL_SCENARIO_RANGES[field].integer and value == int(value) else value
    return doc


@pytest.mark.parametrize(("field", "value", "accepted"), _cases(FULL_SCENARIO_RANGES))
def test_full_scenario_fields(field: str, value: float, accepted: bool) -> None:
    doc = _full_with(field, value)
    if accepted:
        parse_full_scenario(doc, "car.toml")
        return
    with pytest.raises(FullCarError) as exc:
        parse_full_scenario(doc, "car.toml")
    msg = str(exc.value)
    assert msg.startswith(f"car.toml: {field}: must be ") and "\n" not in msg, msg


@pytest.mark.parametrize(("field", "value"), [
    ("fault.FL.after", 1.01),  # an actuator does not give more than it is asked for
    ("fault.RR.m_a", -0.1),
    ("road.speed_kmh", 0.0),  # the road moves under a car that drives forwards
    ("road.coherence_n", 0.0),
    ("actuator.delay", -0.001),
    ("actuator.force_limit", 0.0),
    ("scenario.duration", 0.0),
])
def test_full_scenario_physical_limits(field: str, value: float) -> None:
    """Bounds written down from the physics, not read from the table under test."""
    with pytest.raises(FullCarError, match=rf"^car\.toml: {re.escape(field)}: "):
        parse_full_scenario(_full_with(field, value), "car.toml")


# --- vehicle files, gains files, certificates, the controller config -----------------------------------------------

VEHICLE = tomllib.loads((REPO / "qcar_model" / "data" / "paper_vehicle.toml").read_text())
GAINS = tomllib.loads((REPO / "qcar_model" / "data" / "paper_Ka.toml").read_text())


def _set(doc: dict[str, Any], field: str, value: float) -> dict[str, Any]:
    doc = copy.deepcopy(doc)
    table, key = field.split(".")
    doc[table][key] = value
    return doc


@pytest.mark.parametrize(("field", "value", "accepted"), [c for c in _cases(VEHICLE_RANGES) if not c[2]])
def test_vehicle_fields(field: str, value: float, accepted: bool) -> None:
    with pytest.raises(VehicleFileError, match=rf"^car\.toml: {field}: must be in "):
        vehicle_from_tables(_set(VEHICLE, field, value), "car.toml")


#: A one-member bank over [0.1, 1] (the file's design made to cover it, as a bank's safe member does).
BANK = {"floor": 0.1, "members": [{"lo": 0.1, "hi": 1.0, "gain": [1.0, 2.0, 3.0, 4.0], "reach_lo": 0.1,
                                   "reach_hi": 1.0}]}


@pytest.mark.parametrize(("field", "value", "accepted"),
                         [c for c in _cases(GAINS_RANGES) if c[0].startswith("bank.") and not c[2]])
def test_gains_bank_fields_out_of_range(field: str, value: float, accepted: bool) -> None:
    """Out of range is refused naming the field (in range, the bank's own rules bind: tests/test_bank.py)."""
    doc = copy.deepcopy(GAINS)
    doc["design"].update({"fault_min": 0.1, "fault_max": 1.0})
    doc["bank"] = copy.deepcopy(BANK)
    parts = field.split(".")
    name = field
    if parts[1] == "members":
        doc["bank"]["members"][0][parts[2]] = value
        name = f"bank.members[0].{parts[2]}"
    else:
        doc["bank"][parts[1]] = value
    parse_gains({**doc, "bank": copy.deepcopy(BANK)}, "g.toml", check_hash=False)  # the base itself reads
    with pytest.raises(GainsFileError, match=rf"^g\.toml: {re.escape(name)}: must be in "):
        parse_gains(doc, "g.toml", check_hash=False)


@pytest.mark.parametrize(("field", "value", "accepted"),
                         [c for c in _cases(GAINS_RANGES) if not c[0].startswith("bank.")])
def test_gains_design_fields(field: str, value: float, accepted: bool) -> None:
    base = copy.deepcopy(GAINS)
    if field.startswith("fallback."):  # an optional table: give it its one required field
        base["fallback"] = {"gain": [1.0, 2.0, 3.0, 4.0]}
    if field == "design.mismatch":  # only a scheduled design has one
        base["design"]["variant"] = "scheduled"
    doc = _set(base, field, value)
    if field == "design.mu":  # format 1's name of delay_rate_max
        doc["format_version"] = 1
        del doc["design"]["delay_rate_max"]
    if field.startswith("design.fault_"):  # keep fault_min <= fault_max, a rule of its own
        other = "design.fault_max" if field == "design.fault_min" else "design.fault_min"
        keep = value if 0 <= value <= 1 else doc["design"][other.split(".")[1]]
        doc = _set(doc, other, keep)
    if accepted:
        parse_gains(doc, "g.toml", check_hash=False)
        return
    with pytest.raises(GainsFileError, match=rf"^g\.toml: {field}: must be in "):
        parse_gains(doc, "g.toml", check_hash=False)


def test_certificate_fields(theorem2_gains: Path) -> None:
    cert = tomllib.loads(theorem2_gains.read_text())["certificate"]
    Certificate.from_dict(cert)
    for key, rng in CERTIFICATE_RANGES.items():
        for v in _beyond(rng):
            bad = copy.deepcopy(cert)
            bad[key] = [v] * 4 if isinstance(cert[key], list) else v
            with pytest.raises(CertificateError, match=rf"^certificate\.{key}: must be in "):
                Certificate.from_dict(bad)


@pytest.mark.parametrize(("field", "value", "accepted"), _cases(CONFIG_RANGES))
def test_config_fields(field: str, value: float, accepted: bool, tmp_path: Path) -> None:
    path = tmp_path / "ctrl.toml"
    key = field.split(".")[1]
    v = int(value) if CONFIG_RANGES[field].integer and value == int(value) else value
    path.write_text(_toml({"ctrl": {key: v}}))
    if accepted:
        assert load_config_file(path)[key] == v
        return
    with pytest.raises(ConfigError, match=rf"^{path}: {field}: (must be (an integer )?in|expected int)"):
        load_config_file(path)


def test_an_option_is_held_to_its_field_s_range() -> None:
    from controller.config import layered

    with pytest.raises(ConfigError, match=r"^--port: must be an integer in \[1, 65535\], got 70000$"):
        layered(None, {"port": 70000})
    assert layered(None, {"port": 65535}).port == 65535


@pytest.mark.parametrize("rate", ["9.99", "5000.5", "1e9", "0", "-1", "inf", "nan"])
def test_the_plant_s_rate_option_is_held_to_the_period_s_range(rate: str, capsys: pytest.CaptureFixture[str]) -> None:
    from plant_emulator.cli import main

    assert main(["offline", "--scenario", "paper_bump", "--rate", rate, "--duration", "0.1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--rate: must be in [10, 5000] Hz" in err[0], err


# --- bounds written down from the physics and the DBC, not read from the tables under test -------------------------

def _dbc_force_max() -> float:
    """The FORCE_CMD force signal's largest value, read from the DBC with cantools (not qcar's constants)."""
    import cantools

    db = cantools.database.load_file(str(REPO / "can_db" / "qcar.dbc"))
    msg = next(m for m in db.messages if m.name.startswith("FORCE_CMD"))
    sig = next(s for s in msg.signals if s.name.lower().startswith("force"))
    bits = sig.length
    raw_max = 2 ** (bits - 1) - 1 if sig.is_signed else 2 ** bits - 1
    return float(raw_max * sig.scale + sig.offset)


#: (field, a value the physics or the DBC forbids, why): each must be refused by its reader.
PHYSICS = [
    ("scenario.duration", 0.0, "a run lasts"),
    ("scenario.period", 0.0, "frames are spaced in time"),
    ("masses.ms", 0.0, "a body has mass"),
    ("masses.mu", -1.0, "a wheel has mass"),
    ("fault.m_a", 1.01, "an actuator gives no more than it is asked"),
    ("fault.m_a", -0.01, "nor pulls the other way"),
    ("delay.d", -0.001, "a command acts after it is sent"),
    ("vehicle.ks", 0.0, "a suspension has a spring"),
    ("vehicle.kt", 0.0, "a tyre has stiffness"),
    ("vehicle.zmax", 0.0, "a suspension has travel"),
    ("vehicle.cs", -1.0, "a damper takes energy out"),
    ("vehicle.g", 0.0, "the tyre-load constraint divides by the weight"),
    ("ctrl.rate", 0.0, "a loop runs at some rate"),
    ("ctrl.force_limit", 0.0, "a limit of no force is no actuator"),
    ("ctrl.force_limit", "DBC+", "FORCE_CMD cannot carry more force than its DBC signal holds"),
    ("ctrl.port", 65536, "a UDP port is 16 bits"),
]


def _refused(field: str, value: Any, tmp: Path) -> bool:
    """Whether the reader of ``field``'s file format refuses ``value`` (one line naming the field)."""
    table = field.split(".")[0]
    if value == "DBC+":
        value = _dbc_force_max() + 0.25
    try:
        if table == "vehicle":
            vehicle_from_tables(_set(VEHICLE, field, value), "v.toml")
        elif table == "ctrl":
            path = tmp / "ctrl.toml"
            path.write_text(_toml({"ctrl": {field.split(".")[1]: value}}))
            load_config_file(path)
        else:
            path = tmp / "s.toml"
            path.write_text(_toml(_scenario_with(field, value)))
            load_scenario(path)
    except (VehicleFileError, ConfigError, ScenarioError) as exc:
        assert field.split(".")[-1] in str(exc) and "\n" not in str(exc), exc
        return True
    return False


def physics_violations(tmp: Path) -> list[str]:
    return [f"{field} = {value!r} accepted ({why})" for field, value, why in PHYSICS if not _refused(field, value, tmp)]


def test_every_bound_the_physics_and_the_dbc_set_is_enforced(tmp_path: Path) -> None:
    assert _dbc_force_max() == pytest.approx(8191.75)
    assert physics_violations(tmp_path) == []


def test_the_physics_check_fails_a_widened_bound(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The check above can fail: widen a table's bound past what the physics or the DBC allow and it says so."""
    import controller.config as config
    from qcar_rt.fields import Range

    files = config._FILE_RANGES  # what the config file's reader holds each field to
    monkeypatch.setitem(files, "ctrl.force_limit", Range(0.0, 1e5, lo_open=True, unit="N"))
    monkeypatch.setitem(files, "ctrl.port", Range(1, 70000, integer=True))
    assert physics_violations(tmp_path) == [
        "ctrl.force_limit = 'DBC+' accepted (FORCE_CMD cannot carry more force than its DBC signal holds)",
        "ctrl.port = 65536 accepted (a UDP port is 16 bits)"]
