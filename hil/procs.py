"""A bench's processes, built in one place: the test bus, the real-time plan, qcar-ctrl's and qcar-plant's argv,
and the controllers launched under an :class:`contextlib.ExitStack` that ends them on every path.

Used by the bench (:mod:`hil.run`), the four-corner bench (:mod:`hil.fullbench`), the soak
(:mod:`hil.soak`) and the four-corner soak (:mod:`hil.fullsoak`), so the four launch the
deployed programs with the same options for the same thing.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

#: SCHED_FIFO priorities of a bench run: the plant (the reference) above the controllers.
PLANT_PRIO = 60
CTRL_PRIO = 50


@dataclass(frozen=True)
class BenchBus:
    """The tier-2 bus of a run: python-can ``udp_multicast`` on ``group:port`` (in a private namespace only)."""

    group: str
    port: int

    def argv(self) -> list[str]:
        """The bus options qcar-ctrl, qcar-plant and the bench's listeners take."""
        return ["--interface", "udp_multicast", "--iface", self.group, "--port", str(self.port)]


@dataclass(frozen=True)
class RtPlan:
    """The real-time options of the plant and of every controller, and the CPUs left for the helpers."""

    plant: tuple[str, ...] = ()
    ctrl: tuple[str, ...] = ()
    helpers: tuple[int, ...] = ()


def rt_plan(cpus: Sequence[int]) -> RtPlan:
    """What a HIL plant gets: SCHED_FIFO :data:`PLANT_PRIO` with mlockall, above the controllers' :data:`CTRL_PRIO`.

    With two CPUs or more the plant takes the last to itself and the controllers are pinned to the first (on two
    CPUs, unpinned controllers that wandered onto the plant's CPU made it overrun 1.9 % of its ticks here, against
    0.5 % pinned: the plant is the reference, so it keeps its CPU); the helpers may use every CPU but the plant's.
    """
    plant = ("--sched-fifo", str(PLANT_PRIO), "--mlockall")
    ctrl = ("--sched-fifo", str(CTRL_PRIO), "--mlockall")
    if len(cpus) < 2:
        return RtPlan(plant, ctrl, tuple(cpus))
    return RtPlan((*plant, "--cpu", str(cpus[-1])), (*ctrl, "--cpu", str(cpus[0])), tuple(cpus[:-1]))


def ctrl_argv(bus: BenchBus, gains: str, rate: float, stats_json: Path, *, corner: str | None = None,
              can_fd: bool = False, vehicle_law: str | None = None, allow_uncertified: bool = False,
              lockstep: bool = False, telemetry: Sequence[str] = (), rt: Sequence[str] = (),
              extra: Sequence[str] = (), prefix: Sequence[str] = ()) -> list[str]:
    """``qcar-ctrl``'s command line (``python -m controller.cli``, this interpreter), ``prefix`` first."""
    return [*prefix, sys.executable, "-m", "controller.cli", *bus.argv(), *(["--corner", corner] if corner else []),
            "--gains", gains, *(["--can-fd"] if can_fd else []), "--rate", str(rate),
            "--stats-json", str(stats_json), *telemetry, *(["--allow-uncertified"] if allow_uncertified else []),
            *(["--vehicle-law", vehicle_law] if vehicle_law else []), *(["--lockstep"] if lockstep else []),
            *rt, *extra]


def plant_argv(bus: BenchBus, scenario: str, rate: float, *, full: bool = False, duration: float | None = None,
               lockstep: bool = False, telemetry: Sequence[str] = (), rt: Sequence[str] = (),
               extra: Sequence[str] = (), quiet: bool = False, prefix: Sequence[str] = ()) -> list[str]:
    """``qcar-plant run``'s command line (its summary as JSON on stdout), ``prefix`` first."""
    return [*prefix, sys.executable, "-m", "plant_emulator.cli", "run", *(["--vehicle", "full"] if full else []),
            *bus.argv(), "--scenario", scenario, *(["--duration", str(duration)] if duration else []),
            "--rate", str(rate), "--json", *(["--quiet"] if quiet else []), *telemetry,
            *(["--lockstep"] if lockstep else []), *rt, *extra]


def drain_lines(pipe: IO[str] | None, sink: list[str]) -> threading.Thread:
    """Read ``pipe`` into ``sink`` line by line until EOF, in a thread: a child must never block on a full pipe
    (a plant's summary lists every overrun and can be far larger than a pipe's 64 KiB; a controller logs each
    mode change)."""
    assert pipe is not None

    def run() -> None:
        for line in pipe:
            sink.append(line)

    th = threading.Thread(target=run, daemon=True)
    th.start()
    return th


def wait_line(p: subprocess.Popen[str], stream: str, needle: str, timeout: float = 120.0,
              sink: list[str] | None = None) -> None:
    """Read ``p``'s ``stream`` ("stdout" or "stderr") until a line holds ``needle``; raise if it ends first.

    The lines read go to ``sink`` when one is given (a caller that keeps the process's log).
    """
    pipe = p.stdout if stream == "stdout" else p.stderr
    assert pipe is not None
    end = time.monotonic() + timeout
    seen: list[str] = [] if sink is None else sink
    while time.monotonic() < end:
        line = pipe.readline()
        if not line:
            raise RuntimeError(f"process {p.pid} ended before '{needle}': {''.join(seen)}")
        seen.append(line)
        if needle in line:
            return
    raise RuntimeError(f"no '{needle}' within {timeout:g} s: {''.join(seen)}")


def end_process(p: subprocess.Popen[Any], timeout: float, sig: int = signal.SIGTERM) -> bool:
    """Send ``sig`` to ``p`` if it still runs and wait up to ``timeout`` s; kill and reap it if it does not end.

    True if it ended by itself. (It waits, it does not read: a caller whose pipes another thread drains, or
    whose child writes little, is safe.)
    """
    if p.poll() is None:
        p.send_signal(sig)
    try:
        p.wait(timeout=timeout)
        return True
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait()
        return False


def kill_left(*procs: subprocess.Popen[Any] | None) -> None:
    """Kill and reap each helper a failed run left running (None: never started, or already stopped)."""
    for p in procs:
        if p is not None and p.poll() is None:
            p.kill()
            p.wait()


class Child:
    """A launched program: its process, its stderr log (read by a thread once it is up) and how it is stopped."""

    def __init__(self, name: str, argv: list[str], env: dict[str, str],
                 stdout: int | None = subprocess.DEVNULL, log_file: Path | None = None) -> None:
        self.name = name
        self.log_file = log_file
        self.log: list[str] = []
        self.proc = subprocess.Popen(argv, stdout=stdout, stderr=subprocess.PIPE, text=True, env=env)
        self._reader: threading.Thread | None = None

    @property
    def pid(self) -> int:
        return self.proc.pid

    def ready(self, timeout: float = 120.0) -> None:
        """Wait for the ``ready:`` line on stderr (RuntimeError naming the program if it ends or times out
        first), then read the rest of stderr into :attr:`log` in a thread."""
        try:
            wait_line(self.proc, "stderr", "ready:", timeout=timeout, sink=self.log)
        except RuntimeError as exc:
            raise RuntimeError(f"{self.name} did not start: {exc}") from None
        self._reader = drain_lines(self.proc.stderr, self.log)

    def stop(self, timeout: float = 30.0) -> bool:
        """SIGTERM, then kill after ``timeout`` s; its log read to the end (and written to :attr:`log_file`).
        True if it ended by itself (or had ended already)."""
        ended = end_process(self.proc, timeout)
        if self._reader is not None:
            self._reader.join(timeout=10)
        elif self.proc.stderr is not None and not self.proc.stderr.closed:
            self.log.append(self.proc.stderr.read())
            self.proc.stderr.close()
        if self.log_file is not None:
            self.log_file.write_text("".join(self.log))
        return ended


def launch(stack: ExitStack, name: str, argv: list[str], env: dict[str, str],
           stdout: int | None = subprocess.DEVNULL, log_file: Path | None = None) -> Child:
    """Start ``argv`` as :class:`Child` ``name``; when ``stack`` closes it is stopped (:meth:`Child.stop`)."""
    child = Child(name, argv, env, stdout, log_file)
    stack.callback(child.stop)
    return child
