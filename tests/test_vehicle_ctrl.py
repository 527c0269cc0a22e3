"""The controller with a vehicle law: its row on the four STATE frames, the fallback to its corner design, the
return with a ramp, and the bad inputs refused in one line. Frames built by the plant's and the other controllers'
own E2E transmitters; the expected force computed here from the file's matrix (numpy), not by the controller."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from can_db import Corner, CtrlHealth, E2ETransmitter, ForceCommand, MassFrame, Mode, Node, StateFrame
from controller.core import LAW_RAMP_S, ControllerParams, SuspensionController
from qcar_model.gainsfile import load_gains
from qcar_model.membership import memberships
from qcar_model.vehiclegains import load_vehicle_gains

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "qcar_model" / "data"
LAW = load_vehicle_gains(DATA / "full_vehicle_law.toml")
FRONT = load_gains(DATA / "full_front.toml")
RATE = 1000.0
T = 1.0 / RATE
#: The STATE signals' resolution (the DBC's): states on this grid cross the bus exactly.
RES = np.tile([3.125e-5, 3.125e-5, 5e-4, 1e-3], 4)


def on_grid(y: np.ndarray) -> np.ndarray:
    return np.round(y / RES) * RES


class Car:
    """The plant's four corners and the three other controllers, as E2E transmitters."""

    def __init__(self) -> None:
        self.plant = {c: E2ETransmitter(Node.PLANT, c) for c in Corner}
        self.peers = {c: E2ETransmitter(Node.CTRL, c) for c in Corner}

    def tick(self, y: np.ndarray, skip: tuple[Corner, ...] = (), silent: tuple[Corner, ...] = (),
             mass: bool = False) -> list[tuple[int, bytes]]:
        out = []
        for c in Corner:
            if c not in skip:
                out.append(self.plant[c].encode(StateFrame(*(float(v) for v in y[4 * c:4 * c + 4]))))
            if mass:
                v = FRONT.vehicle
                out.append(self.plant[c].encode(MassFrame((v.ms_min + v.ms_max) / 2, (v.mu_min + v.mu_max) / 2)))
            if c is not Corner.FL and c not in silent:
                out.append(self.peers[c].encode(ForceCommand(0.0, Mode.ACTIVE, 0)))
        return out


def corner_force(x: np.ndarray) -> float:
    """What FL falls back to: the law's decentralised fallback on FL's own state (the file has one)."""
    assert LAW.fallback is not None
    return float(LAW.fallback.K[0, :4] @ x)


def design_force(x: np.ndarray) -> float:
    """FL's --gains design at the premise's middle (what a law without a fallback falls back to)."""
    v = FRONT.vehicle
    h = memberships((v.ms_min + v.ms_max) / 2, (v.mu_min + v.mu_max) / 2, v.ms_min, v.ms_max, v.mu_min, v.mu_max).h
    return float(sum(hj * FRONT.gains[j] @ x for j, hj in enumerate(h)))


def run(ctrl: SuspensionController, car: Car, k0: int, n: int, y: np.ndarray, **kw: object) -> list[float]:
    forces = []
    for k in range(k0, k0 + n):
        t = k * T
        frames = [(fid, p, t) for fid, p in car.tick(y, mass=k % 10 == 0, **kw)]  # type: ignore[arg-type]
        out = ctrl.update(t, T, frames)
        forces.append(out.values[0])
    return forces


@pytest.fixture
def ctrl() -> SuspensionController:
    c = SuspensionController(FRONT, ControllerParams(Corner.FL, RATE), LAW)
    c.configure()
    c.activate(0.0)
    return c


def test_the_row_acts_on_the_four_frames_and_falls_back_when_a_peer_goes_silent(ctrl: SuspensionController) -> None:
    rng = np.random.default_rng(3)
    y = on_grid(rng.normal(0.0, 1.0, 16) * np.tile([0.01, 0.005, 0.1, 0.2], 4))
    car = Car()
    u = run(ctrl, car, 1, 400, y)  # INIT -> ACTIVE, then the ramp from the corner design to the law
    assert ctrl.mode is Mode.ACTIVE and ctrl.law_acting
    law_u = float(LAW.K[0] @ y)
    assert u[-1] == pytest.approx(law_u, abs=0.5)  # the FORCE_CMD field's resolution
    assert abs(law_u - corner_force(y[:4])) > 50  # the two laws differ here, so the test tells them apart
    assert ctrl.law_change is not None and ctrl.law_change.acting
    ctrl.law_change = None
    # the RR controller goes silent: within PEER_CMD_AGE_PERIODS the corner design acts, said once
    u = run(ctrl, car, 401, 10, y, silent=(Corner.RR,))
    assert u[-1] == pytest.approx(corner_force(y[:4]), abs=0.5)
    assert u.index(u[-1]) <= 4
    assert ctrl.law_change is not None and not ctrl.law_change.acting and "RR controller" in ctrl.law_change.reason
    assert ctrl.counts.law_fallbacks == 1
    frame = ctrl.health_frame()
    from can_db.frames import decode

    h = decode(*frame)[2]
    assert isinstance(h, CtrlHealth) and h.cross_stale and not h.vehicle
    # RR back: the law returns over LAW_RAMP_S, not in one step
    u = run(ctrl, car, 411, round(LAW_RAMP_S * RATE) + 5, y)
    steps = np.abs(np.diff(u))
    assert np.max(steps) < 0.05 * abs(law_u - corner_force(y[:4])) + 1
    assert u[-1] == pytest.approx(law_u, abs=0.5) and ctrl.law_acting


def test_a_law_without_a_fallback_falls_back_to_the_gains_design() -> None:
    law = dataclasses.replace(LAW, fallback=None)
    c = SuspensionController(FRONT, ControllerParams(Corner.FL, RATE), law)
    c.configure()
    c.activate(0.0)
    y = on_grid(np.tile([0.01, 0.002, 0.1, -0.2], 4))
    car = Car()
    run(c, car, 1, 300, y)
    u = run(c, car, 301, 10, y, silent=(Corner.FR,))
    assert not c.law_acting and u[-1] == pytest.approx(design_force(y[:4]), abs=0.5)


def test_a_stale_cross_state_hands_over_to_the_corner_design(ctrl: SuspensionController) -> None:
    y = on_grid(np.tile([0.01, 0.002, 0.1, -0.2], 4))
    car = Car()
    run(ctrl, car, 1, 300, y)
    assert ctrl.law_acting
    run(ctrl, car, 301, 3, y, skip=(Corner.RL,))  # RL's STATE missing: two ticks behind after the second
    assert not ctrl.law_acting and "STATE_RL" in (ctrl.law_change.reason if ctrl.law_change else "")


def test_the_filters_take_the_other_corners_frames(ctrl: SuspensionController) -> None:
    from can_db import Kind

    ids = set(ctrl.receive_ids)
    assert {Kind.STATE.frame_id(c) for c in Corner} <= ids
    assert {Kind.FORCE_CMD.frame_id(c) for c in Corner if c is not Corner.FL} <= ids
    assert Kind.FORCE_CMD.frame_id(Corner.FL) not in ids


def ctrl_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "controller.cli", "--interface", "virtual", "--iface", "t",
                           *args, "--duration", "0.1"], capture_output=True, text=True, timeout=120, cwd=ROOT)


@pytest.mark.parametrize(("args", "says"), [
    (["--gains", str(DATA / "full_vehicle_law.toml"), "--corner", "FL"], "give it to qcar-ctrl as --vehicle-law"),
    (["--gains", str(DATA / "full_front.toml"), "--vehicle-law", str(DATA / "full_vehicle_law.toml")],
     "name the corner this instance runs"),
    (["--gains", str(DATA / "full_front.toml"), "--vehicle-law", str(DATA / "full_vehicle_law.toml"),
      "--corner", "RL"], "not the same car"),
    (["--gains", str(DATA / "full_front.toml"), "--vehicle-law", str(DATA / "full_front.toml"), "--corner", "FL"],
     "kind"),
])
def test_bad_vehicle_law_inputs_are_one_line_and_exit_2(args: list[str], says: str) -> None:
    r = ctrl_cli(*args)
    assert r.returncode == 2, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and says in lines[0], r.stderr
