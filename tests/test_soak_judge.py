"""The soak's judging rules on made-up runs (pure), the observer's STATE gaps, and the witness as a process."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from can_db import Corner, Kind, StateFrame, encode
from controller.modes import stale_after
from hil.observer import STATE_GAP_S, Observer
from hil.soak import (
    judge,
    late_state_gaps,
    state_gap_explains,
    unexplained_changes,
    witness_explains,
)
from hil.verdict import PLANT_EXCUSE_MARGIN_S, unexplained_plant_overruns

P = 1e-3


def test_a_late_state_gap_is_one_that_makes_a_correct_controller_degrade() -> None:
    need = stale_after(P) - P  # 2.5 ms at 1 kHz
    gaps = [(0.0, need - 1e-4), (1.0, 1.0 + need + 1e-9), (2.0, 2.010)]
    assert late_state_gaps(gaps, P) == gaps[1:]
    explains = state_gap_explains(gaps[1:], P)
    assert explains(1.0 + need) and explains(1.0 + need + 2 * P) and not explains(1.0 + need + 3 * P)
    assert not explains(0.999)


def test_an_explained_departure_takes_its_return_to_active_with_it() -> None:
    changes = [(1.000, "ACTIVE", "DEGRADED"), (1.006, "DEGRADED", "ACTIVE"),
               (2.000, "ACTIVE", "DEGRADED"), (2.020, "DEGRADED", "FAILSAFE"), (2.030, "FAILSAFE", "ACTIVE")]
    stall = witness_explains([(0.990, 0.9985)])  # 8.5 ms, ended 1.5 ms before the first departure
    assert unexplained_changes(changes, stall) == changes[2:]
    assert unexplained_changes(changes, lambda t: True) == []
    assert unexplained_changes(changes, lambda t: False) == changes
    # a stall shorter than the excuse threshold explains nothing
    assert unexplained_changes(changes, witness_explains([(0.999, 0.9995)])) == changes


def _run(**over: Any) -> dict[str, Any]:
    observer = {"gaps": [], "modes": [(0.5, "", "INIT"), (0.6, "INIT", "ACTIVE")], "cmd_timeouts": [],
                "latency_us_per_minute": [{"p99": 1000.0}], "last_state": 100.0, "state_gaps": []}
    witness = {"stalls": [], "lost": {"0": 0, "1": 0}, "cycles": {"0": 100_000, "1": 100_000}, "slowdowns": []}
    observer.update(over.pop("observer", {}))
    witness.update(over.pop("witness", {}))
    plant = {"overrun_ratio": 0.001, "overruns": 100, "ticks": 99_900, "frames": {"sent": {"STATE": 99_900}}}
    plant.update(over.pop("plant", {}))
    return judge(observer, witness, {"overrun_ratio": 0.0}, plant, [(60.0, 1000), (90.0, 1000)], [], period=P)


def test_judge_counts_each_departure_once_as_witnessed_plant_late_or_unexplained() -> None:
    modes = [(0.5, "", "INIT"), (0.6, "INIT", "ACTIVE"),
             (10.0040, "ACTIVE", "DEGRADED"), (10.0100, "DEGRADED", "ACTIVE"),  # in a late-STATE gap
             (20.0000, "ACTIVE", "DEGRADED"), (20.0060, "DEGRADED", "ACTIVE"),  # after a witnessed stall
             (30.0000, "ACTIVE", "DEGRADED"), (30.0050, "DEGRADED", "ACTIVE")]  # nothing explains it
    v = _run(observer={"modes": modes, "state_gaps": [(10.0000, 10.0045), (40.0, 40.0021)]},
             witness={"stalls": [[1, 19.990, 19.999]]})
    assert v["raw"]["mode_changes_after_active"] == 6
    assert v["raw"]["mode_changes_in_late_state_gaps"] == 2
    assert v["raw"]["late_state_gaps"] == 1  # the 2.1 ms one is too short to make the controller degrade
    assert v["unexcused"]["mode_changes_after_active"] == 2
    assert v["unexcused"]["mode_changes"] == [(30.0, "ACTIVE", "DEGRADED"), (30.005, "DEGRADED", "ACTIVE")]
    assert not v["checks"]["mode_changes_after_active"] and not v["passed"]
    quiet = _run(observer={"modes": modes[:6], "state_gaps": [(10.0000, 10.0045)]},
                 witness={"stalls": [[1, 19.990, 19.999]]})
    assert quiet["checks"]["mode_changes_after_active"] and quiet["passed"], quiet["checks"]


def test_judge_excuses_a_command_gap_only_by_the_stall_time_inside_it() -> None:
    gaps = [(5.0, 5.030), (6.0, 6.030)]
    v = _run(observer={"gaps": gaps}, witness={"stalls": [[0, 4.999, 5.025]]})  # 26 ms of the first 30 ms gap
    assert v["raw"]["gaps_over_10ms"] == 2
    assert v["unexcused"]["gaps"] == [(6.0, 6.030)]


def test_a_plant_overrun_is_excused_only_by_a_stall_or_slowdown_at_its_own_tick() -> None:
    m = PLANT_EXCUSE_MARGIN_S
    marks = [(1.0, 1.010), (2.0, 2.0001), (3.0, 3.002)]
    events = [(1.005, 1.0062, 5),  # inside a stall
              (2.0001 + m - 1e-6, 2.0012 + m, 1),  # just after a short slowdown
              (2.5, 2.5015, 2),  # nothing near it
              (2.999 - m, 3.0 - m + 1e-6, 1),  # ends within the margin before a stall begins
              (3.002 + m + 1e-6, 3.004 + m, 3)]  # begins just past the margin after the last stall
    left, listed = unexplained_plant_overruns(events, 0, marks)
    assert listed == [(2.5, 2.5015, 2), (3.002 + m + 1e-6, 3.004 + m, 3)] and left == 5
    assert unexplained_plant_overruns(events, 7, [])[0] == 12 + 7  # nothing witnessed; dropped ones count too
    assert unexplained_plant_overruns([], 0, marks) == (0, [])


def test_judge_holds_the_plant_to_its_unexplained_overruns_not_its_raw_ratio() -> None:
    # 4 % of the frames skipped, all during witnessed stalls and slowdowns: the plant kept time
    stalls = [[0, 10.0 + i, 10.0 + i + 0.020] for i in range(40)]
    slow = [[1, 60.0 + i, 60.0 + i + 0.0001, 4.0] for i in range(40)]
    events = [[10.0 + i + 0.005, 10.0 + i + 0.015, 50] for i in range(40)]
    events += [[60.0 + i - 0.0005, 60.0 + i + 0.0008, 50] for i in range(40)]
    busy = {"overruns": 4000, "overrun_ratio": 0.04, "ticks": 96_000, "frames": {"sent": {"STATE": 96_000}},
            "overrun_events": events, "overrun_events_dropped": 0}
    v = _run(witness={"stalls": stalls, "slowdowns": slow}, plant=busy)
    assert v["checks"]["plant_real_time"] and v["unexcused"]["plant_overruns"] == 0
    # the same overruns with nothing witnessed, or with the list's end reached, are the plant's own
    v = _run(plant=busy)
    assert not v["checks"]["plant_real_time"] and v["unexcused"]["plant_overrun_ratio"] == pytest.approx(0.04)
    v = _run(witness={"stalls": stalls, "slowdowns": slow}, plant=dict(busy, overrun_events_dropped=600))
    assert not v["checks"]["plant_real_time"] and v["unexcused"]["plant_overruns"] == 600


def test_observer_lists_state_gaps_longer_than_two_periods() -> None:
    obs = Observer(Corner.FL, gap_s=0.010)
    sid, t = Kind.STATE.frame_id(Corner.FL), 0.0
    for k, dt in enumerate([P] * 5 + [STATE_GAP_S + 5e-4] + [P] * 3 + [0.004] + [P]):
        t += dt
        obs.frame(sid, encode(StateFrame(0.0, 0.0, 0.0, 0.0), Corner.FL, k % 16)[1], t)
    gaps = obs.result()["state_gaps"]
    assert [round(b - a, 6) for a, b in gaps] == [round(STATE_GAP_S + 5e-4, 6), 0.004]
    assert obs.result()["frames"]["STATE"] == 11


@pytest.mark.skipif(os.geteuid() != 0, reason="the witness runs SCHED_FIFO: needs root")
def test_witness_records_cycles_and_its_slowdown_probe_in_one_json(tmp_path: Path) -> None:
    out = tmp_path / "w.json"
    p = subprocess.Popen([sys.executable, "-m", "qcar_rt.witness", "--out", str(out), "--work-us", "20"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert p.stdout is not None and p.stdout.readline().strip() == "ready"
    time.sleep(1.0)
    p.send_signal(signal.SIGTERM)
    assert p.wait(timeout=30) == 0, p.stderr.read() if p.stderr else ""
    w = json.loads(out.read_text())
    cpus = [str(c) for c in sorted(os.sched_getaffinity(0))]
    assert sorted(w["cycles"]) == cpus and all(w["cycles"][c] > 300 for c in cpus)  # 1 ms period, ~1 s
    assert all(w["work_ns"][c] > 5_000 for c in cpus)  # the calibrated unit is about 20 us
    assert all(len(s) == 3 for s in w["stalls"]) and all(len(s) == 4 and s[3] > 3.0 for s in w["slowdowns"])
    assert not list(tmp_path.glob("w.json.*"))  # the per-CPU parts are merged and removed


def test_storm_share_is_the_worst_cpu_s_share_of_lost_cycles() -> None:
    from hil.verdict import STORM_LOST_SHARE, storm_share

    calm = {"cycles": {"0": 9990, "1": 10000}, "lost": {"0": 10, "1": 0}}
    storm = {"cycles": {"0": 9990, "1": 9600}, "lost": {"0": 10, "1": 400}}
    assert storm_share(calm) == pytest.approx(0.001) and storm_share(calm) < STORM_LOST_SHARE
    assert storm_share(storm) == pytest.approx(0.04) and storm_share(storm) > STORM_LOST_SHARE
    assert storm_share({"cycles": {}, "lost": {}}) == 0.0


def test_the_full_bench_judges_each_controllers_departures_beside_the_witness_and_the_plant() -> None:
    from hil.fullbench import departures

    def tr(t: float, a: str, b: str) -> dict[str, Any]:
        return {"t": t, "from": a, "to": b, "reason": ""}

    run = [tr(10.0, "INIT", "ACTIVE"),
           tr(10.5, "ACTIVE", "DEGRADED"), tr(10.52, "DEGRADED", "ACTIVE"),  # beside a witnessed stall
           tr(11.0, "ACTIVE", "DEGRADED"), tr(11.01, "DEGRADED", "ACTIVE"),  # the plant was late then
           tr(12.0, "ACTIVE", "DEGRADED"), tr(12.03, "DEGRADED", "FAILSAFE"), tr(12.05, "FAILSAFE", "ACTIVE"),
           tr(14.01, "ACTIVE", "DEGRADED")]  # after the plant's last frame: the end of the run
    witness = {"stalls": [[0, 10.49, 10.499]], "slowdowns": [], "cycles": {}, "lost": {}}
    plant = {"late_events": [[10.995, 0.004]], "overrun_events": [], "mono_span": [9.9, 14.0]}
    after, left = departures(run, plant, witness, 2e-3)
    assert len(after) == 7
    assert left == [(12.0, "ACTIVE", "DEGRADED"), (12.03, "DEGRADED", "FAILSAFE"), (12.05, "FAILSAFE", "ACTIVE")]
    # with nothing to explain them, every departure is left; a controller that never went ACTIVE has none
    assert len(departures(run, {"mono_span": [9.9, 14.0]}, None, 2e-3)[1]) == 7
    assert departures([tr(10.0, "INIT", "FAILSAFE")], plant, witness, 2e-3) == ([], [])


def test_the_four_corner_plant_counts_the_overruns_it_cannot_list_and_the_verdict_holds_them(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Driven past its list's end (OVERRUN_EVENTS_KEPT, made 3 here), qcar-plant --vehicle full counts the
    overruns it no longer lists, and the four-corner soak's verdict counts them as unexplained."""
    import can

    import plant_emulator.fullbus as fullbus
    from plant_emulator.fullscenario import full_scenario
    from qcar_model.fullcar import load_full_vehicle

    monkeypatch.setattr(fullbus, "OVERRUN_EVENTS_KEPT", 3)
    bus = can.Bus(interface="virtual", channel="qcar-full-overruns", receive_own_messages=False)
    try:
        plant = fullbus.FullBusPlant(full_scenario("full_iso_c", 0.3), load_full_vehicle(), bus, period=1e-3)
        advance = plant._advance

        def slow_frame() -> None:  # every frame's work takes 2.5 periods: tick after tick overruns
            advance()
            end = time.perf_counter() + 0.0025
            while time.perf_counter() < end:
                pass

        monkeypatch.setattr(plant, "_advance", slow_frame)
        s = plant.run()
    finally:
        bus.shutdown()
    listed = sum(n for *_, n in s["overrun_events"])
    assert len(s["overrun_events"]) == 3 and s["overruns"] > listed
    assert s["overrun_events_dropped"] == s["overruns"] - listed
    v = _run(plant=s)  # its own summary: the verdict counts its ticks, not its four STATEs a tick
    assert v["unexcused"]["plant_overruns"] == s["overruns"] and not v["checks"]["plant_real_time"]
