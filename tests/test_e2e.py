"""The pure E2E receiver: every class, counter wrap-around, timeouts with injected time."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from can_db import Corner, E2EReceiver, E2EStatus, ForceCommand, Kind, Mode, StateFrame, encode
from can_db.e2e import MAX_DELTA_COUNTER, TIMEOUT_PERIODS, default_timeout

SID = Kind.STATE.frame_id(Corner.FL)
FID = Kind.FORCE_CMD.frame_id(Corner.FL)


def state(counter: int, x1: float = 0.01) -> bytes:
    return encode(StateFrame(x1, 0.0, 0.0, 0.0), Corner.FL, counter)[1]


def rx(t0: float = 0.0) -> E2EReceiver:
    return E2EReceiver([SID, FID], t0=t0)


def test_in_order_frames_are_ok_and_decoded() -> None:
    r = rx()
    for k in range(40):  # wraps the 4-bit counter twice
        got = r.check(SID, state(k, 0.001 * (k % 10)), t=0.001 * k)
        assert got.status is E2EStatus.OK
        assert got.counter == k % 16
        assert isinstance(got.value, StateFrame)
        assert abs(got.value.x1 - 0.001 * (k % 10)) < 2e-5
    assert r.counts(SID)[E2EStatus.OK] == 40
    assert r.rejected() == 0


def test_wrap_around_15_to_0_is_in_order() -> None:
    r = rx()
    assert r.check(SID, state(15), 0.0).status is E2EStatus.OK
    assert r.check(SID, state(16), 0.001).status is E2EStatus.OK  # counter 0


def test_repeated_counter() -> None:
    r = rx()
    r.check(SID, state(3), 0.0)
    got = r.check(SID, state(3), 0.001)
    assert got.status is E2EStatus.REPEATED and got.value is None


def test_skipped_counter_is_wrong_sequence_then_resyncs() -> None:
    assert MAX_DELTA_COUNTER == 1
    r = rx()
    r.check(SID, state(3), 0.0)
    assert r.check(SID, state(5), 0.001).status is E2EStatus.WRONG_SEQUENCE
    assert r.check(SID, state(6), 0.002).status is E2EStatus.OK


def test_crc_error_single_bit_flips() -> None:
    r = rx()
    good = state(1)
    for byte in range(len(good)):
        for bit in range(8):
            bad = bytearray(good)
            bad[byte] ^= 1 << bit
            assert r.check(SID, bytes(bad), 0.0).status is E2EStatus.CRC_ERROR, (byte, bit)
    assert r.counts(SID)[E2EStatus.CRC_ERROR] == 64
    assert r.counts(SID)[E2EStatus.OK] == 0


def test_frame_on_wrong_id_fails_crc() -> None:
    # A valid state payload for corner FL replayed on the FR id: the data id differs.
    r = E2EReceiver([SID + 1], t0=0.0)
    assert r.check(SID + 1, state(1), 0.0).status is E2EStatus.CRC_ERROR


def test_bad_length() -> None:
    r = rx()
    assert r.check(SID, state(1)[:7], 0.0).status is E2EStatus.BAD_LENGTH
    assert r.check(SID, state(1) + b"\0", 0.0).status is E2EStatus.BAD_LENGTH
    assert r.check(SID, b"", 0.0).status is E2EStatus.BAD_LENGTH


def test_unknown_id() -> None:
    r = rx()
    assert r.check(0x7FF, state(1), 0.0).status is E2EStatus.UNKNOWN_ID
    assert r.check(0x120, state(1), 0.0).status is E2EStatus.UNKNOWN_ID  # ours, but not subscribed
    assert r.counts()[E2EStatus.UNKNOWN_ID] == 2


def test_timeout_with_injected_time() -> None:
    tmo = default_timeout(SID)
    assert tmo == TIMEOUT_PERIODS * 0.001
    r = rx(t0=100.0)
    assert r.poll(100.0 + tmo * 0.99) == 0
    assert r.poll(100.0 + 0.0051) == 2 and r.timed_out(FID) and r.timed_out(SID)  # both have a 1 ms period
    r2 = E2EReceiver([SID], t0=100.0)
    r2.check(SID, state(1), 100.0)
    assert r2.poll(100.0 + tmo) == 0
    assert r2.poll(100.0 + tmo + 1e-6) == 1 and r2.timed_out(SID)
    assert r2.poll(100.0 + 10 * tmo) == 0  # reported once per silence
    assert r2.timed_out(SID)
    assert r2.counts(SID)[E2EStatus.TIMEOUT] == 1
    # After a timeout the next frame re-synchronises whatever its counter.
    assert r2.check(SID, state(9), 101.0).status is E2EStatus.OK
    assert not r2.timed_out(SID)
    assert r2.check(SID, state(10), 101.001).status is E2EStatus.OK


def test_resync_after_long_silence_without_poll() -> None:
    r = rx()
    r.check(SID, state(1), 0.0)
    assert r.check(SID, state(1), 1.0).status is E2EStatus.OK  # silence > timeout: re-sync


def test_custom_timeouts() -> None:
    r = E2EReceiver([SID], t0=0.0, timeouts={SID: 0.5})
    assert r.poll(0.4) == 0
    assert r.poll(0.6) == 1 and r.timed_out(SID)


def test_force_command_round_trip_through_receiver() -> None:
    r = rx()
    payload = encode(ForceCommand(-812.25, Mode.DEGRADED, 11, stale=True), Corner.FL, 4)[1]
    got = r.check(FID, payload, 0.0)
    assert got.status is E2EStatus.OK
    assert got.value == ForceCommand(-812.25, Mode.DEGRADED, 11, stale=True)


@settings(max_examples=2000)
@given(st.integers(0, 0x7FF), st.binary(min_size=0, max_size=8), st.floats(0, 1e6))
def test_random_frames_only_ever_classify(frame_id: int, payload: bytes, t: float) -> None:
    r = E2EReceiver([Kind.STATE.frame_id(c) for c in Corner] + [Kind.MASS.frame_id(Corner.FL)], t0=0.0)
    got = r.check(frame_id, payload, t)
    assert isinstance(got.status, E2EStatus)
    assert (got.value is not None) == (got.status is E2EStatus.OK)


def test_a_well_formed_frame_with_an_undefined_mode_is_counted_not_raised() -> None:
    from can_db.crc import e2e_crc
    from can_db.database import data_id_list

    fid, good = encode(ForceCommand(1.0, Mode.ACTIVE, 3), Corner.FL, 1)
    bad = bytearray(good)
    bad[1] = (bad[1] & 0x0F) | (7 << 4)  # mode 7: a 4-bit field, but no Mode has that number
    bad[0] = e2e_crc(bad, data_id_list(fid)[1])  # counter 1
    rx = E2EReceiver([fid], 0.0)
    got = rx.check(fid, bytes(bad), 0.001)
    assert got.status is E2EStatus.BAD_VALUE and got.value is None
    assert rx.counts(fid)[E2EStatus.BAD_VALUE] == 1 and rx.rejected() == 1
    _, nxt = encode(ForceCommand(2.0, Mode.ACTIVE, 4), Corner.FL, 2)
    assert rx.check(fid, nxt, 0.002).status is E2EStatus.OK  # the stream goes on


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(["good", "repeat", "skip", "flip", "short", "unknown"]),
                          st.floats(0.0, 0.002)), max_size=40))
def test_the_hot_path_check_classifies_and_counts_as_check(steps: list[tuple[str, float]]) -> None:
    """``check_values`` (the controller's hot path) gives values exactly when ``check`` says OK, and the same counts."""
    a, b = rx(), rx()
    t, k = 0.0, 0
    for what, dt in steps:
        t += dt
        if what != "repeat":
            k += 2 if what == "skip" else 1
        fid, payload = SID, state(k % 16, 0.001 * (k % 7))
        if what == "flip":
            payload = bytes([payload[0] ^ 0x01]) + payload[1:]
        elif what == "short":
            payload = payload[:-1]
        elif what == "unknown":
            fid = Kind.MASS.frame_id(Corner.RR)
        got = a.check(fid, payload, t)
        values = b.check_values(fid, payload, t)
        assert (values is not None) == (got.status is E2EStatus.OK)
        if values is not None:
            assert got.value == StateFrame(*values)
    assert a.counts() == b.counts() and a.rejected() == b.rejected()
