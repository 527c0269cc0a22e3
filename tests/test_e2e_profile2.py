"""qcar's E2E protection is AUTOSAR E2E Profile 2, checked against an independent implementation.

The ``autosar-e2e`` package (a C extension, not derived from qcar) protects and checks
frames with a 16-entry DataIDList indexed by the alive counter. For every message kind,
every corner and every counter value, a frame qcar builds must pass its check with the
DBC's list, and a frame it protects must pass qcar's receiver.
"""

from __future__ import annotations

import itertools

import pytest
from e2e import p02 as e2e_p02  # autosar-e2e (the dev extra)
from hypothesis import given, settings
from hypothesis import strategies as st

from can_db import (
    Corner,
    CtrlHealth,
    CtrlInfo,
    CtrlStatus,
    E2EReceiver,
    E2EStatus,
    E2ETransmitter,
    ForceCommand,
    Kind,
    MassFrame,
    Mode,
    Node,
    PlantStatus,
    StateFrame,
    encode,
    receive_ids,
)
from can_db.database import data_id_list, receives, transmits

SAMPLES = {
    Kind.FORCE_CMD: ForceCommand(-1234.25, Mode.ACTIVE, 7, saturated=True),
    Kind.STATE: StateFrame(0.01, -0.002, 0.3, -1.2),
    Kind.MASS: MassFrame(973.0, 114.0),
    Kind.CTRL_STATUS: CtrlStatus(Mode.DEGRADED, 3, 4095, 12, 1, 7),
    Kind.CTRL_INFO: CtrlInfo(0xDEADBEEF, 0.000512, True),
    Kind.PLANT_STATUS: PlantStatus(100.0, 0.5, 0.004, 0.002),
    Kind.CTRL_HEALTH: CtrlHealth(0.3, 0.8, True, True),
}


@pytest.mark.parametrize("kind", list(Kind))
def test_every_frame_qcar_builds_passes_the_independent_profile2_check(kind: Kind) -> None:
    for corner, counter in itertools.product(Corner, range(16)):
        fid, payload = encode(SAMPLES[kind], corner, counter)
        ids = bytes(data_id_list(fid))
        assert e2e_p02.e2e_p02_check(payload, ids, length=0), (kind.name, corner.name, counter)
        # and the DataIDList matters: a list shifted by one counter value fails (a frame copied or replayed)
        assert not e2e_p02.e2e_p02_check(payload, ids[1:] + ids[:1], length=0), (kind.name, corner.name, counter)


@pytest.mark.parametrize("kind", list(Kind))
def test_every_frame_the_independent_implementation_protects_passes_qcar(kind: Kind) -> None:
    for corner in Corner:
        fid, payload = encode(SAMPLES[kind], corner, 0)
        rx = E2EReceiver([fid], t0=0.0)
        buf = bytearray(payload)
        buf[1] = (buf[1] & 0xF0) | 0x0F  # the package increments before protecting: the first frame has counter 0
        for counter in range(32):  # twice round the counter
            e2e_p02.e2e_p02_protect(buf, bytes(data_id_list(fid)), length=0, increment_counter=True)
            assert buf[1] & 0x0F == counter % 16
            got = rx.check(fid, bytes(buf), 0.0005 * (counter + 1))
            assert got.status is E2EStatus.OK, (kind.name, corner.name, counter, got.status)


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(list(Kind)), st.sampled_from(list(Corner)), st.binary(min_size=8, max_size=8))
def test_random_payloads_agree_with_the_independent_check(kind: Kind, corner: Corner, body: bytes) -> None:
    fid = kind.frame_id(corner)
    length = len(encode(SAMPLES[kind], corner, 0)[1])
    buf = bytearray(body[:length])
    ids = bytes(data_id_list(fid))
    e2e_p02.e2e_p02_protect(buf, ids, length=0, increment_counter=False)
    ours = E2EReceiver([fid], t0=0.0).check(fid, bytes(buf), 0.0).status
    assert ours in (E2EStatus.OK, E2EStatus.BAD_VALUE)  # the CRC holds; a random mode field may hold no Mode
    buf[0] ^= 0x01
    assert not e2e_p02.e2e_p02_check(bytes(buf), ids, length=0)
    assert E2EReceiver([fid], t0=0.0).check(fid, bytes(buf), 0.0).status is E2EStatus.CRC_ERROR


def test_the_transmitter_counts_per_kind_and_skips_nothing_on_a_bad_value() -> None:
    tx = E2ETransmitter(Node.PLANT, Corner.RL)
    got = [tx.encode(SAMPLES[Kind.STATE]) for _ in range(18)]
    assert [p[1] & 0x0F for _, p in got] == [k % 16 for k in range(18)]
    assert {fid for fid, _ in got} == {Kind.STATE.frame_id(Corner.RL)}
    assert tx.next_counter(Kind.MASS) == 0  # each kind its own counter
    from can_db import SignalRangeError

    with pytest.raises(SignalRangeError):
        tx.encode(StateFrame(1.0, 0.0, 0.0, 0.0))  # x1 = 1 m is beyond the signal
    assert tx.next_counter(Kind.STATE) == 18 % 16  # no frame built, no counter used
    with pytest.raises(KeyError):
        tx.encode(SAMPLES[Kind.FORCE_CMD])  # the plant does not send commands


def test_who_sends_and_receives_what_comes_from_the_dbc() -> None:
    assert transmits(Node.CTRL) == (Kind.FORCE_CMD, Kind.CTRL_STATUS, Kind.CTRL_INFO, Kind.CTRL_HEALTH)
    assert transmits(Node.PLANT) == (Kind.STATE, Kind.MASS, Kind.PLANT_STATUS)
    assert receives(Node.CTRL) == (Kind.STATE, Kind.MASS)
    assert receives(Node.PLANT) == (Kind.FORCE_CMD, Kind.CTRL_STATUS)
    assert receives(Node.BENCH) == (Kind.CTRL_INFO, Kind.PLANT_STATUS, Kind.CTRL_HEALTH)
    assert transmits(Node.BENCH) == ()
    assert receive_ids(Node.CTRL, Corner.FR) == (0x111, 0x121)
    rx = E2EReceiver.for_node(Node.CTRL, Corner.FL, t0=0.0, period=0.005)  # a 200 Hz bus: timeouts stretch 5x
    assert rx.frame_ids == (0x110, 0x120)
    fid, p = encode(SAMPLES[Kind.STATE], Corner.FL, 0)
    assert rx.check(fid, p, 0.0).status is E2EStatus.OK
    assert rx.poll(0.024) == 0 and rx.poll(0.0251) == 1  # 5 periods x 1 ms x 5
    assert rx.timed_out(0x110) and not rx.timed_out(0x120)


def test_the_bus_peers_independent_check_fails_a_flipped_crc_bit_and_a_skipped_counter() -> None:
    """tests/peers/plant_responder.py's IndependentCheck (what test_plant_bus holds the plant's frames to) can fail."""
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location("plant_responder", Path(__file__).parent / "peers" /
                                                  "plant_responder.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    chk = mod.IndependentCheck()
    fid = Kind.STATE.frame_id(Corner.FL)
    frames = [encode(SAMPLES[Kind.STATE], Corner.FL, k)[1] for k in range(5)]
    for p in frames[:3]:
        assert chk.check(fid, p)
    flipped = bytes([frames[3][0] ^ 0x10]) + frames[3][1:]  # one bit of the CRC
    assert not chk.check(fid, flipped)
    body = bytearray(frames[3])
    body[2] ^= 0x01  # one bit of the data under the CRC
    assert not chk.check(fid, bytes(body))
    assert chk.check(fid, frames[4])  # counter 2 -> 4: a frame missing
    assert chk.counts[fid] == {"crc_ok": 4, "crc_bad": 2, "counter_jumps": 1}
