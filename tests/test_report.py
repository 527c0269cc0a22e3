"""``qcar-report``: a bench folder as an HTML page with figures; each figure is a real, non-blank PNG."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO

KA = REPO / "qcar_model/data/paper_Ka.toml"
FIGURES = ("accel", "psd", "constraints", "force", "modes", "latency", "memberships")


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
