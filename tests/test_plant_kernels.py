"""The frame kernel (one composed map per frame, inputs computed ahead) against the sub-step RK4 reference.

Both kernels are the same RK4 scheme; only the floating-point rounding differs. They
must agree on every Tables II-IV cell, on a closed loop with time-varying masses,
delay and a fault step, and whatever the chunk size and however a real-time caller
spreads the chunk builds (prepare() one stage per frame, or never).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from plant_emulator.metrics import NAMES
from plant_emulator.offline import Pdc, simulate
from plant_emulator.physics import compose, frame_maps, propagate
from plant_emulator.profiles import Delay, Fault, Masses
from plant_emulator.roads import PAPER_SPEED, iso_road
from plant_emulator.sim import QuarterCarSim, Setup
from plant_emulator.table import METRICS, run_table
from qcar_model.gainsfile import load_gains
from qcar_model.vehicle import paper_vehicle

V = paper_vehicle()
KA = load_gains("qcar_model/data/paper_Ka.toml")
REL = 1e-6


def test_compose_equals_the_sub_steps_one_by_one() -> None:
    rng = np.random.default_rng(3)
    n, h = 10, 1e-4
    maps = frame_maps(V, 973 + 50 * rng.random((n, 3)), 114 + 5 * rng.random((n, 3)), h)
    x, f, w = rng.normal(size=(4, 5)), 500 * rng.normal(size=(n, 3, 5)), rng.normal(size=(n, 3, 5))
    ref = propagate(x, maps, f, w)
    fm = compose(maps.M, maps.G)
    got = fm.Phi @ x + fm.Gf @ f.reshape(3 * n, 5) + fm.Gw @ w.reshape(3 * n, 5)
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-15)


def test_every_table_cell_agrees_between_the_kernels() -> None:
    fast = run_table(duration=10.0, seeds=2)
    ref = run_table(duration=10.0, seeds=2, kernel="substep")
    assert len(fast.rows) == len(ref.rows) > 0
    for a, b in zip(fast.rows, ref.rows, strict=True):
        for m in METRICS:
            assert a[m] == pytest.approx(b[m], rel=REL), (a["controller"], a["gq"], m)


@pytest.mark.parametrize("chunk", [1, 7, 32, 128])
def test_closed_loop_with_varying_masses_delay_and_fault_agrees(chunk: int) -> None:
    road = iso_road([256e-6], PAPER_SPEED, 3.0, [5])
    setup = Setup(V, road=road, masses=Masses(), delay=Delay(),
                  fault=Fault(times=(0.0, 1.5), gains=(1.0, 0.3)), duration=3.0)
    ref, _ = simulate(replace(setup, kernel="substep"), Pdc.from_files([KA]))
    # offline takes its own chunk; here the sim is driven by hand with the chunk under test
    sim = QuarterCarSim(setup, lanes=1, chunk=chunk)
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


def test_prepare_builds_the_next_chunk_a_stage_at_a_time() -> None:
    setup = Setup(V, road=iso_road([256e-6], PAPER_SPEED, 2.0, [1]), duration=2.0)
    sim = QuarterCarSim(setup, lanes=1, chunk=32)
    sim.advance()  # the first chunk is built at once
    stages = 0
    while sim.prepare():
        stages += 1
    assert stages > 3  # split: no single call builds a whole chunk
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
