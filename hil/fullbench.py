"""``qcar-bench --vehicle full``: the full-vehicle plant and four qcar-ctrl processes, one per corner.

In the private network namespace, on the tier-2 ``udp_multicast`` bus with CAN FD frames
(the four-corner bus budget, ``docs/full-vehicle.md``): four controllers (``--corner FL``
.. ``RR``; ``--gains`` for the front corners, ``--rear-gains`` for the rear ones) and the
plant (``qcar-plant run --vehicle full``), five OS processes on this machine's CPUs. By
default the plant runs SCHED_FIFO 60 on the last CPU and the four controllers SCHED_FIFO
50 on the first, all with mlockall (:func:`hil.procs.rt_plan`).

The score: heave, pitch and roll accelerations (RMS and ISO 2631-1 weighted) and per
corner stroke and tyre-load ratios, the bus run beside the offline run of the same
scenario (:func:`plant_emulator.fullcar.simulate`) and the passive car; the timing per
corner (the controllers' latency and overruns, the plant's answer latency). The verdict
is :mod:`hil.verdict`'s, as for the quarter car: the plant's overruns judged beside the
stall witness, and bus against offline (here the largest difference of the three weighted
accelerations, within :data:`hil.verdict.FULL_BUS_OFFLINE_TOL`).
"""

from __future__ import annotations

import json
import os
import subprocess
from contextlib import ExitStack
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hil.procs import ctrl_argv, kill_left, launch, plant_argv
from hil.run import (
    BUS,
    WITNESS,
    ZENOH_ENDPOINT,
    say,
    start_recorder,
    start_witness,
    stop_recorder,
    stop_witness,
)
from hil.verdict import FULL_BUS_OFFLINE_TOL, merge_intervals, plant_verdict
from qcar_model.fullcar import CORNERS

if TYPE_CHECKING:
    from hil.benchrun import BenchRun

#: The figures compared and printed.
BODY = ("heave_w_rms", "pitch_w_rms", "roll_w_rms", "heave_rms", "pitch_rms", "roll_rms")


def run_full(run: BenchRun) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
    """The five processes; returns the plant's summary and each corner's controller statistics."""
    out = run.out
    tel = ["--zenoh-connect", ZENOH_ENDPOINT] if run.record else []
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    with ExitStack() as stack:
        ctrls = [launch(stack, f"qcar-ctrl {corner}",
                        ctrl_argv(BUS, gains, run.rate, out / f"ctrl-stats-{corner}.json", corner=corner, can_fd=True,
                                  vehicle_law=run.vehicle_law, allow_uncertified=run.allow_uncertified,
                                  lockstep=run.lockstep, telemetry=tel, rt=run.rt.ctrl, extra=run.ctrl_opt),
                        env, stdout=None, log_file=out / f"ctrl-{corner}.log")
                 for corner, gains in zip(CORNERS, run.corner_files, strict=True)]
        for c in ctrls:
            c.ready()
        say(f"four controllers up (pids {', '.join(str(c.pid) for c in ctrls)}); running the full vehicle ...")
        plant = subprocess.run(plant_argv(BUS, run.scenario, run.rate, full=True, duration=run.duration,
                                          lockstep=run.lockstep, telemetry=tel, rt=run.rt.plant,
                                          extra=run.plant_opt),
                               capture_output=True, text=True, env=env)
        if plant.returncode != 0:
            raise RuntimeError("qcar-plant failed: " + plant.stderr.strip())
    stats = {corner: json.loads((out / f"ctrl-stats-{corner}.json").read_text()) for corner in CORNERS}
    return json.loads(plant.stdout), stats


def offline(run: BenchRun) -> tuple[dict[str, float], dict[str, float]]:
    """The offline active and passive scores of the run's scenario."""
    from plant_emulator.fullcar import corner_gains, simulate
    from plant_emulator.fullscenario import full_scenario
    from qcar_model.fullcar import load_full_vehicle

    car = load_full_vehicle()
    sc = run.loaded_full if run.loaded_full is not None else full_scenario(run.scenario, run.duration)
    period = 1.0 / run.rate
    w = sc.roads(car, period / 2)
    acts = sc.corner_actuators()
    if run.vehicle_law:
        from qcar_model.vehiclegains import load_vehicle_gains

        K = load_vehicle_gains(run.vehicle_law).K
    else:
        K = corner_gains(car, run.corner_files)
    active = simulate(car, w, K, acts, period).scores()
    passive = simulate(car, w, None, acts, period).scores()
    return active, passive


def departures(transitions: list[dict[str, Any]], plant: dict[str, Any], witness: dict[str, Any] | None,
               period: float) -> tuple[list[tuple[float, str, str]], list[tuple[float, str, str]]]:
    """One controller's mode changes after its first ACTIVE, while the plant ran, and those nothing explains.

    Judged as the soak judges them (:func:`hil.soak.unexplained_changes`): a departure from ACTIVE,
    and what follows it up to the return, is explained by a witnessed stall of the host
    (:func:`hil.soak.witness_explains`) or by the plant, the reference, being late or overrunning
    then (its STATEs were late: :func:`hil.soak.state_gap_explains` over its late and overrun events).
    The controllers' own transition lists are complete (the plant sees modes only in status frames).
    """
    from hil.soak import (
        RUN_END_GRACE_S,
        state_gap_explains,
        unexplained_changes,
        witness_explains,
    )

    span = plant.get("mono_span") or [-float("inf"), float("inf")]
    changes = [(float(tr["t"]), str(tr["from"]), str(tr["to"])) for tr in transitions]
    first = next((t for t, _, new in changes if new == "ACTIVE"), None)
    if first is None:
        return [], []
    after = [(t, a, b) for t, a, b in changes if first < t <= span[1] + RUN_END_GRACE_S]
    stalls = merge_intervals([(a, b) for _, a, b in (witness or {}).get("stalls", [])])
    late = [(d, d + lt) for d, lt in plant.get("late_events") or []]
    late += [(d, done) for d, done, _n in plant.get("overrun_events") or []]
    left = unexplained_changes(unexplained_changes(after, witness_explains(stalls)),
                               state_gap_explains(merge_intervals(late), period))
    return after, left


def score_full(run: BenchRun, plant: dict[str, Any], stats: dict[str, dict[str, Any]],
               witness: dict[str, Any] | None) -> dict[str, Any]:
    active, passive = offline(run)
    bus = plant["scores"]
    diffs = {k: bus[k] / active[k] - 1 for k in ("heave_w_rms", "pitch_w_rms", "roll_w_rms")}
    worst = max(diffs.values(), key=abs)
    v = plant_verdict(plant, witness, worst, FULL_BUS_OFFLINE_TOL).as_dict()
    timing = {}
    for c in CORNERS:
        s = stats[c]
        after, left = departures(s.get("transitions", []), plant, witness, 1.0 / run.rate)
        timing[c] = {"first_mode_change": next(([tr["from"], tr["to"]] for tr in s.get("transitions", [])), None),
                     "changes_after_active": len(after), "unexplained_changes": left,
                     "ctrl_gaps": (s.get("gaps") or {}).get("events", [])[:10],
                     "ctrl_latency_us": s.get("latency_us"), "ctrl_overruns": s.get("overruns"),
                     "ctrl_cycles": s.get("cycles"), "answer_latency_us": plant["corners"][c]["answer_latency_us"],
                     "cmd_timeouts": plant["corners"][c]["cmd_timeouts"],
                     "modes": plant["corners"][c]["controller_modes"]}
    return {"vehicle": "full", "scenario": plant["scenario"], "mode": plant["mode"], "bus": bus, "offline": active,
            "passive": passive, "bus_vs_offline": diffs, "bus_vs_offline_worst": worst, "timing": timing,
            "plant_overruns": plant.get("overruns"), "plant_frame_work_us": plant.get("frame_work_us"),
            "cmd_timeouts": plant["cmd_timeouts"], "verdict": v, "valid": v["valid"], "host": v.get("host")}


def print_full(result: dict[str, Any], out: Path) -> None:
    b, o, p = result["bus"], result["offline"], result["passive"]
    print(f"full vehicle, {result['scenario']} ({result['mode']}), bus against offline and passive:")
    print(f"  {'figure':12s} {'bus':>9s} {'offline':>9s} {'passive':>9s} {'bus/off':>8s} {'act/pas':>8s}")
    for k in BODY:
        print(f"  {k:12s} {b[k]:9.4f} {o[k]:9.4f} {p[k]:9.4f} {b[k] / o[k] - 1:+8.2%} {b[k] / p[k]:8.3f}")
    for c in CORNERS:
        print(f"  {c}: stroke peak {b[c + '_stroke_peak']:.3f} (passive {p[c + '_stroke_peak']:.3f}), tyre peak "
              f"{b[c + '_tyre_peak']:.3f} (passive {p[c + '_tyre_peak']:.3f}), force rms {b[c + '_force_rms']:.0f} N")
    print("  timing per corner (controller latency p50/p99 us, overruns; plant's answer latency p50/p99 us):")
    for c, t in result["timing"].items():
        lat = t["ctrl_latency_us"] or {}
        ans = t["answer_latency_us"] or {}
        print(f"    {c}: {lat.get('p50', 0):.0f}/{lat.get('p99', 0):.0f}, {t['ctrl_overruns']} overruns of "
              f"{t['ctrl_cycles']}; answers {ans.get('p50', 0):.0f}/{ans.get('p99', 0):.0f}; command timeouts "
              f"{t['cmd_timeouts']}; modes {' > '.join(t['modes'])}; changes after ACTIVE "
              f"{t['changes_after_active']}, {len(t['unexplained_changes'])} not explained by the witness or the plant")
        for when, old, new in t["unexplained_changes"][:5]:
            print(f"      not explained: {old} -> {new} at {when:.3f} s")
    print(f"  plant overruns {result['plant_overruns']}; verdict: {'scored' if result['valid'] else 'INVALID'}"
          f"; files in {out}")


def main_full(run: BenchRun) -> int:
    """The full-vehicle bench inside the namespace (the caller re-executed it there)."""
    from can_db.bus import setup_lo

    out = run.out
    cpus = sorted(os.sched_getaffinity(0))
    wit = rec = None
    try:
        wit = start_witness(out / WITNESS, cpus, threshold_us=min(2000.0, 0.5e6 / run.rate))
        if run.inside_netns:
            setup_lo()
        if run.record:
            assert run.rear_gains is not None
            rec = start_recorder(out, ["--name", f"full vehicle · {run.scenario} · {Path(run.gains).name} + "
                                       f"{Path(run.rear_gains).name}", f"--property=scenario={run.scenario}",
                                       f"--property=rate_hz={run.rate:g}", "--property=vehicle=full"])
        plant, stats = run_full(run)
        witness = stop_witness(wit, out / WITNESS)
        wit = None
        if rec is not None:
            stop_recorder(rec, out)
            rec = None
    except (RuntimeError, OSError, subprocess.SubprocessError) as exc:
        say(f"run failed: {exc}")
        return 1
    finally:
        kill_left(rec, wit)
    (out / "plant-summary.json").write_text(json.dumps(plant, indent=1))
    result = score_full(run, plant, stats, witness)
    (out / "bench.json").write_text(json.dumps(result, indent=1))
    if run.json:
        print(json.dumps(result))
    else:
        print_full(result, out)
    if not result["valid"]:
        say("INVALID run: " + "; ".join(result["verdict"]["reasons"]))
        return 3
    return 0
