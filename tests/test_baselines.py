"""Skyhook and LQR baselines: their gains, their files, qcar-ctrl on the bus, and the comparison table."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO
from procs import Procs, last_json

from plant_emulator.compare import compare, format_comparison
from qcar_model.gainsfile import load_gains
from qcar_model.vehicle import paper_vehicle
from qcar_model.vertices import plant_matrices
from synth.baselines import A_REF, U_REF, BaselineError, LqrWeights, lqr_gain, nominal_masses, skyhook_gains

KA = REPO / "qcar_model/data/paper_Ka.toml"
X = (0.004, 0.0, 0.2, -0.1)  # a steady state with body and wheel velocities: both baselines act on them


def synth(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "synth.cli", *argv], capture_output=True, text=True, cwd=REPO)


def test_skyhook_is_a_damper_to_the_sky_and_refuses_a_bad_c() -> None:
    K = skyhook_gains(5000.0)
    assert K.shape == (4, 4) and np.all(K == K[0])
    assert float(K[0] @ np.array(X)) == -5000.0 * X[2]  # u = -c zs'
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(BaselineError, match="skyhook c"):
            skyhook_gains(bad)


def _hamiltonian_lqr(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, N: np.ndarray) -> np.ndarray:
    """An independent LQR: the stable invariant subspace of the Hamiltonian, numpy only."""
    Ri = np.linalg.inv(R)
    Ah, Qh = A - B @ Ri @ N.T, Q - N @ Ri @ N.T
    H = np.block([[Ah, -B @ Ri @ B.T], [-Qh, -Ah.T]])
    w, V = np.linalg.eig(H)
    stable = V[:, w.real < 0]
    n = A.shape[0]
    P = np.real(stable[n:] @ np.linalg.inv(stable[:n]))
    return np.asarray(-Ri @ (B.T @ P + N.T))


def test_the_lqr_gain_equals_an_independent_riccati_solution_and_stabilises() -> None:
    v = paper_vehicle()
    ms, mu = nominal_masses(v)
    w = LqrWeights(1.0, 2.0, 0.5, 0.05)
    K = lqr_gain(v, w, ms, mu)
    p = plant_matrices(v, ms, mu)
    fs = (ms + mu) * v.g
    Cy = np.vstack([p.C1 / A_REF, [[1 / v.zmax, 0, 0, 0]], [[0, v.kt / fs, 0, 0]], np.zeros((1, 4))])
    Dy = np.vstack([p.D1 / A_REF, [[0.0]], [[0.0]], [[1 / U_REF]]])
    W = np.diag([w.accel, w.stroke, w.tire, w.force])
    ref = _hamiltonian_lqr(p.A, p.B, Cy.T @ W @ Cy, Dy.T @ W @ Dy, Cy.T @ W @ Dy)
    np.testing.assert_allclose(K, ref, rtol=1e-6)
    assert np.all(np.linalg.eigvals(p.A + p.B @ K).real < 0)
    with pytest.raises(BaselineError, match="force"):
        lqr_gain(v, LqrWeights(1.0, 1.0, 1.0, 0.0), ms, mu)


def test_design_writes_uncertified_baseline_files_and_analyse_certifies_skyhook(tmp_path: Path) -> None:
    sky, lqr = tmp_path / "sky.toml", tmp_path / "lqr.toml"
    r = synth("design", "--method", "skyhook", "--c", "5000", "-o", str(sky))
    assert r.returncode == 0, r.stderr
    r = synth("design", "--method", "lqr", "--lqr-weights", "1,1,1,0.1", "-o", str(lqr))
    assert r.returncode == 0, r.stderr
    g = load_gains(sky)
    assert g.design.method == "skyhook" and not g.design.certified and "certificate" not in g.raw
    assert g.raw["baseline"] == {"c": 5000.0} and np.all(g.gains == skyhook_gains(5000.0))
    gl = load_gains(lqr)
    v = paper_vehicle()
    np.testing.assert_allclose(gl.gains[0], lqr_gain(v, LqrWeights(1, 1, 1, 0.1), *nominal_masses(v))[0])
    # bad parameters: one line, exit 2, nothing written
    for argv, needle in ((["--method", "skyhook"], "--c"), (["--method", "lqr", "--c", "5"], "--c"),
                         (["--method", "lqr", "--lqr-weights", "1,1"], "--lqr-weights"),
                         (["--method", "lqr", "--lqr-masses", "500,114"], "--lqr-masses")):
        out = tmp_path / "bad.toml"
        r = synth("design", *argv, "-o", str(out))
        assert r.returncode == 2 and needle in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
        assert not out.exists()
    # Theorem 1 with the gains fixed: skyhook c = 5000 has a certificate over m_a in [0.1, 0.5], d <= 10 ms
    r = subprocess.run([sys.executable, "-m", "synth.cli", "analyse", str(sky), "--form", "theorem1", "--json"],
                       capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 0, r.stderr
    gamma = json.loads(r.stdout)["certified"]["theorem1"]["gamma"]
    assert gamma is not None and 50.0 < gamma < 200.0  # 106.6 here: far above the LMI design's ~16


def test_the_comparison_of_two_controllers_equals_each_run_alone() -> None:
    v = paper_vehicle()
    ka = load_gains(KA)
    sky = load_gains(REPO / "qcar_model/data/skyhook_tuned.toml")
    kw = {"faults": (0.3, 1.0), "roads": ("iso-C", "bump"), "seeds": [0, 1], "duration": 3.0}
    both = compare([("ka", ka), ("sky", sky)], v, **kw)  # type: ignore[arg-type]
    alone = {n: compare([(n, g)], v, **kw) for n, g in (("ka", ka), ("sky", sky))}  # type: ignore[arg-type]
    for (c, f, r), cell in both.cells.items():
        ref = alone["ka" if c == "ka" else "sky"].cells[(c, f, r)]
        for k in ("rms_accel", "peak_stroke_ratio", "rms_force", "accel_ratio"):
            assert cell[k] == pytest.approx(ref[k], rel=1e-12), (c, f, r, k)
    text = format_comparison(both)
    assert "skyhook" not in text and "sky" in text and "m_a = 0.3" in text
    # the fault scales the active force only: the passive car is the same at every level
    assert both.cells[("passive", 0.3, "iso-C")]["rms_accel"] == both.cells[("passive", 1.0, "iso-C")]["rms_accel"]


@pytest.mark.tier2
def test_tier2_skyhook_and_lqr_files_run_in_qcar_ctrl_on_the_bus(procs: Procs) -> None:
    for name in ("skyhook_tuned", "lqr_tuned"):
        path = str(REPO / f"qcar_model/data/{name}.toml")
        g = load_gains(path)
        peer = procs.peer("steady", "--duration", "30", "--state", ",".join(map(str, X)))
        ctrl = procs.ctrl(path, "--allow-uncertified")
        import time

        time.sleep(1.0)
        ctrl.send_signal(signal.SIGTERM)
        assert ctrl.wait(timeout=30) == 0
        peer.send_signal(signal.SIGTERM)
        seen = last_json(peer)
        active = [f for _, m, f in seen["forces"] if m == "ACTIVE"]
        want = float(np.clip(g.gains[0] @ np.array(X), -8000.0, 8000.0))  # the controller's force limit
        assert len(active) > 200 and all(abs(f - want) <= 0.25 + 1e-9 for f in active), (name, want, active[:3])


#: The issue's independent figures (ISO C, physical scaling, 20 s, seeds 0-2 of a random-walk road without the
#: low-frequency cut-off, the paper's masses and d(t)):
#: RMS body acceleration active / passive and peak stroke / zmax at m_a = 1, 0.3, 0.1.
ISSUE_TABLE = {
    "reliable": ((0.603, 0.46), (0.454, 0.27), (0.528, 0.24)),
    "paper_Ka": ((0.734, 1.11), (0.479, 0.23), (0.579, 0.28)),
    "skyhook_2500": ((0.591, 0.28), (0.771, 0.31), (0.895, 0.36)),
    "skyhook_5000": ((0.490, 0.24), (0.670, 0.30), (0.824, 0.34)),
}


def test_the_project_simulator_reproduces_the_independent_baseline_table_within_3_percent(
        tmp_path: Path, theorem2_gains: Path) -> None:
    files = [("reliable", load_gains(theorem2_gains)), ("paper_Ka", load_gains(KA))]
    for c in (2500, 5000):
        out = tmp_path / f"sky{c}.toml"
        assert synth("design", "--method", "skyhook", "--c", str(c), "-o", str(out)).returncode == 0
        files.append((f"skyhook_{c}", load_gains(out)))
    cmp = compare(files, paper_vehicle(), (1.0, 0.3, 0.1), ("iso-C",), [0, 1, 2], 20.0, low_cut=0.0, raw_seeds=True)
    for name, cells in ISSUE_TABLE.items():
        for f, (ratio, stroke) in zip((1.0, 0.3, 0.1), cells, strict=True):
            got = cmp.cells[(name, f, "iso-C")]
            assert got["accel_ratio"] == pytest.approx(ratio, rel=0.03), (name, f)
            assert got["peak_stroke_ratio"] == pytest.approx(stroke, rel=0.03, abs=0.006), (name, f)


def bench(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "hil.cli", *argv], capture_output=True, text=True, cwd=REPO)


def test_bench_compare_offline_prints_one_table_and_writes_json(tmp_path: Path) -> None:
    sky = str(REPO / "qcar_model/data/skyhook_tuned.toml")
    r = bench("--compare", str(KA), sky, "--offline-only", "--allow-uncertified", "--faults", "0.3,1",
              "--roads", "iso-C", "--seeds", "2", "--duration", "2", "--out", str(tmp_path / "o"))
    assert r.returncode == 0, r.stderr
    assert r.stdout.count("iso-C") == 3 and "skyhook_tuned" in r.stdout and "m_a = 0.3" in r.stdout
    doc = json.loads((tmp_path / "o/compare.json").read_text())
    assert doc["bus"] is None and {c["controller"] for c in doc["offline"]["cells"]} == {
        "passive", "paper_Ka", "skyhook_tuned"}
    # uncertified files need the flag, as qcar-ctrl does; bad lists say which
    for argv, needle in ((["--compare", sky], "allow-uncertified"),
                         (["--compare", sky, "--allow-uncertified", "--roads", "iso-Q"], "iso-Q"),
                         (["--compare", sky, "--allow-uncertified", "--faults", "x"], "--faults"),
                         (["--compare", sky, "--gains", sky], "not both")):
        r = bench(*argv, "--offline-only", "--out", str(tmp_path / "bad"))
        assert r.returncode == 2 and needle in r.stderr, (argv, r.stderr)
    r = bench("--compare", sky, "--offline-only", "--allow-uncertified", "--faults", "1", "--roads", "bump",
              "--seeds", "1", "--duration", "2", "--json", "--out", str(tmp_path / "j"))
    assert r.returncode == 0 and json.loads(r.stdout)["offline"]["roads"] == ["bump"]


@pytest.mark.tier2
def test_tier2_bench_compare_runs_each_controller_on_the_bus_beside_its_offline_run(
        tmp_path: Path, netns: object) -> None:
    scenario = tmp_path / "short.toml"
    scenario.write_text((REPO / "plant_emulator/scenarios/iso_c_physical.toml").read_text()
                        .replace("duration = 10.0", "duration = 2.0"))
    sky = str(REPO / "qcar_model/data/skyhook_tuned.toml")
    r = bench("--compare", str(KA), sky, "--allow-uncertified", "--scenario", str(scenario), "--faults", "0.3",
              "--roads", "iso-C", "--seeds", "1", "--duration", "2", "--out", str(tmp_path / "o"))
    assert r.returncode in (0, 3), r.stderr  # 3: a bus run was INVALID (the plant overran), said in the table
    doc = json.loads((tmp_path / "o/compare.json").read_text())
    runs = doc["bus"]["runs"]
    assert [x["controller"] for x in runs] == ["paper_Ka", "skyhook_tuned"]
    assert "on the bus, scenario" in r.stdout
    for x in runs:
        assert x["bus"].startswith("udp_multicast")  # two OS processes in a private namespace
        assert (Path(x["out"]) / "bench.json").exists()
        if x["valid"]:
            assert abs(x["bus_vs_offline"]) < 0.10, x["bus_vs_offline"]
