"""Delay buffer, fault profiles, force limit, lag and command timeout (times injected)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from plant_emulator.actuator import Actuator, ActuatorConfig, DelayLine
from plant_emulator.profiles import Delay, DelayTable, Fault, ProfileError

D = 0.005


def step_actuator(config: ActuatorConfig | None = None) -> Actuator:
    act = Actuator(Delay(D, 0.0), Fault(), config or ActuatorConfig())
    for k in range(11):  # 0 N up to t = 10 ms, 100 N from t = 11 ms on, 1 ms samples
        act.command(k * 1e-3, 0.0)
    for k in range(11, 40):
        act.command(k * 1e-3, 100.0)
    return act


def test_a_step_command_appears_exactly_d_later() -> None:
    act = step_actuator()
    f = act.applied(np.array([0.0, 0.0159, 0.016, 0.030]))[:, 0]
    # the last 0 N sample is at 10 ms, the first 100 N sample at 11 ms: the step is
    # fully applied at 11 ms + d = 16 ms and not before 10 ms + d = 15 ms
    assert f[0] == 0.0
    assert 0.0 < f[1] < 100.0
    assert f[2] == 100.0 and f[3] == 100.0
    assert act.applied(np.array([0.015]))[0, 0] == 0.0


def test_delay_line_interpolates_linearly_between_samples() -> None:
    line = DelayLine(lanes=2)
    line.push(0.0, np.array([0.0, 10.0]))
    line.push(0.002, np.array([4.0, 10.0]))
    line.push(0.003, np.array([-2.0, 0.0]))
    got = line.read(np.array([-1.0, 0.0005, 0.001, 0.0025, 0.01]))
    assert got[:, 0] == pytest.approx([0.0, 1.0, 2.0, 1.0, -2.0])  # 0 before, hold after
    assert got[:, 1] == pytest.approx([0.0, 10.0, 10.0, 5.0, 0.0])
    with pytest.raises(ValueError, match="before the newest"):
        line.push(0.001, np.array([0.0, 0.0]))


def test_delay_line_drops_only_samples_older_than_its_horizon() -> None:
    line = DelayLine(horizon=0.05, capacity=16)
    for k in range(1000):
        line.push(k * 1e-3, float(k))
    assert len(line) <= 64
    assert line.read(np.array([0.999 - 0.0405]))[0] == pytest.approx(1000 * 0.999 - 40.5)


def test_time_varying_delay_follows_the_profile() -> None:
    act = Actuator(Delay(), Fault(), ActuatorConfig())  # the paper's 5 + 5 sin(t/50) ms
    for q in (5.0, 20.0, 39.0):
        for t in np.arange(q - 0.05, q + 1e-9, 1e-3):
            act.command(float(t), 1000.0 * t)  # a ramp: applied(t) = 1000 (t - d(t)) exactly
        d = 0.005 + 0.005 * math.sin(q / 50)
        assert act.applied(np.array([q]))[0, 0] == pytest.approx(1000.0 * (q - d), rel=1e-9)


@pytest.mark.parametrize(("fault", "times", "expected"), [
    (Fault.constant(0.3), [0.0, 5.0], [0.3, 0.3]),
    (Fault.step(2.0, 1.0, 0.25), [0.0, 1.999, 2.0, 9.0], [1.0, 1.0, 0.25, 0.25]),
    (Fault((0.0, 1.0, 3.0), (0.5, 0.1, 0.0)), [0.5, 1.5, 3.5], [0.5, 0.1, 0.0]),
    (Fault.step(1.0, 1.0, 0.0), [0.5, 1.5], [1.0, 0.0]),  # total failure
])
def test_fault_profiles_scale_the_applied_force(fault: Fault, times: list[float], expected: list[float]) -> None:
    act = Actuator(Delay(0.0, 0.0), fault, ActuatorConfig())
    act.command(0.0, 200.0)
    assert act.applied(np.array(times))[:, 0] == pytest.approx([200.0 * e for e in expected])


def test_random_fault_stays_in_bounds_and_is_reproducible() -> None:
    a = Fault.random(0.1, 0.5, hold=0.5, duration=20.0, seed=7)
    b = Fault.random(0.1, 0.5, hold=0.5, duration=20.0, seed=7)
    t = np.linspace(0, 20, 4001)
    assert np.array_equal(a.at(t), b.at(t))
    assert 0.1 <= a.at(t).min() and a.at(t).max() <= 0.5
    assert len(set(a.at(t))) == 40
    assert not np.array_equal(a.at(t), Fault.random(0.1, 0.5, 0.5, 20.0, seed=8).at(t))


def test_bad_profiles_are_refused() -> None:
    with pytest.raises(ProfileError, match="m_a"):
        Fault.constant(1.5)
    with pytest.raises(ProfileError, match="start at t = 0"):
        Fault((1.0,), (0.5,))
    with pytest.raises(ProfileError, match=">= 0"):
        Delay(0.001, 0.002)
    with pytest.raises(ProfileError, match="increasing"):
        DelayTable.from_lists([0.0, 0.0], [0.001, 0.002])


def test_force_limit_is_counted_not_silent() -> None:
    act = step_actuator(ActuatorConfig(force_limit=60.0))
    f = act.applied(np.array([0.020, 0.021]))[:, 0]
    assert list(f) == [60.0, 60.0]
    assert act.limited_samples == 2


def test_first_order_lag_reaches_63_percent_after_tau() -> None:
    tau = 0.01
    act = Actuator(Delay(0.0, 0.0), Fault(), ActuatorConfig(lag_tau=tau))
    act.command(0.0, 100.0)
    t = np.arange(0, 0.05, 1e-5)
    f = act.applied(t)[:, 0]
    assert f[np.searchsorted(t, tau)] == pytest.approx(100 * (1 - math.exp(-1)), rel=1e-3)
    assert f[-1] == pytest.approx(100 * (1 - math.exp(-t[-1] / tau)), rel=1e-3)


def test_command_timeout_gives_zero_force_and_a_flag_then_recovers() -> None:
    act = Actuator(Delay(D, 0.0), Fault(), ActuatorConfig(cmd_timeout=0.02), t0=0.0)
    assert act.applied(np.array([0.019]))[0, 0] == 0.0 and not act.timed_out
    for k in range(10):
        act.command(k * 1e-3, 300.0)
    assert act.applied(np.array([0.025]))[0, 0] == 300.0
    assert act.applied(np.array([0.0289]))[0, 0] == 300.0 and not act.timed_out  # last command 9 ms + 20 ms
    assert act.applied(np.array([0.0289, 0.0291, 0.05]))[:, 0] == pytest.approx([300.0, 0.0, 0.0])
    assert act.timed_out and act.timeouts == 1
    act.command(0.1, 500.0)  # resumes as a step from 0, delayed by d
    f = act.applied(np.array([0.1 + D - 1e-4, 0.1 + D + 1e-4]))[:, 0]
    assert list(f) == [0.0, 500.0] and not act.timed_out
