"""Membership functions and vertex matrices against the paper's definitions."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from qcar_model import memberships, paper_vehicle
from qcar_model.vehicle import Vehicle, VehicleFileError, load_vehicle
from qcar_model.vertices import plant_matrices, vertex_masses, vertices

V = paper_vehicle()
RANGE = (V.ms_min, V.ms_max, V.mu_min, V.mu_max)


def test_m1_is_one_at_the_lightest_sprung_mass() -> None:
    r = memberships(873.0, 104.0, *RANGE)
    assert r.h == pytest.approx((1.0, 0.0, 0.0, 0.0))
    assert memberships(1073.0, 124.0, *RANGE).h == pytest.approx((0.0, 0.0, 0.0, 1.0))
    assert memberships(873.0, 124.0, *RANGE).h == pytest.approx((0.0, 1.0, 0.0, 0.0))
    assert memberships(1073.0, 104.0, *RANGE).h == pytest.approx((0.0, 0.0, 1.0, 0.0))
    assert not r.clamped


def test_membership_reproduces_the_inverse_mass() -> None:
    # Sector nonlinearity: 1/ms = M1 / ms_min + M2 / ms_max exactly.
    for ms, mu in [(900.0, 110.0), (973.0, 114.0), (1050.0, 120.0)]:
        h = memberships(ms, mu, *RANGE).h
        m1, n1 = h[0] + h[1], h[0] + h[2]
        assert m1 / V.ms_min + (1 - m1) / V.ms_max == pytest.approx(1 / ms, rel=1e-12)
        assert n1 / V.mu_min + (1 - n1) / V.mu_max == pytest.approx(1 / mu, rel=1e-12)


@given(st.floats(-1e4, 1e4) | st.just(float("nan")), st.floats(-1e3, 1e3) | st.just(float("nan")))
def test_weights_are_a_partition_of_unity(ms: float, mu: float) -> None:
    r = memberships(ms, mu, *RANGE)
    assert all(h >= 0.0 for h in r.h)
    assert sum(r.h) == pytest.approx(1.0, abs=1e-12)
    assert r.ms_clamped == (not (V.ms_min <= ms <= V.ms_max))
    assert r.mu_clamped == (not (V.mu_min <= mu <= V.mu_max))


def test_out_of_range_masses_are_clamped_and_reported() -> None:
    r = memberships(700.0, 150.0, *RANGE)
    assert r.ms_clamped and r.mu_clamped and r.clamped
    assert r.h == memberships(873.0, 124.0, *RANGE).h


def eq1_accelerations(v: Vehicle, ms: float, mu: float, zs: float, zu: float, zr: float, dzs: float, dzu: float,
                      dzr: float, u: float) -> tuple[float, float]:
    """zs'' and zu'' straight from eq. (1)."""
    ddzu = (-u - v.cs * (dzu - dzs) - v.ks * (zu - zs) - v.kt * (zu - zr) - v.ct * (dzu - dzr)) / mu
    ddzs = (u - v.cs * (dzs - dzu) - v.ks * (zs - zu)) / ms
    return ddzs, ddzu


def test_state_space_matches_eq1() -> None:
    rng = np.random.default_rng(1)
    for _ in range(50):
        ms, mu = rng.uniform(873, 1073), rng.uniform(104, 124)
        zs, zu, zr, dzs, dzu, dzr, u = rng.normal(size=7) * [0.05, 0.02, 0.02, 0.3, 0.8, 0.5, 800]
        p = plant_matrices(V, ms, mu)
        x = np.array([zs - zu, zu - zr, dzs, dzu])
        dx = p.A @ x + p.B[:, 0] * u + p.B1[:, 0] * dzr
        ddzs, ddzu = eq1_accelerations(V, ms, mu, zs, zu, zr, dzs, dzu, dzr, u)
        np.testing.assert_allclose(dx, [dzs - dzu, dzu - dzr, ddzs, ddzu], rtol=1e-10, atol=1e-9)
        assert float(p.C1[0] @ x + p.D1[0, 0] * u) == pytest.approx(ddzs, rel=1e-10, abs=1e-9)
        np.testing.assert_allclose(p.C2 @ x, [x[0] / V.zmax, V.kt * x[1] / ((ms + mu) * V.g)])


def test_vertex_order_follows_the_rules() -> None:
    assert vertex_masses(V) == [(873.0, 104.0), (873.0, 124.0), (1073.0, 104.0), (1073.0, 124.0)]
    v1 = vertices(V)[0]
    assert v1.A[2, 0] == pytest.approx(-42720.0 / 873.0)
    assert v1.B[3, 0] == pytest.approx(-1 / 104.0)


def test_vehicle_file_errors_name_the_field(tmp_path: pytest.TempPathFactory) -> None:
    p = tmp_path / "v.toml"  # type: ignore[operator]
    p.write_text("[vehicle]\nks = 1\nkt = 1\ncs = 1\nct = 1\nzmax = 0.1\n[premise]\nms_min = 900\nms_max = 800\n"
                 "mu_min = 1\nmu_max = 2\n")
    with pytest.raises(VehicleFileError, match="ms_min"):
        load_vehicle(p)
    p.write_text("[vehicle]\nks = 'x'\n[premise]\n")
    with pytest.raises(VehicleFileError, match=r"vehicle\.ks"):
        load_vehicle(p)
