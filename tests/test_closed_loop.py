"""Tier 2: qcar-ctrl and qcar-plant as separate OS processes on udp_multicast in a private netns."""

from __future__ import annotations

import itertools
import json
import os
import signal
import sys
import time
import warnings
from pathlib import Path
from typing import Any

import pytest
from procs import Procs, last_json
from witnessed import stall_witness

from can_db import Corner, Kind, Mode, decode
from controller.service import PROFILE_STAGES
from hil.run import start_witness, stop_witness
from hil.soak import hog
from hil.verdict import STORM_LOST_SHARE, storm_share
from plant_emulator.offline import Passive, Pdc, simulate
from plant_emulator.scenario import load_scenario
from qcar_model.gainsfile import load_gains

pytestmark = pytest.mark.tier2


#: Runs until one gives a timing verdict: a run on a host in a storm (the witness lost more than STORM_LOST_SHARE of
#: its cycles on some CPU) is run again; if every run was, the functional checks held and the timing is not judged.
ATTEMPTS = 2


def _closed_loop_run(procs: Procs, gains: Path, out: Path, hogged: bool) -> tuple[str | None, str]:
    """One bus run, its functional checks asserted; (the timing check that failed or None, the figures)."""
    out.mkdir()
    stats_file = out / "ctrl-stats.json"
    wit = start_witness(out / "witness.json", sorted(os.sched_getaffinity(0)), threshold_us=500.0)
    hogs = hog(sorted(os.sched_getaffinity(0))) if hogged else []
    try:
        # as deployed (the unit's scheduling options): SCHED_FIFO keeps this 2-core machine's background
        # noise out of the overrun count (bench/bench_ctrl.py: 0.27 % -> 0.02 %); where the kernel
        # refuses it the controller says so and runs SCHED_OTHER, which measured 0.2-0.3 % here
        ctrl = procs.ctrl(str(gains), "--stats-json", str(stats_file), "--sched-fifo=50", "--mlockall",
                          "--profile-cycle")
        rt = ["--sched-fifo", "50", "--mlockall"] if hogged else []
        plant = last_json(procs.plant("iso_c_physical", *rt))
        ctrl.send_signal(signal.SIGTERM)
        _, err = ctrl.communicate(timeout=10)
    finally:
        for h in hogs:
            h.kill()
            h.wait()
        witness = stop_witness(wit, out / "witness.json")
    assert ctrl.returncode == 0, err
    stats = json.loads(stats_file.read_text())
    sc = load_scenario("iso_c_physical")
    assert sc.setup.duration >= 10.0 and sc.setup.period == 1e-3 and sc.setup.fault.bounds == (0.3, 0.3)
    passive, _ = simulate(sc.setup, Passive(1))
    offline, _ = simulate(sc.setup, Pdc.from_files([load_gains(gains)]))
    bus, off, pas = plant["metrics"], offline.lane(0), passive.lane(0)
    storm = storm_share(witness)
    figures = (f"bus rms accel {bus['rms_accel']:.4f}, offline {off['rms_accel']:.4f}, passive {pas['rms_accel']:.4f}"
               f"; ctrl overruns {stats['overruns']} / {stats['cycles']} ({stats['overrun_ratio'] * 100:.2f} %), "
               f"latency {stats['latency_us']}, plant overruns {plant['overruns']}, kernel {plant['kernel']}"
               f"{', CPU hog on every CPU' if hogged else ''}; witness lost {storm * 100:.2f} % (worst CPU)")
    print(figures, file=sys.stderr)
    # functional: every frame of the run simulated, nothing rejected, the constraints held, the law ran
    assert bus["samples"] == 10000
    assert bus["stroke_ok"] and bus["tire_ok"] and bus["peak_stroke_ratio"] < 1 and bus["peak_tire_ratio"] < 1
    assert plant["frames"]["rejected"] == {} and stats["rejected"] == 0
    assert stats["active_cycles"] > 0
    # what the controller cost, in its own stats: present and plausible (not a timing verdict). The loop thread's
    # CPU per cycle is one sample a cycle; a share of one CPU's wall-clock time is above 0 and, for one thread, at
    # most 1; the loop thread is part of the process, which can use at most every CPU it may run on
    cpu, mem = stats["cpu"], stats["memory"]
    per = cpu["loop_us_per_cycle"]
    assert per["count"] >= stats["cycles"] - 2 and 0 < per["p50"] <= per["p99"] <= per["max"], per
    assert 0 < cpu["loop_share"] <= min(1.0, cpu["process_share"] + 0.01), cpu
    assert cpu["process_share"] <= len(os.sched_getaffinity(0)) and cpu["process_us_per_cycle"] > per["p50"] / 2, cpu
    assert mem["rss_kb"] > 10_000 and mem["locked_kb"] > 10_000, mem  # --mlockall: its pages are locked
    # --profile-cycle: one sample a cycle per stage, the stages the service names, and they tile the cycle (their
    # means add up to the loop thread's CPU per cycle, which the gap probe reads from the same clock)
    prof = stats["cycle_profile"]
    assert list(prof) == list(PROFILE_STAGES), prof
    assert all(s["count"] == stats["cycles"] and s["mean"] >= 0 for s in prof.values()), prof
    assert all(prof[k]["mean"] > 0 for k in ("wait", "receive", "update", "send")), prof
    assert 0.5 * per["mean"] < sum(s["mean"] for s in prof.values()) < 1.5 * per["mean"], (prof, per)
    # timing, judged beside the witness: the bus loop as good as offline (10 %), far better than passive, and
    # the controller's overruns beyond what the host took from the witness (its worst CPU) under 1 %
    checks = {"rms within 10 % of offline": bus["rms_accel"] == pytest.approx(off["rms_accel"], rel=0.10),
              "rms <= 0.7 x passive": bus["rms_accel"] <= 0.7 * pas["rms_accel"],
              "ctrl overruns - witness lost < 1 %": stats["overrun_ratio"] - storm < 0.01,
              "ACTIVE > 90 % of the cycles": stats["active_cycles"] > 0.9 * 10000}
    failed = next((name for name, ok in checks.items() if not ok), None)
    if failed is not None and storm <= STORM_LOST_SHARE:
        pytest.fail(f"{failed} on a host not in a storm: {figures}")
    return failed, figures


@pytest.mark.parametrize("hogged", [False, True], ids=["quiet", "cpu-hog"])
def test_tier2_closed_loop_iso_c_theorem2_matches_offline(procs: Procs, theorem2_gains: Path,
                                                           tmp_path: Path, hogged: bool) -> None:
    """The bus run equals the offline one within 10 %; with ``hogged``, two busy SCHED_OTHER processes pinned to
    the two CPUs run all along, and plant and controller (both SCHED_FIFO, as the soak bench runs them) must not
    notice. Timing is judged beside the stall witness (``ATTEMPTS``)."""
    for attempt in range(1, ATTEMPTS + 1):
        failed, figures = _closed_loop_run(procs, theorem2_gains, tmp_path / f"run{attempt}", hogged)
        if failed is None:
            return
        print(f"attempt {attempt}: {failed} failed on a host in a storm: no timing verdict from it ({figures})")
    warnings.warn(f"closed loop: the host was in a storm in all {ATTEMPTS} runs; the functional checks held, "
                  f"the timing was not judged (last: {figures})", stacklevel=1)


def frames_of(obs: dict[str, Any]) -> list[tuple[int, float, Any]]:
    out = []
    for fid, ts, hexdata in obs["frames"]:
        _, _, v = decode(fid, bytes.fromhex(hexdata))
        out.append((fid, ts, v))
    return out


def test_tier2_closed_loop_plant_killed_failsafe_restart_active_and_sigterm(procs: Procs, tmp_path: Path) -> None:
    gains = "qcar_model/data/paper_Ka.toml"
    obs = procs.peer("observe")
    # FAILSAFE is due 20 ms after the last state and asserted by 25 ms: SCHED_FIFO (as deployed) keeps
    # a background stall of this machine from eating the 5 ms between them
    ctrl = procs.ctrl(gains, "--sched-fifo=50", "--mlockall")
    plant = procs.plant("iso_c_physical", "--duration", "60")
    with stall_witness(tmp_path) as w:  # the two timing limits below are judged beside it
        time.sleep(3.0)
        plant.send_signal(signal.SIGKILL)
        plant.wait()
        time.sleep(1.0)
        plant2 = procs.plant("iso_c_physical", "--duration", "60")
        time.sleep(3.0)
        t_term = time.monotonic()
        ctrl.send_signal(signal.SIGTERM)
        ctrl.wait(timeout=10)
        stop_s = time.monotonic() - t_term
    plant2.send_signal(signal.SIGTERM)
    plant2.wait(timeout=30)
    time.sleep(0.2)
    obs.send_signal(signal.SIGTERM)
    seen = frames_of(last_json(obs))
    assert ctrl.returncode == 0
    assert stop_s < 1.0 or w.explains(t_term, t_term + stop_s, stop_s - 1.0), \
        f"SIGTERM -> exit took {stop_s:.2f} s, {w.stall_s(t_term, t_term + stop_s):.2f} s of it witnessed stalls"
    sid, fid = Kind.STATE.frame_id(Corner.FL), Kind.FORCE_CMD.frame_id(Corner.FL)
    states = [ts for i, ts, _ in seen if i == sid]
    cmds = [(ts, v) for i, ts, v in seen if i == fid]
    # the gap in the state stream is the kill; find its edges
    gaps = [(a, b) for a, b in itertools.pairwise(states) if b - a > 0.5]
    assert len(gaps) == 1, gaps
    t_kill, t_back = gaps[0]
    assert any(v.mode is Mode.ACTIVE for ts, v in cmds if ts < t_kill)
    first_fs = min(ts for ts, v in cmds if t_kill < ts and v.mode is Mode.FAILSAFE)
    late = first_fs - t_kill - 0.025  # observer stamps: kernel receive times on the monotonic line
    assert late <= 0.0 or w.explains(t_kill, first_fs, late), \
        f"FAILSAFE {1e3 * (first_fs - t_kill):.1f} ms after the last state, {w.stall_s(t_kill, first_fs) * 1e3:.1f} " \
        "ms of witnessed stalls"
    silent = [v for ts, v in cmds if first_fs <= ts < t_back]
    assert silent and all(v.force == 0.0 and v.mode is Mode.FAILSAFE for v in silent)
    assert any(v.mode is Mode.ACTIVE for ts, v in cmds if ts > t_back)
    # SIGTERM: the last force frame is zero, mode STOPPED
    assert cmds[-1][1].force == 0.0 and cmds[-1][1].mode is Mode.STOPPED


def test_tier2_injected_corrupt_repeated_and_out_of_sequence_frames_never_reach_the_law(procs: Procs) -> None:
    inj = procs.peer("inject", "--duration", "3")
    ctrl = procs.ctrl("qcar_model/data/paper_Ka.toml")
    res = last_json(inj)
    ctrl.send_signal(signal.SIGTERM)
    ctrl.wait(timeout=10)
    active = [f for m, f in res["forces"] if m == "ACTIVE"]
    assert len(active) > 1000 and res["injected"] > 50
    assert all(f == 0.0 for f in active)  # the only valid state is x = 0: any injected value would show
    # the controller counted every injected frame (CRC, repeated, wrong sequence) as rejected, but those this peer
    # sent after a stall of its own long enough for the E2E receiver to time out and re-synchronise on them
    assert res["injected"] - res["stalled"] <= res["status"]["rejected"] <= res["injected"], res


def _stopped_stats(ctrl: Any, stats_file: Path) -> dict[str, Any]:
    ctrl.send_signal(signal.SIGTERM)
    _, err = ctrl.communicate(timeout=10)
    assert ctrl.returncode == 0, err
    return dict(json.loads(stats_file.read_text()))


def test_tier2_each_state_is_answered_at_once_in_real_time_and_lockstep_and_a_silent_bus_keeps_the_grid(
        procs: Procs, tmp_path: Path) -> None:
    gains = "qcar_model/data/paper_Ka.toml"
    # silent plant: nothing to answer, every cycle at its deadline, INIT throughout
    silent_file = tmp_path / "silent.json"
    ctrl = procs.ctrl(gains, "--stats-json", str(silent_file), "--duration", "1")
    _, err = ctrl.communicate(timeout=30)
    assert ctrl.returncode == 0, err
    silent = json.loads(silent_file.read_text())
    assert silent["answer_at_once"] and silent["early_cycles"] == 0 and silent["active_cycles"] == 0
    assert 1000 <= silent["cycles"] + silent["overruns"] <= 1020  # the grid: one cycle per period, no spinning
    # real time, then lock-step, against the same controller
    stats_file = tmp_path / "at-once.json"
    ctrl = procs.ctrl(gains, "--stats-json", str(stats_file))
    rt = last_json(procs.plant("iso_c_physical", "--duration", "3"))
    ls = last_json(procs.plant("iso_c_physical", "--duration", "1", "--lockstep"))
    stats = _stopped_stats(ctrl, stats_file)
    states = rt["frames"]["sent"]["STATE"] + ls["frames"]["sent"]["STATE"]
    figures = (f"early {stats['early_cycles']} of {stats['cycles']} cycles for {states} states, latency "
               f"{stats['latency_us']}, plant overruns {rt['overruns']}")
    print(figures, file=sys.stderr)
    # most states are answered on arrival (a late plant's state may still find the slot's deadline first)
    assert stats["answer_at_once"] and stats["early_cycles"] >= 0.5 * states, figures
    assert rt["metrics"]["samples"] == 3000
    assert ls["lockstep_missed"] == 0 and ls["metrics"]["samples"] == 1000
    # the grid alone, for comparison: nothing runs before its deadline
    fixed_file = tmp_path / "fixed.json"
    ctrl = procs.ctrl(gains, "--stats-json", str(fixed_file), "--fixed-phase")
    last_json(procs.plant("iso_c_physical", "--duration", "1"))
    fixed = _stopped_stats(ctrl, fixed_file)
    assert not fixed["answer_at_once"] and fixed["early_cycles"] == 0 and fixed["active_cycles"] > 500
