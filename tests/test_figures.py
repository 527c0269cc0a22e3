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
    # and they hold when measured here, from the plotted series, not from the lines figures.py prints
    for pair in ("3-4", "5-6", "7-8", "9-10"):
        with np.load(tmp_path / "f" / f"fig-{pair}.npz") as z:
            assert _paper_claims(dict(z)) == [], pair


def _paper_claims(d: dict[str, np.ndarray]) -> list[str]:
    """The paper's claims of Section V that fail on one figure pair's series (run 0 passive, 1.. active):
    every active run's peak body acceleration below passive's, |x1|/z_max < 1 and the tyre-load ratio < 1;
    with two active runs (K_s, K_a under delay and fault) K_a's peak acceleration below K_s's."""
    names = [str(n) for n in d["names"]]
    assert names[0] == "passive" and len(d["t"]) == len(d["accel_0"]) > 1000
    peak = {i: float(np.max(np.abs(d[f"accel_{i}"]))) for i in range(len(names))}
    failed = []
    for i in range(1, len(names)):
        if not peak[i] < peak[0]:
            failed.append(f"{names[i]}: peak acceleration {peak[i]:.3f} not below passive's {peak[0]:.3f}")
        if not float(np.max(np.abs(d[f"stroke_{i}"]))) < 1.0:
            failed.append(f"{names[i]}: stroke reaches z_max")
        if not float(np.max(np.abs(d[f"tyre_{i}"]))) < 1.0:
            failed.append(f"{names[i]}: the tyre-load ratio reaches 1")
    if len(names) == 3 and not peak[2] < peak[1]:
        failed.append(f"K_a's peak acceleration {peak[2]:.3f} not below K_s's {peak[1]:.3f}")
    return failed


def test_the_claim_check_fails_a_figure_off_by_10_percent() -> None:
    """The re-measurement can fail: series made 10 % worse than each claim's limit break that claim."""
    t = np.linspace(0.0, 10.0, 2001)
    wave = np.sin(t)
    good = {"t": t, "names": np.array(["passive", "active, K_s", "active, K_a (reliable)"]),
            "accel_0": 2.0 * wave, "accel_1": 1.5 * wave, "accel_2": 1.2 * wave,
            **{f"{k}_{i}": 0.5 * wave for k in ("stroke", "tyre") for i in range(3)}}
    assert _paper_claims(good) == []
    for key, scale in (("accel_1", 2.0 / 1.5 * 1.1), ("stroke_2", 1.0 / 0.5 * 1.1), ("tyre_1", 1.0 / 0.5 * 1.1),
                       ("accel_2", 1.5 / 1.2 * 1.1)):
        bad = {**good, key: good[key] * scale}
        assert len(_paper_claims(bad)) == 1, key


def test_figures_to_an_unwritable_folder_is_one_line_exit_2(tmp_path: Path) -> None:
    r = subprocess.run([sys.executable, "-m", "plant_emulator.cli", "figures", "--out", "/proc/qcar-figures"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--out" in r.stderr and "Traceback" not in r.stderr
