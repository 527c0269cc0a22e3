"""``qcar-plant figures``: the paper's Figs. 3-10 as real PNGs, each beside the claim it checks, every claim held."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("matplotlib")


def test_figures_3_to_10_are_drawn_and_every_claim_of_the_paper_holds(tmp_path: Path) -> None:
    import matplotlib.image as mpimg

    r = subprocess.run([sys.executable, "-m", "plant_emulator.cli", "figures", "--out", str(tmp_path / "f")],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.strip().splitlines()
    claims = [ln for ln in lines if ln.startswith(("holds", "DOES NOT HOLD"))]
    assert len(claims) == 20 and all(ln.startswith("holds") for ln in claims), claims
    page = (tmp_path / "f" / "figures.html").read_text()
    assert page.count("data:image/png;base64,") == 8 and "20 of 20 claims hold" in page
    for n in range(3, 11):
        assert f"Fig. {n}" in page
        img = mpimg.imread(tmp_path / "f" / f"fig-{n}.png")
        h, w = img.shape[:2]
        assert w >= 600 and h >= 300, (n, w, h)
        gray = img[..., :3].mean(axis=2)
        assert float(np.var(gray)) > 1e-3 and float((gray < 0.9).mean()) > 0.01, f"fig {n}: blank"
    # the claims name measured values: K_a below K_s with delay and fault on both roads
    assert sum("K_a's maximum body acceleration below K_s's" in ln for ln in claims) == 2


def test_figures_to_an_unwritable_folder_is_one_line_exit_2(tmp_path: Path) -> None:
    r = subprocess.run([sys.executable, "-m", "plant_emulator.cli", "figures", "--out", "/proc/qcar-figures"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--out" in r.stderr and "Traceback" not in r.stderr
