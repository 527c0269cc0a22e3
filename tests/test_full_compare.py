"""``qcar-bench --vehicle full --compare`` offline (plant_emulator/fullcompare.py) and its bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from plant_emulator.fullcompare import HELD_OUT, controller_gains, figures, passive_scores, skyhook
from plant_emulator.fullscenario import full_scenario
from qcar_model.fullcar import CORNERS, load_full_vehicle
from qcar_model.gainsfile import GainsFileError

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "qcar_model" / "data"
LAW = DATA / "full_vehicle_law.toml"


def test_passive_scored_as_a_controller_is_one_on_every_figure() -> None:
    """The ratios' own check: a zero gain, and a skyhook of c = 0, are the passive car (1.0 each), and the stroke
    and force columns are the passive run's own peak stroke and zero force."""
    car = load_full_vehicle()
    sc = full_scenario("full_heldout_iso_d_70", 2.0)
    p = passive_scores(car, sc)
    for K in (np.zeros((4, 4)), skyhook(0.0), np.zeros((4, 16))):
        f = figures(car, sc, K, p)
        assert [f[k] for k in ("heave", "pitch", "roll", "tyre")] == pytest.approx([1.0] * 4, abs=1e-12)
        assert f["force"] == 0.0 and f["stroke"] == pytest.approx(max(p[f"{c}_stroke_peak"] for c in CORNERS))


def test_entries_name_their_controllers_and_a_bad_one_is_one_line(tmp_path: Path) -> None:
    car = load_full_vehicle()
    assert list(controller_gains(car, str(LAW))) == ["full_vehicle_law", "full_vehicle_law fallback"]
    pair = controller_gains(car, f"{DATA / 'full_front.toml'},{DATA / 'full_rear.toml'}")
    assert list(pair) == ["full_front + full_rear"] and pair["full_front + full_rear"].shape == (4, 4)
    one = controller_gains(car, str(DATA / "full_front.toml"))
    assert np.array_equal(one["full_front"][0], one["full_front"][3])  # one file: every corner
    with pytest.raises(GainsFileError, match=r"^--compare: a,b,c: a vehicle gains file"):
        controller_gains(car, "a,b,c")
    with pytest.raises(GainsFileError, match=r"nowhere\.toml"):
        controller_gains(car, str(tmp_path / "nowhere.toml"))


def test_the_offline_table_scores_every_entry_and_the_tuned_skyhook_on_every_held_out_scenario(
        tmp_path: Path) -> None:
    r = subprocess.run([sys.executable, "-m", "hil.cli", "--vehicle", "full", "--compare", str(LAW),
                        "--offline-only", "--out", str(tmp_path)], capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 0, r.stderr[-2000:]
    doc = json.loads((tmp_path / "compare.json").read_text())
    rows = doc["offline"]
    controllers = ["full_vehicle_law", "full_vehicle_law fallback", f"skyhook c={doc['skyhook_c']:g}"]
    assert [(x["scenario"], x["controller"]) for x in rows] == [(s, c) for s, _ in HELD_OUT for c in controllers]
    assert doc["bus"] == [] and 0 < doc["skyhook_c"] <= 60000
    law = {x["scenario"]: x for x in rows if x["controller"] == "full_vehicle_law"}
    assert all(x["heave"] < 1 and x["pitch"] < 1 and x["roll"] < 1 for x in law.values())  # better than passive
    assert "full_vehicle_law fallback" in r.stdout and "ISO D 70" in r.stdout
    bad = subprocess.run([sys.executable, "-m", "hil.cli", "--vehicle", "full", "--compare", "x.toml,y.toml,z.toml",
                          "--offline-only", "--out", str(tmp_path / "b")], capture_output=True, text=True, cwd=REPO)
    assert bad.returncode == 2 and bad.stderr.strip().splitlines()[-1].endswith(
        "--compare: x.toml,y.toml,z.toml: a vehicle gains file, or FRONT.toml,REAR.toml, or one corner file")
