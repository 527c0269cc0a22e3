"""The full-vehicle model (7 DOF), its roads, its compiled offline loop and the comfort weightings.

Independent checks: the body modes against Gillespie's bounce-pitch and roll formulas on
the ride rates, the matrices against the Hessians of the energies, the static loads
against the lever rule, the kernel against an exact (matrix exponential) simulation of
the linear state-space model, the weighting against ISO 2631-1's table.
"""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
from scipy.linalg import expm

from plant_emulator.fullcar import (
    CornerActuator,
    FullCarError,
    iso2631_weight,
    simulate,
    track_roads,
    weighting_tf,
)
from qcar_model.fullcar import CORNERS, load_full_vehicle
from qcar_model.vehicle import VehicleFileError

CAR = load_full_vehicle()


def ride_rate(ks: float, kt: float) -> float:
    return ks * kt / (ks + kt)


def test_body_modes_match_gillespie_on_the_ride_rates() -> None:
    """Bounce-pitch (Gillespie 1992, eq. 5-xx) and roll of the body on its ride rates, within 3 %."""
    kf = 2 * ride_rate(CAR.front.ks, CAR.front.kt)
    kr = 2 * ride_rate(CAR.rear.ks, CAR.rear.kt)
    m, b, c = CAR.ms, CAR.a, CAR.b
    k2 = CAR.iy / m  # radius of gyration squared
    alpha = (kf + kr) / m
    beta = (kr * c - kf * b) / m
    gamma = (kf * b**2 + kr * c**2) / (m * k2)
    root = math.sqrt((alpha - gamma) ** 2 / 4 + beta**2 / k2)
    low, high = (math.sqrt((alpha + gamma) / 2 + s * root) / (2 * math.pi) for s in (-1, 1))
    roll = math.sqrt((kf / 2 * CAR.track_front**2 / 2 + kr / 2 * CAR.track_rear**2 / 2) / CAR.ix) / (2 * math.pi)
    modes = dict(CAR.modes()[:3])
    assert set(modes) == {"heave", "pitch", "roll"}
    assert modes["heave"] == pytest.approx(low, rel=0.03)
    assert modes["pitch"] == pytest.approx(high, rel=0.03)
    assert modes["roll"] == pytest.approx(roll, rel=0.03)
    assert 0.8 < modes["heave"] < 1.6 and 9 < CAR.modes()[3][1] < 14  # a passenger car: ~1 Hz body, ~11 Hz hop


def test_matrices_are_the_hessians_of_the_energies() -> None:
    """K and C from the potential energy and the dissipation function, M from the kinetic energy."""
    xy = [(CAR.a, CAR.track_front / 2), (CAR.a, -CAR.track_front / 2),
          (-CAR.b, CAR.track_rear / 2), (-CAR.b, -CAR.track_rear / 2)]

    def energy(q: np.ndarray, soft: str, hard: str) -> float:
        e = 0.0
        for i, (x, y) in enumerate(xy):
            ax = CAR.front if i < 2 else CAR.rear
            zs = q[0] + x * q[1] + y * q[2]
            e += 0.5 * getattr(ax, soft) * (zs - q[3 + i]) ** 2 + 0.5 * getattr(ax, hard) * q[3 + i] ** 2
        return e

    def hessian(f) -> np.ndarray:  # type: ignore[no-untyped-def]
        H = np.zeros((7, 7))
        eps = 1e-3
        for i in range(7):
            for j in range(7):
                def at(di: float, dj: float, i: int = i, j: int = j) -> float:
                    q = np.zeros(7)
                    q[i] += di
                    q[j] += dj
                    return float(f(q))
                H[i, j] = (at(eps, eps) - at(eps, -eps) - at(-eps, eps) + at(-eps, -eps)) / (4 * eps**2)
        return H

    M, C, K = CAR.matrices()
    np.testing.assert_allclose(K, hessian(lambda q: energy(q, "ks", "kt")), rtol=1e-6, atol=1e-3)
    np.testing.assert_allclose(C, hessian(lambda q: energy(q, "cs", "ct")), rtol=1e-6, atol=1e-3)
    np.testing.assert_allclose(np.diag(M), [CAR.ms, CAR.iy, CAR.ix, 40.0, 40.0, 35.5, 35.5])


def test_static_loads_follow_the_lever_rule() -> None:
    stroke, tyre = CAR.static_deflections()
    w = CAR.ms * CAR.g
    front = w * CAR.b / (CAR.a + CAR.b) / 2
    rear = w * CAR.a / (CAR.a + CAR.b) / 2
    spring = CAR.per_corner("ks") * stroke
    np.testing.assert_allclose(spring, [front, front, rear, rear], rtol=1e-9)
    np.testing.assert_allclose(CAR.per_corner("kt") * tyre, spring + CAR.per_corner("mu") * CAR.g, rtol=1e-9)
    assert float(np.sum(CAR.per_corner("kt") * tyre)) == pytest.approx(w + 2 * (40.0 + 35.5) * CAR.g, rel=1e-9)


def test_corner_vehicles_are_quarter_cars_of_their_axle() -> None:
    fl, rr = CAR.corner_vehicle(0), CAR.corner_vehicle(3)
    assert (fl.ks, fl.cs, rr.ks, rr.cs) == (19960.0, 1290.0, 17500.0, 1620.0)
    ms_fl = 1460.0 * 1.803 / 2.814 / 2
    assert (fl.ms_min + fl.ms_max) / 2 == pytest.approx(ms_fl)
    assert fl.ms_max / fl.ms_min == pytest.approx(1.1 / 0.9)
    assert rr.mu_min < 35.5 < rr.mu_max and fl.ms_min > rr.ms_max  # front and rear differ


def test_bad_full_vehicle_file_is_one_line(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from importlib import resources

    good = resources.files("qcar_model").joinpath("data/full_vehicle.toml").read_text()
    for old, new, field in (("ix = 460.0", "ix = -1.0", "vehicle.ix"), ("mu = 35.5", "mu = 'x'", "rear.mu"),
                            ("[premise]", "[premise]\nspread = 1", "premise.spread")):
        p = tmp_path / "car.toml"
        p.write_text(good.replace(old, new, 1))
        with pytest.raises(VehicleFileError, match=field.replace(".", r"\.")) as exc:
            load_full_vehicle(p)
        assert "\n" not in str(exc.value) and str(p) in str(exc.value)


def _reference(w: np.ndarray, h: float, forces: np.ndarray) -> np.ndarray:
    """Exact simulation of the linear model with inputs held over each sub-step: body accelerations."""
    A, Bu, Bw = CAR.state_space()
    n = A.shape[0]
    Mx = np.zeros((n + 8, n + 8))
    Mx[:n, :n], Mx[:n, n:n + 4], Mx[:n, n + 4:] = A, Bu, Bw
    Ad = expm(Mx * h)[:n]
    x = np.zeros(n)
    acc = np.zeros((w.shape[0], 3))
    for k in range(w.shape[0]):
        x = Ad @ np.concatenate([x, forces[k], w[k]])
        acc[k] = (A @ x + Bu @ forces[k] + Bw @ w[k])[7:10]
    return acc


def test_kernel_matches_the_exact_linear_model_passive_and_active() -> None:
    h, nsub, period = 5e-4, 2, 1e-3
    w = track_roads(CAR, "iso", 35 / 3.6, 2.0, h, seed=4, grade="C")
    passive = simulate(CAR, w, None, [CornerActuator() for _ in range(4)], period, nsub)
    ref = _reference(w, h, np.zeros((w.shape[0], 4)))[nsub - 1::nsub]
    scale = np.sqrt(np.mean(ref**2, axis=0))
    assert np.max(np.abs(passive.body_acc - ref) / scale) < 2e-3

    # active: a 3 ms delay (a whole number of frames), no lag: the force is held over each frame
    K = np.tile([3000.0, -2000.0, -1500.0, 200.0], (4, 1))
    acts = [CornerActuator(delay=0.003) for _ in range(4)]
    act = simulate(CAR, w, K, acts, period, nsub)
    # the reference applies the kernel's own commands: force = K x at t_k, applied from t_k + 3 ms
    f = act.corner[:, :, 2]  # applied force at frame k's end: the one held over frame k
    forces = np.repeat(f, nsub, axis=0)
    ref = _reference(w, h, forces)[nsub - 1::nsub]
    scale = np.sqrt(np.mean(ref**2, axis=0))
    assert np.max(np.abs(act.body_acc - ref) / scale) < 5e-3
    assert np.max(np.abs(f)) > 50  # the controllers did act


def test_a_failed_corner_applies_its_share_of_the_command() -> None:
    h = 5e-4
    w = track_roads(CAR, "iso", 35 / 3.6, 6.0, h, seed=5, grade="D")
    K = np.tile([0.0, 0.0, -3000.0, 0.0], (4, 1))  # skyhook on every corner
    fault = ((0.0, 1.0), (3.0, 0.1))
    acts = [CornerActuator(delay=0.005, lag_tau=0.002, limit=8000.0, fault=fault if c == 0 else ((0.0, 1.0),))
            for c in range(4)]
    r = simulate(CAR, w, K, acts)
    healthy = simulate(CAR, w, K, [CornerActuator(delay=0.005, lag_tau=0.002, limit=8000.0) for _ in range(4)])
    fl_after = np.sqrt(np.mean(r.corner[3100:, 0, 2] ** 2))
    fl_healthy = np.sqrt(np.mean(healthy.corner[3100:, 0, 2] ** 2))
    assert 0.05 < fl_after / fl_healthy < 0.2  # the failed corner gives about a tenth of the force
    np.testing.assert_array_equal(r.corner[:2999], healthy.corner[:2999])  # identical before the fault
    assert np.all(np.isfinite(r.body_acc)) and r.scores()["FR_force_rms"] > 0


def test_rear_road_is_the_front_road_later_and_tracks_are_partly_coherent() -> None:
    from scipy.signal import coherence

    h, speed = 1e-3, 35 / 3.6
    w = track_roads(CAR, "iso", speed, 120.0, h, seed=9, grade="C")
    lag = CAR.wheelbase / speed  # 0.289 s at 35 km/h
    z = np.vstack([np.zeros((1, 4)), np.cumsum(w, axis=0) * h])  # heights at the sub-step edges
    t = h * np.arange(z.shape[0])
    for rear, front in ((2, 0), (3, 1)):
        np.testing.assert_allclose(z[:, rear], np.interp(t - lag, t, z[:, front], left=0.0),
                                   atol=1e-9 + 1e-6 * float(np.std(z[:, front])))
    f, c = coherence(w[:, 0], w[:, 1], fs=1 / h, nperseg=4096)
    for n in (0.05, 0.15):  # spatial frequency, 1/m
        k = int(np.argmin(np.abs(f - n * speed)))
        want = math.exp(-n / 0.15) ** 2
        assert abs(float(np.mean(c[k - 2:k + 3])) - want) < 0.12
    bump = track_roads(CAR, "bump", speed, 4.0, h, bump_side="left")
    assert np.all(bump[:, [1, 3]] == 0) and np.max(np.cumsum(bump[:, 0]) * h) == pytest.approx(0.05, rel=1e-3)


#: ISO 2631-1:1997 weighting factors x 1000 at one-third octave centres, typed from the standard:
#: Wk from Table 3, We (rotational) from Table 4. Not derived from the filters under test.
WK_TABLE = {0.1: 31.2, 0.2: 121, 0.5: 418, 1.0: 482, 2.0: 531, 4.0: 967, 8.0: 1036, 16.0: 768, 31.5: 405}
WE_TABLE = {0.1: 62.5, 0.2: 245, 0.5: 862, 0.8: 941, 1.0: 880, 1.25: 772, 1.6: 632, 2.0: 512, 4.0: 253,
            8.0: 125, 16.0: 62.5, 31.5: 31.6}


@pytest.mark.parametrize(("name", "table"), [("Wk", WK_TABLE), ("We", WE_TABLE)])
def test_iso2631_weightings_match_the_standard_table(name: str, table: dict[float, float]) -> None:
    """Each weighting's analog gain at the standard's one-third octave centres, to 2 % (the table's rounding
    and its 0.1 Hz factors' three digits). The pitch and roll modes (1.27, 1.45 Hz) sit where a high pass at
    1 Hz instead of 0.4 Hz would cut We by a third: this table catches that."""
    from scipy.signal import freqs

    b, a = weighting_tf(name)
    _, H = freqs(b, a, 2 * np.pi * np.array(list(table)))
    np.testing.assert_allclose(np.abs(H) * 1000, list(table.values()), rtol=0.02)
    # the sampled filter: a sine at the pitch mode comes out with the tabulated gain
    fs, f0 = 1000.0, 1.25 if name == "We" else 4.0
    t = np.arange(0, 40, 1 / fs)
    y = iso2631_weight(np.sin(2 * np.pi * f0 * t), fs, name)
    assert np.sqrt(2 * np.mean(y[20000:] ** 2)) * 1000 == pytest.approx(table[f0] if f0 in table else 967, rel=0.02)


def test_bad_runs_are_refused_in_one_line() -> None:
    w = np.zeros((200, 4))
    with pytest.raises(FullCarError, match="actuators"):
        simulate(CAR, w, None, [CornerActuator()] * 3)
    with pytest.raises(FullCarError, match=r"FL\.fault"):
        simulate(CAR, w, None, [CornerActuator(fault=((1.0, 0.5),))] + [CornerActuator()] * 3)
    with pytest.raises(FullCarError, match="gains"):
        simulate(CAR, w, np.full((4, 4), np.nan), [CornerActuator()] * 4)
    with pytest.raises(FullCarError, match="kind"):
        track_roads(CAR, "washboard", 10.0, 1.0, 1e-3)


def test_qcar_synth_designs_a_corner(tmp_path) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / "rl.toml"
    run = subprocess.run([sys.executable, "-m", "synth.cli", "design", "--method", "skyhook", "--c", "2000",
                          "--corner", "rl", "-o", str(out)], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    from qcar_model.gainsfile import load_gains

    g = load_gains(out)
    want = CAR.corner_vehicle(CORNERS.index("RL"))
    assert (g.vehicle.ks, g.vehicle.ms_min, g.vehicle.mu_max) == pytest.approx((want.ks, want.ms_min, want.mu_max))
