"""``qcar-report``: a bench folder as an HTML page with figures; each figure is a real, non-blank PNG."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO

KA = REPO / "qcar_model/data/paper_Ka.toml"
FIGURES = ("accel", "psd", "constraints", "force", "health", "modes", "latency", "memberships")


@pytest.fixture(scope="module")
def bench_out(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A short in-process bench run (virtual bus): bench.json and bus.log."""
    out = tmp_path_factory.mktemp("bench")
    scenario = out / "short.toml"
    scenario.write_text((REPO / "plant_emulator/scenarios/iso_c_physical.toml").read_text()
                        .replace("duration = 10.0", "duration = 2.0"))
    r = subprocess.run([sys.executable, "-m", "hil.cli", "--gains", str(KA), "--allow-uncertified", "--in-process",
                        "--scenario", str(scenario), "--rate", "200", "--out", str(out / "run")],
                       capture_output=True, text=True, cwd=REPO)
    assert r.returncode in (0, 3), r.stderr
    assert (out / "run/bus.log").stat().st_size > 10_000
    return out / "run"


def test_the_report_writes_a_page_and_every_figure(bench_out: Path) -> None:
    import matplotlib.image as mpimg

    r = subprocess.run([sys.executable, "-m", "hil.report", str(bench_out)], capture_output=True, text=True,
                       cwd=REPO)
    assert r.returncode == 0, r.stderr
    page = (bench_out / "report.html").read_text()
    assert page.startswith("<!doctype html>") and page.count("data:image/png;base64,") == len(FIGURES)
    for needle in ("Scores", "Gains", "Versions", "no certificate", "active, on the bus"):
        assert needle in page, needle
    for name in FIGURES:
        png = bench_out / f"report-{name}.png"
        img = mpimg.imread(png)
        h, w = img.shape[:2]
        assert w >= 600 and h >= 150, (name, w, h)
        gray = img[..., :3].mean(axis=2)
        assert float(np.var(gray)) > 1e-3, f"{name}: blank"  # drawn, not an empty canvas
        assert float((gray < 0.9).mean()) > 0.01, f"{name}: almost nothing drawn"


def test_the_report_refuses_a_folder_that_is_not_a_bench_run(tmp_path: Path) -> None:
    r = subprocess.run([sys.executable, "-m", "hil.report", str(tmp_path)], capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 2 and "bench.json" in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert list(tmp_path.iterdir()) == []


def _simulated_growth(A: np.ndarray, BK: np.ndarray, d: float, T: float = 3.0, dt: float = 2e-5) -> float:
    """x' = A x + BK x(t - d) by explicit Euler: the last 0.2 s's peak over the middle 0.2 s's (independent of
    the frequency-domain margin)."""
    n, lag = int(T / dt), round(d / dt)
    x = np.zeros((n + 1, 4))
    x[:lag + 1] = [1e-3, 0.0, 0.0, 0.0]
    for k in range(lag, n):
        x[k + 1] = x[k] + dt * (A @ x[k] + BK @ x[k - lag])
    w = int(0.2 / dt)
    return float(np.abs(x[-w:, 0]).max() / np.abs(x[n // 2:n // 2 + w, 0]).max())


def test_the_design_report_shows_gamma_poles_and_a_delay_margin_a_simulation_confirms(
        theorem2_gains: Path, tmp_path: Path) -> None:
    import matplotlib.image as mpimg

    from qcar_model.gainsfile import load_gains
    from qcar_model.vertices import vertices
    from synth.report import delay_margin, fault_levels, response

    page = theorem2_gains.with_suffix(".html")  # qcar-synth design --report-html, in the session fixture
    assert page.exists() and "data:image/png;base64," in page.read_text()
    g = load_gains(theorem2_gains)
    assert fault_levels(g) == [0.1, 0.3, 0.5, 1.0]
    K = np.asarray(g.gains)
    for i, p in enumerate(vertices(g.vehicle)):
        for m in (0.1, 0.5):  # the certified range: every response under gamma at d-bar
            assert response(p.A, p.B, p.B1, p.C1, p.D1, K[i:i + 1], m, g.design.dbar_s).max() < g.design.gamma
    p = vertices(g.vehicle)[0]
    dm = delay_margin(p.A, p.B, K[0:1], 0.5)
    assert g.design.dbar_s < dm < 1.0  # the certificate holds to d-bar: the margin lies beyond it
    BK = 0.5 * p.B @ K[0:1]
    assert _simulated_growth(p.A, BK, 0.8 * dm) < 0.5 and _simulated_growth(p.A, BK, 1.25 * dm) > 2.0
    # any file, by the report command
    out = tmp_path / "ka.html"
    r = subprocess.run([sys.executable, "-m", "synth.cli", "report", str(KA), "--html", str(out)],
                       capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 0, r.stderr
    for name in ("freq", "poles"):
        img = mpimg.imread(tmp_path / f"ka-{name}.png")
        assert float(np.var(img[..., :3].mean(axis=2))) > 1e-3
    assert "no certificate" in out.read_text() and "delay margin" in out.read_text()
