"""The design bank: member design against an independent H2 computation, the file's checks, the selection
function, the supervisor, and the worst transitions closed with the service's own controller."""

from __future__ import annotations

import math
import re
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from controller.bank import (
    DWELL_S,
    HYSTERESIS,
    REACH_SHARE,
    SAFE,
    SELECT_CONF_MIN,
    STALE_S,
    STROKE_GUARD,
    TRIP_HOLD_S,
    Member,
    Supervisor,
    select,
)
from qcar_model.gainsfile import GainsFileError, load_gains, parse_gains, with_hash
from qcar_model.vehicle import paper_vehicle
from qcar_model.vertices import vertex_masses

REPO = Path(__file__).resolve().parent.parent
BANK = REPO / "qcar_model" / "data" / "bank_default.toml"

pytest.importorskip("cvxpy")


# --- the member design -----------------------------------------------------------------------------------------

def test_member_cost_bound_holds_by_an_independent_lyapunov_computation() -> None:
    """sqrt(trace W) bounds the H2 norm w -> z at every mass vertex and both interval ends (scipy's Lyapunov
    solver, not the SDP), and the bound is not vacuous (its conservatism is the one Lyapunov matrix; measured: 0.69)."""
    from scipy.linalg import solve_continuous_lyapunov

    from synth.bank import DEFAULT_WEIGHTS, FORCE_SCALE, STATE_SCALE, _scaled, member_gain

    v = paper_vehicle()
    lo, hi = 0.28, 0.38
    K, cost = member_gain(v, lo, hi, DEFAULT_WEIGHTS)
    Ks = K @ np.diag(STATE_SCALE) / FORCE_SCALE
    norms = []
    for ms, mu in vertex_masses(v):
        A, B, B1, Cz, Da, Du = _scaled(v, ms, mu, DEFAULT_WEIGHTS)
        for m in (lo, hi, 0.5 * (lo + hi)):
            Acl = A + m * B @ Ks
            assert np.max(np.linalg.eigvals(Acl).real) < 0
            Wc = solve_continuous_lyapunov(Acl, -B1 @ B1.T)
            Ccl = Cz + (m * Da + Du) @ Ks
            norms.append(math.sqrt(float(np.trace(Ccl @ Wc @ Ccl.T))))
    assert max(norms) <= cost * (1 + 1e-6)
    assert max(norms) >= 0.5 * cost  # conservative by the one X over every vertex and end, not vacuous


def test_reach_matches_the_loop_poles_with_the_delay() -> None:
    """A low member's reach ends where its delayed loop stops being stable (the scalar delay-margin sweep of
    synth.report, not the vectorised one the reach uses)."""
    from qcar_model.vertices import plant_matrices
    from synth.bank import DEFAULT_WEIGHTS, REACH_DELAY_FACTOR, REACH_STEP, member_gain, reach
    from synth.report import delay_margin

    v = paper_vehicle()
    K, _ = member_gain(v, 0.1, 0.12, DEFAULT_WEIGHTS)
    a, b = reach(v, K, 0.1, 0.12, 0.01)
    assert a == pytest.approx(0.1) and 0.12 <= b < 0.5

    def ok(m: float) -> bool:
        for ms, mu in vertex_masses(v):
            p = plant_matrices(v, ms, mu)
            if np.max(np.linalg.eigvals(p.A + m * p.B @ K).real) >= 0 or \
                    delay_margin(p.A, p.B, K, m) <= REACH_DELAY_FACTOR * 0.01:
                return False
        return True

    assert ok(b) and not ok(b + REACH_STEP)


def test_check_cover_names_the_gap() -> None:
    from synth.bank import check_cover

    assert check_cover(((0.1, 0.5), (0.4, 1.0))) is None
    assert "do not overlap" in str(check_cover(((0.1, 0.4), (0.4, 1.0))))
    assert "floor" in str(check_cover(((0.2, 0.5), (0.4, 1.0))))
    assert "not at 1" in str(check_cover(((0.1, 0.5), (0.4, 0.9))))
    assert "inside" in str(check_cover(((0.1, 0.6), (0.2, 0.5), (0.55, 1.0))))


def test_tuning_ranks_candidates_within_the_budget_and_the_plain_gain_is_one_of_them() -> None:
    """The member's candidates on the training roads: every one kept is within the stroke and tyre budget (or the
    plain gain's own peaks), best score first; the plain H2 gain is among them, and at m_a ~ 0.5 the tuning finds
    a better one (measured: 0.282 against 0.296 of passive)."""
    from synth.bank import DEFAULT_WEIGHTS, member_candidates, member_gain
    from synth.bank_tuning import ADDED_DAMPING, FORCE_WEIGHT_STEPS, STROKE_BUDGET, TIRE_BUDGET

    v = paper_vehicle()
    cands = member_candidates(v, 0.45, 0.55, DEFAULT_WEIGHTS)
    assert 1 <= len(cands) <= len(ADDED_DAMPING) * len(FORCE_WEIGHT_STEPS)
    scores = [c.score for c in cands]
    assert scores == sorted(scores)
    K0, _ = member_gain(v, 0.45, 0.55, DEFAULT_WEIGHTS)
    (plain,) = [c for c in cands if c.added_damping == 0 and c.force_weight == DEFAULT_WEIGHTS.force]
    assert np.allclose(plain.K, K0)
    for c in cands:
        assert c.stroke <= max(STROKE_BUDGET, plain.stroke) and c.tire <= max(TIRE_BUDGET, plain.tire)
        assert c.K[0, 2] == pytest.approx(member_gain(v, 0.45, 0.55, type(DEFAULT_WEIGHTS)(
            DEFAULT_WEIGHTS.stroke, DEFAULT_WEIGHTS.tire, c.force_weight))[0][0, 2] - c.added_damping, rel=1e-6)
    assert cands[0].score < 0.97 * plain.score


def test_the_training_limit_is_the_service_clamp_on_the_command() -> None:
    """At a constant m_a an applied limit of m_a x L is the service's clamp of the command at L: the batched
    figures against a frame-by-frame controller that clamps its own command (no limit in the plant), on a road
    where the lowest member commands far beyond 8 kN."""
    from controller.core import DEFAULT_FORCE_LIMIT
    from plant_emulator.actuator import ActuatorConfig
    from plant_emulator.compare import road_lanes
    from plant_emulator.offline import Passive, simulate
    from plant_emulator.profiles import Fault
    from plant_emulator.sim import Setup
    from synth.bank_tuning import FORCE_LIMIT, training_figures

    v = paper_vehicle()
    K = np.asarray(load_gains(BANK).bank[0].gain, float).reshape(1, 4)
    m_a = 0.1

    class Clamped:
        lanes = 1

        def forces(self, t: float, x: np.ndarray, ms: float, mu: float) -> np.ndarray:
            return np.clip(K @ x[:, :1], -FORCE_LIMIT, FORCE_LIMIT)[0]

    ((score, stroke, _),) = training_figures(v, [K], m_a, roads=("iso-D",), seeds=(100,), duration=5.0)
    ((free, _, _),) = training_figures(v, [K], m_a, force_limit=1e9, roads=("iso-D",), seeds=(100,), duration=5.0)
    road, _ = road_lanes(("iso-D",), [100], 5.0)
    setup = Setup(v, road=road, fault=Fault.constant(m_a), duration=5.0, actuator=ActuatorConfig())
    m, _ = simulate(setup, Clamped())
    p, _ = simulate(setup, Passive(1))
    assert FORCE_LIMIT == DEFAULT_FORCE_LIMIT
    assert m.lane(0)["peak_force"] == pytest.approx(m_a * FORCE_LIMIT)  # the clamp acts on this road
    # the batched run is the compiled loop, the frame-by-frame one the numpy reference: they agree to ~1e-6
    assert score == pytest.approx(m.lane(0)["rms_accel"] / p.lane(0)["rms_accel"], rel=1e-4)
    assert stroke == pytest.approx(m.lane(0)["peak_stroke_ratio"], rel=1e-4)
    assert score > free + 0.02  # and it matters (measured: 0.459 against 0.420)


@pytest.mark.slow
def test_a_tuned_member_is_the_best_certified_candidate(monkeypatch: pytest.MonkeyPatch) -> None:
    """design_member with the tuning: the first-ranked candidate at m_a ~ 0.5, with its reach and a Theorem 1
    certificate on its interval; without it, the plain H2 gain."""
    import synth.bank
    from synth.bank import DEFAULT_WEIGHTS, design_member, member_candidates, member_gain

    v = paper_vehicle()
    ranked = member_candidates(v, 0.45, 0.55, DEFAULT_WEIGHTS)  # ranked once: design_member is handed it
    asked = []

    def same_ranking(*args: object) -> object:
        asked.append(args)
        return ranked

    monkeypatch.setattr(synth.bank, "member_candidates", same_ranking)
    m = design_member(v, 0.45, 0.55, DEFAULT_WEIGHTS, 0.01, 0.1, 1.0, 0.1, "auto")
    assert asked == [(v, 0.45, 0.55, DEFAULT_WEIGHTS)]  # design_member ranks this interval's candidates
    best = ranked[0]
    assert np.allclose(m.K, best.K) and m.added_damping == best.added_damping > 0
    assert m.train_score == pytest.approx(best.score) and m.analysis.gamma > 0 and m.reach[1] >= 0.55
    K0, cost0 = member_gain(v, 0.45, 0.55, DEFAULT_WEIGHTS)
    assert not np.allclose(m.K, K0)
    plain = design_member(v, 0.45, 0.55, DEFAULT_WEIGHTS, 0.01, 0.1, 1.0, 0.1, "auto", tune=False)  # --no-tune
    assert np.allclose(plain.K, K0) and plain.cost == pytest.approx(cost0) and plain.train_score is None
    assert plain.added_damping == 0 and plain.analysis.gamma > 0


# --- the committed bank file -----------------------------------------------------------------------------------

def _doc() -> dict:
    return tomllib.loads(BANK.read_text())


def test_the_shipped_bank_verifies_member_by_member() -> None:
    from synth.verify import VERIFY_MARGIN, verify

    g = load_gains(BANK)
    assert len(g.bank) >= 8 and g.design.fault_min == 0.1 and g.design.fault_max == 1.0
    rows = _doc()["bank"]["members"]
    assert all(r["train_score"] > 0 and r["added_damping"] >= 0 for r in rows)  # every member was tuned
    rep = verify(g)
    names = [f.name for f in rep.families]
    for k in range(len(g.bank)):
        assert any(n.startswith(f"bank member {k}: ") for n in names)  # its Theorem 1 certificate
        assert f"bank member {k} reach" in names
    assert not rep.failures(VERIFY_MARGIN), rep.failures(VERIFY_MARGIN)[:1]


def test_a_tampered_member_gain_fails_verify() -> None:
    from synth.verify import VERIFY_MARGIN, verify

    doc = _doc()
    doc["bank"]["members"][3]["gain"][0] *= 3.0
    g = parse_gains(with_hash(doc), "tampered.toml")
    bad = [f.name for f in verify(g).failures(VERIFY_MARGIN)]
    assert any(n.startswith("bank member 3") for n in bad), bad


def test_an_overstated_reach_fails_verify() -> None:
    from synth.verify import VERIFY_MARGIN, verify

    doc = _doc()
    low = doc["bank"]["members"][0]
    assert low["reach_hi"] < 0.5  # the lowest member cannot meet a recovered actuator
    low["reach_hi"] = 1.0
    bad = [f.name for f in verify(parse_gains(with_hash(doc), "t.toml")).failures(VERIFY_MARGIN)]
    assert "bank member 0 reach" in bad


@pytest.mark.parametrize(("edit", "message"), [
    (lambda d: d["bank"]["members"].pop(1), "must start inside the previous member's"),
    (lambda d: d["bank"]["members"][0].update(reach_hi=0.01), "must contain the interval"),
    (lambda d: d["design"].update(fault_max=0.5), "the safe member (the file's design) must cover"),
    (lambda d: d["bank"]["members"][0].update(gain=[1.0, 2.0]), "must be 4 finite numbers"),
    (lambda d: d["bank"]["members"][0].update(colour=1), "unknown field"),
])
def test_bad_bank_tables_are_refused_in_one_line(edit, message: str) -> None:  # type: ignore[no-untyped-def]
    doc = _doc()
    edit(doc)
    with pytest.raises(GainsFileError, match=re.escape(message)) as exc:
        parse_gains(with_hash(doc), "b.toml")
    assert str(exc.value).startswith("b.toml: bank") and "\n" not in str(exc.value)


def test_a_file_without_a_bank_reads_as_before() -> None:
    g = load_gains(REPO / "qcar_model" / "data" / "paper_Ka.toml")
    assert g.bank == ()


# --- selection and supervisor (pure) ---------------------------------------------------------------------------

MEMBERS = (Member(0.1, 0.2, 0.1, 0.3), Member(0.18, 0.5, 0.1, 0.8), Member(0.45, 1.0, 0.1, 1.0))


def test_select_takes_the_safe_member_when_the_estimate_cannot_be_trusted() -> None:
    assert select(1, 0.0, 10.0, 0.3, SELECT_CONF_MIN - 0.01, 0.0, MEMBERS, 0.1).member == SAFE
    assert select(1, 0.0, 10.0, 0.3, 1.0, STALE_S + 0.01, MEMBERS, 0.1).member == SAFE
    assert select(1, 0.0, 10.0, 1.2, 1.0, 0.0, MEMBERS, 0.1).reason == "estimate out of range"
    assert select(SAFE, 0.0, 10.0, 0.3, 1.0, 0.0, MEMBERS, 0.1).member == 1


def test_select_keeps_the_member_within_its_hysteresis_and_moves_to_the_nearest_middle() -> None:
    assert select(0, 0.0, 10.0, 0.2 + HYSTERESIS * 0.9, 1.0, 0.0, MEMBERS, 0.1).member == 0
    assert select(0, 0.0, 10.0, 0.2 + HYSTERESIS * 1.1, 1.0, 0.0, MEMBERS, 0.1).member == 1
    assert select(SAFE, 0.0, 10.0, 0.46, 1.0, 0.0, MEMBERS, 0.1).member == 1  # 0.46: nearer 1's middle
    assert select(SAFE, 0.0, 10.0, 0.7, 1.0, 0.0, MEMBERS, 0.1).member == 2


def test_select_waits_the_dwell_between_members_but_never_for_safe() -> None:
    assert select(0, 10.0, 10.0 + DWELL_S * 0.5, 0.9, 1.0, 0.0, MEMBERS, 0.1).member == 0
    assert select(0, 10.0, 10.0 + DWELL_S * 1.01, 0.9, 1.0, 0.0, MEMBERS, 0.1).member == 2
    assert select(0, 10.0, 10.0 + DWELL_S * 0.5, 0.9, 0.0, 0.0, MEMBERS, 0.1).member == SAFE


def test_supervisor_trips_on_the_reach_and_the_stroke_then_holds() -> None:
    s = Supervisor(zmax=0.1)
    low = MEMBERS[0]
    assert s.check(1.0, low, REACH_SHARE * low.reach_hi * 0.99, True, 0.0, 0.1) == ""
    assert s.check(1.0, low, 0.3, False, 0.0, 0.1) == ""  # an unexcited fast estimate is not read
    assert "reach" in s.check(1.0, low, REACH_SHARE * low.reach_hi * 1.01, True, 0.0, 0.1)
    assert s.trips == 1 and s.holding
    assert s.check(1.0 + TRIP_HOLD_S * 0.5, None, 0.3, True, 0.0, 0.3) == "supervisor holds"
    assert s.check(1.0 + TRIP_HOLD_S * 1.1, None, 0.9, True, 0.0, 0.3) == "supervisor holds"  # not caught up
    assert s.check(1.0 + TRIP_HOLD_S * 1.1, None, 0.9, True, 0.0, 0.85) == ""
    assert not s.holding
    top = MEMBERS[2]  # reach 1: the estimate cannot trip it, the stroke can
    assert s.check(5.0, top, 1.2, True, 0.0, 1.0) == ""
    assert "stroke" in s.check(5.0, top, 1.0, True, STROKE_GUARD * 0.1 * 1.01, 1.0)


def test_the_safe_member_holds_from_the_start_until_the_estimate_has_settled() -> None:
    """From a cold start the published estimate slides down from its prior; the supervisor holds safe until an
    excited sample finds it within CAUGHT_UP of the fast estimate, once, and counts no trip."""
    from controller.bank import CAUGHT_UP

    s = Supervisor(zmax=0.1)
    assert s.check(0.05, None, 0.1, False, 0.0, 1.0) == "estimate settling"  # unexcited: nothing read
    assert s.check(0.2, None, 0.1, True, 0.0, 0.8) == "estimate settling"  # still near its prior
    assert s.check(0.6, None, 0.12, True, 0.0, 0.12 + CAUGHT_UP * 0.9) == ""
    assert not s.settling and not s.holding and s.trips == 0
    assert s.check(0.7, None, 0.12, True, 0.0, 0.9) == ""  # settled once: a disagreement later is not a hold


# --- the service's controller in the loop (offline) ------------------------------------------------------------

def _run(name: str):  # type: ignore[no-untyped-def]
    from hil.bank_eval import run_law, scenario_setup

    return run_law(scenario_setup(str(REPO / "plant_emulator" / "scenarios" / f"{name}.toml")), "service",
                   load_gains(BANK))


def test_a_sudden_recovery_trips_the_supervisor_at_once_and_stays_bounded() -> None:
    """0.1 -> 1 at 5 s on ISO D: the lowest members are unstable at m_a = 1; the supervisor drops to the safe
    member within 150 ms, the peaks stay below the constraints, and the bank ends on the top member."""
    r = _run("health_step_0.1_to_1_iso_d")
    law = r.law
    assert law is not None
    before = [c for c in law.changes if c[0] < 5.0]
    assert before and before[-1][2] <= 1  # on a low member when the actuator recovers
    trip = next(c for c in law.changes if c[0] >= 5.0)
    assert trip[2] == SAFE and trip[0] - 5.0 < 0.15, trip
    assert np.max(r.stroke) < 1.0 and np.max(r.tire) < 1.0
    assert law.member[-1] == len(load_gains(BANK).bank) - 1


def test_a_fault_moves_down_the_bank_without_a_trip() -> None:
    r = _run("health_step_1_to_0.1_iso_d")
    law = r.law
    assert law is not None and law.ctrl.supervisor_trips == 0
    assert law.member[4900] == len(load_gains(BANK).bank) - 1 and law.member[-1] in (0, 1)  # the two lowest
    assert np.max(r.stroke) < 1.0 and np.max(r.tire) < 1.0


def test_a_cold_start_on_a_faulty_actuator_goes_straight_to_a_low_member() -> None:
    """m_a = 0.1 from the start, ISO D: safe while the estimate settles, then one move to one of the lowest
    members (not through the top member: it would meet m_a = 0.1 with a tenth of its force)."""
    from hil.bank_eval import lane, run_law
    from plant_emulator.actuator import ActuatorConfig
    from plant_emulator.compare import road_lanes
    from plant_emulator.profiles import Fault
    from plant_emulator.sim import Setup

    g = load_gains(BANK)
    road, _ = road_lanes(("iso-D",), [0], 3.0)
    r = run_law(Setup(g.vehicle, road=lane(road, 0), fault=Fault.constant(0.1), duration=3.0,
                      actuator=ActuatorConfig()), "service", g)
    assert r.law is not None
    changes = r.law.changes
    assert changes and changes[0][1] == SAFE and g.bank[changes[0][2]].lo <= 0.2, changes
    assert r.law.member[-1] in (0, 1) and r.law.ctrl.supervisor_trips == 0


def test_the_health_frame_carries_the_member(tmp_path: Path) -> None:
    from can_db.frames import decode

    r = _run("health_step_1_to_0.3_iso_c")
    assert r.law is not None
    fid, payload = r.law.ctrl.health_frame()
    _, _, h = decode(fid, payload)
    assert h.bank and h.member == r.law.member[-1] and h.switches == r.law.ctrl.counts.member_switches % 256
    assert 0 <= h.member < 15


def test_pdc_refuses_a_bank_in_one_line() -> None:
    from plant_emulator.offline import Pdc

    with pytest.raises(ValueError, match="a design bank") as exc:
        Pdc.from_files([load_gains(BANK)])
    assert "\n" not in str(exc.value)


def _member_failures(v: Any, member: Any, dbar: float) -> list[str]:
    """An oracle apart from the LMIs: at each T-S vertex's masses and at m_a = both ends of the member's interval
    and of its reach, the closed loop x' = (A + m_a B K) x has every eigenvalue in the open left half-plane, and
    its delay margin (synth.report.delay_margin, a frequency sweep) exceeds the design's d_bar."""
    from qcar_model.vertices import plant_matrices
    from synth.report import delay_margin

    K = np.asarray(member.gain, dtype=float).reshape(1, 4)
    bad = []
    for ms, mu in vertex_masses(v):
        P = plant_matrices(v, ms, mu)
        for m_a in sorted({member.reach_lo, member.lo, member.hi, member.reach_hi}):
            worst = float(np.linalg.eigvals(P.A + m_a * P.B @ K).real.max())
            if not worst < 0.0:
                bad.append(f"[{member.lo:g}, {member.hi:g}] at m_a {m_a:g}, ms {ms:g}: eigenvalue real part {worst:g}")
            elif not delay_margin(P.A, P.B, K, m_a) > dbar:
                bad.append(f"[{member.lo:g}, {member.hi:g}] at m_a {m_a:g}, ms {ms:g}: delay margin under {dbar:g} s")
    return bad


def test_every_member_is_stable_wherever_the_switching_can_meet_it() -> None:
    """Within its detection time a member meets m_a in [floor, what the supervisor lets through]: the selection
    moves it only within its interval +- the hysteresis, and the supervisor leaves it once the fast estimate
    passes REACH_SHARE of its reach, both inside its stated reach. There the loop is stable and tolerates the
    design's delay, computed here from the closed loop's eigenvalues and a delay-margin sweep, not from the
    file's certificate."""
    g = load_gains(BANK)
    for m in g.bank:
        assert m.reach_lo <= m.lo and m.reach_lo == pytest.approx(g.design.fault_min)
        assert m.hi + HYSTERESIS <= m.reach_hi or m.reach_hi == 1.0
        assert 0.0 < REACH_SHARE < 1.0  # the supervisor leaves a member before the edge of its reach
    assert [f for m in g.bank for f in _member_failures(g.vehicle, m, g.design.dbar_s)] == []


@pytest.mark.parametrize("how", ["positive feedback", "the body-velocity gain's sign flipped"])
def test_the_member_oracle_fails_a_destabilising_gain(how: str) -> None:
    """The oracle above can fail: a member whose gain is made destabilising is reported."""
    import dataclasses

    g = load_gains(BANK)
    m = g.bank[len(g.bank) // 2]
    K = np.asarray(m.gain, dtype=float).reshape(4).copy()
    if how == "positive feedback":
        K = -3.0 * K
    else:
        K[2] = -K[2]  # the skyhook term pushes with the body's velocity: far more than the damper takes out
    broken = dataclasses.replace(m, gain=K.reshape(1, 4))
    assert _member_failures(g.vehicle, broken, g.design.dbar_s)


@pytest.mark.slow
def test_analyse_reports_a_member_over_its_interval() -> None:
    """``qcar-synth analyse --member K``: Theorem 1 with the member's gain fixed, re-solved and re-checked in numpy,
    close to the gamma the file states; an index out of the bank is one line, exit 2."""
    import json
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "synth.cli", "analyse", str(BANK), "--member", "13", "--form", "design",
                        "--json"], capture_output=True, text=True, cwd=REPO, timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout)
    (m,) = out["members"]
    assert m["member"] == 13 and m["rechecked"] and m["gamma"] == pytest.approx(m["stored_gamma"], rel=0.02)
    bad = subprocess.run([sys.executable, "-m", "synth.cli", "analyse", str(BANK), "--member", "14"],
                         capture_output=True, text=True, cwd=REPO, timeout=120)
    assert bad.returncode == 2 and "0..13" in bad.stderr and len(bad.stderr.strip().splitlines()) == 1
