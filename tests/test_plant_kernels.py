"""The fast kernels against the sub-step RK4 reference: "frame" (one composed numpy map per frame) and
"compiled" (numba: the plant's frame, and whole offline runs of PDC/passive lanes).

All are the same RK4 scheme; only the floating-point rounding differs. They must agree
on every Tables II-IV cell, on a closed loop with time-varying masses, delay and a
fault step, whatever the chunk size and however a real-time caller spreads the chunk
builds (prepare() one stage per frame, or never), and the compiled loop on every
profile kind, lag, limit, trace and premise clamp count.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from plant_emulator import compiled
from plant_emulator.actuator import ActuatorConfig
from plant_emulator.metrics import NAMES
from plant_emulator.offline import Mixed, Passive, Pdc, simulate
from plant_emulator.physics import compose, frame_maps, propagate
from plant_emulator.profiles import Delay, DelayTable, Fault, Masses, MassTable
from plant_emulator.roads import PAPER_SPEED, BumpRoad, SineRoad, iso_road
from plant_emulator.sim import QuarterCarSim, Setup, resolve_kernel
from plant_emulator.table import METRICS, run_table
from qcar_model.gainsfile import load_gains
from qcar_model.vehicle import paper_vehicle

V = paper_vehicle()
KA = load_gains("qcar_model/data/paper_Ka.toml")
REL = 1e-6
#: The fast kernels; the compiled one needs numba (the 'fast' extra, in 'dev' too).
FAST = ["frame", "compiled"]


def test_compose_equals_the_sub_steps_one_by_one() -> None:
    rng = np.random.default_rng(3)
    n, h = 10, 1e-4
    maps = frame_maps(V, 973 + 50 * rng.random((n, 3)), 114 + 5 * rng.random((n, 3)), h)
    x, f, w = rng.normal(size=(4, 5)), 500 * rng.normal(size=(n, 3, 5)), rng.normal(size=(n, 3, 5))
    ref = propagate(x, maps, f, w)
    fm = compose(maps.M, maps.G)
    got = fm.Phi @ x + fm.Gf @ f.reshape(3 * n, 5) + fm.Gw @ w.reshape(3 * n, 5)
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("kernel", FAST)
def test_every_table_cell_agrees_between_the_kernels(kernel: str) -> None:
    fast = run_table(duration=10.0, seeds=2, kernel=kernel)
    ref = run_table(duration=10.0, seeds=2, kernel="substep")
    assert fast.kernel == kernel
    assert len(fast.rows) == len(ref.rows) > 0
    for a, b in zip(fast.rows, ref.rows, strict=True):
        for m in METRICS:
            assert a[m] == pytest.approx(b[m], rel=REL), (a["controller"], a["gq"], m)


@pytest.mark.parametrize("kernel", FAST)
@pytest.mark.parametrize("chunk", [1, 7, 32, 128])
def test_closed_loop_with_varying_masses_delay_and_fault_agrees(chunk: int, kernel: str) -> None:
    road = iso_road([256e-6], PAPER_SPEED, 3.0, [5])
    setup = Setup(V, road=road, masses=Masses(), delay=Delay(),
                  fault=Fault(times=(0.0, 1.5), gains=(1.0, 0.3)), duration=3.0, kernel=kernel)
    ref, _ = simulate(replace(setup, kernel="substep"), Pdc.from_files([KA]))
    # offline takes its own chunk; here the sim is driven by hand with the chunk under test
    sim = QuarterCarSim(setup, lanes=1, chunk=chunk)
    assert sim.kernel == kernel
    ctrl = Pdc.from_files([KA])
    for k in range(setup.frames):
        sim.actuator.command(sim.t, ctrl.forces(sim.t, sim.x, sim.ms, sim.mu))
        sim.advance()
        if k % 3:
            sim.prepare()  # as a real-time plant does, but not every frame
    got, want = sim.metrics.lane(0), ref.lane(0)
    for m in NAMES:
        assert got[m] == pytest.approx(want[m], rel=REL), m
    assert got["samples"] == want["samples"] == setup.frames


@pytest.mark.parametrize(("kernel", "min_stages"), [("frame", 4), ("compiled", 2)])
def test_prepare_builds_the_next_chunk_a_stage_at_a_time(kernel: str, min_stages: int) -> None:
    setup = Setup(V, road=iso_road([256e-6], PAPER_SPEED, 2.0, [1]), duration=2.0, kernel=kernel)
    sim = QuarterCarSim(setup, lanes=1, chunk=32)
    sim.advance()  # the first chunk is built at once
    stages = 0
    while sim.prepare():
        stages += 1
    # split: no single call builds a whole chunk (the compiled kernel's chunk has no maps: fewer, cheaper stages)
    assert stages >= min_stages
    for _ in range(31):
        sim.advance()
    sim.advance()  # enters the prepared chunk
    assert sim.late_chunks == 0
    for _ in range(40):  # never prepared: advance() builds it itself, and says so
        sim.advance()
    assert sim.late_chunks == 1


def test_unknown_kernel_is_refused() -> None:
    with pytest.raises(ValueError, match="kernel"):
        Setup(V, kernel="euler")


# --- the compiled closed loop (offline runs whole in numba) ----------------------------------------------------------

_T = [0.0, 0.7, 1.4, 2.0]
PROFILES = {
    "paper": {},
    "tables": {"masses": MassTable.from_lists(_T, [900.0, 1050.0, 950.0, 1000.0], [110.0, 118.0, 112.0, 116.0]),
               "delay": DelayTable.from_lists(_T, [0.002, 0.009, 0.004, 0.01])},
    "sine-road-lag": {"road": SineRoad(), "actuator": ActuatorConfig(lag_tau=0.004)},
    "bump-limit": {"road": BumpRoad(height=0.08, length=3.0, start=0.3),
                   "actuator": ActuatorConfig(force_limit=600.0, cmd_timeout=0.05)},
    "random-fault": {"fault": Fault.random(0.1, 1.0, 0.25, 2.0, seed=4), "masses": Masses(ms_amp=0.0, mu_amp=0.0)},
}


def _setup(kind: str, kernel: str, duration: float = 2.0) -> Setup:
    # the fault steps inside a frame (the compiled loop looks it up per stage only then)
    base = {"road": iso_road([256e-6], PAPER_SPEED, duration, [3]), "fault": Fault.step(1.00037, 1.0, 0.3)}
    return Setup(V, duration=duration, kernel=kernel, **{**base, **PROFILES[kind]})  # type: ignore[arg-type]


@pytest.mark.parametrize("kind", sorted(PROFILES))
def test_the_compiled_loop_equals_the_reference_on_every_profile_kind(kind: str) -> None:
    ref, ref_tr = simulate(_setup(kind, "substep"), Pdc.from_files([KA]), trace=True)
    got, got_tr = simulate(_setup(kind, "compiled"), Pdc.from_files([KA]), trace=True)
    a, b = got.lane(0), ref.lane(0)
    for m in NAMES:
        assert a[m] == pytest.approx(b[m], rel=REL, abs=1e-12), (kind, m)
    assert a["samples"] == b["samples"]
    assert ref_tr is not None and got_tr is not None
    ra, ga = ref_tr.arrays(), got_tr.arrays()
    np.testing.assert_array_equal(ga["t"], ra["t"])
    for k in ("x", "accel", "force"):
        np.testing.assert_allclose(ga[k], ra[k], rtol=1e-6, atol=1e-9 * float(np.max(np.abs(ra[k]))), err_msg=k)


def test_the_compiled_loop_counts_limited_samples_and_premise_clamps_as_the_reference() -> None:
    narrow = (950.0, 1000.0, 112.0, 116.0)  # the paper's masses leave this range for part of every second
    runs = {}
    for kernel in ("substep", "compiled"):
        setup = _setup("bump-limit", kernel)
        pdc = Pdc(np.stack([KA.gains, 2 * KA.gains]), narrow)
        ctrl = Mixed([Passive(1), pdc])
        sim_metrics, _ = simulate(setup, ctrl)
        runs[kernel] = (sim_metrics, pdc.clamps)
    (m_ref, c_ref), (m_got, c_got) = runs["substep"], runs["compiled"]
    assert c_got == c_ref > 0
    for lane in range(3):
        for m in NAMES:
            assert m_got.lane(lane)[m] == pytest.approx(m_ref.lane(lane)[m], rel=REL, abs=1e-12), (lane, m)
    assert m_got.lane(0)["peak_force"] == 0.0  # the passive lane


def test_the_limit_is_counted_in_the_compiled_loop() -> None:
    setup = replace(_setup("bump-limit", "compiled"), actuator=ActuatorConfig(force_limit=100.0))
    res = compiled.closed_loop(setup, np.stack([KA.gains]), np.array([[V.ms_min, V.ms_max, V.mu_min, V.mu_max]]))
    assert res.limited > 0
    assert float(np.max(res.pk[3])) == pytest.approx(100.0)  # never above the limit


def test_a_timeout_shorter_than_the_period_runs_frame_by_frame_and_still_agrees() -> None:
    short = ActuatorConfig(cmd_timeout=0.0005)  # offline, commands come each 1 ms: this one times out every frame
    setup = replace(_setup("paper", "compiled"), actuator=short)
    assert compiled.unsupported(setup) is not None
    got, _ = simulate(setup, Pdc.from_files([KA]))
    ref, _ = simulate(replace(setup, kernel="substep"), Pdc.from_files([KA]))
    for m in NAMES:
        assert got.lane(0)[m] == pytest.approx(ref.lane(0)[m], rel=REL, abs=1e-12), m


def test_auto_is_compiled_with_numba_and_frame_without(monkeypatch: pytest.MonkeyPatch) -> None:
    assert resolve_kernel("auto") == "compiled"
    monkeypatch.setattr(compiled, "available", lambda: False)
    assert resolve_kernel("auto") == "frame"
    with pytest.raises(ValueError, match=r"qcar\[fast\]"):
        resolve_kernel("compiled")
