"""Shared fixtures: private network namespaces for tier-2 (multi-process) tests."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

REPO = Path(__file__).resolve().parents[1]

if os.environ.get("CI", "").lower() == "true":
    # On CI every dependency the tests need is pinned and installed (scripts/test): a test that would skip
    # because one does not import is a broken install, so it fails, naming the module, instead of vanishing.
    import importlib

    def _required(modname: str, minversion: str | None = None, reason: str | None = None, **kw: Any) -> Any:
        try:
            return importlib.import_module(modname)
        except ImportError as exc:
            pytest.fail(f"{modname} does not import on CI (CI=true; it is pinned for the tests): {exc}",
                        pytrace=False)

    pytest.importorskip = _required  # type: ignore[assignment]


@pytest.fixture(scope="session", autouse=True)
def _compiled_kernels(request: pytest.FixtureRequest) -> None:
    """Compile numba's kernels once, before any test: plant processes started by tests then load them from
    the cache instead of each compiling them before it is ready (tens of seconds on a fresh clone).

    Not for a session of only the VM tiers' (socketcan-marked) tests: they run the numpy kernel, and in the
    guest numba would compile for qemu's CPU again (244 s measured) for nothing."""
    from plant_emulator import compiled

    if not any(item.get_closest_marker("socketcan") is None for item in request.session.items):
        return
    if compiled.available():
        took = compiled.compile_all()
        if took > 2.0:
            print(f"\ncompiled the emulator's kernels in {took:.1f} s", file=sys.stderr)


#: Test modules that ./scripts/test runs alone, after the rest (which it runs on two pytest-xdist workers):
#: every module with a tier-2 test (marked, or using a private namespace: real-time processes on the bus,
#: judged beside the stall witness), and these, whose in-process loops or exit times a busy neighbour on
#: the other CPU would disturb.
SERIAL_MODULES = frozenset({
    "test_bench_inprocess",  # an in-process bench at its real rate: a neighbour makes it INVALID
    "test_ctrl_cli",  # the service's exit time after SIGTERM
    "test_failsafe_paths",  # zero force within 0.1 s
    "test_gapprobe",  # gaps the probe must find, and none where there are none
    "test_soak_judge",  # a live witness beside a stalled process
    "test_spawn",  # SCHED_OTHER children, timed
})


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Mark ``serial`` every test of a module in :data:`SERIAL_MODULES` or with any tier-2 test, and ``tier2`` every
    test that runs in a private namespace (so ``-m "not tier2"``, as in ``./scripts/test --quick``, leaves it out)."""
    def module(item: pytest.Item) -> str:
        m = getattr(item, "module", None)
        return m.__name__ if m is not None else ""

    in_netns = [item for item in items if {"netns", "procs"} & set(getattr(item, "fixturenames", ()))]
    for item in in_netns:
        if not item.get_closest_marker("tier2"):
            item.add_marker(pytest.mark.tier2)
    serial = SERIAL_MODULES | {module(item) for item in items if item.get_closest_marker("tier2")}
    for item in items:
        if module(item) in serial:
            item.add_marker(pytest.mark.serial)


@dataclass(frozen=True)
class NetNS:
    """A named network namespace with only ``lo`` (up, multicast routed to it)."""

    name: str

    def cmd(self, *argv: str) -> list[str]:
        """argv that runs a command inside the namespace."""
        return ["ip", "netns", "exec", self.name, *argv]

    def python(self, *argv: str) -> list[str]:
        return self.cmd(sys.executable, *argv)


def _netns_unavailable_reason() -> str | None:
    if shutil.which("ip") is None:
        return "iproute2 'ip' not found"
    if os.geteuid() != 0:
        return "creating a network namespace needs root"
    return None


@pytest.fixture
def netns() -> Iterator[NetNS]:
    """A fresh private namespace; tier-2 buses (udp_multicast) run only inside it.

    Set QCAR_REQUIRE_TIER2=1 (the CI does) to fail instead of skip where it cannot
    be created.
    """
    reason = _netns_unavailable_reason()
    if reason:
        if os.environ.get("QCAR_REQUIRE_TIER2") == "1":
            pytest.fail(f"tier-2 required but unavailable: {reason}")
        pytest.skip(reason)
    name = f"qcar-{uuid.uuid4().hex[:10]}"
    subprocess.run(["ip", "netns", "add", name], check=True)
    try:
        for argv in (
            ["link", "set", "lo", "up"],
            ["link", "set", "lo", "multicast", "on"],
            ["route", "add", "224.0.0.0/4", "dev", "lo"],
        ):
            subprocess.run(["ip", "-n", name, *argv], check=True)
        yield NetNS(name)
    finally:
        subprocess.run(["ip", "netns", "del", name], check=False)


@pytest.fixture
def child_env() -> dict[str, str]:
    """Environment for child processes: the repo on sys.path, no python-can config leaking in."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("CAN_")}
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    env["PYTHONUNBUFFERED"] = "1"
    return env


@pytest.fixture(scope="session")
def theorem2_gains(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Theorem 2 gains (m_a in [0.1, 0.5], d_bar 10 ms, mu 0.1, rho 1) designed once per session by qcar-synth."""
    from synth.cli import main

    out = tmp_path_factory.mktemp("rel") / "gains_reliable.toml"
    assert main(["design", "--method", "reliable", "--fault", "0.1:0.5", "--dbar", "10ms", "--delay-rate-max", "0.1",
                 "--rho", "1", "-o", str(out), "--report-html", str(out.with_suffix(".html"))]) == 0
    return out


@pytest.fixture
def procs(netns: NetNS, child_env: dict[str, str], request: pytest.FixtureRequest) -> Iterator[Any]:
    """Start controller, plant, recorder and peers in ``netns``; all are killed (by PID) at teardown."""
    from procs import Procs

    ps = Procs(netns, child_env, 43400 + sum(map(ord, request.node.name)) % 500)
    yield ps
    ps.close()


@pytest.fixture(autouse=True)
def _test_process_stays_sched_other() -> Iterator[None]:
    """A test that runs a CLI in-process with --sched-fifo would leave pytest (and every process it starts
    afterwards, e.g. the soak's CPU hog) SCHED_FIFO: fail that test and put the process back."""
    yield
    if os.sched_getscheduler(0) != os.SCHED_OTHER:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        pytest.fail("this test left the pytest process SCHED_FIFO: run --sched-fifo in a child process")
