"""Emulator physics against closed forms and an independent scalar RK4."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.linalg import expm

from plant_emulator.offline import Passive, Pdc, simulate
from plant_emulator.physics import frame_maps, propagate
from plant_emulator.profiles import Delay, Fault, Masses
from plant_emulator.roads import SineRoad, iso_road
from plant_emulator.sim import QuarterCarSim, Setup
from qcar_model.gainsfile import load_gains
from qcar_model.vehicle import paper_vehicle
from qcar_model.vertices import plant_matrices

V = paper_vehicle()
FLAT = SineRoad(amplitudes=(), omegas=())


def test_at_rest_without_input_stays_exactly_at_zero() -> None:
    m, tr = simulate(Setup(V, road=FLAT, duration=1.0), Passive(1), trace=True)
    assert tr is not None
    assert np.all(tr.arrays()["x"] == 0.0)
    assert m.lane(0)["rms_accel"] == 0.0


def test_passive_free_response_matches_the_eigen_solution_of_A() -> None:
    ms, mu = 973.0, 114.0
    setup = Setup(V, road=FLAT, masses=Masses(ms, 0.0, mu, 0.0), duration=2.0)
    sim = QuarterCarSim(setup, lanes=1)
    x0 = np.array([0.02, -0.005, 0.1, -0.3])
    sim.x = x0[:, None].copy()
    A = plant_matrices(V, ms, mu).A
    lam, vec = np.linalg.eig(A)
    coef = np.linalg.solve(vec, x0)
    for _ in range(setup.frames):
        sim.advance()
    exact = (vec @ (coef * np.exp(lam * sim.t))).real
    assert np.allclose(sim.x[:, 0], exact, rtol=1e-7, atol=1e-10)
    assert np.allclose(exact, expm(A * sim.t) @ x0)  # the two closed forms agree
    assert np.all(lam.real < 0)


def _scalar_rk4(ms_f, mu_f, f_f, w_f, x, t, h):  # type: ignore[no-untyped-def]
    """Textbook RK4 of eq. (1) with plain floats, written independently of physics.py."""
    def rhs(tt, s):  # type: ignore[no-untyped-def]
        x1, x2, x3, x4 = s
        ms, mu, f, w = ms_f(tt), mu_f(tt), f_f(tt), w_f(tt)
        fs = V.ks * x1 + V.cs * (x3 - x4)
        return [x3 - x4, x4 - w, (f - fs) / ms, (fs - f - V.kt * x2 - V.ct * (x4 - w)) / mu]

    k1 = rhs(t, x)
    k2 = rhs(t + h / 2, [a + h / 2 * b for a, b in zip(x, k1, strict=True)])
    k3 = rhs(t + h / 2, [a + h / 2 * b for a, b in zip(x, k2, strict=True)])
    k4 = rhs(t + h, [a + h * b for a, b in zip(x, k3, strict=True)])
    return [a + h / 6 * (b + 2 * c + 2 * d + e) for a, b, c, d, e in zip(x, k1, k2, k3, k4, strict=True)]


def test_batched_maps_are_classical_rk4_of_the_time_varying_system() -> None:
    ms_f = lambda t: 973 + 100 * np.sin(40 * t)  # noqa: E731  (fast, so the variation matters)
    mu_f = lambda t: 114 + 10 * np.cos(30 * t)  # noqa: E731
    f_f = lambda t: 500 * np.sin(50 * t)  # noqa: E731
    w_f = lambda t: 0.3 * np.cos(20 * t)  # noqa: E731
    h, n = 1e-3, 50
    t0 = np.arange(n) * h
    st = t0[:, None] + h * np.array([0.0, 0.5, 1.0])
    maps = frame_maps(V, ms_f(st), mu_f(st), h)
    x = np.array([[0.01], [0.002], [0.0], [0.1]])
    got = propagate(x, maps, f_f(st)[..., None], w_f(st)[..., None])[:, 0]
    ref = [0.01, 0.002, 0.0, 0.1]
    for m in range(n):
        ref = _scalar_rk4(ms_f, mu_f, f_f, w_f, ref, m * h, h)
    assert np.allclose(got, ref, rtol=1e-12, atol=1e-15)


def test_halving_the_step_changes_results_by_less_than_0_1_percent() -> None:
    ka = load_gains("qcar_model/data/paper_Ka.toml")
    road = iso_road(256e-6, 35 / 3.6, 5.0, [3])
    out = []
    for sub in (10, 20):
        setup = Setup(V, road=road, fault=Fault.constant(0.3), delay=Delay(), duration=5.0, substeps=sub)
        m, _ = simulate(setup, Pdc.from_files([ka]))
        out.append(m.lane(0))
    for key in ("rms_accel", "rms_stroke", "rms_tire", "rms_force", "peak_accel"):
        assert out[1][key] == pytest.approx(out[0][key], rel=1e-3), key


def test_the_internal_step_is_10_kHz_at_any_bus_rate_unless_set() -> None:
    for period, sub in ((1e-3, 10), (2e-3, 20), (0.02, 200), (1 / 300, 34), (1e-4, 1)):
        s = Setup(V, period=period)
        assert s.steps == sub and s.internal_rate >= 10_000.0, period
    assert replace(Setup(V), period=0.02).steps == 200  # a --rate override keeps 10 kHz
    assert Setup(V, period=0.02, substeps=20).steps == 20  # an explicit count is kept
    with pytest.raises(ValueError, match="substeps"):
        Setup(V, substeps=-1)


def test_a_slow_bus_rate_integrates_exactly_like_the_default_one() -> None:
    # eq. (38) passive at 1 kHz and at 50 Hz bus period: with the default internal step both
    # take the same 0.1 ms RK4 steps, so the 50 Hz frame ends are the 1 kHz run's every 20th
    # state to rounding (10 steps per 20 ms frame, the old default, is ~1e-6 off)
    _, fine = simulate(Setup(V, duration=2.0), Passive(1), trace=True)
    _, slow = simulate(Setup(V, duration=2.0, period=0.02), Passive(1), trace=True)
    assert fine is not None and slow is not None
    xf, xs = fine.arrays()["x"][19::20], slow.arrays()["x"]
    assert xs.shape == xf.shape
    assert np.abs(xs - xf).max() <= 1e-12 * np.abs(xf).max()
