"""The vehicle-level law: its design model, its certificate, and its ride, each checked another way.

Independent oracles:
- the design model's passive poles against the 7-DOF model's own state space
  (:meth:`qcar_model.fullcar.FullVehicle.state_space`, generalised coordinates, not heights);
- the shipped law's closed loop rebuilt on that independent model at every certificate
  vertex: its poles, and its H-infinity norm from the road to the body accelerations by a
  frequency sweep, against the certificate's gamma (zero delay is inside [0, d-bar]);
- the compiled RK4 kernel (another code path again) with every corner's delay at d-bar minus
  the hold and two corners failed: the car comes to rest after a bump;
- the ride on held-out ISO roads against the passive car, in the kernel.
A tampered gain fails ``qcar-synth verify``.
"""

from __future__ import annotations

import dataclasses
import itertools
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from qcar_model.fullcar import CORNER_BLOCKS, CORNERS, load_full_vehicle
from qcar_model.gainsfile import GainsFileError, load_gains, with_hash
from qcar_model.vehiclegains import load_vehicle_gains, write_vehicle_gains
from synth.vehicle_certificate import D_SCALE
from synth.vehicle_model import vehicle_model

ROOT = Path(__file__).resolve().parents[1]
LAW = ROOT / "qcar_model" / "data" / "full_vehicle_law.toml"
CAR = load_full_vehicle()


def synth(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "synth.cli", *args], capture_output=True, text=True, timeout=300)


def test_design_model_has_the_seven_dof_models_poles() -> None:
    """Passive: the heights model (18 states with the lags) against the generalised-coordinate model (18 with the
    road, whose 4 integrators are dropped here) plus four lag poles at -1/tau."""
    A, _, _ = CAR.state_space()
    ref = np.concatenate([np.linalg.eigvals(A[:14, :14]), np.full(4, -1 / 0.002)])
    got = np.linalg.eigvals(vehicle_model(CAR, 0.002).A)
    np.testing.assert_allclose(np.sort_complex(got), np.sort_complex(ref), rtol=1e-9, atol=1e-9)


def test_the_design_road_is_the_benchs() -> None:
    from plant_emulator.roads import LOW_CUT_N
    from synth.vehicle_design import ROAD_CUT_N

    assert ROAD_CUT_N == LOW_CUT_N


def independent_loop(K: np.ndarray, payload: float, ma: np.ndarray, lag: float) -> tuple[np.ndarray, ...]:
    """The closed loop at zero delay on ``FullVehicle.state_space`` (coordinates q, q'; the road as an input):
    ``Acl`` and the maps from the road's heights and velocities (cm, dm/s) to heave, pitch and roll accelerations."""
    car = dataclasses.replace(CAR, ms=CAR.ms * payload, ix=CAR.ix * payload, iy=CAR.iy * payload)
    A, Bu, Bw = car.state_space()
    P = car.corner_map()
    # the four STATE frames from q (7), q' (7) and zr (4)
    Yq = np.zeros((16, 14))
    Yr = np.zeros((16, 4))
    for c in range(4):
        Yq[4 * c, :3], Yq[4 * c, 3 + c] = P[c], -1.0
        Yq[4 * c + 1, 3 + c], Yr[4 * c + 1, c] = 1.0, -1.0
        Yq[4 * c + 2, 7:10] = P[c]
        Yq[4 * c + 3, 10 + c] = 1.0
    n = 14 + 4
    Acl = np.zeros((n, n))
    Acl[:14, :14] = A[:14, :14]
    Acl[:14, 14:] = Bu[:14] @ np.diag(ma)
    Acl[14:, :14] = K @ Yq / lag
    Acl[14:, 14:] = -np.eye(4) / lag
    Bd = np.zeros((n, 8))
    Bd[:14, :4] = A[:14, 14:18]
    Bd[14:, :4] = K @ Yr / lag
    Bd[:14, 4:] = Bw[:14]
    Bd = Bd * D_SCALE[None, :]
    Cz = np.hstack([Acl[7:10], np.zeros((3, 0))])
    return Acl, Bd, Cz


def hinf(Acl: np.ndarray, Bd: np.ndarray, Cz: np.ndarray) -> float:
    w = np.concatenate([np.logspace(-1, 3.5, 900), 2 * np.pi * np.linspace(0.5, 20, 400)])
    n = Acl.shape[0]
    return max(float(np.linalg.svd(Cz @ np.linalg.solve(1j * x * np.eye(n) - Acl, Bd), compute_uv=False)[0])
               for x in w)


@pytest.fixture(scope="module")
def law() -> object:
    return load_vehicle_gains(LAW)


def test_shipped_law_verifies() -> None:
    r = synth("verify", str(LAW))
    assert r.returncode == 0, r.stderr
    assert "certificate holds at all 32 vertices" in r.stdout
    assert "decentralised fallback; certificate holds at all 32 vertices (each corner's m_a in [0, 1])" in r.stdout


@pytest.mark.parametrize("which", ["law", "fallback"])
def test_certificate_agrees_with_an_independent_closed_loop(law: object, which: str) -> None:
    """Every vertex of the box: poles in the left half plane and ||T_dz||_inf <= gamma at zero delay, computed on
    the generalised-coordinate model with a frequency sweep (no LMI, no code shared with the certificate). The
    fallback's box reaches m_a = 0: a corner whose controller stopped."""
    g = law  # type: ignore[assignment]
    K, floor, gamma = (g.K, g.fault_min, g.gamma) if which == "law" else (
        g.fallback.K, g.fallback.fault_min, g.fallback.gamma)
    worst = 0.0
    for payload in (1 - g.payload_spread, 1 + g.payload_spread):
        for ma in itertools.product((floor, 1.0), repeat=4):
            Acl, Bd, Cz = independent_loop(K, payload, np.array(ma), g.lag_tau_s)
            assert np.max(np.linalg.eigvals(Acl).real) < -0.5
            worst = max(worst, hinf(Acl, Bd, Cz))
    assert worst <= gamma
    assert worst > 0.4 * gamma  # the bound is not vacuous: it is within a factor 2.5 of the delay-free gain


def test_the_kernel_with_the_full_delay_and_two_failed_corners_comes_to_rest(law: object) -> None:
    """The compiled kernel (its own RK4, zero-order hold and per-corner delay): after a bump, with FL and RR at
    the fault floor and every actuator delayed by d-bar less the one period of hold the kernel adds itself."""
    from plant_emulator.fullcar import CornerActuator, simulate, track_roads

    g = law  # type: ignore[assignment]
    w = track_roads(CAR, "bump", 35 / 3.6, 8.0, 5e-4, bump_side="left")
    acts = [CornerActuator(delay=g.dbar_s - 0.001, lag_tau=g.lag_tau_s, limit=8000.0,
                           fault=((0.0, g.fault_min if c in ("FL", "RR") else 1.0),)) for c in CORNERS]
    r = simulate(CAR, w, g.K, acts)
    acc = np.abs(r.body_acc)
    assert np.max(acc[-1000:]) < 1e-3 * np.max(acc)


@pytest.mark.parametrize(("grade", "speed", "seed"), [("C", 35.0, 201), ("D", 70.0, 202)])
@pytest.mark.parametrize("which", ["law", "fallback"])
def test_the_law_rides_better_than_passive_on_held_out_roads(law: object, grade: str, speed: float, seed: int,
                                                             which: str) -> None:
    """Seeds no design saw; ISO 2631-1 weighted heave, pitch and roll against the passive car, 5 ms delay. The
    fallback alone too: every figure below passive."""
    from plant_emulator.fullcar import FullScenario, simulate

    g = law  # type: ignore[assignment]
    K = g.K if which == "law" else g.fallback.K
    sc = FullScenario("held_out", grade=grade, seed=seed, speed=speed / 3.6, duration=20.0)
    w = sc.roads(CAR, 5e-4)
    p = simulate(CAR, w, None, sc.corner_actuators()).scores()
    a = simulate(CAR, w, K, sc.corner_actuators()).scores()
    limits = (("heave", 0.95), ("pitch", 0.7), ("roll", 0.8)) if which == "law" else (
        ("heave", 1.0), ("pitch", 1.0), ("roll", 1.0))
    for axis, limit in limits:
        assert a[f"{axis}_w_rms"] < limit * p[f"{axis}_w_rms"], axis
    # ISO D at 70 km/h takes the passive car near its stops too: the law may not use more stroke than it
    peak = max(a[f"{c}_stroke_peak"] for c in CORNERS)
    assert peak < max(0.9, 1.1 * max(p[f"{c}_stroke_peak"] for c in CORNERS)), peak


def test_a_tampered_gain_fails_verify(tmp_path: Path) -> None:
    data = tomllib.loads(LAW.read_text())
    data["gain"][0][6] *= 3.0  # FL's command on FR's body velocity, re-hashed so only the certificate can tell
    bad = tmp_path / "tampered.toml"
    write_vehicle_gains(bad, with_hash({k: v for k, v in data.items() if k != "content_hash"}))
    r = synth("verify", str(bad))
    assert r.returncode == 1
    assert "the LMI fails at payload" in r.stderr
    data["gain"][0][6] /= 3.0
    data["design"]["gamma"] *= 0.5  # a bound the certificate does not give
    write_vehicle_gains(bad, with_hash({k: v for k, v in data.items() if k != "content_hash"}))
    assert synth("verify", str(bad)).returncode == 1


def test_a_tampered_fallback_fails_verify_and_a_coupled_one_is_refused(tmp_path: Path) -> None:
    data = tomllib.loads(LAW.read_text())
    data["fallback"]["gain"][2][9] *= 4.0  # RL's own tyre-deflection gain: block diagonal still, not certified
    bad = tmp_path / "tampered.toml"
    write_vehicle_gains(bad, with_hash({k: v for k, v in data.items() if k != "content_hash"}))
    r = synth("verify", str(bad))
    assert r.returncode == 1 and "fallback: certificate: the LMI fails" in r.stderr
    data["fallback"]["gain"][2][0] = 100.0  # RL's fallback reading FL's STATE
    with pytest.raises(GainsFileError, match=r"fallback\.gain\[2\]\[0\]: must be 0"):
        write_vehicle_gains(bad, with_hash({k: v for k, v in data.items() if k != "content_hash"}))


def test_the_quarter_car_reader_refuses_a_vehicle_law_by_name() -> None:
    with pytest.raises(GainsFileError, match=r"kind: a vehicle law for four corners.*as --vehicle-law"):
        load_gains(LAW)


def test_vehicle_design_refuses_a_corner(tmp_path: Path) -> None:
    r = synth("design", "--method", "vehicle", "--corner", "FL", "-o", str(tmp_path / "x.toml"))
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "--corner" in r.stderr
    assert not (tmp_path / "x.toml").exists()


def test_the_cost_gradient_matches_finite_differences() -> None:
    """The Levine-Athans gradient (two Lyapunov solves) against central differences of the cost, at a gain near
    the shipped law's, for several entries of either kind (a displacement and a velocity column, own and cross).
    The step is 0.3 % of the entry: the Lyapunov solves' rounding (~1e-9 of J) swamps smaller ones. Each entry
    agrees to 1 % of the gradient's largest entry (the large ones to 0.2 %; the small ones carry the Gramians'
    rounding), which is what the search needs of a direction."""
    from synth.vehicle_design import CostWeights, cost_and_gradient

    g = load_vehicle_gains(LAW)
    K = 0.8 * g.K
    w = CostWeights(rate=0.003)
    _, grad = cost_and_gradient(CAR, K, weights=w)
    scale = float(np.max(np.abs(grad)))
    for i, j in ((0, 0), (0, 6), (2, 9), (3, 15), (1, 12)):
        h = 3e-3 * max(1000.0, abs(K[i, j]))
        Kp, Km = K.copy(), K.copy()
        Kp[i, j] += h
        Km[i, j] -= h
        fd = (cost_and_gradient(CAR, Kp, weights=w)[0] - cost_and_gradient(CAR, Km, weights=w)[0]) / (2 * h)
        assert abs(grad[i, j] - fd) < 1e-2 * scale, (i, j, grad[i, j], fd)
        assert np.sign(grad[i, j]) == np.sign(fd) or abs(fd) < 1e-2 * scale


def test_the_decentralised_design_stays_on_its_blocks() -> None:
    from synth.vehicle_design import CostWeights, design_vehicle_law

    d = design_vehicle_law(CAR, weights=CostWeights(rate=0.003), fault_floor=0.0, decentralised=True, max_iter=30)
    off = d.K * (1 - CORNER_BLOCKS)
    assert np.all(off == 0) and np.all(np.any(d.K != 0, axis=1))
    assert d.ratios["heave"] < 1.0


@pytest.mark.slow
def test_a_designed_law_certifies_and_its_certificate_checks(tmp_path: Path) -> None:
    """The design and certificate round trip (one rung of the ladder, ~90 s of SDP): what qcar-synth design does,
    checked by the numpy verifier."""
    from synth.vehicle_certificate import Box, check
    from synth.vehicle_cli import design_rung

    box = Box(dbar=0.007, fault_floor=0.1, payload_spread=CAR.sprung_spread, lag_tau=0.002)
    r = design_rung(CAR, box, 0.003, "CLARABEL")
    assert r.cert is not None, r.error
    assert check(CAR, box, r.design.K, r.cert).worst_lmi < 0
    assert r.design.ratios["heave"] < 0.8
