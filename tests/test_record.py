"""Telemetry over zenoh recorded to .rrd: plant, controller and recorder as separate processes (tier 2).

Everything runs in a private network namespace (zenoh on loopback only, scouting
off). The rerun CLI is run with HOME in a temporary folder where analytics were
disabled first, so it never tries to reach the network.
"""

from __future__ import annotations

import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from procs import Procs, last_json
from rrd import read_rrd
from witnessed import stall_witness

pytestmark = pytest.mark.tier2
pytest.importorskip("zenoh")
pytest.importorskip("rerun")

ZPORT = 47561
SCENARIO = """
[scenario]
name = "record-test"
duration = 5.0
[road]
kind = "iso"
grade = "C"
convention = "physical"
[fault]
kind = "constant"
m_a = 0.3
"""
ENTITIES = [f"/FL/plant/{n}" for n in ("accel", "stroke_ratio", "tire_ratio", "applied_force", "m_a", "delay_ms",
                                       "road_zr", "state/x1")] + \
           [f"/FL/ctrl/{n}" for n in ("force", "mode", "h/h1", "h/h4", "timing/latency_us", "timing/jitter_us",
                                      "state/x3", "health/m_a", "health/confidence", "health/degraded")] + \
           ["/FL/limits/stroke_upper", "/FL/limits/stroke_lower", "/FL/limits/tire_upper", "/FL/events"]


def rerun_cli() -> list[str]:
    exe = shutil.which("rerun", path=os.path.dirname(sys.executable)) or shutil.which("rerun")
    assert exe, "the rerun CLI (rerun-sdk) is not installed"
    return [exe]


def assert_rrd_verifies(procs: Procs, tmp_path: Path, rrd: Path) -> None:
    """`rerun rrd verify` passes, run with analytics disabled first in a private HOME (no network)."""
    import json

    home = tmp_path / "home"
    home.mkdir(exist_ok=True)
    env = dict(os.environ, HOME=str(home), XDG_CONFIG_HOME=str(home / ".config"),
               XDG_DATA_HOME=str(home / ".local/share"))
    cli = rerun_cli()
    subprocess.run([*cli, "analytics", "disable"], env=env, check=True, capture_output=True, timeout=120)
    assert json.loads((home / ".config/rerun/analytics.json").read_text())["analytics_enabled"] is False
    verify = subprocess.run(procs.netns.cmd(*cli, "rrd", "verify", str(rrd)), env=env, capture_output=True,
                            text=True, timeout=300)
    assert verify.returncode == 0, verify.stderr


def read_scalars(path: Path) -> dict[str, np.ndarray]:
    from rerun.chunk import RrdReader

    cols: dict[str, list[np.ndarray]] = {}
    for chunk in RrdReader(str(path)).stream():
        rb = chunk.to_record_batch()
        names = rb.schema.names
        ent = str(chunk.entity_path)
        if "Scalars:scalars" in names:
            vals = rb.column(names.index("Scalars:scalars")).to_pylist()
            cols.setdefault(ent, []).append(np.array([v[0] for v in vals]))
        elif any(n.startswith("TextLog") for n in names):
            cols.setdefault(ent, []).append(np.zeros(rb.num_rows))
    return {k: np.concatenate(v) for k, v in cols.items()}


def test_record_plant_ctrl_recorder_rrd_matches_the_plant(procs: Procs, tmp_path: Path) -> None:
    sc = tmp_path / "s.toml"
    sc.write_text(SCENARIO)
    rrd = tmp_path / "run.rrd"
    zenoh = ["--zenoh-connect", f"tcp/127.0.0.1:{ZPORT}"]
    from hil.recording import write_passive
    from plant_emulator.scenario import load_scenario

    passive = write_passive(tmp_path, load_scenario(str(sc)), 1000.0)  # the plant's rate: the scenario's 1 kHz
    t_start = time.time()
    rec = procs.recorder(rrd, ZPORT, "--passive", str(passive), "--name", "record test",
                         "--property", "scenario=record-test", "--property", "note=a b=c")
    ctrl = procs.ctrl("qcar_model/data/paper_Ka.toml", *zenoh)
    plant = last_json(procs.plant(str(sc), *zenoh))
    ctrl.send_signal(signal.SIGTERM)
    ctrl.wait(timeout=10)
    rec.send_signal(signal.SIGINT)  # a recording stopped by a signal is still a valid file
    _, err = rec.communicate(timeout=60)
    assert rec.returncode == 0, err
    assert plant["telemetry"]["dropped_rows"] == {"truth": 0}
    cols = read_scalars(rrd)
    missing = [e for e in ENTITIES if e not in cols]
    assert not missing, f"missing entities {missing}; have {sorted(cols)}"
    accel = cols["/FL/plant/accel"]
    expected = plant["rate_hz"] * plant["sim_s"]
    assert abs(accel.size - expected) <= 0.02 * expected, (accel.size, expected)
    rms = math.sqrt(float(np.mean(accel.astype(float) ** 2)))
    assert rms == pytest.approx(plant["metrics"]["rms_accel"], rel=0.01)
    assert cols["/FL/ctrl/force"].size > 0.9 * expected
    # the controller's actuator-effectiveness estimate beside the plant's truth (m_a = 0.3 in this scenario)
    est, truth = cols["/FL/ctrl/health/m_a"].astype(float), cols["/FL/plant/m_a"].astype(float)
    assert np.all((est >= 0.0) & (est <= 1.2)) and np.all(truth == np.float32(0.3))
    assert abs(float(np.median(est[est.size // 2:])) - 0.3) <= 0.05, float(np.median(est[est.size // 2:]))
    # columns are gathered between the recorder's 1 s flushes: one chunk per entity per flush,
    # not one per 25 ms telemetry batch (which made files 12x the telemetry they hold)
    from rerun.chunk import RrdReader

    chunks = sum(1 for c in RrdReader(str(rrd)).stream() if str(c.entity_path) == "/FL/plant/accel")
    assert accel.size / chunks >= 100, f"{chunks} chunks for {accel.size} samples"

    # the passive run beside the active one, on both time lines; names with units; properties
    r = read_rrd(rrd)
    pa, t_pa, t_a = r.values["/FL/passive/accel"], r.plant_time["/FL/passive/accel"], r.plant_time["/FL/plant/accel"]
    assert pa.size == plant["rate_hz"] * plant["sim_s"]
    assert np.isin(np.round(t_a, 6), np.round(t_pa, 6)).all()  # the plant's instants are the passive run's
    assert math.sqrt(float(np.mean(pa ** 2))) > 1.2 * rms  # active beats passive, both in the one file
    assert r.labels["/FL/passive/accel"].endswith("passive (m/s²)") and r.labels["/FL/ctrl/force"].endswith("(N)")
    assert r.name == "record test"
    assert r.properties["qcar"] == {"scenario": "record-test", "note": "a b=c"}
    assert set(r.properties["versions"]) == {"qcar", "python", "rerun", "zenoh"}
    # the wall_time line: within the test's own wall-clock window, one plant offset for plant, ctrl and passive
    for ent in ("/FL/plant/accel", "/FL/ctrl/force", "/FL/passive/accel", "/FL/limits/stroke_upper"):
        assert t_start - 1 < r.wall_time[ent].min() and r.wall_time[ent].max() < time.time(), ent
    off = float(np.min(r.wall_time["/FL/plant/accel"] - t_a))
    assert np.allclose(r.wall_time["/FL/passive/accel"] - t_pa, off, atol=1e-3)
    # the controller's commands sit on the plant's line: each one after the STATE it answers, soon after
    lag = r.wall_time["/FL/ctrl/force"] - r.plant_time["/FL/ctrl/force"] - off
    assert abs(float(np.median(lag))) < 0.05, float(np.median(lag))

    assert_rrd_verifies(procs, tmp_path, rrd)


def rerun_binary() -> str:
    """The rerun viewer/server binary itself (the ``rerun`` script is a Python wrapper that ignores signals)."""
    import rerun_cli  # type: ignore[import-not-found]

    exe = Path(rerun_cli.__file__).parent / "rerun"
    assert exe.is_file(), exe
    return str(exe)


@pytest.mark.filterwarnings("ignore:RRD file has no footer")  # the server's --save stream, cut by SIGTERM
def test_record_live_streams_to_a_viewer_while_writing_the_file(procs: Procs, tmp_path: Path) -> None:
    """`qcar-record --live URL`: a rerun gRPC server (the viewer's, headless here) gets what the file gets."""
    home = tmp_path / "home"
    home.mkdir()
    env = dict(os.environ, HOME=str(home), XDG_CONFIG_HOME=str(home / ".config"),
               XDG_DATA_HOME=str(home / ".local/share"))
    subprocess.run([*rerun_cli(), "analytics", "disable"], env=env, check=True, capture_output=True, timeout=120)
    gport, zport = ZPORT + 11, ZPORT + 12
    live = tmp_path / "live.rrd"
    log = tmp_path / "server.log"
    with log.open("w") as sink:  # a file, not a pipe: nothing the server writes can block it
        server = subprocess.Popen(procs.netns.cmd(rerun_binary(), "--serve-grpc", "--port", str(gport), "--save",
                                                  str(live)), env=env, stdout=sink, stderr=sink, text=True)
    procs.procs.append(server)
    end = time.monotonic() + 60
    while "Listening for gRPC connections" not in log.read_text():
        assert server.poll() is None and time.monotonic() < end, log.read_text()
        time.sleep(0.1)
    sc = tmp_path / "s.toml"
    sc.write_text(SCENARIO.replace("duration = 5.0", "duration = 2.0"))
    rrd = tmp_path / "run.rrd"
    rec = procs.recorder(rrd, zport, "--live", f"rerun+http://127.0.0.1:{gport}/proxy", "--name", "live test")
    plant = last_json(procs.plant(str(sc), "--zenoh-connect", f"tcp/127.0.0.1:{zport}"))
    rec.send_signal(signal.SIGINT)
    _, err = rec.communicate(timeout=60)
    assert rec.returncode == 0, err
    assert "did not take the stream" not in err, err
    server.send_signal(signal.SIGTERM)
    server.wait(timeout=30)
    got, want = read_rrd(live), read_rrd(rrd)
    n = plant["rate_hz"] * plant["sim_s"]
    assert want.values["/FL/plant/accel"].size == n
    assert np.array_equal(got.values["/FL/plant/accel"], want.values["/FL/plant/accel"])
    assert got.name == "live test"


def test_record_live_without_a_viewer_still_writes_the_file(procs: Procs, tmp_path: Path) -> None:
    """No viewer at the --live URL: the recording ends (a bounded wait for the viewer) and the file is whole."""
    zport = ZPORT + 13
    sc = tmp_path / "s.toml"
    sc.write_text(SCENARIO.replace("duration = 5.0", "duration = 2.0"))
    rrd = tmp_path / "run.rrd"
    rec = procs.recorder(rrd, zport, "--live", f"rerun+http://127.0.0.1:{ZPORT + 14}/proxy")
    plant = last_json(procs.plant(str(sc), "--zenoh-connect", f"tcp/127.0.0.1:{zport}"))
    rec.send_signal(signal.SIGINT)
    _, err = rec.communicate(timeout=90)
    assert rec.returncode == 0, err
    assert "--live: the viewer did not take the stream" in err, err
    assert read_rrd(rrd).values["/FL/plant/accel"].size == plant["rate_hz"] * plant["sim_s"]


def run_pair(procs: Procs, tmp_path: Path, tag: str, *tel: str,
             recorder: subprocess.Popen[str] | None = None) -> dict[str, object]:
    import json

    sc = tmp_path / "s4.toml"
    sc.write_text(SCENARIO.replace("duration = 5.0", "duration = 4.0"))
    stats = tmp_path / f"ctrl-{tag}.json"
    ctrl = procs.ctrl("qcar_model/data/paper_Ka.toml", "--stats-json", str(stats), *tel)
    plant = procs.plant(str(sc), *tel)
    if recorder is not None:
        import time

        time.sleep(0.5)
        recorder.send_signal(signal.SIGSTOP)  # a frozen subscriber: its socket buffers fill up
    last_json(plant)
    ctrl.send_signal(signal.SIGTERM)
    ctrl.wait(timeout=10)
    return dict(json.loads(stats.read_text()))


def test_record_telemetry_never_slows_the_loop(procs: Procs, tmp_path: Path) -> None:
    """The loop never waits for zenoh: with the peer unreachable or frozen it keeps publishing (DROP) and no
    wake-up is half a second late beyond what the stall witness saw of the host. The timing figures of these runs
    (overruns, latency against a run without telemetry) are a benchmark's: python bench/bench_telemetry.py."""
    with stall_witness(tmp_path) as w:
        base = run_pair(procs, tmp_path, "none")
        unreachable = run_pair(procs, tmp_path, "unreachable", "--zenoh-connect", "tcp/127.0.0.1:9")
        rec = procs.recorder(tmp_path / "frozen.rrd", ZPORT + 1)
        try:
            frozen = run_pair(procs, tmp_path, "frozen", "--zenoh-connect", f"tcp/127.0.0.1:{ZPORT + 1}",
                              recorder=rec)
        finally:
            rec.send_signal(signal.SIGCONT)
            rec.send_signal(signal.SIGTERM)
    # the thawed recorder first works through the batches that queued while it was stopped: on a loaded CI
    # host that once took over 60 s; what this test judges is the loop, not how fast the recorder ends
    try:
        rec.wait(timeout=180)
    except subprocess.TimeoutExpired:
        rec.kill()
        rec.wait(timeout=30)
    figures = {name: (s["overrun_ratio"], s["latency_us"]["p99"], s["jitter_us"]["max"]) for name, s in  # type: ignore[index]
               (("none", base), ("unreachable", unreachable), ("frozen", frozen))}
    print(f"overrun ratio, latency p99 (us), longest late wake-up (us): {figures}", file=sys.stderr)
    # what this guards against is a loop that waits for zenoh: a blocking put stalled it for 3 s in a trial
    longest = max((b - a for a, b in w.stalls), default=0.0)
    for name in ("unreachable", "frozen"):
        late_s = figures[name][2] / 1e6
        assert late_s < 0.5 or longest >= late_s - 0.5, (figures, f"longest witnessed stall {longest:.3f} s")
    assert frozen["telemetry"]["batches"] > 100  # type: ignore[index]  # it kept publishing (DROP), never blocked
    assert unreachable["telemetry"]["error"] is None  # type: ignore[index]
    assert "first_put_error" in frozen["telemetry"]  # type: ignore[operator]  # a failed put would be named


def test_record_survives_bad_batches_and_a_forged_sequence_and_sigint_leaves_a_valid_file(
        procs: Procs, tmp_path: Path) -> None:
    rrd, zport = tmp_path / "forged.rrd", ZPORT + 7
    rec = procs.recorder(rrd, zport)
    peer = procs.start(str(Path(__file__).parent / "peers" / "zenoh_forger.py"), "--connect",
                       f"tcp/127.0.0.1:{zport}")
    sent = last_json(peer, timeout=120)
    rec.send_signal(signal.SIGINT)
    _, err = rec.communicate(timeout=60)
    assert rec.returncode == 0, err
    summary = next(ln for ln in err.splitlines() if "wrote" in ln)
    assert f"{sent['real']} batches" in summary and "lost batches 0," in summary, summary
    assert f"bad {sent['bad']}," in summary and "out of order 1," in summary and "resyncs 1," in summary, summary
    accel = read_scalars(rrd)["/FL/plant/accel"]
    assert accel.size == sent["real"] * sent["rows"]  # every real row, nothing of the bad ones
    assert_rrd_verifies(procs, tmp_path, rrd)
