"""Gains reload (SIGHUP): checked off the loop, switched between cycles, blended over RELOAD_RAMP_S.

The controller core on its own (pure, exact figures), then ``qcar-ctrl`` as a process
on the bus with a steady peer: a good file is switched to bumplessly (every step
between two ACTIVE commands at most 1/N of the gap between the laws), a bad one is
refused with a warning and the old gains stay; the log lines carry journald
priorities when stderr is the journal stream.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO, NetNS
from procs import GROUP, PEER

from can_db import Corner, CtrlInfo, MassFrame, Mode, StateFrame, decode, encode
from controller.core import RELOAD_RAMP_S, ControllerParams, SuspensionController
from qcar_model.gainsfile import GainsFile, load_gains
from qcar_model.membership import memberships

KS = REPO / "qcar_model/data/paper_Ks.toml"
KA = REPO / "qcar_model/data/paper_Ka.toml"
X = (0.004, 0.0, 0.0, 0.0)  # a steady state: |K x| is a few hundred newtons for both paper gains


def law(g: GainsFile, x: tuple[float, ...] = X, ms: float = 973.0, mu: float = 114.0) -> float:
    """u = sum_j h_j K_j x (eq. 11), with numpy."""
    v = g.vehicle
    h = np.array(memberships(ms, mu, v.ms_min, v.ms_max, v.mu_min, v.mu_max).h)
    return float(h @ (np.asarray(g.gains) @ np.asarray(x)))


class Drive:
    """Feeds one valid STATE (and a MASS every 10th cycle) per 1 ms cycle to a controller."""

    def __init__(self, ctrl: SuspensionController) -> None:
        self.ctrl, self.k, self.t = ctrl, 0, 0.0

    def cycle(self, with_state: bool = True) -> tuple[float, Mode]:
        self.t += 1e-3
        frames = []
        if with_state:
            frames.append((*encode(StateFrame(*X), Corner.FL, self.k % 16), self.t))
            if self.k % 10 == 0:
                frames.append((*encode(MassFrame(973.0, 114.0), Corner.FL, (self.k // 10) % 16), self.t))
            self.k += 1
        out = self.ctrl.update(self.t, 1e-3, frames)
        return out.command.force, out.command.mode


def active_on(g: GainsFile) -> tuple[SuspensionController, Drive]:
    """A 1 kHz controller on ``g``, driven for 50 cycles (ACTIVE from the fifth valid state)."""
    ctrl = SuspensionController(g, ControllerParams(Corner.FL, 1000.0))
    ctrl.configure()
    ctrl.activate(0.0)
    d = Drive(ctrl)
    for _ in range(50):
        d.cycle()
    return ctrl, d


def test_a_staged_gains_file_is_blended_in_over_the_ramp_then_acts_alone() -> None:
    g1, g2 = load_gains(KS), load_gains(KA)
    ctrl, d = active_on(g1)
    u, mode = d.cycle()
    u1, u2 = law(g1), law(g2)
    assert mode is Mode.ACTIVE and u == pytest.approx(u1, rel=1e-12) and abs(u2 - u1) > 50.0
    ctrl.stage(g2, certified=True)
    n = round(RELOAD_RAMP_S / 1e-3)
    got = [d.cycle()[0] for _ in range(n + 10)]
    want = [u1 + min(j / n, 1.0) * (u2 - u1) for j in range(1, n + 11)]
    assert got == pytest.approx(want, rel=1e-12, abs=1e-9)
    assert ctrl.pending is None and ctrl.gains_switches == 1 and ctrl.gains_file is g2
    info = decode(*ctrl.info_frame(1e-4))[2]
    assert isinstance(info, CtrlInfo) and info.gains_hash == g2.hash32 and info.certified


def test_a_cycle_out_of_active_ends_the_blend_and_active_resumes_on_the_new_law() -> None:
    g1, g2 = load_gains(KS), load_gains(KA)
    ctrl, d = active_on(g1)
    ctrl.stage(g2, certified=False)
    for _ in range(10):
        d.cycle()  # a tenth of the ramp
    modes = [d.cycle(with_state=False)[1] for _ in range(30)]  # the plant falls silent: DEGRADED, FAILSAFE
    assert Mode.FAILSAFE in modes
    back = [d.cycle() for _ in range(20)]
    active = [u for u, m in back if m is Mode.ACTIVE]
    assert active and active == pytest.approx([law(g2)] * len(active), rel=1e-12)


def test_staging_twice_before_a_cycle_switches_to_the_last_file() -> None:
    g1, g2 = load_gains(KS), load_gains(KA)
    g3 = dataclasses.replace(g2, gains=np.asarray(g2.gains) * 0.5, content_hash="sha256:" + "ab" * 32)
    ctrl = SuspensionController(g1, ControllerParams(Corner.FL, 1000.0))
    ctrl.configure()
    ctrl.activate(0.0)
    ctrl.stage(g2, False)
    ctrl.stage(g3, False)
    Drive(ctrl).cycle()
    assert ctrl.gains_file is g3 and ctrl.gains_switches == 1


def _journal_pipe() -> tuple[int, int, str]:
    """A pipe whose write end plays systemd's journal stream: (read fd, write fd, its JOURNAL_STREAM)."""
    r, w = os.pipe()
    st = os.fstat(w)
    return r, w, f"{st.st_dev}:{st.st_ino}"


@pytest.mark.tier2
def test_tier2_sighup_switches_a_good_file_bumplessly_and_refuses_a_bad_one(
        netns: NetNS, child_env: dict[str, str], tmp_path: Path) -> None:
    gains = tmp_path / "gains.toml"
    gains.write_text(KS.read_text())
    stats = tmp_path / "stats.json"
    port = 43710
    bus = ["--interface", "udp_multicast", "--iface", GROUP, "--port", str(port)]
    peer = subprocess.Popen(netns.python(PEER, "steady", "--group", GROUP, "--port", str(port), "--duration", "120",
                                         "--state", ",".join(map(str, X))),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=child_env)
    r, w, stream = _journal_pipe()
    ctrl = None
    try:
        assert peer.stdout is not None and "ready" in peer.stdout.readline()
        ctrl = subprocess.Popen(netns.python("-m", "controller.cli", *bus, "--gains", str(gains), "--allow-uncertified",
                                             "--stats-json", str(stats)),
                                stdout=subprocess.DEVNULL, stderr=w, env=dict(child_env, JOURNAL_STREAM=stream))
        os.close(w)
        err = os.fdopen(r, "r")
        lines: list[str] = []

        def until(needle: str, timeout: float = 60.0) -> str:
            end = time.monotonic() + timeout
            while time.monotonic() < end:
                line = err.readline()
                assert line, f"qcar-ctrl ended before '{needle}': {''.join(lines)}"
                lines.append(line)
                if needle in line:
                    return line
            raise AssertionError(f"no '{needle}' within {timeout} s: {''.join(lines)}")

        assert until("ready:").startswith("<6>ready:")
        assert until("mode INIT -> ACTIVE").startswith("<6>")
        time.sleep(1.0)
        gains.write_text(KA.read_text())
        ctrl.send_signal(signal.SIGHUP)
        assert until("gains switched:").startswith("<6>")
        time.sleep(0.5)
        gains.write_text("this is not a gains file = [\n")
        ctrl.send_signal(signal.SIGHUP)
        refused = until("reload refused:")
        assert refused.startswith("<4>reload refused:") and str(gains) in refused, refused
        time.sleep(0.5)
        ctrl.send_signal(signal.SIGTERM)
        assert ctrl.wait(timeout=30) == 0, "".join(lines)
        lines += err.readlines()
        err.close()
        peer.send_signal(signal.SIGTERM)
        out, perr = peer.communicate(timeout=30)
        assert peer.returncode == 0, perr
    finally:
        for p in (ctrl, peer):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait()
    seen = json.loads(out.strip().splitlines()[-1])
    ks, ka = load_gains(KS), load_gains(KA)
    u1, u2 = law(ks), law(ka)
    q = 0.25 + 1e-9  # the FORCE_CMD signal's resolution (N)
    forces = [(m, f) for _, m, f in seen["forces"]]
    first = next(i for i, (m, _) in enumerate(forces) if m == "ACTIVE")
    active = [f for m, f in forces[first:] if m == "ACTIVE"]
    assert abs(active[0] - u1) <= q and abs(active[-1] - u2) <= q, (active[:3], active[-3:], u1, u2)
    # bumpless: no step between two consecutive ACTIVE commands beyond 1/N of the gap (a stall of the host
    # that takes the controller out of ACTIVE ends the blend; that step is not between two ACTIVE commands)
    n = round(RELOAD_RAMP_S / 1e-3)
    steps = [abs(b - a) for (ma, a), (mb, b) in zip(forces[first:], forces[first + 1:], strict=False)
             if ma == mb == "ACTIVE"]
    assert max(steps) <= abs(u2 - u1) / n + 2 * q, max(steps)
    between = [f for f in active if min(u1, u2) + q < f < max(u1, u2) - q]
    if not between:
        # the documented other way: a cycle out of ACTIVE (a host stall made the state stale) ended the
        # blend, so the law came back as the new one alone; then a non-ACTIVE frame lies between the
        # last command of the old law and the first of the new one
        tail = forces[first:]
        last_old = max(i for i, (m, f) in enumerate(tail) if m == "ACTIVE" and abs(f - u1) <= q)
        first_new = next(i for i, (m, f) in enumerate(tail) if i > last_old and m == "ACTIVE" and abs(f - u2) <= q)
        assert any(m != "ACTIVE" for m, _ in tail[last_old:first_new]), \
            "no command on the way from the old law to the new one, and no mode change that ended the blend"
    # CTRL_INFO carried the old gains' hash, then the new one's; the refused file changed nothing
    assert [h for _, h in seen["hashes"]] == [ks.hash32, ka.hash32]
    st = json.loads(stats.read_text())
    assert st["reloads"] == {"switched": 1, "refused": 1, "unchanged": 0} and st["gains_switches"] == 1
    assert st["gains_hash"] == ka.content_hash
    assert any(ln.startswith("<6>stopped after") for ln in lines), "".join(lines)
