"""Roads (38), (39), ISO 8608 in both conventions, CSV; scenario files."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from plant_emulator.roads import (
    ISO_GRADES,
    PAPER_DT,
    BumpRoad,
    PiecewiseRoad,
    RoadError,
    SineRoad,
    csv_road,
    iso_road,
    road_velocity_psd,
)
from plant_emulator.scenario import ScenarioError, load_scenario, shipped_scenarios


def test_sine_road_is_eq_38_and_its_velocity_is_the_derivative() -> None:
    t = np.array([0.1, 0.37, 1.9])
    z = 0.0254 * np.sin(2 * np.pi * t) + 0.005 * np.sin(10.5 * np.pi * t) + 0.001 * np.sin(21.5 * np.pi * t)
    r = SineRoad()
    assert r.displacement(t)[:, 0] == pytest.approx(z)
    eps = 1e-7
    assert r.velocity(t)[:, 0] == pytest.approx((r.displacement(t + eps) - r.displacement(t - eps))[:, 0] / (2 * eps),
                                                rel=1e-5)


def test_bump_road_is_eq_39() -> None:
    r = BumpRoad(height=0.05, length=6.0, speed=35 / 3.6, start=1.0)
    dur = 6.0 / (35 / 3.6)
    assert r.displacement(np.array([0.5, 1.0 + dur / 2, 1.0 + dur + 0.01]))[:, 0] == pytest.approx([0, 0.05, 0])
    assert r.velocity(np.array([0.99, 1.0 + dur / 4]))[:, 0] == pytest.approx(
        [0.0, 0.025 * 2 * math.pi * (35 / 3.6) / 6.0])


def test_iso_road_physical_convention_has_the_iso_displacement_psd() -> None:
    gq, speed, dt = ISO_GRADES["C"], 20.0, 1e-3
    road = iso_road(gq, speed, 400.0, [11], dt=dt)
    w = np.diff(road.zr[:, 0]) / dt
    # one-sided PSD of the velocity from averaged periodograms, at low frequency
    seg = w[: (len(w) // 4096) * 4096].reshape(-1, 4096)
    spec = (np.abs(np.fft.rfft(seg, axis=1)) ** 2).mean(axis=0) * 2 * dt / 4096
    f = np.fft.rfftfreq(4096, dt)
    band = (f > 0.5) & (f < 20)
    # the ZOH hold rolls off as sinc^2; below 20 Hz at dt = 1 ms that is < 0.7 %
    assert spec[band].mean() == pytest.approx(road_velocity_psd(gq, speed), rel=0.03)
    # displacement PSD at n = n0: Gq(f) = Gw / (2 pi f)^2 with f = n0 V  ->  Gq(n) = Gq(f) V
    f0 = 0.1 * speed
    assert road_velocity_psd(gq, speed) / (2 * math.pi * f0) ** 2 * speed == pytest.approx(gq)


def test_paper_convention_is_the_physical_road_scaled_by_sqrt_2dt() -> None:
    phys = iso_road(64e-6, 9.72, 2.0, [3], convention="physical")
    paper = iso_road(64e-6, 9.72, 2.0, [3], convention="paper")
    assert paper.zr[:, 0] == pytest.approx(phys.zr[:, 0] * math.sqrt(2 * PAPER_DT))


def test_iso_lanes_differ_by_seed_and_are_reproducible() -> None:
    a = iso_road([16e-6, 16e-6], 10.0, 1.0, [1, 2])
    b = iso_road([16e-6, 16e-6], 10.0, 1.0, [1, 2])
    assert np.array_equal(a.zr, b.zr) and not np.array_equal(a.zr[:, 0], a.zr[:, 1])


def test_piecewise_road_integrates_breakpoints_exactly() -> None:
    r = PiecewiseRoad.from_velocity(np.array([1.0, -2.0]), dt=0.5)
    st = r.stage_velocity(np.array([0.0, 0.25, 0.5, 0.75, 1.0]), 0.25)
    assert st[:, 0, 0].tolist() == [1.0, 1.0, -2.0, -2.0, 0.0]
    assert r.displacement(np.array([0.5, 1.0]))[:, 0] == pytest.approx([0.5, -0.5])


def test_csv_road(tmp_path: Path) -> None:
    p = tmp_path / "r.csv"
    p.write_text("t,zr\n0,0\n1,0.01\n2,0\n")
    r = csv_road(p)
    assert r.velocity(np.array([0.5, 1.5]))[:, 0] == pytest.approx([0.01, -0.01])
    bad = tmp_path / "bad.csv"
    bad.write_text("t,zr\n0,0\n1,x\n")
    with pytest.raises(RoadError, match=r"bad\.csv"):
        csv_road(bad)


@pytest.mark.parametrize("name", sorted(shipped_scenarios()))
def test_shipped_scenarios_load(name: str) -> None:
    sc = load_scenario(name)
    assert sc.setup.duration > 0 and sc.setup.period == 1e-3


def test_paper_random_scenario_is_the_tables_setting() -> None:
    sc = load_scenario("paper_random")
    assert sc.setup.duration == 100.0 and sc.setup.fault.at(np.array([50.0]))[0] == 0.1


@pytest.mark.parametrize(("body", "needle"), [
    ("[scenario]\nduration = 1\n", "missing table [road]"),
    ("[scenario]\n[road]\nkind='sine'\n", "scenario.duration: missing"),
    ("[scenario]\nduration = -1\n[road]\nkind='sine'\n", "scenario.duration: must be in (0, 604800] s"),
    ("[scenario]\nduration = 1\n[road]\nkind='gravel'\n", "road.kind: must be one of"),
    ("[scenario]\nduration = 1\n[road]\nkind='iso'\ngrade='Z'\n", "road.grade"),
    ("[scenario]\nduration = 1\n[road]\nkind='sine'\n[fault]\nkind='constant'\nm_a=2\n", "fault.m_a: must be in"),
    ("[scenario]\nduration = 1\n[road]\nkind='sine'\n[delay]\nkind='constant'\nd='5ms'\n", "delay.d: must be"),
    ("[scenario]\nduration = 1\ncolour = 3\n[road]\nkind='sine'\n", "scenario.colour: unknown field"),
    ("[scenario]\nduration = 1\n[road]\nkind='csv'\nfile='nope.csv'\n", "road.file"),
    ("[scenario\n", "not valid TOML"),
])
def test_bad_scenarios_name_the_file_and_field(tmp_path: Path, body: str, needle: str) -> None:
    p = tmp_path / "s.toml"
    p.write_text(body)
    with pytest.raises(ScenarioError) as exc:
        load_scenario(p)
    assert str(p) in str(exc.value) and needle in str(exc.value)


def test_mass_and_delay_profiles_from_csv_files(tmp_path: Path) -> None:
    (tmp_path / "m.csv").write_text("t,ms,mu\n0,900,110\n10,1000,120\n")
    (tmp_path / "d.csv").write_text("t,d\n0,0.001\n10,0.009\n")
    (tmp_path / "s.toml").write_text("[scenario]\nduration = 1\n[road]\nkind='sine'\n"
                                     "[masses]\nkind='table'\nfile='m.csv'\n[delay]\nkind='table'\nfile='d.csv'\n")
    sc = load_scenario(tmp_path / "s.toml")
    ms, mu = sc.setup.masses.at(np.array([5.0, 20.0]))
    assert list(ms) == [950.0, 1000.0] and list(mu) == [115.0, 120.0]
    assert sc.setup.delay.at(np.array([5.0]))[0] == pytest.approx(0.005)
    assert sc.setup.delay.max == pytest.approx(0.009)


def test_a_substep_longer_than_the_road_step_integrates_the_road_exactly() -> None:
    r = PiecewiseRoad.from_velocity(np.array([1.0, -3.0, 2.0, 2.0]), dt=0.001)
    st = r.stage_velocity(np.array([0.0, 0.002]), 0.002)
    assert st[:, 0, 0].tolist() == pytest.approx([-1.0, 2.0])  # the mean over each 2 ms sub-step


def test_results_do_not_depend_on_the_frame_rate_beyond_sampling_noise() -> None:
    from plant_emulator.offline import Passive, simulate
    from plant_emulator.sim import Setup
    from qcar_model.vehicle import paper_vehicle

    road = iso_road(256e-6, 35 / 3.6, 60.0, [4])
    rms = {}
    for period, sub in ((0.001, 10), (0.02, 20), (0.02, 4)):
        m, _ = simulate(Setup(paper_vehicle(), road=road, duration=60.0, period=period, substeps=sub), Passive(1))
        rms[(period, sub)] = m.lane(0)["rms_stroke"]
    base = rms[(0.001, 10)]
    assert all(v == pytest.approx(base, rel=0.05) for v in rms.values()), rms


def test_iso_road_low_cut_has_the_filtered_psd_and_stops_the_drift() -> None:
    """Gq(n) = Gq(n0) n0^2 / (n^2 + n_c^2): in time, S_z(f) = Gw / ((2 pi f)^2 + (2 pi n_c V)^2)."""
    from plant_emulator.roads import LOW_CUT_N

    gq, speed, dt, nseg = ISO_GRADES["C"], 35 / 3.6, 0.01, 8192
    road = iso_road([gq] * 16, speed, 2000.0, list(range(16)), dt=dt)
    z = road.zr[1:, :]
    win = np.hanning(nseg)
    specs = []
    for lane in range(z.shape[1]):
        seg = z[: (len(z) // nseg) * nseg, lane].reshape(-1, nseg)
        seg = seg - seg.mean(axis=1, keepdims=True)
        specs.append((np.abs(np.fft.rfft(seg * win, axis=1)) ** 2).mean(axis=0) * 2 * dt / (win ** 2).sum())
    spec = np.mean(specs, axis=0)
    f = np.fft.rfftfreq(nseg, dt)
    alpha = 2 * math.pi * LOW_CUT_N * speed
    theory = road_velocity_psd(gq, speed) / ((2 * math.pi * f) ** 2 + alpha ** 2)
    for lo, hi in ((0.03, 0.08), (0.08, 0.2), (0.2, 1.0)):  # below, at and above f_c = 0.107 Hz
        band = (f >= lo) & (f < hi)
        assert spec[band].mean() == pytest.approx(theory[band].mean(), rel=0.12), (lo, hi)
    # the flat part: far below f_c the PSD stays at Gw / alpha^2 instead of growing as 1/f^2
    assert spec[(f > 0.01) & (f < 0.025)].mean() < 1.3 * road_velocity_psd(gq, speed) / alpha ** 2


def test_iso_road_low_cut_is_switchable_and_bounds_the_height() -> None:
    d = ISO_GRADES["D"]
    walk = iso_road([d] * 20, 35 / 3.6, 20.0, list(range(20)), low_cut=0.0)
    cut = iso_road([d] * 20, 35 / 3.6, 20.0, list(range(20)))
    assert float(np.std(walk.zr[-1])) > 0.1  # the random walk drifts ~0.2 m in 20 s on class D
    assert float(np.std(cut.zr[-1])) < 0.05
    # the same white velocity underneath: over one step the two roads move alike
    dw, dc = np.diff(walk.zr[:200, 0]), np.diff(cut.zr[:200, 0])
    assert np.allclose(dc, dw, rtol=0.0, atol=0.02 * float(np.std(dw)))
    with pytest.raises(RoadError, match="low_cut"):
        iso_road(d, 10.0, 1.0, [0], low_cut=-1.0)


def test_high_pass_recursion_matches_its_closed_form_and_the_row_loop_bit_for_bit() -> None:
    """The low-cut filter, zr[k+1] = a zr[k] + b w[k]: against the convolution it sums (an independent form), and
    bit for bit against a numpy row update (the recursion it replaced), lane by lane."""
    from plant_emulator.roads import high_passed

    dt, alpha = 1e-3, 2.0 * math.pi * 0.01 * 20.0
    w = np.random.default_rng(3).normal(0.0, 1.0, (400, 3))
    z = high_passed(w, dt, alpha)
    a = math.exp(-alpha * dt)
    b = (1.0 - a) / alpha
    k = np.arange(w.shape[0])
    kernel = b * a ** (k[:, None] - k[None, :]) * (k[:, None] >= k[None, :])
    assert z.shape == (401, 3) and np.all(z[0] == 0.0)
    assert z[1:] == pytest.approx(kernel @ w, rel=1e-12, abs=1e-15)
    rows = np.zeros_like(z)
    for i in range(w.shape[0]):
        rows[i + 1] = a * rows[i] + b * w[i]
    assert np.array_equal(z, rows)
