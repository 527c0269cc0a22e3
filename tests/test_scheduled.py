"""The scheduled design (synth/scheduled.py): its algebra, its mismatch bound, a design on the van, its checks."""

from __future__ import annotations

import itertools
import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from qcar_model.gainsfile import dumps, load_gains, parse_gains, with_hash
from qcar_model.membership import membership_drift_bound, memberships
from synth.lmis import mismatch_vertices, scheduled_combinations

VAN = "qcar_model/data/van_vehicle.toml"
RNG = np.random.default_rng(7)


def test_the_mismatch_polytope_has_the_six_vertices_of_the_box_cut_by_sum_zero() -> None:
    d = 0.03
    verts = mismatch_vertices(d)
    assert len(set(verts)) == 6
    for e in verts:
        assert abs(sum(e)) < 1e-15 and all(abs(abs(x) - d) < 1e-15 for x in e)
    # every point of a fine grid of E (|e_k| <= d, sum e = 0) is a convex combination of them: a linear program
    assert _outside_hull(verts, _mismatch_grid(d)) == []
    assert mismatch_vertices(0.0) == [(0.0, 0.0, 0.0, 0.0)]


def _mismatch_grid(d: float, n: int = 9) -> list[tuple[float, ...]]:
    """A grid of the mismatch set E: e1..e3 on a grid of [-d, d], e4 = -(e1 + e2 + e3) within [-d, d] too."""
    pts = [(*e, -sum(e)) for e in itertools.product(np.linspace(-d, d, n), repeat=3)]
    return [p for p in pts if abs(p[3]) <= d + 1e-12]


def _outside_hull(verts: list[tuple[float, ...]], points: list[tuple[float, ...]]) -> list[tuple[float, ...]]:
    """The points that are no convex combination of ``verts``: for each, the LP lambda >= 0, sum lambda = 1,
    sum lambda_i v_i = p has no solution (scipy's HiGHS)."""
    from scipy.optimize import linprog

    V = np.array(verts, dtype=float).T  # 4 x n
    A_eq = np.vstack([V, np.ones((1, V.shape[1]))])
    out = []
    for p in points:
        r = linprog(np.zeros(V.shape[1]), A_eq=A_eq, b_eq=np.array([*p, 1.0]), bounds=(0, None), method="highs")
        if r.status != 0:
            out.append(p)
    return out


def test_the_hull_check_fails_a_polytope_missing_a_vertex() -> None:
    """The LP above can fail: with one vertex dropped, the grid's points near it lie outside the hull."""
    d = 0.03
    verts = mismatch_vertices(d)
    grid = _mismatch_grid(d)
    for k in range(len(verts)):
        missing = _outside_hull(verts[:k] + verts[k + 1:], grid)
        # the dropped vertex is a grid point and an extreme point of E: no combination of the others reaches it
        assert any(np.allclose(p, verts[k], atol=1e-12) for p in missing), (k, missing)


def test_the_combinations_equal_the_closed_loop_sum_with_mismatched_weights() -> None:
    """sum_ij h_i (h_j + e_j) Xi_i(G_j), computed directly, equals the weighted sum of the design's LMIs."""
    n = 5
    C = [RNG.normal(size=(n, n)) for _ in range(4)]
    U = [RNG.normal(size=(n, 1)) for _ in range(4)]
    V = RNG.normal(size=(1, n))
    G = [RNG.normal(size=(1, 1)) for _ in range(4)]

    def xi(i: int, g: np.ndarray) -> np.ndarray:  # affine in the gain, like every pair matrix
        return C[i] + C[i].T + U[i] @ g @ V + (U[i] @ g @ V).T

    delta = 0.07
    combos = scheduled_combinations(delta)
    assert len(combos) == 6 * 10
    for v, e in enumerate(mismatch_vertices(delta)):
        h = RNG.dirichlet(np.ones(4))
        direct = sum(h[i] * (h[j] + e[j]) * xi(i, G[j]) for i in range(4) for j in range(4))
        mine = [c for c in combos if c[0].startswith(f"e{v + 1} ")]
        assert len(mine) == 10
        total = np.zeros((n, n))
        for label, members in mine:
            i, j = (int(x.split("=")[1]) - 1 for x in label.split()[1:])
            weight = h[i] ** 2 if i == j else h[i] * h[j]
            total += weight * sum(xi(a, sum(w * g for w, g in zip(ws, G, strict=True))) for a, ws in members)
        assert np.allclose(total, direct, atol=1e-12)


def test_the_membership_drift_bound_holds_on_random_mass_paths_and_is_nearly_reached() -> None:
    lo_s, hi_s, lo_u, hi_u, rs, ru, tau = 600.0, 1400.0, 80.0, 160.0, 50.0, 5.0, 0.03
    delta = membership_drift_bound(lo_s, hi_s, lo_u, hi_u, rs, ru, tau)
    worst = 0.0
    for _ in range(2000):
        ms, mu = RNG.uniform(lo_s, hi_s), RNG.uniform(lo_u, hi_u)
        ms2, mu2 = ms + RNG.uniform(-1, 1) * rs * tau, mu + RNG.uniform(-1, 1) * ru * tau
        h1 = np.array(memberships(ms, mu, lo_s, hi_s, lo_u, hi_u).h)
        h2 = np.array(memberships(ms2, mu2, lo_s, hi_s, lo_u, hi_u).h)
        worst = max(worst, float(np.max(np.abs(h1 - h2))))
    assert worst <= delta
    # the lightest corner moving at full rate in both masses comes close to the bound
    h1 = np.array(memberships(lo_s, lo_u, lo_s, hi_s, lo_u, hi_u).h)
    h2 = np.array(memberships(lo_s + rs * tau, lo_u + ru * tau, lo_s, hi_s, lo_u, hi_u).h)
    assert float(np.max(np.abs(h1 - h2))) > 0.95 * delta


@pytest.fixture(scope="module")
def van_scheduled(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    """`qcar-synth design --variant scheduled` on the van (standard method), as a user runs it."""
    out = tmp_path_factory.mktemp("sched") / "van.toml"
    r = subprocess.run([sys.executable, "-m", "synth.cli", "design", "--method", "standard", "--variant",
                        "scheduled", "--vehicle", VAN, "--mass-rate", "50,5", "-o", str(out)],
                       capture_output=True, text=True, timeout=1500, env=dict(os.environ, PYTHONUNBUFFERED="1"))
    assert r.returncode == 0, r.stderr[-3000:]
    return out, r.stdout


@pytest.mark.slow
def test_a_scheduled_van_design_has_distinct_rule_gains_a_lower_gamma_and_a_certified_fallback(
        van_scheduled: tuple[Path, str]) -> None:
    path, stdout = van_scheduled
    g = load_gains(path)
    d = g.design
    assert d.variant == "scheduled" and d.certified
    assert d.mismatch == pytest.approx(membership_drift_bound(600, 1400, 80, 160, 50, 5, d.dbar_s + 0.02))
    K = g.gains
    assert float(np.max(np.abs(K - K.mean(axis=0)))) > 0.05 * float(np.max(np.abs(K)))  # the gains really differ
    raw = tomllib.loads(path.read_text())
    common = raw["design"]["gamma_common_gain"]
    assert d.gamma is not None and d.gamma < common  # scheduling pays (how much: the closing note)
    assert g.fallback is not None and g.fallback.source == "[fallback]" and g.fallback.certified
    assert g.fallback.gamma == pytest.approx(common)
    assert "scheduled: delta" in stdout and "fallback K" in stdout
    v = subprocess.run([sys.executable, "-m", "synth.cli", "verify", str(path), "--json"], capture_output=True,
                       text=True, timeout=300)
    assert v.returncode == 0, v.stdout + v.stderr
    rep = json.loads(v.stdout)
    names = [f["name"] for f in rep["families"]]
    assert any(n.startswith("fallback: ") for n in names) and any("design LMIs" in n for n in names)


@pytest.mark.slow
def test_the_van_certificate_holds_for_the_closed_loop_sum_at_random_weights_and_mismatches(
        van_scheduled: tuple[Path, str]) -> None:
    """Independent of the combinations: sum_ij h_i h^d_j Xi_ij(cert) < 0 for random h and h^d within delta."""
    from synth.certificate import Certificate
    from synth.lmis import assemble_numpy, blocks, scaled_vertices, sizes_for, synthesis_terms
    from synth.verify import spec_of

    g = load_gains(van_scheduled[0])
    spec = spec_of(g)
    cert = Certificate.from_dict(g.raw["certificate"])
    sc = cert.scaling
    verts = scaled_vertices(g.vehicle, sc)
    Ks = sc.to_scaled_gain(g.gains)
    sizes = sizes_for(spec)
    X = cert.Pbar
    xi = {(i, j, w): assemble_numpy(blocks(synthesis_terms(
        verts[i], spec, X, cert.Qbar[0], cert.Sbar[0] if cert.Sbar else np.zeros((4, 4)), cert.Rbar[0],
        cert.Mbar[0], cert.Nbar[0], spec.Ma0 * Ks[j:j + 1] @ X, cert.epsbar.get((w, 0, 0)), cert.gamma ** 2, w), sizes,
        float(np.sqrt(spec.dbar))), sizes) for i in range(4) for j in range(4) for w in "MN"}
    worst = -np.inf
    for _ in range(300):
        m, n = RNG.uniform(0, 1, 2)
        dm, dn = RNG.uniform(-1, 1, 2) * spec.mismatch / 2
        h = np.array(memberships_from_grades(m, n))
        hd = np.array(memberships_from_grades(float(np.clip(m + dm, 0, 1)), float(np.clip(n + dn, 0, 1))))
        assert np.max(np.abs(hd - h)) <= spec.mismatch + 1e-12
        for w in "MN":
            L = sum(h[i] * hd[j] * xi[(i, j, w)] for i in range(4) for j in range(4))
            worst = max(worst, float(np.max(np.linalg.eigvalsh(L))))
    assert worst < 0, worst


def memberships_from_grades(m1: float, n1: float) -> tuple[float, float, float, float]:
    return m1 * n1, m1 * (1 - n1), (1 - m1) * n1, (1 - m1) * (1 - n1)


@pytest.mark.slow
def test_verify_fails_a_scheduled_file_with_a_tampered_rule_gain_or_fallback(
        van_scheduled: tuple[Path, str], tmp_path: Path) -> None:
    from synth.verify import certificate_problem

    data = tomllib.loads(van_scheduled[0].read_text())
    data.pop("content_hash")
    bad = json.loads(json.dumps(data))
    bad["gains"][2] = [1.5 * x for x in bad["gains"][2]]
    problem = certificate_problem(parse_gains(with_hash(bad), "bad.toml"))
    assert problem is not None and "design LMIs" in problem
    bad = json.loads(json.dumps(data))
    bad["fallback"]["gain"] = [0.5 * x for x in bad["fallback"]["gain"]]
    problem = certificate_problem(parse_gains(with_hash(bad), "bad.toml"))
    assert problem is not None and problem.startswith("LMI fallback: ")
    (tmp_path / "ok.toml").write_text(dumps(with_hash(data)))
    assert certificate_problem(load_gains(tmp_path / "ok.toml")) is None
