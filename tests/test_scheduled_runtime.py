"""qcar-ctrl with scheduled gains: the fallback gain on stale masses, premise_mismatch when the masses move too fast.

Driven on a virtual clock through ``SuspensionController.update`` (no bus): frames in, FORCE_CMD out.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from can_db import Corner, CtrlStatus, Kind, MassFrame, Mode, StateFrame, decode, encode
from controller.core import ControllerParams, SuspensionController
from controller.modes import MASS_FAILSAFE_S, RECOVER_AFTER_STATES
from qcar_model.gainsfile import GainsFile, dumps, load_gains, with_hash

P = 1e-3
SID, MID = Kind.STATE.frame_id(Corner.FL), Kind.MASS.frame_id(Corner.FL)
X = (0.01, -0.002, 0.05, -0.1)
KF = [-2.0e4, 3.0e4, -1.5e4, 1.0e3]


def scheduled_file(tmp: Path, delta: float = 0.01, fallback: bool = True) -> GainsFile:
    """The paper's K_a rows as a 'scheduled' file with delta, the premise age, and a fallback gain."""
    data = tomllib.loads(Path("qcar_model/data/paper_Ka.toml").read_text())
    data.pop("content_hash")
    data["design"].update({"variant": "scheduled", "mismatch": delta, "mass_rate_ms": 100.0, "mass_rate_mu": 10.0,
                           "premise_age_s": 0.02})
    if fallback:
        data["fallback"] = {"gain": KF, "certified": False}
    (tmp / "s.toml").write_text(dumps(with_hash(data)))
    return load_gains(tmp / "s.toml")


class Run:
    """A controller on a virtual clock, fed STATE every cycle and MASS every 10 cycles while ``masses`` is set."""

    def __init__(self, g: GainsFile) -> None:
        self.c = SuspensionController(g, ControllerParams(Corner.FL, 1000.0))
        self.c.configure()
        self.c.activate(0.0)
        self.t, self.k, self.sc, self.mc = 0.0, 0, 0, 0
        self.masses: tuple[float, float] | None = (973.0, 114.0)

    def step(self) -> tuple[float, Mode, bool, bool]:
        self.t += P
        self.k += 1
        rx = [(SID, encode(StateFrame(*X), Corner.FL, self.sc)[1], self.t - 2e-4)]
        self.sc = (self.sc + 1) % 16
        if self.masses is not None and self.k % 10 == 1:
            rx.append((MID, encode(MassFrame(*self.masses), Corner.FL, self.mc)[1], self.t - 3e-4))
            self.mc = (self.mc + 1) % 16
        out = self.c.update(self.t, P, rx)
        force, mode, _, _, _, _, _, fallback, mismatch = out.values
        return force, mode, fallback, mismatch


def test_stale_masses_use_the_fallback_gain_flagged_and_never_failsafe(tmp_path: Path) -> None:
    g = scheduled_file(tmp_path)
    r = Run(g)
    for _ in range(RECOVER_AFTER_STATES + 20):
        force, mode, fb, _ = r.step()
    assert mode is Mode.ACTIVE and not fb
    scheduled_force = force
    r.masses = None  # the MASS stream stops
    seen: list[tuple[float, Mode, bool]] = []
    for _ in range(round(2 * MASS_FAILSAFE_S / P)):
        force, mode, fb, _ = r.step()
        seen.append((force, mode, fb))
    assert all(m is Mode.ACTIVE for _, m, _ in seen)  # no FAILSAFE, no zero force
    assert not seen[int(0.9 * MASS_FAILSAFE_S / P)][2] and seen[-1][2]  # the flag comes with the stale masses
    assert seen[-1][0] == pytest.approx(float(np.dot(KF, X)), abs=0.25)  # the fallback law, FORCE_CMD's 0.25 N
    assert seen[-1][0] != pytest.approx(scheduled_force, abs=1.0)
    assert r.c.counts.fallback_cycles > 0.9 * MASS_FAILSAFE_S / P
    r.t += P
    cmd = r.c.update(r.t, P, [])  # one more cycle, decoded from the bytes that go on the bus
    assert decode(cmd.frame_id, cmd.payload)[2].fallback  # type: ignore[union-attr]
    r.masses = (973.0, 114.0)  # masses return: the scheduled law again, flag off
    for _ in range(20):
        force, mode, fb, _ = r.step()
    assert mode is Mode.ACTIVE and not fb and force == pytest.approx(scheduled_force, abs=0.25)


def test_without_a_fallback_stale_masses_still_end_in_failsafe(tmp_path: Path) -> None:
    r = Run(scheduled_file(tmp_path, fallback=False))  # K_a's rows differ: no fallback of its own
    assert r.c.gains_file.fallback is None
    for _ in range(RECOVER_AFTER_STATES + 5):
        r.step()
    r.masses = None
    for _ in range(round(1.2 * MASS_FAILSAFE_S / P)):
        force, mode, fb, _ = r.step()
    assert mode is Mode.FAILSAFE and force == 0.0 and not fb


def test_equal_rule_gains_are_their_own_fallback_so_stale_masses_change_nothing() -> None:
    g = load_gains("qcar_model/data/paper_Ks.toml")  # one gain for all four rules
    assert g.fallback is not None and g.fallback.source == "rules"
    r = Run(g)
    for _ in range(RECOVER_AFTER_STATES + 20):
        before, _, _, _ = r.step()
    r.masses = None
    for _ in range(round(1.2 * MASS_FAILSAFE_S / P)):
        force, mode, fb, _ = r.step()
    assert mode is Mode.ACTIVE and fb and force == pytest.approx(before, abs=1e-9)


def test_premise_mismatch_flags_masses_faster_than_certified_and_counts_it_in_ctrl_status(tmp_path: Path) -> None:
    g = scheduled_file(tmp_path, delta=0.01)
    r = Run(g)
    # slow enough: 10 kg/s sprung, 1 kg/s unsprung for 2 s moves the weights < 0.005 over tau (40 ms of steps)
    flags = []
    for k in range(2000):
        r.masses = (880.0 + 0.01 * k, 105.0 + 0.001 * k)
        flags.append(r.step()[3])
    assert not any(flags) and r.c.counts.premise_mismatches == 0
    # a jump across the premise range in one MASS frame: far faster than certified
    r.masses = (1070.0, 123.0)
    flags = [r.step()[3] for _ in range(40)]
    assert any(flags) and r.c.counts.premise_mismatches == sum(flags)
    n = r.c.counts.premise_mismatches
    fid, payload = r.c.status_frame(0)
    st = decode(fid, payload)[2]
    assert isinstance(st, CtrlStatus) and st.premise_mismatches == n % 256
    # once the weights settle (tau = dbar + premise age later), the flag goes away
    assert not any(r.step()[3] for _ in range(40))


def test_unscheduled_gains_never_flag_a_premise_mismatch() -> None:
    r = Run(load_gains("qcar_model/data/paper_Ka.toml"))
    for k in range(200):
        r.masses = (880.0 + 5.0 * k, 110.0)  # a fast change: not this file's concern (no delta certified)
        assert not r.step()[3]


def test_a_certified_all_pairs_file_falls_back_to_its_first_rule_gain(theorem2_gains: Path) -> None:
    """Its certificate holds each pair (A_i, K_1) alone, so K_1 is certified over the whole range."""
    g = load_gains(theorem2_gains)
    assert g.fallback is not None and g.fallback.certified and g.fallback.source == "rules"
    assert np.array_equal(g.fallback.gain, g.gains[0:1])
