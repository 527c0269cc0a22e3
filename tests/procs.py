"""Child processes of tier-2 tests: controller, plant, recorder and peers in one private namespace."""

from __future__ import annotations

import json
import subprocess
import time
from pathlib import Path
from typing import Any

from conftest import NetNS

PEER = str(Path(__file__).parent / "peers" / "bus_peer.py")
GROUP = "239.74.163.11"


class Procs:
    """Child processes of one test, all ended (by PID) at teardown."""

    def __init__(self, netns: NetNS, env: dict[str, str], port: int) -> None:
        self.netns, self.env, self.port = netns, env, port
        self.procs: list[subprocess.Popen[str]] = []

    def bus(self) -> list[str]:
        return ["--interface", "udp_multicast", "--iface", GROUP, "--port", str(self.port)]

    def start(self, *argv: str) -> subprocess.Popen[str]:
        p = subprocess.Popen(self.netns.python(*argv), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             env=self.env)
        self.procs.append(p)
        return p

    def ctrl(self, gains: str, *extra: str) -> subprocess.Popen[str]:
        trust = ["--allow-uncertified"] if "paper_K" in gains else []  # the paper's gains have no certificate
        p = self.start("-m", "controller.cli", *self.bus(), "--gains", gains, *trust, *extra)
        wait_for_line(p, "ready:")
        return p

    def plant(self, scenario: str, *extra: str) -> subprocess.Popen[str]:
        return self.start("-m", "plant_emulator.cli", "run", *self.bus(), "--scenario", scenario, "--json",
                          "--quiet", *extra)

    def recorder(self, out: Path, zport: int, *extra: str) -> subprocess.Popen[str]:
        p = self.start("-m", "telemetry.recorder", "--out", str(out), "--listen", f"tcp/127.0.0.1:{zport}", *extra)
        assert p.stdout is not None and p.stdout.readline().strip() == "ready"
        return p

    def peer(self, role: str, *extra: str) -> subprocess.Popen[str]:
        p = self.start(PEER, role, "--group", GROUP, "--port", str(self.port), *extra)
        assert p.stdout is not None and "ready" in p.stdout.readline()
        return p

    def close(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.kill()
                p.wait()


def wait_for_line(p: subprocess.Popen[str], needle: str, timeout: float = 60.0) -> list[str]:
    assert p.stderr is not None
    lines = []
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        line = p.stderr.readline()
        if not line:
            raise AssertionError(f"process ended before '{needle}': {''.join(lines)}")
        lines.append(line)
        if needle in line:
            return lines
    raise AssertionError(f"no '{needle}' within {timeout} s: {''.join(lines)}")


def last_json(p: subprocess.Popen[str], timeout: float = 120.0) -> dict[str, Any]:
    out, err = p.communicate(timeout=timeout)
    assert p.returncode == 0, err
    return dict(json.loads(out.strip().splitlines()[-1]))
