"""Campaigns on Dask: a real `dask scheduler` and two `dask worker` processes on loopback run a sweep, one worker
is killed mid-run, and every point still arrives equal to the serial run; an interrupted sweep resumes and
computes only the missing points; without Dask a parallel campaign is one line naming the extra."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import REPO

from hil.procs import end_process

pytest.importorskip("cvxpy")

SWEEP = ["sweep", "--dbar", "10ms", "--fault", "0.1:0.5,0.3:1,0.2:0.8,0.5:1", "--m-a", "0.5,1", "--solver", "CLARABEL"]


def _synth(args: list[str], env: dict[str, str], timeout: float = 600) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "synth.cli", *args], capture_output=True, text=True, env=env,
                          cwd=REPO, timeout=timeout)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _points(folder: Path) -> dict[tuple[float, float, float], dict]:
    out = {}
    for line in (folder / "points.jsonl").read_text().splitlines():
        r = json.loads(line)["result"]
        r.pop("seconds")
        out[(r["dbar_ms"], r["fault_min"], r["fault_max"])] = r
    return out


@pytest.mark.slow
def test_a_sweep_on_a_dask_cluster_survives_a_killed_worker_and_equals_the_serial_run(
        tmp_path: Path, child_env: dict[str, str]) -> None:
    pytest.importorskip("distributed")
    env = {**child_env, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    serial = _synth([*SWEEP, "--workers", "1", "--out", str(tmp_path / "serial")], env)
    assert serial.returncode == 0, serial.stderr
    port = _free_port()
    addr = f"tcp://127.0.0.1:{port}"
    dask = [sys.executable, "-m", "distributed.cli.dask_scheduler"]
    procs = [subprocess.Popen([*dask, "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"], env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        time.sleep(3)
        for _ in range(2):
            procs.append(subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", addr, "--nthreads",
                                           "1", "--host", "127.0.0.1", "--no-dashboard", "--no-nanny"],
                                          env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                          cwd=REPO))
        time.sleep(4)
        out = tmp_path / "dask"
        run = subprocess.Popen([sys.executable, "-m", "synth.cli", *SWEEP, "--scheduler", addr, "--out", str(out)],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=REPO)
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline:  # kill a worker once the first point is in: the rest is mid-run
            if (out / "points.jsonl").exists() and (out / "points.jsonl").read_text().count("\n") >= 1:
                break
            time.sleep(0.2)
        procs[1].send_signal(signal.SIGKILL)
        _, se = run.communicate(timeout=600)
        assert run.returncode == 0, se
        assert "4 tasks on 2 Dask workers" in se
    finally:
        for p in procs:
            end_process(p, 10.0)
    a, b = _points(tmp_path / "serial"), _points(out)
    assert len(a) == 4 and a == b


def test_an_interrupted_sweep_resumes_and_computes_only_the_missing_points(tmp_path: Path,
                                                                         child_env: dict[str, str]) -> None:
    """A serial sweep killed after its first point; the same command again computes only the other two."""
    out = tmp_path / "s"
    args = ["sweep", "--dbar", "10ms", "--fault", "0.1:0.5,0.3:1,0.5:1", "--workers", "1", "--out", str(out)]
    p = subprocess.Popen([sys.executable, "-m", "synth.cli", *args], env=child_env, cwd=REPO,
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    store = out / "points.jsonl"
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and not (store.exists() and store.read_text().count("\n") >= 1):
        time.sleep(0.1)
    p.send_signal(signal.SIGKILL)  # interrupted mid-campaign: the point in progress is lost, the first is saved
    p.wait(timeout=30)
    lines = store.read_text().splitlines()
    assert 1 <= len(lines) < 3
    second = _synth(args, child_env)
    assert second.returncode == 0, second.stderr
    assert f"{len(lines)} of 3 points from" in second.stderr and f"{3 - len(lines)}/{3 - len(lines)} done" in \
        second.stderr
    after = store.read_text().splitlines()
    assert after[:len(lines)] == lines and len(after) == 3  # the finished points kept, not recomputed
    assert (out / "points.csv").read_text().count("\n") == 1 + 3 * 3  # a row per point and margin level


def test_without_dask_a_parallel_campaign_is_one_line_exit_2(tmp_path: Path, child_env: dict[str, str]) -> None:
    shim = tmp_path / "shim"
    (shim / "dask").mkdir(parents=True)
    (shim / "dask" / "__init__.py").write_text("raise ImportError('no dask here')\n")
    env = {**child_env, "PYTHONPATH": f"{shim}{os.pathsep}{child_env['PYTHONPATH']}"}
    r = _synth(["sweep", "--dbar", "10ms", "--fault", "0.1:0.5", "--workers", "2", "--out", str(tmp_path / "o")],
               env)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "pip install 'qcar[campaign]'" in lines[0], r.stderr


def test_a_worker_of_another_qcar_is_refused_in_one_line(tmp_path: Path, child_env: dict[str, str]) -> None:
    """A worker running an edited copy of the tree: its code version differs, the campaign refuses it."""
    pytest.importorskip("distributed")
    import shutil

    copy = tmp_path / "other"
    for pkg in ("qcar_rt", "qcar_model", "synth", "plant_emulator", "hil", "controller", "can_db", "telemetry",
                "monitor"):
        shutil.copytree(REPO / pkg, copy / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    (copy / "synth" / "sweep.py").write_text((copy / "synth" / "sweep.py").read_text() + "\n# edited\n")
    port = _free_port()
    addr = f"tcp://127.0.0.1:{port}"
    procs = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                               "--port", str(port), "--no-dashboard"], env=child_env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        time.sleep(3)
        procs.append(subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", addr, "--nthreads", "1",
                                       "--host", "127.0.0.1", "--no-dashboard", "--no-nanny"],
                                      env={**child_env, "PYTHONPATH": str(copy)}, cwd=copy,
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        time.sleep(4)
        r = _synth(["sweep", "--dbar", "10ms", "--fault", "0.1:0.5", "--scheduler", addr, "--out",
                    str(tmp_path / "o")], child_env, timeout=120)
    finally:
        for p in procs:
            end_process(p, 10.0)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "refused" in lines[0] and "runs qcar" in lines[0], r.stderr
