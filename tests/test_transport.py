"""The transport drops each bad frame alone, counts it by kind, and never loses the valid frames around it."""

from __future__ import annotations

import json
import signal
from pathlib import Path

import can
import pytest
from procs import Procs, last_json

from can_db import Corner, Kind, StateFrame, encode
from can_db.bus import BusReader, DropKind
from hil.soak import (
    late_state_gaps,
    state_gap_explains,
    unexplained_changes,
    witness_explains,
)
from hil.verdict import STORM_LOST_SHARE, storm_share

PEER = str(Path(__file__).parent / "peers" / "transport_peer.py")
SID = Kind.STATE.frame_id(Corner.FL)
PERIOD = 1e-3  # the controller's default rate, and the peer's STATE rate


def test_bus_reader_drops_error_remote_and_fd_frames_one_by_one_and_keeps_the_rest() -> None:
    rx = can.Bus(interface="virtual", channel="transport-t1", receive_own_messages=False,
                 can_filters=[{"can_id": SID, "can_mask": 0x7FF}])
    tx = can.Bus(interface="virtual", channel="transport-t1", receive_own_messages=False)
    good = [encode(StateFrame(0.0, 0.0, 0.0, 0.0), Corner.FL, k)[1] for k in range(12)]
    for k, payload in enumerate(good):
        tx.send(can.Message(arbitration_id=SID, data=payload, is_extended_id=False))
        bad = [can.Message(arbitration_id=SID, data=payload, is_extended_id=False, is_error_frame=True),
               can.Message(arbitration_id=SID, dlc=8, is_extended_id=False, is_remote_frame=True),
               can.Message(arbitration_id=SID, data=bytes(12), is_extended_id=False, is_fd=True),
               can.Message(arbitration_id=0x7FF, data=b"\x00", is_extended_id=False)]  # an id we do not read
        tx.send(bad[k % 4])
    reader = BusReader(rx)
    got = reader.drain()
    assert [bytes(m.data) for m in got] == good
    assert reader.drops == {DropKind.MALFORMED: 0, DropKind.FD: 3, DropKind.ERROR_FRAME: 3, DropKind.REMOTE_FRAME: 3,
                            DropKind.CLASSIC: 0}
    assert reader.filtered == 3 and reader.budget_hits == 0
    small = BusReader(rx, budget=4)
    for payload in good[:6]:
        tx.send(can.Message(arbitration_id=SID, data=payload, is_extended_id=False))
    assert len(small.drain()) == 4 and small.budget_hits == 1 and len(small.drain()) == 2  # the rest next cycle
    rx.shutdown()
    tx.shutdown()


def test_a_failing_bus_is_counted_latched_and_said_once_and_recovery_when_frames_come_again() -> None:
    import logging

    rx = can.Bus(interface="virtual", channel="transport-t2", receive_own_messages=False)
    tx = can.Bus(interface="virtual", channel="transport-t2", receive_own_messages=False)
    reader = BusReader(rx)
    real = reader._recv
    down = {"on": True}

    def recv() -> tuple[can.Message | None, bool]:
        if down["on"]:
            raise can.CanOperationError("link down") from OSError(100, "Network is down")
        return real()

    reader._recv = recv
    notes = [reader.read_frames()[1] for _ in range(5)]
    assert notes[0] is not None and notes[0][0] == logging.WARNING and "link down" in notes[0][1]
    assert notes[1:] == [None] * 4 and reader.failing and reader.errors == 5  # counted each time, said once
    down["on"] = False
    assert reader.read_frames() == ([], None) and reader.failing  # nothing read yet: not recovered
    tx.send(can.Message(arbitration_id=SID, data=encode(StateFrame(0, 0, 0, 0), Corner.FL, 0)[1],
                        is_extended_id=False))
    msgs, note = reader.read_frames()
    assert len(msgs) == 1 and note == (logging.INFO, "bus receive recovered") and not reader.failing
    assert reader.counts()["errors"] == 5
    rx.shutdown()
    tx.shutdown()


KINDS = {"garbage": "malformed", "dlc": "malformed", "fd": "fd", "error": "error_frame", "remote": "remote_frame",
         "burst": "malformed"}


#: Runs until one gives a timing verdict: a run on a host in a storm (the witness lost more than
#: STORM_LOST_SHARE of its cycles) with a mode change nothing listed explains is run again.
ATTEMPTS = 2


def _attempt(kind: str, procs: Procs, out: Path) -> tuple[list[tuple[float, str, str]], float, dict[str, object]]:
    """One run; the transport checks asserted. Returns the unexplained mode changes, the storm share, details."""
    out.mkdir()
    stats, wit_out = out / "ctrl.json", out / "witness.json"
    witness = procs.start("-m", "qcar_rt.witness", "--out", str(wit_out))
    assert witness.stdout is not None and witness.stdout.readline().strip() == "ready"
    ctrl = procs.ctrl("qcar_model/data/paper_Ks.toml", "--sched-fifo", "50", "--mlockall", "--stats-json", str(stats))
    peer = procs.start(PEER, kind, "--group", procs.bus()[3], "--port", str(procs.port), "--duration", "3")
    sent = last_json(peer, timeout=60)
    ctrl.send_signal(signal.SIGTERM)
    _, err = ctrl.communicate(timeout=30)
    assert ctrl.returncode == 0, err
    witness.send_signal(signal.SIGTERM)
    assert witness.wait(timeout=30) == 0
    s = json.loads(stats.read_text())
    assert s["transport"][KINDS[kind]] == sent["injected"], s["transport"]
    others = {k: n for k, n in s["transport"].items() if k in KINDS.values() and k != KINDS[kind]}
    assert not any(others.values()), others
    # every valid frame passed the E2E check (none lost, none out of sequence), the bad ones never reached it
    assert s["rx_counts"].get("ok", 0) == sent["states"] + sent["masses"], s["rx_counts"]
    assert s["rejected"] == 0 and s["dropped"] == sent["injected"]
    # ACTIVE from the first few states to the last. A change of mode is a timing matter, not a transport one,
    # only when the input really stopped: the witness saw a CPU stall, or this peer itself sent no STATE for
    # long enough that a correct controller degrades (hil.soak.late_state_gaps)
    during = [(t["t"], t["from"], t["to"]) for t in s["transitions"] if t["t"] <= sent["last_state"] + 0.003]
    assert during and during[0][1:] == ("INIT", "ACTIVE"), json.dumps(s["transitions"])
    wit = json.loads(wit_out.read_text())
    stalls = [(a, b) for _, a, b in wit["stalls"]]
    late = late_state_gaps([(a, b) for a, b in sent["send_gaps"]], PERIOD)
    by_witness, by_peer = witness_explains(stalls), state_gap_explains(late, PERIOD)
    left = unexplained_changes(during[1:], lambda t: by_witness(t) or by_peer(t))
    return left, storm_share(wit), {"transitions": s["transitions"], "stalls": stalls, "peer_late": late}


@pytest.mark.tier2
@pytest.mark.parametrize("kind", list(KINDS))
def test_tier2_bad_frames_are_dropped_alone_and_counted_while_every_valid_state_is_used(
        kind: str, procs: Procs, tmp_path: Path) -> None:
    for attempt in range(1, ATTEMPTS + 1):
        left, storm, details = _attempt(kind, procs, tmp_path / f"run{attempt}")
        if not left:
            return
        assert storm > STORM_LOST_SHARE, json.dumps({"unexplained": left, "witness_lost_share": storm, **details})
        print(f"attempt {attempt}: {len(left)} unexplained mode changes on a host in a storm (the witness lost "
              f"{storm * 100:.1f} % of its cycles): no timing verdict from this run")
    pytest.fail(f"a host in a storm in {ATTEMPTS} runs, unexplained mode changes in each: {left}")
