"""`SuspensionController.update()` with injected time: the law, every mode transition, saturation, clamping."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from can_db import Corner, Kind, MassFrame, Mode, StateFrame, decode, encode
from controller.core import ControllerParams, SuspensionController
from controller.modes import DECAY_TAU_S, RECOVER_AFTER_STATES
from qcar_model.gainsfile import load_gains

KA = load_gains("qcar_model/data/paper_Ka.toml")
P = 1e-3
SID, MID = Kind.STATE.frame_id(Corner.FL), Kind.MASS.frame_id(Corner.FL)


class Feed:
    """Plays the plant: valid STATE / MASS payloads with running counters."""

    def __init__(self) -> None:
        self.sc = 0
        self.mc = 0

    def state(self, x: tuple[float, float, float, float]) -> bytes:
        p = encode(StateFrame(*x), Corner.FL, self.sc)[1]
        self.sc = (self.sc + 1) % 16
        return p

    def mass(self, ms: float, mu: float) -> bytes:
        p = encode(MassFrame(ms, mu), Corner.FL, self.mc)[1]
        self.mc = (self.mc + 1) % 16
        return p


def started(force_limit: float = 8000.0) -> tuple[SuspensionController, Feed, float]:
    """A controller driven into ACTIVE at t = 5 ms with x = 0, ms = 973, mu = 114."""
    c = SuspensionController(KA, ControllerParams(Corner.FL, 1000.0, force_limit))
    c.configure()
    c.activate(0.0)
    f = Feed()
    t = 0.0
    out = None
    for k in range(RECOVER_AFTER_STATES):
        t = (k + 1) * P
        rx = [(SID, f.state((0.0, 0.0, 0.0, 0.0)), t - 2e-4)] + ([(MID, f.mass(973.0, 114.0), t - 3e-4)] if k == 0
                                                                   else [])
        out = c.update(t, P, rx)
        assert out.command.mode is (Mode.ACTIVE if k == RECOVER_AFTER_STATES - 1 else Mode.INIT)
    assert out is not None and out.transition is not None and out.transition.new is Mode.ACTIVE
    return c, f, t


def reference_force(x: np.ndarray, ms: float, mu: float) -> float:
    """Independent numpy PDC: sector membership in 1/m (qcar_model/membership.py), rules M1N1, M1N2, M2N1, M2N2."""
    v = KA.vehicle
    ms_c, mu_c = np.clip(ms, v.ms_min, v.ms_max), np.clip(mu, v.mu_min, v.mu_max)
    m1 = (1 / ms_c - 1 / v.ms_max) / (1 / v.ms_min - 1 / v.ms_max)
    n1 = (1 / mu_c - 1 / v.mu_max) / (1 / v.mu_min - 1 / v.mu_max)
    h = np.array([m1 * n1, m1 * (1 - n1), (1 - m1) * n1, (1 - m1) * (1 - n1)])
    return float(h @ (KA.gains @ x))


def test_control_law_matches_a_numpy_reference_at_random_states_and_masses() -> None:
    rng = np.random.default_rng(5)
    c, f, t = started()
    for _ in range(300):
        x = rng.uniform([-0.02, -0.005, -0.1, -0.3], [0.02, 0.005, 0.1, 0.3])
        ms, mu = rng.uniform(873, 1073), rng.uniform(104, 124)
        t += P
        out = c.update(t, P, [(MID, f.mass(ms, mu), t - 5e-4), (SID, f.state(tuple(x)), t - 2e-4)])
        # the controller sees the quantised frame values: compare with the reference at those
        _, _, xs = decode(SID, encode(StateFrame(*x), Corner.FL, 0)[1])
        _, _, mm = decode(MID, encode(MassFrame(ms, mu), Corner.FL, 0)[1])
        xq = np.array([xs.x1, xs.x2, xs.x3, xs.x4])  # type: ignore[union-attr]
        ref = reference_force(xq, mm.ms, mm.mu)  # type: ignore[union-attr]
        assert out.command.mode is Mode.ACTIVE and not out.command.stale
        assert out.command.force == pytest.approx(ref, rel=1e-12, abs=1e-9)
        _, _, sent = decode(out.frame_id, out.payload)
        assert sent.force == pytest.approx(ref, abs=0.125 + 1e-9)  # type: ignore[union-attr]
        assert sent.state_counter == (f.sc - 1) % 16  # type: ignore[union-attr]


def test_degraded_decays_then_failsafe_then_recovers() -> None:
    c, f, t = started()
    t += P
    x = (0.01, 0.0, 0.0, 0.0)
    u0 = c.update(t, P, [(SID, f.state(x), t - 2e-4)]).command.force
    assert u0 != 0.0
    t_last = t - 2e-4
    modes = []
    forces = []
    for _ in range(30):  # silence
        t += P
        o = c.update(t, P, [])
        modes.append((round((t - t_last) * 1e3, 1), o.command.mode))
        forces.append(o.command.force)
    first_deg = next(age for age, m in modes if m is Mode.DEGRADED)
    first_fs = next(age for age, m in modes if m is Mode.FAILSAFE)
    assert 3.0 < first_deg <= 4.5  # 3 periods (+ half a period of phase slack)
    assert 20.0 <= first_fs <= 21.0
    deg = [fv for (_, m), fv in zip(modes, forces, strict=True) if m is Mode.DEGRADED]
    assert deg[0] == pytest.approx(u0 * math.exp(-P / DECAY_TAU_S))
    assert all(abs(b) < abs(a) for a, b in itertools.pairwise(deg))  # decaying, same sign
    assert all(fv == 0.0 for (_, m), fv in zip(modes, forces, strict=True) if m is Mode.FAILSAFE)
    # recovery: K consecutive fresh states
    seen = []
    for _ in range(RECOVER_AFTER_STATES):
        t += P
        o = c.update(t, P, [(SID, f.state(x), t - 2e-4)])
        seen.append(o.command.mode)
    assert seen == [Mode.FAILSAFE] * (RECOVER_AFTER_STATES - 1) + [Mode.ACTIVE]
    assert c.counts.mode_transitions == 4  # INIT->ACTIVE, ->DEGRADED, ->FAILSAFE, ->ACTIVE


def test_degraded_recovers_directly_and_a_stale_gap_restarts_the_count() -> None:
    c, f, t = started()
    for _ in range(5):
        t += P
        c.update(t, P, [])
    assert c.mode is Mode.DEGRADED
    for _ in range(RECOVER_AFTER_STATES - 1):
        t += P
        c.update(t, P, [(SID, f.state((0, 0, 0, 0)), t - 1e-4)])
    for _ in range(4):  # a gap longer than 3.5 periods: the count restarts
        t += P
        c.update(t, P, [])
    for _ in range(RECOVER_AFTER_STATES - 1):
        t += P
        assert c.update(t, P, [(SID, f.state((0, 0, 0, 0)), t - 1e-4)]).command.mode is Mode.DEGRADED
    t += P
    assert c.update(t, P, [(SID, f.state((0, 0, 0, 0)), t - 1e-4)]).command.mode is Mode.ACTIVE


def test_a_state_stream_slower_than_the_loop_still_reaches_active() -> None:
    c = SuspensionController(KA, ControllerParams(Corner.FL, 1000.0))
    c.configure()
    c.activate(0.0)
    f = Feed()
    t = 0.0
    modes = []
    for k in range(40):  # a state every 3rd cycle (333 Hz into a 1 kHz loop)
        t += P
        rx = [(SID, f.state((0, 0, 0, 0)), t - 1e-4)] if k % 3 == 0 else []
        if k == 0:
            rx.append((MID, f.mass(973, 114), t - 1e-4))
        modes.append(c.update(t, P, rx).command.mode)
    assert modes[-1] is Mode.ACTIVE and Mode.DEGRADED not in modes


def test_lost_masses_force_failsafe() -> None:
    c, f, t = started()
    for _ in range(600):
        t += P
        o = c.update(t, P, [(SID, f.state((0.01, 0, 0, 0)), t - 1e-4)])
    assert o.command.mode is Mode.FAILSAFE and o.command.force == 0.0
    t += P
    o = c.update(t, P, [(MID, f.mass(973, 114), t - 1e-4), (SID, f.state((0.01, 0, 0, 0)), t - 1e-4)])
    assert o.command.mode is Mode.ACTIVE  # the state streak is long: one fresh mass frame is enough


def test_saturation_is_flagged_and_counted() -> None:
    c, f, t = started(force_limit=500.0)
    t += P
    o = c.update(t, P, [(SID, f.state((0.1, 0.0, 0.0, 0.0)), t - 1e-4)])
    assert abs(reference_force(np.array([0.1, 0, 0, 0]), 973, 114)) > 500
    assert abs(o.command.force) == 500.0 and o.command.saturated and c.counts.saturations == 1


def test_premise_clamping_is_flagged_counted_and_uses_the_range_edge() -> None:
    c, f, t = started()
    t += P
    x = (0.01, 0.002, 0.1, -0.2)
    o = c.update(t, P, [(MID, f.mass(1500.0, 90.0), t - 2e-4), (SID, f.state(x), t - 1e-4)])
    assert o.command.premise_clamped and c.counts.premise_clamps == 1
    _, _, xs = decode(SID, encode(StateFrame(*x), Corner.FL, 0)[1])
    xq = np.array([xs.x1, xs.x2, xs.x3, xs.x4])  # type: ignore[union-attr]
    assert o.command.force == pytest.approx(reference_force(xq, 1073.0, 104.0), rel=1e-12)


def test_corrupted_and_repeated_frames_never_reach_the_law() -> None:
    c, f, t = started()
    t += P
    good = f.state((0.0, 0.0, 0.0, 0.0))
    assert c.update(t, P, [(SID, good, t - 1e-4)]).command.force == 0.0
    big = encode(StateFrame(0.1, 0.0, 1.0, 0.0), Corner.FL, (f.sc - 1) % 16)[1]  # valid CRC, repeated counter
    corrupt = bytearray(encode(StateFrame(0.1, 0.0, 1.0, 0.0), Corner.FL, f.sc)[1])
    corrupt[2] ^= 0x40
    t += P
    o = c.update(t, P, [(SID, big, t - 2e-4), (SID, bytes(corrupt), t - 1e-4)])
    assert o.command.force == 0.0 and o.command.stale  # still the last good (zero) state
    assert c.rejected() == 2


def test_delay_bound_exceeded_is_flagged() -> None:
    c, f, t = started()
    t += P
    c.update(t, P, [(SID, f.state((0.01, 0, 0, 0)), t - 1e-4)])
    flags = []
    for _ in range(15):  # silence: DEGRADED, acting on an ever older state
        t += P
        o = c.update(t, P, [])
        flags.append((o.command.mode, o.command.delay_exceeded))
    assert (Mode.DEGRADED, False) in flags and (Mode.DEGRADED, True) in flags  # beyond d_bar = 10 ms
    assert c.counts.delay_exceeded == sum(f for _, f in flags)


def test_deactivate_sends_zero_force_stopped() -> None:
    c, _, t = started()
    fid, payload = c.deactivate(t)
    _, _, cmd = decode(fid, payload)
    assert cmd.force == 0.0 and cmd.mode is Mode.STOPPED  # type: ignore[union-attr]


def test_the_lifecycle_is_explicit_and_its_transitions_are_checked() -> None:
    from controller.core import Lifecycle, LifecycleError

    c = SuspensionController(KA, ControllerParams(Corner.FL, 1000.0))
    assert c.lifecycle is Lifecycle.UNCONFIGURED
    for call in (lambda: c.activate(0.0), lambda: c.update(0.0, P, []), lambda: c.deactivate(0.0)):
        with pytest.raises(LifecycleError, match="unconfigured"):
            call()
    c.configure()
    assert c.lifecycle is Lifecycle.INACTIVE
    with pytest.raises(LifecycleError, match="update\\(\\) needs the controller active; it is inactive"):
        c.update(0.0, P, [])
    fid, payload = c.deactivate(0.0)  # a loop that failed before activating still ends on zero force
    assert decode(fid, payload)[2].force == 0.0 and c.lifecycle is Lifecycle.INACTIVE
    c.configure()  # reconfiguring while inactive is allowed
    c.activate(0.0)
    assert c.lifecycle is Lifecycle.ACTIVE and c.mode is Mode.INIT
    with pytest.raises(LifecycleError):
        c.configure()
    with pytest.raises(LifecycleError):
        c.activate(0.0)
    c.update(P, P, [])
    fid, payload = c.deactivate(2 * P)
    assert decode(fid, payload)[2].mode is Mode.STOPPED and c.lifecycle is Lifecycle.INACTIVE
    c.activate(3 * P)  # and again
    assert c.update(4 * P, P, []).command.mode is Mode.INIT
