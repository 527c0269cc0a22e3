"""The actuator-health estimate (controller/health.py): accuracy, steps, holding, bounds and forged frames.

The truth is the offline emulator's m_a(t); the estimator sees only what the bus carries
(quantised states, masses every 10 ms) and the controller's own commands.
"""

from __future__ import annotations

import math
import subprocess
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO, NetNS

from can_db import Corner, MassFrame, StateFrame, encode
from controller.core import ControllerParams, SuspensionController
from controller.health import EST_MAX, EST_MIN, RATE_MAX, HealthEstimator
from hil.health_eval import SETTLE_S, evaluate, from_bus_log, tolerance
from plant_emulator.offline import Pdc, simulate
from plant_emulator.profiles import Fault
from plant_emulator.scenario import load_scenario
from qcar_model.gainsfile import GainsFile, load_gains

KA = "qcar_model/data/paper_Ka.toml"
SCEN = "plant_emulator/scenarios/health_{}_iso_{}.toml"


@pytest.fixture(scope="module")
def ka() -> GainsFile:
    return load_gains(KA)


@pytest.mark.parametrize("grade", ["c", "d"])
@pytest.mark.parametrize("m_a", [1.0, 0.3, 0.1])
def test_constant_fault_is_estimated_within_the_band_after_two_seconds(ka: GainsFile, grade: str, m_a: float) -> None:
    setup = replace(load_scenario(SCEN.format("step_1_to_0.3", grade)).setup, fault=Fault.constant(m_a), duration=8.0)
    run = evaluate(setup, ka)
    after = run.t >= SETTLE_S
    err = np.abs(run.estimate[after] - m_a)
    assert run.within() >= 0.95, f"within {run.within():.3f}, max error {err.max():.3f}"
    assert float(np.mean(run.estimate[after])) == pytest.approx(m_a, abs=max(0.02, 0.05 * m_a))
    assert float(np.median(run.confidence[after])) > 0.5


@pytest.mark.parametrize("name, before, after", [("step_1_to_0.3", 1.0, 0.3), ("step_1_to_0.1", 1.0, 0.1),
                                                 ("step_0.1_to_1", 0.1, 1.0)])
def test_each_step_is_followed_to_90_percent_within_one_and_a_half_seconds(ka: GainsFile, name: str, before: float,
                                                                           after: float) -> None:
    setup = load_scenario(SCEN.format(name, "c")).setup
    run = evaluate(replace(setup, duration=9.0), ka)
    t90 = run.step_time(5.0, before, after)
    assert t90 <= 1.5, f"90 % of {before} -> {after} took {t90:.2f} s"
    # before the step it sat on the old value, and it never left the published range
    pre = (run.t > SETTLE_S) & (run.t < 5.0)
    assert np.all(np.abs(run.estimate[pre] - before) <= tolerance(before))
    assert np.all((run.estimate >= EST_MIN) & (run.estimate <= EST_MAX))
    # it moved no faster than the rate bound
    assert float(np.max(np.abs(np.diff(run.estimate)))) <= RATE_MAX * 1e-3 + 1e-12


def test_a_healthy_actuator_is_never_flagged_degraded_and_a_faulty_one_is(ka: GainsFile) -> None:
    healthy = evaluate(replace(load_scenario(SCEN.format("step_1_to_0.3", "c")).setup, fault=Fault.constant(1.0),
                               duration=20.0), ka)
    assert healthy.false_degraded_s() == 0.0 and not healthy.degraded.any()
    faulty = evaluate(load_scenario(SCEN.format("step_1_to_0.1", "d")).setup, ka)
    assert not faulty.degraded[faulty.t < 5.0].any() and faulty.degraded[faulty.t > 6.5].all()


def test_skipped_states_and_cycles_shift_nothing(ka: GainsFile) -> None:
    """A host that stalls: bursts of 1-8 frames, a fifth of the run, where no state arrived and no cycle ran."""
    setup = replace(load_scenario(SCEN.format("step_1_to_0.3", "c")).setup, fault=Fault.constant(0.5), duration=10.0)
    rng = np.random.default_rng(3)
    skip = np.zeros(setup.frames, dtype=bool)
    while skip.mean() < 0.2:
        k = int(rng.integers(100, setup.frames - 10))
        skip[k:k + int(rng.integers(1, 9))] = True
    run = evaluate(setup, ka, skip=skip)
    assert run.within() >= 0.95, run.within()
    assert float(np.mean(run.estimate[run.t >= SETTLE_S])) == pytest.approx(0.5, abs=0.03)


def _feed(est: HealthEstimator, n: int, u: float, usable: bool, x: tuple[float, float, float] = (0.0, 0.0, 0.0),
          ms: float = 973.0) -> list[float]:
    out = []
    t0 = est._t if math.isfinite(est._t) else 0.0
    for k in range(1, n + 1):
        t = t0 + k * est.period
        out.append(est.update(t, x[0], x[1], x[2], ms).m_a)
        est.command(t, u, usable)
    return out


def _excite(est: HealthEstimator, m_a: float, seconds: float, seed: int = 0, quiet_after: float = math.inf,
            usable: bool = True) -> list[float]:
    """A synthetic body obeying ms z̈s = -ks x1 - cs (x3 - x4) + m_a u(t - lag): the estimator's own model.

    After ``quiet_after`` s the road and the command stop (a smooth road): the body decays by itself.
    Returns the published estimate of every cycle.
    """
    rng = np.random.default_rng(seed)
    dt, ms = est.period, 973.0
    x1 = x3 = 0.0
    u_hist = [0.0] * (est.lag_cycles + 1)
    f = 0.0
    out = []
    t0 = est._t if math.isfinite(est._t) else 0.0
    for k in range(round(seconds / dt)):
        quiet = k * dt >= quiet_after
        t = t0 + (k + 1) * dt
        x4 = 0.0 if quiet else 0.05 * math.sin(2 * math.pi * 3.0 * k * dt)
        out.append(est.update(t, x1, x3, x4, ms).m_a)
        f = 0.0 if quiet else 0.98 * f + 60.0 * rng.standard_normal()  # a coloured command, ~300 N RMS
        u_hist.append(f)
        acc = (-est.ks * x1 - est.cs * (x3 - x4) + m_a * u_hist[-1 - est.lag_cycles]) / ms
        x3 += acc * dt
        x1 += x3 * dt  # x1 = zs - zu: the wheel's own motion is folded into x4 here (it is a regression test)
        est.command(t, f, usable)
    return out


def test_without_excitation_or_outside_active_the_estimate_holds_and_confidence_decays() -> None:
    est = HealthEstimator(42720.0, 1095.0, 1e-3, 0.01)
    m = _excite(est, 0.4, 10.0, quiet_after=6.0)  # a smooth road from 6 s on: no force, the body settles
    assert m[5999] == pytest.approx(0.4, abs=0.03)
    late = m[7000:]  # once the filtered force has decayed below the excitation threshold
    assert max(late) == min(late) and late[0] == pytest.approx(0.4, abs=0.03)
    assert not est.excited and est.confidence < 0.5
    est2 = HealthEstimator(42720.0, 1095.0, 1e-3, 0.01)
    _excite(est2, 0.4, 4.0)
    m = _excite(est2, 1.0, 4.0, seed=1, usable=False)  # big forces, but not ACTIVE (or saturated)
    settled = m[est2.lag_cycles + 1:]  # the commands still in the line from before were usable
    assert max(settled) == min(settled) == pytest.approx(0.4, abs=0.03) and not est2.excited


def test_the_estimate_never_leaves_its_bounds_nor_moves_faster_than_the_rate_bound() -> None:
    est = HealthEstimator(42720.0, 1095.0, 1e-3, 0.01)
    _excite(est, 2.0, 4.0)  # an actuator twice as strong as commanded: the raw fit says 2
    assert est.m_a == EST_MAX and est.bounded > 0
    est = HealthEstimator(42720.0, 1095.0, 1e-3, 0.01)
    _excite(est, -0.5, 4.0)  # a reversed actuator
    assert est.m_a == EST_MIN and est.bounded > 0


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_inputs_give_the_held_estimate(bad: float) -> None:
    est = HealthEstimator(42720.0, 1095.0, 1e-3, 0.01)
    _excite(est, 0.6, 5.0)
    m0 = est.m_a
    t = est._t
    for args in ((bad, 0.0, 0.0, 973.0), (0.0, bad, 0.0, 973.0), (0.0, 0.0, bad, 973.0), (0.0, 0.0, 0.0, bad)):
        t += 1e-3
        h = est.update(t, *args)
        assert h.m_a == m0 and not h.excited
        est.command(t, bad, True)  # a non-finite command is stored as 0 and never usable
    assert est.update(math.nan, 0.0, 0.0, 0.0, 973.0).m_a == m0  # nor a non-finite time
    assert est.rejected >= 5 and est.m_a == m0


def _trace_frames(setup_name: str, m_a: float, seconds: float) -> tuple[np.ndarray, np.ndarray]:
    setup = replace(load_scenario(SCEN.format(setup_name, "c")).setup, fault=Fault.constant(m_a), duration=seconds)
    _, tr = simulate(setup, Pdc.from_files([load_gains(KA)]), trace=True)
    assert tr is not None
    x = tr.arrays()["x"][:, :, 0]
    t = np.arange(x.shape[0]) * setup.period
    return np.vstack([np.zeros((1, 4)), x[:-1]]), np.asarray(setup.masses.at(t)[0]) * np.ones_like(t)


@pytest.mark.parametrize("forged", ["zero-mass", "full-scale-mass", "out-of-premise-mass", "full-scale-state"])
def test_forged_frames_that_pass_e2e_move_the_estimate_no_faster_than_its_bound_and_it_recovers(forged: str) -> None:
    """STATE and MASS frames with absurd values but valid CRCs and counters, 100 ms of them, mid-run."""
    x, ms = _trace_frames("step_1_to_0.3", 0.3, 10.0)
    c = SuspensionController(load_gains(KA), ControllerParams(Corner.FL, 1000.0))
    c.configure()
    c.activate(0.0)
    bad_from, bad_to = 5000, 5100
    est: list[float] = []
    for k in range(x.shape[0]):
        t = k * 1e-3
        xs, m = tuple(float(v) for v in x[k]), float(ms[k])
        if bad_from <= k < bad_to:
            if forged == "zero-mass":
                m = 0.0
            elif forged == "full-scale-mass":
                m = 6553.5
            elif forged == "out-of-premise-mass":
                m = 2000.0
            else:
                xs = (0.127, 0.127, 2.04, 4.09)  # the top of each STATE signal
        frames = [(*encode(StateFrame(*xs), Corner.FL, k % 16), t)]
        if k % 10 == 0:
            frames.append((*encode(MassFrame(m, 114.0), Corner.FL, (k // 10) % 16), t))
        c.update(t + 2e-4, 1e-3, frames)
        est.append(c.health.m_a)
    e = np.array(est)
    assert c.rejected() == 0  # they all passed the E2E check
    before = e[bad_from - 1]
    assert before == pytest.approx(0.3, abs=tolerance(0.3))
    window = e[bad_from: bad_to + 500]  # the forged frames and what the filters carry of them afterwards
    assert float(np.max(np.abs(window - before))) <= RATE_MAX * (bad_to + 500 - bad_from) * 1e-3 + 1e-9
    assert float(np.max(np.abs(np.diff(e)))) <= RATE_MAX * 1e-3 + 1e-12
    after = e[bad_to + 3000:]
    assert np.all(np.abs(after - 0.3) <= tolerance(0.3)), f"not recovered: {after.min():.3f}..{after.max():.3f}"


@pytest.mark.tier2
def test_tier2_on_the_bus_ctrl_health_follows_a_fault_step(netns: NetNS, child_env: dict[str, str],
                                                          tmp_path: Path) -> None:
    """qcar-ctrl and qcar-plant as processes: CTRL_HEALTH on the bus against PLANT_STATUS's truth (the bus log)."""
    out = tmp_path / "out"
    r = subprocess.run(netns.python("-m", "hil.cli", "--gains", KA, "--allow-uncertified", "--scenario",
                                    SCEN.format("step_1_to_0.1", "c"), "--out", str(out)),
                       capture_output=True, text=True, env=child_env, cwd=REPO, timeout=300)
    assert r.returncode in (0, 3), r.stderr  # 3: INVALID on a host in a storm; the estimate is judged anyway
    run = from_bus_log(str(out / "bus.log"))
    assert 0.015 <= float(np.median(np.diff(run.t))) <= 0.025  # CTRL_HEALTH every 20 ms
    pre = (run.t > 2.5) & (run.t < 5.0)
    assert float(np.mean(np.abs(run.estimate[pre] - 1.0) <= tolerance(1.0))) >= 0.9
    assert run.step_time(5.0, 1.0, 0.1) <= 2.0
    late = run.t > 8.0
    assert float(np.mean(np.abs(run.estimate[late] - 0.1) <= tolerance(0.1))) >= 0.9 and run.degraded[late].all()
    log = (out / "ctrl.log").read_text()
    assert log.count("actuator degraded") == 1 and "actuator recovered" not in log  # one line per change
