"""Full-vehicle scenario files (plant_emulator/fullscenario.py): the shipped ones, bad input, the CLIs taking a file."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from plant_emulator.fullcar import FullCarError
from plant_emulator.fullscenario import full_scenario, parse_full_scenario, shipped_full_scenarios
from plant_emulator.scenario import ScenarioError, load_scenario

REPO = Path(__file__).resolve().parents[1]
HEALTHY = ((0.0, 1.0),)


def test_the_shipped_scenarios_are_what_the_bench_ran_before_they_were_files() -> None:
    """The four scenarios that were a dict in plant_emulator/fullcar.py, written out here as they were."""
    want = {  # name: (road, grade, seed, side, duration s, speed km/h, FL's fault steps)
        "full_iso_c": ("iso", "C", 10, "both", 10.0, 35.0, HEALTHY),
        "full_iso_d": ("iso", "D", 10, "both", 10.0, 35.0, HEALTHY),
        "full_bump_left": ("bump", "C", 10, "left", 4.0, 35.0, HEALTHY),
        "full_fl_fails": ("iso", "C", 10, "both", 10.0, 35.0, ((0.0, 1.0), (5.0, 0.1))),
    }
    for name, (road, grade, seed, side, duration, kmh, fl) in want.items():
        sc = full_scenario(name)
        assert (sc.road, sc.grade, sc.seed, sc.bump_side, sc.duration) == (road, grade, seed, side, duration), name
        assert sc.speed == pytest.approx(kmh / 3.6, rel=1e-15) and sc.cmd_timeout == 0.02
        assert (sc.bump_height, sc.bump_length, sc.bump_start, sc.coherence_n) == (0.05, 2.0, 1.0, 0.15)
        acts = sc.corner_actuators()
        assert [a.fault for a in acts] == [fl, HEALTHY, HEALTHY, HEALTHY], name
        assert all((a.delay, a.lag_tau, a.limit) == (0.005, 0.002, 8000.0) for a in acts)


def test_the_held_out_set_is_the_issue_s_and_its_seeds_are_unseen() -> None:
    shipped = shipped_full_scenarios()
    held = {n: full_scenario(n) for n in shipped if n.startswith("full_heldout_")}
    cases = {(sc.grade, round(sc.speed * 3.6), tuple(a.fault for a in sc.corner_actuators())) for sc in held.values()}
    for grade in "CD":
        for kmh in (35, 70):
            assert (grade, kmh, (HEALTHY,) * 4) in cases
    assert ("C", 35, (((0.0, 1.0), (5.0, 0.1)), *(HEALTHY,) * 3)) in cases  # FL fails
    assert ("C", 35, (((0.0, 0.1), (5.0, 1.0)), *(HEALTHY,) * 3)) in cases  # FL recovers at once
    seeds = [sc.seed for sc in held.values()]
    training = {100, 101, 102}  # bench/bench_vehicle.py tunes the skyhook on these; the bench's runs use 10
    assert len(set(seeds)) == len(seeds) and not set(seeds) & (training | {10})
    for sc in held.values():  # each is a file of its own, named for what it holds
        assert Path(sc.source).name == f"{sc.name}.toml"


def test_one_format_one_line_per_mistake(tmp_path: Path) -> None:
    good = tomllib.loads((REPO / "plant_emulator/scenarios/full/full_fl_fails.toml").read_text())

    def problem(**edits: object) -> str:
        doc = {k: dict(v) for k, v in good.items()}
        for dotted, value in edits.items():
            table, _, key = dotted.partition("__")
            if value is None:
                doc[table].pop(key)
            else:
                doc[table][key] = value
        with pytest.raises(FullCarError) as exc:
            parse_full_scenario(doc, "car.toml")
        msg = str(exc.value)
        assert "\n" not in msg
        return msg

    assert problem(scenario__kind="quarter").startswith("car.toml: scenario.kind: must be 'full-vehicle'")
    assert problem(road__grade="Z").startswith("car.toml: road.grade: must be one of")
    assert problem(road__speed=10.0).startswith("car.toml: road.speed: give one of speed (m/s) and speed_kmh")
    assert problem(road__height=0.1).startswith("car.toml: road.height: unknown field")  # a bump's, on an ISO road
    assert problem(actuator__lag=0.1).startswith("car.toml: actuator.lag: unknown field")
    assert problem(fault__XX={"kind": "constant", "m_a": 1.0}).startswith("car.toml: fault.XX: unknown field")
    assert problem(fault__FL={"kind": "step", "after": 0.5}).startswith("car.toml: fault.FL.t_f: missing")
    assert problem(scenario__name=None).startswith("car.toml: scenario.name: missing")
    with pytest.raises(FullCarError, match=r"^car\.toml: unknown table \[masses\]$"):
        parse_full_scenario({**good, "masses": {}}, "car.toml")
    # the other format, either way round: one line saying which flag reads it
    path = tmp_path / "car.toml"
    path.write_text((REPO / "plant_emulator/scenarios/full/full_iso_c.toml").read_text())
    with pytest.raises(ScenarioError, match=r"a full-vehicle scenario .*--vehicle full"):
        load_scenario(path)
    with pytest.raises(FullCarError, match=r"scenario\.kind: missing"):
        full_scenario(str(REPO / "plant_emulator/scenarios/iso_c_physical.toml"))
    with pytest.raises(FullCarError, match=r"^--scenario: nowhere: no such file, and not a shipped"):
        full_scenario("nowhere")


def test_a_scenario_file_runs_on_the_plant_and_a_bad_one_is_one_line(tmp_path: Path) -> None:
    """``qcar-plant run --vehicle full --scenario FILE`` takes a file; a broken one is one line, exit 2, before any
    bus is opened; ``qcar-plant scenarios`` lists the shipped ones with the flag they need."""
    bad = tmp_path / "bad.toml"
    bad.write_text((REPO / "plant_emulator/scenarios/full/full_iso_c.toml").read_text()
                   .replace("speed_kmh = 35.0", "speed_kmh = -35.0"))
    r = subprocess.run([sys.executable, "-m", "plant_emulator.cli", "run", "--vehicle", "full", "--interface",
                        "virtual", "--iface", "x", "--scenario", str(bad)], capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines()[-1].endswith(f"{bad}: road.speed_kmh: must be in (0, 360] km/h, got -35.0")
    r = subprocess.run([sys.executable, "-m", "plant_emulator.cli", "scenarios"], capture_output=True, text=True,
                       cwd=REPO)
    assert r.returncode == 0
    listed = [ln.split()[0] for ln in r.stdout.splitlines() if ln.endswith("(--vehicle full)")]
    assert listed == list(shipped_full_scenarios()) and "full_heldout_iso_d_70" in listed
