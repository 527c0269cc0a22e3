"""Tables II-IV: `qcar-plant table` against the paper (mean over 5 seeds, paper scaling)."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest

from plant_emulator.cli import main
from plant_emulator.table import GQS, METRICS, PAPER

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def rows() -> list[dict[str, object]]:
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["table", "--json"]) == 0
    return list(json.loads(buf.getvalue())["rows"])


def cell(rows: list[dict[str, object]], ctrl: str, gq: float) -> dict[str, object]:
    return next(r for r in rows if r["controller"] == ctrl and r["gq"] == gq)


def test_table_passive_column_within_20_percent_per_cell_and_10_on_average(rows: list[dict[str, object]]) -> None:
    errs = []
    for m in METRICS:
        for gq in GQS:
            ours = float(cell(rows, "passive", gq)[m])  # type: ignore[arg-type]
            paper = PAPER[m][gq][0]
            errs.append(abs(ours / paper - 1))
            assert ours == pytest.approx(paper, rel=0.20), (m, gq)
    assert len(errs) == 12 and float(np.mean(errs)) < 0.10


@pytest.mark.parametrize(("ctrl", "col"), [("paper_Ks", 1), ("paper_Ka", 2)])
def test_table_active_passive_ratios_within_10_percent_of_the_papers(rows: list[dict[str, object]], ctrl: str,
                                                                    col: int) -> None:
    for m in METRICS:
        for gq in GQS:
            ours = float(cell(rows, ctrl, gq)[m]) / float(cell(rows, "passive", gq)[m])  # type: ignore[arg-type]
            paper = PAPER[m][gq][col] / PAPER[m][gq][0]
            assert ours == pytest.approx(paper, rel=0.10), (ctrl, m, gq)


def test_table_rows_have_the_documented_shape_and_constraints_hold(rows: list[dict[str, object]]) -> None:
    assert len(rows) == 12
    for r in rows:
        assert {"gq", "controller", "fault", "rms_accel", "rms_stroke", "rms_tire"} <= set(r)
        assert r["stroke_ok"] and r["tire_ok"]
        assert r["fault"] == (None if r["controller"] == "passive" else 0.1)


@pytest.mark.parametrize("convention", ["paper", "physical"])
def test_table_rows_draw_independent_roads_so_they_are_not_proportional(convention: str) -> None:
    """Each roughness row has its own seeds (1000 r + s): the rows are no longer exact sqrt(4) = 2x copies."""
    from plant_emulator.table import row_seed, run_table

    run = run_table(seeds=2, duration=4.0, convention=convention)
    passive = [next(r for r in run.rows if r["controller"] == "passive" and r["gq"] == gq) for gq in GQS]
    for m in METRICS:
        ratios = [float(b[m]) / float(a[m]) for a, b in itertools.pairwise(passive)]
        assert all(abs(q - 2.0) > 1e-3 for q in ratios), (m, ratios)  # with shared seeds: 2.000000
    assert row_seed(3, 7) == 3007
    with pytest.raises(ValueError, match="per row"):
        row_seed(0, 1000)
