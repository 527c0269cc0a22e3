"""`qcar-bench --in-process`: controller and plant in one process on the virtual bus (the no-namespace fallback)."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest
from rrd import read_rrd

from hil.cli import main


def test_bench_in_process_scores_a_short_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    sc = tmp_path / "short.toml"
    sc.write_text(Path("plant_emulator/scenarios/iso_c_physical.toml").read_text()
                  .replace("duration = 10.0", "duration = 3.0"))
    out = tmp_path / "out"
    assert main(["--gains", "qcar_model/data/paper_Ka.toml", "--scenario", str(sc), "--out", str(out),
                 "--in-process", "--allow-uncertified", "--rate", "100", "--json"]) == 0
    score = json.loads(capsys.readouterr().out)
    assert score["bus"].startswith("virtual")
    assert score["active_bus"]["samples"] == 300  # 3 s at 100 Hz: one process, one GIL for both loops
    assert score["accel_ratio_bus_vs_passive"] < 0.8 and score["constraints_ok"]
    assert abs(score["bus_vs_offline"]) < 0.15
    for name in ("bench.json", "plant-summary.json", "ctrl-stats.json"):
        assert (out / name).exists()


def test_bench_record_writes_a_recording_of_the_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("zenoh")
    pytest.importorskip("rerun.chunk")
    sc = tmp_path / "short.toml"
    sc.write_text(Path("plant_emulator/scenarios/paper_bump.toml").read_text().replace("duration = 5.0",
                                                                                       "duration = 2.0"))
    out = tmp_path / "out"
    # in-process: zenoh over TCP on 127.0.0.1 with scouting off, nothing else
    assert main(["--gains", "qcar_model/data/paper_Ka.toml", "--scenario", str(sc), "--out", str(out),
                 "--in-process", "--allow-uncertified", "--rate", "100", "--record", "--json"]) == 0
    json.loads(capsys.readouterr().out)
    rec = read_rrd(out / "run.rrd")
    assert rec.values["/FL/plant/accel"].size == 200  # 2 s at 100 Hz
    assert rec.values["/FL/ctrl/force"].size > 100
    # the passive run on the same time line: the same road, so the same instants, and the passive car's RMS
    from dataclasses import replace

    from plant_emulator.offline import Passive, simulate
    from plant_emulator.scenario import load_scenario

    setup = replace(load_scenario(str(sc)).setup, period=0.01)
    passive = simulate(setup, Passive(1))[0].lane(0)
    pa = rec.values["/FL/passive/accel"]
    assert np.array_equal(rec.plant_time["/FL/passive/accel"], rec.plant_time["/FL/plant/accel"])
    assert float(np.sqrt(np.mean(pa ** 2))) == pytest.approx(passive["rms_accel"], rel=1e-9)
    # and the passive car is the physics', not only the emulator's: an independent integration of the quarter
    # car's equations (scipy's adaptive RK, the masses and road of the scenario) at the recording's instants
    ref = _passive_accel(setup, rec.plant_time["/FL/passive/accel"])
    assert _rms_agree(pa, ref) and not _rms_agree(1.1 * pa, ref)
    assert float(np.max(np.abs(rec.values["/FL/passive/stroke_ratio"]))) == pytest.approx(
        passive["peak_stroke_ratio"], rel=1e-9)
    active_rms = float(np.sqrt(np.mean(rec.values["/FL/plant/accel"] ** 2)))
    assert active_rms < 0.9 * passive["rms_accel"]  # the overlay shows the main comparison
    # every scalar series has a legend name with its unit; passive and active say which they are
    assert set(rec.values) <= set(rec.labels), sorted(set(rec.values) - set(rec.labels))
    assert all(label.endswith(")") and "(" in label for label in rec.labels.values())
    assert rec.labels["/FL/plant/accel"] == "body acceleration z̈s, active (m/s²)"
    assert rec.labels["/FL/passive/accel"] == "body acceleration z̈s, passive (m/s²)"
    # recording properties tell two runs apart
    from qcar_model.gainsfile import load_gains

    g = load_gains("qcar_model/data/paper_Ka.toml")
    q = rec.properties["qcar"]
    assert q["gains_hash"] == g.content_hash and q["certified_gamma"] == "not certified"
    assert q["scenario"] == load_scenario(str(sc)).name and q["scenario_source"] == str(sc)
    assert q["seed"] == "0" and q["rate_hz"] == "100"
    assert rec.properties["versions"]["rerun"].startswith("0.41")
    assert rec.name is not None and g.content_hash[7:15] in rec.name
    # a wall-clock time line beside the plant's: one offset for the plant, the controller and the passive run
    lo, hi = time.time() - 600, time.time()
    for ent in ("/FL/plant/accel", "/FL/ctrl/force", "/FL/passive/accel"):
        w = rec.wall_time[ent]
        assert lo < w.min() and w.max() <= hi, ent
    off = rec.wall_time["/FL/plant/accel"] - rec.plant_time["/FL/plant/accel"]
    assert np.ptp(off) < 0.5  # the plant ran 2 s of sim time in about 2 s of wall time (in-process, lock-step)
    assert np.allclose(rec.wall_time["/FL/passive/accel"] - rec.plant_time["/FL/passive/accel"], off.min(), atol=1e-3)


def _passive_accel(setup: object, t: np.ndarray) -> np.ndarray:
    """Body acceleration of the passive quarter car at times ``t``, by scipy's solve_ivp on
    ms zs'' = -ks (zs - zu) - cs (zs' - zu'),  mu zu'' = ks (zs - zu) + cs (zs' - zu') - kt (zu - zr) - ct (zu' - zr')
    with the scenario's time-varying masses and road (not qcar's integrator or state-space matrices)."""
    from scipy.integrate import solve_ivp

    v, road, masses = setup.vehicle, setup.road, setup.masses  # type: ignore[attr-defined]

    def rhs(tt: float, y: np.ndarray) -> np.ndarray:
        zs, zu, vs, vu = y
        ms, mu = (float(np.asarray(m).ravel()[0]) for m in masses.at(np.array([tt])))
        zr = float(np.asarray(road.displacement(np.array([tt]))).ravel()[0])
        vr = float(np.asarray(road.velocity(np.array([tt]))).ravel()[0])
        fs = v.ks * (zs - zu) + v.cs * (vs - vu)
        ft = v.kt * (zu - zr) + v.ct * (vu - vr)
        return np.array([vs, vu, -fs / ms, (fs - ft) / mu])

    sol = solve_ivp(rhs, (0.0, float(t[-1])), np.zeros(4), t_eval=t, rtol=1e-9, atol=1e-12, max_step=1e-3)
    assert sol.success
    return np.array([rhs(tt, y)[2] for tt, y in zip(t, sol.y.T, strict=True)])


def _rms_agree(a: np.ndarray, b: np.ndarray, rel: float = 1e-3) -> bool:
    ra, rb = float(np.sqrt(np.mean(a ** 2))), float(np.sqrt(np.mean(b ** 2)))
    return abs(ra - rb) <= rel * rb
