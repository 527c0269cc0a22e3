"""Campaigns: independent tasks, one after another or on Dask, saved as they arrive and resumed.

One executor serves every command whose pieces are independent (``qcar-synth sweep``, the
design bank's members, ``qcar-plant table``, ``qcar-bench --compare --offline-only``). A
:class:`Task` is a plain, module-level function with its arguments and the point's
parameters (``key``, JSON). :func:`run` returns the results in task order, whichever way
they ran:

* ``workers=1`` and no scheduler: in this process, in order (no Dask needed);
* otherwise on ``dask.distributed``: a running cluster (``scheduler="tcp://host:8786"``,
  started with ``dask scheduler`` and ``dask worker``) or a local one of ``workers``
  processes (default: one per CPU), one thread each, on loopback, without a dashboard.
  A worker that dies takes its task elsewhere (Dask retries it); the result is the
  same, as every task is deterministic with its seeds in its arguments.

Every task on a worker pins its BLAS and solver threads to one (:func:`_pinned`; a local
cluster's workers start so). A worker whose qcar
version differs from this one is refused in one line (:class:`CampaignError`), before
any task and again in each task (a worker that joined later): results of two versions
are never mixed.

**Resumption.** With ``store`` (a JSON-lines file) each result is appended as it arrives,
keyed by the task's ``key`` and the code's version (:func:`code_version`). A later run with the same
store takes those from the file and computes only the missing points.

**Progress.** On a terminal, a bar with tasks done, the total and an ETA; elsewhere one
line per finished task.

Dask is imported only here, only when used: without it a parallel campaign is one line
naming the extra (``pip install 'qcar[campaign]'``).
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from qcar_rt.version import version

#: Environment that pins BLAS/OpenMP pools to one thread (numpy, scipy, cvxopt, clarabel read these).
ONE_THREAD = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
              "NUMBA_NUM_THREADS": "1"}
#: How often a lost worker's task may be retried elsewhere.
RETRIES = 3


class CampaignError(RuntimeError):
    """A campaign that cannot run (a missing extra, a worker of another version, a bad store): one line."""


@dataclass(frozen=True)
class Task:
    """One independent piece: ``fn(*args)``; ``key`` names the point (JSON-serialisable parameters)."""

    key: dict[str, Any]
    fn: Callable[..., Any]
    args: tuple[Any, ...] = ()
    label: str = ""

    def key_text(self) -> str:
        return json.dumps(self.key, sort_keys=True, separators=(",", ":"))


def code_version() -> str:
    """qcar's version and a digest of its installed sources (an edited tree is another version)."""
    import qcar_rt

    root = Path(qcar_rt.__file__).resolve().parent.parent
    h = hashlib.sha256()
    for pkg in ("qcar_rt", "qcar_model", "synth", "plant_emulator", "hil", "controller", "can_db"):
        for p in sorted((root / pkg).rglob("*.py")):
            h.update(p.name.encode())
            h.update(p.read_bytes())
    return f"{version()}+{h.hexdigest()[:12]}"


def _pinned(fn: Callable[..., Any], args: tuple[Any, ...], want: str) -> Any:
    """Run a task in a worker: refuse another qcar, pin the thread pools to one, call it."""
    have = code_version()
    if have != want:
        raise CampaignError(f"worker runs qcar {have}, the campaign {want}: refused (install the same qcar)")
    os.environ.update(ONE_THREAD)
    try:
        from threadpoolctl import threadpool_limits  # where installed: the pools already started, too
    except ImportError:
        return fn(*args)
    with threadpool_limits(limits=1):
        return fn(*args)


@dataclass
class Progress:
    """Tasks done against the total, with an ETA: a bar on a terminal, else one line per task."""

    total: int
    what: str
    out: IO[str] = field(default_factory=lambda: sys.stderr)
    done: int = 0
    t0: float = field(default_factory=time.monotonic)

    def step(self, label: str) -> None:
        self.done += 1
        el = time.monotonic() - self.t0
        eta = el / self.done * (self.total - self.done)
        if self.out.isatty():
            n = 30
            bar = "#" * round(n * self.done / self.total)
            self.out.write(f"\r{self.what} [{bar:<{n}}] {self.done}/{self.total}, {_dur(eta)} left  ")
            if self.done == self.total:
                self.out.write("\n")
        else:
            self.out.write(f"{self.what}: {self.done}/{self.total} done ({label}), {_dur(el)} so far, "
                           f"about {_dur(eta)} left\n")
        self.out.flush()


def _dur(s: float) -> str:
    return f"{s:.0f} s" if s < 120 else f"{s / 60:.1f} min"


def load_store(store: Path, ver: str) -> dict[str, Any]:
    """Results saved by earlier runs of this code version, by key (other versions' lines are ignored)."""
    out: dict[str, Any] = {}
    if not store.exists():
        return out
    for n, line in enumerate(store.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
            k, v, r = rec["key"], rec["version"], rec["result"]
        except (ValueError, KeyError, TypeError):
            raise CampaignError(f"{store}: line {n}: not a campaign record (delete the file to start again)") from None
        if v == ver:
            out[k] = r
    return out


def _save(fh: IO[str] | None, task: Task, ver: str, result: Any) -> None:
    if fh is not None:
        fh.write(json.dumps({"key": task.key_text(), "version": ver, "result": result}) + "\n")
        fh.flush()


def dask_client(scheduler: str | None, workers: int) -> tuple[Any, Any]:
    """(client, local cluster or None); :class:`CampaignError` without the extra or when unreachable."""
    try:
        import logging

        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise CampaignError("a parallel campaign needs Dask: pip install 'qcar[campaign]' (or --workers 1)") from None
    if scheduler:
        try:
            return Client(scheduler, timeout="10s"), None
        except (OSError, TimeoutError) as exc:
            raise CampaignError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                           dashboard_address=None, silence_logs=logging.ERROR, env=dict(ONE_THREAD))
    return Client(cluster), cluster


def check_workers(client: Any, ver: str) -> int:
    """The number of workers; refuses (one line) any that runs another qcar."""
    vers = client.run(code_version)
    bad = {a: v for a, v in vers.items() if v != ver}
    if bad:
        addr, v = next(iter(bad.items()))
        raise CampaignError(f"worker {addr} runs qcar {v}, this one {ver}: refused (install the same qcar on "
                            "every worker)")
    return len(vers)


def run(tasks: Sequence[Task], *, workers: int | None = None, scheduler: str | None = None,
        store: Path | None = None, what: str = "campaign", progress: bool = True,
        log: Callable[[str], None] = lambda m: print(m, file=sys.stderr)) -> list[Any]:
    """Every task's result, in task order (see the module docstring). ``store`` results must be JSON."""
    ver = code_version()
    results: list[Any] = [None] * len(tasks)
    todo = list(range(len(tasks)))
    if store is not None:
        saved = load_store(store, ver)
        for i, t in enumerate(tasks):
            if t.key_text() in saved:
                results[i] = saved[t.key_text()]
        todo = [i for i, t in enumerate(tasks) if t.key_text() not in saved]
        if len(todo) < len(tasks):
            log(f"{what}: {len(tasks) - len(todo)} of {len(tasks)} points from {store} (resumed)")
    if not todo:
        return results
    n = workers if workers is not None else (os.cpu_count() or 1)
    bar = Progress(len(todo), what) if progress else None
    fh = store.open("a") if store is not None else None
    try:
        if scheduler is None and n <= 1:
            for i in todo:  # this process is the caller's: its thread pools are its own business
                results[i] = tasks[i].fn(*tasks[i].args)
                _save(fh, tasks[i], ver, results[i])
                if bar:
                    bar.step(tasks[i].label or tasks[i].key_text())
            return results
        client, cluster = dask_client(scheduler, n)
        try:
            nw = check_workers(client, ver)
            log(f"{what}: {len(todo)} tasks on {nw} Dask workers ({scheduler or 'a local cluster'})")
            from dask.distributed import as_completed

            futs = {client.submit(_pinned, tasks[i].fn, tasks[i].args, ver, pure=False, retries=RETRIES): i
                    for i in todo}
            for fut in as_completed(futs):
                i = futs[fut]
                try:
                    results[i] = fut.result()
                except CampaignError:
                    raise
                _save(fh, tasks[i], ver, results[i])
                if bar:
                    bar.step(tasks[i].label or tasks[i].key_text())
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
        return results
    finally:
        if fh is not None:
            fh.close()
