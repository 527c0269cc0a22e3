"""Tier 2: two OS processes exchange E2E-protected frames over udp_multicast in a private netns."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest
from conftest import NetNS

PEER = str(Path(__file__).parent / "peers" / "e2e_peer.py")
pytestmark = pytest.mark.tier2


def test_tier2_two_processes_classify_injected_corruptions(netns: NetNS, child_env: dict[str, str]) -> None:
    common = ["--group", "239.74.163.7", "--port", "43201"]
    recv = subprocess.Popen(netns.python(PEER, "receiver", *common, "--timeout", "0.1"), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=child_env)
    try:
        assert recv.stdout is not None
        line = recv.stdout.readline()
        assert line.strip() == "READY", recv.stderr.read() if recv.stderr else line
        send = subprocess.run(netns.python(PEER, "sender", *common), capture_output=True, text=True, timeout=120,
                              env=child_env)
        assert send.returncode == 0, send.stderr
        out, err = recv.communicate(timeout=120)
    finally:
        if recv.poll() is None:
            recv.kill()
    assert recv.returncode == 0, err
    r = json.loads(out.strip().splitlines()[-1])
    s = json.loads(send.stdout.strip().splitlines()[-1])
    assert r["state"] == {
        "OK": 28,  # 0..19, 20, 23, 24, then 25..29 (25 re-synchronises after the timeout)
        "REPEATED": 1,
        "WRONG_SEQUENCE": 1,
        "CRC_ERROR": 1,
        "BAD_LENGTH": 1,
        "TIMEOUT": 2,  # the scripted 0.5 s silence, and the silence after the last frame
        "UNKNOWN_ID": 1,
        "BAD_VALUE": 0,
    }
    # Every OK state was answered with a force command the sender accepted, in order.
    assert r["answered"] == 28
    assert s["force"]["OK"] == 28
    assert sum(n for k, n in s["force"].items() if k not in ("OK", "TIMEOUT")) == 0
    assert s["echoes"] == [k % 16 for k in [*range(21), 23, 24, *range(25, 30)]]
    assert s["drops"] == 0
